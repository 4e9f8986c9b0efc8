"""Reference gates, the foreseen-error gate in training, and the frontier over them."""

import json
import threading

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv
from typer.testing import CliRunner

from opcost_gym import OpCostWrapper
from opcost_gym.cli import app
from opcost_gym.experiment import RunError, RunFolder, TrainConfig, evaluate, load_model, read_traces, train
from opcost_gym.experiment.config import make_env
from opcost_gym.experiment import frontier as frontier_module
from opcost_gym.experiment.frontier import energy_per_success, gate_frontier, own_rate
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
from opcost_gym.sb3.gates import (CoinGate, ExpectedErrorGate, ForeseenError, ForeseenErrorGate, HindsightGate,
                                  LookaheadGate, PeriodicGate, RankedGate, RunningThreshold, fit_foreseen_error,
                                  play, realised_error)
from tests.envs import TickEnv

ENV = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"
TINY = dict(n_envs=2, n_steps=16, batch_size=32, hidden_size=16)


def tick_model(**wrapper_kwargs) -> OpCostPPO:
    env = DummyVecEnv([lambda: OpCostWrapper(TickEnv(terminate_at=9), **wrapper_kwargs)])
    return OpCostPPO(OpCostPolicy, env, n_steps=8, batch_size=8, seed=0, device="cpu", policy_kwargs=dict(hidden_size=8))


def test_a_running_threshold_predicts_below_its_quantile_once_warm():
    threshold = RunningThreshold(0.5, window=4, warmup=2)
    assert list(threshold.predicts([3.0])) == [False]  # warming up
    assert list(threshold.predicts([1.0, 5.0])) == [True, False]  # the median of 3, 1, 5 is 3
    assert list(threshold.predicts([2.0])) == [True]  # window 1, 5, 2 and 3: median 2.5
    assert not RunningThreshold(0.0, warmup=0).predicts([-1e9])[0]
    assert RunningThreshold(1.0, warmup=0).predicts([1e9])[0]
    with pytest.raises(ValueError, match=r"^rate must be a prediction rate in \[0, 1\], actual value: 1.5$"):
        RunningThreshold(1.5)


def test_a_running_threshold_breaks_ties_at_random_to_hold_its_rate():
    assert RunningThreshold(0.25, warmup=0).predicts(np.zeros(400)).all()  # without ties: every tie predicts
    ties = RunningThreshold(0.25, warmup=0, ties=np.random.default_rng(0))
    predicted = np.concatenate([ties.predicts([-1.0] * 10 + [0.0] * 30 + [1.0] * 60) for _ in range(20)])
    assert 0.23 <= predicted.mean() <= 0.27  # all of the lowest tenth, a fraction of the zeros, none of the ones
    assert predicted.reshape(20, 100)[:, :10].all() and not predicted.reshape(20, 100)[:, 40:].any()


@pytest.mark.parametrize("rate, pattern", [(0.5, [True, False] * 4), (0.75, [True, True, True, False] * 2)])
def test_a_periodic_gate_observes_on_a_beat(rate, pattern):
    gate = PeriodicGate(rate)
    gate.reset(np.random.default_rng(0))
    gate.beat.position = 0.0  # the phase, drawn at reset
    assert [gate.choose_next(None, None, None) for _ in pattern] == pattern


def test_a_periodic_gate_predicts_its_rate_from_any_phase():
    gate = PeriodicGate(0.3)
    for seed in range(5):
        gate.reset(np.random.default_rng(seed))
        assert sum(gate.choose_next(None, None, None) for _ in range(100)) in (29, 30, 31)


def test_a_coin_gate_draws_from_the_generator_it_is_reset_with():
    def draws(seed):
        gate = CoinGate(0.3)
        gate.reset(np.random.default_rng(seed))
        return [gate.choose_next(None, None, None) for _ in range(200)]

    assert draws(1) == draws(1) and draws(1) != draws(2)
    assert 40 < sum(draws(1)) < 80


