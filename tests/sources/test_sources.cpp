// Source specs, the factory, frame helpers, the .ptrec format (round trip, damage) and replay of
// recordings, MSRA folders and PNG folders.
#include <linux/videodev2.h>
#include <palmtree/platform/recording.h>
#include <palmtree/platform/replay_source.h>
#include <palmtree/platform/source.h>
#include <palmtree/platform/v4l2_source.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <vector>
#include "../test_util.h"

using palmtree::test::contains;

using namespace palmtree;
using namespace palmtree::platform;
namespace fs = std::filesystem;
using palmtree::test::TempDir;

namespace {

std::string spec_error(const std::string& spec) {
  try {
    (void)parse_source_spec(spec);
  } catch (const SourceError& e) {
    return e.what();
  }
  return "";
}

RawDepthFrame make_frame(int w, int h, std::uint32_t seq, std::int64_t ts, float unit = 1.0f) {
  RawDepthFrame f;
  f.shape(w, h);
  f.unit_mm = unit;
  f.sequence = seq;
  f.timestamp_us = ts;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      f.storage[static_cast<std::size_t>(y) * w + x] =
          static_cast<std::uint16_t>((x * 7 + y * 13 + seq * 101) % 4000);
  return f;
}

bool same_samples(const RawDepthFrame& a, const RawDepthFrame& b) {
  if (a.width != b.width || a.height != b.height) return false;
  for (std::size_t i = 0; i < a.pixels(); ++i)
    if (a.storage[i] != b.storage[i]) return false;
  return true;
}

// Writes n frames 33 ms apart.
void write_recording(const std::string& path, int n, int w = 8, int h = 6, bool close = true) {
  RecordingInfo ri;
  ri.width = w;
  ri.height = h;
  ri.unit_mm = 0.5f;
  ri.has_intrinsics = true;
  ri.K = Intrinsics{100.0f, 101.0f, 4.0f, 3.0f, w, h};
  RecordingWriter wr(path, ri);
  for (int i = 0; i < n; ++i) wr.write(make_frame(w, h, 10 + i, 5000 + 33333LL * i, 0.5f));
  if (close) wr.close();
}

std::vector<unsigned char> slurp(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return std::vector<unsigned char>((std::istreambuf_iterator<char>(f)), {});
}
void spit(const std::string& p, const std::vector<unsigned char>& d) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(d.data()), static_cast<std::streamsize>(d.size()));
}

std::unique_ptr<DepthSource> opened(const std::string& spec) {
  auto s = make_source(spec);
  SourceStatus st = s->open();
  INFO(st.message);
  REQUIRE(st.ok());
  REQUIRE(s->start().ok());
  return s;
}

}  // namespace

// ---- Specs
// ----------------------------------------------------------------------------------------

TEST_CASE("sources: v4l2 specs parse with their parameters", "[sources][v4l2]") {
  const SourceSpec s = parse_source_spec("v4l2:/dev/video2?unit=0.125&width=640&height=480&fps=30");
  CHECK(s.kind == SourceKind::kV4l2);
  CHECK(s.target == "/dev/video2");
  CHECK(s.params.size() == 4);
  const V4l2Options o = v4l2_options_from_spec(s);
  CHECK(o.device == "/dev/video2");
  CHECK(o.unit_mm == 0.125f);
  CHECK(o.width == 640);
  CHECK(o.height == 480);
  CHECK(o.fps == 30.0);
  CHECK(o.format == V4l2Format::kAuto);
  CHECK_FALSE(o.has_intrinsics);
  const V4l2Options o2 =
      v4l2_options_from_spec(parse_source_spec("v4l2:/dev/video0?format=y16&fx=1&fy=2&cx=3&cy=4"));
  CHECK(o2.format == V4l2Format::kY16);
  CHECK(o2.unit_mm == 1.0f);
  CHECK(o2.has_intrinsics);
  CHECK(o2.K.fy == 2.0f);
  CHECK(parse_source_spec("v4l2:/dev/video0").params.empty());
}

