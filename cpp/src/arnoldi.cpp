#include "ambopt/arnoldi.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <vector>

#include "ambopt/bordered.hpp"
#include "ambopt/modal.hpp"
#include "ambopt/refine.hpp"

namespace ambopt {
namespace {

// y = S x for a symmetric band S (lower band storage) and complex x.
void band_multiply(const SymBand& S, const Eigen::Ref<const VectorXcd>& x,
                   Eigen::Ref<VectorXcd> y) {
  const MatrixXd& B = S.data();
  const Index n = S.size(), bw = S.bandwidth();
  y.setZero();
  for (Index j = 0; j < n; ++j) {
    for (Index d = 0; d <= bw && j + d < n; ++d) {
      const double v = B(d, j);
      y(j + d) += v * x(j);
      if (d > 0) y(j) += v * x(j + d);
    }
  }
}

// The shift-invert operator w = (A - sigma I)^-1 z (header):
// w1 = -P(sigma)^-1 (M z2 + (D + sigma M) z1), w2 = z1 + sigma w1.
class ShiftInvert {
 public:
  ShiftInvert(const Rotor& rotor, double omega, const VectorXd& gains, double sigma)
      : m_rotor(rotor),
        m_omega(omega),
        m_sigma(sigma),
        m_terms(rotor.node_terms(gains)),
        m_lu(pencil(rotor, omega, gains, sigma), VectorXcd::Zero(rotor.n_dof()),
             VectorXcd::Zero(rotor.n_dof()), 1.0),
        m_rhs(rotor.n_dof() + 1, 1),
        m_t(rotor.n_dof()) {}

  bool ok() const { return m_lu.ok(); }
  double sigma() const { return m_sigma; }

  void apply(const Eigen::Ref<const VectorXcd>& z, Eigen::Ref<VectorXcd> w) {
    const Index n = m_rotor.n_dof();
    const auto z1 = z.head(n), z2 = z.tail(n);
    auto r = m_rhs.col(0).head(n);
    if (m_sigma != 0.0) {
      band_multiply(m_rotor.mass(), z2 + m_sigma * z1, r);  // M (z2 + sigma z1)
    } else {
      band_multiply(m_rotor.mass(), z2, r);  // M z2
    }
    band_multiply(m_rotor.structural_damping(), z1, m_t);
    r += m_t;  // + Cc z1
    band_multiply(m_rotor.gyroscopic(), z1, m_t);
    r += Complex(0.0, -m_omega) * m_t;  // - j Omega G z1
    for (std::size_t b = 0; b < m_terms.dof.size(); ++b) {
      const Index i = m_terms.dof[b];
      r(i) += m_terms.c(b) * z1(i);  // + Cb z1 (bearings and supports)
    }
    m_rhs(n, 0) = 0.0;
    m_lu.solve(m_rhs);  // [P(sigma) 0; 0 1] [x; 0] = [r; 0]
    w.head(n) = -m_rhs.col(0).head(n);
    w.tail(n) = z1 + m_sigma * w.head(n);
  }

 private:
  const Rotor& m_rotor;
  double m_omega, m_sigma;
  NodeTerms m_terms;
  BorderedBandLU m_lu;  // P(sigma) with a trivial border: its band LU
  MatrixXcd m_rhs;
  VectorXcd m_t;
};

struct Ritz {
  Complex lambda;
  VectorXcd z;
  bool converged;
};

// m steps of Arnoldi with full (twice repeated) Gram-Schmidt; the Ritz pairs.
std::vector<Ritz> arnoldi(ShiftInvert& op, Index N, Index m) {
  MatrixXcd V = MatrixXcd::Zero(N, m + 1);
  MatrixXcd H = MatrixXcd::Zero(m + 1, m);
  // A fixed start vector (results do not depend on a random seed).
  for (Index i = 0; i < N; ++i)
    V(i, 0) = Complex(1.0 + 0.3 * std::sin(1.7 * i), 0.1 * std::cos(0.9 * i));
  V.col(0).normalize();
  VectorXcd w(N);
  Index steps = m;
  for (Index j = 0; j < m; ++j) {
    op.apply(V.col(j), w);
    const double size = w.norm();
    for (int pass = 0; pass < 2; ++pass) {
      const VectorXcd h = V.leftCols(j + 1).adjoint() * w;
      w -= V.leftCols(j + 1) * h;
      H.col(j).head(j + 1) += h;
    }
    const double beta = w.norm();
    H(j + 1, j) = beta;
    if (!(beta > 1e-14 * size)) {  // an invariant subspace: the Ritz pairs are exact
      steps = j + 1;
      break;
    }
    V.col(j + 1) = w / beta;
  }
  const MatrixXcd Hm = H.topLeftCorner(steps, steps);
  Eigen::ComplexEigenSolver<MatrixXcd> es(Hm, true);
  std::vector<Ritz> out;
  if (es.info() != Eigen::Success) return out;
  const double tail = std::abs(H(steps, steps - 1));
  for (Index i = 0; i < steps; ++i) {
    const Complex theta = es.eigenvalues()(i);
    if (!(std::abs(theta) > 0.0)) continue;
    VectorXcd y = es.eigenvectors().col(i);
    y.normalize();
    // ||op z - theta z|| = |h_{m+1,m}| |y_m| for the Ritz vector z = V y
    const double residual = tail * std::abs(y(steps - 1));
    out.push_back({op.sigma() + 1.0 / theta, V.leftCols(steps) * y,
                   steps < m || residual <= 1e-8 * std::abs(theta)});
  }
  std::sort(out.begin(), out.end(), [](const Ritz& a, const Ritz& b) {
    return std::abs(a.lambda) < std::abs(b.lambda);
  });
  return out;
}

}  // namespace

LowModes lowest_modes_arnoldi(const Rotor& rotor, double omega,
                              const Eigen::Ref<const VectorXd>& gains, Index n_modes,
                              double shift) {
  const Index n = rotor.n_dof(), N = 2 * n;
  LowModes out;
  if (n_modes < 0 || n_modes > N) throw InvalidArgument("n_modes out of range");
  if (n_modes == 0) {
    out.ok = true;
    return out;
  }
  ShiftInvert op(rotor, omega, gains, shift);
  if (!op.ok()) return out;  // P(shift) singular (K: a free rotor; the caller shifts)
  for (Index m = std::min(N, std::max<Index>(2 * n_modes + 8, 24));;
       m = std::min(N, 2 * m)) {
    const std::vector<Ritz> ritz = arnoldi(op, N, m);
    // The converged Ritz values from |lambda| = 0 up to the first unconverged one.
    Index prefix = 0;
    while (prefix < static_cast<Index>(ritz.size()) && ritz[prefix].converged) ++prefix;
    const bool complete = prefix == static_cast<Index>(ritz.size()) &&
                          static_cast<Index>(ritz.size()) == N;
    // The n_modes of smallest |lambda|, with two more converged beyond them (or
    // the whole spectrum) as a margin.
    if (prefix >= n_modes + 2 || (complete && prefix >= n_modes)) {
      out.values.resize(n_modes);
      out.vectors.resize(n, n_modes);
      for (Index r = 0; r < n_modes; ++r) {
        const Ritz& p = ritz[r];
        out.values(r) = p.lambda;
        // u from the better conditioned half of z = [u; lambda u]
        out.vectors.col(r) = std::abs(p.lambda) <= 1.0
                                 ? VectorXcd(p.z.head(n))
                                 : VectorXcd(p.z.tail(n) / p.lambda);
      }
      out.ok = true;
      return out;
    }
    if (m == N) return out;
  }
}

}  // namespace ambopt
