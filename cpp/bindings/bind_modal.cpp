#include <cmath>

#include "ambopt/arnoldi.hpp"
#include "ambopt/modal.hpp"
#include "ambopt/refine.hpp"
#include "pybind.hpp"

using namespace ambopt;

void bind_modal(py::module_& m) {
  m.attr("MAX_DENSE_DOF") = kMaxDenseDof;  // the full (dense) eigen-solve's limit
  m.attr("MAX_DENSE_CHECK_DOF") = kMaxDenseCheckDof;  // stability_margin's dense path
  py::class_<ModalSolution>(m, "ModalSolution",
                            "Modes of the rotor at one speed and gains, in label order "
                            "(rotor_modes)")
      .def_readonly("values", &ModalSolution::values, "lambda [rad/s]")
      .def_readonly(
          "left", &ModalSolution::left,
          "left eigenvectors w (w^T T' u = 1) of a rotor with a sensor beside "
          "its actuator; else empty (w = u)")
      .def_readonly("vectors", &ModalSolution::vectors,
                    "u, columns, normalized by eq. 2-13 (empty without vectors)")
      .def_readonly("whirl", &ModalSolution::whirl, "-1 B, +1 F, 0 non-oscillating")
      .def_readonly("number", &ModalSolution::number, "mode number within its whirl")
      .def_readonly("max_real", &ModalSolution::max_real,
                    "largest Re lambda of all modes [1/s] (NaN when not computed)");
  m.def(
      "solve_quadratic",
      [](const Eigen::Ref<const MatrixXd>& M, const Eigen::Ref<const MatrixXcd>& D,
         const Eigen::Ref<const MatrixXcd>& K, bool vectors) {
        QuadraticEigen qe;
        {
          // Pure Eigen work on arguments already converted: safe without the GIL.
          py::gil_scoped_release release;
          qe = solve_quadratic(M, D, K, vectors);
        }
        return py::make_tuple(qe.values, qe.vectors);
      },
      "M"_a, "D"_a, "K"_a, "vectors"_a = true,
      "all eigenpairs of (lambda^2 M + lambda D + K) u = 0 (eq. 2-12), unsorted, "
      "vectors not normalized");
  m.def(
      "solve_closed_loop",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         bool vectors) {
        QuadraticEigen qe;
        {
          py::gil_scoped_release release;
          qe = solve_closed_loop(rotor, omega, gains, vectors);
        }
        return py::make_tuple(qe.values, qe.vectors);
      },
      "rotor"_a, "omega"_a, "gains"_a, "vectors"_a = true,
      "all 2 n + n_x eigenvalues of the closed loop (controller states included), "
      "unsorted, with the rotor parts of the eigenvectors (not normalized)");
  m.def(
      "controller_share",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         Complex lambda, const Eigen::Ref<const VectorXcd>& u) {
        rotor.check_gains(gains);
        require_shape("u", u.rows(), u.cols(), rotor.n_dof(), 1);
        return controller_share(rotor, omega, gains, lambda, u);
      },
      "rotor"_a, "omega"_a, "gains"_a, "value"_a, "u"_a,
      "the controller states' participation in a mode (0 .. 1; > 0.5: a C mode)");
  m.def(
      "controller_modes",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         const Eigen::Ref<const VectorXcd>& values,
         const Eigen::Ref<const MatrixXcd>& U, const Eigen::Ref<const MatrixXcd>& W) {
        rotor.check_gains(gains);
        require_shape("vectors", U.rows(), U.cols(), rotor.n_dof(), values.size());
        if (W.size()) require_shape("left", W.rows(), W.cols(), U.rows(), U.cols());
        std::vector<bool> mask(static_cast<std::size_t>(values.size()), false);
        for (Index k = 0; k < values.size(); ++k) {
          const VectorXcd w = W.size() ? VectorXcd(W.col(k)) : VectorXcd(U.col(k));
          mask[static_cast<std::size_t>(k)] =
              controller_share(rotor, omega, gains, values(k), U.col(k), &w) >
              kControllerShare;
        }
        return mask;
      },
      "rotor"_a, "omega"_a, "gains"_a, "values"_a, "vectors"_a, "left"_a = MatrixXcd(),
      "which of the normalized modes (columns) are controller modes (all False "
      "without controllers): the label_modes mask");
  m.def(
      "normalize_modes",
      [](const Eigen::Ref<const MatrixXd>& M, const Eigen::Ref<const MatrixXcd>& D,
         const Eigen::Ref<const VectorXcd>& values, MatrixXcd U) {
        require_shape("D", D.rows(), D.cols(), M.rows(), M.rows());
        require_shape("M", M.rows(), M.cols(), M.rows(), M.rows());
        normalize_modes(M, D, values, U);
        return U;
      },
      "M"_a, "D"_a, "values"_a, "U"_a, "u^T (2 lambda M + D) u = 1 (eq. 2-13)");
  m.def(
      "label_modes",
      [](const Eigen::Ref<const VectorXcd>& values,
         const std::vector<bool>& controller) {
        const ModeLabels l = label_modes(values, controller);
        return py::make_tuple(l.whirl, l.number, l.order);
      },
      "values"_a, "controller"_a = std::vector<bool>{},
      "(whirl, number, order): whirl -1 B, +1 F, 0 non-oscillating, 2 controller");
  m.def(
      "rotor_modes",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         bool vectors, Index max_modes) {
        py::gil_scoped_release release;  // pure C++ on converted arguments
        return rotor_modes(rotor, omega, gains, vectors, max_modes);
      },
      "rotor"_a, "omega"_a, "gains"_a, "vectors"_a = true, "max_modes"_a = -1,
      "ModalSolution in label order at omega [rad/s]; only the lowest max_modes "
      "when max_modes >= 0");
  m.def(
      "arnoldi_modes",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         Index n_modes, double shift) {
        rotor.check_gains(gains);
        if (!std::isfinite(shift)) throw InvalidArgument("shift must be finite");
        LowModes low;
        {
          py::gil_scoped_release release;
          low = lowest_modes_arnoldi(rotor, omega, gains, n_modes, shift);
        }
        return py::make_tuple(low.values, low.vectors, low.ok);
      },
      "rotor"_a, "omega"_a, "gains"_a, "n_modes"_a, "shift"_a = 0.0,
      "(values, vectors, ok): unrefined lowest modes by shift-invert Arnoldi about "
      "the shift [rad/s]");
  py::class_<ModesWithin>(m, "ModesWithin",
                          "The closed loop's eigenvalues within a radius of a "
                          "center (modes_within)")
      .def_readonly("values", &ModesWithin::values,
                    "lambda [rad/s] with |lambda - center| <= radius, unrefined, "
                    "by |lambda - center|")
      .def_readonly("vectors", &ModesWithin::vectors, "u, not normalized")
      .def_readonly("beyond", &ModesWithin::beyond,
                    "the converged Ritz values outside the radius [rad/s]")
      .def_readonly("center", &ModesWithin::center, "[rad/s]")
      .def_readonly("radius", &ModesWithin::radius, "[rad/s]")
      .def_readonly("max_real", &ModesWithin::max_real,
                    "largest Re lambda of values [1/s] (-inf: none; NaN: not ok)")
      .def_readonly("ok", &ModesWithin::ok,
                    "false: Arnoldi could not certify the set (or no operator)");
  m.def(
      "modes_within",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         Complex center, double radius) {
        rotor.check_gains(gains);
        if (!std::isfinite(omega)) throw InvalidArgument("omega must be finite");
        py::gil_scoped_release release;
        return modes_within(rotor, omega, gains, center, radius);
      },
      "rotor"_a, "omega"_a, "gains"_a, "center"_a, "radius"_a,
      "ModesWithin: every eigenvalue of the closed loop with |lambda - center| <= "
      "radius [rad/s], by shift-invert Arnoldi about the center (unrefined)");
  m.def(
      "stability_radius",
      [](const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains, double floor) {
        rotor.check_gains(gains);
        if (!(floor >= 0.0) || !std::isfinite(floor))
          throw InvalidArgument("floor must be finite and >= 0");
        return stability_radius(rotor, gains, floor);
      },
      "rotor"_a, "gains"_a, "floor"_a = 0.0,
      "max(floor, 2 x the largest |pole| of the controllers) [rad/s]");
  py::class_<StabilityMargin>(m, "StabilityMargin",
                              "The full model's stability margin (stability_margin)")
      .def_readonly("max_real", &StabilityMargin::max_real,
                    "largest Re lambda of the modes looked at [1/s]")
      .def_readonly("radius", &StabilityMargin::radius,
                    "the band looked at, |Im lambda| <= radius [rad/s] (inf: all "
                    "modes, dense)")
      .def_readonly("values", &StabilityMargin::values,
                    "beyond the dense limit: the refined modes found (empty: dense)");
  m.def(
      "stability_margin",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         double floor, bool krylov) {
        rotor.check_gains(gains);
        if (!std::isfinite(omega)) throw InvalidArgument("omega must be finite");
        if (!(floor >= 0.0) || !std::isfinite(floor))
          throw InvalidArgument("floor must be finite and >= 0");
        py::gil_scoped_release release;
        return stability_margin(rotor, omega, gains, floor, krylov);
      },
      "rotor"_a, "omega"_a, "gains"_a, "floor"_a = 0.0, "krylov"_a = false,
      "StabilityMargin: the largest Re lambda of all modes (dense) or, beyond the "
      "dense limit, of those with |lambda| <= stability_radius(floor)");
  m.def(
      "sweep_speeds",
      [](const Rotor& rotor, const Eigen::Ref<const VectorXd>& omegas,
         const Eigen::Ref<const VectorXd>& gains) {
        SpeedSweep s;
        {
          py::gil_scoped_release release;  // pure C++ on converted arguments
          s = sweep_speeds(rotor, omegas, gains);
        }
        return py::make_tuple(s.values, s.whirl, s.number);
      },
      "rotor"_a, "omegas"_a, "gains"_a,
      "(values, whirl, number), each (n_speeds, n_modes), in label order");
  m.def(
      "null_vector",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         Complex lambda) -> py::object {
        rotor.check_gains(gains);
        VectorXcd u;
        if (!null_vector(rotor, omega, gains, lambda, u)) return py::none();
        return py::cast(u);
      },
      "rotor"_a, "omega"_a, "gains"_a, "lam"_a,
      "null vector of P(lam) from the bordered band system, or None");
  m.def(
      "refine_mode",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         Complex lambda, VectorXcd u, int max_iter) {
        rotor.check_gains(gains);
        if (max_iter < 1) throw InvalidArgument("max_iter must be >= 1");
        const RefineStatus st = refine_mode(rotor, omega, gains, lambda, u, max_iter);
        return py::make_tuple(lambda, u, st.converged, st.iterations, st.residual);
      },
      "rotor"_a, "omega"_a, "gains"_a, "lam"_a, "u"_a, "max_iter"_a = 8,
      "Newton refinement (eq. 2-12, 2-13): (lam, u, converged, iterations, residual)");
}
