// palmtree run, end to end: JSON lines on the synthetic source, the same joints with several
// threads, a .ptrec replay of the synthetic frames giving the same joints as the live source,
// Ctrl-C with the final latency table, --show, and clear errors.
#include <fcntl.h>
#include <palmtree/platform/recording.h>
#include <palmtree/platform/synth_source.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <catch2/catch.hpp>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>
#include "../test_util.h"

using palmtree::test::contains;

extern char** environ;

using namespace palmtree;
using namespace palmtree::platform;
namespace fs = std::filesystem;
using nlohmann::json;
using palmtree::test::TempDir;

namespace {

std::string slurp(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

struct Child {
  pid_t pid = -1;
  std::string out, err;
};

Child spawn(const std::vector<std::string>& args, const TempDir& d) {
  // PALMTREE_CLI may be "emulator args... palmtree" in a cross build: split on spaces.
  std::vector<std::string> argv;
  for (std::istringstream words{std::string(PALMTREE_CLI)}; !words.eof();) {
    std::string w;
    if (words >> w) argv.push_back(w);
  }
  argv.insert(argv.end(), args.begin(), args.end());
  std::vector<char*> cargv;
  for (auto& a : argv) cargv.push_back(a.data());
  cargv.push_back(nullptr);
  Child c;
  static int n = 0;
  c.out = d.file("out" + std::to_string(n));
  c.err = d.file("err" + std::to_string(n++));
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_addopen(&fa, 1, c.out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_addopen(&fa, 2, c.err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  if (posix_spawnp(&c.pid, cargv[0], &fa, nullptr, cargv.data(), environ) != 0) c.pid = -1;
  posix_spawn_file_actions_destroy(&fa);
  return c;
}

int wait_exit(const Child& c) {
  int status = 0;
  if (c.pid < 0 || waitpid(c.pid, &status, 0) != c.pid) return -1;
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

struct Result {
  int code = -1;
  std::vector<json> lines;
  std::string out, err;
};

// parse_json: each non-empty line of stdout into `lines` (a line that is not JSON throws).
Result run_cli(const std::vector<std::string>& args, bool parse_json = true) {
  TempDir d;
  const Child c = spawn(args, d);
  Result r;
  r.code = wait_exit(c);
  r.out = slurp(c.out);
  r.err = slurp(c.err);
  std::istringstream in(r.out);
  std::string line;
  while (parse_json && std::getline(in, line))
    if (!line.empty()) r.lines.push_back(json::parse(line));
  return r;
}

// The first n frames of a synthetic source spec, recorded into a .ptrec file.
void record_synth(const std::string& spec, int n, const std::string& path) {
  SynthSource s(synth_options_from_spec(parse_source_spec(spec)));
  REQUIRE(s.open().ok());
  REQUIRE(s.start().ok());
  RecordingInfo ri;
  ri.width = s.info().width;
  ri.height = s.info().height;
  ri.unit_mm = s.info().unit_mm;
  ri.has_intrinsics = true;
  ri.K = s.info().K;
  RecordingWriter w(path, ri);
  RawDepthFrame f;
  for (int i = 0; i < n; ++i) {
    REQUIRE(s.next(f, 0).ok());
    w.write(f);
  }
  w.close();
}

void check_line(const json& j, std::uint64_t frame) {
  CHECK(j.at("frame").get<std::uint64_t>() == frame);
  REQUIRE(j.at("joints").size() == 21);
  for (const auto& p : j.at("joints")) REQUIRE(p.size() == 3);
  CHECK(j.at("stage_us").size() == 8);
  for (const char* s : {"segment", "normals", "wrist", "mcp", "palm", "pip", "dip", "tip"})
    CHECK(j.at("stage_us").contains(s));
  CHECK(j.contains("confidence"));
  CHECK(j.contains("timestamp_us"));
  CHECK(j.at("total_us").get<double>() >= 0);
}

}  // namespace

TEST_CASE("run: JSON lines on the synthetic source, near the synthetic truth", "[run]") {
  const Result r =
      run_cli({"run", "--source", "synth?speed=fast&seed=3", "--frames", "8", "--json"});
  INFO(r.err);
  REQUIRE(r.code == 0);
  REQUIRE(r.lines.size() == 8);
  int found = 0;
  double err = 0;
  for (std::size_t i = 0; i < r.lines.size(); ++i) {
    const json& j = r.lines[i];
    check_line(j, i);
    CHECK(j.at("sequence").get<std::uint32_t>() == i);
    CHECK(j.at("timestamp_us").get<std::int64_t>() == std::llround(i * 1e6 / 30.0));
    if (j.at("found").get<bool>()) {
      ++found;
      REQUIRE(j.contains("truth_error_mm"));
      err += j.at("truth_error_mm").get<double>();
      CHECK(j.at("hand_points").get<int>() > 0);
      CHECK(j.at("stage_us").at("segment").get<long>() > 0);
    }
  }
  REQUIRE(found >= 6);
  // The bundled model's mean error on held-out synthetic hands is under 35 mm (tests/pipeline).
  CHECK(err / found < 40.0);
  // The final table: every stage with its percentiles.
  CHECK(contains(r.err, "stopped: frame limit reached"));
  CHECK(contains(r.err, "p50"));
  CHECK(contains(r.err, "p99"));
  for (const char* s : {"segment", "normals", "wrist", "mcp", "palm", "pip", "dip", "tip", "total"})
    CHECK(contains(r.err, std::string("\n") + s));
}

TEST_CASE("run: several threads give the same joints in the same order", "[run]") {
  const Result one =
      run_cli({"run", "--source", "synth?speed=fast&seed=4", "--frames", "6", "--json"});
  const Result three = run_cli(
      {"run", "--source", "synth?speed=fast&seed=4", "--frames", "6", "--json", "--threads", "3"});
  REQUIRE(one.code == 0);
  REQUIRE(three.code == 0);
  REQUIRE(one.lines.size() == 6);
  REQUIRE(three.lines.size() == 6);
  for (std::size_t i = 0; i < 6; ++i) {
    CHECK(three.lines[i].at("frame") == i);
    CHECK(three.lines[i].at("joints") == one.lines[i].at("joints"));
    CHECK(three.lines[i].at("found") == one.lines[i].at("found"));
  }
}

TEST_CASE("run: a .ptrec replay of synthetic frames gives the live source's joints", "[run]") {
  TempDir d;
  const std::string rec = d.file("synth.ptrec");
  record_synth("synth?speed=fast&seed=6", 4, rec);
  const Result live =
      run_cli({"run", "--source", "synth?speed=fast&seed=6", "--frames", "4", "--json"});
  const Result replay = run_cli({"run", "--source", "replay:" + rec + "?speed=fast", "--json"});
  INFO(replay.err);
  REQUIRE(live.code == 0);
  REQUIRE(replay.code == 0);
  CHECK(contains(replay.err, "stopped: source ended"));
  REQUIRE(replay.lines.size() == 4);
  for (std::size_t i = 0; i < 4; ++i) {
    check_line(replay.lines[i], i);
    CHECK_FALSE(replay.lines[i].contains("truth_error_mm"));
    CHECK(replay.lines[i].at("joints") == live.lines[i].at("joints"));
  }
}

TEST_CASE("run: Ctrl-C stops cleanly and prints the latency table", "[run]") {
  TempDir d;
  const std::string png = d.file("show.png");
  const Child c =
      spawn({"run", "--source", "synth?fps=20&w=160&h=120", "--json", "--show", png}, d);
  REQUIRE(c.pid > 0);
  // Wait (at most 120 s, for slow sanitizer builds) until a few frames were printed.
  int lines = 0;
  bool exited = false;
  int status = 0;
  for (int k = 0; k < 1200 && lines < 3 && !exited; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    const std::string out = slurp(c.out);
    lines = static_cast<int>(std::count(out.begin(), out.end(), '\n'));
    exited = waitpid(c.pid, &status, WNOHANG) == c.pid;
  }
  INFO(slurp(c.err));
  REQUIRE_FALSE(exited);
  REQUIRE(lines >= 3);
  ::kill(c.pid, SIGINT);
  const int code = wait_exit(c);
  const std::string err = slurp(c.err);
  INFO(err);
  CHECK(code == 0);
  CHECK(contains(err, "stopped: interrupted"));
  CHECK(contains(err, "p95"));
  CHECK(contains(err, "latency"));
  // Every line printed is a whole JSON line.
  std::istringstream in(slurp(c.out));
  std::string line;
  int parsed = 0;
  while (std::getline(in, line)) {
    CHECK_NOTHROW(json::parse(line));
    ++parsed;
  }
  CHECK(parsed >= 3);
  // --show left a PNG of the newest frame.
  const std::string p = slurp(png);
  REQUIRE(p.size() > 8);
  CHECK(p.substr(1, 3) == "PNG");
}

TEST_CASE("run: bad sources and options fail with a clear message", "[run]") {
  Result r = run_cli({"run", "--source", "bogus:x"});
  CHECK(r.code == 1);
  CHECK(contains(r.err, "unknown source kind 'bogus'"));
  r = run_cli({"run", "--source", "synth?colour=1"});
  CHECK(r.code == 1);
  CHECK(contains(r.err, "unknown parameter 'colour'"));
  r = run_cli({"run", "--source", "replay:/no/such/file.ptrec"});
  CHECK(r.code == 1);
  CHECK(contains(r.err, "/no/such/file.ptrec"));
  r = run_cli({"run", "--source", "v4l2:/dev/palmtree-no-such-video"});
  CHECK(r.code == 1);
  CHECK(contains(r.err, "no such device node"));
  r = run_cli({"run", "--source", "synth", "--threads", "0"});
  CHECK(r.code == 1);
  CHECK(contains(r.err, "--threads"));
  r = run_cli({"run", "--source", "synth", "--model", "/no/such/model.ptpm"});
  CHECK(r.code == 1);
  CHECK(contains(r.err, "/no/such/model.ptpm"));
  // libcamera: not built in, or built and no such camera; either way a clear error. (Without
  // leak checking: under ASan, Debian 12's LeakSanitizer misreads the dynamic TLS that libcamera
  // leaves at exit, "Tracer caught signal 11", and once in a while exits 134 for it.)
  const char* lsan = std::getenv("LSAN_OPTIONS");
  const std::string lsan_was = lsan != nullptr ? lsan : "";
  ::setenv("LSAN_OPTIONS", "detect_leaks=0", 1);
  r = run_cli({"run", "--source", "libcamera:/no/such/camera"});
  if (lsan != nullptr)
    ::setenv("LSAN_OPTIONS", lsan_was.c_str(), 1);
  else
    ::unsetenv("LSAN_OPTIONS");
  CHECK(r.code == 1);
  CHECK(contains(r.err, "libcamera"));
}

TEST_CASE("estimate --json: what the depth repair changed, and --no-depth-repair, --projector-side",
          "[run][depth_repair]") {
  TempDir d;
  const std::string out = (d.path / "tof").string();
  // A ToF frame (flying pixels) and a structured-light one (shadows), tuning-style seeds.
  const Result tof = run_cli({"synth", "--out", out, "--frames", "1", "--seed", "5", "--family",
                              "random", "--sensor", "tof"},
                             false);
  REQUIRE(tof.code == 0);
  const std::string sl_out = (d.path / "sl").string();
  const Result sl = run_cli({"synth", "--out", sl_out, "--frames", "1", "--seed", "5", "--family",
                             "random", "--sensor", "structured-light"},
                            false);
  REQUIRE(sl.code == 0);
  auto repaired = [](const std::vector<std::string>& args) {
    const Result r = run_cli(args);
    INFO(r.err);
    REQUIRE(r.code == 0);
    REQUIRE(r.lines.size() == 1);
    const json& j = r.lines[0].at("depth_repair");
    return std::make_pair(j.at("flying").get<int>(), j.at("shadow").get<int>());
  };
  const std::string tof_frame = out + "/000000_depth.bin", sl_frame = sl_out + "/000000_depth.bin";
  const auto on = repaired({"estimate", "--input", tof_frame, "--json"});
  CHECK(on.first > 20);   // flying pixels moved
  CHECK(on.second == 0);  // no shadow fill by default
  const auto off = repaired({"estimate", "--input", tof_frame, "--json", "--no-depth-repair"});
  CHECK(off.first == 0);
  CHECK(off.second == 0);
  const auto fill = repaired({"estimate", "--input", sl_frame, "--json", "--projector-side", "1"});
  CHECK(fill.second > 20);
  const auto none = repaired({"estimate", "--input", sl_frame, "--json"});
  CHECK(none.second == 0);
  const Result bad = run_cli({"estimate", "--input", sl_frame, "--projector-side", "2"}, false);
  CHECK(bad.code != 0);
  CHECK(contains(bad.err, "--projector-side"));
}

TEST_CASE("estimate: the bundled model on the real NYU frame, against its labels", "[run]") {
  const std::string frame = std::string(PALMTREE_TEST_DATA_DIR) + "/real/depth_1_0000001.png";
  const Result r = run_cli({"estimate", "--input", frame, "--json"});
  INFO(r.err);
  REQUIRE(r.code == 0);
  REQUIRE(r.lines.size() == 1);
  const json& e = r.lines[0].at("label_error");
  CHECK(e.at("labels") == "nyu");
  // The 11 NYU labels with an MSRA counterpart (the 3 palm points have none).
  CHECK(e.at("per_label_mm").size() == 11);
  const double tips = e.at("fingertips_mean_mm").get<double>();
  INFO("fingertips " << tips << " mm");
  // On the fingers: a wrong blob, a flipped palm or a hand turned in the image plane puts the
  // tips 60-200 mm off (measured on earlier models). The FCRF issue's target for this frame is
  // 20 mm (test_wrist_retry.cpp checks it on the pipeline); the bundled model's figure is in
  // docs/pipeline.md (6.5 mm since 17 Dec 2026, with the second wrist hypothesis).
  CHECK(tips < 40.0);
  CHECK(r.lines[0].at("wrist_chains").get<int>() >= 1);
  CHECK(tips > 0.0);
  // A label file that does not exist is named in the error.
  const Result bad = run_cli({"estimate", "--input", frame, "--labels", "/no/such/labels.txt"});
  CHECK(bad.code == 1);
  CHECK(contains(bad.err, "/no/such/labels.txt"));
}

TEST_CASE("run: stream fields, a replay twice gives the same JSON, and bad stream options",
          "[run]") {
  TempDir d;
  const std::string rec = d.file("two.ptrec");
  record_synth("synth?speed=fast&seed=8&hands=2", 6, rec);
  const auto strip = [](json j) {
    for (const char* k : {"stage_us", "total_us", "latency_us"}) j.erase(k);
    return j;
  };
  const std::vector<std::string> args = {"run",    "--source", "replay:" + rec + "?speed=fast",
                                         "--json", "--hands",  "2"};
  const Result a = run_cli(args);
  const Result b = run_cli(args);
  INFO(a.err);
  REQUIRE(a.code == 0);
  REQUIRE(a.lines.size() == 6);
  REQUIRE(b.lines.size() == 6);
  int both = 0;
  for (std::size_t i = 0; i < 6; ++i) {
    CHECK(strip(a.lines[i]) == strip(b.lines[i]));
    const json& hs = a.lines[i].at("hands");
    both += hs.size() == 2;
    for (const auto& h : hs) {
      CHECK(h.at("joints").size() == 21);
      CHECK(h.at("joints_raw").size() == 21);
      const std::string side = h.at("hand");
      CHECK((side == "left" || side == "right"));
      CHECK(h.at("hand_p").get<double>() >= 0.5);
      CHECK(h.at("track_id").get<int>() >= 1);
      CHECK(h.at("tracked").get<bool>() == (i > 0));
    }
  }
  CHECK(both >= 5);
  // One hand: the fields at the top level.
  const Result one =
      run_cli({"run", "--source", "synth?speed=fast&seed=9&hand=left", "--frames", "3", "--json"});
  REQUIRE(one.code == 0);
  REQUIRE(one.lines.size() == 3);
  for (const auto& l : one.lines) {
    CHECK(l.at("hand") == "left");
    CHECK(l.at("lost") == false);
    CHECK(l.at("truth_hand") == "left");
    CHECK(l.contains("joints_raw"));
  }
  for (const auto& bad : std::vector<std::pair<std::vector<std::string>, std::string>>{
           {{"--min-cutoff", "0"}, "--min-cutoff"},
           {{"--beta", "-1"}, "--beta"},
           {{"--hands", "3"}, "--hands"},
           {{"--hand", "middle"}, "--hand"},
           {{"--filter", "kalman"}, "--filter"}}) {
    std::vector<std::string> cmd = {"run", "--source", "synth?speed=fast", "--frames", "1"};
    cmd.insert(cmd.end(), bad.first.begin(), bad.first.end());
    const Result r = run_cli(cmd);
    INFO(r.err);
    CHECK(r.code != 0);
    CHECK(contains(r.err, bad.second));
  }
}

TEST_CASE("info: the bundled model's stages, nodes and bytes, as .ptm and .ptpm", "[run][info]") {
  const std::string models = PALMTREE_MODELS_DIR;
  const Result r = run_cli({"info", models + "/default.ptm", "--json"});
  INFO(r.err);
  REQUIRE(r.code == 0);
  const json j = json::parse(r.out);
  CHECK(j.at("format") == "ptm");
  CHECK(j.at("schema_version").get<int>() >= 1);
  CHECK(j.at("file_bytes").get<std::uint64_t>() == fs::file_size(models + "/default.ptm"));
  const json& stages = j.at("stages");
  REQUIRE(stages.size() == j.at("forests").get<std::size_t>());
  REQUIRE(stages.size() >= 18);  // wrist, mcp, and a PIP, DIP and TIP forest per finger
  std::uint64_t nodes = 0, bytes = 0;
  for (const json& s : stages) {
    const auto n = s.at("nodes").get<std::uint64_t>();
    nodes += n;
    bytes += s.at("bytes").get<std::uint64_t>();
    // A binary tree: one more leaf than splits per tree.
    CHECK(s.at("leaves").get<std::uint64_t>() ==
          s.at("splits").get<std::uint64_t>() + s.at("trees").get<std::uint64_t>());
    CHECK(s.at("depth").get<int>() >= 1);
    CHECK(s.at("depth").get<int>() <= 64);
    std::uint64_t kinds = 0;
    for (const auto& [k, c] : s.at("feature_kinds").items()) kinds += c.get<std::uint64_t>();
    CHECK(kinds == s.at("splits").get<std::uint64_t>());
    // The bundled model's pose forests are compact: 12 bytes a node with one joint (16 a split,
    // 8 a leaf, the tree table's 8 bytes on top), more with a vote table; its gesture forest
    // (1 mm offsets, since 25 Dec 2026) dense with class votes: (12 + 4) / 2 + 17 x 2 / 2.
    const bool gesture = s.at("stage") == "gesture";
    CHECK(s.at(gesture ? "dense" : "compact").get<bool>());
    if (s.at("joints").get<int>() == 1) CHECK(s.at("bytes_per_node").get<double>() <= 12.01);
    if (gesture) CHECK(s.at("bytes_per_node").get<double>() <= 25.01);
  }
  CHECK(j.at("gesture").get<bool>());
  CHECK(j.at("schema_version").get<int>() == 3);
  CHECK(stages[0].at("stage") == "hand_class");
  CHECK(nodes == j.at("nodes").get<std::uint64_t>());
  CHECK(bytes == j.at("forest_bytes").get<std::uint64_t>());
  CHECK(bytes < j.at("file_bytes").get<std::uint64_t>());
  CHECK(j.at("bytes_per_node").get<double>() == Approx(double(bytes) / double(nodes)));
  CHECK(j.at("training").at("frames").get<int>() > 0);
  // The trainer's .ptpm of the same model: the same trees, other bytes.
  const Result p = run_cli({"info", models + "/default.ptpm", "--json"});
  INFO(p.err);
  REQUIRE(p.code == 0);
  const json jp = json::parse(p.out);
  CHECK(jp.at("format") == "ptpm");
  CHECK(jp.at("nodes") == j.at("nodes"));
  CHECK(jp.at("max_depth") == j.at("max_depth"));
  CHECK(jp.at("forests") == j.at("forests"));
  // The text form names the totals and the training record.
  const Result t = run_cli({"info", models + "/default.ptm"}, false);
  REQUIRE(t.code == 0);
  CHECK(contains(t.out, "bytes per node"));
  CHECK(contains(t.out, "training command:"));
  // A damaged file is refused, naming it and the reason.
  TempDir d;
  std::string image = slurp(models + "/default.ptm");
  image[image.size() / 2] ^= 0x55;
  const std::string bad = d.file("bad.ptm");
  std::ofstream(bad, std::ios::binary) << image;
  const Result b = run_cli({"info", bad}, false);
  CHECK(b.code == 1);
  CHECK(contains(b.err, bad));
  CHECK(contains(b.err, "CRC"));
  const Result missing = run_cli({"info", d.file("none.ptm")}, false);
  CHECK(missing.code == 1);
  CHECK(contains(missing.err, "none.ptm"));
}

TEST_CASE("profile: memory_bytes, and the split against 1 thread", "[run][profile]") {
  TempDir d;
  const std::string j1 = d.file("p1.json"), j2 = d.file("p2.json");
  const Result r1 = run_cli({"profile", "--synth", "6", "--threads", "1", "--json", j1}, false);
  INFO(r1.err);
  REQUIRE(r1.code == 0);
  CHECK(contains(r1.out, "memory "));
  const Result r2 = run_cli({"profile", "--synth", "6", "--threads", "2", "--json", j2}, false);
  INFO(r2.err);
  REQUIRE(r2.code == 0);
  CHECK(contains(r2.out, "split over 2 threads"));
  const json a = json::parse(slurp(j1)), b = json::parse(slurp(j2));
  CHECK(a.at("max_width") == 320);
  CHECK(a.at("max_height") == 240);
  const auto m1 = a.at("memory_bytes").get<std::uint64_t>();
  const auto m2 = b.at("memory_bytes").get<std::uint64_t>();
  CHECK(m1 > (std::uint64_t{1} << 20));
  CHECK(m1 <= (std::uint64_t{4} << 20));  // the runtime-cost issue's 4 MiB at 320x240, 1 thread
  CHECK(m2 > m1);                         // a second thread's scratch
  CHECK(a.at("memory_bytes_without_profiler").get<std::uint64_t>() < m1);
  CHECK_FALSE(a.contains("split"));
  const json& s = b.at("split");
  CHECK(s.at("p50_1_thread_ms").get<double>() > 0.0);
  CHECK(s.at("speedup").get<double>() > 0.0);
  CHECK(s.at("efficiency").get<double>() == Approx(s.at("speedup").get<double>() / 2));
}
