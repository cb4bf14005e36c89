// palmtree::Estimator: the fixed-memory, multi-threaded runtime front end (docs/runtime.md).
//
//   palmtree::Estimator est;
//   palmtree::EstimatorConfig cfg;            // 320 x 240, 2 threads
//   if (est.create(model_view, cfg) != palmtree::Status::kOk) puts(est.error());
//   palmtree::Estimate out;
//   est.estimate(depth_view, &out);           // 21 joints, confidences, per-stage times
//
// Memory: create() sizes every buffer (frame preprocessing, vote storage, profiler ring) for the
// model and the largest frame; estimate()/submit()/collect() never allocate. With a caller
// block, every buffer lands inside it (bytes_needed() tells its size, measured by a counting
// Arena running the same create()).
//
// Threads: a fixed pool of cfg.threads threads (the caller counts as one) made at create.
//  * Parallelism::kWithinFrame (default): one frame at a time, its work spread over the threads
//    (the MCP stage's points in contiguous parts with per-part vote buffers merged in point
//    order, its five joints' mean shifts, the five fingers) -- lower latency.
//  * Parallelism::kAcrossFrames: up to slots() frames in flight (submit/collect), each with its
//    own buffers, run by whichever thread is free (the workers, and the caller inside
//    collect()) in submission order -- higher throughput. The default, threads + 2 slots, keeps
//    every thread busy when frames take unequal times (threads slots run them in lock-step
//    pairs), for two more frames' buffers.
// The joints and confidences are bit-identical whatever the thread count and mode, and equal to
// PosePipeline's (the same stage functions, the votes in the same order).
#pragma once

#include <palmtree/arena.h>
#include <palmtree/profiler.h>
#include <palmtree/stream.h>
#include <palmtree/thread_pool.h>
#include <palmtree/types.h>

#include <array>
#include <cstddef>
#include <cstdint>

namespace palmtree {

class Model;           // model.h: a verified .ptm image
struct PoseModelView;  // pipeline.h (internal): the stages' forests and settings
struct StageScratch;   // pipeline.h (internal): a thread's stage buffers
struct Vote;           // meanshift.h (internal)
struct VoteBuffer;     // meanshift.h (internal)

enum class Status : int {
  kOk = 0,
  kNoHand = 1,          // the frame was processed; no hand was found (joints are zero)
  kFrameTooLarge = 2,   // wider or taller than create's maximum
  kBadFrame = 3,        // null depth, non-positive size or invalid intrinsics
  kBadArgument = 4,     // bad configuration, null output pointer, ...
  kBadModel = 5,        // the model does not validate
  kArenaTooSmall = 6,   // the caller's block is smaller than bytes_needed()
  kNotCreated = 7,      // create() has not succeeded
  kBusy = 8,            // submit: every slot is in flight; estimate: frames are in flight
  kNothingPending = 9,  // collect: no frame submitted
  kOutOfMemory = 10,    // C API: the handle could not be allocated
};
const char* status_name(Status s);

enum class Parallelism : std::uint8_t { kWithinFrame = 0, kAcrossFrames = 1 };

// kAcrossFrames' slots when EstimatorConfig::slots is 0: two more than the threads. With as many
// slots as threads the threads run frames in lock-step pairs (bench_runtime: 1.6x the frames/s
// of 1 thread on 2 threads, 1.9x with 4 slots).
constexpr int default_slots(int threads) { return threads + 2; }

struct EstimatorConfig {
  int max_width = 320;  // largest frame estimate() accepts
  int max_height = 240;
  int threads = 2;  // in [1, ThreadPool::kMaxThreads]; 1: no worker thread
  Parallelism parallelism = Parallelism::kWithinFrame;
  // kAcrossFrames: frames in flight, in [threads, 64] (0: default_slots(threads), threads + 2).
  // Each slot holds one frame's buffers (Estimator::bytes_needed grows by one lane each).
  int slots = 0;
  int profile_frames = 1024;  // profiler ring (0: no profiling)
  // Streams (track(), stream.h): a mirrored copy of the frame and the hands' blob masks are
  // sized at create (bytes_needed grows by 6 bytes a pixel).
  bool stream = false;
};

struct Estimate {
  Status status = Status::kNotCreated;
  Joints joints = zeroed_joints();  // camera frame, mm, MSRA order; zero unless status == kOk
  std::array<float, kNumJoints> confidence{};
  std::array<float, kNumStages> stage_us{};  // wall time per stage (kStageNames), microseconds
  float total_us = 0;                        // the whole frame
  int hand_points = 0;
  std::uint64_t tag = 0;  // submit()'s tag (estimate(): 0)
  // As PoseResult's: chains of stages after the wrist that ran (1, or 2 when WristRetry tried
  // the alternative wrist; stage times add both), and whether the alternative's pose won.
  int wrist_chains = 0;
  bool wrist_stopped = false;  // the second chain stopped after its palm (WristRetry::palm_stop)
  bool wrist_alternative = false;
  // The palm's direction check (PalmFlip): its second run ran; its pose was kept.
  bool palm_flip_tried = false, palm_flipped = false;
  int finger_moves = 0;     // as PoseResult's: joints the free-space check moved
  int finger_switches = 0;  // and fingers whose second PIP hypothesis won
  // Scale normalisation (PoseModelView::scale_norm): the hand-scale forest's estimate (1
  // without it).
  float hand_scale = 1.f;
  // As PoseResult's: the gesture (an index into kGestureNames; -1 without the model's gesture
  // forest) and its probability.
  int gesture = -1;
  float gesture_p = 0.f;
  // track(): the wrist came from the last frame's (its votes' mode nearest the last wrist won
  // the motion-prior score); the frame then runs one chain of stages (no WristRetry).
  bool wrist_tracked = false;
};

class Estimator {
 public:
  Estimator();
  ~Estimator();
  Estimator(const Estimator&) = delete;
  Estimator& operator=(const Estimator&) = delete;

