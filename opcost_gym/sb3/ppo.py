"""Two-stream PPO: the actor learns from ``reward_ext``, the gate from ``reward_ext + lam * reward_ops``.

A step that spends ``c`` env ticks (an asynchronous pathway) is discounted by ``gamma ** c`` in
both streams, as in a semi-MDP.

* ``gae``: generalised advantage estimation over a rollout, for either stream.
* ``TwoStreamRolloutBuffer``: sb3-contrib's recurrent Dict buffer plus the actor stream and per-head
  log-probabilities.
* ``clipped_surrogate`` and ``two_stream_loss``: the loss of one minibatch, from the policy's outputs.
* ``OpCostPPO``: a ``RecurrentPPO`` whose policy is an ``OpCostPolicy``.
"""

from __future__ import annotations

from collections import defaultdict
from typing import NamedTuple

import numpy as np
import torch as th
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.utils import obs_as_tensor

from opcost_gym.pathways import first_observing
from opcost_gym.sb3.policy import OpCostPolicy, StreamOutputs
from opcost_gym.wrappers import REWARD_EXT_KEY, TICKS_KEY

__all__ = ["OpCostPPO", "TwoStreamRolloutBuffer", "gae", "clipped_surrogate", "two_stream_loss"]


GATE_STREAM_PARAMETERS = ("gate_net.", "value_net.")  # what learns under ``train_only_gate``


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    discounts: np.ndarray,
    gae_lambda: float,
) -> np.ndarray:
    """Advantages ``(steps, n_envs)`` by GAE, as in SB3's ``RolloutBuffer`` but with a discount per
    step (``gamma ** ticks`` for a step of several env ticks); ``episode_starts[t]`` marks that step
    ``t`` begins an episode, ``dones`` that the step after the rollout does."""
    advantages = np.zeros_like(rewards)
    last_gae = np.zeros_like(last_values)
    for step in reversed(range(len(rewards))):
        if step == len(rewards) - 1:
            next_non_terminal, next_values = 1.0 - dones.astype(np.float32), last_values
        else:
            next_non_terminal, next_values = 1.0 - episode_starts[step + 1], values[step + 1]
        delta = rewards[step] + discounts[step] * next_values * next_non_terminal - values[step]
        last_gae = delta + discounts[step] * gae_lambda * next_non_terminal * last_gae
        advantages[step] = last_gae
    return advantages


class TwoStreamSamples(NamedTuple):
    observations: dict
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    lstm_states: RNNStates
    episode_starts: th.Tensor
    mask: th.Tensor
    ext_advantages: th.Tensor
    ext_returns: th.Tensor
    old_gate_log_prob: th.Tensor
    old_actor_log_prob: th.Tensor


