// libpalmtree-nyu-mat.so: NYU's joint_data.mat (MATLAB v5 / v7.3) read with libmatio. A module of
// its own so that only the commands that read one load libmatio and HDF5 (train/module.h).
#include <matio.h>

#include <cmath>
#include <cstddef>
#include <new>
#include <type_traits>

#include "nyu_mat_module.h"

namespace {

constexpr std::size_t kJoints = 36;

int read(const std::string& path, int kinect, std::vector<float>& out, std::size_t& frames,
         std::string& error) {
  auto fail = [&](const std::string& msg) {
    error = path + ": " + msg;
    return 0;
  };
  mat_t* mat = Mat_Open(path.c_str(), MAT_ACC_RDONLY);
  if (!mat) return fail("not a readable MATLAB .mat file (corrupted or truncated?)");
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
    return fail(
        "no readable variable joint_uvd (corrupted or truncated .mat file, or not an NYU "
        "joint_data.mat)");
  if (var->rank != 4 || var->isComplex || !var->data)
    return fail("joint_uvd must be a real 4-D array [kinects x frames x 36 x 3], it has " +
                std::to_string(var->rank) + " dimension(s)");
  const std::size_t nk = var->dims[0], nf = var->dims[1], nj = var->dims[2], nc = var->dims[3];
  if (nj != kJoints || nc != 3)
    return fail("joint_uvd is " + std::to_string(nk) + "x" + std::to_string(nf) + "x" +
                std::to_string(nj) + "x" + std::to_string(nc) +
                ", expected kinects x frames x 36 x 3");
  if (kinect < 0 || static_cast<std::size_t>(kinect) >= nk)
    return fail("kinect " + std::to_string(kinect + 1) + " asked for, joint_uvd has " +
                std::to_string(nk));
  const std::size_t total = nk * nf * nj * nc;
  std::size_t elem = 0;
  if (var->class_type == MAT_C_DOUBLE)
    elem = sizeof(double);
  else if (var->class_type == MAT_C_SINGLE)
    elem = sizeof(float);
  else
    return fail("joint_uvd must hold double or single values");
  if (var->nbytes / elem < total)
    return fail("joint_uvd holds " + std::to_string(var->nbytes) + " bytes, its shape needs " +
                std::to_string(total * elem) + " (truncated?)");
  auto at = [&](std::size_t k, std::size_t f, std::size_t j, std::size_t c) {
    const std::size_t i = k + nk * (f + nf * (j + nj * c));  // MATLAB column-major
    return elem == sizeof(double) ? static_cast<double*>(var->data)[i]
                                  : static_cast<double>(static_cast<float*>(var->data)[i]);
  };
  out.assign(nf * kJoints * 3, 0.f);
  const auto k = static_cast<std::size_t>(kinect);
  for (std::size_t f = 0; f < nf; ++f)
    for (std::size_t j = 0; j < nj; ++j) {
      for (std::size_t c = 0; c < 3; ++c) {
        const double v = at(k, f, j, c);
        if (!std::isfinite(v))
          return fail("joint_uvd frame " + std::to_string(f + 1) + " joint " +
                      std::to_string(j + 1) + " is not finite");
        out[(f * kJoints + j) * 3 + c] = static_cast<float>(v);
      }
      if (!(out[(f * kJoints + j) * 3 + 2] > 0.0f))
        return fail("joint_uvd frame " + std::to_string(f + 1) + " joint " + std::to_string(j + 1) +
                    " has depth <= 0");
    }
  // NYU's file holds joint_uvd, then joint_xyz (and joint_names): joint_xyz must read whole
  // too, or a file cut after joint_uvd would pass for a good one.
  if (matvar_t* xyz = Mat_VarRead(mat, "joint_xyz")) {
    Mat_VarFree(xyz);
  } else {
    return fail(
        "no readable variable joint_xyz (a truncated or corrupted .mat file, or not an NYU "
        "joint_data.mat)");
  }
  frames = nf;
  return 1;
}

}  // namespace

extern "C" __attribute__((visibility("default"))) int palmtree_nyu_mat_read(const char* path,
                                                                            int kinect,
                                                                            std::vector<float>* uvd,
                                                                            std::size_t* frames,
                                                                            std::string* error) {
  try {
    return read(path, kinect, *uvd, *frames, *error);
  } catch (const std::bad_alloc&) {
    *error = std::string(path) + ": out of memory reading joint_uvd";
    return 0;
  }
}

// The entry point has the type the loader casts it to.
static_assert(std::is_same_v<decltype(&palmtree_nyu_mat_read), NyuMatReadFn>);
