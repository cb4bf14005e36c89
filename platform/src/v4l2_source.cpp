// V4L2 depth capture through the syscall seam (see v4l2_source.h).
#include <fcntl.h>
#include <linux/videodev2.h>
#include <palmtree/platform/v4l2_source.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>

namespace palmtree::platform {

namespace {

class RealSyscalls final : public V4l2Syscalls {
 public:
  int open(const char* path, int flags) override { return ::open(path, flags); }
  int close(int fd) override { return ::close(fd); }
  int ioctl(int fd, unsigned long request, void* arg) override { return ::ioctl(fd, request, arg); }
  void* mmap(void* addr, std::size_t length, int prot, int flags, int fd, off_t offset) override {
    return ::mmap(addr, length, prot, flags, fd, offset);
  }
  int munmap(void* addr, std::size_t length) override { return ::munmap(addr, length); }
  int poll(struct pollfd* fds, nfds_t nfds, int timeout_ms) override {
    return ::poll(fds, nfds, timeout_ms);
  }
};

std::string errno_text(int err) {
  char buf[128];
  // GNU strerror_r returns the message (maybe not in buf).
  const char* s = strerror_r(err, buf, sizeof buf);
  return s ? std::string(s) : std::string("errno ") + std::to_string(err);
}

bool is_missing(int err) { return err == ENOENT || err == ENODEV || err == ENXIO; }

const char* format_name(V4l2Format f) {
  switch (f) {
    case V4l2Format::kAuto:
      return "auto";
    case V4l2Format::kZ16:
      return "Z16";
    case V4l2Format::kY16:
      return "Y16";
    case V4l2Format::kGrey:
      return "GREY";
  }
  return "?";
}

std::string format_list(const std::vector<std::uint32_t>& f) {
  if (f.empty()) return "none";
  std::string s;
  for (std::uint32_t x : f) {
    if (!s.empty()) s += ", ";
    s += '\'';
    s += fourcc_to_string(x);
    s += '\'';
  }
  return s;
}

using Clock = std::chrono::steady_clock;

}  // namespace

V4l2Syscalls& real_v4l2_syscalls() {
  static RealSyscalls s;
  return s;
}

V4l2Options v4l2_options_from_spec(const SourceSpec& spec) {
  if (spec.kind != SourceKind::kV4l2) throw SourceError("not a v4l2 spec: " + spec.text);
  V4l2Options o;
  o.device = spec.target;
  const std::string f = spec.get("format", "auto");
  o.format = f == "z16"    ? V4l2Format::kZ16
             : f == "y16"  ? V4l2Format::kY16
             : f == "grey" ? V4l2Format::kGrey
                           : V4l2Format::kAuto;
  o.unit_mm = static_cast<float>(spec.get_double("unit", 1.0, 1e-6, 1000.0));
  o.width = spec.get_int("width", 0, 1, 16384);
  o.height = spec.get_int("height", 0, 1, 16384);
  o.fps = spec.get_double("fps", 0.0, 0.01, 10000.0);
  o.buffers = spec.get_int("buffers", 4, 2, 32);
  o.has_intrinsics = spec.get_intrinsics(o.K);
  return o;
}

V4l2Source::V4l2Source(V4l2Options opts, V4l2Syscalls& sys) : opts_(std::move(opts)), sys_(sys) {}

V4l2Source::~V4l2Source() { close(); }

int V4l2Source::xioctl(unsigned long request, void* arg) {
  for (;;) {
    const int r = sys_.ioctl(fd_, request, arg);
    if (r >= 0 || errno != EINTR) return r;
    ++stats_.retries;
  }
}

SourceStatus V4l2Source::fail(SourceCode code, const std::string& what, int err) {
  std::string msg = "v4l2 " + opts_.device + ": " + what;
  if (err != 0) msg += ": " + errno_text(err);
  return SourceStatus::make(code, std::move(msg));
}

SourceStatus V4l2Source::open() {
  close();
  int fd = -1;
  for (;;) {
    fd = sys_.open(opts_.device.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd >= 0 || errno != EINTR) break;
    ++stats_.retries;
  }
  if (fd < 0) {
    const int err = errno;
    // A missing node after a disconnect means "not back yet": the caller keeps waiting.
    const SourceCode missing = was_disconnected_ ? SourceCode::kDisconnected : SourceCode::kError;
    if (err == ENOENT)
      return fail(missing, "no such device node (camera not plugged in, or another /dev/videoN?)",
                  0);
    if (err == ENODEV || err == ENXIO) return fail(missing, "device not present (unplugged?)", 0);
    if (err == EBUSY)
      return fail(SourceCode::kError, "device is busy (another program is using it)", 0);
    if (err == EACCES || err == EPERM)
      return fail(SourceCode::kError,
                  "permission denied (add the user to the 'video' group or fix the udev rules)", 0);
    return fail(SourceCode::kError, "cannot open", err);
  }
  fd_ = fd;

  v4l2_capability cap{};
  if (xioctl(VIDIOC_QUERYCAP, &cap) < 0) {
    const int err = errno;
    close();
    if (err == ENOTTY || err == EINVAL)
      return fail(SourceCode::kError, "not a V4L2 device (VIDIOC_QUERYCAP unsupported)", 0);
    if (is_missing(err)) return fail(SourceCode::kDisconnected, "VIDIOC_QUERYCAP", err);
    return fail(SourceCode::kError, "VIDIOC_QUERYCAP", err);
  }
  const std::uint32_t caps =
      (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
  char card[sizeof cap.card + 1] = {};
  std::memcpy(card, cap.card, sizeof cap.card);
  if (!(caps & V4L2_CAP_VIDEO_CAPTURE)) {
    close();
    const char* why = (caps & V4L2_CAP_VIDEO_CAPTURE_MPLANE)
                          ? "is a multi-planar capture device (not supported)"
                          : "is not a video capture device (no V4L2_CAP_VIDEO_CAPTURE; a metadata "
                            "or output node?)";
    return fail(SourceCode::kError, std::string("'") + card + "' " + why, 0);
  }
  if (!(caps & V4L2_CAP_STREAMING)) {
    close();
    return fail(SourceCode::kError,
                std::string("'") + card + "' does not support streaming I/O (V4L2_CAP_STREAMING)",
                0);
  }
  card_ = card;

  SourceStatus s = negotiate_format();
  if (!s.ok()) {
    close();
    return s;
  }
  s = setup_buffers();
  if (!s.ok()) {
    close();
    return s;
  }
  disconnected_ = false;
  return SourceStatus::Ok();
}

SourceStatus V4l2Source::negotiate_format() {
  offered_.clear();
  for (std::uint32_t i = 0; i < 256; ++i) {
    v4l2_fmtdesc d{};
    d.index = i;
    d.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(VIDIOC_ENUM_FMT, &d) < 0) {
      if (errno == EINVAL) break;  // end of the list
      const int err = errno;
      return fail(is_missing(err) ? SourceCode::kDisconnected : SourceCode::kError,
                  "VIDIOC_ENUM_FMT", err);
    }
    offered_.push_back(d.pixelformat);
  }
  auto offers = [&](std::uint32_t f) {
    return std::find(offered_.begin(), offered_.end(), f) != offered_.end();
  };
  std::uint32_t want = 0;
  switch (opts_.format) {
    case V4l2Format::kAuto:
      if (offers(V4L2_PIX_FMT_Z16))
        want = V4L2_PIX_FMT_Z16;
      else if (offers(V4L2_PIX_FMT_Y16))
        want = V4L2_PIX_FMT_Y16;
      break;
    case V4l2Format::kZ16:
      if (offers(V4L2_PIX_FMT_Z16)) want = V4L2_PIX_FMT_Z16;
      break;
    case V4l2Format::kY16:
      if (offers(V4L2_PIX_FMT_Y16)) want = V4L2_PIX_FMT_Y16;
      break;
    case V4l2Format::kGrey:
      if (offers(V4L2_PIX_FMT_GREY)) want = V4L2_PIX_FMT_GREY;
      break;
  }
  if (want == 0) {
    const std::string asked = opts_.format == V4l2Format::kAuto
                                  ? std::string("a 16-bit depth format (Z16 or Y16)")
                                  : std::string(format_name(opts_.format));
    return fail(
        SourceCode::kError,
        "no usable depth format: wanted " + asked + ", the device offers " + format_list(offered_),
        0);
  }

  v4l2_format fmt{};
  fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(VIDIOC_G_FMT, &fmt) < 0) {
    const int err = errno;
    return fail(is_missing(err) ? SourceCode::kDisconnected : SourceCode::kError, "VIDIOC_G_FMT",
                err);
  }
  fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  fmt.fmt.pix.pixelformat = want;
  if (opts_.width > 0) fmt.fmt.pix.width = static_cast<std::uint32_t>(opts_.width);
  if (opts_.height > 0) fmt.fmt.pix.height = static_cast<std::uint32_t>(opts_.height);
  fmt.fmt.pix.field = V4L2_FIELD_ANY;
  fmt.fmt.pix.bytesperline = 0;
  fmt.fmt.pix.sizeimage = 0;
  if (xioctl(VIDIOC_S_FMT, &fmt) < 0) {
    const int err = errno;
    if (err == EBUSY)
      return fail(SourceCode::kError,
                  "device is busy: cannot set the format (another program is streaming)", 0);
    return fail(is_missing(err) ? SourceCode::kDisconnected : SourceCode::kError,
                "VIDIOC_S_FMT " + fourcc_to_string(want), err);
  }
  const auto& p = fmt.fmt.pix;
  if (p.pixelformat != want)
    return fail(SourceCode::kError,
                "driver replaced format '" + fourcc_to_string(want) + "' by '" +
                    fourcc_to_string(p.pixelformat) + "'",
                0);
  if (p.width == 0 || p.height == 0 || p.width > 16384 || p.height > 16384)
    return fail(SourceCode::kError,
                "driver reports an invalid size " + std::to_string(p.width) + "x" +
                    std::to_string(p.height),
                0);
  const std::uint32_t row = p.bytesperline ? p.bytesperline : 2 * p.width;
  if (row < 2 * p.width)
    return fail(SourceCode::kError,
                "format '" + fourcc_to_string(want) + "' has " + std::to_string(row) +
                    " bytes per row for width " + std::to_string(p.width) + " (not 16-bit samples)",
                0);
  const std::size_t need = static_cast<std::size_t>(row) * (p.height - 1) + 2u * p.width;
  if (p.sizeimage != 0 && p.sizeimage < need)
    return fail(SourceCode::kError,
                "driver reports sizeimage " + std::to_string(p.sizeimage) + " < " +
                    std::to_string(need) + " bytes needed",
                0);
  fourcc_ = want;
  bytesperline_ = row;
  frame_bytes_ = need;

