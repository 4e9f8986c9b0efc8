"""Sweeps over ``lam`` and seeds: a train-and-evaluate job per pair, in local processes or on Ray.

* ``run_jobs``: trains and evaluates a list of configs, each into its own run folder.
* ``sweep``: runs the jobs of every ``lam`` and seed and writes ``sweep.csv`` and ``sweep.md``.
* ``aggregate``: the table's rows from the jobs' ``eval.json`` files.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from opcost_gym.experiment.config import TrainConfig
from opcost_gym.experiment.evaluation import evaluate
from opcost_gym.experiment.run_folder import RunError, RunFolder
from opcost_gym.experiment.training import train

__all__ = ["sweep", "run_jobs", "aggregate", "BACKENDS", "run_name"]

BACKENDS = ("local", "ray")
_COLUMNS = ("success", "return_ext", "prediction_rate", "energy")


def run_name(config: TrainConfig) -> str:
    return f"lam{config.lam:g}_seed{config.seed}"


def _job(config: dict[str, Any], out: str, episodes: int, eval_seed: int) -> str:
    torch.set_num_threads(1)
    # ViZDoom writes _vizdoom/ into the working directory, and two processes creating it at once
    # crash one of them: each job works in a folder of its own.
    os.chdir(tempfile.mkdtemp(prefix="opcost-job-"))
    train(TrainConfig(**config), Path(out), progress_bar=False)
    evaluate(Path(out), episodes=episodes, seed=eval_seed)
    return out


def aggregate(runs: list[Path]) -> list[dict[str, Any]]:
    """One row per ``lam``: the mean and standard deviation over seeds of each run's evaluation means."""
    by_lam: dict[float, list[dict[str, Any]]] = {}
    for run in map(RunFolder, runs):
        by_lam.setdefault(run.read_config().lam, []).append(run.read_eval())
    rows = []
    for lam in sorted(by_lam):
        reports = by_lam[lam]
        row: dict[str, Any] = {"lam": lam, "seeds": len(reports), "episodes": sum(r["episodes"] for r in reports)}
        for column in _COLUMNS:
            values = [r[column]["mean"] for r in reports if column in r]
            if values:
                row[f"{column}_mean"] = float(np.mean(values))
                row[f"{column}_std"] = float(np.std(values))
        rows.append(row)
    return rows


def _write_tables(rows: list[dict[str, Any]], out: Path) -> None:
    fields = list(dict.fromkeys(key for row in rows for key in row))
    with open(out / "sweep.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    header = ["λ", "seeds", "episodes"] + [c for c in _COLUMNS if f"{c}_mean" in fields]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [f"{row['lam']:g}", str(row["seeds"]), str(row["episodes"])]
        cells += [f"{row[f'{c}_mean']:.3f} ± {row[f'{c}_std']:.3f}" for c in _COLUMNS if f"{c}_mean" in fields]
        lines.append("| " + " | ".join(cells) + " |")
    (out / "sweep.md").write_text("\n".join(lines) + "\n")


def sweep(
    base: TrainConfig,
    lams: list[float],
    seeds: int,
    out: Path,
    episodes: int = 100,
    eval_seed: int = 10_000,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Trains and evaluates ``base`` for every ``lam`` and seeds ``base.seed .. base.seed + seeds - 1``,
    each into ``out/lam<lam>_seed<seed>``, then writes the aggregated ``sweep.csv`` and ``sweep.md``."""
    if not lams or seeds < 1:
        raise ValueError(f"a sweep needs at least one lam and seeds >= 1, actual values: {lams}, {seeds}")
    out = Path(out)
    if RunFolder(out).is_used():
        raise RunError(f"{out} is not an empty folder; choose a new one for the sweep")
    configs = [dataclasses.replace(base, lam=lam, seed=base.seed + s) for lam in lams for s in range(seeds)]
    runs = run_jobs({out / run_name(c): c for c in configs}, episodes, eval_seed, backend, workers, progress)
    rows = aggregate(runs)
    _write_tables(rows, out)
    return rows


def run_jobs(
    jobs: dict[Path, TrainConfig],
    episodes: int = 100,
    eval_seed: int = 10_000,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
) -> list[Path]:
    """Trains and evaluates each config into its run folder (which must not exist yet), ``workers``
    at a time (default: one per core), locally or on Ray. Returns the run folders."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, actual value: {backend!r}")
    ray = _import_ray() if backend == "ray" else None
    for run in jobs:
        if RunFolder(run).is_used():
            raise RunError(f"{run} is not an empty folder; choose a new one")
    arguments = [(dataclasses.asdict(config), str(run.resolve()), episodes, eval_seed) for run, config in jobs.items()]
    if ray is not None:
        ray.init(ignore_reinit_error=True)
        remote_job = ray.remote(num_cpus=1)(_job)
        ray.get([remote_job.remote(*job) for job in arguments])
    else:
        _run_locally(arguments, workers or min(len(arguments), os.cpu_count() or 1), progress)
    return list(jobs)


def _run_locally(jobs, workers: int, progress: bool) -> list[str]:
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(_job, *job) for job in jobs]
        return [f.result() for f in tqdm(as_completed(futures), total=len(futures), desc="sweep", disable=not progress)]


def _import_ray():
    try:
        import ray
    except ImportError as error:
        raise RunError("--backend ray needs Ray: pip install 'opcost_gym[ray]'") from error
    return ray
