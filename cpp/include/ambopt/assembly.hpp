// Finite-element assembly of the rotor-bearing system (paper eq. 2-1, 2-21).
//
// DOF ordering, fixed for the whole project: node i (0-based, along the shaft) owns
// the complex DOF 2 i (displacement p = y + j z) and 2 i + 1 (slope phi = dp/dx).
// Element e joins nodes e and e + 1, so the structural matrices are symmetric and
// banded with half-bandwidth 3; they are stored in symmetric band form.
//
// The rotor is assembled once: Mc, Cc, G, Kc do not depend on speed or gains.
// Speed and the PD gains enter as cheap diagonal updates:
//   D = Cc + Cb(kd) - j Omega G,   K = Kc + Kb(kp),
//   Kb = diag(k_y + kappa kp) and Cb = diag(kappa kd) at the bearing DOF,
// with kappa = k_i k_s k_c (eq. 2-21); dK/dkp_i = kappa_i e_i e_i^T and
// dD/dkd_i = kappa_i e_i e_i^T (eq. 2-22).
// Gains are ordered [kp_1 .. kp_nb, kd_1 .. kd_nb] (for two bearings
// [kp1, kp2, kd1, kd2]).
//
// A controlled rotor (RotorSpec::controllers given, controller.hpp) has the gains
// [kp_1 .. kp_nb, kd_1 .. kd_nb, ki_1 .. ki_nb], then the free corners [Hz] of
// bearing 1's controller (Controller::free), bearing 2's, ...; its K and D hold k_y
// only, and
// every bearing adds the frequency-dependent kappa_b C_b(lambda) of
// controller_terms() to the diagonal of T(lambda) at its DOF.
#pragma once

#include <utility>
#include <vector>

#include "ambopt/beam.hpp"
#include "ambopt/controller.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// Real symmetric band matrix, lower band stored: data(i - j, j) = A(i, j) for
// 0 <= i - j <= bandwidth.
class SymBand {
 public:
  SymBand() = default;
  SymBand(Index size, Index bandwidth);

  Index size() const { return m_data.cols(); }
  Index bandwidth() const { return m_data.rows() - 1; }
  // Adds v to A(i, j) (and so to A(j, i)); requires |i - j| <= bandwidth.
  void add(Index i, Index j, double v);
  double operator()(Index i, Index j) const {
    if (i < j) std::swap(i, j);
    return i - j <= bandwidth() ? m_data(i - j, j) : 0.0;
  }
  const MatrixXd& data() const { return m_data; }
  MatrixXd dense() const;
  double infinity_norm() const;

 private:
  MatrixXd m_data;
};

// A pedestal (support structure) under a bearing: a mass m [kg] on a spring k
// [N/m] and damper c [N s/m] to ground, isotropic. The bearing's stator and sensor
// sit on it: its force acts between the rotor's p and the pedestal's q, on the
// relative displacement p - q that the sensor measures. With the bearing's
// impedance B(s) = k_y + kappa C(s) (k_y + kappa (kp + kd s) for PD) and the
// pedestal's P(s) = m s^2 + c s + k, the pedestal's equation P q = B (p - q) gives
// q = B / (B + P) p, and the rotor sees the series impedance
//   Z(s) = B P / (B + P) = rho B,  rho = P / (B + P),
// on the diagonal of T(lambda) at the bearing's DOF (T stays n x n, complex
// symmetric, band), with dZ/dg = rho^2 dB/dg. The pedestal adds its two
// eigenvalues (q, q') to the closed loop. m -> 0, k -> infinity: the rigid support
// (but an undamped pedestal under a controller that rolls off keeps a mode at
// Re lambda ~ 0: give it its damping).
// Its natural frequency sqrt(k / m) is at most 1e8 rad/s (kMaxPedestalRatio =
// k / m [1/s^2]).
constexpr double kMaxPedestalRatio = 1e16;
struct Pedestal {
  double mass = 0.0;       // m [kg], > 0 when present
  double stiffness = 0.0;  // k [N/m], > 0
  double damping = 0.0;    // c [N s/m], >= 0
  bool present() const { return mass > 0.0; }
};

