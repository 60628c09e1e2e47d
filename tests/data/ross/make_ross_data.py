"""Make the ROSS reference data of tests/test_interop.py (run once, with ROSS).

    /tmp/ross/bin/python tests/data/ross/make_ross_data.py

needs ROSS (ross-rotordynamics, here 2.3.0); the test suite only reads what this
writes, so ambopt never depends on ROSS. For every rotor below it writes

- ``<name>.toml``: the rotor, as ``ross.Rotor.save`` writes it;
- ``<name>.json``: ROSS's eigenvalues at a few speeds (``rotor.run_modal(speed)``,
  speeds in rad/s), each classified from its ROSS eigenvector as lateral or not
  (ROSS's elements have 6 DOF per node: its axial and torsional modes, which
  ambopt does not model, are left out) and, if lateral, as forward (+1) or
  backward (-1) whirl; each also refined by Newton's method on ROSS's own
  matrices (``re_refined``, ``im_refined``, and ``last_step``, the last Newton
  step, relative), which removes the error of run_modal's eigen-solver; and, for
  a rotor with magnetic bearings, the bearing coefficients ROSS used at each speed
  (``element.K(speed)``, ``element.C(speed)``: ROSS's modal analysis evaluates a
  bearing's frequency-dependent coefficients at the rotor speed).

Run in full it takes about 3 minutes (ROSS's compressor example); give rotor
names as arguments to remake only those.

The whirl of a mode with eigenvalue lambda (Im > 0) and translations (u_x, u_y)
at the nodes: p = x + j y holds (u_x + j u_y) e^{lambda t} / 2 (forward, turning
from x to y) and conj(u_x - j u_y) e^{conj(lambda) t} / 2 (backward); the larger
sum of squares over the nodes decides (exactly one is zero in an isotropic rotor).
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import ross as rs
import scipy.linalg as la
from ross.materials import Material, steel

HERE = Path(__file__).resolve().parent
ONLY: set[str] = set()
NUM_MODES = 16  # ROSS's run_modal: 2 * NUM_MODES eigenvalues nearest to 1 rad/s


def refine(rotor: rs.Rotor, speed: float, lam: complex) -> tuple[complex, float]:
    """lambda refined by Newton's method on ROSS's own matrices, det T = 0 with
    T(s) = s^2 M + s (C + speed G) + K (coefficients at the speed, as run_modal),
    each step from the singular vectors of T's smallest singular value; returns it
    and its last step (relative). It removes the error of run_modal's eigen-solve
    (ARPACK on the state matrix, with M^-1: up to ~1e-4 relative here)."""
    M, K, C = rotor.M(speed), rotor.K(speed), rotor.C(speed) + speed * rotor.G()
    mu, step = complex(lam), 0.0
    for _ in range(4):
        T = mu * mu * M + mu * C + K
        u, _, vh = la.svd(T)
        x, y = vh[-1].conj(), u[:, -1]
        delta = (y.conj() @ T @ x) / (y.conj() @ (2 * mu * M + C) @ x)
        mu, step = mu - delta, abs(delta) / abs(mu)
    return mu, step


def classify(
    rotor: rs.Rotor, speed: float, values: np.ndarray, vectors: np.ndarray
) -> list[dict]:
    """The lateral modes (Im lambda >= 0) with their whirl, from ROSS's vectors."""
    nd = rotor.number_dof
    n_nodes = len(rotor.nodes)
    out = []
    for k, lam in enumerate(values):
        if lam.imag < 0:
            continue
        u = vectors[: rotor.ndof, k][: nd * n_nodes].reshape(n_nodes, nd)
        lateral = np.linalg.norm(u[:, [0, 1, 3, 4]])
        other = np.linalg.norm(u[:, [2, 5]])
        if lateral <= other:
            continue
        fwd = float(np.sum(np.abs(u[:, 0] + 1j * u[:, 1]) ** 2))
        bwd = float(np.sum(np.abs(u[:, 0] - 1j * u[:, 1]) ** 2))
        whirl = 0 if lam.imag == 0 else 1 if fwd > bwd else -1
        purity = abs(fwd - bwd) / (fwd + bwd)
        mu, step = refine(rotor, speed, lam)
        out.append(
            {
                "re": lam.real, "im": lam.imag, "whirl": whirl, "purity": purity,
                "re_refined": mu.real, "im_refined": mu.imag, "last_step": step,
            }
        )  # fmt: skip
    return out


