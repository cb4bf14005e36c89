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
  for (const T* r : {r0, r1, r2})
    for (int k = 0; k < 3; ++k) scale = std::fmax(scale, std::fabs(r[k]));
  // |r_i x r_j| is up to scale^2; below rel_eps * scale^2 the rows are (nearly) parallel.
  const T thresh = rel_eps * scale * scale;
  if (!(best > thresh * thresh) || !(scale > T(0))) return false;
  const T inv = T(1) / std::sqrt(best);
  v[0] = c[bi][0] * inv;
  v[1] = c[bi][1] * inv;
  v[2] = c[bi][2] * inv;
  return true;
}

template <typename T>
bool smallest_impl(const Sym3<T>& a, T v[3], T gap_eps, T* lambdas_out) {
  T l[3];
  eigenvalues_impl(a, l);
  if (lambdas_out) {
    lambdas_out[0] = l[0];
    lambdas_out[1] = l[1];
    lambdas_out[2] = l[2];
  }
  if (!std::isfinite(l[0]) || !std::isfinite(l[2]) || !(l[2] > T(0))) return false;
  if (!(l[1] - l[0] > gap_eps * l[2])) return false;
  // Refine the smallest eigenvalue against the other two: the vector is computed from
  // (A - l0 I), whose rank is 2 when l0 is simple.
  return eigenvector_impl(a, l[0], v, T(1e3) * std::numeric_limits<T>::epsilon());
}

}  // namespace

void sym3_eigenvalues(const Sym3<float>& a, float out[3]) { eigenvalues_impl(a, out); }
void sym3_eigenvalues(const Sym3<double>& a, double out[3]) { eigenvalues_impl(a, out); }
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
