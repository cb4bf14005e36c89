// V4L2 source against the in-process fake device (fake_v4l2_device.h) through the syscall seam:
// format choice, configuration, streaming, newest-frame dropping and every error path.
#include <palmtree/platform/v4l2_source.h>
#include <sys/mman.h>

#include <catch2/catch.hpp>
#include <cerrno>
#include <cstring>

#include "../test_util.h"
#include "fake_v4l2_device.h"

using palmtree::test::contains;

using namespace palmtree::platform;

namespace {

// The seam over the fake device: mmap hands out pointers into `mem` (offsets must be
// page-aligned and inside the buffers, like the kernel checks).
class FakeSeam final : public V4l2Syscalls {
 public:
  static constexpr int kFd = 42;
  explicit FakeSeam(fakev4l2::Config c = {}) : dev(std::move(c)) {
    dev.allocate = [this](std::size_t n) {
      mem.assign(n, 0);
      return mem.data();
    };
    dev.release = [] {};
  }
  int open(const char* path, int) override {
    ++opens;
    if (std::strcmp(path, dev.config().path.c_str()) != 0) {
      errno = ENOENT;
      return -1;
    }
    const int r = dev.open();
    if (r < 0) {
      errno = -r;
      return -1;
    }
    ++open_fds;
    return kFd;
  }
  int close(int fd) override {
    if (fd != kFd) {
      errno = EBADF;
      return -1;
    }
    dev.close();
    --open_fds;
    return 0;
  }
  int ioctl(int fd, unsigned long request, void* arg) override {
    if (fd != kFd) {
      errno = EBADF;
      return -1;
    }
    const int r = dev.ioctl(request, arg);
    if (r < 0) {
      errno = -r;
      return -1;
    }
    return r;
  }
  void* mmap(void*, std::size_t length, int, int, int fd, off_t offset) override {
    if (mmap_errno != 0) {
      errno = mmap_errno;
      return MAP_FAILED;
    }
    if (fd != kFd || offset % 4096 != 0 || static_cast<std::size_t>(offset) + length > mem.size()) {
      errno = EINVAL;
      return MAP_FAILED;
    }
    ++maps;
    return mem.data() + offset;
  }
  int munmap(void*, std::size_t) override {
    --maps;
    return 0;
  }
  int poll(struct pollfd* fds, nfds_t n, int timeout_ms) override {
    if (n != 1 || fds[0].fd != kFd) {
      errno = EINVAL;
      return -1;
    }
    ++polls;
    const int r = dev.poll(fds[0].events, &fds[0].revents, timeout_ms);
    if (r < 0) {
      errno = -r;
      return -1;
    }
    return r;
  }

  fakev4l2::Device dev;
  std::vector<unsigned char> mem;
  int opens = 0, open_fds = 0, maps = 0, polls = 0;
  int mmap_errno = 0;
};

bool content_ok(const RawDepthFrame& f) {
  for (int y = 0; y < f.height; ++y)
    for (int x = 0; x < f.width; ++x)
      if (f.at(x, y) != fakev4l2::sample(f.sequence, static_cast<std::uint32_t>(x),
                                         static_cast<std::uint32_t>(y),
                                         static_cast<std::uint32_t>(f.width),
                                         static_cast<std::uint32_t>(f.height)))
        return false;
  return true;
}

SourceStatus open_and_start(V4l2Source& src) {
  SourceStatus s = src.open();
  if (!s.ok()) return s;
  return src.start();
}

}  // namespace

TEST_CASE("v4l2: picks Z16 first", "[v4l2]") {
  fakev4l2::Config c;
  c.formats = {V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_Y16, V4L2_PIX_FMT_Z16};
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  const SourceStatus s = open_and_start(src);
  REQUIRE(s.ok());
  CHECK(src.info().format == "Z16 ");
  CHECK(seam.dev.pixelformat() == V4L2_PIX_FMT_Z16);
  CHECK(src.offered_formats().size() == 3);
  CHECK(src.info().width == 320);
  CHECK(src.info().height == 240);
  CHECK_FALSE(src.info().has_intrinsics);
  CHECK(contains(src.description(), "/dev/video0"));
  CHECK(contains(src.description(), "Z16"));
}

