"""Figures of an evaluation (matplotlib, an optional dependency: `pip install mako-rs[plot]`)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs._plant import system_info
from mako_rs.evaluation import method_label, setting_label, spec_names

COLORS = {"mako": "tab:blue", "mako_robust": "tab:green", "mako_frozen": "tab:gray", "desko": "tab:red"}
_OTHER = ("tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def color(method: str) -> str:
    """A method's color (a policy's: the next of a fixed cycle, by name)."""
    return COLORS.get(method) or _OTHER[sum(map(ord, method)) % len(_OTHER)]


def _plt() -> Any:
    import matplotlib  # lazy: matplotlib is optional (the plot extra)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib is optional

    return plt


def _save(plt: Any, fig: Any, path: str | os.PathLike[str]) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _padded(seqs: list[np.ndarray]) -> np.ndarray:
    T = max((len(s) for s in seqs), default=0)
    a = np.full((len(seqs), T), np.nan)
    for i, s in enumerate(seqs):
        a[i, : len(s)] = s
    return a


def stage_costs(ev: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """One panel per setting: mean stage cost per step of every method (band: 10–90 %)."""
    plt = _plt()
    k = len(ev["settings"])
    cols = min(k, 5) if k > 4 else k
    rows = int(np.ceil(k / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.6 * rows), squeeze=False, sharex=True)
    for si in range(k):
        ax = axes[si // cols][si % cols]
        for method, per_setting in ev["results"].items():
            c = _padded([np.asarray(e["costs"]) for e in per_setting[si]])
            t = np.arange(1, c.shape[1] + 1)
            if c.shape[1] == 0:  # every episode diverged at its first step
                continue
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # steps that no episode reached
                mean = np.nanmean(c, 0)
                lo, hi = np.nanpercentile(c, 10, 0), np.nanpercentile(c, 90, 0)
            ax.plot(t, mean, color=color(method), lw=1.2, label=method_label(method))
            ax.fill_between(t, lo, hi, color=color(method), alpha=0.15, lw=0)
        ax.set_yscale("log")
        ax.set_title(setting_label(ev, si), fontsize=8)
        ax.tick_params(labelsize=7)
    for j in range(k, rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=7)
    fig.supxlabel("control step", fontsize=9)
    fig.supylabel("stage cost", fontsize=9)
    fig.suptitle(f"{ev['config']['system']}: stage cost per step (mean over episodes)", fontsize=10)
    _save(plt, fig, path)


def cumulative_costs(summary: list[dict[str, Any]], ev: dict[str, Any], path: str | os.PathLike[str]) -> None:
    plt = _plt()
    methods = list(ev["results"])
    k = len(ev["settings"])
    w = 0.8 / len(methods)
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * k + 2), 3.4))
    by = {(r["method"], r["setting"]): r for r in summary}
    for j, m in enumerate(methods):
        x = np.arange(k) + (j - (len(methods) - 1) / 2) * w
        mean = [by[(m, si)]["cost_mean"] for si in range(k)]
        std = [by[(m, si)]["cost_std"] for si in range(k)]
        ax.bar(x, mean, w, yerr=std, color=color(m), label=method_label(m), capsize=2)
    ax.set_xticks(np.arange(k))
    ax.set_xticklabels([setting_label(ev, si).replace(", ", "\n") for si in range(k)], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("cumulative cost")
    ax.legend(fontsize=7)
    ax.set_title(f"{ev['config']['system']}: cumulative cost per setting (mean ± std)", fontsize=10)
    _save(plt, fig, path)


def inputs(ev: dict[str, Any], path: str | os.PathLike[str], setting: int | None = None) -> None:
    """Input trajectories of episode 0 at one setting (default: the last, nominal) against the box."""
    plt = _plt()
    spec = ev["config"].get("spec")  # a user's own system records its spec
    if spec is None:
        info = system_info(ev["config"]["system"])
        m, u_low, u_high = info.m, info.u_low, info.u_high
    else:
        m, u_low, u_high = spec["input_dim"], spec["u_low"], spec["u_high"]
    names = spec_names(ev)[1]
    si = len(ev["settings"]) - 1 if setting is None else setting
    fig, axes = plt.subplots(m, 1, figsize=(7, 1.9 * m + 0.6), squeeze=False, sharex=True)
    for i in range(m):
        ax = axes[i][0]
        for method, per_setting in ev["results"].items():
            u = np.asarray(per_setting[si][0]["inputs"], dtype=float).reshape(-1, m)
            ax.plot(np.arange(len(u)), u[:, i], color=color(method), lw=1, label=method_label(method))
        for b in (u_low[i], u_high[i]):
            ax.axhline(b, color="k", ls="--", lw=0.8)
        ax.set_ylabel(names[i], fontsize=8)
    axes[0][0].legend(fontsize=7, ncol=4)
    axes[-1][0].set_xlabel("control step")
    fig.suptitle(f"{ev['config']['system']}: inputs, episode 0 at {setting_label(ev, si)} (dashed: bounds)", fontsize=10)
    _save(plt, fig, path)


def constrained_episode(evs: dict[str, dict[str, Any]], method: str, limits: dict[str, Any],
                        path: str | os.PathLike[str]) -> tuple[int, int]:
    """One episode of ``method`` under several conditions (``evs``: a label, e.g. "free" or
    "soft", to an evaluation of the same starts and settings), the states with a bound
    against it (``limits``: ``x_low``/``x_high`` options, ±inf where none): the episode
    where the first condition's reached states pass a bound farthest. Returns its
    (setting, episode)."""
    plt = _plt()
    first = next(iter(evs.values()))
    n = np.asarray(first["results"][method][0][0]["states"]).shape[1]
    lo = np.array([float(v) for v in limits.get("x_low") or [-np.inf] * n])
    hi = np.array([float(v) for v in limits.get("x_high") or [np.inf] * n])
    idx = [i for i in range(n) if np.isfinite(lo[i]) or np.isfinite(hi[i])]
    best, where = -np.inf, (0, 0)
    for si, eps in enumerate(first["results"][method]):
        for ei, e in enumerate(eps):
            x = np.asarray(e["states"], dtype=float)[1:]
            v = np.nanmax(np.where(np.isfinite(hi), x - hi, -np.inf).tolist() + np.where(np.isfinite(lo), lo - x, -np.inf).tolist())
            if v > best:
                best, where = v, (si, ei)
    names = spec_names(first)[0]
    styles = ["-", "--", ":", "-."]
    fig, axes = plt.subplots(len(idx), 1, figsize=(7, 1.9 * len(idx) + 0.8), squeeze=False, sharex=True)
    for row, i in enumerate(idx):
        ax = axes[row][0]
        for k, (label, ev) in enumerate(evs.items()):
            x = np.asarray(ev["results"][method][where[0]][where[1]]["states"], dtype=float)
            ax.plot(np.arange(len(x)), x[:, i], ls=styles[k % len(styles)], lw=1.1, label=label)
        for b in (lo[i], hi[i]):
            if np.isfinite(b):
                ax.axhline(b, color="k", lw=0.8, alpha=0.7)
        ax.set_ylabel(names[i], fontsize=8)
    axes[0][0].legend(fontsize=7, ncol=len(evs))
    axes[-1][0].set_xlabel("control step")
    fig.suptitle(f"{first['config']['system']}: {method_label(method)}, episode {where[1]} at "
                 f"{setting_label(first, where[0])} (black: the limit)", fontsize=10)
    _save(plt, fig, path)
    return where


def estimated_episode(truth: Any, measured: Any, estimate: Any, costs: dict[str, Any], names: list[str],
                      path: str | os.PathLike[str], states: list[int] | None = None, title: str = "") -> None:
    """One episode with a state estimator: per state in ``states`` (default all) the true
    state (T, n), the measurements (dots) and the estimate, then the cumulative stage cost of
    each condition in ``costs`` (a label to its (T,) stage costs, e.g. with and without the
    filter under the same noise)."""
    plt = _plt()
    x, y, xh = (np.asarray(a, dtype=float) for a in (truth, measured, estimate))
    idx = list(range(x.shape[1])) if states is None else list(states)
    fig, axes = plt.subplots(len(idx) + 1, 1, figsize=(7, 1.7 * len(idx) + 2.2), squeeze=False, sharex=True)
    t = np.arange(len(y))
    for row, i in enumerate(idx):
        ax = axes[row][0]
        ax.plot(t, y[:, i], ".", ms=2, color="0.6", label="measured")
        ax.plot(t, x[: len(t), i], "-", lw=1.2, color="k", label="true")
        ax.plot(t, xh[:, i], "-", lw=1.0, color="C1", label="estimate")
        ax.set_ylabel(names[i], fontsize=8)
    axes[0][0].legend(fontsize=7, ncol=3)
    ax = axes[-1][0]
    for k, (label, c) in enumerate(costs.items()):
        ax.plot(np.cumsum(np.asarray(c, dtype=float)), ls=["-", "--", ":"][k % 3], lw=1.1, label=label)
    ax.set_ylabel("cumulative cost", fontsize=8)
    ax.legend(fontsize=7)
    ax.set_xlabel("control step")
    if title:
        fig.suptitle(title, fontsize=10)
    _save(plt, fig, path)


def prediction_error(ev: dict[str, Any], path: str | os.PathLike[str]) -> bool:
    """Validation/test prediction error per epoch of the models (paper Fig. 2)."""
    curves = {k: m["metadata"].get("history") for k, m in ev["models"].items()}
    curves = {k: v for k, v in curves.items() if isinstance(v, dict) and v.get("val_pred")}
    if not curves:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for kind, hist in curves.items():
        color = "tab:blue" if kind == "mako" else "tab:red"
        ep = np.arange(1, len(hist["val_pred"]) + 1)
        ax.plot(ep, hist["val_pred"], color=color, label=f"{kind} validation")
        if hist.get("test_pred"):
            ax.plot(ep, hist["test_pred"], color=color, ls="--", label=f"{kind} test")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("prediction error (normalized MSE)")
    ax.legend(fontsize=7)
    ax.set_title(f"{ev['config']['system']}: prediction error of the models", fontsize=10)
    _save(plt, fig, path)
    return True


def all_figures(ev: dict[str, Any], summary: list[dict[str, Any]], out: str | os.PathLike[str]) -> list[tuple[str, str]]:
    """Every figure of an evaluation written into the folder ``out`` (a str or path); returns
    (title, file name) pairs."""
    out = Path(out)
    figs = []
    stage_costs(ev, out / "stage_costs.png")
    figs.append(("Stage cost per step, every setting and method", "stage_costs.png"))
    cumulative_costs(summary, ev, out / "cumulative_costs.png")
    figs.append(("Cumulative cost per setting and method", "cumulative_costs.png"))
    inputs(ev, out / "inputs.png")
    figs.append(("Inputs against their bounds", "inputs.png"))
    if prediction_error(ev, out / "prediction_error.png"):
        figs.append(("Prediction error of the models per epoch", "prediction_error.png"))
    return figs