def test_realised_error_is_zero_for_equal_latents_and_positive_otherwise():
    policy = tick_model().policy
    encoded = th.randn(3, 8)
    assert th.equal(realised_error(policy, encoded, encoded, "kl"), th.zeros(3))
    assert th.equal(realised_error(policy, encoded, encoded, "latent"), th.zeros(3))
    other = encoded + th.tensor([[0.0], [1.0], [2.0]])
    assert realised_error(policy, encoded, other, "latent").tolist() == pytest.approx([0.0, 8.0, 32.0])
    kl = realised_error(policy, encoded, encoded + th.tensor([[0.0], [5.0], [50.0]]), "kl")
    assert kl[0] == 0 and (kl[1:] > 0).all()


@pytest.mark.parametrize("gate", [CoinGate(0.5), PeriodicGate(0.5)])
def test_a_deployable_gates_choice_is_the_envs_pathway(gate):
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=9))
    episodes = play(model, env, gate, episodes=3, seed=5)
    assert [e["steps"] for e in episodes] == [9, 9, 9] == [len(e["observed"]) for e in episodes]
    for episode in episodes:  # energy from each step's pathway: 2 observing, 1 predicting
        assert episode["energy"] == 2 * (9 - episode["predicted"]) + episode["predicted"]
    assert play(model, env, gate, episodes=3, seed=5) == episodes  # seeded
    calls_before = model.policy.encoder_calls
    play(model, env, PeriodicGate(1.0), episodes=1, seed=0)
    assert model.policy.encoder_calls == calls_before + 1  # only the reset observation is encoded


def test_a_ranked_gate_predicts_where_its_gate_head_most_wants_to_at_the_rate(monkeypatch):
    model = tick_model()
    # a head whose probability of predicting (pathway 1) is the first unit of h_t
    monkeypatch.setattr(model.policy, "gate_probs", lambda latent, obs: th.cat([1 - latent[:, :1], latent[:, :1]], 1))
    gate = RankedGate(model.policy, 0.25, predicting_pathway=1, window=100)
    wants = np.random.default_rng(0).uniform(0.01, 0.99, 500)
    predicted = np.array([gate.choose_next(model.policy, th.full((1, 8), want), None)[0] for want in wants])[100:]
    assert 0.2 <= predicted.mean() <= 0.3
    assert wants[100:][predicted].min() > 0.6 and wants[100:][~predicted].max() < 0.9


def test_a_ranked_gate_refuses_a_head_that_reads_more_than_the_state():
    with pytest.raises(ValueError, match="a ranked gate needs a gate head that reads h_t alone"):
        RankedGate(tick_model(count_since_observed=4).policy, 0.5, predicting_pathway=1)


def test_a_hindsight_gate_observes_every_step_and_picks_the_latent():
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=9))
    recorded = []
    episodes = play(model, env, HindsightGate(0.5, "latent"), episodes=4, seed=0,
                    record=lambda hidden, action, encoded, predicted: recorded.append(action))
    assert len(recorded) == 36  # every step had both latents
    predicted = sum(e["predicted"] for e in episodes)
    assert 10 <= predicted <= 22  # half, after the threshold's warm-up
    with pytest.raises(ValueError, match="^a hindsight gate needs synchronous pathways of one tick each"):
        play(model, OpCostWrapper(TickEnv(), k=2, asynchronous=True), HindsightGate(0.5), episodes=1, seed=0)
    with pytest.raises(ValueError, match="^score must be one of"):
        HindsightGate(0.5, "loss")


@pytest.mark.parametrize("score", ["kl", "latent"])
def test_an_expected_error_gate_on_a_deterministic_env_chooses_as_the_hindsight_gate(score):
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=9))
    expected = play(model, env, ExpectedErrorGate(env, 0.5, samples=1, score=score), episodes=4, seed=0)
    hindsight = play(model, env, HindsightGate(0.5, score), episodes=4, seed=0)
    assert expected == hindsight  # every draw of the coming step is the step itself
    assert 0 < sum(e["predicted"] for e in expected) < sum(e["steps"] for e in expected)


