"""Stubs of the compiled core (see cpp/bindings)."""

import enum
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

MAX_DENSE_DOF: int
MAX_DENSE_CHECK_DOF: int
MAX_PEDESTAL_RATIO: float

class NumericalError(RuntimeError): ...
class UnstableSystemError(ValueError): ...

class ModeStatus(enum.IntEnum):
    """Outcome of a mode's Newton correction or continuation."""

    ok = 0
    not_converged = 1
    collision = 2

class ModalSolution:
    @property
    def values(self) -> NDArray[np.complex128]: ...
    @property
    def vectors(self) -> NDArray[np.complex128]: ...
    @property
    def left(self) -> NDArray[np.complex128]: ...
    @property
    def whirl(self) -> NDArray[np.int32]: ...
    @property
    def number(self) -> NDArray[np.int32]: ...
    @property
    def max_real(self) -> float: ...

class Rotor:
    def __init__(
        self,
        elements: NDArray[np.float64],
        bodies: NDArray[np.float64],
        bearings: NDArray[np.float64],
        rotary_inertia: bool = True,
        shear: bool = False,
        structural_damping: float = 0.0,
        controllers: Sequence[
            tuple[
                float,
                Sequence[
                    tuple[
                        NDArray[np.float64],
                        NDArray[np.float64],
                        NDArray[np.float64],
                        float,
                    ]
                ],
                int,
                Sequence[tuple[int, float]],
            ]
        ] = ...,
        supports: NDArray[np.float64] = ...,
    ) -> None: ...
    @property
    def n_nodes(self) -> int: ...
    @property
    def n_dof(self) -> int: ...
    @property
    def n_bearings(self) -> int: ...
    @property
    def n_gains(self) -> int: ...
    @property
    def controlled(self) -> bool: ...
    @property
    def cross_coupled(self) -> bool: ...
    def with_supports(self, supports: NDArray[np.float64]) -> Rotor: ...
    @property
    def symmetric(self) -> bool: ...
    @property
    def sensor_dofs(self) -> NDArray[np.int32]: ...
    def n_modes(self, gains: NDArray[np.float64]) -> int: ...
    def controller_transfer(
        self, bearing: int, gains: NDArray[np.float64], s: complex
    ) -> tuple[complex, complex, complex]: ...
    def bearing_term(
        self, bearing: int, gains: NDArray[np.float64], s: complex
    ) -> tuple[complex, complex, complex]: ...
    def pedestal_factor(
        self, term: int, gains: NDArray[np.float64], s: complex
    ) -> complex: ...
    @property
    def rational(self) -> bool: ...
    @property
    def n_pedestals(self) -> int: ...
    def controller_gain_term(
        self, gain: int, gains: NDArray[np.float64], s: complex
    ) -> tuple[complex, complex]: ...
    def controller_realization(
        self, bearing: int, gains: NDArray[np.float64]
    ) -> tuple[
        NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float, float
    ]: ...
    @property
    def bandwidth(self) -> int: ...
    @property
    def bearing_dofs(self) -> NDArray[np.int32]: ...
    def M(self) -> NDArray[np.float64]: ...
    def G(self) -> NDArray[np.float64]: ...
    def Kc(self) -> NDArray[np.float64]: ...
    def Cc(self) -> NDArray[np.float64]: ...
    def band(self, which: str) -> NDArray[np.float64]: ...
    def D(self, omega: float, gains: NDArray[np.float64]) -> NDArray[np.complex128]: ...
    def K(self, gains: NDArray[np.float64]) -> NDArray[np.complex128]: ...
    def bearing_stiffness(self, gains: NDArray[np.float64]) -> NDArray[np.float64]: ...
    def energy_stable(self, gains: NDArray[np.float64]) -> bool: ...
    def bearing_damping(self, gains: NDArray[np.float64]) -> NDArray[np.float64]: ...
    def gain_dof(self, m: int) -> int: ...
    def gain_derivative(self, m: int) -> float: ...

def beam_matrices(
    length: float,
    outer_radius: float,
    inner_radius: float,
    youngs_modulus: float,
    density: float,
    shear_modulus: float,
    rotary_inertia: bool = True,
    shear: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]: ...
