// Local reference frames (paper eq. 9-12, the palm and PIP frames) and the rigid fit.
#include <palmtree/frames.h>
#include <catch2/catch.hpp>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <random>

using Eigen::Matrix3f;
using Eigen::Vector3f;
using palmtree::LocalFrame;

namespace {

bool is_rotation(const Matrix3f& R, float tol = 1e-4f) {
  if (!R.allFinite()) return false;
  return (R.transpose() * R - Matrix3f::Identity()).cwiseAbs().maxCoeff() < tol &&
         std::fabs(R.determinant() - 1.0f) < tol;
}

Matrix3f random_rotation(std::mt19937& g) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  Eigen::Quaternionf q(n(g), n(g), n(g), n(g));
  q.normalize();
  return q.toRotationMatrix();
}

Vector3f random_vec(std::mt19937& g, float s = 100.0f) {
  std::uniform_real_distribution<float> u(-s, s);
  return {u(g), u(g), u(g)};
}

float max_abs(const Matrix3f& a) { return a.cwiseAbs().maxCoeff(); }

}  // namespace

TEST_CASE("frames follow the paper's axis definitions", "[fcrf][frames]") {
  // Wrist frame: x toward the camera, z the in-plane silhouette normal.
  const LocalFrame w = palmtree::wrist_frame(Vector3f(0.6f, 0.8f, 0.3f));
  REQUIRE(w.valid);
  CHECK((w.R.col(0) - Vector3f(0, 0, -1)).norm() < 1e-6f);
  CHECK((w.R.col(2) - Vector3f(0.6f, 0.8f, 0.0f)).norm() < 1e-5f);
  CHECK((w.R.col(1) - w.R.col(2).cross(w.R.col(0))).norm() < 1e-6f);

  // MCP frame: z = n_i, y perpendicular to n_i and to the wrist direction.
  const Vector3f n = Vector3f(0.1f, -0.2f, -1.0f).normalized();
  const Vector3f p(10, 20, 400), wrist(-30, 90, 420);
  const LocalFrame m = palmtree::mcp_frame(n, p, wrist);
  REQUIRE(m.valid);
  CHECK((m.R.col(2) - n).norm() < 1e-6f);
  CHECK(std::fabs(m.R.col(1).dot(wrist - p)) < 1e-3f);
  // x = y x z is the tangential direction of the wrist offset.
  const Vector3f tang = (wrist - p) - (wrist - p).dot(n) * n;
  CHECK((m.R.col(0) - tang.normalized()).norm() < 1e-4f);

  // Palm frame: y from the wrist to the middle MCP, z the orthogonalised palm normal.
  const Vector3f mid(0, -60, 400);
  const Vector3f wr(0, 20, 410);
  const LocalFrame pf = palmtree::palm_frame(wr, mid, Vector3f(0.0f, 0.3f, -1.0f));
  REQUIRE(pf.valid);
  CHECK((pf.R.col(1) - (mid - wr).normalized()).norm() < 1e-6f);
  CHECK(pf.R.col(2).dot(Vector3f(0.0f, 0.3f, -1.0f)) > 0.9f);

  // PIP frame: y turned by the finger angle within the palm plane.
  const float a = 0.3f;
  const LocalFrame pip = palmtree::pip_frame(pf.R, a);
  CHECK((pip.R.col(2) - pf.R.col(2)).norm() < 1e-6f);
  CHECK((pip.R.col(1) - (std::cos(a) * pf.R.col(1) - std::sin(a) * pf.R.col(0))).norm() < 1e-6f);
  // finger_angle inverts it.
  const Vector3f d_local(-std::sin(a), std::cos(a), 0.2f);
  CHECK(palmtree::finger_angle(d_local) == Approx(a).margin(1e-6));

  // DIP/TIP frame: y along parent - grandparent, x = z_palm x y, z = x x y.
  const Vector3f g(0, -60, 400), par(5, -95, 395), zp(0, 0, -1);
  const LocalFrame c = palmtree::chain_frame(par, g, zp);
  REQUIRE(c.valid);
  CHECK((c.R.col(1) - (par - g).normalized()).norm() < 1e-6f);
  CHECK((c.R.col(0) - zp.cross(c.R.col(1)).normalized()).norm() < 1e-6f);
  CHECK((c.R.col(2) - c.R.col(0).cross(c.R.col(1))).norm() < 1e-6f);
}

