#include "ambopt/refine.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "ambopt/modal.hpp"
#include "double_double_arithmetic.hpp"

namespace ambopt {
namespace {

// hi + err += a b with the product exact (split by fma), hi by TwoSum, the
// rounding errors into err.
inline void add_product(double& hi, double& err, double a, double b) {
  const double p = a * b;
  const DoubleDouble s = dd::two_sum(hi, p);
  hi = s.hi;
  err += s.lo + std::fma(a, b, -p);
}

// A u in twice the working precision for a band A given by its diagonals
// (Rotor::stiffness_diagonals(), damping_diagonals()), Kc u below, as hi + lo
// over the interleaved real and imaginary parts (2 n doubles each): every
// row's sum of products as Dot2 of Ogita, Rump & Oishi (2005) forms it, each
// product split exactly by fma into p + e, p added by Knuth's TwoSum, the
// rounding errors gathered in `lo`; the error is <= eps |sum| + ~(n eps)^2 sum
// |terms| (the cancellation that matters: Kc's entries ~EI / l^3 reach 1e19 at
// 21000 elements of the flywheel, the rows' sums ~1e5). The diagonals of Kc one
// after the other (contiguous, vectorized). (A contracted TwoSum is wrong:
// CMakeLists.txt compiles this file with -ffp-contract=off, GCC's default being
// fast.)
void compensated_band_product(const MatrixXd& K, const Eigen::Ref<const VectorXcd>& u,
                              VectorXd& hi, VectorXd& lo) {
  const Index n = K.rows(), bw = K.cols() - 1;
  hi.setZero(2 * n);
  lo.setZero(2 * n);
  double* __restrict h = hi.data();
  double* __restrict l = lo.data();
  const double* __restrict U = reinterpret_cast<const double*>(u.data());
  // rows offset + j, j < count: k[j] x_j (both parts), by add_product()
  const auto add = [&](const double* __restrict k, const double* __restrict x,
                       Index offset, Index count) {
    double* __restrict ho = h + 2 * offset;
    double* __restrict lw = l + 2 * offset;
    for (Index j = 0; j < count; ++j) {
      add_product(ho[2 * j], lw[2 * j], k[j], x[2 * j]);
      add_product(ho[2 * j + 1], lw[2 * j + 1], k[j], x[2 * j + 1]);
    }
  };
  for (Index d = 0; d <= bw; ++d) {
    const double* k = K.col(d).data();
    add(k, U, d, n - d);                     // Kc(j + d, j) u_j into row j + d
    if (d > 0) add(k, U + 2 * d, 0, n - d);  // Kc(j, j + d) u_{j+d} into row j
  }
}

// max_i |re z_i| + |im z_i|: a norm within a factor sqrt(2) of the max modulus,
// without the hypot calls.
double max_mag(const Eigen::Ref<const VectorXcd>& z) {
  return z.size() ? (z.real().cwiseAbs() + z.imag().cwiseAbs()).maxCoeff() : 0.0;
}

struct Pieces {     // everything the residual needs, at one speed and gains
  NodeTerms terms;  // the bearings' and supports' diagonal k and c
  double omega;
  VectorXd gains;  // for the controller terms of a controlled rotor
};

// The stopping rule of both Newton iterations: relative steps of lambda and u below
// the tolerances; or, for ill-conditioned pairs that stagnate above round-off (the
// eigenvector is stored in double, so ||K|| eps |u| bounds the residual: rigid
// modes near the stability edge; fine meshes, where ||K|| ~ EI / l_e^3 reaches
// 1e15), a step that no longer shrinks and is already small.
bool newton_done(int it, double step_lambda, double step_u, double last_step,
                 double tol_lambda, double tol_vector) {
  if (step_lambda <= tol_lambda && step_u <= tol_vector) return true;
  return it > 1 && step_lambda <= 1e-7 && step_u <= 1e-4 &&
         step_lambda > 0.25 * last_step;
}

// Applies the Newton correction F = [du; dlambda] to (x, lam) and tells whether
// the iteration has converged (newton_done); `last_step` carries the previous
// relative step of lambda. Steps of tiny eigenvalues are measured against
// `lambda_floor` (lambda_floor()).
bool newton_update(const VectorXcd& F, int it, double lambda_floor, double tol_lambda,
                   double tol_vector, VectorXcd& x, Complex& lam, double& last_step) {
  const Index n = x.size();
  x -= F.head(n);
  lam -= F(n);
  const double step_lambda = std::abs(F(n)) / std::max(std::abs(lam), lambda_floor);
  const double step_u = max_mag(F.head(n)) / max_mag(x);
  if (newton_done(it, step_lambda, step_u, last_step, tol_lambda, tol_vector))
    return true;
  last_step = step_lambda;
  return false;
}

// The products residual() forms, kept by a caller that loops (no allocation per
// call once sized).
struct ResidualWork {
  VectorXcd Mu, Du, Ku, Gu;
  VectorXd hi, lo, chi, clo;  // Kc u and Cc u by compensated_band_product()
  VectorXd err;               // the rounding errors of the terms added to hi
};

// ya = A u and yb = B u for two symmetric bands of one bandwidth given by their
// diagonals (Rotor::mass_diagonals() and the like), u and the products as their
// interleaved real and imaginary parts (2 n doubles): in one pass, diagonal by
// diagonal, contiguous, vectorized.
void band_pair_product(const MatrixXd& A, const MatrixXd& B, const double* __restrict U,
                       double* __restrict ya, double* __restrict yb) {
  const Index n = A.rows(), bw = A.cols() - 1;
  // (the parts 2 j and 2 j + 1 written out: an index j / 2 is not vectorized)
  const double* __restrict a0 = A.col(0).data();
  const double* __restrict b0 = B.col(0).data();
  for (Index j = 0; j < n; ++j) {
    ya[2 * j] = a0[j] * U[2 * j];
    ya[2 * j + 1] = a0[j] * U[2 * j + 1];
    yb[2 * j] = b0[j] * U[2 * j];
    yb[2 * j + 1] = b0[j] * U[2 * j + 1];
  }
  for (Index d = 1; d <= bw; ++d) {
    const double* __restrict a = A.col(d).data();
    const double* __restrict b = B.col(d).data();
    const Index count = n - d;
    // (the two loops write overlapping rows: each in its own block, so that no
    // restrict-qualified pointer shares a block with another one's writes)
    {
      double* __restrict ya_below = ya + 2 * d;
      double* __restrict yb_below = yb + 2 * d;
      for (Index j = 0; j < count; ++j) {  // A(j + d, j) u_j
        ya_below[2 * j] += a[j] * U[2 * j];
        ya_below[2 * j + 1] += a[j] * U[2 * j + 1];
        yb_below[2 * j] += b[j] * U[2 * j];
        yb_below[2 * j + 1] += b[j] * U[2 * j + 1];
      }
    }
    {
      const double* __restrict right = U + 2 * d;
      for (Index j = 0; j < count; ++j) {  // A(j, j + d) u_{j+d}
        ya[2 * j] += a[j] * right[2 * j];
        ya[2 * j + 1] += a[j] * right[2 * j + 1];
        yb[2 * j] += b[j] * right[2 * j];
        yb[2 * j + 1] += b[j] * right[2 * j + 1];
      }
    }
  }
}

// M u, D u = (Cc + Cb - j Omega G) u and, unless Extended, Kc u into Kd, by
// band_pair_product(); with Extended D u without Cc, and the caller forms Kc u
// and Cc u by compensated_band_product(). (Cb's terms are the caller's too.)
template <bool Extended>
void band_products(const Rotor& rotor, double omega,
                   const Eigen::Ref<const VectorXcd>& u, VectorXcd& Mu, VectorXcd& Du,
                   VectorXcd& Kd, VectorXcd& Gu) {
  const Index n = rotor.n_dof();
  Mu.resize(n);
  Du.resize(n);
  Gu.resize(n);
  const double* U = reinterpret_cast<const double*>(u.data());
  const auto parts = [](VectorXcd& v) { return reinterpret_cast<double*>(v.data()); };
  band_pair_product(rotor.mass_diagonals(), rotor.gyroscopic_diagonals(), U, parts(Mu),
                    parts(Gu));
  // -j Omega G u: -j Omega (gr + j gi) = Omega gi - j Omega gr
  const Complex mjw(0.0, -omega);
  if constexpr (Extended) {
    Du = mjw * Gu;
  } else {
    Kd.resize(n);
    band_pair_product(rotor.damping_diagonals(), rotor.stiffness_diagonals(), U,
                      parts(Du), parts(Kd));
    Du += mjw * Gu;
  }
}

// r = P(lambda) u, w = (2 lambda M + D) u and uMu = u^T M u. The residual of a
// converged pair is a small difference of large terms; the largest by far are those
// of Kc u (entries ~EI / l^3, 1e10 and more, against bearing stiffnesses ~1e5 N/m
// and lambda^2 M of the low modes), so with `extended` Kc u (and Cc u where there
// is structural damping, Cc = eta Kc cancelling alike) is formed in twice the
// precision and the sum taken in double-double (the smaller terms in double). Without
// it (derivative_products(), which needs only w and uMu) everything is double.
void residual(const Rotor& rotor, const Pieces& pc, Complex lambda,
              const Eigen::Ref<const VectorXcd>& u, bool extended, VectorXcd& r,
              VectorXcd& w, Complex& uMu, bool transposed = false,
              ResidualWork* work = nullptr) {
  const Index n = rotor.n_dof();
  ResidualWork local;
  ResidualWork& ws = work ? *work : local;
  VectorXcd &Mu = ws.Mu, &Du = ws.Du, &Ku = ws.Ku, &Gu = ws.Gu;
  // (Cc u compensated only where there is structural damping: band_products()
  // leaves Cc out with Extended, which for Cc = 0 is exact)
  const bool damped = extended && rotor.norms().C > 0.0;
  if (extended) {
    band_products<true>(rotor, pc.omega, u, Mu, Du, Ku, Gu);
    compensated_band_product(rotor.stiffness_diagonals(), u, ws.hi, ws.lo);
    if (damped) compensated_band_product(rotor.damping_diagonals(), u, ws.chi, ws.clo);
  } else {
    band_products<false>(rotor, pc.omega, u, Mu, Du, Ku, Gu);
  }
  const NodeTerms& t = pc.terms;
  for (std::size_t b = 0; b < t.dof.size(); ++b) Du(t.dof[b]) += t.c(b) * u(t.dof[b]);
  // A controlled rotor adds kappa_b C_b(lambda) at its bearings:
  // r = T(lambda) u, w = T'(lambda) u and uMu = u^T T''(lambda) u / 2 (controller.hpp).
  // (extended: Du without Cc u, which r takes in twice the precision below)
  w = (2.0 * lambda) * Mu + Du;
  if (damped) {
    for (Index i = 0; i < n; ++i)
      w(i) +=
          Complex(ws.chi(2 * i) + ws.clo(2 * i), ws.chi(2 * i + 1) + ws.clo(2 * i + 1));
  }
  uMu = (u.transpose() * Mu)(0);
  r = (lambda * lambda) * Mu + lambda * Du;
  if (rotor.rational()) {
    std::vector<Jet> z;
    rotor.controller_terms(pc.gains, lambda, z);
    // at (actuator, sensor), or (sensor, actuator) for T^T
    for (std::size_t b = 0; b < z.size(); ++b) {
      const Index a = rotor.term_dof(static_cast<Index>(b));
      const Index s = rotor.term_sensor_dof(static_cast<Index>(b));
      const Index row = transposed ? s : a, col = transposed ? a : s;
      r(row) += z[b].value * u(col);
      w(row) += z[b].d1 * u(col);
      uMu += 0.5 * z[b].d2 * u(row) * u(col);
    }
  }
  if (extended) {
    // Kc u as hi + lo (interleaved parts), then + lambda Cc u and the bearings'
    // k u with their products exact, and r's double terms last, by TwoSum
    // (their rounding errors gathered apart from lo, in err: added to lo, ~n eps
    // sum |terms|, they would be rounded at its size)
    double* h = ws.hi.data();
    double* l = ws.lo.data();
    ws.err.setZero(2 * n);
    double* e = ws.err.data();
    const auto add_complex = [&](Index i, Complex a, double xr, double xi) {
      add_product(h[2 * i], e[2 * i], a.real(), xr);  // (a.re + j a.im)(xr + j xi)
      add_product(h[2 * i], e[2 * i], -a.imag(), xi);
      add_product(h[2 * i + 1], e[2 * i + 1], a.real(), xi);
      add_product(h[2 * i + 1], e[2 * i + 1], a.imag(), xr);
    };
    if (damped) {  // + lambda (chi + clo)
      const double* ch = ws.chi.data();
      const double* cl = ws.clo.data();
      for (Index i = 0; i < n; ++i) {
        add_complex(i, lambda, ch[2 * i], ch[2 * i + 1]);
        const Complex small = lambda * Complex(cl[2 * i], cl[2 * i + 1]);
        e[2 * i] += small.real();
        e[2 * i + 1] += small.imag();
      }
    }
    for (std::size_t b = 0; b < t.dof.size(); ++b) {
      const Index i = t.dof[b];
      add_complex(i, t.k(b), u(i).real(), u(i).imag());
    }
    // (hi + r and then + lo both by TwoSum: lo, the compensated product's
    // gathered errors, reaches ~n eps sum |terms|, 1e4 at 21000 elements, whose
    // rounding in a plain addition would be above a long-double sum's)
    double* R = reinterpret_cast<double*>(r.data());
    for (Index i = 0; i < 2 * n; ++i) {
      const DoubleDouble v = dd::two_sum(h[i], R[i]);
      const DoubleDouble w2 = dd::two_sum(v.hi, l[i]);
      R[i] = w2.hi + ((w2.lo + v.lo) + e[i]);
    }
  } else {
    for (std::size_t b = 0; b < t.dof.size(); ++b) Ku(t.dof[b]) += t.k(b) * u(t.dof[b]);
    r += Ku;
  }
}

// A floor of the problem's own frequency scale, 1e-7 sqrt(||K|| / ||M||), for the
// relative steps of tiny eigenvalues: their absolute accuracy is what counts.
double lambda_floor(const Rotor& rotor, const NodeTerms& t) {
  return 1e-7 *
         std::sqrt((rotor.norms().K + (t.k.size() ? t.k.cwiseAbs().maxCoeff() : 0.0)) /
                   rotor.norms().M);
}

Pieces pieces(const Rotor& rotor, double omega,
              const Eigen::Ref<const VectorXd>& gains) {
  return Pieces{rotor.node_terms(gains), omega,
                rotor.rational() ? VectorXd(gains) : VectorXd()};
}

// Where a solve in double falls short (refine.hpp solve_refined): ||K|| >=
// kRefineConditioning |lambda|^2 ||M||.
bool ill_conditioned(const Rotor& rotor, Complex lambda) {
  const auto& nrm = rotor.norms();
  return nrm.K >= kRefineConditioning * std::norm(lambda) * nrm.M;
}

}  // namespace

void pencil_product(const Rotor& rotor, double omega,
                    const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                    const Eigen::Ref<const VectorXcd>& u, VectorXcd& r) {
  VectorXcd w;
  Complex half;
  residual(rotor, pieces(rotor, omega, gains), lambda, u, true, r, w, half);
}

void derivative_products(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                         const Eigen::Ref<const VectorXcd>& u, VectorXcd& w,
                         Complex& uMu, bool transposed) {
  const Pieces pc = pieces(rotor, omega, gains);
  VectorXcd r;
  // (with structural damping the residual's compensated products, for Cc u in w:
  // Cc = eta Kc cancels along the shaft; in double, d lambda / d kd of the rigid
  // modes at x300 with built controllers was 1.4e-7 off)
  residual(rotor, pc, lambda, u, rotor.norms().C > 0.0, r, w, uMu, transposed);
}

Complex half_second_product(const Rotor& rotor, const Eigen::Ref<const VectorXd>& gains,
                            Complex lambda, const Eigen::Ref<const VectorXcd>& w,
                            const Eigen::Ref<const VectorXcd>& u) {
  // T'' = 2 M + kappa C''(lambda) at (actuator, sensor)
  const SymBand& M = rotor.mass();
  const Index n = rotor.n_dof(), bw = M.bandwidth();
  Complex out = 0.0;
  for (Index j = 0; j < n; ++j) {
    for (Index d = 0; d <= bw && j + d < n; ++d) {
      const double m = M.data()(d, j);
      out += m * w(j + d) * u(j);
      if (d > 0) out += m * w(j) * u(j + d);
    }
  }
  std::vector<Jet> z;
  rotor.controller_terms(gains, lambda, z);
  for (std::size_t b = 0; b < z.size(); ++b) {
    const Index bi = static_cast<Index>(b);
    out += 0.5 * z[b].d2 * w(rotor.term_dof(bi)) * u(rotor.term_sensor_dof(bi));
  }
  return out;
}

namespace {

// P = T(lambda) (pencil()) in the storage of P (no allocation when P already has
// the pencil's shape: a Newton iteration's Jacobians), from the pieces pc. With
// `lo`, each entry's rounding error there too, so that P + lo is T(lambda) with
// every sum exact (the terms themselves rounded, Kc's as stored): the entries of
// an extended solver (bordered.hpp): Kc + lambda Cc exact, added by TwoSum to the
// rest, then the bearings' and controllers' terms by TwoSum.
void fill_pencil(const Rotor& rotor, const Pieces& pc, Complex lambda, bool transposed,
                 bool shaft_stiffness, ComplexBand& P, ComplexBand* lo = nullptr) {
  const Index n = rotor.n_dof(), bw = rotor.mass().bandwidth();
  const double with_kc = shaft_stiffness ? 1.0 : 0.0;
  for (ComplexBand* B : {&P, lo}) {
    if (!B) continue;
    if (B->same_shape(n, bw, bw)) {
      B->set_zero_outside(bw);  // (the diagonals |i - j| <= bw are all written below)
      B->terms().clear();
    } else {
      *B = ComplexBand(n, bw, bw);
    }
  }
  const Complex lam2 = lambda * lambda, jw(0.0, -pc.omega);
  // lambda^2 m + lambda (c + jw g) + k into (i, j) (m, c, g, k: the entries of Mc,
  // Cc, G, Kc). With `lo`, k + lambda c exactly (TwoProd by fma, TwoSum): both
  // cancel along the shaft (Cc = eta Kc for stiffness-proportional damping), the
  // rest rounded once.
  const auto put = [&](Index i, Index j, double m, double c, double g, double k) {
    if (!lo) {
      P(i, j) = lam2 * m + lambda * (c + jw * g) + k;
      return;
    }
    const Complex rest = lam2 * m + lambda * (jw * g);
    const double pr = lambda.real() * c, er = std::fma(lambda.real(), c, -pr);
    const double pi = lambda.imag() * c, ei = std::fma(lambda.imag(), c, -pi);
    const DoubleDouble s1 = dd::two_sum(k, pr), s2 = dd::two_sum(s1.hi, rest.real());
    const DoubleDouble s3 = dd::two_sum(pi, rest.imag());
    P(i, j) = Complex(s2.hi, s3.hi);
    (*lo)(i, j) = Complex(s1.lo + s2.lo + er, s3.lo + ei);
  };
  const SymBand &Ms = rotor.mass(), &Cs = rotor.structural_damping(),
                &Gs = rotor.gyroscopic(), &Ks = rotor.structural_stiffness();
  if (Cs.bandwidth() == bw && Gs.bandwidth() == bw && Ks.bandwidth() == bw) {
    // (the usual case: one band layout, read straight from the storage)
    const double *Mb = Ms.data().data(), *Cb = Cs.data().data(), *Gb = Gs.data().data(),
                 *Kb = Ks.data().data();
    const Index ld = bw + 1;
    for (Index j = 0; j < n; ++j) {
      for (Index d = 0; d <= bw && j + d < n; ++d) {
        const Index e = d + j * ld;  // (j + d, j)
        put(j + d, j, Mb[e], Cb[e], Gb[e], with_kc * Kb[e]);
        if (d > 0) P(j, j + d) = P(j + d, j);
        if (d > 0 && lo) (*lo)(j, j + d) = (*lo)(j + d, j);
      }
    }
  } else {
    for (Index j = 0; j < n; ++j) {
      for (Index d = 0; d <= bw && j + d < n; ++d) {
        const Index i = j + d;
        put(i, j, Ms(i, j), Cs(i, j), Gs(i, j), with_kc * Ks(i, j));
        P(j, i) = P(i, j);
        if (lo) (*lo)(j, i) = (*lo)(i, j);
      }
    }
  }
  // z added to (i, j), its rounding error into lo
  const auto add = [&](Index i, Index j, Complex z) {
    if (lo) {
      const DoubleDouble re = dd::two_sum(P(i, j).real(), z.real());
      const DoubleDouble im = dd::two_sum(P(i, j).imag(), z.imag());
      P(i, j) = Complex(re.hi, im.hi);
      (*lo)(i, j) += Complex(re.lo, im.lo);
    } else {
      P(i, j) += z;
    }
  };
  const NodeTerms& t = pc.terms;
  for (std::size_t b = 0; b < t.dof.size(); ++b)
    add(t.dof[b], t.dof[b], lambda * t.c(b) + t.k(b));
  if (rotor.rational()) {  // kappa C(lambda) (or Z) at the bearings
    std::vector<Jet> z;
    rotor.controller_terms(pc.gains, lambda, z);
    for (std::size_t b = 0; b < z.size(); ++b) {
      const Index a = rotor.term_dof(static_cast<Index>(b));
      const Index s = rotor.term_sensor_dof(static_cast<Index>(b));
      const Complex g = z[b].value;
      if (std::abs(a - s) <= bw) {
        if (transposed) {
          add(s, a, g);
        } else {
          add(a, s, g);
        }
        continue;
      }
      // a sensor beyond the band (a fine mesh): g on the actuator's diagonal, as a
      // collocated controller, and the difference as a rank-one term
      add(a, a, g);
      P.terms().push_back(diagonal_and_rank_one(a, s, g, transposed));
    }
  }
}

}  // namespace

bool needs_extended(const Rotor& rotor, Complex lambda) {
  const auto& nrm = rotor.norms();
  const double n = static_cast<double>(rotor.n_dof());
  return rotor.n_dof() > kMaxDenseBordered &&
         n * std::numeric_limits<double>::epsilon() * nrm.K >=
             kExtendedRounding * std::norm(lambda) * nrm.M;
}

BorderedSolver pencil_solver(const Rotor& rotor, double omega,
                             const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                             bool transposed, const Eigen::Ref<const VectorXcd>& b,
                             const Eigen::Ref<const VectorXcd>& c, Complex d) {
  const Pieces pc = pieces(rotor, omega, gains);
  ComplexBand P(0, 0, 0);
  if (!needs_extended(rotor, lambda)) {
    fill_pencil(rotor, pc, lambda, transposed, true, P);
    return BorderedSolver(std::move(P), b, c, d);
  }
  ComplexBand lo(0, 0, 0);
  fill_pencil(rotor, pc, lambda, transposed, true, P, &lo);
  return BorderedSolver(std::move(P), lo, b, c, d);
}

void extended_pencil(const Rotor& rotor, double omega,
                     const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                     bool transposed, ComplexBand& P, ComplexBand& lo) {
  fill_pencil(rotor, pieces(rotor, omega, gains), lambda, transposed, true, P, &lo);
}

ComplexBand pencil(const Rotor& rotor, double omega,
                   const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                   bool transposed, bool shaft_stiffness) {
  const Index kb = rotor.mass().bandwidth();
  ComplexBand P(rotor.n_dof(), kb, kb);
  fill_pencil(rotor, pieces(rotor, omega, gains), lambda, transposed, shaft_stiffness,
              P);
  return P;
}

void solve_refined(const Rotor& rotor, double omega,
                   const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                   bool transposed, const VectorXcd& b, const VectorXcd& c, Complex d,
                   const BorderedSolver& solver, MatrixXcd& X, double tol,
                   int max_steps, int inner) {
  const Index n = rotor.n_dof(), p = X.cols();
  // Only where the solve in double falls short: cond(B) grows as
  // ||K|| / (|lambda|^2 ||M||) (both as l_e^-4), which is ~7e5 for the flywheel's
  // lowest mode (its dlambda then good to ~3e-10) and 4e7 with its mesh split 4
  // times (7e-8); below the gate (1e7) dlambda keeps errors up to ~2e-8 and du up
  // to ~1e-6, which the gradient of J does not feel (the same at x50 without the
  // gate).
  const auto plain = [&] { solver.solve(X, true, tol); };
  if (p == 0 || !X.allFinite() || !ill_conditioned(rotor, lambda)) {
    plain();
    return;
  }
  const MatrixXcd F = X;
  const Pieces pc = pieces(rotor, omega, gains);
  VectorXcd r, w;
  Complex half;
  ResidualWork work;
  // B Z for the columns of Z, Kc z in twice the precision (residual()).
  const auto apply = [&](const MatrixXcd& Z, MatrixXcd& out) {
    out.resize(n + 1, Z.cols());
    for (Index k = 0; k < Z.cols(); ++k) {
      residual(rotor, pc, lambda, Z.col(k).head(n), true, r, w, half, transposed,
               &work);
      out.col(k).head(n) = r + b * Z(n, k);
      out(n, k) = (c.transpose() * Z.col(k).head(n))(0) + d * Z(n, k);
    }
  };
  // GMRES-IR: an outer iterative refinement on the true preconditioned residual
  // S = Q^-1 (F - B X) (Q^-1 the solve in double, `solver`, good to eps cond;
  // B X with Kc X in twice the precision), each correction Q^-1 B dX = S by
  // `inner` steps of GMRES whose first basis vector is S itself. Q^-1 B = I + E
  // with ||E|| ~ eps cond, its few large directions those of the modes next to
  // lambda: plain refinement removes E by ~0.2 per step for the rigid modes of the
  // flywheel split 100 times (8 steps), GMRES in 1 or 2. GMRES's own residual
  // estimate is not trusted (Q^-1 rounds differently for each right-hand side, so
  // it is not a fixed operator: the estimate was seen 1e4 below the true
  // residual): the outer loop measures S and stops where it is below 1e-9 of the
  // column (the accuracy of the solve in double below the gate,
  // kRefineConditioning) or shrinks by less than 10x a step, after at most
  // max_steps products in all. Against a double-double reference on that mesh
  // (test_large_models.py): du to 4e-14..3e-10 for the rigid modes, 5e-14..6e-13
  // for the flexible ones (with Kc X in long double: 4e-8..8e-7 and 2e-10..5e-10);
  // GMRES alone, trusting its estimate, left 4e-9..1.2e-8 on the flexible ones,
  // and one refinement step after 2 GMRES steps 1e-5 on the rigid ones. Where Q
  // is poorer (x300) the small S is no proof (refine.hpp): sensitivity.cpp checks.
  // Q^-1 Z in place, false if the solve fails or is not finite; the fallback is
  // the checked plain solve (which throws as it would have)
  const auto precondition = [&](MatrixXcd& Z) {
    try {
      solver.solve(Z, false);
    } catch (const NumericalError&) {
      return false;
    }
    return Z.allFinite();
  };
  const auto fall_back = [&] {
    X = F;
    plain();
  };
  MatrixXcd S = F;
  if (!precondition(S)) return fall_back();
  const double stop = 1e-9;
  const Index depth = inner;  // GMRES steps per correction
  std::vector<double> last(static_cast<std::size_t>(p),
                           std::numeric_limits<double>::infinity());
  std::vector<Index> active;
  int products = 0;
  bool first = true;
  MatrixXcd Y, W;
  if (solver.extended()) {
    // An extended solve (double-double) is as accurate as its factor is close to
    // B: at a converged pair Newton's Jacobian is within its last step (~1e-13) of
    // it. So Q^-1 F itself, checked by one true residual; the columns that it does
    // not serve go on to GMRES-IR from there.
    X = S;
    apply(X, W);
    ++products;
    W = F - W;
    if (!precondition(W)) return fall_back();
    for (Index k = 0; k < p; ++k) {
      const double size = X.col(k).norm(), res = W.col(k).norm();
      if (!(res <= 0.5 * size)) return fall_back();
      if (res <= stop * size) {
        X.col(k) += W.col(k);  // (the correction: as the loop's last step below)
        continue;
      }
      S.col(k) = W.col(k);
      last[static_cast<std::size_t>(k)] = res;
      active.push_back(k);
    }
    first = false;
  } else {
    X.setZero();
    for (Index k = 0; k < p; ++k) active.push_back(k);
  }
  while (!active.empty()) {
    // corrections dX of the active columns by GMRES on Q^-1 B dX = S
    const Index q = static_cast<Index>(active.size());
    std::vector<MatrixXcd> V(static_cast<std::size_t>(q));
    std::vector<MatrixXcd> H(static_cast<std::size_t>(q));
    std::vector<VectorXcd> g(static_cast<std::size_t>(q)), cs(g), sn(g);
    std::vector<Index> dim(static_cast<std::size_t>(q), 0);
    std::vector<Index> running;
    for (Index a = 0; a < q; ++a) {
      const std::size_t i = static_cast<std::size_t>(a);
      const double beta = S.col(active[i]).norm();
      if (!(beta > 0.0)) continue;
      V[i].resize(n + 1, depth + 1);
      H[i] = MatrixXcd::Zero(depth + 1, depth);
      g[i] = VectorXcd::Zero(depth + 1);
      cs[i].resize(depth);
      sn[i].resize(depth);
      V[i].col(0) = S.col(active[i]) / beta;
      g[i](0) = beta;
      running.push_back(a);
    }
    for (Index j = 0; j < depth && !running.empty(); ++j) {
      Y.resize(n + 1, static_cast<Index>(running.size()));
      for (std::size_t r2 = 0; r2 < running.size(); ++r2)
        Y.col(static_cast<Index>(r2)) = V[static_cast<std::size_t>(running[r2])].col(j);
      apply(Y, W);
      ++products;
      if (!precondition(W)) return fall_back();
      std::vector<Index> still;
      for (std::size_t r2 = 0; r2 < running.size(); ++r2) {
        const std::size_t i = static_cast<std::size_t>(running[r2]);
        VectorXcd v = W.col(static_cast<Index>(r2));
        MatrixXcd& Hi = H[i];
        for (Index l = 0; l <= j; ++l) {  // modified Gram-Schmidt
          Hi(l, j) = V[i].col(l).dot(v);  // (dot: the first argument conjugated)
          v -= Hi(l, j) * V[i].col(l);
        }
        const double h = v.norm();
        for (Index l = 0; l < j; ++l) {  // the earlier rotations on column j
          const Complex t = cs[i](l) * Hi(l, j) + sn[i](l) * Hi(l + 1, j);
          Hi(l + 1, j) = -std::conj(sn[i](l)) * Hi(l, j) + cs[i](l) * Hi(l + 1, j);
          Hi(l, j) = t;
        }
        // the rotation [c s; -conj(s) c], c real, taking (H(j, j), h) to (rho, 0)
        const Complex hjj = Hi(j, j);
        const double ajj = std::abs(hjj), rho = std::hypot(ajj, h);
        if (!(rho > 0.0)) continue;
        const Complex phase = ajj > 0.0 ? hjj / ajj : Complex(1.0);
        cs[i](j) = ajj / rho;
        sn[i](j) = phase * h / rho;
        Hi(j, j) = phase * rho;
        g[i](j + 1) = -std::conj(sn[i](j)) * g[i](j);
        g[i](j) = cs[i](j) * g[i](j);
        dim[i] = j + 1;
        if (h > 0.0 && j + 1 < depth) {
          V[i].col(j + 1) = v / h;
          still.push_back(running[r2]);
        }
      }
      running.swap(still);
    }
    for (Index a = 0; a < q; ++a) {
      const std::size_t i = static_cast<std::size_t>(a);
      const Index m = dim[i];
      if (m == 0) {  // (S = 0, or no step: S is the correction, plain refinement)
        X.col(active[i]) += S.col(active[i]);
        continue;
      }
      const VectorXcd y =
          H[i].topLeftCorner(m, m).triangularView<Eigen::Upper>().solve(g[i].head(m));
      X.col(active[i]) += V[i].leftCols(m) * y;
    }
    if (!X.allFinite()) return fall_back();
    // the true preconditioned residual of the active columns
    Y.resize(n + 1, q);
    for (Index a = 0; a < q; ++a) Y.col(a) = X.col(active[static_cast<std::size_t>(a)]);
    apply(Y, W);
    ++products;
    for (Index a = 0; a < q; ++a)
      W.col(a) = F.col(active[static_cast<std::size_t>(a)]) - W.col(a);
    if (!precondition(W)) return fall_back();
    std::vector<Index> still;
    for (Index a = 0; a < q; ++a) {
      const Index k = active[static_cast<std::size_t>(a)];
      const double size = X.col(k).norm(), res = W.col(a).norm();
      // (after the first correction the error is still above half the column: the
      // solve is no better than that, refinement cannot help; the checked solve)
      if (first && !(res <= 0.5 * size)) return fall_back();
      double& prev = last[static_cast<std::size_t>(k)];
      if (res <= stop * size || !(res < 0.1 * prev) || products >= max_steps) {
        if (res < prev) X.col(k) += W.col(a);  // (the last correction, if smaller)
        continue;
      }
      prev = res;
      S.col(k) = W.col(a);
      still.push_back(k);
    }
    active.swap(still);
    first = false;
  }
}

bool null_vector(const Rotor& rotor, double omega,
                 const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                 VectorXcd& u) {
  const Index n = rotor.n_dof();
  VectorXcd e = VectorXcd::Zero(n);
  e(n - 1) = 1.0;
  const BorderedBandLU lu(pencil(rotor, omega, gains, lambda), e, e, 0.0);
  if (!lu.ok()) return false;
  VectorXcd x = VectorXcd::Zero(n + 1);
  x(n) = 1.0;
  lu.solve(x);
  if (!x.allFinite()) return false;
  u = x.head(n);
  return true;
}

double relative_residual(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                         const Eigen::Ref<const VectorXcd>& u) {
  const Pieces pc = pieces(rotor, omega, gains);
  VectorXcd r, w;
  Complex uMu;
  residual(rotor, pc, lambda, u, true, r, w, uMu);
  const double a = std::abs(lambda);
  const auto& nrm = rotor.norms();
  const double normD = nrm.C + std::abs(omega) * nrm.G +
                       (pc.terms.c.size() ? pc.terms.c.cwiseAbs().maxCoeff() : 0.0);
  double normK = nrm.K + (pc.terms.k.size() ? pc.terms.k.cwiseAbs().maxCoeff() : 0.0);
  std::vector<Jet> z;
  rotor.controller_terms(pc.gains, lambda, z);
  double largest = 0.0;
  for (const Jet& t : z) largest = std::max(largest, std::abs(t.value));
  normK += largest;
  const double denom = (a * a * nrm.M + a * normD + normK) * u.cwiseAbs().maxCoeff();
  return r.cwiseAbs().maxCoeff() / denom;
}

namespace {

// Newton turns to refined corrections (solve_refined, at most
// kRefinedNewtonProducts products each) where a step is more than kLinearNewton
// of the last: the flywheel's rigid modes at x100 went 0.1 per step (8 steps
// did not reach the tolerance), refined 2-3 steps in all.
constexpr double kLinearNewton = 0.02;
constexpr int kRefinedNewtonProducts = 2;

// Each thread's storage for the Newton iterations (no allocation once it has the
// model's size): the pencil of a step, the residual's work vectors, and a
// Jacobian handed back by recycle() for the next newton_pair() to factor in.
struct NewtonWork {
  ComplexBand P{0, 0, 0};
  ComplexBand lo{0, 0, 0};  // P's rounding errors, for an extended Jacobian
  ResidualWork residual;
  VectorXcd r, w, w2, F;
  MatrixXcd X;  // a refined correction
  std::optional<BorderedSolver> spare;
};

NewtonWork& newton_work() {
  thread_local NewtonWork work;
  return work;
}

NewtonPair newton_iteration(const Rotor& rotor, double omega,
                            const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                            VectorXcd& u, int max_iter, double tol_lambda,
                            double tol_vector, bool checked) {
  const Index n = rotor.n_dof();
  require_shape("u", u.rows(), u.cols(), n, 1);
  const Pieces pc = pieces(rotor, omega, gains);
  Complex lam = lambda;
  VectorXcd x = u;
  NewtonPair out;
  RefineStatus& status = out.status;
  NewtonWork& ws = newton_work();
  VectorXcd &r = ws.r, &w = ws.w, &F = ws.F;
  Complex uMu;
  double last_step = std::numeric_limits<double>::infinity();
  const double floor = lambda_floor(rotor, pc.terms);
  F.resize(n + 1);
  ComplexBand& P = ws.P;                      // T(lambda) of each step, in one storage
  const Index kb = rotor.mass().bandwidth();  // (fill_pencil's band)
  if (ws.spare && ws.spare->same_shape(n, kb, kb)) out.jacobian = std::move(ws.spare);
  ws.spare.reset();
  bool refined = false;  // Newton's corrections by solve_refined()
  for (int it = 1; it <= max_iter; ++it) {
    // Always in extended precision: with a double residual the rigid-body modes
    // stall near 1e-9 and take more iterations.
    residual(rotor, pc, lam, x, true, r, w, uMu, false, &ws.residual);
    // F = [P u; u^T (2 lambda M + D) u - 1]
    F.head(n) = r;
    F(n) = (x.transpose() * w)(0) - 1.0;
    // Jacobian: [P, (2 lambda M + D) u; 2 u^T (2 lambda M + D), 2 u^T M u]
    try {
      ws.w2 = 2.0 * w;
      if (needs_extended(rotor, lam)) {  // (in double-double: see refine.hpp)
        fill_pencil(rotor, pc, lam, false, true, P, &ws.lo);
        if (out.jacobian) {
          out.jacobian->refactor(P, ws.lo, w, ws.w2, 2.0 * uMu);
        } else {
          out.jacobian.emplace(P, ws.lo, w, ws.w2, 2.0 * uMu);
        }
      } else {
        fill_pencil(rotor, pc, lam, false, true, P);
        if (out.jacobian) {  // (factored in the storage of the last step's)
          out.jacobian->refactor(P, w, ws.w2, 2.0 * uMu);
        } else {
          out.jacobian.emplace(P, w, ws.w2, 2.0 * uMu);
        }
      }
      // A Newton correction needs no residual check of its own: the next
      // residual (Kc u in twice the precision) judges the iterate, and the stopping
      // rule only accepts tiny steps. A band factorization that cannot be trusted
      // shows up as a Newton failure; newton_pair() then runs again with checked
      // solves.
      if (refined) {
        ws.X = F;
        solve_refined(rotor, omega, gains, lam, false, w, ws.w2, 2.0 * uMu,
                      *out.jacobian, ws.X, 1e-11, kRefinedNewtonProducts);
        F = ws.X.col(0);
      } else {
        out.jacobian->solve(F, checked);
      }
    } catch (const NumericalError&) {
      recycle(out);
      return out;
    }
    out.lambda_j = lam;
    out.u_j = x;
    status.iterations = it;
    const double previous = last_step;
    if (newton_update(F, it, floor, tol_lambda, tol_vector, x, lam, last_step)) {
      status.converged = true;
      break;
    }
    // Linear convergence: the Jacobian in double is off by more than Newton
    // tolerates (a fine mesh: Kc's entries ~EI / l^3 rounded in T(lambda), by the
    // same amount at every node of a uniform shaft, ~10 % of the rigid modes'
    // stiffness at x100, more than all of it at x300). The remaining steps refined.
    if (!refined && it >= 2 && last_step > kLinearNewton * previous &&
        ill_conditioned(rotor, lam))
      refined = true;
  }
  if (!status.converged) {
    recycle(out);
    return out;
  }
  lambda = lam;
  u = x;
  return out;
}

}  // namespace

void recycle(NewtonPair& np) {
  if (np.jacobian) newton_work().spare = std::move(np.jacobian);
  np.jacobian.reset();
}

NewtonPair newton_pair(const Rotor& rotor, double omega,
                       const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                       VectorXcd& u, int max_iter, double tol_lambda,
                       double tol_vector) {
  NewtonPair out = newton_iteration(rotor, omega, gains, lambda, u, max_iter,
                                    tol_lambda, tol_vector, false);
  if (out.status.converged) return out;
  recycle(out);
  const int spent = out.status.iterations;
  out = newton_iteration(rotor, omega, gains, lambda, u, max_iter, tol_lambda,
                         tol_vector, true);
  out.status.iterations += spent;
  return out;
}

bool left_vector(const Rotor& rotor, double omega,
                 const Eigen::Ref<const VectorXd>& gains, Complex lambda,
                 const Eigen::Ref<const VectorXcd>& u, VectorXcd& w) {
  // [T(lambda)^T, conj(u); (T'(lambda) u)^T, 0] [w; mu] = [0; 1]: nonsingular for a
  // simple eigenvalue (u^T conj(u) > 0 and (T'u)^T w != 0), and its solution has
  // T^T w = -mu conj(u) ~ 0 and w^T T' u = 1.
  // Then two steps of iterative refinement with the residual T^T w in twice the
  // precision (as Newton's for u): a residual in double would leave w at ~eps cond,
  // 1e-9 for the flexible modes, against ~1e-16 for u.
  const Index n = rotor.n_dof();
  const Pieces pc = pieces(rotor, omega, gains);
  VectorXcd Tu, r, Tw;
  Complex half;
  derivative_products(rotor, omega, gains, lambda, u, Tu, half);
  VectorXcd x = VectorXcd::Zero(n + 1);
  x(n) = 1.0;
  try {
    const BorderedSolver solver =
        pencil_solver(rotor, omega, gains, lambda, true, u.conjugate(), Tu, 0.0);
    solver.solve(x);
    for (int step = 0; step < 2 && x.allFinite(); ++step) {
      VectorXcd F(n + 1);
      residual(rotor, pc, lambda, x.head(n), true, r, Tw, half, true);
      F.head(n) = r + x(n) * u.conjugate();
      F(n) = (Tu.transpose() * x.head(n))(0) - 1.0;
      solver.solve(F, false);
      x -= F;
    }
  } catch (const NumericalError&) {
    return false;
  }
  if (!x.allFinite()) return false;
  w = x.head(n);
  return true;
}

RefineStatus refine_pair(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                         VectorXcd& u, VectorXcd& w, int max_iter, double tol_lambda,
                         double tol_vector) {
  const Index n = rotor.n_dof();
  require_shape("u", u.rows(), u.cols(), n, 1);
  const Pieces pc = pieces(rotor, omega, gains);
  Complex lam = lambda;
  VectorXcd x = u, left;
  RefineStatus status;
  const double floor = lambda_floor(rotor, pc.terms);
  VectorXcd r, Tu, Tw, F(n + 1);
  Complex half;
  double last_step = std::numeric_limits<double>::infinity();
  for (int it = 1; it <= max_iter; ++it) {
    // the left vector at the current iterate, then a Newton step of (u, lambda)
    // with the normalization left^T T'(lambda) u = 1 (left fixed)
    if (!left_vector(rotor, omega, gains, lam, x, left)) return status;
    residual(rotor, pc, lam, x, true, r, Tu, half);
    VectorXcd Tl;
    derivative_products(rotor, omega, gains, lam, left, Tl, half, true);  // T'^T left
    F.head(n) = r;
    F(n) = (left.transpose() * Tu)(0) - 1.0;
    try {
      const BorderedSolver J =
          pencil_solver(rotor, omega, gains, lam, false, Tu, Tl,
                        2.0 * half_second_product(rotor, gains, lam, left, x));
      J.solve(F);
    } catch (const NumericalError&) {
      return status;
    }
    status.iterations = it;
    if (newton_update(F, it, floor, tol_lambda, tol_vector, x, lam, last_step)) {
      status.converged = true;
      break;
    }
  }
  if (!status.converged || !left_vector(rotor, omega, gains, lam, x, left)) {
    status.converged = false;
    return status;
  }
  // the gauge: u and w of equal size (w^T T' u = 1 is kept), u's sign rule
  const double a = std::sqrt(max_mag(left) / max_mag(x));
  x *= a;
  left /= a;
  if (fix_sign(x)) left = -left;
  status.residual = relative_residual(rotor, omega, gains, lam, x);
  lambda = lam;
  u = x;
  w = left;
  return status;
}

RefineStatus refine_mode(const Rotor& rotor, double omega,
                         const Eigen::Ref<const VectorXd>& gains, Complex& lambda,
                         VectorXcd& u, int max_iter) {
  constexpr double eps = std::numeric_limits<double>::epsilon();
  Complex lam = lambda;
  VectorXcd x = u;
  NewtonPair np = newton_pair(rotor, omega, gains, lam, x, max_iter, 8 * eps, 1e-12);
  recycle(np);
  RefineStatus status = np.status;
  if (!status.converged) return status;
  status.residual = relative_residual(rotor, omega, gains, lam, x);
  lambda = lam;
  u = x;
  return status;
}

}  // namespace ambopt
