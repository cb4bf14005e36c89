// Training of every FCRF stage (docs/pipeline.md). Each stage is trained on the parents the
// runtime will see: the previous stages' own estimates on the training frames, computed with
// the runtime's stage functions (pipeline.h) on the runtime's own preprocessing.
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/pose_model.h>
#include <sys/resource.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <thread>

#include <palmtree/train/comm.h>

#include "train_util.h"

namespace palmtree::train {

namespace {

using detail::parallel_for;
using detail::seed_mix;

using Clock = std::chrono::steady_clock;

// A preprocessed training frame: the crop of the mask's bounding box (depth, normals, mask
// with 2 on silhouette pixels) and the ground truth.
struct TrainFrame {
  Intrinsics K{};
  int u0 = 0, v0 = 0, w = 0, h = 0;
  std::vector<float> depth, normals;
  std::vector<std::uint8_t> mask;
  Joints gt{};

  FeatureContext context() const {
    FeatureContext c;
    c.K = K;
    c.u0 = u0;
    c.v0 = v0;
    c.width = w;
    c.height = h;
    c.depth = depth.data();
    c.normals = normals.data();
    c.mask = mask.data();
    return c;
  }
  // The hand points exactly as FramePrep lists them.
  void points(std::vector<HandPoint>& out) const {
    out.clear();
    for (int v = 0; v < h; ++v)
      for (int u = 0; u < w; ++u) {
        const std::size_t i = static_cast<std::size_t>(v) * w + u;
        if (!mask[i]) continue;
        const float* n = &normals[3 * i];
        if (n[0] == 0.f && n[1] == 0.f && n[2] == 0.f) continue;
        HandPoint hp;
        hp.p = K.backproject(static_cast<float>(u + u0), static_cast<float>(v + v0), depth[i]);
        hp.n = Eigen::Vector3f(n[0], n[1], n[2]);
        hp.pixel = static_cast<std::int32_t>(i);
        hp.edge = mask[i] == 2 ? 1 : 0;
        out.push_back(hp);
      }
  }
};

// The ground-truth palm frame: y wrist -> middle MCP, z out of the palm (x toward the thumb).
LocalFrame gt_palm_frame(const Joints& j) {
  const Eigen::Vector3f y = (j[kMiddleMcp] - j[kWrist]).normalized();
  const Eigen::Vector3f x = j[kIndexMcp] - j[kLittleMcp];
  return palm_frame(j[kWrist], j[kMiddleMcp], x.cross(y));
}

// Random subset of up to k indices of eligible points (deterministic for the rng).
void sample_points(const std::vector<HandPoint>& pts, PointFilter filter,
                   const Eigen::Vector3f& centre, float radius, int k, std::mt19937_64& rng,
                   std::vector<int>& out) {
  out.clear();
  const float r2 = radius * radius;
  for (int i = 0; i < static_cast<int>(pts.size()); ++i) {
    const HandPoint& h = pts[i];
    if (filter == PointFilter::kEdge && !h.edge) continue;
    if (filter == PointFilter::kInterior && h.edge) continue;
    if (radius > 0.f && (h.p - centre).squaredNorm() > r2) continue;
    out.push_back(i);
  }
  // Partial Fisher-Yates.
  const int take = std::min<int>(k, static_cast<int>(out.size()));
  for (int i = 0; i < take; ++i) {
    std::uniform_int_distribution<int> d(i, static_cast<int>(out.size()) - 1);
    std::swap(out[i], out[d(rng)]);
  }
  out.resize(static_cast<std::size_t>(take));
}

void save_checkpoint(const Forest& f, const std::string& path);
int forest_depth(const Forest& f);
void maybe_fault(const std::string& stage, int rank);

class Trainer {
 public:
  Trainer(const PoseTrainConfig& cfg, const FrameSource& src, const TrainLog& log,
          const TrainProgress& progress)
      : cfg_(cfg),
        src_(src),
        log_(log),
        progress_(progress),
        comm_(cfg.comm ? *cfg.comm : serial_) {}

  PoseModel run();

 private:
  // Only rank 0 logs and shows progress.
  void say(const std::string& s) {
    if (log_ && comm_.rank() == 0) log_(s);
  }
  void tick(const std::string& stage, std::size_t done, std::size_t total) {
    if (progress_ && comm_.rank() == 0) progress_(stage, done, total);
  }
  // This rank's shard of the source frames: frame g on rank g mod size.
  std::vector<std::size_t> shard() const { return detail::shard_of(comm_, src_.count); }
  // Per-frame values of this rank's frames, of every rank's in global frame order.
  template <typename T>
  std::vector<T> gather_frames(const std::vector<T>& local) {
    return detail::gather_ordered(comm_, gid_, local);
  }
  // The sum of per-frame values over every rank's frames, added in global frame order (the
  // same bits for any number of ranks and threads).
  double frame_sum(const std::vector<double>& local) {
    double sum = 0.0;
    for (double v : gather_frames(local)) sum += v;
    return sum;
  }
  // The mean over every rank's frames of a per-frame vector, summed in global frame order.
  template <typename Fn>
  Eigen::Vector3f frame_mean(Fn&& per_frame) {
    std::vector<std::array<float, 3>> v(frames_.size());
    for (std::size_t i = 0; i < v.size(); ++i) {
      const Eigen::Vector3f x = per_frame(i);
      v[i] = {x.x(), x.y(), x.z()};
    }
    Eigen::Vector3f mean = Eigen::Vector3f::Zero();
    for (const auto& x : gather_frames(v)) mean += Eigen::Vector3f(x[0], x[1], x[2]);
    return mean / static_cast<float>(frames_all_);
  }
  std::size_t global_count(std::size_t n) { return detail::global_count(comm_, n); }
  void prepare();
  void statics();
  void train_hand_class();
  // features: the stage's split features (the model's when not given).
  Forest train_stage(const std::string& name, ForestTrainSet& set, std::uint64_t salt,
                     std::optional<SplitFeatures> features = std::nullopt,
                     std::optional<float> leaf_bandwidth = std::nullopt);
  PoseModelView view() const;  // of the model so far (forests trained up to now)
  void maybe_fault(const std::string& stage) { train::maybe_fault(stage, comm_.rank()); }