def ring_body(
    outer_radius: float, inner_radius: float, length: float, density: float
) -> tuple[float, float, float]: ...
def hollow_shear_coefficient(
    outer_radius: float, inner_radius: float, poisson: float
) -> float: ...
def solve_quadratic(
    M: NDArray[np.float64],
    D: NDArray[np.complex128],
    K: NDArray[np.complex128],
    vectors: bool = True,
) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]: ...
def normalize_modes(
    M: NDArray[np.float64],
    D: NDArray[np.complex128],
    values: NDArray[np.complex128],
    U: NDArray[np.complex128],
) -> NDArray[np.complex128]: ...
def label_modes(
    values: NDArray[np.complex128],
    controller: Sequence[bool] = ...,
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int32]]: ...
def solve_closed_loop(
    rotor: Rotor, omega: float, gains: NDArray[np.float64], vectors: bool = True
) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]: ...
def controller_share(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    value: complex,
    u: NDArray[np.complex128],
) -> float: ...
def controller_modes(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    values: NDArray[np.complex128],
    vectors: NDArray[np.complex128],
    left: NDArray[np.complex128] = ...,
) -> list[bool]: ...
def rotor_modes(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    vectors: bool = True,
    max_modes: int = -1,
) -> ModalSolution: ...
def sweep_speeds(
    rotor: Rotor, omegas: NDArray[np.float64], gains: NDArray[np.float64]
) -> tuple[NDArray[np.complex128], NDArray[np.int32], NDArray[np.int32]]: ...
def null_vector(
    rotor: Rotor, omega: float, gains: NDArray[np.float64], lam: complex
) -> NDArray[np.complex128] | None: ...
def refine_mode(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    lam: complex,
    u: NDArray[np.complex128],
    max_iter: int = 8,
) -> tuple[complex, NDArray[np.complex128], bool, int, float]: ...
def lyapunov_diagonal(
    lam: NDArray[np.complex128], Q: NDArray[np.complex128]
) -> NDArray[np.complex128]: ...
def lyapunov_schur(
    A: NDArray[np.complex128], Q: NDArray[np.complex128]
) -> NDArray[np.complex128]: ...
def modal_input_matrix(
    rotor: Rotor, U: NDArray[np.complex128]
) -> NDArray[np.complex128]: ...
def h2_norm(
    lam: NDArray[np.complex128], B: NDArray[np.complex128], C: NDArray[np.complex128]
) -> float: ...
def h2_error(
    lam: NDArray[np.complex128],
    B: NDArray[np.complex128],
    lam_r: NDArray[np.complex128],
    B_r: NDArray[np.complex128],
    C: NDArray[np.complex128] = ...,
    C_r: NDArray[np.complex128] = ...,
) -> float: ...
def eigenpair_sensitivities(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    values: NDArray[np.complex128],
    U: NDArray[np.complex128],
    with_speed: bool = False,
) -> tuple[NDArray[np.complex128], list[NDArray[np.complex128]]]: ...

class Continuation:
    @property
    def values(self) -> NDArray[np.complex128]: ...
    @property
    def vectors(self) -> NDArray[np.complex128]: ...
    @property
    def left(self) -> NDArray[np.complex128]: ...
    @property
    def status(self) -> NDArray[np.int32]: ...
    @property
    def ok(self) -> NDArray[np.bool_]: ...
    @property
    def steps(self) -> NDArray[np.int32]: ...

def continue_modes(
    rotor: Rotor,
    omega0: float,
    gains0: NDArray[np.float64],
    values0: NDArray[np.complex128],
    U0: NDArray[np.complex128],
    omega1: float,
    gains1: NDArray[np.float64],
    max_halvings: int = 4,
) -> Continuation: ...
def arnoldi_modes(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    n_modes: int,
    shift: float = 0.0,
) -> tuple[NDArray[np.complex128], NDArray[np.complex128], bool]: ...

class ModesWithin:
    @property
    def values(self) -> NDArray[np.complex128]: ...
    @property
    def vectors(self) -> NDArray[np.complex128]: ...
    @property
    def beyond(self) -> NDArray[np.complex128]: ...
    @property
    def center(self) -> complex: ...
    @property
    def radius(self) -> float: ...
    @property
    def max_real(self) -> float: ...
    @property
    def ok(self) -> bool: ...

