"""Episode videos from ``opcost eval --video``: they decode, with a frame per step of the recorded
episodes, each marked with that step's decision."""

import shutil
import sys

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest

from opcost_gym.envs import family_of
from opcost_gym.experiment import RunFolder, read_traces
from opcost_gym.experiment.video import (BORDER, OBSERVED_COLOUR, PREDICTED_COLOUR, decision_frame,
                                         write_video)
from tests.test_cli import ENV, TINY, invoke


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run = tmp_path_factory.mktemp("video") / "run"
    result = invoke("train", ENV, "--steps", 64, "--lam", 0.1, *TINY, "--out", run)
    assert result.exit_code == 0, result.output
    return run


def copy_of(run, folder):
    copy = folder / "copy"
    copy.mkdir()
    for name in ("config.json", "model.zip"):
        shutil.copy(run / name, copy / name)
    return copy


def border_decisions(frames: np.ndarray) -> list[bool]:
    """Whether each frame's border is nearer the observed colour than the predicted one (the codec is lossy)."""
    corner = frames[:, BORDER // 2, BORDER // 2].astype(float)
    return list(np.linalg.norm(corner - OBSERVED_COLOUR, axis=1) < np.linalg.norm(corner - PREDICTED_COLOUR, axis=1))


def test_eval_video_writes_an_mp4_with_a_frame_per_step_marked_with_its_decision(run, tmp_path):
    copy = copy_of(run, tmp_path)
    result = invoke("eval", copy, "--episodes", 3, "--video", 2)
    assert result.exit_code == 0, result.output
    assert f"video: {copy / 'episodes.mp4'}" in result.output
    frames = iio.imread(copy / "episodes.mp4", plugin="FFMPEG", index=None)
    report = RunFolder(copy).read_eval()
    steps = [episode["steps"] for episode in report["per_episode"]]
    assert frames.shape[0] == steps[0] + steps[1]
    assert frames.shape[1] % 16 == 0 and frames.shape[2] % 16 == 0 and frames.shape[3] == 3
    observed = [bool(row["observed"]) for row in read_traces(copy) if row["episode"] < 2]
    assert border_decisions(frames) == observed and not all(observed)

    (tmp_path / "again").mkdir()
    again = copy_of(run, tmp_path / "again")
    assert invoke("eval", again, "--episodes", 3).exit_code == 0
    assert RunFolder(again).read_eval() == report  # recording changes nothing in the evaluation


def test_eval_video_falls_back_to_a_gif_without_ffmpeg(run, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    copy = copy_of(run, tmp_path)
    result = invoke("eval", copy, "--episodes", 1, "--video", 1)
    assert result.exit_code == 0 and f"video: {copy / 'episodes.gif'}" in result.output
    frames = iio.imread(copy / "episodes.gif", index=None)
    assert frames.shape[0] == RunFolder(copy).read_eval()["per_episode"][0]["steps"]
    assert border_decisions(frames[..., :3]) == [bool(row["observed"]) for row in read_traces(copy)]


def test_eval_video_as_a_gif_on_request_replaces_an_earlier_mp4(run, tmp_path):
    copy = copy_of(run, tmp_path)
    assert invoke("eval", copy, "--episodes", 1, "--video", 1).exit_code == 0
    assert (copy / "episodes.mp4").is_file()
    result = invoke("eval", copy, "--episodes", 1, "--video", 1, "--video-format", "gif")
    assert result.exit_code == 0 and f"video: {copy / 'episodes.gif'}" in result.output
    assert not (copy / "episodes.mp4").exists()


def test_eval_video_bad_input(run):
    result = invoke("eval", run, "--episodes", 2, "--video", 3)
    assert result.exit_code == 2 and "error: --video must be at most --episodes (2), actual value: 3" in result.output
    result = invoke("eval", run, "--video", 1, "--video-format", "avi")
    assert result.exit_code == 2 and "'avi' is not one of 'mp4', 'gif'" in " ".join(result.output.replace("│", " ").split())
    with pytest.raises(ValueError, match="^video_format must be one of"):
        write_video([np.zeros((16, 16, 3), np.uint8)], run / "episodes", video_format="avi")


def test_a_frame_shows_the_scene_the_view_and_the_strip_of_decisions():
    env = gym.make(ENV, render_mode="rgb_array")
    env.reset(seed=0)
    scene, view = family_of(env).draw(env)
    assert scene.shape == (256, 256, 3) and view.shape == (224, 224, 3)
    observed, predicted = decision_frame(scene, view, [True]), decision_frame(scene, view, [True, False])
    assert observed.shape == predicted.shape == (288, 496, 3)
    assert (observed[0, 0] == OBSERVED_COLOUR).all() and (predicted[0, 0] == PREDICTED_COLOUR).all()
    inner = slice(BORDER, BORDER + 224), slice(BORDER + 256, BORDER + 256 + 224)
    assert (observed[inner] == view).all() and not (predicted[inner] == view).all()  # the unseen view is greyed


def test_the_strip_gives_a_step_a_cell_for_each_tick_it_took():
    scene = np.zeros((48, 240, 3), np.uint8)
    strip_row = 48 + 2 * BORDER + 8  # a row inside the strip, below the framed body
    one = decision_frame(scene, None, [True, False], ticks=[1, 1])[strip_row]
    slow = decision_frame(scene, None, [True, False], ticks=[3, 1])[strip_row]
    observed_cells = lambda row: int((row == OBSERVED_COLOUR).all(axis=1).sum())
    assert observed_cells(slow) > 2 * observed_cells(one) > 0  # the observation that took 3 ticks is 3 cells wide
    assert (slow == PREDICTED_COLOUR).all(axis=1).sum() == (one == PREDICTED_COLOUR).all(axis=1).sum()


def test_vizdoom_frames_show_the_screen():
    env = gym.make("OpCost-Vizdoom-DefendCenter-v0", render_mode="rgb_array")
    env.reset(seed=0)
    scene, view = family_of(env).draw(env)
    env.close()
    assert view is None and scene.ndim == 3 and scene.shape[2] == 3
