"""The ``scp-dzone`` command line.

Subcommands: ``scenarios`` (list built-ins), ``show`` (a scenario's resolved TOML and risk
summary), ``run`` (closed-loop simulation to a run folder, or ``--from`` a run folder to
rerun it), ``demo`` (the mixed built-in scenario, summary and figure), ``formulations``
(registered names), ``import-config`` (convert the authors' MATLAB ``config.json``, or the
follow-up's ``exp*.yaml`` by file type).

A user error — bad scenario file, unknown name, bad setting, an output folder that would
lose or clobber a result — prints one line ``scp-dzone: error: …`` and exits with code 2,
before any simulation starts (the folder rules are in :mod:`scp_dzone.reporting.runs`).

Plugins: ``--plugin MODULE`` (on ``run``, ``show``, ``formulations``, ``study run/table``,
``figures``; repeatable) and the environment variable ``SCP_DZONE_PLUGINS`` (separated by
:data:`os.pathsep`) name modules — dotted names or ``.py`` files — that register
formulations when imported; :func:`main` imports them
(:func:`scp_dzone.problem.registry.load_plugins`) before the subcommand does anything.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from scp_dzone.errors import MissingExtraError, ScpDzoneError, SettingsError
from scp_dzone.problem.registry import ENV_VAR, load_plugins, plugins_from_env
from scp_dzone.reporting.runs import (
    DEFAULT_RUNS_DIR,
    check_output_dir,
    default_run_dir,
    read_run_record,
)

DEFAULT_OUT = Path("out")
DEMO_SCENARIO = "paper-mixed"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own usage errors: exit 2, one line
        # "argument --steps: --steps = -3: ..." -> "--steps = -3: ..."
        message = re.sub(r"^argument (\S+): (?=\1 )", "", message)
        self.exit(2, f"scp-dzone: error: {message}\n")


def _parse_set(items: list[str]) -> dict[str, Any]:
    """``--set key=value`` pairs; values are Python literals where they parse, else strings."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise SettingsError("--set", item, "must look like key=value")
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw
        out[key.strip()] = value
    return out


def int_option(name: str, minimum: int = 0):
    """An argparse ``type`` for an integer option ``name`` ≥ ``minimum``: a bad value is the
    one-line error ``NAME = VALUE: must be an integer >= MINIMUM`` (exit 2). The layers'
    own commands (``study``, ``figures``) use it too."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be an integer") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{name} = {v}: must be an integer >= {minimum}")
        return v

    return parse


def add_plugin_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--plugin MODULE`` (repeatable, into ``args.plugins``) to a subcommand's parser;
    :func:`main` imports the modules before the subcommand runs. The layers' own commands
    (``study``, ``figures``) use it too."""
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        dest="plugins",
        metavar="MODULE",
        help="import MODULE first (a dotted module name or a .py file), which registers "
        f"formulations; repeatable; also {ENV_VAR} (separated by {os.pathsep!r})",
    )


def _risk_lines(scenario) -> list[str]:
    from scp_dzone.maths import risk

    def eps_text(eps: np.ndarray) -> str:  # one number when every robot shares it
        return f"{eps[0]:g}" if np.all(eps == eps[0]) else np.array2string(eps, precision=3)

    x = scenario.robots.start
    lines = []
    for i, z in enumerate(scenario.sensing_zones):
        p = risk.sensing_probability(x, z.mean, z.cov, z.radius)
        lines.append(
            f"  sensing_{i}: r = {z.radius:g}, eps = {eps_text(z.eps)}; P(inside) at start "
            f"per robot = {np.array2string(np.atleast_1d(p), precision=3)}"
        )
    for k, z in enumerate(scenario.comm_zones):
        p = risk.jamming_probability(x, z.mean, z.cov, z.delta, scenario.robots.comm_range)
        lines.append(
            f"  comm_{k}: delta = {z.delta:g}, eps = {eps_text(z.eps)}; P(jammed) at start "
            f"per robot = {np.array2string(np.atleast_1d(p), precision=3)}"
        )
    return lines


def cmd_scenarios(args: argparse.Namespace) -> int:
    from scp_dzone.scenario import builtin_scenarios, load_scenario

    for name in builtin_scenarios():
        s = load_scenario(name)
        M, N, L, K = s.shape
        print(f"{name:18s} M={M} N={N} sensing={L} comm={K} steps={s.steps}")
    return 0


