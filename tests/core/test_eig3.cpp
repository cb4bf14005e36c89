// Closed-form symmetric 3x3 eigen solver against known decompositions.
#include <palmtree/eig3.h>

#include <Eigen/Geometry>
#include <catch2/catch.hpp>
#include <cmath>
#include <random>

using palmtree::Sym3;
using palmtree::sym3_smallest_eigenvector;
using palmtree::sym3_smallest_eigenvector_fast;

namespace {

template <typename T>
Sym3<T> from(const Eigen::Matrix<T, 3, 3>& m) {
  return {m(0, 0), m(0, 1), m(0, 2), m(1, 1), m(1, 2), m(2, 2)};
}

Eigen::Matrix3d rotation(std::mt19937& rng) {
  std::normal_distribution<double> g;
  Eigen::Quaterniond q(g(rng), g(rng), g(rng), g(rng));
  return q.normalized().toRotationMatrix();
}

}  // namespace

TEST_CASE("eig3: diagonal matrices give the sorted diagonal exactly") {
  double l[3];
  palmtree::sym3_eigenvalues(Sym3<double>{5, 0, 0, 1, 0, 3}, l);
  CHECK(l[0] == 1.0);
  CHECK(l[1] == 3.0);
  CHECK(l[2] == 5.0);
  double v[3];
  REQUIRE(palmtree::sym3_smallest_eigenvector(Sym3<double>{5, 0, 0, 1, 0, 3}, v));
  CHECK(std::fabs(v[1]) == Approx(1.0));
}

TEST_CASE("eig3: random rotations of known spectra") {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> U(0.01, 100.0);
  for (int it = 0; it < 2000; ++it) {
    const Eigen::Matrix3d R = rotation(rng);
    double e[3] = {U(rng), U(rng), U(rng)};
    std::sort(e, e + 3);
    if (e[1] - e[0] < 1e-3 * e[2]) continue;
    const Eigen::Matrix3d A = R * Eigen::Vector3d(e[0], e[1], e[2]).asDiagonal() * R.transpose();
    double l[3], ln[3];
    palmtree::sym3_eigenvalues(from<double>(A), l);
    palmtree::sym3_psd_eigenvalues(from<double>(A), ln);
    for (int k = 0; k < 3; ++k) {
      REQUIRE(l[k] == Approx(e[k]).margin(1e-9 * e[2]));
      REQUIRE(ln[k] == Approx(e[k]).margin(1e-9 * e[2]));
    }
    double v[3];
    REQUIRE(palmtree::sym3_smallest_eigenvector(from<double>(A), v));
    const double dot = std::fabs(Eigen::Vector3d(v[0], v[1], v[2]).dot(R.col(0)));
    REQUIRE(dot == Approx(1.0).margin(1e-6));
    // Float version on the same matrix: the normal within a small angle.
    const Eigen::Matrix3f Af = A.cast<float>();
    float vf[3];
    REQUIRE(palmtree::sym3_smallest_eigenvector(from<float>(Af), vf));
    const double dotf = std::fabs(Eigen::Vector3d(vf[0], vf[1], vf[2]).dot(R.col(0)));
    INFO("spectrum " << e[0] << " " << e[1] << " " << e[2]);
    REQUIRE(dotf > std::cos(0.5 * M_PI / 180.0));
  }
}

TEST_CASE("eig3: Newton eigenvalues of singular and near-degenerate covariances") {
  std::mt19937 rng(5);
  for (const Eigen::Vector3d& e : {Eigen::Vector3d(0, 4, 9), Eigen::Vector3d(1, 1.1, 50),
                                   Eigen::Vector3d(0, 0, 7), Eigen::Vector3d(1e-6, 30, 30)}) {
    // (No triple root: the polynomial is ill-conditioned there and Newton stops about
    // eps^(1/3) short; sym3_smallest_eigenvector then falls back to the trigonometric method.)
    const Eigen::Matrix3d R = rotation(rng);
    const Eigen::Matrix3d A = R * e.asDiagonal() * R.transpose();
    double ln[3];
    palmtree::sym3_psd_eigenvalues(from<double>(A), ln);
    for (int k = 0; k < 3; ++k) CHECK(ln[k] == Approx(e[k]).margin(1e-6 * e[2]));
    float lf[3];
    palmtree::sym3_psd_eigenvalues(from<float>(A.cast<float>().eval()), lf);
    for (int k = 0; k < 3; ++k) CHECK(lf[k] == Approx(e[k]).margin(1e-3 * e[2]));
  }
}

