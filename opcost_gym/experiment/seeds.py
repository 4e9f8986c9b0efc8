"""Statistics over seeds, as rliable computes them for RL results.

* ``over_seeds``: one metric's mean with a 95% bootstrap interval over seeds, its interquartile
  mean, and the lowest and highest seed.
* ``interval_text``: that interval as table text, "n/a" for one seed.
* ``seeded_bootstrap``: seeds rliable's resampling, which draws from numpy's global generator
  whatever ``random_state`` it is given, and puts that generator back after.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator, Sequence

import numpy as np

__all__ = ["over_seeds", "interval_text", "seeded_bootstrap", "BOOTSTRAP_REPS"]

BOOTSTRAP_REPS = 2000


@contextmanager
def seeded_bootstrap(seed: int = 0) -> Iterator[None]:
    global_state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(global_state)


def over_seeds(values: Sequence[float], reps: int = BOOTSTRAP_REPS, seed: int = 0) -> dict[str, float | int | None]:
    """``values`` holds one number per seed (a run's evaluation mean). Returns ``seeds``, ``mean``,
    ``low`` and ``high`` (rliable's percentile bootstrap over seeds, 95%; ``None`` for one seed,
    which has no spread), ``iqm`` (the interquartile mean: the mean of the middle half), ``min`` and
    ``max``. The bootstrap is seeded with ``seed``, so a table is reproducible, and leaves numpy's
    global generator as it found it."""
    from rliable import library, metrics

    scores = np.asarray(values, dtype=float).reshape(-1, 1)  # (seeds, one task)
    if scores.size == 0 or not np.isfinite(scores).all():
        raise ValueError(f"values must hold a finite number per seed, actual value: {list(values)!r}")
    stats: dict[str, float | int | None] = {
        "seeds": len(scores), "mean": float(scores.mean()), "low": None, "high": None,
        "iqm": float(metrics.aggregate_iqm(scores)), "min": float(scores.min()), "max": float(scores.max()),
    }
    if len(scores) > 1:
        with seeded_bootstrap(seed):
            _, intervals = library.get_interval_estimates(
                {"runs": scores}, lambda x: np.array([metrics.aggregate_mean(x)]), reps=reps)
        stats["low"], stats["high"] = (float(bound) for bound in intervals["runs"][:, 0])
    return stats


def interval_text(stats: dict[str, float | int | None], spec: str = ".2f") -> str:
    """``"low, high"`` of ``over_seeds``'s interval, each formatted with ``spec``; ``"n/a"`` for one seed."""
    if stats["low"] is None:
        return "n/a"
    return f"{stats['low']:{spec}}, {stats['high']:{spec}}"
