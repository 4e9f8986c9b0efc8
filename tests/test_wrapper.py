"""Semantics of OpCostWrapper on seeded, deterministic rollouts."""

import math
import pickle
import re

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv

import opcost_gym
from opcost_gym import OpCostWrapper, Pathway
from tests.envs import SpaceEnv, TickEnv

OBSERVE, PREDICT = 0, 1


def tick_env(**kwargs) -> OpCostWrapper:
    env_kwargs = {key: kwargs.pop(key) for key in ("terminate_at", "truncate_at") if key in kwargs}
    env = OpCostWrapper(TickEnv(**env_kwargs), **kwargs)
    env.reset(seed=0)
    return env


def test_the_steps_since_the_last_observation_are_counted_up_to_the_cap():
    env = tick_env(count_since_observed=2)
    assert env.observation_space["since_observed"] == spaces.Discrete(3)
    obs, _ = env.reset(seed=0)
    counts = [int(obs["since_observed"])]
    for op in (PREDICT, PREDICT, PREDICT, OBSERVE, PREDICT):
        obs, *_ = env.step([op, 0])
        counts.append(int(obs["since_observed"]))
    assert counts == [0, 1, 2, 2, 0, 1]
    assert env.reset(seed=1)[0]["since_observed"] == 0
    assert "since_observed" not in OpCostWrapper(TickEnv()).observation_space.spaces


def test_the_count_since_observed_on_a_registered_id_checks_seeds_and_pickles():
    env = gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", count_since_observed=4)
    check_env(env, skip_render_check=True)
    rebuilt = pickle.loads(pickle.dumps(gym.make(env.spec)))
    for copy in (env, rebuilt):
        copy.reset(seed=3)
    steps = [[PREDICT, 2], [PREDICT, 0], [OBSERVE, 2]]
    for action in steps:
        first, second = env.step(action)[0], rebuilt.step(action)[0]
        assert first["since_observed"] == second["since_observed"] and np.array_equal(first["image"], second["image"])
    assert first["since_observed"] == 0 and rebuilt.observation_space == env.observation_space


@pytest.mark.parametrize("cap", [0, -1, 1.5, True, "2"])
def test_the_count_since_observed_must_be_a_positive_integer(cap):
    with pytest.raises(ValueError, match=f"^count_since_observed must be an integer >= 1 or None, actual value: "
                                         f"{re.escape(repr(cap))}$"):
        OpCostWrapper(TickEnv(), count_since_observed=cap)


def test_default_pathways():
    sync = OpCostWrapper(TickEnv(), k=4)
    assert sync.pathways == (Pathway("observe", 1, 4.0, True), Pathway("predict", 1, 1.0, False))
    asynchronous = OpCostWrapper(TickEnv(), k=4, asynchronous=True)
    assert asynchronous.pathways[0] == Pathway("observe", 4, 4.0, True)


def test_spaces():
    env = OpCostWrapper(TickEnv())
    assert env.action_space == spaces.MultiDiscrete([2, 3])
    assert set(env.observation_space.spaces) == {"obs", "observed", "op", "prev_action"}
    assert env.observation_space["prev_action"] == spaces.Discrete(3)
    multi = OpCostWrapper(SpaceEnv(spaces.Dict({"a": spaces.Discrete(2)}), spaces.MultiDiscrete([3, 5])))
    assert multi.action_space == spaces.MultiDiscrete([2, 3, 5])
    assert set(multi.observation_space.spaces) == {"a", "observed", "op", "prev_action"}
    box = OpCostWrapper(SpaceEnv(spaces.Discrete(2), spaces.Box(-1, 1, (2,))), action_layout="dict")
    assert box.action_space == spaces.Dict({"op": spaces.Discrete(2), "action": spaces.Box(-1, 1, (2,))})
    flat = OpCostWrapper(SpaceEnv(spaces.Discrete(2), spaces.Box(-1, 1, (2,))))  # the box layout by default
    assert flat.action_space == spaces.Box(np.array([0, -1, -1], np.float32), np.array([2, 1, 1], np.float32))
    grid = OpCostWrapper(SpaceEnv(spaces.Discrete(2), spaces.Box(-1, 1, (2, 2))))  # not flat: the dict layout
    assert grid.action_space == spaces.Dict({"op": spaces.Discrete(2), "action": spaces.Box(-1, 1, (2, 2))})


def test_reset_delivers_a_real_observation():
    env = OpCostWrapper(TickEnv())
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["obs"], [0, 0])
    assert obs["observed"][0] == 1 and obs["op"] == OBSERVE and obs["prev_action"] == 0


