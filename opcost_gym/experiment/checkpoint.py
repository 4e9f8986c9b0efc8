"""Checkpoints of a training run, from which a killed run resumes as if it had never stopped.

A checkpoint is taken between two rollouts and holds, in the run's ``checkpoints/``:

* ``model.zip``: the parameters, the optimizer's state and the last observation;
* ``state.json``: the step count, the training clock, the bonus schedule (when it switched on, its
  window of outcomes and, tuned by dual ascent, its ``lam``) and the curriculum (stage, when each
  passed, the stage's window);
* ``resume.pkl``: the random generators (torch, numpy, ``random``), each env's state, episodes in
  progress included, the agent's recurrent state in those episodes (which loading a model
  resets) and the windows of episodes the logged metrics average.

Resumed on the same machine, the run then makes the same updates as an uninterrupted one. An env
whose state does not survive pickling (ViZDoom's game) starts new episodes instead, as does a run
resumed at the end of a curriculum stage, where the envs are made anew in any case.
"""

from __future__ import annotations

import pickle
import random
import time
from collections import deque
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from opcost_gym.experiment.run_folder import RunFolder
from opcost_gym.sb3.callbacks import BonusSchedule, OpCostMetrics, StopWhenSolved

__all__ = ["Checkpoint", "restore"]


class Checkpoint(BaseCallback):
    """Saves a checkpoint into the ``run``'s ``checkpoints/`` at the first rollout start ``every`` env
    steps after the last one. ``state`` is the run's resumable state (``stage``, ``stages_passed_at`` and what an
    earlier checkpoint held); ``envs`` and ``stop`` are set by the training loop for each stage;
    ``metrics``, the run's logged windows, are saved with it. After ``request_stop`` (a signal's
    handler calls it) it saves at the next rollout start and ends ``learn`` there."""

    def __init__(self, run: RunFolder, every: int, state: dict[str, Any], schedule: BonusSchedule,
                 metrics: OpCostMetrics | None = None):
        super().__init__()
        self.metrics = metrics or OpCostMetrics()
        self.run = run
        self.every = every
        self.state = state
        self.schedule = schedule
        self.envs: VecEnv | None = None
        self.stop: StopWhenSolved | None = None
        self.last = 0
        self.stop_requested = False
        self.stopped_at: int | None = None
        self._started = time.perf_counter()
        self._previous_seconds = state.get("train_seconds", 0.0)

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps

    def request_stop(self) -> None:
        self.stop_requested = True

    def _on_rollout_start(self) -> None:
        if self.stop_requested:
            self.save()
            self.stopped_at = self.last
        elif self.num_timesteps - self.last >= self.every:
            self.save()

    def _on_step(self) -> bool:
        return self.stopped_at is None

    def save(self, with_envs: bool = True) -> None:
        """Writes the checkpoint (``RunFolder.write_checkpoint``: a failed write leaves the last one
        whole); ``with_envs=False`` leaves the envs out (they are made anew)."""
        envs = _env_states(self.envs) if with_envs and self.envs is not None else None
        rng = {"torch": th.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate()}
        state = {**self.state, "num_timesteps": self.model.num_timesteps, "train_seconds": self.train_seconds(),
                 "schedule": self.schedule.state(),
                 "stage_outcomes": list(self.stop.outcomes) if self.stop is not None else []}
        windows = {"episodes": list(self.model.ep_info_buffer), "successes": list(self.model.ep_success_buffer),
                   "metrics": self.metrics.state()}
        resume = pickle.dumps({"rng": rng, "envs": envs, "hidden": self.model._last_lstm_states, "windows": windows})
        self.run.write_checkpoint(self.model.save, resume, state)
        self.state.update(state)
        self.last = self.model.num_timesteps

    def train_seconds(self) -> float:
        """Seconds trained so far, over every run of this folder (resumes included)."""
        return time.perf_counter() - self._started + self._previous_seconds


def _env_states(envs: VecEnv) -> list[dict[str, Any]] | None:
    """Each ``Monitor``'s inner env, pickled, and its episode in progress; ``None`` if one does not
    pickle or the envs live in worker processes."""
    if not isinstance(envs, DummyVecEnv):
        return None
    try:
        return [{"env": pickle.dumps(monitor.env), "rewards": list(monitor.rewards), "needs_reset": monitor.needs_reset}
                for monitor in envs.envs]
    except (pickle.PicklingError, TypeError, AttributeError):
        return None


def _unpickle_env(blob: bytes):
    """The env saved in ``blob``, or ``None`` if the copy cannot go on stepping (its state was lost)."""
    probe = None
    try:
        probe = pickle.loads(blob)
        probe.step(probe.action_space.sample())
    except Exception:  # an env that must be reset after unpickling, whatever it raises
        return None
    finally:
        if probe is not None:
            probe.close()
    return pickle.loads(blob)


def restore(run: RunFolder, envs: VecEnv, model, metrics: OpCostMetrics | None = None) -> bool:
    """Puts the checkpoint's random generators back and, where it holds them, its env states into
    ``envs`` (``Monitor``-wrapped, as ``make_vec_env`` builds them) and the recurrent state of their
    episodes into ``model``, and the logged windows (SB3's episode buffers, those of ``metrics``).
    Returns whether the envs were restored: if so the model's last observation is theirs and must be
    kept. Call it after the model is loaded, which reseeds the generators and resets the recurrent
    state."""
    with open(run.resume_file, "rb") as file:
        saved = pickle.load(file)
    restored = False
    if saved["envs"] is not None and isinstance(envs, DummyVecEnv) and len(saved["envs"]) == len(envs.envs):
        inner = [_unpickle_env(env_state["env"]) for env_state in saved["envs"]]
        if all(env is not None for env in inner):
            for monitor, env, env_state in zip(envs.envs, inner, saved["envs"]):
                monitor.env = env
                monitor.rewards = env_state["rewards"]
                monitor.needs_reset = env_state["needs_reset"]
            model._last_lstm_states = saved["hidden"]
            restored = True
    if "windows" in saved:  # the logged windows, so that a resumed run's curves go on where they were
        windows = saved["windows"]
        model.ep_info_buffer = deque(windows["episodes"], maxlen=model._stats_window_size)
        model.ep_success_buffer = deque(windows["successes"], maxlen=model._stats_window_size)
        if metrics is not None:
            if not restored:  # new episodes: none is in progress
                windows["metrics"]["running_returns"] = None
            metrics.load_state(windows["metrics"])
    th.set_rng_state(saved["rng"]["torch"])
    np.random.set_state(saved["rng"]["numpy"])
    random.setstate(saved["rng"]["random"])
    return restored
