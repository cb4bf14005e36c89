/* The C API (palmtree.h) driven from C90: create from the bundled .ptm image (on the heap and
 * inside a caller block sized by palmtree_bytes_needed), estimate a drawn hand-like frame, an
 * empty one and a too-large one, read joints, stage times and the profile, pipeline frames,
 * refuse a corrupted model with a message, destroy. Exit code 0 = pass. */
#include <palmtree/palmtree.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int failures = 0;
#define CHECK(cond)                                                     \
  do {                                                                  \
    if (!(cond)) {                                                      \
      fprintf(stderr, "%s:%d: CHECK(%s)\n", __FILE__, __LINE__, #cond); \
      ++failures;                                                       \
    }                                                                   \
  } while (0)

/* A 16-byte aligned copy of a file. *raw receives the block to free. */
static unsigned char* read_aligned(const char* path, size_t* size, void** raw) {
  FILE* f = fopen(path, "rb");
  long n;
  unsigned char* p;
  if (f == NULL) return NULL;
  fseek(f, 0, SEEK_END);
  n = ftell(f);
  fseek(f, 0, SEEK_SET);
  *raw = malloc((size_t)n + 16);
  p = (unsigned char*)*raw;
  while (((size_t)p) % 16 != 0) ++p;
  if (fread(p, 1, (size_t)n, f) != (size_t)n) {
    fclose(f);
    free(*raw);
    return NULL;
  }
  fclose(f);
  *size = (size_t)n;
  return p;
}

/* A flat palm (ellipse) with five fingers, 400 mm away, on a 320 x 240 MSRA frame. */
static void draw_hand(float* depth, int w, int h) {
  int u, v, k;
  for (v = 0; v < h; ++v)
    for (u = 0; u < w; ++u) {
      const float du = (float)(u - 160) / 34.f, dv = (float)(v - 150) / 38.f;
      float d = 0.f;
      if (du * du + dv * dv < 1.f) d = 400.f + 4.f * du * du;
      for (k = 0; k < 5; ++k) {
        const int fu = 160 + (k - 2) * 14 + (k == 4 ? 40 : 0);
        const int top = k == 4 ? 135 : 70 + (k == 2 ? 0 : 8 * (k < 2 ? 2 - k : k - 2));
        const int bottom = k == 4 ? 165 : 125;
        if (u >= fu - 5 && u <= fu + 5 && v >= top && v <= bottom)
          d = 395.f + (float)(u - fu) * (float)(u - fu) * 0.2f;
      }
      if (v > 186 && u > 140 && u < 180) d = 410.f; /* forearm to the bottom edge */
      depth[v * w + u] = d;
    }
}

/* A 0/1 switch of the config (*field, on in *cfg): `bad` is refused naming `name`; 0 creates an
 * estimator whose joints on `depth` are plausible. *field is 1 again on return. */
static void check_switch(const unsigned char* model, size_t size, palmtree_config* cfg,
                         int* field, int bad, const char* name, const float* depth) {
  palmtree_estimator* est = NULL;
  float xyz[3 * PALMTREE_NUM_JOINTS];
  int i;
  *field = bad;
  CHECK(palmtree_create(model, size, cfg, NULL, 0, &est) == PALMTREE_BAD_ARGUMENT);
  CHECK(est == NULL);
  CHECK(strstr(palmtree_last_error(NULL), name) != NULL);
  *field = 0;
  CHECK(palmtree_create(model, size, cfg, NULL, 0, &est) == PALMTREE_OK);
  CHECK(palmtree_estimate(est, depth, NULL) == PALMTREE_OK);
  CHECK(palmtree_get_joints(est, xyz, NULL) == PALMTREE_OK);
  for (i = 0; i < PALMTREE_NUM_JOINTS; ++i) CHECK(xyz[3 * i + 2] > 250.f && xyz[3 * i + 2] < 600.f);
  palmtree_destroy(est);
  *field = 1;
}

int main(void) {
  const char* path = PALMTREE_MODELS_DIR "/default.ptm";
  size_t size = 0, need = 0, need2 = 0;
  void* raw = NULL;
  unsigned char* model = read_aligned(path, &size, &raw);
  palmtree_config cfg;
  palmtree_estimator* est = NULL;
  palmtree_estimator* est1 = NULL;
  palmtree_estimator* in_block = NULL;
  palmtree_intrinsics K;
  float* depth;
  float* big;
  float xyz[3 * PALMTREE_NUM_JOINTS], xyz1[3 * PALMTREE_NUM_JOINTS], conf[PALMTREE_NUM_JOINTS];
  float stages[PALMTREE_NUM_STAGES], total = 0.f, p50 = 0.f, p95 = 0.f, p99 = 0.f;
  double fps = 0.0;
  int frames = 0, i, s, status;
  unsigned long tag = 0;
  void* block;

  if (model == NULL) {
    fprintf(stderr, "cannot read %s\n", path);
    return 1;
  }
  depth = (float*)calloc(320 * 240, sizeof(float));
  big = (float*)calloc(640 * 480, sizeof(float));
  draw_hand(depth, 320, 240);

  palmtree_config_default(&cfg);
  CHECK(cfg.max_width == 320 && cfg.max_height == 240 && cfg.threads == 2);
  CHECK(palmtree_create(model, size, &cfg, NULL, 0, &est) == PALMTREE_OK);
  CHECK(est != NULL);
  if (est == NULL) return 1;
  CHECK(palmtree_default_intrinsics(est, &K) == PALMTREE_OK);
  CHECK(K.width == 320 && K.height == 240 && K.fx > 0.f);

  status = palmtree_estimate(est, depth, NULL);
  CHECK(status == PALMTREE_OK);
  CHECK(palmtree_get_joints(est, xyz, conf) == PALMTREE_OK);
  for (i = 0; i < PALMTREE_NUM_JOINTS; ++i) {
    CHECK(xyz[3 * i + 2] > 250.f && xyz[3 * i + 2] < 600.f); /* near the drawn hand */
    CHECK(conf[i] >= 0.f && conf[i] <= 1.f);
  }
  CHECK(palmtree_get_stage_times(est, stages, &total) == PALMTREE_OK);
  CHECK(total > 0.f);
  for (s = 0; s < PALMTREE_NUM_STAGES; ++s)
    CHECK(stages[s] >= 0.f && stages[s] <= total * 1.05f + 0.01f);
  CHECK(strcmp(palmtree_stage_name(0), "segment") == 0);
  CHECK(strcmp(palmtree_stage_name(PALMTREE_NUM_STAGES - 1), "tip") == 0);
  CHECK(palmtree_stage_name(PALMTREE_NUM_STAGES) == NULL);
  /* A found hand's gesture: -1 (probability 0) with a model without the gesture forest, as the
   * bundled one, else a class and its probability. */
  {
    int gesture = -2;
    float p = -1.f;
    CHECK(palmtree_get_gesture(est, &gesture, &p) == PALMTREE_OK);
    CHECK(gesture >= -1 && gesture < PALMTREE_NUM_GESTURES);
    CHECK(gesture >= 0 ? (p > 0.f && p <= 1.f) : p == 0.f);
    CHECK(strcmp(palmtree_gesture_name(4), "5") == 0);
    CHECK(palmtree_gesture_name(PALMTREE_NUM_GESTURES) == NULL);
    CHECK(palmtree_get_gesture(est, NULL, NULL) == PALMTREE_OK);
  }

  /* Empty and too-large frames. */
  CHECK(palmtree_estimate(est, big, NULL) == PALMTREE_NO_HAND);
  CHECK(palmtree_get_joints(est, xyz1, NULL) == PALMTREE_NO_HAND);
  {
    int gesture = 0;
    CHECK(palmtree_get_gesture(est, &gesture, NULL) == PALMTREE_NO_HAND);
    CHECK(gesture == -1); /* no hand, no gesture */
  }
  CHECK(xyz1[0] == 0.f && xyz1[62] == 0.f);
  K.width = 640;
  K.height = 480;
  CHECK(palmtree_estimate(est, big, &K) == PALMTREE_FRAME_TOO_LARGE);
  CHECK(strstr(palmtree_last_error(est), "640x480") != NULL);
  CHECK(palmtree_estimate(est, NULL, NULL) == PALMTREE_BAD_FRAME);
  CHECK(palmtree_estimate_u16(est, NULL, 1.f, NULL) == PALMTREE_BAD_FRAME);
  CHECK(strcmp(palmtree_status_string(PALMTREE_NO_HAND), "no hand") == 0);

  /* One thread gives the same bits. */
  cfg.threads = 1;
  CHECK(palmtree_create(model, size, &cfg, NULL, 0, &est1) == PALMTREE_OK);
  CHECK(palmtree_estimate(est1, depth, NULL) == PALMTREE_OK);
  CHECK(palmtree_get_joints(est1, xyz1, NULL) == PALMTREE_OK);
  CHECK(memcmp(xyz, xyz1, sizeof xyz) == 0);
  palmtree_destroy(est1);

  /* The runtime switches (the second wrist hypothesis, the finger stages' free-space check):
   * on by default, 0 turns each off, anything else is refused by name. */
  CHECK(cfg.wrist_retry == 1);
  check_switch(model, size, &cfg, &cfg.wrist_retry, 2, "wrist_retry", depth);
  CHECK(cfg.finger_check == 1);
  check_switch(model, size, &cfg, &cfg.finger_check, -1, "finger_check", depth);
  CHECK(cfg.depth_repair == 1);
  check_switch(model, size, &cfg, &cfg.depth_repair, 3, "depth_repair", depth);
  /* The projector side: -1, 0 (the default: no shadow fill) or 1; others refused. */
  CHECK(cfg.projector_side == 0);
  {
    palmtree_estimator* ps = NULL;
    cfg.projector_side = 2;
    CHECK(palmtree_create(model, size, &cfg, NULL, 0, &ps) == PALMTREE_BAD_ARGUMENT);
    CHECK(ps == NULL);
    CHECK(strstr(palmtree_last_error(NULL), "projector_side") != NULL);
    cfg.projector_side = -1;
    CHECK(palmtree_create(model, size, &cfg, NULL, 0, &ps) == PALMTREE_OK);
    CHECK(palmtree_estimate(ps, depth, NULL) == PALMTREE_OK);
    palmtree_destroy(ps);
    cfg.projector_side = 0;
  }

  /* Everything in a caller block; too small a block is refused. */
  cfg.threads = 2;
  cfg.pipelined = 1;
  /* The default slots (0: threads + 2) take two more frame preparations than 2 slots. */
  CHECK(cfg.slots == 0);
  CHECK(palmtree_bytes_needed(model, size, &cfg, &need) == PALMTREE_OK);
  cfg.slots = 2;
  CHECK(palmtree_bytes_needed(model, size, &cfg, &need2) == PALMTREE_OK);
  CHECK(need > need2 + 2 * 320 * 240 * 4);
  need = need2;
  CHECK(need > 320 * 240 * 4);
  block = malloc(need);
  CHECK(palmtree_create(model, size, &cfg, block, need / 2, &in_block) == PALMTREE_ARENA_TOO_SMALL);
  CHECK(in_block == NULL);
  CHECK(strstr(palmtree_last_error(NULL), "too small") != NULL);
  CHECK(palmtree_create(model, size, &cfg, block, need, &in_block) == PALMTREE_OK);
  CHECK((unsigned char*)in_block >= (unsigned char*)block &&
        (unsigned char*)in_block < (unsigned char*)block + need);
  /* Pipelined: two frames in flight, collected in order with their tags. */
  CHECK(palmtree_submit(in_block, depth, NULL, 7) == PALMTREE_OK);
  CHECK(palmtree_submit(in_block, big, NULL, 8) == PALMTREE_OK);
  CHECK(palmtree_submit(in_block, depth, NULL, 9) == PALMTREE_BUSY);
  CHECK(palmtree_collect(in_block, &tag) == PALMTREE_OK);
  CHECK(tag == 7);
  CHECK(palmtree_get_joints(in_block, xyz1, NULL) == PALMTREE_OK);
  CHECK(memcmp(xyz, xyz1, sizeof xyz) == 0);
  CHECK(palmtree_collect(in_block, &tag) == PALMTREE_NO_HAND);
  CHECK(tag == 8);
  CHECK(palmtree_collect(in_block, &tag) == PALMTREE_NOTHING_PENDING);
  for (i = 0; i < 20; ++i) CHECK(palmtree_estimate(in_block, depth, NULL) == PALMTREE_OK);
  CHECK(palmtree_get_profile(in_block, -1, &p50, &p95, &p99) == PALMTREE_OK);
  CHECK(p50 > 0.f && p95 >= p50 && p99 >= p95);
  CHECK(palmtree_get_profile(in_block, 3, &p50, NULL, NULL) == PALMTREE_OK);
  CHECK(p50 > 0.f);
  CHECK(palmtree_get_profile(in_block, PALMTREE_NUM_STAGES, NULL, NULL, NULL) ==
        PALMTREE_BAD_ARGUMENT);
  CHECK(palmtree_get_fps(in_block, &fps, &frames) == PALMTREE_OK);
  CHECK(frames == 22 && fps > 0.0);
  palmtree_destroy(in_block);
  free(block);

  /* Streams: tracked frames, one hand with one track; refused without the stream buffers. */
  {
    palmtree_config scfg;
    palmtree_stream_config st;
    palmtree_estimator* se = NULL;
    palmtree_hand hand;
    int n = -1, k;
    CHECK(palmtree_track(est, depth, NULL, 0.0, &n) == PALMTREE_BAD_ARGUMENT);
    CHECK(n == 0);
    palmtree_config_default(&scfg);
    scfg.stream = 2;
    CHECK(palmtree_create(model, size, &scfg, NULL, 0, &se) == PALMTREE_BAD_ARGUMENT);
    scfg.stream = 1;
    CHECK(palmtree_create(model, size, &scfg, NULL, 0, &se) == PALMTREE_OK);
    palmtree_stream_config_default(&st);
    CHECK(st.track == 1 && st.filter == 1 && st.hand == 2 && st.hands == 1);
    st.hand = 5;
    CHECK(palmtree_stream_start(se, &st) == PALMTREE_BAD_ARGUMENT);
    st.hand = 0;
    st.min_cutoff = -1.f;
    CHECK(palmtree_stream_start(se, &st) == PALMTREE_BAD_ARGUMENT);
    CHECK(strstr(palmtree_last_error(se), "min_cutoff") != NULL);
    st.min_cutoff = 1.f;
    CHECK(palmtree_stream_start(se, &st) == PALMTREE_OK);
    for (k = 0; k < 5; ++k) {
      CHECK(palmtree_track(se, depth, NULL, 33333.0 * k, &n) == PALMTREE_OK);
      CHECK(n == 1);
      CHECK(palmtree_get_hand(se, 0, &hand) == PALMTREE_OK);
      CHECK(hand.track_id == 1);
      CHECK(hand.tracked == (k > 0));
      CHECK(hand.left == 0 && hand.hand_p > 0.99f);
      CHECK(hand.joints[2] > 250.f && hand.joints[2] < 600.f);
    }
    CHECK(palmtree_get_hand(se, 1, &hand) == PALMTREE_BAD_ARGUMENT);
    CHECK(palmtree_stream_start(se, NULL) == PALMTREE_OK);
    palmtree_destroy(se);
  }

  /* A corrupted model (one flipped bit in the content) and a misaligned one are refused. */
  model[size / 2] ^= 0x10;
  est1 = NULL;
  CHECK(palmtree_create(model, size, NULL, NULL, 0, &est1) == PALMTREE_BAD_MODEL);
  CHECK(est1 == NULL);
  CHECK(strlen(palmtree_last_error(NULL)) > 0);
  model[size / 2] ^= 0x10;
  CHECK(palmtree_create(model + 1, size - 1, NULL, NULL, 0, &est1) == PALMTREE_BAD_MODEL);
  CHECK(palmtree_create(NULL, size, NULL, NULL, 0, &est1) == PALMTREE_BAD_ARGUMENT);

  palmtree_destroy(est);
  palmtree_destroy(NULL);
  free(depth);
  free(big);
  free(raw);
  if (failures == 0) printf("C API: all checks passed\n");
  return failures == 0 ? 0 : 1;
}
