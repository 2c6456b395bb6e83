"""A real swarm run (router, recorder, plant, 5 agents) and what its recording gives back.

    gridswarm run short.toml --> recordings/<run>/run.mcap, run.rrd, report.json
        run.mcap --gridswarm report --json--> == report.json
        run.mcap --count--> == messages.sent_total
        run.rrd  --RrdReader--> every DG's voltage/frequency == the MCAP's State messages
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from bus import messages as bm
from gridswarm.recording.mcap.reader import iter_messages, read_summary

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory, run_swarm) -> Path:
    """The paper's Case 1 (gains and period as shipped), cut to 0.1 s, run through the swarm."""
    folder = tmp_path_factory.mktemp("swarm")
    text = (ROOT / "scenarios" / "ring5_pin3.toml").read_text()
    scenario = folder / "short.toml"
    scenario.write_text(text.replace("duration = 1.5", "duration = 0.1"))
    assert "duration = 0.1" in scenario.read_text()
    done = run_swarm(scenario, folder / "run", timeout=300)
    assert done.returncode == 0, f"gridswarm run failed: {done.stderr[-2000:]}"
    return done.out


def test_report_from_the_mcap_equals_report_json(swarm_run: Path) -> None:
    own = json.loads((swarm_run / "report.json").read_text())
    done = subprocess.run([sys.executable, "-m", "gridswarm.cli", "report", str(swarm_run),
                           "--json"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    mine = json.loads(done.stdout)
    events = [r.msg for r in iter_messages(swarm_run / "run.mcap", kinds=("event",))]
    # the launcher records its wall time, so even wall_s and rtf come back from the file
    assert any(isinstance(e, bm.Event) and e.kind == "end" for e in events)
    assert mine == own


def test_every_message_sent_is_in_the_mcap(swarm_run: Path) -> None:
    own = json.loads((swarm_run / "report.json").read_text())
    summary = read_summary(swarm_run / "run.mcap")
    assert summary.finished
    assert summary.message_count == own["messages"]["sent_total"]
    assert json.loads(summary.recorder["gaps"]) == {}


def test_rrd_series_equal_the_mcap(swarm_run: Path) -> None:
    states: dict[int, list[bm.State]] = {}
    for rec in iter_messages(swarm_run / "run.mcap", kinds=("state",)):
        states.setdefault(rec.msg.dg, []).append(rec.msg)
    series: dict[str, list[float]] = {}
    reader = RrdReader(swarm_run / "run.rrd")
    assert reader.blueprints()
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        if chunk.is_static or "Scalars:scalars" not in batch.schema.names:
            continue
        pairs = zip(batch.column("sim_time").cast("int64").to_pylist(),
                    (row[0] for row in batch.column("Scalars:scalars").to_pylist()), strict=True)
        series.setdefault(chunk.entity_path, []).extend(pairs)  # fmt: skip
    assert sorted(states) == [1, 2, 3, 4, 5]
    for dg, msgs in states.items():
        for entity, attr in ((f"/voltage/dg{dg}", "v_od"), (f"/frequency/dg{dg}", "omega")):
            got = [v for _, v in sorted(series[entity], key=lambda p: p[0])]
            np.testing.assert_array_equal(got, [getattr(m, attr) for m in msgs])
    import rerun_cli

    exe = str(Path(rerun_cli.__file__).parent / "rerun")  # the binary, not its Python wrapper
    done = subprocess.run([exe, "rrd", "verify", str(swarm_run / "run.rrd")],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
