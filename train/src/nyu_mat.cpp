// NYU hand pose release labels: joint_data.mat (MATLAB v5 / v7.3, read with libmatio when the
// build found it) and the NyuDataset folder reader (docs/datasets.md "NYU joint_data.mat").
#include <palmtree/train/datasets.h>

#include <cmath>
#include <cstdio>
#include <filesystem>

#include "ds_util.h"

#ifdef PALMTREE_HAVE_MATIO
#include <matio.h>
#endif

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
  mat_t* mat = Mat_Open(path.c_str(), MAT_ACC_RDONLY);
  if (!mat) throw Error(path + ": not a readable MATLAB .mat file (corrupted or truncated?)");
  struct Closer {
    mat_t* m;
    matvar_t* v = nullptr;
    ~Closer() {
      if (v) Mat_VarFree(v);
      Mat_Close(m);
    }
  } closer{mat};
  matvar_t* var = Mat_VarRead(mat, "joint_uvd");
  closer.v = var;
  if (!var)
    throw Error(path + ": no readable variable joint_uvd (corrupted or truncated .mat file, or " +
                "not an NYU joint_data.mat)");
  if (var->rank != 4 || var->isComplex || !var->data)
    throw Error(path + ": joint_uvd must be a real 4-D array [kinects x frames x 36 x 3], it has " +
                std::to_string(var->rank) + " dimension(s)");
  const std::size_t nk = var->dims[0], nf = var->dims[1], nj = var->dims[2], nc = var->dims[3];
  if (nj != static_cast<std::size_t>(kNyuMatJoints) || nc != 3)
    throw Error(path + ": joint_uvd is " + std::to_string(nk) + "x" + std::to_string(nf) + "x" +
                std::to_string(nj) + "x" + std::to_string(nc) +
                ", expected kinects x frames x 36 x 3");
  if (kinect < 0 || static_cast<std::size_t>(kinect) >= nk)
    throw Error(path + ": kinect " + std::to_string(kinect + 1) + " asked for, joint_uvd has " +
                std::to_string(nk));
  const std::size_t total = nk * nf * nj * nc;
  std::size_t elem = 0;
  if (var->class_type == MAT_C_DOUBLE)
    elem = sizeof(double);
  else if (var->class_type == MAT_C_SINGLE)
    elem = sizeof(float);
  else
    throw Error(path + ": joint_uvd must hold double or single values");
  if (var->nbytes / elem < total)
    throw Error(path + ": joint_uvd holds " + std::to_string(var->nbytes) + " bytes, its shape " +
                "needs " + std::to_string(total * elem) + " (truncated?)");
  auto at = [&](std::size_t k, std::size_t f, std::size_t j, std::size_t c) {
    const std::size_t i = k + nk * (f + nf * (j + nj * c));  // MATLAB column-major
    return elem == sizeof(double) ? static_cast<double*>(var->data)[i]
                                  : static_cast<double>(static_cast<float*>(var->data)[i]);
  };
  std::vector<std::array<Eigen::Vector3f, kNyuMatJoints>> out(nf);
  const auto k = static_cast<std::size_t>(kinect);
  for (std::size_t f = 0; f < nf; ++f)
    for (std::size_t j = 0; j < nj; ++j) {
      for (std::size_t c = 0; c < 3; ++c) {
        const double v = at(k, f, j, c);
        if (!std::isfinite(v))
          throw Error(path + ": joint_uvd frame " + std::to_string(f + 1) + " joint " +
                      std::to_string(j + 1) + " is not finite");
        out[f][j][static_cast<int>(c)] = static_cast<float>(v);
      }
      if (!(out[f][j].z() > 0.0f))
        throw Error(path + ": joint_uvd frame " + std::to_string(f + 1) + " joint " +
                    std::to_string(j + 1) + " has depth <= 0");
    }
  // NYU's file holds joint_uvd, then joint_xyz (and joint_names): joint_xyz must read whole
  // too, or a file cut after joint_uvd would pass for a good one.
  if (matvar_t* xyz = Mat_VarRead(mat, "joint_xyz")) {
    Mat_VarFree(xyz);
  } else {
    throw Error(path + ": no readable variable joint_xyz (a truncated or corrupted .mat file, or " +
                "not an NYU joint_data.mat)");
  }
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