def cmd_formulations(args: argparse.Namespace) -> int:
    from scp_dzone.problem.registry import formulation_class, formulation_names, plugin_of

    for name in formulation_names():
        cls = formulation_class(name)
        doc = (cls.__doc__ or "").strip().splitlines()
        plugin = plugin_of(cls)
        origin = f" [plugin {plugin}]" if plugin else ""
        print(f"{name:16s} {doc[0] if doc else ''}{origin}".rstrip())
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from scp_dzone.scenario import load_scenario

    s = load_scenario(args.scenario)
    print(s.to_toml(), end="")
    print("# risk at the start positions (exact):")
    for line in _risk_lines(s):
        print("#" + line)
    return 0


def _output_file(path: str, force: bool) -> Path:
    """Check where ``-o`` will write before any work: an existing folder, no clobbering."""
    out = Path(path)
    if out.is_dir():
        raise SettingsError("--output", path, "is a directory; give a file name")
    if not out.parent.is_dir():
        raise SettingsError("--output", path, f"folder {str(out.parent)!r} does not exist")
    if out.exists() and not force:
        raise SettingsError("--output", path, "exists; pass --force to overwrite it")
    return out


def cmd_import_config(args: argparse.Namespace) -> int:
    from scp_dzone.scenario.authors import import_authors_config
    from scp_dzone.scenario.followup import import_followup_config

    out = _output_file(args.output, args.force) if args.output else None
    # By file type: the follow-up's YAML configs, else the first paper's config.json.
    yaml_file = Path(args.config).suffix.lower() in (".yaml", ".yml")
    result = (import_followup_config if yaml_file else import_authors_config)(args.config)
    for note in result.notes:  # stderr, so that the TOML on stdout stays clean
        print(f"note: {note}", file=sys.stderr)
    text = result.to_toml(Path(args.config).name)
    if out is None:
        print(text, end="")
        return 0
    out.write_text(text, encoding="utf-8")
    print(f"wrote {out}")
    return 0


def _holds_same_run(folder: Path, setup) -> bool:
    """Whether ``folder`` is a complete run folder of the very run ``setup`` describes:
    same scenario name, formulation, settings in force, noise, seed and steps."""
    try:
        record = read_run_record(folder)
        text = (folder / "scenario.toml").read_text(encoding="utf-8")
        name = tomllib.loads(text).get("name")
    except (ScpDzoneError, OSError, ValueError):  # not a (readable) run folder
        return False

    def key(r):
        return (r.formulation, r.settings_hash, r.seed, r.steps)

    return name == setup.scenario.name and key(record) == key(setup.record)


def _run_and_save(setup, out: Path, *, force: bool, figure: bool) -> Any:
    """Check ``out`` (before simulating), run, save, print the summary; returns the result."""
    check_output_dir(out, force=force)
    result = setup.run(progress=setup.steps >= 20)
    result.save(out, overwrite=force, figure=figure)
    print(result.summary_text())
    if figure:
        print(f"figures: {out / 'trajectories.png'}, trace.png, risk.png")
    print(f"results: {out}/")
    return result


def _check_rerun_formulation(source: Path) -> None:
    """A rerun whose formulation is not registered here names it and the plugins its run
    loaded (``run.toml`` records them); a recorded plugin not loaded now is a note."""
    from scp_dzone.problem.registry import formulation_names, loaded_plugins

    record = read_run_record(source, name="--from")
    missing = [p for p in record.plugins if p not in loaded_plugins()]
    if record.formulation not in formulation_names():
        if missing:
            need = " ".join(f"--plugin {p}" for p in missing)
            rule = f"is not registered; the run loaded plugins: pass {need}"
        else:
            rule = "is not registered; pass --plugin MODULE for the module that registers it"
        raise SettingsError(f"{source / 'run.toml'}: formulation", record.formulation, rule)
    for p in missing:
        print(f"note: the run was made with plugin {p}, not loaded now")


