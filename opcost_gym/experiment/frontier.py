"""The reference gates' frontier: what each gate keeps of a trained actor and predictor at each rate.

* ``gate_frontier``: plays every reference gate (``opcost_gym.sb3.gates``) at every rate on each
  given run's model, on the same episodes, into an ``eval.json`` and a ``traces.csv`` (each step's
  decision and the env's facts, as ``opcost eval`` writes) per cell; then tabulates them over
  the runs (``frontier.md``, ``frontier.json``) and draws success against prediction rate
  (``frontier.png``), with the runs' own evaluations and any learned-gate forks beside them.
* ``energy_per_success``: an evaluation's energy per successful episode.
* ``own_rate``: the rate a run's evaluation predicted at, the fair rate for the gates played on it.
* ``over_seed_runs``: a setting's evaluations summarised over its seed runs, as a frontier row holds them.

Cells are laid out as ``OUT/<gate>/rate<r>/<run name>/eval.json`` (``OUT/<gate>/own-rate/...`` at each
run's own rate); a cell already evaluated is not played again, so a stopped frontier picks up where it was.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from opcost_gym.envs import family_of
from opcost_gym.experiment.config import make_env
from opcost_gym.experiment.evaluation import EVAL_SEED, summarize, write_traces
from opcost_gym.experiment.plots import frontier
from opcost_gym.experiment.run_folder import RunError, RunFolder, write_atomic
from opcost_gym.experiment.seeds import over_seeds
from opcost_gym.experiment.training import load_model
from opcost_gym.pathways import first_predicting
from opcost_gym.sb3.gates import (DEFAULT_GATES, GATE_NAMES, CoinGate, ExpectedErrorGate, ForeseenErrorGate,
                                  HindsightGate, LookaheadGate, PeriodicGate, RankedGate, fit_foreseen_error, play)

__all__ = ["gate_frontier", "energy_per_success", "own_rate", "over_seed_runs", "DEFAULT_RATES"]

DEFAULT_RATES = (0.25, 0.5, 0.75, 0.9)
DEFAULT_FIT = {"episodes": 100, "rounds": 2}  # of a foreseen-error head: fit_foreseen_error's defaults


def energy_per_success(report: dict[str, Any]) -> float | None:
    """The energy of all of an evaluation's episodes over its successful ones (``None`` with none): a
    saving that fails more episodes is no saving."""
    episodes = report["per_episode"]
    successes = sum(e["success"] or 0.0 for e in episodes)
    return sum(e["energy"] for e in episodes) / successes if successes else None


class _StepFacts(gym.Wrapper):
    """Records the facts of the env's family before and after each step, for the cell's traces."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.facts = family_of(env).facts
        self.rows: list[dict[str, Any]] = []

    def step(self, action):
        before = self.facts(self.env)
        result = self.env.step(action)
        self.rows.append({**before, **{f"next_{key}": value for key, value in self.facts(self.env).items()}})
        return result


def _env_of(run: RunFolder) -> gym.Env:
    """One env of the run, without the ``RandomGate`` of a coin-trained run: the gate played chooses."""
    config = run.read_config()
    return make_env(config, random_gate=False, **family_of(config.env_id).trace_kwargs)


def _fit_of(gate: str, fit: dict[str, int]) -> dict[str, int] | None:
    """What a cell's gate was fitted with: ``fit`` for a foreseen-error gate, nothing for the others."""
    return fit if gate.startswith("foreseen") else None


def _check_fit(cell: RunFolder, gate: str, fit: dict[str, int]) -> None:
    """``RunError`` where an evaluated cell's gate was fitted otherwise than ``fit`` asks (a cell of
    before the fit was recorded took the defaults)."""
    wanted = _fit_of(gate, fit)
    if wanted is None:
        return
    recorded = cell.read_eval().get("fit", DEFAULT_FIT)
    if recorded != wanted:
        raise RunError(f"{cell.path} was fitted with {recorded}, not {wanted}: give another out folder")


def own_rate(run: RunFolder) -> float:
    """The rate a run's evaluation predicted at, over all its steps: the rate to play the reference
    gates at on that run's model, for the fair comparison."""
    rate = summarize(run.read_eval()["per_episode"])["prediction_rate_by_steps"]
    if not 0 < rate < 1:
        raise ValueError(f"{run.path} predicted on {rate:g} of its steps: its own rate must be in (0, 1), give rates")
    return rate


