"""The opcost command line end to end, on tiny budgets."""

import csv
import dataclasses
import json
import math
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import typer
from typer.testing import CliRunner

from opcost_gym.cli import DEMO_FORKS, _plain, app
from opcost_gym.sb3 import OpCostPPO
from opcost_gym.experiment import RunFolder, TrainConfig, evaluate, make_env
from opcost_gym.experiment.config import field_help

ENV = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"
TINY = ["--n-envs", "2", "--n-steps", "16", "--hidden-size", "16", "--batch-size", "32"]
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "run"
    result = invoke("train", ENV, "--steps", 64, "--checkpoint-every", 32, "--lam", 0.1, *TINY, "--out", run)
    assert result.exit_code == 0, result.output
    result = invoke("eval", run, "--episodes", 3, "--seed", 7)
    assert result.exit_code == 0, result.output
    return run


def test_train_writes_the_run_folder(trained_run):
    record = json.loads((trained_run / "config.json").read_text())
    assert record["config"]["env_id"] == ENV and record["config"]["lam"] == 0.1 and record["config"]["n_steps"] == 16
    assert {"torch", "gymnasium", "stable_baselines3", "sb3_contrib", "opcost_gym"} <= set(record["versions"])
    for path in ("model.zip", "checkpoints/model.zip", "checkpoints/state.json", "progress.csv",
                 "monitor/0.monitor.csv", "monitor/1.monitor.csv"):
        assert (trained_run / path).is_file(), path
    assert any((trained_run / "tb").iterdir())
    assert OpCostPPO.load(trained_run / "model.zip").num_timesteps == 64


def test_eval_json_matches_the_traces(trained_run):
    report = json.loads((trained_run / "eval.json").read_text())
    traces = (trained_run / "traces.csv").read_text().splitlines()
    header = traces[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in traces[1:]]
    assert {"x", "y", "dir", "obstacle_distance", "op", "observed", "action", "reward_ext"} <= set(header)
    assert report["episodes"] == 3 == len({row["episode"] for row in rows})
    per_episode = []
    for episode in range(3):
        steps = [row for row in rows if int(row["episode"]) == episode]
        observed = np.array([int(row["observed"]) for row in steps])
        per_episode.append((
            sum(float(row["reward_ext"]) for row in steps),
            1 - observed.mean(),
            float(np.sum(np.where(observed == 1, 2.0, 1.0))),  # k=2: observe costs 2, predict 1
            len(steps),
        ))
    returns, rates, energies, lengths = (np.array(column) for column in zip(*per_episode))
    assert report["return_ext"]["mean"] == pytest.approx(returns.mean())
    assert report["prediction_rate"]["mean"] == pytest.approx(rates.mean())
    assert report["energy"]["mean"] == pytest.approx(energies.mean())
    assert report["steps"]["mean"] == pytest.approx(lengths.mean())
    assert report["prediction_rate_by_steps"] == pytest.approx(1 - np.mean([int(row["observed"]) for row in rows]))
    half = 1.96 * returns.std(ddof=1) / np.sqrt(3)
    assert report["return_ext"]["high"] == pytest.approx(returns.mean() + half)
    assert 0 <= report["success"]["low"] <= report["success"]["mean"] <= report["success"]["high"] <= 1


