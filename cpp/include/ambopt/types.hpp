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

// Throws InvalidArgument("<name> must have shape (rows, cols), got (r, c)").
void require_shape(const char* name, Index rows, Index cols, Index want_rows,
                   Index want_cols);
// Throws InvalidArgument if any entry is NaN or infinite.
void require_finite(const char* name, const double* data, Index size);
void require_finite(const char* name, const Complex* data, Index size);

}  // namespace ambopt
