"""The shared base of robonet's reward components: TorchRL transforms over a batch of learning curves.

A reward is computed once per *terminal design*, after its (expensive) evaluation, on a
TensorDict with one row per design (the batch that :func:`robonet.experiments.codesign.results_batch`
builds, described in docs/rewards.md). Each component is a real :class:`~torchrl.envs.Transform`:

* offline, ``Compose(...)(batch)`` runs it on that batch. TorchRL's default ``forward`` would
  apply ``_apply_transform`` key by key instead of ``_call``, so :class:`RewardTransform` routes
  ``forward`` to ``_call``;
* inside a :class:`~torchrl.envs.TransformedEnv` whose step emits the curves, it runs on the
  ``"next"`` tensordict and declares what it writes in the env's specs
  (:meth:`RewardTransform.transform_output_spec`), so ``check_env_specs`` holds.

Keys are TorchRL's ``in_keys``/``out_keys``. Each transform names them in an ``_AcceptedKeys``
dataclass, the way TorchRL's objectives do, so that one key can be moved by name with
:meth:`RewardTransform.set_keys`.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform


def input_key(default: NestedKey) -> Any:
    """An ``_AcceptedKeys`` field the transform reads: one of its ``in_keys``, in field order."""
    return dataclasses.field(default=default, metadata={"role": "in"})


def output_key(default: NestedKey) -> Any:
    """An ``_AcceptedKeys`` field the transform writes: one of its ``out_keys``, in field order."""
    return dataclasses.field(default=default, metadata={"role": "out"})


def result_dtype(*dtypes: torch.dtype) -> torch.dtype:
    """The dtype of a transform's outputs: the widest floating dtype of its inputs, float32 if none is."""
    floating = [d for d in dtypes if d.is_floating_point]
    out = floating[0] if floating else torch.float32
    for d in floating[1:]:
        out = torch.promote_types(out, d)
    return out