class TwoStreamRolloutBuffer(RecurrentDictRolloutBuffer):
    """The base arrays (``rewards``, ``values``, ``returns``, ``advantages``) hold the gate stream; the
    ``ext_*`` arrays the actor stream; ``discounts`` each step's ``gamma ** ticks``, for both.

    Minibatches are whole sequences: each env's rollout is cut into chunks of ``sequence_length``
    steps, the chunks are shuffled, and a minibatch holds ``batch_size // sequence_length`` of them,
    sequence-major, each starting from the hidden state stored at its first step. Episode starts
    inside a chunk reset the state in ``OpCostPolicy.unroll``, so nothing is padded and every row
    counts (``mask`` is all ones). ``sequence_length`` is ``n_steps``, or ``batch_size`` where that is
    smaller, unless given."""

    STREAM_ARRAYS = ("ext_rewards", "ext_values", "ext_returns", "ext_advantages", "gate_log_probs", "actor_log_probs",
                     "discounts")

    def __init__(self, *args, sequence_length: int | None = None, **kwargs):
        self.fixed_sequence_length = sequence_length
        super().__init__(*args, **kwargs)

    def reset(self):
        super().reset()
        for name in self.STREAM_ARRAYS:
            setattr(self, name, np.zeros((self.buffer_size, self.n_envs), dtype=np.float32))
        self._chunks: dict | None = None

    def add(self, *args, ext_reward, ext_value, gate_log_prob, actor_log_prob, discount, **kwargs) -> None:
        self.discounts[self.pos] = discount
        self.ext_rewards[self.pos] = ext_reward
        self.ext_values[self.pos] = ext_value.cpu().numpy()
        self.gate_log_probs[self.pos] = gate_log_prob.cpu().numpy()
        self.actor_log_probs[self.pos] = actor_log_prob.cpu().numpy()
        super().add(*args, **kwargs)

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray, last_ext_values: th.Tensor):
        for prefix, rewards, values, last in (
            ("", self.rewards, self.values, last_values),
            ("ext_", self.ext_rewards, self.ext_values, last_ext_values),
        ):
            advantages = gae(
                rewards, values, self.episode_starts, last.cpu().numpy().flatten(), dones, self.discounts,
                self.gae_lambda,
            )
            setattr(self, f"{prefix}advantages", advantages)
            setattr(self, f"{prefix}returns", advantages + values)

    @staticmethod
    def sequence_length(n_steps: int, batch_size: int, given: int | None = None) -> int:
        """The chunk length for ``n_steps`` and ``batch_size`` (``given``, or the smaller of the two);
        ``ValueError`` unless chunks fill both."""
        if given is not None:
            if not isinstance(given, int) or given < 1 or n_steps % given or batch_size % given:
                raise ValueError(f"sequence_length must divide n_steps ({n_steps}) and batch_size ({batch_size}), "
                                 f"actual value: {given!r}")
            return given
        length = min(n_steps, batch_size)
        if n_steps % length or batch_size % length:
            raise ValueError(f"batch_size must be a multiple of n_steps ({n_steps}) or divide it, "
                             f"actual value: {batch_size}")
        return length

    def _chunked(self, length: int) -> dict:
        """Every array as a tensor of chunks ``(n_chunks, length, ...)``, env by env, in time order."""

        def chunks(array: np.ndarray) -> th.Tensor:  # (n_steps, n_envs, ...) -> (n_envs * n_steps / length, length, ...)
            per_env = np.swapaxes(array, 0, 1)
            return self.to_torch(per_env.reshape(-1, length, *array.shape[2:]))

        arrays = {name: getattr(self, name) for name in (
            "actions", "values", "log_probs", "advantages", "returns", "episode_starts", *self.STREAM_ARRAYS)}
        chunked = {name: chunks(array) for name, array in arrays.items()}
        chunked["observations"] = {key: chunks(obs) for key, obs in self.observations.items()}
        # the hidden state before each chunk's first step: (n_steps, 1, n_envs, H) -> (n_chunks, H)
        chunked["hidden"] = chunks(self.hidden_states_pi[:, 0])[:, 0]
        return chunked

    def get(self, batch_size: int | None = None):
        batch_size = batch_size or self.buffer_size * self.n_envs
        length = self.sequence_length(self.buffer_size, batch_size, self.fixed_sequence_length)
        if self._chunks is None or self._chunks["length"] != length:
            self._chunks = {**self._chunked(length), "length": length}
        order = th.as_tensor(np.random.permutation(len(self._chunks["hidden"])))
        per_batch = batch_size // length
        for start in range(0, len(order), per_batch):
            yield self._get_samples(order[start : start + per_batch])

    def _get_samples(self, chunk_indices: th.Tensor, env=None) -> TwoStreamSamples:
        chunks = self._chunks

        def rows(tensor: th.Tensor) -> th.Tensor:  # the chosen chunks, sequence-major: (n_seq * length, ...)
            picked = tensor[chunk_indices]
            return picked.reshape(-1, *picked.shape[2:])

        hidden = chunks["hidden"][chunk_indices].unsqueeze(0)
        states = (hidden, th.zeros_like(hidden))
        returns = rows(chunks["returns"])
        return TwoStreamSamples(
            observations={key: rows(obs) for key, obs in chunks["observations"].items()},
            actions=rows(chunks["actions"]),
            old_values=rows(chunks["values"]),
            old_log_prob=rows(chunks["log_probs"]),
            advantages=rows(chunks["advantages"]),
            returns=returns,
            lstm_states=RNNStates(states, states),
            episode_starts=rows(chunks["episode_starts"]),
            mask=th.ones_like(returns),
            ext_advantages=rows(chunks["ext_advantages"]),
            ext_returns=rows(chunks["ext_returns"]),
            old_gate_log_prob=rows(chunks["gate_log_probs"]),
            old_actor_log_prob=rows(chunks["actor_log_probs"]),
        )


def _masked_mean(values: th.Tensor, mask: th.Tensor) -> th.Tensor:
    return values[mask].mean()


