"""Modal model of the rotor-bearing system, its reduction, H2 norms (eq. 2-3..2-10)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core, tables
from ambopt.checks import check_count, check_has_bearings
from ambopt.modal import MAX_DENSE_DOF, Modes, rotor_modes
from ambopt.plot import plot_h2_table

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["H2Table", "ModalModel", "h2_table", "modal_model"]


@dataclass(frozen=True)
class ModalModel:
    """Modal model zeta' = A zeta + B g, y = C zeta (eq. 2-3, reduced: eq. 2-5).

    A = diag(lambda) of the retained modes, B[k, b] = u_k at bearing b's
    displacement (inputs g: forces at the bearings [N]), C = B^T (collocated
    sensors, outputs: bearing displacements [m]). With all modes it reproduces the
    FE model at the bearings exactly: C (sI - A)^-1 B = E^T (s^2 M + s D + K)^-1 E.

    Attributes
    ----------
    modes : Modes
        The retained modes (eigenvalues [rad/s], vectors, labels).
    B : ndarray, shape (n_modes, n_bearings)
    """

    modes: Modes
    B: np.ndarray
    # outputs, when they are not B^T (a sensor beside its actuator: B from the
    # left eigenvectors, C from the right ones)
    C_out: np.ndarray | None = None

    @classmethod
    def from_modes(cls, system: RotorSystem, modes: Modes) -> ModalModel:
        if modes.vectors is None:
            raise ValueError("modes must carry eigenvectors (use RotorSystem.modes)")
        right = np.asarray(_core.modal_input_matrix(system._core, modes.vectors))
        if modes.left is None:
            return cls(modes, right)
        left = np.asarray(_core.modal_input_matrix(system._core, modes.left))
        return cls(modes, left, right.T)

    @property
    def A(self) -> np.ndarray:
        return np.diag(self.modes.eigenvalues)

    @property
    def C(self) -> np.ndarray:
        return self.B.T if self.C_out is None else self.C_out

    @property
    def labels(self) -> list[str]:
        return self.modes.labels

    def __len__(self) -> int:
        return len(self.modes)

    def transfer(self, s: complex) -> np.ndarray:
        """C (sI - A)^-1 B at complex frequency s [rad/s]; (n_bearings, n_bearings)."""
        return (self.C / (s - self.modes.eigenvalues)) @ self.B

    def h2_norm(self) -> float:
        """||C (sI - A)^-1 B||_2 = sqrt(tr(C P C^*)), A P + P A^* + B B^* = 0.

        Eq. 2-10 as printed gives the trace, the square of this norm.

        Raises
        ------
        UnstableSystemError
            If a retained mode has Re lambda >= 0 (the norm is infinite).
        """
        return float(_core.h2_norm(self.modes.eigenvalues, self.B, self.C))

    def h2_error(self, reduced: ModalModel) -> float:
        """||H - H_R||_2 of this model against a reduced one (error system, eq. 2-9)."""
        C = C_r = np.zeros((0, 0), complex)
        if self.C_out is not None or reduced.C_out is not None:
            C, C_r = self.C, reduced.C
        return float(
            _core.h2_error(
                self.modes.eigenvalues,
                self.B,
                reduced.modes.eigenvalues,
                reduced.B,
                C,
                C_r,
            )
        )

    def real_state_space(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of this model in real coordinates, for real signals.

        The complex model zeta' = A zeta + B g, p = C zeta with g = g_y + j g_z and
        p = y + j z splits into its real and imaginary parts exactly (the complex
        equation of motion is the two-plane real one, p = y + j z)::

            d/dt [Re zeta; Im zeta] = [[Re A, -Im A], [Im A, Re A]] [Re zeta; Im zeta]
                                      + [[Re B, -Im B], [Im B, Re B]] [g_y; g_z],
            [y; z] = [[Re C, -Im C], [Im C, Re C]] [Re zeta; Im zeta],   D = 0.

        Inputs: the bearing forces [g_y1 .. g_ynb, g_z1 .. g_znb] [N]; outputs: the
        bearing displacements [y_1 .. y_nb, z_1 .. z_nb] [m] (the order of the real
        control axes, :mod:`ambopt.margins`). Each complex mode lambda becomes the
        real pair lambda, conj(lambda) (2 n_modes real states). Built at gains, it is
        the closed loop seen from force disturbances at the bearings; at kp = kd = 0
        it is the plant (k_y only) for controller synthesis.
        """

        def real(X: np.ndarray) -> np.ndarray:
            return np.block([[X.real, -X.imag], [X.imag, X.real]])

        nb = self.B.shape[1]
        return real(self.A), real(self.B), real(self.C), np.zeros((2 * nb, 2 * nb))

    def to_control(self) -> Any:
        """This model as a python-control ``StateSpace`` (the realization of
        :meth:`real_state_space`; needs ``pip install 'ambopt[control]'``), e.g. for
        H-infinity or mu synthesis with python-control or slycot."""
        try:
            import control
        except ImportError:
            raise ImportError(
                "to_control needs python-control: pip install 'ambopt[control]'"
            ) from None
        return control.ss(*self.real_state_space())

    def retained(
        self, n_modes: int | None = None, cutoff_hz: float | None = None
    ) -> ModalModel:
        """Reduced model by modal truncation (see :meth:`Modes.retained`)."""
        keep = self.modes.retained(n_modes=n_modes, cutoff_hz=cutoff_hz)
        idx = [self.modes.labels.index(lab) for lab in keep.labels]
        C = None if self.C_out is None else self.C_out[:, idx]
        return ModalModel(keep, self.B[idx], C)


