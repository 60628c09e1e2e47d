#include "ambopt/slow_modes.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>

#include "ambopt/bordered.hpp"
#include "ambopt/controller.hpp"
#include "ambopt/refine.hpp"

namespace ambopt {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();
using Matrix2c = Eigen::Matrix2cd;

// y = B x for a band matrix before factoring (pencil()).
MatrixXcd band_times(const ComplexBand& B, const MatrixXcd& x) {
  const Index n = B.size();
  MatrixXcd y = MatrixXcd::Zero(n, x.cols());
  for (Index j = 0; j < n; ++j) {
    const Index lo = std::max<Index>(0, j - B.ku()), hi = std::min(n - 1, j + B.kl());
    for (Index i = lo; i <= hi; ++i) y.row(i) += B(i, j) * x.row(j);
  }
  for (const RankOne& t : B.terms()) {  // + x (y^T x)
    const Eigen::RowVectorXcd yx = t.y[0] * x.row(t.yi[0]) + t.y[1] * x.row(t.yi[1]);
    for (int e = 0; e < 2; ++e) y.row(t.xi[e]) += t.x[e] * yx;
  }
  return y;
}

// The rigid motions, translation and tilt about the shaft's middle, the tilt
// scaled by the shaft's length so that both columns are O(1).
MatrixXcd rigid_motions(const Rotor& rotor) {
  const auto& elements = rotor.spec().elements;
  const Index nn = rotor.n_nodes();
  VectorXd x = VectorXd::Zero(nn);
  for (Index e = 0; e + 1 < nn; ++e)
    x(e + 1) = x(e) + elements[static_cast<std::size_t>(e)].length;
  const double length = x(nn - 1) > 0.0 ? x(nn - 1) : 1.0;
  const double mid = 0.5 * x(nn - 1);
  MatrixXcd V = MatrixXcd::Zero(2 * nn, 2);
  for (Index i = 0; i < nn; ++i) {
    V(2 * i, 0) = 1.0;
    V(2 * i, 1) = (x(i) - mid) / length;
    V(2 * i + 1, 1) = 1.0 / length;  // phi = dp/dx
  }
  return V;
}

// S(lambda) of the header and X = T_c^-1 [E V]_R (n x 2, zero at node 0), so that
// u = (V - X) a.
struct Reduced {
  Matrix2c S;
  MatrixXcd X;
};

Reduced reduce(const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& g,
               const MatrixXcd& V, Complex lam) {
  const Index n = rotor.n_dof();
  const MatrixXcd EV = band_times(pencil(rotor, omega, g, lam, false, false), V);
  const MatrixXcd EtV =
      rotor.symmetric() ? EV : band_times(pencil(rotor, omega, g, lam, true, false), V);
  // T clamped at node 0: its rows and columns 0, 1 replaced by the identity's.
  ComplexBand T = pencil(rotor, omega, g, lam);
  for (Index i = 0; i < 2; ++i) {
    for (Index j = 0; j <= std::min(n - 1, i + T.ku()); ++j) T(i, j) = 0.0;
    for (Index j = 0; j <= std::min(n - 1, i + T.kl()); ++j) T(j, i) = 0.0;
    T(i, i) = 1.0;
  }
  for (RankOne& t : T.terms()) {  // (their entries in those rows and columns too)
    for (int e = 0; e < 2; ++e) {
      if (t.xi[e] < 2) t.x[e] = 0.0;
      if (t.yi[e] < 2) t.y[e] = 0.0;
    }
  }
  MatrixXcd rhs = MatrixXcd::Zero(n + 1, 2);
  rhs.topRows(n) = EV;
  rhs.topRows(2).setZero();
  const VectorXcd none = VectorXcd::Zero(n);
  BorderedSolver(std::move(T), none, none, 1.0).solve(rhs);
  Reduced r;
  r.X = rhs.topRows(n);
  r.S = V.transpose() * EV - EtV.transpose() * r.X;
  return r;
}

// |cos| of the angle between two directions.
double alignment(const Eigen::Vector2cd& x, const Eigen::Vector2cd& y) {
  return std::abs(Complex(x.dot(y))) / (x.norm() * y.norm());
}

// The eigenvalue mu of smallest modulus of (A + mu B) a = 0 and its a; with
// `avoid`, the one whose a is least aligned with it (the other of two nearly equal
// roots: translation and tilt on identical bearings, both at -k/c).
bool nearest_root(const Matrix2c& A, const Matrix2c& B, Complex& mu,
                  Eigen::Vector2cd& a, const Eigen::Vector2cd* avoid = nullptr) {
  const Eigen::FullPivLU<Matrix2c> lu(B);
  if (!lu.isInvertible()) return false;
  const Eigen::ComplexEigenSolver<Matrix2c> es(-lu.solve(A));
  if (es.info() != Eigen::Success) return false;
  const VectorXcd& ev = es.eigenvalues();
  Index k = std::abs(ev(0)) <= std::abs(ev(1)) ? 0 : 1;
  if (avoid) {
    k = alignment(es.eigenvectors().col(0), *avoid) <=
                alignment(es.eigenvectors().col(1), *avoid)
            ? 0
            : 1;
  }
  mu = ev(k);
  a = es.eigenvectors().col(k);
  return std::isfinite(std::abs(mu));
}

// The static terms of S(0) (k_y, kappa C(0) per bearing, k + k_yz per support) as
// (actuator DOF, sensor DOF, size): S(0) is their sum on V, and its round-off eps
// times the sum of their sizes.
struct StaticTerm {
  Index a, s;
  double size;
};
std::vector<StaticTerm> static_terms(const Rotor& rotor,
                                     const Eigen::Ref<const VectorXd>& g) {
  const auto& spec = rotor.spec();
  const Index nb = rotor.n_bearings();
  std::vector<Jet> z;
  rotor.controller_terms(g, 0.0, z);
  std::vector<StaticTerm> out;
  for (Index b = 0; b < nb; ++b) {
    const Bearing& br = spec.bearings[static_cast<std::size_t>(b)];
    out.push_back(
        {rotor.bearing_dof(b), rotor.bearing_dof(b), std::abs(br.position_stiffness)});
    const double fed = rotor.rational() ? std::abs(z[static_cast<std::size_t>(b)].value)
                                        : std::abs(br.kappa * g(b));
    out.push_back({rotor.bearing_dof(b), rotor.sensor_dof(b), fed});
  }
  for (const Support& sp : spec.supports)
    out.push_back({2 * sp.node, 2 * sp.node,
                   std::abs(sp.stiffness) + std::abs(sp.cross_stiffness)});
  return out;
}

// 64 eps times the static terms' sizes on V: a bound of the round-off of S(0) a
// for |a| = 1 (max norm) in every direction.
double static_noise(const std::vector<StaticTerm>& terms, const MatrixXcd& V) {
  double total = 0.0;
  for (const StaticTerm& t : terms)
    total +=
        t.size * V.row(t.a).cwiseAbs().maxCoeff() * V.row(t.s).cwiseAbs().maxCoeff();
  return 64.0 * kEps * total;
}

double norm2x2(const Matrix2c& A) { return A.cwiseAbs().maxCoeff(); }

}  // namespace

