#include "ambopt/arnoldi.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "ambopt/bordered.hpp"
#include "ambopt/modal.hpp"
#include "ambopt/refine.hpp"
#include "ambopt/slow_modes.hpp"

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

// A diagonal similarity of a controller's states (powers of 2, exact: C(s) is
// unchanged), A -> D^-1 A D, b -> D^-1 b, c -> D c, that evens the row and column
// norms of [A b; c^T 0] over the states (their units are arbitrary; the dense
// closed loop balances them alike, modal.cpp), so that no state dominates the
// Krylov vectors.
void balance_states(Realization& r) {
  const Index k = r.A.rows();
  for (int sweep = 0; sweep < 20; ++sweep) {
    bool changed = false;
    for (Index i = 0; i < k; ++i) {
      double col = std::abs(r.c(i)), row = std::abs(r.b(i));
      for (Index j = 0; j < k; ++j) {
        if (j == i) continue;
        col += std::abs(r.A(j, i));
        row += std::abs(r.A(i, j));
      }
      if (col == 0.0 || row == 0.0) continue;
      double f = 1.0;
      while (col < row / 2.0 && f < 1e150) col *= 4.0, f *= 2.0;
      while (col >= row * 2.0 && f > 1e-150) col /= 4.0, f /= 2.0;
      if (f != 1.0) {
        r.A.col(i) *= f;  // state i scaled by f
        r.A.row(i) /= f;
        r.b(i) /= f;
        r.c(i) *= f;
        changed = true;
      }
    }
    if (!changed) break;
  }
}

// The state i moved last (a permutation of the states: C(s) is unchanged).
void move_state_last(Realization& r, Index i) {
  const Index k = r.A.rows();
  Eigen::PermutationMatrix<Eigen::Dynamic> perm(k);
  for (Index j = 0, at = 0; j < k; ++j)
    if (j != i) perm.indices()(at++) = static_cast<int>(j);
  perm.indices()(k - 1) = static_cast<int>(i);
  // new state l = old state perm(l)
  const MatrixXd A = r.A;
  for (Index l = 0; l < k; ++l)
    for (Index m = 0; m < k; ++m) r.A(l, m) = A(perm.indices()(l), perm.indices()(m));
  const VectorXd b = r.b, c = r.c;
  for (Index l = 0; l < k; ++l) {
    r.b(l) = b(perm.indices()(l));
    r.c(l) = c(perm.indices()(l));
  }
  r.integrator = k - 1;
}

