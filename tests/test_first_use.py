"""What a new user types first: continuous actions and small images as they are, run folders that
say what happened to them, and help and messages in the flags the user typed."""

import json
import subprocess
import sys
from pathlib import Path

import click
import gymnasium as gym
import matplotlib
import numpy as np
import pytest
import torch as th
import typer
from minigrid.wrappers import ImgObsWrapper
from stable_baselines3 import SAC
from typer.testing import CliRunner

import opcost_gym
from opcost_gym import OpCostWrapper
from opcost_gym.cli import PANELS, RUN_PANEL, app
from opcost_gym.experiment import RunError, RunFolder, TrainConfig, evaluate
from opcost_gym.experiment.frontier import gate_frontier
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
from opcost_gym.sb3.torch_layers import GRID_MIN_SIDE
from tests import envs  # noqa: F401  (registers OpCostTest-Space-v0)

REPO = Path(__file__).resolve().parents[1]
ENV = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"
TINY = ["--n-envs", "2", "--n-steps", "16", "--hidden-size", "16", "--batch-size", "32"]
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_the_bare_command_is_the_recipe():
    base = TrainConfig(ENV)
    assert (base.steps, base.n_envs, base.anneal_lr) == (150_000, 16, False)
    fork = TrainConfig(ENV, fork_from="runs/base", target_prediction=0.5)
    assert (fork.steps, fork.anneal_lr, fork.cost_form) == (300_000, True, "charge")
    assert TrainConfig(ENV, fork_from="runs/base", anneal_lr=False, steps=50_000).anneal_lr is False


def test_continuous_control_trains_as_it_is(tmp_path):
    result = invoke("train", "Pendulum-v1", "--steps", 2048, "--out", tmp_path / "pendulum")
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "pendulum" / "run.json").read_text())["num_timesteps"] == 2048
    env = opcost_gym.make("Pendulum-v1")
    assert isinstance(env.action_space, gym.spaces.Box) and env.action_space.shape == (2,)
    model = SAC("MultiInputPolicy", env, learning_starts=16, batch_size=16, seed=0)
    model.learn(64)
    assert model.num_timesteps == 64
    model = OpCostPPO(OpCostPolicy, opcost_gym.make("MountainCarContinuous-v0"), n_steps=32, batch_size=32, seed=0)
    model.learn(32)
    assert model.num_timesteps == 32


def test_a_small_image_gets_an_encoder_that_fits_it():
    env = OpCostWrapper(ImgObsWrapper(gym.make("MiniGrid-Empty-Random-5x5-v0")))
    assert env.observation_space["obs"].shape == (7, 7, 3) and env.observation_space["obs"].dtype == np.uint8
    model = OpCostPPO(OpCostPolicy, env, n_steps=32, batch_size=32, seed=0)
    model.learn(32)
    encoder = model.policy.encoder.encoders["obs"].cnn
    assert [layer.kernel_size for layer in encoder if hasattr(layer, "kernel_size")][::2] == [(2, 2), (2, 2)]
    tiny = OpCostWrapper(gym.make("OpCostTest-Space-v0", observation_space=gym.spaces.Box(0, 255, (GRID_MIN_SIDE - 1,) * 2 + (3,), np.uint8),
                                  action_space=gym.spaces.Discrete(2)))
    model = OpCostPPO(OpCostPolicy, tiny, n_steps=16, batch_size=16, seed=0)
    model.learn(16)
    first = model.policy.encoder.encoders["obs"][0]  # flattened through the MLP
    assert isinstance(first, th.nn.Linear) and first.in_features == (GRID_MIN_SIDE - 1) ** 2 * 3


def test_a_run_of_a_module_that_is_not_importable_says_how_to_fix_it(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    config = {**TrainConfig(ENV).to_json(), "env_id": "not_a_module_here:Env-v0"}
    (run / "config.json").write_text(json.dumps({"config": config}))
    result = invoke("eval", run)
    assert result.exit_code == 2
    assert ("trained on 'not_a_module_here:Env-v0', whose module 'not_a_module_here' is not importable from here: run "
            "from the folder that holds it, or add that folder to PYTHONPATH") in " ".join(result.output.split())


def test_runs_of_one_objective_get_a_colour_each(tmp_path, monkeypatch):
    from opcost_gym.experiment import plots

    runs = []
    for seed in (0, 1):
        run = tmp_path / f"seed{seed}"
        assert invoke("train", ENV, "--steps", 32, *TINY, "--seed", seed, "--out", run).exit_code == 0
        runs.append(run)
    drawn = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: drawn.append(fig) or path)
    plots.learning_curves(runs, tmp_path / "curves.png")
    lines = drawn[0].axes[0].get_lines()
    assert len({matplotlib.colors.to_hex(line.get_color()) for line in lines}) == 2
    assert [text.get_text() for text in drawn[0].axes[0].get_legend().get_texts()] == [
        "seed0: λ=0, seed 0, opcost-ppo", "seed1: λ=0, seed 1, opcost-ppo"]


