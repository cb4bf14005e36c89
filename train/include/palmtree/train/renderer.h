// Synthetic depth renderer: sphere-mesh hand (hand_model.h) ray cast per pixel through a pinhole
// camera, with a depth-sensor noise model, optional scene clutter and exact ground truth
// (joints, analytic normals, part labels). Conventions: docs/renderer.md.
#pragma once

#include <palmtree/train/frame.h>
#include <palmtree/train/hand_model.h>
#include <palmtree/train/sensor_family.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string_view>
#include <vector>

namespace palmtree::train {

// ---- Scene primitives (camera frame, mm) ---------------------------------------------------

struct Sphere {
  Eigen::Vector3f c{0, 0, 0};
  float r = 0.0f;
};

// Convex hull of two spheres: the spheres joined by their tangent cone.
struct Pill {
  Sphere a, b;
  std::uint8_t label = part::kNone;
};

// One face of a wedge (convex hull of three spheres): the triangle of the tangent points on one
// of the two planes tangent to all three spheres. `n` is the outward unit normal.
struct Triangle {
  std::array<Eigen::Vector3f, 3> v{};
  Eigen::Vector3f n{0, 0, 0};
  std::uint8_t label = part::kNone;
};

// An infinite plane through `q` with unit normal `n` (facing the camera), visible only where
// the camera-frame z of the surface point is >= z_min.
struct Plane {
  Eigen::Vector3f n{0, 0, -1};
  Eigen::Vector3f q{0, 0, 1000};
  float z_min = 0.0f;
  std::uint8_t label = part::kClutter;
};

// The solid {c + axes u : |u| <= 1}: the columns of `axes` are the semi-axes (direction times
// radius; orthogonal for the hand model, any non-singular matrix works). Analytic normal
// axes^-T u. With half_length h > 0 it is stretched into an elliptic cylinder with
// half-ellipsoid caps: {c + axes u : u within 1 of the segment [-h, h] along the unit y axis}
// (the affine image of a pill; the forearm).
struct Ellipsoid {
  Eigen::Vector3f c{0, 0, 0};
  Eigen::Matrix3f axes = Eigen::Matrix3f::Identity();
  std::uint8_t label = part::kNone;
  float half_length = 0.0f;
};

struct Scene {
  std::vector<Pill> pills;
  std::vector<Triangle> triangles;
  std::vector<Plane> planes;
  std::vector<Ellipsoid> ellipsoids;

  // Adds the two tangent-plane faces of the wedge hull(s0, s1, s2) (not its three pills).
  // Returns false (adding nothing) when no tangent plane exists (one sphere swallows another).
  bool add_wedge_faces(const Sphere& s0, const Sphere& s1, const Sphere& s2, std::uint8_t label);
  // The full wedge: its three edge pills and its two faces.
  void add_wedge(const Sphere& s0, const Sphere& s1, const Sphere& s2, std::uint8_t label);
  void append(const Scene& other);
  // Largest camera-frame z reached by the pills, triangles and ellipsoids (planes ignored).
  float max_z() const;
};

// Which surface model dresses the skeleton (docs/renderer.md). Both share forward_kinematics,
// so the ground-truth joints are defined the same way.
//   kSphereMesh: pills and wedges (Tkach et al. 2016), the training surface;
//   kEllipsoid:  an independent surface of ellipsoids (phalanges, joints, knuckle bumps, nails,
//                a three-ellipsoid palm slab, thenar, an elliptic forearm), for cross-model tests.
enum class HandSurface { kSphereMesh, kEllipsoid };
std::string_view surface_name(HandSurface s);  // "sphere", "ellipsoid"

// The hand (and forearm stub) as camera-frame primitives. Labels: part::kPalm, finger bones
// part::finger_bone(f, b) (thumb bone 0 = metacarpal/thenar), part::kForearm (forearm, sleeve,
// wrist band).
Scene hand_scene(const HandShape& shape, const HandPose& pose,
                 const Eigen::Isometry3f& camera_from_hand, bool forearm = true,
                 HandSurface surface = HandSurface::kSphereMesh);
// The ellipsoid surface (same as hand_scene(..., HandSurface::kEllipsoid)): only ellipsoids.
Scene hand_scene_ellipsoid(const HandShape& shape, const HandPose& pose,
                           const Eigen::Isometry3f& camera_from_hand, bool forearm = true);

// ---- Viewpoint -----------------------------------------------------------------------------

// Where the hand is, seen from the camera. Angles in degrees (docs/renderer.md):
//   R = Rz(roll) * Rx(pitch) * Ry(yaw) * diag(1, -1, -1)   (rotations about camera axes)
// yaw = pitch = roll = 0: palm facing the camera, fingers up (image -y), thumb to image +x.
// yaw > 0 turns the palm toward image -x (the thumb comes toward the camera); pitch > 0 tips
// the fingers toward the camera (pitch 90: fingers along -z, palm facing image +y, forearm
// pointing away from the camera); roll > 0 turns the image of the hand clockwise. `position` is the
// camera-frame position of the palm centre (midpoint of the wrist and the middle MCP,
// HandShape::palm_centre_point()).
struct Viewpoint {
  float yaw = 0.0f, pitch = 0.0f, roll = 0.0f;
  Eigen::Vector3f position{0.0f, 0.0f, 400.0f};
};
Eigen::Matrix3f view_rotation(float yaw, float pitch, float roll);
Eigen::Isometry3f camera_from_hand(const HandShape& shape, const Viewpoint& view);
Viewpoint lerp(const Viewpoint& a, const Viewpoint& b, float t);

// ---- Sensor --------------------------------------------------------------------------------

struct SensorModel {
  bool noise = true;  // false: exact float depth, no missing pixels, no speckles
  // Gaussian depth noise sd(z) = sigma_scale * (sigma_base + sigma_quad * (z / 400 mm)^2) mm.
  float sigma_base = 0.4f;
  float sigma_quad = 1.2f;
  float sigma_scale = 1.0f;
  float quantum = 1.0f;  // depth quantisation step (mm), applied after the noise
  // Missing at grazing angles: c = |n . ray| / |ray|; c < grazing_lo always missing, the
  // probability falls linearly to 0 at grazing_hi.
  float grazing_lo = 0.07f;
  float grazing_hi = 0.20f;
  float dropout = 0.003f;  // probability of a random missing pixel
  int speckles = 6;        // isolated outlier pixels on empty background (label kClutter)

