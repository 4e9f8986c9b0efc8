"""The observe/predict recurrent policy.

* ``OpCostPolicy``: encoder, predictor cell, gate and actor heads and two critics, usable as
  ``RecurrentPPO(OpCostPolicy, env)`` with stock sb3-contrib; its layers are in ``torch_layers``.
* ``RolloutStep`` and ``StreamOutputs``: what the two-stream algorithm reads from it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any, NamedTuple

import gymnasium as gym
import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from torch.distributions import Categorical, Normal, kl_divergence

from opcost_gym.sb3.torch_layers import PerceptionEncoder, mlp
from opcost_gym.wrappers import RESERVED_KEYS, SINCE_OBSERVED_KEY, TICKS_KEY

__all__ = ["OpCostPolicy", "UPDATE_RULES", "AuxiliaryLosses", "RolloutStep", "StreamOutputs", "training_spaces"]

UPDATE_RULES = ("replace", "fused")
KL_FLOOR = 1e-3  # added to the KL that error_net foresees, before its log


class RolloutStep(NamedTuple):
    """What one rollout step of the policy gives the two-stream algorithm."""

    actions: th.Tensor
    gate_values: th.Tensor
    ext_values: th.Tensor
    gate_log_prob: th.Tensor
    actor_log_prob: th.Tensor
    hidden: th.Tensor


class AuxiliaryLosses(NamedTuple):
    """The supervised losses of one pass: the predictor's, and the error head's (0 without one)."""

    prediction: th.Tensor
    foresight: th.Tensor


class StreamOutputs(NamedTuple):
    """What the two-stream algorithm reads from one pass of the policy."""

    gate_values: th.Tensor
    ext_values: th.Tensor
    gate_log_prob: th.Tensor
    actor_log_prob: th.Tensor
    gate_entropy: th.Tensor
    actor_entropy: th.Tensor
    prediction_loss: th.Tensor
    foresight_loss: th.Tensor


class GatedActions:
    """The distribution of an action, pathway first: the gate's categorical, then the actor's heads,
    a categorical per env action dimension (sampled in order, as SB3's ``MultiCategoricalDistribution``
    does) or one diagonal Gaussian over a ``Box`` action. Torch's argument checks are off (the
    rollout step's forward pass about 8% faster on ViZDoom); NaN logits still fail, at sampling."""

    def __init__(self, gate: Categorical, actor: list[Categorical] | Normal):
        self.gate, self.actor = gate, actor

    def get_actions(self, deterministic: bool = False) -> th.Tensor:
        if isinstance(self.actor, Normal):
            pathway = self.gate.probs.argmax(dim=1) if deterministic else self.gate.sample()
            values = self.actor.mean if deterministic else self.actor.sample()
            return th.cat([pathway.unsqueeze(1).to(values.dtype), values], dim=1)
        heads = [self.gate, *self.actor]
        return th.stack([th.argmax(d.probs, dim=1) if deterministic else d.sample() for d in heads], dim=1)

    def head_log_probs(self, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The gate's and the actor's log-probability of each row of ``actions``."""
        gate = self.gate.log_prob(actions[:, 0].long())
        if isinstance(self.actor, Normal):
            return gate, self.actor.log_prob(actions[:, 1:]).sum(dim=1)
        heads = th.stack([d.log_prob(a) for d, a in zip(self.actor, th.unbind(actions[:, 1:].long(), dim=1))], dim=1)
        return gate, heads.sum(dim=1)

    def head_entropies(self) -> tuple[th.Tensor, th.Tensor]:
        actor = self.actor.entropy() if isinstance(self.actor, Normal) else th.stack([d.entropy() for d in self.actor], 1)
        return self.gate.entropy(), actor.sum(dim=1)

    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        return sum(self.head_log_probs(actions))

    def entropy(self) -> th.Tensor:
        return sum(self.head_entropies())


def training_spaces(env: gym.Env) -> tuple[spaces.Space, spaces.Space]:
    """The observation and action spaces a policy trains on for ``env``, as SB3 wraps it (screens
    channel first)."""
    wrapped = BaseAlgorithm._wrap_env(DummyVecEnv([lambda: env]), monitor_wrapper=False)
    return wrapped.observation_space, wrapped.action_space


def run_in_segments(cell: nn.GRUCell, inputs: th.Tensor, initial: th.Tensor, starts: th.Tensor) -> th.Tensor:
    """The cell's output on every row of sequence-major ``inputs`` ``(rows, d)``, where each row reads the
    state the row before it gave, and a row where ``starts`` (``(rows,)``, bool; set on each sequence's
    first row) reads its ``initial`` state ``(rows, H)`` instead.

    The rows between two starts are a segment. The cell runs once per position within a segment, on
    every segment that long (longest first, as in a ``PackedSequence``), so the loop is as long as the
    longest segment rather than the sequence; where every row starts, it is a single call.
    """
    if bool(starts.all()):
        return cell(inputs, initial)
    segment = th.cumsum(starts.long(), 0) - 1
    start_rows = starts.nonzero(as_tuple=True)[0]
    position = th.arange(len(inputs), device=inputs.device) - start_rows[segment]
    lengths = th.bincount(segment)
    rank = th.empty_like(lengths)
    rank[th.argsort(lengths, descending=True, stable=True)] = th.arange(len(lengths), device=inputs.device)
    packed = th.argsort(position * len(lengths) + rank[segment])  # by position, then by rank
    h = initial[start_rows[th.argsort(rank)]]
    outputs, offset = [], 0
    for width in th.bincount(position).tolist():  # segments still running at this position
        h = cell(inputs[packed[offset:offset + width]], h[:width])
        outputs.append(h)
        offset += width
    return th.cat(outputs)[th.argsort(packed)]


class OpCostPolicy(RecurrentActorCriticPolicy):
    """The paper's agent: an encoder ``phi``, a predictor ``f(h, a)``, a gate, an actor and critics.

    Each step ``t`` reads the wrapper's observation: ``observed`` (did the chosen pathway observe),
    ``prev_action`` (``a_{t-1}``) and ``op``. The hidden state is updated by

    * ``"replace"`` (the paper's, default): ``h_t = observed * phi(o_t) + (1 - observed) * f(h_{t-1}, a_{t-1})``;
    * ``"fused"``: ``h_t = f(h_{t-1}, [observed * phi(o_t), a_{t-1}])``, so observing also passes the cell.

    The predictor's input also holds the one-hot ``op``, which tells several observing pathways apart,
    and, where a time cost is random, the one-hot ``ticks`` the step took. Where the wrapper counts
    the steps since the last observation (``count_since_observed``), the gate reads that count
    beside ``h_t``. With ``gate_reads_foreseen_error`` it also reads ``error_net(h_t)``, a head that
    foresees the error of predicting the coming step (the log of the actor's KL on the prediction
    from its KL on the encoding), fitted by regression on every observed row in training.

    ``f`` is a GRU cell. The gate (pathway of the next perception) and the actor (env action now) are
    heads on ``h_t``; ``value_net`` estimates the gate stream's return (the wrapper's scalar reward)
    and ``ext_value_net`` the actor stream's (``reward_ext``). The encoder runs only on observed rows;
    ``encoder_calls`` and ``rows_seen`` count them in rollouts and ``predict``.

    The action space must be a ``MultiDiscrete`` made by ``OpCostWrapper`` (pathway first).

    Args:
        observation_space: The wrapper's ``Dict`` observation space.
        action_space: The wrapper's ``MultiDiscrete`` action space.
        lr_schedule: Learning rate schedule.
        hidden_size: Size of ``h`` (and of ``phi``'s latent).
        net_arch: Hidden layers of each head.
        update_rule: ``"replace"`` or ``"fused"``.
        gate_reads_foreseen_error: Give the gate ``error_net``'s foreseen error as an input (replace rule;
            the head trains under ``OpCostPPO``'s loss, its input and output detached).
        prediction_horizon: Steps over which the latent-prediction loss rolls the predictor on its own
            predictions from each encoding (1: one step ahead).
        detach_critics: The value heads read the latent with its gradient stopped, so that only the
            actor, the gate and the prediction loss shape the encoder and predictor, as stock PPO's
            separate actor and critic networks do (on Pendulum-v1 the shared latent's value
            gradient unsettled the actor).
        encoder_class: Builds ``phi`` as ``encoder_class(observation_space, keys, hidden_size,
            **encoder_kwargs)``; its ``forward`` takes a dict of the perception keys and returns
            ``(rows, hidden_size)``. Default: ``PerceptionEncoder``.
        encoder_kwargs: Its extra keyword arguments.
        optimizer_class: Torch optimizer.
        optimizer_kwargs: Its keyword arguments.
        use_sde: Must be ``False``; present because ``RecurrentPPO`` passes it.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.MultiDiscrete,
        lr_schedule: Schedule,
        hidden_size: int = 128,
        net_arch: list[int] | None = None,
        update_rule: str = "replace",
        prediction_horizon: int = 1,
        detach_critics: bool = False,
        gate_reads_foreseen_error: bool = False,
        encoder_class: type[nn.Module] = PerceptionEncoder,
        encoder_kwargs: dict[str, Any] | None = None,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        use_sde: bool = False,
        pathway_keys: Sequence[Sequence[str]] | None = None,
    ):
        missing = [key for key in RESERVED_KEYS if not isinstance(observation_space, spaces.Dict)
                   or key not in observation_space.spaces]
        if missing:
            raise ValueError(f"observation_space must be an OpCostWrapper's Dict with keys {RESERVED_KEYS}, "
                             f"missing: {missing}")
        continuous = isinstance(action_space, spaces.Box) and len(action_space.shape) == 1 and action_space.shape[0] > 1
        if not (continuous or isinstance(action_space, spaces.MultiDiscrete) and action_space.nvec.ndim == 1):
            raise ValueError(f"action_space must be an OpCostWrapper's MultiDiscrete, or its Box of "
                             f"action_layout='box' (pathway first), actual value: {action_space}")
        if update_rule not in UPDATE_RULES:
            raise ValueError(f"update_rule must be one of {UPDATE_RULES}, actual value: {update_rule!r}")
        if use_sde:
            raise ValueError("use_sde must be False: OpCostPolicy's Gaussian actor has a state-independent std")
        if gate_reads_foreseen_error and update_rule != "replace":
            raise ValueError("gate_reads_foreseen_error needs update_rule 'replace': the fused cell has no "
                             "prediction apart from the encoding")
        if not isinstance(prediction_horizon, int) or prediction_horizon < 1:
            raise ValueError(f"prediction_horizon must be an integer >= 1, actual value: {prediction_horizon!r}")
        BasePolicy.__init__(
            self,
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs={"eps": 1e-5} if optimizer_kwargs is None else optimizer_kwargs,
            normalize_images=False,
        )
        self.hidden_size = hidden_size
        self.net_arch = [64] if net_arch is None else list(net_arch)
        self.update_rule = update_rule
        self.prediction_horizon = prediction_horizon
        self.detach_critics = bool(detach_critics)
        self.gate_reads_foreseen_error = bool(gate_reads_foreseen_error)
        self.lstm_hidden_state_shape = (1, 1, hidden_size)

        self.timing_keys = ["prev_action", "op"] + ([TICKS_KEY] if TICKS_KEY in observation_space.spaces else [])
        self.gate_keys = [SINCE_OBSERVED_KEY] if SINCE_OBSERVED_KEY in observation_space.spaces else []
        self.perception_keys = [key for key in observation_space.spaces
                                if key not in RESERVED_KEYS and key not in (TICKS_KEY, SINCE_OBSERVED_KEY)]
        self.encoder_class = encoder_class
        self.encoder_kwargs = encoder_kwargs or {}
        self.continuous = continuous
        n_pathways = int(action_space.high[0]) if continuous else int(action_space.nvec[0])
        self.pathway_keys = None if pathway_keys is None else [list(keys) for keys in pathway_keys]
        self.encoder_keys, view_keys = self._key_groups(n_pathways)
        self.encoder = encoder_class(observation_space, self.encoder_keys, hidden_size, **self.encoder_kwargs)
        # one encoder per pathway view, into the same latent; None without views (the policy of two pathways)
        self.view_encoders = nn.ModuleDict({
            key: encoder_class(observation_space, [key], hidden_size, **self.encoder_kwargs) for key in view_keys
        }) if view_keys else None
        actor_outputs = action_space.shape[0] - 1 if continuous else int(action_space.nvec[1:].sum())
        fused_input = hidden_size if update_rule == "fused" else 0
        timing_dim = sum(spaces.flatdim(observation_space[key]) for key in self.timing_keys)
        self.predictor = nn.GRUCell(fused_input + timing_dim, hidden_size)
        gate_extra = sum(spaces.flatdim(observation_space[key]) for key in self.gate_keys)
        self.error_net = mlp(hidden_size, self.net_arch, 1, 1.0) if self.gate_reads_foreseen_error else None
        gate_extra += int(self.gate_reads_foreseen_error)
        self.gate_net = mlp(hidden_size + gate_extra, self.net_arch, n_pathways, 0.01)
        self.actor_net = mlp(hidden_size, self.net_arch, actor_outputs, 0.01)  # logits, or the Gaussian's means
        if continuous:
            self.log_std = nn.Parameter(th.zeros(actor_outputs))
        self.value_net = mlp(hidden_size, self.net_arch, 1, 1.0)
        self.ext_value_net = mlp(hidden_size, self.net_arch, 1, 1.0)
        self.reset_counters()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _key_groups(self, n_pathways: int) -> tuple[list[str], list[str]]:
        """The perception keys ``self.encoder`` reads, and the view keys that get encoders of their own,
        from ``pathway_keys`` (``OpCostWrapper.pathway_keys``: the keys each pathway delivers). The
        first observing pathway's keys go to ``self.encoder``, each other pathway's one key to its own."""
        if self.pathway_keys is None:
            return self.perception_keys, []
        delivered = [keys for keys in self.pathway_keys if keys]
        if len(self.pathway_keys) != n_pathways or not delivered or \
                any(key not in self.perception_keys for keys in delivered for key in keys):
            raise ValueError(f"pathway_keys must list, for each of the {n_pathways} pathways, perception keys of the "
                             f"observation ({self.perception_keys}), actual value: {self.pathway_keys!r}")
        views = sorted({tuple(keys) for keys in delivered if keys != delivered[0]})
        if any(len(keys) != 1 or keys[0] in delivered[0] for keys in views):
            raise ValueError(f"pathway_keys: each pathway but the first observing one must deliver one key of its "
                             f"own, actual value: {self.pathway_keys!r}")
        return delivered[0], [keys[0] for keys in views]

    @property
    def lstm_actor(self) -> SimpleNamespace:
        """The recurrent state's shape, read by ``RecurrentPPO`` to size its buffers."""
        return SimpleNamespace(num_layers=1, hidden_size=self.hidden_size)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = BasePolicy._get_constructor_parameters(self)
        data.update(
            lr_schedule=self._dummy_schedule,
            hidden_size=self.hidden_size,
            net_arch=self.net_arch,
            update_rule=self.update_rule,
            prediction_horizon=self.prediction_horizon,
            detach_critics=self.detach_critics,
            gate_reads_foreseen_error=self.gate_reads_foreseen_error,
            encoder_class=self.encoder_class,
            encoder_kwargs=self.encoder_kwargs,
            pathway_keys=self.pathway_keys,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        data.pop("normalize_images", None)
        return data

    @staticmethod
    def _dummy_schedule(progress_remaining: float) -> float:
        return 0.0

    def reset_counters(self) -> None:
        """Zeroes ``encoder_calls``, ``rows_seen`` and, with views, ``encoder_calls_by_pathway``."""
        self.encoder_calls = 0
        self.rows_seen = 0
        self.encoder_calls_by_pathway = [0] * len(self.pathway_keys or ())

    # ---------------------------------------------------------------- the recurrence
    def unroll(
        self,
        obs: dict[str, th.Tensor],
        hidden: th.Tensor,
        episode_starts: th.Tensor,
        count: bool = False,
        losses: bool = False,
    ) -> tuple[th.Tensor, th.Tensor, AuxiliaryLosses]:
        """Runs the update rule over a batch of sequences.

        ``obs`` rows are sequence-major: ``n_seq = hidden.shape[1]`` sequences of equal length. The
        encoder runs only on observed rows. Returns the hidden state of every row ``(rows, H)``, the
        last one ``(1, n_seq, H)``, and the ``AuxiliaryLosses``, zeros unless ``losses`` (only an
        update reads them): with the replace rule, the mean squared error of ``f(h_{t-1}, a_{t-1})``
        against the stop-gradient ``phi(o_t)`` on observed rows that do not start an episode (0 where
        there are none, and under the fused rule, whose cell sees ``phi(o_t)``), and ``error_net``'s
        on the same rows (``_foresight_loss``).
        """
        observed = obs["observed"].float().reshape(-1, 1)
        rows = observed.shape[0]
        n_seq = hidden.shape[1]
        steps = rows // n_seq

        observed_rows = observed[:, 0].nonzero(as_tuple=True)[0]
        if self.view_encoders is not None:
            z = self._encode_views(obs, observed_rows, rows, count)
        elif len(observed_rows) == rows:  # the gate held, or all observing: no gather
            z = self.encoder({key: obs[key] for key in self.encoder_keys})
        else:
            z = th.zeros(rows, self.hidden_size, device=observed.device)
            if len(observed_rows):
                z[observed_rows] = self.encoder({key: obs[key][observed_rows] for key in self.encoder_keys})
        if count:
            self.encoder_calls += len(observed_rows)
            self.rows_seen += rows

        timing = [preprocess_obs(obs[key], self.observation_space[key]).reshape(rows, -1) for key in self.timing_keys]
        cell_input = th.cat(timing if self.update_rule == "replace" else [z, *timing], dim=1)

        # the predictor's output on every row, from h_{t-1} (0 after an episode start)
        keep = 1.0 - episode_starts.float().reshape(-1, 1)
        if steps == 1:  # a rollout step
            predicted_all = self.predictor(cell_input, keep * hidden[0])
        else:
            previous = th.cat([hidden[0].unsqueeze(1), z.reshape(n_seq, steps, -1)[:, :-1]], dim=1).reshape(rows, -1)
            starts = (th.arange(rows, device=observed.device) % steps == 0) | (keep[:, 0] == 0)
            if self.update_rule == "replace":  # an observed row's successor starts from the encoding
                starts |= th.cat([observed.new_zeros(1), observed[:-1, 0]]) > 0
            predicted_all = run_in_segments(self.predictor, cell_input, keep * previous, starts)
        if self.update_rule == "replace":  # h = observed * z + (1 - observed) * predicted
            latent = th.addcmul(observed * z, 1.0 - observed, predicted_all)
        else:
            latent = predicted_all
        h = latent.reshape(n_seq, steps, -1)[:, -1]

        no_loss = th.zeros((), device=observed.device)
        if losses and self.update_rule == "replace":
            prediction_loss = self._prediction_loss(predicted_all, z.detach(), cell_input, observed * keep, n_seq)
        else:
            prediction_loss = no_loss
        foresight_loss = no_loss if self.error_net is None or not losses else \
            self._foresight_loss(latent, hidden[0], z, predicted_all, observed * keep, n_seq)
        return latent, h.unsqueeze(0), AuxiliaryLosses(prediction_loss, foresight_loss)

    def _encode_views(self, obs: dict[str, th.Tensor], observed_rows: th.Tensor, rows: int, count: bool) -> th.Tensor:
        """The encoding of each observed row by the encoder of the pathway that ran there."""
        z = th.zeros(rows, self.hidden_size, device=observed_rows.device)
        ops = obs["op"].long().reshape(-1)[observed_rows]
        for pathway, keys in enumerate(self.pathway_keys):
            if not keys:
                continue
            ran = observed_rows[ops == pathway]
            if len(ran):
                z[ran] = self.encoder_of(keys)({key: obs[key][ran] for key in keys})
            if count:
                self.encoder_calls_by_pathway[pathway] += len(ran)
        return z

    def encoder_of(self, keys: Sequence[str]) -> nn.Module:
        """The encoder of the view a pathway delivers into ``keys`` (``pathway_keys``' entry)."""
        return self.encoder if list(keys) == self.encoder_keys else self.view_encoders[keys[0]]

    def _prediction_loss(self, predicted: th.Tensor, encoded: th.Tensor, cell_input: th.Tensor, targets: th.Tensor,
                         n_seq: int) -> th.Tensor:
        """The mean squared error of the predictor against the encodings, averaged over ``1`` to
        ``prediction_horizon`` steps ahead. The ``j``-step prediction of row ``t`` is the predictor run
        on the ``j - 1``-step prediction of row ``t - 1``; it counts where rows ``t - j + 1`` to ``t``
        are observed and start no episode (``targets``, sequence-major rows)."""
        steps = len(predicted) // n_seq
        predicted, encoded = predicted.reshape(n_seq, steps, -1), encoded.reshape(n_seq, steps, -1)
        cell_input, valid = cell_input.reshape(n_seq, steps, -1), targets.reshape(n_seq, steps)
        losses = []
        for ahead in range(1, min(self.prediction_horizon, steps) + 1):
            if ahead > 1:
                rolled = self.predictor(cell_input[:, 1:].reshape(-1, cell_input.shape[-1]),
                                        predicted[:, :-1].reshape(-1, predicted.shape[-1]))
                predicted, encoded = rolled.reshape(n_seq, steps - ahead + 1, -1), encoded[:, 1:]
                cell_input, valid = cell_input[:, 1:], valid[:, 1:] * valid[:, :-1]
            if valid.sum() > 0:
                error = ((predicted - encoded) ** 2).mean(dim=2)
                losses.append((error * valid).sum() / valid.sum())
        return th.stack(losses).mean() if losses else th.zeros((), device=predicted.device)

    def _foresight_loss(self, latent: th.Tensor, initial: th.Tensor, encoded: th.Tensor, predicted: th.Tensor,
                        targets: th.Tensor, n_seq: int) -> th.Tensor:
        """The mean squared error of ``error_net`` on the state each ``targets`` row's prediction came from
        (the row before's latent, or ``initial`` on a sequence's first row) against the log of the
        actor's KL on that prediction from its KL on the row's encoding (``gates.realised_error``)."""
        rows = targets[:, 0].nonzero(as_tuple=True)[0]
        if not len(rows):
            return th.zeros((), device=latent.device)
        steps = len(latent) // n_seq
        before = th.cat([initial.unsqueeze(1), latent.reshape(n_seq, steps, -1)[:, :-1]], dim=1).reshape(len(latent), -1)
        with th.no_grad():
            realised = th.log(self.actor_kl(encoded[rows], predicted[rows]) + KL_FLOOR)
        return ((self.foreseen_error(before[rows]) - realised) ** 2).mean()

    def foreseen_error(self, latent: th.Tensor) -> th.Tensor:
        """``error_net``'s foresight, per row of ``latent`` (detached from it), of the log KL of predicting next."""
        return self.error_net(latent.detach()).flatten()

    def set_gate_start(self, pathway: int, probability: float) -> None:
        """Sets the gate head's output bias so that an untrained gate (its last layer's weights are
        near 0) picks ``pathway`` with ``probability`` and the others evenly."""
        if not 0 < probability < 1:
            raise ValueError(f"probability must lie in (0, 1), actual value: {probability!r}")
        head = self.gate_net[-1]
        others = (1.0 - probability) / (head.out_features - 1)
        with th.no_grad():
            head.bias.fill_(math.log(others))
            head.bias[pathway] = math.log(probability)

    def load_base(self, state_dict: dict[str, th.Tensor]) -> None:
        """Loads a base's parameters into a fork. Where the fork's gate reads inputs the base's did not
        (``since_observed``, the foreseen error), their weights start at 0, so the fork starts as the
        base; an ``error_net`` the base lacks keeps its fresh weights."""
        state_dict = {**{key: value for key, value in self.state_dict().items() if key.startswith("error_net.")},
                      **state_dict}
        first = "gate_net.0.weight"
        own = self.gate_net[0].weight
        if first in state_dict and state_dict[first].shape[1] < own.shape[1]:
            widened = th.zeros_like(own)
            widened[:, :state_dict[first].shape[1]] = state_dict[first]
            state_dict = {**state_dict, first: widened}
        self.load_state_dict(state_dict)

    def _distribution(self, latent: th.Tensor, obs: dict[str, th.Tensor]) -> GatedActions:
        return GatedActions(self._gate_distribution(latent, obs), self.actor_distribution(latent))

    def _gate_distribution(self, latent: th.Tensor, obs: dict[str, th.Tensor]) -> Categorical:
        gate_inputs = [latent] + [preprocess_obs(obs[key], self.observation_space[key]).reshape(len(latent), -1)
                                  for key in self.gate_keys]
        if self.error_net is not None:
            gate_inputs.append(self.foreseen_error(latent).detach().unsqueeze(1))
        return Categorical(logits=self.gate_net(th.cat(gate_inputs, dim=1)), validate_args=False)

    def gate_probs(self, latent: th.Tensor, obs: dict[str, th.Tensor]) -> th.Tensor:
        """The gate's probability of each pathway from ``latent`` (and the inputs of ``obs`` it reads)."""
        return self._gate_distribution(latent, obs).probs

    def actor_logits(self, latent: th.Tensor) -> tuple[th.Tensor, ...]:
        """The actor's logits from ``latent``, one tensor per env action dimension (discrete actions)."""
        return th.split(self.actor_net(latent), [int(n) for n in self.action_space.nvec[1:]], dim=1)

    def actor_distribution(self, latent: th.Tensor) -> list[Categorical] | Normal:
        """The actor's heads from ``latent``: a categorical per env action dimension, or a diagonal Gaussian."""
        if self.continuous:
            means = self.actor_net(latent)
            return Normal(means, self.log_std.exp().expand_as(means), validate_args=False)
        return [Categorical(logits=logits, validate_args=False) for logits in self.actor_logits(latent)]

    def actor_kl(self, latent: th.Tensor, other: th.Tensor) -> th.Tensor:
        """Per row, the KL of the actor's distribution from ``other`` against its distribution from ``latent``."""
        if self.continuous:
            return kl_divergence(self.actor_distribution(latent), self.actor_distribution(other)).sum(dim=1)
        total = th.zeros(len(latent))
        for p_logits, q_logits in zip(self.actor_logits(latent), self.actor_logits(other)):
            log_p, log_q = th.log_softmax(p_logits, dim=1), th.log_softmax(q_logits, dim=1)
            total += (log_p.exp() * (log_p - log_q)).sum(dim=1)
        return total

    @staticmethod
    def _states(hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        # RecurrentPPO keeps (hidden, cell) pairs; the GRU has no cell state, so the second is zeros.
        return hidden, th.zeros_like(hidden)

    # ---------------------------------------------------------------- RecurrentPPO's interface
    def forward(self, obs, lstm_states: RNNStates, episode_starts: th.Tensor, deterministic: bool = False):
        latent, hidden, _ = self.unroll(obs, lstm_states.pi[0], episode_starts, count=True)
        distribution = self._distribution(latent, obs)
        actions = distribution.get_actions(deterministic=deterministic)
        states = self._states(hidden)
        return actions, self.value_net(latent), distribution.log_prob(actions), RNNStates(states, states)

    def get_distribution(self, obs, lstm_states, episode_starts):
        latent, hidden, _ = self.unroll(obs, lstm_states[0], episode_starts, count=True)
        return self._distribution(latent, obs), self._states(hidden)

    def predict_values(self, obs, lstm_states, episode_starts) -> th.Tensor:
        latent, _, _ = self.unroll(obs, lstm_states[0], episode_starts)
        return self.value_net(latent)

    def evaluate_actions(self, obs, actions: th.Tensor, lstm_states: RNNStates, episode_starts: th.Tensor):
        latent, _, _ = self.unroll(obs, lstm_states.pi[0], episode_starts)
        distribution = self._distribution(latent, obs)
        return self.value_net(self._critic_input(latent)), distribution.log_prob(actions), distribution.entropy()

    def _critic_input(self, latent: th.Tensor) -> th.Tensor:
        return latent.detach() if self.detach_critics else latent

    # ---------------------------------------------------------------- the two streams
    def stream_values(self, obs, hidden: th.Tensor, episode_starts: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Gate-stream and actor-stream values, each ``(rows,)``."""
        latent, _, _ = self.unroll(obs, hidden, episode_starts)
        return self.value_net(latent).flatten(), self.ext_value_net(latent).flatten()

    def forward_streams(self, obs, hidden: th.Tensor, episode_starts: th.Tensor, held_pathway: int | None = None,
                        gate=None) -> RolloutStep:
        """One rollout step: actions, both streams' values and log-probabilities, the new hidden state.
        ``held_pathway`` replaces the gate's choice in every action, or else ``gate(h_t, env_actions)``
        gives each row's pathway."""
        latent, new_hidden, _ = self.unroll(obs, hidden, episode_starts, count=True)
        distribution = self._distribution(latent, obs)
        actions = distribution.get_actions()
        if held_pathway is not None:
            actions[:, 0] = held_pathway
        elif gate is not None:
            actions[:, 0] = gate(latent, actions[:, 1:])
        gate_log_prob, actor_log_prob = distribution.head_log_probs(actions)
        return RolloutStep(
            actions=actions,
            gate_values=self.value_net(latent).flatten(),
            ext_values=self.ext_value_net(latent).flatten(),
            gate_log_prob=gate_log_prob,
            actor_log_prob=actor_log_prob,
            hidden=new_hidden,
        )

    def evaluate_streams(self, obs, actions: th.Tensor, hidden: th.Tensor, episode_starts: th.Tensor) -> StreamOutputs:
        """Both streams' values, each head's log-probability and entropy of ``actions``, and the
        supervised losses."""
        latent, _, losses = self.unroll(obs, hidden, episode_starts, losses=True)
        distribution = self._distribution(latent, obs)
        gate_log_prob, actor_log_prob = distribution.head_log_probs(actions)
        gate_entropy, actor_entropy = distribution.head_entropies()
        critic_input = self._critic_input(latent)
        return StreamOutputs(
            gate_values=self.value_net(critic_input).flatten(),
            ext_values=self.ext_value_net(critic_input).flatten(),
            gate_log_prob=gate_log_prob,
            actor_log_prob=actor_log_prob,
            gate_entropy=gate_entropy,
            actor_entropy=actor_entropy,
            prediction_loss=losses.prediction,
            foresight_loss=losses.foresight,
        )
