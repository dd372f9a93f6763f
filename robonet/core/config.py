"""Recipes: YAML files resolved into typed, validated experiment configs.

A recipe names its experiment (``experiment: toy``); the experiment's module (see
:data:`EXPERIMENTS`) supplies a dataclass ``Config`` and ``run(config, out_dir, resume)``.
Resolution, in order: read the YAML, deep-merge the selected ``profiles:`` sections in the order
given, apply ``--set a.b=value`` overrides (values parsed with ``yaml.safe_load``), import the
recipe's ``imports:`` (and the command line's ``--import``; :mod:`robonet.core.plugins`), then check
every key and type against the dataclass. Mistakes give one-line errors that name the key::

    unknown key 'foo' in section 'generator'; allowed: batch_size, epsilon, ...
    generator.lr must be float, got 'abc'
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import math
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from robonet.core import plugins
from robonet.core.registry import Registry
from robonet.core.validate import is_real, is_whole

#: experiment name -> the dotted path of a module with ``Config`` and ``run`` (imported when used).
EXPERIMENTS = Registry("experiment")
EXPERIMENTS.register("toy", "robonet.experiments.toy")
EXPERIMENTS.register("codesign", "robonet.experiments.recipe")


def register_experiment(name: str, module: str) -> None:
    """Make ``experiment: name`` in a recipe dispatch to ``module`` (a dotted import path)."""
    EXPERIMENTS.register(name, module, overwrite=True)


def experiment_module(name: Any) -> types.ModuleType:
    if name not in EXPERIMENTS:   # a recipe's own wording: the entry is missing, or names no experiment
        what = "the recipe has no 'experiment' entry" if name is None else f"unknown experiment {name!r}"
        raise ValueError(f"{what}; allowed: {', '.join(EXPERIMENTS.names())}")
    return importlib.import_module(EXPERIMENTS.get(name))


# -- raw YAML ---------------------------------------------------------------------------------
def parse_yaml(text: str, name: str | Path) -> Any:
    """``yaml.safe_load`` of a file's text whose errors say ``in "recipe.yaml", line 3`` (of a bare
    string PyYAML says ``in "<unicode string>"``, which names nothing)."""
    stream = io.StringIO(text)
    stream.name = str(name)
    return yaml.safe_load(stream)


def read_recipe(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recipe {str(path)!r} does not exist")
    try:
        data = parse_yaml(path.read_text(), path)
    except yaml.YAMLError as err:
        raise ValueError(f"recipe {str(path)!r} is not valid YAML: {' '.join(str(err).split())}") from None
    if not isinstance(data, dict):
        raise ValueError(f"recipe {str(path)!r} must be a mapping of sections, got {type(data).__name__}")
    return data


def _named_list(value: Any) -> bool:
    """A list of components each named by ``name`` (the ``rewards`` pipeline), names unique."""
    return (isinstance(value, list) and all(isinstance(e, Mapping) and "name" in e for e in value)
            and len({e["name"] for e in value}) == len(value))


def deep_merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``update`` over ``base``: mappings merge key by key, anything else replaces.

    A list of named components replaces the base list (its members and order are the update's),
    but each entry inherits the fields it leaves out from the base entry of the same name. So a
    profile that writes ``{name: log_reward}`` keeps the scale an earlier profile chose.
    """
    out = dict(base)
    for k, v in update.items():
        old = out.get(k)
        if isinstance(v, Mapping) and isinstance(old, Mapping):
            out[k] = deep_merge(old, v)
        elif _named_list(v) and _named_list(old):
            by_name = {e["name"]: e for e in old}
            out[k] = [deep_merge(by_name.get(e["name"], {}), e) for e in v]
        else:
            out[k] = v
    return out


