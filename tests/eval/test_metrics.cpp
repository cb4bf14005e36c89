#include <palmtree/train/metrics.h>
#include <palmtree/train/renderer.h>

#include <Eigen/Geometry>
#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {
// A flat right hand facing the camera, fingers up (image -y), thumb side at +x.
Joints flat_hand(float z) {
  Joints j{};
  j[kWrist] = {0, 0, z};
  const float xs[5] = {20, 0, -20, -38, 40};  // index, middle, ring, little, thumb
  for (int f = 0; f < kNumFingers; ++f)
    for (int l = 0; l < 4; ++l)
      j[finger_joint(f, l)] = {xs[f], -80.0f - 25.0f * static_cast<float>(l), z};
  return j;
}
}  // namespace

TEST_CASE("metrics: errors, success rate and JSON keys", "[eval]") {
  PoseMetrics m;
  const Joints gt = flat_hand(400);
  Joints est = gt;
  m.add(est, gt, 1.0);                          // perfect frame
  est[kIndexTip] += Eigen::Vector3f(0, 0, 21);  // one joint off by 21 mm
  m.add(est, gt, 3.0);
  CHECK(m.frames() == 2);
  CHECK(m.mean_error_mm() == Approx(21.0 / 21 / 2));
  CHECK(m.per_joint_mm()[kIndexTip] == Approx(10.5));
  CHECK(m.per_joint_mm()[kWrist] == 0.0);
  CHECK(m.success_rate(20) == Approx(0.5));
  CHECK(m.success_rate(21) == Approx(1.0));
  CHECK(m.median_ms() == Approx(3.0));
  // Each frame's worst joint, and which joints decide the failures.
  CHECK(m.worst_joint(1) == kIndexTip);
  CHECK(m.worst_mm(1) == Approx(21.0));
  CHECK(m.worst_mm(0) == 0.0);
  est = gt;
  est[kRingDip] += Eigen::Vector3f(50, 0, 0);
  est[kThumbTip] += Eigen::Vector3f(0, 45, 0);
  m.add(est, gt, 2.0);
  CHECK(m.worst_joint(2) == kRingDip);
  const auto fails = m.failures_by_joint(40);
  CHECK(fails[kRingDip] == 1);
  CHECK(fails[kThumbTip] == 0);  // beyond 40 mm too, but not the frame's worst
  CHECK(fails[kIndexTip] == 0);  // within 40 mm
  CHECK(m.failures_by_joint(20)[kIndexTip] == 1);
  CHECK(m.to_text().find("worst joint of the 1 frames beyond 40 mm: ring_dip 1") !=
        std::string::npos);
  const std::string js = m.to_json();
  for (const char* key :
       {"\"frames\"", "\"mean_error_mm\"", "\"per_joint_mm\"", "\"success_rate\"", "\"80\"",
        "\"ms_per_frame\"", "\"failures_40mm\"", "\"per_frame\"", "\"worst_joint\""})
    CHECK(js.find(key) != std::string::npos);
  // Each frame's 21 joint errors and the true palm's viewpoint.
  const nlohmann::json parsed = nlohmann::json::parse(js);
  const nlohmann::json& third = parsed["per_frame"][2];
  REQUIRE(third["joint_mm"].size() == std::size_t{kNumJoints});
  CHECK(third["joint_mm"][kRingDip].get<double>() == Approx(50.0));
  CHECK(third["joint_mm"][kThumbTip].get<double>() == Approx(45.0));
  CHECK(third["joint_mm"][kWrist].get<double>() == 0.0);
  CHECK(std::abs(third["yaw_deg"].get<double>()) < 1e-3);
  CHECK(std::abs(third["pitch_deg"].get<double>()) < 1e-3);
}

