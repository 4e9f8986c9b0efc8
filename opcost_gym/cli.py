"""The ``opcost`` command line: train, eval, plot, sweep and demo, over ``opcost_gym.experiment``.

``train`` and ``sweep`` take every ``TrainConfig`` field as an option (``--n-steps``,
``--curriculum '[{"n_rooms": 2}]'``, ...), with the field's default and its docstring as help.
Bad input (an option out of range, a missing or used run folder) ends with ``error: <message>``,
naming the flags the user typed, and exit status 2; any other error keeps its traceback.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import os
import re
import time
import typing
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Optional

import click
import typer
import typer.core

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # click's plain help: option names are never cut
)

DEMO_ENV = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"
DEMO_FORKS = {"target_prediction0.5": {"target_prediction": 0.5}, "min_success0.9": {"min_success": 0.9}}
JSON_FIELDS = {"env_kwargs": dict, "curriculum": list, "pixel_channels": list, "random_pathways": (list, type(None)),
               "pathway_energies": (dict, type(None))}
WORDS = {"pathway_energies": ("measured",)}  # what a JSON field also takes as a bare word
FLAGS = {"fork_from": "--from"}
RUN_PANEL, RESEARCH_PANEL = "The run", "Research"
PANELS = {  # the train options by panel; a field in none is research
    RUN_PANEL: ("steps", "seed", "n_envs", "fork_from", "env_kwargs", "checkpoint_every", "subprocess_envs"),
    "The trade-off": ("lam", "target_prediction", "min_success", "min_return", "cost_form", "k", "asynchronous",
                      "bonus_after", "bonus_metric", "bonus_window", "bonus_ramp", "lam_lr", "lam_kp", "hold_gate",
                      "random_gate", "random_gate_periodic", "random_pathways", "gate"),
    "The model": ("algo", "n_steps", "batch_size", "n_epochs", "learning_rate", "anneal_lr", "gamma", "ent_coef",
                  "gate_ent_coef", "prediction_coef", "hidden_size", "pixel_channels", "pixel_dtype", "sequence_length"),
}


class Backend(str, Enum):
    local = "local"
    ray = "ray"


class VideoFormat(str, Enum):
    mp4 = "mp4"
    gif = "gif"


def _fail(message: str) -> None:
    typer.echo(f"error: {_as_flags(message)}", err=True)
    raise typer.Exit(2)


def _guard(action: Callable[[], Any], bad_input: tuple[type[Exception], ...] = ()):
    """Runs ``action``; a ``RunError`` (or one of ``bad_input``) becomes a one-line error and exit 2,
    and training stopped by a signal a line and the signal's exit status, 128 + its number."""
    from opcost_gym.experiment import RunError
    from opcost_gym.experiment.training import TrainingStopped

    try:
        return action()
    except TrainingStopped as stopped:
        typer.echo(str(stopped), err=True)
        raise typer.Exit(128 + stopped.signal_number) from None
    except (RunError, *bad_input) as error:
        _fail(str(error))


def _plain(text: str) -> str:
    """A docstring as help: a ``literal`` as plain text, or as its flag where it names a field."""
    return _as_flags(re.sub(r"``(.+?)``", lambda match: _flag(match.group(1)) if match.group(1) in _field_names()
                            else match.group(1), text))


@functools.cache
def _field_names() -> tuple[str, ...]:
    from opcost_gym.experiment import TrainConfig

    return tuple(sorted((f.name for f in dataclasses.fields(TrainConfig) if f.name != "env_id"), key=len, reverse=True))


def _flag(name: str) -> str:
    return FLAGS.get(name, "--" + name.replace("_", "-"))


def _as_flags(message: str) -> str:
    """``message`` with the ``TrainConfig`` field names it holds written as their flags
    (``--target-prediction``): those with an underscore anywhere, a one-word one (``steps``) where it
    starts the message."""
    names = [name for name in _field_names() if "_" in name]
    message = re.sub(r"(?<![\w-])(" + "|".join(names) + r")(?![\w-])", lambda match: _flag(match.group(1)), message)
    first = message.split(" ", 1)[0]
    return _flag(first) + message[len(first):] if first in _field_names() else message


def _panel(name: str) -> str:
    return next((panel for panel, names in PANELS.items() if name in names), RESEARCH_PANEL)


