// Helpers shared by the trainers (pose_train.cpp, gesture_train.cpp): a parallel loop and the
// seed mixing that gives every frame and stage its own random stream.
#pragma once

#include <palmtree/train/comm.h>

#include <algorithm>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <exception>
#include <mutex>
#include <thread>
#include <type_traits>
#include <utility>
#include <vector>

namespace palmtree::train::detail {

// fn(i, t) for i in [0, n), t the worker (< threads). The calling thread is worker 0; one
// worker, or one item, runs inline without starting a thread (the forest trainer calls this
// tens of thousands of times a stage).
template <typename F>
void parallel_for(std::size_t n, int threads, F&& fn) {
  threads = static_cast<int>(std::min<std::size_t>(static_cast<std::size_t>(std::max(1, threads)),
                                                   std::max<std::size_t>(n, 1)));
  if (threads == 1) {
    for (std::size_t i = 0; i < n; ++i) fn(i, 0);
    return;
  }
  std::atomic<std::size_t> next{0};
  std::mutex err_mu;
  std::exception_ptr err;
  auto work = [&](int t) {
    try {
      for (std::size_t i = next++; i < n; i = next++) fn(i, t);
    } catch (...) {
      std::lock_guard<std::mutex> l(err_mu);
      if (!err) err = std::current_exception();
      next = n;
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work, t);
  work(0);
  for (auto& th : pool) th.join();
  if (err) std::rethrow_exception(err);
}

inline std::uint64_t seed_mix(std::uint64_t a, std::uint64_t b) {
  std::uint64_t x = a * 0x9E3779B97F4A7C15ull ^ (b + 0x632BE59BD9B4E019ull + (a << 6) + (a >> 2));
  x ^= x >> 31;
  x *= 0xBF58476D1CE4E5B9ull;
  x ^= x >> 27;
  return x;
}

// Per-item values of this rank (ids[i], local[i]), of every rank's items sorted by id: the
// same vector on every rank, and for any split of the items into ranks.
template <typename T>
std::vector<T> gather_ordered(Comm& comm, const std::vector<std::uint64_t>& ids,
                              const std::vector<T>& local) {
  static_assert(std::is_trivially_copyable_v<T>);
  std::vector<std::uint8_t> mine;
  mine.reserve(local.size() * (8 + sizeof(T)));
  for (std::size_t i = 0; i < local.size(); ++i) {
    const auto* pg = reinterpret_cast<const std::uint8_t*>(&ids[i]);
    const auto* pv = reinterpret_cast<const std::uint8_t*>(&local[i]);
    mine.insert(mine.end(), pg, pg + 8);
    mine.insert(mine.end(), pv, pv + sizeof(T));
  }
  std::vector<std::size_t> off;
  const std::vector<std::uint8_t> all = comm.allgather(mine, off);
  const std::size_t rec = 8 + sizeof(T), n = all.size() / rec;
  std::vector<std::pair<std::uint64_t, std::size_t>> order(n);
  for (std::size_t k = 0; k < n; ++k) {
    std::memcpy(&order[k].first, all.data() + k * rec, 8);
    order[k].second = k;
  }
  std::sort(order.begin(), order.end());
  std::vector<T> out(n);
  for (std::size_t k = 0; k < n; ++k)
    std::memcpy(&out[k], all.data() + order[k].second * rec + 8, sizeof(T));
  return out;
}

inline std::size_t global_count(Comm& comm, std::size_t n) {
  std::int64_t v = static_cast<std::int64_t>(n);
  comm.allreduce_sum(&v, 1);
  return static_cast<std::size_t>(v);
}

// This rank's shard of n items: item g on rank g mod size.
inline std::vector<std::size_t> shard_of(const Comm& comm, std::size_t n) {
  std::vector<std::size_t> out;
  for (std::size_t g = static_cast<std::size_t>(comm.rank()); g < n;
       g += static_cast<std::size_t>(comm.size()))
    out.push_back(g);
  return out;
}

}  // namespace palmtree::train::detail
