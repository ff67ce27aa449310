"""The closed-loop check that would have caught the GRN regression (issue: control quality):
on the shipped models with the default controller, MAKO-Robust beats MAKO-frozen on the
*median* episode (not only the mean) on the GRN and the reactor, and regulates there.
CI-sized: a few settings away from the nominal one where the mean model fails, 3 episodes
each, full episodes. (Near the low feed temperatures of the reactor the mean model is as
good as the adapted one; there the comparison says nothing.)"""

import numpy as np
import pytest
from mako_rs.evaluation import REGULATION_THRESHOLD, EvalConfig, evaluate, final_cost

SETTINGS = {"grn": ((3.0, 3.0), (7.0, 7.0), (3.0, 7.0)),
            "reactor_separator": ((300.0, 400.0), (400.0, 200.0), (400.0, 300.0))}


@pytest.mark.slow
@pytest.mark.parametrize("system", sorted(SETTINGS))
def test_robust_beats_frozen_on_the_median_episode(system):
    cfg = EvalConfig(system=system, methods=("mako_robust", "mako_frozen"), settings=SETTINGS[system],
                     episodes=3, seed=5)
    ev = evaluate(cfg, progress=False)
    med = {m: np.median([e["total_cost"] for eps in ev["results"][m] for e in eps]) for m in cfg.methods}
    assert med["mako_robust"] < med["mako_frozen"] / 2, med
    tails = [final_cost(e) for eps in ev["results"]["mako_robust"] for e in eps]
    assert np.median(tails) < REGULATION_THRESHOLD[system], tails
