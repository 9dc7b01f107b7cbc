"""Atomic file output: write to a temporary file beside the target, then rename.

A reader never sees a half-written file, and a failed write leaves nothing behind.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from ..model.errors import OutputError


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """Open a temporary file next to ``path``; on clean exit rename it into place.

    On an exception the temporary file is removed and ``path`` is untouched.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                   dir=target.parent)
    except OSError as exc:
        raise OutputError(str(target), f"cannot write: {exc.strerror or exc}") from exc
    try:
        encoding = None if "b" in mode else "utf-8"
        with os.fdopen(fd, mode, encoding=encoding, newline="" if encoding else None) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_open(path) as fh:
        fh.write(text)


def write_files_whole(texts: dict[Path, str]) -> None:
    """Write several text files as one output: each goes to a temporary file beside it
    first, and only once all are written are they renamed into place (on an error
    none is)."""
    staged: list[tuple[Path, str]] = []
    try:
        for path, text in texts.items():
            target = Path(path)
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                       dir=target.parent)
            staged.append((target, tmp))
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.chmod(tmp, 0o644)
    except BaseException as exc:
        for _, tmp in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(str(staged[-1][0]) if staged else "?",
                              f"cannot write: {exc.strerror or exc}") from exc
        raise
    for target, tmp in staged:
        os.replace(tmp, target)


def json_safe(obj: object) -> object:
    """``obj`` with every NaN or infinite float (numpy's too) replaced by ``None`` and
    numpy scalars and arrays made plain, so that strict JSON can carry it."""
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def json_text(obj: object, indent: int | None = 2) -> str:
    """Strict JSON (RFC 8259: ``null`` where a value is NaN or infinite)."""
    import json

    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def atomic_write_json(path: str | Path, obj: object, indent: int | None = 2) -> None:
    """Write ``obj`` as strict JSON (:func:`json_text`) to ``path`` atomically."""
    atomic_write_text(path, json_text(obj, indent) + "\n")


def claim_output(path: str | Path, force: bool, flag: str = "--out") -> Path:
    """Check, before any work is done, that ``path`` may be written: it must not be an
    existing file or non-empty folder unless ``force`` (which replaces it as a whole
    once the new output is complete). Raises :class:`OutputError` naming ``flag``."""
    target = Path(path)
    if target.is_dir():
        if any(target.iterdir()) and not force:
            raise OutputError(str(target), f"{flag} exists and is not empty; choose another "
                              f"{flag}, or pass --force to replace it as a whole")
    elif target.exists() or target.is_symlink():
        if not force:
            raise OutputError(str(target), f"{flag} exists; choose another {flag}, or pass "
                              "--force to replace it")
    parent = target.parent if str(target.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise OutputError(str(target), f"{flag}: {parent} is not a folder")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(str(target), f"{flag}: cannot write in {probe} (permission denied)")
    return target


#: Suffix of the temporary folders :func:`atomic_dir` writes into.
PARTIAL_SUFFIX = ".partial"


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on clean exit it becomes ``path``.

    A folder already at ``path`` is replaced only once the new one is complete;
    on an exception the temporary folder is removed and ``path`` is untouched.
    """
    import shutil

    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=PARTIAL_SUFFIX,
                                    dir=target.parent))
    except OSError as exc:
        raise OutputError(str(target), f"cannot write: {exc.strerror or exc}") from exc
    try:
        yield tmp
        os.chmod(tmp, 0o755)
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                        dir=target.parent))
            os.replace(target, old / target.name)
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_partials(folder: str | Path) -> list[Path]:
    """Remove the temporary folders an interrupted :func:`atomic_dir` left in ``folder``."""
    import shutil

    found = sorted(Path(folder).glob(f".*{PARTIAL_SUFFIX}")) if Path(folder).is_dir() else []
    for p in found:
        shutil.rmtree(p, ignore_errors=True)
    return found
