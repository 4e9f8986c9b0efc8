"""Sweeps over ``lam`` and seeds: a train-and-evaluate job per pair, in local processes or on Ray.

* ``run_jobs``: trains and evaluates a list of configs, each into its own run folder. Running it
  again skips the finished jobs and resumes killed ones from their checkpoints; a job that fails is
  reported and the others go on.
* ``sweep``: runs the jobs of every ``lam`` and seed and writes ``sweep.csv`` and ``sweep.md``.
* ``aggregate``: the table's rows from the jobs' ``eval.json`` files.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
import signal
import tempfile
import threading
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from tqdm import tqdm

from opcost_gym.experiment.config import TrainConfig
from opcost_gym.experiment.evaluation import EVAL_SEED, evaluate
from opcost_gym.experiment.run_folder import RunError, RunFolder
from opcost_gym.experiment.seeds import interval_text, over_seeds
from opcost_gym.experiment.training import train, use_threads

__all__ = ["sweep", "run_jobs", "aggregate", "BACKENDS", "run_name", "SweepError"]

BACKENDS = ("local", "ray")
_COLUMNS = ("success", "return_ext", "prediction_rate", "energy")
RAY_RETRIES = 2
"""Times Ray runs a job again after its worker process died."""
RAY_STOP_SECONDS = 120
"""How long a Ray sweep stopped by a signal waits for its jobs to write their checkpoints."""


def run_name(config: TrainConfig) -> str:
    return f"lam{config.lam:g}_seed{config.seed}"


class SweepError(RunError):
    """Some jobs of a sweep failed; ``failures`` maps each one's run folder to its error."""

    def __init__(self, failures: dict[Path, str], total: int):
        self.failures = failures
        listed = "; ".join(f"{run}: {error.strip().splitlines()[-1]}" for run, error in failures.items())
        super().__init__(f"{len(failures)} of {total} jobs failed ({listed}); the finished ones are kept, "
                         f"and running the sweep again retries the failed ones")


def _job(config: dict[str, Any], out: str, episodes: int, eval_seed: int) -> tuple[str, str | None]:
    """Trains (or resumes) and evaluates one run; returns its folder and the traceback if it failed."""
    try:
        use_threads(1)  # the jobs share the cores
        # an env may write into the working directory (a game engine's config folder), and two
        # processes creating it at once crash one of them: each job works in a folder of its own.
        os.chdir(tempfile.mkdtemp(prefix="opcost-job-"))
        run = RunFolder(out)
        if not run.model_file.is_file():
            resume = run.state_file.is_file()
            train(None if resume else TrainConfig(**config), run.path, resume=resume, progress_bar=False)
        evaluate(run.path, episodes=episodes, seed=eval_seed)
        return out, None
    except Exception:
        return out, traceback.format_exc()


def aggregate(runs: list[Path]) -> list[dict[str, Any]]:
    """One row per ``lam``: over the seeds of each run's evaluation means, ``<metric>_mean``,
    ``_low`` and ``_high`` (a 95% bootstrap interval, ``None`` for one seed), ``_iqm``, ``_min`` and
    ``_max`` (``seeds.over_seeds``), and ``resumed``: how many of its runs resumed from a checkpoint
    (stopped, or retried after their worker was lost)."""
    by_lam: dict[float, list[dict[str, Any]]] = {}
    resumed: dict[float, int] = {}
    for run in map(RunFolder, runs):
        lam = run.read_config().lam
        by_lam.setdefault(lam, []).append(run.read_eval())
        resumed[lam] = resumed.get(lam, 0) + bool(run.read_summary().get("resumed_at"))
    rows = []
    for lam in sorted(by_lam):
        reports = by_lam[lam]
        row: dict[str, Any] = {"lam": lam, "seeds": len(reports), "episodes": sum(r["episodes"] for r in reports)}
        for column in _COLUMNS:
            values = [r[column]["mean"] for r in reports if column in r]
            if values:
                stats = over_seeds(values)
                row.update({f"{column}_{name}": stats[name] for name in ("mean", "low", "high", "iqm", "min", "max")})
        row["resumed"] = resumed[lam]
        rows.append(row)
    return rows


