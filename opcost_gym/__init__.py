"""opcost_gym: the cost of perception as part of reinforcement learning.

Public API: ``Pathway`` (with ``UniformTicks`` and ``CategoricalTicks`` for random time costs, and
the views of ``opcost_gym.views`` for what an observing pathway sees), ``OpCostWrapper``,
``RandomGate`` (the observational-dropout baseline), ``make`` and the registered ``OpCost-*`` ids. The Stable-Baselines3 agent lives in
``opcost_gym.sb3`` and is imported on first use, so importing this package does not import torch.
The experiment harness (run folders, training, evaluation, plots, sweeps) is ``opcost_gym.experiment``,
which the ``opcost`` command line drives.
"""

from __future__ import annotations

import importlib

from opcost_gym.envs import make, register_envs
from opcost_gym.pathways import CategoricalTicks, Pathway, UniformTicks
from opcost_gym.wrappers import OpCostWrapper, RandomGate

__all__ = ["Pathway", "UniformTicks", "CategoricalTicks", "OpCostWrapper", "RandomGate", "make", "sb3"]
__version__ = "0.1.0"

register_envs()


def __getattr__(name: str):
    if name == "sb3":
        return importlib.import_module("opcost_gym.sb3")
    raise AttributeError(f"module 'opcost_gym' has no attribute {name!r}")
