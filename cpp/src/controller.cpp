#include "ambopt/controller.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>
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
  for (std::size_t k = 0; k < c.factors.size(); ++k) {
    const Factor& f = c.factors[k];
    const Index n = f.A.rows();
    std::ostringstream msg;
    msg << where << " factor " << k << ": ";
    if (f.A.cols() != n || f.b.size() != n || f.c.size() != n) {
      msg << "the realization must have A (n x n), b (n), c (n), got A (" << f.A.rows()
          << " x " << f.A.cols() << "), b (" << f.b.size() << "), c (" << f.c.size()
          << ")";
      throw InvalidArgument(msg.str());
    }
    if (!f.A.allFinite() || !f.b.allFinite() || !f.c.allFinite() ||
        !std::isfinite(f.d)) {
      msg << "the realization must be finite";
      throw InvalidArgument(msg.str());
    }
  }
  if (!(c.derivative_filter > 0.0)) {  // also NaN; +inf is the ideal derivative
    std::ostringstream msg;
    msg << where << ": derivative_filter must be > 0 [rad/s] (or infinite), got "
        << c.derivative_filter;
    throw InvalidArgument(msg.str());
  }
}

Factor Controller::series() const {
  Factor out;  // F = 1
  out.A.resize(0, 0);
  out.b.resize(0);
  out.c.resize(0);
  for (const Factor& f : factors) {
    // first (A, b, c, d), then f: x_f' = A_f x_f + b_f y, y = c x + d u
    const Index n = out.A.rows(), m = f.A.rows();
    MatrixXd A = MatrixXd::Zero(n + m, n + m);
    A.topLeftCorner(n, n) = out.A;
    A.bottomLeftCorner(m, n) = f.b * out.c.transpose();
    A.bottomRightCorner(m, m) = f.A;
    VectorXd b(n + m), c(n + m);
    b << out.b, f.b * out.d;
    c << f.d * out.c, f.c;
    out.A = A;
    out.b = b;
    out.c = c;
    out.d = f.d * out.d;
  }
  return out;
}

Jet ControllerBasis::combine(double kp_gain, double kd_gain, double ki_gain) const {
  return kp_gain * kp + kd_gain * kd + ki_gain * ki;
}

FilterTransfer::FilterTransfer(const Controller& c) {
  for (const Factor& f : c.factors) {
    Piece p;
    p.factor = f;
    const Index n = f.A.rows();
    if (n > 0) {
      const Eigen::EigenSolver<MatrixXd> es(f.A);
      if (es.info() != Eigen::Success) {
        p.modal = false;
      } else {
        const MatrixXcd V = es.eigenvectors();
        const Eigen::JacobiSVD<MatrixXcd> svd(V);
        const VectorXd sv = svd.singularValues();
        if (!(sv(n - 1) > 0.0) || sv(0) / sv(n - 1) > 1e4) {
          p.modal = false;  // (nearly) defective: repeated poles
        } else {
          const Eigen::PartialPivLU<MatrixXcd> lu(V);
          const VectorXcd wb = lu.solve(f.b.cast<Complex>());        // V^-1 b
          const VectorXcd cv = V.transpose() * f.c.cast<Complex>();  // (c^T V)^T
          p.poles = es.eigenvalues();
          p.residues = cv.cwiseProduct(wb);
        }
      }
    }
    m_pieces.push_back(std::move(p));
  }
}

Jet FilterTransfer::evaluate(const Piece& p, Complex s) {
  const Factor& f = p.factor;
  Jet F{Complex(f.d), 0.0, 0.0};
  const Index n = f.A.rows();
  if (n == 0) return F;
  if (p.modal) {
    for (Index i = 0; i < n; ++i) {
      const Complex q = 1.0 / (s - p.poles(i)), rq = p.residues(i) * q;
      F.value += rq;
      F.d1 -= rq * q;
      F.d2 += 2.0 * rq * q * q;
    }
    return F;
  }
  // c^T R b + d, R = (s I - A)^-1: derivatives -c^T R^2 b and 2 c^T R^3 b.
  MatrixXcd S = -f.A.cast<Complex>();
  S.diagonal().array() += s;
  const Eigen::PartialPivLU<MatrixXcd> lu(S);
  const VectorXcd x1 = lu.solve(f.b.cast<Complex>());
  const VectorXcd x2 = lu.solve(x1);
  const VectorXcd x3 = lu.solve(x2);
  const VectorXcd cc = f.c.cast<Complex>();
  F.value += cc.dot(x1);  // dot conjugates its first argument: cc is real
  F.d1 = -cc.dot(x2);
  F.d2 = 2.0 * cc.dot(x3);
  return F;
}

Jet FilterTransfer::at(Complex s) const {
  Jet F{Complex(1.0), 0.0, 0.0};
  for (const Piece& p : m_pieces) F = times(F, evaluate(p, s));
  return F;
}

ControllerBasis controller_basis(double derivative_filter, const Jet& F, Complex s) {
  Jet derivative;  // s w / (s + w) = w - w^2 / (s + w), or s
  const double w = derivative_filter;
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
  const Factor F = c.series();
  const Index nf = F.A.rows();
  const bool integrator = ki != 0.0, filter = kd != 0.0 && !ideal;
  const Index ni = nf, nd = nf + (integrator ? 1 : 0);
  const Index n = nd + (filter ? 1 : 0);
  out.A = MatrixXd::Zero(n, n);
  out.b = VectorXd::Zero(n);
  out.c = VectorXd::Zero(n);
  // F: x_F' = A x_F + b p, y = c^T x_F + d p.
  out.A.topLeftCorner(nf, nf) = F.A;
  out.b.head(nf) = F.b;
  const double kdf = ideal ? 0.0 : kd, kdi = ideal ? kd : 0.0;
  // v = kp y + ki x_i + kd w (y - x_d)   (filtered derivative), or
  // v = kp y + ki x_i + kd y',  y' = c^T A x_F + c^T b p + d p'   (ideal).
  const double direct = ideal ? kp : kp + kdf * w;  // (0 * inf is NaN)
  out.c.head(nf) = direct * F.c;
  out.d0 = direct * F.d;
  if (nf > 0 && kdi != 0.0) {
    out.c.head(nf) += kdi * (F.A.transpose() * F.c);
    out.d0 += kdi * F.c.dot(F.b);
  }
  out.d1 = kdi * F.d;
  if (integrator) {  // x_i' = y
    out.A.row(ni).head(nf) = F.c.transpose();
    out.b(ni) = F.d;
    out.c(ni) = ki;
  }
  if (filter) {  // x_d' = w (y - x_d)
    out.A.row(nd).head(nf) = w * F.c.transpose();
    out.A(nd, nd) = -w;
    out.b(nd) = w * F.d;
    out.c(nd) = -kd * w;
  }
  return out;
}

}  // namespace ambopt
