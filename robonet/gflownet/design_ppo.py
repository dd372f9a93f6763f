"""The design stage of the Transform2Act-style baseline: PPO on the design policy, rewarded by the control return.

Transform2Act (Yuan et al., ICLR 2022) trains one policy whose episodes first *edit* a body and
then *control* it, with the locomotion return as the only reward for both stages. Here the
skeleton stage is a :class:`~robonet.envs.design_env.DesignEnv` trajectory (attach a link with its
options at a free site, or stop) sampled by the same :class:`GraphPolicy` as the GFlowNet's, and
the control stage is the candidate's evaluation (with ``evaluation.policy: shared``, a fine-tune of
the one morphology-agnostic graph policy every design shares). The design steps earn nothing;
each trajectory's only reward is its design's score at the end (γ = 1), so a design step's
advantage is that score minus a learnt baseline of the partial design it acted in
(:class:`DesignCritic`), and the policy follows PPO's clipped surrogate (:class:`DesignPPOLoss`)
instead of Trajectory Balance: it maximises the expected score rather than sampling in
proportion to a reward. Where it departs from the original is said in docs/baselines.md.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from robonet.core.config import bounded, check_bounds
from robonet.envs.design_env import DesignEnv
from robonet.gflownet.loss import valid_steps
from robonet.gflownet.policy import GraphPolicy, make_actor
from robonet.gflownet.sampling import DesignSampler

__all__ = ["DesignCritic", "DesignPPOConfig", "DesignPPOLoss", "DesignPPOTrainer"]


@dataclass(frozen=True)
class DesignPPOConfig:
    """PPO of the design policy (a recipe's ``generator.design_ppo`` section, with ``sampler: transform2act``).

    Args:
        epochs: passes over each batch of design trajectories (one minibatch: the whole batch).
        clip_epsilon: PPO's ratio clip.
        entropy_coeff: weight of the design policy's entropy bonus (keeps the skeleton stage exploring).
        critic_coeff: weight of the baseline's squared error.
        critic_hidden: width of :class:`DesignCritic`.
    """

    epochs: int = bounded(4, ge=1)
    clip_epsilon: float = bounded(0.2, gt=0)
    entropy_coeff: float = bounded(0.01, ge=0)
    critic_coeff: float = bounded(0.5, ge=0)
    critic_hidden: int = bounded(64, ge=1)


class DesignCritic(nn.Module):
    """The baseline ``V(partial design) [*, 1]``: an MLP of the sum and mean of its nodes' encodings.

    The nodes' features (:class:`DesignEnv`'s ``node_feat``: kind, options, slot, depth, reach)
    are encoded one by one and pooled over the real nodes, so the value is independent of row
    order; the node count enters through the sum.

    Args:
        num_features: the env's ``num_features``.
        hidden: the encoding width.
    """

    def __post_init__(self):
        check_bounds(self, "DesignPPOConfig")   # the bounds the recipe loader checks too

    def __init__(self, num_features: int, hidden: int = 64):
        super().__init__()
        self.encode = nn.Sequential(nn.Linear(num_features, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU())
        self.value = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.SiLU(), nn.Linear(hidden, 1))

    def forward(self, node_feat: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        m = node_mask[..., None].to(node_feat.dtype)
        h = self.encode(node_feat) * m
        total = h.sum(-2)
        return self.value(torch.cat([total, total / m.sum(-2).clamp(min=1.0)], -1))


class DesignPPOLoss(LossModule):
    """PPO's clipped surrogate on whole design trajectories, plus the baseline's error and an entropy bonus.

    Input: a ``[B, T]`` rollout of :class:`DesignEnv` whose steps carry the sampler's
    ``action_log_prob`` and, written by the trainer, the ``advantage`` and the ``value_target`` (the
    trajectory's score) of every step; steps after a trajectory's first ``done`` are ignored.

    Returns ``loss_objective``, ``loss_critic``, ``loss_entropy`` and detached diagnostics
    (``entropy``, ``clip_fraction``, ``kl_approx``).

    Args:
        actor_network: the design policy's actor (:func:`~robonet.gflownet.policy.make_actor`).
        critic_network: a module writing ``state_value`` (a :class:`DesignCritic` in a TensorDictModule).
        clip_epsilon: the ratio clip.
        entropy_coeff: the entropy bonus's weight.
        critic_coeff: the critic loss's weight.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable input keys (``loss.set_keys(name=key)``).

        Attributes:
            action: the flat design action. Defaults to ``"action"``.
            sample_log_prob: its log-probability when sampled. Defaults to ``"action_log_prob"``.
            advantage: the step's advantage. Defaults to ``"advantage"``.
            value_target: the baseline's target. Defaults to ``"value_target"``.
            value: the baseline's output. Defaults to ``"state_value"``.
            done: where a trajectory ends. Defaults to ``("next", "done")``.
        """

        action: NestedKey = "action"
        sample_log_prob: NestedKey = "action_log_prob"
        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"
        done: NestedKey = ("next", "done")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction", "kl_approx"]

    def __init__(self, actor_network: ProbabilisticTensorDictSequential, critic_network: TensorDictModule, *,
                 clip_epsilon: float = 0.2, entropy_coeff: float = 0.01, critic_coeff: float = 0.5):
        super().__init__()
        self.actor_network, self.critic_network = actor_network, critic_network
        self.clip_epsilon, self.entropy_coeff, self.critic_coeff = clip_epsilon, entropy_coeff, critic_coeff

    @property
    def functional(self) -> bool:
        return False

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return list({k.action, k.sample_log_prob, k.advantage, k.value_target, k.done,
                     *self.actor_network.in_keys, *self.critic_network.in_keys})

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        if tensordict.batch_dims != 2:
            raise ValueError(f"DesignPPOLoss needs a [B, T] rollout, got batch_size {list(tensordict.shape)}")
        valid = valid_steps(tensordict.get(k.done).reshape(tensordict.shape))
        steps = tensordict.select(k.action, k.sample_log_prob, k.advantage, k.value_target,
                                  *self.actor_network.in_keys, *self.critic_network.in_keys)[valid]
        dist = self.actor_network.get_dist(steps)
        log_weight = dist.log_prob(steps.get(k.action)) - steps.get(k.sample_log_prob).reshape(-1)
        advantage = steps.get(k.advantage).reshape(-1)
        ratio = log_weight.exp()
        clipped = ratio.clamp(1.0 - self.clip_epsilon, 1.0 + self.clip_epsilon)
        entropy = dist.entropy()
        value = self.critic_network(steps.select(*self.critic_network.in_keys)).get(k.value).reshape(-1)
        return TensorDict(
            loss_objective=-torch.minimum(ratio * advantage, clipped * advantage).mean(),
            loss_critic=self.critic_coeff * (value - steps.get(k.value_target).reshape(-1)).square().mean(),
            loss_entropy=-self.entropy_coeff * entropy.mean(),
            entropy=entropy.mean().detach(),
            clip_fraction=((ratio - 1.0).abs() > self.clip_epsilon).float().mean().detach(),
            kl_approx=(ratio.detach() - 1.0 - log_weight.detach()).mean(),
        )


class DesignPPOTrainer(DesignSampler):
    """Trains a :class:`GraphPolicy` by PPO on its designs' scores: the Transform2Act-style design stage.

    The same ``sample`` / ``train_step`` / ``state_dict`` interface as
    :class:`~robonet.gflownet.trainer.GFlowNetTrainer`, so :class:`~robonet.experiments.codesign.CoDesign`
    runs it unchanged; it learns from the candidates' scores (``learns_from = "score"``), not
    from log R. Scores are standardised over the batch before they become advantages, so their
    scale (a return of 10 or of 1,000) does not change the step.

    Args:
        env: the :class:`DesignEnv` of the design space (its batch size is the default batch).
        policy: the design policy (its ``log_z`` is unused).
        config: the PPO settings.
        batch_size: trajectories per :meth:`sample`.
        lr: Adam learning rate of the policy and the critic.
        temperature: the sampling temperature (a float, or an object with a float ``.value``).
        epsilon: ε-uniform mixing while sampling (0: on-policy, as PPO assumes).
        seed: seeds the sampler's random generator.
        grad_clip: the gradient-norm clip (``None``: none).
    """

    learns_from = "score"

    def __init__(self, env: DesignEnv, policy: GraphPolicy, config: DesignPPOConfig = DesignPPOConfig(), *,
                 batch_size: int = 32, lr: float = 1e-3, temperature: float | Any = 1.0, epsilon: float = 0.0,
                 seed: int = 0, grad_clip: float | None = 10.0):
        super().__init__(env, policy, batch_size=batch_size, temperature=temperature, epsilon=epsilon, seed=seed)
        self.config, self.grad_clip = config, grad_clip
        self.critic = DesignCritic(env.num_features, config.critic_hidden)
        self.loss = DesignPPOLoss(make_actor(policy, env),
                                  TensorDictModule(self.critic, in_keys=["node_feat", "node_mask"],
                                                   out_keys=["state_value"]),
                                  clip_epsilon=config.clip_epsilon, entropy_coeff=config.entropy_coeff,
                                  critic_coeff=config.critic_coeff)
        params = [p for p in policy.parameters() if p is not policy.log_z] + list(self.critic.parameters())
        self.optimizer = torch.optim.Adam(params, lr=lr)
        self._params = params

    def train_step(self, trajectories: TensorDictBase, score: torch.Tensor | Iterable[float]) -> dict[str, float]:
        """``epochs`` PPO steps on ``trajectories`` whose designs scored ``score [B]``."""
        score = torch.as_tensor(score, dtype=torch.float32).reshape(-1)
        B, T = trajectories.shape
        if score.shape[0] != B:
            raise ValueError(f"score has {score.shape[0]} values for {B} trajectories")
        if not torch.isfinite(score).all():
            raise ValueError(f"score must be finite, got {score[~torch.isfinite(score)][:3].tolist()}")
        target = (score - score.mean()) / (score.std() + 1e-8) if B > 1 else score * 0.0
        target = target[:, None, None].expand(B, T, 1)
        with torch.no_grad():
            baseline = self.critic(trajectories.get("node_feat"), trajectories.get("node_mask"))
        trajectories.set("value_target", target.clone())
        trajectories.set("advantage", target - baseline)
        metrics: dict[str, float] = {}
        for _ in range(self.config.epochs):
            out = self.loss(trajectories)
            total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            metrics = {k: float(v.detach()) for k, v in out.items()}
            if self.grad_clip is not None:
                metrics["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(self._params, self.grad_clip))
            self.optimizer.step()
        metrics["score_batch_std"] = float(score.std()) if B > 1 else 0.0
        return metrics

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "critic": self.critic.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "rng": self.rng_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "critic" not in state:
            raise ValueError("the checkpoint's generator was not trained by PPO (sampler: transform2act)")
        self.policy.load_state_dict(state["policy"])
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.load_rng_state(state["rng"])
