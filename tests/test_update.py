"""OpCostPPO's update on hand-computed values: the loss of each head and stream, the wiring of
``train()``, and the rewards the rollout buffer holds after truncation and termination."""

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from opcost_gym import OpCostWrapper, Pathway
from opcost_gym.sb3 import BonusSchedule, OpCostPolicy, OpCostPPO
from opcost_gym.sb3.policy import StreamOutputs
from opcost_gym.sb3.ppo import TwoStreamSamples, clipped_surrogate, two_stream_loss
from tests.envs import TickEnv

def tensor(values) -> th.Tensor:
    return th.tensor(values, dtype=th.float64)


def samples(*, advantages, ext_advantages, returns, ext_returns, old_gate_log_prob, old_actor_log_prob, mask):
    return TwoStreamSamples(
        observations=None, actions=None, old_values=None,
        old_log_prob=tensor(old_gate_log_prob) + tensor(old_actor_log_prob),
        advantages=tensor(advantages), returns=tensor(returns), lstm_states=None, episode_starts=None,
        mask=tensor(mask), ext_advantages=tensor(ext_advantages), ext_returns=tensor(ext_returns),
        old_gate_log_prob=tensor(old_gate_log_prob), old_actor_log_prob=tensor(old_actor_log_prob),
    )


def outputs(*, gate_ratio, actor_ratio, data, gate_values, ext_values, gate_entropy, actor_entropy, prediction_loss,
            foresight_loss=0.0):
    return StreamOutputs(
        gate_values=tensor(gate_values), ext_values=tensor(ext_values),
        gate_log_prob=data.old_gate_log_prob + th.log(tensor(gate_ratio)),
        actor_log_prob=data.old_actor_log_prob + th.log(tensor(actor_ratio)),
        gate_entropy=tensor(gate_entropy), actor_entropy=tensor(actor_entropy),
        prediction_loss=tensor(prediction_loss), foresight_loss=tensor(foresight_loss),
    )


# four rows and one padded row (mask 0) whose values must never count
DATA = samples(
    advantages=[-1.0, 3.0, 0.7, -2.0, 5.0],
    ext_advantages=[2.0, 1.0, -1.0, 0.5, 9.0],
    returns=[1.0, 2.0, 3.0, 4.0, 50.0],
    ext_returns=[0.0, -1.0, 1.0, 2.0, 50.0],
    old_gate_log_prob=[-0.2, -0.9, -0.4, -1.3, -0.6],
    old_actor_log_prob=[-1.0, -0.5, -2.0, -0.3, -1.0],
    mask=[1, 1, 1, 1, 0],
)
GATE_RATIO = [0.7, 1.3, 1.25, 0.5, 0.1]
ACTOR_RATIO = [1.5, 0.5, 1.5, 1.1, 3.0]
OUT = outputs(
    gate_ratio=GATE_RATIO, actor_ratio=ACTOR_RATIO, data=DATA,
    gate_values=[0.5, 2.5, 2.0, 4.0, 0.0], ext_values=[1.0, -1.0, 0.0, 0.0, 0.0],
    gate_entropy=[0.6, 0.4, 0.5, 0.5, 9.0], actor_entropy=[1.0, 1.4, 0.8, 1.0, 9.0], prediction_loss=0.25,
    foresight_loss=0.75,
)
COEFS = dict(clip_range=0.2, normalize_advantage=False, vf_coef=0.5, ent_coef=0.1, gate_ent_coef=0.3, prediction_coef=2.0)


def test_clipped_surrogate_takes_the_pessimistic_side_of_the_clip():
    # ratio 1.5, advantage 2: clipped at 1.2 -> 2.4; ratio 0.5, advantage 1: the unclipped 0.5 is lower;
    # ratio 1.5, advantage -1: the unclipped -1.5 is lower; ratio 1.1 stays inside the clip -> 0.55
    loss, clip_fraction = clipped_surrogate(
        OUT.actor_log_prob, DATA.old_actor_log_prob, DATA.ext_advantages, DATA.mask > 0, 0.2, normalize=False
    )
    assert loss.item() == pytest.approx(-(2.4 + 0.5 - 1.5 + 0.55) / 4)
    assert clip_fraction.item() == pytest.approx(3 / 4)


