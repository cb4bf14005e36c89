// palmtree train: trains every stage of the pose model (and uses a normal tree when asked).
#include <palmtree/platform/progress.h>

#include <sys/resource.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <mutex>

#include "family_options.h"
#include "pose_common.h"

namespace palmtree::cli {
namespace {

struct TrainArgs {
  std::vector<std::string> datasets;
  std::string intrinsics;
  std::string out, feature = "normal", finger = "progressive", normals = "pca";
  std::string normal_model, work_dir;
  bool resume = false;
  FamilyOptions fam;
  int synth = 0, trees = 5, depth = 20, threads = 2, limit = 0;
  int wrist_samples = 48, mcp_samples = 64, finger_samples = 24, candidates = 200;
  int min_leaf = 20;
  float offset_grid = train::kOffsetGridMm;  // train-gesture: kCompactOffsetGridMm
  float dist_min = -1.f, dist_max = -1.f;
  float trim_length = SegmentParams{}.hand_length, wrist_cut = 0.f;
  std::pair<float, float> sigma{train::SynthConfig{}.sigma_scale_min,
                                train::SynthConfig{}.sigma_scale_max};
  std::uint64_t seed = 1;
  // The gesture forest (--gestures, or --finger classify's only finger stage).
  bool gestures = false;
  int gesture_trees = 1, gesture_depth = 16, gesture_min_leaf = 30, gesture_samples = 64;
  bool quiet = false, bagging = false, no_refine = false, tip_refine = false, scale_norm = false,
       hand_class = false, no_depth_repair = false;
};

// --offset-grid: a power of two from the storage grid (1/64 mm) to 8 mm, so that every offset
// stays on the grid the forest blob stores.
float checked_offset_grid(float mm) {
  if (!(mm >= train::kOffsetGridMm && mm <= 8.f) || std::exp2(std::round(std::log2(mm))) != mm)
    throw train::Error("--offset-grid must be a power of two from 0.015625 to 8 mm");
  return mm;
}

// Runs a training command on the process's ranks (train::world()). Under mpirun, a rank's
// failure is reported to every rank (Comm::fail), which then all throw RankFailed.
template <typename Fn>
int on_world_ranks(Fn&& fn) {
  train::Comm& comm = train::world();
  if (comm.size() == 1) return fn(comm);
  try {
    return fn(comm);
  } catch (const train::RankFailed&) {
    throw;  // every rank has it
  } catch (const std::exception& e) {
    if (comm.failed()) throw;
    comm.fail(e.what());  // tells the others; throws RankFailed
  }
}

// --work-dir's record of the arguments that made its checkpoints: a resumed run must use the
// same ones (apart from --threads, --quiet, --out, --resume and the number of ranks).
void write_work_config(const TrainArgs& a, std::size_t frames, train::Comm& comm) {
  nlohmann::json j;
  j["datasets"] = a.datasets;
  j["synth"] = a.synth;
  j["frames"] = frames;
  j["seed"] = a.seed;
  j["intrinsics"] = a.intrinsics;
  j["feature"] = a.feature;
  j["finger"] = a.finger;
  j["normals"] = a.normals;
  j["normal_model"] = a.normal_model;
  j["trees"] = a.trees;
  j["depth"] = a.depth;
  j["candidates"] = a.candidates;
  j["min_leaf"] = a.min_leaf;
  if (a.offset_grid != train::kOffsetGridMm) j["offset_grid"] = a.offset_grid;  // older dirs
  j["bagging"] = a.bagging;
  j["samples"] = {a.wrist_samples, a.mcp_samples, a.finger_samples};
  j["stages"] = {a.no_refine, a.tip_refine, a.scale_norm, a.hand_class, a.gestures};
  j["gesture"] = {a.gesture_trees, a.gesture_depth, a.gesture_min_leaf, a.gesture_samples};
  j["synthetic"] = {a.dist_min, a.dist_max, a.sigma.first, a.sigma.second, a.limit};
  j["segment"] = {a.trim_length, a.wrist_cut};
  if (a.no_depth_repair)
    j["no_depth_repair"] = true;  // only when set: default dirs keep their record
  const FamilyOptions& f = a.fam;
  j["family"] = {f.family,           f.surface,       f.ellipsoid_fraction,
                 f.hand_length,      f.forearm,       f.proportions,
                 f.sensor_family,    f.camera_family, f.clutter,
                 f.clutter_fraction, f.poses};
  const std::string path = a.work_dir + "/arguments.json";
  const std::string text = j.dump(1) + "\n";
  if (a.resume && std::filesystem::exists(path)) {
    std::ifstream in(path);
    const std::string had((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (had != text)
      throw train::Error(path + ": the checkpoints were made with other training arguments (" +
                         "compare it with this run's; remove the work dir to start afresh)");
  } else if (comm.rank() == 0) {
    std::filesystem::create_directories(a.work_dir);
    std::ofstream out(path);
    out << text;
    if (!out) throw train::Error(path + ": cannot write");
  }
  comm.check();
}

// The model's metadata gains the command that trained it and its data: the command line
// without the options that do not change the model (--threads, --out, --quiet, --work-dir,
// --resume), so that the bytes stay the same for any thread and rank count.
void record_command(train::PoseModel& m, const std::string& data) {
  std::string cmd = "palmtree";
  const std::vector<std::string>& args = command_line();
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& t = args[i];
    bool skip = false;
    for (const char* o : {"--threads", "--out", "--work-dir"}) {
      if (t == o) {
        skip = true;
        ++i;  // and its value
      } else if (t.rfind(std::string(o) + "=", 0) == 0) {
        skip = true;
      }
    }
    if (t == "--quiet" || t == "--resume") skip = true;
    if (!skip) cmd += " " + t;
  }
  nlohmann::json info =
      m.info.empty() ? nlohmann::json::object() : nlohmann::json::parse(m.info, nullptr, false);
  if (!info.is_object()) info = nlohmann::json::object();
  const char* key = info.contains("command") ? "gesture_command" : "command";
  info[key] = cmd;
  info[info.contains("data") ? "gesture_data" : "data"] = data;
  m.info = info.dump();
}

// The gesture forest's settings: the pose forests' feature sampling with its own size.
train::GestureTrainConfig gesture_config(const TrainArgs& a, const train::ForestTrainParams& base,
                                         int threads, std::uint64_t seed) {
  if (a.gesture_trees < 1 || a.gesture_trees > 64)
    throw train::Error("--gesture-trees must be in [1, 64]");
  if (a.gesture_depth < 1 || a.gesture_depth > 30)
    throw train::Error("--gesture-depth must be in [1, 30]");
  if (a.gesture_min_leaf < 1) throw train::Error("--gesture-min-leaf must be >= 1");
  if (a.gesture_samples < 1 || a.gesture_samples > 4096)
    throw train::Error("--gesture-samples must be in [1, 4096]");
  train::GestureTrainConfig gc;
  gc.forest = base;
  gc.forest.num_trees = a.gesture_trees;
  gc.forest.max_depth = a.gesture_depth;
  gc.forest.min_samples_leaf = a.gesture_min_leaf;
  gc.samples = a.gesture_samples;
  gc.threads = threads;
  gc.seed = seed;
  return gc;
}

void add_gesture_options(CLI::App& sub, TrainArgs* a) {
  sub.add_option("--gesture-trees", a->gesture_trees, "Gesture forest: trees")
      ->capture_default_str();
  sub.add_option("--gesture-depth", a->gesture_depth, "Gesture forest: maximum depth")
      ->capture_default_str();
  sub.add_option("--gesture-min-leaf", a->gesture_min_leaf, "Gesture forest: samples per leaf")
      ->capture_default_str();
  sub.add_option("--gesture-samples", a->gesture_samples,
                 "Gesture forest: hand points sampled per frame")
      ->capture_default_str();
}

int run_train_ranks(const TrainArgs& a, train::Comm& comm) {
  const bool rank0 = comm.rank() == 0;
  train::PoseTrainConfig cfg;
  cfg.comm = &comm;
  cfg.feature = parse_feature(a.feature);
  if (a.finger == "progressive")
    cfg.finger_mode = FingerMode::kProgressive;
  else if (a.finger == "whole")
    cfg.finger_mode = FingerMode::kWhole;
  else if (a.finger == "classify")
    cfg.finger_mode = FingerMode::kClassify;
  else
    throw train::Error("--finger must be progressive, whole or classify");
  if (a.normals == "pca") {
    cfg.normal_method = NormalMethod::kPca;
  } else if (a.normals == "tree") {
    cfg.normal_method = NormalMethod::kTree;
    cfg.normal_tree_path =
        a.normal_model.empty() ? models_dir() + "/normal_tree.ptn" : a.normal_model;
  } else {
    throw train::Error("--normals must be pca or tree");
  }
  if (a.trees < 1 || a.trees > 64) throw train::Error("--trees must be in [1, 64]");
  if (a.depth < 1 || a.depth > 30) throw train::Error("--depth must be in [1, 30]");
  cfg.forest.num_trees = a.trees;
  cfg.forest.max_depth = a.depth;
  cfg.forest.candidate_features = a.candidates;
  cfg.forest.min_samples_leaf = a.min_leaf;
  cfg.forest.offset_grid = checked_offset_grid(a.offset_grid);
  cfg.forest.bootstrap = a.bagging;
  cfg.threads = a.threads;
  cfg.seed = a.seed;
  cfg.wrist_samples = a.wrist_samples;
  cfg.mcp_samples = a.mcp_samples;
  cfg.finger_samples = a.finger_samples;
  cfg.refine_palm = !a.no_refine;
  cfg.refine_tips = a.tip_refine;
  cfg.scale_norm = a.scale_norm;
  cfg.hand_class = a.hand_class;
  if (!(a.trim_length >= 50.f && a.trim_length <= 1000.f))
    throw train::Error("--trim-length must be in [50, 1000] mm");
  if (!(a.wrist_cut >= 0.f && a.wrist_cut <= 500.f))
    throw train::Error("--wrist-cut must be in [0, 500] mm");
  if (a.wrist_cut > 0.f && !a.hand_class) throw train::Error("--wrist-cut needs --hand-class");
  cfg.trim_length = a.trim_length;
  cfg.wrist_cut_mm = a.wrist_cut;
  cfg.depth_repair = !a.no_depth_repair;
  cfg.work_dir = a.work_dir;
  cfg.resume = a.resume;
  if (a.resume && a.work_dir.empty()) throw train::Error("--resume needs --work-dir");
  train::SynthConfig sc;
  if (a.dist_min > 0.f) sc.dist_min = a.dist_min;
  if (a.dist_max > 0.f) sc.dist_max = a.dist_max;
  a.fam.apply(sc);
  if (!(a.sigma.first >= 0.f) || !(a.sigma.second >= a.sigma.first) || !(a.sigma.second <= 100.f))
    throw train::Error("--sigma-scale needs 0 <= A <= B <= 100");
  sc.sigma_scale_min = a.sigma.first;
  sc.sigma_scale_max = a.sigma.second;
  if (sc.dist_min > sc.dist_max)
    throw train::Error("--dist-min must not exceed --dist-max (" + std::to_string(sc.dist_min) +
                       " > " + std::to_string(sc.dist_max) + " mm)");
  std::optional<std::array<float, 4>> camera;
  if (!a.intrinsics.empty()) camera = parse_camera(a.intrinsics);
  FrameSet fs = open_frames(a.datasets, a.synth, a.seed, sc, a.limit, camera);
  comm.check();  // every rank opened its frames
  if (fs.count < static_cast<std::size_t>(comm.size()))
    throw train::Error(std::to_string(comm.size()) + " ranks but only " + std::to_string(fs.count) +
                       " training frames: run fewer ranks");
  if (!a.quiet && rank0) {
    std::fprintf(stderr, "train: %s\n", fs.describe(a.datasets).c_str());
    if (comm.size() > 1)
      std::fprintf(stderr, "train: %d ranks, %d threads each, frame i on rank i mod %d\n",
                   comm.size(), a.threads, comm.size());
  }
  train::FrameSource src{fs.count, [&](std::size_t i) { return fs.frame(i); }};
  if (!a.work_dir.empty()) write_work_config(a, fs.count, comm);

  std::mutex mu;
  std::map<std::string, std::unique_ptr<platform::Progress>> bars;
  const auto t0 = std::chrono::steady_clock::now();
  const train::TrainLog log = [&](const std::string& s) {
    if (a.quiet) return;
    std::lock_guard<std::mutex> l(mu);
    const double secs =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::fprintf(stderr, "[%7.1fs] %s\n", secs, s.c_str());
  };
  const train::TrainProgress progress = [&](const std::string& stage, std::size_t done,
                                            std::size_t total) {
    if (a.quiet) return;
    std::lock_guard<std::mutex> l(mu);
    auto& b = bars[stage];
    if (!b) b = std::make_unique<platform::Progress>(stage, total);
    const std::size_t have = b->done();
    if (done > have) b->tick(done - have);
    if (done >= total) b->finish();
  };
  train::PoseModel m = train::train_pose_model(cfg, src, log, progress);
  if (a.gestures || cfg.finger_mode == FingerMode::kClassify) {
    train::GestureTrainConfig gc = gesture_config(a, cfg.forest, cfg.threads, a.seed);
    gc.comm = &comm;
    train::train_gestures(m, gc, src, log, progress);
  }
  // Every rank's peak memory (its maximum resident set), printed by rank 0.
  {
    rusage ru{};
    getrusage(RUSAGE_SELF, &ru);
    const std::int64_t kb = ru.ru_maxrss;
    std::vector<std::uint8_t> mine(8);
    std::memcpy(mine.data(), &kb, 8);
    std::vector<std::size_t> off;
    const std::vector<std::uint8_t> all = comm.allgather(mine, off);
    if (rank0 && !a.quiet) {
      std::string line = "train: peak memory per rank (MiB):";
      for (int r = 0; r < comm.size(); ++r) {
        std::int64_t v;
        std::memcpy(&v, all.data() + 8 * r, 8);
        line += " " + std::to_string(v / 1024);
      }
      std::fprintf(stderr, "%s; %.1f s\n", line.c_str(),
                   std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      const train::CommStats& cs = comm.stats();
      if (comm.size() > 1)
        std::fprintf(stderr,
                     "train: rank 0's collectives: %llu allreduces of %.1f MiB, %llu gathers of "
                     "%.1f MiB, %.1f s in them\n",
                     static_cast<unsigned long long>(cs.allreduce_calls),
                     static_cast<double>(cs.allreduce_bytes) / 1048576.0,
                     static_cast<unsigned long long>(cs.gather_calls),
                     static_cast<double>(cs.gather_bytes) / 1048576.0, cs.seconds);
    }
  }
  record_command(m, fs.describe(a.datasets));
  if (rank0) {
    m.save(a.out);
    std::printf("wrote %s: %zu nodes, %zu bytes\n", a.out.c_str(), m.total_nodes(),
                static_cast<std::size_t>(std::filesystem::file_size(a.out)));
    std::printf("%s\n", m.info.c_str());
    std::fflush(stdout);
  }
  comm.check();  // rank 0 wrote the model
  return 0;
}

int run_train(const TrainArgs& a) {
  return on_world_ranks([&](train::Comm& comm) { return run_train_ranks(a, comm); });
}

Registrar reg_train(
    "train", "Train the normal tree choice and every pose stage", [](CLI::App& sub) {
      auto a = std::make_shared<TrainArgs>();
      sub.add_option("--dataset", a->datasets,
                     "Labelled frames: MSRA-layout folder or P0..P8 tree, NYU folder "
                     "(joint_data.mat + depth_1_*.png), HANDS2017 folder (Training_Annotation.txt) "
                     "or annotation file; repeatable, and mixes with --synth");
      sub.add_option("--synth", a->synth,
                     "N synthetic frames (added to the --dataset frames when both are given)");
      sub.add_option("--intrinsics", a->intrinsics,
                     "Camera fx,fy,cx,cy of the NYU / HANDS2017 frames (default: the dataset's)");
      sub.add_option("--out", a->out, "Output pose model (.ptpm)")->required();
      sub.add_option("--feature", a->feature,
                     "Split feature: normal (paper's normal difference), depth (baseline), mixed "
                     "(normal or depth per split), direction (normal direction in the frame) or "
                     "direction-depth (normal direction or depth per split)");
      sub.add_option("--finger", a->finger,
                     "Finger stages: progressive (PIP, DIP, TIP), whole (one forest per finger) "
                     "or classify (the gesture forest and its template poses; paper section 6)");
      sub.add_flag("--gestures", a->gestures,
                   "Add the gesture forest (17 MSRA gestures; trained on the frames with a "
                   "gesture label: synthetic gesture poses, MSRA gesture folders)");
      add_gesture_options(sub, a.get());
      sub.add_option("--normals", a->normals, "Normal estimator the model uses: pca or tree");
      sub.add_option("--normal-model", a->normal_model, "Normal tree (.ptn) for --normals tree");
      sub.add_option("--trees", a->trees, "Trees per stage forest");
      sub.add_flag("--bagging", a->bagging,
                   "Each tree on a bootstrap replicate of the samples (drawn with replacement)");
      sub.add_option("--depth", a->depth, "Maximum tree depth");
      sub.add_option("--candidates", a->candidates, "Candidate features per node");
      sub.add_option("--min-leaf", a->min_leaf, "Minimum samples per leaf");
      sub.add_option("--offset-grid", a->offset_grid,
                     "Probe offsets drawn on this grid (mm, a power of two; 1 mm makes int8 "
                     "offsets: the .ptm's dense encoding, 10 bytes a node)")
          ->capture_default_str();
      sub.add_option("--wrist-samples", a->wrist_samples, "Edge points sampled per frame (wrist)");
      sub.add_option("--mcp-samples", a->mcp_samples, "Points sampled per frame (MCP)");
      sub.add_option("--finger-samples", a->finger_samples, "Points per frame and finger stage");
      sub.add_flag(
          "--no-refine", a->no_refine,
          "No palm refinement stage (the wrist and MCPs regressed again after the palm fit)");
      sub.add_flag(
          "--tip-refine", a->tip_refine,
          "Add the fingertip refinement stage (each TIP regressed again near its estimate)");
      sub.add_flag("--scale-norm", a->scale_norm,
                   "Scale normalisation: a hand-scale forest, then every stage in units of the "
                   "hand's scale (docs/pipeline.md)");
      a->fam.add(sub);
      sub.add_flag("--hand-class", a->hand_class,
                   "Learned hand localisation: a hand / not-hand pixel forest that picks the "
                   "blob's hand end and refuses blobs without a hand (needs part labels: "
                   "synthetic frames)");
      sub.add_flag("--no-depth-repair", a->no_depth_repair,
                   "Train on the frames as given, without the runtime's depth repair (flying "
                   "pixels; docs/pipeline.md, \"Depth repair\")");
      sub.add_option("--trim-length", a->trim_length,
                     "Forearm trim: mm kept from the fingertip end along the blob's axis "
                     "(default 170; with --wrist-cut only a bound)");
      sub.add_option("--wrist-cut", a->wrist_cut,
                     "With --hand-class: the learned wrist cut, mm kept past the wrist the hand "
                     "classifier finds (0: none, the default; docs/pipeline.md)");
      sub.add_option("--threads", a->threads, "Training threads");
      sub.add_option("--dist-min", a->dist_min,
                     "Synthetic: nearest hand distance (mm, default 200)");
      sub.add_option("--dist-max", a->dist_max,
                     "Synthetic: farthest hand distance (mm, default 600)");
      sub.add_option(
          "--sigma-scale", a->sigma,
          "Synthetic: depth noise scale range (A B; default 0.05 0.3, docs/renderer.md)");
      sub.add_option("--seed", a->seed, "Random seed (also the synthetic set's seed)");
      sub.add_option("--limit", a->limit,
                     "Use at most this many frames of the datasets (synthetic frames not counted)");
      sub.add_option("--work-dir", a->work_dir,
                     "Per-stage checkpoints (written by rank 0; a file system every rank shares)");
      sub.add_flag("--resume", a->resume,
                   "Load the stages checkpointed in --work-dir and train the rest (any number of "
                   "ranks; the same other arguments)");
      sub.add_flag("--quiet", a->quiet, "No log or progress bars");
      return [a] { return run_train(*a); };
    });

// palmtree train-gesture: adds (or replaces) the gesture forest of a trained .ptpm model.
struct GestureArgs {
  TrainArgs t;  // the frames, the gesture forest's options, threads, seed, quiet
  std::string model, finger = "keep", feature;
};

int run_train_gesture_ranks(const GestureArgs& g, train::Comm& comm) {
  const TrainArgs& a = g.t;
  if (g.model.size() < 5 || g.model.compare(g.model.size() - 5, 5, ".ptpm") != 0)
    throw train::Error(g.model + ": train-gesture needs a training-side .ptpm model");
  train::PoseModel m = train::PoseModel::load(g.model);
  if (g.finger == "classify") {
    // The finger forests are no longer used: dropped, so that the file holds what runs.
    m.finger_mode = FingerMode::kClassify;
    for (int k = 0; k < 5; ++k) m.pip[k] = m.dip[k] = m.tip[k] = m.finger[k] = train::Forest{};
    for (auto& f : m.tip_refine) f = train::Forest{};
  } else if (g.finger != "keep") {
    throw train::Error("--finger must be keep or classify");
  }
  train::ForestTrainParams base;
  base.candidate_features = a.candidates;
  base.offset_grid = checked_offset_grid(a.offset_grid);
  std::optional<SplitFeatures> feature;
  if (!g.feature.empty()) feature = parse_feature(g.feature);
  base.bootstrap = a.bagging;
  train::SynthConfig sc;
  sc.poses = train::SynthConfig::Poses::kGestures;  // unless --poses says otherwise
  if (a.dist_min > 0.f) sc.dist_min = a.dist_min;
  if (a.dist_max > 0.f) sc.dist_max = a.dist_max;
  a.fam.apply(sc);
  std::optional<std::array<float, 4>> camera;
  if (!a.intrinsics.empty()) camera = parse_camera(a.intrinsics);
  const bool rank0 = comm.rank() == 0;
  FrameSet fs = open_frames(a.datasets, a.synth, a.seed, sc, a.limit, camera);
  comm.check();
  if (!a.quiet && rank0)
    std::fprintf(stderr, "train-gesture: %s\n", fs.describe(a.datasets).c_str());
  train::FrameSource src{fs.count, [&](std::size_t i) { return fs.frame(i); }};
  std::mutex mu;
  std::map<std::string, std::unique_ptr<platform::Progress>> bars;
  const auto t0 = std::chrono::steady_clock::now();
  train::GestureTrainConfig gc = gesture_config(a, base, a.threads, a.seed);
  gc.feature = feature;
  gc.comm = &comm;
  const train::GestureTrainStats st = train::train_gestures(
      m, gc, src,
      [&](const std::string& s) {
        if (a.quiet) return;
        std::lock_guard<std::mutex> l(mu);
        std::fprintf(stderr, "[%7.1fs] %s\n",
                     std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(),
                     s.c_str());
      },
      [&](const std::string& stage, std::size_t done, std::size_t total) {
        if (a.quiet) return;
        std::lock_guard<std::mutex> l(mu);
        auto& b = bars[stage];
        if (!b) b = std::make_unique<platform::Progress>(stage, total);
        const std::size_t have = b->done();
        if (done > have) b->tick(done - have);
        if (done >= total) b->finish();
      });
  record_command(m, fs.describe(a.datasets));
  train::LoadedPoseModel check{train::PoseModel(m)};  // validates the result
  if (rank0) {
    m.save(a.out);
    std::printf("wrote %s: gesture forest of %zu nodes from %zu frames (%zu points), %zu bytes\n",
                a.out.c_str(), st.nodes, st.used, st.samples,
                static_cast<std::size_t>(std::filesystem::file_size(a.out)));
    std::fflush(stdout);
  }
  comm.check();  // rank 0 wrote the model
  return 0;
}

int run_train_gesture(const GestureArgs& g) {
  return on_world_ranks([&](train::Comm& comm) { return run_train_gesture_ranks(g, comm); });
}

Registrar reg_train_gesture(
    "train-gesture",
    "Add the gesture forest (17 MSRA gestures) to a trained .ptpm model, on its own palms",
    [](CLI::App& sub) {
      auto g = std::make_shared<GestureArgs>();
      TrainArgs* a = &g->t;
      sub.add_option("--model", g->model, "Trained pose model (.ptpm)")->required();
      sub.add_option("--out", a->out, "Output pose model (.ptpm)")->required();
      sub.add_option("--dataset", a->datasets,
                     "Labelled frames (MSRA gesture folders: the folder name is the gesture)");
      sub.add_option("--synth", a->synth,
                     "N synthetic frames (gesture poses unless --poses says otherwise)");
      sub.add_option("--intrinsics", a->intrinsics, "Camera fx,fy,cx,cy of NYU / HANDS2017 frames");
      sub.add_option("--finger", g->finger,
                     "keep: the model's finger stages stay; classify: the fingers become the "
                     "gesture's template (its finger forests are dropped)")
          ->check(CLI::IsMember({"keep", "classify"}))
          ->capture_default_str();
      add_gesture_options(sub, a);
      a->offset_grid = train::kCompactOffsetGridMm;
      sub.add_option("--offset-grid", a->offset_grid,
                     "Gesture forest: probe offsets drawn on this grid (mm, a power of two; the "
                     "default 1 mm makes its .ptm forest dense, with class votes)")
          ->capture_default_str();
      sub.add_option("--feature", g->feature,
                     "Gesture forest split feature (normal, depth, mixed, direction, "
                     "direction-depth; default: the model's)");
      sub.add_option("--candidates", a->candidates, "Candidate features per node")
          ->capture_default_str();
      sub.add_flag("--bagging", a->bagging, "Each tree on a bootstrap replicate");
      a->fam.add(sub);
      sub.add_option("--dist-min", a->dist_min, "Synthetic: nearest hand distance (mm)");
      sub.add_option("--dist-max", a->dist_max, "Synthetic: farthest hand distance (mm)");
      sub.add_option("--threads", a->threads, "Training threads")->capture_default_str();
      sub.add_option("--seed", a->seed, "Random seed (also the synthetic set's seed)")
          ->capture_default_str();
      sub.add_option("--limit", a->limit, "Use at most this many dataset frames");
      sub.add_flag("--quiet", a->quiet, "No log or progress bars");
      return [g] { return run_train_gesture(*g); };
    });

}  // namespace
}  // namespace palmtree::cli
