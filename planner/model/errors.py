"""The planner's exceptions: one root, subclasses carrying structured fields.

A user mistake (bad file, bad flag) raises a subclass of :class:`PlannerError`;
the CLI turns it into a one-line message and a non-zero exit code.
"""
from __future__ import annotations


class PlannerError(Exception):
    """Root of every error the planner raises on purpose."""


class ScenarioError(PlannerError):
    """A scenario file that cannot be used as given.

    Fields: ``file`` (path or ``None``), ``path`` (JSON field path such as
    ``positioners[3].alpha0``), ``positioner_id`` (or ``None``), ``reason``.
    """

    def __init__(self, reason: str, *, file: str | None = None, path: str = "",
                 positioner_id: int | None = None) -> None:
        self.reason = reason
        self.file = file
        self.path = path
        self.positioner_id = positioner_id
        super().__init__(self._message())

    def _message(self) -> str:
        where = self.file or "<scenario>"
        field = f" {self.path}" if self.path else ""
        who = f" (positioner {self.positioner_id})" if self.positioner_id is not None else ""
        return f"{where}:{field}{who}: {self.reason}" if field or who else f"{where}: {self.reason}"


class SettingsError(PlannerError):
    """A setting or command-line value out of its allowed range.

    Fields: ``name`` (the setting, or the flag as the user typed it), ``value``,
    ``reason``.
    """

    def __init__(self, name: str, value: object, reason: str) -> None:
        self.name = name
        self.value = value
        self.reason = reason
        super().__init__(f"{name} {value!r}: {reason}")


class InterruptedByUser(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which (exit code 128 + signum)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signum)


class OutputError(PlannerError):
    """An output file or folder that cannot be written. Fields: ``path``, ``reason``."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class DependencyError(PlannerError):
    """An optional dependency a command needs is not installed.
    Fields: ``package``, ``extra`` (the extra that installs it)."""

    def __init__(self, package: str, extra: str) -> None:
        self.package = package
        self.extra = extra
        super().__init__(f"this needs {package}: pip install 'fiberpos-planner[{extra}]'")
