// Comm's status protocol, the one-process groups (SerialComm, ThreadComm) and the process's
// world communicator without MPI (mpi_comm.cpp provides it with MPI).
#include <palmtree/train/comm.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <limits>

namespace palmtree::train {

void Comm::sync(const std::string* failure) {
  if (failed_) throw Error("communicator used after a rank failed");
  // One flag per rank: which ranks failed since the last collective.
  std::vector<std::int64_t> flags(static_cast<std::size_t>(size()), 0);
  flags[static_cast<std::size_t>(rank())] = failure ? 1 : 0;
  raw_allreduce_sum(flags.data(), flags.size());
  int first = -1;
  for (std::size_t r = 0; r < flags.size() && first < 0; ++r)
    if (flags[r]) first = static_cast<int>(r);
  if (first < 0) return;
  // The failing ranks' messages reach every rank; the lowest rank's is reported.
  std::vector<std::uint8_t> mine;
  if (failure) mine.assign(failure->begin(), failure->end());
  std::vector<std::size_t> off;
  const std::vector<std::uint8_t> all = raw_allgather(mine, off);
  failed_ = true;
  const auto b = static_cast<std::ptrdiff_t>(off[static_cast<std::size_t>(first)]);
  const auto e = static_cast<std::ptrdiff_t>(off[static_cast<std::size_t>(first) + 1]);
  throw RankFailed(first, std::string(all.begin() + b, all.begin() + e));
}

void Comm::fail(const std::string& message) {
  sync(&message);
  // sync() throws whenever a failure was reported, and this one was.
  throw RankFailed(rank(), message);
}

namespace {
struct Timed {
  double& total;
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
  ~Timed() {
    total += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
};
}  // namespace

void Comm::allreduce_sum(std::int64_t* data, std::size_t n) {
  Timed t{stats_.seconds};
  sync(nullptr);
  ++stats_.allreduce_calls;
  stats_.allreduce_bytes += 8 * n;
  if (size() > 1 && n) raw_allreduce_sum(data, n);
}

std::vector<std::uint8_t> Comm::allgather(const std::vector<std::uint8_t>& mine,
                                          std::vector<std::size_t>& offsets) {
  Timed t{stats_.seconds};
  sync(nullptr);
  ++stats_.gather_calls;
  stats_.gather_bytes += mine.size();
  return raw_allgather(mine, offsets);
}

std::vector<std::vector<std::uint8_t>> Comm::alltoall(
    const std::vector<std::vector<std::uint8_t>>& send) {
  if (send.size() != static_cast<std::size_t>(size()))
    throw Error("alltoall: one buffer per rank expected");
  Timed t{stats_.seconds};
  sync(nullptr);
  ++stats_.gather_calls;
  for (const auto& s : send) stats_.gather_bytes += s.size();
  return raw_alltoall(send);
}

// --- ThreadComm ---------------------------------------------------------------------------------
struct ThreadComm::Shared {
  int n = 1;
  std::mutex mu;
  std::condition_variable cv;
  int arrived = 0;
  std::uint64_t generation = 0;
  std::vector<std::vector<std::uint8_t>> slot;              // per rank
  std::vector<std::vector<std::vector<std::uint8_t>>> a2a;  // per rank: its sends

  void barrier() {
    std::unique_lock<std::mutex> lk(mu);
    const std::uint64_t g = generation;
    if (++arrived == n) {
      arrived = 0;
      ++generation;
      cv.notify_all();
    } else {
      cv.wait(lk, [&] { return generation != g; });
    }
  }
};

std::vector<std::unique_ptr<Comm>> ThreadComm::make_group(int n) {
  if (n < 1) throw Error("ThreadComm: a group needs at least one rank");
  auto s = std::make_shared<Shared>();
  s->n = n;
  s->slot.resize(static_cast<std::size_t>(n));
  s->a2a.resize(static_cast<std::size_t>(n));
  std::vector<std::unique_ptr<Comm>> out;
  for (int r = 0; r < n; ++r) out.push_back(std::unique_ptr<Comm>(new ThreadComm(s, r)));
  return out;
}

int ThreadComm::size() const { return shared_->n; }

void ThreadComm::raw_allreduce_sum(std::int64_t* data, std::size_t n) {
  Shared& s = *shared_;
  auto& mine = s.slot[static_cast<std::size_t>(rank_)];
  mine.resize(8 * n);
  std::memcpy(mine.data(), data, 8 * n);
  s.barrier();
  for (std::size_t i = 0; i < n; ++i) {
    std::int64_t sum = 0;
    for (int r = 0; r < s.n; ++r) {
      std::int64_t v;
      std::memcpy(&v, s.slot[static_cast<std::size_t>(r)].data() + 8 * i, 8);
      sum += v;
    }
    data[i] = sum;
  }
  s.barrier();
}

std::vector<std::uint8_t> ThreadComm::raw_allgather(const std::vector<std::uint8_t>& mine,
                                                    std::vector<std::size_t>& offsets) {
  Shared& s = *shared_;
  s.slot[static_cast<std::size_t>(rank_)] = mine;
  s.barrier();
  std::vector<std::uint8_t> all;
  offsets.assign(1, 0);
  for (int r = 0; r < s.n; ++r) {
    const auto& b = s.slot[static_cast<std::size_t>(r)];
    all.insert(all.end(), b.begin(), b.end());
    offsets.push_back(all.size());
  }
  s.barrier();
  return all;
}

std::vector<std::vector<std::uint8_t>> ThreadComm::raw_alltoall(
    const std::vector<std::vector<std::uint8_t>>& send) {
  Shared& s = *shared_;
  s.a2a[static_cast<std::size_t>(rank_)] = send;
  s.barrier();
  std::vector<std::vector<std::uint8_t>> recv(static_cast<std::size_t>(s.n));
  for (int r = 0; r < s.n; ++r)
    recv[static_cast<std::size_t>(r)] =
        s.a2a[static_cast<std::size_t>(r)][static_cast<std::size_t>(rank_)];
  s.barrier();
  return recv;
}

bool launched_by_mpi() {
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE"})
    if (std::getenv(v) != nullptr) return true;
  return false;
}

#ifndef PALMTREE_HAVE_MPI
namespace {
SerialComm& serial_world() {
  static SerialComm c;
  return c;
}
}  // namespace
Comm& world() { return serial_world(); }
void init_world(int*, char***) {}
void finalize_world() {}
void abort_world(int code) { std::exit(code); }
bool mpi_built() { return false; }
#endif

}  // namespace palmtree::train
