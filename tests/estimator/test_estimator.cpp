#include <palmtree/estimator.h>
#include <palmtree/model.h>
#include <palmtree/pipeline.h>
#include <palmtree/profiler.h>
#include <palmtree/thread_pool.h>
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <atomic>
#include <cstdio>
#include <cstring>
#include <vector>

#include "fixtures.h"

using namespace palmtree;
using namespace palmtree::test;

TEST_CASE("thread pool: every task runs exactly once, on a valid thread", "[estimator]") {
  for (int threads : {1, 2, 3, 5}) {
    ThreadPool pool;
    REQUIRE(pool.start(threads));
    REQUIRE(pool.size() == threads);
    for (int count : {1, 2, 7, 64}) {
      std::vector<std::atomic<int>> hits(static_cast<std::size_t>(count));
      struct Ctx {
        std::vector<std::atomic<int>>* hits;
        int threads;
        std::atomic<int> bad_thread{0};
      } ctx{&hits, threads};
      for (int round = 0; round < 20; ++round)
        pool.parallel_for(
            count,
            [](void* c, int task, int thread) {
              auto* x = static_cast<Ctx*>(c);
              (*x->hits)[static_cast<std::size_t>(task)]++;
              if (thread < 0 || thread >= x->threads) x->bad_thread++;
            },
            &ctx);
      for (auto& h : hits) CHECK(h.load() == 20);
      CHECK(ctx.bad_thread.load() == 0);
    }
    // post / wait on every worker.
    std::atomic<int> done{0};
    for (int w = 1; w < threads; ++w)
      REQUIRE(pool.post(
          w, [](void* c) { static_cast<std::atomic<int>*>(c)->fetch_add(1); }, &done));
    for (int w = 1; w < threads; ++w) pool.wait(w);
    CHECK(done.load() == threads - 1);
    CHECK_FALSE(pool.post(
        threads, [](void*) {}, nullptr));  // no such worker
  }
  ThreadPool bad;
  CHECK_FALSE(bad.start(0));
  CHECK_FALSE(bad.start(ThreadPool::kMaxThreads + 1));
}

TEST_CASE("profiler: nearest-rank percentiles and fps over the ring", "[estimator]") {
  Profiler p;
  REQUIRE(p.init(100));
  float stages[kNumStages] = {};
  for (int i = 1; i <= 250; ++i) {  // the ring keeps frames 151..250
    for (int s = 0; s < kNumStages; ++s) stages[s] = 1000.f * static_cast<float>(s + 1);
    p.record(stages, 1000.f * static_cast<float>(i), 0.01 * i);
  }
  CHECK(p.frames() == 100);
  CHECK(p.recorded() == 250);
  const Percentiles t = p.total();
  CHECK(t.p50 == Approx(200.f));  // ms: frames 151..250, the 50th value
  CHECK(t.p95 == Approx(245.f));
  CHECK(t.p99 == Approx(249.f));
  CHECK(p.stage(kStageMcp).p50 == Approx(4.f));
  CHECK(p.fps() == Approx(99.0 / 0.99));  // 99 intervals of 10 ms
  p.clear();
  CHECK(p.frames() == 0);
  CHECK(p.total().p99 == 0.f);
}

