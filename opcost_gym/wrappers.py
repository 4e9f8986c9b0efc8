"""The cost-augmented MDP for any Gymnasium env, and a baseline gate.

* ``OpCostWrapper``: joins a choice of perception pathway to the env's action, charges its time cost
  in env ticks and its energy cost as reward, and masks the observation when the pathway does not
  observe.
* ``RandomGate``: the observational-dropout baseline, a gate that observes with a fixed probability.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import CustomSpaceError
from gymnasium.wrappers.utils import create_zero_array

from opcost_gym.pathways import Pathway, default_pathways, first_observing, first_predicting, ops_rewards

__all__ = ["OpCostWrapper", "RandomGate", "MASKED_OBS", "ACTION_LAYOUTS", "RESERVED_KEYS", "TICKS_KEY", "SINCE_OBSERVED_KEY",
           "REWARD_EXT_KEY",
           "REWARD_OPS_KEY", "OP_KEY", "OBSERVED_KEY", "ENERGY_KEY", "EPISODE_KEY", "episode_success", "FixedBeat"]

MASKED_OBS = ("zeros", "last")
ACTION_LAYOUTS = ("dict", "box")
TICKS_KEY = "ticks"  # only where a pathway's time cost is random; in every step's info too
SINCE_OBSERVED_KEY = "since_observed"  # only with count_since_observed, for the gate
REWARD_EXT_KEY, REWARD_OPS_KEY, OP_KEY, OBSERVED_KEY, ENERGY_KEY = "reward_ext", "reward_ops", "op", "observed", "energy"
EPISODE_KEY = "opcost_episode"  # in the info of an episode's last step
RESERVED_KEYS = ("observed", "op", "prev_action")  # on every wrapped observation
_PLAIN_ACTION_SPACES = (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Box)


def _with_energies(pathways: tuple[Pathway, ...], energies: dict[str, float] | None) -> tuple[Pathway, ...]:
    if energies is None:
        return pathways
    names = [p.name for p in pathways]
    if not isinstance(energies, dict) or sorted(energies) != sorted(names):
        raise ValueError(f"energies must give an energy to each of the pathways {names}, actual value: {energies!r}")
    return tuple(dataclasses.replace(p, energy_cost=energies[p.name]) for p in pathways)


def _is_flat_float_box(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) and len(space.shape) == 1 and np.issubdtype(space.dtype, np.floating)


def episode_success(info: dict[str, Any]) -> float | None:
    """An episode's success from its last step's ``info["is_success"]``; ``None`` where the env reports none."""
    return float(info["is_success"]) if "is_success" in info else None


class FixedBeat:
    """A beat that predicts a fraction ``rate`` of the steps (``rate = 1 - 1/n``: every ``n``-th step
    observes); ``restart`` draws its phase."""

    def __init__(self, rate: float):
        self.rate = rate
        self.position = 0.0  # in periods

    def restart(self, rng: np.random.Generator) -> None:
        self.position = rng.random()

    def predicts(self) -> bool:
        """Whether the next step predicts; moves the beat on by a step."""
        before = self.position
        self.position += 1.0 - self.rate
        return int(self.position) == int(before)


class OpCostWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Turns an env into the cost-augmented MDP: each step picks an env action and a pathway.

    The action at step t is ``(pathway for the next perception, env action now)``, pathway first:
    ``Discrete(n)`` becomes ``MultiDiscrete([n_pathways, n])``, a one-dimensional ``MultiDiscrete(v)``
    becomes ``MultiDiscrete([n_pathways, *v])`` and any other space becomes
    ``Dict({"op": Discrete(n_pathways), "action": inner})``, which SB3 rejects; a one-dimensional
    float ``Box`` action gets ``Box([0, *low], [n_pathways, *high])`` instead (``action_layout="box"``,
    its default), whose first entry picks pathway ``min(floor(x), n_pathways - 1)``, so that SB3's
    PPO, SAC and TD3 train on it as they are.

    A pathway of time cost ``c`` spends ``c`` env ticks: tick 1 applies the action, ticks 2..c the
    delay action (the same action again, or a given no-op); a random time cost is drawn on each
    step. An observing pathway delivers the
    observation captured after tick 1; any other delivers the masked observation (zeros of the
    space, or the last delivered one). Rewards of all ticks are summed into ``reward_ext``. The step's
    reward is ``reward_ext + lam * reward_ops``.

    Observation: a ``Dict`` holding the inner observation under ``"obs"`` (a ``Dict`` inner
    observation has its keys merged into the top level instead), ``"observed"`` (``MultiBinary(1)``),
    ``"op"`` (the pathway that ran) and ``"prev_action"`` (the env action applied on this step; zeros
    of the action space after ``reset``, flattened where the action space is not a plain space).
    Where a pathway's time cost is random, also ``"ticks"`` (``Discrete(max ticks + 1)``: the ticks
    the step took, 0 after ``reset``); the draws come from the env's ``np_random``. With
    ``count_since_observed=n``, also ``"since_observed"`` (``Discrete(n + 1)``: the steps since the
    last observing one, 0 on an observing step, at most ``n``), which ``OpCostPolicy``'s gate reads.

    Info on every step: ``reward_ext``, ``reward_ops``, ``op``, ``observed``, ``ticks``, ``energy``.
    On the last step of an episode also ``opcost_episode`` with ``steps``, ``ticks``, ``energy``,
    ``prediction_rate`` (fraction of steps not observed) and ``op_counts`` (by pathway name).

    Args:
        env: The env to wrap.
        pathways: The pathways, at least two, at least one observing. ``None`` gives the paper's
            ``observe`` (time ``k`` if ``asynchronous`` else 1, energy ``k``) and ``predict``
            (time 1, energy 1); ``k`` and ``asynchronous`` only shape these defaults. A pathway with a
            ``view`` (``opcost_gym.views``) delivers what it sees into a key named after it, the env's
            keys masked; ``pathway_keys`` lists the keys each pathway delivers.
        k: The observe pathway's cost relative to predicting.
        asynchronous: Whether observing takes ``k`` ticks in the default pathways.
        lam: Weight of ``reward_ops`` in the reward; settable at run time (``set_lam`` through
            ``env_method``, or ``set_attr("lam", ...)`` on a Gymnasium vector env; SB3's
            ``VecEnv.set_attr`` sets it on the outermost wrapper instead, which ``OpCostMetrics``
            reports as an error).
        cost_form: ``"bonus"`` (the paper's: 1 for the cheapest pathway down to 0 for the dearest,
            linear in energy; a living bonus), ``"charge"`` (the bonus less 1: predicting is free,
            observing pays, and a longer episode earns nothing) or ``"penalty"``
            (``-energy / max_energy``).
        delay_action: what the env does on delay ticks: ``"repeat"`` the step's action, ``"wait"``
            (the env's ``wait_action``, an action that lets the world tick while the agent stands;
            the MiniGrid presets have one and use it) or an action of the inner action space.
        masked_obs: ``"zeros"`` or ``"last"``.
        action_layout: ``"dict"`` or, for a one-dimensional float ``Box`` action, ``"box"``; by default
            ``"box"`` where the action is such a ``Box`` (so SB3's SAC, TD3 and PPO train it as it is),
            else ``"dict"``.
        count_since_observed: Where given, the cap of the ``"since_observed"`` key; ``None`` adds no key.
        energies: Each pathway's energy by name, in place of its own (``measured_energies`` gives
            them in the policy's multiply-adds); ``None`` keeps them.

    Examples:
        >>> import gymnasium as gym
        >>> env = OpCostWrapper(gym.make("CartPole-v1"), k=4, lam=0.5)
        >>> env.action_space
        MultiDiscrete([2 2])
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step([1, 0])  # predict, push left
        >>> obs["observed"], info["reward_ext"], info["reward_ops"], reward
        (array([0], dtype=int8), 1.0, 1.0, 1.5)
    """

    def __init__(
        self,
        env: gym.Env,
        pathways: Sequence[Pathway] | None = None,
        *,
        k: int = 2,
        asynchronous: bool = False,
        lam: float = 0.0,
        cost_form: str = "bonus",
        delay_action: Any = "repeat",
        masked_obs: str = "zeros",
        action_layout: str | None = None,
        count_since_observed: int | None = None,
        energies: dict[str, float] | None = None,
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self,
            pathways=pathways,
            k=k,
            asynchronous=asynchronous,
            lam=lam,
            cost_form=cost_form,
            delay_action=delay_action,
            masked_obs=masked_obs,
            action_layout=action_layout,
            count_since_observed=count_since_observed,
            energies=energies,
        )
        gym.Wrapper.__init__(self, env)

        if asynchronous and pathways is not None:
            raise ValueError("asynchronous shapes the default pathways only; these pathways set their own time costs")
        self.pathways = _with_energies(_check_pathways(default_pathways(k, asynchronous) if pathways is None else pathways),
                                       energies)
        self._cost_form = cost_form
        self._ops_rewards = ops_rewards(self.pathways, cost_form)
        self.lam = lam
        if masked_obs not in MASKED_OBS:
            raise ValueError(f"masked_obs must be one of {MASKED_OBS}, actual value: {masked_obs!r}")
        self.masked_obs = masked_obs

        inner_action_space = env.action_space
        if isinstance(delay_action, str) and delay_action == "repeat":
            self._delay_action = None
        elif isinstance(delay_action, str) and delay_action == "wait":
            try:
                self._delay_action = env.get_wrapper_attr("wait_action")
            except AttributeError:
                raise ValueError("delay_action='wait' needs an env with a wait_action (the MiniGrid presets have "
                                 "one); give 'repeat' or an action of the inner action space") from None
        elif inner_action_space.contains(delay_action):
            self._delay_action = delay_action
        else:
            raise ValueError(
                f"delay_action must be 'repeat', 'wait' or an action of the inner action space {inner_action_space}, "
                f"actual value: {delay_action!r}"
            )

        if action_layout is None:
            action_layout = "box" if _is_flat_float_box(inner_action_space) else "dict"
        if action_layout not in ACTION_LAYOUTS:
            raise ValueError(f"action_layout must be one of {ACTION_LAYOUTS}, actual value: {action_layout!r}")
        self._box_layout = action_layout == "box"
        if self._box_layout:
            if not _is_flat_float_box(inner_action_space):
                raise ValueError(f"action_layout='box' needs a one-dimensional float Box action space, actual value: "
                                 f"{inner_action_space}")
            dtype = inner_action_space.dtype
            self.action_space = spaces.Box(np.concatenate([[0], inner_action_space.low]).astype(dtype),
                                           np.concatenate([[len(self.pathways)], inner_action_space.high]).astype(dtype),
                                           dtype=dtype)
        else:
            self.action_space = _augment_action_space(inner_action_space, len(self.pathways))
        self._discrete_inner = isinstance(inner_action_space, spaces.Discrete)
        self._action_shape = self.action_space.shape
        self._bounds = None  # the MultiDiscrete bounds (low, high) of each entry, for a fast check
        if isinstance(self.action_space, spaces.MultiDiscrete):
            self._bounds = [(int(low), int(low + n)) for low, n in zip(self.action_space.start, self.action_space.nvec)]
        self._flatten_prev_action = not isinstance(inner_action_space, _PLAIN_ACTION_SPACES)
        prev_action_space = (
            spaces.flatten_space(inner_action_space) if self._flatten_prev_action else inner_action_space
        )
        self._merge_obs = isinstance(env.observation_space, spaces.Dict)
        inner_obs = dict(env.observation_space.spaces) if self._merge_obs else {"obs": env.observation_space}
        added_keys = RESERVED_KEYS + (TICKS_KEY, SINCE_OBSERVED_KEY)
        clash = sorted(set(inner_obs) & set(added_keys))
        if clash:
            raise ValueError(
                f"env observation keys {clash} clash with the keys the wrapper adds, {added_keys}; rename them"
            )
        fixed_ticks = [None if p.random_time else p.time_cost for p in self.pathways]
        self._random_time = None in fixed_ticks
        self._op_facts = [(p.observes, p.energy_cost, reward, ticks)
                          for p, reward, ticks in zip(self.pathways, self._ops_rewards, fixed_ticks)]
        self._op_values = [np.int64(i) for i in range(len(self.pathways))]  # immutable, safe to share
        added = {
            "observed": spaces.MultiBinary(1),
            "op": spaces.Discrete(len(self.pathways)),
            "prev_action": prev_action_space,
        }
        if self._random_time:
            added[TICKS_KEY] = spaces.Discrete(max(p.max_ticks for p in self.pathways) + 1)
        if count_since_observed is not None:
            if isinstance(count_since_observed, bool) or not isinstance(count_since_observed, int) \
                    or count_since_observed < 1:
                raise ValueError(f"count_since_observed must be an integer >= 1 or None, actual value: "
                                 f"{count_since_observed!r}")
            added[SINCE_OBSERVED_KEY] = spaces.Discrete(count_since_observed + 1)
        self._since_cap = count_since_observed
        self._since_observed = 0
        self._views = {i: p.view for i, p in enumerate(self.pathways) if p.view is not None}
        view_spaces = {}
        for i, view in self._views.items():
            name = self.pathways[i].name
            if name in inner_obs or name in added_keys:
                raise ValueError(f"Pathway {name!r}: its view's observation key clashes with the env's or the "
                                 f"wrapper's keys; rename the pathway")
            view_spaces[name] = view.space(env.observation_space)
        self.pathway_keys = tuple(
            ((p.name,) if p.view is not None else tuple(inner_obs)) if p.observes else () for p in self.pathways)
        """The perception keys each pathway delivers: the env's, its view's own, or none (predicting)."""
        self.observation_space = spaces.Dict({**inner_obs, **view_spaces, **added})
        self._zero_views = {name: create_zero_array(space) for name, space in view_spaces.items()}
        self._last_views = self._zero_views
        try:
            self._zero_obs = create_zero_array(env.observation_space)
        except CustomSpaceError as error:
            raise TypeError(
                f"env.observation_space must be made of gymnasium's own spaces so a masked observation can be "
                f"built; drop the others first (MiniGrid: opcost_gym.envs.minigrid.MiniGridAdapter drops "
                f"'mission'), actual value: {env.observation_space}"
            ) from error
        self._zero_prev_action = create_zero_array(prev_action_space)
        self._observed_flags = (np.zeros(1, np.int8), np.ones(1, np.int8))
        self._reset_op = first_observing(self.pathways)
        self._last_obs = self._zero_obs
        self._episode = _EpisodeTally(self.pathways)

    @property
    def cost_form(self) -> str:
        """How pathways are rewarded (one of ``COST_FORMS``), fixed at construction."""
        return self._cost_form

    @cost_form.setter
    def cost_form(self, value: str):
        raise AttributeError(f"cost_form is fixed at construction (it is {self._cost_form!r}); wrap the env anew "
                             f"with cost_form={value!r}")

    @property
    def lam(self) -> float:
        """Weight of ``reward_ops`` in the step's reward."""
        return self._lam

    @lam.setter
    def lam(self, value: float):
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = math.nan
        if not math.isfinite(number):
            raise ValueError(f"lam must be a finite float, actual value: {value!r}")
        self._lam = number

    def set_lam(self, value: float) -> None:
        """Sets ``lam``; reachable through SB3's ``VecEnv.env_method("set_lam", value)``."""
        self.lam = value

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs, self._last_views = self._zero_obs, self._zero_views
        self._episode = _EpisodeTally(self.pathways)
        self._since_observed = 0
        delivered, views = self._deliver(self._reset_op, True, obs)
        return self._augment(delivered, self._reset_op, True, _fresh_copy(self._zero_prev_action), 0, views), info

    def step(self, action):
        op, env_action = self._split_action(action)
        observes, energy, reward_ops, time_cost = self._op_facts[op]
        delay_action = env_action if self._delay_action is None else self._delay_action

        if time_cost is None:
            time_cost = self.pathways[op].time_cost.sample(self.np_random)
        obs, reward_ext, terminated, truncated, info = self.env.step(env_action)
        reward_ext = float(reward_ext)
        ticks = 1
        while ticks < time_cost and not (terminated or truncated):
            _, reward, terminated, truncated, info = self.env.step(delay_action)
            reward_ext += float(reward)
            ticks += 1

        delivered, views = self._deliver(op, observes, obs)
        if self._discrete_inner:
            prev_action = env_action  # an int
        elif self._flatten_prev_action:
            prev_action = spaces.flatten(self.env.action_space, env_action)
        else:
            prev_action = _fresh_copy(env_action)

        self._episode.op_counts[op] += 1
        self._episode.ticks += ticks
        if self._since_cap is not None:
            self._since_observed = 0 if observes else min(self._since_observed + 1, self._since_cap)
        info = {
            **info,
            REWARD_EXT_KEY: reward_ext,
            REWARD_OPS_KEY: reward_ops,
            OP_KEY: op,
            OBSERVED_KEY: observes,
            TICKS_KEY: ticks,
            ENERGY_KEY: energy,
        }
        if terminated or truncated:
            info[EPISODE_KEY] = self._episode.summary()
        reward = reward_ext + self._lam * reward_ops
        return self._augment(delivered, op, observes, prev_action, ticks, views), reward, terminated, truncated, info

    def _deliver(self, op: int, observes: bool, obs) -> tuple[Any, dict[str, Any] | None]:
        """The env's observation as pathway ``op`` delivers it, and its views' keys (``None``: no views):
        a pathway's own keys get what it saw, the others are masked (zeros, or their last delivery)."""
        view = self._views.get(op) if self._views else None
        if observes and view is None:
            self._last_obs = obs
            delivered = obs
        else:
            delivered = _fresh_copy(self._last_obs if self.masked_obs == "last" else self._zero_obs)
        if not self._views:
            return delivered, None
        if view is None:
            views = self._last_views if self.masked_obs == "last" else self._zero_views
        else:
            name = self.pathways[op].name
            self._last_views = {**self._last_views, name: view(obs, self.np_random)}
            views = self._last_views if self.masked_obs == "last" else {**self._zero_views, name: self._last_views[name]}
        return delivered, _fresh_copy(views)

    def _split_action(self, action) -> tuple[int, Any]:
        if self._discrete_inner:  # the common case, checked without a loop
            items = action.tolist() if type(action) is np.ndarray else action
            if type(items) in (list, tuple) and len(items) == 2:
                op, env_action = items
                (op_low, op_high), (low, high) = self._bounds
                if type(op) is int and type(env_action) is int and op_low <= op < op_high and low <= env_action < high:
                    return op, env_action
        if self._box_layout:
            values = np.asarray(action, dtype=self.action_space.dtype)
            if values.shape == self._action_shape and self.action_space.contains(values):
                return min(int(values[0]), len(self.pathways) - 1), values[1:]
        elif self._bounds is not None:
            values = np.asarray(action)
            items = values.tolist() if values.shape == self._action_shape else ()
            if items and all(type(v) is int and low <= v < high for v, (low, high) in zip(items, self._bounds)):
                if self._discrete_inner:
                    return items[0], items[1]
                return items[0], np.array(items[1:], dtype=self.env.action_space.dtype)
        elif self.action_space.contains(action):
            return int(action["op"]), action["action"]
        raise ValueError(f"action must lie in the action space {self.action_space}, actual value: {action!r}")

    def _augment(self, obs, op: int, observed: bool, prev_action, ticks: int, views: dict[str, Any] | None) -> dict[str, Any]:
        augmented = dict(obs) if self._merge_obs else {"obs": obs}
        if views:
            augmented.update(views)
        augmented["observed"] = self._observed_flags[observed].copy()
        augmented["op"] = self._op_values[op]
        augmented["prev_action"] = prev_action
        if self._random_time:
            augmented[TICKS_KEY] = np.int64(ticks)
        if self._since_cap is not None:
            augmented[SINCE_OBSERVED_KEY] = np.int64(self._since_observed)
        return augmented