def clipped_surrogate(
    log_prob: th.Tensor,
    old_log_prob: th.Tensor,
    advantages: th.Tensor,
    mask: th.Tensor,
    clip_range: float,
    normalize: bool,
) -> tuple[th.Tensor, th.Tensor]:
    """PPO's clipped policy loss of one head over the ``mask``ed rows, and the fraction of them whose
    ratio left ``[1 - clip_range, 1 + clip_range]``. With ``normalize`` the advantages are first
    standardised over the masked rows."""
    if normalize:
        advantages = (advantages - advantages[mask].mean()) / (advantages[mask].std() + 1e-8)
    ratio = th.exp(log_prob - old_log_prob)
    loss = -_masked_mean(th.min(advantages * ratio, advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)), mask)
    clip_fraction = _masked_mean((th.abs(ratio - 1) > clip_range).float(), mask)
    return loss, clip_fraction


def two_stream_loss(
    out: StreamOutputs,
    data: TwoStreamSamples,
    *,
    clip_range: float,
    normalize_advantage: bool,
    vf_coef: float,
    ent_coef: float,
    gate_ent_coef: float,
    prediction_coef: float,
    train_gate: bool = True,
) -> dict[str, th.Tensor]:
    """The loss of one minibatch and its terms, keyed as logged under ``train/``.

    The actor is clipped on its own log-probability with the actor stream's advantages, the gate on
    its own with the gate stream's; ``value_net`` is fitted to the gate stream's returns and
    ``ext_value_net`` to the actor stream's. Without ``train_gate`` (a held gate) the gate's policy
    and entropy terms are left out of the loss. ``error_net``'s foresight loss, where the gate reads
    it, adds at weight 1 (only that head trains on it). ``approx_kl`` is of the joint action."""
    mask = data.mask > 1e-8
    actor_loss, actor_clip = clipped_surrogate(
        out.actor_log_prob, data.old_actor_log_prob, data.ext_advantages, mask, clip_range, normalize_advantage
    )
    gate_loss, gate_clip = clipped_surrogate(
        out.gate_log_prob, data.old_gate_log_prob, data.advantages, mask, clip_range, normalize_advantage
    )
    gate_value_loss = _masked_mean((data.returns - out.gate_values) ** 2, mask)
    actor_value_loss = _masked_mean((data.ext_returns - out.ext_values) ** 2, mask)
    actor_entropy = _masked_mean(out.actor_entropy, mask)
    gate_entropy = _masked_mean(out.gate_entropy, mask)
    loss = (
        actor_loss
        + vf_coef * (gate_value_loss + actor_value_loss)
        - ent_coef * actor_entropy
        + prediction_coef * out.prediction_loss
        + out.foresight_loss
    )
    if train_gate:
        loss = loss + gate_loss - gate_ent_coef * gate_entropy
    with th.no_grad():
        log_ratio = out.gate_log_prob + out.actor_log_prob - data.old_log_prob
        approx_kl = _masked_mean((th.exp(log_ratio) - 1) - log_ratio, mask)
    return {
        "loss": loss,
        "actor_policy_loss": actor_loss,
        "gate_policy_loss": gate_loss,
        "actor_value_loss": actor_value_loss,
        "gate_value_loss": gate_value_loss,
        "actor_entropy": actor_entropy,
        "gate_entropy": gate_entropy,
        "actor_clip_fraction": actor_clip,
        "gate_clip_fraction": gate_clip,
        "prediction_loss": out.prediction_loss,
        "foresight_loss": out.foresight_loss,
        "approx_kl": approx_kl,
    }


