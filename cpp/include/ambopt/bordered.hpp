// LU factorization of a bordered band matrix
//
//     B = [ P    b ]      P complex n x n with kl sub- and ku super-diagonals,
//         [ c^T  d ]      b, c dense vectors, d a scalar,
//
// the matrix of the eigenpair sensitivity system (paper eq. 2-18 / 2-23) and of
// Newton's method on (lambda^2 M + lambda D + K) u = 0 with the normalization
// (2-13). At an eigenvalue P itself is singular while B is not, so plain block
// elimination (solves with P) would be unstable. Instead columns 0 .. n-2 of P are
// eliminated with partial pivoting among P's rows (the border row is eliminated
// alongside, never a pivot), and the remaining 2 x 2 block [P(n-1, n-1), b; c, d]
// is solved with pivoting. This is stable as long as the leading n-1 columns of P
// keep full rank, which for a simple eigenvalue means the eigenvector's last entry
// is not negligible; `ok()` reports a pivot that failed this test, and the caller
// then falls back to a dense factorization. Cost O(n (kl + ku) kl) per factor and
// O(n (kl + ku)) per right-hand side: linear in the number of elements.
#pragma once

#include <cmath>
#include <optional>
#include <vector>

#include "ambopt/double_double.hpp"
#include "ambopt/types.hpp"

namespace ambopt {

// A rank-one term x y^T of a matrix beyond its band, x and y with at most two
// entries each (index, value; an unused entry has value 0): a sensor beside its
// actuator, far from it on a fine mesh (kappa C(lambda) at (actuator, sensor)),
// which as a band entry would widen the band to their distance.
struct RankOne {
  Index xi[2] = {0, 0}, yi[2] = {0, 0};
  Complex x[2] = {0.0, 0.0}, y[2] = {0.0, 0.0};
  // S x y^T S for S = diag(s) (s indexable by the DOF).
  template <class Scale>
  void scale(const Scale& s) {
    for (int e = 0; e < 2; ++e) {
      x[e] *= s[xi[e]];
      y[e] *= s[yi[e]];
    }
  }
  // A bound of its entries' sizes (|re| + |im|), for the matrix's norm.
  double size() const {
    const auto mag = [](Complex z) { return std::abs(z.real()) + std::abs(z.imag()); };
    return (mag(x[0]) + mag(x[1])) * (mag(y[0]) + mag(y[1]));
  }
};

// The entry g at (a, s) far off the band as g at (a, a), in the band, plus the
// rank-one term g e_a (e_s - e_a)^T returned (transposed: g at (s, a), the term
// g (e_s - e_a) e_a^T): the matrix is the same, and without the term its band is
// that of a collocated controller.
RankOne diagonal_and_rank_one(Index a, Index s, Complex g, bool transposed);

// General complex band matrix with room for the fill of partial pivoting
// (LAPACK layout: ab(kl + ku + i - j, j) = A(i, j)), plus rank-one terms beyond the
// band: A = band + sum x y^T (terms(); none for most rotors).
class ComplexBand {
 public:
  ComplexBand(Index n, Index kl, Index ku);
  Index size() const { return m_n; }
  Index kl() const { return m_kl; }
  Index ku() const { return m_ku; }
  // Entry (i, j) for max(0, j - ku) <= i <= min(n - 1, j + kl) before factoring.
  Complex& operator()(Index i, Index j) { return m_ab(m_kl + m_ku + i - j, j); }
  Complex operator()(Index i, Index j) const { return m_ab(m_kl + m_ku + i - j, j); }
  MatrixXcd dense() const;
  // The storage: entry (i, j) at data()[kl + ku + i - j + j * ld()].
  Complex* data() { return m_ab.data(); }
  const Complex* data() const { return m_ab.data(); }
  Index ld() const { return m_ab.rows(); }
  // The rank-one terms beyond the band (the solvers apply them by the
  // Sherman-Morrison-Woodbury formula: LowRankUpdate).
  std::vector<RankOne>& terms() { return m_terms; }
  const std::vector<RankOne>& terms() const { return m_terms; }
  // All entries (and the fill rows) to 0, keeping the storage; no terms.
  void set_zero() {
    m_ab.setZero();
    m_terms.clear();
  }
  // Every entry to 0 but the diagonals |i - j| <= d, which the caller then writes
  // in full (a pencil's own band): the fill rows and the outer diagonals only. The
  // storage of those diagonals outside the matrix (its corners) keeps its zeros
  // from construction: only a factorization writes there, and BorderedBandLU
  // factors its own copy.
  void set_zero_outside(Index d);
  bool same_shape(Index n, Index kl, Index ku) const {
    return m_n == n && m_kl == kl && m_ku == ku;
  }

