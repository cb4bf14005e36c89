// The interface of libpalmtree-nyu-mat.so (train/modules/nyu_mat_module.cpp), the libmatio side
// of NYU's joint_data.mat reader (train/src/nyu_mat.cpp loads it: train/module.h).
#pragma once

#include <string>
#include <vector>

// The module's file name and its one entry point.
inline constexpr const char* kNyuMatModule = "libpalmtree-nyu-mat.so";
inline constexpr const char* kNyuMatReadSymbol = "palmtree_nyu_mat_read";

// Reads joint_uvd of Kinect `kinect` (0-based) from the NYU joint_data.mat at `path` and checks
// that joint_xyz reads whole too. On success returns 1 with *frames frames of 36 x 3 floats
// (u, v, depth) in *uvd, frame after frame; otherwise returns 0 with *error, a message that
// starts with the path. Throws nothing.
using NyuMatReadFn = int (*)(const char* path, int kinect, std::vector<float>* uvd,
                             std::size_t* frames, std::string* error);
