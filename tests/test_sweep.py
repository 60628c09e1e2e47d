"""Gain schedules over speeds x weight sets (lockstep descents, batched core)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from ambopt.cli import main, weight_sets
from ambopt.optimize import optimize
from ambopt.sweep import columns, sweep
from ambopt.weights import Weights

SPEEDS = [0.0, 8000.0, 20000.0]
SETS = [Weights.paper(), Weights.paper().scaled(t=10.0)]


def stop_after(n):
    """A progress callback that interrupts the sweep once n points are finished."""

    def progress(finished, total):
        if finished >= n:
            raise KeyboardInterrupt

    return progress


@pytest.fixture(scope="module")
def schedule(flywheel_system):
    return sweep(flywheel_system, SPEEDS, SETS, threads=2)


def test_every_point_equals_a_single_optimization(flywheel_system, schedule):
    assert len(schedule.rows) == len(SPEEDS) * len(SETS)
    for row in schedule.rows:
        single = optimize(
            flywheel_system, row["speed_rpm"], weights=SETS[row["weight_set"]]
        )
        assert row["iterations"] == single.iterations
        assert row["converged"] == single.converged
        np.testing.assert_allclose(
            [row["kp1"], row["kp2"], row["kd1"], row["kd2"]], single.gains, rtol=1e-8
        )
        assert row["J"] == pytest.approx(single.J, rel=1e-10)
    assert list(schedule.rows[0]) == list(columns(2))


def test_the_table_does_not_depend_on_the_thread_count(flywheel_system, schedule):
    one = sweep(flywheel_system, SPEEDS, SETS, threads=1)
    assert one.rows == schedule.rows  # bit for bit


def test_an_interrupted_sweep_resumes_to_the_same_table(
    flywheel_system, schedule, tmp_path
):
    ckpt = tmp_path / "sweep.jsonl"

    with pytest.raises(KeyboardInterrupt):
        sweep(flywheel_system, SPEEDS, SETS, checkpoint=ckpt, progress=stop_after(2))
    saved = [json.loads(x) for x in ckpt.read_text().splitlines()]
    # every point finished by the interrupt survived it (those of its round too)
    assert 2 <= len(saved) < len(schedule.rows)
    seen = []
    resumed = sweep(
        flywheel_system, SPEEDS, SETS, checkpoint=ckpt, resume=True,
        progress=lambda f, t: seen.append(f),
    )  # fmt: skip
    assert seen[0] == len(saved)  # resumed from the checkpoint, not recomputed
    assert resumed.rows == schedule.rows
    assert len(ckpt.read_text().splitlines()) == len(schedule.rows)


def test_a_torn_last_checkpoint_line_is_dropped_and_recomputed(
    flywheel_system, schedule, tmp_path
):
    ckpt = tmp_path / "sweep.jsonl"
    with pytest.raises(KeyboardInterrupt):
        sweep(flywheel_system, SPEEDS, SETS, checkpoint=ckpt, progress=stop_after(2))
    lines = ckpt.read_text().splitlines()
    torn = lines[-1][: len(lines[-1]) // 2]  # killed while writing the last row
    ckpt.write_text("\n".join([*lines[:-1], torn]))
    seen = []
    with pytest.warns(RuntimeWarning, match=r"sweep\.jsonl: its last line is incomp"):
        resumed = sweep(
            flywheel_system, SPEEDS, SETS, checkpoint=ckpt, resume=True,
            progress=lambda f, t: seen.append(f),
        )  # fmt: skip
    assert seen[0] == len(lines) - 1  # the torn point is computed again
    assert resumed.rows == schedule.rows
    rows = [json.loads(x) for x in ckpt.read_text().splitlines()]  # all readable
    assert len(rows) == len(schedule.rows)


def test_a_corrupt_checkpoint_line_elsewhere_is_an_error(flywheel_system, tmp_path):
    ckpt = tmp_path / "sweep.jsonl"
    with pytest.raises(KeyboardInterrupt):
        sweep(flywheel_system, SPEEDS, SETS, checkpoint=ckpt, progress=stop_after(2))
    lines = ckpt.read_text().splitlines()
    ckpt.write_text("\n".join(["{not json", *lines]) + "\n")
    with pytest.raises(ValueError, match=r"sweep\.jsonl, line 1 cannot be read"):
        sweep(flywheel_system, SPEEDS, SETS, checkpoint=ckpt, resume=True)
    ckpt.write_text('{"speed_rpm": 0.0}\n')
    with pytest.raises(ValueError, match=r"line 1 cannot be read \(missing 'weight_s"):
        sweep(flywheel_system, SPEEDS, SETS, checkpoint=ckpt, resume=True)


def test_cli_resume_warns_in_one_line(capsys, tmp_path):
    ckpt = tmp_path / "c.jsonl"
    ckpt.write_text('{"weight_set": 0, "speed_rpm": 0.0, "J": 1')  # torn only line
    code = main(["sweep", "flywheel", "--speeds", "0:0:1", "--checkpoint", str(ckpt),
                 "--resume", "--max-iter", "2", "--json"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 0
    assert err.startswith("ambopt: warning: checkpoint ") and "incomplete" in err
    assert err.count("\n") == 1


def test_outputs(schedule, tmp_path):
    schedule.save(tmp_path / "s.json")
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["rows"] == schedule.rows and len(data["weights"]) == 2
    schedule.save(tmp_path / "s.csv")
    lines = (tmp_path / "s.csv").read_text().splitlines()
    assert lines[0] == ",".join(columns(2)) and len(lines) == 1 + len(schedule.rows)
    with pytest.raises(ValueError, match=r"\.csv, \.json or \.parquet"):
        schedule.save(tmp_path / "s.txt")
    schedule.plot(tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 20_000


def test_weight_grid_from_the_command_line():
    sets = weight_sets(Weights.paper(), ["T:0.1,1", "S1:1,2,4"])
    assert len(sets) == 6
    np.testing.assert_allclose(sets[-1].S1, 4 * Weights.paper().S1)
    np.testing.assert_allclose(sets[-1].T, Weights.paper().T)
    with pytest.raises(ValueError, match="--scale"):
        weight_sets(Weights.paper(), ["Q:1"])
    with pytest.raises(ValueError, match="finite and > 0"):
        weight_sets(Weights.paper(), ["T:0"])


def test_cli_sweep(capsys, tmp_path):
    out = tmp_path / "s.csv"
    code = main(
        ["sweep", "flywheel", "--speeds", "0:10000:2", "--scale", "T:1,10",
         "--json", "--out", str(out), "--threads", "1"]
    )  # fmt: skip
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["rows"]) == 4 and out.is_file()
    code = main(
        ["sweep", "flywheel", "--speeds", "0:10000:2", "--method", "lbfgsb",
         "--warm-start", "--json"]
    )  # fmt: skip
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert (
        code == 0 and len(rows) == 2 and rows[1]["iterations"] < rows[0]["iterations"]
    )
    code = main(["sweep", "flywheel", "--speeds", "0:1000:2", "--resume"])
    assert code == 2 and "--checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"speeds_rpm": []}, "speeds_rpm"),
        ({"speeds_rpm": [0.0, float("nan")]}, "speeds_rpm"),
        ({"speeds_rpm": [0.0, 6000.0, 6000.0]}, r"not repeat a speed.*\[6000.0\]"),
        ({"threads": -1}, "threads"),
        ({"threads": 1.5}, "threads"),
        ({"weights": ["paper"]}, "weights"),
        ({"max_iter": 0}, "max_iter"),
        ({"alpha": 0.7}, r"unknown option 'alpha'.*alpha_p"),
        ({"n_modes": 0}, r"n_modes must be an integer in \[1, 88\]"),
        ({"kp": [0.2, 0.4]}, None),  # unstable start: a row that says so
    ],
)
def test_bad_input(flywheel_system, kwargs, match):
    args = {"speeds_rpm": [5000.0], **kwargs}
    if match is None:
        rows = sweep(flywheel_system, **args).rows
        assert not rows[0]["converged"] and "unstable" in rows[0]["reason"]
        return
    with pytest.raises(ValueError, match=match):
        sweep(flywheel_system, **args)


def test_a_dask_cluster_gives_the_local_table(flywheel_system, schedule):
    """A LocalCluster of 2 worker processes, started here: chunks of points are
    Dask tasks; the table equals the local one, bit for bit."""
    distributed = pytest.importorskip("dask.distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = sweep(flywheel_system, SPEEDS, SETS, client=client, chunk_size=2)
    assert remote.rows == schedule.rows


def test_armijo_sweep_equals_single_armijo_optimizations(flywheel_system):
    schedule = sweep(flywheel_system, [0.0, 20000.0], method="armijo")
    for row in schedule.rows:
        single = optimize(flywheel_system, row["speed_rpm"], method="armijo")
        assert row["iterations"] == single.iterations and row["converged"]
        assert row["J"] == pytest.approx(single.J, rel=1e-12)
        np.testing.assert_allclose(
            [row["kp1"], row["kp2"], row["kd1"], row["kd2"]], single.gains, rtol=1e-5
        )
    with pytest.raises(ValueError, match="method must be one of paper, armijo"):
        sweep(flywheel_system, [0.0], method="newton")


def test_lbfgsb_sweep_equals_single_lbfgsb_optimizations(flywheel_system, tmp_path):
    """L-BFGS-B keeps scipy's control flow: each point is optimize() on a thread,
    its evaluations batched with the others' (ambopt.lockstep)."""
    speeds, sets = [0.0, 20000.0], [Weights.paper(), Weights.paper().scaled(t=10.0)]
    schedule = sweep(flywheel_system, speeds, sets, method="lbfgsb", threads=2)
    for row in schedule.rows:
        single = optimize(
            flywheel_system, row["speed_rpm"], method="lbfgsb",
            weights=sets[row["weight_set"]],
        )  # fmt: skip
        assert row["iterations"] == single.iterations and row["converged"]
        assert row["reason"] == single.reason
        assert row["J"] == pytest.approx(single.J, rel=1e-12)
        np.testing.assert_allclose(
            [row["kp1"], row["kp2"], row["kd1"], row["kd2"]], single.gains, rtol=1e-6
        )
    one = sweep(flywheel_system, speeds, sets, method="lbfgsb", threads=1)
    assert one.rows == schedule.rows  # bit for bit
    ckpt = tmp_path / "lbfgsb.jsonl"

    threads_before = threading.active_count()
    with pytest.raises(KeyboardInterrupt):
        sweep(
            flywheel_system, speeds, sets, method="lbfgsb", checkpoint=ckpt,
            progress=stop_after(1),
        )  # fmt: skip
    assert threading.active_count() == threads_before  # every scipy thread ended
    assert len(ckpt.read_text().splitlines()) == 1
    resumed = sweep(
        flywheel_system, speeds, sets, method="lbfgsb", checkpoint=ckpt, resume=True
    )
    assert resumed.rows == schedule.rows


