// Streams: tracking, smoothing, handedness and two hands over a sequence of depth frames
// (docs/runtime.md, "Streams"). Estimator::track() (estimator.h) runs them; this header holds
// their value types and the filter maths, all fixed-size (no heap).
//
//  * Tracking: each frame starts from the last result of each hand's track. Segmentation
//    prefers the blob that overlaps the last hand's box and depth; the last wrist is a wrist
//    hypothesis (the wrist votes' mode nearest it), scored with the per-frame mode by its
//    support times a motion prior; a joint that jumps farther than max_speed allows, or whose
//    bone leaves [0.6, 1.6] x the stream's bone length, is re-estimated from the last frame's
//    bone. A track whose hand is not found, or whose confidence falls below lost_below, is lost
//    and the next frame searches the whole image.
//  * Smoothing: a One Euro filter (Casiez, Roussel and Vogel, CHI 2012) per joint, on the 3D
//    position with the cutoff driven by the joint's speed; then the bones are pulled toward the
//    stream's running bone lengths (bone_weight).
//  * Handedness: the model knows right hands; a left hand is estimated on the mirrored frame
//    (u -> w - 1 - u, cx -> w - 1 - cx: the camera frame's x -> -x) and its joints mirrored
//    back. kAuto runs both sides when a track starts (and every side_check frames) and keeps
//    the better-explained one (the higher mean joint confidence); the evidence accumulates in
//    the track as log-odds, reported as a probability.
//  * Two hands: the second hand is searched with the first one's blob removed.
#pragma once

#include <palmtree/types.h>

#include <array>
#include <cstdint>

namespace palmtree {

// ---- One Euro filter -----------------------------------------------------------------------
struct OneEuroParams {
  // Defaults chosen with StreamConfig's motion speeds on synth seeds 4-13 and 20-34
  // (bench/stream.py), not on the seeds the benchmark reports (before session 30: 1 Hz, 0.05).
  float min_cutoff = 0.2f;  // Hz: the cutoff at rest (lower: less jitter, more lag)
  float beta = 0.3f;        // 1/mm: the cutoff rises by beta x speed (mm/s) (higher: less lag)
  float d_cutoff = 0.3f;    // Hz: the speed estimate's own low-pass (palm_window_s 0)
  // min_cutoff in (0, 1000], beta in [0, 100], d_cutoff in (0, 1000].
  bool valid() const;
};

// The smoothing factor of a first-order low-pass at `cutoff` Hz over dt seconds:
// 1 / (1 + tau / dt), tau = 1 / (2 pi cutoff). In (0, 1].
float one_euro_alpha(float cutoff_hz, float dt_s);

// One 3D point: x_hat = x_hat + alpha (x - x_hat), alpha from min_cutoff + beta |dx/dt|, the
// speed itself low-passed at d_cutoff. The first sample (or after reset) passes through.
class OneEuroFilter3 {
 public:
  void reset() { primed_ = false; }
  bool primed() const { return primed_; }
  // dt_s > 0 (a non-positive or non-finite dt is taken as 1/30 s). The cutoff's speed is
  // own_share x this point's speed + (1 - own_share) x other_speed (mm/s; with own_share 1, the
  // One Euro filter as published).
  Eigen::Vector3f filter(const Eigen::Vector3f& x, float dt_s, const OneEuroParams& p,
                         float other_speed = 0.f, float own_share = 1.f);
  const Eigen::Vector3f& value() const { return x_; }
  float speed() const { return dx_.norm(); }  // the low-passed speed, mm/s

 private:
  Eigen::Vector3f x_ = Eigen::Vector3f::Zero();
  Eigen::Vector3f dx_ = Eigen::Vector3f::Zero();
  bool primed_ = false;
};

// ---- Motion --------------------------------------------------------------------------------
// A track's recent motion, for the One Euro cutoffs (StreamConfig::palm_window_s): the palm's
// speed as the displacement of the MCPs' centroid over a window, and each joint's own speed
// about that centroid over a short one, each the least of its last few windows. A joint
// flickering between two modes gets nowhere over a window, while a moving hand does; so on a
// still hand the cutoffs stay low however much a wrist or a finger flickers.
class MotionHistory {
 public:
  static constexpr int kPalmFrames = 64;   // the palm window's reach (0.67 s up to 95 fps)
  static constexpr int kJointFrames = 24;  // the joints' windows' reach
  void reset() { count_ = 0; }
  // The frame's joints, dt_s after the last push (a non-positive or non-finite dt: 1/30 s).
  void push(const Joints& j, float dt_s);
  // mm/s: the least over the `windows` latest windows of at most window_s each (ending at the
  // newest frame, the one before, ...); 0 before a second frame.
  float palm_speed(float window_s, int windows = 1) const;
  float joint_speed(int joint, float window_s, int windows) const;