def test_an_expected_error_gate_draws_the_coming_step_from_copies_and_leaves_the_played_env_alone(base):
    model = load_model(base)
    env = make_env(RunFolder(base).read_config())
    never = play(model, env, ExpectedErrorGate(env, 0.0, samples=3), episodes=3, seed=7)
    assert never == play(model, env, HindsightGate(0.0), episodes=3, seed=7)  # both always observe
    half = play(model, env, ExpectedErrorGate(env, 0.5, samples=3), episodes=3, seed=7)
    assert 0 < sum(e["predicted"] for e in half) < sum(e["steps"] for e in half)
    obs, _ = env.reset(seed=0)
    latent, _, _ = model.policy.unroll(model.policy.obs_to_tensor(obs)[0], th.zeros(1, 1, 16), th.ones(1))

    def draws(seed):
        gate = ExpectedErrorGate(env, 0.5, samples=1, seed=seed)
        return [gate.expected_error(model.policy, latent, np.array([2])).item() for _ in range(8)]

    assert draws(0) == draws(0) and len(set(draws(0))) > 1  # the obstacles' moves differ from draw to draw


def test_a_lookahead_gate_finds_no_worth_in_observing_where_the_reward_ignores_the_actions():
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=5))
    env.reset(seed=0)
    gate = LookaheadGate(env, 0.5, samples=3, horizon=8)
    with th.inference_mode():
        worth = gate.worth_of_observing(model.policy, th.zeros(1, 8), np.array([1]))
    assert worth == 0.0  # each copy's return is the ticks' 1 + ... + 5, whatever it saw
    assert env.unwrapped.tick == 0  # the played env did not move


def test_a_lookahead_gate_plays_from_copies_and_leaves_the_played_env_alone(base):
    model = load_model(base)
    env = make_env(RunFolder(base).read_config())
    never = play(model, env, LookaheadGate(env, 0.0, samples=2, horizon=3), episodes=2, seed=7)
    assert never == play(model, env, HindsightGate(0.0), episodes=2, seed=7)  # both always observe
    half = play(model, env, LookaheadGate(env, 0.5, samples=2, horizon=3), episodes=3, seed=7)
    assert 0 < sum(e["predicted"] for e in half) < sum(e["steps"] for e in half)
    obs, _ = env.reset(seed=0)
    latent, _, _ = model.policy.unroll(model.policy.obs_to_tensor(obs)[0], th.zeros(1, 1, 16), th.ones(1))

    def worths(seed):
        gate = LookaheadGate(env, 0.5, samples=2, horizon=4, seed=seed)
        with th.inference_mode():
            return [gate.worth_of_observing(model.policy, latent, np.array([2])) for _ in range(4)]

    assert worths(0) == worths(0) and env.unwrapped.step_count == 0
    own = play(model, env, LookaheadGate(env, 0.5, samples=2, horizon=3, continuation="own"), episodes=3, seed=7)
    assert 0 < sum(e["predicted"] for e in own) < sum(e["steps"] for e in own)
    probs = model.policy.gate_probs(latent, model.policy.obs_to_tensor(obs)[0])
    assert probs.shape == (1, 2) and th.allclose(probs.sum(dim=1), th.ones(1))


def test_a_lookahead_gate_refuses_what_it_cannot_roll_out():
    env = OpCostWrapper(TickEnv())
    for name in ("samples", "horizon"):
        with pytest.raises(ValueError, match=rf"^{name} must be an integer >= 1, actual value: 0$"):
            LookaheadGate(env, 0.5, **{name: 0})
    with pytest.raises(ValueError, match=r"^continuation must be one of \('coin', 'own'\), actual value: 'learned'$"):
        LookaheadGate(env, 0.5, continuation="learned")


def test_a_lookahead_gate_plays_each_copy_for_as_many_ticks_where_observing_takes_longer():
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=50), k=2, asynchronous=True)
    env.reset(seed=0)
    gate = LookaheadGate(env, 0.5, samples=1, horizon=4)
    with th.inference_mode():
        worth = gate.worth_of_observing(model.policy, th.zeros(1, 8), np.array([1]))
    assert worth == 0.0  # each copy plays on until it has spent 4 ticks: here both gather ticks 1 to 4
    assert env.unwrapped.tick == 0


