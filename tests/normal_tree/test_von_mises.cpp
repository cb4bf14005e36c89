// Von Mises helpers and CRC-32C.
#include <palmtree/crc32c.h>
#include <palmtree/train/normal_tree_train.h>
#include <palmtree/train/von_mises.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <cstring>
#include <numbers>
#include <random>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

// e^-x I_n(x) = (1/pi) int_0^pi e^{x (cos t - 1)} cos(n t) dt, trapezoid rule (exponentially
// accurate for this periodic integrand).
double quad_ie(int n, double x) {
  const int N = 20000;
  double s = 0;
  for (int i = 0; i <= N; ++i) {
    const double t = std::numbers::pi * i / N;
    const double w = (i == 0 || i == N) ? 0.5 : 1.0;
    s += w * std::exp(x * (std::cos(t) - 1.0)) * std::cos(n * t);
  }
  return s / N;
}

}  // namespace

TEST_CASE("scaled Bessel functions match quadrature", "[von_mises]") {
  for (double x : {0.0, 0.01, 0.5, 1.0, 3.0, 7.5, 14.9, 15.1, 30.0, 100.0, 700.0, 5000.0}) {
    INFO("x = " << x);
    CHECK(vm::bessel_i0e(x) == Approx(quad_ie(0, x)).epsilon(1e-9));
    if (x > 0) CHECK(vm::bessel_i1e(x) == Approx(quad_ie(1, x)).epsilon(1e-9));
  }
  CHECK(vm::bessel_i1e(0.0) == 0.0);
  // ln I0 without overflow where I0 itself is beyond double range.
  CHECK(std::isfinite(vm::log_i0(1000.0)));
  CHECK(vm::log_i0(1000.0) == Approx(1000.0 + std::log(quad_ie(0, 1000.0))).epsilon(1e-12));
}

TEST_CASE("Best-Fisher inverse of A(k) recovers k", "[von_mises]") {
  // A(k) computed numerically; the published approximation is good to a few per cent.
  for (double k : {0.05, 0.3, 0.8, 1.5, 2.5, 4.0, 8.0, 20.0, 60.0, 300.0}) {
    const double r = quad_ie(1, k) / quad_ie(0, k);
    CHECK(vm::a_ratio(k) == Approx(r).epsilon(1e-9));
    const double kh = vm::kappa_from_rbar(r);
    INFO("k = " << k << " rbar = " << r << " estimate " << kh);
    CHECK(std::fabs(kh - k) / k < 0.03);
  }
  CHECK(vm::kappa_from_rbar(0.0) == 0.0);
  CHECK(std::isfinite(vm::kappa_from_rbar(1.0)));
  CHECK(vm::kappa_from_rbar(1.0) > 1e6);
  // Monotone across the branch points.
  double prev = -1;
  for (double r = 0.0; r < 0.9999; r += 0.001) {
    const double k = vm::kappa_from_rbar(r);
    CHECK(k > prev);
    prev = k;
  }
}

TEST_CASE("von Mises entropy decreases with concentration", "[von_mises]") {
  CHECK(vm::entropy_kappa(0.0) == Approx(std::log(2 * std::numbers::pi)));
  double prev = vm::entropy_kappa(0.0);
  for (double k = 0.1; k < 1e5; k *= 1.3) {
    const double h = vm::entropy_kappa(k);
    CHECK(h < prev);
    prev = h;
  }
  // Large k: close to a normal with variance 1/k, entropy 0.5 ln(2 pi e / k).
  const double k = 1e4;
  CHECK(vm::entropy_kappa(k) ==
        Approx(0.5 * std::log(2 * std::numbers::pi * std::exp(1.0) / k)).epsilon(1e-3));
  // Direct numerical entropy of the density at a moderate k.
  const double k2 = 2.0;
  const int N = 20000;
  double h = 0;
  const double norm = 2 * std::numbers::pi * quad_ie(0, k2) * std::exp(k2);
  for (int i = 0; i < N; ++i) {
    const double t = -std::numbers::pi + 2 * std::numbers::pi * (i + 0.5) / N;
    const double p = std::exp(k2 * std::cos(t)) / norm;
    h -= p * std::log(p) * 2 * std::numbers::pi / N;
  }
  CHECK(vm::entropy_kappa(k2) == Approx(h).epsilon(1e-6));
}