class GroupedCommand(typer.core.TyperCommand):
    """A command whose ``--help`` lists its options in their panels (``rich_help_panel``), in plain text."""

    def format_options(self, ctx, formatter) -> None:
        groups: dict[str, list[tuple[str, str]]] = {}
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is not None and not isinstance(param, click.Argument):
                panel = getattr(param, "rich_help_panel", None) or ("Options" if param.name == "help" else RUN_PANEL)
                groups.setdefault(panel, []).append(record)
        for panel in [*PANELS, RESEARCH_PANEL, "Options"]:
            if panel in groups:
                with formatter.section(panel):
                    formatter.write_dl(groups[panel])


def _config_fields(exclude: tuple[str, ...]) -> list[dataclasses.Field]:
    from opcost_gym.experiment import TrainConfig

    return [f for f in dataclasses.fields(TrainConfig) if f.name != "env_id" and f.name not in exclude]


def _field_default(f: dataclasses.Field) -> Any:
    """A ``TrainConfig`` field's default, as its option takes it (JSON for the dict and list fields)."""
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    return json.dumps(default) if f.name in JSON_FIELDS else default


def _config_parameters(exclude: tuple[str, ...]) -> list[inspect.Parameter]:
    """A keyword option per ``TrainConfig`` field, JSON for the dict and list fields."""
    from opcost_gym.experiment import TrainConfig
    from opcost_gym.experiment.config import field_help

    types = typing.get_type_hints(TrainConfig)
    parameters = []
    for f in _config_fields(exclude):
        default = _field_default(f)
        annotation = str if f.name in JSON_FIELDS else types[f.name]
        help_text = _plain(field_help()[f.name]) + (" (JSON)" if f.name in JSON_FIELDS else "")
        flags = [FLAGS[f.name]] if f.name in FLAGS else []
        option = typer.Option(default, *flags, help=help_text, rich_help_panel=_panel(f.name))
        parameters.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation,
                                            default=option))
    return parameters


