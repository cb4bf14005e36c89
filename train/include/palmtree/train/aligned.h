// 16-byte aligned byte images and whole-file I/O for the host tools (model images, .ptn trees,
// recordings): what the runtime's loaders need (Model::load wants 16-byte aligned data).
#pragma once

#include <cstddef>
#include <cstdint>
#include <new>
#include <string>
#include <vector>

namespace palmtree::train {

// A std::allocator that hands out 16-byte aligned storage (the flat arrays' alignment,
// flat::kAlign).
template <class T>
struct Aligned16Allocator {
  using value_type = T;
  static constexpr std::size_t kAlign = 16;
  Aligned16Allocator() noexcept = default;
  template <class U>
  Aligned16Allocator(const Aligned16Allocator<U>&) noexcept {}  // NOLINT
  T* allocate(std::size_t n) {
    return static_cast<T*>(::operator new (n * sizeof(T), std::align_val_t{kAlign}));
  }
  void deallocate(T* p, std::size_t) noexcept { ::operator delete (p, std::align_val_t{kAlign}); }
  template <class U>
  bool operator==(const Aligned16Allocator<U>&) const noexcept {
    return true;
  }
};
template <class T>
using AlignedVector = std::vector<T, Aligned16Allocator<T>>;

// Reads a file into 16-byte aligned memory (throws Error naming the file).
AlignedVector<std::uint8_t> read_aligned_file(const std::string& path);
// Writes a file whole: into path.tmp, then renamed into place (throws Error naming the file).
void write_file(const std::string& path, const std::uint8_t* data, std::size_t size);

}  // namespace palmtree::train
