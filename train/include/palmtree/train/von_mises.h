// Von Mises helpers for the normal tree's split criterion (paper 3.4): modified Bessel
// functions in exponentially scaled form (no overflow for large concentrations), the mean
// resultant ratio A(k) = I1(k)/I0(k), its inverse by the Best & Fisher (1981) approximation,
// and the entropy H = ln(2 pi I0(k)) - k A(k).
#pragma once

#include <vector>

namespace palmtree::train::vm {

// e^-x I0(x) and e^-x I1(x) for x >= 0 (power series below 15, the Hankel asymptotic
// expansion above; relative error below 1e-12).
double bessel_i0e(double x);
double bessel_i1e(double x);
// A(k) = I1(k) / I0(k), in [0, 1).
double a_ratio(double k);
// ln I0(k) without overflow.
double log_i0(double k);

// Concentration k from the mean resultant length rbar in [0, 1]: the Best & Fisher (1981)
// approximation of A^-1, as given in N. I. Fisher, "Statistical Analysis of Circular Data"
// (Cambridge, 1993), eq. 4.40 (without the small-sample correction):
//   k = 2 r + r^3 + 5 r^5 / 6            for r < 0.53
//   k = -0.4 + 1.39 r + 0.43 / (1 - r)   for 0.53 <= r < 0.85
//   k = 1 / (r^3 - 4 r^2 + 3 r)          for r >= 0.85
// rbar is clamped to [0, 1 - 1e-9] so the result is always finite.
double kappa_from_rbar(double rbar);

// Differential entropy of a von Mises distribution with concentration k:
// H = ln(2 pi I0(k)) - k I1(k)/I0(k) = ln(2 pi) + ln(e^-k I0(k)) + k (1 - A(k)).
double entropy_kappa(double k);
// H(kappa_from_rbar(rbar)).
double entropy_rbar(double rbar);

// Fast H as a function of the sums of n angles (C = sum cos, S = sum sin): a table over
// t = -ln(1 - rbar^2), linear interpolation (|error| < 1e-4 nats, checked by the tests).
class EntropyTable {
 public:
  EntropyTable();
  // Entropy of n >= 1 angles with sums C, S.
  double operator()(double C, double S, double n) const;
  double at_rbar(double rbar) const { return (*this)(rbar, 0.0, 1.0); }

 private:
  std::vector<double> h_;
  double scale_ = 0.0;
};

}  // namespace palmtree::train::vm
