/* palmtree C API: hand pose (21 joints) from one depth frame. See docs/runtime.md.
 *
 * C89-compatible and usable from C or C++. Nothing throws across this boundary: every call
 * returns a status (or a value documented as safe on error). A handle is created from a .ptm
 * model image (the bytes of a .ptm file or a generated array) which must stay alive and
 * unchanged, 16-byte aligned, for the handle's lifetime.
 *
 *   palmtree_config cfg;
 *   palmtree_estimator* est = NULL;
 *   palmtree_config_default(&cfg);                    320 x 240, 2 threads
 *   if (palmtree_create(model, model_size, &cfg, NULL, 0, &est) != PALMTREE_OK)
 *     puts(palmtree_last_error(NULL));
 *   palmtree_estimate(est, depth_mm, NULL);           NULL intrinsics: the model's defaults
 *   palmtree_get_joints(est, xyz, conf);              63 floats (mm), 21 confidences
 *   palmtree_destroy(est);
 *
 * Memory: every buffer is sized at create; estimate/submit/collect never allocate. To place
 * everything (the handle included) in a caller block, ask palmtree_bytes_needed() for its size
 * and pass the block to palmtree_create().
 *
 * Threads: a handle must not be used from two threads at once (the library's own threads are
 * internal). Different handles are independent.
 */
#ifndef PALMTREE_PALMTREE_H
#define PALMTREE_PALMTREE_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef enum palmtree_status {
  PALMTREE_OK = 0,
  PALMTREE_NO_HAND = 1,         /* processed; no hand in the frame (joints are zero) */
  PALMTREE_FRAME_TOO_LARGE = 2, /* wider or taller than the configured maximum */
  PALMTREE_BAD_FRAME = 3,       /* null depth or invalid intrinsics */
  PALMTREE_BAD_ARGUMENT = 4,    /* null pointer, bad configuration, index out of range */
  PALMTREE_BAD_MODEL = 5,       /* the model image does not verify (see the last error) */
  PALMTREE_ARENA_TOO_SMALL = 6, /* the caller block is smaller than palmtree_bytes_needed() */
  PALMTREE_NOT_CREATED = 7,     /* the handle is not usable */
  PALMTREE_BUSY = 8,            /* every pipelining slot in flight / frames in flight */
  PALMTREE_NOTHING_PENDING = 9, /* collect without a submitted frame */
  PALMTREE_OUT_OF_MEMORY = 10   /* the handle could not be allocated */
} palmtree_status;

#define PALMTREE_NUM_JOINTS 21
#define PALMTREE_NUM_STAGES 8    /* segment normals wrist mcp palm pip dip tip */
#define PALMTREE_NUM_GESTURES 17 /* 1 2 3 4 5 6 7 8 9 I IP L MP RP T TIP Y (MSRA) */

typedef struct palmtree_intrinsics {
  float fx, fy, cx, cy; /* pixels */
  int width, height;    /* the frame's size */
} palmtree_intrinsics;

typedef struct palmtree_config {
  int max_width, max_height; /* largest frame accepted (default 320 x 240) */
  int threads;               /* 1 .. 16 (default 2); 1 = no worker thread */
  int pipelined;             /* 0: split each frame over the threads (latency, default);
                                1: up to `slots` frames in flight (submit/collect) */
  int profile_frames;        /* profiler ring size (default 1024; 0 = off) */
  int slots;                 /* pipelined: frames in flight, threads .. 64 (0, the default:
                                threads + 2, which keeps the threads busy when frames take
                                unequal times; each slot holds one frame's buffers) */
  int wrist_retry;           /* 1 (default): a low-confidence pose is estimated again from the
                                wrist votes' second mode, the more confident one reported (a
                                retried frame costs up to twice its stages after the wrist);
                                0: one chain of stages per frame (docs/pipeline.md) */
  int finger_check;          /* 1 (default): a finger joint whose bone would cross the free
                                space the camera sees through is re-estimated from the votes
                                that do not, and a finger whose PIP votes have a second mode
                                takes the chain from it when that explains more of the hand;
                                0: both off (docs/pipeline.md) */
  int stream;                /* 1: size the stream buffers for palmtree_track (6 bytes a pixel
                                more); 0 (default): palmtree_track is refused */
  int depth_repair;          /* 1 (default): flying pixels (ToF) and projector shadows
                                (structured light) are undone on a copy of each frame before
                                segmentation; 0: off (docs/pipeline.md, "Depth repair") */
  int projector_side;        /* a structured-light sensor's projector side, for the shadow
                                fill: 1 at +x of the camera (the shadow left of a near edge),
                                -1 at -x, 0 (default) unknown or no projector: no fill */
} palmtree_config;

/* Streams (docs/runtime.md, "Streams"): each frame seeded from the last one's hands, One Euro
 * smoothing, left hands by mirroring, up to two hands each with its own track. */
typedef struct palmtree_stream_config {
  int track;        /* 1 (default): seed each frame from the last; 0: per-frame estimates */
  int filter;       /* 1 (default): One Euro smoothing of the joints; 0: none */
  float min_cutoff; /* One Euro: Hz at rest, (0, 1000] */
  float beta;       /* One Euro: cutoff rise per mm/s of speed, [0, 100] */
  float d_cutoff;   /* One Euro: the speed's cutoff, Hz, (0, 1000] */
  int hand;         /* 0 right, 1 left (estimated mirrored), 2 auto (default) */
  int hands;        /* 1 (default) or 2 */
} palmtree_stream_config;

