"""The shared base of robonet's reward transforms: named keys and offline batch use.

A reward here is computed once per *terminal design*, after its (expensive) evaluation, on a
TensorDict with one row per design. TorchRL's :meth:`Transform.forward` does not call
:meth:`Transform._call`, so a ``_call``-only transform fails on such a batch; this base routes
both paths to one ``_call``, so the same object works in ``Compose(...)(batch)``, as a
collector ``postproc`` and inside a ``TransformedEnv`` (on the ``"next"`` tensordict).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import Transform


class RewardTransform(Transform):
    """A transform with named, configurable keys over a batch of designs.

    Subclasses list the names of their inputs and outputs (``in_names``/``out_names``) and the
    default key of each name (``default_keys``). Keys can be given positionally as
    ``in_keys``/``out_keys`` (in the order of the names), or by name with :meth:`set_keys`, as a
    TorchRL loss does. Per-row values are read as ``[*B]`` (``[*B, 1]`` is accepted and
    flattened) and every output is written as ``[*B]``, the batch size of the tensordict.
    """

    in_names: tuple[str, ...] = ()
    out_names: tuple[str, ...] = ()
    default_keys: dict[str, NestedKey] = {}

    def __init__(self, in_keys: Sequence[NestedKey] | None = None, out_keys: Sequence[NestedKey] | None = None):
        super().__init__(
            in_keys=self._resolve(in_keys, self.in_names, "in_keys"),
            out_keys=self._resolve(out_keys, self.out_names, "out_keys"),
        )

    def _resolve(self, keys, names, what):
        if keys is None:
            return [self.default_keys[n] for n in names]
        keys = [keys] if isinstance(keys, (str, tuple)) else list(keys)
        if len(keys) != len(names):
            raise ValueError(f"{type(self).__name__} {what}={keys} must give {len(names)} keys, for {list(names)}")
        return keys

    # -- keys --------------------------------------------------------------------------------
    def key(self, name: str) -> NestedKey:
        """The tensordict key used for ``name`` (the input's, for a name that is both input and output)."""
        if name in self.in_names:
            return self.in_keys[self.in_names.index(name)]
        if name in self.out_names:
            return self.out_keys[self.out_names.index(name)]
        raise ValueError(f"{type(self).__name__} has no key named {name!r}; names: {self._names()}")

    def set_keys(self, **keys: NestedKey) -> RewardTransform:
        """Point named inputs/outputs at other keys, e.g. ``set_keys(score="score_raw")``; returns self."""
        unknown = sorted(set(keys) - set(self._names()))
        if unknown:
            raise ValueError(f"{type(self).__name__}.set_keys got unknown names {unknown}; allowed: {self._names()}")
        ins, outs = list(self.in_keys), list(self.out_keys)
        for name, k in keys.items():
            if name in self.in_names:
                ins[self.in_names.index(name)] = k
            if name in self.out_names:
                outs[self.out_names.index(name)] = k
        self.in_keys, self.out_keys = ins, outs
        return self

    def _names(self) -> list[str]:
        return list(self.in_names) + [n for n in self.out_names if n not in self.in_names]

    # -- reading and writing ---------------------------------------------------------------
    def _get(self, td: TensorDictBase, name: str) -> torch.Tensor:
        key = self.key(name)
        value = td.get(key, None)
        if value is None:
            raise ValueError(f"{type(self).__name__} needs key {key!r} ({name}); the batch has {list(td.keys(True))}")
        return value

    def _per_row(self, td: TensorDictBase, name: str) -> torch.Tensor:
        """A per-design value as ``[*B]``; ``[*B, 1]`` is flattened, any other shape refused."""
        value = self._get(td, name)
        shape = td.batch_size
        if value.shape == shape + (1,):
            value = value.squeeze(-1)
        if value.shape != shape:
            raise ValueError(
                f"{type(self).__name__}: {self.key(name)!r} has shape {list(value.shape)}; "
                f"allowed: {list(shape)} or {list(shape) + [1]} for batch size {list(shape)}"
            )
        return value

    def _set(self, td: TensorDictBase, name: str, value: torch.Tensor) -> None:
        # By output name: an in-place transform has the same name on both sides, possibly two keys.
        td.set(self.out_keys[self.out_names.index(name)], value)

    def __repr__(self) -> str:
        extra = self.extra_repr()
        return f"{type(self).__name__}(in_keys={self.in_keys}, out_keys={self.out_keys}{', ' + extra if extra else ''})"

    # -- the two TorchRL entry points share one implementation ----------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:  # pragma: no cover - abstract
        raise NotImplementedError


def scalar_of(obj: float | object, what: str) -> float:
    """A float from a number or from an object with a float ``.value`` (a schedule)."""
    value = getattr(obj, "value", obj)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a number or have a float .value, got {obj!r}") from None
