// The sensor family: post-processing of an exactly rendered frame (sensor_family.h).
#include <palmtree/train/sensor_family.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace palmtree::train {

namespace {

constexpr float kNearest = 1.0f;  // mm: no depth nearer than this

void drop(Frame& f, std::size_t k) {
  f.depth[k] = 0.0f;
  f.labels[k] = part::kNone;
  f.normals[3 * k] = f.normals[3 * k + 1] = f.normals[3 * k + 2] = 0.0f;
}

// A pixel that gains or moves its depth off any surface: label kClutter, no normal.
void set_flying(Frame& f, std::size_t k, float z) {
  f.depth[k] = z;
  f.labels[k] = part::kClutter;
  f.normals[3 * k] = f.normals[3 * k + 1] = f.normals[3 * k + 2] = 0.0f;
}

constexpr int kDu[4] = {1, -1, 0, 0};
constexpr int kDv[4] = {0, 0, 1, -1};

void tof(Frame& f, const SensorFamilyModel& m, Rng& rng) {
  const int W = f.K.width, H = f.K.height;
  const std::vector<float> z0 = f.depth;
  for (int v = 0; v < H; ++v) {
    for (int u = 0; u < W; ++u) {
      const std::size_t k = static_cast<std::size_t>(v) * W + u;
      const float zp = z0[k];
      // The nearest 4-neighbour more than edge_jump nearer (or, for a surface pixel, the
      // farthest one more than edge_jump farther / empty).
      float near = 0.0f, far = 0.0f;
      bool far_empty = false;
      for (int i = 0; i < 4; ++i) {
        const int uu = u + kDu[i], vv = v + kDv[i];
        if (uu < 0 || vv < 0 || uu >= W || vv >= H) continue;
        const float zq = z0[static_cast<std::size_t>(vv) * W + uu];
        if (zq <= 0.0f) {
          far_empty = true;
        } else if (zp > 0.0f && zq > zp + m.edge_jump) {
          far = std::max(far, zq);
        } else if (zq < (zp > 0.0f ? zp - m.edge_jump : 1e30f)) {
          near = near > 0.0f ? std::min(near, zq) : zq;
        }
      }
      if (zp > 0.0f && (far_empty || far > 0.0f)) {
        // Foreground edge pixel: it mixes with the background, or is eroded.
        if (rng.uniform() < m.fly_prob) {
          const float zb = far > 0.0f ? far : zp + rng.uniform(50.0f, 400.0f);
          set_flying(f, k, zp + rng.uniform(0.15f, 0.85f) * (zb - zp));
        } else if (m.erode) {
          drop(f, k);
        }
      } else if (near > 0.0f && rng.uniform() < 0.5f * m.fly_prob) {
        // Background (or empty) pixel beside a near edge.
        const float zb = zp > 0.0f ? zp : near + rng.uniform(50.0f, 400.0f);
        set_flying(f, k, near + rng.uniform(0.15f, 0.85f) * (zb - near));
      }
    }
  }
}

void shadows(Frame& f, const SensorFamilyModel& m) {
  // Projector at +x: the far surface on the -u side of a near edge is not lit over
  // f B (1 / z_near - 1 / z_far) pixels.
  const int W = f.K.width, H = f.K.height;
  const std::vector<float> z0 = f.depth;
  const float fb = f.K.fx * m.baseline;
  for (int v = 0; v < H; ++v) {
    const std::size_t row = static_cast<std::size_t>(v) * W;
    for (int u = 1; u < W; ++u) {
      const float zn = z0[row + u], zl = z0[row + u - 1];
      if (!(zn > 0.0f) || !(zl > zn + 10.0f)) continue;
      for (int k = 1; k <= 24 && u - k >= 0; ++k) {
        const float zf = z0[row + u - k];
        if (zf <= 0.0f) continue;
        if (zf <= zn + 10.0f) break;  // back on a near surface
        if (static_cast<float>(k) >= fb * (1.0f / zn - 1.0f / zf)) continue;
        drop(f, row + u - k);
      }
    }
  }
}

void holes(Frame& f, const SensorFamilyModel& m, Rng& rng) {
  const int W = f.K.width, H = f.K.height;
  std::vector<std::size_t> hand;
  for (std::size_t k = 0; k < f.depth.size(); ++k)
    if (part::is_hand(f.labels[k])) hand.push_back(k);
  for (int h = 0; h < m.holes; ++h) {
    std::size_t c;
    if (!hand.empty() && h % 2 == 0)
      c = hand[static_cast<std::size_t>(rng.below(static_cast<int>(hand.size())))];
    else
      c = static_cast<std::size_t>(rng.below(W * H));
    const int cu = static_cast<int>(c % W), cv = static_cast<int>(c / W);
    const float r = rng.uniform(1.0f, std::max(1.0f, m.hole_radius));
    const int ri = static_cast<int>(std::ceil(r));
    for (int dv = -ri; dv <= ri; ++dv)
      for (int du = -ri; du <= ri; ++du) {
        const int u = cu + du, v = cv + dv;
        if (u < 0 || v < 0 || u >= W || v >= H) continue;
        if (static_cast<float>(du * du + dv * dv) > r * r) continue;
        if (rng.uniform() < 0.8f || (du == 0 && dv == 0))
          drop(f, static_cast<std::size_t>(v) * W + u);
      }
  }
}

void smoothing(Frame& f, const SensorFamilyModel& m) {
  const int W = f.K.width, H = f.K.height, R = std::max(1, m.smooth_radius);
  const std::vector<float> z0 = f.depth;
  const float s = static_cast<float>(R) / 1.5f, inv2s2 = 0.5f / (s * s);
  std::vector<float> wts(static_cast<std::size_t>((2 * R + 1) * (2 * R + 1)));
  for (int dv = -R; dv <= R; ++dv)
    for (int du = -R; du <= R; ++du)
      wts[static_cast<std::size_t>((dv + R) * (2 * R + 1) + du + R)] =
          std::exp(-static_cast<float>(du * du + dv * dv) * inv2s2);
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const std::size_t k = static_cast<std::size_t>(v) * W + u;
      const float zp = z0[k];
      if (!(zp > 0.0f)) continue;
      float sw = 0.0f, sz = 0.0f;
      for (int dv = -R; dv <= R; ++dv) {
        const int vv = v + dv;
        if (vv < 0 || vv >= H) continue;
        for (int du = -R; du <= R; ++du) {
          const int uu = u + du;
          if (uu < 0 || uu >= W) continue;
          const float zq = z0[static_cast<std::size_t>(vv) * W + uu];
          if (!(zq > 0.0f) || std::fabs(zq - zp) > m.smooth_range) continue;
          const float w = wts[static_cast<std::size_t>((dv + R) * (2 * R + 1) + du + R)];
          sw += w;
          sz += w * zq;
        }
      }
      f.depth[k] = sz / sw;
    }
}

}  // namespace

