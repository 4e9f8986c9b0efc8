"""Kill rate of the last ``mutmut run`` (``make mutants``), per mutated module and in all.

Reads mutmut's results from ``mutants/``, classified as mutmut does; the kill rate counts a timeout
(a mutant that made the suite hang) as killed, over the mutants that were killed, timed out or
survived.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

from mutmut.stats import status_by_exit_code


def tally(meta: Path) -> Counter:
    statuses = Counter(status_by_exit_code[code] for code in json.loads(meta.read_text())["exit_code_by_key"].values())
    killed = statuses.pop("killed", 0) + statuses.pop("timeout", 0)
    return Counter(killed=killed, survived=statuses.pop("survived", 0), other=sum(statuses.values()))


def main(root: Path = Path("mutants")) -> int:
    metas = sorted(root.rglob("*.py.meta"))
    if not metas:
        print(f"no mutmut results under {root}/: run `make mutants` first", file=sys.stderr)
        return 2
    total = Counter()
    print(f"{'module':<32} {'mutants':>8} {'killed':>7} {'survived':>9} {'kill rate':>10}")
    for meta in metas:
        counts = tally(meta)
        total += counts
        checked = counts["killed"] + counts["survived"]
        if checked:
            name = str(meta.relative_to(root)).removesuffix(".meta")
            print(f"{name:<32} {checked:>8} {counts['killed']:>7} {counts['survived']:>9} {counts['killed'] / checked:>10.1%}")
    checked = total["killed"] + total["survived"]
    print(f"{'all':<32} {checked:>8} {total['killed']:>7} {total['survived']:>9} {total['killed'] / checked:>10.1%}")
    if total["other"]:
        print(f"not counted: {total['other']} not checked yet, without tests or skipped (`mutmut results`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
