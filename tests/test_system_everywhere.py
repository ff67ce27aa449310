"""A System goes wherever a shipped system's name or a (spec, step, reset) triple does
(issue 29): ``tune_adaptation`` and ``collect_dataset`` take one, with the same numbers as
the older call forms, which keep working."""

from __future__ import annotations

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import tuning
from mako_rs.exceptions import ConfigError
from test_tuning import SPEC, _reset, _scalar_model, _step

TOY = mk.System(SPEC, _step, _reset)
CANDS = [{"alpha": a, "input_weight": 1.0, "terminal": "soft"} for a in (1.999, 1.0)]
TUNE = {"candidates": CANDS, "law": "robust", "episodes": 1, "steps": 40, "write": False, "progress": False}


def _same_record(a, b):
    strip = lambda r: {k: v for k, v in r.items() if k != "seconds"}
    assert strip(a) == strip(b)


def test_tune_adaptation_takes_a_system(tmp_path):
    model = _scalar_model(tmp_path)
    old = tuning.tune_adaptation(model, SPEC, _step, _reset, **TUNE)
    new = tuning.tune_adaptation(model, TOY, **TUNE)
    _same_record(old, new)
    # several start protocols: the System's step with a list of resets
    other = lambda theta, rng: rng.uniform(0.3, 0.5, size=1)
    _same_record(tuning.tune_adaptation(model, SPEC, _step, [_reset, other], **TUNE),
                 tuning.tune_adaptation(model, TOY, reset=[_reset, other], **TUNE))
    # the System's threshold judges collapses as regulation_threshold= did
    _same_record(tuning.tune_adaptation(model, SPEC, _step, _reset, regulation_threshold=0.01, **TUNE),
                 tuning.tune_adaptation(model, TOY.with_threshold(0.01), **TUNE))
    with pytest.raises(ConfigError, match="belong to the System"):
        tuning.tune_adaptation(model, TOY, _step, **TUNE)
    with pytest.raises(ConfigError, match="no reset"):
        tuning.tune_adaptation(model, mk.System(SPEC, _step), **TUNE)


def test_tune_adaptation_takes_a_shipped_system_as_its_name():
    model = mk.pretrained("cartpole")
    kw = {"candidates": [{"alpha": 1.9}], "law": "robust", "settings": [[0.15, 0.75]], "episodes": 1, "steps": 30, "write": False,
          "progress": False}
    _same_record(tuning.tune_adaptation(model, "cartpole", **kw), tuning.tune_adaptation(model, mk.system("cartpole"), **kw))


def test_collect_dataset_takes_a_system(tmp_path):
    kw = {"train_windows": 40, "val_windows": 8, "test_windows": 8, "progress": False}
    tp = [[0.9, 0.4], [0.75, 0.8]]
    old = mk.collect_dataset(SPEC, _step, _reset, tp, tmp_path / "old.npz", **kw)
    new = mk.collect_dataset(TOY, tp, tmp_path / "new.npz", **kw)
    by_keyword = mk.collect_dataset(TOY, task_params=tp, out=tmp_path / "kw.npz", **kw)
    for d in (new, by_keyword):
        for k in ("x", "u", "task_params", "train_task"):
            np.testing.assert_array_equal(old[k], d[k])
    assert (tmp_path / "new.npz").exists() and (tmp_path / "kw.npz").exists()
    # the System's done ends episodes as done= did
    done = lambda x: abs(x[0]) > 1.5
    ended = mk.collect_dataset(TOY.replace(done=done), tp, **kw)["x"]
    np.testing.assert_array_equal(mk.collect_dataset(SPEC, _step, _reset, tp, done=done, **kw)["x"], ended)
    assert len(ended) < len(old["x"])
    with pytest.raises(ConfigError, match="belong to the System"):
        mk.collect_dataset(TOY, _step, _reset, tp)
    with pytest.raises(ConfigError, match="twice"):
        mk.collect_dataset(TOY, tp, task_params=tp)
    with pytest.raises(ConfigError, match="task_params"):
        mk.collect_dataset(TOY)
    with pytest.raises(ConfigError, match="give step"):
        mk.collect_dataset(SPEC, _step)


def test_collect_dataset_takes_a_shipped_systems_name():
    d = mk.collect_dataset("grn", [[5.0, 5.0]], train_windows=4, val_windows=0, test_windows=0, episode_len=20,
                           progress=False)
    assert d["x"].shape[1] == 6 and d["task_params"].tolist() == [[5.0, 5.0]]
