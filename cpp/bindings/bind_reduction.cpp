#include "ambopt/lyapunov.hpp"
#include "ambopt/reduction.hpp"
#include "pybind.hpp"

using namespace ambopt;

void bind_reduction(py::module_& m) {
  m.def(
      "lyapunov_diagonal",
      [](const Eigen::Ref<const VectorXcd>& lam, const Eigen::Ref<const MatrixXcd>& Q) {
        return lyapunov_diagonal(lam, Q);
      },
      "lam"_a, "Q"_a, "X of diag(lam) X + X diag(lam)^* + Q = 0 (closed form)");
  m.def(
      "lyapunov_schur",
      [](const Eigen::Ref<const MatrixXcd>& A, const Eigen::Ref<const MatrixXcd>& Q) {
        py::gil_scoped_release release;  // pure Eigen work on converted arguments
        return lyapunov_schur(A, Q);
      },
      "A"_a, "Q"_a, "X of A X + X A^* + Q = 0 (complex Bartels-Stewart)");
  m.def("modal_input_matrix", &modal_input_matrix, "rotor"_a, "U"_a,
        "B of eq. 2-3: B[k, b] = U[bearing dof b, k]");
  m.def("h2_norm", &h2_norm, "lam"_a, "B"_a, "C"_a,
        "||C (sI - diag(lam))^-1 B||_2 (eq. 2-10, square root taken)");
  m.def("h2_error", &h2_error, "lam"_a, "B"_a, "lam_r"_a, "B_r"_a, "C"_a = MatrixXcd(),
        "C_r"_a = MatrixXcd(),
        "||H - H_R||_2 via the error system of eq. 2-9 (C = B^T unless given)");
}
