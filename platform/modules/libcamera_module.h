// The interface of libpalmtree-libcamera.so (libcamera_module.cpp), the camera side of the
// libcamera source: LibcameraSource (libcamera_source.h) loads the module (train/module.h) and
// forwards its calls to a LibcameraCamera. Every member here is pure or inline, so that the
// module needs no symbol of palmtree_platform.
#pragma once

#include <palmtree/platform/libcamera_source.h>

#include <string>
#include <vector>

namespace palmtree::platform {

inline constexpr const char* kLibcameraModule = "libpalmtree-libcamera.so";
inline constexpr const char* kLibcameraNewSymbol = "palmtree_libcamera_new";
inline constexpr const char* kLibcameraListSymbol = "palmtree_libcamera_list";

// DepthSource's calls (source.h). info().K is left to LibcameraSource, which fills in the
// spec's intrinsics or the default ones for the frame size.
class LibcameraCamera {
 public:
  virtual ~LibcameraCamera() = default;
  virtual SourceStatus open() = 0;
  virtual SourceStatus start() = 0;
  virtual SourceStatus next(RawDepthFrame& frame, int timeout_ms) = 0;
  virtual void stop() = 0;
  virtual void close() = 0;
  virtual SourceInfo info() const = 0;
  virtual SourceStats stats() const = 0;
  virtual std::string description() const = 0;
};

// palmtree_libcamera_new: a camera for the options (not opened). palmtree_libcamera_list: the
// ids of the cameras libcamera finds (starting the process-wide CameraManager); *error gets the
// reason when the manager cannot start.
using LibcameraNewFn = LibcameraCamera* (*)(const LibcameraOptions* opts);
using LibcameraListFn = void (*)(std::vector<std::string>* ids, std::string* error);

}  // namespace palmtree::platform
