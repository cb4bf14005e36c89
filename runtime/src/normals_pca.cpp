// PCA surface normals from integral images (see normals.h and docs/normals.md).
#include <palmtree/eig3.h>
#include <palmtree/normals.h>

#include <algorithm>
#include <cmath>
#include <cstring>

namespace palmtree {
namespace {

constexpr std::uint8_t kHand = 1;  // mask != 0 and valid depth
constexpr std::uint8_t kEdge = 2;  // silhouette pixel
constexpr std::uint8_t kJump = 4;  // a 4-neighbour hand pixel is across a depth step

inline bool valid_depth(float z) { return z > 0.f && z < 1e30f; }  // false for NaN too

}  // namespace

bool silhouette_normal(const std::uint8_t* mask, int width, int height, int u, int v,
                       float n_out[3]) {
  int gx = 0, gy = 0;
  for (int dv = -2; dv <= 2; ++dv) {
    const int y = v + dv;
    if (y < 0 || y >= height) continue;
    const std::uint8_t* row = mask + static_cast<std::size_t>(y) * width;
    for (int du = -2; du <= 2; ++du) {
      const int x = u + du;
      if (x < 0 || x >= width || !row[x]) continue;
      gx += du;
      gy += dv;
    }
  }
  // The mask's mass lies toward +g: the outward direction is -g.
  const float nx = static_cast<float>(-gx), ny = static_cast<float>(-gy);
  const float len = std::sqrt(nx * nx + ny * ny);
  if (!(len > 0.f)) {
    n_out[0] = n_out[1] = n_out[2] = 0.f;
    return false;
  }
  n_out[0] = nx / len;
  n_out[1] = ny / len;
  n_out[2] = 0.f;
  return true;
}

void mask_from_valid_depth(const DepthView& depth, std::uint8_t* mask_out) {
  const std::size_t n = static_cast<std::size_t>(depth.width()) * depth.height();
  for (std::size_t i = 0; i < n; ++i) mask_out[i] = valid_depth(depth.depth[i]) ? 1 : 0;
}

bool PcaNormals::valid(const PcaNormalParams& p) {
  return p.radius_mm >= 2.f && p.radius_mm <= 30.f && p.max_depth_jump_mm >= 0.f &&
         p.max_depth_jump_mm < 1e6f && p.min_neighbours >= 3 && p.ray_noise_ratio >= 0.f &&
         p.ray_noise_ratio <= 1e4f;
}

bool PcaNormals::init(int max_width, int max_height, const PcaNormalParams& p) {
  ready_ = false;
  if (!valid(p) || max_width < 1 || max_height < 1 || max_width > 8192 || max_height > 8192)
    return false;
  params_ = p;
  max_w_ = max_width;
  max_h_ = max_height;
  const std::size_t n = static_cast<std::size_t>(max_width) * max_height;
  flags_.assign(n, 0);
  dist_.assign(n, 0);
  integral_.assign(static_cast<std::size_t>(max_width + 1) * (max_height + 1) * kChannels, 0.0);
  ready_ = true;
  return true;
}

bool PcaNormals::set_params(const PcaNormalParams& p) {
  if (!valid(p)) return false;
  params_ = p;
  return true;
}

int PcaNormals::compute(const DepthView& depth, const std::uint8_t* mask, float* normals_out,
                        std::uint8_t* edge_out) {
  if (!normals_out || !prepare(depth, mask)) {
    stats_ = {};
    return -1;
  }
  const int got = compute_rows(0, fr_.h, normals_out, edge_out);
  stats_.normals = got;
  stats_.missing = stats_.mask_pixels - got;
  return got;
}

bool PcaNormals::prepare(const DepthView& depth, const std::uint8_t* mask) {
  stats_ = {};
  const int W = depth.width(), H = depth.height();
  const Intrinsics& K = depth.K;
  prepared_ = false;
  if (!ready_ || !depth.depth || !mask || W < 1 || H < 1 || W > max_w_ || H > max_h_ ||
      !(K.fx > 0.f) || !(K.fy > 0.f) || !std::isfinite(K.cx) || !std::isfinite(K.cy))
    return false;
  fr_ = Frame{};
  fr_.depth = depth.depth;
  fr_.mask = mask;
  fr_.w = W;
  fr_.h = H;
  fr_.K = K;
  const float* Z = depth.depth;
  std::uint8_t* F = flags_.data();

  // 1. Hand pixels, their bounding box and the depth centroid (for centring the moments).
  int u0 = W, u1 = -1, v0 = H, v1 = -1, count = 0;
  double sum_z = 0.0;
  for (int v = 0; v < H; ++v) {
    const std::size_t row = static_cast<std::size_t>(v) * W;
    std::uint8_t* f = F + row;
    const float* z = Z + row;
    const std::uint8_t* m = mask + row;
    // Integer sums (vectorisable, exact): depths clamped to 65535 mm only for the centre, which
    // is just the origin the moments are taken about.
    int rc = 0;
    std::int32_t rz = 0;  // <= 8192 * 65535 < 2^31
    for (int u = 0; u < W; ++u) {
      const bool h = m[u] != 0 && valid_depth(z[u]);
      f[u] = h ? kHand : 0;
      rc += h;
      rz += h ? static_cast<std::int32_t>(std::min(z[u], 65535.f)) : 0;
    }
    const double rzd = static_cast<double>(rz);
    if (rc == 0) continue;
    int a = 0, b = W - 1;
    while (!f[a]) ++a;
    while (!f[b]) --b;
    u0 = std::min(u0, a);
    u1 = std::max(u1, b);
    v0 = std::min(v0, v);
    v1 = v;
    count += rc;
    sum_z += rzd;
  }
  stats_.mask_pixels = count;
  if (count == 0) {
    prepared_ = true;
    return true;
  }
  const float ifx = 1.f / K.fx, ify = 1.f / K.fy;
  // Centre: the mean depth on the optical axis through the box centre.
  const double cz = sum_z / count;
  const double cx = ((u0 + u1) * 0.5 - K.cx) * cz * ifx;
  const double cy = ((v0 + v1) * 0.5 - K.cy) * cz * ify;
  fr_.cx = cx;
  fr_.cy = cy;
  fr_.cz = cz;

  // 2. Silhouette flags, then depth-step flags over the box. A step between 4-neighbours p, q
  //    is a discontinuity when it exceeds the bound and also differs by more than the bound
  //    from the steps just before p and just after q (linear prediction along the line), so
  //    steep but smooth surfaces are not cut. Both pixels of such a pair are jump pixels.
  const float jump = params_.max_depth_jump_mm;
  for (int v = v0; v <= v1; ++v) {
    const std::size_t row = static_cast<std::size_t>(v) * W;
    for (int u = u0; u <= u1; ++u) {
      const std::size_t i = row + u;
      if (!(F[i] & kHand)) continue;
      if (u == 0 || v == 0 || u == W - 1 || v == H - 1) {
        F[i] |= kEdge;
        continue;
      }
      // Off-hand 4-neighbour q (inside the image here) that is not a single-pixel hole.
      auto contour = [&](std::size_t q, int qu, int qv) {
        if (F[q] & kHand) return false;
        if (qu <= 0 || qv <= 0 || qu >= W - 1 || qv >= H - 1) return true;
        return !((F[q - 1] & kHand) && (F[q + 1] & kHand) && (F[q - W] & kHand) &&
                 (F[q + W] & kHand));
      };
      if (contour(i - 1, u - 1, v) || contour(i + 1, u + 1, v) || contour(i - W, u, v - 1) ||
          contour(i + W, u, v + 1))
        F[i] |= kEdge;
    }
  }
  bool any_jump = false;
  if (jump > 0.f) {
    // Pair (a, b = a + step) on a line; pa = a - step, pb = b + step when they are hand pixels.
    auto discontinuous = [&](std::size_t a, std::size_t b, bool has_pa, std::size_t pa, bool has_pb,
                             std::size_t pb) {
      const float s = Z[b] - Z[a];
      if (!(std::fabs(s) > jump)) return false;
      const float sa = has_pa ? Z[a] - Z[pa] : 0.f;
      const float sb = has_pb ? Z[pb] - Z[b] : 0.f;
      return std::fabs(s - sa) > jump && std::fabs(s - sb) > jump;
    };
    for (int v = v0; v <= v1; ++v) {
      const std::size_t row = static_cast<std::size_t>(v) * W;
      for (int u = u0; u <= u1; ++u) {
        const std::size_t i = row + u;
        if (!(F[i] & kHand)) continue;
        if (u + 1 <= u1 && (F[i + 1] & kHand)) {
          const bool pa = u > 0 && (F[i - 1] & kHand), pb = u + 2 < W && (F[i + 2] & kHand);
          if (discontinuous(i, i + 1, pa, pa ? i - 1 : i, pb, pb ? i + 2 : i)) {
            F[i] |= kJump;
            F[i + 1] |= kJump;
            any_jump = true;
          }
        }
        if (v + 1 <= v1 && (F[i + W] & kHand)) {
          const bool pa = v > 0 && (F[i - W] & kHand), pb = v + 2 < H && (F[i + 2 * W] & kHand);
          if (discontinuous(i, i + W, pa, pa ? i - W : i, pb, pb ? i + 2 * W : i)) {
            F[i] |= kJump;
            F[i + W] |= kJump;
            any_jump = true;
          }
        }
      }
    }
  }

  // 3. Chebyshev distance (pixels, capped at 255) to the nearest jump pixel over the box: two
  //    raster passes, independent of the radius.
  const int bw = u1 - u0 + 1, bh = v1 - v0 + 1;
  fr_.u0 = u0;
  fr_.v0 = v0;
  fr_.bw = bw;
  fr_.bh = bh;
  fr_.any_jump = any_jump;
  std::uint8_t* D = dist_.data();  // box-relative, stride bw
  if (any_jump) {
    // Forward pass: d = min(self, the three neighbours above + 1, left + 1). The row above is
    // taken first over the whole row (vectorisable), then the left neighbour in one sweep;
    // the same values as the classic raster order.
    for (int y = 0; y < bh; ++y) {
      const std::uint8_t* frow = F + static_cast<std::size_t>(y + v0) * W + u0;
      std::uint8_t* d = D + static_cast<std::size_t>(y) * bw;
      for (int x = 0; x < bw; ++x) d[x] = (frow[x] & kJump) ? 0 : 255;
      if (y > 0) {
        const std::uint8_t* up = d - bw;
        for (int x = 0; x < bw; ++x) {
          int m = up[x];
          if (x > 0) m = std::min<int>(m, up[x - 1]);
          if (x < bw - 1) m = std::min<int>(m, up[x + 1]);
          d[x] = static_cast<std::uint8_t>(std::min<int>(d[x], std::min(m + 1, 255)));
        }
      }
      for (int x = 1; x < bw; ++x)
        d[x] = static_cast<std::uint8_t>(std::min<int>(d[x], std::min(d[x - 1] + 1, 255)));
    }
    // Backward pass, mirrored: the three neighbours below, then the right neighbour.
    for (int y = bh - 1; y >= 0; --y) {
      std::uint8_t* d = D + static_cast<std::size_t>(y) * bw;
      if (y < bh - 1) {
        const std::uint8_t* dn = d + bw;
        for (int x = 0; x < bw; ++x) {
          int m = dn[x];
          if (x > 0) m = std::min<int>(m, dn[x - 1]);
          if (x < bw - 1) m = std::min<int>(m, dn[x + 1]);
          d[x] = static_cast<std::uint8_t>(std::min<int>(d[x], std::min(m + 1, 255)));
        }
      }
      for (int x = bw - 2; x >= 0; --x)
        d[x] = static_cast<std::uint8_t>(std::min<int>(d[x], std::min(d[x + 1] + 1, 255)));
    }
  }

  // 4. Integral images of the centred moments over hand pixels that are not jump pixels.
  //    II[(y) * stride + x] = sums over box rows < y and columns < x. Double precision: box
  //    sums are differences of large totals.
  constexpr int C = kChannels;
  const std::size_t stride = static_cast<std::size_t>(bw + 1) * C;
  double* II = integral_.data();
  std::fill(II, II + stride, 0.0);
  for (int y = 0; y < bh; ++y) {
    const int v = y + v0;
    const std::size_t frow = static_cast<std::size_t>(v) * W + u0;
    const double* prev = II + static_cast<std::size_t>(y) * stride;
    double* cur = II + static_cast<std::size_t>(y + 1) * stride;
    for (int c = 0; c < C; ++c) cur[c] = 0.0;
    // Running row sums added to the row above, one pass.
    double acc[C] = {};
    const float fy_row = (static_cast<float>(v) - K.cy) * ify;
    for (int x = 0; x < bw; ++x) {
      const std::uint8_t f = F[frow + x];
      if ((f & (kHand | kJump)) == kHand) {
        const float z = Z[frow + x];
        const double px = (static_cast<float>(x + u0) - K.cx) * ifx * z - cx;
        const double py = fy_row * z - cy;
        const double pz = z - cz;
        acc[0] += 1.0;
        acc[1] += px;
        acc[2] += py;
        acc[3] += pz;
        acc[4] += px * px;
        acc[5] += px * py;
        acc[6] += px * pz;
        acc[7] += py * py;
        acc[8] += py * pz;
        acc[9] += pz * pz;
      }
      const std::size_t o = static_cast<std::size_t>(x + 1) * C;
      for (int c = 0; c < C; ++c) cur[o + c] = prev[o + c] + acc[c];
    }
  }

  // Counts of the silhouette and jump pixels (compute_rows gives them their normals).
  int edges = 0, jumps = 0;
  for (int v = v0; v <= v1; ++v) {
    const std::uint8_t* f = F + static_cast<std::size_t>(v) * W;
    for (int u = u0; u <= u1; ++u) {
      edges += (f[u] & (kHand | kEdge)) == (kHand | kEdge);
      jumps += (f[u] & (kHand | kEdge | kJump)) == (kHand | kJump);
    }
  }
  stats_.edge_pixels = edges;
  stats_.jump_pixels = jumps;
  prepared_ = true;
  return true;
}

// The batch kernel. Lanes are independent: a lane's result depends only on its own pixel, never
// on the other lanes of the batch (unused lanes repeat lane 0 and are discarded), so results do
// not depend on how pixels are grouped. The float part is written as loops over the lanes
// (straight-line, select-based) so the compiler can vectorise it; without SIMD the same
// operations run one lane at a time and give the same bits.
void PcaNormals::pca_batch(const int* us, const int* vs, int n, float* out, bool* ok) const {
  constexpr int L = kBatch;
  constexpr int C = kChannels;
  const Frame& f = fr_;
  const Intrinsics& K = f.K;
  const float r = params_.radius_mm;
  const std::size_t stride = static_cast<std::size_t>(f.bw + 1) * C;
  const double* II = integral_.data();
  const double min_n = static_cast<double>(params_.min_neighbours);
  float cxx[L], cxy[L], cxz[L], cyy[L], cyz[L], czz[L], px[L], py[L], pz[L];
  bool okl[L];
  // 1. Box sums and the centred covariance (double: the box sums are differences of totals).
  for (int l = 0; l < L; ++l) {
    const int k = l < n ? l : 0;
    const int u = us[k], v = vs[k];
    const float z = f.depth[static_cast<std::size_t>(v) * f.w + u];
    const int x = u - f.u0, y = v - f.v0;
    int hu = static_cast<int>(r * K.fx / z + 0.5f), hv = static_cast<int>(r * K.fy / z + 0.5f);
    if (f.any_jump) {
      const int d = dist_[static_cast<std::size_t>(y) * f.bw + x];
      hu = std::min(hu, d);
      hv = std::min(hv, d);
    }
    hu = std::max(hu, 1);
    hv = std::max(hv, 1);
    const int xa = std::max(x - hu, 0), xb = std::min(x + hu, f.bw - 1) + 1;
    const int ya = std::max(y - hv, 0), yb = std::min(y + hv, f.bh - 1) + 1;
    const double* pa =
        II + static_cast<std::size_t>(ya) * stride + static_cast<std::size_t>(xa) * C;
    const double* pb =
        II + static_cast<std::size_t>(ya) * stride + static_cast<std::size_t>(xb) * C;
    const double* pc =
        II + static_cast<std::size_t>(yb) * stride + static_cast<std::size_t>(xa) * C;
    const double* pe =
        II + static_cast<std::size_t>(yb) * stride + static_cast<std::size_t>(xb) * C;
    double sm[C];
    for (int c = 0; c < C; ++c) sm[c] = pe[c] - pb[c] - pc[c] + pa[c];
    okl[l] = sm[0] >= min_n;
    const double inv = okl[l] ? 1.0 / sm[0] : 0.0;
    const double mx = sm[1] * inv, my = sm[2] * inv, mz = sm[3] * inv;
    cxx[l] = static_cast<float>(sm[4] * inv - mx * mx);
    cxy[l] = static_cast<float>(sm[5] * inv - mx * my);
    cxz[l] = static_cast<float>(sm[6] * inv - mx * mz);
    cyy[l] = static_cast<float>(sm[7] * inv - my * my);
    cyz[l] = static_cast<float>(sm[8] * inv - my * mz);
    czz[l] = static_cast<float>(sm[9] * inv - mz * mz);
    px[l] = (static_cast<float>(u) - K.cx) / K.fx * z;
    py[l] = (static_cast<float>(v) - K.cy) / K.fy * z;
    pz[l] = z;
  }
  // 2. Whitening by the ray noise (PcaNormalParams::ray_noise_ratio): with M = W^-1/2 =
  //    I + t r r^T, M C M = C + t (r q^T + q r^T) + t^2 (r.q) r r^T where q = C r.
  const float t = 1.f / std::sqrt(1.f + params_.ray_noise_ratio) - 1.f;  // 0 for plain PCA
  float r0[L], r1[L], r2[L];
  for (int l = 0; l < L; ++l) {
    const float rl = 1.f / std::sqrt(px[l] * px[l] + py[l] * py[l] + pz[l] * pz[l]);
    r0[l] = px[l] * rl;
    r1[l] = py[l] * rl;
    r2[l] = pz[l] * rl;
    const float q0 = cxx[l] * r0[l] + cxy[l] * r1[l] + cxz[l] * r2[l];
    const float q1 = cxy[l] * r0[l] + cyy[l] * r1[l] + cyz[l] * r2[l];
    const float q2 = cxz[l] * r0[l] + cyz[l] * r1[l] + czz[l] * r2[l];
    const float tt = t * t * (r0[l] * q0 + r1[l] * q1 + r2[l] * q2);
    cxx[l] += t * 2.f * r0[l] * q0 + tt * r0[l] * r0[l];
    cxy[l] += t * (r0[l] * q1 + q0 * r1[l]) + tt * r0[l] * r1[l];
    cxz[l] += t * (r0[l] * q2 + q0 * r2[l]) + tt * r0[l] * r2[l];
    cyy[l] += t * 2.f * r1[l] * q1 + tt * r1[l] * r1[l];
    cyz[l] += t * (r1[l] * q2 + q1 * r2[l]) + tt * r1[l] * r2[l];
    czz[l] += t * 2.f * r2[l] * q2 + tt * r2[l] * r2[l];
  }
  // 3. Smallest eigenvector: power iteration on adj(C) / trace(adj(C)) (as
  //    sym3_smallest_eigenvector_fast in eig3.cpp, lane by lane).
  float a00[L], a01[L], a02[L], a11[L], a12[L], a22[L], c0[L], c1[L], c2[L];
  float w0[L], w1[L], w2[L];
  for (int l = 0; l < L; ++l) {
    const float k00 = cyy[l] * czz[l] - cyz[l] * cyz[l], k01 = cxz[l] * cyz[l] - cxy[l] * czz[l],
                k02 = cxy[l] * cyz[l] - cxz[l] * cyy[l], k11 = cxx[l] * czz[l] - cxz[l] * cxz[l],
                k12 = cxy[l] * cxz[l] - cxx[l] * cyz[l], k22 = cxx[l] * cyy[l] - cxy[l] * cxy[l];
    c2[l] = cxx[l] + cyy[l] + czz[l];
    c1[l] = k00 + k11 + k22;
    c0[l] = cxx[l] * k00 + cxy[l] * k01 + cxz[l] * k02;
    const bool good = okl[l] && c2[l] > 0.f && c1[l] > 0.f && c1[l] < 3e38f && c0[l] <= 3e38f;
    okl[l] = good;
    const float sc = good ? 1.f / c1[l] : 0.f;
    a00[l] = k00 * sc;
    a01[l] = k01 * sc;
    a02[l] = k02 * sc;
    a11[l] = k11 * sc;
    a12[l] = k12 * sc;
    a22[l] = k22 * sc;
    // Start: the column of the largest diagonal entry.
    const bool p0 = a00[l] >= a11[l] && a00[l] >= a22[l];
    const bool p1 = !p0 && a11[l] >= a22[l];
    w0[l] = p0 ? a00[l] : (p1 ? a01[l] : a02[l]);
    w1[l] = p0 ? a01[l] : (p1 ? a11[l] : a12[l]);
    w2[l] = p0 ? a02[l] : (p1 ? a12[l] : a22[l]);
  }
  auto normalise = [&](const bool* mask) {
    for (int l = 0; l < L; ++l) {
      const float len2 = w0[l] * w0[l] + w1[l] * w1[l] + w2[l] * w2[l];
      const bool g = len2 > 1e-30f;
      okl[l] = okl[l] && (g || !mask[l]);
      const float inv = g && mask[l] ? 1.f / std::sqrt(len2) : 1.f;
      w0[l] *= inv;
      w1[l] *= inv;
      w2[l] *= inv;
    }
  };
  auto steps = [&](const bool* mask, int count) {
    for (int k = 0; k < count; ++k)
      for (int l = 0; l < L; ++l) {
        const float x = a00[l] * w0[l] + a01[l] * w1[l] + a02[l] * w2[l];
        const float y = a01[l] * w0[l] + a11[l] * w1[l] + a12[l] * w2[l];
        const float z = a02[l] * w0[l] + a12[l] * w1[l] + a22[l] * w2[l];
        w0[l] = mask[l] ? x : w0[l];
        w1[l] = mask[l] ? y : w1[l];
        w2[l] = mask[l] ? z : w2[l];
      }
    normalise(mask);
  };
  float l0[L], l1[L], l2[L];
  auto values = [&]() {
    // mu = w^T adj w = c1 w^T a w ~ l1 l2; l0 = det / (l1 l2); l1 + l2 = trace - l0.
    for (int l = 0; l < L; ++l) {
      const float mu = c1[l] * (w0[l] * (a00[l] * w0[l] + a01[l] * w1[l] + a02[l] * w2[l]) +
                                w1[l] * (a01[l] * w0[l] + a11[l] * w1[l] + a12[l] * w2[l]) +
                                w2[l] * (a02[l] * w0[l] + a12[l] * w1[l] + a22[l] * w2[l]));
      okl[l] = okl[l] && mu > 0.f;
      const float e0 = mu > 0.f && c0[l] > 0.f ? c0[l] / (mu > 0.f ? mu : 1.f) : 0.f;
      const float sum = c2[l] - e0;
      float disc = sum * sum - 4.f * mu;
      disc = disc > 0.f ? std::sqrt(disc) : 0.f;
      l0[l] = e0;
      l1[l] = (sum - disc) * 0.5f;
      l2[l] = (sum + disc) * 0.5f;
      l1[l] = l1[l] < l0[l] ? l0[l] : l1[l];
    }
  };
  bool all[L], more[L];
  for (int l = 0; l < L; ++l) all[l] = true;
  normalise(all);
  steps(all, 4);
  values();
  bool any_more = false;
  for (int l = 0; l < L; ++l) {
    more[l] = okl[l] && !(l0[l] < 0.25f * l1[l]);
    any_more = any_more || more[l];
  }
  if (any_more) {
    // Non-planar neighbourhoods (l0 >= l1 / 4) converge slowly: the reference solver, lane by
    // lane (the other lanes are left exactly as they are).
    for (int l = 0; l < L; ++l) {
      if (!more[l]) continue;
      const Sym3<float> cv{cxx[l], cxy[l], cxz[l], cyy[l], cyz[l], czz[l]};
      float e[3] = {0.f, 0.f, 0.f}, lam[3] = {0.f, 0.f, 0.f};
      okl[l] = sym3_smallest_eigenvector(cv, e, 1e-4f, lam);
      w0[l] = e[0];
      w1[l] = e[1];
      w2[l] = e[2];
      l0[l] = lam[0];
      l1[l] = lam[1];
      l2[l] = lam[2];
    }
  }
  // 4. Back from the whitened space (n = M u), unit length, toward the camera.
  for (int l = 0; l < L; ++l) {
    okl[l] = okl[l] && l2[l] < 3e38f && l1[l] - l0[l] > 1e-4f * l2[l];
    const float d = t * (r0[l] * w0[l] + r1[l] * w1[l] + r2[l] * w2[l]);
    float e0 = w0[l] + d * r0[l], e1 = w1[l] + d * r1[l], e2 = w2[l] + d * r2[l];
    const float len = std::sqrt(e0 * e0 + e1 * e1 + e2 * e2);
    okl[l] = okl[l] && len > 1e-6f;
    const float inv = okl[l] ? 1.f / len : 0.f;
    const float dot = e0 * px[l] + e1 * py[l] + e2 * pz[l];
    const float sgn = dot > 0.f ? -inv : inv;
    out[3 * l] = sgn * e0;
    out[3 * l + 1] = sgn * e1;
    out[3 * l + 2] = sgn * e2;
    ok[l] = okl[l];
  }
}

bool PcaNormals::pca_normal(int u, int v, float n[3]) const {
  float out[3 * kBatch];
  bool ok[kBatch];
  pca_batch(&u, &v, 1, out, ok);
  if (!ok[0]) return false;
  n[0] = out[0];
  n[1] = out[1];
  n[2] = out[2];
  return true;
}

int PcaNormals::compute_rows(int y0, int y1, float* normals_out, std::uint8_t* edge_out) const {
  const Frame& f = fr_;
  if (!prepared_ || !normals_out || y0 < 0 || y1 > f.h || y0 > y1) return -1;
  const int W = f.w;
  const std::size_t first = static_cast<std::size_t>(y0) * W,
                    last = static_cast<std::size_t>(y1) * W;
  std::fill(normals_out + 3 * first, normals_out + 3 * last, 0.f);
  if (edge_out) std::fill(edge_out + first, edge_out + last, std::uint8_t{0});
  if (f.bw == 0) return 0;
  const std::uint8_t* F = flags_.data();
  const int va = std::max(y0, f.v0), vb = std::min(y1, f.v0 + f.bh);  // rows [va, vb)
  const int ua = f.u0, ub = f.u0 + f.bw;
  int normals = 0, jumps = 0;
  // PCA normals in batches of kBatch pixels.
  int bu[kBatch], bv[kBatch], nb = 0;
  auto flush = [&]() {
    float out[3 * kBatch];
    bool ok[kBatch];
    pca_batch(bu, bv, nb, out, ok);
    for (int l = 0; l < nb; ++l) {
      if (!ok[l]) continue;
      float* n = normals_out + 3 * (static_cast<std::size_t>(bv[l]) * W + bu[l]);
      n[0] = out[3 * l];
      n[1] = out[3 * l + 1];
      n[2] = out[3 * l + 2];
      ++normals;
    }
    nb = 0;
  };
  // Silhouette normals and box PCA normals (jump pixels after, from their neighbours).
  for (int v = va; v < vb; ++v) {
    const std::size_t row = static_cast<std::size_t>(v) * W;
    for (int u = ua; u < ub; ++u) {
      const std::size_t i = row + u;
      const std::uint8_t fl = F[i];
      if (!(fl & kHand)) continue;
      float* n = normals_out + 3 * i;
      if (fl & kEdge) {
        if (edge_out) edge_out[i] = 1;
        if (silhouette_normal(f.mask, W, f.h, u, v, n)) ++normals;
        continue;
      }
      if (fl & kJump) {
        ++jumps;
        continue;
      }
      bu[nb] = u;
      bv[nb] = v;
      if (++nb == kBatch) flush();
    }
  }
  if (nb > 0) flush();
  // Jump pixels: the normalised mean of the PCA normals of their 8-neighbours that are neither
  // jump nor silhouette pixels (those lie on the pixel's own side of the step; see normals.md).
  // Neighbours in rows outside [y0, y1) are recomputed (same function, same bits), so the
  // result does not depend on how the rows are split.
  if (jumps > 0) {
    for (int v = va; v < vb; ++v) {
      const std::size_t row = static_cast<std::size_t>(v) * W;
      for (int u = ua; u < ub; ++u) {
        const std::size_t i = row + u;
        if ((F[i] & (kHand | kEdge | kJump)) != (kHand | kJump)) continue;
        // Jump pixels are never silhouette pixels, so all 8 neighbours are inside the image.
        float sx = 0.f, sy = 0.f, sz = 0.f;
        for (int dv = -1; dv <= 1; ++dv)
          for (int du = -1; du <= 1; ++du) {
            const std::size_t j = i + static_cast<std::ptrdiff_t>(dv) * W + du;
            if ((F[j] & (kHand | kEdge | kJump)) != kHand) continue;
            float q[3] = {0.f, 0.f, 0.f};
            if (v + dv >= y0 && v + dv < y1) {
              q[0] = normals_out[3 * j];
              q[1] = normals_out[3 * j + 1];
              q[2] = normals_out[3 * j + 2];
            } else if (!pca_normal(u + du, v + dv, q)) {
              continue;
            }
            sx += q[0];
            sy += q[1];
            sz += q[2];
          }
        const float len = std::sqrt(sx * sx + sy * sy + sz * sz);
        if (!(len > 1e-3f)) continue;
        float* n = normals_out + 3 * i;
        n[0] = sx / len;
        n[1] = sy / len;
        n[2] = sz / len;
        ++normals;
      }
    }
  }
  return normals;
}

}  // namespace palmtree
