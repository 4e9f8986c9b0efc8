"""A task whose best measuring schedule can be computed: tracking a noisy scalar state.

* ``ScalarTracking``: the state follows ``x' = a x + w`` (``w ~ N(0, q)``); a measurement reads
  ``y = x + v`` (``v ~ N(0, r)``). The action is the agent's estimate ``u`` of the current state and
  the reward ``-(x - u) ** 2``. ``tracking`` wraps it so that measuring costs ``price`` a step.
* ``variance_step``: the Kalman filter's variance after one step, measured or not.
* ``optimal_schedule``: the measurements that minimise an episode's expected cost, and that cost.
* ``best_period``: the best regular beat for the cost per step over a long run.

Why the optimum is computable: whatever is measured, the Kalman filter's mean is the estimate of
least expected squared error, and its variance ``P`` is that error. ``P`` evolves without looking
at the measurements: the prior is ``M = a**2 P + q``, then ``M r / (M + r)`` after a measurement and
``M`` without. The expected cost of a schedule, ``sum_t P_t + price * (measurements)``, is therefore
a function of the schedule alone, and dynamic programming over ``P`` finds the best one. Since the
variance forgets where it came from after each measurement (to within a factor that shrinks with
``r``), the best schedule over a long run repeats: a regular beat, which a periodic gate at the
right period plays exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from opcost_gym.wrappers import OpCostWrapper

__all__ = ["ScalarTracking", "tracking", "variance_step", "optimal_schedule", "best_period", "schedule_cost",
           "brute_force_schedule", "Schedule"]


def _check(a: float, q: float, r: float, p0: float) -> None:
    for name, value in (("q", q), ("r", r), ("p0", p0)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a variance > 0, actual value: {value!r}")
    if not (isinstance(a, (int, float)) and math.isfinite(a)):
        raise ValueError(f"a must be a finite number, actual value: {a!r}")


class ScalarTracking(gym.Env):
    """Estimate a drifting scalar state. At each step the agent's action is its estimate ``u`` of the
    state ``x`` it is at (reward ``-(x - u) ** 2``), then the state moves on (``x' = a x + w``) and the
    step's observation is the measurement ``y = x' + v``. The first state is drawn from ``N(0, p0)``
    and measured at reset. An episode lasts ``horizon`` steps; the estimate is clipped to
    ``[-bound, bound]``."""

    metadata = {"render_modes": []}

    def __init__(self, a: float = 1.0, q: float = 1.0, r: float = 0.1, p0: float = 1.0, horizon: int = 50,
                 bound: float = 20.0):
        _check(a, q, r, p0)
        if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, actual value: {horizon!r}")
        if not (isinstance(bound, (int, float)) and bound > 0):
            raise ValueError(f"bound must be a number > 0, actual value: {bound!r}")
        self.a, self.q, self.r, self.p0, self.horizon, self.bound = float(a), float(q), float(r), float(p0), horizon, bound
        self.observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)
        self.action_space = spaces.Box(-bound, bound, (1,), np.float32)
        self.x, self.t = 0.0, 0

    def _measure(self) -> np.ndarray:
        return np.array([self.x + self.np_random.normal(0.0, math.sqrt(self.r))], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = self.np_random.normal(0.0, math.sqrt(self.p0)), 0
        return self._measure(), {}

    def step(self, action):
        estimate = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -self.bound, self.bound))
        reward = -(self.x - estimate) ** 2
        self.x = self.a * self.x + self.np_random.normal(0.0, math.sqrt(self.q))
        self.t += 1
        return self._measure(), reward, False, self.t >= self.horizon, {"state": self.x}


def tracking(a: float = 1.0, q: float = 1.0, r: float = 0.1, p0: float = 1.0, horizon: int = 50, bound: float = 20.0,
             price: float = 1.0, **wrapper_kwargs) -> OpCostWrapper:
    """``ScalarTracking`` where each measurement costs ``price``: the charge form at ``lam = price``
    (predicting is free, observing costs ``lam``), so an episode's cost is its squared errors plus
    ``price`` per measurement (``optimal_schedule``'s). The other keywords go to ``OpCostWrapper``."""
    if not (isinstance(price, (int, float)) and math.isfinite(price) and price >= 0):
        raise ValueError(f"price must be a finite number >= 0, actual value: {price!r}")
    wrapper_kwargs.setdefault("cost_form", "charge")
    wrapper_kwargs.setdefault("lam", float(price))
    return OpCostWrapper(ScalarTracking(a, q, r, p0, horizon, bound), **wrapper_kwargs)


def variance_step(variance, a: float, q: float, r: float, measured):
    """The Kalman filter's variance after one step from ``variance``, with or without a measurement
    (arrays broadcast)."""
    prior = a * a * np.asarray(variance, dtype=float) + q
    return np.where(measured, prior * r / (prior + r), prior)


@dataclass(frozen=True)
class Schedule:
    """A measuring schedule: ``measured[t]`` for the observation that step ``t`` delivers (the
    reset's is always measured, and not in it), and its expected cost: the squared errors, and those
    plus ``price`` per measurement."""

    measured: tuple[bool, ...]
    error: float
    cost: float

    @property
    def rate(self) -> float:
        """The fraction of steps that predict."""
        return 1 - sum(self.measured) / len(self.measured)


def schedule_cost(measured, a: float = 1.0, q: float = 1.0, r: float = 0.1, p0: float = 1.0,
                  price: float = 1.0) -> Schedule:
    """The expected cost of an episode of ``len(measured)`` steps under a given schedule."""
    _check(a, q, r, p0)
    variance, error = p0 * r / (p0 + r), 0.0
    for measure in measured:
        error += variance
        variance = float(variance_step(variance, a, q, r, measure))
    measured = tuple(bool(m) for m in measured)
    return Schedule(measured, error, error + price * sum(measured))


def optimal_schedule(a: float = 1.0, q: float = 1.0, r: float = 0.1, p0: float = 1.0, horizon: int = 50,
                     price: float = 1.0, grid: int = 4001) -> Schedule:
    """The schedule of least expected cost over ``horizon`` steps, by dynamic programming over the
    variance: ``V_t(P) = P + min(V_{t+1}(M(P)), price + V_{t+1}(M(P) r / (M(P) + r)))``, ``V_horizon = 0``,
    on a grid of ``grid`` variances (log-spaced from the least to the most the episode can reach,
    linearly interpolated), then played forward from the reset's variance, each choice taken on the
    exact variance. ``brute_force_schedule`` checks it on short episodes."""
    _check(a, q, r, p0)
    if not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be an integer >= 1, actual value: {horizon!r}")
    start = p0 * r / (p0 + r)
    low, high, never = start, start, start
    for _ in range(horizon):  # the reachable variances: from measuring every step to never measuring
        low = min(low, float(variance_step(low, a, q, r, True)))
        never = float(variance_step(never, a, q, r, False))
        high = max(high, never)
    points = np.geomspace(min(low, q * r / (q + r)) * 0.999, high * 1.001, grid)
    unmeasured, measured_next = variance_step(points, a, q, r, False), variance_step(points, a, q, r, True)
    values = [np.zeros(grid)]  # values[k]: the cost to go with k steps left, at each point
    for _ in range(horizon):
        later = values[-1]
        wait = np.interp(unmeasured, points, later)
        look = price + np.interp(measured_next, points, later)
        values.append(points + np.minimum(wait, look))
    variance, measured = start, []
    for left in range(horizon, 0, -1):
        later = values[left - 1]
        wait = np.interp(float(variance_step(variance, a, q, r, False)), points, later)
        look = price + np.interp(float(variance_step(variance, a, q, r, True)), points, later)
        measured.append(bool(look < wait))
        variance = float(variance_step(variance, a, q, r, measured[-1]))
    return schedule_cost(measured, a, q, r, p0, price)


def brute_force_schedule(a: float = 1.0, q: float = 1.0, r: float = 0.1, p0: float = 1.0, horizon: int = 10,
                         price: float = 1.0) -> Schedule:
    """The least-cost schedule over every one of the ``2 ** horizon`` schedules (short episodes only)."""
    if not isinstance(horizon, int) or not 1 <= horizon <= 16:
        raise ValueError(f"horizon must be an integer in [1, 16] for a brute-force search, actual value: {horizon!r}")
    return min((schedule_cost(measured, a, q, r, p0, price) for measured in product((False, True), repeat=horizon)),
               key=lambda schedule: schedule.cost)


def best_period(a: float = 1.0, q: float = 1.0, r: float = 0.1, price: float = 1.0, max_period: int = 100) -> tuple[int | None, float]:
    """The period ``n`` (a measurement every ``n`` steps) of least cost per step over a long run, and
    that cost; ``(None, q / (1 - a**2))`` where never measuring is cheaper (a stable system only: an
    unstable one's variance grows without bound unless it is measured, so an infinite ``price`` on
    one is refused)."""
    _check(a, q, r, 1.0)
    if not (isinstance(price, (int, float)) and price >= 0):
        raise ValueError(f"price must be a number >= 0, actual value: {price!r}")
    if abs(a) >= 1 and math.isinf(price):
        raise ValueError(f"an unstable system (|a| = {abs(a):g} >= 1) that is never measured has no finite cost: "
                         "give a finite price")
    best: tuple[int | None, float] = (None, q / (1 - a * a)) if abs(a) < 1 else (None, math.inf)
    for period in range(1, max_period + 1):
        variance = q * r / (q + r)
        for _ in range(200):  # the variance just after a measurement, at the beat's fixed point
            for step in range(period):
                variance = float(variance_step(variance, a, q, r, step == period - 1))
        total, current = 0.0, variance
        for step in range(period):
            total += current
            current = float(variance_step(current, a, q, r, step == period - 1))
        cost = (total + price) / period
        if cost < best[1]:
            best = (period, cost)
    return best
