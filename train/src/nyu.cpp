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

std::vector<NyuLabels> read_nyu_labels(const std::string& path, bool skip_bad, std::size_t* skipped,
                                       const Intrinsics& K) {
  ds::check_intrinsics(K, path);
  const auto lines = ds::read_lines(path, ds::kMaxLabelBytes);
  std::vector<NyuLabels> out;
  std::vector<float> v;
  std::string what;
  std::size_t bad = 0;
  for (std::size_t ln = 0; ln < lines.size(); ++ln) {
    const std::string& l = lines[ln];
    if (ds::is_blank(l)) continue;
    NyuLabels lab;
    const char* s = l.c_str();
    // An optional leading name (not starting like a number).
    const std::size_t b = l.find_first_not_of(" \t");
    const char c0 = l[b];
    if (!((c0 >= '0' && c0 <= '9') || c0 == '-' || c0 == '+' || c0 == '.')) {
      const std::size_t e = l.find_first_of(" \t", b);
      lab.name = l.substr(b, e == std::string::npos ? std::string::npos : e - b);
      s = e == std::string::npos ? "" : l.c_str() + e;
    }
    bool ok = ds::parse_floats(s, v, &what);
    if (ok && v.size() != 3 * kNyuNumJoints) {
      what = "expected " + std::to_string(3 * kNyuNumJoints) + " values (14 joints x u v d), got " +
             std::to_string(v.size());
      ok = false;
    }
    for (int k = 0; ok && k < kNyuNumJoints; ++k) {
      lab.uvd[k] = Eigen::Vector3f(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
      if (!(lab.uvd[k].z() > 0.0f)) {
        what = "joint " + std::to_string(k) + " (" + kNyuJointNames[k] + ") has depth <= 0";
        ok = false;
      }
      // NYU: v = cy - fy y_nyu / z. Our frame has y down: y = (v - cy) z / fy = -y_nyu.
      lab.xyz[k] = K.backproject(lab.uvd[k].x(), lab.uvd[k].y(), lab.uvd[k].z());
    }
    if (!ok) {
      if (!skip_bad) throw Error(path + ": line " + std::to_string(ln + 1) + ": " + what);
      ++bad;
      continue;
    }
    out.push_back(std::move(lab));
  }
  if (skipped) *skipped = bad;
  return out;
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
