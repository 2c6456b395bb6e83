"""MCAP files of a run: the file format, its writer and its reader of records.

The MCAP is the record of a run; everything else (the ``.rrd``, the report, the plots) is derived
from it, by the modules that own those (:mod:`swarm.report`, :mod:`swarm.rrd`,
:mod:`swarm.counts`), through :func:`iter_messages` and :func:`read_metadata`. Layout of a file
written by :class:`McapRecording`:

- one channel per Zenoh key, its topic the key without the run's prefix (``plant/dg3/state``
  for ``gs/<run>/plant/dg3/state``, :func:`bus.keys.topic`), so two runs have the same topics
  and a viewer layout fits every run; the readers here give back the whole key
  (:func:`bus.keys.topic_key`, the run id from the metadata). Message encoding ``json``, with
  the ``jsonschema`` schema of the key's message type (``gridswarm.State`` ...), the pairing
  Foxglove reads; a payload that does not decode as its key's type is still kept, on a second
  channel of the same topic without a schema (channel metadata ``invalid = true``);
- ``log_time`` = when the recorder received the sample (read in its subscriber callback),
  ``publish_time`` = the sample's Zenoh timestamp, both integer nanoseconds since the Unix
  epoch; ``sequence`` counts per channel;
- a metadata record ``gridswarm`` with the run (:class:`RunMetadata`: scenario, seed, pins,
  graph, droop coefficients, package versions ...), and at a clean finish a second one,
  ``gridswarm.recorder``, with the writer's counters (so a file without it was not finished);
- the scenario file as an attachment;
- zstd chunks, closed at least every ``flush_s`` seconds (default 1 s) and flushed to the OS, so
  a writer killed without warning loses at most about that much (``gridswarm recover``).

Examples
--------
>>> import tempfile, pathlib
>>> from bus import keys, messages as m
>>> path = pathlib.Path(tempfile.mkdtemp()) / "run.mcap"
>>> meta = RunMetadata(run="r1", n_dg=1, pins=(1,), mp=(9.4e-5,))
>>> with McapRecording(path, meta) as rec:
...     for k in range(3):
...         s = m.State(run="r1", tick=k, t=k * 1e-3, sender="plant/main", dg=1, v_od=380.0,
...                     v_oq=0.0, omega=314.0, p=1e3, q=0.0, i_od=1.0, i_oq=0.0)
...         _ = rec.write(keys.state("r1", 1), m.encode(s), log_time=k, publish_time=k)
>>> read_metadata(path).pins
(1,)
>>> [r.msg.tick for r in iter_messages(path)]
[0, 1, 2]
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import platform
import struct
import time
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import msgspec

from bus import keys
from bus import messages as bm
from bus.decoder import Decoder
from swarm.exceptions import RecordingError

if TYPE_CHECKING:
    from swarm.scenario import Experiment

__all__ = [
    "MESSAGE_ENCODING",
    "METADATA_NAME",
    "RECORDER_METADATA_NAME",
    "SCHEMA_ENCODING",
    "Damage",
    "DamagedChunk",
    "McapRecording",
    "Recorded",
    "RecordingSummary",
    "RunMetadata",
    "check_mcap",
    "file_decoder",
    "iter_chunk_messages",
    "iter_messages",
    "package_versions",
    "read_metadata",
    "read_summary",
]

log = logging.getLogger(__name__)

SCHEMA_ENCODING = "jsonschema"
"""MCAP schema encoding of every channel of ours."""
MESSAGE_ENCODING = "json"
"""MCAP message encoding of every channel of ours."""
METADATA_NAME = "gridswarm"
"""Name of the metadata record holding :class:`RunMetadata`."""
RECORDER_METADATA_NAME = "gridswarm.recorder"
"""Name of the metadata record a writer adds when it finishes cleanly (its counters)."""
PROFILE = ""
"""MCAP profile (none of the well-known ones applies to JSON)."""


@dataclass(frozen=True)
class RunMetadata:
    """What a recording says about its run (the ``gridswarm`` MCAP metadata record).

    Attributes
    ----------
    run : str
        Run id.
    scenario : str
        Scenario name or path, as the run was started with.
    seed : int or None
        Seed of the impairments.
    mode : str
        ``lockstep`` or ``realtime`` (empty if unknown).
    n_dg : int or None
        Number of DGs.
    pins : tuple of int
        Pinned DGs, 1-based.
    edges : tuple of (int, int)
        Communication links ``(j, i)``: DG j sends to DG i.
    mp : tuple of float
        Active-power droop coefficient per DG, rad/s/W.
    ts : float or None
        Control period, s.
    duration : float or None
        Simulated seconds after islanding.
    v_ref, omega_ref : float
        References, V and rad/s.
    wall_s : float or None
        Wall time the run took, s, when the writer knows it.
    created_ns : int
        When the file was started, ns since the Unix epoch.
    versions : dict of str to str
        Package versions of the writer (:func:`package_versions`).
    extra : dict of str to str
        Anything else, kept as is.
    """

    run: str
    scenario: str = ""
    seed: int | None = None
    mode: str = ""
    n_dg: int | None = None
    pins: tuple[int, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()
    mp: tuple[float, ...] = ()
    ts: float | None = None
    duration: float | None = None
    v_ref: float = 380.0
    omega_ref: float = 2.0 * math.pi * 50.0
    wall_s: float | None = None
    created_ns: int = 0
    versions: dict[str, str] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)

    def to_record(self) -> dict[str, str]:
        """As an MCAP metadata map (string values; non-strings as JSON).

        >>> RunMetadata(run="r", pins=(3,)).to_record()["pins"]
        '[3]'
        """
        out: dict[str, str] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "extra":
                continue
            out[f.name] = value if isinstance(value, str) else json.dumps(_plain(value))
        for k, v in self.extra.items():
            out.setdefault(k, str(v))
        return out

    @classmethod
    def from_record(cls, record: Mapping[str, str], source: str = "<metadata>") -> RunMetadata:
        """Parse :meth:`to_record`'s output; unknown keys land in ``extra``.

        >>> RunMetadata.from_record(RunMetadata(run="r", edges=((1, 2),)).to_record()).edges
        ((1, 2),)
        """
        known = {f.name for f in fields(cls)} - {"extra"}
        if "run" not in record:
            raise RecordingError(f"{source}: gridswarm metadata without a run id")
        values: dict[str, Any] = {}
        for name in known & set(record):
            raw = record[name]
            if name in ("run", "scenario", "mode"):
                values[name] = raw
                continue
            try:
                values[name] = json.loads(raw)
            except json.JSONDecodeError:
                raise RecordingError(f"{source}: metadata {name}: not JSON: {raw[:40]!r}") from None
        values["pins"] = tuple(int(x) for x in values.get("pins") or ())
        values["edges"] = tuple((int(a), int(b)) for a, b in values.get("edges") or ())
        values["mp"] = tuple(float(x) for x in values.get("mp") or ())
        values["versions"] = dict(values.get("versions") or {})
        extra = {k: v for k, v in record.items() if k not in known}
        try:
            return cls(**values, extra=extra)
        except TypeError as exc:
            raise RecordingError(f"{source}: bad gridswarm metadata: {exc}") from None

    @classmethod
    def from_experiment(cls, exp: Experiment, run: str, *, seed: int | None = None,
                        mode: str | None = None, scenario: str = "") -> RunMetadata:
        """The metadata of a run of the resolved scenario ``exp``.

        ``seed`` and ``mode`` default to the scenario's ``[run]`` values; ``scenario`` names it
        (default: its file).
        """
        sc = exp.scenario
        n = exp.n_dg
        return cls(
            run=run,
            scenario=scenario or (str(exp.path) if exp.path is not None else ""),
            seed=sc.run.seed if seed is None else seed,
            mode=mode or sc.run.mode,
            n_dg=n,
            pins=tuple(int(x) for x in exp.pins),
            edges=tuple(sorted((int(j), int(i)) for j, i in exp.graph.edges)),
            mp=tuple(float(exp.agent_spec(i).mp) for i in range(1, n + 1)),
            ts=exp.gains.ts,
            duration=sc.run.duration,
            v_ref=exp.gains.v_ref,
            omega_ref=exp.gains.omega_ref,
        )

    def merged(self, updates: Mapping[str, Any]) -> RunMetadata:
        """A copy with the fields in ``updates`` replaced (unknown names go to ``extra``)."""
        known = {f.name for f in fields(self)}
        direct = {k: v for k, v in updates.items() if k in known and k != "extra"}
        for name in ("pins", "mp"):
            if name in direct:
                direct[name] = tuple(direct[name])
        if "edges" in direct:
            direct["edges"] = tuple((int(a), int(b)) for a, b in direct["edges"])
        extra = dict(self.extra)
        extra.update({k: str(v) for k, v in updates.items() if k not in known})
        return replace(self, **direct, extra=extra)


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


class McapRecording:
    """Write one run's MCAP file; use as a context manager, which always finishes the file.

    Parameters
    ----------
    path : path-like
        The ``.mcap`` to write (its folder is created).
    metadata : RunMetadata
        Written as the ``gridswarm`` metadata record at the start.
    attachments : sequence of (name, bytes)
        Files to attach (e.g. the scenario), media type guessed from the name.
    flush_s : float
        Longest time between two chunk flushes, s (default 1). Call :meth:`poll` while idle.
    chunk_size : int
        Chunk size in bytes that closes a chunk early (default 1 MiB).
    force : bool
        Overwrite an existing file (otherwise :class:`~swarm.exceptions.RecordingError`).
    validate : bool
        Decode every payload as its key's type (about 1 us each); invalid ones go to a schemaless
        channel. Off: every payload goes to its key's channel as is.

    Attributes
    ----------
    count : int
        Messages written.
    invalid : int
        Of those, payloads that did not decode as their key's type.
    per_kind : collections.Counter
        Messages written per key kind (``state``, ``consensus`` ...).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: RunMetadata,
        *,
        attachments: Sequence[tuple[str, bytes]] = (),
        flush_s: float = 1.0,
        chunk_size: int = 1 << 20,
        force: bool = False,
        validate: bool = True,
    ) -> None:
        self.path = Path(path)
        self.metadata = metadata
        self.attachments = tuple(attachments)
        self.flush_s = float(flush_s)
        self.chunk_size = int(chunk_size)
        self.force = force
        self.validate = validate
        self.count = 0
        self.invalid = 0
        self.bytes = 0
        self.flushes = 0
        self.per_kind: Counter[str] = Counter()
        self.first_log_ns: int | None = None
        self.last_log_ns: int | None = None
        self.extra_final: dict[str, str] = {}
        self._file: io.BufferedWriter | None = None
        self._writer: Any = None
        self._schemas: dict[type[bm.Message], int] = {}
        self._channels: dict[str, tuple[int, Any, str]] = {}
        self._invalid_channels: dict[str, int] = {}
        self._seq: Counter[int] = Counter()
        self._next_flush = 0.0
        self._dirty = False
        self._fast: _FastMessages | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> McapRecording:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Create the file, write the header, the run metadata and the attachments."""
        from mcap.writer import CompressionType, Writer

        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            f = open(self.path, "wb") if self.force else open(self.path, "xb")  # noqa: SIM115
        except FileExistsError:
            raise RecordingError(
                f"{self.path}: already exists (use --force to overwrite)"
            ) from None
        self._file = f
        try:
            self._writer = Writer(
                f, chunk_size=self.chunk_size, compression=CompressionType.ZSTD
            )
            self._writer.start(profile=PROFILE, library=f"gridswarm/{_version('gridswarm')}")
            self._fast = _FastMessages.attach(self._writer, self.chunk_size)
            meta = self.metadata
            if not meta.versions or not meta.created_ns:
                meta = replace(
                    meta,
                    versions=meta.versions or package_versions(),
                    created_ns=meta.created_ns or time.time_ns(),
                )
                self.metadata = meta
            self._writer.add_metadata(METADATA_NAME, meta.to_record())
            now = time.time_ns()
            for name, data in self.attachments:
                self._writer.add_attachment(
                    create_time=now, log_time=now, name=name, media_type=_media_type(name),
                    data=data,
                )
        except BaseException:
            self._writer = None
            f.close()  # the header never made it: do not leave the file open
            raise
        f.flush()
        self._next_flush = time.monotonic() + self.flush_s

    def close(self) -> None:
        """Write the counters, the indexes and the footer; close the file (idempotent)."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        if self._fast is not None:
            self._fast.sync()
        try:
            writer.add_metadata(RECORDER_METADATA_NAME, self.final_record())
            writer.finish()
        finally:
            assert self._file is not None
            self._file.close()
            self._file = None

    def final_record(self) -> dict[str, str]:
        """The ``gridswarm.recorder`` metadata written at the end (counters as strings)."""
        rec = {
            "messages": str(self.count),
            "invalid": str(self.invalid),
            "bytes": str(self.bytes),
            "flushes": str(self.flushes),
            "per_kind": json.dumps(dict(sorted(self.per_kind.items()))),
            "first_log_ns": str(self.first_log_ns or 0),
            "last_log_ns": str(self.last_log_ns or 0),
            "finished_ns": str(time.time_ns()),
        }
        rec.update(self.extra_final)
        return rec

    # -- writing -----------------------------------------------------------------------------
    def write(
        self, key: str, data: bytes, *, log_time: int, publish_time: int
    ) -> bm.Message | None:
        """Write one payload received on ``key`` (times in integer ns).

        Returns the decoded message, or None (not validating, a key without a type, or a
        payload that is not its key's type: then written to the key's schemaless channel).
        """
        writer = self._writer
        if writer is None:
            raise RecordingError(f"{self.path}: recording is not open")
        entry = self._channels.get(key)
        if entry is None:
            entry = self._new_channel(key)
        channel_id, decoder, kind = entry
        msg = None
        if decoder is not None and self.validate:
            try:
                msg = decoder.decode(data)
            except msgspec.DecodeError:
                channel_id = self._invalid_channel(key)
                self.invalid += 1
        seq = self._seq[channel_id]
        self._seq[channel_id] = seq + 1
        if self._fast is not None:
            self._fast.add(channel_id, seq & 0xFFFFFFFF, log_time, publish_time, data)
        else:
            writer.add_message(channel_id, log_time, data, publish_time, seq & 0xFFFFFFFF)
        self.count += 1
        self.bytes += len(data)
        self.per_kind[kind] += 1
        if self.first_log_ns is None:
            self.first_log_ns = log_time
        self.last_log_ns = log_time
        self._dirty = True
        if time.monotonic() >= self._next_flush:
            self.flush()
        return msg

    def write_message(self, key: str, msg: bm.Message, *, log_time: int, publish_time: int) -> None:
        """Encode ``msg`` and :meth:`write` it."""
        self.write(key, bm.encode(msg), log_time=log_time, publish_time=publish_time)

    def poll(self) -> None:
        """Flush if the flush interval has passed; call it while no messages arrive."""
        if time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS now."""
        if self._writer is not None and self._dirty:
            if self._fast is not None:
                self._fast.sync()
            self._writer.flush()
            self.flushes += 1
            self._dirty = False
        self._next_flush = time.monotonic() + self.flush_s

    def _schema_id(self, tp: type[bm.Message]) -> int:
        sid = self._schemas.get(tp)
        if sid is None:
            sid = self._writer.register_schema(
                name=bm.schema_name(tp), encoding=SCHEMA_ENCODING, data=bm.schema_json(tp)
            )
            self._schemas[tp] = sid
        return sid

    def _new_channel(self, key: str) -> tuple[int, Any, str]:
        tp = bm.type_for_key(key)
        try:
            kind = keys.parse(key).kind
        except ValueError:
            kind = "other"
        if tp is None:
            cid = self._writer.register_channel(keys.topic(key), MESSAGE_ENCODING, 0)
            entry: tuple[int, Any, str] = (cid, None, kind)
        else:
            cid = self._writer.register_channel(keys.topic(key), MESSAGE_ENCODING,
                                                self._schema_id(tp))
            entry = (cid, msgspec.json.Decoder(tp), kind)
        self._channels[key] = entry
        return entry

    def _invalid_channel(self, key: str) -> int:
        cid = self._invalid_channels.get(key)
        if cid is None:
            cid = self._writer.register_channel(
                keys.topic(key), MESSAGE_ENCODING, 0, metadata={"invalid": "true"}
            )
            self._invalid_channels[key] = cid
        return cid


class _FastMessages:
    """Append Message records straight into an mcap 1.6 ``Writer``'s open chunk.

    ``Writer.add_message`` builds a record object and writes it field by field (several us a
    message in this interpreter); this packs the record header and fields in one ``struct`` call
    into the same chunk buffer, keeps the same message index, and brings the writer's statistics
    up to date before every chunk is closed (:meth:`sync`), so the file is byte for byte what the
    writer would produce. :meth:`attach` returns None (and the writer's own path is used) when the
    installed mcap lacks the internals this relies on.
    """

    _HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish

    def __init__(self, writer: Any, builder: Any, stats: Any, chunk_size: int) -> None:
        self.writer, self.builder, self.stats = writer, builder, stats
        self.chunk_size = chunk_size
        self._counts: Counter[int] = Counter()
        self._n = 0
        self._first = self._last = 0

    @classmethod
    def attach(cls, writer: Any, chunk_size: int) -> _FastMessages | None:
        builder = getattr(writer, "_Writer__chunk_builder", None)
        stats = getattr(writer, "_Writer__statistics", None)
        needed = ("record_writer", "message_indices", "num_messages", "message_start_time")
        if builder is None or stats is None or not all(hasattr(builder, n) for n in needed):
            return None
        if not isinstance(getattr(builder.record_writer, "_buffer", None), io.BytesIO):
            return None
        return cls(writer, builder, stats, chunk_size)

    def add(self, channel_id: int, seq: int, log_time: int, publish_time: int, data: bytes) -> None:
        b = self.builder
        buf = b.record_writer._buffer
        index = b.message_indices.get(channel_id)
        if index is None:
            index = b.message_indices[channel_id] = _MessageIndex(channel_id, [])
        index.records.append((log_time, buf.tell()))
        if b.num_messages == 0:
            b.message_start_time = b.message_end_time = log_time
        elif log_time > b.message_end_time:
            b.message_end_time = log_time
        elif log_time < b.message_start_time:
            b.message_start_time = log_time
        b.num_messages += 1
        buf.write(self._HEAD.pack(0x05, 22 + len(data), channel_id, seq, log_time, publish_time))
        buf.write(data)
        self._counts[channel_id] += 1
        if self._n == 0:
            self._first = self._last = log_time
        elif log_time > self._last:
            self._last = log_time
        elif log_time < self._first:
            self._first = log_time
        self._n += 1
        if buf.tell() > self.chunk_size:
            self.sync()
            self.writer.flush()

    def sync(self) -> None:
        """Add the messages written since the last call to the writer's statistics."""
        if not self._n:
            return
        st = self.stats
        if st.message_count == 0:
            st.message_start_time, st.message_end_time = self._first, self._last
        else:
            st.message_start_time = min(st.message_start_time, self._first)
            st.message_end_time = max(st.message_end_time, self._last)
        for cid, n in self._counts.items():
            st.channel_message_counts[cid] += n
        st.message_count += self._n
        self._counts.clear()
        self._n = 0


def _message_index_type() -> type:
    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import MessageIndex

    class FastMessageIndex(MessageIndex):
        """A MessageIndex whose entries are packed in one call when the chunk closes."""

        def write(self, stream: RecordBuilder) -> None:
            flat = [v for pair in self.records for v in pair]
            stream.start_record(Opcode.MESSAGE_INDEX)
            stream.write(struct.pack(f"<HI{len(flat)}Q", self.channel_id, 8 * len(flat), *flat))
            stream.finish_record()

    return FastMessageIndex


_MessageIndex = _message_index_type()


# ---------------------------------------------------------------------------------------------
# reading


def check_mcap(path: str | os.PathLike[str], *, need_metadata: bool = True) -> Path:
    """Check that ``path`` is a finished MCAP file of ours; raise RecordingError (one line) if not.

    Checks, in order: it exists, is a non-empty file, starts and ends with the MCAP magic (an
    unfinished file is named as such, with the command that repairs it), and holds the
    ``gridswarm`` metadata record.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file")
    if p.is_dir():
        raise RecordingError(f"{p}: a folder, not an MCAP file")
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
    if decode and decoder is None:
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
                decoder.decode_key(message.data, key)  # type: ignore[union-attr]  # counted
            else:
                msg = decoder.decode(message.data, tp, key=key)  # type: ignore[union-attr]
        yield Recorded(key, message.log_time, message.publish_time, message.data, msg)


def file_decoder(meta: RunMetadata) -> Decoder:
    """The decoder that reads a recording as the run's processes read the bus.

    No tick window (a file is read in one go, and may have gaps, e.g. where a recorder was
    replaced), but the run's last tick bounds every tick, and the run, DG count and control
    period of the metadata are checked.
    """
    last = None
    if meta.ts and meta.duration is not None:
        last = round(meta.duration / meta.ts)
    return Decoder(meta.run, n_dg=meta.n_dg, ts=meta.ts, last=last, ahead=_NO_WINDOW,
                      behind=_NO_WINDOW)


_NO_WINDOW = 1 << 62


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
) -> Iterator[tuple[Any, Any]]:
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


def package_versions() -> dict[str, str]:
    """Versions of the packages a recording depends on, and of Python.

    >>> "python" in package_versions()
    True
    """
    out = {"python": platform.python_version()}
    for name in ("gridswarm", "eclipse-zenoh", "mcap", "rerun-sdk", "msgspec", "numpy", "scipy"):
        out[name] = _version(name)
    return out


# ---------------------------------------------------------------------------------------------

_MAGIC = b"\x89MCAP0\r\n"


def _version(name: str) -> str:
    try:
        return importlib_metadata.version(name)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if hasattr(value, "__dataclass_fields__"):
        return _plain(asdict(value))
    return value


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    types = {".toml": "application/toml", ".json": "application/json", ".txt": "text/plain"}
    return types.get(suffix, "application/octet-stream")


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
