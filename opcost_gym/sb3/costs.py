"""What each pathway computes: the multiply-adds of the encoder an observing pathway runs, or of the
predictor a predicting one runs, so that a pathway's energy can follow its measured cost."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.utils import obs_as_tensor
from torch.utils.flop_counter import FlopCounterMode

from opcost_gym.sb3.policy import OpCostPolicy, training_spaces

__all__ = ["pathway_flops", "measured_energies", "policy_energies"]


def _flops(module: th.nn.Module, *inputs) -> int:
    counter = FlopCounterMode(display=False)
    with th.inference_mode(), counter:
        module(*inputs)
    return int(counter.get_total_flops())


def pathway_flops(policy: OpCostPolicy, pathways) -> list[int]:
    """The floating-point operations of one step of each of ``pathways`` (an ``OpCostWrapper``'s) in
    ``policy``: its view's encoder for an observing pathway, the predictor for a predicting one. The
    heads, which run on every step whichever pathway ran, are left out."""
    sample = policy.observation_space.sample()
    obs = obs_as_tensor({key: sample[key][None] for key in policy.perception_keys}, policy.device)
    cell_input = th.zeros(1, policy.predictor.input_size, device=policy.device)
    hidden = th.zeros(1, policy.hidden_size, device=policy.device)
    delivered = policy.pathway_keys or [policy.encoder_keys if pathway.observes else [] for pathway in pathways]
    return [_flops(policy.encoder_of(keys), {key: obs[key] for key in keys}) if pathway.observes
            else _flops(policy.predictor, cell_input, hidden) for pathway, keys in zip(pathways, delivered)]


def measured_energies(env: gym.Env, **policy_kwargs: Any) -> dict[str, float]:
    """Each pathway's energy in units of the cheapest predicting pathway's, from ``pathway_flops`` of
    the ``OpCostPolicy(**policy_kwargs)`` that would train on ``env``, for ``Pathway(energy=...)``.

    Examples:
        >>> import opcost_gym
        >>> from opcost_gym.sb3.costs import measured_energies
        >>> energies = measured_energies(opcost_gym.make("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"))
        >>> sorted(energies), energies["predict"]
        (['observe', 'predict'], 1.0)
    """
    pathways = env.get_wrapper_attr("pathways")
    if all(pathway.observes for pathway in pathways):
        raise ValueError("measured_energies needs a predicting pathway (observes=False) to measure against")
    policy_kwargs.setdefault("pathway_keys", env.get_wrapper_attr("pathway_keys"))
    return policy_energies(OpCostPolicy(*training_spaces(env), lambda _: 0.0, **policy_kwargs), pathways)


def policy_energies(policy: OpCostPolicy, pathways) -> dict[str, float]:
    """Each of ``pathways``' energy in ``policy``: its ``pathway_flops`` in units of the cheapest
    predicting pathway's."""
    flops = pathway_flops(policy, pathways)
    unit = min(f for f, pathway in zip(flops, pathways) if not pathway.observes)
    return {pathway.name: f / unit for pathway, f in zip(pathways, flops)}
