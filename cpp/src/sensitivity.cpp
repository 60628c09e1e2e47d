#include "ambopt/sensitivity.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "ambopt/bordered.hpp"
#include "ambopt/modal.hpp"
#include "ambopt/parallel.hpp"
#include "ambopt/refine.hpp"
#include "ambopt/slow_modes.hpp"

namespace ambopt {

namespace {

// G x from G's band (symmetric).
VectorXcd gyroscopic_product(const Rotor& rotor, const Eigen::Ref<const VectorXcd>& x) {
  const MatrixXd& Gb = rotor.gyroscopic().data();
  const Index n = rotor.n_dof(), bw = rotor.gyroscopic().bandwidth();
  VectorXcd Gx = VectorXcd::Zero(n);
  for (Index j = 0; j < n; ++j) {
    for (Index d = 0; d <= bw && j + d < n; ++d) {
      Gx(j + d) += Gb(d, j) * x(j);
      if (d > 0) Gx(j) += Gb(d, j) * x(j + d);
    }
  }
  return Gx;
}

// Right-hand sides of eq. 2-23 for all parameters (gains, then optionally Omega):
// -[(lambda D_,m + K_,m) u; 0.5 u^T D_,m u], with the last row times `last_row`
// (2 for the Newton Jacobian, whose bottom row is doubled).
MatrixXcd sensitivity_rhs(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains,
                          Complex lambda, const Eigen::Ref<const VectorXcd>& u,
                          bool with_speed, double last_row) {
  const Index n = rotor.n_dof(), nb = rotor.n_bearings(), ng = rotor.n_gains();
  const Index p = ng + (with_speed ? 1 : 0);
  MatrixXcd rhs = MatrixXcd::Zero(n + 1, p);
  std::vector<ControllerBasis> basis;  // one per bearing (rational rotors)
  if (rotor.rational()) {
    for (Index b = 0; b < nb; ++b)
      basis.push_back(rotor.controller_basis(b, lambda, gains, true, true));
  }
  for (Index m = 0; m < ng; ++m) {
    const Index dof = rotor.gain_dof(m);
    if (rotor.rational()) {
      // T_,m = kappa phi_m(lambda) e e^T, T'_,m = kappa phi_m'(lambda) e e^T
      // (phi_m of the bearing's term: rho^2 dC/dg on a pedestal)
      const Index q = rotor.gain_bearing(m);
      const Jet& phi = rotor.basis_term(basis[static_cast<std::size_t>(q)], m);
      const double kappa = rotor.spec().bearings[q].kappa;
      rhs(dof, m) = -kappa * phi.value * u(dof);
      rhs(n, m) = -0.5 * last_row * kappa * phi.d1 * u(dof) * u(dof);
      continue;
    }
    const double kappa = rotor.gain_derivative(m);
    const bool is_kd = m >= nb;  // D_,m = kappa e e^T for kd, K_,m for kp (eq. 2-22)
    rhs(dof, m) = -(is_kd ? lambda : Complex(1.0)) * kappa * u(dof);
    if (is_kd) rhs(n, m) = -0.5 * last_row * kappa * u(dof) * u(dof);
  }
  if (with_speed) {
    // D_,Omega = -j G
    const VectorXcd Gu = gyroscopic_product(rotor, u);
    const Complex mj(0.0, -1.0);
    rhs.col(ng).head(n) = -(lambda * mj) * Gu;
    rhs(n, ng) = -0.5 * last_row * mj * (u.transpose() * Gu)(0);
  }
  return rhs;
}

// Stopping rule of the corrector: relative steps below these leave the pair at
// round-off after the step (Newton is quadratic), and the Jacobian they were solved
// with is then within 1e-12 of the converged point, so are the sensitivities.
constexpr double kTrackTolLambda = 1e-12;
constexpr double kTrackTolVector = 1e-9;

struct PairState {
  Complex lambda;
  VectorXcd u;
  VectorXcd dlambda;  // (ng + 1)
  MatrixXcd du;       // (n, ng + 1)
  VectorXcd w;        // the left vector (a rotor that is not symmetric)
  MatrixXcd dw;       // (n, ng + 1)
};

// Right-hand sides of the sensitivity systems of a rotor that is not symmetric
// (T_,m = kappa phi_m e_a e_s^T at bearing q's actuator a and sensor s): with
// w^T T' u = 1 and its derivative split evenly between u and w (the gauge),
//   [T, T'u; w^T T', w^T T'' u / 2] [du; dl] = -[T_,m u; w^T T'_,m u / 2],
//   [T^T, T'^T w; u^T T'^T, w^T T'' u / 2] [dw; dl] = -[T_,m^T w; w^T T'_,m u / 2]
// (both give the same dl = -w^T T_,m u). `left`: the second one.
MatrixXcd sensitivity_rhs_two_sided(const Rotor& rotor,
                                    const Eigen::Ref<const VectorXd>& gains,
                                    Complex lambda, const VectorXcd& u,
                                    const VectorXcd& w, bool with_speed, bool left) {
  const Index n = rotor.n_dof(), nb = rotor.n_bearings(), ng = rotor.n_gains();
  const Index p = ng + (with_speed ? 1 : 0);
  MatrixXcd rhs = MatrixXcd::Zero(n + 1, p);
  std::vector<ControllerBasis> basis;
  for (Index b = 0; b < nb; ++b)
    basis.push_back(rotor.controller_basis(b, lambda, gains, true, true));
  for (Index m = 0; m < ng; ++m) {
    const Index q = rotor.gain_bearing(m), a = rotor.bearing_dof(q),
                s = rotor.sensor_dof(q);
    const Jet& phi = rotor.basis_term(basis[static_cast<std::size_t>(q)], m);
    const double kappa = rotor.spec().bearings[q].kappa;
    if (left) {
      rhs(s, m) = -kappa * phi.value * w(a);
    } else {
      rhs(a, m) = -kappa * phi.value * u(s);
    }
    rhs(n, m) = -0.5 * kappa * phi.d1 * w(a) * u(s);
  }
  if (with_speed) {  // T_,Omega = -j lambda G (G symmetric)
    const VectorXcd Gx = gyroscopic_product(rotor, left ? w : u);
    const Complex mj(0.0, -1.0);
    const VectorXcd& y = left ? u : w;
    rhs.col(ng).head(n) = -(lambda * mj) * Gx;
    rhs(n, ng) = -0.5 * mj * (y.transpose() * Gx)(0);
  }
  return rhs;
}

// The check of a sensitivity solve: the bordered solution's d lambda (its last
// row) against the first-order formula d lambda_m = y^T F_m / (y^T z), y the left
// vector, z = T' u and F_m = -T_,m u the right-hand side's first n rows (from
// T_,m u + T' u dlambda + T du = 0 times y^T), which needs no solve; relative to
// the sum of the formula's |terms|. They agree to ~1e-10 where the refined solve
// holds; on the flywheel split 300 times (6300 elements) 2 GMRES steps per
// correction left a rigid mode's d lambda / d kd 1.6e-3 off (and du 6e-3) while
// the preconditioned residual said 1e-12; 4 steps gave 4e-13. (The formula is the
// weaker of the two at slow or nearly defective pairs, y^T z ~ 0: there both
// solves agree and the formula does not.)
constexpr double kFirstOrderAgreement = 1e-6;
constexpr int kDeepInner = 8, kDeepProducts = 45;
double first_order_mismatch(const VectorXcd& y, const VectorXcd& z, const MatrixXcd& F,
                            const MatrixXcd& X) {
  const Index n = y.size();
  const Complex norm = (y.transpose() * z)(0);
  double worst = 0.0;
  for (Index c = 0; c < F.cols(); ++c) {
    const Complex first = (y.transpose() * F.col(c).head(n))(0) / norm;
    double terms = 0.0;  // (a gain's F_m has one entry: no |.| of the zeros)
    for (Index i = 0; i < n; ++i) {
      if (F(i, c) != 0.0) terms += std::abs(y(i)) * std::abs(F(i, c));
    }
    terms /= std::abs(norm);
    if (!(terms > 0.0)) continue;  // (no T_,m u: nothing to compare)
    const double e = std::abs(X(n, c) - first) / terms;
    worst =
        std::isfinite(e) ? std::max(worst, e) : std::numeric_limits<double>::infinity();
  }
  return worst;
}

// solve_refined() of a sensitivity system [T, b; c^T, d] X = F (X holding F),
// checked by first_order_mismatch() with the vectors y (the left vector; u for
// the transposed system) and z = T' u (T'^T w). Where they disagree, solved again
// with a deeper GMRES per correction (kDeepInner steps), which is kept if it
// agrees with the formula or with the first solve (the formula's own failing,
// above). False if it agrees with neither.
bool solve_sensitivities(const Rotor& rotor, double omega, const VectorXd& gains,
                         Complex lambda, bool transposed, const VectorXcd& b,
                         const VectorXcd& c, Complex d, const BorderedSolver& solver,
                         const VectorXcd& y, const VectorXcd& z, MatrixXcd& X,
                         double tol) {
  const MatrixXcd F = X;
  solve_refined(rotor, omega, gains, lambda, transposed, b, c, d, solver, X, tol);
  if (first_order_mismatch(y, z, F, X) <= kFirstOrderAgreement) return true;
  // (not for slow modes, |lambda| <= slow_mode_radius(): y^T z ~ 0 there, the
  // formula off by up to 5 in the tests of near-free rotors, the solves right)
  if (!(std::abs(lambda) > slow_mode_radius(rotor, gains))) return true;
  const MatrixXcd first = X;
  X = F;
  solve_refined(rotor, omega, gains, lambda, transposed, b, c, d, solver, X, tol,
                kDeepProducts, kDeepInner);
  if (first_order_mismatch(y, z, F, X) <= kFirstOrderAgreement) return true;
  const Index n = y.size();
  for (Index k = 0; k < X.cols(); ++k) {  // d lambda of both solves
    const double scale = std::max(std::abs(X(n, k)), std::abs(first(n, k)));
    if (!(std::abs(X(n, k) - first(n, k)) <= kFirstOrderAgreement * scale))
      return false;
  }
  return true;
}

// The sensitivities of a converged pair from both bordered systems of
// sensitivity_rhs_two_sided() (two band factorizations); with st.w empty (a
// symmetric rotor) from the first alone, with w = u. False if a solve fails.
bool two_sided_sensitivities(const Rotor& rotor, double omega, const VectorXd& gains,
                             bool with_speed, PairState& st) {
  const Index n = rotor.n_dof(), ng = rotor.n_gains();
  const bool symmetric = st.w.size() == 0;
  const VectorXcd& w = symmetric ? st.u : st.w;
  VectorXcd Tu, Tw;
  Complex half;
  derivative_products(rotor, omega, gains, st.lambda, st.u, Tu, half);
  if (!symmetric)
    derivative_products(rotor, omega, gains, st.lambda, w, Tw, half, true);
  const VectorXcd& Tw_ = symmetric ? Tu : Tw;
  const Complex d = half_second_product(rotor, gains, st.lambda, w, st.u);
  // (a symmetric rotor: the same system with w = u, eq. 2-23 with its last row
  // not doubled)
  MatrixXcd R = symmetric
                    ? sensitivity_rhs(rotor, gains, st.lambda, st.u, with_speed, 1.0)
                    : sensitivity_rhs_two_sided(rotor, gains, st.lambda, st.u, w,
                                                with_speed, false);
  // A parameter whose T_,m is infinite at lambda (ki / lambda at an exact zero:
  // d lambda / d ki is unbounded there) gets NaN sensitivities, the others theirs.
  std::vector<Index> unbounded;
  for (Index c = 0; c < R.cols(); ++c) {
    if (R.col(c).allFinite()) continue;
    unbounded.push_back(c);
    R.col(c).setZero();
  }
  MatrixXcd L;
  try {
    // (refined past the usual normwise 1e-11: the right-hand sides are small
    // against ||T|| ||du||, and dlambda must be as exact as -w^T T_,m u)
    // (then refined with residuals in twice the precision: a solve in double is
    // accurate to eps cond only, and cond grows as l_e^-4 on fine meshes)
    const BorderedSolver right =
        pencil_solver(rotor, omega, gains, st.lambda, false, Tu, Tw_, d);
    if (!solve_sensitivities(rotor, omega, gains, st.lambda, false, Tu, Tw_, d, right,
                             w, Tu, R, 1e-16))
      return false;
    if (!symmetric) {
      L = sensitivity_rhs_two_sided(rotor, gains, st.lambda, st.u, w, with_speed, true);
      for (const Index c : unbounded) L.col(c).setZero();
      const BorderedSolver left =
          pencil_solver(rotor, omega, gains, st.lambda, true, Tw_, Tu, d);
      if (!solve_sensitivities(rotor, omega, gains, st.lambda, true, Tw_, Tu, d, left,
                               st.u, Tw_, L, 1e-16))
        return false;
    }
  } catch (const NumericalError&) {
    return false;
  }
  st.du = MatrixXcd::Constant(n, ng + 1, std::numeric_limits<double>::quiet_NaN());
  st.dlambda = VectorXcd::Constant(ng + 1, std::numeric_limits<double>::quiet_NaN());
  st.du.leftCols(R.cols()) = R.topRows(n);
  st.dlambda.head(R.cols()) = R.row(n).transpose();
  if (!symmetric) {
    st.dw = st.du;
    st.dw.leftCols(L.cols()) = L.topRows(n);
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (const Index c : unbounded) {
    st.du.col(c).setConstant(nan);
    if (!symmetric) st.dw.col(c).setConstant(nan);
    st.dlambda(c) = nan;
  }
  return true;
}

// correct_pair() of a rotor that is not symmetric: refine_pair(), then both
// sensitivity systems.
bool correct_pair_two_sided(const Rotor& rotor, double omega, const VectorXd& gains,
                            bool with_speed, PairState& st, int& iterations) {
  const RefineStatus rs = refine_pair(rotor, omega, gains, st.lambda, st.u, st.w, 8,
                                      kTrackTolLambda, kTrackTolVector);
  iterations += rs.iterations;
  if (!rs.converged) return false;
  return two_sided_sensitivities(rotor, omega, gains, with_speed, st);
}

// A slow mode of a nearly free rotor (slow_modes.hpp): |lambda| below 1e-7 of the
// problem's frequency scale, where Newton on the assembled T cannot resolve it.
// The eigenpair nearest to st.lambda from the rigid-body reduction, normalized,
// with its sensitivities. False if the reduction does not apply (then Newton).
// With `fallback` (Newton failed) for any |lambda|: the rigid modes of a nearly
// free fine mesh (the damped pair at -c/m) are as ill-conditioned on the assembled
// matrices as the slow pair, and exact from the reduction too.
bool correct_slow_pair(const Rotor& rotor, double omega, const VectorXd& gains,
                       bool with_speed, PairState& st, bool fallback = false) {
  const double radius = slow_mode_radius(rotor, gains);
  if (!fallback && !(std::abs(st.lambda) <= radius)) return false;
  // (a disk about 0 well inside the nearest other eigenvalues, which are not
  // known here: a few times the mode's own size)
  const double search =
      fallback ? 4.0 * std::abs(st.lambda)
               : std::min(radius, std::max(4.0 * std::abs(st.lambda), 1e-2 * radius));
  if (!(search > 0.0)) return false;
  const std::vector<SlowMode> slow = slow_modes(rotor, omega, gains, search);
  const Index i = nearest_slow_mode(slow, st.lambda, st.u, 1e-12 * radius);
  const SlowMode* best = i < 0 ? nullptr : &slow[static_cast<std::size_t>(i)];
  // (and near the mode it continues: not another root of the disk)
  if (!best ||
      std::abs(best->value - st.lambda) > 0.5 * std::abs(st.lambda) + 1e-3 * radius)
    return false;
  PairState trial = st;
  trial.lambda = best->value;
  trial.u = best->vector;
  if (rotor.symmetric()) {
    if (!normalize_mode(rotor, omega, gains, trial.lambda, trial.u)) return false;
  } else {
    fix_sign(trial.u);
    if (!left_vector(rotor, omega, gains, trial.lambda, trial.u, trial.w)) return false;
    const double r = std::sqrt(trial.w.cwiseAbs().maxCoeff() /
                               trial.u.cwiseAbs().maxCoeff());  // |u| ~ |w|
    trial.u *= r;
    trial.w /= r;
  }
  if (!two_sided_sensitivities(rotor, omega, gains, with_speed, trial)) return false;
  st = trial;
  return true;
}

// Newton from (lambda, u) at (omega, gains), then the sensitivities from the same
// Jacobian. False if Newton fails.
bool correct_pair(const Rotor& rotor, double omega, const VectorXd& gains,
                  bool with_speed, PairState& st, int& iterations) {
  if (correct_slow_pair(rotor, omega, gains, with_speed, st)) return true;
  // Newton failed: the rigid block's roots from the reduction, for a rotor that is
  // nearly free (one with slow modes: on a fine mesh its rigid modes are then as
  // ill-conditioned on the assembled matrices as the slow pair)
  const auto rigid_fallback = [&] {
    return !slow_modes(rotor, omega, gains, slow_mode_radius(rotor, gains)).empty() &&
           correct_slow_pair(rotor, omega, gains, with_speed, st, true);
  };
  if (!rotor.symmetric())
    return correct_pair_two_sided(rotor, omega, gains, with_speed, st, iterations) ||
           rigid_fallback();
  const Index n = rotor.n_dof();
  NewtonPair np = newton_pair(rotor, omega, gains, st.lambda, st.u, 8, kTrackTolLambda,
                              kTrackTolVector);
  iterations += np.status.iterations;
  if (!np.status.converged) return rigid_fallback();
  // The system at the converged pair (the Jacobian, of the iterate before the last
  // step, solves it approximately), refined with residuals in twice the precision.
  MatrixXcd rhs = sensitivity_rhs(rotor, gains, st.lambda, st.u, with_speed, 2.0);
  try {
    VectorXcd w;
    Complex uMu;
    derivative_products(rotor, omega, gains, st.lambda, st.u, w, uMu);
    if (!solve_sensitivities(rotor, omega, gains, st.lambda, false, w, 2.0 * w,
                             2.0 * uMu, *np.jacobian, st.u, w, rhs, 1e-11)) {
      recycle(np);
      return false;
    }
  } catch (const NumericalError&) {
    recycle(np);
    return false;
  }
  recycle(np);  // (its storage for the next pair's Newton iterations)
  const Index ng = rotor.n_gains();
  st.du.resize(n, ng + 1);
  st.dlambda.resize(ng + 1);
  st.du.leftCols(rhs.cols()) = rhs.topRows(n);
  st.dlambda.head(rhs.cols()) = rhs.row(n).transpose();
  if (!with_speed) {  // not computed
    st.du.col(ng).setConstant(std::numeric_limits<double>::quiet_NaN());
    st.dlambda(ng) = std::numeric_limits<double>::quiet_NaN();
  }
  return true;
}

// The sign rule of a full solve (modal.hpp), applied to the derivatives too.
void fix_sign_with(PairState& st) {
  if (st.w.size()) return;  // refine_pair applied it (to u and w)
  if (fix_sign(st.u)) st.du = -st.du;
}

void store(TrackedModes& out, Index k, const PairState& st) {
  const Index p = out.dvalues.cols();
  out.values(k) = st.lambda;
  out.vectors.col(k) = st.u;
  out.dvalues.row(k) = st.dlambda.transpose();
  out.dvectors.middleCols(k * p, p) = st.du;
  if (out.left.size()) {
    out.left.col(k) = st.w;
    out.dleft.middleCols(k * p, p) = st.dw;
  }
}

TrackedModes empty_tracked(const Rotor& rotor, double omega, const VectorXd& gains,
                           Index m, bool with_speed) {
  const Index n = rotor.n_dof(), p = rotor.n_gains() + 1;
  TrackedModes out;
  out.omega = omega;
  out.gains = gains;
  out.with_speed = with_speed;
  out.values = VectorXcd::Zero(m);
  out.vectors = MatrixXcd::Zero(n, m);
  out.dvalues = MatrixXcd::Zero(m, p);
  out.dvectors = MatrixXcd::Zero(n, m * p);
  out.status = VectorXi::Constant(m, code(ModeStatus::ok));
  out.steps = VectorXi::Zero(m);
  out.iterations = VectorXi::Zero(m);
  if (!rotor.symmetric()) {
    out.left = MatrixXcd::Zero(n, m);
    out.dleft = MatrixXcd::Zero(n, m * p);
  }
  return out;
}

// Two modes ending on one eigenvalue: at least one jumped branch (a collision),
// unless their vectors are two modes of a (nearly) double eigenvalue: then the
// bi-orthogonality product u_k^T T'(lambda) u_l (eq. 2-13's, 0 for two modes, 1
// for one) is small. Double eigenvalues are met with identical controllers on two
// bearings (their filter modes barely couple through the rotor).
void mark_collisions(const Rotor& rotor, double omega, const VectorXd& gains,
                     const VectorXcd& values, const MatrixXcd& vectors,
                     VectorXi& status) {
  const Index m = values.size();
  for (Index k = 0; k < m; ++k) {
    for (Index l = k + 1; l < m; ++l) {
      const double size = std::max(std::abs(values(k)), 1e-300);
      if (status(k) != code(ModeStatus::ok) || status(l) != code(ModeStatus::ok) ||
          std::abs(values(k) - values(l)) > 1e-8 * size)
        continue;
      VectorXcd w;
      Complex half;
      derivative_products(rotor, omega, gains, 0.5 * (values(k) + values(l)),
                          vectors.col(l), w, half);
      const Complex overlap = vectors.col(k).transpose() * w;
      if (std::abs(overlap) < 0.1) continue;  // two modes, not one found twice
      status(k) = status(l) = code(ModeStatus::collision);
    }
  }
}

void check_point(const Rotor& rotor, double omega, const VectorXd& gains) {
  rotor.check_gains(gains);
  if (!std::isfinite(omega)) throw InvalidArgument("speed must be finite");
}

}  // namespace

TrackedModes correct_modes(const Rotor& rotor, double omega,
                           const Eigen::Ref<const VectorXd>& gains,
                           const Eigen::Ref<const VectorXcd>& values,
                           const Eigen::Ref<const MatrixXcd>& U, bool with_speed) {
  const Index m = values.size();
  require_shape("vectors", U.rows(), U.cols(), rotor.n_dof(), m);
  require_finite("values", values.data(), m);
  check_point(rotor, omega, gains);
  TrackedModes out = empty_tracked(rotor, omega, gains, m, with_speed);
  for (Index k = 0; k < m; ++k) {
    PairState st{values(k), U.col(k), {}, {}, {}, {}};
    if (correct_pair(rotor, omega, gains, with_speed, st, out.iterations(k))) {
      fix_sign_with(st);
      store(out, k, st);
    } else {
      out.values(k) = values(k);
      out.vectors.col(k) = U.col(k);
      out.status(k) = code(ModeStatus::not_converged);
    }
  }
  mark_collisions(rotor, omega, gains, out.values, out.vectors, out.status);
  return out;
}

TrackedModes track_modes(const Rotor& rotor, const TrackedModes& from, double omega1,
                         const Eigen::Ref<const VectorXd>& gains1, int max_halvings,
                         bool keep_speed, int threads) {
  const Index n = rotor.n_dof(), m = from.values.size(), p = rotor.n_gains() + 1;
  require_shape("vectors", from.vectors.rows(), from.vectors.cols(), n, m);
  require_shape("dvalues", from.dvalues.rows(), from.dvalues.cols(), m, p);
  require_shape("dvectors", from.dvectors.rows(), from.dvectors.cols(), n, m * p);
  check_point(rotor, from.omega, from.gains);
  check_point(rotor, omega1, gains1);
  if (max_halvings < 0 || max_halvings > 20) {
    throw InvalidArgument("max_halvings must be in [0, 20]");
  }
  if (omega1 != from.omega && !from.with_speed) {
    throw InvalidArgument(
        "these modes carry no speed sensitivities (with_speed = false): they can be "
        "continued to new gains only, not to a new speed");
  }
  // speed sensitivities: needed while the speed moves, kept on request
  const bool with_speed = from.with_speed && (keep_speed || omega1 != from.omega);
  const bool same_gains = (gains1.array() == from.gains.array()).all();
  TrackedModes out = empty_tracked(rotor, omega1, gains1, m, with_speed);
  // Each mode alone (its own columns of `out`): on `threads` threads.
  parallel_for(m, threads, [&](Index k) {
    try {
      VectorXd delta(p);
      PairState start{from.values(k),
                      from.vectors.col(k),
                      from.dvalues.row(k).transpose(),
                      from.dvectors.middleCols(k * p, p),
                      VectorXcd(),
                      MatrixXcd()};
      if (from.left.size()) start.w = from.left.col(k);
      bool done = false;
      for (int h = 0; h <= max_halvings && !done; ++h) {
        const int steps = 1 << h;
        PairState st = start;
        bool ok = true;
        for (int s = 0; s < steps && ok; ++s) {
          const double a = static_cast<double>(s) / steps;
          const double b = static_cast<double>(s + 1) / steps;
          const VectorXd g1 = from.gains + b * (gains1 - from.gains);
          const double w1 = from.omega + b * (omega1 - from.omega);
          delta.head(p - 1) = (b - a) * (gains1 - from.gains);
          delta(p - 1) = (b - a) * (omega1 - from.omega);
          // Predictor: eq. 2-19 / 2-20 (the speed column only when the speed
          // changes: without speed sensitivities it is NaN). An exact rigid-body
          // zero (slow_modes.hpp) continued in speed alone is not predicted: it is
          // a multiple root of the singular T(0) = K (translation and tilt), whose
          // bordered sensitivities are round-off, and T(0) does not depend on the
          // speed; it is corrected from itself (the reduction's root nearest 0,
          // ties by direction). New gains break the cancellation: predicted as any
          // mode (the guard then refuses it, and the caller solves afresh).
          const Index q = omega1 != from.omega ? p : p - 1;
          const Complex lambda0 = st.lambda;
          const bool exact_zero = lambda0 == 0.0 && same_gains;
          const Complex predicted =
              exact_zero ? lambda0
                         : lambda0 + st.dlambda.head(q)
                                         .cwiseProduct(delta.head(q).cast<Complex>())
                                         .sum();
          st.lambda = predicted;
          if (!exact_zero) st.u += st.du.leftCols(q) * delta.head(q).cast<Complex>();
          try {
            ok = correct_pair(rotor, w1, g1, with_speed, st, out.iterations(k));
          } catch (const NumericalError&) {
            ok = false;
          }
          // Guard: the correction must be small against the predicted change.
          ok = ok && (exact_zero ? st.lambda == 0.0
                                 : std::abs(st.lambda - predicted) <=
                                       0.25 * std::abs(predicted - lambda0) +
                                           1e-10 * std::abs(lambda0));
        }
        if (ok) {
          fix_sign_with(st);
          store(out, k, st);
          out.steps(k) = steps;
          done = true;
        }
      }
      if (!done) {
        out.values(k) = start.lambda;
        out.vectors.col(k) = start.u;
        if (out.left.size() && start.w.size()) out.left.col(k) = start.w;
        out.status(k) = code(ModeStatus::not_converged);
      }
    } catch (const std::exception&) {  // (no exception may leave a worker thread)
      // as a mode whose steps all failed: its start values, not converged
      out.values(k) = from.values(k);
      out.vectors.col(k) = from.vectors.col(k);
      if (out.left.size() && from.left.size()) out.left.col(k) = from.left.col(k);
      out.status(k) = code(ModeStatus::not_converged);
    }
  });
  mark_collisions(rotor, out.omega, out.gains, out.values, out.vectors, out.status);
  return out;
}

EigenpairSensitivity eigenpair_sensitivity(const Rotor& rotor, double omega,
                                           const Eigen::Ref<const VectorXd>& gains,
                                           Complex lambda,
                                           const Eigen::Ref<const VectorXcd>& u,
                                           bool with_speed) {
  const Index n = rotor.n_dof();
  require_shape("u", u.rows(), u.cols(), n, 1);
  rotor.check_gains(gains);
  if (!rotor.symmetric()) {
    // A sensor beside its actuator: T is not symmetric, the left vector w differs
    // from u, and both bordered systems are needed (two_sided_sensitivities).
    PairState st;
    st.lambda = lambda;
    st.u = u;
    if (!left_vector(rotor, omega, gains, lambda, st.u, st.w) ||
        !two_sided_sensitivities(rotor, omega, gains, with_speed, st)) {
      throw NumericalError(
          "eigenpair sensitivities: the left eigenvector or the "
          "bordered solves failed (is lambda an eigenvalue?)");
    }
    const Index p = rotor.n_gains() + (with_speed ? 1 : 0);
    EigenpairSensitivity out;
    out.du = st.du.leftCols(p);
    out.dlambda = st.dlambda.head(p);
    return out;
  }
  VectorXcd w;  // (2 lambda M + D) u
  Complex uMu;
  derivative_products(rotor, omega, gains, lambda, u, w, uMu);
  MatrixXcd rhs = sensitivity_rhs(rotor, gains, lambda, u, with_speed, 1.0);
  const BorderedSolver solver =
      pencil_solver(rotor, omega, gains, lambda, false, w, w, uMu);
  if (!solve_sensitivities(rotor, omega, gains, lambda, false, w, w, uMu, solver, u, w,
                           rhs, 1e-11))
    throw NumericalError(
        "eigenpair sensitivities: the bordered solve did not reach the first-order "
        "d lambda (the model is too finely meshed for the refined solves)");
  EigenpairSensitivity out;
  out.du = rhs.topRows(n);
  out.dlambda = rhs.row(n).transpose();
  return out;
}

Continuation continue_modes(const Rotor& rotor, double omega0,
                            const Eigen::Ref<const VectorXd>& gains0,
                            const Eigen::Ref<const VectorXcd>& values0,
                            const Eigen::Ref<const MatrixXcd>& U0, double omega1,
                            const Eigen::Ref<const VectorXd>& gains1,
                            int max_halvings) {
  const TrackedModes start = correct_modes(rotor, omega0, gains0, values0, U0);
  TrackedModes end = track_modes(rotor, start, omega1, gains1, max_halvings);
  for (Index k = 0; k < values0.size(); ++k) {
    if (start.status(k) != code(ModeStatus::ok) &&
        end.status(k) == code(ModeStatus::ok))
      end.status(k) = code(ModeStatus::not_converged);
  }
  return Continuation{end.values, end.vectors, end.status, end.steps, end.left};
}

}  // namespace ambopt
