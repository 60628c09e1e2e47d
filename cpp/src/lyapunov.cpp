#include "ambopt/lyapunov.hpp"

#include <Eigen/Eigenvalues>
#include <sstream>

namespace ambopt {
namespace {

void require_hurwitz(const Eigen::Ref<const VectorXcd>& lambda) {
  for (Index i = 0; i < lambda.size(); ++i) {
    if (!(lambda(i).real() < 0.0)) {
      std::ostringstream msg;
      msg << "A is not Hurwitz: eigenvalue " << i << " = " << lambda(i)
          << " has Re >= 0, so the Lyapunov equation has no stabilizing solution "
             "(the system is unstable)";
      throw UnstableError(msg.str());
    }
  }
}

// A finite A and Q can still give an infinite or NaN X: Re lambda of a stable A
// so close to 0 (e.g. -1e-310) that lambda_i + conj(lambda_j) underflows, or Q so
// large that X overflows. Raise instead of returning it.
void require_finite_solution(const MatrixXcd& X, const char* solver) {
  if (!X.allFinite()) {
    std::ostringstream msg;
    msg << solver
        << ": the Lyapunov solution is not finite (A is Hurwitz but too close to "
           "marginal stability, or Q too large, for double precision)";
    throw NumericalError(msg.str());
  }
}

}  // namespace

MatrixXcd lyapunov_diagonal(const Eigen::Ref<const VectorXcd>& lambda,
                            const Eigen::Ref<const MatrixXcd>& Q) {
  const Index n = lambda.size();
  require_shape("Q", Q.rows(), Q.cols(), n, n);
  require_finite("lambda", lambda.data(), lambda.size());
  require_finite("Q", Q.data(), Q.size());
  require_hurwitz(lambda);
  MatrixXcd X(n, n);
  for (Index j = 0; j < n; ++j) {
    for (Index i = 0; i < n; ++i)
      X(i, j) = -Q(i, j) / (lambda(i) + std::conj(lambda(j)));
  }
  require_finite_solution(X, "lyapunov_diagonal");
  return X;
}

MatrixXcd lyapunov_schur(const Eigen::Ref<const MatrixXcd>& A,
                         const Eigen::Ref<const MatrixXcd>& Q) {
  const Index n = A.rows();
  if (n == 0) throw InvalidArgument("A must not be empty");
  require_shape("A", A.rows(), A.cols(), n, n);
  require_shape("Q", Q.rows(), Q.cols(), n, n);
  require_finite("A", A.data(), A.size());
  require_finite("Q", Q.data(), Q.size());
  const Eigen::ComplexSchur<MatrixXcd> schur(A);
  if (schur.info() != Eigen::Success) {
    throw NumericalError("complex Schur decomposition did not converge");
  }
  const MatrixXcd& T = schur.matrixT();
  const MatrixXcd& U = schur.matrixU();
  require_hurwitz(T.diagonal());
  const MatrixXcd F = U.adjoint() * Q * U;
  MatrixXcd Y = MatrixXcd::Zero(n, n);
  VectorXcd rhs(n);
  for (Index j = n - 1; j >= 0; --j) {
    // (T + conj(T_jj) I) y_j = -f_j - sum_{k > j} y_k conj(T_jk)
    rhs = -F.col(j);
    if (j + 1 < n) {
      rhs.noalias() -= Y.rightCols(n - j - 1) * T.row(j).tail(n - j - 1).adjoint();
    }
    const Complex shift = std::conj(T(j, j));
    for (Index i = n - 1; i >= 0; --i) {  // back substitution, shifted diagonal
      Complex s = rhs(i);
      if (i + 1 < n) {
        const Index len = n - i - 1;
        s -= T.row(i).tail(len).transpose().cwiseProduct(Y.col(j).tail(len)).sum();
      }
      Y(i, j) = s / (T(i, i) + shift);
    }
  }
  MatrixXcd X = U * Y * U.adjoint();
  require_finite_solution(X, "lyapunov_schur");
  return X;
}

}  // namespace ambopt
