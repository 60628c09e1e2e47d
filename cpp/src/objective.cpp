#include "ambopt/objective.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <utility>

#include "ambopt/parallel.hpp"

namespace ambopt {
namespace {

void check_weight(const char* name, const MatrixXd& W, Index nb) {
  require_shape(name, W.rows(), W.cols(), nb, nb);
  require_finite(name, W.data(), W.size());
}

// P_ij = -R_ij / (conj(lambda_i) + lambda_j): the solution of
// A^* P + P A + R = 0 for A = diag(lambda) (eq. 3-5 and 3-9).
MatrixXcd lyapunov_adjoint(const VectorXcd& lambda, const MatrixXcd& R) {
  const Index r = lambda.size();
  MatrixXcd P(r, r);
  for (Index j = 0; j < r; ++j) {
    for (Index i = 0; i < r; ++i)
      P(i, j) = -R(i, j) / (std::conj(lambda(i)) + lambda(j));
  }
  return P;
}

// tr(X Z) without forming the product.
Complex trace_product(const MatrixXcd& X, const MatrixXcd& Z) {
  return X.cwiseProduct(Z.transpose()).sum();
}

}  // namespace

CostValue performance_index(const Rotor& rotor, const TrackedModes& modes,
                            const CostOptions& options, bool gradient) {
  const Index n = rotor.n_dof(), nb = rotor.n_bearings(), ng = rotor.n_gains();
  const Index r = modes.values.size(), p = ng + 1;
  check_weight("S1", options.S1, nb);
  check_weight("S2", options.S2, nb);
  check_weight("T", options.T, nb);
  require_shape("vectors", modes.vectors.rows(), modes.vectors.cols(), n, r);
  require_shape("dvalues", modes.dvalues.rows(), modes.dvalues.cols(), r, p);
  require_shape("dvectors", modes.dvectors.rows(), modes.dvectors.cols(), n, r * p);
  rotor.check_gains(modes.gains);
  require_finite("values", modes.values.data(), r);
  if (r == 0) throw InvalidArgument("performance index: no retained modes");

  CostValue out;
  const VectorXcd& lam = modes.values;
  out.max_real = lam.real().maxCoeff(&out.unstable_mode);
  if (!(out.max_real < 0.0)) {
    // The integral (3-2) diverges: no Lyapunov solution (eq. 3-4 needs Hurwitz A_R).
    out.J = std::numeric_limits<double>::infinity();
    return out;
  }
  out.unstable_mode = -1;

  // C_R (nb x r): eigenvectors at the bearings; Y = [C_R; C_R A_R].
  MatrixXcd C(nb, r);
  for (Index b = 0; b < nb; ++b) C.row(b) = modes.vectors.row(rotor.bearing_dof(b));
  // A sensor beside its actuator: the controller sees u at the sensor (Cs), and the
  // unit impulses at the actuators enter through the left vectors (Bw, the modal
  // input B_R^T). Else both are C.
  const bool two_sided = !rotor.symmetric();
  if (two_sided) {
    require_shape("left", modes.left.rows(), modes.left.cols(), n, r);
    require_shape("dleft", modes.dleft.rows(), modes.dleft.cols(), n, r * p);
  }
  MatrixXcd Cs = C, Bw = C;
  if (two_sided) {
    for (Index b = 0; b < nb; ++b) {
      Cs.row(b) = modes.vectors.row(rotor.sensor_dof(b));
      Bw.row(b) = modes.left.row(rotor.bearing_dof(b));
    }
  }
  MatrixXcd Y(2 * nb, r);
  Y.topRows(nb) = C;
  Y.bottomRows(nb) = C * lam.asDiagonal();

  // W = blockdiag(S1, S2) + G^T T G with u = G [p_b; p_b'].
  VectorXd c(nb);  // force per unit gain and displacement
  for (Index b = 0; b < nb; ++b) {
    c(b) = options.kappa_in_control ? rotor.spec().bearings[b].kappa : 1.0;
  }
  const bool ctl = rotor.rational();
  MatrixXd G = MatrixXd::Zero(nb, 2 * nb);
  MatrixXd W;
  // A controlled rotor: the control force of mode k at bearing b is
  // u = c_b C_b(lambda_k) p_b (the controller output, controller.hpp), a third block
  // of Y with the weight T: Y = [C_R; C_R A_R; U], W = blockdiag(S1, S2, T). In the
  // PD limit C_b(lambda) = kp + kd lambda, the same J as G above.
  // (b, k) at b + nb k: dC_b/dk at lambda_k, and C_b(lambda_k) itself
  std::vector<ControllerBasis> basis;
  std::vector<Jet> transfer;
  if (ctl) {
    basis.reserve(static_cast<std::size_t>(nb * r));
    transfer.reserve(static_cast<std::size_t>(nb * r));
    for (Index k = 0; k < r; ++k) {
      for (Index b = 0; b < nb; ++b) {
        // (on a pedestal the output is C rho p_b: controller_output)
        ControllerBasis cb = rotor.controller_basis(b, lam(k), modes.gains, true);
        transfer.push_back(rotor.controller_output(b, lam(k), modes.gains, &cb));
        basis.push_back(std::move(cb));
      }
    }
    Y.conservativeResize(3 * nb, r);
    for (Index k = 0; k < r; ++k) {
      for (Index b = 0; b < nb; ++b)
        Y(2 * nb + b, k) =
            c(b) * transfer[static_cast<std::size_t>(b + nb * k)].value * Cs(b, k);
    }
    W = MatrixXd::Zero(3 * nb, 3 * nb);
    W.topLeftCorner(nb, nb) = options.S1;
    W.block(nb, nb, nb, nb) = options.S2;
    W.bottomRightCorner(nb, nb) = options.T;
  } else {
    for (Index b = 0; b < nb; ++b) {
      G(b, b) = c(b) * modes.gains(b);
      G(b, nb + b) = c(b) * modes.gains(nb + b);
    }
    W = G.transpose() * options.T * G;
    W.topLeftCorner(nb, nb) += options.S1;
    W.bottomRightCorner(nb, nb) += options.S2;
  }

  const MatrixXcd WY = W.cast<Complex>() * Y;
  const MatrixXcd Q = Y.adjoint() * WY;          // Q_f (eq. 3-3)
  const MatrixXcd P = lyapunov_adjoint(lam, Q);  // eq. 3-5
  const MatrixXcd Z0 = options.impulse_z0 ? MatrixXcd(Bw.transpose() * Bw.conjugate())
                                          : MatrixXcd::Identity(r, r);
  out.J = trace_product(P, Z0).real();  // eq. 3-4 (P, Z0 Hermitian: tr is real)
  if (!std::isfinite(out.J)) {
    // Hurwitz, but a Re lambda so close to 0 (or weights so large) that P
    // overflows: not a number to return silently.
    std::ostringstream msg;
    msg << "performance index: J is not finite although every retained mode is "
           "stable (largest Re lambda = "
        << out.max_real << " 1/s): too close to marginal stability for double "
        << "precision";
    throw NumericalError(msg.str());
  }
  if (!gradient) return out;

  out.gradient.resize(ng);
  MatrixXcd dC(nb, r), dY(Y.rows(), r), dCs(nb, r), dBw(nb, r);
  for (Index m = 0; m < ng; ++m) {
    // Eigenpair sensitivities (eq. 2-23): dA_R = diag(dlambda), dC_R from du.
    VectorXcd dlam(r);
    for (Index k = 0; k < r; ++k) {
      dlam(k) = modes.dvalues(k, m);
      for (Index b = 0; b < nb; ++b) {
        dC(b, k) = modes.dvectors(rotor.bearing_dof(b), k * p + m);
        if (two_sided) {
          dCs(b, k) = modes.dvectors(rotor.sensor_dof(b), k * p + m);
          dBw(b, k) = modes.dleft(rotor.bearing_dof(b), k * p + m);
        }
      }
    }
    if (!two_sided) dCs = dBw = dC;
    dY.topRows(nb) = dC;
    dY.middleRows(nb, nb) = dC * lam.asDiagonal() + C * dlam.asDiagonal();
    const Index b = rotor.gain_bearing(m);
    MatrixXcd dQ;
    if (ctl) {
      // dU(b', k) = c_b' (C_b'' dlambda_k p + [b' = b] phi_m(lambda_k) p + C_b' dp),
      // with W constant.
      for (Index k = 0; k < r; ++k) {
        for (Index bb = 0; bb < nb; ++bb) {
          const ControllerBasis& cb = basis[static_cast<std::size_t>(bb + nb * k)];
          const Jet& t = transfer[static_cast<std::size_t>(bb + nb * k)];
          Complex v = t.d1 * dlam(k) * Cs(bb, k) + t.value * dCs(bb, k);
          if (bb == b) v += rotor.basis_term(cb, m).value * Cs(bb, k);
          dY(2 * nb + bb, k) = c(bb) * v;
        }
      }
      const MatrixXcd dYWY = dY.adjoint() * WY;
      dQ = dYWY + dYWY.adjoint();
    } else {
      // dW = dG^T T G + G^T T dG; dG has one entry, c_b at (b, m).
      MatrixXd dG = MatrixXd::Zero(nb, 2 * nb);
      dG(b, m) = c(b);
      const MatrixXd TG = options.T * G;
      const MatrixXd dW = dG.transpose() * TG + TG.transpose() * dG;
      // dQ = dY^* W Y + Y^* W dY + Y^* dW Y
      const MatrixXcd dYWY = dY.adjoint() * WY;
      dQ = dYWY + dYWY.adjoint() + Y.adjoint() * dW.cast<Complex>() * Y;
    }
    // Eq. 3-9: A_R^* dP + dP A_R + (dA_R^* P + P dA_R + dQ) = 0.
    const MatrixXcd R = dlam.conjugate().asDiagonal() * P + P * dlam.asDiagonal() + dQ;
    const MatrixXcd dP = lyapunov_adjoint(lam, R);
    // Eq. 3-7: dJ = tr(dP Z0 + P dZ0).
    Complex dJ = trace_product(dP, Z0);
    if (options.impulse_z0) {
      const MatrixXcd dZ0 =
          dBw.transpose() * Bw.conjugate() + Bw.transpose() * dBw.conjugate();
      dJ += trace_product(P, dZ0);
    }
    out.gradient(m) = dJ.real();
  }
  if (!out.gradient.allFinite()) {
    throw NumericalError(
        "performance index: the gradient is not finite (a retained mode too close "
        "to marginal stability, or sensitivities that overflow)");
  }
  return out;
}

std::vector<BatchResult> evaluate_batch(const Rotor& rotor,
                                        const std::vector<const TrackedModes*>& starts,
                                        const Eigen::Ref<const VectorXd>& omegas,
                                        const Eigen::Ref<const MatrixXd>& gains,
                                        const std::vector<const CostOptions*>& options,
                                        int threads) {
  const Index n = static_cast<Index>(starts.size());
  require_shape("omegas", omegas.size(), 1, n, 1);
  require_shape("gains", gains.rows(), gains.cols(), n, rotor.n_gains());
  if (static_cast<Index>(options.size()) != n) {
    throw InvalidArgument("options must have one entry per point");
  }
  for (Index i = 0; i < n; ++i) {
    if (starts[i] == nullptr || options[i] == nullptr) {
      throw InvalidArgument("every point needs start modes and options");
    }
  }
  std::vector<BatchResult> out(static_cast<std::size_t>(n));
  parallel_for(n, threads, [&](Index i) {
    BatchResult& r = out[static_cast<std::size_t>(i)];
    try {
      const VectorXd g = gains.row(i).transpose();
      const TrackedModes& start = *starts[i];
      r.certified = rotor.energy_stable(g);
      // At the start's own point (a descent's first evaluation) its corrected
      // modes and sensitivities are the answer; else a step of a descent (the
      // speed sensitivities are not needed any more).
      const bool at_start = start.omega == omegas(i) &&
                            start.gains.size() == g.size() &&
                            (start.gains.array() == g.array()).all() &&
                            (start.status.array() == code(ModeStatus::ok)).all();
      r.modes = at_start ? start : track_modes(rotor, start, omegas(i), g, 4, false);
      if ((r.modes.status.array() != code(ModeStatus::ok)).any()) {
        r.cost.J = std::numeric_limits<double>::quiet_NaN();  // the caller falls back
        return;
      }
      r.cost = performance_index(rotor, r.modes, *options[i], true);
    } catch (const std::exception& e) {
      r.error = e.what();
    }
  });
  return out;
}

}  // namespace ambopt
