"""The experiment harness around the library: what the ``opcost`` command line and the benchmarks use.

* ``config``: ``TrainConfig``, every setting of a run, and ``make_env``.
* ``run_folder``: ``RunFolder``, the one module that knows a run folder's files, and ``RunError``.
* ``training``: ``train`` a run (with a curriculum, checkpoints and exact resume), ``load_model``, ``use_threads``.
* ``checkpoint``: the checkpoint callback and ``restore``.
* ``evaluation``: ``evaluate`` a run into ``eval.json`` and traces (their facts from the env's family,
  ``opcost_gym.envs.family``).
* ``plots``: the paper's figures from run folders.
* ``sweep``: train and evaluate many configs, locally or on Ray, and tabulate them.
* ``frontier``: the reference gates (``opcost_gym.sb3.gates``) played on runs' models at each rate,
  tabulated and drawn beside learned gates.
"""

from opcost_gym.experiment.config import TrainConfig, make_env
from opcost_gym.experiment.evaluation import episode_steps, evaluate, prediction_rate_by, read_traces
from opcost_gym.experiment.plots import learning_curves, plot_runs
from opcost_gym.experiment.run_folder import RunError, RunFolder
from opcost_gym.experiment.sweep import run_jobs, run_name, sweep
from opcost_gym.experiment.training import load_model, train, use_threads

__all__ = [
    "TrainConfig", "make_env", "RunFolder", "RunError", "train", "load_model", "evaluate", "episode_steps",
    "read_traces", "prediction_rate_by", "plot_runs", "learning_curves", "sweep", "run_jobs", "run_name",
    "use_threads",
]
