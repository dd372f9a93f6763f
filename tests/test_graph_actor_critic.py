import copy

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, TensorDictModule, set_interaction_type
from torch.distributions import Normal
from torchrl.objectives import ClipPPOLoss

from robonet.envs import DesignSpace, ant_v5_design, ant_v5_space, random_design
from robonet.envs.locomotion import LocomotionEnv
from robonet.envs.node_observation import GRAPH_KEYS
from robonet.evaluation.graph_actor_critic import (
    GraphActorCritic,
    MaskedNormal,
    make_graph_actor,
    make_graph_critic,
)

SPACE = DesignSpace(max_nodes=10)


def branchy_design():
    """Three legs on the torso, the first with two children and a grandchild: siblings at two levels."""
    d = SPACE.initial_design()
    d = d.attach_indices((), 0, [1, 2, 3, 0]).attach_indices((), 1, [3, 1, 2, 1]).attach_indices((), 3, [4, 0, 1, 2])
    d = d.attach_indices((0,), 0, [0, 4, 2, 3]).attach_indices((0,), 2, [2, 2, 4, 4]).attach_indices((0, 2), 1, [1, 3, 0, 1])
    return d


def graph_obs(design, num_envs=2, steps=3, seed=0) -> TensorDict:
    """The GRAPH_KEYS entries of a few random steps of ``design``'s env (a moving state)."""
    env = LocomotionEnv(design, num_envs=num_envs, seed=seed, node_observations=True)
    td = env.reset()
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        td.set("action", torch.rand(num_envs, env.action_dim, generator=gen) * 2 - 1)
        td = env.step(td)["next"].exclude("reward")
    return td.select(*GRAPH_KEYS)


def args(td):
    return [td[k] for k in GRAPH_KEYS]


def model_for(space, *tds, **kwargs):
    torch.manual_seed(0)
    model = GraphActorCritic(space.max_nodes, space.max_slots, hidden=32, **kwargs)
    with torch.no_grad():  # as if trained: no zero-initialised bias or small last layer may hide a leak
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    for td in tds:  # non-trivial statistics, so the normaliser is part of what is checked
        model.update_normalizer(td["node_obs"], td["root_obs"], td["node_mask"], td["node_type"])
    return model


def permute_rows(td, order):
    """The same trees with their rows in ``order`` (new row i = old row order[i]); parents and actuators remapped."""
    order = torch.as_tensor(order)
    inv = torch.empty_like(order)
    inv[order] = torch.arange(len(order))

    def remap(idx):
        return torch.where(idx >= 0, inv[idx.clamp(min=0)], -1)

    out = td.clone()
    for k in ("node_obs", "node_mask", "node_parent", "node_type", "node_depth", "node_slot"):
        out[k] = td[k][:, order]
    out["node_parent"] = remap(out["node_parent"])
    out["actuator_node"] = remap(td["actuator_node"])
    return out


def sibling_reversed_order(paths, n_rows):
    """Row order of a depth-first walk that visits every node's children in reverse slot order."""
    out = []

    def visit(p):
        out.append(paths.index(p))
        for c in sorted((c for c in paths if len(c) == len(p) + 1 and c[:len(p)] == p), reverse=True):
            visit(c)

    visit(())
    return out + list(range(len(paths), n_rows))


@pytest.mark.parametrize("kind", ["siblings reversed", "any row order"])
def test_the_policy_is_invariant_to_the_order_of_sibling_nodes(kind):
    design = branchy_design()
    td = graph_obs(design)
    model = model_for(SPACE, td)
    N = SPACE.max_nodes
    if kind == "siblings reversed":
        order = sibling_reversed_order(design.paths, N)
    else:
        order = torch.randperm(N, generator=torch.Generator().manual_seed(1)).tolist()
    assert order != list(range(N))
    moved = permute_rows(td, order)
    loc, scale, value = model(*args(td))
    loc2, scale2, value2 = model(*args(moved))
    # Same actuator order (each actuator's node moved with its row): the same actions, the same value.
    assert torch.allclose(loc, loc2, atol=1e-6) and torch.equal(scale, scale2)
    assert torch.allclose(value, value2, atol=1e-6)
    # Actuators listed in the new row order: the actions permute with them (equivariance).
    nu = int(td["actuator_mask"][0].sum())
    a_order = torch.argsort(moved["actuator_node"][0, :nu])
    moved["actuator_node"][:, :nu] = moved["actuator_node"][:, a_order]
    loc3, _, _ = model(*args(moved))
    assert torch.allclose(loc3[:, :nu], loc[:, a_order], atol=1e-6)
    assert not torch.allclose(loc3[:, :nu], loc[:, :nu], atol=1e-6)  # the order did change


