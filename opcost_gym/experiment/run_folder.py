"""The run folder: where a training run keeps everything, and the one place that knows its layout.

A run folder holds:

* ``config.json``: the ``TrainConfig`` and the package versions;
* ``model.zip`` and ``run.json`` (steps, training seconds, when the bonus came on, the curriculum's
  stages), both written when training finishes;
* ``checkpoints/``: ``model.zip``, ``state.json`` and ``resume.pkl`` of the latest checkpoint
  (see ``opcost_gym.experiment.checkpoint``);
* ``monitor/`` (SB3 ``Monitor`` CSVs; ``monitor/stage<i>/`` for each curriculum stage),
  ``progress.csv`` (and a ``progress_from_<step>.csv`` for each resume) and ``tb/`` (TensorBoard);
  other modules reach these through ``RunFolder``'s attributes and methods, never by name;
* ``failed.json``, where an error (the env's, say) ended training: its type and message;
* ``gate.pt``, for a run whose pathways a ``ForeseenErrorGate`` chooses (``TrainConfig.gate``);
* after ``evaluate``: ``eval.json``, ``traces.csv`` and, for pixel envs, ``frames.npz``.

JSON files hold no paths but ones relative to the run folder.
"""

from __future__ import annotations

import fcntl
import importlib.util
import json
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from opcost_gym.experiment.config import TrainConfig, package_versions

__all__ = ["RunFolder", "RunError", "write_atomic"]


class RunError(Exception):
    """A run folder that cannot be used as asked (used, missing, corrupted, unfinished)."""


