// Sphere-mesh ray casting, sensor model, clutter and the synthetic frame generator.
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace palmtree::train {

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr float kDeg = 3.14159265358979f / 180.0f;
constexpr float kNear = 1.0f;  // mm: nothing is rendered nearer than this

using Eigen::Vector3f;

// ---- Prepared primitives (per-frame constants for the per-pixel tests) ---------------------

// Sub-surface codes stored per pixel to recover the normal.
enum Sub : std::uint8_t { kSphereA = 0, kSphereB = 1, kCone = 2, kFace = 3, kPlane = 4, kEll = 5 };

struct PillP {
  Vector3f c0, c1, w;
  float r0, r1, r0sq, r1sq;
  bool cone;      // false when one sphere contains the other
  float sa, ca2;  // sin(alpha), cos^2(alpha) of the tangent cone
  float h0, h1;   // axial range of the cone's lateral surface (from c0)
  float ca;
  float bound_sq;  // the pill lies within this squared distance of c0
};

PillP prepare(const Pill& p) {
  PillP q;
  q.c0 = p.a.c;
  q.c1 = p.b.c;
  q.r0 = p.a.r;
  q.r1 = p.b.r;
  q.r0sq = q.r0 * q.r0;
  q.r1sq = q.r1 * q.r1;
  const Vector3f axis = q.c1 - q.c0;
  const float L = axis.norm();
  q.cone = L > std::fabs(q.r0 - q.r1) + 1e-4f;
  q.w = q.cone ? Vector3f(axis / L) : Vector3f::UnitZ();
  q.sa = q.cone ? (q.r0 - q.r1) / L : 0.0f;
  q.ca2 = 1.0f - q.sa * q.sa;
  q.ca = std::sqrt(std::max(0.0f, q.ca2));
  q.bound_sq = std::max(q.r0, L + q.r1) * std::max(q.r0, L + q.r1);
  q.h0 = q.r0 * q.sa;
  q.h1 = L + q.r1 * q.sa;
  return q;
}

// Nearest entry of the ray (d, |d|^2 = a) into the pill; sub-surface in `sub`.
inline float hit_pill(const PillP& p, const Vector3f& d, float a, float inv_a, std::uint8_t& sub) {
  float best = kInf;
  // Sphere 0 and the cone, in coordinates centred on the foot of c0 on the ray.
  const float tr0 = d.dot(p.c0) * inv_a;
  const Vector3f e = tr0 * d - p.c0;
  const float ee = e.squaredNorm();
  if (ee > p.bound_sq) return best;  // the ray passes farther from c0 than any pill point
  if (ee <= p.r0sq) {
    const float t = tr0 - std::sqrt((p.r0sq - ee) * inv_a);
    if (t > kNear) {
      best = t;
      sub = kSphereA;
    }
  }
  {
    const float tr1 = d.dot(p.c1) * inv_a;
    const Vector3f e1 = tr1 * d - p.c1;
    const float ee1 = e1.squaredNorm();
    if (ee1 <= p.r1sq) {
      const float t = tr1 - std::sqrt((p.r1sq - ee1) * inv_a);
      if (t > kNear && t < best) {
        best = t;
        sub = kSphereB;
      }
    }
  }
  if (p.cone) {
    // Point s along the ray from the foot: q = s d + e (e . d = 0). Axial h = s dw + ew,
    // lateral surface: ca^2 (|q|^2 - h^2) = (r0 - sa h)^2 with r0 - sa h >= 0, h in [h0, h1].
    const float dw = d.dot(p.w);
    const float ew = e.dot(p.w);
    const float g0 = p.r0 - p.sa * ew;
    const float A = p.ca2 * (a - dw * dw) - p.sa * p.sa * dw * dw;
    const float B = 2.0f * dw * (p.sa * g0 - p.ca2 * ew);
    const float C = p.ca2 * (ee - ew * ew) - g0 * g0;
    if (std::fabs(A) > 1e-9f) {
      const float disc = B * B - 4.0f * A * C;
      if (disc >= 0.0f) {
        const float sq = std::sqrt(disc);
        const float inv2a = 0.5f / A;
        const float s1 = (-B - sq) * inv2a, s2 = (-B + sq) * inv2a;
        for (float s : {std::min(s1, s2), std::max(s1, s2)}) {
          const float t = tr0 + s;
          if (t <= kNear || t >= best) continue;
          const float h = s * dw + ew;
          if (h < p.h0 || h > p.h1 || p.r0 - p.sa * h < 0.0f) continue;
          best = t;
          sub = kCone;
          break;
        }
      }
    }
  }
  return best;
}

Vector3f pill_normal(const PillP& p, std::uint8_t sub, const Vector3f& x) {
  if (sub == kSphereA) return (x - p.c0).normalized();
  if (sub == kSphereB) return (x - p.c1).normalized();
  const Vector3f q = x - p.c0;
  const Vector3f radial = q - q.dot(p.w) * p.w;
  return (p.sa * p.w + p.ca * radial.normalized()).normalized();
}

struct TriP {
  Vector3f k1, k2, qvec, n;  // det = d.k1, u = d.k2 / det, v = d.qvec / det, t = T / det
  float T;
};

TriP prepare(const Triangle& tr) {
  const Vector3f e1 = tr.v[1] - tr.v[0], e2 = tr.v[2] - tr.v[0], tv = -tr.v[0];
  TriP q;
  q.k1 = e2.cross(e1);
  q.k2 = e2.cross(tv);
  q.qvec = tv.cross(e1);
  q.T = e2.dot(q.qvec);
  q.n = tr.n;
  return q;
}

inline float hit_tri(const TriP& p, const Vector3f& d) {
  const float det = d.dot(p.k1);
  if (std::fabs(det) < 1e-12f) return kInf;
  const float inv = 1.0f / det;
  const float u = d.dot(p.k2) * inv;
  if (u < 0.0f || u > 1.0f) return kInf;
  const float v = d.dot(p.qvec) * inv;
  if (v < 0.0f || u + v > 1.0f) return kInf;
  const float t = p.T * inv;
  return t > kNear ? t : kInf;
}

inline float hit_plane(const Plane& p, const Vector3f& d) {
  const float nd = p.n.dot(d);
  if (nd >= -1e-9f) return kInf;  // back-facing or parallel
  const float t = p.n.dot(p.q) / nd;
  return (t > kNear && t >= p.z_min) ? t : kInf;
}

// Ellipsoid: x = c + A u, |u| <= 1 (or, with half_length h > 0, u within 1 of the segment
// [-h, h] e_y). Minv = A^-1, G = A^-T A^-1 (normal direction G (x - c)).
struct EllP {
  Vector3f c;
  Eigen::Matrix3f Minv, G;
  float bound_sq;  // the ellipsoid lies within this squared distance of c
  bool capsule;    // h > 0: the unit-space pill `unit`, in coordinates w = u + A^-1 c = t A^-1 d
  PillP unit;
};

EllP prepare(const Ellipsoid& e) {
  EllP q{};  // value-initialised: unit (a PillP) is copied even when it is not a capsule
  q.c = e.c;
  q.Minv = e.axes.inverse();
  q.G = q.Minv.transpose() * q.Minv;
  // The largest semi-axis bounds |x - c| (Frobenius norm: any matrix).
  q.bound_sq = e.axes.squaredNorm();
  q.capsule = e.half_length > 0.0f;
  if (q.capsule) {
    const Vector3f w0 = q.Minv * e.c;
    q.unit = prepare(Pill{{w0 - Vector3f(0.0f, e.half_length, 0.0f), 1.0f},
                          {w0 + Vector3f(0.0f, e.half_length, 0.0f), 1.0f},
                          part::kNone});
  }
  return q;
}

// Nearest entry of the ray (d, 1 / |d|^2 = inv_a) into the ellipsoid, solved in unit-sphere
// coordinates centred on the foot of c on the ray (no cancellation at large depths); a capsule
// as the pill it is in unit space, along the ray m = A^-1 d (same ray parameter).
inline float hit_ell(const EllP& p, const Vector3f& d, float inv_a, std::uint8_t& sub) {
  if (p.capsule) {
    const Vector3f m = p.Minv * d;
    const float a = m.squaredNorm();
    return hit_pill(p.unit, m, a, 1.0f / a, sub);
  }
  sub = kEll;
  const float tr = d.dot(p.c) * inv_a;
  const Vector3f e = tr * d - p.c;
  if (e.squaredNorm() > p.bound_sq) return kInf;
  const Vector3f m = p.Minv * d, o = p.Minv * e;
  const float mm = m.squaredNorm(), b = m.dot(o), cc = o.squaredNorm() - 1.0f;
  const float disc = b * b - mm * cc;
  if (disc < 0.0f) return kInf;
  const float t = tr + (-b - std::sqrt(disc)) / mm;
  return t > kNear ? t : kInf;
}

Vector3f ell_normal(const EllP& p, std::uint8_t sub, float t, const Vector3f& d) {
  if (!p.capsule) return (p.G * (t * d - p.c)).normalized();
  // Unit-space normal of the pill, mapped by A^-T.
  return (p.Minv.transpose() * pill_normal(p.unit, sub, t * (p.Minv * d))).normalized();
}

// ---- Projected bounds ----------------------------------------------------------------------

struct Box {
  float u0, u1, v0, v1;
  void unite(const Box& b) {
    u0 = std::min(u0, b.u0);
    u1 = std::max(u1, b.u1);
    v0 = std::min(v0, b.v0);
    v1 = std::max(v1, b.v1);
  }
};

Box full_box(const Intrinsics& K) {
  return {0.0f, static_cast<float>(K.width - 1), 0.0f, static_cast<float>(K.height - 1)};
}

// Exact image extent of a sphere along one axis (x or y with z): tangent planes through the
// camera containing the other image axis.
bool sphere_extent(float x, float z, float r, float f, float c, float& lo, float& hi) {
  const float rho = std::sqrt(x * x + z * z);
  if (r >= rho * 0.999f) return false;
  const float th = std::atan2(x, z), dl = std::asin(r / rho);
  const float a = th - dl, b = th + dl;
  constexpr float kLimit = 1.55f;  // ~89 deg
  if (a <= -kLimit || b >= kLimit) return false;
  lo = f * std::tan(a) + c;
  hi = f * std::tan(b) + c;
  return true;
}

Box sphere_box(const Vector3f& c, float r, const Intrinsics& K) {
  Box b = full_box(K);
  if (c.z() - r <= kNear) return b;
  float lo, hi;
  if (sphere_extent(c.x(), c.z(), r, K.fx, K.cx, lo, hi)) {
    b.u0 = lo;
    b.u1 = hi;
  }
  if (sphere_extent(c.y(), c.z(), r, K.fy, K.cy, lo, hi)) {
    b.v0 = lo;
    b.v1 = hi;
  }
  return b;
}

Box tri_box(const Triangle& t, const Intrinsics& K) {
  Box b{kInf, -kInf, kInf, -kInf};
  for (const auto& v : t.v) {
    if (v.z() <= kNear) return full_box(K);
    const float u = K.fx * v.x() / v.z() + K.cx, w = K.fy * v.y() / v.z() + K.cy;
    b.unite({u, u, w, w});
  }
  return b;
}

// Image extent of the ellipsoid's camera-axis-aligned bounding box (half extents: the row norms
// of its axes).
Box ellipsoid_box(const Ellipsoid& e, const Intrinsics& K) {
  const Vector3f h = Vector3f(e.axes.row(0).norm(), e.axes.row(1).norm(), e.axes.row(2).norm()) +
                     e.half_length * e.axes.col(1).cwiseAbs();
  if (e.c.z() - h.z() <= kNear) return full_box(K);
  Box b{kInf, -kInf, kInf, -kInf};
  for (int i = 0; i < 8; ++i) {
    const Vector3f v = e.c + Vector3f((i & 1) ? h.x() : -h.x(), (i & 2) ? h.y() : -h.y(),
                                      (i & 4) ? h.z() : -h.z());
    const float u = K.fx * v.x() / v.z() + K.cx, w = K.fy * v.y() / v.z() + K.cy;
    b.unite({u, u, w, w});
  }
  return b;
}

// Integer pixel range [u0, u1] x [v0, v1] inside the image; false if empty.
bool clip(const Box& b, const Intrinsics& K, int& u0, int& u1, int& v0, int& v1) {
  if (!(b.u1 >= 0.0f) || !(b.v1 >= 0.0f) || !(b.u0 <= K.width - 1.0f) || !(b.v0 <= K.height - 1.0f))
    return false;
  u0 = std::max(0, static_cast<int>(std::floor(b.u0)));
  u1 = std::min(K.width - 1, static_cast<int>(std::ceil(b.u1)));
  v0 = std::max(0, static_cast<int>(std::floor(b.v0)));
  v1 = std::min(K.height - 1, static_cast<int>(std::ceil(b.v1)));
  return u0 <= u1 && v0 <= v1;
}

bool is_hand_or_forearm(std::uint8_t l) { return part::is_hand(l) || l == part::kForearm; }

}  // namespace

