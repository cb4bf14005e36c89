// Visualisation: colour-mapped depth with joints and bones, normal maps. Host side (heap OK).
#pragma once

#include <palmtree/train/datasets.h>
#include <palmtree/train/frame.h>
#include <palmtree/types.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace palmtree::platform {

// An 8-bit RGB image, row-major, 3 bytes per pixel.
struct RgbImage {
  int width = 0;
  int height = 0;
  std::vector<std::uint8_t> rgb;
  RgbImage() = default;
  RgbImage(int w, int h) : width(w), height(h), rgb(static_cast<std::size_t>(w) * h * 3, 0) {}
  // Sets a pixel; coordinates outside the image are ignored.
  void set(int u, int v, std::array<std::uint8_t, 3> c);
  std::array<std::uint8_t, 3> at(int u, int v) const;
};

struct DepthColourOptions {
  // The colour range is [near, far]; when not given (<= 0) they are these percentiles of the
  // valid (non-zero) depths.
  float near_mm = 0.0f;
  float far_mm = 0.0f;
  float low_percentile = 2.0f;
  float high_percentile = 98.0f;
};

// Near = warm (red/yellow), far = cool (blue), 0 (no measurement) = black. Depths outside
// the range are clamped to its ends. `range_out`, when given, receives the range used.
RgbImage colour_depth(const DepthView& depth, const DepthColourOptions& opts = {},
                      std::array<float, 2>* range_out = nullptr);

// Colour of a finger in MSRA order (0 index .. 4 thumb); -1 (wrist/palm) is white.
std::array<std::uint8_t, 3> finger_colour(int finger);

// Draws a line, clipped to the image (safe for any finite or non-finite endpoints).
void draw_line(RgbImage& img, float u0, float v0, float u1, float v1, std::array<std::uint8_t, 3> c,
               int thickness = 1);
// Draws a filled disc with a 1-pixel black rim.
void draw_dot(RgbImage& img, float u, float v, int radius, std::array<std::uint8_t, 3> c);

// Draws the 21 joints (camera-frame mm) and the bones of kJointParent, projected with K (which
// may be for a different image size than img: positions are scaled to img). Joints with
// z <= 0 or non-finite coordinates are skipped.
void draw_joints(RgbImage& img, const Intrinsics& K, const Joints& joints);
// Draws a dataset's own keypoints (ICVL, NYU) and their bones the same way.
void draw_keypoints(RgbImage& img, const Intrinsics& K, const train::Keypoints& kp);

// A normal map (3 floats per pixel) as RGB (n + 1) / 2; all-zero normals are black.
RgbImage draw_normals(const std::vector<float>& normals, int width, int height);

// Writes with train::write_png_rgb8 (throws train::Error naming the file).
void write_png(const std::string& path, const RgbImage& img);

}  // namespace palmtree::platform