def test_one_round_carries_a_leaf_to_every_actuator():
    d = SPACE.initial_design()
    for depth in range(6):  # a chain of 6 links on slot 0, and a leg of 3 on slot 2: 9 hops leaf to leaf
        d = d.attach_indices((0,) * depth, 0, [1, 1, 2, 0])
    d = d.attach_indices((), 2, [2, 1, 1, 0]).attach_indices((2,), 0, [2, 1, 1, 0]).attach_indices((2, 0), 0, [3, 2, 1, 0])
    td = graph_obs(d, num_envs=1)
    model = model_for(SPACE, td, rounds=1)
    loc, _, value = model(*args(td))
    leaf = d.paths.index((0,) * 6)
    nudged = td.clone()
    nudged["node_obs"][0, leaf, 0] += 0.5  # the chain's end turns its joint
    loc2, _, value2 = model(*args(nudged))
    nu = int(td["actuator_mask"].sum())
    assert ((loc2 - loc)[0, :nu].abs() > 1e-7).all() and (value2 != value).all()


@pytest.mark.parametrize("space, designs", [
    (SPACE, [random_design(SPACE, n, np.random.default_rng(n)) for n in (2, 6, 10)]),
    (ant_v5_space(), [ant_v5_design(), ant_v5_design().remove((2, 0, 0)),
                      ant_v5_design().remove((3, 0, 0)).remove((3, 0)).remove((3,))]),
])
@pytest.mark.parametrize("options", [{}, {"shared_trunk": True, "log_std": "node"}])
def test_a_batch_of_different_designs_gives_what_each_gives_alone(space, designs, options):
    tds = [graph_obs(d, seed=i) for i, d in enumerate(designs)]
    assert len({int(td["node_mask"][0].sum()) for td in tds}) == 3
    model = model_for(space, *tds, **options)
    batch = torch.cat(tds)
    loc, scale, value = model(*args(batch))
    assert loc.shape == (6, space.max_nodes - 1) and value.shape == (6, 1)
    for i, td in enumerate(tds):
        a_loc, a_scale, a_value = model(*args(td))
        assert torch.allclose(loc[2 * i:2 * i + 2], a_loc, atol=1e-6)
        assert torch.allclose(scale[2 * i:2 * i + 2], a_scale, atol=1e-6)
        assert torch.allclose(value[2 * i:2 * i + 2], a_value, atol=1e-6)
    # The actor and the critic alone give the combined module's outputs; leading dims are kept.
    assert torch.allclose(model.actor(*args(batch))[0], loc) and torch.allclose(model.critic(*args(batch)), value)
    stacked = torch.stack([batch, batch])
    assert model(*args(stacked))[0].shape == (2, 6, space.max_nodes - 1)


def pad_rows(x, n):
    """``n`` padding rows (or actuator slots) in the layout's conventions: junk features, -1 indices, False masks."""
    shape = (x.shape[0], n, *x.shape[2:])
    if x.dtype == torch.bool:
        return torch.zeros(shape, dtype=torch.bool)
    return torch.full(shape, -1, dtype=x.dtype) if x.dtype == torch.int64 else torch.full(shape, 3e3)