// ---- Scene ---------------------------------------------------------------------------------

bool Scene::add_wedge_faces(const Sphere& s0, const Sphere& s1, const Sphere& s2,
                            std::uint8_t label) {
  // Unit n with n . c_i + r_i equal for all i: n . e1 = r0 - r1, n . e2 = r0 - r2.
  const Vector3f e1 = s1.c - s0.c, e2 = s2.c - s0.c;
  const Vector3f m = e1.cross(e2);
  if (m.norm() < 1e-6f) return false;
  const double g11 = e1.dot(e1), g12 = e1.dot(e2), g22 = e2.dot(e2);
  const double b1 = s0.r - s1.r, b2 = s0.r - s2.r;
  const double det = g11 * g22 - g12 * g12;
  const double al = (b1 * g22 - b2 * g12) / det, be = (b2 * g11 - b1 * g12) / det;
  const Vector3f n0 = (static_cast<float>(al) * e1 + static_cast<float>(be) * e2);
  const float rest = 1.0f - n0.squaredNorm();
  if (rest <= 1e-6f) return false;
  const Vector3f mu = m.normalized();
  for (float sign : {1.0f, -1.0f}) {
    const Vector3f n = (n0 + sign * std::sqrt(rest) * mu).normalized();
    Triangle t;
    t.v = {s0.c + s0.r * n, s1.c + s1.r * n, s2.c + s2.r * n};
    t.n = n;
    t.label = label;
    triangles.push_back(t);
  }
  return true;
}