def test_next_perception_follows_the_chosen_pathway():
    env = tick_env()
    obs, *_ = env.step([PREDICT, 2])
    assert obs["observed"][0] == 0 and obs["op"] == PREDICT and obs["prev_action"] == 2
    np.testing.assert_array_equal(obs["obs"], [0, 0])
    obs, *_ = env.step([OBSERVE, 1])
    assert obs["observed"][0] == 1 and obs["op"] == OBSERVE and obs["prev_action"] == 1
    np.testing.assert_array_equal(obs["obs"], [2, 1])


def test_masked_observation_last():
    env = tick_env(masked_obs="last")
    env.step([OBSERVE, 1])
    env.step([PREDICT, 2])
    obs, *_ = env.step([PREDICT, 0])
    np.testing.assert_array_equal(obs["obs"], [1, 1])
    assert obs["observed"][0] == 0


def test_time_cost_consumes_ticks_with_the_delay_action():
    pathways = [Pathway("observe", 3, 3.0, True), Pathway("predict", 1, 1.0, False)]
    env = tick_env(pathways=pathways)
    obs, reward, terminated, truncated, info = env.step([OBSERVE, 2])
    assert env.unwrapped.applied == [2, 2, 2]
    assert info["ticks"] == 3 and info["reward_ext"] == 1.0 + 2.0 + 3.0
    np.testing.assert_array_equal(obs["obs"], [1, 2])  # captured after tick 1, two ticks stale
    env.step([PREDICT, 1])
    assert env.unwrapped.applied == [2, 2, 2, 1]

    noop = tick_env(pathways=pathways, delay_action=0)
    noop.step([OBSERVE, 2])
    assert noop.unwrapped.applied == [2, 0, 0]


@pytest.mark.parametrize("flag", ["terminate_at", "truncate_at"])
def test_episode_ending_inside_a_delay(flag):
    env = tick_env(pathways=[Pathway("observe", 4, 4.0, True), Pathway("predict", 1, 1.0, False)], **{flag: 2})
    _, _, terminated, truncated, info = env.step([OBSERVE, 1])
    assert (terminated, truncated) == ((True, False) if flag == "terminate_at" else (False, True))
    assert info["ticks"] == 2 and info["reward_ext"] == 3.0 and env.unwrapped.applied == [1, 1]
    assert info["opcost_episode"] == {
        "steps": 1, "ticks": 2, "energy": 4.0, "prediction_rate": 0.0, "op_counts": {"observe": 1, "predict": 0},
    }


def test_bonus_charge_and_penalty_rewards():
    pathways = [
        Pathway("observe", 1, 4.0, True),
        Pathway("glance", 1, 2.0, True),
        Pathway("predict", 1, 1.0, False),
    ]
    forms = {
        "bonus": [0.0, 2.0 / 3.0, 1.0],
        "charge": [-1.0, -1.0 / 3.0, 0.0],
        "penalty": [-1.0, -0.5, -0.25],
    }
    envs = {form: tick_env(pathways=pathways, lam=0.5, cost_form=form) for form in forms}
    for op in range(3):
        for form, expected in forms.items():
            env = envs[form]
            _, reward, _, _, info = env.step([op, 0])
            assert info["reward_ops"] == pytest.approx(expected[op])
            assert reward == pytest.approx(info["reward_ext"] + 0.5 * info["reward_ops"])
            assert info["energy"] == pathways[op].energy_cost and info["op"] == op
            assert info["observed"] == pathways[op].observes


def test_episode_summary():
    env = tick_env(terminate_at=4)
    infos = [env.step([op, 0])[4] for op in (OBSERVE, PREDICT, PREDICT, OBSERVE)]
    assert "opcost_episode" not in infos[2]
    assert infos[3]["opcost_episode"] == {
        "steps": 4, "ticks": 4, "energy": 6.0, "prediction_rate": 0.5, "op_counts": {"observe": 2, "predict": 2},
    }
    assert infos[3]["tick"] == 4  # the inner env's info is kept


def test_lam_set_at_run_time():
    env = tick_env()
    env.lam = 2.0
    _, reward, _, _, info = env.step([PREDICT, 0])
    assert reward == info["reward_ext"] + 2.0