 private:
  // The oldest frame (its push count) within window_s before frame `end` (`end` frames before
  // the newest) and fewer than `reach` frames before it; -1 if none.
  int window_start(int end, float window_s, int reach) const;
  // The least over `windows` windows (ending at the newest frame, the one before, ...) of d(e, s)
  // / their time, d the displacement between frames e and s (push counts); `reach` the ring's
  // length. 0 without a window.
  template <class Displacement>
  float least_rate(float window_s, int windows, int reach, Displacement d) const;
  std::array<double, kPalmFrames> t_{};
  std::array<Eigen::Vector3f, kPalmFrames> centre_{};
  std::array<Joints, kJointFrames> local_{};  // joints minus the centre
  double clock_ = 0.0;
  int count_ = 0;  // frames pushed since reset (wrapped by a multiple of both rings' lengths)
};

// ---- Bones ---------------------------------------------------------------------------------
// The 20 bones: bone b ends at joint b + 1 (its parent kJointParent[b + 1]).
inline constexpr int kNumBones = kNumJoints - 1;
float bone_length(const Joints& j, int joint);  // |j[joint] - j[parent]|

// The stream's running estimate of the user's bone lengths: a mean over confident frames
// (the last `window` of them, as an exponential mean once full).
struct BoneModel {
  std::array<float, kNumJoints> length{};  // by child joint (index 0 unused)
  int frames = 0;
  void reset() { *this = BoneModel{}; }
  bool ready(int min_frames) const { return frames >= min_frames; }
  void update(const Joints& j, int window);
};

// Pulls each finger bone (MCP -> PIP -> DIP -> TIP) toward the model's length, keeping its
// direction: the bone becomes (1 - w) |bone| + w length, its children moving with it. The wrist
// and the MCPs (the palm template's) are kept. w in [0, 1].
void regularise_bones(const BoneModel& bones, float w, Joints* j);

// ---- Handedness ----------------------------------------------------------------------------
enum class HandSide : std::uint8_t { kRight = 0, kLeft = 1, kAuto = 2 };
const char* hand_side_name(HandSide s);  // "right", "left", "auto"

// The mirrored camera of a w x h frame: cx -> (w - 1) - cx, the rest kept. A point p of the
// original frame is (-p.x, p.y, p.z) in the mirrored one (and back).
Intrinsics mirrored(const Intrinsics& K);
inline Eigen::Vector3f mirror_point(const Eigen::Vector3f& p) { return {-p.x(), p.y(), p.z()}; }
// dst = src flipped left to right (w x h floats); dst != src.
void mirror_depth(const float* src, int w, int h, float* dst);

// ---- Configuration and results -------------------------------------------------------------
enum class SmoothFilter : std::uint8_t { kNone = 0, kOneEuro = 1 };

inline constexpr int kMaxHands = 2;

struct StreamConfig {
  bool track = true;  // seed each frame from the last result (false: per-frame estimates)
  SmoothFilter filter = SmoothFilter::kOneEuro;
  OneEuroParams euro{};
  HandSide hand = HandSide::kAuto;
  int hands = 1;  // 1 or 2
  // Bones: the running lengths are used once they have bone_frames frames, pulling each finger
  // bone by bone_weight (0: off).
  float bone_weight = 0.5f;
  // The One Euro cutoffs' speed (MotionHistory): every joint's is the palm's, the least over
  // palm_windows windows of palm_window_s (the MCPs' centroid's displacement); a finger
  // joint's adds finger_speed_share x its own about the palm, the least over joint_windows
  // windows of joint_window_s. Chosen on seeds 4-13 and 20-34 with the defaults of
  // OneEuroParams (session 30). palm_window_s 0: each
  // joint's own low-passed speed (the published filter), the fingers' mixed with the palm
  // joints' mean speed as finger_speed_share : 1 - finger_speed_share (before session 30).
  float palm_window_s = 0.667f;
  int palm_windows = 5;
  float joint_window_s = 0.167f;
  int joint_windows = 3;
  float finger_speed_share = 0.2f;
  int bone_frames = 10;
  int bone_window = 120;
  // Tracking: a joint moving faster than max_speed_mm_s (plus jump_slack_mm) in one frame, or
  // a finger bone outside [bone_min, bone_max] x its running length, is re-estimated.
  float max_speed_mm_s = 3000.f;
  float jump_slack_mm = 20.f;
  float bone_min = 0.6f, bone_max = 1.6f;
  // ... for at most max_reestimates frames in a row; then the joint is taken as estimated (the
  // hand did move so, or the running bone length is stale).
  int max_reestimates = 2;
  // Tracking: a pose whose joints moved on average more than hold_mm + hold_step_factor x the
  // track's running mean step in one frame is held (the last frame's pose kept), for at most
  // max_holds frames in a row (hold_mm 0: off). hold_mm chosen among 15, 20, 25 and 30 mm on
  // seeds 4-13 and 20-24 (bench/stream.py).
  float hold_mm = 20.f;
  // The same per finger: a finger whose PIP, DIP and TIP moved on average more than
  // finger_hold_mm + hold_step_factor x its usual step about its MCP keeps its last offsets
  // from the MCP (0: off). Chosen among 6, 10, 15, 20 and 30 mm on the same seeds.
  float finger_hold_mm = 10.f;
  float hold_step_factor = 2.f;
  int max_holds = 2;
  // The last wrist's motion prior: exp(-d^2 / (2 wrist_sigma_mm^2)) (0: the frame's own wrist
  // unless the two are apart, then the contest below).
  float wrist_sigma_mm = 40.f;
  // Tracking: a wrist within wrist_damp_mm of the last frame's is pulled wrist_damp of the way
  // back to it (0: off) before the stages run from it. A still hand's wrist votes often lie
  // along a ridge up the forearm, and their mode wanders along it from frame to frame, taking
  // the whole chain with it. Chosen among 0.3-0.7 and 15-100 mm on seeds 4-13 and 20-34.
  float wrist_damp = 0.5f;
  float wrist_damp_mm = 60.f;
  // The fingers' prior (resolve_fingers): a finger's hypothesis loses FingerCheck's
  // second_margin per finger_prior_mm of its mean distance from the last frame's (0: off).
  float finger_prior_mm = 20.f;
  // When the last wrist's mode and the frame's own are apart (WristRetry's separation), a chain
  // runs from each; the frame's own wins when its mean joint confidence is higher by this.
  float contest_margin = 0.05f;
  // Two hands: a found hand's pixels (its blob's within hand_radius_mm of its bones or of its
  // forearm, forearm_mm from the wrist) are cleared before the next hand's search.
  float hand_radius_mm = 45.f;
  float palm_radius_mm = 110.f;  // and the blob's pixels this near the palm's centre
  // A second hand whose palm centre lies this near the first one's forearm line (1.5 x
  // forearm_mm from its wrist) is that arm's remnant and is dropped.
  float arm_remnant_mm = 70.f;
  float forearm_mm = 400.f;
  // Lost below this mean joint confidence (or with no hand).
  float lost_below = 0.12f;
  // kAuto: both sides on a track's first side_frames frames, then again every side_check
  // frames (0: never again).
  int side_frames = 5;
  int side_check = 15;
  // Frames with a gap of more than this (s) restart the filters (a paused stream).
  float max_gap_s = 0.5f;
  // "" when the configuration is usable, else what is wrong with it (a static string).
  const char* check() const;
};

// One hand of a stream frame.
struct StreamHand {
  bool found = false;    // false: the hand of this track is not in the frame (lost)
  int track_id = -1;     // ids start at 1 and are never reused within a stream
  bool tracked = false;  // seeded from the last frame's result
  bool lost = false;     // the track was lost on this frame
  HandSide side = HandSide::kRight;
  float side_p = 1.f;               // probability of `side`
  Joints joints = zeroed_joints();  // filtered (camera frame, mm)
  Joints joints_raw =
      zeroed_joints();  // the frame's own estimate (after the tracker's re-estimation)
  std::array<float, kNumJoints> confidence{};
  int reestimated = 0;   // joints the tracker re-estimated on this frame
  bool held = false;     // the frame's pose was an outlier and the last one was kept (hold_mm)
  int fingers_held = 0;  // fingers whose last offsets from their MCP were kept (finger_hold_mm)
  int sides_run = 0;     // 1, or 2 when both sides were estimated
  // The chosen side's run: chains of stages after the wrist (Estimate::wrist_chains), and
  // whether the tracked wrist won (Estimate::wrist_tracked).
  int wrist_chains = 0;
  bool wrist_tracked = false;
  int gesture = -1;
  float gesture_p = 0.f;
  int hand_points = 0;
  float mean_confidence() const;
};

struct StreamEstimate {
  int num_hands = 0;  // hands found, the first num_hands of `hand` (in track-id order)
  std::array<StreamHand, kMaxHands> hand{};
  // Tracks lost on this frame (their last id), for reporting.
  int lost_ids[kMaxHands] = {-1, -1};
  int num_lost = 0;
  std::array<float, kNumStages> stage_us{};  // summed over hands and sides
  float total_us = 0;
  int pose_runs = 0;  // pipeline runs (hands x sides, plus re-searches)
  std::int64_t timestamp_us = 0;
};

}  // namespace palmtree
