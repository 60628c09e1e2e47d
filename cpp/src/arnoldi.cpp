#include "ambopt/arnoldi.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <vector>

#include "ambopt/bordered.hpp"
#include "ambopt/modal.hpp"
#include "ambopt/refine.hpp"

namespace ambopt {
namespace {

// y = S x for a symmetric band S (lower band storage) and complex x.
void band_multiply(const SymBand& S, const Eigen::Ref<const VectorXcd>& x,
                   Eigen::Ref<VectorXcd> y) {
  const MatrixXd& B = S.data();
  const Index n = S.size(), bw = S.bandwidth();
  y.setZero();
  for (Index j = 0; j < n; ++j) {
    for (Index d = 0; d <= bw && j + d < n; ++d) {
      const double v = B(d, j);
      y(j + d) += v * x(j);
      if (d > 0) y(j) += v * x(j + d);
    }
  }
}

// A diagonal similarity of a controller's states (powers of 2, exact: C(s) is
// unchanged), A -> D^-1 A D, b -> D^-1 b, c -> D c, that evens the row and column
// norms of [A b; c^T 0] over the states (their units are arbitrary; the dense
// closed loop balances them alike, modal.cpp), so that no state dominates the
// Krylov vectors.
void balance_states(Realization& r) {
  const Index k = r.A.rows();
  for (int sweep = 0; sweep < 20; ++sweep) {
    bool changed = false;
    for (Index i = 0; i < k; ++i) {
      double col = std::abs(r.c(i)), row = std::abs(r.b(i));
      for (Index j = 0; j < k; ++j) {
        if (j == i) continue;
        col += std::abs(r.A(j, i));
        row += std::abs(r.A(i, j));
      }
      if (col == 0.0 || row == 0.0) continue;
      double f = 1.0;
      while (col < row / 2.0 && f < 1e150) col *= 4.0, f *= 2.0;
      while (col >= row * 2.0 && f > 1e-150) col /= 4.0, f /= 2.0;
      if (f != 1.0) {
        r.A.col(i) *= f;  // state i scaled by f
        r.A.row(i) /= f;
        r.b(i) /= f;
        r.c(i) *= f;
        changed = true;
      }
    }
    if (!changed) break;
  }
}

// The shift-invert operator w = (A - sigma I)^-1 z (header):
// w1 = -P(sigma)^-1 (M z2 + (D + sigma M) z1 + r_c), w2 = z1 + sigma w1, and for
// a controlled rotor, per bearing b with realization (A_b, b_b, c_b, d0, d1)
// (controller.hpp) and states z3_b,
//   r_c = sum_b kappa_b e_a (d1 z1_s - c_b^T (sigma - A_b)^-1 z3_b),
//   w3_b = (sigma - A_b)^-1 (b_b w1_s - z3_b)
// (the closed loop M p'' + (D + kappa d1 e_a e_s^T) p' + (K + kappa d0 e_a e_s^T) p
// + kappa e_a c^T x = 0, x' = A x + b e_s^T p of solve_closed_loop(), with P(sigma)
// = T(sigma) holding kappa C(sigma) at (actuator, sensor)).
class ShiftInvert {
 public:
  ShiftInvert(const Rotor& rotor, double omega, const VectorXd& gains, double sigma)
      : m_rotor(rotor),
        m_omega(omega),
        m_sigma(sigma),
        m_terms(rotor.node_terms(gains)),
        m_lu(pencil(rotor, omega, gains, sigma), VectorXcd::Zero(rotor.n_dof()),
             VectorXcd::Zero(rotor.n_dof()), 1.0),
        m_rhs(rotor.n_dof() + 1, 1),
        m_t(rotor.n_dof()) {
    if (!rotor.rational()) return;
    m_ok = rotor.n_pedestals() == 0;  // (pedestal states: not in this operator)
    for (Index b = 0; b < rotor.n_bearings() && m_ok; ++b) {
      Loop loop;
      Realization r = rotor.controller_realization(b, gains);
      balance_states(r);
      loop.actuator = rotor.bearing_dof(b);
      loop.sensor = rotor.sensor_dof(b);
      loop.kappa = rotor.spec().bearings[b].kappa;
      loop.d1 = r.d1;
      loop.first = m_states;
      loop.b = r.b;
      const Index k = r.A.rows();
      if (k > 0) {
        const MatrixXd shifted = sigma * MatrixXd::Identity(k, k) - r.A;
        loop.lu.compute(shifted);
        // (sigma a controller pole, e.g. an integrator's at 0: no such operator)
        if (!(std::abs(loop.lu.determinant()) > 0.0) || !(loop.lu.rcond() > 1e-14)) {
          m_ok = false;
          break;
        }
        loop.h = loop.lu.transpose().solve(r.c);  // (sigma - A)^-T c
      }
      m_states += k;
      m_loops.push_back(std::move(loop));
    }
  }