double slow_mode_radius(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains) {
  const NodeTerms t = rotor.node_terms(gains);
  const double k = rotor.norms().K + (t.k.size() ? t.k.cwiseAbs().maxCoeff() : 0.0);
  return 1e-7 * std::sqrt(k / rotor.norms().M);
}

std::vector<SlowMode> slow_modes(const Rotor& rotor, double omega,
                                 const Eigen::Ref<const VectorXd>& gains,
                                 double radius) {
  std::vector<SlowMode> out;
  if (!(radius > 0.0) || rotor.n_nodes() < 2) return out;
  if (rotor.controlled()) {  // a pole of C near 0: the expansion about 0 fails
    const Index nb = rotor.n_bearings();
    for (Index b = 0; b < nb; ++b) {
      if (gains(2 * nb + b) != 0.0) return out;
      const Realization r = rotor.controller_realization(b, gains);
      if (r.A.rows() == 0) continue;
      const VectorXcd poles = r.A.eigenvalues();
      if (poles.cwiseAbs().minCoeff() <= 10.0 * radius) return out;
    }
  }
  const MatrixXcd V = rigid_motions(rotor);
  const auto S = [&](Complex lam) { return reduce(rotor, omega, gains, V, lam).S; };
  // S(mu) ~ S0 + mu S1 + mu^2 S2 about 0 (h well inside S's analytic disk, which
  // callers keep beyond 10 radius, and large enough that the differences keep
  // their digits: the error of S2 is ~ eps ||S1|| / h)
  const double h = 0.01 * radius;
  const Matrix2c S0 = S(0.0), Sp = S(h), Sm = S(-h);
  const Matrix2c S1 = (Sp - Sm) / (2.0 * h);
  const Matrix2c S2 = (Sp + Sm - 2.0 * S0) / (2.0 * h * h);
  const std::vector<StaticTerm> terms = static_terms(rotor, gains);
  const double noise = static_noise(terms, V);
  // roots of the quadratic model: a 4 x 4 companion matrix (S2 ~ V^T M V, the rigid
  // mass, is invertible), else of the linear one
  std::vector<Complex> starts;
  std::vector<Eigen::Vector2cd> directions;
  const Eigen::FullPivLU<Matrix2c> lu2(S2);
  if (lu2.isInvertible() && lu2.rcond() > 1e-12) {
    MatrixXcd A = MatrixXcd::Zero(4, 4);
    A.topRightCorner(2, 2).setIdentity();
    A.bottomLeftCorner(2, 2) = -lu2.solve(S0);
    A.bottomRightCorner(2, 2) = -lu2.solve(S1);
    const Eigen::ComplexEigenSolver<MatrixXcd> es(A, true);
    if (es.info() != Eigen::Success) return out;
    for (Index k = 0; k < 4; ++k) {
      starts.push_back(es.eigenvalues()(k));
      directions.push_back(es.eigenvectors().col(k).head(2));
    }
  } else {
    const Eigen::FullPivLU<Matrix2c> lu1(S1);
    if (!lu1.isInvertible()) return out;
    const Eigen::ComplexEigenSolver<Matrix2c> es(-lu1.solve(S0), true);
    if (es.info() != Eigen::Success) return out;
    for (Index k = 0; k < 2; ++k) {
      starts.push_back(es.eigenvalues()(k));
      directions.push_back(es.eigenvectors().col(k));
    }
  }
  // A root (lambda, a) is a rigid-body zero if S(0) a is round-off (S(0) is
  // singular in direction a to working precision: its static terms cancel) and
  // lambda no more than that round-off moves a root at 0: |lambda| |S1 a| +
  // |lambda|^2 |S2 a| within a few times it. (A damped rigid mode at -c/m in a
  // direction where S(0) cancels is a genuine root, not a zero.)
  const auto is_zero = [&](Complex lam, const Eigen::Vector2cd& a) {
    // (the bound of all directions: in a direction that does not move a bearing
    // the static terms' share vanishes, and the round-off of the rest remains)
    const double round_off = noise * a.cwiseAbs().maxCoeff();
    const double l = std::abs(lam);
    const double moved =
        l * (S1 * a).cwiseAbs().maxCoeff() + l * l * (S2 * a).cwiseAbs().maxCoeff();
    return ((S0 * a).cwiseAbs().maxCoeff() <= round_off && moved <= 4.0 * round_off) ||
           l <= 1e-3 * kEps * radius;
  };
  // Newton for the nonlinear eigenproblem: lambda += the root of
  // S(lambda) + mu S'(lambda) nearest 0 (or, with `avoid`, in the other direction)
  const auto newton = [&](Complex lam, Eigen::Vector2cd& a,
                          const Eigen::Vector2cd* avoid, bool& converged) {
    converged = false;
    for (int it = 0; it < 30 && !converged; ++it) {
      const double step = std::max(1e-4 * std::abs(lam), 1e-3 * h);
      const Matrix2c d = (S(lam + step) - S(lam - step)) / (2.0 * step);
      Complex mu;
      if (!nearest_root(S(lam), d, mu, a, avoid)) break;
      lam += mu;
      // S carries the round-off `noise` of its static terms: lambda is resolved
      // to about noise / ||S'|| (the stopping rule allows 4 times that)
      converged =
          std::abs(mu) <= 1e-12 * std::abs(lam) + 4.0 * noise / norm2x2(d) || mu == 0.0;
      if (is_zero(lam, a)) break;
    }
    return lam;
  };
  std::vector<Eigen::Vector2cd> out_dirs;
  std::vector<SlowMode> zeros;
  std::vector<Eigen::Vector2cd> zero_dirs;
  for (std::size_t i = 0; i < starts.size(); ++i) {
    const Complex start = starts[i];
    if (!(std::abs(start) <= radius)) continue;
    SlowMode m;
    if (is_zero(start, directions[i])) {
      m.value = 0.0;
      m.exact_zero = true;
      zeros.push_back(m);
      zero_dirs.push_back(directions[i]);
      continue;
    }
    Eigen::Vector2cd a = directions[i];
    bool converged = false;
    Complex lam = newton(start, a, nullptr, converged);
    // the same root as one found before (value and direction): then the other
    // of a nearly double pair, if there is one
    for (std::size_t o = 0; o < out.size() && converged && !is_zero(lam, a); ++o) {
      if (std::abs(out[o].value - lam) <= 1e-6 * std::abs(lam) &&
          alignment(out_dirs[o], a) > 0.99) {
        a = directions[i];
        lam = newton(start, a, &out_dirs[o], converged);
        break;
      }
    }
    if (is_zero(lam, a)) {
      m.value = 0.0;
      m.exact_zero = true;
      zeros.push_back(m);
      zero_dirs.push_back(a);
      continue;
    }
    if (!converged || !(std::abs(lam) <= radius)) continue;
    bool seen = false;
    for (std::size_t o = 0; o < out.size(); ++o)
      seen = seen || (std::abs(out[o].value - lam) <= 1e-6 * std::abs(lam) &&
                      alignment(out_dirs[o], a) > 0.99);
    if (seen) continue;
    const Reduced r = reduce(rotor, omega, gains, V, lam);
    m.value = lam;
    m.vector = (V - r.X) * a;
    out.push_back(m);
    out_dirs.push_back(a);
  }
  // the exact zeros: the rigid motions S(0) does not resolve
  if (!zeros.empty()) {
    const Reduced r0 = reduce(rotor, omega, gains, V, 0.0);
    for (std::size_t i = 0; i < zeros.size(); ++i)
      zeros[i].vector = (V - r0.X) * zero_dirs[i];
    // Two zeros (translation and tilt both free, both damped) are one semi-simple
    // double eigenvalue: make their vectors bi-orthogonal, u_1^T T'(0) u_2 = 0
    // (eq. 2-13's product), as two modes of a double eigenvalue must be.
    if (zeros.size() == 2 && rotor.symmetric()) {
      VectorXcd w;
      Complex half;
      derivative_products(rotor, omega, gains, 0.0, zeros[0].vector, w, half);
      const Complex q11 = zeros[0].vector.transpose() * w;
      const Complex q12 = zeros[1].vector.transpose() * w;
      if (std::abs(q11) > 0.0) zeros[1].vector -= (q12 / q11) * zeros[0].vector;
    }
  }
  std::sort(out.begin(), out.end(), [](const SlowMode& x, const SlowMode& y) {
    return std::abs(x.value) < std::abs(y.value);
  });
  out.insert(out.begin(), zeros.begin(), zeros.end());
  return out;
}

Index nearest_slow_mode(const std::vector<SlowMode>& found, Complex lambda,
                        const Eigen::Ref<const VectorXcd>& u, double tie,
                        const std::vector<bool>* taken) {
  const double un = u.norm();
  Index best = -1;
  double best_d = 0.0, best_a = 0.0;
  for (std::size_t i = 0; i < found.size(); ++i) {
    if (taken && (*taken)[i]) continue;
    const double d = std::abs(found[i].value - lambda);
    const double a =
        std::abs(Complex(found[i].vector.dot(u))) / (found[i].vector.norm() * un);
    if (best < 0 || d < best_d - tie || (d <= best_d + tie && a > best_a)) {
      best = static_cast<Index>(i);
      best_d = d;
      best_a = a;
    }
  }
  return best;
}

}  // namespace ambopt