  // Bytes a caller block (at any address) must hold for create(model, cfg, block, bytes): the
  // aligned sizes a counting Arena sums over the same create, plus the alignment slack. 0 if
  // create fails.
  static std::size_t bytes_needed(const PoseModelView& model, const EstimatorConfig& cfg);

  // Sizes everything and starts the threads. The model (and what it points into) must outlive
  // the estimator. arena: optional caller block of arena_bytes (any alignment); nullptr: heap.
  // A failed create leaves the estimator empty (kNotCreated) with error() set.
  Status create(const PoseModelView& model, const EstimatorConfig& cfg, void* arena = nullptr,
                std::size_t arena_bytes = 0);
  // The same from a loaded .ptm model (kBadModel when it is not loaded); it must outlive the
  // estimator.
  Status create(const Model& model, const EstimatorConfig& cfg, void* arena = nullptr,
                std::size_t arena_bytes = 0);
  static std::size_t bytes_needed(const Model& model, const EstimatorConfig& cfg);
  void destroy();
  bool created() const { return m_ != nullptr; }

  // One frame, synchronously. depth.K is the frame's intrinsics (its width/height the frame
  // size). Returns out->status. Never allocates. kBusy while submitted frames are in flight.
  Status estimate(const DepthView& depth, Estimate* out);
  // 16-bit depth (sensor units; mm = value * mm_per_unit, 0 = none), converted into a buffer
  // sized at create.
  Status estimate(const std::uint16_t* depth, float mm_per_unit, const Intrinsics& K,
                  Estimate* out);

  // Pipelining: submit copies the frame into a free slot (the caller may reuse its buffer at
  // once) and queues it; an idle worker thread takes it at once, and collect() runs queued
  // frames on the caller while the oldest one is not done. collect returns the oldest frame's
  // estimate. At most slots() frames in flight.
  Status submit(const DepthView& depth, std::uint64_t tag = 0);
  Status submit(const std::uint16_t* depth, float mm_per_unit, const Intrinsics& K,
                std::uint64_t tag = 0);
  Status collect(Estimate* out);
  int in_flight() const { return in_flight_; }
  int slots() const { return num_lanes_; }

  // Streams (stream.h; needs EstimatorConfig::stream). set_stream checks the configuration
  // (kBadArgument, error() says what) and starts a new stream; reset_stream forgets every track
  // (a new stream with the same configuration). track() estimates one frame of the stream: up
  // to config.hands hands, each seeded from its track (config.track), filtered, with its side.
  // timestamp_us: the frame's capture time (it sets the filters' dt; frames without increasing
  // times count as 1/30 s apart). A frame whose size differs from the stream's first frame is
  // refused (kBadFrame) until reset_stream(). Returns kOk when at least one hand was found,
  // kNoHand when none; never allocates; the tracks' state lives in the estimator.
  Status set_stream(const StreamConfig& sc);
  const StreamConfig& stream_config() const { return stream_cfg_; }
  void reset_stream();
  Status track(const DepthView& depth, std::int64_t timestamp_us, StreamEstimate* out);
  Status track(const std::uint16_t* depth, float mm_per_unit, const Intrinsics& K,
               std::int64_t timestamp_us, StreamEstimate* out);

  // Per-stage times of every frame estimated or collected (a fixed ring).
  const Profiler& profiler() const { return profiler_; }
  Profiler& profiler() { return profiler_; }

  const EstimatorConfig& config() const { return cfg_; }
  int threads() const { return pool_.size(); }
  // The last error or a description of the last non-kOk status ("" when none).
  const char* error() const { return error_; }

