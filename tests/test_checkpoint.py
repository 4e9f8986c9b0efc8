"""What a checkpoint holds and how ``restore`` puts it back, on hand-made envs and a stand-in model."""

import json
import pickle
from collections import deque
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from opcost_gym import OpCostWrapper
from opcost_gym.experiment.checkpoint import Checkpoint, restore
from opcost_gym.experiment.run_folder import RunFolder
from opcost_gym.sb3 import BonusSchedule, OpCostMetrics, StopWhenSolved
from tests.envs import TickEnv


class ForgetfulTickEnv(TickEnv):
    """Loses its episode when pickled, as ViZDoom's game does: it must be reset before stepping again."""

    def __setstate__(self, state):
        self.__dict__.update(state, tick=None)

    def step(self, action):
        assert self.tick is not None, "reset before step"
        return super().step(action)


def tick_envs(env_class=TickEnv):
    return make_vec_env(lambda: OpCostWrapper(env_class()), n_envs=2, seed=0)


def fake_model(steps: int, hidden: str = "hidden in the saved episodes"):
    return SimpleNamespace(num_timesteps=steps, save=lambda path: Path(path).write_bytes(b"model"),
                           _last_lstm_states=hidden, ep_info_buffer=deque([{"r": 1.0}], maxlen=100),
                           ep_success_buffer=deque([True], maxlen=100), _stats_window_size=100)


def checkpoint_at(tmp_path, monkeypatch, envs, steps=40, state=None) -> Checkpoint:
    clock = iter(range(100, 200, 3))  # each reading 3 s after the last
    monkeypatch.setattr("opcost_gym.experiment.checkpoint.time.perf_counter", lambda: next(clock))
    schedule = BonusSchedule(lam=0.5, window=3)
    schedule.switched_at = 24
    schedule.outcomes.extend([1.0, 0.0])
    checkpoint = Checkpoint(RunFolder(tmp_path), every=10, state={"stage": 1, "train_seconds": 5.0, **(state or {})},
                            schedule=schedule)
    checkpoint.model = fake_model(steps)
    checkpoint.envs = envs
    checkpoint.stop = StopWhenSolved(0.5, window=4)
    checkpoint.stop.outcomes.extend([0.0, 1.0, 1.0])
    return checkpoint


def test_state_json_holds_the_clock_schedule_and_stage(tmp_path, monkeypatch):
    checkpoint = checkpoint_at(tmp_path, monkeypatch, tick_envs())
    checkpoint.save()
    state = json.loads((tmp_path / "checkpoints/state.json").read_text())
    assert state == {"stage": 1, "num_timesteps": 40, "train_seconds": 5.0 + 3.0,
                     "schedule": {"switched_at": 24, "outcomes": [1.0, 0.0]}, "stage_outcomes": [0.0, 1.0, 1.0]}
    assert (tmp_path / "checkpoints/model.zip").read_bytes() == b"model" and checkpoint.last == 40
    checkpoint.stop = None
    checkpoint.save(with_envs=False)
    assert json.loads((tmp_path / "checkpoints/state.json").read_text())["stage_outcomes"] == []


def test_a_checkpoint_is_due_every_steps_after_the_last(tmp_path, monkeypatch):
    checkpoint = checkpoint_at(tmp_path, monkeypatch, tick_envs())
    checkpoint.model.num_timesteps = checkpoint.num_timesteps = 32
    checkpoint._on_training_start()
    checkpoint.num_timesteps = 41
    checkpoint._on_rollout_start()
    assert not (tmp_path / "checkpoints").exists()
    checkpoint.num_timesteps = 42
    checkpoint._on_rollout_start()
    assert (tmp_path / "checkpoints/state.json").is_file()


def step_all(envs, n: int):
    for _ in range(n):
        envs.step(np.array([[1, 0], [1, 2]]))


def test_restore_puts_back_episodes_in_progress_and_the_generators(tmp_path, monkeypatch):
    envs = tick_envs()
    envs.reset()
    step_all(envs, 3)
    checkpoint = checkpoint_at(tmp_path, monkeypatch, envs)
    th.manual_seed(1)
    np.random.seed(1)
    checkpoint.save()
    expected = th.rand(3), np.random.rand(3)

    fresh, loaded = tick_envs(), fake_model(0, hidden="reset by loading")
    fresh.reset()
    assert restore(RunFolder(tmp_path), fresh, loaded)
    assert loaded._last_lstm_states == "hidden in the saved episodes"
    th.testing.assert_close(th.rand(3), expected[0])
    np.testing.assert_array_equal(np.random.rand(3), expected[1])
    assert [monitor.env.unwrapped.tick for monitor in fresh.envs] == [3, 3]
    assert [monitor.rewards for monitor in fresh.envs] == [[1.0, 2.0, 3.0]] * 2
    assert [monitor.needs_reset for monitor in fresh.envs] == [False, False]
    _, _, _, infos = fresh.step(np.array([[0, 0], [0, 0]]))
    assert [info["tick"] for info in infos] == [4, 4]


