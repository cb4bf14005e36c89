// Data-parallel training (docs/training.md): the communicator's collectives and failure
// protocol, forests and pose models identical for any number of ranks (ranks as threads of one
// process, ThreadComm), and the CLI under mpirun (PALMTREE_MPI builds): the same bytes, a
// failing rank, --resume, and bad arguments.
#include <palmtree/train/comm.h>
#include <palmtree/train/forest_train.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <catch2/catch.hpp>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <thread>

#include "../test_util.h"

using namespace palmtree;
using namespace palmtree::train;
using palmtree::test::TempDir;
namespace fs = std::filesystem;

namespace {

// Runs fn(comm) on each rank of an n-rank ThreadComm group, one thread per rank.
template <typename Fn>
void on_ranks(int n, Fn&& fn) {
  auto group = ThreadComm::make_group(n);
  std::vector<std::thread> th;
  for (int r = 0; r < n; ++r) th.emplace_back([&, r] { fn(*group[static_cast<std::size_t>(r)]); });
  for (auto& t : th) t.join();
}

// A toy regression set on a synthetic depth/normal image: targets depend on the features.
struct Toy {
  std::vector<float> depth, normals;
  std::vector<std::uint8_t> mask;
  FeatureContext ctx;
  ForestTrainSet set;
};

void make_toy(Toy& t, int n, std::uint64_t seed) {
  const int W = 96, H = 96;
  t.depth.assign(W * H, 0.f);
  t.normals.assign(3 * W * H, 0.f);
  t.mask.assign(W * H, 1);
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const float z = 400.f + 30.f * std::sin(0.2f * u) * std::cos(0.15f * v);
      t.depth[v * W + u] = z;
      Eigen::Vector3f nn(std::sin(0.2f * u), std::cos(0.15f * v), -1.f);
      nn.normalize();
      for (int c = 0; c < 3; ++c) t.normals[3 * (v * W + u) + c] = nn[c];
    }
  t.ctx = FeatureContext{};
  t.ctx.K = Intrinsics{120.f, 120.f, 48.f, 48.f};
  t.ctx.width = W;
  t.ctx.height = H;
  t.ctx.depth = t.depth.data();
  t.ctx.normals = t.normals.data();
  t.ctx.mask = t.mask.data();
  t.set = ForestTrainSet{};
  t.set.num_joints = 2;
  t.set.add_context(t.ctx);
  std::mt19937 rng(static_cast<std::uint32_t>(seed));
  std::uniform_int_distribution<int> px(20, 75);
  for (int i = 0; i < n; ++i) {
    const int u = px(rng), v = px(rng);
    const Eigen::Vector3f p =
        t.ctx.K.backproject(static_cast<float>(u), static_cast<float>(v), t.depth[v * W + u]);
    const float o[6] = {30.f * std::sin(0.2f * u),   10.f, 5.f * v - 200.f,
                        -20.f * std::cos(0.15f * v), 0.f,  3.f};
    t.set.add_local(0, p, Eigen::Matrix3f::Identity(), o);
    t.set.ids.push_back(static_cast<std::uint64_t>(i) * 7919 + 13);
  }
}

// The samples of `all` whose position in `order` is r mod n, in that order: rank r's shard.
ForestTrainSet shard(const ForestTrainSet& all, const std::vector<std::size_t>& order, int r,
                     int n) {
  ForestTrainSet s;
  s.num_joints = all.num_joints;
  s.contexts = all.contexts;
  const std::size_t D = 3 * static_cast<std::size_t>(all.num_joints);
  for (std::size_t k = static_cast<std::size_t>(r); k < order.size();
       k += static_cast<std::size_t>(n)) {
    const std::size_t i = order[k];
    s.samples.push_back(all.samples[i]);
    s.targets.insert(s.targets.end(), all.targets.begin() + static_cast<std::ptrdiff_t>(D * i),
                     all.targets.begin() + static_cast<std::ptrdiff_t>(D * (i + 1)));
    s.ids.push_back(all.ids[i]);
  }
  return s;
}

