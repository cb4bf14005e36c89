// A fake V4L2 capture device implemented in memory, shared by the in-process fake seam of the
// unit tests and the LD_PRELOAD library (fake_v4l2_preload.cpp). It knows nothing of palmtree.
//
// It answers QUERYCAP, ENUM_FMT, G/S/TRY_FMT, G/S_PARM, REQBUFS, QUERYBUF, QBUF/DQBUF and
// STREAMON/OFF like a non-blocking uvcvideo node, streams deterministic Z16 frames (the sequence
// number is embedded in the first two samples, see sample()), and can be told to offer other
// formats, fail chosen calls with chosen errno values, stall, unplug after k frames and come back
// after a number of failed open() attempts, or return EINTR.
#pragma once

#include <linux/videodev2.h>

#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <string>
#include <utility>
#include <vector>

namespace fakev4l2 {

struct Failure {
  int err = 0;    // errno to return
  int count = 1;  // how many calls fail (-1: all)
  int skip = 0;   // let this many calls succeed first
};

struct Config {
  std::string path = "/dev/video0";
  std::vector<std::uint32_t> formats = {V4L2_PIX_FMT_Z16};
  std::vector<std::pair<std::uint32_t, std::uint32_t>> sizes = {{320, 240}, {640, 480}};
  std::uint32_t caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
  bool parm_supported = true;
  bool grey_is_16bit = false;     // GREY reports 2 bytes per pixel
  std::uint32_t row_padding = 0;  // extra bytes per row (bytesperline > 2 * width)
  std::uint32_t max_buffers = 8;
  std::uint64_t frames = 0;     // stop producing after this many frames (0 = unlimited)
  std::int64_t unplug_at = -1;  // after this many frames the device disappears
  int replug_after = -1;        // after an unplug: failing open() calls before it is back
  std::int64_t stall_at = -1;   // after this many frames, stall_polls polls time out
  int stall_polls = 1;
  int burst = 1;                    // frames made ready per poll
  std::int64_t error_flag_at = -1;  // this frame comes with V4L2_BUF_FLAG_ERROR
  int open_errno = 0;               // open() fails with this errno (0: works)
  int poll_eintr = 0;               // this many polls return EINTR first
  std::map<unsigned long, Failure> ioctl_fail;
  // Preload only: pace frames at this rate (0 = as fast as polled) and really wait (capped at
  // 2 s) when a poll times out.
  double pace_fps = 0.0;
  bool sleep_on_timeout = false;
};

// Deterministic frame content: sample (0,0) = sequence & 0xFFFF, (1,0) = sequence >> 16, the
// rest a background ramp with a near blob that moves with the sequence number.
std::uint16_t sample(std::uint32_t seq, std::uint32_t x, std::uint32_t y, std::uint32_t w,
                     std::uint32_t h);
// Timestamp (us) of frame `seq`.
inline std::int64_t frame_timestamp_us(std::uint32_t seq) { return 1000000 + 33333LL * seq; }

class Device {
 public:
  explicit Device(Config c);

  // Memory for the buffers: called at REQBUFS with the total size (page-aligned slots); returns
  // the writable base, or nullptr on failure. release() is called when the buffers go away.
  std::function<unsigned char*(std::size_t)> allocate;
  std::function<void()> release;

  // Each returns 0 / a count on success or -errno.
  int open();
  void close();
  int ioctl(unsigned long request, void* arg);
  // Returns the number of ready fds (0 or 1) with revents set, or -errno.
  int poll(short events, short* revents, int timeout_ms);

  std::size_t slot_bytes() const { return slot_; }
  bool is_open() const { return open_; }
  bool unplugged() const { return unplugged_; }
  std::uint64_t produced() const { return produced_; }
  std::uint32_t width() const { return width_; }
  std::uint32_t height() const { return height_; }
  std::uint32_t pixelformat() const { return pixfmt_; }
  double fps() const { return fps_; }
  int calls(unsigned long request) const;
  Config& config() { return cfg_; }

 private:
  struct Buf {
    bool queued = false;
    bool done = false;
    std::uint32_t seq = 0;
    std::uint32_t flags = 0;
  };
  std::uint32_t bytes_per_pixel(std::uint32_t f) const;
  void fill_format(v4l2_format* f) const;
  void free_buffers();
  void produce_one();

  Config cfg_;
  bool open_ = false;
  bool unplugged_ = false;
  int replug_left_ = -1;
  bool streaming_ = false;
  std::uint32_t width_ = 0, height_ = 0, pixfmt_ = 0;
  double fps_ = 30.0;
  std::vector<Buf> bufs_;
  std::deque<std::uint32_t> queued_, done_;
  std::size_t slot_ = 0;
  unsigned char* mem_ = nullptr;
  std::uint64_t produced_ = 0;  // frames produced by this device instance (since plug-in)
  std::uint32_t seq_ = 0;
  int stall_left_ = 0;
  int eintr_left_ = 0;
  std::map<unsigned long, int> calls_;
  double next_frame_s_ = 0.0;
};

// Parses "Z16,Y16,YUYV" (also "GREY", "MJPG") into fourccs; unknown names are skipped.
std::vector<std::uint32_t> parse_formats(const std::string& list);

}  // namespace fakev4l2
