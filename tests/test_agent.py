"""OpCostPolicy, OpCostPPO and the callbacks."""

import copy
import csv
import warnings
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.distributions import MultiCategoricalDistribution
from torch.distributions import Categorical
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

import opcost_gym
from opcost_gym import OpCostWrapper
from opcost_gym.pathways import default_pathways
from opcost_gym.sb3 import BonusSchedule, ConstrainedLam, OpCostMetrics, OpCostPolicy, OpCostPPO, StopWhenSolved
from opcost_gym.sb3.policy import KL_FLOOR, GatedActions, run_in_segments
from opcost_gym.sb3.ppo import TwoStreamRolloutBuffer, gae
from opcost_gym.sb3.torch_layers import PerceptionEncoder
from tests.envs import TickEnv

REGISTERED_IDS = sorted(
    env_id for env_id, spec in gym.registry.items() if str(spec.entry_point).startswith("opcost_gym")
)
SMALL = dict(n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")


def tick_vec_env(n_envs: int = 2, **wrapper_kwargs) -> DummyVecEnv:
    return DummyVecEnv([lambda: OpCostWrapper(TickEnv(terminate_at=7), **wrapper_kwargs)] * n_envs)


@pytest.mark.parametrize("algo", [RecurrentPPO, OpCostPPO])
@pytest.mark.parametrize("env_id", REGISTERED_IDS)
def test_learn_smoke(env_id, algo):
    env = make_vec_env(env_id, n_envs=2, seed=0)
    model = algo(OpCostPolicy, env, policy_kwargs=dict(hidden_size=32), **SMALL)
    model.learn(256)
    assert model.num_timesteps == 256


def make_policy(**kwargs) -> OpCostPolicy:
    env = OpCostWrapper(TickEnv())
    th.manual_seed(0)
    return OpCostPolicy(env.observation_space, env.action_space, lambda _: 1e-3, hidden_size=8, **kwargs)


def batch(observed, prev_action, tick=(3.0,)):
    rows = len(observed)
    return {
        "obs": th.tensor([[t, 1.0] for t in (tick * rows)[:rows]]),
        "observed": th.tensor(observed, dtype=th.float32).reshape(rows, 1),
        "op": th.tensor([0 if o else 1 for o in observed]),
        "prev_action": th.tensor(prev_action),
    }


def count_encoder_rows(policy: OpCostPolicy) -> list[int]:
    rows: list[int] = []
    policy.encoder.register_forward_hook(lambda module, args, output: rows.append(output.shape[0]))
    return rows


def predictor_input(prev_action: int, op: int) -> th.Tensor:
    return th.cat([th.nn.functional.one_hot(th.tensor([prev_action]), 3), th.nn.functional.one_hot(th.tensor([op]), 2)], 1).float()


def test_predicted_step_uses_the_predictor_and_never_the_encoder():
    policy = make_policy()
    encoder_rows = count_encoder_rows(policy)
    hidden = th.randn(1, 1, 8)
    with th.no_grad():
        latent, new_hidden, _ = policy.unroll(batch([0], [2]), hidden, th.zeros(1), count=True)
        expected = policy.predictor(predictor_input(2, 1), hidden[0])
    th.testing.assert_close(latent, expected)
    th.testing.assert_close(new_hidden[0], expected)
    assert encoder_rows == [] and policy.encoder_calls == 0 and policy.rows_seen == 1


def test_the_gate_alone_reads_the_steps_since_observed_and_a_fork_starts_as_its_base():
    env = OpCostWrapper(TickEnv(), count_since_observed=3)
    th.manual_seed(0)
    fork = OpCostPolicy(env.observation_space, env.action_space, lambda _: 1e-3, hidden_size=8)
    assert fork.perception_keys == ["obs"] and fork.gate_net[0].in_features == 8 + 4
    obs = {**batch([0, 0], [2, 2]), "since_observed": th.tensor([0, 3])}
    hidden = th.randn(1, 1, 8).repeat(1, 2, 1)
    with th.no_grad():
        distribution, _ = fork.get_distribution(obs, (hidden, hidden), th.zeros(2))
        assert not th.allclose(distribution.gate.probs[0], distribution.gate.probs[1])
        th.testing.assert_close(distribution.actor[0].probs[0], distribution.actor[0].probs[1])
        base = make_policy()
        fork.load_base(base.state_dict())
        forked, _ = fork.get_distribution(obs, (hidden, hidden), th.zeros(2))
        based, _ = base.get_distribution(batch([0, 0], [2, 2]), (hidden, hidden), th.zeros(2))
    th.testing.assert_close(forked.gate.probs, based.gate.probs)
    assert th.count_nonzero(fork.gate_net[0].weight[:, 8:]) == 0


def test_the_gate_alone_reads_the_foreseen_error_and_a_fork_starts_as_its_base():
    fork = make_policy(gate_reads_foreseen_error=True)
    assert fork.gate_net[0].in_features == 8 + 1 and fork.error_net[0].in_features == 8
    obs, hidden = batch([0, 0], [2, 1]), th.randn(1, 2, 8)
    with th.no_grad():
        before, _ = fork.get_distribution(obs, (hidden, hidden), th.zeros(2))
        fork.error_net[-1].bias += 5.0
        after, _ = fork.get_distribution(obs, (hidden, hidden), th.zeros(2))
        assert not th.allclose(before.gate.probs, after.gate.probs)
        th.testing.assert_close(before.actor[0].probs, after.actor[0].probs)
        base = make_policy()
        fork.load_base(base.state_dict())
        forked, _ = fork.get_distribution(obs, (hidden, hidden), th.zeros(2))
        based, _ = base.get_distribution(obs, (hidden, hidden), th.zeros(2))
    th.testing.assert_close(forked.gate.probs, based.gate.probs)
    assert th.count_nonzero(fork.gate_net[0].weight[:, 8:]) == 0
    assert fork.error_net[-1].bias.item() != 0  # the base has no error_net: the fork's keeps its own


def test_the_foreseen_error_trains_only_its_head_and_the_gate_only_on_its_output():
    policy = make_policy(gate_reads_foreseen_error=True)
    obs, starts = batch([1, 0, 1, 1], [0, 1, 2, 0]), th.tensor([1.0, 0.0, 0.0, 0.0])
    latent, _, losses = policy.unroll(obs, th.zeros(1, 1, 8), starts, losses=True)
    assert losses.foresight > 0
    foresight_grads = th.autograd.grad(losses.foresight, list(policy.parameters()), allow_unused=True)
    trained = {name for (name, _), grad in zip(policy.named_parameters(), foresight_grads)
               if grad is not None and grad.any()}
    assert trained and all(name.startswith("error_net.") for name in trained)
    gate_logits = policy._distribution(latent, obs).gate.logits
    gate_grads = th.autograd.grad(gate_logits.sum(), list(policy.error_net.parameters()), allow_unused=True)
    assert all(grad is None for grad in gate_grads)


def test_the_foreseen_error_needs_the_replace_rule():
    with pytest.raises(ValueError, match="^gate_reads_foreseen_error needs update_rule 'replace'"):
        make_policy(update_rule="fused", gate_reads_foreseen_error=True)


def test_observed_step_uses_the_encoder():
    policy = make_policy()
    encoder_rows = count_encoder_rows(policy)
    obs = batch([1], [2])
    with th.no_grad():
        latent, _, _ = policy.unroll(obs, th.randn(1, 1, 8), th.zeros(1), count=True)
        expected = policy.encoder({"obs": obs["obs"]})
    th.testing.assert_close(latent, expected)
    assert encoder_rows == [1, 1] and policy.encoder_calls == 1  # the unroll, then the check above


def test_mixed_batch_encodes_only_observed_rows():
    policy = make_policy()
    encoder_rows = count_encoder_rows(policy)
    with th.no_grad():
        policy.unroll(batch([1, 0, 0, 1, 0], [0, 1, 2, 0, 1]), th.zeros(1, 5, 8), th.zeros(5), count=True)
    assert encoder_rows == [2] and policy.encoder_calls == 2 and policy.rows_seen == 5


def test_episode_start_resets_the_hidden_state():
    policy = make_policy()
    with th.no_grad():
        latent, _, _ = policy.unroll(batch([0], [1]), th.randn(1, 1, 8), th.ones(1))
        expected = policy.predictor(predictor_input(1, 1), th.zeros(1, 8))
    th.testing.assert_close(latent, expected)


def test_sequences_unroll_in_order():
    policy = make_policy()
    # two sequences of three steps, sequence-major: observe, predict, predict
    obs = batch([1, 0, 0, 1, 0, 0], [0, 1, 2, 0, 2, 2])
    with th.no_grad():
        latent, last, _ = policy.unroll(obs, th.zeros(1, 2, 8), th.zeros(6))
        z = policy.encoder({"obs": obs["obs"][:1]})
        h1 = policy.predictor(predictor_input(1, 1), z)
        h2 = policy.predictor(predictor_input(2, 1), h1)
    th.testing.assert_close(latent[:3], th.cat([z, h1, h2]))
    th.testing.assert_close(last[0, 0], h2[0])


@pytest.mark.parametrize("update_rule, foresees", [("replace", False), ("fused", False), ("replace", True)])
@pytest.mark.parametrize("observe_probability", [0.1, 0.5, 1.0])  # long predicted runs, short ones, none
def test_unroll_matches_a_step_by_step_recursion_in_values_and_gradients(update_rule, foresees, observe_probability):
    policy = make_policy(update_rule=update_rule, gate_reads_foreseen_error=foresees)
    generator = th.Generator().manual_seed(1)
    n_seq, steps = 3, 9
    observed = (th.rand(n_seq * steps, generator=generator) < observe_probability).float().tolist()
    obs = batch(observed, th.randint(0, 3, (n_seq * steps,), generator=generator).tolist(), tick=(1.0, 2.0, 5.0))
    starts = (th.rand(n_seq * steps, generator=generator) < 0.2).float()  # on predicted rows too
    hidden = th.randn(1, n_seq, 8, generator=generator)
    latent, last, losses = policy.unroll(obs, hidden, starts, losses=True)
    assert not any(policy.unroll(obs, hidden, starts)[2])  # zeros unless asked for
    fast_grads = th.autograd.grad(latent.square().sum() + sum(losses), list(policy.parameters()), allow_unused=True)

    rows, errors, foresight_errors = [], [], []
    for seq in range(n_seq):
        h = hidden[0, seq : seq + 1]
        for row in range(seq * steps, (seq + 1) * steps):
            h = th.zeros_like(h) if starts[row] else h
            timing = predictor_input(int(obs["prev_action"][row]), int(obs["op"][row]))
            z = policy.encoder({"obs": obs["obs"][row : row + 1]}) if observed[row] else th.zeros_like(h)
            predicted = policy.predictor(timing if update_rule == "replace" else th.cat([z, timing], 1), h)
            if update_rule == "replace" and observed[row] and not starts[row]:
                errors.append(((predicted - z.detach()) ** 2).mean())
                if foresees:
                    realised = th.log(policy.actor_kl(z, predicted).detach() + KL_FLOOR)
                    foresight_errors.append((policy.error_net(h.detach())[0] - realised) ** 2)
            h = z if update_rule == "replace" and observed[row] else predicted
            rows.append(h)
    expected = th.cat(rows)
    expected_loss = th.stack(errors).mean() if errors else th.zeros(())
    expected_foresight = th.cat(foresight_errors).mean() if foresight_errors else th.zeros(())
    plain_grads = th.autograd.grad(expected.square().sum() + expected_loss + expected_foresight,
                                   list(policy.parameters()), allow_unused=True)
    th.testing.assert_close(latent, expected)
    th.testing.assert_close(last[0], expected[steps - 1 :: steps])
    th.testing.assert_close(losses, (expected_loss, expected_foresight))
    for fast, plain in zip(fast_grads, plain_grads):
        if plain is None:
            assert fast is None or not fast.any()
        else:
            th.testing.assert_close(fast, plain)


def test_segments_run_longest_first_and_as_one_call_where_every_row_starts():
    cell = th.nn.GRUCell(2, 3)
    inputs, initial = th.randn(6, 2), th.randn(6, 3)
    widths = []
    cell.register_forward_hook(lambda module, args, output: widths.append(output.shape[0]))
    with th.no_grad():
        every_row = run_in_segments(cell, inputs, initial, th.ones(6, dtype=th.bool))
        assert widths == [6]
        starts = th.tensor([True, False, False, True, True, False])  # segments of 3, 1 and 2 rows
        outputs = run_in_segments(cell, inputs, initial, starts)
        assert widths == [6, 3, 2, 1]  # the segments at each position
        th.testing.assert_close(every_row, cell(inputs, initial))
        expected = []
        for first, length in ((0, 3), (3, 1), (4, 2)):
            h = initial[first : first + 1]
            for row in range(first, first + length):
                h = cell(inputs[row : row + 1], h)
                expected.append(h)
        th.testing.assert_close(outputs, th.cat(expected))


def test_fused_rule_passes_observations_through_the_cell():
    policy = make_policy(update_rule="fused")
    obs = batch([1], [2])
    hidden = th.randn(1, 1, 8)
    with th.no_grad():
        latent, _, _ = policy.unroll(obs, hidden, th.zeros(1))
        z = policy.encoder({"obs": obs["obs"]})
        expected = policy.predictor(th.cat([z, predictor_input(2, 0)], 1), hidden[0])
    th.testing.assert_close(latent, expected)


def test_prediction_loss_compares_the_predictor_with_the_encoding():
    policy = make_policy()
    obs = batch([1, 1], [0, 2])
    with th.no_grad():
        _, _, losses = policy.unroll(obs, th.zeros(1, 1, 8), th.tensor([1.0, 0.0]), losses=True)  # row 0 starts an episode
        z = policy.encoder({"obs": obs["obs"]})
        predicted = policy.predictor(predictor_input(2, 0), z[:1])
    th.testing.assert_close(losses.prediction, ((predicted - z[1:]) ** 2).mean())
    assert losses.foresight == 0  # no error_net


@pytest.mark.parametrize("detach_critics", [False, True])
def test_detached_critics_leave_the_encoder_and_predictor_to_the_actor(detach_critics, tmp_path):
    policy = make_policy(detach_critics=detach_critics)
    obs = batch([1, 0], [0, 2])
    actions = th.tensor([[0, 1], [1, 2]])
    outputs = policy.evaluate_streams(obs, actions, th.zeros(1, 1, 8), th.tensor([1.0, 0.0]))
    (outputs.gate_values.sum() + outputs.ext_values.sum()).backward()
    shaped = [p.grad is not None and p.grad.abs().sum() > 0 for p in [*policy.encoder.parameters(), *policy.predictor.parameters()]]
    assert any(shaped) != detach_critics
    assert policy.ext_value_net[0].weight.grad.abs().sum() > 0  # the heads still learn
    model = OpCostPPO(OpCostPolicy, tick_vec_env(), policy_kwargs=dict(hidden_size=8, detach_critics=True), **SMALL)
    model.save(tmp_path / "model.zip")
    assert OpCostPPO.load(tmp_path / "model.zip").policy.detach_critics


@pytest.mark.parametrize("algo", [RecurrentPPO, OpCostPPO])
def test_encoder_calls_equal_observed_rows_in_a_rollout(algo):
    free_gate = {"hold_gate": False} if algo is OpCostPPO else {}
    model = algo(OpCostPolicy, make_vec_env("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", n_envs=4, seed=0),
                 policy_kwargs=dict(hidden_size=16), **free_gate, **SMALL)
    model.learn(64, callback=OpCostMetrics())
    observed_rows = int(model.rollout_buffer.observations["observed"].sum())
    assert 0 < observed_rows < 64
    assert model.policy.encoder_calls == observed_rows and model.policy.rows_seen == 64
    assert len(model.ep_success_buffer) == len(model.ep_info_buffer) > 0  # success read at each episode's end


def test_gae_matches_a_hand_computation():
    rewards = np.array([[1.0], [0.0], [2.0]], dtype=np.float32)
    values = np.array([[0.5], [1.0], [0.2]], dtype=np.float32)
    starts = np.array([[1.0], [0.0], [1.0]], dtype=np.float32)  # a new episode begins at step 2
    discounts = np.array([[0.81], [0.9], [0.9]], dtype=np.float32)  # step 0 spent two ticks of gamma 0.9
    lam = 0.5
    last_values, dones = np.array([4.0], dtype=np.float32), np.array([False])
    delta2 = 2.0 + 0.9 * 4.0 - 0.2
    delta1 = 0.0 + 0.0 - 1.0  # step 2 starts an episode: no bootstrap across it
    delta0 = 1.0 + 0.81 * 1.0 - 0.5
    adv2, adv1 = delta2, delta1
    adv0 = delta0 + 0.81 * lam * adv1
    advantages = gae(rewards, values, starts, last_values, dones, discounts, lam)[:, 0]
    np.testing.assert_allclose(advantages, [adv0, adv1, adv2], rtol=1e-6)


def test_two_stream_buffer_returns_and_advantages():
    env = OpCostWrapper(TickEnv())
    buffer = TwoStreamRolloutBuffer(2, env.observation_space, env.action_space, (2, 1, 1, 4), "cpu", gamma=0.5, gae_lambda=1.0)
    obs = {key: np.expand_dims(value, 0) for key, value in env.reset(seed=0)[0].items()}
    zeros = th.zeros((1, 4))
    states = ((zeros[None], zeros[None]), (zeros[None], zeros[None]))
    from sb3_contrib.common.recurrent.type_aliases import RNNStates

    for step, (reward, reward_ext) in enumerate([(1.5, 1.0), (2.5, 2.0)]):
        buffer.add(obs, np.array([[1, 0]]), np.array([reward]), np.array([step == 0]), th.tensor([0.1]), th.tensor([-1.0]),
                   lstm_states=RNNStates(*states), ext_reward=np.array([reward_ext]), ext_value=th.tensor([0.3]),
                   gate_log_prob=th.tensor([-0.4]), actor_log_prob=th.tensor([-0.6]), discount=np.array([0.5]))
    buffer.compute_returns_and_advantage(th.tensor([1.0]), np.array([True]), th.tensor([2.0]))
    np.testing.assert_allclose(buffer.returns[:, 0], [1.5 + 0.5 * 2.5, 2.5])
    np.testing.assert_allclose(buffer.ext_returns[:, 0], [1.0 + 0.5 * 2.0, 2.0])
    np.testing.assert_allclose(buffer.advantages[:, 0], buffer.returns[:, 0] - 0.1, rtol=1e-6)
    np.testing.assert_allclose(buffer.ext_advantages[:, 0], buffer.ext_returns[:, 0] - 0.3, rtol=1e-6)
    sample = next(buffer.get())
    th.testing.assert_close(sample.old_gate_log_prob, th.tensor([-0.4, -0.4]))
    th.testing.assert_close(sample.old_actor_log_prob, th.tensor([-0.6, -0.6]))


def test_with_lam_zero_the_gate_stream_equals_the_actor_stream():
    model = OpCostPPO(OpCostPolicy, tick_vec_env(lam=0.0), policy_kwargs=dict(hidden_size=8), hold_gate=False, **SMALL)
    model.policy.ext_value_net.load_state_dict(model.policy.value_net.state_dict())
    model.n_epochs = 0  # keep the rollout buffer as collected
    model.learn(32)
    buffer = model.rollout_buffer
    np.testing.assert_array_equal(buffer.rewards, buffer.ext_rewards)
    np.testing.assert_array_equal(buffer.advantages, buffer.ext_advantages)
    model_lam = OpCostPPO(OpCostPolicy, tick_vec_env(lam=0.5), policy_kwargs=dict(hidden_size=8), hold_gate=False,
                          **SMALL)
    model_lam.n_epochs = 0
    model_lam.learn(32)
    assert not np.array_equal(model_lam.rollout_buffer.rewards, model_lam.rollout_buffer.ext_rewards)


@pytest.mark.parametrize("algo", [RecurrentPPO, OpCostPPO])
def test_training_twice_with_the_same_seed_gives_the_same_parameters(algo):
    params = []
    for _ in range(2):
        model = algo(OpCostPolicy, make_vec_env("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", n_envs=2, seed=0),
                     policy_kwargs=dict(hidden_size=16), **SMALL)
        model.learn(64)
        params.append(model.policy.state_dict())
    for key in params[0]:
        th.testing.assert_close(params[0][key], params[1][key])


def test_training_through_the_fast_view_gives_the_parameters_minigrids_view_gives(monkeypatch):
    from minigrid.minigrid_env import MiniGridEnv

    from opcost_gym.envs.minigrid import FastAgentView

    def trained_parameters() -> th.Tensor:
        env = make_vec_env("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", n_envs=4, seed=0)
        model = OpCostPPO(OpCostPolicy, env, n_steps=32, batch_size=64, seed=0, device="cpu", hold_gate=False,
                          policy_kwargs=dict(hidden_size=16))
        model.learn(512)
        return th.cat([p.detach().flatten() for p in model.policy.parameters()])

    fast = trained_parameters()
    monkeypatch.setattr(FastAgentView, "gen_obs", MiniGridEnv.gen_obs)
    assert th.equal(trained_parameters(), fast)


def test_save_and_load_give_the_same_actions(tmp_path):
    env = make_vec_env("OpCost-MiniGrid-MultiRoom-N4-S5-v0", n_envs=2, seed=0)
    model = OpCostPPO(OpCostPolicy, env, policy_kwargs=dict(hidden_size=16, update_rule="fused"), **SMALL)
    model.learn(32)
    model.save(tmp_path / "model.zip")
    loaded = OpCostPPO.load(tmp_path / "model.zip", device="cpu")
    assert loaded.policy.update_rule == "fused" and loaded.gate_ent_coef == model.gate_ent_coef
    obs = env.reset()
    state, loaded_state = None, None
    starts = np.ones(2, dtype=bool)
    for _ in range(5):
        action, state = model.predict(obs, state, starts, deterministic=True)
        loaded_action, loaded_state = loaded.predict(obs, loaded_state, starts, deterministic=True)
        np.testing.assert_array_equal(action, loaded_action)
        np.testing.assert_allclose(state[0], loaded_state[0])
        obs, _, dones, _ = env.step(action)
        starts = dones
    policy_path = tmp_path / "policy.pt"
    model.policy.save(policy_path)
    assert isinstance(OpCostPolicy.load(policy_path), OpCostPolicy)


def test_predict_encodes_only_observed_rows():
    env = make_vec_env("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", n_envs=3, seed=0)
    model = OpCostPPO(OpCostPolicy, env, policy_kwargs=dict(hidden_size=16), **SMALL)
    obs = env.reset()
    obs["observed"][:] = [[1], [0], [0]]
    model.policy.reset_counters()
    model.predict(obs, None, np.ones(3, dtype=bool))
    assert model.policy.encoder_calls == 1 and model.policy.rows_seen == 3


def test_metrics_and_bonus_schedule_are_logged(tmp_path):
    model = OpCostPPO(OpCostPolicy, tick_vec_env(), policy_kwargs=dict(hidden_size=8), **SMALL)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    schedule = BonusSchedule(lam=0.7, after_success=None)
    model.learn(64, callback=[schedule, OpCostMetrics()])
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    keys = set(rows[-1])
    for key in ("opcost/prediction_rate", "opcost/lam", "opcost/energy_per_episode", "opcost/encoder_calls_per_step",
                "opcost/bonus_active", "train/actor_value_loss", "train/gate_value_loss", "train/actor_entropy",
                "train/gate_entropy"):
        assert key in keys, key
    assert float(rows[-1]["opcost/lam"]) == 0.7
    assert model.env.env_method("get_wrapper_attr", "lam") == [0.7, 0.7]
    rate = float(rows[-1]["opcost/prediction_rate"])
    calls = float(rows[-1]["opcost/encoder_calls_per_step"])
    assert calls == model.rollout_buffer.observations["observed"].mean()
    # the rate counts the observations a rollout's steps delivered, the calls those its steps read:
    # they differ by the one step per env at either end of the rollout
    assert 0 < rate < 1 and abs(calls - (1 - rate)) <= 2 / 32


class _Infos(BonusSchedule):
    """A schedule fed by hand."""

    def feed(self, successes, steps_each: int = 1):
        for success in successes:
            self.num_timesteps += steps_each
            self.locals = {"infos": [{"is_success": success}], "dones": [True]}
            self._on_step()


def test_bonus_schedule_waits_for_success_then_ramps():
    env = tick_vec_env(n_envs=1)
    schedule = _Infos(lam=1.0, after_success=0.75, window=4, ramp_steps=10)
    schedule.model = SimpleNamespace(get_env=lambda: env)
    schedule._on_training_start()
    schedule.feed([True, False, True, False])
    assert schedule.switched_at is None and env.env_method("get_wrapper_attr", "lam") == [0.0]
    schedule.feed([True, True])
    assert schedule.switched_at == 6
    schedule.feed([True] * 5)
    assert env.env_method("get_wrapper_attr", "lam") == [pytest.approx(0.5)]
    schedule.feed([False] * 10)
    assert env.env_method("get_wrapper_attr", "lam") == [1.0]


def test_bonus_schedule_releases_a_held_gate_at_the_end_of_the_switching_rollout():
    env = tick_vec_env(n_envs=1)
    schedule = _Infos(lam=1.0, after_success=1.0, window=1)
    schedule.model = SimpleNamespace(get_env=lambda: env, logger=RecordingLogger(), gate_held=True)
    schedule._on_training_start()
    schedule.feed([True])
    assert schedule.switched_at is not None and schedule.model.gate_held  # mid-rollout: still held
    schedule._on_rollout_end()
    assert not schedule.model.gate_held


def test_a_schedule_at_lam_0_keeps_a_held_gate_held_and_a_constraint_releases_it():
    env = tick_vec_env(n_envs=1, cost_form="charge")
    for schedule, released in ((_Infos(lam=0.0, after_success=None), False),
                               (ConstrainedLam(target_prediction=0.5, after_success=None), True)):
        schedule.model = SimpleNamespace(get_env=lambda: env, logger=RecordingLogger(), gate_held=True)
        schedule._on_training_start()
        schedule._on_rollout_end()
        assert schedule.switched_at == 0 and schedule.model.gate_held is not released


def test_bonus_schedule_defaults_logs_and_announces_the_switch(capsys):
    default = BonusSchedule(lam=1.0)
    assert default.after_success == 0.8 and default.outcomes.maxlen == 100 and default.verbose == 0
    env = tick_vec_env(n_envs=1)
    logger = RecordingLogger()
    for verbose in (0, 1):
        schedule = _Infos(lam=1.0, after_success=1.0, window=1, verbose=verbose)
        schedule.model = SimpleNamespace(get_env=lambda: env, logger=logger)
        schedule._on_training_start()
        schedule._on_rollout_end()
        assert logger.values["opcost/bonus_active"] == 0.0
        schedule.feed([True], steps_each=5)
        schedule._on_rollout_end()
        assert logger.values["opcost/bonus_active"] == 1.0
    assert capsys.readouterr().out == "BonusSchedule: lam switched on at step 5\n"


def test_stop_when_solved_ends_learning_on_a_full_solved_window():
    stop = StopWhenSolved(threshold=0.5, window=3)
    steps = []
    for success, done in [(True, True), (False, False), (True, True), (False, True), (True, True)]:
        stop.locals = {"infos": [{"is_success": success}], "dones": [done]}
        steps.append(stop._on_step())
    assert steps == [True, True, True, False, False] and stop.solved
    with pytest.raises(ValueError, match="metric must be one of"):
        StopWhenSolved(0.5, metric="kills")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"lam": float("nan")}, "lam must be a finite float >= 0"),
        ({"lam": 1.0, "metric": "kills"}, "metric must be one of"),
        ({"lam": 1.0, "window": 0}, "window must be >= 1"),
    ],
)
def test_bonus_schedule_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BonusSchedule(**kwargs)