ForestTrainParams toy_params() {
  ForestTrainParams P;
  P.num_trees = 2;
  P.max_depth = 10;
  P.min_samples_leaf = 5;
  P.candidate_features = 30;
  P.offset_range = 30.f;
  P.max_split_samples = 300;  // the subsample is drawn on keys, below the node's size
  P.max_leaf_samples = 40;
  P.seed = 9;
  P.num_threads = 1;
  return P;
}

std::vector<std::uint8_t> train_on_ranks(const ForestTrainSet& all,
                                         const std::vector<std::size_t>& order, int n,
                                         const ForestTrainParams& P, int threads) {
  std::vector<std::vector<std::uint8_t>> out(static_cast<std::size_t>(n));
  on_ranks(n, [&](Comm& c) {
    const ForestTrainSet s = shard(all, order, c.rank(), n);
    ForestTrainParams p = P;
    p.num_threads = threads;
    out[static_cast<std::size_t>(c.rank())] =
        train_forest(s, SplitFeatures::kMixed, p, {}, nullptr, &c).serialize();
  });
  for (int r = 1; r < n; ++r) REQUIRE(out[static_cast<std::size_t>(r)] == out[0]);
  return out[0];
}

}  // namespace

TEST_CASE("comm: integer sums and gathers are the same for any number of ranks", "[training]") {
  for (int n : {1, 2, 3, 5}) {
    on_ranks(n, [&](Comm& c) {
      std::vector<std::int64_t> v = {c.rank() + 1, -7 * c.rank(), std::int64_t{1} << 40};
      c.allreduce_sum(v.data(), v.size());
      CHECK(v[0] == n * (n + 1) / 2);
      CHECK(v[1] == -7 * n * (n - 1) / 2);
      CHECK(v[2] == n * (std::int64_t{1} << 40));
      std::vector<std::size_t> off;
      const std::vector<std::uint8_t> mine(static_cast<std::size_t>(c.rank()),
                                           static_cast<std::uint8_t>(c.rank()));
      const auto all = c.allgather(mine, off);
      REQUIRE(off.size() == static_cast<std::size_t>(n) + 1);
      CHECK(all.size() == static_cast<std::size_t>(n * (n - 1) / 2));
      for (int r = 0; r < n; ++r)
        for (std::size_t k = off[r]; k < off[r + 1]; ++k) CHECK(all[k] == r);
      std::vector<std::vector<std::uint8_t>> send(static_cast<std::size_t>(n));
      for (int r = 0; r < n; ++r)
        send[static_cast<std::size_t>(r)] = {static_cast<std::uint8_t>(10 * c.rank() + r)};
      const auto got = c.alltoall(send);
      for (int r = 0; r < n; ++r) CHECK(got[static_cast<std::size_t>(r)][0] == 10 * r + c.rank());
    });
  }
}

TEST_CASE("comm: a rank's failure is reported on every rank, naming it", "[training]") {
  std::vector<std::string> what(3);
  on_ranks(3, [&](Comm& c) {
    try {
      if (c.rank() == 1) c.fail("cannot read frame 17");
      std::int64_t x = 1;
      c.allreduce_sum(&x, 1);  // ranks 0 and 2 are here when rank 1 fails
      what[static_cast<std::size_t>(c.rank())] = "no error";
    } catch (const RankFailed& e) {
      CHECK(e.rank() == 1);
      what[static_cast<std::size_t>(c.rank())] = e.what();
      CHECK(c.failed());
    }
  });
  for (const auto& w : what) CHECK(w == "rank 1: cannot read frame 17");
}

