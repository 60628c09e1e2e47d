"""Results as pandas DataFrames: every frame holds the result's own numbers, in
the documented long layout, and a missing pandas is a one-line ImportError."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from ambopt import Unbalance, tables

pd = pytest.importorskip("pandas")

SPEED = 5000.0


def test_modes_and_campbell_frames(flywheel_system):
    modes = flywheel_system.modes(SPEED, n_modes=6)
    df = modes.to_pandas()
    assert list(df["label"]) == modes.labels
    np.testing.assert_array_equal(df["re_lambda [1/s]"], modes.eigenvalues.real)
    np.testing.assert_array_equal(df["frequency [Hz]"], modes.frequency_hz)
    np.testing.assert_allclose(df["damping_ratio"], modes.damping_ratio, rtol=1e-15)
    assert "<table" in modes._repr_html_()
    diagram = flywheel_system.campbell([0.0, 5000.0, 10000.0], n_modes=4)
    cf = diagram.to_pandas()
    assert len(cf) == 3 * 4
    at = cf[cf["speed [rpm]"] == 10000.0]
    assert list(at["label"]) == diagram.labels()
    np.testing.assert_array_equal(at["frequency [Hz]"], diagram.frequencies_hz[2])
    np.testing.assert_allclose(
        at["log_decrement"], diagram.log_decrements[2], rtol=1e-15
    )


def test_h2_margins_unbalance_level1_frames(flywheel_system):
    h2 = flywheel_system.h2_table(SPEED, max_modes=4)
    hf = h2.to_pandas()
    np.testing.assert_array_equal(hf["relative_error"], h2.relative_error)
    many = flywheel_system.sensitivity_margins([0.0, SPEED])
    mf = tables.margins_frame(many)
    assert len(mf) == 2 * 2 * flywheel_system.n_bearings
    assert mf["peak"].max() == pytest.approx(max(m.worst.peak for m in many))
    assert len(many[0].to_pandas()) == 2 * flywheel_system.n_bearings
    resp = flywheel_system.unbalance_response([1000.0, 2000.0], Unbalance(14, 1e-5))
    uf = resp.to_pandas()
    np.testing.assert_allclose(
        uf["amplitude [m]"].to_numpy().reshape(resp.U.shape), resp.amplitude
    )
    r = flywheel_system.level1(SPEED, [10], [0.0, 1e5])
    lf = r.to_pandas()
    first = lf[lf["label"] == "1F"]
    np.testing.assert_allclose(first["log_decrement"], r.log_decrement, rtol=1e-15)


def test_without_pandas_a_one_line_import_error(flywheel_system, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    modes = flywheel_system.modes(SPEED, n_modes=2)
    with pytest.raises(ImportError, match=r"pip install 'ambopt\[pandas\]'"):
        modes.to_pandas()
    assert modes._repr_html_() is None  # the notebook falls back to the repr
