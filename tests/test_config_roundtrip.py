"""Configurations round-trip: ControllerConfig → to_dict → ControllerConfig, and a recorded
evaluation's config.json → EvalConfig → the same episodes (also through `mako eval --config`)."""

import json

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.cli import main as cli_main
from mako_rs.evaluation import EvalConfig, config_from_dict, evaluate, load_config_file
from mako_rs.report import write_results


@pytest.mark.parametrize("system", mk.SYSTEMS)
@pytest.mark.parametrize("adaptation", ["none", "nominal", "robust"])
def test_controller_config_round_trip(system, adaptation):
    opts = {"noise_set": "box", "eps_w": 1e-3, "terminal": "soft", "terminal_components": "weighted",
            "penalize_first_move": False, "solver": "clarabel", "as_max_iter": 7,
            "infeasibility_shortcut": False, "horizon": 12, "carry_over": False}
    d = mk.controller_config(system, adaptation, **opts).to_dict()
    again = dict(d)
    cfg2 = mk.controller_config(again.pop("system"), again.pop("adaptation"), **again)
    assert cfg2.to_dict() == d
    for k, v in opts.items():
        assert d[k] == v, k
    json.dumps(d)  # plain data


def test_recorded_eval_config_reproduces_the_run(tmp_path):
    cfg = EvalConfig(system="grn", methods=("mako_robust", "desko"), settings=((3.0, 7.0),), episodes=2,
                     steps=40, seed=3, controller={"eps_v": 1e-3})
    ev = evaluate(cfg, progress=False)
    write_results(ev, tmp_path / "a", plots=False)
    cfg2 = config_from_dict(load_config_file(tmp_path / "a" / "config.json"))
    ev2 = evaluate(cfg2, progress=False)
    for m in cfg.methods:
        for a, b in zip(ev["results"][m][0], ev2["results"][m][0]):
            np.testing.assert_array_equal(a["states"], b["states"])
    # The same through the command line.
    assert cli_main(["eval", "grn", "--config", str(tmp_path / "a" / "config.json"), "--out",
                     str(tmp_path / "b"), "--no-plots", "--no-progress"]) == 0
    rows_a = (tmp_path / "a" / "episodes.csv").read_text().splitlines()
    rows_b = (tmp_path / "b" / "episodes.csv").read_text().splitlines()
    strip = lambda rows: [",".join(r.split(",")[:-2]) for r in rows]
    assert strip(rows_a) == strip(rows_b)
