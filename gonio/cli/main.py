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
from gonio.base.errors import GonioError
from gonio.cli import capture as capture_cmd
from gonio.cli import demo as demo_cmd
from gonio.cli import fit as fit_cmd
from gonio.cli import measure as measure_cmd
from gonio.cli import render as render_cmd
from gonio.cli import rigcmd as rig_cmd
from gonio.cli import run as run_cmd
from gonio.cli import table as table_cmd
from gonio.cli import tradeoff as tradeoff_cmd

EXIT_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse's parser, whose usage errors are one line, as every other bad input is (issue 30): argparse
    prints the whole usage block before its error, which buries the line that says what is wrong. The block
    stays a --help away."""

    def error(self, message: str):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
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
    fit_cmd.register(sub)
    render_cmd.register(sub)
    demo_cmd.register(sub)
    tradeoff_cmd.register(sub)
    return p


#: the status of a command whose reader went away (``gonio table info T | head``):
#: what a process killed by SIGPIPE reports to its shell, 128 + 13
EXIT_PIPE = 141


def _reader_gone() -> int:
    """The reader of standard output closed its end early: stop quietly.
    Standard output is pointed at /dev/null so that the interpreter's final
    flush does not raise again at exit (the Python documentation's recipe
    for SIGPIPE, signal module)."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no real file descriptor behind stdout (an embedding): nothing to silence
        pass
    return EXIT_PIPE


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)  # --help writes too
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at the interpreter's exit
        return status
    except BrokenPipeError:
        return _reader_gone()
    except SystemExit:  # argparse after --help or a usage error: its output may meet a closed pipe too
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            return _reader_gone()
        raise
    except GonioError as e:
        print(f"gonio: error: {e}", file=sys.stderr)
        return getattr(e, "exit_status", EXIT_INPUT)
    except KeyboardInterrupt:
        print("gonio: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