  info_ = SourceInfo{};
  info_.width = static_cast<int>(p.width);
  info_.height = static_cast<int>(p.height);
  info_.unit_mm = opts_.unit_mm;
  info_.format = fourcc_to_string(want);
  info_.has_intrinsics = opts_.has_intrinsics;
  info_.K = opts_.has_intrinsics ? opts_.K : default_intrinsics(info_.width, info_.height);
  info_.K.width = info_.width;
  info_.K.height = info_.height;

  // Frame rate: tolerate drivers without S_PARM / TIMEPERFRAME.
  fps_set_ = false;
  v4l2_streamparm parm{};
  parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (opts_.fps > 0.0) {
    parm.parm.capture.timeperframe.numerator = 1000;
    parm.parm.capture.timeperframe.denominator =
        static_cast<std::uint32_t>(std::lround(opts_.fps * 1000.0));
    if (xioctl(VIDIOC_S_PARM, &parm) == 0 && (parm.parm.capture.capability & V4L2_CAP_TIMEPERFRAME))
      fps_set_ = true;
  } else if (xioctl(VIDIOC_G_PARM, &parm) != 0) {
    parm = v4l2_streamparm{};
  }
  const auto& tpf = parm.parm.capture.timeperframe;
  if ((fps_set_ || opts_.fps <= 0.0) && tpf.numerator != 0 && tpf.denominator != 0)
    info_.fps = static_cast<double>(tpf.denominator) / tpf.numerator;
  else
    info_.fps = 0.0;
  return SourceStatus::Ok();
}

