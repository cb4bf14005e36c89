// Renderer and generator: geometry, ground truth, sensor model, determinism.
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <set>
#include <thread>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

Eigen::Vector3f normal_at(const Frame& f, std::size_t k) {
  return {f.normals[3 * k], f.normals[3 * k + 1], f.normals[3 * k + 2]};
}

bool hand_or_forearm(std::uint8_t l) { return part::is_hand(l) || l == part::kForearm; }

bool same_bytes(const Frame& a, const Frame& b) {
  return a.depth == b.depth && a.normals == b.normals && a.labels == b.labels &&
         std::memcmp(a.joints.data(), b.joints.data(), sizeof(Joints)) == 0;
}

SynthConfig exact_config() {
  SynthConfig c;
  c.noise = false;
  return c;
}

}  // namespace

TEST_CASE("ray-pill intersection: sphere, cone and containment cases", "[renderer][geometry]") {
  Scene s;
  // A pill along x at z = 500: spheres r 20 at x = -50 and r 10 at x = +50.
  s.pills.push_back({{{-50.0f, 0.0f, 500.0f}, 20.0f}, {{50.0f, 0.0f, 500.0f}, 10.0f}, part::kPalm});
  RayHit h = cast_ray(s, -50.0f / 500.0f, 0.0f);  // through the big sphere's centre
  REQUIRE(h.hit);
  CHECK(h.t == Approx(480.0f).margin(0.3));
  CHECK(h.normal.z() < -0.99f);
  h = cast_ray(s, 0.0f, 0.0f);  // mid-cone: radius between 15 (flat) and the tangent value
  REQUIRE(h.hit);
  const float sa = 10.0f / 100.0f, ca = std::sqrt(1.0f - sa * sa);
  // Cone surface at axial position x: radial distance (20 - (x + 50) sa) / ca + ... solve: the
  // surface point straight above the axis at x ~ 0 lies at z = 500 - rho, rho = (r0 - h sa)/ca.
  const float rho = (20.0f - 50.0f * sa) / ca;
  CHECK(h.t == Approx(500.0f - rho).margin(0.6));
  CHECK(h.normal.x() == Approx(sa).margin(0.02));  // tilted toward the narrow end
  CHECK(cast_ray(s, 0.0f, 0.2f).hit == false);
  // Containment: a small sphere inside a big one renders as the big sphere.
  Scene c;
  c.pills.push_back({{{0.0f, 0.0f, 400.0f}, 30.0f}, {{5.0f, 0.0f, 400.0f}, 10.0f}, part::kPalm});
  h = cast_ray(c, 0.0f, 0.0f);
  REQUIRE(h.hit);
  CHECK(h.t == Approx(370.0f).margin(0.2));
}

TEST_CASE("wedge faces are tangent to the three spheres", "[renderer][geometry]") {
  Scene s;
  const Sphere a{{0, 0, 300}, 12}, b{{60, 0, 300}, 10}, c{{20, 70, 310}, 14};
  s.add_wedge(a, b, c, part::kPalm);
  REQUIRE(s.triangles.size() == 2);
  for (const Triangle& t : s.triangles) {
    CHECK(t.n.norm() == Approx(1.0f));
    for (const Sphere* sp : {&a, &b, &c}) {
      // Plane through the face; each centre lies r behind it.
      CHECK(t.n.dot(t.v[0] - sp->c) == Approx(sp->r).margin(1e-3));
    }
  }
  // A ray through the middle of the triangle hits the face, not a sphere.
  const Eigen::Vector3f mid = (a.c + b.c + c.c) / 3.0f;
  const RayHit h = cast_ray(s, mid.x() / mid.z(), mid.y() / mid.z());
  REQUIRE(h.hit);
  const Triangle& front = s.triangles[0].n.z() < 0 ? s.triangles[0] : s.triangles[1];
  CHECK(h.normal.isApprox(front.n, 1e-5f));
}

TEST_CASE("noise-free depth equals the brute-force ray cast, frames are exact", "[renderer]") {
  SynthConfig cfg = exact_config();
  cfg.clutter = true;
  const SynthGenerator gen(cfg, 21);
  for (std::uint64_t i = 0; i < 3; ++i) {
    const SynthSample s = gen.sample(i);
    const Frame f = gen.render(s);
    Scene scene = hand_scene(s.shape, s.pose, camera_from_hand(s.shape, s.view));
    scene.append(s.clutter);
    const Intrinsics& K = f.K;
    int mismatches = 0, hits = 0;
    for (int v = 0; v < K.height; ++v)
      for (int u = 0; u < K.width; ++u) {
        const std::size_t k = static_cast<std::size_t>(v) * K.width + u;
        const RayHit h = cast_ray(scene, (u - K.cx) / K.fx, (v - K.cy) / K.fy);
        const float want = h.hit ? h.t : 0.0f;
        hits += h.hit;
        mismatches += f.depth[k] != want || f.labels[k] != h.label;
      }
    CHECK(mismatches == 0);
    CHECK(hits > 1000);
  }
}