def cmd_run(args: argparse.Namespace) -> int:
    from scp_dzone.loop.simulate import prepare, prepare_rerun
    from scp_dzone.reporting.result import SimulationResult, frames_differ

    if args.from_dir is None:
        if args.scenario is None:
            args.parser.error("give a scenario (file or built-in name), or --from RUN_DIR")
        settings = _parse_set(args.set)
        setup = prepare(
            args.scenario,
            args.formulation,
            steps=args.steps,
            seed=args.seed,
            source_seed=args.source_seed,
            **settings,
        )
        out = Path(args.out) if args.out else default_run_dir(setup.scenario.name, setup.record)
        _run_and_save(setup, out, force=args.force, figure=not args.no_figure)
        return 0

    given = [
        name
        for name, v in (
            ("scenario", args.scenario),
            ("--formulation", args.formulation),
            ("--steps", args.steps),
            ("--seed", args.seed),
            ("--set", args.set),
            ("--source-seed", args.source_seed is not None),
        )
        if v
    ]
    if given:
        args.parser.error(f"--from reruns a saved run exactly; drop {', '.join(given)}")
    source = Path(args.from_dir)
    _check_rerun_formulation(source)
    setup = prepare_rerun(source, name="--from")
    out = Path(args.out) if args.out else source.with_name(source.name + "-rerun")
    if out.resolve() == source.resolve():
        raise SettingsError("--out", str(out), "is the folder being rerun; choose another")
    for change in setup.record.version_differences():
        print(f"note: {change} since the run was made; results may differ")
    result = _run_and_save(setup, out, force=args.force, figure=not args.no_figure)
    differ = frames_differ(SimulationResult.load(source), result)
    if differ:
        print(f"rerun differs from {source}/ in: {', '.join(differ)}")
    else:
        print(f"rerun identical to {source}/ (every frame; solve_ms is wall-clock time)")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from scp_dzone.loop.simulate import prepare

    out = Path(args.out) if args.out else DEFAULT_OUT / "demo"
    setup = prepare(DEMO_SCENARIO, "paper-baseline")
    # Rerunning the demo replaces its own earlier output, never another run's folder.
    force = args.force or _holds_same_run(out, setup)
    _run_and_save(setup, out, force=force, figure=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="scp-dzone", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=cmd_scenarios)
    s = sub.add_parser("formulations", help="list the registered formulations")
    add_plugin_option(s)
    s.set_defaults(func=cmd_formulations)
    s = sub.add_parser("show", help="print a scenario, resolved, with its start-state risk")
    s.add_argument("scenario", help="path to a .toml file or a built-in name")
    add_plugin_option(s)
    s.set_defaults(func=cmd_show)

    s = sub.add_parser("run", help="simulate a scenario in closed loop")
    s.add_argument(
        "scenario", nargs="?", default=None, help="path to a .toml file or a built-in name"
    )
    s.add_argument(
        "--from",
        dest="from_dir",
        default=None,
        metavar="RUN_DIR",
        help="rerun a saved run folder exactly (default output RUN_DIR-rerun)",
    )
    s.add_argument(
        "--formulation",
        default=None,
        help="registered name (default: the scenario's [planner] formulation, else paper-baseline)",
    )
    s.add_argument("--steps", type=int_option("--steps", 1), default=None)
    s.add_argument("--seed", type=int_option("--seed"), default=None)
    s.add_argument(
        "--source-seed",
        type=int_option("--source-seed"),
        default=None,
        help="seed of the true danger sources (with [simulation] danger other than none)",
    )
    s.add_argument(
        "--out",
        default=None,
        help=f"output folder (default {DEFAULT_RUNS_DIR}/SCENARIO-FORMULATION-HASH-sSEED)",
    )
    s.add_argument("--force", action="store_true", help="replace the run files of a used folder")
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=(
            "engine or formulation setting, or localization_noise, actuation_noise, danger; "
            "repeatable (e.g. --set max_iterations=10, --set danger=realised)"
        ),
    )
    s.add_argument("--no-figure", action="store_true", help="skip the trajectory figure")
    add_plugin_option(s)
    s.set_defaults(func=cmd_run, parser=s)

    s = sub.add_parser("demo", help="run the mixed built-in scenario; summary and figure")
    s.add_argument("--out", default=None, help=f"output folder (default {DEFAULT_OUT}/demo)")
    s.add_argument("--force", action="store_true", help="replace the run files of a used folder")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser(
        "import-config", help="convert the authors' config.json or follow-up exp*.yaml to TOML"
    )
    s.add_argument("config", help="path to config.json, or to a follow-up .yaml config")
    s.add_argument("-o", "--output", default=None, help="write here instead of stdout")
    s.add_argument("--force", action="store_true", help="overwrite an existing --output file")
    s.set_defaults(func=cmd_import_config)

    # Subcommands of the layers to the right (e.g. `study`), found by entry point so that
    # the core never imports them: each entry is a function add_parser(subparsers).
    from importlib.metadata import entry_points

    for ep in entry_points(group="scp_dzone.commands"):
        ep.load()(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``scp-dzone`` console script; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        # Plugins first: they register formulations that the checks below must know.
        load_plugins(plugins_from_env(), field=ENV_VAR)
        load_plugins(getattr(args, "plugins", None) or [], field="--plugin")
        return args.func(args)
    except (ScpDzoneError, MissingExtraError) as exc:
        print(f"scp-dzone: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