def test_lam_through_vector_envs():
    gym_vec = SyncVectorEnv([lambda: OpCostWrapper(TickEnv())] * 2)
    gym_vec.reset(seed=0)
    gym_vec.set_attr("lam", 3.0)
    _, rewards, *_ = gym_vec.step(np.array([[PREDICT, 0], [OBSERVE, 0]]))
    np.testing.assert_array_equal(rewards, [1.0 + 3.0, 1.0])

    sb3_vec = DummyVecEnv([lambda: OpCostWrapper(TickEnv())] * 2)
    sb3_vec.reset()
    sb3_vec.env_method("set_lam", 3.0)
    sb3_vec.step_async(np.array([[PREDICT, 0], [OBSERVE, 0]]))
    _, rewards, _, _ = sb3_vec.step_wait()
    np.testing.assert_array_equal(rewards, [1.0 + 3.0, 1.0])
    assert sb3_vec.env_method("get_wrapper_attr", "lam") == [3.0, 3.0]


def test_box_action_goes_through_a_dict():
    env = OpCostWrapper(SpaceEnv(spaces.Discrete(5), spaces.Box(-1, 1, (2,), np.float32)), action_layout="dict")
    env.reset(seed=1)
    action = {"op": PREDICT, "action": np.array([0.5, -0.5], dtype=np.float32)}
    obs, *_ = env.step(action)
    np.testing.assert_array_equal(obs["prev_action"], [0.5, -0.5])
    assert obs["obs"] == 0 and obs["observed"][0] == 0


BAD_ARGUMENTS = [
    ({"pathways": []}, ValueError, "pathways must hold at least 2 pathways, actual number: 0"),
    ({"pathways": [Pathway("observe", 1, 1.0, True)]}, ValueError, "pathways must hold at least 2 pathways, actual number: 1"),
    ({"pathways": [Pathway("a", 1, 1.0, False), Pathway("b", 1, 1.0, False)]}, ValueError,
     "pathways must hold at least one pathway with observes=True, actual: none observes"),
    ({"pathways": [Pathway("a", 1, 1.0, True), Pathway("a", 1, 1.0, False)]}, ValueError,
     "pathway names must be unique, actual names: ['a', 'a']"),
    ({"pathways": "observe"}, TypeError, "pathways must be a sequence of Pathway, actual value: 'observe'"),
    ({"k": 0}, ValueError, "k must be an integer >= 1"),
    ({"lam": math.nan}, ValueError, "lam must be a finite float"),
    ({"lam": "high"}, ValueError, "lam must be a finite float"),
    ({"cost_form": "tax"}, ValueError, "cost_form must be one of ('bonus', 'charge', 'penalty')"),
    ({"masked_obs": "noise"}, ValueError, "masked_obs must be one of ('zeros', 'last')"),
    ({"delay_action": 7}, ValueError, "delay_action must be 'repeat', 'wait' or an action of the inner action space"),
    ({"delay_action": "stay"}, ValueError, "delay_action must be 'repeat', 'wait' or an action of the inner action space"),
    ({"delay_action": "wait"}, ValueError, "delay_action='wait' needs an env with a wait_action"),
]


@pytest.mark.parametrize("kwargs, error, message", BAD_ARGUMENTS)
def test_bad_arguments(kwargs, error, message):
    with pytest.raises(error, match="^" + re.escape(message)):
        OpCostWrapper(TickEnv(), **kwargs)


@pytest.mark.parametrize(
    "args, message",
    [
        (("p", 0, 1.0, True), "time_cost must be an integer >= 1"),
        (("p", 1.5, 1.0, True), "time_cost must be an integer >= 1"),
        (("p", True, 1.0, True), "time_cost must be an integer >= 1"),
        (("p", 1, -1.0, True), "energy_cost must be a finite float >= 0"),
        (("p", 1, math.nan, True), "energy_cost must be a finite float >= 0"),
        (("", 1, 1.0, True), "name must be a non-empty str"),
    ],
)
def test_bad_pathway(args, message):
    with pytest.raises(ValueError, match=message):
        Pathway(*args)


def test_bad_lam_at_run_time():
    env = tick_env()
    with pytest.raises(ValueError, match="lam must be a finite float"):
        env.lam = math.nan


@pytest.mark.parametrize("action", [[2, 0], [0, 3], [0], 5, {"op": 0, "action": 0}])
def test_action_outside_the_space(action):
    env = tick_env()
    with pytest.raises(ValueError, match=r"action must lie in the action space MultiDiscrete\(\[2 3\]\)"):
        env.step(action)


def test_observation_keys_that_clash():
    env = SpaceEnv(spaces.Dict({"observed": spaces.Discrete(2)}), spaces.Discrete(2))
    with pytest.raises(ValueError, match=r"clash with the keys the wrapper adds"):
        OpCostWrapper(env)