def test_clipped_surrogate_below_the_clip_with_negative_advantages():
    # ratio 0.7, advantage -1 -> clamp 0.8 gives -0.8; 1.3 and 3 -> 3.6; 1.25 and 0.7 -> 0.84; 0.5 and -2 -> -1.6
    loss, clip_fraction = clipped_surrogate(
        OUT.gate_log_prob, DATA.old_gate_log_prob, DATA.advantages, DATA.mask > 0, 0.2, normalize=False
    )
    assert loss.item() == pytest.approx(-(-0.8 + 3.6 + 0.84 - 1.6) / 4)
    assert clip_fraction.item() == 1.0


def test_advantages_are_normalised_over_the_unpadded_rows():
    mask = tensor([1, 1, 1, 0]) > 0
    old = tensor([0.0, 0.0, 0.0, 0.0])
    log_prob = th.log(tensor([1.1, 0.9, 1.0, 5.0]))
    advantages = tensor([3.0, 1.0, 2.0, 100.0])  # mean 2, std 1 over the first three -> 1, -1, 0
    normalised, _ = clipped_surrogate(log_prob, old, advantages, mask, 0.2, normalize=True)
    raw, _ = clipped_surrogate(log_prob, old, advantages, mask, 0.2, normalize=False)
    assert normalised.item() == pytest.approx(-(1.1 - 0.9 + 0.0) / 3)
    assert raw.item() == pytest.approx(-(3.3 + 0.9 + 2.0) / 3)


def test_two_stream_loss_terms_and_total():
    terms = two_stream_loss(OUT, DATA, **COEFS)
    actor_policy, gate_policy = -(2.4 + 0.5 - 1.5 + 0.55) / 4, -(-0.8 + 3.6 + 0.84 - 1.6) / 4
    gate_value = (0.25 + 0.25 + 1.0 + 0.0) / 4  # value_net against the gate stream's returns
    actor_value = (1.0 + 0.0 + 1.0 + 4.0) / 4  # ext_value_net against the actor stream's returns
    expected = {
        "actor_policy_loss": actor_policy,
        "gate_policy_loss": gate_policy,
        "gate_value_loss": gate_value,
        "actor_value_loss": actor_value,
        "actor_entropy": 1.05,
        "gate_entropy": 0.5,
        "actor_clip_fraction": 0.75,
        "gate_clip_fraction": 1.0,
        "prediction_loss": 0.25,
        "foresight_loss": 0.75,
        "approx_kl": np.mean([x - 1 - np.log(x) for x in (1.5 * 0.7, 0.5 * 1.3, 1.5 * 1.25, 1.1 * 0.5)]),
        "loss": actor_policy + gate_policy + 0.5 * (gate_value + actor_value) - 0.1 * 1.05 - 0.3 * 0.5 + 2.0 * 0.25 + 0.75,
    }
    assert {key: value.item() for key, value in terms.items()} == pytest.approx(expected)


def test_two_stream_loss_normalises_each_stream_on_its_own():
    data = samples(advantages=[3.0, 7.0, 5.0, 0.0], ext_advantages=[3.0, 1.0, 2.0, 0.0], returns=[0.0] * 4,
                   ext_returns=[0.0] * 4, old_gate_log_prob=[0.0] * 4, old_actor_log_prob=[0.0] * 4, mask=[1, 1, 1, 0])
    out = outputs(gate_ratio=[1.1, 0.9, 1.0, 1.0], actor_ratio=[1.1, 0.9, 1.0, 1.0], data=data, gate_values=[0.0] * 4,
                  ext_values=[0.0] * 4, gate_entropy=[0.0] * 4, actor_entropy=[0.0] * 4, prediction_loss=0.0)
    terms = two_stream_loss(out, data, **{**COEFS, "normalize_advantage": True})
    # the gate's advantages normalise to -1, 1, 0 and the actor's to 1, -1, 0
    assert terms["gate_policy_loss"].item() == pytest.approx(-(-1.1 + 0.9) / 3)
    assert terms["actor_policy_loss"].item() == pytest.approx(-(1.1 - 0.9) / 3)


