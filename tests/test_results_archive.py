"""``make results-archive``: a model without its optimizer's moments loads and evaluates to the same
episodes as the committed one."""

import importlib.util
import shutil
from pathlib import Path

from opcost_gym.experiment import RunFolder, evaluate

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("results_archive", REPO / "benchmarks" / "results_archive.py")
results_archive = importlib.util.module_from_spec(spec)
spec.loader.exec_module(results_archive)

RUN = REPO / "benchmarks" / "results" / "dynamic_obstacles_seeds" / "base_held_predloss" / "lam0_seed0"


def test_an_archived_model_is_smaller_and_evaluates_to_the_same_episodes(tmp_path):
    committed, archived = tmp_path / "committed", tmp_path / "archived"
    for run in (committed, archived):
        run.mkdir()
        shutil.copy(RUN / "config.json", run / "config.json")
    shutil.copy(RUN / "model.zip", committed / "model.zip")
    (archived / "model.zip").write_bytes(results_archive.without_optimizer_moments((RUN / "model.zip").read_bytes()))
    assert (archived / "model.zip").stat().st_size < 0.6 * (committed / "model.zip").stat().st_size
    for run in (committed, archived):
        evaluate(run, episodes=3)
    assert RunFolder(archived).read_eval()["per_episode"] == RunFolder(committed).read_eval()["per_episode"]