def test_make_wraps_any_id():
    import opcost_gym

    env = opcost_gym.make("CartPole-v1", k=3, lam=0.25, max_episode_steps=10)
    assert isinstance(env, OpCostWrapper) and env.lam == 0.25
    assert env.pathways[0].energy_cost == 3.0
    env.reset(seed=0)
    steps = 0
    truncated = terminated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step([PREDICT, 0 if steps % 2 else 1])
        steps += 1
    assert steps <= 10
    registered = opcost_gym.make("OpCost-MiniGrid-MultiRoom-N4-S5-v0", lam=0.5)
    assert registered.get_wrapper_attr("lam") == 0.5


def test_wrapping_gym_make_keeps_the_spec():
    env = OpCostWrapper(gym.make("CartPole-v1"), k=5)
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, OpCostWrapper) and rebuilt.pathways == env.pathways


def test_make_adapts_minigrid_ids():
    import minigrid  # noqa: F401
    import opcost_gym

    env = opcost_gym.make("MiniGrid-Empty-5x5-v0", lam=0.1)
    assert "mission" not in env.observation_space.spaces
    env.reset(seed=0)
    for action in (2, 2, 1, 2, 2):  # forward, forward, right, forward, forward reaches the goal
        _, _, terminated, _, info = env.step([1, action])
    assert terminated and info["is_success"] is True


@pytest.mark.parametrize("env_id, delay_action, turns", [
    ("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", "wait", 1),
    ("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", "repeat", 3),
    ("OpCost-MiniGrid-MultiRoom-N4-S5-v0", "wait", 1),
])
def test_minigrid_presets_stand_still_on_delay_ticks(env_id, delay_action, turns):
    import opcost_gym  # noqa: F401

    env = gym.make(env_id, k=3, asynchronous=True, delay_action=delay_action)
    env.reset(seed=0)
    world = env.unwrapped
    direction, position = world.agent_dir, tuple(world.agent_pos)
    _, _, _, _, info = env.step([OBSERVE, 0])  # observe (3 ticks) and turn left
    assert info["ticks"] == 3 and world.step_count == 3
    assert world.agent_dir == (direction - turns) % 4 and tuple(world.agent_pos) == position


def test_dynamic_obstacles_move_while_the_agent_waits():
    import opcost_gym  # noqa: F401

    env = gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", k=8, asynchronous=True)
    env.reset(seed=0)
    obstacles = [tuple(obstacle.cur_pos) for obstacle in env.unwrapped.obstacles]
    env.step([OBSERVE, 0])
    assert [tuple(obstacle.cur_pos) for obstacle in env.unwrapped.obstacles] != obstacles


def test_random_gate_overrides_the_pathway():
    from opcost_gym import RandomGate

    env = RandomGate(OpCostWrapper(TickEnv()), predict_probability=0.25)
    env.reset(seed=0)
    observed = [env.step([PREDICT, 1])[4]["observed"] for _ in range(400)]
    assert 0.2 < 1 - np.mean(observed) < 0.3
    again = RandomGate(OpCostWrapper(TickEnv()), predict_probability=0.25)
    again.reset(seed=0)
    assert [again.step([OBSERVE, 1])[4]["observed"] for _ in range(400)] == observed
    with pytest.raises(ValueError, match=r"predict_probability must lie in \[0, 1\]"):
        RandomGate(OpCostWrapper(TickEnv()), predict_probability=1.5)
    with pytest.raises(ValueError, match="^RandomGate needs a pathway with observes=False to predict with$"):
        RandomGate(OpCostWrapper(TickEnv(), pathways=[Pathway("a", 1, 1.0, True), Pathway("b", 1, 2.0, True)]), 0.5)
    with pytest.raises(TypeError, match=r"^RandomGate needs an OpCostWrapper with a MultiDiscrete action space, or "
                                        r"the Box of action_layout='box', actual: Dict"):
        RandomGate(OpCostWrapper(SpaceEnv(spaces.Discrete(2), spaces.Box(-1, 1, (2,))), action_layout="dict"), 0.5)