def test_a_frontier_refuses_runs_of_two_envs(tmp_path):
    runs = []
    for env_id in (ENV, "OpCost-MiniGrid-MultiRoom-N4-S5-v0"):
        run = RunFolder(tmp_path / env_id)
        run.path.mkdir()
        run.config_file.write_text(json.dumps({"config": TrainConfig(env_id).to_json()}))
        run.write_eval({"episodes": 1})
        runs.append(run.path)
    with pytest.raises(ValueError, match=r"^runs must be seeds of one env, actual env ids: \['OpCost-MiniGrid-Dynamic-Obstacles"):
        gate_frontier(runs, tmp_path / "frontier")


def test_a_run_still_training_is_not_evaluated_and_an_evaluation_records_its_steps(tmp_path):
    run = tmp_path / "run"
    assert invoke("train", ENV, "--steps", 32, *TINY, "--out", run).exit_code == 0
    with RunFolder(run).training_lock():
        with pytest.raises(RunError, match="is still training: evaluate it once it has finished"):
            evaluate(run, episodes=1)
    assert not (run / "eval.json").exists()
    assert evaluate(run, episodes=1)["model_steps"] == 32


def test_steps_rounded_up_to_whole_rollouts_are_said_and_recorded(tmp_path):
    result = invoke("train", ENV, "--steps", 40, *TINY, "--out", tmp_path / "run")
    assert result.exit_code == 0
    assert ("note: --steps 40 trains whole rollouts of --n-envs 2 x --n-steps 16 = 32 steps: 64 steps "
            "(run.json records both)") in result.output
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    assert (summary["steps_asked"], summary["num_timesteps"]) == (40, 64)


def test_the_default_run_folder_of_a_module_env_holds_no_colon(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(REPO))
    result = invoke("train", "examples.corridor:Corridor-v0", "--steps", 32, *TINY)
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    assert folder.name.startswith("examples.corridor.Corridor-v0__opcost-ppo__lam0__seed0__") and ":" not in folder.name


BROKEN_ENV = """
import click
import gymnasium as gym
import numpy as np

class Broken(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        if self.t > 20:
            raise RuntimeError("the user's env broke")
        return np.zeros(2, np.float32), 0.0, False, False, {}

gym.register("Broken-v0", entry_point=Broken)
"""


