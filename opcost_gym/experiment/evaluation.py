"""Evaluating a trained run into ``eval.json`` and per-step traces.

* ``evaluate``: plays episodes with fixed seeds and writes ``eval.json``, ``traces.csv`` and, for
  pixel envs, ``frames.npz``.
* ``episode_steps``: plays one episode of a model, step by step.
* ``summarize``: per-episode rows to the ``eval.json`` summary (means with 95% intervals).
* ``energy_units``: the episodes' energy per episode and per success in the report's units and in
  the policy's measured multiply-adds.
* ``read_traces``, ``write_traces`` and ``prediction_rate_by``: a run's trace rows, and their prediction rate grouped by
  a fact (the env's family, ``opcost_gym.envs.family``, says what a row records about the env).
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Iterator

import gymnasium as gym
import numpy as np

from opcost_gym.envs import family_of
from opcost_gym.experiment.config import make_env, own_energies
from opcost_gym.experiment.run_folder import RunError, RunFolder
from opcost_gym.experiment.training import load_model
from opcost_gym.experiment.video import decision_frame, write_video
from opcost_gym.sb3 import OpCostPolicy
from opcost_gym.sb3.costs import policy_energies
from opcost_gym.wrappers import (EPISODE_KEY, OBSERVED_KEY, OP_KEY, REWARD_EXT_KEY, REWARD_OPS_KEY, TICKS_KEY,
                                 episode_success)

__all__ = ["evaluate", "episode_steps", "summarize", "read_traces", "write_traces", "prediction_rate_by", "FRAME_EVERY",
           "EVAL_SEED", "energy_units"]

FRAME_EVERY = 4
"""A pixel env's trace keeps every ``FRAME_EVERY``-th screen."""
EVAL_SEED = 10_000
"""Evaluation episode ``i`` is reset with ``EVAL_SEED + i``: seeds that training (``seed + i`` per env) does not use."""


def _interval(values: list[float], low: float = 0.0, high: float = math.inf) -> dict[str, float]:
    """The mean with a normal 95% interval, kept inside ``[low, high]``, the quantity's own range."""
    values_array = np.asarray(values, dtype=float)
    mean = float(values_array.mean())
    half = 1.96 * float(values_array.std(ddof=1)) / math.sqrt(len(values_array)) if len(values_array) > 1 else 0.0
    return {"mean": mean, "low": max(low, mean - half), "high": min(high, mean + half)}


def _wilson(successes: list[float]) -> dict[str, float]:
    n, rate = len(successes), float(np.mean(successes))
    centre = (rate + 1.96**2 / (2 * n)) / (1 + 1.96**2 / n)
    half = 1.96 * math.sqrt(rate * (1 - rate) / n + 1.96**2 / (4 * n * n)) / (1 + 1.96**2 / n)
    return {"mean": rate, "low": max(0.0, centre - half), "high": min(1.0, centre + half)}


