// Second hand surface (ellipsoids), randomised shape/scene family, sensor family.
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <set>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

std::uint64_t fnv(std::uint64_t h, const void* p, std::size_t n) {
  const auto* b = static_cast<const unsigned char*>(p);
  for (std::size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 0x100000001b3ull;
  return h;
}

std::uint64_t frame_hash(const Frame& f) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  h = fnv(h, f.depth.data(), f.depth.size() * sizeof(float));
  h = fnv(h, f.normals.data(), f.normals.size() * sizeof(float));
  h = fnv(h, f.labels.data(), f.labels.size());
  h = fnv(h, f.joints.data(), sizeof(Joints));
  return h;
}

}  // namespace

TEST_CASE("default configs render the same frames as before the family options",
          "[renderer][family][regression]") {
  SynthConfig noisy;
  SynthConfig exact;
  exact.noise = false;
  SynthConfig clutter;
  clutter.clutter = true;
  const SynthGenerator g0(noisy, 1), g1(exact, 3), g2(clutter, 2);
  std::uint64_t h0 = 0, h1 = 0, h2 = 0;
  for (std::uint64_t i = 0; i < 6; ++i) {
    h0 = h0 * 31 + frame_hash(g0.render(i));
    h1 = h1 * 31 + frame_hash(g1.render(i));
    h2 = h2 * 31 + frame_hash(g2.render(i));
  }
  // Reference values computed on the code before the family options existed (eb17f7b), x86-64
  // gcc: float rounding (FMA contraction) may differ on other targets.
#if defined(__x86_64__)
  CHECK(h0 == 17961236181819053346ull);
  CHECK(h1 == 14014873610361586404ull);
  CHECK(h2 == 13265515064465352235ull);
#else
  (void)h0;
  (void)h1;
  (void)h2;
#endif
}

namespace {

Eigen::Vector3f fam_normal_at(const Frame& f, std::size_t k) {
  return {f.normals[3 * k], f.normals[3 * k + 1], f.normals[3 * k + 2]};
}

bool fam_hand_or_forearm(std::uint8_t l) { return part::is_hand(l) || l == part::kForearm; }

SensorModel fam_exact_sensor() {
  SensorModel s;
  s.noise = false;
  return s;
}

// Every pixel of the rasterised frame against the brute-force ray cast: depth, label and
// normal bit for bit.
int raster_mismatches(const Scene& scene, const Intrinsics& K, int* hits) {
  const Frame f = render_scene(scene, K, fam_exact_sensor(), 1);
  int bad = 0;
  *hits = 0;
  for (int v = 0; v < K.height; ++v)
    for (int u = 0; u < K.width; ++u) {
      const std::size_t k = static_cast<std::size_t>(v) * K.width + u;
      const RayHit h = cast_ray(scene, (u - K.cx) / K.fx, (v - K.cy) / K.fy);
      *hits += h.hit;
      const bool normal_ok = fam_hand_or_forearm(h.label) ? fam_normal_at(f, k) == h.normal
                                                          : fam_normal_at(f, k).isZero();
      bad += f.depth[k] != (h.hit ? h.t : 0.0f) || f.labels[k] != h.label || !normal_ok;
    }
  return bad;
}

// Label/depth/normal invariants of any rendered frame.
void check_invariants(const Frame& f) {
  const std::size_t N = f.depth.size();
  REQUIRE(f.labels.size() == N);
  REQUIRE(f.normals.size() == 3 * N);
  int bad = 0;
  for (std::size_t k = 0; k < N; ++k) {
    const bool has = f.depth[k] > 0.0f;
    bad += has != (f.labels[k] != part::kNone);
    bad += !std::isfinite(f.depth[k]);
    const Eigen::Vector3f n = fam_normal_at(f, k);
    if (fam_hand_or_forearm(f.labels[k]))
      bad += std::fabs(n.norm() - 1.0f) > 1e-4f;
    else
      bad += !n.isZero();
  }
  CHECK(bad == 0);
}

// An exact frame of the ellipsoid hand in front of a wall (depth edges on both sides).
Frame hand_on_wall(std::uint64_t seed, float wall_z, HandSurface surface,
                   Scene* scene_out = nullptr) {
  Rng rng(seed);
  const HandShape shape = sample_shape(rng);
  const HandPose pose = gesture_pose(Gesture::k5, shape);
  Viewpoint view;
  view.position = Eigen::Vector3f(0.0f, 0.0f, 450.0f);
  const Eigen::Isometry3f T = camera_from_hand(shape, view);
  Scene scene = hand_scene(shape, pose, T, true, surface);
  if (wall_z > 0.0f) {
    Plane p;
    p.q = Eigen::Vector3f(0.0f, 0.0f, wall_z);
    scene.planes.push_back(p);
  }
  Frame f = render_scene(scene, Intrinsics::msra(), fam_exact_sensor(), 1);
  if (scene_out) *scene_out = scene;
  return f;
}

}  // namespace

