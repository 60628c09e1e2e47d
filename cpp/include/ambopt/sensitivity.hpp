// Eigenpair sensitivities with respect to the PD gains (and the speed) by the
// bordered algebraic system (paper eq. 2-16 to 2-23), and continuation of retained
// eigenpairs to new speeds and gains (predictor: first order, eq. 2-19/2-20;
// corrector: Newton, refine.hpp).
#pragma once

#include "ambopt/assembly.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// d lambda / d k_m and d u / d k_m for one eigenpair (u normalized by eq. 2-13) from
//   [ P(lambda)            (2 lambda M + D) u ] [u_,m     ]     [ (lambda D_,m + K_,m)
//   u ] [ u^T (2 lambda M + D)  u^T M u           ] [lambda_,m] = - [ 0.5 u^T D_,m u ]
// (eq. 2-23; M_,m = 0 by eq. 2-22). The matrix is factored once (band LU with block
// elimination of the border, bordered.hpp) and solved for all parameters:
// m = 0 .. 2 nb - 1 are the gains [kp_1 .. kp_nb, kd_1 .. kd_nb]; with `with_speed`
// a last column is d/d Omega [per rad/s] (D_,Omega = -j G).
// Note the paper's typos: (2-14) writes C for D, (2-15) lacks a sign and a u^T:
// lambda_,m = -u^T (lambda^2 M_,m + lambda D_,m + K_,m) u, which the bordered solve
// reproduces.
struct EigenpairSensitivity {
  VectorXcd dlambda;  // (p)
  MatrixXcd du;       // (n, p)
};
EigenpairSensitivity eigenpair_sensitivity(const Rotor& rotor, double omega,
                                           const Eigen::Ref<const VectorXd>& gains,
                                           Complex lambda,
                                           const Eigen::Ref<const VectorXcd>& u,
                                           bool with_speed);

// Retained eigenpairs at one speed and gains together with their first derivatives:
// what a descent or a sweep carries from one point to the next. Parameters are the
// gains [kp_1 .. kp_nb, kd_1 .. kd_nb], then the speed Omega [rad/s].
struct TrackedModes {
  double omega = 0.0;
  VectorXd gains;
  VectorXcd values;        // lambda_k (r)
  MatrixXcd vectors;       // u_k, normalized by eq. 2-13 (n x r)
  MatrixXcd dvalues;       // d lambda_k / d param_m (r x (n_gains + 1))
  MatrixXcd dvectors;      // d u_k / d param_m in column k (n_gains + 1) + m
  VectorXi status;         // ModeStatus per mode (see continue_modes)
  VectorXi steps;          // substeps used per mode (track_modes)
  VectorXi iterations;     // Newton iterations per mode, all substeps
  bool with_speed = true;  // false: the d/dOmega column is NaN (not computed)
  // A rotor that is not symmetric (a sensor beside its actuator): the left
  // vectors w_k (w^T T' u = 1) and their derivatives, laid out as vectors and
  // dvectors; empty otherwise (w = u).
  MatrixXcd left, dleft;
};

// Newton-corrects approximate eigenpairs (values, U) at (omega, gains) and computes
// their sensitivities from the last Jacobian (refine.hpp: newton_pair). Modes whose
// Newton iteration fails get status not_converged and zero sensitivities. Without
// `with_speed` the speed sensitivities are skipped (a descent at one speed), and the
// result can be continued to new gains only; track_modes() keeps the choice.
TrackedModes correct_modes(const Rotor& rotor, double omega,
                           const Eigen::Ref<const VectorXd>& gains,
                           const Eigen::Ref<const VectorXcd>& values,
                           const Eigen::Ref<const MatrixXcd>& U,
                           bool with_speed = true);

// Continues `from` to (omega1, gains1): per mode a first-order prediction from its
// sensitivities (eq. 2-19 / 2-20, with the increments Delta k_m the paper means), a
// Newton correction that also yields the sensitivities at the new point, and the
// guard of continue_modes() with step halving (up to `max_halvings` times). Modes
// that fail keep status not_converged (or collision) and their values from `from`;
// callers fall back to a full solve for those.
// Without `keep_speed` a continuation in the gains alone drops the speed
// sensitivities (a descent at one speed needs none; one column less to solve).
// The modes are independent: `threads` threads share them (0: one per hardware
// thread; 1 inside a caller's own parallel loop), with results that do not depend
// on the count.
TrackedModes track_modes(const Rotor& rotor, const TrackedModes& from, double omega1,
                         const Eigen::Ref<const VectorXd>& gains1, int max_halvings = 4,
                         bool keep_speed = true, int threads = 1);

// Continues eigenpairs (values0, U0) known at (omega0, gains0) to (omega1, gains1)
// without an eigen-solve: first-order prediction in speed and gains, Newton
// correction, and a guard: a step is accepted only if Newton converged and the
// correction is small against the predicted change (|lambda - lambda_pred| <=
// 0.25 |lambda_pred - lambda_old| + 1e-10 |lambda_old|); otherwise the step is
// halved (up to `max_halvings` times). Modes that still fail, or that end on the
// same eigenvalue as another mode (a jump to another branch), get ModeStatus
// not_converged or collision; ok is success. Callers fall back to a full
// solve for those.
struct Continuation {
  VectorXcd values;
  MatrixXcd vectors;
  VectorXi status;  // ModeStatus per mode
  VectorXi steps;   // substeps used per mode
  MatrixXcd left;   // left vectors (empty for a symmetric rotor: w = u)
};
Continuation continue_modes(const Rotor& rotor, double omega0,
                            const Eigen::Ref<const VectorXd>& gains0,
                            const Eigen::Ref<const VectorXcd>& values0,
                            const Eigen::Ref<const MatrixXcd>& U0, double omega1,
                            const Eigen::Ref<const VectorXd>& gains1,
                            int max_halvings = 4);

}  // namespace ambopt
