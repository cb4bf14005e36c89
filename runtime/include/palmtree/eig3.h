// Eigen decomposition of symmetric 3x3 matrices (no allocation, bounded work). Eigenvalues by
// the trigonometric method (O. K. Smith, "Eigenvalues of a symmetric 3x3 matrix", CACM 1961)
// or, for covariances, by Newton on the characteristic polynomial; eigenvectors as the
// best-conditioned cross product of two rows of (A - lambda I). Used by the PCA normals.
#pragma once

namespace palmtree {

// A symmetric 3x3 matrix given by its upper triangle.
template <typename T>
struct Sym3 {
  T xx, xy, xz, yy, yz, zz;
};

// Eigenvalues in ascending order: out[0] <= out[1] <= out[2]. Exact for diagonal input;
// repeated eigenvalues are returned repeated.
void sym3_eigenvalues(const Sym3<float>& a, float out[3]);
void sym3_eigenvalues(const Sym3<double>& a, double out[3]);

// Eigenvalues (ascending) of a positive semi-definite matrix such as a covariance, without
// trigonometric calls: the smallest by monotone Newton iteration on the characteristic
// polynomial from 0 (bounded iteration count, deterministic), the others by deflation. A
// numerically singular matrix (det <= 0) gives out[0] = 0.
void sym3_psd_eigenvalues(const Sym3<float>& a, float out[3]);
void sym3_psd_eigenvalues(const Sym3<double>& a, double out[3]);

// Unit eigenvector for eigenvalue `lambda` (one of the eigenvalues of `a`). Returns false when
// it is not determined, i.e. when `lambda` is (numerically) a repeated eigenvalue: the rows of
// (A - lambda I) then span less than a plane. `rel_eps` is relative to the largest magnitude
// of (A - lambda I).
bool sym3_eigenvector(const Sym3<float>& a, float lambda, float v[3], float rel_eps = 1e-5f);
bool sym3_eigenvector(const Sym3<double>& a, double lambda, double v[3], double rel_eps = 1e-10);

// Unit eigenvector of the smallest eigenvalue (the surface normal of a covariance matrix),
// unoriented; `a` must be positive semi-definite (eigenvalues by sym3_psd_eigenvalues). Returns
// false for degenerate input: non-finite entries, the smallest eigenvalue repeated (ambiguous
// direction: isotropic or line-like point sets) judged by (l1 - l0) <= gap_eps * l2, or a zero
// matrix. lambdas_out (optional) receives the eigenvalues.
bool sym3_smallest_eigenvector(const Sym3<float>& a, float v[3], float gap_eps = 1e-4f,
                               float* lambdas_out = nullptr);
bool sym3_smallest_eigenvector(const Sym3<double>& a, double v[3], double gap_eps = 1e-8,
                               double* lambdas_out = nullptr);

// The same as sym3_smallest_eigenvector, faster and branch-light (used per pixel by the PCA
// normals): power iteration on the adjugate adj(A) = det(A) A^-1, whose dominant eigenvector
// is the smallest eigenvector of A (eigenvalues l1 l2 >= l0 l2 >= l0 l1), started from its
// column of largest diagonal; each step shrinks the error by l0 / l1. 4 steps; when then
// l0 >= l1 / 4 (non-planar neighbourhoods, slow convergence) the result is
// sym3_smallest_eigenvector's. The eigenvalues follow from the invariants and the Rayleigh
// quotient (l1 l2). Returns false for the same degenerate input (non-finite, zero,
// (l1 - l0) <= gap_eps * l2, or a rank-1 matrix whose adjugate vanishes).
bool sym3_smallest_eigenvector_fast(const Sym3<float>& a, float v[3], float gap_eps = 1e-4f,
                                    float* lambdas_out = nullptr);
bool sym3_smallest_eigenvector_fast(const Sym3<double>& a, double v[3], double gap_eps = 1e-8,
                                    double* lambdas_out = nullptr);

}  // namespace palmtree