def tick_model(envs, *, lam=0.5, **kwargs) -> OpCostPPO:
    env = DummyVecEnv([lambda env=env: env for env in envs])
    settings = dict(n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu", policy_kwargs=dict(hidden_size=8),
                    hold_gate=False, prediction_coef=0.0)
    return OpCostPPO(OpCostPolicy, env, **{**settings, **kwargs})


def test_train_steps_the_optimizer_on_the_two_stream_loss():
    wrappers = [OpCostWrapper(TickEnv(terminate_at=5), lam=0.5), OpCostWrapper(TickEnv(truncate_at=3), lam=0.5)]
    coefs = dict(ent_coef=0.1, gate_ent_coef=0.3, vf_coef=0.7, prediction_coef=0.5)
    model = tick_model(wrappers, batch_size=8, max_grad_norm=0.3, **coefs)
    model.n_epochs = 0  # collect one rollout and leave the parameters alone
    model.learn(16)
    model.n_epochs = 1
    reference = copy.deepcopy(model.policy)
    before = copy.deepcopy(model.policy.state_dict())

    np.random.seed(3)
    model.train()
    np.random.seed(3)
    minibatches = list(model.rollout_buffer.get(8))
    assert len(minibatches) == 2
    for data in minibatches:
        out = reference.evaluate_streams(data.observations, data.actions, data.lstm_states.pi[0], data.episode_starts)
        terms = two_stream_loss(out, data, clip_range=0.2, normalize_advantage=True, **coefs)
        reference.optimizer.zero_grad()
        terms["loss"].backward()
        assert th.nn.utils.clip_grad_norm_(reference.parameters(), 0.3) > 0.3  # the clip is active
        reference.optimizer.step()

    trained, expected = model.policy.state_dict(), reference.state_dict()
    for key in expected:
        th.testing.assert_close(trained[key], expected[key], msg=key)
    for head in ("gate_net", "actor_net", "value_net", "ext_value_net", "predictor", "encoder"):
        assert any(not th.equal(trained[key], before[key]) for key in trained if key.startswith(head)), head


def test_a_rollout_starts_from_the_last_rollouts_hidden_state():
    model = tick_model([OpCostWrapper(TickEnv(terminate_at=50)), OpCostWrapper(TickEnv(terminate_at=50))])
    with th.no_grad():  # always predict, so each step's latent depends on the hidden state before it
        model.policy.gate_net[-1].weight.zero_()
        model.policy.gate_net[-1].bias.copy_(th.tensor([-50.0, 50.0]))
    model.n_epochs = 0
    model.learn(16)
    hidden = model._last_lstm_states.pi[0].clone()
    assert hidden.abs().sum() > 0
    model.learn(16, reset_num_timesteps=False)
    buffer = model.rollout_buffer
    np.testing.assert_array_equal(buffer.hidden_states_pi[0], hidden.numpy())
    first_obs = {key: th.as_tensor(value[0]) for key, value in buffer.observations.items()}
    with th.no_grad():
        gate_values, ext_values = model.policy.stream_values(first_obs, hidden, th.zeros(2))
    np.testing.assert_allclose(buffer.values[0], gate_values.numpy(), rtol=1e-6)
    np.testing.assert_allclose(buffer.ext_values[0], ext_values.numpy(), rtol=1e-6)


def pin_heads(policy: OpCostPolicy, pathway: int, gate_value: float, ext_value: float) -> None:
    """The gate always picks ``pathway``; the value heads return constants."""
    with th.no_grad():
        for head, out in ((policy.value_net, [gate_value]), (policy.ext_value_net, [ext_value])):
            head[-1].weight.zero_()
            head[-1].bias.copy_(th.tensor(out))
        policy.gate_net[-1].weight.zero_()
        policy.gate_net[-1].bias.copy_(th.tensor([50.0, -50.0] if pathway == 0 else [-50.0, 50.0]))


GAMMA, GATE_V, EXT_V = 0.9, 0.3, -0.7