@pytest.mark.parametrize("rate, period", [(0.75, 4), (0.5, 2), (0.9, 10)])
def test_a_periodic_random_gate_observes_on_a_beat_whose_phase_is_drawn_at_each_reset(rate, period):
    from opcost_gym import RandomGate

    env = RandomGate(OpCostWrapper(TickEnv(terminate_at=10**6)), predict_probability=rate, periodic=True)
    first_observations = set()
    for seed in range(8):
        env.reset(seed=seed)
        observed = np.flatnonzero([env.step([OBSERVE, 1])[4]["observed"] for _ in range(10 * period)])
        assert len(observed) == 10 and set(np.diff(observed)) == {period}
        first_observations.add(int(observed[0]))
    assert len(first_observations) > 1
    with pytest.raises(ValueError, match="^periodic needs predict_probability: a beat of two pathways, not probabilities$"):
        RandomGate(OpCostWrapper(TickEnv(), pathways=THREE_PATHWAYS), probabilities=[0.5, 0.5, 0.0], periodic=True)


THREE_PATHWAYS = [Pathway("observe", 1, 4.0, True), Pathway("glance", 1, 2.0, True), Pathway("predict", 1, 1.0, False)]


def test_random_gate_draws_each_pathway_with_its_probability():
    from opcost_gym import RandomGate

    env = RandomGate(OpCostWrapper(TickEnv(), pathways=THREE_PATHWAYS), probabilities=[0.5, 0.5, 0.0])
    env.reset(seed=0)
    ops = [env.step([2, 1])[4]["op"] for _ in range(400)]
    assert set(ops) == {0, 1} and 0.45 < ops.count(1) / 400 < 0.55 and env.predict_probability == 0.0
    env = RandomGate(OpCostWrapper(TickEnv(), pathways=THREE_PATHWAYS), probabilities=[0.2, 0.3, 0.5])
    env.reset(seed=0)
    counts = np.bincount([env.step([0, 1])[4]["op"] for _ in range(2000)], minlength=3) / 2000
    assert np.allclose(counts, [0.2, 0.3, 0.5], atol=0.03) and env.predict_probability == pytest.approx(0.5)
    cartpole = RandomGate(OpCostWrapper(gym.make("CartPole-v1"), pathways=THREE_PATHWAYS), probabilities=[0.2, 0.3, 0.5])
    assert gym.make(cartpole.spec).get_wrapper_attr("predict_probability") == pytest.approx(0.5)
    check_env(cartpole, skip_render_check=True)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"probabilities": [0.5, 0.5]}, r"probabilities must give each of the 3 pathways a probability, summing to 1, "
                                        r"actual value: \[0.5, 0.5\]"),
        ({"probabilities": [0.7, 0.7, -0.4]}, "summing to 1"),
        ({"probabilities": [0.5, 0.4, 0.0]}, "summing to 1"),
        ({}, "^give RandomGate one of predict_probability and probabilities$"),
        ({"predict_probability": 0.5, "probabilities": [0.5, 0.5, 0.0]}, "^give RandomGate one of"),
    ],
)
def test_random_gate_bad_probabilities(kwargs, message):
    from opcost_gym import RandomGate

    with pytest.raises(ValueError, match=message):
        RandomGate(OpCostWrapper(TickEnv(), pathways=THREE_PATHWAYS), **kwargs)


@pytest.mark.parametrize("probability, observed", [(0.0, True), (1.0, False)])
def test_random_gate_at_the_ends_of_its_range(probability, observed):
    from opcost_gym import RandomGate

    env = RandomGate(OpCostWrapper(gym.make("CartPole-v1")), predict_probability=probability)
    env.reset(seed=0)
    assert all(env.step([1 - int(observed), 0])[4]["observed"] == observed for _ in range(5))
    rebuilt = gym.make(env.spec)
    assert rebuilt.get_wrapper_attr("predict_probability") == probability


def test_masked_observation_last_starts_from_the_reset_observation():
    env = tick_env(masked_obs="last")
    env.step([OBSERVE, 1])
    env.step([OBSERVE, 2])
    env.reset(seed=1)
    obs, *_ = env.step([PREDICT, 0])
    np.testing.assert_array_equal(obs["obs"], [0, 0])  # the reset's observation, not tick 2's


@pytest.mark.parametrize(
    "inner, action, flat",
    [
        (spaces.Dict({"move": spaces.Discrete(3), "fire": spaces.Discrete(2)}), {"move": 2, "fire": 1}, [0, 1, 0, 0, 1]),
        (spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3))), (1, 2), [0, 1, 0, 0, 1]),
    ],
)
def test_dict_and_tuple_actions_go_through_a_dict(inner, action, flat):
    env = OpCostWrapper(SpaceEnv(spaces.Discrete(4), inner))
    assert env.action_space == spaces.Dict({"op": spaces.Discrete(2), "action": inner})
    assert env.observation_space["prev_action"] == spaces.flatten_space(inner)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["prev_action"], np.zeros(len(flat)))
    obs, *_ = env.step({"op": PREDICT, "action": action})
    np.testing.assert_array_equal(obs["prev_action"], flat)
    assert obs["observed"][0] == 0 and env.observation_space.contains(obs)


