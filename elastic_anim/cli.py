"""Command line: ``python -m elastic_anim simulate SCENE.json -o OUT.json`` and
``python -m elastic_anim refit SCENE.json --targets TARGETS.json -o OUT.json`` (refit_cli.py).

Exit code 0 on success, 2 with one line ``elastic_anim: error: <field>: <problem>`` on bad
input; never a traceback for an error the engine raises on purpose.
"""

from __future__ import annotations

import argparse
import sys
import time

from .dynamics import simulate
from .errors import ElasticAnimError
from .limits import add_budget_arguments, budget_of
from .refit_cli import register as register_refit
from .scene import load_scene, trajectory_to_json, write_json

#: Exit code on bad input (argparse's own code for a usage error).
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse with our one-line error format."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"elastic_anim: error: {message}\n")


def _cmd_simulate(args) -> int:
    """``simulate``: SCENE.json -> OUT.json (``scene.trajectory_to_json``)."""
    t0 = time.perf_counter()
    scene = load_scene(args.scene)
    traj = simulate(scene.body, **scene.simulate_kwargs())
    out = trajectory_to_json(scene, traj)
    write_json(out, args.output)
    if not args.quiet:
        print(f"elastic_anim: {len(out['frames'])} frames, {len(traj.contacts)} contacts "
              f"in {time.perf_counter() - t0:.2f} s -> {args.output}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m elastic_anim",
                description="Penalty-contact bounce simulation of elastic bodies (SI units).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("simulate", help="simulate SCENE.json and write the trajectory")
    s.add_argument("scene", help="SCENE.json (version 1)")
    s.add_argument("-o", "--output", required=True, help="OUT.json to write")
    s.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    s.set_defaults(func=_cmd_simulate)
    register_refit(sub)
    for command in sub.choices.values():
        add_budget_arguments(command)
    return p


def main(argv=None) -> int:
    """Run the command line ``argv`` (default: sys.argv[1:]); returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        with budget_of(args):
            return args.func(args)
    except ElasticAnimError as exc:
        print(f"elastic_anim: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"elastic_anim: error: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
