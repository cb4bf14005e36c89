// The splitmix64 step (Steele, Lea and Flood, "Fast splittable pseudorandom number
// generators", OOPSLA 2014) shared by the trainer's generators and seed mixers: the renderer's
// xoshiro seeding, the forest and normal-tree trainers' RNGs (not installed).
#pragma once

#include <cstdint>

namespace palmtree::train::detail {

// Advances `state` by the golden-ratio increment and returns the mix of the new state.
inline std::uint64_t splitmix64(std::uint64_t& state) {
  std::uint64_t z = (state += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

}  // namespace palmtree::train::detail
