// The SIMD backends of simd.h against the scalar reference, operation by operation, and the
// kernels built on them (mean shift here; PCA normals in tests/normals): same bits.
#include <palmtree/meanshift.h>
#include <palmtree/simd.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

namespace simd = palmtree::simd;
using S = simd::Scalar;
using N = simd::Native;

namespace {

template <class B>
void to_array(typename B::f4 v, float* out) {
  B::store(out, v);
}

bool same_bits(const float* a, const float* b, int n) {
  return std::memcmp(a, b, sizeof(float) * static_cast<std::size_t>(n)) == 0;
}

// Values the kernels meet plus the awkward ones: signed zeros, infinities, NaN, subnormal-free
// extremes, and random finite floats over many binades.
std::vector<float> samples() {
  std::vector<float> v = {0.f,
                          -0.f,
                          1.f,
                          -1.f,
                          0.5f,
                          -8.f,
                          3e38f,
                          -3e38f,
                          1e-30f,
                          -1e-30f,
                          1e-4f,
                          7.25f,
                          std::numeric_limits<float>::infinity(),
                          -std::numeric_limits<float>::infinity(),
                          std::numeric_limits<float>::quiet_NaN()};
  std::mt19937 g(11);
  std::uniform_real_distribution<float> mant(-1.f, 1.f);
  std::uniform_int_distribution<int> ex(-30, 30);
  while (v.size() % 4 != 0 || v.size() < 400) v.push_back(std::ldexp(mant(g), ex(g)));
  return v;
}

}  // namespace

TEST_CASE("simd: every backend operation gives the scalar reference's bits", "[core][simd]") {
  INFO("native backend: " << simd::kNativeName);
  const std::vector<float> xs = samples();
  std::vector<float> ys(xs.rbegin(), xs.rend());
  const int n = static_cast<int>(xs.size());
  int checked = 0;
  for (int i = 0; i + 4 <= n; i += 4) {
    const float* x = &xs[i];
    const float* y = &ys[i];
    float a[4], b[4];
    const auto both = [&](auto fs, auto fn, const char* what) {
      to_array<S>(fs(S::load(x), S::load(y)), a);
      to_array<N>(fn(N::load(x), N::load(y)), b);
      INFO(what << " lanes " << i << "..: " << x[0] << "," << x[1] << "," << x[2] << "," << x[3]
                << " / " << y[0] << "," << y[1] << "," << y[2] << "," << y[3]);
      // NaN results may differ in payload; both must be NaN then.
      for (int l = 0; l < 4; ++l) {
        if (std::isnan(a[l])) {
          CHECK(std::isnan(b[l]));
#if defined(PALMTREE_SIMD_NEON) && !defined(PALMTREE_SIMD_NEON64)
        } else if (std::fpclassify(a[l]) == FP_SUBNORMAL) {
          // armv7 NEON flushes subnormal results to zero (simd.h); its VFP-lane ops do not.
          CHECK((b[l] == 0.f || std::memcmp(&a[l], &b[l], sizeof(float)) == 0));
#endif
        } else {
          CHECK(std::memcmp(&a[l], &b[l], sizeof(float)) == 0);
        }
      }
      ++checked;
    };
    both([](auto p, auto q) { return S::add(p, q); }, [](auto p, auto q) { return N::add(p, q); },
         "add");
    both([](auto p, auto q) { return S::sub(p, q); }, [](auto p, auto q) { return N::sub(p, q); },
         "sub");
    both([](auto p, auto q) { return S::mul(p, q); }, [](auto p, auto q) { return N::mul(p, q); },
         "mul");
    both([](auto p, auto q) { return S::div(p, q); }, [](auto p, auto q) { return N::div(p, q); },
         "div");
    both([](auto p, auto q) { return S::min(p, q); }, [](auto p, auto q) { return N::min(p, q); },
         "min");
    both([](auto p, auto q) { return S::max(p, q); }, [](auto p, auto q) { return N::max(p, q); },
         "max");
    both([](auto p, auto) { return S::neg(p); }, [](auto p, auto) { return N::neg(p); }, "neg");
    both([](auto p, auto) { return S::sqrt(p); }, [](auto p, auto) { return N::sqrt(p); }, "sqrt");
    both([](auto p, auto q) { return S::select(S::lt(p, q), p, q); },
         [](auto p, auto q) { return N::select(N::lt(p, q), p, q); }, "select lt");
    both([](auto p, auto q) { return S::select(S::mor(S::le(p, q), S::ge(q, p)), q, p); },
         [](auto p, auto q) { return N::select(N::mor(N::le(p, q), N::ge(q, p)), q, p); },
         "select le/ge/or");
    both([](auto p, auto q) { return S::select(S::mnot(S::mand(S::gt(p, q), S::gt(p, p))), p, q); },
         [](auto p, auto q) { return N::select(N::mnot(N::mand(N::gt(p, q), N::gt(p, p))), p, q); },
         "select gt/and/not");
    // Integer path on in-range inputs (as the kernels use it: |x| < 2^31).
    const auto clampi = [](auto B, auto p) {
      using Bk = decltype(B);
      return Bk::min(Bk::max(p, Bk::set1(-1e6f)), Bk::set1(1e6f));
    };
    both([&](auto p, auto) { return S::to_float(S::iadd(S::trunc(clampi(S{}, p)), 127)); },
         [&](auto p, auto) { return N::to_float(N::iadd(N::trunc(clampi(N{}, p)), 127)); },
         "trunc/iadd/to_float");
    both(
        [&](auto p, auto) {
          return S::as_float(S::shl<23>(
              S::iadd(S::trunc(S::min(S::max(p, S::set1(-100.f)), S::set1(100.f))), 127)));
        },
        [&](auto p, auto) {
          return N::as_float(N::shl<23>(
              N::iadd(N::trunc(N::min(N::max(p, N::set1(-100.f)), N::set1(100.f))), 127)));
        },
        "shl/as_float");
    bool ms[4], mn[4];
    S::mask_store(ms, S::lt(S::load(x), S::load(y)));
    N::mask_store(mn, N::lt(N::load(x), N::load(y)));
    CHECK(std::memcmp(ms, mn, sizeof ms) == 0);
    CHECK(S::any(S::mask_from(ms)) == N::any(N::mask_from(ms)));
  }
  CHECK(checked > 1000);
  // AoS -> SoA.
  float rec[16];
  for (int i = 0; i < 16; ++i) rec[i] = static_cast<float>(i);
  S::f4 s4[4];
  N::f4 n4[4];
  S::load_aos4(rec, s4[0], s4[1], s4[2], s4[3]);
  N::load_aos4(rec, n4[0], n4[1], n4[2], n4[3]);
  for (int f = 0; f < 4; ++f) {
    float a[4], b[4];
    S::store(a, s4[f]);
    N::store(b, n4[f]);
    CHECK(same_bits(a, b, 4));
    CHECK(a[0] == static_cast<float>(f));
    CHECK(a[3] == static_cast<float>(12 + f));
  }
}