def _write_tables(rows: list[dict[str, Any]], out: Path) -> None:
    fields = list(dict.fromkeys(key for row in rows for key in row))
    with open(out / "sweep.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    header = ["λ", "seeds", "episodes"] + [c for c in _COLUMNS if f"{c}_mean" in fields] + ["resumed"]
    lines = ["Each cell: the mean over seeds [its 95% bootstrap interval; n/a for one seed].", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [f"{row['lam']:g}", str(row["seeds"]), str(row["episodes"])]
        for column in (c for c in _COLUMNS if f"{c}_mean" in fields):
            interval = interval_text({"low": row[f"{column}_low"], "high": row[f"{column}_high"]}, ".3f")
            cells.append(f"{row[f'{column}_mean']:.3f} [{interval}]")
        cells.append(str(row["resumed"]))
        lines.append("| " + " | ".join(cells) + " |")
    (out / "sweep.md").write_text("\n".join(lines) + "\n")


def sweep(
    base: TrainConfig,
    lams: list[float],
    seeds: int,
    out: Path,
    episodes: int = 100,
    eval_seed: int = EVAL_SEED,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Trains and evaluates ``base`` for every ``lam`` and seeds ``base.seed .. base.seed + seeds - 1``,
    each into ``out/lam<lam>_seed<seed>``, then writes the aggregated ``sweep.csv`` and ``sweep.md``
    (of the finished jobs, if some failed: ``SweepError``)."""
    if not lams or seeds < 1:
        raise ValueError(f"a sweep needs at least one lam and seeds >= 1, actual values: {lams}, {seeds}")
    out = Path(out)
    configs = [dataclasses.replace(base, lam=lam, seed=base.seed + s) for lam in lams for s in range(seeds)]
    try:
        runs = run_jobs({out / run_name(c): c for c in configs}, episodes, eval_seed, backend, workers, progress,
                        address)
    except SweepError as error:
        finished = [out / run_name(c) for c in configs if out / run_name(c) not in error.failures]
        if finished:
            _write_tables(aggregate(finished), out)
        raise
    rows = aggregate(runs)
    _write_tables(rows, out)
    return rows


def run_jobs(
    jobs: dict[Path, TrainConfig],
    episodes: int = 100,
    eval_seed: int = EVAL_SEED,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
    address: str | None = None,
) -> list[Path]:
    """Trains and evaluates each config into its run folder, ``workers`` at a time (default: one per
    core) locally, or on Ray (a local instance, or the cluster at ``address``). A folder that holds
    an evaluated run of the same config is skipped, and one killed with a checkpoint resumes; a
    folder that holds another config is refused. Shows jobs done out of jobs. Returns the run
    folders; ``SweepError`` after all jobs ran if some failed."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, actual value: {backend!r}")
    ray = _import_ray() if backend == "ray" else None
    jobs = {run: _with_absolute_fork(config) for run, config in jobs.items()}
    pending = {}
    for run, config in jobs.items():
        folder = RunFolder(run)
        if folder.is_used():
            if folder.read_config() != config:
                raise RunError(f"{run} holds a run of another config; choose a new folder")
            if folder.eval_file.is_file():
                continue
        pending[run] = config
    arguments = [(dataclasses.asdict(config), str(run.resolve()), episodes, eval_seed) for run, config in pending.items()]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(pending), desc="sweep", disable=not progress)
    if ray is not None:
        outcomes = _run_on_ray(ray, arguments, address, bar)
    else:
        outcomes = _run_locally(arguments, workers or min(len(arguments), os.cpu_count() or 1) or 1, bar)
    bar.close()
    by_path = {str(run.resolve()): run for run in pending}
    failures = {by_path[out]: error for out, error in outcomes if error is not None}
    if failures:
        raise SweepError(failures, len(jobs))
    return list(jobs)


def _with_absolute_fork(config: TrainConfig) -> TrainConfig:
    """``config`` with its ``fork_from`` made absolute: each job works in a folder of its own."""
    if config.fork_from is None:
        return config
    return dataclasses.replace(config, fork_from=str(Path(config.fork_from).resolve()))


def _run_locally(jobs, workers: int, bar: tqdm) -> list[tuple[str, str | None]]:
    outcomes = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        def stop_workers():  # SIGTERM: each writes a checkpoint at its next rollout and ends
            for process in list(pool._processes.values()):  # noqa: SLF001 (the executor has no public kill)
                process.terminate()

        with _workers_end_with(stop_workers):
            for future in as_completed([pool.submit(_job, *job) for job in jobs]):
                outcomes.append(future.result())
                bar.update()
    return outcomes


@contextlib.contextmanager
def _workers_end_with(stop_workers: Callable[[], None]):
    """A sweep stopped by SIGTERM or Ctrl-C stops its workers too (``stop_workers``), so none trains on
    unseen (and holds its run folder's lock); their checkpoints let the sweep run again resume them."""
    received: list[int] = []

    def exit_on_sigterm(signum, frame):
        received.append(signum)
        raise SystemExit(128 + signum)

    handles_sigterm = threading.current_thread() is threading.main_thread()
    if handles_sigterm:
        previous = signal.signal(signal.SIGTERM, exit_on_sigterm)
    try:
        yield
    except BaseException:
        stop_workers()
        if received:  # Ray's wait turns the handler's exit into SystemExit(1): exit with the signal's status
            raise SystemExit(128 + received[0]) from None
        raise
    finally:
        if handles_sigterm:
            signal.signal(signal.SIGTERM, previous)


def _run_on_ray(ray, jobs, address: str | None, bar: tqdm) -> list[tuple[str, str | None]]:
    if not ray.is_initialized():
        ray.init(address=address)
    # a job whose worker process dies (a lost node, out of memory) is retried, from its checkpoint
    remote_job = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(_job)
    waiting, outcomes = [remote_job.remote(*job) for job in jobs], []

    def stop_workers():  # a cancelled job gets a Ctrl-C: it writes a checkpoint at its next rollout and ends
        for job in waiting:
            ray.cancel(job)
        ray.wait(waiting, num_returns=len(waiting), timeout=RAY_STOP_SECONDS)

    with _workers_end_with(stop_workers):
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            outcomes.append(ray.get(done[0]))
            bar.update()
    return outcomes


def _import_ray():
    try:
        import ray
    except ImportError as error:
        raise RunError("--backend ray needs Ray: pip install 'opcost_gym[ray]'") from error
    return ray