  const PoseTrainConfig& cfg_;
  const FrameSource& src_;
  const TrainLog& log_;
  const TrainProgress& progress_;
  SerialComm serial_;
  Comm& comm_;
  PoseModel m_;
  std::vector<std::uint64_t> gid_;  // the source index of each of frames_
  std::size_t frames_all_ = 0;      // frames over every rank
  std::vector<Joints> gt_all_;      // every rank's frames' ground truth, in global order
  std::unique_ptr<NormalTreeHandle> tree_;
  std::vector<TrainFrame> frames_;
  nlohmann::json info_;
};

PoseModelView Trainer::view() const { return m_.view(); }

// The deepest leaf's depth (root 0) over the forest's trees.
int forest_depth(const Forest& f) {
  int deepest = 0;
  for (std::uint32_t t = 0; t < f.num_trees(); ++t) {
    std::vector<std::pair<std::uint32_t, int>> st{{f.tree_begin[t], 0}};
    while (!st.empty()) {
      const auto [i, d] = st.back();
      st.pop_back();
      deepest = std::max(deepest, d);
      const ForestNode& n = f.nodes[i];
      if (n.is_leaf()) continue;
      st.emplace_back(i + 1, d + 1);
      st.emplace_back(n.right, d + 1);
    }
  }
  return deepest;
}

// A checkpoint appears whole or not at all: written beside, then renamed.
void save_checkpoint(const Forest& f, const std::string& path) {
  std::filesystem::create_directories(std::filesystem::path(path).parent_path());
  const std::string tmp = path + ".part";
  f.save(tmp);
  std::filesystem::rename(tmp, path);
}

// Fault injection for the tests (docs/training.md): PALMTREE_TRAIN_FAULT=RANK:STAGE[:exit]
// makes rank RANK fail after it trained stage STAGE: with an error, or by exiting at once.
void maybe_fault(const std::string& stage, int rank) {
  const char* v = std::getenv("PALMTREE_TRAIN_FAULT");
  if (v == nullptr) return;
  const std::string s(v);
  const auto a = s.find(':');
  if (a == std::string::npos) return;
  const auto b = s.find(':', a + 1);
  if (std::atoi(s.substr(0, a).c_str()) != rank) return;
  if (s.substr(a + 1, b == std::string::npos ? std::string::npos : b - a - 1) != stage) return;
  if (b != std::string::npos && s.substr(b + 1) == "exit") std::_Exit(7);
  throw Error("fault injected after stage " + stage + " (PALMTREE_TRAIN_FAULT)");
}

// The hand classifier's share of frames without a hand (their hand pixels removed).
constexpr unsigned kNegativeEvery = 6;

void Trainer::train_hand_class() {
  const auto t0 = Clock::now();
  // Per frame: the raw depth around the untrimmed blob (with a margin for the probes) and the
  // sampled blob pixels with their labels.
  struct ClassFrame {
    Intrinsics K{};
    int u0 = 0, v0 = 0, w = 0, h = 0;
    std::vector<float> depth;
    std::vector<std::pair<Eigen::Vector3f, bool>> samples;
    Eigen::Matrix3f R = Eigen::Matrix3f::Identity();  // hand_class_frame of the blob's axis
  };
  const std::vector<std::size_t> mine = shard();
  std::vector<ClassFrame> cf(mine.size());
  SegmentParams sp = m_.segment;
  sp.trim_forearm = false;
  struct Seg {
    std::vector<std::uint8_t> scratch, mask;
    Segmenter s;
    int w = 0, h = 0;
  };
  std::vector<Seg> segs(static_cast<std::size_t>(cfg_.threads));
  std::atomic<std::size_t> done{0};
  parallel_for(mine.size(), cfg_.threads, [&](std::size_t li, int t) {
    const std::size_t i = mine[li];
    Frame f = src_.frame(i);
    tick("hand_class frames", ++done, mine.size());
    if (f.labels.size() != f.depth.size()) return;  // no part labels (real data)
    std::mt19937_64 rng(seed_mix(seed_mix(cfg_.seed, 500), i));
    // One frame in kNegativeEvery loses its hand (depth and labels gone where the hand was):
    // an arm, a sleeve or a scene without a hand, which the forest must score low.
    if (rng() % kNegativeEvery == 0)
      for (std::size_t p = 0; p < f.depth.size(); ++p)
        if (part::is_hand(f.labels[p])) {
          f.depth[p] = 0.f;
          f.labels[p] = part::kNone;
        }
    Seg& sg = segs[static_cast<std::size_t>(t)];
    if (sg.w != f.width() || sg.h != f.height()) {
      sg.scratch.assign(Segmenter::scratch_bytes(f.width(), f.height()), 0);
      sg.mask.assign(static_cast<std::size_t>(f.width()) * f.height(), 0);
      if (!sg.s.init(sg.scratch.data(), sg.scratch.size(), f.width(), f.height(), sp))
        throw Error("cannot initialise the segmentation");
      sg.w = f.width();
      sg.h = f.height();
    }
    const SegmentResult seg = sg.s.run(f.view(), sg.mask.data());
    if (!seg.found) return;
    ClassFrame& c = cf[li];
    const float reach = cfg_.forest.offset_range * f.K.fx / std::max(seg.near_depth, 100.f);
    const int margin = std::clamp(static_cast<int>(reach), 8, 160);
    c.K = f.K;
    c.u0 = std::max(0, seg.u_min - margin);
    c.v0 = std::max(0, seg.v_min - margin);
    c.w = std::min(f.width(), seg.u_max + margin + 1) - c.u0;
    c.h = std::min(f.height(), seg.v_max + margin + 1) - c.v0;
    c.depth.resize(static_cast<std::size_t>(c.w) * c.h);
    for (int y = 0; y < c.h; ++y)
      for (int x = 0; x < c.w; ++x)
        c.depth[static_cast<std::size_t>(y) * c.w + x] =
            f.depth[static_cast<std::size_t>(y + c.v0) * f.width() + x + c.u0];
    std::vector<int> blob;
    Eigen::Vector3f hand_sum = Eigen::Vector3f::Zero();
    int hand_n = 0;
    for (int y = seg.v_min; y <= seg.v_max; ++y)
      for (int x = seg.u_min; x <= seg.u_max; ++x) {
        const int k = y * f.width() + x;
        if (!sg.mask[static_cast<std::size_t>(k)] || !(f.depth[static_cast<std::size_t>(k)] > 0.f))
          continue;
        blob.push_back(k);
        if (part::is_hand(f.labels[static_cast<std::size_t>(k)])) {
          hand_sum += f.K.backproject(static_cast<float>(x), static_cast<float>(y),
                                      f.depth[static_cast<std::size_t>(k)]);
          ++hand_n;
        }
      }
    // The runtime scores each candidate end in the frame of the blob's axis toward it: the
    // axis here toward the hand end (or either way without a hand), and the other way on half
    // of the frames, so that both candidate ends are seen upright.
    Eigen::Vector3f axis = seg.axis;
    if (hand_n > 0 && (hand_sum / static_cast<float>(hand_n) - seg.centroid).dot(axis) < 0.f)
      axis = -axis;
    if (rng() % 2 == 0) axis = -axis;
    c.R = hand_class_frame(axis);
    const int take = std::min<int>(cfg_.class_samples, static_cast<int>(blob.size()));
    for (int j = 0; j < take; ++j) {
      std::uniform_int_distribution<int> d(j, static_cast<int>(blob.size()) - 1);
      std::swap(blob[static_cast<std::size_t>(j)], blob[static_cast<std::size_t>(d(rng))]);
      const int k = blob[static_cast<std::size_t>(j)];
      const Eigen::Vector3f p =
          f.K.backproject(static_cast<float>(k % f.width()), static_cast<float>(k / f.width()),
                          f.depth[static_cast<std::size_t>(k)]);
      c.samples.emplace_back(p, part::is_hand(f.labels[static_cast<std::size_t>(k)]));
    }
  });
  ForestTrainSet set;
  set.num_joints = 1;
  std::size_t hand = 0;
  for (std::size_t li = 0; li < cf.size(); ++li) {
    const ClassFrame& c = cf[li];
    if (c.samples.empty()) continue;
    FeatureContext ctx;
    ctx.K = c.K;
    ctx.u0 = c.u0;
    ctx.v0 = c.v0;
    ctx.width = c.w;
    ctx.height = c.h;
    ctx.depth = c.depth.data();
    const std::uint32_t id = set.add_context(ctx);
    std::uint64_t j = 0;
    for (const auto& [p, is_hand] : c.samples) {
      const float o[3] = {is_hand ? kHandClassUnit : 0.f, 0.f, 0.f};
      set.add_local(id, p, c.R, o);
      set.ids.push_back((static_cast<std::uint64_t>(mine[li]) << 20) | j++);
      hand += is_hand ? 1 : 0;
    }
  }
  const std::size_t pixels = global_count(set.size());
  hand = global_count(hand);
  say("hand_class: " + std::to_string(pixels) + " blob pixels (" + std::to_string(hand) +
      " on the hand) in " +
      std::to_string(std::chrono::duration<double>(Clock::now() - t0).count()) + " s");
  info_["hand_class_pixels"] = pixels;
  info_["hand_class_hand_pixels"] = hand;
  if (pixels == 0) throw Error("hand_class: no frame with part labels and a blob");
  m_.hand_class = train_stage("hand_class", set, 500, SplitFeatures::kDepth);
}

void Trainer::prepare() {
  const auto t0 = Clock::now();
  const std::vector<std::size_t> mine = shard();
  frames_.assign(mine.size(), TrainFrame{});
  std::vector<char> ok(mine.size(), 0);
  const PoseModelView v = view();
  std::vector<std::unique_ptr<FramePrep>> preps(static_cast<std::size_t>(cfg_.threads));
  std::vector<std::pair<int, int>> sizes(static_cast<std::size_t>(cfg_.threads), {0, 0});
  std::atomic<std::size_t> done{0};
  parallel_for(mine.size(), cfg_.threads, [&](std::size_t i, int t) {
    Frame f = src_.frame(mine[i]);
    if (!f.has_joints) throw Error(f.source + ": training frame has no joints");
    if (cfg_.depth_repair) repair_frame(v.depth_repair, f);
    auto& prep = preps[static_cast<std::size_t>(t)];
    if (!prep || sizes[t] != std::make_pair(f.width(), f.height())) {
      prep = std::make_unique<FramePrep>();
      if (!prep->init(f.width(), f.height(), v)) throw Error("cannot initialise preprocessing");
      sizes[t] = {f.width(), f.height()};
    }
    if (prep->run(f.view())) {
      const SegmentResult& s = prep->segment();
      TrainFrame& tf = frames_[i];
      tf.K = f.K;
      tf.u0 = s.u_min;
      tf.v0 = s.v_min;
      tf.w = s.u_max - s.u_min + 1;
      tf.h = s.v_max - s.v_min + 1;
      tf.gt = f.joints;
      const std::size_t n = static_cast<std::size_t>(tf.w) * tf.h;
      tf.depth.resize(n);
      tf.normals.resize(3 * n);
      tf.mask.resize(n);
      for (int y = 0; y < tf.h; ++y)
        for (int x = 0; x < tf.w; ++x) {
          const std::size_t src = static_cast<std::size_t>(y + tf.v0) * f.width() + x + tf.u0;
          const std::size_t dst = static_cast<std::size_t>(y) * tf.w + x;
          const bool m = prep->mask()[src] != 0;
          tf.depth[dst] = m ? f.depth[src] : 0.f;
          tf.mask[dst] = m ? (prep->edges()[src] ? 2 : 1) : 0;
          for (int c = 0; c < 3; ++c)
            tf.normals[3 * dst + c] = m ? prep->texels()[4 * src + c] : 0.f;
        }
      ok[i] = 1;
    }
    tick("prepare", ++done, mine.size());
  });
  std::vector<TrainFrame> kept;
  gid_.clear();
  for (std::size_t i = 0; i < frames_.size(); ++i)
    if (ok[i]) {
      kept.push_back(std::move(frames_[i]));
      gid_.push_back(mine[i]);
    }
  frames_ = std::move(kept);
  frames_all_ = global_count(frames_.size());
  const std::size_t dropped = src_.count - frames_all_;
  const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  std::size_t crop_bytes = 0;
  for (const TrainFrame& f : frames_)
    crop_bytes += f.depth.size() * 4 + f.normals.size() * 4 + f.mask.size();
  say("peak memory after preparing the frames " + std::to_string(ru.ru_maxrss / 1024) +
      " MiB (this rank's crops " + std::to_string(crop_bytes >> 20) + " MiB)");
  say("prepared " + std::to_string(frames_all_) + " frames (" + std::to_string(dropped) +
      " without a segmented hand skipped) in " + std::to_string(secs) + " s" +
      (comm_.size() > 1 ? " on " + std::to_string(comm_.size()) + " ranks" : std::string()));
  info_["frames"] = frames_all_;
  info_["frames_skipped"] = dropped;
  if (frames_all_ == 0) throw Error("no usable training frame (segmentation found no hand)");
  std::vector<std::array<float, 3 * kNumJoints>> gt(frames_.size());
  for (std::size_t i = 0; i < frames_.size(); ++i)
    for (int j = 0; j < kNumJoints; ++j)
      for (int c = 0; c < 3; ++c) gt[i][static_cast<std::size_t>(3 * j + c)] = frames_[i].gt[j][c];
  const auto all = gather_frames(gt);
  gt_all_.resize(all.size());
  for (std::size_t i = 0; i < all.size(); ++i)
    for (int j = 0; j < kNumJoints; ++j)
      gt_all_[i][j] = Eigen::Vector3f(all[i][static_cast<std::size_t>(3 * j)],
                                      all[i][static_cast<std::size_t>(3 * j + 1)],
                                      all[i][static_cast<std::size_t>(3 * j + 2)]);
}

void Trainer::statics() {
  // Palm template and finger directions: means over the ground truth in its palm frame.
  std::array<Eigen::Vector3f, 6> tmpl{};
  for (auto& t : tmpl) t.setZero();
  std::array<Eigen::Vector2f, 5> dir{};
  for (auto& d : dir) d.setZero();
  for (const Joints& gt : gt_all_) {
    const Eigen::Matrix3f R = gt_palm_frame(gt).R;
    tmpl[0] += R.transpose() * (gt[kWrist] - gt[kWrist]);
    for (int k = 0; k < 5; ++k) {
      tmpl[k + 1] += R.transpose() * (gt[finger_joint(k, 0)] - gt[kWrist]);
      const Eigen::Vector3f d = R.transpose() * (gt[finger_joint(k, 1)] - gt[finger_joint(k, 0)]);
      dir[k] += Eigen::Vector2f(d.x(), d.y()).normalized();
    }
  }
  const float n = static_cast<float>(gt_all_.size());
  for (auto& t : tmpl) t /= n;
  m_.palm_template = tmpl;
  for (int k = 0; k < 5; ++k)
    m_.finger_angle[k] = finger_angle(Eigen::Vector3f(dir[k].x(), dir[k].y(), 0.f));
}

Forest Trainer::train_stage(const std::string& name, ForestTrainSet& set, std::uint64_t salt,
                            std::optional<SplitFeatures> features,
                            std::optional<float> leaf_bandwidth) {
  const std::string ckpt =
      cfg_.work_dir.empty() ? std::string() : cfg_.work_dir + "/" + name + ".ptfr";
  const std::size_t samples = global_count(set.size());
  // Whether to resume is rank 0's decision (every rank then reads the checkpoint, from a file
  // system they share).
  std::int64_t resume =
      cfg_.resume && !ckpt.empty() && comm_.rank() == 0 && std::filesystem::exists(ckpt) ? 1 : 0;
  comm_.allreduce_sum(&resume, 1);
  if (resume) {
    Forest f = Forest::load(ckpt);
    say(name + ": resumed from " + ckpt + " (" + std::to_string(f.nodes.size()) + " nodes)");
    info_["stages"][name] = {
        {"samples", samples}, {"nodes", f.nodes.size()}, {"depth", forest_depth(f)}};
    comm_.check();
    return f;
  }
  if (samples == 0) throw Error(name + ": no training sample (no input point near a parent)");
  ForestTrainParams p = cfg_.forest;
  if (leaf_bandwidth) p.leaf_bandwidth = *leaf_bandwidth;
  p.seed = seed_mix(cfg_.seed, salt);
  p.num_threads = cfg_.threads;
  ForestTrainStats stats;
  say(name + ": training " + std::to_string(p.num_trees) + " trees on " + std::to_string(samples) +
      " samples");
  const auto a0 = comm_.stats();
  Forest f = train_forest(
      set, features.value_or(m_.feature), p,
      [&](std::size_t d, std::size_t t) { tick(name, d, t); }, &stats, &comm_);
  const auto a1 = comm_.stats();
  std::string traffic;
  if (comm_.size() > 1)
    traffic = ", " + std::to_string(a1.allreduce_calls - a0.allreduce_calls) + " allreduces of " +
              std::to_string((a1.allreduce_bytes - a0.allreduce_bytes) >> 20) + " MiB, " +
              std::to_string(a1.gather_calls - a0.gather_calls) + " gathers of " +
              std::to_string((a1.gather_bytes - a0.gather_bytes) >> 20) + " MiB";
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  say(name + ": " + std::to_string(stats.nodes) + " nodes, " + std::to_string(stats.leaves) +
      " leaves, depth " + std::to_string(stats.depth_reached) + ", " +
      std::to_string(stats.seconds) + " s" + traffic + "; peak memory " +
      std::to_string(ru.ru_maxrss / 1024) + " MiB");
  // No timings in the model: its bytes are the same for every run, rank and thread count.
  info_["stages"][name] = {
      {"samples", samples}, {"nodes", stats.nodes}, {"depth", stats.depth_reached}};
  if (!ckpt.empty() && comm_.rank() == 0) save_checkpoint(f, ckpt);
  comm_.check();
  maybe_fault(name);
  return f;
}

PoseModel Trainer::run() {
  const auto t_start = Clock::now();
  m_.feature = cfg_.feature;
  m_.normal_method = cfg_.normal_method;
  m_.finger_mode = cfg_.finger_mode;
  if (cfg_.normal_method == NormalMethod::kTree) {
    if (cfg_.normal_tree_path.empty()) throw Error("normal method tree needs a normal tree model");
    m_.normal_tree = read_file_bytes(cfg_.normal_tree_path);
    tree_ = std::make_unique<NormalTreeHandle>(m_.normal_tree.data(), m_.normal_tree.size(),
                                               cfg_.normal_tree_path);
  }
  m_.segment.hand_length = cfg_.trim_length;
  if (cfg_.wrist_cut_mm > 0.f && !cfg_.hand_class)
    throw Error("the wrist cut needs the learned hand localisation (hand_class)");
  if (cfg_.hand_class) train_hand_class();
  m_.wrist_cut_mm = cfg_.wrist_cut_mm;  // (the stages train on the masks it cuts)
  prepare();
  statics();
  const std::size_t F = frames_.size();
  std::vector<std::vector<HandPoint>> pts_buf(static_cast<std::size_t>(cfg_.threads));
  std::vector<StageScratch> scratch(static_cast<std::size_t>(cfg_.threads));
  auto ensure_scratch = [&](int t, const PoseModelView& v) {
    int budget = std::max({v.wrist_s.max_points, v.mcp_s.max_points, v.pip_s.max_points,
                           v.dip_s.max_points, v.tip_s.max_points, v.finger_s.max_points});
    scratch[t].reserve(5, budget * std::max(1, cfg_.forest.num_trees), budget);
  };
  for (int t = 0; t < cfg_.threads; ++t) ensure_scratch(t, view());

  // Builds a stage's training set: per frame, sampled points with their frames and targets.
  struct Pending {
    std::vector<ForestSample> s;
    std::vector<float> targets;
  };
  auto build = [&](const std::string& name, int joints, std::uint64_t salt,
                   const std::function<void(std::size_t, const std::vector<HandPoint>&,
                                            std::mt19937_64&, Pending&)>& per_frame) {
    ForestTrainSet set;
    set.num_joints = joints;
    for (const TrainFrame& f : frames_) set.add_context(f.context());
    std::vector<Pending> pend(F);
    parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
      std::mt19937_64 rng(seed_mix(seed_mix(cfg_.seed, salt), gid_[i]));
      frames_[i].points(pts_buf[t]);
      per_frame(i, pts_buf[t], rng, pend[i]);
    });
    for (std::size_t i = 0; i < F; ++i) {
      for (auto& s : pend[i].s) s.context = static_cast<std::uint32_t>(i);
      // Global ids: the source frame and the sample's place in it.
      for (std::size_t j = 0; j < pend[i].s.size(); ++j) set.ids.push_back((gid_[i] << 20) | j);
      set.samples.insert(set.samples.end(), pend[i].s.begin(), pend[i].s.end());
      set.targets.insert(set.targets.end(), pend[i].targets.begin(), pend[i].targets.end());
    }
    say(name + ": " + std::to_string(global_count(set.size())) + " samples from " +
        std::to_string(frames_all_) + " frames");
    return set;
  };
  // A sample in units of the hand's scale `sc` (1: millimetres): the point as the runtime's
  // stages scale it (scaled_point), its offsets divided by sc.
  auto push = [](Pending& p, const HandPoint& h, const Eigen::Matrix3f& R,
                 std::initializer_list<Eigen::Vector3f> joints, float sc) {
    // Built whole (GCC 12 at -O1 takes the default member initialisers for uninitialised).
    p.s.push_back(ForestSample{0, scaled_point(h.p, sc), R});
    const float inv = 1.f / sc;
    for (const Eigen::Vector3f& j : joints) {
      const Eigen::Vector3f o = (R.transpose() * (j - h.p)) * inv;
      p.targets.insert(p.targets.end(), {o.x(), o.y(), o.z()});
    }
  };
  const bool est = cfg_.use_estimated_parents;
  // The context of frame i at hand scale sc (FeatureContext::scale).
  auto ctx_at = [&](std::size_t i, float sc) {
    FeatureContext c = frames_[i].context();
    c.scale = sc;
    return c;
  };

