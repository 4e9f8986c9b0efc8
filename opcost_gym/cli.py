"""The ``opcost`` command line: train, eval, plot, sweep and demo."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Train, evaluate and plot agents that pay for what they perceive.",
)

DEMO_ENV = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"
DEMO_LAMS = (0.0, 0.015)


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _guard(action):
    """Runs ``action``; a bad input or run folder becomes a one-line error and exit status 2."""
    from opcost_gym.training import RunError

    try:
        return action()
    except (ValueError, TypeError, RunError) as error:
        _fail(str(error))


def _config(env_id: str, hp: list[str] = (), **options):
    """A ``TrainConfig`` from the options, ``--env-kwargs`` JSON and ``--hp KEY=VALUE`` overrides."""
    import dataclasses

    from opcost_gym.training import TrainConfig

    env_kwargs = options.pop("env_kwargs")
    try:
        env_kwargs = json.loads(env_kwargs)
    except ValueError:
        env_kwargs = None
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, actual value: {options.get('env_kwargs', env_kwargs)!r}")
    fields = {field.name for field in dataclasses.fields(TrainConfig)}
    for item in hp:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"--hp takes KEY=VALUE with KEY a TrainConfig field {sorted(fields)}, actual value: {item!r}")
        try:
            options[key] = json.loads(text)
        except ValueError:
            options[key] = text
    return TrainConfig(**{"env_id": env_id, "env_kwargs": env_kwargs, **options})


def _print_eval(report: dict, run: Path) -> None:
    parts = [f"{report['episodes']} episodes"]
    for key, label in (("success", "success"), ("return_ext", "return"), ("prediction_rate", "prediction rate"),
                       ("energy", "energy")):
        if key in report:
            value = report[key]
            parts.append(f"{label} {value['mean']:.3f} [{value['low']:.3f}, {value['high']:.3f}]")
    typer.echo(f"{run}: " + ", ".join(parts))


# Options shared by train, sweep and demo.
ALGO = typer.Option("opcost-ppo", help="opcost-ppo (two reward streams) or recurrent-ppo (one scalar reward)")
STEPS = typer.Option(100_000, help="env steps to train")
N_ENVS = typer.Option(8, help="parallel envs")
BONUS_AFTER = typer.Option(None, help="success rate that switches lam on (default: on from the start)")
K = typer.Option(2, help="cost of observing relative to predicting")
ASYNC = typer.Option(False, "--asynchronous", help="observing takes k env ticks")
COST_FORM = typer.Option("bonus", help="bonus or penalty")
ENV_KWARGS = typer.Option("{}", help='env keywords as JSON, e.g. \'{"progress_reward": 0}\'')
CHECKPOINT_EVERY = typer.Option(10_000, help="env steps between checkpoints")
HP = typer.Option([], help="any other training setting, KEY=VALUE (n_steps, batch_size, learning_rate, hidden_size, ...)")


@app.command()
def train(
    env_id: Optional[str] = typer.Argument(None, help="registered env id (not needed with --resume)"),
    algo: str = ALGO,
    lam: float = typer.Option(0.0, help="weight of the operation reward once the bonus is on"),
    bonus_after: Optional[float] = BONUS_AFTER,
    steps: int = STEPS,
    seed: int = typer.Option(0),
    n_envs: int = N_ENVS,
    k: int = K,
    asynchronous: bool = ASYNC,
    cost_form: str = COST_FORM,
    env_kwargs: str = ENV_KWARGS,
    checkpoint_every: int = CHECKPOINT_EVERY,
    hp: list[str] = HP,
    out: Optional[Path] = typer.Option(None, help="run folder (default: runs/ENV__ALGO__lamL__seedS__TIME)"),
    resume: Optional[Path] = typer.Option(None, help="continue this killed run from its last checkpoint"),
):
    """Train an agent into a run folder, with a progress bar and checkpoints."""
    from opcost_gym.training import train as train_run

    if resume is not None:
        _guard(lambda: train_run(None, resume, resume=True))
        typer.echo(f"resumed and finished {resume}")
        return
    if env_id is None:
        _fail("ENV_ID is needed unless --resume RUN is given")
    config = _guard(lambda: _config(env_id, algo=algo, lam=lam, bonus_after=bonus_after, steps=steps, seed=seed,
                                    n_envs=n_envs, k=k, asynchronous=asynchronous, cost_form=cost_form,
                                    env_kwargs=env_kwargs, checkpoint_every=checkpoint_every, hp=hp))
    out = out or Path("runs") / f"{env_id}__{algo}__lam{lam:g}__seed{seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    _guard(lambda: train_run(config, out))
    typer.echo(f"trained {out}")


@app.command("eval")
def eval_command(
    run: Path = typer.Argument(..., help="run folder"),
    episodes: int = typer.Option(100),
    seed: int = typer.Option(10_000, help="episode i is reset with seed + i"),
    deterministic: bool = typer.Option(False, "--deterministic", help="take each head's likeliest action instead of sampling"),
):
    """Evaluate a run into eval.json (95% intervals) and per-step traces."""
    from opcost_gym.evaluation import evaluate

    report = _guard(lambda: evaluate(run, episodes=episodes, seed=seed, deterministic=deterministic))
    _print_eval(report, run)


@app.command()
def plot(
    runs: list[Path] = typer.Argument(..., help="run folders"),
    out: Optional[Path] = typer.Option(None, help="figure folder (default: RUN/figures of the first run)"),
):
    """Draw the paper's figures from run folders and their traces."""
    from opcost_gym.plots import plot_runs

    written, notes = _guard(lambda: plot_runs(runs, out or runs[0] / "figures"))
    for note in notes:
        typer.echo(f"note: {note}")
    for path in written:
        typer.echo(f"wrote {path}")


