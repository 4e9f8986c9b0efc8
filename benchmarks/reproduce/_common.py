"""What the reproduction scripts share: running a list of experiments, turning their evaluations into
rows of ``benchmarks/RESULTS.md``, and the success-vs-prediction-rate frontier figure.

Each script trains into ``benchmarks/results/<env>/<experiment>/``. A run folder that already holds a
``model.zip`` is not trained again, nor one with an ``eval.json`` evaluated again (delete them to
redo that step), so a script can be re-run to add experiments and re-tabulate.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from opcost_gym.experiment import RunFolder, TrainConfig, evaluate, learning_curves, plot_runs, run_jobs  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results"
RESULTS_MD = Path(__file__).resolve().parents[1] / "RESULTS.md"
EVAL_SEED = 10_000


@dataclass
class Experiment:
    """One row of the table: a method, its training config and the paper's figure beside it."""

    name: str
    method: str
    config: TrainConfig
    paper: str


def lam_experiments(base: TrainConfig, lams: list[float], paper: str, method: str = "OpCostPPO",
                    series: str = "opcost") -> list[Experiment]:
    """The two-stream agent at ``lam = 0`` (no bonus ever) and at each ``lam`` (bonus as ``base`` says),
    named ``<series>_lam<lam>``, or ``<series>_<cost_form>_lam<lam>`` for a ``cost_form`` other than
    the paper's bonus (``lam = 0`` is the same run in every form, and keeps its name)."""
    bonus = base.cost_form == "bonus"
    lam_series = series if bonus else f"{series}_{base.cost_form}"
    lam_method = method if bonus else f"{method}, {base.cost_form} form"
    lam0 = dataclasses.replace(base, lam=0.0, bonus_after=None, cost_form="bonus")
    return [Experiment(f"{series}_lam0", method, lam0, paper)] + [
        Experiment(f"{lam_series}_lam{lam:g}", lam_method, dataclasses.replace(base, lam=lam), paper) for lam in lams
    ]


def write_analysis(env_slug: str, experiments: list[Experiment], analyse, filename: str) -> None:
    """``analyse(run)`` of every experiment's run folder, merged into ``results/<env>/<filename>``
    (earlier experiments stay, as in ``rows.json``)."""
    path = RESULTS / env_slug / filename
    analysis = json.loads(path.read_text()) if path.is_file() else {}
    analysis.update({e.name: analyse(RESULTS / env_slug / e.name) for e in experiments})
    path.write_text(json.dumps(analysis, indent=2))


def run_experiments(env_slug: str, experiments: list[Experiment], episodes: int) -> list[dict]:
    """Trains the experiments not trained yet (two at a time), evaluates those not evaluated yet on
    ``episodes`` episodes with fixed seeds, writes their figures, merges their rows into the env's
    ``rows.json`` (earlier experiments stay), and rebuilds ``RESULTS.md``. Returns all the env's rows."""
    folder = RESULTS / env_slug
    pending = {folder / e.name: e.config for e in experiments if not RunFolder(folder / e.name).model_file.is_file()}
    if pending:
        run_jobs(pending, episodes=episodes, eval_seed=EVAL_SEED, workers=2)
    rows_file = folder / "rows.json"
    rows = {row["run"]: row for row in json.loads(rows_file.read_text())} if rows_file.is_file() else {}
    for experiment in experiments:
        run = folder / experiment.name
        if run not in pending and not RunFolder(run).eval_file.is_file():
            evaluate(run, episodes=episodes, seed=EVAL_SEED)
        plot_runs([run], run / "figures")
        row = result_row(run, experiment)
        rows[row["run"]] = row
    rows_file.write_text(json.dumps(list(rows.values()), indent=2))
    (folder / "figures").mkdir(exist_ok=True)
    series = defaultdict(list)  # "<series>_lam<lam>..." runs, by series
    for row in rows.values():
        name = Path(row["run"]).name
        if "_lam" in name:
            series[name.split("_lam")[0]].append(folder / name)
    for prefix, runs in series.items():
        name = "learning_curves.png" if prefix == "opcost" else f"learning_curves_{prefix}.png"
        learning_curves(sorted(runs), folder / "figures" / name)
    frontier(list(rows.values()), folder / "figures" / "frontier.png")
    write_results_md()
    return list(rows.values())