def test_restore_puts_back_the_logged_windows(tmp_path, monkeypatch):
    checkpoint = checkpoint_at(tmp_path, monkeypatch, tick_envs())
    checkpoint.metrics.episode_returns.extend([-0.5, 0.25])
    checkpoint.metrics.episode_prediction_rates.extend([0.5, 0.75])
    checkpoint.metrics.episode_energies.extend([10.0, 12.0])
    checkpoint.save(with_envs=False)
    loaded, metrics = fake_model(0), OpCostMetrics()
    loaded.ep_info_buffer, loaded.ep_success_buffer = None, None  # as SB3's load leaves them
    restore(RunFolder(tmp_path), tick_envs(), loaded, metrics)
    assert list(loaded.ep_info_buffer) == [{"r": 1.0}] and list(loaded.ep_success_buffer) == [True]
    assert list(metrics.episode_returns) == [-0.5, 0.25] and list(metrics.episode_prediction_rates) == [0.5, 0.75]
    assert list(metrics.episode_energies) == [10.0, 12.0]


def test_restore_without_env_states_keeps_the_envs(tmp_path, monkeypatch):
    checkpoint = checkpoint_at(tmp_path, monkeypatch, tick_envs())
    checkpoint.save(with_envs=False)
    fresh, loaded = tick_envs(), fake_model(0, hidden="reset by loading")
    fresh.reset()
    assert restore(RunFolder(tmp_path), fresh, loaded) is False
    assert [monitor.env.unwrapped.tick for monitor in fresh.envs] == [0, 0]
    assert loaded._last_lstm_states == "reset by loading"  # new episodes start from a reset state


@pytest.mark.parametrize("n_envs", [1, 3])
def test_restore_refuses_env_states_of_another_count(tmp_path, monkeypatch, n_envs):
    envs = tick_envs()
    envs.reset()
    step_all(envs, 2)
    checkpoint_at(tmp_path, monkeypatch, envs).save()
    other = make_vec_env(lambda: OpCostWrapper(TickEnv()), n_envs=n_envs, seed=0)
    other.reset()
    assert restore(RunFolder(tmp_path), other, fake_model(0)) is False


def test_envs_that_lose_their_state_when_pickled_start_new_episodes(tmp_path, monkeypatch):
    envs = tick_envs(ForgetfulTickEnv)
    envs.reset()
    step_all(envs, 2)
    checkpoint_at(tmp_path, monkeypatch, envs).save()
    with open(tmp_path / "checkpoints/resume.pkl", "rb") as file:
        assert pickle.load(file)["envs"] is not None  # they pickle, but the copies cannot go on
    fresh, loaded = tick_envs(ForgetfulTickEnv), fake_model(0, hidden="reset by loading")
    fresh.reset()
    assert restore(RunFolder(tmp_path), fresh, loaded) is False and loaded._last_lstm_states == "reset by loading"
    assert [monitor.env.unwrapped.tick for monitor in fresh.envs] == [0, 0]


def test_the_clock_of_a_new_run_starts_at_zero(tmp_path, monkeypatch):
    clock = iter([50.0, 52.5])
    monkeypatch.setattr("opcost_gym.experiment.checkpoint.time.perf_counter", lambda: next(clock))
    checkpoint = Checkpoint(RunFolder(tmp_path), every=10, state={}, schedule=BonusSchedule(lam=0.5))
    assert checkpoint.train_seconds() == 2.5


def test_a_checkpoint_write_that_fails_leaves_the_last_checkpoint_whole(tmp_path, monkeypatch):
    import errno

    from opcost_gym.experiment import TrainConfig, train
    from opcost_gym.sb3 import OpCostPPO

    run = RunFolder(tmp_path / "run")
    config = TrainConfig("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", steps=128, checkpoint_every=32, n_envs=2,
                         n_steps=16, batch_size=32, hidden_size=16)
    write_bytes, resume_writes = Path.write_bytes, []

    def disk_full_on_the_second_checkpoint(path, data):
        if path.name == "resume.tmp.pkl":
            resume_writes.append(path)
            if len(resume_writes) == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
        return write_bytes(path, data)

    with monkeypatch.context() as patch:
        patch.setattr(Path, "write_bytes", disk_full_on_the_second_checkpoint)
        with pytest.raises(OSError, match="No space left on device"):
            train(config, run.path, progress_bar=False)
    assert sorted(p.name for p in run.checkpoint_dir.iterdir()) == ["model.zip", "resume.pkl", "state.json"]
    assert json.loads(run.state_file.read_text())["num_timesteps"] == 32
    assert OpCostPPO.load(run.checkpoint_model_file).num_timesteps == 32
    assert train(None, run.path, resume=True, progress_bar=False).num_timesteps == 128