void Scene::add_wedge(const Sphere& s0, const Sphere& s1, const Sphere& s2, std::uint8_t label) {
  pills.push_back({s0, s1, label});
  pills.push_back({s1, s2, label});
  pills.push_back({s2, s0, label});
  add_wedge_faces(s0, s1, s2, label);
}

void Scene::append(const Scene& o) {
  pills.insert(pills.end(), o.pills.begin(), o.pills.end());
  triangles.insert(triangles.end(), o.triangles.begin(), o.triangles.end());
  planes.insert(planes.end(), o.planes.begin(), o.planes.end());
  ellipsoids.insert(ellipsoids.end(), o.ellipsoids.begin(), o.ellipsoids.end());
}

float Scene::max_z() const {
  float z = -kInf;
  for (const auto& p : pills) z = std::max({z, p.a.c.z() + p.a.r, p.b.c.z() + p.b.r});
  for (const auto& t : triangles)
    for (const auto& v : t.v) z = std::max(z, v.z());
  for (const auto& e : ellipsoids)
    z = std::max(z, e.c.z() + e.axes.row(2).norm() + e.half_length * std::fabs(e.axes(2, 1)));
  return z;
}

namespace {

// Forearm length after the cut that keeps a forearm pointing at the camera from swallowing the
// view: its end stays no nearer than half the wrist's depth (or 60 mm).
float forearm_cut_length(const HandShape& shape, const Eigen::Matrix3f& F,
                         const Eigen::Isometry3f& camera_from_hand) {
  const float r = shape.forearm_radius;
  float L = shape.forearm_length;
  const float z_wrist = camera_from_hand.translation().z();
  const float dz = (camera_from_hand.linear() * (F * Vector3f(0.0f, -1.0f, 0.0f))).z();
  const float z_floor = std::max(60.0f, 0.5f * z_wrist) + 1.2f * r;
  if (z_wrist + L * dz < z_floor && dz < 0.0f) L = std::max(0.0f, (z_floor - z_wrist) / dz);
  return L;
}

// Hand-local ellipsoid (centre, orthonormal frame, radii along its columns) to camera frame.
void add_ellipsoid(Scene& s, const Eigen::Isometry3f& T, const Vector3f& c,
                   const Eigen::Matrix3f& frame, const Vector3f& radii, std::uint8_t label) {
  // Built whole (GCC 12 at -O1 takes the default member initialisers for uninitialised).
  s.ellipsoids.push_back(
      Ellipsoid{T * c, Eigen::Matrix3f(T.linear() * frame * radii.asDiagonal()), label, 0.0f});
}

// An elliptic cylinder with half-ellipsoid caps (an Ellipsoid with half_length) along the
// forearm axis, spanning s0..s1 (mm from the wrist toward the elbow, caps included): section
// half-width a, half-thickness b, caps `cap` mm long.
void add_elliptic_arm(Scene& s, const Eigen::Isometry3f& T, const Eigen::Matrix3f& F, float s0,
                      float s1, float a, float b, float cap, std::uint8_t label) {
  const float len = s1 - s0;
  if (!(len > 1.0f)) return;
  cap = std::min(cap, 0.5f * len);
  s.ellipsoids.push_back(
      Ellipsoid{T * (F * Vector3f(0.0f, -0.5f * (s0 + s1), 0.0f)),
                Eigen::Matrix3f(T.linear() * F * Vector3f(a, cap, b).asDiagonal()), label,
                (0.5f * len - cap) / cap});
}

// Frame with columns (x, y, z) from a direction y and a hint for z.
Eigen::Matrix3f frame_from(const Vector3f& y, const Vector3f& z_hint) {
  const Vector3f yy = y.normalized();
  const Vector3f xx = yy.cross(z_hint).normalized();
  Eigen::Matrix3f M;
  M.col(0) = xx;
  M.col(1) = yy;
  M.col(2) = xx.cross(yy);
  return M;
}

}  // namespace

std::string_view surface_name(HandSurface s) {
  return s == HandSurface::kEllipsoid ? "ellipsoid" : "sphere";
}