// Radial AMB at a node, linearized (eq. 4-1): force = k_i i + k_y y.
struct Bearing {
  Index node;
  double position_stiffness;  // k_y [N/m], negative for an AMB
  double kappa;               // k_i k_s k_c [N/m per unit gain]
  Pedestal pedestal{};        // none (mass 0): the bearing is fixed to ground
};

// A passive support at a node (plain bearing, seal, damper; or an applied
// destabilizing cross-coupling, API 617 Level I), fixed to ground or on a pedestal
// (Pedestal, with B(s) = (k - j k_yz) + (c - j c_yz) s): isotropic, with skew-symmetric
// cross-coupling k_zy = -k_yz, c_zy = -c_yz. Its force on the rotor,
//   f_y = -(k y + k_yz z + c y' + c_yz z'),  f_z = -(-k_yz y + k z - c_yz y' + c z'),
// is in complex coordinates f_y + j f_z = -(k - j k_yz) p - (c - j c_yz) p': one
// complex stiffness and damping on the diagonal of K and D at the node's
// displacement DOF (T(lambda) stays complex symmetric). k_yz > 0 drives forward
// whirl (Im lambda > 0) unstable.
struct Support {
  Index node;
  double stiffness = 0.0;        // k [N/m]
  double damping = 0.0;          // c [N s/m]
  double cross_stiffness = 0.0;  // k_yz = -k_zy [N/m]
  double cross_damping = 0.0;    // c_yz = -c_zy [N s/m]
  Pedestal pedestal{};           // none (mass 0): the support is fixed to ground
  Complex complex_stiffness() const { return {stiffness, -cross_stiffness}; }
  Complex complex_damping() const { return {damping, -cross_damping}; }
  bool cross_coupled() const { return cross_stiffness != 0.0 || cross_damping != 0.0; }
};

// The diagonal terms at displacement DOFs, at given gains: bearing b's
// k_y + kappa kp and kappa kd first (k_y and 0 for a controlled rotor), then each
// support's complex stiffness and damping (several may share a DOF: they add).
struct NodeTerms {
  std::vector<Index> dof;
  VectorXcd k, c;
};

struct RotorSpec {
  std::vector<BeamElement> elements;  // element e joins nodes e and e + 1
  std::vector<RigidBody> bodies;      // disks and rings
  std::vector<Bearing> bearings;      // bearing b is gain index b
  std::vector<Support> supports;      // passive supports (no gains)
  bool rotary_inertia = true;         // Rayleigh (true) or Euler-Bernoulli beam
  bool shear = false;                 // Timoshenko shear correction
  // Cc = eta Kc (eta [s]) + sum_e (alpha_e M_e + beta_e K_e) (BeamElement)
  double structural_damping = 0.0;
  // Empty: the paper's PD bearings. Else one per bearing (controller.hpp).
  std::vector<Controller> controllers;
};

class Rotor {
 public:
  // Validates the spec (InvalidArgument naming the field) and assembles.
  explicit Rotor(RotorSpec spec);

