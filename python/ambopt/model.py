"""Rotor model description: shaft sections, disks, rings and magnetic bearings.

A :class:`RotorModel` is plain data (frozen dataclasses, SI units). It is checked
once, when it is built, and turned into the compiled finite-element model by
:meth:`RotorModel.assemble`. Models load from and save to TOML or JSON files of the
same structure (see the README for the format), and ``load_model("flywheel")``
gives the built-in reference system of the paper.

Nodes are numbered 0, 1, ... along the shaft from its first end; the sections are
laid end to end, section s contributing ``elements`` equal beam elements.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ambopt import _core
from ambopt.checks import MAX_COEFFICIENT
from ambopt.controllers import Controller
from ambopt.errors import ModelError
from ambopt.system import RotorSystem
from ambopt.validation import check_keys, integer, nonnegative, number, positive

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "Controller",
    "Disk",
    "MagneticBearing",
    "PassiveBearing",
    "PointMass",
    "Ring",
    "RotorModel",
    "ShaftSection",
    "builtin_models",
    "load_model",
]


MAX_ELEMENTS = 100_000  # per model; band storage keeps even this small


def read_table(
    path: str | Path, what: str, error: type[ValueError] = ValueError
) -> Any:
    """The contents of a ``.toml`` or ``.json`` file (``what``: "model", "weights",
    for the messages); ``error`` is raised for a wrong suffix, a missing file or
    a parse error."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise error(f"{what} file must end in .toml or .json, got '{path}'")
    if not path.is_file():
        raise error(f"{what} file '{path}' does not exist")
    text = path.read_text(encoding="utf-8")
    try:
        return tomllib.loads(text) if suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise error(f"cannot parse {what} file '{path}': {exc}") from None


# The part lists of a RotorModel (each a sequence of one kind of part).
PARTS = ("sections", "disks", "rings", "bearings", "point_masses", "passive_bearings")


# --- the parts of a rotor ---------------------------------------------------------


@dataclass(frozen=True)
class ShaftSection:
    """A hollow (or solid) circular shaft section, uniform or conical.

    Parameters
    ----------
    length : float
        Section length [m].
    outer_radius : float
        Outer radius [m].
    elements : int
        Number of equal beam elements the section is divided into (>= 1).
    youngs_modulus : float
        Young's modulus E [Pa].
    density : float
        Density [kg/m^3].
    inner_radius : float, optional
        Inner radius [m], 0 for a solid shaft; must be < ``outer_radius``.
    shear_modulus : float or None, optional
        Shear modulus G [Pa]; needed only with the Timoshenko shear correction.
    outer_radius_end, inner_radius_end : float or None, optional
        A conical (tapered) section: the radii [m] at its end, varying linearly
        from ``outer_radius``, ``inner_radius`` at its start (an end left out
        keeps its start value). Each element is itself conical (its matrices
        integrated exactly, ``cpp/include/ambopt/beam.hpp``); not with the
        Timoshenko shear correction.
    mass_damping, stiffness_damping : float, optional
        Proportional damping of the section's elements, C_e = alpha M_e + beta K_e:
        alpha [1/s] and beta [s], >= 0 (default 0; as ROSS's ``ShaftElement``
        alpha, beta). Adds to the model's ``structural_damping`` (eta Kc).
    """

    length: float
    outer_radius: float
    elements: int
    youngs_modulus: float
    density: float
    inner_radius: float = 0.0
    shear_modulus: float | None = None
    outer_radius_end: float | None = None
    inner_radius_end: float | None = None
    mass_damping: float = 0.0
    stiffness_damping: float = 0.0

    @property
    def tapered(self) -> bool:
        """True for a conical section."""
        return self.ends != (self.outer_radius, self.inner_radius)

    @property
    def ends(self) -> tuple[float, float]:
        """(outer, inner) radius at the section's end [m]."""
        ro, ri = self.outer_radius_end, self.inner_radius_end
        return (
            float(self.outer_radius if ro is None else ro),
            float(self.inner_radius if ri is None else ri),
        )

    def element_radii(self) -> list[tuple[float, float, float, float]]:
        """(ro_a, ri_a, ro_b, ri_b) [m] of each of its elements."""
        ro_e, ri_e = self.ends
        t = np.linspace(0.0, 1.0, self.elements + 1)
        ro = self.outer_radius + t * (ro_e - self.outer_radius)
        ri = self.inner_radius + t * (ri_e - self.inner_radius)
        return [
            (float(ro[i]), float(ri[i]), float(ro[i + 1]), float(ri[i + 1]))
            for i in range(self.elements)
        ]

    def _validate(self, where: str) -> None:
        positive(f"{where}.length", self.length, "m")
        positive(f"{where}.outer_radius", self.outer_radius, "m")
        ri = nonnegative(f"{where}.inner_radius", self.inner_radius, "m")
        if ri >= self.outer_radius:
            raise ModelError(
                f"{where}.inner_radius must be < outer_radius "
                f"({self.outer_radius} m), got {ri}"
            )
        if self.outer_radius_end is not None:
            positive(f"{where}.outer_radius_end", self.outer_radius_end, "m")
        if self.inner_radius_end is not None:
            nonnegative(f"{where}.inner_radius_end", self.inner_radius_end, "m")
        ro_e, ri_e = self.ends
        if ri_e >= ro_e:
            raise ModelError(
                f"{where}: the inner radius at the end ({ri_e} m) must be < the outer "
                f"radius there ({ro_e} m)"
            )
        integer(f"{where}.elements", self.elements, 1, MAX_ELEMENTS)
        nonnegative(f"{where}.mass_damping", self.mass_damping, "1/s")
        nonnegative(f"{where}.stiffness_damping", self.stiffness_damping, "s")
        positive(f"{where}.youngs_modulus", self.youngs_modulus, "Pa")
        positive(f"{where}.density", self.density, "kg/m^3")
        if self.shear_modulus is not None:
            positive(f"{where}.shear_modulus", self.shear_modulus, "Pa")


