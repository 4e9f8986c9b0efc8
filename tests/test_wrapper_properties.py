"""``OpCostWrapper`` on generated envs: random spaces (nested to depth 2), pathway sets, cost forms,
timing and masking. Hypothesis draws the cases and shrinks a failure to its smallest; gymnasium's
``check_env`` and ``data_equivalence`` are the oracles. The default suite draws ``DEFAULT_EXAMPLES``
cases a property, ``make test-slow`` ``SLOW_EXAMPLES``."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env, data_equivalence
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from opcost_gym import OpCostWrapper, Pathway, UniformTicks
from opcost_gym.pathways import COST_FORMS
from opcost_gym.wrappers import ACTION_LAYOUTS, MASKED_OBS

DEFAULT_EXAMPLES = 100
SLOW_EXAMPLES = 2000
STEPS = 12


def boxes():
    dtype = st.sampled_from([np.float32, np.float64, np.int32, np.uint8])
    shape = st.lists(st.integers(1, 3), min_size=0, max_size=3).map(tuple)
    return st.builds(lambda d, s: spaces.Box(0, 9, s, d) if np.issubdtype(d, np.integer) else spaces.Box(-2.5, 4.0, s, d),
                     dtype, shape)


def leaves():
    return st.one_of(
        boxes(),
    st.builds(lambda n: spaces.Box(-1.0, 1.0, (n,), np.float32), st.integers(1, 3)),  # a flat action
        st.builds(spaces.Discrete, st.integers(1, 5), start=st.integers(-3, 3)),
        st.builds(spaces.MultiBinary, st.integers(1, 4)),
        st.builds(lambda nvec: spaces.MultiDiscrete(nvec), st.lists(st.integers(1, 4), min_size=1, max_size=3)),
    )


def composites(children):
    keys = st.one_of(st.text("abcdefgh", min_size=1, max_size=4), st.sampled_from(["op", "observed", "prev_action"]))
    return st.one_of(
        st.lists(children, min_size=1, max_size=3).map(lambda items: spaces.Tuple(items)),
        st.dictionaries(keys, children, min_size=1, max_size=3).map(spaces.Dict),
    )


def observation_only():  # spaces SB3 cannot take, inside a Dict as a user's env may have them
    return st.sampled_from([
        spaces.Dict({"t": spaces.Text(5), "x": spaces.Discrete(2)}),
        spaces.Dict({"g": spaces.Graph(spaces.Box(0, 1, (2,)), spaces.Discrete(3)), "x": spaces.Box(0, 1, (1,))}),
    ])


observation_spaces = st.recursive(st.one_of(leaves(), observation_only()), composites, max_leaves=4)
action_spaces = st.recursive(leaves(), composites, max_leaves=3)


@st.composite
def pathway_sets(draw):
    n = draw(st.integers(2, 5))
    energies = st.sampled_from([0.0, 1.0, 1.0, 2.5])
    times = st.one_of(st.integers(1, 3), st.builds(UniformTicks, st.just(1), st.integers(1, 3)))
    pathways = [Pathway(f"p{i}", draw(times), draw(energies), draw(st.booleans())) for i in range(n)]
    if not any(p.observes for p in pathways):
        pathways[0] = Pathway("p0", pathways[0].time_cost, pathways[0].energy_cost, True)
    return pathways


class GeneratedEnv(gym.Env):
    """Observations drawn from its space with a generator seeded from ``np_random``, a finite reward, and
    an episode that ends at random."""

    metadata = {"render_modes": []}

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(2**31)))
        return self.observation_space.sample(), {}

    def step(self, action):
        assert self.action_space.contains(action), action
        reward = float(self.np_random.normal())
        return self.observation_space.sample(), reward, bool(self.np_random.random() < 0.1), False, {}


cases = st.fixed_dictionaries({
    "observation_space": observation_spaces,
    "action_space": action_spaces,
    "pathways": pathway_sets(),
    "cost_form": st.sampled_from(COST_FORMS),
    "masked_obs": st.sampled_from(MASKED_OBS),
    "lam": st.sampled_from([0.0, 0.3]),
    "action_layout": st.sampled_from(ACTION_LAYOUTS),
})


def wrap(case) -> OpCostWrapper | Exception:
    """The wrapped env, or the exception its construction raised."""
    try:
        return OpCostWrapper(GeneratedEnv(case["observation_space"], case["action_space"]), case["pathways"],
                             lam=case["lam"], cost_form=case["cost_form"], masked_obs=case["masked_obs"],
                             action_layout=case["action_layout"])
    except Exception as error:  # judged by the caller
        return error


def rollout(env: OpCostWrapper, seed: int) -> list:
    env.action_space.seed(seed)
    record = [env.reset(seed=seed)]
    for _ in range(STEPS):
        step = env.step(env.action_space.sample())
        record.append(step)
        if step[2] or step[3]:
            record.append(env.reset())
    return record


def check_case(case) -> None:
    env = wrap(case)
    if isinstance(env, Exception):  # refused at construction, with a clear error naming what to change
        event(f"refused: {type(env).__name__}")
        assert isinstance(env, (ValueError, TypeError)), repr(env)
        assert any(reason in str(env) for reason in ("clash with the keys the wrapper adds",
                                                     "action_layout='box' needs a one-dimensional float Box")), str(env)
        return
    event(f"wrapped, action space {type(env.action_space).__name__}")
    record = rollout(env, seed=3)
    for item in record:
        obs = item[0]
        assert env.observation_space.contains(obs), (obs, env.observation_space)
        if len(item) == 5:
            reward = item[1]
            assert math.isfinite(reward)
            assert math.isfinite(item[4]["reward_ops"]) and item[4]["ticks"] >= 1
    again = wrap(case)
    assert data_equivalence(rollout(again, seed=3), record)
    check_env(wrap(case), skip_render_check=True)


fuzz = settings(max_examples=DEFAULT_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
fuzz_slow = settings(max_examples=SLOW_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@fuzz
@given(cases)
def test_the_wrapper_on_generated_envs(case):
    check_case(case)


@pytest.mark.slow
@fuzz_slow
@given(cases)
def test_the_wrapper_on_many_generated_envs(case):
    check_case(case)
