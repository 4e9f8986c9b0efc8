"""Figures like the paper's, drawn from run folders and their traces.

* ``learning_curves``: extrinsic return, success and prediction rate and ``lam`` over training, a
  line per run coloured by ``lam`` (paper 3.3, 3.5, 3.7).
* ``obstacle_distance``: distance to the nearest obstacle when observing vs predicting, and the
  prediction rate by distance (3.2).
* ``episode_paths``: episode paths on the rendered grid, cells coloured observe / predict / both (3.6).
* ``mean_frames``: the mean ViZDoom frame when observing vs predicting (3.8).
* ``plot_runs``: every figure that the given runs have data for.
* ``frontier`` and ``performance_profile``: methods compared over seeds, from each seed's
  ``eval.json``: the trade-off each method's settings reach, and the distribution of seeds' scores.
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
from opcost_gym.experiment.seeds import BOOTSTRAP_REPS, over_seeds, seeded_bootstrap  # noqa: E402
from opcost_gym.sb3.callbacks import CONSTRAINTS  # noqa: E402

__all__ = ["learning_curves", "obstacle_distance", "episode_paths", "mean_frames", "plot_runs", "frontier",
           "frontier_points", "performance_profile", "DPI"]

DPI = 100
OBSERVE_COLOUR, PREDICT_COLOUR, BOTH_COLOUR = "#d62728", "#1f77b4", "#e377c2"


def _progress_rows(run: Path) -> list[dict[str, float]]:
    rows = []
    for path in RunFolder(run).progress_files():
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


def _seed_means(runs: list[Path], metric: str) -> np.ndarray:
    """Each run's evaluation mean of ``metric``; ``RunError`` for a run not evaluated."""
    return np.array([RunFolder(run).read_eval()[metric]["mean"] for run in runs])


def _error(stats: dict) -> list[float]:
    return [0.0, 0.0] if stats["low"] is None else [stats["mean"] - stats["low"], stats["high"] - stats["mean"]]


def frontier_points(methods: dict[str, list[list[Path]]], metric: str = "success") -> dict[str, list[tuple[dict, dict]]]:
    """For each method, a point per setting in order of prediction rate: ``over_seeds`` of the seeds'
    prediction rates and of their ``metric``. ``methods`` maps a method's name to its settings, each
    the run folders of its seeds."""
    if not methods or any(not settings or not all(settings) for settings in methods.values()):
        raise ValueError("methods must map each name to settings, each a non-empty list of seed runs")
    return {name: sorted(((over_seeds(_seed_means(runs, "prediction_rate")), over_seeds(_seed_means(runs, metric)))
                          for runs in settings), key=lambda point: point[0]["mean"])
            for name, settings in methods.items()}


def frontier(methods: dict[str, list[list[Path]]], path: Path, metric: str = "success", title: str = "") -> Path:
    """The trade-off each method reaches (``frontier_points``): a point per setting at its mean
    prediction rate (x) and mean ``metric`` (y) over seeds, with 95% bootstrap intervals over seeds on
    both axes, and a line per method through its settings."""
    points = frontier_points(methods, metric)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, method_points in points.items():
        x = [p["mean"] for p, _ in method_points]
        y = [s["mean"] for _, s in method_points]
        ax.errorbar(x, y, xerr=np.array([_error(p) for p, _ in method_points]).T,
                    yerr=np.array([_error(s) for _, s in method_points]).T, marker="o", capsize=3,
                    label=f"{name} ({len(methods[name][0])} seeds)")
    ax.set_xlabel("prediction rate (mean over seeds, 95% interval)")
    ax.set_ylabel(f"{metric.replace('_', ' ')} (mean over seeds, 95% interval)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def performance_profile(methods: dict[str, list[Path]], path: Path, metric: str = "success", title: str = "",
                        linestyles: dict[str, str] | None = None) -> Path:
    """rliable's performance profile: for each method (its seed runs), the fraction of seeds whose
    mean ``metric`` exceeds each threshold, with 95% bootstrap bands; ``linestyles`` by method name
    (solid by default)."""
    from rliable import library, plot_utils

    if not methods or not all(methods.values()):
        raise ValueError("methods must map each name to a non-empty list of seed runs")
    scores = {name: _seed_means(runs, metric).reshape(-1, 1) for name, runs in methods.items()}
    low = min(float(s.min()) for s in scores.values())
    high = max(float(s.max()) for s in scores.values())
    thresholds = np.linspace(min(low, 0.0), high, 101)
    with seeded_bootstrap():
        profiles, bands = library.create_performance_profile(scores, thresholds, reps=BOOTSTRAP_REPS)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_utils.plot_performance_profiles(profiles, thresholds, performance_profile_cis=bands, ax=ax,
                                         linestyles={name: (linestyles or {}).get(name, "-") for name in profiles},
                                         xlabel=f"{metric.replace('_', ' ')} threshold τ",
                                         ylabel="fraction of seeds above τ")
    ax.legend(ax.get_lines(), list(profiles), fontsize=8)  # the lines, drawn in the order of the methods
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
