// Analytic depth scenes with exact normals for the normals tests.
#pragma once

#include <palmtree/normals.h>
#include <palmtree/types.h>

#include <Eigen/Geometry>
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

namespace palmtree::test {

struct Scene {
  Intrinsics K{};
  std::vector<float> depth;    // mm, 0 = none
  std::vector<float> normals;  // exact, toward the camera, 3 per pixel
  std::vector<std::uint8_t> mask;
  explicit Scene(Intrinsics k = Intrinsics::msra()) : K(k) {
    const std::size_t n = static_cast<std::size_t>(K.width) * K.height;
    depth.assign(n, 0.f);
    normals.assign(3 * n, 0.f);
    mask.assign(n, 0);
  }
  int W() const { return K.width; }
  int H() const { return K.height; }
  DepthView view() const { return DepthView{depth.data(), K}; }
  Eigen::Vector3f ray(int u, int v) const { return {(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.f}; }
  // Writes a surface point at depth z with normal n (turned toward the camera) if it is nearer
  // than what is there and `keep` holds for the pixel.
  void put(int u, int v, float z, Eigen::Vector3f n) {
    const std::size_t i = static_cast<std::size_t>(v) * W() + u;
    if (!(z > 0.f) || (depth[i] > 0.f && depth[i] <= z)) return;
    if (n.dot(ray(u, v)) > 0.f) n = -n;
    n.normalize();
    depth[i] = z;
    mask[i] = 1;
    normals[3 * i] = n.x();
    normals[3 * i + 1] = n.y();
    normals[3 * i + 2] = n.z();
  }
  // Plane through point c with normal n, restricted to pixels where inside(u, v).
  template <typename Pred>
  void plane(Eigen::Vector3f c, Eigen::Vector3f n, Pred inside) {
    n.normalize();
    for (int v = 0; v < H(); ++v)
      for (int u = 0; u < W(); ++u) {
        if (!inside(u, v)) continue;
        const Eigen::Vector3f d = ray(u, v);
        const float t = n.dot(c) / n.dot(d);
        if (t > 0.f) put(u, v, t, n);
      }
  }
  void sphere(Eigen::Vector3f c, float R) {
    for (int v = 0; v < H(); ++v)
      for (int u = 0; u < W(); ++u) {
        const Eigen::Vector3f d = ray(u, v);
        const float a = d.dot(d), b = -2.f * d.dot(c), cc = c.dot(c) - R * R;
        const float disc = b * b - 4.f * a * cc;
        if (disc < 0.f) continue;
        const float t = (-b - std::sqrt(disc)) / (2.f * a);
        put(u, v, t, t * d - c);
      }
  }
  void add_noise(float sigma, unsigned seed) {
    std::mt19937 rng(seed);
    std::normal_distribution<float> g(0.f, sigma);
    for (float& z : depth)
      if (z > 0.f) z += g(rng);
  }
};

// Unit plane normal tilted by `deg` about the y axis from facing the camera.
inline Eigen::Vector3f tilted(float deg, float about_x_deg = 0.f) {
  const float a = deg * float(M_PI) / 180.f, b = about_x_deg * float(M_PI) / 180.f;
  Eigen::Vector3f n(std::sin(a), 0.f, -std::cos(a));
  return Eigen::AngleAxisf(b, Eigen::Vector3f::UnitX()) * n;
}

inline float angle_deg(const float* a, const float* b) {
  const float d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const float la = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
  const float lb = std::sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
  float c = d / (la * lb);
  c = c > 1.f ? 1.f : (c < -1.f ? -1.f : c);
  return std::acos(c) * 180.f / float(M_PI);
}

}  // namespace palmtree::test
