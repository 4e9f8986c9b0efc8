"""GroupedSubprocVecEnv returns what a DummyVecEnv of the same envs returns."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import opcost_gym  # noqa: F401  (registers the ids)
from opcost_gym.sb3.vec_env import GroupedSubprocVecEnv

ENV_ID = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"  # episodes end often: terminal observations and resets


class CountResets(gym.Wrapper):
    """Puts how many times the env was reset into its reset info."""

    def __init__(self, env):
        super().__init__(env)
        self.resets = 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.resets += 1
        return obs, {**info, "resets": self.resets}


def make(**kwargs):
    return make_vec_env(ENV_ID, n_envs=5, seed=3, wrapper_class=CountResets, **kwargs)


def assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a.keys() - {"t"}:  # Monitor's episode info: "t" is wall time
            assert_same(a[key], b[key])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert_same(x, y)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


@pytest.fixture
def grouped():
    env = make(vec_env_cls=GroupedSubprocVecEnv, vec_env_kwargs={"n_processes": 2})
    yield env
    env.close()


def test_grouped_envs_step_as_a_dummy_vec_env_does(grouped):
    plain = make(vec_env_cls=DummyVecEnv)
    assert grouped.num_envs == 5 and grouped.observation_space == plain.observation_space
    assert grouped.action_space == plain.action_space
    assert_same(grouped.reset(), plain.reset())
    assert_same(grouped.reset_infos, plain.reset_infos)
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(300):
        actions = np.stack([plain.action_space.sample() for _ in range(5)])
        actions[:, 0] = rng.integers(0, 2, 5)
        result, expected = grouped.step(actions), plain.step(actions)
        assert_same(result, expected)
        assert_same(grouped.reset_infos, plain.reset_infos)
        finished += int(expected[2].sum())
    assert finished >= 10  # terminal observations and reset infos after them were compared
    assert max(info["resets"] for info in plain.reset_infos) > 2
    plain.seed(11)
    grouped.seed(11)
    assert_same(grouped.reset(), plain.reset())


def test_grouped_envs_route_attributes_and_methods_by_index(grouped):
    grouped.reset()
    grouped.set_attr("marker", "odd", indices=[1, 3])
    grouped.set_attr("marker", "even", indices=[4, 0, 2])
    assert grouped.get_attr("marker") == ["even", "odd", "even", "odd", "even"]
    seeds = grouped.env_method("get_wrapper_attr", "np_random_seed", indices=[4, 0, 2])
    assert seeds == grouped.get_attr("np_random_seed", indices=[4, 0, 2]) == [7, 3, 5]
    assert grouped.env_is_wrapped(Monitor, indices=3) == [True]
    assert grouped.has_attr("marker") and not grouped.has_attr("no_such_attribute")


def test_grouped_envs_raise_a_workers_error_where_it_was_called(grouped):
    with pytest.raises(AttributeError, match="no_such_method"):
        grouped.env_method("no_such_method", indices=[4])
    grouped.reset()
    assert grouped.get_attr("np_random_seed", indices=[4]) == [7]  # the worker serves on


@pytest.mark.parametrize("n_processes", [0, 6])
def test_grouped_envs_need_one_env_at_least_in_each_process(n_processes):
    with pytest.raises(ValueError, match=rf"n_processes must lie in \[1, 5\].*actual value: {n_processes}"):
        make_vec_env(ENV_ID, n_envs=5, vec_env_cls=GroupedSubprocVecEnv, vec_env_kwargs={"n_processes": n_processes})