Scene hand_scene_ellipsoid(const HandShape& shape, const HandPose& pose, const Eigen::Isometry3f& T,
                           bool forearm) {
  const Skeleton sk = forward_kinematics(shape, pose);
  Scene s;
  s.ellipsoids.reserve(64);
  const Eigen::Matrix3f I = Eigen::Matrix3f::Identity();
  for (int f = 0; f < kNumFingers; ++f) {
    const FingerShape& fs = shape.fingers[f];
    const bool thumb = f == kThumb;
    for (int b = 0; b < 3; ++b) {
      const Eigen::Matrix3f& B = sk.bone[3 * f + b];  // lateral, along, flexion (palmar)
      const std::uint8_t label = part::finger_bone(f, b);
      const Vector3f j0 = sk.joints[finger_joint(f, b)], j1 = sk.joints[finger_joint(f, b + 1)];
      const float r0 = fs.radius[b], r1 = fs.radius[b + 1];
      const float rm = thumb && b == 0 ? r1 : 0.5f * (r0 + r1);
      // The phalanx: spans its bone, reaching half a radius into each joint (the distal one to
      // half a tip radius past the TIP joint, where the sphere-mesh finger ends too).
      Vector3f p0 = j0 - 0.45f * rm * B.col(1), p1 = j1 + 0.45f * rm * B.col(1);
      if (b == 2) p1 = j1 + 0.5f * r1 * B.col(1);
      const float half = 0.5f * (p1 - p0).norm();
      add_ellipsoid(s, T, 0.5f * (p0 + p1), B, Vector3f(rm, half, (b == 2 ? 0.8f : 0.86f) * rm),
                    label);
      // The joint at the bone's start: wider than the sphere-mesh radius (a knuckle), a little
      // flattened dorsal-palmar. Fingers' MCP joints sit in the palm (label palm there).
      const float rj = thumb && b == 0 ? r1 : r0;
      if (!(thumb && b == 0))
        add_ellipsoid(s, T, j0, B, Vector3f(1.06f * rj, 1.25f * rj, 0.9f * rj), label);
      // Knuckle bumps on the dorsal side (-flexion) of the MCP and PIP (thumb: MCP).
      if ((!thumb && b <= 1) || (thumb && b == 1)) {
        const Eigen::Matrix3f& P = (b == 0) ? B : sk.bone[3 * f + b - 1];
        const Vector3f dorsal = -(B.col(2) + P.col(2)).normalized();
        add_ellipsoid(s, T, j0 + 0.56f * rj * dorsal, frame_from(B.col(1), -dorsal),
                      Vector3f(0.45f * rj, 0.5f * rj, 0.5f * rj), label);
      }
      // The nail: a thin flat ellipsoid raised on the distal phalanx's dorsal side.
      if (b == 2) {
        const float L = (j1 - j0).norm();
        add_ellipsoid(s, T, j0 + 0.66f * L * B.col(1) - 0.74f * rm * B.col(2), B,
                      Vector3f(0.6f * rm, 0.3f * L, 0.14f * rm), label);
      }
    }
    if (thumb) {
      // Thenar eminence: a large ellipsoid along the metacarpal, toward the palm and palmar.
      const Eigen::Matrix3f& B = sk.bone[3 * f];
      const Vector3f j0 = sk.joints[finger_joint(f, 0)], j1 = sk.joints[finger_joint(f, 1)];
      const float r = fs.radius[0];
      const Vector3f c = 0.55f * j0 + 0.45f * j1 + Vector3f(-0.35f * r, -0.1f * r, 0.25f * r);
      add_ellipsoid(s, T, c, B, Vector3f(0.85f * r, 0.5f * (j1 - j0).norm() + 0.3f * r, 0.72f * r),
                    part::finger_bone(f, 0));
    }
  }
  // Palm: a rounded slab of three flattened ellipsoids (knuckle row, mid-palm, heel), in the
  // hand's x-y plane (normal +z).
  const auto& P = shape.palm_centre;
  const auto& R = shape.palm_radius;
  const Vector3f z = Vector3f::UnitZ();
  {
    const Vector3f c = 0.5f * (P[0] + P[1]);
    const float rr = 0.5f * (R[0] + R[1]);
    add_ellipsoid(s, T, c - Vector3f(0.0f, 0.15f * rr, 0.0f), frame_from(z.cross(P[0] - P[1]), z),
                  Vector3f(0.5f * (P[0] - P[1]).norm() + 0.9f * rr, 1.2f * rr, 0.95f * rr),
                  part::kPalm);
  }
  {
    const Vector3f c = 0.25f * (P[0] + P[1] + P[2] + P[3]);
    const float rr = 0.25f * (R[0] + R[1] + R[2] + R[3]);
    const float breadth = 0.25f * ((P[0] - P[1]).norm() + (P[3] - P[2]).norm());
    const float length = 0.5f * (0.5f * (P[0] + P[1]) - 0.5f * (P[2] + P[3])).norm();
    add_ellipsoid(s, T, c, I, Vector3f(breadth + 0.8f * rr, length + 0.5f * rr, 1.0f * rr),
                  part::kPalm);
  }
  {
    const Vector3f c = 0.5f * (P[2] + P[3]);
    const float rr = 0.5f * (R[2] + R[3]);
    add_ellipsoid(s, T, c + Vector3f(0.0f, 0.1f * rr, 0.0f), frame_from(z.cross(P[3] - P[2]), z),
                  Vector3f(0.5f * (P[3] - P[2]).norm() + 0.85f * rr, 1.0f * rr, 0.95f * rr),
                  part::kPalm);
  }
  if (forearm) {
    const Eigen::Matrix3f& F = sk.forearm;
    const float L = forearm_cut_length(shape, F, T);
    const float a = shape.forearm_half_width + shape.forearm_radius, b = shape.forearm_radius;
    // Two sections: the wrist (its cap inside the palm's heel) and, overlapping it, the
    // forearm proper, 8 % wider.
    const float split = std::min(L, 60.0f);
    add_elliptic_arm(s, T, F, -18.0f, std::min(L, split + 20.0f), a, b, 18.0f, part::kForearm);
    if (L > split)
      add_elliptic_arm(s, T, F, split - 20.0f, L, 1.08f * a, 1.08f * b, 30.0f, part::kForearm);
    if (shape.sleeve_start > 0.0f && shape.sleeve_start + 20.0f < L)
      add_elliptic_arm(s, T, F, shape.sleeve_start, L, 1.08f * a + shape.sleeve_extra,
                       1.08f * b + shape.sleeve_extra, 25.0f, part::kForearm);
    if (shape.band_width > 0.0f && shape.band_offset + 0.5f * shape.band_width < L)
      add_ellipsoid(s, T, F * Vector3f(0.0f, -shape.band_offset, 0.0f), F,
                    Vector3f(a + 3.0f, 0.5f * shape.band_width, b + 3.0f), part::kForearm);
  }
  return s;
}