def test_policy_bad_input():
    env = OpCostWrapper(TickEnv())
    with pytest.raises(ValueError, match="update_rule must be one of"):
        OpCostPolicy(env.observation_space, env.action_space, lambda _: 1e-3, update_rule="mix")
    with pytest.raises(ValueError, match="observation_space must be an OpCostWrapper's Dict"):
        OpCostPolicy(env.observation_space["obs"], env.action_space, lambda _: 1e-3)
    with pytest.raises(ValueError, match="gate_ent_coef must be a finite float >= 0"):
        OpCostPPO(OpCostPolicy, tick_vec_env(), gate_ent_coef=-1.0)
    with pytest.raises(TypeError, match=r"^policy must be OpCostPolicy \(or a subclass\), actual value: Recurrent\w+Policy$"):
        OpCostPPO("MultiInputLstmPolicy", tick_vec_env())


def test_import_opcost_gym_does_not_import_torch():
    import subprocess
    import sys

    code = "import sys, opcost_gym; assert 'torch' not in sys.modules; opcost_gym.sb3.OpCostPPO; assert 'torch' in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


_ = opcost_gym


class MeanEncoder(th.nn.Module):
    """A user's encoder: the mean of the observation, tiled."""

    def __init__(self, observation_space, keys, latent_dim, scale: float = 1.0):
        super().__init__()
        self.latent_dim, self.scale = latent_dim, scale
        self.calls = 0

    def forward(self, obs):
        self.calls += 1
        return (obs["obs"].float().mean(dim=1, keepdim=True) * self.scale).tanh().expand(-1, self.latent_dim)


