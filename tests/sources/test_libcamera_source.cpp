// The libcamera source: format choice, row unpacking and spec options (no camera needed), and,
// when libcamera is built in, a clear failure on machines without a matching camera.
#include <palmtree/platform/libcamera_source.h>

#include <catch2/catch.hpp>
#include <vector>
#include "../test_util.h"

using palmtree::test::contains;

using namespace palmtree::platform;

namespace {

LibcameraFormat fmt(const char* f, std::uint64_t mod = 0) {
  return {static_cast<std::uint32_t>(f[0]) | (static_cast<std::uint32_t>(f[1]) << 8) |
              (static_cast<std::uint32_t>(f[2]) << 16) | (static_cast<std::uint32_t>(f[3]) << 24),
          mod};
}
constexpr std::uint64_t kCsi2p = (std::uint64_t{11} << 56) | 1;

}  // namespace

TEST_CASE("libcamera: mono format choice", "[libcamera]") {
  const LibcameraFormat r8 = fmt("R8  "), r10 = fmt("R10 "), r12 = fmt("R12 "), r16 = fmt("R16 ");
  const LibcameraFormat r10p = fmt("R10 ", kCsi2p), bayer16 = fmt("RGB6"), yuyv = fmt("YUYV");
  CHECK(libcamera_format(LibcameraMono::kR12) == r12);
  CHECK(libcamera_format(LibcameraMono::kR10Csi2p) == r10p);
  CHECK(pick_libcamera_format({r8, r10, r12, r16}) == LibcameraMono::kR16);
  CHECK(pick_libcamera_format({r10p, r10, r12}) == LibcameraMono::kR12);
  CHECK(pick_libcamera_format({r10p, r10}) == LibcameraMono::kR10);
  CHECK(pick_libcamera_format({r10p, r8}) == LibcameraMono::kR10Csi2p);
  // 8-bit mono, 16-bit Bayer and colour formats are no depth.
  CHECK(pick_libcamera_format({r8, bayer16, yuyv}) == LibcameraMono::kNone);
  CHECK(pick_libcamera_format({}) == LibcameraMono::kNone);
  // Asked for one format: that one or nothing.
  CHECK(pick_libcamera_format({r10, r12}, LibcameraMono::kR10) == LibcameraMono::kR10);
  CHECK(pick_libcamera_format({r10, r12}, LibcameraMono::kR16) == LibcameraMono::kNone);
  CHECK(libcamera_format_name(r10p) == "R10 /CSI2P");
  CHECK(libcamera_format_name(bayer16) == "RGB6");
}

TEST_CASE("libcamera: rows are unpacked", "[libcamera]") {
  SECTION("unpacked 16-bit containers, masked to the bit depth") {
    const std::vector<std::uint8_t> row = {0x34, 0x12, 0xFF, 0xFF, 0x01, 0x00};
    std::vector<std::uint16_t> out(3);
    unpack_libcamera_row(LibcameraMono::kR16, row.data(), 3, out.data());
    CHECK(out == std::vector<std::uint16_t>{0x1234, 0xFFFF, 1});
    unpack_libcamera_row(LibcameraMono::kR12, row.data(), 3, out.data());
    CHECK(out == std::vector<std::uint16_t>{0x0234, 0x0FFF, 1});
    unpack_libcamera_row(LibcameraMono::kR10, row.data(), 3, out.data());
    CHECK(out == std::vector<std::uint16_t>{0x0234, 0x03FF, 1});
    CHECK(libcamera_row_bytes(LibcameraMono::kR12, 3) == 6);
  }
  SECTION("MIPI CSI-2 packed 10-bit: 4 pixels in 5 bytes") {
    // Pixels 0x3FF, 0x001, 0x200, 0x155: MSBs 0xFF 0x00 0x80 0x55; LSBs 11 01 00 01 -> 0b01000111.
    const std::vector<std::uint16_t> want = {0x3FF, 0x001, 0x200, 0x155, 0x2AA};
    const std::vector<std::uint8_t> row = {0xFF, 0x00, 0x80, 0x55, 0x47, 0xAA, 0, 0, 0, 0x02};
    std::vector<std::uint16_t> out(5);
    unpack_libcamera_row(LibcameraMono::kR10Csi2p, row.data(), 5, out.data());
    CHECK(out == want);
    CHECK(libcamera_row_bytes(LibcameraMono::kR10Csi2p, 5) == 10);
  }
}

TEST_CASE("libcamera: spec options", "[libcamera]") {
  const LibcameraOptions o = libcamera_options_from_spec(
      parse_source_spec("libcamera:/base/i2c@1/tof@3d?unit=0.25&format=r12&width=240&height=180"));
  CHECK(o.camera == "/base/i2c@1/tof@3d");
  CHECK(o.unit_mm == 0.25f);
  CHECK(o.format == LibcameraMono::kR12);
  CHECK(o.width == 240);
  CHECK(o.height == 180);
  CHECK(libcamera_options_from_spec(parse_source_spec("libcamera")).camera.empty());
  CHECK_THROWS_WITH(libcamera_options_from_spec(parse_source_spec("libcamera:0?format=yuyv")),
                    Catch::Contains("format=yuyv"));
  CHECK_THROWS_WITH(libcamera_options_from_spec(parse_source_spec("libcamera:0?fps=30")),
                    Catch::Contains("unknown parameter 'fps'"));
}

#ifdef PALMTREE_HAVE_LIBCAMERA
TEST_CASE("libcamera: a camera that is not there fails clearly", "[libcamera]") {
  std::string error;
  const std::vector<std::string> ids = list_libcamera_cameras(&error);
  INFO("cameras found: " << ids.size() << " " << error);
  CHECK(error.empty());
  LibcameraSource src(libcamera_options_from_spec(
      parse_source_spec("libcamera:/no/such/camera-" + std::to_string(ids.size()))));
  const SourceStatus s = src.open();
  CHECK(s.code == SourceCode::kError);
  CHECK(contains(s.message, "libcamera"));
  CHECK((contains(s.message, "no such camera") || contains(s.message, "found no camera")));
  CHECK_FALSE(src.start().ok());
  RawDepthFrame f;
  CHECK(src.next(f, 0).code == SourceCode::kError);
}
#endif
