"""Wrap any Gymnasium env and drive it with a scripted gate: observe or glance every third step, predict otherwise.

    python examples/wrap_your_env.py
"""

import gymnasium as gym

from opcost_gym import OpCostWrapper, Pathway

OBSERVE, GLANCE, PREDICT = 0, 1, 2

env = OpCostWrapper(
    gym.make("CartPole-v1"),
    pathways=[
        Pathway("observe", time_cost=2, energy_cost=4.0, observes=True),  # the world moves on while it encodes
        Pathway("glance", time_cost=1, energy_cost=2.0, observes=True),
        Pathway("predict", time_cost=1, energy_cost=1.0, observes=False),
    ],
    lam=0.1,
)
obs, info = env.reset(seed=0)
done, step = False, 0
while not done:
    pole_angle = obs["obs"][2] if obs["observed"][0] else 0.0  # a masked step shows zeros
    push = int(pole_angle > 0)
    op = OBSERVE if step % 6 == 0 else GLANCE if step % 3 == 0 else PREDICT
    obs, reward, terminated, truncated, info = env.step([op, push])
    done = terminated or truncated
    step += 1
summary = info["opcost_episode"]
print(f"{summary['steps']} steps over {summary['ticks']} ticks, energy {summary['energy']:.0f}, "
      f"prediction rate {summary['prediction_rate']:.2f}, pathways {summary['op_counts']}")
