"""Random time costs: seeded draws, their distribution, what the observation and info carry, and
the algorithm's discount on the realised ticks."""

import re

import gymnasium as gym
import numpy as np
import pytest

import opcost_gym  # noqa: F401
from opcost_gym import CategoricalTicks, OpCostWrapper, Pathway, UniformTicks
from tests.envs import TickEnv

OBSERVE, PREDICT = 0, 1


def random_env(time_cost, **kwargs) -> OpCostWrapper:
    return OpCostWrapper(TickEnv(**kwargs), pathways=[Pathway("observe", time_cost, 2.0, True),
                                                      Pathway("predict", 1, 1.0, False)])


def observed_ticks(env: OpCostWrapper, steps: int, seed: int) -> list[int]:
    env.reset(seed=seed)
    return [env.step([OBSERVE, 0])[4]["ticks"] for _ in range(steps)]


def test_seeded_draws_repeat_and_another_seed_draws_others():
    first = observed_ticks(random_env(UniformTicks(1, 3)), 50, seed=3)
    assert first == observed_ticks(random_env(UniformTicks(1, 3)), 50, seed=3)
    assert first != observed_ticks(random_env(UniformTicks(1, 3)), 50, seed=4)


@pytest.mark.parametrize("time_cost, expected", [
    (UniformTicks(1, 3), {1: 1 / 3, 2: 1 / 3, 3: 1 / 3}),
    (CategoricalTicks(ticks=(1, 4), probs=(0.75, 0.25)), {1: 0.75, 4: 0.25}),
    (CategoricalTicks(ticks=(2, 5, 3), probs=(0.5, 0.0, 0.5)), {2: 0.5, 3: 0.5}),
])
def test_tick_counts_follow_the_distribution(time_cost, expected):
    draws = 3000
    endless = random_env(time_cost, terminate_at=10**6, truncate_at=10**6)
    counts = np.bincount(observed_ticks(endless, draws, seed=0), minlength=6)
    assert set(np.flatnonzero(counts)) == set(expected)  # nothing outside the support
    chi_square = sum((counts[t] - draws * p) ** 2 / (draws * p) for t, p in expected.items())
    assert chi_square < {1: 10.83, 2: 13.82}[len(expected) - 1]  # the 0.001 quantile of chi-square


def test_the_observation_and_info_carry_the_realised_ticks():
    env = random_env(UniformTicks(2, 4), terminate_at=9)
    assert env.observation_space["ticks"] == gym.spaces.Discrete(5)
    obs, _ = env.reset(seed=0)
    assert obs["ticks"] == 0
    total, done = 0, False
    while not done:
        obs, _, terminated, truncated, info = env.step([OBSERVE, 1])
        assert obs["ticks"] == info["ticks"] and obs in env.observation_space
        total += info["ticks"]
        done = terminated or truncated
    assert total == 9 and info["opcost_episode"]["ticks"] == 9  # the last draw was cut short at tick 9


def test_fixed_time_costs_add_no_ticks_key():
    assert "ticks" not in OpCostWrapper(TickEnv(), k=3, asynchronous=True).observation_space.spaces


def test_the_dynamic_obstacles_preset_takes_random_observe_ticks():
    env = gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", observe_ticks=(1, 3), k=3)
    observe = env.get_wrapper_attr("pathways")[0]
    assert observe == Pathway("observe", UniformTicks(1, 3), 3.0, True)
    rebuilt = gym.make(env.spec)
    assert rebuilt.get_wrapper_attr("pathways") == env.get_wrapper_attr("pathways")
    with pytest.raises(ValueError, match="^give observe_ticks or pathways, not both$"):
        gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", observe_ticks=(1, 3), pathways=[])


