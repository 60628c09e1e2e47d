"""The ambopt console script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ambopt.cli import main, parse_speed_range

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(capsys, *args):
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_modes_json(capsys, flywheel_system):
    code, out, _ = run(
        capsys,
        "modes",
        "flywheel",
        "--speed",
        "5000",
        "--kp",
        "0.4",
        "0.4",
        "--kd",
        "0.001",
        "0.001",
        "--json",
    )
    assert code == 0
    data = json.loads(out)
    modes = data["modes"]
    assert [m["label"] for m in modes[:4]] == ["1B", "1F", "2B", "2F"]
    assert set(modes[0]) == {
        "label",
        "whirl",
        "real",
        "imag",
        "frequency_hz",
        "damping_ratio",
    }
    assert {m["whirl"] for m in modes} == {"B", "F"}
    lib = flywheel_system.modes(5000.0, (0.4, 0.4), (0.001, 0.001))
    np.testing.assert_allclose([m["imag"] for m in modes], lib.eigenvalues.imag)
    assert len(modes) == 88


def test_modes_table_text(capsys):
    code, out, _ = run(capsys, "modes", "flywheel", "--speed", "0", "--modes", "6")
    assert code == 0
    assert "3F" in out and "388.7" in out


def test_campbell_png_and_json(capsys, tmp_path):
    png = tmp_path / "campbell.png"
    code, out, _ = run(
        capsys,
        "campbell",
        "flywheel",
        "--speeds",
        "0:20000:21",
        "--modes",
        "10",
        "--plot",
        str(png),
        "--json",
    )
    assert code == 0
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 20_000
    data = json.loads(out)
    assert len(data["speeds_rpm"]) == 21
    labels = [m["label"] for m in data["modes"]]
    assert labels[:4] == ["1B", "1F", "2B", "2F"] and len(labels) == 10
    forward = {m["label"]: m["frequency_hz"] for m in data["modes"]}
    assert forward["3F"][-1] > forward["3F"][0] > forward["3B"][-1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["modes", "nomodel"], "unknown built-in model 'nomodel'"),
        (["modes", "flywheel", "--kp", "0.4"], "kp must have 2 entries"),
        (["campbell", "flywheel", "--speeds", "0:100"], "START:STOP:COUNT"),
        (["campbell", "flywheel", "--speeds", "0:100:0"], "COUNT must be in"),
        (["campbell", "flywheel", "--speeds", "0:1e400:3"], "must be finite"),
        (["campbell", "flywheel", "--speeds", "0:10:3", "--modes", "500"], "n_modes"),
        (["campbell", "flywheel", "--speeds", "0:10:3", "--plot", "x.pdf"], ".png"),
    ],
)
def test_cli_errors_are_one_line_messages(capsys, args, message):
    code, _, err = run(capsys, *args)
    assert code == 2
    assert message in err and "Traceback" not in err


def test_speed_range():
    np.testing.assert_allclose(parse_speed_range("-100:100:3"), [-100, 0, 100])
    assert parse_speed_range("5000:5000:1").tolist() == [5000.0]


def test_console_script_is_installed():
    res = subprocess.run(
        [sys.executable, "-m", "ambopt.cli", "modes", "flywheel", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(res.stdout)["kp"] == [0.4, 0.4]


def ambopt_script():
    return str(Path(sys.executable).parent / "ambopt")


def test_installed_entry_point_and_negative_speed_range(tmp_path):
    res = subprocess.run(
        [ambopt_script(), "campbell", "flywheel", "--speeds", "-20000:0:11", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(res.stdout)["speeds_rpm"][0] == -20000.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            [
                "campbell",
                "flywheel",
                "--speeds",
                "0:100:2",
                "--plot",
                "/nonexistent/x.png",
            ],
            "cannot write",
        ),
        (["modes", "{model}"], "must be finite"),
    ],
)
def test_errors_in_a_real_process_have_no_traceback(tmp_path, args, message):
    bad = tmp_path / "big.json"
    data = json.loads(
        subprocess.run(
            [
                sys.executable,
                "-c",
                "import ambopt, json; print(json.dumps("
                "ambopt.load_model('flywheel').to_dict()))",
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    bad.write_text(json.dumps(data).replace('"length": 0.6', '"length": 1' + "0" * 400))
    args = [a.replace("{model}", str(bad)) for a in args]
    res = subprocess.run([ambopt_script(), *args], capture_output=True, text=True)
    assert res.returncode == 2
    assert message in res.stderr
    assert "Traceback" not in res.stderr


def test_reduce_json_and_plot(capsys, tmp_path):
    png = tmp_path / "fig3.png"
    code, out, _ = run(
        capsys, "reduce", "flywheel", "--speed", "5000", "--json", "--plot", str(png)
    )
    assert code == 0
    data = json.loads(out)
    h2 = data["h2"]
    assert h2["full"] > 0
    assert [row["modes"] for row in h2["table"]] == list(range(2, 21, 2))
    assert set(h2["table"][0]) == {"modes", "reduced", "error", "relative_error"}
    assert data["retained"]["labels"][-1] == "5F"
    assert png.read_bytes()[:8] == PNG_MAGIC


def test_sensitivity_json(capsys, flywheel_system):
    code, out, _ = run(capsys, "sensitivity", "flywheel", "--speed", "5000", "--json")
    assert code == 0
    sens = json.loads(out)["sensitivities"]
    assert [s["label"] for s in sens[:3]] == ["1B", "1F", "2B"]
    assert set(sens[0]["dlambda"]) == {"kp1", "kp2", "kd1", "kd2"}
    lib = flywheel_system.sensitivities(5000.0)
    assert sens[0]["dlambda"]["kd2"] == pytest.approx(
        [lib.dlambda[0, 3].real, lib.dlambda[0, 3].imag]
    )


def test_an_unreachable_scheduler_is_named_within_the_timeout(capsys):
    pytest.importorskip("dask.distributed")
    import time

    t0 = time.perf_counter()
    code = main(["sweep", "flywheel", "--speeds", "0:0:1", "--scheduler",
                 "tcp://127.0.0.1:1", "--scheduler-timeout", "1"])  # fmt: skip
    waited = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2
    assert "tcp://127.0.0.1:1: the Dask scheduler cannot be reached within 1 s" in err
    assert err.count("\n") == 1
    assert waited < 20  # the default wait was 30 s, and 1 s was asked
    assert main(["sweep", "flywheel", "--speeds", "0:0:1", "--scheduler",
                 "tcp://127.0.0.1:1", "--scheduler-timeout", "0"]) == 2  # fmt: skip
    assert "--scheduler-timeout must be > 0" in capsys.readouterr().err


def test_version_is_the_package_version(capsys):
    """``ambopt --version`` prints the version that pyproject.toml declares."""
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    declared = tomllib.loads(pyproject.read_text())["project"]["version"]
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"ambopt {declared}"
