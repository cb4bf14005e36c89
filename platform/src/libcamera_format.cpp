// The libcamera source's format helpers (libcamera_source.h): no camera and no libcamera
// header needed. Compiled into palmtree_platform and into the libcamera module.
#include <palmtree/platform/libcamera_source.h>

#include <algorithm>
#include <cstdio>

namespace palmtree::platform {

namespace {

constexpr std::uint32_t fourcc(char a, char b, char c, char d) {
  return static_cast<std::uint32_t>(a) | (static_cast<std::uint32_t>(b) << 8) |
         (static_cast<std::uint32_t>(c) << 16) | (static_cast<std::uint32_t>(d) << 24);
}
constexpr std::uint64_t kCsi2Packed = (std::uint64_t{11} << 56) | 1;  // MIPI vendor, packed

}  // namespace

const char* to_string(LibcameraMono m) {
  switch (m) {
    case LibcameraMono::kNone:
      return "none";
    case LibcameraMono::kR16:
      return "R16";
    case LibcameraMono::kR12:
      return "R12";
    case LibcameraMono::kR10:
      return "R10";
    case LibcameraMono::kR10Csi2p:
      return "R10_CSI2P";
  }
  return "?";
}

LibcameraFormat libcamera_format(LibcameraMono m) {
  switch (m) {
    case LibcameraMono::kR16:
      return {fourcc('R', '1', '6', ' '), 0};
    case LibcameraMono::kR12:
      return {fourcc('R', '1', '2', ' '), 0};
    case LibcameraMono::kR10:
      return {fourcc('R', '1', '0', ' '), 0};
    case LibcameraMono::kR10Csi2p:
      return {fourcc('R', '1', '0', ' '), kCsi2Packed};
    case LibcameraMono::kNone:
      break;
  }
  return {};
}

std::string libcamera_format_name(const LibcameraFormat& f) {
  std::string s = fourcc_to_string(f.fourcc);
  if (f.modifier == kCsi2Packed) {
    s += "/CSI2P";
  } else if (f.modifier != 0) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "/mod %llx", static_cast<unsigned long long>(f.modifier));
    s += buf;
  }
  return s;
}

LibcameraMono pick_libcamera_format(const std::vector<LibcameraFormat>& offered,
                                    LibcameraMono wanted) {
  const auto has = [&](LibcameraMono m) {
    return std::find(offered.begin(), offered.end(), libcamera_format(m)) != offered.end();
  };
  if (wanted != LibcameraMono::kNone) return has(wanted) ? wanted : LibcameraMono::kNone;
  for (LibcameraMono m :
       {LibcameraMono::kR16, LibcameraMono::kR12, LibcameraMono::kR10, LibcameraMono::kR10Csi2p})
    if (has(m)) return m;
  return LibcameraMono::kNone;
}

std::size_t libcamera_row_bytes(LibcameraMono m, int width) {
  const std::size_t w = static_cast<std::size_t>(std::max(0, width));
  switch (m) {
    case LibcameraMono::kR16:
    case LibcameraMono::kR12:
    case LibcameraMono::kR10:
      return 2 * w;
    case LibcameraMono::kR10Csi2p:
      return (w + 3) / 4 * 5;
    case LibcameraMono::kNone:
      break;
  }
  return 0;
}

void unpack_libcamera_row(LibcameraMono m, const std::uint8_t* src, int width, std::uint16_t* dst) {
  if (m == LibcameraMono::kR10Csi2p) {
    // Four pixels in five bytes: bytes 0-3 hold bits 9..2 of pixels 0-3, byte 4 their bits 1..0
    // (pixel 0 in bits 1..0).
    for (int x = 0; x < width; ++x) {
      const std::uint8_t* g = src + static_cast<std::size_t>(x / 4) * 5;
      const int k = x % 4;
      dst[x] = static_cast<std::uint16_t>((g[k] << 2) | ((g[4] >> (2 * k)) & 3));
    }
    return;
  }
  const std::uint16_t mask = m == LibcameraMono::kR10   ? 0x03FF
                             : m == LibcameraMono::kR12 ? 0x0FFF
                                                        : 0xFFFF;
  for (int x = 0; x < width; ++x)
    dst[x] = static_cast<std::uint16_t>((src[2 * x] | (src[2 * x + 1] << 8)) & mask);
}

}  // namespace palmtree::platform
