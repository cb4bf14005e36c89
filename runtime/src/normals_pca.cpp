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
         p.max_depth_jump_mm < 1e6f && p.min_neighbours >= 3;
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
  row_.assign(static_cast<std::size_t>(max_width) * kChannels, 0.0);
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
  stats_ = {};
  const int W = depth.width(), H = depth.height();
  const Intrinsics& K = depth.K;
  if (!ready_ || !depth.depth || !mask || !normals_out || W < 1 || H < 1 || W > max_w_ ||
      H > max_h_ || !(K.fx > 0.f) || !(K.fy > 0.f) || !std::isfinite(K.cx) || !std::isfinite(K.cy))
    return -1;
  const std::size_t npix = static_cast<std::size_t>(W) * H;
  std::fill(normals_out, normals_out + 3 * npix, 0.f);
  if (edge_out) std::fill(edge_out, edge_out + npix, std::uint8_t{0});
  const float* Z = depth.depth;
  std::uint8_t* F = flags_.data();

  // 1. Hand pixels, their bounding box and the depth centroid (for centring the moments).
  int u0 = W, u1 = -1, v0 = H, v1 = -1, count = 0;
  double sum_z = 0.0;
  for (int v = 0; v < H; ++v) {
    const std::size_t row = static_cast<std::size_t>(v) * W;
    for (int u = 0; u < W; ++u) {
      const float z = Z[row + u];
      const bool h = mask[row + u] != 0 && valid_depth(z);
      F[row + u] = h ? kHand : 0;
      if (h) {
        u0 = std::min(u0, u);
        u1 = std::max(u1, u);
        v0 = std::min(v0, v);
        v1 = std::max(v1, v);
        ++count;
        sum_z += z;
      }
    }
  }
  stats_.mask_pixels = count;
  if (count == 0) return 0;
  const float ifx = 1.f / K.fx, ify = 1.f / K.fy;
  // Centre: the mean depth on the optical axis through the box centre.
  const double cz = sum_z / count;
  const double cx = ((u0 + u1) * 0.5 - K.cx) * cz * ifx;
  const double cy = ((v0 + v1) * 0.5 - K.cy) * cz * ify;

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
  std::uint8_t* D = dist_.data();  // box-relative, stride bw
  if (any_jump) {
    for (int y = 0; y < bh; ++y) {
      const std::size_t frow = static_cast<std::size_t>(y + v0) * W + u0;
      std::uint8_t* d = D + static_cast<std::size_t>(y) * bw;
      for (int x = 0; x < bw; ++x) {
        int best = (F[frow + x] & kJump) ? 0 : 255;
        if (best) {
          if (x > 0) best = std::min(best, d[x - 1] + 1);
          if (y > 0) {
            const std::uint8_t* up = d - bw;
            best = std::min(best, up[x] + 1);
            if (x > 0) best = std::min(best, up[x - 1] + 1);
            if (x < bw - 1) best = std::min(best, up[x + 1] + 1);
          }
        }
        d[x] = static_cast<std::uint8_t>(best);
      }
    }
    for (int y = bh - 1; y >= 0; --y) {
      std::uint8_t* d = D + static_cast<std::size_t>(y) * bw;
      for (int x = bw - 1; x >= 0; --x) {
        int best = d[x];
        if (best) {
          if (x < bw - 1) best = std::min(best, d[x + 1] + 1);
          if (y < bh - 1) {
            const std::uint8_t* dn = d + bw;
            best = std::min(best, dn[x] + 1);
            if (x > 0) best = std::min(best, dn[x - 1] + 1);
            if (x < bw - 1) best = std::min(best, dn[x + 1] + 1);
          }
        }
        d[x] = static_cast<std::uint8_t>(best);
      }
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
    // Row prefix sums into R, then cur = prev + R as one flat (vectorisable) loop.
    double acc[C] = {};
    double* R = row_.data();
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
      double* r = R + static_cast<std::size_t>(x) * C;
      for (int c = 0; c < C; ++c) r[c] = acc[c];
    }
    const std::size_t n = static_cast<std::size_t>(bw) * C;
    const double* p = prev + C;
    double* o = cur + C;
    for (std::size_t j = 0; j < n; ++j) o[j] = p[j] + R[j];
  }

  // 5. Per pixel: silhouette normal, or the box PCA normal (jump pixels are done in step 6).
  const float r = params_.radius_mm;
  const double min_n = params_.min_neighbours;
  int normals = 0, edges = 0, jumps = 0;
  for (int v = v0; v <= v1; ++v) {
    const std::size_t row = static_cast<std::size_t>(v) * W;
    const int y = v - v0;
    for (int u = u0; u <= u1; ++u) {
      const std::size_t i = row + u;
      const std::uint8_t f = F[i];
      if (!(f & kHand)) continue;
      float* n = normals_out + 3 * i;
      if (f & kEdge) {
        ++edges;
        if (edge_out) edge_out[i] = 1;
        if (silhouette_normal(mask, W, H, u, v, n)) ++normals;
        continue;
      }
      if (f & kJump) {
        ++jumps;
        continue;
      }
      const float z = Z[i];
      const int x = u - u0;
      int hu = static_cast<int>(r * K.fx / z + 0.5f), hv = static_cast<int>(r * K.fy / z + 0.5f);
      if (any_jump) {
        const int d = D[static_cast<std::size_t>(y) * bw + x];
        hu = std::min(hu, d);
        hv = std::min(hv, d);
      }
      hu = std::max(hu, 1);
      hv = std::max(hv, 1);
      const int xa = std::max(x - hu, 0), xb = std::min(x + hu, bw - 1) + 1;
      const int ya = std::max(y - hv, 0), yb = std::min(y + hv, bh - 1) + 1;
      const double* a =
          II + static_cast<std::size_t>(ya) * stride + static_cast<std::size_t>(xa) * C;
      const double* b =
          II + static_cast<std::size_t>(ya) * stride + static_cast<std::size_t>(xb) * C;
      const double* c =
          II + static_cast<std::size_t>(yb) * stride + static_cast<std::size_t>(xa) * C;
      const double* e =
          II + static_cast<std::size_t>(yb) * stride + static_cast<std::size_t>(xb) * C;
      double s[C];
      for (int k = 0; k < C; ++k) s[k] = e[k] - b[k] - c[k] + a[k];
      if (!(s[0] >= min_n)) continue;
      const double inv = 1.0 / s[0];
      const double mx = s[1] * inv, my = s[2] * inv, mz = s[3] * inv;
      const Sym3<float> cov{
          static_cast<float>(s[4] * inv - mx * mx), static_cast<float>(s[5] * inv - mx * my),
          static_cast<float>(s[6] * inv - mx * mz), static_cast<float>(s[7] * inv - my * my),
          static_cast<float>(s[8] * inv - my * mz), static_cast<float>(s[9] * inv - mz * mz)};
      float ev[3];
      if (!sym3_smallest_eigenvector(cov, ev)) continue;
      // Toward the camera: n . p < 0 for the pixel's own point p.
      const float pxr = (static_cast<float>(u) - K.cx) * ifx * z;
      const float pyr = (static_cast<float>(v) - K.cy) * ify * z;
      const float dot = ev[0] * pxr + ev[1] * pyr + ev[2] * z;
      const float sgn = dot > 0.f ? -1.f : 1.f;
      n[0] = sgn * ev[0];
      n[1] = sgn * ev[1];
      n[2] = sgn * ev[2];
      ++normals;
    }
  }

  // 6. Jump pixels: the mean of the PCA normals of their 8-neighbours that are neither jump
  //    nor silhouette pixels (those lie on the pixel's own side of the step; see normals.md).
  if (jumps > 0) {
    for (int v = v0; v <= v1; ++v) {
      const std::size_t row = static_cast<std::size_t>(v) * W;
      for (int u = u0; u <= u1; ++u) {
        const std::size_t i = row + u;
        if ((F[i] & (kHand | kEdge | kJump)) != (kHand | kJump)) continue;
        // Jump pixels are never silhouette pixels, so all 8 neighbours are inside the image.
        float sx = 0.f, sy = 0.f, sz = 0.f;
        for (int dv = -1; dv <= 1; ++dv)
          for (int du = -1; du <= 1; ++du) {
            const std::size_t j = i + static_cast<std::ptrdiff_t>(dv) * W + du;
            if ((F[j] & (kHand | kEdge | kJump)) != kHand) continue;
            sx += normals_out[3 * j];
            sy += normals_out[3 * j + 1];
            sz += normals_out[3 * j + 2];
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

  stats_.edge_pixels = edges;
  stats_.jump_pixels = jumps;
  stats_.normals = normals;
  stats_.missing = count - normals;
  return normals;
}

}  // namespace palmtree