  // The Gaussian sd at depth z (mm), as the renderer draws it.
  float sigma_at(float z) const {
    return sigma_scale * (sigma_base + sigma_quad * z * z * (1.0f / (400.0f * 400.0f)));
  }
  // What a measurement of the depth noise reads (train/depth_noise.h): that sd with the
  // quantisation's uniform error (quantum^2 / 12) added in quadrature.
  double measured_sd_at(float z) const {
    const double g = sigma_at(z), q = quantum;
    return std::sqrt(g * g + q * q / 12.0);
  }
};

// ---- Rendering -----------------------------------------------------------------------------

struct RayHit {
  bool hit = false;
  float t = 0.0f;  // along (x, y, 1): equals the camera-frame depth z of the hit
  Eigen::Vector3f normal{0, 0, 0};
  std::uint8_t label = part::kNone;
};
// The nearest surface along the ray from the camera centre with direction (x, y, 1), by brute
// force over every primitive (the reference for the rasteriser).
RayHit cast_ray(const Scene& scene, float x, float y);

// Rasterises the scene: each primitive is intersected exactly for the pixels of its projected
// bounding box (z-buffer). Frame: depth (mm, 0 = nothing or missing), labels, normals (exact,
// unit, toward the camera, for hand AND forearm pixels; zero elsewhere, including clutter), no
// joints. Pixels that lose their depth to the sensor model lose their label and normal too, so
// label != kNone <=> depth > 0. Deterministic in noise_seed.
Frame render_scene(const Scene& scene, const Intrinsics& K, const SensorModel& sensor,
                   std::uint64_t noise_seed);

// Hand + optional clutter -> frame with joints (camera frame) and has_joints = true.
Frame render(const HandShape& shape, const HandPose& pose,
             const Eigen::Isometry3f& camera_from_hand, const Intrinsics& K,
             const SensorModel& sensor, std::uint64_t noise_seed, const Scene* clutter = nullptr,
             HandSurface surface = HandSurface::kSphereMesh);

// ---- Generator -----------------------------------------------------------------------------

struct SynthConfig {
  Intrinsics K = Intrinsics::msra();
  float yaw_min = -70, yaw_max = 70, pitch_min = -15, pitch_max = 85, roll_min = -30,
        roll_max = 30;                   // degrees
  float dist_min = 200, dist_max = 600;  // mm, wrist/palm centre distance
  bool noise = true;
  // Per-frame SensorModel::sigma_scale, uniform in [sigma_scale_min, sigma_scale_max]: depth
  // noise sd 0.02-0.14 mm + 0.06-0.36 mm (z / 400 mm)^2, calibrated against the real frames in
  // tests/data/real (`palmtree noise`, docs/renderer.md).
  float sigma_scale_min = 0.05f, sigma_scale_max = 0.3f;
  bool clutter = false;
  enum class Poses { kRandom, kGestures, kMixed } poses = Poses::kMixed;

