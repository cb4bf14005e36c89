// Second hand surface (ellipsoids), randomised shape/scene family, sensor family.
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <set>
#include <thread>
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

TEST_CASE("family: hand length range, proportions, forearm", "[renderer][family]") {
  SynthConfig cfg;
  cfg.hand_length_min = 140.0f;
  cfg.hand_length_max = 235.0f;
  const SynthGenerator wide(cfg, 8);
  float lo = 1e9f, hi = 0.0f;
  for (std::uint64_t i = 0; i < 300; ++i) {
    const float L = wide.sample(i).shape.hand_length();
    REQUIRE(L >= 140.0f - 0.01f);
    REQUIRE(L <= 235.0f + 0.01f);
    lo = std::min(lo, L);
    hi = std::max(hi, L);
  }
  CHECK(lo < 150.0f);
  CHECK(hi > 225.0f);

  // Proportions alone keep the default length distribution (the same length per frame) and
  // the pose and viewpoint of the default sequence; the middle MCP stays on +y.
  SynthConfig prop;
  prop.randomise_proportions = true;
  const SynthGenerator gp(prop, 8), g0(SynthConfig{}, 8);
  std::vector<float> breadth_ratio;
  for (std::uint64_t i = 0; i < 200; ++i) {
    const SynthSample a = gp.sample(i), b = g0.sample(i);
    CHECK(a.shape.hand_length() == Approx(b.shape.hand_length()).epsilon(1e-4));
    CHECK(a.view.yaw == b.view.yaw);
    CHECK(a.gesture == b.gesture);
    const Eigen::Vector3f m = a.shape.fingers[kMiddle].base;
    CHECK(std::fabs(m.x()) < 1e-4f);
    CHECK(std::fabs(m.z()) < 1e-4f);
    breadth_ratio.push_back((a.shape.palm_centre[0] - a.shape.palm_centre[1]).norm() /
                            a.shape.fingers[kMiddle].base.y());
  }
  const auto [bmin, bmax] = std::minmax_element(breadth_ratio.begin(), breadth_ratio.end());
  CHECK(*bmax / *bmin > 1.3f);  // palm breadth / length varies by more than the default's

  // Forearm length, and its pixels grow with it.
  SynthConfig shortf, longf;
  shortf.noise = longf.noise = false;
  shortf.forearm_min = shortf.forearm_max = 20.0f;
  longf.forearm_min = longf.forearm_max = 400.0f;
  for (HandSurface surf : {HandSurface::kSphereMesh, HandSurface::kEllipsoid}) {
    shortf.surface = longf.surface = surf;
    const SynthGenerator gs(shortf, 2), gl(longf, 2);
    int ns = 0, nl = 0, sleeves = 0;
    for (std::uint64_t i = 0; i < 40; ++i) {
      const SynthSample s = gs.sample(i);
      CHECK(s.shape.forearm_length == 20.0f);
      sleeves += s.shape.sleeve_start > 0.0f;
      // Nothing of the forearm (sleeve, band) lies beyond its end.
      const Eigen::Isometry3f T = camera_from_hand(s.shape, s.view);
      const Scene sc = hand_scene(s.shape, s.pose, T, true, surf);
      const Eigen::Vector3f wrist = T * joints_local(s.shape, s.pose)[0];
      for (const Pill& p : sc.pills)
        if (p.label == part::kForearm) {
          CHECK((p.a.c - wrist).norm() < 21.0f + s.shape.forearm_half_width);
          CHECK((p.b.c - wrist).norm() < 21.0f + s.shape.forearm_half_width);
        }
      for (const Ellipsoid& e : sc.ellipsoids)
        if (e.label == part::kForearm) CHECK((e.c - wrist).norm() < 21.0f);
      const Frame fs = gs.render(s), fl = gl.render(i);
      check_invariants(fs);
      for (std::size_t k = 0; k < fs.labels.size(); ++k) {
        ns += fs.labels[k] == part::kForearm;
        nl += fl.labels[k] == part::kForearm;
      }
    }
    CHECK(nl > 3 * ns);
    CHECK(sleeves > 3);
  }
}

