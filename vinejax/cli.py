"""The ``vinejax`` command.

Each sub-command lives next to the code it drives, in a module that exposes
``register(subparsers)``; this file only collects them and turns :class:`VinejaxError` into a
one-line message and a non-zero exit status.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from vinejax.errors import VinejaxError

#: Modules that add sub-commands, in the order they appear in ``vinejax --help``.
COMMAND_MODULES = (
    "vinejax.demo",
    "vinejax.synth.cli",
    "vinejax.vision.cli",
    "vinejax.evaluate.cli",
    "vinejax.geometry.cli",
    "vinejax.kinematics.cli",
    "vinejax.calibration.cli",
    "vinejax.drivers.cli",
    "vinejax.control.cli",
    "vinejax.scale.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vinejax",
        description="Geometry-based grasping of vine tomatoes: detect, plan, solve IK, calibrate, pick.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:  # a command module not written yet (development only)
            if e.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except VinejaxError as e:
        print(f"vinejax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vinejax: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # `vinejax ... | head`: the reader left; silence the rest of stdout and stop quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as e:  # permission denied, disk full, ...: the environment, not a bug
        print(f"vinejax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
