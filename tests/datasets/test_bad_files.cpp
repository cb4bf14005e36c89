// Hand-made bad files (tests/data/bad): every one gives a train::Error naming the file and
// saying what is wrong; skip_bad skips and counts.
#include <palmtree/train/datasets.h>
#include <catch2/catch.hpp>

#include <unistd.h>

#include <climits>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>

using namespace palmtree;
using namespace palmtree::train;

namespace {

const std::string kBad = std::string(PALMTREE_TEST_DATA_DIR) + "/bad/";

// Runs fn, requires a train::Error whose message contains every one of `parts`.
template <class Fn>
void expect_error(Fn fn, std::initializer_list<std::string> parts) {
  std::string msg;
  try {
    fn();
  } catch (const Error& e) {
    msg = e.what();
  }
  INFO("message: " << msg);
  REQUIRE_FALSE(msg.empty());
  for (const auto& p : parts) CHECK(msg.find(p) != std::string::npos);
}

}  // namespace

TEST_CASE("bad MSRA depth files throw naming the file and the problem", "[datasets][bad]") {
  struct Case {
    const char* file;
    const char* says;
  };
  const Case cases[] = {
      {"truncated_header.bin", "truncated header"},
      {"truncated_data.bin", "truncated"},
      {"box_outside.bin", "outside the 320x240 image"},
      {"box_inverted.bin", "inverted bounding box"},
      {"negative_size.bin", "bad image size"},
      {"huge_size.bin", "bad image size"},
      {"nan_depth.bin", "non-finite depth at pixel (101,100)"},
      {"inf_depth.bin", "non-finite depth at pixel (100,101)"},
      {"trailing_bytes.bin", "trailing bytes"},
      {"size_640.bin", "intrinsics are for 320x240"},
      {"no_such_file.bin", "cannot open"},
  };
  for (const Case& c : cases) {
    SECTION(c.file) {
      const std::string p = kBad + c.file;
      expect_error([&] { read_msra_depth(p); }, {p, c.says});
      // load_frame reports the same (it takes the .bin as MSRA).
      if (std::string(c.file) != "no_such_file.bin")
        expect_error([&] { load_frame(p); }, {p, c.says});
    }
  }
}

TEST_CASE("a 640x480 MSRA file reads with matching intrinsics", "[datasets][bad]") {
  const Intrinsics K{480.0f, 480.0f, 320.0f, 240.0f, 640, 480};
  const Frame f = read_msra_depth(kBad + "size_640.bin", K);
  CHECK(f.width() == 640);
  CHECK(f.depth[100 * 640 + 101] == 401.0f);
  LoadOptions lo;
  lo.K = K;
  CHECK(load_frame(kBad + "size_640.bin", Format::kMsra, lo).depth[101 * 640 + 101] == 403.0f);
}

TEST_CASE("bad joint.txt files throw naming the file and line", "[datasets][bad]") {
  expect_error([&] { read_msra_joints(kBad + "joint_wrong_count.txt"); },
               {kBad + "joint_wrong_count.txt", "line 3", "expected 63 values", "got 60"});
  expect_error([&] { read_msra_joints(kBad + "joint_few_lines.txt"); },
               {kBad + "joint_few_lines.txt", "count says 3", "only 2"});
  expect_error([&] { read_msra_joints(kBad + "joint_nan.txt"); },
               {kBad + "joint_nan.txt", "line 3", "not finite"});
  expect_error([&] { read_msra_joints(kBad + "joint_inf.txt"); },
               {kBad + "joint_inf.txt", "line 2", "not finite"});
  expect_error([&] { read_msra_joints(kBad + "joint_bad_count.txt"); },
               {kBad + "joint_bad_count.txt", "line 1", "frame count"});
  expect_error([&] { read_msra_joints(kBad + "joint_garbage.txt"); },
               {kBad + "joint_garbage.txt", "line 2", "garbage"});
  // Lenient reading records the problems instead.
  JointFileIssues is;
  const auto j = read_msra_joints(kBad + "joint_wrong_count.txt", &is);
  CHECK(j.size() == 2);
  REQUIRE(is.bad.size() == 1);
  CHECK(is.bad[0] == 1);
  const auto j2 = read_msra_joints(kBad + "joint_few_lines.txt", &is);
  CHECK(j2.size() == 2);
  CHECK(is.missing == 1);
}

