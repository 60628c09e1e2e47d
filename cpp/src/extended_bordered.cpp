// ExtendedBorderedLU (bordered.hpp): the bordered band LU in complex
// double-double. Compiled with -ffp-contract=off (CMakeLists.txt): the error-free
// sums of double_double_arithmetic.hpp must not be fused.
#include <algorithm>
#include <vector>

#include "ambopt/bordered.hpp"
#include "double_double_arithmetic.hpp"
// (after the arithmetic: the kernels' generic code finds its operators)
#include "band_kernel.hpp"

namespace ambopt {

using band_kernel::factor_band;
using band_kernel::solve_band;

void ExtendedBorderedLU::factor(const ComplexBand& hi, const ComplexBand& lo,
                                const Eigen::Ref<const VectorXd>& scale,
                                const Eigen::Ref<const VectorXcd>& b,
                                const Eigen::Ref<const VectorXcd>& c, Complex d) {
  const Index n = hi.size(), kl = hi.kl(), ku = hi.ku(), ld = hi.ld();
  if (!lo.same_shape(n, kl, ku) || scale.size() != n || b.size() != n ||
      c.size() != n || n < 1 || !lo.terms().empty()) {
    throw InvalidArgument("extended bordered matrix: the parts' shapes differ");
  }
  m_n = n;
  m_kl = kl;
  m_ku = ku;
  m_ab.resize(static_cast<std::size_t>(ld * n));
  m_inv_diag.resize(static_cast<std::size_t>(n));
  m_col.resize(static_cast<std::size_t>(n));
  m_row.resize(static_cast<std::size_t>(n));
  m_pivot.resize(static_cast<std::size_t>(n));
  // S (hi + lo) S: the scale's powers of two keep both parts exact
  const Index kv = kl + ku;
  double largest = 0.0;
  for (Index j = 0; j < n; ++j) {
    const Complex* hj = hi.data() + j * ld;
    const Complex* lj = lo.data() + j * ld;
    ComplexDD* aj = m_ab.data() + j * ld;
    std::fill(aj, aj + ld, ComplexDD());
    const Index i1 = std::min(n - 1, j + kl);
    for (Index i = std::max<Index>(0, j - ku); i <= i1; ++i) {
      const Index e = kv + i - j;
      const double s = scale(i) * scale(j);
      // (renormalized: lo gathered the rounding of several additions)
      aj[e] = ComplexDD(dd::two_sum(hj[e].real() * s, lj[e].real() * s),
                        dd::two_sum(hj[e].imag() * s, lj[e].imag() * s));
      largest = std::max(largest, mag1(aj[e]));
    }
  }
  for (Index i = 0; i < n; ++i) {
    m_col[static_cast<std::size_t>(i)] = ComplexDD(scale(i) * b(i));
    m_row[static_cast<std::size_t>(i)] = ComplexDD(scale(i) * c(i));
  }
  m_ok = factor_band(n, kl, ku, m_ab.data(), ld, m_pivot.data(), m_inv_diag.data(),
                     m_col.data(), m_row.data(), ComplexDD(d), largest, m_last);
  // (hi's terms beyond the band: their products with the scale are exact too; lo
  // has none, fill_pencil)
  if (m_ok)
    m_ok = m_update.factor(hi.terms(), scale, n, n + 1,
                           [&](MatrixXcd& Z) { solve_base(Z); });
}

void ExtendedBorderedLU::solve(Eigen::Ref<MatrixXcd> rhs) const {
  if (!m_ok) throw NumericalError("extended bordered matrix factorization failed");
  if (rhs.rows() != m_n + 1) {
    throw InvalidArgument("bordered solve: right-hand side must have n + 1 rows");
  }
  solve_base(rhs);
  m_update.apply(rhs);
}

void ExtendedBorderedLU::solve_base(Eigen::Ref<MatrixXcd> rhs) const {
  const Index rows = m_n + 1, cols = rhs.cols();
  std::vector<ComplexDD> f(static_cast<std::size_t>(rows * cols));
  for (Index k = 0; k < cols; ++k)
    for (Index i = 0; i < rows; ++i)
      f[static_cast<std::size_t>(i + k * rows)] = ComplexDD(rhs(i, k));
  solve_band(m_n, m_kl, m_ku, m_ab.data(), 2 * m_kl + m_ku + 1, m_pivot.data(),
             m_inv_diag.data(), m_col.data(), m_row.data(), m_last, f.data(), rows,
             cols);
  for (Index k = 0; k < cols; ++k)
    for (Index i = 0; i < rows; ++i)
      rhs(i, k) = f[static_cast<std::size_t>(i + k * rows)].rounded();
}

}  // namespace ambopt