def test_encoder_overridden_through_policy_kwargs(tmp_path):
    policy_kwargs = dict(hidden_size=8, encoder_class=MeanEncoder, encoder_kwargs=dict(scale=0.1))
    model = OpCostPPO(OpCostPolicy, tick_vec_env(), policy_kwargs=policy_kwargs, **SMALL)
    model.learn(32)
    assert isinstance(model.policy.encoder, MeanEncoder) and model.policy.encoder.calls > 0
    model.save(tmp_path / "model.zip")
    assert OpCostPPO.load(tmp_path / "model.zip").policy.encoder.scale == 0.1


class RecordingLogger:
    def __init__(self):
        self.values: dict = {}

    def record(self, key, value, exclude=None):
        self.values[key] = value


def step_info(observed: bool, reward_ext: float, episode: dict | None = None) -> dict:
    info = {"observed": observed, "reward_ext": reward_ext}
    if episode is not None:
        info["opcost_episode"] = episode
    return info


def fake_vec_env(lam: float) -> SimpleNamespace:
    """The calls ``OpCostMetrics`` makes on a vector env: its wrapper's ``lam`` and pathways."""
    attributes = {"_lam": lam, "pathways": default_pathways()}
    return SimpleNamespace(env_method=lambda method, name, **kwargs: [attributes[name]],
                           get_attr=lambda name, **kwargs: [lam])