@dataclass(frozen=True)
class Disk:
    """A rigid disk lumped at a node.

    Parameters
    ----------
    node : int
        Node index.
    mass : float
        Mass [kg], > 0.
    polar_inertia : float
        Polar moment of inertia I_p [kg m^2], >= 0.
    diametral_inertia : float
        Diametral moment of inertia I_d about the disk's centre [kg m^2], >= 0.
    name : str, optional
    """

    node: int
    mass: float
    polar_inertia: float
    diametral_inertia: float
    name: str = ""

    @classmethod
    def from_geometry(
        cls,
        node: int,
        outer_radius: float,
        length: float,
        density: float,
        inner_radius: float = 0.0,
        name: str = "",
        where: str = "disk",
    ) -> Disk:
        """A uniform disk (hollow cylinder) from geometry [m] and density [kg/m^3]."""
        ring = Ring(node, outer_radius, inner_radius, length, density)
        ring._check_geometry(where)
        m, ip, idiam = ring.inertia()
        return cls(node, m, ip, idiam, name)

    def _validate(self, where: str, n_nodes: int) -> None:
        integer(f"{where}.node", self.node, 0, n_nodes - 1)
        positive(f"{where}.mass", self.mass, "kg")
        nonnegative(f"{where}.polar_inertia", self.polar_inertia, "kg m^2")
        nonnegative(f"{where}.diametral_inertia", self.diametral_inertia, "kg m^2")


@dataclass(frozen=True)
class Ring:
    """A rigid ring (hollow cylinder) centred at a node, e.g. an AMB journal.

    Its inertia is m = rho pi (ro^2 - ri^2) L, I_p = m (ro^2 + ri^2) / 2 and
    I_d = m (3 (ro^2 + ri^2) + L^2) / 12 about its own centre.

    Parameters
    ----------
    node : int
        Node index.
    outer_radius, inner_radius : float
        Radii [m], 0 <= inner < outer (the inner radius is usually the shaft's).
    length : float
        Axial length [m].
    density : float
        Density [kg/m^3].
    name : str, optional
    """

    node: int
    outer_radius: float
    inner_radius: float
    length: float
    density: float
    name: str = ""

    def inertia(self) -> tuple[float, float, float]:
        """Mass [kg], polar and diametral inertia [kg m^2]."""
        m, ip, idiam = _core.ring_body(
            self.outer_radius, self.inner_radius, self.length, self.density
        )
        return float(m), float(ip), float(idiam)

    def _validate(self, where: str, n_nodes: int) -> None:
        integer(f"{where}.node", self.node, 0, n_nodes - 1)
        self._check_geometry(where)

    def _check_geometry(self, where: str) -> None:
        ro = positive(f"{where}.outer_radius", self.outer_radius, "m")
        ri = nonnegative(f"{where}.inner_radius", self.inner_radius, "m")
        if ri >= ro:
            raise ModelError(
                f"{where}.inner_radius must be < outer_radius ({ro} m), got {ri}"
            )
        positive(f"{where}.length", self.length, "m")
        positive(f"{where}.density", self.density, "kg/m^3")