def result_row(run: Path, experiment: Experiment) -> dict:
    report = RunFolder(run).read_eval()
    summary = RunFolder(run).read_summary()
    config = experiment.config
    observe_energy = float(config.k)  # the default observe pathway's energy
    saved = [1 - e["energy"] / (observe_energy * e["steps"]) for e in report["per_episode"]]
    return {
        "env": config.env_id,
        "method": experiment.method,
        "lam": config.lam,
        "success": report.get("success"),
        "return_ext": report["return_ext"],
        "prediction_rate": report["prediction_rate"],
        "energy_saved": float(np.mean(saved)),
        "episodes": report["episodes"],
        "steps": summary["num_timesteps"],
        "bonus_switched_at": summary["bonus_switched_at"],
        "stages_passed_at": summary.get("stages_passed_at"),
        "seed": config.seed,
        "train_minutes": summary["train_seconds"] / 60,
        "command": "python " + " ".join(shlex.quote(a) for a in [_script()] + sys.argv[1:]),
        "paper": experiment.paper,
        "run": str(run.relative_to(RESULTS.parent)),
    }


def _script() -> str:
    return str(Path(sys.argv[0]).resolve().relative_to(RESULTS.parents[1]))


MARKERS = {"OpCostPPO": "o", "RecurrentPPO": "s", "random gate": "^"}


def frontier(rows: list[dict], path: Path) -> None:
    """Success (or return) against prediction rate, a point per experiment, named in the legend."""
    metric = "success" if all(row["success"] for row in rows) else "return_ext"
    fig, ax = plt.subplots(figsize=(9, 4.5))
    colours = plt.cm.tab20(np.linspace(0, 1, max(len(rows), 2)))
    for row, colour in zip(rows, colours):
        value = row[metric]
        marker = next((m for prefix, m in MARKERS.items() if row["method"].startswith(prefix)), "D")
        marker = "D" if "asynchronous" in row["method"] else marker
        ax.errorbar(row["prediction_rate"]["mean"], value["mean"],
                    yerr=[[max(0.0, value["mean"] - value["low"])], [max(0.0, value["high"] - value["mean"])]],
                    fmt=marker, color=colour, capsize=3, label=f"{row['method']}, λ={row['lam']:g}")
    ax.set_xlabel("prediction rate")
    ax.set_ylabel("success rate" if metric == "success" else "extrinsic return")
    ax.set_xlim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.set_title(rows[0]["env"], fontsize=9)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _cell(value: dict | None) -> str:
    return "–" if value is None else f"{value['mean']:.2f} [{value['low']:.2f}, {value['high']:.2f}]"


def write_results_md() -> None:
    """Rebuilds the table from every ``rows.json`` under ``benchmarks/results``, keeping the text
    above the table's marker."""
    marker = "<!-- table -->"
    head = RESULTS_MD.read_text().split(marker)[0] if RESULTS_MD.is_file() else "# Results\n\n"
    lines = [
        "| env | method | λ | success | extrinsic return | prediction rate | energy saved | steps | seed | train min | command | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    commands: dict[str, int] = {}
    for rows_file in sorted(RESULTS.glob("*/rows.json")):
        for row in json.loads(rows_file.read_text()):
            number = commands.setdefault(row["command"], len(commands) + 1)
            lines.append(
                f"| {row['env'].removeprefix('OpCost-')} | {row['method']} | {row['lam']:g} | {_cell(row['success'])} | "
                f"{_cell(row['return_ext'])} | {_cell(row['prediction_rate'])} | {row['energy_saved']:.2f} | "
                f"{row['steps']} | {row.get('seed', 0)} | {row['train_minutes']:.1f} | [{number}] | {row['paper']} |"
            )
    runs = "\n".join(f"{number}. `{command}`" for command, number in commands.items())
    RESULTS_MD.write_text(f"{head}{marker}\n" + "\n".join(lines) + f"\n\nCommands (run from the repository root):\n\n{runs}\n")
