// LD_PRELOAD library that fakes a V4L2 depth camera at /dev/video0 (or $FAKE_V4L2_DEVICE) for
// end-to-end tests on machines without /dev/video* or kernel modules.
//
// It intercepts open/open64/openat/openat64/__open_2/__open64_2 for the device path, and
// ioctl, poll and close on the descriptor it hands out. That descriptor is a memfd holding the
// capture buffers at page-aligned offsets, so the program's real mmap() works unchanged.
// Everything else passes through to libc. The device logic is fakev4l2::Device.
//
// Environment (all optional):
//   FAKE_V4L2_DEVICE=/dev/video0   path to fake
//   FAKE_V4L2_FORMAT=Z16,Y16       formats offered (Z16, Y16, GREY, YUYV, MJPG)
//   FAKE_V4L2_SIZE=320x240         the default size (640x480 is offered too)
//   FAKE_V4L2_FPS=60               frame pacing (0 = as fast as polled)
//   FAKE_V4L2_FRAMES=N             stop producing after N frames (then polls time out)
//   FAKE_V4L2_UNPLUG_AT=K          unplug after K frames (POLLERR, ENODEV, open -> ENOENT)
//   FAKE_V4L2_REPLUG_AFTER=M       after the unplug, M open() attempts fail, then it is back
//   FAKE_V4L2_STALL_AT=K           after K frames, FAKE_V4L2_STALL_POLLS (1) polls time out
//   FAKE_V4L2_BURST=B              frames made ready per poll
//   FAKE_V4L2_OPEN_ERRNO=EBUSY     open() fails (EBUSY, EACCES, ENOENT or a number)
//   FAKE_V4L2_NO_PARM=1            S_PARM/G_PARM unsupported
//   FAKE_V4L2_LOG=1                trace calls on stderr
#include <dlfcn.h>
#include <fcntl.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdarg>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <string>

#include "fake_v4l2_device.h"

namespace {

using open_fn = int (*)(const char*, int, ...);
using openat_fn = int (*)(int, const char*, int, ...);
using close_fn = int (*)(int);
using ioctl_fn = int (*)(int, unsigned long, ...);
using poll_fn = int (*)(struct pollfd*, nfds_t, int);

template <class F>
F real(const char* name) {
  return reinterpret_cast<F>(dlsym(RTLD_NEXT, name));
}

// The descriptor handed out (-1: none); checked without taking the lock or creating the state.
std::atomic<int> g_fd{-1};

std::mutex& mu() {
  static std::mutex m;
  return m;
}

const char* env(const char* n) { return std::getenv(n); }
long env_long(const char* n, long fallback) {
  const char* v = env(n);
  if (!v || !*v) return fallback;
  return std::strtol(v, nullptr, 10);
}
bool logging() { return env_long("FAKE_V4L2_LOG", 0) != 0; }

int errno_from(const char* v) {
  if (!v || !*v) return 0;
  const std::string s = v;
  if (s == "EBUSY") return EBUSY;
  if (s == "EACCES") return EACCES;
  if (s == "EPERM") return EPERM;
  if (s == "ENOENT") return ENOENT;
  if (s == "ENODEV") return ENODEV;
  return static_cast<int>(std::strtol(v, nullptr, 10));
}

std::string device_path() {
  const char* p = env("FAKE_V4L2_DEVICE");
  return p && *p ? p : "/dev/video0";
}

struct State {
  fakev4l2::Device dev;
  int fd = -1;  // the memfd handed out as the device descriptor
  unsigned char* map = nullptr;
  std::size_t map_len = 0;
  explicit State(fakev4l2::Config c) : dev(std::move(c)) {}
};

State& state() {
  static State* s = [] {
    fakev4l2::Config c;
    c.path = device_path();
    if (const char* f = env("FAKE_V4L2_FORMAT")) c.formats = fakev4l2::parse_formats(f);
    if (const char* sz = env("FAKE_V4L2_SIZE")) {
      unsigned w = 0, h = 0;
      if (std::sscanf(sz, "%ux%u", &w, &h) == 2 && w > 0 && h > 0) {
        c.sizes.insert(c.sizes.begin(), {w, h});
      }
    }
    c.pace_fps = static_cast<double>(env_long("FAKE_V4L2_FPS", 60));
    c.frames = static_cast<std::uint64_t>(env_long("FAKE_V4L2_FRAMES", 0));
    c.unplug_at = env_long("FAKE_V4L2_UNPLUG_AT", -1);
    c.replug_after = static_cast<int>(env_long("FAKE_V4L2_REPLUG_AFTER", -1));
    c.stall_at = env_long("FAKE_V4L2_STALL_AT", -1);
    c.stall_polls = static_cast<int>(env_long("FAKE_V4L2_STALL_POLLS", 1));
    c.burst = static_cast<int>(env_long("FAKE_V4L2_BURST", 1));
    c.open_errno = errno_from(env("FAKE_V4L2_OPEN_ERRNO"));
    c.parm_supported = env_long("FAKE_V4L2_NO_PARM", 0) == 0;
    c.sleep_on_timeout = true;
    auto* st = new State(std::move(c));
    st->dev.allocate = [st](std::size_t n) -> unsigned char* {
      if (st->map) munmap(st->map, st->map_len);
      st->map = nullptr;
      if (ftruncate(st->fd, static_cast<off_t>(n)) != 0) return nullptr;
      void* p = mmap(nullptr, n, PROT_READ | PROT_WRITE, MAP_SHARED, st->fd, 0);
      if (p == MAP_FAILED) return nullptr;
      st->map = static_cast<unsigned char*>(p);
      st->map_len = n;
      return st->map;
    };
    st->dev.release = [st]() {
      if (st->map) munmap(st->map, st->map_len);
      st->map = nullptr;
      st->map_len = 0;
    };
    return st;
  }();
  return *s;
}

bool is_device(const char* path) { return path && device_path() == path; }

int fake_open(const char* path) {
  std::lock_guard<std::mutex> lock(mu());
  State& s = state();
  const int r = s.dev.open();
  if (logging()) std::fprintf(stderr, "fake_v4l2: open(%s) -> %d\n", path, r);
  if (r < 0) {
    errno = -r;
    return -1;
  }
  const int fd = memfd_create("fake_v4l2", MFD_CLOEXEC);
  if (fd < 0) {
    s.dev.close();
    return -1;
  }
  s.fd = fd;
  g_fd.store(fd);
  return fd;
}

bool is_fake_fd(int fd) { return fd >= 0 && fd == g_fd.load(); }

}  // namespace

