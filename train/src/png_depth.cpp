// Generic 16-bit PNG depth frames (SR305, HANDS2017, ICVL) with given intrinsics and unit.
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>

#include <cmath>

#include "ds_util.h"

namespace palmtree::train {

namespace ds {

Frame frame_from_gray16(const PngImage& img, const std::string& path, const Intrinsics& K,
                        float unit_mm, const char* what) {
  check_intrinsics(K, path);
  if (!(std::isfinite(unit_mm) && unit_mm > 0.0f && unit_mm < 1000.0f))
    throw Error(path + ": bad depth unit " + std::to_string(unit_mm) + " mm");
  if (img.bit_depth != 16 || img.channels != 1)
    throw Error(path + ": " + what + " needs a 16-bit single-channel PNG, this one is " +
                std::to_string(img.bit_depth) + "-bit with " + std::to_string(img.channels) +
                " channel(s)");
  if (img.width != K.width || img.height != K.height)
    throw Error(path + ": image is " + std::to_string(img.width) + "x" +
                std::to_string(img.height) + " but the intrinsics are for " +
                std::to_string(K.width) + "x" + std::to_string(K.height));
  Frame f;
  f.resize(K);
  f.source = path;
  for (std::size_t i = 0; i < f.depth.size(); ++i)
    f.depth[i] = static_cast<float>(img.samples[i]) * unit_mm;
  return f;
}

}  // namespace ds

Frame read_png_depth(const std::string& path, const Intrinsics& K, float unit_mm) {
  ds::check_intrinsics(K, path);
  return ds::frame_from_gray16(read_png(path), path, K, unit_mm, "a depth PNG");
}

Intrinsics sr305_intrinsics() {
  return Intrinsics{476.007f, 476.007f, 313.683f, 242.755f, 640, 480};
}
Intrinsics hands17_intrinsics() {
  return Intrinsics{475.066f, 475.066f, 315.945f, 245.287f, 640, 480};
}

}  // namespace palmtree::train
