"""The Stable-Baselines3 agent: ``OpCostPolicy``, two-stream ``OpCostPPO`` and its callbacks; the
reference gates a learned gate is judged against are in ``opcost_gym.sb3.gates``, and what each
pathway computes in ``opcost_gym.sb3.costs``."""

from opcost_gym.sb3.callbacks import BonusSchedule, ConstrainedLam, OpCostMetrics, StopWhenSolved
from opcost_gym.sb3.policy import OpCostPolicy
from opcost_gym.sb3.ppo import OpCostPPO

__all__ = ["OpCostPolicy", "OpCostPPO", "BonusSchedule", "ConstrainedLam", "OpCostMetrics", "StopWhenSolved"]
