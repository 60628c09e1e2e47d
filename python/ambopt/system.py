"""The assembled rotor-bearing system: matrices at a speed and gains, and its modes."""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core
from ambopt.campbell import CampbellDiagram, campbell_diagram
from ambopt.checks import (
    MAX_COEFFICIENT,
    RPM,
    check_speed,
    gain_labels,
    gain_parts,
    rpm_to_rad_s,
)
from ambopt.controllers import controllers_tuple
from ambopt.level1 import Level1Result, level1
from ambopt.margins import (
    BAND_HZ,
    ZONE_LIMITS,
    AxisResponses,
    Margins,
    axis_responses,
    sensitivity_margins,
)
from ambopt.modal import Modes, rotor_modes
from ambopt.reduction import H2Table, ModalModel, h2_table, modal_model
from ambopt.sensitivity import (
    EigenSensitivities,
    GainScan,
    continue_modes,
    gain_scan,
    sensitivities,
)
from ambopt.unbalance import Unbalance, UnbalanceResponse, unbalance_response

if TYPE_CHECKING:
    from ambopt.model import RotorModel

__all__ = ["Gains", "RotorSystem", "rpm_to_rad_s"]

# Gains of one kind (kp or kd), one per bearing.
Gains = Sequence[float] | np.ndarray


# A free controller corner [Hz] beyond these is not a filter the solvers resolve
# (s / sigma over- or underflows next to the rotor's frequencies).
CORNER_RANGE_HZ = (1e-3, 1e9)


