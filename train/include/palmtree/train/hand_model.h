// Articulated right-hand model for the synthetic renderer (docs/renderer.md).
//
// Hand-local frame (DESIGN.md): wrist joint at the origin, +y toward the middle finger's MCP,
// +z out of the palm (palmar side), +x = y x z, which for a right hand points to the thumb
// (radial) side. Millimetres and degrees throughout.
//
// Geometry is a sphere-mesh (Tkach et al. 2016): every bone is the convex hull of two spheres
// (a "pill": two spheres joined by a tangent cone), the palm is the union of two "wedges"
// (convex hulls of three spheres) and the forearm stub is two pills (radius and ulna).
#pragma once

#include <palmtree/types.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <string_view>

namespace palmtree::train {

// Small, fast, portable random generator (xoshiro256** seeded by splitmix64). The same
// (seed, stream) gives the same numbers on every platform and standard library.
class Rng {
 public:
  explicit Rng(std::uint64_t seed, std::uint64_t stream = 0);
  std::uint64_t next();
  float uniform();                  // [0, 1)
  float uniform(float a, float b);  // [a, b)
  float normal();                   // standard normal (Box-Muller)
  float normal(float mean, float sd) { return mean + sd * normal(); }
  int below(int n);  // 0..n-1
  bool chance(float p) { return uniform() < p; }

 private:
  std::uint64_t s_[4];
  float spare_ = 0.0f;
  bool has_spare_ = false;
};

// ---- Shape ---------------------------------------------------------------------------------

struct FingerShape {
  // Hand-local position of the finger's first joint: the MCP for fingers, the CMC (MSRA's
  // "thumb_mcp", joint 17) for the thumb.
  Eigen::Vector3f base{0, 0, 0};
  // Bone lengths (mm): fingers proximal, middle, distal phalanx (DIP to the TIP joint); thumb
  // metacarpal, proximal, distal.
  std::array<float, 3> length{0, 0, 0};
  // Sphere radii at the four joints (MCP, PIP, DIP, TIP; thumb CMC, MCP, IP, TIP).
  std::array<float, 4> radius{0, 0, 0, 0};
  // Rest direction in the palm plane, degrees from +y toward +x (fingers only).
  float splay = 0.0f;
};

struct HandShape {
  std::array<FingerShape, kNumFingers> fingers{};  // MSRA order: index, middle, ring, little, thumb
  // Palm sphere-mesh: 0 index knuckle, 1 little knuckle, 2 ulnar wrist, 3 radial wrist.
  // Wedges (0, 1, 2) and (0, 2, 3).
  std::array<Eigen::Vector3f, 4> palm_centre{};
  std::array<float, 4> palm_radius{};
  // Forearm stub: two pills (radial, ulnar) from the wrist toward the elbow.
  float forearm_length = 250.0f;  // not scaled with the hand by sample_shape
  float forearm_radius = 17.0f;   // at the wrist; grows by 15 % toward the elbow
  float forearm_half_width = 13.0f;
  // Optional extras on the forearm (none by default; drawn by the generator's forearm family,
  // SynthConfig::forearm_min/max). Not scaled by scale().
  float sleeve_start = 0.0f;  // mm from the wrist where a sleeve starts; 0 = no sleeve
  float sleeve_extra = 0.0f;  // the sleeve's radius beyond the forearm's (mm)
  float band_width = 0.0f;    // a wrist band (strap) this wide (mm); 0 = none
  float band_offset = 0.0f;   // its centre, mm from the wrist toward the elbow