def test_lbfgsb_sweep_reports_an_unstable_start(flywheel_system):
    rows = sweep(flywheel_system, [5000.0], kp=[0.2, 0.4], method="lbfgsb").rows
    assert not rows[0]["converged"] and "start gains are unstable" in rows[0]["reason"]


def test_weight_sets_from_files(tmp_path):
    csv_file = tmp_path / "w.csv"
    csv_file.write_text(
        "S1_1,S1_2,S2_1,S2_2,T_1,T_2\n2e3,1e4,10,50,2e-5,1e-4\n2e3,1e4,10,50,2e-4,1e-3\n"
    )
    sets = Weights.load_sets(csv_file)
    assert len(sets) == 2
    np.testing.assert_allclose(sets[0].T, Weights.paper().T)
    np.testing.assert_allclose(sets[1].T, 10 * Weights.paper().T)
    toml_file = tmp_path / "w.toml"
    toml_file.write_text(
        "[[sets]]\nS1 = [2e3, 1e4]\nS2 = [10, 50]\nT = [2e-5, 1e-4]\n"
        "[[sets]]\nS1 = [1, 1]\nS2 = [1, 1]\nT = [1, 1]\n"
    )
    assert len(Weights.load_sets(toml_file)) == 2
    (tmp_path / "bad.csv").write_text("S1_1,S2_1\n1,1\n")
    with pytest.raises(ValueError, match="T_1"):
        Weights.load_sets(tmp_path / "bad.csv")
    (tmp_path / "bad2.csv").write_text("S1_1,S1_2,S2_1,S2_2,T_1,T_2\n1,x,1,1,1,1\n")
    with pytest.raises(ValueError, match="S1_2 must be a number"):
        Weights.load_sets(tmp_path / "bad2.csv")


