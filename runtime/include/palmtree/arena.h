// Init-time storage for the runtime: every buffer the runtime owns is a palmtree::Buffer<T>
// (a std::vector whose allocator draws from the caller's arena when one is installed).
//
// The rule of the runtime: buffers are sized in init()/create() and never grow afterwards, so
// the heap (or the arena) is touched only at init. To place everything inside a caller-provided
// block, install an Arena with an ArenaScope around the init calls:
//
//   palmtree::Arena arena(block, bytes);
//   { palmtree::ArenaScope scope(&arena); pipeline.init(...); }
//   if (arena.overflowed()) ...  // the block was too small: re-create with arena.used()
//
// A counting arena (Arena(nullptr, 0)) measures the bytes an init needs: it hands out heap
// memory and sums the aligned sizes, so `used()` afterwards is the size to ask for.
// Allocation never fails inside the runtime (no exceptions): when the block is exhausted the
// arena falls back to the heap and records overflowed(), which the caller turns into an error.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <vector>

namespace palmtree {

class Arena {
 public:
  // mem == nullptr: counting mode (heap memory, sizes summed).
  // mem need not be aligned: the arena aligns its start to kAlign.
  Arena(void* mem, std::size_t bytes);
  Arena(const Arena&) = delete;
  Arena& operator=(const Arena&) = delete;

  static constexpr std::size_t kAlign = 64;  // every block cache-line aligned

  // A block of `bytes` (aligned to kAlign) from the arena, or from the heap in counting mode
  // and on overflow. Arena blocks are released all at once, with the arena.
  void* allocate(std::size_t bytes);

  bool counting() const { return base_ == nullptr; }
  bool overflowed() const { return overflowed_; }
  std::size_t used() const { return used_; }  // bytes needed so far (aligned)
  std::size_t capacity() const { return capacity_; }
  std::size_t blocks() const { return blocks_; }  // blocks handed out
  bool owns(const void* p) const {
    const auto* b = static_cast<const std::uint8_t*>(p);
    return base_ != nullptr && b >= base_ && b < base_ + capacity_;
  }

 private:
  std::uint8_t* base_;
  std::size_t capacity_;
  std::size_t used_ = 0;
  std::size_t blocks_ = 0;
  bool overflowed_ = false;
};

// The arena that buffers created on this thread draw from (nullptr: the heap).
Arena* current_arena();

// Installs an arena for the current thread for the scope's lifetime (nests).
class ArenaScope {
 public:
  explicit ArenaScope(Arena* a);
  ~ArenaScope();
  ArenaScope(const ArenaScope&) = delete;
  ArenaScope& operator=(const ArenaScope&) = delete;

 private:
  Arena* previous_;
};

// An arena must outlive every buffer sized inside its scope.
//
// Allocates from current_arena() at the moment of allocation (so a member buffer constructed
// before the scope still lands in the arena when it is sized inside it). Each block carries a
// header naming its source, so any block is freed correctly whatever scope is active then.
void* buffer_allocate(std::size_t bytes);
void buffer_free(void* p) noexcept;

template <class T>
struct ArenaAllocator {
  using value_type = T;
  ArenaAllocator() noexcept = default;
  template <class U>
  ArenaAllocator(const ArenaAllocator<U>&) noexcept {}  // NOLINT(google-explicit-constructor)
  T* allocate(std::size_t n) { return static_cast<T*>(buffer_allocate(n * sizeof(T))); }
  void deallocate(T* p, std::size_t) noexcept { buffer_free(p); }
  template <class U>
  bool operator==(const ArenaAllocator<U>&) const noexcept {
    return true;
  }
  template <class U>
  bool operator!=(const ArenaAllocator<U>&) const noexcept {
    return false;
  }
};

// The runtime's owned storage. Size it at init (resize/assign), never grow it per frame.
template <class T>
using Buffer = std::vector<T, ArenaAllocator<T>>;

}  // namespace palmtree
