#include "ambopt/frequency.hpp"
#include "pybind.hpp"

using namespace ambopt;

void bind_frequency(py::module_& m) {
  py::class_<SensitivityPeaks>(
      m, "SensitivityPeaks", "Peaks of |S_b| per speed and bearing (sensitivity_peaks)")
      .def_readonly("peak", &SensitivityPeaks::peak, "(speeds, bearings): max |S_b|")
      .def_readonly("frequency", &SensitivityPeaks::frequency,
                    "(speeds, bearings): where [rad/s]")
      .def_readonly("gradient", &SensitivityPeaks::gradient,
                    "per speed (bearings, gains): d peak / d k (empty if not asked)")
      .def_readonly("error", &SensitivityPeaks::error,
                    "per speed: empty, or why it failed")
      .def_readonly("unstable", &SensitivityPeaks::unstable,
                    "per speed: 1 where it failed as an unstable closed loop");
  m.def(
      "bearing_receptance",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         Complex s, bool closed) {
        py::gil_scoped_release release;  // pure C++ on converted arguments
        return bearing_receptance(rotor, omega, gains, s, closed);
      },
      "rotor"_a, "omega"_a, "gains"_a, "s"_a, "closed"_a = true,
      "H(s) = E^T P(s)^-1 E at the bearings (complex coordinates; closed loop, or "
      "k_y only)");
  m.def(
      "axis_sensitivity",
      [](const Rotor& rotor, double omega, const Eigen::Ref<const VectorXd>& gains,
         const Eigen::Ref<const VectorXd>& frequencies) {
        py::gil_scoped_release release;
        return axis_sensitivity(rotor, omega, gains, frequencies);
      },
      "rotor"_a, "omega"_a, "gains"_a, "frequencies"_a,
      "S_b(j w) (frequencies x bearings), w [rad/s]; see frequency.hpp");
  m.def(
      "sensitivity_peaks",
      [](const Rotor& rotor, const Eigen::Ref<const VectorXd>& omegas,
         const Eigen::Ref<const MatrixXd>& gains, double w_low, double w_high,
         Index grid, Index n_poles, bool gradient, int threads) {
        py::gil_scoped_release release;
        return sensitivity_peaks(rotor, omegas, gains, w_low, w_high, grid, n_poles,
                                 gradient, threads);
      },
      "rotor"_a, "omegas"_a, "gains"_a, "w_low"_a, "w_high"_a, "grid"_a = 80,
      "n_poles"_a = 20, "gradient"_a = false, "threads"_a = 0,
      "SensitivityPeaks at each point (speed omegas[i] [rad/s], gains[i]) over "
      "[w_low, w_high] [rad/s]");
  m.def(
      "unbalance_response",
      [](const Rotor& rotor, const Eigen::Ref<const VectorXd>& omegas,
         const Eigen::Ref<const VectorXd>& gains,
         const Eigen::Ref<const Eigen::VectorXi>& nodes,
         const Eigen::Ref<const VectorXcd>& unbalances,
         const Eigen::Ref<const Eigen::VectorXi>& dofs, int threads) {
        py::gil_scoped_release release;
        return unbalance_response(rotor, omegas, gains, nodes, unbalances, dofs,
                                  threads);
      },
      "rotor"_a, "omegas"_a, "gains"_a, "nodes"_a, "unbalances"_a, "dofs"_a,
      "threads"_a = 0,
      "U (speeds x dofs): p = U e^{j Omega t} for unbalances m e e^{j phi} [kg m]");
}
