"""``exo-rt`` command line: one entry point, subcommands implemented next to their subsystem.

Each subcommand lives in the package it drives and exposes ``configure(parser)`` and
``run(args) -> int``; this file only routes, so the subsystems stay independent.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> (module, one-line help). Modules are imported only when their command runs, so a
# failing optional dependency of one subsystem never breaks the others' commands.
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("exo_rt.sim.cli_sim", "run one offline scenario and write metrics.json and figures"),
    "paper": ("exo_rt.sim.cli_paper", "run every paper scenario and write summary.md"),
    "robots": ("exo_rt.model.cli_robots", "list the shipped robot descriptions (or check one)"),
    "busload": ("exo_rt.can.cli_busload", "compute each bus's load from the DBC and rates"),
    "check": ("exo_rt.loop.cli_check", "validate a daemon config without touching a bus"),
    "run": ("exo_rt.loop.cli_run", "run the control daemon"),
    "ctl": ("exo_rt.loop.cli_ctl", "operator commands over the CAN panel frames"),
    "replay": ("exo_rt.loop.cli_replay", "replay a recorded CAN log through the controller"),
    "bench": ("exo_rt.bench.cli", "emulator + daemon + telemetry on the bench bus"),
    "config": ("exo_rt.cli_config", "list the shipped configs, or copy one (with its DBCs) to edit"),
    "sweep": ("exo_rt.sweep.cli", "tune controller settings over users and loads on Ray"),
}


def _chosen(argv: list[str]) -> str | None:
    """The subcommand on the command line (the first word that is not an option), if known."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def build_parser(only: str | None = None) -> tuple[argparse.ArgumentParser, dict[str, object]]:
    """Every command is listed with its help; only ``only`` (if given) is imported and configured,
    so `exo-rt check` does not pay for the simulator's or the bench's imports."""
    parser = argparse.ArgumentParser(prog="exo-rt", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules: dict[str, object] = {}
    for name, (mod_name, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == only:
            if importlib.util.find_spec(mod_name) is None:
                parser.error(f"{name}: this installation has no {mod_name}")
            module = importlib.import_module(mod_name)
            module.configure(p)
            modules[name] = module
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser, modules = build_parser(_chosen(argv))
    args = parser.parse_args(argv)
    return int(modules[args.command].run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
