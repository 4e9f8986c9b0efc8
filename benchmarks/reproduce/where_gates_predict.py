"""Where each gate predicts: the prediction rate by a fact of the state each step perceived (by default
the distance to the nearest obstacle), pooled over the seeds of a setting, for the learned gate (the
runs' own ``traces.csv``, from ``opcost eval``) and the reference gates of its frontier (the cells'
``traces.csv``, from ``opcost frontier``).

    python benchmarks/reproduce/where_gates_predict.py SETTING FRONTIER --rate 0.75 --out FIGURE.png

SETTING is a folder of seed runs, FRONTIER the ``opcost frontier`` folder of those runs. Prints a table
(the prediction rate and the steps at each value) and draws a line per gate.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from opcost_gym.experiment import prediction_rate_by, read_traces  # noqa: E402


def pooled(runs: list[Path], fact: str, limit: int) -> dict:
    rows = [row for run in runs for row in read_traces(run) if row.get(fact) is not None]
    return prediction_rate_by(rows, lambda row: min(int(row[fact]), limit))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("setting", type=Path)
    parser.add_argument("frontier", type=Path)
    parser.add_argument("--rate", type=float, required=True, help="the frontier rate to compare with")
    parser.add_argument("--fact", default="next_obstacle_distance")
    parser.add_argument("--limit", type=int, default=6, help="values above this are pooled with it")
    parser.add_argument("--gates", nargs="+", default=["coin", "foreseen", "hindsight-kl"])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    seeds = sorted(p for p in args.setting.glob("seed*") if (p / "traces.csv").is_file())
    lines = {"learned gate": pooled(seeds, args.fact, args.limit)}
    for gate in args.gates:
        cells = [args.frontier / gate / f"rate{args.rate:g}" / seed.name for seed in seeds]
        lines[gate] = pooled(cells, args.fact, args.limit)
    values = sorted({value for line in lines.values() for value in line})
    print(f"{args.fact} (>= {args.limit} pooled), {len(seeds)} seeds: prediction rate (steps):\n")
    print("| gate | " + " | ".join(f"{v}{'+' if v == args.limit else ''}" for v in values) + " |")
    print("|---|" + "---|" * len(values))
    for name, line in lines.items():
        cells = [f"{line[v]['prediction_rate']:.2f} ({line[v]['steps']})" if v in line else "" for v in values]
        print(f"| {name} | " + " | ".join(cells) + " |")
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, line in lines.items():
        ax.plot(list(line), [g["prediction_rate"] for g in line.values()], marker="o", label=name)
    ax.set_xticks(values, [f"{v}{'+' if v == args.limit else ''}" for v in values])
    ax.set_xlabel(args.fact.replace("next_", "").replace("_", " ") + " in the state perceived")
    ax.set_ylabel("prediction rate")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"{args.setting.name}: where each gate predicts ({len(seeds)} seeds pooled)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
