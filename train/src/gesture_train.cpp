// Training of the gesture forest and templates (PoseModelView::gesture; docs/pipeline.md,
// "Gestures"): the paper's pose-classification variant (section 6) on the runtime's own palm.
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/pose_model.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>

#include "train_util.h"

namespace palmtree::train {

namespace {

using GestureClock = std::chrono::steady_clock;

// One frame's share of the training set: the crop of its mask's bounding box (depth, normals,
// mask with 2 on silhouette pixels, as the pose trainer keeps them) and its samples.
struct GestureFrame {
  Intrinsics K{};
  int u0 = 0, v0 = 0, w = 0, h = 0;
  std::vector<float> depth, normals;
  std::vector<std::uint8_t> mask;
  int gesture = -1;
  Eigen::Matrix3f R = Eigen::Matrix3f::Identity();  // the palm frame
  std::vector<Eigen::Vector3f> points;              // scaled (scaled_point) sample points
  bool used = false;
};

// The palm the runtime fits on a prepared frame (the first chain of detail::estimate_prepared,
// runtime/src/pose_chain.cpp).
PalmPose runtime_palm(const PoseModelView& v, const FramePrep& prep, const DepthView& depth,
                      StageScratch& sc, float* scale) {
  FeatureContext ctx = prep.context(depth);
  const HandPoint* pts = prep.points();
  const int n = prep.num_points();
  ctx.scale = hand_scale(v, ctx, pts, n, sc);
  JointEstimate wrist;
  run_wrist_stage(v.wrist, ctx, pts, n, v.wrist_s, sc, &wrist);
  if (!wrist.valid) wrist.pos = prep.segment().found ? prep.segment().centroid : pts[0].p;
  JointEstimate mcp[5];
  run_mcp_stage(v.mcp, ctx, pts, n, wrist.pos, v.mcp_run_settings(), sc, mcp);
  PalmPose palm = fit_palm(v, wrist.pos, mcp);
  if (v.has_refine())
    palm = refine_palm(v, palm_context(v, ctx, palm), pts, n, palm, sc, wrist, mcp);
  *scale = palm_context(v, ctx, palm).scale;
  return palm;
}

}  // namespace

GestureTrainStats train_gestures(PoseModel& m, const GestureTrainConfig& cfg,
                                 const FrameSource& src, const TrainLog& log,
                                 const TrainProgress& progress) {
  const auto t0 = GestureClock::now();
  if (src.count == 0 || !src.frame) throw Error("train gestures: no frames");
  if (cfg.threads < 1 || cfg.threads > 64)
    throw Error("train gestures: threads must be in [1, 64]");
  if (cfg.samples < 1 || cfg.samples > 4096)
    throw Error("train gestures: samples per frame must be in [1, 4096]");
  SerialComm serial;
  Comm& comm = cfg.comm ? *cfg.comm : serial;
  auto say = [&](const std::string& s) {
    if (log && comm.rank() == 0) log(s);
  };
  // This rank's frames: frame i on rank i mod size.
  const std::vector<std::size_t> mine = detail::shard_of(comm, src.count);
  // The model's stages up to the palm; its finger stages are not needed (and a classify model
  // has none yet), so the view is used without PoseModelView::validate.
  m.gesture = Forest{};
  const PoseModelView v = m.view();
  GestureTrainStats st;
  st.frames = src.count;

  std::vector<GestureFrame> gf(mine.size());
  struct ThreadState {
    std::unique_ptr<FramePrep> prep;
    int w = 0, h = 0;
    StageScratch sc;
  };
  std::vector<ThreadState> ts(static_cast<std::size_t>(cfg.threads));
  const int budget = std::max(v.max_points(), cfg.samples);
  for (ThreadState& t : ts) t.sc.reserve(5, budget * std::max<int>(1, v.max_trees()), budget);
  // Per frame: its gesture (-1: none) and template joints (ground truth), summed per gesture
  // below in frame order over every rank.
  struct TemplateJoints {
    std::int32_t gesture = -1;
    std::array<float, 45> o{};
  };
  std::vector<TemplateJoints> tj(mine.size());
  std::atomic<std::size_t> done{0}, labelled{0};
  detail::parallel_for(mine.size(), cfg.threads, [&](std::size_t li, int t) {
    const std::size_t i = mine[li];
    Frame f = src.frame(i);
    if (progress && comm.rank() == 0) progress("gesture frames", ++done, mine.size());
    if (f.gesture < 0 || f.gesture >= kNumGestures || !f.has_joints) return;
    ++labelled;
    // The template: the ground truth in the frame of the palm template fitted to it.
    {
      JointEstimate mcp[5];
      for (int k = 0; k < 5; ++k) mcp[k] = {f.joints[finger_joint(k, 0)], 1.f, true};
      const PalmPose gp = fit_palm(v, f.joints[kWrist], mcp);
      if (gp.frame.valid) {
        TemplateJoints& o = tj[li];
        o.gesture = f.gesture;
        for (int k = 0; k < 5; ++k)
          for (int l = 0; l < 3; ++l) {
            const Eigen::Vector3f x =
                gp.frame.R.transpose() * (f.joints[finger_joint(k, l + 1)] - gp.wrist) / gp.scale;
            for (int c = 0; c < 3; ++c) o.o[static_cast<std::size_t>(9 * k + 3 * l + c)] = x[c];
          }
      }
    }
    ThreadState& s = ts[static_cast<std::size_t>(t)];
    if (!s.prep || s.w != f.width() || s.h != f.height()) {
      s.prep = std::make_unique<FramePrep>();
      if (!s.prep->init(f.width(), f.height(), v))
        throw Error(f.source + ": cannot initialise preprocessing");
      s.w = f.width();
      s.h = f.height();
    }
    repair_frame(v.depth_repair, f);
    if (!s.prep->run(f.view())) return;
    float scale = 1.f;
    const PalmPose palm = runtime_palm(v, *s.prep, f.view(), s.sc, &scale);
    const HandPoint* pts = s.prep->points();
    const int n = s.prep->num_points();
    // Random points within the gesture stage's radius of the palm centre.
    const Eigen::Vector3f centre = 0.5f * (palm.wrist + palm.mcp[kMiddle]);
    const float r2 = std::pow(v.gesture_s.radius_mm * scale, 2.f);
    std::vector<int> idx;
    for (int q = 0; q < n; ++q)
      if ((pts[q].p - centre).squaredNorm() <= r2) idx.push_back(q);
    if (idx.empty()) return;
    std::mt19937_64 rng(detail::seed_mix(detail::seed_mix(cfg.seed, 600), i));
    const int take = std::min<int>(cfg.samples, static_cast<int>(idx.size()));
    for (int j = 0; j < take; ++j) {
      std::uniform_int_distribution<int> d(j, static_cast<int>(idx.size()) - 1);
      std::swap(idx[static_cast<std::size_t>(j)], idx[static_cast<std::size_t>(d(rng))]);
    }
    GestureFrame& g = gf[li];
    g.gesture = f.gesture;
    g.R = palm.frame.R;
    for (int j = 0; j < take; ++j)
      g.points.push_back(scaled_point(pts[idx[static_cast<std::size_t>(j)]].p, scale));
    const SegmentResult& seg = s.prep->segment();
    g.K = f.K;
    g.u0 = seg.u_min;
    g.v0 = seg.v_min;
    g.w = seg.u_max - seg.u_min + 1;
    g.h = seg.v_max - seg.v_min + 1;
    const std::size_t px = static_cast<std::size_t>(g.w) * g.h;
    g.depth.assign(px, 0.f);
    g.normals.assign(3 * px, 0.f);
    g.mask.assign(px, 0);
    for (int y = 0; y < g.h; ++y)
      for (int x = 0; x < g.w; ++x) {
        const std::size_t a = static_cast<std::size_t>(y + g.v0) * f.width() + x + g.u0;
        const std::size_t b = static_cast<std::size_t>(y) * g.w + x;
        if (!s.prep->mask()[a]) continue;
        g.depth[b] = f.depth[a];
        g.mask[b] = s.prep->edges()[a] ? 2 : 1;
        for (int c = 0; c < 3; ++c) g.normals[3 * b + c] = s.prep->texels()[4 * a + c];
      }
    g.used = true;
  });
  st.labelled = detail::global_count(comm, labelled.load());
  std::vector<std::uint64_t> ids(mine.begin(), mine.end());
  std::vector<std::array<Eigen::Vector3d, 15>> tsum(kNumGestures);
  for (auto& g : tsum)
    for (auto& p : g) p.setZero();
  std::vector<std::size_t> tcount(kNumGestures, 0);
  for (const TemplateJoints& o : detail::gather_ordered(comm, ids, tj)) {
    if (o.gesture < 0) continue;
    for (int j = 0; j < 15; ++j)
      tsum[static_cast<std::size_t>(o.gesture)][j] +=
          Eigen::Vector3f(o.o[static_cast<std::size_t>(3 * j)],
                          o.o[static_cast<std::size_t>(3 * j + 1)],
                          o.o[static_cast<std::size_t>(3 * j + 2)])
              .cast<double>();
    ++tcount[static_cast<std::size_t>(o.gesture)];
  }
  if (st.labelled == 0)
    throw Error(
        "train gestures: no frame with a gesture label and joints (synthetic gesture "
        "poses or MSRA gesture folders)");
  for (int g = 0; g < kNumGestures; ++g) {
    if (tcount[static_cast<std::size_t>(g)] == 0)
      throw Error(std::string("train gestures: no frame of gesture ") + kGestureNames[g]);
    for (int j = 0; j < 15; ++j)
      m.gesture_template[static_cast<std::size_t>(g)][static_cast<std::size_t>(j)] =
          (tsum[static_cast<std::size_t>(g)][j] / static_cast<double>(tcount[g])).cast<float>();
  }

  ForestTrainSet set;
  set.num_joints = kNumGestures;
  std::array<std::size_t, kNumGestures> per_class{};
  for (std::size_t li = 0; li < gf.size(); ++li) {
    const GestureFrame& g = gf[li];
    if (!g.used) continue;
    ++st.used;
    FeatureContext c;
    c.K = g.K;
    c.u0 = g.u0;
    c.v0 = g.v0;
    c.width = g.w;
    c.height = g.h;
    c.depth = g.depth.data();
    c.normals = g.normals.data();
    c.mask = g.mask.data();
    const std::uint32_t id = set.add_context(c);
    float o[3 * kNumGestures] = {};
    o[3 * g.gesture] = kGestureUnit;
    std::uint64_t j = 0;
    for (const Eigen::Vector3f& p : g.points) {
      set.add_local(id, p, g.R, o);
      set.ids.push_back((static_cast<std::uint64_t>(mine[li]) << 20) | j++);
    }
    per_class[static_cast<std::size_t>(g.gesture)] += g.points.size();
  }
  st.used = detail::global_count(comm, st.used);
  for (auto& c : per_class) c = detail::global_count(comm, c);
  st.samples = detail::global_count(comm, set.size());
  if (st.samples == 0) throw Error("train gestures: no labelled frame was segmented");
  say("gesture: " + std::to_string(st.samples) + " points from " + std::to_string(st.used) +
      " of " + std::to_string(st.labelled) + " labelled frames (" + std::to_string(st.frames) +
      " frames)");
  ForestTrainParams p = cfg.forest;
  p.seed = detail::seed_mix(cfg.seed, 601);
  p.num_threads = cfg.threads;
  ForestTrainStats fs;
  m.gesture = train_forest(
      set, cfg.feature.value_or(m.feature), p,
      [&](std::size_t d, std::size_t t) {
        if (progress && comm.rank() == 0) progress("gesture", d, t);
      },
      &fs, &comm);
  st.nodes = fs.nodes;
  st.seconds = std::chrono::duration<double>(GestureClock::now() - t0).count();
  say("gesture: " + std::to_string(fs.nodes) + " nodes, depth " + std::to_string(fs.depth_reached) +
      ", " + std::to_string(st.seconds) + " s");
  nlohmann::json info =
      m.info.empty() ? nlohmann::json::object() : nlohmann::json::parse(m.info, nullptr, false);
  if (!info.is_object()) info = nlohmann::json::object();
  nlohmann::json classes = nlohmann::json::object();
  for (int g = 0; g < kNumGestures; ++g) classes[kGestureNames[g]] = per_class[g];
  info["gesture"] = {{"frames", st.used},
                     {"labelled_frames", st.labelled},
                     {"samples", st.samples},
                     {"samples_per_class", classes},
                     {"nodes", fs.nodes},
                     {"trees", p.num_trees},
                     {"max_depth", p.max_depth},
                     {"min_leaf", p.min_samples_leaf},
                     {"bagging", p.bootstrap},
                     {"seed", cfg.seed},
                     {"feature", split_features_name(cfg.feature.value_or(m.feature))}};
  m.info = info.dump();
  return st;
}

}  // namespace palmtree::train
