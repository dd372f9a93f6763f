"""The checks every command makes of its inputs before it creates anything on disk.

Each check either returns the value or raises ``ValueError`` with one line that names the bad
value and says what is allowed; the command line turns that into ``robonet: error: ...`` and
exit status 2. The ``*_arg`` functions are ``argparse`` types (their errors are argparse's).
The same check serves every command, so a terrain, a seed or an output path is judged the same
way by ``run``, ``render``, ``train-design`` and ``export``.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from robonet.core.validate import is_whole


class UsageError(ValueError):
    """A command line that cannot be run as written (one line; exit status 2)."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse`` with one-line errors: ``robonet: error: <command>: <what is wrong>``, exit status 2.

    Stock argparse prints the whole usage (five lines and more) before the message; a script
    reading stderr, or a person, wants the one line that says what was wrong (``--help`` still
    prints the usage).
    """

    def error(self, message: str):
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        prefix = f"{command}: " if command else ""
        self.exit(2, f"robonet: error: {prefix}{' '.join(message.split())} (see --help)\n")


def _int(text: str, minimum: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def count_arg(text: str) -> int:
    """An ``argparse`` type: an int >= 1 (workers, steps, how many designs)."""
    return _int(text, 1, "an int >= 1")


def seed_arg(text: str) -> int:
    """An ``argparse`` type: a seed, an int >= 0."""
    return _int(text, 0, "a seed, an int >= 0")


def seed(value: Any, name: str = "seed") -> int:
    """A seed from a recipe (after ``--set``): an int >= 0."""
    if not is_whole(value) or value < 0:
        raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    return value


def terrain(name: Any, params: dict[str, Any] | None = None, what: str = "--terrain") -> str:
    """A registered terrain name (with parameters it accepts): the one terrain check of every command."""
    from robonet.envs.terrains import available_terrains, make_terrain

    if not isinstance(name, str) or name not in available_terrains():
        raise ValueError(f"{what}: unknown terrain {name!r}; available: {', '.join(available_terrains())}")
    make_terrain(name, **(params or {}))  # unknown or out-of-range parameters fail here, with their own line
    return name


def terrain_option(key: Any, params: list[str] | tuple[str, ...] = (), what: str = "--terrain") -> str:
    """``--terrain NAME`` or ``--terrain 'NAME{"param": value}'`` (a terrain key), with ``--terrain-param
    KEY=VALUE`` entries on top: the terrain key of a registered terrain with parameters it accepts,
    checked like a recipe's ``terrain:`` section (:func:`terrain`). The key's format is read by
    :func:`robonet.envs.terrains.parse_terrain_key` alone, so the command line and the recipe agree."""
    import yaml

    from robonet.envs.terrains import parse_terrain_key, terrain_key

    if not isinstance(key, str) or not key.strip():
        raise ValueError(f"{what}: a terrain name is needed, got {key!r}")
    try:
        name, given = parse_terrain_key(key.strip())
    except ValueError as err:
        raise ValueError(f"{what}: {err}; e.g. --terrain 'incline{{\"angle\": 10}}'") from None
    given = dict(given)
    for entry in params:
        k, eq, text = entry.partition("=")
        if not eq or not k.strip().isidentifier():
            raise ValueError(f"--terrain-param {entry!r} must be KEY=VALUE, e.g. --terrain-param angle=10")
        try:
            given[k.strip()] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ValueError(f"--terrain-param {entry!r}: {text!r} is not a value (a number, text, a list)") from None
    terrain(name, given, what=what)   # a known name, parameters it accepts, in range: one line otherwise
    return terrain_key(name, given)


def add_terrain_arguments(parser: argparse.ArgumentParser, help: str, default: str | None = None) -> None:
    """``--terrain NAME|'NAME{json}'`` and ``--terrain-param KEY=VALUE`` (repeatable): :func:`terrain_of_args` reads them."""
    parser.add_argument("--terrain", default=default, help=help + """; with parameters as 'NAME{"key": value}'""")
    parser.add_argument("--terrain-param", action="append", default=[], metavar="KEY=VALUE", dest="terrain_params",
                        help="a parameter of --terrain's terrain, e.g. --terrain-param bump_height=0.06 (repeatable)")


def terrain_of_args(args: argparse.Namespace) -> str | None:
    """The terrain key ``--terrain`` and ``--terrain-param`` give (:func:`terrain_option`), None when neither is given."""
    params = getattr(args, "terrain_params", None) or []
    if args.terrain is None:
        if params:
            raise ValueError(f"--terrain-param {params[0]!r} needs --terrain NAME: the terrain it is a parameter of")
        return None
    return terrain_option(args.terrain, params)


def _writable_ancestor(path: Path, flag: str) -> None:
    """The nearest existing ancestor of ``path`` must be a directory this process can write into."""
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{flag} {str(path)!r} cannot be created: {str(parent)!r} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {str(path)!r} cannot be created: {str(parent)!r} is not writable")


def output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """A directory to write into: an existing directory, or one that can be created (nothing is created here)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise ValueError(f"{flag} {str(path)!r} is a file, not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ValueError(f"{flag} {str(path)!r} is not writable")
        return path
    _writable_ancestor(path, flag)
    return path


def output_file(path: str | os.PathLike, flag: str = "-o", suffixes: tuple[str, ...] = ()) -> Path:
    """A file to (over)write: not a directory, its directory writable or creatable; with ``suffixes``, one of them."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{flag} {str(path)!r} must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise ValueError(f"{flag} {str(path)!r} is a directory, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{flag} {str(path)!r} is not writable")
    if not path.exists():
        _writable_ancestor(path, flag)
    return path


def read_text(path: str | os.PathLike, what: str) -> str:
    """The UTF-8 text of an input file, or one line saying why it cannot be read."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{what} {str(path)!r} does not exist")
    if not path.is_file():
        raise ValueError(f"{what} {str(path)!r} is not a file")
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{what} {str(path)!r} is not UTF-8 text (byte {err.start}); is it the right file?") from None
    except OSError as err:
        raise ValueError(f"{what} {str(path)!r} cannot be read: {err.strerror}") from None


def read_json(path: str | os.PathLike, what: str) -> Any:
    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{what} {str(path)!r} is not valid JSON ({err.msg} at line {err.lineno} column "
                         f"{err.colno})") from None


def read_yaml(path: str | os.PathLike, what: str) -> Any:
    import yaml

    from robonet.core.config import parse_yaml

    text = read_text(path, what)
    try:
        return parse_yaml(text, path)
    except yaml.YAMLError as err:
        raise ValueError(f"{what} {str(path)!r} is not valid YAML: {' '.join(str(err).split())[:200]}") from None


def read_design(path: str | os.PathLike):
    """A :class:`~robonet.envs.design.RobotDesign` from a design JSON file; every failure names the file."""
    from robonet.envs.design import RobotDesign

    data = read_json(path, "design file")
    if not isinstance(data, dict):
        raise ValueError(f"design file {str(path)!r} must hold a JSON object (RobotDesign.to_json), "
                         f"got {type(data).__name__}")
    try:
        return RobotDesign.from_dict(data)
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as err:
        text = f"missing entry {err}" if isinstance(err, KeyError) else " ".join(str(err).split())
        raise ValueError(f"design file {str(path)!r} is not a valid design: {text[:200]}") from None