  // ---- The randomised shape/scene family (docs/renderer.md), all off by default. The default
  // values give exactly the frames of the plain generator; the new draws come from a separate
  // stream per frame, Rng(seed, index ^ kFamilyStream), so the pose, viewpoint and clutter of
  // frame i stay those of the default sequence (except where an option replaces them).
  HandSurface surface = HandSurface::kSphereMesh;
  // With surface kSphereMesh: the fraction of frames drawn with the ellipsoid surface instead.
  float ellipsoid_fraction = 0.0f;
  // Hand length (wrist to middle tip, mm). [165, 205] = today's N(185, 10) clamped to it;
  // any other range: uniform in [hand_length_min, hand_length_max].
  float hand_length_min = 165.0f, hand_length_max = 205.0f;
  bool randomise_proportions = false;  // randomise_proportions() per frame (hand_model.h)
  // Forearm length past the wrist, uniform in [forearm_min, forearm_max] mm; 0 0 = today's
  // default forearm, 360-540 mm of two pills. When set, also: forearm thickness x U(0.8, 1.25), a
  // sleeve with probability 0.3 (starting 20-150 mm from the wrist, 6-20 mm thicker, label
  // kForearm) and a wrist band with probability 0.15 (label kForearm).
  float forearm_min = 0.0f, forearm_max = 0.0f;
  // Per frame one sensor model of the family (sensor_family.h) replaces SensorModel's noise
  // (only with noise on).
  bool sensor_family = false;
  // With sensor_family: every frame takes this member (a SensorKind, 0..5) instead of the drawn
  // one, all else drawn as before (sample_sensor_family's forced_kind); -1: drawn.
  int sensor_kind = -1;
  // Per frame a camera (camera_intrinsics_family: 320x240 or 640x480, horizontal FoV 60-90
  // deg) and a palm distance U(200, 900) mm instead of K / dist_min..dist_max. The frames' K
  // then vary: in-memory use (eval sets); an MSRA folder holds one camera.
  bool camera_family = false;

  bool family_is_default() const {
    return surface == HandSurface::kSphereMesh && ellipsoid_fraction <= 0.0f &&
           hand_length_min == 165.0f && hand_length_max == 205.0f && !randomise_proportions &&
           forearm_max <= 0.0f && !sensor_family && !camera_family && clutter_fraction <= 0.0f;
  }
  // Clutter (as `clutter`) on this fraction of the frames, drawn from the family stream (with
  // `clutter` on, every frame has it).
  float clutter_fraction = 0.0f;
};

// Named families for the CLI commands (synth, eval --synth, train --synth):
//   "default": leaves cfg as it is;
//   "random":  randomised proportions, hand length 140-235 mm, forearm 20-400 mm, sensor family,
//              sphere-mesh surface (training);
//   "cross":   "random" with the ellipsoid surface (the held-out cross-model set);
//   "cross-camera": "cross" plus the camera family (in-memory eval only: per-frame cameras).
// Returns false (cfg unchanged) for an unknown name.
bool apply_family(std::string_view name, SynthConfig& cfg);
inline constexpr std::string_view kFamilyNames = "default|random|cross|cross-camera";

// Per-frame camera of the camera family: 320x240 or 640x480 (probability 0.5 each), fx = fy
// from a horizontal FoV U(60, 90) deg, principal point within 2 % of the image centre.
Intrinsics camera_intrinsics_family(Rng& rng);

// Everything that defines one synthetic frame.
struct SynthSample {
  HandShape shape;
  HandPose pose;
  Viewpoint view;
  int gesture = -1;  // Gesture index, -1 for a random articulation
  Scene clutter;     // camera frame, label kClutter; empty without clutter
  SensorModel sensor;
  std::uint64_t noise_seed = 0;
  HandSurface surface = HandSurface::kSphereMesh;
  std::optional<Intrinsics> K;                  // per-frame camera; nullopt: the config's
  std::optional<SensorFamilyModel> sensor_fam;  // replaces `sensor`'s noise when set
};

class SynthGenerator {
 public:
  SynthGenerator(SynthConfig cfg, std::uint64_t seed);
  // Frame `index` of the sequence for this seed: deterministic in (seed, index), independent of
  // call order, safe to call from several threads at once.
  Frame render(std::uint64_t index) const;
  // The parameters of frame `index` (what render(index) draws).
  SynthSample sample(std::uint64_t index) const;
  Frame render(const SynthSample& s) const;
  // For smooth sequences: a's shape, clutter and sensor, pose and viewpoint interpolated
  // linearly from a (t = 0) to b (t = 1), noise from noise_seed.
  static SynthSample blend(const SynthSample& a, const SynthSample& b, float t,
                           std::uint64_t noise_seed);
  Frame render_blend(const SynthSample& a, const SynthSample& b, float t,
                     std::uint64_t noise_seed) const {
    return render(blend(a, b, t, noise_seed));
  }
  const SynthConfig& config() const { return cfg_; }
  std::uint64_t seed() const { return seed_; }

 private:
  SynthConfig cfg_;
  std::uint64_t seed_;
};

}  // namespace palmtree::train