SourceStatus V4l2Source::setup_buffers() {
  v4l2_requestbuffers req{};
  req.count = static_cast<std::uint32_t>(opts_.buffers);
  req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  req.memory = V4L2_MEMORY_MMAP;
  if (xioctl(VIDIOC_REQBUFS, &req) < 0) {
    const int err = errno;
    if (err == EBUSY)
      return fail(SourceCode::kError, "device is busy: buffers are in use by another program", 0);
    if (err == EINVAL)
      return fail(SourceCode::kError, "device does not support mmap streaming (VIDIOC_REQBUFS)", 0);
    return fail(is_missing(err) ? SourceCode::kDisconnected : SourceCode::kError, "VIDIOC_REQBUFS",
                err);
  }
  if (req.count < 2 || req.count > 64)
    return fail(SourceCode::kError,
                "driver granted " + std::to_string(req.count) + " buffers (need at least 2)", 0);
  buffers_.assign(req.count, Buffer{});
  for (std::uint32_t i = 0; i < req.count; ++i) {
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = i;
    if (xioctl(VIDIOC_QUERYBUF, &b) < 0) {
      const int err = errno;
      return fail(is_missing(err) ? SourceCode::kDisconnected : SourceCode::kError,
                  "VIDIOC_QUERYBUF " + std::to_string(i), err);
    }
    if (b.length < frame_bytes_)
      return fail(SourceCode::kError,
                  "buffer " + std::to_string(i) + " has " + std::to_string(b.length) +
                      " bytes, a frame needs " + std::to_string(frame_bytes_),
                  0);
    void* a = sys_.mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_,
                        static_cast<off_t>(b.m.offset));
    if (a == MAP_FAILED) {
      const int err = errno;
      return fail(SourceCode::kError, "mmap of buffer " + std::to_string(i) + " failed", err);
    }
    buffers_[i] = Buffer{a, b.length};
  }
  return SourceStatus::Ok();
}

