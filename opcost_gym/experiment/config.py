"""The settings of a training run.

* ``TrainConfig``: every setting, checked on construction; each field's docstring is its help on
  the command line.
* ``make_env``: one env of a run.
* ``field_help``: those docstrings, by field name.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import math
import platform
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata
from typing import Any

import gymnasium as gym

import opcost_gym
from opcost_gym.envs.family import FAMILY_PACKAGES, importable_id, spec_of
from opcost_gym.pathways import COST_FORMS
from opcost_gym.sb3.costs import measured_energies
from opcost_gym.sb3.callbacks import BONUS_METRICS, CONSTRAINTS, PENALTY_UNDER_A_BUDGET
from opcost_gym.sb3.gates import FORESEEN_TARGETS
from opcost_gym.sb3.policy import UPDATE_RULES
from opcost_gym.sb3.ppo import TwoStreamRolloutBuffer
from opcost_gym.sb3.torch_layers import NATURE_CHANNELS, PIXEL_DTYPES
from opcost_gym.wrappers import RandomGate

__all__ = ["TrainConfig", "make_env", "own_energies", "measured_energies_of", "check_envs", "field_help", "package_versions", "ALGOS", "GATES"]

ALGOS = ("opcost-ppo", "recurrent-ppo")
RUN_SET_ENV_KEYS = ("lam", "k", "asynchronous", "cost_form", "energies")  # the wrapper's, set by the run's own fields
GATES = ("learned", "foreseen")
BASE_STEPS, FORK_STEPS = 150_000, 300_000  # the recipe's default lengths of a base and of a fork
_PACKAGES = ("opcost_gym", "gymnasium", *FAMILY_PACKAGES, "stable_baselines3", "sb3_contrib", "torch", "numpy")


@dataclass
class TrainConfig:
    """Every setting of a training run."""

    env_id: str
    """A registered Gymnasium id, or Gymnasium's ``module:EnvId`` for an id a module of your own
    registers (an id registered by such a module is saved that way); non-OpCost ids are wrapped by
    ``opcost_gym.make``."""
    algo: str = "opcost-ppo"
    """``opcost-ppo`` (two reward streams) or ``recurrent-ppo`` (stock, one scalar reward)."""
    steps: int | None = None
    """Env steps to train, rounded up to whole rollouts (``n_envs * n_steps``); by default the recipe's:
    150,000 for a run from scratch, 300,000 for a fork (``--from``)."""
    seed: int = 0
    """Seed of the model and of the envs (env ``i`` gets ``seed + i``)."""
    n_envs: int = 16
    """Envs stepped in parallel (at 8, 2 of 6 Dynamic-Obstacles bases learned to stand still)."""
    subprocess_envs: bool = False
    """Step each env in a worker process of its own (SB3's ``SubprocVecEnv``), so envs and learner
    share the cores; it pays where an env step costs more than the pipe to it (a game engine, not a grid world).
    Such envs are made anew on ``--resume``."""
    lam: float = 0.0
    """Weight of the operation reward once the bonus is on."""
    bonus_after: float | None = None
    """Mean over ``bonus_window`` episodes of ``bonus_metric`` that switches ``lam`` on; unset: on from the start."""
    bonus_metric: str = "success"
    """``success`` (the success rate) or ``return`` (the episode return, for envs without success)."""
    bonus_window: int = 100
    """Episodes averaged for ``bonus_after`` and ``curriculum_after``."""
    bonus_ramp: int = 0
    """Env steps over which ``lam``, or under ``target_prediction`` the budget, rises from 0 once switched on."""
    target_prediction: float | None = None
    """Tune ``lam`` by dual ascent, once switched on, until the prediction rate settles here (an
    energy budget in (0, 1): ``lam`` stays 0 where the agent predicts more already)."""
    two_sided: bool = False
    """With ``target_prediction``: let ``lam`` fall below 0 (observing then earns ``|lam|``) while the
    agent predicts more than the budget, so an overshooting gate is pulled back to it."""
    min_success: float | None = None
    """Tune ``lam`` by dual ascent to predict as much as a success rate of at least this allows."""
    min_return: float | None = None
    """As ``min_success``, on the episode return, for envs without a success flag."""
    lam_lr: float = 0.05
    """Step size of the dual ascent on ``lam``, per rollout (the integral gain)."""
    lam_kp: float = 0.5
    """Proportional gain on the constraint's error, added to the dual ascent's ``lam``."""
    k: int = 2
    """Cost of observing relative to predicting."""
    asynchronous: bool | None = None
    """Whether observing takes ``k`` env ticks; by default as the env sets it (the ``-Async`` presets do)."""
    cost_form: str | None = None
    """``bonus`` (the paper's per-step reward for cheap pathways), ``charge`` (``-lam`` for observing,
    neutral in episode length) or ``penalty`` (``-lam * energy / max_energy``); by default ``charge``
    where a constraint tunes ``lam`` (the bonus runs away under one, the penalty under a budget, and
    each is refused there), else ``bonus``. ``config.json`` records the form used."""
    pathway_energies: dict[str, float] | str | None = None
    """Each pathway's energy by name, in place of the env's (the report's: observe ``k``, predict 1);
    ``measured``: each pathway's multiply-adds per step in the run's ``OpCostPolicy``, in units of the
    predictor's, worked out when the run is made and recorded here as numbers (``measured_energies``)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keywords for the env (``progress_reward``, ``size``, ...)."""
    n_steps: int = 64
    """Steps per env in each rollout."""
    batch_size: int = 512
    """Minibatch size of each update."""
    n_epochs: int = 4
    """Passes over each rollout."""
    learning_rate: float = 5e-4
    """Adam's step size."""
    anneal_lr: bool | None = None
    """Decay the step size linearly from ``learning_rate`` to 0 over the run's steps, as CleanRL's PPO
    does (``--until`` on a resumed run stretches the decay to the new end); by default on for a fork
    (``--from``), the recipe of every committed trade-off, and off otherwise."""
    gamma: float = 0.99
    """Discount factor."""
    ent_coef: float = 0.01
    """Entropy weight of the actor (and of the whole policy for ``recurrent-ppo``)."""
    gate_ent_coef: float = 0.05
    """Entropy weight of the gate; at 0.01 the gate settles on observing before the bonus comes on."""
    prediction_coef: float | None = None
    """Weight of ``OpCostPPO``'s latent-prediction loss (the predictor learns ``phi`` of the next
    observation, also while the gate is held): by default 1 under the replace rule and 0 under the
    fused one; 0 trains the predictor through the return only, as the paper does."""
    prediction_horizon: int = 1
    """Steps over which the latent-prediction loss rolls the predictor on its own predictions from each
    encoding (1: one step ahead), so that it holds over runs of predicted steps."""
    detach_critics: bool = False
    """Stop the value heads' gradient into the latent (as stock PPO's separate actor and critic)."""
    gate_reads_foreseen_error: bool = False
    """The gate reads, beside ``h_t``, a head's foresight of the error of predicting the coming step (the
    log of the actor's KL), fitted by regression on every observed row; a fork may add it to a base
    trained without it. ``opcost-ppo`` and the replace rule only."""
    sequence_length: int | None = None
    """Steps of each minibatch chunk, which must divide ``n_steps`` and ``batch_size`` (default: the
    smaller of the two, so a minibatch is one run of one env)."""
    gate_start_observe: float | None = None
    """Probability with which the gate observes when it starts choosing, set through its head's bias
    at the start of a run (meant for an untrained gate: a new one, or a fork of a held base);
    ``None`` leaves the even start."""
    hold_gate: bool = True
    """Observe on every step, and leave the gate untrained, until a trade-off comes on (``lam > 0``
    or a constraint); a ``lam = 0`` run keeps it held. ``opcost-ppo`` only: ignored otherwise."""
    hidden_size: int = 128
    """Size of the recurrent state and of the encoder's latent."""
    pixel_channels: list[int] = field(default_factory=lambda: list(NATURE_CHANNELS))
    """Output channels of the pixel encoder's three convolutions (the Nature CNN's 32, 64, 64); e.g.
    16, 32, 32 for one with about a third of the multiply-adds. Screens of 60x80 and up only."""
    pixel_dtype: str = "float32"
    """``bfloat16`` runs the pixel encoder in bfloat16 (weights kept in float32): faster on CPUs with
    AVX-512 BF16 or AMX, slower on others. Screens only; a fork needs its base's."""
    update_rule: str = "replace"
    """``replace`` (an observation replaces the state) or ``fused`` (it goes through the cell)."""
    checkpoint_every: int = 10_000
    """Env steps between checkpoints; a killed run loses at most this many."""
    random_gate: float | None = None
    """Baseline: ignore the gate and predict with this probability (observational dropout)."""
    random_gate_periodic: bool = False
    """With ``random_gate``: predict that fraction of the steps on a fixed beat, its phase drawn at
    each reset (the periodic reference), instead of at random."""
    random_pathways: list[float] | None = None
    """Ignore the gate and draw each step's pathway with these probabilities, one per pathway (e.g.
    ``[0.5, 0.5, 0]``: a base that trains the encoders of two views and never predicts)."""
    curriculum: list[dict[str, Any]] = field(default_factory=list)
    """Stages before the run's env: ``env_kwargs`` overrides (e.g. ``{"n_rooms": 2}``), each trained
    until the mean ``bonus_metric`` of ``bonus_window`` episodes reaches ``curriculum_after``."""
    curriculum_after: float = 0.8
    """The mean ``bonus_metric`` over ``bonus_window`` episodes that ends a curriculum stage."""
    fork_from: str | None = None
    """A finished, solved ``lam = 0`` run whose policy this run starts from, with the trade-off on from
    the first step (the paper's protocol without training the base again); at ``lam = 0`` with
    ``hold_gate`` off, the gate freed with no bonus. The base is of the same env, or of another id
    with the same spaces (the synchronous task for its ``-Async`` preset)."""
    gate: str = "learned"
    """``learned`` (the gate head, trained on the gate stream's return, as in the paper) or ``foreseen``:
    a fork whose pathways a ``ForeseenErrorGate`` chooses at ``target_prediction`` (fitted on the base
    before the fork and on the trained model after it), so the actor learns on predicted latents and
    the rate holds by construction."""
    foreseen_target: str = "realised"
    """With gate ``foreseen``: what its head is fitted on (``fit_foreseen_error``'s ``target``):
    ``realised`` (each step's realised error), ``expected`` (its mean over draws from copies of the
    env) or ``lookahead`` (the return that observing it is worth over the next steps)."""
    train_only_gate: bool = False
    """A fork in which only the learned gate trains (its head and the gate stream's value head): the
    encoders, predictor and actor keep the base's weights, so the gate's choice is judged on the very
    actor and predictor the reference gates of ``opcost frontier`` play on the base."""

    def __post_init__(self):
        if self.steps is None:
            self.steps = BASE_STEPS if self.fork_from is None else FORK_STEPS
        if self.anneal_lr is None:
            self.anneal_lr = self.fork_from is not None
        _check_env_id(self.env_id)
        self.env_id = importable_id(self.env_id)
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, actual value: {self.algo!r}")
        tunes_lam = self.gate == "learned" and any(getattr(self, name) is not None for name in CONSTRAINTS)
        if self.cost_form is None:
            self.cost_form = "charge" if tunes_lam else "bonus"
        if self.cost_form not in COST_FORMS:
            raise ValueError(f"cost_form must be one of {COST_FORMS}, actual value: {self.cost_form!r}")
        if tunes_lam and self.cost_form == "bonus":
            raise ValueError("cost_form 'bonus' runs away under a constraint (a living bonus pays a predicting gate "
                             "for longer episodes); use 'charge' (the default there), or 'penalty' under a floor")
        if tunes_lam and self.target_prediction is not None and self.cost_form == "penalty":
            raise ValueError(PENALTY_UNDER_A_BUDGET)
        for name in ("steps", "n_envs", "n_steps", "batch_size", "n_epochs", "k", "hidden_size", "checkpoint_every",
                     "bonus_window", "prediction_horizon"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, actual value: {getattr(self, name)!r}")
        if self.algo == "opcost-ppo":
            TwoStreamRolloutBuffer.sequence_length(self.n_steps, self.batch_size, self.sequence_length)
        elif self.sequence_length is not None:
            raise ValueError("sequence_length applies to algo 'opcost-ppo' only")
        if not isinstance(self.gamma, (int, float)) or not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be a discount in (0, 1], actual value: {self.gamma!r}")
        overridden = sorted(set(RUN_SET_ENV_KEYS) & {key for stage in [self.env_kwargs, *self.curriculum]
                                                    if isinstance(stage, dict) for key in stage})
        if overridden:
            raise ValueError(f"env_kwargs and curriculum stages may not set {overridden}: the run sets them "
                             f"(give --{overridden[0].replace('_', '-')} instead)")
        for name in ("lam", "learning_rate", "gamma", "ent_coef", "gate_ent_coef", "prediction_coef"):
            value = getattr(self, name)
            if name == "prediction_coef" and value is None:
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, actual value: {value!r}")
        if not (isinstance(self.pixel_channels, list) and len(self.pixel_channels) == 3
                and all(isinstance(n, int) and n >= 1 for n in self.pixel_channels)):
            raise ValueError(f"pixel_channels must be a list of 3 integers >= 1, actual value: {self.pixel_channels!r}")
        if self.update_rule not in UPDATE_RULES:
            raise ValueError(f"update_rule must be one of {UPDATE_RULES}, actual value: {self.update_rule!r}")
        if self.pixel_dtype not in PIXEL_DTYPES:
            raise ValueError(f"pixel_dtype must be one of {PIXEL_DTYPES}, actual value: {self.pixel_dtype!r}")
        if self.bonus_metric not in BONUS_METRICS:
            raise ValueError(f"bonus_metric must be one of {BONUS_METRICS}, actual value: {self.bonus_metric!r}")
        if self.bonus_metric == "success" and self.bonus_after is not None and not 0 <= self.bonus_after <= 1:
            raise ValueError(f"bonus_after must be a success rate in [0, 1], actual value: {self.bonus_after!r}")
        if self.gate_start_observe is not None and not 0 < self.gate_start_observe < 1:
            raise ValueError(f"gate_start_observe must be a probability in (0, 1), actual value: {self.gate_start_observe!r}")
        if self.random_gate is not None and not 0 <= self.random_gate <= 1:
            raise ValueError(f"random_gate must be a probability in [0, 1], actual value: {self.random_gate!r}")
        if self.random_gate is not None and self.random_pathways is not None:
            raise ValueError("set at most one of random_gate and random_pathways")
        if self.random_gate_periodic and self.random_gate is None:
            raise ValueError("random_gate_periodic sets the beat of a random_gate: give --random-gate R")
        if not isinstance(self.curriculum, list) or not all(isinstance(stage, dict) for stage in self.curriculum):
            raise ValueError(f"curriculum must be a list of env_kwargs dicts, actual value: {self.curriculum!r}")
        if not isinstance(self.curriculum_after, (int, float)) or not math.isfinite(self.curriculum_after):
            raise ValueError(f"curriculum_after must be a finite number, actual value: {self.curriculum_after!r}")
        if self.bonus_metric == "success" and not 0 <= self.curriculum_after <= 1:
            raise ValueError(f"curriculum_after must be a success rate in [0, 1], actual value: {self.curriculum_after!r}")
        constraints = [name for name in CONSTRAINTS if getattr(self, name) is not None]
        if len(constraints) > 1:
            raise ValueError(f"set at most one of {CONSTRAINTS}, actual: {constraints}")
        for name in ("target_prediction", "min_success"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and 0 < value < 1):
                raise ValueError(f"{name} must be a rate in (0, 1), actual value: {value!r}")
        if self.min_return is not None and not (isinstance(self.min_return, (int, float)) and math.isfinite(self.min_return)):
            raise ValueError(f"min_return must be a finite number, actual value: {self.min_return!r}")
        if not isinstance(self.lam_lr, (int, float)) or not math.isfinite(self.lam_lr) or self.lam_lr <= 0:
            raise ValueError(f"lam_lr must be a finite number > 0, actual value: {self.lam_lr!r}")
        if not isinstance(self.lam_kp, (int, float)) or not math.isfinite(self.lam_kp) or self.lam_kp < 0:
            raise ValueError(f"lam_kp must be a finite number >= 0, actual value: {self.lam_kp!r}")
        if self.fork_from is not None and self.curriculum:
            raise ValueError("a fork starts from a solved run: it takes no curriculum")
        if self.two_sided and constraints != ["target_prediction"]:
            raise ValueError("two_sided holds a target_prediction from both sides: give --target-prediction")
        if self.bonus_ramp and constraints and constraints != ["target_prediction"]:
            raise ValueError(f"bonus_ramp ramps lam or a target_prediction in; it does not apply to {constraints[0]}")
        if self.gate_reads_foreseen_error and (self.algo != "opcost-ppo" or self.update_rule != "replace"
                                               or self.gate != "learned"):
            raise ValueError("gate_reads_foreseen_error needs algo 'opcost-ppo', update_rule 'replace' and the "
                             "learned gate (its head trains under OpCostPPO's loss)")
        if self.gate not in GATES:
            raise ValueError(f"gate must be one of {GATES}, actual value: {self.gate!r}")
        if self.foreseen_target not in FORESEEN_TARGETS:
            raise ValueError(f"foreseen_target must be one of {FORESEEN_TARGETS}, actual value: {self.foreseen_target!r}")
        if self.foreseen_target != "realised" and self.gate != "foreseen":
            raise ValueError("foreseen_target is what gate 'foreseen' is fitted on: give --gate foreseen")
        if self.gate == "foreseen":
            if self.algo != "opcost-ppo" or self.fork_from is None or self.target_prediction is None:
                raise ValueError("gate 'foreseen' needs algo 'opcost-ppo', a base to fork (--from) and "
                                 "--target-prediction, the rate it predicts at")
            if self.asynchronous or self.random_gate is not None or self.random_pathways is not None:
                raise ValueError("gate 'foreseen' needs synchronous pathways and no random_gate or random_pathways")
        if self.train_only_gate and (self.algo != "opcost-ppo" or self.fork_from is None or self.gate != "learned"
                                     or self.random_gate is not None or self.random_pathways is not None
                                     or self.gate_reads_foreseen_error):
            raise ValueError("train_only_gate trains the learned gate of a fork alone: it needs algo 'opcost-ppo', a base "
                             "to fork (--from), the learned gate, and no random_gate, random_pathways or "
                             "gate_reads_foreseen_error")
        if self.bonus_ramp < 0:
            raise ValueError(f"bonus_ramp must be an integer >= 0, actual value: {self.bonus_ramp!r}")
        if self.pathway_energies == "measured":
            self.pathway_energies = measured_energies_of(self)
        elif self.pathway_energies is not None and not isinstance(self.pathway_energies, dict):
            raise ValueError(f"pathway_energies must be 'measured' or a dict of energies by pathway name, "
                             f"actual value: {self.pathway_energies!r}")

    def stages(self) -> list["TrainConfig"]:
        """The config of each curriculum stage, then this config without its curriculum."""
        final = dataclasses.replace(self, curriculum=[])
        return [dataclasses.replace(final, env_kwargs={**self.env_kwargs, **stage}) for stage in self.curriculum] + [final]

    def wrapper_kwargs(self) -> dict[str, Any]:
        kwargs = {"k": self.k, "cost_form": self.cost_form}
        if self.pathway_energies is not None:
            kwargs["energies"] = self.pathway_energies
        return kwargs if self.asynchronous is None else {**kwargs, "asynchronous": self.asynchronous}

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _opcost_ids() -> list[str]:
    return sorted(i for i, spec in gym.registry.items() if str(spec.entry_point).startswith("opcost_gym"))


def _check_env_id(env_id: str) -> None:
    """``ValueError`` unless ``env_id`` is registered (``envs.family.spec_of``)."""
    try:
        spec_of(env_id)
    except (gym.error.Error, ModuleNotFoundError) as error:
        hint = "" if ":" in env_id else "; a module that registers an id of your own: module:EnvId"
        raise ValueError(f"unknown env id {env_id!r} ({error}); the OpCost ids are {_opcost_ids()}{hint}") from None


def check_envs(config: TrainConfig) -> None:
    """Makes and closes one env of each curriculum stage and of the run, so that ``env_kwargs`` and
    ``curriculum`` the env does not take fail before the run starts: ``ValueError`` naming them."""
    for stage in config.stages():
        try:
            env = make_env(stage, random_gate=False)
        except (TypeError, ValueError) as error:
            cause = str(error).split(" was raised from the environment creator")[0]  # gymnasium's context
            raise ValueError(f"env_kwargs {json.dumps(stage.env_kwargs)} do not fit {config.env_id}: {cause}") from None
        try:
            if config.random_pathways is not None:
                RandomGate(env, probabilities=config.random_pathways)
        except ValueError as error:
            raise ValueError(f"random_pathways: {error}") from None
        finally:
            env.close()


def make_env(config: TrainConfig, random_gate: bool = True, **overrides) -> gym.Env:
    """One env of the run (``overrides`` go to ``opcost_gym.make``, e.g. ``render_mode``), with the run's
    ``RandomGate`` unless ``random_gate`` is False (for another gate to choose)."""
    env = opcost_gym.make(config.env_id, **config.wrapper_kwargs(), **config.env_kwargs, **overrides)
    if not random_gate or config.random_gate is None and config.random_pathways is None:
        return env
    return RandomGate(env, config.random_gate, probabilities=config.random_pathways, periodic=config.random_gate_periodic)


def measured_energies_of(config: TrainConfig) -> dict[str, float]:
    """Each pathway's multiply-adds per step in the ``OpCostPolicy`` ``config`` trains, in units of
    the predictor's (``measured_energies``)."""
    if config.algo != "opcost-ppo":
        raise ValueError("pathway_energies 'measured' counts the multiply-adds of OpCostPolicy: it needs algo 'opcost-ppo'")
    env = make_env(dataclasses.replace(config, pathway_energies=None), random_gate=False)
    try:
        return measured_energies(env, hidden_size=config.hidden_size, update_rule=config.update_rule,
                                 encoder_kwargs={"pixel_channels": tuple(config.pixel_channels),
                                                 "pixel_dtype": config.pixel_dtype})
    except (TypeError, ValueError) as error:
        raise ValueError(f"pathway_energies 'measured': {error}") from None
    finally:
        env.close()


def own_energies(config: TrainConfig) -> dict[str, float]:
    """Each pathway's energy as the run's env sets it, before ``pathway_energies`` (the report's units
    on the paper's envs)."""
    env = make_env(dataclasses.replace(config, pathway_energies=None), random_gate=False)
    energies = {p.name: p.energy_cost for p in env.get_wrapper_attr("pathways")}
    env.close()
    return energies


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name.replace("_", "-"))
        except metadata.PackageNotFoundError:
            versions[name] = metadata.version(name)
    return versions




@cache
def field_help() -> dict[str, str]:
    """The docstring under each ``TrainConfig`` field, by field name ("" for none)."""
    body = ast.parse(inspect.getsource(TrainConfig)).body[0].body
    docs = {}
    for node, after in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign):
            is_doc = isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
            docs[node.target.id] = inspect.cleandoc(after.value.value) if is_doc else ""
    return docs