class RewardTransform(Transform):
    """A TorchRL transform over a batch of designs, with keys named in ``_AcceptedKeys``.

    A subclass defines a dataclass ``_AcceptedKeys`` whose fields are its keys and their defaults,
    made with :func:`input_key` (read) or :func:`output_key` (written), and implements ``_call``.
    ``in_keys``/``out_keys`` are the input and output fields in order: give them positionally to
    the constructor, assign them, or move one key by name with :meth:`set_keys`.

    Per-row values are read as ``[*B]`` (``[*B, 1]`` is accepted) with :meth:`_per_row`. Outputs
    are written as ``[*B]``, except over an existing ``[*B, 1]`` entry (an env's ``reward``), whose
    shape they keep, and with :func:`result_dtype` of the inputs. In a ``TransformedEnv``, an
    output that is one of the env's reward keys replaces that reward; any other is an observation.

    Args:
        in_keys: the keys read, in the order of the input fields (default: the fields' defaults).
        out_keys: the keys written, in the order of the output fields.
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        """Subclasses list their keys here (:func:`input_key`, :func:`output_key`)."""

    def __init__(self, in_keys: Sequence[NestedKey] | None = None, out_keys: Sequence[NestedKey] | None = None):
        super().__init__()
        self._tensor_keys = self._AcceptedKeys()
        if in_keys is not None:
            self.in_keys = in_keys
        if out_keys is not None:
            self.out_keys = out_keys

    # -- keys --------------------------------------------------------------------------------
    @property
    def tensor_keys(self) -> Any:
        """The ``_AcceptedKeys`` instance: ``self.tensor_keys.score`` is the key named ``score``."""
        return self._tensor_keys

    @classmethod
    def _fields(cls, role: str) -> list[str]:
        return [f.name for f in dataclasses.fields(cls._AcceptedKeys) if f.metadata.get("role") == role]

    @property
    def in_keys(self) -> list[NestedKey]:
        return [getattr(self._tensor_keys, name) for name in self._fields("in")]

    @in_keys.setter
    def in_keys(self, keys: Sequence[NestedKey]) -> None:
        self._set_in_order(keys, "in")

    @property
    def out_keys(self) -> list[NestedKey]:
        return [getattr(self._tensor_keys, name) for name in self._fields("out")]

    @out_keys.setter
    def out_keys(self, keys: Sequence[NestedKey]) -> None:
        self._set_in_order(keys, "out")

    def _set_in_order(self, keys: Sequence[NestedKey], role: str) -> None:
        names = self._fields(role)
        keys = [keys] if isinstance(keys, (str, tuple)) else list(keys)
        if len(keys) != len(names):
            raise ValueError(f"{type(self).__name__} {role}_keys={keys} must give {len(names)} keys, for {names}")
        self.set_keys(**dict(zip(names, keys, strict=True)))

    def set_keys(self, **keys: NestedKey | None) -> RewardTransform:
        """Point named keys elsewhere, e.g. ``set_keys(cost="budget")``; ``None`` restores a default. Returns self."""
        allowed = [f.name for f in dataclasses.fields(self._AcceptedKeys)]
        unknown = sorted(set(keys) - set(allowed))
        if unknown:
            raise ValueError(f"{type(self).__name__}.set_keys got unknown names {unknown}; allowed: {allowed}")
        defaults = self._AcceptedKeys()
        for name, key in keys.items():
            setattr(self._tensor_keys, name, getattr(defaults, name) if key is None else unravel_key(key))
        return self

    def clone(self) -> RewardTransform:
        twin = super().clone()
        twin.__dict__["_tensor_keys"] = copy.copy(self._tensor_keys)
        return twin

    # -- reading and writing ---------------------------------------------------------------
    def _get(self, td: TensorDictBase, key: NestedKey) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            raise ValueError(f"{type(self).__name__} needs key {key!r}; the batch has {list(td.keys(True, True))}")
        return value

    def _per_row(self, td: TensorDictBase, key: NestedKey) -> torch.Tensor:
        """A per-design value as ``[*B]``; ``[*B, 1]`` is flattened, any other shape refused."""
        value = self._get(td, key)
        shape = td.batch_size
        if value.shape == shape + (1,):
            value = value.squeeze(-1)
        if value.shape != shape:
            raise ValueError(
                f"{type(self).__name__}: {key!r} has shape {list(value.shape)}; "
                f"allowed: {list(shape)} or {list(shape) + [1]} for batch size {list(shape)}"
            )
        return value

    def _write(self, td: TensorDictBase, key: NestedKey, value: torch.Tensor, dtype: torch.dtype) -> None:
        """Write a ``[*B]`` value, keeping the ``[*B, 1]`` shape of an entry it replaces."""
        old = td.get(key, None)
        if old is not None and old.shape == td.batch_size + (1,):
            value = value.unsqueeze(-1)
        td.set(key, value.to(dtype))

    # -- TorchRL: offline batches and environments --------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:  # pragma: no cover - abstract
        raise NotImplementedError

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # A reset emits observations, so an output that is an observation is computed there too
        # (the specs promise it); one that replaces the env's reward is not, as the reward is not there.
        present = set(tensordict_reset.keys(True, True))
        parent = self.parent
        rewards = set(parent.reward_keys) if parent is not None else set()
        if all(k in present for k in self.in_keys) and not rewards & set(self.out_keys):
            tensordict_reset = self._call(tensordict_reset)
        return tensordict_reset

    def transform_output_spec(self, output_spec: Composite) -> Composite:
        """Declare the outputs: in the reward spec where they replace a reward, else as observations.

        This is done on the whole output spec (rather than ``transform_observation_spec`` and
        ``transform_reward_spec`` separately) because where an output goes, and its dtype, depend
        on inputs that may sit in either part.
        """
        output_spec = output_spec.clone()
        observations = output_spec["full_observation_spec"]
        parts = [output_spec[p] for p in ("full_observation_spec", "full_reward_spec", "full_done_spec")
                 if p in output_spec.keys()]
        dtypes = []
        for key in self.in_keys:
            spec = next((p[key] for p in parts if key in p.keys(True, True)), None)
            if spec is None:
                known = [k for p in parts for k in p.keys(True, True)]
                raise ValueError(f"{type(self).__name__} needs key {key!r}; the env's specs have {known}")
            dtypes.append(spec.dtype)
        dtype = result_dtype(*dtypes)
        rewards = output_spec["full_reward_spec"] if "full_reward_spec" in output_spec.keys() else Composite()
        for key in self.out_keys:
            target = rewards if key in rewards.keys(True, True) else observations
            shape = target[key].shape if key in target.keys(True, True) else observations.shape
            target[key] = Unbounded(shape=shape, dtype=dtype, device=observations.device)
        return output_spec

    def __repr__(self) -> str:
        extra = self.extra_repr()
        return f"{type(self).__name__}(in_keys={self.in_keys}, out_keys={self.out_keys}{', ' + extra if extra else ''})"


def scalar_of(obj: float | object, what: str) -> float:
    """A float from a number or from an object with a float ``.value`` (a schedule)."""
    value = getattr(obj, "value", obj)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a number or have a float .value, got {obj!r}") from None
