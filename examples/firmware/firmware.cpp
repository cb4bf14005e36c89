// palmtree_firmware: a firmware-like capture loop. The runtime and the model (a generated
// constant array, palmtree-codegen --cpp) are linked statically; frames come straight from a
// V4L2 depth camera (Z16, mmap, 4 buffers) with no platform library in between; all memory is
// sized before streaming starts, and the loop checks that it never touches the heap.
//
//   palmtree_firmware [DEVICE=/dev/video0] [FRAMES=0 (until Ctrl-C)] [UNIT_MM=1]
//
// Prints one line per frame (sequence, found, confidence, total microseconds, wrist and index
// tip in mm) and at the end the memory figures: heap bytes taken at init, heap calls after
// start (must be 0; exit code 4 otherwise), the model image size and the peak resident set.
#include <fcntl.h>
#include <linux/videodev2.h>
#include <malloc.h>
#include <palmtree/model.h>
#include <palmtree/pipeline.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <sys/resource.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <new>

#include "default_model.h"

// ---- heap accounting: every C++ allocation goes through these ------------------------------
namespace {
std::atomic<bool> g_started{false};
std::atomic<unsigned long> g_init_bytes{0}, g_init_calls{0}, g_after_calls{0};

void* counted_alloc(std::size_t n, std::size_t align) {
  if (g_started.load(std::memory_order_relaxed))
    g_after_calls.fetch_add(1, std::memory_order_relaxed);
  else {
    g_init_bytes.fetch_add(n, std::memory_order_relaxed);
    g_init_calls.fetch_add(1, std::memory_order_relaxed);
  }
  void* p = nullptr;
  if (align <= alignof(std::max_align_t)) {
    p = std::malloc(n ? n : 1);
  } else if (posix_memalign(&p, align, n ? n : 1) != 0) {
    p = nullptr;
  }
  if (!p) std::abort();  // the firmware has no recovery path for a failed init
  return p;
}
}  // namespace