def test_metrics_logged_from_hand_fed_steps():
    metrics = OpCostMetrics(window=2)
    policy = SimpleNamespace(encoder_calls=0, rows_seen=0)
    policy.reset_counters = lambda: policy.__dict__.update(encoder_calls=0, rows_seen=0)
    logger = RecordingLogger()
    env = fake_vec_env(lam=0.25)
    metrics.model = SimpleNamespace(policy=policy, logger=logger, get_env=lambda: env)
    metrics._on_rollout_start()
    episode_a = {"prediction_rate": 0.2, "energy": 6.0}
    episode_b = {"prediction_rate": 0.0, "energy": 4.0}
    episode_c = {"prediction_rate": 1.0, "energy": 2.0}
    for infos in (
        [step_info(True, 1.0), step_info(False, 0.5)],
        [step_info(False, 2.0, episode_a), step_info(False, 0.5)],
        [step_info(True, 4.0), step_info(True, 3.0, episode_b)],
        [step_info(False, 1.0, episode_c), step_info(True, 0.0)],
    ):
        metrics.locals = {"infos": infos}
        metrics._on_step()
    policy.encoder_calls, policy.rows_seen = 3, 8
    metrics._on_rollout_end()
    assert logger.values == {
        "opcost/prediction_rate": 1 - 4 / 8,
        "opcost/episode_prediction_rate": (0.0 + 1.0) / 2,  # the last two episodes
        "opcost/energy_per_episode": (4.0 + 2.0) / 2,
        "opcost/episode_return_ext": ((0.5 + 0.5 + 3.0) + (4.0 + 1.0)) / 2,
        "opcost/lam": 0.25,
        "opcost/encoder_calls_per_step": 3 / 8,
    }
    metrics._on_rollout_start()
    assert policy.encoder_calls == 0 and policy.rows_seen == 0
    default = OpCostMetrics()
    assert default.episode_returns.maxlen == default.episode_prediction_rates.maxlen == 100 and default.verbose == 0


