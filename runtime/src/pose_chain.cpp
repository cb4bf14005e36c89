#include "pose_chain.h"

#include <algorithm>
#include <chrono>
#include <cmath>

namespace palmtree::detail {

namespace {

using Clock = std::chrono::steady_clock;
float micros_since(Clock::time_point t0) {
  return std::chrono::duration<float, std::micro>(Clock::now() - t0).count();
}

// Runs f(task, thread) for every task on the pool (a captureless trampoline: no allocation).
template <class F>
void for_each_task(ThreadPool& pool, int count, F& f) {
  pool.parallel_for(
      count, [](void* c, int task, int thread) { (*static_cast<F*>(c))(task, thread); }, &f);
}

// The pose's direction from the wrist to the middle MCP (unit).
Eigen::Vector3f palm_direction(const Joints& j) {
  return (j[finger_joint(kMiddle, 0)] - j[kWrist]).normalized();
}

// PalmFlip's score: the mean hand probability of the pose's MCPs and PIPs, each in
// hand_class_frame of the wrist -> middle MCP direction; mirrored: of the same points mirrored
// through the wrist, in the opposite direction's frame. -1 when none votes.
float palm_hand_score(const PoseModelView& m, const FeatureContext& ctx, const Joints& j,
                      bool mirrored, StageScratch& sc) {
  const Eigen::Vector3f w = j[kWrist];
  const Eigen::Vector3f ax = palm_direction(j);
  if (!ax.allFinite()) return -1.f;
  const Eigen::Matrix3f R = hand_class_frame(mirrored ? Eigen::Vector3f(-ax) : ax);
  float sum = 0.f;
  int count = 0;
  for (int k = 0; k < kNumFingers; ++k)
    for (int l = 0; l < 2; ++l) {
      const Eigen::Vector3f q = j[static_cast<std::size_t>(finger_joint(k, l))];
      const float p =
          hand_probability(m, ctx, mirrored ? Eigen::Vector3f(2.f * w - q) : q, R, sc.buffers[0]);
      if (p < 0.f) continue;
      sum += p;
      ++count;
    }
  return count > 0 ? sum / static_cast<float>(count) : -1.f;
}

// One frame's stages after the wrist, with what they share.
struct Chain {
  const PoseModelView& m;
  const FeatureContext& ctx;  // the frame's, at the hand scale
  const HandPoint* pts;
  int n;
  StageScratch& sc;
  const ChainWorkers* workers;  // null or a pool of one thread: serial