// The shift-invert operator w = (A - sigma I)^-1 z (header). For a controlled
// rotor, bearing b's realization (A_b, b_b, c_b, d0, d1) (controller.hpp) and
// states z3_b = [z3E; z3I]: the states E are eliminated in each solve, the
// integrator's state I (ki != 0) is kept as a border of the band system, since
// sigma - A is singular for it at sigma = 0 (and its elimination at a small sigma
// cancels). With S = sigma - A, S_EI = 0 (no state reads the integrator), and the
// closed loop M p'' + (D + kappa d1 e_a e_s^T) p' + (K + kappa d0 e_a e_s^T) p +
// kappa e_a c^T x = 0, x' = A x + b e_s^T p of solve_closed_loop():
//   wE = S_EE^-1 (b_E w1_s - z3E),                       w2 = z1 + sigma w1,
//   P_E(sigma) w1 + sum_b kappa c_I e_a wI = -r,
//   phi w1_s + sigma wI = -z3I + q^T z3E,
// with r = M z2 + (D + sigma M) z1 + sum_b kappa e_a (d1 z1_s - h^T z3E),
// h = S_EE^-T c_E, q = S_EE^-T S_IE^T, phi = q^T b_E - b_I, and P_E = T(sigma) of
// the gains with ki = 0 (the transfer of the states E: pencil()). The borders wI
// (one per integrator) go by their Schur complement sigma I - Phi P_E^-1 U over
// the band LU (U's columns kappa c_I e_a solved once). sigma may be complex (a
// shift on the imaginary axis: modes_within()).
//
// Pedestals (Pedestal): each adds a DOF q after the rotor's (the second-order
// part is [p; q], as in solve_closed_loop()), its mass m, damping c and stiffness
// k to ground, and the bearing (or support) between p_b and q: its actuator and
// sensor act on p_b - q, e_a -> e_p - e_q. In the solve P_ext(sigma) y = r the
// q rows, -B y_p + (P + B) y_q = r_q with P = m sigma^2 + c sigma + k and B the
// bearing's impedance through its states E (k_y + kappa C_E(sigma)) or the
// support's k + c sigma, are eliminated:
//   (P_E(sigma)) y_p = r_p + e_p B r_q / (P + B),   y_q = (r_q + B y_p,b) / (P + B),
// P_E the rotor's pencil with Z = B P / (B + P) at p_b, as pencil() forms it.
class ShiftInvert {
 public:
  ShiftInvert(const Rotor& rotor, double omega, const VectorXd& gains, Complex sigma,
              bool refine)
      : m_rotor(rotor),
        m_refine(refine && rotor.rational()),
        m_omega(omega),
        m_sigma(sigma),
        m_terms(rotor.node_terms(gains)),
        m_gains_E(without_integrators(rotor, gains)),
        m_lu(pencil(rotor, omega, m_gains_E, sigma), VectorXcd::Zero(rotor.n_dof()),
             VectorXcd::Zero(rotor.n_dof()), 1.0),
        m_ne(rotor.n_dof() + rotor.n_pedestals()),
        m_rhs(rotor.n_dof() + 1, 1),
        m_t(rotor.n_dof()),
        m_r(m_ne) {
    if (!rotor.rational()) return;
    add_pedestals(m_gains_E);
    for (Index b = 0; b < rotor.n_bearings() && m_ok; ++b) {
      Loop loop;
      Realization r = rotor.controller_realization(b, gains);
      balance_states(r);
      if (r.integrator >= 0) move_state_last(r, r.integrator);
      loop.actuator = rotor.bearing_dof(b);
      loop.sensor = rotor.sensor_dof(b);
      loop.ground = m_bearing_pedestal[static_cast<std::size_t>(b)];
      loop.kappa = rotor.spec().bearings[b].kappa;
      loop.d1 = r.d1;
      loop.first = m_states;
      const Index k = r.A.rows(), kE = r.integrator >= 0 ? k - 1 : k;
      loop.b = r.b.head(kE);
      if (kE > 0) {
        const MatrixXcd shifted = sigma * MatrixXcd::Identity(kE, kE) -
                                  r.A.topLeftCorner(kE, kE).cast<Complex>();
        loop.lu.compute(shifted);
        // (sigma a pole of the states E, e.g. of a user's factor at 0: no such
        // operator)
        if (!(std::abs(loop.lu.determinant()) > 0.0) || !(loop.lu.rcond() > 1e-14)) {
          m_ok = false;
          break;
        }
        loop.h =
            loop.lu.transpose().solve(r.c.head(kE).cast<Complex>());  // S_EE^-T c_E
      }
      if (r.integrator >= 0) {
        if (!r.A.col(k - 1).isZero(0.0)) {  // (S_EI = 0 by construction)
          m_ok = false;
          break;
        }
        Integrator in;
        in.loop = static_cast<Index>(m_loops.size());
        in.state = 2 * m_ne + m_states + kE;
        in.kappa_c = loop.kappa * r.c(k - 1);
        VectorXcd q = VectorXcd::Zero(kE);
        if (kE > 0)
          q = loop.lu.transpose().solve(
              -r.A.row(k - 1).head(kE).transpose().cast<Complex>());
        in.q = q;
        in.phi = q.cwiseProduct(loop.b.cast<Complex>()).sum() - r.b(k - 1);
        m_integrators.push_back(std::move(in));
      }
      loop.kE = kE;
      m_states += k;
      m_loops.push_back(std::move(loop));
    }
    if (m_ok && m_lu.ok() && !m_integrators.empty()) border_schur();
  }

  bool ok() const { return m_ok && m_lu.ok(); }
  Complex sigma() const { return m_sigma; }
  // The velocities' scale gamma [rad/s] of z = [u; lambda u / gamma; x] (header).
  double scale() const { return m_scale; }
  void set_scale(double gamma) { m_scale = gamma; }
  Index size() const { return 2 * m_ne + m_states; }
  // The second-order part's size: the rotor's DOFs, then the pedestals'.
  Index second_order_size() const { return m_ne; }