TEST_CASE("sources: replay, synth and libcamera specs parse", "[sources]") {
  SourceSpec s = parse_source_spec("replay:/data/take 1.ptrec?speed=fast&loop=1");
  CHECK(s.kind == SourceKind::kReplay);
  CHECK(s.target == "/data/take 1.ptrec");
  ReplayOptions o = replay_options_from_spec(s);
  CHECK(o.speed == ReplaySpeed::kFast);
  CHECK(o.loop);
  o = replay_options_from_spec(parse_source_spec("replay:x?speed=loop"));
  CHECK(o.speed == ReplaySpeed::kRecorded);
  CHECK(o.loop);
  o = replay_options_from_spec(parse_source_spec("replay:x"));
  CHECK(o.speed == ReplaySpeed::kRecorded);
  CHECK_FALSE(o.loop);
  CHECK_FALSE(o.has_unit);
  CHECK(parse_source_spec("synth").kind == SourceKind::kSynth);
  CHECK(parse_source_spec("synth:wave?fps=30&whatever=1").params.size() == 2);
  s = parse_source_spec("libcamera:/base/soc/i2c0mux/i2c@1/imx219@10");
  CHECK(s.kind == SourceKind::kLibcamera);
  CHECK(s.target == "/base/soc/i2c0mux/i2c@1/imx219@10");
}

TEST_CASE("sources: malformed specs give clear errors", "[sources]") {
  CHECK(contains(spec_error(""), "empty"));
  CHECK(contains(spec_error("webcam:/dev/video0"), "unknown source kind 'webcam'"));
  CHECK(contains(spec_error("v4l2"), "needs a device path"));
  CHECK(contains(spec_error("v4l2:video0"), "not an absolute path"));
  CHECK(contains(spec_error("v4l2:/dev/video0?"), "empty parameter list"));
  CHECK(contains(spec_error("v4l2:/dev/video0?unit"), "has no '=value'"));
  CHECK(contains(spec_error("v4l2:/dev/video0?unit="), "empty value"));
  CHECK(contains(spec_error("v4l2:/dev/video0?=3"), "has no name"));
  CHECK(contains(spec_error("v4l2:/dev/video0?unit=1&&fps=3"), "stray '&'"));
  CHECK(contains(spec_error("v4l2:/dev/video0?unit=1&unit=2"), "given twice"));
  CHECK(contains(spec_error("v4l2:/dev/video0?speed=fast"), "unknown parameter 'speed'"));
  CHECK(contains(spec_error("v4l2:/dev/video0?unit=abc"), "not a number"));
  CHECK(contains(spec_error("v4l2:/dev/video0?unit=-1"), "out of range"));
  CHECK(contains(spec_error("v4l2:/dev/video0?width=64x"), "not an integer"));
  CHECK(contains(spec_error("v4l2:/dev/video0?width=0"), "out of range"));
  CHECK(contains(spec_error("v4l2:/dev/video0?format=rgb"), "format=rgb"));
  CHECK(contains(spec_error("v4l2:/dev/video0?fx=100"), "all of fx, fy, cx, cy"));
  CHECK(contains(spec_error("replay:"), "needs a path"));
  CHECK(contains(spec_error("replay:x?speed=slow"), "speed=slow"));
  CHECK(contains(spec_error("replay:x?loop=yes"), "loop=yes"));
  CHECK(contains(spec_error("replay:x?fps=nan"), "not a number"));
  // Every message quotes the spec.
  CHECK(contains(spec_error("v4l2:/dev/video0?unit=abc"), "'v4l2:/dev/video0?unit=abc'"));
}

TEST_CASE("sources: synth and libcamera are reported as not built in this binary", "[sources]") {
  try {
    (void)make_source("synth");
    FAIL("synth made a source");
  } catch (const SourceError& e) {
    CHECK(contains(e.what(), "not built in this binary"));
    CHECK(contains(e.what(), "synth"));
  }
  try {
    (void)make_source("libcamera:0");
    FAIL("libcamera made a source");
  } catch (const SourceError& e) {
    CHECK(contains(e.what(), "libcamera support is not built"));
  }
}