 private:
  friend class BorderedBandLU;
  friend class BorderedSolver;
  Index m_n, m_kl, m_ku;
  MatrixXcd m_ab;
  std::vector<RankOne> m_terms;
};

// The rank-one terms of a band matrix (ComplexBand::terms()) added to a factored
// base B0 (a band LU of the band alone, bordered or not): B = B0 + X Y^T, solved
// by the Sherman-Morrison-Woodbury formula x = y - Z (I + Y^T Z)^-1 Y^T y,
// y = B0^-1 f, Z = B0^-1 X (one solve per term, at the factorization). With the
// controller's term moved onto the actuator's diagonal (refine.cpp fill_pencil,
// frequency.cpp ShiftedBand) B0 is the rotor with collocated control, regular
// wherever B is; the callers' residual checks and refinements judge the result.
class LowRankUpdate {
 public:
  // Z and the capacitance I + Y^T Z for the terms scaled by diag(scale) on both
  // sides (scale empty: unscaled), `rows` the size of B0 (n, or n + 1 with a
  // border; the terms' indices are below n). `solve_base(Z)` solves B0 in place.
  // False if the capacitance is near singular.
  template <class Solve>
  bool factor(const std::vector<RankOne>& terms,
              const Eigen::Ref<const VectorXd>& scale, Index n, Index rows,
              Solve&& solve_base) {
    set_terms(terms, scale, n, rows);
    if (m_terms.empty()) return true;
    solve_base(m_Z);
    return finish();
  }
  // x <- x - Z (I + Y^T Z)^-1 Y^T x for each column of x (rows x k), x = B0^-1 f.
  void apply(Eigen::Ref<MatrixXcd> x) const;
  bool empty() const { return m_terms.empty(); }

 private:
  void set_terms(const std::vector<RankOne>& terms,
                 const Eigen::Ref<const VectorXd>& scale, Index n,
                 Index rows);    // m_terms scaled, m_Z = X
  bool finish();                 // the capacitance from m_Z, factored
  std::vector<RankOne> m_terms;  // scaled
  MatrixXcd m_Z;                 // B0^-1 X, rows x m
  MatrixXcd m_cap_inv;           // (I + Y^T Z)^-1, m x m
};

// The final 2x2 block of a bordered band LU (rows/columns {n-1, border}),
// factored: a10 the multiplier, a11 the last pivot; `swapped`: its rows exchanged.
template <class S>
struct Block2 {
  S a00{}, a01{}, a10{}, a11{};
  bool swapped = false;
};

class BorderedBandLU {
 public:
  // Factors B; `P` is consumed (its storage holds the factors).
  BorderedBandLU(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                 const Eigen::Ref<const VectorXcd>& c, Complex d);
  // Factors another B of the same shape in this object's storage (no allocation):
  // a Newton iteration's Jacobians, one per step.
  void refactor(const ComplexBand& P, const Eigen::Ref<const VectorXcd>& b,
                const Eigen::Ref<const VectorXcd>& c, Complex d);
  // False if a pivot of the band part was negligible (see the header comment) or
  // the final 2 x 2 block is singular; solve() must not be used then.
  bool ok() const { return m_ok; }
  // Solves B [x; y] = rhs for each column of rhs ((n + 1) x k), in place.
  void solve(Eigen::Ref<MatrixXcd> rhs) const;

 private:
  void factor(Complex d);                            // of m_P, m_col, m_row as set
  void solve_base(Eigen::Ref<MatrixXcd> rhs) const;  // B0 (the band alone)
  ComplexBand m_P;          // L multipliers below, U on and above the diagonal
  Eigen::VectorXi m_pivot;  // row swapped with row j at step j
  VectorXcd m_inv_diag;     // 1 / U(j, j), j < n - 1
  VectorXcd m_col;          // border column, transformed
  VectorXcd m_row;          // border row multipliers (first n-1 entries)
  Block2<Complex> m_last;   // final 2x2 block
  LowRankUpdate m_update;   // m_P's terms beyond the band
  bool m_ok = true;
};

// BorderedBandLU's factorization in complex double-double arithmetic
// (double_double.hpp, ~4x the time), of a matrix given as the exact sum of two
// bands, hi + lo: the pencil's entries formed without rounding (refine.hpp
// extended_pencil()). On fine meshes the entries of T(lambda) near the diagonal
// are the shaft's EI / l^3 (1e19 at 21000 elements of the flywheel) against a
// bearing's 1e5 N/m: in double, the factors of T(lambda) lose the rigid modes'
// stiffness altogether, in double-double they keep it to ~1e-32 cond.
class ExtendedBorderedLU {
 public:
  // Factors [S (hi + lo) S, S b; (S c)^T, d], S = diag(scale); `scale` must hold
  // powers of two (then S's products are exact). Reuses the storage of an earlier
  // factor of the same size.
  void factor(const ComplexBand& hi, const ComplexBand& lo,
              const Eigen::Ref<const VectorXd>& scale,
              const Eigen::Ref<const VectorXcd>& b,
              const Eigen::Ref<const VectorXcd>& c, Complex d);
  bool ok() const { return m_ok; }
  // Solves the scaled system for each column of rhs ((n + 1) x k) in place, in
  // double-double (the result rounded to double).
  void solve(Eigen::Ref<MatrixXcd> rhs) const;