  // w = op z in the scaled coordinates: z2 = lambda u / gamma on both sides.
  void apply(const Eigen::Ref<const VectorXcd>& scaled, Eigen::Ref<VectorXcd> w) {
    const Index n = m_rotor.n_dof(), ne = m_ne;
    m_z = scaled;
    m_z.segment(ne, ne) *= m_scale;
    const VectorXcd& z = m_z;
    const auto z1 = z.head(ne), z2 = z.segment(ne, ne);
    // r = M z2 + (D + sigma M) z1 + sum_b kappa e_a (d1 z1_s - h^T z3E), extended
    auto rp = m_r.head(n);
    if (m_sigma != 0.0) {
      band_multiply(m_rotor.mass(), z2.head(n) + m_sigma * z1.head(n), rp);
    } else {
      band_multiply(m_rotor.mass(), z2.head(n), rp);  // M z2
    }
    band_multiply(m_rotor.structural_damping(), z1.head(n), m_t);
    rp += m_t;  // + Cc z1
    band_multiply(m_rotor.gyroscopic(), z1.head(n), m_t);
    rp += Complex(0.0, -m_omega) * m_t;  // - j Omega G z1
    for (std::size_t b = 0; b < m_terms.dof.size(); ++b) {
      const Index i = m_terms.dof[b];
      rp(i) += m_terms.c(b) * z1(i);  // + Cb z1 (bearings and supports)
    }
    for (const Pedestal& pd : m_pedestals) {
      m_r(pd.q) = pd.mass * (z2(pd.q) + m_sigma * z1(pd.q)) + pd.damping * z1(pd.q);
      if (pd.support_damping != 0.0)  // (a support's c between p_b and q)
        act(pd.dof, pd.q, pd.support_damping * (z1(pd.dof) - z1(pd.q)), m_r);
    }
    for (const Loop& lp : m_loops) {  // + the controllers' terms of r
      Complex v = lp.d1 * sensed(lp, z1);
      if (lp.kE) v -= lp.h.cwiseProduct(z.segment(2 * ne + lp.first, lp.kE)).sum();
      act(lp.actuator, lp.ground, lp.kappa * v, m_r);
    }
    solve_extended(m_r, w.head(ne));
    w.head(ne) = -w.head(ne);
    if (!m_integrators.empty()) {  // the borders: wI, then w1 -= P_E^-1 U wI
      const Index m = static_cast<Index>(m_integrators.size());
      for (Index i = 0; i < m; ++i) {
        const Integrator& in = m_integrators[static_cast<std::size_t>(i)];
        const Loop& lp = m_loops[static_cast<std::size_t>(in.loop)];
        Complex g = -z(in.state) - in.phi * sensed(lp, w.head(ne));
        if (lp.kE) g += in.q.cwiseProduct(z.segment(2 * ne + lp.first, lp.kE)).sum();
        m_wI(i) = g;
      }
      m_wI = m_schur.solve(m_wI);
      w.head(ne) -= m_Y * m_wI;
      for (Index i = 0; i < m; ++i)
        w(m_integrators[static_cast<std::size_t>(i)].state) = m_wI(i);
    }
    w.segment(ne, ne) = (z1 + m_sigma * w.head(ne)) / m_scale;
    for (const Loop& lp : m_loops) {
      const Index k = lp.kE;
      if (k == 0) continue;
      const VectorXcd f = lp.b.cast<Complex>() * sensed(lp, w.head(ne)) -
                          z.segment(2 * ne + lp.first, k);
      w.segment(2 * ne + lp.first, k) = lp.lu.solve(f);
    }
  }

 private:
  struct Loop {  // one bearing's controller in the operator
    Index actuator = 0, sensor = 0, first = 0;  // DOFs; its first state
    Index ground = -1;  // its pedestal's DOF q (it acts on, and senses, p - q)
    Index kE = 0;       // its states E (eliminated)
    double kappa = 1.0, d1 = 0.0;
    VectorXd b;                         // b_E
    VectorXcd h;                        // S_EE^-T c_E
    Eigen::PartialPivLU<MatrixXcd> lu;  // S_EE = sigma - A_EE
  };
  struct Pedestal {        // a pedestal's DOF q in the operator, at the shift
    Index dof = 0, q = 0;  // the rotor's DOF p_b above it; its own index
    double mass = 0.0, damping = 0.0;
    Complex support_damping = 0.0;  // a support's c between p_b and q (bearing: 0)
    Complex B = 0.0, inv = 0.0;     // B(sigma), 1 / (P(sigma) + B(sigma))
  };
  struct Integrator {           // a border: one bearing's integrator state
    Index loop = 0, state = 0;  // its bearing's loop; its index in z
    double kappa_c = 0.0;
    Complex phi = 0.0;
    VectorXcd q;
  };

  // The gains with every ki = 0: P_E's transfer (the states E).
  static VectorXd without_integrators(const Rotor& rotor, const VectorXd& gains) {
    VectorXd g = gains;
    if (rotor.controlled())
      g.segment(2 * rotor.n_bearings(), rotor.n_bearings()).setZero();
    return g;
  }