Scene hand_scene(const HandShape& shape, const HandPose& pose,
                 const Eigen::Isometry3f& camera_from_hand, bool forearm, HandSurface surface) {
  if (surface == HandSurface::kEllipsoid)
    return hand_scene_ellipsoid(shape, pose, camera_from_hand, forearm);
  const Skeleton sk = forward_kinematics(shape, pose);
  Scene s;
  s.pills.reserve(24);
  auto cam = [&](const Vector3f& p) -> Vector3f { return camera_from_hand * p; };
  for (int f = 0; f < kNumFingers; ++f) {
    const FingerShape& fs = shape.fingers[f];
    for (int b = 0; b < 3; ++b) {
      Vector3f end = sk.joints[finger_joint(f, b + 1)];
      // The TIP joint sits half a tip radius inside the end of the finger.
      if (b == 2) end -= 0.5f * fs.radius[3] * sk.bone[3 * f + 2].col(1);
      s.pills.push_back({{cam(sk.joints[finger_joint(f, b)]), fs.radius[b]},
                         {cam(end), fs.radius[b + 1]},
                         part::finger_bone(f, b)});
    }
  }
  std::array<Sphere, 4> palm;
  for (int i = 0; i < 4; ++i) palm[i] = {cam(shape.palm_centre[i]), shape.palm_radius[i]};
  // Wedges (0, 1, 2) and (0, 2, 3); the shared edge (0, 2) once.
  s.pills.push_back({palm[0], palm[1], part::kPalm});
  s.pills.push_back({palm[1], palm[2], part::kPalm});
  s.pills.push_back({palm[2], palm[0], part::kPalm});
  s.pills.push_back({palm[2], palm[3], part::kPalm});
  s.pills.push_back({palm[3], palm[0], part::kPalm});
  s.add_wedge_faces(palm[0], palm[1], palm[2], part::kPalm);
  s.add_wedge_faces(palm[0], palm[2], palm[3], part::kPalm);
  if (forearm) {
    const Eigen::Matrix3f& F = sk.forearm;
    const float hw = shape.forearm_half_width, r = shape.forearm_radius;
    // The stub ends no nearer to the camera than half the wrist's depth (or 60 mm): a forearm
    // pointing at the camera is cut short instead of swallowing the view.
    const float L = forearm_cut_length(shape, F, camera_from_hand);
    for (float side : {1.0f, -1.0f}) {
      const Vector3f a = F * Vector3f(side * hw, -0.1f * r, 0.0f);
      const Vector3f b = F * Vector3f(side * hw * 1.1f, -L, 0.0f);
      s.pills.push_back({{cam(a), r}, {cam(b), r * 1.15f}, part::kForearm});
    }
    // Extras (none by default): a round sleeve around both bones, a wrist band.
    const float g = 0.15f / std::max(1.0f, L);  // the pills' radius growth per mm
    // The sleeve's rounded end reaches back to sleeve_start: its first sphere sits 0.7 of a
    // radius beyond it.
    const float rs = hw + r + shape.sleeve_extra;
    const float s0 = shape.sleeve_start + 0.7f * rs;
    if (shape.sleeve_start > 0.0f && s0 < L)
      s.pills.push_back({{cam(F * Vector3f(0.0f, -s0, 0.0f)), rs * (1.0f + g * s0)},
                         {cam(F * Vector3f(0.0f, -L, 0.0f)), rs * 1.15f},
                         part::kForearm});
    if (shape.band_width > 0.0f && shape.band_offset + 0.5f * shape.band_width < L) {
      const float rb = r * (1.0f + g * shape.band_offset) + 2.5f;
      const float h = 0.5f * shape.band_width;
      for (float side : {1.0f, -1.0f})
        s.pills.push_back({{cam(F * Vector3f(side * hw, -shape.band_offset + h, 0.0f)), rb},
                           {cam(F * Vector3f(side * hw * 1.02f, -shape.band_offset - h, 0.0f)), rb},
                           part::kForearm});
    }
  }
  return s;
}

// ---- Viewpoint -----------------------------------------------------------------------------

Eigen::Matrix3f view_rotation(float yaw, float pitch, float roll) {
  using Eigen::AngleAxisf;
  const Eigen::Matrix3f base = Eigen::Vector3f(1.0f, -1.0f, -1.0f).asDiagonal();
  return (AngleAxisf(roll * kDeg, Vector3f::UnitZ()) * AngleAxisf(pitch * kDeg, Vector3f::UnitX()) *
          AngleAxisf(yaw * kDeg, Vector3f::UnitY()))
             .toRotationMatrix() *
         base;
}

Eigen::Isometry3f camera_from_hand(const HandShape& shape, const Viewpoint& view) {
  Eigen::Isometry3f T = Eigen::Isometry3f::Identity();
  T.linear() = view_rotation(view.yaw, view.pitch, view.roll);
  T.translation() = view.position - T.linear() * shape.palm_centre_point();
  return T;
}

Viewpoint lerp(const Viewpoint& a, const Viewpoint& b, float t) {
  Viewpoint v;
  v.yaw = a.yaw + t * (b.yaw - a.yaw);
  v.pitch = a.pitch + t * (b.pitch - a.pitch);
  v.roll = a.roll + t * (b.roll - a.roll);
  v.position = a.position + t * (b.position - a.position);
  return v;
}

// ---- Rendering -----------------------------------------------------------------------------

RayHit cast_ray(const Scene& scene, float x, float y) {
  const Vector3f d(x, y, 1.0f);
  const float a = d.squaredNorm(), inv_a = 1.0f / a;
  RayHit best;
  float bt = kInf;
  for (const Pill& p : scene.pills) {
    const PillP q = prepare(p);
    std::uint8_t sub = 0;
    const float t = hit_pill(q, d, a, inv_a, sub);
    if (t < bt) {
      bt = t;
      best.normal = pill_normal(q, sub, t * d);
      best.label = p.label;
    }
  }
  for (const Triangle& tr : scene.triangles) {
    const float t = hit_tri(prepare(tr), d);
    if (t < bt) {
      bt = t;
      best.normal = tr.n;
      best.label = tr.label;
    }
  }
  for (const Plane& pl : scene.planes) {
    const float t = hit_plane(pl, d);
    if (t < bt) {
      bt = t;
      best.normal = pl.n;
      best.label = pl.label;
    }
  }
  for (const Ellipsoid& e : scene.ellipsoids) {
    const EllP q = prepare(e);
    std::uint8_t sub = 0;
    const float t = hit_ell(q, d, inv_a, sub);
    if (t < bt) {
      bt = t;
      best.normal = ell_normal(q, sub, t, d);
      best.label = e.label;
    }
  }
  best.hit = bt < kInf;
  best.t = best.hit ? bt : 0.0f;
  return best;
}

