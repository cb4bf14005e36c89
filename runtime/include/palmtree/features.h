// Frame conditioned random difference features (paper sec. 3.1-3.2).
//
// The features probe 3D positions q_j = p + R delta_j, j = 1, 2: p is the input point
// (camera frame, mm), R = [x y z] its local frame (see frames.h) and delta_j a metric offset in
// mm expressed in the local frame. Each q_j is projected with the full-image intrinsics and
// rounded to the nearest pixel (floor(u + 0.5)).
//
//  * normal difference  f = n(q1) . n(q2)  in [-1, 1]: invariant to rigid motions of the
//    scene when R moves with it (R' = Q R).
//    A probe MISSES when it projects outside the buffers, lies less than kMinProbeDepth in
//    front of the camera, hits a pixel whose mask is zero (if a mask is given) or whose normal
//    is zero (|n|^2 < 0.25). If either probe misses, f = kNormalMiss = 2.0 (outside [-1, 1],
//    so one threshold separates "off the hand" from every real value).
//  * normal direction  f = n(q1) . (R delta2) / |delta2|  in [-1, 1]: the cosine of the angle
//    between the normal at q1 and a direction fixed in the local frame (delta2 is read as a
//    direction there, not probed). Invariant to rigid motions of the scene when R moves with
//    it, like the normal difference, but it also tells which way the surface at q1 faces in
//    the hand's frame, which n(q1) . n(q2) cannot. Misses (kNormalMiss) by the normal
//    difference's rules applied to q1 alone, and when delta2 = 0.
//  * depth difference  f = d(q1) - d(q2)  (Shotton et al., the paper's baseline) where d is
//    the measured depth at the probe's pixel; a missing probe (same rules, with depth 0 instead
//    of a zero normal) reads the background depth p.z + kDepthBackgroundOffset (1000 mm), so
//    the feature stays translation invariant along the camera axis. It is NOT invariant to
//    rotations: the measured depth of a surface point changes when the surface turns.
//
// Never reads out of bounds: a missing probe reads element 0 and the result is selected away.
#pragma once

#include <palmtree/types.h>

#include <Eigen/Core>
#include <cmath>
#include <cstddef>
#include <cstdint>

namespace palmtree {

enum class FeatureKind : std::uint8_t {
  kNormalDifference = 0,
  kDepthDifference = 1,
  kNormalDirection = 2,
};

// The split features a forest or a pose model was trained with: one kind, or two (kMixed:
// normal and depth differences, kDirectionDepth: normal directions and depth differences;
// every candidate split draws its kind, each node still holds one FeatureKind). Model files
// store this byte. kNormal and kDepth equal the FeatureKind they stand for; kDirection (3)
// stands for FeatureKind::kNormalDirection (2).
enum class SplitFeatures : std::uint8_t {
  kNormal = 0,
  kDepth = 1,
  kMixed = 2,
  kDirection = 3,
  kDirectionDepth = 4,
};
inline constexpr std::uint8_t kMaxSplitFeatures = 4;  // the largest valid SplitFeatures value
inline constexpr SplitFeatures split_features(FeatureKind k) {
  return k == FeatureKind::kDepthDifference   ? SplitFeatures::kDepth
         : k == FeatureKind::kNormalDirection ? SplitFeatures::kDirection
                                              : SplitFeatures::kNormal;
}
inline constexpr const char* split_features_name(SplitFeatures f) {
  return f == SplitFeatures::kNormal           ? "normal"
         : f == SplitFeatures::kDepth          ? "depth"
         : f == SplitFeatures::kMixed          ? "mixed"
         : f == SplitFeatures::kDirection      ? "direction"
         : f == SplitFeatures::kDirectionDepth ? "direction-depth"
                                               : "unknown";
}

inline constexpr float kNormalMiss = 2.0f;
inline constexpr float kDepthBackgroundOffset = 1000.0f;  // mm behind the input point
inline constexpr float kMinProbeDepth = 1.0f;             // mm

// What the features read. The buffers may be a crop of the full image: buffer pixel (i, j)
// is image pixel (u0 + i, v0 + j). K is the full image's intrinsics (used to project).
struct FeatureContext {
  Intrinsics K{};
  int u0 = 0, v0 = 0;                  // crop origin in the full image
  int width = 0, height = 0;           // buffer size
  const float* depth = nullptr;        // width * height, mm, 0 = none (depth feature)
  const float* normals = nullptr;      // normal_stride floats a pixel: unit, toward the camera
  int normal_stride = 3;               // 3 (packed normals) or 4 (the normals of probe texels)
  const std::uint8_t* mask = nullptr;  // optional, width * height, nonzero = usable pixel
  // Optional: the probe texels of these buffers (see probe_texel), 4 floats per pixel of this
  // (possibly cropped) buffer, width * height texels, made from these same buffers. When
  // set, flat_forest.h's batch traversal reads them (one 16-byte load per probe, SIMD lanes);
  // the single-point functions here ignore them. Both give the same values.
  const float* texels = nullptr;
  // The hand's scale, for the stages of a scale-normalised model (PoseModelView::scale_norm;
  // 1 otherwise). The features ignore it: pipeline.h's stage functions divide their input
  // points by it before the forests probe and vote, and multiply the votes back. A point p / s
  // projects to the pixel of p, so a probe offset delta from p / s reads the pixel that
  // s * delta from p reads: offsets and votes are in units of the hand's scale.
  float scale = 1.0f;

