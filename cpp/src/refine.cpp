#include "ambopt/refine.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace ambopt {
namespace {

using LComplex = std::complex<long double>;
using LVector = Eigen::Matrix<LComplex, Eigen::Dynamic, 1>;

// y += S u, accumulated in long double (real entries times complex: no complex
// multiplications in the inner loop).
void band_apply(const SymBand& S, const Eigen::Ref<const VectorXcd>& u, LVector& y) {
  const MatrixXd& B = S.data();
  const Index n = S.size(), bw = S.bandwidth();
  for (Index j = 0; j < n; ++j) {
    const LComplex uj(u(j).real(), u(j).imag());
    for (Index d = 0; d <= bw && j + d < n; ++d) {
      const long double v = B(d, j);
      if (v == 0.0L) continue;
      const Index i = j + d;
      y(i) += v * uj;
      if (d > 0) y(j) += v * LComplex(u(i).real(), u(i).imag());
    }
  }
}

double band_norm(const SymBand& S) {  // infinity norm
  const Index n = S.size(), bw = S.bandwidth();
  double best = 0.0;
  for (Index i = 0; i < n; ++i) {
    double row = 0.0;
    for (Index j = std::max<Index>(0, i - bw); j <= std::min(n - 1, i + bw); ++j) {
      row += std::abs(S(i, j));
    }
    best = std::max(best, row);
  }
  return best;
}

struct Pieces {  // everything the residual needs, at one speed and gains
  VectorXd kb, cb;
  double omega;
};

// r = P(lambda) u and w = (2 lambda M + D) u, both in long double.
void residual(const Rotor& rotor, const Pieces& pc, Complex lambda,
              const Eigen::Ref<const VectorXcd>& u, LVector& r, LVector& w) {
  const Index n = rotor.n_dof();
  const LComplex lam(lambda.real(), lambda.imag());
  const LComplex jw(0.0L, -static_cast<long double>(pc.omega));  // -j Omega
  LVector Mu = LVector::Zero(n), Cu = LVector::Zero(n), Gu = LVector::Zero(n);
  r = LVector::Zero(n);
  band_apply(rotor.mass(), u, Mu);
  band_apply(rotor.structural_damping(), u, Cu);
  band_apply(rotor.gyroscopic(), u, Gu);
  band_apply(rotor.structural_stiffness(), u, r);
  for (Index b = 0; b < rotor.n_bearings(); ++b) {
    const Index i = rotor.bearing_dof(b);
    const LComplex ui(u(i).real(), u(i).imag());
    Cu(i) += static_cast<long double>(pc.cb(b)) * ui;
    r(i) += static_cast<long double>(pc.kb(b)) * ui;
  }
  const LVector Du = Cu + jw * Gu;  // D u = (Cc + Cb - j Omega G) u
  r += lam * lam * Mu + lam * Du;
  w = (2.0L * lam) * Mu + Du;
}

Pieces pieces(const Rotor& rotor, double omega,
              const Eigen::Ref<const VectorXd>& gains) {
  return Pieces{rotor.bearing_stiffness(gains), rotor.bearing_damping(gains), omega};
}

VectorXcd to_double(const LVector& v) {
  VectorXcd out(v.size());
  for (Index i = 0; i < v.size(); ++i) {
    out(i) =
        Complex(static_cast<double>(v(i).real()), static_cast<double>(v(i).imag()));
  }
  return out;
}

}  // namespace

void derivative_products(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                         const Eigen::Ref<const VectorXcd>& u, VectorXcd& w,
                         Complex& uMu) {
  const Pieces pc = pieces(rotor, omega, gains);
  LVector r, wl;
  residual(rotor, pc, lambda, u, r, wl);
  w = to_double(wl);
  LVector Mu = LVector::Zero(rotor.n_dof());
  band_apply(rotor.mass(), u, Mu);
  uMu = (u.transpose() * to_double(Mu))(0);
}

ComplexBand pencil(const Rotor& rotor, double omega,
                   const Eigen::Ref<const VectorXd>& gains, Complex lambda) {
  const Index n = rotor.n_dof(), bw = rotor.mass().bandwidth();
  const Pieces pc = pieces(rotor, omega, gains);
  ComplexBand P(n, bw, bw);
  const Complex lam2 = lambda * lambda, jw(0.0, -omega);
  for (Index j = 0; j < n; ++j) {
    for (Index d = 0; d <= bw && j + d < n; ++d) {
      const Index i = j + d;
      const Complex v =
          lam2 * rotor.mass()(i, j) +
          lambda * (rotor.structural_damping()(i, j) + jw * rotor.gyroscopic()(i, j)) +
          rotor.structural_stiffness()(i, j);
      P(i, j) = v;
      P(j, i) = v;
    }
  }
  for (Index b = 0; b < rotor.n_bearings(); ++b) {
    const Index i = rotor.bearing_dof(b);
    P(i, i) += lambda * pc.cb(b) + pc.kb(b);
  }
  return P;
}