  Index n_nodes() const { return static_cast<Index>(m_spec.elements.size()) + 1; }
  Index n_dof() const { return 2 * n_nodes(); }
  Index n_bearings() const { return static_cast<Index>(m_spec.bearings.size()); }
  // True if the bearings have controllers (controller.hpp); gains then include ki.
  bool controlled() const { return !m_spec.controllers.empty(); }
  // True if T(lambda) has rational terms at the bearings: a controlled rotor, or
  // one with a bearing on a pedestal. Its K and D then hold k_y only (not at a
  // pedestal's bearing: there k_y is in Z), and every bearing adds its term of
  // controller_terms() (kappa (kp + kd s) for a PD bearing), its gains acting
  // through it.
  bool rational() const { return m_rational; }
  bool on_pedestal(Index b) const { return m_spec.bearings[b].pedestal.present(); }
  // Pedestals under bearings and supports.
  Index n_pedestals() const { return m_n_pedestals; }
  // The rational terms of T (controller_terms()): one per bearing, then one per
  // support on a pedestal; term i acts at (term_dof(i), term_sensor_dof(i)).
  Index n_terms() const {
    return n_bearings() + static_cast<Index>(m_pedestal_supports.size());
  }
  Index term_dof(Index i) const {
    return i < n_bearings() ? bearing_dof(i) : 2 * term_support(i).node;
  }
  Index term_sensor_dof(Index i) const {
    return i < n_bearings() ? sensor_dof(i) : 2 * term_support(i).node;
  }
  // The support of term i >= n_bearings().
  const Support& term_support(Index i) const {
    return m_spec.supports[static_cast<std::size_t>(
        m_pedestal_supports[static_cast<std::size_t>(i - n_bearings())])];
  }
  // Length of the gain vector: 2 per bearing, or 3 per bearing plus the free
  // corners of a controlled rotor.
  Index n_gains() const {
    return (controlled() ? 3 : 2) * n_bearings() + static_cast<Index>(m_corners.size());
  }
  // The bearing whose controller gain (or free corner) m is.
  Index gain_bearing(Index m) const {
    const Index nb = n_bearings(), ng = (controlled() ? 3 : 2) * nb;
    return m < ng ? m % nb : m_corners[static_cast<std::size_t>(m - ng)].bearing;
  }
  const RotorSpec& spec() const { return m_spec; }

  const SymBand& mass() const { return m_M; }
  const SymBand& structural_damping() const { return m_C; }
  const SymBand& gyroscopic() const { return m_G; }
  const SymBand& structural_stiffness() const { return m_K; }
  // The bands by diagonals: stiffness_diagonals()(j, d) = Kc(j + d, j) (0 past
  // the end), each diagonal contiguous. The products of a residual (refine.cpp),
  // Kc u compensated, run along these, vectorized.
  const MatrixXd& stiffness_diagonals() const { return m_K_diagonals; }
  // Cc's, Mc's and G's the same way (structural damping proportional to
  // stiffness, eta Kc, cancels in Cc u as Kc u does).
  const MatrixXd& damping_diagonals() const { return m_C_diagonals; }
  const MatrixXd& mass_diagonals() const { return m_M_diagonals; }
  const MatrixXd& gyroscopic_diagonals() const { return m_G_diagonals; }
  // Infinity norms of Mc, Cc, G, Kc (computed once).
  struct BandNorms {
    double M, C, G, K;
  };
  const BandNorms& norms() const { return m_norms; }