@dataclass(frozen=True)
class PointMass:
    """An isotropic point mass at a node (no rotary or polar inertia).

    Parameters
    ----------
    node : int
        Node index.
    mass : float
        Mass [kg], > 0.
    name : str, optional
    """

    node: int
    mass: float
    name: str = ""

    def _validate(self, where: str, n_nodes: int) -> None:
        integer(f"{where}.node", self.node, 0, n_nodes - 1)
        positive(f"{where}.mass", self.mass, "kg")


def _check_damping(where: str, value: Any) -> None:
    c = nonnegative(where, value, "N s/m")
    if c > MAX_COEFFICIENT:
        raise ModelError(
            f"{where} must be in [0, {MAX_COEFFICIENT:g}] [N s/m], got {c}"
        )


@dataclass(frozen=True)
class Pedestal:
    """A support structure under a bearing (magnetic or passive): a mass on a spring
    and a damper to ground, isotropic (one extra complex DOF q).

    The bearing's stator and sensor sit on it: the bearing acts between the rotor
    and the pedestal on the relative displacement p - q its sensor measures. With
    the bearing's impedance B(s) = k_y + kappa C(s) and P(s) = m s^2 + c s + k, the
    rotor sees Z = B P / (B + P) at the bearing's node, and the closed loop gains
    the pedestal's two modes. A very light, very stiff pedestal is the rigid
    support (its natural frequency sqrt(k / m) is limited to 1e8 rad/s; give it
    damping: undamped, under a controller that rolls off, its mode sits at Re lambda
    ~ 0). J weights the rotor's displacement at the bearing (S1, S2) and the
    controller's output, which acts on p - q (T).

    Parameters
    ----------
    mass : float
        m [kg], > 0.
    stiffness : float
        k [N/m] to ground, > 0.
    damping : float, optional
        c [N s/m] to ground, >= 0 (default 0).
    """

    mass: float
    stiffness: float
    damping: float = 0.0

    def _validate(self, where: str) -> None:
        for attr, unit in (("mass", "kg"), ("stiffness", "N/m")):
            v = positive(f"{where}.{attr}", getattr(self, attr), unit)
            if v > MAX_COEFFICIENT:
                raise ModelError(
                    f"{where}.{attr} must be in (0, {MAX_COEFFICIENT:g}] [{unit}], "
                    f"got {v}"
                )
        _check_damping(f"{where}.damping", self.damping)
        ratio = float(self.stiffness) / float(self.mass)
        if not ratio <= _core.MAX_PEDESTAL_RATIO:
            raise ModelError(
                f"{where}: stiffness / mass must be <= "
                f"{_core.MAX_PEDESTAL_RATIO:g} 1/s^2 (natural frequency <= 1e8 rad/s), "
                f"got {ratio:g}: a pedestal this light and stiff is a rigid support "
                "(leave it out)"
            )

    @classmethod
    def from_dict(cls, data: Any, where: str) -> Pedestal:
        if not isinstance(data, Mapping):
            raise ModelError(f"{where} must be a table/object, got {data!r}")
        check_keys(where, data, required={"mass", "stiffness"},
                   allowed={"mass", "stiffness", "damping"})  # fmt: skip
        return cls(**data)

    def to_dict(self) -> dict[str, float]:
        return {"mass": _plain(self.mass), "stiffness": _plain(self.stiffness),
                "damping": _plain(self.damping)}  # fmt: skip


def _check_pedestal(pedestal: Any, where: str) -> None:
    if pedestal is None:
        return
    if not isinstance(pedestal, Pedestal):
        raise ModelError(f"{where}.pedestal must be a Pedestal, got {pedestal!r}")
    pedestal._validate(f"{where}.pedestal")


def _pedestal_row(pedestal: Pedestal | None) -> list[float]:
    """[m, k, c] of a pedestal for ``_core.Rotor`` (zeros: none)."""
    if pedestal is None:
        return [0.0, 0.0, 0.0]
    return [pedestal.mass, pedestal.stiffness, pedestal.damping]