@pytest.mark.parametrize(
    "inner, wrapper_kwargs, pathway, gate_rewards, ext_rewards, last_returns",
    [
        pytest.param(
            # predicting (reward_ops 1, lam 0.5); env 0 terminates at tick 3, env 1 truncates at tick 4
            [TickEnv(terminate_at=3), TickEnv(truncate_at=4)], {}, 1,
            [[1.5, 2.5, 3.5, 1.5, 2.5, 3.5], [1.5, 2.5, 3.5, 4.5 + GAMMA * GATE_V, 1.5, 2.5]],
            [[1, 2, 3, 1, 2, 3], [1, 2, 3, 4 + GAMMA * EXT_V, 1, 2]],
            # the rollout's last step: env 0's episode has just terminated, env 1's goes on
            ([3.5, 2.5 + GAMMA * GATE_V], [3, 2 + GAMMA * EXT_V]),
            id="sync-predict",
        ),
        pytest.param(
            # observing takes 3 ticks (reward_ops 0): env 0 truncates at tick 4, one tick into the second
            # step's delay; env 1 terminates at tick 5, two ticks in
            [TickEnv(truncate_at=4), TickEnv(terminate_at=5)], dict(k=3, asynchronous=True), 0,
            [[6, 4 + GAMMA * GATE_V, 6, 4 + GAMMA * GATE_V, 6, 4 + GAMMA * GATE_V], [6, 9, 6, 9, 6, 9]],
            [[6, 4 + GAMMA * EXT_V, 6, 4 + GAMMA * EXT_V, 6, 4 + GAMMA * EXT_V], [6, 9, 6, 9, 6, 9]],
            # both episodes end on the rollout's last step
            ([4 + GAMMA * GATE_V, 9], [4 + GAMMA * EXT_V, 9]),
            id="async-observe-ends-inside-a-delay",
        ),
    ],
)
def test_rollout_rewards_bootstrap_truncation_only(inner, wrapper_kwargs, pathway, gate_rewards, ext_rewards,
                                                   last_returns):
    wrappers = [OpCostWrapper(env, lam=0.5, **wrapper_kwargs) for env in inner]
    model = tick_model(wrappers, n_steps=6, batch_size=12, gamma=GAMMA, gae_lambda=1.0)
    pin_heads(model.policy, pathway, GATE_V, EXT_V)
    model.n_epochs = 0
    model.learn(12)
    buffer = model.rollout_buffer
    assert (buffer.actions[:, :, 0] == pathway).all()
    np.testing.assert_allclose(buffer.rewards.T, gate_rewards, rtol=1e-6)
    np.testing.assert_allclose(buffer.ext_rewards.T, ext_rewards, rtol=1e-6)
    np.testing.assert_allclose(buffer.returns[-1], last_returns[0], rtol=1e-6)
    np.testing.assert_allclose(buffer.ext_returns[-1], last_returns[1], rtol=1e-6)


def counting_steps(model: OpCostPPO) -> list[int]:
    steps: list[int] = []
    original = model.policy.optimizer.step
    model.policy.optimizer.step = lambda *args, **kwargs: (steps.append(1), original(*args, **kwargs))[1]
    return steps


def collected_model(**kwargs) -> OpCostPPO:
    wrappers = [OpCostWrapper(TickEnv(terminate_at=5), lam=0.5), OpCostWrapper(TickEnv(truncate_at=3), lam=0.5)]
    model = tick_model(wrappers, batch_size=8, n_epochs=3, **kwargs)
    model.set_logger(configure(None, []))
    epochs, model.n_epochs = model.n_epochs, 0
    model.learn(16)
    model.n_epochs = epochs
    return model


def test_train_logs_each_term_and_counts_its_updates():
    model = collected_model(clip_range=lambda progress_remaining: 0.3 + 0.1 * progress_remaining)
    steps = counting_steps(model)
    np.random.seed(0)
    model.train()
    logged = model.logger.name_to_value
    assert len(steps) == 3 * 2 and model._n_updates == 3
    assert logged["train/n_updates"] == 3 and model.logger.name_to_excluded["train/n_updates"] == ("tensorboard",)
    assert logged["train/clip_range"] == 0.3  # the schedule read at the end of training
    assert 0 <= logged["train/approx_kl"] < 0.05 and logged["train/actor_clip_fraction"] <= 1.0
    for key in ("loss", "actor_policy_loss", "gate_policy_loss", "actor_value_loss", "gate_value_loss",
                "actor_entropy", "gate_entropy", "gate_clip_fraction", "prediction_loss"):
        assert np.isfinite(logged[f"train/{key}"]), key
    assert logged["train/actor_entropy"] > 0 and logged["train/gate_entropy"] > 0


