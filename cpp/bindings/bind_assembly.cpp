#include <cmath>
#include <sstream>
#include <tuple>
#include <vector>

#include "ambopt/assembly.hpp"
#include "pybind.hpp"

using namespace ambopt;

namespace {

using RowMatrix =
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

Index as_node(double v, const char* what, Index row) {
  if (!std::isfinite(v) || v != std::floor(v)) {
    std::ostringstream msg;
    msg << what << " row " << row << ": node must be an integer, got " << v;
    throw InvalidArgument(msg.str());
  }
  return static_cast<Index>(v);
}

// One bearing's controller from Python: (derivative_filter [rad/s], factors,
// sensor_node, free corners), each factor (A, b, c, d), each free corner
// (factor, nominal_hz) (controller.hpp).
using FactorTuple = std::tuple<MatrixXd, VectorXd, VectorXd, double>;
using CornerTuple = std::tuple<Index, double>;
using ControllerTuple =
    std::tuple<double, std::vector<FactorTuple>, Index, std::vector<CornerTuple>>;

void check_bearing_index(const Rotor& r, Index b) {
  if (b < 0 || b >= r.n_bearings()) throw InvalidArgument("bearing index out of range");
}

void check_support_shape(const Eigen::Ref<const RowMatrix>& supports) {
  if (supports.size() && supports.cols() != 5 && supports.cols() != 8) {
    std::ostringstream msg;
    msg << "supports must have 5 or 8 columns [node, k, c, k_yz, c_yz, (pedestal "
           "mass, stiffness, damping)], got shape ("
        << supports.rows() << ", " << supports.cols() << ")";
    throw InvalidArgument(msg.str());
  }
}

std::vector<Support> support_list(const Eigen::Ref<const RowMatrix>& supports) {
  std::vector<Support> out;
  for (Index i = 0; i < supports.rows(); ++i) {
    const auto r = supports.row(i);
    Support sp{as_node(r(0), "supports", i), r(1), r(2), r(3), r(4)};
    if (supports.cols() == 8) sp.pedestal = Pedestal{r(5), r(6), r(7)};
    out.push_back(sp);
  }
  return out;
}

Rotor make_rotor(const Eigen::Ref<const RowMatrix>& elements,
                 const Eigen::Ref<const RowMatrix>& bodies,
                 const Eigen::Ref<const RowMatrix>& bearings, bool rotary_inertia,
                 bool shear, double structural_damping,
                 const std::vector<ControllerTuple>& controllers,
                 const Eigen::Ref<const RowMatrix>& supports) {
  if (elements.cols() != 6 && elements.cols() != 8 && elements.cols() != 10) {
    std::ostringstream msg;
    msg << "elements must have 6, 8 or 10 columns [length, ro, ri, E, rho, G, "
           "(ro_end, ri_end, (alpha, beta))], got shape ("
        << elements.rows() << ", " << elements.cols() << ")";
    throw InvalidArgument(msg.str());
  }
  require_shape("bodies", bodies.rows(), bodies.cols(), bodies.rows(), 4);
  if (bearings.size() && bearings.cols() != 3 && bearings.cols() != 6) {
    std::ostringstream msg;
    msg << "bearings must have 3 or 6 columns [node, k_y, kappa, (pedestal mass, "
           "stiffness, damping)], got shape ("
        << bearings.rows() << ", " << bearings.cols() << ")";
    throw InvalidArgument(msg.str());
  }
  check_support_shape(supports);
  RotorSpec spec;
  for (Index i = 0; i < elements.rows(); ++i) {
    const auto r = elements.row(i);
    BeamElement e{r(0), r(1), r(2), r(3), r(4), r(5)};
    if (elements.cols() >= 8) {  // a conical element: its radii at node b
      e.outer_radius_end = r(6);
      e.inner_radius_end = r(7);
    }
    if (elements.cols() == 10) {  // proportional damping alpha [1/s], beta [s]
      e.mass_damping = r(8);
      e.stiffness_damping = r(9);
    }
    spec.elements.push_back(e);
  }
  for (Index i = 0; i < bodies.rows(); ++i) {
    const auto r = bodies.row(i);
    spec.bodies.push_back(RigidBody{as_node(r(0), "bodies", i), r(1), r(2), r(3)});
  }
  for (Index i = 0; i < bearings.rows(); ++i) {
    const auto r = bearings.row(i);
    Bearing b{as_node(r(0), "bearings", i), r(1), r(2)};
    if (bearings.cols() == 6) b.pedestal = Pedestal{r(3), r(4), r(5)};
    spec.bearings.push_back(b);
  }
  if (supports.size()) spec.supports = support_list(supports);
  spec.rotary_inertia = rotary_inertia;
  spec.shear = shear;
  spec.structural_damping = structural_damping;
  for (const auto& [w_d, factors, sensor_node, free] : controllers) {
    Controller c{w_d, {}, sensor_node, {}};
    for (const auto& [A, b, cc, d] : factors) c.factors.push_back(Factor{A, b, cc, d});
    for (const auto& [factor, hz] : free) c.free.push_back(FreeCorner{factor, hz});
    spec.controllers.push_back(std::move(c));
  }
  return Rotor(std::move(spec));
}

}  // namespace

