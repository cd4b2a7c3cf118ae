"""The ``scp-dzone`` command line.

Subcommands: ``scenarios`` (list built-ins), ``show`` (a scenario's resolved TOML and risk
summary), ``run`` (closed-loop simulation to an output folder), ``demo`` (the mixed built-in
scenario, summary and figure), ``formulations`` (registered names), ``import-config``
(convert the authors' MATLAB ``config.json``). A user error — bad scenario file, unknown
name, bad setting — prints one line ``scp-dzone: error: …`` and exits with code 2.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MissingExtraError, ScpDzoneError, SettingsError

DEFAULT_OUT = Path("out")
DEMO_SCENARIO = "paper-mixed"
COMMANDS_GROUP = "scp_dzone.commands"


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


def _nonnegative_int(name: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be an integer") from None
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name} = {v}: must be >= 0")
        return v

    return parse


def _risk_lines(scenario) -> list[str]:
    from . import risk

    x = scenario.robots.start
    lines = []
    for i, z in enumerate(scenario.sensing_zones):
        p = risk.sensing_probability(x, z.mean, z.cov, z.radius)
        lines.append(
            f"  sensing_{i}: r = {z.radius:g}, eps = {z.eps:g}; P(inside) at start "
            f"per robot = {np.array2string(np.atleast_1d(p), precision=3)}"
        )
    for k, z in enumerate(scenario.comm_zones):
        p = risk.jamming_probability(x, z.mean, z.cov, z.delta, scenario.robots.comm_range)
        lines.append(
            f"  comm_{k}: delta = {z.delta:g}, eps = {z.eps:g}; P(jammed) at start "
            f"per robot = {np.array2string(np.atleast_1d(p), precision=3)}"
        )
    return lines


def cmd_scenarios(args: argparse.Namespace) -> int:
    from .scenario import builtin_scenarios, load_scenario

    for name in builtin_scenarios():
        s = load_scenario(name)
        M, N, L, K = s.shape
        print(f"{name:18s} M={M} N={N} sensing={L} comm={K} steps={s.steps}")
    return 0


def cmd_formulations(args: argparse.Namespace) -> int:
    from .registry import formulation_class, formulation_names

    for name in formulation_names():
        doc = (formulation_class(name).__doc__ or "").strip().splitlines()
        print(f"{name:16s} {doc[0] if doc else ''}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from .scenario import load_scenario

    s = load_scenario(args.scenario)
    print(s.to_toml(), end="")
    print("# risk at the start positions (exact):")
    for line in _risk_lines(s):
        print("#" + line)
    return 0


def cmd_import_config(args: argparse.Namespace) -> int:
    from .scenario import parse_scenario
    from .scenario_io import dumps_toml, import_authors_config

    d = import_authors_config(args.config)
    scen = parse_scenario(d, source=str(args.config))  # validate before writing
    text = dumps_toml(scen.to_dict())
    if args.output:
        Path(args.output).write_text(text, encoding="utf-8")
        print(f"wrote {args.output}")
    else:
        print(text, end="")
    return 0


def _simulate_and_save(
    scenario_src: str,
    formulation: str,
    steps: int | None,
    seed: int | None,
    out: Path,
    settings: dict[str, Any],
    figure: bool,
) -> int:
    from .scenario import load_scenario
    from .simulate import simulate

    scenario = load_scenario(scenario_src)
    n = scenario.steps if steps is None else steps
    run = simulate(scenario, formulation, steps=n, seed=seed, progress=n >= 20, **settings)
    run.save(out)
    print(run.summary_text())
    if figure:
        import matplotlib.pyplot as plt

        from . import plotting

        path = out / "trajectories.png"
        run.plot(path=path)
        plotting.save_figure(plotting.plot_trace(run), out / "trace.png")
        plotting.save_figure(plotting.plot_risk(run), out / "risk.png")
        plt.close("all")
        print(f"figures: {path}, trace.png, risk.png")
    print(f"results: {out}/")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else DEFAULT_OUT / Path(args.scenario).stem
    return _simulate_and_save(
        args.scenario,
        args.formulation,
        args.steps,
        args.seed,
        out,
        _parse_set(args.set),
        figure=not args.no_figure,
    )


def cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else DEFAULT_OUT / "demo"
    return _simulate_and_save(DEMO_SCENARIO, "paper-baseline", None, None, out, {}, figure=True)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="scp-dzone", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=cmd_scenarios)
    s = sub.add_parser("formulations", help="list the registered formulations")
    s.set_defaults(func=cmd_formulations)
    s = sub.add_parser("show", help="print a scenario, resolved, with its start-state risk")
    s.add_argument("scenario", help="path to a .toml file or a built-in name")
    s.set_defaults(func=cmd_show)

    s = sub.add_parser("run", help="simulate a scenario in closed loop")
    s.add_argument("scenario", help="path to a .toml file or a built-in name")
    s.add_argument("--formulation", default="paper-baseline")
    s.add_argument("--steps", type=_nonnegative_int("--steps"), default=None)
    s.add_argument("--seed", type=_nonnegative_int("--seed"), default=None)
    s.add_argument("--out", default=None, help=f"output folder (default {DEFAULT_OUT}/NAME)")
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="engine or formulation setting, repeatable (e.g. --set max_iterations=10)",
    )
    s.add_argument("--no-figure", action="store_true", help="skip the trajectory figure")
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("demo", help="run the mixed built-in scenario; summary and figure")
    s.add_argument("--out", default=None, help=f"output folder (default {DEFAULT_OUT}/demo)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("import-config", help="convert the authors' MATLAB config.json to TOML")
    s.add_argument("config", help="path to config.json")
    s.add_argument("-o", "--output", default=None, help="write here instead of stdout")
    s.set_defaults(func=cmd_import_config)

    # Subcommands of the layers to the right (e.g. `study`), found by entry point so that
    # the core never imports them: each entry is a function add_parser(subparsers).
    for ep in entry_points(group=COMMANDS_GROUP):
        ep.load()(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``scp-dzone`` console script; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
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
