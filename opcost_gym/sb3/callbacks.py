"""Callbacks for training on an OpCost env.

* ``OpCostMetrics``: logs prediction rate, ``lam``, energy per episode and encoder calls per step.
* ``BonusSchedule``: keeps ``lam = 0`` until the agent solves the task, then switches it on.
* ``ConstrainedLam``: the same wait, then ``lam`` tuned by dual ascent to a target prediction rate
  or a floor on success or return.
* ``StopWhenSolved``: ends ``learn()`` once the agent solves the task (a curriculum stage's end).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from opcost_gym.wrappers import EPISODE_KEY, OBSERVED_KEY, OP_KEY, REWARD_EXT_KEY

__all__ = ["OpCostMetrics", "BonusSchedule", "ConstrainedLam", "StopWhenSolved", "BONUS_METRICS", "CONSTRAINTS"]

BONUS_METRICS = ("success", "return")


class OpCostMetrics(BaseCallback):
    """Logs under ``opcost/``, once per rollout:

    * ``prediction_rate``: fraction of this rollout's steps that did not observe;
    * ``pathway_share/<name>``: fraction of this rollout's steps that ran each pathway (with more
      than two pathways, where the prediction rate alone does not say which observing one ran);
    * ``episode_prediction_rate``, ``energy_per_episode`` and ``episode_return_ext`` (the return
      without the operation reward): means over the last ``window`` episodes;
    * ``lam``: the env's current ``lam``;
    * ``encoder_calls_per_step``: encoder rows over rows seen by the policy in this rollout (for an
      ``OpCostPolicy``; the stock LSTM policy encodes every row).

    Success rate is SB3's own ``rollout/success_rate``, read from the wrapper's ``is_success``.
    """

    def __init__(self, window: int = 100, verbose: int = 0):
        super().__init__(verbose)
        self.episode_prediction_rates: deque[float] = deque(maxlen=window)
        self.episode_energies: deque[float] = deque(maxlen=window)
        self.episode_returns: deque[float] = deque(maxlen=window)
        self._running_returns: np.ndarray | None = None
        self._observed = 0
        self._steps = 0
        self._pathway_names: list[str] = []
        self._pathway_steps: np.ndarray = np.zeros(0)

    def state(self) -> dict:
        """The rolling windows and the returns of episodes in progress, for a checkpoint."""
        return {"prediction_rates": list(self.episode_prediction_rates), "energies": list(self.episode_energies),
                "returns": list(self.episode_returns), "running_returns": self._running_returns}

    def load_state(self, state: dict) -> None:
        """Puts back what ``state`` returned, so a resumed run logs the windows it had."""
        self.episode_prediction_rates.extend(state["prediction_rates"])
        self.episode_energies.extend(state["energies"])
        self.episode_returns.extend(state["returns"])
        self._running_returns = state["running_returns"]

    def _on_rollout_start(self) -> None:
        self._observed = self._steps = 0
        if not self._pathway_names:
            pathways = self.training_env.env_method("get_wrapper_attr", "pathways", indices=[0])[0]
            self._pathway_names = [p.name for p in pathways] if len(pathways) > 2 else []
        self._pathway_steps = np.zeros(len(self._pathway_names))
        if hasattr(self.model.policy, "reset_counters"):
            self.model.policy.reset_counters()

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        if self._running_returns is None:
            self._running_returns = np.zeros(len(infos))
        for index, info in enumerate(infos):
            self._observed += int(info[OBSERVED_KEY])
            self._steps += 1
            if self._pathway_names:
                self._pathway_steps[info[OP_KEY]] += 1
            self._running_returns[index] += info[REWARD_EXT_KEY]
            episode = info.get(EPISODE_KEY)
            if episode is not None:
                self.episode_prediction_rates.append(episode["prediction_rate"])
                self.episode_energies.append(episode["energy"])
                self.episode_returns.append(self._running_returns[index])
                self._running_returns[index] = 0.0
        return True

    def _on_rollout_end(self) -> None:
        if self._steps:
            self.logger.record("opcost/prediction_rate", 1.0 - self._observed / self._steps)
            for name, steps in zip(self._pathway_names, self._pathway_steps):
                self.logger.record(f"opcost/pathway_share/{name}", steps / self._steps)
        if self.episode_prediction_rates:
            self.logger.record("opcost/episode_prediction_rate", float(np.mean(self.episode_prediction_rates)))
            self.logger.record("opcost/energy_per_episode", float(np.mean(self.episode_energies)))
            self.logger.record("opcost/episode_return_ext", float(np.mean(self.episode_returns)))
        self.logger.record("opcost/lam", wrapper_lam(self.training_env))
        policy = self.model.policy
        if getattr(policy, "rows_seen", 0):
            self.logger.record("opcost/encoder_calls_per_step", policy.encoder_calls / policy.rows_seen)


def wrapper_lam(env) -> float:
    """The ``lam`` that the first env's ``OpCostWrapper`` applies. Raises ``ValueError`` where an outer
    wrapper holds another ``lam``, as SB3's ``VecEnv.set_attr("lam", x)`` leaves one on the
    ``Monitor`` without changing the rewards."""
    applied = env.env_method("get_wrapper_attr", "_lam", indices=[0])[0]
    reported = env.get_attr("lam", indices=[0])[0]
    if reported != applied:
        raise ValueError(f"the envs report lam={reported!r} but apply lam={applied!r}: VecEnv.set_attr sets an "
                         f"outer wrapper's attribute; set lam with env_method('set_lam', value)")
    return float(applied)


def _record_outcomes(outcomes: deque[float], rollout_locals: dict, metric: str) -> None:
    """Appends the success (``info["is_success"]``) or return (the ``Monitor``'s ``info["episode"]``)
    of each episode that ended this step."""
    for info, done in zip(rollout_locals["infos"], rollout_locals["dones"]):
        if not done:
            continue
        if metric == "success" and "is_success" in info:
            outcomes.append(float(info["is_success"]))
        elif metric == "return" and "episode" in info:
            outcomes.append(float(info["episode"]["r"]))


def _solved(outcomes: deque[float], threshold: float) -> bool:
    """Whether a full window of outcomes averages at least ``threshold``."""
    return len(outcomes) == outcomes.maxlen and float(np.mean(outcomes)) >= threshold


class BonusSchedule(BaseCallback):
    """Keeps ``lam = 0`` until the agent can solve the task, then switches it on, as in the paper.

    The bonus starts once the mean of the last ``window`` episodes reaches ``after_success``: their
    success rate (``metric="success"``, from ``info["is_success"]``) or their return
    (``metric="return"``, from the ``Monitor``'s ``info["episode"]``). ``after_success=None`` starts it
    at once. It then rises linearly to ``lam`` over ``ramp_steps`` env steps. ``lam`` is set on every
    env through ``env_method("set_lam", ...)``; ``opcost/bonus_active`` is logged and ``switched_at``
    holds the step it came on. A held gate (``OpCostPPO(hold_gate=True)``) is released at the end
    of the rollout in which a trade-off came on (``lam > 0``); at ``lam = 0`` it stays held, as the
    gate has nothing to learn.
    """

    def __init__(
        self,
        lam: float,
        after_success: float | None = 0.8,
        window: int = 100,
        ramp_steps: int = 0,
        metric: str = "success",
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if not np.isfinite(lam) or lam < 0:
            raise ValueError(f"lam must be a finite float >= 0, actual value: {lam!r}")
        if after_success is not None and not np.isfinite(after_success):
            raise ValueError(f"after_success must be a finite float or None, actual value: {after_success!r}")
        if window < 1 or ramp_steps < 0:
            raise ValueError(f"window must be >= 1 and ramp_steps >= 0, actual values: {window}, {ramp_steps}")
        if metric not in BONUS_METRICS:
            raise ValueError(f"metric must be one of {BONUS_METRICS}, actual value: {metric!r}")
        self.lam = float(lam)
        self.after_success = after_success
        self.ramp_steps = int(ramp_steps)
        self.metric = metric
        self.outcomes: deque[float] = deque(maxlen=window)
        self.switched_at: int | None = None
        self._applied: float | None = None

    def _on_training_start(self) -> None:
        if self.after_success is None and self.switched_at is None:
            self.switched_at = self.num_timesteps
        self._apply()
        self._release_gate()

    def _release_gate(self) -> None:
        """Lets a held gate (``OpCostPPO(hold_gate=True)``) choose, once a trade-off is on; called
        between rollouts, so that no rollout mixes a held gate with a free one."""
        if self.switched_at is not None and self.trades_off() and getattr(self.model, "gate_held", False):
            self.model.gate_held = False

    def trades_off(self) -> bool:
        """Whether the gate has a trade-off to learn once the schedule is on."""
        return self.lam > 0

    def current_lam(self) -> float:
        """The ``lam`` the schedule wants now."""
        if self.switched_at is None:
            return 0.0
        if self.ramp_steps == 0:
            return self.lam
        return self.lam * min(1.0, (self.num_timesteps - self.switched_at) / self.ramp_steps)

    def _apply(self) -> None:
        value = self.current_lam()
        if value != self._applied:
            self.training_env.env_method("set_lam", value)
            self._applied = value

    def _on_step(self) -> bool:
        _record_outcomes(self.outcomes, self.locals, self.metric)
        if self.switched_at is None and _solved(self.outcomes, self.after_success):
            self.switched_at = self.num_timesteps
            if self.verbose:
                print(f"BonusSchedule: lam switched on at step {self.num_timesteps}")
        self._apply()
        return True

    def _on_rollout_end(self) -> None:
        self.logger.record("opcost/bonus_active", float(self.switched_at is not None))
        self._release_gate()

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps of the schedule."""
        return {"switched_at": self.switched_at, "outcomes": list(self.outcomes)}

    def load_state(self, state: dict[str, Any]) -> None:
        self.switched_at = state.get("switched_at")
        self.outcomes.extend(state.get("outcomes", []))


CONSTRAINTS = ("target_prediction", "min_success", "min_return")
PENALTY_UNDER_A_BUDGET = ("cost_form 'penalty' runs away under target_prediction (every step pays, so a gate that "
                          "observes ends episodes sooner and lam climbs while the rate stays below the target); "
                          "use 'charge'")


class ConstrainedLam(BonusSchedule):
    """Waits, as ``BonusSchedule`` does, until the agent solves the task, then tunes ``lam`` by dual
    ascent (as PPO-Lagrangian tunes its multiplier) to hold one constraint, given as exactly one of:

    * ``target_prediction=p`` (an energy budget): ``lam += lam_lr * (p - rate)``, until the mean
      prediction rate of the last ``window`` episodes settles at ``p``; where the agent predicts
      more than ``p`` at ``lam = 0`` already, ``lam`` stays at 0 (the budget holds: ``lam`` never
      turns into a reward for observing, which would pay for longer episodes), unless
      ``two_sided``: then ``lam`` may fall below 0, so that observing earns ``|lam|`` and a gate that
      overshoots is pulled back to ``p`` (``OpCostPPO``'s actor never sees that reward);
    * ``min_success=s``: ``lam += lam_lr * (success - s)``, so ``lam`` grows while the success rate of
      the last ``window`` episodes holds at ``s`` or above, and shrinks when it falls below;
    * ``min_return=r``, the same on the episode return, scaled by ``max(|r|, 1)``, for envs without
      a success flag.

    ``lam`` starts at ``lam`` when the schedule switches on, moves once per rollout (once a full window
    of episodes has ended since the switch) and, but for ``two_sided``, never goes below 0.
    ``ramp_steps`` raises a budget's target linearly from 0 to ``target_prediction`` over that many
    env steps after the switch, so that the actor learns on predicted latents while the gate's rate
    grows. ``lam_kp`` adds a proportional
    term (a PI controller, as in PID Lagrangian methods): ``lam = max(0, integral + lam_kp * error)``,
    where ``integral`` is the dual ascent above, which damps the overshoot of a gate that responds
    late; by default ``lam_kp = 0.5``. It needs a cost form where a larger ``lam`` makes observing
    dearer (``charge``, or ``penalty`` under a floor): under the paper's ``bonus``, a living bonus, a
    gate that predicts pays for longer episodes and the rate runs away, so training refuses it; under
    ``penalty`` every step pays, a gate that observes ends episodes sooner, and a budget's ``lam``
    climbs while the rate stays below the target, so a budget refuses it too. Logged: ``opcost/constraint`` (the measured rate, success or return) and
    ``opcost/constraint_target``.
    """

    def __init__(
        self,
        *,
        target_prediction: float | None = None,
        min_success: float | None = None,
        min_return: float | None = None,
        lam_lr: float = 0.05,
        lam_kp: float = 0.5,
        lam: float = 0.0,
        after_success: float | None = 0.8,
        window: int = 100,
        ramp_steps: int = 0,
        two_sided: bool = False,
        metric: str = "success",
        verbose: int = 0,
    ):
        super().__init__(lam, after_success=after_success, window=window, ramp_steps=ramp_steps, metric=metric,
                         verbose=verbose)
        given = {name: value for name, value in zip(CONSTRAINTS, (target_prediction, min_success, min_return))
                 if value is not None}
        if len(given) != 1:
            raise ValueError(f"give exactly one of {CONSTRAINTS}, actual: {sorted(given) or 'none'}")
        (self.constraint, self.target), = given.items()
        if self.constraint == "min_return" and not np.isfinite(self.target):
            raise ValueError(f"min_return must be a finite float, actual value: {self.target!r}")
        if self.constraint != "min_return" and not 0 < self.target < 1:
            raise ValueError(f"{self.constraint} must be a rate in (0, 1), actual value: {self.target!r}")
        if self.ramp_steps and self.constraint != "target_prediction":
            raise ValueError(f"ramp_steps raises a target_prediction; it does not apply to {self.constraint}")
        if two_sided and self.constraint != "target_prediction":
            raise ValueError(f"two_sided holds a target_prediction from both sides; it does not apply to {self.constraint}")
        if not np.isfinite(lam_lr) or lam_lr <= 0:
            raise ValueError(f"lam_lr must be a finite float > 0, actual value: {lam_lr!r}")
        if not np.isfinite(lam_kp) or lam_kp < 0:
            raise ValueError(f"lam_kp must be a finite float >= 0, actual value: {lam_kp!r}")
        self.lam_lr = float(lam_lr)
        self.lam_kp = float(lam_kp)
        self.two_sided = bool(two_sided)
        self.integral = self.lam
        self.measured: deque[float] = deque(maxlen=window)

    def trades_off(self) -> bool:
        return True

    def current_lam(self) -> float:
        return 0.0 if self.switched_at is None else self.lam

    def current_target(self) -> float:
        """The constraint's target now: ``target_prediction`` ramped in over ``ramp_steps``."""
        if self.ramp_steps == 0 or self.switched_at is None:
            return self.target
        return self.target * min(1.0, (self.num_timesteps - self.switched_at) / self.ramp_steps)

    def _on_training_start(self) -> None:
        forms = set(self.training_env.env_method("get_wrapper_attr", "cost_form"))
        if "bonus" in forms:
            raise ValueError("ConstrainedLam needs cost_form 'charge' or 'penalty': under the paper's 'bonus' (a "
                             "living bonus) a predicting gate is paid for longer episodes and the rate runs away")
        if "penalty" in forms and self.constraint == "target_prediction":
            raise ValueError(PENALTY_UNDER_A_BUDGET)
        super()._on_training_start()

    def _on_step(self) -> bool:
        super()._on_step()
        if self.switched_at is None:
            return True
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done:
                self.measured.append(self._measure(info))
        return True

    def _measure(self, info: dict[str, Any]) -> float:
        if self.constraint == "target_prediction":
            return float(info[EPISODE_KEY]["prediction_rate"])
        if self.constraint == "min_success":
            if "is_success" not in info:
                raise ValueError("min_success needs an env that reports info['is_success']; give min_return instead")
            return float(info["is_success"])
        return float(info["episode"]["r"])

    def _on_rollout_end(self) -> None:
        super()._on_rollout_end()
        if self.switched_at is None or len(self.measured) < self.measured.maxlen:
            return
        measured = float(np.mean(self.measured))
        target = self.current_target()
        if self.constraint == "target_prediction":
            error = target - measured
        else:
            error = (measured - self.target) / max(abs(self.target), 1.0)
        floor = -np.inf if self.two_sided else 0.0
        self.integral = max(floor, self.integral + self.lam_lr * error)
        self.lam = max(floor, self.integral + self.lam_kp * error)
        self._apply()
        self.logger.record("opcost/constraint", measured)
        self.logger.record("opcost/constraint_target", target)

    def state(self) -> dict[str, Any]:
        return {**super().state(), "lam": self.lam, "integral": self.integral, "measured": list(self.measured)}

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        self.lam = state.get("lam", self.lam)
        self.integral = state.get("integral", self.lam)
        self.measured.extend(state.get("measured", []))


class StopWhenSolved(BaseCallback):
    """Ends ``learn()`` once the mean of the last ``window`` episodes' ``metric`` (as in
    ``BonusSchedule``) reaches ``threshold``; ``solved`` says whether it did."""

    def __init__(self, threshold: float, window: int = 100, metric: str = "success", verbose: int = 0):
        super().__init__(verbose)
        if metric not in BONUS_METRICS:
            raise ValueError(f"metric must be one of {BONUS_METRICS}, actual value: {metric!r}")
        if window < 1:
            raise ValueError(f"window must be >= 1, actual value: {window}")
        if not np.isfinite(threshold):
            raise ValueError(f"threshold must be a finite float, actual value: {threshold!r}")
        self.threshold = float(threshold)
        self.metric = metric
        self.outcomes: deque[float] = deque(maxlen=window)
        self.solved = False

    def _on_step(self) -> bool:
        _record_outcomes(self.outcomes, self.locals, self.metric)
        self.solved = _solved(self.outcomes, self.threshold)
        if self.solved and self.verbose:
            print(f"StopWhenSolved: solved at step {self.num_timesteps}")
        return not self.solved
