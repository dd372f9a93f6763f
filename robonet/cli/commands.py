"""The ``robonet`` console script.

::

    robonet run RECIPE [--profile P ...] [--set key=value ...] [--out DIR] [--seed N]
                       [--workers N] [--backend process|ray|serial] [--resume | --overwrite]
    robonet resume RUN_DIR
    robonet report RUN_DIR [--terrain T]                      (also writes RUN_DIR/report.html)
    robonet compare RUN_DIR [RUN_DIR ...] [--plot FILE.png] [--markdown] [--by-terrain [--reference METHOD]]
    robonet export RUN_DIR [--top K | --pareto] [--out DIR] [--terrain T]
    robonet render DESIGN.json -o FILE.png [--terrain T] [--backend auto|mujoco|matplotlib]
    robonet train-design DESIGN.json|--design ant-v5 [--terrain T] [--steps N] [--out DIR] [--overwrite]
    robonet play RUN_DIR|TRAIN_DIR|POLICY.pt -o FILE.mp4|FILE.gif [--frames N] [--fps F] [--rank K] [--terrain T]

``--terrain`` takes a name or a terrain key with parameters (``'washboard{"bump_height": 0.06}'``),
and ``--terrain-param KEY=VALUE`` adds one, checked like a recipe's ``terrain:``.

Every subcommand takes ``--import MODULE_OR_FILE`` (repeatable): a module or ``.py`` file that
registers user components (terrains, reward transforms, budget rules), imported before anything
else, like the recipe's ``imports:`` list and the installed ``robonet.plugins`` entry points
(:mod:`robonet.core.plugins`). A run directory's ``config.yaml`` records its imports, so ``resume``,
``report``, ``export`` and ``render`` of that run import them again by themselves; a train-design
directory's ``train_config.json`` and every ``policy.pt`` do the same for ``play`` and ``render``.

``run`` resolves the recipe (:mod:`robonet.core.config`), saves the resolved config in the run
directory and dispatches on its ``experiment``. Bad input (a missing or unreadable file, an
unknown component, a wrong type, a value out of range, a run directory that holds a run or is
in use) is one line on stderr and exit status 2, never a traceback (``--debug`` or
``ROBONET_DEBUG=1`` shows it), and is found before anything is created on disk. Ctrl-C (SIGINT) and SIGTERM stop a run
with one line saying how to resume it, exit status 130 and 143. docs/reliability.md has the rules.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
from pathlib import Path

from robonet.core import config as cfg
from robonet.core import diskwrite, plugins
from robonet.rundir import RunClaim, RunDirectory, checks
from robonet.rundir.progress import end_partial_line, tracking_stderr
from robonet.rundir.records import record_of, run_terrain

USER_ERRORS = (ValueError, TypeError, FileNotFoundError, NotADirectoryError, KeyError, json.JSONDecodeError)
EXIT_SIGINT, EXIT_SIGTERM = 128 + signal.SIGINT, 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt, so that the same cleanup runs."""


DEBUG_HELP = "print the traceback of an error instead of its one line (also: ROBONET_DEBUG=1)"


