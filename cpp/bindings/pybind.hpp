// The only header of ambopt that includes pybind11 (one set of type casters for
// every translation unit of the module).
#pragma once

#include <pybind11/complex.h>
#include <pybind11/eigen.h>
#include <pybind11/native_enum.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

namespace py = pybind11;
using namespace pybind11::literals;

void bind_assembly(py::module_& m);
void bind_modal(py::module_& m);
void bind_reduction(py::module_& m);
void bind_sensitivity(py::module_& m);
void bind_objective(py::module_& m);
void bind_frequency(py::module_& m);
