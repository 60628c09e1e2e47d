// The bordered band LU's kernels (bordered.hpp), written once for both scalars:
// Complex (BorderedBandLU, bordered.cpp) and ComplexDD (ExtendedBorderedLU,
// extended_bordered.cpp). Private to the core: included by those two files only.
#pragma once

#include <algorithm>
#include <cmath>
#include <utility>

#include "ambopt/bordered.hpp"

namespace ambopt::band_kernel {

inline double mag1(const Complex& z) { return std::abs(z.real()) + std::abs(z.imag()); }
inline Complex reciprocal(const Complex& z) { return 1.0 / z; }

// The band kernels, written once for both scalars (Complex, and ComplexDD of
// ExtendedBorderedLU), with the bandwidths as template parameters: KL = KU = 3 is
// every rotor model (Hermite beam elements couple neighbouring nodes only) and lets
// the compiler unroll the inner loops; KL = KU = 0 reads them at run time. Entry
// (i, j) of the band is a[kv + i - j + j * ld] (LAPACK layout, kv = kl + ku).
template <class S, int KL, int KU>
struct BandKernel {
  // LU with partial pivoting of columns 0 .. n-2 (see the header), the border row
  // eliminated alongside. Returns false if a pivot vanishes.
  static bool factor(Index n, Index kl_rt, Index ku_rt, S* a, Index ld, int* pivot,
                     S* inv_diag, S* col, S* row, S& corner, double tiny) {
    const Index kl = KL > 0 ? KL : kl_rt;
    const Index kv = KL > 0 ? KL + KU : kl_rt + ku_rt;
    for (Index j = 0; j + 1 < n; ++j) {
      S* aj = a + kv + j * ld;  // aj[i - j] = A(i, j); A(j, k) = a[kv + j - k + k ld]
      const Index rows = std::min(n - 1 - j, kl);  // below the diagonal
      Index p = 0;
      double best = mag1(aj[0]);
      for (Index i = 1; i <= rows; ++i) {
        const double v = mag1(aj[i]);
        if (v > best) best = v, p = i;
      }
      pivot[j] = static_cast<int>(j + p);
      if (!(best > tiny)) return false;
      const Index cols = std::min(n - 1 - j, kv);  // right of the diagonal
      if (p != 0) {
        for (Index k = 0; k <= cols; ++k) {
          S* ck = a + kv - k + (j + k) * ld;  // ck[i] = A(j + i, j + k)
          std::swap(ck[p], ck[0]);
        }
        std::swap(col[j + p], col[j]);
      }
      const S inv_pivot = reciprocal(aj[0]);
      inv_diag[j] = inv_pivot;
      for (Index i = 1; i <= rows; ++i) aj[i] *= inv_pivot;  // multipliers
      const S r = row[j] * inv_pivot;
      row[j] = r;
      for (Index k = 1; k <= cols; ++k) {
        S* ck = a + kv - k + (j + k) * ld;  // ck[i] = A(j + i, j + k)
        const S ujk = ck[0];
        for (Index i = 1; i <= rows; ++i) ck[i] -= aj[i] * ujk;
        row[j + k] -= r * ujk;
      }
      const S cj = col[j];
      for (Index i = 1; i <= rows; ++i) col[j + i] -= aj[i] * cj;
      corner -= r * cj;
    }
    return true;
  }