TEST_CASE("sources: a registered factory serves its kind", "[sources]") {
  struct Dummy final : DepthSource {
    SourceStatus open() override { return SourceStatus::Ok(); }
    SourceStatus start() override { return SourceStatus::Ok(); }
    SourceStatus next(RawDepthFrame&, int) override { return {SourceCode::kEnd, "dummy end"}; }
    void stop() override {}
    void close() override {}
    SourceInfo info() const override { return {}; }
    SourceStats stats() const override { return {}; }
    std::string description() const override { return "dummy"; }
  };
  register_source_factory(SourceKind::kLibcamera,
                          [](const SourceSpec&) { return std::make_unique<Dummy>(); });
  auto s = make_source("libcamera:cam0");
  CHECK(s->description() == "dummy");
  register_source_factory(SourceKind::kLibcamera, nullptr);  // back to "not built"
  CHECK_THROWS_AS(make_source("libcamera:cam0"), SourceError);
}

TEST_CASE("sources: frame helpers", "[sources]") {
  RawDepthFrame f;
  f.reserve(4, 2);
  const std::uint16_t* p = f.storage.data();
  f.shape(4, 2);
  f.shape(2, 2);  // smaller: no reallocation
  CHECK(f.storage.data() == p);
  CHECK(f.pixels() == 4);
  f.storage[0] = 0;
  f.storage[1] = 8;
  f.storage[2] = 65535;
  f.storage[3] = 1;
  f.unit_mm = 0.125f;
  std::vector<float> mm(4, -1.0f);
  REQUIRE(to_millimetres(f, mm));
  CHECK(mm[0] == 0.0f);
  CHECK(mm[1] == 1.0f);
  CHECK(mm[2] == 8191.875f);
  CHECK(mm[3] == 0.125f);
  std::vector<float> small(3, -1.0f);
  CHECK_FALSE(to_millimetres(f, small));
  CHECK(small[0] == -1.0f);
  CHECK(fourcc_to_string(V4L2_PIX_FMT_Z16) == "Z16 ");
  const Intrinsics K = default_intrinsics(640, 480);
  CHECK(K.fx == Approx(2 * 241.42f));
  CHECK(K.cx == 320.0f);
  CHECK(K.width == 640);
}

// ---- Recording format
// -------------------------------------------------------------------------------

TEST_CASE("sources: crc32 matches the IEEE check value", "[sources]") {
  const char* s = "123456789";
  CHECK(crc32_update(0, s, 9) == 0xCBF43926u);
  CHECK(crc32_update(crc32_update(0, s, 4), s + 4, 5) == 0xCBF43926u);
}

TEST_CASE("sources: recording round trip", "[sources]") {
  TempDir d("rt");
  const std::string path = d.file("a.ptrec");
  write_recording(path, 5);
  CHECK(fs::file_size(path) == 64 + 5 * (24 + 8 * 6 * 2));
  RecordingReader r(path);
  CHECK(r.size() == 5);
  CHECK(r.info().frame_count == 5);
  CHECK(r.info().width == 8);
  CHECK(r.info().height == 6);
  CHECK(r.info().unit_mm == 0.5f);
  CHECK(r.info().has_intrinsics);
  CHECK(r.info().K.fx == 100.0f);
  CHECK(r.info().K.cy == 3.0f);
  CHECK_FALSE(r.truncated());
  CHECK_FALSE(r.count_mismatch());
  CHECK(r.report().empty());
  RawDepthFrame f;
  for (int i = 4; i >= 0; --i) {
    std::string err;
    REQUIRE(r.read(static_cast<std::size_t>(i), f, &err));
    CHECK(f.sequence == static_cast<std::uint32_t>(10 + i));
    CHECK(f.timestamp_us == 5000 + 33333LL * i);
    CHECK(f.unit_mm == 0.5f);
    CHECK(same_samples(f, make_frame(8, 6, 10 + i, 0)));
  }
  std::string err;
  CHECK_FALSE(r.read(5, f, &err));
  CHECK(contains(err, "out of range"));
}

TEST_CASE("sources: the writer rejects frames that do not fit the recording", "[sources]") {
  TempDir d("wr");
  RecordingInfo ri;
  ri.width = 4;
  ri.height = 4;
  RecordingWriter w(d.file("w.ptrec"), ri);
  CHECK_THROWS_WITH(w.write(make_frame(5, 4, 0, 0)),
                    Catch::Contains("is 5x4, the recording is 4x4"));
  CHECK_THROWS_WITH(w.write(make_frame(4, 4, 0, 0, 0.25f)), Catch::Contains("depth unit"));
  w.write(make_frame(4, 4, 0, 0));
  w.close();
  w.close();  // idempotent
  CHECK_THROWS(w.write(make_frame(4, 4, 0, 0)));
  CHECK(RecordingReader(d.file("w.ptrec")).size() == 1);
  ri.width = 5000;
  CHECK_THROWS_WITH(RecordingWriter(d.file("big.ptrec"), ri), Catch::Contains("outside 1..4096"));
  ri.width = 4;
  ri.unit_mm = 0.0f;
  CHECK_THROWS_WITH(RecordingWriter(d.file("u.ptrec"), ri), Catch::Contains("depth unit"));
  CHECK_THROWS_WITH(RecordingWriter((d.path / "no" / "dir.ptrec").string(), RecordingInfo{4, 4}),
                    Catch::Contains("cannot create"));
}

