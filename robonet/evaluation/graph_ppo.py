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
from robonet.evaluation.ppo import PPOConfig, _Run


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

    def _build(self) -> None:
        cfg = self.cfg
        self.loss = ClipPPOLoss(make_graph_actor(self.model), make_graph_critic(self.model),
                                clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                                critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True,
                                functional=False)
        self.gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=None, average_gae=False)
        self.optim = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, eps=1e-5)
        self.reward_scale = ReturnScale(cfg.num_envs, cfg.gamma) if cfg.normalize_reward else None

    @staticmethod
    def _graph(td: TensorDict) -> TensorDict:
        return td.select(*GRAPH_KEYS)

    @torch.no_grad()
    def _collect(self, td: TensorDict, steps: int, ep_ret: torch.Tensor):
        n, dim = self.cfg.num_envs, self.action_dim
        obs, nxt_obs, actions, logps, rewards, dones, terms = [], [], [], [], [], [], []
        returns, distances, raw_max = [], [], 0.0
        for _ in range(steps):
            graph = self._graph(td)
            loc, scale = self.model.actor(*(graph[k] for k in GRAPH_KEYS))
            dist = MaskedNormal(loc, scale, graph["actuator_mask"])
            action = dist.sample()
            td.set("action", action[:, :dim].clamp(-1.0, 1.0))
            out, td = self.env.step_and_maybe_reset(td)
            self.spent += n
            nxt = out["next"]
            reward = nxt["reward"].reshape(n)
            done = nxt["done"].reshape(n)
            raw_max = max(raw_max, float(reward.abs().max()))
            obs.append(graph)
            nxt_obs.append(self._graph(nxt))
            actions.append(action)
            logps.append(dist.log_prob(action))
            rewards.append(reward if self.reward_scale is None else self.reward_scale(reward, done))
            dones.append(done)
            terms.append(nxt["terminated"].reshape(n))
            ep_ret += reward.double()
            if bool(done.any()):
                returns += ep_ret[done].tolist()
                distances += nxt["forward_distance"].reshape(n)[done].double().tolist()
                ep_ret[done] = 0.0
        observations, following = torch.stack(obs), torch.stack(nxt_obs)
        self._check_physics((("observation", observations["node_obs"]), ("next observation", following["node_obs"]),
                             ("root observation", following["root_obs"]), ("reward", torch.stack(rewards))), raw_max)
        batch = observations.update({
            "action": torch.stack(actions), "action_log_prob": torch.stack(logps),
            "next": following.update({"reward": torch.stack(rewards).unsqueeze(-1),
                                      "done": torch.stack(dones).unsqueeze(-1),
                                      "terminated": torch.stack(terms).unsqueeze(-1)}),
        })
        batch.batch_size = [steps, n]
        return batch.transpose(0, 1), td, returns, distances  # GAE wants time last: [num_envs, steps]

    def _update(self, batch: TensorDict) -> None:
        with torch.no_grad():
            both = torch.stack([self._graph(batch), self._graph(batch["next"])])
            values = self.model.critic(*(both[k] for k in GRAPH_KEYS))
            batch.set("state_value", values[0])
            batch.set(("next", "state_value"), values[1])
            self.gae(batch)
        flat = batch.reshape(-1)
        self._optimise(flat, self.model.parameters())
        # The statistics move after the batch's update, so collection and update saw the same normaliser.
        self.model.update_normalizer(flat["node_obs"], flat["root_obs"], flat["node_mask"], flat["node_type"])

    def policy_state(self) -> dict[str, Any]:
        return {"model": {k: v.detach().clone() for k, v in self.model.state_dict().items()}}