def test_an_env_raising_inside_step_keeps_its_traceback_alone_and_marks_the_run_failed(tmp_path):
    (tmp_path / "brokenenv.py").write_text(BROKEN_ENV)
    done = subprocess.run([str(Path(sys.executable).with_name("opcost")), "train", "brokenenv:Broken-v0", "--steps", "64",
                           *TINY, "--out", "run"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert "RuntimeError: the user's env broke" in done.stderr and "Traceback" in done.stderr
    assert "Exception ignored" not in done.stderr and "meta_path" not in done.stderr
    assert json.loads((tmp_path / "run" / "failed.json").read_text()) == {"error": "RuntimeError",
                                                                          "message": "the user's env broke"}


def test_help_names_flags_and_groups_the_options():
    train = typer.main.get_command(app).commands["train"]
    context = train.make_context("train", [], resilient_parsing=True)
    text = train.get_help(context)
    assert "''" not in text and "``" not in text and "'None'" not in text
    assert text.index("The run:") < text.index("The trade-off:") < text.index("The model:") < text.index("Research:")
    run_options = [param for param in train.params if getattr(param, "rich_help_panel", None) == RUN_PANEL
                   and not isinstance(param, click.Argument)]
    assert 0 < len(run_options) <= 15 and {"steps", "fork_from"} <= {param.name for param in run_options}
    assert all(name in {param.name for param in train.params} for names in PANELS.values() for name in names)
    frontier = typer.main.get_command(app).commands["frontier"]
    rate = next(param for param in frontier.params if param.name == "rate")
    assert "0.25, 0.5, 0.75 and 0.9" in rate.help and "DEFAULT_RATES" not in rate.help
    episodes = next(param for param in typer.main.get_command(app).commands["eval"].params if param.name == "episodes")
    assert episodes.help


def test_a_fork_at_lam_0_frees_the_gate_and_may_start_from_the_synchronous_task(tmp_path):
    base = tmp_path / "base"
    assert invoke("train", ENV, "--steps", 32, *TINY, "--out", base).exit_code == 0
    assert evaluate(base, episodes=1)
    fork = tmp_path / "free"
    result = invoke("train", "OpCost-MiniGrid-Dynamic-Obstacles-8x8-Async-v0", "--from", base, "--bonus-after", 0,
                    "--no-hold-gate", "--steps", 64, *TINY, "--out", fork)
    assert result.exit_code == 0, result.output
    config = RunFolder(fork).read_config()
    assert (config.lam, config.hold_gate, config.asynchronous, config.anneal_lr) == (0.0, False, None, True)
    assert OpCostPPO.load(fork / "model.zip").gate_held is False
    refused = invoke("train", "OpCost-MiniGrid-Dynamic-Obstacles-8x8-RandomTicks-v0", "--from", base, "--bonus-after", 0,
                     "--no-hold-gate", "--steps", 32, *TINY, "--out", tmp_path / "ticks")
    assert refused.exit_code == 2 and "its env_id and spaces differ from this run's" in refused.output


@pytest.mark.parametrize("args, message", [
    (("OpCost-MiniGrid-Dynamic-Obstacles-8x8-RandomTicks-v0", "--asynchronous"),
     "asynchronous shapes the default pathways only; these pathways set their own time costs"),
    ((ENV, "--env-kwargs", '{"observe_ticks": [3, 1]}'), "observe_ticks"),
    ((ENV, "--env-kwargs", '{"observe_ticks": [0, 2]}'), "observe_ticks"),
    ((ENV, "--asynchronous", "--env-kwargs", '{"delay_action": 7}'), "delay_action must be"),
])
def test_bad_time_costs_exit_2_naming_the_flag_with_no_run_folder(args, message, tmp_path):
    result = invoke("train", *args, "--out", tmp_path / "run")
    assert result.exit_code == 2 and message in result.output and len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_measured_energies_are_recorded_and_every_evaluation_reports_both_units(tmp_path):
    run = tmp_path / "measured"
    result = invoke("train", ENV, "--steps", 32, *TINY, "--pathway-energies", "measured", "--out", run)
    assert result.exit_code == 0, result.output
    energies = json.loads((run / "config.json").read_text())["config"]["pathway_energies"]
    assert energies["predict"] == 1.0 and energies["observe"] > 1  # at hidden size 16 the encoder costs more
    assert TrainConfig(ENV, pathway_energies="measured").pathway_energies["observe"] < 1  # at 128, less
    env = opcost_gym.experiment.make_env(RunFolder(run).read_config())
    assert [p.energy_cost for p in env.get_wrapper_attr("pathways")] == [energies["observe"], 1.0]
    report = evaluate(run, episodes=2)
    assert report["energy_units"]["report"]["per_pathway"] == {"observe": 2.0, "predict": 1.0}
    assert report["energy_units"]["measured"]["per_pathway"] == pytest.approx(energies)
    episodes = report["per_episode"]
    measured = sum(e["op_counts"]["observe"] * energies["observe"] + e["op_counts"]["predict"] for e in episodes)
    assert report["energy_units"]["measured"]["per_episode"]["mean"] == pytest.approx(measured / 2)
    assert report["energy"]["mean"] == pytest.approx(measured / 2)  # the run's own energy is the measured one


@pytest.mark.parametrize("args, message", [
    (("--pathway-energies", "measured", "--algo", "recurrent-ppo"),
     "--pathway-energies 'measured' counts the multiply-adds of OpCostPolicy: it needs algo 'opcost-ppo'"),
    (("--pathway-energies", "many"), "--pathway-energies must be a JSON object or 'measured', actual value: 'many'"),
    (("--pathway-energies", '{"observe": 2}'), "energies must give an energy to each of the pathways ['observe', 'predict']"),
    (("--pathway-energies", '{"observe": -1, "predict": 1}'), "energy_cost must be a finite float >= 0"),
])
def test_bad_energies_exit_2_naming_the_flag(args, message, tmp_path):
    result = invoke("train", ENV, *args, "--out", tmp_path / "run")
    assert result.exit_code == 2 and message in " ".join(result.output.split()), result.output
    assert not (tmp_path / "run").exists()