TEST_CASE("forest: the same bytes over any partition of the samples, in any order, for 1-3 ranks",
          "[training][forest]") {
  Toy t;
  make_toy(t, 3000, 4);
  const ForestTrainParams P = toy_params();
  std::vector<std::size_t> order(t.set.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  const std::vector<std::uint8_t> one = train_on_ranks(t.set, order, 1, P, 1);
  // The forest really split (a test that every rank agrees on a single leaf would pass too).
  const Forest f = Forest::deserialize(one.data(), one.size());
  CHECK(f.nodes.size() > 50);
  std::mt19937 rng(5);
  std::shuffle(order.begin(), order.end(), rng);
  CHECK(train_on_ranks(t.set, order, 1, P, 2) == one);  // shuffled, 2 threads
  CHECK(train_on_ranks(t.set, order, 2, P, 1) == one);
  std::shuffle(order.begin(), order.end(), rng);
  CHECK(train_on_ranks(t.set, order, 3, P, 2) == one);
  // Bagging too: the Poisson bootstrap is drawn from the ids.
  ForestTrainParams B = P;
  B.bootstrap = true;
  const std::vector<std::uint8_t> bag1 = train_on_ranks(t.set, order, 1, B, 1);
  CHECK(bag1 != one);
  CHECK(train_on_ranks(t.set, order, 3, B, 1) == bag1);
  // Another seed gives another forest (the comparisons above could not all pass by accident).
  ForestTrainParams S = P;
  S.seed = 10;
  CHECK(train_on_ranks(t.set, order, 2, S, 1) != one);
}

namespace {

// A small pose model's training: one tree per stage, `samples` wrist and MCP points per frame
// (half of it per finger stage), one thread.
PoseTrainConfig small_config(int depth, int candidates, int samples) {
  PoseTrainConfig c;
  c.forest.num_trees = 1;
  c.forest.max_depth = depth;
  c.forest.candidate_features = candidates;
  c.forest.min_samples_leaf = 5;
  c.wrist_samples = samples;
  c.mcp_samples = samples;
  c.finger_samples = samples / 2;
  c.threads = 1;
  return c;
}

}  // namespace

TEST_CASE("pose model: 1, 2 and 3 ranks train the same bytes", "[training][pose]") {
  PoseTrainConfig c = small_config(6, 20, 12);
  c.seed = 3;
  c.scale_norm = true;  // its calibration reduces over every rank's frames
  SynthConfig sc;
  sc.dist_min = 300;
  sc.dist_max = 450;
  SynthGenerator gen(sc, 21);
  const FrameSource src{24, [&](std::size_t i) { return gen.render(i); }};
  const TempDir dir("dist");
  auto bytes = [&](int n) {
    std::vector<std::string> files(static_cast<std::size_t>(n));
    on_ranks(n, [&](Comm& comm) {
      PoseTrainConfig cc = c;
      cc.comm = &comm;
      const PoseModel m = train_pose_model(cc, src);
      files[static_cast<std::size_t>(comm.rank())] =
          dir.file("m" + std::to_string(n) + "_" + std::to_string(comm.rank()) + ".ptpm");
      m.save(files[static_cast<std::size_t>(comm.rank())]);
    });
    std::vector<std::string> out;
    for (const auto& f : files) {
      std::ifstream in(f, std::ios::binary);
      out.emplace_back((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    }
    for (const auto& o : out) REQUIRE(o == out[0]);
    return out[0];
  };
  const std::string one = bytes(1);
  CHECK(one.size() > 10000);
  CHECK(bytes(2) == one);
  CHECK(bytes(3) == one);
}

TEST_CASE("gesture forest: 1 and 3 ranks train the same bytes", "[training][gesture]") {
  PoseTrainConfig c = small_config(4, 10, 8);
  c.finger_mode = FingerMode::kClassify;  // no finger forests: the gesture forest is the rest
  SynthConfig sc;
  sc.dist_min = 300;
  sc.dist_max = 450;
  sc.poses = SynthConfig::Poses::kGestures;
  SynthGenerator gen(sc, 23);
  const FrameSource src{60, [&](std::size_t i) { return gen.render(i); }};
  GestureTrainConfig gc;
  gc.forest = c.forest;
  gc.forest.max_depth = 6;
  gc.samples = 16;
  gc.threads = 1;
  auto bytes = [&](int n) {
    std::vector<std::vector<std::uint8_t>> out(static_cast<std::size_t>(n));
    on_ranks(n, [&](Comm& comm) {
      PoseTrainConfig cc = c;
      cc.comm = &comm;
      PoseModel m = train_pose_model(cc, src);
      GestureTrainConfig g = gc;
      g.comm = &comm;
      train_gestures(m, g, src);
      out[static_cast<std::size_t>(comm.rank())] = m.gesture.serialize();
      for (const auto& t : m.gesture_template)
        for (const auto& p : t)
          for (int k = 0; k < 3; ++k) {
            const float v = p[k];
            const auto* b = reinterpret_cast<const std::uint8_t*>(&v);
            out[static_cast<std::size_t>(comm.rank())].insert(
                out[static_cast<std::size_t>(comm.rank())].end(), b, b + 4);
          }
    });
    for (const auto& o : out) REQUIRE(o == out[0]);
    return out[0];
  };
  const auto one = bytes(1);
  CHECK(one.size() > 1000);
  CHECK(bytes(3) == one);
}

// --- the CLI under mpirun ----------------------------------------------------------------------
#ifdef PALMTREE_TEST_HAVE_MPI
namespace {

struct Run {
  int rc = -1;
  std::string out, err;
};

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// `prefix` runs before the CLI (mpirun and its options, or nothing). Every run is bounded by
// timeout(1): a hang fails the test instead of stalling it.
Run run(const std::string& prefix, const std::string& args, const std::string& env = "") {
  static int n = 0;
  const std::string base =
      (fs::temp_directory_path() /
       ("palmtree_mpi_run_" + std::to_string(::getpid()) + "_" + std::to_string(n++)))
          .string();
  const std::string cmd = "env OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 " +
                          std::string("ASAN_OPTIONS=detect_leaks=0 ") + env + " timeout 300 " +
                          prefix + " " + std::string(PALMTREE_CLI) + " " + args + " >" + base +
                          ".out 2>" + base + ".err";
  const int rc = std::system(cmd.c_str());
  Run r;
  r.rc = WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  r.out = slurp(base + ".out");
  r.err = slurp(base + ".err");
  std::error_code ec;
  fs::remove(base + ".out", ec);
  fs::remove(base + ".err", ec);
  return r;
}

const std::string kMpirun = "mpirun --oversubscribe -np ";
const std::string kSmall =
    "train --synth 40 --seed 3 --trees 2 --depth 6 --candidates 20 --min-leaf 5 "
    "--wrist-samples 12 --mcp-samples 12 --finger-samples 6 --threads 1 --quiet ";

std::size_t count(const std::string& s, const std::string& what) {
  std::size_t n = 0;
  for (auto p = s.find(what); p != std::string::npos; p = s.find(what, p + 1)) ++n;
  return n;
}

}  // namespace

TEST_CASE("mpirun: train gives the same .ptpm alone and on 2 and 3 ranks", "[training][mpi]") {
  const TempDir d("mpi");
  const Run a = run("", kSmall + "--out " + d.file("alone.ptpm"));
  INFO(a.err);
  REQUIRE(a.rc == 0);
  const Run b = run(kMpirun + "2", kSmall + "--out " + d.file("np2.ptpm"));
  INFO(b.err);
  REQUIRE(b.rc == 0);
  // Rank 0 alone writes the model and prints its summary, which records the command (without
  // the options that do not change the model) and its data.
  CHECK(count(b.out, "wrote ") == 1);
  CHECK(b.out.find("\"command\":\"palmtree train --synth 40 --seed 3 --trees 2 --depth 6 "
                   "--candidates 20 --min-leaf 5 --wrist-samples 12 --mcp-samples 12 "
                   "--finger-samples 6\"") != std::string::npos);
  CHECK(b.out.find("\"data\":\"40 frames: 40 synthetic\"") != std::string::npos);
  CHECK(slurp(d.file("np2.ptpm")) == slurp(d.file("alone.ptpm")));
  const Run c = run(kMpirun + "3", kSmall + "--out " + d.file("np3.ptpm"));
  REQUIRE(c.rc == 0);
  CHECK(slurp(d.file("np3.ptpm")) == slurp(d.file("alone.ptpm")));
}

TEST_CASE("mpirun: a failing rank stops every rank with one clear error", "[training][mpi]") {
  const TempDir d("mpi");
  // Rank 1 throws after the wrist stage: every rank stops, rank 0 prints rank 1's message once.
  const Run e =
      run(kMpirun + "2", kSmall + "--out " + d.file("m.ptpm"), "PALMTREE_TRAIN_FAULT=1:wrist");
  CHECK(e.rc != 0);
  CHECK(count(e.err, "palmtree train: error: rank 1: fault injected after stage wrist") == 1);
  CHECK_FALSE(fs::exists(d.file("m.ptpm")));
  // Rank 1 dies outright: mpirun ends the job, non-zero, without hanging (timeout would say 124).
  const Run k =
      run(kMpirun + "2", kSmall + "--out " + d.file("k.ptpm"), "PALMTREE_TRAIN_FAULT=1:wrist:exit");
  CHECK(k.rc != 0);
  CHECK(k.rc != 124);
  CHECK_FALSE(fs::exists(d.file("k.ptpm")));
}

TEST_CASE("mpirun: --resume after an interrupted run gives the uninterrupted model",
          "[training][mpi]") {
  const TempDir d("mpi");
  const Run full = run("", kSmall + "--out " + d.file("full.ptpm"));
  REQUIRE(full.rc == 0);
  // Interrupted after the MCP stage (alone), resumed on 2 ranks.
  const std::string w = "--work-dir " + d.file("work") + " ";
  const Run cut = run("", kSmall + w + "--out " + d.file("cut.ptpm"), "PALMTREE_TRAIN_FAULT=0:mcp");
  CHECK(cut.rc != 0);
  CHECK(fs::exists(d.file("work/mcp.ptfr")));
  CHECK_FALSE(fs::exists(d.file("work/thumb_pip.ptfr")));
  const Run res = run(kMpirun + "2", kSmall + w + "--resume --out " + d.file("res.ptpm"));
  INFO(res.err);
  REQUIRE(res.rc == 0);
  CHECK(slurp(d.file("res.ptpm")) == slurp(d.file("full.ptpm")));
  // Other arguments with those checkpoints: refused.
  const Run other = run("", kSmall + w + "--resume --bagging --out " + d.file("o.ptpm"));
  CHECK(other.rc != 0);
  CHECK(other.err.find("other training arguments") != std::string::npos);
}

TEST_CASE("mpirun: bad arguments get one message, from rank 0", "[training][mpi]") {
  const TempDir d("mpi");
  const Run few = run(kMpirun + "3", "train --synth 2 --threads 1 --out " + d.file("m.ptpm"));
  CHECK(few.rc != 0);
  CHECK(count(few.err, "3 ranks but only 2 training frames") == 1);
  // Rank 1 cannot read its dataset (as when a node lacks the file system): one message naming
  // the rank and the path.
  const std::string args = "--threads 1 --quiet --out " + d.file("m.ptpm");
  const std::string missing = d.file("nowhere");
  const Run part =
      run(kMpirun + "1 " + std::string(PALMTREE_CLI) + " train --synth 4 " + args + " : -np 1",
          "train --dataset " + missing + " " + args);
  CHECK(part.rc != 0);
  CHECK(count(part.err, "error: rank 1: ") == 1);
  CHECK(part.err.find(missing) != std::string::npos);
  // A parse error: one message, not one per rank.
  const Run parse =
      run(kMpirun + "2", "train --synth 4 --out " + d.file("p.ptpm") + " --no-such-option");
  CHECK(parse.rc != 0);
  CHECK(count(parse.err, "no-such-option") == 1);
}
#endif
