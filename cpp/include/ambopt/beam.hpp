// Element matrices of the rotor: shaft beam elements and rigid bodies.
//
// Complex coordinates (paper eq. 2-1): at every node the displacement p = y + j z
// and the complex slope phi = dp/dx = dy/dx + j dz/dx. A beam element has the
// 4 complex DOF [p_a, phi_a, p_b, phi_b]; its matrices are the planar ones, the
// same for the y-x and z-x planes, and the gyroscopic matrix G enters the damping
// as -j Omega G (eq. 2-11), so forward whirl has Im(lambda) > 0.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <limits>

#include "ambopt/types.hpp"

namespace ambopt {

using Matrix4 = Eigen::Matrix<double, 4, 4>;

// A hollow circular shaft element, uniform or conical (tapered): the radii vary
// linearly from (outer_radius, inner_radius) at node a to (outer_radius_end,
// inner_radius_end) at node b. NaN ends (the default) mean a uniform element.
struct BeamElement {
  double length;          // [m]
  double outer_radius;    // [m]
  double inner_radius;    // [m], 0 for a solid shaft
  double youngs_modulus;  // [Pa]
  double density;         // [kg/m^3]
  double shear_modulus;   // [Pa], used only with the Timoshenko correction
  double outer_radius_end = std::numeric_limits<double>::quiet_NaN();  // [m]
  double inner_radius_end = std::numeric_limits<double>::quiet_NaN();  // [m]
  // Proportional damping of the element, C_e = alpha M_e + beta K_e (M_e with its
  // rotary inertia): alpha [1/s], beta [s], both >= 0.
  double mass_damping = 0.0;
  double stiffness_damping = 0.0;

  bool tapered() const {
    return !std::isnan(outer_radius_end) &&
           (outer_radius_end != outer_radius || inner_radius_end != inner_radius);
  }
};

struct BeamMatrices {
  Matrix4 mass;       // consistent translational + rotary inertia [kg, kg m, kg m^2]
  Matrix4 gyro;       // gyroscopic G (polar inertia) [kg m^2 ...]
  Matrix4 stiffness;  // bending stiffness [N/m, N, N m]
};

// Throws InvalidArgument naming the bad field of `e`.
void validate(const BeamElement& e);

// Matrices of one beam element. With `rotary_inertia` false the element is an
// Euler-Bernoulli beam (translational mass only, no gyroscopic matrix); with it
// a Rayleigh beam. `shear` adds the Timoshenko shear correction (Nelson 1980,
// Phi = 12 E I / (k_s G A L^2)); Phi = 0 gives back the Rayleigh element exactly.
// A tapered element (no shear correction) integrates the cubic Hermite shape
// functions N against its varying section exactly:
//   M = int rho A N^T N + rho I N'^T N',  G = 2 int rho I N'^T N',
//   K = int E I N''^T N'' dx,
// A(x) quadratic and I(x) quartic in x, so the integrands are polynomials of degree
// <= 8: 6-point Gauss-Legendre (exact to degree 11) is exact (and gives the uniform
// closed forms back).
BeamMatrices beam_matrices(const BeamElement& e, bool rotary_inertia, bool shear);

// Shear coefficient k_s of a hollow circular section (Cowper 1966):
// k_s = 6 (1 + nu) (1 + m^2)^2 / ((7 + 6 nu) (1 + m^2)^2 + (20 + 12 nu) m^2), m =
// ri/ro.
double hollow_shear_coefficient(double outer_radius, double inner_radius,
                                double poisson);

// A rigid body lumped at a node: a disk, or a ring such as an AMB journal.
struct RigidBody {
  Index node;
  double mass;       // [kg]
  double polar;      // polar moment of inertia I_p [kg m^2]
  double diametral;  // diametral moment of inertia I_d about its centre [kg m^2]
};

// Throws InvalidArgument naming the bad field of `b`.
void validate(const RigidBody& b, Index n_nodes);

// Rigid ring (hollow cylinder) of the given geometry, centred at the node:
// m = rho pi (ro^2 - ri^2) L, Ip = m (ro^2 + ri^2) / 2,
// Id = m (3 (ro^2 + ri^2) + L^2) / 12.
RigidBody ring_body(Index node, double outer_radius, double inner_radius, double length,
                    double density);

}  // namespace ambopt
