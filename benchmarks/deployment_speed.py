"""A trained policy at deployment: the time of one policy step (``model.predict``, the SB3 call a
deployed agent makes) at one row and at 16 rows, at the policy's learned prediction rate against
always observing, beside the limit ``1 / (1 - p * s)``, where ``s`` is the encoder's share of an
always-observing step. Each committed ViZDoom fork at a budget of 0.7 plays its own episodes once to
record its observations and its gate's choices (and once more with the gate held at observe); the
timing then replays those recordings, interleaved in one process, so the env's time is left out.

    python benchmarks/deployment_speed.py --steps 400 --repeats 5
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch as th

from opcost_gym.experiment import RunFolder, load_model
from opcost_gym.experiment.config import make_env

FORKS = Path(__file__).resolve().parent / "results" / "vizdoom_seeds" / "forks_900k" / "charge_target0.7"


def record(model, env, steps: int, held: bool, seed: int) -> list[dict]:
    """The observations ``model`` sees over ``steps`` steps of its own episodes (its gate held at observe with ``held``)."""
    model.gate_held = held
    obs, _ = env.reset(seed=seed)
    state, start, seen = None, np.ones(1, dtype=bool), []
    for _ in range(steps):
        seen.append({key: np.array(value) for key, value in obs.items()})
        action, state = model.predict(obs, state, start)
        obs, _, terminated, truncated, _ = env.step(action)
        start = np.array([terminated or truncated])
        if terminated or truncated:
            obs, _ = env.reset()
    model.gate_held = False
    return seen


def rows_of(stream: list[dict], rows: int) -> list[dict]:
    """``rows`` copies of ``stream``, each started further on, stacked row by row."""
    shift = len(stream) // rows
    return [{key: np.stack([stream[(t + r * shift) % len(stream)][key] for r in range(rows)]) for key in stream[0]}
            for t in range(len(stream))]


def seconds_per_step(model, steps: list[dict], rows: int) -> float:
    state, start = None, np.zeros(rows, dtype=bool)
    begin = time.perf_counter()
    for obs in steps:
        _, state = model.predict(obs, state, start)
    return (time.perf_counter() - begin) / len(steps)


def encoder_share(model, steps: list[dict], rows: int) -> float:
    """The encoder's share of an always-observing step: its time on the same rows over the step's."""
    policy = model.policy
    encoder = policy.encoder_of(policy.encoder_keys)
    processed = [{key: value for key, value in policy.obs_to_tensor(obs)[0].items() if key in policy.encoder_keys}
                 for obs in steps]  # as predict hands them to the policy: screens channel first
    with th.inference_mode():
        begin = time.perf_counter()
        for batch in processed:
            encoder(batch)
        encoding = (time.perf_counter() - begin) / len(steps)
    return encoding / seconds_per_step(model, steps, rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400, help="steps recorded and replayed per stream")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds; the median is printed")
    args = parser.parse_args()
    th.set_num_threads(1)
    print(f"steps={args.steps} repeats={args.repeats} torch_threads=1")
    print(f"{'fork':6s} {'rows':>4s} {'p':>5s} {'s':>5s} {'observe ms':>10s} {'learned ms':>10s} {'speed-up':>8s} "
          f"{'limit':>6s} {'of limit':>8s}")
    for run in sorted(FORKS.glob("seed*")):
        model = load_model(RunFolder(run))
        env = make_env(RunFolder(run).read_config())
        learned = record(model, env, args.steps, held=False, seed=0)
        observing = record(model, env, args.steps, held=True, seed=0)
        env.close()
        rate = 1 - float(np.mean([obs["observed"][0] for obs in learned]))
        for rows in (1, 16):
            streams = {"observe": rows_of(observing, rows), "learned": rows_of(learned, rows)}
            times: dict[str, list[float]] = {name: [] for name in streams}
            shares = []
            for _ in range(args.repeats):
                model.gate_held = True
                times["observe"].append(seconds_per_step(model, streams["observe"], rows))
                shares.append(encoder_share(model, streams["observe"], rows))
                model.gate_held = False
                times["learned"].append(seconds_per_step(model, streams["learned"], rows))
            observe, gated, share = (float(np.median(v)) for v in (times["observe"], times["learned"], shares))
            speed_up, limit = observe / gated, 1 / (1 - rate * share)
            print(f"{run.name:6s} {rows:4d} {rate:5.2f} {share:5.2f} {observe * 1e3:10.2f} {gated * 1e3:10.2f} "
                  f"{speed_up:8.2f} {limit:6.2f} {speed_up / limit:8.2f}")


if __name__ == "__main__":
    main()
