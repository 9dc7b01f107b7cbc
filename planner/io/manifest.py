"""The plan folder's ``manifest.json``: what a command table was planned from and
verified against, so that a later ``export`` can refuse a table that changed.

``fiberpos-manifest/1`` holds the scenario file (path, name, sha256), the table
(file name, sha256), the planner version, the settings and the verification result.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..model.errors import OutputError

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "fiberpos-manifest/1"


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes; an unreadable file raises :class:`OutputError`."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise OutputError(str(path), f"cannot read: {exc.strerror or exc}") from exc
    return digest.hexdigest()


@dataclass(frozen=True)
class Manifest:
    """scenario_path: absolute path of the scenario file planned (or ``None`` where the
    plan came from a scenario object); scenario_sha256 / table_sha256: hex digests;
    table_file: the table's file name inside the plan folder; verified: the
    verification's verdict when the table was written."""

    scenario_name: str
    scenario_path: str | None
    scenario_sha256: str | None
    table_file: str
    table_sha256: str
    planner_version: str
    verified: bool
    settings: dict[str, object]
    verification: dict[str, object]

    def to_json(self) -> dict[str, object]:
        return {"format": MANIFEST_FORMAT, "planner_version": self.planner_version,
                "scenario": {"name": self.scenario_name, "path": self.scenario_path,
                             "file": (None if self.scenario_path is None
                                      else Path(self.scenario_path).name),
                             "sha256": self.scenario_sha256},
                "table": {"file": self.table_file, "sha256": self.table_sha256},
                "verified": self.verified, "verification": self.verification,
                "settings": self.settings}


def read_manifest(folder: str | Path) -> Manifest | None:
    """The manifest of a plan folder, ``None`` where it has none; a malformed one raises
    :class:`OutputError` naming the file and the JSON path."""
    path = Path(folder) / MANIFEST_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputError(str(path), f"cannot read the manifest: {exc}") from exc

    def need(obj: object, key: str, where: str, kind: type | tuple[type, ...]) -> object:
        if not isinstance(obj, dict) or key not in obj or not isinstance(obj[key], kind):
            raise OutputError(str(path), f"{where}{key}: missing or not "
                              f"{getattr(kind, '__name__', 'valid')}")
        return obj[key]

    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT:
        raise OutputError(str(path), f"format: expected {MANIFEST_FORMAT!r}")
    sc: dict[str, Any] = need(doc, "scenario", "", dict)  # type: ignore[assignment]
    tb: dict[str, Any] = need(doc, "table", "", dict)  # type: ignore[assignment]
    settings, verification = doc.get("settings"), doc.get("verification")
    return Manifest(
        scenario_name=str(need(sc, "name", "scenario.", str)),
        scenario_path=sc.get("path") if isinstance(sc.get("path"), str) else None,
        scenario_sha256=sc.get("sha256") if isinstance(sc.get("sha256"), str) else None,
        table_file=str(need(tb, "file", "table.", str)),
        table_sha256=str(need(tb, "sha256", "table.", str)),
        planner_version=str(doc.get("planner_version", "?")),
        verified=bool(doc.get("verified", False)),
        settings=settings if isinstance(settings, dict) else {},
        verification=verification if isinstance(verification, dict) else {})
