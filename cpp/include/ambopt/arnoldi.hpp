// The lowest modes of the rotor without a dense eigen-solve: shift-invert Arnoldi
// on the first-order form of (lambda^2 M + lambda D + K) u = 0 (eq. 2-2), with one
// band solve per Krylov vector. O(n m^2) for m Krylov vectors instead of the dense
// solve's O(n^3): the start of a descent or a sweep, and models far larger than the
// dense limit (kMaxDenseDof).
#pragma once

#include "ambopt/assembly.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// Approximate eigenpairs (to be refined by Newton, refine.hpp) of the `n_modes`
// modes of smallest |lambda| (modal.hpp: lowest_modes), in that order. They are
// accepted when every Ritz value up to two beyond them has converged; `ok` is false
// when that does not happen within the Krylov space allowed (then the caller uses
// the dense solve).
//
// With z = [u; lambda u] the problem is A z = lambda z, A = [0 I; -M^-1 K, -M^-1 D];
// Arnoldi runs on (A - sigma I)^-1, whose action is
//   w1 = -P(sigma)^-1 (M z2 + (D + sigma M) z1),  w2 = z1 + sigma w1,
// with P(sigma) = sigma^2 M + sigma D + K factored once in band form, and
// lambda = sigma + 1 / theta for a Ritz value theta. The shift is sigma = 0 (K
// nonsingular: a rotor on bearings) or, for a rotor free or nearly free in some
// direction (K singular to working precision), a small positive real `shift`
// [rad/s] (right of every stable eigenvalue; the modes nearest it, the slow ones,
// converge first, then the others by |lambda - sigma| ~ |lambda|).
//
// A controlled rotor (controller.hpp) adds its controllers' states x_b to z, the
// closed loop of solve_closed_loop(). They are eliminated in each solve, so it is
// still one band solve with P(sigma) = T(sigma) (arnoldi.cpp), except the
// integrators' states (ki != 0), whose pole is at the shift 0: each is a border of
// the band system, solved by a small Schur complement. Not at a shift that is a
// pole of the other states (a user's factor with a pole at 0), and not with
// pedestals (their states are not in the operator): `ok` is false then.
struct LowModes {
  VectorXcd values;   // lambda, approximate
  MatrixXcd vectors;  // u, not normalized
  bool ok = false;
};
LowModes lowest_modes_arnoldi(const Rotor& rotor, double omega,
                              const Eigen::Ref<const VectorXd>& gains, Index n_modes,
                              double shift = 0.0);

}  // namespace ambopt
