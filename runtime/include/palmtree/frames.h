// Local reference frames of the frame conditioned regression forests (FCRF), paper sec. 4-5.
//
// A frame is a rotation R = [x y z] whose columns are the frame's axes expressed in the camera
// frame (x right, y down, z forward, mm). R is orthonormal and right-handed (det R = +1). An
// offset o in camera coordinates is o~ = R^T o in the local frame; a local offset is brought
// back with o = R o~. The frame's origin is the input point p (not stored here).
//
// Every builder returns a valid rotation, never NaN. When the inputs are degenerate (zero or
// parallel vectors, non-finite values) a documented fallback axis is used and `valid` is false,
// so callers can drop the point or keep it knowingly. All builders are equivariant: rotating
// every input vector by Q rotates the frame, R' = Q R (the fallbacks are not).
#pragma once

#include <Eigen/Core>

namespace palmtree {

struct LocalFrame {
  Eigen::Matrix3f R = Eigen::Matrix3f::Identity();  // columns x, y, z in camera coordinates
  bool valid = false;                               // false: a fallback axis was used
};

// The image-plane normal pointing toward the camera: (0, 0, -1) in camera coordinates.
inline Eigen::Vector3f camera_toward() { return {0.0f, 0.0f, -1.0f}; }

// Some unit vector perpendicular to unit vector a (deterministic; picks the camera axis least
// aligned with a). Exact equivariance is not guaranteed: it is only used as a fallback.
Eigen::Vector3f any_perpendicular(const Eigen::Vector3f& a);

// Wrist frame, eq. (9), for silhouette edge points:
//   x = view (the image-plane normal toward the camera, default (0,0,-1)),
//   z = the silhouette normal n_i with its component along x removed, normalised,
//   y = z cross x.
// Fallback (n_i zero or along the view axis): z = any_perpendicular(x), valid = false.
LocalFrame wrist_frame(const Eigen::Vector3f& silhouette_normal,
                       const Eigen::Vector3f& view = camera_toward());

// MCP frame, eq. (10): z = n_i (normalised surface normal), y = normalise(n_i x (wrist - p_i)),
// x = y x z. Fallbacks: n_i zero -> z = (0,0,-1); wrist at p_i or along n_i -> y =
// any_perpendicular(z); both set valid = false.
LocalFrame mcp_frame(const Eigen::Vector3f& surface_normal, const Eigen::Vector3f& p,
                     const Eigen::Vector3f& wrist);

// Palm frame (sec. 4.2): y = normalise(middle_mcp - wrist), z = the palm normal with its
// component along y removed (normalised), x = y x z. Fallbacks: wrist == middle MCP -> y =
// any_perpendicular(z) (or the camera -y axis if the normal is also degenerate); palm normal
// zero or parallel to y -> z = the camera-facing direction orthogonalised against y (then any
// perpendicular); valid = false.
LocalFrame palm_frame(const Eigen::Vector3f& wrist, const Eigen::Vector3f& middle_mcp,
                      const Eigen::Vector3f& palm_normal);

// PIP frame, eq. (11): the palm frame turned in-plane, about its z axis, by angle_rad so that
// its y axis points along the finger's empirical direction. Positive angles turn y toward
// -x (counter-clockwise seen from +z): y' = cos(a) y - sin(a) x. Returns R_palm * Rz(a).
// `valid` is copied from `palm_valid` (false also for a non-finite angle, which maps to 0).
LocalFrame pip_frame(const Eigen::Matrix3f& R_palm, float angle_rad, bool palm_valid = true);

// The in-plane angle (about the palm z axis) of a direction d expressed in palm-frame
// coordinates, such that pip_frame(R_palm, finger_angle(d~)) has y along d's in-plane part:
// atan2(-d~.x, d~.y). Returns 0 for a direction along z (or zero).
float finger_angle(const Eigen::Vector3f& dir_in_palm_frame);

// DIP / TIP frame, eq. (12): y = normalise(parent - grandparent), x = normalise(z_palm x y),
// z = x x y. Note z comes out as MINUS the palm normal's component orthogonal to y (this is the
// paper's formula, kept as written; it is a valid right-handed frame). Fallbacks, valid = false:
// parent == grandparent -> y = any_perpendicular(z_palm) (camera -y if z_palm is zero too);
// y parallel to z_palm or z_palm zero -> x = any_perpendicular(y).
LocalFrame chain_frame(const Eigen::Vector3f& parent, const Eigen::Vector3f& grandparent,
                       const Eigen::Vector3f& palm_normal);

// Closed-form weighted rigid (optionally similarity) fit, Kabsch / Umeyama: finds R (proper
// rotation), t and s minimising sum_i w_i |s R src_i + t - dst_i|^2. With with_scale false,
// s = 1. valid is false (and R = I, t = centroid difference, s = 1) when fewer than 3 points
// have positive weight or the source points are (nearly) collinear, so that R is
// undetermined. rms is the weighted root mean square residual in mm.
struct RigidFit {
  Eigen::Matrix3f R = Eigen::Matrix3f::Identity();
  Eigen::Vector3f t = Eigen::Vector3f::Zero();
  float s = 1.0f;
  float rms = 0.0f;
  bool valid = false;
  Eigen::Vector3f apply(const Eigen::Vector3f& q) const { return s * (R * q) + t; }
};
RigidFit fit_rigid(const Eigen::Vector3f* src, const Eigen::Vector3f* dst, const float* weights,
                   int n, bool with_scale = false);

}  // namespace palmtree
