"""The ``asd-mav`` command: thin argument parsing that hands over to the library.

``asd-mav [companion options]`` (no subcommand) runs the companion, e.g. ``asd-mav --udp 14550``.
``asd-mav SUBCOMMAND ...`` runs one of the tools below. Each lives in ``asd_mav/commands/<name>.py`` with
``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from asd_mav import __version__
from asd_mav.errors import AsdMavError

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "design": ("asd_mav.commands.design", "design the ASD controller and print/plot it"),
    "sim": ("asd_mav.commands.sim", "fly the companion against the bundled SITL (lockstep) and summarise"),
    "analyze": ("asd_mav.commands.analyze", "analyse an MCAP session log"),
    "reproduce": ("asd_mav.commands.reproduce", "regenerate the papers' results"),
    "evaluate": ("asd_mav.commands.evaluate", "compare controllers over scenarios through the SITL"),
    "sweep": ("asd_mav.commands.sweep", "Monte Carlo robustness sweep over a spec's uncertainty, on Dask"),
}
COMPANION = ("asd_mav.commands.fly", "run the companion controller against an autopilot")


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    if args_in and args_in[0] in ("-V", "--version"):
        print(f"asd-mav {__version__}")
        return 0
    if args_in and args_in[0] in SUBCOMMANDS:
        name = args_in.pop(0)
        module_name, help_text = SUBCOMMANDS[name]
        prog = f"asd-mav {name}"
    elif args_in and args_in[0] in ("-h", "--help") and len(args_in) == 1:
        _print_overview()
        return 0
    else:
        module_name, help_text = COMPANION
        prog = "asd-mav"
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=prog, description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(args_in)
    try:
        return int(module.run(args))
    except AsdMavError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _print_overview() -> None:
    print("usage: asd-mav [--udp PORT | --connect URL] [companion options]   (asd-mav --udp 14550 --help)")
    print("       asd-mav SUBCOMMAND [options]\n\nsubcommands:")
    for name, (_, help_text) in SUBCOMMANDS.items():
        print(f"  {name:<10} {help_text}")


if __name__ == "__main__":
    raise SystemExit(main())