@pytest.mark.parametrize("gate, name", [(ExpectedErrorGate, "an expected-error gate"), (LookaheadGate, "a lookahead gate")])
def test_a_gate_that_steps_copies_of_the_env_refuses_an_env_its_copies_cannot_stand_for(gate, name):
    if gate is ExpectedErrorGate:
        with pytest.raises(ValueError, match=f"^{name} needs synchronous pathways of one tick each"):
            gate(OpCostWrapper(TickEnv(), k=2, asynchronous=True), 0.5)
    env = OpCostWrapper(TickEnv())
    env.unwrapped.lock = threading.Lock()
    with pytest.raises(ValueError, match=f"^{name} needs an env that copy.deepcopy copies: "):
        gate(env, 0.5)


def test_a_foreseen_error_head_fitted_on_the_expected_error_of_a_deterministic_env_is_the_one_fitted_on_the_realised():
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=9))
    realised = fit_foreseen_error(model, env, 0.5, episodes=3, rounds=2, epochs=2)
    expected = fit_foreseen_error(model, env, 0.5, episodes=3, rounds=2, epochs=2, target="expected", samples=1)
    for name, value in realised.state_dict().items():
        th.testing.assert_close(expected.state_dict()[name], value, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"^target must be one of \('realised', 'expected', 'lookahead'\), "
                                          r"actual value: 'mean'$"):
        fit_foreseen_error(model, env, 0.5, target="mean")


def test_a_foreseen_error_head_fitted_on_the_lookahead_regresses_on_its_worth_of_observing(monkeypatch):
    monkeypatch.setattr(LookaheadGate, "worth_of_observing", lambda self, policy, hidden, action: float(action[0]))
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=9))
    head = fit_foreseen_error(model, env, 0.5, episodes=4, rounds=2, epochs=100, target="lookahead")
    seen = []
    play(model, env, HindsightGate(0.5), episodes=2, seed=9, record=lambda h, a, *_: seen.append(h))
    hidden = th.cat(seen)
    with th.inference_mode():
        for action in range(3):  # each step's worth, here its action, is what the head learned to foresee
            foreseen = head(hidden, th.full((len(hidden), 1), action))
            assert th.allclose(foreseen, th.full_like(foreseen, float(action)), atol=0.1)


def test_an_expected_error_gate_refuses_what_it_cannot_sample():
    env = OpCostWrapper(TickEnv())
    with pytest.raises(ValueError, match=r"^samples must be an integer >= 1, actual value: 0$"):
        ExpectedErrorGate(env, 0.5, samples=0)
    with pytest.raises(ValueError, match="^score must be one of"):
        ExpectedErrorGate(env, 0.5, score="loss")


def test_a_foreseen_error_head_is_fitted_from_its_seed_alone():
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=9))
    first = fit_foreseen_error(model, env, 0.5, episodes=2, rounds=1, epochs=1, seed=3)
    th.rand(5)  # the global generator moves on
    state = th.random.get_rng_state()
    again = fit_foreseen_error(model, env, 0.5, episodes=2, rounds=1, epochs=1, seed=3)
    assert th.equal(th.random.get_rng_state(), state)  # and the fit leaves it where it was
    other = fit_foreseen_error(model, env, 0.5, episodes=2, rounds=1, epochs=1, seed=4)
    for name, value in first.state_dict().items():
        assert th.equal(again.state_dict()[name], value)
    assert not th.equal(other.net[0].weight, first.net[0].weight)


def test_a_continuous_foreseen_error_head_reads_the_action_vector():
    head = ForeseenError(3, [2], continuous=True)
    hidden, action = th.zeros(1, 3), th.tensor([[0.5, -2.0]])
    assert head.features(hidden, action).tolist() == [[0.0, 0.0, 0.0, 0.5, -2.0]]
    with pytest.raises(ValueError, match=r"^a continuous action's action_dims must be \[its length\], actual value: \[2, 2\]$"):
        ForeseenError(3, [2, 2], continuous=True)


