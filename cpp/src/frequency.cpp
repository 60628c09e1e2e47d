#include "ambopt/frequency.hpp"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <sstream>

#include "ambopt/arnoldi.hpp"
#include "ambopt/bordered.hpp"
#include "ambopt/modal.hpp"
#include "ambopt/parallel.hpp"

namespace ambopt {
namespace {

// Grid maxima below this fraction of the best refined peak are not refined.
constexpr double kCandidateRatio = 0.8;

// P(s) = s^2 M + s D + K of one speed and gains in band form, factored at any s
// by a band LU with partial pivoting (LAPACK's gbtf2 layout: A(i, j) is
// m_lu(kv + i - j, j), kv = kl + ku, with kl rows for the fill), all in storage
// allocated once: the many frequencies of a scan cost no allocation.
class ShiftedBand {
 public:
  ShiftedBand(const Rotor& rotor, double omega, const VectorXd& gains)
      : m_rotor(rotor),
        m_gains(gains),
        m_n(rotor.n_dof()),
        m_bw(rotor.mass().bandwidth()),
        m_M(2 * m_bw + 1, m_n),
        m_D(2 * m_bw + 1, m_n),
        m_K(2 * m_bw + 1, m_n),
        m_lu(3 * m_bw + 1, m_n),
        m_pivot(m_n) {
    m_M.setZero();
    m_D.setZero();
    m_K.setZero();
    const Complex jw(0.0, -omega);  // D = Cc - j Omega G (eq. 2-11)
    for (Index j = 0; j < m_n; ++j) {
      for (Index i = std::max<Index>(0, j - m_bw); i <= std::min(m_n - 1, j + m_bw);
           ++i) {
        m_M(m_bw + i - j, j) = rotor.mass()(i, j);
        m_D(m_bw + i - j, j) =
            rotor.structural_damping()(i, j) + jw * rotor.gyroscopic()(i, j);
        m_K(m_bw + i - j, j) = rotor.structural_stiffness()(i, j);
      }
    }
    const NodeTerms t = rotor.node_terms(gains);  // bearings and supports
    for (std::size_t b = 0; b < t.dof.size(); ++b) {
      m_K(m_bw, t.dof[b]) += t.k(b);
      m_D(m_bw, t.dof[b]) += t.c(b);
    }
  }

  // Factors P(s); false if a pivot vanishes (s at an eigenvalue).
  bool factor(Complex s) {
    m_s = s;
    const Index kl = m_bw, kv = 2 * m_bw;
    m_lu.setZero();
    const Complex s2 = s * s;
    m_lu.bottomRows(2 * m_bw + 1) = s2 * m_M + s * m_D + m_K;
    // a controlled rotor's kappa_b C_b(s) at its bearings (controller.hpp)
    m_rotor.controller_terms(m_gains, s, m_z);
    m_terms.clear();
    for (std::size_t b = 0; b < m_z.size(); ++b) {  // at (actuator, sensor)
      const Index a = m_rotor.term_dof(static_cast<Index>(b));
      const Index c = m_rotor.term_sensor_dof(static_cast<Index>(b));
      const Complex g = m_z[b].value;
      if (std::abs(a - c) <= m_bw) {
        m_lu(kv + a - c, c) += g;
        continue;
      }
      // a sensor beyond the band (a fine mesh): g on the actuator's diagonal and
      // the difference as a rank-one term (as refine.cpp fill_pencil)
      m_lu(kv, a) += g;
      m_terms.push_back(diagonal_and_rank_one(a, c, g, false));
    }
    Index ju = 0;
    for (Index j = 0; j < m_n; ++j) {
      const Index km = std::min(kl, m_n - 1 - j);
      // pivot by |Re| + |Im| (LAPACK's cabs1: no square roots)
      Index jp = 0;
      double best = cabs1(m_lu(kv, j));
      for (Index t = 1; t <= km; ++t) {
        if (cabs1(m_lu(kv + t, j)) > best) {
          best = cabs1(m_lu(kv + t, j));
          jp = t;
        }
      }
      m_pivot(j) = j + jp;
      if (!(best > 0.0)) return false;
      ju = std::max(ju, std::min(j + m_bw + jp, m_n - 1));
      if (jp != 0) {
        for (Index c = j; c <= ju; ++c) std::swap(at(j, c), at(j + jp, c));
      }
      const Complex inv = 1.0 / at(j, j);
      for (Index t = 1; t <= km; ++t) at(j + t, j) *= inv;
      for (Index c = j + 1; c <= ju; ++c) {
        const Complex u = at(j, c);
        if (u == Complex(0.0)) continue;
        for (Index t = 1; t <= km; ++t) at(j + t, c) -= at(j + t, j) * u;
      }
    }
    return m_update.factor(m_terms, VectorXd(), m_n, m_n,
                           [&](MatrixXcd& Z) { solve_base(Z); });
  }