std::string_view sensor_kind_name(SensorKind k) {
  switch (k) {
    case SensorKind::kGaussian:
      return "gaussian";
    case SensorKind::kKinectV1:
      return "kinect1";
    case SensorKind::kToF:
      return "tof";
    case SensorKind::kStructuredLight:
      return "structured-light";
    case SensorKind::kHoles:
      return "holes";
    case SensorKind::kSmoothing:
      return "smoothing";
  }
  return "?";
}

int sensor_kind_from_name(std::string_view name) {
  for (int k = 0; k < kNumSensorKinds; ++k)
    if (sensor_kind_name(static_cast<SensorKind>(k)) == name) return k;
  return -1;
}

SensorFamilyModel sample_sensor_family(Rng& rng, int forced_kind) {
  SensorFamilyModel m;
  m.kind = static_cast<SensorKind>(rng.below(kNumSensorKinds));
  if (forced_kind >= 0 && forced_kind < kNumSensorKinds)
    m.kind = static_cast<SensorKind>(forced_kind);
  // Gaussian sd at 500 mm, log-uniform: 0.05-2 mm for the Gaussian member, 0.05-0.5 mm under
  // the others.
  const float hi = m.kind == SensorKind::kGaussian ? 2.0f : 0.5f;
  m.sigma = 0.05f * std::pow(hi / 0.05f, rng.uniform());
  m.grazing_lo = rng.uniform(0.04f, 0.10f);
  m.grazing_hi = m.grazing_lo + rng.uniform(0.05f, 0.15f);
  m.disparity_sd = rng.uniform(0.0f, 0.25f);
  m.edge_jump = rng.uniform(15.0f, 40.0f);
  m.fly_prob = rng.uniform(0.2f, 0.8f);
  m.erode = rng.chance(0.7f);
  m.baseline = rng.uniform(40.0f, 80.0f);
  m.holes = 2 + rng.below(14);
  m.hole_radius = rng.uniform(1.5f, 4.5f);
  m.smooth_radius = 1 + rng.below(2);
  m.smooth_range = rng.uniform(3.0f, 10.0f);
  m.quantum = rng.chance(0.5f) ? 1.0f : 0.125f;
  return m;
}

