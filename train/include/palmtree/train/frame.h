// Host-side owning frame: depth plus whatever ground truth the source provides.
#pragma once

#include <palmtree/types.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace palmtree::train {

// Every host-side I/O or validation failure. The message names the file/frame/field.
struct Error : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Eigen vectors are not zeroed by value-initialisation: use this for a defined start.
inline Joints zero_joints() {
  Joints j;
  for (auto& p : j) p.setZero();
  return j;
}

struct Frame {
  Intrinsics K{};
  std::vector<float> depth;  // K.width * K.height, mm, 0 = no measurement
  bool has_joints = false;
  Joints joints = zero_joints();     // camera frame, mm, DESIGN.md order
  std::vector<float> normals;        // optional exact normals, 3 per pixel, zero off the hand
  std::vector<std::uint8_t> labels;  // optional part labels (palmtree::part)
  std::string source;                // where it came from (file name), for messages
  // The gesture (an index into palmtree::kGestureNames, the MSRA gestures), -1 when unknown: the
  // renderer's gesture poses, and MSRA folders named as a gesture.
  int gesture = -1;

  int width() const { return K.width; }
  int height() const { return K.height; }
  DepthView view() const { return DepthView{depth.data(), K}; }
  void resize(const Intrinsics& k) {
    K = k;
    depth.assign(static_cast<std::size_t>(k.width) * k.height, 0.0f);
  }
};

}  // namespace palmtree::train