TEST_CASE("ray-ellipsoid intersection: axes, normals, capsules",
          "[renderer][geometry][ellipsoid]") {
  Scene s;
  Ellipsoid e;
  e.c = Eigen::Vector3f(0.0f, 0.0f, 500.0f);
  // Rotated 30 deg about z: semi-axes 40 (x'), 20 (y'), 10 (z).
  const Eigen::Matrix3f R =
      Eigen::AngleAxisf(0.5235988f, Eigen::Vector3f::UnitZ()).toRotationMatrix();
  e.axes = R * Eigen::Vector3f(40.0f, 20.0f, 10.0f).asDiagonal();
  e.label = part::kPalm;
  s.ellipsoids.push_back(e);
  RayHit h = cast_ray(s, 0.0f, 0.0f);
  REQUIRE(h.hit);
  CHECK(h.t == Approx(490.0f).margin(1e-3));
  CHECK(h.normal.z() == Approx(-1.0f).margin(1e-5));
  CHECK(h.label == part::kPalm);
  // Along the long axis at 30 mm: z = 500 - 10 sqrt(1 - (30/40)^2).
  const Eigen::Vector3f q = e.c + R * Eigen::Vector3f(30.0f, 0.0f, 0.0f);
  const float z = 500.0f - 10.0f * std::sqrt(1.0f - 0.5625f);
  h = cast_ray(s, q.x() / z, q.y() / z);  // the ray through the surface point (q.x, q.y, z)
  REQUIRE(h.hit);
  CHECK(h.t == Approx(z).margin(0.01));
  const Eigen::Vector3f p = h.t * Eigen::Vector3f(q.x() / z, q.y() / z, 1.0f);
  const Eigen::Vector3f u = R.transpose() * (p - e.c);  // ellipsoid coordinates
  Eigen::Vector3f want(u.x() / 1600.0f, u.y() / 400.0f, u.z() / 100.0f);
  want = (R * want).normalized();
  CHECK(h.normal.isApprox(want, 1e-3f));
  CHECK(h.normal.norm() == Approx(1.0f).margin(1e-5));
  // Outside the 40 x 20 outline: no hit.
  const Eigen::Vector3f out = e.c + R * Eigen::Vector3f(0.0f, 21.0f, 0.0f);
  CHECK_FALSE(cast_ray(s, out.x() / 500.0f, out.y() / 500.0f).hit);
  // A capsule: half_length 3 along the 20 mm axis -> flat top over +-60 mm.
  s.ellipsoids[0].half_length = 3.0f;
  const Eigen::Vector3f side = e.c + R * Eigen::Vector3f(0.0f, 55.0f, 0.0f);
  h = cast_ray(s, side.x() / 490.0f, side.y() / 490.0f);
  REQUIRE(h.hit);
  CHECK(h.t == Approx(490.0f).margin(0.02));
  CHECK(h.normal.z() == Approx(-1.0f).margin(1e-4));
  const Eigen::Vector3f cap =
      e.c + R * Eigen::Vector3f(0.0f, 70.0f, 0.0f);  // 10 of 20 into the cap
  const float zc = 500.0f - 10.0f * std::sqrt(0.75f);
  h = cast_ray(s, cap.x() / zc, cap.y() / zc);
  REQUIRE(h.hit);
  CHECK(h.t == Approx(zc).margin(0.01));
}

TEST_CASE("ellipsoid scenes: the rasteriser equals the ray cast (depth, labels, normals)",
          "[renderer][ellipsoid]") {
  // Random ellipsoids and capsules with arbitrary orientations, mixed with pills and a plane.
  Rng rng(77);
  Scene s;
  for (int i = 0; i < 25; ++i) {
    Ellipsoid e;
    e.c = Eigen::Vector3f(rng.uniform(-150, 150), rng.uniform(-110, 110), rng.uniform(250, 700));
    const Eigen::Quaternionf qr(rng.normal(), rng.normal(), rng.normal(), rng.normal());
    e.axes =
        qr.normalized().toRotationMatrix() *
        Eigen::Vector3f(rng.uniform(3, 40), rng.uniform(3, 40), rng.uniform(3, 40)).asDiagonal();
    e.half_length = rng.chance(0.3f) ? rng.uniform(0.5f, 4.0f) : 0.0f;
    e.label = static_cast<std::uint8_t>(part::kPalm + rng.below(15));
    s.ellipsoids.push_back(e);
  }
  s.pills.push_back({{{0, 0, 420}, 25}, {{60, 30, 450}, 15}, part::finger_bone(1, 0)});
  Plane wall;
  wall.q = Eigen::Vector3f(0, 0, 650);
  s.planes.push_back(wall);
  int hits = 0;
  CHECK(raster_mismatches(s, Intrinsics::msra(), &hits) == 0);
  CHECK(hits > 5000);
  // The ellipsoid hand for several shapes, poses and viewpoints, both cameras.
  for (std::uint64_t seed = 0; seed < 4; ++seed) {
    Rng r(seed + 100);
    const HandShape shape = sample_shape(r);
    const HandPose pose = seed % 2 ? sample_pose(r) : gesture_pose(Gesture::k5, shape);
    Viewpoint view;
    view.yaw = r.uniform(-60, 60);
    view.pitch = r.uniform(-10, 80);
    view.position = Eigen::Vector3f(0, 0, r.uniform(250, 500));
    const Scene hs = hand_scene_ellipsoid(shape, pose, camera_from_hand(shape, view));
    CHECK(hs.pills.empty());
    CHECK(hs.triangles.empty());
    CHECK(hs.ellipsoids.size() > 40);
    const Intrinsics K = seed == 3 ? Intrinsics::nyu() : Intrinsics::msra();
    CHECK(raster_mismatches(hs, K, &hits) == 0);
    CHECK(hits > 1500);
  }
}