void apply_sensor_family(Frame& f, const SensorFamilyModel& m, std::uint64_t seed) {
  const int W = f.K.width, H = f.K.height;
  const std::size_t N = static_cast<std::size_t>(W) * H;
  if (f.depth.size() != N) throw Error("apply_sensor_family: depth size does not match K");
  if (f.labels.size() != N) {
    f.labels.assign(N, part::kNone);
    for (std::size_t k = 0; k < N; ++k)
      if (f.depth[k] > 0.0f) f.labels[k] = part::kClutter;
  }
  if (f.normals.size() != 3 * N) f.normals.assign(3 * N, 0.0f);
  Rng rng(seed, 0x5e75f4);
  // Grazing-angle losses and Gaussian noise (not for the Kinect member: its noise is in
  // disparity).
  const bool gauss = m.kind != SensorKind::kKinectV1 && m.sigma > 0.0f;
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const std::size_t k = static_cast<std::size_t>(v) * W + u;
      float z = f.depth[k];
      if (!(z > 0.0f)) continue;
      const Eigen::Vector3f n(f.normals[3 * k], f.normals[3 * k + 1], f.normals[3 * k + 2]);
      if (m.grazing_hi > 0.0f && n.squaredNorm() > 0.5f) {
        const Eigen::Vector3f d((u - f.K.cx) / f.K.fx, (v - f.K.cy) / f.K.fy, 1.0f);
        const float c = std::fabs(n.dot(d)) / d.norm();
        if (c < m.grazing_lo ||
            (c < m.grazing_hi &&
             rng.uniform() < (m.grazing_hi - c) / std::max(1e-6f, m.grazing_hi - m.grazing_lo))) {
          drop(f, k);
          continue;
        }
      }
      if (gauss) {
        const float q = z * (1.0f / 500.0f);
        z += m.sigma * (0.5f + 0.5f * q * q) * rng.normal();
        if (z <= kNearest)
          drop(f, k);
        else
          f.depth[k] = z;
      }
    }
  switch (m.kind) {
    case SensorKind::kGaussian:
      break;
    case SensorKind::kKinectV1:
      for (std::size_t k = 0; k < N; ++k) {
        if (!(f.depth[k] > 0.0f)) continue;
        const float d = std::round(m.disparity_const / f.depth[k] + m.disparity_sd * rng.normal());
        if (d < 1.0f) {
          drop(f, k);
          continue;
        }
        f.depth[k] = m.disparity_const / d;
      }
      break;
    case SensorKind::kToF:
      tof(f, m, rng);
      break;
    case SensorKind::kStructuredLight:
      shadows(f, m);
      break;
    case SensorKind::kHoles:
      holes(f, m, rng);
      break;
    case SensorKind::kSmoothing:
      smoothing(f, m);
      if (m.quantum > 0.0f)
        for (std::size_t k = 0; k < N; ++k) {
          if (!(f.depth[k] > 0.0f)) continue;
          const float z = std::round(f.depth[k] / m.quantum) * m.quantum;
          if (z <= kNearest)
            drop(f, k);
          else
            f.depth[k] = z;
        }
      break;
  }
}

}  // namespace palmtree::train