def test_metrics_without_encoder_counters():
    metrics = OpCostMetrics()
    logger = RecordingLogger()
    env = fake_vec_env(lam=0.0)
    metrics.model = SimpleNamespace(policy=SimpleNamespace(), logger=logger, get_env=lambda: env)  # a stock policy
    metrics._on_rollout_start()
    metrics.locals = {"infos": [step_info(True, 1.0)]}
    metrics._on_step()
    metrics._on_rollout_end()
    assert logger.values == {"opcost/prediction_rate": 0.0, "opcost/lam": 0.0}


def ended(returns_and_lengths, done=True) -> dict:
    infos = [{"episode": {"r": r, "l": length}} for r, length in returns_and_lengths]
    return {"infos": infos, "dones": [done] * len(infos)}


def test_bonus_schedule_on_the_return_reads_the_episode_return():
    env = tick_vec_env(n_envs=1)
    schedule = BonusSchedule(lam=0.3, after_success=4.0, window=2, metric="return")
    schedule.model = SimpleNamespace(get_env=lambda: env)
    schedule._on_training_start()
    for rollout_locals in (ended([(1.0, 50), (2.0, 50)]), ended([(9.0, 1)], done=False)):
        schedule.locals = rollout_locals
        schedule._on_step()
    assert list(schedule.outcomes) == [1.0, 2.0] and schedule.switched_at is None
    schedule.num_timesteps = 40
    schedule.locals = ended([(6.0, 1), (7.0, 1)])
    schedule._on_step()
    assert schedule.switched_at == 40 and env.env_method("get_wrapper_attr", "lam") == [0.3]


def test_stop_when_solved_on_the_return(capsys):
    stop = StopWhenSolved(threshold=5.0, window=2, metric="return", verbose=1)
    assert stop.solved is False
    stop.locals = ended([(4.0, 100), (5.0, 100)])
    assert stop._on_step() and not stop.solved
    stop.locals = ended([(6.0, 1)])
    assert not stop._on_step() and stop.solved
    assert capsys.readouterr().out == "StopWhenSolved: solved at step 0\n"
    default = StopWhenSolved(threshold=0.5)
    assert default.outcomes.maxlen == 100 and default.metric == "success" and default.verbose == 0


def test_success_metric_ignores_episodes_without_a_success_flag():
    stop = StopWhenSolved(threshold=0.5, window=1)
    stop.locals = ended([(9.0, 1)])
    assert stop._on_step() and list(stop.outcomes) == []


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"lam": -0.1}, "lam must be a finite float >= 0"),
        ({"lam": 1.0, "after_success": float("nan")}, "after_success must be a finite float or None"),
        ({"lam": 1.0, "ramp_steps": -1}, "ramp_steps >= 0"),
    ],
)
def test_bonus_schedule_nan_and_negative_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BonusSchedule(**kwargs)


