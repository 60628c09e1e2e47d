// Newton refinement of rotor eigenpairs with the bordered band system
// (paper eq. 2-12, 2-13, 2-18).
#pragma once

#include <optional>

#include "ambopt/assembly.hpp"
#include "ambopt/bordered.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// P(lambda) = lambda^2 M + lambda D + K of the rotor in band form (kl = ku = 3);
// a sensor beside its actuator farther than the band is a rank-one term
// (ComplexBand::terms(), with kappa C(lambda) on the actuator's diagonal in the
// band); `transposed`: P(lambda)^T (it differs only there). Without `shaft_stiffness`:
// P(lambda) - Kc, the terms that do work on a rigid motion (slow_modes.hpp).
ComplexBand pencil(const Rotor& rotor, double omega,
                   const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                   bool transposed = false, bool shaft_stiffness = true);

// pencil() with each entry's rounding error in `lo`: P + lo = T(lambda) with every
// sum of the terms exact (the entries of an extended solver, bordered.hpp).
void extended_pencil(const Rotor& rotor, double omega,
                     const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                     bool transposed, ComplexBand& P, ComplexBand& lo);

// Where a bordered solve with T(lambda) in double is too poor to refine: the
// rounding of Kc's entries in T(lambda) and in its factors, ~eps ||K|| at each of
// the n DOFs along the shaft, against the modes' own |lambda|^2 ||M||:
// n eps ||K|| >= kExtendedRounding |lambda|^2 ||M|| (infinity norms). For the
// flywheel's rigid modes that is 1.8e-6 at x4, 0.18 at x100, 0.64 at x150 and 220
// at x1000 (the measured first correction of a solve in double: 6e-9, 8e-3,
// 3e-2 .. 0.15, and > 1 at x1000, arnoldi.cpp). There the solvers of T(lambda)
// factor it in double-double (pencil_solver(), Newton's Jacobians:
// ExtendedBorderedLU, bordered.hpp). Only past kMaxDenseBordered DOFs: smaller
// models keep the checked solve in double with its dense fallback.
constexpr double kExtendedRounding = 0.3;
bool needs_extended(const Rotor& rotor, Complex lambda);

// The solver of [T(lambda), b; c^T, d] (T(lambda)^T with `transposed`): extended
// (T(lambda)'s entries as exact sums, factored in double-double) where
// needs_extended(), else in double. An extended solver's solve() has no residual
// check: refine its solutions with the residual in twice the precision
// (solve_refined()).
BorderedSolver pencil_solver(const Rotor& rotor, double omega,
                             const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                             bool transposed, const Eigen::Ref<const VectorXcd>& b,
                             const Eigen::Ref<const VectorXcd>& c, Complex d);

// w = (2 lambda M + D) u = P'(lambda) u and u^T M u, from the band pieces. For a
// controlled rotor (controller.hpp) everything here is of T(lambda): P(lambda) is
// T(lambda), w = T'(lambda) u and uMu = u^T T''(lambda) u / 2 (of T^T with
// `transposed`).
void derivative_products(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                         const Eigen::Ref<const VectorXcd>& u, VectorXcd& w,
                         Complex& uMu, bool transposed = false);

// r = T(lambda) u (P(lambda) u for a rotor without controllers), the products of
// the shaft stiffness Kc in twice the precision as in Newton's residual: the
// residual of an iterative refinement of solves with pencil() (the shift-invert
// operator, arnoldi.cpp).
void pencil_product(const Rotor& rotor, double omega,
                    const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                    const Eigen::Ref<const VectorXcd>& u, VectorXcd& r);
// w^T T''(lambda) u / 2 (T'' = 2 M + kappa C''(lambda) at (actuator, sensor)).
Complex half_second_product(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains,
                            Complex lambda, const Eigen::Ref<const VectorXcd>& w,
                            const Eigen::Ref<const VectorXcd>& u);

// The left eigenvector of a rotor that is not symmetric (Rotor::symmetric(): a
// sensor beside its actuator): w with T(lambda)^T w = 0 and w^T T'(lambda) u = 1,
// from one bordered band solve at the eigenpair (lambda, u). False if it fails.
bool left_vector(const Rotor& rotor, double omega,
                 const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                 const Eigen::Ref<const VectorXcd>& u, VectorXcd& w);

// Null vector of P(lambda) at an (approximate) eigenvalue from one bordered solve
// [P e; e^T 0] [u; y] = [0; 1] with e the last DOF. Returns false if the band
// factorization is not reliable there (eigenvector's last entry negligible).
bool null_vector(const Rotor& rotor, double omega,
                 const Eigen::Ref<const VectorXd>& gains, Complex lambda, VectorXcd& u);

