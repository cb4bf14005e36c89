// ICVL reader: 16-bit PNG depth in mm, label lines `name u1 v1 d1 ... u16 v16 d16`.
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>

#include <filesystem>

#include "ds_util.h"

namespace palmtree::train {
namespace fs = std::filesystem;

namespace {

// ICVL bones: palm centre is the root of every finger root; then root -> mid -> tip.
constexpr std::array<int, kIcvlNumJoints> kIcvlParent = {-1, 0, 1, 2,  0,  4, 5,  0,
                                                         7,  8, 0, 10, 11, 0, 13, 14};
// ICVL finger order is thumb, index, middle, ring, pinky; MSRA's is index .. little, thumb.
constexpr std::array<int, kIcvlNumJoints> kIcvlFinger = {-1, 4, 4, 4, 0, 0, 0, 1,
                                                         1,  1, 2, 2, 2, 3, 3, 3};
}  // namespace

Frame read_icvl_depth(const std::string& path, const Intrinsics& K) {
  return ds::frame_from_gray16(read_png(path), path, K, 1.0f, "an ICVL frame");
}

std::vector<IcvlLabel> read_icvl_labels(const std::string& path, bool skip_bad,
                                        std::size_t* skipped, const Intrinsics& K) {
  return ds::read_uvd_labels<IcvlLabel>(path, skip_bad, skipped, K, /*name_required=*/true,
                                        kIcvlJointNames);
}

Keypoints icvl_keypoints(const IcvlLabel& label) {
  Keypoints k;
  k.dataset = "icvl";
  for (int j = 0; j < kIcvlNumJoints; ++j) {
    k.uvd.push_back(label.uvd[j]);
    k.xyz.push_back(label.xyz[j]);
    k.parent.push_back(kIcvlParent[j]);
    k.finger.push_back(kIcvlFinger[j]);
    k.to_msra.push_back(kIcvlToMsra[j]);
    k.names.push_back(kIcvlJointNames[j]);
  }
  return k;
}

IcvlSequence::IcvlSequence(const std::string& labels_file, std::string depth_dir, ReadOptions opts)
    : depth_dir_(std::move(depth_dir)), opts_(opts) {
  if (depth_dir_.empty()) depth_dir_ = (fs::path(labels_file).parent_path() / "Depth").string();
  labels_ = read_icvl_labels(labels_file, opts_.skip_bad, &skipped_open_, opts_.K);
}

Frame IcvlSequence::load(std::size_t i) const {
  if (i >= labels_.size())
    throw Error(depth_dir_ + ": ICVL frame " + std::to_string(i) + " out of range (" +
                std::to_string(labels_.size()) + " frames)");
  return read_icvl_depth((fs::path(depth_dir_) / labels_[i].name).string(), opts_.K);
}

bool IcvlSequence::try_load(std::size_t i, Frame& out) const {
  if (!opts_.skip_bad) {
    out = load(i);
    return true;
  }
  try {
    out = load(i);
    return true;
  } catch (const Error&) {
    ++skipped_load_;
    return false;
  }
}

}  // namespace palmtree::train
