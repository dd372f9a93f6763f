"""Names for components, so that recipes (Python or YAML) can say ``terrain: incline`` or ``name: rate``.

One small type serves every kind robonet names: terrains, reward transforms, budget rules and
experiments. A :class:`Registry` maps a name to a factory (a class or a function) and builds it
with parameters checked against the factory's signature, so a typo is one line naming the bad
value and the allowed ones. This module imports nothing of robonet, so every layer can use it.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

#: What an unknown name of a user-extensible kind adds: where a component of one's own must come from.
USER_COMPONENTS_HINT = ("one of your own is known once its module or file is imported: --import FILE on "
                        "the command line, or imports: [FILE] in the recipe")


class Registry:
    """A name → factory table for one kind of component.

    Args:
        kind: what the names name, as the error messages say it (``"terrain"``,
            ``"reward component"``).
        returns: if given, the type every factory must build. A class that is not a subclass is
            refused when it is registered; anything else is checked when :meth:`make` builds it.
        hint: said after the available names when a name is unknown (where a user's own ones come from).

    Example::

        WIDGETS = Registry("widget")

        @WIDGETS.register("round")
        class Round: ...

        WIDGETS.make("round")      # a Round
        WIDGETS.make("square")     # ValueError: unknown widget 'square'; available: round
    """

    def __init__(self, kind: str, returns: type | None = None, hint: str = ""):
        self.kind = kind
        self.returns = returns
        self.hint = hint
        self._entries: dict[str, Any] = {}

    # -- adding ------------------------------------------------------------------------------
    def register(self, name: str, factory: Any = None, *, overwrite: bool = False) -> Any:
        """Register ``factory`` under ``name`` and return it; without ``factory``, a decorator.

        Registering the same object twice is harmless; a different one under a taken name
        raises unless ``overwrite``.
        """
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.kind} name must be a non-empty string, got {name!r}")

        def add(f: Any) -> Any:
            old = self._entries.get(name)
            if old is not None and old is not f and not overwrite:
                raise ValueError(f"{self.kind} {name!r} is already registered to {old!r}; "
                                 "pass overwrite=True to replace it")
            if self.returns is not None and isinstance(f, type) and not issubclass(f, self.returns):
                raise TypeError(f"{self.kind} {name!r}: {f.__name__} is not a {self.returns.__name__}")
            self._entries[name] = f
            return f

        return add if factory is None else add(factory)

    # -- looking up --------------------------------------------------------------------------
    def names(self) -> list[str]:
        """The registered names, sorted."""
        return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._entries

    def get(self, name: str) -> Any:
        """The factory (or value) registered as ``name``."""
        if not isinstance(name, str) or name not in self._entries:
            hint = f"; {self.hint}" if self.hint else ""
            raise ValueError(f"unknown {self.kind} {name!r}; available: {', '.join(self.names())}{hint}")
        return self._entries[name]

    def make(self, name: str, /, **params: Any) -> Any:
        """Build the component registered as ``name`` with ``params``.

        The parameters are checked against the factory's signature first, so a misspelt one
        names itself and the allowed ones instead of surfacing as a traceback inside the factory.
        """
        factory = self.check(name, params)
        try:
            built = factory(**params)
        except Exception as err:
            placed = self.failed(name, params, err)
            if placed is err:
                raise
            raise placed from err
        if self.returns is not None and not isinstance(built, self.returns):
            raise TypeError(f"{self.kind} factory {name!r} returned {type(built).__name__}, "
                            f"not a {self.returns.__name__}")
        return built

    def failed(self, name: str, params: Mapping[str, Any], err: BaseException, what: str = "") -> Exception:
        """The error of a component's own code, placed: ``terrain 'rubble', parameter max_height=-0.1: ValueError:
        high - low < 0``. A message that names the component already (a check of its own) is kept as it is."""
        text = " ".join(str(err).split())
        if name in text and not what:
            return err
        given = ", ".join(f"{k}={v!r}" for k, v in params.items())
        place = f", parameter {given}" if len(params) == 1 else f", parameters {given}" if params else ""
        return ValueError(f"{self.kind} {name!r}{place}: {what}{type(err).__name__}: {text}")

    def check(self, name: str, params: Mapping[str, Any], *, complete: bool = True) -> Any:
        """The factory of ``name`` if ``params`` fit its signature (what :meth:`make` checks, without building).

        ``complete=False`` lets required parameters be missing (a builder fills them in later).
        """
        factory = self.get(name)
        try:
            signature = inspect.signature(factory)
        except (TypeError, ValueError):   # a builtin without a signature: let it check its own
            signature = None
        if signature is not None:
            allowed = [p.name for p in signature.parameters.values()
                       if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
            if not any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values()):
                unknown = sorted(set(params) - set(allowed))
                if unknown:
                    raise ValueError(f"{self.kind} {name!r} got unknown parameters {unknown}; allowed: {allowed}")
            try:
                (signature.bind if complete else signature.bind_partial)(**params)
            except TypeError as err:
                raise TypeError(f"{self.kind} {name!r}: {err}; parameters: {allowed}") from None
        return factory

    # -- tests and tools ---------------------------------------------------------------------
    def copy(self) -> Registry:
        """An independent registry with the same entries (a test can register into it freely)."""
        clone = Registry(self.kind, self.returns, self.hint)
        clone._entries = dict(self._entries)
        return clone

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self.names())})"