def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over episodes with 95% intervals (Wilson's for the success rate, normal for the rest) of
    success, extrinsic return, prediction rate, energy, ticks, steps and each pathway's count, and
    ``prediction_rate_by_steps``: the predicted steps over all steps, which weighs long episodes
    more than the episode mean does. A step is one gate decision: the observation at reset is always
    observed and counts in neither."""
    summary: dict[str, Any] = {"episodes": len(episodes)}
    for key in ("success", "return_ext", "prediction_rate", "energy", "ticks", "steps"):
        if all(episode.get(key) is not None for episode in episodes):
            values = [float(episode[key]) for episode in episodes]
            if key == "success":
                summary[key] = _wilson(values)
            elif key == "return_ext":
                summary[key] = _interval(values, -math.inf)
            else:
                summary[key] = _interval(values, high=1.0 if key == "prediction_rate" else math.inf)
    steps = sum(episode["steps"] for episode in episodes)
    summary["prediction_rate_by_steps"] = sum(e["prediction_rate"] * e["steps"] for e in episodes) / steps
    summary["op_counts"] = {name: _interval([e["op_counts"][name] for e in episodes]) for name in episodes[0]["op_counts"]}
    return summary


def _env_action(action) -> int | float | str:
    """A step's env action for its trace row: the number of a one-dimensional action, else its entries
    joined by spaces (a float action's rounded to 4 decimals)."""
    values = np.asarray(action).ravel()[1:]
    if np.issubdtype(values.dtype, np.floating):
        values = values.round(4)
    return values.item() if len(values) == 1 else " ".join(str(v) for v in values.tolist())


def episode_steps(model, env: gym.Env, seed: int, deterministic: bool = True) -> Iterator[tuple[dict, Any, dict]]:
    """Plays one episode of a recurrent SB3 ``model`` on ``env`` reset with ``seed``, yielding for each
    step the facts of its env family before it, the action and the step's info."""
    facts_of = family_of(env).facts
    obs, _ = env.reset(seed=seed)
    state, start, done = None, np.ones(1, dtype=bool), False
    while not done:
        action, state = model.predict(obs, state, start, deterministic=deterministic)
        facts = facts_of(env)
        obs, _, terminated, truncated, info = env.step(action)
        start, done = np.zeros(1, dtype=bool), terminated or truncated
        yield facts, action, info


def evaluate(run: Path, episodes: int = 100, seed: int = EVAL_SEED, deterministic: bool = False, video: int = 0,
             video_format: str = "mp4") -> dict[str, Any]:
    """Plays ``episodes`` episodes of the run's model (episode ``i`` reset with ``seed + i``) and writes
    ``eval.json``, ``traces.csv`` (one row per step, with the facts of the env's family), where the
    family keeps a screen ``frames.npz`` and, with
    ``video``, the first ``video`` episodes as ``episodes.mp4`` (``video_format="gif"``, or without
    ffmpeg: ``episodes.gif``), a frame per step (``opcost_gym.experiment.video``).

    Actions are sampled from the policy as trained (the model's random generators seeded with
    ``seed``), or with ``deterministic`` the likeliest of each head: an argmax gate is another gate,
    one that observes whenever observing is the likelier choice."""
    if episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, actual value: {episodes!r}")
    if not 0 <= video <= episodes:
        raise ValueError(f"video must be an integer in [0, episodes], actual value: {video!r}")
    run = RunFolder(run)
    config = run.read_config()
    if run.is_training():
        raise RunError(f"{run} is still training: evaluate it once it has finished (its eval.json would be "
                       "that of a checkpoint)")
    model = load_model(run)
    model.set_random_seed(seed)
    family = family_of(config.env_id)
    env = make_env(config, **family.trace_kwargs, **({"render_mode": "rgb_array"} if video else {}))
    pathways = env.get_wrapper_attr("pathways")
    pathway_names = [p.name for p in pathways]
    rows: list[dict[str, Any]] = []
    frames, frame_observed, frame_rows = [], [], []
    video_frames: list[np.ndarray] = []
    results = []
    for episode in range(episodes):
        return_ext, info, decisions, ticks = 0.0, {}, [], []
        for step, (facts, action, info) in enumerate(episode_steps(model, env, seed + episode, deterministic)):
            if episode < video:
                decisions.append(bool(info[OBSERVED_KEY]))
                ticks.append(int(info[TICKS_KEY]))
                video_frames.append(decision_frame(*family.draw(env), decisions, ticks))
            return_ext += info[REWARD_EXT_KEY]
            next_facts = {f"next_{key}": value for key, value in family.facts(env).items()}
            rows.append({
                "episode": episode, "step": step, **facts,
                "op": info[OP_KEY], "pathway": pathway_names[info[OP_KEY]], "observed": int(info[OBSERVED_KEY]),
                "action": _env_action(action), "reward_ext": info[REWARD_EXT_KEY], "reward_ops": info[REWARD_OPS_KEY],
                **next_facts,
            })
            if family.screen is not None and step % FRAME_EVERY == 0:
                frames.append(family.screen(env))
                frame_observed.append(int(info[OBSERVED_KEY]))
                frame_rows.append(len(rows) - 1)
        summary = info[EPISODE_KEY]
        results.append({
            "success": episode_success(info),
            "return_ext": return_ext,
            "prediction_rate": summary["prediction_rate"],
            "energy": summary["energy"],
            "ticks": summary["ticks"],
            "steps": summary["steps"],
            "op_counts": summary["op_counts"],
        })
    env.close()

    report = {"env_id": config.env_id, "model_steps": model.num_timesteps, "seed": seed, "deterministic": deterministic,
              **summarize(results), "energy_units": energy_units(model, config, pathways, results), "per_episode": results}
    run.write_eval(report)
    write_traces(run.traces_file, rows)
    if frames:
        np.savez_compressed(run.frames_file, frames=np.stack(frames), observed=np.array(frame_observed),
                            trace_row=np.array(frame_rows))
    if video_frames:
        write_video(video_frames, run.video_stem, video_format=video_format)
    return report


def energy_units(model, config, pathways, episodes: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The episodes' energy in the env's own units (``report``: the report's, observe ``k`` and
    predict 1, on the paper's envs) and, for an ``OpCostPolicy``, in its ``measured`` multiply-adds (of
    the run's ``pathways``) per
    step in units of the predictor's: each pathway's energy, the energy per episode and per successful
    episode (per unit of return where the env has no success, and the return is positive)."""
    units = {"report": own_energies(config)}
    if isinstance(model.policy, OpCostPolicy):
        units["measured"] = policy_energies(model.policy, pathways)
    report = {}
    for name, per_pathway in units.items():
        energies = [sum(n * per_pathway[p] for p, n in episode["op_counts"].items()) for episode in episodes]
        report[name] = {"per_pathway": per_pathway, "per_episode": _interval(energies)}
        if all(episode["success"] is not None for episode in episodes):
            successes = sum(episode["success"] for episode in episodes)
            report[name]["per_success"] = sum(energies) / successes if successes else None
        else:
            gained = sum(episode["return_ext"] for episode in episodes)
            report[name]["per_return"] = sum(energies) / gained if gained > 0 else None
    return report


def write_traces(path: Path, rows: list[dict[str, Any]]) -> None:
    """Writes trace rows to ``path`` as CSV, a column for every key any row has."""
    fields = list(dict.fromkeys(key for row in rows for key in row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def prediction_rate_by(rows: list[dict[str, Any]], group: Callable[[dict[str, Any]], Any]) -> dict[Any, dict]:
    """Trace rows grouped by ``group(row)``, in sorted order: each group's step count and the
    fraction of its steps that did not observe."""
    groups: dict[Any, list[int]] = defaultdict(list)
    for row in rows:
        groups[group(row)].append(row["observed"])
    return {key: {"steps": len(observed), "prediction_rate": 1.0 - float(np.mean(observed))}
            for key, observed in sorted(groups.items())}


def read_traces(run: Path) -> list[dict[str, Any]]:
    """The rows of a run's ``traces.csv``, numbers parsed; ``RunError`` if there is none."""
    path = RunFolder(run).traces_file
    if not path.is_file():
        raise RunError(f"{run} has no {path.name}: run `opcost eval {run}` first")
    with open(path, newline="") as f:
        return [{key: _number(value) for key, value in row.items()} for row in csv.DictReader(f)]


def _number(text: str):
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text
