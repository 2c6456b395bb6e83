"""``gridswarm select``: output formats and one-line errors for bad input.

gridswarm select GRAPH (--m M | --rate LAMBDA) [--g] [--c] [--method] [--json]
    |                      |
    +-- ring5 / bidram4    +-- stdout: rich tables or one JSON object
    +-- edge-list file     +-- bad input: one stderr line, exit 2
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gridswarm.cli import main as gridswarm

GRIDSWARM = Path(sys.executable).with_name("gridswarm")


def _run(argv, capsys):
    code = gridswarm(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_json_keys_and_values(capsys):
    code, out, err = _run(
        ["select", "ring5", "--rate", "20", "--method", "paper", "--json"], capsys
    )
    assert code == 0 and err == ""
    doc = json.loads(out)
    for key in ("graph", "method", "pins", "phi", "rate", "phi_sym", "bounds", "ties"):
        assert key in doc
    assert set(doc["bounds"]) >= {"lower", "upper", "lower_holds", "upper_holds"}
    assert doc["graph"] == "ring5" and doc["method"] == "paper"
    assert doc["pins"] in ([2, 4], [1, 3])
    assert sorted(doc["ties"]) == [[1, 3], [2, 4]]
    assert doc["rate"] == pytest.approx(38.0, abs=0.01)
    assert doc["mu_star"] == pytest.approx(0.05)
    assert doc["bounds"]["upper"] == 0.0 and doc["bounds"]["upper_holds"] is False


def test_json_scores_with_infinite_paths(capsys):
    code, out, _ = _run(["select", "ring5", "--m", "1", "--method", "paper", "--json"], capsys)
    doc = json.loads(out)
    scores = {s["dg"]: s["score"] for s in doc["scores"]}
    assert code == 0 and doc["pins"] == [2]
    assert scores == {1: -5.0, 2: -4.0, 3: -4.0, 4: -5.0, 5: None}  # -inf as null


def test_human_tables(capsys):
    code, out, _ = _run(["select", "bidram4", "--m", "1", "--method", "exact"], capsys)
    assert code == 0
    assert "{DG1}" in out and "{DG2}" in out  # chosen and tied: the same phi
    assert "0.0950124" in out
    assert "as printed" in out and "corrected" in out
    assert "chosen" in out


def test_edge_list_file(tmp_path, capsys):
    f = tmp_path / "chain.txt"
    f.write_text("# a two-way chain\n1 2\n2 1\n2 3\n3 2   # back\n")
    code, out, _ = _run(["select", str(f), "--m", "1", "--json", "--method", "exact"], capsys)
    assert code == 0 and json.loads(out)["pins"] == [2]
    assert json.loads(out)["bounds"]["undirected"] is True


def _write(tmp_path, text):
    f = tmp_path / "g.txt"
    f.write_text(text)
    return str(f)


BAD = {
    "missing file": (lambda t: ["select", str(t / "nope.txt"), "--m", "1"], "no such file"),
    "malformed line": (lambda t: ["select", _write(t, "1 2\n2 x\n"), "--m", "1"], "g.txt:2"),
    "three fields": (lambda t: ["select", _write(t, "1 2 3\n"), "--m", "1"], "malformed"),
    "DG zero": (lambda t: ["select", _write(t, "0 1\n"), "--m", "1"], "DG 0 out of range"),
    "self loop": (lambda t: ["select", _write(t, "2 2\n"), "--m", "1"], "itself"),
    "empty file": (lambda t: ["select", _write(t, "# nothing\n"), "--m", "1"], "no links"),
    "m > N": (lambda t: ["select", "ring5", "--m", "6"], "m = 6"),
    "m < 1": (lambda t: ["select", "ring5", "--m", "0"], "m = 0"),
    "negative gain": (lambda t: ["select", "ring5", "--m", "1", "--g", "-0.2"], "gain g"),
    "zero c": (lambda t: ["select", "ring5", "--m", "1", "--c", "0"], "gain c"),
    "rate too high": (lambda t: ["select", "ring5", "--rate", "90"], "out of reach"),
    "negative rate": (lambda t: ["select", "ring5", "--rate", "-3"], "rate must be"),
    "no spanning tree": (
        lambda t: ["select", _write(t, "1 2\n2 1\n3 4\n"), "--m", "1"],
        "DGs 3, 4 cannot be reached from DGs 1, 2",
    ),
    "exact too big": (
        lambda t: [
            "select",
            _write(t, "".join(f"{k} {k + 1}\n" for k in range(1, 40))),
            "--m",
            "9",
            "--method",
            "exact",
        ],
        "exceeds the limit",
    ),
    "unknown method": (lambda t: ["select", "ring5", "--m", "1", "--method", "x"], "invalid"),
    "both m and rate": (lambda t: ["select", "ring5", "--m", "1", "--rate", "5"], "not allowed"),
    "neither": (lambda t: ["select", "ring5"], "required"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_one_line_exit_2(case, tmp_path, capsys):
    make, needle = BAD[case]
    try:
        code = gridswarm(make(tmp_path))
    except SystemExit as exc:  # argparse errors exit from inside parse_args
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    assert needle in err


@pytest.mark.processes
def test_console_script_json():
    proc = subprocess.run(
        [str(GRIDSWARM), "select", "ring5", "--rate", "10", "--method", "paper", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["pins"] in ([2], [3]) and sorted(doc["ties"]) == [[2], [3]]


@pytest.mark.processes
def test_console_script_bad_input(tmp_path):
    f = tmp_path / "bad.txt"
    f.write_text("1 2\n2 one\n")
    proc = subprocess.run(
        [str(GRIDSWARM), "select", str(f), "--m", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.txt:2" in lines[0] and "Traceback" not in proc.stderr