class RecordingSpaceEnv(SpaceEnv):
    def step(self, action):
        self.last_action = action
        return super().step(action)


def test_discrete_action_with_a_start():
    env = OpCostWrapper(RecordingSpaceEnv(spaces.Discrete(4), spaces.Discrete(3, start=2)))
    assert env.action_space == spaces.MultiDiscrete([2, 3], start=[0, 2])
    env.reset(seed=0)
    obs, *_ = env.step([OBSERVE, 4])
    assert env.unwrapped.last_action == 4 and obs["prev_action"] == 4
    for action in ([OBSERVE, 1], [OBSERVE, 5]):
        with pytest.raises(ValueError, match="action must lie in the action space"):
            env.step(action)


def test_multidiscrete_action_with_a_start():
    inner = spaces.MultiDiscrete([3, 2], start=[-1, 5])
    env = OpCostWrapper(RecordingSpaceEnv(spaces.Discrete(4), inner))
    assert env.action_space == spaces.MultiDiscrete([2, 3, 2], start=[0, -1, 5])
    env.reset(seed=0)
    obs, *_ = env.step([PREDICT, -1, 6])
    np.testing.assert_array_equal(env.unwrapped.last_action, [-1, 6])
    np.testing.assert_array_equal(obs["prev_action"], [-1, 6])
    with pytest.raises(ValueError, match="action must lie in the action space"):
        env.step([PREDICT, 2, 6])


def test_default_lam_is_zero():
    env = tick_env()
    _, reward, _, _, info = env.step([PREDICT, 0])
    assert env.lam == 0.0 and reward == info["reward_ext"] == 1.0


def test_asynchronous_with_pathways_of_their_own_is_refused():
    pathways = (Pathway("look", 3, 3.0, True), Pathway("guess", 1, 1.0, False))
    with pytest.raises(ValueError, match="^asynchronous shapes the default pathways only; these pathways set their own"):
        OpCostWrapper(gym.make("CartPole-v1"), pathways, asynchronous=True)
    with pytest.raises(ValueError, match="^asynchronous shapes the default pathways only"):
        gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-RandomTicks-v0", asynchronous=True)


def test_pathways_given_as_tuples():
    env = OpCostWrapper(TickEnv(), pathways=[("look", 1, 2.0, True), ("guess", 1, 1.0, False)])
    assert env.pathways == (Pathway("look", 1, 2.0, True), Pathway("guess", 1, 1.0, False))


def test_spec_rebuilds_every_wrapper_setting():
    pathways = (Pathway("look", 3, 3.0, True), Pathway("glance", 2, 2.0, True), Pathway("guess", 1, 1.0, False))
    env = OpCostWrapper(gym.make("CartPole-v1"), pathways, k=5, lam=0.3, cost_form="penalty",
                        delay_action=0, masked_obs="last")
    rebuilt = gym.make(env.spec)
    for name, value in (("pathways", pathways), ("lam", 0.3), ("cost_form", "penalty"), ("masked_obs", "last"),
                        ("_delay_action", 0)):
        assert rebuilt.get_wrapper_attr(name) == value, name
    defaults = gym.make(OpCostWrapper(gym.make("CartPole-v1"), k=5, asynchronous=True).spec)
    assert defaults.get_wrapper_attr("pathways")[0] == Pathway("observe", 5, 5.0, True)


class OptionsEnv(TickEnv):
    def reset(self, *, seed=None, options=None):
        self.options = options
        return super().reset(seed=seed)


def test_reset_passes_seed_and_options_through():
    env = OpCostWrapper(OptionsEnv())
    env.reset(seed=3, options={"start": 2})
    assert env.unwrapped.options == {"start": 2} and env.unwrapped.np_random_seed == 3


def test_masked_tuple_observations_are_fresh_zeros():
    obs_space = spaces.Tuple((spaces.Box(-1.0, 1.0, (2,), np.float32), spaces.Discrete(3)))
    env = OpCostWrapper(SpaceEnv(obs_space, spaces.Discrete(2)))
    env.reset(seed=0)
    first, *_ = env.step([PREDICT, 0])
    np.testing.assert_array_equal(first["obs"][0], [0.0, 0.0])
    assert first["obs"][1] == 0 and env.observation_space.contains(first)
    first["obs"][0][:] = 7.0
    second, *_ = env.step([PREDICT, 0])
    np.testing.assert_array_equal(second["obs"][0], [0.0, 0.0])


