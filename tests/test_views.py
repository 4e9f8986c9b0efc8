"""Observing pathways that see through a view: each view's space, masking, seeding, checks and
pickling, and the policy's encoder per view, on a vector env, a Dict env and a pixel env."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env, data_equivalence

import opcost_gym
from opcost_gym import OpCostWrapper, Pathway
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
from opcost_gym.views import Crop, Downscale, GaussianNoise, Transform
from tests.envs import SpaceEnv

def doubled_level(obs):
    return obs["level"][:1] * 2


IMAGE = spaces.Dict({"screen": spaces.Box(0, 255, (48, 64, 3), np.uint8), "level": spaces.Box(0.0, 1.0, (2,), np.float32)})
VIEWS = {
    "downscale": (Downscale(2, grey=True, key="screen"), spaces.Box(0, 255, (24, 32, 1), np.uint8)),
    "crop": (Crop(2, 4, 4, 4, key="screen"), spaces.Box(0, 255, (4, 4, 3), np.uint8)),
    "noise": (GaussianNoise(0.3, key="level"), IMAGE["level"]),
    "transform": (Transform(doubled_level, spaces.Box(0.0, 2.0, (1,), np.float32)),
                  spaces.Box(0.0, 2.0, (1,), np.float32)),
}


def glance_env(view, masked_obs="zeros") -> OpCostWrapper:
    return OpCostWrapper(SpaceEnv(IMAGE, spaces.Discrete(2)), masked_obs=masked_obs, pathways=[
        Pathway("observe", 1, 4.0, True), Pathway("glance", 1, 1.0, True, view=view), Pathway("predict", 1, 0.25, False)])


@pytest.mark.parametrize("name", VIEWS)
def test_a_view_delivers_into_its_own_key_and_masks_the_rest(name):
    view, space = VIEWS[name]
    env = glance_env(view)
    assert env.observation_space["glance"] == space
    assert env.pathway_keys == (("level", "screen"), ("glance",), ())  # a Dict space sorts its keys
    obs, _ = env.reset(seed=0)
    assert not obs["glance"].any() and obs["screen"].any()  # reset observes through the first pathway
    obs, *_ = env.step([1, 0])
    assert space.contains(obs["glance"]) and not obs["screen"].any() and not obs["level"].any()
    inner = env.unwrapped.last_obs
    if name == "downscale":
        assert obs["glance"][0, 0, 0] == inner["screen"][:2, :2].sum() // 12
    if name == "crop":
        np.testing.assert_array_equal(obs["glance"], inner["screen"][2:6, 4:8])
    if name == "transform":
        np.testing.assert_array_equal(obs["glance"], inner["level"][:1] * 2)
    obs, *_ = env.step([0, 0])
    assert not obs["glance"].any() and obs["screen"].any()
    obs, *_ = env.step([2, 0])
    assert not any(obs[key].any() for key in ("glance", "screen", "level"))


@pytest.mark.parametrize("name", VIEWS)
def test_a_view_env_passes_the_checkers_reruns_the_same_and_pickles(name):
    env = glance_env(VIEWS[name][0])
    check_env(env, skip_render_check=True)

    def rollout(env):
        env.action_space.seed(3)
        trace = [env.reset(seed=5)[0]]
        for _ in range(12):
            trace.append(env.step(env.action_space.sample())[0])
        return trace

    assert data_equivalence(rollout(glance_env(VIEWS[name][0])), rollout(glance_env(VIEWS[name][0])))
    assert pickle.loads(pickle.dumps(env)).observation_space == env.observation_space


def test_the_last_delivery_of_a_view_is_kept_where_masked_obs_is_last():
    env = glance_env(VIEWS["crop"][0], masked_obs="last")
    env.reset(seed=0)
    glanced, *_ = env.step([1, 0])
    predicted, *_ = env.step([2, 0])
    np.testing.assert_array_equal(predicted["glance"], glanced["glance"])


@pytest.mark.parametrize("view, message", [
    (Downscale(5, key="screen"), "factor must be an integer >= 1 that divides 48x64"),
    (Downscale(2), "needs key=, one of"),
    (Crop(46, 0, 4, 4, key="screen"), "does not lie inside the 48x64 image"),
    (GaussianNoise(0.1, key="screen"), "needs a float Box"),
    (Downscale(2, key="nope"), "key 'nope' is not a key"),
])
def test_a_view_that_does_not_fit_the_observation_is_refused(view, message):
    with pytest.raises(ValueError, match=message):
        glance_env(view)


def test_a_view_needs_an_observing_pathway_and_a_key_of_its_own():
    with pytest.raises(ValueError, match="view must be an opcost_gym.views.View of an observing pathway"):
        Pathway("predict", 1, 1.0, False, view=Downscale(2))
    with pytest.raises(ValueError, match="clashes with the env's or the wrapper's keys"):
        OpCostWrapper(SpaceEnv(IMAGE, spaces.Discrete(2)), pathways=[
            Pathway("observe", 1, 2.0, True), Pathway("screen", 1, 1.0, True, view=Downscale(2, key="screen")),
            Pathway("predict", 1, 1.0, False)])


def test_the_policy_runs_only_the_encoder_of_the_pathway_that_ran_on_each_row():
    env = glance_env(Downscale(2, grey=True, key="screen"))
    model = OpCostPPO(OpCostPolicy, env, n_steps=32, batch_size=32, hold_gate=False, seed=0, device="cpu")
    policy = model.policy
    assert policy.encoder_keys == ["level", "screen"] and list(policy.view_encoders) == ["glance"]
    obs = {key: np.stack([value] * 3) for key, value in env.reset(seed=0)[0].items()}
    obs["op"], obs["observed"] = np.array([0, 1, 2]), np.array([[1], [1], [0]], np.int8)
    tensors = policy.obs_to_tensor(obs)[0]
    calls = {"full": 0, "glance": 0}
    policy.encoder.register_forward_hook(lambda module, args, out: calls.__setitem__("full", calls["full"] + len(out)))
    policy.view_encoders["glance"].register_forward_hook(
        lambda module, args, out: calls.__setitem__("glance", calls["glance"] + len(out)))
    policy.reset_counters()
    latent, _, _ = policy.unroll(tensors, th.zeros(1, 3, policy.hidden_size), th.ones(3), count=True)
    assert calls == {"full": 1, "glance": 1} and policy.encoder_calls_by_pathway == [1, 1, 0]
    glance_only = {key: value[1:2] for key, value in tensors.items()}
    th.testing.assert_close(latent[1], policy.view_encoders["glance"]({"glance": glance_only["glance"]})[0])
    model.learn(64)
    assert sum(policy.encoder_calls_by_pathway) == policy.encoder_calls


def test_the_glance_preset_has_three_pathways_and_trains():
    env = gym.make("OpCost-Vizdoom-DefendCenter-Glance-v1")
    assert [p.name for p in env.get_wrapper_attr("pathways")] == ["observe", "glance", "predict"]
    assert env.observation_space["glance"] == spaces.Box(0, 255, (30, 40, 1), np.uint8)
    model = OpCostPPO(OpCostPolicy, env, n_steps=32, batch_size=32, hold_gate=False, seed=0, device="cpu")
    model.learn(64)
    assert model.num_timesteps == 64 and list(model.policy.view_encoders) == ["glance"]
    env.close()
    with pytest.raises(ValueError, match="give glance or pathways, not both"):
        opcost_gym.make("OpCost-Vizdoom-DefendCenter-Glance-v1", pathways=[Pathway("a", 1, 1.0, True), Pathway("b", 1, 1.0, False)])


def test_the_metrics_log_how_often_each_of_three_pathways_ran(tmp_path):
    import csv

    from stable_baselines3.common.logger import configure

    from opcost_gym.sb3 import OpCostMetrics

    model = OpCostPPO(OpCostPolicy, glance_env(Downscale(2, grey=True, key="screen")), n_steps=64, batch_size=64,
                      hold_gate=False, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(64, callback=OpCostMetrics())
    with open(tmp_path / "progress.csv", newline="") as f:
        row = next(csv.DictReader(f))
    shares = [float(row[f"opcost/pathway_share/{name}"]) for name in ("observe", "glance", "predict")]
    assert abs(sum(shares) - 1) < 1e-9 and all(0 < share < 1 for share in shares)
    assert abs(shares[2] - float(row["opcost/prediction_rate"])) < 1e-9


def test_measured_energies_count_each_pathways_multiply_adds_against_the_predictors():
    from opcost_gym.sb3.costs import measured_energies
    from tests.envs import TickEnv

    # encoder: 2 -> 64 -> 16; predictor: a GRU cell of 16 on prev_action (3) and op (2) one-hot
    encoder, predictor = 2 * (2 * 64 + 64 * 16), 6 * 16 * (5 + 16)
    energies = measured_energies(OpCostWrapper(TickEnv()), hidden_size=16)
    assert energies == {"observe": pytest.approx(encoder / predictor), "predict": 1.0}
    glance = measured_energies(opcost_gym.make("OpCost-Vizdoom-DefendCenter-Glance-v1"))
    assert list(glance) == ["observe", "glance", "predict"] and glance["predict"] == 1.0
    assert glance["observe"] > 4 * glance["glance"] > 4  # the full screen's CNN against the 30x40 grey one
    with pytest.raises(ValueError, match="^measured_energies needs a predicting pathway"):
        measured_energies(OpCostWrapper(TickEnv(), pathways=[Pathway("a", 1, 1.0, True), Pathway("b", 1, 2.0, True)]))