SourceStatus V4l2Source::queue(std::uint32_t index) {
  v4l2_buffer b{};
  b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  b.memory = V4L2_MEMORY_MMAP;
  b.index = index;
  if (xioctl(VIDIOC_QBUF, &b) < 0) {
    const int err = errno;
    return fail(is_missing(err) ? SourceCode::kDisconnected : SourceCode::kError,
                "VIDIOC_QBUF " + std::to_string(index), err);
  }
  return SourceStatus::Ok();
}

SourceStatus V4l2Source::start() {
  if (fd_ < 0) return fail(SourceCode::kError, "start() before a successful open()", 0);
  if (streaming_) return SourceStatus::Ok();
  for (std::uint32_t i = 0; i < buffers_.size(); ++i) {
    SourceStatus s = queue(i);
    if (!s.ok()) return s;
  }
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(VIDIOC_STREAMON, &type) < 0) {
    const int err = errno;
    return fail(is_missing(err) ? SourceCode::kDisconnected : SourceCode::kError, "VIDIOC_STREAMON",
                err);
  }
  streaming_ = true;
  have_last_seq_ = false;
  pending_ = SourceStatus::Ok();
  return SourceStatus::Ok();
}

SourceStatus V4l2Source::disconnected(const std::string& what, int err) {
  if (!disconnected_) ++stats_.disconnects;
  disconnected_ = true;
  was_disconnected_ = true;
  return fail(SourceCode::kDisconnected, what + " (device unplugged?)", err);
}

