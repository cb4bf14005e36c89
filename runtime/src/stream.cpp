#include <palmtree/stream.h>

#include <algorithm>
#include <cmath>

namespace palmtree {

namespace {
constexpr float kPi = 3.14159265358979f;
constexpr float kDefaultDt = 1.f / 30.f;

bool finite_in(float x, float lo, float hi) { return std::isfinite(x) && x >= lo && x <= hi; }
}  // namespace

bool OneEuroParams::valid() const {
  return finite_in(min_cutoff, 1e-6f, 1000.f) && finite_in(beta, 0.f, 100.f) &&
         finite_in(d_cutoff, 1e-6f, 1000.f);
}

float one_euro_alpha(float cutoff_hz, float dt_s) {
  const float tau = 1.f / (2.f * kPi * cutoff_hz);
  return 1.f / (1.f + tau / dt_s);
}

Eigen::Vector3f OneEuroFilter3::filter(const Eigen::Vector3f& x, float dt_s, const OneEuroParams& p,
                                       float other_speed, float own_share) {
  if (!primed_ || !x_.allFinite()) {
    x_ = x;
    dx_.setZero();
    primed_ = true;
    return x_;
  }
  const float dt = (std::isfinite(dt_s) && dt_s > 0.f) ? dt_s : kDefaultDt;
  // The speed (mm/s), low-passed at d_cutoff; the position's cutoff rises with its norm.
  const Eigen::Vector3f raw_dx = (x - x_) / dt;
  const float ad = one_euro_alpha(p.d_cutoff, dt);
  dx_ += ad * (raw_dx - dx_);
  const float speed = own_share * dx_.norm() + (1.f - own_share) * other_speed;
  const float cutoff = p.min_cutoff + p.beta * speed;
  const float a = one_euro_alpha(cutoff, dt);
  x_ += a * (x - x_);
  return x_;
}

void MotionHistory::push(const Joints& j, float dt_s) {
  clock_ = count_ == 0 ? 0.0 : clock_ + ((std::isfinite(dt_s) && dt_s > 0.f) ? dt_s : kDefaultDt);
  Eigen::Vector3f c = Eigen::Vector3f::Zero();
  for (int f = 0; f < kNumFingers; ++f) c += j[static_cast<std::size_t>(finger_joint(f, 0))];
  c /= static_cast<float>(kNumFingers);
  const std::size_t p = static_cast<std::size_t>(count_ % kPalmFrames);
  t_[p] = clock_;
  centre_[p] = c;
  Joints& L = local_[static_cast<std::size_t>(count_ % kJointFrames)];
  for (std::size_t k = 0; k < L.size(); ++k) L[k] = j[k] - c;
  // A long stream: the count steps back by a multiple of both rings' lengths (the same slots),
  // staying above them (every look-back still finds its frames), never overflowing.
  constexpr int kBoth = kPalmFrames * kJointFrames;
  if (++count_ >= 1000 * kBoth) count_ -= 999 * kBoth;
}

int MotionHistory::window_start(int end, float window_s, int reach) const {
  const int newest = count_ - 1 - end;
  if (newest < 0) return -1;
  const double t_end = t_[static_cast<std::size_t>(newest % kPalmFrames)];
  int best = -1;
  // (1e-4 s of slack: a window of exactly k frame times reaches k frames back.)
  for (int i = newest - 1; i >= 0 && newest - i < reach; --i) {
    if (t_end - t_[static_cast<std::size_t>(i % kPalmFrames)] > window_s + 1e-4) break;
    best = i;
  }
  return best;
}

template <class Displacement>
float MotionHistory::least_rate(float window_s, int windows, int reach, Displacement d) const {
  float best = -1.f;
  for (int m = 0; m < windows; ++m) {
    const int s = window_start(m, window_s, reach - m);  // (frames the rings still hold)
    if (s < 0) break;
    const int e = count_ - 1 - m;
    const double span = t_[static_cast<std::size_t>(e % kPalmFrames)] -
                        t_[static_cast<std::size_t>(s % kPalmFrames)];
    if (!(span > 0.0)) continue;
    const float v = static_cast<float>(d(e, s) / span);
    best = best < 0.f ? v : std::min(best, v);
  }
  return best < 0.f ? 0.f : best;
}

float MotionHistory::palm_speed(float window_s, int windows) const {
  return least_rate(window_s, windows, kPalmFrames, [&](int e, int s) {
    return (centre_[static_cast<std::size_t>(e % kPalmFrames)] -
            centre_[static_cast<std::size_t>(s % kPalmFrames)])
        .norm();
  });
}

float MotionHistory::joint_speed(int joint, float window_s, int windows) const {
  const std::size_t jj = static_cast<std::size_t>(joint);
  return least_rate(window_s, windows, kJointFrames, [&](int e, int s) {
    return (local_[static_cast<std::size_t>(e % kJointFrames)][jj] -
            local_[static_cast<std::size_t>(s % kJointFrames)][jj])
        .norm();
  });
}

float bone_length(const Joints& j, int joint) {
  const int parent = kJointParent[static_cast<std::size_t>(joint)];
  return parent < 0
             ? 0.f
             : (j[static_cast<std::size_t>(joint)] - j[static_cast<std::size_t>(parent)]).norm();
}

void BoneModel::update(const Joints& j, int window) {
  const int n = std::min(frames + 1, std::max(1, window));
  const float w = 1.f / static_cast<float>(n);
  for (int b = 1; b < kNumJoints; ++b) {
    const float l = bone_length(j, b);
    if (!std::isfinite(l)) return;
  }
  for (int b = 1; b < kNumJoints; ++b) {
    float& L = length[static_cast<std::size_t>(b)];
    L += w * (bone_length(j, b) - L);
  }
  ++frames;
}

void regularise_bones(const BoneModel& bones, float w, Joints* j) {
  if (!(w > 0.f)) return;
  w = std::min(w, 1.f);
  Joints& J = *j;
  for (int f = 0; f < kNumFingers; ++f) {
    // Walk outward: each joint's offset from its (already moved) parent keeps the original
    // direction with the blended length; the original offsets are read before any change.
    Eigen::Vector3f orig[4];
    for (int l = 0; l < 4; ++l) orig[l] = J[static_cast<std::size_t>(finger_joint(f, l))];
    for (int l = 1; l < 4; ++l) {
      const int joint = finger_joint(f, l);
      const Eigen::Vector3f v = orig[l] - orig[l - 1];
      const float len = v.norm();
      const float target = bones.length[static_cast<std::size_t>(joint)];
      const Eigen::Vector3f& parent = J[static_cast<std::size_t>(finger_joint(f, l - 1))];
      if (!(len > 1e-3f) || !(target > 0.f)) {
        J[static_cast<std::size_t>(joint)] = parent + v;
        continue;
      }
      const float blended = (1.f - w) * len + w * target;
      J[static_cast<std::size_t>(joint)] = parent + v * (blended / len);
    }
  }
}

const char* hand_side_name(HandSide s) {
  switch (s) {
    case HandSide::kRight:
      return "right";
    case HandSide::kLeft:
      return "left";
    case HandSide::kAuto:
      return "auto";
  }
  return "unknown";
}

Intrinsics mirrored(const Intrinsics& K) {
  Intrinsics M = K;
  M.cx = static_cast<float>(K.width - 1) - K.cx;
  return M;
}

void mirror_depth(const float* src, int w, int h, float* dst) {
  for (int v = 0; v < h; ++v) {
    const float* s = src + static_cast<std::size_t>(v) * w;
    float* d = dst + static_cast<std::size_t>(v) * w;
    for (int u = 0; u < w; ++u) d[u] = s[w - 1 - u];
  }
}

const char* StreamConfig::check() const {
  if (!euro.valid())
    return "One Euro parameters out of range: min_cutoff in (0, 1000] Hz, beta in [0, 100], "
           "d_cutoff in (0, 1000] Hz";
  if (hands < 1 || hands > kMaxHands) return "hands must be 1 or 2";
  if (!finite_in(bone_weight, 0.f, 1.f)) return "bone_weight must be in [0, 1]";
  if (!finite_in(finger_speed_share, 0.f, 1.f)) return "finger_speed_share must be in [0, 1]";
  if (!finite_in(palm_window_s, 0.f, 10.f)) return "palm_window_s must be in [0, 10]";
  if (!finite_in(joint_window_s, 0.f, 10.f)) return "joint_window_s must be in [0, 10]";
  if (palm_windows < 1 || palm_windows > MotionHistory::kPalmFrames / 2)
    return "palm_windows must be in [1, 32]";
  if (joint_windows < 1 || joint_windows > MotionHistory::kJointFrames / 2)
    return "joint_windows must be in [1, 12]";
  if (bone_frames < 1 || bone_frames > 100000) return "bone_frames must be in [1, 100000]";
  if (bone_window < 1 || bone_window > 100000) return "bone_window must be in [1, 100000]";
  if (!finite_in(max_speed_mm_s, 1.f, 1e6f)) return "max_speed_mm_s must be in [1, 1e6]";
  if (!finite_in(jump_slack_mm, 0.f, 1e4f)) return "jump_slack_mm must be in [0, 1e4]";
  if (!finite_in(hold_mm, 0.f, 1e4f)) return "hold_mm must be in [0, 1e4]";
  if (!finite_in(finger_hold_mm, 0.f, 1e4f)) return "finger_hold_mm must be in [0, 1e4]";
  if (!finite_in(hold_step_factor, 0.f, 100.f)) return "hold_step_factor must be in [0, 100]";
  if (max_holds < 0 || max_holds > 1000) return "max_holds must be in [0, 1000]";
  if (max_reestimates < 0 || max_reestimates > 255) return "max_reestimates must be in [0, 255]";
  if (!finite_in(bone_min, 0.f, 1.f) || !finite_in(bone_max, 1.f, 100.f))
    return "bone_min must be in [0, 1] and bone_max in [1, 100]";
  if (!finite_in(wrist_sigma_mm, 0.f, 1e4f)) return "wrist_sigma_mm must be in [0, 1e4]";
  if (!finite_in(wrist_damp, 0.f, 1.f)) return "wrist_damp must be in [0, 1]";
  if (!finite_in(wrist_damp_mm, 0.f, 1e4f)) return "wrist_damp_mm must be in [0, 1e4]";
  if (!finite_in(finger_prior_mm, 0.f, 1e4f)) return "finger_prior_mm must be in [0, 1e4]";
  if (!finite_in(contest_margin, -1.f, 1.f)) return "contest_margin must be in [-1, 1]";
  if (!finite_in(hand_radius_mm, 1.f, 500.f)) return "hand_radius_mm must be in [1, 500]";
  if (!finite_in(forearm_mm, 0.f, 2000.f)) return "forearm_mm must be in [0, 2000]";
  if (!finite_in(palm_radius_mm, 0.f, 500.f)) return "palm_radius_mm must be in [0, 500]";
  if (!finite_in(arm_remnant_mm, 0.f, 500.f)) return "arm_remnant_mm must be in [0, 500]";
  if (!finite_in(lost_below, 0.f, 1.f)) return "lost_below must be in [0, 1]";
  if (side_check < 0 || side_check > 1000000) return "side_check must be in [0, 1e6]";
  if (side_frames < 1 || side_frames > 1000000) return "side_frames must be in [1, 1e6]";
  if (!finite_in(max_gap_s, 0.f, 3600.f)) return "max_gap_s must be in [0, 3600]";
  if (hand != HandSide::kRight && hand != HandSide::kLeft && hand != HandSide::kAuto)
    return "hand must be right, left or auto";
  if (filter != SmoothFilter::kNone && filter != SmoothFilter::kOneEuro)
    return "filter must be none or oneeuro";
  return "";
}

float StreamHand::mean_confidence() const {
  float s = 0.f;
  for (float c : confidence) s += c;
  return s / kNumJoints;
}

}  // namespace palmtree
