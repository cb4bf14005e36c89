#include <palmtree/estimator.h>

#include <palmtree/flat_forest.h>
#include <palmtree/model.h>

#include "pose_chain.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <limits>
#include <new>

namespace palmtree {

namespace {

// A finger's PIP, DIP or TIP: a joint past the palm (not the wrist, not an MCP).
constexpr bool beyond_palm(int j) { return j != kWrist && (j - 1) % 4 != 0; }

using Clock = std::chrono::steady_clock;
float micros_since(Clock::time_point t0) {
  return std::chrono::duration<float, std::micro>(Clock::now() - t0).count();
}
double seconds_now() {
  return std::chrono::duration<double>(Clock::now().time_since_epoch()).count();
}

using detail::kMcpJoints;

bool intrinsics_ok(const Intrinsics& K) {
  return std::isfinite(K.fx) && std::isfinite(K.fy) && std::isfinite(K.cx) && std::isfinite(K.cy) &&
         K.fx > 0.f && K.fy > 0.f && K.width > 0 && K.height > 0;
}

}  // namespace

const char* status_name(Status s) {
  switch (s) {
    case Status::kOk:
      return "ok";
    case Status::kNoHand:
      return "no hand";
    case Status::kFrameTooLarge:
      return "frame too large";
    case Status::kBadFrame:
      return "bad frame";
    case Status::kBadArgument:
      return "bad argument";
    case Status::kBadModel:
      return "bad model";
    case Status::kArenaTooSmall:
      return "arena too small";
    case Status::kNotCreated:
      return "not created";
    case Status::kBusy:
      return "busy";
    case Status::kNothingPending:
      return "nothing pending";
    case Status::kOutOfMemory:
      return "out of memory";
  }
  return "unknown status";
}

namespace {
enum LaneState : int { kFree = 0, kQueued, kRunning, kDone };
}  // namespace

// One frame's worth of buffers: preprocessing, the serial stages' scratch, a frame copy.
struct Estimator::Lane {
  FramePrep prep;
  StageScratch scratch;
  Buffer<float> depth;          // submit's copy / 16-bit conversion (max_w x max_h)
  Buffer<float> repair_rows;    // repair_depth's scratch (kRepairScratchRows x max_w)
  bool repair_pending = false;  // load_lane copied the frame for the depth repair
  DepthView view{};
  // kFree -> (submit) kQueued -> (claim, by a worker or the caller) kRunning -> kDone ->
  // (collect) kFree. seq orders the queued lanes (submission order).
  std::atomic<int> state{kFree};
  std::atomic<std::uint64_t> seq{0};
  Estimate result{};
  std::uint64_t tag = 0;
};

Estimator::Estimator() = default;
Estimator::~Estimator() { destroy(); }

Status Estimator::fail(Status s, const char* fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  std::vsnprintf(error_, sizeof error_, fmt, ap);
  va_end(ap);
  return s;
}

void Estimator::destroy() {
  pool_.stop();
  for (int i = 0; i < num_lanes_; ++i) lanes_[i].~Lane();
  lanes_ = nullptr;
  num_lanes_ = 0;
  // Release (or, for arena blocks, forget) every buffer.
  Buffer<std::uint8_t>().swap(lane_store_);
  Buffer<StageScratch>().swap(finger_scratch_);
  Buffer<Vote>().swap(part_votes_);
  Buffer<VoteBuffer>().swap(part_buffers_);
  Buffer<float>().swap(mirror_);
  Buffer<std::uint8_t>().swap(component_);
  profiler_ = Profiler();
  m_ = nullptr;
  head_ = in_flight_ = 0;
  next_seq_ = 0;
  reset_stream();
}

std::size_t Estimator::bytes_needed(const PoseModelView& model, const EstimatorConfig& cfg) {
  Arena counter(nullptr, 0);
  Estimator probe;
  {
    ArenaScope scope(&counter);
    if (probe.create(model, cfg) != Status::kOk) return 0;
  }
  probe.destroy();
  // The block may start anywhere: the arena skips up to kAlign - 1 bytes to align its start.
  return counter.used() + Arena::kAlign - 1;
}

Status Estimator::create(const PoseModelView& model, const EstimatorConfig& cfg, void* arena_mem,
                         std::size_t arena_bytes) {
  destroy();
  error_[0] = '\0';
  if (cfg.max_width <= 0 || cfg.max_height <= 0 || cfg.max_width > 8192 || cfg.max_height > 8192)
    return fail(Status::kBadArgument, "max frame size %dx%d not in [1, 8192]", cfg.max_width,
                cfg.max_height);
  if (cfg.threads < 1 || cfg.threads > ThreadPool::kMaxThreads)
    return fail(Status::kBadArgument, "threads %d not in [1, %d]", cfg.threads,
                ThreadPool::kMaxThreads);
  if (cfg.profile_frames < 0 || cfg.profile_frames > (1 << 24))
    return fail(Status::kBadArgument, "profile_frames %d not in [0, 2^24]", cfg.profile_frames);
  if (cfg.parallelism == Parallelism::kAcrossFrames &&
      (cfg.slots < 0 || (cfg.slots > 0 && cfg.slots < cfg.threads) || cfg.slots > 64))
    return fail(Status::kBadArgument, "slots %d not in [threads = %d, 64] (or 0)", cfg.slots,
                cfg.threads);
  if (!model.validate()) return fail(Status::kBadModel, "the model does not validate");

  Arena arena(arena_mem, arena_bytes);
  bool ok = true;
  {
    // With a caller block, everything below is placed in it; otherwise the current arena (a
    // counting one in bytes_needed) or the heap.
    ArenaScope scope(arena_mem != nullptr ? &arena : current_arena());
    cfg_ = cfg;
    budget_ = model.max_points();
    trees_ = static_cast<int>(model.max_trees());
    const bool across = cfg.parallelism == Parallelism::kAcrossFrames;
    num_lanes_ = across ? (cfg.slots > 0 ? cfg.slots : default_slots(cfg.threads)) : 1;
    parts_ = across ? 1 : cfg.threads;
    lane_store_.assign(sizeof(Lane) * static_cast<std::size_t>(num_lanes_), 0);
    lanes_ = reinterpret_cast<Lane*>(lane_store_.data());
    const std::size_t px = static_cast<std::size_t>(cfg.max_width) * cfg.max_height;
    for (int i = 0; i < num_lanes_; ++i) {
      Lane* l = new (&lanes_[i]) Lane();
      ok = ok && l->prep.init(cfg.max_width, cfg.max_height, model);
      l->scratch.reserve(kMcpJoints, budget_ * trees_, budget_);
      l->depth.assign(px, 0.f);
      if (model.depth_repair.enabled)
        l->repair_rows.assign(kRepairScratchRows * static_cast<std::size_t>(cfg.max_width), 0.f);
    }
    if (!across) {
      finger_scratch_.resize(static_cast<std::size_t>(cfg.threads));
      finger_scratch_[0] = StageScratch();  // thread 0 uses the lane's scratch
      for (int t = 1; t < cfg.threads; ++t)
        finger_scratch_[t].reserve(3, budget_ * trees_, budget_);
      const std::size_t cap = static_cast<std::size_t>(model.mcp_s.max_points) * trees_;
      part_votes_.assign(static_cast<std::size_t>(parts_) * kMcpJoints * cap, Vote{});
      part_buffers_.resize(static_cast<std::size_t>(parts_) * kMcpJoints);
      for (std::size_t b = 0; b < part_buffers_.size(); ++b)
        part_buffers_[b] = VoteBuffer(part_votes_.data() + b * cap, static_cast<int>(cap));
    }
    if (cfg.stream) {
      mirror_.assign(px, 0.f);
      component_.assign(3 * px, 0);  // two sides' blob components, one exclusion mask
    }
    ok = ok && profiler_.init(cfg.profile_frames);
  }
  if (!ok) {
    destroy();
    return fail(Status::kBadModel, "cannot size the frame buffers for %dx%d with this model",
                cfg.max_width, cfg.max_height);
  }
  if (arena.overflowed()) {
    const std::size_t need = arena.used() + Arena::kAlign - 1;  // as bytes_needed()
    destroy();
    return fail(Status::kArenaTooSmall, "arena of %zu bytes is too small: %zu needed", arena_bytes,
                need);
  }
  if (!pool_.start(cfg.threads)) {
    destroy();
    return fail(Status::kBadArgument, "cannot start %d threads", cfg.threads);
  }
  m_ = &model;
  return Status::kOk;
}

Status Estimator::create(const Model& model, const EstimatorConfig& cfg, void* arena,
                         std::size_t arena_bytes) {
  if (!model.loaded()) {
    destroy();
    return fail(Status::kBadModel, "the model is not loaded%s%s", model.error()[0] ? ": " : "",
                model.error());
  }
  return create(model.view(), cfg, arena, arena_bytes);
}

std::size_t Estimator::bytes_needed(const Model& model, const EstimatorConfig& cfg) {
  return model.loaded() ? bytes_needed(model.view(), cfg) : 0;
}

Status Estimator::check_frame(const Intrinsics& K, const void* depth) const {
  if (m_ == nullptr) return Status::kNotCreated;
  if (depth == nullptr || !intrinsics_ok(K)) return Status::kBadFrame;
  if (K.width > cfg_.max_width || K.height > cfg_.max_height) return Status::kFrameTooLarge;
  return Status::kOk;
}

Status Estimator::load_lane(Lane& lane, const DepthView* fview, const std::uint16_t* u16,
                            float mm_per_unit, const Intrinsics& K, bool copy_float) {
  const Status s = check_frame(
      K, fview != nullptr ? static_cast<const void*>(fview->depth) : static_cast<const void*>(u16));
  if (s != Status::kOk) {
    if (s == Status::kNotCreated) return fail(s, "the estimator is not created");
    if (s == Status::kBadFrame)
      return fail(s, "bad frame: null depth or invalid intrinsics (%dx%d, fx %g, fy %g)", K.width,
                  K.height, static_cast<double>(K.fx), static_cast<double>(K.fy));
    return fail(s, "frame %dx%d is larger than the estimator's maximum %dx%d", K.width, K.height,
                cfg_.max_width, cfg_.max_height);
  }
  const std::size_t px = static_cast<std::size_t>(K.width) * K.height;
  if (u16 != nullptr) {
    if (!(std::isfinite(mm_per_unit) && mm_per_unit > 0.f))
      return fail(Status::kBadArgument, "mm_per_unit %g must be positive",
                  static_cast<double>(mm_per_unit));
    float* d = lane.depth.data();
    for (std::size_t i = 0; i < px; ++i) d[i] = static_cast<float>(u16[i]) * mm_per_unit;
    lane.view = DepthView{d, K};
  } else if (copy_float) {
    std::copy(fview->depth, fview->depth + px, lane.depth.begin());
    lane.view = DepthView{lane.depth.data(), K};
  } else {
    lane.view = DepthView{fview->depth, K};
  }
  // The repair (repair_lane, on the thread that runs the frame) works on the lane's copy: a
  // float frame is copied for it.
  lane.repair_pending = m_->depth_repair.enabled;
  if (lane.repair_pending && lane.view.depth != lane.depth.data()) {
    std::copy(lane.view.depth, lane.view.depth + px, lane.depth.begin());
    lane.view = DepthView{lane.depth.data(), K};
  }
  return Status::kOk;
}

float Estimator::repair_lane(Lane& lane) {
  if (!lane.repair_pending) return 0.f;
  const auto t0 = Clock::now();
  repair_depth(lane.depth.data(), lane.view.K.width, lane.view.K.height, lane.view.K.fx,
               m_->depth_repair, lane.repair_rows.data());
  lane.repair_pending = false;
  return micros_since(t0);
}

void Estimator::run_lane(Lane& lane, bool parallel, const TrackHint* hint, std::uint8_t* component,
                         const std::uint8_t* exclude) {
  Estimate& r = lane.result;
  r = Estimate{};
  r.tag = lane.tag;
  const auto t_all = Clock::now();
  const float repair_us = repair_lane(lane);  // (timed with the segmentation)
  const bool ok =
      lane.prep.run(lane.view, nullptr, hint != nullptr ? &hint->roi : nullptr, component, exclude);
  r.stage_us[kStageSegment] = lane.prep.segment_us() + repair_us;
  r.stage_us[kStageNormals] = lane.prep.normals_us();
  r.hand_points = lane.prep.num_points();
  if (!ok) {
    r.status = Status::kNoHand;
    r.total_us = micros_since(t_all);
    return;
  }
  detail::ChainWorkers workers{&pool_, finger_scratch_.data(), parts_, part_buffers_.data()};
  detail::WristHint wh;
  if (hint != nullptr) {
    wh.wrist = hint->wrist;
    wh.prior = &hint->prior;
    wh.wrist_sigma_mm = stream_cfg_.wrist_sigma_mm;
    wh.contest_margin = stream_cfg_.contest_margin;
    wh.wrist_damp = stream_cfg_.wrist_damp;
    wh.wrist_damp_mm = stream_cfg_.wrist_damp_mm;
    wh.finger_prior_mm = stream_cfg_.finger_prior_mm;
  }
  detail::PoseOutcome o;
  detail::estimate_prepared(*m_, lane.prep, lane.view, lane.scratch, parallel ? &workers : nullptr,
                            nullptr, hint != nullptr ? &wh : nullptr, r.stage_us.data(), &o);
  detail::copy_outcome(o, r);
  r.wrist_tracked = o.wrist_tracked;
  r.status = Status::kOk;
  r.hand_points = lane.prep.num_points();
  r.total_us = micros_since(t_all);
}

void Estimator::finish(Lane& lane, Estimate* out) {
  profiler_.record(lane.result.stage_us.data(), lane.result.total_us, seconds_now());
  if (out != nullptr) *out = lane.result;
  if (lane.result.status == Status::kNoHand)
    fail(Status::kNoHand, "no hand in the frame (%d hand points)", lane.result.hand_points);
}

Status Estimator::estimate(const DepthView& depth, Estimate* out) {
  if (out == nullptr) return fail(Status::kBadArgument, "null output");
  *out = Estimate{};
  if (in_flight_ > 0)
    return out->status = fail(Status::kBusy, "%d submitted frames are in flight", in_flight_);
  if (m_ == nullptr) return out->status = fail(Status::kNotCreated, "the estimator is not created");
  Lane& lane = lanes_[0];
  const Status s = load_lane(lane, &depth, nullptr, 0.f, depth.K, false);
  if (s != Status::kOk) return out->status = s;
  lane.tag = 0;
  run_lane(lane, cfg_.parallelism == Parallelism::kWithinFrame);
  finish(lane, out);
  return out->status;
}

Status Estimator::estimate(const std::uint16_t* depth, float mm_per_unit, const Intrinsics& K,
                           Estimate* out) {
  if (out == nullptr) return fail(Status::kBadArgument, "null output");
  *out = Estimate{};
  if (in_flight_ > 0)
    return out->status = fail(Status::kBusy, "%d submitted frames are in flight", in_flight_);
  if (m_ == nullptr) return out->status = fail(Status::kNotCreated, "the estimator is not created");
  Lane& lane = lanes_[0];
  const Status s = load_lane(lane, nullptr, depth, mm_per_unit, K, false);
  if (s != Status::kOk) return out->status = s;
  lane.tag = 0;
  run_lane(lane, cfg_.parallelism == Parallelism::kWithinFrame);
  finish(lane, out);
  return out->status;
}

Estimator::Lane* Estimator::claim() {
  for (;;) {
    Lane* best = nullptr;
    std::uint64_t best_seq = 0;
    for (int i = 0; i < num_lanes_; ++i) {
      Lane& l = lanes_[i];
      if (l.state.load(std::memory_order_acquire) != kQueued) continue;
      const std::uint64_t q = l.seq.load(std::memory_order_relaxed);
      if (best == nullptr || q < best_seq) {
        best = &l;
        best_seq = q;
      }
    }
    if (best == nullptr) return nullptr;
    int expect = kQueued;
    if (best->state.compare_exchange_strong(expect, kRunning, std::memory_order_acq_rel))
      return best;
    // Another thread took it first: look again.
  }
}

void Estimator::run_claimed(Lane& lane) {
  run_lane(lane, false);
  lane.state.store(kDone, std::memory_order_release);
  lane.state.notify_all();
}

void Estimator::drain_job(void* ctx) {
  Estimator& e = *static_cast<Estimator*>(ctx);
  while (Lane* l = e.claim()) e.run_claimed(*l);
}

// Starts an idle worker on the queue (post refuses busy ones; a busy worker looks at the queue
// again before its job ends, and collect() runs whatever is still queued).
void Estimator::kick() {
  for (int w = 1; w < pool_.size(); ++w)
    if (pool_.post(w, &Estimator::drain_job, this)) return;
}

void Estimator::queue(Lane& lane, std::uint64_t tag) {
  lane.tag = tag;
  lane.seq.store(next_seq_++, std::memory_order_relaxed);
  lane.state.store(kQueued, std::memory_order_release);
  ++in_flight_;
  if (cfg_.parallelism == Parallelism::kAcrossFrames) kick();
}

Status Estimator::submit(const DepthView& depth, std::uint64_t tag) {
  if (m_ == nullptr) return fail(Status::kNotCreated, "the estimator is not created");
  if (in_flight_ >= num_lanes_)
    return fail(Status::kBusy, "all %d slots are in flight: collect first", num_lanes_);
  Lane& lane = lanes_[(head_ + in_flight_) % num_lanes_];
  const Status s = load_lane(lane, &depth, nullptr, 0.f, depth.K, true);
  if (s != Status::kOk) return s;
  queue(lane, tag);
  return Status::kOk;
}

Status Estimator::submit(const std::uint16_t* depth, float mm_per_unit, const Intrinsics& K,
                         std::uint64_t tag) {
  if (m_ == nullptr) return fail(Status::kNotCreated, "the estimator is not created");
  if (in_flight_ >= num_lanes_)
    return fail(Status::kBusy, "all %d slots are in flight: collect first", num_lanes_);
  Lane& lane = lanes_[(head_ + in_flight_) % num_lanes_];
  const Status s = load_lane(lane, nullptr, depth, mm_per_unit, K, true);
  if (s != Status::kOk) return s;
  queue(lane, tag);
  return Status::kOk;
}

Status Estimator::collect(Estimate* out) {
  if (out == nullptr) return fail(Status::kBadArgument, "null output");
  *out = Estimate{};
  if (m_ == nullptr) return out->status = fail(Status::kNotCreated, "the estimator is not created");
  if (in_flight_ == 0)
    return out->status = fail(Status::kNothingPending, "no submitted frame to collect");
  Lane& lane = lanes_[head_];
  if (cfg_.parallelism == Parallelism::kWithinFrame) {
    // kWithinFrame: the one lane runs here, its work spread over the pool.
    run_lane(lane, true);
  } else {
    // Run queued frames (the oldest first) while the oldest frame is not done; then sleep on
    // its state until the worker running it is done.
    for (;;) {
      const int st = lane.state.load(std::memory_order_acquire);
      if (st == kDone) break;
      if (Lane* l = claim()) {
        run_claimed(*l);
        continue;
      }
      lane.state.wait(st, std::memory_order_acquire);
    }
  }
  lane.state.store(kFree, std::memory_order_relaxed);
  head_ = (head_ + 1) % num_lanes_;
  --in_flight_;
  finish(lane, out);
  return out->status;
}

// ---- streams ----------------------------------------------------------------------------------

Status Estimator::set_stream(const StreamConfig& sc) {
  const char* why = sc.check();
  if (why[0] != '\0') return fail(Status::kBadArgument, "stream configuration: %s", why);
  stream_cfg_ = sc;
  reset_stream();
  return Status::kOk;
}

void Estimator::reset_stream() {
  for (Track& t : tracks_) t = Track{};
  next_track_id_ = 1;
  stream_w_ = stream_h_ = 0;
  last_ts_ = 0;
  have_ts_ = false;
}

Status Estimator::check_track(StreamEstimate* out) {
  if (out == nullptr) return fail(Status::kBadArgument, "null output");
  *out = StreamEstimate{};
  if (m_ == nullptr) return fail(Status::kNotCreated, "the estimator is not created");
  if (!cfg_.stream)
    return fail(Status::kBadArgument,
                "the estimator was created without stream buffers (EstimatorConfig::stream)");
  if (in_flight_ > 0) return fail(Status::kBusy, "%d submitted frames are in flight", in_flight_);
  return Status::kOk;
}

// The frame is copied only when a second hand is searched (the first one's pixels are cleared
// from the copy); 16-bit frames are converted into the lane's buffer anyway.
Status Estimator::track(const DepthView& depth, std::int64_t timestamp_us, StreamEstimate* out) {
  Status s = check_track(out);
  if (s == Status::kOk)
    s = load_lane(lanes_[0], &depth, nullptr, 0.f, depth.K, stream_cfg_.hands > 1);
  return s == Status::kOk ? track_lane(lanes_[0], timestamp_us, out) : s;
}

Status Estimator::track(const std::uint16_t* depth, float mm_per_unit, const Intrinsics& K,
                        std::int64_t timestamp_us, StreamEstimate* out) {
  Status s = check_track(out);
  if (s == Status::kOk) s = load_lane(lanes_[0], nullptr, depth, mm_per_unit, K, true);
  return s == Status::kOk ? track_lane(lanes_[0], timestamp_us, out) : s;
}

namespace {

// The region a track searches first: the last hand's box grown by half its size (at least
// 24 px) each way, and depths from 200 mm before its nearest point to 400 mm behind it.
SegmentRoi roi_around(const SegmentResult& seg, int w, int h) {
  SegmentRoi r;
  const int bw = seg.u_max - seg.u_min + 1, bh = seg.v_max - seg.v_min + 1;
  const int gu = std::max(24, bw / 2), gv = std::max(24, bh / 2);
  r.u_min = std::max(0, seg.u_min - gu);
  r.u_max = std::min(w - 1, seg.u_max + gu);
  r.v_min = std::max(0, seg.v_min - gv);
  r.v_max = std::min(h - 1, seg.v_max + gv);
  r.z_min = seg.near_depth - 200.f;
  r.z_max = seg.near_depth + 400.f;
  return r;
}

SegmentRoi mirror_roi(const SegmentRoi& r, int w) {
  SegmentRoi m = r;
  m.u_min = w - 1 - r.u_max;
  m.u_max = w - 1 - r.u_min;
  return m;
}

SegmentResult mirror_segment(const SegmentResult& s, int w) {
  SegmentResult m = s;
  m.u_min = w - 1 - s.u_max;
  m.u_max = w - 1 - s.u_min;
  m.centroid = mirror_point(s.centroid);
  m.axis = mirror_point(s.axis);
  return m;
}

// The bones of a skeleton (and its forearm, forearm_mm from the wrist away from the middle MCP)
// as segments; returns how many.
int skeleton_segments(const Joints& j, float forearm_mm, Eigen::Vector3f* a, Eigen::Vector3f* b) {
  int n = 0;
  for (int k = 1; k < kNumJoints; ++k) {
    a[n] = j[static_cast<std::size_t>(kJointParent[static_cast<std::size_t>(k)])];
    b[n++] = j[static_cast<std::size_t>(k)];
  }
  const Eigen::Vector3f arm = j[kWrist] - j[kMiddleMcp];
  if (arm.norm() > 1.f && forearm_mm > 0.f) {
    a[n] = j[kWrist];
    b[n++] = j[kWrist] + arm.normalized() * forearm_mm;
  }
  return n;
}

float distance2_to(const Eigen::Vector3f& p, const Eigen::Vector3f* a, const Eigen::Vector3f* b,
                   int n) {
  float best = std::numeric_limits<float>::infinity();
  for (int k = 0; k < n; ++k) {
    const Eigen::Vector3f ab = b[k] - a[k];
    const float l2 = ab.squaredNorm();
    const float t = l2 > 0.f ? std::clamp((p - a[k]).dot(ab) / l2, 0.f, 1.f) : 0.f;
    best = std::min(best, (p - (a[k] + t * ab)).squaredNorm());
  }
  return best;
}

// Whether point c lies within arm_remnant_mm of the forearm line (1.5 forearm_mm from the
// wrist, away from the middle MCP) of one of the hands found so far.
bool on_forearm(const Eigen::Vector3f& c, const StreamHand* found, int n_found,
                const StreamConfig& sc) {
  for (int k = 0; k < n_found; ++k) {
    const Joints& o = found[k].joints_raw;
    const Eigen::Vector3f dir = o[kWrist] - o[kMiddleMcp];
    if (!(dir.norm() > 1.f)) continue;
    const Eigen::Vector3f a = o[kWrist], b = o[kWrist] + dir.normalized() * 1.5f * sc.forearm_mm;
    if (distance2_to(c, &a, &b, 1) < sc.arm_remnant_mm * sc.arm_remnant_mm) return true;
  }
  return false;
}

// The mean of the wrist and the five MCPs.
Eigen::Vector3f palm_centre(const Joints& j) {
  Eigen::Vector3f c = j[kWrist];
  for (int f = 0; f < kNumFingers; ++f) c += j[static_cast<std::size_t>(finger_joint(f, 0))];
  return c / 6.f;
}

}  // namespace

void Estimator::exclusion_mask(const DepthView& view, const Track& other, const Track* self,
                               bool mirrored_view, std::uint8_t* out) const {
  const int w = view.width(), h = view.height();
  std::fill(out, out + static_cast<std::size_t>(w) * h, std::uint8_t{0});
  Joints jo = other.raw, js = self != nullptr ? self->raw : zeroed_joints();
  if (mirrored_view) {
    for (auto& p : jo) p = mirror_point(p);
    for (auto& p : js) p = mirror_point(p);
  }
  Eigen::Vector3f ao[kNumJoints], bo[kNumJoints], as[kNumJoints], bs[kNumJoints];
  const int no = skeleton_segments(jo, stream_cfg_.forearm_mm, ao, bo);
  const int ns = self != nullptr ? skeleton_segments(js, stream_cfg_.forearm_mm, as, bs) : 0;
  const SegmentRoi r = mirrored_view ? mirror_roi(other.roi, w) : other.roi;
  const float r2 = stream_cfg_.hand_radius_mm * stream_cfg_.hand_radius_mm;
  for (int v = std::max(0, r.v_min); v <= std::min(h - 1, r.v_max); ++v)
    for (int u = std::max(0, r.u_min); u <= std::min(w - 1, r.u_max); ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * w + u;
      const float z = view.depth[i];
      if (!(z > 0.f)) continue;
      const Eigen::Vector3f p = view.K.backproject(static_cast<float>(u), static_cast<float>(v), z);
      const float d_other = distance2_to(p, ao, bo, no);
      if (!(d_other < r2)) continue;
      if (ns > 0 && distance2_to(p, as, bs, ns) <= d_other) continue;
      out[i] = 1;
    }
}

Status Estimator::track_lane(Lane& lane, std::int64_t timestamp_us, StreamEstimate* out) {
  const StreamConfig& sc = stream_cfg_;
  const Intrinsics K = lane.view.K;
  const int w = K.width, h = K.height;
  if (stream_w_ != 0 && (w != stream_w_ || h != stream_h_))
    return fail(Status::kBadFrame,
                "the frame size changed mid-stream from %dx%d to %dx%d (reset_stream() starts a "
                "new stream)",
                stream_w_, stream_h_, w, h);
  stream_w_ = w;
  stream_h_ = h;
  const auto t_all = Clock::now();
  // Once, before a left hand's mirroring (timed with the segmentation).
  out->stage_us[kStageSegment] += repair_lane(lane);
  float dt = 1.f / 30.f;
  if (have_ts_ && timestamp_us > last_ts_)
    dt = static_cast<float>(static_cast<double>(timestamp_us - last_ts_) * 1e-6);
  const bool gap = dt > sc.max_gap_s && sc.max_gap_s > 0.f;
  last_ts_ = timestamp_us;
  have_ts_ = true;
  out->timestamp_us = timestamp_us;

  const std::size_t px = static_cast<std::size_t>(w) * h;
  const DepthView orig{lane.view.depth, K};
  // With two hands the frame is the lane's copy, and a found hand's pixels are cleared from it.
  float* frame = orig.depth == lane.depth.data() ? lane.depth.data() : nullptr;
  const DepthView mirr{mirror_.data(), mirrored(K)};
  bool mirror_ready = false;
  const bool parallel = cfg_.parallelism == Parallelism::kWithinFrame;

  // Active tracks first (each one's blob before a fresh search can take it), by id; then the
  // free slots.
  int order[kMaxHands];
  int n_order = 0;
  for (int pass = 0; pass < 2; ++pass)
    for (int k = 0; k < kMaxHands; ++k) {
      const bool act = tracks_[static_cast<std::size_t>(k)].active;
      if ((pass == 0) == act) order[n_order++] = k;
    }
  if (n_order == 2 && tracks_[static_cast<std::size_t>(order[0])].active &&
      tracks_[static_cast<std::size_t>(order[1])].active &&
      tracks_[static_cast<std::size_t>(order[1])].id <
          tracks_[static_cast<std::size_t>(order[0])].id)
    std::swap(order[0], order[1]);

  StreamHand found[kMaxHands];
  int n_found = 0;
  int searched = 0;
  for (int oi = 0; oi < n_order && searched < sc.hands; ++oi) {
    Track& T = tracks_[static_cast<std::size_t>(order[oi])];
    ++searched;
    if (gap) {
      for (auto& f : T.filter) f.reset();
      T.motion.reset();
    }
    const bool seeded = sc.track && T.active;
    HandSide sides[2];
    int n_sides = 0;
    if (sc.hand != HandSide::kAuto) {
      sides[n_sides++] = sc.hand;
    } else if (sc.track && T.active && T.frames >= sc.side_frames &&
               !(sc.side_check > 0 && T.since_side_check >= sc.side_check)) {
      sides[n_sides++] = T.side;
    } else {
      sides[n_sides++] = HandSide::kRight;
      sides[n_sides++] = HandSide::kLeft;
    }
    Estimate res[2];
    SegmentResult seg[2];
    for (int si = 0; si < n_sides; ++si) {
      const bool left = sides[si] == HandSide::kLeft;
      if (left && !mirror_ready) {
        mirror_depth(orig.depth, w, h, mirror_.data());
        mirror_ready = true;
      }
      lane.view = left ? mirr : orig;
      // The blob's component: what a second hand's search must clear.
      std::uint8_t* comp =
          sc.hands > 1 ? component_.data() + static_cast<std::size_t>(si) * px : nullptr;
      TrackHint hint;
      if (seeded) {
        hint.roi = left ? mirror_roi(T.roi, w) : T.roi;
        hint.wrist = left ? mirror_point(T.raw[kWrist]) : T.raw[kWrist];
        for (int j = 0; j < kNumJoints; ++j)
          hint.prior[static_cast<std::size_t>(j)] =
              left ? mirror_point(T.raw[static_cast<std::size_t>(j)])
                   : T.raw[static_cast<std::size_t>(j)];
      }
      // Another track still to come this frame: its hand's pixels (nearer its last skeleton
      // than this track's) are not this one's to take.
      std::uint8_t* excl = nullptr;
      for (int oj = oi + 1; oj < n_order && sc.track; ++oj) {
        const Track& O = tracks_[static_cast<std::size_t>(order[oj])];
        if (!O.active) continue;
        excl = component_.data() + 2 * px;
        exclusion_mask(left ? mirr : orig, O, seeded ? &T : nullptr, left, excl);
        break;  // kMaxHands = 2: at most one other
      }
      run_lane(lane, parallel, seeded ? &hint : nullptr, comp, excl);
      ++out->pose_runs;
      if (seeded && lane.result.status != Status::kOk) {
        // Not where it was: search the whole frame (re-detection).
        for (int k = 0; k < kNumStages; ++k) out->stage_us[k] += lane.result.stage_us[k];
        run_lane(lane, parallel, nullptr, comp, excl);
        ++out->pose_runs;
      }
      res[si] = lane.result;
      seg[si] = left ? mirror_segment(lane.prep.segment(), w) : lane.prep.segment();
      for (int k = 0; k < kNumStages; ++k) out->stage_us[k] += lane.result.stage_us[k];
    }
    int pick = 0;
    if (n_sides == 2) {
      const bool ok0 = res[0].status == Status::kOk, ok1 = res[1].status == Status::kOk;
      const float c0 = ok0 ? mean_confidence(res[0].confidence) : 0.f;
      const float c1 = ok1 ? mean_confidence(res[1].confidence) : 0.f;
      bool against = false;
      if (ok0 && ok1) {
        // Evidence for left: the confidence gap, bounded per frame; the track's sum, bounded.
        const float e = std::clamp(20.f * (c1 - c0), -2.f, 2.f);
        against = T.active && e * T.left_logodds < 0.f;
        T.left_logodds = std::clamp((T.active ? T.left_logodds : 0.f) + e, -8.f, 8.f);
      } else if (ok1 != ok0) {
        T.left_logodds =
            std::clamp((T.active ? T.left_logodds : 0.f) + (ok1 ? 2.f : -2.f), -8.f, 8.f);
      }
      pick = T.left_logodds > 0.f ? 1 : 0;
      if (!(ok0 && ok1)) pick = ok1 ? 1 : 0;
      // Evidence against the track's side: both sides again on the next frame, until it stops
      // (a side read wrong at the start turned only after some 60 frames of checks 15 apart).
      T.since_side_check = against ? sc.side_check : 0;
    } else {
      ++T.since_side_check;
      if (sc.hand != HandSide::kAuto) T.left_logodds = sc.hand == HandSide::kLeft ? 8.f : -8.f;
    }
    const Estimate& e = res[pick];
    const HandSide side = sides[pick];
    // Joints back in the original camera frame.
    Joints raw = e.joints;
    if (side == HandSide::kLeft)
      for (auto& p : raw) p = mirror_point(p);
    // Lost: no hand, too little confidence, or a palm on the forearm of a hand found before it
    // on this frame (that arm's remnant, not a hand).
    const bool found_hand =
        e.status == Status::kOk && mean_confidence(e.confidence) >= sc.lost_below;
    if (!found_hand || on_forearm(palm_centre(raw), found, n_found, sc)) {
      if (T.active) out->lost_ids[out->num_lost++] = T.id;
      T = Track{};
      continue;
    }
    if (oi + 1 < n_order && searched < sc.hands && frame != nullptr) {
      // Another hand is still to be searched: this hand's pixels leave the frame. Not its whole
      // blob, which may hold the other hand too (crossed forearms): the pixels of the blob
      // within hand_radius_mm of its skeleton or of its forearm (from the wrist away from the
      // middle MCP).
      const std::uint8_t* comp = component_.data() + static_cast<std::size_t>(pick) * px;
      Eigen::Vector3f a[kNumJoints], b[kNumJoints];
      const int segs = skeleton_segments(raw, sc.forearm_mm, a, b);
      const float r2 = sc.hand_radius_mm * sc.hand_radius_mm;
      // And everything of the blob near the palm (a finger estimated off its pixels leaves
      // them near the palm, where no other hand's forearm crosses).
      const Eigen::Vector3f palm_c = palm_centre(raw);
      const float rp2 = sc.palm_radius_mm * sc.palm_radius_mm;
      for (int v = 0; v < h; ++v)
        for (int u = 0; u < w; ++u) {
          const int cu = side == HandSide::kLeft ? w - 1 - u : u;
          const std::size_t i = static_cast<std::size_t>(v) * w + u;
          if (!comp[static_cast<std::size_t>(v) * w + cu]) continue;
          const Eigen::Vector3f p =
              K.backproject(static_cast<float>(u), static_cast<float>(v), frame[i]);
          if ((p - palm_c).squaredNorm() < rp2 || distance2_to(p, a, b, segs) < r2) frame[i] = 0.f;
        }
      mirror_ready = false;
    }
    if (!T.active) {
      const float lo = T.left_logodds;
      T = Track{};
      T.active = true;
      T.id = next_track_id_++;
      T.left_logodds = lo;
    }
    T.side = side;
    int reest = 0;
    bool held = false;
    // The tracker's frame check: a pose whose joints moved on average more than hold_mm plus
    // hold_step_factor times the track's usual step (the running mean of its accepted frames'
    // mean joint step) is an outlier of this frame (a finger or the whole hand read another
    // way), and the last frame's pose is held in its place, for at most max_holds frames in a
    // row; then the new pose is taken (the hand did move that far).
    if (sc.track && T.frames > 0 && seeded && sc.hold_mm > 0.f) {
      float step = 0.f;
      for (int j = 0; j < kNumJoints; ++j)
        step += (raw[static_cast<std::size_t>(j)] - T.raw[static_cast<std::size_t>(j)]).norm();
      step /= static_cast<float>(kNumJoints);
      if (T.hand_hold.hold(step, sc.hold_mm, sc, T.frames == 1)) {
        raw = T.raw;
        held = true;
      }
    }
    // The same for each finger on its own: its PIP, DIP and TIP moved on average more than
    // finger_hold_mm (+ hold_step_factor x the finger's usual step) about its MCP keep their
    // last offsets from the MCP, for at most max_holds frames in a row.
    int fingers_held = 0;
    if (sc.track && T.frames > 0 && seeded && !held && sc.finger_hold_mm > 0.f) {
      for (int k = 0; k < kNumFingers; ++k) {
        const std::size_t m = static_cast<std::size_t>(finger_joint(k, 0));
        float st = 0.f;
        for (std::size_t q = 1; q < 4; ++q)
          st += ((raw[m + q] - raw[m]) - (T.raw[m + q] - T.raw[m])).norm();
        st /= 3.f;
        if (T.finger_hold[static_cast<std::size_t>(k)].hold(st, sc.finger_hold_mm, sc,
                                                            T.frames == 1)) {
          for (std::size_t q = 1; q < 4; ++q) raw[m + q] = raw[m] + (T.raw[m + q] - T.raw[m]);
          ++fingers_held;
        }
      }
    }
    // The tracker's plausibility check: a joint faster than max_speed, or a finger bone far
    // from the stream's length, takes the last frame's bone from its (new) parent, for at most
    // max_reestimates frames in a row (unbounded, a stale bone length or a wrong pose taken
    // once locked a joint onto its old bone for the rest of the stream).
    if (sc.track && T.frames > 0 && seeded && !held) {
      const float reach = sc.max_speed_mm_s * dt + sc.jump_slack_mm;
      const bool bones = T.bones.ready(sc.bone_frames);
      for (int j = 1; j < kNumJoints; ++j) {
        const int parent = kJointParent[static_cast<std::size_t>(j)];
        const Eigen::Vector3f carry =
            raw[static_cast<std::size_t>(parent)] +
            (T.raw[static_cast<std::size_t>(j)] - T.raw[static_cast<std::size_t>(parent)]);
        bool bad =
            (raw[static_cast<std::size_t>(j)] - T.raw[static_cast<std::size_t>(j)]).norm() > reach;
        if (!bad && bones && beyond_palm(j)) {
          const float L = T.bones.length[static_cast<std::size_t>(j)];
          const float l = bone_length(raw, j);
          bad = L > 0.f && (l < sc.bone_min * L || l > sc.bone_max * L);
        }
        std::uint8_t& run = T.reestimated[static_cast<std::size_t>(j)];
        if (bad && run < sc.max_reestimates) {
          raw[static_cast<std::size_t>(j)] = carry;
          ++reest;
          ++run;
        } else {
          run = 0;
        }
      }
    }
    if (reest == 0 && !held && fingers_held == 0) T.bones.update(raw, sc.bone_window);
    T.raw = raw;
    Joints filt = raw;
    if (sc.filter == SmoothFilter::kOneEuro && sc.palm_window_s > 0.f) {
      // Every cutoff on the palm's speed over its window; the fingers' plus a share of their
      // own speed about the palm (MotionHistory).
      T.motion.push(raw, dt);
      const float palm = T.motion.palm_speed(sc.palm_window_s, sc.palm_windows);
      for (int j = 0; j < kNumJoints; ++j) {
        const float v =
            beyond_palm(j) ? palm + sc.finger_speed_share *
                                        T.motion.joint_speed(j, sc.joint_window_s, sc.joint_windows)
                           : palm;
        filt[static_cast<std::size_t>(j)] = T.filter[static_cast<std::size_t>(j)].filter(
            raw[static_cast<std::size_t>(j)], dt, sc.euro, v, 0.f);
      }
    } else if (sc.filter == SmoothFilter::kOneEuro) {
      // palm_window_s 0: the palm (wrist and MCPs) first, on their own speeds; then the fingers,
      // their cutoff partly on the palm's mean speed.
      float palm_speed = 0.f;
      for (int j = 0; j < kNumJoints; ++j) {
        if (beyond_palm(j)) continue;
        auto& f = T.filter[static_cast<std::size_t>(j)];
        filt[static_cast<std::size_t>(j)] = f.filter(raw[static_cast<std::size_t>(j)], dt, sc.euro);
        palm_speed += f.speed() / 6.f;
      }
      for (int j = 1; j < kNumJoints; ++j) {
        if (!beyond_palm(j)) continue;
        filt[static_cast<std::size_t>(j)] = T.filter[static_cast<std::size_t>(j)].filter(
            raw[static_cast<std::size_t>(j)], dt, sc.euro, palm_speed, sc.finger_speed_share);
      }
    }
    if (T.bones.ready(sc.bone_frames)) regularise_bones(T.bones, sc.bone_weight, &filt);
    T.roi = roi_around(seg[pick], w, h);
    ++T.frames;

    StreamHand& H = found[n_found++];
    H = StreamHand{};
    H.found = true;
    H.track_id = T.id;
    H.tracked = seeded;
    H.side = side;
    const float pl = 1.f / (1.f + std::exp(-T.left_logodds));
    H.side_p = side == HandSide::kLeft ? pl : 1.f - pl;
    H.joints = filt;
    H.joints_raw = raw;
    H.confidence = e.confidence;
    H.reestimated = reest;
    H.held = held;
    H.fingers_held = fingers_held;
    H.sides_run = n_sides;
    H.wrist_chains = e.wrist_chains;
    H.wrist_tracked = e.wrist_tracked;
    H.gesture = e.gesture;
    H.gesture_p = e.gesture_p;
    H.hand_points = e.hand_points;
  }
  // Slots beyond config.hands (after a reconfiguration) are dropped.
  for (int oi = searched; oi < n_order; ++oi)
    tracks_[static_cast<std::size_t>(order[oi])] = Track{};
  if (n_found == 2 && found[1].track_id < found[0].track_id) std::swap(found[0], found[1]);
  out->num_hands = n_found;
  for (int k = 0; k < n_found; ++k) out->hand[static_cast<std::size_t>(k)] = found[k];
  out->total_us = micros_since(t_all);
  profiler_.record(out->stage_us.data(), out->total_us, seconds_now());
  if (n_found == 0) {
    fail(Status::kNoHand, "no hand in the frame");
    return Status::kNoHand;
  }
  return Status::kOk;
}

}  // namespace palmtree
