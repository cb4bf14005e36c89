// palmtree estimate: the 21 joints of one depth frame with the pose model.
#include <palmtree/platform/draw.h>

#include <nlohmann/json.hpp>

#include "pose_common.h"

namespace palmtree::cli {
namespace {

struct EstimateArgs {
  std::string input, format = "auto", model, png, intrinsics, labels;
  float unit = 0.f;
  bool json = false;
  RuntimeSwitches switches;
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
  j["wrist_chains"] = r.wrist_chains;
  j["wrist_alternative"] = r.wrist_alternative;
  j["palm_flip_tried"] = r.palm_flip_tried;
  j["palm_flipped"] = r.palm_flipped;
  j["finger_moves"] = r.finger_moves;
  j["finger_switches"] = r.finger_switches;
  j["hand_scale"] = r.hand_scale;
  // What the depth repair changed in the frame (docs/pipeline.md, "Depth repair").
  j["depth_repair"] = {{"flying", r.repaired.flying}, {"shadow", r.repaired.shadow}};
  gesture_json(r, j);
  return j;
}

// The learned hand localisation's say on the frame (models with it).
void hand_check_json(const PoseModelView& v, const FramePrep& prep, nlohmann::json& j) {
  if (!v.has_hand_class() || !v.hand_check.enabled) return;
  j["hand_score"] = prep.hand_score();
  j["end_flipped"] = prep.end_flipped();
  j["no_hand"] = prep.no_hand();
}

// The estimate against the frame's labels: ICVL/NYU keypoints through their nearest MSRA joint
// (only the fingertips map exactly in both sets, so they are reported apart), or an MSRA
// frame's 21 joints. Empty when the frame has neither.
nlohmann::json label_errors(const train::LoadedFrame& lf, const PoseResult& r) {
  nlohmann::json j;
  if (lf.keypoints) {
    const train::Keypoints& k = *lf.keypoints;
    const train::KeypointErrors e = train::keypoint_errors(k, r.joints);
    nlohmann::json per = nlohmann::json::object();
    for (std::size_t i = 0; i < k.size(); ++i)
      if (e.per_label_mm[i] >= 0) per[k.names[i]] = e.per_label_mm[i];
    j["labels"] = k.dataset;
    j["per_label_mm"] = per;
    j["fingertips_mean_mm"] = e.fingertips_mm;
    j["mapped_mean_mm"] = e.mapped_mm;
  } else if (lf.frame.has_joints) {
    double all = 0;
    for (int i = 0; i < kNumJoints; ++i) all += (r.joints[i] - lf.frame.joints[i]).norm();
    j["labels"] = "msra";
    j["mean_joint_error_mm"] = all / kNumJoints;
  }
  return j;
}

int run_estimate(const EstimateArgs& a) {
  train::LoadOptions lo;
  apply_intrinsics(a.intrinsics, lo);
  apply_depth_unit(a.unit, lo);
  lo.labels_path = a.labels;
  const train::LoadedFrame lf =
      train::load_frame_labelled(a.input, train::parse_format(a.format), lo);
  warn_assumed_camera("estimate", lf);
  if (!a.labels.empty() && !lf.keypoints)
    throw train::Error(a.labels + ": labels given, but the frame is not an ICVL or NYU frame");
  const train::Frame& f = lf.frame;
  const std::string model_path = a.model.empty() ? default_pose_model() : a.model;
  const PoseModelFile model(model_path);
  PoseModelView view = model.view();
  a.switches.apply(view);
  PosePipeline pipe;
  if (!pipe.init(view, f.width(), f.height()))
    throw train::Error(model_path + ": the pipeline cannot be initialised for a " +
                       std::to_string(f.width()) + "x" + std::to_string(f.height()) + " frame");
  const PoseResult r = pipe.estimate(f.view());
  if (!a.png.empty()) {
    platform::RgbImage img = platform::colour_depth(f.view());
    if (r.found) platform::draw_joints(img, f.K, r.joints);
    platform::write_png(a.png, img);
  }
  const nlohmann::json errors = r.found ? label_errors(lf, r) : nlohmann::json();
  if (a.json) {
    nlohmann::json j = pose_json(r);
    hand_check_json(view, pipe.prep(), j);
    if (!r.found) j["status"] = pipe.prep().no_hand() ? "no hand" : "no blob";
    if (!errors.empty()) j["label_error"] = errors;
    std::printf("%s\n", j.dump().c_str());
  } else if (r.found) {
    std::printf("%s: %d hand points, %.2f ms, confidence %.2f%s\n", a.input.c_str(), r.hand_points,
                r.total_us / 1000.0, r.mean_confidence(),
                r.wrist_alternative  ? " (from the second wrist hypothesis)"
                : r.wrist_chains > 1 ? " (second wrist hypothesis tried, not taken)"
                                     : "");
    if (view.has_hand_class() && view.hand_check.enabled)
      std::printf("  learned hand localisation: hand score %.2f%s\n", pipe.prep().hand_score(),
                  pipe.prep().end_flipped() ? ", the blob's other end kept" : "");
    if (r.palm_flip_tried)
      std::printf("  palm direction check: %s\n",
                  r.palm_flipped ? "the palm read along the forearm, run again on the hand's side"
                                 : "run again on the other side, not taken");
    if (view.scale_norm) std::printf("  hand scale %.3f\n", r.hand_scale);
    if (r.gesture >= 0)
      std::printf("  gesture \"%s\" (p %.2f)\n", kGestureNames[static_cast<std::size_t>(r.gesture)],
                  static_cast<double>(r.gesture_p));
    for (int j = 0; j < kNumJoints; ++j)
      std::printf("  %-11s %8.1f %8.1f %8.1f\n", kJointNames[j], r.joints[j].x(), r.joints[j].y(),
                  r.joints[j].z());
    if (errors.contains("fingertips_mean_mm")) {
      std::printf(
          "against the %s labels: fingertips %.1f mm on average, every mapped label %.1f mm\n",
          errors["labels"].get<std::string>().c_str(), errors["fingertips_mean_mm"].get<double>(),
          errors["mapped_mean_mm"].get<double>());
      for (const auto& [name, e] : errors["per_label_mm"].items())
        std::printf("  %-11s %6.1f mm\n", name.c_str(), e.get<double>());
    } else if (errors.contains("mean_joint_error_mm")) {
      std::printf("against the frame's joints: %.1f mm mean joint error\n",
                  errors["mean_joint_error_mm"].get<double>());
    }
  }
  if (!r.found) {
    if (pipe.prep().no_hand())
      std::fprintf(stderr,
                   "palmtree estimate: %s: no hand: the nearest blob is not a hand (hand score "
                   "%.2f, below %.2f: an arm, a body or a scene without a hand)\n",
                   a.input.c_str(), static_cast<double>(pipe.prep().hand_score()),
                   static_cast<double>(view.hand_check.no_hand_below));
    else
      std::fprintf(stderr, "palmtree estimate: %s: no hand found\n", a.input.c_str());
    return 3;
  }
  return 0;
}

Registrar reg_estimate("estimate", "Estimate the 21 joints of one depth frame", [](CLI::App& sub) {
  auto a = std::make_shared<EstimateArgs>();
  sub.add_option("--input", a->input, "Depth frame (MSRA .bin, ICVL/NYU/16-bit PNG)")->required();
  sub.add_option("--format", a->format, "auto, msra, icvl, nyu or png");
  sub.add_option("--unit", a->unit, "Depth unit of a generic 16-bit PNG (mm)");
  sub.add_option("--intrinsics", a->intrinsics,
                 "Camera as fx,fy,cx,cy (the frame's size) or fx,fy,cx,cy,w,h (default: the "
                 "format's own; a generic PNG: the MSRA camera scaled to the frame, with a "
                 "warning)");
  sub.add_option("--model", a->model, "Pose model (.ptm or .ptpm); default: models/default.ptm");
  sub.add_flag("--json", a->json, "Print {\"joints\": [[x, y, z] x 21], ...} (camera frame, mm)");
  sub.add_option("--png", a->png, "Draw the joints on the frame into this PNG");
  a->switches.add_flags(sub);
  sub.add_option("--labels", a->labels,
                 "ICVL or NYU label file of the frame (NYU: found next to the image by default); "
                 "prints the error against the labels");
  return [a] { return run_estimate(*a); };
});

}  // namespace
}  // namespace palmtree::cli
