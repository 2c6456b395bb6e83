"""The MCAP writer's fast path for messages: records packed in one call into the open chunk.

:class:`gridswarm.recording.mcap.writer.McapRecording` writes every message through
:class:`FastMessages` when the installed ``mcap`` package has the internals it relies on (else
through the writer's own ``add_message``); the file is byte for byte what the writer would produce.
"""

from __future__ import annotations

import io
import struct
from collections import Counter
from typing import Any

__all__ = ["FastMessages"]


class FastMessages:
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
        self._n = 0  # messages since the last sync: those of the open chunk

    @classmethod
    def attach(cls, writer: Any, chunk_size: int) -> FastMessages | None:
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
        self._n += 1
        if buf.tell() > self.chunk_size:
            self.sync()
            self.writer.flush()

    def sync(self) -> None:
        """Add the messages written since the last call to the writer's statistics.

        Called before every close of a chunk, so those are the open chunk's messages and their
        time range is the chunk builder's.
        """
        if not self._n:
            return
        st, b = self.stats, self.builder
        if st.message_count == 0:
            st.message_start_time, st.message_end_time = b.message_start_time, b.message_end_time
        else:
            st.message_start_time = min(st.message_start_time, b.message_start_time)
            st.message_end_time = max(st.message_end_time, b.message_end_time)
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
