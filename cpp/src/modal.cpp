#include "ambopt/modal.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <sstream>
#include <utility>
#include <vector>

#include "ambopt/arnoldi.hpp"
#include "ambopt/refine.hpp"
#include "ambopt/slow_modes.hpp"

namespace ambopt {

namespace {

// M = L L^T (Cholesky) and X -> L^-1 X L^-T, with (X L^-T) = (L^-1 X^T)^T: the
// congruence of the first-order forms below (y = L^T u).
struct MassCongruence {
  explicit MassCongruence(const MatrixXd& M) {
    const Eigen::LLT<MatrixXd> llt(M);
    if (llt.info() != Eigen::Success) {
      throw NumericalError(
          "M is not positive definite (Cholesky factorization failed)");
    }
    L = MatrixXd(llt.matrixL()).cast<Complex>();
  }
  Eigen::TriangularView<const MatrixXcd, Eigen::Lower> lower() const {
    return L.triangularView<Eigen::Lower>();
  }
  MatrixXcd operator()(const Eigen::Ref<const MatrixXcd>& X) const {
    const MatrixXcd Y = lower().solve(X);
    return lower().solve(Y.transpose()).transpose();
  }
  MatrixXcd L;
};

// The Schur form of a first-order matrix A whose state starts with [y; lambda y / s]
// (y = L^T u): all its eigenvalues and, with `vectors`, the u = L^-T y of its
// eigenvectors, y from the better conditioned half of the state.
QuadraticEigen first_order_modes(const MatrixXcd& A, Index n, double s, bool vectors,
                                 const MassCongruence& congruence) {
  Eigen::ComplexEigenSolver<MatrixXcd> es(A, vectors);
  if (es.info() != Eigen::Success) {
    throw NumericalError("complex eigen-solver (QR iteration) did not converge");
  }
  QuadraticEigen out;
  out.scale = s;
  out.values = es.eigenvalues();
  if (vectors) {
    const MatrixXcd& Z = es.eigenvectors();
    const Index N = A.rows();
    MatrixXcd Y(n, N);
    for (Index k = 0; k < N; ++k) {
      const Complex lam = out.values(k);
      if (std::abs(lam) <= s) {
        Y.col(k) = Z.col(k).head(n);
      } else {
        Y.col(k) = Z.col(k).segment(n, n) * (s / lam);
      }
    }
    out.vectors = congruence.L.transpose().triangularView<Eigen::Upper>().solve(Y);
  }
  return out;
}

}  // namespace

QuadraticEigen solve_quadratic(const Eigen::Ref<const MatrixXd>& M,
                               const Eigen::Ref<const MatrixXcd>& D,
                               const Eigen::Ref<const MatrixXcd>& K, bool vectors) {
  const Index n = M.rows();
  if (n == 0) throw InvalidArgument("M must not be empty");
  require_shape("M", M.rows(), M.cols(), n, n);
  require_shape("D", D.rows(), D.cols(), n, n);
  require_shape("K", K.rows(), K.cols(), n, n);
  require_finite("M", M.data(), M.size());
  require_finite("D", D.data(), D.size());
  require_finite("K", K.data(), K.size());
  if ((M - M.transpose()).cwiseAbs().maxCoeff() > 1e-12 * M.cwiseAbs().maxCoeff()) {
    throw InvalidArgument("M must be symmetric");
  }

  const MassCongruence congruence{MatrixXd(M)};
  const MatrixXcd Dt = congruence(D);
  const MatrixXcd Kt = congruence(K);

  double s = std::sqrt(Kt.cwiseAbs().rowwise().sum().maxCoeff());
  if (!(s > 0.0)) s = 1.0;

  // Scaled companion form of lambda^2 y + lambda Dt y + Kt y = 0 with state
  // [y; lambda y / s].
  MatrixXcd A = MatrixXcd::Zero(2 * n, 2 * n);
  A.topRightCorner(n, n).diagonal().setConstant(s);
  A.bottomLeftCorner(n, n) = -Kt / s;
  A.bottomRightCorner(n, n) = -Dt;

  return first_order_modes(A, n, s, vectors, congruence);
}

namespace {

// Diagonal similarity D^-1 A D (powers of 2, exact) that evens the row and column
// norms of the rows/columns `first`.. of A (the controller states, whose units are
// arbitrary), as LAPACK's gebal does for all of them. Returns the scaling d.
void balance_tail(MatrixXcd& A, Index first) {
  const Index n = A.rows();
  for (int sweep = 0; sweep < 20; ++sweep) {
    bool changed = false;
    for (Index i = first; i < n; ++i) {
      double c = 0.0, r = 0.0;
      for (Index k = 0; k < n; ++k) {
        if (k == i) continue;
        c += std::abs(A(k, i));
        r += std::abs(A(i, k));
      }
      if (c == 0.0 || r == 0.0) continue;
      double f = 1.0;
      const double g = r / 2.0, h = r * 2.0;
      while (c < g) {
        c *= 4.0;  // column times 2 (f^2 on the ratio)
        f *= 2.0;
        if (f > 1e150) break;
      }
      while (c >= h) {
        c /= 4.0;
        f /= 2.0;
        if (f < 1e-150) break;
      }
      if (f != 1.0) {
        A.col(i) *= f;
        A.row(i) /= f;
        changed = true;
      }
    }
    if (!changed) break;
  }
}

}  // namespace

QuadraticEigen solve_closed_loop(const Rotor& rotor, double omega,
                                 const Eigen::Ref<const VectorXd>& gains,
                                 bool vectors) {
  rotor.check_gains(gains);
  if (!rotor.rational())
    return solve_quadratic(rotor.M(), rotor.D(omega, gains), rotor.K(gains), vectors);
  const Index nr = rotor.n_dof(), nb = rotor.n_bearings();
  // The pedestals' DOFs q after the rotor's (Pedestal): M, D, K extended by
  // m, c, k on the diagonal, each pedestal bearing's k_y between p_b and q_b, and
  // its actuator and sensor acting on p - q.
  const Index n = nr + rotor.n_pedestals();
  Index n_bearing_pedestals = 0;
  for (Index b = 0; b < nb; ++b) n_bearing_pedestals += rotor.on_pedestal(b) ? 1 : 0;
  MatrixXd Me = MatrixXd::Zero(n, n);
  MatrixXcd De = MatrixXcd::Zero(n, n), Ke = MatrixXcd::Zero(n, n);
  Me.topLeftCorner(nr, nr) = rotor.M();
  De.topLeftCorner(nr, nr) = rotor.D(omega, gains);
  Ke.topLeftCorner(nr, nr) = rotor.K(gains);
  MatrixXcd E = MatrixXcd::Zero(n, nb), Es = MatrixXcd::Zero(n, nb);
  for (Index b = 0, q = nr; b < nb; ++b) {
    E(rotor.bearing_dof(b), b) = 1.0;
    Es(rotor.sensor_dof(b), b) = 1.0;
    if (!rotor.on_pedestal(b)) continue;
    const Bearing& brg = rotor.spec().bearings[b];
    E(q, b) = Es(q, b) = -1.0;
    Me(q, q) = brg.pedestal.mass;
    De(q, q) = brg.pedestal.damping;
    Ke(q, q) = brg.pedestal.stiffness;
    Ke += brg.position_stiffness * E.col(b) * E.col(b).transpose();
    ++q;
  }
  for (Index i = nb, q = nr + n_bearing_pedestals; i < rotor.n_terms(); ++i, ++q) {
    const Support& sp = rotor.term_support(i);  // a support on a pedestal
    VectorXcd e = VectorXcd::Zero(n);
    e(2 * sp.node) = 1.0;
    e(q) = -1.0;
    Me(q, q) = sp.pedestal.mass;
    De(q, q) = sp.pedestal.damping;
    Ke(q, q) = sp.pedestal.stiffness;
    Ke += sp.complex_stiffness() * e * e.transpose();
    De += sp.complex_damping() * e * e.transpose();
  }
  const MassCongruence congruence{Me};
  const auto Lt = congruence.lower();
  // The controllers, and l_b = L^-1 e_b: p_b = l_b^T y for y = L^T u.
  std::vector<Realization> ctl;
  Index nx = 0;
  for (Index b = 0; b < nb; ++b) {
    ctl.push_back(rotor.controller_realization(b, gains));
    nx += ctl.back().A.rows();
  }
  const MatrixXcd Lb = Lt.solve(E);   // columns l_b: the actuators
  const MatrixXcd Ls = Lt.solve(Es);  // the sensors: p_s = l_s^T y
  MatrixXcd Kt = congruence(Ke);
  MatrixXcd Dt = congruence(De);
  for (Index b = 0; b < nb; ++b) {  // static and velocity feedthrough d0, d1
    const double kappa = rotor.spec().bearings[b].kappa;
    Kt += (kappa * ctl[b].d0) * Lb.col(b) * Ls.col(b).transpose();
    Dt += (kappa * ctl[b].d1) * Lb.col(b) * Ls.col(b).transpose();
  }
  double s = std::sqrt(Kt.cwiseAbs().rowwise().sum().maxCoeff());
  if (!(s > 0.0)) s = 1.0;
  // State [y; lambda y / s; x_1; ..; x_nb]:
  //   lambda^2 y + lambda Dt y + Kt y + sum_b kappa_b l_b c_b^T x_b = 0,
  //   x_b' = A_b x_b + b_b l_b^T y.
  const Index N = 2 * n + nx;
  MatrixXcd A = MatrixXcd::Zero(N, N);
  A.block(0, n, n, n).diagonal().setConstant(s);
  A.block(n, 0, n, n) = -Kt / s;
  A.block(n, n, n, n) = -Dt;
  Index at = 2 * n;
  for (Index b = 0; b < nb; ++b) {
    const Realization& r = ctl[b];
    const Index k = r.A.rows();
    if (k == 0) continue;
    const double kappa = rotor.spec().bearings[b].kappa;
    A.block(n, at, n, k) = -(kappa / s) * Lb.col(b) * r.c.transpose().cast<Complex>();
    A.block(at, 0, k, n) = r.b.cast<Complex>() * Ls.col(b).transpose();
    A.block(at, at, k, k) = r.A.cast<Complex>();
    at += k;
  }
  if (!A.allFinite()) {
    throw InvalidArgument("the closed loop overflows: speed or gains too large");
  }
  balance_tail(A, 2 * n);  // (only the x block: y and lambda y / s keep their scale)
  QuadraticEigen out = first_order_modes(A, n, s, vectors, congruence);
  if (vectors) out.vectors.conservativeResize(nr, Eigen::NoChange);  // the rotor's u
  return out;
}

double infinity_norm(const Eigen::Ref<const MatrixXd>& A) {
  return A.cwiseAbs().rowwise().sum().maxCoeff();
}

double infinity_norm(const Eigen::Ref<const MatrixXcd>& A) {
  return A.cwiseAbs().rowwise().sum().maxCoeff();
}

bool normalize_mode(const Eigen::Ref<const MatrixXd>& M,
                    const Eigen::Ref<const MatrixXcd>& D, Complex lambda,
                    Eigen::Ref<VectorXcd> u, double normM, double normD) {
  // eq. 2-13: u^T (2 lambda M + D) u = 1 (transpose, not conjugate transpose)
  const VectorXcd w = (2.0 * lambda) * (M * u) + D * u;
  const Complex q = u.transpose() * w;
  const double scale = (2.0 * std::abs(lambda) * normM + normD) * u.squaredNorm();
  if (!(std::abs(q) > 1e-11 * scale)) return false;
  u /= std::sqrt(q);
  fix_sign(u);
  return true;
}

bool fix_sign(Eigen::Ref<VectorXcd> u) {
  // (squared moduli, no hypot: the same first entry within 1e-8 of the largest;
  // the moduli themselves where the squares would leave the normal range)
  Index imax = 0;
  const double amax2 = u.cwiseAbs2().maxCoeff();
  if (amax2 > 1e-290 && amax2 < 1e290) {
    const double below = (1.0 - 1e-8) * (1.0 - 1e-8);
    while (std::norm(u(imax)) < below * amax2) ++imax;
  } else {
    const double amax = u.cwiseAbs().maxCoeff();
    while (std::abs(u(imax)) < (1.0 - 1e-8) * amax) ++imax;
  }
  const Complex pivot = u(imax);
  if (pivot.real() < 0.0 || (pivot.real() == 0.0 && pivot.imag() < 0.0)) {
    u = -u;
    return true;
  }
  return false;
}

bool normalize_mode(const Rotor& rotor, double omega,
                    const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                    Eigen::Ref<VectorXcd> u) {
  // u^T T'(lambda) u = 1, T' = 2 lambda M + D + diag(kappa C'(lambda)) (controller.hpp)
  VectorXcd w;
  Complex half;
  derivative_products(rotor, omega, gains, lambda, u, w, half);
  const Complex q = u.transpose() * w;
  const double scale = w.cwiseAbs().maxCoeff() * u.cwiseAbs().maxCoeff();
  if (!(std::abs(q) > 1e-11 * scale) || !std::isfinite(std::abs(q))) return false;
  u /= std::sqrt(q);
  fix_sign(u);
  return true;
}

double controller_share(const Rotor& rotor, double omega,
                        const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                        const Eigen::Ref<const VectorXcd>& u, const VectorXcd* left) {
  std::vector<Jet> z;
  rotor.controller_terms(gains, lambda, z);
  if (z.empty()) return 0.0;
  const VectorXcd& l = left ? *left : VectorXcd(u);
  VectorXcd w;
  Complex half;
  derivative_products(rotor, omega, gains, lambda, u, w, half);
  // The states' part of kappa C'(lambda): without the feedthrough d1 of an ideal
  // derivative (kd F(inf) s is no state).
  // On a pedestal Z' = rho^2 B' + (B / (B + P))^2 P': the controller's part is
  // rho^2 kappa (C' - d1), the pedestal's (a structure, not a controller) is the
  // rotor's.
  Complex ctl = 0.0;  // (the bearings' terms: a support's has no controller)
  for (std::size_t b = 0; b < static_cast<std::size_t>(rotor.n_bearings()); ++b) {
    const Index bi = static_cast<Index>(b), i = rotor.bearing_dof(bi);
    const double kappa = rotor.spec().bearings[b].kappa;
    const double d1 = rotor.controller_realization(bi, gains).d1;
    Complex states = z[b].d1 - kappa * d1;
    if (rotor.on_pedestal(bi)) {
      const Complex rho = rotor.pedestal_factor(bi, lambda, gains).value;
      states = rho * rho * (rotor.controller_force(bi, lambda, gains).d1 - kappa * d1);
    }
    ctl += states * l(i) * u(rotor.sensor_dof(bi));
  }
  const Complex rotor_part = Complex(l.transpose() * w) - ctl;
  const double a = std::abs(ctl), r = std::abs(rotor_part);
  return a + r > 0.0 ? a / (a + r) : 0.0;
}

void normalize_modes(const Eigen::Ref<const MatrixXd>& M,
                     const Eigen::Ref<const MatrixXcd>& D,
                     const Eigen::Ref<const VectorXcd>& values, MatrixXcd& U) {
  const Index n = M.rows();
  require_shape("U", U.rows(), U.cols(), n, values.size());
  require_finite("values", values.data(), values.size());
  require_finite("U", U.data(), U.size());
  const double normM = infinity_norm(M), normD = infinity_norm(D);
  for (Index k = 0; k < U.cols(); ++k) {
    if (!normalize_mode(M, D, values(k), U.col(k), normM, normD)) {
      std::ostringstream msg;
      msg << "mode with eigenvalue " << values(k)
          << " cannot be normalized by u^T (2 lambda M + D) u = 1: the product "
             "vanishes (a defective eigenvalue, e.g. rigid-body modes of a rotor "
             "without bearings)";
      throw NumericalError(msg.str());
    }
  }
}

ModeLabels label_modes(const Eigen::Ref<const VectorXcd>& values,
                       const std::vector<bool>& controller) {
  const Index m = values.size();
  require_finite("values", values.data(), m);  // NaN has no whirl direction
  if (!controller.empty() && static_cast<Index>(controller.size()) != m)
    throw InvalidArgument("controller mask must have one entry per mode");
  ModeLabels out;
  out.whirl.resize(m);
  out.number.resize(m);
  std::vector<Index> sets[4];  // backward, non-oscillating, forward, controller
  for (Index k = 0; k < m; ++k) {
    const Complex lam = values(k);
    int w = 0;
    // Non-oscillating unless |Im| > 0.02 |Re|: below that the amplitude changes by
    // more than e^300 per whirl cycle (overdamped or real unstable modes, whose
    // gyroscopic coupling at speed adds a tiny imaginary part).
    if (lam.imag() > 0.02 * std::abs(lam.real())) w = 1;
    if (lam.imag() < -0.02 * std::abs(lam.real())) w = -1;
    if (!controller.empty() && controller[static_cast<std::size_t>(k)]) w = 2;
    out.whirl(k) = w;
    sets[w + 1].push_back(k);
  }
  const auto by_frequency = [&](Index a, Index b) {
    const double fa = std::abs(values(a).imag()), fb = std::abs(values(b).imag());
    if (fa != fb) return fa < fb;
    return values(a).real() < values(b).real();
  };
  const auto by_modulus = [&](Index a, Index b) {
    const double ma = std::abs(values(a)), mb = std::abs(values(b));
    if (ma != mb) return ma < mb;
    return values(a).imag() < values(b).imag();
  };
  std::stable_sort(sets[0].begin(), sets[0].end(), by_frequency);
  std::stable_sort(sets[2].begin(), sets[2].end(), by_frequency);
  std::stable_sort(sets[1].begin(), sets[1].end(), by_modulus);
  std::stable_sort(sets[3].begin(), sets[3].end(), by_modulus);
  for (auto& set : sets) {
    for (std::size_t r = 0; r < set.size(); ++r)
      out.number(set[r]) = static_cast<int>(r) + 1;
  }
  out.order.resize(m);
  Index pos = 0;
  const std::size_t pairs = std::max(sets[0].size(), sets[2].size());
  for (std::size_t r = 0; r < pairs; ++r) {
    if (r < sets[0].size()) out.order(pos++) = static_cast<int>(sets[0][r]);
    if (r < sets[2].size()) out.order(pos++) = static_cast<int>(sets[2][r]);
  }
  for (Index k : sets[1]) out.order(pos++) = static_cast<int>(k);
  for (Index k : sets[3]) out.order(pos++) = static_cast<int>(k);
  return out;
}

std::vector<Index> lowest_modes(const Eigen::Ref<const VectorXcd>& values, Index count,
                                const std::vector<bool>& controller) {
  const Index m = values.size();
  if (count < 0 || count > m) throw InvalidArgument("count out of range");
  // rank in label order, the tie-break of equal moduli (B and F at rest)
  const ModeLabels labels = label_modes(values, controller);
  std::vector<Index> rank(m);
  for (Index r = 0; r < m; ++r) rank[labels.order(r)] = r;
  std::vector<Index> idx(m);
  std::iota(idx.begin(), idx.end(), Index(0));
  std::stable_sort(idx.begin(), idx.end(), [&](Index a, Index b) {
    const double ma = std::abs(values(a)), mb = std::abs(values(b));
    if (ma != mb) return ma < mb;
    return rank[a] < rank[b];
  });
  idx.resize(count);
  return idx;
}

namespace {

ModalSolution in_label_order(const VectorXcd& values, const MatrixXcd* vectors,
                             const std::vector<bool>& controller = {},
                             const MatrixXcd* left = nullptr) {
  const ModeLabels labels = label_modes(values, controller);
  const Index m = values.size();
  ModalSolution out;
  out.values.resize(m);
  out.whirl.resize(m);
  out.number.resize(m);
  if (vectors) out.vectors.resize(vectors->rows(), m);
  if (left) out.left.resize(left->rows(), m);
  for (Index k = 0; k < m; ++k) {
    const Index src = labels.order(k);
    out.values(k) = values(src);
    out.whirl(k) = labels.whirl(src);
    out.number(k) = labels.number(src);
    if (vectors) out.vectors.col(k) = vectors->col(src);
    if (left) out.left.col(k) = left->col(src);
  }
  return out;
}

}  // namespace

namespace {
// A controller with a pole at 0 other than its integrator's (a user's factor's):
// the shift-invert operator has no shift there (the integrator's state is a border
// of its band system, arnoldi.cpp).
bool pole_at_zero(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains) {
  for (Index b = 0; b < rotor.n_bearings(); ++b) {
    const Realization r = rotor.controller_realization(b, gains);
    const Index k = r.A.rows(), i = r.integrator;
    if (k == 0 || (i >= 0 && k == 1)) continue;
    MatrixXd A = r.A;
    if (i >= 0) {  // A without the integrator's row and column
      A.resize(k - 1, k - 1);
      for (Index l = 0, p = 0; l < k; ++l) {
        if (l == i) continue;
        for (Index m = 0, q = 0; m < k; ++m)
          if (m != i) A(p, q++) = r.A(l, m);
        ++p;
      }
    }
    const Eigen::PartialPivLU<MatrixXd> lu(A);
    if (!(std::abs(lu.determinant()) > 0.0) || !(lu.rcond() > 1e-14)) return true;
  }
  return false;
}
}  // namespace

void require_dense_size(const Rotor& rotor) {
  if (rotor.n_dof() > kMaxDenseDof) {
    std::ostringstream msg;
    msg << "the full eigen-solve is dense (O(n^3) in the " << rotor.n_dof()
        << " DOF of this model) and limited to " << kMaxDenseDof << " DOF ("
        << kMaxDenseDof / 2 - 1 << " elements): ";
    if (rotor.rational()) {
      msg << "ask for the lowest modes only (n_modes=N, CLI --modes N: a Krylov "
             "solve with the controller and pedestal states, of any size)";
    } else {
      msg << "ask for the lowest modes only (n_modes=N, CLI --modes N, a Krylov "
             "solve of any size)";
    }
    throw InvalidArgument(msg.str());
  }
}

namespace {

// Ritz values within this (relative) of one another are one cluster: a single
// group of modes that Ritz values cannot tell apart (refine_ritz_pair's gap rule,
// refine_deflated's second vector, refine_group / refine_cluster, the widened cut
// of krylov_modes_from).
constexpr double kRitzCluster = 1e-4;

// Two refined eigenvalues that are one (1e-10 relative, or of 1 near 0).
bool same_eigenvalue(Complex a, Complex b) {
  return std::abs(a - b) < 1e-10 * std::max(std::abs(a), 1.0);
}

// u made T'-orthogonal to a normalized vector v of the eigenvalue mu (v^T T'(mu) v =
// 1): u -= (v^T T'(mu) u) v, T' symmetric. (A multiple eigenvalue's vectors.)
void deflate(const Rotor& rotor, double omega, const VectorXd& gains, Complex mu,
             const Eigen::Ref<const VectorXcd>& v, VectorXcd& u) {
  VectorXcd w;
  Complex uMu;
  derivative_products(rotor, omega, gains, mu, v, w, uMu);
  u -= (w.transpose() * u)(0) * v;
}

// normalize_mode() for a further vector of a multiple eigenvalue, after deflate():
// refused where u^T T' u is below 1e-8 ||T' u|| ||u|| (u nearly in the span of the
// vectors it was deflated of; normalize_mode's floor is 1e-11 of the max moduli).
bool normalize_in_eigenspace(const Rotor& rotor, double omega, const VectorXd& gains,
                             Complex lambda, VectorXcd& u) {
  VectorXcd w;
  Complex uMu;
  derivative_products(rotor, omega, gains, lambda, u, w, uMu);
  const Complex q = u.transpose() * w;
  if (!(std::abs(q) > 1e-8 * w.norm() * u.norm())) return false;
  u /= std::sqrt(q);
  fix_sign(u);
  return true;
}

// Ritz pair k of `ritz` (its value lambda, vector u) normalized (eq. 2-13) and
// refined by Newton. Ritz values of ill-conditioned modes (the rigid-body ones on
// fine meshes) are off by up to ~1e-3: Newton needs up to ~10 steps from there
// (more than the default 8, seen on the flywheel split 100 times); a refined value
// is accepted near its own Ritz value (1e-2 relative) and clearly nearer to it than
// to any other (0.3 of the gap) outside its cluster: the Ritz values within
// kRitzCluster of it. Those are one group of modes that Ritz values cannot tell
// apart (two controller modes of identical controllers, one per bearing, 0.29
// rad/s apart at |lambda| = 2.3e5 on the flywheel x25 with the built controllers,
// their Ritz values 4 rad/s off); the caller's check that no two refine onto one
// eigenvalue makes them a bijection. False otherwise (lambda, u then undefined). A
// rotor that is not symmetric (a sensor beside its actuator) by the two-sided
// Newton (refine_pair), its left vector w (w^T T' u = 1) in `left`.
bool refine_ritz_pair(const Rotor& rotor, double omega, const VectorXd& gains,
                      const VectorXcd& ritz, Index k, Complex& lam, VectorXcd& u,
                      VectorXcd* left = nullptr) {
  const bool two_sided = !rotor.symmetric();
  VectorXcd w;
  RefineStatus st;
  if (two_sided) {
    st = refine_pair(rotor, omega, gains, lam, u, w, 24);
  } else {
    Complex uMu;
    derivative_products(rotor, omega, gains, lam, u, w, uMu);
    const Complex q = u.transpose() * w;
    if (!(std::abs(q) > 0.0)) return false;
    u /= std::sqrt(q);
    st = refine_mode(rotor, omega, gains, lam, u, 24);
  }
  double gap = std::abs(ritz(k));
  for (Index l = 0; l < ritz.size(); ++l) {
    const double d = std::abs(ritz(l) - ritz(k));
    if (l != k && d > kRitzCluster * std::abs(ritz(k))) gap = std::min(gap, d);
  }
  if (!st.converged || std::abs(lam - ritz(k)) > 0.3 * gap ||
      std::abs(lam - ritz(k)) > 1e-2 * std::abs(ritz(k)))
    return false;
  if (two_sided) {
    if (left) *left = w;  // (refine_pair applied the sign rule to u and w)
  } else {
    fix_sign(u);
  }
  return true;
}

// Ritz pair l of `ritz` (its vector v) refined again, from v deflated of the mode
// (lam_k, u_k) that another Ritz value of its cluster refined onto (u_k^T T' u_k =
// 1: v - (u_k^T T' v) u_k). If it refines onto lam_k again, lam_k is a double
// eigenvalue when the deflated vector is a second eigenvector (backward error
// 1e-12, normalizable): two identical controllers with equal gains, one per
// bearing, of a rotor symmetric about its middle (tests/data/symmetric_rotor.toml
// with the built controllers: modes of the two controllers one value to 1e-14;
// Newton from both Ritz values found it, and 60 modes could not be computed).
// Symmetric rotors only; false if l is not within kRitzCluster of k, or does not
// refine.
bool refine_deflated(const Rotor& rotor, double omega, const VectorXd& gains,
                     const VectorXcd& ritz, Index k, Index l, const VectorXcd& v,
                     Complex lam_k, const VectorXcd& u_k, Complex& lam, VectorXcd& u) {
  if (!rotor.symmetric() ||
      std::abs(ritz(l) - ritz(k)) > kRitzCluster * std::abs(ritz(k)))
    return false;
  u = v;
  deflate(rotor, omega, gains, lam_k, u_k, u);
  lam = ritz(l);
  if (!refine_ritz_pair(rotor, omega, gains, ritz, l, lam, u)) return false;
  if (!same_eigenvalue(lam, lam_k)) return true;
  deflate(rotor, omega, gains, lam_k, u_k, u);  // (the second vector of the eigenspace)
  if (!(relative_residual(rotor, omega, gains, lam, u) <= 1e-12)) return false;
  return normalize_in_eigenspace(rotor, omega, gains, lam, u);
}

// The Ritz pairs of a cluster (Ritz values within kRitzCluster of each other, their
// vectors the columns of V) refined together (tried before Newton for each: a
// double eigenvalue makes Newton's bordered Jacobian singular, the other
// eigenvector its null vector; e.g. a real pole of two identical controllers, one
// per bearing, of a rotor symmetric about its middle). Each step:
// one inverse iteration of the block at lambda0 (the cluster's mean), W = T(lambda0)^-1
// T'(lambda0) V, then the cluster's values lambda0 + mu and vectors W y from the
// linearized projection (W^T T(lambda0) W + mu W^T T'(lambda0) W) y = 0 (T complex
// symmetric). Accepted when every pair's backward error is <= 1e-12; the vectors
// normalized (u^T T' u = 1; those of one value made T'-orthogonal). Symmetric
// rotors only.
bool refine_cluster(const Rotor& rotor, double omega, const VectorXd& gains,
                    MatrixXcd& V, VectorXcd& lam) {
  const Index n = rotor.n_dof(), m = V.cols();
  if (!rotor.symmetric() || m < 2) return false;
  const auto derivative = [&](Complex at, const MatrixXcd& X) {
    MatrixXcd Y(n, X.cols());
    for (Index j = 0; j < X.cols(); ++j) {
      VectorXcd w;
      Complex uMu;
      derivative_products(rotor, omega, gains, at, X.col(j), w, uMu);
      Y.col(j) = w;
    }
    return Y;
  };
  for (int it = 0; it < 6; ++it) {
    const Complex lam0 = lam.mean();
    BorderedBandLU lu(pencil(rotor, omega, gains, lam0), VectorXcd::Zero(n),
                      VectorXcd::Zero(n), 1.0);
    if (!lu.ok()) return false;
    MatrixXcd rhs = MatrixXcd::Zero(n + 1, m);
    rhs.topRows(n) = derivative(lam0, V);
    lu.solve(rhs);
    if (!rhs.allFinite()) return false;
    const MatrixXcd W = Eigen::HouseholderQR<MatrixXcd>(rhs.topRows(n)).householderQ() *
                        MatrixXcd::Identity(n, m);
    MatrixXcd TW(n, m);
    for (Index j = 0; j < m; ++j) {
      VectorXcd r;
      pencil_product(rotor, omega, gains, lam0, W.col(j), r);
      TW.col(j) = r;
    }
    const MatrixXcd A0 = W.transpose() * TW, A1 = W.transpose() * derivative(lam0, W);
    const Eigen::FullPivLU<MatrixXcd> a1(A1);
    if (!a1.isInvertible()) return false;
    const Eigen::ComplexEigenSolver<MatrixXcd> es(-a1.solve(A0));
    if (es.info() != Eigen::Success) return false;
    lam = lam0 + es.eigenvalues().array();
    V = W * es.eigenvectors();
    bool done = true;
    for (Index j = 0; j < m; ++j)
      done = done && relative_residual(rotor, omega, gains, lam(j), V.col(j)) <= 1e-12;
    if (!done) continue;
    for (Index j = 0; j < m; ++j) {  // (normalized; one value's vectors T'-orthogonal)
      VectorXcd u = V.col(j);
      for (Index i = 0; i < j; ++i)
        if (same_eigenvalue(lam(i), lam(j)))
          deflate(rotor, omega, gains, lam(i), V.col(i), u);
      if (!normalize_in_eigenspace(rotor, omega, gains, lam(j), u)) return false;
      V.col(j) = u;
    }
    return true;
  }
  return false;
}

// The lowest max_modes modes from shift-invert Arnoldi (arnoldi.hpp), each
// normalized and refined by Newton. False if Arnoldi cannot certify its selection or
// a refinement fails (the caller then solves densely).
bool krylov_modes_from(const Rotor& rotor, double omega, const VectorXd& gains,
                       Index max_modes, Index extra, double shift, bool vectors,
                       ModalSolution& out);

bool krylov_modes(const Rotor& rotor, double omega, const VectorXd& gains,
                  Index max_modes, bool vectors, ModalSolution& out) {
  // The highest selected Ritz pairs are the least converged (on fine meshes a few
  // end up nearer a neighbour after refinement): then again with a few more modes
  // asked of Arnoldi, the selected ones well inside its converged set. A rotor
  // free or nearly free in some direction (K singular to working precision): the
  // same with a small positive shift, 10 slow_mode_radius (arnoldi.hpp).
  const Index all = rotor.n_modes(gains);
  const double radius = slow_mode_radius(rotor, gains);
  for (const double shift : {0.0, 10.0 * radius}) {
    // (the shift only for a rotor that is nearly free: one with slow modes; on
    // soft bearings the rigid modes are well resolved, and the failure is not theirs)
    if (shift != 0.0 && slow_modes(rotor, omega, gains, radius).empty()) break;
    for (const Index extra : {Index(0), Index(4), Index(12)}) {
      if (max_modes + extra > all) break;
      if (krylov_modes_from(rotor, omega, gains, max_modes, extra, shift, vectors, out))
        return true;
    }
  }
  return false;
}

bool krylov_modes_from(const Rotor& rotor, double omega, const VectorXd& gains,
                       Index max_modes, Index extra, double shift, bool vectors,
                       ModalSolution& out) {
  // (two Ritz values more than selected: those whose |lambda| is within
  // kRitzCluster of the cut's, which Ritz values cannot order, are refined too, and
  // the max_modes of smallest refined |lambda| kept; an independent review found
  // the Ritz values of a Pade pair of the two bearings' identical controllers
  // refined onto the pair's other members beyond the cut, 2.5e-7 larger, taken
  // for the 58 lowest modes)
  const Index asked = std::min(rotor.n_modes(gains), max_modes + extra + 2);
  const LowModes low = lowest_modes_arnoldi(rotor, omega, gains, asked, shift);
  if (!low.ok) return false;
  Index count = max_modes;  // the cut, after the values across it
  const double cut =
      max_modes > 0 ? (1.0 + kRitzCluster) * std::abs(low.values(max_modes - 1)) : 0.0;
  while (count < low.values.size() && std::abs(low.values(count)) <= cut) ++count;
  if (count > max_modes && count == low.values.size() && asked < rotor.n_modes(gains))
    return false;  // (more may lie across the cut: more of Arnoldi's modes)
  VectorXcd values = low.values.head(count);
  MatrixXcd U = low.vectors.leftCols(count);
  // Ritz values within 1e-7 of the frequency scale of 0: rigid-body zeros or
  // slow modes of a nearly free rotor, from the reduction (slow_modes.hpp) as in
  // rotor_modes(); Newton cannot resolve them.
  // With a shift (K singular to working precision, krylov_modes()) the rigid-body
  // Ritz values of a fine mesh are off by O(1) (P(shift) is as ill-conditioned as
  // K there): all of the rigid block's roots (up to 4: the slow pair and the
  // damped pair) come from the reduction, up to a clear gap below the flexible
  // modes (a factor of 10 in |lambda|).
  std::vector<bool> slow(static_cast<std::size_t>(count), false);
  {
    const double radius = slow_mode_radius(rotor, gains);
    double zero = radius;
    if (shift != 0.0) {
      std::vector<double> a;
      for (Index k = 0; k < low.values.size(); ++k)
        a.push_back(std::abs(low.values(k)));
      std::sort(a.begin(), a.end());
      for (std::size_t k = 1; k < a.size() && k <= 4; ++k)
        if (a[k] >= 10.0 * a[k - 1]) zero = std::max(zero, 0.1 * a[k]);
    }
    double gap = std::numeric_limits<double>::infinity();
    bool any = false;
    for (Index k = 0; k < low.values.size(); ++k) {
      if (std::abs(low.values(k)) > zero) {
        gap = std::min(gap, std::abs(low.values(k)));
      } else {
        any = any || k < count;
      }
    }
    if (any) {
      bool integrators = false;
      if (rotor.controlled())
        for (Index b = 0; b < rotor.n_bearings(); ++b)
          integrators = integrators || gains(2 * rotor.n_bearings() + b) != 0.0;
      std::vector<SlowMode> found =
          slow_modes(rotor, omega, gains, std::min(zero, 0.1 * gap));
      std::vector<bool> used(found.size(), false);
      for (Index k = 0; k < count; ++k) {
        if (std::abs(values(k)) > zero) continue;
        const Index best =
            nearest_slow_mode(found, values(k), U.col(k), 1e-12 * zero, &used);
        // (none within 1e-7 of the frequency scale: the reduction could not resolve
        // it, the next try; beyond that, in the shift's wider rigid block, Newton;
        // and Newton for an integrator's slow mode, which the reduction does not
        // take (slow_modes.hpp) and the operator resolves (its state is a border,
        // arnoldi.hpp): a stiff support beside PID bearings put 2C at |lambda| =
        // 0.70, within the radius of the flywheel split 25 times)
        if (best < 0) {
          if (std::abs(values(k)) <= radius && !integrators) return false;
          continue;
        }
        SlowMode& sm = found[static_cast<std::size_t>(best)];
        used[static_cast<std::size_t>(best)] = true;
        if (!normalize_mode(rotor, omega, gains, sm.value, sm.vector)) {
          if (!vectors) {
            values(k) = sm.value;
            slow[k] = true;
            continue;
          }
          std::ostringstream msg;
          msg << "the rotor has rigid-body modes (eigenvalue " << sm.value
              << "): it is free in some direction and the mode is defective, so its "
                 "eigenvectors cannot be normalized by u^T T'(lambda) u = 1; add "
                 "bearings or ask for eigenvalues only";
          throw NumericalError(msg.str());
        }
        values(k) = sm.value;
        U.col(k) = sm.vector;
        slow[k] = true;
      }
    }
  }
  // Sensors beside actuators: the left vectors too (two-sided Newton); not with
  // slow modes (their left vectors are not computed here: the dense path).
  const bool two_sided = !rotor.symmetric();
  if (two_sided && std::any_of(slow.begin(), slow.end(), [](bool b) { return b; }))
    return false;
  MatrixXcd Wl = two_sided ? MatrixXcd::Zero(U.rows(), count) : MatrixXcd();
  std::vector<bool> done;                        // (refined with its cluster)
  std::vector<std::pair<Index, Index>> doubles;  // (k, l): a double eigenvalue
  // A cluster (Ritz values within kRitzCluster of each other, up to 4) together
  // (refine_cluster: Newton's Jacobian is singular at a double eigenvalue, and its
  // checked solves then fell back to dense LUs of the whole system, 2.4 s for a
  // double pole of two notch controllers at 1052 DOF); where that fails, and for the
  // others, each by Newton.
  const auto refine_group = [&](Index k) {
    if (!rotor.symmetric()) return false;
    std::vector<Index> members;
    for (Index l = 0; l < low.values.size(); ++l)
      if (std::abs(low.values(l) - low.values(k)) <=
          kRitzCluster * std::abs(low.values(k)))
        members.push_back(l);
    const Index m = static_cast<Index>(members.size());
    if (m < 2 || m > 4 || members.back() >= count) return false;
    MatrixXcd V(U.rows(), m);
    VectorXcd lams(m);
    for (Index j = 0; j < m; ++j) {
      const Index l = members[static_cast<std::size_t>(j)];
      if (slow[l] || done[l]) return false;
      V.col(j) = low.vectors.col(l);
      lams(j) = low.values(l);
    }
    if (!refine_cluster(rotor, omega, gains, V, lams)) return false;
    // (the members, in order of |lambda| as the Ritz values, onto the values so)
    std::vector<Index> order(static_cast<std::size_t>(m));
    std::iota(order.begin(), order.end(), Index(0));
    std::sort(order.begin(), order.end(),
              [&](Index a, Index b) { return std::abs(lams(a)) < std::abs(lams(b)); });
    for (Index j = 0; j < m; ++j) {
      const Index l = members[static_cast<std::size_t>(j)];
      const Index o = order[static_cast<std::size_t>(j)];
      values(l) = lams(o);
      U.col(l) = V.col(o);
      done[l] = true;
    }
    for (Index i = 0; i < m; ++i)
      for (Index j = i + 1; j < m; ++j)
        if (same_eigenvalue(values(members[i]), values(members[j])))
          doubles.emplace_back(members[i], members[j]);
    return true;
  };
  const auto refine_from = [&](Index from) {
    done.resize(static_cast<std::size_t>(count), false);
    for (Index k = from; k < count; ++k) {
      if (slow[k] || done[k] || refine_group(k)) continue;
      VectorXcd u = U.col(k), w;
      Complex lam = values(k);
      if (!refine_ritz_pair(rotor, omega, gains, low.values, k, lam, u, &w))
        return false;
      values(k) = lam;
      U.col(k) = u;
      if (two_sided) Wl.col(k) = w;
    }
    return true;
  };
  if (!refine_from(0)) return false;
  // The cut widened by the Ritz values' measured error delta (their change in
  // refinement, over the upper half of the selection): a mode whose Ritz value lies
  // beyond it by less than 2 delta may be below it. (Ritz values are 1e-8 right on
  // the flywheel x12 with controllers; an independent review saw a symmetric rotor
  // with a notch take a mode 6.4e-4 above the 56th when they were 4e-4 off.)
  for (Index from = count;; from = count) {
    double delta = 0.0;
    const double top = max_modes > 0 ? std::abs(low.values(max_modes - 1)) : 0.0;
    for (Index k = 0; k < count; ++k)
      if (!slow[k] && std::abs(low.values(k)) >= 0.5 * top)
        delta = std::max(delta,
                         std::abs(values(k) - low.values(k)) / std::abs(low.values(k)));
    const double wide = (1.0 + kRitzCluster + 2.0 * delta) * top;
    while (count < low.values.size() && std::abs(low.values(count)) <= wide) ++count;
    if (count == from) break;
    if (count == low.values.size() && asked < rotor.n_modes(gains)) return false;
    values.conservativeResize(count);
    U.conservativeResize(Eigen::NoChange, count);
    if (two_sided) Wl.conservativeResize(Eigen::NoChange, count);
    for (Index k = from; k < count; ++k) {
      values(k) = low.values(k);
      U.col(k) = low.vectors.col(k);
      if (two_sided) Wl.col(k).setZero();
    }
    slow.resize(static_cast<std::size_t>(count), false);
    if (!refine_from(from)) return false;
  }
  // Two Ritz values refined onto one eigenvalue: within a cluster (Newton from
  // each took the same member, seen for the two controllers' modes above), the
  // second again from its Ritz vector deflated of the first's mode (u_k^T T' u_k =
  // 1: u - (u_k^T T' u) u_k); otherwise, or if that fails too, no solution.
  Index deflated = 0;
  for (Index k = 0; k < count; ++k) {
    for (Index l = k + 1; l < count; ++l) {
      if (slow[k] && slow[l]) continue;  // (two exact zeros are two modes)
      if (!same_eigenvalue(values(k), values(l))) continue;
      if (std::find(doubles.begin(), doubles.end(), std::make_pair(k, l)) !=
          doubles.end())
        continue;
      if (slow[k] || slow[l] || ++deflated > count) return false;
      Complex lam;
      VectorXcd u;
      if (!refine_deflated(rotor, omega, gains, low.values, k, l, low.vectors.col(l),
                           values(k), U.col(k), lam, u))
        return false;
      values(l) = lam;
      U.col(l) = u;
      if (same_eigenvalue(values(k), lam)) doubles.emplace_back(k, l);
      k = -1;  // (again from the start: the new value may meet another)
      break;
    }
  }
  if (count > max_modes) {  // the max_modes of smallest |lambda| after refinement
    std::vector<Index> order(static_cast<std::size_t>(count));
    std::iota(order.begin(), order.end(), Index(0));
    std::stable_sort(order.begin(), order.end(), [&](Index a, Index b) {
      return std::abs(values(a)) < std::abs(values(b));
    });
    order.resize(static_cast<std::size_t>(max_modes));
    std::sort(order.begin(), order.end());
    VectorXcd v(max_modes);
    MatrixXcd Uk(U.rows(), max_modes), Wk(Wl.rows(), two_sided ? max_modes : 0);
    std::vector<bool> sk(static_cast<std::size_t>(max_modes));
    for (Index r = 0; r < max_modes; ++r) {
      const Index k = order[static_cast<std::size_t>(r)];
      v(r) = values(k);
      Uk.col(r) = U.col(k);
      if (two_sided) Wk.col(r) = Wl.col(k);
      sk[static_cast<std::size_t>(r)] = slow[static_cast<std::size_t>(k)];
    }
    values.swap(v);
    U.swap(Uk);
    Wl.swap(Wk);
    slow.swap(sk);
  }
  // Controller modes (controlled rotors): by their share of u^T T' u (as the dense
  // path labels them)
  std::vector<bool> mask;
  if (rotor.rational()) {
    mask.assign(static_cast<std::size_t>(max_modes), false);
    for (Index k = 0; k < max_modes; ++k) {
      const VectorXcd w = two_sided ? VectorXcd(Wl.col(k)) : VectorXcd();
      mask[k] =
          !slow[k] && controller_share(rotor, omega, gains, values(k), U.col(k),
                                       two_sided ? &w : nullptr) > kControllerShare;
    }
  }
  out = in_label_order(values, vectors ? &U : nullptr, mask,
                       two_sided && vectors ? &Wl : nullptr);
  out.max_real = std::numeric_limits<double>::quiet_NaN();
  return true;
}

// Every mode by the dense solve (stability_margin()'s dense path).
StabilityMargin dense_margin(const Rotor& rotor, double omega,
                             const Eigen::Ref<const VectorXd>& gains) {
  StabilityMargin out;
  out.max_real = rotor_modes(rotor, omega, gains, false, 0).max_real;
  out.radius = std::numeric_limits<double>::infinity();
  return out;
}

// The modes within the band R (header), by shift-invert Arnoldi in disks.
StabilityMargin krylov_margin(const Rotor& rotor, double omega,
                              const Eigen::Ref<const VectorXd>& gains, double floor,
                              double R) {
  StabilityMargin out;
  const VectorXd g = gains;
  out.radius = R;
  const auto fail = [&](const char* why, Complex center, double radius) {
    std::ostringstream msg;
    msg << "the stability of this model (" << rotor.n_dof()
        << " DOF, by shift-invert Arnoldi) could not be decided: " << why
        << " (the modes within " << radius << " rad/s of " << center.real()
        << (center.imag() < 0 ? " - " : " + ") << std::abs(center.imag()) << "j)";
    return NumericalError(msg.str());
  };
  // The disks: |lambda| <= r0 about 0, then along each half of the imaginary axis
  // disks about 2 a j of radius a, covering [a, 3 a] of the axis, a doubling from
  // r0 / 2 until the band R is covered. Ritz values near a disk's edge are the least
  // accurate (seen 1.5 % off on the flywheel split 100 times), so only those within
  // 0.8 of its radius must refine onto their own mode; those outside refine onto
  // some mode, or are left to the neighbouring disk. Those inner disks overlap: the
  // region covered holds every lambda with |lambda| <= 0.8 r0 and every lambda
  // within 0.24 |Im lambda| of the imaginary axis up to R. Not covered: a mode
  // beyond 0.8 r0 that grows faster than that (a divergence, a real root, is one of
  // the rigid modes on a negative net stiffness, well inside r0 = twice the
  // retained modes in a descent; disks about points of the positive real axis cost
  // 6x more: all modes there are nearly equidistant); in a descent a mode reaches
  // that region only by crossing the axis within the band, where it is seen, unless
  // one step carries it across the whole strip.
  const double r0 = std::min(R, std::max(floor, R / 64.0));
  std::vector<std::pair<Complex, double>> disks{{Complex(0.0), r0}};
  for (const Complex ray : {Complex(0.0, 1.0), Complex(0.0, -1.0)})
    for (double a = 0.5 * r0; a < R; a *= 2.0) disks.emplace_back(ray * (2.0 * a), a);
  std::vector<Complex> found;
  out.max_real = -std::numeric_limits<double>::infinity();
  for (const auto& [center, radius] : disks) {
    const ModesWithin w = modes_within(rotor, omega, gains, center, radius);
    if (!w.ok)
      throw fail("shift-invert Arnoldi did not converge, or the rotor is nearly free",
                 center, radius);
    // (the gap of each Ritz value to the others, those beyond the disk included)
    VectorXcd ritz(w.values.size() + w.beyond.size());
    ritz << w.values, w.beyond;
    // (this disk's refined modes by Ritz index: two Ritz values of one disk must not
    // refine onto one mode, or the other's mode would be lost; within a cluster the
    // second again from its deflated Ritz vector, as for the lowest modes)
    std::vector<std::pair<Index, Complex>> mine;
    std::vector<VectorXcd> mine_u;
    for (Index k = 0; k < w.values.size(); ++k) {
      Complex lam = w.values(k);
      VectorXcd u = w.vectors.col(k);
      const bool inner = std::abs(w.values(k) - center) <= 0.8 * radius;
      if (!refine_ritz_pair(rotor, omega, g, ritz, k, lam, u)) {
        if (!inner) continue;
        throw fail("a mode's Ritz pair did not refine", center, radius);
      }
      bool lost = false;
      for (std::size_t i = 0, tries = 0; i < mine.size() && !lost; ++i) {
        if (!same_eigenvalue(lam, mine[i].second)) continue;
        lost = ++tries > mine.size() ||
               !refine_deflated(rotor, omega, g, ritz, mine[i].first, k,
                                w.vectors.col(k), mine[i].second, mine_u[i], lam, u);
        if (lost && inner)
          throw fail("two Ritz values refined onto one mode", center, radius);
        if (same_eigenvalue(lam, mine[i].second)) break;  // (a double eigenvalue)
        i = static_cast<std::size_t>(-1);  // (again: the new value may meet another)
      }
      if (lost) continue;  // (beyond 0.8 of the radius: left to the neighbouring disk)
      mine.emplace_back(k, lam);
      mine_u.push_back(u);
      // (a mode of two overlapping disks: once)
      const bool seen = std::any_of(found.begin(), found.end(), [&](Complex f) {
        return std::abs(f - lam) <= 1e-8 * std::abs(lam);
      });
      if (seen) continue;
      found.push_back(lam);
      out.max_real = std::max(out.max_real, lam.real());
    }
  }
  if (found.empty()) throw fail("no mode in the band (raise floor)", Complex(0.0), R);
  out.values =
      Eigen::Map<const VectorXcd>(found.data(), static_cast<Index>(found.size()));
  return out;
}

}  // namespace

StabilityMargin stability_margin(const Rotor& rotor, double omega,
                                 const Eigen::Ref<const VectorXd>& gains, double floor,
                                 bool krylov) {
  const bool dense_ok = rotor.n_dof() <= kMaxDenseDof;
  // (within the dense limit also where modes beyond the band may grow: a sensor
  // beside its actuator, or circulatory cross-coupling; an independent review saw
  // an ideal PID with the sensor beside miss a mode at Re lambda = +17 1/s,
  // |lambda| = 5.9e5, far beyond its band of 1.3e4 rad/s; and a negative kd, whose
  // damping destabilizes modes up to 1e6 rad/s. Collocated controllers with kd >=
  // 0 and passive parts cannot destabilize modes above their controllers' poles.)
  bool band_suffices = rotor.symmetric() && !rotor.cross_coupled();
  for (Index b = 0; b < rotor.n_bearings(); ++b)
    band_suffices = band_suffices && gains(rotor.n_bearings() + b) >= 0.0;
  if (!krylov && (rotor.n_dof() <= kMaxDenseCheckDof || (dense_ok && !band_suffices)))
    return dense_margin(rotor, omega, gains);
  const double R = stability_radius(rotor, gains, floor);
  // (up to the dense limit, where the Krylov check has no band or no operator, or
  // cannot decide: the dense solve, as below kMaxDenseCheckDof)
  const bool no_operator = pole_at_zero(rotor, gains);
  if (!krylov && dense_ok && (!(R > 0.0) || no_operator))
    return dense_margin(rotor, omega, gains);
  if (!(R > 0.0))
    throw InvalidArgument(
        "floor must be > 0 [rad/s] for a model whose controllers have no pole away "
        "from 0 (it sets the band of the check: e.g. twice the highest mode of "
        "interest)");
  if (no_operator)
    throw InvalidArgument(
        "the stability check beyond the dense limit has no Krylov operator for a "
        "controller factor with a pole at 0: use fewer elements, or move that pole "
        "off 0");
  if (krylov || !dense_ok) return krylov_margin(rotor, omega, gains, floor, R);
  try {
    return krylov_margin(rotor, omega, gains, floor, R);
  } catch (const NumericalError&) {
    return dense_margin(rotor, omega, gains);
  }
}

ModalSolution rotor_modes(const Rotor& rotor, double omega,
                          const Eigen::Ref<const VectorXd>& gains, bool vectors,
                          Index max_modes) {
  Index all = 2 * rotor.n_dof();
  // A few of many modes: Krylov (and the only way for models beyond the dense
  // limit); the dense solve if it cannot certify its selection.
  // A controlled rotor, or one on pedestals (its Krylov space has the controller
  // states and the pedestals' DOFs, arnoldi.hpp), beyond kMaxDenseCheckDof: below
  // it the dense closed loop labels its modes from all of them (its O(n^3) cost
  // was 7.8 s at 506 DOF, the start of every descent). Sensors beside the
  // actuators: two-sided refinement.
  const bool ctl = rotor.rational();
  const bool big = rotor.n_dof() > kMaxDenseDof;
  const bool krylov =
      !ctl || (rotor.n_dof() > kMaxDenseCheckDof && !pole_at_zero(rotor, gains));
  if (ctl) all = rotor.n_modes(gains);
  if (ctl && big && !krylov) {
    std::ostringstream msg;
    msg << "the " << rotor.n_dof() << " DOF of this model are beyond the dense "
        << "eigen-solve's limit of " << kMaxDenseDof << " DOF, and a controller "
        << "factor with a pole at 0 is solved densely at any n_modes (the Krylov "
        << "solve has no shift there): use fewer elements, or move that pole off 0";
    throw InvalidArgument(msg.str());
  }
  if (krylov && max_modes > 0 && max_modes < all &&
      (rotor.n_dof() > kMaxDenseDof || 2 * max_modes + 20 < all)) {
    ModalSolution s;
    if (krylov_modes(rotor, omega, gains, max_modes, vectors, s)) return s;
    if (rotor.n_dof() > kMaxDenseDof) {
      std::ostringstream msg;
      msg << "the " << max_modes << " lowest modes of this model (" << rotor.n_dof()
          << " DOF) could not be computed: shift-invert Arnoldi did not converge or "
             "its eigenpairs did not refine, and the model is beyond the dense "
             "eigen-solve's limit of "
          << kMaxDenseDof
          << " DOF (a mesh this fine is ill-conditioned, or the rotor is nearly "
             "free, its bearings' net static stiffness cancelling: use fewer "
             "elements)";
      throw NumericalError(msg.str());
    }
  }
  require_dense_size(rotor);
  const MatrixXd M = rotor.M();
  const MatrixXcd D = rotor.D(omega, gains);
  const MatrixXcd K = rotor.K(gains);
  // The dense solve and the normalization u^T T'(lambda) u = 1 (eq. 2-13): of the
  // QEP, or of a controlled rotor's closed loop with its controller states.
  const auto dense_solve = [&](bool with_vectors) {
    return ctl ? solve_closed_loop(rotor, omega, gains, with_vectors)
               : solve_quadratic(M, D, K, with_vectors);
  };
  const QuadraticEigen schur = dense_solve(false);
  const Index n = rotor.n_dof(), m = schur.values.size();
  VectorXcd values = schur.values;
  MatrixXcd U = MatrixXcd::Zero(n, m);
  std::vector<bool> refined(m, false);
  QuadraticEigen dense;  // companion eigenvectors, computed only if needed
  const double normM = infinity_norm(M), normD = infinity_norm(D);
  // Sensors beside actuators: left eigenvectors too, normalized w^T T' u = 1
  // (refine.hpp: left_vector, refine_pair).
  const bool two_sided = !rotor.symmetric();
  MatrixXcd Wl = two_sided ? MatrixXcd::Zero(n, m) : MatrixXcd();
  VectorXcd last_left;  // of the last normalize() (two-sided)
  const auto normalize = [&](Complex lam, Eigen::Ref<VectorXcd> u) {
    if (two_sided) {
      const VectorXcd ur = u;
      return left_vector(rotor, omega, gains, lam, ur, last_left);
    }
    return ctl ? normalize_mode(rotor, omega, gains, lam, u)
               : normalize_mode(M, D, lam, u, normM, normD);
  };

  // The dense eigenvector of Schur eigenvalue j: column j when the solve with
  // vectors ordered its eigenvalues alike (the same QR iteration), so that the
  // modes of a repeated eigenvalue get distinct columns; else the nearest value.
  const auto dense_column = [&](const QuadraticEigen& dense, Index j) {
    const VectorXd distance = (dense.values.array() - schur.values(j)).abs();
    Index nearest = 0;
    const double best = distance.minCoeff(&nearest);
    return distance(j) <= best ? j : nearest;
  };
  const auto accept = [&](Index k, Complex lam, VectorXcd u) {
    // Newton from (lam, u); keep it unless it failed or wandered off.
    Complex lam0 = lam;
    VectorXcd w;
    const RefineStatus st = two_sided ? refine_pair(rotor, omega, gains, lam, u, w)
                                      : refine_mode(rotor, omega, gains, lam, u);
    // Schur eigenvalues carry an absolute error ~ eps s cond: allow for it.
    if (!st.converged ||
        std::abs(lam - lam0) > 1e-6 * std::abs(lam0) + 1e-9 * schur.scale)
      return false;
    if (two_sided) {
      Wl.col(k) = w;  // refine_pair applied the sign rule to u and w
    } else {
      fix_sign(u);
    }
    values(k) = lam;
    U.col(k) = u;
    refined[k] = true;
    return true;
  };
  // The modes to refine: all, or the lowest max_modes (smallest |lambda|).
  std::vector<Index> selected;
  if (max_modes < 0 || max_modes >= m) {
    for (Index k = 0; k < m; ++k) selected.push_back(k);
  } else {
    selected = lowest_modes(schur.values, max_modes);
  }
  const double zero = 1e-7 * schur.scale;
  // With K positive definite there is no zero eigenvalue: a tiny one is genuine
  // (e.g. a slow overdamped mode on soft, heavily damped bearings), whether it
  // refines or not.
  // (A controlled rotor: no rigid-body zero is assumed; a tiny eigenvalue is
  // refined like any other, e.g. a slow integrator mode.)
  const bool can_be_zero = !ctl && !rotor.stiffness_positive_definite(gains);
  // Eigenvalues within `zero` of 0: from the rigid-body reduction
  // (slow_modes.hpp), exact rigid-body zeros told from genuine slow modes; they
  // replace the Schur values they are nearest to (which no solve on the assembled
  // matrices resolves).
  std::vector<bool> slow(m, false);
  std::vector<Index> near_zero;
  const double slow_radius = slow_mode_radius(rotor, gains);
  for (const Index k : selected)
    if (std::abs(values(k)) <= slow_radius) near_zero.push_back(k);
  if (!near_zero.empty()) {
    // (the reduction's expansion about 0 needs the other eigenvalues well outside)
    double gap = std::numeric_limits<double>::infinity();
    for (Index k = 0; k < m; ++k)
      if (std::abs(values(k)) > slow_radius) gap = std::min(gap, std::abs(values(k)));
    for (SlowMode& sm :
         slow_modes(rotor, omega, gains, std::min(slow_radius, 0.1 * gap))) {
      Index best = -1;
      for (const Index k : near_zero) {
        if (slow[k]) continue;
        if (best < 0 || std::abs(schur.values(k) - sm.value) <
                            std::abs(schur.values(best) - sm.value))
          best = k;
      }
      if (best < 0) break;
      slow[best] = true;
      values(best) = sm.value;
      if (normalize(sm.value, sm.vector)) {
        U.col(best) = sm.vector;
        if (two_sided) Wl.col(best) = last_left;
        refined[best] = true;
      } else if (vectors) {
        std::ostringstream msg;
        msg << "the rotor has rigid-body modes (eigenvalue " << sm.value
            << (sm.exact_zero ? " exactly: the net static stiffness is zero to "
                                "working precision"
                              : "")
            << "): it is free in some direction and the mode is defective, so its "
               "eigenvectors cannot be normalized by u^T T'(lambda) u = 1; add "
               "bearings or ask for eigenvalues only";
        throw NumericalError(msg.str());
      }
    }
  }
  for (const Index k : selected) {
    if (slow[k]) continue;
    // A tiny eigenvalue is either genuine (it refines like any other) or the
    // defective double zero of a rigid-body mode (it cannot be refined).
    const bool tiny = can_be_zero && std::abs(values(k)) <= zero;
    VectorXcd u;
    if (null_vector(rotor, omega, gains, values(k), u) && normalize(values(k), u) &&
        accept(k, values(k), u)) {
      continue;
    }
    if (dense.vectors.size() == 0) dense = dense_solve(true);
    u = dense.vectors.col(dense_column(dense, k));
    const bool normalized = normalize(schur.values(k), u);
    if (normalized && accept(k, schur.values(k), u)) continue;
    if (normalized && !tiny) {
      U.col(k) = u;  // unrefined but normalized
      if (two_sided) Wl.col(k) = last_left;
      continue;
    }
    if (vectors) {
      std::ostringstream msg;
      if (tiny) {
        msg << "the rotor has rigid-body modes (eigenvalue " << values(k)
            << " is a defective zero to working precision): it is free in some "
               "direction, so its eigenvectors cannot be normalized by "
               "u^T (2 lambda M + D) u = 1; add bearings or ask for eigenvalues only";
      } else {
        msg << "mode with eigenvalue " << values(k)
            << " cannot be normalized by u^T (2 lambda M + D) u = 1: the product "
               "vanishes (a defective eigenvalue)";
      }
      throw NumericalError(msg.str());
    }
    if (tiny) values(k) = 0.0;
  }
  // Two modes refined onto the same eigenpair: one of them jumped branch (the
  // Schur values were apart), or the two are a (nearly) double eigenvalue whose
  // null vectors both found the same dominant direction (e.g. the translation and
  // tilt of a stiff shaft on identical soft, heavily damped bearings, both at
  // -k/c). The same eigenvector twice is told by its bi-orthogonality product,
  // u_k^T ((lambda_k + lambda_l) M + D) u_l: 0 for two modes, 1 for one. Keep their
  // Schur eigenvalues and distinct dense eigenvectors instead, the second made
  // bi-orthogonal to the first (exact for a double eigenvalue, eq. 2-13).
  // (The bi-orthogonality product is that of the QEP: not for a controlled rotor.)
  for (const Index k : selected) {
    for (const Index l : selected) {
      if (ctl || l <= k || !refined[k] || !refined[l] || slow[k] || slow[l]) continue;
      const double size = std::max(std::abs(values(k)), 1.0);
      if (std::abs(values(k) - values(l)) >= 1e-10 * size) continue;
      const Complex overlap =
          U.col(k).transpose() * (((values(k) + values(l)) * M + D) * U.col(l));
      if (std::abs(schur.values(k) - schur.values(l)) <= 1e-7 * size &&
          std::abs(overlap) < 0.5)
        continue;  // two modes of one double eigenvalue, already apart
      if (dense.vectors.size() == 0) dense = dense_solve(true);
      const Index src_k = dense_column(dense, k);
      Index src_l = dense_column(dense, l);
      if (src_l == src_k) {
        VectorXd distance = (dense.values.array() - schur.values(l)).abs();
        distance(src_k) = std::numeric_limits<double>::infinity();
        distance.minCoeff(&src_l);
      }
      values(k) = schur.values(k);
      values(l) = schur.values(l);
      U.col(k) = dense.vectors.col(src_k);
      U.col(l) = dense.vectors.col(src_l);
      normalize(values(k), U.col(k));
      const Complex c =
          U.col(k).transpose() * (((values(k) + values(l)) * M + D) * U.col(l));
      U.col(l) -= c * U.col(k);
      normalize(values(l), U.col(l));
      refined[k] = refined[l] = false;
      // Newton from these distinct starts; kept only if the two stay apart
      Complex lk = values(k), ll = values(l);
      VectorXcd uk = U.col(k), ul = U.col(l);
      const RefineStatus sk = refine_mode(rotor, omega, gains, lk, uk);
      const RefineStatus sl = refine_mode(rotor, omega, gains, ll, ul);
      const double moved = 1e-6 * std::abs(values(k)) + 1e-9 * schur.scale;
      if (sk.converged && sl.converged && std::abs(lk - values(k)) <= moved &&
          std::abs(ll - values(l)) <= moved &&
          std::abs(Complex(uk.transpose() * (((lk + ll) * M + D) * ul))) < 1e-6) {
        fix_sign(uk);
        fix_sign(ul);
        values(k) = lk;
        values(l) = ll;
        U.col(k) = uk;
        U.col(l) = ul;
        refined[k] = refined[l] = true;
      }
    }
  }
  // Controller modes (controlled rotors): by their share of u^T T' u, from the
  // mode's vector, or for a mode not selected from its null vector.
  std::vector<bool> mask;
  if (ctl && !selected.empty()) {
    mask.assign(static_cast<std::size_t>(m), false);
    std::vector<bool> chosen(m, false);
    for (const Index k : selected) chosen[k] = true;
    for (Index k = 0; k < m; ++k) {
      VectorXcd u = U.col(k);
      if (two_sided) last_left = Wl.col(k);
      if (!chosen[k] &&
          !(null_vector(rotor, omega, gains, values(k), u) && normalize(values(k), u)))
        continue;
      if (!(u.cwiseAbs().maxCoeff() > 0.0)) continue;
      const VectorXcd* left = two_sided ? &last_left : nullptr;
      mask[k] =
          controller_share(rotor, omega, gains, values(k), u, left) > kControllerShare;
    }
  }
  ModalSolution out;
  if (static_cast<Index>(selected.size()) == m) {
    out = in_label_order(values, vectors ? &U : nullptr, mask,
                         two_sided && vectors ? &Wl : nullptr);
  } else {
    // Label order of the whole set (with the refined values), restricted to the
    // selected modes.
    std::vector<bool> chosen(m, false);
    for (const Index k : selected) chosen[k] = true;
    const ModeLabels labels = label_modes(values, mask);
    const Index r = static_cast<Index>(selected.size());
    out.values.resize(r);
    out.whirl.resize(r);
    out.number.resize(r);
    if (vectors) out.vectors.resize(n, r);
    if (two_sided && vectors) out.left.resize(n, r);
    Index pos = 0;
    for (Index i = 0; i < m; ++i) {
      const Index src = labels.order(i);
      if (!chosen[src]) continue;
      out.values(pos) = values(src);
      out.whirl(pos) = labels.whirl(src);
      out.number(pos) = labels.number(src);
      if (vectors) out.vectors.col(pos) = U.col(src);
      if (two_sided && vectors) out.left.col(pos) = Wl.col(src);
      ++pos;
    }
  }
  out.max_real = values.real().maxCoeff();
  return out;
}

SpeedSweep sweep_speeds(const Rotor& rotor, const Eigen::Ref<const VectorXd>& omegas,
                        const Eigen::Ref<const VectorXd>& gains) {
  require_finite("speeds", omegas.data(), omegas.size());
  require_dense_size(rotor);
  rotor.check_gains(gains);
  // (a controlled rotor: as many as its closed loop has at the gains)
  const Index m = rotor.n_modes(gains);
  SpeedSweep out;
  out.values.resize(omegas.size(), m);
  out.whirl.resize(omegas.size(), m);
  out.number.resize(omegas.size(), m);
  for (Index s = 0; s < omegas.size(); ++s) {
    // Unrefined Schur eigenvalues (~1e-8 relative for the rigid modes, plenty for
    // a diagram); rigid-body zeros as in rotor_modes().
    const QuadraticEigen qe = solve_closed_loop(rotor, omegas(s), gains, false);
    VectorXcd values = qe.values;
    // tiny ones: rigid-body zeros or slow modes, as in rotor_modes()
    const double zero = slow_mode_radius(rotor, gains);
    std::vector<Index> near_zero;
    for (Index k = 0; k < values.size(); ++k)
      if (std::abs(values(k)) <= zero) near_zero.push_back(k);
    if (!near_zero.empty()) {
      std::vector<bool> taken(static_cast<std::size_t>(values.size()), false);
      double gap = std::numeric_limits<double>::infinity();
      for (Index k = 0; k < values.size(); ++k)
        if (std::abs(values(k)) > zero) gap = std::min(gap, std::abs(values(k)));
      for (const SlowMode& sm :
           slow_modes(rotor, omegas(s), gains, std::min(zero, 0.1 * gap))) {
        Index best = -1;
        for (const Index k : near_zero) {
          if (taken[k]) continue;
          if (best < 0 ||
              std::abs(qe.values(k) - sm.value) < std::abs(qe.values(best) - sm.value))
            best = k;
        }
        if (best < 0) break;
        taken[best] = true;
        values(best) = sm.value;
      }
      for (const Index k : near_zero) {  // (the reduction did not apply)
        if (taken[k]) continue;
        Complex lam = values(k);  // refine it, or it is a rigid-body zero
        VectorXcd u;
        const bool ok = null_vector(rotor, omegas(s), gains, lam, u) &&
                        refine_mode(rotor, omegas(s), gains, lam, u).converged;
        values(k) = ok ? lam : Complex(0.0);
      }
    }
    std::vector<bool> mask;  // controller modes, from their null vectors
    if (rotor.rational()) {
      mask.assign(static_cast<std::size_t>(values.size()), false);
      for (Index k = 0; k < values.size(); ++k) {
        VectorXcd u, w;
        if (!null_vector(rotor, omegas(s), gains, values(k), u)) continue;
        if (rotor.symmetric()) {
          if (normalize_mode(rotor, omegas(s), gains, values(k), u))
            mask[k] = controller_share(rotor, omegas(s), gains, values(k), u) >
                      kControllerShare;
        } else if (left_vector(rotor, omegas(s), gains, values(k), u, w)) {
          mask[k] = controller_share(rotor, omegas(s), gains, values(k), u, &w) >
                    kControllerShare;
        }
      }
    }
    const ModalSolution sol = in_label_order(values, nullptr, mask);
    out.values.row(s) = sol.values.transpose();
    out.whirl.row(s) = sol.whirl.transpose();
    out.number.row(s) = sol.number.transpose();
  }
  return out;
}

}  // namespace ambopt