  // The whole image of a DepthView (crop = full image).
  static FeatureContext full(const DepthView& d, const float* normals,
                             const std::uint8_t* mask = nullptr);
  // Buffer sizes positive and the buffer the feature kind reads present.
  bool ok(FeatureKind kind) const;
};

// One probe: the buffer index it reads (0 when it misses) and whether it hit the buffers.
struct ProbePixel {
  int index;
  bool inside;
};

// q = p + R delta, component i as p_i + (R_i0 d_0 + (R_i1 d_1 + R_i2 d_2)): the order of
// Eigen's fixed-size product (measured bit for bit), written out so that the SIMD traversal
// (runtime/src/traversal_kernel.h) repeats it exactly, lane by lane, on every architecture.
inline Eigen::Vector3f probe_point(const Eigen::Vector3f& p, const Eigen::Matrix3f& R,
                                   const float* d) {
  Eigen::Vector3f q;
  for (int i = 0; i < 3; ++i) q[i] = p[i] + (R(i, 0) * d[0] + (R(i, 1) * d[1] + R(i, 2) * d[2]));
  return q;
}

inline ProbePixel probe_pixel(const FeatureContext& c, const Eigen::Vector3f& q) {
  const bool front = q.z() >= kMinProbeDepth;
  const float iz = front ? 1.0f / q.z() : 0.0f;
  // Buffer-relative coordinates, shifted by +0.5 so that truncation rounds to nearest.
  const float fu = c.K.fx * q.x() * iz + c.K.cx - static_cast<float>(c.u0) + 0.5f;
  const float fv = c.K.fy * q.y() * iz + c.K.cy - static_cast<float>(c.v0) + 0.5f;
  const bool inside = front && fu >= 0.0f && fv >= 0.0f && fu < static_cast<float>(c.width) &&
                      fv < static_cast<float>(c.height);
  const int iu = static_cast<int>(inside ? fu : 0.0f);
  const int iv = static_cast<int>(inside ? fv : 0.0f);
  return {iv * c.width + iu, inside};
}

// n(q1) . n(q2), or kNormalMiss. Requires c.ok(FeatureKind::kNormalDifference).
inline float normal_difference(const FeatureContext& c, const Eigen::Vector3f& p,
                               const Eigen::Matrix3f& R, const float* delta1, const float* delta2) {
  const Eigen::Vector3f q1 = probe_point(p, R, delta1);
  const Eigen::Vector3f q2 = probe_point(p, R, delta2);
  const ProbePixel a = probe_pixel(c, q1);
  const ProbePixel b = probe_pixel(c, q2);
  const float* na = c.normals + static_cast<std::ptrdiff_t>(c.normal_stride) * a.index;
  const float* nb = c.normals + static_cast<std::ptrdiff_t>(c.normal_stride) * b.index;
  const float aa = na[0] * na[0] + na[1] * na[1] + na[2] * na[2];
  const float bb = nb[0] * nb[0] + nb[1] * nb[1] + nb[2] * nb[2];
  bool hit = a.inside && b.inside && aa >= 0.25f && bb >= 0.25f;
  if (c.mask != nullptr) hit = hit && c.mask[a.index] != 0 && c.mask[b.index] != 0;
  const float dot = na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2];
  return hit ? dot : kNormalMiss;
}

// R delta, component i as R_i0 d_0 + (R_i1 d_1 + R_i2 d_2): probe_point's order without p.
inline Eigen::Vector3f rotate_offset(const Eigen::Matrix3f& R, const float* d) {
  Eigen::Vector3f r;
  for (int i = 0; i < 3; ++i) r[i] = R(i, 0) * d[0] + (R(i, 1) * d[1] + R(i, 2) * d[2]);
  return r;
}