TEST_CASE("v4l2: falls back to Y16 with the configured unit", "[v4l2]") {
  fakev4l2::Config c;
  c.formats = {V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_Y16};
  FakeSeam seam(c);
  V4l2Options o;
  o.unit_mm = 0.25f;
  V4l2Source src(o, seam);
  REQUIRE(open_and_start(src).ok());
  CHECK(src.info().format == "Y16 ");
  RawDepthFrame f;
  REQUIRE(src.next(f, 100).ok());
  CHECK(f.unit_mm == 0.25f);
  CHECK(content_ok(f));
  std::vector<float> mm(f.pixels());
  REQUIRE(to_millimetres(f, mm));
  CHECK(mm[5] == static_cast<float>(f.storage[5]) * 0.25f);
}

TEST_CASE("v4l2: no depth format lists what the device offers", "[v4l2]") {
  fakev4l2::Config c;
  c.formats = {V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_MJPEG};
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  const SourceStatus s = src.open();
  REQUIRE(s.code == SourceCode::kError);
  CHECK(contains(s.message, "/dev/video0"));
  CHECK(contains(s.message, "'YUYV'"));
  CHECK(contains(s.message, "'MJPG'"));
  CHECK(contains(s.message, "Z16"));
  CHECK_FALSE(src.is_open());
  CHECK(seam.open_fds == 0);

  // Asking for a format the device lacks is an error too, even if another depth format exists.
  fakev4l2::Config c2;
  c2.formats = {V4L2_PIX_FMT_Y16};
  FakeSeam seam2(c2);
  V4l2Options o;
  o.format = V4l2Format::kZ16;
  V4l2Source src2(o, seam2);
  const SourceStatus s2 = src2.open();
  REQUIRE(s2.code == SourceCode::kError);
  CHECK(contains(s2.message, "'Y16 '"));
}

TEST_CASE("v4l2: GREY is used only when asked for and 16-bit", "[v4l2]") {
  fakev4l2::Config c;
  c.formats = {V4L2_PIX_FMT_GREY};
  {
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);  // auto does not take GREY
    CHECK(src.open().code == SourceCode::kError);
  }
  {
    FakeSeam seam(c);  // 8-bit GREY
    V4l2Options o;
    o.format = V4l2Format::kGrey;
    V4l2Source src(o, seam);
    const SourceStatus s = src.open();
    REQUIRE(s.code == SourceCode::kError);
    CHECK(contains(s.message, "not 16-bit"));
  }
  {
    c.grey_is_16bit = true;
    FakeSeam seam(c);
    V4l2Options o;
    o.format = V4l2Format::kGrey;
    V4l2Source src(o, seam);
    REQUIRE(open_and_start(src).ok());
    RawDepthFrame f;
    REQUIRE(src.next(f, 100).ok());
    CHECK(content_ok(f));
  }
}

TEST_CASE("v4l2: streams frames with content, sequence and timestamps", "[v4l2]") {
  FakeSeam seam;
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  CHECK(src.is_streaming());
  CHECK(seam.maps == 4);
  RawDepthFrame f;
  f.reserve(320, 240);
  const std::uint16_t* storage = f.storage.data();
  for (std::uint32_t i = 0; i < 6; ++i) {
    const SourceStatus s = src.next(f, 100);
    REQUIRE(s.ok());
    CHECK(s.message.empty());
    CHECK(f.sequence == i);
    CHECK(f.timestamp_us == fakev4l2::frame_timestamp_us(i));
    CHECK(f.width == 320);
    CHECK(f.height == 240);
    CHECK(content_ok(f));
  }
  CHECK(f.storage.data() == storage);  // the caller's buffer is reused, not reallocated
  CHECK(src.stats().frames == 6);
  CHECK(src.stats().drops == 0);
}