  // DOF index of bearing b's displacement.
  Index bearing_dof(Index b) const { return 2 * m_spec.bearings[b].node; }
  // DOF its controller measures: the sensor's node (a controlled rotor with a
  // sensor beside the actuator), else the bearing's.
  Index sensor_dof(Index b) const {
    return controlled() && m_spec.controllers[b].sensor_node >= 0
               ? 2 * m_spec.controllers[b].sensor_node
               : bearing_dof(b);
  }
  // False if a sensor is beside its actuator: T(lambda) is then not symmetric
  // (kappa C(lambda) at (actuator, sensor)), and modes need left eigenvectors.
  bool symmetric() const { return m_symmetric; }
  // Throws InvalidArgument unless gains has n_gains() finite entries (free corners
  // > 0).
  void check_gains(const Eigen::Ref<const VectorXd>& gains) const;
  // Equivalent bearing stiffness k_y + kappa kp [N/m] and damping kappa kd [N s/m]
  // (k_y and 0 for a rational rotor: its gains act through controller_terms(); 0
  // and 0 for a bearing on a pedestal: its k_y is in Z).
  VectorXd bearing_stiffness(const Eigen::Ref<const VectorXd>& gains) const;
  VectorXd bearing_damping(const Eigen::Ref<const VectorXd>& gains) const;
  // The bearings' and supports' diagonal terms of K and D (NodeTerms; checked gains).
  NodeTerms node_terms(const Eigen::Ref<const VectorXd>& gains) const;
  // True if a support is cross-coupled: K and D are then not real symmetric
  // positive (semi-)definite plus -j Omega G, and the energy argument is void.
  bool cross_coupled() const { return m_cross_coupled; }
  // This rotor with `extra` supports added (validated; the assembled matrices are
  // shared by value, not rebuilt: O(n) copy), e.g. an applied cross-coupling Q.
  Rotor with_supports(const std::vector<Support>& extra) const;
  // Each bearing's term of T(lambda) of a rational rotor at s and the gains, with
  // its first two s-derivatives: kappa_b C_b(s), or Z_b(s) of its pedestal
  // (Pedestal); then each support on a pedestal's Z; `out` is resized to n_terms()
  // (left empty if the rotor is not rational). Unchecked gains (the callers check
  // them once).
  void controller_terms(const Eigen::Ref<const VectorXd>& gains, Complex s,
                        std::vector<Jet>& out) const;
  // d(term_b)/d(gain m) at s and the gains with its s-derivative (d2 NaN for a
  // corner), b = gain_bearing(m) (rational).
  Jet controller_gain_term(Index m, Complex s,
                           const Eigen::Ref<const VectorXd>& gains) const;
  // dC_b/dkp, dC_b/dkd, dC_b/dki at s and the gains (without kappa; rational
  // rotors; a PD bearing: 1, s, 0), with `corners` the derivatives by bearing b's
  // free corners. With `of_term`, the derivatives of term_b / kappa_b instead
  // (rho_b^2 dC_b/dg on a pedestal, Pedestal).
  ControllerBasis controller_basis(Index b, Complex s,
                                   const Eigen::Ref<const VectorXd>& gains,
                                   bool corners = false, bool of_term = false) const;
  // The controller's output per unit rotor displacement at the bearing: C_b(s), or
  // C_b(s) rho_b(s) on a pedestal (it measures p - q = rho p). `basis`, if given,
  // is bearing b's controller_basis(b, s, gains, corners) and is turned into the
  // gain derivatives of this output (on a pedestal d(C rho)/dg = phi rho (P +
  // k_y) / (B + P), phi = dC/dg).
  Jet controller_output(Index b, Complex s, const Eigen::Ref<const VectorXd>& gains,
                        ControllerBasis* basis = nullptr) const;
  // kappa_b C_b(s) (kappa_b (kp + kd s) for PD) with its s-derivatives.
  Jet controller_force(Index b, Complex s,
                       const Eigen::Ref<const VectorXd>& gains) const;
  // The bearing's impedance B_b(s) = k_y + kappa C_b(s) and its pedestal's P_b(s)
  // = m s^2 + c s + k (Pedestal; bearings on a pedestal).
  Jet bearing_impedance(Index b, Complex s,
                        const Eigen::Ref<const VectorXd>& gains) const;
  Jet pedestal_impedance(Index b, Complex s) const;
  // B(s) and P(s) of rational term i on a pedestal (a bearing b < n_bearings() on
  // one, then the supports on pedestals): the bearing's impedance (or the support's
  // k + c s, complex with its cross-coupling) between its node and the pedestal,
  // and the pedestal's m s^2 + c s + k.
  struct PedestalImpedances {
    Jet B, P;
  };
  PedestalImpedances pedestal_impedances(Index i, Complex s,
                                         const Eigen::Ref<const VectorXd>& gains) const;
  // rho_i(s) = P / (B + P) of rational term i (a bearing b < n_bearings(), then the
  // supports on pedestals): the relative displacement p - q per unit p at its node;
  // 1 for a bearing without a pedestal.
  Jet pedestal_factor(Index i, Complex s,
                      const Eigen::Ref<const VectorXd>& gains) const;
  // dC_b/d(gain m) from bearing b = gain_bearing(m)'s basis (with its corners).
  const Jet& basis_term(const ControllerBasis& cb, Index m) const;
  // Number of closed-loop eigenvalues at the gains: 2 n_dof plus the controller
  // states of a controlled rotor (controller_realization()), plus 2 per pedestal.
  Index n_modes(const Eigen::Ref<const VectorXd>& gains) const;
  // The controller realization of bearing b at the gains (rational rotors; a PD
  // bearing: d0 = kp, d1 = kd, no state).
  Realization controller_realization(Index b,
                                     const Eigen::Ref<const VectorXd>& gains) const;