  // Solves P(s) X = B in place for the factored s, with iterative refinement
  // whose residual B - P(s) X is accumulated in long double from the band pieces:
  // the bearing stiffness (~1e5 N/m) beside FE entries of ~1e10 makes P badly
  // scaled, and a plain solve gives the receptance to only ~1e-10 on the flywheel
  // (one step then suffices), ~1e-2 on its mesh split 60 times, where one step left
  // it 1e-4 off (found by an independent review). Steps until the correction is
  // below 1e-7 of X (the error left is that times the steps' contraction, itself
  // ~ the first correction's size), at most kMaxSteps, and never one that grows.
  void solve_refined(MatrixXcd& X) const {
    constexpr int kMaxSteps = 6;
    const MatrixXcd B = X;
    solve(X);
    MatrixXcd R(m_n, X.cols());
    double last = std::numeric_limits<double>::infinity();
    for (int step = 0; step < kMaxSteps; ++step) {
      residual(B, X, R);
      solve(R);
      const double size = R.cwiseAbs().maxCoeff();
      if (!(size < last)) break;  // (not contracting: X as it is)
      X += R;
      last = size;
      if (size <= 1e-7 * X.cwiseAbs().maxCoeff()) break;
    }
  }

  // Solves P(s) X = B in place, for the factored s.
  void solve(MatrixXcd& X) const {
    solve_base(X);
    m_update.apply(X);
  }

 private:
  // R = B - P(s) X in long double (the band pieces and the controller terms at
  // (actuator, sensor)), rounded to double.
  void residual(const MatrixXcd& B, const MatrixXcd& X, MatrixXcd& R) const {
    using LC = std::complex<long double>;
    const LC s(m_s.real(), m_s.imag()), s2 = s * s;
    for (Index c = 0; c < X.cols(); ++c) {
      for (Index i = 0; i < m_n; ++i) {
        LC acc(B(i, c).real(), B(i, c).imag());
        for (Index j = std::max<Index>(0, i - m_bw); j <= std::min(m_n - 1, i + m_bw);
             ++j) {
          const Index r = m_bw + i - j;
          const LC d(m_D(r, j).real(), m_D(r, j).imag());
          const LC p = s2 * static_cast<long double>(m_M(r, j)) + s * d +
                       LC(m_K(r, j).real(), m_K(r, j).imag());
          acc -= p * LC(X(j, c).real(), X(j, c).imag());
        }
        for (std::size_t b = 0; b < m_z.size(); ++b) {
          if (m_rotor.term_dof(static_cast<Index>(b)) != i) continue;
          const Index sd = m_rotor.term_sensor_dof(static_cast<Index>(b));
          const LC z(m_z[b].value.real(), m_z[b].value.imag());
          acc -= z * LC(X(sd, c).real(), X(sd, c).imag());
        }
        R(i, c) =
            Complex(static_cast<double>(acc.real()), static_cast<double>(acc.imag()));
      }
    }
  }

