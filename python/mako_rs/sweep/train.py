"""Training seeds for a sweep: one `mako-train` run per (system, kind, training seed) whose
model file is missing, before the cells that use it are evaluated.

A run trains into a private folder and its files are moved into place with the model file
last (an atomic rename), so a model file that exists is a finished run: a rerun skips it.
Locally the runs go one after another (torch takes the cores); on Ray each run is a task
(2 CPUs, or 1 GPU when the cluster has GPUs) that gets the dataset's bytes through the
object store and returns the files it wrote, which this process puts in place."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mako_rs.exceptions import MakoError
from mako_rs.sweep.spec import TrainSpec


class TrainingError(MakoError):
    """A mako-train run of a sweep failed."""


@dataclass(frozen=True)
class TrainJob:
    system: str
    kind: str
    seed: int
    path: str  # the model file the sweep's cells read
    data: str  # the dataset it trains on

    @property
    def label(self) -> str:
        return f"{self.system} {self.kind} seed {self.seed}"


def job_for(train: TrainSpec, system: str, kind: str, seed: Any, path: str) -> TrainJob:
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise TrainingError(f"train_seed must be a non-negative integer, got {seed!r}")
    if not path.endswith(".safetensors"):
        raise TrainingError(f"{path}: a trained model's file name must end in .safetensors")
    data = (train.data if kind == "mako" else train.data_desko).format(system=system, kind=kind)
    return TrainJob(system, kind, seed, path, data)


def command(train: TrainSpec, job: TrainJob, data: str, out: str) -> list[str]:
    base = list(train.command) if train.command else [sys.executable, "-m", "mako_train"]
    return [*base, job.system, "--kind", job.kind, "--data", data, "--out", out,
            "--stem", Path(job.path).name[: -len(".safetensors")], "--preset", train.preset,
            "--seed", str(job.seed), "--quiet", *train.args]


def _run(cmd: list[str], label: str) -> None:
    try:
        p = subprocess.run(cmd, check=False, capture_output=True, text=True)
    except OSError as e:
        raise TrainingError(f"{label}: cannot start {cmd[0]}: {e.strerror}") from None
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-5:]
        raise TrainingError(f"{label}: {' '.join(cmd[:3])} … exited with {p.returncode}: " + " | ".join(tail))


def _files(folder: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in folder.iterdir() if f.is_file()}


def place(job: TrainJob, files: dict[str, bytes]) -> None:
    """Put a run's files next to ``job.path``, the model file last and atomically."""
    target = Path(job.path)
    if target.name not in files:
        raise TrainingError(f"{job.label}: the run wrote no {target.name} (files: {sorted(files)})")
    target.parent.mkdir(parents=True, exist_ok=True)
    for name in sorted(files, key=lambda n: n == target.name):
        tmp = target.parent / f".tmp-{name}-{os.getpid()}"
        tmp.write_bytes(files[name])
        os.replace(tmp, target.parent / name)


def _train_in_tmp(train: TrainSpec, job: TrainJob, data: str) -> dict[str, bytes]:
    with tempfile.TemporaryDirectory(prefix="mako-train-") as d:
        _run(command(train, job, data, d), job.label)
        return _files(Path(d))


def run_local(jobs: list[TrainJob], train: TrainSpec, progress: bool) -> None:
    for i, job in enumerate(jobs):
        if progress:
            print(f"mako sweep: training {job.label} ({i + 1}/{len(jobs)}) -> {job.path}", file=sys.stderr)
        place(job, _train_in_tmp(train, job, job.data))


def _ray_train(train: TrainSpec, job: TrainJob, data: bytes) -> dict[str, bytes]:
    with tempfile.TemporaryDirectory(prefix="mako-data-") as d:
        path = Path(d) / Path(job.data).name
        path.write_bytes(bytes(data))
        return _train_in_tmp(train, job, str(path))


def resources(train: TrainSpec, cluster: dict[str, float]) -> tuple[int, float]:
    """(CPUs, GPUs) of one training task: one GPU (and one CPU to feed it) when the
    cluster has GPUs, else 2 CPUs (torch's threads), unless [train] gpus says otherwise."""
    gpus = train.gpus if train.gpus is not None else (1.0 if cluster.get("GPU", 0) > 0 else 0.0)
    return (1 if gpus else min(2, max(1, int(cluster.get("CPU", 1))))), float(gpus)


def run_ray(jobs: list[TrainJob], train: TrainSpec, progress: bool) -> None:
    """Training runs as Ray tasks (Ray already initialized by the caller)."""
    import ray  # lazy: ray is optional (the ray backend)

    cpus, gpus = resources(train, ray.cluster_resources())
    task = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=2)(_ray_train)
    data_refs: dict[str, Any] = {}
    running = {}
    for job in jobs:
        if job.data not in data_refs:
            try:
                data_refs[job.data] = ray.put(Path(job.data).read_bytes())
            except OSError as e:
                raise TrainingError(f"{job.data}: cannot read the dataset ({e.strerror})") from None
        running[task.remote(train, job, data_refs[job.data])] = job
    errors = []
    while running:
        ready, _ = ray.wait(list(running), num_returns=1)
        job = running.pop(ready[0])
        try:
            place(job, ray.get(ready[0]))
        except ray.exceptions.RayError as e:
            errors.append(f"{job.label}: {str(e).strip().splitlines()[-1]}")
            continue
        if progress:
            print(f"mako sweep: trained {job.label} -> {job.path}", file=sys.stderr)
    if errors:
        raise TrainingError("training failed: " + "; ".join(errors))


def check_data(jobs: list[TrainJob]) -> None:
    missing = sorted({j.data for j in jobs if not Path(j.data).is_file()})
    if missing:
        raise TrainingError(f"dataset(s) missing for training: {', '.join(missing)} (mako dataset SYSTEM --out …)")