TEST_CASE("noisy depth is quantised to mm with depth-dependent noise", "[renderer][sensor]") {
  SynthConfig cfg;
  cfg.dist_min = cfg.dist_max = 400.0f;
  const SynthGenerator gen(cfg, 8);
  std::vector<float> diffs;
  int missing = 0, hand_px = 0;
  for (std::uint64_t i = 0; i < 6; ++i) {
    SynthSample s = gen.sample(i);
    const Frame noisy = gen.render(s);
    s.sensor.noise = false;
    const Frame exact = gen.render(s);
    for (std::size_t k = 0; k < noisy.depth.size(); ++k) {
      const float z = noisy.depth[k];
      CHECK(z == std::round(z));
      if (!part::is_hand(exact.labels[k])) continue;
      ++hand_px;
      if (z == 0.0f) {
        ++missing;
        CHECK(noisy.labels[k] == part::kNone);
        continue;
      }
      diffs.push_back(z - exact.depth[k]);
    }
  }
  REQUIRE(diffs.size() > 1000);
  double s = 0, s2 = 0;
  for (float d : diffs) {
    s += d;
    s2 += d * d;
  }
  const double mean = s / diffs.size(), sd = std::sqrt(s2 / diffs.size() - mean * mean);
  CHECK(std::fabs(mean) < 0.3);
  // 0.08-0.5 mm at 400 mm (sigma_scale 0.05-0.3) plus the quantisation's 0.29 mm.
  CHECK(sd > 0.25);
  CHECK(sd < 0.8);
  // Some pixels go missing (grazing angles, dropouts) but most survive.
  CHECK(missing > 0);
  CHECK(missing < hand_px / 5);

  // Farther hands are noisier (sigma grows with z^2).
  auto sd_at = [&](float dist) {
    SynthConfig c = cfg;
    c.dist_min = c.dist_max = dist;
    c.yaw_min = c.yaw_max = 0;
    c.pitch_min = c.pitch_max = 0;
    const SynthGenerator g(c, 9);
    double q = 0;
    int n = 0;
    for (std::uint64_t i = 0; i < 3; ++i) {
      SynthSample smp = g.sample(i);
      smp.sensor.sigma_scale = 1.0f;
      const Frame a = g.render(smp);
      smp.sensor.noise = false;
      const Frame b = g.render(smp);
      for (std::size_t k = 0; k < a.depth.size(); ++k)
        if (a.depth[k] > 0 && part::is_hand(b.labels[k])) {
          q += (a.depth[k] - b.depth[k]) * (a.depth[k] - b.depth[k]);
          ++n;
        }
    }
    return std::sqrt(q / n);
  };
  CHECK(sd_at(800.0f) > 2.0 * sd_at(300.0f));
}

