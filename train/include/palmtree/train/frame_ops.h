// Whole-frame transforms used by evaluation and tests.
#pragma once

#include <palmtree/depth_repair.h>
#include <palmtree/train/frame.h>

namespace palmtree::train {

// Rotates a frame by quarter_turns x 90 degrees about the optical axis (clockwise in the
// image, i.e. positive about camera +z). Depth, normals, labels, joints and the intrinsics are
// rotated together so that the point cloud is rotated exactly: a pixel (u, v) of a W x H frame
// goes to (H - 1 - v, u) per turn, cx' = H - 1 - cy, cy' = cx, fx and fy swap.
Frame rotate_frame_90(const Frame& f, int quarter_turns);

// The runtime's depth repair (depth_repair.h; PosePipeline and Estimator apply it to a copy of
// each frame) on the frame's depth in place, for the trainers; nothing when p is disabled.
// Labels and normals keep their pixels.
DepthRepairCount repair_frame(const DepthRepair& p, Frame& f);

}  // namespace palmtree::train
