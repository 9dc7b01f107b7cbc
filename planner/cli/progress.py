"""What the CLI shows while it works, on stderr and only on a terminal: a spinner
naming the running stage, a bar for a batch. Nothing when piped or with -q / --json."""
from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator
from types import ModuleType

from ..pipeline.batch import BatchProgress


def _rich_progress(enabled: bool) -> ModuleType | None:
    """rich.progress when enabled, installed and stderr is a terminal, else None."""
    if not (enabled and sys.stderr.isatty()):
        return None
    try:
        import rich.progress
    except ImportError:
        return None
    return rich.progress


@contextlib.contextmanager
def stage_progress(enabled: bool) -> Iterator[Callable[[str], None] | None]:
    """A spinner naming the running stage (stderr), else ``None``."""
    rp = _rich_progress(enabled)
    if rp is None:
        yield None
        return
    with rp.Progress(rp.SpinnerColumn(), rp.TextColumn("{task.description}"),
                     rp.TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task("", total=None)
        yield lambda name: bar.update(task, description=name)


@contextlib.contextmanager
def busy(args: argparse.Namespace, what: str) -> Iterator[None]:
    """A spinner saying ``what`` runs, on a terminal without -q / --json."""
    with stage_progress(enabled=not (args.quiet or getattr(args, "json", False))) as on:
        if on is not None:
            on(what)
        yield


@contextlib.contextmanager
def batch_progress(enabled: bool) -> Iterator[Callable[[BatchProgress], None] | None]:
    """A rich progress bar on a terminal (stderr), else ``None``: fields done of N,
    the running and failed ones, the elapsed time and an estimate of what is left."""
    rp = _rich_progress(enabled)
    if rp is None:
        yield None
        return
    with rp.Progress(rp.TextColumn("fields"), rp.BarColumn(), rp.MofNCompleteColumn(),
                     rp.TextColumn("{task.description}"), rp.TimeElapsedColumn(),
                     rp.TextColumn("left about"), rp.TimeRemainingColumn(),
                     transient=True) as bar:
        task = bar.add_task("", total=None)

        def update(p: BatchProgress) -> None:
            bar.update(task, total=p.total, completed=p.done,
                       description=f"running {p.running}, failed {p.failed}")
        yield update


def compile_notice(args: argparse.Namespace) -> None:
    """One line on stderr, piped or not (unless -q), before the first plan of a new
    install compiles the numerical kernels; later processes load them from the cache."""
    from ..model.kernels import compiled_cache_present

    if not args.quiet and not compiled_cache_present():
        print("planner: compiling the numerical kernels once (about 30 s on 2 cores; "
              "cached for every later run)", file=sys.stderr, flush=True)
