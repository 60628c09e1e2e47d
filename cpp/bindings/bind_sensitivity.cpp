#include "ambopt/sensitivity.hpp"
#include "pybind.hpp"

using namespace ambopt;

void bind_sensitivity(py::module_& m) {
  py::class_<Continuation>(m, "Continuation", "Eigenpairs continued (continue_modes)")
      .def_readonly("values", &Continuation::values)
      .def_readonly("vectors", &Continuation::vectors)
      .def_readonly("left", &Continuation::left,
                    "left vectors (a sensor beside its actuator; else empty)")
      .def_readonly("status", &Continuation::status, "ModeStatus per mode, as int")
      .def_property_readonly(
          "ok",
          [](const Continuation& c) -> Eigen::Array<bool, Eigen::Dynamic, 1> {
            return c.status.array() == code(ModeStatus::ok);
          },
          "per mode: status is ModeStatus.ok")
      .def_readonly("steps", &Continuation::steps, "substeps used per mode");
  m.def(
      "eigenpair_sensitivities",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         const Eigen::Ref<const VectorXcd>& values,
         const Eigen::Ref<const MatrixXcd>& U, bool with_speed) {
        require_shape("U", U.rows(), U.cols(), rotor.n_dof(), values.size());
        rotor.check_gains(gains);
        const Index p = rotor.n_gains() + (with_speed ? 1 : 0);
        MatrixXcd dlam(values.size(), p);
        std::vector<MatrixXcd> du;
        {
          py::gil_scoped_release release;  // pure C++ on converted arguments
          for (Index k = 0; k < values.size(); ++k) {
            const EigenpairSensitivity s = eigenpair_sensitivity(
                rotor, omega, gains, values(k), U.col(k), with_speed);
            dlam.row(k) = s.dlambda.transpose();
            du.push_back(s.du);
          }
        }
        return py::make_tuple(dlam, du);
      },
      "rotor"_a, "omega"_a, "gains"_a, "values"_a, "U"_a, "with_speed"_a = false,
      "(dlambda (modes, params), [du (n, params) per mode]) by eq. 2-23; params are "
      "the gains, then d/dOmega [per rad/s] with with_speed");
  m.def(
      "continue_modes",
      [](const Rotor& rotor, double omega0, const Eigen::Ref<const VectorXd>& gains0,
         const Eigen::Ref<const VectorXcd>& values0,
         const Eigen::Ref<const MatrixXcd>& U0, double omega1,
         const Eigen::Ref<const VectorXd>& gains1, int max_halvings) {
        py::gil_scoped_release release;  // pure C++ on converted arguments
        return continue_modes(rotor, omega0, gains0, values0, U0, omega1, gains1,
                              max_halvings);
      },
      "rotor"_a, "omega0"_a, "gains0"_a, "values0"_a, "U0"_a, "omega1"_a, "gains1"_a,
      "max_halvings"_a = 4, "Continuation (values, vectors, status, steps)");
}
