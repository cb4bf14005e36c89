// libpalmtree-libcamera.so: the camera side of the libcamera source (libcamera_source.h), a
// module of its own so that only the commands that open a libcamera: source load libcamera and the
// libraries behind it (train/module.h). LibcameraSource (platform/src/libcamera_source.cpp)
// forwards its calls to the Camera made here.
#include <sys/mman.h>

#include <libcamera/libcamera.h>
#include <algorithm>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <type_traits>

#include "libcamera_module.h"

namespace palmtree::platform {

namespace {

namespace lc = libcamera;

// libcamera allows one CameraManager at a time: shared by every source while one holds it, and
// stopped (its threads joined) when the last one lets go, so that none runs on at exit (where
// LeakSanitizer's stop-the-world once crashed on them: `palmtree run --source libcamera:...`
// under ASan, exit 134 instead of 1).
std::shared_ptr<lc::CameraManager> camera_manager(std::string* error) {
  static std::mutex m;
  static std::weak_ptr<lc::CameraManager> mgr;
  std::lock_guard<std::mutex> lock(m);
  if (auto held = mgr.lock()) return held;
  // libcamera logs INFO/WARN lines to stderr by default; keep errors only unless asked.
  ::setenv("LIBCAMERA_LOG_LEVELS", "*:ERROR", 0);
  auto cm = std::make_shared<lc::CameraManager>();
  const int r = cm->start();
  if (r < 0) {
    if (error) *error = std::string("cannot start the camera manager: ") + std::strerror(-r);
    return nullptr;
  }
  mgr = cm;
  return cm;
}

const char* kNoCameraHint =
    "libcamera found no camera (Debian 12's libcamera 0.0.3 serves IPU3, ISI, Raspberry Pi, "
    "RkISP1, Simple, UVC and Vimc pipelines; a UVC depth camera such as a RealSense is read "
    "with v4l2:/dev/videoN)";

}  // namespace

std::vector<std::string> list_cameras(std::string* error) {
  std::vector<std::string> ids;
  auto cm = camera_manager(error);
  if (!cm) return ids;
  for (const auto& c : cm->cameras()) ids.push_back(c->id());
  return ids;
}

struct Impl {
  LibcameraOptions opts;
  std::shared_ptr<lc::CameraManager> cm;
  std::shared_ptr<lc::Camera> cam;
  bool acquired = false, configured = false, started = false;
  std::unique_ptr<lc::CameraConfiguration> config;
  lc::Stream* stream = nullptr;
  std::unique_ptr<lc::FrameBufferAllocator> alloc;
  std::vector<std::unique_ptr<lc::Request>> requests;
  struct Mapping {
    void* addr = nullptr;
    std::size_t length = 0;
    const lc::FrameBuffer* buffer = nullptr;
    const std::uint8_t* data = nullptr;  // plane 0
    std::size_t bytes = 0;
  };
  std::vector<Mapping> maps;
  LibcameraMono mono = LibcameraMono::kNone;
  unsigned stride = 0;
  std::string id;

  std::mutex m;
  std::condition_variable cv;
  lc::Request* ready = nullptr;  // newest completed request not handed out yet
  bool disconnected = false;
  bool was_disconnected = false;
  SourceInfo info;
  SourceStats stats;

  SourceStatus fail(const std::string& what) {
    return SourceStatus::make(SourceCode::kError, "libcamera " + id + ": " + what);
  }

  void requeue(lc::Request* r) {
    r->reuse(lc::Request::ReuseBuffers);
    if (started) cam->queueRequest(r);
  }

  void on_complete(lc::Request* r) {
    if (r->status() == lc::Request::RequestCancelled) return;
    std::lock_guard<std::mutex> lock(m);
    if (ready) {
      ++stats.drops;
      requeue(ready);
    }
    ready = r;
    cv.notify_all();
  }

  void on_disconnect() {
    std::lock_guard<std::mutex> lock(m);
    disconnected = true;
    cv.notify_all();
  }

  const Mapping* mapping(const lc::FrameBuffer* b) const {
    for (const auto& mp : maps)
      if (mp.buffer == b) return &mp;
    return nullptr;
  }

  void close() {
    stop();
    if (cam) {
      cam->requestCompleted.disconnect(this);
      cam->disconnected.disconnect(this);
    }
    requests.clear();
    for (auto& mp : maps)
      if (mp.addr) ::munmap(mp.addr, mp.length);
    maps.clear();
    if (alloc && stream) alloc->free(stream);
    alloc.reset();
    config.reset();
    stream = nullptr;
    if (cam && acquired) cam->release();
    acquired = false;
    configured = false;
    cam.reset();
  }

  void stop() {
    if (cam && started) cam->stop();
    started = false;
    std::lock_guard<std::mutex> lock(m);
    ready = nullptr;
  }
};

class Camera final : public LibcameraCamera {
 public:
  explicit Camera(const LibcameraOptions& opts);
  ~Camera() override;
  SourceStatus open() override;
  SourceStatus start() override;
  SourceStatus next(RawDepthFrame& frame, int timeout_ms) override;
  void stop() override;
  void close() override;
  SourceInfo info() const override;
  SourceStats stats() const override;
  std::string description() const override;

