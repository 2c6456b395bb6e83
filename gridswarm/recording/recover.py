"""``gridswarm recover``: make a valid, indexed file out of one whose writer was killed.

An MCAP whose recorder died (SIGKILL, power loss) has no summary, no footer and maybe a record
cut in half at its end. :func:`recover_mcap` reads it record by record, keeps every schema,
channel, metadata record, attachment and every message of every chunk that is whole (its CRC
checked) and writes them, in their order, to a new finished file with full indexes, plus a
metadata record ``gridswarm.recovered`` saying where it came from and what was lost. Since the
recorder flushes its chunks at least every 0.25 s, the loss is the last quarter second or so of
the run.

A finished file (with its index) is read chunk by chunk at the indexed offsets, each checked
against its CRC, so a damaged chunk costs only its own messages, which the index counts; every
damaged chunk is named. ``gridswarm recover`` exits with 1 when anything was lost (a damaged
chunk, messages the index lists but that could not be read, bytes cut off at the end) and 0
only when the copy is complete.

A ``.rrd`` (recognised by its first bytes) is repaired with
:func:`gridswarm.recording.rrd.check.repair_rrd`.

The output defaults to ``<stem>.recovered.<ext>`` beside the input; nothing is overwritten
without ``--force``.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gridswarm.exceptions import RecordingError
from gridswarm.files import atomic_file, distinct_output
from gridswarm.recording.mcap.reader import regular_file
from gridswarm.recording.mcap.writer import METADATA_NAME

__all__ = ["RECOVERED_METADATA_NAME", "SEGMENTS_METADATA_NAME", "Recovery", "join_segments",
           "recover", "recover_mcap", "register"]

log = logging.getLogger(__name__)

RECOVERED_METADATA_NAME = "gridswarm.recovered"
"""Metadata record added to a recovered MCAP."""
SEGMENTS_METADATA_NAME = "gridswarm.segments"
"""Metadata record of an MCAP joined from the segments of recorders that replaced one another."""


@dataclass(frozen=True)
class Recovery:
    """What a recovery kept and lost.

    Attributes
    ----------
    out : Path
        The file written.
    messages : int
        Messages kept (for a ``.rrd``: chunks kept).
    bad_chunks : int
        Chunks that were cut short or failed their CRC.
    lost_bytes : int
        Bytes at the end of the input that could not be read as whole records.
    was_finished : bool
        The input already had its footer.
    expected : int or None
        Messages the input's index says it holds (None without an index).
    damaged : tuple of str
        Each damaged chunk: where, how many messages, what was wrong.
    """

    out: Path
    messages: int
    bad_chunks: int
    lost_bytes: int
    was_finished: bool
    expected: int | None = None
    damaged: tuple[str, ...] = ()

    @property
    def lost_messages(self) -> int | None:
        """Messages the index listed that did not come back (None without an index)."""
        return None if self.expected is None else max(0, self.expected - self.messages)

    @property
    def complete(self) -> bool:
        """Nothing was lost: no damaged chunk, no cut-off bytes, every indexed message."""
        return not (self.bad_chunks or self.lost_bytes or self.lost_messages)


def recover(
    path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *, force: bool = False
) -> Recovery:
    """Recover an MCAP or repair an ``.rrd``, by the file's first bytes."""
    src = Path(path)
    head = _head(src)
    if head.startswith(b"RRF2"):
        from gridswarm.recording.rrd.check import repair_rrd

        dst, chunks = repair_rrd(src, out, force=force)
        return Recovery(dst, chunks, 0, 0, False)
    return recover_mcap(src, out, force=force)