TEST_CASE("v4l2: sets resolution and frame rate", "[v4l2]") {
  FakeSeam seam;
  V4l2Options o;
  o.width = 640;
  o.height = 480;
  o.fps = 15;
  o.has_intrinsics = true;
  o.K = palmtree::Intrinsics{500, 501, 320, 240, 0, 0};
  V4l2Source src(o, seam);
  REQUIRE(open_and_start(src).ok());
  CHECK(src.info().width == 640);
  CHECK(src.info().height == 480);
  CHECK(seam.dev.width() == 640);
  CHECK(src.frame_rate_set());
  CHECK(src.info().fps == Approx(15.0));
  CHECK(seam.dev.fps() == Approx(15.0));
  CHECK(src.info().has_intrinsics);
  CHECK(src.info().K.fx == 500.0f);
  CHECK(src.info().K.width == 640);
  RawDepthFrame f;
  REQUIRE(src.next(f, 100).ok());
  CHECK(f.width == 640);
  CHECK(content_ok(f));
}

TEST_CASE("v4l2: a driver-adjusted size is accepted", "[v4l2]") {
  FakeSeam seam;  // offers 320x240 and 640x480
  V4l2Options o;
  o.width = 600;
  o.height = 400;
  V4l2Source src(o, seam);
  REQUIRE(open_and_start(src).ok());
  CHECK(src.info().width == 640);
  CHECK(src.info().height == 480);
}

TEST_CASE("v4l2: tolerates devices without S_PARM", "[v4l2]") {
  fakev4l2::Config c;
  c.parm_supported = false;
  FakeSeam seam(c);
  V4l2Options o;
  o.fps = 30;
  V4l2Source src(o, seam);
  REQUIRE(open_and_start(src).ok());
  CHECK_FALSE(src.frame_rate_set());
  CHECK(src.info().fps == 0.0);
  RawDepthFrame f;
  CHECK(src.next(f, 100).ok());
}

TEST_CASE("v4l2: open errors name the device and the cause", "[v4l2]") {
  SECTION("missing node") {
    FakeSeam seam;
    V4l2Options o;
    o.device = "/dev/video7";
    V4l2Source src(o, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "/dev/video7"));
    CHECK(contains(s.message, "no such device node"));
  }
  SECTION("busy") {
    fakev4l2::Config c;
    c.open_errno = EBUSY;
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "/dev/video0"));
    CHECK(contains(s.message, "busy"));
  }
  SECTION("permission") {
    fakev4l2::Config c;
    c.open_errno = EACCES;
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "permission denied"));
    CHECK(contains(s.message, "video"));
  }
  SECTION("other errno") {
    fakev4l2::Config c;
    c.open_errno = EIO;
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, std::strerror(EIO)));
  }
}

TEST_CASE("v4l2: rejects nodes that are not streaming capture devices", "[v4l2]") {
  SECTION("not V4L2 at all") {
    fakev4l2::Config c;
    c.ioctl_fail[VIDIOC_QUERYCAP] = {ENOTTY, -1, 0};
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "not a V4L2 device"));
    CHECK(seam.open_fds == 0);
  }
  SECTION("no capture") {
    fakev4l2::Config c;
    c.caps = V4L2_CAP_META_CAPTURE | V4L2_CAP_STREAMING;
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "not a video capture device"));
    CHECK(seam.open_fds == 0);
  }
  SECTION("no streaming") {
    fakev4l2::Config c;
    c.caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_READWRITE;
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "streaming"));
  }
}

