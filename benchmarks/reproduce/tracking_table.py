"""The learned gate on ``OpCost-Tracking-v0`` beside the computed optimum: per seed, the expected
cost of an episode (squared errors plus the price of each measurement, from the run's
``eval.json``) and its prediction rate, against ``optimal_schedule``'s, the best regular beat's
and a coin's at the learned rate (the last two under the Kalman filter, so bounds for those gates:
a learned actor estimates no better than the filter).

    python benchmarks/reproduce/tracking_table.py [FOLDER]   # default: benchmarks/results/tracking/a0.9_price2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from opcost_gym.envs.tracking import best_period, optimal_schedule, schedule_cost
from opcost_gym.experiment import RunFolder

DEFAULT = Path(__file__).resolve().parents[1] / "results" / "tracking" / "a0.9_price2"
DEFAULTS = {"a": 1.0, "q": 1.0, "r": 0.1, "p0": 1.0, "horizon": 50}  # tracking()'s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", type=Path, default=DEFAULT)
    folder = parser.parse_args().folder
    print("| seed | prediction rate | cost an episode | against the optimum |\n|---|---|---|---|")
    settings = None
    for run in sorted(folder.glob("seed*")):
        config, report = RunFolder(run).read_config(), RunFolder(run).read_eval()
        params = {**DEFAULTS, **{key: value for key, value in config.env_kwargs.items() if key in DEFAULTS}}
        price = config.lam
        optimum = optimal_schedule(**params, price=price)
        costs = [-e["return_ext"] + price * e["op_counts"]["observe"] for e in report["per_episode"]]
        rate = report["prediction_rate"]["mean"]
        print(f"| {run.name} | {rate:.2f} | {np.mean(costs):.1f} | {np.mean(costs) / optimum.cost:.2f}x |")
        settings = params, price, rate
    if settings is None:
        raise SystemExit(f"no evaluated seed runs under {folder}")
    params, price, rate = settings
    optimum = optimal_schedule(**params, price=price)
    period, per_step = best_period(params["a"], params["q"], params["r"], price)
    beat = schedule_cost([(t + 1) % period == 0 for t in range(params["horizon"])], **{k: params[k] for k in "aqr"},
                         p0=params["p0"], price=price)
    draws = np.random.default_rng(0)
    coin = np.mean([schedule_cost(draws.random(params["horizon"]) >= rate, **{k: params[k] for k in "aqr"},
                                  p0=params["p0"], price=price).cost for _ in range(2000)])
    print(f"\nThe optimum (`optimal_schedule`): {optimum.cost:.1f} an episode at prediction {optimum.rate:.2f}; "
          f"a measurement every {period} steps: {beat.cost:.1f} ({per_step:.2f} a step over a long run); "
          f"a coin at the last seed's rate {rate:.2f}: {coin:.1f}; never measuring: "
          f"{schedule_cost([False] * params['horizon'], **{k: params[k] for k in 'aqr'}, p0=params['p0'], price=price).cost:.1f}.")


if __name__ == "__main__":
    main()
