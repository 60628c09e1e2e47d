#include "ambopt/types.hpp"

#include <cmath>
#include <sstream>
#include <string>

#include "ambopt/parallel.hpp"

namespace ambopt {

void require_shape(const char* name, Index rows, Index cols, Index want_rows,
                   Index want_cols) {
  if (rows != want_rows || cols != want_cols) {
    std::ostringstream msg;
    msg << name << " must have shape (" << want_rows << ", " << want_cols << "), got ("
        << rows << ", " << cols << ")";
    throw InvalidArgument(msg.str());
  }
}

void require_finite(const char* name, const double* data, Index size) {
  for (Index i = 0; i < size; ++i) {
    if (!std::isfinite(data[i])) {
      std::ostringstream msg;
      msg << name << " must be finite, got " << data[i] << " at flat index " << i;
      throw InvalidArgument(msg.str());
    }
  }
}

void require_finite(const char* name, const Complex* data, Index size) {
  for (Index i = 0; i < size; ++i) {
    if (!std::isfinite(data[i].real()) || !std::isfinite(data[i].imag())) {
      std::ostringstream msg;
      msg << name << " must be finite, got " << data[i] << " at flat index " << i;
      throw InvalidArgument(msg.str());
    }
  }
}

void check_threads(int threads) {
  if (threads < 0 || threads > 1024)
    throw InvalidArgument("threads must be in [0, 1024] (0: all cores), got " +
                          std::to_string(threads));
}

}  // namespace ambopt