def _fresh_copy(value):
    """A copy that shares no array with ``value`` (observations must not share objects)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, dict):
        return {key: _fresh_copy(item) for key, item in value.items()}
    if isinstance(value, (int, float, np.generic)):
        return value
    return copy.deepcopy(value)


class _EpisodeTally:
    """Per-episode counts behind ``info["opcost_episode"]``: the steps of each pathway and the ticks."""

    def __init__(self, pathways: Sequence[Pathway]):
        self.pathways = pathways
        self.op_counts = [0] * len(pathways)
        self.ticks = 0

    def summary(self) -> dict[str, Any]:
        steps = sum(self.op_counts)
        observed = sum(n for n, p in zip(self.op_counts, self.pathways) if p.observes)
        return {
            "steps": steps,
            "ticks": self.ticks,
            "energy": float(sum(n * p.energy_cost for n, p in zip(self.op_counts, self.pathways))),
            "prediction_rate": 1.0 - observed / steps,
            "op_counts": {p.name: n for p, n in zip(self.pathways, self.op_counts)},
        }


def _check_pathways(pathways) -> tuple[Pathway, ...]:
    if isinstance(pathways, (str, bytes)) or not isinstance(pathways, Sequence):
        raise TypeError(f"pathways must be a sequence of Pathway, actual value: {pathways!r}")
    checked = tuple(p if isinstance(p, Pathway) else Pathway(*p) for p in pathways)
    if len(checked) < 2:
        raise ValueError(f"pathways must hold at least 2 pathways, actual number: {len(checked)}")
    if not any(p.observes for p in checked):
        raise ValueError("pathways must hold at least one pathway with observes=True, actual: none observes")
    names = [p.name for p in checked]
    if len(set(names)) != len(names):
        raise ValueError(f"pathway names must be unique, actual names: {names}")
    return checked


def _augment_action_space(inner: spaces.Space, n_pathways: int) -> spaces.Space:
    if not isinstance(inner, spaces.Space):
        raise TypeError(f"env.action_space must be a gymnasium Space, actual value: {inner!r}")
    if isinstance(inner, spaces.Discrete):
        return spaces.MultiDiscrete([n_pathways, inner.n], start=[0, inner.start])
    if isinstance(inner, spaces.MultiDiscrete) and inner.nvec.ndim == 1:
        return spaces.MultiDiscrete([n_pathways, *inner.nvec], start=[0, *inner.start], dtype=inner.dtype)
    return spaces.Dict({"op": spaces.Discrete(n_pathways), "action": inner})


class RandomGate(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Replaces the pathway of every action of an ``OpCostWrapper`` env by a random draw: the first
    predicting pathway with probability ``predict_probability``, else the first observing one; or,
    with ``probabilities`` instead, pathway ``i`` with probability ``probabilities[i]`` (e.g.
    ``[0.5, 0.5, 0.0]`` observes through two views at random and never predicts). With ``periodic``
    it predicts on a fixed beat instead, a fraction ``predict_probability`` of the steps (every
    ``n``-th step observes at ``1 - 1/n``), the beat's phase drawn at each reset: the periodic
    reference, trained. The agent's own gate choice is ignored; its env action is kept. Draws come
    from ``self.np_random``.

    Examples:
        >>> import gymnasium as gym
        >>> env = RandomGate(OpCostWrapper(gym.make("CartPole-v1")), predict_probability=1.0)
        >>> _ = env.reset(seed=0)
        >>> env.step([0, 1])[4]["observed"]
        False
    """

    def __init__(self, env: gym.Env, predict_probability: float | None = None, *,
                 probabilities: Sequence[float] | None = None, periodic: bool = False):
        gym.utils.RecordConstructorArgs.__init__(self, predict_probability=predict_probability,
                                                 probabilities=probabilities, periodic=periodic)
        gym.ActionWrapper.__init__(self, env)
        space = env.action_space
        if not (isinstance(space, spaces.MultiDiscrete) or isinstance(space, spaces.Box) and len(space.shape) == 1):
            raise TypeError(f"RandomGate needs an OpCostWrapper with a MultiDiscrete action space, or the Box of "
                            f"action_layout='box', actual: {space}")
        pathways = env.get_wrapper_attr("pathways")
        if (predict_probability is None) == (probabilities is None):
            raise ValueError("give RandomGate one of predict_probability and probabilities")
        if periodic and probabilities is not None:
            raise ValueError("periodic needs predict_probability: a beat of two pathways, not probabilities")
        self.periodic = bool(periodic)
        if probabilities is None:
            if not 0.0 <= predict_probability <= 1.0:
                raise ValueError(f"predict_probability must lie in [0, 1], actual value: {predict_probability!r}")
            # predict where a uniform draw falls below predict_probability
            self._ops = [first_predicting(pathways, "RandomGate"), first_observing(pathways)]
            cumulative = [float(predict_probability), 1.0]
        else:
            given = np.asarray(probabilities, dtype=float)
            if given.shape != (len(pathways),) or (given < 0).any() or not np.isclose(given.sum(), 1.0):
                raise ValueError(f"probabilities must give each of the {len(pathways)} pathways a probability, "
                                 f"summing to 1, actual value: {list(probabilities)!r}")
            self._ops = list(range(len(pathways)))
            cumulative = list(np.cumsum(given[:-1])) + [1.0]
        self._cumulative = np.asarray(cumulative)
        chances = np.diff(self._cumulative, prepend=0.0)
        self.predict_probability = float(sum(c for c, op in zip(chances, self._ops) if not pathways[op].observes))
        self._beat = FixedBeat(self.predict_probability)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if self.periodic:
            self._beat.restart(self.np_random)
        return obs, info

    def action(self, action):
        action = np.array(action)
        if self.periodic:  # self._ops: predicting, then observing
            action[0] = self._ops[0 if self._beat.predicts() else 1]
        else:
            action[0] = self._ops[int(np.searchsorted(self._cumulative, self.np_random.random(), side="right"))]
        return action