  // The pedestals' DOFs q (the bearings' in order, then the supports', as
  // solve_closed_loop() and controller_terms() number them) at the shift; the
  // operator is not formed (ok() false) where P + B vanishes there.
  void add_pedestals(const VectorXd& gains_E) {
    const Index n = m_rotor.n_dof(), nb = m_rotor.n_bearings();
    m_bearing_pedestal.assign(static_cast<std::size_t>(nb), -1);
    // (over the rational terms: the bearings, then the supports on pedestals)
    for (Index i = 0; i < m_rotor.n_terms(); ++i) {
      if (i < nb && !m_rotor.on_pedestal(i)) continue;
      const bool bearing = i < nb;
      const ambopt::Pedestal& spec = bearing ? m_rotor.spec().bearings[i].pedestal
                                             : m_rotor.term_support(i).pedestal;
      const Rotor::PedestalImpedances z =
          m_rotor.pedestal_impedances(i, m_sigma, gains_E);
      Pedestal pd;
      pd.dof = m_rotor.term_dof(i);
      pd.q = n + static_cast<Index>(m_pedestals.size());
      pd.mass = spec.mass;
      pd.damping = spec.damping;
      pd.support_damping = bearing ? Complex(0.0) : z.B.d1;  // (k + c s: d1 = c)
      pd.B = z.B.value;
      const Complex sum = z.P.value + z.B.value;
      // (the solve loses digits as |B| / |P + B|: beyond 1e8 no operator, the
      // caller solves densely or fails; an independent review saw Ritz values
      // 7e-3 off at 1e11 with the former 1e12)
      if (!(std::abs(sum) > 1e-8 * (std::abs(pd.B) + spec.stiffness)) ||
          !std::isfinite(std::abs(pd.B)))
        m_ok = false;
      pd.inv = 1.0 / sum;
      m_pedestals.push_back(pd);
      if (bearing) m_bearing_pedestal[static_cast<std::size_t>(i)] = pd.q;
    }
  }

  // The signal p_s (- q) a loop's controller measures, of the second-order part v.
  static Complex sensed(const Loop& lp, const Eigen::Ref<const VectorXcd>& v) {
    return lp.ground >= 0 ? v(lp.sensor) - v(lp.ground) : v(lp.sensor);
  }
  // r += f (e_p - e_q) (q < 0: no pedestal, f e_p).
  static void act(Index p, Index q, Complex f, Eigen::Ref<VectorXcd> r) {
    r(p) += f;
    if (q >= 0) r(q) -= f;
  }

  // y = P_ext(sigma)^-1 r over the rotor's and pedestals' DOFs (the header above):
  // one band solve, refined once for a rational rotor, and refined to convergence
  // where the solve in double is found short (a fine mesh).
  //
  // The solve's error, ~eps cond(P_E) |y| (cond growing as the element length^-4),
  // lies along the lowest modes' u. Without other states that is benign up to a
  // point: [dy; 0] is a combination of the lowest pairs' [u; lambda u]. The states
  // computed from it (a controller's, a pedestal's) are consistent with those modes
  // only to ~(|lambda| / |pole|)^2, and the rest spreads over every mode, by
  // 1 / theta the more the higher it is: Ritz values of the flywheel x25 with a
  // 2 kHz amplifier came out 1e-2 off at |lambda| ~ 2e5 (positive real parts;
  // Newton then took some onto their neighbours), 5e-4 off at x12. One step of
  // refinement on the residual with Kc's products in twice the precision
  // (pencil_product) brings them to 1e-6 .. 1e-5 at x12 (the rotor without
  // controllers: 3e-6), for a second band solve per product.
  //
  // On fine meshes the error reaches the lowest modes themselves. The first
  // correction (relative, at sigma = 0) is 6e-9 on the flywheel split 4 times,
  // 3e-7 at x12, 2e-6 at x25, 2e-4 at x50, 8e-3 at x100 (the rigid modes' Ritz
  // values 3e-3 off, Newton 9 steps from there), 3e-2 .. 0.15 at x150 (2-3 % off,
  // Newton fails). The first solve of every operator therefore measures its
  // correction; above kFineCorrection the solves are refined until the correction
  // stops shrinking or is below 1e-15 (each step ~0.08-0.1 of the last at x150 ..
  // x1000: 13-15 steps). Not below: at x25 that cost 40 % of a modes() call, at
  // x100 3x, where a single solve serves (as the tests of those meshes show).
  void solve_extended(const Eigen::Ref<const VectorXcd>& r, Eigen::Ref<VectorXcd> y) {
    const Index n = m_rotor.n_dof();
    m_rhs.col(0).head(n) = r.head(n);
    for (const Pedestal& pd : m_pedestals) m_rhs(pd.dof, 0) += pd.B * pd.inv * r(pd.q);
    m_rhs(n, 0) = 0.0;
    // (an extended solve is accurate to ~1e-32 cond, the pencil's own entries
    // to eps: no refinement can improve it)
    const bool refine = !m_extended && (m_refine || m_fine || !m_probed);
    if (refine) m_f = m_rhs.col(0).head(n);
    lu_solve();  // [P_E(sigma) 0; 0 1] [x; 0] = [r; 0]
    if (refine) {
      double last = std::numeric_limits<double>::infinity();
      for (int k = 0; k < (m_fine ? kMaxFineSteps : 1); ++k) {
        m_x = m_rhs.col(0).head(n);
        pencil_product(m_rotor, m_omega, m_gains_E, m_sigma, m_x, m_t);
        m_rhs.col(0).head(n) = m_f - m_t;
        m_rhs(n, 0) = 0.0;
        lu_solve();
        const double size = m_x.norm();
        const double dx = size > 0.0 ? m_rhs.col(0).head(n).norm() / size : 0.0;
        if (!m_probed) {
          m_probed = true;
          m_fine = dx > kFineCorrection;
          if (m_fine && factor_extended()) {  // (this solve again, extended)
            m_rhs.col(0).head(n) = m_f;
            m_rhs(n, 0) = 0.0;
            lu_solve();
            break;
          }
        }
        if (!(dx < 0.5 * last)) {  // (no longer shrinking: keep the last iterate)
          m_rhs.col(0).head(n) = m_x;
          break;
        }
        m_rhs.col(0).head(n) += m_x;
        if (dx <= 1e-15) break;
        last = dx;
      }
    }
    y.head(n) = m_rhs.col(0).head(n);
    for (const Pedestal& pd : m_pedestals)
      y(pd.q) = pd.inv * (r(pd.q) + pd.B * y(pd.dof));
  }

