"""Checks of a recipe's reward chain, so that a chain that cannot train the generator is refused before any training.

A chain in the wrong order runs without complaint: ``[rate, log_reward, my_bonus]`` writes a
``score`` with the bonus (which the reports show) but the generator learns from the ``log_reward``
computed before it. Two checks catch what the chain's parts cannot see on their own:

* :func:`check_chain`, when the recipe is read: from each transform's declared TorchRL ``in_keys``
  and ``out_keys``, every key read is written before it (or is in the batch), something writes
  ``score``, the last entry writes ``log_reward``, and nothing after the first entry that writes
  ``log_reward`` changes ``score``.
* :func:`dry_run`, when the run is built: the composed transforms on a small trial batch, one at a
  time, so that a key a component fails to write, a ``score`` of the wrong shape or a NaN is one
  line naming the component that wrote it (not the ``LogReward`` that would trip over it later).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs import Compose

from robonet.rewards.base import RewardTransform
from robonet.rewards.registry import REWARDS

#: What the generator and the reports read from the reward batch: per design, finite.
SCORE, LOG_REWARD = "score", "log_reward"

#: The keys :func:`robonet.experiments.scoring.results_batch` gives the chain (docs/rewards.md, "The batch").
BATCH_KEYS = ("curve_timesteps", "curve_return", "curve_mask", "budget", "timesteps", "num_nodes", "cost_codes",
              "final_return", "final_distance", "ok")


def declared_keys(name: str, params: Mapping[str, Any]) -> tuple[list[NestedKey], list[NestedKey]] | None:
    """The ``(in_keys, out_keys)`` of the reward entry ``{name, **params}``, without building it.

    A :class:`RewardTransform` declares them in its ``_AcceptedKeys`` (``in_keys``/``out_keys`` in
    ``params`` replace them in order); another TorchRL transform is built to ask it. ``None``
    when that cannot be known before the run is built (a factory that needs what the build adds,
    such as a budget rule): :func:`dry_run` checks that entry instead.
    """
    factory = REWARDS.get(name)
    if isinstance(factory, type) and issubclass(factory, RewardTransform):
        defaults = factory._AcceptedKeys()
        keys = []
        for role in ("in", "out"):
            given = params.get(f"{role}_keys")
            fields = factory._fields(role)
            if given is None:
                keys.append([getattr(defaults, f) for f in fields])
            else:
                given = [given] if isinstance(given, (str, tuple)) else list(given)
                keys.append([unravel_key(k) for k in given])
        return keys[0], keys[1]
    try:
        built = REWARDS.make(name, **params)
    except Exception:  # noqa: BLE001 - e.g. a parameter the build fills in: judged by the dry run
        return None
    return [unravel_key(k) for k in built.in_keys], [unravel_key(k) for k in built.out_keys]


def check_chain(specs: Sequence[Mapping[str, Any]], where: str = "rewards") -> None:
    """Refuse, in one line naming the entry, a reward chain whose order cannot train the generator.

    The rules (docs/recipes.md, "The reward chain"): each key an entry reads is in the batch or
    written by an entry before it; some entry writes ``score``; the last entry writes
    ``log_reward``; no entry after the first that writes ``log_reward`` writes ``score`` (the
    generator would learn from a log R computed without it). Entries whose keys cannot be known
    before the build are skipped here and checked by :func:`dry_run`.
    """
    if not specs:
        raise ValueError(f"{where} is empty; it needs at least an entry that writes {SCORE!r} (rate) and a last "
                         f"one that writes {LOG_REWARD!r} (log_reward)")
    written: dict[NestedKey, str] = {k: "the batch" for k in BATCH_KEYS}
    first_log_reward = None
    unknown = False
    outs: list[NestedKey] = []
    for i, spec in enumerate(specs):
        name = spec["name"]
        label = f"{where}[{i}] ({name})"
        keys = declared_keys(name, {k: v for k, v in spec.items() if k != "name"})
        if keys is None:
            unknown = True
            continue
        ins, outs = keys
        if not unknown:
            missing = [k for k in ins if k not in written]
            if missing:
                raise ValueError(f"{label} reads {_show(missing)}, which neither the batch nor an entry before it "
                                 f"writes; written before it: {', '.join(map(str, written))}")
        if SCORE in outs and first_log_reward is not None:
            raise ValueError(f"{label} writes {SCORE!r} after {first_log_reward} has turned it into "
                             f"{LOG_REWARD!r}, so the generator would learn without it; allowed after "
                             f"{LOG_REWARD!r}: entries that change only {LOG_REWARD!r} (reward_exponent). "
                             f"Put {name} before the entry that writes {LOG_REWARD!r}")
        if LOG_REWARD in outs and first_log_reward is None:
            first_log_reward = label
        written.update({k: label for k in outs})
    if unknown:
        return
    if SCORE not in written:
        raise ValueError(f"no entry of {where} writes {SCORE!r}; allowed: a chain that starts with an entry "
                         f"writing it (rate)")
    last = f"{where}[{len(specs) - 1}] ({specs[-1]['name']})"
    if written.get(LOG_REWARD) != last:
        raise ValueError(f"the last entry of {where}, {last}, must write {LOG_REWARD!r} (the generator learns from "
                         f"it); it writes {_show(outs)}: "
                         f"end the list with log_reward")


def dry_run(reward: Compose, names: Sequence[str], batch: TensorDictBase, where: str = "rewards") -> TensorDictBase:
    """Run ``reward`` (the composed chain, entries named ``names``) on a trial ``batch``, one transform at a time.

    Before any training, a component that raises, fails to write a key it declares, or writes a
    ``score``/``log_reward`` that is not one finite number per design (``[B]`` or ``[B, 1]``) is
    a ValueError naming that component. The chain runs on a copy, so its state is left as it was.
    Returns the batch after the chain.
    """
    reward = copy.deepcopy(reward)   # a stateful component (a running mean, say) must not count the trial
    transforms = list(reward.transforms) if isinstance(reward, Compose) else [reward]
    if len(transforms) != len(names):
        raise ValueError(f"{where}: {len(names)} names for {len(transforms)} transforms")
    td = batch.clone()
    rows = list(td.batch_size)
    for i, (t, name) in enumerate(zip(transforms, names, strict=True)):
        label = f"{where}[{i}] ({name})"
        before = {k: td.get(k) for k in td.keys(True, True)}
        try:
            out = t(td)
        except Exception as err:  # noqa: BLE001 - any failure of user code, named by its entry
            raise ValueError(f"{label} fails on a trial batch of {rows[0]} designs, before any training: "
                             f"{type(err).__name__}: {' '.join(str(err).split())}") from None
        td = out if isinstance(out, TensorDictBase) else td
        declared = [unravel_key(k) for k in getattr(t, "out_keys", [])]
        absent = [k for k in declared if k not in td.keys(True, True)]
        if absent:
            raise ValueError(f"{label} declares out_keys {_show(declared)} but did not write {_show(absent)}")
        for key in (SCORE, LOG_REWARD):
            if key in td.keys() and td.get(key) is not before.get(key):
                _check_per_design(td.get(key), key, label, rows)
    for key in (SCORE, LOG_REWARD):
        if key not in td.keys():
            raise ValueError(f"{where}: no entry wrote {key!r}; the chain must write both {SCORE!r} and {LOG_REWARD!r}")
    return td


def _check_per_design(value: torch.Tensor, key: str, label: str, rows: list[int]) -> None:
    if list(value.shape) not in (rows, rows + [1]):
        raise ValueError(f"{label} wrote {key!r} of shape {list(value.shape)}; allowed: {rows} or {rows + [1]} "
                         f"(one number per design)")
    if not value.dtype.is_floating_point:
        raise ValueError(f"{label} wrote {key!r} as {value.dtype}; allowed: a floating dtype")
    bad = (~torch.isfinite(value.reshape(rows))).nonzero().flatten().tolist()
    if bad:
        raise ValueError(f"{label} wrote a non-finite {key!r} for trial rows {bad} (values "
                         f"{value.reshape(rows)[bad].tolist()}); a failed evaluation's row has ok=False, "
                         f"NaN final_return/final_distance and an empty curve, and must still get a number")


def _show(keys: Sequence[NestedKey]) -> str:
    return "[" + ", ".join(repr(k) for k in keys) + "]"


__all__ = ["BATCH_KEYS", "check_chain", "declared_keys", "dry_run"]