@pytest.mark.parametrize(
    "kwargs, message",
    [({"threshold": 0.5, "window": 0}, "window must be >= 1"),
     ({"threshold": float("nan")}, "threshold must be a finite float")],
)
def test_stop_when_solved_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        StopWhenSolved(**kwargs)


def test_ppo_bad_input():
    with pytest.raises(ValueError, match="^clip_range_vf must be None: OpCostPPO does not clip its value heads$"):
        OpCostPPO(OpCostPolicy, tick_vec_env(), clip_range_vf=0.2)
    with pytest.raises(ValueError, match="prediction_coef must be a finite float >= 0"):
        OpCostPPO(OpCostPolicy, tick_vec_env(), prediction_coef=float("nan"))
    with pytest.raises(ValueError, match="^prediction_coef must be 0 with update_rule='fused': the fused cell sees the encoding it predicts$"):
        OpCostPPO(OpCostPolicy, tick_vec_env(), prediction_coef=0.1, policy_kwargs=dict(update_rule="fused"))


def test_policy_needs_the_wrappers_multidiscrete_action_space():
    env = OpCostWrapper(TickEnv())
    with pytest.raises(ValueError, match="action_space must be an OpCostWrapper's MultiDiscrete"):
        OpCostPolicy(env.observation_space, gym.spaces.Discrete(6), lambda _: 1e-3)


def test_lam_set_through_sb3_set_attr_is_reported_as_an_error():
    env = make_vec_env(lambda: OpCostWrapper(TickEnv(terminate_at=7)), n_envs=1)
    model = OpCostPPO(OpCostPolicy, env, policy_kwargs=dict(hidden_size=8), **SMALL)
    env.set_attr("lam", 0.5)  # lands on the Monitor around each OpCostWrapper
    assert env.env_method("get_wrapper_attr", "_lam") == [0.0]
    with pytest.raises(ValueError, match=r"report lam=0.5 but apply lam=0.0: .*env_method\('set_lam', value\)"):
        model.learn(16, callback=OpCostMetrics())
    env.env_method("set_lam", 0.5)
    model.learn(16, callback=OpCostMetrics())


def episode_end(**info) -> dict:
    return {"infos": [info], "dones": [True]}


def charge_vec_env() -> DummyVecEnv:
    return tick_vec_env(n_envs=1, cost_form="charge")


def constrained(env, **kwargs) -> ConstrainedLam:
    schedule = ConstrainedLam(after_success=None, window=2, lam_lr=0.1, **kwargs)
    schedule.model = SimpleNamespace(get_env=lambda: env, logger=RecordingLogger())
    schedule._on_training_start()
    return schedule


def feed_episodes(schedule, infos) -> None:
    for info in infos:
        schedule.locals = episode_end(**info)
        schedule._on_step()
    schedule._on_rollout_end()


def test_constrained_lam_moves_towards_a_target_prediction_rate():
    env = charge_vec_env()
    schedule = constrained(env, target_prediction=0.5, lam=0.2, lam_kp=0.0)
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.1}}])
    assert schedule.lam == 0.2  # half a window: no step yet
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.3}}])
    assert schedule.lam == pytest.approx(0.2 + 0.1 * (0.5 - 0.2))
    assert env.env_method("get_wrapper_attr", "lam") == [pytest.approx(0.23)]
    logged = schedule.model.logger.values
    assert logged["opcost/constraint"] == pytest.approx(0.2) and logged["opcost/constraint_target"] == 0.5
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.9}}] * 2)  # above the target: lam falls
    assert schedule.lam == pytest.approx(0.23 - 0.1 * 0.4)


def test_constrained_lam_with_a_proportional_term_is_a_pi_controller():
    env = charge_vec_env()
    schedule = constrained(env, target_prediction=0.5, lam=0.2, lam_kp=0.5)
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.2}}] * 2)  # error 0.3
    assert schedule.integral == pytest.approx(0.2 + 0.1 * 0.3)
    assert schedule.lam == pytest.approx(0.23 + 0.5 * 0.3)
    assert env.env_method("get_wrapper_attr", "lam") == [pytest.approx(0.38)]
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.9}}] * 2)  # error -0.4: P pulls lam to 0
    assert schedule.integral == pytest.approx(0.19) and schedule.lam == 0.0
    restored = constrained(env, target_prediction=0.5, lam_kp=0.5)
    restored.load_state(schedule.state())
    assert (restored.lam, restored.integral) == (0.0, pytest.approx(0.19))


def test_a_two_sided_budget_pulls_an_overshooting_rate_back_with_a_negative_lam():
    env = charge_vec_env()
    schedule = constrained(env, target_prediction=0.5, lam=0.05, lam_kp=0.5, two_sided=True)
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.9}}] * 2)  # error -0.4
    assert schedule.integral == pytest.approx(0.05 - 0.1 * 0.4) and schedule.lam == pytest.approx(0.01 - 0.5 * 0.4)
    assert env.env_method("get_wrapper_attr", "lam") == [pytest.approx(-0.19)]
    env.reset()
    _, reward, *_ = env.step(np.array([[0, 0]]))  # observe: the charge's -lam for observing: now a reward
    assert reward[0] == pytest.approx(1.0 + 0.19)
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.7}}] * 2)  # still above: the integral turns negative too
    assert schedule.integral == pytest.approx(0.01 - 0.1 * 0.2) and schedule.lam == pytest.approx(-0.01 - 0.5 * 0.2)
    one_sided = constrained(charge_vec_env(), target_prediction=0.5, lam=0.05, lam_kp=0.5)
    feed_episodes(one_sided, [{"opcost_episode": {"prediction_rate": 0.9}}] * 2)
    assert one_sided.lam == 0.0


def test_a_ramped_budget_raises_its_target_from_zero_and_leaves_lam_to_the_controller():
    env = charge_vec_env()
    schedule = constrained(env, target_prediction=0.6, lam=0.2, lam_kp=0.0, ramp_steps=100)
    schedule.num_timesteps = 25
    assert schedule.current_target() == pytest.approx(0.15) and schedule.current_lam() == 0.2
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.05}}] * 2)  # error 0.1 against the ramped target
    assert schedule.lam == pytest.approx(0.2 + 0.1 * 0.1)
    assert schedule.model.logger.values["opcost/constraint_target"] == pytest.approx(0.15)
    schedule.num_timesteps = 400  # past the ramp: the full target
    feed_episodes(schedule, [{"opcost_episode": {"prediction_rate": 0.05}}] * 2)
    assert schedule.lam == pytest.approx(0.21 + 0.1 * 0.55) and schedule.current_target() == 0.6
    assert env.env_method("get_wrapper_attr", "lam") == [pytest.approx(0.265)]


def test_constrained_lam_grows_while_the_success_floor_holds_and_never_goes_negative():
    env = charge_vec_env()
    schedule = constrained(env, min_success=0.8, lam_kp=0.0)
    feed_episodes(schedule, [{"is_success": True}] * 2)
    assert schedule.lam == pytest.approx(0.1 * 0.2)
    feed_episodes(schedule, [{"is_success": False}] * 2)
    assert schedule.lam == 0.0 and env.env_method("get_wrapper_attr", "lam") == [0.0]
    with pytest.raises(ValueError, match=r"^min_success needs an env that reports info\['is_success'\]; give min_return instead$"):
        feed_episodes(schedule, [{"episode": {"r": 1.0, "l": 3}}])


