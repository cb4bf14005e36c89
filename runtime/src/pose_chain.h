// The one orchestration of the pose stages after frame preparation (internal; not installed).
// PosePipeline (estimate, eval, the trainer) and Estimator (run, profile, the C API) both call
// estimate_prepared, so eval measures the code that ships: the hand scale, the wrist stage (and
// a stream's tracked wrist), the chain of stages after it (MCP, palm fit and refinement, the
// gesture, the fingers) and the second wrist hypothesis. Within-frame parallelism is optional
// (ChainWorkers); its results are the serial ones to the bit.
#pragma once

#include <palmtree/pipeline.h>
#include <palmtree/thread_pool.h>

namespace palmtree::detail {

inline constexpr int kMcpJoints = 5;

// Within-frame parallelism: the pool, a scratch per pool thread (thread 0 uses the caller's) and
// `parts` x kMcpJoints vote buffers for the MCP stage's point blocks.
struct ChainWorkers {
  ThreadPool* pool = nullptr;
  StageScratch* thread_scratch = nullptr;
  int parts = 1;
  VoteBuffer* part_buffers = nullptr;
};

// A stream frame's hint: the last wrist (in the frame's coordinates) and the last joints moved
// with the wrist's motion, the fingers' prior (resolve_fingers); the tracker's settings.
struct WristHint {
  Eigen::Vector3f wrist = Eigen::Vector3f::Zero();
  const Joints* prior = nullptr;  // the last joints (before the wrist's shift)
  float wrist_sigma_mm = 0.f;     // StreamConfig's
  float contest_margin = 0.f;
  float wrist_damp = 0.f, wrist_damp_mm = 0.f;
  float finger_prior_mm = 0.f;
};

struct PoseOutcome {
  Joints joints = zeroed_joints();
  std::array<float, kNumJoints> confidence{};
  int wrist_chains = 0;
  bool wrist_stopped = false;  // the second chain stopped after its palm (WristRetry::palm_stop)
  bool wrist_alternative = false;
  bool palm_flip_tried = false, palm_flipped = false;  // PalmFlip's second run: ran, won
  bool wrist_tracked = false;
  int finger_moves = 0, finger_switches = 0;
  float hand_scale = 1.f;
  GestureEstimate gesture;
};

// The outcome's fields that PoseResult and Estimate share, into either.
template <class Result>
void copy_outcome(const PoseOutcome& o, Result& r) {
  r.joints = o.joints;
  r.confidence = o.confidence;
  r.hand_scale = o.hand_scale;
  r.wrist_chains = o.wrist_chains;
  r.wrist_stopped = o.wrist_stopped;
  r.wrist_alternative = o.wrist_alternative;
  r.palm_flip_tried = o.palm_flip_tried;
  r.palm_flipped = o.palm_flipped;
  r.finger_moves = o.finger_moves;
  r.finger_switches = o.finger_switches;
  r.gesture = o.gesture.gesture;
  r.gesture_p = o.gesture.p;
}

// The stages on a prepared frame (prep.run returned true; its points and the frame `view`).
// given: the diagnostic palm (PosePipeline::estimate_given_palm: the wrist and MCP stages and
// the refinement do not run); hint: a stream frame's (Estimator::track). Adds each stage's wall
// time to stage_us (kStageWrist on). Never allocates.
void estimate_prepared(const PoseModelView& m, const FramePrep& prep, const DepthView& view,
                       StageScratch& scratch, const ChainWorkers* workers, const Joints* given,
                       const WristHint* hint, float* stage_us, PoseOutcome* out);

}  // namespace palmtree::detail
