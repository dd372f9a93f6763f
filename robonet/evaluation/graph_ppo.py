"""PPO of a :class:`GraphActorCritic` on one design: the inner loop of the shared-policy evaluator.

The same algorithm and bookkeeping as :class:`~robonet.evaluation.ppo.PPOEvaluator`'s run (TorchRL's
``ClipPPOLoss`` and ``GAE``, reward scaling, the learning curve, the blow-up checks), on the per-node
observations of :class:`~robonet.envs.locomotion.LocomotionEnv` instead of the flat vector, and
starting from given weights instead of a fresh network. Two differences, both for the shared
weights' sake:

* the normaliser's statistics change only *between* batches (from the batch just collected, after
  its update), so the observations a batch was collected with are normalised the same way in its
  update (the flat run stores normalised observations instead; a graph model normalises inside);
* the returned state is the whole model (actor, critic, normaliser), which the shared policy merges.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from robonet.envs.design import RobotDesign
from robonet.envs.locomotion import LocomotionEnv
from robonet.envs.node_observation import GRAPH_KEYS
from robonet.evaluation.graph_actor_critic import GraphActorCritic, MaskedNormal, make_graph_actor, make_graph_critic
from robonet.evaluation.networks import ReturnScale
from robonet.evaluation.ppo import PPOConfig, _Run, adam

_LAYOUT_KEYS = GRAPH_KEYS[2:]
"""The graph keys that describe the design, not its state: the same at every step of one design."""


class GraphRun(_Run):
    """One fine-tuning run of a graph actor-critic on one design (see the module docstring).

    Args:
        config: the inner PPO settings (``hidden`` and ``init_log_std`` are the model's business).
        model: the actor-critic to train, already holding the weights to start from.
        design: the robot.
        terrain: its terrain.
        budget: timesteps to train for.
        seed: seeds the env's reset noise (the caller seeds torch).
    """

    def __init__(self, config: PPOConfig, model: GraphActorCritic, design: RobotDesign, terrain: str, budget: int,
                 seed: int):
        self.cfg, self.budget, self.model = config, budget, model
        self.points: list[tuple[float, float, float, int]] = []
        self.spent = 0
        self.env = LocomotionEnv(design, terrain, config.num_envs, seed=seed,
                                 settings=config.env.replace(node_observations=True))
        self.action_dim = int(self.env.action_dim)
        self.trainable = self.action_dim > 0
        self._layout: dict[str, torch.Tensor] = {}   # the design's layout rows, set by _frames for _minibatch

    def _build(self) -> None:
        cfg = self.cfg
        self.loss = ClipPPOLoss(make_graph_actor(self.model), make_graph_critic(self.model),
                                clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                                critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True,
                                functional=False)
        self.gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=None, average_gae=False)
        self.optim = adam(self.model.parameters(), cfg.lr)
        self.reward_scale = ReturnScale(cfg.num_envs, cfg.gamma) if cfg.normalize_reward else None

    @staticmethod
    def _graph(td: TensorDict) -> TensorDict:
        return td.select(*GRAPH_KEYS)

    @torch.no_grad()
    def _collect(self, td: TensorDict, steps: int, ep_ret: torch.Tensor):
        n, dim = self.cfg.num_envs, self.action_dim
        # The design's layout (every key but the two observations) is the same at every step: it is
        # read once and expanded over the batch's steps, not stored per step.
        layout = {k: td[k] for k in _LAYOUT_KEYS}
        node_b, next_node_b = (torch.empty(steps, *td["node_obs"].shape) for _ in range(2))
        root_b, next_root_b = (torch.empty(steps, *td["root_obs"].shape) for _ in range(2))
        act_b, logp_b = torch.empty(steps, *layout["actuator_mask"].shape), torch.empty(steps, n)
        rew_b, done_b, term_b = torch.empty(steps, n), torch.empty(steps, n, dtype=torch.bool), \
            torch.empty(steps, n, dtype=torch.bool)
        returns, distances, raw_max = [], [], 0.0
        for t in range(steps):
            node_b[t], root_b[t] = td["node_obs"], td["root_obs"]
            loc, scale = self.model.actor(node_b[t], root_b[t], *layout.values())
            dist = MaskedNormal(loc, scale, layout["actuator_mask"])
            action = dist.sample()
            td.set("action", action[:, :dim].clamp(-1.0, 1.0))
            out, td = self.env.step_and_maybe_reset(td)
            self.spent += n
            nxt = out["next"]
            reward = nxt["reward"].reshape(n)
            done = nxt["done"].reshape(n)
            raw_max = max(raw_max, float(reward.abs().max()))
            next_node_b[t], next_root_b[t] = nxt["node_obs"], nxt["root_obs"]
            act_b[t], logp_b[t] = action, dist.log_prob(action)
            rew_b[t] = reward if self.reward_scale is None else self.reward_scale(reward, done)
            done_b[t], term_b[t] = done, nxt["terminated"].reshape(n)
            ep_ret += reward.double()
            if bool(done.any()):
                returns += ep_ret[done].tolist()
                distances += nxt["forward_distance"].reshape(n)[done].double().tolist()
                ep_ret[done] = 0.0
        self._check_physics((("observation", node_b), ("next observation", next_node_b),
                             ("root observation", next_root_b), ("reward", rew_b)), raw_max)
        fixed = {k: v.expand(steps, *v.shape) for k, v in layout.items()}
        batch = TensorDict({
            "node_obs": node_b, "root_obs": root_b, **fixed, "action": act_b, "action_log_prob": logp_b,
            "next": {"node_obs": next_node_b, "root_obs": next_root_b, **fixed, "reward": rew_b.unsqueeze(-1),
                     "done": done_b.unsqueeze(-1), "terminated": term_b.unsqueeze(-1)},
        }, batch_size=[steps, n])
        return batch.transpose(0, 1), td, returns, distances  # GAE wants time last: [num_envs, steps]

    def _update(self, batch: TensorDict) -> None:
        self._advantages(batch)
        flat = self._frames(batch)
        self._optimise(flat, self.model.parameters())
        # The statistics move after the batch's update, so collection and update saw the same normaliser.
        rows = flat.shape[0]
        self.model.update_normalizer(flat["node_obs"], flat["root_obs"], self._layout["node_mask"].expand(rows, -1),
                                     self._layout["node_type"].expand(rows, -1))

    @torch.no_grad()
    def _advantages(self, batch: TensorDict) -> None:
        """The critic's values of every state and the next ones, then GAE's advantages and targets."""
        both = torch.stack([self._graph(batch), self._graph(batch["next"])])
        values = self.model.critic(*(both[k] for k in GRAPH_KEYS))
        batch.set("state_value", values[0])
        batch.set(("next", "state_value"), values[1])
        self.gae(batch)

    def _frames(self, batch: TensorDict) -> TensorDict:
        """The batch's per-step entries as one flat batch of frames, for :meth:`_minibatch`.

        The loss reads no "next" entry once the advantages are in, and the layout is one design's,
        the same in every row: it is kept once and expanded over each minibatch instead of gathered.
        """
        self._layout = {k: batch[k][0, 0] for k in _LAYOUT_KEYS}
        return batch.exclude("next", *_LAYOUT_KEYS).reshape(-1)

    def _minibatch(self, flat: TensorDict, idx: torch.Tensor) -> TensorDict:
        mb = flat[idx]
        mb.update({k: v.expand(idx.numel(), *v.shape) for k, v in self._layout.items()})
        return mb

    def policy_state(self) -> dict[str, Any]:
        return {"model": {k: v.detach().clone() for k, v in self.model.state_dict().items()}}