TEST_CASE("eig3: repeated eigenvalues") {
  std::mt19937 rng(11);
  const Eigen::Matrix3d R = rotation(rng);
  SECTION("two largest equal (a disc): smallest eigenvector is defined") {
    const Eigen::Matrix3d A = R * Eigen::Vector3d(0.5, 30, 30).asDiagonal() * R.transpose();
    double v[3], l[3];
    REQUIRE(palmtree::sym3_smallest_eigenvector(from<double>(A), v, 1e-8, l));
    CHECK(l[1] == Approx(30.0));
    CHECK(l[2] == Approx(30.0));
    CHECK(std::fabs(Eigen::Vector3d(v[0], v[1], v[2]).dot(R.col(0))) == Approx(1.0));
  }
  SECTION("two smallest equal (a line): no normal") {
    const Eigen::Matrix3d A = R * Eigen::Vector3d(0.5, 0.5, 30).asDiagonal() * R.transpose();
    double v[3];
    CHECK_FALSE(palmtree::sym3_smallest_eigenvector(from<double>(A), v));
    float vf[3];
    CHECK_FALSE(palmtree::sym3_smallest_eigenvector(from<float>(A.cast<float>().eval()), vf));
  }
  SECTION("isotropic and zero matrices: no normal") {
    double v[3];
    CHECK_FALSE(palmtree::sym3_smallest_eigenvector(Sym3<double>{2, 0, 0, 2, 0, 2}, v));
    CHECK_FALSE(palmtree::sym3_smallest_eigenvector(Sym3<double>{0, 0, 0, 0, 0, 0}, v));
    CHECK_FALSE(palmtree::sym3_smallest_eigenvector(Sym3<double>{NAN, 0, 0, 1, 0, 2}, v));
  }
}

// The fast (adjugate power iteration) smallest eigenvector, in float, against the double
// reference on covariance-like spectra: planar (l0 << l1), mildly curved and nearly isotropic.
TEST_CASE("eig3: fast float smallest eigenvector agrees with the double reference") {
  std::mt19937 rng(1234);
  std::uniform_real_distribution<double> U(-1.0, 1.0);
  int planar = 0;
  for (int it = 0; it < 4000; ++it) {
    Eigen::Matrix3d R =
        Eigen::Quaterniond(U(rng), U(rng), U(rng), U(rng)).normalized().toRotationMatrix();
    const double l2 = std::pow(10.0, 2.0 * (U(rng) + 1.0));  // 1 .. 1e4 (mm^2)
    const double l1 = l2 * (0.05 + 0.95 * (U(rng) + 1.0) / 2.0);
    const double ratio = std::pow(10.0, -3.0 * (U(rng) + 1.0) / 2.0);  // l0 / l1 in 1e-3 .. 1
    const double l0 = l1 * ratio * 0.9;
    const Eigen::Matrix3d A = R * Eigen::Vector3d(l0, l1, l2).asDiagonal() * R.transpose();
    const Sym3<float> af{float(A(0, 0)), float(A(0, 1)), float(A(0, 2)),
                         float(A(1, 1)), float(A(1, 2)), float(A(2, 2))};
    const Sym3<double> ad{A(0, 0), A(0, 1), A(0, 2), A(1, 1), A(1, 2), A(2, 2)};
    float vf[3], lf[3];
    double vd[3];
    const bool okf = sym3_smallest_eigenvector_fast(af, vf, 1e-4f, lf);
    REQUIRE(sym3_smallest_eigenvector(ad, vd));
    REQUIRE(okf);
    const double dot = std::fabs(vf[0] * vd[0] + vf[1] * vd[1] + vf[2] * vd[2]);
    const double deg = std::acos(std::min(1.0, dot)) * 180.0 / M_PI;
    INFO("spectrum " << l0 << " " << l1 << " " << l2);
    CHECK(
        std::fabs(std::sqrt(double(vf[0]) * vf[0] + double(vf[1]) * vf[1] + double(vf[2]) * vf[2]) -
                  1.0) < 1e-5);
    if (ratio < 0.25) {
      ++planar;
      CHECK(deg < 0.05);  // surface patches (the Newton float solver is off by 0.03 here too)
      CHECK(std::fabs(lf[0] - l0) < 1e-3 * l2);
    } else {
      CHECK(deg < 2.0);  // near-isotropic (no surface): 20 steps, within 2 deg
    }
  }
  CHECK(planar > 1000);
  // Degenerate input is refused like the reference refuses it.
  float v[3];
  CHECK_FALSE(sym3_smallest_eigenvector_fast(Sym3<float>{0, 0, 0, 0, 0, 0}, v));
  CHECK_FALSE(sym3_smallest_eigenvector_fast(Sym3<float>{2, 0, 0, 2, 0, 2}, v));  // isotropic
  CHECK_FALSE(sym3_smallest_eigenvector_fast(Sym3<float>{1, 0, 0, 0, 0, 0}, v));  // a line
  CHECK_FALSE(sym3_smallest_eigenvector_fast(Sym3<float>{NAN, 0, 0, 1, 0, 1}, v));
}
