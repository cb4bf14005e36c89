// Core value types shared by every part of palmtree (see DESIGN.md, "Conventions").
// Millimetres everywhere; camera frame x right, y down, z forward; depth 0 = no measurement.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>

namespace palmtree {

// Pinhole camera intrinsics plus the image size they belong to.
struct Intrinsics {
  float fx = 241.42f;
  float fy = 241.42f;
  float cx = 160.0f;
  float cy = 120.0f;
  int width = 320;
  int height = 240;

  // The MSRA-15 camera (the default).
  static constexpr Intrinsics msra() { return Intrinsics{}; }
  // The NYU Kinect v1 depth camera (640 x 480).
  static constexpr Intrinsics nyu() {
    return Intrinsics{588.03f, 587.07f, 320.0f, 240.0f, 640, 480};
  }
  // ICVL (Creative Senz3D, 320 x 240).
  static constexpr Intrinsics icvl() {
    return Intrinsics{241.42f, 241.42f, 160.0f, 120.0f, 320, 240};
  }

  // The same camera at a w x h resolution: focal lengths scaled by w / width (unchanged when
  // width is not positive), principal point at the image centre.
  constexpr Intrinsics scaled_to(int w, int h) const {
    Intrinsics K = *this;
    const float s = static_cast<float>(w) / static_cast<float>(width > 0 ? width : w);
    K.fx *= s;
    K.fy *= s;
    K.cx = 0.5f * static_cast<float>(w);
    K.cy = 0.5f * static_cast<float>(h);
    K.width = w;
    K.height = h;
    return K;
  }

  // Pixel (u, v) with depth z (mm) -> camera-frame point (mm).
  Eigen::Vector3f backproject(float u, float v, float z) const {
    return {(u - cx) * z / fx, (v - cy) * z / fy, z};
  }
  // Camera-frame point -> pixel coordinates (u, v). The caller ensures p.z() > 0.
  Eigen::Vector2f project(const Eigen::Vector3f& p) const {
    return {fx * p.x() / p.z() + cx, fy * p.y() / p.z() + cy};
  }
  bool operator==(const Intrinsics&) const = default;
};

// A non-owning view of a depth image in millimetres (float, row-major, 0 = no measurement).
struct DepthView {
  const float* depth = nullptr;
  Intrinsics K{};

  int width() const { return K.width; }
  int height() const { return K.height; }
  float at(int u, int v) const { return depth[static_cast<std::size_t>(v) * K.width + u]; }
};

// Tracking (stream.h; segment.h's Segmenter::run): the region where the last frame's hand
// was. With one, segmentation's step 1 keeps the sizeable blob with the most pixels inside it
// (at least min_pixels; the nearer one on a tie) instead of the nearest blob; the rest (band,
// trim) is as without it, so the same blob gives the same mask.
struct SegmentRoi {
  int u_min = 0, v_min = 0, u_max = -1, v_max = -1;  // inclusive pixel box
  float z_min = 0.f, z_max = 0.f;                    // mm
};

// --- Stages: their names, in order, as the profiler reports them ---
enum Stage : int {
  kStageSegment = 0,
  kStageNormals,
  kStageWrist,
  kStageMcp,
  kStagePalm,
  kStagePip,
  kStageDip,
  kStageTip,
  kNumStages
};
inline constexpr std::array<const char*, kNumStages> kStageNames = {
    "segment", "normals", "wrist", "mcp", "palm", "pip", "dip", "tip"};

// --- Joints (MSRA order) ---------------------------------------------------------------------
inline constexpr int kNumJoints = 21;
inline constexpr int kNumFingers = 5;

enum Joint : int {
  kWrist = 0,
  kIndexMcp = 1,
  kIndexPip,
  kIndexDip,
  kIndexTip,
  kMiddleMcp = 5,
  kMiddlePip,
  kMiddleDip,
  kMiddleTip,
  kRingMcp = 9,
  kRingPip,
  kRingDip,
  kRingTip,
  kLittleMcp = 13,
  kLittlePip,
  kLittleDip,
  kLittleTip,
  kThumbMcp = 17,
  kThumbPip,
  kThumbDip,
  kThumbTip,
};

// Fingers in MSRA order: index, middle, ring, little, thumb. Joint of finger f, level l
// (0 MCP, 1 PIP, 2 DIP, 3 TIP) is 1 + 4 f + l.
enum Finger : int { kIndex = 0, kMiddle, kRing, kLittle, kThumb };
constexpr int finger_joint(int finger, int level) { return 1 + 4 * finger + level; }

// Parent of each joint in the kinematic tree (-1 for the wrist).
inline constexpr std::array<int, kNumJoints> kJointParent = {-1, 0,  1, 2,  3,  0,  5, 6,  7,  0, 9,
                                                             10, 11, 0, 13, 14, 15, 0, 17, 18, 19};

inline constexpr std::array<const char*, kNumJoints> kJointNames = {
    "wrist",      "index_mcp",  "index_pip",  "index_dip", "index_tip", "middle_mcp", "middle_pip",
    "middle_dip", "middle_tip", "ring_mcp",   "ring_pip",  "ring_dip",  "ring_tip",   "little_mcp",
    "little_pip", "little_dip", "little_tip", "thumb_mcp", "thumb_pip", "thumb_dip",  "thumb_tip"};

using Joints = std::array<Eigen::Vector3f, kNumJoints>;

// Eigen vectors are not zeroed by value-initialisation: the defined start of a Joints.
inline Joints zeroed_joints() {
  Joints j;
  for (auto& p : j) p.setZero();
  return j;
}

// Per-pixel part labels produced by the renderer (uint8).
namespace part {
inline constexpr std::uint8_t kNone = 0;     // background / no surface
inline constexpr std::uint8_t kForearm = 1;  // forearm stub (not hand)
inline constexpr std::uint8_t kPalm = 2;
// Finger f (0..4, MSRA order), bone b (0 proximal, 1 middle, 2 distal): 3 + 3 f + b.
constexpr std::uint8_t finger_bone(int f, int b) {
  return static_cast<std::uint8_t>(3 + 3 * f + b);
}
inline constexpr std::uint8_t kClutter = 255;  // scene clutter (body, table, background)
constexpr bool is_hand(std::uint8_t l) { return l >= kPalm && l < 3 + 3 * kNumFingers; }
}  // namespace part

// The 17 MSRA gestures (Sun et al. 2015; the renderer's train::Gesture), in the order of the
// gesture forest's classes (PoseModelView::gesture), named as MSRA's folders.
inline constexpr int kNumGestures = 17;
inline constexpr std::array<const char*, kNumGestures> kGestureNames = {
    "1", "2", "3", "4", "5", "6", "7", "8", "9", "I", "IP", "L", "MP", "RP", "T", "TIP", "Y"};

}  // namespace palmtree
