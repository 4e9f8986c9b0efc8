"""Figures like the paper's, drawn from run folders and their traces.

* ``learning_curves``: extrinsic return, success and prediction rate and ``lam`` over training, a
  line per run coloured by ``lam`` (paper 3.3, 3.5, 3.7).
* ``obstacle_distance``: distance to the nearest obstacle when observing vs predicting, and the
  prediction rate by distance (3.2).
* ``episode_paths``: episode paths on the rendered grid, cells coloured observe / predict / both (3.6).
* ``mean_frames``: the mean ViZDoom frame when observing vs predicting (3.8).
* ``plot_runs``: every figure that the given runs have data for.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from opcost_gym.experiment.config import make_env  # noqa: E402
from opcost_gym.experiment.evaluation import prediction_rate_by, read_traces  # noqa: E402
from opcost_gym.experiment.run_folder import RunError, RunFolder  # noqa: E402
from opcost_gym.sb3.callbacks import CONSTRAINTS  # noqa: E402

__all__ = ["learning_curves", "obstacle_distance", "episode_paths", "mean_frames", "plot_runs", "DPI"]

DPI = 100
OBSERVE_COLOUR, PREDICT_COLOUR, BOTH_COLOUR = "#d62728", "#1f77b4", "#e377c2"


def _progress_rows(run: Path) -> list[dict[str, float]]:
    rows = []
    for path in sorted(run.glob("progress*.csv"), key=lambda p: (p.name != "progress.csv", p.name)):
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                rows.append({key: float(value) for key, value in row.items() if value not in ("", None)})
    if not rows:
        raise RunError(f"{run} has no progress.csv: it has not trained a rollout yet")
    return sorted(rows, key=lambda row: row["time/total_timesteps"])


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _objective(config) -> str:
    tuned = [f"{name.replace('_', ' ')} {getattr(config, name):g}" for name in CONSTRAINTS
             if getattr(config, name) is not None]
    return f"λ tuned to {tuned[0]}" if tuned else f"λ={config.lam:g}"


def learning_curves(runs: list[Path], path: Path) -> Path:
    """Return, success rate, prediction rate and ``lam`` over training steps, one line per run; dotted
    lines mark where a curriculum run moved to its next stage. The ``lam`` panel shows when the bonus
    came on and, where dual ascent tunes it, how it settled."""
    panels = [
        ("opcost/episode_return_ext", "extrinsic return"),
        ("rollout/success_rate", "success rate"),
        ("opcost/prediction_rate", "prediction rate"),
        ("opcost/lam", "λ"),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4))
    objectives = {run: _objective(RunFolder(run).read_config()) for run in runs}
    kinds = sorted(set(objectives.values()))  # one colour per objective, shared by its seeds
    palette = dict(zip(kinds, plt.cm.viridis(np.linspace(0, 0.9, len(kinds)))))
    for run in runs:
        config = RunFolder(run).read_config()
        rows = _progress_rows(run)
        colour = palette[objectives[run]]
        label = f"{run.name}: {objectives[run]}, seed {config.seed}, {config.algo}"
        for ax, (key, _) in zip(axes, panels):
            points = [(row["time/total_timesteps"], row[key]) for row in rows if key in row]
            if points:
                x, y = zip(*points)
                ax.plot(x, y, color=colour, label=label)
            for step in RunFolder(run).stages_passed():
                ax.axvline(step, color=colour, linestyle=":", linewidth=1)
    for ax, (_, title) in zip(axes, panels):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        ax.grid(alpha=0.3)
    axes[2].set_ylim(0, 1)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def obstacle_distance(run: Path, path: Path) -> Path:
    """Histogram of the distance to the nearest obstacle in the state each step observed or predicted
    (the state after it), and the prediction rate at each distance (with the number of steps there)."""
    rows = [row for row in read_traces(run) if row.get("obstacle_distance") is not None]
    if not rows:
        raise RunError(f"{run}'s traces record no obstacle distance: it is not a Dynamic-Obstacles run")
    if "next_obstacle_distance" not in rows[0]:
        raise RunError(f"{run}'s traces predate the state after each step: run `opcost eval {run}` again")
    distance = np.array([row["next_obstacle_distance"] for row in rows])
    observed = np.array([row["observed"] for row in rows], dtype=bool)
    bins = np.arange(distance.min(), distance.max() + 2) - 0.5
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    top.hist([distance[observed], distance[~observed]], bins=bins, color=[OBSERVE_COLOUR, PREDICT_COLOUR],
             label=["observe", "predict"])
    top.set_ylabel("steps")
    top.legend()
    by_distance = prediction_rate_by(rows, lambda row: row["next_obstacle_distance"])
    bottom.bar(list(by_distance), [g["prediction_rate"] for g in by_distance.values()], color=PREDICT_COLOUR)
    for d, g in by_distance.items():
        bottom.text(d, g["prediction_rate"] + 0.02, str(g["steps"]), ha="center", fontsize=8)
    bottom.set_ylim(0, 1.1)
    bottom.set_ylabel("prediction rate")
    bottom.set_title("prediction rate by distance (above each bar: steps at that distance)", fontsize=9)
    bottom.set_xlabel("distance to the nearest obstacle in the state observed or predicted (cells)")
    fig.tight_layout()
    return _save(fig, path)


def episode_paths(run: Path, path: Path, episodes: int = 8) -> Path:
    """The first ``episodes`` evaluation episodes on the rendered grid at their start; each visited
    cell coloured by the decisions made there: observe, predict, or both."""
    rows = [row for row in read_traces(run) if row.get("x") is not None]
    if not rows:
        raise RunError(f"{run}'s traces record no grid positions: it is not a MiniGrid run")
    report = RunFolder(run).read_eval()
    config = RunFolder(run).read_config()
    env = make_env(config, render_mode="rgb_array")
    shown = sorted({row["episode"] for row in rows})[:episodes]
    columns = min(4, len(shown))
    fig, axes = plt.subplots((len(shown) + columns - 1) // columns, columns, figsize=(4 * columns, 4 * ((len(shown) + columns - 1) // columns)), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, episode in zip(axes.flat, shown):
        env.reset(seed=report["seed"] + episode)
        frame = env.render()
        tile = frame.shape[0] // env.unwrapped.height
        ax.imshow(frame)
        decisions: dict[tuple[int, int], set[int]] = defaultdict(set)
        steps = [row for row in rows if row["episode"] == episode]
        for row in steps:
            decisions[(row["x"], row["y"])].add(row["observed"])
        for (x, y), kinds in decisions.items():
            colour = BOTH_COLOUR if len(kinds) == 2 else OBSERVE_COLOUR if 1 in kinds else PREDICT_COLOUR
            ax.add_patch(plt.Rectangle((x * tile, y * tile), tile, tile, color=colour, alpha=0.55))
        rate = 1 - np.mean([row["observed"] for row in steps])
        ax.set_title(f"episode {episode}: {len(steps)} steps, predicts {rate:.0%}", fontsize=9)
    env.close()
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.55) for c in (OBSERVE_COLOUR, PREDICT_COLOUR, BOTH_COLOUR)]
    fig.legend(handles, ["observe", "predict", "both"], loc="lower center", ncol=3)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save(fig, path)


def mean_frames(run: Path, path: Path) -> Path:
    """The mean screen over steps that observed, beside the mean over steps that predicted."""
    frames_path = RunFolder(run).frames_file
    if not frames_path.is_file():
        raise RunError(f"{run} has no {frames_path.name}: it is not a pixel run, or has not been evaluated")
    data = np.load(frames_path)
    frames, observed = data["frames"].astype(float), data["observed"].astype(bool)
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.5))
    for ax, mask, title in ((axes[0], observed, "observe"), (axes[1], ~observed, "predict")):
        ax.axis("off")
        if mask.any():
            ax.imshow(frames[mask].mean(axis=0).astype(np.uint8))
        ax.set_title(f"{title}: mean of {int(mask.sum())} frames")
    fig.tight_layout()
    return _save(fig, path)


def plot_runs(runs: list[Path], out: Path) -> tuple[list[Path], list[str]]:
    """Writes every figure the runs have data for into ``out``. Returns the figures' paths and a
    note for each run whose traces are missing (it has not been evaluated)."""
    for run in runs:
        RunFolder(run).read_config()  # a missing or corrupted run folder fails before anything is written
    out.mkdir(parents=True, exist_ok=True)
    written = [learning_curves(runs, out / "learning_curves.png")]
    notes = []
    for run in runs:
        if not RunFolder(run).eval_file.is_file():
            notes.append(f"{run} has no eval.json: run `opcost eval {run}` for its trace figures")
            continue
        for figure in (obstacle_distance, episode_paths, mean_frames):
            try:
                written.append(figure(run, out / f"{run.name}_{figure.__name__}.png"))
            except RunError:  # the figure is for another kind of env
                continue
    return written, notes