 private:
  void solve_base(Eigen::Ref<MatrixXcd> rhs) const;  // B0 (the band alone)
  Index m_n = 0, m_kl = 0, m_ku = 0;
  std::vector<ComplexDD> m_ab;  // LAPACK band layout as ComplexBand's
  std::vector<ComplexDD> m_inv_diag, m_col, m_row;
  std::vector<int> m_pivot;
  Block2<ComplexDD> m_last;
  LowRankUpdate m_update;  // hi's terms beyond the band (in double)
  bool m_ok = false;
};

// B factored once for many solves: a symmetric diagonal scaling, then
// BorderedBandLU. Each solve() checks the residual (up to two steps of iterative
// refinement) and falls back to a dense LU of B when the band solve stays
// inaccurate (only for n <= kMaxDenseBordered; larger models get NumericalError).
// solve() throws NumericalError if the result is not finite (B singular).
constexpr Index kMaxDenseBordered = 2000;
//
// Extended: B = [P + lo, b; c^T, d] with P + lo the exact sum of two bands, factored
// in double-double (ExtendedBorderedLU; the scaling rounded to powers of two).
// Its solve() is that factorization's, rounded to double, with no residual check
// in double (which could not see its accuracy): the callers refine it with the
// residual in twice the precision (refine.hpp solve_refined).
class BorderedSolver {
 public:
  BorderedSolver(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                 const Eigen::Ref<const VectorXcd>& c, Complex d);
  BorderedSolver(ComplexBand P, const ComplexBand& lo,
                 const Eigen::Ref<const VectorXcd>& b,
                 const Eigen::Ref<const VectorXcd>& c, Complex d);
  // Scales and factors another B with P of the same shape in this object's storage
  // (no allocation): a Newton iteration's Jacobians, one per step. Only P's band
  // entries are read: the fill rows and corners stay those of the first P (zero
  // for a band from pencil() or the ComplexBand constructor).
  void refactor(const ComplexBand& P, const Eigen::Ref<const VectorXcd>& b,
                const Eigen::Ref<const VectorXcd>& c, Complex d);
  // The same for an extended B (P + lo); either kind of solver takes either.
  void refactor(const ComplexBand& P, const ComplexBand& lo,
                const Eigen::Ref<const VectorXcd>& b,
                const Eigen::Ref<const VectorXcd>& c, Complex d);
  bool extended() const { return m_extended; }
  Index size() const { return m_P.size(); }  // n (B is n + 1 square)
  // Whether refactor() takes a P of this shape.
  bool same_shape(Index n, Index kl, Index ku) const {
    return m_P.same_shape(n, kl, ku);
  }
  // Solves B X = rhs for each column of rhs ((n + 1) x k), in place. With
  // `checked` false the residual check (and with it the refinement and the dense
  // fallback) is skipped whenever the band factorization succeeded.
  // `tol`: the accepted residual, relative to ||B|| ||x|| + ||f|| (smaller: up to
  // two steps of iterative refinement even for a backward-stable solve).
  void solve(Eigen::Ref<MatrixXcd> rhs, bool checked = true, double tol = 1e-11) const;

 private:
  MatrixXcd residual(const MatrixXcd& x, const MatrixXcd& f) const;
  // refactor()'s shape test (InvalidArgument), and its scaled copy of B into
  // m_P, m_b, m_c, m_d with m_S as set
  void check_shape(const ComplexBand& P, const Eigen::Ref<const VectorXcd>& b,
                   const Eigen::Ref<const VectorXcd>& c) const;
  void set_scaled(const ComplexBand& P, const Eigen::Ref<const VectorXcd>& b,
                  const Eigen::Ref<const VectorXcd>& c, Complex d);
  void prepare(Complex d);  // scaling and norm of m_P, m_b, m_c as set
  VectorXd m_S;             // the scaling (declared first: m_P's initializer sets it)
  ComplexBand m_P;          // scaled, unfactored (residuals, dense fallback)
  VectorXcd m_b, m_c;
  Complex m_d;
  double m_norm = 0.0;                 // infinity norm of the scaled B (column sums)
  std::optional<BorderedBandLU> m_lu;  // (kept while extended: refactor reuses it)
  ExtendedBorderedLU m_xlu;
  bool m_extended = false;
};

// One-shot: BorderedSolver(P, b, c, d).solve(rhs).
void solve_bordered(ComplexBand P, const Eigen::Ref<const VectorXcd>& b,
                    const Eigen::Ref<const VectorXcd>& c, Complex d,
                    Eigen::Ref<MatrixXcd> rhs);

}  // namespace ambopt