def test_constrained_lam_on_a_return_floor_is_scaled_by_the_floor():
    schedule = constrained(charge_vec_env(), min_return=-20.0, lam_kp=0.0)
    feed_episodes(schedule, [{"episode": {"r": -10.0, "l": 5}}, {"episode": {"r": -14.0, "l": 5}}])
    assert schedule.lam == pytest.approx(0.1 * (-12.0 + 20.0) / 20.0)


def test_constrained_lam_waits_for_the_task_to_be_solved_and_keeps_its_state():
    env = charge_vec_env()
    schedule = ConstrainedLam(target_prediction=0.5, after_success=1.0, window=2, lam=0.3)
    schedule.model = SimpleNamespace(get_env=lambda: env, logger=RecordingLogger())
    schedule._on_training_start()
    feed_episodes(schedule, [{"is_success": False, "opcost_episode": {"prediction_rate": 0.0}}] * 3)
    assert schedule.switched_at is None and schedule.lam == 0.3 and env.env_method("get_wrapper_attr", "lam") == [0.0]
    feed_episodes(schedule, [{"is_success": True, "opcost_episode": {"prediction_rate": 0.0}}] * 2)
    assert schedule.switched_at is not None and env.env_method("get_wrapper_attr", "lam") == [0.3]
    copy = ConstrainedLam(target_prediction=0.5, after_success=1.0, window=2)
    copy.load_state(schedule.state())
    assert copy.state() == schedule.state() == {"switched_at": schedule.switched_at, "outcomes": [1.0, 1.0],
                                                "lam": 0.3, "integral": 0.3, "measured": [0.0]}


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({}, r"give exactly one of \('target_prediction', 'min_success', 'min_return'\), actual: none"),
        ({"target_prediction": 0.5, "min_success": 0.9}, r"actual: \['min_success', 'target_prediction'\]"),
        ({"target_prediction": 1.0}, r"target_prediction must be a rate in \(0, 1\), actual value: 1.0"),
        ({"min_success": 0.0}, r"min_success must be a rate in \(0, 1\)"),
        ({"min_return": float("nan")}, "min_return must be a finite float, actual value: nan"),
        ({"target_prediction": 0.5, "lam_lr": 0.0}, "lam_lr must be a finite float > 0"),
        ({"target_prediction": 0.5, "lam_kp": -0.1}, "lam_kp must be a finite float >= 0"),
        ({"min_success": 0.9, "ramp_steps": 100}, "ramp_steps raises a target_prediction; it does not apply to min_success"),
        ({"min_success": 0.9, "two_sided": True}, "two_sided holds a target_prediction from both sides; it does not "
                                                   "apply to min_success"),
    ],
)
def test_constrained_lam_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ConstrainedLam(**kwargs)


def test_constrained_lam_refuses_the_paper_bonus_and_a_budget_under_the_penalty():
    def started(cost_form, **constraint):
        schedule = ConstrainedLam(after_success=None, **constraint)
        schedule.model = SimpleNamespace(get_env=lambda: tick_vec_env(n_envs=1, cost_form=cost_form),
                                         logger=RecordingLogger())
        schedule._on_training_start()
        return schedule

    with pytest.raises(ValueError, match=r"^ConstrainedLam needs cost_form 'charge' or 'penalty': under the paper's 'bonus'"):
        started("bonus", target_prediction=0.5)
    with pytest.raises(ValueError, match=r"^cost_form 'penalty' runs away under target_prediction \(every step pays"):
        started("penalty", target_prediction=0.5)
    assert started("penalty", min_success=0.9).constraint == "min_success"  # a floor may take the penalty


def test_constrained_lam_defaults_and_what_it_passes_on(capsys):
    default = ConstrainedLam(target_prediction=0.5)
    assert (default.lam_lr, default.after_success, default.outcomes.maxlen, default.verbose) == (0.05, 0.8, 100, 0)
    assert default.measured.maxlen == 100 and default.lam == 0.0 and default.lam_kp == 0.5
    env = charge_vec_env()
    schedule = ConstrainedLam(min_return=5.0, after_success=4.0, window=1, metric="return", verbose=1)
    schedule.model = SimpleNamespace(get_env=lambda: env, logger=RecordingLogger())
    schedule._on_training_start()
    schedule.num_timesteps = 7
    feed_episodes(schedule, [{"episode": {"r": 4.5, "l": 1}}])  # a return of 4.5 passes after_success=4
    assert schedule.metric == "return" and schedule.switched_at == 7
    assert capsys.readouterr().out == "BonusSchedule: lam switched on at step 7\n"


def test_a_gate_start_sets_an_untrained_gates_probabilities():
    model = OpCostPPO(OpCostPolicy, tick_vec_env(n_envs=2), n_steps=8, batch_size=16, device="cpu",
                      policy_kwargs=dict(hidden_size=8))
    model.policy.set_gate_start(model.observing_pathway, 0.9)
    probabilities = th.softmax(model.policy.gate_net(th.zeros(2, 8)), dim=1)
    th.testing.assert_close(probabilities, th.tensor([[0.9, 0.1], [0.9, 0.1]]))
    with pytest.raises(ValueError, match=r"^probability must lie in \(0, 1\), actual value: 1.0$"):
        model.policy.set_gate_start(0, 1.0)


def saturated_game_variable_units(env_id: str) -> float:
    """The fraction of the encoder's game-variable tanh units past 0.95 at an untrained start, over the
    observed steps of a random episode's start."""
    env = gym.make(env_id)
    th.manual_seed(0)
    policy = OpCostPolicy(env.observation_space, env.action_space, lambda _: 1e-3)
    obs, _ = env.reset(seed=0)
    rows = [obs["gamevariables"]]
    env.action_space.seed(0)
    for _ in range(40):
        obs, *_ = env.step(env.action_space.sample())
        if obs["observed"][0]:
            rows.append(obs["gamevariables"])
    env.close()
    assert len(rows) > 10 and np.ptp(np.array(rows)[:, 0]) > 0  # some shots were fired
    with th.no_grad():
        units = policy.encoder.encoders["gamevariables"](th.as_tensor(np.array(rows)))
    return float((units.abs() > 0.95).float().mean())


def test_the_scaled_game_variables_leave_the_encoders_units_unsaturated():
    assert saturated_game_variable_units("OpCost-Vizdoom-DefendCenter-v0") > 0.5  # raw ammo 26 and health 100
    assert saturated_game_variable_units("OpCost-Vizdoom-DefendCenter-v1") < 0.05


@pytest.mark.parametrize("kwargs, first_kernel, features", [
    ({}, (8, 8), 64 * 4 * 6),                                 # 60x80x3: the Nature CNN
    ({"grey": True, "downscale": 4}, (4, 4), 32 * 4 * 7),     # 30x40x1: too small for it
])
def test_the_pixel_encoder_fits_the_screen(kwargs, first_kernel, features):
    env = gym.make("OpCost-Vizdoom-DefendCenter-v1", **kwargs)
    policy = OpCostPolicy(env.observation_space, env.action_space, lambda _: 1e-3)
    screen = policy.encoder.encoders["screen"]
    assert screen.cnn[0].kernel_size == first_kernel
    assert screen.cnn[0].in_channels == env.observation_space["screen"].shape[2]
    obs, _ = env.reset(seed=0)
    with th.no_grad():
        assert screen(th.as_tensor(obs["screen"][None])).shape == (1, features)
    env.close()


