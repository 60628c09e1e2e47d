// Modal model of the rotor-bearing system and its H2 norms (paper eq. 2-3 to 2-10).
#pragma once

#include "ambopt/assembly.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// Modal model zeta' = A zeta + B g, y = C zeta (eq. 2-3, 2-5): A = diag(lambda),
// B(k, b) = u_k at bearing b's displacement DOF (input g: forces at the bearings),
// C = B^T (collocated sensors). With eigenvectors normalized by eq. 2-13 the full
// model reproduces (s^2 M + s D + K)^-1 at the bearings exactly:
// sum_k u_k u_k^T / (s - lambda_k).
MatrixXcd modal_input_matrix(const Rotor& rotor, const Eigen::Ref<const MatrixXcd>& U);

// H2 norm ||C (sI - diag(lambda))^-1 B||_2 = sqrt(tr(C P C^*)) with
// diag(lambda) P + P diag(lambda)^* + B B^* = 0 (eq. 2-10, which prints the square:
// the trace itself). Throws UnstableError if some Re(lambda) >= 0.
double h2_norm(const Eigen::Ref<const VectorXcd>& lambda,
               const Eigen::Ref<const MatrixXcd>& B,
               const Eigen::Ref<const MatrixXcd>& C);

// H2 norm of the error system E = H - H_R of eq. 2-9: A_E = diag(lambda, lambda_R),
// B_E = [B; B_R], C_E = [C, -C_R] (C = B^T, C_R = B_R^T when C is empty: a
// symmetric rotor, whose left and right eigenvectors are equal).
double h2_error(const Eigen::Ref<const VectorXcd>& lambda,
                const Eigen::Ref<const MatrixXcd>& B,
                const Eigen::Ref<const VectorXcd>& lambda_r,
                const Eigen::Ref<const MatrixXcd>& B_r,
                const Eigen::Ref<const MatrixXcd>& C = MatrixXcd(),
                const Eigen::Ref<const MatrixXcd>& C_r = MatrixXcd());

}  // namespace ambopt