TEST_CASE("missing frame files and bad extras", "[datasets][bad]") {
  expect_error([&] { MsraFolder f(kBad + "missing_frame"); },
               {"missing_frame/000001_depth.bin", "cannot open"});
  ReadOptions skip;
  skip.skip_bad = true;
  MsraFolder f(kBad + "missing_frame", skip);
  CHECK(f.size() == 1);
  CHECK(f.skipped() == 1);
  CHECK(f.load(0).depth[100 * 320 + 100] == 400.0f);

  MsraFolder n(kBad + "bad_normals");
  expect_error([&] { n.load(0); }, {"bad_normals/000000_normals.bin", "100 bytes"});
  expect_error([&] { MsraFolder m(kBad + "no_such_folder"); },
               {"no_such_folder", "not a directory"});
}

TEST_CASE("skip_bad skips bad frames of a sequence and counts them", "[datasets][bad]") {
  // Strict: the first problem (6 announced, 5 lines) is fatal.
  expect_error([&] { MsraFolder f(kBad + "mixed"); }, {"mixed/joint.txt", "count says 6"});

  ReadOptions skip;
  skip.skip_bad = true;
  MsraFolder f(kBad + "mixed", skip);
  // Dropped at open: frame 1 (truncated), frame 2 (NaN joint), frame 5 (no joint line).
  REQUIRE(f.size() == 3);
  CHECK(f.skipped() == 3);
  CHECK(f.frame_number(0) == 0);
  CHECK(f.frame_number(1) == 3);
  CHECK(f.frame_number(2) == 4);
  // Frame 4 holds a NaN depth: found only when loading.
  std::size_t loaded = 0;
  for (std::size_t i = 0; i < f.size(); ++i) {
    Frame fr;
    if (f.try_load(i, fr)) {
      ++loaded;
      CHECK(fr.has_joints);
    }
  }
  CHECK(loaded == 2);
  CHECK(f.skipped() == 4);
  // load() itself still throws on it, naming the file.
  expect_error([&] { f.load(2); }, {"mixed/000004_depth.bin", "non-finite"});

  // The same through a Dataset.
  Dataset ds(kBad + "mixed", skip);
  CHECK(ds.size() == 3);
  CHECK(ds.skipped() == 3);
}

TEST_CASE("bad ICVL and NYU label lines", "[datasets][bad]") {
  expect_error([&] { read_icvl_labels(kBad + "icvl_labels_bad.txt"); },
               {kBad + "icvl_labels_bad.txt", "line 2", "expected 48 values", "got 45"});
  std::size_t skipped = 0;
  const auto icvl = read_icvl_labels(kBad + "icvl_labels_bad.txt", true, &skipped);
  CHECK(icvl.size() == 1);
  CHECK(skipped == 1);
  CHECK(icvl[0].name == "a/image_0000.png");

  expect_error([&] { read_nyu_labels(kBad + "nyu_labels_bad.txt"); },
               {kBad + "nyu_labels_bad.txt", "line 2", "not finite"});
  const auto nyu = read_nyu_labels(kBad + "nyu_labels_bad.txt", true, &skipped);
  CHECK(nyu.size() == 1);
  CHECK(skipped == 1);
}

TEST_CASE("PNG readers reject wrong kinds and sizes", "[datasets][bad]") {
  const std::string real = std::string(PALMTREE_TEST_DATA_DIR) + "/real/";
  // An NYU RGB frame is not a 16-bit depth PNG.
  expect_error([&] { read_png_depth(real + "depth_1_0000001.png", Intrinsics::nyu(), 1.0f); },
               {"depth_1_0000001.png", "16-bit single-channel"});
  // The SR305 frame is 640x480: ICVL intrinsics are for 320x240.
  expect_error([&] { read_icvl_depth(real + "sr305_20210326-230536_30.png"); },
               {"sr305_20210326-230536_30.png", "intrinsics are for 320x240"});
  expect_error([&] { read_nyu_depth(real + "hands17_image_D00000030.png"); },
               {"hands17_image_D00000030.png", "8-bit RGB"});
  expect_error([&] { load_frame(kBad + "joint_nan.txt", Format::kPng); },
               {"joint_nan.txt", "not a PNG"});
  expect_error([&] { load_frame(kBad + "nope.png"); }, {"nope.png", "no such file"});
  expect_error([&] { parse_format("jpeg"); }, {"jpeg"});
}