def write(name: str, rotor: rs.Rotor, speeds: list[float], note: str) -> None:
    """Save the rotor and its ROSS eigenvalues at ``speeds`` [rad/s]."""
    if ONLY and name not in ONLY:
        return
    path = HERE / f"{name}.toml"
    path.unlink(missing_ok=True)
    rotor.save(path)
    data = {
        "note": note,
        "ross_version": rs.__version__,
        "run_modal": f"rotor.run_modal(speed, num_modes={NUM_MODES})",
        "speeds_rad_s": speeds,
        "modes": [],
        "bearing_coefficients": [],
    }
    for w in speeds:
        modal = rotor.run_modal(w, num_modes=NUM_MODES)
        data["modes"].append(classify(rotor, w, modal.evalues, modal.evectors))
        coeffs = {}
        for b in rotor.bearing_elements:
            if isinstance(b, rs.MagneticBearingElement):
                K, C = b.K(w), b.C(w)
                coeffs[b.tag] = {
                    "k": [K[0, 0], K[0, 1], K[1, 0], K[1, 1]],
                    "c": [C[0, 0], C[0, 1], C[1, 0], C[1, 1]],
                }
        data["bearing_coefficients"].append(coeffs)
    (HERE / f"{name}.json").write_text(
        json.dumps(data, indent=1, default=float) + "\n", encoding="utf-8"
    )
    n = [len(m) for m in data["modes"]]
    print(f"{name}: {len(rotor.shaft_elements)} shaft elements, lateral modes {n}")


def with_bearings(rotor: rs.Rotor, bearings: list) -> rs.Rotor:
    return rs.Rotor(
        rotor.shaft_elements,
        rotor.disk_elements,
        bearings,
        rotor.point_mass_elements,
    )


def iso(b: rs.BearingElement, w: float, seal: bool = False) -> rs.BearingElement:
    """Bearing b frozen at frequency w [rad/s], isotropic mean and skew part."""
    K, C = b.K(w), b.C(w)
    kind = rs.SealElement if seal else rs.BearingElement
    return kind(
        n=b.n,
        kxx=(K[0, 0] + K[1, 1]) / 2,
        kxy=(K[0, 1] - K[1, 0]) / 2,
        kyx=-(K[0, 1] - K[1, 0]) / 2,
        cxx=(C[0, 0] + C[1, 1]) / 2,
        cxy=(C[0, 1] - C[1, 0]) / 2,
        cyx=-(C[0, 1] - C[1, 0]) / 2,
        tag=b.tag,
    )