@dataclass(frozen=True)
class MagneticBearing:
    """A radial active magnetic bearing at a node, linearized (paper eq. 4-1).

    With PD gains kp, kd its equivalent stiffness is k_y + kappa kp [N/m] and its
    damping kappa kd [N s/m], kappa = k_i k_s k_c (eq. 2-21); its sensor measures its
    own node (a controller's ``sensor_node`` can place it beside).
    With a ``controller`` (:class:`~ambopt.controllers.Controller`) the force is
    -(k_y p + kappa C(s) p) with C(s) the filtered PID and its filters.

    Parameters
    ----------
    node : int
        Node index.
    current_stiffness : float
        k_i [N/A], > 0.
    position_stiffness : float
        k_y [N/m], <= 0 (negative for an AMB; 0 for an ideal force actuator).
    sensor_gain : float
        k_s [V/m], > 0.
    amplifier_gain : float
        k_c [A/V], > 0.
    name : str, optional
    controller : Controller, optional
        The loop as built; absent, the paper's ideal PD (or, in a model with
        integral gains, the ideal PID).
    pedestal : Pedestal, optional
        The support structure the bearing sits on (its sensor must then be at the
        bearing's node); absent, the bearing is fixed to ground.
    """

    node: int
    current_stiffness: float
    position_stiffness: float
    sensor_gain: float
    amplifier_gain: float
    name: str = ""
    controller: Controller | None = None
    pedestal: Pedestal | None = None

    @property
    def kappa(self) -> float:
        """k_i k_s k_c [N/m per unit gain]."""
        return self.current_stiffness * self.sensor_gain * self.amplifier_gain

    def _validate(self, where: str, n_nodes: int) -> None:
        integer(f"{where}.node", self.node, 0, n_nodes - 1)
        positive(f"{where}.current_stiffness", self.current_stiffness, "N/A")
        ky = number(f"{where}.position_stiffness", self.position_stiffness)
        if ky > 0.0:
            raise ModelError(
                f"{where}.position_stiffness must be <= 0 [N/m] "
                f"(an AMB's negative stiffness), got {ky}"
            )
        positive(f"{where}.sensor_gain", self.sensor_gain, "V/m")
        positive(f"{where}.amplifier_gain", self.amplifier_gain, "A/V")
        if self.controller is not None:
            if not isinstance(self.controller, Controller):
                raise ModelError(
                    f"{where}.controller must be a Controller, got {self.controller!r}"
                )
            self.controller.validate(f"{where}.controller", self.node, n_nodes)
        _check_pedestal(self.pedestal, where)
        if self.pedestal is not None:
            sensor = None if self.controller is None else self.controller.sensor_node
            if sensor is not None and sensor != self.node:
                raise ModelError(
                    f"{where}.controller.sensor_node must be the bearing's node "
                    f"{self.node} on a pedestal (a sensor beside the actuator on a "
                    f"pedestal is not supported), got {sensor}"
                )


@dataclass(frozen=True)
class PassiveBearing:
    """A passive support at a node: a plain bearing, seal or damper (or an applied
    cross-coupling, :mod:`ambopt.level1`), isotropic, with skew-symmetric
    cross-coupling.

    Its force on the rotor is

        f_y = -(k y + k_yz z + c y' + c_yz z'),
        f_z = -(-k_yz y + k z - c_yz y' + c z'),

    i.e. k_zz = k_yy = k, k_zy = -k_yz (and so for c): in complex coordinates
    f = -(k - j k_yz) p - (c - j c_yz) p'. A positive ``cross_stiffness`` drives
    forward whirl unstable (API 617's destabilizing Q). Anisotropic supports
    (k_yy != k_zz) break the complex-coordinate form and are out of scope.

    Parameters
    ----------
    node : int
        Node index (it may hold a magnetic bearing or other supports too: they add).
    stiffness : float, optional
        k [N/m] (finite, any sign; default 0).
    damping : float, optional
        c [N s/m], >= 0 (default 0).
    cross_stiffness : float, optional
        k_yz = -k_zy [N/m] (default 0).
    cross_damping : float, optional
        c_yz = -c_zy [N s/m] (default 0).
    name : str, optional
    pedestal : Pedestal, optional
        The support structure it sits on: the support then acts between the rotor
        and the pedestal (a bearing housing on a flexible frame; ROSS's support mass
        linked by ``n_link``); absent, it is fixed to ground.
    """

    node: int
    stiffness: float = 0.0
    damping: float = 0.0
    cross_stiffness: float = 0.0
    cross_damping: float = 0.0
    name: str = ""
    pedestal: Pedestal | None = None

    @property
    def cross_coupled(self) -> bool:
        """True if k_yz or c_yz is nonzero."""
        return self.cross_stiffness != 0.0 or self.cross_damping != 0.0

    def _validate(self, where: str, n_nodes: int) -> None:
        integer(f"{where}.node", self.node, 0, n_nodes - 1)
        for attr, unit in (
            ("stiffness", "N/m"),
            ("cross_stiffness", "N/m"),
            ("cross_damping", "N s/m"),
        ):
            v = number(f"{where}.{attr}", getattr(self, attr))
            if abs(v) > MAX_COEFFICIENT:
                raise ModelError(
                    f"{where}.{attr} must be in [-{MAX_COEFFICIENT:g}, "
                    f"{MAX_COEFFICIENT:g}] [{unit}], got {v}"
                )
        _check_damping(f"{where}.damping", self.damping)
        _check_pedestal(self.pedestal, where)

    def row(self) -> list[float]:
        """[node, k, c, k_yz, c_yz, pedestal m, k, c] for ``_core.Rotor``."""
        return [
            self.node, self.stiffness, self.damping, self.cross_stiffness,
            self.cross_damping, *_pedestal_row(self.pedestal),
        ]  # fmt: skip