  bool ok() const { return m_ok && m_lu.ok(); }
  double sigma() const { return m_sigma; }
  Index size() const { return 2 * m_rotor.n_dof() + m_states; }

  void apply(const Eigen::Ref<const VectorXcd>& z, Eigen::Ref<VectorXcd> w) {
    const Index n = m_rotor.n_dof();
    const auto z1 = z.head(n), z2 = z.segment(n, n);
    auto r = m_rhs.col(0).head(n);
    if (m_sigma != 0.0) {
      band_multiply(m_rotor.mass(), z2 + m_sigma * z1, r);  // M (z2 + sigma z1)
    } else {
      band_multiply(m_rotor.mass(), z2, r);  // M z2
    }
    band_multiply(m_rotor.structural_damping(), z1, m_t);
    r += m_t;  // + Cc z1
    band_multiply(m_rotor.gyroscopic(), z1, m_t);
    r += Complex(0.0, -m_omega) * m_t;  // - j Omega G z1
    for (std::size_t b = 0; b < m_terms.dof.size(); ++b) {
      const Index i = m_terms.dof[b];
      r(i) += m_terms.c(b) * z1(i);  // + Cb z1 (bearings and supports)
    }
    for (const Loop& lp : m_loops) {  // + r_c
      Complex v = lp.d1 * z1(lp.sensor);
      if (lp.h.size()) v -= lp.h.dot(z.segment(2 * n + lp.first, lp.h.size()));
      r(lp.actuator) += lp.kappa * v;
    }
    m_rhs(n, 0) = 0.0;
    m_lu.solve(m_rhs);  // [P(sigma) 0; 0 1] [x; 0] = [r; 0]
    w.head(n) = -m_rhs.col(0).head(n);
    w.segment(n, n) = z1 + m_sigma * w.head(n);
    for (const Loop& lp : m_loops) {
      const Index k = lp.h.size();
      if (k == 0) continue;
      const VectorXcd f =
          lp.b.cast<Complex>() * w(lp.sensor) - z.segment(2 * n + lp.first, k);
      w.segment(2 * n + lp.first, k) =
          lp.lu.solve(f.real()).cast<Complex>() +
          Complex(0.0, 1.0) * lp.lu.solve(f.imag()).cast<Complex>();
    }
  }