TEST_CASE("metrics: frames on the wrong blob by the palm centre's error", "[eval]") {
  PoseMetrics m;
  CHECK(m.wrong_blob_rate() == 0.0);
  const Joints gt = flat_hand(400);
  Joints est = gt;
  for (int f = 0; f < kNumFingers; ++f)  // fingers far off, the palm right: its own blob
    est[finger_joint(f, 3)] += Eigen::Vector3f(0, 150, 0);
  m.add(est, gt, 1.0);
  est = gt;
  for (auto& p : est) p += Eigen::Vector3f(0, 0, 99);  // the whole hand 99 mm off
  m.add(est, gt, 1.0);
  CHECK(m.wrong_blob_rate() == 0.0);
  for (auto& p : est) p += Eigen::Vector3f(0, 0, 2);  // 101 mm: another blob
  m.add(est, gt, 1.0);
  est = gt;
  est[kWrist] = Eigen::Vector3f(0, 0, std::nanf(""));  // no estimate at all
  m.add(est, gt, 1.0);
  CHECK(m.wrong_blob_rate() == Approx(0.5));
  const nlohmann::json j = nlohmann::json::parse(m.to_json());
  CHECK(j["wrong_blob"].get<double>() == Approx(0.5));
  CHECK(j["per_frame"][2]["palm_mm"].get<double>() == Approx(101.0));
  CHECK(m.to_text().find("frames on the wrong blob (palm centre > 100 mm off): 50.0%") !=
        std::string::npos);
}

TEST_CASE("metrics: palm viewpoint of a palm-facing hand is zero, yaw follows rotation", "[eval]") {
  const Joints gt = flat_hand(400);
  PalmAngles v = palm_viewpoint(gt);
  CHECK(std::abs(v.yaw_deg) < 1e-3f);
  CHECK(std::abs(v.pitch_deg) < 1e-3f);
  // Turn the hand by 30 degrees about the camera's vertical (y) axis.
  const Eigen::Matrix3f R = Eigen::AngleAxisf(0.5235988f, Eigen::Vector3f::UnitY()).matrix();
  Joints r = gt;
  for (auto& p : r) p = R * p;
  v = palm_viewpoint(r);
  CHECK(std::abs(std::abs(v.yaw_deg) - 30.0f) < 0.1f);
  CHECK(std::abs(v.pitch_deg) < 0.1f);
}

TEST_CASE("metrics: SVG charts contain the series", "[eval]") {
  const std::string s = svg_line_chart("t", "x", "y", {{"a", {0, 1, 2}, {1, 4, 9}}});
  CHECK(s.find("<polyline") != std::string::npos);
  CHECK(s.find("</svg>") != std::string::npos);
  const std::string b = svg_bar_chart("t", "mm", {"wrist", "tip"}, {1.0, 2.0});
  CHECK(b.find("wrist") != std::string::npos);
}

TEST_CASE("metrics: palm viewpoint recovers the renderer's yaw and pitch whatever the roll",
          "[eval]") {
  palmtree::train::SynthConfig cfg;
  cfg.noise = false;
  palmtree::train::SynthGenerator gen(cfg, 77);
  std::vector<double> dyaw, dpitch;
  for (int i = 0; i < 200; ++i) {
    const palmtree::train::SynthSample s = gen.sample(static_cast<std::uint64_t>(i));
    const palmtree::train::Frame f = gen.render(s);
    const PalmAngles v = palm_viewpoint(f.joints);
    dyaw.push_back(std::abs(v.yaw_deg - s.view.yaw));
    dpitch.push_back(std::abs(v.pitch_deg - s.view.pitch));
  }
  std::sort(dyaw.begin(), dyaw.end());
  std::sort(dpitch.begin(), dpitch.end());
  INFO("yaw error median " << dyaw[100] << " p90 " << dyaw[180]);
  INFO("pitch error median " << dpitch[100] << " p90 " << dpitch[180]);
  // The joints' palm frame is not the model's hand frame exactly (palm shape, articulation),
  // but a sign or axis mix-up would err by tens of degrees.
  CHECK(dyaw[100] < 6.0);
  CHECK(dpitch[100] < 6.0);
  CHECK(dyaw[180] < 15.0);
  CHECK(dpitch[180] < 15.0);
}
