#include "ambopt/reduction.hpp"

#include <algorithm>
#include <cmath>

#include "ambopt/lyapunov.hpp"

namespace ambopt {

MatrixXcd modal_input_matrix(const Rotor& rotor, const Eigen::Ref<const MatrixXcd>& U) {
  require_shape("U", U.rows(), U.cols(), rotor.n_dof(), U.cols());
  MatrixXcd B(U.cols(), rotor.n_bearings());
  for (Index b = 0; b < rotor.n_bearings(); ++b) {
    B.col(b) = U.row(rotor.bearing_dof(b)).transpose();
  }
  return B;
}

double h2_norm(const Eigen::Ref<const VectorXcd>& lambda,
               const Eigen::Ref<const MatrixXcd>& B,
               const Eigen::Ref<const MatrixXcd>& C) {
  const Index m = lambda.size();
  require_shape("B", B.rows(), B.cols(), m, B.cols());
  require_shape("C", C.rows(), C.cols(), C.rows(), m);
  const MatrixXcd P = lyapunov_diagonal(lambda, B * B.adjoint());  // eq. 2-10
  const double trace = (C * P * C.adjoint()).trace().real();
  return std::sqrt(std::max(trace, 0.0));
}

double h2_error(const Eigen::Ref<const VectorXcd>& lambda,
                const Eigen::Ref<const MatrixXcd>& B,
                const Eigen::Ref<const VectorXcd>& lambda_r,
                const Eigen::Ref<const MatrixXcd>& B_r,
                const Eigen::Ref<const MatrixXcd>& C,
                const Eigen::Ref<const MatrixXcd>& C_r) {
  const Index m = lambda.size(), r = lambda_r.size(), p = B.cols();
  require_shape("B_r", B_r.rows(), B_r.cols(), r, p);
  VectorXcd lambda_e(m + r);
  lambda_e << lambda, lambda_r;  // eq. 2-9
  MatrixXcd B_e(m + r, p);
  B_e << B, B_r;
  MatrixXcd C_e(p, m + r);
  if (C.size() == 0) {
    C_e << B.transpose(), -B_r.transpose();
  } else {
    require_shape("C", C.rows(), C.cols(), p, m);
    require_shape("C_r", C_r.rows(), C_r.cols(), p, r);
    C_e << C, -C_r;
  }
  return h2_norm(lambda_e, B_e, C_e);
}

}  // namespace ambopt