  // Wrist to the middle fingertip joint with the hand flat (mm).
  float hand_length() const;
  // Midpoint between the wrist and the middle MCP at rest (the placement anchor).
  Eigen::Vector3f palm_centre_point() const;
  // Uniform scale about the wrist (lengths, radii, positions).
  void scale(float s);
};

// A mid-size adult hand (hand length 187 mm).
HandShape default_shape();
// A random adult right hand: hand length ~N(185, 10) clamped to [165, 205] mm, per-finger
// length and width factors, palm width and thickness factors (docs/renderer.md).
HandShape sample_shape(Rng& rng);
// Randomised proportions (SynthConfig::randomise_proportions), independent of size: palm
// length and breadth x U(0.88, 1.12), each finger's length x U(0.9, 1.1), finger and palm
// thickness x U(0.8, 1.2), the thumb base moved by up to 5 mm (x, y) and 2 mm (z), the knuckle
// arc varied (index, ring, little MCP y offsets +- 4 mm, the palm knuckle spheres follow). The
// hand length is restored afterwards (the middle MCP stays on +y).
void randomise_proportions(HandShape& h, Rng& rng);
// Scales the hand about the wrist to this hand length (mm), keeping the forearm's length.
void set_hand_length(HandShape& h, float length);

// ---- Articulation --------------------------------------------------------------------------

// All angles in degrees. Lerp-able: every field interpolates linearly.
struct HandPose {
  // Fingers f = 0..3 (index, middle, ring, little): {abduction, MCP flexion, PIP flexion, DIP
  // flexion}. Abduction > 0 spreads the finger away from the middle finger (index and middle:
  // toward the thumb side; ring and little: toward the ulnar side). Flexion > 0 bends toward
  // the palm (+z).
  // Thumb f = 4: {CMC abduction (out of the palm plane, toward +z), CMC flexion (across the
  // palm toward the little finger), MCP flexion, IP flexion}.
  std::array<std::array<float, 4>, kNumFingers> finger{};
  float wrist_flex = 0.0f;       // forearm tilt about hand-local x (> 0: forearm toward +z)
  float wrist_deviation = 0.0f;  // forearm tilt about hand-local z (> 0: forearm toward +x)
};

struct Range {
  float lo, hi;
  float clamp(float v) const { return v < lo ? lo : (v > hi ? hi : v); }
  bool contains(float v, float eps = 1e-3f) const { return v >= lo - eps && v <= hi + eps; }
};

struct JointLimits {
  Range abduction{-20, 20};
  Range mcp{-20, 90};
  Range pip{0, 110};
  Range dip{-10, 90};
  float dip_ratio = 2.0f / 3.0f;  // DIP ~ dip_ratio * PIP ...
  float dip_slack = 20.0f;        // ... within +- dip_slack degrees
  Range thumb_cmc_abd{-20, 50};
  Range thumb_cmc_flex{-20, 50};
  Range thumb_mcp{-10, 60};
  Range thumb_ip{-15, 80};
  Range wrist_flex{-60, 60};
  Range wrist_deviation{-20, 30};
};
const JointLimits& joint_limits();

// Projects a pose onto the limits (including the DIP-PIP coupling band).
HandPose clamp_to_limits(const HandPose& p);
bool within_limits(const HandPose& p);
// Component-wise a + t (b - a).
HandPose lerp(const HandPose& a, const HandPose& b, float t);

// A continuous random articulation within the limits (mixture of relaxed, open, curled and
// uniform fingers, correlated abduction, DIP coupled to PIP).
HandPose sample_pose(Rng& rng);

// The 17 MSRA-15 gestures, approximated (docs/renderer.md describes each).
enum class Gesture : int {
  k1,
  k2,
  k3,
  k4,
  k5,
  k6,
  k7,
  k8,
  k9,
  kI,
  kIP,
  kL,
  kMP,
  kRP,
  kT,
  kTIP,
  kY
};
using palmtree::kNumGestures;              // types.h: the runtime's gesture classes
std::string_view gesture_name(Gesture g);  // "1" .. "Y" (MSRA folder names)
// The gesture named `name` (an MSRA folder name, "1" .. "Y"): its index, -1 for any other name.
// (Inline over types.h's kGestureNames: the dataset readers use it without the renderer.)
inline int gesture_index(std::string_view name) {
  for (int g = 0; g < kNumGestures; ++g)
    if (name == kGestureNames[static_cast<std::size_t>(g)]) return g;
  return -1;
}
// The gesture's pose for this shape (thumb-to-fingertip contacts are solved for the shape).
// With `jitter`, every angle is perturbed by ~N(0, 5 deg) before the contacts are solved.
HandPose gesture_pose(Gesture g, const HandShape& shape, Rng* jitter = nullptr);

// ---- Kinematics ----------------------------------------------------------------------------

struct Skeleton {
  Joints joints{};  // hand-local, MSRA order
  // Orientation of each bone (columns: lateral, along the bone, flexion direction), finger f
  // bone b at 3 f + b.
  std::array<Eigen::Matrix3f, 3 * kNumFingers> bone{};
  Eigen::Matrix3f forearm = Eigen::Matrix3f::Identity();  // columns as above; col(1) = elbow->wrist
};

Skeleton forward_kinematics(const HandShape& shape, const HandPose& pose);
// The 21 joints in hand-local coordinates.
inline Joints joints_local(const HandShape& shape, const HandPose& pose) {
  return forward_kinematics(shape, pose).joints;
}

}  // namespace palmtree::train
