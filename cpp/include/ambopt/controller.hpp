// Bearing controllers as they are built (issue 14): the paper's PD law with an
// integrator, a filtered derivative and a chain of filters.
//
// Bearing b measures the displacement p_b of its own node (collocated sensor) and
// its controller gives v_b = C_b(s) p_b; the bearing force on the rotor is
// -(k_y p_b + kappa v_b), kappa = k_i k_s k_c (eq. 2-21). The controller is
//   C(s) = F(s) (kp + ki / s + kd s w_d / (s + w_d)),
// w_d the derivative filter's corner [rad/s] (infinite: the ideal kd s), and
//   F(s) = c^T (s I - A)^-1 b + d
// the power amplifier, low-pass and notch filters, a Pade delay and any general
// entry in series: a product of factors, each a small real state-space system
// (built by the model layer, ambopt.controllers). In the paper's limit (F = 1, w_d
// infinite, ki = 0), C(s) = kp + kd s: the bearing adds k_y + kappa kp to K and kappa
// kd to D.
//
// Because C_b acts on the complex coordinate p = y + j z as it acts on each real
// axis (real coefficients), a controlled rotor stays one complex model: its
// eigenproblem is the rational one
//   T(lambda) u = (lambda^2 M + lambda D + K + sum_b kappa_b C_b(lambda) e_b e_b^T) u =
//   0
// (D, K with k_y only), complex symmetric like the PD one. The controller states
// are eliminated; they are x_b = (lambda I - A_b)^-1 [..] p_b of the mode, and the
// closed loop has 2 n + sum_b n_x,b eigenvalues. Newton, the bordered sensitivity
// system and the modal model carry over with lambda^2 M + lambda D + K replaced by
// T(lambda), 2 lambda M + D by T'(lambda) and 2 M by T''(lambda).
#pragma once

#include <limits>
#include <vector>

#include "ambopt/types.hpp"

namespace ambopt {

// A SISO factor c^T (s I - A)^-1 b + d (an empty A: the constant d).
struct Factor {
  MatrixXd A;
  VectorXd b, c;
  double d = 1.0;
};

// A corner frequency that is a parameter (issue 14: filter corners freed for the
// gradient and the optimizer). `factor` -1 is the derivative filter (w_d = 2 pi f);
// else factors[factor] is frequency-scaled: at the corner f [Hz] it is
//   f_f(s) = f_0(s f_0 / f),  f_0 the factor as given, at its corner nominal_hz,
// i.e. A = sigma A_0, b = sigma b_0 with sigma = f / nominal_hz (the amplifier, the
// low-pass filters and the notches of ambopt.controllers are of this form; a notch
// keeps its relative width and depth). Then, with f' = df/ds,
//   df/dsigma = -(s / sigma) f'(s),  d(f')/dsigma = -(f'(s) + s f''(s)) / sigma.
struct FreeCorner {
  Index factor = -1;
  double nominal_hz = 0.0;
};

struct Controller {
  // Corner of the derivative filter w_d [rad/s]; infinite for an ideal derivative.
  double derivative_filter = std::numeric_limits<double>::infinity();
  // F(s) = product of the factors (none: F = 1).
  std::vector<Factor> factors;
  // The node whose displacement the controller measures; -1: the bearing's own.
  Index sensor_node = -1;
  // The corners that are parameters, in the order of the gain vector's entries
  // (Rotor::n_gains: after the ki's, bearing by bearing).
  std::vector<FreeCorner> free;

