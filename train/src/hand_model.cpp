// Articulated right-hand model: shape sampling, joint limits, poses, gestures, kinematics.
#include <palmtree/train/hand_model.h>

#include <algorithm>
#include <cmath>

#include "splitmix.h"

namespace palmtree::train {

namespace {

constexpr float kDeg = 3.14159265358979f / 180.0f;

std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

Eigen::Matrix3f rot_x(float deg) {
  return Eigen::AngleAxisf(deg * kDeg, Eigen::Vector3f::UnitX()).toRotationMatrix();
}
Eigen::Matrix3f rot_y(float deg) {
  return Eigen::AngleAxisf(deg * kDeg, Eigen::Vector3f::UnitY()).toRotationMatrix();
}
Eigen::Matrix3f rot_z(float deg) {
  return Eigen::AngleAxisf(deg * kDeg, Eigen::Vector3f::UnitZ()).toRotationMatrix();
}

float clampf(float v, float lo, float hi) { return std::min(hi, std::max(lo, v)); }

// Thumb rest direction: azimuth from +y toward +x and elevation out of the palm plane.
constexpr float kThumbAzimuth = 40.0f;
constexpr float kThumbElevation = 25.0f;
// Axial twist of the thumb (opposition): its flexion direction faces the ulnar side.
constexpr float kThumbTwist = 70.0f;

}  // namespace

// ---- Rng -----------------------------------------------------------------------------------

Rng::Rng(std::uint64_t seed, std::uint64_t stream) {
  std::uint64_t x = seed ^ (0xD1B54A32D192ED03ull * (stream + 1));
  for (auto& s : s_) s = detail::splitmix64(x);
}

std::uint64_t Rng::next() {
  const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
  const std::uint64_t t = s_[1] << 17;
  s_[2] ^= s_[0];
  s_[3] ^= s_[1];
  s_[1] ^= s_[2];
  s_[0] ^= s_[3];
  s_[2] ^= t;
  s_[3] = rotl(s_[3], 45);
  return result;
}

float Rng::uniform() { return static_cast<float>(next() >> 40) * (1.0f / 16777216.0f); }

float Rng::uniform(float a, float b) { return a + (b - a) * uniform(); }

float Rng::normal() {
  if (has_spare_) {
    has_spare_ = false;
    return spare_;
  }
  float u1 = uniform();
  while (u1 <= 1e-7f) u1 = uniform();
  const float u2 = uniform();
  const float r = std::sqrt(-2.0f * std::log(u1));
  const float a = 6.28318530718f * u2;
  spare_ = r * std::sin(a);
  has_spare_ = true;
  return r * std::cos(a);
}

int Rng::below(int n) { return static_cast<int>((next() >> 33) % static_cast<std::uint64_t>(n)); }

// ---- Shape ---------------------------------------------------------------------------------

float HandShape::hand_length() const {
  const FingerShape& m = fingers[kMiddle];
  return m.base.norm() + m.length[0] + m.length[1] + m.length[2];
}

Eigen::Vector3f HandShape::palm_centre_point() const { return 0.5f * fingers[kMiddle].base; }

void HandShape::scale(float s) {
  for (auto& f : fingers) {
    f.base *= s;
    for (auto& l : f.length) l *= s;
    for (auto& r : f.radius) r *= s;
  }
  for (auto& c : palm_centre) c *= s;
  for (auto& r : palm_radius) r *= s;
  forearm_length *= s;
  forearm_radius *= s;
  forearm_half_width *= s;
}

HandShape default_shape() {
  HandShape h;
  // Index, middle, ring, little: MCP position, bone lengths, radii, rest splay.
  h.fingers[kIndex] = {{22.0f, 88.0f, 2.0f}, {42.0f, 25.0f, 22.0f}, {9.5f, 8.6f, 7.6f, 6.9f}, 5.0f};
  h.fingers[kMiddle] = {
      {0.0f, 92.0f, 0.0f}, {46.0f, 28.0f, 23.0f}, {10.0f, 9.0f, 7.9f, 7.1f}, 0.0f};
  h.fingers[kRing] = {
      {-20.0f, 87.0f, 2.0f}, {43.0f, 27.0f, 23.0f}, {9.3f, 8.4f, 7.4f, 6.7f}, -5.0f};
  h.fingers[kLittle] = {
      {-37.0f, 78.0f, 5.0f}, {34.0f, 20.0f, 20.0f}, {8.2f, 7.3f, 6.6f, 6.0f}, -11.0f};
  // Thumb: CMC position, metacarpal / proximal / distal lengths, radii (CMC radius = thenar).
  h.fingers[kThumb] = {
      {20.0f, 24.0f, 8.0f}, {44.0f, 32.0f, 28.0f}, {14.0f, 10.8f, 9.5f, 8.3f}, 0.0f};
  h.palm_centre = {Eigen::Vector3f{21.0f, 83.0f, 1.0f}, Eigen::Vector3f{-35.0f, 73.0f, 2.0f},
                   Eigen::Vector3f{-20.0f, 14.0f, 0.0f}, Eigen::Vector3f{15.0f, 12.0f, 0.0f}};
  h.palm_radius = {12.0f, 10.5f, 14.0f, 15.0f};
  h.forearm_length = 450.0f;  // long enough to leave the image, as a real arm does
  h.forearm_radius = 17.0f;
  h.forearm_half_width = 13.0f;
  return h;
}

HandShape sample_shape(Rng& rng) {
  HandShape h = default_shape();
  auto factor = [&](float sd, float lim) { return clampf(rng.normal(1.0f, sd), 1 - lim, 1 + lim); };
  const float finger_len = factor(0.04f, 0.10f);  // fingers vs palm
  const float width = factor(0.08f, 0.18f);       // finger widths
  const float palm_w = factor(0.05f, 0.12f);      // palm breadth
  const float palm_l = factor(0.04f, 0.10f);      // palm length
  const float thick = factor(0.08f, 0.18f);       // palm thickness
  const float thumb_len = factor(0.05f, 0.12f);
  for (int f = 0; f < kNumFingers; ++f) {
    FingerShape& fs = h.fingers[f];
    const float per_len = (f == kThumb ? thumb_len : finger_len) * factor(0.03f, 0.08f);
    for (auto& l : fs.length) l *= per_len * factor(0.02f, 0.05f);
    const float per_w = width * factor(0.04f, 0.10f);
    for (auto& r : fs.radius) r *= per_w;
    if (f == kThumb) fs.radius[0] *= thick / width;
    fs.base.x() *= palm_w;
    fs.base.y() *= palm_l;
    if (f != kThumb) fs.splay += rng.normal(0.0f, 1.5f);
  }
  for (int i = 0; i < 4; ++i) {
    h.palm_centre[i].x() *= palm_w;
    h.palm_centre[i].y() *= palm_l;
    h.palm_radius[i] *= thick;
  }
  h.forearm_radius *= thick;
  h.forearm_half_width *= palm_w;
  h.forearm_length *= rng.uniform(0.8f, 1.2f);
  const float length = clampf(rng.normal(185.0f, 10.0f), 165.0f, 205.0f);
  const float forearm = h.forearm_length;
  h.scale(length / h.hand_length());
  h.forearm_length = forearm;  // the stub length is not part of the hand's size
  return h;
}

void set_hand_length(HandShape& h, float length) {
  const float forearm = h.forearm_length;
  h.scale(length / h.hand_length());
  h.forearm_length = forearm;
}

void randomise_proportions(HandShape& h, Rng& rng) {
  const float length = h.hand_length();
  const float palm_l = rng.uniform(0.88f, 1.12f), palm_w = rng.uniform(0.88f, 1.12f);
  const float finger_thick = rng.uniform(0.8f, 1.2f), palm_thick = rng.uniform(0.8f, 1.2f);
  for (int f = 0; f < kNumFingers; ++f) {
    FingerShape& fs = h.fingers[f];
    const float len = rng.uniform(0.9f, 1.1f);
    for (auto& l : fs.length) l *= len;
    for (int k = 0; k < 4; ++k) fs.radius[k] *= (f == kThumb && k == 0) ? palm_thick : finger_thick;
    fs.base.x() *= palm_w;
    fs.base.y() *= palm_l;
  }
  for (int i = 0; i < 4; ++i) {
    h.palm_centre[i].x() *= palm_w;
    h.palm_centre[i].y() *= palm_l;
    h.palm_radius[i] *= palm_thick;
  }
  h.forearm_radius *= palm_thick;
  h.forearm_half_width *= palm_w;
  // Thumb base placement.
  h.fingers[kThumb].base +=
      Eigen::Vector3f(rng.uniform(-5.0f, 5.0f), rng.uniform(-5.0f, 5.0f), rng.uniform(-2.0f, 2.0f));
  // Knuckle arc: the MCPs' y offsets (the middle MCP stays the reference on +y).
  for (int f : {kIndex, kRing, kLittle}) {
    const float dy = rng.uniform(-4.0f, 4.0f);
    h.fingers[f].base.y() += dy;
    if (f == kIndex) h.palm_centre[0].y() += dy;
    if (f == kLittle) h.palm_centre[1].y() += dy;
  }
  set_hand_length(h, length);
}

// ---- Limits and poses ----------------------------------------------------------------------

const JointLimits& joint_limits() {
  static const JointLimits limits{};
  return limits;
}

HandPose clamp_to_limits(const HandPose& p) {
  const JointLimits& L = joint_limits();
  HandPose q = p;
  for (int f = 0; f < 4; ++f) {
    auto& a = q.finger[f];
    a[0] = L.abduction.clamp(a[0]);
    a[1] = L.mcp.clamp(a[1]);
    a[2] = L.pip.clamp(a[2]);
    const float c = L.dip_ratio * a[2];
    a[3] = L.dip.clamp(clampf(a[3], c - L.dip_slack, c + L.dip_slack));
  }
  auto& t = q.finger[kThumb];
  t[0] = L.thumb_cmc_abd.clamp(t[0]);
  t[1] = L.thumb_cmc_flex.clamp(t[1]);
  t[2] = L.thumb_mcp.clamp(t[2]);
  t[3] = L.thumb_ip.clamp(t[3]);
  q.wrist_flex = L.wrist_flex.clamp(q.wrist_flex);
  q.wrist_deviation = L.wrist_deviation.clamp(q.wrist_deviation);
  return q;
}

bool within_limits(const HandPose& p) {
  const JointLimits& L = joint_limits();
  for (int f = 0; f < 4; ++f) {
    const auto& a = p.finger[f];
    if (!L.abduction.contains(a[0]) || !L.mcp.contains(a[1]) || !L.pip.contains(a[2]) ||
        !L.dip.contains(a[3]))
      return false;
    if (std::fabs(a[3] - L.dip_ratio * a[2]) > L.dip_slack + 1e-3f) return false;
  }
  const auto& t = p.finger[kThumb];
  return L.thumb_cmc_abd.contains(t[0]) && L.thumb_cmc_flex.contains(t[1]) &&
         L.thumb_mcp.contains(t[2]) && L.thumb_ip.contains(t[3]) &&
         L.wrist_flex.contains(p.wrist_flex) && L.wrist_deviation.contains(p.wrist_deviation);
}

HandPose lerp(const HandPose& a, const HandPose& b, float t) {
  HandPose r;
  for (int f = 0; f < kNumFingers; ++f)
    for (int k = 0; k < 4; ++k)
      r.finger[f][k] = a.finger[f][k] + t * (b.finger[f][k] - a.finger[f][k]);
  r.wrist_flex = a.wrist_flex + t * (b.wrist_flex - a.wrist_flex);
  r.wrist_deviation = a.wrist_deviation + t * (b.wrist_deviation - a.wrist_deviation);
  return r;
}

HandPose sample_pose(Rng& rng) {
  const JointLimits& L = joint_limits();
  HandPose p;
  const float spread = rng.uniform(-5.0f, 15.0f);
  // With some probability all fingers share one curl (grasp-like synergy).
  const bool shared = rng.chance(0.35f);
  const float shared_curl = rng.uniform(0.0f, 1.0f);
  for (int f = 0; f < 4; ++f) {
    auto& a = p.finger[f];
    if (shared) {
      const float c = clampf(shared_curl + rng.normal(0.0f, 0.08f), -0.1f, 1.1f);
      a[1] = c * 85.0f + rng.normal(0.0f, 5.0f);
      a[2] = c * 100.0f + rng.normal(0.0f, 6.0f);
    } else {
      const float mode = rng.uniform();
      if (mode < 0.25f) {  // relaxed
        a[1] = rng.normal(15.0f, 10.0f);
        a[2] = rng.normal(22.0f, 10.0f);
      } else if (mode < 0.45f) {  // open
        a[1] = rng.normal(0.0f, 8.0f);
        a[2] = rng.normal(4.0f, 5.0f);
      } else if (mode < 0.65f) {  // curled
        a[1] = rng.normal(75.0f, 12.0f);
        a[2] = rng.normal(95.0f, 12.0f);
      } else {  // anything within the limits
        a[1] = rng.uniform(L.mcp.lo, L.mcp.hi);
        a[2] = rng.uniform(L.pip.lo, L.pip.hi);
      }
    }
    a[1] = L.mcp.clamp(a[1]);
    a[2] = L.pip.clamp(a[2]);
    // Fingers converge when flexed at the MCP.
    a[0] = rng.normal(spread, 6.0f) * (1.0f - clampf(a[1], 0.0f, 90.0f) / 130.0f);
    a[3] = L.dip_ratio * a[2] + rng.normal(0.0f, 7.0f);
  }
  auto& t = p.finger[kThumb];
  t[0] = rng.uniform(L.thumb_cmc_abd.lo, L.thumb_cmc_abd.hi);
  t[1] = rng.uniform(L.thumb_cmc_flex.lo, L.thumb_cmc_flex.hi);
  t[2] = rng.uniform(L.thumb_mcp.lo, L.thumb_mcp.hi);
  t[3] = rng.uniform(L.thumb_ip.lo, L.thumb_ip.hi);
  p.wrist_flex = rng.normal(0.0f, 20.0f);
  p.wrist_deviation = rng.normal(5.0f, 10.0f);
  return clamp_to_limits(p);
}

// ---- Kinematics ----------------------------------------------------------------------------

Skeleton forward_kinematics(const HandShape& shape, const HandPose& pose) {
  Skeleton s;
  s.joints[kWrist] = Eigen::Vector3f::Zero();
  for (int f = 0; f < kNumFingers; ++f) {
    const FingerShape& fs = shape.fingers[f];
    const auto& a = pose.finger[f];
    Eigen::Matrix3f B;
    if (f != kThumb) {
      const float side = f <= kMiddle ? 1.0f : -1.0f;  // spreading direction (+x or -x)
      B = rot_z(-(fs.splay + side * a[0])) * rot_x(a[1]);
    } else {
      const float azimuth = kThumbAzimuth - a[1];
      const float elevation = kThumbElevation + a[0];
      const float twist = kThumbTwist + 0.3f * a[0] + 0.3f * a[1];
      B = rot_z(-azimuth) * rot_x(elevation) * rot_y(-twist);
    }
    Eigen::Vector3f p = fs.base;
    s.joints[finger_joint(f, 0)] = p;
    for (int b = 0; b < 3; ++b) {
      if (b > 0) B = B * rot_x(a[b + 1]);  // PIP / DIP (thumb: MCP / IP)
      s.bone[3 * f + b] = B;
      p += fs.length[b] * B.col(1);
      s.joints[finger_joint(f, b + 1)] = p;
    }
  }
  s.forearm = rot_z(pose.wrist_deviation) * rot_x(-pose.wrist_flex);
  return s;
}

// ---- Gestures ------------------------------------------------------------------------------

std::string_view gesture_name(Gesture g) {
  static constexpr std::array<std::string_view, kNumGestures> names = {
      "1", "2", "3", "4", "5", "6", "7", "8", "9", "I", "IP", "L", "MP", "RP", "T", "TIP", "Y"};
  return names[static_cast<int>(g)];
}

namespace {

using FingerAngles = std::array<float, 4>;
constexpr FingerAngles kExtended{0.0f, 0.0f, 5.0f, 3.0f};
constexpr FingerAngles kSpread{12.0f, 0.0f, 5.0f, 3.0f};
constexpr FingerAngles kFist{-2.0f, 85.0f, 100.0f, 65.0f};
constexpr FingerAngles kHalf{0.0f, 45.0f, 60.0f, 40.0f};
// Thumb {CMC abduction, CMC flexion, MCP, IP}.
constexpr FingerAngles kThumbOut{-5.0f, -15.0f, 0.0f, 0.0f};        // extended sideways
constexpr FingerAngles kThumbOverFist{15.0f, 40.0f, 35.0f, 25.0f};  // lies over the fingers
constexpr FingerAngles kThumbFolded{5.0f, 48.0f, 50.0f, 35.0f};     // across the palm
constexpr FingerAngles kThumbTuck{35.0f, 30.0f, 40.0f, 10.0f};      // between index and middle
constexpr FingerAngles kThumbPinch{35.0f, 25.0f, 25.0f, 20.0f};     // start for contacts

struct GestureSpec {
  std::array<FingerAngles, kNumFingers> angles;
  unsigned touch_mask;  // bit f: thumb tip touches finger f's tip (solved per shape)
};

GestureSpec spec(Gesture g) {
  const FingerAngles E = kExtended, S = kSpread, F = kFist, H = kHalf;
  const FingerAngles P{0.0f, 40.0f, 45.0f, 30.0f};  // start for a finger that pinches
  switch (g) {
    case Gesture::k1:
      return {{E, F, F, F, kThumbOverFist}, 0};
    case Gesture::k2:
      return {{S, S, F, F, kThumbOverFist}, 0};
    case Gesture::k3:
      return {{S, S, F, F, kThumbOut}, 0};
    case Gesture::k4:
      return {{S, S, S, S, kThumbFolded}, 0};
    case Gesture::k5:
      return {{S, S, S, S, kThumbOut}, 0};
    case Gesture::k6:
      return {{E, E, E, P, kThumbPinch}, 1u << kLittle};
    case Gesture::k7:
      return {{E, E, P, E, kThumbPinch}, 1u << kRing};
    case Gesture::k8:
      return {{E, P, E, E, kThumbPinch}, 1u << kMiddle};
    case Gesture::k9:
      return {{P, E, E, E, kThumbPinch}, 1u << kIndex};
    case Gesture::kI:
      return {{F, F, F, S, kThumbOverFist}, 0};
    case Gesture::kIP:
      return {{P, F, F, F, kThumbPinch}, 1u << kIndex};
    case Gesture::kL:
      return {{E, F, F, F, kThumbOut}, 0};
    case Gesture::kMP:
      return {{E, P, F, F, kThumbPinch}, 1u << kMiddle};
    case Gesture::kRP:
      return {{E, E, P, F, kThumbPinch}, 1u << kRing};
    case Gesture::kT:
      return {{F, F, F, F, kThumbTuck}, 0};
    case Gesture::kTIP:
      return {{P, P, H, H, kThumbPinch}, (1u << kIndex) | (1u << kMiddle)};
    case Gesture::kY:
      return {{F, F, F, S, kThumbOut}, 0};
  }
  return {{E, E, E, E, kThumbOut}, 0};
}

// Moves the thumb (4 dof) and the touching fingers (MCP, PIP; DIP follows) until the thumb tip
// touches each touching finger's tip, by coordinate descent within the limits.
void solve_contacts(const HandShape& shape, HandPose& pose, unsigned mask) {
  if (mask == 0) return;
  const HandPose start = pose;
  const float ratio = joint_limits().dip_ratio;
  auto cost = [&](const HandPose& p) {
    const Joints j = joints_local(shape, p);
    float c = 0.0f;
    const Eigen::Vector3f tt = j[kThumbTip];
    for (int f = 0; f < 4; ++f) {
      if (!(mask & (1u << f))) continue;
      const float want = 0.9f * (shape.fingers[kThumb].radius[3] + shape.fingers[f].radius[3]);
      const float d = (tt - j[finger_joint(f, 3)]).norm() - want;
      c += d * d;
    }
    float reg = 0.0f;
    for (int f = 0; f < kNumFingers; ++f)
      for (int k = 0; k < 4; ++k)
        reg += (p.finger[f][k] - start.finger[f][k]) * (p.finger[f][k] - start.finger[f][k]);
    return c + 0.002f * reg;
  };
  std::array<float*, 4 + 2 * 4> dof{};
  int n = 0;
  for (int k = 0; k < 4; ++k) dof[n++] = &pose.finger[kThumb][k];
  for (int f = 0; f < 4; ++f)
    if (mask & (1u << f)) {
      dof[n++] = &pose.finger[f][1];
      dof[n++] = &pose.finger[f][2];
    }
  auto couple = [&](HandPose& p) {
    for (int f = 0; f < 4; ++f)
      if (mask & (1u << f)) p.finger[f][3] = ratio * p.finger[f][2];
  };
  float best = cost(pose);
  float step = 8.0f;
  for (int iter = 0; iter < 80 && step > 0.05f; ++iter) {
    bool improved = false;
    for (int i = 0; i < n; ++i) {
      for (float dir : {1.0f, -1.0f}) {
        const float old = *dof[i];
        *dof[i] = old + dir * step;
        couple(pose);
        HandPose clamped = clamp_to_limits(pose);
        const float c = cost(clamped);
        if (c < best) {
          best = c;
          pose = clamped;
          improved = true;
          break;
        }
        *dof[i] = old;
        couple(pose);
      }
    }
    if (!improved) step *= 0.5f;
  }
  pose = clamp_to_limits(pose);
}

}  // namespace

HandPose gesture_pose(Gesture g, const HandShape& shape, Rng* jitter) {
  const GestureSpec s = spec(g);
  HandPose p;
  p.finger = s.angles;
  if (jitter) {
    for (auto& f : p.finger)
      for (auto& a : f) a += jitter->normal(0.0f, 5.0f);
    p.wrist_flex = jitter->normal(0.0f, 15.0f);
    p.wrist_deviation = jitter->normal(5.0f, 8.0f);
  }
  // Touching fingers keep the DIP at the coupling ratio while solving.
  for (int f = 0; f < 4; ++f)
    if (s.touch_mask & (1u << f)) p.finger[f][3] = joint_limits().dip_ratio * p.finger[f][2];
  p = clamp_to_limits(p);
  solve_contacts(shape, p, s.touch_mask);
  return p;
}

}  // namespace palmtree::train
