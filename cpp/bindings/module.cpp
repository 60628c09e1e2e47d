#include "ambopt/types.hpp"
#include "pybind.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "ambopt compiled core: FE assembly and the complex eigenproblem";
  // The core's two exception types, registered here only. NumericalError derives
  // from RuntimeError; UnstableError (a quantity that exists only for a stable
  // system) becomes UnstableSystemError, a ValueError; std::invalid_argument maps
  // to ValueError by pybind11's default translation.
  py::register_exception<ambopt::NumericalError>(m, "NumericalError",
                                                 PyExc_RuntimeError);
  py::register_exception<ambopt::UnstableError>(m, "UnstableSystemError",
                                                PyExc_ValueError);
  bind_assembly(m);
  bind_modal(m);
  bind_reduction(m);
  bind_sensitivity(m);
  bind_objective(m);
  bind_frequency(m);
}
