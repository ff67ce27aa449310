"""The adaptation law and the scale of the lifted state: rescaling g by s (an exactly
equivalent model for prediction and MPC) changes the adaptation — and is the same as the
law with input weight κ = 1/s on the original model."""

import mako_rs as mk
import numpy as np
from helpers import load_script
from mako_rs import _core
from mako_rs.evaluation import initial_states

rescaled = load_script("benchmarks/scale_study.py").rescaled


def _episode(model, system, adaptation="robust", **opts):
    cfg = mk.controller_config(system, adaptation, **opts)
    job = (np.array([7.0, 3.0]), initial_states(system, 1, 2), 1, 60, 0)
    (eps,), _ = _core.run_batch(system, (model._inner, cfg), [job], seed=3, noise=False, threads=1)
    return eps[0]


def test_rescaled_lifting_equals_input_weight(tmp_path):
    base = mk.pretrained_path("grn")
    m1 = mk.KoopmanModel.load(base)
    m3 = mk.KoopmanModel.load(rescaled(str(base), 3.0, tmp_path))
    # Same model for the MPC: the frozen controller gives the same episode (float32 aside).
    f1, f3 = _episode(m1, "grn", "none"), _episode(m3, "grn", "none")
    np.testing.assert_allclose(f1["states"], f3["states"], atol=1e-3)  # float32 weights ×3
    # Adaptation on the rescaled model = the κ = 1/3 law on the original one ...
    a3 = _episode(m3, "grn")
    k = _episode(m1, "grn", input_weight=1 / 3)
    np.testing.assert_allclose(a3["states"], k["states"], atol=1e-3)
    # ... and differs from the paper's law (κ = 1) on the original.
    a1 = _episode(m1, "grn")
    assert np.max(np.abs(a1["states"] - a3["states"])) > 0.05
