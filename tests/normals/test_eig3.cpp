// Closed-form symmetric 3x3 eigen solver against known decompositions.
#include <palmtree/eig3.h>

#include <Eigen/Geometry>
#include <catch2/catch.hpp>
#include <cmath>
#include <random>

using palmtree::Sym3;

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
