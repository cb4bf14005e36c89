#include <palmtree/thread_pool.h>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace palmtree {
namespace {

// Spin iterations before blocking (a few microseconds to tens of them): the jobs of one frame
// follow each other closely, and a condition-variable wake-up costs tens of microseconds; a
// longer spin steals the core from the caller when the machine is oversubscribed.
constexpr int kSpins = 2000;

inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
  _mm_pause();
#elif defined(__aarch64__) || defined(__arm__)
  __asm__ __volatile__("yield");
#endif
}

}  // namespace

bool ThreadPool::start(int threads) {
  if (size_ != 0 || threads < 1 || threads > kMaxThreads) return false;
  for (int w = 1; w < threads; ++w) {
    Slot& s = slots_[w];
    s.quit = false;
    s.fn = nullptr;
    s.ctx = nullptr;
    s.posted.store(0);
    s.done.store(0);
  }
  size_ = threads;
  for (int w = 1; w < threads; ++w) threads_[w] = std::thread([this, w] { worker_main(w); });
  return true;
}

void ThreadPool::stop() {
  for (int w = 1; w < size_; ++w) {
    wait(w);
    {
      std::lock_guard<std::mutex> lock(slots_[w].m);
      slots_[w].quit = true;
    }
    slots_[w].cv.notify_one();
  }
  for (int w = 1; w < size_; ++w)
    if (threads_[w].joinable()) threads_[w].join();
  size_ = 0;
}

void ThreadPool::worker_main(int index) {
  Slot& s = slots_[index];
  std::uint64_t seen = 0;
  for (;;) {
    bool have = false;
    for (int i = 0; i < kSpins; ++i) {
      if (s.posted.load(std::memory_order_acquire) != seen) {
        have = true;
        break;
      }
      cpu_relax();
    }
    if (!have) {
      std::unique_lock<std::mutex> lock(s.m);
      s.cv.wait(lock, [&] { return s.quit || s.posted.load(std::memory_order_acquire) != seen; });
      if (s.posted.load(std::memory_order_acquire) == seen) return;  // quit with nothing posted
    }
    seen = s.posted.load(std::memory_order_acquire);
    if (s.fn != nullptr)
      s.fn(s.ctx);
    else
      grab_tasks(index);
    {
      std::lock_guard<std::mutex> lock(s.m);
      s.done.store(seen, std::memory_order_release);
    }
    s.done_cv.notify_all();
  }
}

bool ThreadPool::dispatch(int worker, JobFn fn, void* ctx) {
  if (worker < 1 || worker >= size_ || busy(worker)) return false;
  Slot& s = slots_[worker];
  {
    std::lock_guard<std::mutex> lock(s.m);
    s.fn = fn;
    s.ctx = ctx;
    s.posted.store(s.posted.load(std::memory_order_relaxed) + 1, std::memory_order_release);
  }
  s.cv.notify_one();
  return true;
}

bool ThreadPool::post(int worker, JobFn fn, void* ctx) {
  if (fn == nullptr) return false;
  return dispatch(worker, fn, ctx);
}

bool ThreadPool::busy(int worker) const {
  if (worker < 1 || worker >= size_) return false;
  const Slot& s = slots_[worker];
  return s.done.load(std::memory_order_acquire) != s.posted.load(std::memory_order_acquire);
}

void ThreadPool::wait(int worker) {
  if (worker < 1 || worker >= size_) return;
  Slot& s = slots_[worker];
  const std::uint64_t target = s.posted.load(std::memory_order_acquire);
  for (int i = 0; i < kSpins; ++i) {
    if (s.done.load(std::memory_order_acquire) == target) return;
    cpu_relax();
  }
  std::unique_lock<std::mutex> lock(s.m);
  s.done_cv.wait(lock, [&] { return s.done.load(std::memory_order_acquire) == target; });
}

void ThreadPool::grab_tasks(int thread) {
  for (;;) {
    const int t = next_task_.fetch_add(1, std::memory_order_relaxed);
    if (t >= task_count_) return;
    task_fn_(task_ctx_, t, thread);
  }
}

void ThreadPool::parallel_for(int count, TaskFn fn, void* ctx) {
  if (count <= 0 || fn == nullptr) return;
  if (size_ <= 1 || count == 1) {
    for (int t = 0; t < count; ++t) fn(ctx, t, 0);
    return;
  }
  task_fn_ = fn;
  task_ctx_ = ctx;
  task_count_ = count;
  next_task_.store(0, std::memory_order_relaxed);
  const int helpers = count - 1 < size_ - 1 ? count - 1 : size_ - 1;
  for (int w = 1; w <= helpers; ++w) dispatch(w, nullptr, nullptr);
  grab_tasks(0);
  for (int w = 1; w <= helpers; ++w) wait(w);
}

}  // namespace palmtree
