"""Import rotor models from ROSS (ross-rotordynamics).

:func:`from_ross` reads the TOML (or JSON) file that ROSS's ``Rotor.save(path)``
writes, or a live ``ross.Rotor`` (ROSS is then imported; a file needs no ROSS), and
builds the equivalent :class:`~ambopt.model.RotorModel`; :func:`write_ross_model`
saves it as an ambopt model file.

What each ROSS element becomes (ROSS is SI, speeds in rad/s; ambopt's speeds are
in rpm, rad/s = rpm * pi / 30):

- ``ShaftElement`` -> one :class:`~ambopt.model.ShaftSection` with one element
  (``elements = 1``): radii = ROSS's diameters / 2 (``idl``, ``odl``; ``idr``,
  ``odr`` at its end: a conical section where they differ), the material's E, rho,
  G_s, and ``alpha``, ``beta`` as ``mass_damping``, ``stiffness_damping``. ROSS's
  ``shear_effects`` and ``rotary_inertia`` are per element, ambopt's ``shear`` and
  ``rotary_inertia`` per model: elements that disagree are refused, and so is an
  element whose ``gyroscopic`` differs from its ``rotary_inertia`` (ambopt's
  Rayleigh element always has its gyroscopic matrix, its Euler element neither).
  Layered elements (several on one node span, e.g. a sleeve) are merged into one
  equivalent section (same rho A, rho I, E I: exact) when they have no shear.
  The shear coefficients agree: ambopt's (``_core.hollow_shear_coefficient``)
  and ROSS's default ``shear_method_calc = "cowper"`` are both Cowper's (1966)
  k = 6 (1 + nu)(1 + m^2)^2 / ((7 + 6 nu)(1 + m^2)^2 + (20 + 12 nu) m^2), m =
  r_i / r_o, nu = E / (2 G) - 1, in the same Timoshenko element (Phi = 12 E I /
  (k G A L^2), the same mass and stiffness matrices), so the eigenvalues agree to
  round-off. ROSS's ``"hutchinson"`` computes 6 (1 + nu)(1 + m^2)^2 / ((7 + 12 nu
  + 4 nu^2)(1 + m^2)^2 + 4 (5 + 6 nu + 2 nu^2) m^2): 0.712 for a solid steel
  shaft (nu = 0.3) against Cowper's 0.886 (Hutchinson's own value for a solid
  circle, 6 (1 + nu)^2 / (7 + 12 nu + 4 nu^2) = 0.925, has (1 + nu)^2). Such
  elements are imported with Cowper's coefficient and a warning; on ROSS's example
  rotor the eigenvalues then differ from ROSS's by 1e-4 (the first modes) to 6e-3
  relative (``tests/test_interop.py``).
- ``DiskElement`` -> :class:`~ambopt.model.Disk` (m, Ip, Id).
- ``BearingElement``, ``SealElement`` and other bearings given by coefficients ->
  :class:`~ambopt.model.PassiveBearing`. ROSS's lateral axes x, y (shaft axis z)
  are ambopt's y, z (shaft axis x): k = kxx = kyy, k_yz = kxy = -kyx, and so for c
  (checked against ROSS's eigenvalues with cross-coupling, forward and backward
  whirl). A mass coefficient mxx = myy becomes a :class:`~ambopt.model.PointMass`.
  The axial kzz, czz, mzz act only on ROSS's axial modes, which ambopt does not
  model (nor the torsional ones). Anisotropic (kxx != kyy) or not skew-symmetric
  (kxy != -kyx) coefficients are refused, or with ``symmetrize`` replaced by the
  isotropic mean (kxx + kyy) / 2 and the skew part (kxy - kyx) / 2, one warning
  per element. Coefficients that differ between frequencies are refused (ambopt's
  supports are constant; equal values at every frequency are fine).
- ``PointMass`` on a shaft node -> :class:`~ambopt.model.PointMass` (mx = my, or
  their mean with ``symmetrize``).
- A support node (ROSS's support mass: a node beyond the shaft with point masses
  and bearings to ground, linked to a shaft node by one bearing's ``n_link``) ->
  a :class:`~ambopt.model.Pedestal` under that bearing (magnetic or passive): its
  mass the point masses' (and the support bearings' mxx), its stiffness and
  damping the support bearings' (isotropic, without cross-coupling; with
  ``symmetrize`` their isotropic mean, with a warning). A support node linked by
  several bearings, a chain of them, an ``n_link`` to a shaft node, several shafts
  and co-axial rotors are refused.
- ``MagneticBearingElement`` (ROSS saves it as a ``BearingElement`` table with its
  pole geometry and gains) -> :class:`~ambopt.model.MagneticBearing` with k_i =
  mu0 nw^2 ag cos(alpha) i0 / g0^2 [N/A], k_y = -mu0 nw^2 ag cos(alpha) i0^2 / g0^3
  [N/m], sensor_gain = k_sense, amplifier_gain = k_amp, and the model's gains kp
  = kp_pid, kd = kd_pid (and ki = ki_pid if any is nonzero). ROSS's controller
  kp + ki / s + kd s / (1 + s / n_f) is exactly ambopt's filtered PID: a
  :class:`~ambopt.controllers.Controller` with ``derivative_filter_hz = n_f / (2
  pi)``. Its equivalent stiffness and damping, k_y + kappa Re C(j w) and kappa Im
  C(j w) / w, are checked against the coefficients ROSS saved (a custom
  ``controller_transfer_function``, which ROSS does not save, is refused there).
  Note: ROSS's modal analysis evaluates these frequency-dependent coefficients at
  the rotor speed (interpolated by a smoothing spline), while ambopt solves the
  closed loop with C(lambda): with a derivative filter or an integrator their
  eigenvalues differ by that approximation.

Anything not representable raises :class:`~ambopt.errors.ModelError`, one line
naming the ROSS element and why.
"""