class OpCostPPO(RecurrentPPO):
    """``RecurrentPPO`` with the paper's two reward streams, for an ``OpCostPolicy`` on an
    ``OpCostWrapper`` env.

    The actor's advantage comes from ``info["reward_ext"]`` and its value head ``ext_value_net``; the
    gate's from the env's reward (``reward_ext + lam * reward_ops``) and ``value_net``. Each head is
    clipped on its own log-probability ratio. ``ent_coef`` weighs the actor's entropy and
    ``gate_ent_coef`` the gate's (at 0.05 by default: with less, the gate settles on observing
    before a bonus can move it). With ``hold_gate`` (the default) the gate starts held: every action
    observes (the first observing pathway), in training and in ``predict``, and the gate is not
    trained, until ``gate_held`` is set False, as ``BonusSchedule`` does once a trade-off is on; an
    even coin-flip gate from the start broke base learning on two seeds in five. ``prediction_coef``
    weighs the latent-prediction loss (by default 1 under the replace rule and 0 under the fused
    one, whose cell sees the encoding it would predict; 0 trains the predictor through return only,
    as the paper does). ``sequence_length`` cuts each env's rollout into chunks of that many steps for
    the minibatches (by default ``min(n_steps, batch_size)``: a minibatch of 64 is then one run of 64
    steps of one env; chunks of 8 spread it over eight). These defaults are the command line's recipe. ``gate``, where set (e.g. a
    ``gates.ForeseenErrorGate``), chooses every pathway in place of the gate head, in training and in
    ``predict``, and the gate head is not trained; it is not saved with the model. With
    ``train_only_gate`` only the gate head and its stream's value head (``value_net``) learn: the
    encoders, predictor, actor and the actor's value head keep their weights (a fork that judges the
    gate's choice on its base's actor and predictor, as the reference gates are judged).
    Other arguments are ``RecurrentPPO``'s; pass ``OpCostMetrics()`` to ``learn`` to log the
    ``opcost/`` metrics, as for any SB3 algorithm.

    Examples:
        >>> import opcost_gym
        >>> from opcost_gym.sb3 import OpCostMetrics, OpCostPolicy, OpCostPPO
        >>> model = OpCostPPO(OpCostPolicy, "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", n_steps=16, batch_size=16)
        >>> model = model.learn(32, callback=OpCostMetrics())
    """

    def __init__(self, policy, env, *args, gate_ent_coef: float = 0.05,
                 prediction_coef: float | None = None, hold_gate: bool = True, sequence_length: int | None = None,
                 train_only_gate: bool = False, **kwargs):
        for name, value in (("gate_ent_coef", gate_ent_coef), ("prediction_coef", prediction_coef)):
            if value is not None and (not np.isfinite(value) or value < 0):
                raise ValueError(f"{name} must be a finite float >= 0, actual value: {value!r}")
        if kwargs.get("clip_range_vf") is not None:
            raise ValueError("clip_range_vf must be None: OpCostPPO does not clip its value heads")
        self.gate_ent_coef = float(gate_ent_coef)
        self.prediction_coef = prediction_coef
        self.gate_held = bool(hold_gate)
        self.gate = None
        self.sequence_length = sequence_length
        self.train_only_gate = bool(train_only_gate)
        super().__init__(policy, env, *args, **kwargs)

    def _setup_model(self) -> None:
        if self.env is not None and issubclass(self.policy_class, OpCostPolicy):
            # the keys each pathway delivers, for an encoder per view (a loaded model keeps its own)
            self.policy_kwargs.setdefault(
                "pathway_keys", self.env.env_method("get_wrapper_attr", "pathway_keys", indices=[0])[0])
        super()._setup_model()
        if not isinstance(self.policy, OpCostPolicy):
            raise TypeError(f"policy must be OpCostPolicy (or a subclass), actual value: {type(self.policy).__name__}")
        if self.prediction_coef is None:
            self.prediction_coef = 1.0 if self.policy.update_rule == "replace" else 0.0
        self.prediction_coef = float(self.prediction_coef)
        if self.prediction_coef and self.policy.update_rule != "replace":
            raise ValueError("prediction_coef must be 0 with update_rule='fused': the fused cell sees the encoding it "
                             "predicts")
        TwoStreamRolloutBuffer.sequence_length(self.n_steps, self.batch_size, self.sequence_length)
        if self.train_only_gate:  # frozen parameters get no gradient, so Adam skips them
            for name, parameter in self.policy.named_parameters():
                parameter.requires_grad_(name.startswith(GATE_STREAM_PARAMETERS))
        if self.env is not None:  # a loaded model keeps its saved one
            self.observing_pathway = self._observing_pathway()
        self.rollout_buffer = TwoStreamRolloutBuffer(
            self.n_steps,
            self.observation_space,
            self.action_space,
            (self.n_steps, 1, self.n_envs, self.policy.hidden_size),
            self.device,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            n_envs=self.n_envs,
            sequence_length=self.sequence_length,
        )

    def _observing_pathway(self) -> int:
        return first_observing(self.env.env_method("get_wrapper_attr", "pathways", indices=[0])[0])

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "gate"]

    def set_gate(self, gate, predicting_pathway: int) -> None:
        """Lets ``gate`` choose between the observing pathway and ``predicting_pathway`` (``None``: the
        gate head again)."""
        self.gate, self.predicting_pathway = gate, predicting_pathway
        if gate is not None:
            self.gate_held = False

    def _gate_pathways(self, hidden: th.Tensor, env_actions: th.Tensor) -> th.Tensor:
        predicts = self.gate.choose_next(self.policy, hidden, env_actions.cpu().numpy())
        return th.as_tensor(np.where(predicts, self.predicting_pathway, self.observing_pathway))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        actions, state = super().predict(observation, state, episode_start, deterministic)
        if self.gate_held:
            actions[..., 0] = self.observing_pathway
        elif self.gate is not None:  # state[0]: h_t, (1, n_envs, H)
            rows = np.atleast_2d(actions)
            rows[:, 0] = self._gate_pathways(th.as_tensor(state[0][0]), th.as_tensor(rows[:, 1:])).numpy()
            actions = rows.reshape(actions.shape)
        return actions, state

    def collect_rollouts(self, env, callback, rollout_buffer: TwoStreamRolloutBuffer, n_rollout_steps: int) -> bool:
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()
        hidden = self._last_lstm_states.pi[0]
        held_pathway = self.observing_pathway if self.gate_held else None  # a hold lasts whole rollouts
        for _ in range(n_rollout_steps):
            with th.inference_mode():
                obs_tensor = obs_as_tensor(self._last_obs, self.device)
                episode_starts = th.tensor(self._last_episode_starts, dtype=th.float32, device=self.device)
                step = self.policy.forward_streams(obs_tensor, hidden, episode_starts, held_pathway=held_pathway,
                                                   gate=None if self.gate is None else self._gate_pathways)
            hidden = step.hidden
            actions = step.actions.cpu().numpy()
            # a Gaussian's sample is clipped into the box for the env, and kept as drawn for its log-probability
            env_actions = np.clip(actions, self.action_space.low, self.action_space.high) if self.policy.continuous else actions
            new_obs, rewards, dones, infos = env.step(env_actions)
            self.num_timesteps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            ext_rewards = np.array([info[REWARD_EXT_KEY] for info in infos], dtype=np.float32)
            # in float64, so that a one-tick step bootstraps with gamma exactly as SB3 does
            discounts = self.gamma ** np.array([info[TICKS_KEY] for info in infos], dtype=np.float64)
            for idx, done in enumerate(dones):
                if done and infos[idx].get("terminal_observation") is not None and infos[idx].get("TimeLimit.truncated"):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with th.inference_mode():
                        gate_value, ext_value = self.policy.stream_values(
                            terminal_obs, hidden[:, idx : idx + 1].contiguous(), th.zeros(1, device=self.device)
                        )
                    rewards[idx] += discounts[idx] * gate_value.item()
                    ext_rewards[idx] += discounts[idx] * ext_value.item()
            rollout_buffer.add(
                self._last_obs,
                actions,
                rewards,
                self._last_episode_starts,
                step.gate_values,
                step.gate_log_prob + step.actor_log_prob,
                lstm_states=self._last_lstm_states,
                ext_reward=ext_rewards,
                ext_value=step.ext_values,
                gate_log_prob=step.gate_log_prob,
                actor_log_prob=step.actor_log_prob,
                discount=discounts,
            )
            self._last_obs = new_obs
            self._last_episode_starts = dones
            states = self.policy._states(hidden)
            self._last_lstm_states = RNNStates(states, states)

        with th.inference_mode():
            gate_values, ext_values = self.policy.stream_values(
                obs_as_tensor(new_obs, self.device), hidden, th.tensor(dones, dtype=th.float32, device=self.device)
            )
        rollout_buffer.compute_returns_and_advantage(gate_values, dones, ext_values)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def train(self) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)
        logs: dict[str, list[float]] = defaultdict(list)
        continue_training = True
        for _ in range(self.n_epochs):
            for data in self.rollout_buffer.get(self.batch_size):
                out = self.policy.evaluate_streams(
                    data.observations, data.actions, data.lstm_states.pi[0], data.episode_starts
                )
                terms = two_stream_loss(
                    out, data, clip_range=clip_range, normalize_advantage=self.normalize_advantage,
                    vf_coef=self.vf_coef, ent_coef=self.ent_coef, gate_ent_coef=self.gate_ent_coef,
                    prediction_coef=self.prediction_coef, train_gate=not self.gate_held and self.gate is None,
                )
                for key, value in terms.items():
                    logs[key].append(value.item())
                if self.target_kl is not None and terms["approx_kl"].item() > 1.5 * self.target_kl:
                    continue_training = False
                    break
                self.policy.optimizer.zero_grad()
                terms["loss"].backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break
        for key, values in logs.items():
            self.logger.record(f"train/{key}", np.mean(values))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