def recover_mcap(
    path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *, force: bool = False
) -> Recovery:
    """Write every record of ``path`` that reached the disk whole to a new finished MCAP.

    Raises
    ------
    RecordingError
        Missing, empty or not an MCAP; ``out`` exists without ``force``; or nothing of ours in
        it (no ``gridswarm`` metadata record).
    """
    from mcap.writer import CompressionType, Writer

    src = Path(path)
    if _head(src) != _MAGIC:
        raise RecordingError(f"{src}: not an MCAP file")
    dst = distinct_output(out if out is not None else src.with_name(src.stem + ".recovered.mcap"),
                          src)
    if dst.exists() and not force:
        raise RecordingError(f"{dst}: already exists (use --force to overwrite)")
    salvage = _read(src)
    if METADATA_NAME not in {m.name for m in salvage.metadata}:
        raise RecordingError(f"{src}: not a gridswarm recording (no '{METADATA_NAME}' metadata)")
    with atomic_file(dst) as f:  # whole or not at all: a full disk leaves no .part behind
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile=salvage.profile, library=salvage.library)
        schema_ids = {
            s.id: writer.register_schema(s.name, s.encoding, s.data) for s in salvage.schemas
        }
        channel_ids = {}
        for c in salvage.channels:
            channel_ids[c.id] = writer.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
        for m in salvage.metadata:
            writer.add_metadata(m.name, dict(m.metadata))
        for a in salvage.attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        kept = 0
        for msg in salvage.messages:
            cid = channel_ids.get(msg.channel_id)
            if cid is None:
                continue
            writer.add_message(cid, msg.log_time, msg.data, msg.publish_time, msg.sequence)
            kept += 1
        writer.add_metadata(RECOVERED_METADATA_NAME, {
            "source": str(src),
            "messages": str(kept),
            "bad_chunks": str(salvage.bad_chunks),
            "lost_bytes": str(salvage.lost_bytes),
            "was_finished": json.dumps(salvage.finished),
            "expected": json.dumps(salvage.expected),
            "damaged": json.dumps(salvage.damaged),
        })  # fmt: skip
        writer.finish()
    return Recovery(dst, kept, salvage.bad_chunks, salvage.lost_bytes, salvage.finished,
                    salvage.expected, tuple(salvage.damaged))


def join_segments(
    segments: list[Path], out: str | os.PathLike[str], *, force: bool = False
) -> Recovery:
    """Join the files of recorders that replaced one another into one finished MCAP.

    A recorder that died during a run left ``run.mcap`` unfinished; the one started in its
    place wrote ``run.1.mcap``, and so on. Every whole chunk of every segment goes, in order,
    into ``out`` (channels and schemas joined by topic), with the run metadata and attachments
    of the first segment, the recorder counters of the last (and each segment's as
    ``gridswarm.recorder.<n>``), and a ``gridswarm.segments`` record naming the files and what
    each lost.
    """
    from mcap.writer import CompressionType, Writer

    dst = distinct_output(out, *segments)
    if dst.exists() and not force:
        raise RecordingError(f"{dst}: already exists (use --force to overwrite)")
    parts = [_read(src) for src in segments]
    first = parts[0]
    if METADATA_NAME not in {m.name for m in first.metadata}:
        raise RecordingError(f"{segments[0]}: not a gridswarm recording")
    with atomic_file(dst) as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile=first.profile, library=first.library)
        for a in first.attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in first.metadata:
            if m.name == METADATA_NAME:
                writer.add_metadata(m.name, dict(m.metadata))
        joiner = _Joiner(writer)
        for n, (src, part) in enumerate(zip(segments, parts, strict=True)):
            joiner.add(n, src, part, last=n == len(parts) - 1)
        writer.add_metadata(SEGMENTS_METADATA_NAME, {"segments": json.dumps(joiner.report)})
        writer.finish()
    return Recovery(dst, joiner.kept, sum(p.bad_chunks for p in parts),
                    sum(p.lost_bytes for p in parts), all(p.finished for p in parts), None,
                    tuple(d for p in parts for d in p.damaged))  # fmt: skip


