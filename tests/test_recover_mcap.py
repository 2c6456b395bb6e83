"""Recovery of MCAP files cut anywhere: what reached the disk whole comes back, in order.

    run.mcap[:cut] --recover_mcap--> valid indexed MCAP whose messages are a prefix of the
                                     original's, missing at most the chunk that was cut
(The recorder-killed-by-SIGKILL case, with a real process, is in test_record_process.py.)
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from gridswarm.recording.mcap.reader import check_mcap, iter_messages, read_metadata
from gridswarm.recording.recover import RECOVERED_METADATA_NAME, recover_mcap
from gridswarm.recording.synthetic import write_synthetic

CHUNK = 8192


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> tuple[bytes, list[tuple[str, bytes]], int]:
    path = tmp_path_factory.mktemp("orig") / "run.mcap"
    write_synthetic(path, "r1", n_dg=2, n_ticks=300, chunk_size=CHUNK)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        per_chunk = max(len(c.message_index_offsets) for c in summary.chunk_indexes)
    messages = [(r.key, r.data) for r in iter_messages(path, decode=False)]
    return path.read_bytes(), messages, per_chunk


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(fraction=st.floats(0.05, 1.0))
def test_any_cut_gives_a_prefix(original, tmp_path: Path, fraction: float) -> None:
    data, messages, _ = original
    cut = tmp_path / f"cut-{fraction:.6f}.mcap"
    cut.write_bytes(data[: max(8, int(len(data) * fraction))])
    out = tmp_path / f"fixed-{fraction:.6f}.mcap"
    result = recover_mcap(cut, out, force=True)
    check_mcap(out)
    got = [(r.key, r.data) for r in iter_messages(out, decode=False)]
    assert got == messages[: len(got)]
    assert result.messages == len(got)
    assert read_metadata(out).run == "r1"
    if fraction == 1.0:
        assert got == messages and result.was_finished


def test_loss_is_at_most_the_chunk_that_was_cut(original, tmp_path: Path) -> None:
    data, messages, _ = original
    with open(tmp_path / "full.mcap", "wb") as f:
        f.write(data)
    with open(tmp_path / "full.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    last = chunks[len(chunks) // 2]
    end = last.chunk_start_offset + last.chunk_length
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: end + 100])  # just past a whole chunk and its message index
    result = recover_mcap(cut)
    kept = [(r.key, r.data) for r in iter_messages(result.out, decode=False)]
    whole = sum(1 for i in range(len(chunks) // 2 + 1) for _ in _chunk_messages(data, chunks[i]))
    assert len(kept) == whole and kept == messages[:whole]
    with open(result.out, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta[RECOVERED_METADATA_NAME]["was_finished"] == "false"


def _chunk_messages(data: bytes, index) -> list:
    """The Message records of one chunk, read with the mcap package's own record reader."""
    import io

    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    raw = data[index.chunk_start_offset : index.chunk_start_offset + index.chunk_length]
    chunk = next(StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True).records)
    assert isinstance(chunk, Chunk)
    return [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
