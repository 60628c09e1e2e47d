// Quadratic performance index of the PD-controlled rotor on its reduced modal model
// and its exact gradient with respect to the gains (paper eq. 3-1 to 3-9).
//
// With the retained modes zeta' = A_R zeta (A_R = diag(lambda), eq. 2-5), bearing
// displacements p_b = C_R zeta and velocities p_b' = C_R A_R zeta (C_R = B_R^T,
// C_R(b, k) = u_k at bearing b), and the control force
//   u = kappa (kp p_b + kd p_b')                                        (eq. 3-1)
// the index
//   J = int_0^inf (p_b^* S1 p_b + p_b'^* S2 p_b' + u^* T u) dt          (eq. 3-2)
//     = int zeta^* Q zeta dt = tr(P Z0),   A_R^* P + P A_R + Q = 0      (eq. 3-4, 3-5)
// is evaluated with Q written as Q = Y^* W Y, Y = [C_R; C_R A_R] and
//   W = blockdiag(S1, S2) + G^T T G,   G = [kappa kp, kappa kd]     (nb x 2 nb).
// This is the paper's Q_f1 + Q_f2 + Q_f3 with its typos corrected: in Q_f3 read
// K_p for K_R and end the second term in T K_p (the cross terms of (kp p + kd p')^*
// T (kp p + kd p')); and (3-3), printed without the kappa of (3-1), is available as
// an option (`kappa_in_control = false`).
#pragma once

#include <string>
#include <vector>

#include "ambopt/assembly.hpp"
#include "ambopt/sensitivity.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

struct CostOptions {
  MatrixXd S1, S2, T;            // nb x nb weights on p_b, p_b' and u
  bool kappa_in_control = true;  // u = kappa (kp p + kd p') (3-1); false: as (3-3)
  // Z0 = E{zeta(0) zeta(0)^*}: true for B_R B_R^* (unit impulse forces at every
  // bearing, which depends on the gains through the eigenvectors); false for I.
  bool impulse_z0 = true;
};

struct CostValue {
  double J = 0.0;            // +inf if a retained mode has Re lambda >= 0
  VectorXd gradient;         // dJ / dk_m, gains order (empty if not requested or J inf)
  double max_real = 0.0;     // max Re lambda of the retained modes [1/s]
  Index unstable_mode = -1;  // the retained mode with the largest Re lambda >= 0
};

// J and, with `gradient`, dJ/dk by eq. 3-7 and the differentiated Lyapunov
// equation 3-9, from the eigenpair sensitivities carried by `modes` (eq. 2-23):
//   dA_R = diag(dlambda), dC_R = du at the bearings, dQ from dY and dW,
//   A_R^* dP + dP A_R + (dA_R^* P + P dA_R + dQ) = 0,
//   dJ = tr(dP Z0 + P dZ0),  dZ0 = dB_R B_R^* + B_R dB_R^*.
// Throws InvalidArgument for weights of the wrong shape or with non-finite entries
// (their symmetry and definiteness are checked in Python, ambopt.objective.Weights),
// or modes whose arrays do not match the rotor's size.
CostValue performance_index(const Rotor& rotor, const TrackedModes& modes,
                            const CostOptions& options, bool gradient);

// A batch of evaluations, the step of a sweep: point i continues starts[i] to
// (omegas[i], gains.row(i)) (track_modes, without keeping speed sensitivities
// unless the speed moves) and evaluates J and its gradient with
// options[i] there. The points run on `threads` threads (0: one per hardware
// thread); each point is computed alone, so the results do not depend on the
// thread count, bit for bit. A point that throws carries the message in `error`;
// one whose continuation failed (a mode's status is not ok) is not evaluated (J is
// NaN): the caller falls back to a full solve there.
struct BatchResult {
  TrackedModes modes;
  CostValue cost;
  bool certified = false;  // Rotor::energy_stable at the point's gains
  std::string error;
};
std::vector<BatchResult> evaluate_batch(const Rotor& rotor,
                                        const std::vector<const TrackedModes*>& starts,
                                        const Eigen::Ref<const VectorXd>& omegas,
                                        const Eigen::Ref<const MatrixXd>& gains,
                                        const std::vector<const CostOptions*>& options,
                                        int threads);

}  // namespace ambopt