TEST_CASE("family: sensor members change the frame as intended", "[renderer][family][sensor]") {
  Scene scene;
  const Frame exact = hand_on_wall(4, 700.0f, HandSurface::kEllipsoid, &scene);
  const std::size_t N = exact.depth.size();
  int hand_px = 0;
  for (std::size_t k = 0; k < N; ++k) hand_px += part::is_hand(exact.labels[k]);
  REQUIRE(hand_px > 2000);
  auto pure = [](SensorKind kind) {
    SensorFamilyModel m;
    m.kind = kind;
    m.sigma = 0.0f;
    m.grazing_lo = m.grazing_hi = 0.0f;
    return m;
  };

  SECTION("gaussian: depth-dependent sd") {
    SensorFamilyModel m = pure(SensorKind::kGaussian);
    m.sigma = 1.0f;
    Frame f = exact;
    apply_sensor_family(f, m, 3);
    check_invariants(f);
    double s2 = 0.0;
    int n = 0;
    for (std::size_t k = 0; k < N; ++k)
      if (exact.labels[k] == part::kClutter) {  // the wall at 700 mm
        const double d = f.depth[k] - exact.depth[k];
        s2 += d * d;
        ++n;
      }
    const double want = 1.0 * (0.5 + 0.5 * 1.4 * 1.4);
    CHECK(std::sqrt(s2 / n) == Approx(want).epsilon(0.08));
  }
  SECTION("kinect v1: depth quantised in disparity, step z^2 / const") {
    SensorFamilyModel m = pure(SensorKind::kKinectV1);
    m.disparity_sd = 0.0f;
    Frame f = exact;
    apply_sensor_family(f, m, 3);
    check_invariants(f);
    std::set<float> levels;
    for (std::size_t k = 0; k < N; ++k) {
      if (!(f.depth[k] > 0.0f)) continue;
      const float d = m.disparity_const / f.depth[k];
      REQUIRE(std::fabs(d - std::round(d)) < 2e-3f * d);
      REQUIRE(std::fabs(f.depth[k] - exact.depth[k]) <=
              0.51f * exact.depth[k] * exact.depth[k] / m.disparity_const + 0.01f);
      if (f.depth[k] > 440.0f && f.depth[k] < 460.0f) levels.insert(f.depth[k]);
    }
    REQUIRE(levels.size() > 5);
    // Consecutive levels near 450 mm: about 0.58 mm apart (0.71 mm at 500, 1.82 mm at 800).
    std::vector<float> lv(levels.begin(), levels.end());
    float smin = 1e9f;
    for (std::size_t i = 1; i < lv.size(); ++i) smin = std::min(smin, lv[i] - lv[i - 1]);
    CHECK(smin == Approx(450.0f * 450.0f / m.disparity_const).epsilon(0.05));
    const float wall = f.depth[0];  // the wall's corner pixel, about 700 / cos
    REQUIRE(wall > 700.0f);
    CHECK(m.disparity_const / wall - std::round(m.disparity_const / wall) ==
          Approx(0.0f).margin(1e-3));
    CHECK(m.disparity_const * 1e-6f * 1.0f == Approx(1.0f / 2.85f).epsilon(1e-3));
  }
  SECTION("tof: flying pixels between the depths, eroded silhouette") {
    SensorFamilyModel m = pure(SensorKind::kToF);
    m.fly_prob = 0.5f;
    Frame f = exact;
    apply_sensor_family(f, m, 3);
    check_invariants(f);
    int flying = 0, lost = 0;
    for (std::size_t k = 0; k < N; ++k) {
      if (exact.labels[k] == part::kClutter || exact.labels[k] == part::kNone) {
        if (f.labels[k] == part::kClutter && f.depth[k] < exact.depth[k] - 5.0f) ++flying;
      } else if (f.labels[k] == part::kClutter) {
        ++flying;
        CHECK(f.depth[k] > exact.depth[k]);  // toward the wall
        CHECK(f.depth[k] < 700.0f);
      } else if (f.depth[k] == 0.0f) {
        ++lost;
      }
    }
    CHECK(flying > 50);
    CHECK(lost > 20);
    // No flying pixels: the silhouette is eroded by exactly one pixel, the interior is untouched.
    m.fly_prob = 0.0f;
    Frame g = exact;
    apply_sensor_family(g, m, 3);
    check_invariants(g);
    const int W = exact.K.width;
    int wrong = 0, eroded = 0;
    for (int v = 1; v + 1 < exact.K.height; ++v)
      for (int u = 1; u + 1 < W; ++u) {
        const std::size_t k = static_cast<std::size_t>(v) * W + u;
        if (!fam_hand_or_forearm(exact.labels[k])) continue;
        bool edge = false;
        for (std::size_t q : {k - 1, k + 1, k - W, k + W})
          edge |= exact.depth[q] > exact.depth[k] + m.edge_jump;
        eroded += edge;
        wrong += edge ? g.depth[k] != 0.0f : g.depth[k] != exact.depth[k];
      }
    CHECK(eroded > 200);
    CHECK(wrong == 0);
  }
  SECTION("structured light: shadows on the far surface, on one side of near edges") {
    SensorFamilyModel m = pure(SensorKind::kStructuredLight);
    Frame f = exact;
    apply_sensor_family(f, m, 3);
    check_invariants(f);
    const int W = exact.K.width;
    int shadow = 0, hand_lost = 0;
    for (std::size_t k = 0; k < N; ++k) {
      if (!(exact.depth[k] > 0.0f) || f.depth[k] > 0.0f) continue;
      if (exact.labels[k] == part::kClutter) {
        ++shadow;
        // A nearer pixel within 24 px to the right (+u): the edge that casts it.
        const int u = static_cast<int>(k % W);
        bool near = false;
        for (int d = 1; d <= 24 && u + d < W && !near; ++d)
          near = exact.depth[k + d] > 0.0f && exact.depth[k + d] < exact.depth[k] - 10.0f;
        CHECK(near);
      } else {
        ++hand_lost;  // self-shadowing on the hand is allowed, rare here
      }
    }
    CHECK(shadow > 100);
    CHECK(hand_lost < shadow);
  }
  SECTION("holes: blobs of missing pixels, half on the hand") {
    SensorFamilyModel m = pure(SensorKind::kHoles);
    m.holes = 10;
    m.hole_radius = 3.0f;
    Frame f = exact;
    apply_sensor_family(f, m, 3);
    check_invariants(f);
    int lost_hand = 0, changed = 0;
    for (std::size_t k = 0; k < N; ++k) {
      lost_hand += part::is_hand(exact.labels[k]) && f.depth[k] == 0.0f;
      changed += f.depth[k] != exact.depth[k];
      if (f.depth[k] > 0.0f) REQUIRE(f.depth[k] == exact.depth[k]);  // only removes
    }
    CHECK(lost_hand >= 5);
    CHECK(changed >= 10);
  }
  SECTION("smoothing: edge-preserving blur") {
    SensorFamilyModel g = pure(SensorKind::kGaussian);
    g.sigma = 1.0f;
    SensorFamilyModel m = pure(SensorKind::kSmoothing);
    m.sigma = 1.0f;
    m.smooth_radius = 2;
    m.smooth_range = 8.0f;
    Frame a = exact, b = exact;
    apply_sensor_family(a, g, 3);
    apply_sensor_family(b, m, 3);
    check_invariants(b);
    double ea = 0.0, eb = 0.0;
    int edge_moved = 0;
    for (std::size_t k = 0; k < N; ++k) {
      if (!(exact.depth[k] > 0.0f)) continue;
      REQUIRE(b.depth[k] > 0.0f);  // no pixel lost or gained
      if (exact.labels[k] == part::kClutter) {
        ea += std::pow(a.depth[k] - exact.depth[k], 2.0);
        eb += std::pow(b.depth[k] - exact.depth[k], 2.0);
      } else {
        // Hand pixels are not pulled toward the wall 250 mm behind.
        edge_moved += std::fabs(b.depth[k] - exact.depth[k]) > 10.0f;
      }
    }
    CHECK(eb < 0.3 * ea);
    CHECK(edge_moved == 0);
  }
}

