#include <palmtree/estimator.h>

#include <palmtree/flat_forest.h>
#include <palmtree/model.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <new>

namespace palmtree {

namespace {

using Clock = std::chrono::steady_clock;
float micros_since(Clock::time_point t0) {
  return std::chrono::duration<float, std::micro>(Clock::now() - t0).count();
}
double seconds_now() {
  return std::chrono::duration<double>(Clock::now().time_since_epoch()).count();
}

constexpr int kMcpJoints = 5;

bool intrinsics_ok(const Intrinsics& K) {
  return std::isfinite(K.fx) && std::isfinite(K.fy) && std::isfinite(K.cx) && std::isfinite(K.cy) &&
         K.fx > 0.f && K.fy > 0.f && K.width > 0 && K.height > 0;
}

// Runs f(task, thread) for every task on the pool (a captureless trampoline: no allocation).
template <class F>
void for_each_task(ThreadPool& pool, int count, F& f) {
  pool.parallel_for(
      count, [](void* c, int task, int thread) { (*static_cast<F*>(c))(task, thread); }, &f);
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
  Buffer<float> depth;  // submit's copy / 16-bit conversion (max_w x max_h)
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
  profiler_ = Profiler();
  m_ = nullptr;
  head_ = in_flight_ = 0;
  next_seq_ = 0;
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
    num_lanes_ = across ? (cfg.slots > 0 ? cfg.slots : cfg.threads) : 1;
    parts_ = across ? 1 : cfg.threads;
    lane_store_.assign(sizeof(Lane) * static_cast<std::size_t>(num_lanes_), 0);
    lanes_ = reinterpret_cast<Lane*>(lane_store_.data());
    const std::size_t px = static_cast<std::size_t>(cfg.max_width) * cfg.max_height;
    for (int i = 0; i < num_lanes_; ++i) {
      Lane* l = new (&lanes_[i]) Lane();
      ok = ok && l->prep.init(cfg.max_width, cfg.max_height, model);
      l->scratch.reserve(kMcpJoints, budget_ * trees_, budget_);
      l->depth.assign(px, 0.f);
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
  return Status::kOk;
}

void Estimator::run_mcp(Lane& lane, const FeatureContext& ctx, const HandPoint* pts, int n,
                        const Eigen::Vector3f& wrist, bool parallel, JointEstimate* out) {
  const PoseModelView& m = *m_;
  const StageForest& f = m.mcp;
  StageScratch& sc = lane.scratch;
  if (!parallel || parts_ <= 1) {
    run_mcp_stage(f, ctx, pts, n, wrist, m.mcp_s, sc, out);
    return;
  }
  // The same selection as run_mcp_stage, then the selected points in parts_ contiguous ranges,
  // each voting into its own buffers; concatenated in part order the votes are exactly the
  // serial stage's (point order, then tree order), so the mean shifts see the same input.
  const int budget = std::min<int>(m.mcp_s.max_points, static_cast<int>(sc.indices.size()));
  const int sel = select_points(pts, n, PointFilter::kInterior, wrist,
                                m.mcp_s.radius_mm * ctx.scale, budget, sc.indices.data());
  const int* idx = sc.indices.data();
  const int parts = parts_;
  auto vote_part = [&](int part, int) {
    VoteBuffer* b = &part_buffers_[static_cast<std::size_t>(part) * kMcpJoints];
    for (int k = 0; k < kMcpJoints; ++k) b[k].clear();
    const int lo = static_cast<int>(static_cast<long long>(sel) * part / parts);
    const int hi = static_cast<int>(static_cast<long long>(sel) * (part + 1) / parts);
    // Each part fills its own range [lo, hi) of the scratch point and frame arrays.
    Eigen::Vector3f* pp = sc.p.data() + lo;
    Eigen::Matrix3f* RR = sc.R.data() + lo;
    const int k = mcp_frames(pts, idx, lo, hi, wrist, pp, RR);
    scale_points(pp, k, ctx.scale);
    cast_votes(f, ctx, pp, RR, 1, k, b);
  };
  for_each_task(pool_, parts, vote_part);
  for (int k = 0; k < kMcpJoints; ++k) {
    VoteBuffer& dst = sc.buffers[k];
    dst.clear();
    for (int p = 0; p < parts; ++p) {
      const VoteBuffer& src = part_buffers_[static_cast<std::size_t>(p) * kMcpJoints + k];
      const int room = std::min(src.count, dst.capacity - dst.count);
      std::copy(src.data, src.data + room, dst.data + dst.count);
      dst.count += room;
      dst.dropped += src.dropped + (src.count - room);
    }
  }
  unscale_votes(sc.buffers.data(), kMcpJoints, ctx.scale);
  auto shift_joint = [&](int k, int) {
    MeanShiftParams mp;
    mp.bandwidth = m.mcp_s.bandwidth_mm * ctx.scale;
    mp.tolerance *= ctx.scale;
    const VoteBuffer& b = sc.buffers[k];
    const MeanShiftResult r = mean_shift(b.data, b.count, mp);
    out[k].pos = r.mode;
    out[k].confidence = r.confidence();
    out[k].valid = r.valid;
  };
  for_each_task(pool_, kMcpJoints, shift_joint);
}

void Estimator::run_chain(Lane& lane, const FeatureContext& ctx0, const HandPoint* pts, int n,
                          JointEstimate wrist, bool parallel, Joints& joints,
                          std::array<float, kNumJoints>& confidence, float* stage_us,
                          FingerTally* tally, GestureEstimate* gesture) {
  const PoseModelView& m = *m_;
  joints[kWrist] = wrist.pos;
  confidence[kWrist] = wrist.valid ? wrist.confidence : 0.f;

  auto t0 = Clock::now();
  JointEstimate mcp[kMcpJoints];
  run_mcp(lane, ctx0, pts, n, wrist.pos, parallel, mcp);
  stage_us[kStageMcp] += micros_since(t0);

  t0 = Clock::now();
  PalmPose palm = fit_palm(m, wrist.pos, mcp);
  const FeatureContext hctx = palm_context(m, ctx0, palm);
  const FeatureContext& ctx = hctx;
  if (m.has_refine() && parallel && pool_.size() > 1) {
    // The six refinement forests are independent given the palm: one task each, as the fingers.
    JointEstimate refined[6];
    auto refine = [&](int j, int thread) {
      StageScratch& sc = thread == 0 ? lane.scratch : finger_scratch_[thread];
      refine_palm_joint(m, ctx, pts, n, palm, j, sc, &refined[j]);
    };
    for_each_task(pool_, 6, refine);
    palm = refit_palm(m, refined, wrist, mcp);
    joints[kWrist] = wrist.pos;
    confidence[kWrist] = wrist.valid ? wrist.confidence : 0.f;
  } else if (m.has_refine()) {
    palm = refine_palm(m, ctx, pts, n, palm, lane.scratch, wrist, mcp);
    joints[kWrist] = wrist.pos;
    confidence[kWrist] = wrist.valid ? wrist.confidence : 0.f;
  }
  for (int k = 0; k < kNumFingers; ++k) {
    joints[finger_joint(k, 0)] = palm.mcp[k];
    confidence[finger_joint(k, 0)] = mcp[k].valid ? mcp[k].confidence : 0.f;
  }
  // The gesture (its time in the palm stage's) and, with FingerMode::kClassify, its template.
  *gesture = classify_gesture(m, palm_context(m, ctx0, palm), pts, n, palm, lane.scratch);
  stage_us[kStagePalm] += micros_since(t0);

  if (m.finger_mode == FingerMode::kClassify) {
    t0 = Clock::now();
    template_fingers(m, palm, *gesture, joints, confidence.data());
    stage_us[kStagePip] += micros_since(t0);
  } else if (!parallel || pool_.size() <= 1) {
    run_finger_stages(m, ctx, pts, n, palm, lane.scratch, joints, confidence.data(),
                      &stage_us[kStagePip], tally);
  } else {
    // Fingers are independent given the palm: one task per finger, each thread with its own
    // scratch (no state carries between stages), each finger writing only its own joints.
    t0 = Clock::now();
    float finger_us[kNumFingers][3] = {};
    FingerAlternative alt[kNumFingers];
    auto finger = [&](int k, int thread) {
      StageScratch& sc = thread == 0 ? lane.scratch : finger_scratch_[thread];
      run_finger(m, ctx, pts, n, palm, k, sc, joints, confidence.data(), finger_us[k], nullptr,
                 &alt[k]);
    };
    for_each_task(pool_, kNumFingers, finger);
    float resolve_us[3] = {0, 0, 0};
    resolve_fingers(m, ctx, pts, n, palm, alt, lane.scratch, joints, confidence.data(), resolve_us,
                    tally);
    // The stages overlap in time: the phase's wall time is split over pip, dip and tip in
    // proportion to their summed per-finger times.
    const float wall = micros_since(t0);
    float sum[3] = {resolve_us[0], resolve_us[1], resolve_us[2]};
    for (int k = 0; k < kNumFingers; ++k)
      for (int l = 0; l < 3; ++l) sum[l] += finger_us[k][l];
    const float all = sum[0] + sum[1] + sum[2];
    for (int l = 0; l < 3; ++l) stage_us[kStagePip + l] += all > 0.f ? wall * sum[l] / all : 0.f;
  }
  fuse_gesture(m, palm, joints, *gesture);
}

void Estimator::run_lane(Lane& lane, bool parallel) {
  Estimate& r = lane.result;
  r = Estimate{};
  r.tag = lane.tag;
  const auto t_all = Clock::now();
  const bool ok = lane.prep.run(lane.view);
  r.stage_us[kStageSegment] = lane.prep.segment_us();
  r.stage_us[kStageNormals] = lane.prep.normals_us();
  r.hand_points = lane.prep.num_points();
  if (!ok) {
    r.status = Status::kNoHand;
    r.total_us = micros_since(t_all);
    return;
  }
  const PoseModelView& m = *m_;
  FeatureContext ctx = lane.prep.context(lane.view);
  const HandPoint* pts = lane.prep.points();
  const int n = lane.prep.num_points();

  auto t0 = Clock::now();
  ctx.scale = hand_scale(m, ctx, pts, n, lane.scratch);
  r.hand_scale = ctx.scale;
  JointEstimate wrist, alt;
  run_wrist_stage(m.wrist, ctx, pts, n, m.wrist_s, lane.scratch, &wrist);
  if (!wrist.valid) {
    wrist.pos = lane.prep.segment().found ? lane.prep.segment().centroid : pts[0].p;
  } else if (m.wrist_retry.enabled) {
    alt =
        alternative_wrist(lane.scratch.buffers[0], wrist.pos, m.wrist_s, m.wrist_retry.separation);
  }
  r.stage_us[kStageWrist] = micros_since(t0);

  FingerTally tally;
  GestureEstimate gesture;
  run_chain(lane, ctx, pts, n, wrist, parallel, r.joints, r.confidence, r.stage_us.data(), &tally,
            &gesture);
  r.wrist_chains = 1;
  if (alt.valid && m.wrist_retry.wants(mean_confidence(r.confidence))) {
    Joints joints = zeroed_joints();
    std::array<float, kNumJoints> confidence{};
    FingerTally second;
    GestureEstimate second_gesture;
    run_chain(lane, ctx, pts, n, alt, parallel, joints, confidence, r.stage_us.data(), &second,
              &second_gesture);
    r.wrist_chains = 2;
    if (m.wrist_retry.prefers(mean_confidence(r.confidence), mean_confidence(confidence))) {
      r.joints = joints;
      r.confidence = confidence;
      tally = second;
      gesture = second_gesture;
      r.wrist_alternative = true;
    }
  }
  r.finger_moves = tally.moved;
  r.finger_switches = tally.switched;
  r.gesture = gesture.gesture;
  r.gesture_p = gesture.p;
  r.status = Status::kOk;
  r.hand_points = n;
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

}  // namespace palmtree