void bind_assembly(py::module_& m) {
  m.attr("MAX_PEDESTAL_RATIO") = kMaxPedestalRatio;  // k / m [1/s^2] of a pedestal
  py::class_<Rotor>(
      m, "Rotor", "Assembled rotor-bearing FE model (DOF 2i: p, 2i+1: slope of node i)")
      .def(
          py::init(&make_rotor), "elements"_a, "bodies"_a, "bearings"_a,
          "rotary_inertia"_a = true, "shear"_a = false, "structural_damping"_a = 0.0,
          "controllers"_a = std::vector<ControllerTuple>{},
          "supports"_a = RowMatrix(0, 5),
          "elements: (n, 6) [length, ro, ri, E, rho, G] or (n, 8) [.., ro_end, ri_end] "
          "(conical); bodies: (m, 4) [node, mass, "
          "Ip, Id]; bearings: (b, 3) [node, k_y, kappa] or (b, 6) [.., pedestal mass, "
          "stiffness, damping] (mass 0: none); controllers: empty (PD "
          "bearings) or one (derivative_filter [rad/s], [(A, b, c, d), ...]) per "
          "bearing: F(s) = product of c (sI - A)^-1 b + d; sensor node (-1: the "
          "bearing's); free corners [(factor, nominal_hz), ...] (factor -1: the "
          "derivative filter), parameters after the ki's (controller.hpp); "
          "supports: (s, 5) [node, k, c, k_yz, c_yz] passive isotropic supports "
          "with skew-symmetric cross-coupling (assembly.hpp Support), or (s, 8) "
          "[.., pedestal mass, stiffness, damping] (mass 0: none)")
      .def_property_readonly("n_nodes", &Rotor::n_nodes)
      .def_property_readonly("n_dof", &Rotor::n_dof)
      .def_property_readonly("n_bearings", &Rotor::n_bearings)
      .def_property_readonly("n_gains", &Rotor::n_gains)
      .def_property_readonly("controlled", &Rotor::controlled)
      .def_property_readonly("cross_coupled", &Rotor::cross_coupled,
                             "true if a passive support is cross-coupled")
      .def(
          "with_supports",
          [](const Rotor& r, const Eigen::Ref<const RowMatrix>& supports) {
            check_support_shape(supports);
            return r.with_supports(support_list(supports));
          },
          "supports"_a,
          "this rotor with more passive supports (s, 5) [node, k, c, k_yz, c_yz] "
          "(or (s, 8) with pedestals), "
          "the assembly reused")
      .def_property_readonly("symmetric", &Rotor::symmetric,
                             "false if a sensor is beside its actuator")
      .def_property_readonly("sensor_dofs",
                             [](const Rotor& r) {
                               Eigen::VectorXi d(r.n_bearings());
                               for (Index b = 0; b < r.n_bearings(); ++b)
                                 d(b) = static_cast<int>(r.sensor_dof(b));
                               return d;
                             })
      .def("n_modes", &Rotor::n_modes, "gains"_a,
           "number of closed-loop eigenvalues at the gains (2 n_dof + controller "
           "states)")
      .def(
          "controller_transfer",
          [](const Rotor& r, Index b, const VectorXd& gains, Complex s) {
            r.check_gains(gains);
            if (!r.rational()) throw InvalidArgument("the rotor has no controllers");
            check_bearing_index(r, b);
            const Jet t = r.controller_force(b, s, gains);
            return py::make_tuple(t.value, t.d1, t.d2);
          },
          "bearing"_a, "gains"_a, "s"_a,
          "kappa_b C_b(s) and its first two s-derivatives (controlled rotors, or "
          "kappa_b (kp + kd s) of a PD rotor with a pedestal)")
      .def(
          "bearing_term",
          [](const Rotor& r, Index b, const VectorXd& gains, Complex s) {
            r.check_gains(gains);
            if (!r.rational()) throw InvalidArgument("the rotor has no rational terms");
            check_bearing_index(r, b);
            std::vector<Jet> z;
            r.controller_terms(gains, s, z);
            const Jet& t = z[static_cast<std::size_t>(b)];
            return py::make_tuple(t.value, t.d1, t.d2);
          },
          "bearing"_a, "gains"_a, "s"_a,
          "bearing b's term of T(s) (kappa_b C_b(s), or Z_b(s) = B P / (B + P) on a "
          "pedestal) and its first two s-derivatives (rational rotors)")
      .def(
          "pedestal_factor",
          [](const Rotor& r, Index i, const VectorXd& gains, Complex s) {
            r.check_gains(gains);
            if (i < 0 || i >= r.n_terms())
              throw InvalidArgument("term index out of range");
            return r.pedestal_factor(i, s, gains).value;
          },
          "term"_a, "gains"_a, "s"_a,
          "rho_i(s) = P / (B + P): the relative displacement p - q per unit rotor "
          "displacement p of term i (bearing i, then the supports on pedestals in "
          "order; 1 for a bearing without one)")
      .def_property_readonly("rational", &Rotor::rational,
                             "true if T(lambda) has rational terms (controllers or "
                             "pedestals)")
      .def_property_readonly("n_pedestals", &Rotor::n_pedestals)
      .def(
          "controller_gain_term",
          [](const Rotor& r, Index m, const VectorXd& gains, Complex s) {
            r.check_gains(gains);
            if (!r.rational()) throw InvalidArgument("the rotor has no controllers");
            const Jet t = r.controller_gain_term(m, s, gains);
            return py::make_tuple(t.value, t.d1);
          },
          "gain"_a, "gains"_a, "s"_a,
          "d(term_b)/d(gain m) at s and its s-derivative, b the gain's bearing "
          "(rational rotors; a free corner per Hz)")
      .def(
          "controller_realization",
          [](const Rotor& r, Index b, const VectorXd& gains) {
            r.check_gains(gains);
            if (!r.rational()) throw InvalidArgument("the rotor has no controllers");
            check_bearing_index(r, b);
            const Realization z = r.controller_realization(b, gains);
            return py::make_tuple(z.A, z.b, z.c, z.d0, z.d1);
          },
          "bearing"_a, "gains"_a,
          "(A, b, c, d0, d1): x' = A x + b p, v = c x + d0 p + d1 p' realizes C_b(s) "
          "at the gains (controlled rotors)")
      .def_property_readonly("bandwidth",
                             [](const Rotor& r) { return r.mass().bandwidth(); })
      .def_property_readonly("bearing_dofs",
                             [](const Rotor& r) {
                               Eigen::VectorXi d(r.n_bearings());
                               for (Index b = 0; b < r.n_bearings(); ++b)
                                 d(b) = static_cast<int>(r.bearing_dof(b));
                               return d;
                             })
      .def("M", &Rotor::M, "mass matrix Mc (dense)")
      .def(
          "G", [](const Rotor& r) { return r.gyroscopic().dense(); },
          "gyroscopic matrix G (dense)")
      .def(
          "Kc", [](const Rotor& r) { return r.structural_stiffness().dense(); },
          "structural stiffness Kc (dense)")
      .def(
          "Cc", [](const Rotor& r) { return r.structural_damping().dense(); },
          "structural damping Cc (dense)")
      .def(
          "band",
          [](const Rotor& r, const std::string& which) -> MatrixXd {
            if (which == "M") return r.mass().data();
            if (which == "G") return r.gyroscopic().data();
            if (which == "Kc") return r.structural_stiffness().data();
            if (which == "Cc") return r.structural_damping().data();
            throw InvalidArgument("which must be one of 'M', 'G', 'Kc', 'Cc', got '" +
                                  which + "'");
          },
          "which"_a, "lower symmetric band storage: band[i - j, j] = A[i, j]")
      .def("D", &Rotor::D, "omega"_a, "gains"_a,
           "D = Cc + Cb(kd) - j omega G (eq. 2-11), omega in rad/s")
      .def("K", &Rotor::K, "gains"_a, "K = Kc + Kb(kp) (eq. 2-11)")
      .def("bearing_stiffness", &Rotor::bearing_stiffness, "gains"_a)
      .def("energy_stable", &Rotor::energy_stable, "gains"_a,
           "K positive definite and C positive semi-definite: no mode grows")
      .def("bearing_damping", &Rotor::bearing_damping, "gains"_a)
      .def("gain_dof", &Rotor::gain_dof, "m"_a)
      .def("gain_derivative", &Rotor::gain_derivative, "m"_a);

  m.def(
      "beam_matrices",
      [](double length, double ro, double ri, double E, double rho, double G,
         bool rotary_inertia, bool shear) {
        const BeamElement e{length, ro, ri, E, rho, G};
        validate(e);
        const BeamMatrices bm = beam_matrices(e, rotary_inertia, shear);
        return py::make_tuple(MatrixXd(bm.mass), MatrixXd(bm.gyro),
                              MatrixXd(bm.stiffness));
      },
      "length"_a, "outer_radius"_a, "inner_radius"_a, "youngs_modulus"_a, "density"_a,
      "shear_modulus"_a, "rotary_inertia"_a = true, "shear"_a = false,
      "(mass, gyro, stiffness) 4x4 matrices of one element, DOF [p_a, phi_a, p_b, "
      "phi_b]");
  m.def(
      "ring_body",
      [](double ro, double ri, double length, double density) {
        const RigidBody b = ring_body(0, ro, ri, length, density);
        return py::make_tuple(b.mass, b.polar, b.diametral);
      },
      "outer_radius"_a, "inner_radius"_a, "length"_a, "density"_a,
      "(mass, polar, diametral) of a rigid ring about its centre");
  m.def("hollow_shear_coefficient", &hollow_shear_coefficient, "outer_radius"_a,
        "inner_radius"_a, "poisson"_a);
}
