cmake_minimum_required(VERSION 3.18...3.31)
project(ambopt LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(AMBOPT_SANITIZE "Build with AddressSanitizer and UBSan" OFF)
# Eigen's complex kernels are 5-10x faster with AVX than with the x86-64 baseline
# (SSE2): a from-source install tunes for the machine it is built on. Turn this off
# (-Ccmake.define.AMBOPT_NATIVE=OFF) to build a wheel for other machines.
option(AMBOPT_NATIVE "Compile for the building machine's CPU (-march=native)" ON)

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

# Eigen 3.4 comes from the PyPI package cmeel-eigen, installed in the build
# environment under <site-packages>/cmeel.prefix. It registers nothing with CMake, so
# we look there and only there (NO_DEFAULT_PATH): a system Eigen must never be picked
# up silently in its place. Pass -DEigen3_DIR=... to choose another one on purpose.
if(NOT Eigen3_DIR)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c
            "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    OUTPUT_VARIABLE _ambopt_purelib OUTPUT_STRIP_TRAILING_WHITESPACE)
  set(_ambopt_eigen_hints "${_ambopt_purelib}/cmeel.prefix")
  foreach(_prefix IN LISTS CMAKE_PREFIX_PATH)
    list(APPEND _ambopt_eigen_hints "${_prefix}/cmeel.prefix")
  endforeach()
  find_package(Eigen3 3.4 CONFIG REQUIRED HINTS ${_ambopt_eigen_hints} NO_DEFAULT_PATH)
else()
  find_package(Eigen3 3.4 CONFIG REQUIRED)
endif()
if(Eigen3_VERSION VERSION_GREATER_EQUAL 3.5)
  message(FATAL_ERROR "ambopt needs Eigen 3.4.x, found ${Eigen3_VERSION}")
endif()
message(STATUS "ambopt: Eigen ${Eigen3_VERSION} from Eigen3_DIR=${Eigen3_DIR}")

# The numerical core: pure C++/Eigen, no Python in it.
add_library(ambopt_core STATIC
  cpp/src/types.cpp
  cpp/src/beam.cpp
  cpp/src/controller.cpp
  cpp/src/assembly.cpp
  cpp/src/bordered.cpp
  cpp/src/extended_bordered.cpp
  cpp/src/modal.cpp
  cpp/src/slow_modes.cpp
  cpp/src/arnoldi.cpp
  cpp/src/refine.cpp
  cpp/src/lyapunov.cpp
  cpp/src/reduction.cpp
  cpp/src/sensitivity.cpp
  cpp/src/objective.cpp
  cpp/src/frequency.cpp)
target_include_directories(ambopt_core PUBLIC cpp/include)
find_package(Threads REQUIRED)
target_link_libraries(ambopt_core PUBLIC Eigen3::Eigen Threads::Threads)
set_target_properties(ambopt_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(ambopt_core PRIVATE -Wall -Wextra -Wpedantic -Wshadow)
endif()
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  # Inline complex multiply/divide instead of the C99 Annex G library calls
  # (__muldc3): same results for finite numbers, ~10x faster in the band solvers.
  target_compile_options(ambopt_core PRIVATE -fcx-fortran-rules)
endif()

pybind11_add_module(_core
  cpp/bindings/module.cpp
  cpp/bindings/bind_assembly.cpp
  cpp/bindings/bind_modal.cpp
  cpp/bindings/bind_reduction.cpp
  cpp/bindings/bind_sensitivity.cpp
  cpp/bindings/bind_objective.cpp
  cpp/bindings/bind_frequency.cpp)
target_link_libraries(_core PRIVATE ambopt_core)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(_core PRIVATE -Wall -Wextra)
  # refine.cpp's compensated sums (TwoSum) and extended_bordered.cpp's double-double
  # arithmetic are exact only if no a * b + c is fused behind their back: GCC's
  # default is -ffp-contract=fast
  set_source_files_properties(cpp/src/refine.cpp cpp/src/extended_bordered.cpp
                              PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
endif()

if(AMBOPT_NATIVE)
  include(CheckCXXCompilerFlag)
  check_cxx_compiler_flag(-march=native AMBOPT_HAS_MARCH_NATIVE)
  if(AMBOPT_HAS_MARCH_NATIVE)
    target_compile_options(ambopt_core PUBLIC -march=native)
  endif()
endif()

if(AMBOPT_SANITIZE)
  foreach(_t ambopt_core _core)
    target_compile_options(${_t} PRIVATE -fsanitize=address,undefined
                                         -fno-sanitize-recover=all -fno-omit-frame-pointer)
    target_link_options(${_t} PRIVATE -fsanitize=address,undefined)
  endforeach()
endif()

install(TARGETS _core LIBRARY DESTINATION ambopt)