  // True if K = Kc + Kb(kp) is positive definite and C = Cc + Cb(kd) positive
  // semi-definite. Then no mode grows, at any speed: for an eigenpair (lambda, u),
  // d/dt (p'^* M p' + p^* K p) = -2 p'^* C p' (the gyroscopic term -j Omega G,
  // G real symmetric, does no work), so
  //   Re lambda = -|lambda|^2 u^* C u / (|lambda|^2 u^* M u + u^* K u) <= 0,
  // with equality only for a mode that C does not damp (a node at every bearing
  // and no structural damping). This holds for the model class of this core
  // (symmetric M, C, G, K; collocated, decentralized PD bearings; passive supports
  // with k >= 0, c >= 0 add to K and C, a cross damping c_yz to the skew part of
  // D as the gyroscopic term does); controller states or a cross stiffness k_yz
  // (circulatory) need an eigenvalue test instead: false for a rational rotor
  // (controllers or pedestals) or a support with k_yz != 0.
  bool energy_stable(const Eigen::Ref<const VectorXd>& gains) const;
  // K = Kc + Kb(kp) positive definite: then lambda = 0 is no eigenvalue (the
  // rotor is held in every direction). Proven from the structure when every
  // bearing stiffness k_y + kappa kp is >= 0 and two of them are > 0 (resolved
  // above the round-off of k_y + kappa kp): Kc is positive semi-definite with the
  // rigid motions as null space, which two held nodes exclude (any mesh size, O(nb));
  // a passive support's k counts as a bearing's. For a cross-coupled rotor the same
  // holds for the Hermitian part of K (then v^* K v has a positive real part, so K
  // is still nonsingular).
  // Else certified in floating point (band Cholesky of K scaled to a unit
  // diagonal, and its smallest eigenvalue by inverse iteration 100x above the
  // factor's backward error). False also when K is too close to singular to tell,
  // and for a rational rotor (not decided here).
  bool stiffness_positive_definite(const Eigen::Ref<const VectorXd>& gains) const;

  // Dense system matrices of eq. 2-11 at spin speed `omega` [rad/s] and gains
  // (for a controlled rotor without the controllers: k_y only).
  MatrixXd M() const;
  MatrixXcd D(double omega, const Eigen::Ref<const VectorXd>& gains) const;
  MatrixXcd K(const Eigen::Ref<const VectorXd>& gains) const;
  // (DOF, value) of the only nonzero of dK/dk_m (m < nb) or dD/dk_m (m >= nb).
  Index gain_dof(Index m) const;
  double gain_derivative(Index m) const;

 private:
  RotorSpec m_spec;
  SymBand m_M, m_C, m_G, m_K;
  BandNorms m_norms{};
  MatrixXd m_K_diagonals, m_C_diagonals;  // stiffness_ and damping_diagonals()
  MatrixXd m_M_diagonals, m_G_diagonals;  // mass_ and gyroscopic_diagonals()
  std::vector<FilterTransfer> m_filters;  // F_b(s) of each bearing (controlled)
  struct Corner {
    Index bearing, local;  // Controller::free[local] of the bearing
  };
  std::vector<Corner> m_corners;      // gain 3 nb + i is m_corners[i]
  std::vector<Index> m_first_corner;  // gain index of bearing b's first free corner
  std::vector<Index> m_pedestal_supports;  // the supports on pedestals
  void count_pedestals();
  bool m_symmetric = true;
  bool m_cross_coupled = false;
  bool m_rational = false;
  Index m_n_pedestals = 0;
};

}  // namespace ambopt