typedef struct palmtree_hand {
  float joints[3 * PALMTREE_NUM_JOINTS];     /* filtered, camera frame, mm, MSRA order */
  float joints_raw[3 * PALMTREE_NUM_JOINTS]; /* the frame's own estimate */
  float confidence[PALMTREE_NUM_JOINTS];
  int track_id; /* from 1, never reused within a stream */
  int tracked;  /* 1: seeded from the last frame */
  int left;     /* 1: a left hand */
  float hand_p; /* probability of that side */
  int gesture;  /* as palmtree_get_gesture; -1 without */
  float gesture_p;
} palmtree_hand;

typedef struct palmtree_estimator palmtree_estimator;

void palmtree_config_default(palmtree_config* cfg);

/* Bytes a caller block must hold to create a handle for this model and config. */
palmtree_status palmtree_bytes_needed(const void* model, size_t model_size,
                                      const palmtree_config* cfg, size_t* bytes);

/* Verifies the model and creates a handle. cfg NULL: the defaults. arena NULL: heap memory;
 * otherwise everything is placed in [arena, arena + arena_bytes) (any alignment). */
palmtree_status palmtree_create(const void* model, size_t model_size, const palmtree_config* cfg,
                                void* arena, size_t arena_bytes, palmtree_estimator** out);
void palmtree_destroy(palmtree_estimator* est); /* NULL is fine */

/* The model's default intrinsics. */
palmtree_status palmtree_default_intrinsics(const palmtree_estimator* est,
                                            palmtree_intrinsics* out);

/* One frame. depth_mm: width x height floats, row-major, mm, 0 = no measurement. K NULL: the
 * model's default intrinsics. Returns PALMTREE_OK or PALMTREE_NO_HAND when the frame was
 * processed (read the results below), another status otherwise. */
palmtree_status palmtree_estimate(palmtree_estimator* est, const float* depth_mm,
                                  const palmtree_intrinsics* K);
/* 16-bit depth: mm = value * mm_per_unit. */
palmtree_status palmtree_estimate_u16(palmtree_estimator* est, const unsigned short* depth,
                                      float mm_per_unit, const palmtree_intrinsics* K);

/* Pipelining: submit copies the frame (the buffer may be reused at once); collect makes the
 * oldest submitted frame's results the current ones and returns its status, tag included. */
palmtree_status palmtree_submit(palmtree_estimator* est, const float* depth_mm,
                                const palmtree_intrinsics* K, unsigned long tag);
palmtree_status palmtree_collect(palmtree_estimator* est, unsigned long* tag);

/* Results of the last estimate/collect. xyz: 3 * 21 floats (camera frame, mm, MSRA joint
 * order), confidence: 21 floats or NULL. */
palmtree_status palmtree_get_joints(const palmtree_estimator* est, float* xyz, float* confidence);
/* Per-stage wall times (PALMTREE_NUM_STAGES floats, ms; may be NULL) and the frame's (ms). */
palmtree_status palmtree_get_stage_times(const palmtree_estimator* est, float* stage_ms,
                                         float* total_ms);
const char* palmtree_stage_name(int stage); /* NULL when out of range */
/* The gesture of the last estimate/collect (models with the gesture forest): *gesture in
 * [0, PALMTREE_NUM_GESTURES) (palmtree_gesture_name) or -1 when there is none (no hand, or a
 * model without gestures), *p its probability (either may be NULL). */
palmtree_status palmtree_get_gesture(const palmtree_estimator* est, int* gesture, float* p);
const char* palmtree_gesture_name(int gesture); /* "1" .. "Y" (MSRA), NULL when out of range */

/* Streams: start (or restart) a stream with this configuration (NULL: the defaults); the
 * handle must have been created with cfg.stream = 1. */
void palmtree_stream_config_default(palmtree_stream_config* cfg);
palmtree_status palmtree_stream_start(palmtree_estimator* est, const palmtree_stream_config* cfg);
/* One frame of the stream at timestamp_us (the capture time; it sets the filters' time step).
 * *num_hands (may be NULL): the hands found, read with palmtree_get_hand(0 .. num_hands - 1).
 * Returns PALMTREE_OK with at least one hand, PALMTREE_NO_HAND with none (the tracks are
 * lost), PALMTREE_BAD_FRAME when the frame size changed mid-stream. */
palmtree_status palmtree_track(palmtree_estimator* est, const float* depth_mm,
                               const palmtree_intrinsics* K, double timestamp_us, int* num_hands);
palmtree_status palmtree_track_u16(palmtree_estimator* est, const unsigned short* depth,
                                   float mm_per_unit, const palmtree_intrinsics* K,
                                   double timestamp_us, int* num_hands);
palmtree_status palmtree_get_hand(const palmtree_estimator* est, int index, palmtree_hand* out);

/* The profiler over the last frames: stage in [0, PALMTREE_NUM_STAGES) or -1 for the whole
 * frame; percentiles in ms (any may be NULL). frames: frames in the ring. */
palmtree_status palmtree_get_profile(const palmtree_estimator* est, int stage, float* p50,
                                     float* p95, float* p99);
palmtree_status palmtree_get_fps(const palmtree_estimator* est, double* fps, int* frames);

/* The last error of this handle, or with NULL the last create/bytes_needed error of the calling
 * thread. Never NULL ("" when none). */
const char* palmtree_last_error(const palmtree_estimator* est);
const char* palmtree_status_string(palmtree_status s);

#ifdef __cplusplus
}
#endif

#endif /* PALMTREE_PALMTREE_H */