 private:
  std::unique_ptr<Impl> impl_;
};

Camera::Camera(const LibcameraOptions& opts) : impl_(std::make_unique<Impl>()) {
  impl_->opts = opts;
  impl_->id = impl_->opts.camera.empty() ? "(first camera)" : impl_->opts.camera;
}

Camera::~Camera() { impl_->close(); }

SourceStatus Camera::open() {
  Impl& d = *impl_;
  d.close();
  std::string err;
  d.cm = camera_manager(&err);
  if (!d.cm) return d.fail(err);
  const auto cams = d.cm->cameras();
  const SourceCode absent = d.was_disconnected ? SourceCode::kDisconnected : SourceCode::kError;
  if (cams.empty()) return SourceStatus::make(absent, "libcamera " + d.id + ": " + kNoCameraHint);
  const std::string& want = d.opts.camera;
  if (want.empty()) {
    d.cam = cams.front();
  } else if (std::all_of(want.begin(), want.end(), [](char c) { return c >= '0' && c <= '9'; })) {
    const std::size_t k = std::strtoul(want.c_str(), nullptr, 10);
    if (k < cams.size()) d.cam = cams[k];
  } else {
    d.cam = d.cm->get(want);
  }
  if (!d.cam) {
    std::string list;
    for (const auto& c : cams) list += (list.empty() ? "'" : ", '") + c->id() + "'";
    return SourceStatus::make(absent, "libcamera " + d.id + ": no such camera (found " +
                                          std::to_string(cams.size()) + ": " + list + ")");
  }
  d.id = d.cam->id();
  if (const int r = d.cam->acquire(); r < 0)
    return d.fail(r == -EBUSY ? "camera is busy (another process uses it)"
                              : std::string("cannot acquire the camera: ") + std::strerror(-r));
  d.acquired = true;
  d.config = d.cam->generateConfiguration({lc::StreamRole::Raw});
  if (!d.config || d.config->size() == 0) return d.fail("the camera offers no raw stream");
  lc::StreamConfiguration& sc = d.config->at(0);
  std::vector<LibcameraFormat> offered;
  for (const lc::PixelFormat& f : sc.formats().pixelformats())
    offered.push_back({f.fourcc(), f.modifier()});
  d.mono = pick_libcamera_format(offered, d.opts.format);
  if (d.mono == LibcameraMono::kNone) {
    std::string list;
    for (const auto& f : offered)
      list += (list.empty() ? "'" : ", '") + libcamera_format_name(f) + "'";
    return d.fail(std::string("no usable mono raw format: wanted ") +
                  (d.opts.format == LibcameraMono::kNone ? "R16, R12, R10 or R10_CSI2P"
                                                         : to_string(d.opts.format)) +
                  ", the raw stream offers " + (list.empty() ? "nothing" : list));
  }
  const LibcameraFormat chosen = libcamera_format(d.mono);
  sc.pixelFormat = lc::PixelFormat(chosen.fourcc, chosen.modifier);
  if (d.opts.width > 0 && d.opts.height > 0)
    sc.size = lc::Size(static_cast<unsigned>(d.opts.width), static_cast<unsigned>(d.opts.height));
  sc.bufferCount = static_cast<unsigned>(d.opts.buffers);
  if (d.config->validate() == lc::CameraConfiguration::Invalid)
    return d.fail("the camera rejected the configuration " + sc.toString());
  if (LibcameraFormat{sc.pixelFormat.fourcc(), sc.pixelFormat.modifier()} != chosen)
    return d.fail("the camera changed the format to " + sc.pixelFormat.toString());
  if (const int r = d.cam->configure(d.config.get()); r < 0)
    return d.fail(std::string("configure failed: ") + std::strerror(-r));
  d.configured = true;
  d.stream = sc.stream();
  d.stride = sc.stride;
  const int w = static_cast<int>(sc.size.width), h = static_cast<int>(sc.size.height);
  if (w <= 0 || h <= 0 || d.stride < libcamera_row_bytes(d.mono, w))
    return d.fail("unusable frame geometry " + sc.toString());
  d.alloc = std::make_unique<lc::FrameBufferAllocator>(d.cam);
  if (d.alloc->allocate(d.stream) < 0) return d.fail("cannot allocate frame buffers");
  for (const auto& b : d.alloc->buffers(d.stream)) {
    if (b->planes().empty()) return d.fail("frame buffer without planes");
    const lc::FrameBuffer::Plane& p = b->planes()[0];
    Impl::Mapping mp;
    mp.length = static_cast<std::size_t>(p.offset) + p.length;
    mp.addr = ::mmap(nullptr, mp.length, PROT_READ, MAP_SHARED, p.fd.get(), 0);
    if (mp.addr == MAP_FAILED) return d.fail(std::string("mmap failed: ") + std::strerror(errno));
    mp.buffer = b.get();
    mp.data = static_cast<const std::uint8_t*>(mp.addr) + p.offset;
    mp.bytes = p.length;
    d.maps.push_back(mp);
    std::unique_ptr<lc::Request> req = d.cam->createRequest();
    if (!req || req->addBuffer(d.stream, b.get()) < 0) return d.fail("cannot create a request");
    d.requests.push_back(std::move(req));
  }
  d.cam->requestCompleted.connect(&d, &Impl::on_complete);
  d.cam->disconnected.connect(&d, &Impl::on_disconnect);
  d.info = SourceInfo{};
  d.info.width = w;
  d.info.height = h;
  d.info.unit_mm = d.opts.unit_mm;
  d.info.has_intrinsics = d.opts.has_intrinsics;
  // info.K: LibcameraSource::info() puts the spec's or the default intrinsics in.
  d.info.format = to_string(d.mono);
  d.disconnected = false;
  return SourceStatus::Ok();
}

SourceStatus Camera::start() {
  Impl& d = *impl_;
  if (!d.configured) return d.fail("start() before a successful open()");
  if (d.started) return SourceStatus::Ok();
  if (const int r = d.cam->start(); r < 0)
    return d.fail(std::string("start failed: ") + std::strerror(-r));
  d.started = true;
  for (auto& req : d.requests)
    if (d.cam->queueRequest(req.get()) < 0) return d.fail("cannot queue a request");
  if (d.was_disconnected) {
    d.was_disconnected = false;
    ++d.stats.reconnects;
  }
  return SourceStatus::Ok();
}

SourceStatus Camera::next(RawDepthFrame& frame, int timeout_ms) {
  Impl& d = *impl_;
  if (!d.started) return d.fail("next() before start()");
  const auto deadline =
      std::chrono::steady_clock::now() + std::chrono::milliseconds(std::max(0, timeout_ms));
  for (;;) {
    lc::Request* r = nullptr;
    {
      std::unique_lock<std::mutex> lock(d.m);
      const auto pred = [&] { return d.ready != nullptr || d.disconnected; };
      if (timeout_ms < 0)
        d.cv.wait(lock, pred);
      else
        d.cv.wait_until(lock, deadline, pred);
      if (d.disconnected) {
        if (!d.was_disconnected) ++d.stats.disconnects;
        d.was_disconnected = true;
        return SourceStatus::make(SourceCode::kDisconnected,
                                  "libcamera " + d.id + ": the camera was disconnected");
      }
      if (!d.ready) {
        ++d.stats.timeouts;
        return SourceStatus::make(SourceCode::kTimeout, "libcamera " + d.id + ": no frame within " +
                                                            std::to_string(timeout_ms) + " ms");
      }
      r = d.ready;
      d.ready = nullptr;
    }
    lc::FrameBuffer* b = r->findBuffer(d.stream);
    const Impl::Mapping* mp = b ? d.mapping(b) : nullptr;
    const int w = d.info.width, h = d.info.height;
    const bool good =
        mp && b->metadata().status == lc::FrameMetadata::FrameSuccess &&
        static_cast<std::size_t>(d.stride) * (h - 1) + libcamera_row_bytes(d.mono, w) <= mp->bytes;
    if (!good) {
      ++d.stats.drops;
      std::lock_guard<std::mutex> lock(d.m);
      d.requeue(r);
      continue;
    }
    frame.shape(w, h);
    frame.unit_mm = d.opts.unit_mm;
    for (int y = 0; y < h; ++y)
      unpack_libcamera_row(d.mono, mp->data + static_cast<std::size_t>(y) * d.stride, w,
                           frame.storage.data() + static_cast<std::size_t>(y) * w);
    frame.timestamp_us = static_cast<std::int64_t>(b->metadata().timestamp / 1000);
    frame.sequence = b->metadata().sequence;
    {
      std::lock_guard<std::mutex> lock(d.m);
      d.requeue(r);
    }
    ++d.stats.frames;
    return SourceStatus::Ok();
  }
}

void Camera::stop() { impl_->stop(); }
void Camera::close() { impl_->close(); }
SourceInfo Camera::info() const { return impl_->info; }
SourceStats Camera::stats() const {
  std::lock_guard<std::mutex> lock(impl_->m);  // drops are counted on libcamera's thread
  return impl_->stats;
}

std::string Camera::description() const {
  const Impl& d = *impl_;
  std::string s = "libcamera " + d.id;
  if (d.configured)
    s += " (" + std::string(to_string(d.mono)) + " " + std::to_string(d.info.width) + "x" +
         std::to_string(d.info.height) + ")";
  return s;
}

}  // namespace palmtree::platform

extern "C" __attribute__((visibility("default"))) palmtree::platform::LibcameraCamera*
palmtree_libcamera_new(const palmtree::platform::LibcameraOptions* opts) {
  return new palmtree::platform::Camera(*opts);
}

extern "C" __attribute__((visibility("default"))) void palmtree_libcamera_list(
    std::vector<std::string>* ids, std::string* error) {
  *ids = palmtree::platform::list_cameras(error);
}

// The entry points have the types the loader casts them to.
static_assert(
    std::is_same_v<decltype(&palmtree_libcamera_new), palmtree::platform::LibcameraNewFn>);
static_assert(
    std::is_same_v<decltype(&palmtree_libcamera_list), palmtree::platform::LibcameraListFn>);