def modes_within(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    center: complex,
    radius: float,
) -> ModesWithin: ...
def stability_radius(
    rotor: Rotor, gains: NDArray[np.float64], floor: float = 0.0
) -> float: ...

class StabilityMargin:
    @property
    def max_real(self) -> float: ...
    @property
    def radius(self) -> float: ...
    @property
    def values(self) -> NDArray[np.complex128]: ...

def stability_margin(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    floor: float = 0.0,
    krylov: bool = False,
) -> StabilityMargin: ...

class TrackedModes:
    @property
    def omega(self) -> float: ...
    @property
    def gains(self) -> NDArray[np.float64]: ...
    @property
    def values(self) -> NDArray[np.complex128]: ...
    @property
    def vectors(self) -> NDArray[np.complex128]: ...
    @property
    def left(self) -> NDArray[np.complex128]: ...
    @property
    def dvalues(self) -> NDArray[np.complex128]: ...
    @property
    def dvectors(self) -> NDArray[np.complex128]: ...
    @property
    def dleft(self) -> NDArray[np.complex128]: ...
    @property
    def status(self) -> NDArray[np.int32]: ...
    @property
    def ok(self) -> NDArray[np.bool_]: ...
    @property
    def steps(self) -> NDArray[np.int32]: ...
    @property
    def iterations(self) -> NDArray[np.int32]: ...
    @property
    def with_speed(self) -> bool: ...

def correct_modes(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    values: NDArray[np.complex128],
    U: NDArray[np.complex128],
    with_speed: bool = True,
) -> TrackedModes: ...
def track_modes(
    rotor: Rotor,
    start: TrackedModes,
    omega: float,
    gains: NDArray[np.float64],
    max_halvings: int = 4,
    keep_speed: bool = True,
    threads: int = 1,
) -> TrackedModes: ...

class CostValue:
    @property
    def J(self) -> float: ...
    @property
    def gradient(self) -> NDArray[np.float64]: ...
    @property
    def max_real(self) -> float: ...
    @property
    def unstable_mode(self) -> int: ...

class BatchResult:
    @property
    def modes(self) -> TrackedModes: ...
    @property
    def cost(self) -> CostValue: ...
    @property
    def certified(self) -> bool: ...
    @property
    def error(self) -> str: ...

def performance_index(
    rotor: Rotor,
    modes: TrackedModes,
    S1: NDArray[np.float64],
    S2: NDArray[np.float64],
    T: NDArray[np.float64],
    kappa_in_control: bool = True,
    impulse_z0: bool = True,
    gradient: bool = True,
) -> CostValue: ...
def evaluate_batch(
    rotor: Rotor,
    starts: list[TrackedModes],
    omegas: NDArray[np.float64],
    gains: NDArray[np.float64],
    S1: list[NDArray[np.float64]],
    S2: list[NDArray[np.float64]],
    T: list[NDArray[np.float64]],
    kappa_in_control: bool = True,
    impulse_z0: bool = True,
    threads: int = 0,
) -> list[BatchResult]: ...

class SensitivityPeaks:
    @property
    def peak(self) -> NDArray[np.float64]: ...
    @property
    def frequency(self) -> NDArray[np.float64]: ...
    @property
    def gradient(self) -> list[NDArray[np.float64]]: ...
    @property
    def error(self) -> list[str]: ...
    @property
    def unstable(self) -> list[int]: ...

def bearing_receptance(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    s: complex,
    closed: bool = True,
) -> NDArray[np.complex128]: ...
def axis_sensitivity(
    rotor: Rotor,
    omega: float,
    gains: NDArray[np.float64],
    frequencies: NDArray[np.float64],
) -> NDArray[np.complex128]: ...
def sensitivity_peaks(
    rotor: Rotor,
    omegas: NDArray[np.float64],
    gains: NDArray[np.float64],
    w_low: float,
    w_high: float,
    grid: int = 80,
    n_poles: int = 20,
    gradient: bool = False,
    threads: int = 0,
) -> SensitivityPeaks: ...
def unbalance_response(
    rotor: Rotor,
    omegas: NDArray[np.float64],
    gains: NDArray[np.float64],
    nodes: NDArray[np.int32],
    unbalances: NDArray[np.complex128],
    dofs: NDArray[np.int32],
    threads: int = 0,
) -> NDArray[np.complex128]: ...