def _gate(name: str, rate: float, model, run: RunFolder, cell: RunFolder, seed: int, played: gym.Env,
          fit: dict[str, int]):
    if name == "coin":
        return CoinGate(rate)
    if name == "periodic":
        return PeriodicGate(rate)
    if name == "learned-ranked":
        return RankedGate(model.policy, rate, first_predicting(played.get_wrapper_attr("pathways")))
    if name.startswith("hindsight-"):
        return HindsightGate(rate, name.removeprefix("hindsight-"))
    if name.startswith("expected-"):
        return ExpectedErrorGate(played, rate, score=name.removeprefix("expected-"), seed=seed)
    if name.startswith("lookahead"):
        return LookaheadGate(played, rate, continuation="own" if name == "lookahead-own" else "coin", seed=seed)
    env = _env_of(run)  # fitted afresh, even over a gate.pt of a cell stopped before its eval.json: its fit is unknown
    target = name.removeprefix("foreseen-") if name != "foreseen" else "realised"
    gate = ForeseenErrorGate(fit_foreseen_error(model, env, rate, seed=seed, target=target, **fit), rate)
    env.close()
    cell.path.mkdir(parents=True, exist_ok=True)
    gate.save(cell.gate_file)
    return gate


def _report(episodes: list[dict[str, Any]], env_id: str, gate: str, rate: float, seed: int) -> dict[str, Any]:
    rows = [{**{k: v for k, v in e.items() if k != "observed"}, "ticks": e["steps"],
             "op_counts": {"observe": e["steps"] - e["predicted"], "predict": e["predicted"]}} for e in episodes]
    report = {"env_id": env_id, "gate": gate, "rate": rate, "seed": seed, **summarize(rows), "per_episode": rows}
    report["energy_per_success"] = energy_per_success(report)
    return report


def gate_frontier(runs: list[Path], out: Path, rates=DEFAULT_RATES, gates=DEFAULT_GATES, episodes: int = 100,
                  seed: int = EVAL_SEED, learned: dict[str, list[Path]] | None = None, title: str = "",
                  fit_episodes: int = DEFAULT_FIT["episodes"], fit_rounds: int = DEFAULT_FIT["rounds"],
                  at_own_rate: bool = False) -> dict[str, Any]:
    """Plays each gate of ``gates`` at each of ``rates`` on each run's model (the runs are seeds of one
    setting: bases, or forks), and with ``at_own_rate`` at each run's ``own_rate`` too, ``episodes``
    episodes reset with ``seed + i``, and writes ``out/frontier.md``,
    ``frontier.json`` and ``frontier.png``. A foreseen-error gate's head is fitted over ``fit_rounds``
    rounds of ``fit_episodes`` episodes (``fit_foreseen_error``), recorded in its cells. ``learned``
    maps a name to the seed runs of each of its settings' folders (each a folder of evaluated seed
    runs, e.g. a budget's forks), drawn and tabulated from their ``eval.json``. Returns the table's rows."""
    if not runs:
        raise ValueError("runs must name at least one evaluated run folder")
    unknown = [name for name in gates if name not in GATE_NAMES]
    if unknown:
        raise ValueError(f"gates must be among {GATE_NAMES}, actual value: {unknown}")
    if (not rates and not at_own_rate) or any(not 0 < rate < 1 for rate in rates):
        raise ValueError(f"rates must be prediction rates in (0, 1), actual value: {list(rates)}")
    for name, value in (("episodes", episodes), ("fit_episodes", fit_episodes), ("fit_rounds", fit_rounds)):
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, actual value: {value!r}")
    fit = {"episodes": fit_episodes, "rounds": fit_rounds}
    folders = [RunFolder(run) for run in runs]
    for folder in folders:
        folder.read_eval()  # the run's own point; RunError if it was never evaluated
    env_ids = sorted({folder.read_config().env_id for folder in folders})
    if len(env_ids) > 1:
        raise ValueError(f"runs must be seeds of one env, actual env ids: {env_ids}")
    out = Path(out)
    owns = {folder.path: own_rate(folder) for folder in folders} if at_own_rate else {}
    places = {f"rate{rate:g}": rate for rate in rates} | ({"own-rate": None} if at_own_rate else {})
    cells = [(gate, place, folder) for gate in gates for place in places for folder in folders]
    models: dict[Path, Any] = {}
    for gate, place, folder in tqdm(cells, desc="frontier", unit="cell"):
        rate = owns[folder.path] if places[place] is None else places[place]
        cell = RunFolder(out / gate / place / folder.path.name)
        if cell.eval_file.is_file():
            _check_fit(cell, gate, fit)
            continue
        model = models.setdefault(folder.path, load_model(folder))
        config = folder.read_config()
        env = _StepFacts(_env_of(folder))
        played = play(model, env, _gate(gate, rate, model, folder, cell, config.seed, env.env, fit), episodes, seed=seed)
        env.close()
        cell.path.mkdir(parents=True, exist_ok=True)
        steps = [{"episode": i, "step": t, "observed": observed}
                 for i, episode in enumerate(played) for t, observed in enumerate(episode["observed"])]
        write_traces(cell.traces_file, [{**step, **facts} for step, facts in zip(steps, env.rows, strict=True)])
        report = _report(played, config.env_id, gate, rate, seed)
        if _fit_of(gate, fit) is not None:
            report["fit"] = fit
        cell.write_eval(report)

    methods = {"as trained": [[folder.path for folder in folders]]}  # a held base: always observe
    methods.update({gate: [[out / gate / place / f.path.name for f in folders] for place in places] for gate in gates})
    for name, settings in (learned or {}).items():
        methods[name] = [sorted(p for p in Path(setting).iterdir() if RunFolder(p).eval_file.is_file())
                         for setting in settings]
        if not all(methods[name]):
            raise RunError(f"{name}: every setting folder must hold evaluated seed runs")
    rows = _rows(methods)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "frontier.md", _table(rows).encode())
    write_atomic(out / "frontier.json", json.dumps({"rows": rows}, indent=2).encode())
    frontier(methods, out / "frontier.png", metric=rows[0]["metric"], title=title)
    return {"rows": rows}