TEST_CASE("frames are orthonormal, right-handed and rotate with their inputs", "[fcrf][frames]") {
  std::mt19937 g(7);
  for (int trial = 0; trial < 200; ++trial) {
    const Matrix3f Q = random_rotation(g);
    const Vector3f t = random_vec(g, 300.0f);
    const Vector3f n = random_vec(g).normalized();
    const Vector3f p = random_vec(g) + Vector3f(0, 0, 500);
    const Vector3f w = random_vec(g) + Vector3f(0, 0, 500);
    const Vector3f m = random_vec(g) + Vector3f(0, 0, 500);
    const Vector3f view = palmtree::camera_toward();

    const LocalFrame a = palmtree::wrist_frame(n, view);
    const LocalFrame a2 = palmtree::wrist_frame(Q * n, Q * view);
    REQUIRE(a.valid);
    REQUIRE(a2.valid);
    CHECK(is_rotation(a.R));
    CHECK(max_abs(a2.R - Q * a.R) < 1e-4f);

    const LocalFrame b = palmtree::mcp_frame(n, p, w);
    const LocalFrame b2 = palmtree::mcp_frame(Q * n, Q * p + t, Q * w + t);
    REQUIRE(b.valid);
    CHECK(is_rotation(b.R));
    CHECK(max_abs(b2.R - Q * b.R) < 1e-4f);

    const LocalFrame c = palmtree::palm_frame(w, m, n);
    const LocalFrame c2 = palmtree::palm_frame(Q * w + t, Q * m + t, Q * n);
    REQUIRE(c.valid);
    CHECK(is_rotation(c.R));
    CHECK(max_abs(c2.R - Q * c.R) < 1e-4f);

    const float ang = std::uniform_real_distribution<float>(-1.5f, 1.5f)(g);
    const LocalFrame d = palmtree::pip_frame(c.R, ang);
    const LocalFrame d2 = palmtree::pip_frame(c2.R, ang);
    CHECK(is_rotation(d.R));
    CHECK(max_abs(d2.R - Q * d.R) < 1e-4f);

    const LocalFrame e = palmtree::chain_frame(p, w, n);
    const LocalFrame e2 = palmtree::chain_frame(Q * p + t, Q * w + t, Q * n);
    REQUIRE(e.valid);
    CHECK(is_rotation(e.R));
    CHECK(max_abs(e2.R - Q * e.R) < 1e-4f);
  }
}

TEST_CASE("degenerate inputs give valid rotations and clear the flag", "[fcrf][frames]") {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const Vector3f zero = Vector3f::Zero();
  const Vector3f p(0, 0, 500);
  const Vector3f nz(0, 0, -1);
  const LocalFrame cases[] = {
      palmtree::wrist_frame(zero),
      palmtree::wrist_frame(Vector3f(0, 0, -2)),  // along the view axis: no in-plane part
      palmtree::wrist_frame(Vector3f(nan, 0, 0)),
      palmtree::wrist_frame(Vector3f(1, 0, 0), zero),
      palmtree::mcp_frame(zero, p, Vector3f(0, 50, 500)),
      palmtree::mcp_frame(nz, p, p),                        // wrist at the point
      palmtree::mcp_frame(nz, p, p + Vector3f(0, 0, -30)),  // wrist along the normal
      palmtree::mcp_frame(Vector3f(nan, nan, nan), p, Vector3f(0, 50, 500)),
      palmtree::palm_frame(p, p, nz),                       // wrist == middle MCP
      palmtree::palm_frame(p, p + Vector3f(0, 0, 40), nz),  // normal parallel to y
      palmtree::palm_frame(p, p + Vector3f(0, -80, 0), zero),
      palmtree::palm_frame(p, p, zero),
      palmtree::palm_frame(p, p + Vector3f(0, 0, 40), zero),  // y along the camera axis too
      palmtree::chain_frame(p, p, nz),
      palmtree::chain_frame(p + Vector3f(0, 0, -20), p, nz),  // bone along the palm normal
      palmtree::chain_frame(p + Vector3f(0, -20, 0), p, zero),
      palmtree::chain_frame(Vector3f(nan, 0, 0), p, nz),
      palmtree::pip_frame(Matrix3f::Identity(), nan),
  };
  int i = 0;
  for (const LocalFrame& f : cases) {
    INFO("case " << i++);
    CHECK_FALSE(f.valid);
    CHECK(is_rotation(f.R));
  }
  // Tiny but non-zero inputs still work.
  CHECK(palmtree::mcp_frame(Vector3f(0, 0, -1e-3f), p, Vector3f(0, 50, 500)).valid);
}

