// Double-double arithmetic (the types: ambopt/double_double.hpp) from error-free
// transformations: Knuth's TwoSum, the product's error by fma (Dekker's TwoProd),
// and Dekker's renormalization (Bailey's QD library describes the scheme; this is
// our own minimal version). Only what the band factorization in twice the
// precision needs (ExtendedBorderedLU): +, -, *, the reciprocal, of real and
// complex numbers.
//
// Include it only from files compiled with -ffp-contract=off (CMakeLists.txt):
// a TwoSum or renormalization contracted into an fma (p = a * b; s = p + e fused)
// is no longer error-free, and GCC's default contracts.
#pragma once

#include <cmath>

#include "ambopt/double_double.hpp"

namespace ambopt {

namespace dd {

// a + b = s + e exactly (any a, b)
inline DoubleDouble two_sum(double a, double b) {
  const double s = a + b, v = s - a;
  return {s, (a - (s - v)) + (b - v)};
}

// a + b = s + e exactly, for |a| >= |b| (or a = 0)
inline DoubleDouble fast_two_sum(double a, double b) {
  const double s = a + b;
  return {s, b - (s - a)};
}

}  // namespace dd

// The sum with the error of the low parts' addition: |error| <= ~2 eps^2 (|a| +
// |b|), enough for an LU and triangular solves (their backward error analysis
// bounds each update by the size of its terms, not of its result).
inline DoubleDouble operator+(DoubleDouble a, DoubleDouble b) {
  const DoubleDouble s = dd::two_sum(a.hi, b.hi);
  return dd::fast_two_sum(s.hi, s.lo + (a.lo + b.lo));
}
inline DoubleDouble operator-(DoubleDouble a) { return {-a.hi, -a.lo}; }
inline DoubleDouble operator-(DoubleDouble a, DoubleDouble b) { return a + (-b); }
inline DoubleDouble operator*(DoubleDouble a, DoubleDouble b) {
  const double p = a.hi * b.hi;
  const double e = std::fma(a.hi, b.hi, -p) + (a.hi * b.lo + a.lo * b.hi);
  return dd::fast_two_sum(p, e);
}
// 1 / b by one Newton step on the double reciprocal
inline DoubleDouble reciprocal(DoubleDouble b) {
  const double q = 1.0 / b.hi;
  const DoubleDouble r = DoubleDouble{1.0, 0.0} - DoubleDouble{q, 0.0} * b;
  return dd::fast_two_sum(q, r.hi * q);
}

inline ComplexDD& operator-=(ComplexDD& a, const ComplexDD& b) {
  a.re = a.re - b.re;
  a.im = a.im - b.im;
  return a;
}
inline ComplexDD operator-(const ComplexDD& a, const ComplexDD& b) {
  return {a.re - b.re, a.im - b.im};
}
inline ComplexDD operator*(const ComplexDD& a, const ComplexDD& b) {
  return {a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re};
}
inline ComplexDD& operator*=(ComplexDD& a, const ComplexDD& b) { return a = a * b; }
// 1 / b = conj(b) / |b|^2 (no scaling: the callers' entries are equilibrated, far
// from overflow)
inline ComplexDD reciprocal(const ComplexDD& b) {
  const DoubleDouble s = reciprocal(b.re * b.re + b.im * b.im);
  return {b.re * s, -(b.im * s)};
}
inline ComplexDD operator/(const ComplexDD& a, const ComplexDD& b) {
  return a * reciprocal(b);
}
// |re| + |im| of the leading parts: the pivot test's magnitude
inline double mag1(const ComplexDD& z) { return std::abs(z.re.hi) + std::abs(z.im.hi); }

}  // namespace ambopt