TEST_CASE(
    "estimator: the same joints as PosePipeline, bitwise, for 1, 2 and 3 threads and "
    "both modes (pipelined with threads, threads + 1 and 5 slots)",
    "[estimator]") {
  const auto& model = default_model();
#ifdef PALMTREE_EMULATED  // 40 s under qemu with 12: the same code paths with fewer frames
  std::vector<train::Frame> frames = hand_frames(6);
#else
  std::vector<train::Frame> frames = hand_frames(12);
#endif
  frames.push_back(empty_frame(320, 240, 0));
  PosePipeline ref;
  REQUIRE(ref.init(model.view(), 320, 240));
  std::vector<PoseResult> want;
  for (const auto& f : frames) want.push_back(ref.estimate(f.view()));

  int found = 0;
  struct Run {
    Parallelism mode;
    int threads, slots;
  };
  std::vector<Run> runs;
  for (int threads : {1, 2, 3}) {
    runs.push_back({Parallelism::kWithinFrame, threads, 0});
    for (int slots : {0, threads + 1, 5})
      runs.push_back({Parallelism::kAcrossFrames, threads, slots});
  }
  for (const Run& run : runs) {
    {
      const Parallelism mode = run.mode;
      const int threads = run.threads;
      INFO("threads " << threads << ", slots " << run.slots
                      << (mode == Parallelism::kAcrossFrames ? ", pipelined" : ", split"));
      Estimator est;
      EstimatorConfig cfg;
      cfg.threads = threads;
      cfg.parallelism = mode;
      cfg.slots = run.slots;
      REQUIRE(est.create(model.view(), cfg) == Status::kOk);
      REQUIRE(est.threads() == threads);
      REQUIRE(est.slots() == (mode == Parallelism::kWithinFrame ? 1
                              : run.slots > 0                   ? run.slots
                                                                : default_slots(threads)));
      // estimate() runs on slot 0 whatever the slot count: once per mode and thread count.
      for (std::size_t i = 0; i < (run.slots == 0 ? frames.size() : 0); ++i) {
        Estimate e;
        const Status s = est.estimate(frames[i].view(), &e);
        CHECK(s == (want[i].found ? Status::kOk : Status::kNoHand));
        CHECK(e.hand_points == want[i].hand_points);
        if (!want[i].found) {
          for (const auto& j : e.joints) CHECK(j.isZero());
          continue;
        }
        ++found;
        CHECK(e.finger_moves == want[i].finger_moves);
        CHECK(e.finger_switches == want[i].finger_switches);
        CHECK(std::memcmp(e.joints.data(), want[i].joints.data(), sizeof e.joints) == 0);
        CHECK(std::memcmp(e.confidence.data(), want[i].confidence.data(), sizeof e.confidence) ==
              0);
      }
      // Pipelined: submit/collect in batches of slots(), results in submission order.
      std::size_t next = 0, got = 0;
      while (got < frames.size()) {
        while (next < frames.size() && est.in_flight() < est.slots()) {
          REQUIRE(est.submit(frames[next].view(), next) == Status::kOk);
          ++next;
        }
        Estimate e;
        est.collect(&e);
        REQUIRE(e.tag == got);
        if (!want[got].found) {
          CHECK(e.status == Status::kNoHand);
          ++got;
          continue;
        }
        CHECK(std::memcmp(e.joints.data(), want[got].joints.data(), sizeof e.joints) == 0);
        CHECK(std::memcmp(e.confidence.data(), want[got].confidence.data(), sizeof e.confidence) ==
              0);
        ++got;
      }
      Estimate e;
      CHECK(est.collect(&e) == Status::kNothingPending);
    }
  }
  // Most rendered hands are found (the last frame is empty): 3 in 4 over the 6 runs of estimate().
  CHECK(found >= 6 * (static_cast<int>(frames.size()) - 1) * 3 / 4);
}

TEST_CASE("estimator: with the second wrist tried on every frame, PosePipeline's joints bitwise",
          "[estimator]") {
  PoseModelView view = default_model().view();
  view.wrist_retry.retry_below = 2.f;  // every frame with a far wrist mode runs two chains
  view.wrist_retry.margin = 0.f;
#ifdef PALMTREE_EMULATED  // under qemu (17 s for 6 frames x 3 thread counts): fewer
  const std::vector<train::Frame> frames = hand_frames(4, 320, 240, 77);
  const std::vector<int> thread_counts = {1, 2};
#else
  const std::vector<train::Frame> frames = hand_frames(6, 320, 240, 77);
  const std::vector<int> thread_counts = {1, 2, 3};
#endif
  PosePipeline ref;
  REQUIRE(ref.init(view, 320, 240));
  std::vector<PoseResult> want;
  for (const auto& f : frames) want.push_back(ref.estimate(f.view()));
  int retried = 0;
  for (const PoseResult& w : want) retried += w.wrist_chains == 2;
  CHECK(retried >= 2);
  for (int threads : thread_counts) {
    for (Parallelism mode : {Parallelism::kWithinFrame, Parallelism::kAcrossFrames}) {
      INFO("threads " << threads << (mode == Parallelism::kAcrossFrames ? ", pipelined" : ""));
      Estimator est;
      EstimatorConfig cfg;
      cfg.threads = threads;
      cfg.parallelism = mode;
      REQUIRE(est.create(view, cfg) == Status::kOk);
      for (std::size_t i = 0; i < frames.size(); ++i) {
        Estimate e;
        REQUIRE(est.estimate(frames[i].view(), &e) == Status::kOk);
        CHECK(e.wrist_chains == want[i].wrist_chains);
        CHECK(e.wrist_alternative == want[i].wrist_alternative);
        CHECK(e.finger_moves == want[i].finger_moves);
        CHECK(e.finger_switches == want[i].finger_switches);
        CHECK(std::memcmp(e.joints.data(), want[i].joints.data(), sizeof e.joints) == 0);
        CHECK(std::memcmp(e.confidence.data(), want[i].confidence.data(), sizeof e.confidence) ==
              0);
      }
    }
  }
}