TEST_CASE("rigid fit recovers a known transform", "[fcrf][frames]") {
  std::mt19937 g(11);
  // A palm-like template: wrist and five MCPs (hand-local frame, mm).
  const Vector3f tmpl[6] = {{0, 0, 0},   {-25, 85, 5}, {-5, 90, 5},
                            {15, 85, 3}, {32, 75, 0},  {-35, 30, 10}};
  std::normal_distribution<float> noise(0.0f, 1.0f);
  for (int trial = 0; trial < 50; ++trial) {
    const Matrix3f R = random_rotation(g);
    const Vector3f t = random_vec(g, 200.0f) + Vector3f(0, 0, 600);
    const float s = std::uniform_real_distribution<float>(0.8f, 1.25f)(g);
    Vector3f dst[6], noisy[6];
    for (int i = 0; i < 6; ++i) {
      dst[i] = s * (R * tmpl[i]) + t;
      noisy[i] = dst[i] + Vector3f(noise(g), noise(g), noise(g));
    }
    const palmtree::RigidFit exact = palmtree::fit_rigid(tmpl, dst, nullptr, 6, true);
    REQUIRE(exact.valid);
    CHECK(max_abs(exact.R - R) < 1e-3f);
    CHECK((exact.t - t).norm() < 0.05f);
    CHECK(exact.s == Approx(s).epsilon(1e-4));
    CHECK(exact.rms < 0.01f);

    Vector3f unscaled[6];
    for (int i = 0; i < 6; ++i) unscaled[i] = R * tmpl[i] + t;
    const palmtree::RigidFit rigid = palmtree::fit_rigid(tmpl, unscaled, nullptr, 6, false);
    REQUIRE(rigid.valid);
    CHECK(rigid.s == 1.0f);
    CHECK(max_abs(rigid.R - R) < 1e-3f);

    const palmtree::RigidFit fit = palmtree::fit_rigid(tmpl, noisy, nullptr, 6, true);
    REQUIRE(fit.valid);
    CHECK(is_rotation(fit.R));
    const float ang = Eigen::AngleAxisf(fit.R * R.transpose()).angle();
    CHECK(ang < 0.06f);  // ~3.4 deg with 1 mm noise on a ~90 mm template
    CHECK(fit.rms < 3.0f);
    for (int i = 0; i < 6; ++i) CHECK((fit.apply(tmpl[i]) - dst[i]).norm() < 3.0f);
  }
  // A mirrored target still yields a proper rotation (det +1).
  Vector3f mirrored[6];
  for (int i = 0; i < 6; ++i) mirrored[i] = Vector3f(-tmpl[i].x(), tmpl[i].y(), tmpl[i].z());
  const palmtree::RigidFit mf = palmtree::fit_rigid(tmpl, mirrored, nullptr, 6, false);
  REQUIRE(mf.valid);
  CHECK(is_rotation(mf.R));
  // Weights: a wild outlier with weight 0 is ignored.
  Vector3f out[6];
  for (int i = 0; i < 6; ++i) out[i] = tmpl[i] + Vector3f(1, 2, 3);
  out[3] += Vector3f(500, 0, 0);
  const float w[6] = {1, 1, 1, 0, 1, 1};
  const palmtree::RigidFit wf = palmtree::fit_rigid(tmpl, out, w, 6, false);
  REQUIRE(wf.valid);
  CHECK(max_abs(wf.R - Matrix3f::Identity()) < 1e-4f);
  CHECK((wf.t - Vector3f(1, 2, 3)).norm() < 1e-3f);
  // Degenerate: collinear or too few points.
  const Vector3f line[4] = {{0, 0, 0}, {0, 10, 0}, {0, 20, 0}, {0, 30, 0}};
  CHECK_FALSE(palmtree::fit_rigid(line, line, nullptr, 4, false).valid);
  CHECK_FALSE(palmtree::fit_rigid(tmpl, tmpl, nullptr, 2, false).valid);
}
