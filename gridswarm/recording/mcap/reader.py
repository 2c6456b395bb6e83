"""Reading the MCAP of a run: checks, metadata, messages decoded as the bus reads them, damage.

A recording written by :class:`gridswarm.recording.mcap.writer.McapRecording` is read back here:
:func:`check_mcap` says in one line what is wrong with a file that is not a finished recording of
ours; :func:`iter_messages` gives every message in file order, decoded and checked by the same
:class:`bus.decoder.Decoder` every process of a run uses
(:func:`gridswarm.recording.mcap.writer.file_decoder`), so nothing derived from a recording uses a
forged or broken message; :func:`iter_chunk_messages` reads chunk by chunk and skips a damaged one
(noted in a :class:`Damage`) instead of losing the rest of the file; :func:`read_summary` is what
``gridswarm info`` prints.

Examples
--------
>>> import tempfile, pathlib
>>> from bus import keys, messages as m
>>> from gridswarm.recording.mcap.writer import McapRecording, RunMetadata
>>> damage = Damage()
>>> with tempfile.TemporaryDirectory() as tmp:
...     path = pathlib.Path(tmp) / "run.mcap"
...     with McapRecording(path, RunMetadata(run="r1", n_dg=1)) as rec:
...         s = m.State(run="r1", tick=0, t=0.0, sender="plant/main", dg=1, v_od=380.0,
...                     v_oq=0.0, omega=314.0, p=1e3, q=0.0, i_od=1.0, i_oq=0.0)
...         _ = rec.write(keys.state("r1", 1), m.encode(s), log_time=5, publish_time=4)
...     [(r.key, r.log_time, r.msg.v_od) for r in iter_messages(path)]
...     sum(1 for _ in iter_messages(path, damage=damage)), damage.lost
[('gs/r1/plant/dg1/state', 5, 380.0)]
(1, 0)
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from bus import keys
from bus import messages as bm
from bus.decoder import Decoder
from gridswarm.exceptions import RecordingError
from gridswarm.files import check_regular
from gridswarm.recording.mcap.writer import (
    METADATA_NAME,
    RECORDER_METADATA_NAME,
    RunMetadata,
    file_decoder,
)

if TYPE_CHECKING:
    from mcap.records import Channel, Message

__all__ = [
    "Damage",
    "DamagedChunk",
    "Recorded",
    "RecordingSummary",
    "check_mcap",
    "iter_chunk_messages",
    "iter_messages",
    "read_metadata",
    "read_summary",
    "regular_file",
]

log = logging.getLogger(__name__)


class Recorded(NamedTuple):
    """One message read back: its key, times (ns), raw payload and decoded message (or None)."""

    key: str
    log_time: int
    publish_time: int
    data: bytes
    msg: bm.Message | None


@dataclass(frozen=True)
class RecordingSummary:
    """What ``gridswarm info`` prints: channels, counts, time range, metadata."""

    path: Path
    size: int
    metadata: RunMetadata
    recorder: dict[str, str]
    channels: dict[str, int]
    schemas: dict[str, str]
    message_count: int
    start_ns: int
    end_ns: int
    chunk_count: int
    attachments: tuple[str, ...]
    finished: bool

    @property
    def duration_s(self) -> float:
        """Wall seconds between the first and the last message received."""
        return max(0, self.end_ns - self.start_ns) / 1e9

    @property
    def per_kind(self) -> dict[str, int]:
        """Messages per key kind (``"state"``, ``"event"`` ..., ``"other"`` for foreign keys)."""
        out: Counter[str] = Counter()
        for topic, n in self.channels.items():
            out[_kind(topic)] += n
        return dict(sorted(out.items()))


def check_mcap(path: str | os.PathLike[str], *, need_metadata: bool = True) -> Path:
    """Check that ``path`` is a finished MCAP file of ours; raise RecordingError (one line) if not.

    Checks, in order: it exists, is a regular file (not a folder, a device such as
    ``/dev/zero`` or a fifo: :func:`gridswarm.files.check_regular`) and not empty, starts and ends
    with the MCAP magic (an unfinished file is named as such, with the command that repairs
    it), and holds the ``gridswarm`` metadata record.
    """
    p = regular_file(path)
    size = p.stat().st_size
    if size == 0:
        raise RecordingError(f"{p}: empty file")
    with open(p, "rb") as f:
        head = f.read(8)
        if head != _MAGIC:
            raise RecordingError(f"{p}: not an MCAP file")
        f.seek(max(0, size - 8))
        tail = f.read(8)
    if size < 8 + 8 + 29 or tail != _MAGIC:
        raise RecordingError(
            f"{p}: unfinished MCAP (its writer did not finish); repair it with "
            f"'gridswarm recover {p}'"
        )
    if need_metadata:
        _run_metadata(p)
    return p


def read_metadata(path: str | os.PathLike[str]) -> RunMetadata:
    """The run metadata of a recording of ours."""
    p = check_mcap(path, need_metadata=False)
    return _run_metadata(p)


def iter_messages(
    path: str | os.PathLike[str],
    *,
    kinds: Iterable[str] | None = None,
    decode: bool = True,
    decoder: Decoder | None = None,
    damage: Damage | None = None,
) -> Iterator[Recorded]:
    """Every message of a recording in file order, decoded and checked as its key's type.

    File order is the order the recorder received them in (``log_time`` order). ``key`` is the
    whole key the message was published on (the channel's topic under the run's prefix). A
    message is decoded by the same checks every process of a run makes
    (:class:`bus.decoder.Decoder`: run, key owner, DG, ranges, a tick within the run); the
    recorder keeps what fails them as evidence, and here its ``Recorded.msg`` is None, so nothing
    derived from a recording (the report, the ``.rrd``) uses a forged or broken message. A
    damaged chunk (bad CRC, cut short) is skipped and noted in ``damage`` (logged when no
    ``damage`` is given); the rest is read.

    Parameters
    ----------
    path : path-like
        A finished MCAP of ours.
    kinds : iterable of str, optional
        Only keys of these kinds (``"state"``, ``"event"`` ... see :data:`bus.keys.KINDS`).
    decode : bool
        Decode payloads (``Recorded.msg``; None for a payload that fails the checks).
    decoder : bus.decoder.Decoder, optional
        The decoder to use (its counters then tell what was rejected); default
        :func:`file_decoder` of the file's metadata.
    damage : Damage, optional
        Collects the damaged chunks.
    """
    p = check_mcap(path)
    meta = _run_metadata(p)
    run = meta.run
    if decoder is None:
        decoder = file_decoder(meta)
    want = set(kinds) if kinds is not None else None
    per_channel: dict[int, tuple[str, Any]] = {}
    for channel, message in iter_chunk_messages(p, want, damage):
        entry = per_channel.get(channel.id)
        if entry is None:
            key = keys.topic_key(run, channel.topic)
            tp = bm.type_for_key(key) if decode else None
            entry = per_channel[channel.id] = (key, tp)
        key, tp = entry
        msg = None
        if decode:
            if tp is None or channel.metadata.get("invalid"):
                decoder.decode_key(message.data, key)  # rejected, counted
            else:
                msg = decoder.decode(message.data, tp, key=key)
        yield Recorded(key, message.log_time, message.publish_time, message.data, msg)




@dataclass(frozen=True)
class DamagedChunk:
    """A chunk of a recording that could not be read (bad CRC or compression, cut short).

    Attributes
    ----------
    offset : int
        Its byte offset in the file.
    start_ns, end_ns : int
        The log times of its first and last message, from the file's index.
    messages : int or None
        How many messages it held, from its message index (None if that is damaged too).
    error : str
        What was wrong.
    """

    offset: int
    start_ns: int
    end_ns: int
    messages: int | None
    error: str

    def __str__(self) -> str:
        n = "an unknown number of" if self.messages is None else str(self.messages)
        return (f"chunk at byte {self.offset} ({n} messages, log time {self.start_ns} to "
                f"{self.end_ns} ns): {self.error}")  # fmt: skip


@dataclass
class Damage:
    """The damaged chunks met while reading a recording (see :func:`iter_messages`)."""

    chunks: dict[int, DamagedChunk] = field(default_factory=dict)

    def add(self, chunk: DamagedChunk) -> None:
        """Note a damaged chunk (once per offset, however many times the file is read)."""
        self.chunks.setdefault(chunk.offset, chunk)

    @property
    def lost(self) -> int:
        """Messages in damaged chunks (those whose index says how many)."""
        return sum(c.messages or 0 for c in self.chunks.values())

    def to_json(self) -> dict[str, Any]:
        """``{"chunks": [...], "messages_lost": n}`` for a report."""
        return {"chunks": [str(c) for c in sorted(self.chunks.values(), key=lambda c: c.offset)],
                "messages_lost": self.lost}  # fmt: skip


def iter_chunk_messages(
    path: str | os.PathLike[str], kinds: set[str] | None = None, damage: Damage | None = None
) -> Iterator[tuple[Channel, Message]]:
    """``(channel, message)`` records of a finished MCAP in file order, chunk by chunk.

    Each chunk is read at its indexed offset and checked against its CRC; a damaged one is
    skipped (noted in ``damage``, else logged) and the next is read, so one flipped byte costs
    one chunk, never the rest of the file. ``kinds`` keeps only keys of those kinds.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    p = Path(path)
    with open(p, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except (McapError, Exception) as exc:  # struct.error and friends: a damaged summary
            raise RecordingError(f"{p}: damaged MCAP ({exc}); try 'gridswarm recover'") from None
        if summary is None:
            raise RecordingError(f"{p}: MCAP without a summary; run 'gridswarm recover {p}'")
        wanted = None
        if kinds is not None:
            wanted = {cid for cid, c in summary.channels.items() if _kind(c.topic) in kinds}
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if wanted is not None and not wanted & index.message_index_offsets.keys():
                continue
            try:
                f.seek(index.chunk_start_offset + 1 + 8)
                records = breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
            except Exception as exc:  # CRC, zstd, struct errors: this chunk only
                bad = DamagedChunk(index.chunk_start_offset, index.message_start_time,
                                   index.message_end_time, _indexed_count(f, index),
                                   _short_error(exc))  # fmt: skip
                if damage is not None:
                    damage.add(bad)
                else:
                    log.warning("%s: skipped a damaged %s", p, bad)
                continue
            for record in records:
                if not isinstance(record, Message):
                    continue
                if wanted is not None and record.channel_id not in wanted:
                    continue
                channel = summary.channels.get(record.channel_id)
                if channel is not None:
                    yield channel, record


def _indexed_count(f: Any, index: Any) -> int | None:
    """How many messages a chunk's message index records list (None if unreadable)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import MessageIndex

    n = 0
    try:
        for offset in index.message_index_offsets.values():
            f.seek(offset + 1 + 8)
            n += len(MessageIndex.read(ReadDataStream(f)).records)
    except Exception:  # the index is damaged too
        return None
    return n


def _short_error(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) <= 160 else text[:160] + "..."


def read_summary(path: str | os.PathLike[str]) -> RecordingSummary:
    """Channels, counts, time range and metadata of a recording (what ``gridswarm info`` shows)."""
    p = check_mcap(path)
    with _reader(p) as reader:
        summary = reader.get_summary()
        meta_records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = tuple(a.name for a in reader.iter_attachments())
    if summary is None or summary.statistics is None:
        raise RecordingError(f"{p}: MCAP without a summary; run 'gridswarm recover {p}'")
    stats = summary.statistics
    channels: dict[str, int] = defaultdict(int)
    for cid, ch in summary.channels.items():
        channels[ch.topic] += stats.channel_message_counts.get(cid, 0)
    schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()
               if ch.schema_id in summary.schemas}  # fmt: skip
    return RecordingSummary(
        path=p,
        size=p.stat().st_size,
        metadata=RunMetadata.from_record(meta_records[METADATA_NAME], str(p)),
        recorder=meta_records.get(RECORDER_METADATA_NAME, {}),
        channels=dict(sorted(channels.items())),
        schemas=schemas,
        message_count=stats.message_count,
        start_ns=stats.message_start_time,
        end_ns=stats.message_end_time,
        chunk_count=stats.chunk_count,
        attachments=attachments,
        finished=RECORDER_METADATA_NAME in meta_records,
    )


_MAGIC = b"\x89MCAP0\r\n"


def regular_file(path: str | os.PathLike[str]) -> Path:
    """``path`` if it is a regular file, else :class:`RecordingError` in one line (what every
    command that reads a recording says of a missing file, a folder or a device).

    >>> regular_file("/dev/zero")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.RecordingError: /dev/zero: not a regular file (a device, ...)
    """
    try:
        return check_regular(Path(path), "MCAP file")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except ValueError as exc:
        text = str(exc)
        if text.endswith("not a regular file"):
            text += " (a device, a fifo or a socket)"
        raise RecordingError(text) from None


def _kind(topic: str) -> str:
    """The key kind of a key or a recording topic (``"other"`` if it is not one of ours)."""
    try:
        return keys.parse(keys.topic_key("any", topic)).kind
    except ValueError:
        return "other"


@contextlib.contextmanager
def _reader(p: Path) -> Iterator[Any]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    with open(p, "rb") as f:
        try:
            yield make_reader(f)
        except RecordingError:
            raise
        except (McapError, Exception) as exc:  # struct.error and friends from a damaged record
            raise RecordingError(f"{p}: damaged MCAP ({exc}); try 'gridswarm recover'") from None


def _run_metadata(p: Path) -> RunMetadata:
    with _reader(p) as reader:
        for m in reader.iter_metadata():
            if m.name == METADATA_NAME:
                return RunMetadata.from_record(dict(m.metadata), str(p))
    raise RecordingError(f"{p}: not a gridswarm recording (no '{METADATA_NAME}' metadata)")