TEST_CASE("sources: a truncated recording is read up to its last whole frame", "[sources]") {
  TempDir d("trunc");
  const std::string path = d.file("t.ptrec");
  write_recording(path, 4);
  std::vector<unsigned char> bytes = slurp(path);
  bytes.resize(bytes.size() - 30);  // cut into the last frame
  spit(path, bytes);
  RecordingReader r(path);
  CHECK(r.size() == 3);
  CHECK(r.truncated());
  CHECK(r.truncated_bytes() == 24 + 96 - 30);
  CHECK(r.count_mismatch());
  CHECK(contains(r.report(), "last frame truncated"));
  CHECK(contains(r.report(), "header says 4 frames, 3 found"));
  RawDepthFrame f;
  CHECK(r.read(2, f));
  CHECK(f.sequence == 12);
}

TEST_CASE("sources: an unfinalised recording (writer crashed) is scanned", "[sources]") {
  TempDir d("crash");
  const std::string path = d.file("c.ptrec");
  {
    // What a crashed writer leaves: records complete, the header's frame count still 0 (it is
    // written at close). Write a normal file, then put the count back to 0 with a valid checksum.
    RecordingInfo ri;
    ri.width = 8;
    ri.height = 6;
    RecordingWriter w(path, ri);
    for (int i = 0; i < 3; ++i) w.write(make_frame(8, 6, i, i));
    w.close();
    std::vector<unsigned char> b = slurp(path);
    for (int i = 32; i < 40; ++i) b[static_cast<std::size_t>(i)] = 0;
    const std::uint32_t crc = crc32_update(0, b.data(), 60);
    for (int i = 0; i < 4; ++i)
      b[static_cast<std::size_t>(60 + i)] = static_cast<unsigned char>(crc >> (8 * i));
    spit(path, b);
  }
  RecordingReader r(path);
  CHECK(r.info().frame_count == 0);
  CHECK(r.size() == 3);
  CHECK(contains(r.report(), "not finalised"));
  RawDepthFrame f;
  CHECK(r.read(2, f));
}

TEST_CASE("sources: damaged recordings give clear errors naming the file", "[sources]") {
  TempDir d("bad");
  const std::string path = d.file("b.ptrec");
  write_recording(path, 3);
  const std::vector<unsigned char> good = slurp(path);
  auto open_error = [&](std::vector<unsigned char> bytes) -> std::string {
    spit(path, bytes);
    try {
      RecordingReader r(path);
    } catch (const std::exception& e) {
      return e.what();
    }
    return "";
  };
  std::vector<unsigned char> b = good;
  b[0] = 'X';
  std::string e = open_error(b);
  CHECK(contains(e, "bad magic"));
  CHECK(contains(e, path));
  CHECK(contains(open_error({'P', 'A', 'L', 'M', 'T', 'R', 'E', 'C', 1, 0}), "too short"));
  CHECK(contains(open_error({}), "too short"));
  b = good;
  b[8] = 2;
  CHECK(contains(open_error(b), "unsupported recording version 2"));
  b = good;
  b[17] = 0x7F;  // width without fixing the checksum
  CHECK(contains(open_error(b), "header checksum mismatch"));
  // Hostile but consistent header: huge size with a valid checksum is rejected by range.
  b = good;
  b[16] = 0xFF;
  b[17] = 0xFF;
  b[18] = 0xFF;
  b[19] = 0x7F;
  const std::uint32_t crc = crc32_update(0, b.data(), 60);
  for (int i = 0; i < 4; ++i)
    b[static_cast<std::size_t>(60 + i)] = static_cast<unsigned char>(crc >> (8 * i));
  CHECK(contains(open_error(b), "outside 1..4096"));
  CHECK(contains(open_error(good), ""));  // the good file opens
  std::string missing;
  try {
    RecordingReader r(d.file("nope.ptrec"));
  } catch (const std::exception& ex) {
    missing = ex.what();
  }
  CHECK(contains(missing, "nope.ptrec"));

  // A flipped sample: the file opens, that frame fails its checksum, the others read.
  b = good;
  b[64 + 24 + 96 + 24 + 10] ^= 0x01;  // frame 1 payload
  spit(path, b);
  RecordingReader r(path);
  REQUIRE(r.size() == 3);
  RawDepthFrame f;
  std::string err;
  CHECK(r.read(0, f, &err));
  CHECK_FALSE(r.read(1, f, &err));
  CHECK(contains(err, "frame 1: checksum mismatch"));
  CHECK(r.read(2, f, &err));
  // Garbage after the last good record.
  b = good;
  b.insert(b.begin() + 64 + 2 * 120, 7, 0xAB);
  spit(path, b);
  RecordingReader g(path);
  CHECK(g.size() == 2);
  CHECK(g.garbage_bytes() == 7 + 120);
  CHECK(contains(g.report(), "damaged bytes after frame 2"));
}

