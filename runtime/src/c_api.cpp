// The C API (palmtree.h) over palmtree::Model and palmtree::Estimator.
#include <palmtree/estimator.h>
#include <palmtree/model.h>
#include <palmtree/palmtree.h>
#include <palmtree/pipeline.h>

#include <cmath>
#include <cstdarg>
#include <cstdint>
#include <cstdio>
#include <new>

static_assert(PALMTREE_NUM_JOINTS == palmtree::kNumJoints);
static_assert(PALMTREE_NUM_STAGES == palmtree::kNumStages);
static_assert(PALMTREE_NUM_GESTURES == palmtree::kNumGestures);

struct palmtree_estimator {
  palmtree::Model model;
  palmtree::PoseModelView view;  // the model's, with the config's runtime settings
  palmtree::Estimator est;
  palmtree::Estimate last{};
  palmtree::StreamEstimate last_stream{};
  bool in_arena = false;
  char error[256] = {};
};

namespace {

using palmtree::Status;

thread_local char t_error[256] = {};

palmtree_status to_c(Status s) { return static_cast<palmtree_status>(static_cast<int>(s)); }

palmtree_status fail_thread(palmtree_status s, const char* fmt, ...)
    __attribute__((format(printf, 2, 3)));
palmtree_status fail_thread(palmtree_status s, const char* fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  std::vsnprintf(t_error, sizeof t_error, fmt, ap);
  va_end(ap);
  return s;
}

palmtree_status fail(palmtree_estimator* e, palmtree_status s, const char* fmt, ...)
    __attribute__((format(printf, 3, 4)));
palmtree_status fail(palmtree_estimator* e, palmtree_status s, const char* fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  std::vsnprintf(e->error, sizeof e->error, fmt, ap);
  va_end(ap);
  return s;
}

// The status of an estimator call, with its message kept on the handle.
palmtree_status from_est(palmtree_estimator* e, Status s) {
  if (s != Status::kOk) std::snprintf(e->error, sizeof e->error, "%s", e->est.error());
  return to_c(s);
}

// to_config's refusal, for palmtree_bytes_needed and palmtree_create.
constexpr const char* kBadConfig =
    "pipelined, wrist_retry, finger_check, stream and depth_repair must be 0 or 1, "
    "projector_side -1, 0 or 1";

bool to_config(const palmtree_config* c, palmtree::EstimatorConfig* out) {
  palmtree::EstimatorConfig cfg;
  if (c != nullptr) {
    if (c->pipelined != 0 && c->pipelined != 1) return false;
    if (c->wrist_retry != 0 && c->wrist_retry != 1) return false;
    if (c->finger_check != 0 && c->finger_check != 1) return false;
    if (c->stream != 0 && c->stream != 1) return false;
    if (c->depth_repair != 0 && c->depth_repair != 1) return false;
    if (c->projector_side < -1 || c->projector_side > 1) return false;
    cfg.stream = c->stream != 0;
    cfg.max_width = c->max_width;
    cfg.max_height = c->max_height;
    cfg.threads = c->threads;
    cfg.parallelism =
        c->pipelined ? palmtree::Parallelism::kAcrossFrames : palmtree::Parallelism::kWithinFrame;
    cfg.profile_frames = c->profile_frames;
    cfg.slots = c->slots;
  }
  *out = cfg;
  return true;
}

palmtree::Intrinsics to_k(const palmtree_estimator* e, const palmtree_intrinsics* K) {
  if (K == nullptr) return e->model.default_intrinsics();
  palmtree::Intrinsics k;
  k.fx = K->fx;
  k.fy = K->fy;
  k.cx = K->cx;
  k.cy = K->cy;
  k.width = K->width;
  k.height = K->height;
  return k;
}

// Loads the model and creates the estimator inside whatever arena is current.
palmtree_status build(palmtree_estimator* e, const void* model, std::size_t size,
                      const palmtree::EstimatorConfig& cfg, const palmtree_config* c) {
  if (!e->model.load(static_cast<const std::uint8_t*>(model), size))
    return fail(e, PALMTREE_BAD_MODEL, "model: %s", e->model.error());
  e->view = e->model.view();
  e->view.wrist_retry.enabled = c == nullptr || c->wrist_retry != 0;
  e->view.finger_check.enabled = c == nullptr || c->finger_check != 0;
  e->view.depth_repair.enabled = c == nullptr || c->depth_repair != 0;
  if (c != nullptr) e->view.depth_repair.shadow_side = c->projector_side;
  return from_est(e, e->est.create(e->view, cfg));
}

palmtree_status check_model_args(const void* model, std::size_t size) {
  if (model == nullptr || size == 0)
    return fail_thread(PALMTREE_BAD_ARGUMENT, "null or empty model");
  if (reinterpret_cast<std::uintptr_t>(model) % palmtree::ptm::kAlign != 0)
    return fail_thread(PALMTREE_BAD_MODEL, "the model image must be %zu-byte aligned",
                       palmtree::ptm::kAlign);
  return PALMTREE_OK;
}

// Bytes the arena must hold for `used` bytes of aligned blocks at any start address.
std::size_t with_slack(std::size_t used) { return used + palmtree::Arena::kAlign - 1; }

}  // namespace