 private:
  struct Lane;
  struct Work;
  // One hand's track (stream.h).
  // The tracker's outlier hold of one part (the hand, or a finger): a step beyond threshold_mm
  // + hold_step_factor x the part's usual step (the running mean of its accepted steps) is held,
  // at most max_holds frames in a row.
  struct HoldGate {
    int holds = 0;  // frames in a row held
    float step_mm = 0.f;
    // True: hold this frame. first: the track's first compared frame (its step starts the mean).
    bool hold(float step, float threshold_mm, const StreamConfig& sc, bool first) {
      if (step > threshold_mm + sc.hold_step_factor * step_mm && holds < sc.max_holds) {
        ++holds;
        return true;
      }
      holds = 0;
      step_mm = first ? step : 0.8f * step_mm + 0.2f * step;
      return false;
    }
  };
  struct Track {
    bool active = false;
    int id = -1;
    HandSide side = HandSide::kRight;
    float left_logodds = 0.f;  // evidence that the hand is a left one
    int frames = 0;            // frames since the track started
    int since_side_check = 0;
    Joints raw = zeroed_joints();  // the last frame's raw joints (original camera frame)
    HoldGate hand_hold{};          // hold_mm
    std::array<HoldGate, kNumFingers> finger_hold{};     // finger_hold_mm, steps about the MCP
    std::array<std::uint8_t, kNumJoints> reestimated{};  // frames in a row each was re-estimated
    std::array<OneEuroFilter3, kNumJoints> filter{};
    MotionHistory motion{};  // the cutoffs' speeds (StreamConfig::palm_window_s)
    BoneModel bones{};
    SegmentRoi roi{};  // where to look first (original image)
  };
  // What a stream frame tells run_lane: the region to segment first and the last wrist (in the
  // frame's own coordinates, mirrored for a left hand).
  // (The tracker's settings come from stream_cfg_.)
  struct TrackHint {
    SegmentRoi roi{};
    Eigen::Vector3f wrist = Eigen::Vector3f::Zero();
    Joints prior = zeroed_joints();  // the last joints, moved with the wrist (resolve_fingers)
  };
  Status check_track(StreamEstimate* out);  // track()'s common checks
  Status track_lane(Lane& lane, std::int64_t timestamp_us, StreamEstimate* out);
  Status fail(Status s, const char* fmt, ...) __attribute__((format(printf, 3, 4)));
  Status check_frame(const Intrinsics& K, const void* depth) const;
  Status load_lane(Lane& lane, const DepthView* fview, const std::uint16_t* u16, float mm_per_unit,
                   const Intrinsics& K, bool copy_float);
  // The depth repair of a loaded lane's frame, once; returns its time in us (0 when done).
  float repair_lane(Lane& lane);
  void run_lane(Lane& lane, bool parallel, const TrackHint* hint = nullptr,
                std::uint8_t* component = nullptr, const std::uint8_t* exclude = nullptr);
  // Two hands: 1 on the pixels of `view` in `other`'s region within hand_radius_mm of its last
  // skeleton and nearer it than `self`'s (all pixels so near without self).
  void exclusion_mask(const DepthView& view, const Track& other, const Track* self,
                      bool mirrored_view, std::uint8_t* out) const;
  // kAcrossFrames scheduling: the oldest queued lane, claimed for the calling thread (null if
  // none); a worker's job runs claimed lanes until none is queued.
  Lane* claim();
  void run_claimed(Lane& lane);
  static void drain_job(void* ctx);
  void kick();
  // submit's common tail: the lane (loaded) joins the queue and an idle worker is woken.
  void queue(Lane& lane, std::uint64_t tag);
  void finish(Lane& lane, Estimate* out);

  const PoseModelView* m_ = nullptr;
  EstimatorConfig cfg_{};
  ThreadPool pool_;
  Lane* lanes_ = nullptr;  // num_lanes_ of them, in lane_store_
  int num_lanes_ = 0;
  Buffer<std::uint8_t> lane_store_;
  int budget_ = 0, trees_ = 0, parts_ = 1;
  // Within-frame scratch: per-thread finger scratch and per-part MCP votes.
  Buffer<StageScratch> finger_scratch_;
  Buffer<Vote> part_votes_;  // parts x 5 joints x (mcp budget x trees)
  Buffer<VoteBuffer> part_buffers_;
  // Pipelining ring.
  int head_ = 0, in_flight_ = 0;
  std::uint64_t next_seq_ = 0;
  Profiler profiler_;
  // Streams.
  StreamConfig stream_cfg_{};
  std::array<Track, kMaxHands> tracks_{};
  int next_track_id_ = 1;
  int stream_w_ = 0, stream_h_ = 0;
  std::int64_t last_ts_ = 0;
  bool have_ts_ = false;
  Buffer<float> mirror_;            // the mirrored frame (max_w x max_h)
  Buffer<std::uint8_t> component_;  // kMaxHands sides' blob components (2 x max_w x max_h)
  char error_[256] = {};
};

}  // namespace palmtree
