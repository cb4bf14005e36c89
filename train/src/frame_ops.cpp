#include <palmtree/train/frame_ops.h>

#include <algorithm>
#include <vector>

namespace palmtree::train {

namespace {
Frame rotate_once(const Frame& f) {
  const int W = f.width(), H = f.height();
  Frame r;
  r.source = f.source;
  r.K = Intrinsics{f.K.fy, f.K.fx, static_cast<float>(H - 1) - f.K.cy, f.K.cx, H, W};
  r.depth.assign(f.depth.size(), 0.f);
  if (!f.normals.empty()) r.normals.assign(f.normals.size(), 0.f);
  if (!f.labels.empty()) r.labels.assign(f.labels.size(), 0);
  // Pixel (u, v) -> (u', v') = (H - 1 - v, u); the new image is H wide, W tall.
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const std::size_t s = static_cast<std::size_t>(v) * W + u;
      const std::size_t d = static_cast<std::size_t>(u) * H + (H - 1 - v);
      r.depth[d] = f.depth[s];
      if (!f.labels.empty()) r.labels[d] = f.labels[s];
      if (!f.normals.empty()) {
        // (x, y, z) -> (-y, x, z): the camera-frame rotation matching the pixel map.
        r.normals[3 * d + 0] = -f.normals[3 * s + 1];
        r.normals[3 * d + 1] = f.normals[3 * s + 0];
        r.normals[3 * d + 2] = f.normals[3 * s + 2];
      }
    }
  r.has_joints = f.has_joints;
  for (int j = 0; j < kNumJoints; ++j)
    r.joints[j] = Eigen::Vector3f(-f.joints[j].y(), f.joints[j].x(), f.joints[j].z());
  return r;
}
}  // namespace

Frame rotate_frame_90(const Frame& f, int quarter_turns) {
  const int q = ((quarter_turns % 4) + 4) % 4;
  Frame r = f;
  for (int i = 0; i < q; ++i) r = rotate_once(r);
  return r;
}

DepthRepairCount repair_frame(const DepthRepair& p, Frame& f) {
  if (!p.enabled || f.depth.size() != static_cast<std::size_t>(f.width()) * f.height())
    return DepthRepairCount{};
  std::vector<float> rows(kRepairScratchRows * static_cast<std::size_t>(std::max(f.width(), 0)));
  return repair_depth(f.depth.data(), f.width(), f.height(), f.K.fx, p, rows.data());
}

}  // namespace palmtree::train