def with_config_options(*exclude: str):
    """Gives a command every ``TrainConfig`` field but ``env_id`` and ``exclude`` as an option; the
    command receives them in its ``**options``."""

    def decorate(command):
        signature = inspect.signature(command)
        own = [p for p in signature.parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
        command.__signature__ = signature.replace(parameters=own + _config_parameters(exclude))
        return command

    return decorate


def _config(env_id: str, **options):
    """A ``TrainConfig`` from the command's options; ``ValueError`` for bad ones."""
    from opcost_gym.experiment import TrainConfig

    for name, kind in JSON_FIELDS.items():
        if name in options and options[name] in WORDS.get(name, ()):
            continue
        if name in options:
            text = options[name]
            try:
                options[name] = json.loads(text)
                parsed = isinstance(options[name], kind)
            except ValueError:
                parsed = False
            if not parsed:
                first = kind[0] if isinstance(kind, tuple) else kind
                words = "".join(f" or {word!r}" for word in WORDS.get(name, ()))
                raise ValueError(f"{_flag(name)} must be a JSON {'object' if first is dict else 'list'}{words}, "
                                 f"actual value: {text!r}")
    return TrainConfig(env_id=env_id, **options)


def _checked_config(env_id: str, **options):
    """``_config``, and one env of each of its stages made and closed, so that env keywords the env does
    not take fail here, before a run folder is made."""
    from opcost_gym.experiment.config import check_envs

    config = _config(env_id, **options)
    check_envs(config)
    return config


def _given_options(**options) -> list[str]:
    """The ``train`` options given a value other than their default, as flags."""
    defaults = {f.name: _field_default(f) for f in _config_fields(())}
    defaults.update(env_id=None, out=None)
    given = []
    for name, value in options.items():
        if value != defaults[name]:
            given.append("ENV_ID" if name == "env_id" else FLAGS.get(name, "--" + name.replace("_", "-")))
    return given


def _print_eval(report: dict, run: Path) -> None:
    parts = [f"{report['episodes']} episodes"]
    for key, label in (("success", "success"), ("return_ext", "return"), ("prediction_rate", "prediction rate"),
                       ("energy", "energy")):
        if key in report:
            value = report[key]
            parts.append(f"{label} {value['mean']:.3f} [{value['low']:.3f}, {value['high']:.3f}]")
    typer.echo(f"{run}: " + ", ".join(parts))


def _print_version(value: bool) -> None:
    if value:
        from opcost_gym import __version__

        typer.echo(f"opcost_gym {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                       help="print the version and exit")):
    """Train, evaluate and plot agents that pay for what they perceive."""


@app.command(cls=GroupedCommand)
@with_config_options()
def train(
    env_id: Optional[str] = typer.Argument(None, help="registered env id (not needed with --resume)"),
    out: Optional[Path] = typer.Option(None, help="run folder (default: runs/ENV__ALGO__lamL__seedS__TIME, "
                                       "a module:EnvId as module.EnvId)", rich_help_panel=RUN_PANEL),
    resume: Optional[Path] = typer.Option(None, help="continue this killed run from its last checkpoint",
                                          rich_help_panel=RUN_PANEL),
    until: Optional[int] = typer.Option(None, min=1, help="with --resume: the env steps to train in all, "
                                        "instead of the run's own (recorded in its config.json); a finished "
                                        "run trains on from its last checkpoint, its model and evaluation "
                                        "moved to finished_at_<steps>/", rich_help_panel=RUN_PANEL),
    threads: Optional[int] = typer.Option(None, min=1, help="torch threads (default: half the cores left free by other work)",
                                          rich_help_panel=RUN_PANEL),
    **options,
):
    """Train an agent into a run folder, with a progress bar and checkpoints."""
    from opcost_gym.experiment import train as train_run
    from opcost_gym.experiment import use_threads

    use_threads(threads)

    if resume is not None:
        given = _given_options(env_id=env_id, out=out, **options)
        if given:
            _fail(f"--resume continues a run with the settings in its config.json; drop {', '.join(given)} "
                  "(only --until and --threads apply), or train a new run")
        _guard(lambda: train_run(None, resume, resume=True, until=until))
        typer.echo(f"resumed and finished {resume}")
        return
    if env_id is None:
        _fail("ENV_ID is needed unless --resume RUN is given")
    if until is not None:
        _fail("--until needs --resume RUN; a new run trains --steps")
    config = _guard(lambda: _checked_config(env_id, **options), bad_input=(ValueError, TypeError))
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = env_id.replace(":", ".")  # scp, rsync and Windows read a colon as a host or a drive
    out = out or Path("runs") / f"{name}__{config.algo}__lam{config.lam:g}__seed{config.seed}__{stamp}"
    rollout = config.n_envs * config.n_steps
    if options["steps"] is not None and config.steps % rollout:  # the recipe's defaults round too, quietly
        typer.echo(f"note: --steps {config.steps} trains whole rollouts of --n-envs {config.n_envs} x --n-steps "
                   f"{config.n_steps} = {rollout} steps: {-(-config.steps // rollout) * rollout} steps "
                   "(run.json records both)", err=True)
    _guard(lambda: train_run(config, out))
    typer.echo(f"trained {out}")


@app.command("eval")
def eval_command(
    run: Path = typer.Argument(..., help="run folder"),
    episodes: int = typer.Option(100, min=1, help="episodes to play"),
    seed: Optional[int] = typer.Option(None, help="episode i is reset with seed + i (default: 10000, seeds training does not use)"),
    deterministic: bool = typer.Option(False, "--deterministic", help="take each head's likeliest action instead of sampling"),
    video: int = typer.Option(0, min=0, help="write the first N episodes to RUN/episodes.mp4 (.gif without ffmpeg)"),
    video_format: VideoFormat = typer.Option(VideoFormat.mp4, help="mp4, or gif (for a README)"),
    threads: Optional[int] = typer.Option(None, min=1, help="torch threads (default: half the cores left free by other work)"),
):
    """Evaluate a run into eval.json (95% intervals) and per-step traces."""
    from opcost_gym.experiment import RunFolder, evaluate, use_threads

    use_threads(threads)

    if video > episodes:
        _fail(f"--video must be at most --episodes ({episodes}), actual value: {video}")
    from opcost_gym.experiment.evaluation import EVAL_SEED

    report = _guard(lambda: evaluate(run, episodes=episodes, seed=EVAL_SEED if seed is None else seed, deterministic=deterministic, video=video,
                                     video_format=video_format.value))
    _print_eval(report, run)
    if video:
        stem = RunFolder(run).video_stem
        typer.echo(f"video: {next(p for p in (stem.with_suffix('.mp4'), stem.with_suffix('.gif')) if p.is_file())}")


@app.command()
def plot(
    runs: list[Path] = typer.Argument(..., help="run folders"),
    out: Optional[Path] = typer.Option(None, help="figure folder (default for one run: RUN/figures)"),
):
    """Draw the paper's figures from run folders and their traces."""
    from opcost_gym.experiment import plot_runs

    if out is None and len(runs) > 1:
        _fail("--out is needed for several runs: their figures are drawn together")
    written, notes = _guard(lambda: plot_runs(runs, out or runs[0] / "figures"))
    for note in notes:
        typer.echo(f"note: {note}")
    for path in written:
        typer.echo(f"wrote {path}")


@app.command("frontier")
def frontier_command(
    runs: list[Path] = typer.Argument(..., help="evaluated run folders, one per seed (bases, or forks of one setting)"),
    out: Path = typer.Option(..., help="frontier folder (a stopped frontier picks up where it was)"),
    rate: Optional[list[float]] = typer.Option(None, help="a prediction rate for every gate; repeat for several "
                                               "(default: 0.25, 0.5, 0.75 and 0.9)"),
    gate: Optional[list[str]] = typer.Option(None, help="a reference gate: coin, periodic, foreseen, hindsight-kl, "
                                             "hindsight-latent, learned-ranked (a fork's own gate head, thresholded), "
                                             "expected-kl, foreseen-expected, lookahead, lookahead-own or "
                                             "foreseen-lookahead (these five copy the env on every step, the foreseen "
                                             "ones while fitting); repeat for several (default: the first five)"),
    learned: list[str] = typer.Option([], help="NAME=DIR,DIR: a line of learned-gate forks, each DIR a setting's "
                                      "evaluated seed runs; repeat for several lines"),
    episodes: int = typer.Option(100, min=1, help="episodes per gate, rate and run"),
    seed: Optional[int] = typer.Option(None, help="episode i is reset with seed + i (default: as opcost eval)"),
    title: str = typer.Option("", help="the figure's title"),
    fit_episodes: int = typer.Option(100, min=1, help="episodes of each round that fits a foreseen-error gate's head"),
    fit_rounds: int = typer.Option(2, min=1, help="rounds that fit a foreseen-error gate's head, each under its own choices"),
    own_rate: bool = typer.Option(False, "--own-rate", help="play each gate at each run's own prediction rate too "
                                  "(over all steps of its eval.json), the fair rate for a fork; alone, at that rate only"),
    threads: Optional[int] = typer.Option(None, min=1, help="torch threads (default: half the cores left free by other work)"),
):
    """Play the reference gates (coin, periodic, foreseen error, hindsight) at each rate on the runs'
    models, on the same episodes, and tabulate and draw success against prediction rate."""
    from opcost_gym.experiment import use_threads
    from opcost_gym.experiment.frontier import DEFAULT_RATES, gate_frontier
    from opcost_gym.sb3.gates import DEFAULT_GATES

    use_threads(threads)
    lines = {}
    for text in learned:
        name, _, folders = text.partition("=")
        if not name or not folders:
            _fail(f"--learned must be NAME=DIR[,DIR...], actual value: {text!r}")
        lines[name] = [Path(folder) for folder in folders.split(",")]
    from opcost_gym.experiment.evaluation import EVAL_SEED

    rates = rate or (() if own_rate else DEFAULT_RATES)
    _guard(lambda: gate_frontier(runs, out, rates=rates, gates=gate or DEFAULT_GATES, episodes=episodes,
                                 seed=EVAL_SEED if seed is None else seed, learned=lines, title=title,
                                 fit_episodes=fit_episodes, fit_rounds=fit_rounds, at_own_rate=own_rate),
           bad_input=(ValueError,))
    typer.echo((out / "frontier.md").read_text())
    typer.echo(f"wrote {out / 'frontier.md'}, {out / 'frontier.json'} and {out / 'frontier.png'}")


@app.command(cls=GroupedCommand)
@with_config_options("lam")
def sweep(
    env_id: str = typer.Argument(..., help="registered env id"),
    lam: list[float] = typer.Option(..., help="a lam to train; repeat for several"),
    seeds: int = typer.Option(1, min=1, help="seeds per lam, from --seed on"),
    episodes: int = typer.Option(100, min=1, help="evaluation episodes per run"),
    backend: Backend = typer.Option(Backend.local, help="local (processes sized to the cores) or ray"),
    address: Optional[str] = typer.Option(None, help="with --backend ray: the cluster to join (host:port)"),
    out: Path = typer.Option(Path("sweeps/latest"), help="sweep folder; run again to skip finished jobs"),
    workers: Optional[int] = typer.Option(None, min=1, help="local jobs at a time (default: one per core)"),
    **options,
):
    """Train and evaluate every lam and seed, then tabulate them (sweep.csv, sweep.md)."""
    from opcost_gym.experiment import sweep as run_sweep

    base = _guard(lambda: _checked_config(env_id, **options), bad_input=(ValueError, TypeError))
    for value in lam:  # the sweep's own option, checked as --lam of train is
        _guard(lambda: dataclasses.replace(base, lam=value), bad_input=(ValueError,))
    if address is not None and backend is not Backend.ray:
        _fail("--address needs --backend ray")
    _guard(lambda: run_sweep(base, lam, seeds, out, episodes=episodes, backend=backend.value, workers=workers,
                             address=address))
    typer.echo((out / "sweep.md").read_text())
    typer.echo(f"wrote {out / 'sweep.csv'} and {out / 'sweep.md'}")


@app.command()
def demo(
    base_steps: int = typer.Option(150_000, min=1, help="env steps of the lam = 0 base run"),
    fork_steps: int = typer.Option(300_000, min=1, help="env steps of each trade-off forked from it, its step size "
                                   "annealed to 0 over them (the recipe of benchmarks/RESULTS.md)"),
    episodes: int = typer.Option(50, min=1, help="evaluation episodes per run"),
    solved_at: float = typer.Option(0.8, min=0.0, max=1.0, help="evaluation success the base needs to be forked"),
    out: Path = typer.Option(Path("runs/demo"), help="demo folder (replaced if it holds an earlier demo)"),
):
    """Train a lam = 0 base on Dynamic-Obstacles, fork two trade-offs set directly from it (a
    prediction budget of 0.5, and a success floor of 0.9) side by side, evaluate them and plot."""
    import shutil

    from opcost_gym.experiment import RunFolder, TrainConfig, evaluate, plot_runs, run_jobs, use_threads
    from opcost_gym.experiment import train as train_run
    from opcost_gym.experiment.sweep import aggregate

    base = TrainConfig(DEMO_ENV, steps=base_steps, n_envs=16, bonus_after=0.9)
    forks = {name: TrainConfig(DEMO_ENV, steps=fork_steps, n_envs=16, bonus_after=solved_at, anneal_lr=True,
                               fork_from=str(out / "base"), **constraint)
             for name, constraint in DEMO_FORKS.items()}
    runs = [out / "base", *(out / name for name in forks)]
    demo_files = {run.name for run in runs} | {"figures", "demo.md", "demo.json"}
    if out.is_dir() and {path.name for path in out.iterdir()} <= demo_files:
        shutil.rmtree(out)  # an earlier demo, finished or not
    typer.echo(f"demo: {DEMO_ENV}; a lam = 0 base ({base_steps} steps), then forked from it for {fork_steps} steps "
               f"each: {', '.join(DEMO_FORKS)}; 2 to 5 minutes on 2 cores")
    start = time.perf_counter()
    use_threads()
    typer.echo("the base:")
    _guard(lambda: (train_run(base, runs[0]), evaluate(runs[0], episodes=episodes)))  # with train's progress bar
    typer.echo("the two forks, side by side:")
    _guard(lambda: run_jobs({out / name: config for name, config in forks.items()}, episodes=episodes, workers=2))
    written, _ = plot_runs(runs, out / "figures")
    rows = []
    for run in runs:
        units = RunFolder(run).read_eval()["energy_units"]
        rows += [{"run": run.name, **row, **{f"{unit}_per_success": units[unit]["per_success"] for unit in units}}
                 for row in aggregate([run])]
    lines = ["| run | success | prediction rate | energy per successful episode | against the base | "
             "measured compute per successful episode, in predictor steps | against the base |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        cells = [row["run"], f"{row['success_mean']:.2f}", f"{row['prediction_rate_mean']:.2f}"]
        for unit in ("report", "measured"):
            value, base_value = row[f"{unit}_per_success"], rows[0][f"{unit}_per_success"]
            cells.append("n/a" if value is None else f"{value:.1f}")
            cells.append("n/a" if value is None or not base_value else f"{value / base_value:.2f}x")
        lines.append("| " + " | ".join(cells) + " |")
    (out / "demo.md").write_text("\n".join(lines) + "\n")
    (out / "demo.json").write_text(json.dumps({"rows": rows, "seconds": time.perf_counter() - start}, indent=2))
    typer.echo("\n".join(lines))
    for path in written:
        typer.echo(f"figure: {path}")
    typer.echo(f"done in {time.perf_counter() - start:.0f} s")


def main() -> None:
    """The ``opcost`` script: every usage error, as every bad input, is one line and exit status 2."""
    import sys

    args = sys.argv[1:] or ["--help"]
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())  # as `python -m` does: a module:EnvId of the working directory imports
    try:
        code = app(args, standalone_mode=False)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        sys.exit(130)
    except typer.TyperException as error:  # click's usage errors: a bad option value, an unknown option
        typer.echo(f"error: {error.format_message()}", err=True)
        sys.exit(2)
    sys.exit(code or 0)


if __name__ == "__main__":
    main()
