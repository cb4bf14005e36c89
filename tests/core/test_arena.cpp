#include <palmtree/arena.h>
#include <palmtree/pipeline.h>
#include <catch2/catch.hpp>

#include <cstdint>
#include <vector>

using palmtree::Arena;
using palmtree::ArenaScope;
using palmtree::Buffer;

TEST_CASE("buffers sized inside an arena scope live in the arena", "[arena]") {
  std::vector<std::uint8_t> block(1 << 16);
  Arena arena(block.data(), block.size());
  Buffer<float> a;  // constructed outside the scope: sized inside, lands in the arena anyway
  {
    ArenaScope scope(&arena);
    a.resize(1000);
  }
  const auto* p = reinterpret_cast<const std::uint8_t*>(a.data());
  CHECK(arena.owns(p));
  CHECK(reinterpret_cast<std::uintptr_t>(p) % Arena::kAlign == 0);
  CHECK_FALSE(arena.overflowed());
  CHECK(arena.used() >= 4000);
  Buffer<int> b(10);  // outside any scope: the heap
  CHECK_FALSE(arena.owns(b.data()));
}

TEST_CASE("an exhausted arena falls back to the heap and says so", "[arena]") {
  std::vector<std::uint8_t> block(512);
  Arena arena(block.data(), block.size());
  Buffer<double> a;
  {
    ArenaScope scope(&arena);
    a.resize(4096);
  }
  CHECK(arena.overflowed());
  CHECK_FALSE(arena.owns(a.data()));
  CHECK(arena.used() >= 4096 * sizeof(double));
  a[4095] = 1.0;  // usable memory all the same
  CHECK(a[4095] == 1.0);
}

TEST_CASE("a counting arena measures what a pipeline init needs, and that size suffices",
          "[arena]") {
  palmtree::PoseModelView empty;  // does not validate: init sizes its buffers and then refuses
  Arena counter(nullptr, 0);
  {
    ArenaScope scope(&counter);
    palmtree::FramePrep prep;
    prep.init(320, 240, empty);
  }
  REQUIRE(counter.used() > 320 * 240);  // masks, normals, points at least
  std::vector<std::uint8_t> block(counter.used() + Arena::kAlign);
  Arena arena(block.data(), block.size());
  palmtree::FramePrep prep;
  {
    ArenaScope scope(&arena);
    prep.init(320, 240, empty);
  }
  CHECK_FALSE(arena.overflowed());
  CHECK(arena.used() == counter.used());
}