TEST_CASE("simd: the integer, mask and gather operations of the traversal kernel agree",
          "[core][simd]") {
  std::mt19937 g(3);
  std::uniform_int_distribution<std::int32_t> any(std::numeric_limits<std::int32_t>::min(),
                                                  std::numeric_limits<std::int32_t>::max());
  std::uniform_int_distribution<std::int32_t> small(-3, 3);
  int checked = 0;
  for (int round = 0; round < 500; ++round) {
    std::int32_t x[4], y[4];
    for (int l = 0; l < 4; ++l) {
      x[l] = round % 3 == 0 ? small(g) : any(g);
      y[l] = round % 2 == 0 ? x[(l + round) % 4] : any(g);  // equal lanes now and then
    }
    std::int32_t a[4], b[4];
    const auto both_i = [&](auto fs, auto fn) {
      S::store_i(a, fs(S::load_i(x), S::load_i(y)));
      N::store_i(b, fn(N::load_i(x), N::load_i(y)));
      CHECK(std::memcmp(a, b, sizeof a) == 0);
      ++checked;
    };
    both_i([](auto p, auto q) { return S::iadd(p, q); },
           [](auto p, auto q) { return N::iadd(p, q); });
    both_i([](auto p, auto q) { return S::iand(p, q); },
           [](auto p, auto q) { return N::iand(p, q); });
    both_i([](auto p, auto) { return S::sra<16>(p); }, [](auto p, auto) { return N::sra<16>(p); });
    both_i([](auto p, auto) { return S::sra<16>(S::shl<16>(p)); },
           [](auto p, auto) { return N::sra<16>(N::shl<16>(p)); });
    both_i([](auto p, auto q) { return S::select_i(S::ieq(p, q), p, S::set1_i(-7)); },
           [](auto p, auto q) { return N::select_i(N::ieq(p, q), p, N::set1_i(-7)); });
    // Bit casts both ways, and keep (m ? a : +0).
    both_i([](auto p, auto q) { return S::as_int(S::keep(S::ieq(p, q), S::as_float(p))); },
           [](auto p, auto q) { return N::as_int(N::keep(N::ieq(p, q), N::as_float(p))); });
    // Lane masks as bits.
    const float fx[4] = {static_cast<float>(x[0]), static_cast<float>(x[1]),
                         static_cast<float>(x[2]), static_cast<float>(x[3])};
    const float fy[4] = {static_cast<float>(y[0]), static_cast<float>(y[1]),
                         static_cast<float>(y[2]), static_cast<float>(y[3])};
    const int bs = S::bits(S::lt(S::load(fx), S::load(fy)));
    CHECK(bs == N::bits(N::lt(N::load(fx), N::load(fy))));
    for (int l = 0; l < 4; ++l) CHECK(((bs >> l) & 1) == (fx[l] < fy[l] ? 1 : 0));
  }
  CHECK(checked > 2000);
  // gather4: four records at four addresses, transposed (and any bytes, not only floats).
  float recs[7][4];
  for (int r = 0; r < 7; ++r)
    for (int c = 0; c < 4; ++c) recs[r][c] = static_cast<float>(10 * r + c);
  alignas(16) const std::int16_t packed[8] = {-32767, 32767, -1, 2, 3, -4, 5, 6};
  const float* pk = reinterpret_cast<const float*>(packed);
  const float* ptrs[][4] = {{recs[3], recs[0], recs[6], recs[3]}, {pk, recs[1], pk, recs[2]}};
  for (const auto& pp : ptrs) {
    S::f4 s4[4];
    N::f4 n4[4];
    S::gather4(pp[0], pp[1], pp[2], pp[3], s4[0], s4[1], s4[2], s4[3]);
    N::gather4(pp[0], pp[1], pp[2], pp[3], n4[0], n4[1], n4[2], n4[3]);
    for (int c = 0; c < 4; ++c) {
      std::int32_t a[4], b[4];
      S::store_i(a, S::as_int(s4[c]));
      N::store_i(b, N::as_int(n4[c]));
      CHECK(std::memcmp(a, b, sizeof a) == 0);
      for (int l = 0; l < 4; ++l) CHECK(std::memcmp(&a[l], pp[l] + c, 4) == 0);
    }
  }
}