@pytest.mark.parametrize("target_kl, updates", [(1e-9, 1), (10.0, 6)])
def test_train_stops_at_the_target_kl(target_kl, updates):
    # before the first update the policy is the rollout's (approx_kl ~ 0); after it, far from 1e-9
    model = collected_model(target_kl=target_kl)
    steps = counting_steps(model)
    model.train()
    assert len(steps) == updates and model._n_updates == (1 if updates == 1 else 3)
    assert model.logger.name_to_value["train/n_updates"] == model._n_updates  # logged after an early stop too


def test_buffer_and_model_share_gamma_and_gae_lambda():
    model = tick_model([OpCostWrapper(TickEnv()), OpCostWrapper(TickEnv())], gamma=0.8, gae_lambda=0.6)
    assert (model.rollout_buffer.gamma, model.rollout_buffer.gae_lambda) == (0.8, 0.6)
    positional = OpCostPPO(OpCostPolicy, model.env, 1e-3, n_steps=8, batch_size=16, device="cpu")
    assert positional.learning_rate == 1e-3
    # the defaults are the command line's recipe: the gate held until a trade-off, the prediction loss on
    assert positional.gate_ent_coef == 0.05 and positional.prediction_coef == 1.0 and positional.gate_held
    fused = OpCostPPO(OpCostPolicy, model.env, n_steps=8, batch_size=16, policy_kwargs=dict(update_rule="fused"))
    assert fused.prediction_coef == 0.0


def test_a_step_of_several_ticks_is_discounted_by_gamma_to_the_ticks():
    # observing takes 3 ticks: env 0 truncates one tick into its second step, env 1 terminates two in
    wrappers = [OpCostWrapper(env, lam=0.5, k=3, asynchronous=True) for env in (TickEnv(truncate_at=4),
                                                                               TickEnv(terminate_at=5))]
    model = tick_model(wrappers, n_steps=2, batch_size=4, gamma=GAMMA, gae_lambda=1.0)
    pin_heads(model.policy, 0, GATE_V, EXT_V)
    model.n_epochs = 0
    model.learn(4)
    buffer = model.rollout_buffer
    np.testing.assert_allclose(buffer.discounts, [[GAMMA**3, GAMMA**3], [GAMMA, GAMMA**2]], rtol=1e-6)
    np.testing.assert_allclose(buffer.returns[0], [6 + GAMMA**3 * (4 + GAMMA * GATE_V), 6 + GAMMA**3 * 9], rtol=1e-6)
    np.testing.assert_allclose(buffer.ext_returns[0], [6 + GAMMA**3 * (4 + GAMMA * EXT_V), 6 + GAMMA**3 * 9],
                               rtol=1e-6)


def test_a_held_gate_holds_in_predict_and_after_save_and_load(tmp_path):
    predict_first = [Pathway("predict", 1, 1.0, False), Pathway("observe", 1, 2.0, True)]
    model = tick_model([OpCostWrapper(TickEnv(terminate_at=5), pathways=predict_first) for _ in range(2)],
                       hold_gate=True)
    assert model.observing_pathway == 1
    obs = model.env.reset()
    for held in (model, OpCostPPO.load(_saved(model, tmp_path))):
        actions = np.stack([held.predict(obs, episode_start=np.ones(2, bool))[0] for _ in range(20)])
        assert (actions[..., 0] == 1).all()
    model.gate_held = False
    actions = np.stack([model.predict(obs, episode_start=np.ones(2, bool))[0] for _ in range(20)])
    assert (actions[..., 0] == 0).any()


def _saved(model, folder):
    model.save(folder / "model.zip")
    return folder / "model.zip"


