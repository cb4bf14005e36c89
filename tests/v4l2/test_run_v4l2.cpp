// palmtree run against the LD_PRELOAD fake /dev/video0: every frame estimated and printed as a
// JSON line, an unplug survived with --reconnect, and an unplug without it ending with exit 3.
#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

extern char** environ;

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

struct RunResult {
  int code = -1;
  std::vector<json> lines;
  std::string err;
};

std::string read_all(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// `palmtree run ARGS` with the fake camera preloaded and FAKE_V4L2_* settings `env`.
RunResult run_v4l2(const std::vector<std::string>& args, const std::vector<std::string>& env) {
  std::vector<std::string> argv = {PALMTREE_CLI, "run"};
  argv.insert(argv.end(), args.begin(), args.end());
  std::vector<std::string> envs;
  for (char** e = environ; *e; ++e) {
    const std::string kv = *e;
    if (kv.rfind("FAKE_V4L2_", 0) != 0 && kv.rfind("LD_PRELOAD=", 0) != 0 &&
        kv.rfind("ASAN_OPTIONS=", 0) != 0)
      envs.push_back(kv);
  }
  envs.push_back(std::string("LD_PRELOAD=") + FAKE_V4L2_PRELOAD_LIB);
  if (PALMTREE_TEST_SANITIZE) envs.push_back("ASAN_OPTIONS=verify_asan_link_order=0");
  for (const auto& x : env) envs.push_back(x);
  std::vector<char*> cargv, cenv;
  for (auto& a : argv) cargv.push_back(a.data());
  cargv.push_back(nullptr);
  for (auto& e : envs) cenv.push_back(e.data());
  cenv.push_back(nullptr);
  static int n = 0;
  const fs::path base =
      fs::temp_directory_path() /
      ("palmtree_run_v4l2_" + std::to_string(::getpid()) + "_" + std::to_string(n++));
  const fs::path out = base.string() + ".out", err = base.string() + ".err";
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_addopen(&fa, 2, err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  RunResult r;
  pid_t pid = 0;
  if (posix_spawn(&pid, cargv[0], &fa, nullptr, cargv.data(), cenv.data()) == 0) {
    int status = 0;
    waitpid(pid, &status, 0);
    r.code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  }
  posix_spawn_file_actions_destroy(&fa);
  std::istringstream in(read_all(out));
  std::string line;
  while (std::getline(in, line))
    if (!line.empty()) r.lines.push_back(json::parse(line));
  r.err = read_all(err);
  fs::remove(out);
  fs::remove(err);
  return r;
}

bool has(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}

}  // namespace

TEST_CASE("v4l2 run: every frame of the fake camera is estimated and printed", "[v4l2][run]") {
  const RunResult r = run_v4l2({"--source", "v4l2:/dev/video0?unit=1", "--frames", "6", "--json"},
                               {"FAKE_V4L2_FPS=100"});
  INFO(r.err);
  REQUIRE(r.code == 0);
  REQUIRE(r.lines.size() == 6);
  std::int64_t last_ts = -1;
  std::uint32_t last_seq = 0;
  for (std::size_t i = 0; i < r.lines.size(); ++i) {
    const json& j = r.lines[i];
    CHECK(j.at("frame") == i);
    CHECK(j.at("joints").size() == 21);
    CHECK(j.at("stage_us").size() == 8);
    // Driver timestamps (fake: 1 s + 33.333 ms per sequence number) and sequence numbers.
    const std::int64_t ts = j.at("timestamp_us");
    const std::uint32_t seq = j.at("sequence");
    CHECK(ts > last_ts);
    if (i > 0) CHECK(seq > last_seq);
    CHECK(ts == 1000000 + 33333LL * seq);
    last_ts = ts;
    last_seq = seq;
  }
  CHECK(has(r.err, "v4l2 /dev/video0"));
  CHECK(has(r.err, "stopped: frame limit reached"));
  CHECK(has(r.err, "p99"));
}

TEST_CASE("v4l2 run: waits for an unplugged camera to come back with --reconnect", "[v4l2][run]") {
  const RunResult r =
      run_v4l2({"--source", "v4l2:/dev/video0", "--frames", "8", "--json", "--reconnect", "10"},
               {"FAKE_V4L2_FPS=100", "FAKE_V4L2_UNPLUG_AT=3", "FAKE_V4L2_REPLUG_AFTER=2"});
  INFO(r.err);
  CHECK(r.code == 0);
  CHECK(r.lines.size() == 8);
  CHECK(has(r.err, "unplugged"));
  CHECK(has(r.err, "reconnected"));
  CHECK(has(r.err, "reconnects 1"));
}

TEST_CASE("v4l2 run: an unplug without --reconnect ends with exit code 3 and the table",
          "[v4l2][run]") {
  const RunResult r = run_v4l2({"--source", "v4l2:/dev/video0", "--json"},
                               {"FAKE_V4L2_FPS=100", "FAKE_V4L2_UNPLUG_AT=4"});
  INFO(r.err);
  CHECK(r.code == 3);
  // The camera made 4 frames; a slow consumer may have been handed only the newest ones.
  CHECK(r.lines.size() >= 1);
  CHECK(r.lines.size() <= 4);
  CHECK(has(r.err, "stopped: device disconnected"));
  CHECK(has(r.err, "p50"));
}

TEST_CASE("v4l2 run: a camera without a depth format is refused clearly", "[v4l2][run]") {
  const RunResult r =
      run_v4l2({"--source", "v4l2:/dev/video0", "--json"}, {"FAKE_V4L2_FORMAT=YUYV,MJPG"});
  CHECK(r.code == 1);
  CHECK(r.lines.empty());
  CHECK(has(r.err, "no usable depth format"));
  CHECK(has(r.err, "'YUYV'"));
}