TEST_CASE("exact normals: unit, toward the camera, agree with the depth", "[renderer][normals]") {
  const SynthGenerator gen(exact_config(), 4);
  std::vector<float> errs;
  for (std::uint64_t i = 0; i < 8; ++i) {
    const Frame f = gen.render(i);
    const Intrinsics& K = f.K;
    const int W = K.width;
    for (int v = 1; v + 1 < K.height; ++v)
      for (int u = 1; u + 1 < W; ++u) {
        const std::size_t k = static_cast<std::size_t>(v) * W + u;
        const Eigen::Vector3f n = normal_at(f, k);
        if (!hand_or_forearm(f.labels[k])) {
          REQUIRE(n.norm() == 0.0f);
          continue;
        }
        REQUIRE(n.norm() == Approx(1.0f).margin(1e-4));
        const Eigen::Vector3f p = K.backproject(u, v, f.depth[k]);
        REQUIRE(n.dot(p) < 0.0f);
        // Finite differences on smooth interior pixels (same part, continuous depth).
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
  }
  REQUIRE(errs.size() > 2000);
  std::nth_element(errs.begin(), errs.begin() + errs.size() / 2, errs.end());
  CHECK(errs[errs.size() / 2] < 5.0f);
}

TEST_CASE("labels, joints and viewpoint conventions", "[renderer][labels]") {
  const SynthGenerator gen(SynthConfig{}, 17);
  for (std::uint64_t i = 0; i < 60; ++i) {
    const SynthSample s = gen.sample(i);
    const Frame f = gen.render(s);
    REQUIRE(f.has_joints);
    REQUIRE(f.width() == 320);
    REQUIRE(f.height() == 240);
    REQUIRE(f.labels.size() == f.depth.size());
    REQUIRE(f.normals.size() == 3 * f.depth.size());
    int hand = 0, palm = 0;
    for (std::size_t k = 0; k < f.depth.size(); ++k) {
      // label != none exactly where there is depth.
      REQUIRE((f.labels[k] != part::kNone) == (f.depth[k] > 0.0f));
      hand += part::is_hand(f.labels[k]);
      palm += f.labels[k] == part::kPalm;
    }
    CHECK(hand > 150);
    CHECK(palm > 0);
    // Joints: camera frame = camera_from_hand * FK, all in view for default viewpoints.
    const Eigen::Isometry3f T = camera_from_hand(s.shape, s.view);
    const Joints local = joints_local(s.shape, s.pose);
    for (int j = 0; j < kNumJoints; ++j) {
      CHECK((f.joints[j] - T * local[j]).norm() < 1e-3f);
      const Eigen::Vector2f uv = f.K.project(f.joints[j]);
      CHECK(uv.x() >= 0.0f);
      CHECK(uv.y() >= 0.0f);
      CHECK(uv.x() <= 319.0f);
      CHECK(uv.y() <= 239.0f);
    }
    // Wrist -> middle MCP is the hand-local +y, rotated by the view.
    const Eigen::Vector3f dir = (f.joints[kMiddleMcp] - f.joints[kWrist]).normalized();
    const Eigen::Vector3f want = view_rotation(s.view.yaw, s.view.pitch, s.view.roll).col(1);
    CHECK(dir.dot(want) > 0.9999f);
    CHECK(s.view.yaw >= -70.0f);
    CHECK(s.view.yaw <= 70.0f);
    CHECK(s.view.pitch >= -15.0f);
    CHECK(s.view.pitch <= 85.0f);
    CHECK(s.view.position.z() >= 200.0f);
  }
}

TEST_CASE("viewpoint angle conventions", "[renderer][view]") {
  const HandShape shape = default_shape();
  const HandPose flat = gesture_pose(Gesture::k5, shape);
  auto joints = [&](float yaw, float pitch, float roll) {
    Viewpoint v;
    v.yaw = yaw;
    v.pitch = pitch;
    v.roll = roll;
    const Eigen::Isometry3f T = camera_from_hand(shape, v);
    Joints j = joints_local(shape, flat);
    for (auto& p : j) p = T * p;
    return j;
  };
  // Zero angles: fingers up (image -y), thumb to image +x, palm toward the camera.
  Joints j = joints(0, 0, 0);
  CHECK(j[kMiddleTip].y() < j[kWrist].y() - 150.0f);
  CHECK(j[kThumbTip].x() > j[kLittleTip].x() + 50.0f);
  Viewpoint v0;
  CHECK((camera_from_hand(shape, v0).linear() * Eigen::Vector3f::UnitZ()).z() == Approx(-1.0f));
  SensorModel exact;
  exact.noise = false;
  const Frame f = render(shape, flat, camera_from_hand(shape, v0), Intrinsics::msra(), exact, 0);
  Eigen::Vector3f mean = Eigen::Vector3f::Zero();
  for (std::size_t k = 0; k < f.labels.size(); ++k)
    if (f.labels[k] == part::kPalm) mean += normal_at(f, k);
  CHECK(mean.normalized().z() < -0.9f);
  // Pitch 80: fingertips toward the camera.
  j = joints(0, 80, 0);
  CHECK(j[kMiddleTip].z() < j[kWrist].z() - 150.0f);
  // Yaw 60: the thumb comes toward the camera.
  j = joints(60, 0, 0);
  CHECK(j[kThumbTip].z() < j[kLittleTip].z() - 30.0f);
  // Roll 90: clockwise in the image, fingers point to image +x.
  j = joints(0, 0, 90);
  CHECK(j[kMiddleTip].x() > j[kWrist].x() + 150.0f);
  CHECK(std::fabs(j[kMiddleMcp].y() - j[kWrist].y()) < 1e-3f);
  // Position is the palm centre.
  const Eigen::Vector3f pc = camera_from_hand(shape, v0) * shape.palm_centre_point();
  CHECK((pc - v0.position).norm() < 1e-3f);
}

TEST_CASE("clutter stays behind the hand", "[renderer][clutter]") {
  SynthConfig cfg = exact_config();
  cfg.clutter = true;
  const SynthGenerator gen(cfg, 31);
  int clutter_frames = 0;
  for (std::uint64_t i = 0; i < 12; ++i) {
    const Frame f = gen.render(i);
    float hand_max = 0.0f, clutter_min = 1e9f;
    int hand = 0, clutter = 0;
    for (std::size_t k = 0; k < f.depth.size(); ++k) {
      if (hand_or_forearm(f.labels[k])) {
        hand_max = std::max(hand_max, f.depth[k]);
        ++hand;
      } else if (f.labels[k] == part::kClutter) {
        clutter_min = std::min(clutter_min, f.depth[k]);
        ++clutter;
        CHECK(normal_at(f, k).norm() == 0.0f);
      }
    }
    REQUIRE(hand > 150);
    clutter_frames += clutter > 5000;
    CHECK(clutter_min > hand_max + 50.0f);
  }
  CHECK(clutter_frames >= 10);
}

TEST_CASE("deterministic in (seed, index), thread-safe, seeds differ", "[renderer][determinism]") {
  SynthConfig cfg;
  cfg.clutter = true;
  const SynthGenerator gen(cfg, 77);
  const Frame a5 = gen.render(5);
  const Frame a2 = gen.render(2);
  const SynthGenerator gen2(cfg, 77);
  CHECK(same_bytes(gen2.render(2), a2));  // other call order
  CHECK(same_bytes(gen2.render(5), a5));
  CHECK_FALSE(same_bytes(a2, a5));
  // Concurrent rendering gives the same bytes.
  std::vector<Frame> par(6);
  std::vector<std::thread> threads;
  for (int t = 0; t < 3; ++t)
    threads.emplace_back([&, t] {
      for (int i = t; i < 6; i += 3) par[i] = gen.render(i);
    });
  for (auto& t : threads) t.join();
  for (int i = 0; i < 6; ++i) CHECK(same_bytes(par[i], gen.render(i)));
  // Different seeds: different hands.
  const SynthGenerator other(cfg, 78);
  for (std::uint64_t i = 0; i < 5; ++i) {
    const HandShape s1 = gen.sample(i).shape, s2 = other.sample(i).shape;
    CHECK(s1.hand_length() != s2.hand_length());
    CHECK(s1.fingers[kIndex].radius[0] != s2.fingers[kIndex].radius[0]);
  }
}

TEST_CASE("pose modes, intrinsics and blending", "[renderer][generator]") {
  SynthConfig cfg = exact_config();
  cfg.poses = SynthConfig::Poses::kGestures;
  const SynthGenerator g(cfg, 1);
  SynthConfig rc = cfg;
  rc.poses = SynthConfig::Poses::kRandom;
  const SynthGenerator r(rc, 1);
  std::set<int> gestures;
  for (std::uint64_t i = 0; i < 80; ++i) {
    gestures.insert(g.sample(i).gesture);
    CHECK(r.sample(i).gesture == -1);
  }
  CHECK(gestures.size() >= 15);
  CHECK(gestures.count(-1) == 0);

  // Other intrinsics (NYU 640x480).
  SynthConfig nc = exact_config();
  nc.K = Intrinsics::nyu();
  const SynthGenerator n(nc, 2);
  const Frame f = n.render(0);
  CHECK(f.width() == 640);
  CHECK(f.depth.size() == 640u * 480u);
  for (const auto& j : f.joints) {
    const Eigen::Vector2f uv = f.K.project(j);
    CHECK((uv.x() >= 0 && uv.x() < 640 && uv.y() >= 0 && uv.y() < 480));
  }

  // Blending: endpoints reproduce the samples' poses and views; the motion is smooth.
  const SynthSample a = r.sample(3), b = r.sample(4);
  const SynthSample m0 = SynthGenerator::blend(a, b, 0.0f, 0);
  const SynthSample m1 = SynthGenerator::blend(a, b, 1.0f, 0);
  CHECK(m0.view.yaw == a.view.yaw);
  CHECK(m1.view.pitch == Approx(b.view.pitch));
  CHECK(m1.pose.finger[kIndex][2] == Approx(b.pose.finger[kIndex][2]));
  Frame prev = r.render_blend(a, b, 0.0f, 0);
  for (int k = 1; k <= 10; ++k) {
    const Frame cur = r.render_blend(a, b, k / 10.0f, k);
    for (int j = 0; j < kNumJoints; ++j) CHECK((cur.joints[j] - prev.joints[j]).norm() < 60.0f);
    prev = cur;
  }
  CHECK_THROWS_AS(SynthGenerator(
                      [] {
                        SynthConfig bad;
                        bad.dist_min = 500;
                        bad.dist_max = 100;
                        return bad;
                      }(),
                      1),
                  Error);
}