// ---- Replay
// -----------------------------------------------------------------------------------------

TEST_CASE("sources: replay of a recording, fast and looped", "[sources]") {
  TempDir d("rp");
  const std::string path = d.file("r.ptrec");
  write_recording(path, 3);
  {
    auto s = opened("replay:" + path + "?speed=fast");
    CHECK(s->info().width == 8);
    CHECK(s->info().unit_mm == 0.5f);
    CHECK(s->info().has_intrinsics);
    CHECK(s->info().K.fx == 100.0f);
    CHECK(s->info().fps == Approx(30.0).epsilon(0.01));
    CHECK(contains(s->description(), "recording"));
    RawDepthFrame f;
    for (int i = 0; i < 3; ++i) {
      REQUIRE(s->next(f, 0).ok());
      CHECK(f.sequence == static_cast<std::uint32_t>(10 + i));
      CHECK(f.timestamp_us == 5000 + 33333LL * i);
      CHECK(same_samples(f, make_frame(8, 6, 10 + i, 0)));
    }
    const SourceStatus e = s->next(f, 0);
    CHECK(e.code == SourceCode::kEnd);
    CHECK(s->next(f, 0).code == SourceCode::kEnd);
    CHECK(s->stats().frames == 3);
  }
  {
    auto s = opened("replay:" + path + "?speed=fast&loop=1");
    RawDepthFrame f;
    std::vector<std::uint32_t> seqs;
    std::vector<std::int64_t> ts;
    for (int i = 0; i < 7; ++i) {
      REQUIRE(s->next(f, 0).ok());
      seqs.push_back(f.sequence);
      ts.push_back(f.timestamp_us);
      CHECK(same_samples(f, make_frame(8, 6, 10 + i % 3, 0)));
    }
    CHECK(seqs == std::vector<std::uint32_t>{10, 11, 12, 13, 14, 15, 16});
    for (std::size_t i = 1; i < ts.size(); ++i) CHECK(ts[i] - ts[i - 1] == Approx(33333).margin(1));
  }
}

TEST_CASE("sources: replay at recorded speed waits and reports kTimeout for long gaps",
          "[sources]") {
  TempDir d("gap");
  const std::string path = d.file("g.ptrec");
  {
    RecordingInfo ri;
    ri.width = 4;
    ri.height = 4;
    RecordingWriter w(path, ri);
    w.write(make_frame(4, 4, 0, 0));
    w.write(make_frame(4, 4, 1, 10000000));  // 10 s later
    w.close();
  }
  auto s = opened("replay:" + path);
  RawDepthFrame f;
  REQUIRE(s->next(f, 10).ok());
  const SourceStatus t = s->next(f, 10);
  CHECK(t.code == SourceCode::kTimeout);
  CHECK(f.sequence == 0);
  CHECK(s->stats().timeouts == 1);
}

