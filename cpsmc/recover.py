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
import struct
import sys
from pathlib import Path
from typing import Optional

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer


class RecoveryError(ValueError):
    """The file holds nothing that can be recovered; one line for the user."""


def recover(path: str | Path, out: Optional[str | Path] = None) -> tuple[Path, dict]:
    """Write the recovered file; returns (its path, counts of what it holds
    and whether the input was cut short)."""
    path = Path(path)
    if path.is_dir():
        path = path / "run.mcap"
    if not path.is_file():
        raise RecoveryError(f"no MCAP file at {path}")
    out = Path(out) if out else path.with_name(path.stem + ".recovered.mcap")
    if out.resolve() == path.resolve():
        raise RecoveryError("-o: the output must not be the input file")
    counts = {"messages": 0, "channels": 0, "schemas": 0, "metadata": 0, "attachments": 0,
              "truncated": False, "last_log_time_s": None}
    tmp = out.with_name(out.name + ".partial")
    with open(path, "rb") as src, open(tmp, "wb") as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        started = False
        schema_ids: dict[int, int] = {0: 0}
        channel_ids: dict[int, int] = {}
        records = StreamReader(src, skip_magic=False).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
                counts["truncated"] = True  # the torn tail of a killed run
                counts["stopped_at"] = f"{type(exc).__name__}: {exc}"
                break
            if isinstance(record, Header):
                writer.start(profile=record.profile, library=f"{record.library} (recovered)")
                started = True
                continue
            if not started:
                writer.start(profile="", library="cpsmc (recovered)")
                started = True
            if isinstance(record, Schema):
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                counts["schemas"] += 1
            elif isinstance(record, Channel):
                channel_ids[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                    dict(record.metadata))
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
                writer.add_attachment(record.log_time, record.create_time, record.name,
                                      record.media_type, record.data)
                counts["attachments"] += 1
        if not started:
            dst.close()
            tmp.unlink(missing_ok=True)
            raise RecoveryError(f"{path}: not an MCAP file (no header)")
        writer.finish()
    tmp.replace(out)
    return out, counts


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
    tail = "cut short, recovered up to the last flush" if counts["truncated"] else "complete"
    last = counts["last_log_time_s"]
    print(f"recovered: {counts['messages']} messages on {counts['channels']} channels up to "
          f"t = {last if last is None else round(last, 3)} s ({tail}) -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
