"""The ViZDoom preset of the paper (section 3.3).

* ``DownscaleScreen``: averages blocks of the screen (and, for grey, its colours) so a CPU encoder
  can read it.
* ``ScaleGameVariables``: divides each game variable by its full value.
* ``defend_center``: the entry point of ``OpCost-Vizdoom-DefendCenter-v0``, ``-v1`` and
  ``-Glance-v1`` (three pathways: the full screen, a small grey glance, and predicting).
* ``FAMILY``: the trace facts (``monsters_on_screen``, from the labels buffer evaluation turns on)
  and the screen a trace keeps.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from opcost_gym.envs import check_counts
from opcost_gym.envs.family import EnvFamily, last_screen
from opcost_gym.pathways import Pathway
from opcost_gym.views import Downscale, block_mean
from opcost_gym.wrappers import OpCostWrapper

__all__ = ["DownscaleScreen", "ScaleGameVariables", "defend_center", "monsters_on_screen", "screen_facts", "FAMILY", "GLANCE_PATHWAYS",
           "DEFEND_CENTER_FULL"]

DEFEND_CENTER_FULL = (26.0, 100.0)  # defend_the_center's starting ammo and health


class DownscaleScreen(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Shrinks the ``screen`` of a ViZDoom observation by averaging ``factor`` x ``factor`` blocks,
    and with ``grey`` their colour channels too (one channel, the mean of red, green and blue).
    ``last_screen`` keeps the latest one, whether or not a pathway delivers it to the agent."""

    def __init__(self, env: gym.Env, factor: int = 2, grey: bool = False):
        gym.utils.RecordConstructorArgs.__init__(self, factor=factor, grey=grey)
        gym.ObservationWrapper.__init__(self, env)
        height, width, channels = env.observation_space["screen"].shape
        if factor < 1 or height % factor or width % factor:
            raise ValueError(f"factor must be >= 1 and divide the screen size {height}x{width}, actual value: {factor}")
        self.factor = factor
        self.grey = grey
        channels = 1 if grey else channels
        self.last_screen = np.zeros((height // factor, width // factor, channels), np.uint8)
        self.observation_space = spaces.Dict(
            {
                **env.observation_space.spaces,
                "screen": spaces.Box(0, 255, (height // factor, width // factor, channels), np.uint8),
            }
        )

    def observation(self, observation):
        self.last_screen = block_mean(observation["screen"], self.factor, self.grey)
        return {**observation, "screen": self.last_screen.copy()}


class ScaleGameVariables(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Divides each of ``gamevariables`` by its ``full`` value, so that a full magazine and full health
    read 1: the encoder's tanh units saturate on raw values such as 26 and 100."""

    def __init__(self, env: gym.Env, full: tuple[float, ...]):
        gym.utils.RecordConstructorArgs.__init__(self, full=full)
        gym.ObservationWrapper.__init__(self, env)
        shape = env.observation_space["gamevariables"].shape
        if len(full) != shape[0] or not all(value > 0 for value in full):
            raise ValueError(f"full must hold a value > 0 for each of the {shape[0]} game variables, actual value: {full!r}")
        self.full = np.asarray(full, np.float32)

    def observation(self, observation):
        return {**observation, "gamevariables": observation["gamevariables"] / self.full}


GLANCE_PATHWAYS = (  # measured_energies: observe 83, glance 13, predict 1 in multiply-adds; here the glance a quarter
    Pathway("observe", 1, 8.0, True),
    Pathway("glance", 1, 2.0, True, view=Downscale(2, grey=True, key="screen")),
    Pathway("predict", 1, 1.0, False),
)


def defend_center(frame_skip: int = 4, render_mode: str | None = None, scale_game_variables: bool = False,
                  grey: bool = False, downscale: int = 2, labels: bool = False, glance: bool = False,
                  **wrapper_kwargs) -> OpCostWrapper:
    """ViZDoom defend_the_center (paper 3.3): the agent stands at the centre of a circular room and
    turns and shoots at monsters that come from the walls. +1 per kill, -1 for dying; ammunition is
    limited. Actions are ``Discrete(4)`` (0 presses no button). Observations are the screen, rendered
    at 160x120 and averaged down to 80x60 (``screen``: 60x80x3 uint8), and the game variables (ammo,
    health), raw, or with ``scale_game_variables`` divided by their starting values (26 and 100; ``-v1``).
    With ``grey`` the screen is one grey channel (60x80x1), the mean of the colours; ``downscale``
    sets the averaging factor (4: 30x40, which the policy encodes with a lighter CNN). With ``labels``
    the game also fills its labels buffer (``env.unwrapped.state.labels``: what is on screen, where),
    which evaluation traces read; the observation is the same.
    Each env step advances the game ``frame_skip`` tics (default 4). With ``glance`` the pathways are
    ``GLANCE_PATHWAYS``: ``observe`` (the screen and the game variables, energy 8), ``glance`` (the
    screen at half the size in grey, 30x40, into the ``glance`` key, energy 2) and ``predict``
    (energy 1). The other keywords go to ``OpCostWrapper``."""
    from vizdoom.gymnasium_wrapper.gymnasium_env_defns import VizdoomScenarioEnv

    check_counts(frame_skip=(frame_skip, 1), downscale=(downscale, 1))
    for name, value in (("scale_game_variables", scale_game_variables), ("grey", grey), ("labels", labels),
                        ("glance", glance)):
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be True or False, actual value: {value!r}")

    env = VizdoomScenarioEnv(
        "defend_the_center.cfg",
        frame_skip=frame_skip,
        max_buttons_pressed=1,
        render_mode=render_mode,
        screen_resolution="RES_160X120",
    )
    if labels:  # after the env read its buffers from the game, so the observation leaves them out
        env.unwrapped.game.set_labels_buffer_enabled(True)
    env = DownscaleScreen(env, factor=downscale, grey=grey)
    if scale_game_variables:
        env = ScaleGameVariables(env, DEFEND_CENTER_FULL)
    if glance:
        if "pathways" in wrapper_kwargs:
            raise ValueError("give glance or pathways, not both")
        wrapper_kwargs["pathways"] = GLANCE_PATHWAYS
    return OpCostWrapper(env, **wrapper_kwargs)


# ---------------- the family: trace facts and frames ----------------

PLAYER = "DoomPlayer"  # ViZDoom labels the player's own sprite too


def monsters_on_screen(env) -> dict[str, Any]:
    """From a ViZDoom env's labels buffer: ``monsters_in_view``, the number of labelled objects on
    screen but the player; ``monster_distance``, the nearest one's distance from the player in map
    units; ``monster_height``, the tallest one's height on screen in pixels (``None`` for both where
    none is in view, or the episode is over)."""
    import vizdoom as vzd

    state = env.state
    monsters = [] if state is None else [label for label in state.labels if label.object_name != PLAYER]
    if not monsters:
        return {"monsters_in_view": 0, "monster_distance": None, "monster_height": None}
    x, y = (env.game.get_game_variable(v) for v in (vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y))
    distance = min(((m.object_position_x - x) ** 2 + (m.object_position_y - y) ** 2) ** 0.5 for m in monsters)
    return {"monsters_in_view": len(monsters), "monster_distance": round(distance, 1),
            "monster_height": max(m.height for m in monsters)}


def screen_facts(env: gym.Env) -> dict[str, Any]:
    """``monsters_on_screen`` where the game fills its labels buffer (``labels=True``), else none."""
    world = env.unwrapped
    return monsters_on_screen(world) if world.game.is_labels_buffer_enabled() else {}


FAMILY = EnvFamily(
    "vizdoom",
    facts=screen_facts,
    trace_kwargs={"labels": True},
    screen=last_screen,
    figure_facts=("monsters_in_view",),
)
