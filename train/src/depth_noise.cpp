// Depth noise from quadratic-fit residuals (train/include/palmtree/train/depth_noise.h).
#include <palmtree/train/depth_noise.h>
#include <palmtree/train/frame.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <map>
#include <string>

namespace palmtree::train {
namespace {

// Median of v (reorders v); v not empty.
double median_of(std::vector<double>& v) {
  const std::size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(m), v.end());
  double hi = v[m];
  if (v.size() % 2 == 1) return hi;
  const double lo = *std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(m));
  return 0.5 * (lo + hi);
}

}  // namespace

DepthNoiseEstimate estimate_depth_noise(const DepthView& depth, const std::uint8_t* mask,
                                        const DepthNoiseParams& p) {
  if (p.half < 1 || p.half > 4) throw Error("depth noise: half-window must be 1-4");
  if (!(p.max_range_mm > 0.f) || !(p.bin_mm > 0.f) || p.min_bin_windows < 1)
    throw Error("depth noise: max_range_mm and bin_mm must be > 0, min_bin_windows >= 1");
  const int W = depth.width(), H = depth.height();
  DepthNoiseEstimate out;
  if (!depth.depth || W <= 0 || H <= 0) return out;
  const int h = p.half, side = 2 * h + 1, n = side * side;
  const int dof = n - 6;

  // Residual projector P = I - A (A^T A)^-1 A^T of the quadratic design over the window.
  Eigen::MatrixXd A(n, 6);
  for (int j = 0, k = 0; j < side; ++j)
    for (int i = 0; i < side; ++i, ++k) {
      const double u = i - h, v = j - h;
      A.row(k) << 1.0, u, v, u * u, u * v, v * v;
    }
  const Eigen::MatrixXd P =
      Eigen::MatrixXd::Identity(n, n) - A * (A.transpose() * A).ldlt().solve(A.transpose());

  auto usable = [&](int u, int v) {
    const std::size_t i = static_cast<std::size_t>(v) * W + u;
    const float z = depth.depth[i];
    return (mask == nullptr || mask[i] != 0) && std::isfinite(z) && z > 0.f;
  };

  std::vector<double> vars, zs;
  std::map<long, std::vector<double>> by_bin;
  Eigen::VectorXd w(n);
  for (int v = h; v < H - h; ++v)
    for (int u = h; u < W - h; ++u) {
      if (!usable(u, v)) continue;
      bool all = true;
      double zmin = 0, zmax = 0;
      for (int j = -h; j <= h && all; ++j)
        for (int i = -h; i <= h; ++i) {
          if (!usable(u + i, v + j)) {
            all = false;
            break;
          }
          const double z = depth.at(u + i, v + j);
          if (i == -h && j == -h) zmin = zmax = z;
          zmin = std::min(zmin, z);
          zmax = std::max(zmax, z);
          w((j + h) * side + (i + h)) = z;
        }
      if (!all || zmax - zmin > p.max_range_mm) continue;
      const Eigen::VectorXd r = P * w;
      const double var = r.squaredNorm() / dof;
      const double zc = depth.at(u, v);
      vars.push_back(var);
      zs.push_back(zc);
      by_bin[static_cast<long>(std::floor(zc / p.bin_mm))].push_back(var);
    }
  if (vars.empty()) return out;
  const double m = std::pow(1.0 - 2.0 / (9.0 * dof), 3.0);  // median of chi^2_dof / dof
  out.windows = vars.size();
  out.median_depth_mm = median_of(zs);
  out.sd_mm = std::sqrt(median_of(vars) / m);
  for (auto& [bin, v] : by_bin) {
    if (v.size() < static_cast<std::size_t>(p.min_bin_windows)) continue;
    DepthNoiseBin b;
    b.z_lo = static_cast<float>(bin) * p.bin_mm;
    b.z_hi = b.z_lo + p.bin_mm;
    b.windows = v.size();
    b.sd_mm = std::sqrt(median_of(v) / m);
    out.bins.push_back(b);
  }
  return out;
}

}  // namespace palmtree::train
