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
  m_inv_diag.resize(n);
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
    const Complex inv_pivot = 1.0 / ab(kv, j);
    m_inv_diag(j) = inv_pivot;
    for (Index i = j + 1; i <= last_row; ++i) {
      const Complex l = ab(kv + i - j, j) * inv_pivot;
      ab(kv + i - j, j) = l;
      for (Index k = j + 1; k <= last_col; ++k)
        ab(kv + i - k, k) -= l * ab(kv + j - k, k);
      m_col(i) -= l * m_col(j);
    }
    // Border row: eliminate its entry in column j with row j.
    const Complex r = m_row(j) * inv_pivot;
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
      f(j) = s * m_inv_diag(j);
    }
  }
}

namespace {

double mag(const Complex& z) { return std::abs(z.real()) + std::abs(z.imag()); }

double max_mag(const MatrixXcd& X) {
  double m = 0.0;
  for (Index j = 0; j < X.cols(); ++j)
    for (Index i = 0; i < X.rows(); ++i) m = std::max(m, mag(X(i, j)));
  return m;
}

// Symmetric diagonal scaling S = diag(|P_ii|^-1/2), applied to P in place: the FE
// DOF mix displacements [m] and slopes [rad], whose entries differ by the element
// length squared; equilibrating them cuts the condition number by orders of
// magnitude on fine meshes (and keeps Newton quadratic there).
VectorXd equilibrate(ComplexBand& P) {
  const Index n = P.size();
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
  return S;
}

ComplexBand scaled(ComplexBand P, VectorXd& S) {
  S = equilibrate(P);
  return P;
}

}  // namespace

BorderedSolver::BorderedSolver(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                               const Eigen::Ref<const VectorXcd>& c, Complex d)
    : m_P(scaled(std::move(P), m_S)),
      m_b(m_S.cast<Complex>().cwiseProduct(b)),
      m_c(m_S.cast<Complex>().cwiseProduct(c)),
      m_d(d),
      m_lu(m_P, m_b, m_c, d) {
  const Index n = m_P.size();
  m_norm = mag(d);
  for (Index j = 0; j < n; ++j) {
    double col = mag(m_b(j)) + mag(m_c(j));
    for (Index i = std::max<Index>(0, j - m_P.ku()); i <= std::min(n - 1, j + m_P.kl());
         ++i)
      col += mag(m_P(i, j));
    m_norm = std::max(m_norm, col);
  }
}

// Residual of the scaled bordered system, B x - f, column by column.
MatrixXcd BorderedSolver::residual(const MatrixXcd& x, const MatrixXcd& f) const {
  const Index n = m_P.size();
  MatrixXcd r = -f;
  for (Index k = 0; k < x.cols(); ++k) {
    for (Index j = 0; j < n; ++j) {
      const Complex xj = x(j, k);
      for (Index i = std::max<Index>(0, j - m_P.ku());
           i <= std::min(n - 1, j + m_P.kl()); ++i) {
        r(i, k) += m_P(i, j) * xj;
      }
    }
    r.col(k).head(n) += m_b * x(n, k);
    r(n, k) += m_c.cwiseProduct(x.col(k).head(n)).sum() + m_d * x(n, k);
  }
  return r;
}

void BorderedSolver::solve(Eigen::Ref<MatrixXcd> rhs) const {
  const Index n = m_P.size();
  if (rhs.rows() != n + 1) {
    throw InvalidArgument("bordered solve: right-hand side must have n + 1 rows");
  }
  MatrixXcd f = rhs;
  f.topRows(n) = m_S.cast<Complex>().asDiagonal() * f.topRows(n);
  const double size_f = max_mag(f);
  bool solved = false;
  if (m_lu.ok()) {
    MatrixXcd x = f;
    m_lu.solve(x);
    // Accept a residual of 1e-11 (||B|| ||x|| + ||f||); else up to two steps of
    // iterative refinement.
    for (int step = 0; step <= 2 && x.allFinite(); ++step) {
      MatrixXcd r = residual(x, f);
      if (max_mag(r) <= 1e-11 * (m_norm * max_mag(x) + size_f)) {
        rhs = x;
        solved = true;
        break;
      }
      if (step == 2) break;
      m_lu.solve(r);
      x -= r;
    }
  }
  if (!solved) {
    if (n > kMaxDenseBordered) {
      throw NumericalError(
          "bordered band solve is inaccurate (the eigenvector's last entry is "
          "negligible) and the model is too large for the dense fallback");
    }
    MatrixXcd dense = MatrixXcd::Zero(n + 1, n + 1);
    dense.topLeftCorner(n, n) = m_P.dense();
    dense.topRightCorner(n, 1) = m_b;
    dense.bottomLeftCorner(1, n) = m_c.transpose();
    dense(n, n) = m_d;
    rhs = dense.partialPivLu().solve(f);
  }
  if (!rhs.allFinite()) {
    throw NumericalError("bordered system is singular (non-finite solution)");
  }
  rhs.topRows(n) = m_S.cast<Complex>().asDiagonal() * rhs.topRows(n);
}

void solve_bordered(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                    const Eigen::Ref<const VectorXcd>& c, Complex d,
                    Eigen::Ref<MatrixXcd> rhs) {
  BorderedSolver(std::move(P), b, c, d).solve(rhs);
}

}  // namespace ambopt