TEST_CASE("sources: replay of a damaged recording reports the bad frame and goes on", "[sources]") {
  TempDir d("rbad");
  const std::string path = d.file("b.ptrec");
  write_recording(path, 3);
  std::vector<unsigned char> b = slurp(path);
  b[64 + 120 + 30] ^= 0xFF;  // frame 1
  b.resize(b.size() - 5);    // and truncate frame 2
  spit(path, b);
  auto src = make_source("replay:" + path + "?speed=fast");
  REQUIRE(src->open().ok());
  auto* rp = dynamic_cast<ReplaySource*>(src.get());
  REQUIRE(rp);
  CHECK(contains(rp->issues(), "truncated"));
  REQUIRE(src->start().ok());
  RawDepthFrame f;
  CHECK(src->next(f, 0).ok());
  const SourceStatus e = src->next(f, 0);
  CHECK(e.code == SourceCode::kError);
  CHECK(contains(e.message, "checksum mismatch"));
  CHECK(src->next(f, 0).code == SourceCode::kEnd);
  CHECK(src->stats().errors == 1);
}

TEST_CASE("sources: replay errors", "[sources]") {
  TempDir d("rerr");
  RawDepthFrame f;
  auto s = make_source("replay:" + d.file("missing.ptrec"));
  SourceStatus st = s->open();
  CHECK(st.code == SourceCode::kError);
  CHECK(contains(st.message, "no such file"));
  CHECK(s->start().code == SourceCode::kError);
  s = make_source("replay:" + d.path.string());  // empty folder
  st = s->open();
  CHECK(st.code == SourceCode::kError);
  CHECK(contains(st.message, "no MSRA frames"));
  write_recording(d.file("r.ptrec"), 1);
  s = make_source("replay:" + d.file("r.ptrec") + "?unit=2");
  CHECK(contains(s->open().message, "unit= does not apply"));
  spit(d.file("junk.ptrec"), {1, 2, 3});
  s = make_source("replay:" + d.file("junk.ptrec"));
  st = s->open();
  CHECK(st.code == SourceCode::kError);
  CHECK(contains(st.message, "junk.ptrec"));
  s = make_source("replay:" + d.file("r.ptrec"));
  REQUIRE(s->open().ok());
  CHECK(s->next(f, 0).code == SourceCode::kError);  // not started
}

TEST_CASE("sources: replay of a 16-bit PNG folder", "[sources]") {
  TempDir d("png");
  for (int i = 0; i < 3; ++i) {
    const RawDepthFrame f = make_frame(6, 5, static_cast<std::uint32_t>(i), 0);
    std::vector<std::uint16_t> g(f.storage.begin(), f.storage.begin() + 30);
    char name[32];
    std::snprintf(name, sizeof name, "frame_%03d.png", i);
    train::write_png_gray16(d.file(name), 6, 5, g);
  }
  spit(d.file("notes.txt"), {'h', 'i'});
  auto s = opened("replay:" + d.path.string() + "?speed=fast&unit=0.25&fps=10");
  CHECK(s->info().width == 6);
  CHECK(s->info().height == 5);
  CHECK(s->info().unit_mm == 0.25f);
  CHECK(s->info().format == "png");
  CHECK(contains(s->description(), "PNG folder"));
  RawDepthFrame f;
  for (int i = 0; i < 3; ++i) {
    REQUIRE(s->next(f, 0).ok());
    CHECK(f.sequence == static_cast<std::uint32_t>(i));
    CHECK(f.timestamp_us == 100000LL * i);
    CHECK(f.unit_mm == 0.25f);
    CHECK(same_samples(f, make_frame(6, 5, static_cast<std::uint32_t>(i), 0)));
  }
  CHECK(s->next(f, 0).code == SourceCode::kEnd);

  // A frame of another size is an error for that frame.
  train::write_png_gray16(d.file("frame_004.png"), 3, 3, std::vector<std::uint16_t>(9, 1));
  s = opened("replay:" + d.path.string() + "?speed=fast");
  for (int i = 0; i < 3; ++i) REQUIRE(s->next(f, 0).ok());
  const SourceStatus e = s->next(f, 0);
  CHECK(e.code == SourceCode::kError);
  CHECK(contains(e.message, "frame_004.png"));
}

