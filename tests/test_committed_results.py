"""The committed results under ``benchmarks/results/``: portable JSON, and models that re-evaluate to
the ``eval.json`` beside them (slow: ``make test-slow``)."""

import json
import shutil
from pathlib import Path

import pytest

from opcost_gym.experiment import RunFolder, evaluate

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
RUNS = sorted(path.parent for path in RESULTS.rglob("model.zip") if "checkpoints" not in path.parts)
# eval.json of runs under dynamic_obstacles_seeds/, evaluated again on 500 other episodes
MORE_EPISODES = RESULTS / "dynamic_obstacles_seeds" / "eval_500_episodes"
REEVALUATIONS = sorted(MORE_EPISODES.rglob("*.json"))


def strings(value):
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for key, item in value.items():
            yield key
            yield from strings(item)
    elif isinstance(value, list):
        for item in value:
            yield from strings(item)


def test_committed_json_holds_no_absolute_path():
    files = sorted(RESULTS.rglob("*.json"))
    assert len(files) > len(RUNS) > 0
    for path in files:
        absolute = [text for text in strings(json.loads(path.read_text())) if text.startswith(("/", "~"))]
        assert absolute == [], path


@pytest.mark.slow
@pytest.mark.parametrize("run", RUNS, ids=[str(run.relative_to(RESULTS)) for run in RUNS])
def test_committed_model_re_evaluates_to_its_eval_json(run, tmp_path):
    assert_re_evaluates(run, RunFolder(run).read_eval(), tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("saved", REEVALUATIONS, ids=[str(path.relative_to(MORE_EPISODES)) for path in REEVALUATIONS])
def test_committed_model_re_evaluates_to_its_evaluation_on_more_episodes(saved, tmp_path):
    run = MORE_EPISODES.parent / saved.relative_to(MORE_EPISODES).with_suffix("")
    assert_re_evaluates(run, json.loads(saved.read_text()), tmp_path)


def assert_re_evaluates(run: Path, committed: dict, tmp_path: Path) -> None:
    copy = tmp_path / run.name
    copy.mkdir()
    for name in ("config.json", "model.zip", "gate.pt"):
        if (run / name).is_file():
            shutil.copy(run / name, copy / name)
    evaluate(copy, episodes=committed["episodes"], seed=committed["seed"], deterministic=committed["deterministic"])
    again = RunFolder(copy).read_eval()
    assert {key: again[key] for key in committed} == committed  # what it holds; newer files hold more


def test_the_committed_cost_tables_are_what_the_runs_give():
    import subprocess
    import sys

    script = RESULTS.parent / "reproduce" / "cost_table.py"
    built = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, check=True, timeout=600).stdout
    assert (RESULTS / "cost_tables.md").read_text() == built, "run `python benchmarks/reproduce/cost_table.py --write`"
