"""The ``planner`` command: a thin argparse layer over the Python API.

A user mistake (a bad file, flag or path) is one line on stderr naming the file, the
line or JSON path, the positioner and the flag as typed, exit 2, nothing written.
Ctrl-C is exit 130 and SIGTERM 143, one line, no partial output. Each subcommand's
``--help`` lists the exit codes it can return.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from ..model.errors import InterruptedByUser, PlannerError, SettingsError
from .flags import flag_for
from .interrupts import SignalGuard

if TYPE_CHECKING:
    from ..pipeline.settings import PlanSettings

__all__ = ["main", "build_parser", "plan_settings"]

#: Exit code of a user mistake (see ``parser.EXIT_CODES`` for the others).
EXIT_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    """The ``planner`` command's argument parser (imports the commands it runs)."""
    from .commands import RUNNERS
    from .parser import build_parser as parser_for

    return parser_for(RUNNERS)


def plan_settings(args: argparse.Namespace) -> PlanSettings:
    """The :class:`PlanSettings` that parsed ``plan`` or ``batch`` flags ask for."""
    from .commands import plan_settings as settings_from

    return settings_from(args)


def _error_line(exc: PlannerError) -> str:
    if isinstance(exc, SettingsError):
        return f"planner: error: {flag_for(exc.name)} {exc.value!r}: {exc.reason}"
    return f"planner: error: {exc}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    with SignalGuard() as guard:   # first: an early Ctrl-C is an interrupt like any other
        try:
            try:
                args = build_parser().parse_args(argv)
            except SystemExit as exc:   # --help, --version, or a bad flag (already said)
                return exc.code if isinstance(exc.code, int) else EXIT_INPUT
            level = logging.WARNING - 10 * args.verbose if not args.quiet else logging.ERROR
            logging.basicConfig(level=max(level, logging.DEBUG),
                                format="%(levelname)s: %(message)s")
            code: int = args.run(args)
            return code
        except PlannerError as exc:
            print(_error_line(exc), file=sys.stderr)
            return EXIT_INPUT
        except InterruptedByUser as exc:
            print(f"planner: interrupted ({_signal_name(exc.signum)}); nothing written",
                  file=sys.stderr)
            return 128 + exc.signum
        except KeyboardInterrupt:
            print("planner: interrupted (SIGINT); nothing written", file=sys.stderr)
            return 130
        except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        except Exception:
            # After a signal, whatever it interrupted may report it in its own way: a
            # compiled kernel as a SystemError, an import in a class body (its
            # ``__set_name__``) as a RuntimeError. It is still an interrupt.
            if guard.received is None:
                raise
            print(f"planner: interrupted ({guard.name()}); nothing written", file=sys.stderr)
            return guard.exit_code()


def _signal_name(signum: int) -> str:
    import signal

    return signal.Signals(signum).name
