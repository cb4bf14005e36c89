// A fixed pool of worker threads for the runtime (see docs/runtime.md, "Threads").
//
// The threads are created once in start() and joined in stop(); nothing is allocated and no
// thread is created afterwards. A pool of size N has N - 1 worker threads: the calling thread
// is the N-th and takes part in parallel_for(). Size 1 has no worker thread at all and runs
// everything inline on the caller.
//
// Two ways to use it (not at the same time):
//  * parallel_for(count, fn, ctx): fn(ctx, task, thread) for every task in [0, count), spread
//    over all N threads (the caller included), returning when every task is done. Tasks are
//    taken dynamically, so callers that need deterministic results must make the outcome of a
//    task independent of the thread that ran it (per-thread scratch is fine when it carries no
//    state between tasks).
//  * post(worker, fn, ctx) / wait(worker): run one job on worker thread `worker` (1 .. N-1)
//    asynchronously and wait for it (the Estimator's frame pipelining).
//
// Waiting spins briefly (the next job of a frame usually follows within microseconds), then
// blocks on a condition variable.
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <thread>

namespace palmtree {

class ThreadPool {
 public:
  static constexpr int kMaxThreads = 16;
  using TaskFn = void (*)(void* ctx, int task, int thread);
  using JobFn = void (*)(void* ctx);

  ThreadPool() = default;
  ~ThreadPool() { stop(); }
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  // Starts threads - 1 workers. False (and a pool of size 0) when threads is not in
  // [1, kMaxThreads] or the pool is already started.
  bool start(int threads);
  // Joins the workers (waits for a posted job to finish first). The pool can start again.
  void stop();
  int size() const { return size_; }

  // See the file comment. count <= 0 does nothing. Not reentrant (fn must not call it).
  void parallel_for(int count, TaskFn fn, void* ctx);

  // Runs fn(ctx) on worker `worker` (1 .. size() - 1). The worker must be idle (waited for).
  // False when the worker does not exist or is busy.
  bool post(int worker, JobFn fn, void* ctx);
  // Waits until the job posted to `worker` is done (returns at once when it is idle).
  void wait(int worker);
  bool busy(int worker) const;

 private:
  struct alignas(64) Slot {
    std::mutex m;
    std::condition_variable cv;       // posted changed or quit
    std::condition_variable done_cv;  // done changed
    JobFn fn = nullptr;               // nullptr: take parallel_for tasks
    void* ctx = nullptr;
    std::atomic<std::uint64_t> posted{0};
    std::atomic<std::uint64_t> done{0};
    bool quit = false;
  };

  void worker_main(int index);
  void grab_tasks(int thread);
  bool dispatch(int worker, JobFn fn, void* ctx);

  int size_ = 0;
  std::array<std::thread, kMaxThreads> threads_{};
  std::array<Slot, kMaxThreads> slots_{};

  // parallel_for state
  TaskFn task_fn_ = nullptr;
  void* task_ctx_ = nullptr;
  int task_count_ = 0;
  std::atomic<int> next_task_{0};
};

}  // namespace palmtree
