"""Command line: ``python -m core <command> ...``; ``python -m core --help`` lists the commands.

Each command lives in ``core/cli/<command>.py`` and exposes ``register(subparsers)``, which adds its
parser and sets ``func`` to a ``run(args) -> int`` function. CLI modules import heavy libraries
(torch, cv2) inside ``run`` so that ``--help`` stays instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Order is the order shown by --help.
COMMANDS = (
    "data",
    "train",
    "railmask",
    "score",
    "evaluate",
    "detect",
    "probe",
    "robustness",
    "adapt",
    "calibrate",
    "reproject",
    "reconstruct",
    "bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m core",
        description="RailSight: obstacle detection on railway tracks.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"core.cli.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"core.cli.{name}":
                raise
            continue  # command not built yet
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from core.io.images import ImageError

    try:
        return int(args.func(args) or 0)
    except (ImageError, FileNotFoundError, KeyError, ValueError) as err:
        # Bad input is the user's to fix: say what is wrong, without a traceback.
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
