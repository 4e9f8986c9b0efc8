"""The tracking task with a computable optimum: the dynamic programme against every schedule of a
short episode, the env against the cost the derivation gives, and bad parameters."""

import math

import gymnasium as gym
import numpy as np
import pytest

import opcost_gym  # noqa: F401
from opcost_gym.envs.tracking import best_period, brute_force_schedule, optimal_schedule, schedule_cost

OBSERVE, PREDICT = 0, 1


@pytest.mark.parametrize("a, q, r, p0, price", [(1.0, 1.0, 0.1, 1.0, 2.0), (0.9, 0.5, 1.0, 3.0, 0.7),
                                                 (1.1, 1.0, 0.5, 1.0, 4.0), (1.0, 1.0, 0.1, 1.0, 0.01)])
def test_the_programme_finds_the_schedule_brute_force_finds(a, q, r, p0, price):
    computed = optimal_schedule(a, q, r, p0, horizon=10, price=price)
    best = brute_force_schedule(a, q, r, p0, horizon=10, price=price)
    assert computed.cost == pytest.approx(best.cost, rel=1e-9) and computed.measured == best.measured


def test_over_a_long_run_the_optimum_is_a_regular_beat_at_the_best_period():
    period, per_step = best_period(a=1.0, q=1.0, r=0.1, price=5.0)
    schedule = optimal_schedule(a=1.0, q=1.0, r=0.1, horizon=60, price=5.0)
    middle = [t for t, measured in enumerate(schedule.measured[5:-5], start=5) if measured]
    assert period == 3 and set(np.diff(middle)) == {period}
    assert schedule.cost / 60 == pytest.approx(per_step, rel=0.05)


def test_the_env_costs_what_the_derivation_says_under_the_kalman_filter():
    a, q, r, p0, price, horizon = 0.95, 1.0, 0.3, 2.0, 1.5, 10
    schedule = optimal_schedule(a, q, r, p0, horizon=horizon, price=price)
    env = gym.make("OpCost-Tracking-v0", a=a, q=q, r=r, p0=p0, horizon=horizon, price=price)
    costs = []
    for episode in range(3000):
        y, _ = env.reset(seed=episode)
        mean, variance = p0 / (p0 + r) * float(y["obs"][0]), p0 * r / (p0 + r)
        total, done, t = 0.0, False, 0
        while not done:
            op = OBSERVE if schedule.measured[t] else PREDICT
            y, reward, terminated, truncated, _ = env.step(np.array([op, mean], np.float32))
            total -= reward
            mean, prior = a * mean, a * a * variance + q
            if y["observed"][0]:
                gain = prior / (prior + r)
                mean, variance = mean + gain * (float(y["obs"][0]) - mean), prior * (1 - gain)
            else:
                variance = prior
            done, t = terminated or truncated, t + 1
        costs.append(total)
    error = np.std(costs) / math.sqrt(len(costs))
    assert abs(np.mean(costs) - schedule.cost) < 3 * error  # the float32 action rounds the estimate a little


@pytest.mark.parametrize("call, message", [
    (lambda: optimal_schedule(q=0), "q must be a variance > 0, actual value: 0"),
    (lambda: schedule_cost([True], r=-1), "r must be a variance > 0, actual value: -1"),
    (lambda: gym.make("OpCost-Tracking-v0", p0=0.0), "p0 must be a variance > 0, actual value: 0.0"),
    (lambda: gym.make("OpCost-Tracking-v0", price=-1), "price must be a finite number >= 0, actual value: -1"),
    (lambda: best_period(a=1.2, price=math.inf), r"an unstable system \(\|a\| = 1.2 >= 1\) that is never measured"),
    (lambda: brute_force_schedule(horizon=30), r"horizon must be an integer in \[1, 16\]"),
])
def test_bad_parameters_are_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_a_stable_system_that_is_dear_to_measure_is_never_measured():
    assert best_period(a=0.5, q=1.0, r=0.1, price=100.0) == (None, pytest.approx(1 / 0.75))