  // Solves with the band LU alone (without m_terms).
  void solve_base(MatrixXcd& X) const {
    const Index kl = m_bw, kv = 2 * m_bw;
    for (Index j = 0; j < m_n; ++j) {
      if (m_pivot(j) != j) X.row(j).swap(X.row(m_pivot(j)));
      const Index km = std::min(kl, m_n - 1 - j);
      for (Index t = 1; t <= km; ++t) X.row(j + t) -= at(j + t, j) * X.row(j);
    }
    for (Index j = m_n - 1; j >= 0; --j) {
      X.row(j) /= at(j, j);
      for (Index r = std::max<Index>(0, j - kv); r < j; ++r)
        X.row(r) -= at(r, j) * X.row(j);
    }
  }

  static double cabs1(Complex z) { return std::abs(z.real()) + std::abs(z.imag()); }
  Complex& at(Index i, Index j) { return m_lu(2 * m_bw + i - j, j); }
  const Complex& at(Index i, Index j) const { return m_lu(2 * m_bw + i - j, j); }

  const Rotor& m_rotor;
  VectorXd m_gains;
  std::vector<Jet> m_z;          // the controller terms at m_s
  std::vector<RankOne> m_terms;  // those of m_z beyond the band
  LowRankUpdate m_update;        // m_terms applied to the band LU's solves
  Index m_n, m_bw;
  Complex m_s;
  MatrixXd m_M;
  MatrixXcd m_D;
  MatrixXcd m_K;  // complex with cross-coupled supports
  MatrixXcd m_lu;
  Eigen::VectorXi m_pivot;
};

// Solves P(s) X = rhs and returns the rows `rows` of X; NumericalError if P(s) is
// singular or the result not finite.
MatrixXcd solve_at(ShiftedBand& P, Complex s, MatrixXcd& work, const MatrixXcd& rhs,
                   const std::vector<Index>& rows, bool refined = true) {
  if (!P.factor(s)) {
    std::ostringstream msg;
    msg << "the pencil is singular at s = " << s << " rad/s (an eigenvalue on the "
        << "frequency axis: a marginally stable mode)";
    throw NumericalError(msg.str());
  }
  work = rhs;
  if (refined) {
    P.solve_refined(work);
  } else {
    P.solve(work);
  }
  if (!work.allFinite()) throw NumericalError("the frequency response is not finite");
  MatrixXcd out(static_cast<Index>(rows.size()), rhs.cols());
  for (std::size_t r = 0; r < rows.size(); ++r) out.row(r) = work.row(rows[r]);
  return out;
}

std::vector<Index> bearing_rows(const Rotor& rotor) {
  std::vector<Index> rows;
  for (Index b = 0; b < rotor.n_bearings(); ++b) rows.push_back(rotor.bearing_dof(b));
  return rows;
}

// The sensors' DOF (the bearings' own unless a sensor is beside its actuator).
std::vector<Index> sensor_rows(const Rotor& rotor) {
  std::vector<Index> rows;
  for (Index b = 0; b < rotor.n_bearings(); ++b) rows.push_back(rotor.sensor_dof(b));
  return rows;
}

MatrixXcd bearing_columns(const Rotor& rotor) {
  MatrixXcd E = MatrixXcd::Zero(rotor.n_dof(), rotor.n_bearings());
  for (Index b = 0; b < rotor.n_bearings(); ++b) E(rotor.bearing_dof(b), b) = 1.0;
  return E;
}

// One frequency w [rad/s]: the closed-loop receptances H(j w), H(-j w) and the
// sensitivities S_b(j w) of every bearing (see the header).
// On a pedestal (assembly.hpp Pedestal) the loop sees the relative displacement
// r = p - q: with the actuator's force pair f on rotor and pedestal, the closed
// loop's r / f = rho^2 H_bb + 1 / (B + P) (H with Z at the bearing), and
// S_b = 1 - c_b (rho^2 A + 1 / (B + P)); rho = 1, 1 / (B + P) = 0 without one.
struct AxisPoint {
  MatrixXcd Hp, Hm;
  VectorXcd c, S, rho, inv;
};

class AxisResponse {
 public:
  AxisResponse(const Rotor& rotor, double omega, const VectorXd& gains)
      : m_rotor(rotor),
        m_gains(gains),
        m_P(rotor, omega, gains),
        m_E(bearing_columns(rotor)),
        m_rows(sensor_rows(rotor)) {}  // H(sensor, actuator): what each loop sees

