"""MCAP files of a run: the file format, its run metadata and its writer.

The MCAP is the record of a run; everything else (the ``.rrd``, the report, the plots) is derived
from it, by the modules that own those (:mod:`gridswarm.experiment.metrics`,
:mod:`gridswarm.recording.rrd.writer`, :mod:`gridswarm.experiment.message_counts`), through the
reader of :mod:`gridswarm.recording.mcap.reader`. Layout of a file written by
:class:`McapRecording`:

- one channel per Zenoh key, its topic the key without the run's prefix (``plant/dg3/state``
  for ``gs/<run>/plant/dg3/state``, :func:`bus.keys.topic`), so two runs have the same topics
  and a viewer layout fits every run; the readers give back the whole key
  (:func:`bus.keys.topic_key`, the run id from the metadata). Message encoding ``json``, with
  the ``jsonschema`` schema of the key's message type (``gridswarm.State`` ...), the pairing
  Foxglove reads; a payload that does not decode as its key's type is still kept, on a second
  channel of the same topic without a schema (channel metadata ``invalid = true``);
- ``log_time`` = when the recorder received the sample (read as it leaves its subscriber's queue),
  ``publish_time`` = the sample's Zenoh timestamp, both integer nanoseconds since the Unix
  epoch; ``sequence`` counts per channel;
- a metadata record ``gridswarm`` with the run (:class:`RunMetadata`: scenario, seed, pins,
  graph, droop coefficients, package versions ...), and at a clean finish a second one,
  ``gridswarm.recorder``, with the writer's counters (so a file without it was not finished);
- the scenario file as an attachment;
- zstd chunks, closed at least every ``flush_s`` seconds (default 1 s) and flushed to the OS, so
  a writer killed without warning loses at most about that much (``gridswarm recover``).

:func:`file_decoder` is the decoder a recording is read with (the run's checks, no tick window).

Examples
--------
>>> import tempfile, pathlib
>>> from bus import keys, messages as m
>>> from gridswarm.recording.mcap.reader import iter_messages, read_metadata
>>> meta = RunMetadata(run="r1", n_dg=1, pins=(1,), mp=(9.4e-5,))
>>> with tempfile.TemporaryDirectory() as tmp:
...     path = pathlib.Path(tmp) / "run.mcap"
...     with McapRecording(path, meta) as rec:
...         for k in range(3):
...             s = m.State(run="r1", tick=k, t=k * 1e-3, sender="plant/main", dg=1,
...                         v_od=380.0, v_oq=0.0, omega=314.0, p=1e3, q=0.0, i_od=1.0, i_oq=0.0)
...             _ = rec.write(keys.state("r1", 1), m.encode(s), log_time=k, publish_time=k)
...     read_metadata(path).pins
...     [r.msg.tick for r in iter_messages(path)]
(1,)
[0, 1, 2]
"""

from __future__ import annotations

import io
import json
import logging
import os
import platform
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import replace
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from bus import keys
from bus import messages as bm
from bus.decoder import Decoder
from gridswarm.exceptions import RecordingError
from gridswarm.experiment.run_metadata import RunMetadata
from gridswarm.recording.mcap.chunk_writer import FastMessages

if TYPE_CHECKING:
    pass

__all__ = [
    "MESSAGE_ENCODING",
    "METADATA_NAME",
    "RECORDER_METADATA_NAME",
    "SCHEMA_ENCODING",
    "McapRecording",
    "RunMetadata",
    "file_decoder",
    "package_versions",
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
        Overwrite an existing file (otherwise :class:`~gridswarm.exceptions.RecordingError`).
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
        self._fast: FastMessages | None = None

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
            self._fast = FastMessages.attach(self._writer, self.chunk_size)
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

    def declare(self, key: str) -> None:
        """Register ``key``'s channel now, before (or without) its first message."""
        if self._writer is None:
            raise RecordingError(f"{self.path}: recording is not open")
        if key not in self._channels:
            self._new_channel(key)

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

def _version(name: str) -> str:
    try:
        return importlib_metadata.version(name)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    types = {".toml": "application/toml", ".json": "application/json", ".txt": "text/plain"}
    return types.get(suffix, "application/octet-stream")

