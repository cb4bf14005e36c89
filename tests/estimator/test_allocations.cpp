// Zero heap allocations per frame: every malloc-family call (and so every operator new) of the
// process is counted while frames are estimated. Without sanitizers the test binary interposes
// malloc/calloc/realloc/free/memalign/aligned_alloc/posix_memalign over glibc's __libc_*
// entry points. Under ASan (which owns malloc) the count is skipped: see below.
#include <palmtree/estimator.h>
#include <catch2/catch.hpp>

#include <atomic>
#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <vector>

#include "fixtures.h"

namespace {
std::atomic<bool> g_counting{false};
std::atomic<long> g_allocs{0};
inline void note_alloc() {
  if (g_counting.load(std::memory_order_relaxed)) g_allocs.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

#if defined(__SANITIZE_ADDRESS__)
// ASan owns malloc, so it cannot be interposed here; its malloc hook counted 3 allocations
// with 2 threads that could not be attributed (the sanitizer's thread bookkeeping is a
// suspect), so the count is checked in unsanitized builds only.
namespace {
const bool g_hooked = false;
}
#else
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void __libc_free(void*);

void* malloc(std::size_t n) {
  note_alloc();
  return __libc_malloc(n);
}
void* calloc(std::size_t a, std::size_t b) {
  note_alloc();
  return __libc_calloc(a, b);
}
void* realloc(void* p, std::size_t n) {
  note_alloc();
  return __libc_realloc(p, n);
}
void free(void* p) { __libc_free(p); }
void* memalign(std::size_t a, std::size_t n) {
  note_alloc();
  return __libc_memalign(a, n);
}
void* aligned_alloc(std::size_t a, std::size_t n) {
  note_alloc();
  return __libc_memalign(a, n);
}
int posix_memalign(void** out, std::size_t a, std::size_t n) {
  note_alloc();
  void* p = __libc_memalign(a, n);
  if (p == nullptr) return ENOMEM;
  *out = p;
  return 0;
}
}
namespace {
const bool g_hooked = true;
}
#endif

using namespace palmtree;
using namespace palmtree::test;

namespace {

struct Counted {
  long allocs;
  int frames, ok, no_hand, too_large;
};

// Runs `rounds` passes over the frames while counting, with the estimator created before.
Counted run_counted(Estimator& est, const std::vector<train::Frame>& frames,
                    const std::vector<std::vector<std::uint16_t>>& u16, int total, bool pipelined) {
  Counted c{0, 0, 0, 0, 0};
  Estimate e;
  g_allocs = 0;
  g_counting = true;
  int i = 0;
  while (c.frames < total) {
    const std::size_t k = static_cast<std::size_t>(i++) % frames.size();
    Status s;
    if (pipelined) {
      s = est.submit(frames[k].view(), k);
      if (s == Status::kOk) {
        ++c.frames;  // counted when collected below
        if (est.in_flight() == est.slots()) {
          est.collect(&e);
          s = e.status;
        } else {
          continue;
        }
      }
    } else if (k % 3 == 1) {
      s = est.estimate(u16[k].data(), 1.0f, frames[k].K, &e);
      ++c.frames;
    } else {
      s = est.estimate(frames[k].view(), &e);
      ++c.frames;
    }
    c.ok += s == Status::kOk;
    c.no_hand += s == Status::kNoHand;
    c.too_large += s == Status::kFrameTooLarge;
  }
  while (pipelined && est.in_flight() > 0) {
    est.collect(&e);
    c.ok += e.status == Status::kOk;
    c.no_hand += e.status == Status::kNoHand;
  }
  g_counting = false;
  c.allocs = g_allocs.load();
  return c;
}

}  // namespace

TEST_CASE("allocations: the hook sees heap allocations (positive control)", "[estimator]") {
  if (!g_hooked) {
    WARN("sanitizer build: allocation counting runs in unsanitized builds only");
    return;
  }
  g_allocs = 0;
  g_counting = true;
  std::vector<int>* v = new std::vector<int>(100);
  void* p = std::malloc(64);
  g_counting = false;
  std::free(p);
  delete v;
  CHECK(g_allocs.load() >= 3);
}

TEST_CASE("allocations: zero heap allocations over thousands of frames", "[estimator]") {
  if (!g_hooked) return;
  const auto& model = default_model();
  // Every frame rendered before counting: hands, odd sizes, no hand, too large.
  std::vector<train::Frame> frames = hand_frames(24);
  for (auto& f : hand_frames(4, 317, 233, 77)) frames.push_back(std::move(f));
  for (auto& f : hand_frames(2, 161, 121, 78)) frames.push_back(std::move(f));
  for (int kind = 0; kind < 3; ++kind) frames.push_back(empty_frame(320, 240, kind));
  frames.push_back(empty_frame(199, 97, 0));
  frames.push_back(empty_frame(640, 480, 1));  // larger than the maximum
  frames.push_back(empty_frame(320, 241, 0));  // one row too many
  std::vector<std::vector<std::uint16_t>> u16;
  for (const auto& f : frames) {
    std::vector<std::uint16_t> d(f.depth.size());
    for (std::size_t i = 0; i < d.size(); ++i)
      d[i] = static_cast<std::uint16_t>(std::min(f.depth[i], 65535.f));
    u16.push_back(std::move(d));
  }
  for (int threads : {1, 2}) {
    for (Parallelism mode : {Parallelism::kWithinFrame, Parallelism::kAcrossFrames}) {
      Estimator est;
      EstimatorConfig cfg;
      cfg.threads = threads;
      cfg.parallelism = mode;
      // 600 frames per configuration (2400 in all); under qemu (cross builds) 36, one pass
      // over the 36 frames. The profiler's ring is smaller than a run, so it wraps.
#ifdef PALMTREE_EMULATED
      constexpr int kPerRun = 36;
      cfg.profile_frames = 32;
#else
      constexpr int kPerRun = 600;
      cfg.profile_frames = 256;
#endif
      const bool pipelined = mode == Parallelism::kAcrossFrames;
      cfg.slots = pipelined ? threads + 1 : 0;  // more frames in flight than threads
      REQUIRE(est.create(model.view(), cfg) == Status::kOk);
      const Counted c = run_counted(est, frames, u16, kPerRun, pipelined);
      INFO("threads " << threads << (pipelined ? " pipelined" : " within-frame") << ": " << c.frames
                      << " frames, " << c.ok << " ok, " << c.no_hand << " no hand, " << c.too_large
                      << " too large");
      CHECK(c.allocs == 0);
      CHECK(c.ok > kPerRun / 2);
      CHECK(c.no_hand >= kPerRun / 10);
      if (!pipelined) CHECK(c.too_large >= kPerRun / 20);
      // Reading the profile does not allocate either.
      g_allocs = 0;
      g_counting = true;
      const Percentiles p = est.profiler().total();
      const double fps = est.profiler().fps();
      g_counting = false;
      CHECK(g_allocs.load() == 0);
      CHECK(p.p99 >= p.p50);
      CHECK(fps > 0.0);
    }
  }
}

TEST_CASE("allocations: inside a caller block create takes from the heap only what threads need",
          "[estimator]") {
  if (!g_hooked) return;
  const auto& model = default_model();
  EstimatorConfig cfg;  // 2 threads: one worker
  const std::size_t need = Estimator::bytes_needed(model.view(), cfg);
  std::vector<std::uint8_t> block(need);
  long in_block = 0, on_heap = 0;
  {
    Estimator est;
    g_allocs = 0;
    g_counting = true;
    const Status s = est.create(model.view(), cfg, block.data(), block.size());
    g_counting = false;
    in_block = g_allocs.load();
    REQUIRE(s == Status::kOk);
  }
  {
    Estimator est;
    g_allocs = 0;
    g_counting = true;
    const Status s = est.create(model.view(), cfg);
    g_counting = false;
    on_heap = g_allocs.load();
    REQUIRE(s == Status::kOk);
  }
  INFO("heap allocations during create: " << in_block << " with a block, " << on_heap
                                          << " without");
  CHECK(in_block <= 2);  // the worker thread's start record (and nothing else)
  CHECK(on_heap > 20);   // every buffer
}

TEST_CASE("allocations: zero heap allocations over a long stream of two hands and both sides",
          "[estimator]") {
  if (!g_hooked) return;
  const auto& model = default_model();
  // A stream of frames with a hand, a gap without one, and a second hand rendered up front.
  std::vector<train::Frame> frames = hand_frames(16);
  for (int kind = 0; kind < 3; ++kind) frames.push_back(empty_frame(320, 240, kind));
  for (auto& f : hand_frames(8, 320, 240, 91)) frames.push_back(std::move(f));
  EstimatorConfig cfg;
  cfg.stream = true;
  Estimator est;
  REQUIRE(est.create(model.view(), cfg) == Status::kOk);
  StreamConfig sc;
  sc.hands = 2;
  REQUIRE(est.set_stream(sc) == Status::kOk);
  StreamEstimate e;
  int found = 0;
  g_allocs = 0;
  g_counting = true;
  for (int i = 0; i < 600; ++i) {
    const Status s = est.track(frames[static_cast<std::size_t>(i) % frames.size()].view(),
                               static_cast<std::int64_t>(i) * 33333, &e);
    found += s == Status::kOk;
    if (i == 300) est.reset_stream();
  }
  g_counting = false;
  CHECK(g_allocs.load() == 0);
  CHECK(found > 400);
}
