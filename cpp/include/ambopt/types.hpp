// Common types and error classes of the ambopt core.
#pragma once

#include <Eigen/Core>
#include <complex>
#include <stdexcept>
#include <string>

namespace ambopt {

using Index = Eigen::Index;
using Complex = std::complex<double>;
using Eigen::MatrixXcd;
using Eigen::MatrixXd;
using Eigen::VectorXcd;
using Eigen::VectorXd;
using Eigen::VectorXi;

// Bad arguments: becomes ValueError in Python.
using InvalidArgument = std::invalid_argument;

// A numerical method failed (no convergence, singular matrix, ...): becomes
// ambopt.NumericalError (a RuntimeError) in Python.
class NumericalError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A quantity that exists only for a stable system (a Lyapunov solution: a Gramian,
// an H2 norm, a cost) was asked of an unstable one. Becomes
// ambopt.UnstableSystemError (a ValueError) in Python.
class UnstableError : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

// Outcome of one mode's Newton correction or continuation, stored per mode in
// TrackedModes::status and Continuation::status (as int, for numpy); bound to
// Python as ambopt._core.ModeStatus.
enum class ModeStatus : int { ok = 0, not_converged = 1, collision = 2 };
constexpr int code(ModeStatus s) { return static_cast<int>(s); }

// Throws InvalidArgument("<name> must have shape (rows, cols), got (r, c)").
void require_shape(const char* name, Index rows, Index cols, Index want_rows,
                   Index want_cols);
// Throws InvalidArgument if any entry is NaN or infinite.
void require_finite(const char* name, const double* data, Index size);
void require_finite(const char* name, const Complex* data, Index size);

}  // namespace ambopt
