"""What each reference gate keeps of the actors it was played on, one row per frontier folder and rate:
the runs as trained, then each gate played (``opcost frontier``), as ``success (worst seed) · energy
per success`` (the return where the env has no success flag), and what the hindsight gate and the
runs' own gate add over a coin on the same actors.

    python benchmarks/reproduce/oracle_table.py benchmarks/results/dynamic_obstacles_seeds/frontier_forks/*/

A folder without a ``frontier.json`` (a frontier still running) is left out and named on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

GATES = ("coin", "periodic", "foreseen", "hindsight-kl", "hindsight-latent", "expected-kl", "foreseen-expected")


def cell(row: dict | None) -> str:
    if row is None:
        return ""
    value = row[row.get("metric", "success")]
    energy = "" if row["energy_per_success"] is None else f" · {row['energy_per_success']:.0f}"
    return f"{value['mean']:.2f} ({value['min']:.2f}){energy}"


def gain(row: dict | None, coin: dict | None) -> str:
    if row is None or coin is None:
        return ""
    metric = row.get("metric", "success")
    return f"{row[metric]['mean'] - coin[metric]['mean']:+.2f}"


def rows_of(folder: Path, gates: list[str]) -> list[str]:
    rows = json.loads((folder / "frontier.json").read_text())["rows"]
    trained = rows[0]  # the runs' own evaluations ("always observe" in frontiers of before the learned gates)
    lines = []
    for place in dict.fromkeys(row["setting"] for row in rows if row["gate"] in GATES):
        played = {row["gate"]: row for row in rows if row["setting"] == place and row["gate"] in GATES}
        rate = next(iter(played.values())).get("prediction_rate_by_steps")
        coin, oracle = played.get("coin"), played.get("hindsight-kl")
        lines.append(f"| {folder.name} | {place} ({'n/a' if rate is None else f'{rate:.2f}'}) | {cell(trained)} | "
                     + " | ".join(cell(played.get(gate)) for gate in gates)
                     + f" | {gain(trained, coin)} | {gain(oracle, coin)} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("frontiers", nargs="+", type=Path, help="frontier folders (opcost frontier --out)")
    args = parser.parse_args()
    done = [folder for folder in args.frontiers if (folder / "frontier.json").is_file()]
    for folder in sorted(set(args.frontiers) - set(done)):
        print(f"left out (no frontier.json): {folder}", file=sys.stderr)
    if not done:
        sys.exit("no frontier folder with a frontier.json")
    gates = [gate for gate in GATES
             if any(row["gate"] == gate for folder in done
                    for row in json.loads((folder / "frontier.json").read_text())["rows"])]
    print("| frontier | rate played (by steps) | as trained | " + " | ".join(gates)
          + " | as trained over the coin | hindsight-kl over the coin |")
    print("|---" * (len(gates) + 5) + "|")
    for folder in done:
        print("\n".join(rows_of(folder, gates)))


if __name__ == "__main__":
    main()
