"""MCAP files written by McapRecording, read back by independent readers.

    synthetic run --McapRecording--> run.mcap --mcap reader + jsonschema--> all valid
                                             --rerun mcap info--> exit 0
                                             --read_trajectory--> same numbers

No process is started here: recordings are written directly with the writer.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from bus import keys
from bus import messages as bm
from gridswarm.experiment.events import event_text
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.mcap.writer import (
    METADATA_NAME,
    RECORDER_METADATA_NAME,
    McapRecording,
    RunMetadata,
)
from gridswarm.recording.readback import read_trajectory
from gridswarm.recording.synthetic import synthetic_messages, write_synthetic

N_DG, N_TICKS = 3, 200


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    return write_synthetic(path, "r1", n_dg=N_DG, n_ticks=N_TICKS, start_ns=1_700_000_000 * 10**9)


def _rerun() -> str:
    """The rerun binary itself (not its Python wrapper, so a timeout ends the real process)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.exists():
        pytest.skip("the rerun command line is not installed")
    return str(exe)


def test_every_message_is_valid_against_its_channel_schema(recording: Path) -> None:
    validators = {}
    count = 0
    with open(recording, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            assert schema is not None and schema.encoding == "jsonschema"
            if schema.id not in validators:
                body = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(body)
                validators[schema.id] = jsonschema.Draft202012Validator(body)
            validators[schema.id].validate(json.loads(message.data))
            assert isinstance(message.log_time, int) and isinstance(message.publish_time, int)
            count += 1
    expected = sum(1 for _ in synthetic_messages("r1", n_dg=N_DG, n_ticks=N_TICKS))
    assert count == expected


def test_one_channel_per_key_with_the_key_type_schema(recording: Path) -> None:
    with open(recording, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert len(topics) == len(summary.channels)
    assert topics["plant/dg2/state"] == "gridswarm.State"  # the key without the run's prefix
    assert topics[keys.topic(keys.setpoint("r1", 1))] == "gridswarm.Setpoint"
    assert topics["plant/clock"] == "gridswarm.Clock"
    assert not [t for t in topics if "r1" in t]


def test_metadata_and_finish_record(recording: Path) -> None:
    with open(recording, "rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    meta = RunMetadata.from_record(records[METADATA_NAME])
    assert meta.run == "r1" and meta.n_dg == N_DG and meta.pins == (1,)
    assert {"mcap", "rerun-sdk", "eclipse-zenoh", "python"} <= set(meta.versions)
    assert int(records[RECORDER_METADATA_NAME]["messages"]) == read_summary(recording).message_count


@pytest.mark.processes  # the rerun CLI reads the file
def test_rerun_reads_the_mcap(recording: Path) -> None:
    done = subprocess.run([_rerun(), "mcap", "info", str(recording)], capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "plant/dg1/state" in done.stdout


def test_trajectory_holds_the_published_numbers(recording: Path) -> None:
    traj = read_trajectory(recording)
    states = [m for _, m in synthetic_messages("r1", n_dg=N_DG, n_ticks=N_TICKS)
              if isinstance(m, bm.State)]  # fmt: skip
    v = np.array([s.v_od for s in states]).reshape(N_TICKS + 1, N_DG)
    assert traj.v_od.shape == (N_TICKS + 1, N_DG)
    np.testing.assert_array_equal(traj.v_od, v)  # JSON floats round-trip exactly
    np.testing.assert_array_equal(traj.t, np.arange(N_TICKS + 1) * 1e-3)
    assert traj.mp.shape == (N_DG,)
    assert [event_text(ev) for ev in traj.events] == ["cut 1->2: link 1->2 cut",
                                                 "restore 1->2: link 1->2 restore"]  # fmt: skip


def test_message_counts_per_kind(recording: Path) -> None:
    assert read_summary(recording).per_kind["state"] == (N_TICKS + 1) * N_DG
    events = Counter(r.msg.kind for r in iter_messages(recording, kinds=["event"]))
    assert events == {"cut": 1, "restore": 1}


def test_invalid_payload_is_kept_on_a_schemaless_channel(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapRecording(path, RunMetadata(run="r1")) as rec:
        bad = b'{"oops": 1}'
        assert rec.write(keys.state("r1", 1), bad, log_time=1, publish_time=1) is None
        assert rec.invalid == 1
    recs = list(iter_messages(path))
    assert [(r.key, r.data, r.msg) for r in recs] == [(keys.state("r1", 1), bad, None)]
    with open(path, "rb") as f:
        [(_, channel, _)] = list(make_reader(f).iter_messages())
    assert channel.schema_id == 0 and channel.metadata == {"invalid": "true"}


def test_flush_hands_chunks_to_the_os_while_open(tmp_path: Path) -> None:
    """With flush_s = 0 every write ends a chunk: a copy taken mid-way recovers everything."""
    from gridswarm.recording.recover import recover_mcap

    path = tmp_path / "run.mcap"
    msgs = list(synthetic_messages("r1", n_dg=2, n_ticks=20))
    with McapRecording(path, RunMetadata(run="r1"), flush_s=0.0) as rec:
        for k, (key, msg) in enumerate(msgs):
            rec.write_message(key, msg, log_time=k, publish_time=k)
        snapshot = tmp_path / "snapshot.mcap"
        shutil.copy(path, snapshot)
    result = recover_mcap(snapshot)
    assert result.messages == len(msgs) and not result.was_finished


def test_scenario_attachment(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapRecording(path, RunMetadata(run="r1"), attachments=[("s.toml", b"[run]\n")]):
        pass
    with open(path, "rb") as f:
        [att] = list(make_reader(f).iter_attachments())
    assert (att.name, att.data, att.media_type) == ("s.toml", b"[run]\n", "application/toml")


def test_existing_file_is_not_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"keep")
    with pytest.raises(ValueError, match="already exists"):
        McapRecording(path, RunMetadata(run="r1")).open()
    assert path.read_bytes() == b"keep"


_ids = st.integers(min_value=1, max_value=50)


@settings(max_examples=50, deadline=None)
@given(
    pins=st.lists(_ids, max_size=5).map(tuple),
    edges=st.lists(st.tuples(_ids, _ids), max_size=8).map(tuple),
    mp=st.lists(st.floats(1e-6, 1e-3), max_size=5).map(tuple),
    seed=st.none() | st.integers(0, 2**31),
    scenario=st.text(max_size=20),
)
def test_metadata_round_trips(pins, edges, mp, seed, scenario) -> None:
    meta = RunMetadata(run="r", pins=pins, edges=edges, mp=mp, seed=seed, scenario=scenario)
    assert RunMetadata.from_record(meta.to_record()) == meta


def test_fast_message_path_writes_what_the_mcap_writer_writes() -> None:
    import io

    from mcap.writer import Writer

    from gridswarm.recording.mcap.chunk_writer import FastMessages

    def build(fast: bool) -> bytes:
        out = io.BytesIO()
        w = Writer(out, chunk_size=20_000)
        w.start()
        path = FastMessages.attach(w, 20_000) if fast else None
        assert path is not None or not fast
        channels: dict[str, int] = {}
        for k, (key, msg) in enumerate(synthetic_messages("r", n_dg=3, n_ticks=150)):
            cid = channels.get(key) or channels.setdefault(key, w.register_channel(key, "json", 0))
            log_time = 7 * k - k % 3  # not monotonic
            if path is not None:
                path.add(cid, k, log_time, 3 * k, bm.encode(msg))
            else:
                w.add_message(cid, log_time, bm.encode(msg), 3 * k, k)
        if path is not None:
            path.sync()
        w.finish()
        return out.getvalue()

    assert build(True) == build(False)
