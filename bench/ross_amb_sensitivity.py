"""ISO 14839-3 sensitivity peaks of the flywheel: ambopt against ROSS's time-domain
estimate ``Rotor.run_amb_sensitivity`` (ROSS 2.3.0), with timings.

A stand-alone script, not a test or a pytest benchmark (the name matches neither
``test_*.py`` nor ``bench_*.py``), and ROSS is not a dependency of ambopt: ross is
imported inside ``main`` only, and the script exits cleanly (status 0) when it is
missing. Run it with a Python where both are importable, e.g. ROSS's venv with the
source tree on the path (nothing is built or written under the repository)::

    PYTHONDONTWRITEBYTECODE=1 PYTHONPATH=python /tmp/venv_ross/bin/python \
        bench/ross_amb_sensitivity.py            # ~8 min on one core
    ... bench/ross_amb_sensitivity.py --quick    # smoke run, ~1 min

What it does
------------
1. Builds the same rotor in ROSS from ambopt's model (``flywheel`` by default):
   one ``ShaftElement`` per ambopt beam element (Rayleigh: rotary inertia and
   gyroscopic, no shear), ``DiskElement`` for the disks and for the rigid rings
   (their m, I_p, I_d from ``Ring.inertia``), and a ``MagneticBearingElement`` per
   AMB whose electromagnet data reproduce k_i and k_y exactly. ROSS computes
   k_i = i0 cos(alpha) mu0 nw^2 ag / g0^2 and ks = -i0^2 cos(alpha) mu0 nw^2 ag / g0^3
   (mu0 = 4 pi 1e-7), so ks / k_i = -i0 / g0: with alpha = 0 and g0 = 0.5 mm,
   i0 = -k_y g0 / k_i and ag = k_i g0^2 / (i0 mu0 nw^2) at nw = 200.
   Controller: ROSS's frequency-domain coefficients are k_eq = ks + k_i k_amp
   k_sense Re C, c_eq = k_i k_amp k_sense Im C / w, but its time-domain force
   (``compute_pid_amb``) is k_i C(z) e + ks e WITHOUT k_amp and k_sense. The only
   setting that gives ambopt's control force u = k_i k_s k_c (kp y + kd y') in both
   domains is k_amp = k_sense = 1, kp_pid = k_s k_c kp, kd_pid = k_s k_c kd (4000 and
   10 here), ki_pid = 0, n_f = 1e9 rad/s (derivative filter out of the way), and
   sensors_axis_rotation = 0 (sensor axes = ROSS x, y = ambopt y, z; the bearing is
   isotropic, so the angle matters only for where the chirp is injected).
2. Checks the equivalence: the lowest lateral modes (ROSS ``run_modal`` against
   ambopt ``modes``) at every speed, and ambopt's S against an independent
   frequency-domain S built from ROSS's own M, K, C, G.
3. Structural damping. ROSS's time integration feeds the AMB force back from the
   displacement of the previous Newmark step (a one-step delay); with the
   undamped FE shaft (flywheel: eta = 0) and the non-dissipative average-
   acceleration Newmark, that delay destabilizes the high bending modes at every
   dt (spectral radius of the exact discrete-time loop 1.0016 at dt = 1e-4 s, the
   mode near 2.97 kHz, e-fold every 0.06 s: a 10 s record diverges and Newmark's
   Newton loop gives up). Both models therefore get the same small stiffness-
   proportional structural damping, C = eta K_shaft (ambopt ``structural_damping``,
   ROSS ``ShaftElement(beta=eta)``), eta = 1e-6 s by default: zeta = 0.9 % at
   3 kHz, and it moves ambopt's peaks by < 1e-6 relative (printed).
4. Runs ``run_amb_sensitivity`` (chirp f_min..f_max over t_max, Newmark step dt)
   per speed, timed, and compares its peaks per bearing and axis with ambopt's,
   and with the exact steady-state response of ROSS's discrete-time loop
   (``RossDiscrete``) on the same FFT bins, which isolates the chirp/FFT error.
   The decomposition printed per speed (fine grid, S_ii of (I + L)^-1, all loops
   closed):
     A   ambopt's loop: plant with k_y, C = kappa (kp + kd s) (= ambopt);
     A'  the same in ROSS's discrete time: one-step delay of the force (phase lag
         w dt: +3.3 to 3.5 % on the peaks at dt = 1e-4 s, first order in dt);
     B   ROSS's time-domain loop as coded: plant WITHOUT k_y and the bearing
         force k_i C(z) e + ks e with ks < 0, i.e. a controller kappa (kp + kd s)
         + |k_y| acting on the disturbed sensor signal e = x + d;
     B'  B in ROSS's discrete time (what ``run_amb_sensitivity`` converges to).
   In ROSS 2.3.0 ks enters the time-domain force with the restoring sign (F = ks e,
   ks < 0), the opposite of its frequency-domain use (k_eq = ks + ..., a
   destabilizing negative stiffness, as in ambopt and the physics), and it acts on
   the disturbed signal instead of the true displacement. Unless ``--no-fixed``,
   the script also runs a "sign-fixed" ROSS rotor: the AMBs' ``ks`` set to 0 on the
   instances (the time-domain force is then k_i C(z) e only) and k_y added as a
   plain ``BearingElement`` at the bearing nodes (it acts on the true
   displacement): ambopt's loop in ROSS's discrete time (A').
5. Times ambopt's ``sensitivity_margins`` (threads=1, many speeds, best of 5)
   per speed against ROSS's call per speed (4 axes, one Newmark run each); BLAS is
   pinned to one thread on both sides.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import math
import os
import sys
import time
import warnings

import numpy as np

RPM = math.pi / 30.0  # rad/s per rpm
MU0_ROSS = 4.0 * math.pi * 1e-7  # the vacuum permeability ROSS uses
G0 = 5e-4  # air gap [m], free: only i0/g0 and nw^2 ag matter
NW = 200.0  # windings, free
N_F = 1e9  # derivative-filter corner [rad/s]


# --- the ROSS model ----------------------------------------------------------------


def amb_parameters(current_stiffness: float, position_stiffness: float) -> dict:
    """g0, i0, ag, nw, alpha with ROSS's k_i = current_stiffness and
    ks = position_stiffness (< 0)."""
    i0 = -position_stiffness * G0 / current_stiffness
    ag = current_stiffness * G0**2 / (i0 * MU0_ROSS * NW**2)
    return {"g0": G0, "i0": i0, "ag": ag, "nw": NW, "alpha": 0.0}


def build_ross(rs, model, kp, kd, fixed: bool = False):
    """ROSS rotor equivalent to the ambopt ``model`` at gains kp, kd (per bearing).

    With ``fixed``, the time-domain sign of the AMBs' ks is worked around (ks = 0 on
    the instances, k_y as a plain bearing): for ``run_amb_sensitivity`` only (its
    ``run_modal`` would count k_y twice)."""
    from ross.bearing_seal_element import MagneticBearingElement

    if model.shear:
        raise SystemExit("this comparison maps Rayleigh beams only (shear = false)")
    shaft = []
    for k, sec in enumerate(model.sections):
        mat = rs.Material(
            name=f"section{k}", rho=sec.density, E=sec.youngs_modulus, Poisson=0.3
        )
        for _ in range(sec.elements):
            shaft.append(
                rs.ShaftElement(
                    L=sec.length / sec.elements,
                    idl=2.0 * sec.inner_radius,
                    odl=2.0 * sec.outer_radius,
                    material=mat,
                    n=len(shaft),
                    shear_effects=False,
                    rotary_inertia=model.rotary_inertia,
                    gyroscopic=model.rotary_inertia,
                    beta=model.structural_damping,  # C = eta K, as ambopt's Cc
                )
            )
    disks = [
        rs.DiskElement(n=d.node, m=d.mass, Id=d.diametral_inertia, Ip=d.polar_inertia)
        for d in model.disks
    ]
    for r in model.rings:
        m, ip, idiam = r.inertia()
        disks.append(rs.DiskElement(n=r.node, m=m, Id=idiam, Ip=ip))
    bearings = []
    for j, b in enumerate(model.bearings):
        gain = b.sensor_gain * b.amplifier_gain  # k_s k_c [A/m]
        amb = MagneticBearingElement(
            n=b.node,
            **amb_parameters(b.current_stiffness, b.position_stiffness),
            k_amp=1.0,
            k_sense=1.0,
            kp_pid=gain * kp[j],
            kd_pid=gain * kd[j],
            ki_pid=0.0,
            n_f=N_F,
            sensors_axis_rotation=0.0,
            tag=f"AMB {j + 1}",
        )
        if fixed:
            amb.ks = 0.0
            k = b.position_stiffness
            bearings.append(
                rs.BearingElement(
                    n=b.node, kxx=k, kyy=k, cxx=0.0, tag=f"k_y of AMB {j + 1}"
                )
            )
        bearings.append(amb)
    return rs.Rotor(shaft, disks, bearings), shaft, disks


def check_element_force(rs, b) -> dict:
    """ROSS's time-domain force of one AMB axis for a static measured displacement,
    against its own frequency-domain stiffness (proportional action only)."""
    from ross.bearing_seal_element import MagneticBearingElement

    e = MagneticBearingElement(
        n=0,
        **amb_parameters(b.current_stiffness, b.position_stiffness),
        k_amp=b.amplifier_gain,
        k_sense=b.sensor_gain,
        kp_pid=0.4,
        kd_pid=0.0,
        sensors_axis_rotation=0.0,
    )
    e.build_controller(1e-4)
    e.control_signal = [[], []]
    x = 1e-6
    force = e.compute_pid_amb(current_offset=0.0, setpoint=0.0, disp=x, dof_index=0)
    return {
        "k_eq_frequency_domain": float(e.kxx[0]),  # ks + k_i k_amp k_sense kp
        "k_eq_time_domain": -force / x,  # -F/x: -ks + k_i kp (no k_amp, k_sense)
        "physical": b.position_stiffness + b.kappa * 0.4,  # k_y + kappa kp
    }


# --- frequency-domain loops on ROSS's matrices -------------------------------------


class RossLoops:
    """S_ii of (I + H C)^-1 at the AMB axes [x_1, y_1, x_2, y_2] of the rotor
    without bearings, H = E^T (K - w^2 M + j w (C + Omega G))^-1 E."""

    def __init__(self, rs, shaft, disks, model):
        free = rs.Rotor(shaft, disks, [])
        self.free = free
        nd = free.number_dof
        self.dofs = [nd * b.node + a for b in model.bearings for a in (0, 1)]
        self.bearings = model.bearings

    def S(self, speed_rad, f_hz, kp, kd, with_ky=True, ks_on_signal=False, delay=0.0):
        f = self.free
        M, K, C, G = f.M(), f.K(speed_rad).copy(), f.C(speed_rad), f.G()
        E = np.zeros((f.ndof, len(self.dofs)))
        E[self.dofs, range(len(self.dofs))] = 1.0
        kappa = np.repeat([b.kappa for b in self.bearings], 2)
        ky = np.repeat([b.position_stiffness for b in self.bearings], 2)
        kp2, kd2 = np.repeat(kp, 2), np.repeat(kd, 2)
        if with_ky:
            K[self.dofs, self.dofs] += ky
        out = np.empty((len(f_hz), len(self.dofs)), complex)
        for i, fi in enumerate(np.asarray(f_hz, float)):
            w = 2.0 * math.pi * fi
            H = E.T @ np.linalg.solve(K - w * w * M + 1j * w * (C + speed_rad * G), E)
            c = kappa * (kp2 + 1j * w * kd2)
            if ks_on_signal:  # ROSS's time domain: + ks e with ks = k_y < 0
                c = c - ky
            c = c * np.exp(-1j * w * delay)
            out[i] = np.diag(np.linalg.inv(np.eye(len(self.dofs)) + H * c[None, :]))
        return out


class RossDiscrete:
    """ROSS's time-domain AMB loop, exactly, as a linear discrete-time system.

    Per Newmark step n (gamma 1/2, beta 1/4, linear, so its Newton loop converges in
    one iteration) ROSS computes the AMB force from the displacement of the PREVIOUS
    step, e_n = x_{n-1} + d_n (d the chirp on the disturbed axis), with the Tustin
    discretization of the controller: F_n = k_i (C_c xc_n - D_c e_n) + ks e_n,
    xc_{n+1} = A_c xc_n - B_c e_n. The state q_n = [x_n, v_n, a_n, xc_{n+1}] of the
    lateral DOFs then obeys q_n = T q_{n-1} + B d_n, e_n = C q_{n-1} + d_n, so the
    record's steady-state sensitivity is S(z) = 1 + C (z I - T)^-1 B at
    z = exp(j w dt): what ``run_amb_sensitivity`` estimates, up to its chirp/FFT
    method. The spectral radius of T says whether the simulation is stable."""

    def __init__(self, rs, rotor, speed_rad, dt):
        from ross.bearing_seal_element import MagneticBearingElement

        ambs = [
            b for b in rotor.bearing_elements if isinstance(b, MagneticBearingElement)
        ]
        plain = [b for b in rotor.bearing_elements if b not in ambs]
        r0 = rs.Rotor(rotor.shaft_elements, rotor.disk_elements, plain)
        nd = r0.number_dof
        lat = np.array([nd * i + k for i in range(len(r0.nodes)) for k in (0, 1, 3, 4)])
        ix = np.ix_(lat, lat)
        M, K = r0.M()[ix], r0.K(speed_rad)[ix]
        C = (r0.C(speed_rad) + speed_rad * r0.G())[ix]
        n = len(lat)
        where = {d: i for i, d in enumerate(lat)}
        axes = [where[nd * b.n + a] for b in ambs for a in (0, 1)]
        na = len(axes)
        ctrl = []
        for b in ambs:
            b.build_controller(dt)
            ctrl.append([np.asarray(x, float) for x in (b.A_c, b.B_c, b.C_c, b.D_c)])
        nc = ctrl[0][0].shape[0]
        ki = np.repeat([b.ki for b in ambs], 2)
        ks = np.repeat([b.ks for b in ambs], 2)
        dc = np.repeat([c[3].item() for c in ctrl], 2)
        E = np.zeros((n, na))
        E[axes, range(na)] = 1.0
        g, be = 0.5, 0.25
        Si = np.linalg.inv(M + g * dt * C + be * dt * dt * K)
        X, V, A = slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n)
        XC = slice(3 * n, 3 * n + na * nc)
        N = 3 * n + na * nc
        # force per unit measured signal e (on each axis) and per controller state
        f_e = -ki * dc + ks
        Fc = np.zeros((na, na * nc))
        Ac = np.zeros((na * nc, na * nc))
        Bc = np.zeros((na * nc, na))
        for j in range(na):
            a_c, b_c, c_c, _ = ctrl[j // 2]
            Fc[j, j * nc : (j + 1) * nc] = ki[j] * c_c.ravel()
            Ac[j * nc : (j + 1) * nc, j * nc : (j + 1) * nc] = a_c
            Bc[j * nc : (j + 1) * nc, j] = b_c.ravel()

        def kinematics(rows_a):  # v_n, x_n rows from the a_n rows
            rv = np.zeros_like(rows_a)
            rx = np.zeros_like(rows_a)
            rv += g * dt * rows_a
            rx += be * dt * dt * rows_a
            return rv, rx

        T = np.zeros((N, N))
        Ta = np.zeros((n, N))
        Ta[:, X] = Si @ (E @ (f_e[:, None] * E.T) - K)
        Ta[:, V] = Si @ (-C - dt * K)
        Ta[:, A] = Si @ (-(1 - g) * dt * C - (0.5 - be) * dt * dt * K)
        Ta[:, XC] = Si @ E @ Fc
        rv, rx = kinematics(Ta)
        T[A] = Ta
        T[V] = rv
        T[V, V] += np.eye(n)
        T[V, A] += (1 - g) * dt * np.eye(n)
        T[X] = rx
        T[X, X] += np.eye(n)
        T[X, V] += dt * np.eye(n)
        T[X, A] += (0.5 - be) * dt * dt * np.eye(n)
        T[XC, XC] = Ac
        T[XC, X] = -Bc @ E.T
        # disturbance on axis j: columns of B; output rows of C
        Ba = Si @ E * f_e[None, :]  # n x na
        bv, bx = kinematics(Ba)
        B = np.zeros((N, na))
        B[A], B[V], B[X] = Ba, bv, bx
        B[XC] = -Bc
        Cq = np.zeros((na, N))
        Cq[:, X] = E.T
        lam, W = np.linalg.eig(T)
        self.lam, self.dt = lam, dt
        self.CW = Cq @ W
        self.WB = np.linalg.solve(W, B)

    def spectral_radius(self):
        """max |eigenvalue of T| and the frequency [Hz] of that eigenvalue."""
        i = int(np.argmax(np.abs(self.lam)))
        return float(abs(self.lam[i])), float(
            abs(np.angle(self.lam[i])) / (2 * math.pi * self.dt)
        )

    def S(self, f_hz):
        """S_jj(exp(j w dt)) per axis [x_1, y_1, x_2, y_2], shape (n_f, 4)."""
        z = np.exp(2j * math.pi * np.asarray(f_hz, float) * self.dt)
        r = 1.0 / (z[:, None] - self.lam[None, :])
        return 1.0 + np.einsum("jk,fk,kj->fj", self.CW, r, self.WB)


def band_peak(f, a, lo=-np.inf, hi=np.inf):
    """Largest |S| over the bins in [lo, hi] and its frequency."""
    sel = (f >= lo) & (f <= hi)
    i = int(np.argmax(a[sel]))
    return float(a[sel][i]), float(f[sel][i])


@contextlib.contextmanager
def quiet_fds():
    """Silence file descriptors 1 and 2 (ROSS's import pulls in ccp/CoolProp, whose
    C library prints a REFPROP notice)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def import_ross():
    """The ross module, imported quietly; None (with a message) if it is missing."""
    try:
        with quiet_fds(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import ross as rs
    except ImportError:
        print("ross is not installed: nothing to compare, skipped")
        return None
    return rs


# --- main --------------------------------------------------------------------------


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="flywheel")
    p.add_argument("--speeds-rpm", type=float, nargs="+", default=[0.0, 5000.0])
    p.add_argument("--t-max", type=float, default=10.0, help="chirp length [s]")
    p.add_argument("--dt", type=float, default=1e-4, help="Newmark step [s]")
    p.add_argument("--f-min", type=float, default=1.0, help="chirp start [Hz]")
    p.add_argument("--f-max", type=float, default=200.0, help="chirp end [Hz]")
    p.add_argument(
        "--eta",
        type=float,
        default=1e-6,
        help="structural damping C = eta K_shaft [s] added to BOTH models "
        "(default 1e-6; 0 makes ROSS's simulation diverge)",
    )
    p.add_argument("--no-fixed", action="store_true", help="skip the sign-fixed run")
    p.add_argument("--quick", action="store_true", help="t_max 2 s (smoke run)")
    p.add_argument("--json", help="write the numbers to this file")
    args = p.parse_args(argv)
    if args.quick:
        args.t_max = 2.0

    rs = import_ross()
    if rs is None:
        return 0

    import ambopt
    from ambopt.margins import axis_responses, sensitivity_margins
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    base = ambopt.load_model(args.model)
    model = dataclasses.replace(
        base, structural_damping=base.structural_damping + args.eta
    )
    system = model.assemble()
    nb = system.n_bearings
    g = system.gains()
    kp, kd = g[:nb], g[nb:]
    band = (args.f_min, args.f_max)
    out: dict = {"ross_version": rs.__version__, "args": vars(args), "speeds": []}
    print(
        f"ROSS {rs.__version__}, ambopt model {model.name!r}, kp {kp}, kd {kd}, "
        f"structural damping eta {model.structural_damping:g} s"
    )

    if args.eta:
        undamped = sensitivity_margins(
            base.assemble(), args.speeds_rpm, kp, kd, band_hz=band, threads=1
        )
        damped = sensitivity_margins(
            system, args.speeds_rpm, kp, kd, band_hz=band, threads=1
        )
        dp = max(
            abs(b.peak / a.peak - 1.0)
            for ma, mb in zip(undamped, damped)
            for a, b in zip(ma.axes, mb.axes)
        )
        df = max(
            abs(b.frequency_hz / a.frequency_hz - 1.0)
            for ma, mb in zip(undamped, damped)
            for a, b in zip(ma.axes, mb.axes)
        )
        print(
            f"ambopt's peaks with eta {args.eta:g} s vs eta 0: max rel change "
            f"{dp:.1e} (peak), {df:.1e} (frequency)"
        )
        out["eta_effect"] = {"peak": dp, "frequency": df}
    rotor, shaft, disks = build_ross(rs, model, kp, kd)
    loops = RossLoops(rs, shaft, disks, model)
    b0 = model.bearings[0]
    gain = b0.sensor_gain * b0.amplifier_gain
    print(
        f"ROSS AMB: {amb_parameters(b0.current_stiffness, b0.position_stiffness)}, "
        f"k_amp 1, k_sense 1, kp_pid {gain * kp[0]:g}, kd_pid {gain * kd[0]:g}, "
        f"n_f {N_F:g} rad/s, sensors_axis_rotation 0"
    )
    amb = next(x for x in rotor.bearing_elements if x.tag == "AMB 1")
    print(f"  -> ROSS k_i {amb.ki:.12g} N/A, ks {amb.ks:.12g} N/m")
    el = check_element_force(rs, b0)
    out["element_check"] = el
    print(
        "  one axis with k_amp 2, k_sense 5000, kp_pid 0.4, static 1 um: "
        f"frequency-domain k_eq {el['k_eq_frequency_domain']:.6g} N/m, time-domain "
        f"-F/x {el['k_eq_time_domain']:.6g} N/m, physical k_y + kappa kp "
        f"{el['physical']:.6g} N/m"
    )

    # 1. equivalence: modes, and S from ROSS's own matrices
    f_check = np.geomspace(1.0, 2000.0, 400)
    for rpm in args.speeds_rpm:
        modes = system.modes(rpm, kp, kd)
        lam = modes.eigenvalues[:10]
        lam = np.where(lam.imag < 0, lam.conj(), lam)  # its real-coordinate pair
        with contextlib.redirect_stdout(io.StringIO()):
            ev = rotor.run_modal(rpm * RPM, num_modes=40, sparse=False).evalues
        ev = ev[ev.imag > 0]
        rows, worst = [], 0.0
        for label, x in zip(modes.labels[:10], lam):
            y = ev[np.argmin(np.abs(ev - x))]
            worst = max(worst, abs(y - x) / abs(x))
            rows.append((label, x, y))
        print(
            f"\nmodes at {rpm:g} rpm, ambopt | ROSS run_modal dense (max rel diff "
            f"of the eigenvalues {worst:.1e}; ROSS evaluates the AMB at frequency = "
            f"speed, where its derivative filter adds k_i kd_pid w^2 / n_f = "
            f"{b0.current_stiffness * gain * kd[0] * (rpm * RPM) ** 2 / N_F:.2g} N/m "
            f"to k_eq)"
        )
        for label, x, y in rows:
            print(
                f"  {label:>3} {abs(x.imag) / 2 / math.pi:9.3f} Hz zeta "
                f"{-x.real / abs(x):.4f} | {y.imag / 2 / math.pi:9.3f} Hz zeta "
                f"{-y.real / abs(y):.4f}"
            )
        assert worst < 1e-5, f"modes differ at {rpm} rpm: {worst:.2e}"
        sa = loops.S(rpm * RPM, f_check, kp, kd)
        sb = axis_responses(system, rpm, kp, kd, frequency_hz=f_check).S
        err = np.max(np.abs(sa - np.repeat(sb, 2, axis=1)) / np.abs(sa))
        print(
            f"  S_ii from ROSS's M, K, C, G (both axes of both AMBs) vs ambopt "
            f"axis_responses, 1..2000 Hz: max rel diff {err:.1e}"
        )
        assert err < 1e-6

    # 2. stability of ROSS's discrete-time loop at this dt, with and without eta
    variants = [("as is", rotor)]
    if not args.no_fixed:
        variants.append(("sign-fixed", build_ross(rs, model, kp, kd, True)[0]))
    print(
        f"\nspectral radius of ROSS's discrete-time loop (Newmark + Tustin, "
        f"dt {args.dt:g} s), largest |z| and its frequency:"
    )
    out["spectral_radius"] = {}
    for eta in sorted({0.0, model.structural_damping}):
        m_eta = dataclasses.replace(model, structural_damping=eta)
        for name, fixed in (("as is", False), ("sign-fixed", True)):
            r = build_ross(rs, m_eta, kp, kd, fixed)[0]
            for rpm in args.speeds_rpm:
                rho, fz = RossDiscrete(rs, r, rpm * RPM, args.dt).spectral_radius()
                out["spectral_radius"][f"eta={eta:g} {name} {rpm:g} rpm"] = [rho, fz]
                grow = (
                    f", grows e-fold in {args.dt / math.log(rho):.3g} s"
                    if rho > 1
                    else ""
                )
                print(
                    f"  eta {eta:g} s, {name:>10}, {rpm:6g} rpm: {rho:.6f} at "
                    f"{fz:7.1f} Hz{grow}"
                )

    # 3. ROSS's time-domain estimate per speed, against ambopt and the models
    with contextlib.redirect_stdout(io.StringIO()):  # numba compilation
        t0 = time.perf_counter()
        rotor.run_amb_sensitivity(0.0, t_max=20 * args.dt, dt=args.dt, verbose=0)
        jit = time.perf_counter() - t0
    steps = len(np.arange(0, args.t_max, args.dt))
    print(
        f"\nROSS run_amb_sensitivity: chirp {args.f_min:g}..{args.f_max:g} Hz over "
        f"{args.t_max:g} s, dt {args.dt:g} s ({steps} steps per axis, 4 axes, "
        f"FFT bins {1 / args.t_max:g} Hz apart); warm-up (numba) {jit:.1f} s"
    )
    ross_times = []
    for rpm in args.speeds_rpm:
        sp = rpm * RPM
        m0 = sensitivity_margins(system, [rpm], kp, kd, band_hz=band, threads=1)[0]
        rec: dict = {"speed_rpm": rpm, "ambopt": [a.to_dict() for a in m0.axes]}
        print(f"\n=== {rpm:g} rpm === peak |S| @ frequency [Hz]")
        print(
            "ambopt (Brent-refined):  "
            + ", ".join(
                f"b{a.bearing}{a.axis} {a.peak:.4f} @ {a.frequency_hz:.2f}"
                for a in m0.axes
            )
        )
        fine = np.arange(args.f_min, args.f_max, 0.01)
        dec = {
            "B  (ROSS's time-domain loop, continuous)": loops.S(
                sp, fine, kp, kd, with_ky=False, ks_on_signal=True
            ),
            "A' (ambopt's loop + ROSS's dt, discrete)": None,
            "B' (ROSS's time-domain loop + dt, discrete)": None,
        }
        for name, rot in variants:
            with contextlib.redirect_stdout(io.StringIO()):
                t0 = time.perf_counter()
                try:
                    res = rot.run_amb_sensitivity(
                        sp,
                        t_max=args.t_max,
                        dt=args.dt,
                        disturbance_min_frequency=args.f_min,
                        disturbance_max_frequency=args.f_max,
                        verbose=0,
                    )
                except Warning as w:  # Newmark's Newton loop on a diverging run
                    res = w
                elapsed = time.perf_counter() - t0
            if isinstance(res, Warning):
                print(f"ROSS {name}: failed after {elapsed:.1f} s: {res}")
                rec[name] = {"seconds": elapsed, "error": str(res)}
                continue
            if name == "as is":
                ross_times.append(elapsed)
            disc = RossDiscrete(rs, rot, sp, args.dt)
            key = "A'" if name == "sign-fixed" else "B'"
            dec[next(k for k in dec if k.startswith(key))] = disc.S(fine)
            f = np.asarray(res.sensitivities_frequencies)
            fb = f[(f >= args.f_min) & (f <= args.f_max)]
            model_bins = disc.S(fb)
            ambopt_bins = axis_responses(system, rpm, kp, kd, frequency_hz=fb).S
            print(
                f"ROSS {name} ({elapsed:.1f} s): chirp estimate, max over the bins "
                f"in the band | ROSS max_abs_sensitivities (all bins) | {key} on "
                f"the same bins | ambopt on the same bins | chirp vs {key}: max "
                f"(median) of ||S| - |S_model|| over the band"
            )
            vrec: dict = {"seconds": elapsed, "axes": []}
            for j in range(nb):
                tag = f"AMB {j + 1}"
                for k, axis in enumerate(("x", "y")):
                    a = np.asarray(res.sensitivities_abs[tag][axis])
                    pk, pf = band_peak(f, a, args.f_min, args.f_max)
                    mk, mf = band_peak(fb, np.abs(model_bins[:, 2 * j + k]))
                    ak, af = band_peak(fb, np.abs(ambopt_bins[:, j]))
                    full = float(res.max_abs_sensitivities[tag][axis])
                    ffull = float(f[int(np.argmax(a))])
                    sel = (f >= args.f_min) & (f <= args.f_max)
                    dev = np.abs(a[sel] - np.abs(model_bins[:, 2 * j + k]))
                    print(
                        f"  b{j + 1}{axis}: {pk:.4f} @ {pf:6.2f} | {full:.4g} @ "
                        f"{ffull:7.1f} | {mk:.4f} @ {mf:6.2f} | {ak:.4f} @ "
                        f"{af:6.2f} | {dev.max():.1e} @ {fb[np.argmax(dev)]:.1f} "
                        f"({np.median(dev):.1e})"
                    )
                    vrec["axes"].append(
                        {
                            "bearing": j + 1,
                            "axis": axis,
                            "peak": pk,
                            "frequency_hz": pf,
                            "max_abs_all_bins": full,
                            "max_abs_all_bins_hz": ffull,
                            f"model_{key}": [mk, mf],
                            "ambopt_on_bins": [ak, af],
                            "rel_error_vs_model": pk / mk - 1.0,
                            "max_rel_deviation_in_band": float(dev.max()),
                            "median_rel_deviation_in_band": float(np.median(dev)),
                        }
                    )
            rec[name] = vrec
        print("decomposition, fine grid (0.01 Hz), peak per bearing (x = y):")
        for label, S in dec.items():
            if S is not None:
                pks = [band_peak(fine, np.abs(S[:, 2 * j])) for j in range(nb)]
                print(
                    f"  {label}: "
                    + ", ".join(
                        f"b{j + 1} {v:.4f} @ {fz:.2f}" for j, (v, fz) in enumerate(pks)
                    )
                )
                rec[label[:2].strip()] = pks
        out["speeds"].append(rec)

    # 4. timing
    speeds = np.linspace(0.0, 20000.0, 201)
    per = {}
    for label, bnd in (("chirp band", band), ("default band 1 Hz..10 kHz", None)):
        kw = {"band_hz": bnd} if bnd else {}
        sensitivity_margins(system, speeds[:5], kp, kd, threads=1, **kw)
        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            sensitivity_margins(system, speeds, kp, kd, threads=1, **kw)
            best = min(best, time.perf_counter() - t0)
        per[label] = best / len(speeds)
    print(
        f"\ntime per speed, ambopt sensitivity_margins (threads=1, best of 5 over "
        f"{len(speeds)} speeds, 2 bearings x 2 axes): "
        + ", ".join(f"{k} {v * 1e3:.3f} ms" for k, v in per.items())
    )
    out["timing"] = {"ambopt_s_per_speed": per, "ross_s_per_speed": ross_times}
    if ross_times:
        ross_per = float(np.mean(ross_times))
        ratio = ross_per / per["chirp band"]
        print(
            f"ROSS run_amb_sensitivity as is: {ross_per:.1f} s per speed (mean of "
            + ", ".join(f"{x:.1f}" for x in ross_times)
            + f" s; {ross_per / (4 * steps) * 1e6:.0f} us per Newmark step; numba "
            f"warm-up {jit:.1f} s once); ratio ROSS / ambopt {ratio:.3g}"
        )
        out["timing"].update(ratio=ratio, ross_jit_s=jit)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
