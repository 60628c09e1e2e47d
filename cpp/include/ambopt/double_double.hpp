// Double-double numbers: a value as the unevaluated sum hi + lo of two doubles
// (|lo| <= ulp(hi) / 2), ~106 bits; and a complex number of two of them. The
// types only: their arithmetic is cpp/src/double_double_arithmetic.hpp, private
// to the files compiled for it (ExtendedBorderedLU, bordered.hpp).
#pragma once

#include "ambopt/types.hpp"

namespace ambopt {

struct DoubleDouble {
  double hi = 0.0, lo = 0.0;
};

struct ComplexDD {
  DoubleDouble re, im;
  ComplexDD() = default;
  ComplexDD(DoubleDouble r, DoubleDouble i) : re(r), im(i) {}
  explicit ComplexDD(Complex z) : re{z.real(), 0.0}, im{z.imag(), 0.0} {}
  // the nearest double (hi + lo rounded)
  Complex rounded() const { return {re.hi + re.lo, im.hi + im.lo}; }
};

}  // namespace ambopt
