"""Reference gates for a trained ``OpCostPolicy``: what its actor and predictor can do at a rate.

Each gate replaces the policy's own gate head and decides, step by step, whether the next hidden
state comes from the encoder or the predictor.

* ``CoinGate`` and ``PeriodicGate``: the floor, deciding without looking (deployable).
* ``RankedGate``: the model's own gate head, its steps ranked by the probability it gives predicting
  and thresholded at the rate instead of sampled (deployable).
* ``ForeseenErrorGate``: observes where a regression head on ``(h_t, a_t)`` foresees that the coming
  prediction would change the actor's choice (deployable); ``fit_foreseen_error`` trains the head, on
  the realised error, on the ``ExpectedErrorGate``'s or on the ``LookaheadGate``'s worth.
* ``HindsightGate``: sees both the encoding and the prediction at every step and predicts where they
  differ least, by the actor's KL or the latent error (evaluation only: the bound).
* ``ExpectedErrorGate``: predicts where the error is least on average over draws of the coming step
  from copies of the env (evaluation only: the bound of a gate that foresees the error).
* ``LookaheadGate``: predicts where observing is worth the least return over the next steps, played
  out in copies of the env (evaluation only).
* ``play``: episodes of a model under a gate, with each one's success, prediction rate and energy.

A rated gate predicts a fraction ``rate`` of the steps; ``RunningThreshold`` sets its threshold at
that quantile of the recent scores, so the rate holds by construction, with no dual ascent.
"""

from __future__ import annotations

import copy
from collections import deque
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch as th
from torch import nn

from opcost_gym.pathways import first_observing, first_predicting
from opcost_gym.sb3.policy import OpCostPolicy
from opcost_gym.wrappers import REWARD_EXT_KEY, TICKS_KEY, FixedBeat, episode_success

__all__ = ["CoinGate", "PeriodicGate", "RankedGate", "ForeseenErrorGate", "HindsightGate", "ExpectedErrorGate",
           "LookaheadGate", "RunningThreshold", "ForeseenError", "fit_foreseen_error", "play", "HINDSIGHT_SCORES", "FORESEEN_TARGETS",
           "LOOKAHEAD_CONTINUATIONS", "GATE_NAMES", "DEFAULT_GATES"]

HINDSIGHT_SCORES = ("kl", "latent")
FORESEEN_TARGETS = ("realised", "expected", "lookahead")
LOOKAHEAD_CONTINUATIONS = ("coin", "own")
DEFAULT_GATES = ("coin", "periodic", "foreseen", "hindsight-kl", "hindsight-latent")
# asked for by name: a fork's own head thresholded, then the gates that copy the env on every step
GATE_NAMES = (*DEFAULT_GATES, "learned-ranked", "expected-kl", "foreseen-expected", "lookahead", "lookahead-own",
              "foreseen-lookahead")


def _check_rate(rate: float) -> float:
    if not isinstance(rate, (int, float)) or not 0 <= rate <= 1:
        raise ValueError(f"rate must be a prediction rate in [0, 1], actual value: {rate!r}")
    return float(rate)


class RunningThreshold:
    """Predict where a score is at most the ``rate`` quantile of the last ``window`` scores (lower is
    safer to predict); observe until ``warmup`` scores are in. With ``ties``, a generator, a score equal
    to the quantile is predicted with the chance that holds the rate over the window's scores at that
    level, for scores that often tie (a return that observing leaves exactly unchanged)."""

    def __init__(self, rate: float, window: int = 1000, warmup: int = 10, ties: np.random.Generator | None = None):
        self.rate = _check_rate(rate)
        self.scores: deque[float] = deque(maxlen=window)
        self.warmup, self.ties = warmup, ties

    def predicts(self, scores: np.ndarray) -> np.ndarray:
        """For each of ``scores`` (one per env), whether to predict."""
        scores = np.asarray(scores, dtype=float).reshape(-1)
        self.scores.extend(scores.tolist())
        if self.rate == 0 or len(self.scores) < self.warmup:
            return np.zeros(len(scores), dtype=bool)
        threshold = np.inf if self.rate == 1 else np.quantile(self.scores, self.rate)
        predicted = scores <= threshold
        tied = scores == threshold
        if self.ties is not None and tied.any():
            window = np.asarray(self.scores)
            share = (self.rate - np.mean(window < threshold)) / np.mean(window == threshold)
            predicted[tied] = self.ties.random(int(tied.sum())) < share
        return predicted


