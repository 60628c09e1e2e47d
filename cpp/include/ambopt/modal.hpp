// The complex quadratic eigenproblem of the rotor (paper eq. 2-12, 2-13) and the
// backward/forward labelling of its modes.
#pragma once

#include <vector>

#include "ambopt/assembly.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// All 2n eigenpairs of (lambda^2 M + lambda D + K) u = 0 (eq. 2-12), M real
// symmetric positive definite, D and K complex. Solved through a scaled first-order
// form: with M = L L^T and y = L^T u, the state [y; lambda y / s] with
// s = sqrt(||L^-1 K L^-T||) keeps both blocks of the companion matrix of the same
// size, so small and large eigenvalues are computed to similar relative accuracy.
struct QuadraticEigen {
  VectorXcd values;    // lambda [rad/s], unsorted
  MatrixXcd vectors;   // u, columns, not normalized (empty unless requested)
  double scale = 1.0;  // s, about the largest |lambda|
};
QuadraticEigen solve_quadratic(const Eigen::Ref<const MatrixXd>& M,
                               const Eigen::Ref<const MatrixXcd>& D,
                               const Eigen::Ref<const MatrixXcd>& K, bool vectors);

// Scales every column of U so that u^T (2 lambda M + D) u = 1 (eq. 2-13, a
// transpose, not a conjugate transpose), then fixes the remaining sign: the entry of
// largest modulus (the first one within 1e-8 of the largest) gets a positive real
// part. Throws NumericalError naming the mode if u^T (2 lambda M + D) u vanishes
// (a defective eigenvalue, e.g. rigid-body modes of a free rotor).
void normalize_modes(const Eigen::Ref<const MatrixXd>& M,
                     const Eigen::Ref<const MatrixXcd>& D,
                     const Eigen::Ref<const VectorXcd>& values, MatrixXcd& U);

// One mode: normalizes u in place as above and returns false if the product
// vanishes; normM, normD are the infinity norms of M and D (infinity_norm()).
// fix_sign() applies only the sign rule and returns true if it flipped u.
bool normalize_mode(const Eigen::Ref<const MatrixXd>& M,
                    const Eigen::Ref<const MatrixXcd>& D, Complex lambda,
                    Eigen::Ref<VectorXcd> u, double normM, double normD);
double infinity_norm(const Eigen::Ref<const MatrixXd>& A);
double infinity_norm(const Eigen::Ref<const MatrixXcd>& A);
bool fix_sign(Eigen::Ref<VectorXcd> u);

// All 2 n + n_x eigenvalues of a controlled rotor's closed loop (controller.hpp),
// its n_x controller states included, from the Schur form of a first-order
// realization (as solve_quadratic(), the controller states balanced), with the
// rotor parts u of the eigenvectors (not normalized) if requested. For a rotor
// without controllers this is solve_quadratic() of its M, D, K.
QuadraticEigen solve_closed_loop(const Rotor& rotor, double omega,
                                 const Eigen::Ref<const VectorXd>& gains, bool vectors);

// A mode of any rotor normalized by u^T T'(lambda) u = 1 (eq. 2-13 with T' =
// 2 lambda M + D for PD bearings), with the sign rule; false if the product vanishes.
bool normalize_mode(const Rotor& rotor, double omega,
                    const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                    Eigen::Ref<VectorXcd> u);

// The controllers' share of a mode of a controlled rotor: the participation of the
// controller states in the mode. With the realization of controller.hpp, C(s) =
// c^T (sI - A)^-1 b + d0 + d1 s, the left and right eigenvectors of the first-order
// closed loop, restricted to the states x_b, give the product
//   p_x = sum_b kappa_b (C_b'(lambda) - d1_b) u_b^2
// and the rotor's p_r = u^T T'(lambda) u - p_x (p_r + p_x = 1 for a normalized u).
// The share is |p_x| / (|p_x| + |p_r|) (0 without controllers); a mode with share
// > 1/2 is a controller mode (labelled C).
// With a sensor beside its actuator, p_x = sum_b kappa_b (C_b' - d1_b) w_a u_s and
// p_r = w^T T' u - p_x with the left vector `left` (refine.hpp: left_vector).
// On a pedestal the bearing's term is rho_b^2 kappa_b (C_b' - d1_b) (assembly.hpp
// Pedestal): the pedestal's own share counts as the rotor's (a structural mode).
double controller_share(const Rotor& rotor, double omega,
                        const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                        const Eigen::Ref<const VectorXcd>& u,
                        const VectorXcd* left = nullptr);
constexpr double kControllerShare = 0.5;

// Whirl direction and number of each mode. whirl = -1 backward (Im lambda < 0),
// +1 forward (Im lambda > 0), 0 non-oscillating (|Im lambda| <= 0.02 |Re lambda|:
// overdamped or real unstable modes, whose gyroscopic coupling adds a tiny Im). Modes
// are numbered 1, 2, ... by |Im lambda| within the backward and forward sets (by
// |lambda| within the non-oscillating set). `order` lists the modes in label order 1B,
// 1F, 2B, 2F, ... with non-oscillating modes 1R, 2R, ... after them. With a
// `controller` mask (one entry per mode, controlled rotors), the modes it marks are
// controller modes: whirl = 2, numbered 1C, 2C, ... by |lambda|, listed last.
struct ModeLabels {
  VectorXi whirl;
  VectorXi number;
  VectorXi order;
};
ModeLabels label_modes(const Eigen::Ref<const VectorXcd>& values,
                       const std::vector<bool>& controller = {});