def main() -> None:
    warnings.simplefilter("ignore")

    # --- ROSS's examples -----------------------------------------------------------
    ex = rs.rotor_example()
    write(
        "rotor_example",
        ex,
        [0.0, 300.0, 800.0],
        "ross.rotor_example(): anisotropic bearings kxx = 1e6, kyy = 8e5 N/m",
    )
    ex_iso = with_bearings(
        ex,
        [rs.BearingElement(n, kxx=9e5, cxx=0, tag=f"Bearing {i}") for i, n in
         enumerate((0, 6))],
    )  # fmt: skip
    write(
        "rotor_example_iso",
        ex_iso,
        [0.0, 300.0, 800.0],
        "ross.rotor_example() with isotropic bearings k = 9e5 N/m (the mean of its "
        "kxx, kyy: what from_ross(symmetrize=True) makes of rotor_example)",
    )
    hut = [
        rs.ShaftElement(
            s.L, s.idl, s.odl, material=s.material, shear_method_calc="hutchinson"
        )
        for s in ex.shaft_elements
    ]
    write(
        "rotor_example_hutchinson",
        rs.Rotor(hut, ex.disk_elements, ex_iso.bearing_elements),
        [0.0, 800.0],
        "rotor_example_iso with ROSS's Hutchinson shear coefficient (ambopt: Cowper's)",
    )

    damped = rs.rotor_example_with_damping()
    write(
        "damped_iso",
        with_bearings(damped, [iso(b, 0.0) for b in damped.bearing_elements]),
        [0.0, 500.0, 1500.0],
        "ross.rotor_example_with_damping() (alpha, beta, Timoshenko) with its "
        "bearings made isotropic (mean)",
    )

    write(
        "rotor_amb_example",
        rs.rotor_amb_example(),
        [0.0, 300.0, 1000.0],
        "ross.rotor_amb_example(): two MagneticBearingElement, PID kp = 1000, "
        "kd = 5, n_f = 1e4 rad/s",
    )

    comp = rs.compressor_example()
    write(
        "compressor_example",
        comp,
        [942.4777960769379],
        "ross.compressor_example(): layered Timoshenko shaft, frequency-dependent "
        "tilting-pad bearings and seals",
    )
    rated = 942.4777960769379  # 9000 rpm
    frozen_shaft = [
        rs.ShaftElement(
            s.L, s.idl, s.odl, s.idr, s.odr, material=s.material, n=s.n,
            shear_effects=False, tag=s.tag,
        )
        for s in comp.shaft_elements
    ]  # fmt: skip
    write(
        "compressor_frozen",
        rs.Rotor(
            frozen_shaft,
            comp.disk_elements,
            [
                iso(b, rated, isinstance(b, rs.SealElement))
                for b in comp.bearing_elements
            ],
        ),
        [0.0, rated],
        "compressor_example without shear, bearings and seals frozen at 9000 rpm "
        "(942.48 rad/s) and made isotropic (mean, skew part kept)",
    )

    if not ONLY or "coaxrotor_example" in ONLY:
        (HERE / "coaxrotor_example.toml").unlink(missing_ok=True)
        rs.coaxrotor_example().save(HERE / "coaxrotor_example.toml")
        print("coaxrotor_example: saved (no eigenvalues: not importable)")

    # --- rotors of our own -----------------------------------------------------------
    # A hollow Timoshenko shaft on cross-coupled bearings, with a cross-coupled seal.
    shaft = [rs.ShaftElement(0.1, 0.02, 0.06, material=steel) for _ in range(10)]
    disks = [
        rs.DiskElement.from_geometry(3, steel, 0.05, 0.06, 0.30),
        rs.DiskElement.from_geometry(7, steel, 0.04, 0.06, 0.25),
    ]
    bearings = [
        rs.BearingElement(
            n, kxx=2e7, cxx=1.5e3, kxy=4e6, kyx=-4e6, cxy=150.0, cyx=-150.0,
            kzz=1e7, tag=f"Bearing {i}",
        )
        for i, n in enumerate((1, 9))
    ]  # fmt: skip
    seal = rs.SealElement(
        5, kxx=3e6, cxx=800.0, kxy=2.5e6, kyx=-2.5e6, cxy=60.0, cyx=-60.0, tag="Seal"
    )
    write(
        "cross_coupled",
        rs.Rotor(shaft, disks, [*bearings, seal]),
        [0.0, 500.0, 1500.0, 3000.0],
        "hollow Timoshenko shaft, bearings with kxy = -kyx = 4e6 N/m, cxy = -cyx, and "
        "a seal with kxy = -kyx = 2.5e6 N/m",
    )

    # Euler-Bernoulli shaft with masses at shaft nodes. ROSS's PointMass cannot sit on
    # a shaft node (ROSS gives it 3 DOF of its own beside the node's: a singular mass
    # matrix); it is a support mass, linked to the shaft by a bearing's n_link. So the
    # masses here are bearing mass coefficients (mxx = myy), which ambopt imports as
    # point masses; the tests also put ROSS PointMass tables on these nodes.
    eb = [
        rs.ShaftElement(
            0.12, 0.0, 0.04, material=steel, rotary_inertia=False, gyroscopic=False,
            shear_effects=False,
        )
        for _ in range(8)
    ]  # fmt: skip
    write(
        "point_masses",
        rs.Rotor(
            eb,
            [rs.DiskElement(4, m=8.0, Id=0.03, Ip=0.05)],
            [
                rs.BearingElement(0, kxx=5e6, cxx=300.0, mxx=1.5, tag="Bearing 0"),
                rs.BearingElement(2, kxx=0.0, cxx=0.0, mxx=3.0, tag="Mass 2"),
                rs.BearingElement(6, kxx=0.0, cxx=0.0, mxx=5.0, tag="Sleeve"),
                rs.BearingElement(8, kxx=5e6, cxx=300.0, tag="Bearing 1"),
            ],
        ),
        [0.0, 1000.0],
        "Euler-Bernoulli shaft (no rotary inertia, no gyroscopics), masses of 3 and "
        "5 kg at nodes 2 and 6 (mass-only bearings), bearing 0 with mxx = myy = 1.5 kg",
    )

    # Conical (tapered, hollow) Rayleigh elements with proportional damping.
    brass = Material(name="brass", rho=8500.0, E=1.0e11, G_s=3.7e10)
    od = np.linspace(0.09, 0.04, 7)
    idd = np.linspace(0.03, 0.0, 7)
    cone = [
        rs.ShaftElement(
            0.11, idd[i], od[i], idd[i + 1], od[i + 1],
            material=steel if i < 3 else brass, shear_effects=False, alpha=1.5,
            beta=2e-6,
        )
        for i in range(6)
    ]  # fmt: skip
    write(
        "conical",
        rs.Rotor(
            cone,
            [rs.DiskElement.from_geometry(2, steel, 0.03, 0.07, 0.26)],
            [
                rs.BearingElement(0, kxx=3e7, cxx=2e3, tag="Bearing 0"),
                rs.BearingElement(5, kxx=1e7, cxx=1e3, tag="Bearing 1"),
            ],
        ),
        [0.0, 800.0, 2000.0],
        "conical hollow Rayleigh elements (steel, then brass), alpha = 1.5 1/s, "
        "beta = 2e-6 s",
    )

    # Magnetic bearings: PD (a high derivative-filter corner), and a PID.
    amb_shaft = [rs.ShaftElement(0.08, 0.0, 0.05, material=steel) for _ in range(12)]
    amb_disks = [rs.DiskElement.from_geometry(6, steel, 0.04, 0.05, 0.24)]
    common = dict(g0=5e-4, i0=2.0, ag=3e-4, nw=150, alpha=math.pi / 8,
                  k_amp=1.0, k_sense=1e4)  # fmt: skip
    write(
        "amb",
        rs.Rotor(
            amb_shaft,
            amb_disks,
            [
                rs.MagneticBearingElement(
                    n=2, kp_pid=1.5, kd_pid=2e-3, n_f=1e7, tag="AMB A", **common
                ),
                rs.MagneticBearingElement(
                    n=10, kp_pid=1.2, kd_pid=1.5e-3, n_f=1e7, tag="AMB B", **common
                ),
                rs.BearingElement(12, kxx=2e6, cxx=200.0, tag="Bearing 0"),
            ],
        ),
        [0.0, 400.0, 1200.0],
        "two magnetic bearings (PD, derivative filter n_f = 1e7 rad/s) and a passive "
        "bearing at another node",
    )
    write(
        "amb_pid",
        rs.Rotor(
            amb_shaft,
            amb_disks,
            [
                rs.MagneticBearingElement(
                    n=2,
                    kp_pid=1.5,
                    kd_pid=2e-3,
                    ki_pid=20.0,
                    n_f=5e3,
                    tag="AMB A",
                    **common,
                ),
                rs.MagneticBearingElement(
                    n=10,
                    kp_pid=1.2,
                    kd_pid=1.5e-3,
                    ki_pid=10.0,
                    n_f=5e3,
                    tag="AMB B",
                    **common,
                ),
            ],
        ),
        [600.0, 1500.0],
        "two magnetic bearings with PID control (ki_pid = 20, 10) and a derivative "
        "filter n_f = 5e3 rad/s",
    )

    # Pedestals: bearings linked (n_link) to support nodes with a support mass and
    # a bearing to ground each: a passive bearing (cross-coupled), and a magnetic
    # bearing, each on its own pedestal.
    ped_shaft = [rs.ShaftElement(0.1, 0.0, 0.05, material=steel) for _ in range(10)]
    ped_disks = [
        rs.DiskElement.from_geometry(4, steel, 0.05, 0.05, 0.28),
        rs.DiskElement.from_geometry(7, steel, 0.05, 0.05, 0.22),
    ]
    write(
        "pedestals",
        rs.Rotor(
            ped_shaft,
            ped_disks,
            [
                rs.BearingElement(0, n_link=11, kxx=3e7, cxx=2e3, tag="Bearing 0"),
                rs.BearingElement(
                    10, n_link=12, kxx=2e7, kxy=2e6, kyx=-2e6, cxx=1e3, tag="Bearing 1"
                ),
                rs.BearingElement(11, kxx=5e7, cxx=3e3, tag="Support 0"),
                rs.BearingElement(12, kxx=4e7, cxx=1e2, tag="Support 1"),
            ],
            [
                rs.PointMass(11, m=12.0, tag="Pedestal 0"),
                rs.PointMass(12, m=9.0, tag="Pedestal 1"),
            ],
        ),
        [0.0, 300.0, 900.0],
        "bearings on support masses (n_link): a plain and a cross-coupled one",
    )
    write(
        "amb_pedestal",
        rs.Rotor(
            amb_shaft,
            amb_disks,
            [
                rs.MagneticBearingElement(
                    n=2,
                    n_link=13,
                    kp_pid=1.5,
                    kd_pid=2e-3,
                    n_f=1e7,
                    tag="AMB A",
                    **common,
                ),
                rs.MagneticBearingElement(
                    n=10, kp_pid=1.2, kd_pid=1.5e-3, n_f=1e7, tag="AMB B", **common
                ),
                rs.BearingElement(13, kxx=6e7, cxx=1e3, tag="Support A"),
            ],
            [rs.PointMass(13, m=8.0, tag="Pedestal A")],
        ),
        [0.0, 400.0, 1200.0],
        "a magnetic bearing (PD, n_f = 1e7 rad/s) on a support mass (n_link)",
    )


if __name__ == "__main__":
    ONLY.update(sys.argv[1:])  # optional: the names of the rotors to remake
    main()