  // --- hand scale (scale normalisation) ---
  // hscale: the hand-scale forest's estimate (the wrist and MCP stages' unit); pscale: the
  // palm fit's scale (the unit of the stages after it). Both 1 without scale normalisation.
  std::vector<float> hscale(F, 1.f), pscale(F, 1.f);
  m_.scale_norm = cfg_.scale_norm;
  if (cfg_.scale_norm) {
    std::vector<float> gscale(F, 1.f);
    for (std::size_t i = 0; i < F; ++i) {
      Eigen::Vector3f src[6], dst[6];
      float w[6];
      for (int j = 0; j < 6; ++j) {
        src[j] = m_.palm_template[static_cast<std::size_t>(j)];
        dst[j] = frames_[i].gt[j == 0 ? kWrist : finger_joint(j - 1, 0)];
        w[j] = 1.f;
      }
      const RigidFit fit = fit_rigid(src, dst, w, 6, true);
      gscale[i] = fit.valid ? std::clamp(fit.s, kHandScaleMin, kHandScaleMax) : 1.f;
    }
    // The forest learns from four frames in five; the fifth calibrates it (below).
    auto calibration_frame = [&](std::size_t i) { return gid_[i] % 5 == 4; };
    ForestTrainSet set = build(
        "scale", 1, 400,
        [&](std::size_t i, const std::vector<HandPoint>& pts, std::mt19937_64& rng, Pending& p) {
          if (calibration_frame(i)) return;
          std::vector<int> idx;
          sample_points(pts, PointFilter::kEdge, Eigen::Vector3f::Zero(), 0.f, cfg_.wrist_samples,
                        rng, idx);
          for (int j : idx) {
            const LocalFrame fr = wrist_point_frame(pts[j]);
            if (fr.valid)
              push(p, pts[j], fr.R, {pts[j].p + fr.R.col(0) * (kScaleUnit * gscale[i])}, 1.f);
          }
        });
    // Leaf modes at a bandwidth of 0.03 in scale (3 of kScaleUnit's 100 per unit of scale).
    m_.scale = train_stage("scale", set, 400, std::nullopt, 3.f);
    auto estimate = [&] {
      const PoseModelView v = view();
      parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
        frames_[i].points(pts_buf[t]);
        hscale[i] = hand_scale(v, frames_[i].context(), pts_buf[t].data(),
                               static_cast<int>(pts_buf[t].size()), scratch[t]);
      });
    };
    estimate();
    // A regression forest's estimates shrink toward the mean: the line that maps them onto the
    // ground truth on the calibration frames (least squares, slope clamped to [1, 3]) is folded
    // into the leaves' votes, which hand_scale averages and takes the median of (both commute
    // with an increasing linear map).
    // The calibration frames' (estimate, truth) pairs of every rank, in frame order.
    auto calibration_pairs = [&] {
      std::vector<std::array<float, 2>> mine;
      std::vector<std::uint64_t> ids;
      for (std::size_t i = 0; i < F; ++i)
        if (calibration_frame(i)) {
          mine.push_back({hscale[i], gscale[i]});
          ids.push_back(gid_[i]);
        }
      return detail::gather_ordered(comm_, ids, mine);
    };
    double n = 0, sx = 0, sy = 0, sxx = 0, sxy = 0;
    for (const auto& [h, g] : calibration_pairs()) {
      n += 1;
      sx += h;
      sy += g;
      sxx += static_cast<double>(h) * h;
      sxy += static_cast<double>(h) * g;
    }
    const double var = n > 1 ? sxx / n - (sx / n) * (sx / n) : 0.0;
    const double slope =
        var > 1e-8 ? std::clamp((sxy / n - (sx / n) * (sy / n)) / var, 1.0, 3.0) : 1.0;
    const double icpt = n > 0 ? sy / n - slope * sx / n : 0.0;
    for (LeafVote& lv : m_.scale.leaves)
      lv.offset[0] = static_cast<float>(kScaleUnit * (icpt + slope * lv.offset[0] / kScaleUnit));
    snap_leaves(m_.scale);  // back on the compact grid
    info_["scale_calibration"] = {{"slope", slope}, {"intercept", icpt}, {"frames", n}};
    say("scale: calibrated on " + std::to_string(static_cast<int>(n)) + " frames: slope " +
        std::to_string(slope) + ", intercept " + std::to_string(icpt));
    estimate();
    double err = 0, spread = 0, n_cal = 0;
    for (const auto& [h, g] : calibration_pairs()) {
      err += std::abs(h - g);
      spread += std::abs(g - 1.f);
      n_cal += 1;
    }
    err /= std::max(1.0, n_cal);
    spread /= std::max(1.0, n_cal);
    info_["train_error"]["scale"] = err;
    say("scale: mean error on the calibration frames " + std::to_string(err) +
        " (the ground truth's mean distance from 1: " + std::to_string(spread) + ")");
  }

  // --- wrist ---
  {
    ForestTrainSet set = build(
        "wrist", 1, 1,
        [&](std::size_t i, const std::vector<HandPoint>& pts, std::mt19937_64& rng, Pending& p) {
          std::vector<int> idx;
          sample_points(pts, PointFilter::kEdge, Eigen::Vector3f::Zero(), 0.f, cfg_.wrist_samples,
                        rng, idx);
          for (int j : idx) {
            const LocalFrame fr = wrist_point_frame(pts[j]);
            if (fr.valid) push(p, pts[j], fr.R, {frames_[i].gt[kWrist]}, hscale[i]);
          }
        });
    m_.wrist = train_stage("wrist", set, 1);
  }
  std::vector<Eigen::Vector3f> wrist(F);
  {
    const PoseModelView v = view();
    parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
      frames_[i].points(pts_buf[t]);
      JointEstimate e;
      run_wrist_stage(v.wrist, ctx_at(i, hscale[i]), pts_buf[t].data(),
                      static_cast<int>(pts_buf[t].size()), v.wrist_s, scratch[t], &e);
      wrist[i] = est && e.valid ? e.pos : frames_[i].gt[kWrist];
    });
    std::vector<double> e(F);
    for (std::size_t i = 0; i < F; ++i) e[i] = (wrist[i] - frames_[i].gt[kWrist]).norm();
    const double err = frame_sum(e) / static_cast<double>(frames_all_);
    info_["train_error_mm"]["wrist"] = err;
    say("wrist: mean error on the training frames " + std::to_string(err) + " mm");
  }

  // --- mcp ---
  {
    ForestTrainSet set = build(
        "mcp", 5, 2,
        [&](std::size_t i, const std::vector<HandPoint>& pts, std::mt19937_64& rng, Pending& p) {
          std::vector<int> idx;
          sample_points(pts, PointFilter::kInterior, wrist[i], m_.mcp_s.radius_mm * hscale[i],
                        cfg_.mcp_samples, rng, idx);
          const Joints& g = frames_[i].gt;
          for (int j : idx) {
            const LocalFrame fr = mcp_point_frame(pts[j], wrist[i]);
            if (fr.valid)
              push(p, pts[j], fr.R,
                   {g[kIndexMcp], g[kMiddleMcp], g[kRingMcp], g[kLittleMcp], g[kThumbMcp]},
                   hscale[i]);
          }
        });
    m_.mcp = train_stage("mcp", set, 2);
  }
  std::vector<PalmPose> palm(F);
  std::vector<std::array<JointEstimate, 5>> mcp_est(F);
  // Mean MCP error of the palms on the training frames (after the fit, as the fingers see it).
  auto palm_error = [&](const char* key, const std::string& what) {
    std::vector<double> e(F, 0.0);
    for (std::size_t i = 0; i < F; ++i)
      for (int k = 0; k < 5; ++k)
        e[i] += (palm[i].mcp[k] - frames_[i].gt[finger_joint(k, 0)]).norm();
    const double err = frame_sum(e) / (5.0 * static_cast<double>(frames_all_));
    info_["train_error_mm"][key] = err;
    say(what + ": mean MCP error on the training frames " + std::to_string(err) + " mm");
  };
  {
    const PoseModelView v = view();
    parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
      frames_[i].points(pts_buf[t]);
      JointEstimate* e = mcp_est[i].data();
      run_mcp_stage(v.mcp, ctx_at(i, hscale[i]), pts_buf[t].data(),
                    static_cast<int>(pts_buf[t].size()), wrist[i], v.mcp_run_settings(), scratch[t],
                    e);
      if (!est) {
        for (int k = 0; k < 5; ++k) e[k] = {frames_[i].gt[finger_joint(k, 0)], 1.f, true};
      }
      palm[i] = fit_palm(v, wrist[i], e);
      pscale[i] = palm_context(v, frames_[i].context(), palm[i]).scale;
    });
    palm_error("mcp", "mcp (palm fit)");
  }
  auto finger_name = [](int k) {
    const std::string j = kJointNames[finger_joint(k, 0)];
    return j.substr(0, j.find('_'));
  };

  // --- palm refinement: the wrist and each MCP again, near their fitted positions ---
  if (cfg_.refine_palm) {
    const PoseModelView statics_view = view();  // finger angles and refine settings
    for (int j = 0; j < 6; ++j) {
      const std::string name =
          j == 0 ? std::string("wrist_refine") : finger_name(j - 1) + "_refine";
      const int target = j == 0 ? kWrist : finger_joint(j - 1, 0);
      ForestTrainSet set = build(
          name, 1, 200 + j,
          [&](std::size_t i, const std::vector<HandPoint>& pts, std::mt19937_64& rng, Pending& p) {
            const RefineInput in = refine_input(statics_view, palm[i], j);
            std::vector<int> idx;
            sample_points(pts, PointFilter::kAll, in.centre, m_.refine_s.radius_mm * pscale[i],
                          cfg_.finger_samples, rng, idx);
            for (int q : idx) push(p, pts[q], in.R, {frames_[i].gt[target]}, pscale[i]);
          });
      m_.refine[j] = train_stage(name, set, 200 + j);
    }
    const PoseModelView v = view();
    parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
      frames_[i].points(pts_buf[t]);
      JointEstimate w{wrist[i], 1.f, true};
      std::array<JointEstimate, 5> e = mcp_est[i];
      const PalmPose refined =
          refine_palm(v, ctx_at(i, pscale[i]), pts_buf[t].data(),
                      static_cast<int>(pts_buf[t].size()), palm[i], scratch[t], w, e.data());
      if (est) palm[i] = refined;
    });
    palm_error("refine", "palm refinement");
  }

  // --- fingers ---
  // cur[i][k][l]: the estimate of finger k's joint at level l (0 MCP .. 3 TIP) on frame i.
  std::vector<std::array<std::array<Eigen::Vector3f, 4>, 5>> cur(F);
  for (std::size_t i = 0; i < F; ++i)
    for (int k = 0; k < 5; ++k) cur[i][k][0] = palm[i].mcp[k];
  auto stage_frame = [&](std::size_t i, int k, int level) -> Eigen::Matrix3f {
    if (level == 1 || m_.finger_mode == FingerMode::kWhole)
      return pip_frame(palm[i].frame.R, m_.finger_angle[k]).R;
    return chain_frame(cur[i][k][level - 1], cur[i][k][level - 2], palm[i].frame.R.col(2)).R;
  };
  const char* level_name[4] = {"mcp", "pip", "dip", "tip"};
  // FingerMode::kClassify has no finger forests (train_gestures adds its gesture forest).
  const int fingers_to_train = m_.finger_mode == FingerMode::kClassify ? 0 : 5;
  for (int k = 0; k < fingers_to_train; ++k) {
    const std::string fname = finger_name(k);
    if (m_.finger_mode == FingerMode::kWhole) {
      const std::string name = fname + "_finger";
      ForestTrainSet set = build(
          name, 3, 100 + k,
          [&](std::size_t i, const std::vector<HandPoint>& pts, std::mt19937_64& rng, Pending& p) {
            std::vector<int> idx;
            sample_points(pts, PointFilter::kAll, cur[i][k][0], m_.finger_s.radius_mm * pscale[i],
                          cfg_.finger_samples, rng, idx);
            const Eigen::Matrix3f R = stage_frame(i, k, 1);
            const Joints& g = frames_[i].gt;
            for (int j : idx)
              push(p, pts[j], R,
                   {g[finger_joint(k, 1)], g[finger_joint(k, 2)], g[finger_joint(k, 3)]},
                   pscale[i]);
          });
      m_.finger[k] = train_stage(name, set, 100 + k);
      for (int l = 0; l < 3; ++l)
        m_.fallback[k][l] = frame_mean([&](std::size_t i) -> Eigen::Vector3f {
          return stage_frame(i, k, 1).transpose() *
                 (frames_[i].gt[finger_joint(k, l + 1)] - cur[i][k][0]) / pscale[i];
        });
      // Its estimates on the training frames, which only the fingertip refinement uses.
      if (!cfg_.refine_tips) continue;
      const PoseModelView v = view();
      parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
        frames_[i].points(pts_buf[t]);
        const Eigen::Matrix3f R = stage_frame(i, k, 1);
        JointEstimate e[3];
        run_shared_frame_stage(v.finger[k], ctx_at(i, pscale[i]), pts_buf[t].data(),
                               static_cast<int>(pts_buf[t].size()), cur[i][k][0], R, v.finger_s,
                               scratch[t], e);
        for (int l = 0; l < 3; ++l) {
          const Eigen::Vector3f pos =
              e[l].valid ? e[l].pos
                         : Eigen::Vector3f(cur[i][k][0] + pscale[i] * (R * m_.fallback[k][l]));
          cur[i][k][l + 1] = est ? pos : frames_[i].gt[finger_joint(k, l + 1)];
        }
      });
      continue;
    }
    for (int level = 1; level <= 3; ++level) {
      const std::string name = fname + "_" + level_name[level];
      const StageSettings& s = level == 1 ? m_.pip_s : level == 2 ? m_.dip_s : m_.tip_s;
      const int jt = finger_joint(k, level);
      ForestTrainSet set = build(
          name, 1, 10 * k + level + 10,
          [&](std::size_t i, const std::vector<HandPoint>& pts, std::mt19937_64& rng, Pending& p) {
            std::vector<int> idx;
            sample_points(pts, PointFilter::kAll, cur[i][k][level - 1], s.radius_mm * pscale[i],
                          cfg_.finger_samples, rng, idx);
            const Eigen::Matrix3f R = stage_frame(i, k, level);
            for (int j : idx) push(p, pts[j], R, {frames_[i].gt[jt]}, pscale[i]);
          });
      Forest f = train_stage(name, set, 10 * k + level + 10);
      m_.fallback[k][level - 1] = frame_mean([&](std::size_t i) -> Eigen::Vector3f {
        return stage_frame(i, k, level).transpose() * (frames_[i].gt[jt] - cur[i][k][level - 1]) /
               pscale[i];
      });
      (level == 1 ? m_.pip : level == 2 ? m_.dip : m_.tip)[k] = std::move(f);
      // This stage's own estimates on the training frames become the next stage's parents.
      const ForestView fv = (level == 1 ? m_.pip : level == 2 ? m_.dip : m_.tip)[k].view();
      const PoseModelView v = view();
      std::vector<double> errs(F);
      parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
        frames_[i].points(pts_buf[t]);
        const Eigen::Matrix3f R = stage_frame(i, k, level);
        JointEstimate e;
        run_shared_frame_stage(fv, ctx_at(i, pscale[i]), pts_buf[t].data(),
                               static_cast<int>(pts_buf[t].size()), cur[i][k][level - 1], R, s,
                               scratch[t], &e);
        Eigen::Vector3f pos = e.valid
                                  ? e.pos
                                  : Eigen::Vector3f(cur[i][k][level - 1] +
                                                    pscale[i] * (R * m_.fallback[k][level - 1]));
        if (level == 1) pos = constrain_pip(v, k, palm[i], cur[i][k][0], pos);
        cur[i][k][level] = est ? pos : frames_[i].gt[jt];
        errs[i] = (pos - frames_[i].gt[jt]).norm();
      });
      const double err = frame_sum(errs) / static_cast<double>(frames_all_);
      info_["train_error_mm"][name] = err;
      say(name + ": mean error on the training frames " + std::to_string(err) + " mm");
    }
  }

  // --- fingertip refinement: each TIP again, near its estimate ---
  if (cfg_.refine_tips && m_.finger_mode != FingerMode::kClassify) {
    auto tip_input = [&](std::size_t i, int k) {
      return tip_refine_input(palm[i], cur[i][k][2], cur[i][k][3]);
    };
    for (int k = 0; k < 5; ++k) {
      const std::string name = finger_name(k) + "_tip_refine";
      const int jt = finger_joint(k, 3);
      ForestTrainSet set = build(
          name, 1, 300 + k,
          [&](std::size_t i, const std::vector<HandPoint>& pts, std::mt19937_64& rng, Pending& p) {
            const RefineInput in = tip_input(i, k);
            std::vector<int> idx;
            sample_points(pts, PointFilter::kAll, in.centre, m_.refine_s.radius_mm * pscale[i],
                          cfg_.finger_samples, rng, idx);
            for (int q : idx) push(p, pts[q], in.R, {frames_[i].gt[jt]}, pscale[i]);
          });
      m_.tip_refine[k] = train_stage(name, set, 300 + k);
      const ForestView fv = m_.tip_refine[k].view();
      std::vector<double> eb(F), ea(F);
      parallel_for(F, cfg_.threads, [&](std::size_t i, int t) {
        frames_[i].points(pts_buf[t]);
        const RefineInput in = tip_input(i, k);
        JointEstimate e;
        run_shared_frame_stage(fv, ctx_at(i, pscale[i]), pts_buf[t].data(),
                               static_cast<int>(pts_buf[t].size()), in.centre, in.R, m_.refine_s,
                               scratch[t], &e);
        const Eigen::Vector3f pos = e.valid ? e.pos : in.centre;
        eb[i] = (in.centre - frames_[i].gt[jt]).norm();
        ea[i] = (pos - frames_[i].gt[jt]).norm();
      });
      const double before = frame_sum(eb) / static_cast<double>(frames_all_);
      const double after = frame_sum(ea) / static_cast<double>(frames_all_);
      info_["train_error_mm"][name] = after;
      say(name + ": mean TIP error on the training frames " + std::to_string(before) + " -> " +
          std::to_string(after) + " mm");
    }
  }
  say("trained in " +
      std::to_string(std::chrono::duration<double>(Clock::now() - t_start).count()) + " s");
  info_["feature"] = split_features_name(m_.feature);
  info_["trees"] = cfg_.forest.num_trees;
  info_["bagging"] = cfg_.forest.bootstrap;
  info_["max_depth"] = cfg_.forest.max_depth;
  info_["finger_mode"] = m_.finger_mode == FingerMode::kWhole      ? "whole"
                         : m_.finger_mode == FingerMode::kClassify ? "classify"
                                                                   : "progressive";
  info_["seed"] = cfg_.seed;
  info_["scale_norm"] = cfg_.scale_norm;
  info_["hand_class"] = cfg_.hand_class;
  info_["trim_length"] = cfg_.trim_length;
  info_["wrist_cut_mm"] = cfg_.wrist_cut_mm;
  m_.info = info_.dump();
  return std::move(m_);
}

}  // namespace

PoseModel train_pose_model(const PoseTrainConfig& cfg, const FrameSource& frames,
                           const TrainLog& log, const TrainProgress& progress) {
  if (frames.count == 0 || !frames.frame) throw Error("train: no training frames");
  if (cfg.threads < 1 || cfg.threads > 64) throw Error("train: threads must be in [1, 64]");
  Trainer t(cfg, frames, log, progress);
  return t.run();
}

}  // namespace palmtree::train