def screen_model(tmp_path, **encoder_kwargs) -> OpCostPPO:
    """A tiny OpCostPPO on grey ViZDoom screens, saved and loaded back."""
    env = make_vec_env("OpCost-Vizdoom-DefendCenter-v1", n_envs=1, seed=0, env_kwargs={"grey": True})
    model = OpCostPPO(OpCostPolicy, env, n_steps=8, batch_size=8, seed=0, device="cpu",
                      policy_kwargs=dict(hidden_size=16, encoder_kwargs=encoder_kwargs))
    model.save(tmp_path / "model.zip")
    env.close()
    return OpCostPPO.load(tmp_path / "model.zip", device="cpu")


def test_the_pixel_encoders_widths_are_set_and_kept_through_save_and_load(tmp_path):
    screen = screen_model(tmp_path, pixel_channels=(16, 32, 24)).policy.encoder.encoders["screen"]
    convolutions = [layer for layer in screen.cnn if isinstance(layer, th.nn.Conv2d)]
    assert [c.out_channels for c in convolutions] == [16, 32, 24]
    assert [c.kernel_size for c in convolutions] == [(8, 8), (4, 4), (3, 3)]
    with th.no_grad():
        assert screen(th.zeros(2, 1, 60, 80, dtype=th.uint8)).shape == (2, 24 * 4 * 6)  # SB3 moved the channels first


def vizdoom_screens(steps: int) -> th.Tensor:
    env = gym.make("OpCost-Vizdoom-DefendCenter-v1", grey=True)
    obs, _ = env.reset(seed=0)
    screens = [obs["screen"]]
    for _ in range(steps - 1):
        obs, *_ = env.step(env.action_space.sample())
        screens.append(obs["screen"])
    env.close()
    return th.as_tensor(np.array(screens))


def test_a_bfloat16_pixel_encoder_computes_the_float32_one_to_bfloat16_precision(tmp_path):
    model = screen_model(tmp_path, pixel_dtype="bfloat16")
    bfloat16 = model.policy.encoder.encoders["screen"]
    assert bfloat16.autocast_bfloat16  # kept through save and load
    float32 = OpCostPolicy(model.observation_space, model.action_space, lambda _: 1e-3,
                           hidden_size=16).encoder.encoders["screen"]
    float32.load_state_dict(bfloat16.state_dict())
    screens = vizdoom_screens(16).permute(0, 3, 1, 2)  # channels first, as SB3 gives them
    outputs = {}
    for name, encoder in (("float32", float32), ("bfloat16", bfloat16)):
        encoder.zero_grad()
        out = encoder(screens)
        out.square().sum().backward()
        weight = encoder.cnn[0].weight
        outputs[name] = out.detach(), weight.grad.clone()
        assert out.dtype == weight.dtype == weight.grad.dtype == th.float32
    assert bfloat16.cnn[0].weight.is_contiguous(memory_format=th.channels_last)
    for exact, low in zip(outputs["float32"], outputs["bfloat16"]):
        assert not th.equal(exact, low)  # it did run in bfloat16
        assert (exact - low).abs().max() < 0.02 * exact.abs().max()  # measured: 0.4% to 0.6%


def test_a_grey_screens_encoder_runs_in_channels_last_memory_and_computes_the_plain_one(tmp_path):
    grey = screen_model(tmp_path).policy.encoder.encoders["screen"]
    assert grey.channels_last_memory and not grey.autocast_bfloat16
    assert all(conv.weight.is_contiguous(memory_format=th.channels_last)
               for conv in grey.cnn if isinstance(conv, th.nn.Conv2d))
    plain = copy.deepcopy(grey)
    plain.channels_last_memory = False
    plain.cnn = plain.cnn.to(memory_format=th.contiguous_format)
    screens = vizdoom_screens(16).permute(0, 3, 1, 2)
    outputs = {}
    for name, encoder in (("channels last", grey), ("plain", plain)):
        out = encoder(screens)
        out.square().sum().backward()
        outputs[name] = out.detach(), encoder.cnn[0].weight.grad.contiguous()
    for fast, exact in zip(outputs["channels last"], outputs["plain"]):
        th.testing.assert_close(fast, exact, rtol=1e-4, atol=1e-5 * exact.abs().max().item())
    colour = PerceptionEncoder(spaces.Dict({"screen": spaces.Box(0, 255, (60, 80, 3), np.uint8)}), ["screen"],
                               32).encoders["screen"]
    assert not colour.channels_last_memory and colour.cnn[0].weight.is_contiguous()


@pytest.mark.parametrize("capabilities, warns", [
    ({"cpu_name": "Test CPU", "avx2": True, "avx512_bf16": False}, True),
    ({"cpu_name": "Test CPU", "avx512_bf16": True}, False),
    ({"cpu_name": "Test CPU", "amx_bf16": True}, False),
])
def test_a_bfloat16_pixel_encoder_warns_on_a_cpu_without_bfloat16_instructions(monkeypatch, capabilities, warns):
    monkeypatch.setattr(th.cpu, "get_capabilities", lambda: capabilities)
    screen = spaces.Dict({"screen": spaces.Box(0, 255, (60, 80, 1), np.uint8)})
    grid = spaces.Dict({"image": spaces.Box(0, 10, (7, 7, 3), np.uint8)})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        PerceptionEncoder(screen, ["screen"], 32, pixel_dtype="bfloat16")
        PerceptionEncoder(grid, ["image"], 32, pixel_dtype="bfloat16")  # no pixels: nothing runs in bfloat16
        PerceptionEncoder(screen, ["screen"], 32)
    messages = [str(w.message) for w in caught]
    assert messages == (["pixel_dtype='bfloat16' on a CPU without bfloat16 instructions (Test CPU): torch emulates "
                         "them and the pixel CNN runs several times slower than in float32"] if warns else [])


def test_the_gated_distribution_samples_as_sb3s_multi_categorical():
    logits = th.randn(64, 2 + 3, generator=th.Generator().manual_seed(0)) * 3
    checked = MultiCategoricalDistribution([2, 3]).proba_distribution(logits)
    gate, actor = (Categorical(logits=part, validate_args=False) for part in th.split(logits, [2, 3], dim=1))
    gated = GatedActions(gate, [actor])
    samples = []
    for distribution in (checked, gated):
        th.manual_seed(1)
        samples.append(distribution.get_actions())
    assert th.equal(*samples)  # the same draws: committed models evaluate to the same episodes
    assert th.equal(checked.get_actions(deterministic=True), gated.get_actions(deterministic=True))
    th.testing.assert_close(checked.log_prob(samples[0]), gated.log_prob(samples[0]))
    th.testing.assert_close(checked.entropy(), gated.entropy())
    with pytest.raises(RuntimeError, match="probability tensor contains"):
        GatedActions(Categorical(logits=th.full((1, 2), float("nan")), validate_args=False), []).get_actions()