from __future__ import annotations

import json
import math
import re
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ambopt import _core
from ambopt.controllers import Controller
from ambopt.errors import ModelError
from ambopt.model import (
    Disk,
    MagneticBearing,
    PassiveBearing,
    Pedestal,
    PointMass,
    RotorModel,
    ShaftSection,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["from_ross", "write_ross_model"]

MU0 = 4e-7 * math.pi  # vacuum permeability [H/m], as ROSS
TOL = 1e-9  # relative: coefficients closer than this are equal (round-off)
AMB_TOL = 1e-6  # relative: a magnetic bearing's saved vs recomputed coefficients


def from_ross(
    source: str | Path | Mapping[str, Any] | Any, symmetrize: bool = False
) -> tuple[RotorModel, list[str]]:
    """The ambopt model of a ROSS rotor (see the module docstring for the mapping).

    Parameters
    ----------
    source : str, Path, mapping or ross.Rotor
        A ``.toml`` or ``.json`` file written by ROSS's ``Rotor.save``, its parsed
        contents, or a live ``ross.Rotor`` (saved to a temporary TOML file).
    symmetrize : bool, optional
        Replace anisotropic or not skew-symmetric bearing and seal coefficients,
        and point masses with mx != my, by their isotropic mean (a warning each)
        instead of refusing them.

    Returns
    -------
    model : RotorModel
        One shaft section per ROSS shaft element (or layered node span); nodes as
        ROSS's shaft nodes.
    warnings : list of str
        One line each: what was changed or approximated.

    Raises
    ------
    ModelError
        For an element ambopt cannot represent, naming it and why.
    """
    data, name = _read(source)
    return _Importer(data, name, bool(symmetrize)).build()


def write_ross_model(
    source: str | Path | Mapping[str, Any] | Any,
    out_path: str | Path,
    symmetrize: bool = False,
) -> list[str]:
    """Import a ROSS rotor (:func:`from_ross`) and save it as an ambopt model file
    (``.toml`` or ``.json`` by the suffix of ``out_path``); returns the warnings."""
    model, warnings = from_ross(source, symmetrize)
    model.save(out_path)
    return warnings


def _read(source: Any) -> tuple[Mapping[str, Any], str]:
    """(parsed ROSS file, model name) of a path, mapping or live ross.Rotor."""
    if isinstance(source, Mapping):
        return source, "ross rotor"
    if isinstance(source, (str, Path)):
        path = Path(source)
        if path.suffix.lower() not in (".toml", ".json"):
            raise ModelError(
                f"a ROSS rotor file must end in .toml or .json, got '{path}'"
            )
        if not path.is_file():
            raise ModelError(f"ROSS rotor file '{path}' does not exist")
        text = path.read_text(encoding="utf-8")
        try:
            data = (
                json.loads(text)
                if path.suffix.lower() == ".json"
                else tomllib.loads(text)
            )
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
            raise ModelError(f"cannot parse ROSS rotor file '{path}': {exc}") from None
        if not isinstance(data, Mapping):
            raise ModelError(
                f"ROSS rotor file '{path}' must hold a table of elements, got a "
                f"{type(data).__name__}"
            )
        return data, path.stem
    try:
        import ross
    except ImportError:
        raise ModelError(
            "source must be a ROSS .toml/.json file, its parsed contents or a "
            f"ross.Rotor, got {type(source).__name__}"
        ) from None
    if not isinstance(source, ross.Rotor):
        raise ModelError(f"source must be a ross.Rotor, got {type(source).__name__}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rotor.toml"
        try:
            source.save(path)
        except Exception as exc:  # ROSS's own failure, e.g. an element it cannot save
            raise ModelError(f"ROSS could not save the rotor: {exc}") from None
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    return data, str(getattr(source, "tag", None) or "ross rotor")


class _Element:
    """One table of a ROSS rotor file, ``<Class>_<tag>``, and its checked values."""

    def __init__(self, key: str, table: Any) -> None:
        if not isinstance(table, Mapping):
            raise ModelError(f"ROSS table '{key}' must be a table, got {table!r}")
        self.key, self.table = key, table
        self.kind = key.split("_", 1)[0]
        if "g0" in table:  # ROSS saves a MagneticBearingElement as a BearingElement
            self.kind = "MagneticBearingElement"
        self.name = str(table.get("tag") or key.partition("_")[2] or key)

    def __str__(self) -> str:
        node = f", node {self.table['n']}" if "n" in self.table else ""
        return f"ROSS element '{self.name}' ({self.kind}{node})"

    def fail(self, why: str) -> ModelError:
        return ModelError(f"{self}: {why}")

    def number(
        self, key: str, default: float | None = None, finite: bool = True
    ) -> float:
        value = self.table.get(key, default)
        if value is None:
            raise self.fail(f"{key} is missing")
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise self.fail(f"{key} must be a number, got {value!r}") from None
        if math.isnan(x) or (finite and math.isinf(x)):
            raise self.fail(f"{key} must be finite, got {x}")
        return x

    def node(self) -> int:
        raw = self.table.get("n")
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise self.fail(f"n must be a node number >= 0, got {raw!r}")
        n = self.number("n")
        if n != int(n) or n < 0:
            raise self.fail(f"n must be a node number >= 0, got {n}")
        return int(n)

    def values(self, key: str, default: Any = 0.0) -> np.ndarray:
        """A coefficient's values, one per frequency (or one)."""
        v = self.table.get(key, default)
        try:
            arr = np.atleast_1d(np.asarray(v, dtype=float))
        except (TypeError, ValueError):
            raise self.fail(f"{key} must be a number or a list of numbers") from None
        if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
            raise self.fail(f"{key} must be finite numbers, got {v!r}")
        return arr

    def per_axis(self, key: str, default: float) -> float:
        """A magnetic bearing's scalar, or its per-axis pair, which must agree."""
        v = self.values(key, default)
        if np.ptp(v) > TOL * np.max(np.abs(v)):
            raise self.fail(
                f"{key} = {v.tolist()} differs between its axes: ambopt's magnetic "
                "bearings are isotropic"
            )
        return float(v[0])


class _Importer:
    """Builds the RotorModel of a parsed ROSS file; ``origin`` keeps the ROSS
    element behind every part, to name it in the model's own checks."""

    PARTS = ("sections", "disks", "point_masses", "passive_bearings", "bearings")

    def __init__(self, data: Mapping[str, Any], name: str, symmetrize: bool) -> None:
        self.name, self.symmetrize = name, symmetrize
        self.warnings: list[str] = []
        self.parts: dict[str, list[Any]] = {k: [] for k in self.PARTS}
        self.origin: dict[str, list[_Element]] = {k: [] for k in self.PARTS}
        self.gains: dict[str, list[float]] = {"kp": [], "kd": [], "ki": []}
        self.shafts: list[_Element] = []
        self.others: list[_Element] = []
        for key, table in data.items():
            if key in ("parameters", "ross_version") or key.startswith("_"):
                continue
            el = _Element(key, table)
            if el.kind == "ShaftElement":
                self.shafts.append(el)
            elif el.kind in ("DiskElement", "PointMass") or "kxx" in el.table:
                self.others.append(el)
            else:
                raise el.fail(
                    "unknown element type: ambopt imports shaft elements, disks, point "
                    "masses, and bearings, seals and magnetic bearings given by "
                    "coefficients"
                )
        if not self.shafts:
            raise ModelError("the ROSS rotor has no ShaftElement")

    def add(self, kind: str, part: Any, el: _Element) -> None:
        self.parts[kind].append(part)
        self.origin[kind].append(el)

    def build(self) -> tuple[RotorModel, list[str]]:
        rotary_inertia, shear = self.shaft()
        self.pedestals = self.support_nodes()
        for el in self.others:
            if self.off_shaft(el):
                continue  # a support node's part: in its pedestal
            if el.kind == "DiskElement":
                mass, ip, idiam = (el.number(k) for k in ("m", "Ip", "Id"))
                disk = Disk(self.on_shaft(el), mass, ip, idiam, el.name)
                self.add("disks", disk, el)
            elif el.kind == "PointMass":
                self.point_mass(el)
            else:
                self.bearing(el)
        gains = None
        if self.parts["bearings"]:
            gains = {k: tuple(v) for k, v in self.gains.items() if k != "ki" or any(v)}
        p = self.parts
        try:
            model = RotorModel(
                sections=p["sections"], disks=p["disks"], bearings=p["bearings"],
                point_masses=p["point_masses"], passive_bearings=p["passive_bearings"],
                name=self.name, rotary_inertia=rotary_inertia, shear=shear,
                gains=gains,
            )  # fmt: skip
        except ModelError as exc:  # name the ROSS element behind the part
            where = re.match(r"(\w+)\[(\d+)\]", str(exc))
            if where and where.group(1) in self.origin:
                el = self.origin[where.group(1)][int(where.group(2))]
                raise ModelError(f"{el}: {exc}") from None
            raise
        return model, self.warnings

    # --- the shaft ---

    def shaft(self) -> tuple[bool, bool]:
        """Sections from the shaft elements; returns (rotary_inertia, shear)."""
        spans: dict[int, list[_Element]] = {}
        for i, el in enumerate(self.shafts):
            spans.setdefault(el.node() if "n" in el.table else i, []).append(el)
        nodes = sorted(spans)
        for k, n in enumerate(nodes):
            if n != k:
                where = f"follows n = {nodes[k - 1]}" if k else "is the first, not 0"
                raise spans[n][0].fail(
                    f"shaft element at n = {n} {where}: ambopt imports one continuous "
                    "shaft from node 0 (not several shafts or a co-axial rotor)"
                )
        first = self.shafts[0]
        rotary_inertia = bool(first.table.get("rotary_inertia", True))
        shear = bool(first.table.get("shear_effects", True))
        hutchinson = [(self.check(el, first, rotary_inertia, shear), el)
                      for el in self.shafts]  # fmt: skip
        for n in nodes:
            layers = spans[n]
            section = self.section(layers[0], shear) if len(layers) == 1 else None
            self.add("sections", section or self.merged(layers, shear), layers[0])
        layered = [n for n in nodes if len(spans[n]) > 1]
        if layered:
            self.warnings.append(
                f"{len(layered)} layered node spans of the ROSS shaft (several shaft "
                f"elements each, the first at nodes {layered[0]}-{layered[0] + 1}: "
                f"{', '.join(repr(e.name) for e in spans[layered[0]])}) are each one "
                "equivalent section (the same rho A, rho I, E I: exact without shear)"
            )
        ratios = [(r, el) for r, el in hutchinson if r is not None]
        if ratios:
            worst, el = max(ratios, key=lambda t: abs(t[0]))
            self.warnings.append(
                f"{len(ratios)} ROSS shaft elements use ROSS's Hutchinson shear "
                f"coefficient; ambopt uses Cowper's, larger by up to {100 * worst:.3g} "
                f"% ('{el.name}')"
            )
        return rotary_inertia, shear

    def check(
        self, el: _Element, first: _Element, rotary_inertia: bool, shear: bool
    ) -> float | None:
        """Check a shaft element's flags against the model's; returns Cowper's shear
        coefficient / ROSS's Hutchinson's - 1 for a "hutchinson" element, else None."""
        for flag, value in (
            ("rotary_inertia", rotary_inertia),
            ("shear_effects", shear),
        ):
            if bool(el.table.get(flag, True)) != value:
                raise el.fail(
                    f"{flag} = {not value} but '{first.name}' has {value}: ambopt's "
                    f"{'shear' if flag == 'shear_effects' else flag} is one flag for "
                    "the whole model"
                )
        gyro = bool(el.table.get("gyroscopic", True))
        if gyro != rotary_inertia:
            raise el.fail(
                f"gyroscopic = {gyro} with rotary_inertia = {not gyro}: ambopt's "
                "Rayleigh elements always have their gyroscopic matrix, its "
                "Euler-Bernoulli elements (rotary_inertia = False) neither"
            )
        for key, unit in (("axial_force", "N"), ("torque", "N m")):
            if el.number(key, 0.0) != 0.0:
                raise el.fail(
                    f"{key} = {el.number(key)} {unit}: ambopt has no axial-load or "
                    "torque stiffening"
                )
        method = str(el.table.get("shear_method_calc", "cowper")).lower()
        if not shear or method == "cowper":
            return None
        if method != "hutchinson":
            raise el.fail(f"unknown shear_method_calc '{method}'")
        E, _, G = self.material(el)
        if G is None:
            raise el.fail("its material has no G_s (needed with shear_effects)")
        nu = E / (2.0 * G) - 1.0
        idl, odl, idr, odr = self.diameters(el)
        m = (idl + idr) / (odl + odr)  # as ROSS: the mean diameters' ratio
        q = (1.0 + m * m) ** 2
        den = q * (7 + 12 * nu + 4 * nu * nu) + 4 * m * m * (5 + 6 * nu + 2 * nu * nu)
        ross = 6.0 * q * (1.0 + nu) / den
        return float(_core.hollow_shear_coefficient(1.0, m, nu)) / ross - 1.0

    @staticmethod
    def material(el: _Element) -> tuple[float, float, float | None]:
        """(E [Pa], rho [kg/m^3], G [Pa] or None) of a shaft element."""
        mat = el.table.get("material")
        if not isinstance(mat, Mapping):
            raise el.fail(f"material must be a table with E, rho, G_s, got {mat!r}")
        sub = _Element(el.key, {**mat, "tag": el.name})
        E, rho = sub.number("E"), sub.number("rho")
        if "G_s" in mat:
            return E, rho, sub.number("G_s")
        if "Poisson" in mat:
            return E, rho, E / (2.0 * (1.0 + sub.number("Poisson")))
        return E, rho, None

    @staticmethod
    def diameters(el: _Element) -> tuple[float, float, float, float]:
        """(idl, odl, idr, odr) [m]."""
        idl, odl = el.number("idl"), el.number("odl")
        return idl, odl, el.number("idr", idl), el.number("odr", odl)

    def section(self, el: _Element, shear: bool) -> ShaftSection:
        E, rho, G = self.material(el)
        idl, odl, idr, odr = self.diameters(el)
        if shear and (idl, odl) != (idr, odr):
            raise el.fail(
                "a conical element with shear_effects: ambopt's Timoshenko correction "
                "is for uniform elements only (set shear_effects = False in ROSS)"
            )
        return ShaftSection(
            length=el.number("L"), outer_radius=odl / 2, elements=1,
            youngs_modulus=E, density=rho, inner_radius=idl / 2, shear_modulus=G,
            outer_radius_end=odr / 2 if odr != odl else None,
            inner_radius_end=idr / 2 if idr != idl else None,
            mass_damping=el.number("alpha", 0.0),
            stiffness_damping=el.number("beta", 0.0),
        )  # fmt: skip

    def merged(self, layers: list[_Element], shear: bool) -> ShaftSection:
        """One uniform section with the layers' summed rho A, rho I and E I (their
        element matrices add up to its exactly, without shear)."""
        first = layers[0]
        if shear:
            raise first.fail(
                f"layered with {', '.join(repr(e.name) for e in layers[1:])} (one node "
                "span) and shear_effects: ROSS's Timoshenko terms of each layer do not "
                "add up to one element's (set shear_effects = False in ROSS)"
            )
        a = b = c = ro = 0.0  # rho A [kg/m], rho I [kg m], E I [N m^2], radius [m]
        for el in layers:
            for key in ("L", "alpha", "beta"):
                x, x0 = el.number(key, 0.0), first.number(key, 0.0)
                if not math.isclose(x, x0, rel_tol=TOL):
                    raise el.fail(
                        f"{key} = {x} differs from its layer '{first.name}''s {x0}: "
                        "layers are merged only with equal lengths and damping"
                    )
            idl, odl, idr, odr = self.diameters(el)
            if (idl, odl) != (idr, odr):
                raise el.fail("a conical layer: only uniform layers are merged")
            E, rho, _ = self.material(el)
            area, inertia = (
                math.pi * (odl**2 - idl**2) / 4,
                math.pi * (odl**4 - idl**4) / 64,
            )
            a, b, c = a + rho * area, b + rho * inertia, c + E * inertia
            ro = max(ro, odl / 2)
        # one density: rho A = rho pi (ro^2 - ri^2), rho I = rho A (ro^2 + ri^2) / 4
        ri2 = 4.0 * b / a - ro * ro
        inner = min(self.diameters(el)[0] for el in layers) / 2
        if math.isclose(ri2, inner * inner, rel_tol=1e-9, abs_tol=1e-12 * ro * ro):
            ri2 = inner * inner  # (contiguous layers of one density: their bore)
        if not 0.0 <= ri2 < ro * ro:
            raise first.fail(
                f"its layers have no equivalent hollow section of outer radius {ro} m "
                f"(its inner radius^2 would be {ri2} m^2)"
            )
        area, inertia = math.pi * (ro * ro - ri2), math.pi * (ro**4 - ri2 * ri2) / 4
        return ShaftSection(
            length=first.number("L"), outer_radius=ro, elements=1,
            youngs_modulus=c / inertia, density=a / area, inner_radius=math.sqrt(ri2),
            mass_damping=first.number("alpha", 0.0),
            stiffness_damping=first.number("beta", 0.0),
        )  # fmt: skip

    # --- point masses and bearings ---

    def off_shaft(self, el: _Element) -> bool:
        """True for a point mass or a bearing to ground at a node beyond the shaft:
        a support node (ROSS's support mass, linked by a bearing's n_link)."""
        return (
            el.kind != "DiskElement"
            and el.table.get("n_link") is None
            and el.node() > len(self.parts["sections"])
        )

    def support_nodes(self) -> dict[int, tuple[Pedestal, list[_Element]]]:
        """The pedestals of the support nodes: each a support mass (point masses
        and bearing mass coefficients) on its bearings to ground (isotropic, without
        cross-coupling), linked to the shaft by exactly one bearing's n_link."""
        parts: dict[int, list[_Element]] = {}
        for el in self.others:
            if self.off_shaft(el):
                parts.setdefault(el.node(), []).append(el)
        links: dict[int, list[_Element]] = {}
        for el in self.others:
            link = el.table.get("n_link")
            if (
                el.kind not in ("DiskElement", "PointMass")
                and link is not None
                and int(link) > len(self.parts["sections"])  # (else: pedestal())
            ):
                links.setdefault(int(link), []).append(el)
        out = {}
        for node, linked in links.items():
            if len(linked) > 1:
                raise linked[1].fail(
                    f"n_link = {node}: the support node is linked by "
                    f"{len(linked)} bearings ({', '.join(str(e) for e in linked)}); "
                    "ambopt's pedestal sits under one bearing"
                )
            for el in self.others:
                if el.table.get("n_link") is not None and el.node() == node:
                    raise el.fail(
                        f"n_link = {el.table['n_link']} from support node {node}: a "
                        "chain of support nodes is not imported"
                    )
            mass = k = c = 0.0
            for el in parts.get(node, []):
                if el.kind == "PointMass":
                    m = el.table.get("m")
                    mx, my = el.number("mx", m), el.number("my", m)
                    if not math.isclose(mx, my, rel_tol=TOL):
                        raise el.fail(
                            f"mx = {mx} != my = {my} kg: a pedestal's mass is isotropic"
                        )
                    mass += mx
                    continue
                kk, kc, dk = self.coefficients(el, "k", "N/m")
                cc_, ccc, dc = self.coefficients(el, "c", "N s/m")
                mm, mc, dm = self.coefficients(el, "m", "kg")
                if kc or ccc or mc:
                    raise el.fail(
                        "a cross-coupled support under a pedestal (kxy, cxy or mxy "
                        "nonzero): ambopt's pedestal is isotropic without "
                        "cross-coupling"
                    )
                if max(dk, dc, dm) > 0.0:  # (symmetrize: the isotropic mean)
                    self.warnings.append(
                        f"{el}: symmetrized to k = {kk:.6g} N/m, c = {cc_:.6g} N s/m, "
                        f"m = {mm:.6g} kg: changed by {100 * max(dk, dc, dm):.3g} %"
                    )
                k, c, mass = k + kk, c + cc_, mass + mm
            if not (mass > 0.0 and k > 0.0):
                raise linked[0].fail(
                    f"n_link = {node}: its support node has mass {mass} kg and "
                    f"stiffness to ground {k} N/m; a pedestal needs both > 0 (a "
                    "point mass and a bearing to ground at the support node)"
                )
            out[node] = (Pedestal(mass, k, c), parts[node])
        for node, els in parts.items():
            if node not in out:
                last = len(self.parts["sections"])
                raise els[0].fail(
                    f"node {node} is off the shaft (nodes 0..{last}) and no bearing "
                    "links it (n_link): a support node belongs under one bearing"
                )
        return out

    def pedestal(self, el: _Element) -> Pedestal | None:
        """The pedestal under a bearing with n_link (None without)."""
        link = el.table.get("n_link")
        if link is None:
            return None
        link = int(link)
        if link <= len(self.parts["sections"]):
            raise el.fail(
                f"n_link = {link}: a bearing between two shaft nodes; ambopt's "
                "bearings connect a shaft node to ground or to a support node "
                "(a pedestal)"
            )
        return self.pedestals[link][0]

    def on_shaft(self, el: _Element) -> int:
        n, last = el.node(), len(self.parts["sections"])
        if n > last:
            raise el.fail(
                f"node {n} is off the shaft (nodes 0..{last}): on a support node only "
                "point masses and bearings to ground are imported (not a chain of "
                "support nodes, nor a disk)"
            )
        return n

    def point_mass(self, el: _Element) -> None:
        node, m = self.on_shaft(el), el.table.get("m")
        mx, my = el.number("mx", m), el.number("my", m)
        if not math.isclose(mx, my, rel_tol=TOL):
            if not self.symmetrize:
                raise el.fail(
                    f"mx = {mx} != my = {my} kg: ambopt's point masses are isotropic "
                    "(symmetrize=True or --symmetrize takes the mean)"
                )
            self.warnings.append(
                f"{el}: symmetrized to the mean mass {(mx + my) / 2} kg (mx = {mx}, "
                f"my = {my} kg: changed by {100 * abs(mx - my) / (mx + my):.3g} %)"
            )
        if mx + my != 0.0:
            self.add("point_masses", PointMass(node, (mx + my) / 2, el.name), el)

    def bearing(self, el: _Element) -> None:
        pedestal = self.pedestal(el)
        node = self.on_shaft(el)
        if "g0" in el.table:
            self.magnetic(el, node, pedestal)
            return
        k, kc, dk = self.coefficients(el, "k", "N/m")
        c, cc, dc = self.coefficients(el, "c", "N s/m")
        m, mc, dm = self.coefficients(el, "m", "kg")
        if mc != 0.0:  # a skew-symmetric mass
            if not self.symmetrize:
                raise el.fail(
                    f"cross-coupled mass coefficients (mxy = {mc:.6g} kg = -myx): "
                    "ambopt's point masses are isotropic (symmetrize=True drops them)"
                )
            dm = max(dm, abs(mc) / math.hypot(m, mc))
        if max(dk, dc, dm) > 0.0:
            self.warnings.append(
                f"{el}: symmetrized to k = {k:.6g} N/m, k_yz = {kc:.6g} N/m, c = "
                f"{c:.6g} N s/m, c_yz = {cc:.6g} N s/m: stiffness changed by "
                f"{100 * dk:.3g} %, damping by {100 * dc:.3g} %, mass by "
                f"{100 * dm:.3g} % (relative Frobenius norm of the part dropped)"
            )
        if m < 0.0:
            raise el.fail(f"mass coefficient mxx = {m} kg < 0")
        if m > 0.0:
            self.add(
                "point_masses", PointMass(node, m, f"{el.name} (bearing mass)"), el
            )
        if (k, kc, c, cc) != (0.0, 0.0, 0.0, 0.0) or m == 0.0:
            part = PassiveBearing(node, k, c, kc, cc, el.name, pedestal)
            self.add("passive_bearings", part, el)

    def coefficients(
        self, el: _Element, x: str, unit: str
    ) -> tuple[float, float, float]:
        """(direct, cross, relative change) of a bearing's k, c or m (``x``): the
        isotropic xx = yy and skew xy = -yx parts, checked (or made, the change the
        relative Frobenius norm of the part dropped)."""
        vals = {
            ij: el.values(
                f"{x}{ij}", el.table.get(f"{x}xx", 0.0) if ij == "yy" else 0.0
            )
            for ij in ("xx", "xy", "yx", "yy")
        }
        scale = max(float(np.max(np.abs(v))) for v in vals.values())
        for ij, v in vals.items():
            if np.ptp(v) > TOL * scale:
                raise el.fail(
                    f"{x}{ij} depends on frequency ({v.min():.6g} .. {v.max():.6g} "
                    f"{unit} over {v.size} frequencies): ambopt's supports are "
                    "constant; freeze the coefficients at one speed in ROSS first"
                )
        xx, xy, yx, yy = (float(vals[ij][0]) for ij in ("xx", "xy", "yx", "yy"))
        aniso, sym = (xx - yy) / 2, (xy + yx) / 2
        norm = math.sqrt(xx * xx + xy * xy + yx * yx + yy * yy)
        change = math.sqrt(2.0) * math.hypot(aniso, sym) / norm if norm else 0.0
        if change > TOL and not self.symmetrize:
            why = (
                f"{x}xx = {xx:.6g} != {x}yy = {yy:.6g} {unit} (anisotropic)"
                if abs(aniso) > TOL * scale
                else f"{x}xy = {xy:.6g} != -{x}yx = {-yx:.6g} {unit} (not "
                "skew-symmetric)"
            )
            raise el.fail(
                f"{why}: ambopt's supports are isotropic with skew-symmetric "
                "cross-coupling (symmetrize=True or --symmetrize takes the isotropic "
                "mean and the skew part)"
            )
        return (xx + yy) / 2, (xy - yx) / 2, change if change > TOL else 0.0

    def magnetic(self, el: _Element, node: int, pedestal: Pedestal | None) -> None:
        """A MagneticBearingElement: pole geometry -> k_i, k_y; its PID -> gains and
        derivative filter, checked against the coefficients ROSS saved."""
        g0, ag, nw = el.number("g0"), el.number("ag"), el.number("nw")
        cos_alpha = math.cos(el.number("alpha", 0.39269908))
        i0 = el.per_axis("i0", 1.0)
        k_amp, k_sense = el.per_axis("k_amp", 1.0), el.per_axis("k_sense", 1.0)
        kp, kd, ki = (el.number(f"{g}_pid", 0.0) for g in ("kp", "kd", "ki"))
        n_f = el.number("n_f", 1e4, finite=False)  # [rad/s]; inf: no filter
        if n_f <= 0.0:
            raise el.fail(f"n_f = {n_f} rad/s must be > 0")
        for key, v in (("g0", g0), ("ag", ag), ("nw", nw), ("i0", i0),
                       ("k_amp", k_amp), ("k_sense", k_sense)):  # fmt: skip
            if not v > 0.0:
                raise el.fail(f"{key} = {v} must be > 0")
        flux = MU0 * nw * nw * ag * cos_alpha  # [N m^2 / A^2]
        k_i, k_y = flux * i0 / g0**2, -flux * i0 * i0 / g0**3  # [N/A], [N/m]
        kappa = k_i * k_sense * k_amp
        w = el.values("frequency", [1.0])  # [rad/s]
        if not np.all(w > 0.0):
            raise el.fail(
                f"its coefficients are saved at frequencies {w.tolist()} rad/s: they "
                "must be > 0 to check them against the PID"
            )
        s = 1j * w
        C = kp + ki / s + kd * s / (1.0 + s / n_f)
        k_eq, c_eq = k_y + kappa * C.real, kappa * C.imag / w
        zero = np.zeros_like(w)
        expected = {"kxx": k_eq, "kyy": k_eq, "kxy": zero, "kyx": zero,
                    "cxx": c_eq, "cyy": c_eq, "cxy": zero, "cyx": zero}  # fmt: skip
        for key, want in expected.items():
            saved = el.values(key)
            scale = np.max(np.abs(c_eq if key[0] == "c" else k_eq))
            j = int(np.argmax(np.abs(saved - want))) if saved.size == w.size else 0
            if saved.size != w.size:
                raise el.fail(
                    f"{key} has {saved.size} values but frequency has {w.size} (a "
                    "missing or partial frequency list)"
                )
            if abs(saved[j] - want[j]) > AMB_TOL * scale:
                raise el.fail(
                    f"its saved {key} ({saved[j]:.6g} at {w[j]:.6g} rad/s) is not that "
                    f"of its pole geometry and PID gains ({want[j]:.6g}): a custom "
                    "controller_transfer_function (ROSS does not save it) is not "
                    "imported"
                )
        controller = None
        if kd != 0.0 and math.isfinite(n_f):
            controller = Controller(derivative_filter_hz=n_f / (2.0 * math.pi))
        bearing = MagneticBearing(
            node, k_i, k_y, k_sense, k_amp, el.name, controller, pedestal
        )
        self.add("bearings", bearing, el)
        for g, v in (("kp", kp), ("kd", kd), ("ki", ki)):
            self.gains[g].append(v)