void* operator new(std::size_t n) { return counted_alloc(n, 0); }
void* operator new[](std::size_t n) { return counted_alloc(n, 0); }
void* operator new(std::size_t n, std::align_val_t a) {
  return counted_alloc(n, static_cast<std::size_t>(a));
}
void* operator new[](std::size_t n, std::align_val_t a) {
  return counted_alloc(n, static_cast<std::size_t>(a));
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

namespace {

volatile std::sig_atomic_t g_stop = 0;
void on_signal(int) { g_stop = 1; }

int xioctl(int fd, unsigned long req, void* arg) {
  int r;
  do {
    r = ioctl(fd, req, arg);
  } while (r < 0 && errno == EINTR);
  return r;
}

[[noreturn]] void die(const char* what) {
  std::fprintf(stderr, "palmtree_firmware: %s: %s\n", what, std::strerror(errno));
  std::exit(1);
}

constexpr int kBuffers = 4;
struct MappedBuffer {
  void* addr = nullptr;
  std::size_t length = 0;
};

// Everything the loop touches, in static storage.
palmtree::Model g_model;
palmtree::PosePipeline g_pipe;
MappedBuffer g_bufs[kBuffers];

}  // namespace

int main(int argc, char** argv) {
  const char* device = argc > 1 ? argv[1] : "/dev/video0";
  const long max_frames = argc > 2 ? std::strtol(argv[2], nullptr, 10) : 0;
  const float unit_mm = argc > 3 ? std::strtof(argv[3], nullptr) : 1.0f;
  if (!(unit_mm > 0.0f)) {
    std::fprintf(stderr, "palmtree_firmware: UNIT_MM must be > 0\n");
    return 2;
  }

  // 1. The model: verified in place, nothing copied.
  if (!g_model.load(palmtree::generated::default_model, palmtree::generated::default_model_size)) {
    std::fprintf(stderr, "palmtree_firmware: model: %s\n", g_model.error());
    return 1;
  }

  // 2. The camera: Z16 at its current size, 4 mmap buffers.
  const int fd = open(device, O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) die(device);
  v4l2_capability cap{};
  if (xioctl(fd, VIDIOC_QUERYCAP, &cap) < 0) die("VIDIOC_QUERYCAP");
  v4l2_format fmt{};
  fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(fd, VIDIOC_G_FMT, &fmt) < 0) die("VIDIOC_G_FMT");
  fmt.fmt.pix.pixelformat = V4L2_PIX_FMT_Z16;
  if (xioctl(fd, VIDIOC_S_FMT, &fmt) < 0) die("VIDIOC_S_FMT");
  if (fmt.fmt.pix.pixelformat != V4L2_PIX_FMT_Z16) {
    std::fprintf(stderr, "palmtree_firmware: %s does not deliver Z16\n", device);
    return 1;
  }
  const int w = static_cast<int>(fmt.fmt.pix.width), h = static_cast<int>(fmt.fmt.pix.height);
  const std::size_t stride = fmt.fmt.pix.bytesperline ? fmt.fmt.pix.bytesperline : 2u * w;
  v4l2_requestbuffers req{};
  req.count = kBuffers;
  req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  req.memory = V4L2_MEMORY_MMAP;
  if (xioctl(fd, VIDIOC_REQBUFS, &req) < 0 || req.count < 2) die("VIDIOC_REQBUFS");
  const unsigned nbuf = req.count < kBuffers ? req.count : kBuffers;
  for (unsigned i = 0; i < nbuf; ++i) {
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = i;
    if (xioctl(fd, VIDIOC_QUERYBUF, &b) < 0) die("VIDIOC_QUERYBUF");
    g_bufs[i].length = b.length;
    g_bufs[i].addr = mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd, b.m.offset);
    if (g_bufs[i].addr == MAP_FAILED) die("mmap");
    if (xioctl(fd, VIDIOC_QBUF, &b) < 0) die("VIDIOC_QBUF");
  }

  // 3. The pipeline and the depth buffer, sized for this frame size.
  const palmtree::Intrinsics K = g_model.default_intrinsics().scaled_to(w, h);
  if (!g_pipe.init(g_model.view(), w, h)) {
    std::fprintf(stderr, "palmtree_firmware: the pipeline cannot be initialised\n");
    return 1;
  }
  float* depth = new float[static_cast<std::size_t>(w) * h];
  struct sigaction sa {};
  sa.sa_handler = on_signal;
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
  std::printf("palmtree_firmware: %s %dx%d Z16, model %zu bytes\n", device, w, h,
              palmtree::generated::default_model_size);
  std::fflush(stdout);  // stdio's buffer is allocated here, before the start

  // 4. Streaming: from here on the firmware's own code (conversion, estimation, output) must not
  // allocate. The checks cover those sections only: the V4L2 calls are the kernel's business
  // (the tests' fake camera, a user-space library standing in for the driver, does allocate).
  long heap_delta = 0;
  v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(fd, VIDIOC_STREAMON, &type) < 0) die("VIDIOC_STREAMON");
  long frames = 0, drops = 0;
  int rc = 0;
  while (!g_stop && (max_frames == 0 || frames < max_frames)) {
    pollfd p{fd, POLLIN, 0};
    const int n = poll(&p, 1, 2000);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 || (p.revents & (POLLERR | POLLHUP))) {
      std::fprintf(stderr, "palmtree_firmware: the camera went away\n");
      rc = 3;
      break;
    }
    if (n == 0) {
      std::fprintf(stderr, "palmtree_firmware: no frame for 2 s\n");
      continue;
    }
    // Newest ready frame; older ones go straight back.
    v4l2_buffer b{}, newest{};
    bool have = false;
    for (;;) {
      b = v4l2_buffer{};
      b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      b.memory = V4L2_MEMORY_MMAP;
      if (xioctl(fd, VIDIOC_DQBUF, &b) < 0) break;
      if (have) {
        ++drops;
        if (xioctl(fd, VIDIOC_QBUF, &newest) < 0) die("VIDIOC_QBUF");
      }
      newest = b;
      have = true;
    }
    if (!have) {
      if (errno == EAGAIN) continue;
      std::fprintf(stderr, "palmtree_firmware: VIDIOC_DQBUF: %s\n", std::strerror(errno));
      rc = 3;
      break;
    }
    if (newest.index < nbuf && newest.bytesused >= stride * (h - 1) + 2u * w) {
      const struct mallinfo2 before = mallinfo2();
      g_started = true;
      const auto* base = static_cast<const unsigned char*>(g_bufs[newest.index].addr);
      for (int y = 0; y < h; ++y) {
        const unsigned char* row = base + stride * static_cast<std::size_t>(y);
        float* out = depth + static_cast<std::size_t>(y) * w;
        for (int x = 0; x < w; ++x)
          out[x] = static_cast<float>(row[2 * x] | (row[2 * x + 1] << 8)) * unit_mm;
      }
      const palmtree::PoseResult r = g_pipe.estimate(palmtree::DepthView{depth, K});
      const auto& wr = r.joints[palmtree::kWrist];
      const auto& tip = r.joints[palmtree::kIndexTip];
      std::printf("%u %d %.2f %.0f %.1f %.1f %.1f %.1f %.1f %.1f\n", newest.sequence,
                  r.found ? 1 : 0, static_cast<double>(r.mean_confidence()),
                  static_cast<double>(r.total_us), wr.x(), wr.y(), wr.z(), tip.x(), tip.y(),
                  tip.z());
      g_started = false;
      heap_delta += static_cast<long>(mallinfo2().uordblks) - static_cast<long>(before.uordblks);
      ++frames;
    }
    if (xioctl(fd, VIDIOC_QBUF, &newest) < 0) die("VIDIOC_QBUF");
  }
  xioctl(fd, VIDIOC_STREAMOFF, &type);

  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  std::printf(
      "frames %ld, drops %ld\nheap at init: %lu bytes in %lu calls\nheap calls after start: %lu, "
      "heap bytes in use changed by %ld\nmodel image: %zu bytes (read-only, in the binary)\n"
      "peak resident set: %ld kB\n",
      frames, drops, g_init_bytes.load(), g_init_calls.load(), g_after_calls.load(), heap_delta,
      palmtree::generated::default_model_size, ru.ru_maxrss);
  for (unsigned i = 0; i < nbuf; ++i) munmap(g_bufs[i].addr, g_bufs[i].length);
  close(fd);
  delete[] depth;
  return g_after_calls.load() == 0 && heap_delta == 0 ? rc : 4;
}
