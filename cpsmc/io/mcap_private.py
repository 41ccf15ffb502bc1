"""The one use of mcap's private writer state, isolated here.

:class:`BatchWriter` appends a whole block of pre-encoded messages of one
channel to the open chunk at once: mcap's public ``Writer.add_message`` takes
one call per message, and no public call takes a block. The block append
fills the chunk builder, message index and statistics that ``add_message``
fills, which are private attributes of mcap 1.x's Writer. Whether the
installed mcap has them is checked once, at import, on a throwaway writer in
memory (:func:`_has_writer_internals`); without them every record goes
through the public ``add_message``: the same file, slower.
``benchmarks/bench_table1.py`` prints what the block append saves against the
public path (it stays only while that pays); ``tests/test_recorder.py`` reads
back files written on both paths.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer


class PackedMessageIndex(MessageIndex):
    """A MessageIndex that writes its (log time, offset) pairs in one packed
    block instead of two small writes per message (same bytes on disk)."""

    def write(self, stream) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.records) * 16)
        stream.write(np.asarray(self.records, dtype="<u8").reshape(-1).tobytes())
        stream.finish_record()


#: The private parts of mcap's Writer (1.x) that :meth:`BatchWriter.add_records` fills.
_WRITER_INTERNALS = ("_Writer__statistics", "_Writer__chunk_builder", "_Writer__maybe_finalize_chunk")
_BUILDER_INTERNALS = ("record_writer", "message_indices", "num_messages", "message_start_time", "message_end_time")
_STATISTICS_FIELDS = ("channel_message_counts", "message_count", "message_start_time", "message_end_time")
_INDEX_FIELDS = ("channel_id", "records")  # of mcap.records.MessageIndex, which PackedMessageIndex fills


def _has_writer_internals() -> bool:
    """Whether the installed mcap's Writer has what the fast path fills (checked
    once, on a throwaway writer in memory); if not, the public path is used."""
    import io

    try:
        probe = Writer(io.BytesIO(), compression=CompressionType.NONE)
        probe.start()
        builder = getattr(probe, "_Writer__chunk_builder", None)
        stats = getattr(probe, "_Writer__statistics", None)
        return (all(hasattr(probe, name) for name in _WRITER_INTERNALS)
                and builder is not None and all(hasattr(builder, name) for name in _BUILDER_INTERNALS)
                and hasattr(builder.record_writer, "count") and hasattr(builder.message_indices, "get")
                and all(hasattr(stats, name) for name in _STATISTICS_FIELDS)
                and set(_INDEX_FIELDS) <= {f.name for f in dataclasses.fields(MessageIndex)})
    except Exception:
        return False


class BatchWriter(Writer):
    """mcap's Writer plus :meth:`add_records`, which appends a whole block of
    pre-encoded messages of one channel to the open chunk at once (much
    faster than one ``add_message`` call each). See the module's docstring
    for the private state it fills and why."""

    #: Whether the fast path is used (set below, at import; a test sets False).
    fast: bool = False

    def add_records(self, channel_id: int, blob: bytes, log_times: np.ndarray,
                    offsets: np.ndarray) -> None:
        """Append pre-encoded Message records (``blob``, record i at byte
        ``offsets[i]``, log times ``log_times``) of one channel to the open chunk."""
        if not self.fast:
            self._add_records_one_by_one(blob, offsets)
            return
        stats = self._Writer__statistics
        builder = self._Writer__chunk_builder
        records = builder.record_writer
        n = len(log_times)
        if n == 0:
            return
        base = records.count
        records.write(blob)
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = PackedMessageIndex(channel_id=channel_id,
                                                                             records=[])
        index.records.extend(zip(log_times.tolist(), (offsets + base).tolist()))
        t_min, t_max = int(log_times.min()), int(log_times.max())
        if builder.num_messages == 0:
            builder.message_start_time = t_min
        builder.message_start_time = min(builder.message_start_time, t_min)
        builder.message_end_time = max(builder.message_end_time, t_max)
        builder.num_messages += n
        if stats.message_count == 0:
            stats.message_start_time = t_min
        stats.message_start_time = min(stats.message_start_time, t_min)
        stats.message_end_time = max(stats.message_end_time, t_max)
        stats.channel_message_counts[channel_id] += n
        stats.message_count += n
        self._Writer__maybe_finalize_chunk()

    def _add_records_one_by_one(self, blob: bytes, offsets: np.ndarray) -> None:
        """The public path: each Message record (opcode, length, channel id,
        sequence, log time, publish time, data) parsed and added with ``add_message``."""
        for start in offsets.tolist():
            (length,) = struct.unpack_from("<Q", blob, start + 1)
            channel, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", blob, start + 9)
            self.add_message(channel, log_time, bytes(blob[start + 31:start + 9 + length]), publish_time, sequence)


BatchWriter.fast = _has_writer_internals()
