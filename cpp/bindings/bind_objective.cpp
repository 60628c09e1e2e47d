#include "ambopt/objective.hpp"
#include "ambopt/parallel.hpp"
#include "ambopt/sensitivity.hpp"
#include "pybind.hpp"

using namespace ambopt;

void bind_objective(py::module_& m) {
  // A Python enum.IntEnum, so that it compares with the int status arrays.
  py::native_enum<ModeStatus>(m, "ModeStatus", "enum.IntEnum",
                              "Outcome of a mode's Newton correction or continuation")
      .value("ok", ModeStatus::ok)
      .value("not_converged", ModeStatus::not_converged)
      .value("collision", ModeStatus::collision, "ended on another mode's eigenvalue")
      .finalize();
  py::class_<TrackedModes>(m, "TrackedModes",
                           "Retained eigenpairs with their sensitivities at one point "
                           "(parameters: the gains, then Omega [rad/s])")
      .def_readonly("omega", &TrackedModes::omega)
      .def_readonly("gains", &TrackedModes::gains)
      .def_readonly("values", &TrackedModes::values)
      .def_readonly("vectors", &TrackedModes::vectors)
      .def_readonly("dvalues", &TrackedModes::dvalues)
      .def_readonly("dvectors", &TrackedModes::dvectors)
      .def_readonly(
          "left", &TrackedModes::left,
          "left vectors (a sensor beside its actuator; else empty: = vectors)")
      .def_readonly("dleft", &TrackedModes::dleft)
      .def_readonly("status", &TrackedModes::status, "ModeStatus per mode, as int")
      .def_property_readonly(
          "ok",
          [](const TrackedModes& t) -> Eigen::Array<bool, Eigen::Dynamic, 1> {
            return t.status.array() == code(ModeStatus::ok);
          },
          "per mode: status is ModeStatus.ok")
      .def_readonly("steps", &TrackedModes::steps)
      .def_readonly("iterations", &TrackedModes::iterations)
      .def_readonly("with_speed", &TrackedModes::with_speed)
      .def(py::pickle(  // to ship start modes to the workers of a distributed sweep
          [](const TrackedModes& t) {
            return py::make_tuple(t.omega, t.gains, t.values, t.vectors, t.dvalues,
                                  t.dvectors, t.status, t.steps, t.iterations,
                                  t.with_speed, t.left, t.dleft);
          },
          [](const py::tuple& s) {
            if (s.size() != 12) throw InvalidArgument("TrackedModes: bad pickle state");
            TrackedModes t;
            t.omega = s[0].cast<double>();
            t.gains = s[1].cast<VectorXd>();
            t.values = s[2].cast<VectorXcd>();
            t.vectors = s[3].cast<MatrixXcd>();
            t.dvalues = s[4].cast<MatrixXcd>();
            t.dvectors = s[5].cast<MatrixXcd>();
            t.status = s[6].cast<VectorXi>();
            t.steps = s[7].cast<VectorXi>();
            t.iterations = s[8].cast<VectorXi>();
            t.with_speed = s[9].cast<bool>();
            t.left = s[10].cast<MatrixXcd>();
            t.dleft = s[11].cast<MatrixXcd>();
            return t;
          }));
  py::class_<CostValue>(m, "CostValue", "J and its gradient (performance_index)")
      .def_readonly("J", &CostValue::J, "inf if a retained mode is unstable")
      .def_readonly("gradient", &CostValue::gradient,
                    "dJ/dk in gain order (empty if not requested or J inf)")
      .def_readonly("max_real", &CostValue::max_real,
                    "largest Re lambda of the retained modes [1/s]")
      .def_readonly("unstable_mode", &CostValue::unstable_mode,
                    "the retained mode with the largest Re lambda >= 0, or -1");
  py::class_<BatchResult>(m, "BatchResult", "One point of evaluate_batch")
      .def_readonly("modes", &BatchResult::modes, "the continued TrackedModes")
      .def_readonly("cost", &BatchResult::cost,
                    "CostValue (J NaN: the continuation failed, fall back)")
      .def_readonly("certified", &BatchResult::certified,
                    "Rotor.energy_stable at the point's gains")
      .def_readonly("error", &BatchResult::error, "the message if the point threw");
  m.def(
      "correct_modes",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         const Eigen::Ref<const VectorXcd>& values,
         const Eigen::Ref<const MatrixXcd>& U, bool with_speed) {
        py::gil_scoped_release release;  // pure C++ on converted arguments
        return correct_modes(rotor, omega, gains, values, U, with_speed);
      },
      "rotor"_a, "omega"_a, "gains"_a, "values"_a, "U"_a, "with_speed"_a = true,
      "Newton-corrected eigenpairs with their sensitivities (status 0 ok)");
  m.def(
      "track_modes",
      [](const Rotor& rotor, const TrackedModes& start, double omega,
         const Eigen::Ref<const VectorXd>& gains, int max_halvings, bool keep_speed,
         int threads) {
        check_threads(threads);
        py::gil_scoped_release release;
        return track_modes(rotor, start, omega, gains, max_halvings, keep_speed,
                           threads);
      },
      "rotor"_a, "start"_a, "omega"_a, "gains"_a, "max_halvings"_a = 4,
      "keep_speed"_a = true, "threads"_a = 1,
      "Continue TrackedModes to a new speed [rad/s] and gains (status 0 ok, 1 not "
      "converged, 2 collision)");
  m.def(
      "performance_index",
      [](const Rotor& rotor, const TrackedModes& modes,
         const Eigen::Ref<const MatrixXd>& S1, const Eigen::Ref<const MatrixXd>& S2,
         const Eigen::Ref<const MatrixXd>& T, bool kappa_in_control, bool impulse_z0,
         bool gradient) {
        const CostOptions options{S1, S2, T, kappa_in_control, impulse_z0};
        py::gil_scoped_release release;
        return performance_index(rotor, modes, options, gradient);
      },
      "rotor"_a, "modes"_a, "S1"_a, "S2"_a, "T"_a, "kappa_in_control"_a = true,
      "impulse_z0"_a = true, "gradient"_a = true,
      "CostValue: J is inf when a retained mode is unstable (eq. 3-4 to 3-9)");
  m.def(
      "evaluate_batch",
      [](const Rotor& rotor, const std::vector<const TrackedModes*>& starts,
         const Eigen::Ref<const VectorXd>& omegas,
         const Eigen::Ref<const MatrixXd>& gains, const std::vector<MatrixXd>& S1,
         const std::vector<MatrixXd>& S2, const std::vector<MatrixXd>& T,
         bool kappa_in_control, bool impulse_z0, int threads) {
        const std::size_t n = starts.size();
        if (S1.size() != n || S2.size() != n || T.size() != n) {
          throw InvalidArgument("S1, S2 and T need one matrix per point");
        }
        std::vector<CostOptions> options(n);
        std::vector<const CostOptions*> ptrs(n);
        for (std::size_t i = 0; i < n; ++i) {
          options[i] = CostOptions{S1[i], S2[i], T[i], kappa_in_control, impulse_z0};
          ptrs[i] = &options[i];
        }
        py::gil_scoped_release release;  // pure C++ on converted arguments
        return evaluate_batch(rotor, starts, omegas, gains, ptrs, threads);
      },
      "rotor"_a, "starts"_a, "omegas"_a, "gains"_a, "S1"_a, "S2"_a, "T"_a,
      "kappa_in_control"_a = true, "impulse_z0"_a = true, "threads"_a = 0,
      "[BatchResult] per point, on C++ threads (0: all cores); see objective.hpp");
}