Frame render_scene(const Scene& scene, const Intrinsics& K, const SensorModel& sensor,
                   std::uint64_t noise_seed) {
  const int W = K.width, H = K.height;
  const std::size_t N = static_cast<std::size_t>(W) * H;
  Frame fr;
  fr.resize(K);
  fr.labels.assign(N, part::kNone);
  fr.normals.assign(3 * N, 0.0f);
  // Per-thread scratch, reused across frames (no large allocation per frame).
  thread_local std::vector<float> zb_buf, rx, ry;
  thread_local std::vector<std::int32_t> id_buf;
  thread_local std::vector<std::uint8_t> sub_buf;
  zb_buf.assign(N, kInf);
  id_buf.assign(N, -1);
  sub_buf.resize(N);
  rx.resize(W);
  ry.resize(H);
  float* zb = zb_buf.data();
  std::int32_t* id = id_buf.data();
  std::uint8_t* sub = sub_buf.data();
  for (int u = 0; u < W; ++u) rx[u] = (u - K.cx) / K.fx;
  for (int v = 0; v < H; ++v) ry[v] = (v - K.cy) / K.fy;

  const int np = static_cast<int>(scene.pills.size());
  const int nt = static_cast<int>(scene.triangles.size());
  std::vector<PillP> pills(np);
  std::vector<TriP> tris(nt);
  for (int i = 0; i < np; ++i) {
    const Pill& p = scene.pills[i];
    pills[i] = prepare(p);
    Box b = sphere_box(p.a.c, p.a.r, K);
    b.unite(sphere_box(p.b.c, p.b.r, K));
    int u0, u1, v0, v1;
    if (!clip(b, K, u0, u1, v0, v1)) continue;
    const PillP& q = pills[i];
    for (int v = v0; v <= v1; ++v) {
      const std::size_t row = static_cast<std::size_t>(v) * W;
      for (int u = u0; u <= u1; ++u) {
        const Vector3f d(rx[u], ry[v], 1.0f);
        const float a = d.squaredNorm();
        std::uint8_t s = 0;
        const float t = hit_pill(q, d, a, 1.0f / a, s);
        if (t < zb[row + u]) {
          zb[row + u] = t;
          id[row + u] = i;
          sub[row + u] = s;
        }
      }
    }
  }
  for (int i = 0; i < nt; ++i) {
    tris[i] = prepare(scene.triangles[i]);
    int u0, u1, v0, v1;
    if (!clip(tri_box(scene.triangles[i], K), K, u0, u1, v0, v1)) continue;
    for (int v = v0; v <= v1; ++v) {
      const std::size_t row = static_cast<std::size_t>(v) * W;
      for (int u = u0; u <= u1; ++u) {
        const float t = hit_tri(tris[i], Vector3f(rx[u], ry[v], 1.0f));
        if (t < zb[row + u]) {
          zb[row + u] = t;
          id[row + u] = np + i;
          sub[row + u] = kFace;
        }
      }
    }
  }
  for (int i = 0; i < static_cast<int>(scene.planes.size()); ++i) {
    const Plane& pl = scene.planes[i];
    for (int v = 0; v < H; ++v) {
      const std::size_t row = static_cast<std::size_t>(v) * W;
      for (int u = 0; u < W; ++u) {
        const float t = hit_plane(pl, Vector3f(rx[u], ry[v], 1.0f));
        if (t < zb[row + u]) {
          zb[row + u] = t;
          id[row + u] = np + nt + i;
          sub[row + u] = kPlane;
        }
      }
    }
  }

  // Ellipsoids last (ids after the planes), as in cast_ray: the z-buffer keeps the first of
  // equal depths in the same order.
  const int npl = static_cast<int>(scene.planes.size());
  const int ne = static_cast<int>(scene.ellipsoids.size());
  std::vector<EllP> ells(ne);
  for (int i = 0; i < ne; ++i) {
    ells[i] = prepare(scene.ellipsoids[i]);
    int u0, u1, v0, v1;
    if (!clip(ellipsoid_box(scene.ellipsoids[i], K), K, u0, u1, v0, v1)) continue;
    const EllP& q = ells[i];
    for (int v = v0; v <= v1; ++v) {
      const std::size_t row = static_cast<std::size_t>(v) * W;
      for (int u = u0; u <= u1; ++u) {
        const Vector3f d(rx[u], ry[v], 1.0f);
        std::uint8_t sb = 0;
        const float t = hit_ell(q, d, 1.0f / d.squaredNorm(), sb);
        if (t < zb[row + u]) {
          zb[row + u] = t;
          id[row + u] = np + nt + npl + i;
          sub[row + u] = sb;
        }
      }
    }
  }

  Rng rng(noise_seed, 0x5e7507);
  for (int v = 0; v < H; ++v) {
    for (int u = 0; u < W; ++u) {
      const std::size_t k = static_cast<std::size_t>(v) * W + u;
      const int i = id[k];
      if (i < 0) continue;
      const Vector3f d(rx[u], ry[v], 1.0f);
      const float t = zb[k];
      Vector3f n;
      std::uint8_t label;
      if (i < np) {
        n = pill_normal(pills[i], sub[k], t * d);
        label = scene.pills[i].label;
      } else if (i < np + nt) {
        n = tris[i - np].n;
        label = scene.triangles[i - np].label;
      } else if (i < np + nt + npl) {
        n = scene.planes[i - np - nt].n;
        label = scene.planes[i - np - nt].label;
      } else {
        n = ell_normal(ells[i - np - nt - npl], sub[k], t, d);
        label = scene.ellipsoids[i - np - nt - npl].label;
      }
      float z = t;
      if (sensor.noise) {
        const float c = std::fabs(n.dot(d)) / d.norm();
        if (c < sensor.grazing_lo) continue;
        if (c < sensor.grazing_hi &&
            rng.uniform() < (sensor.grazing_hi - c) / (sensor.grazing_hi - sensor.grazing_lo))
          continue;
        if (rng.uniform() < sensor.dropout) continue;
        const float sd = sensor.sigma_at(z);
        z += sd * rng.normal();
        z = std::round(z / sensor.quantum) * sensor.quantum;
        if (z <= 0.0f) continue;
      }
      fr.depth[k] = z;
      fr.labels[k] = label;
      if (is_hand_or_forearm(label)) {
        fr.normals[3 * k] = n.x();
        fr.normals[3 * k + 1] = n.y();
        fr.normals[3 * k + 2] = n.z();
      }
    }
  }
  if (sensor.noise && sensor.speckles > 0) {
    float zlo = kInf, zhi = 0.0f;
    for (std::size_t k = 0; k < N; ++k)
      if (fr.depth[k] > 0.0f) {
        zlo = std::min(zlo, fr.depth[k]);
        zhi = std::max(zhi, fr.depth[k]);
      }
    if (zhi > 0.0f) {
      for (int s = 0; s < sensor.speckles; ++s) {
        const std::size_t k = static_cast<std::size_t>(rng.below(static_cast<int>(N)));
        const float z = std::round(rng.uniform(std::max(100.0f, zlo - 100.0f), zhi + 500.0f));
        if (is_hand_or_forearm(fr.labels[k])) continue;  // speckles only off the hand
        fr.depth[k] = z;
        fr.labels[k] = part::kClutter;
      }
    }
  }
  return fr;
}

Frame render(const HandShape& shape, const HandPose& pose,
             const Eigen::Isometry3f& camera_from_hand, const Intrinsics& K,
             const SensorModel& sensor, std::uint64_t noise_seed, const Scene* clutter,
             HandSurface surface) {
  Scene scene = hand_scene(shape, pose, camera_from_hand, true, surface);
  if (clutter) scene.append(*clutter);
  Frame fr = render_scene(scene, K, sensor, noise_seed);
  const Joints local = joints_local(shape, pose);
  for (int j = 0; j < kNumJoints; ++j) fr.joints[j] = camera_from_hand * local[j];
  fr.has_joints = true;
  return fr;
}