def gains_of(row):
    return [row["kp1"], row["kp2"], row["kd1"], row["kd2"]]


@pytest.mark.parametrize("method", ["paper", "lbfgsb"])
def test_a_warm_started_point_is_an_optimization_from_its_neighbour(
    flywheel_system, method
):
    speeds = [0.0, 6000.0, 12000.0]
    warm = sweep(flywheel_system, speeds, SETS, method=method, warm_start=True)
    for row in warm.rows:
        k = speeds.index(row["speed_rpm"])
        if k == 0:
            start = [0.4, 0.4, 0.001, 0.001]  # the model's gains
        else:
            start = gains_of(warm.table(row["weight_set"])[k - 1])
        single = optimize(
            flywheel_system, row["speed_rpm"], start[:2], start[2:], method=method,
            weights=SETS[row["weight_set"]],
        )  # fmt: skip
        assert row["iterations"] == single.iterations and row["converged"]
        assert row["J"] == pytest.approx(single.J, rel=1e-10)
        np.testing.assert_allclose(gains_of(row), single.gains, rtol=1e-6)
    # from the neighbour's optimum fewer iterations are needed
    cold = sweep(flywheel_system, speeds, SETS, method=method).rows
    assert sum(r["iterations"] for r in warm.rows) < sum(r["iterations"] for r in cold)


