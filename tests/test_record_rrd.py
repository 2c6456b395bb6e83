"""Rerun .rrd files derived from MCAP recordings (and from arrays), read back with RrdReader.

    run.mcap --replay --to-rrd--> run.rrd --RrdReader--> voltage/dgI, frequency/dgI == MCAP
                                          --rerun rrd verify--> exit 0
    run.rrd cut short --repair_rrd--> valid .rrd with the whole chunks
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from bus import messages as bm
from gridswarm.recording.mcap.reader import iter_messages
from gridswarm.recording.replay import to_rrd
from gridswarm.recording.rrd.check import repair_rrd
from gridswarm.recording.rrd.series import LinkCut, RrdEvent, RrdInput
from gridswarm.recording.rrd.writer import write_rrd
from gridswarm.recording.synthetic import write_synthetic

N_DG, N_TICKS = 4, 300


def _rerun() -> str:
    """The rerun binary itself (not its Python wrapper, so a timeout ends the real process)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.exists():
        pytest.skip("the rerun command line is not installed")
    return str(exe)


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("rrd")
    mcap = write_synthetic(folder / "run.mcap", "r1", n_dg=N_DG, n_ticks=N_TICKS)
    return mcap, to_rrd(mcap, folder / "run.rrd")


def _series(rrd: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """entity -> (sim_time ns, values) of every scalar series in the file."""
    out: dict[str, tuple[list, list]] = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = batch.column("sim_time").cast("int64").to_numpy()
        v = np.array([row[0] for row in batch.column("Scalars:scalars").to_pylist()])
        ts, vs = out.setdefault(chunk.entity_path, ([], []))
        ts.extend(t)
        vs.extend(v)
    return {k: (np.array(t), np.array(v)) for k, (t, v) in out.items()}


def test_every_dg_series_equals_the_mcap(files) -> None:
    mcap, rrd = files
    states = [r.msg for r in iter_messages(mcap, kinds=("state",))]
    series = _series(rrd)
    for dg in range(1, N_DG + 1):
        mine = [s for s in states if isinstance(s, bm.State) and s.dg == dg]
        for entity, attr in ((f"/voltage/dg{dg}", "v_od"), (f"/frequency/dg{dg}", "omega")):
            t, v = series[entity]
            order = np.argsort(t, kind="stable")
            assert len(v) == len(mine) == N_TICKS + 1
            np.testing.assert_array_equal(v[order], [getattr(s, attr) for s in mine])
            np.testing.assert_array_equal(t[order], [round(s.t * 1e9) for s in mine])
    assert "/power/P/dg1" in series and "/setpoint/V_n/dg1" in series
    assert {"/voltage/limits/low", "/voltage/limits/high", "/frequency/limits/low"} <= set(series)
    np.testing.assert_allclose(series["/voltage/limits/low"][1], [0.88 * 380.0] * 2)
    np.testing.assert_allclose(series["/frequency/limits/high"][1], [317.3] * 2)


def test_blueprint_graph_and_events_are_in_the_file(files) -> None:
    _, rrd = files
    reader = RrdReader(rrd)
    assert [r.recording_id for r in reader.recordings()] == ["r1"]
    assert len(reader.blueprints()) == 1
    entities = {c.entity_path for c in reader.stream()}
    assert {"/graph/nodes", "/graph/links", "/graph/cut", "/events"} <= entities
    texts = []
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/events" and "TextLog:text" in batch.schema.names:
            texts += [row[0] for row in batch.column("TextLog:text").to_pylist()]
    assert texts == ["cut 1->2: link 1->2 cut", "restore 1->2: link 1->2 restore"]


@pytest.mark.processes  # the rerun CLI reads the file
def test_rerun_verifies_the_file(files) -> None:
    _, rrd = files
    done = subprocess.run([_rerun(), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr


def test_from_arrays_writes_what_it_is_given(tmp_path: Path) -> None:
    t = np.arange(50) * 1e-3
    v = 380.0 + np.outer(np.exp(-t), [1.0, 2.0])
    data = RrdInput.from_arrays(
        "sim1", t, v_od=v, omega=np.full((50, 2), 314.0), p=np.zeros((50, 2)),
        q=np.zeros((50, 2)), edges=[(1, 2), (2, 1)], pins=(2,),
        events=[RrdEvent(0.01, "load on")], cuts=[LinkCut(0.02, frozenset({(1, 2)}))],
    )  # fmt: skip
    path = write_rrd(data, tmp_path / "sim.rrd")
    series = _series(path)
    np.testing.assert_array_equal(series["/voltage/dg2"][1], v[:, 1])
    with pytest.raises(ValueError, match="already exists"):
        write_rrd(data, path)


@pytest.mark.processes  # the rerun CLI reads the file
def test_repair_keeps_the_whole_chunks_of_a_cut_file(files, tmp_path: Path) -> None:
    _, rrd = files
    data = rrd.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    fixed, chunks = repair_rrd(cut)
    assert chunks > 0
    done = subprocess.run([_rerun(), "rrd", "verify", str(fixed)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert RrdReader(fixed).blueprints()
    with pytest.raises(ValueError, match="already exists"):
        repair_rrd(cut)


def test_recover_command_repairs_an_rrd(files, tmp_path: Path, capsys) -> None:
    from gridswarm.cli import main

    _, rrd = files
    cut = tmp_path / "run.rrd"
    cut.write_bytes(rrd.read_bytes()[:-1000])
    assert main(["recover", str(cut), "-o", str(tmp_path / "fixed.rrd")]) == 0
    assert "chunks" in capsys.readouterr().out
    assert RrdReader(tmp_path / "fixed.rrd").recordings()


def test_writing_a_file_does_not_import_pandas(tmp_path: Path) -> None:
    """pyarrow, under the SDK, imports pandas where it is installed; the writer keeps it out
    (seconds of start-up), and pandas stays importable for whoever needs it afterwards."""
    pytest.importorskip("pandas")  # without it there is nothing to keep out
    code = (
        "import sys; import numpy as np; "
        "from gridswarm.recording.rrd.series import RrdInput; "
        "from gridswarm.recording.rrd.writer import write_rrd; "
        "t = np.arange(11) * 1e-3; z = np.zeros((11, 2)); "
        "write_rrd(RrdInput.from_arrays('p', t, v_od=z + 380.0, omega=z + 314.0, p=z, q=z, "
        "edges=[(1, 2)], pins=(1,)), sys.argv[1]); "
        "print('pandas' in sys.modules); import pandas; print('pandas' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path / "p.rrd")],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr[-500:]
    assert done.stdout.split() == ["False", "True"]
    assert RrdReader(tmp_path / "p.rrd").recordings()
