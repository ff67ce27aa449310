"""`mako tune --plant` and `mako eval --plant` take a module-level `done(x)` as the end of
each closed-loop episode (docs/reference/tuning.md), unlike the plant-family examples, whose
`done` is only the data-collection stop."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

from mako_rs.cli import main
from test_runner import toy_model


def plant_file(tmp_path: Path, with_done: bool) -> tuple[Path, Path]:
    """The toy plant of tests/test_runner.py, counting its steps in a file; with ``done``
    true from the first state on."""
    log = tmp_path / f"steps_{with_done}.log"
    plant = tmp_path / f"toy_plant_{with_done}.py"
    plant.write_text(textwrap.dedent(f"""
        from test_runner import SPEC, reset, step as _step

        def step(x, u, theta, rng):
            with open({str(log)!r}, "a") as f:
                f.write("s")
            return _step(x, u, theta, rng)
        """) + ("\ndef done(x):\n    return True\n" if with_done else ""))
    return plant, log


def test_mako_tune_and_eval_plant_end_each_episode_at_the_modules_done(tmp_path):
    model = str(toy_model(tmp_path))
    steps = {}
    for with_done in (False, True):
        plant, log = plant_file(tmp_path, with_done)
        assert main(["tune", model, "--plant", str(plant), "--settings", "0.9,0.4", "--episodes", "1",
                     "--steps", "10", "--no-write", "--no-progress"]) == 0
        steps[with_done] = len(log.read_text())
        out = tmp_path / f"R_{with_done}"
        assert main(["eval", "--plant", str(plant), "--mako-model", model, "--methods", "mako_frozen",
                     "--settings", "0.9,0.4", "--episodes", "1", "--steps", "10", "--out", str(out),
                     "--no-plots", "--no-progress"]) == 0
        (ep,) = json.loads((out / "episodes.json").read_text())
        assert (ep["steps"], ep["terminated"]) == ((1, True) if with_done else (10, False)), ep
    # every tuning episode (one per candidate) stopped after its first step
    assert steps[False] >= 10 * steps[True] > 0, steps