def test_an_interrupted_warm_sweep_resumes_to_the_same_table(flywheel_system, tmp_path):
    speeds = [0.0, 6000.0, 12000.0]
    whole = sweep(flywheel_system, speeds, SETS, warm_start=True)
    ckpt = tmp_path / "warm.jsonl"

    with pytest.raises(KeyboardInterrupt):
        sweep(
            flywheel_system, speeds, SETS, warm_start=True, checkpoint=ckpt,
            progress=stop_after(3),
        )  # fmt: skip
    assert 3 <= len(ckpt.read_text().splitlines()) < len(whole.rows)
    resumed = sweep(
        flywheel_system, speeds, SETS, warm_start=True, checkpoint=ckpt, resume=True
    )
    assert resumed.rows == whole.rows  # bit for bit


def test_warm_start_arguments(flywheel_system):
    with pytest.raises(ValueError, match="warm_start must be True or False"):
        sweep(flywheel_system, [0.0], warm_start="yes")
    with pytest.raises(ValueError, match="cannot be combined with client"):
        sweep(flywheel_system, [0.0], warm_start=True, client=object())


@pytest.mark.parametrize("method", ["paper", "lbfgsb"])
def test_a_numerical_failure_at_one_point_is_a_row_and_the_sweep_goes_on(
    flywheel_system, monkeypatch, method
):
    """A NumericalError at one point (forced here: every evaluation at that speed
    raises) ends that point with the reason; the others finish."""
    from ambopt.errors import NumericalError
    from ambopt.objective import PerformanceIndex

    bad = 8000.0
    real_from_batch = PerformanceIndex._from_batch

    def from_batch(self, g, row, gs):
        if self.speed_rpm == bad:
            raise NumericalError("forced failure")
        return real_from_batch(self, g, row, gs)

    monkeypatch.setattr(PerformanceIndex, "_from_batch", from_batch)
    rows = sweep(flywheel_system, SPEEDS, method=method).rows
    failed = [r for r in rows if r["speed_rpm"] == bad]
    assert len(failed) == 1 and not failed[0]["converged"]
    assert "NumericalError: forced failure" in failed[0]["reason"]
    assert all(r["converged"] for r in rows if r["speed_rpm"] != bad)
