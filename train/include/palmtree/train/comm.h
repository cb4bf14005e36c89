// The collectives the data-parallel trainer needs (docs/training.md, "Training on many ranks").
//
// A Comm is a group of ranks that each hold a shard of the training data. Every collective is
// called by every rank in the same order. Before it moves any data, each collective agrees on
// the ranks' status: a rank whose work failed calls fail() instead of its next collective, and
// then every rank throws RankFailed naming that rank and its message, instead of hanging or
// running on.
//
// Implementations: SerialComm (one rank: today's single-process trainer), ThreadComm (ranks as
// threads of one process, for the tests) and, when built with PALMTREE_MPI, MpiComm
// (mpi_comm.h) over MPI_COMM_WORLD.
#pragma once

#include <palmtree/train/frame.h>

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

namespace palmtree::train {

// Thrown on every rank when a rank reported a failure (fail()): its what() names the rank.
class RankFailed : public Error {
 public:
  RankFailed(int rank, const std::string& msg)
      : Error("rank " + std::to_string(rank) + ": " + msg), rank_(rank) {}
  int rank() const { return rank_; }

 private:
  int rank_;
};

// Traffic counters (bytes this rank put into collectives, and how many it called).
struct CommStats {
  std::uint64_t allreduce_calls = 0, allreduce_bytes = 0;
  std::uint64_t gather_calls = 0, gather_bytes = 0;
  double seconds = 0.0;  // wall time inside collectives, waiting for the other ranks included
};

class Comm {
 public:
  virtual ~Comm() = default;
  virtual int rank() const = 0;
  virtual int size() const = 0;

  // Sums n int64 values element-wise over the ranks, in place. Integer sums: the result does
  // not depend on the number of ranks or on the order of the contributions.
  void allreduce_sum(std::int64_t* data, std::size_t n);
  // Every rank's bytes, concatenated in rank order; offsets (size() + 1 entries) delimit them.
  std::vector<std::uint8_t> allgather(const std::vector<std::uint8_t>& mine,
                                      std::vector<std::size_t>& offsets);
  // send[r] goes to rank r; returns what each rank sent to this one, in rank order.
  std::vector<std::vector<std::uint8_t>> alltoall(
      const std::vector<std::vector<std::uint8_t>>& send);
  // Agrees that every rank reached this point with no failure (else throws RankFailed).
  void check() { sync(nullptr); }
  // Reports this rank's failure to the others in place of its next collective, then throws
  // RankFailed (of the lowest failing rank) like every other rank does.
  [[noreturn]] void fail(const std::string& message);
  // True once a failure has been agreed on: the group must not be used again.
  bool failed() const { return failed_; }
  const CommStats& stats() const { return stats_; }

 protected:
  // Transport, called by every rank with matching arguments.
  virtual void raw_allreduce_sum(std::int64_t* data, std::size_t n) = 0;
  virtual std::vector<std::uint8_t> raw_allgather(const std::vector<std::uint8_t>& mine,
                                                  std::vector<std::size_t>& offsets) = 0;
  virtual std::vector<std::vector<std::uint8_t>> raw_alltoall(
      const std::vector<std::vector<std::uint8_t>>& send) = 0;

 private:
  void sync(const std::string* failure);
  bool failed_ = false;
  CommStats stats_;
};

// One rank: the collectives copy.
class SerialComm final : public Comm {
 public:
  int rank() const override { return 0; }
  int size() const override { return 1; }

 protected:
  void raw_allreduce_sum(std::int64_t*, std::size_t) override {}
  std::vector<std::uint8_t> raw_allgather(const std::vector<std::uint8_t>& mine,
                                          std::vector<std::size_t>& offsets) override {
    offsets = {0, mine.size()};
    return mine;
  }
  std::vector<std::vector<std::uint8_t>> raw_alltoall(
      const std::vector<std::vector<std::uint8_t>>& send) override {
    return send;
  }
};

// N ranks as threads of one process (tests): make_group(n) returns one Comm per rank, each to
// be used by its own thread.
class ThreadComm final : public Comm {
 public:
  static std::vector<std::unique_ptr<Comm>> make_group(int n);
  int rank() const override { return rank_; }
  int size() const override;

  struct Shared;  // the group's rendezvous

 protected:
  void raw_allreduce_sum(std::int64_t* data, std::size_t n) override;
  std::vector<std::uint8_t> raw_allgather(const std::vector<std::uint8_t>& mine,
                                          std::vector<std::size_t>& offsets) override;
  std::vector<std::vector<std::uint8_t>> raw_alltoall(
      const std::vector<std::vector<std::uint8_t>>& send) override;

 private:
  ThreadComm(std::shared_ptr<Shared> s, int rank) : shared_(std::move(s)), rank_(rank) {}
  std::shared_ptr<Shared> shared_;
  int rank_;
};

// The process's communicator: MPI_COMM_WORLD when the process was started by mpirun or srun
// (and the build has PALMTREE_MPI), else a SerialComm. init_world() must be called before
// any other use (it calls MPI_Init); finalize_world() at exit.
Comm& world();
void init_world(int* argc, char*** argv);
void finalize_world();
// Aborts every rank (MPI_Abort) after a failure that cannot be reported collectively.
[[noreturn]] void abort_world(int code);
bool mpi_built();
// True when the environment says this process is one rank of a job started by mpirun or srun.
bool launched_by_mpi();

}  // namespace palmtree::train
