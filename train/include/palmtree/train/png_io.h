// PNG reading and writing for host tools (libpng). Errors throw train::Error naming the file.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace palmtree::train {

struct PngImage {
  int width = 0;
  int height = 0;
  int channels = 0;   // 1 grey, 2 grey+alpha, 3 RGB, 4 RGBA
  int bit_depth = 0;  // 8 or 16
  // Samples row-major, interleaved by channel; 16-bit samples in host order.
  std::vector<std::uint16_t> samples;
  std::uint16_t at(int x, int y, int c = 0) const {
    return samples[(static_cast<std::size_t>(y) * width + x) * channels + c];
  }
};

// Reads 8- or 16-bit grey/RGB(A) PNGs without any gamma or colour conversion. Palette images
// are expanded to RGB. Throws Error("<path>: ...") on any failure.
PngImage read_png(const std::string& path);

// Writes an 8-bit RGB image (3 bytes per pixel, row-major).
void write_png_rgb8(const std::string& path, int width, int height,
                    const std::vector<std::uint8_t>& rgb);
// Writes a 16-bit grey image.
void write_png_gray16(const std::string& path, int width, int height,
                      const std::vector<std::uint16_t>& grey);

}  // namespace palmtree::train