  bool parallel() const {
    return workers != nullptr && workers->pool != nullptr && workers->pool->size() > 1;
  }
  StageScratch& scratch_of(int thread) const {
    return thread == 0 ? sc : workers->thread_scratch[thread];
  }
  void mcp_stage(const Eigen::Vector3f& wrist, JointEstimate* out,
                 const Eigen::Vector4f* half) const;
  // half (optional): the MCP stage's points (select_points), PalmFlip's second run.
  // palm_floor (optional, >= 0): stop after the palm when its confidence (palm_confidence) is
  // below it, the fingers not run; returns false then.
  // palm_out (optional): the chain's palm, and then, with progressive or whole fingers, the
  // gesture is left to gesture_of (it changes no joint or confidence: a chain that may lose
  // need not classify).
  bool run(JointEstimate wrist, const Joints* given, Joints& joints,
           std::array<float, kNumJoints>& confidence, float* stage_us, FingerTally* tally,
           GestureEstimate* gesture, const Joints* prior, float prior_mm,
           const Eigen::Vector4f* half = nullptr, float palm_floor = -1.f,
           PalmPose* palm_out = nullptr) const;
  // The gesture of a chain's joints on its palm (classify_gesture, then fuse_gesture), its
  // time in the palm stage's.
  GestureEstimate gesture_of(const PalmPose& palm, const Joints& joints, float* stage_us) const;
};

// A second or third chain's pose (wrist retry, palm flip), run with its gesture left to the end.
struct Rival {
  Joints joints = zeroed_joints();
  std::array<float, kNumJoints> confidence{};
  FingerTally tally;
  GestureEstimate gesture;
  PalmPose palm;
  // Chain::run from `wrist` (see there for half and palm_floor); false when it stopped.
  bool run(const Chain& chain, const JointEstimate& wrist, float* stage_us,
           const Eigen::Vector4f* half, float palm_floor) {
    return chain.run(wrist, nullptr, joints, confidence, stage_us, &tally, &gesture, nullptr, 20.f,
                     half, palm_floor, &palm);
  }
  // Its pose reported instead of the one in out (and its tally), with its gesture now.
  void adopt(const Chain& chain, float* stage_us, PoseOutcome* out, FingerTally* out_tally) const {
    out->joints = joints;
    out->confidence = confidence;
    *out_tally = tally;
    out->gesture = chain.m.finger_mode == FingerMode::kClassify
                       ? gesture
                       : chain.gesture_of(palm, joints, stage_us);
  }
};

void Chain::mcp_stage(const Eigen::Vector3f& wrist, JointEstimate* out,
                      const Eigen::Vector4f* half) const {
  const StageForest& f = m.mcp;
  if (!parallel() || workers->parts <= 1) {
    run_mcp_stage(f, ctx, pts, n, wrist, m.mcp_run_settings(), sc, out, half);
    return;
  }
  // The same selection as run_mcp_stage, then the selected points in `parts` contiguous
  // ranges, each voting into its own buffers; concatenated in part order the votes are exactly
  // the serial stage's (point order, then tree order), so the mean shifts see the same input.
  const int budget = std::min<int>(m.mcp_s.max_points, static_cast<int>(sc.indices.size()));
  const int sel = sc.select(pts, n, PointFilter::kInterior, wrist, m.mcp_s.radius_mm * ctx.scale,
                            budget, &ctx, half);
  const int* idx = sc.indices.data();
  const int parts = workers->parts;
  VoteBuffer* part_buffers = workers->part_buffers;
  auto vote_part = [&](int part, int) {
    VoteBuffer* b = &part_buffers[static_cast<std::size_t>(part) * kMcpJoints];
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
  for_each_task(*workers->pool, parts, vote_part);
  for (int k = 0; k < kMcpJoints; ++k) {
    VoteBuffer& dst = sc.buffers[k];
    dst.clear();
    for (int p = 0; p < parts; ++p) {
      const VoteBuffer& src = part_buffers[static_cast<std::size_t>(p) * kMcpJoints + k];
      const int room = std::min(src.count, dst.capacity - dst.count);
      std::copy(src.data, src.data + room, dst.data + dst.count);
      dst.count += room;
      dst.dropped += src.dropped + (src.count - room);
    }
  }
  unscale_votes(sc.buffers.data(), kMcpJoints, ctx.scale);
  auto shift_joint = [&](int k, int) {
    MeanShiftParams mp;
    mp.bandwidth = m.mcp_run_settings().bandwidth_mm * ctx.scale;
    mp.tolerance *= ctx.scale;
    const VoteBuffer& b = sc.buffers[k];
    const MeanShiftResult r = mean_shift(b.data, b.count, mp);
    out[k].pos = r.mode;
    out[k].confidence = r.confidence();
    out[k].valid = r.valid;
  };
  for_each_task(*workers->pool, kMcpJoints, shift_joint);
}

// The mean confidence of the wrist and the five MCPs.
float palm_confidence(const std::array<float, kNumJoints>& c) {
  float s = c[kWrist];
  for (int k = 0; k < kNumFingers; ++k) s += c[static_cast<std::size_t>(finger_joint(k, 0))];
  return s / (1.f + kNumFingers);
}

bool Chain::run(JointEstimate wrist, const Joints* given, Joints& joints,
                std::array<float, kNumJoints>& confidence, float* stage_us, FingerTally* tally,
                GestureEstimate* gesture, const Joints* prior, float prior_mm,
                const Eigen::Vector4f* half, float palm_floor, PalmPose* palm_out) const {
  joints[kWrist] = wrist.pos;
  confidence[kWrist] = wrist.valid ? wrist.confidence : 0.f;

  auto t0 = Clock::now();
  JointEstimate mcp[kMcpJoints];
  if (given != nullptr) {
    for (int k = 0; k < kMcpJoints; ++k) mcp[k] = {(*given)[finger_joint(k, 0)], 1.f, true};
  } else {
    mcp_stage(wrist.pos, mcp, half);
  }
  stage_us[kStageMcp] += micros_since(t0);

  t0 = Clock::now();
  PalmPose palm = fit_palm(m, wrist.pos, mcp);
  // The refinement and the fingers work at the first fit's scale, as training has them.
  const FeatureContext hctx = palm_context(m, ctx, palm);
  if (m.has_refine() && given == nullptr) {
    if (parallel()) {
      // The six refinement forests are independent given the palm: one task each, as the
      // fingers; each pass as refine_palm's.
      const int passes = refine_passes(m);
      for (int pass = 0; pass < passes; ++pass) {
        const FeatureContext c = pass == 0 ? hctx : palm_context(m, hctx, palm);
        JointEstimate refined[6];
        auto refine = [&](int j, int thread) {
          refine_palm_joint(m, c, pts, n, palm, j, scratch_of(thread), &refined[j]);
        };
        for_each_task(*workers->pool, 6, refine);
        palm = refit_palm(m, refined, wrist, mcp);
      }
    } else {
      palm = refine_palm(m, hctx, pts, n, palm, sc, wrist, mcp);
    }
    joints[kWrist] = wrist.pos;
    confidence[kWrist] = wrist.valid ? wrist.confidence : 0.f;
  }
  for (int k = 0; k < kNumFingers; ++k) {
    joints[finger_joint(k, 0)] = palm.mcp[k];
    confidence[finger_joint(k, 0)] = mcp[k].valid ? mcp[k].confidence : 0.f;
  }
  if (palm_floor >= 0.f && palm_confidence(confidence) < palm_floor) {
    stage_us[kStagePalm] += micros_since(t0);
    return false;
  }
  // The gesture (its time in the palm stage's) and, with FingerMode::kClassify, its template.
  const bool defer = palm_out != nullptr && m.finger_mode != FingerMode::kClassify;
  if (palm_out != nullptr) *palm_out = palm;
  if (!defer) *gesture = classify_gesture(m, palm_context(m, ctx, palm), pts, n, palm, sc);
  stage_us[kStagePalm] += micros_since(t0);

  if (m.finger_mode == FingerMode::kClassify) {
    t0 = Clock::now();
    template_fingers(m, palm, *gesture, joints, confidence.data());
    stage_us[kStagePip] += micros_since(t0);
    return true;
  }
  if (!parallel()) {
    run_finger_stages(m, hctx, pts, n, palm, sc, joints, confidence.data(), &stage_us[kStagePip],
                      tally, prior, prior_mm);
  } else {
    // Fingers are independent given the palm: one task per finger, each thread with its own
    // scratch (no state carries between stages), each finger writing only its own joints.
    t0 = Clock::now();
    float finger_us[kNumFingers][3] = {};
    FingerAlternative alt[kNumFingers];
    auto finger = [&](int k, int thread) {
      run_finger(m, hctx, pts, n, palm, k, scratch_of(thread), joints, confidence.data(),
                 finger_us[k], nullptr, &alt[k], prior, prior_mm);
    };
    for_each_task(*workers->pool, kNumFingers, finger);
    float resolve_us[3] = {0, 0, 0};
    resolve_fingers(m, hctx, pts, n, palm, alt, sc, joints, confidence.data(), resolve_us, tally,
                    prior, prior_mm);
    // The stages overlap in time: the phase's wall time is split over pip, dip and tip in
    // proportion to their summed per-finger times.
    const float wall = micros_since(t0);
    float sum[3] = {resolve_us[0], resolve_us[1], resolve_us[2]};
    for (int k = 0; k < kNumFingers; ++k)
      for (int l = 0; l < 3; ++l) sum[l] += finger_us[k][l];
    const float all = sum[0] + sum[1] + sum[2];
    for (int l = 0; l < 3; ++l) stage_us[kStagePip + l] += all > 0.f ? wall * sum[l] / all : 0.f;
  }
  if (!defer) fuse_gesture(m, palm, joints, *gesture);
  return true;
}

GestureEstimate Chain::gesture_of(const PalmPose& palm, const Joints& joints,
                                  float* stage_us) const {
  const auto t0 = Clock::now();
  GestureEstimate g = classify_gesture(m, palm_context(m, ctx, palm), pts, n, palm, sc);
  fuse_gesture(m, palm, joints, g);
  stage_us[kStagePalm] += micros_since(t0);
  return g;
}

}  // namespace

void estimate_prepared(const PoseModelView& m, const FramePrep& prep, const DepthView& view,
                       StageScratch& sc, const ChainWorkers* workers, const Joints* given,
                       const WristHint* hint, float* stage_us, PoseOutcome* out) {
  *out = PoseOutcome{};
  FeatureContext ctx = prep.context(view);
  const HandPoint* pts = prep.points();
  const int n = prep.num_points();
  const Eigen::Vector3f fallback = prep.segment().found ? prep.segment().centroid : pts[0].p;

  auto t0 = Clock::now();
  JointEstimate wrist, alt;
  bool contest = false;  // tracking: alt is the frame's own wrist, wrist the tracked one
  if (given != nullptr) {
    wrist = {(*given)[kWrist], 1.f, true};
  } else {
    ctx.scale = hand_scale(m, ctx, pts, n, sc);
    out->hand_scale = ctx.scale;
    run_wrist_stage(m.wrist, ctx, pts, n, m.wrist_s, sc, &wrist);
    if (hint != nullptr) {
      // Tracking: the last wrist's mode against the frame's, each scored by its support times
      // the motion prior; the stages run from the winner.
      const float bw = m.wrist_s.bandwidth_mm * ctx.scale;
      const JointEstimate near = mode_near(sc.buffers[0], hint->wrist, bw);
      const float inv = 1.f / (2.f * hint->wrist_sigma_mm * hint->wrist_sigma_mm);
      const auto score = [&](const JointEstimate& e) {
        return e.valid ? e.confidence * std::exp(-(e.pos - hint->wrist).squaredNorm() * inv) : -1.f;
      };
      const float apart = m.wrist_retry.separation * m.wrist_s.bandwidth_mm * ctx.scale;
      if (near.valid && wrist.valid && (near.pos - wrist.pos).norm() > apart) {
        // The two disagree: a chain from each, the tracked one kept unless the frame's own
        // explains the hand clearly better (contest_margin in mean joint confidence).
        alt = wrist;
        wrist = near;
        contest = true;
        out->wrist_tracked = true;
      } else if (near.valid &&
                 (!wrist.valid || (hint->wrist_sigma_mm > 0.f && score(near) > score(wrist)))) {
        out->wrist_tracked = (near.pos - wrist.pos).norm() > 1e-3f || !wrist.valid;
        wrist = near;
      }
      // A wrist near the last one is pulled part of the way back (StreamConfig::wrist_damp).
      if (!contest && wrist.valid && (wrist.pos - hint->wrist).norm() < hint->wrist_damp_mm)
        wrist.pos += hint->wrist_damp * (hint->wrist - wrist.pos);
    }
    if (!wrist.valid)
      wrist.pos = fallback;
    else if (!contest && m.wrist_retry.enabled)
      // A low-confidence pose is tried again from the votes' second mode.
      alt = alternative_wrist(sc.buffers[0], wrist.pos, m.wrist_s, m.wrist_retry.separation);
  }
  stage_us[kStageWrist] = micros_since(t0);

  const Chain chain{m, ctx, pts, n, sc, workers};
  FingerTally tally;
  // Tracking: the last joints carried by the wrist's motion, the fingers' prior.
  Joints prior = zeroed_joints();
  const bool use_prior = hint != nullptr && hint->prior != nullptr && hint->finger_prior_mm > 0.f;
  if (use_prior) {
    const Eigen::Vector3f shift = wrist.pos - hint->wrist;
    for (int j = 0; j < kNumJoints; ++j)
      prior[static_cast<std::size_t>(j)] = (*hint->prior)[static_cast<std::size_t>(j)] + shift;
  }
  chain.run(wrist, given, out->joints, out->confidence, stage_us, &tally, &out->gesture,
            use_prior ? &prior : nullptr, use_prior ? hint->finger_prior_mm : 20.f);
  out->wrist_chains = 1;
  if (alt.valid && (contest || m.wrist_retry.wants(mean_confidence(out->confidence)))) {
    // (A tracked contest always runs to the end.)
    const float floor = !contest && m.wrist_retry.palm_stop >= 0.f
                            ? palm_confidence(out->confidence) - m.wrist_retry.palm_stop
                            : -1.f;
    Rival second;
    const bool whole = second.run(chain, alt, stage_us, nullptr, floor);
    out->wrist_chains = 2;
    out->wrist_stopped = !whole;
    const float c1 = mean_confidence(out->confidence), c2 = mean_confidence(second.confidence);
    if (whole && (contest ? c2 > c1 + hint->contest_margin : m.wrist_retry.prefers(c1, c2))) {
      out->wrist_tracked = false;
      second.adopt(chain, stage_us, out, &tally);
      out->wrist_alternative = true;
    }
  }
  // PalmFlip: a palm read backwards, along the forearm.
  const PalmFlip& pf = m.palm_flip;
  if (pf.enabled && given == nullptr && m.has_hand_class() && m.hand_check.enabled) {
    // (The classifier reads the frame's depth as FramePrep's hand check does.)
    const FeatureContext cls = FeatureContext::full(view, nullptr, nullptr);
    const float here = palm_hand_score(m, cls, out->joints, false, sc);
    const float there = palm_hand_score(m, cls, out->joints, true, sc);
    if (here >= 0.f && there > here + pf.try_margin) {
      const Eigen::Vector3f w = out->joints[kWrist];
      const Eigen::Vector3f ax = palm_direction(out->joints);
      const Eigen::Vector4f half(ax.x(), ax.y(), ax.z(), -ax.dot(w));
      Rival third;
      third.run(chain, JointEstimate{w, out->confidence[kWrist], true}, stage_us, &half, -1.f);
      out->palm_flip_tried = true;
      if (palm_hand_score(m, cls, third.joints, false, sc) > here + pf.keep_margin &&
          mean_confidence(third.confidence) > mean_confidence(out->confidence)) {
        third.adopt(chain, stage_us, out, &tally);
        out->palm_flipped = true;
      }
    }
  }
  out->finger_moves = tally.moved;
  out->finger_switches = tally.switched;
}

}  // namespace palmtree::detail