def test_padded_nodes_and_actuators_contribute_nothing():
    design = random_design(SPACE, 5, np.random.default_rng(4))
    td = graph_obs(design)
    model = model_for(SPACE, td)
    loc, scale, value = model(*args(td))
    junk = td.clone()
    pad = ~td["node_mask"]
    junk["node_obs"][pad] = float("nan")
    junk["node_obs"][:, -1] = 1e6  # the last row is padding too
    loc2, scale2, value2 = model(*args(junk))
    assert torch.equal(loc, loc2) and torch.equal(scale, scale2) and torch.equal(value, value2)
    # More padding (rows and actuator slots) changes nothing either.
    wider = TensorDict({k: torch.cat([td[k], pad_rows(td[k], 3 if k.startswith("node") else 2)], 1)
                        for k in GRAPH_KEYS if k != "root_obs"}, batch_size=td.batch_size).set("root_obs", td["root_obs"])
    loc3, scale3, value3 = model(*args(wider))
    assert torch.allclose(loc3[:, :-2], loc, atol=1e-6) and torch.equal(scale3[:, :-2], scale)
    assert (loc3[:, -2:] == 0).all() and (scale3[:, -2:] == 1).all() and torch.allclose(value3, value, atol=1e-6)
    amask = td["actuator_mask"]
    assert not amask.all() and (loc[~amask] == 0).all() and (scale[~amask] == 1).all()
    # The distribution: padded slots sample 0 and add nothing to log-prob or entropy.
    dist = MaskedNormal(loc, scale, amask)
    action = dist.sample()
    assert (action[~amask] == 0).all() and (action[amask] != 0).all()
    nu = int(amask[0].sum())
    ref = Normal(loc[:, :nu], scale[:, :nu])
    assert torch.allclose(dist.log_prob(action), ref.log_prob(action[:, :nu]).sum(-1))
    assert torch.allclose(dist.log_prob(action.masked_fill(~amask, 5.0)), dist.log_prob(action))
    assert torch.allclose(dist.entropy(), ref.entropy().sum(-1))


def test_the_normaliser_counts_real_links_and_travels_with_the_weights(tmp_path):
    td = graph_obs(ant_v5_design(), num_envs=3)
    model = model_for(ant_v5_space())
    model.update_normalizer(td["node_obs"], td["root_obs"], td["node_mask"], td["node_type"])
    norm = model.normalizer
    assert norm.node.count.item() == pytest.approx(3 * 12 + 1e-4) and norm.root.count.item() == pytest.approx(3 + 1e-4)
    links = td["node_obs"][:, 1:].reshape(-1, td["node_obs"].shape[-1]).double()
    assert torch.allclose(norm.node.mean, links.mean(0) * 36 / (36 + 1e-4), atol=1e-6)
    torch.save(model.state_dict(), tmp_path / "w.pt")
    fresh = GraphActorCritic(13, 4, hidden=32)
    assert not torch.equal(fresh.normalizer.node.mean, norm.node.mean)
    fresh.load_state_dict(torch.load(tmp_path / "w.pt"))
    assert torch.equal(fresh.normalizer.node.var, norm.node.var)
    assert fresh.actor.normalizer is fresh.critic.normalizer is fresh.normalizer
    for a, b in zip(fresh(*args(td)), model(*args(td))):
        assert torch.equal(a, b)


def test_torchrl_wrappers_train_with_clip_ppo():
    tds = [graph_obs(ant_v5_design()), graph_obs(ant_v5_design().remove((1, 0, 0)), seed=1)]
    batch = torch.cat(tds)
    model = model_for(ant_v5_space(), batch)
    actor, critic = make_graph_actor(model), make_graph_critic(model)
    with torch.no_grad():
        out = critic(actor(batch.clone()))
    assert out["action"].shape == (4, 12) and out["state_value"].shape == (4, 1)
    real = out["actuator_mask"]
    assert (out["action"][~real] == 0).all() and (out["action"][real] != out["loc"][real]).all()  # it samples
    with set_interaction_type(InteractionType.DETERMINISTIC):
        assert torch.equal(actor(batch.clone())["action"], out["loc"])
    out["advantage"] = torch.randn(4, 1, generator=torch.Generator().manual_seed(0))
    out["value_target"] = torch.randn(4, 1, generator=torch.Generator().manual_seed(1))
    loss = ClipPPOLoss(actor, critic, normalize_advantage=False, entropy_coeff=0.0, functional=False)
    losses = loss(out)
    assert float(losses["kl_approx"]) == 0.0 and float(losses["mean_ratio"]) == pytest.approx(1.0, abs=1e-6)
    (losses["loss_objective"] + losses["loss_critic"]).backward()
    for part in (model.actor.trunk, model.critic.trunk, model.actor.mean, model.critic.value):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())


