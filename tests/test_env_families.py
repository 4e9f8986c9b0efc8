"""Env families: each is looked up from the env, and the command line gives a preset, the Atari
family and a user's own env (Gymnasium's ``module:EnvId``) the same train, eval, video and plot."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import opcost_gym
from opcost_gym.envs import OPCOST_IDS, family_of
from opcost_gym.envs.family import GENERIC, importable_id
from opcost_gym.experiment import RunFolder, TrainConfig, read_traces
from opcost_gym.experiment.config import make_env
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
from tests.test_cli import TINY, invoke, png_size

REPO = Path(__file__).resolve().parents[1]

FAMILIES = {"MiniGrid": "minigrid", "Vizdoom": "vizdoom", "ALE": "atari"}


@pytest.mark.parametrize("env_id", OPCOST_IDS)
def test_each_preset_and_its_raw_id_find_their_family(env_id):
    expected = next((name for prefix, name in FAMILIES.items() if f"-{prefix}-" in env_id), "generic")
    assert family_of(env_id).name == expected
    env = gym.make(env_id)
    assert family_of(env).name == expected
    env.close()


def test_a_raw_minigrid_id_is_adapted_by_its_family_and_others_are_generic():
    env = opcost_gym.make("MiniGrid-Empty-5x5-v0")
    assert family_of(env).name == "minigrid" and "mission" not in env.observation_space.spaces
    env.reset(seed=0)
    assert family_of(env).facts(env) == {"x": 1, "y": 1, "dir": 0}
    assert family_of("CartPole-v1") is GENERIC and family_of(opcost_gym.make("CartPole-v1")) is GENERIC
    assert family_of("ALE/Pong-v5").name == "atari"


CORRIDOR_MODULE = "user_corridor"


@pytest.fixture
def corridor_module(tmp_path, monkeypatch):
    """The README's corridor env, as a module of the user's own in a temporary folder."""
    (tmp_path / f"{CORRIDOR_MODULE}.py").write_text((REPO / "examples" / "corridor.py").read_text()
                                                    .replace('"Corridor-v0"', '"UserCorridor-v0"'))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    return f"{CORRIDOR_MODULE}:UserCorridor-v0"


def test_a_users_env_trains_evaluates_films_and_plots_from_the_command_line(corridor_module, tmp_path):
    run = tmp_path / "run"
    result = invoke("train", corridor_module, "--steps", 64, *TINY, "--out", run)
    assert result.exit_code == 0, result.output
    assert RunFolder(run).read_config().env_id == corridor_module
    result = invoke("eval", run, "--episodes", 2, "--video", 1, "--video-format", "gif")
    assert result.exit_code == 0, result.output
    assert (run / "episodes.gif").is_file()
    rows = read_traces(run)
    assert rows and {"op", "observed", "action", "reward_ext"} <= set(rows[0]) and "x" not in rows[0]
    result = invoke("plot", run)
    assert result.exit_code == 0, result.output
    assert [p.name for p in (run / "figures").iterdir()] == ["learning_curves.png"]


def test_a_users_id_registered_in_python_is_saved_as_module_and_id_and_evaluates_in_a_new_process(
        corridor_module, tmp_path):
    __import__(CORRIDOR_MODULE)
    assert importable_id("UserCorridor-v0") == corridor_module
    config = TrainConfig(env_id="UserCorridor-v0", steps=64, n_envs=2, n_steps=16, batch_size=32, hidden_size=16)
    assert config.env_id == corridor_module
    run = tmp_path / "api_run"
    from opcost_gym.experiment import train

    train(config, run)
    fresh = subprocess.run([sys.executable, "-m", "opcost_gym.cli", "eval", str(run), "--episodes", "1"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert fresh.returncode == 0, fresh.stderr[-2000:]
    assert json.loads((run / "eval.json").read_text())["episodes"] == 1


def test_an_unknown_module_or_id_is_one_line_with_exit_2(tmp_path):
    for env_id, expected in (("no_such_module:X-v0", "No module named 'no_such_module'"),
                             ("NoSuchEnv-v0", "module:EnvId")):
        result = invoke("train", env_id, "--out", tmp_path / "run")
        assert result.exit_code == 2 and expected in result.output, result.output
        assert not (tmp_path / "run").exists()


ATARI = "OpCost-ALE-Breakout-v5"
SHORT = ["--env-kwargs", '{"max_steps": 40}']


def test_atari_trains_on_with_until_evaluates_with_video_and_the_mean_frames(tmp_path):
    run = tmp_path / "breakout"
    result = invoke("train", ATARI, "--steps", 64, "--n-envs", 2, "--n-steps", 32, "--batch-size", 64,
                    "--hidden-size", 16, *SHORT, "--out", run)
    assert result.exit_code == 0, result.output
    result = invoke("train", "--resume", run, "--until", 128)  # the checkpoint's screen space, channels first
    assert result.exit_code == 0, result.output
    assert OpCostPPO.load(run / "model.zip").num_timesteps == 128
    result = invoke("eval", run, "--episodes", 1, "--video", 1, "--video-format", "gif")
    assert result.exit_code == 0, result.output
    frames = np.load(run / "frames.npz")
    assert frames["frames"].shape[1:] == (105, 80, 1) and len(frames["frames"]) == 10  # 40 steps, every 4th
    result = invoke("plot", run)
    assert result.exit_code == 0, result.output
    assert png_size(run / "figures" / f"{run.name}_mean_frames.png") == (800, 350)


def test_the_encoder_follows_the_declared_spaces():
    pixels = OpCostPPO(OpCostPolicy, make_env(TrainConfig(env_id=ATARI, env_kwargs={"max_steps": 4})), n_steps=8,
                       batch_size=8, device="cpu")
    grid = OpCostPPO(OpCostPolicy, "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", n_steps=8, batch_size=8, device="cpu")
    first_conv = {name: next(m for m in model.policy.modules() if m.__class__.__name__ == "Conv2d")
                  for name, model in (("pixels", pixels), ("grid", grid))}
    assert first_conv["pixels"].kernel_size == (8, 8) and first_conv["grid"].kernel_size == (2, 2)


def test_the_corridor_example_registers_a_working_env():
    code = textwrap.dedent("""
        import gymnasium as gym
        from gymnasium.utils.env_checker import check_env
        import examples.corridor
        env = gym.make("Corridor-v0")
        check_env(env.unwrapped)
        env.reset(seed=0)
        print(env.render().shape)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "(16, 128, 3)", out.stderr[-2000:]