TEST_CASE("estimator: statuses for bad, oversized, odd and handless frames", "[estimator]") {
  const auto& model = default_model();
  Estimator est;
  Estimate e;
  CHECK(est.estimate(hand_frames(1)[0].view(), &e) == Status::kNotCreated);
  EstimatorConfig cfg;
  cfg.threads = 2;
  REQUIRE(est.create(model.view(), cfg) == Status::kOk);

  const train::Frame big = empty_frame(321, 240, 1);
  CHECK(est.estimate(big.view(), &e) == Status::kFrameTooLarge);
  CHECK(e.status == Status::kFrameTooLarge);
  CHECK(std::string(est.error()).find("321x240") != std::string::npos);
  CHECK(est.submit(big.view()) == Status::kFrameTooLarge);
  CHECK(est.in_flight() == 0);

  DepthView null_view{nullptr, Intrinsics{}};
  CHECK(est.estimate(null_view, &e) == Status::kBadFrame);
  train::Frame f = hand_frames(1)[0];
  DepthView bad_k = f.view();
  bad_k.K.fx = 0.f;
  CHECK(est.estimate(bad_k, &e) == Status::kBadFrame);
  CHECK(est.estimate(f.view(), nullptr) == Status::kBadArgument);

  for (int kind = 0; kind < 3; ++kind) {
    CHECK(est.estimate(empty_frame(320, 240, kind).view(), &e) == Status::kNoHand);
    CHECK(e.joints[kWrist].isZero());
  }
  // An odd size within the maximum.
  const train::Frame odd = hand_frames(1, 317, 233)[0];
  CHECK(est.estimate(odd.view(), &e) == Status::kOk);
  CHECK(e.joints[kWrist].allFinite());
  CHECK(e.joints[kWrist].z() > 100.f);

  // 16-bit input in 0.5 mm units gives the float result of the converted depth.
  std::vector<std::uint16_t> u16(f.depth.size());
  std::vector<float> back(f.depth.size());
  for (std::size_t i = 0; i < u16.size(); ++i) {
    u16[i] = static_cast<std::uint16_t>(f.depth[i] * 2.f + 0.5f);
    back[i] = static_cast<float>(u16[i]) * 0.5f;
  }
  Estimate a, b;
  REQUIRE(est.estimate(u16.data(), 0.5f, f.K, &a) == Status::kOk);
  REQUIRE(est.estimate(DepthView{back.data(), f.K}, &b) == Status::kOk);
  CHECK(same_pose(a, b));
  CHECK(est.estimate(u16.data(), 0.f, f.K, &a) == Status::kBadArgument);

  // Submit copies the frame: the caller's buffer may change right after.
  train::Frame g = f;
  REQUIRE(est.submit(g.view(), 5) == Status::kOk);
  CHECK(est.submit(g.view(), 6) == Status::kBusy);  // one slot in within-frame mode
  CHECK(est.estimate(g.view(), &a) == Status::kBusy);
  std::fill(g.depth.begin(), g.depth.end(), 0.f);
  REQUIRE(est.collect(&a) == Status::kOk);
  CHECK(a.tag == 5);
  Estimate c;
  REQUIRE(est.estimate(f.view(), &c) == Status::kOk);
  CHECK(same_pose(a, c));

  // Stage times are filled and add up to about the frame's time.
  float sum = 0;
  for (float t : c.stage_us) {
    CHECK(t >= 0.f);
    sum += t;
  }
  CHECK(sum > 0.f);
  CHECK(sum <= c.total_us * 1.05f + 5.f);
  CHECK(est.profiler().recorded() > 5);
}

