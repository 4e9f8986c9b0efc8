"""The Stable-Baselines3 agent: ``OpCostPolicy``, two-stream ``OpCostPPO``, its callbacks, and
``GroupedSubprocVecEnv`` for many envs on few cores."""

from opcost_gym.sb3.callbacks import BonusSchedule, ConstrainedLam, OpCostMetrics, StopWhenSolved
from opcost_gym.sb3.policy import OpCostPolicy
from opcost_gym.sb3.ppo import OpCostPPO
from opcost_gym.sb3.vec_env import GroupedSubprocVecEnv

__all__ = ["OpCostPolicy", "OpCostPPO", "BonusSchedule", "ConstrainedLam", "OpCostMetrics", "StopWhenSolved",
           "GroupedSubprocVecEnv"]