  // The solve with P_E(sigma), m_rhs in place: in double-double once
  // factor_extended() has succeeded, else in double.
  void lu_solve() {
    if (m_extended) {
      m_xlu.solve(m_rhs);
    } else {
      m_lu.solve(m_rhs);
    }
  }

  // P_E(sigma) factored in double-double (refine.hpp extended_pencil(): its entries
  // as exact sums), for the solves of a fine mesh: each then needs no refinement,
  // where the factors in double took 13-15 steps at x150 .. x1000.
  // False (the solves stay in double) if the factorization fails.
  bool factor_extended() {
    const Index n = m_rotor.n_dof();
    ComplexBand hi(0, 0, 0), lo(0, 0, 0);
    extended_pencil(m_rotor, m_omega, m_gains_E, m_sigma, false, hi, lo);
    const VectorXcd none = VectorXcd::Zero(n);
    m_xlu.factor(hi, lo, VectorXd::Ones(n), none, none, 1.0);
    m_extended = m_xlu.ok();
    return m_extended;
  }

  // Y = P_E^-1 U (one band solve per integrator) and the Schur complement
  // sigma I - Phi Y of the borders, factored.
  void border_schur() {
    const Index m = static_cast<Index>(m_integrators.size());
    m_Y.resize(m_ne, m);
    VectorXcd u(m_ne);
    for (Index i = 0; i < m; ++i) {
      const Integrator& in = m_integrators[static_cast<std::size_t>(i)];
      const Loop& lp = m_loops[static_cast<std::size_t>(in.loop)];
      u.setZero();
      act(lp.actuator, lp.ground, in.kappa_c, u);  // kappa c_I (e_a - e_q)
      solve_extended(u, m_Y.col(i));
    }
    MatrixXcd S = m_sigma * MatrixXcd::Identity(m, m);
    for (Index i = 0; i < m; ++i) {
      const Integrator& in = m_integrators[static_cast<std::size_t>(i)];
      const Loop& lp = m_loops[static_cast<std::size_t>(in.loop)];
      for (Index j = 0; j < m; ++j) S(i, j) -= in.phi * sensed(lp, m_Y.col(j));
    }
    m_schur.compute(S);
    if (!m_Y.allFinite() || !(m_schur.rcond() > 1e-12)) m_ok = false;
    m_wI.resize(m);
  }

  const Rotor& m_rotor;
  bool m_refine;  // solve_extended's one step of refinement
  // solve_extended's measure of the first correction, and its verdict: the solves
  // in double fall short (a fine mesh), refine each to convergence
  static constexpr double kFineCorrection = 1e-2;
  static constexpr int kMaxFineSteps = 40;
  bool m_probed = false, m_fine = false;
  double m_scale = 1.0;  // gamma
  VectorXcd m_z;         // apply's z, unscaled
  double m_omega;
  Complex m_sigma;
  NodeTerms m_terms;
  VectorXd m_gains_E;        // the gains with every ki = 0 (P_E's)
  BorderedBandLU m_lu;       // P_E(sigma) with a trivial border: its band LU
  ExtendedBorderedLU m_xlu;  // the same in double-double (factor_extended())
  bool m_extended = false;
  Index m_ne;  // the rotor's DOFs and the pedestals'
  MatrixXcd m_rhs;
  VectorXcd m_t, m_r;
  VectorXcd m_f, m_x;  // the refinement's right-hand side and first solution
  std::vector<Pedestal> m_pedestals;
  std::vector<Index> m_bearing_pedestal;  // bearing b's pedestal DOF q, or -1
  std::vector<Loop> m_loops;
  std::vector<Integrator> m_integrators;
  MatrixXcd m_Y;                           // P_E^-1 U
  Eigen::PartialPivLU<MatrixXcd> m_schur;  // sigma I - Phi Y
  VectorXcd m_wI;
  Index m_states = 0;
  bool m_ok = true;
};

