"""Figures like the paper's, drawn from run folders and their traces.

* ``learning_curves``: extrinsic return, success and prediction rate and ``lam`` over training, a
  line per run in a colour of its own (paper 3.3, 3.5, 3.7).
* ``prediction_rate_by_fact``: a trace fact (the distance to the nearest obstacle, the monsters in
  view) when observing vs predicting, and the prediction rate by its value (3.2).
* ``mean_frames``: the mean screen when observing vs predicting, where the env's family keeps one (3.8).
* ``plot_runs``: every figure that the given runs have data for, with their env family's own
  (``EnvFamily.figure_facts`` and ``figures``: the episode paths on a grid, 3.6).
* ``frontier`` and ``performance_profile``: methods compared over seeds, from each seed's
  ``eval.json``: the trade-off each method's settings reach, and the distribution of seeds' scores.
"""

from __future__ import annotations

import csv
import functools
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from opcost_gym.envs import family_of  # noqa: E402
from opcost_gym.envs.family import OBSERVE_COLOUR, PREDICT_COLOUR  # noqa: E402
from opcost_gym.experiment.config import make_env  # noqa: E402
from opcost_gym.experiment.evaluation import prediction_rate_by, read_traces  # noqa: E402
from opcost_gym.experiment.run_folder import RunError, RunFolder  # noqa: E402
from opcost_gym.experiment.seeds import BOOTSTRAP_REPS, over_seeds, seeded_bootstrap  # noqa: E402
from opcost_gym.sb3.callbacks import CONSTRAINTS  # noqa: E402

__all__ = ["learning_curves", "prediction_rate_by_fact", "mean_frames", "plot_runs", "frontier",
           "frontier_points", "performance_profile", "save_figure", "family_figure", "DPI"]

DPI = 100


def _progress_rows(run: Path) -> list[dict[str, float]]:
    rows = []
    for path in RunFolder(run).progress_files():
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                rows.append({key: float(value) for key, value in row.items() if value not in ("", None)})
    if not rows:
        raise RunError(f"{run} has no progress.csv: it has not trained a rollout yet")
    return sorted(rows, key=lambda row: row["time/total_timesteps"])


