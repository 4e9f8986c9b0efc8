"""Statistics over seeds (rliable's bootstrap interval and interquartile mean) and the figures that
compare methods over seeds."""

import json

import numpy as np
import pytest

from opcost_gym.experiment import RunError
from opcost_gym.experiment.plots import frontier, frontier_points, performance_profile
from opcost_gym.experiment.seeds import interval_text, over_seeds
from tests.test_cli import png_size


def test_over_seeds_gives_the_mean_its_bootstrap_interval_the_iqm_and_the_extremes():
    values = [0.2, 0.9, 0.95, 0.99, 1.0]
    stats = over_seeds(values)
    assert stats["seeds"] == 5 and stats["mean"] == pytest.approx(np.mean(values))
    assert (stats["min"], stats["max"]) == (0.2, 1.0)
    # the middle half of five seeds: a quarter of each end trimmed, by scipy's trim_mean
    assert stats["iqm"] == pytest.approx(np.mean([0.9, 0.95, 0.99]))
    # a resampled mean of five of these values lies between the lowest and the highest possible
    assert 0.2 <= stats["low"] < stats["mean"] < stats["high"] <= 1.0
    assert stats["low"] < 0.7 and stats["high"] > 0.95  # the one failed seed widens the interval
    before = np.random.get_state()
    assert over_seeds(values) == stats  # the bootstrap is seeded
    draw_after = np.random.random()
    np.random.set_state(before)
    assert np.random.random() == draw_after  # and numpy's global generator is left as it was


def test_over_seeds_of_equal_values_and_of_one_seed():
    equal = over_seeds([0.5, 0.5, 0.5])
    assert (equal["low"], equal["mean"], equal["high"], equal["iqm"]) == (0.5, 0.5, 0.5, 0.5)
    one = over_seeds([0.7])
    assert one["seeds"] == 1 and one["low"] is None and one["high"] is None and one["mean"] == 0.7
    assert interval_text(one) == "n/a"
    assert interval_text({"low": 0.25, "high": 0.5}) == "0.25, 0.50"
    assert interval_text({"low": -0.125, "high": 0.5}, "+.3f") == "-0.125, +0.500"


@pytest.mark.parametrize("values", [[], [0.5, float("nan")]])
def test_over_seeds_bad_input(values):
    with pytest.raises(ValueError, match="values must hold a finite number per seed"):
        over_seeds(values)


def evaluated(folder, prediction_rate: float, success: float):
    folder.mkdir(parents=True)
    (folder / "eval.json").write_text(json.dumps({"prediction_rate": {"mean": prediction_rate}, "success": {"mean": success}}))
    return folder


def test_frontier_points_are_each_settings_seeds_in_order_of_prediction_rate(tmp_path):
    methods = {
        "learned": [[evaluated(tmp_path / f"l{s}_{seed}", 0.2 * s + 0.01 * seed, 0.9 - 0.2 * s) for seed in range(3)]
                    for s in (2, 1)],
        "random": [[evaluated(tmp_path / f"r_{seed}", 0.5, 0.5 + 0.1 * seed) for seed in range(2)]],
    }
    points = frontier_points(methods)
    assert [round(p["mean"], 6) for p, _ in points["learned"]] == [0.21, 0.41]  # sorted by prediction rate
    assert [round(s["mean"], 6) for _, s in points["learned"]] == [0.7, 0.5]
    (prediction, success), = points["random"]
    assert prediction["low"] == prediction["high"] == 0.5 and (success["min"], success["max"]) == (0.5, 0.6)
    assert png_size(frontier(methods, tmp_path / "frontier.png")) == (700, 450)
    profile = performance_profile({"learned": methods["learned"][0], "random": methods["random"][0]},
                                  tmp_path / "profile.png", linestyles={"random": "--"})
    assert png_size(profile) == (700, 450)


def test_frontier_bad_input(tmp_path):
    with pytest.raises(ValueError, match="methods must map each name to settings"):
        frontier_points({"learned": [[]]})
    with pytest.raises(RunError, match="has no eval.json"):
        frontier_points({"learned": [[tmp_path]]})