TEST_CASE("sources: replay of an MSRA folder quantises to the unit", "[sources]") {
  TempDir d("msra");
  {
    train::MsraWriter w(d.path.string());
    for (int i = 0; i < 2; ++i) {
      train::Frame fr;
      fr.resize(Intrinsics::msra());
      for (int v = 100; v < 140; ++v)
        for (int u = 150; u < 190; ++u)
          fr.depth[static_cast<std::size_t>(v) * 320 + u] =
              400.0f + 0.25f * static_cast<float>(u - 150) + 10.0f * i;
      fr.has_joints = true;
      for (auto& j : fr.joints) j = Eigen::Vector3f(0, 0, 400);
      w.add(fr);
    }
    w.finish();
  }
  auto s = opened("replay:" + d.path.string() + "?speed=fast");
  CHECK(s->info().width == 320);
  CHECK(s->info().height == 240);
  CHECK(s->info().unit_mm == 0.125f);
  CHECK(s->info().format == "msra");
  RawDepthFrame f;
  for (int i = 0; i < 2; ++i) {
    REQUIRE(s->next(f, 0).ok());
    CHECK(f.at(0, 0) == 0);
    CHECK(f.at(150, 100) == static_cast<std::uint16_t>((400.0f + 10.0f * i) / 0.125f));
    CHECK(f.at(153, 120) == static_cast<std::uint16_t>((400.75f + 10.0f * i) / 0.125f));
    std::vector<float> mm(f.pixels());
    REQUIRE(to_millimetres(f, mm));
    CHECK(mm[120 * 320 + 153] == 400.75f + 10.0f * i);
  }
  CHECK(s->next(f, 0).code == SourceCode::kEnd);
  // With unit=1 the depths are rounded to whole millimetres.
  s = opened("replay:" + d.path.string() + "?speed=fast&unit=1");
  REQUIRE(s->next(f, 0).ok());
  CHECK(f.at(153, 120) == 401);
}

TEST_CASE("sources: palmtree record converts a replay into a .ptrec", "[sources]") {
  TempDir d("cli");
  const std::string in = d.file("in.ptrec"), out = d.file("out.ptrec");
  write_recording(in, 4);
  const std::string cmd = std::string(PALMTREE_CLI) + " record --quiet --source 'replay:" + in +
                          "?speed=fast' --out " + out + " > " + d.file("log") + " 2>&1";
  REQUIRE(std::system(cmd.c_str()) == 0);
  RecordingReader a(in), b(out);
  REQUIRE(b.size() == 4);
  CHECK(b.info().unit_mm == 0.5f);
  CHECK(b.info().K.fx == 100.0f);
  RawDepthFrame fa, fb;
  for (std::size_t i = 0; i < 4; ++i) {
    REQUIRE(a.read(i, fa));
    REQUIRE(b.read(i, fb));
    CHECK(same_samples(fa, fb));
    CHECK(fa.timestamp_us == fb.timestamp_us);
    CHECK(fa.sequence == fb.sequence);
  }
  const std::vector<unsigned char> log = slurp(d.file("log"));
  CHECK(contains(std::string(log.begin(), log.end()), "recorded 4 frames (8x6, unit 0.5 mm)"));
  CHECK(contains(std::string(log.begin(), log.end()), "stopped: source ended"));
  // Bad arguments fail with a message and a non-zero exit.
  CHECK(std::system((std::string(PALMTREE_CLI) + " record --source 'bogus:x' --out " + out +
                     " > /dev/null 2>&1")
                        .c_str()) != 0);
  // The synthetic live source records too (as fast as it renders), for a given frame count.
  const std::string synth = d.file("synth.ptrec");
  REQUIRE(std::system((std::string(PALMTREE_CLI) +
                       " record --quiet --source 'synth?speed=fast&seed=4&w=160&h=120' --frames 3 "
                       "--out " +
                       synth + " > /dev/null 2>&1")
                          .c_str()) == 0);
  RecordingReader c(synth);
  CHECK(c.size() == 3);
  CHECK(c.info().width == 160);
  CHECK(c.info().height == 120);
  RawDepthFrame fc;
  REQUIRE(c.read(2, fc));
  int valid = 0;
  for (int v = 0; v < 120; ++v)
    for (int u = 0; u < 160; ++u) valid += fc.at(u, v) != 0;
  CHECK(valid > 200);  // a hand is in view
  CHECK(std::system(
            (std::string(PALMTREE_CLI) + " record --out " + out + " > /dev/null 2>&1").c_str()) !=
        0);
}
