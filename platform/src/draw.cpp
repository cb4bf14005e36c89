// Visualisation helpers (see draw.h).
#include <palmtree/platform/draw.h>
#include <palmtree/train/png_io.h>

#include <algorithm>
#include <cmath>

namespace palmtree::platform {

namespace {

using Rgb = std::array<std::uint8_t, 3>;
constexpr Rgb kBlack = {0, 0, 0};

// Warm to cool ramp: red, orange, yellow, green, cyan, blue.
Rgb ramp(float t) {
  static constexpr float stops[6][3] = {{230, 30, 20}, {255, 140, 0}, {240, 230, 40},
                                        {60, 200, 90}, {0, 170, 230}, {40, 50, 200}};
  t = std::clamp(t, 0.0f, 1.0f) * 5.0f;
  const int i = std::min(4, static_cast<int>(t));
  const float a = t - static_cast<float>(i);
  Rgb c;
  for (int k = 0; k < 3; ++k)
    c[k] = static_cast<std::uint8_t>(std::lround(stops[i][k] * (1 - a) + stops[i + 1][k] * a));
  return c;
}

// Liang-Barsky clip of the segment to [0, w-1] x [0, h-1]. False when nothing is left.
bool clip(float& u0, float& v0, float& u1, float& v1, float w, float h) {
  if (!(std::isfinite(u0) && std::isfinite(v0) && std::isfinite(u1) && std::isfinite(v1)))
    return false;
  const double du = static_cast<double>(u1) - u0, dv = static_cast<double>(v1) - v0;
  double t0 = 0.0, t1 = 1.0;
  const double p[4] = {-du, du, -dv, dv};
  const double q[4] = {static_cast<double>(u0), w - 1.0 - u0, static_cast<double>(v0),
                       h - 1.0 - v0};
  for (int i = 0; i < 4; ++i) {
    if (p[i] == 0.0) {
      if (q[i] < 0.0) return false;
      continue;
    }
    const double r = q[i] / p[i];
    if (p[i] < 0.0)
      t0 = std::max(t0, r);
    else
      t1 = std::min(t1, r);
    if (t0 > t1) return false;
  }
  const float a0 = static_cast<float>(u0 + t0 * du), b0 = static_cast<float>(v0 + t0 * dv);
  const float a1 = static_cast<float>(u0 + t1 * du), b1 = static_cast<float>(v0 + t1 * dv);
  u0 = a0, v0 = b0, u1 = a1, v1 = b1;
  return true;
}

// Projects p into img (K may be for a different size: scaled). False when not drawable.
bool project(const Intrinsics& K, const RgbImage& img, const Eigen::Vector3f& p, float& u,
             float& v) {
  if (!p.allFinite() || p.z() <= 1e-3f) return false;
  const Eigen::Vector2f uv = K.project(p);
  const float sx = K.width > 0 ? static_cast<float>(img.width) / static_cast<float>(K.width) : 1;
  const float sy = K.height > 0 ? static_cast<float>(img.height) / static_cast<float>(K.height) : 1;
  u = (uv.x() + 0.5f) * sx - 0.5f;
  v = (uv.y() + 0.5f) * sy - 0.5f;
  return std::isfinite(u) && std::isfinite(v) && std::fabs(u) < 1e6f && std::fabs(v) < 1e6f;
}

void draw_skeleton(RgbImage& img, const Intrinsics& K, const std::vector<Eigen::Vector3f>& pts,
                   const std::vector<int>& parent, const std::vector<int>& finger) {
  const int n = static_cast<int>(pts.size());
  std::vector<float> us(n), vs(n);
  std::vector<char> ok(n);
  for (int j = 0; j < n; ++j) ok[j] = project(K, img, pts[j], us[j], vs[j]);
  const int th = std::max(1, std::min(img.width, img.height) / 240);
  // Black outline first, so the bones stand out on any part of the colour map.
  for (int pass = 0; pass < 2; ++pass)
    for (int j = 0; j < n; ++j) {
      const int p = parent[j];
      if (p < 0 || p >= n || !ok[j] || !ok[p]) continue;
      if (pass == 0)
        draw_line(img, us[p], vs[p], us[j], vs[j], kBlack, th + 2);
      else
        draw_line(img, us[p], vs[p], us[j], vs[j], finger_colour(finger[j]), th);
    }
  for (int j = 0; j < n; ++j)
    if (ok[j]) draw_dot(img, us[j], vs[j], 1 + 2 * th, finger_colour(finger[j]));
}

}  // namespace

void RgbImage::set(int u, int v, std::array<std::uint8_t, 3> c) {
  if (u < 0 || v < 0 || u >= width || v >= height) return;
  const std::size_t i = (static_cast<std::size_t>(v) * width + u) * 3;
  rgb[i] = c[0], rgb[i + 1] = c[1], rgb[i + 2] = c[2];
}

std::array<std::uint8_t, 3> RgbImage::at(int u, int v) const {
  if (u < 0 || v < 0 || u >= width || v >= height) return kBlack;
  const std::size_t i = (static_cast<std::size_t>(v) * width + u) * 3;
  return {rgb[i], rgb[i + 1], rgb[i + 2]};
}

RgbImage colour_depth(const DepthView& depth, const DepthColourOptions& opts,
                      std::array<float, 2>* range_out) {
  const int W = depth.width(), H = depth.height();
  RgbImage img(W, H);
  if (!depth.depth || W <= 0 || H <= 0) return img;
  const std::size_t n = static_cast<std::size_t>(W) * H;
  float lo = opts.near_mm, hi = opts.far_mm;
  if (!(lo > 0.0f) || !(hi > 0.0f)) {
    std::vector<float> valid;
    valid.reserve(n);
    for (std::size_t i = 0; i < n; ++i)
      if (depth.depth[i] > 0.0f && std::isfinite(depth.depth[i])) valid.push_back(depth.depth[i]);
    if (!valid.empty()) {
      auto pct = [&](float q) {
        const std::size_t k = static_cast<std::size_t>(std::clamp(q, 0.0f, 100.0f) / 100.0f *
                                                       static_cast<float>(valid.size() - 1));
        std::nth_element(valid.begin(), valid.begin() + static_cast<std::ptrdiff_t>(k),
                         valid.end());
        return valid[k];
      };
      if (!(lo > 0.0f)) lo = pct(opts.low_percentile);
      if (!(hi > 0.0f)) hi = pct(opts.high_percentile);
    }
  }
  if (!(hi > lo)) hi = lo + 1.0f;
  if (range_out) *range_out = {lo, hi};
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const float d = depth.at(u, v);
      if (d > 0.0f && std::isfinite(d)) img.set(u, v, ramp((d - lo) / (hi - lo)));
    }
  return img;
}