def _ppo_grads(model, batch, reuse):
    """ClipPPOLoss's losses and gradients; ``reuse=False`` gives the critic its own copy of the inputs."""
    actor, critic = make_graph_actor(model), make_graph_critic(model)
    if not reuse:
        critic = TensorDictModule(lambda *xs: model.critic(*(x.clone() for x in xs)), in_keys=list(GRAPH_KEYS),
                                  out_keys=["state_value"])
    loss = ClipPPOLoss(actor, critic, normalize_advantage=False, entropy_coeff=0.01, functional=False)
    model.zero_grad()
    losses = loss(batch.clone())
    (losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]).backward()
    return [float(losses[k].detach()) for k in ("loss_objective", "loss_critic")], [p.grad.clone() for p in model.parameters()]


def test_a_shared_trunk_embeds_once_per_loss_and_the_loss_is_the_same():
    batch = graph_obs(ant_v5_design(), num_envs=3)
    model = model_for(ant_v5_space(), batch, shared_trunk=True)
    with torch.no_grad():
        batch = make_graph_actor(model)(batch)
    batch["advantage"] = torch.randn(3, 1, generator=torch.Generator().manual_seed(0))
    batch["value_target"] = torch.randn(3, 1, generator=torch.Generator().manual_seed(1))
    calls = []
    model.actor.trunk.register_forward_hook(lambda *_: calls.append(1))
    reused_losses, reused = _ppo_grads(model, batch, reuse=True)
    assert len(calls) == 1                                     # the critic took the actor's embedding
    losses, grads = _ppo_grads(model, batch, reuse=False)
    assert len(calls) == 3 and losses == pytest.approx(reused_losses, abs=1e-6)
    for a, b in zip(reused, grads):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5)   # the same sums in another order


def test_the_embedding_memo_never_serves_changed_inputs_or_weights():
    td = graph_obs(ant_v5_design(), num_envs=2)
    model = model_for(ant_v5_space(), td, shared_trunk=True)
    inputs = args(td)
    with torch.no_grad():
        model.actor(*inputs)
        inputs[0].add_(1.0)                                    # written in place: a new observation
        assert torch.equal(model.critic(*inputs), model.critic(*[x.clone() for x in inputs]))
        model.actor(*inputs)
        model.critic.value[0].weight.add_(0.0)                 # the head is not the trunk: may still hit
        next(model.actor.trunk.parameters()).add_(0.1)         # an optimiser step on the trunk
        assert torch.equal(model.critic(*inputs), model.critic(*[x.clone() for x in inputs]))
        model.actor(*inputs)
        model.update_normalizer(td["node_obs"], td["root_obs"], td["node_mask"], td["node_type"])
        assert torch.equal(model.critic(*inputs), model.critic(*[x.clone() for x in inputs]))
    copy.deepcopy(model)                                       # a memo holding a graph does not block copies
    model.actor(*inputs)
    twin = copy.deepcopy(model)
    with torch.no_grad():                                      # a copy watches its own weights, not the original's
        twin.actor(*inputs)
        next(twin.actor.trunk.parameters()).add_(0.1)
        assert torch.equal(twin.critic(*inputs), twin.critic(*[x.clone() for x in inputs]))
        model.float()                                          # float64 statistics become new float32 buffers
        model.actor(*inputs)
        model.update_normalizer(td["node_obs"], td["root_obs"], td["node_mask"], td["node_type"])
        assert torch.equal(model.critic(*inputs), model.critic(*[x.clone() for x in inputs]))


@pytest.mark.parametrize("kwargs, message", [
    ({"log_std": "per-joint"}, "log_std='per-joint' is not allowed; use 'shared' or 'node'"),
    ({"rounds": 0}, "rounds >= 1"),
])
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GraphActorCritic(8, 4, **kwargs)


def test_layouts_that_are_not_trees_are_refused():
    td = graph_obs(ant_v5_design(), num_envs=1, steps=0)
    model = model_for(ant_v5_space())
    bad = td.clone()
    bad["node_depth"][0, 3] = 1  # a depth-3 shin said to hang at depth 1 below a depth-2 thigh
    with pytest.raises(ValueError, match="do not describe trees"):
        model(*args(bad))