@pytest.mark.parametrize("make, message", [
    (lambda: UniformTicks(0, 2), "UniformTicks needs integers 1 <= low <= high, actual values: 0, 2"),
    (lambda: UniformTicks(3, 2), "UniformTicks needs integers 1 <= low <= high, actual values: 3, 2"),
    (lambda: UniformTicks(1.5, 2), "UniformTicks needs integers 1 <= low <= high"),
    (lambda: CategoricalTicks((), ()), "CategoricalTicks needs one probability per tick count and at least one, "
                                       "actual: 0 tick counts, 0 probabilities"),
    (lambda: CategoricalTicks((1, 2), (1.0,)), "CategoricalTicks needs one probability per tick count"),
    (lambda: CategoricalTicks((-1, 2), (0.5, 0.5)), "CategoricalTicks ticks must be distinct integers >= 1, "
                                                    "actual value: (-1, 2)"),
    (lambda: CategoricalTicks((1, 1), (0.5, 0.5)), "CategoricalTicks ticks must be distinct integers >= 1"),
    (lambda: CategoricalTicks((1, 2), (0.5, 0.6)), "CategoricalTicks probs must be >= 0 and sum to 1, "
                                                   "actual value: (0.5, 0.6)"),
    (lambda: CategoricalTicks((1, 2), (1.5, -0.5)), "CategoricalTicks probs must be >= 0 and sum to 1"),
    (lambda: CategoricalTicks((1, 2), (0.0, 0.0)), "CategoricalTicks probs must be >= 0 and sum to 1"),
    (lambda: Pathway("observe", (1, 3), 1.0, True), "Pathway 'observe': time_cost must be an integer >= 1, "
                                                    "a UniformTicks or a CategoricalTicks, actual value: (1, 3)"),
])
def test_bad_distributions_are_refused(make, message):
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        make()


def test_the_algorithm_discounts_by_the_realised_ticks_and_the_predictor_sees_them():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from opcost_gym.sb3 import OpCostPolicy, OpCostPPO

    env = DummyVecEnv([lambda: random_env(UniformTicks(1, 3), terminate_at=7) for _ in range(2)])
    model = OpCostPPO(OpCostPolicy, env, n_steps=8, batch_size=16, n_epochs=1, seed=0, gamma=0.9, device="cpu",
                      policy_kwargs=dict(hidden_size=8))
    assert model.policy.timing_keys == ["prev_action", "op", "ticks"]
    assert model.policy.predictor.input_size == 3 + 2 + 4  # one-hot action, pathway and ticks
    model.learn(16)
    buffer = model.rollout_buffer
    ticks = np.round(np.log(buffer.discounts) / np.log(0.9))
    seen = buffer.observations["ticks"].reshape(ticks.shape)
    within = buffer.episode_starts[1:] == 0  # the next observation is not a reset's
    # a step's discount is gamma to the ticks that the next observation reports
    np.testing.assert_array_equal(ticks[:-1][within], seen[1:][within])
    assert within.sum() > 8 and set(np.unique(ticks)) == {1.0, 2.0, 3.0}


def test_the_asynchronous_presets_let_the_world_move_on_while_the_agent_looks():
    fixed = gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-Async-v0")
    fixed.reset(seed=0)
    world = fixed.unwrapped
    steps_before = world.step_count
    *_, info = fixed.step([OBSERVE, 2])  # observe: 2 ticks, the agent stands on the second
    assert info["ticks"] == 2 and world.step_count == steps_before + 2
    *_, info = fixed.step([PREDICT, 2])
    assert info["ticks"] == 1 and world.step_count == steps_before + 3
    same = gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", asynchronous=True)
    assert same.get_wrapper_attr("pathways") == fixed.get_wrapper_attr("pathways")
    random = gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-RandomTicks-v0")
    assert random.get_wrapper_attr("pathways")[0].time_cost == UniformTicks(1, 3)
    assert random.observation_space["ticks"] == gym.spaces.Discrete(4)


def test_the_asynchronous_vizdoom_preset_waits_on_the_no_op():
    env = gym.make("OpCost-Vizdoom-DefendCenter-Async-v1")
    assert env.get_wrapper_attr("pathways")[0].time_cost == 2 and env.get_wrapper_attr("_delay_action") == 0
    env.reset(seed=0)
    tics = env.unwrapped.game.get_episode_time()
    *_, info = env.step([OBSERVE, 1])
    assert info["ticks"] == 2 and env.unwrapped.game.get_episode_time() == tics + 2 * 4  # two steps of 4 tics
    env.close()
