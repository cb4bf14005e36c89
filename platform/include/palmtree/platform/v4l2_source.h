// V4L2 depth capture (UVC depth cameras such as RealSense D4xx deliver Z16 through uvcvideo).
//
// Every system call goes through the V4l2Syscalls seam, so the whole source runs against an
// in-process fake device in the unit tests (tests/v4l2/). The real seam calls libc.
//
// Format choice: Z16 first, then Y16 (16-bit grey, scaled by `unit_mm`), GREY only when asked
// for with format=grey and the driver reports 2 bytes per pixel; otherwise open() fails listing
// the fourccs the device offers. Streaming uses `buffers` (4) mmap buffers; next() always hands
// out the newest ready frame (older ready ones are re-queued and counted as drops) and copies it
// into the caller's frame, so the frame never aliases driver memory.
#pragma once

#include <palmtree/platform/source.h>
#include <poll.h>
#include <sys/types.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace palmtree::platform {

// The system calls the V4L2 source makes. Each returns what libc returns and reports failures
// through errno, exactly like the libc function of the same name.
class V4l2Syscalls {
 public:
  virtual ~V4l2Syscalls() = default;
  virtual int open(const char* path, int flags) = 0;
  virtual int close(int fd) = 0;
  virtual int ioctl(int fd, unsigned long request, void* arg) = 0;
  virtual void* mmap(void* addr, std::size_t length, int prot, int flags, int fd, off_t offset) = 0;
  virtual int munmap(void* addr, std::size_t length) = 0;
  virtual int poll(struct pollfd* fds, nfds_t nfds, int timeout_ms) = 0;
};

// The libc implementation (a process-wide instance).
V4l2Syscalls& real_v4l2_syscalls();

enum class V4l2Format { kAuto, kZ16, kY16, kGrey };

struct V4l2Options {
  std::string device = "/dev/video0";
  V4l2Format format = V4l2Format::kAuto;
  float unit_mm = 1.0f;  // millimetres per sample (device specific; D4xx default 1 mm)
  int width = 0;         // 0 = keep the device's current size
  int height = 0;
  double fps = 0.0;  // 0 = keep the device's rate; unsupported S_PARM is tolerated
  int buffers = 4;   // mmap buffers requested
  bool has_intrinsics = false;
  Intrinsics K{};  // fx fy cx cy (width/height are set from the negotiated format)
};

// From a parsed "v4l2:" spec (see source.h); throws SourceError on bad values.
V4l2Options v4l2_options_from_spec(const SourceSpec& spec);

class V4l2Source final : public DepthSource {
 public:
  explicit V4l2Source(V4l2Options opts, V4l2Syscalls& sys = real_v4l2_syscalls());
  ~V4l2Source() override;

  SourceStatus open() override;
  SourceStatus start() override;
  SourceStatus next(RawDepthFrame& frame, int timeout_ms) override;
  void stop() override;
  void close() override;
  SourceStatus reopen() override;

  SourceInfo info() const override { return info_; }
  SourceStats stats() const override { return stats_; }
  std::string description() const override;

  // Fourccs the device listed in the last open() (for messages and tests).
  const std::vector<std::uint32_t>& offered_formats() const { return offered_; }
  // Whether the last open() could set the frame rate (false: S_PARM unsupported, tolerated).
  bool frame_rate_set() const { return fps_set_; }
  bool is_open() const { return fd_ >= 0; }
  bool is_streaming() const { return streaming_; }

 private:
  struct Buffer {
    void* addr = nullptr;
    std::size_t length = 0;
  };
  int xioctl(unsigned long request, void* arg);  // retries EINTR
  SourceStatus fail(SourceCode code, const std::string& what, int err);
  SourceStatus negotiate_format();
  SourceStatus setup_buffers();
  SourceStatus queue(std::uint32_t index);
  SourceStatus disconnected(const std::string& what, int err);

  V4l2Options opts_;
  V4l2Syscalls& sys_;
  int fd_ = -1;
  bool streaming_ = false;
  bool disconnected_ = false;      // the current stream hit a disconnect
  bool was_disconnected_ = false;  // a disconnect happened and no reopen() succeeded since
  bool fps_set_ = false;
  std::uint32_t fourcc_ = 0;
  std::uint32_t bytesperline_ = 0;
  std::size_t frame_bytes_ = 0;  // bytes of one frame in a buffer (rows may be padded)
  std::string card_;
  SourceStatus pending_;  // an error found after a frame was handed out, reported next
  std::vector<Buffer> buffers_;
  std::vector<std::uint32_t> offered_;
  SourceInfo info_;
  SourceStats stats_;
  bool have_last_seq_ = false;
  std::uint32_t last_seq_ = 0;
};

}  // namespace palmtree::platform
