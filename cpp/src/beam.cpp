#include "ambopt/beam.hpp"

#include <cmath>
#include <sstream>

namespace ambopt {
namespace {

constexpr double kPi = 3.14159265358979323846;

void require_positive(const char* name, double v) {
  if (!(std::isfinite(v) && v > 0.0)) {
    std::ostringstream msg;
    msg << name << " must be finite and > 0, got " << v;
    throw InvalidArgument(msg.str());
  }
}

void require_nonnegative(const char* name, double v) {
  if (!(std::isfinite(v) && v >= 0.0)) {
    std::ostringstream msg;
    msg << name << " must be finite and >= 0, got " << v;
    throw InvalidArgument(msg.str());
  }
}

// Fills the symmetric 4x4 pattern of a beam matrix from its upper triangle.
Matrix4 symmetric4(double a11, double a12, double a13, double a14, double a22,
                   double a23, double a24, double a33, double a34, double a44) {
  Matrix4 m;
  m << a11, a12, a13, a14,  //
      a12, a22, a23, a24,   //
      a13, a23, a33, a34,   //
      a14, a24, a34, a44;
  return m;
}

}  // namespace

void validate(const BeamElement& e) {
  require_positive("element length", e.length);
  require_positive("element outer_radius", e.outer_radius);
  require_nonnegative("element inner_radius", e.inner_radius);
  if (!(e.inner_radius < e.outer_radius)) {
    std::ostringstream msg;
    msg << "element inner_radius must be < outer_radius (" << e.outer_radius
        << "), got " << e.inner_radius;
    throw InvalidArgument(msg.str());
  }
  if (!std::isnan(e.outer_radius_end) || !std::isnan(e.inner_radius_end)) {
    require_positive("element outer_radius_end", e.outer_radius_end);
    require_nonnegative("element inner_radius_end", e.inner_radius_end);
    if (!(e.inner_radius_end < e.outer_radius_end)) {
      std::ostringstream msg;
      msg << "element inner_radius_end must be < outer_radius_end ("
          << e.outer_radius_end << "), got " << e.inner_radius_end;
      throw InvalidArgument(msg.str());
    }
  }
  require_nonnegative("element mass_damping", e.mass_damping);
  require_nonnegative("element stiffness_damping", e.stiffness_damping);
  require_positive("element youngs_modulus", e.youngs_modulus);
  require_positive("element density", e.density);
  require_nonnegative("element shear_modulus", e.shear_modulus);
}

double hollow_shear_coefficient(double outer_radius, double inner_radius,
                                double poisson) {
  const double m = inner_radius / outer_radius;
  const double q = (1.0 + m * m) * (1.0 + m * m);
  return 6.0 * (1.0 + poisson) * q /
         ((7.0 + 6.0 * poisson) * q + (20.0 + 12.0 * poisson) * m * m);
}

namespace {

// The conical element by 6-point Gauss-Legendre quadrature (exact: see beam.hpp).
BeamMatrices tapered_matrices(const BeamElement& e, bool rotary_inertia) {
  static constexpr double kNodes[6] = {-0.9324695142031521, -0.6612093864662645,
                                       -0.2386191860831969, 0.2386191860831969,
                                       0.6612093864662645,  0.9324695142031521};
  static constexpr double kWeights[6] = {0.1713244923791704, 0.3607615730481386,
                                         0.4679139345726910, 0.4679139345726910,
                                         0.3607615730481386, 0.1713244923791704};
  const double L = e.length;
  BeamMatrices out;
  out.mass.setZero();
  out.gyro.setZero();
  out.stiffness.setZero();
  Matrix4 rot = Matrix4::Zero();
  for (int q = 0; q < 6; ++q) {
    const double xi = 0.5 * (kNodes[q] + 1.0), w = 0.5 * L * kWeights[q];
    const double ro = e.outer_radius + xi * (e.outer_radius_end - e.outer_radius);
    const double ri = e.inner_radius + xi * (e.inner_radius_end - e.inner_radius);
    const double A = kPi * (ro * ro - ri * ri);
    const double I = kPi * (ro * ro * ro * ro - ri * ri * ri * ri) / 4.0;
    // Hermite cubics in xi = x / L for [p_a, phi_a, p_b, phi_b], and d/dx, d2/dx2
    const double x2 = xi * xi, x3 = x2 * xi;
    const Eigen::Matrix<double, 4, 1> N(1 - 3 * x2 + 2 * x3, L * (xi - 2 * x2 + x3),
                                        3 * x2 - 2 * x3, L * (x3 - x2));
    const Eigen::Matrix<double, 4, 1> dN((-6 * xi + 6 * x2) / L, 1 - 4 * xi + 3 * x2,
                                         (6 * xi - 6 * x2) / L, 3 * x2 - 2 * xi);
    const Eigen::Matrix<double, 4, 1> ddN((-6 + 12 * xi) / (L * L), (-4 + 6 * xi) / L,
                                          (6 - 12 * xi) / (L * L), (6 * xi - 2) / L);
    out.mass += (w * e.density * A) * (N * N.transpose());
    out.stiffness += (w * e.youngs_modulus * I) * (ddN * ddN.transpose());
    rot += (w * e.density * I) * (dN * dN.transpose());
  }
  if (rotary_inertia) {
    out.mass += rot;
    out.gyro = 2.0 * rot;
  }
  return out;
}

}  // namespace

BeamMatrices beam_matrices(const BeamElement& e, bool rotary_inertia, bool shear) {
  if (e.tapered()) {
    if (shear) {
      throw InvalidArgument(
          "a tapered (conical) element has no Timoshenko shear correction here: set "
          "shear = false, or mesh the taper with short uniform sections");
    }
    return tapered_matrices(e, rotary_inertia);
  }
  const double L = e.length;
  const double ro2 = e.outer_radius * e.outer_radius;
  const double ri2 = e.inner_radius * e.inner_radius;
  const double A = kPi * (ro2 - ri2);
  const double I = kPi * (ro2 * ro2 - ri2 * ri2) / 4.0;

  double phi = 0.0;  // shear parameter Phi = 12 E I / (k_s G A L^2)
  if (shear) {
    if (!(e.shear_modulus > 0.0)) {
      throw InvalidArgument(
          "element shear_modulus must be > 0 with the Timoshenko shear correction");
    }
    const double nu = e.youngs_modulus / (2.0 * e.shear_modulus) - 1.0;
    if (!(nu > -1.0 && nu <= 0.5)) {
      std::ostringstream msg;
      msg << "element shear_modulus " << e.shear_modulus
          << " Pa gives Poisson's ratio E/(2G) - 1 = " << nu
          << ", outside the allowed (-1, 0.5]";
      throw InvalidArgument(msg.str());
    }
    const double ks = hollow_shear_coefficient(e.outer_radius, e.inner_radius, nu);
    phi = 12.0 * e.youngs_modulus * I / (ks * e.shear_modulus * A * L * L);
  }
  const double p1 = 1.0 + phi;
  const double p2 = phi * phi;

  BeamMatrices out;
  // Bending stiffness.
  const double k = e.youngs_modulus * I / (p1 * L * L * L);
  out.stiffness = k * symmetric4(12, 6 * L, -12, 6 * L, (4 + phi) * L * L, -6 * L,
                                 (2 - phi) * L * L, 12, -6 * L, (4 + phi) * L * L);

  // Consistent translational mass.
  const double mt = e.density * A * L / (840.0 * p1 * p1);
  const double t11 = 312 + 588 * phi + 280 * p2;
  const double t12 = (44 + 77 * phi + 35 * p2) * L;
  const double t13 = 108 + 252 * phi + 140 * p2;
  const double t14 = -(26 + 63 * phi + 35 * p2) * L;
  const double t22 = (8 + 14 * phi + 7 * p2) * L * L;
  const double t24 = -(6 + 14 * phi + 7 * p2) * L * L;
  out.mass = mt * symmetric4(t11, t12, t13, t14, t22, -t14, t24, t11, -t12, t22);

  out.gyro.setZero();
  if (rotary_inertia) {
    // Rotary inertia rho I int(N'^T N'); the polar inertia per length is 2 rho I,
    // so the gyroscopic matrix is twice the rotary inertia matrix.
    const double mr = e.density * I / (30.0 * p1 * p1 * L);
    const double r12 = (3 - 15 * phi) * L;
    const double r22 = (4 + 5 * phi + 10 * p2) * L * L;
    const double r24 = (-1 - 5 * phi + 5 * p2) * L * L;
    const Matrix4 rot =
        mr * symmetric4(36, r12, -36, r12, r22, -r12, r24, 36, -r12, r22);
    out.mass += rot;
    out.gyro = 2.0 * rot;
  }
  return out;
}

void validate(const RigidBody& b, Index n_nodes) {
  if (b.node < 0 || b.node >= n_nodes) {
    std::ostringstream msg;
    msg << "rigid body node must be in [0, " << n_nodes - 1 << "], got " << b.node;
    throw InvalidArgument(msg.str());
  }
  require_nonnegative("rigid body mass", b.mass);
  require_nonnegative("rigid body polar inertia", b.polar);
  require_nonnegative("rigid body diametral inertia", b.diametral);
}

RigidBody ring_body(Index node, double outer_radius, double inner_radius, double length,
                    double density) {
  require_positive("ring outer_radius", outer_radius);
  require_nonnegative("ring inner_radius", inner_radius);
  require_positive("ring length", length);
  require_positive("ring density", density);
  if (!(inner_radius < outer_radius)) {
    std::ostringstream msg;
    msg << "ring inner_radius must be < outer_radius (" << outer_radius << "), got "
        << inner_radius;
    throw InvalidArgument(msg.str());
  }
  const double r2 = outer_radius * outer_radius + inner_radius * inner_radius;
  const double m = density * kPi *
                   (outer_radius * outer_radius - inner_radius * inner_radius) * length;
  return RigidBody{node, m, m * r2 / 2.0, m * (3.0 * r2 + length * length) / 12.0};
}

}  // namespace ambopt