extern "C" {

void palmtree_config_default(palmtree_config* cfg) {
  if (cfg == nullptr) return;
  const palmtree::EstimatorConfig d;
  cfg->max_width = d.max_width;
  cfg->max_height = d.max_height;
  cfg->threads = d.threads;
  cfg->pipelined = 0;
  cfg->profile_frames = d.profile_frames;
  cfg->slots = d.slots;
  cfg->wrist_retry = 1;
  cfg->finger_check = 1;
  cfg->stream = 0;
  cfg->depth_repair = 1;
  cfg->projector_side = 0;
}

void palmtree_stream_config_default(palmtree_stream_config* cfg) {
  if (cfg == nullptr) return;
  const palmtree::StreamConfig d;
  cfg->track = d.track ? 1 : 0;
  cfg->filter = d.filter == palmtree::SmoothFilter::kOneEuro ? 1 : 0;
  cfg->min_cutoff = d.euro.min_cutoff;
  cfg->beta = d.euro.beta;
  cfg->d_cutoff = d.euro.d_cutoff;
  cfg->hand = static_cast<int>(d.hand);
  cfg->hands = d.hands;
}

palmtree_status palmtree_stream_start(palmtree_estimator* est, const palmtree_stream_config* cfg) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  palmtree::StreamConfig sc;
  if (cfg != nullptr) {
    if ((cfg->track != 0 && cfg->track != 1) || (cfg->filter != 0 && cfg->filter != 1) ||
        cfg->hand < 0 || cfg->hand > 2)
      return fail(est, PALMTREE_BAD_ARGUMENT,
                  "stream configuration: track and filter must be 0 or 1, hand 0, 1 or 2");
    sc.track = cfg->track != 0;
    sc.filter = cfg->filter != 0 ? palmtree::SmoothFilter::kOneEuro : palmtree::SmoothFilter::kNone;
    sc.euro.min_cutoff = cfg->min_cutoff;
    sc.euro.beta = cfg->beta;
    sc.euro.d_cutoff = cfg->d_cutoff;
    sc.hand = static_cast<palmtree::HandSide>(cfg->hand);
    sc.hands = cfg->hands;
  }
  return from_est(est, est->est.set_stream(sc));
}

namespace {
palmtree_status after_track(palmtree_estimator* est, Status s, int* num_hands) {
  if (num_hands != nullptr) *num_hands = s == Status::kOk ? est->last_stream.num_hands : 0;
  return from_est(est, s);
}
std::int64_t to_us(double t) {
  return std::isfinite(t) && std::fabs(t) < 9e18 ? static_cast<std::int64_t>(t) : 0;
}
}  // namespace

palmtree_status palmtree_track(palmtree_estimator* est, const float* depth_mm,
                               const palmtree_intrinsics* K, double timestamp_us, int* num_hands) {
  if (num_hands != nullptr) *num_hands = 0;
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  const palmtree::DepthView view{depth_mm, to_k(est, K)};
  return after_track(est, est->est.track(view, to_us(timestamp_us), &est->last_stream), num_hands);
}

palmtree_status palmtree_track_u16(palmtree_estimator* est, const unsigned short* depth,
                                   float mm_per_unit, const palmtree_intrinsics* K,
                                   double timestamp_us, int* num_hands) {
  if (num_hands != nullptr) *num_hands = 0;
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  return after_track(est,
                     est->est.track(reinterpret_cast<const std::uint16_t*>(depth), mm_per_unit,
                                    to_k(est, K), to_us(timestamp_us), &est->last_stream),
                     num_hands);
}

