"""Modal model and H2 norms (eq. 2-3 to 2-10), against FE transfer functions, a dense
Lyapunov solve of a non-modal realization and the time-integrated impulse response."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from conftest import START_KD, START_KP

SPEED = 5000.0


@pytest.fixture(scope="module")
def full(flywheel_system):
    return flywheel_system.modal_model(SPEED, START_KP, START_KD)


def first_order_realization(system, speed):
    """Scaled state z = [p; p'/s] of eq. 2-11, inputs: bearing forces; outputs:
    bearing displacements. Independent of the modal decomposition."""
    M, D, K = system.matrices(speed, START_KP, START_KD)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    s = np.sqrt(np.abs(Minv @ K).sum(axis=1).max())
    E = np.zeros((n, system.n_bearings))
    E[system.bearing_dofs, np.arange(system.n_bearings)] = 1.0
    A = np.block([[np.zeros((n, n)), s * np.eye(n)], [-Minv @ K / s, -Minv @ D]])
    B = np.vstack([np.zeros((n, E.shape[1])), Minv @ E / s])
    C = np.hstack([E.T, np.zeros((E.shape[1], n))])
    return A, B, C


def test_full_modal_model_reproduces_fe_transfer_function(flywheel_system, full):
    M, D, K = flywheel_system.matrices(SPEED, START_KP, START_KD)
    b = flywheel_system.bearing_dofs
    for w in (0.0, 50.0, 700.0, 2500.0, 9000.0):
        s = 1j * w
        fe = np.linalg.inv(s * s * M + s * D + K)[np.ix_(b, b)]
        np.testing.assert_allclose(
            full.transfer(s), fe, rtol=1e-9, atol=1e-9 * np.abs(fe).max()
        )
    assert np.array_equal(full.C, full.B.T)  # collocated: C = B^T (transpose)


def test_full_h2_norm_matches_dense_lyapunov_of_first_order_form(flywheel_system, full):
    A, B, C = first_order_realization(flywheel_system, SPEED)
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.conj().T)
    dense = np.sqrt(np.trace(C @ P @ C.conj().T).real)
    assert abs(full.h2_norm() / dense - 1) < 1e-6


def test_full_h2_norm_matches_time_integrated_impulse_response(flywheel_system, full):
    # ||H||_2^2 = int_0^inf ||C e^{At} B||_F^2 dt. The energy of the impulse
    # response over [0, h] is exact by Van Loan's matrix exponential; doubling the
    # horizon, W(2T) = W(T) + Phi(T) W(T) Phi(T)^*, reaches T = 2^20 h = 2.1 s.
    A, B, C = first_order_realization(flywheel_system, SPEED)
    n = A.shape[0]
    h = 2e-6
    Q = B @ B.conj().T
    F = scipy.linalg.expm(np.block([[-A, Q], [np.zeros((n, n)), A.conj().T]]) * h)
    Phi = F[n:, n:].conj().T
    W = Phi @ F[:n, n:]
    for _ in range(20):
        W = W + Phi @ W @ Phi.conj().T
        Phi = Phi @ Phi
    energy = np.sqrt(np.trace(C @ W @ C.conj().T).real)
    assert abs(energy / full.h2_norm() - 1) < 1e-4


def test_reduction_error_and_all_mode_limits(full):
    norm = full.h2_norm()
    everything = full.retained(n_modes=len(full))
    assert everything.h2_norm() == pytest.approx(norm, rel=1e-14)
    assert full.h2_error(everything) < 1e-6 * norm
    for n in (2, 10, 30):
        reduced = full.retained(n_modes=n)
        # the error system of eq. 2-9 equals the discarded modes' own model
        rest = [i for i, lab in enumerate(full.labels) if lab not in reduced.labels]
        from ambopt.modal import Modes
        from ambopt.reduction import ModalModel

        m = full.modes
        discarded = ModalModel(
            Modes(
                m.speed_rpm,
                m.gains,
                m.eigenvalues[rest],
                m.vectors[:, rest],
                m.whirl[rest],
                m.number[rest],
            ),
            full.B[rest],
        )
        assert full.h2_error(reduced) == pytest.approx(discarded.h2_norm(), rel=1e-6)


def test_h2_table_matches_paper_scale(flywheel_system):
    table = flywheel_system.h2_table(SPEED, START_KP, START_KD, max_modes=20)
    assert table.modes.tolist() == list(range(2, 21, 2))
    rel = dict(zip(table.modes.tolist(), table.relative_error))
    # the paper: "around 1 %" with 10 modes (1B..5F)
    assert 0.003 < rel[10] < 0.03
    assert rel[20] < rel[10] < rel[4] < rel[2]
    data = table.to_dict()
    assert set(data) == {"full", "table"}
    assert set(data["table"][0]) == {"modes", "reduced", "error", "relative_error"}


def test_retention_by_count_and_cutting_frequency(flywheel_system):
    modes = flywheel_system.modes(SPEED, START_KP, START_KD)
    assert modes.retained(n_modes=10).labels == [
        "1B",
        "1F",
        "2B",
        "2F",
        "3B",
        "3F",
        "4B",
        "4F",
        "5B",
        "5F",
    ]
    cut = modes.retained(cutoff_hz=1000.0)
    assert np.all(cut.frequency_hz <= 1000.0)
    assert len(cut) == int(np.sum(modes.frequency_hz <= 1000.0))
    with pytest.raises(ValueError, match="exactly one"):
        modes.retained()
    with pytest.raises(ValueError, match="no mode"):
        modes.retained(cutoff_hz=1.0)


def test_unstable_gains_have_no_h2_norm(flywheel_system):
    import ambopt

    model = flywheel_system.modal_model(0.0, (0.0, 0.0), (0.0, 0.0))
    with pytest.raises(ambopt.UnstableSystemError, match="Re >= 0"):
        model.h2_norm()
