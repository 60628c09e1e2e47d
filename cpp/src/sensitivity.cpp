#include "ambopt/sensitivity.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "ambopt/bordered.hpp"
#include "ambopt/modal.hpp"
#include "ambopt/refine.hpp"

namespace ambopt {

EigenpairSensitivity eigenpair_sensitivity(const Rotor& rotor, double omega,
                                           const Eigen::Ref<const VectorXd>& gains,
                                           Complex lambda,
                                           const Eigen::Ref<const VectorXcd>& u,
                                           bool with_speed) {
  const Index n = rotor.n_dof(), nb = rotor.n_bearings(), ng = rotor.n_gains();
  require_shape("u", u.rows(), u.cols(), n, 1);
  rotor.check_gains(gains);
  const Index p = ng + (with_speed ? 1 : 0);
  VectorXcd w;  // (2 lambda M + D) u
  Complex uMu;
  derivative_products(rotor, omega, gains, lambda, u, w, uMu);

  // Right-hand sides of eq. 2-23: -[(lambda D_,m + K_,m) u; 0.5 u^T D_,m u].
  MatrixXcd rhs = MatrixXcd::Zero(n + 1, p);
  for (Index m = 0; m < ng; ++m) {
    const Index dof = rotor.gain_dof(m);
    const double kappa = rotor.gain_derivative(m);
    const bool is_kd = m >= nb;  // D_,m = kappa e e^T for kd, K_,m for kp (eq. 2-22)
    rhs(dof, m) = -(is_kd ? lambda : Complex(1.0)) * kappa * u(dof);
    if (is_kd) rhs(n, m) = -0.5 * kappa * u(dof) * u(dof);
  }
  if (with_speed) {
    // D_,Omega = -j G
    const MatrixXd& Gb = rotor.gyroscopic().data();
    const Index bw = rotor.gyroscopic().bandwidth();
    VectorXcd Gu = VectorXcd::Zero(n);
    for (Index j = 0; j < n; ++j) {
      for (Index d = 0; d <= bw && j + d < n; ++d) {
        Gu(j + d) += Gb(d, j) * u(j);
        if (d > 0) Gu(j) += Gb(d, j) * u(j + d);
      }
    }
    const Complex mj(0.0, -1.0);
    rhs.col(ng).head(n) = -(lambda * mj) * Gu;
    rhs(n, ng) = -0.5 * mj * (u.transpose() * Gu)(0);
  }
  solve_bordered(pencil(rotor, omega, gains, lambda), w, w, uMu, rhs);
  EigenpairSensitivity out;
  out.du = rhs.topRows(n);
  out.dlambda = rhs.row(n).transpose();
  return out;
}

namespace {

// One continuation step for one mode; false if the guard trips.
bool continuation_step(const Rotor& rotor, double omega0, const VectorXd& gains0,
                       double omega1, const VectorXd& gains1, Complex& lambda,
                       VectorXcd& u) {
  const EigenpairSensitivity s =
      eigenpair_sensitivity(rotor, omega0, gains0, lambda, u, true);
  VectorXd delta(gains0.size() + 1);
  delta << gains1 - gains0, omega1 - omega0;
  // Predictor: eq. 2-19 / 2-20 (with the increments Delta k_m the paper means).
  Complex lam = lambda + (s.dlambda.transpose() * delta.cast<Complex>())(0);
  VectorXcd x = u + s.du * delta.cast<Complex>();
  const Complex predicted = lam;
  const RefineStatus st = refine_mode(rotor, omega1, gains1, lam, x);
  if (!st.converged) return false;
  const double moved = std::abs(predicted - lambda);
  if (std::abs(lam - predicted) > 0.25 * moved + 1e-10 * std::abs(lambda)) return false;
  lambda = lam;
  u = x;
  return true;
}

}  // namespace

Continuation continue_modes(const Rotor& rotor, double omega0,
                            const Eigen::Ref<const VectorXd>& gains0,
                            const Eigen::Ref<const VectorXcd>& values0,
                            const Eigen::Ref<const MatrixXcd>& U0, double omega1,
                            const Eigen::Ref<const VectorXd>& gains1,
                            int max_halvings) {
  const Index n = rotor.n_dof(), m = values0.size();
  require_shape("vectors", U0.rows(), U0.cols(), n, m);
  rotor.check_gains(gains0);
  rotor.check_gains(gains1);
  if (!std::isfinite(omega0) || !std::isfinite(omega1)) {
    throw InvalidArgument("speeds must be finite");
  }
  if (max_halvings < 0 || max_halvings > 20) {
    throw InvalidArgument("max_halvings must be in [0, 20]");
  }
  Continuation out;
  out.values = values0;
  out.vectors = U0;
  out.status = VectorXi::Zero(m);
  out.steps = VectorXi::Zero(m);
  for (Index k = 0; k < m; ++k) {
    bool done = false;
    for (int h = 0; h <= max_halvings && !done; ++h) {
      const int steps = 1 << h;
      Complex lam = values0(k);
      VectorXcd u = U0.col(k);
      bool ok = true;
      for (int s = 0; s < steps && ok; ++s) {
        const double a = static_cast<double>(s) / steps;
        const double b = static_cast<double>(s + 1) / steps;
        const double w0 = omega0 + a * (omega1 - omega0);
        const double w1 = omega0 + b * (omega1 - omega0);
        const VectorXd g0 = gains0 + a * (gains1 - gains0);
        const VectorXd g1 = gains0 + b * (gains1 - gains0);
        try {
          ok = continuation_step(rotor, w0, g0, w1, g1, lam, u);
        } catch (const NumericalError&) {
          ok = false;
        }
      }
      if (ok) {
        out.values(k) = lam;
        out.vectors.col(k) = u;
        out.steps(k) = steps;
        done = true;
      }
    }
    if (!done) out.status(k) = 1;
    fix_sign(out.vectors.col(k));  // the phase rule of a full solve
  }
  // Two modes ending on one eigenvalue: at least one jumped branch.
  for (Index k = 0; k < m; ++k) {
    for (Index l = k + 1; l < m; ++l) {
      const double size = std::max(std::abs(out.values(k)), 1e-300);
      if (out.status(k) == 0 && out.status(l) == 0 &&
          std::abs(out.values(k) - out.values(l)) <= 1e-8 * size) {
        out.status(k) = out.status(l) = 2;
      }
    }
  }
  return out;
}

}  // namespace ambopt