class RotorSystem:
    """A :class:`~ambopt.model.RotorModel` assembled into finite-element matrices.

    The structural matrices Mc, Cc, G, Kc are assembled once; speed and PD gains
    enter as cheap updates D = Cc + Cb(kd) - j Omega G and K = Kc + Kb(kp)
    (paper eq. 2-11, 2-21). Speeds are in rpm. Gains are given per bearing as ``kp``
    and ``kd`` (bearing 1 first), or as one vector ordered [kp1, kp2, kd1, kd2].

    DOF ordering: node i owns DOF 2 i (displacement p = y + j z [m]) and 2 i + 1
    (slope dp/dx [rad]).
    """

    def __init__(self, model: RotorModel) -> None:
        self.model = model
        # kappa of each gain's bearing, in gain order [kp1 .. kd_nb (.. ki_nb)]
        # (then 0 for the free corners [Hz], no bearing coefficient)
        self._corners = model.free_corners()
        self._kappa = np.concatenate([
            np.tile([b.kappa for b in model.bearings], 3 if model.controlled else 2),
            np.zeros(len(self._corners)),
        ])  # fmt: skip
        self._kappa_list = self._kappa.tolist()  # (for out_of_range's fast path)
        elements, bodies, bearings, supports = model._core_arrays()
        self._core = _core.Rotor(
            elements,
            bodies,
            bearings,
            rotary_inertia=model.rotary_inertia,
            shear=model.shear,
            structural_damping=model.structural_damping,
            controllers=controllers_tuple([b.controller for b in model.bearings])
            if model.controlled
            else [],
            supports=supports,
        )

    def __repr__(self) -> str:
        return (
            f"RotorSystem(model={self.model.name!r}, nodes={self.n_nodes}, "
            f"dof={self.n_dof}, bearings={self.n_bearings})"
        )

    @property
    def n_nodes(self) -> int:
        return int(self._core.n_nodes)

    @property
    def n_dof(self) -> int:
        """Number of complex DOF (2 per node)."""
        return int(self._core.n_dof)

    @property
    def n_bearings(self) -> int:
        return int(self._core.n_bearings)

    @property
    def bearing_dofs(self) -> np.ndarray:
        """DOF index of each bearing's displacement."""
        return np.asarray(self._core.bearing_dofs)

    @property
    def bandwidth(self) -> int:
        """Half-bandwidth of the structural matrices."""
        return int(self._core.bandwidth)

    def gains(
        self,
        kp: Gains | None = None,
        kd: Gains | None = None,
        ki: Gains | None = None,
        corners: Mapping[str, float] | None = None,
    ) -> np.ndarray:
        """The gain vector [kp_1 .. kp_nb, kd_1 .. kd_nb] (then ki_1 .. ki_nb [1/s]
        and the free corners [Hz] for a controlled model), checked.

        Missing ``kp``, ``kd`` or ``ki`` default to the model's nominal gains
        (``ki`` to zeros if the model has none); the free corners
        (:meth:`RotorModel.free_corners`) to the model's, unless ``corners``
        (gain name -> Hz, e.g. ``{"amplifier_hz1": 1500}``) sets some.

        Raises
        ------
        ValueError
            If a gain list has the wrong length or a non-finite entry, no gains
            are given and the model has no nominal gains, or ``ki`` is given for a
            model without controllers.
        """
        nominal = self.model.gains
        if self.n_bearings == 0 and kp is None and kd is None:
            return np.zeros(0)
        if ki is not None and not self.controlled:
            raise ValueError(
                f"ki is given but the model '{self.model.name}' has no controllers: "
                "add gains.ki or a bearing controller to the model "
                "(see ambopt.controllers)"
            )
        out = []
        kinds = (("kp", kp), ("kd", kd)) + ((("ki", ki),) if self.controlled else ())
        for name, values in kinds:
            if values is None:
                if name == "ki" and (nominal is None or "ki" not in nominal):
                    values = np.zeros(self.n_bearings)
                elif nominal is None:
                    raise ValueError(
                        f"{name} is needed: the model '{self.model.name}' "
                        "has no nominal gains"
                    )
                else:
                    values = nominal[name]
            if isinstance(values, (str, bytes)) or np.iscomplexobj(values):
                raise ValueError(
                    f"{name} must be a list of real numbers, got {values!r}"
                )
            try:
                arr = np.asarray(values, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(
                    f"{name} must be a list of real numbers, got {values!r}"
                ) from None
            if arr.ndim != 1 or arr.size != self.n_bearings:
                raise ValueError(
                    f"{name} must have {self.n_bearings} entries (one per "
                    f"bearing) in a flat list, got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"{name} must be finite, got {[float(x) for x in arr]}"
                )
            out.append(arr)
        at = dict(self._corners)
        if corners is not None:
            if not isinstance(corners, Mapping):
                raise ValueError(
                    f"corners must be a mapping of corner names to Hz, got {corners!r}"
                )
            for name, hz in corners.items():
                if name not in at:
                    raise ValueError(
                        f"corners: {name!r} is not a free corner of the model; its "
                        f"free corners are: {', '.join(at) or 'none'}"
                    )
                try:
                    value = float(hz)
                except (TypeError, ValueError):
                    value = math.nan
                if not (math.isfinite(value) and value > 0):
                    raise ValueError(
                        f"corners: {name} must be a finite corner > 0 [Hz], got {hz!r}"
                    )
                at[name] = value
        out.append(np.array(list(at.values()), dtype=float))
        g = np.concatenate(out)
        problem = self.out_of_range(g)
        if problem:
            raise ValueError(problem)
        return g

    @property
    def controlled(self) -> bool:
        """True if the bearings have controllers (:mod:`ambopt.controllers`): the
        gain vector is then [kp.., kd.., ki..]."""
        return bool(self._core.controlled)

    @property
    def rational(self) -> bool:
        """True if the bearings act through frequency-dependent terms: controllers,
        or a bearing on a :class:`~ambopt.model.Pedestal` (its closed loop then
        has the controllers' and pedestals' states as well)."""
        return bool(self._core.rational)

    @property
    def n_gains(self) -> int:
        """Length of the gain vector (2 or 3 per bearing, then the free corners)."""
        return int(self._core.n_gains)

    @property
    def max_modes(self) -> int:
        """The most closed-loop modes at any gains: 2 n_dof, plus the controller
        states of a controlled model (an integrator only where ki != 0, a
        derivative filter only where kd != 0), plus 2 per pedestal."""
        return int(self._core.n_modes(np.ones(self.n_gains)))

    @property
    def gain_names(self) -> list[str]:
        """Names of the gain vector's entries: kp1, kp2, kd1, kd2 (ki1, ki2, then the
        free corners, e.g. amplifier_hz1)."""
        return gain_labels(self.n_bearings, self.n_gains, self.corner_names)

    @property
    def corner_names(self) -> list[str]:
        """Names of the free corners in the gain vector (after the ki's)."""
        return [name for name, _ in self._corners]

    def split(self, g: np.ndarray) -> dict[str, Any]:
        """A gain vector as the keywords of :meth:`gains` (kp, kd, ki, corners)."""
        kp, kd, ki = gain_parts(g, self.n_bearings)
        out: dict[str, Any] = {"kp": kp, "kd": kd, "ki": ki}
        if self._corners:
            tail = g[g.size - len(self._corners) :]
            out["corners"] = dict(zip(self.corner_names, map(float, tail)))
        return out

    def out_of_range(self, g: np.ndarray) -> str:
        """Why the gain vector g is beyond what the solvers resolve, or "".

        Bearing coefficients beyond MAX_COEFFICIENT are outside what the
        double-precision eigen-solvers can resolve next to the FE matrices. A
        descent whose trial gains get there treats them as an unstable point."""
        if self._corners:
            tail = g[g.size - len(self._corners) :]
            for name, hz in zip(self.corner_names, tail):
                # (<= 0 is no corner at all: the core refuses it, naming the entry)
                if hz > 0 and not CORNER_RANGE_HZ[0] <= hz <= CORNER_RANGE_HZ[1]:
                    return (
                        f"{name} = {float(hz):g} Hz is outside the range of corner "
                        f"frequencies the solvers resolve, [{CORNER_RANGE_HZ[0]:g}, "
                        f"{CORNER_RANGE_HZ[1]:g}] Hz"
                    )
        coefficients = map(operator.mul, map(abs, g.tolist()), self._kappa_list)
        if not any(map(MAX_COEFFICIENT.__lt__, coefficients)):
            return ""  # the common case, at every evaluation of a descent
        nb = self.n_bearings
        units = {"kp": "N/m", "kd": "N s/m", "ki": "N/(m s)"}
        for m, name in enumerate(self.gain_names[: self.n_gains - len(self._corners)]):
            kind, b = name[:2], m % nb
            value = self.model.bearings[b].kappa * g[m]
            if abs(value) > MAX_COEFFICIENT:
                return (
                    f"{name} = {float(g[m]):g} gives a bearing coefficient "
                    f"kappa * {kind} = {value:.3g} {units[kind]}; the allowed range "
                    f"is |kappa * {kind}| <= {MAX_COEFFICIENT:g}"
                )
        return ""

    # --- matrices ---

    def matrices(
        self,
        speed_rpm: float = 0.0,
        kp: Gains | None = None,
        kd: Gains | None = None,
        *,
        ki: Gains | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense (M, D, K) of eq. 2-11 at a speed [rpm] and gains (for a controlled
        model with k_y only: its controllers act through C(s); a bearing on a
        pedestal not at all: it acts through Z(s), :class:`~ambopt.model.Pedestal`)."""
        g = self.gains(kp, kd, ki)
        omega = check_speed(speed_rpm) * RPM
        return self._core.M(), self._core.D(omega, g), self._core.K(g)

    def energy_stable(
        self,
        kp: Gains | None = None,
        kd: Gains | None = None,
        *,
        ki: Gains | None = None,
    ) -> bool:
        """True if no mode of the full model can grow, at any speed.

        Checks that K = Kc + Kb(kp) is positive definite (every bearing stiffness
        k_y + kappa kp large enough) and C = Cc + Cb(kd) positive semi-definite
        (kd >= 0). Then d/dt (p'^* M p' + p^* K p) = -2 p'^* C p' <= 0 (the
        gyroscopic forces do no work), so Re lambda <= 0 for every mode. Passive
        supports add their k to K and c to C; a cross damping c_yz does no work
        (like the gyroscopic term), a cross stiffness k_yz does (a circulatory
        force) and makes this False (stability is then computed).
        Proven from the structure, or a band Cholesky, O(n); the converse does not
        hold in general (gyroscopic stabilization), so False means "not
        certified", see :meth:`eigenvalues`.
        """
        return bool(self._core.energy_stable(self.gains(kp, kd, ki)))

    def gyroscopic(self) -> np.ndarray:
        """Gyroscopic matrix G (dense); D contains -j Omega G."""
        return np.asarray(self._core.G())

    def band(self, which: str) -> np.ndarray:
        """Lower band storage of 'M', 'G', 'Kc' or 'Cc': ``b[i-j, j] = A[i, j]``."""
        return np.asarray(self._core.band(which))

    def gain_derivatives(self) -> list[tuple[str, int, float]]:
        """For each gain k_m: (matrix 'K' or 'D', DOF, value) of its single nonzero.

        dK/dkp_i = kappa_i e e^T and dD/dkd_i = kappa_i e e^T at bearing i's DOF
        (eq. 2-22).
        """
        nb = self.n_bearings
        if self.rational:
            raise ValueError(
                "gain_derivatives: the gains of a model with controllers or pedestals "
                "act through frequency-dependent terms, not through K and D (see "
                "ambopt.controllers, ambopt.model.Pedestal)"
            )
        return [
            (
                "K" if m < nb else "D",
                int(self._core.gain_dof(m)),
                float(self._core.gain_derivative(m)),
            )
            for m in range(2 * nb)
        ]

    # --- modes, and what is computed from them (one-line delegates) ---

    def modes(
        self,
        speed_rpm: float = 0.0,
        kp: Gains | None = None,
        kd: Gains | None = None,
        n_modes: int | None = None,
        *,
        ki: Gains | None = None,
        corners: Mapping[str, float] | None = None,
    ) -> Modes:
        """All modes at a speed [rpm] and gains, labelled 1B, 1F, 2B, ...

        ``corners``: free controller corners [Hz] by name (default: the model's;
        :meth:`gains`).

        Eigenvectors are normalized by u^T (2 lambda M + D) u = 1 (eq. 2-13). With
        ``n_modes`` only the lowest ``n_modes`` in label order are computed to full
        accuracy and returned (faster; the same as ``modes().retained(n_modes)``,
        except that the labels are numbered within those modes: a heavily damped mode
        beyond them whose |Im lambda| is below some of theirs is not counted, e.g. an
        overdamped forward mode at |lambda| = 3440 makes the all-modes label of a
        mode at -374+2054j 2F, where ``n_modes=6`` calls it 1F).

        Raises
        ------
        NumericalError
            If a mode cannot be normalized (e.g. rigid-body modes of a rotor without
            bearings: use :meth:`eigenvalues` there).
        """
        return rotor_modes(self, speed_rpm, kp, kd, n_modes, ki=ki, corners=corners)

    def eigenvalues(
        self,
        speed_rpm: float = 0.0,
        kp: Gains | None = None,
        kd: Gains | None = None,
        *,
        ki: Gains | None = None,
    ) -> Modes:
        """Like :meth:`modes` without eigenvectors (works for free rotors too)."""
        return rotor_modes(self, speed_rpm, kp, kd, vectors=False, ki=ki)

    def campbell(
        self,
        speeds_rpm: Sequence[float] | np.ndarray,
        kp: Gains | None = None,
        kd: Gains | None = None,
        n_modes: int = 10,
        *,
        ki: Gains | None = None,
    ) -> CampbellDiagram:
        """Damped frequencies of the lowest ``n_modes`` modes vs speed [rpm]."""
        return campbell_diagram(self, speeds_rpm, kp, kd, n_modes, ki=ki)

    def level1(
        self,
        speed_rpm: float,
        nodes: Sequence[int],
        q: Sequence[float] | np.ndarray,
        kp: Gains | None = None,
        kd: Gains | None = None,
        *,
        ki: Gains | None = None,
        n_modes: int = 6,
        weights: Sequence[float] | None = None,
        mode: str = "1F",
        q_max: float | None = None,
    ) -> Level1Result:
        """API 617 Level-I screening: log decrements vs the cross-coupling Q [N/m]
        applied at ``nodes``, and Q0 (:func:`ambopt.level1.level1`)."""
        return level1(
            self, speed_rpm, nodes, q, kp, kd, ki=ki, n_modes=n_modes,
            weights=weights, mode=mode, q_max=q_max,
        )  # fmt: skip

    def modal_model(
        self,
        speed_rpm: float = 0.0,
        kp: Gains | None = None,
        kd: Gains | None = None,
        n_modes: int | None = None,
        cutoff_hz: float | None = None,
        *,
        ki: Gains | None = None,
    ) -> ModalModel:
        """Modal model (eq. 2-3), reduced to ``n_modes`` or below ``cutoff_hz``
        (eq. 2-5); all modes when neither is given."""
        return modal_model(self, speed_rpm, kp, kd, n_modes, cutoff_hz, ki=ki)

    def h2_table(
        self,
        speed_rpm: float = 0.0,
        kp: Gains | None = None,
        kd: Gains | None = None,
        max_modes: int = 20,
        *,
        ki: Gains | None = None,
    ) -> H2Table:
        """H2 norm of the full model and of the reduction error for 2, 4, ...,
        ``max_modes`` retained modes (eq. 2-9, 2-10; paper Fig. 3)."""
        return h2_table(self, speed_rpm, kp, kd, max_modes, ki=ki)

    def sensitivities(
        self,
        speed_rpm: float = 0.0,
        kp: Gains | None = None,
        kd: Gains | None = None,
        n_modes: int = 10,
        *,
        ki: Gains | None = None,
    ) -> EigenSensitivities:
        """d lambda / d k and d u / d k of the lowest ``n_modes`` modes (eq. 2-23)."""
        return sensitivities(self, speed_rpm, kp, kd, n_modes, ki=ki)

    def continue_modes(
        self,
        modes: Modes,
        speed_rpm: float | None = None,
        kp: Gains | None = None,
        kd: Gains | None = None,
        info: bool = False,
        *,
        ki: Gains | None = None,
    ) -> Modes | tuple[Modes, dict]:
        """Continue eigenpairs to a new speed [rpm] and gains without an eigen-solve.

        First-order prediction (eq. 2-19, 2-20, in gains and speed) and Newton
        correction; a guarded step is halved when needed, and modes that still fail
        or jump to another branch fall back to a full solve. Arguments left out
        keep the values of ``modes``. With ``info`` also returns
        ``{"fallbacks", "substeps"}``.
        """
        return continue_modes(self, modes, speed_rpm, kp, kd, info, ki=ki)

    def gain_scan(
        self,
        label: str = "1B",
        gain: str = "kp1",
        values: Sequence[float] | np.ndarray | None = None,
        speed_rpm: float = 5000.0,
        kp: Gains | None = None,
        kd: Gains | None = None,
        *,
        ki: Gains | None = None,
    ) -> GainScan:
        """Eigenvalue ``label`` vs one gain, exact and first order (paper Fig. 4).

        ``values`` default to the nominal gain x [0.5, 1.5] (41 points).
        """
        return gain_scan(self, label, gain, values, speed_rpm, kp, kd, ki=ki)

    # --- acceptance numbers (ISO 14839-3, unbalance response) ---

    def sensitivity_margins(
        self,
        speeds_rpm: float | Sequence[float] | np.ndarray,
        kp: Gains | None = None,
        kd: Gains | None = None,
        *,
        ki: Gains | None = None,
        limits: Sequence[float] = ZONE_LIMITS,
        band_hz: Sequence[float] = BAND_HZ,
    ) -> list[Margins]:
        """ISO 14839-3 sensitivity peak and zone of every control axis at each speed
        [rpm] (see :mod:`ambopt.margins`)."""
        return sensitivity_margins(
            self, speeds_rpm, kp, kd, ki=ki, limits=limits, band_hz=band_hz
        )

    def axis_responses(
        self,
        speed_rpm: float,
        kp: Gains | None = None,
        kd: Gains | None = None,
        frequency_hz: Sequence[float] | np.ndarray | None = None,
        *,
        ki: Gains | None = None,
    ) -> AxisResponses:
        """S, T and G_o of the control axes vs frequency [Hz] (Bode plots)."""
        return axis_responses(self, speed_rpm, kp, kd, frequency_hz=frequency_hz, ki=ki)

    def unbalance_response(
        self,
        speeds_rpm: Sequence[float] | np.ndarray,
        unbalances: Unbalance | Sequence[Unbalance],
        kp: Gains | None = None,
        kd: Gains | None = None,
        nodes: Sequence[int] | None = None,
        *,
        ki: Gains | None = None,
    ) -> UnbalanceResponse:
        """Steady-state unbalance response vs speed [rpm] (see
        :mod:`ambopt.unbalance`)."""
        return unbalance_response(
            self, speeds_rpm, unbalances, kp, kd, nodes=nodes, ki=ki
        )