extern "C" {

int open(const char* path, int flags, ...) {
  mode_t mode = 0;
  if (flags & (O_CREAT | O_TMPFILE)) {
    va_list ap;
    va_start(ap, flags);
    mode = va_arg(ap, mode_t);
    va_end(ap);
  }
  if (is_device(path)) return fake_open(path);
  static open_fn f = real<open_fn>("open");
  return f(path, flags, mode);
}

int open64(const char* path, int flags, ...) {
  mode_t mode = 0;
  if (flags & (O_CREAT | O_TMPFILE)) {
    va_list ap;
    va_start(ap, flags);
    mode = va_arg(ap, mode_t);
    va_end(ap);
  }
  if (is_device(path)) return fake_open(path);
  static open_fn f = real<open_fn>("open64");
  return f(path, flags, mode);
}

int openat(int dirfd, const char* path, int flags, ...) {
  mode_t mode = 0;
  if (flags & (O_CREAT | O_TMPFILE)) {
    va_list ap;
    va_start(ap, flags);
    mode = va_arg(ap, mode_t);
    va_end(ap);
  }
  if (is_device(path)) return fake_open(path);
  static openat_fn f = real<openat_fn>("openat");
  return f(dirfd, path, flags, mode);
}

int openat64(int dirfd, const char* path, int flags, ...) {
  mode_t mode = 0;
  if (flags & (O_CREAT | O_TMPFILE)) {
    va_list ap;
    va_start(ap, flags);
    mode = va_arg(ap, mode_t);
    va_end(ap);
  }
  if (is_device(path)) return fake_open(path);
  static openat_fn f = real<openat_fn>("openat64");
  return f(dirfd, path, flags, mode);
}

int __open_2(const char* path, int flags) {
  if (is_device(path)) return fake_open(path);
  static open_fn f = real<open_fn>("open");
  return f(path, flags);
}

int __open64_2(const char* path, int flags) {
  if (is_device(path)) return fake_open(path);
  static open_fn f = real<open_fn>("open64");
  return f(path, flags);
}

int close(int fd) {
  static close_fn f = real<close_fn>("close");
  if (is_fake_fd(fd)) {
    std::lock_guard<std::mutex> lock(mu());
    State& st = state();
    st.dev.close();
    st.fd = -1;
    g_fd.store(-1);
    if (logging()) std::fprintf(stderr, "fake_v4l2: close(%d)\n", fd);
  }
  return f(fd);
}

int ioctl(int fd, unsigned long request, ...) noexcept {
  va_list ap;
  va_start(ap, request);
  void* arg = va_arg(ap, void*);
  va_end(ap);
  if (is_fake_fd(fd)) {
    std::lock_guard<std::mutex> lock(mu());
    const int r = state().dev.ioctl(request, arg);
    if (logging()) std::fprintf(stderr, "fake_v4l2: ioctl(%d, 0x%lx) -> %d\n", fd, request, r);
    if (r < 0) {
      errno = -r;
      return -1;
    }
    return r;
  }
  static ioctl_fn f = real<ioctl_fn>("ioctl");
  return f(fd, request, arg);
}

// glibc declares poll's array write-only; here it is read (as the kernel does).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
int poll(struct pollfd* fds, nfds_t nfds, int timeout) {
  if (nfds == 1 && fds && is_fake_fd(fds[0].fd)) {
    short revents = 0;
    int r = 0;
    {
      std::lock_guard<std::mutex> lock(mu());
      r = state().dev.poll(fds[0].events, &revents, timeout);
    }
    if (logging())
      std::fprintf(stderr, "fake_v4l2: poll(%d, %d ms) -> %d\n", fds[0].fd, timeout, r);
    if (r < 0) {
      errno = -r;
      return -1;
    }
    fds[0].revents = revents;
    return r;
  }
  static poll_fn f = real<poll_fn>("poll");
  return f(fds, nfds, timeout);
}
#pragma GCC diagnostic pop

}  // extern "C"