  // `refined` false: plain band solves (~1e-10 relative: enough for a scan)
  AxisPoint at(double w, bool refined = true) const {
    const Index nb = m_rotor.n_bearings();
    AxisPoint p;
    p.Hp = solve_at(m_P, Complex(0.0, w), m_work, m_E, m_rows, refined);
    p.Hm = solve_at(m_P, Complex(0.0, -w), m_work, m_E, m_rows, refined);
    p.c.resize(nb);
    p.S.resize(nb);
    p.rho.setOnes(nb);
    p.inv.setZero(nb);
    const Complex s(0.0, w);
    for (Index b = 0; b < nb; ++b) {
      // c_b = kappa C_b(j w) (PD: kappa (kp + kd j w))
      p.c(b) = m_rotor.controller_force(b, s, m_gains).value;
      if (m_rotor.on_pedestal(b)) {
        const Complex B = m_rotor.spec().bearings[b].position_stiffness + p.c(b);
        const Complex P = m_rotor.pedestal_impedance(b, s).value;
        p.inv(b) = 1.0 / (B + P);
        p.rho(b) = P / (B + P);
      }
      const Complex A = 0.5 * (p.Hp(b, b) + std::conj(p.Hm(b, b)));
      p.S(b) = 1.0 - (p.rho(b) * p.rho(b) * A + p.inv(b)) * p.c(b);
    }
    return p;
  }

  // d|S_b|/dk_m at w (columns m in gain order), from the point's receptances.
  MatrixXd gradient(double w, const AxisPoint& p) const {
    const Index nb = m_rotor.n_bearings();
    const Index ng = m_rotor.n_gains();
    MatrixXd out = MatrixXd::Zero(nb, ng);
    const Complex s(0.0, w);
    for (Index b = 0; b < nb; ++b) {
      const Complex A = 0.5 * (p.Hp(b, b) + std::conj(p.Hm(b, b)));
      const double size = std::abs(p.S(b));
      if (!(size > 0.0)) continue;  // |S| has no derivative at 0 (not a peak)
      for (Index m = 0; m < ng; ++m) {
        const Index q = m_rotor.gain_bearing(m);
        // dP/dk_m(s) = t(s) e_q e_q^T: eq. 2-22 (kappa, or s kappa for kd), or
        // kappa phi_m(s) for a controlled rotor, so that
        // dH_bb(s)/dk = -t(s) H(b, q) H(q, b) and dc_b/dk_m = t(j w) if q = b.
        Complex tp, tm;
        if (m_rotor.rational()) {
          tp = m_rotor.controller_gain_term(m, s, m_gains).value;
          tm = m_rotor.controller_gain_term(m, -s, m_gains).value;
        } else {
          const double kappa = m_rotor.spec().bearings[q].kappa;
          const bool kd = m >= nb;
          tp = (kd ? s : 1.0) * kappa;
          tm = (kd ? -s : 1.0) * kappa;
        }
        const Complex dHp = -tp * p.Hp(b, q) * p.Hp(q, b);
        const Complex dHm = -tm * p.Hm(b, q) * p.Hm(q, b);
        const Complex dA = 0.5 * (dHp + std::conj(dHm));
        // dc_b/dk_m = kappa phi_m(j w) if q = b (tp, unless a pedestal made tp
        // rho^2 kappa phi_m); on a pedestal also d(rho^2) = -2 rho^2 dc / (B + P)
        // and d(1 / (B + P)) = -dc / (B + P)^2.
        Complex dc = 0.0, drho2 = 0.0, dinv = 0.0;
        if (q == b) {
          dc = tp;
          if (m_rotor.on_pedestal(b)) {
            const ControllerBasis cb =
                m_rotor.controller_basis(b, s, m_gains, m >= 3 * nb);
            dc = m_rotor.spec().bearings[b].kappa * m_rotor.basis_term(cb, m).value;
            drho2 = -2.0 * p.rho(b) * p.rho(b) * dc * p.inv(b);
            dinv = -dc * p.inv(b) * p.inv(b);
          }
        }
        const Complex rho2 = p.rho(b) * p.rho(b);
        const Complex X = rho2 * A + p.inv(b);
        const Complex dX = drho2 * A + rho2 * dA + dinv;
        const Complex dS = -(dX * p.c(b) + X * dc);
        out(b, m) = std::real(std::conj(p.S(b)) * dS) / size;
      }
    }
    return out;
  }