class Gate(Protocol):
    """``choose_next`` sees the state ``h_t`` and the env action ``a_t`` and says whether step ``t + 1``
    predicts. A ``hindsight`` gate's env observes every step, and its ``choose_seen`` picks the latent
    after seeing both the encoding and the prediction."""

    hindsight: bool

    def reset(self, rng: np.random.Generator) -> None: ...

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool: ...


class CoinGate:
    """Predicts each step with probability ``rate`` (observational dropout)."""

    hindsight = False

    def __init__(self, rate: float):
        self.rate = _check_rate(rate)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool:
        return bool(self.rng.random() < self.rate)


class PeriodicGate:
    """Observes on a fixed beat that predicts a fraction ``rate`` of the steps (``rate = 1 - 1/n``:
    every ``n``-th step observes), its phase drawn at each reset."""

    hindsight = False

    def __init__(self, rate: float):
        self.rate = _check_rate(rate)
        self.beat = FixedBeat(self.rate)

    def reset(self, rng: np.random.Generator) -> None:
        self.beat.restart(rng)

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool:
        return self.beat.predicts()


class RankedGate:
    """Predicts where the model's own gate head gives predicting a probability in the top ``rate`` share
    of its recent steps (of ``predicting_pathway``, the env's first predicting one): the learned gate's
    ranking of the steps, held at ``rate`` by a ``RunningThreshold`` rather than sampled. Deployable:
    the head reads only ``h_t``; a head that also reads ``since_observed`` or a foreseen error is refused."""

    hindsight = False

    def __init__(self, policy: OpCostPolicy, rate: float, predicting_pathway: int, window: int = 1000):
        if policy.gate_keys or policy.error_net is not None:
            raise ValueError("a ranked gate needs a gate head that reads h_t alone (no since_observed or foreseen error)")
        self.predicting_pathway = predicting_pathway
        self.threshold = RunningThreshold(rate, window)

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> np.ndarray:
        with th.inference_mode():
            probs = policy.gate_probs(hidden, {}).double()
        return self.threshold.predicts(-th.log(probs[:, self.predicting_pathway]).numpy())


class HindsightGate:
    """Sees the encoding and the prediction of every step and predicts where they differ least, by
    ``score``: ``"kl"``, the KL of the actor's distribution on the prediction from the one on the
    encoding, or ``"latent"``, the squared distance of the two latents. Needs synchronous pathways
    (the env observes every step, and the world is the same whichever latent the actor reads)."""

    hindsight = True

    def __init__(self, rate: float, score: str = "kl", window: int = 1000):
        if score not in HINDSIGHT_SCORES:
            raise ValueError(f"score must be one of {HINDSIGHT_SCORES}, actual value: {score!r}")
        self.score = score
        self.threshold = RunningThreshold(rate, window)

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool:
        return False

    def choose_seen(self, policy: OpCostPolicy, encoded: th.Tensor, predicted: th.Tensor) -> bool:
        return bool(self.threshold.predicts(realised_error(policy, encoded, predicted, self.score).numpy())[0])