// ---- Generator -----------------------------------------------------------------------------

namespace {

// Clutter behind the hand: a wall, a table and/or a torso, all farther than the hand's
// farthest point plus a gap.
Scene make_clutter(Rng& rng, const Scene& hand, const Intrinsics& K) {
  float ymax = -kInf;
  Vector3f centre = Vector3f::Zero();
  for (const auto& p : hand.pills) {
    ymax = std::max({ymax, p.a.c.y() + p.a.r, p.b.c.y() + p.b.r});
    centre += 0.5f * (p.a.c + p.b.c);
  }
  for (const auto& e : hand.ellipsoids) {
    ymax = std::max(ymax, e.c.y() + e.axes.row(1).norm() + e.half_length * std::fabs(e.axes(1, 1)));
    centre += e.c;
  }
  centre /=
      static_cast<float>(std::max<std::size_t>(1, hand.pills.size() + hand.ellipsoids.size()));
  const float zlim = hand.max_z() + rng.uniform(60.0f, 200.0f);
  bool wall = rng.chance(0.8f), table = rng.chance(0.5f), body = rng.chance(0.6f);
  if (!wall && !table && !body) wall = true;
  Scene c;
  if (body) {
    const float r = rng.uniform(130.0f, 190.0f);
    const float x = centre.x() + rng.uniform(-150.0f, 150.0f);
    const float z = zlim + r + rng.uniform(0.0f, 250.0f);
    const float y = centre.y() + rng.uniform(-250.0f, 100.0f);
    c.pills.push_back(
        {{Vector3f(x, y, z), r}, {Vector3f(x, y + 600.0f, z + 30.0f), r * 1.1f}, part::kClutter});
  }
  if (table) {
    const float beta = rng.uniform(0.0f, 30.0f) * kDeg;
    // Plane y + z tan(beta) = h, below the hand at the hand's depth.
    const float h =
        std::max(50.0f, ymax + centre.z() * std::tan(beta) + rng.uniform(30.0f, 150.0f));
    Plane p;
    p.n = -Vector3f(0.0f, 1.0f, std::tan(beta)).normalized();
    p.q = Vector3f(0.0f, h, 0.0f);
    p.z_min = zlim;
    p.label = part::kClutter;
    c.planes.push_back(p);
  }
  if (wall) {
    const Eigen::Matrix3f R =
        (Eigen::AngleAxisf(rng.uniform(-25.0f, 25.0f) * kDeg, Vector3f::UnitY()) *
         Eigen::AngleAxisf(rng.uniform(-20.0f, 20.0f) * kDeg, Vector3f::UnitX()))
            .toRotationMatrix();
    Plane p;
    p.n = R * Vector3f(0.0f, 0.0f, -1.0f);
    p.q = Vector3f(0.0f, 0.0f, zlim + rng.uniform(150.0f, 900.0f));
    // Push the wall back until it is beyond zlim at every image corner.
    for (int it = 0; it < 4; ++it) {
      float zmin = kInf;
      for (float u : {0.0f, K.width - 1.0f})
        for (float v : {0.0f, K.height - 1.0f}) {
          const Vector3f d((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0f);
          const float nd = p.n.dot(d);
          if (nd < 0.0f) zmin = std::min(zmin, p.n.dot(p.q) / nd);
        }
      if (zmin >= zlim) break;
      p.q.z() += zlim - zmin + 20.0f;
    }
    p.z_min = zlim;
    p.label = part::kClutter;
    c.planes.push_back(p);
  }
  return c;
}

// True if every joint projects at least `margin` pixels inside the image.
bool joints_in_view(const Joints& local, const Eigen::Isometry3f& T, const Intrinsics& K,
                    float margin) {
  for (const auto& j : local) {
    const Vector3f p = T * j;
    if (p.z() < 50.0f) return false;
    const Eigen::Vector2f uv = K.project(p);
    if (uv.x() < margin || uv.y() < margin || uv.x() > K.width - 1 - margin ||
        uv.y() > K.height - 1 - margin)
      return false;
  }
  return true;
}

}  // namespace

SynthGenerator::SynthGenerator(SynthConfig cfg, std::uint64_t seed) : cfg_(cfg), seed_(seed) {
  if (cfg_.K.width <= 0 || cfg_.K.height <= 0 || !(cfg_.K.fx > 0.0f) || !(cfg_.K.fy > 0.0f))
    throw Error("SynthGenerator: invalid intrinsics");
  if (!(cfg_.dist_min > 0.0f) || cfg_.dist_max < cfg_.dist_min || cfg_.yaw_max < cfg_.yaw_min ||
      cfg_.pitch_max < cfg_.pitch_min || cfg_.roll_max < cfg_.roll_min)
    throw Error("SynthGenerator: invalid viewpoint ranges (need min <= max, dist > 0)");
  if (!(cfg_.sigma_scale_min >= 0.0f) || !(cfg_.sigma_scale_max >= cfg_.sigma_scale_min) ||
      !(cfg_.sigma_scale_max <= 100.0f))
    throw Error("SynthGenerator: invalid sigma_scale range (need 0 <= min <= max <= 100)");
  if (!(cfg_.hand_length_min > 50.0f) || !(cfg_.hand_length_max >= cfg_.hand_length_min) ||
      !(cfg_.hand_length_max <= 400.0f))
    throw Error("SynthGenerator: invalid hand length range (need 50 < min <= max <= 400 mm)");
  if (!(cfg_.forearm_min >= 0.0f) || !(cfg_.forearm_max >= cfg_.forearm_min) ||
      !(cfg_.forearm_max <= 2000.0f) || (cfg_.forearm_max > 0.0f && !(cfg_.forearm_min > 0.0f)))
    throw Error("SynthGenerator: invalid forearm range (need 0 < min <= max <= 2000 mm, or 0 0)");
  if (!(cfg_.ellipsoid_fraction >= 0.0f) || !(cfg_.ellipsoid_fraction <= 1.0f))
    throw Error("SynthGenerator: invalid ellipsoid_fraction (need 0..1)");
}

namespace {
// The family's draws come from their own stream per frame, so that the default sequence's
// draws stay as they were.
constexpr std::uint64_t kFamilyStream = 0x6a09e667f3bcc908ull;
}  // namespace

Intrinsics camera_intrinsics_family(Rng& rng) {
  const bool vga = rng.chance(0.5f);
  Intrinsics K;
  K.width = vga ? 640 : 320;
  K.height = vga ? 480 : 240;
  const float fov = rng.uniform(60.0f, 90.0f) * kDeg;
  K.fx = K.fy = 0.5f * static_cast<float>(K.width) / std::tan(0.5f * fov);
  K.cx = 0.5f * static_cast<float>(K.width) * (1.0f + rng.uniform(-0.02f, 0.02f));
  K.cy = 0.5f * static_cast<float>(K.height) * (1.0f + rng.uniform(-0.02f, 0.02f));
  return K;
}

bool apply_family(std::string_view name, SynthConfig& cfg) {
  if (name == "default") return true;
  const bool cross = name == "cross" || name == "cross-camera";
  if (name != "random" && !cross) return false;
  cfg.surface = cross ? HandSurface::kEllipsoid : HandSurface::kSphereMesh;
  cfg.randomise_proportions = true;
  cfg.hand_length_min = 140.0f;
  cfg.hand_length_max = 235.0f;
  cfg.forearm_min = 20.0f;
  cfg.forearm_max = 400.0f;
  cfg.sensor_family = true;
  cfg.camera_family = name == "cross-camera";
  return true;
}

SynthSample SynthGenerator::sample(std::uint64_t index) const {
  Rng rng(seed_, index);
  Rng fam(seed_, index ^ kFamilyStream);
  const bool family = !cfg_.family_is_default();
  SynthSample s;
  s.shape = sample_shape(rng);
  if (family) {
    s.surface = cfg_.surface;
    if (cfg_.surface == HandSurface::kSphereMesh && cfg_.ellipsoid_fraction > 0.0f &&
        fam.chance(cfg_.ellipsoid_fraction))
      s.surface = HandSurface::kEllipsoid;
    const bool default_length = cfg_.hand_length_min == 165.0f && cfg_.hand_length_max == 205.0f;
    const float length = default_length ? s.shape.hand_length()
                                        : fam.uniform(cfg_.hand_length_min, cfg_.hand_length_max);
    if (cfg_.randomise_proportions) randomise_proportions(s.shape, fam);
    if (cfg_.randomise_proportions || !default_length) set_hand_length(s.shape, length);
    if (cfg_.forearm_max > 0.0f) {
      s.shape.forearm_length = fam.uniform(cfg_.forearm_min, cfg_.forearm_max);
      const float thick = fam.uniform(0.8f, 1.25f);
      s.shape.forearm_radius *= thick;
      s.shape.forearm_half_width *= thick * fam.uniform(0.9f, 1.1f);
      if (fam.chance(0.3f)) {
        s.shape.sleeve_start = fam.uniform(20.0f, 150.0f);
        s.shape.sleeve_extra = fam.uniform(6.0f, 20.0f);
      }
      if (fam.chance(0.15f)) {
        s.shape.band_width = fam.uniform(10.0f, 25.0f);
        s.shape.band_offset = fam.uniform(8.0f, 40.0f);
      }
    }
    if (cfg_.camera_family) s.K = camera_intrinsics_family(fam);
  }
  bool gesture = cfg_.poses == SynthConfig::Poses::kGestures;
  if (cfg_.poses == SynthConfig::Poses::kMixed) gesture = rng.chance(0.5f);
  if (gesture) {
    s.gesture = rng.below(kNumGestures);
    s.pose = gesture_pose(static_cast<Gesture>(s.gesture), s.shape, &rng);
  } else {
    s.pose = sample_pose(rng);
  }
  const Intrinsics& K = s.K ? *s.K : cfg_.K;
  Viewpoint& v = s.view;
  v.yaw = rng.uniform(cfg_.yaw_min, cfg_.yaw_max);
  v.pitch = rng.uniform(cfg_.pitch_min, cfg_.pitch_max);
  v.roll = rng.uniform(cfg_.roll_min, cfg_.roll_max);
  float dist = rng.uniform(cfg_.dist_min, cfg_.dist_max);
  if (cfg_.camera_family) dist = fam.uniform(200.0f, 900.0f);
  float ou = rng.uniform(-0.12f, 0.12f) * K.width, ov = rng.uniform(-0.12f, 0.12f) * K.height;
  // Keep every joint in view: pull toward the image centre, then back off.
  const Joints local = joints_local(s.shape, s.pose);
  for (int it = 0; it < 60; ++it) {
    v.position = Vector3f(ou / K.fx * dist, ov / K.fy * dist, dist);
    if (joints_in_view(local, camera_from_hand(s.shape, v), K, 4.0f)) break;
    ou *= 0.7f;
    ov *= 0.7f;
    if (it >= 2) dist *= 1.06f;
  }
  s.sensor.noise = cfg_.noise;
  s.sensor.sigma_scale = rng.uniform(cfg_.sigma_scale_min, cfg_.sigma_scale_max);
  s.sensor.dropout = rng.uniform(0.001f, 0.006f);
  s.sensor.speckles = rng.below(12);
  if (cfg_.sensor_family && cfg_.noise) s.sensor_fam = sample_sensor_family(fam, cfg_.sensor_kind);
  if (cfg_.clutter) {
    const Scene hand = hand_scene(s.shape, s.pose, camera_from_hand(s.shape, v), true, s.surface);
    s.clutter = make_clutter(rng, hand, K);
  } else if (cfg_.clutter_fraction > 0.0f && fam.chance(cfg_.clutter_fraction)) {
    const Scene hand = hand_scene(s.shape, s.pose, camera_from_hand(s.shape, v), true, s.surface);
    s.clutter = make_clutter(fam, hand, K);
  }
  s.noise_seed = rng.next();
  return s;
}

Frame SynthGenerator::render(const SynthSample& s) const {
  SensorModel sensor = s.sensor;
  if (s.sensor_fam) sensor.noise = false;  // exact, then the family's model
  Frame fr = train::render(
      s.shape, s.pose, camera_from_hand(s.shape, s.view), s.K ? *s.K : cfg_.K, sensor, s.noise_seed,
      s.clutter.pills.empty() && s.clutter.planes.empty() ? nullptr : &s.clutter, s.surface);
  if (s.sensor_fam) apply_sensor_family(fr, *s.sensor_fam, s.noise_seed ^ 0x9e3779b97f4a7c15ull);
  fr.gesture = s.gesture;
  return fr;
}

Frame SynthGenerator::render(std::uint64_t index) const {
  Frame fr = render(sample(index));
  fr.source = "synth seed " + std::to_string(seed_) + " frame " + std::to_string(index);
  return fr;
}

SynthSample SynthGenerator::blend(const SynthSample& a, const SynthSample& b, float t,
                                  std::uint64_t noise_seed) {
  SynthSample s = a;
  s.pose = lerp(a.pose, b.pose, t);
  s.view = lerp(a.view, b.view, t);
  s.gesture = t < 0.5f ? a.gesture : b.gesture;
  s.noise_seed = noise_seed;
  return s;
}

}  // namespace palmtree::train
