// NYU hand pose reader: 8-bit RGB PNG with depth mm = (G << 8) | B; 14-joint uvd labels.
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>

#include "ds_util.h"

namespace palmtree::train {

namespace {

// Bones for drawing: tip -> mid -> palm centre (13); thumb tip -> mid -> root -> palm centre;
// palm 1 and palm 2 (the wrist side) -> palm centre.
constexpr std::array<int, kNyuNumJoints> kNyuParent = {1,  13, 3,  13, 5,  13, 7,
                                                       13, 9,  10, 13, 13, 13, -1};
constexpr std::array<int, kNyuNumJoints> kNyuFinger = {3, 3, 2, 2, 1, 1, 0, 0, 4, 4, 4, -1, -1, -1};
}  // namespace

namespace ds {
Frame frame_from_nyu_rgb(const PngImage& img, const std::string& path, const Intrinsics& K) {
  check_intrinsics(K, path);
  if (img.bit_depth != 8 || img.channels < 3)
    throw Error(path + ": an NYU frame needs an 8-bit RGB PNG, this one is " +
                std::to_string(img.bit_depth) + "-bit with " + std::to_string(img.channels) +
                " channel(s)");
  if (img.width != K.width || img.height != K.height)
    throw Error(path + ": image is " + std::to_string(img.width) + "x" +
                std::to_string(img.height) + " but the intrinsics are for " +
                std::to_string(K.width) + "x" + std::to_string(K.height));
  Frame f;
  f.resize(K);
  f.source = path;
  const std::size_t c = static_cast<std::size_t>(img.channels);
  for (std::size_t i = 0; i < f.depth.size(); ++i) {
    const unsigned g = img.samples[i * c + 1], b = img.samples[i * c + 2];
    f.depth[i] = static_cast<float>((g << 8) | b);
  }
  return f;
}
}  // namespace ds

Frame read_nyu_depth(const std::string& path, const Intrinsics& K) {
  ds::check_intrinsics(K, path);
  return ds::frame_from_nyu_rgb(read_png(path), path, K);
}

// NYU: v = cy - fy y_nyu / z. Our frame has y down: y = (v - cy) z / fy = -y_nyu, which is
// what the back-projection of the uvd gives.
std::vector<NyuLabels> read_nyu_labels(const std::string& path, bool skip_bad, std::size_t* skipped,
                                       const Intrinsics& K) {
  return ds::read_uvd_labels<NyuLabels>(path, skip_bad, skipped, K, /*name_required=*/false,
                                        kNyuJointNames);
}

Keypoints nyu_keypoints(const NyuLabels& labels) {
  Keypoints k;
  k.dataset = "nyu";
  for (int j = 0; j < kNyuNumJoints; ++j) {
    k.uvd.push_back(labels.uvd[j]);
    k.xyz.push_back(labels.xyz[j]);
    k.parent.push_back(kNyuParent[j]);
    k.finger.push_back(kNyuFinger[j]);
    k.to_msra.push_back(kNyuToMsra[j]);
    k.names.push_back(kNyuJointNames[j]);
  }
  return k;
}

}  // namespace palmtree::train
