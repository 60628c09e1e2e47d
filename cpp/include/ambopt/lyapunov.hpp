// Complex Lyapunov equations A X + X A^* + Q = 0 (paper eq. 2-10, 3-5, 3-9).
#pragma once

#include "ambopt/types.hpp"

namespace ambopt {

// Closed form for diagonal A = diag(lambda):
//   X_ij = -Q_ij / (lambda_i + conj(lambda_j)).
// Throws UnstableError naming the first eigenvalue with Re >= 0, NumericalError
// if X is not finite (Re lambda within underflow of 0, or Q near overflow).
MatrixXcd lyapunov_diagonal(const Eigen::Ref<const VectorXcd>& lambda,
                            const Eigen::Ref<const MatrixXcd>& Q);

// Dense A: complex Bartels-Stewart. With the Schur form A = U T U^*, solves
// T Y + Y T^* + U^* Q U = 0 column by column from the last (each column one
// triangular solve with T + conj(T_jj) I), then X = U Y U^*. O(n^3). Errors as
// for lyapunov_diagonal.
MatrixXcd lyapunov_schur(const Eigen::Ref<const MatrixXcd>& A,
                         const Eigen::Ref<const MatrixXcd>& Q);

}  // namespace ambopt