// (On an AVX2 x86-64 CPU the SIMD side is the 8-lane kernel of meanshift_avx2.cpp.)
TEST_CASE("simd: mean shift gives the same mode with SIMD and scalar kernels", "[core][simd]") {
  std::mt19937 g(5);
  std::normal_distribution<float> nd(0.f, 1.f);
  std::uniform_real_distribution<float> wd(0.01f, 2.f);
  int runs = 0;
  for (int n : {1, 3, 7, 8, 9, 15, 16, 17, 100, 333, 1000, 2049}) {
    std::vector<palmtree::Vote> votes;
    for (int i = 0; i < n; ++i) {
      const float spread = i % 3 == 0 ? 40.f : 6.f;
      votes.push_back(
          {Eigen::Vector3f(30.f, -10.f, 450.f) + spread * Eigen::Vector3f(nd(g), nd(g), nd(g)),
           wd(g)});
    }
    for (float h : {5.f, 15.f, 40.f}) {
      palmtree::MeanShiftParams p;
      p.bandwidth = h;
      const auto a = palmtree::mean_shift(votes.data(), n, p);
      p.scalar_kernels = true;
      const auto b = palmtree::mean_shift(votes.data(), n, p);
      INFO("n " << n << " bandwidth " << h);
      REQUIRE(a.valid);
      REQUIRE(b.valid);
      CHECK(std::memcmp(a.mode.data(), b.mode.data(), 3 * sizeof(float)) == 0);
      CHECK(std::memcmp(&a.support, &b.support, sizeof(float)) == 0);
      CHECK(a.iterations == b.iterations);
      // And the mode is where the votes are.
      CHECK((a.mode - Eigen::Vector3f(30.f, -10.f, 450.f)).norm() < 60.f);
      ++runs;
    }
  }
  CHECK(runs == 36);
}
