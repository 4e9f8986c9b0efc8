"""Training runs: ``train`` a config into a run folder, or resume a killed one exactly.

* ``train``: trains a new run into an empty folder (from scratch, or forked from a solved run), or
  resumes one from its last checkpoint.
* ``load_model``: the trained (or latest checkpointed) model of a run.
* ``use_threads``: torch's thread count for a training or an evaluation beside other work.

A curriculum (``TrainConfig.curriculum``) trains on easier envs first: each stage's ``env_kwargs``
until the agent solves it, then the next, ending on the run's own env, where the bonus schedule runs.
Its ``run.json`` adds ``stages_passed_at`` (the step each stage ended) and ``final_stage_reached``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import ProgressBarCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from opcost_gym.experiment.checkpoint import Checkpoint, restore
from opcost_gym.experiment.config import TrainConfig, make_env
from opcost_gym.experiment.run_folder import RunError, RunFolder
from opcost_gym.pathways import first_predicting
from opcost_gym.sb3 import BonusSchedule, ConstrainedLam, OpCostPolicy, OpCostPPO, StopWhenSolved
from opcost_gym.sb3.callbacks import CONSTRAINTS
from opcost_gym.sb3.gates import ForeseenErrorGate, fit_foreseen_error
from opcost_gym.sb3.policy import training_spaces

__all__ = ["train", "load_model", "use_threads", "TrainingStopped", "ALGO_CLASSES"]

ALGO_CLASSES = {"opcost-ppo": OpCostPPO, "recurrent-ppo": RecurrentPPO}


class TrainingStopped(RunError):
    """Training was stopped by a signal (SIGTERM or Ctrl-C) after writing a checkpoint to resume from."""

    def __init__(self, run: RunFolder, steps: int, signal_number: int):
        super().__init__(f"{run} stopped by {signal.Signals(signal_number).name} at {steps} steps, its checkpoint "
                         f"written: opcost train --resume {run} continues it")
        self.signal_number = signal_number


@contextlib.contextmanager
def _checkpoint_on_signals(checkpoint: Checkpoint) -> Iterator[list[int]]:
    """While training, SIGTERM or a first Ctrl-C asks ``checkpoint`` for a checkpoint at the next
    rollout start and the end of training there (a second Ctrl-C interrupts at once). Yields the list
    that receives the signal's number. Handlers are set from the main thread only."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def handle(signum, frame):
        received.append(signum)
        checkpoint.request_stop()
        signal.signal(signal.SIGINT, signal.default_int_handler)

    previous = {number: signal.signal(number, handle) for number in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield received
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def use_threads(threads: int | None = None) -> int:
    """Sets torch's intra-op threads to ``threads`` or, by default, half the cores left free by other
    work (the cores this process may run on less the 1-minute load average), at least 1, and returns
    the number set. Half, so that two runs started side by side do not oversubscribe the cores: with
    torch's default of one thread per core, two trainings on 2 cores ran about 20x slower."""
    if threads is None:
        free = len(os.sched_getaffinity(0)) - round(os.getloadavg()[0])
        threads = max(1, free // 2)
    elif threads < 1:
        raise ValueError(f"threads must be >= 1, actual value: {threads!r}")
    th.set_num_threads(threads)
    return threads


def load_model(run: Path | RunFolder, device: str = "cpu"):
    """The trained model of a run: ``model.zip``, or the latest checkpoint of an unfinished run; with
    its ``gate.pt`` where a ``ForeseenErrorGate`` chooses its pathways. The policy is built for the
    observation space the run's env declares now, as SB3 wraps it for training (screens channel
    first), so a model saved before an env declared its true bounds gets the encoder those bounds
    choose."""
    run = run if isinstance(run, RunFolder) else RunFolder(run)
    config = run.read_config()
    path = run.trained_model_file()
    env = make_env(config)
    observation_space, _ = training_spaces(env)
    env.close()
    try:
        model = ALGO_CLASSES[config.algo].load(path, device=device, custom_objects={"observation_space": observation_space})
        if config.gate == "foreseen":
            model.set_gate(ForeseenErrorGate.load(run.gate_file), model.predicting_pathway)
    except Exception as error:  # a truncated or foreign zip
        raise RunError(f"{path} is corrupted: {error}") from error
    return model


def _fit_gate(run: RunFolder, config: TrainConfig, model) -> None:
    """Fits a ``ForeseenErrorGate`` for ``model`` at the config's rate, lets it choose the model's
    pathways and saves it in the run folder."""
    env = make_env(config)
    head = fit_foreseen_error(model, env, config.target_prediction, seed=config.seed, target=config.foreseen_target)
    gate = ForeseenErrorGate(head, config.target_prediction)
    model.set_gate(gate, first_predicting(env.get_wrapper_attr("pathways")))
    env.close()
    gate.save(run.gate_file)


def train(config: TrainConfig | None, out: Path, resume: bool = False, progress_bar: bool = True,
          until: int | None = None):
    """Trains ``config`` into the run folder ``out``, or with ``resume`` continues the run there from
    its last checkpoint (``config`` is then read from the folder; ``until`` changes the env steps it
    trains in all, recorded in its ``config.json``; a finished run trains on to ``until`` from its
    last checkpoint, its model and evaluation moved to ``finished_at_<steps>/``). Returns the
    trained model. While it trains, no other process can train in the same folder."""
    run = RunFolder(out)
    source = None  # the solved run a fork starts from
    if not resume:
        if config.fork_from is not None:
            source = _fork_source(config)
        run.create(config)
    with run.training_lock():
        try:
            model = _train(run, config, source, resume, progress_bar, until)
        except RunError:  # bad input or a stop by a signal: the run has not failed
            raise
        except Exception as error:  # the user's env raising, say: the folder says so, the traceback stays
            run.mark_failed(error)
            raise
        run.failed_file.unlink(missing_ok=True)  # a failed run resumed and finished
        return model


def _train(run: RunFolder, config: TrainConfig | None, source, resume: bool, progress_bar: bool, until: int | None):
    if resume:
        config = run.read_config()
        if run.model_file.is_file() and until is not None and until > config.steps:
            if not run.state_file.is_file():
                raise RunError(f"{run} has no checkpoint to train on from")
            run.set_aside_finished()
        state = run.read_state()
        if until is not None:
            if until < state["num_timesteps"]:
                raise RunError(f"until must be at least the {state['num_timesteps']} steps {run} has trained, "
                               f"actual value: {until}")
            run.set_steps(until)
            config = run.read_config()
    else:
        state = {"num_timesteps": 0}
    state.setdefault("stage", 0)
    state.setdefault("stages_passed_at", [])
    state.setdefault("resumed_at", [])
    if resume:
        state["resumed_at"].append(state["num_timesteps"])

    schedule = _schedule(config)
    schedule.load_state(state.get("schedule", {}))
    checkpoint = Checkpoint(run, config.checkpoint_every, state, schedule)
    stages = config.stages()
    model = load_model(run) if resume else None
    resuming = resume
    with _checkpoint_on_signals(checkpoint) as received:
        model, final = _train_stages(run, config, source, stages, state, schedule, checkpoint, model, resuming,
                                     progress_bar)
    if checkpoint.stopped_at is not None:
        raise TrainingStopped(run, checkpoint.stopped_at, received[0])
    checkpoint.save(with_envs=False)  # so that --until can train the finished run on from here
    if config.gate == "foreseen":  # for the actor and predictor as trained
        _fit_gate(run, config, model)
    model.save(run.model_file)
    summary = {"num_timesteps": model.num_timesteps, "steps_asked": config.steps, "train_seconds": checkpoint.train_seconds(),
               "bonus_switched_at": schedule.switched_at, "resumed_at": state["resumed_at"]}
    if config.curriculum:
        summary.update(stages_passed_at=state["stages_passed_at"], final_stage_reached=final)
    run.write_summary(summary)
    return model


def _train_stages(run: RunFolder, config: TrainConfig, source, stages: list[TrainConfig], state: dict[str, Any],
                  schedule: BonusSchedule, checkpoint: Checkpoint, model, resuming: bool, progress_bar: bool):
    """Trains each curriculum stage from the one in ``state`` on, then the run's own env; returns the
    model and whether it reached the final stage."""
    while True:
        final = state["stage"] == len(stages) - 1
        env = _stage_envs(run, stages, state["stage"], seed=config.seed + (model.num_timesteps if model else 0),
                          append=resuming)
        stop = None if final else StopWhenSolved(config.curriculum_after, config.bonus_window, config.bonus_metric)
        if model is None:
            model = ALGO_CLASSES[config.algo](OpCostPolicy, env, **_algo_kwargs(config))
            if source is not None:
                model.policy.load_base(source.policy.state_dict())
            if config.gate == "foreseen":
                _fit_gate(run, config, model)
            if config.gate_start_observe is not None and config.algo == "opcost-ppo":
                model.policy.set_gate_start(model.observing_pathway, config.gate_start_observe)
            model.set_logger(_logger(run, run.progress_file()))
        elif resuming:
            model.set_env(env, force_reset=not restore(run, env, model, checkpoint.metrics))
            model.set_logger(_logger(run, run.progress_file(resumed_at=state["num_timesteps"])))
            if stop is not None:
                stop.outcomes.extend(state.get("stage_outcomes", []))
        else:
            model.set_env(env)
        checkpoint.envs, checkpoint.stop = env, stop
        rollout = model.n_steps * model.n_envs  # learn() trains whole rollouts: the progress bar counts them
        remaining = -(-(config.steps - model.num_timesteps) // rollout) * rollout
        if remaining > 0:
            bar = [ProgressBarCallback()] if progress_bar else []
            try:
                model.learn(remaining, callback=[schedule if final else stop, checkpoint, checkpoint.metrics, *bar],
                            reset_num_timesteps=False)
            finally:  # closed here on an error too: a bar left open prints noise at exit
                for callback in bar:
                    if hasattr(callback, "pbar"):
                        callback.pbar.close()
        env.close()
        if final or not stop.solved:
            break
        state["stage"] += 1
        state["stages_passed_at"].append(model.num_timesteps)
        checkpoint.stop = None
        checkpoint.save(with_envs=False)
        resuming = False
    return model, final


def _fork_source(config: TrainConfig):
    """The model a fork starts from; ``RunError`` unless it is a finished ``lam = 0`` run of the same env
    (or of another id with the same spaces: the synchronous task for its ``-Async`` preset) and
    architecture whose ``eval.json`` shows it solved: success at least ``bonus_after`` (or 0.8),
    or with ``bonus_metric="return"`` (envs without a success flag) a return of at least ``bonus_after``."""
    source = RunFolder(config.fork_from)
    source_config = source.read_config()
    if not source.model_file.is_file():
        raise RunError(f"cannot fork {source}: it has not finished training")
    if source_config.lam != 0 or any(getattr(source_config, name) is not None for name in CONSTRAINTS):
        raise RunError(f"cannot fork {source}: it trained with a trade-off on; fork a lam = 0 run")
    same = ("algo", "hidden_size", "pixel_channels", "pixel_dtype", "update_rule")
    differing = [name for name in same if getattr(source_config, name) != getattr(config, name)]
    if source_config.env_id != config.env_id and _spaces(source_config) != _spaces(config):
        differing.append("env_id and spaces")
    if _without_gate_inputs(source_config.env_kwargs) != _without_gate_inputs(config.env_kwargs):
        differing.append("env_kwargs")
    if differing:
        raise RunError(f"cannot fork {source}: its {', '.join(differing)} differ from this run's")
    if config.bonus_metric == "success":
        metric, threshold = "success", 0.8 if config.bonus_after is None else config.bonus_after
    elif config.bonus_after is None:
        raise RunError(f"cannot fork {source} on the return: give --bonus-after, the evaluation return that counts as solved")
    else:
        metric, threshold = "return_ext", config.bonus_after
    value = source.read_eval().get(metric, {}).get("mean")
    if value is None or value < threshold:
        raise RunError(f"cannot fork {source}: it is not solved ({metric} {value} in its eval.json, below {threshold})")
    return load_model(source)


def _spaces(config: TrainConfig) -> tuple:
    """The observation and action spaces of one env of ``config``."""
    env = make_env(config, random_gate=False)
    spaces = (env.observation_space, env.action_space)
    env.close()
    return spaces


def _without_gate_inputs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The env keywords a fork must share with its base: all but those that only add gate inputs."""
    return {key: value for key, value in env_kwargs.items() if key != "count_since_observed"}


def _schedule(config: TrainConfig) -> BonusSchedule:
    """The paper's bonus schedule, or ``lam`` tuned by dual ascent where the config sets a constraint;
    a fork's is on from the first step."""
    after = None if config.fork_from is not None else config.bonus_after
    common = dict(after_success=after, window=config.bonus_window, metric=config.bonus_metric)
    if config.gate == "foreseen":  # its rate is set by its threshold, not by lam
        return BonusSchedule(0.0, **common)
    constraints = {name: getattr(config, name) for name in CONSTRAINTS if getattr(config, name) is not None}
    if constraints:
        return ConstrainedLam(**constraints, lam_lr=config.lam_lr, lam_kp=config.lam_kp, lam=config.lam,
                              ramp_steps=config.bonus_ramp, two_sided=config.two_sided, **common)
    return BonusSchedule(config.lam, ramp_steps=config.bonus_ramp, **common)


def _stage_envs(run: RunFolder, stages: list[TrainConfig], stage: int, seed: int, append: bool) -> VecEnv:
    """The vector env of a curriculum stage (the last is the run's own env), logging to its monitor
    folder; ``append`` continues the monitor files of a killed run."""
    final = stage == len(stages) - 1
    return make_vec_env(
        lambda: make_env(stages[stage]),
        n_envs=stages[stage].n_envs,
        seed=seed,
        monitor_dir=str(run.stage_monitor_dir(stage, final)),
        monitor_kwargs={"override_existing": not append},
        vec_env_cls=SubprocVecEnv if stages[stage].subprocess_envs else DummyVecEnv,
    )


def _logger(run: RunFolder, progress: Path) -> Logger:
    return Logger(str(run.path), [CSVOutputFormat(str(progress)), TensorBoardOutputFormat(str(run.tensorboard_dir))])


def _algo_kwargs(config: TrainConfig) -> dict[str, Any]:
    kwargs = dict(
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        learning_rate=LinearSchedule(config.learning_rate, 0.0, 1.0) if config.anneal_lr else config.learning_rate,
        gamma=config.gamma,
        ent_coef=config.ent_coef,
        seed=config.seed,
        device="cpu",
        policy_kwargs=dict(hidden_size=config.hidden_size, update_rule=config.update_rule,
                           prediction_horizon=config.prediction_horizon, detach_critics=config.detach_critics,
                           gate_reads_foreseen_error=config.gate_reads_foreseen_error,
                           encoder_kwargs={"pixel_channels": tuple(config.pixel_channels),
                                           "pixel_dtype": config.pixel_dtype}),
    )
    if config.algo == "opcost-ppo":
        kwargs.update(gate_ent_coef=config.gate_ent_coef, hold_gate=config.hold_gate,
                      prediction_coef=config.prediction_coef, sequence_length=config.sequence_length,
                      train_only_gate=config.train_only_gate)
    return kwargs