def apply_profiles(raw: Mapping[str, Any], names: Iterable[str]) -> dict[str, Any]:
    """Merge the named ``profiles:`` sections into the recipe, in order; the section itself is dropped."""
    raw = dict(raw)
    profiles = raw.pop("profiles", None) or {}
    if not isinstance(profiles, Mapping):
        raise ValueError(f"'profiles' must map profile names to sections, got {type(profiles).__name__}")
    for name in names:
        if name not in profiles:
            raise ValueError(f"unknown profile {name!r}; available: {', '.join(sorted(profiles)) or 'none'}")
        if not isinstance(profiles[name], Mapping):
            raise ValueError(f"profile {name!r} must be a mapping of sections")
        raw = deep_merge(raw, profiles[name])
    return raw


def apply_overrides(raw: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Set ``a.b=value`` leaves; ``value`` is parsed as YAML (so ``3`` is an int, ``[1, 2]`` a list).

    A list of named components is addressed by name: ``rewards.log_reward.scale=0.02``.
    """
    raw = dict(raw)
    for item in overrides:
        key, sep, text = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise ValueError(f"override {item!r} must look like section.key=value")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ValueError(f"override {item!r}: the value is not valid YAML") from None
        node, i = raw, 0
        while i < len(parts) - 1:
            child = node.get(parts[i])
            if _named_list(child):   # rewards.log_reward.scale: the step after the list is a name
                names = [e["name"] for e in child]
                if i + 2 >= len(parts) or parts[i + 1] not in names:
                    raise ValueError(f"override {item!r}: {'.'.join(parts[:i + 1])} is a list of components; "
                                     f"name one of {', '.join(names)} and a field, or set the whole list")
                node[parts[i]] = [dict(e) for e in child]
                node, i = node[parts[i]][names.index(parts[i + 1])], i + 2
                continue
            if child is not None and not isinstance(child, Mapping):
                raise ValueError(f"override {item!r}: {'.'.join(parts[:i + 1])} is a value, not a section")
            node[parts[i]] = dict(child or {})
            node, i = node[parts[i]], i + 1
        node[parts[-1]] = value
    return raw


# -- typed validation -------------------------------------------------------------------------
def from_dict(cls: type, data: Any, section: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``, checking keys and types (recursively for nested dataclasses)."""
    where = f"section {section!r}" if section else "the recipe"
    if not isinstance(data, Mapping):
        raise TypeError(f"{section or 'the recipe'} must be a mapping, got {_show(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    renamed = getattr(cls, "RENAMED", {})
    for key in data:
        if key not in fields:
            hint = f" ('{key}' is now '{renamed[key]}')" if key in renamed else ""
            raise ValueError(f"unknown key {key!r} in {where}{hint}; allowed: {', '.join(fields)}")
    missing = [name for name, f in fields.items() if name not in data and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ValueError(f"{where} lacks {', '.join(missing)}")
    hints = typing.get_type_hints(cls)
    values = {}
    for k, v in data.items():
        name = f"{section}.{k}" if section else k
        values[k] = _check_bounds(_check(hints[k], v, name), fields[k].metadata, name)
    return cls(**values)


BOUNDS = ("ge", "gt", "le", "lt")


def bounded(default: Any = dataclasses.MISSING, **bounds: float) -> Any:
    """A dataclass field with a default and bounds: ``ge``, ``gt``, ``le``, ``lt``.

    The one way a config states its limits: the recipe loader (:func:`from_dict`) checks them for
    a YAML recipe and ``--set``, and :func:`check_bounds` for a config built in Python, so both
    give the same one line naming the field.
    """
    unknown = sorted(set(bounds) - set(BOUNDS))
    if unknown:
        raise TypeError(f"bounded() takes the bounds {', '.join(BOUNDS)}, got {', '.join(unknown)}")
    return dataclasses.field(default=default, metadata=bounds)


def check_bounds(config: Any, section: str | None = None) -> None:
    """Check every field of the dataclass ``config`` against its :func:`bounded` limits (for ``__post_init__``)."""
    section = section or type(config).__name__
    for f in dataclasses.fields(config):
        _check_bounds(getattr(config, f.name), f.metadata, f"{section}.{f.name}")


def _check_bounds(value: Any, bounds: Mapping[str, float], name: str) -> Any:
    """A field's ``metadata`` bounds: ``ge``, ``gt``, ``le``, ``lt`` (numbers only; None passes)."""
    if not is_real(value):
        return value
    for op, limit, ok in (("ge", ">=", lambda v, b: v >= b), ("gt", ">", lambda v, b: v > b),
                          ("le", "<=", lambda v, b: v <= b), ("lt", "<", lambda v, b: v < b)):
        bound = bounds.get(op)
        if bound is not None and not ok(value, bound):
            raise ValueError(f"{name} must be {limit} {bound:g}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return value


class Component(dict):
    """A section that names a registered component and gives its parameters: ``{name: X, **params}``.

    The one form of every named component in a recipe (a terrain, say). Subclasses implement
    :meth:`validate`, which the loader calls with the section's name so that an unknown name or
    parameter is one line before any work starts.
    """

    @property
    def name(self) -> str:
        return self["name"]

    @property
    def params(self) -> dict[str, Any]:
        return {k: v for k, v in self.items() if k != "name"}

    @classmethod
    def parse(cls, value: Any, where: str) -> Component:
        if not isinstance(value, Mapping):
            raise TypeError(f"{where} must be a mapping {{name: ..., **parameters}}, got {_show(value)}")
        value = dict(value)
        if isinstance(value.get("params"), Mapping):   # the older {name, params: {...}} form, flattened
            value = {**{k: v for k, v in value.items() if k != "params"}, **value["params"]}
        if not isinstance(value.get("name"), str):
            raise ValueError(f"{where} needs a 'name' (a string), got {_show(value.get('name'))}")
        spec = cls(value)
        spec.validate(where)
        return spec

    def validate(self, where: str) -> None:
        """Raise a one-line ValueError/TypeError if the name or a parameter is wrong."""


def _check(tp: Any, value: Any, name: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if isinstance(tp, type) and issubclass(tp, Component):
        return tp.parse(value, name)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, name)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _check(a, value, name)
            except (TypeError, ValueError) as err:
                errors.append(err)
                if isinstance(value, Mapping) and dataclasses.is_dataclass(a):
                    raise   # a mapping meant for the section: its own message names the key
        if len(errors) == 1:        # T | None: the one real alternative's message is the clearest
            raise errors[0]
        raise TypeError(f"{name} must be {_type_name(tp)}, got {_show(value)}")
    if origin is typing.Literal:
        if value not in args:
            raise ValueError(f"{name} must be one of {', '.join(map(repr, args))}, got {_show(value)}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise TypeError(f"{name} must be {_type_name(tp)}, got {_show(value)}")
        item = args[0] if args else Any
        checked = [_check(item, v, f"{name}[{i}]") for i, v in enumerate(value)]
        return checked if origin is list else tuple(checked)
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise TypeError(f"{name} must be a mapping, got {_show(value)}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise TypeError(f"{name} must be bool (true/false), got {_show(value)}")
        return value
    if tp is int:
        if not is_whole(value):
            raise TypeError(f"{name} must be int, got {_show(value)}")
        return value
    if tp is float:
        if isinstance(value, str):          # YAML 1.1 reads 1e-3 as text
            try:
                number = float(value)
            except ValueError:
                pass
            else:
                if math.isfinite(number):   # "nan" and "inf" are text, not numbers, to a recipe
                    return number
        if not is_real(value):
            raise TypeError(f"{name} must be float, got {_show(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise TypeError(f"{name} must be str, got {_show(value)}")
        return value
    raise TypeError(f"{name}: unsupported type {tp!r} in the schema")  # pragma: no cover - schema bug


def _type_name(tp: Any) -> str:
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args if a is not type(None))
    if typing.get_origin(tp) in (list, tuple):
        return f"a list of {_type_name(args[0])}" if args else "a list"
    if typing.get_origin(tp) in (dict, Mapping) or tp in (dict, Mapping) or dataclasses.is_dataclass(tp):
        return "a mapping"
    return getattr(tp, "__name__", str(tp))


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# -- the whole resolution ---------------------------------------------------------------------
def load_imports(raw: Mapping[str, Any], base: str | Path | None, given: Iterable[str] = ()) -> list[str]:
    """Import the installed plugins, ``given`` (``--import``, relative to the current directory) and the
    recipe's ``imports:`` list (files relative to ``base``, the recipe's directory); returns them all, canonical."""
    plugins.load_entry_points()
    first = plugins.load(given, what="--import")
    listed = raw.get("imports") or []
    if not isinstance(listed, list):
        raise ValueError(f"imports must be a list of module names or .py files, got {_show(listed)}")
    return plugins.merged(first, plugins.load(listed, base=base, what="imports entry"))


def resolve(path: str | Path, profiles: Iterable[str] = (), overrides: Iterable[str] = (),
            imports: Iterable[str] = (), *, recorded: bool = False) -> Any:
    """The typed config of a recipe, after profiles and overrides, with its imports (and ``imports``) loaded.

    ``recorded``: the file is a run's ``config.yaml``. A setting it lacks was added after the run was
    made, and the run ran as that setting's value then: the experiment's ``as_recorded(raw)`` hook
    fills those in (where a default has changed since), so a resumed or compared old run stays the
    experiment it was.
    """
    raw = apply_overrides(apply_profiles(read_recipe(path), profiles), overrides)
    raw["imports"] = load_imports(raw, Path(path).absolute().parent, imports)
    module = experiment_module(raw.get("experiment"))
    if recorded and hasattr(module, "as_recorded"):
        raw = module.as_recorded(raw)
    if "imports" not in {f.name for f in dataclasses.fields(module.Config)}:
        raw.pop("imports")   # an experiment without the field: its components were imported all the same
    return from_dict(module.Config, raw)


def prepare_run(config: Any, out_dir: str | Path) -> Path:
    """What every experiment's ``run`` does first, in one place: its torch threads, its components
    imported (the installed plugins and the config's ``imports``), and ``config.yaml`` written, so
    that the run directory is complete however the run was started."""
    set_threads(config.threads)
    plugins.load_entry_points()
    plugins.load(config.imports, what="imports entry")
    out_dir = Path(out_dir)
    save_config(config, out_dir / "config.yaml")
    return out_dir


def set_threads(threads: int) -> None:
    """Torch threads for a run (1 is fastest for robonet's small networks on shared cores)."""
    import torch

    if not is_whole(threads) or threads < 1:
        raise ValueError(f"threads must be an int >= 1, got {threads!r}")
    torch.set_num_threads(threads)


def to_dict(config: Any) -> dict[str, Any]:
    """The config as plain dicts, lists and scalars (what ``config.yaml`` holds)."""
    def plain(x: Any) -> Any:
        if isinstance(x, Mapping):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        return x

    return plain(dataclasses.asdict(config))


def recorded(config: Any) -> dict[str, Any]:
    """What ``config.yaml`` holds: :func:`to_dict`, with ``imports`` completed by the sources of the
    components the config uses (its ``used_components()``, if it has one), so that another process
    (``resume``, ``report``, ``export``, ``render``) can import them again."""
    d = to_dict(config)
    used = getattr(config, "used_components", None)
    sources = [plugins.source_of(f) for f in used()] if callable(used) else []
    if "imports" in d or any(sources):
        d["imports"] = plugins.merged([plugins.canonical(x) for x in d.get("imports") or []], sources)
    return d


def save_config(config: Any, path: str | Path) -> Path:
    """Write the resolved config as YAML (what the run really used, profiles, overrides and imports applied)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(recorded(config), sort_keys=False))
    return path