TEST_CASE("mutated MSRA files either read or throw Error", "[datasets][bad]") {
  // Start from a valid 320x240 frame and corrupt header words, lengths and bytes at random:
  // every outcome must be a clean read or a train::Error (ASan/UBSan builds check the rest).
  namespace fs = std::filesystem;
  const fs::path dir =
      fs::temp_directory_path() / ("palmtree_ds_mut_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const std::string good = kBad + "missing_frame/000000_depth.bin";
  std::vector<char> base;
  {
    std::ifstream in(good, std::ios::binary);
    base.assign(std::istreambuf_iterator<char>(in), {});
  }
  REQUIRE(base.size() == 40);
  std::mt19937 rng(1234);
  const std::string p = (dir / "m_depth.bin").string();
  int ok = 0, errors = 0;
  for (int it = 0; it < 400; ++it) {
    std::vector<char> b = base;
    const int kind = it % 4;
    if (kind == 0) {  // one header field set to an extreme or random value
      const std::int32_t vals[] = {
          0, -1, 1, 320, 240, 321, 1 << 30, INT32_MIN, INT32_MAX, static_cast<std::int32_t>(rng())};
      const std::int32_t v = vals[rng() % 10];
      std::memcpy(b.data() + 4 * (rng() % 6), &v, 4);
    } else if (kind == 1) {  // truncated or extended
      b.resize(rng() % 60);
    } else {  // random bytes anywhere
      for (int k = 0; k < 3; ++k) b[rng() % b.size()] = static_cast<char>(rng());
    }
    {
      std::ofstream out(p, std::ios::binary | std::ios::trunc);
      out.write(b.data(), static_cast<std::streamsize>(b.size()));
    }
    try {
      const Frame f = read_msra_depth(p);
      CHECK(f.depth.size() == 320u * 240u);
      ++ok;
    } catch (const Error& e) {
      CHECK(std::string(e.what()).find(p) != std::string::npos);
      ++errors;
    }
  }
  CHECK(ok > 0);
  CHECK(errors > 0);
  std::error_code ec;
  fs::remove_all(dir, ec);
}

TEST_CASE("MSRA depth and normals read bit for bit; a bad value is named by its pixel",
          "[datasets][bad]") {
  // A frame with random depths in its box (-0 among them) and random unit-ish normals, written
  // by MsraWriter and read back: every value's bits, and zero outside the box.
  namespace fs = std::filesystem;
  const fs::path dir =
      fs::temp_directory_path() / ("palmtree_read_bits_" + std::to_string(getpid()));
  fs::remove_all(dir);
  Frame f;
  f.resize(Intrinsics{});
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> z(200.f, 900.f), n(-1.f, 1.f);
  for (int v = 60; v < 180; ++v)
    for (int u = 90; u < 230; ++u) f.depth[static_cast<std::size_t>(v) * f.width() + u] = z(rng);
  f.depth[100 * f.width() + 100] = -0.f;
  f.normals.resize(f.depth.size() * 3);
  for (float& x : f.normals) x = n(rng);
  f.has_joints = true;
  {
    MsraWriter w(dir.string());
    w.add(f);
  }
  MsraFolder folder(dir.string());
  const Frame g = folder.load(0);
  REQUIRE(g.depth.size() == f.depth.size());
  CHECK(std::memcmp(g.depth.data(), f.depth.data(), f.depth.size() * 4) == 0);
  REQUIRE(g.normals.size() == f.normals.size());
  CHECK(std::memcmp(g.normals.data(), f.normals.data(), f.normals.size() * 4) == 0);
  // A negative depth and a NaN normal, each named by its pixel.
  const std::string depth = (dir / "000000_depth.bin").string(),
                    normals = (dir / "000000_normals.bin").string();
  auto poke = [](const std::string& path, long offset, float value) {
    std::fstream io(path, std::ios::in | std::ios::out | std::ios::binary);
    io.seekp(offset);
    io.write(reinterpret_cast<const char*>(&value), 4);  // little-endian hosts (x86-64, ARM)
  };
  // The written box is the frame's nonzero pixels: (90, 60) to (230, 180).
  poke(depth, 24 + 4 * ((150 - 60) * 140 + (200 - 90)), -3.f);
  expect_error([&] { read_msra_depth(depth); }, {depth, "negative depth at pixel (200,150)"});
  poke(depth, 24 + 4 * ((150 - 60) * 140 + (200 - 90)), 500.f);
  poke(normals, 12 * (70 * 320 + 33) + 8, std::numeric_limits<float>::quiet_NaN());
  expect_error([&] { folder.load(0); }, {normals, "non-finite normal at pixel (33,70)"});
  fs::remove_all(dir);
}