// Newton's method on F(u, lambda) = [(lambda^2 M + lambda D + K) u;
// u^T (2 lambda M + D) u - 1] (eq. 2-12, 2-13) for one eigenpair of the rotor. Its
// Jacobian is the bordered matrix of eq. 2-18 (bottom row doubled), factored in
// band form (bordered.hpp). The residual is accumulated in double-double from the
// separate pieces Mc, Cc, G, Kc and the bearing terms, so the small bearing
// stiffness (~1e5 N/m) is not lost against FE entries of ~1e10 and eigenvalues
// reach ~1e-13 relative accuracy. Returns false (and leaves lambda, u unchanged) if
// the iteration does not converge in `max_iter` steps.
struct RefineStatus {
  bool converged = false;
  int iterations = 0;
  double residual = 0.0;  // relative backward error of the final pair
};
RefineStatus refine_mode(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                         VectorXcd& u, int max_iter = 8);

// The Newton iteration behind refine_mode(), with its stopping rule as a parameter
// and the factored Jacobian of the last iteration kept: at a converged pair that is
// the bordered matrix of the sensitivity system (eq. 2-23) with its last row
// doubled, so the sensitivities cost one more solve, not a factorization. The
// iteration stops when the relative steps of lambda and u are below `tol_lambda`
// and `tol_vector` (or stagnate, see refine.cpp); the last step is applied, so the
// Jacobian belongs to the point before it (`lambda_j`, `u_j`), which differs from
// the returned pair by that step.
struct NewtonPair {
  RefineStatus status;
  std::optional<BorderedSolver> jacobian;  // empty unless converged
  Complex lambda_j;
  VectorXcd u_j;
};
NewtonPair newton_pair(const Rotor& rotor, double omega,
                       const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                       VectorXcd& u, int max_iter, double tol_lambda,
                       double tol_vector);
// Hands a used pair's Jacobian storage back to the calling thread's next
// newton_pair(), which factors in it (no allocation: a continuation's corrector
// runs thousands of Newton iterations of one size); `np.jacobian` is empty after.
void recycle(NewtonPair& np);

// Solves the bordered system [T(lambda), b; c^T, d] X = F (T(lambda)^T with
// `transposed`) at an eigenvalue, X holding F on entry: `solver` factors that
// matrix or one near it (a Newton Jacobian at the previous iterate). A solve in
// double alone is accurate to ~eps cond(B) only, and cond(B) grows as the element
// length^-4 (the shaft stiffness EI / l^3 against lambda^2 M of the low modes: 1e10
// at x4, 2e14 at x50), which the eigenpair sensitivities of fine meshes cannot
// afford. Where ||K|| >= kRefineConditioning |lambda|^2 ||M|| the solve is refined
// in mixed precision (GMRES-IR): an outer refinement on the true residual, each
// product with B's Kc in twice the precision (as Newton's residual), its
// corrections by `inner` steps of GMRES preconditioned by `solver`; to 1e-9 of
// the column, or until a step shrinks the residual by less than 10x, in at most
// max_steps products. Elsewhere, and where the refinement does not contract, it is
// solver.solve(X, true, tol) (tol: its accepted residual, BorderedSolver).
// The preconditioned residual it measures is no proof of accuracy where the solve
// in double is poor (past ~3000 elements of the flywheel: 1e-12 measured, the
// solution 1e-3 off with inner = 2): callers that can, check the result
// (sensitivity.cpp).
constexpr double kRefineConditioning = 1e7;
void solve_refined(const Rotor& rotor, double omega,
                   const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                   bool transposed, const VectorXcd& b, const VectorXcd& c, Complex d,
                   const BorderedSolver& solver, MatrixXcd& X, double tol = 1e-11,
                   int max_steps = 10, int inner = 2);

// Relative backward error ||P(lambda) u|| / ((|lambda|^2 ||M|| + |lambda| ||D|| +
// ||K||) ||u||), residual as Newton's (Kc u in twice the precision), infinity norms.
double relative_residual(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                         const Eigen::Ref<const VectorXcd>& u);

// Two-sided Newton for a rotor that is not symmetric: each step takes the left
// vector at the iterate (left_vector) and a Newton step of (u, lambda) on
// [T(lambda) u; w^T T'(lambda) u - 1] with w fixed (Jacobian [T, T'u; w^T T',
// w^T T'' u], bordered band LU). On convergence (the stopping rule of newton_pair)
// lambda, u and the left vector w are returned with w^T T' u = 1, |u| ~ |w| (max
// modulus) and u's sign rule; else they are left unchanged.
RefineStatus refine_pair(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                         VectorXcd& u, VectorXcd& w, int max_iter = 8,
                         double tol_lambda = 8 * 2.220446049250313e-16,
                         double tol_vector = 1e-12);

}  // namespace ambopt
