"""Perception pathways and their costs.

A pathway is one way for the agent to produce its next hidden state. It costs env ticks
(``time_cost``: a fixed count, or a ``UniformTicks`` or ``CategoricalTicks`` distribution drawn on
every step) and energy (``energy_cost``); an observing pathway delivers the real observation.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np

from opcost_gym.views import View

__all__ = ["Pathway", "UniformTicks", "CategoricalTicks", "default_pathways", "first_observing", "first_predicting",
           "COST_FORMS", "ops_rewards"]

COST_FORMS = ("bonus", "charge", "penalty")


@dataclass(frozen=True)
class UniformTicks:
    """A time cost drawn uniformly from the integers ``low`` to ``high``, both included.

    Examples:
        >>> UniformTicks(1, 3).support
        (1, 2, 3)
    """

    low: int
    high: int

    def __post_init__(self):
        if not (_is_integer(self.low) and _is_integer(self.high)) or not 1 <= self.low <= self.high:
            raise ValueError(f"UniformTicks needs integers 1 <= low <= high, actual values: {self.low!r}, {self.high!r}")

    @property
    def support(self) -> tuple[int, ...]:
        return tuple(range(int(self.low), int(self.high) + 1))

    def sample(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.low, self.high, endpoint=True))


@dataclass(frozen=True)
class CategoricalTicks:
    """A time cost of ``ticks[i]`` with probability ``probs[i]``.

    Examples:
        >>> CategoricalTicks(ticks=(1, 4), probs=(0.75, 0.25)).support
        (1, 4)
    """

    ticks: tuple[int, ...]
    probs: tuple[float, ...]

    def __post_init__(self):
        ticks, probs = tuple(self.ticks), tuple(float(p) for p in self.probs)
        if not ticks or len(ticks) != len(probs):
            raise ValueError(f"CategoricalTicks needs one probability per tick count and at least one, actual: "
                             f"{len(ticks)} tick counts, {len(probs)} probabilities")
        if not all(_is_integer(t) and t >= 1 for t in ticks) or len(set(ticks)) != len(ticks):
            raise ValueError(f"CategoricalTicks ticks must be distinct integers >= 1, actual value: {ticks!r}")
        if not all(math.isfinite(p) and p >= 0 for p in probs) or not math.isclose(sum(probs), 1.0, abs_tol=1e-9):
            raise ValueError(f"CategoricalTicks probs must be >= 0 and sum to 1, actual value: {probs!r}")
        object.__setattr__(self, "ticks", tuple(int(t) for t in ticks))
        object.__setattr__(self, "probs", probs)

    @property
    def support(self) -> tuple[int, ...]:
        return tuple(sorted(t for t, p in zip(self.ticks, self.probs) if p > 0))

    def sample(self, rng: np.random.Generator) -> int:
        return self.ticks[int(rng.choice(len(self.ticks), p=self.probs))]


TickDistribution = Union[UniformTicks, CategoricalTicks]


@dataclass(frozen=True)
class Pathway:
    """One perception pathway.

    Args:
        name: A short label, unique among the wrapper's pathways.
        time_cost: Env ticks that pass while the pathway runs: an integer >= 1, or a
            ``UniformTicks`` or ``CategoricalTicks`` drawn each time the pathway runs.
        energy_cost: Energy the pathway spends, a finite float >= 0.
        observes: Whether the pathway delivers the real observation.
        view: For an observing pathway, what it sees of the observation (``opcost_gym.views``:
            a downscaled, cropped or noisy copy), delivered into a key named after the pathway;
            ``None``: the whole observation.

    Examples:
        >>> Pathway("observe", time_cost=3, energy_cost=3.0, observes=True)
        Pathway(name='observe', time_cost=3, energy_cost=3.0, observes=True, view=None)
    """

    name: str
    time_cost: int | TickDistribution
    energy_cost: float
    observes: bool
    view: View | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Pathway name must be a non-empty str, actual value: {self.name!r}")
        random = isinstance(self.time_cost, (UniformTicks, CategoricalTicks))
        if not random and (not _is_integer(self.time_cost) or self.time_cost < 1):
            raise ValueError(f"Pathway {self.name!r}: time_cost must be an integer >= 1, a UniformTicks or a "
                             f"CategoricalTicks, actual value: {self.time_cost!r}")
        try:
            energy = float(self.energy_cost)
        except (TypeError, ValueError):
            energy = math.nan
        if math.isnan(energy) or math.isinf(energy) or energy < 0:
            raise ValueError(
                f"Pathway {self.name!r}: energy_cost must be a finite float >= 0, actual value: {self.energy_cost!r}"
            )
        if not isinstance(self.observes, bool):
            raise TypeError(f"Pathway {self.name!r}: observes must be a bool, actual value: {self.observes!r}")
        if self.view is not None and not (self.observes and isinstance(self.view, View)):
            raise ValueError(f"Pathway {self.name!r}: view must be an opcost_gym.views.View of an observing pathway, "
                             f"actual value: {self.view!r}")
        if not random:
            object.__setattr__(self, "time_cost", int(self.time_cost))
        object.__setattr__(self, "energy_cost", energy)

    @property
    def random_time(self) -> bool:
        """Whether the time cost is drawn on every run."""
        return not isinstance(self.time_cost, int)

    @property
    def max_ticks(self) -> int:
        """The most ticks one run can take."""
        return self.time_cost.support[-1] if self.random_time else self.time_cost


def _is_integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def default_pathways(k: int = 2, asynchronous: bool = False) -> tuple[Pathway, Pathway]:
    """The paper's two pathways: ``observe`` (energy ``k``) and ``predict`` (energy 1).

    Observing takes ``k`` ticks when ``asynchronous``, else one tick, as in the paper's experiments.
    """
    if not _is_integer(k) or k < 1:
        raise ValueError(f"k must be an integer >= 1, actual value: {k!r}")
    k = int(k)
    return (
        Pathway("observe", time_cost=k if asynchronous else 1, energy_cost=float(k), observes=True),
        Pathway("predict", time_cost=1, energy_cost=1.0, observes=False),
    )


def first_observing(pathways: Sequence[Pathway]) -> int:
    """The index of the first observing pathway: the one a reset reports, a held gate holds and a
    random gate observes with."""
    return next(i for i, pathway in enumerate(pathways) if pathway.observes)


def first_predicting(pathways: Sequence[Pathway], needed_by: str = "a gate") -> int:
    """The index of the first pathway that does not observe, the one a gate predicts with;
    ``ValueError`` naming ``needed_by`` where every pathway observes."""
    predicting = [i for i, pathway in enumerate(pathways) if not pathway.observes]
    if not predicting:
        raise ValueError(f"{needed_by} needs a pathway with observes=False to predict with")
    return predicting[0]


def ops_rewards(pathways: Sequence[Pathway], cost_form: str) -> tuple[float, ...]:
    """The operation reward ``r_ops`` of each pathway.

    ``bonus`` (the paper's): 1 for the cheapest pathway down to 0 for the dearest, linear in energy
    (0 for all when every energy is equal). It is a living bonus: a gate that predicts until the
    time limit collects it on every step. ``charge``: the bonus less 1, so 0 for the cheapest pathway
    down to -1 for the dearest; predicting is free and no pathway pays for a longer episode.
    ``penalty``: ``-energy / max_energy`` (0 when all are free).
    """
    energies = [p.energy_cost for p in pathways]
    low, high = min(energies), max(energies)
    if cost_form == "bonus":
        return tuple(0.0 if high == low else (high - e) / (high - low) for e in energies)
    if cost_form == "charge":
        return tuple(0.0 if high == low else (low - e) / (high - low) for e in energies)
    if cost_form == "penalty":
        return tuple(0.0 if high == 0 else -e / high for e in energies)
    raise ValueError(f"cost_form must be one of {COST_FORMS}, actual value: {cost_form!r}")
