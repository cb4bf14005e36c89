// A depth source for sensors that libcamera exposes as a 16-bit, 12-bit or 10-bit mono raw
// stream (built only when libcamera-dev is found: PALMTREE_HAVE_LIBCAMERA). Each sample is taken
// as `unit` millimetres (default 1 mm), so this fits sensors whose driver or ISP already puts
// depth into the mono samples. It cannot turn raw ToF phase frames into depth, and Debian 12's
// libcamera 0.0.3 defines no depth pixel format at all (see docs/device.md).
//
//   libcamera:ID[?unit=1&width=W&height=H&format=auto|r16|r12|r10|r10p&buffers=4&fx=..&cy=..]
//   ID: a camera id as libcamera lists it, an index (0, 1, ...) into that list, or empty for
//   the first camera.
//
// Format choice: R16 (newer libcamera only), then R12, R10, then R10_CSI2P (packed, unpacked
// here); R8 and Bayer/colour formats are refused, and the error lists what the camera offers.
// Frames arrive on libcamera's thread; next() hands out the newest completed one (older ones
// count as drops), copied into the caller's frame.
#pragma once

#include <palmtree/platform/source.h>

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace palmtree::platform {

// A libcamera pixel format as (fourcc, modifier), without the libcamera headers.
struct LibcameraFormat {
  std::uint32_t fourcc = 0;
  std::uint64_t modifier = 0;
  bool operator==(const LibcameraFormat&) const = default;
};

enum class LibcameraMono { kNone, kR16, kR12, kR10, kR10Csi2p };
const char* to_string(LibcameraMono m);
LibcameraFormat libcamera_format(LibcameraMono m);
// "R12 ", "R10 /CSI2P", "RGB6" ... for messages.
std::string libcamera_format_name(const LibcameraFormat& f);

// The best mono format among `offered` (wanted == kNone: automatic order above; otherwise that
// one or kNone).
LibcameraMono pick_libcamera_format(const std::vector<LibcameraFormat>& offered,
                                    LibcameraMono wanted = LibcameraMono::kNone);

// Unpacks one row of `width` samples in format m from `src` (at least row_bytes(m, width)
// bytes) into `dst`. Unpacked formats are little-endian 16-bit containers.
std::size_t libcamera_row_bytes(LibcameraMono m, int width);
void unpack_libcamera_row(LibcameraMono m, const std::uint8_t* src, int width, std::uint16_t* dst);

struct LibcameraOptions {
  std::string camera;  // id, index, or empty (first camera)
  LibcameraMono format = LibcameraMono::kNone;
  float unit_mm = 1.0f;
  int width = 0, height = 0;  // 0: the camera's default size
  int buffers = 4;
  bool has_intrinsics = false;
  Intrinsics K{};
};
LibcameraOptions libcamera_options_from_spec(const SourceSpec& spec);

// The ids of the cameras libcamera finds (starts the process-wide CameraManager). Empty on
// machines without supported cameras; `error` gets the reason when the manager cannot start.
std::vector<std::string> list_libcamera_cameras(std::string* error = nullptr);

class LibcameraSource final : public DepthSource {
 public:
  explicit LibcameraSource(LibcameraOptions opts);
  ~LibcameraSource() override;

  SourceStatus open() override;
  SourceStatus start() override;
  SourceStatus next(RawDepthFrame& frame, int timeout_ms) override;
  void stop() override;
  void close() override;

  SourceInfo info() const override;
  SourceStats stats() const override;
  std::string description() const override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Installs the libcamera factory in make_source(); the palmtree CLI calls it at startup.
void register_libcamera_source();

}  // namespace palmtree::platform
