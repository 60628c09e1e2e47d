#include "ambopt/bordered.hpp"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>

#include "band_kernel.hpp"

namespace ambopt {

using band_kernel::factor_band;
using band_kernel::mag1;
using band_kernel::solve_band;

ComplexBand::ComplexBand(Index n, Index kl, Index ku)
    : m_n(n), m_kl(kl), m_ku(ku), m_ab(MatrixXcd::Zero(2 * kl + ku + 1, n)) {}

void ComplexBand::set_zero_outside(Index d) {
  // storage row kv + i - j holds diagonal i - j: rows kv - d .. kv + d are kept
  const Index kv = m_kl + m_ku, rows = m_ab.rows();
  const Index first = std::clamp<Index>(kv - d, 0, rows);
  const Index end = std::clamp<Index>(kv + d + 1, first, rows);
  Complex* a = m_ab.data();
  for (Index j = 0; j < m_n; ++j, a += rows) {  // (column by column: few rows)
    std::fill(a, a + first, Complex(0.0));
    std::fill(a + end, a + rows, Complex(0.0));
  }
}

MatrixXcd ComplexBand::dense() const {
  MatrixXcd A = MatrixXcd::Zero(m_n, m_n);
  for (Index j = 0; j < m_n; ++j) {
    for (Index i = std::max<Index>(0, j - m_ku); i <= std::min(m_n - 1, j + m_kl);
         ++i) {
      A(i, j) = (*this)(i, j);
    }
  }
  for (const RankOne& t : m_terms)
    for (int a = 0; a < 2; ++a)
      for (int b = 0; b < 2; ++b) A(t.xi[a], t.yi[b]) += t.x[a] * t.y[b];
  return A;
}

RankOne diagonal_and_rank_one(Index a, Index s, Complex g, bool transposed) {
  RankOne t;
  t.xi[0] = t.xi[1] = t.yi[0] = t.yi[1] = a;
  if (transposed) {
    t.xi[0] = s;
    t.x[0] = g;
    t.x[1] = -g;
    t.y[0] = 1.0;
  } else {
    t.x[0] = 1.0;
    t.yi[0] = s;
    t.y[0] = g;
    t.y[1] = -g;
  }
  return t;
}

void LowRankUpdate::set_terms(const std::vector<RankOne>& terms,
                              const Eigen::Ref<const VectorXd>& scale, Index n,
                              Index rows) {
  m_terms = terms;  // (same count: no allocation)
  const Index m = static_cast<Index>(m_terms.size());
  for (RankOne& t : m_terms) {
    for (int e = 0; e < 2; ++e) {
      if (t.xi[e] < 0 || t.xi[e] >= n || t.yi[e] < 0 || t.yi[e] >= n)
        throw InvalidArgument("band matrix: a rank-one term's index is out of range");
    }
    if (scale.size() != 0) t.scale(scale);
  }
  m_Z.setZero(rows, m);
  for (Index k = 0; k < m; ++k) {
    const RankOne& t = m_terms[static_cast<std::size_t>(k)];
    for (int e = 0; e < 2; ++e) m_Z(t.xi[e], k) += t.x[e];
  }
}

bool LowRankUpdate::finish() {
  const Index m = static_cast<Index>(m_terms.size());
  MatrixXcd cap = MatrixXcd::Identity(m, m);
  for (Index k = 0; k < m; ++k) {
    const RankOne& t = m_terms[static_cast<std::size_t>(k)];
    for (Index l = 0; l < m; ++l)
      for (int e = 0; e < 2; ++e) cap(k, l) += t.y[e] * m_Z(t.yi[e], l);
  }
  const Eigen::PartialPivLU<MatrixXcd> lu(cap);
  // (a capacitance near singular: B0 is, where B is not; the callers fall back)
  if (!m_Z.allFinite() || !(lu.rcond() > 1e-10)) return false;
  m_cap_inv = lu.inverse();
  return true;
}

void LowRankUpdate::apply(Eigen::Ref<MatrixXcd> x) const {
  const Index m = static_cast<Index>(m_terms.size());
  if (m == 0) return;
  MatrixXcd w = MatrixXcd::Zero(m, x.cols());  // Y^T x
  for (Index k = 0; k < m; ++k) {
    const RankOne& t = m_terms[static_cast<std::size_t>(k)];
    for (int e = 0; e < 2; ++e) w.row(k) += t.y[e] * x.row(t.yi[e]);
  }
  x.noalias() -= m_Z * (m_cap_inv * w);
}

BorderedBandLU::BorderedBandLU(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                               const Eigen::Ref<const VectorXcd>& c, Complex d)
    : m_P(std::move(P)), m_col(b), m_row(c) {
  const Index n = m_P.size();
  if (b.size() != n || c.size() != n || n < 1) {
    throw InvalidArgument("bordered matrix: border vectors must match P's size");
  }
  m_pivot.resize(n);
  m_inv_diag.resize(n);
  factor(d);
}

void BorderedBandLU::refactor(const ComplexBand& P,
                              const Eigen::Ref<const VectorXcd>& b,
                              const Eigen::Ref<const VectorXcd>& c, Complex d) {
  if (!P.same_shape(m_P.size(), m_P.kl(), m_P.ku()) || b.size() != m_P.size() ||
      c.size() != m_P.size()) {
    throw InvalidArgument("bordered matrix: refactor needs the shape of the first");
  }
  m_P.m_ab = P.m_ab;  // (same size: no allocation)
  m_P.m_terms = P.m_terms;
  m_col = b;
  m_row = c;
  factor(d);
}

void BorderedBandLU::factor(Complex d) {
  const Index n = m_P.size();
  auto& ab = m_P.m_ab;
  // Pivot threshold: relative to the largest entry of P.
  // Magnitudes compared as |re| + |im| (no hypot in the inner loops).
  double scale = 0.0;
  for (Index j = 0; j < n; ++j) {
    for (Index r = 0; r < ab.rows(); ++r) scale = std::max(scale, mag1(ab(r, j)));
  }
  m_ok = factor_band(n, m_P.kl(), m_P.ku(), ab.data(), ab.rows(), m_pivot.data(),
                     m_inv_diag.data(), m_col.data(), m_row.data(), d, scale, m_last);
  if (m_ok)
    m_ok = m_update.factor(m_P.m_terms, VectorXd(), n, n + 1,
                           [&](MatrixXcd& Z) { solve_base(Z); });
}

void BorderedBandLU::solve(Eigen::Ref<MatrixXcd> rhs) const {
  if (!m_ok) throw NumericalError("bordered matrix factorization failed");
  if (rhs.rows() != m_P.size() + 1) {
    throw InvalidArgument("bordered solve: right-hand side must have n + 1 rows");
  }
  solve_base(rhs);
  m_update.apply(rhs);
}

void BorderedBandLU::solve_base(Eigen::Ref<MatrixXcd> rhs) const {
  const Index n = m_P.size();
  const auto& ab = m_P.m_ab;
  solve_band(n, m_P.kl(), m_P.ku(), ab.data(), ab.rows(), m_pivot.data(),
             m_inv_diag.data(), m_col.data(), m_row.data(), m_last, rhs.data(),
             rhs.outerStride(), rhs.cols());
}

namespace {

double mag(const Complex& z) { return std::abs(z.real()) + std::abs(z.imag()); }

double max_mag(const MatrixXcd& X) {
  double m = 0.0;
  for (Index j = 0; j < X.cols(); ++j)
    for (Index i = 0; i < X.rows(); ++i) m = std::max(m, mag(X(i, j)));
  return m;
}

// Symmetric diagonal scaling S = diag(|P_ii|^-1/2): the FE DOF mix displacements
// [m] and slopes [rad], whose entries differ by the element length squared;
// equilibrating them cuts the condition number by orders of magnitude on fine
// meshes (and keeps Newton quadratic there).
void diagonal_scaling(const ComplexBand& P, VectorXd& S) {
  const Index n = P.size();
  S.resize(n);
  double largest = 0.0;
  for (Index i = 0; i < n; ++i) largest = std::max(largest, mag(P(i, i)));
  for (Index i = 0; i < n; ++i) {
    const double a = mag(P(i, i));
    S(i) =
        1.0 /
        std::sqrt(a > 1e-30 * largest && a > 0.0 ? a : (largest > 0 ? largest : 1.0));
  }
}

// Q = S P S on the band's entries (Q of P's shape, or P itself), the band read
// straight from its storage: A(i, j) = ab[kv + i - j + j ld]. Returns the largest
// column sum of |.| of the scaled [P b; c^T d] (b, c already scaled).
double scale_band(const ComplexBand& P, const VectorXd& S, const VectorXcd& b,
                  const VectorXcd& c, Complex d, ComplexBand& Q) {
  const Index n = P.size(), kl = P.kl(), ku = P.ku(), kv = kl + ku, ld = P.ld();
  const double* s = S.data();
  double norm = mag(d);
  for (Index j = 0; j < n; ++j) {
    const Complex* pj = P.data() + kv - j + j * ld;  // pj[i] = P(i, j)
    Complex* qj = Q.data() + kv - j + j * ld;
    const double sj = s[j];
    double col = mag(b(j)) + mag(c(j));
    const Index i1 = std::min(n - 1, j + kl);
    for (Index i = std::max<Index>(0, j - ku); i <= i1; ++i) {
      qj[i] = pj[i] * (s[i] * sj);
      col += mag(qj[i]);
    }
    norm = std::max(norm, col);
  }
  // the terms beyond the band, scaled (their entries' sizes added to the norm)
  if (&Q != &P) Q.terms() = P.terms();
  for (RankOne& t : Q.terms()) {
    t.scale(s);
    norm += t.size();
  }
  return norm;
}

ComplexBand scaled(ComplexBand P, VectorXd& S) {
  diagonal_scaling(P, S);
  const Index n = P.size();
  const VectorXcd zero = VectorXcd::Zero(n);
  scale_band(P, S, zero, zero, 0.0, P);  // (in place; the norm comes in prepare)
  return P;
}

}  // namespace

BorderedSolver::BorderedSolver(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                               const Eigen::Ref<const VectorXcd>& c, Complex d)
    : m_P(scaled(std::move(P), m_S)),
      m_b(m_S.cast<Complex>().cwiseProduct(b)),
      m_c(m_S.cast<Complex>().cwiseProduct(c)),
      m_d(d),
      m_lu(std::in_place, m_P, m_b, m_c, d) {
  prepare(d);
}

BorderedSolver::BorderedSolver(ComplexBand P, const ComplexBand& lo,
                               const Eigen::Ref<const VectorXcd>& b,
                               const Eigen::Ref<const VectorXcd>& c, Complex d)
    : m_P(std::move(P)) {
  refactor(m_P, lo, b, c, d);  // (reads m_P before it scales it in place)
}

void BorderedSolver::check_shape(const ComplexBand& P,
                                 const Eigen::Ref<const VectorXcd>& b,
                                 const Eigen::Ref<const VectorXcd>& c) const {
  if (!P.same_shape(m_P.size(), m_P.kl(), m_P.ku()) || b.size() != m_P.size() ||
      c.size() != m_P.size()) {
    throw InvalidArgument("bordered matrix: refactor needs the shape of the first");
  }
}

void BorderedSolver::set_scaled(const ComplexBand& P,
                                const Eigen::Ref<const VectorXcd>& b,
                                const Eigen::Ref<const VectorXcd>& c, Complex d) {
  m_b = m_S.cast<Complex>().cwiseProduct(b);
  m_c = m_S.cast<Complex>().cwiseProduct(c);
  m_d = d;
  m_norm = scale_band(P, m_S, m_b, m_c, d, m_P);  // (copied and scaled in one pass)
}

void BorderedSolver::refactor(const ComplexBand& P,
                              const Eigen::Ref<const VectorXcd>& b,
                              const Eigen::Ref<const VectorXcd>& c, Complex d) {
  check_shape(P, b, c);
  // (m_P's storage outside the band, the fill rows, is 0 from the first P: only
  // m_lu's copy is ever factored)
  diagonal_scaling(P, m_S);
  set_scaled(P, b, c, d);
  m_extended = false;
  if (m_lu) {
    m_lu->refactor(m_P, m_b, m_c, d);
  } else {
    m_lu.emplace(m_P, m_b, m_c, d);
  }
}

void BorderedSolver::refactor(const ComplexBand& P, const ComplexBand& lo,
                              const Eigen::Ref<const VectorXcd>& b,
                              const Eigen::Ref<const VectorXcd>& c, Complex d) {
  check_shape(P, b, c);
  if (!lo.same_shape(P.size(), P.kl(), P.ku())) {  // (before anything is changed)
    throw InvalidArgument("extended bordered matrix: the parts' shapes differ");
  }
  diagonal_scaling(P, m_S);
  for (Index i = 0; i < m_S.size(); ++i) {  // (to powers of two: exact products)
    m_S(i) = std::ldexp(1.0, std::ilogb(m_S(i)));
  }
  m_xlu.factor(P, lo, m_S, b, c, d);  // (before m_P, which may be P, is scaled)
  set_scaled(P, b, c, d);
  m_extended = true;
}

void BorderedSolver::prepare(Complex d) {
  const Index n = m_P.size();
  m_norm = mag(d);
  for (Index j = 0; j < n; ++j) {
    double col = mag(m_b(j)) + mag(m_c(j));
    for (Index i = std::max<Index>(0, j - m_P.ku()); i <= std::min(n - 1, j + m_P.kl());
         ++i)
      col += mag(m_P(i, j));
    m_norm = std::max(m_norm, col);
  }
  for (const RankOne& t : m_P.terms()) m_norm += t.size();
}

// Residual of the scaled bordered system, B x - f, column by column (the band
// read straight from its storage: column j's entries A(i, j) = ab[kv + i - j + j ld]).
MatrixXcd BorderedSolver::residual(const MatrixXcd& x, const MatrixXcd& f) const {
  const Index n = m_P.size(), kl = m_P.kl(), ku = m_P.ku(), kv = kl + ku;
  const MatrixXcd& ab = m_P.m_ab;
  const Index ld = ab.rows();
  MatrixXcd r = -f;
  for (Index k = 0; k < x.cols(); ++k) {
    const Complex* xk = x.col(k).data();
    Complex* rk = r.col(k).data();
    for (Index j = 0; j < n; ++j) {
      const Complex xj = xk[j];
      const Complex* aj = ab.data() + kv - j + j * ld;  // aj[i] = A(i, j)
      const Index i1 = std::min(n - 1, j + kl);
      for (Index i = std::max<Index>(0, j - ku); i <= i1; ++i) rk[i] += aj[i] * xj;
    }
    const Complex xn = xk[n];
    Complex last = m_d * xn;
    for (Index j = 0; j < n; ++j) {
      rk[j] += m_b(j) * xn;
      last += m_c(j) * xk[j];
    }
    rk[n] += last;
    for (const RankOne& t : m_P.terms()) {  // + x (y^T x_k)
      const Complex yx = t.y[0] * xk[t.yi[0]] + t.y[1] * xk[t.yi[1]];
      rk[t.xi[0]] += t.x[0] * yx;
      rk[t.xi[1]] += t.x[1] * yx;
    }
  }
  return r;
}

void BorderedSolver::solve(Eigen::Ref<MatrixXcd> rhs, bool checked, double tol) const {
  const Index n = m_P.size();
  if (rhs.rows() != n + 1) {
    throw InvalidArgument("bordered solve: right-hand side must have n + 1 rows");
  }
  // (an extended factorization is never checked: see the header)
  if (m_extended || (!checked && m_lu->ok())) {
    rhs.topRows(n) = m_S.cast<Complex>().asDiagonal() * rhs.topRows(n);
    if (m_extended) {
      m_xlu.solve(rhs);
    } else {
      m_lu->solve(rhs);
    }
    rhs.topRows(n) = m_S.cast<Complex>().asDiagonal() * rhs.topRows(n);
    if (!rhs.allFinite()) {
      throw NumericalError("bordered system is singular (non-finite solution)");
    }
    return;
  }
  const BorderedBandLU& lu = *m_lu;
  MatrixXcd f = rhs;
  f.topRows(n) = m_S.cast<Complex>().asDiagonal() * f.topRows(n);
  const double size_f = max_mag(f);
  bool solved = false;
  if (lu.ok()) {
    MatrixXcd x = f;
    lu.solve(x);
    // Accept a residual of tol (||B|| ||x|| + ||f||); else up to two steps of
    // iterative refinement, after which 1e-11 suffices.
    for (int step = 0; step <= 2 && x.allFinite(); ++step) {
      MatrixXcd r = residual(x, f);
      const double scale = m_norm * max_mag(x) + size_f, err = max_mag(r);
      if (err <= tol * scale || (step == 2 && err <= 1e-11 * scale)) {
        rhs = x;
        solved = true;
        break;
      }
      if (step == 2) break;
      lu.solve(r);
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
