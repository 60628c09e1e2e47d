#include "ambopt/assembly.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <sstream>
#include <string>
#include <utility>

namespace ambopt {

SymBand::SymBand(Index size, Index bandwidth)
    : m_data(MatrixXd::Zero(bandwidth + 1, size)) {}

void SymBand::add(Index i, Index j, double v) {
  if (i < j) std::swap(i, j);
  m_data(i - j, j) += v;
}

double SymBand::infinity_norm() const {
  const Index n = size(), bw = bandwidth();
  double best = 0.0;
  for (Index i = 0; i < n; ++i) {
    double row = 0.0;
    for (Index j = std::max<Index>(0, i - bw); j <= std::min(n - 1, i + bw); ++j) {
      row += std::abs((*this)(i, j));
    }
    best = std::max(best, row);
  }
  return best;
}

MatrixXd SymBand::dense() const {
  const Index n = size();
  MatrixXd A = MatrixXd::Zero(n, n);
  for (Index j = 0; j < n; ++j) {
    for (Index d = 0; d <= bandwidth() && j + d < n; ++d) {
      A(j + d, j) = m_data(d, j);
      A(j, j + d) = m_data(d, j);
    }
  }
  return A;
}

namespace {

constexpr Index kBandwidth = 3;  // two nodes of 2 DOF per element

// A pedestal given (any value nonzero) must have mass, stiffness in (0, 1e14] and
// damping in [0, 1e14]; `msg` holds the owner's name ("bearing 0 ").
void validate(const Pedestal& pd, std::ostringstream& msg) {
  if (pd.mass == 0.0 && pd.stiffness == 0.0 && pd.damping == 0.0) return;
  const std::pair<const char*, double> values[] = {{"mass [kg]", pd.mass},
                                                   {"stiffness [N/m]", pd.stiffness}};
  for (const auto& [name, v] : values) {
    if (!(std::isfinite(v) && v > 0.0 && v <= 1e14)) {
      msg << "pedestal " << name << " must be in (0, 1e14], got " << v;
      throw InvalidArgument(msg.str());
    }
  }
  if (!(std::isfinite(pd.damping) && pd.damping >= 0.0 && pd.damping <= 1e14)) {
    msg << "pedestal damping [N s/m] must be in [0, 1e14], got " << pd.damping;
    throw InvalidArgument(msg.str());
  }
  // (a pedestal mode far above the rotor's, |lambda| ~ 1e10 rad/s, takes the
  // dense solve's accuracy from the low modes: it is a rigid support)
  if (!(pd.stiffness / pd.mass <= kMaxPedestalRatio)) {
    msg << "pedestal stiffness / mass must be <= " << kMaxPedestalRatio
        << " 1/s^2 (natural frequency <= 1e8 rad/s), got " << pd.stiffness / pd.mass
        << ": a pedestal this light and stiff is a rigid support (leave it out)";
    throw InvalidArgument(msg.str());
  }
}

void validate_spec(const RotorSpec& spec) {
  if (spec.elements.empty()) {
    throw InvalidArgument("the rotor needs at least one shaft element, got 0");
  }
  for (const auto& e : spec.elements) validate(e);
  const Index n_nodes = static_cast<Index>(spec.elements.size()) + 1;
  for (const auto& b : spec.bodies) validate(b, n_nodes);
  for (std::size_t i = 0; i < spec.bearings.size(); ++i) {
    const Bearing& b = spec.bearings[i];
    std::ostringstream msg;
    if (b.node < 0 || b.node >= n_nodes) {
      msg << "bearing " << i << " node must be in [0, " << n_nodes - 1 << "], got "
          << b.node;
      throw InvalidArgument(msg.str());
    }
    if (!std::isfinite(b.position_stiffness)) {
      msg << "bearing " << i << " position_stiffness must be finite, got "
          << b.position_stiffness;
      throw InvalidArgument(msg.str());
    }
    if (!(std::isfinite(b.kappa) && b.kappa > 0.0)) {
      msg << "bearing " << i << " kappa (k_i k_s k_c) must be finite and > 0, got "
          << b.kappa;
      throw InvalidArgument(msg.str());
    }
    const Pedestal& pd = b.pedestal;
    {
      std::ostringstream owner;
      owner << "bearing " << i << " ";
      validate(pd, owner);
    }
    if (pd.present()) {
      if (i < spec.controllers.size() && spec.controllers[i].sensor_node != -1 &&
          spec.controllers[i].sensor_node != b.node) {
        msg << "bearing " << i << " is on a pedestal: its sensor must be at its own "
            << "node " << b.node << " (a sensor beside the actuator on a pedestal is "
            << "not supported), got sensor_node " << spec.controllers[i].sensor_node;
        throw InvalidArgument(msg.str());
      }
    }
    for (std::size_t k = 0; k < i; ++k) {
      if (spec.bearings[k].node == b.node) {
        msg << "bearings " << k << " and " << i << " are both at node " << b.node;
        throw InvalidArgument(msg.str());
      }
    }
  }
  for (std::size_t i = 0; i < spec.supports.size(); ++i) {
    const Support& sp = spec.supports[i];
    std::ostringstream msg;
    msg << "support " << i << " ";
    if (sp.node < 0 || sp.node >= n_nodes) {
      msg << "node must be in [0, " << n_nodes - 1 << "], got " << sp.node;
      throw InvalidArgument(msg.str());
    }
    const std::pair<const char*, double> values[] = {
        {"stiffness [N/m]", sp.stiffness},
        {"cross_stiffness [N/m]", sp.cross_stiffness},
        {"cross_damping [N s/m]", sp.cross_damping}};
    for (const auto& [name, v] : values) {
      if (!(std::isfinite(v) && std::abs(v) <= 1e14)) {
        msg << name << " must be finite with |value| <= 1e14, got " << v;
        throw InvalidArgument(msg.str());
      }
    }
    if (!(std::isfinite(sp.damping) && sp.damping >= 0.0 && sp.damping <= 1e14)) {
      msg << "damping must be in [0, 1e14] [N s/m], got " << sp.damping;
      throw InvalidArgument(msg.str());
    }
    validate(sp.pedestal, msg);
  }
  if (!spec.controllers.empty()) {
    if (spec.controllers.size() != spec.bearings.size()) {
      std::ostringstream msg;
      msg << "controllers must be empty or one per bearing (" << spec.bearings.size()
          << "), got " << spec.controllers.size();
      throw InvalidArgument(msg.str());
    }
    for (std::size_t i = 0; i < spec.controllers.size(); ++i) {
      const std::string where = "bearing " + std::to_string(i) + " controller";
      validate(spec.controllers[i], where.c_str());
      const Index s = spec.controllers[i].sensor_node;
      if (s != -1 && (s < 0 || s >= n_nodes)) {
        std::ostringstream msg;
        msg << where << ": sensor_node must be -1 (the bearing's) or in [0, "
            << n_nodes - 1 << "], got " << s;
        throw InvalidArgument(msg.str());
      }
    }
  }
  if (!(std::isfinite(spec.structural_damping) && spec.structural_damping >= 0.0)) {
    std::ostringstream msg;
    msg << "structural_damping must be finite and >= 0 [s], got "
        << spec.structural_damping;
    throw InvalidArgument(msg.str());
  }
}

}  // namespace

Rotor::Rotor(RotorSpec spec) : m_spec(std::move(spec)) {
  validate_spec(m_spec);
  const Index n = n_dof();
  m_M = SymBand(n, kBandwidth);
  m_G = SymBand(n, kBandwidth);
  m_K = SymBand(n, kBandwidth);
  m_C = SymBand(n, kBandwidth);
  for (Index e = 0; e < static_cast<Index>(m_spec.elements.size()); ++e) {
    const BeamMatrices em =
        beam_matrices(m_spec.elements[e], m_spec.rotary_inertia, m_spec.shear);
    const Index first = 2 * e;  // [p_e, phi_e, p_e+1, phi_e+1]
    for (Index a = 0; a < 4; ++a) {
      for (Index b = 0; b <= a; ++b) {
        m_M.add(first + a, first + b, em.mass(a, b));
        m_G.add(first + a, first + b, em.gyro(a, b));
        m_K.add(first + a, first + b, em.stiffness(a, b));
      }
    }
    const BeamElement& el = m_spec.elements[e];
    if (el.mass_damping > 0.0 || el.stiffness_damping > 0.0) {
      // proportional damping of the element: alpha M_e + beta K_e
      for (Index a = 0; a < 4; ++a) {
        for (Index b = 0; b <= a; ++b)
          m_C.add(first + a, first + b,
                  el.mass_damping * em.mass(a, b) +
                      el.stiffness_damping * em.stiffness(a, b));
      }
    }
  }
  for (const RigidBody& body : m_spec.bodies) {
    m_M.add(2 * body.node, 2 * body.node, body.mass);
    m_M.add(2 * body.node + 1, 2 * body.node + 1, body.diametral);
    m_G.add(2 * body.node + 1, 2 * body.node + 1, body.polar);
  }
  const std::pair<const char*, const SymBand*> parts[] = {
      {"mass", &m_M}, {"gyroscopic", &m_G}, {"stiffness", &m_K}};
  for (const auto& [name, band] : parts) {
    if (!band->data().allFinite()) {
      throw InvalidArgument(std::string("the assembled ") + name +
                            " matrix is not finite: a model value (length, radius, "
                            "modulus, density, mass or inertia) is too large or too "
                            "small for double precision");
    }
  }
  if (m_spec.structural_damping > 0.0) {
    for (Index j = 0; j < n; ++j) {
      for (Index d = 0; d <= kBandwidth && j + d < n; ++d) {
        m_C.add(j + d, j, m_spec.structural_damping * m_K(j + d, j));
      }
    }
  }
  if (!m_C.data().allFinite()) {
    throw InvalidArgument(
        "the structural damping matrix overflows: structural_damping, or an "
        "element's mass_damping or stiffness_damping, is too large");
  }
  m_norms = BandNorms{m_M.infinity_norm(), m_C.infinity_norm(), m_G.infinity_norm(),
                      m_K.infinity_norm()};
  const auto diagonals = [n](const SymBand& A) {
    MatrixXd D = MatrixXd::Zero(n, A.bandwidth() + 1);
    for (Index d = 0; d <= A.bandwidth(); ++d)
      for (Index j = 0; j + d < n; ++j) D(j, d) = A.data()(d, j);
    return D;
  };
  m_K_diagonals = diagonals(m_K);
  m_C_diagonals = diagonals(m_C);
  m_M_diagonals = diagonals(m_M);
  m_G_diagonals = diagonals(m_G);
  const Index n_pid = 3 * n_bearings();
  for (std::size_t b = 0; b < m_spec.controllers.size(); ++b) {
    const Controller& c = m_spec.controllers[b];
    const Index first = n_pid + static_cast<Index>(m_corners.size());
    m_first_corner.push_back(first);
    m_filters.emplace_back(c, first);
    for (std::size_t i = 0; i < c.free.size(); ++i)
      m_corners.push_back(Corner{static_cast<Index>(b), static_cast<Index>(i)});
  }
  for (const Support& sp : m_spec.supports) m_cross_coupled |= sp.cross_coupled();
  count_pedestals();
  for (Index b = 0; b < n_bearings(); ++b)
    if (sensor_dof(b) != bearing_dof(b)) m_symmetric = false;
}

void Rotor::count_pedestals() {
  m_n_pedestals = 0;
  m_pedestal_supports.clear();
  for (const Bearing& b : m_spec.bearings)
    m_n_pedestals += b.pedestal.present() ? 1 : 0;
  for (std::size_t i = 0; i < m_spec.supports.size(); ++i) {
    if (!m_spec.supports[i].pedestal.present()) continue;
    m_pedestal_supports.push_back(static_cast<Index>(i));
    ++m_n_pedestals;
  }
  m_rational = controlled() || m_n_pedestals > 0;
}

void Rotor::check_gains(const Eigen::Ref<const VectorXd>& gains) const {
  if (gains.size() != n_gains()) {
    std::ostringstream msg;
    msg << "gains must have " << n_gains() << " entries [kp_1..kp_" << n_bearings()
        << ", kd_1..kd_" << n_bearings();
    if (controlled()) msg << ", ki_1..ki_" << n_bearings();
    if (!m_corners.empty()) msg << ", " << m_corners.size() << " free corners [Hz]";
    msg << "], got " << gains.size();
    throw InvalidArgument(msg.str());
  }
  require_finite("gains", gains.data(), gains.size());
  const Index n_pid = 3 * n_bearings();
  for (std::size_t i = 0; i < m_corners.size(); ++i) {
    const Index m = n_pid + static_cast<Index>(i);
    if (!(gains(m) > 0.0)) {
      std::ostringstream msg;
      msg << "gains[" << m << "] is a free corner of bearing "
          << m_corners[i].bearing + 1 << "'s controller: it must be > 0 [Hz], got "
          << gains(m);
      throw InvalidArgument(msg.str());
    }
  }
}

VectorXd Rotor::bearing_stiffness(const Eigen::Ref<const VectorXd>& gains) const {
  check_gains(gains);
  VectorXd k(n_bearings());
  for (Index b = 0; b < n_bearings(); ++b) {
    const Bearing& brg = m_spec.bearings[b];
    k(b) = on_pedestal(b)
               ? 0.0
               : brg.position_stiffness + (rational() ? 0.0 : brg.kappa * gains(b));
  }
  return k;
}

namespace {
// P(s) = m s^2 + c s + k of a pedestal, with its derivatives.
Jet pedestal_jet(const Pedestal& pd, Complex s) {
  return Jet{pd.mass * s * s + pd.damping * s + pd.stiffness,
             2.0 * pd.mass * s + pd.damping, 2.0 * pd.mass};
}
// A passive support's (k - j k_yz) + (c - j c_yz) s, with its derivatives.
Jet support_jet(const Support& sp, Complex s) {
  return Jet{sp.complex_stiffness() + sp.complex_damping() * s, sp.complex_damping(),
             0.0};
}
}  // namespace

void Rotor::controller_terms(const Eigen::Ref<const VectorXd>& gains, Complex s,
                             std::vector<Jet>& out) const {
  out.clear();
  if (!rational()) return;
  const Index nb = n_bearings();
  out.resize(static_cast<std::size_t>(n_terms()));
  for (Index b = 0; b < nb; ++b) {
    if (on_pedestal(b)) {  // Z = B P / (B + P)
      const Jet B = bearing_impedance(b, s, gains), P = pedestal_impedance(b, s);
      out[b] = (B * P) / (B + P);
    } else {
      out[b] = controller_force(b, s, gains);
    }
  }
  for (Index i = nb; i < n_terms(); ++i) {  // supports on pedestals
    const Support& sp = term_support(i);
    out[static_cast<std::size_t>(i)] =
        support_jet(sp, s) * pedestal_factor(i, s, gains);
  }
}

Rotor::PedestalImpedances Rotor::pedestal_impedances(
    Index i, Complex s, const Eigen::Ref<const VectorXd>& gains) const {
  if (i < n_bearings())
    return {bearing_impedance(i, s, gains), pedestal_impedance(i, s)};
  const Support& sp = term_support(i);
  return {support_jet(sp, s), pedestal_jet(sp.pedestal, s)};
}

Jet Rotor::pedestal_factor(Index i, Complex s,
                           const Eigen::Ref<const VectorXd>& gains) const {
  if (i < n_bearings() && !on_pedestal(i)) return Jet{1.0, 0.0, 0.0};
  const PedestalImpedances z = pedestal_impedances(i, s, gains);
  return z.P / (z.B + z.P);
}

Jet Rotor::controller_force(Index b, Complex s,
                            const Eigen::Ref<const VectorXd>& gains) const {
  const Index nb = n_bearings();
  const double ki = controlled() ? gains(2 * nb + b) : 0.0;
  const Jet c = controller_basis(b, s, gains).combine(gains(b), gains(nb + b), ki);
  return m_spec.bearings[b].kappa * c;
}

Jet Rotor::bearing_impedance(Index b, Complex s,
                             const Eigen::Ref<const VectorXd>& gains) const {
  const Jet kc = controller_force(b, s, gains);
  return Jet{m_spec.bearings[b].position_stiffness + kc.value, kc.d1, kc.d2};
}

Jet Rotor::pedestal_impedance(Index b, Complex s) const {
  return pedestal_jet(m_spec.bearings[b].pedestal, s);
}

Jet Rotor::controller_gain_term(Index m, Complex s,
                                const Eigen::Ref<const VectorXd>& gains) const {
  gain_dof(m);  // range check
  const Index b = gain_bearing(m);
  const ControllerBasis basis =
      controller_basis(b, s, gains, m >= 3 * n_bearings(), true);
  const Jet& phi = basis_term(basis, m);
  const double kappa = m_spec.bearings[b].kappa;
  return Jet{kappa * phi.value, kappa * phi.d1, kappa * phi.d2};
}

namespace {
// Every entry of the basis times the jet f.
void scale_basis(ControllerBasis& cb, const Jet& f) {
  cb.kp = cb.kp * f;
  cb.kd = cb.kd * f;
  cb.ki = cb.ki * f;
  for (Jet& c : cb.corners) c = c * f;
}
}  // namespace

ControllerBasis Rotor::controller_basis(Index b, Complex s,
                                        const Eigen::Ref<const VectorXd>& gains,
                                        bool corners, bool of_term) const {
  const Index nb = n_bearings();
  const std::size_t i = static_cast<std::size_t>(b);
  ControllerBasis cb;
  if (controlled()) {
    cb = ambopt::controller_basis(m_spec.controllers[i], m_filters[i], s, gains,
                                  m_first_corner[i], gains(b), gains(nb + b),
                                  gains(2 * nb + b), corners);
  } else {  // the paper's PD law C = kp + kd s
    cb.kp = Jet{1.0, 0.0, 0.0};
    cb.kd = Jet{s, 1.0, 0.0};
  }
  if (of_term && on_pedestal(b)) {  // dZ/dg = rho^2 dB/dg (Pedestal)
    const Jet rho = pedestal_factor(b, s, gains);
    scale_basis(cb, rho * rho);
  }
  return cb;
}

Jet Rotor::controller_output(Index b, Complex s,
                             const Eigen::Ref<const VectorXd>& gains,
                             ControllerBasis* basis) const {
  const Index nb = n_bearings();
  const double ki = controlled() ? gains(2 * nb + b) : 0.0;
  const ControllerBasis own = basis ? ControllerBasis() : controller_basis(b, s, gains);
  const ControllerBasis& cb = basis ? *basis : own;
  const Jet c = cb.combine(gains(b), gains(nb + b), ki);
  if (!on_pedestal(b)) return c;
  const Jet B = bearing_impedance(b, s, gains), P = pedestal_impedance(b, s);
  const Jet S = B + P;
  const Jet rho = P / S;
  // d(C rho)/dg = phi rho (1 - kappa C / S) = phi rho (P + k_y) / S
  if (basis) {
    const Jet ky{m_spec.bearings[b].position_stiffness, 0.0, 0.0};
    scale_basis(*basis, rho * ((P + ky) / S));
  }
  return c * rho;
}

const Jet& Rotor::basis_term(const ControllerBasis& cb, Index m) const {
  const Index nb = n_bearings();
  if (m < nb) return cb.kp;
  if (m < 2 * nb) return cb.kd;
  if (m < 3 * nb) return cb.ki;
  return cb.corners[static_cast<std::size_t>(
      m_corners[static_cast<std::size_t>(m - 3 * nb)].local)];
}

Index Rotor::n_modes(const Eigen::Ref<const VectorXd>& gains) const {
  check_gains(gains);
  Index m = 2 * n_dof() + 2 * n_pedestals();  // (bearings' and supports')
  if (controlled()) {
    for (Index b = 0; b < n_bearings(); ++b)
      m += controller_realization(b, gains).A.rows();
  }
  return m;
}

Realization Rotor::controller_realization(
    Index b, const Eigen::Ref<const VectorXd>& gains) const {
  const Index nb = n_bearings();
  const std::size_t i = static_cast<std::size_t>(b);
  if (!controlled()) return realize(Controller{}, gains(b), gains(nb + b), 0.0);
  return realize(at_corners(m_spec.controllers[i], gains, m_first_corner[i]), gains(b),
                 gains(nb + b), gains(2 * nb + b));
}

Rotor Rotor::with_supports(const std::vector<Support>& extra) const {
  RotorSpec spec;  // validated alone: the rest of the spec already was
  spec.elements = m_spec.elements;
  spec.supports = extra;
  validate_spec(spec);
  Rotor out(*this);
  for (const Support& sp : extra) {
    out.m_spec.supports.push_back(sp);
    out.m_cross_coupled |= sp.cross_coupled();
  }
  out.count_pedestals();
  return out;
}

NodeTerms Rotor::node_terms(const Eigen::Ref<const VectorXd>& gains) const {
  const VectorXd kb = bearing_stiffness(gains), cb = bearing_damping(gains);
  const Index nb = n_bearings(), ns = static_cast<Index>(m_spec.supports.size());
  NodeTerms t{std::vector<Index>(static_cast<std::size_t>(nb + ns)), VectorXcd(nb + ns),
              VectorXcd(nb + ns)};
  for (Index b = 0; b < nb; ++b) {
    t.dof[static_cast<std::size_t>(b)] = bearing_dof(b);
    t.k(b) = kb(b);
    t.c(b) = cb(b);
  }
  for (Index i = 0; i < ns; ++i) {
    const Support& sp = m_spec.supports[static_cast<std::size_t>(i)];
    t.dof[static_cast<std::size_t>(nb + i)] = 2 * sp.node;
    // (on a pedestal: in controller_terms() instead)
    t.k(nb + i) = sp.pedestal.present() ? Complex(0.0) : sp.complex_stiffness();
    t.c(nb + i) = sp.pedestal.present() ? Complex(0.0) : sp.complex_damping();
  }
  return t;
}

bool Rotor::energy_stable(const Eigen::Ref<const VectorXd>& gains) const {
  if (rational()) return false;  // the energy argument needs a static PD law
  // Circulatory forces (k_yz) do work; a skew-symmetric damping (c_yz) does not:
  // in complex coordinates it is -j c_yz at the DOF, like -j Omega G, and
  // u^* (-j c_yz e e^T) u is imaginary.
  for (const Support& sp : m_spec.supports)
    if (sp.cross_stiffness != 0.0) return false;
  const VectorXd c = bearing_damping(gains);
  if (m_spec.structural_damping < 0.0 || (c.size() && c.minCoeff() < 0.0)) return false;
  return stiffness_positive_definite(gains);
}

bool Rotor::stiffness_positive_definite(const Eigen::Ref<const VectorXd>& gains) const {
  if (rational()) return false;
  const VectorXd k = bearing_stiffness(gains);
  // Proven from the structure (any mesh size): Kc = sum_e P_e^T K_e P_e with every
  // beam element's K_e positive semi-definite (E I > 0, shear factor >= 0) with
  // the element's rigid motions as its null space, so on the connected shaft
  // v^T Kc v = 0 only for a rigid motion of the whole rotor, p(x) = a + b x. Then
  // v^T K v = v^T Kc v + sum_b k_b |v_b|^2 > 0 for v != 0 if every k_b >= 0 and
  // two bearings (at distinct nodes, as the model requires) have k_b > 0: a + b x
  // vanishing at two points is zero. A k_b counts as > 0 only if it is resolved
  // against the terms it is the difference of (k_y < 0 and kappa kp), 1e3 eps
  // above their size: not the round-off left of a cancellation.
  constexpr double eps = std::numeric_limits<double>::epsilon();
  // Held nodes are counted once each (two terms at one node do not stop a tilt
  // about it).
  std::vector<Index> held;
  const auto hold = [&held](Index node) {
    if (std::find(held.begin(), held.end(), node) == held.end()) held.push_back(node);
  };
  bool structural = true;
  for (Index b = 0; b < n_bearings(); ++b) {
    const Bearing& brg = m_spec.bearings[b];
    const double size =
        std::abs(brg.position_stiffness) + std::abs(brg.kappa * gains(b));
    if (!(k(b) >= 0.0)) structural = false;
    if (k(b) > 1e3 * eps * size) hold(brg.node);
  }
  for (const Support& sp : m_spec.supports) {  // the real part (Hermitian part of K)
    if (sp.stiffness < 0.0) structural = false;
    if (sp.stiffness > 0.0) hold(sp.node);
  }
  const Index restrained = static_cast<Index>(held.size());
  if (structural && restrained >= 2) return true;
  // Otherwise decided numerically:
  // K = Kc + diag(k_y + kappa kp), scaled to a unit diagonal (S K S, S =
  // diag(K_jj)^(-1/2): the same definiteness, without the units of displacement
  // and slope DOFs), factored by band Cholesky S K S = L L^T. A factor that runs to
  // completion is exact for S K S + E with ||E||_2 <= (bw + 1)(2 bw + 1) eps
  // (Higham, Thm 10.3, |L||L^T| <= 1 entrywise in a band), so positive pivots
  // alone do not certify K: a singular K (a free rotor) can factor. K is certified
  // only if its smallest eigenvalue, estimated by inverse iteration with the
  // factor, exceeds that bound 100-fold (a test that fine meshes fail: their
  // scaled K has eigenvalues far below it however firmly the bearings hold).
  const Index n = n_dof(), bw = m_K.bandwidth();
  MatrixXd L = m_K.data();  // L(d, j) = K(j + d, j), overwritten by the factor
  for (Index b = 0; b < n_bearings(); ++b) L(0, bearing_dof(b)) += k(b);
  for (const Support& sp : m_spec.supports) L(0, 2 * sp.node) += sp.stiffness;
  VectorXd scale(n);
  for (Index j = 0; j < n; ++j) {
    if (!(L(0, j) > 0.0)) return false;  // a diagonal entry <= 0: not definite
    scale(j) = 1.0 / std::sqrt(L(0, j));
  }
  for (Index j = 0; j < n; ++j) {
    for (Index d = 0; d <= bw && j + d < n; ++d) L(d, j) *= scale(j) * scale(j + d);
  }
  for (Index j = 0; j < n; ++j) {
    double pivot = L(0, j);
    for (Index p = std::max<Index>(0, j - bw); p < j; ++p)
      pivot -= L(j - p, p) * L(j - p, p);
    if (!(pivot > 0.0)) return false;
    pivot = std::sqrt(pivot);
    L(0, j) = pivot;
    for (Index i = j + 1; i <= std::min(n - 1, j + bw); ++i) {
      double v = L(i - j, j);
      for (Index p = std::max<Index>(0, i - bw); p < j; ++p)
        v -= L(i - p, p) * L(j - p, p);
      L(i - j, j) = v / pivot;
    }
  }
  // Inverse iteration x <- (L L^T)^-1 x / ||.||: ||(L L^T)^-1 x|| -> 1 / lambda_min
  // (from below, so the estimate of lambda_min errs high: hence the margin).
  VectorXd x(n);
  for (Index j = 0; j < n; ++j) x(j) = 1.3 + std::sin(0.7 * static_cast<double>(j));
  x.normalize();
  double growth = 0.0;
  for (int it = 0; it < 8; ++it) {
    for (Index j = 0; j < n; ++j) {  // L y = x
      double v = x(j);
      for (Index p = std::max<Index>(0, j - bw); p < j; ++p) v -= L(j - p, p) * x(p);
      x(j) = v / L(0, j);
    }
    for (Index j = n - 1; j >= 0; --j) {  // L^T z = y
      double v = x(j);
      for (Index i = j + 1; i <= std::min(n - 1, j + bw); ++i) v -= L(i - j, j) * x(i);
      x(j) = v / L(0, j);
    }
    growth = x.norm();
    if (!std::isfinite(growth)) return false;
    x /= growth;
  }
  const double bound = static_cast<double>((bw + 1) * (2 * bw + 1)) * eps;
  return 1.0 / growth > 100.0 * bound;
}

VectorXd Rotor::bearing_damping(const Eigen::Ref<const VectorXd>& gains) const {
  check_gains(gains);
  VectorXd c(n_bearings());
  for (Index b = 0; b < n_bearings(); ++b) {
    c(b) = rational() ? 0.0 : m_spec.bearings[b].kappa * gains(n_bearings() + b);
  }
  return c;
}

MatrixXd Rotor::M() const { return m_M.dense(); }

MatrixXcd Rotor::D(double omega, const Eigen::Ref<const VectorXd>& gains) const {
  if (!std::isfinite(omega)) {
    throw InvalidArgument("speed must be finite");
  }
  const NodeTerms t = node_terms(gains);
  // D = Cc + Cb - j Omega G (eq. 2-11), with the supports' damping
  MatrixXcd D = m_C.dense().cast<Complex>() - Complex(0.0, omega) * m_G.dense();
  for (std::size_t i = 0; i < t.dof.size(); ++i) D(t.dof[i], t.dof[i]) += t.c(i);
  if (!D.allFinite()) {
    throw InvalidArgument("D = Cc + Cb - j Omega G overflows: speed or kd too large");
  }
  return D;
}

MatrixXcd Rotor::K(const Eigen::Ref<const VectorXd>& gains) const {
  const NodeTerms t = node_terms(gains);
  MatrixXcd K = m_K.dense().cast<Complex>();
  for (std::size_t i = 0; i < t.dof.size(); ++i) K(t.dof[i], t.dof[i]) += t.k(i);
  if (!K.allFinite()) throw InvalidArgument("K = Kc + Kb overflows: kp too large");
  return K;
}

Index Rotor::gain_dof(Index m) const {
  if (m < 0 || m >= n_gains()) {
    std::ostringstream msg;
    msg << "gain index must be in [0, " << n_gains() - 1 << "], got " << m;
    throw InvalidArgument(msg.str());
  }
  return bearing_dof(gain_bearing(m));
}

double Rotor::gain_derivative(Index m) const {
  gain_dof(m);  // range check
  return m_spec.bearings[m % n_bearings()].kappa;
}

}  // namespace ambopt
