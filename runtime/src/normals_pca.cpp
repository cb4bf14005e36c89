// PCA surface normals from integral images (see normals.h and docs/normals.md).
#include <palmtree/eig3.h>
#include <palmtree/normals.h>
#include <palmtree/simd.h>

#include <algorithm>
#include <cmath>
#include <cstring>

namespace palmtree {
namespace {

constexpr std::uint8_t kHand = 1;  // mask != 0 and valid depth
constexpr std::uint8_t kEdge = 2;  // silhouette pixel
constexpr std::uint8_t kJump = 4;  // a 4-neighbour hand pixel is across a depth step

inline bool valid_depth(float z) { return z > 0.f && z < 1e30f; }  // false for NaN too

// Steps 2-4 of the batch kernel over four lanes at a time, through a SIMD backend (simd.h).
// The operations and their order are those of the scalar reference, so every backend gives
// the same bits (simd::Scalar is that reference).
struct PcaLanes {
  static constexpr int L = PcaNormals::kBatch;
  static_assert(L % 4 == 0, "batches of whole SIMD groups");
  float cxx[L], cxy[L], cxz[L], cyy[L], cyz[L], czz[L], px[L], py[L], pz[L];
  bool ok[L];
};

template <class B>
void pca_solve(PcaLanes& s, float t, float* out, bool* ok) {
  using f4 = typename B::f4;
  using m4 = typename B::m4;
  constexpr int L = PcaLanes::L;
  const auto c = [](float x) { return B::set1(x); };
  const auto add = [](f4 x, f4 y) { return B::add(x, y); };
  const auto sub = [](f4 x, f4 y) { return B::sub(x, y); };
  const auto mul = [](f4 x, f4 y) { return B::mul(x, y); };
  const auto dot3 = [&](f4 a0, f4 a1, f4 a2, f4 b0, f4 b1, f4 b2) {
    return add(add(mul(a0, b0), mul(a1, b1)), mul(a2, b2));
  };
  const f4 zero = c(0.f), one = c(1.f), vt = c(t);
  // Lane state kept between the two passes (the reference-solver fallback runs in between).
  float r0s[L], r1s[L], r2s[L], w0s[L], w1s[L], w2s[L], l0s[L], l1s[L], l2s[L];
  bool more[L];
  bool any_more = false;
  for (int g = 0; g < L; g += 4) {
    f4 cxx = B::load(s.cxx + g), cxy = B::load(s.cxy + g), cxz = B::load(s.cxz + g),
       cyy = B::load(s.cyy + g), cyz = B::load(s.cyz + g), czz = B::load(s.czz + g);
    const f4 px = B::load(s.px + g), py = B::load(s.py + g), pz = B::load(s.pz + g);
    m4 okl = B::mask_from(s.ok + g);
    // 2. Whitening by the ray noise (PcaNormalParams::ray_noise_ratio): with
    //    M = W^-1/2 = I + t r r^T, M C M = C + t (r q^T + q r^T) + t^2 (r.q) r r^T, q = C r.
    const f4 rl = B::div(one, B::sqrt(dot3(px, py, pz, px, py, pz)));
    const f4 r0 = mul(px, rl), r1 = mul(py, rl), r2 = mul(pz, rl);
    const f4 q0 = dot3(cxx, cxy, cxz, r0, r1, r2);
    const f4 q1 = dot3(cxy, cyy, cyz, r0, r1, r2);
    const f4 q2 = dot3(cxz, cyz, czz, r0, r1, r2);
    const f4 tt = mul(mul(vt, vt), dot3(r0, r1, r2, q0, q1, q2));
    const f4 t2 = mul(vt, c(2.f));
    cxx = add(cxx, add(mul(mul(t2, r0), q0), mul(mul(tt, r0), r0)));
    cxy = add(cxy, add(mul(vt, add(mul(r0, q1), mul(q0, r1))), mul(mul(tt, r0), r1)));
    cxz = add(cxz, add(mul(vt, add(mul(r0, q2), mul(q0, r2))), mul(mul(tt, r0), r2)));
    cyy = add(cyy, add(mul(mul(t2, r1), q1), mul(mul(tt, r1), r1)));
    cyz = add(cyz, add(mul(vt, add(mul(r1, q2), mul(q1, r2))), mul(mul(tt, r1), r2)));
    czz = add(czz, add(mul(mul(t2, r2), q2), mul(mul(tt, r2), r2)));
    B::store(s.cxx + g, cxx);
    B::store(s.cxy + g, cxy);
    B::store(s.cxz + g, cxz);
    B::store(s.cyy + g, cyy);
    B::store(s.cyz + g, cyz);
    B::store(s.czz + g, czz);
    B::store(r0s + g, r0);
    B::store(r1s + g, r1);
    B::store(r2s + g, r2);
    // 3. Smallest eigenvector: power iteration on adj(C) / trace(adj(C)) (as
    //    sym3_smallest_eigenvector_fast in eig3.cpp, four lanes at a time).
    const f4 k00 = sub(mul(cyy, czz), mul(cyz, cyz)), k01 = sub(mul(cxz, cyz), mul(cxy, czz)),
             k02 = sub(mul(cxy, cyz), mul(cxz, cyy)), k11 = sub(mul(cxx, czz), mul(cxz, cxz)),
             k12 = sub(mul(cxy, cxz), mul(cxx, cyz)), k22 = sub(mul(cxx, cyy), mul(cxy, cxy));
    const f4 c2 = add(add(cxx, cyy), czz);
    const f4 c1 = add(add(k00, k11), k22);
    const f4 c0 = dot3(cxx, cxy, cxz, k00, k01, k02);
    okl = B::mand(B::mand(okl, B::mand(B::gt(c2, zero), B::gt(c1, zero))),
                  B::mand(B::lt(c1, c(3e38f)), B::le(c0, c(3e38f))));
    const f4 sc = B::select(okl, B::div(one, c1), zero);
    const f4 a00 = mul(k00, sc), a01 = mul(k01, sc), a02 = mul(k02, sc), a11 = mul(k11, sc),
             a12 = mul(k12, sc), a22 = mul(k22, sc);
    // Start: the column of the largest diagonal entry.
    const m4 p0 = B::mand(B::ge(a00, a11), B::ge(a00, a22));
    const m4 p1 = B::mand(B::mnot(p0), B::ge(a11, a22));
    f4 w0 = B::select(p0, a00, B::select(p1, a01, a02));
    f4 w1 = B::select(p0, a01, B::select(p1, a11, a12));
    f4 w2 = B::select(p0, a02, B::select(p1, a12, a22));
    const auto normalise = [&]() {
      const f4 len2 = dot3(w0, w1, w2, w0, w1, w2);
      const m4 good = B::gt(len2, c(1e-30f));
      okl = B::mand(okl, good);
      const f4 inv = B::select(good, B::div(one, B::sqrt(len2)), one);
      w0 = mul(w0, inv);
      w1 = mul(w1, inv);
      w2 = mul(w2, inv);
    };
    normalise();
    for (int k = 0; k < 4; ++k) {
      const f4 x = dot3(a00, a01, a02, w0, w1, w2);
      const f4 y = dot3(a01, a11, a12, w0, w1, w2);
      const f4 z = dot3(a02, a12, a22, w0, w1, w2);
      w0 = x;
      w1 = y;
      w2 = z;
    }
    normalise();
    // mu = w^T adj w = c1 w^T a w ~ l1 l2; l0 = det / (l1 l2); l1 + l2 = trace - l0.
    const f4 mu = mul(c1, dot3(w0, w1, w2, dot3(a00, a01, a02, w0, w1, w2),
                               dot3(a01, a11, a12, w0, w1, w2), dot3(a02, a12, a22, w0, w1, w2)));
    const m4 mu_pos = B::gt(mu, zero);
    okl = B::mand(okl, mu_pos);
    const f4 e0 =
        B::select(B::mand(mu_pos, B::gt(c0, zero)), B::div(c0, B::select(mu_pos, mu, one)), zero);
    const f4 sum = sub(c2, e0);
    const f4 disc0 = sub(mul(sum, sum), mul(c(4.f), mu));
    const f4 disc = B::select(B::gt(disc0, zero), B::sqrt(disc0), zero);
    const f4 l1a = mul(sub(sum, disc), c(0.5f));
    const f4 l1 = B::select(B::lt(l1a, e0), e0, l1a);
    const f4 l2 = mul(add(sum, disc), c(0.5f));
    const m4 mo = B::mand(okl, B::mnot(B::lt(e0, mul(c(0.25f), l1))));
    any_more = any_more || B::any(mo);
    B::mask_store(more + g, mo);
    B::mask_store(s.ok + g, okl);
    B::store(w0s + g, w0);
    B::store(w1s + g, w1);
    B::store(w2s + g, w2);
    B::store(l0s + g, e0);
    B::store(l1s + g, l1);
    B::store(l2s + g, l2);
  }
  if (any_more) {
    // Non-planar neighbourhoods (l0 >= l1 / 4) converge slowly: the reference solver, lane by
    // lane (the other lanes are left exactly as they are).
    for (int l = 0; l < L; ++l) {
      if (!more[l]) continue;
      const Sym3<float> cv{s.cxx[l], s.cxy[l], s.cxz[l], s.cyy[l], s.cyz[l], s.czz[l]};
      float e[3] = {0.f, 0.f, 0.f}, lam[3] = {0.f, 0.f, 0.f};
      s.ok[l] = sym3_smallest_eigenvector(cv, e, 1e-4f, lam);
      w0s[l] = e[0];
      w1s[l] = e[1];
      w2s[l] = e[2];
      l0s[l] = lam[0];
      l1s[l] = lam[1];
      l2s[l] = lam[2];
    }
  }
  // 4. Back from the whitened space (n = M u), unit length, toward the camera.
  for (int g = 0; g < L; g += 4) {
    const f4 w0 = B::load(w0s + g), w1 = B::load(w1s + g), w2 = B::load(w2s + g);
    const f4 r0 = B::load(r0s + g), r1 = B::load(r1s + g), r2 = B::load(r2s + g);
    const f4 l0 = B::load(l0s + g), l1 = B::load(l1s + g), l2 = B::load(l2s + g);
    m4 okl = B::mand(B::mask_from(s.ok + g),
                     B::mand(B::lt(l2, c(3e38f)), B::gt(sub(l1, l0), mul(c(1e-4f), l2))));
    const f4 d = mul(vt, dot3(r0, r1, r2, w0, w1, w2));
    const f4 e0 = add(w0, mul(d, r0)), e1 = add(w1, mul(d, r1)), e2 = add(w2, mul(d, r2));
    const f4 len = B::sqrt(dot3(e0, e1, e2, e0, e1, e2));
    okl = B::mand(okl, B::gt(len, c(1e-6f)));
    const f4 inv = B::select(okl, B::div(one, len), zero);
    const f4 dot = dot3(e0, e1, e2, B::load(s.px + g), B::load(s.py + g), B::load(s.pz + g));
    const f4 sgn = B::select(B::gt(dot, zero), B::neg(inv), inv);
    float n0[4], n1[4], n2[4];
    B::store(n0, mul(sgn, e0));
    B::store(n1, mul(sgn, e1));
    B::store(n2, mul(sgn, e2));
    B::mask_store(ok + g, okl);
    for (int l = 0; l < 4; ++l) {
      out[3 * (g + l)] = n0[l];
      out[3 * (g + l) + 1] = n1[l];
      out[3 * (g + l) + 2] = n2[l];
    }
  }
}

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
         p.ray_noise_ratio <= 1e4f && p.max_half_window >= 2 && p.max_half_window <= 255;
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
  flags_v0_ = flags_v1_ = flags_w_ = 0;
  dist_.assign(n, 0);
  // The rows a window of compute_rows() reaches: a PCA row's (2 max + 2) and the two rows
  // around a jump pixel's row.
  ring_rows_ = std::min(max_height + 1, 2 * p.max_half_window + 4);
  ring_.assign(static_cast<std::size_t>(max_width + 1) * ring_rows_ * kChannels, 0.0);
  built_ = 0;
  ready_ = true;
  return true;
}

bool PcaNormals::set_params(const PcaNormalParams& p) {
  // The ring was sized for the init's max_half_window.
  if (!valid(p) || std::min(max_h_ + 1, 2 * p.max_half_window + 4) > ring_rows_) return false;
  params_ = p;
  return true;
}

int PcaNormals::compute(const DepthView& depth, const std::uint8_t* mask, float* normals_out,
                        std::uint8_t* edge_out, int stride) {
  if (!normals_out || (stride != 3 && stride != 4) || !prepare(depth, mask)) {
    stats_ = {};
    return -1;
  }
  const int got = compute_rows(0, fr_.h, normals_out, edge_out, stride);
  stats_.normals = got;
  stats_.missing = stats_.mask_pixels - got;
  return got;
}

bool PcaNormals::prepare(const DepthView& depth, const std::uint8_t* mask, int row0, int row1) {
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
  // The rows to read: the caller's (clamped), the rest of the flags kept zero (the rows the
  // last frame set outside them cleared; all of them after a change of width).
  int ra = 0, rb = H;
  if (row1 >= 0) {
    ra = std::clamp(row0, 0, H);
    rb = std::clamp(row1, ra, H);
  }
  if (flags_w_ != W) {
    flags_v0_ = 0;
    flags_v1_ = max_h_;  // (max_h_ rows of any width <= max_w_ lie inside the buffer)
    flags_w_ = W;
  }
  auto clear_rows = [&](int a, int b) {
    if (a < b)
      std::fill(F + static_cast<std::size_t>(a) * W, F + static_cast<std::size_t>(b) * W,
                std::uint8_t{0});
  };
  clear_rows(flags_v0_, std::min(flags_v1_, ra));
  clear_rows(std::max(flags_v0_, rb), flags_v1_);
  flags_v0_ = ra;
  flags_v1_ = rb;

  // 1. Hand pixels, their bounding box and the depth centroid (for centring the moments).
  int u0 = W, u1 = -1, v0 = H, v1 = -1, count = 0;
  double sum_z = 0.0;
  for (int v = ra; v < rb; ++v) {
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
    // d + 1, saturating at 255 (branch-free).
    auto inc = [](std::uint8_t m) { return static_cast<std::uint8_t>(m + (m < 255)); };
    // d[x] = min(d[x], min(n[x - 1], n[x], n[x + 1]) + 1) over a neighbouring row n: the row's
    // ends apart, so that the interior loop has no branch and vectorises (u8 lanes).
    auto relax_row = [&](std::uint8_t* d, const std::uint8_t* n) {
      if (bw == 1) {
        d[0] = std::min(d[0], inc(n[0]));
        return;
      }
      d[0] = std::min(d[0], inc(std::min(n[0], n[1])));
      for (int x = 1; x < bw - 1; ++x)
        d[x] = std::min(d[x], inc(std::min(n[x - 1], std::min(n[x], n[x + 1]))));
      d[bw - 1] = std::min(d[bw - 1], inc(std::min(n[bw - 2], n[bw - 1])));
    };
    // Forward pass: d = min(self, the three neighbours above + 1, left + 1). The row above is
    // taken first over the whole row (vectorisable), then the left neighbour in one sweep;
    // the same values as the classic raster order.
    for (int y = 0; y < bh; ++y) {
      const std::uint8_t* frow = F + static_cast<std::size_t>(y + v0) * W + u0;
      std::uint8_t* d = D + static_cast<std::size_t>(y) * bw;
      for (int x = 0; x < bw; ++x) d[x] = (frow[x] & kJump) ? 0 : 255;
      if (y > 0) relax_row(d, d - bw);
      for (int x = 1; x < bw; ++x) d[x] = std::min(d[x], inc(d[x - 1]));
    }
    // Backward pass, mirrored: the three neighbours below, then the right neighbour.
    for (int y = bh - 1; y >= 0; --y) {
      std::uint8_t* d = D + static_cast<std::size_t>(y) * bw;
      if (y < bh - 1) relax_row(d, d + bw);
      for (int x = bw - 2; x >= 0; --x) d[x] = std::min(d[x], inc(d[x + 1]));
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

// Integral image rows of the centred moments over hand pixels that are not jump pixels: row y
// (box-relative) sums box rows < y and columns < x at [x * kChannels]. Double precision: box
// sums are differences of large totals. Rows are built in order from the box's top (row 0: all
// zero), each from the row above, so a row's bits never depend on where a call started.
void PcaNormals::integrate_to(int y_last) {
  constexpr int C = kChannels;
  const Frame& f = fr_;
  const std::size_t stride = static_cast<std::size_t>(f.bw + 1) * C;
  const float ifx = 1.f / f.K.fx, ify = 1.f / f.K.fy;
  const std::uint8_t* F = flags_.data();
  for (; built_ <= y_last; ++built_) {
    double* cur = ring_.data() + static_cast<std::size_t>(built_ % ring_rows_) * stride;
    if (built_ == 0) {
      std::fill(cur, cur + stride, 0.0);
      continue;
    }
    const int y = built_ - 1;  // the box row this integral row adds
    const double* prev = ring_.data() + static_cast<std::size_t>(y % ring_rows_) * stride;
    const int v = y + f.v0;
    const std::size_t frow = static_cast<std::size_t>(v) * f.w + f.u0;
    for (int c = 0; c < C; ++c) cur[c] = 0.0;
    // Running row sums added to the row above, one pass.
    double acc[C] = {};
    const float fy_row = (static_cast<float>(v) - f.K.cy) * ify;
    for (int x = 0; x < f.bw; ++x) {
      const std::uint8_t fl = F[frow + x];
      if ((fl & (kHand | kJump)) == kHand) {
        const float z = f.depth[frow + x];
        const double px = (static_cast<float>(x + f.u0) - f.K.cx) * ifx * z - f.cx;
        const double py = fy_row * z - f.cy;
        const double pz = z - f.cz;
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
}

const double* PcaNormals::ring_row(int y) const {
  return ring_.data() + static_cast<std::size_t>(y % ring_rows_) * (fr_.bw + 1) * kChannels;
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
  const double min_n = static_cast<double>(params_.min_neighbours);
  PcaLanes lanes;
  float *cxx = lanes.cxx, *cxy = lanes.cxy, *cxz = lanes.cxz, *cyy = lanes.cyy, *cyz = lanes.cyz,
        *czz = lanes.czz, *px = lanes.px, *py = lanes.py, *pz = lanes.pz;
  bool* okl = lanes.ok;
  // 1. Box sums and the centred covariance (double: the box sums are differences of totals).
  for (int l = 0; l < L; ++l) {
    const int k = l < n ? l : 0;
    const int u = us[k], v = vs[k];
    const float z = f.depth[static_cast<std::size_t>(v) * f.w + u];
    const int x = u - f.u0, y = v - f.v0;
    const int cap = params_.max_half_window;
    int hu = std::min(pca_half_window(r, K.fx, z), cap),
        hv = std::min(pca_half_window(r, K.fy, z), cap);
    if (f.any_jump) {
      const int d = dist_[static_cast<std::size_t>(y) * f.bw + x];
      hu = std::min(hu, d);
      hv = std::min(hv, d);
    }
    hu = std::max(hu, 1);
    hv = std::max(hv, 1);
    const int xa = std::max(x - hu, 0), xb = std::min(x + hu, f.bw - 1) + 1;
    const int ya = std::max(y - hv, 0), yb = std::min(y + hv, f.bh - 1) + 1;
    const double* top = ring_row(ya);
    const double* bottom = ring_row(yb);
    const double* pa = top + static_cast<std::size_t>(xa) * C;
    const double* pb = top + static_cast<std::size_t>(xb) * C;
    const double* pc = bottom + static_cast<std::size_t>(xa) * C;
    const double* pe = bottom + static_cast<std::size_t>(xb) * C;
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
  const float t = 1.f / std::sqrt(1.f + params_.ray_noise_ratio) - 1.f;  // 0 for plain PCA
  if (params_.scalar_kernels)
    pca_solve<simd::Scalar>(lanes, t, out, ok);
  else
    pca_solve<simd::Native>(lanes, t, out, ok);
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

int PcaNormals::compute_rows(int y0, int y1, float* normals_out, std::uint8_t* edge_out, int stride,
                             bool zeroed) {
  const Frame& f = fr_;
  if (!prepared_ || !normals_out || y0 < 0 || y1 > f.h || y0 > y1 || (stride != 3 && stride != 4))
    return -1;
  const int W = f.w;
  const std::size_t S = static_cast<std::size_t>(stride);
  if (!zeroed) {
    const std::size_t first = static_cast<std::size_t>(y0) * W,
                      last = static_cast<std::size_t>(y1) * W;
    std::fill(normals_out + S * first, normals_out + S * last, 0.f);
    if (edge_out) std::fill(edge_out + first, edge_out + last, std::uint8_t{0});
  }
  if (f.bw == 0) return 0;
  const std::uint8_t* F = flags_.data();
  const int va = std::max(y0, f.v0), vb = std::min(y1, f.v0 + f.bh);  // rows [va, vb)
  if (va >= vb) return 0;
  const int ua = f.u0, ub = f.u0 + f.bw;
  const int cap = params_.max_half_window;
  int normals = 0;
  // The integral rows a PCA window of frame row v reaches (box rows up to v - v0 + cap + 1).
  built_ = 0;
  auto integrate_for = [&](int v) { integrate_to(std::min(v - f.v0 + cap + 1, f.bh)); };
  // PCA normals in batches of kBatch pixels (of at most two neighbouring rows: the ring holds
  // both rows' windows).
  int bu[kBatch], bv[kBatch], nb = 0;
  auto flush = [&]() {
    float out[3 * kBatch];
    bool ok[kBatch];
    pca_batch(bu, bv, nb, out, ok);
    for (int l = 0; l < nb; ++l) {
      if (!ok[l]) continue;
      float* n = normals_out + S * (static_cast<std::size_t>(bv[l]) * W + bu[l]);
      n[0] = out[3 * l];
      n[1] = out[3 * l + 1];
      n[2] = out[3 * l + 2];
      ++normals;
    }
    nb = 0;
  };
  // Jump pixels of row v: the normalised mean of the PCA normals of their 8-neighbours that
  // are neither jump nor silhouette pixels (those lie on the pixel's own side of the step; see
  // normals.md). Run once rows v - 1 .. v + 1 have their PCA normals; neighbours in rows
  // outside [y0, y1) are recomputed (same function, same bits), so the result does not depend
  // on how the rows are split.
  auto jump_row = [&](int v) {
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
            q[0] = normals_out[S * j];
            q[1] = normals_out[S * j + 1];
            q[2] = normals_out[S * j + 2];
          } else if (!pca_normal(u + du, v + dv, q)) {
            continue;
          }
          sx += q[0];
          sy += q[1];
          sz += q[2];
        }
      const float len = std::sqrt(sx * sx + sy * sy + sz * sz);
      if (!(len > 1e-3f)) continue;
      float* n = normals_out + S * i;
      n[0] = sx / len;
      n[1] = sy / len;
      n[2] = sz / len;
      ++normals;
    }
  };
  // Silhouette normals and box PCA normals row by row, each row's jump pixels one row behind.
  bool jumps_above = false;  // row v - 1 has jump pixels
  for (int v = va; v < vb; ++v) {
    if (nb > 0 && bv[0] < v - 1) flush();  // (its windows leave the ring as row v's come in)
    integrate_for(v);
    bool jumps = false;
    const std::size_t row = static_cast<std::size_t>(v) * W;
    for (int u = ua; u < ub; ++u) {
      const std::size_t i = row + u;
      const std::uint8_t fl = F[i];
      if (!(fl & kHand)) continue;
      float* n = normals_out + S * i;
      if (fl & kEdge) {
        if (edge_out) edge_out[i] = 1;
        if (silhouette_normal(f.mask, W, f.h, u, v, n)) ++normals;
        continue;
      }
      if (fl & kJump) {
        jumps = true;
        continue;
      }
      bu[nb] = u;
      bv[nb] = v;
      if (++nb == kBatch) flush();
    }
    if (jumps_above) {
      if (nb > 0) flush();  // row v's normals, which row v - 1's jump pixels read
      jump_row(v - 1);
    }
    jumps_above = jumps;
  }
  if (nb > 0) flush();
  if (jumps_above) {
    integrate_for(vb);  // the row below, recomputed when it is outside [y0, y1)
    jump_row(vb - 1);
  }
  return normals;
}

}  // namespace palmtree