 private:
  const Rotor& m_rotor;
  VectorXd m_gains;
  mutable ShiftedBand m_P;  // workspace: one factorization at a time
  mutable MatrixXcd m_work;
  MatrixXcd m_E;
  std::vector<Index> m_rows;
};

// The scan grid over [lo, hi] (see sensitivity_peaks in the header), sorted.
std::vector<double> scan_grid(const Rotor& rotor, double omega, const VectorXd& gains,
                              double lo, double hi, Index grid, Index n_poles) {
  std::vector<double> w;
  const double l0 = std::log(std::max(lo, 1e-300)), l1 = std::log(hi);
  for (Index i = 0; i < grid; ++i) {
    const double t = grid == 1 ? 0.0 : static_cast<double>(i) / (grid - 1);
    w.push_back(lo > 0.0 ? std::exp(l0 + t * (l1 - l0)) : lo + t * (hi - lo));
  }
  // The poles in the band: the lowest n_poles modes, twice as many while the
  // highest of them is still below the band's top.
  // (a small model with controllers or pedestals: all poles of its dense closed
  // loop, as the stability check takes them; else by Krylov, its operator having
  // the controllers' and pedestals' states, and the dense closed loop within the
  // dense limit where that operator does not exist: a factor's pole at 0)
  LowModes poles;
  const auto dense_poles = [&] {
    poles.values = solve_closed_loop(rotor, omega, gains, false).values;
    poles.ok = true;
  };
  const bool dense = rotor.rational() && rotor.n_dof() <= kMaxDenseCheckDof;
  if (dense && n_poles > 0) {
    dense_poles();
    n_poles = 0;
  }
  const Index all = rotor.n_modes(gains);
  for (Index count = std::min(n_poles, all); count > 0;) {
    poles = lowest_modes_arnoldi(rotor, omega, gains, count);
    if (!poles.ok && rotor.rational() && rotor.n_dof() <= kMaxDenseDof) {
      dense_poles();
      break;
    }
    if (!poles.ok || poles.values.cwiseAbs().maxCoeff() >= hi || count == all) break;
    count = std::min(2 * count, all);
  }
  if (poles.ok) {
    const double spacing = grid > 1 ? (l1 - l0) / (grid - 1) : 1.0;  // in log w
    std::vector<std::pair<double, double>> done;  // (centre, half) of those placed
    for (Index k = 0; k < poles.values.size(); ++k) {
      const double centre = std::abs(poles.values(k).imag());
      const double half = std::abs(poles.values(k).real());  // half-power half-width
      // a resonance wider than the log spacing is resolved by the log grid
      if (!(centre > lo && centre < hi) || half > 0.5 * spacing * centre) continue;
      // A conjugate pair (at 0 rpm every mode's backward and forward whirl) has
      // one |Im lambda| but for round-off: its points would come twice, ~1e-12
      // apart, and a peak refined between such a pair and its neighbour had a
      // bracket of ~0 width on one side (the peak reported on the flank of the
      // true one, 2.447 against 2.644). A pole within 1e-3 half-widths of one
      // placed adds nothing.
      const bool placed = std::any_of(done.begin(), done.end(), [&](const auto& p) {
        return std::abs(p.first - centre) <= 1e-3 * std::min(p.second, half) &&
               std::abs(p.second - half) <= 1e-3 * std::max(p.second, half);
      });
      if (placed) continue;
      done.emplace_back(centre, half);
      for (int t = -2; t <= 2; ++t) {  // a peak between two is >= 0.89 of its top
        const double v = centre + t * half;
        if (v > lo && v < hi) w.push_back(v);
      }
    }
  }
  std::sort(w.begin(), w.end());
  // (and points within 1e-9 of each other as one: a peak's bracket is its
  // neighbours)
  w.erase(std::unique(w.begin(), w.end(),
                      [](double a, double b) { return b - a <= 1e-9 * std::abs(b); }),
          w.end());
  return w;
}

// Maximizes |S_b| on [a, c] from the grid maximum b: Brent's method on -|S_b|
// (parabolic steps through the three best points, golden-section steps where a
// parabola is not trusted), to 1e-8 relative in w (the peak value then to ~1e-16).
double refine_peak(const AxisResponse& response, Index bearing, double a, double b,
                   double c, double fb) {
  const double golden = 0.5 * (3.0 - std::sqrt(5.0));  // 0.381966
  double lo = a, hi = c;
  double x = b, w = b, v = b;
  double fx = -fb, fw = fx, fv = fx;
  double d = 0.0, e = 0.0;
  for (int it = 0; it < 100; ++it) {
    const double xm = 0.5 * (lo + hi);
    const double tol1 = 1e-8 * std::abs(x) + 1e-300, tol2 = 2.0 * tol1;
    if (std::abs(x - xm) <= tol2 - 0.5 * (hi - lo)) break;
    bool parabolic = false;
    if (std::abs(e) > tol1) {
      double r = (x - w) * (fx - fv);
      double q = (x - v) * (fx - fw);
      double p = (x - v) * q - (x - w) * r;
      q = 2.0 * (q - r);
      if (q > 0.0) p = -p;
      q = std::abs(q);
      const double e_old = e;
      e = d;
      if (std::abs(p) < std::abs(0.5 * q * e_old) && p > q * (lo - x) &&
          p < q * (hi - x)) {
        d = p / q;  // the parabola's vertex, inside the bracket
        const double u = x + d;
        if (u - lo < tol2 || hi - u < tol2) d = xm - x >= 0.0 ? tol1 : -tol1;
        parabolic = true;
      }
    }
    if (!parabolic) {
      e = x >= xm ? lo - x : hi - x;
      d = golden * e;
    }
    const double u = std::abs(d) >= tol1 ? x + d : x + (d >= 0.0 ? tol1 : -tol1);
    const double fu = -std::abs(response.at(u).S(bearing));
    if (fu <= fx) {
      (u >= x ? lo : hi) = x;
      v = w;
      fv = fw;
      w = x;
      fw = fx;
      x = u;
      fx = fu;
    } else {
      (u < x ? lo : hi) = u;
      if (fu <= fw || w == x) {
        v = w;
        fv = fw;
        w = u;
        fw = fu;
      } else if (fu <= fv || v == x || v == w) {
        v = u;
        fv = fu;
      }
    }
  }
  return x;
}

void check_common(const Rotor& rotor, double omega, const VectorXd& gains) {
  rotor.check_gains(gains);
  if (!std::isfinite(omega)) throw InvalidArgument("speed must be finite");
}

// Sensitivity functions and steady-state responses exist only for a stable closed
// loop: the energy certificate (O(n)), or else stability_margin() (modal.hpp: all
// modes of a small model; beyond, those of its band, with twice the tenth lowest
// mode as its floor, as a descent's check: objective.py; twice `top` [rad/s], the
// highest frequency asked for, if those modes are not found). Throws
// UnstableError otherwise.
void require_stable(const Rotor& rotor, double omega, const VectorXd& gains,
                    double top) {
  if (rotor.energy_stable(gains)) return;
  double floor = 2.0 * top;
  if (rotor.n_dof() > kMaxDenseCheckDof) {
    const LowModes low = lowest_modes_arnoldi(
        rotor, omega, gains, std::min<Index>(10, rotor.n_modes(gains)));
    if (low.ok && low.values.size() > 0) floor = 2.0 * low.values.cwiseAbs().maxCoeff();
  }
  const double max_real = stability_margin(rotor, omega, gains, floor).max_real;
  if (!(max_real < 0.0)) {
    std::ostringstream msg;
    msg << "the closed loop is unstable at " << omega
        << " rad/s (a mode has Re lambda = " << max_real
        << " 1/s >= 0): its frequency responses do not exist";
    throw UnstableError(msg.str());
  }
}

}  // namespace

MatrixXcd bearing_receptance(const Rotor& rotor, double omega,
                             const Eigen::Ref<const VectorXd>& gains, Complex s,
                             bool closed) {
  const VectorXd g = gains;
  check_common(rotor, omega, g);
  if (!std::isfinite(s.real()) || !std::isfinite(s.imag()))
    throw InvalidArgument("s must be finite");
  VectorXd used = g;  // the open loop: every gain 0 (free corners as they are)
  if (!closed) used.head((rotor.controlled() ? 3 : 2) * rotor.n_bearings()).setZero();
  ShiftedBand P(rotor, omega, used);
  MatrixXcd work;
  return solve_at(P, s, work, bearing_columns(rotor), bearing_rows(rotor));
}

MatrixXcd axis_sensitivity(const Rotor& rotor, double omega,
                           const Eigen::Ref<const VectorXd>& gains,
                           const Eigen::Ref<const VectorXd>& frequencies) {
  const VectorXd g = gains;
  check_common(rotor, omega, g);
  require_finite("frequencies", frequencies.data(), frequencies.size());
  require_stable(rotor, omega, g,
                 frequencies.size() ? frequencies.cwiseAbs().maxCoeff() : 0.0);
  const AxisResponse response(rotor, omega, g);
  MatrixXcd out(frequencies.size(), rotor.n_bearings());
  for (Index i = 0; i < frequencies.size(); ++i) {
    out.row(i) = response.at(frequencies(i)).S.transpose();
  }
  return out;
}

SensitivityPeaks sensitivity_peaks(const Rotor& rotor,
                                   const Eigen::Ref<const VectorXd>& omegas,
                                   const Eigen::Ref<const MatrixXd>& gains,
                                   double w_low, double w_high, Index grid,
                                   Index n_poles, bool gradient, int threads) {
  require_shape("gains", gains.rows(), gains.cols(), omegas.size(), rotor.n_gains());
  for (Index i = 0; i < gains.rows(); ++i) rotor.check_gains(gains.row(i).transpose());
  require_finite("omegas", omegas.data(), omegas.size());
  if (!(std::isfinite(w_low) && std::isfinite(w_high) && 0.0 <= w_low &&
        w_low < w_high))
    throw InvalidArgument("the frequency band must satisfy 0 <= low < high");
  if (grid < 3) throw InvalidArgument("grid must be >= 3 points");
  if (n_poles < 0 || n_poles > rotor.n_dof() * 2)
    throw InvalidArgument("n_poles must be in [0, 2 n_dof]");
  check_threads(threads);
  const Index ns = omegas.size(), nb = rotor.n_bearings();
  SensitivityPeaks out;
  out.peak = MatrixXd::Constant(ns, nb, std::numeric_limits<double>::quiet_NaN());
  out.frequency = out.peak;
  out.gradient.resize(static_cast<std::size_t>(gradient ? ns : 0));
  out.error.resize(static_cast<std::size_t>(ns));
  out.unstable.assign(static_cast<std::size_t>(ns), 0);
  parallel_for(ns, threads, [&](Index i) {
    try {
      const VectorXd g = gains.row(i).transpose();
      require_stable(rotor, omegas(i), g, w_high);
      const AxisResponse response(rotor, omegas(i), g);
      const std::vector<double> w =
          scan_grid(rotor, omegas(i), g, w_low, w_high, grid, n_poles);
      const Index m = static_cast<Index>(w.size());
      MatrixXd size(m, nb);
      for (Index k = 0; k < m; ++k) {
        size.row(k) = response.at(w[k], false).S.cwiseAbs().transpose();
      }
      MatrixXd grad(nb, rotor.n_gains());
      for (Index b = 0; b < nb; ++b) {
        // local maxima of the grid, largest first
        std::vector<std::pair<double, Index>> candidates;
        for (Index k = 0; k < m; ++k) {
          const double f = size(k, b);
          if ((k == 0 || f >= size(k - 1, b)) && (k == m - 1 || f >= size(k + 1, b)))
            candidates.emplace_back(f, k);
        }
        std::sort(candidates.begin(), candidates.end(), std::greater<>());
        double best_w = w[0], best = size(0, b);
        for (const auto& [f, k] : candidates) {
          // A resonance between two grid points 1/2 half-width apart is at most
          // 1.2x its grid value: smaller candidates cannot win.
          if (f < kCandidateRatio * best) break;
          double x = w[k];
          if (k > 0 && k < m - 1) {
            x = refine_peak(response, b, w[k - 1], w[k], w[k + 1],
                            std::abs(response.at(w[k]).S(b)));
          }
          const double fx = std::abs(response.at(x).S(b));
          if (fx > best) {
            best = fx;
            best_w = x;
          }
        }
        out.peak(i, b) = best;
        out.frequency(i, b) = best_w;
        if (gradient)
          grad.row(b) = response.gradient(best_w, response.at(best_w)).row(b);
      }
      if (gradient) out.gradient[static_cast<std::size_t>(i)] = grad;
    } catch (const UnstableError& e) {
      out.error[static_cast<std::size_t>(i)] = e.what();
      out.unstable[static_cast<std::size_t>(i)] = 1;
    } catch (const std::exception& e) {
      out.error[static_cast<std::size_t>(i)] = e.what();
    }
  });
  return out;
}

MatrixXcd unbalance_response(const Rotor& rotor,
                             const Eigen::Ref<const VectorXd>& omegas,
                             const Eigen::Ref<const VectorXd>& gains,
                             const Eigen::Ref<const Eigen::VectorXi>& nodes,
                             const Eigen::Ref<const VectorXcd>& unbalances,
                             const Eigen::Ref<const Eigen::VectorXi>& dofs,
                             int threads) {
  const VectorXd g = gains;
  rotor.check_gains(g);
  require_finite("omegas", omegas.data(), omegas.size());
  require_finite("unbalances", unbalances.data(), unbalances.size());
  require_shape("unbalances", unbalances.size(), 1, nodes.size(), 1);
  for (Index k = 0; k < nodes.size(); ++k) {
    if (nodes(k) < 0 || nodes(k) >= rotor.n_nodes())
      throw InvalidArgument("unbalance node " + std::to_string(nodes(k)) +
                            " is not in [0, " + std::to_string(rotor.n_nodes() - 1) +
                            "]");
  }
  std::vector<Index> rows;
  for (Index k = 0; k < dofs.size(); ++k) {
    if (dofs(k) < 0 || dofs(k) >= rotor.n_dof())
      throw InvalidArgument("dof " + std::to_string(dofs(k)) + " is not in [0, " +
                            std::to_string(rotor.n_dof() - 1) + "]");
    rows.push_back(dofs(k));
  }
  check_threads(threads);
  const Index ns = omegas.size();
  MatrixXcd out(ns, dofs.size());
  std::vector<std::string> error(static_cast<std::size_t>(ns));
  std::vector<char> unstable(static_cast<std::size_t>(ns), 0);
  parallel_for(ns, threads, [&](Index i) {
    try {
      const double W = omegas(i);
      require_stable(rotor, W, g, std::abs(W));
      MatrixXcd f = MatrixXcd::Zero(rotor.n_dof(), 1);
      for (Index k = 0; k < nodes.size(); ++k)
        f(2 * nodes(k), 0) += W * W * unbalances(k);
      ShiftedBand P(rotor, W, g);
      MatrixXcd work;
      out.row(i) = solve_at(P, Complex(0.0, W), work, f, rows).col(0).transpose();
    } catch (const UnstableError& e) {
      error[static_cast<std::size_t>(i)] = e.what();
      unstable[static_cast<std::size_t>(i)] = 1;
    } catch (const std::exception& e) {
      error[static_cast<std::size_t>(i)] = e.what();
    }
  });
  for (Index i = 0; i < ns; ++i) {
    const std::size_t k = static_cast<std::size_t>(i);
    if (error[k].empty()) continue;
    const std::string msg = "unbalance response: " + error[k];
    if (unstable[k]) throw UnstableError(msg);
    throw NumericalError(msg);
  }
  return out;
}

}  // namespace ambopt
