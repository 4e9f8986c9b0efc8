"""Training runs: a run folder per training, checkpoints and resuming.

* ``TrainConfig``: every setting of a run, checked on construction, saved as ``config.json``.
* ``train``: trains a new run into an empty folder, or resumes a killed one from its last checkpoint.
* ``RunError``: a problem with a run folder (used, missing, corrupted), for the command line to report.

A run folder holds ``config.json``, ``model.zip`` and ``run.json`` (steps, training seconds and when
the bonus came on; both written when training finishes), ``checkpoints/`` (the latest checkpoint,
from which ``--resume`` continues exactly: see ``opcost_gym.checkpoint``), ``monitor/`` (SB3
``Monitor`` CSVs; ``monitor/stage<i>/`` for each curriculum stage), ``progress.csv`` (and a
``progress_from_<step>.csv`` for each resume) and ``tb/`` (TensorBoard).

A curriculum (``TrainConfig.curriculum``) trains on easier envs first: each stage's ``env_kwargs``
until the agent solves it, then the next, ending on the run's own env, where the bonus schedule runs.
Its ``run.json`` adds ``stages_passed_at`` (the step each stage ended) and ``final_stage_reached``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import gymnasium as gym

from opcost_gym.checkpoint import CHECKPOINT_DIR, STATE_FILE, Checkpoint, restore, write_atomic
from opcost_gym.envs.random_gate import RandomGate
from opcost_gym.pathways import COST_FORMS
from opcost_gym.sb3.callbacks import BONUS_METRICS

__all__ = ["TrainConfig", "RunError", "train", "load_config", "load_model", "make_env", "ALGOS"]

ALGOS = ("opcost-ppo", "recurrent-ppo")
CONFIG_FILE = "config.json"
MODEL_FILE = "model.zip"
RUN_FILE = "run.json"
_PACKAGES = ("opcost_gym", "gymnasium", "minigrid", "vizdoom", "stable_baselines3", "sb3_contrib", "torch", "numpy")


class RunError(Exception):
    """A run folder that cannot be used as asked."""


@dataclass
class TrainConfig:
    """Every setting of a training run."""

    env_id: str
    """A registered Gymnasium id; non-OpCost ids are wrapped by ``opcost_gym.make``."""
    algo: str = "opcost-ppo"
    """``opcost-ppo`` (two reward streams) or ``recurrent-ppo`` (stock, one scalar reward)."""
    steps: int = 100_000
    """Env steps to train."""
    seed: int = 0
    n_envs: int = 8
    lam: float = 0.0
    """Weight of the operation reward once the bonus is on."""
    bonus_after: float | None = None
    """Mean over ``bonus_window`` episodes of ``bonus_metric`` that switches ``lam`` on; ``None``: on from the start."""
    bonus_metric: str = "success"
    """``success`` (the success rate) or ``return`` (the episode return, for envs without success)."""
    bonus_window: int = 100
    bonus_ramp: int = 0
    """Env steps over which ``lam`` rises once switched on."""
    k: int = 2
    """Cost of observing relative to predicting."""
    asynchronous: bool = False
    """Whether observing takes ``k`` env ticks."""
    cost_form: str = "bonus"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keywords for the env (``progress_reward``, ``size``, ...)."""
    n_steps: int = 64
    batch_size: int = 512
    n_epochs: int = 4
    learning_rate: float = 5e-4
    gamma: float = 0.99
    ent_coef: float = 0.01
    """Entropy weight of the actor (and of the whole policy for ``recurrent-ppo``)."""
    gate_ent_coef: float = 0.05
    """Entropy weight of the gate; at 0.01 the gate settles on observing before the bonus comes on."""
    prediction_coef: float = 0.0
    """Weight of ``OpCostPPO``'s latent-prediction loss (the predictor learns ``phi`` of the next
    observation); 0 trains the predictor through the return only, as the paper does."""
    hidden_size: int = 128
    update_rule: str = "replace"
    checkpoint_every: int = 10_000
    """Env steps between checkpoints; a killed run loses at most this many."""
    random_gate: float | None = None
    """Baseline: ignore the gate and predict with this probability (observational dropout)."""
    curriculum: list[dict[str, Any]] = field(default_factory=list)
    """Stages before the run's env: ``env_kwargs`` overrides (e.g. ``{"n_rooms": 2}``), each trained
    until the mean ``bonus_metric`` of ``bonus_window`` episodes reaches ``curriculum_after``."""
    curriculum_after: float = 0.8
    """The mean ``bonus_metric`` over ``bonus_window`` episodes that ends a curriculum stage."""

    def __post_init__(self):
        if self.env_id not in gym.registry:
            _register_optional_ids()
        if self.env_id not in gym.registry:
            raise ValueError(f"unknown env id {self.env_id!r}; the OpCost ids are {_opcost_ids()}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, actual value: {self.algo!r}")
        if self.cost_form not in COST_FORMS:
            raise ValueError(f"cost_form must be one of {COST_FORMS}, actual value: {self.cost_form!r}")
        for name in ("steps", "n_envs", "n_steps", "batch_size", "n_epochs", "k", "hidden_size", "checkpoint_every",
                     "bonus_window"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, actual value: {getattr(self, name)!r}")
        for name in ("lam", "learning_rate", "gamma", "ent_coef", "gate_ent_coef", "prediction_coef"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, actual value: {value!r}")
        if self.bonus_metric not in BONUS_METRICS:
            raise ValueError(f"bonus_metric must be one of {BONUS_METRICS}, actual value: {self.bonus_metric!r}")
        if self.bonus_metric == "success" and self.bonus_after is not None and not 0 <= self.bonus_after <= 1:
            raise ValueError(f"bonus_after must be a success rate in [0, 1], actual value: {self.bonus_after!r}")
        if self.random_gate is not None and not 0 <= self.random_gate <= 1:
            raise ValueError(f"random_gate must be a probability in [0, 1], actual value: {self.random_gate!r}")
        if self.prediction_coef and (self.algo != "opcost-ppo" or self.update_rule != "replace"):
            raise ValueError("prediction_coef needs algo='opcost-ppo' and update_rule='replace'")
        if not isinstance(self.curriculum, list) or not all(isinstance(stage, dict) for stage in self.curriculum):
            raise ValueError(f"curriculum must be a list of env_kwargs dicts, actual value: {self.curriculum!r}")
        if not isinstance(self.curriculum_after, (int, float)) or not math.isfinite(self.curriculum_after):
            raise ValueError(f"curriculum_after must be a finite number, actual value: {self.curriculum_after!r}")
        if self.bonus_metric == "success" and not 0 <= self.curriculum_after <= 1:
            raise ValueError(f"curriculum_after must be a success rate in [0, 1], actual value: {self.curriculum_after!r}")
        if self.bonus_ramp < 0:
            raise ValueError(f"bonus_ramp must be an integer >= 0, actual value: {self.bonus_ramp!r}")

    def stages(self) -> list["TrainConfig"]:
        """The config of each curriculum stage, then this config without its curriculum."""
        final = dataclasses.replace(self, curriculum=[])
        return [dataclasses.replace(final, env_kwargs={**self.env_kwargs, **stage}) for stage in self.curriculum] + [final]

    def wrapper_kwargs(self) -> dict[str, Any]:
        return {"k": self.k, "asynchronous": self.asynchronous, "cost_form": self.cost_form}

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _opcost_ids() -> list[str]:
    return sorted(i for i, spec in gym.registry.items() if str(spec.entry_point).startswith("opcost_gym"))


def _register_optional_ids() -> None:
    import minigrid  # noqa: F401  (registers the MiniGrid ids)


def make_env(config: TrainConfig, **overrides) -> gym.Env:
    """One env of the run (``overrides`` go to ``opcost_gym.make``, e.g. ``render_mode``)."""
    import opcost_gym

    env = opcost_gym.make(config.env_id, **config.wrapper_kwargs(), **config.env_kwargs, **overrides)
    return env if config.random_gate is None else RandomGate(env, config.random_gate)


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name.replace("_", "-"))
        except metadata.PackageNotFoundError:
            versions[name] = metadata.version(name)
    return versions


def load_config(run: Path) -> TrainConfig:
    """The config of a run folder; ``RunError`` if it is missing or unreadable."""
    path = Path(run) / CONFIG_FILE
    if not path.is_file():
        raise RunError(f"{run} is not a run folder: it has no {CONFIG_FILE}")
    try:
        data = json.loads(path.read_text())["config"]
        return TrainConfig(**data)
    except (ValueError, KeyError, TypeError) as error:
        raise RunError(f"{path} is corrupted: {error}") from error


def _algo_class(name: str):
    from sb3_contrib import RecurrentPPO

    from opcost_gym.sb3 import OpCostPPO

    return OpCostPPO if name == "opcost-ppo" else RecurrentPPO


def load_model(run: Path, device: str = "cpu"):
    """The trained model of a run: ``model.zip``, or the latest checkpoint of an unfinished run."""
    run = Path(run)
    config = load_config(run)
    path = run / MODEL_FILE
    if not path.is_file():
        path = run / CHECKPOINT_DIR / MODEL_FILE
    if not path.is_file():
        raise RunError(f"{run} has no model: neither {MODEL_FILE} nor a checkpoint")
    try:
        return _algo_class(config.algo).load(path, device=device)
    except Exception as error:  # a truncated or foreign zip
        raise RunError(f"{path} is corrupted: {error}") from error


def train(config: TrainConfig | None, out: Path, resume: bool = False, progress_bar: bool = True):
    """Trains ``config`` into the run folder ``out``, or with ``resume`` continues the run there from
    its last checkpoint. Returns the trained model."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat

    from opcost_gym.sb3 import BonusSchedule, OpCostMetrics, OpCostPolicy, StopWhenSolved

    out = Path(out)
    if resume:
        config = load_config(out)
        state_path = out / CHECKPOINT_DIR / STATE_FILE
        if (out / MODEL_FILE).is_file():
            raise RunError(f"{out} has finished training: nothing to resume")
        if not state_path.is_file():
            raise RunError(f"{out} has no checkpoint to resume from")
        try:
            state = json.loads(state_path.read_text())
        except ValueError as error:
            raise RunError(f"{state_path} is corrupted: {error}") from error
    else:
        if out.is_file() or (out.exists() and any(out.iterdir())):
            raise RunError(f"{out} is not an empty folder; choose a new one, or resume a run with --resume")
        out.mkdir(parents=True, exist_ok=True)
        record = {"config": config.to_json(), "versions": package_versions()}
        write_atomic(out / CONFIG_FILE, json.dumps(record, indent=2).encode())
        state = {"num_timesteps": 0, "bonus_switched_at": None}
    state.setdefault("stage", 0)
    state.setdefault("stages_passed_at", [])

    schedule = BonusSchedule(config.lam, after_success=config.bonus_after, window=config.bonus_window,
                             ramp_steps=config.bonus_ramp, metric=config.bonus_metric)
    schedule.switched_at = state["bonus_switched_at"]
    schedule.outcomes.extend(state.get("bonus_outcomes", []))
    checkpoint = Checkpoint(out, config.checkpoint_every, state, schedule)
    metrics = [OpCostMetrics()] if config.algo == "recurrent-ppo" else []
    stages = config.stages()
    model = load_model(out) if resume else None
    first = True
    while True:
        final = state["stage"] == len(stages) - 1
        env = make_vec_env(
            lambda stage=stages[state["stage"]]: make_env(stage),
            n_envs=config.n_envs,
            seed=config.seed + (model.num_timesteps if model else 0),
            monitor_dir=str(out / "monitor" if final else out / "monitor" / f"stage{state['stage']}"),
            monitor_kwargs={"override_existing": not (resume and first)},
        )
        stop = None if final else StopWhenSolved(config.curriculum_after, config.bonus_window, config.bonus_metric)
        if model is None:
            model = _algo_class(config.algo)(OpCostPolicy, env, **_algo_kwargs(config))
        elif resume and first:
            envs_restored = restore(out, env)
            model.set_env(env, force_reset=not envs_restored)
            if stop is not None:
                stop.outcomes.extend(state.get("stage_outcomes", []))
        else:
            model.set_env(env)
        if first:
            csv_name = f"progress_from_{state['num_timesteps']}.csv" if resume else "progress.csv"
            model.set_logger(Logger(str(out), [CSVOutputFormat(str(out / csv_name)),
                                               TensorBoardOutputFormat(str(out / "tb"))]))
        checkpoint.envs, checkpoint.stop = env, stop
        remaining = config.steps - model.num_timesteps
        if remaining > 0:
            model.learn(remaining, callback=[schedule if final else stop, checkpoint] + metrics,
                        reset_num_timesteps=first and not resume, progress_bar=progress_bar)
        env.close()
        if final or not stop.solved:
            break
        state["stage"] += 1
        state["stages_passed_at"].append(model.num_timesteps)
        checkpoint.stop = None
        checkpoint.save(with_envs=False)
        first = False
    model.save(out / MODEL_FILE)
    summary = {"num_timesteps": model.num_timesteps, "train_seconds": checkpoint.train_seconds(),
               "bonus_switched_at": schedule.switched_at}
    if config.curriculum:
        summary.update(stages_passed_at=state["stages_passed_at"], final_stage_reached=final)
    write_atomic(out / RUN_FILE, json.dumps(summary, indent=2).encode())
    return model


def _algo_kwargs(config: TrainConfig) -> dict[str, Any]:
    kwargs = dict(
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        learning_rate=config.learning_rate,
        gamma=config.gamma,
        ent_coef=config.ent_coef,
        seed=config.seed,
        device="cpu",
        policy_kwargs=dict(hidden_size=config.hidden_size, update_rule=config.update_rule),
    )
    if config.algo == "opcost-ppo":
        kwargs.update(gate_ent_coef=config.gate_ent_coef, prediction_coef=config.prediction_coef)
    return kwargs