@dataclass(frozen=True)
class H2Table:
    """H2 reduction error vs the number of retained modes (paper Fig. 3).

    ``relative_error`` is the norm ratio ||E||_2 / ||H||_2 (eq. 2-10 as printed
    gives its square: the ratio of traces).
    """

    speed_rpm: float
    gains: np.ndarray
    full: float
    modes: np.ndarray
    reduced: np.ndarray
    error: np.ndarray

    def to_pandas(self) -> Any:
        """One row per number of retained modes.

        A pandas DataFrame (``pip install 'ambopt[pandas]'``).
        """
        return tables.h2_frame(self)

    def _repr_html_(self) -> str | None:
        return tables.html(self.to_pandas)

    @property
    def relative_error(self) -> np.ndarray:
        return self.error / self.full

    @classmethod
    def compute(cls, full: ModalModel, counts: list[int]) -> H2Table:
        norm = full.h2_norm()
        red, err = [], []
        for n in counts:
            r = full.retained(n_modes=n)
            red.append(r.h2_norm())
            err.append(full.h2_error(r))
        return cls(
            full.modes.speed_rpm,
            full.modes.gains,
            norm,
            np.array(counts),
            np.array(red),
            np.array(err),
        )

    def to_dict(self) -> dict[str, Any]:
        """``{"full": ||H||_2, "table": [{"modes", "reduced", "error",
        "relative_error"}, ...]}``."""
        return {
            "full": self.full,
            "table": [
                {
                    "modes": int(n),
                    "reduced": float(r),
                    "error": float(e),
                    "relative_error": float(e / self.full),
                }
                for n, r, e in zip(self.modes, self.reduced, self.error)
            ],
        }

    def table(self) -> str:
        rows = [
            f"H2 norm of the full model: {self.full:.6g} m/N (at the bearings)",
            f"{'modes':>6} {'||H_R||_2':>12} {'||H-H_R||_2':>12} {'relative':>10}",
        ]
        rows += [
            f"{n:6d} {r:12.5g} {e:12.5g} {e / self.full:10.3%}"
            for n, r, e in zip(self.modes, self.reduced, self.error)
        ]
        return "\n".join(rows)

    def plot(
        self, path: str | Path | None = None, ax: Any = None, highlight: int | None = 10
    ) -> Any:
        return plot_h2_table(self, path=path, ax=ax, highlight=highlight)


def pair_counts(n_total: int, max_modes: int) -> list[int]:
    """Retained-mode counts 2, 4, ... up to max_modes (and at most n_total)."""
    top = min(max_modes, n_total)
    counts = list(range(2, top + 1, 2))
    return counts if counts else [top]


def modal_model(
    system: RotorSystem,
    speed_rpm: float = 0.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    n_modes: int | None = None,
    cutoff_hz: float | None = None,
    *,
    ki: Gains | None = None,
) -> ModalModel:
    """The modal model of ``system`` (eq. 2-3), reduced to ``n_modes`` or below
    ``cutoff_hz`` (eq. 2-5); all modes when neither is given. With ``n_modes``
    alone only those modes are solved for (a Krylov solve: any model size)."""
    if n_modes is not None and cutoff_hz is None:
        modes = rotor_modes(system, speed_rpm, kp, kd, n_modes, ki=ki)
        return ModalModel.from_modes(system, modes)
    modes = rotor_modes(system, speed_rpm, kp, kd, ki=ki)
    if n_modes is not None or cutoff_hz is not None:
        modes = modes.retained(n_modes=n_modes, cutoff_hz=cutoff_hz)
    return ModalModel.from_modes(system, modes)


def h2_table(
    system: RotorSystem,
    speed_rpm: float = 0.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    max_modes: int = 20,
    *,
    ki: Gains | None = None,
) -> H2Table:
    """H2 norms of the full model and of the reduction errors for 2, 4, ...,
    ``max_modes`` retained modes (eq. 2-9, 2-10; paper Fig. 3)."""
    check_has_bearings(
        system.n_bearings, "the H2 table (bearing forces to displacements)"
    )
    total = 2 * system.n_dof
    max_modes = check_count("max_modes", max_modes, total)
    if system.n_dof > MAX_DENSE_DOF:
        raise ValueError(
            f"the H2 table compares reduced models with the full one, which needs "
            f"all {total} modes: a dense solve, limited to {MAX_DENSE_DOF} DOF (this "
            f"model has {system.n_dof}); a reduced modal model alone "
            "(modal_model(..., n_modes=N)) works at any size"
        )
    full = modal_model(system, speed_rpm, kp, kd, ki=ki)
    return H2Table.compute(full, pair_counts(total, max_modes))
