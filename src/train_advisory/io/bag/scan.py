"""The sequential MCAP scanner: an MCAP file read record by record from the start, without its
summary or footer, so that an unfinished recording reads too; it stops cleanly at a truncated or
damaged tail. The record opcodes and the magic are here, the one place that reads the format.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_DATA_END = 0x0F
OP_NAMES = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x05: "message", 0x06: "chunk",
            0x07: "message index", 0x08: "chunk index", 0x09: "attachment", 0x0A: "attachment index",
            0x0B: "statistics", 0x0C: "metadata", 0x0D: "metadata index", 0x0E: "summary offset",
            0x0F: "data end"}


class McapSchema(NamedTuple):
    id: int
    name: str
    encoding: str
    data: bytes


class McapChannel(NamedTuple):
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict


class McapMessage(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


class _Bad(Exception):
    """A record that cannot be parsed."""


def _string(body: bytes, at: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, at)
    end = at + 4 + n
    if end > len(body):
        raise _Bad("string runs past its record")
    return bytes(body[at + 4:end]).decode(), end


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """A chunk's records, uncompressed (by the ``mcap`` library's own chunk reader)."""
    if compression not in ("", "zstd", "lz4"):
        raise _Bad(f"unknown chunk compression {compression!r}")
    from mcap.records import Chunk
    from mcap.stream_reader import get_chunk_data_stream

    stream, length = get_chunk_data_stream(Chunk(compression=compression, data=bytes(data), message_start_time=0,
                                                 message_end_time=0, uncompressed_crc=0, uncompressed_size=size))
    return stream.read(length)


class McapScan:
    """An MCAP file read record by record from the start, without its summary or footer (so an
    unfinished file reads too): every complete record counts, and the scan stops at the first
    truncated or damaged one. A chunk counts only whole (its CRC checked when it has one).

    Iterate :meth:`messages` once; afterwards ``schemas``, ``channels``, ``problem`` (why the scan
    stopped early: None when the data section ended normally), ``complete`` (the data section
    ended and the file has a valid footer) and ``end_offset`` (where the good records end)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.schemas: dict[int, McapSchema] = {}
        self.channels: dict[int, McapChannel] = {}
        self.problem: str | None = None
        self.complete = False
        self.has_header = False
        self.end_offset = 0
        self.size = 0
        self.message_count = 0

    def _record(self, op: int, body: bytes, out: list) -> None:
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", body, 0)
            name, at = _string(body, 2)
            encoding, at = _string(body, at)
            (n,) = struct.unpack_from("<I", body, at)
            if at + 4 + n > len(body):
                raise _Bad("schema data runs past its record")
            self.schemas[sid] = McapSchema(sid, name, encoding, bytes(body[at + 4:at + 4 + n]))
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, at = _string(body, 4)
            encoding, at = _string(body, at)
            (n,) = struct.unpack_from("<I", body, at)
            at += 4
            end, meta = at + n, {}
            while at < end:
                key, at = _string(body, at)
                value, at = _string(body, at)
                meta[key] = value
            self.channels[cid] = McapChannel(cid, sid, topic, encoding, meta)
        elif op == OP_MESSAGE:
            cid, seq, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
            out.append(McapMessage(cid, seq, log_time, publish_time, bytes(body[22:])))
        elif op == OP_CHUNK:
            _, _, size, crc = struct.unpack_from("<QQQI", body, 0)
            compression, at = _string(body, 28)
            (n,) = struct.unpack_from("<Q", body, at)
            at += 8
            if at + n > len(body):
                raise _Bad("chunk data runs past its record")
            raw = _decompress(compression, body[at:at + n], size)
            if len(raw) != size:
                raise _Bad(f"chunk holds {len(raw)} bytes, not the {size} it says")
            if crc and zlib.crc32(raw) != crc:
                raise _Bad("chunk CRC mismatch")
            inner, pos = [], 0
            while pos < len(raw):
                if pos + 9 > len(raw):
                    raise _Bad("truncated record inside a chunk")
                sub_op = raw[pos]
                (sub_len,) = struct.unpack_from("<Q", raw, pos + 1)
                if pos + 9 + sub_len > len(raw):
                    raise _Bad("record runs past its chunk")
                if sub_op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                    self._record(sub_op, raw[pos + 9:pos + 9 + sub_len], inner)
                pos += 9 + sub_len
            out.extend(inner)

    def messages(self) -> Iterator[McapMessage]:
        """The messages of every complete record, in file order (messages of unknown channels skipped)."""
        with self.path.open("rb") as f:
            buf = f.read()
        self.size = size = len(buf)
        if size < len(MAGIC):
            self.problem = "empty file" if size == 0 else f"truncated in the MCAP magic ({size} bytes)"
            return
        if buf[:8] != MAGIC:
            self.problem = "not an MCAP file (bad magic)"
            return
        pos = self.end_offset = len(MAGIC)
        data_end = False
        while True:
            if pos == size:
                self.problem = "the file ends without a data end record (unfinished recording?)"
                break
            if pos + 9 > size:
                self.problem = f"truncated record header at byte {pos} (file of {size} bytes)"
                break
            op = buf[pos]
            (length,) = struct.unpack_from("<Q", buf, pos + 1)
            name = OP_NAMES.get(op, f"opcode 0x{op:02x}")
            if pos + 9 + length > size:
                self.problem = (f"truncated {name} record at byte {pos}: {size - pos - 9} of its {length} bytes "
                                f"are there")
                break
            body = memoryview(buf)[pos + 9:pos + 9 + length]
            out: list[McapMessage] = []
            try:
                if op == OP_HEADER:
                    _string(body, 0)     # the profile
                    self.has_header = True
                else:
                    self._record(op, body, out)
            except (_Bad, struct.error, UnicodeDecodeError, ValueError, RuntimeError, MemoryError) as exc:
                self.problem = f"damaged {name} record at byte {pos}: {exc}"
                break
            except Exception as exc:  # noqa: BLE001 - decompressors raise their own kinds on bad data
                self.problem = f"damaged {name} record at byte {pos}: {type(exc).__name__}: {exc}"
                break
            pos += 9 + length
            self.end_offset = pos
            for msg in out:
                if msg.channel_id in self.channels:
                    self.message_count += 1
                    yield msg
            if op == OP_DATA_END:
                data_end = True
                break
            if op == OP_FOOTER:   # a footer without a data end record: the data section ended here
                data_end = True
                break
        self.complete = data_end and size >= 37 + len(MAGIC) and buf[-8:] == MAGIC and \
            buf[-37:-28] == bytes([OP_FOOTER]) + struct.pack("<Q", 20)
        if data_end and not self.complete:
            self.problem = "the summary or the footer is damaged"