def test_a_foreseen_error_head_fits_and_its_gate_survives_a_save(tmp_path):
    model = tick_model()
    env = OpCostWrapper(TickEnv(terminate_at=9))
    head = fit_foreseen_error(model, env, 0.5, episodes=4, rounds=2, epochs=2)
    assert isinstance(head, ForeseenError) and not head.training
    gate = ForeseenErrorGate(head, 0.5)
    episodes = play(model, env, gate, episodes=4, seed=1)
    gate.save(tmp_path / "gate.pt")
    loaded = ForeseenErrorGate.load(tmp_path / "gate.pt")
    assert list(loaded.threshold.scores) == list(gate.threshold.scores) and loaded.threshold.rate == 0.5
    assert play(model, env, loaded, episodes=4, seed=1) == play(model, env, gate, episodes=4, seed=1)
    assert 0 < sum(e["predicted"] for e in episodes) < sum(e["steps"] for e in episodes)


def test_a_gate_set_on_the_model_chooses_every_pathway_and_leaves_the_gate_head_alone():
    model = tick_model()
    model.set_gate(PeriodicGate(0.5), predicting_pathway=1)
    gate_head = {k: v.clone() for k, v in model.policy.gate_net.state_dict().items()}
    model.gate.reset(np.random.default_rng(0))
    model.gate.position = 0.0
    model.learn(16)
    pathways = model.rollout_buffer.actions[:, 0, 0].tolist()
    assert set(pathways) == {0, 1} and all(a != b for a, b in zip(pathways, pathways[1:]))  # on the beat
    assert all(th.equal(gate_head[k], v) for k, v in model.policy.gate_net.state_dict().items())
    assert "gate" not in model.get_parameters() and not model.gate_held


def test_the_multi_step_prediction_loss_rolls_the_predictor_on_its_own_predictions():
    th.manual_seed(0)
    policy = tick_model().policy
    cell = policy.predictor
    n_seq, steps, hidden = 2, 4, 8
    encoded = th.randn(n_seq * steps, hidden)
    cell_input = th.randn(n_seq * steps, cell.input_size)
    one_step = th.randn(n_seq * steps, hidden)
    targets = th.ones(n_seq * steps)
    targets[5] = 0  # sequence 1, step 1: an episode start
    policy.prediction_horizon = 2
    loss = policy._prediction_loss(one_step, encoded, cell_input, targets, n_seq)
    z, x, p = encoded.reshape(2, 4, -1), cell_input.reshape(2, 4, -1), one_step.reshape(2, 4, -1)
    ones = [(p[s, t] - z[s, t]).pow(2).mean() for s in range(2) for t in range(4) if not (s == 1 and t == 1)]
    twos = [(cell(x[s, t][None], p[s, t - 1][None])[0] - z[s, t]).pow(2).mean()
            for s in range(2) for t in range(1, 4) if not (s == 1 and t in (1, 2))]
    th.testing.assert_close(loss, (th.stack(ones).mean() + th.stack(twos).mean()) / 2)
    policy.prediction_horizon = 1
    th.testing.assert_close(policy._prediction_loss(one_step, encoded, cell_input, targets, n_seq), th.stack(ones).mean())
    with pytest.raises(ValueError, match=r"^prediction_horizon must be an integer >= 1, actual value: 0$"):
        OpCostPPO(OpCostPolicy, tick_model().env, n_steps=8, batch_size=8, policy_kwargs=dict(prediction_horizon=0))


def test_the_cost_form_defaults_to_the_charge_under_a_constraint_and_refuses_the_bonus_there():
    assert TrainConfig(ENV).cost_form == "bonus"
    assert TrainConfig(ENV, target_prediction=0.5).cost_form == "charge"
    assert TrainConfig(ENV, min_success=0.9).lam_kp == 0.5
    with pytest.raises(ValueError, match="^cost_form 'bonus' runs away under a constraint"):
        TrainConfig(ENV, target_prediction=0.5, cost_form="bonus")


