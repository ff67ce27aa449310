"""One evaluation, prepared (:class:`_Plan`): its system, models, controller configurations
and runs (one run = one method × model × setting, its episodes in order through the Rust
runner), and the evaluation record it gives."""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import fields
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._control import controller_config
from mako_rs._diagnose import warn_outside_data
from mako_rs._loop import PlantCallbacks, quadratic_cost
from mako_rs._model import KoopmanModel, pretrained_path
from mako_rs._plant import System
from mako_rs.evaluation.config import EvalConfig, _episode_len, validate, warn_out_of_range
from mako_rs.evaluation.methods import METHODS, _baseline, _policy_factory
from mako_rs.exceptions import ConfigError, ShapeError


def initial_states(system: str, episodes: int, seed: int) -> np.ndarray:
    """The seeded initial states every method and setting starts from, (E, n)."""
    return np.stack([_core.sample_initial_state(system, _core.derive_seed(seed, "initial_state", e))
                     for e in range(episodes)])



def _models_for(cfg: EvalConfig, system: System, kind: str,
                loaded: list[KoopmanModel] | None = None) -> list[KoopmanModel]:
    given = cfg.models.get(kind)
    if not given:
        if system.shipped is None:
            raise ConfigError(f"{system.name} is not a shipped system: give its {kind} model (models={{'{kind}': path}})")
        given = pretrained_path(system.shipped, kind)
    paths = [given] if isinstance(given, (str, os.PathLike)) else list(given)
    if not paths:
        raise ConfigError(f"no {kind} model given")
    out = []
    for i, path in enumerate(paths):
        model = KoopmanModel.load(path) if loaded is None else loaded[i]
        if model.system != system.name:
            raise ConfigError(f"{path} is a {model.system} model, not {system.name}")
        if model.kind != kind:
            raise ConfigError(f"{path} is a {model.kind} model, given as {kind}")
        if (model.n, model.m) != (system.n, system.m):
            raise ShapeError(f"{path} has n={model.n}, m={model.m} but {system.name} has "
                             f"state_dim={system.n}, input_dim={system.m}")
        out.append(model)
    return out