palmtree_status palmtree_get_hand(const palmtree_estimator* est, int index, palmtree_hand* out) {
  if (est == nullptr || out == nullptr || index < 0 || index >= est->last_stream.num_hands)
    return PALMTREE_BAD_ARGUMENT;
  const palmtree::StreamHand& h = est->last_stream.hand[static_cast<std::size_t>(index)];
  for (int j = 0; j < palmtree::kNumJoints; ++j) {
    for (int c = 0; c < 3; ++c) {
      out->joints[3 * j + c] = h.joints[static_cast<std::size_t>(j)][c];
      out->joints_raw[3 * j + c] = h.joints_raw[static_cast<std::size_t>(j)][c];
    }
    out->confidence[j] = h.confidence[static_cast<std::size_t>(j)];
  }
  out->track_id = h.track_id;
  out->tracked = h.tracked ? 1 : 0;
  out->left = h.side == palmtree::HandSide::kLeft ? 1 : 0;
  out->hand_p = h.side_p;
  out->gesture = h.gesture;
  out->gesture_p = h.gesture_p;
  return PALMTREE_OK;
}

palmtree_status palmtree_bytes_needed(const void* model, size_t model_size,
                                      const palmtree_config* cfg, size_t* bytes) {
  if (bytes == nullptr) return fail_thread(PALMTREE_BAD_ARGUMENT, "null bytes pointer");
  *bytes = 0;
  palmtree_status s = check_model_args(model, model_size);
  if (s != PALMTREE_OK) return s;
  palmtree::EstimatorConfig c;
  if (!to_config(cfg, &c)) return fail_thread(PALMTREE_BAD_ARGUMENT, "%s", kBadConfig);
  palmtree::Arena counter(nullptr, 0);
  counter.allocate(sizeof(palmtree_estimator));  // the handle itself
  auto* e = new (std::nothrow) palmtree_estimator();
  if (e == nullptr) return fail_thread(PALMTREE_OUT_OF_MEMORY, "cannot allocate the handle");
  {
    palmtree::ArenaScope scope(&counter);
    s = build(e, model, model_size, c, cfg);
  }
  if (s != PALMTREE_OK) fail_thread(s, "%s", e->error);
  delete e;
  if (s == PALMTREE_OK) *bytes = with_slack(counter.used());
  return s;
}

palmtree_status palmtree_create(const void* model, size_t model_size, const palmtree_config* cfg,
                                void* arena, size_t arena_bytes, palmtree_estimator** out) {
  t_error[0] = '\0';
  if (out == nullptr) return fail_thread(PALMTREE_BAD_ARGUMENT, "null output handle pointer");
  *out = nullptr;
  palmtree_status s = check_model_args(model, model_size);
  if (s != PALMTREE_OK) return s;
  palmtree::EstimatorConfig c;
  if (!to_config(cfg, &c)) return fail_thread(PALMTREE_BAD_ARGUMENT, "%s", kBadConfig);
  if (arena == nullptr) {
    auto* e = new (std::nothrow) palmtree_estimator();
    if (e == nullptr) return fail_thread(PALMTREE_OUT_OF_MEMORY, "cannot allocate the handle");
    s = build(e, model, model_size, c, cfg);
    if (s != PALMTREE_OK) {
      fail_thread(s, "%s", e->error);
      delete e;
      return s;
    }
    *out = e;
    return PALMTREE_OK;
  }
  palmtree::Arena a(arena, arena_bytes);
  void* mem = a.allocate(sizeof(palmtree_estimator));
  if (mem == nullptr)
    return fail_thread(PALMTREE_ARENA_TOO_SMALL, "arena of %zu bytes cannot hold the handle",
                       arena_bytes);
  auto* e = new (mem) palmtree_estimator();
  e->in_arena = true;
  {
    palmtree::ArenaScope scope(&a);
    s = build(e, model, model_size, c, cfg);
  }
  if (s == PALMTREE_OK && a.overflowed()) {
    s = fail(e, PALMTREE_ARENA_TOO_SMALL, "arena of %zu bytes is too small: %zu needed",
             arena_bytes, with_slack(a.used()));
  }
  if (s != PALMTREE_OK) {
    fail_thread(s, "%s", e->error);
    e->~palmtree_estimator();
    return s;
  }
  *out = e;
  return PALMTREE_OK;
}

void palmtree_destroy(palmtree_estimator* est) {
  if (est == nullptr) return;
  if (est->in_arena)
    est->~palmtree_estimator();  // the caller owns the block
  else
    delete est;
}