def over_seed_runs(seed_runs: list[Path]) -> dict[str, Any]:
    """The evaluations of a setting's seed runs: ``over_seeds`` of their prediction rates and of their
    ``metric`` (success, or the extrinsic return of an env without a success flag), the mean over seeds
    of the rate over all steps, of steps an episode and of energy per successful episode (``None``
    where a seed lacks it), and each seed's ``metric`` (``per_seed``)."""
    reports = [RunFolder(run).read_eval() for run in seed_runs]
    energies = [energy_per_success(report) for report in reports]
    metric = "success" if all("success" in report for report in reports) else "return_ext"
    return {
        "runs": [str(run) for run in seed_runs],
        "prediction_rate": over_seeds([r["prediction_rate"]["mean"] for r in reports]),
        "prediction_rate_by_steps": (None if any("prediction_rate_by_steps" not in r for r in reports)
                                     else float(np.mean([r["prediction_rate_by_steps"] for r in reports]))),
        "metric": metric,
        metric: over_seeds([r[metric]["mean"] for r in reports]),
        "per_seed": [r[metric]["mean"] for r in reports],
        "steps": float(np.mean([r["steps"]["mean"] for r in reports])),
        "energy_per_success": None if None in energies else float(np.mean(energies)),
    }


def _rows(methods: dict[str, list[list[Path]]]) -> list[dict[str, Any]]:
    return [{"gate": name, "setting": str(Path(seed_runs[0]).parent.name), **over_seed_runs(seed_runs)}
            for name, settings in methods.items() for seed_runs in settings]


def _table(rows: list[dict[str, Any]]) -> str:
    label = "success" if rows[0]["metric"] == "success" else "return"
    lines = ["Each cell: the mean over seeds [95% bootstrap interval] · worst to best seed. Prediction rate: the",
             "episodes' mean, and over all steps (the rate a threshold or a budget holds). Energy per successful",
             "episode: each seed's energy over its successful episodes, averaged over seeds.", "",
             f"| gate | setting | seeds | prediction rate | by steps | {label} | energy per success | {label} per seed |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        rate, success = row["prediction_rate"], row[row["metric"]]
        interval = "" if success["low"] is None else f" [{success['low']:.2f}, {success['high']:.2f}]"
        energy = "n/a" if row["energy_per_success"] is None else f"{row['energy_per_success']:.1f}"
        per_seed = ", ".join(f"{value:.2f}" for value in row["per_seed"])
        by_steps = "n/a" if row["prediction_rate_by_steps"] is None else f"{row['prediction_rate_by_steps']:.2f}"
        lines.append(f"| {row['gate']} | {row['setting']} | {success['seeds']} | {rate['mean']:.2f} | {by_steps} | "
                     f"{success['mean']:.2f}{interval} · {success['min']:.2f} to {success['max']:.2f} | {energy} | "
                     f"{per_seed} |")
    return "\n".join(lines) + "\n"