SourceStatus V4l2Source::next(RawDepthFrame& frame, int timeout_ms) {
  if (disconnected_)
    return fail(SourceCode::kDisconnected, "device is disconnected; call reopen()", 0);
  if (!streaming_) return fail(SourceCode::kError, "next() while not streaming (call start())", 0);
  if (!pending_.ok()) {
    SourceStatus s = std::move(pending_);
    pending_ = SourceStatus::Ok();
    if (s.code == SourceCode::kError) ++stats_.errors;
    return s;
  }
  const auto deadline = Clock::now() + std::chrono::milliseconds(std::max(timeout_ms, 0));
  for (;;) {
    int wait = -1;
    if (timeout_ms >= 0) {
      // Round up so that a wait shorter than 1 ms does not become a busy poll(0).
      const auto left_us =
          std::chrono::duration_cast<std::chrono::microseconds>(deadline - Clock::now()).count();
      wait = static_cast<int>(std::max<long long>((left_us + 999) / 1000, 0));
    }
    pollfd pfd{fd_, POLLIN, 0};
    const int r = sys_.poll(&pfd, 1, wait);
    if (r < 0) {
      if (errno == EINTR) {
        ++stats_.retries;
        continue;
      }
      const int err = errno;
      ++stats_.errors;
      return fail(SourceCode::kError, "poll", err);
    }
    if (r == 0) {
      ++stats_.timeouts;
      return fail(SourceCode::kTimeout,
                  "no frame within " + std::to_string(timeout_ms) + " ms (stalled stream)", 0);
    }
    if (pfd.revents & (POLLERR | POLLHUP | POLLNVAL))
      return disconnected("poll reported an error", 0);

    // Drain everything that is ready; keep the newest, give the older ones back.
    v4l2_buffer latest{};
    bool have = false;
    std::uint64_t drained = 0;
    for (;;) {
      v4l2_buffer b{};
      b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      b.memory = V4L2_MEMORY_MMAP;
      if (xioctl(VIDIOC_DQBUF, &b) < 0) {
        const int err = errno;
        if (err == EAGAIN) break;
        if (is_missing(err)) return disconnected("VIDIOC_DQBUF", err);
        if (have) (void)queue(latest.index);
        ++stats_.errors;
        return fail(SourceCode::kError, "VIDIOC_DQBUF", err);
      }
      if (b.index >= buffers_.size()) {
        ++stats_.errors;
        return fail(SourceCode::kError,
                    "VIDIOC_DQBUF returned buffer index " + std::to_string(b.index) + " (have " +
                        std::to_string(buffers_.size()) + ")",
                    0);
      }
      const bool bad =
          (b.flags & V4L2_BUF_FLAG_ERROR) || (b.bytesused != 0 && b.bytesused < frame_bytes_);
      if (bad) {  // corrupt or short frame: give it back, count it as dropped
        ++stats_.drops;
        SourceStatus s = queue(b.index);
        if (s.code == SourceCode::kDisconnected) return disconnected("VIDIOC_QBUF", ENODEV);
        continue;
      }
      if (have) {
        ++drained;
        SourceStatus s = queue(latest.index);
        if (s.code == SourceCode::kDisconnected) return disconnected("VIDIOC_QBUF", ENODEV);
        if (!s.ok()) {
          ++stats_.errors;
          return s;
        }
      }
      latest = b;
      have = true;
    }
    if (!have) {
      // Woken without a usable frame (spurious wake-up or only corrupt frames): keep waiting.
      if (timeout_ms >= 0 && Clock::now() >= deadline) {
        ++stats_.timeouts;
        return fail(SourceCode::kTimeout,
                    "no frame within " + std::to_string(timeout_ms) + " ms (stalled stream)", 0);
      }
      continue;
    }

    // Copy out (rows may be padded), then give the buffer back.
    const int w = info_.width;
    const int h = info_.height;
    frame.shape(w, h);
    const auto* src = static_cast<const unsigned char*>(buffers_[latest.index].addr);
    std::uint16_t* dst = frame.storage.data();
    for (int y = 0; y < h; ++y)
      std::memcpy(dst + static_cast<std::size_t>(y) * w,
                  src + static_cast<std::size_t>(y) * bytesperline_,
                  2u * static_cast<std::size_t>(w));
    if constexpr (std::endian::native == std::endian::big) {
      for (std::size_t i = 0; i < frame.pixels(); ++i) dst[i] = __builtin_bswap16(dst[i]);
    }
    frame.unit_mm = info_.unit_mm;
    frame.sequence = latest.sequence;
    frame.timestamp_us = static_cast<std::int64_t>(latest.timestamp.tv_sec) * 1000000 +
                         static_cast<std::int64_t>(latest.timestamp.tv_usec);
    std::uint64_t gap = 0;
    if (have_last_seq_ && latest.sequence > last_seq_) gap = latest.sequence - last_seq_ - 1;
    stats_.drops += std::max(gap, drained);
    have_last_seq_ = true;
    last_seq_ = latest.sequence;
    ++stats_.frames;

    SourceStatus s = queue(latest.index);
    if (s.code == SourceCode::kError) pending_ = std::move(s);  // reported by the next call
    // A disconnect here shows up at the next poll.
    return SourceStatus::Ok();
  }
}

void V4l2Source::stop() {
  if (streaming_ && fd_ >= 0) {
    int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    (void)xioctl(VIDIOC_STREAMOFF, &type);
  }
  streaming_ = false;
}

void V4l2Source::close() {
  stop();
  for (Buffer& b : buffers_)
    if (b.addr) (void)sys_.munmap(b.addr, b.length);
  if (fd_ >= 0) {
    if (!buffers_.empty() && !disconnected_) {
      v4l2_requestbuffers req{};
      req.count = 0;
      req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      req.memory = V4L2_MEMORY_MMAP;
      (void)xioctl(VIDIOC_REQBUFS, &req);
    }
    (void)sys_.close(fd_);
  }
  buffers_.clear();
  fd_ = -1;
}

SourceStatus V4l2Source::reopen() {
  close();
  SourceStatus s = open();
  if (s.ok()) s = start();
  if (!s.ok()) {
    if (s.code != SourceCode::kDisconnected) return s;
    was_disconnected_ = true;
    return s;
  }
  if (was_disconnected_) ++stats_.reconnects;
  was_disconnected_ = false;
  disconnected_ = false;
  return s;
}

std::string V4l2Source::description() const {
  std::string s = "v4l2 " + opts_.device;
  if (!card_.empty()) s += " '" + card_ + "'";
  if (fourcc_ != 0) {
    char buf[160];
    std::snprintf(buf, sizeof buf, " %s %dx%d", fourcc_to_string(fourcc_).c_str(), info_.width,
                  info_.height);
    s += buf;
    if (info_.fps > 0.0) {
      std::snprintf(buf, sizeof buf, " @%.4g fps", info_.fps);
      s += buf;
    }
    std::snprintf(buf, sizeof buf, ", unit %.6g mm", static_cast<double>(info_.unit_mm));
    s += buf;
  }
  return s;
}

}  // namespace palmtree::platform
