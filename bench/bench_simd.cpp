// bench_simd: the SIMD kernels (simd.h, this build's native backend) against their scalar
// reference, side by side in one run: PCA normals of noisy synthetic 320x240 hand frames and
// weighted mean shift over vote clouds. Medians over runs; each row also says whether the two
// gave the same bits (they must: the scalar backend is the reference).
//
//   bench_simd [--frames N] [--runs R] [--seed S]
#include <palmtree/meanshift.h>
#include <palmtree/normals.h>
#include <palmtree/simd.h>
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

using namespace palmtree;

namespace {

double now_ms() {
  using C = std::chrono::steady_clock;
  return std::chrono::duration<double, std::milli>(C::now().time_since_epoch()).count();
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct Frame {
  train::Frame f;
  std::vector<std::uint8_t> mask;
};

}  // namespace

int main(int argc, char** argv) {
  int frames = 30, runs = 7;
  unsigned seed = 77;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const bool has = i + 1 < argc;
    if (a == "--frames" && has)
      frames = std::atoi(argv[++i]);
    else if (a == "--runs" && has)
      runs = std::atoi(argv[++i]);
    else if (a == "--seed" && has)
      seed = static_cast<unsigned>(std::atoi(argv[++i]));
    else {
      std::fprintf(stderr, "usage: bench_simd [--frames N] [--runs R] [--seed S]\n");
      return 2;
    }
  }
  if (frames < 1 || runs < 1) return 2;
  std::printf("bench_simd: native backend \"%s\" vs the scalar reference, median of %d runs\n",
              simd::kNativeName, runs);

  // --- PCA normals -------------------------------------------------------------------------
  std::vector<Frame> in;
  {
    train::SynthConfig cfg;  // 320 x 240, sensor noise on
    const train::SynthGenerator gen(cfg, seed);
    for (int k = 0; k < frames; ++k) {
      Frame fr{gen.render(gen.sample(static_cast<std::uint64_t>(k))), {}};
      const std::size_t n = fr.f.depth.size();
      fr.mask.resize(n);
      mask_from_valid_depth(fr.f.view(), fr.mask.data());
      if (fr.f.labels.size() == n)
        for (std::size_t i = 0; i < n; ++i)
          if (!(part::is_hand(fr.f.labels[i]) || fr.f.labels[i] == part::kForearm)) fr.mask[i] = 0;
      in.push_back(std::move(fr));
    }
  }
  const int W = in[0].f.width(), H = in[0].f.height();
  std::vector<float> out_native(3 * static_cast<std::size_t>(W) * H), out_scalar(out_native.size());
  // Same bits first (every frame), then the timing.
  bool same = true;
  long long normals = 0;
  {
    PcaNormalParams p;
    PcaNormals nat, sca;
    if (!nat.init(W, H, p)) return 1;
    p.scalar_kernels = true;
    if (!sca.init(W, H, p)) return 1;
    for (const Frame& fr : in) {
      normals += nat.compute(fr.f.view(), fr.mask.data(), out_native.data());
      sca.compute(fr.f.view(), fr.mask.data(), out_scalar.data());
      same = same && std::memcmp(out_native.data(), out_scalar.data(),
                                 out_native.size() * sizeof(float)) == 0;
    }
  }
  double ms[2];
  for (int mode = 0; mode < 2; ++mode) {
    PcaNormalParams p;
    p.scalar_kernels = mode == 1;
    PcaNormals pca;
    if (!pca.init(W, H, p)) return 1;
    std::vector<double> per_run;
    for (int r = 0; r < runs; ++r) {
      const double t0 = now_ms();
      for (const Frame& fr : in) pca.compute(fr.f.view(), fr.mask.data(), out_native.data());
      per_run.push_back((now_ms() - t0) / frames);
    }
    ms[mode] = median(per_run);
  }
  std::printf("\nPCA normals, %d synthetic frames %dx%d, %.0f normals per frame\n", frames, W, H,
              static_cast<double>(normals) / frames);
  std::printf("  %-10s %10s\n", "kernels", "ms/frame");
  std::printf("  %-10s %10.3f\n", simd::kNativeName, ms[0]);
  std::printf("  %-10s %10.3f\n", "scalar", ms[1]);
  std::printf("  speed-up %.2fx, same bits: %s\n", ms[1] / ms[0], same ? "yes" : "NO");

  // --- mean shift -----------------------------------------------------------------------------
  std::printf(
      "\nweighted mean shift (Gaussian kernel, 8 seeds), votes: a 8 mm mode, a 12 mm\n"
      "second mode 40 mm away and 30 %% outliers\n");
  std::printf("  %7s %6s %12s %12s %9s %6s\n", "votes", "h mm", "native us", "scalar us",
              "speed-up", "same");
  bool all_same = same;
  for (int n : {256, 1024, 4096}) {
    std::mt19937 g(seed + static_cast<unsigned>(n));
    std::normal_distribution<float> nd(0.f, 1.f);
    std::uniform_real_distribution<float> wd(0.05f, 1.f);
    std::vector<Vote> votes;
    const Eigen::Vector3f a(20.f, -30.f, 420.f), b(60.f, -20.f, 430.f);
    for (int i = 0; i < n; ++i) {
      const int c = i % 10;
      const Eigen::Vector3f centre = c < 5 ? a : b;
      const float sd = c < 5 ? 8.f : (c < 7 ? 12.f : 60.f);
      votes.push_back({centre + sd * Eigen::Vector3f(nd(g), nd(g), nd(g)), wd(g)});
    }
    for (float h : {10.f, 20.f}) {
      double us[2];
      MeanShiftResult res[2];
      for (int mode = 0; mode < 2; ++mode) {
        MeanShiftParams p;
        p.bandwidth = h;
        p.scalar_kernels = mode == 1;
        const int reps = std::max(4, 40000 / n);
        std::vector<double> per_run;
        for (int r = 0; r < runs; ++r) {
          const double t0 = now_ms();
          for (int k = 0; k < reps; ++k) res[mode] = mean_shift(votes.data(), n, p);
          per_run.push_back((now_ms() - t0) * 1000.0 / reps);
        }
        us[mode] = median(per_run);
      }
      const bool s = std::memcmp(res[0].mode.data(), res[1].mode.data(), 3 * sizeof(float)) == 0;
      all_same = all_same && s;
      std::printf("  %7d %6.0f %12.2f %12.2f %8.2fx %6s\n", n, h, us[0], us[1], us[1] / us[0],
                  s ? "yes" : "NO");
    }
  }
  return all_same ? 0 : 1;
}