class _Plan:
    """One evaluation, prepared: the system, models, controller configs, runs."""

    def __init__(self, cfg: EvalConfig, loaded: dict[str, list[KoopmanModel]] | None = None,
                 policies: dict[str, Any] | None = None, x0s: Any = None) -> None:
        validate(cfg, policies)
        self.cfg = cfg
        self.system = sys_ = cfg.resolved_system()
        self.steps = cfg.steps if cfg.steps is not None else (_episode_len(sys_.shipped) if sys_.shipped else None)
        if self.steps is None:
            raise ConfigError(f"{sys_.name}: give the episode length: steps=N (EvalConfig, run_episodes), --steps N (mako eval)")
        self.settings = cfg.resolved_settings(sys_)
        given = {**cfg.policies, **(policies or {})}
        # the built-in baselines' factories are built on first use (a run of one that goes
        # to a worker process is built there); the user's are loaded now
        self.baselines = [m for m in cfg.methods if m not in METHODS and m not in given]
        self.policies = {m: _policy_factory(given[m], m) for m in cfg.methods if m in given}
        if x0s is not None:
            X0 = np.asarray(x0s, dtype=float)
            if X0.ndim != 2 or X0.shape[1] != sys_.n or X0.shape[0] != cfg.episodes:
                raise ShapeError(f"x0s: expected ({cfg.episodes}, {sys_.n}), got shape {X0.shape}")
            self.x0: np.ndarray | None = X0
        elif sys_.shipped:
            self.x0 = initial_states(sys_.shipped, cfg.episodes, cfg.seed)
        else:
            self.x0 = None  # drawn per setting by the System's reset (recorded from the runs)
        kinds = sorted({METHODS[m][0] for m in cfg.methods if m in METHODS})
        needs_cost = sys_.cost is None and not sys_.shipped
        needs_scale = "measurement_noise" in json.dumps(cfg.scenario)  # σ is relative to x_std
        if not kinds and (needs_cost or needs_scale):
            if not cfg.models.get("mako") and not sys_.shipped:  # a shipped system has its shipped model
                why = "no cost(x, u)" if needs_cost else "measurement noise relative to the states' scales"
                raise ConfigError(f"{sys_.name}: {why} needs a MAKO model (models={{'mako': path}})")
            kinds = ["mako"]
        self.models = {kind: _models_for(cfg, sys_, kind, (loaded or {}).get(kind)) for kind in kinds}
        for ms in self.models.values():
            for mdl in ms:
                warn_outside_data(mdl, sys_.spec, stacklevel=4)
        if sys_.train_low is None and self.models.get("mako"):
            # a user's System without a training range: the model's training tasks give it
            tp = np.asarray(self.models["mako"][0].metadata.get("task_params") or [], dtype=float)
            if tp.ndim == 2 and tp.shape[0] > 0 and all(len(s) == tp.shape[1] for s in self.settings):
                warn_out_of_range(sys_.name, sys_.param_names, tp.min(axis=0), tp.max(axis=0), self.settings)
        # One configuration per method and model: a model file's tuned law is its default.
        target: Any = sys_.shipped or sys_.spec
        self.ctrl_cfgs = {}
        for method in cfg.methods:
            if method in METHODS:
                kind, law = METHODS[method]
                opts = {**cfg.controller, **cfg.method_options.get(method, {})}
                self.ctrl_cfgs[method] = [controller_config(target, law, mdl, **opts) for mdl in self.models[kind]]
        # One run = one method × model × setting (its episodes in order, one controller).
        self.tasks = [(method, mi, si) for method in cfg.methods
                      for mi in range(len(self.models[METHODS[method][0]]) if method in METHODS else 1)
                      for si in range(len(self.settings))]
        self.results: dict[str, list[list[dict[str, Any]]]] = {
            m: [[] for _ in self.settings] for m in cfg.methods}

    def policy(self, method: str) -> Any:
        """The policy factory of a Python method (a built-in baseline's built once)."""
        if method not in self.policies:
            self.policies[method] = _baseline(method, self.system, self.cfg)
        return self.policies[method]

    def worker_key(self, method: str) -> bytes | None:
        """The pickled configuration a worker process (mako_rs._worker) runs ``method`` from,
        or None when it cannot go there: only a built-in baseline on a shipped system whose
        configuration pickles does."""
        if method not in self.baselines or not self.system.shipped or not isinstance(self.cfg.system, str):
            return None
        if not hasattr(self, "_key"):
            try:
                self._key: bytes | None = pickle.dumps(self.cfg)
            except (pickle.PicklingError, TypeError, AttributeError):
                self._key = None
        return self._key

    def weight(self) -> float:
        """Relative cost of one run (for longest-first scheduling): steps × h²."""
        h = max((ms[0].h for ms in self.models.values()), default=1)
        return float(self.steps * self.cfg.episodes * h * h)

    def _plant(self, model: KoopmanModel | None) -> Any:
        sys_ = self.system
        if sys_.shipped:
            return sys_.shipped
        cost = sys_.cost
        if cost is None:  # the MPC's quadratic cost in the model's normalized coordinates
            cost = quadratic_cost(sys_.spec, model if model is not None else next(iter(self.models.values()))[0])
        return PlantCallbacks(sys_, cost)

    def run(self, task: tuple[str, int, int], cancel: Any = None) -> list[dict[str, Any]]:
        method, mi, si = task
        cfg = self.cfg
        if method in METHODS:
            model: KoopmanModel | None = self.models[METHODS[method][0]][mi]
            assert model is not None
            controller: Any = (model._inner, self.ctrl_cfgs[method][mi])
        else:
            model, controller = None, self.policy(method)
        job = (np.asarray(self.settings[si], dtype=float), self.x0, cfg.episodes, self.steps, si)
        scenario, scale = None, None
        if cfg.scenario:
            scenario = json.dumps(cfg.scenario)
            scaled = model if model is not None else next(iter(self.models.get("mako", [])), None)
            scale = None if scaled is None else [float(v) for v in scaled.x_std]
        (eps,), cancelled = _core.run_batch(self._plant(model), controller, [job], seed=cfg.seed, noise=cfg.noise,
                                            **cfg.plant_kwargs(),
                                            threads=1, cancel=cancel, scenario=scenario, scale=scale)
        if cancelled:
            raise KeyboardInterrupt
        for e in eps:
            e["model"] = mi
        return eps

    def result(self, threads: int, wall: float) -> dict[str, Any]:
        cfg, sys_ = self.cfg, self.system
        for per_setting in self.results.values():  # model order within a setting, whatever
            for eps in per_setting:  # the schedule (a stable sort keeps episode order)
                eps.sort(key=lambda e: e["model"])
        recorded = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
        recorded = json.loads(json.dumps({**recorded, "system": None}, default=_jsonable))
        if self.x0 is not None:
            x0: Any = self.x0
        else:  # a user's reset: per setting, from the first method that ran there
            x0 = [next((np.array([e["states"][0] for e in eps]) for per in self.results.values()
                        for eps in [per[si]] if eps), None) for si in range(len(self.settings))]
        config = {**recorded, "system": sys_.name, "settings": self.settings,
                  "default_settings": cfg.settings is None and bool(sys_.shipped),
                  "steps": self.steps, "threads": threads,
                  "controllers": {m: cs[0].to_dict() for m, cs in self.ctrl_cfgs.items()},
                  "controllers_per_model": {m: [c.to_dict() for c in cs] for m, cs in self.ctrl_cfgs.items()
                                            if len(cs) > 1 and any(c.to_dict() != cs[0].to_dict() for c in cs)},
                  "wall_seconds": wall}
        if not sys_.shipped:
            config["plant"] = sys_.ref
            config["spec"] = sys_.spec.to_dict()
            config["regulation_threshold"] = (cfg.regulation_threshold if cfg.regulation_threshold is not None
                                              else sys_.regulation_threshold)
            config["policies"] = {m: (cfg.policies.get(m) or getattr(f, "__qualname__", repr(f)))
                                  for m, f in self.policies.items() if m not in self.baselines}
        return {
            "config": config,
            "settings": self.settings,
            "param_names": list(sys_.param_names) or [f"theta{i}" for i in range(len(self.settings[0]))],
            "x0": x0,
            "models": {k: {"path": ms[0].path, "metadata": ms[0].metadata,
                           "all": [{"path": m.path, "metadata": m.metadata} for m in ms]}
                       for k, ms in self.models.items()},
            "results": self.results,
        }



def _jsonable(v: Any) -> Any:
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if callable(v):
        return getattr(v, "__qualname__", repr(v))
    if isinstance(v, np.ndarray):
        return v.tolist()
    return repr(v)
