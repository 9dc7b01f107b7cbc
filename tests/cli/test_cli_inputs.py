"""A battery of malformed inputs: each gets exit 2, one line on stderr naming the file,
the line or JSON path, the positioner or the flag as typed, no traceback, and nothing
written."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from conftest import three_doc

from planner.cli import main


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _scenario(tmp_path: Path, doc: object | None = None, text: str | None = None) -> Path:
    path = tmp_path / "in" / "s.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(text if text is not None else json.dumps(doc))
    return path


def _expect(tmp_path: Path, capsys, argv: list[str], *needles: str, code: int = 2) -> str:
    before = _files(tmp_path)
    assert main(argv) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert _files(tmp_path) == before, "something was written"
    return err


def _mutated(change) -> dict:
    doc = three_doc()
    change(doc)
    return doc


def _set(path: str, value: object):
    def change(doc: dict) -> None:
        obj = doc
        keys = path.split(".")
        for k in keys[:-1]:
            obj = obj[int(k)] if isinstance(obj, list) else obj[k]
        last = keys[-1]
        if isinstance(obj, list):
            obj[int(last)] = value
        elif value is _DROP:
            del obj[last]
        else:
            obj[last] = value
    return change


_DROP = object()

#: (case, change to the scenario document, what the message must name)
SCENARIO_CASES = [
    ("wrong format", _set("format", "other/2"), ["format", "fiberpos-scenario/1"]),
    ("missing l_alpha", _set("robot.l_alpha", _DROP), ["robot.l_alpha"]),
    ("negative l_beta", _set("robot.l_beta", -3.0), ["robot.l_beta"]),
    ("string vmax", _set("robot.alpha_vmax", "fast"), ["robot.alpha_vmax"]),
    ("positioners not a list", _set("positioners", {"id": 1}), ["positioners"]),
    ("duplicate id", _set("positioners.1.id", 10), ["positioners[1].id", "10"]),
    ("alpha0 a string", _set("positioners.0.alpha0", "zero"), ["positioners[0].alpha0"]),
    ("beta0 out of range", _set("positioners.2.beta0", 270.0),
     ["positioners[2].beta0", "positioner 12"]),
    ("target on unknown positioner", _set("targets.0.positioner", 99), ["targets[0]", "99"]),
    ("target x not a number", _set("targets.1.x", None), ["targets[1].x"]),
    ("negative fiducial radius", _set("fiducials.0.radius", -1.0), ["fiducials[0].radius"]),
    ("lambda1 a string", _set("parameters.lambda1", "one"), ["parameters.lambda1"]),
    ("top level a list", lambda doc: doc.clear(), ["s.json"]),
]


@pytest.mark.parametrize("case, change, needles", SCENARIO_CASES,
                         ids=[c[0] for c in SCENARIO_CASES])
def test_malformed_scenario(tmp_path, capsys, case, change, needles):
    doc = _mutated(change) if case != "top level a list" else [1, 2]
    path = _scenario(tmp_path, doc)
    _expect(tmp_path, capsys, ["plan", str(path), "--out", str(tmp_path / "out")],
            "s.json", *needles)


@pytest.mark.parametrize("text, needle", [
    ("", "malformed JSON"), ("{not json", "malformed JSON"),
    ('{"format": NaN}', "malformed JSON"), ("\x00\x01", "malformed JSON"),
], ids=["empty", "not json", "NaN", "binary"])
def test_unreadable_scenario_text(tmp_path, capsys, text, needle):
    path = _scenario(tmp_path, text=text)
    _expect(tmp_path, capsys, ["check", str(path)], "s.json", needle)


def test_missing_and_folder_scenario(tmp_path, capsys):
    _expect(tmp_path, capsys, ["check", str(tmp_path / "nope.json")], "nope.json",
            "cannot read file")
    (tmp_path / "d.json").mkdir()
    _expect(tmp_path, capsys, ["check", str(tmp_path / "d.json")], "d.json", "cannot read")


HEADER = "positioner_id,t_s,alpha_deg,beta_deg\n"
#: (case, table text, message needles)
TABLE_CASES = [
    ("wrong header", "id,t,a,b\n0,0,0,180\n", ["t.csv:1", "expected header"]),
    ("garbage line", HEADER + "10,0,0,180\n10,1,x,180\n", ["t.csv:3", "alpha_deg", "'x'"]),
    ("header only", HEADER, ["t.csv", "no knots"]),
    ("three columns", HEADER + "10,0,0,180\n10,1,0\n", ["t.csv:3", "expected 4 columns"]),
    ("nan value", HEADER + "10,0,0,180\n10,1,nan,180\n", ["t.csv:3", "non-finite"]),
    ("unsorted ids", HEADER + "11,0,0,180\n10,0,0,180\n", ["t.csv:3", "not sorted"]),
    ("times back", HEADER + "10,0,0,180\n10,0,0,170\n", ["t.csv:3", "do not increase"]),
    ("fractional id", HEADER + "10.5,0,0,180\n", ["t.csv:2", "integer"]),
    ("binary", "\xff\xfe\x00garbage", ["t.csv"]),
]


@pytest.mark.parametrize("case, text, needles", TABLE_CASES, ids=[c[0] for c in TABLE_CASES])
def test_malformed_table(tmp_path, capsys, case, text, needles):
    scenario = _scenario(tmp_path, three_doc())
    table = tmp_path / "in" / "t.csv"
    if case == "binary":
        table.write_bytes(b"\xff\xfe\x00garbage\n")
    else:
        table.write_text(text)
    _expect(tmp_path, capsys, ["verify", str(scenario), str(table)], *needles)


def test_missing_table(tmp_path, capsys):
    scenario = _scenario(tmp_path, three_doc())
    _expect(tmp_path, capsys, ["verify", str(scenario), str(tmp_path / "none.csv")],
            "none.csv", "cannot read file")


#: (case, argv after the scenario, message needles)
FLAG_CASES = [
    ("negative seed", ["--seed", "-1"], ["--seed", "'-1'"]),
    ("zero dt", ["--dt", "0"], ["--dt", "'0'"]),
    ("word dt", ["--dt", "soon"], ["--dt", "'soon'"]),
    ("infinite dt", ["--dt", "inf"], ["--dt", "'inf'"]),
    ("one knot", ["--max-knots", "1"], ["--max-knots", "'1'"]),
    ("no qps", ["--catch-up-qps", "0"], ["--catch-up-qps", "'0'"]),
    ("zero tolerance", ["--tolerance", "0"], ["--tolerance"]),
    ("unknown format", ["--format", "xml"], ["--format", "'xml'"]),
    ("unknown flag", ["--fast"], ["--fast"]),
]


@pytest.mark.parametrize("case, extra, needles", FLAG_CASES, ids=[c[0] for c in FLAG_CASES])
def test_bad_plan_flag(tmp_path, capsys, case, extra, needles):
    scenario = _scenario(tmp_path, three_doc())
    _expect(tmp_path, capsys, ["plan", str(scenario), "--out", str(tmp_path / "o"), *extra],
            *needles)


@pytest.mark.parametrize("extra, needles", [
    (["--n", "0"], ["--n"]), (["--fill", "0"], ["--fill"]), (["--fill", "1.5"], ["--fill"]),
    (["--preset", "hubble"], ["--preset", "'hubble'"]), (["--seed", "x"], ["--seed"]),
], ids=["no positioners", "no fill", "overfull", "unknown preset", "word seed"])
def test_bad_generate_flag(tmp_path, capsys, extra, needles):
    argv = ["scenario", "generate", "--preset", "moons", "--n", "5",
            "-o", str(tmp_path / "g.json"), *extra]
    _expect(tmp_path, capsys, argv, *needles)


def test_bad_batch_and_plot_flags(tmp_path, capsys):
    scenario = _scenario(tmp_path, three_doc())
    _expect(tmp_path, capsys, ["batch", str(scenario), "--out", str(tmp_path / "b"),
                               "--workers", "0"], "--workers", "'0'")
    _expect(tmp_path, capsys, ["plot", str(scenario), "-o", str(tmp_path / "x.jpg")],
            "x.jpg", "unknown image format", ".png")
    _expect(tmp_path, capsys, ["check", str(scenario), "--lambda3", "-1"], "--lambda3")


def test_used_output_folder_is_refused_before_planning(tmp_path, capsys):
    scenario = _scenario(tmp_path, three_doc())
    used = tmp_path / "used"
    used.mkdir()
    (used / "trajectory.json").write_text("{}")
    err = _expect(tmp_path, capsys, ["plan", str(scenario), "--out", str(used)],
                  "used", "--force")
    assert "not empty" in err


def test_output_under_a_file_is_refused(tmp_path, capsys):
    scenario = _scenario(tmp_path, three_doc())
    (tmp_path / "afile").write_text("x")
    _expect(tmp_path, capsys, ["plan", str(scenario), "--out", str(tmp_path / "afile" / "o")],
            "afile", "not a folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere: no permission to deny")
def test_output_without_permission_is_refused(tmp_path, capsys):
    scenario = _scenario(tmp_path, three_doc())
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    _expect(tmp_path, capsys, ["plan", str(scenario), "--out", str(locked / "o")],
            "permission denied")


def test_export_without_manifest_or_scenario(tmp_path, capsys):
    folder = tmp_path / "plan"
    folder.mkdir()
    (folder / "commands.csv").write_text(HEADER + "10,0,0,180\n")
    _expect(tmp_path, capsys, ["export", str(folder), "--format", "csv",
                               "-o", str(tmp_path / "x.csv")], "manifest", "--scenario")
    (folder / "manifest.json").write_text("[1]")
    _expect(tmp_path, capsys, ["export", str(folder), "--format", "csv",
                               "-o", str(tmp_path / "x.csv")], "manifest.json", "format")