def save_figure(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _objective(config) -> str:
    tuned = [f"{name.replace('_', ' ')} {getattr(config, name):g}" for name in CONSTRAINTS
             if getattr(config, name) is not None]
    return f"λ tuned to {tuned[0]}" if tuned else f"λ={config.lam:g}"


def learning_curves(runs: list[Path], path: Path) -> Path:
    """Return, success rate, prediction rate and ``lam`` over training steps, one line per run (a
    colour each, named in the legend); dotted
    lines mark where a curriculum run moved to its next stage. The ``lam`` panel shows when the bonus
    came on and, where dual ascent tunes it, how it settled."""
    panels = [
        ("opcost/episode_return_ext", "extrinsic return"),
        ("rollout/success_rate", "success rate"),
        ("opcost/prediction_rate", "prediction rate"),
        ("opcost/lam", "λ"),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4))
    palette = plt.get_cmap("tab10").colors  # a colour of its own for each run (and a dash style past ten)
    for index, run in enumerate(runs):
        config = RunFolder(run).read_config()
        rows = _progress_rows(run)
        colour, style = palette[index % 10], ("-", "--", "-.", ":")[index // 10 % 4]
        label = f"{run.name}: {_objective(config)}, seed {config.seed}, {config.algo}"
        for ax, (key, _) in zip(axes, panels):
            points = [(row["time/total_timesteps"], row[key]) for row in rows if key in row]
            if points:
                x, y = zip(*points)
                ax.plot(x, y, color=colour, linestyle=style, label=label)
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
    return save_figure(fig, path)


def prediction_rate_by_fact(run: Path, path: Path, fact: str) -> Path:
    """Histogram of a trace ``fact`` (e.g. ``obstacle_distance``) in the state each step observed or
    predicted (the state after it), and the prediction rate at each value (with the number of steps
    there)."""
    rows = [row for row in read_traces(run) if row.get(f"next_{fact}") is not None]
    if not rows:
        raise RunError(f"{run}'s traces record no {fact}: run `opcost eval {run}` again")
    value = np.array([row[f"next_{fact}"] for row in rows])
    observed = np.array([row["observed"] for row in rows], dtype=bool)
    bins = np.arange(value.min(), value.max() + 2) - 0.5
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    top.hist([value[observed], value[~observed]], bins=bins, color=[OBSERVE_COLOUR, PREDICT_COLOUR],
             label=["observe", "predict"])
    top.set_ylabel("steps")
    top.legend()
    by_value = prediction_rate_by(rows, lambda row: row[f"next_{fact}"])
    bottom.bar(list(by_value), [g["prediction_rate"] for g in by_value.values()], color=PREDICT_COLOUR)
    for v, g in by_value.items():
        bottom.text(v, g["prediction_rate"] + 0.02, str(g["steps"]), ha="center", fontsize=8)
    bottom.set_ylim(0, 1.1)
    bottom.set_ylabel("prediction rate")
    bottom.set_title(f"prediction rate by {fact} (above each bar: steps there)", fontsize=9)
    bottom.set_xlabel(f"{fact.replace('_', ' ')} in the state observed or predicted")
    fig.tight_layout()
    return save_figure(fig, path)


def mean_frames(run: Path, path: Path) -> Path:
    """The mean screen over steps that observed, beside the mean over steps that predicted."""
    frames_path = RunFolder(run).frames_file
    if not frames_path.is_file():
        raise RunError(f"{run} has no {frames_path.name}: its env keeps no screen, or it has not been evaluated")
    data = np.load(frames_path)
    frames, observed = data["frames"].astype(float), data["observed"].astype(bool)
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.5))
    for ax, mask, title in ((axes[0], observed, "observe"), (axes[1], ~observed, "predict")):
        ax.axis("off")
        if mask.any():
            ax.imshow(frames[mask].mean(axis=0).astype(np.uint8))
        ax.set_title(f"{title}: mean of {int(mask.sum())} frames")
    fig.tight_layout()
    return save_figure(fig, path)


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
        family = family_of(RunFolder(run).read_config().env_id)
        figures = [(fact, functools.partial(prediction_rate_by_fact, fact=fact)) for fact in family.figure_facts]
        figures += [(figure.__name__, functools.partial(family_figure, figure=figure)) for figure in family.figures]
        for name, figure in [*figures, ("mean_frames", mean_frames)]:
            try:
                written.append(figure(run, out / f"{run.name}_{name}.png"))
            except RunError:  # the run's traces lack this figure's data
                continue
    return written, notes


def family_figure(run: Path, path: Path, figure) -> Path:
    """Draws one of the env family's own figures (``EnvFamily.figures``) from the run's traces,
    ``eval.json`` and an env of it; ``RunError`` where the traces lack its data."""
    folder = RunFolder(run)
    env = make_env(folder.read_config(), render_mode="rgb_array")
    try:
        fig = figure(read_traces(run), folder.read_eval(), env)
    finally:
        env.close()
    if fig is None:
        raise RunError(f"{run}'s traces lack the data of {figure.__name__}: run `opcost eval {run}` again")
    return save_figure(fig, path)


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
    crowded = len(points) > 6  # then the legend goes beside the axes, off the lines
    fig, ax = plt.subplots(figsize=(10, 4.5) if crowded else (7, 4.5))
    colours = plt.get_cmap("tab20").colors  # a colour and a marker of its own for each of up to 20 lines
    for index, (name, method_points) in enumerate(points.items()):
        x = [p["mean"] for p, _ in method_points]
        y = [s["mean"] for _, s in method_points]
        ax.errorbar(x, y, xerr=np.array([_error(p) for p, _ in method_points]).T,
                    yerr=np.array([_error(s) for _, s in method_points]).T, capsize=3,
                    color=colours[(2 * index) % 20 + (2 * index) // 20 % 2], marker="osD^vP"[index % 6],
                    label=f"{name} ({len(methods[name][0])} seeds)")
    ax.set_xlabel("prediction rate (mean over seeds, 95% interval)")
    ax.set_ylabel(f"{metric.replace('_', ' ')} (mean over seeds, 95% interval)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, **({"loc": "center left", "bbox_to_anchor": (1.01, 0.5)} if crowded else {}))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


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
    return save_figure(fig, path)