TEST_CASE("family: generator frames, determinism, invariants, named families",
          "[renderer][family][determinism]") {
  SynthConfig cfg;
  REQUIRE(apply_family("cross", cfg));
  CHECK(cfg.surface == HandSurface::kEllipsoid);
  CHECK(cfg.randomise_proportions);
  CHECK(cfg.hand_length_min == 140.0f);
  CHECK(cfg.hand_length_max == 235.0f);
  CHECK(cfg.forearm_min == 20.0f);
  CHECK(cfg.forearm_max == 400.0f);
  CHECK(cfg.sensor_family);
  CHECK_FALSE(cfg.camera_family);
  SynthConfig rnd;
  REQUIRE(apply_family("random", rnd));
  CHECK(rnd.surface == HandSurface::kSphereMesh);
  CHECK(rnd.sensor_family);
  SynthConfig def;
  REQUIRE(apply_family("default", def));
  CHECK(def.family_is_default());
  CHECK_FALSE(apply_family("nope", def));
  CHECK(def.family_is_default());

  const SynthGenerator gen(cfg, 31), again(cfg, 31), other(cfg, 32), plain(SynthConfig{}, 31);
  std::set<int> kinds;
  for (std::uint64_t i = 0; i < 36; ++i) {
    const SynthSample s = gen.sample(i);
    REQUIRE(s.sensor_fam.has_value());
    kinds.insert(static_cast<int>(s.sensor_fam->kind));
    const Frame f = gen.render(i);
    check_invariants(f);
    if (i < 6) {
      const Frame g = again.render(i);
      CHECK(f.depth == g.depth);
      CHECK(f.labels == g.labels);
      CHECK(f.normals == g.normals);
      CHECK(f.depth != other.render(i).depth);
      CHECK(f.depth != plain.render(i).depth);
      // Joints in view.
      for (const auto& j : f.joints) {
        const Eigen::Vector2f uv = f.K.project(j);
        CHECK(uv.x() >= 0.0f);
        CHECK(uv.x() <= f.K.width - 1.0f);
      }
    }
  }
  CHECK(kinds.size() == static_cast<std::size_t>(kNumSensorKinds));
  // sensor_kind: every frame with that member, the rest of the frame as drawn.
  for (int k = 0; k < kNumSensorKinds; ++k) {
    SynthConfig one = cfg;
    one.sensor_kind = k;
    const SynthGenerator g1(one, 31);
    for (std::uint64_t i = 0; i < 6; ++i) {
      const SynthSample a = gen.sample(i), b = g1.sample(i);
      REQUIRE(b.sensor_fam.has_value());
      CHECK(static_cast<int>(b.sensor_fam->kind) == k);
      CHECK(b.pose.finger == a.pose.finger);
      CHECK(b.view.position == a.view.position);
      CHECK(b.noise_seed == a.noise_seed);
      CHECK(b.sensor_fam->fly_prob == a.sensor_fam->fly_prob);
      if (a.sensor_fam->kind == b.sensor_fam->kind)
        CHECK(gen.render(i).depth == g1.render(i).depth);
    }
  }
  CHECK(sensor_kind_from_name("tof") == static_cast<int>(SensorKind::kToF));
  CHECK(sensor_kind_from_name("structured-light") ==
        static_cast<int>(SensorKind::kStructuredLight));
  CHECK(sensor_kind_from_name("sonar") == -1);
  // Thread safety of the family path.
  std::vector<Frame> par(4);
  std::vector<std::thread> pool;
  for (int t = 0; t < 4; ++t) pool.emplace_back([&, t] { par[t] = gen.render(t); });
  for (auto& t : pool) t.join();
  for (int t = 0; t < 4; ++t) CHECK(par[t].depth == gen.render(t).depth);
  // ellipsoid_fraction mixes the surfaces.
  SynthConfig mix;
  mix.ellipsoid_fraction = 0.5f;
  const SynthGenerator gm(mix, 3);
  int ell = 0;
  for (std::uint64_t i = 0; i < 100; ++i) ell += gm.sample(i).surface == HandSurface::kEllipsoid;
  CHECK(ell > 30);
  CHECK(ell < 70);
  // Bad ranges are rejected.
  SynthConfig bad;
  bad.hand_length_min = 250.0f;
  CHECK_THROWS_AS(SynthGenerator(bad, 1), Error);
  bad = SynthConfig{};
  bad.forearm_max = 100.0f;  // min 0 with max > 0
  CHECK_THROWS_AS(SynthGenerator(bad, 1), Error);
}

