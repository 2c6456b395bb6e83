"""``gridswarm ls``: every kind of run folder listed, with a mode and a status that tell the truth,
and ``gridswarm report`` of a ``simulate`` folder.

::

    recordings/
      <scenario>-<stamp>-s0/  report.json            --ls--> simulate  ok
      <scenario>-<stamp>-s1/  report.json            --ls--> simulate  ok   (differs: seed)
      diverged/               report.json diverged   --ls--> simulate  diverged
      interrupted/            run.mcap (0.155/1.5 s) --ls--> lockstep  interrupted, t 0.155
      degraded/               run.mcap, 5% missed    --ls--> realtime  degraded
      realtime-ok/            run.mcap, 0.5% missed  --ls--> realtime  ok
      damaged/                run.mcap cut short     --ls--> lockstep? damaged (gridswarm recover)
      sweep/                  study.toml results.*   --ls--> sweep     ok, N rows

The simulate runs are real (``gridswarm simulate`` of a 0.1 s scenario); the swarm runs are
recordings written by the recorder's own writer
(:func:`gridswarm.recording.synthetic.synthetic_messages`) with the report ``gridswarm report``
computes from them; the ``diverged`` and ``deadlines`` keys, which other parts of a run write, are
added to a report here.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from gridswarm.cli import main
from gridswarm.recording.mcap.writer import McapRecording
from gridswarm.recording.report_cmd import report_from_mcap
from gridswarm.recording.synthetic import synthetic_messages, synthetic_metadata

ROOT = Path(__file__).resolve().parents[1]


def _swarm_run(folder: Path, run: str, *, ticks: int, duration_ticks: int,
               mode: str = "lockstep", report: dict | None = None) -> Path:  # fmt: skip
    """A swarm run's folder: a recording of ``ticks`` ticks of a run meant to last
    ``duration_ticks``, and the report of it (plus ``report``)."""
    import dataclasses

    folder.mkdir(parents=True)
    meta = dataclasses.replace(synthetic_metadata(run, n_dg=2, n_ticks=duration_ticks),
                               mode=mode)  # fmt: skip
    with McapRecording(folder / "run.mcap", meta) as rec:
        for k, (key, msg) in enumerate(synthetic_messages(run, n_dg=2, n_ticks=ticks)):
            rec.write_message(key, msg, log_time=k * 10**5, publish_time=k * 10**5)
    doc = {**report_from_mcap(folder / "run.mcap"), **(report or {})}
    (folder / "report.json").write_text(json.dumps(doc))
    return folder


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, fast_ring5) -> Path:
    root = tmp_path_factory.mktemp("recordings")
    scenario = fast_ring5(root.parent / "fast.toml")
    for seed in (0, 1):
        assert main(["simulate", str(scenario), "--seed", str(seed), "--out",
                     str(root / f"sim{seed}")]) == 0  # fmt: skip
    shutil.copytree(root / "sim0", root / "diverged")
    doc = json.loads((root / "diverged" / "report.json").read_text())
    doc["diverged"] = {"t": 0.05, "dg": "DG3", "quantity": "v_od", "value": 10400.0}
    doc["run"] = "fast-20260101-000009-s5"  # another run than sim0's
    (root / "diverged" / "report.json").write_text(json.dumps(doc))
    _swarm_run(root / "interrupted", "ring5_pin3-20260101-000000-s0", ticks=155,
               duration_ticks=1500)  # fmt: skip
    deadlines = {"missed": 50, "total": 1000, "missed_pct": 5.0, "late_p50_ms": 0.2,
                 "late_p99_ms": 3.0}  # fmt: skip
    _swarm_run(root / "degraded", "rt-20260101-000001-s0", ticks=1000, duration_ticks=1000,
               mode="realtime", report={"deadlines": deadlines})  # fmt: skip
    _swarm_run(root / "realtime-ok", "rt-20260101-000002-s0", ticks=1000, duration_ticks=1000,
               mode="realtime", report={"deadlines": {**deadlines, "missed": 5,
                                                      "missed_pct": 0.5}})  # fmt: skip
    damaged = _swarm_run(root / "damaged", "cut-20260101-000003-s0", ticks=400,
                         duration_ticks=400)  # fmt: skip
    data = (damaged / "run.mcap").read_bytes()
    (damaged / "run.mcap").write_bytes(data[: len(data) // 2])
    (root / "not-a-run").mkdir()
    (root / "not-a-run" / "notes.txt").write_text("mine")
    return root


def _ls(root: Path, capsys) -> dict[str, dict]:
    assert main(["ls", str(root), "--json"]) == 0
    return {Path(r["path"]).name: r for r in json.loads(capsys.readouterr().out)}


def test_every_kind_of_run_is_listed_with_its_mode_and_status(recordings, capsys):
    rows = _ls(recordings, capsys)
    assert sorted(rows) == ["damaged", "degraded", "diverged", "interrupted", "realtime-ok",
                            "sim0", "sim1"]  # fmt: skip
    got = {name: (r["mode"], r["status"]) for name, r in rows.items() if name != "damaged"}
    assert got == {
        "sim0": ("simulate", "ok"), "sim1": ("simulate", "ok"),
        "diverged": ("simulate", "diverged"), "interrupted": ("lockstep", "interrupted"),
        "degraded": ("realtime", "degraded"), "realtime-ok": ("realtime", "ok"),
    }  # fmt: skip
    assert rows["damaged"]["status"] == "damaged" and "recover" in rows["damaged"]["error"]
    assert rows["sim0"]["t_end"] == pytest.approx(0.1) and rows["sim0"]["pins"] == [3]
    assert rows["sim0"]["run"] != rows["sim1"]["run"]


def test_an_interrupted_run_shows_the_time_it_reached(recordings, capsys):
    r = _ls(recordings, capsys)["interrupted"]
    assert r["t_end"] == pytest.approx(0.155) and r["duration"] == pytest.approx(1.5)
    assert "0.155 s of 1.5 s" in r["note"]


def test_notes_say_what_each_status_is_about(recordings, capsys):
    rows = _ls(recordings, capsys)
    assert "DG3 v_od" in rows["diverged"]["note"] and "0.05 s" in rows["diverged"]["note"]
    assert rows["degraded"]["note"].startswith("5% of deadlines missed (50 of 1000)")
    assert rows["sim0"]["note"] is None and rows["realtime-ok"]["note"] is None


def test_at_80_columns_two_runs_of_a_scenario_differ(recordings, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    runs = _ls(recordings, capsys)
    assert main(["ls", str(recordings)]) == 0
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines()) <= 80, out
    table = out
    for name in ("sim0", "sim1", "diverged", "interrupted", "degraded"):
        m = re.fullmatch(r".+-(\d{8}-\d{6})-s(\d+)", runs[name]["run"])
        assert m is not None, runs[name]["run"]
        line = next(ln for ln in table.splitlines() if f"{m[1]} s{m[2]}" in ln)
        assert runs[name]["mode"] in line and runs[name]["status"] in line, line
    for word in ("interrupted", "diverged", "degraded", "damaged", "simulate", "realtime"):
        assert word in out


@pytest.mark.processes  # a Dask cluster of one worker
@pytest.mark.slow
def test_a_sweep_is_listed_with_its_rows(tmp_path, fast_ring5, capsys):
    base = fast_ring5(tmp_path / "fast.toml", duration=0.02)
    study = tmp_path / "study.toml"
    study.write_text(f'name = "tiny"\nbase = "{base}"\nmetrics = ["rate_v"]\n'
                     '[grid]\n"control.pins" = [[3], [2]]\n')  # fmt: skip
    root = tmp_path / "recordings"
    assert main(["sweep", str(study), "--jobs", "1", "--out", str(root / "tiny"), "--json"]) == 0
    capsys.readouterr()
    (r,) = _ls(root, capsys).values()
    assert (r["mode"], r["status"], r["rows"], r["failed"], r["scenario"]) == (
        "sweep", "ok", 2, 0, "tiny")
    assert main(["ls", str(root)]) == 0
    assert "2 rows" in capsys.readouterr().out


def test_report_of_a_simulate_folder_is_its_report(recordings, capsys):
    folder = recordings / "sim0"
    assert main(["report", str(folder), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads((folder / "report.json").read_text())
    assert main(["report", str(folder), str(recordings / "interrupted")]) == 0
    out = capsys.readouterr().out
    assert "t_settle v" in out and "0.155" in out


def test_info_of_a_simulate_folder_says_what_to_use(recordings, capsys):
    assert main(["info", str(recordings / "sim0")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "a simulate run" in err and "gridswarm report" in err, err
