"""The plant family's tools over training seeds (examples/plant_family: seeds.py's reading of
issue 16's bar, relabel.py's copy of a model under another plant's spec)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from helpers import load_script
from model_factory import write_model


@pytest.fixture()
def family():
    for name in ("seeds", "compare", "table", "common", "relabel"):
        sys.modules.pop(name, None)  # the family's own modules, not another folder's
    return load_script("examples/plant_family/seeds.py"), load_script("examples/plant_family/relabel.py")


def _eval(folder: Path, plant: str, protocol: str, ratios: list[float], robust_collapsed: list[int]) -> None:
    settings = [{"params": [float(i), 1.0], "ratio": r,
                 "methods": {"mako_robust": {"collapsed": c}, "mako_frozen": {"collapsed": 0}}}
                for i, (r, c) in enumerate(zip(ratios, robust_collapsed))]
    rec = {"plant": plant, "protocol": protocol, "settings": settings,
           "resolved_controller": {"mako_robust": {"alpha": 1.9, "input_weight": 0.3, "terminal": "soft"}}}
    (folder / plant).mkdir(parents=True, exist_ok=True)
    (folder / plant / f"eval_after_{protocol}.json").write_text(json.dumps(rec))


def test_seeds_table_flags_the_seed_that_misses_the_bar(tmp_path, family, capsys):
    seeds, _ = family
    good, bad = tmp_path / "seed0", tmp_path / "seed1"
    for proto in ("rest", "near"):
        _eval(good, "thermal", proto, [0.5, 0.9, 1.0], [0, 0, 0])
    _eval(bad, "thermal", "rest", [0.5, 1.2, 1.0], [0, 0, 0])
    _eval(bad, "thermal", "near", [0.1, 0.2, 0.3], [0, 2, 0])
    assert seeds.main([str(good), str(bad), "--plants", "thermal"]) == 0
    out = capsys.readouterr().out
    rows = {line.split("|")[2].strip(): line for line in out.splitlines() if line.startswith("| thermal | ")}
    assert "| none |" in rows[str(good)] and "near (1.0, 1.0)" in rows[str(bad)]
    summary = [line for line in out.splitlines() if line.startswith("| thermal | 2 |")]
    # largest ratio 1.2; one seed above 1.05; one seed with an extra collapse
    assert summary and summary[0].split("|")[3].strip() == "1.2"
    assert [c.strip() for c in summary[0].split("|")[5:7]] == ["1", "1"]


def test_relabel_keeps_the_tensors_and_changes_the_spec(tmp_path, family):
    _, relabel = family
    spec = mk.SystemSpec("toy", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[0.0], q=[1.0], r=0.01)
    meta = {"task_params": json.dumps([[1.0, 1.0]]), "spec": spec.to_json(), "system": "toy"}
    src = write_model(tmp_path / "toy.safetensors", "toy", [(np.eye(1), np.zeros(1))], np.full((1, 1, 1), 0.9),
                      np.ones((1, 1, 1)), np.ones((1, 1, 1)), np.zeros(1), np.ones(1), np.zeros(1), np.ones(1),
                      metadata=meta)
    dst = tmp_path / "toy_pos.safetensors"
    relabel.relabel(str(src), str(dst), "toy_pos", [2.0])
    a, b = mk.KoopmanModel.load(src), mk.KoopmanModel.load(dst)
    assert b.system == "toy_pos" and b.spec.name == "toy_pos" and tuple(b.spec.q) == (2.0,)
    assert tuple(a.spec.q) == (1.0,)
    for x, y in zip(a.task_operators(), b.task_operators()):
        np.testing.assert_array_equal(x, y)


def test_table_reads_any_adaptive_method_and_the_files_from_before_methods(family):
    for name in ("table", "common"):
        sys.modules.pop(name, None)
    table = load_script("examples/plant_family/table.py")
    row = {"cost_median": 2.0, "collapsed": 0, "regulated_episodes": 5, "episodes": 5}
    new = {"plant": "thermal", "protocol": "rest", "param_names": ["a"], "settings": [
        {"params": [1.0], "where": "inside", "ratio": 0.5, "ratios": {"mako_robust": 0.5, "mako_rls": 2.0},
         "methods": {"mako_robust": {**row, "cost_median": 1.0}, "mako_rls": {**row, "cost_median": 4.0},
                     "mako_frozen": row}}]}
    old = {**new, "settings": [{k: v for k, v in new["settings"][0].items() if k != "ratios"}]}
    assert "| thermal | rest | 0.5 | 0.5 | 0/0 |" in table.table([new])  # MAKO-Robust unless told
    assert "| thermal | rest | 2 | 2 | 0/0 |" in table.table([new], "mako_rls")
    assert "| thermal | rest | 0.5 | 0.5 | 0/0 |" in table.table([old])  # a file written before --methods
    with pytest.raises(SystemExit, match="no mako in this run"):
        table.table([new], "mako")
