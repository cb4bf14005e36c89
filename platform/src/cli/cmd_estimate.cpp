// palmtree estimate: the 21 joints of one depth frame with the pose model.
#include <palmtree/platform/draw.h>

#include <nlohmann/json.hpp>

#include "pose_common.h"

namespace palmtree::cli {
namespace {

struct EstimateArgs {
  std::string input, format = "auto", model, png, intrinsics;
  float unit = 0.f;
  bool json = false;
};

nlohmann::json pose_json(const PoseResult& r) {
  nlohmann::json j;
  nlohmann::json joints = nlohmann::json::array();
  for (const auto& p : r.joints) joints.push_back({p.x(), p.y(), p.z()});
  j["joints"] = joints;
  j["found"] = r.found;
  j["confidence"] = r.mean_confidence();
  nlohmann::json st;
  for (int s = 0; s < kNumStages; ++s) st[kStageNames[s]] = r.stage_us[s] / 1000.0;
  j["stage_ms"] = st;
  j["total_ms"] = r.total_us / 1000.0;
  j["hand_points"] = r.hand_points;
  return j;
}

int run_estimate(const EstimateArgs& a) {
  train::LoadOptions lo;
  if (a.unit != 0.f) {
    if (!(a.unit > 0.f)) throw train::Error("--unit must be > 0 mm");
    lo.unit_mm = a.unit;
  }
  const train::Frame f = train::load_frame(a.input, train::parse_format(a.format), lo);
  const std::string model_path = a.model.empty() ? default_pose_model() : a.model;
  const PoseModelFile model(model_path);
  PosePipeline pipe;
  if (!pipe.init(model.view(), f.width(), f.height()))
    throw train::Error(model_path + ": the pipeline cannot be initialised for a " +
                       std::to_string(f.width()) + "x" + std::to_string(f.height()) + " frame");
  const PoseResult r = pipe.estimate(f.view());
  if (!a.png.empty()) {
    platform::RgbImage img = platform::colour_depth(f.view());
    if (r.found) platform::draw_joints(img, f.K, r.joints);
    platform::write_png(a.png, img);
  }
  if (a.json) {
    std::printf("%s\n", pose_json(r).dump().c_str());
  } else if (r.found) {
    std::printf("%s: %d hand points, %.2f ms, confidence %.2f\n", a.input.c_str(), r.hand_points,
                r.total_us / 1000.0, r.mean_confidence());
    for (int j = 0; j < kNumJoints; ++j)
      std::printf("  %-11s %8.1f %8.1f %8.1f\n", kJointNames[j], r.joints[j].x(), r.joints[j].y(),
                  r.joints[j].z());
  }
  if (!r.found) {
    std::fprintf(stderr, "palmtree estimate: %s: no hand found\n", a.input.c_str());
    return 3;
  }
  return 0;
}

Registrar reg("estimate", "Estimate the 21 joints of one depth frame", [](CLI::App& sub) {
  auto a = std::make_shared<EstimateArgs>();
  sub.add_option("--input", a->input, "Depth frame (MSRA .bin, ICVL/NYU/16-bit PNG)")->required();
  sub.add_option("--format", a->format, "auto, msra, icvl, nyu or png");
  sub.add_option("--unit", a->unit, "Depth unit of a generic 16-bit PNG (mm)");
  sub.add_option("--model", a->model, "Pose model (.ptm or .ptpm); default: models/default.ptm");
  sub.add_flag("--json", a->json, "Print {\"joints\": [[x, y, z] x 21], ...} (camera frame, mm)");
  sub.add_option("--png", a->png, "Draw the joints on the frame into this PNG");
  return [a] { return run_estimate(*a); };
});

}  // namespace
}  // namespace palmtree::cli