  // Solves for the columns of F ((n + 1) x m, leading dimension ldf) in place; the
  // columns are interleaved in the inner loops for instruction-level parallelism.
  template <int M>
  static void solve(Index n, Index kl_rt, Index ku_rt, const S* a, Index ld,
                    const int* pivot, const S* inv_diag, const S* col, const S* row,
                    const Block2<S>& last, S* F, Index ldf) {
    const Index kl = KL > 0 ? KL : kl_rt;
    const Index kv = KL > 0 ? KL + KU : kl_rt + ku_rt;
    // Forward: row swaps, L, and the border row's multipliers.
    for (Index j = 0; j + 1 < n; ++j) {
      const Index p = pivot[j];
      const S* aj = a + kv + j * ld;
      const Index rows = std::min(n - 1 - j, kl);
      for (int c = 0; c < M; ++c) {
        S* f = F + c * ldf;
        if (p != j) std::swap(f[p], f[j]);
        const S fj = f[j];
        for (Index i = 1; i <= rows; ++i) f[j + i] -= aj[i] * fj;
        f[n] -= row[j] * fj;
      }
    }
    // The 2x2 block on {n-1, border}.
    for (int c = 0; c < M; ++c) {
      S* f = F + c * ldf;
      S t0 = f[n - 1], t1 = f[n];
      if (last.swapped) std::swap(t0, t1);
      t1 -= last.a10 * t0;
      const S y = t1 / last.a11;
      f[n] = y;
      f[n - 1] = (t0 - last.a01 * y) / last.a00;
    }
    // Back substitution with U (bandwidth kl + ku) and the border column.
    for (Index j = n - 2; j >= 0; --j) {
      const Index cols = std::min(n - 1 - j, kv);
      for (int c = 0; c < M; ++c) {
        S* f = F + c * ldf;
        S s = f[j] - col[j] * f[n];
        for (Index k = 1; k <= cols; ++k) s -= a[kv - k + (j + k) * ld] * f[j + k];
        f[j] = s * inv_diag[j];
      }
    }
  }
};

// The final 2x2 block on rows/columns {n-1, border}, [a00 a01; a10 a11] =
// [U(n-1, n-1), col(n-1); row(n-1), corner], factored with row pivoting; false if
// it is singular (relative to its entries and d).
template <class S>
bool factor_last(Block2<S>& last, double d_mag, double tiny) {
  last.swapped = false;
  if (mag1(last.a10) > mag1(last.a00)) {
    std::swap(last.a00, last.a10);
    std::swap(last.a01, last.a11);
    last.swapped = true;
  }
  if (!(mag1(last.a00) > 0.0)) return false;
  last.a10 = last.a10 / last.a00;
  last.a11 -= last.a10 * last.a01;
  const double block = std::max({mag1(last.a00), mag1(last.a01), d_mag, tiny});
  return mag1(last.a11) > 1e-15 * block;
}

// Factors a band (the largest entry's size `scale`) with the kernel of its bandwidth.
template <class S>
bool factor_band(Index n, Index kl, Index ku, S* a, Index ld, int* pivot, S* inv_diag,
                 S* col, S* row, S d, double scale, Block2<S>& last) {
  // Only a vanishing pivot stops the factorization: small pivots are legitimate
  // here (a fine FE mesh's stiffness spans 1e10 and more between its entries and
  // the bearing stiffness); the callers judge the result by its residual.
  const double tiny = 1e-300 * (scale > 0 ? scale : 1.0);
  S corner = d;
  const bool factored =
      (kl == 3 && ku == 3)
          ? BandKernel<S, 3, 3>::factor(n, kl, ku, a, ld, pivot, inv_diag, col, row,
                                        corner, tiny)
          : BandKernel<S, 0, 0>::factor(n, kl, ku, a, ld, pivot, inv_diag, col, row,
                                        corner, tiny);
  if (!factored) return false;
  last.a00 = a[kl + ku + (n - 1) * ld];
  last.a01 = col[n - 1];
  last.a10 = row[n - 1];
  last.a11 = corner;
  return factor_last(last, mag1(d), tiny);
}

// Dispatch on the bandwidth (3 is compiled with fixed loop bounds) and on the
// number of columns solved together (groups of 4, then 2, then 1).
// F: `cols` columns of n + 1 entries, leading dimension ldf.
template <class S, int KL, int KU>
void solve_columns(const BandKernel<S, KL, KU>&, Index n, Index kl, Index ku,
                   const S* a, Index ld, const int* pivot, const S* inv_diag,
                   const S* col, const S* row, const Block2<S>& last, S* F, Index ldf,
                   Index cols) {
  using K = BandKernel<S, KL, KU>;
  Index c = 0;
  for (; c + 4 <= cols; c += 4) {
    K::template solve<4>(n, kl, ku, a, ld, pivot, inv_diag, col, row, last, F + c * ldf,
                         ldf);
  }
  for (; c + 2 <= cols; c += 2) {
    K::template solve<2>(n, kl, ku, a, ld, pivot, inv_diag, col, row, last, F + c * ldf,
                         ldf);
  }
  for (; c < cols; ++c) {
    K::template solve<1>(n, kl, ku, a, ld, pivot, inv_diag, col, row, last, F + c * ldf,
                         ldf);
  }
}

template <class S>
void solve_band(Index n, Index kl, Index ku, const S* a, Index ld, const int* pivot,
                const S* inv_diag, const S* col, const S* row, const Block2<S>& last,
                S* F, Index ldf, Index cols) {
  if (kl == 3 && ku == 3) {
    solve_columns(BandKernel<S, 3, 3>{}, n, kl, ku, a, ld, pivot, inv_diag, col, row,
                  last, F, ldf, cols);
  } else {
    solve_columns(BandKernel<S, 0, 0>{}, n, kl, ku, a, ld, pivot, inv_diag, col, row,
                  last, F, ldf, cols);
  }
}

}  // namespace ambopt::band_kernel
