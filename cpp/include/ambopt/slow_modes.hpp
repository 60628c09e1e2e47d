// Slow modes of a nearly free rotor (issue 16): eigenvalues within a small radius
// of zero, told apart into exact rigid-body zeros and genuine slow modes.
//
// A rotor whose bearings' net static stiffness nearly cancels (an AMB whose
// kappa kp cancels its k_y, as in ROSS's AMB example) has eigenvalues near zero
// that no solve on the assembled matrices resolves: they are set by stiffnesses
// far below the round-off of the shaft's stiffness Kc u (~eps ||Kc|| ~ 1e-6 N/m on
// a rigid motion u, since the rounded Kc has no exact null space), so a dense
// solve returns them as noise of either sign (a spuriously unstable rotor).
//
// The shaft's stiffness does no work on a rigid motion: with V = [translation,
// tilt] (p = 1, phi = 0 and p = x, phi = 1 at every node: phi = dp/dx), Kc V = 0
// and V^T Kc = 0 exactly (Kc symmetric). Write a mode as u = V a + w with w = 0 at
// node 0 (the clamped DOFs R: every other), and E(lambda) = T(lambda) - Kc (mass,
// damping, gyroscopic, bearing, support and controller terms). Replacing node 0's
// two equations by V^T T u = 0 (an invertible change of rows: V's node-0 block is
// [1 0; x_0 1]),
//   V^T E (V a + w) = 0,   T_RR w_R + E_R V a = 0,
// so w_R = -T_RR^-1 E_R V a (T_RR: the rotor clamped at node 0, nonsingular) and
//   S(lambda) a = [V^T E V - V^T E_:R T_RR^-1 E_R: V] a = 0,
// a 2 x 2 nonlinear eigenproblem equivalent to T(lambda) u = 0, in which Kc
// appears only through the well-conditioned T_RR and E V carries the small
// stiffnesses without cancellation. Its roots near zero come from a quadratic
// model of S about 0 (S(0), S'(0), S''(0) / 2 by central differences: S is analytic
// far beyond the radius) and Newton's method for nonlinear eigenproblems on S.
//
// A root (lambda, a) is an exact rigid-body zero if S(0) a is below the round-off
// of S(0)'s ingredients (a bound over all directions: |k_y| + |kappa C(0)| per bearing,
// |k| + |k_yz| per support: the net stiffness k_y + kappa kp carries an error of eps
// times these) and lambda is no larger than that round-off can move a root at 0
// (|lambda| |S'(0) a| + |lambda|^2 |S''(0) a| / 2 within 4 times it): the net
// stiffness that would set it is not resolved by the model's numbers, and lambda
// = 0 exactly. Else it is genuine (a slow mode, or a damped rigid mode at -c/m)
// and returned to the accuracy of S (noise / ||S'||).
#pragma once

#include <vector>

#include "ambopt/assembly.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

struct SlowMode {
  Complex value;     // lambda [rad/s]; exactly 0 for a rigid-body zero
  VectorXcd vector;  // u = V a + w, not normalized
  bool exact_zero = false;
};

// The radius below which eigenvalues are taken from slow_modes() wherever they are
// computed (solves, Campbell sweeps, continuation): 1e-7 of the frequency scale
// sqrt((||Kc|| + max |k|) / ||Mc||) [rad/s] (infinity norms), where Newton on the
// assembled matrices loses the digits that set them.
double slow_mode_radius(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains);

// The roots of T(lambda) with |lambda| <= radius [rad/s] by the reduction above,
// smallest |lambda| first. Empty when it does not apply: an integrator (ki != 0:
// C has a pole at 0), or a controller pole within 10 radius of 0.
std::vector<SlowMode> slow_modes(const Rotor& rotor, double omega,
                                 const Eigen::Ref<const VectorXd>& gains,
                                 double radius);

// The root of `found` nearest to lambda among those `taken` does not mark (-1: none
// left); of roots equally near (within `tie` [rad/s]: two exact zeros) the one whose
// vector is nearest in direction to u (|a^H u| / (|a| |u|)). Used wherever a
// computed eigenvalue (a Ritz value, a continued mode) is replaced by its root.
Index nearest_slow_mode(const std::vector<SlowMode>& found, Complex lambda,
                        const Eigen::Ref<const VectorXcd>& u, double tie,
                        const std::vector<bool>* taken = nullptr);

}  // namespace ambopt
