// End-to-end V4L2 tests: real programs (v4l2_probe, palmtree record) capture from a fake
// /dev/video0 provided by LD_PRELOAD=fake_v4l2_preload, through palmtree's real syscall seam.
#include <fcntl.h>
#include <palmtree/platform/recording.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "../test_util.h"
#include "fake_v4l2_device.h"

using palmtree::test::contains;

extern char** environ;

using namespace palmtree::platform;
namespace fs = std::filesystem;

namespace {

struct Run {
  int code = -1;
  std::string out, err;
};

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

fs::path temp_path(const std::string& tag) {
  static int counter = 0;
  return fs::temp_directory_path() / ("palmtree_v4l2_" + tag + "_" + std::to_string(::getpid()) +
                                      "_" + std::to_string(counter++));
}

// Runs argv with the current environment plus `env` (NAME=VALUE); with `preload` the fake
// camera library is preloaded (and ASan told to accept a preload that is not its runtime).
Run run(const std::vector<std::string>& argv, std::vector<std::string> env, bool preload = true) {
  if (preload) {
    env.push_back(std::string("LD_PRELOAD=") + FAKE_V4L2_PRELOAD_LIB);
    if (PALMTREE_TEST_SANITIZE) env.push_back("ASAN_OPTIONS=verify_asan_link_order=0");
  }
  std::vector<std::string> envs;
  for (char** e = environ; *e; ++e) {
    const std::string kv = *e;
    bool replaced = false;
    for (const auto& x : env)
      replaced = replaced || kv.substr(0, kv.find('=')) == x.substr(0, x.find('='));
    if (!replaced && kv.rfind("FAKE_V4L2_", 0) != 0) envs.push_back(kv);
  }
  for (const auto& x : env) envs.push_back(x);
  std::vector<char*> cargv, cenv;
  for (const auto& a : argv) cargv.push_back(const_cast<char*>(a.c_str()));
  cargv.push_back(nullptr);
  for (const auto& e : envs) cenv.push_back(const_cast<char*>(e.c_str()));
  cenv.push_back(nullptr);
  const fs::path out = temp_path("out"), err = temp_path("err");
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_addopen(&fa, 2, err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  pid_t pid = 0;
  Run r;
  if (posix_spawn(&pid, cargv[0], &fa, nullptr, cargv.data(), cenv.data()) == 0) {
    int status = 0;
    waitpid(pid, &status, 0);
    r.code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  }
  posix_spawn_file_actions_destroy(&fa);
  r.out = slurp(out);
  r.err = slurp(err);
  fs::remove(out);
  fs::remove(err);
  return r;
}

int count(const std::string& s, const std::string& part) {
  int n = 0;
  for (std::size_t p = s.find(part); p != std::string::npos; p = s.find(part, p + 1)) ++n;
  return n;
}

// Checks every frame of a recording against the fake camera's pattern.
bool recording_matches_fake(RecordingReader& r) {
  RawDepthFrame f;
  for (std::size_t i = 0; i < r.size(); ++i) {
    if (!r.read(i, f)) return false;
    for (int y = 0; y < f.height; ++y)
      for (int x = 0; x < f.width; ++x)
        if (f.at(x, y) != fakev4l2::sample(f.sequence, static_cast<std::uint32_t>(x),
                                           static_cast<std::uint32_t>(y),
                                           static_cast<std::uint32_t>(f.width),
                                           static_cast<std::uint32_t>(f.height)))
          return false;
    if (f.timestamp_us != fakev4l2::frame_timestamp_us(f.sequence)) return false;
  }
  return true;
}

}  // namespace

TEST_CASE("v4l2 e2e: a capture program streams from the preloaded fake camera", "[v4l2][e2e]") {
  const Run r = run({V4L2_PROBE, "v4l2:/dev/video0?unit=1&fps=30", "10"}, {"FAKE_V4L2_FPS=200"});
  INFO(r.out << r.err);
  REQUIRE(r.code == 0);
  CHECK(contains(r.out, "opened v4l2 /dev/video0 'Fake depth camera' Z16  320x240"));
  CHECK(count(r.out, "content=ok") == 10);
  CHECK(count(r.out, "content=bad") == 0);
  CHECK(contains(r.out, "frame seq=0 "));
  CHECK(contains(r.out, "frame seq=9 "));
  CHECK(contains(r.out, "stats frames=10 drops=0 timeouts=0"));
}

TEST_CASE("v4l2 e2e: unplug gives kDisconnected, reopen succeeds once the camera is back",
          "[v4l2][e2e]") {
  const Run r = run({V4L2_PROBE, "v4l2:/dev/video0", "8", "10"},
                    {"FAKE_V4L2_FPS=200", "FAKE_V4L2_UNPLUG_AT=5", "FAKE_V4L2_REPLUG_AFTER=2"});
  INFO(r.out << r.err);
  REQUIRE(r.code == 0);
  CHECK(count(r.out, "disconnected: v4l2 /dev/video0") == 1);
  CHECK(count(r.out, "reopen=disconnected") == 2);
  CHECK(count(r.out, "reopen=ok") == 1);
  CHECK(count(r.out, "content=ok") == 8);
  CHECK(count(r.out, "frame seq=0 ") == 2);  // first and re-plugged device
  CHECK(contains(r.out, "disconnects=1 reconnects=1"));
}

TEST_CASE("v4l2 e2e: unplug without the camera coming back stays disconnected", "[v4l2][e2e]") {
  const Run r = run({V4L2_PROBE, "v4l2:/dev/video0", "8", "3"},
                    {"FAKE_V4L2_FPS=200", "FAKE_V4L2_UNPLUG_AT=3"});
  INFO(r.out << r.err);
  CHECK(r.code == 3);
  CHECK(count(r.out, "content=ok") == 3);
  CHECK(count(r.out, "reopen=disconnected") == 3);
}

TEST_CASE("v4l2 e2e: a stalled camera gives kTimeout and then resumes", "[v4l2][e2e]") {
  const Run r = run({V4L2_PROBE, "v4l2:/dev/video0", "6", "0", "100"},
                    {"FAKE_V4L2_FPS=200", "FAKE_V4L2_STALL_AT=3", "FAKE_V4L2_STALL_POLLS=2"});
  INFO(r.out << r.err);
  REQUIRE(r.code == 0);
  CHECK(count(r.out, "timeout\n") == 2);
  CHECK(count(r.out, "content=ok") == 6);
  CHECK(contains(r.out, "timeouts=2"));
}

TEST_CASE("v4l2 e2e: a camera without depth formats is reported with what it offers",
          "[v4l2][e2e]") {
  const Run r = run({V4L2_PROBE, "v4l2:/dev/video0", "1"}, {"FAKE_V4L2_FORMAT=YUYV,MJPG"});
  CHECK(r.code == 4);
  CHECK(contains(r.out, "'YUYV', 'MJPG'"));
}

TEST_CASE("v4l2 e2e: palmtree record captures the fake camera into a .ptrec", "[v4l2][e2e]") {
  const fs::path out = temp_path("rec") += ".ptrec";
  const Run r =
      run({PALMTREE_CLI, "record", "--source", "v4l2:/dev/video0?unit=1&width=640&height=480",
           "--out", out.string(), "--frames", "12"},
          {"FAKE_V4L2_FPS=200"});
  INFO(r.out << r.err);
  REQUIRE(r.code == 0);
  CHECK(contains(r.out, "recorded 12 frames (640x480, unit 1 mm)"));
  CHECK(contains(r.out, "stopped: frame limit reached"));
  RecordingReader rec(out.string());
  CHECK(rec.size() == 12);
  CHECK(rec.info().frame_count == 12);
  CHECK(rec.info().width == 640);
  CHECK(rec.report().empty());
  CHECK(recording_matches_fake(rec));
  fs::remove(out);
}

TEST_CASE("v4l2 e2e: palmtree record finalises the file when the camera is unplugged",
          "[v4l2][e2e]") {
  const fs::path out = temp_path("unplug") += ".ptrec";
  const Run r = run({PALMTREE_CLI, "record", "--source", "v4l2:/dev/video0", "--out", out.string(),
                     "--frames", "20"},
                    {"FAKE_V4L2_FPS=200", "FAKE_V4L2_UNPLUG_AT=5"});
  INFO(r.out << r.err);
  CHECK(r.code == 3);
  CHECK(contains(r.err, "unplugged"));
  CHECK(contains(r.out, "stopped: device disconnected"));
  RecordingReader rec(out.string());
  CHECK(rec.size() == 5);
  CHECK(rec.info().frame_count == 5);
  CHECK(recording_matches_fake(rec));
  fs::remove(out);
}

TEST_CASE("v4l2 e2e: palmtree record reconnects and counts stalls", "[v4l2][e2e]") {
  const fs::path out = temp_path("reconnect") += ".ptrec";
  const Run r = run({PALMTREE_CLI, "record", "--source", "v4l2:/dev/video0", "--out", out.string(),
                     "--frames", "10", "--reconnect", "5", "--timeout-ms", "100"},
                    {"FAKE_V4L2_FPS=200", "FAKE_V4L2_UNPLUG_AT=4", "FAKE_V4L2_REPLUG_AFTER=2",
                     "FAKE_V4L2_STALL_AT=2"});
  INFO(r.out << r.err);
  REQUIRE(r.code == 0);
  CHECK(contains(r.out, "recorded 10 frames"));
  CHECK(contains(r.out, "timeouts 1,"));
  CHECK(contains(r.out, "reconnects 1;"));
  RecordingReader rec(out.string());
  CHECK(rec.size() == 10);
  CHECK(recording_matches_fake(rec));
  fs::remove(out);
}

TEST_CASE("v4l2 e2e: palmtree record without a camera fails naming the device", "[v4l2][e2e]") {
  const fs::path out = temp_path("none") += ".ptrec";
  const Run r = run({PALMTREE_CLI, "record", "--source", "v4l2:/dev/video0", "--out", out.string()},
                    {"FAKE_V4L2_DEVICE=/dev/video9"});
  CHECK(r.code == 1);
  CHECK(contains(r.err, "v4l2 /dev/video0: no such device node"));
  CHECK_FALSE(fs::exists(out));
}
