#include "ambopt/bordered.hpp"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>

namespace ambopt {

ComplexBand::ComplexBand(Index n, Index kl, Index ku)
    : m_n(n), m_kl(kl), m_ku(ku), m_ab(MatrixXcd::Zero(2 * kl + ku + 1, n)) {}

MatrixXcd ComplexBand::dense() const {
  MatrixXcd A = MatrixXcd::Zero(m_n, m_n);
  for (Index j = 0; j < m_n; ++j) {
    for (Index i = std::max<Index>(0, j - m_ku); i <= std::min(m_n - 1, j + m_kl);
         ++i) {
      A(i, j) = (*this)(i, j);
    }
  }
  return A;
}

BorderedBandLU::BorderedBandLU(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                               const Eigen::Ref<const VectorXcd>& c, Complex d)
    : m_P(std::move(P)), m_col(b), m_row(c) {
  const Index n = m_P.size(), kl = m_P.kl(), kv = m_P.kl() + m_P.ku();
  if (b.size() != n || c.size() != n || n < 1) {
    throw InvalidArgument("bordered matrix: border vectors must match P's size");
  }
  m_pivot.resize(n);
  auto& ab = m_P.m_ab;
  // Pivot threshold: relative to the largest entry of P.
  // Magnitudes compared as |re| + |im| (no hypot in the inner loops).
  const auto mag = [](const Complex& z) {
    return std::abs(z.real()) + std::abs(z.imag());
  };
  double scale = 0.0;
  for (Index j = 0; j < n; ++j) {
    for (Index r = 0; r < ab.rows(); ++r) scale = std::max(scale, mag(ab(r, j)));
  }
  // Only a vanishing pivot stops the factorization: small pivots are legitimate
  // here (a fine FE mesh's stiffness spans 1e10 and more between its entries and
  // the bearing stiffness); solve_bordered() judges the result by its residual.
  const double tiny = 1e-300 * (scale > 0 ? scale : 1.0);
  Complex corner = d;
  for (Index j = 0; j + 1 < n; ++j) {
    const Index last_row = std::min(n - 1, j + kl);
    Index p = j;
    double best = mag(ab(kv, j));
    for (Index i = j + 1; i <= last_row; ++i) {
      const double v = mag(ab(kv + i - j, j));
      if (v > best) best = v, p = i;
    }
    m_pivot(j) = static_cast<int>(p);
    if (!(best > tiny)) {
      m_ok = false;
      return;
    }
    const Index last_col = std::min(n - 1, j + kv);
    if (p != j) {
      for (Index k = j; k <= last_col; ++k)
        std::swap(ab(kv + p - k, k), ab(kv + j - k, k));
      std::swap(m_col(p), m_col(j));
    }
    const Complex pivot = ab(kv, j);
    for (Index i = j + 1; i <= last_row; ++i) {
      const Complex l = ab(kv + i - j, j) / pivot;
      ab(kv + i - j, j) = l;
      for (Index k = j + 1; k <= last_col; ++k)
        ab(kv + i - k, k) -= l * ab(kv + j - k, k);
      m_col(i) -= l * m_col(j);
    }
    // Border row: eliminate its entry in column j with row j.
    const Complex r = m_row(j) / pivot;
    m_row(j) = r;
    for (Index k = j + 1; k <= last_col; ++k) m_row(k) -= r * ab(kv + j - k, k);
    corner -= r * m_col(j);
  }
  // Final 2x2 block on rows/columns {n-1, border}, with row pivoting.
  m_last << ab(kv, n - 1), m_col(n - 1), m_row(n - 1), corner;
  if (mag(m_last(1, 0)) > mag(m_last(0, 0))) {
    m_last.row(0).swap(m_last.row(1));
    m_swap_last = true;
  }
  if (!(mag(m_last(0, 0)) > 0.0)) {
    m_ok = false;
    return;
  }
  m_last(1, 0) /= m_last(0, 0);
  m_last(1, 1) -= m_last(1, 0) * m_last(0, 1);
  const double block = std::max({mag(m_last(0, 0)), mag(m_last(0, 1)), mag(d), tiny});
  if (!(mag(m_last(1, 1)) > 1e-15 * block)) m_ok = false;
}

void BorderedBandLU::solve(Eigen::Ref<MatrixXcd> rhs) const {
  const Index n = m_P.size(), kl = m_P.kl(), kv = m_P.kl() + m_P.ku();
  if (!m_ok) throw NumericalError("bordered matrix factorization failed");
  if (rhs.rows() != n + 1) {
    throw InvalidArgument("bordered solve: right-hand side must have n + 1 rows");
  }
  const auto& ab = m_P.m_ab;
  for (Index col = 0; col < rhs.cols(); ++col) {
    auto f = rhs.col(col);
    // Forward: row swaps, L, and the border row's multipliers.
    for (Index j = 0; j + 1 < n; ++j) {
      const Index p = m_pivot(j);
      if (p != j) std::swap(f(p), f(j));
      const Index last_row = std::min(n - 1, j + kl);
      for (Index i = j + 1; i <= last_row; ++i) f(i) -= ab(kv + i - j, j) * f(j);
      f(n) -= m_row(j) * f(j);
    }
    // The 2x2 block.
    Complex t0 = f(n - 1), t1 = f(n);
    if (m_swap_last) std::swap(t0, t1);
    t1 -= m_last(1, 0) * t0;
    const Complex y = t1 / m_last(1, 1);
    const Complex x_last = (t0 - m_last(0, 1) * y) / m_last(0, 0);
    f(n) = y;
    f(n - 1) = x_last;
    // Back substitution with U (bandwidth kl + ku) and the border column.
    for (Index j = n - 2; j >= 0; --j) {
      Complex s = f(j) - m_col(j) * y;
      const Index last_col = std::min(n - 1, j + kv);
      for (Index k = j + 1; k <= last_col; ++k) s -= ab(kv + j - k, k) * f(k);
      f(j) = s / ab(kv, j);
    }
  }
}

void solve_bordered(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                    const Eigen::Ref<const VectorXcd>& c, Complex d,
                    Eigen::Ref<MatrixXcd> rhs) {
  const Index n = P.size();
  const auto mag = [](const Complex& z) {
    return std::abs(z.real()) + std::abs(z.imag());
  };
  const auto max_mag = [&](const MatrixXcd& X) {
    double m = 0.0;
    for (Index j = 0; j < X.cols(); ++j)
      for (Index i = 0; i < X.rows(); ++i) m = std::max(m, mag(X(i, j)));
    return m;
  };
  // Symmetric diagonal scaling S = diag(|P_ii|^-1/2) before factoring: the FE DOF
  // mix displacements [m] and slopes [rad], whose entries differ by the element
  // length squared; equilibrating them cuts the condition number by orders of
  // magnitude on fine meshes (and keeps Newton quadratic there).
  VectorXd S(n);
  double largest = 0.0;
  for (Index i = 0; i < n; ++i) largest = std::max(largest, mag(P(i, i)));
  for (Index i = 0; i < n; ++i) {
    const double a = mag(P(i, i));
    S(i) =
        1.0 /
        std::sqrt(a > 1e-30 * largest && a > 0.0 ? a : (largest > 0 ? largest : 1.0));
  }
  for (Index j = 0; j < n; ++j) {
    for (Index i = std::max<Index>(0, j - P.ku()); i <= std::min(n - 1, j + P.kl());
         ++i) {
      P(i, j) *= S(i) * S(j);
    }
  }
  const VectorXcd bs = S.cast<Complex>().cwiseProduct(b);
  const VectorXcd cs = S.cast<Complex>().cwiseProduct(c);
  for (Index k = 0; k < rhs.cols(); ++k) {
    rhs.col(k).head(n) = S.cast<Complex>().cwiseProduct(rhs.col(k).head(n));
  }
  // Residual of the scaled bordered system, B x - f, column by column.
  const auto residual = [&](const MatrixXcd& x, const MatrixXcd& f) {
    MatrixXcd r = -f;
    for (Index j = 0; j < n; ++j) {
      for (Index i = std::max<Index>(0, j - P.ku()); i <= std::min(n - 1, j + P.kl());
           ++i) {
        r.row(i) += P(i, j) * x.row(j);
      }
    }
    r.topRows(n) += bs * x.row(n);
    r.row(n) += cs.transpose() * x.topRows(n) + d * x.row(n);
    return r;
  };
  double norm_B = mag(d);
  for (Index j = 0; j < n; ++j) {
    double col = mag(bs(j)) + mag(cs(j));
    for (Index i = std::max<Index>(0, j - P.ku()); i <= std::min(n - 1, j + P.kl());
         ++i)
      col += mag(P(i, j));
    norm_B = std::max(norm_B, col);
  }
  const MatrixXcd f = rhs;
  const auto accurate = [&](const MatrixXcd& x) {
    if (!x.allFinite()) return false;
    const double r = max_mag(residual(x, f));
    return r <= 1e-11 * (norm_B * max_mag(x) + max_mag(f));
  };
  bool solved = false;
  {
    const BorderedBandLU lu(P, bs, cs, d);
    if (lu.ok()) {
      MatrixXcd x = f;
      lu.solve(x);
      for (int step = 0; step < 2 && x.allFinite() && !accurate(x); ++step) {
        MatrixXcd dx = residual(x, f);  // one step of iterative refinement
        lu.solve(dx);
        x -= dx;
      }
      if (accurate(x)) {
        rhs = x;
        solved = true;
      }
    }
  }
  if (!solved) {
    if (n > kMaxDenseBordered) {
      throw NumericalError(
          "bordered band solve is inaccurate (the eigenvector's last entry is "
          "negligible) and the model is too large for the dense fallback");
    }
    MatrixXcd dense = MatrixXcd::Zero(n + 1, n + 1);
    dense.topLeftCorner(n, n) = P.dense();
    dense.topRightCorner(n, 1) = bs;
    dense.bottomLeftCorner(1, n) = cs.transpose();
    dense(n, n) = d;
    rhs = dense.partialPivLu().solve(f);
  }
  if (!rhs.allFinite()) {
    throw NumericalError("bordered system is singular (non-finite solution)");
  }
  for (Index k = 0; k < rhs.cols(); ++k) {
    rhs.col(k).head(n) = S.cast<Complex>().cwiseProduct(rhs.col(k).head(n));
  }
}

}  // namespace ambopt
