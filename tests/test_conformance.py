"""Every registered OpCost id, and a wrapped env of each space type, conforms to Gymnasium and SB3."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env, data_equivalence
from minigrid.minigrid_env import MiniGridEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import opcost_gym
from opcost_gym import CategoricalTicks, OpCostWrapper, Pathway
from opcost_gym.envs.minigrid import (FastAgentView, FastDynamicObstaclesEnv, FastMultiRoomEnv, MiniGridAdapter,
                                     ProgressReward, agent_view)
from opcost_gym.envs.vizdoom import DownscaleScreen, ScaleGameVariables
from opcost_gym.envs.vizdoom import monsters_on_screen
from tests.envs import SPACE_CASES, SpaceEnv

REGISTERED_IDS = sorted(
    env_id for env_id, spec in gym.registry.items() if str(spec.entry_point).startswith("opcost_gym")
)


def make_space_env(case: str) -> gym.Env:
    observation_space, action_space = SPACE_CASES[case]
    return OpCostWrapper(
        gym.make("OpCostTest-Space-v0", observation_space=observation_space, action_space=action_space), k=3
    )


ENV_FACTORIES = {env_id: (lambda env_id=env_id: gym.make(env_id)) for env_id in REGISTERED_IDS}
ENV_FACTORIES.update({case: (lambda case=case: make_space_env(case)) for case in SPACE_CASES})
ENV_FACTORIES["random-time-dynamic-obstacles"] = lambda: gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0",
                                                                  observe_ticks=(1, 3))
ENV_FACTORIES["random-time-categorical"] = lambda: OpCostWrapper(
    gym.make("OpCostTest-Space-v0", observation_space=SPACE_CASES["multidiscrete-action-dict-obs"][0],
             action_space=spaces.Discrete(2)),
    pathways=[Pathway("observe", CategoricalTicks((1, 4), (0.5, 0.5)), 2.0, True), Pathway("predict", 1, 1.0, False)])
SB3_FACTORIES = {name: factory for name, factory in ENV_FACTORIES.items() if "box-action" not in name}


def rollout(env: gym.Env, seed: int, steps: int = 30) -> list:
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    for _ in range(steps):
        assert env.observation_space.contains(obs)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        trace.append((obs, reward, terminated, truncated, info["op"], info["ticks"]))
        if terminated or truncated:
            obs, _ = env.reset()
            trace.append(obs)
    assert env.observation_space.contains(obs)
    return trace


def test_all_paper_ids_are_registered():
    assert set(opcost_gym.envs.OPCOST_IDS) <= set(REGISTERED_IDS)


def test_multiroom_n4_s5_has_four_rooms():
    env = gym.make("OpCost-MiniGrid-MultiRoom-N4-S5-v0")
    for seed in range(5):
        env.reset(seed=seed)
        assert len(env.unwrapped.rooms) == 4


@pytest.mark.parametrize("name", ENV_FACTORIES)
def test_gymnasium_check_env(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(ENV_FACTORIES[name](), skip_render_check=True)


@pytest.mark.parametrize("name", SB3_FACTORIES)
def test_sb3_check_env(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_check_env(SB3_FACTORIES[name]())


@pytest.mark.parametrize("name", ENV_FACTORIES)
def test_same_seed_same_rollout(name):
    first, second = ENV_FACTORIES[name](), ENV_FACTORIES[name]()
    assert data_equivalence(rollout(first, seed=3), rollout(second, seed=3))
    assert not data_equivalence(rollout(first, seed=3), rollout(second, seed=4))


@pytest.mark.parametrize("name", ENV_FACTORIES)
def test_pickle_round_trip(name):
    env = ENV_FACTORIES[name]()
    env.reset(seed=0)
    copy = pickle.loads(pickle.dumps(env))
    assert data_equivalence(rollout(env, seed=5), rollout(copy, seed=5))


@pytest.mark.parametrize("name", ENV_FACTORIES)
def test_make_from_spec_rebuilds(name):
    env = ENV_FACTORIES[name]()
    rebuilt = gym.make(env.spec)
    assert str(rebuilt).count("OpCostWrapper") == 1
    assert rebuilt.observation_space == env.observation_space and rebuilt.action_space == env.action_space
    assert data_equivalence(rollout(env, seed=1), rollout(rebuilt, seed=1))


def test_make_passes_wrapper_kwargs():
    env = gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", lam=0.3, k=5, asynchronous=True, cost_form="penalty")
    wrapper = env.get_wrapper_attr("pathways")
    assert wrapper[0].time_cost == 5 and env.get_wrapper_attr("lam") == 0.3
    assert gym.make(env.spec).get_wrapper_attr("cost_form") == "penalty"


def step_vector(vec, n_envs: int, steps: int = 10):
    vec.action_space.seed(0)
    for _ in range(steps):
        vec.step(vec.action_space.sample())


@pytest.mark.parametrize("name", ENV_FACTORIES)
def test_gymnasium_vector_envs(name):
    for vector_cls in (gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv):
        vec = vector_cls([ENV_FACTORIES[name]] * 2)
        obs, _ = vec.reset(seed=0)
        assert vec.observation_space.contains(obs)
        step_vector(vec, 2)
        vec.set_attr("lam", 0.5)
        assert list(vec.get_attr("lam")) == [0.5, 0.5]
        vec.close()


@pytest.mark.parametrize("name", SB3_FACTORIES)
def test_sb3_vector_envs(name):
    for vec in (DummyVecEnv([SB3_FACTORIES[name]] * 2), SubprocVecEnv([SB3_FACTORIES[name]] * 2, "fork")):
        vec.seed(0)
        obs = vec.reset()
        assert set(obs) == set(vec.observation_space.spaces)
        for _ in range(10):
            vec.step(np.array([vec.action_space.sample() for _ in range(2)]))
        vec.env_method("set_lam", 0.5)
        assert vec.env_method("get_wrapper_attr", "lam") == [0.5, 0.5]
        vec.close()


@pytest.mark.parametrize("make_minigrid", ["dynamic_obstacles", "four_rooms"])  # a fixed goal, a drawn one
def test_progress_reward_pays_each_cell_nearer_the_goal(make_minigrid):
    from minigrid.envs import DynamicObstaclesEnv, FourRoomsEnv

    make = {"dynamic_obstacles": lambda: DynamicObstaclesEnv(size=8, n_obstacles=4), "four_rooms": FourRoomsEnv}
    def distance(env) -> int:  # found afresh on every step
        grid, (x, y) = env.unwrapped.grid, env.unwrapped.agent_pos
        goal = [(i % grid.width, i // grid.width) for i, cell in enumerate(grid.grid) if cell and cell.type == "goal"]
        return abs(int(x) - goal[0][0]) + abs(int(y) - goal[0][1])

    plain, shaped = (MiniGridAdapter(make[make_minigrid]()) for _ in range(2))
    shaped = ProgressReward(shaped, scale=0.25)
    actions = np.random.default_rng(3).integers(3, size=400)
    episodes, moved = 0, 0
    plain.reset(seed=7)
    shaped.reset(seed=7)
    before = distance(shaped)
    for action in actions:
        _, reward, terminated, truncated, _ = plain.step(int(action))
        _, shaped_reward, shaped_terminated, shaped_truncated, _ = shaped.step(int(action))
        assert (shaped_terminated, shaped_truncated) == (terminated, truncated)
        now = distance(shaped)
        assert shaped_reward == pytest.approx(reward + 0.25 * (before - now))
        moved += before != now
        before = now
        if terminated or truncated:
            episodes += 1
            plain.reset(seed=7 + episodes)
            shaped.reset(seed=7 + episodes)
            before = distance(shaped)
    assert episodes >= 2 and moved > 0


@pytest.mark.parametrize(
    "minigrid_env",
    [
        "dynamic_obstacles",  # sees through walls
        "multi_room",  # walls and closed doors hide what is behind them
        "door_key",  # the agent carries the key it picked up
        "door_key_view_5",  # a smaller view
    ],
)
def test_fast_agent_view_gives_minigrids_observation(minigrid_env):
    from minigrid.envs import DoorKeyEnv, DynamicObstaclesEnv, MultiRoomEnv

    make = {
        "dynamic_obstacles": lambda: DynamicObstaclesEnv(size=8, n_obstacles=4),
        "multi_room": lambda: MultiRoomEnv(minNumRooms=6, maxNumRooms=6, maxRoomSize=10),
        "door_key": lambda: DoorKeyEnv(size=6),
        "door_key_view_5": lambda: DoorKeyEnv(size=8, agent_view_size=5),
    }[minigrid_env]
    env = make()
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(env.action_space.n, size=3000)
    states = set()
    for step, action in enumerate(actions):
        expected = env.gen_obs()["image"]
        np.testing.assert_array_equal(agent_view(env), expected, err_msg=f"step {step}")
        states.add((env.agent_dir, env.carrying is not None, bool((expected == 0).all(axis=2).any())))
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()
    assert {direction for direction, _, _ in states} == {0, 1, 2, 3}
    if minigrid_env.startswith("door_key"):
        assert any(carrying for _, carrying, _ in states)
    if minigrid_env != "dynamic_obstacles":
        assert any(hidden for _, _, hidden in states)


@pytest.mark.parametrize("env_id", ["OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", "OpCost-MiniGrid-MultiRoom-N6-v0"])
def test_registered_minigrid_envs_observe_through_the_fast_view(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    assert isinstance(unwrapped, FastAgentView)
    obs, *_ = env.step([0, 1])
    np.testing.assert_array_equal(obs["image"], MiniGridEnv.gen_obs(unwrapped)["image"])


@pytest.mark.parametrize("name", ["dynamic_obstacles", "multi_room"])
def test_fast_minigrid_envs_step_as_minigrids_do(name):
    from minigrid.envs import DynamicObstaclesEnv, MultiRoomEnv

    fast_class, plain_class, kwargs = {
        "dynamic_obstacles": (FastDynamicObstaclesEnv, DynamicObstaclesEnv, dict(size=8, n_obstacles=4)),
        "multi_room": (FastMultiRoomEnv, MultiRoomEnv, dict(minNumRooms=6, maxNumRooms=6, maxRoomSize=10)),
    }[name]
    fast, plain = fast_class(**kwargs), plain_class(**kwargs)
    for env in (fast, plain):
        env.reset(seed=0)
    episodes = 1
    for step, action in enumerate(np.random.default_rng(0).integers(3, size=3000)):
        (fast_obs, *fast_rest), (plain_obs, *plain_rest) = fast.step(int(action)), plain.step(int(action))
        np.testing.assert_array_equal(fast_obs["image"], plain_obs["image"], err_msg=f"step {step}")
        assert fast_rest == plain_rest and fast.agent_pos == plain.agent_pos, f"step {step}"
        assert [o.cur_pos for o in getattr(fast, "obstacles", [])] == [o.cur_pos for o in getattr(plain, "obstacles", [])]
        if fast_rest[1] or fast_rest[2]:
            episodes += 1
            for env in (fast, plain):
                env.reset()
    assert episodes > 10  # new layouts, placed by place_obj, compared too
    for env in (fast, plain):  # every draw rejected: max_tries + 1 of them, then the error
        with pytest.raises(RecursionError, match="rejection sampling failed in place_obj"):
            env.place_obj(None, reject_fn=lambda env, pos: True, max_tries=5)
    assert fast.np_random.integers(2**62) == plain.np_random.integers(2**62)


@pytest.mark.parametrize("factor", [0, 3, 5])
def test_downscale_screen_needs_a_factor_that_divides_the_screen(factor):
    screen = SpaceEnv(spaces.Dict({"screen": spaces.Box(0, 255, (6, 8, 3), np.uint8)}), spaces.Discrete(2))
    with pytest.raises(ValueError, match=f"factor must be >= 1 and divide the screen size 6x8, actual value: {factor}"):
        DownscaleScreen(screen, factor=factor)


def test_downscale_screen_averages_blocks():
    env = DownscaleScreen(SpaceEnv(spaces.Dict({"screen": spaces.Box(0, 255, (2, 4, 1), np.uint8)}), spaces.Discrete(2)))
    screen = np.array([[0, 2, 10, 20], [4, 6, 30, 40]], np.uint8)[..., None]
    np.testing.assert_array_equal(env.observation({"screen": screen})["screen"][..., 0], [[3, 25]])


@pytest.mark.parametrize("factor", [1, 2, 4])
def test_downscale_screen_is_the_floor_of_each_blocks_mean(factor):
    space = spaces.Box(0, 255, (8, 12, 3), np.uint8)
    env = DownscaleScreen(SpaceEnv(spaces.Dict({"screen": space}), spaces.Discrete(2)), factor=factor)
    screen = np.random.default_rng(factor).integers(0, 256, space.shape, dtype=np.uint8)
    means = screen.reshape(8 // factor, factor, 12 // factor, factor, 3).mean(axis=(1, 3))
    small = env.observation({"screen": screen})["screen"]
    assert small.dtype == np.uint8 and small.shape == env.observation_space["screen"].shape
    np.testing.assert_array_equal(small, np.floor(means))
    np.testing.assert_array_equal(env.last_screen, small)


@pytest.mark.parametrize("factor", [1, 2, 4])
def test_grey_downscale_screen_is_the_floor_of_each_blocks_mean_over_the_colours(factor):
    space = spaces.Box(0, 255, (8, 12, 3), np.uint8)
    env = DownscaleScreen(SpaceEnv(spaces.Dict({"screen": space}), spaces.Discrete(2)), factor=factor, grey=True)
    screen = np.random.default_rng(factor).integers(0, 256, space.shape, dtype=np.uint8)
    means = screen.reshape(8 // factor, factor, 12 // factor, factor, 3).mean(axis=(1, 3, 4))
    small = env.observation({"screen": screen})["screen"]
    assert env.observation_space["screen"].shape == (8 // factor, 12 // factor, 1) == small.shape
    np.testing.assert_array_equal(small[..., 0], np.floor(means))


@pytest.mark.parametrize("grey", [False, True])
@pytest.mark.parametrize("factor", [8, 16])
def test_downscale_screen_sums_large_white_blocks_without_overflow(factor, grey):
    space = spaces.Box(0, 255, (16, 32, 3), np.uint8)
    env = DownscaleScreen(SpaceEnv(spaces.Dict({"screen": space}), spaces.Discrete(2)), factor=factor, grey=grey)
    screen = np.full(space.shape, 255, np.uint8)
    screen[0, 0] = 0  # one dark pixel: the top-left block falls below 255
    axes = (1, 3, 4) if grey else (1, 3)
    means = screen.reshape(16 // factor, factor, 32 // factor, factor, 3).mean(axis=axes)
    means = means.reshape(env.observation_space["screen"].shape)
    small = env.observation({"screen": screen})["screen"]
    np.testing.assert_array_equal(small, np.floor(means))
    assert small[0, 0, 0] < 255 == small.max()


def test_scale_game_variables_divides_by_the_full_values_and_checks_them():
    inner = SpaceEnv(spaces.Dict({"gamevariables": spaces.Box(-np.inf, np.inf, (2,), np.float32)}), spaces.Discrete(2))
    env = ScaleGameVariables(inner, (26.0, 100.0))
    np.testing.assert_allclose(env.observation({"gamevariables": np.array([13.0, 100.0], np.float32)})["gamevariables"],
                               [0.5, 1.0])
    for full in ((26.0,), (26.0, 0.0)):
        with pytest.raises(ValueError, match="full must hold a value > 0 for each of the 2 game variables"):
            ScaleGameVariables(inner, full)


SHORT_EPISODES = {env_id: ({"max_steps": 10} if "MiniGrid" in env_id or "ALE" in env_id else {}) for env_id in REGISTERED_IDS}


def first_episode_end(vec, steps: int = 300):
    vec.action_space.seed(0)
    for _ in range(steps):
        _, _, terminated, truncated, info = vec.step(vec.action_space.sample())
        if (terminated | truncated).any():
            return terminated | truncated, info
    raise AssertionError(f"no episode ended in {steps} steps")


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("env_id", REGISTERED_IDS)
def test_make_vec_on_every_registered_id(env_id, mode):
    single = gym.make(env_id)
    vecs = [gym.make_vec(env_id, num_envs=4, vectorization_mode=mode, **SHORT_EPISODES[env_id]) for _ in range(2)]
    try:
        vec = vecs[0]
        assert vec.single_observation_space == single.observation_space
        assert vec.single_action_space == single.action_space
        first, second = (v.reset(seed=7)[0] for v in vecs)
        assert data_equivalence(first, second) and vec.observation_space.contains(first)
        vec.set_attr("lam", 0.25)
        assert list(vec.get_attr("lam")) == [0.25] * 4
        ended, info = first_episode_end(vec)
        np.testing.assert_array_equal(info["_opcost_episode"], ended)
        assert (info["opcost_episode"]["steps"][ended] >= 1).all()
        _, _, terminated, truncated, _ = vec.step(vec.action_space.sample())  # the next step resets them
        assert not (terminated | truncated)[ended].any()
    finally:
        for v in vecs:
            v.close()


# SB3's NatureCNN needs 36 pixels a side, and the glance preset's view is 30x40
STOCK_SB3_IDS = [env_id for env_id in REGISTERED_IDS if "Glance" not in env_id]


@pytest.mark.parametrize("algo, policy", [("PPO", "MultiInputPolicy"), ("RecurrentPPO", "MultiInputLstmPolicy")])
@pytest.mark.parametrize("env_id", STOCK_SB3_IDS)
def test_stock_sb3_policies_train_on_every_registered_id(env_id, algo, policy):
    import sb3_contrib
    import stable_baselines3

    algo_class = getattr(stable_baselines3, algo, None) or getattr(sb3_contrib, algo)
    model = algo_class(policy, gym.make(env_id), n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(256)  # four rollouts and updates
    assert model.num_timesteps == 256
    assert any(not th.equal(a, b.detach()) for a, b in zip(before, model.policy.parameters()))


def test_the_labels_buffer_leaves_the_observation_alone_and_shows_the_monsters_on_screen():
    plain = opcost_gym.make("OpCost-Vizdoom-DefendCenter-v1")
    labelled = opcost_gym.make("OpCost-Vizdoom-DefendCenter-v1", labels=True)
    assert labelled.observation_space == plain.observation_space
    seen = []
    for env in (plain, labelled):
        env.reset(seed=3)
    for step in range(60):
        action = (step % 2, step % 4)
        observations = [env.step(action)[0] for env in (plain, labelled)]
        np.testing.assert_array_equal(observations[0]["screen"], observations[1]["screen"])
        facts = monsters_on_screen(labelled.unwrapped)
        labels = [label for label in labelled.unwrapped.state.labels if label.object_name != "DoomPlayer"]
        assert facts["monsters_in_view"] == len(labels)
        if labels:
            assert facts["monster_distance"] > 0 and facts["monster_height"] == max(label.height for label in labels)
        else:
            assert facts["monster_distance"] is None and facts["monster_height"] is None
        seen.append(facts["monsters_in_view"])
    assert max(seen) > 0
    for env in (plain, labelled):
        env.close()