TEST_CASE("v4l2: buffer setup failures", "[v4l2]") {
  SECTION("S_FMT busy") {
    fakev4l2::Config c;
    c.ioctl_fail[VIDIOC_S_FMT] = {EBUSY, -1, 0};
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "busy"));
  }
  SECTION("REQBUFS busy") {
    fakev4l2::Config c;
    c.ioctl_fail[VIDIOC_REQBUFS] = {EBUSY, -1, 0};
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "busy"));
    CHECK(seam.open_fds == 0);
  }
  SECTION("REQBUFS unsupported") {
    fakev4l2::Config c;
    c.ioctl_fail[VIDIOC_REQBUFS] = {EINVAL, -1, 0};
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    CHECK(contains(src.open().message, "mmap streaming"));
  }
  SECTION("too few buffers") {
    fakev4l2::Config c;
    c.max_buffers = 1;
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    CHECK(contains(src.open().message, "granted 1 buffers"));
  }
  SECTION("QUERYBUF fails") {
    fakev4l2::Config c;
    c.ioctl_fail[VIDIOC_QUERYBUF] = {EIO, 1, 2};
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "VIDIOC_QUERYBUF 2"));
    CHECK(seam.maps == 0);  // the two buffers mapped before were unmapped
    CHECK(seam.open_fds == 0);
  }
  SECTION("mmap fails") {
    FakeSeam seam;
    seam.mmap_errno = ENOMEM;
    V4l2Source src(V4l2Options{}, seam);
    const SourceStatus s = src.open();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "mmap of buffer 0"));
    CHECK(seam.open_fds == 0);
  }
  SECTION("STREAMON fails") {
    fakev4l2::Config c;
    c.ioctl_fail[VIDIOC_STREAMON] = {EIO, -1, 0};
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    REQUIRE(src.open().ok());
    const SourceStatus s = src.start();
    CHECK(s.code == SourceCode::kError);
    CHECK(contains(s.message, "VIDIOC_STREAMON"));
    CHECK_FALSE(src.is_streaming());
  }
  SECTION("ENUM_FMT fails") {
    fakev4l2::Config c;
    c.ioctl_fail[VIDIOC_ENUM_FMT] = {EIO, -1, 0};
    FakeSeam seam(c);
    V4l2Source src(V4l2Options{}, seam);
    CHECK(contains(src.open().message, "VIDIOC_ENUM_FMT"));
  }
}

TEST_CASE("v4l2: hands out the newest frame and counts the older ones as drops", "[v4l2]") {
  fakev4l2::Config c;
  c.burst = 3;
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  REQUIRE(src.next(f, 100).ok());
  CHECK(f.sequence == 2);
  CHECK(content_ok(f));
  CHECK(src.stats().drops == 2);
  REQUIRE(src.next(f, 100).ok());
  CHECK(f.sequence == 5);
  CHECK(content_ok(f));
  CHECK(src.stats().drops == 4);
  CHECK(src.stats().frames == 2);
}

TEST_CASE("v4l2: a stall gives kTimeout, counts it, and the stream resumes", "[v4l2]") {
  fakev4l2::Config c;
  c.stall_at = 3;
  c.stall_polls = 2;
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  for (int i = 0; i < 3; ++i) REQUIRE(src.next(f, 50).ok());
  const std::uint32_t before = f.sequence;
  SourceStatus s = src.next(f, 50);
  CHECK(s.code == SourceCode::kTimeout);
  CHECK(contains(s.message, "/dev/video0"));
  CHECK(contains(s.message, "50 ms"));
  CHECK(f.sequence == before);  // untouched
  CHECK(src.next(f, 50).code == SourceCode::kTimeout);
  CHECK(src.stats().timeouts == 2);
  REQUIRE(src.next(f, 50).ok());
  CHECK(f.sequence == 3);
  CHECK(content_ok(f));
}

TEST_CASE("v4l2: unplug gives kDisconnected and reopen() waits until the device is back",
          "[v4l2]") {
  fakev4l2::Config c;
  c.unplug_at = 4;
  c.replug_after = 2;
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  for (int i = 0; i < 4; ++i) REQUIRE(src.next(f, 50).ok());
  SourceStatus s = src.next(f, 50);
  REQUIRE(s.code == SourceCode::kDisconnected);
  CHECK(contains(s.message, "/dev/video0"));
  CHECK(src.next(f, 50).code == SourceCode::kDisconnected);  // stays disconnected
  CHECK(src.stats().disconnects == 1);
  // The node is gone for two attempts: reopen reports kDisconnected (not a hard error).
  s = src.reopen();
  CHECK(s.code == SourceCode::kDisconnected);
  CHECK(contains(s.message, "no such device node"));
  CHECK(src.reopen().code == SourceCode::kDisconnected);
  CHECK(seam.open_fds == 0);
  s = src.reopen();
  REQUIRE(s.ok());
  CHECK(src.stats().reconnects == 1);
  REQUIRE(src.next(f, 50).ok());
  CHECK(f.sequence == 0);  // a fresh device instance
  CHECK(content_ok(f));
  src.close();
  CHECK(seam.maps == 0);
  CHECK(seam.open_fds == 0);
}

