"""Weights of the performance index J (paper eq. 3-2): S1, S2 and T per bearing."""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ambopt.model import read_table

__all__ = ["Weights"]


def _weight_matrix(name: str, value: Any, nb: int | None) -> np.ndarray:
    """A weight given as its diagonal (list) or as a full matrix (nested list)."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a list of numbers (the diagonal) or a square matrix, "
            f"got {value!r}"
        ) from None
    if a.ndim == 1:
        a = np.diag(a)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ValueError(f"{name} must be square, got shape {a.shape}")
    if nb is not None and a.shape[0] != nb:
        raise ValueError(
            f"{name} must be {nb} x {nb} (one row per bearing), got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    # (np.allclose(a, a.T, rtol=1e-12, atol=0), without its overhead)
    if not (np.abs(a - a.T) <= 1e-12 * np.abs(a.T)).all():
        raise ValueError(f"{name} must be symmetric, got {a.tolist()}")
    # (a frozen Weights: its matrices too, on a read-only buffer, so that no
    # setflags(write=True) can make them, or the shared paper() default, writeable)
    return np.frombuffer(a.tobytes(), dtype=float).reshape(a.shape)


@dataclass(frozen=True)
class Weights:
    """Weights of the performance index (eq. 3-2), one row per bearing.

    Attributes
    ----------
    S1 : ndarray, (nb, nb)
        On the bearing displacements p_b [1/m^2 s per unit J]; symmetric positive
        semi-definite.
    S2 : ndarray, (nb, nb)
        On the bearing velocities p_b'; symmetric positive semi-definite.
    T : ndarray, (nb, nb)
        On the control u; symmetric positive definite.

    Each can be given as its diagonal (a list) or as a full matrix; they are
    stored as read-only float arrays (copies: a Weights is immutable).
    """

    S1: np.ndarray
    S2: np.ndarray
    T: np.ndarray

    def __post_init__(self) -> None:
        s1 = _weight_matrix("S1", self.S1, None)
        nb = s1.shape[0]
        s2 = _weight_matrix("S2", self.S2, nb)
        t = _weight_matrix("T", self.T, nb)
        for name, a in (("S1", s1), ("S2", s2)):
            low = float(np.linalg.eigvalsh(a).min())
            if low < -1e-12 * max(1.0, float(np.abs(a).max())):
                raise ValueError(
                    f"{name} must be positive semi-definite, its smallest eigenvalue "
                    f"is {low:.6g}"
                )
        low = float(np.linalg.eigvalsh(t).min())
        if not low > 0:
            raise ValueError(
                f"T must be positive definite, its smallest eigenvalue is {low:.6g}"
            )
        object.__setattr__(self, "S1", s1)
        object.__setattr__(self, "S2", s2)
        object.__setattr__(self, "T", t)

    @classmethod
    def paper(cls) -> Weights:
        """The weights of the paper's Section 4: S1 = diag(2, 10) x 1e3,
        S2 = diag(10, 50), T = diag(0.2, 1) x 1e-4 (one shared, immutable
        instance)."""
        if cls is Weights:  # (one checked instance: the default of every descent)
            return _PAPER
        return cls(_PAPER.S1, _PAPER.S2, _PAPER.T)

    def __reduce__(self) -> tuple[Any, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        # (a copy or an unpickled Weights is checked and frozen again)
        return (type(self), (self.S1, self.S2, self.T))

    @property
    def n_bearings(self) -> int:
        return int(self.S1.shape[0])

    def scaled(self, s1: float = 1.0, s2: float = 1.0, t: float = 1.0) -> Weights:
        """These weights with S1, S2, T multiplied by factors."""
        return Weights(self.S1 * s1, self.S2 * s2, self.T * t)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Weights:
        """From ``{"S1": ..., "S2": ..., "T": ...}`` (diagonals or matrices)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"weights must be a table with S1, S2, T, got {data!r}")
        missing = {"S1", "S2", "T"} - set(data)
        unknown = set(data) - {"S1", "S2", "T"}
        if missing or unknown:
            raise ValueError(
                "weights need exactly the keys S1, S2, T"
                + (f"; missing {sorted(missing)}" if missing else "")
                + (f"; unknown {sorted(unknown)}" if unknown else "")
            )
        return cls(data["S1"], data["S2"], data["T"])

    @classmethod
    def load(cls, path: str | Path) -> Weights:
        """From a ``.toml`` or ``.json`` file with keys S1, S2, T."""
        return cls.from_dict(read_table(path, "weights"))

    @classmethod
    def load_sets(cls, path: str | Path) -> list[Weights]:
        """Weight sets for a sweep from a file.

        - ``.toml`` / ``.json``: one set (keys S1, S2, T) or ``sets = [{S1, S2, T},
          ...]``.
        - ``.csv``: one set per row; columns ``S1_1 .. S1_nb``, ``S2_1 ..``,
          ``T_1 ..`` hold the diagonals.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".csv":
            if not path.is_file():
                raise ValueError(f"weights file '{path}' does not exist")
            with path.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
            if not rows:
                raise ValueError(f"weights file '{path}' has no rows")
            out = []
            for r, row in enumerate(rows, start=2):
                diag: dict[str, list[float]] = {"S1": [], "S2": [], "T": []}
                for name in diag:
                    b = 1
                    while f"{name}_{b}" in row:
                        try:
                            diag[name].append(float(row[f"{name}_{b}"]))
                        except (TypeError, ValueError):
                            raise ValueError(
                                f"weights file '{path}', line {r}: {name}_{b} must "
                                f"be a number, got {row[f'{name}_{b}']!r}"
                            ) from None
                        b += 1
                    if not diag[name]:
                        raise ValueError(
                            f"weights file '{path}' needs columns {name}_1, "
                            f"{name}_2, ... (the diagonal of {name})"
                        )
                out.append(
                    cls(np.diag(diag["S1"]), np.diag(diag["S2"]), np.diag(diag["T"]))
                )
            return out
        if suffix not in (".toml", ".json"):
            raise ValueError(
                f"weights file must end in .toml, .json or .csv, got '{path}'"
            )
        data = read_table(path, "weights")
        if isinstance(data, Mapping) and set(data) == {"sets"}:
            sets = data["sets"]
            if not isinstance(sets, list) or not sets:
                raise ValueError(f"'sets' in '{path}' must be a non-empty list")
            return [cls.from_dict(d) for d in sets]
        return [cls.from_dict(data)]

    def to_dict(self) -> dict[str, Any]:
        def out(a: np.ndarray) -> list[Any]:
            if np.count_nonzero(a - np.diag(np.diag(a))) == 0:
                return [float(x) for x in np.diag(a)]
            return a.tolist()

        return {"S1": out(self.S1), "S2": out(self.S2), "T": out(self.T)}


_PAPER = Weights(np.diag([2e3, 1e4]), np.diag([10.0, 50.0]), np.diag([0.2e-4, 1e-4]))


def check_weights(weights: Any, n_bearings: int) -> Weights:
    """``weights`` (None: the paper's) checked to be a Weights for ``n_bearings``."""
    w = Weights.paper() if weights is None else weights
    if not isinstance(w, Weights):
        raise ValueError(f"weights must be a Weights, got {weights!r}")
    if w.n_bearings != n_bearings:
        raise ValueError(
            f"weights are {w.n_bearings} x {w.n_bearings} but the model has "
            f"{n_bearings} bearings"
        )
    return w