// Unconverged Ritz values tested for being spurious per Krylov space, at most
// (each test is a band factorization and a short Arnoldi run at its shift).
constexpr Index kMaxSpuriousTests = 4;

struct Ritz {
  Complex lambda;
  VectorXcd y;  // its Ritz vector z = V y (ritz_vector)
  bool converged;
};

// An Arnoldi factorization op V_m = V_{m+1} H_m with full (twice repeated)
// Gram-Schmidt, extended step by step: a caller that needs a larger space
// continues it (the same V and H as a new run to that size, without redoing the
// steps already taken).
class Krylov {
 public:
  Krylov(ShiftInvert& op, Index N) : m_op(op), m_V(N, 1), m_w(N) {
    // A fixed start vector (results do not depend on a random seed).
    for (Index i = 0; i < N; ++i)
      m_V(i, 0) = Complex(1.0 + 0.3 * std::sin(1.7 * i), 0.1 * std::cos(0.9 * i));
    m_V.col(0).normalize();
  }
  // Up to m steps in all (fewer when an invariant subspace is found).
  void extend(Index m) {
    if (m <= m_steps || m_invariant) return;
    const Index N = m_V.rows(), old = m_V.cols();
    m_V.conservativeResize(N, m + 1);
    m_V.rightCols(m + 1 - old).setZero();
    MatrixXcd H = MatrixXcd::Zero(m + 1, m);
    H.topLeftCorner(m_H.rows(), m_H.cols()) = m_H;
    m_H.swap(H);
    for (Index j = m_steps; j < m; ++j) {
      m_op.apply(m_V.col(j), m_w);
      const double size = m_w.norm();
      for (int pass = 0; pass < 2; ++pass) {
        const VectorXcd h = m_V.leftCols(j + 1).adjoint() * m_w;
        m_w -= m_V.leftCols(j + 1) * h;
        m_H.col(j).head(j + 1) += h;
      }
      const double beta = m_w.norm();
      m_H(j + 1, j) = beta;
      m_steps = j + 1;
      if (!(beta > 1e-14 * size)) {  // an invariant subspace: the Ritz pairs are exact
        m_invariant = true;
        return;
      }
      m_V.col(j + 1) = m_w / beta;
    }
  }
  // The Ritz pairs of the factorization so far, by |lambda|.
  std::vector<Ritz> ritz() const {
    std::vector<Ritz> out;
    const Index steps = m_steps;
    if (steps == 0) return out;
    const MatrixXcd Hm = m_H.topLeftCorner(steps, steps);
    Eigen::ComplexEigenSolver<MatrixXcd> es(Hm, true);
    if (es.info() != Eigen::Success) return out;
    const double tail = std::abs(m_H(steps, steps - 1));
    for (Index i = 0; i < steps; ++i) {
      const Complex theta = es.eigenvalues()(i);
      if (!(std::abs(theta) > 0.0)) continue;
      VectorXcd y = es.eigenvectors().col(i);
      y.normalize();
      // ||op z - theta z|| = |h_{m+1,m}| |y_m| for the Ritz vector z = V y
      const double residual = tail * std::abs(y(steps - 1));
      out.push_back({m_op.sigma() + 1.0 / theta, std::move(y),
                     m_invariant || residual <= 1e-8 * std::abs(theta)});
    }
    std::sort(out.begin(), out.end(), [](const Ritz& a, const Ritz& b) {
      return std::abs(a.lambda) < std::abs(b.lambda);
    });
    return out;
  }
  // u of a Ritz pair, from the larger half of z = [u; lambda u / gamma] (the
  // rotor's n DOFs of each half; the pedestals' follow them in u)
  VectorXcd ritz_vector(const Ritz& p, Index n) const {
    const VectorXcd z = m_V.leftCols(p.y.size()) * p.y;
    const Index ne = m_op.second_order_size();
    const double gamma = m_op.scale();
    return std::abs(p.lambda) <= gamma
               ? VectorXcd(z.head(n))
               : VectorXcd(z.segment(ne, n) * (gamma / p.lambda));
  }

 private:
  ShiftInvert& m_op;
  MatrixXcd m_V, m_H{MatrixXcd::Zero(1, 0)};
  VectorXcd m_w;
  Index m_steps = 0;
  bool m_invariant = false;
};

