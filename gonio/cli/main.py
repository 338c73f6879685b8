"""``gonio``: entry point, sub-command registry and error reporting.

Every sub-command module exposes ``register(subparsers)``; it adds its parser
and sets ``func`` to a function taking the parsed arguments and returning an
exit status. A :class:`gonio.base.errors.GonioError` is printed as one line on
standard error with exit status 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import sys

from gonio import __version__
from gonio.cli import capture as capture_cmd
from gonio.cli import demo as demo_cmd
from gonio.cli import measure as measure_cmd
from gonio.cli import rigcmd as rig_cmd
from gonio.cli import run as run_cmd
from gonio.cli import tradeoff as tradeoff_cmd
from gonio.cli import table as table_cmd
from gonio.base.errors import GonioError

EXIT_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gonio",
        description="BRDF acquisition and gonioreflectometer control: analytic models, "
        "measured BRDF tables and their formats.",
    )
    p.add_argument("--version", action="version", version=f"gonio {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    table_cmd.register(sub)
    capture_cmd.register(sub)
    rig_cmd.register(sub)
    run_cmd.register(sub)
    measure_cmd.register(sub)
    demo_cmd.register(sub)
    tradeoff_cmd.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except GonioError as e:
        print(f"gonio: error: {e}", file=sys.stderr)
        return getattr(e, "exit_status", EXIT_INPUT)
    except KeyboardInterrupt:
        print("gonio: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