TEST_CASE("ellipsoid hand: labels, normals unit and toward the camera, agree with the depth",
          "[renderer][ellipsoid][normals]") {
  SynthConfig cfg;
  cfg.noise = false;
  cfg.surface = HandSurface::kEllipsoid;
  const SynthGenerator gen(cfg, 5);
  std::vector<float> errs;
  std::set<int> labels;
  for (std::uint64_t i = 0; i < 8; ++i) {
    const SynthSample smp = gen.sample(i);
    CHECK(smp.surface == HandSurface::kEllipsoid);
    const Frame f = gen.render(smp);
    check_invariants(f);
    const Intrinsics& K = f.K;
    const int W = K.width;
    for (int v = 1; v + 1 < K.height; ++v)
      for (int u = 1; u + 1 < W; ++u) {
        const std::size_t k = static_cast<std::size_t>(v) * W + u;
        if (!fam_hand_or_forearm(f.labels[k])) continue;
        labels.insert(f.labels[k]);
        const Eigen::Vector3f n = fam_normal_at(f, k);
        const Eigen::Vector3f p = K.backproject(u, v, f.depth[k]);
        REQUIRE(n.dot(p) < 0.0f);
        bool smooth = true;
        for (int dv = -1; dv <= 1 && smooth; ++dv)
          for (int du = -1; du <= 1 && smooth; ++du) {
            const std::size_t q = k + dv * W + du;
            smooth = f.labels[q] == f.labels[k] && std::fabs(f.depth[q] - f.depth[k]) < 3.0f;
          }
        if (!smooth) continue;
        const Eigen::Vector3f px =
            K.backproject(u + 1, v, f.depth[k + 1]) - K.backproject(u - 1, v, f.depth[k - 1]);
        const Eigen::Vector3f py =
            K.backproject(u, v + 1, f.depth[k + W]) - K.backproject(u, v - 1, f.depth[k - W]);
        Eigen::Vector3f fd = px.cross(py).normalized();
        if (fd.dot(p) > 0) fd = -fd;
        errs.push_back(std::acos(std::clamp(fd.dot(n), -1.0f, 1.0f)) * 180.0f / 3.14159265f);
      }
    // The joints are those of the same skeleton (forward_kinematics).
    const Joints local = joints_local(smp.shape, smp.pose);
    const Eigen::Isometry3f T = camera_from_hand(smp.shape, smp.view);
    for (int j = 0; j < kNumJoints; ++j) CHECK((f.joints[j] - T * local[j]).norm() < 1e-3f);
  }
  REQUIRE(errs.size() > 2000);
  std::nth_element(errs.begin(), errs.begin() + errs.size() / 2, errs.end());
  CHECK(errs[errs.size() / 2] < 5.0f);
  CHECK(labels.count(part::kPalm) == 1);
  CHECK(labels.count(part::kForearm) == 1);
  CHECK(labels.size() >= 12);  // palm, forearm and most finger bones
}

TEST_CASE("ellipsoid and sphere-mesh hands differ but cover the same place",
          "[renderer][ellipsoid]") {
  const Frame a = hand_on_wall(3, 0.0f, HandSurface::kSphereMesh);
  const Frame b = hand_on_wall(3, 0.0f, HandSurface::kEllipsoid);
  int na = 0, nb = 0, both = 0, differ = 0;
  for (std::size_t k = 0; k < a.depth.size(); ++k) {
    const bool ha = part::is_hand(a.labels[k]), hb = part::is_hand(b.labels[k]);
    na += ha;
    nb += hb;
    both += ha && hb;
    differ += ha && hb && std::fabs(a.depth[k] - b.depth[k]) > 1.0f;
  }
  CHECK(na > 2000);
  CHECK(nb > 2000);
  CHECK(both > 0.7 * std::min(na, nb));  // the same hand, roughly
  CHECK(differ > 0.3 * both);            // but a different surface
}