// An unconverged Ritz value (ritz[k]) among converged ones, shown to be
// spurious: no eigenvalue lies within half its distance to the nearest converged
// value, by the operator at a shift there (modes_within: the eigenvalues nearest
// the shift converge first). Such values stayed unconverged while the Krylov space
// doubled to its full size on controlled rotors at rest (the flywheel x25 with a
// 2 kHz amplifier, 0 rpm, 40 modes: 50 s, a pair with real parts +6e3 and
// +1.9e4 between the modes at |lambda| 6e4 and 7e4, wandering outwards as the
// space grew); they were no approximation of an eigenvalue. A true eigenvalue
// there, or a disk that cannot be decided, keeps the value (the space grows).
bool spurious_ritz_value(const Rotor& rotor, double omega, const VectorXd& gains,
                         const std::vector<Ritz>& ritz, Index k) {
  const Complex g = ritz[static_cast<std::size_t>(k)].lambda;
  double gap = std::numeric_limits<double>::infinity();
  for (const Ritz& p : ritz)
    if (p.converged) gap = std::min(gap, std::abs(p.lambda - g));
  if (!std::isfinite(gap) || !(gap > 0.0)) return false;
  const ModesWithin w = modes_within(rotor, omega, gains, g, 0.5 * gap);
  return w.ok && w.values.size() == 0;
}

// The velocities' scale gamma for the n_modes lowest modes: the geometric mean of
// the |lambda| they span, from the Ritz values of a first, shorter Krylov space
// of m vectors at gamma = 1 (the choice needs no accuracy: a factor of 100 either
// way cost a factor of 10 at most in the Ritz values' error on the flywheel; the
// space of n_modes + 8 vectors put gamma within 2 of that of 2 n_modes + 8). A Ritz
// value of a mode with |lambda| far from gamma is off by ~eps cond max(|lambda| /
// gamma, gamma / |lambda|): z = [u; lambda u / gamma] is dominated by one half, the
// other's digits lost in the orthogonalization (the linearization's scaling, Fan, Lin &
// Van Dooren 2004). With gamma = 1 the modes at |lambda| ~ 4e5 of 44-DOF rotors with a
// notch and an amplifier were 2e-5 .. 5e-5 off, and 4e-4 off on a 4 times finer mesh
// (more than their spacing: Newton took neighbours); with the mean, 1e-9 .. 3e-9.
// (Not below 1e-3 of the highest: an integrator's or a nearly free rotor's slow mode
// would pull the mean down for the others.)
double probe_scale(ShiftInvert& op, Index n_modes, Index m) {
  op.set_scale(1.0);
  Krylov probe(op, op.size());
  probe.extend(m);
  const std::vector<Ritz> ritz = probe.ritz();
  if (ritz.empty()) return 1.0;
  const std::size_t top = std::min(ritz.size() - 1, static_cast<std::size_t>(n_modes));
  const double high = std::abs(ritz[top].lambda);
  double low = high;
  for (const Ritz& p : ritz) low = std::min(low, std::abs(p.lambda));
  low = std::max(low, 1e-3 * high);
  const double gamma = std::sqrt(low * high);
  return std::isfinite(gamma) && gamma > 0.0 ? gamma : 1.0;
}

}  // namespace

LowModes lowest_modes_arnoldi(const Rotor& rotor, double omega,
                              const Eigen::Ref<const VectorXd>& gains, Index n_modes,
                              double shift) {
  const Index n = rotor.n_dof();
  LowModes out;
  if (n_modes < 0 || n_modes > rotor.n_modes(gains))
    throw InvalidArgument("n_modes out of range");
  if (n_modes == 0) {
    out.ok = true;
    return out;
  }
  // (P(shift) singular, K of a free rotor, or the shift a controller's pole, e.g.
  // a user's factor's at 0, or where a pedestal's P + B vanishes: no operator, the
  // caller shifts or solves densely; see the header)
  ShiftInvert op(rotor, omega, gains, shift, true);
  if (!op.ok()) return out;
  const Index N = op.size();
  const Index first = std::min(N, std::max<Index>(2 * n_modes + 8, 24));
  op.set_scale(probe_scale(op, n_modes, std::min(N, n_modes + 8)));
  Krylov krylov(op, N);
  for (Index m = first;; m = std::min(N, 2 * m)) {
    krylov.extend(m);
    const std::vector<Ritz> ritz = krylov.ritz();
    // The converged Ritz values from |lambda| = 0 up to the first unconverged one
    // that is not shown to be spurious (spurious_ritz_value).
    std::vector<Index> kept;
    Index k = 0, tested = 0;
    for (;
         k < static_cast<Index>(ritz.size()) && kept.size() < std::size_t(n_modes + 2);
         ++k) {
      if (ritz[k].converged) {
        kept.push_back(k);
      } else if (tested++ >= kMaxSpuriousTests ||
                 !spurious_ritz_value(rotor, omega, gains, ritz, k)) {
        break;
      }
    }
    const bool complete =
        k == static_cast<Index>(ritz.size()) && static_cast<Index>(ritz.size()) == N;
    // The n_modes of smallest |lambda|, with two more converged beyond them (or
    // the whole spectrum) as a margin.
    const Index found = static_cast<Index>(kept.size());
    if (found >= n_modes + 2 || (complete && found >= n_modes)) {
      out.values.resize(n_modes);
      out.vectors.resize(n, n_modes);
      for (Index r = 0; r < n_modes; ++r) {
        const Ritz& p =
            ritz[static_cast<std::size_t>(kept[static_cast<std::size_t>(r)])];
        out.values(r) = p.lambda;
        out.vectors.col(r) = krylov.ritz_vector(p, n);
      }
      out.ok = true;
      return out;
    }
    if (m == N) return out;
  }
}

