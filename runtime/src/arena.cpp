#include <palmtree/arena.h>

#include <cstring>

namespace palmtree {
namespace {

thread_local Arena* t_arena = nullptr;

constexpr std::size_t kHeader = Arena::kAlign;  // keeps the payload aligned
enum : std::uint32_t { kFromHeap = 0x48454150u, kFromArena = 0x4152454Eu };

std::size_t round_up(std::size_t n, std::size_t a) { return (n + a - 1) / a * a; }

void* heap_block(std::size_t bytes) {
  void* p = std::aligned_alloc(Arena::kAlign, round_up(bytes, Arena::kAlign));
  if (p == nullptr) std::abort();  // init-time exhaustion: nothing sane is left to do
  return p;
}

}  // namespace

Arena::Arena(void* mem, std::size_t bytes) : base_(nullptr), capacity_(0) {
  if (mem == nullptr) return;
  const auto addr = reinterpret_cast<std::uintptr_t>(mem);
  const std::size_t skip = round_up(addr, kAlign) - addr;
  if (bytes <= skip) {
    // Too small to hold anything: an arena of capacity 0 (everything overflows).
    base_ = static_cast<std::uint8_t*>(mem);
    return;
  }
  base_ = static_cast<std::uint8_t*>(mem) + skip;
  capacity_ = (bytes - skip) / kAlign * kAlign;
}

void* Arena::allocate(std::size_t bytes) {
  const std::size_t need = round_up(bytes, kAlign);
  ++blocks_;
  if (!counting() && used_ + need <= capacity_) {
    void* p = base_ + used_;
    used_ += need;
    return p;
  }
  if (!counting()) overflowed_ = true;
  used_ += need;
  return nullptr;  // caller falls back to the heap
}

Arena* current_arena() { return t_arena; }

ArenaScope::ArenaScope(Arena* a) : previous_(t_arena) { t_arena = a; }
ArenaScope::~ArenaScope() { t_arena = previous_; }

void* buffer_allocate(std::size_t bytes) {
  const std::size_t total = kHeader + round_up(bytes, Arena::kAlign);
  std::uint8_t* block = nullptr;
  std::uint32_t tag = kFromHeap;
  if (Arena* a = t_arena) {
    block = static_cast<std::uint8_t*>(a->allocate(total));
    if (block != nullptr) tag = kFromArena;
  }
  if (block == nullptr) block = static_cast<std::uint8_t*>(heap_block(total));
  std::memcpy(block, &tag, sizeof tag);
  return block + kHeader;
}

void buffer_free(void* p) noexcept {
  if (p == nullptr) return;
  std::uint8_t* block = static_cast<std::uint8_t*>(p) - kHeader;
  std::uint32_t tag = 0;
  std::memcpy(&tag, block, sizeof tag);
  if (tag == kFromHeap) std::free(block);
  // kFromArena: released with the arena's block.
}

}  // namespace palmtree
