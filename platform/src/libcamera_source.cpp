// The libcamera mono-raw depth source (see libcamera_source.h): the spec options, and
// LibcameraSource, which forwards to the camera side in the module libpalmtree-libcamera.so
// (platform/modules/libcamera_module.cpp, built when libcamera-dev is found), loaded on first use
// so that no other command maps libcamera (train/module.h). The format helpers are in
// libcamera_format.cpp.
#include <palmtree/platform/libcamera_source.h>
#include <palmtree/train/module.h>

#include "../modules/libcamera_module.h"

namespace palmtree::platform {

LibcameraOptions libcamera_options_from_spec(const SourceSpec& spec) {
  static const char* const kKeys[] = {"unit", "width", "height", "format", "buffers",
                                      "fx",   "fy",    "cx",     "cy"};
  for (const auto& [k, v] : spec.params) {
    bool known = false;
    for (const char* kk : kKeys) known = known || k == kk;
    if (!known)
      throw SourceError("source spec '" + spec.text + "': unknown parameter '" + k +
                        "' for libcamera (known: unit, width, height, format, buffers, fx, fy, "
                        "cx, cy)");
  }
  LibcameraOptions o;
  o.camera = spec.target;
  o.unit_mm = static_cast<float>(spec.get_double("unit", 1.0, 1e-6, 1000.0));
  o.width = spec.get_int("width", 0, 1, 16384);
  o.height = spec.get_int("height", 0, 1, 16384);
  o.buffers = spec.get_int("buffers", 4, 2, 32);
  const std::string f = spec.get("format", "auto");
  if (f == "auto")
    o.format = LibcameraMono::kNone;
  else if (f == "r16")
    o.format = LibcameraMono::kR16;
  else if (f == "r12")
    o.format = LibcameraMono::kR12;
  else if (f == "r10")
    o.format = LibcameraMono::kR10;
  else if (f == "r10p")
    o.format = LibcameraMono::kR10Csi2p;
  else
    throw SourceError("source spec '" + spec.text + "': format=" + f +
                      " (known: auto, r16, r12, r10, r10p)");
  o.has_intrinsics = spec.get_intrinsics(o.K);
  return o;
}

#ifdef PALMTREE_HAVE_LIBCAMERA

namespace {

template <class Fn>
Fn module_entry(const char* symbol, std::string* error) {
  return reinterpret_cast<Fn>(train::module_symbol(kLibcameraModule, symbol, error));
}

}  // namespace

std::vector<std::string> list_libcamera_cameras(std::string* error) {
  std::vector<std::string> ids;
  std::string err;
  if (const auto list = module_entry<LibcameraListFn>(kLibcameraListSymbol, &err)) list(&ids, &err);
  if (error) *error = err;
  return ids;
}

struct LibcameraSource::Impl {
  LibcameraOptions opts;
  std::unique_ptr<LibcameraCamera> cam;  // null when the module did not load
  std::string error;                     // why not

  std::string name() const {
    return "libcamera " + (opts.camera.empty() ? std::string("(first camera)") : opts.camera);
  }
  SourceStatus fail() const {
    return SourceStatus::make(SourceCode::kError, name() + ": " + error);
  }
};

LibcameraSource::LibcameraSource(LibcameraOptions opts) : impl_(std::make_unique<Impl>()) {
  impl_->opts = std::move(opts);
  if (const auto make = module_entry<LibcameraNewFn>(kLibcameraNewSymbol, &impl_->error))
    impl_->cam.reset(make(&impl_->opts));
}

LibcameraSource::~LibcameraSource() = default;

SourceStatus LibcameraSource::open() { return impl_->cam ? impl_->cam->open() : impl_->fail(); }
SourceStatus LibcameraSource::start() { return impl_->cam ? impl_->cam->start() : impl_->fail(); }
SourceStatus LibcameraSource::next(RawDepthFrame& frame, int timeout_ms) {
  return impl_->cam ? impl_->cam->next(frame, timeout_ms) : impl_->fail();
}
void LibcameraSource::stop() {
  if (impl_->cam) impl_->cam->stop();
}
void LibcameraSource::close() {
  if (impl_->cam) impl_->cam->close();
}

SourceInfo LibcameraSource::info() const {
  if (!impl_->cam) return SourceInfo{};
  SourceInfo info = impl_->cam->info();
  if (info.width > 0 && info.height > 0) {
    info.K = default_intrinsics(info.width, info.height);
    if (impl_->opts.has_intrinsics) {
      info.K.fx = impl_->opts.K.fx;
      info.K.fy = impl_->opts.K.fy;
      info.K.cx = impl_->opts.K.cx;
      info.K.cy = impl_->opts.K.cy;
    }
  }
  return info;
}

SourceStats LibcameraSource::stats() const {
  return impl_->cam ? impl_->cam->stats() : SourceStats{};
}

std::string LibcameraSource::description() const {
  return impl_->cam ? impl_->cam->description() : impl_->name();
}

void register_libcamera_source() {
  register_source_factory(SourceKind::kLibcamera, [](const SourceSpec& spec) {
    return std::unique_ptr<DepthSource>(new LibcameraSource(libcamera_options_from_spec(spec)));
  });
}

#endif  // PALMTREE_HAVE_LIBCAMERA

}  // namespace palmtree::platform