TEST_CASE("entropy table matches the exact entropy", "[von_mises]") {
  const vm::EntropyTable t;
  for (double r = 0.0; r < 0.99999; r += 0.00731) {
    INFO("rbar = " << r);
    CHECK(std::fabs(t.at_rbar(r) - vm::entropy_rbar(r)) < 1e-4);
  }
  for (double r : {0.999, 0.9999, 0.99999, 0.999999})
    CHECK(std::fabs(t.at_rbar(r) - vm::entropy_rbar(r)) < 1e-4);
  // From sums: 10 identical-ish angles.
  double C = 0, S = 0;
  for (int i = 0; i < 10; ++i) {
    C += std::cos(0.3 + 0.01 * i);
    S += std::sin(0.3 + 0.01 * i);
  }
  CHECK(t(C, S, 10) == Approx(vm::entropy_rbar(std::hypot(C, S) / 10)).margin(1e-4));
}

TEST_CASE("information gain picks the obvious split", "[von_mises]") {
  // Two clusters of angles (around 0.3 and 2.0 rad) separated by the feature value at 5.
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 0.05);
  std::uniform_real_distribution<float> lo(0.0f, 4.9f), hi(5.1f, 10.0f);
  std::vector<float> values;
  std::vector<double> angles;
  for (int i = 0; i < 200; ++i) {
    const bool a = i % 3 != 0;
    values.push_back(a ? lo(rng) : hi(rng));
    angles.push_back((a ? 0.3 : 2.0) + noise(rng));
  }
  float t = 0;
  double gain = 0;
  REQUIRE(ntrain::best_threshold(values, angles, 5, &t, &gain));
  CHECK(t > 4.9f);
  CHECK(t <= 5.1f);
  CHECK(gain > 0.5);
  for (std::size_t i = 0; i < values.size(); ++i) CHECK((values[i] < t) == (i % 3 != 0));

  // A feature unrelated to the angles gains much less.
  std::vector<float> shuffled(values.size());
  for (std::size_t i = 0; i < values.size(); ++i) shuffled[i] = static_cast<float>((i * 37) % 101);
  float t2 = 0;
  double gain2 = 0;
  if (ntrain::best_threshold(shuffled, angles, 5, &t2, &gain2)) CHECK(gain2 < 0.3 * gain);

  // All values equal: no split.
  std::vector<float> same(values.size(), 1.0f);
  CHECK_FALSE(ntrain::best_threshold(same, angles, 5, &t2, &gain2));
  // min_leaf respected: a split that isolates 3 samples is refused with min_leaf 5.
  std::vector<float> v3(20, 0.0f);
  std::vector<double> a3(20, 0.1);
  for (int i = 0; i < 3; ++i) {
    v3[static_cast<std::size_t>(i)] = 9.0f;
    a3[static_cast<std::size_t>(i)] = 2.5;
  }
  CHECK_FALSE(ntrain::best_threshold(v3, a3, 5, &t2, &gain2));
  CHECK(ntrain::best_threshold(v3, a3, 3, &t2, &gain2));
}

TEST_CASE("spherical angles round trip", "[von_mises]") {
  for (float nx : {-0.6f, 0.0f, 0.3f})
    for (float ny : {-0.5f, 0.0f, 0.7f}) {
      float n[3] = {nx, ny, -std::sqrt(std::max(0.0f, 1.0f - nx * nx - ny * ny))};
      double th, ph;
      ntrain::normal_to_angles(n, &th, &ph);
      float m[3];
      ntrain::angles_to_normal(th, ph, m);
      for (int k = 0; k < 3; ++k) CHECK(m[k] == Approx(n[k]).margin(1e-6));
    }
  float facing[3] = {0, 0, -1};
  double th, ph;
  ntrain::normal_to_angles(facing, &th, &ph);
  CHECK(th == Approx(0.0).margin(1e-12));
  float side[3] = {0, 1, 0};
  ntrain::normal_to_angles(side, &th, &ph);
  CHECK(th == Approx(std::numbers::pi / 2));
  CHECK(ph == Approx(std::numbers::pi / 2));
}

TEST_CASE("CRC-32C check values", "[crc32c]") {
  const char* s = "123456789";
  CHECK(crc32c(s, 9) == 0xE3069283u);
  CHECK(crc32c(s, 0) == 0u);
  // Incremental = whole, at every split point (covers the 4-byte and byte loops).
  std::vector<std::uint8_t> buf(301);
  for (std::size_t i = 0; i < buf.size(); ++i) buf[i] = static_cast<std::uint8_t>(i * 131 + 7);
  const std::uint32_t whole = crc32c(buf.data(), buf.size());
  for (std::size_t k = 0; k <= buf.size(); k += 7)
    CHECK(crc32c(buf.data() + k, buf.size() - k, crc32c(buf.data(), k)) == whole);
  // 32 zero bytes (RFC 3720 B.4 test vector).
  std::vector<std::uint8_t> z(32, 0);
  CHECK(crc32c(z.data(), z.size()) == 0x8A9136AAu);
  std::vector<std::uint8_t> f(32, 0xFF);
  CHECK(crc32c(f.data(), f.size()) == 0x62A8AB43u);
}
