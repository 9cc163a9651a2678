"""A strict MCAP checker written from the MCAP specification (mcap.dev/spec) with struct and the
decompressors only: it shares no code with the mcap library the writer uses, so the tests use it
as an independent oracle (pure: no rclpy).

    problems = check_mcap(path)       # [] for a valid file; each problem is one readable line
    python -m tic_recording.mcap_check runs/recordings/*.mcap     # exit 1 if any file has problems

What it checks, in the spirit of `mcap doctor` plus message order:
* magic at both ends, Header first, Footer last, DataEnd between data and summary;
* a Schema before any Channel using it, a Channel before any Message on it;
* log time never decreases in file order (across chunks and inside them);
* each chunk: CRC and uncompressed size; message_start/end_time = min/max of its messages;
  chunks' time ranges do not overlap;
* the MessageIndex records after each chunk: one per channel in it, entries in time order that
  point exactly at that channel's messages (offset and log time);
* the summary: one ChunkIndex per chunk with the right offsets, lengths, times, sizes and message
  index offsets; Statistics counts (messages, per channel, schemas, channels, metadata, chunks)
  and time range; SummaryOffset groups; the data and summary CRCs when they are set.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F


class _Cursor:
    def __init__(self, data: bytes, pos: int = 0):
        self.data, self.pos = data, pos

    def take(self, fmt: str):
        values = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += struct.calcsize("<" + fmt)
        return values if len(values) > 1 else values[0]

    def string(self) -> str:
        n = self.take("I")
        text = self.data[self.pos:self.pos + n].decode()
        self.pos += n
        return text

    def blob(self, length_fmt: str = "I") -> bytes:
        n = self.take(length_fmt)
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out


def _records(data: bytes, start: int, end: int):
    """(offset, opcode, content) of the records in data[start:end]."""
    pos = start
    while pos < end:
        if pos + 9 > end:
            raise ValueError(f"record header cut at offset {pos}")
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > end:
            raise ValueError(f"record at offset {pos} (opcode {opcode:#x}) runs past the end")
        yield pos, opcode, data[pos + 9:pos + 9 + length]
        pos += 9 + length


def _decompress(compression: str, payload: bytes, size: int) -> bytes:
    if compression == "":
        return payload
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(payload)
    raise ValueError(f"unknown compression {compression!r}")


def check_mcap(path: Path | str) -> list[str]:
    data = Path(path).read_bytes()
    problems: list[str] = []
    if not data.startswith(MAGIC) or not data.endswith(MAGIC):
        return ["magic bytes missing at the start or the end"]
    schemas: set[int] = set()
    channels: dict[int, int] = {}
    message_counts: dict[int, int] = {}
    metadata_count = 0
    last_log = None
    chunks: list[dict] = []  # offset, length, start, end, compression, sizes, index offsets
    times: list[int] = []
    summary_records: list[tuple[int, int, bytes]] = []
    in_summary = False
    data_end_offset = None
    footer = None
    try:
        records = list(_records(data, len(MAGIC), len(data) - len(MAGIC)))
    except ValueError as exc:
        return [str(exc)]
    if not records or records[0][1] != HEADER:
        problems.append("the first record is not a Header")
    if not records or records[-1][1] != FOOTER:
        return problems + ["the last record is not a Footer"]

    def message(content: bytes, where: str):
        nonlocal last_log
        cur = _Cursor(content)
        channel_id, _sequence, log_time, _publish_time = cur.take("HIQQ")
        if channel_id not in channels:
            problems.append(f"{where}: message on channel {channel_id} before its Channel record")
        message_counts[channel_id] = message_counts.get(channel_id, 0) + 1
        if last_log is not None and log_time < last_log:
            problems.append(f"{where}: log time goes back {(last_log - log_time) * 1e-9:.6f} s in file order")
        last_log = log_time if last_log is None else max(last_log, log_time)
        times.append(log_time)
        return channel_id, log_time

    def schema_or_channel(opcode: int, content: bytes, where: str):
        cur = _Cursor(content)
        if opcode == SCHEMA:
            schemas.add(cur.take("H"))
        else:
            channel_id, schema_id = cur.take("HH")
            if schema_id != 0 and schema_id not in schemas:
                problems.append(f"{where}: channel {channel_id} before its Schema {schema_id}")
            channels[channel_id] = schema_id

    open_chunk: dict | None = None
    for offset, opcode, content in records[1:-1]:
        where = f"offset {offset}"
        if in_summary:
            summary_records.append((offset, opcode, content))
            continue
        if opcode == DATA_END:
            data_end_offset = offset
            in_summary = True
            crc = struct.unpack_from("<I", content)[0]
            if crc and crc != zlib.crc32(data[:offset]):
                problems.append("DataEnd: data section CRC does not match")
            continue
        if opcode != MESSAGE_INDEX and open_chunk is not None:
            open_chunk = None
        if opcode in (SCHEMA, CHANNEL):
            schema_or_channel(opcode, content, where)
        elif opcode == MESSAGE:
            message(content, where)
        elif opcode == METADATA:
            metadata_count += 1
        elif opcode == CHUNK:
            cur = _Cursor(content)
            start, end, size, crc = cur.take("QQQI")
            compression = cur.string()
            payload = cur.blob("Q")
            inner = _decompress(compression, payload, size)
            if len(inner) != size:
                problems.append(f"chunk at {offset}: uncompressed size {len(inner)} != {size}")
            if crc and crc != zlib.crc32(inner):
                problems.append(f"chunk at {offset}: CRC does not match")
            chunk_messages: dict[int, list[tuple[int, int]]] = {}
            for inner_offset, inner_op, inner_content in _records(inner, 0, len(inner)):
                if inner_op == MESSAGE:
                    channel_id, log_time = message(inner_content, f"chunk at {offset}, record {inner_offset}")
                    chunk_messages.setdefault(channel_id, []).append((log_time, inner_offset))
                elif inner_op in (SCHEMA, CHANNEL):
                    schema_or_channel(inner_op, inner_content, f"chunk at {offset}")
                else:
                    problems.append(f"chunk at {offset}: record opcode {inner_op:#x} not allowed in a chunk")
            logs = [t for entries in chunk_messages.values() for t, _ in entries]
            if logs and (min(logs) != start or max(logs) != end):
                problems.append(f"chunk at {offset}: time range [{start}, {end}] but messages span "
                                f"[{min(logs)}, {max(logs)}]")
            open_chunk = {"offset": offset, "length": 9 + len(content), "start": start, "end": end,
                          "compression": compression, "compressed": len(payload), "size": size,
                          "messages": chunk_messages, "indexes": {}, "index_end": offset + 9 + len(content),
                          "has_messages": bool(logs)}
            chunks.append(open_chunk)
        elif opcode == MESSAGE_INDEX:
            if open_chunk is None:
                problems.append(f"{where}: MessageIndex not after a chunk")
                continue
            cur = _Cursor(content)
            channel_id = cur.take("H")
            n = cur.take("I") // 16
            entries = [cur.take("QQ") for _ in range(n)]
            if entries != sorted(entries):
                problems.append(f"{where}: message index of channel {channel_id} not in time order")
            expected = sorted(open_chunk["messages"].get(channel_id, []))
            if sorted(entries) != expected:
                problems.append(f"{where}: message index of channel {channel_id} does not point at its messages")
            open_chunk["indexes"][channel_id] = offset
            open_chunk["index_end"] = offset + 9 + len(content)
    for chunk in chunks:
        missing = set(chunk["messages"]) - set(chunk["indexes"])
        if missing:
            problems.append(f"chunk at {chunk['offset']}: no message index for channels {sorted(missing)}")
    ranges = [(c["start"], c["end"]) for c in chunks if c["has_messages"]]
    for (s0, e0), (s1, e1) in zip(ranges, ranges[1:], strict=False):
        if s1 < e0:
            problems.append(f"chunk time ranges overlap: [{s0}, {e0}] then [{s1}, {e1}]")
    if data_end_offset is None:
        return problems + ["no DataEnd record"]

    # Summary section.
    footer = _Cursor(records[-1][2]).take("QQI")
    summary_start, summary_offset_start, summary_crc = footer
    if summary_records and summary_start != summary_records[0][0]:
        problems.append(f"Footer.summary_start {summary_start} != first summary record {summary_records[0][0]}")
    if summary_crc and summary_start:
        footer_offset = records[-1][0]
        if zlib.crc32(data[summary_start:footer_offset + 9 + 16]) != summary_crc:
            problems.append("Footer: summary CRC does not match")
    chunk_indexes = []
    statistics = None
    groups: dict[int, list[int]] = {}
    offsets = []
    for offset, opcode, content in summary_records:
        groups.setdefault(opcode, []).append(offset)
        cur = _Cursor(content)
        if opcode == CHUNK_INDEX:
            start, end, chunk_offset, chunk_length = cur.take("QQQQ")
            raw = cur.blob("I")
            index_offsets = dict(struct.iter_unpack("<HQ", raw))
            index_length = cur.take("Q")
            compression = cur.string()
            compressed, size = cur.take("QQ")
            chunk_indexes.append((start, end, chunk_offset, chunk_length, index_offsets, index_length,
                                  compression, compressed, size))
        elif opcode == STATISTICS:
            statistics = cur.take("QHIIIIQQ"), dict(struct.iter_unpack("<HQ", cur.blob("I")))
        elif opcode == SUMMARY_OFFSET:
            offsets.append(cur.take("BQQ"))
    if len(chunk_indexes) != len(chunks):
        problems.append(f"{len(chunk_indexes)} chunk indexes for {len(chunks)} chunks")
    for chunk, index in zip(chunks, chunk_indexes, strict=False):
        start, end, chunk_offset, chunk_length, index_offsets, index_length, compression, compressed, size = index
        expected = (chunk["start"], chunk["end"], chunk["offset"], chunk["length"], chunk["indexes"],
                    chunk["index_end"] - chunk["offset"] - chunk["length"], chunk["compression"],
                    chunk["compressed"], chunk["size"])
        if index != expected:
            problems.append(f"chunk index for the chunk at {chunk['offset']} does not match it: {index} != {expected}")
    if statistics is None:
        problems.append("no Statistics record in the summary")
    else:
        (count, schema_count, channel_count, _attachments, meta, chunk_count, first, last), per_channel = statistics
        if count != sum(message_counts.values()):
            problems.append(f"Statistics.message_count {count} != {sum(message_counts.values())} messages")
        if {c: n for c, n in per_channel.items() if n} != message_counts:
            problems.append(f"Statistics.channel_message_counts {per_channel} != {message_counts}")
        if (schema_count, channel_count, meta, chunk_count) != (len(schemas), len(channels), metadata_count,
                                                                 len(chunks)):
            problems.append(f"Statistics counts (schemas, channels, metadata, chunks) "
                            f"{(schema_count, channel_count, meta, chunk_count)} != "
                            f"{(len(schemas), len(channels), metadata_count, len(chunks))}")
        if times and (first, last) != (min(times), max(times)):
            problems.append(f"Statistics time range [{first}, {last}] != [{min(times)}, {max(times)}]")
    for opcode, group_start, group_length in offsets:
        members = groups.get(opcode, [])
        if not members and group_length == 0:
            continue  # an empty group (e.g. no attachments) written by the writer anyway
        if not members or members[0] != group_start:
            problems.append(f"SummaryOffset for opcode {opcode:#x} points at {group_start}, not at its group")
        elif group_length <= 0:
            problems.append(f"SummaryOffset for opcode {opcode:#x} has length {group_length}")
    if offsets and summary_offset_start != groups.get(SUMMARY_OFFSET, [0])[0]:
        problems.append("Footer.summary_offset_start does not point at the SummaryOffset records")
    return problems


def main(argv: list[str] | None = None) -> int:
    import sys

    paths = sys.argv[1:] if argv is None else argv
    if not paths:
        print("usage: python -m tic_recording.mcap_check FILE.mcap [...]", file=sys.stderr)
        return 2
    bad = 0
    for path in paths:
        try:
            problems = check_mcap(path)
        except (OSError, ValueError, struct.error) as exc:
            problems = [f"cannot be checked: {exc}"]
        bad += bool(problems)
        print(f"{path}: " + ("ok" if not problems else f"{len(problems)} problem(s)"))
        for problem in problems[:20]:
            print(f"  {problem}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