palmtree_status palmtree_default_intrinsics(const palmtree_estimator* est,
                                            palmtree_intrinsics* out) {
  if (est == nullptr || out == nullptr) return PALMTREE_BAD_ARGUMENT;
  const palmtree::Intrinsics k = est->model.default_intrinsics();
  out->fx = k.fx;
  out->fy = k.fy;
  out->cx = k.cx;
  out->cy = k.cy;
  out->width = k.width;
  out->height = k.height;
  return PALMTREE_OK;
}

palmtree_status palmtree_estimate(palmtree_estimator* est, const float* depth_mm,
                                  const palmtree_intrinsics* K) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  const palmtree::DepthView view{depth_mm, to_k(est, K)};
  return from_est(est, est->est.estimate(view, &est->last));
}

palmtree_status palmtree_estimate_u16(palmtree_estimator* est, const unsigned short* depth,
                                      float mm_per_unit, const palmtree_intrinsics* K) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  static_assert(sizeof(unsigned short) == sizeof(std::uint16_t));
  return from_est(est, est->est.estimate(reinterpret_cast<const std::uint16_t*>(depth), mm_per_unit,
                                         to_k(est, K), &est->last));
}

palmtree_status palmtree_submit(palmtree_estimator* est, const float* depth_mm,
                                const palmtree_intrinsics* K, unsigned long tag) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  const palmtree::DepthView view{depth_mm, to_k(est, K)};
  return from_est(est, est->est.submit(view, tag));
}

palmtree_status palmtree_collect(palmtree_estimator* est, unsigned long* tag) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  const Status s = est->est.collect(&est->last);
  if (tag != nullptr) *tag = static_cast<unsigned long>(est->last.tag);
  return from_est(est, s);
}

palmtree_status palmtree_get_joints(const palmtree_estimator* est, float* xyz, float* confidence) {
  if (est == nullptr || xyz == nullptr) return PALMTREE_BAD_ARGUMENT;
  for (int j = 0; j < palmtree::kNumJoints; ++j) {
    for (int c = 0; c < 3; ++c) xyz[3 * j + c] = est->last.joints[j][c];
    if (confidence != nullptr) confidence[j] = est->last.confidence[j];
  }
  return to_c(est->last.status);
}

palmtree_status palmtree_get_stage_times(const palmtree_estimator* est, float* stage_ms,
                                         float* total_ms) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  if (stage_ms != nullptr)
    for (int s = 0; s < palmtree::kNumStages; ++s) stage_ms[s] = est->last.stage_us[s] / 1000.f;
  if (total_ms != nullptr) *total_ms = est->last.total_us / 1000.f;
  return PALMTREE_OK;
}

palmtree_status palmtree_get_gesture(const palmtree_estimator* est, int* gesture, float* p) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  const bool ok = est->last.status == palmtree::Status::kOk && est->last.gesture >= 0;
  if (gesture != nullptr) *gesture = ok ? est->last.gesture : -1;
  if (p != nullptr) *p = ok ? est->last.gesture_p : 0.f;
  return to_c(est->last.status);
}

const char* palmtree_gesture_name(int gesture) {
  if (gesture < 0 || gesture >= palmtree::kNumGestures) return nullptr;
  return palmtree::kGestureNames[static_cast<std::size_t>(gesture)];
}

const char* palmtree_stage_name(int stage) {
  if (stage < 0 || stage >= palmtree::kNumStages) return nullptr;
  return palmtree::kStageNames[stage];
}

palmtree_status palmtree_get_profile(const palmtree_estimator* est, int stage, float* p50,
                                     float* p95, float* p99) {
  if (est == nullptr || stage < -1 || stage >= palmtree::kNumStages) return PALMTREE_BAD_ARGUMENT;
  const palmtree::Percentiles p =
      stage < 0 ? est->est.profiler().total() : est->est.profiler().stage(stage);
  if (p50 != nullptr) *p50 = p.p50;
  if (p95 != nullptr) *p95 = p.p95;
  if (p99 != nullptr) *p99 = p.p99;
  return PALMTREE_OK;
}

palmtree_status palmtree_get_fps(const palmtree_estimator* est, double* fps, int* frames) {
  if (est == nullptr) return PALMTREE_BAD_ARGUMENT;
  if (fps != nullptr) *fps = est->est.profiler().fps();
  if (frames != nullptr) *frames = est->est.profiler().frames();
  return PALMTREE_OK;
}

const char* palmtree_last_error(const palmtree_estimator* est) {
  return est == nullptr ? t_error : est->error;
}

const char* palmtree_status_string(palmtree_status s) {
  return palmtree::status_name(static_cast<Status>(static_cast<int>(s)));
}

}  // extern "C"