TEST_CASE("family: per-frame cameras and distances", "[renderer][family][camera]") {
  SynthConfig cfg;
  REQUIRE(apply_family("cross-camera", cfg));
  CHECK(cfg.camera_family);
  const SynthGenerator gen(cfg, 4);
  std::set<int> widths;
  float zmax = 0.0f;
  for (std::uint64_t i = 0; i < 30; ++i) {
    const SynthSample s = gen.sample(i);
    REQUIRE(s.K.has_value());
    const Intrinsics& K = *s.K;
    widths.insert(K.width);
    CHECK(K.height * 4 == K.width * 3);
    const float fov = 2.0f * std::atan(0.5f * K.width / K.fx) * 180.0f / 3.14159265f;
    CHECK(fov >= 60.0f - 1e-3f);
    CHECK(fov <= 90.0f + 1e-3f);
    CHECK(s.view.position.z() >= 200.0f);
    zmax = std::max(zmax, s.view.position.z());
    if (i < 8) {
      const Frame f = gen.render(s);
      CHECK(f.K == K);
      CHECK(f.depth.size() == static_cast<std::size_t>(K.width) * K.height);
      check_invariants(f);
      for (const auto& j : f.joints) {
        const Eigen::Vector2f uv = K.project(j);
        CHECK(uv.x() >= 0.0f);
        CHECK(uv.y() >= 0.0f);
        CHECK(uv.x() <= K.width - 1.0f);
        CHECK(uv.y() <= K.height - 1.0f);
      }
    }
  }
  CHECK(widths.size() == 2);
  CHECK(zmax > 650.0f);
}