ModesWithin modes_within(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex center,
                         double radius) {
  if (!(radius > 0.0) || !std::isfinite(radius))
    throw InvalidArgument("radius must be finite and > 0");
  if (!std::isfinite(center.real()) || !std::isfinite(center.imag()))
    throw InvalidArgument("center must be finite");
  ModesWithin out;
  out.radius = radius;
  out.center = center;
  out.max_real = std::numeric_limits<double>::quiet_NaN();
  // (no refinement of the band solves: the modes wanted are the nearest the shift,
  // where the solve's error lies. Ritz values within 0.8 of a disk's radius on the
  // flywheel x25, disks up to 9.6e4 rad/s, unscaled: with a 2 kHz amplifier 3e-6 ..
  // 6e-6 with or without it; with the built controllers 2e-5 without it. Scaled by
  // gamma = |center| (probe_scale): 2e-8 at x12 with the built controllers, 1e-6
  // unscaled)
  ShiftInvert op(rotor, omega, gains, center, false);
  if (!op.ok()) return out;
  op.set_scale(std::max(std::abs(center), radius));  // (|lambda| ~ that: probe_scale)
  const double slow = slow_mode_radius(rotor, gains);
  const Index N = op.size(), n = rotor.n_dof();
  // (at most kMaxWithin Krylov vectors: a disk holds a few modes, not thousands)
  const Index most = std::min(N, kMaxWithin);
  Krylov krylov(op, N);
  // (grown by a quarter, not doubled: the balanced z of the scaled operator takes a
  // few more vectors to converge than the unscaled, e.g. 33..50 where 32 sufficed,
  // on the flywheel x4 on pedestals; doubling then cost 30 % of a descent)
  for (Index m = std::min<Index>(most, 32);;
       m = std::min(most, m + std::max<Index>(8, m / 4))) {
    krylov.extend(m);
    std::vector<Ritz> ritz = krylov.ritz();
    std::sort(ritz.begin(), ritz.end(), [center](const Ritz& a, const Ritz& b) {
      return std::abs(a.lambda - center) < std::abs(b.lambda - center);
    });
    Index prefix = 0, inside = 0;
    while (prefix < static_cast<Index>(ritz.size()) && ritz[prefix].converged) {
      if (std::abs(ritz[prefix].lambda - center) <= radius) ++inside;
      ++prefix;
    }
    const bool complete = prefix == static_cast<Index>(ritz.size()) &&
                          static_cast<Index>(ritz.size()) == N;
    if (prefix >= inside + 2 || complete) {
      for (Index k = 0; k < inside; ++k)
        if (std::abs(ritz[k].lambda) <= slow) return out;  // (a slow mode: not ok)
      out.values.resize(inside);
      out.vectors.resize(n, inside);
      out.beyond.resize(prefix - inside);
      out.max_real = -std::numeric_limits<double>::infinity();
      for (Index k = 0; k < prefix; ++k) {
        const Complex lam = ritz[k].lambda;
        if (k >= inside) {
          out.beyond(k - inside) = lam;
          continue;
        }
        out.values(k) = lam;
        out.vectors.col(k) = krylov.ritz_vector(ritz[k], n);
        out.max_real = std::max(out.max_real, lam.real());
      }
      out.ok = true;
      return out;
    }
    if (m == most) return out;
  }
}

double stability_radius(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains,
                        double floor) {
  double pole = 0.0;
  if (rotor.controlled()) {
    for (Index b = 0; b < rotor.n_bearings(); ++b) {
      const Realization r = rotor.controller_realization(b, gains);
      if (r.A.rows() == 0) continue;
      const Eigen::EigenSolver<MatrixXd> es(r.A, false);
      if (es.info() != Eigen::Success)
        throw NumericalError("the poles of a bearing's controller did not converge");
      pole = std::max(pole, es.eigenvalues().cwiseAbs().maxCoeff());
    }
  }
  return std::max(floor, 2.0 * pole);
}

}  // namespace ambopt