TEST_CASE("v4l2: ENODEV from DQBUF is a disconnect", "[v4l2]") {
  fakev4l2::Config c;
  c.ioctl_fail[VIDIOC_DQBUF] = {ENODEV, 1, 2};
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  REQUIRE(src.next(f, 50).ok());  // DQBUF #1 frame, #2 EAGAIN
  const SourceStatus s = src.next(f, 50);
  CHECK(s.code == SourceCode::kDisconnected);
  CHECK(contains(s.message, "VIDIOC_DQBUF"));
  // Without a real unplug the device opens again at once.
  REQUIRE(src.reopen().ok());
  CHECK(src.next(f, 50).ok());
  CHECK(src.stats().reconnects == 1);
}

TEST_CASE("v4l2: other DQBUF errors are kError with the errno text", "[v4l2]") {
  fakev4l2::Config c;
  c.ioctl_fail[VIDIOC_DQBUF] = {EIO, 1, 0};
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  const SourceStatus s = src.next(f, 50);
  CHECK(s.code == SourceCode::kError);
  CHECK(contains(s.message, std::strerror(EIO)));
  CHECK(src.stats().errors == 1);
  // The frame is still ready and comes out next.
  REQUIRE(src.next(f, 50).ok());
  CHECK(content_ok(f));
}

TEST_CASE("v4l2: EINTR is retried transparently", "[v4l2]") {
  fakev4l2::Config c;
  c.poll_eintr = 1;
  c.ioctl_fail[VIDIOC_QUERYCAP] = {EINTR, 1, 0};
  c.ioctl_fail[VIDIOC_DQBUF] = {EINTR, 1, 0};
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  REQUIRE(src.next(f, 50).ok());
  CHECK(f.sequence == 0);
  CHECK(content_ok(f));
  CHECK(src.stats().retries == 3);
}

TEST_CASE("v4l2: frames flagged as corrupt are skipped and counted", "[v4l2]") {
  fakev4l2::Config c;
  c.error_flag_at = 1;
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  REQUIRE(src.next(f, 50).ok());
  CHECK(f.sequence == 0);
  REQUIRE(src.next(f, 50).ok());
  CHECK(f.sequence == 2);
  CHECK(content_ok(f));
  CHECK(src.stats().drops >= 1);
}

TEST_CASE("v4l2: padded rows are unpacked", "[v4l2]") {
  fakev4l2::Config c;
  c.row_padding = 64;
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  REQUIRE(src.next(f, 50).ok());
  CHECK(content_ok(f));
}

TEST_CASE("v4l2: calls out of order and close release everything", "[v4l2]") {
  FakeSeam seam;
  {
    V4l2Source src(V4l2Options{}, seam);
    RawDepthFrame f;
    CHECK(src.start().code == SourceCode::kError);
    CHECK(src.next(f, 10).code == SourceCode::kError);
    REQUIRE(src.open().ok());
    CHECK(src.next(f, 10).code == SourceCode::kError);  // not started
    REQUIRE(src.start().ok());
    REQUIRE(src.next(f, 10).ok());
    src.stop();
    CHECK_FALSE(src.is_streaming());
    CHECK(src.next(f, 10).code == SourceCode::kError);
    REQUIRE(src.start().ok());  // restart after stop
    REQUIRE(src.next(f, 10).ok());
    CHECK(content_ok(f));
  }  // destructor closes
  CHECK(seam.maps == 0);
  CHECK(seam.open_fds == 0);
  CHECK_FALSE(seam.dev.is_open());
  CHECK(seam.dev.calls(VIDIOC_STREAMOFF) >= 2);
}

TEST_CASE("v4l2: the frame-limited fake times out after its last frame", "[v4l2]") {
  fakev4l2::Config c;
  c.frames = 2;
  FakeSeam seam(c);
  V4l2Source src(V4l2Options{}, seam);
  REQUIRE(open_and_start(src).ok());
  RawDepthFrame f;
  CHECK(src.next(f, 10).ok());
  CHECK(src.next(f, 10).ok());
  CHECK(src.next(f, 10).code == SourceCode::kTimeout);
}
