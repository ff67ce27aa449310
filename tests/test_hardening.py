"""Faults that used to pass silently or crash: each is a clear MakoError now."""

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex


def test_exploding_plant_is_an_error_naming_the_step():
    p = mk.Plant("reactor_separator", [450.0, 450.0], noise=False)
    U = np.tile(mk.system_info("reactor_separator").u_high, (300, 1))
    with pytest.raises(ex.NonFiniteError, match="after step"):
        p.simulate(p.sample_initial_state(0), U)


def test_horizon_is_bounded_before_allocating():
    with pytest.raises(ex.ConfigError, match="256"):
        mk.Controller(mk.pretrained("grn"), "grn", horizon=10_000)


@pytest.mark.parametrize("seed", [-1, 2**64, 1.5, "3"])
def test_bad_seeds(seed):
    with pytest.raises(ex.InvalidParameterError, match="seed"):
        mk.Plant("grn", seed=seed)


def test_failed_step_leaves_no_stale_report():
    c = mk.Controller(mk.pretrained("grn"), "grn")
    c.step(np.ones(6))
    assert c.last_step is not None
    with pytest.raises(ex.NonFiniteError):
        c.step(np.full(6, np.nan))
    assert c.last_step is None
    c.step(np.ones(6))  # the controller is not poisoned
    assert c.last_step["status"] in ("Solved", "AlmostSolved")


def test_dataset_paths_and_foreign_files(tmp_path):
    with pytest.raises(ex.DatasetError, match=".npz"):
        mk.generate_dataset("grn", tmp_path / "d.bin", train_windows=100, val_windows=50, test_windows=50)
    with pytest.raises(ex.DatasetError, match="no such"):
        mk.load_dataset(tmp_path / "missing.npz")
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    with pytest.raises(ex.DatasetError, match="not a mako dataset"):
        mk.load_dataset(tmp_path / "foreign.npz")
    with pytest.raises(ex.DatasetError, match="readable"):
        mk.load_dataset(mk.pretrained_path("grn"))  # a model file
    (tmp_path / "trunc.npz").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ex.DatasetError):
        mk.load_dataset(tmp_path / "trunc.npz")


def test_env_rejects_unknown_reset_options():
    import gymnasium as gym

    env = gym.make("mako/GRN-v0")
    with pytest.raises(ex.ConfigError, match="paramz"):
        env.reset(options={"paramz": [5, 5]})


@pytest.mark.parametrize("system", ["grn", "reactor_separator"])
def test_noisy_episodes_identical_across_runs_and_thread_counts(system):
    from mako_rs import _core
    from mako_rs.evaluation import initial_states

    model = mk.pretrained(system)
    cfg = mk.controller_config(system, "robust")
    info = mk.system_info(system)
    jobs = [(np.asarray(p, float), initial_states(system, 2, 1), 2, 60, i) for i, p in enumerate(info.eval_grid[:4])]

    def run(jobs, threads, seed=7):
        return _core.run_batch(system, (model._inner, cfg), jobs, seed=seed, noise=True, threads=threads)[0]

    runs = [run(jobs, t) for t in (1, 2, 2)]
    for other in runs[1:]:
        for ja, jb in zip(runs[0], other):
            for a, b in zip(ja, jb):
                np.testing.assert_array_equal(a["states"], b["states"])
                np.testing.assert_array_equal(a["inputs"], b["inputs"])
    # and the noise is really on: two seeds differ
    other_seed = run(jobs[:1], 1, seed=99)
    assert not np.array_equal(other_seed[0][0]["states"], runs[0][0][0]["states"])
