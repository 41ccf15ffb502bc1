"""Recover an unfinalised ``run.mcap`` (a run killed with SIGKILL, a power cut)
into a finalised one.

    python -m cpsmc.recover RUN_DIR_OR_MCAP [-o recovered.mcap]

The recorder flushes a complete, compressed chunk at least every simulated
second (and every segment of a HIL run), so a killed run leaves a file whose
records are whole up to the last flush and torn after it. This reads the
records in order until the first torn one, and writes them again, schemas,
channels, metadata, attachments and messages, with a summary and an index,
so that any MCAP reader (Foxglove included) opens it. The original file is
never modified; the default output is ``<name>.recovered.mcap`` beside it.
"""

from __future__ import annotations

import argparse
import io
import struct
import sys
import zlib
from pathlib import Path
from typing import Optional

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, Chunk, Header, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer


class RecoveryError(ValueError):
    """The file holds nothing that can be recovered; one line for the user."""


def _chunk_records(chunk: Chunk):
    """The records inside a chunk, or raise ValueError if it is damaged
    (cannot be decompressed, or its CRC does not match)."""
    if chunk.compression == "zstd":
        import zstandard

        try:
            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"cannot decompress ({exc})") from None
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"compression {chunk.compression!r} is not supported here")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("CRC mismatch")
    out = []
    stream = io.BytesIO(data)
    records = StreamReader(stream, skip_magic=True).records
    while True:
        try:
            out.append(next(records))
        except (StopIteration, EndOfFile):
            if stream.tell() < len(data):
                raise ValueError(f"a torn record at byte {stream.tell()} of {len(data)}") from None
            return out


def recover(path: str | Path, out: Optional[str | Path] = None) -> tuple[Path, dict]:
    """Write the recovered file; returns (its path, counts of what it holds,
    whether the input was cut short, and what damaged chunks lost).

    Every chunk's CRC is checked: a damaged chunk is skipped and its messages
    (counted from the message index that follows it) are reported as lost."""
    path = Path(path)
    if path.is_dir():
        path = path / "run.mcap"
    if not path.is_file():
        raise RecoveryError(f"no MCAP file at {path}")
    out = Path(out) if out else path.with_name(path.stem + ".recovered.mcap")
    if out.is_dir():  # -o DIR: the recovered file goes into it
        out = out / (path.stem + ".recovered.mcap")
    if out.resolve() == path.resolve():
        raise RecoveryError("-o: the output must not be the input file")
    counts = {"messages": 0, "channels": 0, "schemas": 0, "metadata": 0, "attachments": 0,
              "truncated": False, "last_log_time_s": None, "damaged_chunks": 0, "messages_lost": 0}
    tmp = out.with_name(out.name + ".partial")
    try:
        _copy(path, tmp, counts)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)  # never a half-written file left behind
    return out, counts


def records(src, counts: dict):
    """Every whole record of an MCAP stream in file order, chunks opened: a
    damaged chunk (CRC mismatch, undecompressable, torn inside) is skipped and
    counted (``damaged_chunks``, ``messages_lost`` from its message index,
    ``damage``), a torn tail ends the stream (``truncated``, ``stopped_at``)."""
    counts.setdefault("damaged_chunks", 0)
    counts.setdefault("messages_lost", 0)
    counts.setdefault("truncated", False)
    stream = StreamReader(src, skip_magic=False, emit_chunks=True).records
    after_damaged = False
    while True:
        try:
            record = next(stream)
        except StopIteration:
            return
        except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
            counts["truncated"] = True  # the torn tail of a killed run (or a damaged record)
            counts["stopped_at"] = f"{type(exc).__name__}: {exc}"
            return
        if isinstance(record, Chunk):
            try:
                inner = _chunk_records(record)
            except Exception as exc:
                counts["damaged_chunks"] += 1
                counts.setdefault("damage", []).append(f"chunk at t = {record.message_start_time / 1e9:.3f}"
                                                       f"-{record.message_end_time / 1e9:.3f} s: {exc}")
                after_damaged = True
                continue
            after_damaged = False
            yield from inner
        elif isinstance(record, MessageIndex):
            if after_damaged:  # the index of the damaged chunk: what it held
                counts["messages_lost"] += len(record.records)
        else:
            after_damaged = False
            yield record


def _copy(path: Path, tmp: Path, counts: dict) -> None:
    with open(path, "rb") as src, open(tmp, "wb") as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        state = {"started": False, "schemas": {0: 0}, "channels": {}, "pending": summary_records(src)}
        src.seek(0)
        for record in records(src, counts):
            _write(writer, record, state, counts)
        if not state["started"]:
            dst.close()
            raise RecoveryError(f"{path}: not an MCAP file (no header)")
        writer.finish()


def summary_records(src) -> list:
    """The schemas and channels of a finalised file's summary ([] for a torn file)."""
    from mcap.reader import make_reader

    try:
        summary = make_reader(src).get_summary()
    except Exception:  # no summary: a killed run
        return []
    if summary is None:
        return []
    return [*summary.schemas.values(), *summary.channels.values()]


def _write(writer: Writer, record, state: dict, counts: dict) -> None:
    """Copy one record into the new file (ids renumbered as the writer assigns them)."""
    if isinstance(record, Header):
        if not state["started"]:
            writer.start(profile=record.profile, library=f"{record.library} (recovered)")
            state["started"] = True
        return
    if not state["started"]:
        writer.start(profile="", library="cpsmc (recovered)")
        state["started"] = True
    schema_ids, channel_ids = state["schemas"], state["channels"]
    if state["pending"]:  # a finalised file's schemas and channels, in case their chunk is damaged
        pending, state["pending"] = state["pending"], []
        for rec in pending:
            _write(writer, rec, state, counts)
    if isinstance(record, (Schema, Channel)) and record.id in (schema_ids if isinstance(record, Schema)
                                                                else channel_ids):
        return  # already known (the summary repeats them)
    if isinstance(record, Schema):
        schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        counts["schemas"] += 1
    elif isinstance(record, Channel):
        channel_ids[record.id] = writer.register_channel(
            record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), dict(record.metadata))
        counts["channels"] += 1
    elif isinstance(record, Message) and record.channel_id in channel_ids:
        writer.add_message(channel_ids[record.channel_id], record.log_time, record.data,
                           record.publish_time, record.sequence)
        counts["messages"] += 1
        counts["last_log_time_s"] = record.log_time / 1e9
    elif isinstance(record, Metadata):
        writer.add_metadata(record.name, dict(record.metadata))
        counts["metadata"] += 1
    elif isinstance(record, Attachment):
        writer.add_attachment(record.log_time, record.create_time, record.name, record.media_type, record.data)
        counts["attachments"] += 1


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cpsmc.recover", description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a run directory (with run.mcap) or an .mcap file")
    parser.add_argument("-o", "--out", help="output file (default: <name>.recovered.mcap)")
    args = parser.parse_args(argv)
    try:
        out, counts = recover(args.run, args.out)
    except (RecoveryError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    parts = []
    if counts["damaged_chunks"]:
        parts.append(f"{counts['damaged_chunks']} damaged chunk(s) skipped, {counts['messages_lost']} "
                     f"messages lost: {'; '.join(counts['damage'][:3])}")
    if counts["truncated"]:
        parts.append("cut short, recovered up to the last whole record")
    tail = "; ".join(parts) or "complete, every chunk's CRC checked"
    last = counts["last_log_time_s"]
    print(f"recovered: {counts['messages']} messages on {counts['channels']} channels up to "
          f"t = {last if last is None else round(last, 3)} s ({tail}) -> {out}")
    return 0
