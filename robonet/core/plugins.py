"""User components (terrains, reward transforms, budget rules) brought into every process that needs them.

A component is registered by ordinary Python (``@register_terrain("washboard")``), so a process
knows it only once the module that registers it has been imported. robonet imports three kinds
of source, in every command and every evaluation worker:

- **imports** named by the user: a recipe's ``imports:`` list, ``--import MODULE_OR_FILE`` on any
  ``robonet`` subcommand, or :func:`load` from Python. An entry is a dotted module name
  (``my_lab.terrains``, found on ``sys.path``) or the path of a ``.py`` file. A run directory's
  ``config.yaml`` records them, so ``resume``, ``report``, ``export`` and ``render`` find them again.
- **installed plugins**: every entry point of the ``robonet.core.plugins`` group (``importlib.metadata``;
  a package declares ``[project.entry-points."robonet.plugins"] my_lab = "my_lab.robonet"``). The
  entry point names a module, imported for its registrations, or a function, called once.
- nothing else: a component defined in ``__main__`` of a script read from stdin or of a notebook
  cannot reach a worker process, and :func:`check_worker_importable` says so in one line.

Evaluation workers receive their pool's imports and the sources of their jobs' terrains
(:func:`source_of`) from their parent and load them before anything
else (:mod:`robonet.core.worker_boot`); Ray tasks do the same. This module imports nothing of
robonet, so the lightest worker boot can use it.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

ENTRY_POINT_GROUP = "robonet.plugins"

_LOADED: list[str] = []          # canonical specs loaded in this process, in order
_FILE_MODULES: dict[str, str] = {}   # absolute file path -> the module name it was loaded as
_ENTRY_POINTS_LOADED = False


def is_file_spec(spec: str) -> bool:
    """A spec names a file when it ends in ``.py`` or holds a path separator; else it is a module name."""
    return spec.endswith(".py") or "/" in spec or "\\" in spec


def canonical(spec: Any, base: str | Path | None = None, what: str = "import") -> str:
    """``spec`` as it is recorded: a module name as given, a file as its absolute path (relative to ``base``)."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"{what} {spec!r} must be a module name or the path of a .py file")
    spec = spec.strip()
    if not is_file_spec(spec):
        return spec
    path = Path(spec).expanduser()
    if not path.is_absolute():
        path = Path(base or Path.cwd()) / path
    return str(path.resolve())


def _load_file(path: str, what: str) -> None:
    if path in _FILE_MODULES:
        return
    if not Path(path).is_file():
        raise ValueError(f"{what} {path!r}: no such file")
    for name, module in list(sys.modules.items()):   # imported already (``import lab_components``): run it once
        if getattr(module, "__file__", None) and Path(module.__file__).resolve() == Path(path):
            _FILE_MODULES[path] = name
            return
    stem = Path(path).stem
    name = stem if stem.isidentifier() and stem not in sys.modules else f"robonet_user_{stem}_{len(_FILE_MODULES)}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"{what} {path!r} cannot be imported as Python")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module   # before it runs: pickling its classes by reference finds it
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    _FILE_MODULES[path] = name


def load(specs: Iterable[Any] | None, base: str | Path | None = None, what: str = "import") -> list[str]:
    """Import each module name or ``.py`` file of ``specs`` (once per process); returns their canonical specs.

    Relative file paths are taken from ``base`` (default: the current directory). A failure is a
    one-line ``ValueError`` naming the spec: a module that is not found, a missing file, or the
    exception the module raised while it ran (``ROBONET_DEBUG=1`` shows its traceback).
    """
    if specs is None:
        return []
    if isinstance(specs, str) or not isinstance(specs, Iterable):
        raise ValueError(f"{what}s must be a list of module names or .py files, got {specs!r}")
    out = []
    for raw in specs:
        spec = canonical(raw, base, what)
        try:
            if is_file_spec(spec):
                _load_file(spec, what)
            else:
                importlib.import_module(spec)
        except ModuleNotFoundError as err:
            if is_file_spec(spec) or err.name is None or not (spec == err.name or spec.startswith(err.name + ".")):
                raise _failed(spec, what, err) from err
            raise ValueError(f"{what} {spec!r}: no module named {err.name!r} on sys.path (give a module name "
                             f"importable from here, or the path of a .py file)") from None
        except ValueError as err:
            if str(err).startswith(f"{what} "):
                raise
            raise _failed(spec, what, err) from err
        except Exception as err:  # noqa: BLE001 - the user's module failed: one line naming it
            raise _failed(spec, what, err) from err
        if spec not in _LOADED:
            _LOADED.append(spec)
        out.append(spec)
    return out


def _failed(spec: str, what: str, err: BaseException) -> ValueError:
    import os

    if os.environ.get("ROBONET_DEBUG"):
        raise err
    text = " ".join(str(err).split())[:200]
    return ValueError(f"{what} {spec!r} failed while it ran: {type(err).__name__}: {text}")


def loaded() -> list[str]:
    """The specs :func:`load` imported in this process, in order (what a worker process must import too)."""
    return list(_LOADED)


def module_of_file(path: str) -> str | None:
    """The module name a loaded ``.py`` file runs as (None if it was not loaded)."""
    return _FILE_MODULES.get(path)


def load_entry_points() -> list[str]:
    """Load every ``robonet.plugins`` entry point of the installed packages (once per process); returns their names."""
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return []
    _ENTRY_POINTS_LOADED = True
    names = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        where = f"plugin {ep.name!r} ({ep.value}, entry point group {ENTRY_POINT_GROUP!r})"
        try:
            target = ep.load()
            if callable(target) and not isinstance(target, type):
                target()
        except Exception as err:  # noqa: BLE001 - a broken installed plugin: one line naming it
            raise ValueError(f"{where} failed to load: {type(err).__name__}: {' '.join(str(err).split())[:200]}") \
                from err
        names.append(ep.name)
    return names


def source_of(factory: Any) -> str | None:
    """The import that defines ``factory`` in another process: the ``.py`` file it was loaded from
    (:func:`load`), or its module's name; None for robonet's own components and for ``__main__``."""
    module = getattr(factory, "__module__", None)
    if not isinstance(module, str) or module == "__main__" or module.split(".")[0] in ("robonet", "builtins"):
        return None
    for path, name in _FILE_MODULES.items():
        if name == module:
            return path
    return module


def merged(*lists: Iterable[str | None]) -> list[str]:
    """The specs of ``lists`` in order, each once (None left out)."""
    out: list[str] = []
    for specs in lists:
        out.extend(s for s in specs if s is not None and s not in out)
    return out


def check_worker_importable(factory: Any, what: str, reruns_main: bool = True) -> None:
    """Refuse, in one line, a component that an evaluation worker process could not build.

    A class defined in ``__main__`` reaches a spawned worker only when ``__main__`` is a real
    file (the worker runs it again as ``__mp_main__``); a script read from stdin, ``python -c``
    or a notebook has none. ``reruns_main=False``: the workers never run ``__main__`` (Ray's).
    """
    if getattr(factory, "__module__", None) != "__main__":
        return
    main_file = getattr(sys.modules.get("__main__"), "__file__", None)
    if reruns_main and main_file and Path(main_file).is_file():
        return
    source = ("a notebook or an interactive session" if not main_file else
              f"a script read from {main_file}" if not Path(main_file).is_file() else f"{main_file}")
    raise ValueError(f"{what} is defined in __main__ of {source}, which evaluation worker processes cannot "
                     f"import: put it in a module or .py file and name that in the recipe's imports: (or "
                     f"--import, or robonet.core.plugins.load([...])), or evaluate with backend 'serial'")