  // F as one realization: the factors in series, the first one first.
  Factor series() const;
};

// Throws InvalidArgument naming `where` (e.g. "bearing 1 controller") for shapes
// that do not match or values that are not finite / not positive.
void validate(const Controller& c, const char* where);

// A function of s with its first two derivatives.
struct Jet {
  Complex value{0.0}, d1{0.0}, d2{0.0};
};
// Sums, products and quotients of jets (Leibniz rule), e.g. a pedestal's
// Z = B P / (B + P) (assembly.hpp Pedestal).
inline Jet operator+(const Jet& a, const Jet& b) {
  return {a.value + b.value, a.d1 + b.d1, a.d2 + b.d2};
}
inline Jet operator*(const Jet& a, const Jet& b) {
  return {a.value * b.value, a.d1 * b.value + a.value * b.d1,
          a.d2 * b.value + 2.0 * a.d1 * b.d1 + a.value * b.d2};
}
inline Jet operator*(Complex c, const Jet& a) {
  return {c * a.value, c * a.d1, c * a.d2};
}
inline Jet operator/(const Jet& a, const Jet& b) {
  const Complex q = a.value / b.value;
  const Complex q1 = (a.d1 - q * b.d1) / b.value;
  return {q, q1, (a.d2 - 2.0 * q1 * b.d1 - q * b.d2) / b.value};
}

// F(s) and its derivatives, prepared once for evaluation at many s: the product
// of its factors, each as partial fractions d + sum_i r_i / (s - p_i) (O(n) per s)
// when its A has a well-conditioned eigenvector basis (cond <= 1e4, so the sums
// keep ~12 digits), else by an LU of (s I - A) at each s (a defective factor).
// A factor with a free corner (FreeCorner) is evaluated at its corner's value,
// params(first_parameter + i) [Hz] for the controller's i-th free corner.
class FilterTransfer {
 public:
  FilterTransfer() = default;
  FilterTransfer(const Controller& c, Index first_parameter);
  Jet at(Complex s, const Eigen::Ref<const VectorXd>& params) const;
  // dF/d(corner) [per Hz] of the piece with free corner `factor` (its value and
  // s-derivative; d2 is not computed: NaN).
  Jet corner_derivative(Complex s, const Eigen::Ref<const VectorXd>& params,
                        Index factor) const;

 private:
  struct Piece {
    bool modal = true;
    VectorXcd poles, residues;
    Factor factor;
    Index parameter = -1;  // the params entry of its corner; -1: fixed
    double nominal_hz = 0.0;
  };
  static Jet evaluate(const Piece& p, Complex s);
  // The piece at the params: f_0(s / sigma) and its s-derivatives; sigma out.
  static Jet evaluate(const Piece& p, Complex s,
                      const Eigen::Ref<const VectorXd>& params, double& sigma);
  std::vector<Piece> m_pieces;
};

// dC/dkp = F, dC/dkd = F s w_d / (s + w_d) (F s if ideal), dC/dki = F / s: the
// transfer function is linear in the gains, C = kp phi_kp + kd phi_kd + ki phi_ki.
// `corners`: dC/d(corner) [per Hz] of the bearing's free corners, in the order of
// Controller::free (value and s-derivative; d2 NaN), filled by
// Rotor::controller_basis on request:
//   derivative filter:  kd F s^2 / (s + w_d)^2 dw_d/df,  dw_d/df = 2 pi;
//   factor k:           (dF/df_k) (kp + ki / s + kd s w_d / (s + w_d)).
struct ControllerBasis {
  Jet kp, kd, ki;
  std::vector<Jet> corners;
  Jet combine(double kp_gain, double kd_gain, double ki_gain) const;
};
// The basis of controller c (F its FilterTransfer) at s and params (the gain vector:
// [kp.., kd.., ki.., free corners]); `first_parameter`: the params entry of c's first
// free corner; kp, kd, ki: c's gains (for `corners`).
ControllerBasis controller_basis(const Controller& c, const FilterTransfer& F,
                                 Complex s, const Eigen::Ref<const VectorXd>& params,
                                 Index first_parameter, double kp, double kd, double ki,
                                 bool with_corners);
// w_d [rad/s] of c at the params (its free derivative filter's, else its own).
double derivative_filter_at(const Controller& c,
                            const Eigen::Ref<const VectorXd>& params,
                            Index first_parameter);

// A real realization of C(s) with the gains: x' = A x + b y,
// v = c^T x + d0 y + d1 y' (d1 = kd F(inf) only for an ideal derivative). States:
// F's, then the integrator (of F's output), then the derivative filter; minimal for
// these gains as far as the structure goes: the integrator only if ki != 0, the
// derivative filter only if kd != 0, F's states only if a gain is nonzero (else
// C = 0 and no state at all), so that the dense closed loop has exactly the
// eigenvalues of T(lambda).
struct Realization {
  MatrixXd A;
  VectorXd b, c;
  double d0 = 0.0, d1 = 0.0;
  // The integrator's state (-1: none). No other state reads it (its column of A is
  // zero) and its pole is at 0.
  Index integrator = -1;
};
Realization realize(const Controller& c, double kp, double kd, double ki);

// The controller with its free corners at the params [Hz] (first_parameter: the
// params entry of its first free corner): factors scaled, w_d set.
Controller at_corners(const Controller& c, const Eigen::Ref<const VectorXd>& params,
                      Index first_parameter);

}  // namespace ambopt
