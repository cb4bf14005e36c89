// Frame conditioned random difference features (paper sec. 3.1-3.2).
//
// Both features probe two 3D positions q_j = p + R delta_j, j = 1, 2: p is the input point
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
#include <cstdint>

namespace palmtree {

enum class FeatureKind : std::uint8_t {
  kNormalDifference = 0,
  kDepthDifference = 1,
};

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
  const float* normals = nullptr;      // 3 * width * height, unit, toward the camera, 0 = none
  const std::uint8_t* mask = nullptr;  // optional, width * height, nonzero = usable pixel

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
  const Eigen::Vector3f q1 = p + R * Eigen::Vector3f(delta1[0], delta1[1], delta1[2]);
  const Eigen::Vector3f q2 = p + R * Eigen::Vector3f(delta2[0], delta2[1], delta2[2]);
  const ProbePixel a = probe_pixel(c, q1);
  const ProbePixel b = probe_pixel(c, q2);
  const float* na = c.normals + 3 * a.index;
  const float* nb = c.normals + 3 * b.index;
  const float aa = na[0] * na[0] + na[1] * na[1] + na[2] * na[2];
  const float bb = nb[0] * nb[0] + nb[1] * nb[1] + nb[2] * nb[2];
  bool hit = a.inside && b.inside && aa >= 0.25f && bb >= 0.25f;
  if (c.mask != nullptr) hit = hit && c.mask[a.index] != 0 && c.mask[b.index] != 0;
  const float dot = na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2];
  return hit ? dot : kNormalMiss;
}

// d(q1) - d(q2) with misses at p.z + kDepthBackgroundOffset.
// Requires c.ok(FeatureKind::kDepthDifference).
inline float depth_difference(const FeatureContext& c, const Eigen::Vector3f& p,
                              const Eigen::Matrix3f& R, const float* delta1, const float* delta2) {
  const Eigen::Vector3f q1 = p + R * Eigen::Vector3f(delta1[0], delta1[1], delta1[2]);
  const Eigen::Vector3f q2 = p + R * Eigen::Vector3f(delta2[0], delta2[1], delta2[2]);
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
  return kind == FeatureKind::kDepthDifference ? depth_difference(c, p, R, delta1, delta2)
                                               : normal_difference(c, p, R, delta1, delta2);
}

}  // namespace palmtree
