"""Env families: what the harness knows of one kind of env, owned by that kind's module.

A family is a module of ``opcost_gym.envs`` with a module-level ``FAMILY``, an ``EnvFamily``. It
says how a step's facts are read for the traces, how a scene and the agent's view are drawn for
video, which frame a pixel trace keeps, which extra figures exist, and what ``opcost_gym.make``
puts under ``OpCostWrapper`` when a raw id of the family is wrapped. ``family_of`` looks the family
up from an env or an env id: from the package its env class (or registered entry point) comes from.
Any other env gets ``GENERIC``: no facts, ``env.render()`` as its scene, the generic figures.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["EnvFamily", "GENERIC", "family_of", "spec_of", "importable_id", "last_screen", "FAMILY_MODULES",
           "FAMILY_PACKAGES"]

SELF_REGISTERING = ("gymnasium", "opcost_gym", "minigrid", "ale_py", "vizdoom")  # their ids need no module:


def _no_facts(env: gym.Env) -> dict[str, Any]:
    return {}


def _render_scene(env: gym.Env) -> tuple[np.ndarray, np.ndarray | None]:
    return np.asarray(env.render()), None


def _as_is(env: gym.Env) -> gym.Env:
    return env


def last_screen(env: gym.Env) -> np.ndarray:
    """The screen a pixel preset's screen wrapper kept last (its ``last_screen``), for ``EnvFamily.screen``."""
    return env.get_wrapper_attr("last_screen")


OBSERVE_COLOUR, PREDICT_COLOUR, BOTH_COLOUR = "#d62728", "#1f77b4", "#e377c2"  # a decision's colour in every figure


@dataclass(frozen=True)
class EnvFamily:
    """What the harness knows of a family of envs; every field but ``name`` has a generic default.

    * ``facts(env)``: the facts of ``env``'s current state a trace row records (``{"x": 3, ...}``).
    * ``trace_kwargs``: env keywords evaluation adds to the family's ``OpCost-*`` ids so those facts
      exist (ViZDoom's labels buffer).
    * ``draw(env)``: the rendered scene and the agent's own view, or ``None`` for no view.
    * ``screen(env)``: the frame a pixel trace keeps (``frames.npz``), or ``None`` for no frames.
    * ``figure_facts``: facts whose prediction rate by value is drawn (``plots.prediction_rate_by_fact``).
    * ``figures``: extra figures, ``figure(rows, report, env) -> Figure``, drawn from a run's trace
      rows, its ``eval.json`` and one env of it made with ``render_mode="rgb_array"``; ``None`` where
      the rows lack its data.
    * ``adapt(env)``: what ``opcost_gym.make`` puts between a raw id of the family and ``OpCostWrapper``.
    """

    name: str
    facts: Callable[[gym.Env], dict[str, Any]] = _no_facts
    trace_kwargs: dict[str, Any] = field(default_factory=dict)
    draw: Callable[[gym.Env], tuple[np.ndarray, np.ndarray | None]] = _render_scene
    screen: Callable[[gym.Env], np.ndarray] | None = None
    figure_facts: tuple[str, ...] = ()
    figures: tuple[Callable[[list[dict[str, Any]], dict[str, Any], gym.Env], Any], ...] = ()
    adapt: Callable[[gym.Env], gym.Env] = _as_is


GENERIC = EnvFamily("generic")

FAMILY_MODULES = {  # each family's module, and the packages its env classes and entry points come from
    "opcost_gym.envs.minigrid": ("opcost_gym.envs.minigrid", "minigrid"),
    "opcost_gym.envs.vizdoom": ("opcost_gym.envs.vizdoom", "vizdoom"),
    "opcost_gym.envs.atari": ("opcost_gym.envs.atari", "ale_py"),
}
FAMILY_PACKAGES = tuple(package for module, packages in FAMILY_MODULES.items() for package in packages if package != module)
"""The packages the families' envs come from (and that register their own ids)."""


def spec_of(env_id: str) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, importing first the module of Gymnasium's ``module:EnvId``
    (which registers the id, as ``gymnasium.make`` does), or for another id not yet registered the
    families' packages that register their own (MiniGrid's, ALE's). ``gymnasium.error.Error`` for an
    unknown id, ``ModuleNotFoundError`` for a module that does not import."""
    module, _, name = env_id.rpartition(":")
    if module:
        importlib.import_module(module)
    elif name not in gym.registry:
        for package in FAMILY_PACKAGES:
            if importlib.util.find_spec(package) is not None:
                importlib.import_module(package)
    return gym.spec(name)


def importable_id(env_id: str) -> str:
    """``env_id`` as another process can make it: an id registered by a user's module (its entry
    point's module or a package above it) becomes ``module:EnvId``; the others stay as they are."""
    if ":" in env_id:
        return env_id
    module = _module_of(env_id)
    if module == "__main__" or module.split(".")[0] in SELF_REGISTERING:
        return env_id
    return f"{module}:{env_id}"


def _module_of(env: gym.Env | str) -> str:
    if not isinstance(env, str):
        return type(env.unwrapped).__module__
    entry_point = spec_of(env).entry_point
    return entry_point.split(":")[0] if isinstance(entry_point, str) else entry_point.__module__


def family_of(env: gym.Env | str) -> EnvFamily:
    """The family of ``env``, an env or a registered env id (``GENERIC`` for an env of no family)."""
    module = _module_of(env)
    for family_module, packages in FAMILY_MODULES.items():
        if any(module == package or module.startswith(package + ".") for package in packages):
            return importlib.import_module(family_module).FAMILY
    return GENERIC
