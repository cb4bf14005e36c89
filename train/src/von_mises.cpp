#include <palmtree/train/von_mises.h>

#include <algorithm>
#include <cmath>
#include <numbers>

namespace palmtree::train::vm {
namespace {

constexpr double kSeriesLimit = 15.0;

// e^-x I_nu(x) by the power series sum_k (x/2)^(2k+nu) / (k! (k+nu)!), nu in {0, 1}.
double series_scaled(int nu, double x) {
  const double q = 0.25 * x * x;
  double term = nu == 0 ? 1.0 : 0.5 * x;
  double sum = term;
  for (int k = 1; k < 200; ++k) {
    term *= q / (static_cast<double>(k) * static_cast<double>(k + nu));
    sum += term;
    if (term < 1e-17 * sum) break;
  }
  return sum * std::exp(-x);
}

// e^-x I_nu(x) ~ 1/sqrt(2 pi x) sum_k (-1)^k prod_{j<=k} (4 nu^2 - (2j-1)^2) / (k! (8x)^k),
// summed until the terms stop shrinking (x >= 15: the smallest term is below 1e-13).
double asymptotic_scaled(int nu, double x) {
  const double mu = 4.0 * nu * nu;
  double term = 1.0, sum = 1.0;
  for (int k = 1; k < 60; ++k) {
    const double odd = 2.0 * k - 1.0;
    const double next = -term * (mu - odd * odd) / (static_cast<double>(k) * 8.0 * x);
    if (std::fabs(next) >= std::fabs(term)) break;
    term = next;
    sum += term;
    if (std::fabs(term) < 1e-17 * std::fabs(sum)) break;
  }
  return sum / std::sqrt(2.0 * std::numbers::pi * x);
}

}  // namespace

double bessel_i0e(double x) {
  x = std::fabs(x);
  return x < kSeriesLimit ? series_scaled(0, x) : asymptotic_scaled(0, x);
}

double bessel_i1e(double x) {
  const double s = x < 0 ? -1.0 : 1.0;
  x = std::fabs(x);
  return s * (x < kSeriesLimit ? series_scaled(1, x) : asymptotic_scaled(1, x));
}

double a_ratio(double k) { return k <= 0.0 ? 0.0 : bessel_i1e(k) / bessel_i0e(k); }

double log_i0(double k) { return std::log(bessel_i0e(k)) + std::fabs(k); }

double kappa_from_rbar(double r) {
  // Best & Fisher (1981); Fisher (1993) eq. 4.40.
  r = std::clamp(r, 0.0, 1.0 - 1e-9);
  if (r < 0.53) return 2.0 * r + r * r * r + 5.0 * std::pow(r, 5) / 6.0;
  if (r < 0.85) return -0.4 + 1.39 * r + 0.43 / (1.0 - r);
  return 1.0 / (r * r * r - 4.0 * r * r + 3.0 * r);
}

double entropy_kappa(double k) {
  k = std::max(k, 0.0);
  const double i0e = bessel_i0e(k);
  const double a = k > 0.0 ? bessel_i1e(k) / i0e : 0.0;
  return std::log(2.0 * std::numbers::pi) + std::log(i0e) + k * (1.0 - a);
}

double entropy_rbar(double rbar) { return entropy_kappa(kappa_from_rbar(rbar)); }

namespace {
constexpr double kTMax = 20.0;  // 1 - rbar^2 = 2e-9: beyond kappa_from_rbar's clamp
constexpr int kTableSize = 16384;
}  // namespace

EntropyTable::EntropyTable() : h_(kTableSize + 2), scale_(kTableSize / kTMax) {
  for (int i = 0; i <= kTableSize + 1; ++i) {
    const double t = i / scale_;
    const double r = std::sqrt(-std::expm1(-t));  // rbar with 1 - rbar^2 = e^-t
    h_[static_cast<std::size_t>(i)] = entropy_rbar(r);
  }
}

double EntropyTable::operator()(double C, double S, double n) const {
  const double u = 1.0 - (C * C + S * S) / (n * n);  // 1 - rbar^2
  const double t = u > 1e-300 ? std::min(-std::log(u), kTMax) : kTMax;
  const double x = std::max(t, 0.0) * scale_;
  const int i = std::min(static_cast<int>(x), kTableSize);
  const double f = x - i;
  return h_[static_cast<std::size_t>(i)] * (1.0 - f) + h_[static_cast<std::size_t>(i) + 1] * f;
}

}  // namespace palmtree::train::vm