# --- the rotor ---------------------------------------------------------------------


@dataclass(frozen=True)
class RotorModel:
    """A flexible rotor on magnetic bearings.

    Parameters
    ----------
    sections : sequence of ShaftSection
        Shaft sections laid end to end from node 0.
    disks, rings : sequence of Disk, Ring, optional
        Rigid bodies at nodes.
    bearings : sequence of MagneticBearing, optional
        Bearing b (0-based) owns gains kp_{b+1}, kd_{b+1}; at distinct nodes.
    point_masses : sequence of PointMass, optional
        Isotropic point masses at nodes.
    passive_bearings : sequence of PassiveBearing, optional
        Passive supports (bearings, seals, dampers) at nodes; they have no gains.
    name : str, optional
    rotary_inertia : bool, optional
        Rayleigh beam elements (True, default) or Euler-Bernoulli (no rotary inertia
        and no gyroscopic effect of the shaft itself).
    shear : bool, optional
        Timoshenko shear correction (needs every section's ``shear_modulus``).
    structural_damping : float, optional
        Stiffness-proportional structural damping Cc = eta Kc, eta [s], >= 0.
    gains : mapping, optional
        Nominal gains {"kp": [...], "kd": [...]} and optionally "ki" [1/s], one per
        bearing; used as defaults.

    A model whose gains have "ki" or whose bearings have a ``controller`` is
    *controlled*: its gain vector is [kp.., kd.., ki..] and every bearing acts
    through its C(s) (:mod:`ambopt.controllers`).
    """

    sections: Sequence[ShaftSection]
    disks: Sequence[Disk] = ()
    rings: Sequence[Ring] = ()
    bearings: Sequence[MagneticBearing] = ()
    name: str = "rotor"
    rotary_inertia: bool = True
    shear: bool = False
    structural_damping: float = 0.0
    gains: Mapping[str, tuple[float, ...]] | None = field(default=None)
    point_masses: Sequence[PointMass] = ()
    passive_bearings: Sequence[PassiveBearing] = ()

    def __post_init__(self) -> None:
        for attr in PARTS:
            value = getattr(self, attr)
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise ModelError(f"{attr} must be a sequence, got {value!r}")
            object.__setattr__(self, attr, tuple(value))
        self._validate()

    def _validate(self) -> None:
        if not self.sections:
            raise ModelError("sections must hold at least one shaft section, got none")
        for i, s in enumerate(self.sections):
            if not isinstance(s, ShaftSection):
                raise ModelError(f"sections[{i}] must be a ShaftSection, got {s!r}")
            s._validate(f"sections[{i}]")
        n = self.n_nodes
        for attr, kind in (
            ("disks", Disk),
            ("rings", Ring),
            ("bearings", MagneticBearing),
            ("point_masses", PointMass),
            ("passive_bearings", PassiveBearing),
        ):
            for i, part in enumerate(getattr(self, attr)):
                if not isinstance(part, kind):
                    raise ModelError(
                        f"{attr}[{i}] must be a {kind.__name__}, got {part!r}"
                    )
                part._validate(f"{attr}[{i}]", n)
        seen: dict[int, int] = {}
        for i, b in enumerate(self.bearings):
            if b.node in seen:
                raise ModelError(
                    f"bearings[{i}].node {b.node} is already the node of "
                    f"bearings[{seen[b.node]}]; bearings need distinct "
                    "nodes"
                )
            seen[b.node] = i
        if not isinstance(self.name, str):
            raise ModelError(f"name must be a string, got {self.name!r}")
        if self.n_elements > MAX_ELEMENTS:
            raise ModelError(
                f"the sections hold {self.n_elements} elements in all; at "
                f"most {MAX_ELEMENTS} are allowed"
            )
        for flag in ("rotary_inertia", "shear"):
            if not isinstance(getattr(self, flag), bool):
                raise ModelError(
                    f"{flag} must be true or false, got {getattr(self, flag)!r}"
                )
        if self.shear:
            for i, s in enumerate(self.sections):
                if s.shear_modulus is None:
                    raise ModelError(
                        f"sections[{i}].shear_modulus is needed with shear = true"
                    )
                if s.tapered:
                    raise ModelError(
                        f"sections[{i}] is conical: the Timoshenko shear correction "
                        "(shear = true) is for uniform sections only; set shear = "
                        "false or mesh the taper with short uniform sections"
                    )
        nonnegative("structural_damping", self.structural_damping, "s")
        if self.gains is not None:
            object.__setattr__(self, "gains", self._checked_gains(self.gains))

    def _checked_gains(self, gains: Any) -> dict[str, tuple[float, ...]]:
        if not isinstance(gains, Mapping) or not (
            {"kp", "kd"} <= set(gains) <= {"kp", "kd", "ki"}
        ):
            raise ModelError(
                "gains must have the keys 'kp' and 'kd' (and optionally 'ki'), "
                f"got {gains!r}"
            )
        out = {}
        for key in ("kp", "kd", "ki"):
            if key not in gains:
                continue
            values = gains[key]
            if (
                isinstance(values, (str, bytes))
                or not isinstance(values, Sequence)
                or len(values) != len(self.bearings)
            ):
                raise ModelError(
                    f"gains.{key} must list {len(self.bearings)} numbers "
                    f"(one per bearing), got {values!r}"
                )
            out[key] = tuple(
                number(f"gains.{key}[{i}]", v) for i, v in enumerate(values)
            )
        return out

    # --- derived geometry ---

    @property
    def controlled(self) -> bool:
        """True if the gains have "ki" or a bearing has a controller: the gain
        vector is then [kp.., kd.., ki..]."""
        return any(b.controller is not None for b in self.bearings) or bool(
            self.gains is not None and "ki" in self.gains
        )

    def free_corners(self) -> list[tuple[str, float]]:
        """The controllers' freed corners as (gain name, corner [Hz]) in gain-vector
        order (after the ki's): ``amplifier_hz1`` is bearing 1's amplifier corner
        (:class:`~ambopt.controllers.Controller`'s ``free``)."""
        return [
            (f"{name}{b + 1}", hz)
            for b, bearing in enumerate(self.bearings)
            if bearing.controller is not None
            for name, _, hz in bearing.controller.free_corners()
        ]

    def with_corners(self, corners: Mapping[str, float]) -> RotorModel:
        """This model with controller corners set (gain names as in
        :meth:`free_corners`, values in Hz), e.g. an optimization's tuned corners
        (``OptimizationResult.corners``)."""
        per_bearing: dict[int, dict[str, float]] = {}
        known = {name for name, _ in self.free_corners()}
        for key, value in corners.items():
            if key not in known:
                raise ValueError(
                    f"corners: {key!r} is not a free corner of this model; its free "
                    f"corners are: {', '.join(sorted(known)) or 'none'}"
                )
            stem = key.rstrip("0123456789")
            per_bearing.setdefault(int(key[len(stem) :]) - 1, {})[stem] = float(value)
        bearings = [
            replace(b, controller=b.controller.with_corners(per_bearing[i]))
            if i in per_bearing and b.controller is not None
            else b
            for i, b in enumerate(self.bearings)
        ]
        return replace(self, bearings=tuple(bearings))

    def refined(self, factor: int) -> RotorModel:
        """This model with every beam element split into ``factor`` equal ones (a
        mesh convergence study): node i becomes node ``factor * i``, and disks,
        rings, point masses, bearings and sensors move with their nodes."""
        factor = integer("factor", factor, 1, MAX_ELEMENTS)
        if self.n_elements * factor > MAX_ELEMENTS:
            raise ModelError(
                f"factor {factor} gives {self.n_elements * factor} elements; at most "
                f"{MAX_ELEMENTS}"
            )

        def moved(part: Any) -> Any:
            return replace(part, node=part.node * factor)

        bearings = []
        for b in self.bearings:
            c = b.controller
            if c is not None and c.sensor_node is not None:
                c = replace(c, sensor_node=c.sensor_node * factor)
            bearings.append(replace(b, node=b.node * factor, controller=c))
        return replace(
            self,
            sections=tuple(
                replace(s, elements=s.elements * factor) for s in self.sections
            ),
            disks=tuple(map(moved, self.disks)),
            rings=tuple(map(moved, self.rings)),
            point_masses=tuple(map(moved, self.point_masses)),
            passive_bearings=tuple(map(moved, self.passive_bearings)),
            bearings=tuple(bearings),
        )

    @property
    def n_elements(self) -> int:
        """Number of beam elements."""
        return sum(s.elements for s in self.sections)

    @property
    def n_nodes(self) -> int:
        """Number of nodes (elements + 1)."""
        return self.n_elements + 1

    @property
    def node_positions(self) -> np.ndarray:
        """Axial position of every node from node 0 [m]."""
        steps = [np.full(s.elements, s.length / s.elements) for s in self.sections]
        return np.concatenate([[0.0], np.cumsum(np.concatenate(steps))])

    @property
    def length(self) -> float:
        """Shaft length [m]."""
        return float(sum(s.length for s in self.sections))

    def assemble(self) -> RotorSystem:
        """Assemble the finite-element model (once; speed and gains are cheap)."""
        return RotorSystem(self)

    @property
    def cross_coupled(self) -> bool:
        """True if a passive bearing is cross-coupled (the energy certificate of
        stability is then void: stability is computed)."""
        return any(p.cross_coupled for p in self.passive_bearings)

    def with_passive_bearings(self, extra: Sequence[PassiveBearing]) -> RotorModel:
        """This model with more passive supports (e.g. an applied cross-coupling)."""
        return replace(self, passive_bearings=(*self.passive_bearings, *extra))

    def _core_arrays(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Element, rigid-body, bearing and support tables for ``_core.Rotor``."""
        elements = np.array(
            [
                [
                    s.length / s.elements, ro_a, ri_a, s.youngs_modulus, s.density,
                    s.shear_modulus or 0.0, ro_b, ri_b, s.mass_damping,
                    s.stiffness_damping,
                ]
                for s in self.sections
                for ro_a, ri_a, ro_b, ri_b in s.element_radii()
            ],
            dtype=float,
        ).reshape(-1, 10)  # fmt: skip
        bodies = [
            [d.node, d.mass, d.polar_inertia, d.diametral_inertia] for d in self.disks
        ]
        bodies += [[r.node, *r.inertia()] for r in self.rings]
        bodies += [[p.node, p.mass, 0.0, 0.0] for p in self.point_masses]
        bearings = [
            [b.node, b.position_stiffness, b.kappa, *_pedestal_row(b.pedestal)]
            for b in self.bearings
        ]
        return (
            elements,
            np.array(bodies, dtype=float).reshape(-1, 4),
            np.array(bearings, dtype=float).reshape(-1, 6),
            np.array([p.row() for p in self.passive_bearings], dtype=float).reshape(
                -1, 8
            ),
        )

    # --- files ---

    def to_dict(self) -> dict[str, Any]:
        """The model as plain data, in the layout of the model file."""

        def part(obj: Any) -> dict[str, Any]:
            # numpy scalars (accepted by the checks) as plain Python numbers
            d = {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}
            if isinstance(d.get("controller"), Controller):
                d["controller"] = d["controller"].to_dict()
            if isinstance(d.get("pedestal"), Pedestal):
                d["pedestal"] = d["pedestal"].to_dict()
            return {k: v for k, v in d.items() if v is not None and v != ""}

        out: dict[str, Any] = {
            "name": self.name,
            "rotary_inertia": self.rotary_inertia,
            "shear": self.shear,
            "structural_damping": self.structural_damping,
            "sections": [part(s) for s in self.sections],
            "disks": [part(d) for d in self.disks],
            "rings": [part(r) for r in self.rings],
            "bearings": [part(b) for b in self.bearings],
        }
        if self.point_masses:
            out["point_masses"] = [part(p) for p in self.point_masses]
        if self.passive_bearings:
            out["passive_bearings"] = [part(p) for p in self.passive_bearings]
        if self.gains is not None:
            out["gains"] = {k: list(v) for k, v in self.gains.items()}
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RotorModel:
        """Build a model from plain data (the layout of the model file).

        Raises
        ------
        ModelError
            On a missing or unknown key, or an invalid value; the message names it.
        """
        if not isinstance(data, Mapping):
            raise ModelError(
                f"a model must be a table/object, got {type(data).__name__}"
            )
        top = {
            "name",
            "rotary_inertia",
            "shear",
            "structural_damping",
            "sections",
            "disks",
            "rings",
            "bearings",
            "gains",
            "point_masses",
            "passive_bearings",
        }
        check_keys("model", data, required={"sections"}, allowed=top)

        def parts(key: str, kind: type, required: set[str]) -> list[Any]:
            items = data.get(key, [])
            if not isinstance(items, list):
                raise ModelError(f"{key} must be a list of tables, got {items!r}")
            out = []
            allowed = {f.name for f in fields(kind)}
            for i, item in enumerate(items):
                where = f"{key}[{i}]"
                if not isinstance(item, Mapping):
                    raise ModelError(f"{where} must be a table/object, got {item!r}")
                if kind is Disk and "outer_radius" in item:  # disk from geometry
                    check_keys(
                        where,
                        item,
                        required={"node", "outer_radius", "length", "density"},
                        allowed={
                            "node",
                            "outer_radius",
                            "inner_radius",
                            "length",
                            "density",
                            "name",
                        },
                    )
                    out.append(Disk.from_geometry(**item, where=where))
                    continue
                check_keys(where, item, required=required, allowed=allowed)
                if kind is MagneticBearing and "controller" in item:
                    item = dict(item)
                    item["controller"] = Controller.from_dict(
                        item["controller"], f"{where}.controller"
                    )
                if kind in (MagneticBearing, PassiveBearing) and "pedestal" in item:
                    item = dict(item)
                    item["pedestal"] = Pedestal.from_dict(
                        item["pedestal"], f"{where}.pedestal"
                    )
                out.append(kind(**item))
            return out

        kwargs = {
            k: data[k]
            for k in ("name", "rotary_inertia", "shear", "structural_damping", "gains")
            if k in data
        }
        return cls(
            sections=parts(
                "sections",
                ShaftSection,
                {"length", "outer_radius", "elements", "youngs_modulus", "density"},
            ),
            disks=parts(
                "disks", Disk, {"node", "mass", "polar_inertia", "diametral_inertia"}
            ),
            rings=parts(
                "rings",
                Ring,
                {"node", "outer_radius", "inner_radius", "length", "density"},
            ),
            point_masses=parts("point_masses", PointMass, {"node", "mass"}),
            passive_bearings=parts("passive_bearings", PassiveBearing, {"node"}),
            bearings=parts(
                "bearings",
                MagneticBearing,
                {
                    "node",
                    "current_stiffness",
                    "position_stiffness",
                    "sensor_gain",
                    "amplifier_gain",
                },
            ),
            **kwargs,
        )

    @classmethod
    def load(cls, path: str | Path) -> RotorModel:
        """Load a model from a ``.toml`` or ``.json`` file."""
        return cls.from_dict(read_table(path, "model", ModelError))

    def save(self, path: str | Path) -> None:
        """Save to a ``.toml`` or ``.json`` file (by its suffix)."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".json":
            path.write_text(
                json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8"
            )
        elif suffix == ".toml":
            path.write_text(_to_toml(self.to_dict()), encoding="utf-8")
        else:
            raise ModelError(f"model file must end in .toml or .json, got '{path}'")


def _plain(v: Any) -> Any:
    """A numpy scalar as the Python number it holds; anything else unchanged."""
    return v.item() if isinstance(v, np.generic) else v


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):  # an inline table (a bearing's controller)
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(float(v)) if isinstance(v, float) else str(v)