// n . r / |d| for the normal n at an already projected probe, r = R d (rotate_offset), or
// kNormalMiss: the normal direction feature after its probe_pixel call. |d| is computed as
// sqrt((d_0^2 + d_1^2) + d_2^2), the order the SIMD traversal repeats.
inline float normal_direction_value(const FeatureContext& c, const ProbePixel& a,
                                    const Eigen::Vector3f& r, const float* d) {
  const float* na = c.normals + static_cast<std::ptrdiff_t>(c.normal_stride) * a.index;
  const float aa = na[0] * na[0] + na[1] * na[1] + na[2] * na[2];
  const float len = std::sqrt((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]);
  bool hit = a.inside && aa >= 0.25f && len > 0.0f;
  if (c.mask != nullptr) hit = hit && c.mask[a.index] != 0;
  const float dot = (na[0] * r[0] + na[1] * r[1]) + na[2] * r[2];
  return hit ? dot / (len > 0.0f ? len : 1.0f) : kNormalMiss;
}

// n(q1) . (R delta2) / |delta2|, or kNormalMiss. Requires c.ok(FeatureKind::kNormalDirection).
inline float normal_direction(const FeatureContext& c, const Eigen::Vector3f& p,
                              const Eigen::Matrix3f& R, const float* delta1, const float* delta2) {
  const ProbePixel a = probe_pixel(c, probe_point(p, R, delta1));
  return normal_direction_value(c, a, rotate_offset(R, delta2), delta2);
}

// d(q1) - d(q2) with misses at p.z + kDepthBackgroundOffset.
// Requires c.ok(FeatureKind::kDepthDifference).
inline float depth_difference(const FeatureContext& c, const Eigen::Vector3f& p,
                              const Eigen::Matrix3f& R, const float* delta1, const float* delta2) {
  const Eigen::Vector3f q1 = probe_point(p, R, delta1);
  const Eigen::Vector3f q2 = probe_point(p, R, delta2);
  const ProbePixel a = probe_pixel(c, q1);
  const ProbePixel b = probe_pixel(c, q2);
  const float da = c.depth[a.index];
  const float db = c.depth[b.index];
  bool hit_a = a.inside && da > 0.0f;
  bool hit_b = b.inside && db > 0.0f;
  if (c.mask != nullptr) {
    hit_a = hit_a && c.mask[a.index] != 0;
    hit_b = hit_b && c.mask[b.index] != 0;
  }
  const float bg = p.z() + kDepthBackgroundOffset;
  return (hit_a ? da : bg) - (hit_b ? db : bg);
}

inline float evaluate_feature(const FeatureContext& c, FeatureKind kind, const Eigen::Vector3f& p,
                              const Eigen::Matrix3f& R, const float* delta1, const float* delta2) {
  if (kind == FeatureKind::kDepthDifference) return depth_difference(c, p, R, delta1, delta2);
  if (kind == FeatureKind::kNormalDirection) return normal_direction(c, p, R, delta1, delta2);
  return normal_difference(c, p, R, delta1, delta2);
}

// The probe texel of buffer pixel i: what either feature reads there, with the mask and the
// validity rules folded in, as 4 floats {nx, ny, nz, d}:
//   n = the normal if the pixel is usable by the normal feature (mask nonzero if a mask is
//       given, |n|^2 >= 0.25 in the order above), else (0, 0, 0), so |n|^2 < 0.25 there too;
//   d = the depth if usable by the depth feature (mask nonzero, depth > 0), else 0.
// A probe that hits the buffers then hits exactly when |n|^2 >= 0.25 (normal) or d > 0
// (depth), and reads the same values, so features computed from texels equal the ones above.
inline void probe_texel(const FeatureContext& c, std::size_t i, float* t) {
  const bool usable = c.mask == nullptr || c.mask[i] != 0;
  float n0 = 0.f, n1 = 0.f, n2 = 0.f;
  if (c.normals != nullptr) {
    const float* n = c.normals + static_cast<std::size_t>(c.normal_stride) * i;
    n0 = n[0];
    n1 = n[1];
    n2 = n[2];
  }
  const bool normal_ok = usable && n0 * n0 + n1 * n1 + n2 * n2 >= 0.25f;
  const float d = c.depth != nullptr ? c.depth[i] : 0.f;
  t[0] = normal_ok ? n0 : 0.f;
  t[1] = normal_ok ? n1 : 0.f;
  t[2] = normal_ok ? n2 : 0.f;
  t[3] = usable && d > 0.f ? d : 0.f;
}

// Every pixel's probe texel into texels (4 * width * height floats).
void fill_probe_texels(const FeatureContext& c, float* texels);

}  // namespace palmtree
