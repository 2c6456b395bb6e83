"""Flipped bytes in a finished MCAP: recover and report name every damaged chunk and what it cost.

    run.mcap (finished, indexed) --flip bytes inside chunks--> damaged.mcap
        gridswarm recover damaged.mcap  -> every whole chunk copied, each damaged one named with
                                           its message count; exit code 1 (something was lost)
        gridswarm report damaged.mcap   -> report.json's "recording" names the damaged chunks

One flipped byte once made recover say "was already finished" and exit 0 while dropping every
message after it; a hundred flips copied nothing.
"""

from __future__ import annotations

import io
import json
import random
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from bus import keys
from gridswarm.cli import main
from gridswarm.recording.mcap.reader import check_mcap, iter_messages
from gridswarm.recording.synthetic import write_synthetic

CHUNK = 8192


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> tuple[Path, list, list]:
    """The file, its chunk indexes and each chunk's messages (read with the mcap package)."""
    path = tmp_path_factory.mktemp("orig") / "run.mcap"
    write_synthetic(path, "flip", n_dg=2, n_ticks=1500, chunk_size=CHUNK)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = path.read_bytes()
    per_chunk = [[(keys.topic_key("flip", summary.channels[m.channel_id].topic), m.data,
                   m.log_time) for m in _chunk_messages(data, c)] for c in chunks]  # fmt: skip
    assert [m for ms in per_chunk for m in ms] == [
        (r.key, r.data, r.log_time) for r in iter_messages(path, decode=False)]
    return path, chunks, per_chunk


def _chunk_messages(data: bytes, index) -> list:
    raw = data[index.chunk_start_offset : index.chunk_start_offset + index.chunk_length]
    chunk = next(StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True).records)
    assert isinstance(chunk, Chunk)
    return [r for r in breakup_chunk(chunk) if isinstance(r, Message)]


def _flip(src: Path, dst: Path, offsets: list[int]) -> None:
    data = bytearray(src.read_bytes())
    for at in offsets:
        data[at] ^= 0x5A
    dst.write_bytes(bytes(data))


def _inside(chunk) -> int:
    """An offset in the middle of a chunk's compressed records."""
    return chunk.chunk_start_offset + chunk.chunk_length // 2


def _all(per_chunk, skip=()) -> list:
    return [m for k, ms in enumerate(per_chunk) if k not in skip for m in ms]


def test_one_flipped_byte_costs_one_chunk_and_is_named(original, tmp_path, capsys,
                                                       caplog) -> None:  # fmt: skip
    path, chunks, per_chunk = original
    k = len(chunks) // 3
    hit, messages, lost = chunks[k], _all(per_chunk), per_chunk[k]
    bad = tmp_path / "one.mcap"
    _flip(path, bad, [_inside(hit)])
    out = tmp_path / "one.recovered.mcap"
    assert main(["recover", str(bad), "-o", str(out)]) == 1
    cap = capsys.readouterr()
    check_mcap(out)
    kept = [(r.key, r.data, r.log_time) for r in iter_messages(out, decode=False)]
    assert kept == _all(per_chunk, skip={k})
    assert f"damaged chunk at byte {hit.chunk_start_offset} ({len(lost)} messages" in cap.err
    assert f"{len(lost)} messages lost in 1 damaged chunks" in cap.err
    assert f"recovered {len(kept)} of {len(messages)} messages" in cap.out

    assert main(["report", str(bad), "--json"]) == 0  # the report reads past it, and says so
    cap = capsys.readouterr()
    rec = json.loads(cap.out)["recording"]
    assert rec["messages_lost"] == len(lost) and len(rec["chunks"]) == 1
    assert str(hit.chunk_start_offset) in rec["chunks"][0]
    assert f"damaged chunk at byte {hit.chunk_start_offset}" in caplog.text  # a warning


def test_a_hundred_flips_lose_only_the_chunks_they_hit(original, tmp_path, capsys) -> None:
    path, chunks, per_chunk = original
    rng = random.Random(7)
    hit = set(rng.sample(range(len(chunks)), 20))
    offsets = [chunks[k].chunk_start_offset + 20 + rng.randrange(chunks[k].chunk_length - 20)
               for k in hit for _ in range(5)]  # fmt: skip
    bad = tmp_path / "many.mcap"
    _flip(path, bad, offsets)
    out = tmp_path / "many.recovered.mcap"
    assert main(["recover", str(bad), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    kept = [(r.key, r.data, r.log_time) for r in iter_messages(out, decode=False)]
    messages = _all(per_chunk)
    assert kept == _all(per_chunk, skip=hit) and len(kept) > len(messages) // 2
    assert err.count("damaged chunk at byte") == 20
    assert f"{len(messages) - len(kept)} messages lost in 20 damaged chunks" in err


def test_an_intact_file_is_a_complete_copy(original, tmp_path, capsys) -> None:
    path, _, per_chunk = original
    messages = _all(per_chunk)
    out = tmp_path / "copy.mcap"
    assert main(["recover", str(path), "-o", str(out)]) == 0
    assert f"recovered {len(messages)} of {len(messages)} messages" in capsys.readouterr().out
    assert [(r.key, r.data, r.log_time) for r in iter_messages(out, decode=False)] == messages