def test_multidiscrete_keeps_the_inner_dtype():
    env = OpCostWrapper(RecordingSpaceEnv(spaces.Discrete(4), spaces.MultiDiscrete([3, 2], dtype=np.int32)))
    assert env.action_space.dtype == np.int32
    env.reset(seed=0)
    env.step([OBSERVE, 2, 1])
    assert env.unwrapped.last_action.dtype == np.int32


class OddSpace(spaces.Space):
    def contains(self, x):
        return True


def test_spaces_that_are_not_gymnasiums_are_refused():
    with pytest.raises(TypeError, match="^env.observation_space must be made of gymnasium's own spaces"):
        OpCostWrapper(SpaceEnv(spaces.Dict({"odd": OddSpace()}), spaces.Discrete(2)))
    env = TickEnv()
    env.action_space = "left or right"
    with pytest.raises(TypeError, match="^env.action_space must be a gymnasium Space, actual value: 'left or right'"):
        OpCostWrapper(env)


def test_cost_form_is_fixed_at_construction():
    env = tick_env(cost_form="penalty")
    with pytest.raises(AttributeError, match="cost_form is fixed at construction \\(it is 'penalty'\\)"):
        env.cost_form = "bonus"
    _, _, _, _, info = env.step([PREDICT, 0])
    assert env.cost_form == "penalty" and info["reward_ops"] == -0.5


class SolveOrWait(gym.Env):
    """Action 1 solves the task (reward 1, terminated); action 0 waits (reward 0) until the time limit."""

    observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), float(action == 1), action == 1, False, {}


def gate_return(cost_form: str, lam: float, actions, gamma: float = 0.99, limit: int = 100) -> float:
    """The gate stream's discounted return of repeating ``actions`` from reset, as ``OpCostPPO`` sees
    it: a time-limit truncation is bootstrapped with the value of going on forever the same way."""
    env = gym.wrappers.TimeLimit(OpCostWrapper(SolveOrWait(), lam=lam, cost_form=cost_form), limit)
    env.reset(seed=0)
    total, discount = 0.0, 1.0
    while True:
        _, reward, terminated, truncated, info = env.step(actions)
        total += discount * reward
        discount *= gamma
        if terminated:
            return total
        if truncated:
            return total + discount * reward / (1 - gamma)


@pytest.mark.parametrize("lam", [0.005, 0.02, 0.1, 0.5])
def test_only_the_bonus_pays_the_gate_for_waiting_until_the_time_limit(lam):
    solve, wait = [OBSERVE, 1], [PREDICT, 0]
    # the paper's bonus: waiting is worth lam / (1 - gamma) = 100 lam, solving at once 1 + lam * 0
    assert gate_return("bonus", lam, wait) == pytest.approx(100 * lam)
    assert gate_return("bonus", lam, solve) == 1.0
    for form in ("charge", "penalty"):
        assert gate_return(form, lam, wait) <= 0.0 < gate_return(form, lam, solve) == pytest.approx(1.0 - lam), form


def test_a_box_action_in_the_box_layout_picks_the_pathway_by_its_first_entry():
    env = OpCostWrapper(gym.make("Pendulum-v1"), action_layout="box")
    assert env.action_space == gym.spaces.Box(np.array([0, -2], np.float32), np.array([2, 2], np.float32))
    env.reset(seed=0)
    decoded = []
    for first in (0.0, 0.99, 1.0, 1.7, 2.0):
        _, _, _, _, info = env.step(np.array([first, 0.5], np.float32))
        decoded.append(info["op"])
    assert decoded == [0, 0, 1, 1, 1]  # floor, the top of the range belonging to the last pathway
    obs, *_ = env.step(np.array([0.0, -1.25], np.float32))
    assert obs["prev_action"].tolist() == [-1.25]
    with pytest.raises(ValueError, match="action must lie in the action space"):
        env.step(np.array([2.5, 0.0], np.float32))
    check_env(OpCostWrapper(gym.make("Pendulum-v1"), action_layout="box"), skip_render_check=True)


@pytest.mark.parametrize("inner, message", [
    (gym.spaces.Discrete(3), "action_layout='box' needs a one-dimensional float Box action space"),
    (gym.spaces.Box(0, 1, (2, 2)), "action_layout='box' needs a one-dimensional float Box action space"),
])
def test_the_box_layout_needs_a_flat_float_box(inner, message):
    class Env(gym.Env):
        observation_space = gym.spaces.Box(0, 1, (1,))
        action_space = inner

    with pytest.raises(ValueError, match=message):
        OpCostWrapper(Env(), action_layout="box")
    with pytest.raises(ValueError, match=r"^action_layout must be one of \('dict', 'box'\), actual value: 'flat'$"):
        OpCostWrapper(gym.make("Pendulum-v1"), action_layout="flat")


