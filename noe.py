"""noe — the command line: one entry point, one thin sub-command module per package.

    noe terrain generate --out T.tif        # see `noe --help` for every command

Each package's ``cli.py`` has a ``register(subparsers)`` that adds its sub-commands with a
``func`` default; heavy imports happen inside those functions so that ``noe --help`` is fast.
Bad input (a :class:`terrains.NoeError` or an ``OSError``) ends as one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

COMMAND_MODULES = ("terrains.cli", "models.cli.expert", "models.cli.mission", "models.cli.collect", "models.cli.train", "models.cli.evaluate", "server.cli", "console.cli")
"""The modules that register sub-commands, lowest layer first."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="noe", description="Terrain-aware low-altitude path planning.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Headless machines have no display: MuJoCo must pick EGL before anything imports it.
    os.environ.setdefault("MUJOCO_GL", "egl")
    from terrains.errors import NoeError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (NoeError, OSError) as exc:
        print(f"noe: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("noe: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