TEST_CASE("estimator: bad configurations and models are refused with a message", "[estimator]") {
  const auto& model = default_model();
  Estimator est;
  EstimatorConfig cfg;
  cfg.threads = 0;
  CHECK(est.create(model.view(), cfg) == Status::kBadArgument);
  CHECK_FALSE(est.created());
  CHECK(std::string(est.error()).find("threads") != std::string::npos);
  cfg.threads = 2;
  cfg.max_width = 0;
  CHECK(est.create(model.view(), cfg) == Status::kBadArgument);
  cfg.max_width = 320;
  cfg.parallelism = Parallelism::kAcrossFrames;
  for (int slots : {-1, 1, 65}) {
    cfg.slots = slots;
    CHECK(est.create(model.view(), cfg) == Status::kBadArgument);
    CHECK(std::string(est.error()).find("slots") != std::string::npos);
  }
  cfg.slots = 3;
  CHECK(est.create(model.view(), cfg) == Status::kOk);
  CHECK(est.slots() == 3);
  cfg.parallelism = Parallelism::kWithinFrame;  // slots are ignored when frames are split
  cfg.slots = 1;
  CHECK(est.create(model.view(), cfg) == Status::kOk);
  CHECK(est.slots() == 1);
  PoseModelView broken = model.view();
  broken.mcp = StageForest{};
  CHECK(est.create(broken, EstimatorConfig{}) == Status::kBadModel);
  CHECK_FALSE(est.created());
}

TEST_CASE("estimator: everything inside a caller block sized by bytes_needed", "[estimator]") {
  const auto& model = default_model();
  for (Parallelism mode : {Parallelism::kWithinFrame, Parallelism::kAcrossFrames}) {
    EstimatorConfig cfg;
    cfg.parallelism = mode;
    const std::size_t need = Estimator::bytes_needed(model.view(), cfg);
    REQUIRE(need > 320u * 240u * 4u);  // at least the frame buffers
    std::vector<std::uint8_t> block(need + 1);
    {
      // Half of it is refused, naming the need.
      Estimator small;
      CHECK(small.create(model.view(), cfg, block.data() + 1, need / 2) == Status::kArenaTooSmall);
      CHECK(std::string(small.error()).find(std::to_string(need)) != std::string::npos);
      CHECK_FALSE(small.created());
    }
    // Exactly `need` bytes at an odd address suffice.
    Estimator est;
    REQUIRE(est.create(model.view(), cfg, block.data() + 1, need) == Status::kOk);
    const train::Frame f = hand_frames(2)[1];
    Estimate in_block, on_heap;
    REQUIRE(est.estimate(f.view(), &in_block) == Status::kOk);
    Estimator heap;
    REQUIRE(heap.create(model.view(), cfg) == Status::kOk);
    REQUIRE(heap.estimate(f.view(), &on_heap) == Status::kOk);
    CHECK(same_pose(in_block, on_heap));
    // A block with a larger maximum frame needs more.
    EstimatorConfig vga = cfg;
    vga.max_width = 640;
    vga.max_height = 480;
    CHECK(Estimator::bytes_needed(model.view(), vga) > need);
  }
}

