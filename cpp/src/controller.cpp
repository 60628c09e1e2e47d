#include "ambopt/controller.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>
#include <sstream>

namespace ambopt {
namespace {

constexpr double kPi = 3.14159265358979323846;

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
  for (std::size_t k = 0; k < c.free.size(); ++k) {
    const FreeCorner& f = c.free[k];
    std::ostringstream msg;
    msg << where << " free corner " << k << ": ";
    if (f.factor < -1 || f.factor >= static_cast<Index>(c.factors.size())) {
      msg << "factor must be -1 (the derivative filter) or in [0, " << c.factors.size()
          << "), got " << f.factor;
      throw InvalidArgument(msg.str());
    }
    if (!(f.nominal_hz > 0.0) || !std::isfinite(f.nominal_hz)) {
      msg << "nominal_hz must be finite and > 0 [Hz], got " << f.nominal_hz;
      throw InvalidArgument(msg.str());
    }
    if (f.factor == -1 && std::isinf(c.derivative_filter)) {
      msg << "an ideal derivative has no corner to free";
      throw InvalidArgument(msg.str());
    }
    for (std::size_t j = 0; j < k; ++j) {
      if (c.free[j].factor == f.factor) {
        msg << "factor " << f.factor << " is freed twice";
        throw InvalidArgument(msg.str());
      }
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
  // (a zero gain adds nothing, also where its basis function has a pole: ki / s at
  // s = 0, where 0 * inf would be NaN)
  Jet out = kp_gain * kp + kd_gain * kd;
  if (ki_gain != 0.0) out = out + ki_gain * ki;
  return out;
}

FilterTransfer::FilterTransfer(const Controller& c, Index first_parameter) {
  for (std::size_t k = 0; k < c.factors.size(); ++k) {
    const Factor& f = c.factors[k];
    Piece p;
    p.factor = f;
    for (std::size_t i = 0; i < c.free.size(); ++i) {
      if (c.free[i].factor == static_cast<Index>(k)) {
        p.parameter = first_parameter + static_cast<Index>(i);
        p.nominal_hz = c.free[i].nominal_hz;
      }
    }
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

Jet FilterTransfer::evaluate(const Piece& p, Complex s,
                             const Eigen::Ref<const VectorXd>& params, double& sigma) {
  sigma = p.parameter < 0 ? 1.0 : params(p.parameter) / p.nominal_hz;
  if (sigma == 1.0) return evaluate(p, s);
  // f(s) = f_0(s / sigma): f' = f_0' / sigma, f'' = f_0'' / sigma^2
  const Jet f0 = evaluate(p, s / sigma);
  return Jet{f0.value, f0.d1 / sigma, f0.d2 / (sigma * sigma)};
}

Jet FilterTransfer::at(Complex s, const Eigen::Ref<const VectorXd>& params) const {
  Jet F{Complex(1.0), 0.0, 0.0};
  double sigma;
  for (const Piece& p : m_pieces) F = F * evaluate(p, s, params, sigma);
  return F;
}

Jet FilterTransfer::corner_derivative(Complex s,
                                      const Eigen::Ref<const VectorXd>& params,
                                      Index factor) const {
  Jet F{Complex(1.0), 0.0, 0.0};
  double sigma;
  for (std::size_t k = 0; k < m_pieces.size(); ++k) {
    const Piece& p = m_pieces[k];
    const Jet f = evaluate(p, s, params, sigma);
    if (static_cast<Index>(k) != factor) {
      F = F * f;
      continue;
    }
    // df/df_c = (df/dsigma) / nominal_hz: -(s / sigma) f', -(f' + s f'') / sigma
    const double scale = 1.0 / (sigma * p.nominal_hz);
    const double nan = std::numeric_limits<double>::quiet_NaN();
    F = F * Jet{-scale * s * f.d1, -scale * (f.d1 + s * f.d2), Complex(nan, nan)};
  }
  return F;
}

namespace {

// The derivative part s w / (s + w) = w - w^2 / (s + w), or s (ideal).
Jet derivative_part(double w, Complex s) {
  if (std::isinf(w)) return Jet{s, 1.0, 0.0};
  const Complex q = 1.0 / (s + w);
  return Jet{w * s * q, w * w * q * q, -2.0 * w * w * q * q * q};
}

// d/dw of s w / (s + w) = s^2 / (s + w)^2, with its s-derivative 2 s w / (s + w)^3.
Jet derivative_part_corner(double w, Complex s) {
  const Complex q = 1.0 / (s + w);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  return Jet{s * s * q * q, 2.0 * s * w * q * q * q, Complex(nan, nan)};
}

}  // namespace

double derivative_filter_at(const Controller& c,
                            const Eigen::Ref<const VectorXd>& params,
                            Index first_parameter) {
  for (std::size_t i = 0; i < c.free.size(); ++i) {
    if (c.free[i].factor == -1)
      return 2.0 * kPi * params(first_parameter + static_cast<Index>(i));
  }
  return c.derivative_filter;
}

ControllerBasis controller_basis(const Controller& c, const FilterTransfer& F,
                                 Complex s, const Eigen::Ref<const VectorXd>& params,
                                 Index first_parameter, double kp, double kd, double ki,
                                 bool with_corners) {
  const Jet f = F.at(s, params);
  const double w = derivative_filter_at(c, params, first_parameter);
  const Jet derivative = derivative_part(w, s);
  const Complex r = 1.0 / s;
  const Jet integral{r, -r * r, 2.0 * r * r * r};
  ControllerBasis out{f, (f * derivative), (f * integral), {}};
  if (!with_corners || c.free.empty()) return out;
  // the PID part kp + ki / s + kd s w / (s + w)
  const Jet pid = Jet{Complex(kp), 0.0, 0.0} + ki * integral + kd * derivative;
  for (const FreeCorner& fc : c.free) {
    if (fc.factor == -1) {
      out.corners.push_back((2.0 * kPi * kd) * (f * derivative_part_corner(w, s)));
    } else {
      out.corners.push_back(F.corner_derivative(s, params, fc.factor) * pid);
    }
  }
  return out;
}

Controller at_corners(const Controller& c, const Eigen::Ref<const VectorXd>& params,
                      Index first_parameter) {
  Controller out = c;
  out.derivative_filter = derivative_filter_at(c, params, first_parameter);
  for (std::size_t i = 0; i < c.free.size(); ++i) {
    const FreeCorner& fc = c.free[i];
    if (fc.factor < 0) continue;
    const double sigma =
        params(first_parameter + static_cast<Index>(i)) / fc.nominal_hz;
    Factor& f = out.factors[static_cast<std::size_t>(fc.factor)];
    f.A *= sigma;
    f.b *= sigma;
  }
  return out;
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
    out.integrator = ni;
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