class _Joiner:
    """Writes segments one after the other into one writer, sharing schemas and channels."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.schemas: dict[tuple, int] = {}
        self.channels: dict[tuple, int] = {}
        self.kept = 0
        self.report: list[dict[str, Any]] = []

    def add(self, n: int, src: Path, part: _Salvage, *, last: bool) -> None:
        from gridswarm.recording.mcap.writer import RECORDER_METADATA_NAME

        sids = {s.id: self._schema(s) for s in part.schemas}
        cids = {c.id: self._channel(c, sids.get(c.schema_id, 0)) for c in part.channels}
        for msg in part.messages:
            cid = cids.get(msg.channel_id)
            if cid is not None:
                self.writer.add_message(cid, msg.log_time, msg.data, msg.publish_time,
                                        msg.sequence)  # fmt: skip
                self.kept += 1
        for m in part.metadata:
            if m.name == RECORDER_METADATA_NAME:
                self.writer.add_metadata(f"{RECORDER_METADATA_NAME}.{n}", dict(m.metadata))
                if last:
                    self.writer.add_metadata(m.name, dict(m.metadata))
        self.report.append({"file": src.name, "messages": len(part.messages),
                            "finished": part.finished, "lost_bytes": part.lost_bytes,
                            "damaged": part.damaged})  # fmt: skip

    def _schema(self, s: Any) -> int:
        key = (s.name, s.encoding, s.data)
        if key not in self.schemas:
            self.schemas[key] = self.writer.register_schema(s.name, s.encoding, s.data)
        return self.schemas[key]

    def _channel(self, c: Any, schema_id: int) -> int:
        key = (c.topic, c.message_encoding, schema_id, tuple(sorted(c.metadata.items())))
        if key not in self.channels:
            self.channels[key] = self.writer.register_channel(
                c.topic, c.message_encoding, schema_id, dict(c.metadata))
        return self.channels[key]


def register(subparsers: Any) -> None:
    """Add ``gridswarm recover``."""
    p = subparsers.add_parser(
        "recover", help="make a valid indexed MCAP (or .rrd) from one whose writer was killed",
        description=__doc__.splitlines()[0],
    )  # fmt: skip
    p.add_argument("path", type=Path, help="the damaged run.mcap or run.rrd")
    p.add_argument("-o", "--out", type=Path, help="output (default <stem>.recovered.<ext>)")
    p.add_argument("--force", action="store_true", help="overwrite the output")
    p.set_defaults(func=_run)


# ---------------------------------------------------------------------------------------------

_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class _Salvage:
    profile: str = ""
    library: str = ""
    schemas: list[Any] = None  # type: ignore[assignment]
    channels: list[Any] = None  # type: ignore[assignment]
    metadata: list[Any] = None  # type: ignore[assignment]
    attachments: list[Any] = None  # type: ignore[assignment]
    messages: list[Any] = None  # type: ignore[assignment]
    bad_chunks: int = 0
    lost_bytes: int = 0
    finished: bool = False
    expected: int | None = None
    damaged: list[str] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        for name in ("schemas", "channels", "metadata", "attachments", "messages", "damaged"):
            setattr(self, name, [])


def _read(src: Path) -> _Salvage:
    """Every whole record of an MCAP: through its index when it has one, else by a scan."""
    if _head(src) != _MAGIC:
        raise RecordingError(f"{src}: not an MCAP file")
    return _indexed(src) or _salvage(src)


def _head(src: Path) -> bytes:
    regular_file(src)
    if src.stat().st_size == 0:
        raise RecordingError(f"{src}: empty file")
    with open(src, "rb") as f:
        return f.read(8)


def _indexed(src: Path) -> _Salvage | None:
    """Read a finished file through its index, chunk by chunk; None if it has no usable index.

    Messages come in file order; a chunk that fails its CRC or does not decompress is named
    and skipped, and the index's statistics say how many messages there were.
    """
    from mcap.reader import make_reader

    from gridswarm.recording.mcap.reader import Damage, iter_chunk_messages

    out = _Salvage(finished=True)
    try:
        with open(src, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None or not summary.chunk_indexes:
                return None
            header = reader.get_header()
            out.profile, out.library = header.profile, header.library
            out.schemas = list(summary.schemas.values())
            out.channels = list(summary.channels.values())
            out.metadata = list(reader.iter_metadata())
            out.attachments = list(reader.iter_attachments())
            out.expected = summary.statistics.message_count
    except Exception as exc:  # a damaged footer, summary or index: read it record by record
        log.info("%s: index unusable (%s); reading record by record", src, exc)
        return None
    damage = Damage()
    try:
        out.messages = [message for _, message in iter_chunk_messages(src, damage=damage)]
    except Exception as exc:
        log.info("%s: index unusable (%s); reading record by record", src, exc)
        return None
    chunks = sorted(damage.chunks.values(), key=lambda c: c.offset)
    out.bad_chunks = len(chunks)
    out.damaged = [str(c) for c in chunks]
    return out


def _salvage(src: Path) -> _Salvage:
    """Read records until the end or the first one that is cut short or unreadable."""
    from mcap.stream_reader import StreamReader

    out = _Salvage()
    size = src.stat().st_size
    good_end = 8
    with open(src, "rb") as f:
        records = StreamReader(f, emit_chunks=True, record_size_limit=size).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # struct.error, EndOfFile ...: a record cut short
                log.info("%s: stopped reading at byte %d (%s)", src, good_end, exc)
                break
            start, good_end = good_end, f.tell()
            if _keep(out, record, src, start):
                break
    out.lost_bytes = 0 if out.finished else max(0, size - good_end)
    return out


def _keep(out: _Salvage, record: Any, src: Path, offset: int) -> bool:
    """File one record into ``out``; True at the footer (the end)."""
    from mcap.records import Attachment, Chunk, DataEnd, Footer, Header, Metadata
    from mcap.stream_reader import breakup_chunk

    if isinstance(record, Header):
        out.profile, out.library = record.profile, record.library
    elif isinstance(record, Chunk):
        try:
            inner = breakup_chunk(record, validate_crc=True)
        except Exception as exc:  # a chunk cut short or corrupt: skip it
            out.bad_chunks += 1
            out.damaged.append(f"chunk at byte {offset} (log time {record.message_start_time} to "
                               f"{record.message_end_time} ns): {type(exc).__name__}: "
                               f"{str(exc)[:120]}")  # fmt: skip
            log.info("%s: skipped a bad chunk (%s)", src, exc)
            return False
        for rec in inner:
            _take(out, rec)
    elif isinstance(record, Metadata):
        out.metadata.append(record)
    elif isinstance(record, Attachment):
        out.attachments.append(record)
    elif isinstance(record, DataEnd | Footer):
        out.finished = True
        return isinstance(record, Footer)
    else:
        _take(out, record)
    return False


def _take(out: _Salvage, record: Any) -> None:
    from mcap.records import Channel, Message, Schema

    if isinstance(record, Message):
        out.messages.append(record)
    elif isinstance(record, Schema) and all(s.id != record.id for s in out.schemas):
        out.schemas.append(record)
    elif isinstance(record, Channel) and all(c.id != record.id for c in out.channels):
        out.channels.append(record)


def _run(args: Any) -> int:
    result = recover(args.path, args.out, force=args.force)
    what = "chunks" if result.out.suffix == ".rrd" else "messages"
    of = f" of {result.expected}" if result.expected is not None else ""
    state = "finished" if result.was_finished else "unfinished"
    print(f"recovered {result.messages}{of} {what} of a {state} file to {result.out} "
          f"({result.bad_chunks} damaged chunks, {result.lost_bytes} bytes at the end lost)")
    for chunk in result.damaged:
        print(f"damaged {chunk}", file=sys.stderr)
    if result.complete:
        return 0
    lost = result.lost_messages
    print(f"{args.path}: incomplete copy: "
          + (f"{lost} messages lost" if lost is not None else "messages lost (count unknown)")
          + f" in {result.bad_chunks} damaged chunks"
          + (f" and {result.lost_bytes} bytes cut off at the end" if result.lost_bytes else ""),
          file=sys.stderr)  # fmt: skip
    return 1