std::array<std::uint8_t, 3> finger_colour(int finger) {
  switch (finger) {
    case kIndex:
      return {40, 255, 40};
    case kMiddle:
      return {255, 255, 40};
    case kRing:
      return {40, 255, 255};
    case kLittle:
      return {255, 60, 255};
    case kThumb:
      return {255, 150, 40};
    default:
      return {255, 255, 255};
  }
}

void draw_line(RgbImage& img, float u0, float v0, float u1, float v1, std::array<std::uint8_t, 3> c,
               int thickness) {
  if (img.width <= 0 || img.height <= 0) return;
  if (!clip(u0, v0, u1, v1, static_cast<float>(img.width), static_cast<float>(img.height))) return;
  const int steps =
      static_cast<int>(std::ceil(std::max(std::fabs(u1 - u0), std::fabs(v1 - v0)))) + 1;
  const int r0 = -(thickness - 1) / 2, r1 = thickness / 2;
  for (int s = 0; s <= steps; ++s) {
    const float t = static_cast<float>(s) / static_cast<float>(steps);
    const int u = static_cast<int>(std::lround(u0 + t * (u1 - u0)));
    const int v = static_cast<int>(std::lround(v0 + t * (v1 - v0)));
    for (int dv = r0; dv <= r1; ++dv)
      for (int du = r0; du <= r1; ++du) img.set(u + du, v + dv, c);
  }
}

void draw_dot(RgbImage& img, float u, float v, int radius, std::array<std::uint8_t, 3> c) {
  if (!std::isfinite(u) || !std::isfinite(v) || std::fabs(u) > 1e6f || std::fabs(v) > 1e6f) return;
  const int cu = static_cast<int>(std::lround(u)), cv = static_cast<int>(std::lround(v));
  const int R = radius + 1;
  for (int dv = -R; dv <= R; ++dv)
    for (int du = -R; du <= R; ++du) {
      const int r2 = du * du + dv * dv;
      if (r2 <= radius * radius)
        img.set(cu + du, cv + dv, c);
      else if (r2 <= R * R)
        img.set(cu + du, cv + dv, kBlack);
    }
}

void draw_joints(RgbImage& img, const Intrinsics& K, const Joints& joints) {
  std::vector<Eigen::Vector3f> pts(joints.begin(), joints.end());
  std::vector<int> parent(kJointParent.begin(), kJointParent.end());
  std::vector<int> finger(kNumJoints, -1);
  for (int j = 1; j < kNumJoints; ++j) finger[j] = (j - 1) / 4;
  draw_skeleton(img, K, pts, parent, finger);
}

void draw_keypoints(RgbImage& img, const Intrinsics& K, const train::Keypoints& kp) {
  std::vector<int> parent = kp.parent, finger = kp.finger;
  parent.resize(kp.xyz.size(), -1);
  finger.resize(kp.xyz.size(), -1);
  draw_skeleton(img, K, kp.xyz, parent, finger);
}

RgbImage draw_normals(const std::vector<float>& normals, int width, int height) {
  RgbImage img(std::max(0, width), std::max(0, height));
  const std::size_t n = static_cast<std::size_t>(img.width) * img.height;
  if (normals.size() < 3 * n) return img;
  for (std::size_t i = 0; i < n; ++i) {
    const float x = normals[3 * i], y = normals[3 * i + 1], z = normals[3 * i + 2];
    if (x == 0.0f && y == 0.0f && z == 0.0f) continue;
    const float c[3] = {x, y, z};
    for (int k = 0; k < 3; ++k) {
      const float t = std::isfinite(c[k]) ? std::clamp((c[k] + 1.0f) * 0.5f, 0.0f, 1.0f) : 0.0f;
      img.rgb[3 * i + k] = static_cast<std::uint8_t>(std::lround(t * 255.0f));
    }
  }
  return img;
}

void write_png(const std::string& path, const RgbImage& img) {
  train::write_png_rgb8(path, img.width, img.height, img.rgb);
}

}  // namespace palmtree::platform