// The "lowest" `count` modes, the ones a reduced model retains: the smallest
// |lambda| (undamped natural frequency), ties broken by label order. For the
// flywheel's 10 this is 1B .. 5F, as in the paper; unlike the first 10 in label
// order it stays the same set when a heavily damped rigid-body pair turns into
// two real (R) modes, which label order would list last.
std::vector<Index> lowest_modes(const Eigen::Ref<const VectorXcd>& values, Index count,
                                const std::vector<bool>& controller = {});

// Largest model for the dense full eigen-solve (a 2000 x 2000 complex Schur form:
// a few minutes on one core); rotor_modes() and sweep_speeds() refuse larger ones.
constexpr Index kMaxDenseDof = 1000;
void require_dense_size(const Rotor& rotor);

// Modes of the rotor at spin speed `omega` [rad/s] and gains, in label order.
// Eigenvalues come from the Schur form of the scaled companion matrix; each
// eigenvector is the null vector of the bordered band matrix at that eigenvalue,
// and the pair is then refined by refine_mode(). A pair whose refinement fails
// falls back to the dense eigenvector of the companion matrix. With `vectors`
// false, modes that cannot be refined keep their Schur eigenvalue. An eigenvalue
// with |lambda| <= 1e-7 s (s ~ the largest |lambda|) whose refinement fails is the
// defective double zero of a rigid-body mode of a rotor free in some direction
// (the Schur form resolves it only to ~sqrt(eps) s): it is returned as exactly 0,
// and with `vectors` true it raises NumericalError (it cannot be normalized).
// With `max_modes` >= 0 only the lowest max_modes modes (lowest_modes(): smallest
// |lambda|) are refined and returned, in label order. When they are few against all 2n
// (2 max_modes + 20 < 2n), or the model is beyond the dense limit, they come from
// shift-invert Arnoldi (arnoldi.hpp) and max_real is NaN; otherwise (or when Arnoldi
// cannot certify its selection) from the dense Schur form, and max_real is the largest
// Re lambda of all modes (the full model's stability margin).
struct ModalSolution {
  VectorXcd values;
  MatrixXcd vectors;  // normalized by eq. 2-13 (empty when not requested)
  // Left eigenvectors w (T^T w = 0, w^T T' u = 1) of a rotor that is not
  // symmetric (a sensor beside its actuator); empty otherwise (w = u).
  MatrixXcd left;
  VectorXi whirl;
  VectorXi number;
  double max_real = 0.0;
};
ModalSolution rotor_modes(const Rotor& rotor, double omega,
                          const Eigen::Ref<const VectorXd>& gains, bool vectors,
                          Index max_modes = -1);

// The full model's stability margin at omega [rad/s] and gains: the largest
// Re lambda [1/s] of all its modes by the dense solve (rotor_modes) up to
// kMaxDenseCheckDof DOF. Beyond (or with `krylov`), that of the modes found by
// modes_within() (arnoldi.hpp) in disks covering 0 (radius r0 = max(floor, R / 64))
// and the imaginary axis up to R = stability_radius(floor) [rad/s], each refined by
// Newton: every mode with |lambda| <= 0.8 r0, or within 0.24 |Im lambda| of the
// axis (growing or lightly damped) up to R (modal.cpp). Computed, not proven: modes
// beyond R, and modes beyond 0.8 r0 growing faster than that, are not looked at.
// Within the dense limit (kMaxDenseDof) the dense solve stands in where modes
// beyond the band may grow (a sensor beside its actuator, cross-coupling), and
// where the Krylov check has no band (R = 0), no operator (a factor's pole at 0)
// or cannot decide;
// beyond it, and with `krylov`, those throw: NumericalError when a disk's set cannot
// be certified, a pair near its centre does not refine or the band holds no mode;
// InvalidArgument without the operator or for R = 0 (floor).
struct StabilityMargin {
  double max_real = 0.0;
  double radius = 0.0;  // infinite: all modes (dense)
  VectorXcd values;     // beyond the dense limit: the refined modes within radius
};
// The dense path's size: its O(n^3) closed loop costs 4x the Krylov check at 128
// DOF (60 vs 15 ms, the flywheel split 3 times with built controllers on
// pedestals) and 170x at 506 (8.4 s vs 50 ms): a descent evaluates it at every
// step where the energy certificate does not apply.
constexpr Index kMaxDenseCheckDof = 128;
StabilityMargin stability_margin(const Rotor& rotor, double omega,
                                 const Eigen::Ref<const VectorXd>& gains, double floor,
                                 bool krylov = false);

// Eigenvalues (label order) at many speeds [rad/s] for a Campbell diagram:
// values(s, k), whirl(s, k) and number(s, k) of mode k at speed s. These are the
// unrefined Schur eigenvalues (see rotor_modes()).
struct SpeedSweep {
  MatrixXcd values;
  Eigen::MatrixXi whirl;
  Eigen::MatrixXi number;
};
SpeedSweep sweep_speeds(const Rotor& rotor, const Eigen::Ref<const VectorXd>& omegas,
                        const Eigen::Ref<const VectorXd>& gains);

}  // namespace ambopt