bool null_vector(const Rotor& rotor, double omega,
                 const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                 VectorXcd& u) {
  const Index n = rotor.n_dof();
  VectorXcd e = VectorXcd::Zero(n);
  e(n - 1) = 1.0;
  const BorderedBandLU lu(pencil(rotor, omega, gains, lambda), e, e, 0.0);
  if (!lu.ok()) return false;
  VectorXcd x = VectorXcd::Zero(n + 1);
  x(n) = 1.0;
  lu.solve(x);
  if (!x.allFinite()) return false;
  u = x.head(n);
  return true;
}

double relative_residual(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                         const Eigen::Ref<const VectorXcd>& u) {
  const Pieces pc = pieces(rotor, omega, gains);
  LVector r, w;
  residual(rotor, pc, lambda, u, r, w);
  const double a = std::abs(lambda);
  const double normD = band_norm(rotor.structural_damping()) +
                       std::abs(omega) * band_norm(rotor.gyroscopic()) +
                       (pc.cb.size() ? pc.cb.cwiseAbs().maxCoeff() : 0.0);
  const double normK = band_norm(rotor.structural_stiffness()) +
                       (pc.kb.size() ? pc.kb.cwiseAbs().maxCoeff() : 0.0);
  const double denom =
      (a * a * band_norm(rotor.mass()) + a * normD + normK) * u.cwiseAbs().maxCoeff();
  return to_double(r).cwiseAbs().maxCoeff() / denom;
}

RefineStatus refine_mode(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                         VectorXcd& u, int max_iter) {
  const Index n = rotor.n_dof();
  require_shape("u", u.rows(), u.cols(), n, 1);
  const Pieces pc = pieces(rotor, omega, gains);
  Complex lam = lambda;
  VectorXcd x = u;
  RefineStatus status;
  constexpr double eps = std::numeric_limits<double>::epsilon();
  LVector r, w;
  double last_step = std::numeric_limits<double>::infinity();
  // Steps of tiny eigenvalues are measured against a floor of the problem's own
  // frequency scale sqrt(||K|| / ||M||): their absolute accuracy is what counts.
  const double lambda_floor =
      1e-7 * std::sqrt((band_norm(rotor.structural_stiffness()) +
                        (pc.kb.size() ? pc.kb.cwiseAbs().maxCoeff() : 0.0)) /
                       band_norm(rotor.mass()));
  for (int it = 1; it <= max_iter; ++it) {
    residual(rotor, pc, lam, x, r, w);
    // F = [P u; u^T (2 lambda M + D) u - 1]
    VectorXcd F(n + 1);
    F.head(n) = to_double(r);
    LComplex ql(0.0L, 0.0L);
    for (Index i = 0; i < n; ++i) ql += LComplex(x(i).real(), x(i).imag()) * w(i);
    F(n) =
        Complex(static_cast<double>(ql.real() - 1.0L), static_cast<double>(ql.imag()));
    // Jacobian: [P, (2 lambda M + D) u; 2 u^T (2 lambda M + D), 2 u^T M u]
    const VectorXcd b = to_double(w);
    LVector Mu = LVector::Zero(n);
    band_apply(rotor.mass(), x, Mu);
    const Complex d = 2.0 * (x.transpose() * to_double(Mu))(0);
    try {
      solve_bordered(pencil(rotor, omega, gains, lam), b, 2.0 * b, d, F);
    } catch (const NumericalError&) {
      return status;
    }
    x -= F.head(n);
    lam -= F(n);
    status.iterations = it;
    const double step_lambda = std::abs(F(n)) / std::max(std::abs(lam), lambda_floor);
    const double step_u = F.head(n).cwiseAbs().maxCoeff() / x.cwiseAbs().maxCoeff();
    if (step_lambda <= 8 * eps && step_u <= 1e-12) {
      status.converged = true;
      break;
    }
    // Ill-conditioned pairs stagnate above round-off: the eigenvector is stored in
    // double, so ||K|| eps |u| bounds the residual (rigid modes near the stability
    // edge; fine meshes, where ||K|| ~ EI / l_e^3 reaches 1e15). Once a step no
    // longer shrinks and is already small, the pair is as good as it gets.
    if (it > 1 && step_lambda <= 1e-7 && step_u <= 1e-4 &&
        step_lambda > 0.25 * last_step) {
      status.converged = true;
      break;
    }
    last_step = step_lambda;
  }
  if (!status.converged) return status;
  status.residual = relative_residual(rotor, omega, gains, lam, x);
  lambda = lam;
  u = x;
  return status;
}

}  // namespace ambopt
