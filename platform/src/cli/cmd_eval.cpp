// palmtree eval: pose accuracy and speed of a model on a labelled dataset or synthetic set.
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/metrics.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>
#include <vector>

#include "family_options.h"
#include "pose_common.h"

namespace palmtree::cli {
namespace {

struct EvalArgs {
  std::vector<std::string> datasets;
  std::string model, json, plots, intrinsics;
  FamilyOptions fam;
  bool cross = false;
  int synth = 0, limit = 0, rotate = 0;
  std::uint64_t seed = 1000;
  float roll = -1.f;
  bool no_noise = false;
  bool oracle_mask = false;
  bool oracle_palm = false;
  bool no_tip_refine = false;
  float trim_length = -1.f, wrist_cut = -1.f;
  bool json_joints = false;
  RuntimeSwitches switches;
};

int run_eval(const EvalArgs& a) {
  if (a.rotate % 90 != 0) throw train::Error("--rotate must be a multiple of 90 degrees");
  train::SynthConfig sc;
  if (a.roll >= 0.f) sc.roll_min = sc.roll_max = a.roll;
  sc.noise = !a.no_noise;
  a.fam.apply(sc);
  if (a.cross && a.synth <= 0) throw train::Error("--cross needs --synth N");
  std::optional<std::array<float, 4>> camera;
  if (!a.intrinsics.empty()) camera = parse_camera(a.intrinsics);
  FrameSet fs = open_frames(a.datasets, a.synth, a.seed, sc, a.limit, camera);
  if (!a.datasets.empty()) std::fprintf(stderr, "eval: %s\n", fs.describe(a.datasets).c_str());
  const std::string model_path = a.model.empty() ? default_pose_model() : a.model;
  const PoseModelFile model(model_path);
  PoseModelView view = model.view();
  if (a.no_tip_refine) view.tip_refine = {};
  if (a.trim_length >= 0.f) {
    if (!(a.trim_length >= 50.f && a.trim_length <= 1000.f))
      throw train::Error("--trim-length must be in [50, 1000] mm");
    view.segment.hand_length = a.trim_length;
  }
  if (a.wrist_cut >= 0.f) {
    if (!(a.wrist_cut <= 500.f)) throw train::Error("--wrist-cut must be in [0, 500] mm");
    if (a.wrist_cut > 0.f && !view.has_hand_class())
      throw train::Error(model_path + ": --wrist-cut needs a model with a hand_class forest");
    view.wrist_cut_mm = a.wrist_cut;
  }
  a.switches.apply(view);
  train::PoseMetrics metrics;
  PosePipeline pipe;
  int pipe_w = 0, pipe_h = 0, missed = 0, retried = 0, stopped = 0, alternative = 0, flip_tried = 0,
      flip_taken = 0, finger_moves = 0, finger_frames = 0, finger_switches = 0, switched_frames = 0,
      no_hand = 0, flipped = 0;
  long long repaired_flying = 0, repaired_shadow = 0;
  nlohmann::json estimates = nlohmann::json::array();  // per frame: estimate and labels, mm
  // The learned wrist cut's wrist along the blob's axis less the true wrist's (mm; positive:
  // toward the fingertips), on the frames it cut.
  std::vector<float> cut_err;
  auto joints_json = [](const Joints& js) {
    nlohmann::json a = nlohmann::json::array();
    for (const auto& p : js) a.push_back({p.x(), p.y(), p.z()});
    return a;
  };
  // The cross-model set (--cross): the same frames' seed and count from the "cross" family (a
  // hand surface held out of training, randomised shapes, forearms and sensors), with the same
  // clutter setting; evaluated after the main set, side by side.
  train::PoseMetrics cross_metrics;
  int cross_missed = 0;
  if (a.cross) {
    train::SynthConfig cc;
    cc.noise = sc.noise;
    if (a.roll >= 0.f) cc.roll_min = cc.roll_max = a.roll;
    train::apply_family("cross", cc);
    cc.clutter = sc.clutter;
    cc.clutter_fraction = sc.clutter_fraction;
    cc.poses = sc.poses;
    cross_missed =
        train::evaluate_synthetic(view, train::SynthGenerator(cc, a.seed), a.synth, cross_metrics);
  }
  for (std::size_t i = 0; i < fs.count; ++i) {
    train::Frame f = fs.frame(i);
    if (!f.has_joints) throw train::Error(f.source + ": frame has no joints to evaluate against");
    if (a.rotate) f = train::rotate_frame_90(f, a.rotate / 90);
    if (f.width() != pipe_w || f.height() != pipe_h) {
      if (!pipe.init(view, f.width(), f.height()))
        throw train::Error(model_path + ": cannot initialise the pipeline");
      pipe_w = f.width();
      pipe_h = f.height();
    }
    std::vector<std::uint8_t> mask;
    if (a.oracle_mask) {
      if (f.labels.size() != f.depth.size())
        throw train::Error(f.source + ": --oracle-mask needs part labels (synthetic frames)");
      mask.resize(f.depth.size());
      for (std::size_t p = 0; p < mask.size(); ++p)
        mask[p] = f.depth[p] > 0 && part::is_hand(f.labels[p]) ? 1 : 0;
    }
    const std::uint8_t* m = a.oracle_mask ? mask.data() : nullptr;
    const PoseResult r = a.oracle_palm ? pipe.estimate_given_palm(f.view(), f.joints, m)
                                       : pipe.estimate(f.view(), m);
    if (!r.found) ++missed;
    no_hand += pipe.prep().no_hand() ? 1 : 0;
    flipped += pipe.prep().end_flipped() ? 1 : 0;
    if (pipe.prep().wrist_depth_mm() >= 0.f)
      cut_err.push_back(pipe.prep().wrist_plane_mm() -
                        f.joints[kWrist].dot(pipe.prep().segment().axis));
    if (r.wrist_chains > 1) ++retried;
    if (r.wrist_stopped) ++stopped;
    if (r.wrist_alternative) ++alternative;
    flip_tried += r.palm_flip_tried ? 1 : 0;
    flip_taken += r.palm_flipped ? 1 : 0;
    finger_moves += r.finger_moves;
    finger_frames += r.finger_moves > 0;
    repaired_flying += r.repaired.flying;
    repaired_shadow += r.repaired.shadow;
    finger_switches += r.finger_switches;
    switched_frames += r.finger_switches > 0;
    metrics.add(r.joints, f.joints, r.total_us / 1000.0);
    if (f.gesture >= 0 && view.has_gesture()) metrics.add_gesture(f.gesture, r.gesture);
    if (!a.json.empty()) {
      nlohmann::json e = {{"wrist_alternative", r.wrist_alternative},
                          {"palm_flipped", r.palm_flipped},
                          {"finger_moves", r.finger_moves},
                          {"finger_switches", r.finger_switches},
                          {"hand_scale", r.hand_scale}};
      if (view.has_gesture()) {
        e["gesture"] = r.gesture >= 0 ? kGestureNames[r.gesture] : "";
        e["gesture_p"] = r.gesture_p;
        if (f.gesture >= 0) e["gesture_truth"] = kGestureNames[f.gesture];
        if (a.json_joints) e["gesture_probs"] = r.gesture_probs;
      }
      if (a.json_joints) {
        e["joints"] = joints_json(r.joints);
        e["labels"] = joints_json(f.joints);
      }
      estimates.push_back(std::move(e));
    }
  }
  std::printf("%s", metrics.to_text().c_str());
  if (missed)
    std::printf("frames without a segmented hand: %d (counted with their error)\n", missed);
  if (view.has_hand_class())
    std::printf(
        "learned hand localisation: the blob's other end kept on %d frames, no hand on %d%s\n",
        flipped, no_hand, view.hand_check.enabled ? "" : " (--no-hand-check)");
  if (view.wrist_cut_mm > 0.f && view.hand_check.enabled) {
    std::vector<float> e = cut_err;
    float mean = 0.f;
    for (float& x : e) {
      mean += x;
      x = std::abs(x);
    }
    std::sort(e.begin(), e.end());
    std::printf(
        "learned wrist cut (%.0f mm past the wrist found): made on %zu frames; the wrist found "
        "%.1f mm toward the fingertips on average, median distance %.1f mm\n",
        view.wrist_cut_mm, e.size(), e.empty() ? 0.f : mean / static_cast<float>(e.size()),
        e.empty() ? 0.f : e[e.size() / 2]);
  }
  std::printf(
      "second wrist hypothesis: tried on %d frames (stopped after the palm on %d), taken on %d%s\n",
      retried, stopped, alternative, view.wrist_retry.enabled ? "" : " (--no-wrist-retry)");
  if (view.palm_flip.enabled && view.has_hand_class() && view.hand_check.enabled)
    std::printf("palm direction check: tried on %d frames, taken on %d\n", flip_tried, flip_taken);
  if (view.finger_check.enabled)
    std::printf("finger free-space check: moved %d joints on %d frames\n", finger_moves,
                finger_frames);
  else
    std::printf("finger free-space check off (--no-finger-check)\n");
  if (view.depth_repair.enabled)
    std::printf("depth repair: %.1f flying pixels and %.1f shadow pixels a frame\n",
                static_cast<double>(repaired_flying) / std::max(metrics.frames(), 1),
                static_cast<double>(repaired_shadow) / std::max(metrics.frames(), 1));
  else
    std::printf("depth repair off\n");
  if (view.finger_check.enabled && view.finger_check.second_pip)
    std::printf("second PIP hypothesis: won on %d fingers of %d frames\n", finger_switches,
                switched_frames);
  else
    std::printf("second PIP hypothesis off\n");
  if (a.cross) {
    std::printf("\ncross-model set (family cross: ellipsoid hand surface, seed %llu):\n%s",
                static_cast<unsigned long long>(a.seed), cross_metrics.to_text().c_str());
    const bool g = view.has_gesture();
    std::printf("\n%-12s %9s %9s %9s %11s %10s%s\n", "set", "mean mm", "<=40mm", ">80mm",
                "wrong blob", "no hand", g ? "   gesture" : "");
    auto row = [&](const std::string& name, const train::PoseMetrics& pm, int miss) {
      std::printf("%-12s %9.2f %8.1f%% %8.1f%% %10.1f%% %10d", name.c_str(), pm.mean_error_mm(),
                  100 * pm.success_rate(40), 100 * pm.beyond_rate(80), 100 * pm.wrong_blob_rate(),
                  miss);
      if (g && pm.gesture_frames() > 0)
        std::printf(" %8.1f%%", 100 * pm.gesture_accuracy());
      else if (g)
        std::printf(" %9s", "-");
      std::printf("\n");
    };
    row("in-model " + a.fam.family, metrics, missed);
    row("cross-model", cross_metrics, cross_missed);
  }
  if (!a.json.empty()) {
    nlohmann::json j = nlohmann::json::parse(metrics.to_json());
    j["family"] = a.fam.family;
    j["clutter"] = sc.clutter;
    if (a.cross) {
      nlohmann::json c = nlohmann::json::parse(cross_metrics.to_json());
      c.erase("per_frame");
      c["no_hand_frames"] = cross_missed;
      j["cross"] = c;
    }
    j["no_hand_frames"] = missed;
    j["model"] = model_path;
    j["rotate_deg"] = a.rotate;
    j["oracle_mask"] = a.oracle_mask;
    j["oracle_palm"] = a.oracle_palm;
    j["wrist_retried"] = retried;
    j["wrist_stopped"] = stopped;
    j["wrist_alternative"] = alternative;
    j["palm_flip_tried"] = flip_tried;
    j["palm_flipped"] = flip_taken;
    j["finger_check"] = view.finger_check.enabled;
    j["refine_passes"] = view.has_refine() ? refine_passes(view) : 0;
    j["mcp_bandwidth_mm"] = view.mcp_run_settings().bandwidth_mm;
    j["finger_moves"] = finger_moves;
    j["finger_moved_frames"] = finger_frames;
    j["second_pip"] = view.finger_check.enabled && view.finger_check.second_pip;
    j["finger_switches"] = finger_switches;
    j["finger_switched_frames"] = switched_frames;
    j["depth_repair"] = view.depth_repair.enabled;
    j["repaired_flying"] = repaired_flying;
    j["repaired_shadow"] = repaired_shadow;
    for (std::size_t i = 0; i < estimates.size() && i < j["per_frame"].size(); ++i)
      j["per_frame"][i].update(estimates[i]);
    train::write_text_file(a.json, j.dump(2));
  }
  if (!a.plots.empty()) {
    std::filesystem::create_directories(a.plots);
    metrics.write_plots(a.plots);
  }
  return 0;
}

Registrar reg_eval(
    "eval", "Evaluate a pose model: joint errors, success rate, speed", [](CLI::App& sub) {
      auto a = std::make_shared<EvalArgs>();
      sub.footer(
          "Speed: the median ms per frame of the pipeline on one thread (PosePipeline); "
          "`palmtree profile` times the threaded runtime (Estimator) stage by stage.");
      sub.add_option("--dataset", a->datasets,
                     "Labelled frames: MSRA-layout folder or P0..P8 tree, NYU folder "
                     "(joint_data.mat + depth_1_*.png), HANDS2017 folder (Training_Annotation.txt) "
                     "or annotation file; repeatable");
      sub.add_option("--synth", a->synth,
                     "N synthetic frames (after the --dataset frames, if any)");
      sub.add_option("--intrinsics", a->intrinsics,
                     "Camera fx,fy,cx,cy of the NYU / HANDS2017 frames (default: the dataset's)");
      sub.add_option("--seed", a->seed, "Seed of the synthetic set (default 1000)");
      a->fam.add(sub);
      sub.add_flag("--cross", a->cross,
                   "Synthetic: also the cross-model set (family cross: the ellipsoid hand "
                   "surface, held out of training), side by side");
      sub.add_option("--roll", a->roll, "Synthetic: fixed in-plane roll (deg)");
      sub.add_flag("--no-noise", a->no_noise, "Synthetic: no sensor noise");
      sub.add_option("--rotate", a->rotate,
                     "Rotate every frame by 0, 90, 180 or 270 deg in the image");
      sub.add_option("--limit", a->limit, "At most this many frames");
      sub.add_flag("--oracle-mask", a->oracle_mask,
                   "Diagnostic: use the renderer's hand labels instead of segmenting");
      sub.add_flag("--oracle-palm", a->oracle_palm,
                   "Diagnostic: the finger stages from the true wrist and MCPs");
      sub.add_flag("--no-tip-refine", a->no_tip_refine,
                   "Diagnostic: skip the model's fingertip refinement");
      sub.add_option("--trim-length", a->trim_length,
                     "Diagnostic: run with this forearm trim (mm) instead of the model's");
      sub.add_option("--wrist-cut", a->wrist_cut,
                     "Diagnostic: run with this learned wrist cut (mm past the wrist; 0: none) "
                     "instead of the model's");
      a->switches.add_flags(sub);
      sub.add_option("--model", a->model,
                     "Pose model (.ptm or .ptpm); default: models/default.ptm");
      CLI::Option* json_opt = sub.add_option("--json", a->json, "Write the figures as JSON");
      sub.add_flag("--json-joints", a->json_joints,
                   "With --json: also each frame's estimated and labelled joints (per_frame)")
          ->needs(json_opt);
      sub.add_option("--plots", a->plots, "Write the paper's figures 5-6 as SVG here");
      return [a] { return run_eval(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
