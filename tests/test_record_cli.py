"""The recording commands on files: report, ls, info, recover, replay --to-rrd; and bad input.

    run.mcap --gridswarm report --json--> == build_report(read_trajectory(run.mcap))
    A.mcap B.mcap --gridswarm report --plots--> table + overlaid PNGs
    junk / empty / missing / foreign MCAP --any command--> one line on stderr, exit 2
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from mcap.writer import Writer

from gridswarm.cli import main
from gridswarm.experiment.metrics import build_report
from gridswarm.recording.readback import read_trajectory
from gridswarm.recording.synthetic import write_synthetic


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("runs")
    a = write_synthetic(root / "a" / "run.mcap", "a", n_dg=3, n_ticks=400, chunk_size=16384)
    b = write_synthetic(root / "b" / "run.mcap", "b", n_dg=3, n_ticks=300)
    return a, b


def _foreign(path: Path) -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    return path


def _one_error_line(capsys, argv: list[str], needle: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


def test_report_json_equals_the_report_of_the_trajectory(runs, capsys) -> None:
    a, _ = runs
    assert main(["report", str(a), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    expected = build_report(read_trajectory(a), run="a", scenario="synthetic", pins=(1,),
                            wall_s=got["wall_s"], messages=got["messages"])  # fmt: skip
    expected.update(mode="lockstep", seed=0)
    expected["recording"] = {"rejected": {}, "reject_reasons": {}, "chunks": [],
                             "messages_lost": 0}  # nothing forged, nothing damaged
    assert got == json.loads(json.dumps(expected))
    assert got["t_end"] == pytest.approx(0.4)
    assert got["messages"]["sent_total"] == 2  # no Stats; the launcher's two events


def test_report_compares_runs_with_plots(runs, tmp_path: Path, capsys) -> None:
    a, b = runs
    assert main(["report", str(a.parent), str(b), "--plots", str(tmp_path / "p")]) == 0
    out = capsys.readouterr().out
    assert "t_settle v" in out and " a " in out and " b " in out
    assert sorted(p.name for p in (tmp_path / "p").glob("*.png")) == [
        "active_power.png", "frequency.png", "reactive_power.png", "voltage.png"]  # fmt: skip
    assert main(["report", str(a), str(b), "--json"]) == 0
    assert [r["run"] for r in json.loads(capsys.readouterr().out)] == ["a", "b"]


def test_ls_lists_runs_and_flags_unfinished(runs, tmp_path: Path, capsys) -> None:
    a, _ = runs
    root = a.parent.parent
    broken = root / "c"
    broken.mkdir(exist_ok=True)
    (broken / "run.mcap").write_bytes(a.read_bytes()[:5000])
    assert main(["ls", str(root), "--json"]) == 0
    rows = {r["run"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["a"]["finished"] and rows["a"]["pins"] == [1] and rows["a"]["size"] > 0
    assert rows["c"]["finished"] is False and "recover" in rows["c"]["error"]
    assert main(["ls", str(root)]) == 0
    assert "unfinished" in capsys.readouterr().out


def test_info_shows_channels_counts_metadata(runs, capsys) -> None:
    a, _ = runs
    assert main(["info", str(a), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    state = doc["channels"]["plant/dg1/state"]
    assert (state["messages"], state["schema"]) == (401, "gridswarm.State")
    assert state["lag_us"]["p50_us"] <= state["lag_us"]["p99_us"]
    assert doc["metadata"]["run"] == "a" and doc["finished"] is True
    assert main(["info", str(a)]) == 0
    out = capsys.readouterr().out
    assert "plant/dg1/state" in out and "gs/a/" not in out and "p50 / p99" in out


def test_recover_cut_file_then_report(runs, tmp_path: Path, capsys) -> None:
    a, _ = runs
    cut = tmp_path / "run.mcap"
    cut.write_bytes(a.read_bytes()[: a.stat().st_size // 2])
    _one_error_line(capsys, ["info", str(cut)], "unfinished")
    assert main(["recover", str(cut)]) == 1  # the cut-off half is lost, and it says so
    cap = capsys.readouterr()
    assert "recovered" in cap.out and "incomplete copy" in cap.err
    out = tmp_path / "run.recovered.mcap"
    assert main(["report", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["run"] == "a"
    _one_error_line(capsys, ["recover", str(cut)], "already exists")
    assert main(["recover", str(cut), "--force"]) == 1


def test_replay_to_rrd_never_overwrites(runs, tmp_path: Path, capsys) -> None:
    a, _ = runs
    out = tmp_path / "x.rrd"
    assert main(["replay", str(a), "--to-rrd", str(out)]) == 0
    assert out.stat().st_size > 0
    _one_error_line(capsys, ["replay", str(a), "--to-rrd", str(out)], "already exists")


@pytest.mark.parametrize(
    "command", [["report"], ["info"], ["recover"], ["replay", "--to-rrd", "o.rrd"]]
)
@pytest.mark.parametrize("kind", ["junk", "empty", "missing", "foreign", "device", "fifo"])
def test_bad_input_is_one_line_and_exit_2(kind: str, command: list[str], tmp_path: Path,
                                          capsys, monkeypatch) -> None:  # fmt: skip
    monkeypatch.chdir(tmp_path)
    path = Path("/dev/zero") if kind == "device" else tmp_path / "in.mcap"
    if kind == "fifo":
        os.mkfifo(path)  # opening it to read would wait for a writer forever
    elif kind == "junk":
        path.write_bytes(b"hello, not an mcap file at all\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "foreign":
        _foreign(path)
    needle = {"junk": "not an MCAP file", "empty": "empty file", "missing": "no such file",
              "foreign": "not a gridswarm recording", "device": "not a regular file",
              "fifo": "not a regular file"}[kind]  # fmt: skip
    argv = [command[0], str(path), *command[1:]]
    _one_error_line(capsys, argv, needle)
    assert not (tmp_path / "o.rrd").exists()
    assert not (tmp_path / "in.recovered.mcap").exists()


def test_wall_time_recorded_by_the_launcher_wins(tmp_path: Path) -> None:
    from bus import keys
    from bus import messages as bm
    from gridswarm.recording.mcap.writer import McapRecording
    from gridswarm.recording.report_cmd import report_from_mcap, run_wall_s
    from gridswarm.recording.synthetic import synthetic_messages, synthetic_metadata

    path = tmp_path / "run.mcap"
    with McapRecording(path, synthetic_metadata("w", n_dg=2)) as rec:
        for k, (key, msg) in enumerate(synthetic_messages("w", n_dg=2, n_ticks=50)):
            rec.write_message(key, msg, log_time=k * 10**6, publish_time=k * 10**6)
        end = bm.Event(run="w", tick=50, t=0.05, sender="launcher/main", kind="end", value=2.5)
        rec.write_message(keys.event("w", "launcher", "main"), end, log_time=10**9,
                          publish_time=10**9)
    assert run_wall_s(path) == 2.5
    assert report_from_mcap(path)["wall_s"] == 2.5
