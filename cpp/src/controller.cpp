#include "ambopt/controller.hpp"

#include <Eigen/LU>
#include <cmath>
#include <sstream>

namespace ambopt {
namespace {

Jet times(const Jet& f, const Jet& g) {  // the product rule, twice
  return Jet{f.value * g.value, f.d1 * g.value + f.value * g.d1,
             f.d2 * g.value + 2.0 * f.d1 * g.d1 + f.value * g.d2};
}

Jet operator*(double a, const Jet& f) { return Jet{a * f.value, a * f.d1, a * f.d2}; }

Jet operator+(const Jet& f, const Jet& g) {
  return Jet{f.value + g.value, f.d1 + g.d1, f.d2 + g.d2};
}

}  // namespace

void validate(const Controller& c, const char* where) {
  const Index n = c.A.rows();
  std::ostringstream msg;
  msg << where << ": ";
  if (c.A.cols() != n || c.b.size() != n || c.c.size() != n) {
    msg << "the filter realization must have A (n x n), b (n), c (n), got A ("
        << c.A.rows() << " x " << c.A.cols() << "), b (" << c.b.size() << "), c ("
        << c.c.size() << ")";
    throw InvalidArgument(msg.str());
  }
  if (!c.A.allFinite() || !c.b.allFinite() || !c.c.allFinite() || !std::isfinite(c.d)) {
    msg << "the filter realization must be finite";
    throw InvalidArgument(msg.str());
  }
  if (!(c.derivative_filter > 0.0)) {  // also NaN; +inf is the ideal derivative
    msg << "derivative_filter must be > 0 [rad/s] (or infinite), got "
        << c.derivative_filter;
    throw InvalidArgument(msg.str());
  }
}

Jet ControllerBasis::combine(double kp_gain, double kd_gain, double ki_gain) const {
  return kp_gain * kp + kd_gain * kd + ki_gain * ki;
}

ControllerBasis controller_basis(const Controller& c, Complex s) {
  // F(s) = c^T R b + d, R = (s I - A)^-1: F' = -c^T R^2 b, F'' = 2 c^T R^3 b.
  Jet F{Complex(c.d), 0.0, 0.0};
  const Index n = c.A.rows();
  if (n > 0) {
    MatrixXcd S = -c.A.cast<Complex>();
    S.diagonal().array() += s;
    const Eigen::PartialPivLU<MatrixXcd> lu(S);
    const VectorXcd x1 = lu.solve(c.b.cast<Complex>());
    const VectorXcd x2 = lu.solve(x1);
    const VectorXcd x3 = lu.solve(x2);
    const VectorXcd cc = c.c.cast<Complex>();
    F.value += cc.dot(x1);  // dot conjugates its first argument: cc is real
    F.d1 = -cc.dot(x2);
    F.d2 = 2.0 * cc.dot(x3);
  }
  Jet derivative;  // s w / (s + w) = w - w^2 / (s + w), or s
  const double w = c.derivative_filter;
  if (std::isinf(w)) {
    derivative = Jet{s, 1.0, 0.0};
  } else {
    const Complex q = 1.0 / (s + w);
    derivative = Jet{w * s * q, w * w * q * q, -2.0 * w * w * q * q * q};
  }
  const Complex r = 1.0 / s;
  const Jet integral{r, -r * r, 2.0 * r * r * r};
  return ControllerBasis{F, times(F, derivative), times(F, integral)};
}

Realization realize(const Controller& c, double kp, double kd, double ki) {
  Realization out;
  if (kp == 0.0 && kd == 0.0 && ki == 0.0) {  // C = 0
    out.A.resize(0, 0);
    out.b.resize(0);
    out.c.resize(0);
    return out;
  }
  const double w = c.derivative_filter;
  const bool ideal = std::isinf(w);
  const Index nf = c.A.rows();
  const bool integrator = ki != 0.0, filter = kd != 0.0 && !ideal;
  const Index ni = nf, nd = nf + (integrator ? 1 : 0);
  const Index n = nd + (filter ? 1 : 0);
  out.A = MatrixXd::Zero(n, n);
  out.b = VectorXd::Zero(n);
  out.c = VectorXd::Zero(n);
  // F: x_F' = A x_F + b p, y = c^T x_F + d p.
  out.A.topLeftCorner(nf, nf) = c.A;
  out.b.head(nf) = c.b;
  const double kdf = ideal ? 0.0 : kd, kdi = ideal ? kd : 0.0;
  // v = kp y + ki x_i + kd w (y - x_d)   (filtered derivative), or
  // v = kp y + ki x_i + kd y',  y' = c^T A x_F + c^T b p + d p'   (ideal).
  const double direct = ideal ? kp : kp + kdf * w;  // (0 * inf is NaN)
  out.c.head(nf) = direct * c.c;
  out.d0 = direct * c.d;
  if (nf > 0 && kdi != 0.0) {
    out.c.head(nf) += kdi * (c.A.transpose() * c.c);
    out.d0 += kdi * c.c.dot(c.b);
  }
  out.d1 = kdi * c.d;
  if (integrator) {  // x_i' = y
    out.A.row(ni).head(nf) = c.c.transpose();
    out.b(ni) = c.d;
    out.c(ni) = ki;
  }
  if (filter) {  // x_d' = w (y - x_d)
    out.A.row(nd).head(nf) = w * c.c.transpose();
    out.A(nd, nd) = -w;
    out.b(nd) = w * c.d;
    out.c(nd) = -kd * w;
  }
  return out;
}

}  // namespace ambopt
