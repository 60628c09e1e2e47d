// Frequency responses of the rotor-bearing system at its bearings: the ISO 14839-3
// sensitivity functions of the control axes, their peaks and the gradient of the
// peaks with respect to the gains, and the steady-state unbalance response.
//
// Receptance. With P(s) = s^2 M + s D + K (eq. 2-11, D = Cc + Cb - j Omega G,
// K = Kc + Kb) and E the bearing displacement DOF, the complex-coordinate
// receptance at the bearings is H(s) = E^T P(s)^-1 E (nb x nb, complex symmetric).
// "Closed loop" is P with the PD bearings (k_y + kappa kp, kappa kd); the plant G of
// ISO 14839-3 is P with k_y only (gains zero).
//
// Real control axes. Each bearing has two real axes, y and z, p = y + j z. For real
// input signals the Laplace transform of conj(p(t)) is conj(P(conj s)), so with
// Hc(s) = conj(H(conj s)) (the same rotor with -Omega: backward and forward whirl
// swapped), a force f_y on the y axes (complex force f = f_y) gives
//   Y = (H + Hc)/2 F_y,   Z = (H - Hc)/(2j) F_y,
// and a force f_z (f = j f_z) gives Y = j (H - Hc)/2 F_z, Z = (H + Hc)/2 F_z. The real
// receptance in the order [y_1 .. y_nb, z_1 .. z_nb] is therefore
//   G_real(s) = [[A, -B], [B, A]],   A = (H + Hc)/2,   B = (H - Hc)/(2j):
// a real input on y excites forward (H) and backward (Hc) whirl, and the gyroscopic
// terms (B, nonzero when Omega != 0) couple y and z.
//
// Sensitivity. The decentralized PD controller acts on each axis alike,
// u = c_b(s) x with c_b(s) = kappa_b (kp_b + kd_b s), C = diag(c, c). With all loops
// closed, S = (I + G C)^-1 = I - G_cl C, where G_cl = (I + G C)^-1 G is the
// closed-loop real receptance. So the sensitivity of the y axis of bearing b is
//   S_b(s) = 1 - A_cl(b, b)(s) c_b(s),
// and that of its z axis is the same (A_cl sits on both diagonal blocks: the
// isotropic rotor is invariant under a quarter turn of the frame). Because C is
// diagonal, the input-side (I + C G)^-1 = I - C G_cl has the same diagonal. The
// complementary sensitivity is T_b = 1 - S_b and the open loop of the axis (its
// loop broken, the others closed) G_o,b = 1 / S_b - 1. Frequencies are in rad/s.
#pragma once

#include <string>
#include <vector>

#include "ambopt/assembly.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// H(s) = E^T P(s)^-1 E at spin speed omega [rad/s]; P with the bearings' gains
// (closed loop) or with k_y only (`closed` false). Throws NumericalError if P(s) is
// singular (s at an eigenvalue).
MatrixXcd bearing_receptance(const Rotor& rotor, double omega,
                             const Eigen::Ref<const VectorXd>& gains, Complex s,
                             bool closed);

// S_b(j w) of every bearing (columns) at the frequencies w [rad/s] (rows). All
// functions here first require a stable closed loop (the energy certificate, or the
// largest Re lambda of all modes < 0) and throw UnstableError otherwise.
MatrixXcd axis_sensitivity(const Rotor& rotor, double omega,
                           const Eigen::Ref<const VectorXd>& gains,
                           const Eigen::Ref<const VectorXd>& frequencies);

// The peak of |S_b(j w)| over [w_low, w_high] for each bearing, at many points:
// point i is speed omegas(i) [rad/s] with gains gains.row(i).
// The scan grid is `grid` points spaced logarithmically over the band, joined by
// 5 points across the half-power band of every closed-loop pole in it narrower
// than the log spacing (shift-invert Arnoldi for the lowest `n_poles` modes, twice
// as many while they do not reach the band's top; a resonant peak narrower than the log
// spacing is bracketed so: its grid value is at least ~0.9 of its peak), and the
// local maxima of the grid, largest first, are refined by Brent's method to
// 1e-8 relative in w until one is below 0.8 of the best peak found. The scan uses
// plain band solves (|S| to ~1e-10); the refinement and the gradient add a step of
// iterative refinement with a long-double residual (~1e-14). With
// `gradient`, d|S_b|/dk at the peak: the peak frequency moves with the gains, but
// d|S_b|/dw = 0 there, so the derivative at fixed w is the derivative of the peak
// (eq. 2-22 for dP/dk: dH/dk_m = -H E^T dP/dk_m E H at the bearings).
struct SensitivityPeaks {
  MatrixXd peak;       // (points, nb): max |S_b|
  MatrixXd frequency;  // (points, nb): where [rad/s]
  // gradient[i] is (nb, n_gains): d peak_b / d k_m (empty without `gradient`)
  std::vector<MatrixXd> gradient;
  std::vector<std::string> error;  // per point: empty, or why it failed
  std::vector<int> unstable;       // per point: 1 if it failed as unstable
};
SensitivityPeaks sensitivity_peaks(const Rotor& rotor,
                                   const Eigen::Ref<const VectorXd>& omegas,
                                   const Eigen::Ref<const MatrixXd>& gains,
                                   double w_low, double w_high, Index grid,
                                   Index n_poles, bool gradient, int threads);

// Steady-state response to unbalances at each spin speed Omega (omegas [rad/s]):
// an unbalance m e [kg m] at node n with phase phi turns with the rotor and loads it
// with the forward-whirling force m e Omega^2 e^{j (Omega t + phi)}, so the response
// is p(t) = U e^{j Omega t} with P(j Omega) U = sum m e Omega^2 e^{j phi} e_n (the
// closed-loop pencil). Returns U at `dofs` (speeds x dofs): |U| is the radius of the
// circular orbit (0-peak) [m], arg U its phase.
MatrixXcd unbalance_response(const Rotor& rotor,
                             const Eigen::Ref<const VectorXd>& omegas,
                             const Eigen::Ref<const VectorXd>& gains,
                             const Eigen::Ref<const Eigen::VectorXi>& nodes,
                             const Eigen::Ref<const VectorXcd>& unbalances,
                             const Eigen::Ref<const Eigen::VectorXi>& dofs,
                             int threads);

}  // namespace ambopt
