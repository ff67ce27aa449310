"""The plants reproduce the golden trajectories to 1e-9 relative error (1e-12 absolute)."""

import json

import mako_rs as mk
import numpy as np
import pytest

FILES = [
    ("cartpole_masscart_1.4.json", "cartpole", {"masscart": 1.4}),
    ("cartpole_masscart_1.0.json", "cartpole", {"masscart": 1.0}),
    ("grn.json", "grn", {}),
    ("reactor_separator.json", "reactor_separator", {}),
]


@pytest.mark.parametrize("fname,system,opts", FILES)
def test_golden(data_dir, fname, system, opts):
    g = json.loads((data_dir / fname).read_text())
    assert g["system"] == system
    assert len(g["cases"]) >= 20
    for case in g["cases"]:
        X = mk.simulate(system, case["params"], case["x0"], case["u"], **opts)
        want = np.asarray(case["x"])
        assert X.shape == want.shape
        err = np.abs(X - want)
        ok = (err <= 1e-9 * np.abs(want)) | (err <= 1e-12)
        assert ok.all(), f"{fname}: max rel err {np.max(err / np.maximum(np.abs(want), 1e-300))}"