TEST_CASE("estimator: from the bundled .ptm model, the joints of the .ptpm it was made from",
          "[estimator]") {
  std::vector<std::uint8_t> bytes;
  {
    std::FILE* f = std::fopen(PALMTREE_MODELS_DIR "/default.ptm", "rb");
    REQUIRE(f != nullptr);
    std::fseek(f, 0, SEEK_END);
    bytes.resize(static_cast<std::size_t>(std::ftell(f)));
    std::fseek(f, 0, SEEK_SET);
    REQUIRE(std::fread(bytes.data(), 1, bytes.size(), f) == bytes.size());
    std::fclose(f);
  }
  // A vector's block comes from malloc: 16-byte aligned here (checked, not assumed).
  REQUIRE(reinterpret_cast<std::uintptr_t>(bytes.data()) % 16 == 0);
  Model model;
  REQUIRE(model.load(bytes.data(), bytes.size()));
  Estimator from_ptm, from_ptpm;
  REQUIRE(from_ptm.create(model, EstimatorConfig{}) == Status::kOk);
  REQUIRE(from_ptpm.create(default_model().view(), EstimatorConfig{}) == Status::kOk);
  CHECK(Estimator::bytes_needed(model, EstimatorConfig{}) > 0);
  int found = 0;
  for (const auto& f : hand_frames(8, 320, 240, 555)) {
    Estimate a, b;
    const Status s = from_ptm.estimate(f.view(), &a);
    REQUIRE(from_ptpm.estimate(f.view(), &b) == s);
    if (s != Status::kOk) continue;
    ++found;
    // default.ptm is the exact (f32) encoding: the same votes, the same bits.
    CHECK(same_pose(a, b));
  }
  CHECK(found >= 6);
  Model empty;
  Estimator none;
  CHECK(none.create(empty, EstimatorConfig{}) == Status::kBadModel);
}

TEST_CASE("estimator: the depth repair on ToF and structured-light frames, as PosePipeline's",
          "[estimator][depth_repair]") {
  const auto& model = default_model();
  std::vector<train::Frame> frames;
  for (const char* name : {"tof", "structured-light"}) {
    train::SynthConfig cfg;
    REQUIRE(train::apply_family("random", cfg));
    cfg.sensor_kind = train::sensor_kind_from_name(name);
    const train::SynthGenerator gen(cfg, 77);
    for (std::uint64_t i = 0; i < 3; ++i) frames.push_back(gen.render(i));
  }
  PoseModelView on = model.view(), off = model.view();
  on.depth_repair.shadow_side = 1;  // the renderer's projector (off by default)
  off.depth_repair.enabled = false;
  PosePipeline p_on, p_off;
  REQUIRE(p_on.init(on, 320, 240));
  REQUIRE(p_off.init(off, 320, 240));
  Estimator est, piped;
  REQUIRE(est.create(on, EstimatorConfig{}) == Status::kOk);
  EstimatorConfig pc;
  pc.parallelism = Parallelism::kAcrossFrames;
  REQUIRE(piped.create(on, pc) == Status::kOk);
  int flying = 0, shadow = 0, differ = 0;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    INFO("frame " << i);
    const train::Frame& f = frames[i];
    const std::vector<float> given = f.depth;
    const PoseResult r = p_on.estimate(f.view());
    flying += r.repaired.flying;
    shadow += r.repaired.shadow;
    // The same as the pipeline without the repair on the repaired frame (train::repair_frame).
    train::Frame fixed = f;
    const DepthRepairCount c = train::repair_frame(on.depth_repair, fixed);
    CHECK(c.flying == r.repaired.flying);
    CHECK(c.shadow == r.repaired.shadow);
    const PoseResult q = p_off.estimate(fixed.view());
    CHECK(r.found == q.found);
    CHECK(std::memcmp(r.joints.data(), q.joints.data(), sizeof r.joints) == 0);
    differ += fixed.depth != f.depth;
    // The estimator repairs a copy: the caller's frame is left as it was.
    Estimate e;
    est.estimate(f.view(), &e);
    CHECK(f.depth == given);
    CHECK(e.hand_points == r.hand_points);
    CHECK(std::memcmp(e.joints.data(), r.joints.data(), sizeof e.joints) == 0);
    // Pipelined: the repair runs on the thread that runs the frame.
    REQUIRE(piped.submit(f.view(), i) == Status::kOk);
    Estimate p;
    piped.collect(&p);
    CHECK(f.depth == given);
    CHECK(p.tag == i);
    CHECK(std::memcmp(p.joints.data(), r.joints.data(), sizeof p.joints) == 0);
  }
  CHECK(flying > 100);  // the ToF frames' flying pixels
  CHECK(shadow > 100);  // the structured-light frames' shadows
  CHECK(differ == static_cast<int>(frames.size()));
}
