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
// accepted when every Ritz value up to two beyond them has converged, or is shown
// to be spurious (no eigenvalue within half its distance to the nearest converged
// one, by modes_within() about it); `ok` is false when that does not happen within
// the Krylov space allowed (then the caller uses the dense solve). For a rational
// rotor (controller states, pedestals) each band solve is refined once, with Kc's
// products in twice the precision (arnoldi.cpp: the solve's error otherwise reaches the
// higher modes through those states).
//
// With z = [u; lambda u] the problem is A z = lambda z, A = [0 I; -M^-1 K, -M^-1 D]
// (Arnoldi runs on z scaled as [u; lambda u / gamma], gamma [rad/s] the geometric
// mean of the |lambda| wanted, or |center| for modes_within: arnoldi.cpp);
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
// the band system, solved by a small Schur complement. Pedestals add their DOFs
// q (and velocities) to z, eliminated in the same band solve (Z = B P / (B + P)
// at the bearing, arnoldi.cpp). Not at a shift that is a pole of the other states
// (a user's factor with a pole at 0), nor where a pedestal's P + B vanishes:
// `ok` is false then.
struct LowModes {
  VectorXcd values;   // lambda, approximate
  MatrixXcd vectors;  // u, not normalized
  bool ok = false;
};
LowModes lowest_modes_arnoldi(const Rotor& rotor, double omega,
                              const Eigen::Ref<const VectorXd>& gains, Index n_modes,
                              double shift = 0.0);

// Every eigenvalue of the closed loop with |lambda - center| <= radius [rad/s],
// unrefined Ritz values (ordered by |lambda - center|) with their vectors, by the
// same operator at the shift `center` (complex: a point of the imaginary axis).
// Accepted when the Ritz values up to two beyond the radius have converged (or the
// whole spectrum; those beyond in `beyond`); `ok` is false (max_real NaN) when that
// does not happen within kMaxWithin Krylov vectors, when there is no operator (see
// above), or when a value falls within the slow-mode radius of 0 (a nearly free
// rotor: slow_modes.hpp, not resolved here). stability_margin() (modal.hpp) covers
// the imaginary axis with such disks.
constexpr Index kMaxWithin = 512;
struct ModesWithin {
  VectorXcd values;
  MatrixXcd vectors;  // u, not normalized
  VectorXcd beyond;   // the converged Ritz values outside the radius (>= 2)
  Complex center = 0.0;
  double radius = 0.0;
  double max_real = 0.0;  // the largest Re lambda of values (-inf: none; NaN: not ok)
  bool ok = false;
};
ModesWithin modes_within(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex center,
                         double radius);

// The band of the stability check (stability_margin): the larger of `floor`
// [rad/s] (the caller's: twice its retained modes') and twice the largest |pole|
// of any bearing's controller (its amplifier, filters, delay and derivative
// filter).
double stability_radius(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains,
                        double floor);

}  // namespace ambopt
