// Second hand surface (ellipsoids), randomised shape/scene family, sensor family.
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <cstdint>
#include <cstring>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

std::uint64_t fnv(std::uint64_t h, const void* p, std::size_t n) {
  const auto* b = static_cast<const unsigned char*>(p);
  for (std::size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 0x100000001b3ull;
  return h;
}

std::uint64_t frame_hash(const Frame& f) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  h = fnv(h, f.depth.data(), f.depth.size() * sizeof(float));
  h = fnv(h, f.normals.data(), f.normals.size() * sizeof(float));
  h = fnv(h, f.labels.data(), f.labels.size());
  h = fnv(h, f.joints.data(), sizeof(Joints));
  return h;
}

}  // namespace

TEST_CASE("default configs render the same frames as before the family options",
          "[renderer][family][regression]") {
  SynthConfig noisy;
  SynthConfig exact;
  exact.noise = false;
  SynthConfig clutter;
  clutter.clutter = true;
  const SynthGenerator g0(noisy, 1), g1(exact, 3), g2(clutter, 2);
  std::uint64_t h0 = 0, h1 = 0, h2 = 0;
  for (std::uint64_t i = 0; i < 6; ++i) {
    h0 = h0 * 31 + frame_hash(g0.render(i));
    h1 = h1 * 31 + frame_hash(g1.render(i));
    h2 = h2 * 31 + frame_hash(g2.render(i));
  }
  // Reference values computed on the code before the family options existed (eb17f7b), x86-64
  // gcc: float rounding (FMA contraction) may differ on other targets.
#if defined(__x86_64__)
  CHECK(h0 == 17961236181819053346ull);
  CHECK(h1 == 14014873610361586404ull);
  CHECK(h2 == 13265515064465352235ull);
#else
  (void)h0;
  (void)h1;
  (void)h2;
#endif
}
