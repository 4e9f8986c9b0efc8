"""``GroupedSubprocVecEnv``: SB3's ``SubprocVecEnv`` with several envs in each worker process."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnv, VecEnvIndices, VecEnvStepReturn

__all__ = ["GroupedSubprocVecEnv"]


class _WorkerError:
    """An exception raised in a worker, sent back to be raised again in the main process."""

    def __init__(self, error: Exception):
        self.error = error


def _group_worker(remote, parent_remote, env_fns: CloudpickleWrapper) -> None:
    """Serves one group's ``DummyVecEnv``: ``step`` and ``reset`` send what it returns, ``call``
    runs any other of its methods; an exception goes back to the main process."""
    parent_remote.close()
    envs = DummyVecEnv(env_fns.var)
    try:
        while True:
            command, data = remote.recv()
            if command == "close":
                envs.close()
                break
            try:
                remote.send(_serve(envs, command, data))
            except Exception as error:  # noqa: BLE001  (raised again where the call was made)
                remote.send(_WorkerError(error))
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        remote.close()


def _serve(envs: DummyVecEnv, command: str, data) -> Any:
    if command == "step":
        return (*envs.step(data), envs.reset_infos)
    if command == "reset":
        seed, options = data
        if seed is not None:
            envs.seed(seed)
        envs.set_options(options)
        return envs.reset(), envs.reset_infos
    name, args, kwargs = data  # "call"
    return getattr(envs, name)(*args, **kwargs)


def _receive(remote) -> Any:
    result = remote.recv()
    if isinstance(result, _WorkerError):
        raise result.error
    return result


class GroupedSubprocVecEnv(VecEnv):
    """Steps the envs in ``n_processes`` worker processes, each a ``DummyVecEnv`` of a contiguous
    group of them. It returns what a ``DummyVecEnv`` of all the envs returns (seeds, resets,
    ``terminal_observation``), with one pipe round trip per process and step instead of one per env:
    for many envs on few cores, where SB3's ``SubprocVecEnv`` spends its gain on the pipes.

    ``n_processes`` defaults to the cores of this machine (at most one per env). Use it through
    ``make_vec_env(..., vec_env_cls=GroupedSubprocVecEnv, vec_env_kwargs={"n_processes": 2})``;
    ``start_method`` is ``SubprocVecEnv``'s (``forkserver`` where there is one, else ``spawn``)."""

    def __init__(self, env_fns: list[Callable[[], gym.Env]], n_processes: int | None = None,
                 start_method: str | None = None):
        n_processes = min(len(env_fns), os.cpu_count() or 1) if n_processes is None else n_processes
        if not 1 <= n_processes <= len(env_fns):
            raise ValueError(f"n_processes must lie in [1, {len(env_fns)}] (one env at least in each), "
                             f"actual value: {n_processes}")
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        context = mp.get_context(start_method)
        self._groups = [range(group[0], group[-1] + 1) for group in np.array_split(np.arange(len(env_fns)), n_processes)]
        self.remotes, work_remotes = zip(*[context.Pipe() for _ in self._groups])
        self.processes = []
        for work_remote, remote, group in zip(work_remotes, self.remotes, self._groups):
            wrapped = CloudpickleWrapper([env_fns[i] for i in group])
            process = context.Process(target=_group_worker, args=(work_remote, remote, wrapped), daemon=True)
            process.start()
            self.processes.append(process)
            work_remote.close()
        self.waiting = False
        self.closed = False
        observation_space = self._call_group(0, "get_attr", "observation_space", [0])[0]
        action_space = self._call_group(0, "get_attr", "action_space", [0])[0]
        super().__init__(len(env_fns), observation_space, action_space)

    def step_async(self, actions: np.ndarray) -> None:
        for remote, group in zip(self.remotes, self._groups):
            remote.send(("step", actions[group.start:group.stop]))
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        results = [_receive(remote) for remote in self.remotes]
        self.waiting = False
        observations, rewards, dones, infos, reset_infos = zip(*results)
        self.reset_infos = [info for group in reset_infos for info in group]
        return (self._concatenate(observations), np.concatenate(rewards), np.concatenate(dones),
                [info for group in infos for info in group])

    def reset(self):
        for remote, group in zip(self.remotes, self._groups):
            remote.send(("reset", (self._seeds[group.start], self._options[group.start:group.stop])))
        observations, reset_infos = zip(*[_receive(remote) for remote in self.remotes])
        self.reset_infos = [info for group in reset_infos for info in group]
        self._reset_seeds()
        self._reset_options()
        return self._concatenate(observations)

    def close(self) -> None:
        if self.closed:
            return
        if self.waiting:
            for remote in self.remotes:
                remote.recv()
        for remote in self.remotes:
            remote.send(("close", None))
        for process in self.processes:
            process.join()
        for remote in self.remotes:
            remote.close()
        self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        return self._call_each("get_images", None)

    def has_attr(self, attr_name: str) -> bool:
        return all(self._call_group(g, "has_attr", attr_name) for g in range(len(self._groups)))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._call_each("get_attr", indices, attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._call_each("set_attr", indices, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return self._call_each("env_method", indices, method_name, *method_args, **method_kwargs)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._call_each("env_is_wrapped", indices, wrapper_class)

    def _call_group(self, group: int, name: str, *args, **kwargs) -> Any:
        self.remotes[group].send(("call", (name, args, kwargs)))
        return _receive(self.remotes[group])

    def _call_each(self, name: str, indices: VecEnvIndices, *args, **kwargs) -> list[Any]:
        """``DummyVecEnv.<name>`` on each group that holds some of ``indices`` (all envs where None,
        ``get_images`` takes none), the results in the order of ``indices``."""
        wanted = self._get_indices(indices)
        by_env = {}
        for g, group in enumerate(self._groups):
            mine = [i for i in wanted if i in group]
            if not mine:
                continue
            index_kwargs = {} if name == "get_images" else {"indices": [i - group.start for i in mine]}
            results = self._call_group(g, name, *args, **index_kwargs, **kwargs)
            by_env.update(zip(mine, results if results is not None else [None] * len(mine)))
        return [by_env[i] for i in wanted]

    def _concatenate(self, observations):
        if isinstance(observations[0], dict):
            return {key: np.concatenate([obs[key] for obs in observations]) for key in observations[0]}
        if isinstance(observations[0], tuple):
            return tuple(np.concatenate(parts) for parts in zip(*observations))
        return np.concatenate(observations)
