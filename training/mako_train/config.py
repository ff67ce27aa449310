"""Training configuration: frozen dataclasses, presets per system, ``key=value`` overrides.

A configuration is data (DESIGN rule 9): :func:`preset` builds one from docs/spec.md defaults,
:func:`override` returns a copy with ``--set key=value`` changes applied, and
:func:`to_dict` / :func:`from_dict` give the JSON that every run records next to its model.

``TrainConfig.system`` is any name matching ``[A-Za-z0-9_.-]+`` (it becomes a file stem):
one of the shipped systems (:data:`SYSTEMS`) or a user's own, named by its dataset.

Presets (``preset(system, name, kind, seed, n=None, m=None)``):

* ``full``  — the paper recipe (SPEC §3): 400 epochs, Adam lr 1e-4 decayed ×0.95 every 5
  epochs, batches of ⌈128/N⌉ windows per task, encoder (128, 128), h = 128 (cartpole, GRN)
  or 256 (reactor_separator), w_g = 1, full val/test sets.
* ``quick`` — minutes on 2 CPU cores: lr 1e-3 decayed per epoch, capped steps per epoch,
  val/test subsampled to 10k windows each (a fixed seeded
  subset, the same number from every task). Same architecture as ``full``.
* ``tiny``  — seconds, for CI: a small encoder and a few dozen steps.

Every preset sets the encoder L2 coefficient per system (SPEC §3): 0 for the GRN, 1e-3 for
cartpole and the reactor–separator (``--set mako.l2=1e-3`` restores the old GRN value).

Any other system (a user's own, "bring your own system") gets the same optimizer, epochs
and evaluation settings per preset, encoder L2 1e-3 (SPEC §3's value for the others), and
an architecture that scales with its dimensions n (states) and m (inputs), which
``preset`` then needs (the CLI takes them from the dataset, as it takes N, the number of
tasks, and with it the ⌈128/N⌉ windows per task). With p2(v) the least power of two ≥ v:

* ``full``/``quick``: MAKO h = p2(16·(n+m)) clamped to [32, 256] and hidden widths
  (w, w) with w = max(64, h); DeSKO h = max(20, 2n), hidden (256,).
  (The rule gives the shipped h for cartpole, 128, and the reactor, 256.)
* ``tiny``: MAKO h = max(16, p2(2n)), hidden (w, w) with w = max(32, h); DeSKO
  h = max(8, 2n), hidden (32,).

The shipped systems keep their presets exactly (n and m are ignored for them); ``--set``
overrides any value in either case.
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

SYSTEMS = ("cartpole", "grn", "reactor_separator")  # shipped systems, with fixed presets
SYSTEM_NAME = re.compile(r"[A-Za-z0-9_.-]+")  # any system: its name is a file stem
KINDS = ("mako", "desko")
PRESETS = ("full", "quick", "tiny")


def check_system_name(system: object) -> str:
    """``system`` if it is a valid system name (non-empty, ``[A-Za-z0-9_.-]+``), else ValueError."""
    if not isinstance(system, str) or not SYSTEM_NAME.fullmatch(system):
        raise ValueError(
            f"invalid system name {system!r}: use a non-empty name of letters, digits, "
            "'_', '.' and '-' (it becomes a file stem)"
        )
    return system


@dataclass(frozen=True)
class MakoConfig:
    """MAKO model (SPEC §3): encoder n → hidden… → h, one (A_i, B_i, C_i) per task."""

    hidden: tuple[int, ...] = (128, 128)
    h: int = 128
    w_g: float = 1.0  # latent-consistency weight (0 = the paper's equation exactly)
    l2: float = 1e-3  # coefficient of ½Σw² over the encoder weights (biases excluded);
    # the presets set it per system (_L2_ENCODER, SPEC §3)
    l2_operators: float = 0.0  # same penalty on A, B, C (off by default, SPEC §3)
    a_init_scale: float = 0.9  # A_i = scale·I + noise at init
    a_init_noise: float = 0.01  # std of the entries of that noise, times 1/sqrt(h)
    bc_init_std: float = 1.0  # B, C entries ~ N(0, (std/sqrt(h))²)
    shared_init: bool = True  # all tasks start from the same (A, B, C)


@dataclass(frozen=True)
class DeskoConfig:
    """DeSKO-style baseline (SPEC §6): mean and log-σ encoders, one shared (A, B, C)."""

    hidden: tuple[int, ...] = (256,)
    h: int = 20
    mse_weight: float = 100.0
    entropy_target: float = -80.0
    log_sigma_min: float = -20.0
    log_sigma_max: float = 2.0
    init_log_alpha: float = 0.0  # temperature α = exp(log_alpha), SAC-style auto-tuning
    alpha_lr: float = 3e-4  # Adam lr of log_alpha (SAC default)
    sample_train: bool = True  # train on a reparameterized sample g0 = μ + σ·ε
    a_init_scale: float = 0.9
    a_init_noise: float = 0.01
    bc_init_std: float = 1.0


@dataclass(frozen=True)
class OptimConfig:
    """Adam with a step decay: lr·gamma^(epoch // decay_every)."""

    lr: float = 1e-4
    lr_decay: float = 0.95
    lr_decay_every: int = 5  # epochs
    batch_size: int = 128  # total per step; each task gives ⌈batch_size/N⌉ windows
    max_steps_per_epoch: int | None = None  # None: one pass over the largest task
    grad_clip: float | None = None  # max global grad norm, None = off


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run needs, besides the dataset. Recorded in the model file."""

    system: str = "cartpole"
    kind: str = "mako"
    preset: str = "full"
    seed: int = 0
    epochs: int = 400
    optim: OptimConfig = field(default_factory=OptimConfig)
    mako: MakoConfig = field(default_factory=MakoConfig)
    desko: DeskoConfig = field(default_factory=DeskoConfig)
    eval_max_windows: int | None = None  # per split, spread evenly over tasks; None: all
    eval_batch: int = 8192  # windows per evaluation chunk
    device: str = "auto"  # "auto" (CUDA when available), "cpu", "cuda", "cuda:1", …
    num_threads: int = 2  # torch CPU threads (0 = leave torch's default)
    progress: bool = True  # tqdm progress bar
    log_every: int = 1  # print a line every k epochs (0 = never)
    deterministic: bool = False  # torch.use_deterministic_algorithms (slower on CUDA)

    def __post_init__(self) -> None:
        check_system_name(self.system)
        if self.kind not in KINDS:
            raise ValueError(f"unknown kind {self.kind!r}; expected one of {KINDS}")
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if self.optim.batch_size < 1:
            raise ValueError("optim.batch_size must be >= 1")
        if self.optim.max_steps_per_epoch is not None and self.optim.max_steps_per_epoch < 1:
            raise ValueError("optim.max_steps_per_epoch must be >= 1 or None")

    @property
    def h(self) -> int:
        return self.mako.h if self.kind == "mako" else self.desko.h


_H_FULL = {"cartpole": 128, "grn": 128, "reactor_separator": 256}
# Encoder L2 per system (SPEC §3, §9): on the GRN the penalty dominates the objective and
# shrinks the encoder until it misreads p1 far from the training mean (closed loop 566 vs
# 165 median cost); on the reactor it is what makes the mean model usable (9/9 vs 6/9).
_L2_ENCODER = {"cartpole": 1e-3, "grn": 0.0, "reactor_separator": 1e-3}
_L2_CUSTOM = 1e-3  # SPEC §3's value for the systems other than the GRN


def _pow2_at_least(v: int) -> int:
    return 1 << max(0, (v - 1).bit_length())


def _architecture(
    system: str, name: str, n: int | None, m: int | None
) -> tuple[MakoConfig, DeskoConfig]:
    """Model sections of preset ``name``: fixed for a shipped system, else scaled by (n, m)."""
    if system in SYSTEMS:
        mako = MakoConfig(h=_H_FULL[system], l2=_L2_ENCODER[system])
        desko = DeskoConfig()
        if name == "tiny":
            mako = dataclasses.replace(mako, hidden=(32, 32), h=16)
            desko = dataclasses.replace(desko, hidden=(32,), h=8)
        return mako, desko
    if n is None or m is None or n < 1 or m < 1:
        raise ValueError(
            f"the preset of a custom system ({system!r}) scales with its dimensions: "
            f"give n >= 1 and m >= 1 (got n={n}, m={m}), e.g. from its dataset"
        )
    if name == "tiny":
        h = max(16, _pow2_at_least(2 * n))
        w = max(32, h)
        return (
            MakoConfig(hidden=(w, w), h=h, l2=_L2_CUSTOM),
            DeskoConfig(hidden=(32,), h=max(8, 2 * n)),
        )
    h = min(256, max(32, _pow2_at_least(16 * (n + m))))
    w = max(64, h)
    return (
        MakoConfig(hidden=(w, w), h=h, l2=_L2_CUSTOM),
        DeskoConfig(hidden=(256,), h=max(20, 2 * n)),
    )


def preset(
    system: str,
    name: str = "full",
    kind: str = "mako",
    seed: int = 0,
    n: int | None = None,
    m: int | None = None,
) -> TrainConfig:
    """The named preset for a system (see the module docstring).

    ``n``, ``m`` (state and input dimensions) are required for a system outside
    :data:`SYSTEMS`, whose architecture scales with them, and ignored for a shipped one.
    """
    check_system_name(system)
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {PRESETS}")
    mako, desko = _architecture(system, name, n, m)
    if name == "full":
        return TrainConfig(
            system=system, kind=kind, preset=name, seed=seed, epochs=400, mako=mako, desko=desko
        )
    if name == "quick":
        optim = OptimConfig(lr=1e-3, lr_decay=0.8, lr_decay_every=1, max_steps_per_epoch=400)
        return TrainConfig(
            system=system,
            kind=kind,
            preset=name,
            seed=seed,
            epochs=12,
            optim=optim,
            mako=mako,
            desko=desko,
            eval_max_windows=10000,
        )
    # tiny
    optim = OptimConfig(lr=3e-3, lr_decay=0.9, lr_decay_every=1, max_steps_per_epoch=25)
    return TrainConfig(
        system=system,
        kind=kind,
        preset=name,
        seed=seed,
        epochs=4,
        optim=optim,
        mako=mako,
        desko=desko,
        eval_max_windows=600,
        progress=False,
        log_every=0,
    )


# ---------------------------------------------------------------- serialization


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain JSON-able dict (tuples become lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def to_json(cfg: TrainConfig) -> str:
    return json.dumps(to_dict(cfg), sort_keys=True)


def from_dict(d: dict[str, Any], cls: type = TrainConfig, strict: bool = True) -> Any:
    """Inverse of :func:`to_dict`; unknown keys are an error unless ``strict=False``
    (reading a config recorded by another version), which drops them."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown and strict:
        raise ValueError(f"unknown {cls.__name__} keys: {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for k, v in d.items():
        if k not in names:
            continue
        t = hints[k]
        if dataclasses.is_dataclass(t):
            kwargs[k] = from_dict(v, t, strict)  # type: ignore[arg-type]
        elif isinstance(v, list):
            kwargs[k] = tuple(v)
        else:
            kwargs[k] = v
    return cls(**kwargs)


# ---------------------------------------------------------------- overrides


def _leaf_keys(cls: type = TrainConfig, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> type hint, for every leaf field."""
    out: dict[str, Any] = {}
    for name, t in typing.get_type_hints(cls).items():
        if dataclasses.is_dataclass(t):
            out.update(_leaf_keys(t, f"{prefix}{name}."))  # type: ignore[arg-type]
        else:
            out[f"{prefix}{name}"] = t
    return out


def _parse_value(text: str, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if text.strip().lower() in ("none", "null") and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _parse_value(text, inner[0], key)
    if origin is tuple:
        s = text.strip()
        if s.startswith("["):
            items = json.loads(s)
        else:
            items = [p for p in s.strip("()").split(",") if p.strip()]
        return tuple(_parse_value(str(i), args[0], key) for i in items)
    if hint is bool:
        s = text.strip().lower()
        if s in ("1", "true", "yes", "on"):
            return True
        if s in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{key}: expected a boolean, got {text!r}")
    if hint is int:
        f = float(text)
        if f != int(f):
            raise ValueError(f"{key}: expected an integer, got {text!r}")
        return int(f)
    if hint is float:
        return float(text)
    return text


def resolve_key(key: str, kind: str | None = None) -> str:
    """Full dotted name of ``key``; a bare leaf name is accepted when it is unambiguous.

    A bare name that both ``mako.*`` and ``desko.*`` have (``h``, ``hidden``) resolves to
    the section of ``kind``.
    """
    leaves = _leaf_keys()
    if key in leaves:
        return key
    matches = [k for k in leaves if k.split(".")[-1] == key]
    if len(matches) == 1:
        return matches[0]
    if kind is not None and f"{kind}.{key}" in matches:
        return f"{kind}.{key}"
    if matches:
        raise ValueError(f"ambiguous config key {key!r}: use one of {sorted(matches)}")
    raise ValueError(f"unknown config key {key!r}; known keys: {sorted(leaves)}")


def override(cfg: TrainConfig, assignments: dict[str, Any] | list[str]) -> TrainConfig:
    """Copy of ``cfg`` with changes: ``["optim.lr=1e-3", "h=64"]`` or ``{"optim.lr": 1e-3}``.

    String values are parsed by the field's type (tuples as ``128,128`` or ``[128,128]``,
    ``none`` for optional fields).
    """
    if isinstance(assignments, list):
        pairs: dict[str, Any] = {}
        for a in assignments:
            if "=" not in a:
                raise ValueError(f"expected key=value, got {a!r}")
            k, v = a.split("=", 1)
            pairs[k.strip()] = v
        assignments = pairs
    leaves = _leaf_keys()
    d = to_dict(cfg)
    for key, value in assignments.items():
        full = resolve_key(key, d["kind"])
        if isinstance(value, str) and leaves[full] is not str:
            value = _parse_value(value, leaves[full], full)
        node = d
        parts = full.split(".")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = list(value) if isinstance(value, tuple) else value
    return from_dict(d)
