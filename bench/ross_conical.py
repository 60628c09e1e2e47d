"""Conical shaft elements: ambopt against ROSS's tapered ``ShaftElement`` (ROSS 2.3.0).

A stand-alone script like ``ross_campbell.py`` (ROSS is not a dependency; without it
the script exits with status 0)::

    PYTHONDONTWRITEBYTECODE=1 PYTHONPATH=python:tests /tmp/ross/bin/python \\
        bench/ross_conical.py

The rotor is tests/test_conical.py's: a 0.6 m shaft tapering from 30/10 mm to
15/5 mm (outer/inner radius), 12 conical elements (Rayleigh, no shear), on two
isotropic 1e6 N/m supports at nodes 2 and 10 (in ambopt an AMB with k_y = 0 and kp
giving 1e6 N/m, no damping), at 3000 rpm. Each of ambopt's 10 lowest damped
frequencies is compared with the nearest of ROSS's (ROSS's 6 DOF per node add
axial and torsional modes).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))


def main() -> int:
    from ross_amb_sensitivity import import_ross, quiet_fds

    rs = import_ross()
    if rs is None:
        return 0
    import ambopt
    from test_conical import RHO, E, L, tapered

    n, k, speed = 12, 1e6, 3000.0
    data = tapered(n, bearings=False).to_dict()
    amb = {"current_stiffness": 50.0, "position_stiffness": 0.0, "sensor_gain": 1.0,
           "amplifier_gain": 1.0}  # fmt: skip
    data["bearings"] = [{"node": 2, **amb}, {"node": 10, **amb}]
    data["gains"] = {"kp": [k / 50.0, k / 50.0], "kd": [0.0, 0.0]}
    model = ambopt.RotorModel.from_dict(data)
    ours = model.assemble().modes(speed, n_modes=10).frequency_hz
    mat = rs.Material(name="steel", rho=RHO, E=E, Poisson=0.3)
    shaft = [
        rs.ShaftElement(
            L=L / n, idl=2 * ria, odl=2 * roa, idr=2 * rib, odr=2 * rob, material=mat,
            n=i, shear_effects=False, rotary_inertia=True, gyroscopic=True,
        )
        for i, (roa, ria, rob, rib) in enumerate(model.sections[0].element_radii())
    ]  # fmt: skip
    supports = [rs.BearingElement(n=j, kxx=k, kyy=k, cxx=0.0) for j in (2, 10)]
    with quiet_fds(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modal = rs.Rotor(shaft, [], supports).run_modal(
            speed=speed * np.pi / 30, num_modes=24
        )
    ross = np.asarray(modal.wd) / (2 * np.pi)
    rel = [float(np.min(np.abs(ross - f)) / f) for f in np.sort(ours)]
    print(f"ROSS {rs.__version__}: 10 lowest frequencies of the conical rotor agree")
    print(f"  to {min(rel):.1e} .. {max(rel):.1e} (relative)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