 private:
  struct Loop {  // one bearing's controller in the operator
    Index actuator = 0, sensor = 0, first = 0;  // DOFs; its first state
    double kappa = 1.0, d1 = 0.0;
    VectorXd b, h;                     // input vector; (sigma - A)^-T c
    Eigen::PartialPivLU<MatrixXd> lu;  // sigma - A
  };
  const Rotor& m_rotor;
  double m_omega, m_sigma;
  NodeTerms m_terms;
  BorderedBandLU m_lu;  // P(sigma) with a trivial border: its band LU
  MatrixXcd m_rhs;
  VectorXcd m_t;
  std::vector<Loop> m_loops;
  Index m_states = 0;
  bool m_ok = true;
};

struct Ritz {
  Complex lambda;
  VectorXcd z;
  bool converged;
};

// m steps of Arnoldi with full (twice repeated) Gram-Schmidt; the Ritz pairs.
std::vector<Ritz> arnoldi(ShiftInvert& op, Index N, Index m) {
  MatrixXcd V = MatrixXcd::Zero(N, m + 1);
  MatrixXcd H = MatrixXcd::Zero(m + 1, m);
  // A fixed start vector (results do not depend on a random seed).
  for (Index i = 0; i < N; ++i)
    V(i, 0) = Complex(1.0 + 0.3 * std::sin(1.7 * i), 0.1 * std::cos(0.9 * i));
  V.col(0).normalize();
  VectorXcd w(N);
  Index steps = m;
  for (Index j = 0; j < m; ++j) {
    op.apply(V.col(j), w);
    const double size = w.norm();
    for (int pass = 0; pass < 2; ++pass) {
      const VectorXcd h = V.leftCols(j + 1).adjoint() * w;
      w -= V.leftCols(j + 1) * h;
      H.col(j).head(j + 1) += h;
    }
    const double beta = w.norm();
    H(j + 1, j) = beta;
    if (!(beta > 1e-14 * size)) {  // an invariant subspace: the Ritz pairs are exact
      steps = j + 1;
      break;
    }
    V.col(j + 1) = w / beta;
  }
  const MatrixXcd Hm = H.topLeftCorner(steps, steps);
  Eigen::ComplexEigenSolver<MatrixXcd> es(Hm, true);
  std::vector<Ritz> out;
  if (es.info() != Eigen::Success) return out;
  const double tail = std::abs(H(steps, steps - 1));
  for (Index i = 0; i < steps; ++i) {
    const Complex theta = es.eigenvalues()(i);
    if (!(std::abs(theta) > 0.0)) continue;
    VectorXcd y = es.eigenvectors().col(i);
    y.normalize();
    // ||op z - theta z|| = |h_{m+1,m}| |y_m| for the Ritz vector z = V y
    const double residual = tail * std::abs(y(steps - 1));
    out.push_back({op.sigma() + 1.0 / theta, V.leftCols(steps) * y,
                   steps < m || residual <= 1e-8 * std::abs(theta)});
  }
  std::sort(out.begin(), out.end(), [](const Ritz& a, const Ritz& b) {
    return std::abs(a.lambda) < std::abs(b.lambda);
  });
  return out;
}

}  // namespace

LowModes lowest_modes_arnoldi(const Rotor& rotor, double omega,
                              const Eigen::Ref<const VectorXd>& gains, Index n_modes,
                              double shift) {
  const Index n = rotor.n_dof();
  LowModes out;
  if (n_modes < 0 || n_modes > rotor.n_modes(gains))
    throw InvalidArgument("n_modes out of range");
  if (n_modes == 0) {
    out.ok = true;
    return out;
  }
  // (P(shift) singular, K of a free rotor, or the shift a controller's pole: the
  // caller shifts; pedestals: the caller solves densely)
  // (a shift at a controller's pole, e.g. an integrator's at 0, has no operator:
  // the caller solves densely; see the header)
  ShiftInvert op(rotor, omega, gains, shift);
  if (!op.ok()) return out;
  const Index N = op.size();
  for (Index m = std::min(N, std::max<Index>(2 * n_modes + 8, 24));;
       m = std::min(N, 2 * m)) {
    const std::vector<Ritz> ritz = arnoldi(op, N, m);
    // The converged Ritz values from |lambda| = 0 up to the first unconverged one.
    Index prefix = 0;
    while (prefix < static_cast<Index>(ritz.size()) && ritz[prefix].converged) ++prefix;
    const bool complete = prefix == static_cast<Index>(ritz.size()) &&
                          static_cast<Index>(ritz.size()) == N;
    // The n_modes of smallest |lambda|, with two more converged beyond them (or
    // the whole spectrum) as a margin.
    if (prefix >= n_modes + 2 || (complete && prefix >= n_modes)) {
      out.values.resize(n_modes);
      out.vectors.resize(n, n_modes);
      for (Index r = 0; r < n_modes; ++r) {
        const Ritz& p = ritz[r];
        out.values(r) = p.lambda;
        // u from the better conditioned half of z = [u; lambda u]
        out.vectors.col(r) = std::abs(p.lambda) <= 1.0
                                 ? VectorXcd(p.z.head(n))
                                 : VectorXcd(p.z.segment(n, n) / p.lambda);
      }
      out.ok = true;
      return out;
    }
    if (m == N) return out;
  }
}

}  // namespace ambopt
