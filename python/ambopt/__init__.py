"""ambopt: flexible rotors on active magnetic bearings.

Finite-element rotor models in complex coordinates, their complex modes and
Campbell diagrams, computed by a compiled C++/Eigen core. See the README.

>>> import ambopt
>>> system = ambopt.load_model("flywheel").assemble()
>>> modes = system.modes(speed_rpm=5000, kp=[0.4, 0.4], kd=[0.001, 0.001])
>>> modes.labels[:4]
['1B', '1F', '2B', '2F']
"""

from __future__ import annotations

from ambopt.campbell import CampbellDiagram
from ambopt.checks import rpm_to_rad_s
from ambopt.errors import ModelError, NumericalError, UnstableSystemError
from ambopt.level1 import Level1Result
from ambopt.margins import AxisResponses, Margins
from ambopt.modal import Modes
from ambopt.model import (
    Disk,
    MagneticBearing,
    PassiveBearing,
    Pedestal,
    PointMass,
    Ring,
    RotorModel,
    ShaftSection,
    builtin_models,
    load_model,
)
from ambopt.reduction import H2Table, ModalModel
from ambopt.sensitivity import EigenSensitivities, GainScan
from ambopt.system import RotorSystem
from ambopt.unbalance import Unbalance, UnbalanceResponse
from ambopt.weights import Weights

__version__ = "0.1.0"

__all__ = [
    "AxisResponses",
    "CampbellDiagram",
    "Disk",
    "EigenSensitivities",
    "GainScan",
    "H2Table",
    "Level1Result",
    "MagneticBearing",
    "Margins",
    "ModalModel",
    "ModelError",
    "Modes",
    "NumericalError",
    "PassiveBearing",
    "Pedestal",
    "PointMass",
    "Ring",
    "RotorModel",
    "RotorSystem",
    "ShaftSection",
    "Unbalance",
    "UnbalanceResponse",
    "UnstableSystemError",
    "Weights",
    "__version__",
    "builtin_models",
    "load_model",
    "rpm_to_rad_s",
]
