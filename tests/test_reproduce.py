"""`ambopt reproduce`: the whole paper in one command."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from ambopt import simulate
from ambopt.cli import main
from ambopt.optimize import optimize
from ambopt.reproduce import FILES, comparison_table

README = Path(__file__).resolve().parents[1] / "README.md"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    code = main(["reproduce", "--out", str(out)])
    assert code == 0
    return out, json.loads((out / "results.json").read_text())


def test_every_file_is_written_and_every_figure_is_a_sensible_png(run):
    out, _ = run
    for name in FILES:
        assert (out / name).is_file(), name
    for name in FILES:
        if name.endswith(".png"):
            data = (out / name).read_bytes()
            assert data.startswith(PNG_MAGIC) and len(data) > 20_000, name
            width, height = struct.unpack(">II", data[16:24])  # IHDR
            assert width >= 600 and height >= 400, name


def test_results_agree_with_the_library(run, flywheel_system):
    _, res = run
    table = flywheel_system.h2_table(5000.0, (0.4, 0.4), (0.001, 0.001), max_modes=20)
    assert res["h2"]["relative_error_10_modes"] == pytest.approx(
        table.relative_error[list(table.modes).index(10)], rel=1e-12
    )
    paper = optimize(flywheel_system, 5000.0, (0.4, 0.4), (0.001, 0.001))
    opt = res["optimization"]["paper_method"]
    assert opt["iterations"] == paper.iterations
    np.testing.assert_allclose(opt["kp"] + opt["kd"], paper.gains, rtol=1e-12)
    assert opt["J"] == pytest.approx(paper.J, rel=1e-12)
    lev = simulate.levitation(
        flywheel_system, 5000.0, paper.kp, paper.kd, 0.2e-3, 0.2, 8001
    )
    got = res["responses"]["optimized"]["levitation"]["metrics"]
    for a, b in zip(got, lev.metrics()):
        assert a["settling_time_s"] == pytest.approx(b["settling_time_s"])
        assert a["overshoot_percent"] == pytest.approx(b["overshoot_percent"])
    assert res["paper"]["iterations"] == 22
    margins = flywheel_system.sensitivity_margins(5000.0, paper.kp, paper.kd)[0]
    got = res["sensitivity"]["optimized"]["axes"]
    assert [a["zone"] for a in got] == [a.zone for a in margins.axes]
    for a, b in zip(got, margins.axes):
        assert a["peak"] == pytest.approx(b.peak, rel=1e-12)


def test_readme_shows_the_table_the_command_generates(run):
    """The comparison table in the README is the command's output, not typed."""
    _, res = run
    text = README.read_text(encoding="utf-8")
    start = text.index("<!-- reproduce:table -->\n") + len("<!-- reproduce:table -->\n")
    end = text.index("<!-- /reproduce:table -->")
    assert text[start:end] == comparison_table(res), (
        "README table is stale: run `ambopt reproduce --out docs` and paste "
        "docs/report.md's table into README.md"
    )


def test_reproduce_into_an_unwritable_place_is_a_clear_error(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code = main(["reproduce", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err
    assert code == 2 and "ambopt: error" in err and "Traceback" not in err


def test_report_survives_a_response_that_has_not_settled(run):
    """Regression (review): a NaN settling time (None in results.json) crashed
    the report."""
    import copy

    from ambopt.reproduce import report

    _, res = run
    res = copy.deepcopy(res)
    res["responses"]["start"]["levitation"]["metrics"][0]["settling_time_s"] = None
    assert "not settled" in report(res)
