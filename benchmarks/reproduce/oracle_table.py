"""What each reference gate keeps of the actors it was played on, one row per frontier folder and rate:
the runs as trained, then each gate played (``opcost frontier``), as ``success (worst seed) · energy
per success`` (the return where the env has no success flag), and what the hindsight gate and the
runs' own gate add over a coin on the same actors (the latter only where the coin ran within 0.05 of
the runs' own rate: blank for a held base, which always observes), and the share of the hindsight
gate's gain that the foreseen-error gate keeps (where the hindsight gate gains at all).

    python benchmarks/reproduce/oracle_table.py benchmarks/results/dynamic_obstacles_seeds/frontier_forks/*/
    python benchmarks/reproduce/oracle_table.py F_50k F_150k F_300k --plot by_length.png --labels 50k 150k 300k

``--plot`` draws each gate's mean over seeds (95% interval) across the frontiers in the order given,
for instance a setting's forks of growing length. A folder without a ``frontier.json`` (a frontier still running) is left out and named on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from opcost_gym.experiment.plots import plt, save_figure

RATE_MATCH = 0.05  # the runs' own gate is judged against the coin only at about the rate it ran at
GATES = ("coin", "periodic", "foreseen", "foreseen-lookahead", "hindsight-kl", "hindsight-latent", "expected-kl",
         "foreseen-expected", "lookahead", "lookahead-own")


def metric_of(row: dict) -> str:
    return row.get("metric", "success")  # frontiers of before the return-only envs have success alone


def cell(row: dict | None) -> str:
    if row is None:
        return ""
    value = row[metric_of(row)]
    energy = "" if row["energy_per_success"] is None else f" · {row['energy_per_success']:.0f}"
    return f"{value['mean']:.2f} ({value['min']:.2f}){energy}"


def gain(row: dict | None, coin: dict | None) -> str:
    if row is None or coin is None:
        return ""
    metric = metric_of(row)
    return f"{row[metric]['mean'] - coin[metric]['mean']:+.2f}"


def share(row: dict | None, coin: dict | None, oracle: dict | None) -> str:
    if row is None or coin is None or oracle is None:
        return ""
    metric = metric_of(row)
    bound = oracle[metric]["mean"] - coin[metric]["mean"]
    return f"{(row[metric]['mean'] - coin[metric]['mean']) / bound:.0%}" if bound > 0 else ""


def rows_of(folder: Path, rows: list[dict], gates: list[str]) -> list[str]:
    trained = rows[0]  # the runs' own evaluations ("always observe" in frontiers of before the learned gates)
    own = trained.get("prediction_rate_by_steps") or trained["prediction_rate"]["mean"]
    lines = []
    for place in dict.fromkeys(row["setting"] for row in rows if row["gate"] in GATES):
        played = {row["gate"]: row for row in rows if row["setting"] == place and row["gate"] in GATES}
        first = next(iter(played.values()))
        rate = first.get("prediction_rate_by_steps")
        comparable = abs((rate or first["prediction_rate"]["mean"]) - own) <= RATE_MATCH
        coin, oracle = played.get("coin"), played.get("hindsight-kl")
        lines.append(f"| {folder.name} | {place} ({'n/a' if rate is None else f'{rate:.2f}'}) | {cell(trained)} | "
                     + " | ".join(cell(played.get(gate)) for gate in gates)
                     + f" | {gain(trained, coin) if comparable else ''} | {gain(oracle, coin)}"
                     + f" | {share(played.get('foreseen'), coin, oracle)} |")
    return lines


def plot(frontiers: dict[Path, list[dict]], labels: list[str], gates: list[str], path: Path, title: str) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    metric = "success"
    x = list(range(len(frontiers)))
    for name in ("as trained", *gates):
        points = []
        for rows in frontiers.values():
            row = rows[0] if name == "as trained" else next((r for r in rows if r["gate"] == name), None)
            metric = "success" if row is None else metric_of(row)
            points.append(None if row is None else row[metric])
        shown = [(i, p) for i, p in zip(x, points) if p is not None]
        means = [p["mean"] for _, p in shown]
        errors = [[m - p["low"] for m, (_, p) in zip(means, shown)], [p["high"] - m for m, (_, p) in zip(means, shown)]]
        ax.errorbar([i for i, _ in shown], means, yerr=errors, marker="o", capsize=3, label=name)
    ax.set_xticks(x, labels)
    ax.set_ylabel(f"{metric.replace('_ext', '')}, mean over seeds (95% interval)")
    ax.set_title(title, fontsize=10)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("frontiers", nargs="+", type=Path, help="frontier folders (opcost frontier --out)")
    parser.add_argument("--plot", type=Path, help="also draw the gates across the frontiers, in the order given")
    parser.add_argument("--labels", nargs="+", help="the frontiers' labels on the figure (default: their names)")
    parser.add_argument("--title", default="", help="the figure's title")
    args = parser.parse_args()
    if args.labels and len(args.labels) != len(args.frontiers):
        sys.exit(f"--labels needs one label per frontier: {len(args.frontiers)}, actual value: {len(args.labels)}")
    done = [folder for folder in args.frontiers if (folder / "frontier.json").is_file()]
    for folder in sorted(set(args.frontiers) - set(done)):
        print(f"left out (no frontier.json): {folder}", file=sys.stderr)
    if not done:
        sys.exit("no frontier folder with a frontier.json")
    frontiers = {folder: json.loads((folder / "frontier.json").read_text())["rows"] for folder in done}
    gates = [gate for gate in GATES if any(row["gate"] == gate for rows in frontiers.values() for row in rows)]
    print("| frontier | rate played (by steps) | as trained | " + " | ".join(gates)
          + " | as trained over the coin | hindsight-kl over the coin | foreseen's share of that |")
    print("|---" * (len(gates) + 6) + "|")
    for folder, rows in frontiers.items():
        print("\n".join(rows_of(folder, rows, gates)))
    if args.plot:
        if len(done) < len(args.frontiers):
            sys.exit("--plot needs every frontier finished")
        print(f"wrote {plot(frontiers, args.labels or [f.name for f in done], gates, args.plot, args.title)}")


if __name__ == "__main__":
    main()
