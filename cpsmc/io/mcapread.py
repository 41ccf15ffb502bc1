"""Fast read-back of the JSON messages of a finalised ``run.mcap``.

mcap's reader parses every record in Python, the slow part of a report that
reads every job's log back. Here each chunk (located through the
summary's chunk index) is decompressed once and its Message records are
scanned by a compiled loop that gathers the payloads of the wanted channels
into one JSON array, parsed by a single ``json.loads``. A file without a
summary (a crashed run) returns None: callers fall back to mcap's reader,
which reads whatever a truncated file holds.

Message record layout (MCAP spec): opcode 0x05, u64 length, then channel id
u16, sequence u32, log time u64, publish time u64, and the payload.
"""

from __future__ import annotations

import zlib

import json
from pathlib import Path
from typing import Optional

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from numba import njit

OP_MESSAGE = 0x05
HEADER = 1 + 8          # opcode + record length
MESSAGE_FIXED = 2 + 4 + 8 + 8


@njit(cache=True)
def _gather(buf, channel, out, pos, count, seen, stride):
    """Append the payloads of every ``stride``-th message of ``channel`` in
    ``buf`` (counting from ``seen`` messages of it before this chunk) to
    ``out`` at ``pos``, comma-separated. Returns (new pos, new count, new seen)."""
    i = 0
    n = buf.shape[0]
    while i + HEADER <= n:
        op = buf[i]
        length = 0
        for b in range(8):
            length |= np.int64(buf[i + 1 + b]) << (8 * b)
        start = i + HEADER
        if op == OP_MESSAGE and length >= MESSAGE_FIXED:
            cid = np.int64(buf[start]) | (np.int64(buf[start + 1]) << 8)
            if cid == channel:
                if seen % stride == 0:
                    if count > 0:
                        out[pos] = 44  # ","
                        pos += 1
                    size = length - MESSAGE_FIXED
                    out[pos:pos + size] = buf[start + MESSAGE_FIXED:start + length]
                    pos += size
                    count += 1
                seen += 1
        i = start + length
    return pos, count, seen


def read_json_topics(path: str | Path, topics: list[str],
                     max_messages: Optional[int] = None) -> Optional[dict[str, list[dict]]]:
    """topic → its decoded messages in file order, or None if the file has no
    summary. ``max_messages``: at most about that many per topic, evenly
    spaced (every k-th; the first always), for a figure that cannot show more."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:
            return None
        if summary is None or not summary.chunk_indexes:
            return None
        ids = {c.topic: c.id for c in summary.channels.values() if c.topic in topics}
        chunks = []
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(index.chunk_start_offset + HEADER)
            chunk = Chunk.read(ReadDataStream(f))
            if chunk.compression == "zstd":
                data = zstandard.ZstdDecompressor().decompress(chunk.data,
                                                              max_output_size=chunk.uncompressed_size)
            elif chunk.compression == "":
                data = chunk.data
            else:
                return None  # lz4 and others: mcap's reader handles them
            if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
                return None  # a damaged chunk: the record-by-record reader skips it
            chunks.append(np.frombuffer(data, dtype=np.uint8))
    out: dict[str, list[dict]] = {}
    for topic in topics:
        if topic not in ids:
            out[topic] = []
            continue
        total = summary.statistics.channel_message_counts.get(ids[topic], 0) if summary.statistics else 0
        stride = max(1, -(-total // max_messages)) if (max_messages and total) else 1
        buf = np.empty(sum(len(c) for c in chunks) + 2, dtype=np.uint8)
        pos, count, seen = 0, 0, 0
        for c in chunks:
            pos, count, seen = _gather(c, ids[topic], buf, pos, count, seen, stride)
        out[topic] = json.loads(b"[" + buf[:pos].tobytes() + b"]") if count else []
    return out
