#include <palmtree/frames.h>

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>

namespace palmtree {
namespace {

constexpr float kMinNorm = 1e-6f;

// Normalises v into out; false (out untouched) if v is zero or not finite.
bool normalize_into(const Eigen::Vector3f& v, Eigen::Vector3f& out) {
  const float n2 = v.squaredNorm();
  if (!(n2 > kMinNorm * kMinNorm) || !std::isfinite(n2)) return false;
  out = v / std::sqrt(n2);
  return true;
}

LocalFrame from_columns(const Eigen::Vector3f& x, const Eigen::Vector3f& y,
                        const Eigen::Vector3f& z, bool valid) {
  LocalFrame f;
  f.R.col(0) = x;
  f.R.col(1) = y;
  f.R.col(2) = z;
  f.valid = valid;
  return f;
}

}  // namespace

Eigen::Vector3f any_perpendicular(const Eigen::Vector3f& a) {
  // Cross with the camera axis least aligned with a.
  const Eigen::Vector3f ab = a.cwiseAbs();
  Eigen::Vector3f e = Eigen::Vector3f::Zero();
  if (ab.x() <= ab.y() && ab.x() <= ab.z()) {
    e.x() = 1.0f;
  } else if (ab.y() <= ab.z()) {
    e.y() = 1.0f;
  } else {
    e.z() = 1.0f;
  }
  Eigen::Vector3f out;
  if (!normalize_into(a.cross(e), out)) return {1.0f, 0.0f, 0.0f};
  return out;
}

LocalFrame wrist_frame(const Eigen::Vector3f& silhouette_normal, const Eigen::Vector3f& view) {
  bool valid = true;
  Eigen::Vector3f x;
  if (!normalize_into(view, x)) {
    x = camera_toward();
    valid = false;
  }
  Eigen::Vector3f z;
  const Eigen::Vector3f n =
      silhouette_normal.allFinite() ? silhouette_normal : Eigen::Vector3f::Zero();
  // Require a clear in-plane component (at least ~0.1 % of the vector).
  const Eigen::Vector3f inplane = n - n.dot(x) * x;
  if (!(inplane.squaredNorm() > 1e-6f * n.squaredNorm()) || !normalize_into(inplane, z)) {
    z = any_perpendicular(x);
    valid = false;
  }
  const Eigen::Vector3f y = z.cross(x);
  return from_columns(x, y, z, valid);
}

LocalFrame mcp_frame(const Eigen::Vector3f& surface_normal, const Eigen::Vector3f& p,
                     const Eigen::Vector3f& wrist) {
  bool valid = true;
  Eigen::Vector3f z;
  if (!normalize_into(surface_normal, z)) {
    z = camera_toward();
    valid = false;
  }
  const Eigen::Vector3f d =
      (wrist - p).allFinite() ? Eigen::Vector3f(wrist - p) : Eigen::Vector3f::Zero();
  Eigen::Vector3f y;
  const Eigen::Vector3f c = z.cross(d);
  // The wrist direction must make a clear angle (> ~0.06 deg) with the normal.
  if (!(c.squaredNorm() > 1e-6f * d.squaredNorm()) || !normalize_into(c, y)) {
    y = any_perpendicular(z);
    valid = false;
  }
  const Eigen::Vector3f x = y.cross(z);
  return from_columns(x, y, z, valid);
}

LocalFrame palm_frame(const Eigen::Vector3f& wrist, const Eigen::Vector3f& middle_mcp,
                      const Eigen::Vector3f& palm_normal) {
  bool valid = true;
  Eigen::Vector3f nz;
  const bool have_normal = normalize_into(palm_normal, nz);
  Eigen::Vector3f y;
  const Eigen::Vector3f d = middle_mcp - wrist;
  if (!d.allFinite() || !normalize_into(d, y)) {
    y = have_normal ? any_perpendicular(nz) : Eigen::Vector3f(0.0f, -1.0f, 0.0f);
    valid = false;
  }
  Eigen::Vector3f z;
  bool z_ok = false;
  if (have_normal) {
    const Eigen::Vector3f zo = nz - nz.dot(y) * y;
    z_ok = zo.squaredNorm() > 1e-6f && normalize_into(zo, z);
  }
  if (!z_ok) {
    valid = false;
    const Eigen::Vector3f t = camera_toward();
    const Eigen::Vector3f zo = t - t.dot(y) * y;
    if (!(zo.squaredNorm() > 1e-6f) || !normalize_into(zo, z)) z = any_perpendicular(y);
  }
  const Eigen::Vector3f x = y.cross(z);
  return from_columns(x, y, z, valid);
}

LocalFrame pip_frame(const Eigen::Matrix3f& R_palm, float angle_rad, bool palm_valid) {
  bool valid = palm_valid;
  if (!std::isfinite(angle_rad)) {
    angle_rad = 0.0f;
    valid = false;
  }
  LocalFrame f;
  if (!R_palm.allFinite()) {
    f.valid = false;
    return f;
  }
  const float c = std::cos(angle_rad);
  const float s = std::sin(angle_rad);
  Eigen::Matrix3f Rz;
  Rz << c, -s, 0.0f, s, c, 0.0f, 0.0f, 0.0f, 1.0f;
  f.R = R_palm * Rz;
  f.valid = valid;
  return f;
}

float finger_angle(const Eigen::Vector3f& d) {
  if (!d.allFinite() || !(d.x() * d.x() + d.y() * d.y() > 1e-12f)) return 0.0f;
  return std::atan2(-d.x(), d.y());
}

LocalFrame chain_frame(const Eigen::Vector3f& parent, const Eigen::Vector3f& grandparent,
                       const Eigen::Vector3f& palm_normal) {
  bool valid = true;
  Eigen::Vector3f zp;
  const bool have_normal = normalize_into(palm_normal, zp);
  Eigen::Vector3f y;
  const Eigen::Vector3f d = parent - grandparent;
  if (!d.allFinite() || !normalize_into(d, y)) {
    y = have_normal ? any_perpendicular(zp) : Eigen::Vector3f(0.0f, -1.0f, 0.0f);
    valid = false;
  }
  Eigen::Vector3f x;
  const Eigen::Vector3f c = have_normal ? Eigen::Vector3f(zp.cross(y)) : Eigen::Vector3f::Zero();
  if (!(c.squaredNorm() > 1e-6f) || !normalize_into(c, x)) {
    x = any_perpendicular(y);
    valid = false;
  }
  const Eigen::Vector3f z = x.cross(y);
  return from_columns(x, y, z, valid);
}

RigidFit fit_rigid(const Eigen::Vector3f* src, const Eigen::Vector3f* dst, const float* weights,
                   int n, bool with_scale) {
  RigidFit fit;
  if (src == nullptr || dst == nullptr || n <= 0) return fit;
  double wsum = 0.0;
  int npos = 0;
  Eigen::Vector3d cs = Eigen::Vector3d::Zero();
  Eigen::Vector3d cd = Eigen::Vector3d::Zero();
  for (int i = 0; i < n; ++i) {
    const double w = weights ? static_cast<double>(weights[i]) : 1.0;
    if (!(w > 0.0) || !std::isfinite(w) || !src[i].allFinite() || !dst[i].allFinite()) continue;
    wsum += w;
    ++npos;
    cs += w * src[i].cast<double>();
    cd += w * dst[i].cast<double>();
  }
  if (npos == 0) return fit;
  cs /= wsum;
  cd /= wsum;
  fit.t = (cd - cs).cast<float>();
  if (npos < 3) return fit;

  Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
  double var_src = 0.0;
  for (int i = 0; i < n; ++i) {
    const double w = weights ? static_cast<double>(weights[i]) : 1.0;
    if (!(w > 0.0) || !std::isfinite(w) || !src[i].allFinite() || !dst[i].allFinite()) continue;
    const Eigen::Vector3d a = src[i].cast<double>() - cs;
    const Eigen::Vector3d b = dst[i].cast<double>() - cd;
    H += w * b * a.transpose();  // dst x src^T, so that R = U D V^T maps src onto dst
    var_src += w * a.squaredNorm();
  }
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d S = svd.singularValues();
  if (!(S(0) > 0.0) || !(S(1) > 1e-9 * S(0)) || !(var_src > 0.0)) return fit;
  const Eigen::Matrix3d U = svd.matrixU();
  const Eigen::Matrix3d V = svd.matrixV();
  Eigen::Vector3d D(1.0, 1.0, (U * V.transpose()).determinant() < 0.0 ? -1.0 : 1.0);
  const Eigen::Matrix3d R = U * D.asDiagonal() * V.transpose();
  double s = 1.0;
  if (with_scale) s = S.dot(D) / var_src;
  if (!(s > 0.0) || !std::isfinite(s)) return fit;
  const Eigen::Vector3d t = cd - s * R * cs;
  double err = 0.0;
  for (int i = 0; i < n; ++i) {
    const double w = weights ? static_cast<double>(weights[i]) : 1.0;
    if (!(w > 0.0) || !std::isfinite(w) || !src[i].allFinite() || !dst[i].allFinite()) continue;
    err += w * (s * R * src[i].cast<double>() + t - dst[i].cast<double>()).squaredNorm();
  }
  fit.R = R.cast<float>();
  fit.t = t.cast<float>();
  fit.s = static_cast<float>(s);
  fit.rms = static_cast<float>(std::sqrt(err / wsum));
  fit.valid = true;
  return fit;
}

}  // namespace palmtree