@app.command()
def sweep(
    env_id: str = typer.Argument(..., help="registered env id"),
    lam: list[float] = typer.Option(..., help="a lam to train; repeat for several"),
    seeds: int = typer.Option(1, help="seeds per lam"),
    algo: str = ALGO,
    bonus_after: Optional[float] = BONUS_AFTER,
    steps: int = STEPS,
    n_envs: int = N_ENVS,
    k: int = K,
    asynchronous: bool = ASYNC,
    cost_form: str = COST_FORM,
    env_kwargs: str = ENV_KWARGS,
    hp: list[str] = HP,
    episodes: int = typer.Option(100, help="evaluation episodes per run"),
    backend: str = typer.Option("local", help="local (processes sized to the cores) or ray"),
    out: Path = typer.Option(Path("sweeps/latest"), help="sweep folder"),
):
    """Train and evaluate every lam and seed, then tabulate them (sweep.csv, sweep.md)."""
    from opcost_gym.sweep import sweep as run_sweep

    base = _guard(lambda: _config(env_id, algo=algo, bonus_after=bonus_after, steps=steps, n_envs=n_envs, k=k,
                                  asynchronous=asynchronous, cost_form=cost_form, env_kwargs=env_kwargs, hp=hp))
    _guard(lambda: run_sweep(base, lam, seeds, out, episodes=episodes, backend=backend))
    typer.echo((out / "sweep.md").read_text())
    typer.echo(f"wrote {out / 'sweep.csv'} and {out / 'sweep.md'}")


@app.command()
def demo(
    steps: int = typer.Option(120_000, help="env steps per run"),
    episodes: int = typer.Option(50, help="evaluation episodes per run"),
    out: Path = typer.Option(Path("runs/demo"), help="demo folder (replaced if it holds an earlier demo)"),
):
    """Train lam = 0 and lam = 0.015 on Dynamic-Obstacles side by side, evaluate them and plot."""
    import dataclasses
    import shutil

    from opcost_gym.plots import plot_runs
    from opcost_gym.sweep import run_name
    from opcost_gym.sweep import sweep as run_sweep

    base = _guard(lambda: _config(DEMO_ENV, steps=steps, bonus_after=0.8, n_envs=16, env_kwargs="{}"))
    runs = [out / run_name(dataclasses.replace(base, lam=lam)) for lam in DEMO_LAMS]
    demo_files = {run.name for run in runs} | {"figures", "sweep.csv", "sweep.md", "demo.json"}
    if out.is_dir() and {path.name for path in out.iterdir()} <= demo_files:
        shutil.rmtree(out)  # an earlier demo, finished or not
    typer.echo(f"demo: {DEMO_ENV}, lam {DEMO_LAMS}, {steps} steps each, bonus on at success 0.8; about 4 minutes on 2 cores")
    start = time.perf_counter()
    rows = _guard(lambda: run_sweep(base, list(DEMO_LAMS), 1, out, episodes=episodes))
    written, _ = plot_runs(runs, out / "figures")
    (out / "demo.json").write_text(json.dumps({"rows": rows, "seconds": time.perf_counter() - start}, indent=2))
    typer.echo((out / "sweep.md").read_text())
    for path in written:
        typer.echo(f"figure: {path}")
    typer.echo(f"done in {time.perf_counter() - start:.0f} s")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