class ExpectedErrorGate:
    """Predicts where the coming prediction's error (``score``, as ``HindsightGate`` measures it),
    averaged over ``samples`` draws of the coming step, is at most the ``rate`` quantile of its recent
    scores. Each draw steps a ``copy.deepcopy`` of ``env``, the env being played, its ``np_random``
    reseeded, with the chosen action. Evaluation only: it reads the env's dynamics but never the
    observation to come, so it chooses as a perfect ``ForeseenError`` head would; it is the bound of a
    gate that foresees the error, as ``HindsightGate`` is the bound of any gate. Needs synchronous
    pathways and an env whose randomness is its ``np_random``."""

    hindsight = False

    def __init__(self, env: gym.Env, rate: float, samples: int = 16, score: str = "kl", window: int = 1000,
                 seed: int = 0):
        if score not in HINDSIGHT_SCORES:
            raise ValueError(f"score must be one of {HINDSIGHT_SCORES}, actual value: {score!r}")
        if not isinstance(samples, int) or samples < 1:
            raise ValueError(f"samples must be an integer >= 1, actual value: {samples!r}")
        self.observe, self.predict = _copyable(env, "an expected-error gate")
        self.env, self.samples, self.score = env, samples, score
        self.threshold = RunningThreshold(rate, window)
        self.draws = np.random.default_rng(seed)

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool:
        return bool(self.threshold.predicts(self.expected_error(policy, hidden, action).numpy())[0])

    def expected_error(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> th.Tensor:
        """The mean over the draws of the error of predicting the step after ``hidden`` and ``action``."""
        draws = []
        for _ in range(self.samples):
            future = copy.deepcopy(self.env)
            future.unwrapped.np_random = np.random.default_rng(self.draws.integers(2**63))
            draws.append(future.step(np.array([self.observe, *action]))[0])
        obs = policy.obs_to_tensor({key: np.stack([d[key] for d in draws]) for key in draws[0]})[0]
        state = hidden.reshape(1, 1, -1).expand(1, self.samples, -1).contiguous()
        starts = th.zeros(self.samples)
        with th.inference_mode():
            encoded, _, _ = policy.unroll(obs, state, starts)
            predicted, _, _ = policy.unroll(_as_predicted(obs, self.predict), state, starts)
            return realised_error(policy, encoded, predicted, self.score).mean().reshape(1)


class LookaheadGate:
    """Predicts where observing the coming step is worth the least return, at most the ``rate``
    quantile of its recent worths. The worth is read from ``samples`` pairs of ``copy.deepcopy``s of
    ``env``, the env being played: each pair shares a reseeded ``np_random``, one copy observes the
    coming step and the other predicts it, then both play ``horizon - 1`` more steps, the actor acting
    and the ``continuation`` choosing: a coin at ``rate`` (``"coin"``), or the model's own gate head
    (``"own"``, for a learned gate's fork: a one-step improvement on the gate its actor trained
    with). The worth is the mean extrinsic return of the observing copies less the predicting
    copies'. Evaluation only: it reads the env's dynamics, never the observation to come. Where the
    one-step ``HindsightGate`` sees a step's error, it sees the run of steps a choice starts. Many
    steps are worth exactly nothing; ties at the threshold are broken at random, so the rate holds.
    Each copy plays ``horizon`` env ticks (steps, where every pathway takes one tick), so where
    observing takes longer the world of both copies moves on as far. Needs an env whose randomness is
    its ``np_random``."""

    hindsight = False

    def __init__(self, env: gym.Env, rate: float, samples: int = 4, horizon: int = 8, continuation: str = "coin",
                 window: int = 1000, seed: int = 0):
        for name, value in (("samples", samples), ("horizon", horizon)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, actual value: {value!r}")
        if continuation not in LOOKAHEAD_CONTINUATIONS:
            raise ValueError(f"continuation must be one of {LOOKAHEAD_CONTINUATIONS}, actual value: {continuation!r}")
        self.observe, self.predict = _copyable(env, "a lookahead gate", any_ticks=True)
        self.env, self.samples, self.horizon, self.continuation = env, samples, horizon, continuation
        self.draws = np.random.default_rng(seed)
        self.threshold = RunningThreshold(rate, window, ties=self.draws)

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool:
        return bool(self.threshold.predicts(np.array([self.worth_of_observing(policy, hidden, action)]))[0])

    def worth_of_observing(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> float:
        """The mean return over ``horizon`` steps of the copies that observe the step after ``hidden`` and
        ``action``, less that of the copies that predict it."""
        n = 2 * self.samples
        copies = []
        for _ in range(self.samples):
            draw = self.draws.integers(2**63)
            for _ in range(2):
                future = copy.deepcopy(self.env)
                future.unwrapped.np_random = np.random.default_rng(draw)
                copies.append(future)
        ops = [self.observe, self.predict] * self.samples
        actions = [action] * n
        state = hidden.reshape(1, 1, -1).expand(1, n, -1).contiguous()
        returns, ticks, alive = np.zeros(n), np.zeros(n, dtype=int), np.ones(n, dtype=bool)
        while True:
            stepped = {}
            for i in np.flatnonzero(alive):
                obs, _, terminated, truncated, info = copies[i].step(np.array([ops[i], *actions[i]]))
                returns[i] += info[REWARD_EXT_KEY]
                ticks[i] += info[TICKS_KEY]
                alive[i] = not (terminated or truncated) and ticks[i] < self.horizon
                stepped[i] = obs
            rows = [i for i in stepped if alive[i]]
            if not rows:
                break
            obs = policy.obs_to_tensor({key: np.stack([stepped[i][key] for i in rows]) for key in stepped[rows[0]]})[0]
            with th.inference_mode():
                latent, last, _ = policy.unroll(obs, state[:, rows], th.zeros(len(rows)))
            state[:, rows] = last
            gate = policy.gate_probs(latent, obs).double().numpy() if self.continuation == "own" else None
            for row, (i, sampled) in enumerate(zip(rows, _sample_actions(policy, latent, self.draws))):
                actions[i] = sampled
                if gate is not None:
                    ops[i] = self.draws.choice(gate.shape[1], p=gate[row] / gate[row].sum())
                else:  # a coin at the rate
                    ops[i] = self.predict if self.draws.random() < self.threshold.rate else self.observe
        return float(returns[0::2].mean() - returns[1::2].mean())


def realised_error(policy: OpCostPolicy, encoded: th.Tensor, predicted: th.Tensor, score: str = "kl") -> th.Tensor:
    """Per row, what predicting instead of observing changes: the actor's KL or the latent error."""
    if score == "latent":
        return ((predicted - encoded) ** 2).sum(dim=1)
    return policy.actor_kl(encoded, predicted)


class ForeseenError(nn.Module):
    """Regresses the error of the coming step, as ``realised_error`` measures it, from the hidden state
    ``h_t`` and the env action ``a_t``: one-hot for each of ``action_dims``' categories, or with
    ``continuous`` the action vector itself (``action_dims`` its length). Fitted by squared error, it
    estimates the expected error, so the steps it picks to predict are those of least expected harm."""

    def __init__(self, hidden_size: int, action_dims: list[int], width: int = 64, continuous: bool = False):
        super().__init__()
        self.action_dims = [int(n) for n in action_dims]
        self.continuous = continuous
        if continuous and len(self.action_dims) != 1:
            raise ValueError(f"a continuous action's action_dims must be [its length], actual value: {action_dims}")
        self.net = nn.Sequential(nn.Linear(hidden_size + sum(self.action_dims), width), nn.Tanh(), nn.Linear(width, 1))

    def features(self, hidden: th.Tensor, action: th.Tensor) -> th.Tensor:
        if self.continuous:
            return th.cat([hidden, action.float()], dim=1)
        one_hot = [nn.functional.one_hot(action[:, i].long(), n).float() for i, n in enumerate(self.action_dims)]
        return th.cat([hidden, *one_hot], dim=1)

    def forward(self, hidden: th.Tensor, action: th.Tensor) -> th.Tensor:
        return self.net(self.features(hidden, action)).flatten()


class ForeseenErrorGate:
    """Observes where ``head`` foresees the coming prediction's error above the ``rate`` quantile of its
    recent foresights. Deployable: it reads only ``h_t`` and ``a_t``. ``choose_next`` takes one row per
    env (``OpCostPPO(gate=...)`` steps several) and returns a bool per row."""

    hindsight = False

    def __init__(self, head: ForeseenError, rate: float, window: int = 1000):
        self.head = head
        self.threshold = RunningThreshold(rate, window)

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> np.ndarray:
        with th.inference_mode():
            foreseen = self.head(hidden, th.as_tensor(np.atleast_2d(action)))
        return self.threshold.predicts(foreseen.numpy())

    def save(self, path) -> None:
        """The head, the rate and the threshold's recent foresights, for ``load``."""
        th.save({"state_dict": self.head.state_dict(), "hidden_size": self.head.net[0].in_features
                 - sum(self.head.action_dims), "action_dims": self.head.action_dims, "width": self.head.net[0].out_features,
                 "continuous": self.head.continuous,
                 "rate": self.threshold.rate, "scores": list(self.threshold.scores)}, path)

    @classmethod
    def load(cls, path) -> "ForeseenErrorGate":
        saved = th.load(path, weights_only=True)
        head = ForeseenError(saved["hidden_size"], saved["action_dims"], saved["width"], saved.get("continuous", False))
        head.load_state_dict(saved["state_dict"])
        gate = cls(head.eval(), saved["rate"])
        gate.threshold.scores.extend(saved["scores"])
        return gate


def play(model, env: gym.Env, gate: Gate, episodes: int, seed: int, record=None) -> list[dict[str, Any]]:
    """Plays ``episodes`` episodes of ``model`` (an ``OpCostPPO`` or ``RecurrentPPO`` with an
    ``OpCostPolicy``) on ``env``, episode ``i`` reset with ``seed + i``, with ``gate`` choosing between the
    first observing pathway and the first predicting one. The actor samples its actions (numpy's
    generator seeded with ``seed``). A deployable gate's choice is the env's pathway, so a predicted
    step is masked; under a hindsight gate the env observes every step and the chosen latent is fed
    on. ``record(hidden, action, encoded_next, predicted_next)``, where given, is called on every step
    of a hindsight gate, for training ``ForeseenError``.

    Returns one dict per episode: ``success``, ``return_ext``, ``steps``, ``predicted``,
    ``prediction_rate``, ``energy`` (of the pathway each step's latent came from) and ``observed``
    (for each step, 1 where its latent was the encoding of the observation the step returned)."""
    policy: OpCostPolicy = model.policy
    pathways = env.get_wrapper_attr("pathways")
    observe, predict = first_observing(pathways), first_predicting(pathways)
    if gate.hindsight and not _one_tick_each(pathways):
        raise ValueError("a hindsight gate needs synchronous pathways of one tick each: its env observes every step")
    rng = np.random.default_rng(seed)
    results = []
    with th.inference_mode():
        for episode in range(episodes):
            gate.reset(rng)
            obs, _ = env.reset(seed=seed + episode)
            hidden = th.zeros(1, 1, policy.hidden_size)
            start = th.ones(1)
            done, info, return_ext, energy, observed = False, {}, 0.0, 0.0, []
            obs_tensor = policy.obs_to_tensor(obs)[0]
            latent, hidden, _ = policy.unroll(obs_tensor, hidden, start, count=True)
            while not done:
                action, = _sample_actions(policy, latent, rng)
                op = predict if np.all(gate.choose_next(policy, latent, action)) and not gate.hindsight else observe
                obs, _, terminated, truncated, info = env.step(np.array([op, *action]))
                done, start = terminated or truncated, th.zeros(1)
                return_ext += info[REWARD_EXT_KEY]
                obs_tensor = policy.obs_to_tensor(obs)[0]
                if gate.hindsight:
                    encoded, encoded_hidden, _ = policy.unroll(obs_tensor, hidden, start, count=True)
                    prediction, prediction_hidden, _ = policy.unroll(_as_predicted(obs_tensor, predict), hidden, start)
                    if record is not None:
                        record(latent, action, encoded, prediction)
                    if gate.choose_seen(policy, encoded, prediction):
                        op, latent, hidden = predict, prediction, prediction_hidden
                    else:
                        latent, hidden = encoded, encoded_hidden
                else:
                    latent, hidden, _ = policy.unroll(obs_tensor, hidden, start, count=True)
                observed.append(int(op != predict))
                energy += pathways[op].energy_cost
            steps, predicted = len(observed), len(observed) - sum(observed)
            results.append({"success": episode_success(info), "return_ext": return_ext, "steps": steps,
                            "predicted": predicted, "prediction_rate": predicted / steps, "energy": energy,
                            "observed": observed})
    return results


def _copyable(env: gym.Env, gate: str, any_ticks: bool = False) -> tuple[int, int]:
    """The first observing and predicting pathways of ``env``, which ``gate`` steps copies of; a
    ``ValueError`` where its copies could not stand for it (unless ``any_ticks``, where pathways of
    more than one tick would make a copy's world another)."""
    pathways = env.get_wrapper_attr("pathways")
    if not any_ticks and not _one_tick_each(pathways):
        raise ValueError(f"{gate} needs synchronous pathways of one tick each: its copies observe")
    try:
        copy.deepcopy(env)
    except Exception as error:
        raise ValueError(f"{gate} needs an env that copy.deepcopy copies: {error}") from error
    return first_observing(pathways), first_predicting(pathways)


def _one_tick_each(pathways) -> bool:
    """Whether every pathway takes one tick, always: the world is the same whichever one a step takes."""
    return not any(p.random_time or p.max_ticks != 1 for p in pathways)


def _as_predicted(obs: dict[str, th.Tensor], predict: int) -> dict[str, th.Tensor]:
    """``obs`` as the predicting pathway ``predict`` would have returned it: nothing observed."""
    return {**obs, "observed": th.zeros_like(obs["observed"]), "op": th.full_like(obs["op"], predict)}


def _sample_actions(policy: OpCostPolicy, latent: th.Tensor, rng: np.random.Generator) -> list[np.ndarray]:
    """The actor's env action from each row of ``latent``, drawn with ``rng`` row by row; a Gaussian's
    clipped to the box."""
    if policy.continuous:
        actor = policy.actor_distribution(latent)
        low, high = policy.action_space.low[1:], policy.action_space.high[1:]
        return [np.clip(rng.normal(mean.numpy(), std.numpy()), low, high).astype(np.float32)
                for mean, std in zip(actor.mean, actor.stddev)]
    logits = policy.actor_logits(latent)
    return [np.array([rng.choice(head.shape[1], p=_probs(head[row:row + 1])) for head in logits])
            for row in range(latent.shape[0])]


def _probs(logits: th.Tensor) -> np.ndarray:
    probs = th.softmax(logits[0].double(), dim=0).numpy()
    return probs / probs.sum()


def fit_foreseen_error(model, env: gym.Env, rate: float, episodes: int = 100, rounds: int = 2, epochs: int = 30,
                       seed: int = 0, score: str = "kl", target: str = "realised", samples: int = 16) -> ForeseenError:
    """Trains a ``ForeseenError`` head for ``model`` by regression on the error (``score``) of every step,
    over ``rounds`` rounds of ``episodes`` episodes on ``env``: the first with the latents chosen by
    the ``target``'s gate at ``rate``, each later one by the head fitted so far, so that it also learns
    the states its own choices lead to. ``target`` is what each step's error is read from:
    ``"realised"``, its realised error, the env observing every step (a ``HindsightGate``);
    ``"expected"``, its mean error over ``samples`` draws from copies of ``env`` (an
    ``ExpectedErrorGate``, for envs that ``copy.deepcopy`` copies), a target without the noise of one
    draw; or ``"lookahead"``, the return that observing it is worth over the next steps (a
    ``LookaheadGate``'s, with its defaults), which sees the run of steps a choice starts. The same
    ``seed`` fits the same head, whatever torch's global generator holds."""
    policy: OpCostPolicy = model.policy
    if target not in FORESEEN_TARGETS:
        raise ValueError(f"target must be one of {FORESEEN_TARGETS}, actual value: {target!r}")
    with th.random.fork_rng(devices=[]):  # the head's first weights from seed, the caller's generator left alone
        th.manual_seed(seed)
        head = (ForeseenError(policy.hidden_size, [policy.action_space.shape[0] - 1], continuous=True)
                if policy.continuous else ForeseenError(policy.hidden_size, list(policy.action_space.nvec[1:])))
    optimizer = th.optim.Adam(head.parameters(), lr=3e-3)
    features, targets = [], []

    def record(hidden, action, error):
        features.append(head.features(hidden, th.as_tensor(action[None])))
        targets.append(error)

    def record_seen(hidden, action, encoded, predicted):
        record(hidden, action, realised_error(policy, encoded, predicted, score))

    oracle = _oracle(target, env, rate, samples, score, seed)
    behaviour: Any = HindsightGate(rate, score) if oracle is None else _Distilling(*oracle, None, record)
    for round_ in range(rounds):
        play(model, env, behaviour, episodes, seed=seed + round_ * episodes, record=record_seen if oracle is None else None)
        x, y = th.cat(features), th.cat(targets)
        generator = th.Generator().manual_seed(seed + round_)
        for _ in range(epochs):
            for batch in th.randperm(len(x), generator=generator).split(256):
                loss = ((head.net(x[batch]).flatten() - y[batch]) ** 2).mean()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
        behaviour = _SeenForeseen(head, rate) if oracle is None else _Distilling(*oracle, ForeseenErrorGate(head, rate), record)
    return head.eval()


def _oracle(target: str, env: gym.Env, rate: float, samples: int, score: str, seed: int):
    """The threshold and the per-step score of the gate a ``target`` other than the realised error
    distils; ``None`` for the realised error."""
    if target == "expected":
        gate = ExpectedErrorGate(env, rate, samples, score, seed=seed)
        return gate.threshold, gate.expected_error
    if target == "lookahead":
        gate = LookaheadGate(env, rate, seed=seed)
        return gate.threshold, lambda policy, hidden, action: th.tensor([gate.worth_of_observing(policy, hidden, action)])
    return None


class _Distilling:
    """Plays ``gate`` (the oracle's own choice, by its ``threshold``, where ``None``) and records, at every
    step, the oracle's ``score`` of it, so that rounds of ``fit_foreseen_error`` regress on it."""

    hindsight = False

    def __init__(self, threshold: RunningThreshold, score, gate: ForeseenErrorGate | None, record):
        self.threshold, self.score, self.gate, self.record = threshold, score, gate, record

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool:
        score = self.score(policy, hidden, action)
        self.record(hidden, action, score)
        if self.gate is None:
            return bool(self.threshold.predicts(score.numpy())[0])
        return bool(self.gate.choose_next(policy, hidden, action)[0])


class _SeenForeseen:
    """A ``ForeseenErrorGate`` run under a hindsight loop (the env observes, the chosen latent is
    fed on), so that its rounds of ``fit_foreseen_error`` have the realised error of every step."""

    hindsight = True

    def __init__(self, head: ForeseenError, rate: float):
        self.gate = ForeseenErrorGate(head, rate)
        self.pending = False

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def choose_next(self, policy: OpCostPolicy, hidden: th.Tensor, action: np.ndarray) -> bool:
        self.pending = bool(self.gate.choose_next(policy, hidden, action)[0])
        return self.pending

    def choose_seen(self, policy: OpCostPolicy, encoded: th.Tensor, predicted: th.Tensor) -> bool:
        return self.pending