CONTINUOUS = ["Pendulum-v1", "MountainCarContinuous-v0"]


@pytest.mark.parametrize("env_id", CONTINUOUS)
@pytest.mark.parametrize("algo", ["PPO", "SAC", "TD3"])
def test_stock_sb3_trains_on_a_box_action_in_the_box_layout(algo, env_id):
    import stable_baselines3

    env = OpCostWrapper(gym.make(env_id), action_layout="box", lam=0.1, cost_form="charge")
    check_env(env, skip_render_check=True)
    kwargs = dict(n_steps=32, batch_size=32) if algo == "PPO" else dict(learning_starts=16, batch_size=16)
    model = getattr(stable_baselines3, algo)("MultiInputPolicy", env, seed=0, device="cpu", **kwargs)
    model.learn(64)
    assert model.num_timesteps == 64


@pytest.mark.parametrize("env_id", CONTINUOUS)
def test_the_two_stream_agent_trains_a_gaussian_actor_beside_its_categorical_gate(env_id):
    from opcost_gym.sb3 import OpCostPolicy, OpCostPPO

    env = opcost_gym.make(env_id, action_layout="box", lam=0.1, cost_form="charge")
    model = OpCostPPO(OpCostPolicy, env, n_steps=64, batch_size=64, hold_gate=False, seed=0, device="cpu")
    policy = model.policy
    assert policy.continuous and policy.actor_net[-1].out_features == 1 and policy.gate_net[-1].out_features == 2
    log_std = policy.log_std.detach().clone()
    model.learn(512)
    assert model.num_timesteps == 512 and not th.equal(log_std, policy.log_std.detach())
    buffer = model.rollout_buffer
    pathways = buffer.actions[..., 0]
    assert set(np.unique(pathways)) <= {0.0, 1.0} and 0 < pathways.mean() < 1  # the gate's draws, stored whole
    hidden = th.zeros(1, 4, policy.hidden_size)
    obs = policy.obs_to_tensor({key: np.stack([value] * 4) for key, value in env.reset(seed=0)[0].items()})[0]
    out = policy.evaluate_streams(obs, th.tensor([[0.0, 0.3], [1.0, -0.3], [0.0, 5.0], [1.0, 0.0]]), hidden, th.ones(4))
    distribution = policy.actor_distribution(policy.unroll(obs, hidden, th.ones(4))[0])
    expected = th.distributions.Normal(distribution.mean, distribution.stddev).log_prob(th.tensor([[0.3], [-0.3], [5.0], [0.0]]))
    th.testing.assert_close(out.actor_log_prob, expected.sum(dim=1))  # the action as drawn, outside the box too
    th.testing.assert_close(out.actor_entropy, distribution.entropy().sum(dim=1))
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))


def test_reference_gates_play_a_gaussian_actor():
    from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
    from opcost_gym.sb3.gates import CoinGate, ForeseenErrorGate, HindsightGate, fit_foreseen_error, play

    env = opcost_gym.make("Pendulum-v1", action_layout="box", cost_form="charge")
    model = OpCostPPO(OpCostPolicy, env, n_steps=64, batch_size=64, seed=0, device="cpu")
    head = fit_foreseen_error(model, env, 0.5, episodes=1, rounds=1, epochs=1)
    assert head.continuous and head.action_dims == [1]  # it reads Pendulum's torque as it is
    for gate in (CoinGate(0.5), HindsightGate(0.5, "kl"), ForeseenErrorGate(head, 0.5)):
        episodes = play(model, env, gate, episodes=1, seed=0)
        assert episodes[0]["steps"] == 200 and 0.3 < episodes[0]["prediction_rate"] < 0.7


def test_the_random_gate_draws_the_pathway_of_a_box_layout():
    from opcost_gym import RandomGate

    env = RandomGate(OpCostWrapper(gym.make("Pendulum-v1"), action_layout="box"), predict_probability=0.5)
    env.reset(seed=0)
    ops = [env.step(np.array([0.0, 0.3], np.float32))[4]["op"] for _ in range(200)]
    assert set(ops) == {0, 1} and 0.4 < np.mean(ops) < 0.6
    check_env(env, skip_render_check=True)