def _imports_flag() -> argparse.ArgumentParser:
    """``--import MODULE_OR_FILE`` and ``--debug``, the flags every subcommand shares."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--import", action="append", default=[], dest="imports", metavar="MODULE_OR_FILE",
                        help="import a module (dotted name) or a .py file that registers terrains, reward "
                             "transforms or budget rules, before anything else (repeatable)")
    # SUPPRESS: a subcommand's default must not overwrite `robonet --debug CMD`'s True.
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
    return common


def _parser() -> argparse.ArgumentParser:
    p = checks.ArgumentParser(prog="robonet", description="Sample-efficient robot co-design with GFlowNets.")
    p.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    sub = p.add_subparsers(dest="command", required=True)
    common = [_imports_flag()]   # every subcommand takes --import

    r = sub.add_parser("run", parents=common, help="run a recipe (YAML)")
    r.add_argument("recipe", help="path to the recipe, e.g. recipes/flat.yaml")
    r.add_argument("--out", help="run directory (default: runs/<recipe>[-<profiles>]/seed<N>)")
    r.add_argument("--seed", type=checks.seed_arg, help="overrides the recipe's seed")
    r.add_argument("--profile", action="append", default=[], metavar="P",
                   help="merge the recipe's profiles.P section (repeatable; applied in order)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one entry, e.g. --set generator.iterations=200 (repeatable; after profiles)")
    r.add_argument("--workers", type=checks.count_arg, help="evaluation workers (codesign recipes)")
    r.add_argument("--backend", choices=["process", "ray", "serial"], help="evaluation backend (codesign recipes)")
    mode = r.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue from the run directory's checkpoint")
    mode.add_argument("--overwrite", action="store_true",
                      help="move a run already in the directory aside (to RUN_DIR.old-<timestamp>) and start afresh")
    r.set_defaults(func=_run)

    s = sub.add_parser("resume", parents=common, help="continue a stopped or killed run from its directory")
    s.add_argument("run_dir")
    s.set_defaults(func=_resume)

    s = sub.add_parser("report", parents=common, help="print a finished run's best designs and redraw its plots")
    s.add_argument("run_dir")
    checks.add_terrain_arguments(s, "the terrain to draw the designs on, for a run directory that cannot tell")
    s.set_defaults(func=_report)

    s = sub.add_parser("compare", parents=common, help="compare finished runs side by side")
    s.add_argument("run_dirs", nargs="+")
    s.add_argument("--plot", help="also write their best-so-far curves to this PNG (with --by-terrain: per "
                   "terrain, each method's curve over seeds and its best designs' returns)")
    s.add_argument("--markdown", action="store_true", help="print the tables as Markdown")
    s.add_argument("--by-terrain", action="store_true",
                   help="one row per method, one column group per terrain (the paper's Table I layout)")
    s.add_argument("--reference", help="with --by-terrain: the method every other one is compared with")
    s.set_defaults(func=_compare)

    s = sub.add_parser("export", parents=common, help="write the top designs of a run as standalone MJCF XML and design JSON")
    s.add_argument("run_dir")
    which = s.add_mutually_exclusive_group()
    which.add_argument("--top", type=checks.count_arg, default=3, help="how many designs (default 3)")
    which.add_argument("--pareto", action="store_true",
                       help="the candidates on the Pareto front of return against design cost instead (pareto_<i>.*)")
    s.add_argument("--out", help="output directory (default: RUN_DIR/export)")
    checks.add_terrain_arguments(s, "the terrain to put in the XML, for a run directory that cannot tell")
    s.set_defaults(func=_export)

    s = sub.add_parser("render", parents=common, help="draw a design to a PNG (MuJoCo offscreen, or matplotlib without GL)")
    s.add_argument("design_file")
    s.add_argument("-o", "--output", required=True)
    checks.add_terrain_arguments(s, "terrain (default: the terrain of the run or training the design file "
                                    "belongs to, else flat)")
    s.add_argument("--backend", default="auto", choices=["auto", "mujoco", "matplotlib"])
    s.set_defaults(func=_render)

    from robonet.cli.train_design import add_cli

    add_cli(sub, parents=common)
    _add_play(sub, common)
    return p


def _add_play(sub, common) -> None:
    """``robonet play``: film a trained policy (robonet/play.py)."""
    from robonet.cli.play import add_cli as add_play

    add_play(sub, parents=common)


def _resolve(path: Path | str, what: str, profiles=(), overrides=(), imports=(), *, name_the_file: bool = False):
    """The typed config of a recipe file. ``name_the_file``: errors about its content name it too
    (for a run's saved config.yaml, which the user did not type on the command line)."""
    checks.read_text(path, what)  # missing, not a file, not text: one line before YAML sees it
    try:
        return cfg.resolve(path, profiles, overrides, imports, recorded=name_the_file)
    except (ValueError, TypeError) as err:
        text = " ".join(str(err).split())
        if not name_the_file or str(path) in text:
            raise
        raise ValueError(f"{what} {str(path)!r}: {text}") from None


def _check_config(config) -> None:
    """What the command line judges in every experiment's config before creating anything: seed and terrain."""
    if hasattr(config, "seed"):
        checks.seed(config.seed)
    terrain = getattr(config, "terrain", None)
    if terrain is not None and hasattr(terrain, "name"):
        checks.terrain(terrain.name, getattr(terrain, "params", None), what="terrain.name")


def _run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    if args.workers is not None:
        overrides.append(f"evaluation.workers={args.workers}")
    if args.backend is not None:
        overrides.append(f"evaluation.backend={args.backend}")
    config = _resolve(args.recipe, "recipe", args.profile, overrides, imports=args.imports)
    _check_config(config)
    name = "-".join([Path(args.recipe).stem, *args.profile])
    out = checks.output_dir(args.out if args.out else Path("runs") / name / f"seed{config.seed}")
    run_dir = RunDirectory(out)
    if args.resume:
        if not run_dir.checkpoint.is_file():
            raise FileNotFoundError(f"--resume needs a checkpoint, but {run_dir.checkpoint} does not exist")
        run_dir.check_checkpoint()
        run_dir.check_archive()
        if run_dir.is_finished() and _same_config(config, run_dir):  # nothing to continue; a changed
            return _finished(out)                                     # recipe (more iterations) goes on
    elif not args.overwrite:
        run_dir.refuse_if_holds_run()
    args.active_run = out
    with RunClaim(run_dir, new_run=not args.resume, overwrite=args.overwrite, undo_on=USER_ERRORS) as claim:
        if claim.moved_to is not None:
            print(f"moved the run that was in {out} to {claim.moved_to}")
        return _execute(config, out, args.resume)   # the experiment's run() writes config.yaml first


def _same_config(config, run_dir: RunDirectory) -> bool:
    import yaml

    if not run_dir.config.is_file():
        return False
    return checks.read_yaml(run_dir.config, "run config") == yaml.safe_load(yaml.safe_dump(cfg.recorded(config)))


def _execute(config, out: Path, resume: bool) -> int:
    from robonet.cli.report import finished_brief

    summary = cfg.experiment_module(config.experiment).run(config, out, resume=resume)
    print(finished_brief(summary, out))   # a few lines; summary.json holds the rest
    return 0


def _run_dir(path: str) -> Path:
    run_dir = Path(path)
    if not run_dir.exists():
        raise NotADirectoryError(f"run directory {path!r} does not exist")
    if not run_dir.is_dir():
        raise NotADirectoryError(f"run directory {path!r} is a file, not a directory")
    return run_dir


def _finished(run_dir: Path) -> int:
    print(f"run {run_dir} is finished (its summary.json exists); nothing to resume, nothing changed. "
          f"`robonet report {run_dir}` shows it")
    return 0


def _resume(args: argparse.Namespace) -> int:
    run_dir = RunDirectory(_run_dir(args.run_dir))
    if run_dir.is_finished():
        return _finished(run_dir.path)
    if not run_dir.config.exists():
        raise FileNotFoundError(f"{run_dir.config} does not exist: is {args.run_dir!r} a run directory?")
    config = _resolve(run_dir.config, "run config", imports=args.imports, name_the_file=True)
    _check_config(config)
    run_dir.check_checkpoint()
    run_dir.check_archive()
    args.active_run = run_dir.path
    with RunClaim(run_dir, new_run=False):
        if run_dir.is_finished():  # another process finished it while we checked
            return _finished(run_dir.path)
        return _execute(config, run_dir.path, resume=run_dir.checkpoint.is_file())


def _report(args: argparse.Namespace) -> int:
    from robonet.cli.html_report import write_html_report
    from robonet.cli.report import report_text
    from robonet.rundir.figures import plot_run

    run_dir = _run_dir(args.run_dir)
    text, terrain = report_text(run_dir), run_terrain(run_dir, checks.terrain_of_args(args))  # both judge the files first
    print(text)
    for path in plot_run(run_dir, terrain):
        print(f"wrote {path}")
    page = write_html_report(run_dir)   # after the PNGs: it inlines them
    print(f"wrote {page} ({page.stat().st_size / 1e6:.1f} MB, self-contained: opens from disk, no network)")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from robonet.cli.report import compare_runs

    plot = checks.output_file(args.plot, "--plot", suffixes=(".png",)) if args.plot else None
    if args.reference is not None and not args.by_terrain:
        raise SystemExit("--reference compares methods, so it needs --by-terrain")
    run_dirs = [_run_dir(d) for d in args.run_dirs]
    print(compare_runs(run_dirs, None if args.by_terrain else plot, markdown=args.markdown))
    if args.by_terrain:
        from robonet.cli.method_figure import plot_methods
        from robonet.cli.method_table import method_table

        print("\n" + method_table(run_dirs, args.reference, markdown=args.markdown))
        if plot is not None:
            plot_methods(run_dirs, plot)
    return 0


def _export(args: argparse.Namespace) -> int:
    from robonet.envs.mjcf import export_xml
    from robonet.rundir.records import read_best

    run_dir = _run_dir(args.run_dir)
    out = checks.output_dir(Path(args.out) if args.out else run_dir / "export")
    if args.pareto:   # every design is read before anything is written
        from robonet.rundir.pareto import candidate_points, pareto_front

        front = pareto_front(candidate_points(run_dir))
        chosen = [(f"pareto_{i}", p.design, f"cost {p.cost:g}, candidate return {p.ret:.1f}, {p.distance:.2f} m")
                  for i, p in enumerate(front, 1)]
    else:
        chosen = [(f"design_{i}", design, f"return {entry['final_return']:.1f}, {entry['final_distance']:.2f} m")
                  for i, (entry, design) in enumerate(read_best(run_dir)[: args.top], 1)]
    terrain = run_terrain(run_dir, checks.terrain_of_args(args))
    out.mkdir(parents=True, exist_ok=True)
    for name, design, what in chosen:
        (out / f"{name}.json").write_text(design.to_json(indent=2) + "\n")
        xml = export_xml(design, out / f"{name}.xml", terrain)
        print(f"{name.replace('design_', '#')}: {what} -> {xml}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from robonet.envs.render import render
    from robonet.envs.terrains import make_terrain

    design = checks.read_design(args.design_file)
    home = record_of(Path(args.design_file))
    given = checks.terrain_of_args(args)
    terrain = run_terrain(home, given) if home is not None or given else make_terrain("flat")
    output = checks.output_file(args.output, "-o/--output", suffixes=(".png",))
    output.parent.mkdir(parents=True, exist_ok=True)
    used = render(design, output, terrain, backend=args.backend)
    print(f"wrote {args.output} ({used}, terrain {terrain!r})")
    return 0


@contextlib.contextmanager
def _sigterm_stops_like_ctrl_c():
    """SIGTERM raises :class:`Terminated` in the main thread (only there can Python handle signals)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _stopped(args: argparse.Namespace, stop: KeyboardInterrupt) -> int:
    word, code = ("terminated", EXIT_SIGTERM) if isinstance(stop, Terminated) else ("interrupted", EXIT_SIGINT)
    run = getattr(args, "active_run", None)
    if run is None:
        line = f"robonet: {word}"
    elif args.command == "train-design":
        line = f"robonet: {word}; train-design keeps no partial training: run it again to train {run}"
    else:
        line = f"robonet: {word}; `robonet resume {run}` continues the run"
    end_partial_line()
    print(line, file=sys.stderr)
    return code


def _user_place(err: BaseException) -> str:
    """`` in FILE:LINE (FUNCTION)`` of the innermost frame of ``err``'s traceback that is the user's
    code (neither robonet's, nor the standard library's or an installed package's), else ``""``."""
    import robonet

    ours = (str(Path(robonet.__file__).parent), sys.prefix, sys.base_prefix, sys.exec_prefix)
    place = ""
    tb = err.__traceback__
    while tb is not None:
        code = tb.tb_frame.f_code
        if not code.co_filename.startswith(ours) and not code.co_filename.startswith("<frozen"):
            place = f" in {Path(code.co_filename).name}:{tb.tb_lineno} ({code.co_name})"
        tb = tb.tb_next
    return place


def _error_line(text: str) -> None:
    """The one error line, on a line of its own: a progress bar may have left a half line on stderr."""
    end_partial_line()
    print(f"robonet: error: {text}", file=sys.stderr)


@contextlib.contextmanager
def _debug_env(debug: bool):
    """``--debug`` as ``ROBONET_DEBUG=1`` while the command runs: plugins and evaluation workers read the variable."""
    before = os.environ.get("ROBONET_DEBUG")
    if debug:
        os.environ["ROBONET_DEBUG"] = "1"
    try:
        yield
    finally:
        if debug and before is None:
            os.environ.pop("ROBONET_DEBUG", None)


def _disk_full(args: argparse.Namespace, err: BaseException) -> int:
    """One line for a write that found the disk full (the temporary file is gone already); exit status 1."""
    run = getattr(args, "active_run", None)
    where = f"writing {err.path}" if isinstance(err, diskwrite.RecordWriteError) else type(err).__name__
    if run is None or args.command == "train-design":
        then = f"free some space, then run the command again{f' (it trains {run} afresh)' if run else ''}"
    else:
        then = (f"nothing evaluated is lost (archive.sqlite commits each evaluation as it arrives): free some "
                f"space, then `robonet resume {run}` finishes the run")
    print(f"robonet: error: the disk is full ({where}); {then}", file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help (0), or a usage error already printed as one line (2)
        return exc.code if isinstance(exc.code, int) else 2
    with _debug_env(args.debug), _sigterm_stops_like_ctrl_c(), tracking_stderr():
        try:
            plugins.load_entry_points()
            args.imports = plugins.load(args.imports, what="--import")
            return args.func(args)
        except (*USER_ERRORS, RuntimeError) as err:
            if os.environ.get("ROBONET_DEBUG"):  # the traceback, for a bug report
                raise
            if diskwrite.is_disk_full(err):     # torch's serializer says so with a RuntimeError
                return _disk_full(args, err)
            text = str(err) if not isinstance(err, KeyError) else f"missing entry {err}"
            if isinstance(err, RuntimeError):
                text = f"{type(err).__name__}{_user_place(err)}: {text} (--debug prints the traceback)"
            _error_line(' '.join(text.split()))
            return 2
        except SystemExit as exc:  # a subcommand's own usage error, given as text
            if isinstance(exc.code, str):
                _error_line(exc.code)
                return 2
            raise
        except KeyboardInterrupt as stop:  # Ctrl-C, or SIGTERM (Terminated): the cleanup has run on the way here
            return _stopped(args, stop)
        except BrokenPipeError:  # `robonet report RUN | head`: the reader left; nothing is wrong with the run
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit-time flush stays quiet
            return 141
        except Exception as err:   # a full disk is one line saying how to go on; an error of the user's own
            if not os.environ.get("ROBONET_DEBUG") and diskwrite.is_disk_full(err):   # code (a terrain's height,
                return _disk_full(args, err)                                          # say) one line too
            place = _user_place(err)
            if not place or os.environ.get("ROBONET_DEBUG"):   # robonet's own bug: its traceback
                raise
            _error_line(f"{type(err).__name__}{place}: {' '.join(str(err).split())} (--debug prints the traceback)")
            return 2
