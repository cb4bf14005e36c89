// NYU hand pose release labels: joint_data.mat (MATLAB v5 / v7.3, read with libmatio in the
// module libpalmtree-nyu-mat.so when the build found libmatio: train/module.h) and the NyuDataset
// folder reader (docs/datasets.md "NYU joint_data.mat").
#include <palmtree/train/datasets.h>
#include <palmtree/train/module.h>

#include <cmath>
#include <cstdio>
#include <filesystem>

#include "../modules/nyu_mat_module.h"
#include "ds_util.h"

namespace palmtree::train {
namespace fs = std::filesystem;

bool nyu_mat_supported() {
#ifdef PALMTREE_HAVE_MATIO
  return true;
#else
  return false;
#endif
}

std::vector<std::array<Eigen::Vector3f, kNyuMatJoints>> read_nyu_joint_data(const std::string& path,
                                                                            int kinect) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw Error(path + ": no such file");
#ifndef PALMTREE_HAVE_MATIO
  (void)kinect;
  throw Error(path + ": this palmtree was built without libmatio, so NYU .mat files cannot be " +
              "read (install libmatio-dev and reconfigure)");
#else
  std::string error;
  const auto read =
      reinterpret_cast<NyuMatReadFn>(module_symbol(kNyuMatModule, kNyuMatReadSymbol, &error));
  if (!read) throw Error(path + ": " + error);
  std::vector<float> uvd;
  std::size_t frames = 0;
  if (!read(path.c_str(), kinect, &uvd, &frames, &error)) throw Error(error);
  std::vector<std::array<Eigen::Vector3f, kNyuMatJoints>> out(frames);
  for (std::size_t f = 0; f < frames; ++f)
    for (int j = 0; j < kNyuMatJoints; ++j)
      out[f][static_cast<std::size_t>(j)] =
          Eigen::Vector3f::Map(uvd.data() + (f * kNyuMatJoints + static_cast<std::size_t>(j)) * 3);
  return out;
#endif
}

Joints nyu_mat_to_msra(const std::array<Eigen::Vector3f, kNyuMatJoints>& uvd, const Intrinsics& K) {
  Joints j{};
  auto xyz = [&](int n) { return K.backproject(uvd[n].x(), uvd[n].y(), uvd[n].z()); };
  for (int m = 0; m < kNumJoints; ++m) {
    const int n = kNyuMatToMsra[static_cast<std::size_t>(m)];
    j[m] = n >= 0 ? xyz(n) : Eigen::Vector3f(0.5f * (xyz(kNyuMatPalm1) + xyz(kNyuMatPalm2)));
  }
  return j;
}

NyuDataset::NyuDataset(const std::string& dir, const Intrinsics& K) : dir_(dir), K_(K) {
  ds::check_intrinsics(K_, dir);
  const std::string mp = dir + "/joint_data.mat";
  const auto uvd = read_nyu_joint_data(mp, 0);
  joints_.reserve(uvd.size());
  for (const auto& u : uvd) joints_.push_back(nyu_mat_to_msra(u, K_));
  if (joints_.empty()) throw Error(mp + ": joint_uvd has no frames");
}

Frame NyuDataset::load(std::size_t i) const {
  if (i >= joints_.size())
    throw Error(dir_ + ": frame " + std::to_string(i) + " out of range (" +
                std::to_string(joints_.size()) + " frames)");
  char name[48];
  std::snprintf(name, sizeof name, "depth_1_%07zu.png", i + 1);
  Frame f = read_nyu_depth(dir_ + "/" + name, K_);
  f.has_joints = true;
  f.joints = joints_[i];
  return f;
}

}  // namespace palmtree::train