def write_atomic(path: Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` so that a reader never sees half a file."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _write_json(path: Path, value: Any) -> None:
    write_atomic(path, json.dumps(value, indent=2).encode())


class RunFolder:
    """The files of the run folder at ``path``."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.config_file = self.path / "config.json"
        self.model_file = self.path / "model.zip"
        self.summary_file = self.path / "run.json"
        self.eval_file = self.path / "eval.json"
        self.traces_file = self.path / "traces.csv"
        self.frames_file = self.path / "frames.npz"
        self.video_stem = self.path / "episodes"  # .mp4, or .gif
        self.monitor_dir = self.path / "monitor"
        self.checkpoint_dir = self.path / "checkpoints"
        self.checkpoint_model_file = self.checkpoint_dir / "model.zip"
        self.state_file = self.checkpoint_dir / "state.json"
        self.resume_file = self.checkpoint_dir / "resume.pkl"
        self.gate_file = self.path / "gate.pt"
        self.failed_file = self.path / "failed.json"
        self.tensorboard_dir = self.path / "tb"

    def __str__(self) -> str:
        return str(self.path)

    def progress_file(self, resumed_at: int | None = None) -> Path:
        """``progress.csv``, or for a run resumed at step ``resumed_at`` its own ``progress_from_<step>.csv``."""
        return self.path / ("progress.csv" if resumed_at is None else f"progress_from_{resumed_at}.csv")

    def progress_files(self) -> list[Path]:
        """Every ``progress*.csv``, the first training's first, then each resume's in step order."""
        def resumed_at(path: Path) -> int:
            return -1 if path.name == "progress.csv" else int(path.stem.removeprefix("progress_from_"))

        return sorted(self.path.glob("progress*.csv"), key=resumed_at)

    def stage_monitor_dir(self, stage: int, final: bool) -> Path:
        """Where a curriculum stage's ``Monitor`` CSVs go: ``monitor/stage<i>/``, the run's own env ``monitor/``."""
        return self.monitor_dir if final else self.monitor_dir / f"stage{stage}"

    def is_used(self) -> bool:
        """Whether ``path`` is a file or a folder with something in it."""
        return self.path.is_file() or (self.path.exists() and any(self.path.iterdir()))

    def is_unstarted(self) -> bool:
        """Whether the folder holds a run stopped before its first checkpoint: nothing to resume."""
        started = (self.state_file, self.model_file)  # state.json, written last, completes a checkpoint
        return self.config_file.is_file() and not any(path.is_file() for path in started)

    def create(self, config: TrainConfig) -> None:
        """Makes the folder and writes ``config.json``; a run stopped before its first checkpoint is
        cleared first. ``RunError`` if the folder is in use otherwise."""
        if self.is_used():
            if not self.is_unstarted():
                raise RunError(f"{self.path} is not an empty folder; choose a new one, or resume a run with --resume")
            with self.training_lock():  # not while another process starts it
                shutil.rmtree(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        _write_json(self.config_file, {"config": config.to_json(), "versions": package_versions()})

    @contextmanager
    def training_lock(self) -> Iterator[None]:
        """Holds an exclusive lock on the folder while this process trains in it; ``RunError`` if
        another process holds it (two trainings of one folder would overwrite each other's files)."""
        if not self.path.is_dir():
            raise RunError(f"{self.path} is not a run folder: it has no {self.config_file.name}")
        folder = os.open(self.path, os.O_RDONLY)
        try:
            try:
                fcntl.flock(folder, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RunError(f"{self.path} is being trained by another process") from None
            yield
        finally:
            os.close(folder)

    def is_training(self) -> bool:
        """Whether another process holds the folder's training lock."""
        if not self.path.is_dir():
            return False
        folder = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(folder, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(folder)  # closing the descriptor releases a lock taken here
        return False

    def mark_failed(self, error: BaseException) -> None:
        """Writes ``failed.json``: the error that ended training (its last checkpoint stays resumable)."""
        _write_json(self.failed_file, {"error": type(error).__name__, "message": str(error)})

    def set_aside_finished(self) -> Path:
        """Moves the finished run's model, summary and evaluation into ``finished_at_<steps>/``, with a
        copy of its ``config.json``, so that a run trained on keeps them as a run folder of their own;
        returns that folder."""
        steps = self.read_summary()["num_timesteps"]
        aside = self.path / f"finished_at_{steps}"
        aside.mkdir()
        shutil.copy2(self.config_file, aside / self.config_file.name)
        for path in (self.model_file, self.summary_file, self.eval_file, self.traces_file, self.frames_file,
                     *self.path.glob(f"{self.video_stem.name}.*")):
            if path.is_file():
                os.replace(path, aside / path.name)
        moved = RunFolder(aside)
        if moved.eval_file.is_file():  # it names the folder it evaluated: now this one
            report = json.loads(moved.eval_file.read_text())
            moved.write_eval({key: value for key, value in report.items() if key != "run"})
        return aside

    def set_steps(self, steps: int) -> None:
        """Rewrites ``config.json`` with ``steps``, the env steps the run trains in all."""
        record = json.loads(self.config_file.read_text())
        record["config"]["steps"] = steps
        _write_json(self.config_file, record)

    def read_config(self) -> TrainConfig:
        """The run's config; ``RunError`` if it is missing or unreadable."""
        if not self.config_file.is_file():
            raise RunError(f"{self.path} is not a run folder: it has no {self.config_file.name}")
        try:
            record = json.loads(self.config_file.read_text())["config"]
        except (ValueError, KeyError, TypeError) as error:
            raise RunError(f"{self.config_file} is corrupted: {error}") from error
        module, colon, _ = str(record.get("env_id", "")).partition(":")
        if colon and importlib.util.find_spec(module.split(".")[0]) is None:
            raise RunError(f"{self.path} trained on {record['env_id']!r}, whose module {module!r} is not importable "
                           f"from here: run from the folder that holds it, or add that folder to PYTHONPATH")
        try:
            return TrainConfig(**record)
        except (ValueError, KeyError, TypeError) as error:
            raise RunError(f"{self.config_file} is corrupted: {error}") from error

    def trained_model_file(self) -> Path:
        """``model.zip``, or the latest checkpoint's of an unfinished run; ``RunError`` if neither."""
        for path in (self.model_file, self.checkpoint_model_file):
            if path.is_file():
                return path
        raise RunError(f"{self.path} has no model: neither {self.model_file.name} nor a checkpoint")

    def read_state(self) -> dict[str, Any]:
        """The latest checkpoint's state; ``RunError`` if the run finished or has no checkpoint."""
        if self.model_file.is_file():
            steps = self.read_summary()["num_timesteps"]
            raise RunError(f"{self.path} has finished training at {steps} steps: nothing to resume "
                           f"(--until N, above {steps}, trains it on to N steps)")
        if not self.state_file.is_file():
            raise RunError(f"{self.path} has no checkpoint to resume from")
        try:
            return json.loads(self.state_file.read_text())
        except ValueError as error:
            raise RunError(f"{self.state_file} is corrupted: {error}") from error

    def write_checkpoint(self, save_model: Callable[[Path], None], resume: bytes, state: dict[str, Any]) -> None:
        """Writes a checkpoint: its model (through ``save_model(path)``), ``resume.pkl`` and
        ``state.json``, each in full to a file of its own first, then all three in place of the last
        checkpoint's, ``state.json`` last; a write that fails (a full disk) leaves the last one whole."""
        self.checkpoint_dir.mkdir(exist_ok=True)
        model, resume_file, state_file = (final.with_name(final.stem + ".tmp" + final.suffix)
                                          for final in (self.checkpoint_model_file, self.resume_file, self.state_file))
        staged = {model: self.checkpoint_model_file, resume_file: self.resume_file, state_file: self.state_file}
        try:
            save_model(model)
            resume_file.write_bytes(resume)
            state_file.write_text(json.dumps(state, indent=2))
        except BaseException:
            for path in staged:
                path.unlink(missing_ok=True)
            raise
        for path, final in staged.items():
            os.replace(path, final)

    def read_summary(self) -> dict[str, Any]:
        """``run.json``; ``RunError`` if the run has not finished training."""
        if not self.summary_file.is_file():
            raise RunError(f"{self.path} has no {self.summary_file.name}: it has not finished training")
        return json.loads(self.summary_file.read_text())

    def write_summary(self, summary: dict[str, Any]) -> None:
        _write_json(self.summary_file, summary)

    def stages_passed(self) -> list[int]:
        """The steps at which a curriculum run passed its stages (from ``run.json``, or the
        checkpoint's state while it trains)."""
        for path in (self.summary_file, self.state_file):
            if path.is_file():
                return json.loads(path.read_text()).get("stages_passed_at", [])
        return []

    def read_eval(self) -> dict[str, Any]:
        """``eval.json``; ``RunError`` if the run has not been evaluated, or the file is unreadable or
        names another run (one copied in from elsewhere)."""
        if not self.eval_file.is_file():
            raise RunError(f"{self.path} has no {self.eval_file.name}: run `opcost eval {self.path}` first")
        try:
            report = json.loads(self.eval_file.read_text())
        except ValueError as error:
            raise RunError(f"{self.eval_file} is corrupted: {error}") from error
        if report.get("run", self.path.name) != self.path.name:
            raise RunError(f"{self.eval_file} is the evaluation of another run, {report['run']!r}: run "
                           f"`opcost eval {self.path}` again")
        return report

    def write_eval(self, report: dict[str, Any]) -> None:
        """Writes ``eval.json``, naming the run by its folder's name."""
        _write_json(self.eval_file, {"run": self.path.name, **report})
