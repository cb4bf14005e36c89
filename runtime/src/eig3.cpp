// Closed-form symmetric 3x3 eigen solver (see eig3.h).
#include <palmtree/eig3.h>

#include <cmath>
#include <initializer_list>
#include <limits>
#include <utility>

namespace palmtree {
namespace {

template <typename T>
void eigenvalues_impl(const Sym3<T>& a, T out[3]) {
  const T p1 = a.xy * a.xy + a.xz * a.xz + a.yz * a.yz;
  const T q = (a.xx + a.yy + a.zz) / T(3);
  const T dx = a.xx - q, dy = a.yy - q, dz = a.zz - q;
  const T p2 = dx * dx + dy * dy + dz * dz + T(2) * p1;
  if (!(p2 > T(0))) {
    // A = q I (or NaN input, propagated).
    out[0] = out[1] = out[2] = q;
    return;
  }
  if (p1 <= p2 * std::numeric_limits<T>::epsilon() * std::numeric_limits<T>::epsilon()) {
    // Diagonal: sort the diagonal exactly.
    T d[3] = {a.xx, a.yy, a.zz};
    if (d[0] > d[1]) std::swap(d[0], d[1]);
    if (d[1] > d[2]) std::swap(d[1], d[2]);
    if (d[0] > d[1]) std::swap(d[0], d[1]);
    out[0] = d[0];
    out[1] = d[1];
    out[2] = d[2];
    return;
  }
  const T p = std::sqrt(p2 / T(6));
  const T inv = T(1) / p;
  // B = (A - q I) / p; r = det(B) / 2, in [-1, 1] up to rounding.
  const T bxx = dx * inv, byy = dy * inv, bzz = dz * inv;
  const T bxy = a.xy * inv, bxz = a.xz * inv, byz = a.yz * inv;
  T r = (bxx * (byy * bzz - byz * byz) - bxy * (bxy * bzz - byz * bxz) +
         bxz * (bxy * byz - byy * bxz)) /
        T(2);
  r = r < T(-1) ? T(-1) : (r > T(1) ? T(1) : r);
  const T phi = std::acos(r) / T(3);
  constexpr T kTwoThirdsPi = T(2.0943951023931954923);
  const T l2 = q + T(2) * p * std::cos(phi);                 // largest
  const T l0 = q + T(2) * p * std::cos(phi + kTwoThirdsPi);  // smallest
  T l1 = T(3) * q - l2 - l0;
  l1 = l1 < l0 ? l0 : (l1 > l2 ? l2 : l1);
  out[0] = l0;
  out[1] = l1;
  out[2] = l2;
}

template <typename T>
bool eigenvector_impl(const Sym3<T>& a, T lambda, T v[3], T rel_eps) {
  // Rows of M = A - lambda I.
  const T r0[3] = {a.xx - lambda, a.xy, a.xz};
  const T r1[3] = {a.xy, a.yy - lambda, a.yz};
  const T r2[3] = {a.xz, a.yz, a.zz - lambda};
  auto cross = [](const T* p, const T* q, T* o) {
    o[0] = p[1] * q[2] - p[2] * q[1];
    o[1] = p[2] * q[0] - p[0] * q[2];
    o[2] = p[0] * q[1] - p[1] * q[0];
  };
  T c[3][3];
  cross(r0, r1, c[0]);
  cross(r0, r2, c[1]);
  cross(r1, r2, c[2]);
  T best = T(0);
  int bi = 0;
  for (int i = 0; i < 3; ++i) {
    const T n2 = c[i][0] * c[i][0] + c[i][1] * c[i][1] + c[i][2] * c[i][2];
    if (n2 > best) {
      best = n2;
      bi = i;
    }
  }
  T scale = T(0);
  for (const T x : {r0[0], r0[1], r0[2], r1[1], r1[2], r2[2]}) {
    const T ax = x < T(0) ? -x : x;
    scale = ax > scale ? ax : scale;
  }
  // |r_i x r_j| is up to scale^2; below rel_eps * scale^2 the rows are (nearly) parallel.
  const T thresh = rel_eps * scale * scale;
  if (!(best > thresh * thresh) || !(scale > T(0))) return false;
  const T inv = T(1) / std::sqrt(best);
  v[0] = c[bi][0] * inv;
  v[1] = c[bi][1] * inv;
  v[2] = c[bi][2] * inv;
  return true;
}

// Eigenvalues of a positive semi-definite matrix: the smallest by Newton's method on the
// characteristic polynomial g(l) = l^3 - c2 l^2 + c1 l - c0 started at 0. For a PSD matrix 0 is
// at or left of the smallest root, where g is increasing and concave, so the iterates rise
// monotonically to it without overshoot (quadratically once close; when l0 << l1, as for
// surface patches, the first step is already within a few per cent). The other two follow
// from the deflated quadratic. No trigonometric calls.
template <typename T>
void psd_eigenvalues_impl(const Sym3<T>& a, T out[3]) {
  const T c2 = a.xx + a.yy + a.zz;
  const T c1 = a.xx * a.yy - a.xy * a.xy + a.xx * a.zz - a.xz * a.xz + a.yy * a.zz - a.yz * a.yz;
  const T c0 = a.xx * (a.yy * a.zz - a.yz * a.yz) - a.xy * (a.xy * a.zz - a.yz * a.xz) +
               a.xz * (a.xy * a.yz - a.yy * a.xz);
  T l = T(0);
  if (c0 > T(0)) {
    const T tol = T(8) * std::numeric_limits<T>::epsilon() * c2;
    for (int it = 0; it < 48; ++it) {
      const T g = ((l - c2) * l + c1) * l - c0;
      const T dg = (T(3) * l - T(2) * c2) * l + c1;
      if (!(g < T(0)) || !(dg > T(0))) break;
      const T step = g / dg;  // < 0
      l -= step;
      if (!(-step > tol)) break;
    }
  } else if (!(c0 == c0)) {
    l = c0;  // NaN
  }
  const T s = c2 - l, p = c1 - l * s;
  T disc = s * s * T(0.25) - p;
  disc = disc > T(0) ? std::sqrt(disc) : T(0);
  out[0] = l;
  out[1] = s * T(0.5) - disc;
  out[2] = s * T(0.5) + disc;
  if (out[1] < out[0]) out[1] = out[0];
}

template <typename T>
bool smallest_impl(const Sym3<T>& a, T v[3], T gap_eps, T* lambdas_out) {
  T l[3];
  psd_eigenvalues_impl(a, l);
  // Newton is fast and accurate when l0 is well below l1 (surface patches). Near-multiple
  // roots make the polynomial ill-conditioned (Newton stalls about eps^(1/3) short) and a
  // large l0 costs precision in float: there the trigonometric method decides.
  if (!(l[0] < T(0.25) * l[1])) eigenvalues_impl(a, l);
  if (lambdas_out) {
    lambdas_out[0] = l[0];
    lambdas_out[1] = l[1];
    lambdas_out[2] = l[2];
  }
  if (!std::isfinite(l[0]) || !std::isfinite(l[2]) || !(l[2] > T(0))) return false;
  if (!(l[1] - l[0] > gap_eps * l[2])) return false;
  // The vector from the rows of (A - l0 I), whose rank is 2 when l0 is simple.
  return eigenvector_impl(a, l[0], v, T(1e3) * std::numeric_limits<T>::epsilon());
}

template <typename T>
bool smallest_fast_impl(const Sym3<T>& a, T v[3], T gap_eps, T* lambdas_out) {
  // Adjugate (cofactor matrix; symmetric).
  const T c00 = a.yy * a.zz - a.yz * a.yz, c01 = a.xz * a.yz - a.xy * a.zz,
          c02 = a.xy * a.yz - a.xz * a.yy, c11 = a.xx * a.zz - a.xz * a.xz,
          c12 = a.xy * a.xz - a.xx * a.yz, c22 = a.xx * a.yy - a.xy * a.xy;
  const T c2 = a.xx + a.yy + a.zz;
  const T c1 = c00 + c11 + c22;
  const T c0 = a.xx * c00 + a.xy * c01 + a.xz * c02;
  if (!(c2 > T(0)) || !std::isfinite(c2) || !std::isfinite(c1) || !std::isfinite(c0)) return false;
  // Start: the column of the largest diagonal entry.
  T w0, w1, w2;
  if (c00 >= c11 && c00 >= c22) {
    w0 = c00, w1 = c01, w2 = c02;
  } else if (c11 >= c22) {
    w0 = c01, w1 = c11, w2 = c12;
  } else {
    w0 = c02, w1 = c12, w2 = c22;
  }
  // adj / c1 has eigenvalues in [0, 1] and its largest is >= 1/3 (c1 = trace adj), so steps
  // without normalisation neither overflow nor underflow; normalise every 4 steps.
  const T sc = T(1) / c1;
  if (!(sc > T(0)) || !std::isfinite(sc)) return false;
  const T a00 = c00 * sc, a01 = c01 * sc, a02 = c02 * sc, a11 = c11 * sc, a12 = c12 * sc,
          a22 = c22 * sc;
  auto step = [&](int n) {
    for (int k = 0; k < n; ++k) {
      const T x = a00 * w0 + a01 * w1 + a02 * w2;
      const T y = a01 * w0 + a11 * w1 + a12 * w2;
      const T z = a02 * w0 + a12 * w1 + a22 * w2;
      w0 = x, w1 = y, w2 = z;
      if ((k & 3) == 3) {
        const T len2 = w0 * w0 + w1 * w1 + w2 * w2;
        if (!(len2 > T(0))) return false;
        const T inv = T(1) / std::sqrt(len2);
        w0 *= inv, w1 *= inv, w2 *= inv;
      }
    }
    return true;
  };
  {
    // The start column, unit length (its entries are up to c1 in size).
    const T len2 = w0 * w0 + w1 * w1 + w2 * w2;
    if (!(len2 > T(0)) || !std::isfinite(len2)) return false;
    const T inv = T(1) / std::sqrt(len2);
    w0 *= inv, w1 *= inv, w2 *= inv;
  }
  T l[3];
  auto values = [&]() {
    // mu = w^T adj w ~ l1 l2; l0 = det / (l1 l2); l1 + l2 = trace - l0.
    const T mu = w0 * (c00 * w0 + c01 * w1 + c02 * w2) + w1 * (c01 * w0 + c11 * w1 + c12 * w2) +
                 w2 * (c02 * w0 + c12 * w1 + c22 * w2);
    const T l0 = mu > T(0) ? (c0 > T(0) ? c0 / mu : T(0)) : T(0);
    const T s = c2 - l0;
    T disc = s * s - T(4) * mu;
    disc = disc > T(0) ? std::sqrt(disc) : T(0);
    l[0] = l0;
    l[1] = (s - disc) * T(0.5);
    l[2] = (s + disc) * T(0.5);
    if (l[1] < l[0]) l[1] = l[0];
    return mu;
  };
  if (!step(4)) return false;
  const T mu = values();
  // Non-planar neighbourhoods (l0 >= l1 / 4) converge slowly: the reference solver decides.
  if (!(l[0] < T(0.25) * l[1])) return smallest_impl(a, v, gap_eps, lambdas_out);
  if (lambdas_out) {
    lambdas_out[0] = l[0];
    lambdas_out[1] = l[1];
    lambdas_out[2] = l[2];
  }
  if (!(mu > T(0)) || !std::isfinite(l[2])) return false;
  if (!(l[1] - l[0] > gap_eps * l[2])) return false;
  v[0] = w0;
  v[1] = w1;
  v[2] = w2;
  return true;
}

}  // namespace

bool sym3_smallest_eigenvector_fast(const Sym3<float>& a, float v[3], float gap_eps,
                                    float* lambdas_out) {
  return smallest_fast_impl(a, v, gap_eps, lambdas_out);
}
bool sym3_smallest_eigenvector_fast(const Sym3<double>& a, double v[3], double gap_eps,
                                    double* lambdas_out) {
  return smallest_fast_impl(a, v, gap_eps, lambdas_out);
}

void sym3_eigenvalues(const Sym3<float>& a, float out[3]) { eigenvalues_impl(a, out); }
void sym3_eigenvalues(const Sym3<double>& a, double out[3]) { eigenvalues_impl(a, out); }
void sym3_psd_eigenvalues(const Sym3<float>& a, float out[3]) { psd_eigenvalues_impl(a, out); }
void sym3_psd_eigenvalues(const Sym3<double>& a, double out[3]) { psd_eigenvalues_impl(a, out); }
bool sym3_eigenvector(const Sym3<float>& a, float lambda, float v[3], float rel_eps) {
  return eigenvector_impl(a, lambda, v, rel_eps);
}
bool sym3_eigenvector(const Sym3<double>& a, double lambda, double v[3], double rel_eps) {
  return eigenvector_impl(a, lambda, v, rel_eps);
}
bool sym3_smallest_eigenvector(const Sym3<float>& a, float v[3], float gap_eps,
                               float* lambdas_out) {
  return smallest_impl(a, v, gap_eps, lambdas_out);
}
bool sym3_smallest_eigenvector(const Sym3<double>& a, double v[3], double gap_eps,
                               double* lambdas_out) {
  return smallest_impl(a, v, gap_eps, lambdas_out);
}

}  // namespace palmtree