def _to_toml(data: Mapping[str, Any]) -> str:
    lines = [
        f"{k} = {_toml_value(v)}"
        for k, v in data.items()
        if not isinstance(v, (list, dict))
    ]
    for key, items in data.items():
        if isinstance(items, list):
            for item in items:
                lines += ["", f"[[{key}]]"]
                lines += [f"{k} = {_toml_value(v)}" for k, v in item.items()]
        elif isinstance(items, dict):
            lines += ["", f"[{key}]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in items.items()]
    return "\n".join(lines) + "\n"


def builtin_models() -> list[str]:
    """Names of the models shipped with ambopt."""
    folder = resources.files("ambopt") / "models"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_model(name_or_path: str | Path) -> RotorModel:
    """Load a built-in model by name (e.g. ``"flywheel"``) or a model file by path.

    Raises
    ------
    ModelError
        For an unknown built-in name or an invalid file.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, str) and not text.lower().endswith((".toml", ".json")):
        if text not in builtin_models():
            raise ModelError(
                f"unknown built-in model '{text}'; built-in models: "
                f"{', '.join(builtin_models())} (or give a .toml/.json "
                "path)"
            )
        data = (resources.files("ambopt") / "models" / f"{text}.toml").read_text(
            encoding="utf-8"
        )
        return RotorModel.from_dict(tomllib.loads(data))
    return RotorModel.load(name_or_path)
