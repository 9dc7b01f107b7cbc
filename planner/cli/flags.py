"""Argument types for the command line: each checks its value where it is parsed, so
a bad flag is reported with the flag as the user typed it and nothing runs."""
from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _number(kind: type, test: Callable[[float], bool], want: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if isinstance(value, float) and not math.isfinite(value) or not test(value):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return value
    parse.__name__ = want          # argparse names the type in some messages
    return parse


positive_float = _number(float, lambda v: v > 0, "a number > 0")
nonneg_float = _number(float, lambda v: v >= 0, "a number >= 0")
finite_float = _number(float, lambda v: True, "a finite number")
fraction = _number(float, lambda v: 0 < v <= 1, "a number in (0, 1]")
positive_int = _number(int, lambda v: v >= 1, "a whole number >= 1")
nonneg_int = _number(int, lambda v: v >= 0, "a whole number >= 0")
knot_count = _number(int, lambda v: v >= 2, "a whole number >= 2")

#: Settings fields -> the flag that sets them, for a SettingsError raised past the
#: parser (a combination of flags no single type can judge).
SETTING_FLAGS = {
    "dt_s": "--dt", "seed": "--seed", "max_knots": "--max-knots",
    "tolerance_deg": "--tolerance", "qp_budget": "--catch-up-qps", "workers": "--workers",
    "retries": "--retries", "t_max_s": "--t-max", "converge_tol_mm": "--tol",
    "tolerance_mm": "--tol", "lambda3_max_fraction": "--lambda3-max", "n": "--n",
    "fill": "--fill", "preset": "--preset", "start": "--start", "lambda1": "--lambda1",
    "vary": "--vary", "fiducials": "--fiducials", "disabled": "--disabled",
    "lambda2": "--lambda2", "lambda3": "--lambda3", "D": "--activation-radius",
    "d": "--safety-radius", "dpi": "--dpi", "fps": "--fps", "max_frames": "--frames",
    "warn_mm": "--warn", "scheduler": "--scheduler", "scenarios": "SCENARIO",
}


def flag_for(setting: str) -> str:
    """The flag that sets ``setting`` (the setting's own name where none does)."""
    return SETTING_FLAGS.get(setting, setting)
