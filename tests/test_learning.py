"""Learning tests (slow): the agent learns to predict where prediction suffices."""

import minigrid  # noqa: F401  (registers the MiniGrid ids)
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import opcost_gym
from opcost_gym.experiment import episode_steps
from opcost_gym.sb3 import BonusSchedule, ConstrainedLam, OpCostMetrics, OpCostPolicy, OpCostPPO


def evaluate(model, env_id: str, episodes: int = 20) -> tuple[float, float]:
    env = opcost_gym.make(env_id)
    successes, rates = [], []
    for episode in range(episodes):
        *_, (_, _, info) = episode_steps(model, env, seed=500 + episode)
        successes.append(info["is_success"])
        rates.append(info["opcost_episode"]["prediction_rate"])
    return float(np.mean(successes)), float(np.mean(rates))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bonus_after_success_teaches_prediction_where_it_suffices(seed):
    # Empty-5x5 has one fixed layout: after the first observation the route needs no more looking.
    # The charge form: the paper's bonus pays for wandering until the time limit, and seed 0 learned
    # that on one machine (success 0.0) and not on another.
    env_id = "MiniGrid-Empty-5x5-v0"
    env = make_vec_env(lambda: opcost_gym.make(env_id, cost_form="charge"), n_envs=8, seed=seed)
    model = OpCostPPO(OpCostPolicy, env, n_steps=64, batch_size=256, learning_rate=5e-4, seed=seed,
                      policy_kwargs=dict(hidden_size=64))
    schedule = BonusSchedule(lam=0.05, after_success=0.9, window=50)
    model.learn(40_000, callback=schedule)
    assert schedule.switched_at is not None
    success, prediction_rate = evaluate(model, env_id)
    print(f"bonus on at step {schedule.switched_at}: success {success:.2f}, prediction rate {prediction_rate:.2f}")
    assert success >= 0.95
    assert prediction_rate >= 0.5


class PeakLam(BaseCallback):
    """The highest ``lam`` a schedule set, read at each rollout's end."""

    def __init__(self, schedule: ConstrainedLam):
        super().__init__()
        self.schedule = schedule
        self.lam = 0.0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.lam = max(self.lam, self.schedule.lam)


@pytest.mark.slow
def test_target_prediction_settles_lam_at_the_budget():
    # The gate starts at an even choice (prediction rate about 0.5); on Empty-5x5, one fixed layout,
    # the trained agents keep one look an episode and predict the rest, 0.8 of the steps (seeds 0
    # and 1 on the development machine; lam went past 0.14, then back to about 0). Dual ascent must
    # raise lam until the agent predicts the budget of 0.75. The budget is a floor: predicting more
    # is free here, so the rate may settle above it once lam is back at 0.
    env_id = "MiniGrid-Empty-5x5-v0"
    env = make_vec_env(lambda: opcost_gym.make(env_id, cost_form="charge"), n_envs=8, seed=0)
    model = OpCostPPO(OpCostPolicy, env, n_steps=64, batch_size=256, learning_rate=5e-4, seed=0,
                      policy_kwargs=dict(hidden_size=64))
    schedule = ConstrainedLam(target_prediction=0.75, lam_lr=0.2, after_success=0.9, window=50)
    peak = PeakLam(schedule)
    model.learn(60_000, callback=[schedule, OpCostMetrics(), peak])
    assert schedule.switched_at is not None and peak.lam >= 0.05  # lam did rise
    rolling = float(np.mean(schedule.measured))
    success, _ = evaluate(model, env_id)
    print(f"switched on at step {schedule.switched_at}: lam {schedule.lam:.3f} (peak {peak.lam:.3f}), rolling prediction rate "
          f"{rolling:.2f}, success {success:.2f}")
    assert rolling >= 0.75 - 0.03
    assert success >= 0.9


@pytest.mark.slow
def test_the_default_recipe_solves_dynamic_obstacles_on_a_seed_the_free_gate_fails(tmp_path):
    from opcost_gym.experiment import RunFolder, TrainConfig, train

    # seed 1: the free gate's coin flips never let it learn the task in 150k steps (RESULTS.md, "On seeds")
    config = TrainConfig("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", steps=150_000, seed=1, n_envs=16, bonus_after=0.9)
    train(config, tmp_path / "run", progress_bar=False)
    assert RunFolder(tmp_path / "run").read_summary()["bonus_switched_at"] is not None  # rolling success 0.9