def test_a_held_gate_observes_and_is_not_trained_until_released():
    model = tick_model([OpCostWrapper(TickEnv(terminate_at=5)), OpCostWrapper(TickEnv(truncate_at=3))], hold_gate=True)
    before = copy.deepcopy(model.policy.state_dict())
    model.learn(16)
    after = copy.deepcopy(model.policy.state_dict())
    assert model.gate_held and (model.rollout_buffer.actions[..., 0] == 0).all()
    assert all(th.equal(after[key], before[key]) for key in after if key.startswith("gate_net"))
    assert not all(th.equal(after[key], before[key]) for key in after if key.startswith("actor_net"))
    model.learn(16, callback=BonusSchedule(lam=0.5, after_success=None), reset_num_timesteps=False)
    assert not model.gate_held and (model.rollout_buffer.actions[..., 0] == 1).any()
    assert not all(th.equal(model.policy.state_dict()[key], after[key]) for key in after if key.startswith("gate_net"))


def test_train_only_gate_changes_the_gate_head_and_its_value_head_alone_and_survives_save_and_load(tmp_path):
    wrappers = [OpCostWrapper(TickEnv(terminate_at=5), lam=0.5), OpCostWrapper(TickEnv(truncate_at=3), lam=0.5)]
    model = tick_model(wrappers, train_only_gate=True, prediction_coef=1.0)
    before = copy.deepcopy(model.policy.state_dict())
    model.learn(32)
    after = model.policy.state_dict()
    changed = {key for key in after if not th.equal(after[key], before[key])}
    assert changed and all(key.startswith(("gate_net.", "value_net.")) for key in changed)
    assert any(key.startswith("gate_net.") for key in changed) and any(key.startswith("value_net.") for key in changed)
    loaded = OpCostPPO.load(_saved(model, tmp_path))
    assert loaded.train_only_gate
    assert {name for name, p in loaded.policy.named_parameters() if p.requires_grad} == \
        {name for name in dict(loaded.policy.named_parameters()) if name.startswith(("gate_net.", "value_net."))}


@pytest.mark.parametrize("n_steps, batch_size, length, given",
                         [(8, 16, 8, None), (8, 8, 8, None), (8, 4, 4, None), (8, 8, 2, 2)])
def test_minibatches_are_whole_shuffled_sequences_each_from_its_stored_hidden_state(n_steps, batch_size, length, given):
    model = tick_model([OpCostWrapper(TickEnv(terminate_at=3)), OpCostWrapper(TickEnv(terminate_at=5))],
                       n_steps=n_steps, batch_size=batch_size, sequence_length=given)
    model.n_epochs = 0
    model.learn(2 * n_steps)  # the second rollout starts from hidden states the first left
    buffer = model.rollout_buffer
    np.random.seed(0)
    minibatches = list(buffer.get(batch_size))
    assert all(len(data.actions) == batch_size for data in minibatches)
    seen = []
    for data in minibatches:
        hidden = data.lstm_states.pi[0][0]
        for row, first_hidden in zip(range(0, batch_size, length), hidden):
            # each sequence is one env's steps start..start+length in time order
            matches = [(env, start) for env in range(2) for start in range(0, n_steps, length)
                       if np.array_equal(buffer.observations["obs"][start : start + length, env, 0],
                                         data.observations["obs"][row : row + length, 0].numpy())
                       and np.array_equal(buffer.actions[start : start + length, env],
                                          data.actions[row : row + length].numpy())]
            assert len(matches) == 1
            env, start = matches[0]
            np.testing.assert_array_equal(first_hidden.numpy(), buffer.hidden_states_pi[start, 0, env])
            np.testing.assert_array_equal(data.episode_starts[row : row + length].numpy(),
                                          buffer.episode_starts[start : start + length, env])
            np.testing.assert_array_equal(data.ext_returns[row : row + length].numpy(),
                                          buffer.ext_returns[start : start + length, env])
            seen.append((env, start))
        assert (data.mask == 1).all()
    assert sorted(seen) == [(env, start) for env in range(2) for start in range(0, n_steps, length)]
    assert seen != sorted(seen)  # shuffled