def test_a_trace_row_holds_the_state_of_the_decision_and_the_state_after_it(trained_run):
    with open(trained_run / "traces.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    facts = ("x", "y", "dir", "obstacle_distance")
    assert {f"next_{fact}" for fact in facts} <= set(rows[0])
    pairs = [(row, after) for row, after in zip(rows, rows[1:]) if row["episode"] == after["episode"]]
    assert pairs
    for row, after in pairs:  # the state after one step is the state in which the next decision is taken
        assert [row[f"next_{fact}"] for fact in facts] == [after[fact] for fact in facts]
    moves = [row for row in rows if (row["x"], row["y"]) != (row["next_x"], row["next_y"])]
    assert moves and all(row["action"] == "2" for row in moves)  # only MiniGrid's forward moves the agent


def test_plot_writes_the_figures(trained_run, tmp_path):
    result = invoke("plot", trained_run, "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert png_size(tmp_path / "learning_curves.png") == (2000, 400)
    assert png_size(tmp_path / "run_obstacle_distance.png") == (700, 700)
    width, height = png_size(tmp_path / "run_episode_paths.png")
    assert (width, height) == (1200, 400)  # three episodes in one row
    assert not (tmp_path / "run_mean_frames.png").exists()


def test_mean_frames_from_vizdoom_traces(tmp_path):
    run = tmp_path / "doom"
    result = invoke("train", "OpCost-Vizdoom-DefendCenter-v0", "--steps", 32, *TINY, "--out", run)
    assert result.exit_code == 0, result.output
    assert invoke("eval", run, "--episodes", 1).exit_code == 0
    frames = np.load(run / "frames.npz")
    assert frames["frames"].shape[1:] == (60, 80, 3) and len(frames["frames"]) == len(frames["observed"]) > 0
    result = invoke("plot", run, "--out", tmp_path / "figures")
    assert result.exit_code == 0, result.output
    assert png_size(tmp_path / "figures" / "doom_mean_frames.png") == (800, 350)


def kill_at_update(monkeypatch, update: int) -> None:
    """Makes training die (as on Ctrl-C) when ``OpCostPPO.train`` is called for the ``update``-th time."""
    calls = {"n": 0}
    original = OpCostPPO.train

    def train(self):
        calls["n"] += 1
        if calls["n"] == update:
            raise KeyboardInterrupt
        original(self)

    monkeypatch.setattr(OpCostPPO, "train", train)


def test_resume_continues_from_the_checkpoint(tmp_path, monkeypatch):
    run = tmp_path / "killed"
    with monkeypatch.context() as patch:
        kill_at_update(patch, 2)  # the run dies after its checkpoint at step 32, before its second update
        result = invoke("train", ENV, "--steps", 128, "--checkpoint-every", 32, *TINY, "--out", run)
    assert result.exit_code != 0 and not (run / "model.zip").exists()
    assert json.loads((run / "checkpoints/state.json").read_text())["num_timesteps"] == 32

    result = invoke("train", "--resume", run)
    assert result.exit_code == 0, result.output
    assert (run / "progress.csv").is_file() and (run / "progress_from_32.csv").is_file()
    assert OpCostPPO.load(run / "model.zip").num_timesteps == 128
    result = invoke("train", "--resume", run)
    assert result.exit_code == 2 and "finished training" in result.output


def test_envs_in_subprocesses_train_the_same_model_and_resume_with_new_envs(tmp_path, monkeypatch):
    invoke("train", ENV, "--steps", 64, *TINY, "--out", tmp_path / "in_process")
    result = invoke("train", ENV, "--steps", 64, *TINY, "--subprocess-envs", "--out", tmp_path / "subprocesses")
    assert result.exit_code == 0, result.output
    same, other = (OpCostPPO.load(tmp_path / name / "model.zip").policy.state_dict() for name in ("in_process", "subprocesses"))
    assert all(th.equal(same[key], other[key]) for key in same)

    run = tmp_path / "killed"
    with monkeypatch.context() as patch:
        kill_at_update(patch, 2)
        invoke("train", ENV, "--steps", 96, "--checkpoint-every", 32, *TINY, "--subprocess-envs", "--out", run)
    result = invoke("train", "--resume", run)
    assert result.exit_code == 0, result.output
    assert OpCostPPO.load(run / "model.zip").num_timesteps == 96


def test_a_run_folder_that_another_process_trains_cannot_be_resumed(tmp_path, monkeypatch):
    run = tmp_path / "killed"
    with monkeypatch.context() as patch:
        kill_at_update(patch, 2)
        invoke("train", ENV, "--steps", 96, "--checkpoint-every", 32, *TINY, "--out", run)
    with RunFolder(run).training_lock():  # as another training of it would hold
        result = invoke("train", "--resume", run)
        assert result.exit_code == 2 and "is being trained by another process" in result.output
    result = invoke("train", "--resume", run)
    assert result.exit_code == 0, result.output


def test_resume_until_trains_a_killed_run_to_another_step_count(tmp_path, monkeypatch):
    run = tmp_path / "killed"
    with monkeypatch.context() as patch:
        kill_at_update(patch, 3)  # dies after its checkpoint at step 64
        invoke("train", ENV, "--steps", 256, "--checkpoint-every", 32, *TINY, "--out", run)
    result = invoke("train", "--resume", run, "--until", 32)
    assert result.exit_code == 2 and "until must be at least the 64 steps" in result.output
    result = invoke("train", "--resume", run, "--until", 96)
    assert result.exit_code == 0, result.output
    assert OpCostPPO.load(run / "model.zip").num_timesteps == 96
    assert json.loads((run / "config.json").read_text())["config"]["steps"] == 96
    assert invoke("eval", run, "--episodes", 2).exit_code == 0
    result = invoke("train", "--resume", run, "--until", 128)  # a finished run, trained on
    assert result.exit_code == 0, result.output
    assert OpCostPPO.load(run / "model.zip").num_timesteps == 128
    assert OpCostPPO.load(run / "finished_at_96" / "model.zip").num_timesteps == 96
    aside = run / "finished_at_96"
    assert {p.name for p in aside.iterdir()} == {"config.json", "model.zip", "run.json", "eval.json", "traces.csv"}
    assert json.loads((aside / "config.json").read_text())["config"]["steps"] == 96
    assert json.loads((aside / "eval.json").read_text())["run"] == "finished_at_96"
    assert invoke("eval", aside, "--episodes", 2).exit_code == 0  # a run folder of its own
    assert not (run / "eval.json").exists()
    result = invoke("train", "--resume", run)
    assert result.exit_code == 2 and "finished training at 128 steps: nothing to resume (--until N, above 128" in result.output
    assert not RunFolder(run).failed_file.exists()  # bad input is not a failed run
    result = invoke("train", "--resume", run, "--until", 100)
    assert result.exit_code == 2 and "finished training at 128 steps" in result.output
    result = invoke("train", "--resume", run, "--lam", 0.5, "--out", tmp_path / "elsewhere")
    assert result.exit_code == 2 and "drop --out, --lam (only --until and --threads apply)" in result.output
    assert not (tmp_path / "elsewhere").exists()
    result = invoke("train", ENV, "--until", 96, "--out", tmp_path / "new")
    assert result.exit_code == 2 and "--until needs --resume RUN" in result.output


# the bonus switches on once a window of episodes has ended and ramps over 1000 steps (or is tuned by
# dual ascent), so a resume that lost when it switched on, or the episodes of its window, or the tuned
# lam, trains on another lam
RAMPED = ["--lam", 0.5, "--bonus-after", 0, "--bonus-ramp", 1000]
TUNED = ["--bonus-after", 0, "--cost-form", "charge", "--target-prediction", 0.9, "--lam-lr", 0.5, "--bonus-window", 2]


def parameters_at_updates(monkeypatch) -> list[dict]:
    """Records the policy's parameters as each ``OpCostPPO.train`` call begins."""
    seen: list[dict] = []
    original = OpCostPPO.train

    def train(self):
        seen.append({key: value.clone() for key, value in self.policy.state_dict().items()})
        original(self)

    monkeypatch.setattr(OpCostPPO, "train", train)
    return seen


@pytest.mark.parametrize(
    "schedule",  # on this machine the bonus came on at step 8, 130 and 8
    [[*RAMPED, "--bonus-window", 2], [*RAMPED, "--bonus-window", 12], TUNED, [*TUNED, "--bonus-ramp", 100]],
    ids=["ramped-on-early", "ramped-on-after-the-checkpoint", "tuned", "tuned-to-a-ramped-budget"],
)
def test_a_resumed_run_makes_the_updates_of_an_uninterrupted_one(tmp_path, monkeypatch, schedule):
    args = [ENV, "--steps", 160, "--checkpoint-every", 64, *TINY, *schedule]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert invoke("train", *args, "--out", whole).exit_code == 0
    with monkeypatch.context() as patch:
        kill_at_update(patch, 4)  # the checkpoint is taken as the third rollout starts, at step 64
        assert invoke("train", *args, "--out", killed).exit_code != 0
    state = json.loads((killed / "checkpoints/state.json").read_text())
    assert state["num_timesteps"] == 64 and len(state["schedule"]["outcomes"]) > 0
    saved = OpCostPPO.load(killed / "checkpoints/model.zip").policy.state_dict()

    with monkeypatch.context() as patch:
        updates = parameters_at_updates(patch)
        result = invoke("train", "--resume", killed)
    assert result.exit_code == 0, result.output
    assert len(updates) == 3  # the rollouts from step 64 to 160
    for key in saved:
        assert th.equal(updates[0][key], saved[key]), key
    resumed = OpCostPPO.load(killed / "model.zip")
    uninterrupted = OpCostPPO.load(whole / "model.zip")
    for key, value in uninterrupted.policy.state_dict().items():
        assert th.equal(resumed.policy.state_dict()[key], value), key
    whole_summary, resumed_summary = (json.loads((folder / "run.json").read_text()) for folder in (whole, killed))
    assert resumed_summary["bonus_switched_at"] == whole_summary["bonus_switched_at"] is not None
    with open(whole / "progress.csv") as f, open(killed / "progress_from_64.csv") as g:
        logged = {row["time/total_timesteps"]: row for row in csv.DictReader(f)}
        first = next(csv.DictReader(g))  # the windows of episodes went on as they were: the curves do not dip
    for key in ("opcost/episode_return_ext", "opcost/energy_per_episode", "rollout/ep_rew_mean", "rollout/success_rate"):
        assert first[key] == logged[first["time/total_timesteps"]][key], key


CURRICULUM = ["--curriculum", '[{"size": 5}]', "--bonus-window", 1]


def test_curriculum_stage_then_final_env_survives_a_kill(tmp_path, monkeypatch):
    run = tmp_path / "curriculum"
    # a success rate of 0 over one episode passes the 5x5 stage as soon as an episode ends
    with monkeypatch.context() as patch:
        kill_at_update(patch, 3)
        result = invoke("train", ENV, "--steps", 160, "--checkpoint-every", 32, *TINY, *CURRICULUM,
                        "--curriculum-after", 0, "--out", run)
    assert result.exit_code != 0
    state = json.loads((run / "checkpoints/state.json").read_text())
    assert state["stage"] == 1 and len(state["stages_passed_at"]) == 1 and 0 < state["stages_passed_at"][0] < 64

    result = invoke("train", "--resume", run)
    assert result.exit_code == 0, result.output
    summary = json.loads((run / "run.json").read_text())
    assert summary["stages_passed_at"] == state["stages_passed_at"] and summary["final_stage_reached"]
    assert 160 <= OpCostPPO.load(run / "model.zip").num_timesteps < 160 + 32  # whole rollouts after the stage's end
    assert (run / "monitor/stage0/0.monitor.csv").is_file() and (run / "monitor/0.monitor.csv").is_file()
    result = invoke("plot", run, "--out", tmp_path / "figures")
    assert result.exit_code == 0, result.output
    assert png_size(tmp_path / "figures" / "learning_curves.png") == (2000, 400)


def test_curriculum_never_solved_stays_in_its_stage(tmp_path):
    run = tmp_path / "stuck"
    result = invoke("train", ENV, "--steps", 64, *TINY, *CURRICULUM, "--curriculum-after", 1, "--out", run)
    assert result.exit_code == 0, result.output
    summary = json.loads((run / "run.json").read_text())
    assert summary["stages_passed_at"] == [] and summary["final_stage_reached"] is False
    assert not (run / "monitor/0.monitor.csv").exists()


def test_a_periodic_random_gate_run_makes_its_envs_with_the_beat(tmp_path):
    run = tmp_path / "periodic"
    result = invoke("train", ENV, "--steps", 32, *TINY, "--random-gate", 0.75, "--random-gate-periodic", "--out", run)
    assert result.exit_code == 0, result.output
    env = make_env(RunFolder(run).read_config())
    env.reset(seed=0)
    observed = [env.step([0, 2])[4]["observed"] for _ in range(8)]
    assert env.periodic and sum(observed) == 2


def test_curriculum_stages_override_the_env_kwargs():
    config = TrainConfig(ENV, env_kwargs={"size": 8, "n_obstacles": 2}, curriculum=[{"size": 5}, {"size": 6}])
    stages = config.stages()
    assert [stage.env_kwargs for stage in stages] == [{"size": 5, "n_obstacles": 2}, {"size": 6, "n_obstacles": 2},
                                                      {"size": 8, "n_obstacles": 2}]
    assert all(stage.curriculum == [] for stage in stages)
    assert make_env(stages[0]).unwrapped.width == 5


@pytest.mark.parametrize(
    "args, message",
    [
        (("train", ENV, "--curriculum", "{}"), "--curriculum must be a JSON list, actual value: '{}'"),
        (("train", ENV, "--curriculum", "[1]"), "--curriculum must be a list of --env-kwargs dicts"),
        (("train", ENV, "--curriculum-after", 2), "--curriculum-after must be a success rate in [0, 1]"),
        (("train", ENV, "--gate-start-observe", 1), "--gate-start-observe must be a probability in (0, 1), actual value: 1.0"),
        (("train", "Nope-v0"), "unknown env id 'Nope-v0'"),
        (("train", ENV, "--steps", 0), "--steps must be an integer >= 1"),
        (("train", ENV, "--lam", -1), "--lam must be a finite number >= 0"),
        (("train", ENV, "--bonus-after", 2), "--bonus-after must be a success rate in [0, 1]"),
        (("train", ENV, "--env-kwargs", "[1]"), "--env-kwargs must be a JSON object, actual value: '[1]'"),
        (("train", ENV, "--pixel-channels", "16"), "--pixel-channels must be a JSON list, actual value: '16'"),
        (("train", ENV, "--random-pathways", "0.5"), "--random-pathways must be a JSON list, actual value: '0.5'"),
        (("train", ENV, "--random-pathways", "[0.5, 0.5, 0]", "--out", "no/run"),
         "--random-pathways: probabilities must give each of the 2 pathways a probability, summing to 1"),
        (("train", ENV, "--random-pathways", "[0.5, 0.5]", "--random-gate", 0.5), "set at most one of --random-gate and --random-pathways"),
        (("train", ENV, "--random-gate-periodic"), "--random-gate-periodic sets the beat of a --random-gate: give --random-gate R"),
        (("train", ENV, "--env-kwargs", "{size: 5}"), "--env-kwargs must be a JSON object, actual value: '{size: 5}'"),
        (("train", ENV, "--n-steps", 64, "--batch-size", 100), "--batch-size must be a multiple of --n-steps (64) or divide it"),
        (("train", ENV, "--threads", 0), "greater than or equal to 1"),
        (("train",), "ENV_ID is needed"),
        (("eval", "no/such/run"), "no/such/run is not a run folder"),
        (("plot", "no/such/run"), "no/such/run is not a run folder"),
        (("sweep", ENV, "--lam", 0.1, "--backend", "slurm"), "'slurm' is not one of 'local', 'ray'"),
        (("eval", "no/such/run", "--episodes", 0), "greater than or equal to 1"),
        (("train", ENV, "--env-kwargs", '{"nope": 1}', "--out", "no/run"),
         "--env-kwargs {\"nope\": 1} do not fit OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0: "),
        (("train", ENV, "--env-kwargs", '{"size": "big"}', "--out", "no/run"), "do not fit"),
        (("train", ENV, "--curriculum", '[{"n_rooms": 2}]', "--out", "no/run"), "--env-kwargs {\"n_rooms\": 2} do not fit"),
        (("train", ENV, "--env-kwargs", '{"lam": 0.3}', "--out", "no/run"),
         "--env-kwargs and curriculum stages may not set ['lam']: the run sets them (give --lam instead)"),
        (("train", ENV, "--env-kwargs", '{"k": 4}', "--out", "no/run"), "may not set ['k']"),
        (("train", ENV, "--update-rule", "bogus", "--out", "no/run"), "--update-rule must be one of ('replace', 'fused')"),
        (("train", ENV, "--gamma", 1.5, "--out", "no/run"), "--gamma must be a discount in (0, 1], actual value: 1.5"),
        (("train", ENV, "--target-prediction", 0.5, "--cost-form", "bonus", "--out", "no/run"),
         "--cost-form 'bonus' runs away under a constraint"),
        (("train", ENV, "--target-prediction", 0.5, "--cost-form", "penalty", "--out", "no/run"),
         "--cost-form 'penalty' runs away under --target-prediction"),
        (("train", ENV, "--from", "no/such/run", "--out", "no/run"), "no/such/run is not a run folder"),
        (("sweep", ENV, "--lam", -1, "--out", "no/sweep"), "--lam must be a finite number >= 0, actual value: -1.0"),
        (("plot", "no/such/run", "no/other/run"), "--out is needed for several runs"),
    ],
)
def test_bad_input_exits_2_with_a_message(args, message):
    result = invoke(*args)
    assert result.exit_code == 2
    text = " ".join(result.output.replace("│", " ").split())  # click's usage errors come in a box
    assert message in text and "Traceback" not in result.output
    assert not Path("no").exists()  # nothing was written: no run folder, no sweep folder


@pytest.mark.parametrize("args, message", [
    (["train", ENV, "--steps", "1e4"], "error: Invalid value for '--steps': Input should be a valid integer"),
    (["eval", "run", "--episodes", "0"], "error: Invalid value for '--episodes': Input should be greater than or equal to 1"),
    (["frontier", "run", "--out", "f", "--fit-rounds", "0"],
     "error: Invalid value for '--fit-rounds': Input should be greater than or equal to 1"),
    (["train", ENV, "--bogus", "1"], "error: No such option: --bogus"),
])
def test_the_script_gives_usage_errors_in_one_line(args, message):
    result = subprocess.run([sys.executable, "-m", "opcost_gym.cli", *args], capture_output=True, text=True)
    assert result.returncode == 2 and result.stderr.strip() == result.stderr.strip().splitlines()[0]
    assert result.stderr.startswith(message)


def test_the_script_prints_its_version_and_help_in_full():
    from opcost_gym import __version__

    version = subprocess.run([sys.executable, "-m", "opcost_gym.cli", "--version"], capture_output=True, text=True)
    assert version.returncode == 0 and version.stdout == f"opcost_gym {__version__}\n"
    help_text = subprocess.run([sys.executable, "-m", "opcost_gym.cli", "train", "--help"], capture_output=True,
                               text=True, env={"COLUMNS": "80", "PATH": ""}).stdout
    assert "--target-prediction" in help_text and "…" not in help_text


def test_a_run_stopped_before_its_first_checkpoint_can_be_started_again(tmp_path, monkeypatch):
    run = tmp_path / "unstarted"
    with monkeypatch.context() as patch:
        kill_at_update(patch, 1)  # dies before its first checkpoint
        invoke("train", ENV, "--steps", 256, "--checkpoint-every", 128, *TINY, "--out", run)
    assert (run / "config.json").is_file() and not (run / "checkpoints").exists()
    (run / "checkpoints").mkdir()  # a checkpoint cut short before its state.json, which completes it
    (run / "checkpoints" / "model.zip").write_bytes(b"half a model")
    result = invoke("train", ENV, "--steps", 32, *TINY, "--out", run)
    assert result.exit_code == 0, result.output
    assert json.loads((run / "config.json").read_text())["config"]["steps"] == 32


def test_ray_backend_without_ray(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    result = invoke("sweep", ENV, "--lam", 0.1, "--backend", "ray", "--out", tmp_path / "sweep")
    assert result.exit_code == 2 and "needs Ray: pip install 'opcost_gym[ray]'" in result.output
    assert not (tmp_path / "sweep").exists()
    result = invoke("sweep", ENV, "--lam", 0.1, "--address", "10.0.0.1:6379", "--out", tmp_path / "sweep")
    assert result.exit_code == 2 and "error: --address needs --backend ray" in result.output


def test_a_sweep_on_a_local_ray_instance_tabulates_its_jobs(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed: pip install 'opcost_gym[ray]'")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = tmp_path / "sweep"
        result = invoke("sweep", ENV, "--lam", 0, "--seeds", 2, "--steps", 32, "--episodes", 2, *TINY,
                        "--backend", "ray", "--out", out)
    finally:
        ray.shutdown()
    assert result.exit_code == 0, result.output
    assert "sweep: 100%" in result.output and "2/2" in result.output
    table = (out / "sweep.md").read_text().splitlines()
    assert table[4].startswith("| 0 | 2 | 4 |") and "n/a" not in table[4]
    assert all((out / f"lam0_seed{seed}" / "eval.json").is_file() for seed in (0, 1))


def test_a_sweep_run_again_skips_finished_jobs_and_retries_failed_ones(tmp_path):
    out = tmp_path / "sweep"
    sweep_args = ("sweep", ENV, "--lam", 0, "--seeds", 2, "--steps", 32, "--episodes", 2, *TINY, "--out", out)
    broken = out / "lam0_seed1"  # a killed run whose checkpoint state is unreadable
    (broken / "checkpoints").mkdir(parents=True)
    invoke("train", ENV, "--seed", 1, "--steps", 32, *TINY, "--out", tmp_path / "reference")
    (broken / "config.json").write_text((tmp_path / "reference" / "config.json").read_text())
    (broken / "checkpoints" / "state.json").write_text("{not json")
    result = invoke(*sweep_args)
    assert result.exit_code == 2
    assert "1 of 2 jobs failed" in result.output and "state.json is corrupted" in result.output
    assert (out / "sweep.md").read_text().splitlines()[4].startswith("| 0 | 1 | 2 |")  # the finished row is kept

    shutil.rmtree(broken)
    finished = (out / "lam0_seed0" / "eval.json").stat().st_mtime_ns
    result = invoke(*sweep_args)
    assert result.exit_code == 0, result.output
    assert (out / "lam0_seed0" / "eval.json").stat().st_mtime_ns == finished  # not redone
    assert (out / "sweep.md").read_text().splitlines()[4].startswith("| 0 | 2 | 4 |")
    result = invoke("sweep", ENV, "--lam", 0, "--seeds", 1, "--steps", 64, *TINY, "--out", out)
    assert result.exit_code == 2 and "lam0_seed0 holds a run of another config" in result.output


def test_used_and_corrupted_folders(trained_run, tmp_path):
    before = sorted(p.name for p in trained_run.iterdir())
    result = invoke("train", ENV, "--out", trained_run)
    assert result.exit_code == 2 and "is not an empty folder" in result.output
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me")
    result = invoke("train", ENV, "--out", a_file)
    assert result.exit_code == 2 and a_file.read_text() == "keep me"
    assert sorted(p.name for p in trained_run.iterdir()) == before

    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{not json")
    result = invoke("eval", broken)
    assert result.exit_code == 2 and "config.json is corrupted" in result.output

    no_model = tmp_path / "no_model"
    no_model.mkdir()
    (no_model / "config.json").write_text((trained_run / "config.json").read_text())
    (no_model / "checkpoints").mkdir()
    (no_model / "checkpoints" / "model.zip").write_bytes(b"truncated")
    result = invoke("eval", no_model)
    assert result.exit_code == 2 and "model.zip is corrupted" in result.output


def test_bad_files_of_a_base_give_one_line_and_write_nothing(base_run, tmp_path):
    fork = ("--bonus-after", 0, "--lam", 0.5, "--cost-form", "charge", *TINY, "--out", tmp_path / "fork")
    copied = tmp_path / "copied"
    shutil.copytree(base_run, copied)
    result = invoke("train", ENV, "--from", copied, *fork)
    assert result.exit_code == 2 and "eval.json is the evaluation of another run, 'lam0'" in result.output
    (copied / "eval.json").write_text('{"run": "copi')
    result = invoke("train", ENV, "--from", copied, *fork)
    assert result.exit_code == 2 and "eval.json is corrupted" in result.output
    shutil.copy(base_run / "eval.json", copied / "eval.json")
    data = json.loads((copied / "eval.json").read_text())
    (copied / "eval.json").write_text(json.dumps({**data, "run": "copied"}))
    (copied / "model.zip").write_bytes((base_run / "model.zip").read_bytes()[:500])
    result = invoke("train", ENV, "--from", copied, *fork)
    assert result.exit_code == 2 and "model.zip is corrupted" in result.output
    record = json.loads((copied / "config.json").read_text())
    record["config"]["from_a_later_version"] = 1
    (copied / "config.json").write_text(json.dumps(record))
    result = invoke("train", ENV, "--from", copied, *fork)
    assert result.exit_code == 2 and "config.json is corrupted" in result.output
    assert not (tmp_path / "fork").exists()


def wait_for(condition, seconds: float = 120.0) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


@pytest.mark.parametrize("signal_number", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_train_writes_a_checkpoint_and_the_resumed_run_equals_an_uninterrupted_one(tmp_path, signal_number):
    run = tmp_path / "signalled"
    common = ["--checkpoint-every", 1_000_000, *TINY, "--threads", 1]
    args = ["train", ENV, "--steps", 100_000, *common, "--out", run]
    process = subprocess.Popen([sys.executable, "-m", "opcost_gym.cli", *map(str, args)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    progress = run / "progress.csv"
    wait_for(lambda: progress.is_file() and len(progress.read_text().splitlines()) > 1)  # a rollout trained
    process.send_signal(signal_number)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 128 + signal_number
    steps = json.loads((run / "checkpoints" / "state.json").read_text())["num_timesteps"]
    assert steps > 0 and steps % 32 == 0  # at a rollout's start (2 envs of 16 steps)
    assert f"stopped by {signal.Signals(signal_number).name} at {steps} steps, its checkpoint written" in err
    assert not (run / "model.zip").exists()
    assert invoke("train", "--resume", run, "--until", steps + 64, "--threads", 1).exit_code == 0
    straight = tmp_path / "straight"
    assert invoke("train", ENV, "--steps", steps + 64, *common, "--out", straight).exit_code == 0
    resumed, uninterrupted = (OpCostPPO.load(path / "model.zip").policy.state_dict() for path in (run, straight))
    assert all(th.equal(resumed[key], uninterrupted[key]) for key in uninterrupted)


def children_of(pid: int) -> list[int]:
    children = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended while we looked
            continue
        if int(fields[1]) == pid:
            children.append(int(stat.parent.name))
    return children


def is_running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads processes from /proc")
def test_a_sweep_stopped_by_sigterm_stops_its_workers(tmp_path):
    out = tmp_path / "sweep"
    sweep = subprocess.Popen([sys.executable, "-m", "opcost_gym.cli", "sweep", ENV, "--lam", "0", "--seeds", "2",
                              "--steps", "10000000", *TINY, "--out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(out.glob("lam0_seed*/progress.csv")) and time.monotonic() < deadline:
        time.sleep(0.5)
    workers = children_of(sweep.pid)
    assert workers and all(is_running(pid) for pid in workers)
    sweep.send_signal(signal.SIGTERM)
    assert sweep.wait(timeout=60) == 128 + signal.SIGTERM
    deadline = time.monotonic() + 30
    while any(is_running(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(is_running(pid) for pid in workers)
    # a job that had trained wrote a checkpoint on the signal; one stopped before its start can start again
    jobs = [RunFolder(path) for path in sorted(out.glob("lam0_seed*"))]
    assert any(job.state_file.is_file() for job in jobs)
    assert all(job.state_file.is_file() or job.is_unstarted() for job in jobs)


def test_sweep_tabulates_two_lams(tmp_path):
    out = tmp_path / "sweep"
    result = invoke("sweep", ENV, "--lam", 0, "--lam", 0.2, "--seeds", 1, "--steps", 32, "--episodes", 2, *TINY,
                    "--out", out)
    assert result.exit_code == 0, result.output
    table = (out / "sweep.md").read_text().splitlines()
    assert table[2].startswith("| λ | seeds | episodes | success | return_ext | prediction_rate | energy |")
    assert [line.split("|")[1].strip() for line in table[4:]] == ["0", "0.2"]
    assert table[4].count("[n/a]") == 4 and "0.000, " not in table[4]  # no spread over one seed
    csv_lines = (out / "sweep.csv").read_text().splitlines()
    assert len(csv_lines) == 3 and csv_lines[0].startswith("lam,seeds,episodes,success_mean")
    for name in ("lam0_seed0", "lam0.2_seed0"):
        assert (out / name / "eval.json").is_file()


def test_demo_trains_a_base_forks_two_trade_offs_evaluates_and_plots(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = Path("demo")  # relative, as make demo's: each job works in a folder of its own
    args = ("demo", "--base-steps", 32, "--fork-steps", 32, "--episodes", 2, "--solved-at", 0, "--out", out)
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    for name in ("base", *DEMO_FORKS):
        assert (out / name / "eval.json").is_file()
    for name, constraint in DEMO_FORKS.items():
        config = TrainConfig(**json.loads((out / name / "config.json").read_text())["config"])
        assert config.fork_from == str((tmp_path / out / "base").resolve()) and config.cost_form == "charge"
        assert config.anneal_lr and config.steps == 32
        assert {key: getattr(config, key) for key in constraint} == constraint
    assert png_size(out / "figures" / "learning_curves.png") == (2000, 400)
    table = (out / "demo.md").read_text().splitlines()
    assert [line.split("|")[1].strip() for line in table[2:]] == ["base", *DEMO_FORKS]
    assert table[0] == ("| run | success | prediction rate | energy per successful episode | against the base | "
                        "measured compute per successful episode, in predictor steps | against the base |")
    assert [line.split("|")[5].strip() for line in table[2:3]] in (["1.00x"], ["n/a"])  # the base against itself
    assert "figure:" in result.output
    again = invoke(*args)  # replaces the earlier demo
    assert again.exit_code == 0, again.output
    refused = invoke("demo", "--base-steps", 32, "--fork-steps", 32, "--episodes", 2, "--out", tmp_path / "unsolved")
    assert refused.exit_code == 2 and "is not solved" in refused.output


def test_wilson_interval_for_the_success_rate():
    from opcost_gym.experiment.evaluation import summarize

    episodes = [{"success": s, "return_ext": 1.0, "prediction_rate": 0.5, "energy": 3.0, "ticks": 2, "steps": 2,
                 "op_counts": {"observe": 1, "predict": 1}} for s in [1.0] * 9 + [0.0]]
    success = summarize(episodes)["success"]
    assert success["mean"] == 0.9
    assert success["low"] == pytest.approx(0.5958, abs=1e-4) and success["high"] == pytest.approx(0.9821, abs=1e-4)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("algo", "a2c", "algo must be one of"),
        ("cost_form", "tax", "cost_form must be one of"),
        ("n_envs", 0, "n_envs must be an integer >= 1"),
        ("n_steps", 1.5, "n_steps must be an integer >= 1"),
        ("batch_size", 0, "batch_size must be an integer >= 1"),
        ("n_epochs", 0, "n_epochs must be an integer >= 1"),
        ("k", 0, "k must be an integer >= 1"),
        ("hidden_size", -4, "hidden_size must be an integer >= 1"),
        ("checkpoint_every", 0, "checkpoint_every must be an integer >= 1"),
        ("bonus_window", 0, "bonus_window must be an integer >= 1"),
        ("learning_rate", float("nan"), "learning_rate must be a finite number >= 0"),
        ("gamma", -0.1, "gamma must be a discount in (0, 1], actual value: -0.1"),
        ("ent_coef", float("inf"), "ent_coef must be a finite number >= 0"),
        ("gate_ent_coef", -1, "gate_ent_coef must be a finite number >= 0"),
        ("prediction_coef", "1", "prediction_coef must be a finite number >= 0"),
        ("bonus_metric", "kills", "bonus_metric must be one of"),
        ("random_gate", 1.5, "random_gate must be a probability in [0, 1]"),
        ("curriculum", [1], "curriculum must be a list of env_kwargs dicts"),
        ("curriculum_after", float("nan"), "curriculum_after must be a finite number"),
        ("bonus_ramp", -1, "bonus_ramp must be an integer >= 0"),
        ("pixel_channels", [16, 32], "pixel_channels must be a list of 3 integers >= 1"),
        ("pixel_channels", [16, 32, 0], "pixel_channels must be a list of 3 integers >= 1"),
        ("pixel_channels", (16, 32, 32), "pixel_channels must be a list of 3 integers >= 1"),
        ("pixel_dtype", "float16", "pixel_dtype must be one of ('float32', 'bfloat16')"),
        ("sequence_length", 24, "sequence_length must divide n_steps (64) and batch_size (512), actual value: 24"),
        ("sequence_length", 0, "sequence_length must divide n_steps (64) and batch_size (512), actual value: 0"),
    ],
)
def test_train_config_ranges(field, value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        TrainConfig(ENV, **{field: value})


def test_train_config_takes_the_edges_of_its_ranges():
    config = TrainConfig(ENV, lam=0, bonus_after=0.0, random_gate=1.0, curriculum_after=1.0, bonus_ramp=0)
    assert config.stages() == [config]
    return_floor = TrainConfig(ENV, bonus_metric="return", bonus_after=-5.0, curriculum_after=30.0)
    assert return_floor.bonus_after == -5.0


def test_evaluate_needs_an_episode(trained_run):
    with pytest.raises(ValueError, match="episodes must be an integer >= 1, actual value: 0"):
        evaluate(trained_run, episodes=0)


def test_every_config_field_is_an_option_of_train_and_sweep():
    commands = typer.main.get_command(app).commands
    options = {name: {param.name: param for param in commands[name].params} for name in ("train", "sweep")}
    for name, doc in field_help().items():
        if name == "env_id":
            continue
        assert doc, f"{name} has no docstring"
        assert options["train"][name].help.startswith(_plain(doc)), name
        if name != "lam":  # a sweep takes a list of lams
            assert options["sweep"][name].default == options["train"][name].default, name
    assert options["sweep"]["lam"].multiple


def test_options_reach_the_config(tmp_path):
    run = tmp_path / "run"
    result = invoke("train", ENV, "--steps", 32, *TINY, "--gate-ent-coef", 0.07, "--asynchronous", "--k", 3,
                    "--update-rule", "fused", "--env-kwargs", '{"n_obstacles": 2}', "--random-pathways", "[0.5, 0.5]",
                    "--out", run)
    assert result.exit_code == 0, result.output
    config = json.loads((run / "config.json").read_text())["config"]
    assert config == {**TrainConfig(ENV).to_json(), "steps": 32, "n_envs": 2, "n_steps": 16, "hidden_size": 16,
                      "batch_size": 32, "gate_ent_coef": 0.07, "asynchronous": True, "k": 3, "update_rule": "fused",
                      "env_kwargs": {"n_obstacles": 2}, "random_pathways": [0.5, 0.5]}


def test_an_unexpected_error_keeps_its_traceback(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise ValueError("a bug deep in training")

    monkeypatch.setattr("opcost_gym.experiment.train", broken)
    result = invoke("train", ENV, "--out", tmp_path / "run")
    assert result.exit_code == 1 and isinstance(result.exception, ValueError)
    assert "error:" not in result.output


@pytest.mark.parametrize(
    "args, message",
    [
        (("--target-prediction", 0.5, "--min-success", 0.9), "set at most one of ('--target-prediction', '--min-success', '--min-return')"),
        (("--target-prediction", 1.5), "--target-prediction must be a rate in (0, 1), actual value: 1.5"),
        (("--min-success", 0), "--min-success must be a rate in (0, 1), actual value: 0"),
        (("--min-success", 0.9, "--bonus-ramp", 100), "--bonus-ramp ramps lam or a --target-prediction in; it does not apply to --min-success"),
        (("--min-success", 0.9, "--two-sided"), "--two-sided holds a --target-prediction from both sides: give --target-prediction"),
        (("--two-sided",), "--two-sided holds a --target-prediction from both sides: give --target-prediction"),
        (("--gate-reads-foreseen-error", "--update-rule", "fused"), "--gate-reads-foreseen-error needs algo "
         "'opcost-ppo', --update-rule 'replace' and the learned gate"),
        (("--gate-reads-foreseen-error", "--algo", "recurrent-ppo"), "--gate-reads-foreseen-error needs algo "
         "'opcost-ppo', --update-rule 'replace' and the learned gate"),
        (("--target-prediction", 0.5, "--lam-lr", 0), "--lam-lr must be a finite number > 0, actual value: 0"),
        (("--target-prediction", 0.5, "--lam-kp", -1), "--lam-kp must be a finite number >= 0, actual value: -1.0"),
    ],
)
def test_constrained_mode_bad_input(args, message):
    result = invoke("train", ENV, *args)
    assert result.exit_code == 2 and message in result.output


def test_target_prediction_run_logs_lam_and_its_constraint(tmp_path):
    run = tmp_path / "budget"
    result = invoke("train", ENV, "--steps", 96, *TINY, "--cost-form", "charge", "--target-prediction", 0.9,
                    "--lam-lr", 0.5, "--bonus-window", 2, "--out", run)
    assert result.exit_code == 0, result.output
    with open(run / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    lams = [float(row["opcost/lam"]) for row in rows]
    constrained = [row for row in rows if row.get("opcost/constraint")]
    assert lams[-1] > 0 and constrained  # lam rose from 0 towards predicting 0.9 of the steps
    assert all(float(row["opcost/constraint_target"]) == 0.9 for row in constrained)


@pytest.fixture(scope="module")
def base_run(tmp_path_factory) -> Path:
    """A finished lam = 0 run, evaluated (success 0 on this budget: forks below need --bonus-after 0)."""
    run = tmp_path_factory.mktemp("base") / "lam0"
    assert invoke("train", ENV, "--steps", 32, *TINY, "--out", run).exit_code == 0
    assert invoke("eval", run, "--episodes", 2).exit_code == 0
    return run


def test_a_fork_starts_from_the_base_policy_with_the_trade_off_on(base_run, tmp_path, monkeypatch):
    fork = tmp_path / "fork"
    with monkeypatch.context() as patch:
        updates = parameters_at_updates(patch)
        result = invoke("train", ENV, "--steps", 32, *TINY, "--from", base_run, "--bonus-after", 0, "--lam", 0.5,
                        "--cost-form", "charge", "--out", fork)
    assert result.exit_code == 0, result.output
    base = OpCostPPO.load(base_run / "model.zip").policy.state_dict()
    assert all(th.equal(updates[0][key], value) for key, value in base.items())
    assert json.loads((fork / "config.json").read_text())["config"]["fork_from"] == str(base_run)
    assert json.loads((fork / "run.json").read_text())["bonus_switched_at"] == 0


def test_a_fork_whose_gate_counts_the_steps_since_observed_starts_from_the_base(base_run, tmp_path, monkeypatch):
    fork = tmp_path / "fork"
    with monkeypatch.context() as patch:
        updates = parameters_at_updates(patch)
        result = invoke("train", ENV, "--steps", 32, *TINY, "--from", base_run, "--bonus-after", 0, "--lam", 0.5,
                        "--cost-form", "charge", "--env-kwargs", '{"count_since_observed": 4}', "--out", fork)
    assert result.exit_code == 0, result.output
    base, start = OpCostPPO.load(base_run / "model.zip").policy.state_dict(), updates[0]
    assert all(th.equal(start[key], value) for key, value in base.items() if key != "gate_net.0.weight")
    assert th.equal(start["gate_net.0.weight"][:, :16], base["gate_net.0.weight"])
    assert start["gate_net.0.weight"].shape == (64, 16 + 5) and th.count_nonzero(start["gate_net.0.weight"][:, 16:]) == 0
    assert invoke("eval", fork, "--episodes", 2).exit_code == 0


def test_a_fork_whose_gate_reads_the_foreseen_error_starts_from_the_base_and_fits_the_head(base_run, tmp_path,
                                                                                         monkeypatch):
    fork = tmp_path / "fork"
    with monkeypatch.context() as patch:
        updates = parameters_at_updates(patch)
        result = invoke("train", ENV, "--steps", 96, *TINY, "--from", base_run, "--bonus-after", 0,
                        "--target-prediction", 0.5, "--gate-reads-foreseen-error", "--out", fork)
    assert result.exit_code == 0, result.output
    base, start = OpCostPPO.load(base_run / "model.zip").policy.state_dict(), updates[0]
    assert all(th.equal(start[key], value) for key, value in base.items() if key != "gate_net.0.weight")
    assert start["gate_net.0.weight"].shape == (64, 16 + 1) and th.count_nonzero(start["gate_net.0.weight"][:, 16:]) == 0
    assert {key for key in start if key not in base} == {f"error_net.{i}.{p}" for i in (0, 2) for p in ("weight", "bias")}
    with open(fork / "progress.csv") as f:
        losses = [float(row["train/foresight_loss"]) for row in csv.DictReader(f) if row["train/foresight_loss"]]
    assert losses and all(math.isfinite(loss) and loss > 0 for loss in losses)
    assert OpCostPPO.load(fork / "model.zip").policy.gate_reads_foreseen_error
    assert invoke("eval", fork, "--episodes", 2).exit_code == 0


def test_a_fork_that_trains_only_the_gate_keeps_the_base_actor_and_predictor(base_run, tmp_path):
    fork = tmp_path / "fork"
    result = invoke("train", ENV, "--steps", 64, *TINY, "--from", base_run, "--bonus-after", 0,
                    "--target-prediction", 0.5, "--train-only-gate", "--out", fork)
    assert result.exit_code == 0, result.output
    base, trained = (OpCostPPO.load(run / "model.zip").policy.state_dict() for run in (base_run, fork))
    changed = {key for key in base if not th.equal(base[key], trained[key])}
    assert changed and all(key.startswith(("gate_net.", "value_net.")) for key in changed)
    assert invoke("eval", fork, "--episodes", 2).exit_code == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (("--from", "no/such/run"), "no/such/run is not a run folder"),
        (("--from", "{trained}"), "it trained with a trade-off on; fork a lam = 0 run"),
        (("--from", "{base}", "--bonus-after", 0.9), "it is not solved (success 0.0 in its eval.json, below 0.9)"),
        (("--from", "{base}", "--bonus-metric", "return", "--bonus-after", 5), "it is not solved (return_ext"),
        (("--from", "{base}", "--bonus-metric", "return"), "on the return: give --bonus-after"),
        (("--from", "{base}", "--bonus-after", 0, "--hidden-size", 32), "its --hidden-size differ from this run's"),
        (("--from", "{base}", "--bonus-after", 0, "--pixel-channels", "[16, 32, 32]"),
         "its --pixel-channels differ from this run's"),
        (("--from", "{base}", "--bonus-after", 0, "--pixel-dtype", "bfloat16"), "its --pixel-dtype differ from this run's"),
        (("--from", "{base}", "--curriculum", '[{"size": 5}]'), "a fork starts from a solved run: it takes no curriculum"),
        (("--from", "{base}", "--bonus-after", 0, "--env-kwargs", '{"progress_reward": 0.5}'),
         "its --env-kwargs differ from this run's"),
        (("--train-only-gate",), "--train-only-gate trains the learned gate of a fork alone"),
        (("--from", "{base}", "--bonus-after", 0, "--train-only-gate", "--random-gate", 0.5),
         "--train-only-gate trains the learned gate of a fork alone"),
    ],
)
def test_forks_that_are_refused(args, message, base_run, trained_run, tmp_path):
    args = [str(a).replace("{base}", str(base_run)).replace("{trained}", str(trained_run)) for a in args]
    result = invoke("train", ENV, *TINY, "--lam", 0.5, "--cost-form", "charge", *args, "--out", tmp_path / "fork")
    assert result.exit_code == 2 and message in " ".join(result.output.split())
    assert not (tmp_path / "fork").exists()


def test_a_fork_on_the_return_needs_the_return_it_gives(base_run, tmp_path):
    solved = json.loads((base_run / "eval.json").read_text())["return_ext"]["mean"]
    fork = tmp_path / "fork"
    result = invoke("train", ENV, "--steps", 32, *TINY, "--from", base_run, "--bonus-metric", "return",
                    "--bonus-after", solved, "--lam", 0.5, "--out", fork)
    assert result.exit_code == 0, result.output
    assert (fork / "model.zip").is_file()


def test_a_fork_of_an_unfinished_run_is_refused(base_run, tmp_path):
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    (unfinished / "config.json").write_text((base_run / "config.json").read_text())
    result = invoke("train", ENV, *TINY, "--from", unfinished, "--lam", 0.5, "--out", tmp_path / "fork")
    assert result.exit_code == 2 and "it has not finished training" in result.output


def test_an_annealed_learning_rate_falls_linearly_to_zero_over_the_run(tmp_path):
    run = tmp_path / "run"
    result = invoke("train", ENV, "--steps", 96, *TINY, "--learning-rate", 0.003, "--anneal-lr", "--out", run)
    assert result.exit_code == 0, result.output
    with open(run / "progress.csv") as f:
        rates = [float(row["train/learning_rate"]) for row in csv.DictReader(f) if row.get("train/learning_rate")]
    # after 32 and 64 of 96 steps (SB3 logs an update at the next rollout: the last, at 0, is not logged)
    assert rates == pytest.approx([0.003 * 2 / 3, 0.003 * 1 / 3])


def test_a_held_gate_starts_from_the_given_observe_probability(tmp_path):
    run = tmp_path / "run"
    assert invoke("train", ENV, "--steps", 32, *TINY, "--gate-start-observe", 0.8, "--out", run).exit_code == 0
    bias = OpCostPPO.load(run / "model.zip").policy.gate_net[-1].bias  # held at lam = 0: never trained
    th.testing.assert_close(th.softmax(bias, 0), th.tensor([0.8, 0.2]))


def test_use_threads_takes_half_the_free_cores_or_the_count_given(monkeypatch):
    import os

    from opcost_gym.experiment import use_threads

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)))
    previous = th.get_num_threads()
    try:
        for load, expected in ((0.2, 4), (2.4, 3), (7.6, 1)):
            monkeypatch.setattr(os, "getloadavg", lambda load=load: (load, 0.0, 0.0))
            assert use_threads() == expected and th.get_num_threads() == expected
        assert use_threads(2) == 2 and th.get_num_threads() == 2
        with pytest.raises(ValueError, match="threads must be >= 1, actual value: 0"):
            use_threads(0)
    finally:
        th.set_num_threads(previous)


# a bad value for every TrainConfig field that has one (booleans and the seed take any value)
BAD_VALUES = {
    "algo": "ppo", "steps": -5, "n_envs": 0, "lam": "nan", "bonus_after": 1.5, "bonus_metric": "kills",
    "bonus_window": 0, "bonus_ramp": -1, "target_prediction": 1.0, "min_success": 0.0, "min_return": "inf",
    "lam_lr": 0, "lam_kp": -1, "k": 0, "cost_form": "free", "env_kwargs": "[]", "n_steps": 0, "batch_size": 0,
    "n_epochs": 0, "learning_rate": -1, "gamma": 0, "ent_coef": -0.1, "gate_ent_coef": "nan", "prediction_coef": -1,
    "prediction_horizon": 0, "gate_start_observe": 1.0, "hidden_size": 0, "pixel_channels": "[1, 2]",
    "pixel_dtype": "int8", "update_rule": "sum", "checkpoint_every": 0, "sequence_length": 5, "random_gate": 2, "random_pathways": "[1, 1]", "curriculum": "{}",
    "curriculum_after": 2, "fork_from": "no/such/run", "gate": "oracle", "pathway_energies": "[1]",
    "foreseen_target": "oracle",
}
# the last four are refused only beside other options (above)
ANY_VALUE = {"env_id", "seed", "subprocess_envs", "asynchronous", "hold_gate", "detach_critics", "anneal_lr", "two_sided",
             "random_gate_periodic", "gate_reads_foreseen_error", "train_only_gate"}


def test_every_train_option_given_a_bad_value_exits_2_in_one_line_and_makes_no_folder(tmp_path):
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    assert fields == set(BAD_VALUES) | ANY_VALUE  # a new field needs its bad value here
    for name, value in BAD_VALUES.items():
        flag = "--from" if name == "fork_from" else "--" + name.replace("_", "-")
        result = invoke("train", ENV, flag, value, "--out", tmp_path / "run")
        lines = result.output.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (name, result.output)
        assert not (tmp_path / "run").exists(), name


@pytest.mark.parametrize("env_id", sorted(i for i, s in gym.registry.items() if str(s.entry_point).startswith("opcost_gym")))
def test_every_env_keyword_of_every_preset_given_a_bad_value_exits_2_naming_it(env_id, tmp_path):
    for key in gym.spec(env_id).kwargs:
        for value in ("bogus", -1):
            result = invoke("train", env_id, "--env-kwargs", json.dumps({key: value}), "--out", tmp_path / "run")
            lines = result.output.strip().splitlines()
            assert result.exit_code == 2 and len(lines) == 1 and key in lines[0], (key, value, result.output)
            assert not (tmp_path / "run").exists()


def ray_jobs_training(run: Path) -> list[int]:
    """The Ray workers running a job that holds ``run`` open (its training lock): this test's, not
    those of another test running beside it."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if cmdline.read_bytes().startswith(b"ray::_job") and any(
                    Path(os.readlink(fd)) == run.resolve() for fd in (cmdline.parent / "fd").iterdir()):
                found.append(int(cmdline.parent.name))
        except OSError:  # the process ended while we looked
            continue
    return found


@pytest.mark.slow  # a Ray instance of its own: 90 s alone, and beyond 300 s once on a loaded machine
def test_a_ray_job_whose_worker_is_killed_is_retried_from_its_checkpoint(tmp_path):
    pytest.importorskip("ray", reason="Ray is not installed: pip install 'opcost_gym[ray]'")
    out = tmp_path / "sweep"
    args = ["sweep", ENV, "--lam", 0, "--seeds", 1, "--steps", 6000, "--checkpoint-every", 64, *TINY, "--episodes", 2,
            "--backend", "ray", "--out", out]
    sweep = subprocess.Popen([sys.executable, "-m", "opcost_gym.cli", *map(str, args)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    run = RunFolder(out / "lam0_seed0")
    wait_for(lambda: run.state_file.is_file() and ray_jobs_training(run.path), seconds=180)
    for pid in ray_jobs_training(run.path):
        os.kill(pid, signal.SIGKILL)  # as a lost node or the OOM killer would
    out_text, err = sweep.communicate(timeout=300)
    assert sweep.returncode == 0, err
    summary = run.read_summary()
    assert summary["resumed_at"] and summary["num_timesteps"] >= 6000
    assert (out / "sweep.md").read_text().splitlines()[4].endswith("| 1 |")  # the row's resumed job


def descendants_of(pid: int) -> list[int]:
    found, frontier = [], [pid]
    while frontier:
        children = children_of(frontier.pop())
        found += children
        frontier += children
    return found


@pytest.mark.slow  # a Ray instance of its own, as above
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads processes from /proc")
def test_a_ray_sweep_stopped_by_sigterm_checkpoints_its_jobs_leaves_no_process_and_resumes(tmp_path):
    pytest.importorskip("ray", reason="Ray is not installed: pip install 'opcost_gym[ray]'")
    out = tmp_path / "sweep"
    args = [sys.executable, "-m", "opcost_gym.cli", "sweep", ENV, "--lam", "0", "--seeds", "2", "--steps", "20000",
            "--checkpoint-every", "1000000", *TINY, "--episodes", "2", "--backend", "ray", "--out", str(out)]
    sweep = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs = [RunFolder(out / f"lam0_seed{seed}") for seed in (0, 1)]
    wait_for(lambda: all(run.progress_file().is_file() for run in runs), seconds=240)  # both have trained
    processes = descendants_of(sweep.pid)  # the local Ray instance and its workers
    sweep.send_signal(signal.SIGTERM)
    assert sweep.wait(timeout=200) == 128 + signal.SIGTERM
    wait_for(lambda: not any(is_running(pid) for pid in processes), seconds=30)
    steps = [json.loads(run.state_file.read_text())["num_timesteps"] for run in runs]
    assert all(0 < n < 20000 for n in steps), steps  # written on the signal: the periodic checkpoint is beyond the run
    again = subprocess.run(args, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-2000:]
    assert all(run.read_summary()["resumed_at"] == [n] for run, n in zip(runs, steps))
    assert (out / "sweep.md").read_text().splitlines()[4].endswith("| 2 |")
