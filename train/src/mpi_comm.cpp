// The world communicator on Open MPI (PALMTREE_MPI builds): MPI_COMM_WORLD when the process
// was started by mpirun or srun, else one rank without MPI at all.
#ifdef PALMTREE_HAVE_MPI
#include <mpi.h>
#include <palmtree/train/comm.h>

#include <cstdio>
#include <cstdlib>
#include <limits>

namespace palmtree::train {
namespace {

// Collectives take int counts: large buffers go in pieces of at most this many bytes.
constexpr std::size_t kMaxPiece = std::size_t{1} << 30;

void check_mpi(int rc, const char* what) {
  if (rc == MPI_SUCCESS) return;
  char msg[MPI_MAX_ERROR_STRING];
  int len = 0;
  MPI_Error_string(rc, msg, &len);
  std::fprintf(stderr, "palmtree: %s failed: %.*s\n", what, len, msg);
  MPI_Abort(MPI_COMM_WORLD, 3);
  std::abort();
}

int to_int(std::size_t n, const char* what) {
  if (n > static_cast<std::size_t>(std::numeric_limits<int>::max()))
    throw Error(std::string(what) + ": a rank's buffer is over 2 GiB");
  return static_cast<int>(n);
}

class MpiComm final : public Comm {
 public:
  MpiComm() {
    MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
    MPI_Comm_size(MPI_COMM_WORLD, &size_);
  }
  int rank() const override { return rank_; }
  int size() const override { return size_; }

 protected:
  void raw_allreduce_sum(std::int64_t* data, std::size_t n) override {
    const std::size_t piece = kMaxPiece / 8;
    for (std::size_t i = 0; i < n; i += piece) {
      const int c = static_cast<int>(std::min(piece, n - i));
      check_mpi(MPI_Allreduce(MPI_IN_PLACE, data + i, c, MPI_INT64_T, MPI_SUM, MPI_COMM_WORLD),
                "MPI_Allreduce");
    }
  }
  std::vector<std::uint8_t> raw_allgather(const std::vector<std::uint8_t>& mine,
                                          std::vector<std::size_t>& offsets) override {
    const std::int64_t n = static_cast<std::int64_t>(mine.size());
    std::vector<std::int64_t> sizes(static_cast<std::size_t>(size_));
    check_mpi(MPI_Allgather(&n, 1, MPI_INT64_T, sizes.data(), 1, MPI_INT64_T, MPI_COMM_WORLD),
              "MPI_Allgather");
    offsets.assign(1, 0);
    for (std::int64_t s : sizes) offsets.push_back(offsets.back() + static_cast<std::size_t>(s));
    std::vector<int> counts(static_cast<std::size_t>(size_)), displs(counts.size());
    for (std::size_t r = 0; r < counts.size(); ++r) {
      counts[r] = to_int(static_cast<std::size_t>(sizes[r]), "allgather");
      displs[r] = to_int(offsets[r], "allgather");
    }
    to_int(offsets.back(), "allgather");
    std::vector<std::uint8_t> all(offsets.back());
    check_mpi(MPI_Allgatherv(mine.data(), counts[static_cast<std::size_t>(rank_)], MPI_BYTE,
                             all.data(), counts.data(), displs.data(), MPI_BYTE, MPI_COMM_WORLD),
              "MPI_Allgatherv");
    return all;
  }
  std::vector<std::vector<std::uint8_t>> raw_alltoall(
      const std::vector<std::vector<std::uint8_t>>& send) override {
    const std::size_t R = static_cast<std::size_t>(size_);
    std::vector<int> scount(R), rcount(R), sdispl(R), rdispl(R);
    std::size_t stotal = 0;
    for (std::size_t r = 0; r < R; ++r) {
      scount[r] = to_int(send[r].size(), "alltoall");
      sdispl[r] = to_int(stotal, "alltoall");
      stotal += send[r].size();
    }
    to_int(stotal, "alltoall");
    check_mpi(MPI_Alltoall(scount.data(), 1, MPI_INT, rcount.data(), 1, MPI_INT, MPI_COMM_WORLD),
              "MPI_Alltoall");
    std::size_t rtotal = 0;
    for (std::size_t r = 0; r < R; ++r) {
      rdispl[r] = to_int(rtotal, "alltoall");
      rtotal += static_cast<std::size_t>(rcount[r]);
    }
    to_int(rtotal, "alltoall");
    std::vector<std::uint8_t> sbuf;
    sbuf.reserve(stotal);
    for (const auto& s : send) sbuf.insert(sbuf.end(), s.begin(), s.end());
    std::vector<std::uint8_t> rbuf(rtotal);
    check_mpi(MPI_Alltoallv(sbuf.data(), scount.data(), sdispl.data(), MPI_BYTE, rbuf.data(),
                            rcount.data(), rdispl.data(), MPI_BYTE, MPI_COMM_WORLD),
              "MPI_Alltoallv");
    std::vector<std::vector<std::uint8_t>> recv(R);
    for (std::size_t r = 0; r < R; ++r)
      recv[r].assign(rbuf.begin() + rdispl[r], rbuf.begin() + rdispl[r] + rcount[r]);
    return recv;
  }

 private:
  int rank_ = 0, size_ = 1;
};

SerialComm& serial_world() {
  static SerialComm c;
  return c;
}
std::unique_ptr<MpiComm>& mpi_world() {
  static std::unique_ptr<MpiComm> c;
  return c;
}

}  // namespace

Comm& world() {
  if (mpi_world()) return *mpi_world();
  return serial_world();
}

void init_world(int* argc, char*** argv) {
  if (mpi_world() || !launched_by_mpi()) return;
  int provided = 0;
  // Collectives are called from one thread; the others only compute.
  check_mpi(MPI_Init_thread(argc, argv, MPI_THREAD_FUNNELED, &provided), "MPI_Init_thread");
  // Errors come back as return codes (check_mpi prints them and aborts the job).
  MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
  mpi_world() = std::make_unique<MpiComm>();
}

void finalize_world() {
  if (!mpi_world()) return;
  mpi_world().reset();
  MPI_Finalize();
}

void abort_world(int code) {
  if (mpi_world()) MPI_Abort(MPI_COMM_WORLD, code);
  std::exit(code);
}

bool mpi_built() { return true; }

}  // namespace palmtree::train
#endif