@pytest.mark.parametrize("kwargs, message", [
    (dict(gate="coin"), r"^gate must be one of \('learned', 'foreseen'\), actual value: 'coin'$"),
    (dict(gate="foreseen", target_prediction=0.5), "^gate 'foreseen' needs algo 'opcost-ppo', a base to fork"),
    (dict(gate="foreseen", fork_from="base"), "^gate 'foreseen' needs algo 'opcost-ppo', a base to fork"),
    (dict(gate="foreseen", fork_from="base", target_prediction=0.5, asynchronous=True),
     "^gate 'foreseen' needs synchronous pathways and no random_gate or random_pathways$"),
    (dict(gate="foreseen", fork_from="base", target_prediction=0.5, foreseen_target="hindsight"),
     r"^foreseen_target must be one of \('realised', 'expected', 'lookahead'\), actual value: 'hindsight'$"),
    (dict(foreseen_target="lookahead"), "^foreseen_target is what gate 'foreseen' is fitted on: give --gate foreseen$"),
])
def test_a_foreseen_gate_config_needs_a_base_and_a_rate(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(ENV, **kwargs)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    run = tmp_path_factory.mktemp("gates") / "lam0_seed0"
    train(TrainConfig(ENV, steps=64, **TINY), run, progress_bar=False)
    evaluate(run, episodes=2)
    return run


def test_a_foreseen_gate_fork_trains_the_actor_under_the_gate_and_keeps_it(base, tmp_path, monkeypatch):
    chosen = []
    choose_next = ForeseenErrorGate.choose_next

    def recording(self, policy, hidden, action):
        predicts = choose_next(self, policy, hidden, action)
        if len(hidden) == TINY["n_envs"]:  # a step of the fork's envs, not of the fits' episodes
            chosen.extend(predicts.tolist())
        return predicts

    monkeypatch.setattr(ForeseenErrorGate, "choose_next", recording)
    fork = tmp_path / "fork"
    config = TrainConfig(ENV, steps=64, fork_from=str(base), bonus_after=0.0, gate="foreseen", target_prediction=0.5,
                         **TINY)
    model = train(config, fork, progress_bar=False)
    assert isinstance(model.gate, ForeseenErrorGate) and RunFolder(fork).gate_file.is_file()
    assert len(chosen) == 64 and 0 < np.mean(chosen) < 1  # every step's pathway, both of them, chosen by the foreseen gate
    loaded = load_model(fork)
    assert isinstance(loaded.gate, ForeseenErrorGate) and loaded.gate.threshold.rate == 0.5
    report = evaluate(fork, episodes=3)
    assert 0 < report["prediction_rate"]["mean"] < 1


def test_a_foreseen_gate_fork_fits_its_head_on_the_target_it_is_given(base, tmp_path, monkeypatch):
    import opcost_gym.experiment.training as training

    targets = []

    def recording(*args, target, **kwargs):  # the realised error stands in: the lookahead fit is slow
        targets.append(target)
        return fit_foreseen_error(*args, target="realised", **kwargs)

    monkeypatch.setattr(training, "fit_foreseen_error", recording)
    config = TrainConfig(ENV, steps=32, fork_from=str(base), bonus_after=0.0, gate="foreseen", target_prediction=0.5,
                         foreseen_target="lookahead", **TINY)
    train(config, tmp_path / "fork", progress_bar=False)
    assert targets == ["lookahead", "lookahead"]  # before the fork, and on the trained model after it


def test_the_frontier_plays_each_gate_and_rate_on_each_run_and_picks_up_where_it_stopped(base, tmp_path):
    out = tmp_path / "frontier"
    result = gate_frontier([base], out, rates=(0.5,), gates=("coin", "hindsight-kl", "learned-ranked"), episodes=2)
    assert [(row["gate"], row["setting"]) for row in result["rows"]] == [
        ("as trained", base.parent.name), ("coin", "rate0.5"), ("hindsight-kl", "rate0.5"), ("learned-ranked", "rate0.5")]
    cell = RunFolder(out / "coin" / "rate0.5" / base.name)
    report = cell.read_eval()
    assert report["episodes"] == 2 and report["gate"] == "coin" and report["rate"] == 0.5
    assert report["energy_per_success"] == energy_per_success(report)
    traces = read_traces(cell.path)
    assert len(traces) == sum(e["steps"] for e in report["per_episode"])
    assert sum(1 - row["observed"] for row in traces) == sum(e["predicted"] for e in report["per_episode"])
    assert {"episode", "step", "obstacle_distance", "next_obstacle_distance", "x", "next_x"} <= set(traces[0])
    assert (out / "frontier.png").is_file() and "| coin | rate0.5 | 1 |" in (out / "frontier.md").read_text()
    assert result["rows"][1]["prediction_rate_by_steps"] == report["prediction_rate_by_steps"]
    assert json.loads((out / "frontier.json").read_text())["rows"] == json.loads(json.dumps(result["rows"]))
    mtime = cell.eval_file.stat().st_mtime_ns
    gate_frontier([base], out, rates=(0.5,), gates=("coin", "hindsight-kl", "learned-ranked"), episodes=2)
    assert cell.eval_file.stat().st_mtime_ns == mtime


def test_the_frontier_records_how_a_foreseen_gate_was_fitted_and_refuses_other_fits_of_its_cells(base, tmp_path):
    out = tmp_path / "frontier"
    gate_frontier([base], out, rates=(0.5,), gates=("coin", "foreseen"), episodes=2, fit_episodes=3, fit_rounds=1)
    cell = RunFolder(out / "foreseen" / "rate0.5" / base.name)
    assert cell.read_eval()["fit"] == {"episodes": 3, "rounds": 1} and cell.gate_file.is_file()
    assert "fit" not in RunFolder(out / "coin" / "rate0.5" / base.name).read_eval()
    gate_frontier([base], out, rates=(0.5,), gates=("coin", "foreseen"), episodes=2, fit_episodes=3, fit_rounds=1)
    with pytest.raises(RunError, match=r"was fitted with \{'episodes': 3, 'rounds': 1\}, not \{'episodes': 100, "
                                       r"'rounds': 2\}: give another out folder$"):
        gate_frontier([base], out, rates=(0.5,), gates=("foreseen",), episodes=2)
    gate_frontier([base], out, rates=(0.5,), gates=("coin",), episodes=2)  # a coin was fitted with nothing
    cell.eval_file.unlink()  # a cell stopped after its head was saved: refitted as asked, not reused
    fitted_before = cell.gate_file.read_bytes()
    gate_frontier([base], out, rates=(0.5,), gates=("foreseen",), episodes=2, fit_episodes=4, fit_rounds=1)
    assert cell.read_eval()["fit"] == {"episodes": 4, "rounds": 1} and cell.gate_file.read_bytes() != fitted_before
    with pytest.raises(ValueError, match=r"^fit_rounds must be an integer >= 1, actual value: 0$"):
        gate_frontier([base], out, rates=(0.5,), gates=("foreseen",), fit_rounds=0)


def test_the_frontier_fits_a_foreseen_gate_on_the_target_its_name_gives(base, tmp_path, monkeypatch):
    targets = []
    monkeypatch.setattr(frontier_module, "fit_foreseen_error",
                        lambda *args, target, **kwargs: targets.append(target) or fit_foreseen_error(*args, target=target, **kwargs))
    gates = ("foreseen", "foreseen-expected", "foreseen-lookahead")
    gate_frontier([base], tmp_path, rates=(0.5,), gates=gates, episodes=1, fit_episodes=1, fit_rounds=1)
    assert targets == ["realised", "expected", "lookahead"]


def test_the_frontier_of_an_env_without_a_success_flag_tabulates_the_return(tmp_path):
    run = tmp_path / "pendulum"
    config = TrainConfig("Pendulum-v1", steps=64, n_envs=2, n_steps=32, batch_size=64, hidden_size=8,
                         env_kwargs={"action_layout": "box"})
    train(config, run)
    evaluate(run, episodes=1)
    result = gate_frontier([run], tmp_path / "frontier", rates=(0.5,), gates=("coin", "foreseen"), episodes=1,
                           fit_episodes=1, fit_rounds=2)
    played = RunFolder(tmp_path / "frontier" / "coin" / "rate0.5" / run.name).read_eval()
    assert "success" not in played and played["energy_per_success"] is None
    assert [row["metric"] for row in result["rows"]] == ["return_ext"] * 3
    assert result["rows"][1]["per_seed"] == [played["return_ext"]["mean"]]
    foreseen = RunFolder(tmp_path / "frontier" / "foreseen" / "rate0.5" / run.name)  # its head reads the action vector
    assert ForeseenErrorGate.load(foreseen.gate_file).head.continuous
    assert 0.3 < foreseen.read_eval()["prediction_rate_by_steps"] < 0.7
    assert "| return | energy per success | return per seed |" in (tmp_path / "frontier" / "frontier.md").read_text()


def test_the_frontier_of_a_coin_trained_run_plays_its_own_gate_not_the_coin(tmp_path):
    run = tmp_path / "coin_trained"
    base = tmp_path / "base"
    train(TrainConfig(ENV, steps=64, **TINY), base, progress_bar=False)
    evaluate(base, episodes=2)
    train(TrainConfig(ENV, steps=64, random_gate=1.0, fork_from=str(base), bonus_after=0.0, **TINY), run, progress_bar=False)
    assert evaluate(run, episodes=2)["prediction_rate"]["mean"] == 1.0
    gate_frontier([run], tmp_path / "frontier", rates=(0.5,), gates=("periodic",), episodes=3)
    played = RunFolder(tmp_path / "frontier" / "periodic" / "rate0.5" / run.name).read_eval()
    assert 0.3 < played["prediction_rate_by_steps"] < 0.6


def test_the_frontier_plays_each_gate_at_each_runs_own_rate_and_refuses_a_run_that_never_predicted(base, tmp_path):
    run = tmp_path / "coin_half"
    train(TrainConfig(ENV, steps=64, random_gate=0.5, fork_from=str(base), bonus_after=0.0, **TINY), run, progress_bar=False)
    report = evaluate(run, episodes=4)
    assert own_rate(RunFolder(run)) == report["prediction_rate_by_steps"] and 0 < own_rate(RunFolder(run)) < 1
    result = gate_frontier([run], tmp_path / "frontier", rates=(0.25,), gates=("coin",), episodes=2, at_own_rate=True)
    assert [row["setting"] for row in result["rows"]] == [tmp_path.name, "rate0.25", "own-rate"]
    assert RunFolder(tmp_path / "frontier" / "coin" / "own-rate" / run.name).read_eval()["rate"] == own_rate(RunFolder(run))
    with pytest.raises(ValueError, match=r"lam0_seed0 predicted on 0 of its steps: its own rate must be in \(0, 1\)"):
        gate_frontier([base], tmp_path / "held", rates=(), at_own_rate=True)
    with pytest.raises(ValueError, match=r"^rates must be prediction rates in \(0, 1\), actual value: \[\]$"):
        gate_frontier([run], tmp_path / "none", rates=())


def test_energy_per_success_is_none_without_a_success():
    assert energy_per_success({"per_episode": [{"success": 0.0, "energy": 5.0}]}) is None
    assert energy_per_success({"per_episode": [{"success": 1.0, "energy": 5.0}, {"success": 0.0, "energy": 7.0}]}) == 12.0


@pytest.mark.parametrize("args, message", [
    (["--rate", "1.5"], "rates must be prediction rates in (0, 1)"),
    (["--gate", "oracle"], "gates must be among"),
    (["--learned", "nameonly"], "--learned must be NAME=DIR[,DIR...]"),
    (["--own-rate"], "predicted on 0 of its steps: its own rate must be in (0, 1), give rates"),
])
def test_frontier_bad_input_exits_2_with_a_message(args, message, base, tmp_path):
    result = CliRunner().invoke(app, ["frontier", str(base), "--out", str(tmp_path / "f"), *args])
    assert result.exit_code == 2 and result.output.startswith("error: ") and message in result.output


def test_frontier_of_an_unevaluated_run_exits_2(tmp_path):
    result = CliRunner().invoke(app, ["frontier", str(tmp_path / "nothing"), "--out", str(tmp_path / "f")])
    assert result.exit_code == 2 and "has no eval.json" in result.output
