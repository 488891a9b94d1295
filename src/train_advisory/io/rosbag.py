"""rosbag2 folders (metadata.yaml v9 + one MCAP file, CDR): the type store for this project's
messages, a crash-safe writer, a sequential MCAP scanner that stops cleanly at a truncated or
damaged tail, and the reindex that makes an unfinished recording readable again. No ROS imports.

What a recording leaves on disk at any moment (:class:`BagWriter`): the MCAP file holds complete
chunks up to the last flush (at least once a second, fsynced), and ``metadata.yaml`` (written at
the start, then atomically rewritten after every flush) counts exactly those messages. After a
SIGKILL or a power loss the MCAP file has no summary and no footer, which readers that seek to
the footer (rosbags, ``mcap``'s seeking reader) refuse; :func:`reindex` (``train-advisory
bag-reindex FOLDER``) scans the records in order, keeps every complete one, writes the MCAP file
again with its summary and rewrites ``metadata.yaml`` from what is there, like ``ros2 bag
reindex``. A write error (a full disk, a file-size limit) stops the recording: the MCAP file is cut
back to the last flush and closed with a footer when there is room for one, and
``metadata.yaml`` says what happened (``custom_data``).
"""

from __future__ import annotations

import contextlib
import os
import struct
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from train_advisory.errors import InputError
from train_advisory.io import atomic, topics
from train_advisory.io.checker import dump_yaml_text, load_yaml_text, read_input
from train_advisory.io.resources import msg_dir

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
LIBRARY = "train_advisory recorder"
STATE_KEY = "train_advisory.recording"   # in metadata.yaml's custom_data: how the recording ended
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_DATA_END = 0x0F
OP_NAMES = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x05: "message", 0x06: "chunk",
            0x07: "message index", 0x08: "chunk index", 0x09: "attachment", 0x0A: "attachment index",
            0x0B: "statistics", 0x0C: "metadata", 0x0D: "metadata index", 0x0E: "summary offset",
            0x0F: "data end"}
# DataEnd (crc 0) and a Footer without a summary (rosbags and mcap then scan the data section)
BARE_END = (bytes([OP_DATA_END]) + struct.pack("<QI", 4, 0) + bytes([OP_FOOTER]) + struct.pack("<QQQI", 20, 0, 0, 0)
            + MAGIC)


def typestore():
    """ROS 2 Jazzy's standard types plus train_advisory_msgs, registered from the .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"train_advisory_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def offered_qos(topic: str, offered: list[topics.QosSpec] | None = None) -> list[dict]:
    """The QoS profiles offered on a topic as rosbag2 v9 writes them (``offered_qos_profiles``):
    ``offered`` (one per publisher, as a recorder saw them), else the topic contract's (a topic
    outside it is a stream). ``ros2 bag play`` then replays latched topics latched."""
    if not offered:
        offered = [topics.BY_NAME[topic].qos if topic in topics.BY_NAME else topics.STREAM_QOS]
    zero = {"sec": 0, "nsec": 0}
    return [{"history": spec.history, "depth": spec.depth, "reliability": spec.reliability,
             "durability": spec.durability, "deadline": dict(zero), "lifespan": dict(zero),
             "liveliness": "automatic", "liveliness_lease_duration": dict(zero),
             "avoid_ros_namespace_conventions": False} for spec in offered]


MAX_PLAYBACK_DEPTH = 1000   # a recorded history depth above this is replayed with this depth


def recorded_qos(profiles) -> topics.QosSpec | None:
    """The QoS to replay a connection with, from its recorded ``offered_qos_profiles`` (rosbags'
    ``Qos`` objects, as ``ros2 bag record`` and this project's writer store them): what ``ros2 bag
    play`` does, so a topic recorded latched is replayed latched. ``None`` when the bag recorded
    none (bags written before QoS was stored) or the profile is not one a publisher can offer
    (unknown policies): the caller falls back to the topic contract. Several publishers: the
    first profile, made transient-local if any of them was (a late subscriber still gets it)."""
    if not isinstance(profiles, (list, tuple)) or not profiles:
        return None
    try:
        first = profiles[0]
        history = first.history.name.lower()
        reliability = first.reliability.name.lower()
        durability = "transient_local" if any(p.durability.name == "TRANSIENT_LOCAL" for p in profiles) \
            else first.durability.name.lower()
        depth = int(first.depth)
    except (AttributeError, TypeError, ValueError, OverflowError):
        return None
    if history == "system_default":
        history = "keep_last"
    if reliability == "system_default":
        reliability = "reliable"
    if durability == "system_default":
        durability = "volatile"
    if history not in ("keep_last", "keep_all") or reliability not in ("reliable", "best_effort") or \
            durability not in ("transient_local", "volatile"):
        return None
    depth = min(max(depth, 1), MAX_PLAYBACK_DEPTH)
    return topics.QosSpec(depth=depth, durability=durability, reliability=reliability, history=history)


# -- metadata.yaml --------------------------------------------------------------------------------
@dataclass
class TopicCount:
    """One connection of a bag, as metadata.yaml lists it."""

    topic: str
    msgtype: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0


def metadata_text(mcap_name: str, connections: list[TopicCount], start_ns: int | None, end_ns: int | None,
                  custom_data: dict[str, str] | None = None) -> str:
    """metadata.yaml (rosbag2 version 9, storage mcap) for one MCAP file."""
    count = sum(c.message_count for c in connections)
    start = int(start_ns) if count and start_ns is not None else 0
    duration = max(0, int(end_ns) - start) if count and end_ns is not None else 0
    doc = {"rosbag2_bagfile_information": {
        "version": 9,
        "storage_identifier": "mcap",
        "relative_file_paths": [mcap_name],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": c.topic, "type": c.msgtype, "serialization_format": c.serialization_format,
                                "offered_qos_profiles": c.offered_qos_profiles,
                                "type_description_hash": c.type_description_hash},
             "message_count": c.message_count}
            for c in connections],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": "jazzy",
    }}
    return dump_yaml_text(doc, default_flow_style=False)


def _read_metadata(folder: Path) -> dict:
    try:
        doc, _ = read_input(folder / "metadata.yaml", "yaml")
        info = doc["rosbag2_bagfile_information"]
        return info if isinstance(info, dict) else {}
    except (InputError, KeyError):
        return {}


# -- writing --------------------------------------------------------------------------------------
class BagWriteError(OSError):
    """Writing the bag failed (a full disk, a file-size limit...); what was flushed before is kept."""


class _Sink:
    """The stream the ``mcap`` writer writes to: bytes are held here until :meth:`BagWriter.flush`
    writes them to the file, so the writer knows exactly what is on disk."""

    def __init__(self) -> None:
        self.written = 0           # bytes on disk
        self.pending = bytearray()

    def write(self, data) -> int:
        self.pending += data
        return len(data)

    def tell(self) -> int:
        return self.written + len(self.pending)

    def flush(self) -> None:       # the mcap writer's flush(); the file is written by BagWriter
        pass


def _free_folder(path: Path, suffix_if_exists: bool) -> Path:
    """Create the bag folder: ``path``, or with ``suffix_if_exists`` the first of ``path_1``,
    ``path_2``... that does not exist yet."""
    path.parent.mkdir(parents=True, exist_ok=True)
    candidates = [path] + ([path.with_name(f"{path.name}_{i}") for i in range(1, 10_000)] if suffix_if_exists
                           else [])
    for candidate in candidates:
        try:
            candidate.mkdir(mode=0o755)
            return candidate
        except FileExistsError:
            continue
    raise FileExistsError(f"{path} exists already, not overwriting (a recording never writes into an existing "
                          f"bag folder)")


class BagWriter:
    """Write raw CDR messages into a new rosbag2 MCAP folder (metadata.yaml version 9, the layout
    ``ros2 bag play`` and rosbags read). Connections are added on first use of a topic.

    Crash-safe: messages are buffered in the current MCAP chunk; :meth:`flush` (called by
    :meth:`write` and :meth:`tick` once ``flush_period_s`` has passed since the last one) closes
    the chunk, writes it out and fsyncs it, then rewrites metadata.yaml atomically with the counts
    of what is on disk. A write error raises :class:`BagWriteError` once and leaves the bag as it
    was at the last flush (see the module docstring); later writes raise it again.
    """

    def __init__(self, path: str | Path, *, flush_period_s: float = 1.0, fsync: bool = True,
                 suffix_if_exists: bool = False, compression: str = "zstd", chunk_size: int = 1024 * 1024,
                 clock: Callable[[], float] = time.monotonic):
        from mcap.writer import CompressionType, Writer

        if not hasattr(Writer, "flush"):
            raise RuntimeError("the recorder needs mcap >= 1.6 (its Writer.flush ends a chunk on demand)")
        self.requested = Path(path)
        self.path = _free_folder(self.requested, suffix_if_exists)
        self.mcap_path = self.path / f"{self.path.name}.mcap"
        self.flush_period_s = float(flush_period_s)
        self.fsync = fsync
        self._clock = clock
        self.store = typestore()
        self.counts: dict[str, int] = {}          # messages taken, per topic
        self.durable_counts: dict[str, int] = {}  # of those, on disk (what metadata.yaml says)
        self.error: str | None = None
        self.closed = False
        self._connections: dict[str, tuple[int, TopicCount]] = {}   # topic -> (channel id, metadata entry)
        self._schemas: dict[str, int] = {}
        self.offered: dict[str, list[topics.QosSpec]] = {}   # topic -> the publishers' QoS (see offer)
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._durable = (0, {}, None, None)       # (offset, counts, start, end) at the last flush
        self._buffered = 0
        self._last_flush = clock()
        self._fd = os.open(self.mcap_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._sink = _Sink()
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}[compression]
        self._writer = Writer(self._sink, chunk_size=chunk_size, compression=kind)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        try:
            self._write_out()
            self._durable = (self._sink.written, {}, None, None)
            self._write_metadata("in progress")
        except OSError as exc:
            self._fail(exc)
            raise BagWriteError(exc.errno, f"{self.path}: cannot start the bag: {exc.strerror or exc}") from exc

    # -- taking messages ----------------------------------------------------------------------------
    def _connection(self, topic: str, msgtype: str) -> int:
        known = self._connections.get(topic)
        if known is not None:
            if known[1].msgtype != msgtype:
                raise ValueError(f"{topic} is recorded as {known[1].msgtype}, not {msgtype}")
            return known[0]
        schema_id = self._schemas.get(msgtype)
        digest = ""
        if schema_id is None:
            try:
                msgdef, _ = self.store.generate_msgdef(msgtype, ros_version=2)
                digest = self.store.hash_rihs01(msgtype)
                encoding = "ros2idl" if msgdef.startswith("=" * 80 + "\nIDL: ") else "ros2msg"
            except Exception:  # noqa: BLE001 - a type this store does not know: recorded without a schema text
                msgdef, encoding = "", ""
            schema_id = self._schemas[msgtype] = self._writer.register_schema(msgtype, encoding, msgdef.encode())
        else:
            digest = next((c.type_description_hash for _, c in self._connections.values() if c.msgtype == msgtype), "")
        qos = offered_qos(topic, self.offered.get(topic))
        channel_id = self._writer.register_channel(topic, "cdr", schema_id,
                                                   {"offered_qos_profiles": dump_yaml_text(qos)})
        self._connections[topic] = (channel_id, TopicCount(topic, msgtype, "cdr", qos, digest))
        return channel_id

    def offer(self, topic: str, profiles: list[topics.QosSpec]) -> None:
        """The QoS the topic's publishers offer (a recorder asks the graph), stored in the bag for
        ``ros2 bag play``; call before the topic's first message. Without it the topic
        contract's QoS is stored."""
        self.offered[topic] = list(profiles)

    def write(self, topic: str, msgtype: str, timestamp_ns: int, data: bytes) -> None:
        """Take one message (log time ``timestamp_ns``); flushes when the flush period has passed."""
        if self.error:
            raise BagWriteError(f"{self.path}: the recording stopped at a write error: {self.error}")
        if self.closed:
            raise ValueError(f"{self.path} is closed")
        channel_id = self._connection(topic, msgtype)
        t = int(timestamp_ns)
        self._writer.add_message(channel_id, log_time=t, data=bytes(data), publish_time=t)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self._start_ns = t if self._start_ns is None else min(self._start_ns, t)
        self._end_ns = t if self._end_ns is None else max(self._end_ns, t)
        self._buffered += 1
        self.tick()

    def tick(self) -> None:
        """Flush if messages are buffered and the flush period has passed (for a timer)."""
        if self._buffered and not self.error and not self.closed and \
                self._clock() - self._last_flush >= self.flush_period_s:
            self.flush()

    # -- to disk ------------------------------------------------------------------------------------
    def _write_out(self) -> None:
        view = memoryview(self._sink.pending)
        done = 0
        try:
            while done < len(view):
                done += os.write(self._fd, view[done:])
        finally:
            view.release()
            self._sink.written += done
            del self._sink.pending[:done]
        if self.fsync:
            os.fsync(self._fd)

    def flush(self) -> None:
        """Close the current chunk, write it and fsync; then rewrite metadata.yaml (atomically)."""
        if self.error or self.closed:
            return
        self._last_flush = self._clock()
        try:
            self._writer.flush()
            self._write_out()
        except OSError as exc:
            self._fail(exc)
            raise BagWriteError(exc.errno, f"{self.path}: write error: {exc.strerror or exc}; the recording "
                                           f"stopped, the bag keeps the {sum(self.durable_counts.values())} "
                                           f"messages written before") from exc
        self._buffered = 0
        self._durable = (self._sink.written, dict(self.counts), self._start_ns, self._end_ns)
        self.durable_counts = dict(self.counts)
        with contextlib.suppress(OSError):   # the old metadata.yaml stays; the next flush tries again
            self._write_metadata("in progress")

    def _write_metadata(self, state: str) -> None:
        offset, counts, start, end = self._durable
        conns = [TopicCount(c.topic, c.msgtype, c.serialization_format, c.offered_qos_profiles,
                            c.type_description_hash, counts.get(c.topic, 0))
                 for _, c in self._connections.values()]
        atomic.write_text(self.path / "metadata.yaml",
                          metadata_text(self.mcap_path.name, conns, start, end, {STATE_KEY: state}))

    def _fail(self, exc: OSError) -> None:
        """Stop at a write error: cut the file back to the last flush, close it with a bare footer if
        there is room, and say so in metadata.yaml. Never raises."""
        self.error = f"{exc.strerror or exc} (errno {exc.errno})" if exc.errno else str(exc)
        offset = self._durable[0]
        self.durable_counts = dict(self._durable[1])
        footer = "not closed: run train-advisory bag-reindex"
        if self._fd >= 0:
            try:
                os.ftruncate(self._fd, offset)
                if os.pwrite(self._fd, BARE_END, offset) != len(BARE_END):
                    raise OSError("short write")
                os.fsync(self._fd)
                footer = "closed with a footer"
            except OSError:
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, offset)
            with contextlib.suppress(OSError):
                os.close(self._fd)
        self._fd = -1
        with contextlib.suppress(OSError):
            self._write_metadata(f"stopped by a write error: {self.error}; the bag holds the messages written "
                                 f"before ({footer})")

    def close(self) -> None:
        """Finish the MCAP file (summary, footer) and write the final metadata.yaml. After a write
        error there is nothing more to do (the bag was closed then)."""
        if self.closed:
            return
        self.closed = True
        if self.error:
            return
        try:
            self._writer.flush()
            self._write_out()
            self._durable = (self._sink.written, dict(self.counts), self._start_ns, self._end_ns)
            self.durable_counts = dict(self.counts)
            self._writer.add_metadata("rosbag2", {"serialized_metadata": "", "ros_distro": "jazzy"})
            self._writer.finish()
            self._write_out()
        except OSError as exc:
            self.closed = False
            self._fail(exc)
            self.closed = True
            raise BagWriteError(exc.errno, f"{self.path}: write error while closing: {exc.strerror or exc}") from exc
        os.close(self._fd)
        self._fd = -1
        self._write_metadata("complete")

    def abandon(self) -> None:
        """Stop without finishing the file, as a crash would (the file is closed as it is on disk)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        self.closed = True

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading in order -----------------------------------------------------------------------------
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


# -- reindex --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReindexReport:
    """What :func:`reindex` found and did."""

    folder: Path
    mcap: Path
    messages: int
    per_topic: dict[str, int]
    repaired: bool           # the MCAP file was written again (it was unfinished or damaged)
    problem: str | None      # why it was (where the scan stopped)
    dropped_bytes: int       # bytes after the last complete record, not kept

    def describe(self) -> str:
        topics_text = ", ".join(f"{t} {n}" for t, n in self.per_topic.items()) or "no topics"
        text = f"{self.folder}: {self.messages} messages ({topics_text})"
        if self.repaired:
            text += (f"; {self.mcap.name} rewritten with its index ({self.problem}; "
                     f"{self.dropped_bytes} bytes after the last complete record dropped)")
        else:
            text += f"; {self.mcap.name} was complete"
        return text + "; metadata.yaml rewritten"


def mcap_file_of(folder: Path) -> Path:
    """The MCAP file of a bag folder (the one metadata.yaml names, else the only one there)."""
    meta = _read_metadata(folder)
    names = [Path(str(n)).name for n in meta.get("relative_file_paths") or []]
    named = [folder / n for n in names if (folder / n).is_file()]
    found = named or sorted(p for p in folder.glob("*.mcap") if not p.name.startswith("."))
    if not found:
        raise InputError(str(folder), None, "no MCAP file in the bag folder")
    if len(found) > 1:
        raise InputError(str(folder), None, f"{len(found)} MCAP files ({', '.join(p.name for p in found)}): "
                                            "reindex handles a bag of one file")
    return found[0]


def reindex(folder: str | Path, *, store=None) -> ReindexReport:
    """Rebuild a bag folder's metadata.yaml from its MCAP file (like ``ros2 bag reindex``); an
    unfinished or damaged MCAP file (no footer: a recorder killed or a machine that lost power) is
    first written again from its complete records, with a summary, so that every reader opens it.
    Raises :class:`InputError` when the folder holds no MCAP file or one that is not MCAP at all.
    Run it on a bag that no recorder is writing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(str(folder), None, "no such bag folder" if not folder.exists() else "not a folder")
    mcap = mcap_file_of(folder)
    store = store or typestore()
    scan = McapScan(mcap)
    counts, start, end = _count(scan.messages())
    if scan.problem == "not an MCAP file (bad magic)":
        raise InputError(str(mcap), None, scan.problem)
    repaired = not (scan.complete and scan.problem is None)
    if repaired:
        scan = _rewrite(mcap)
    connections = []
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        msgtype = schema.name if schema is not None else ""
        qos = ch.metadata.get("offered_qos_profiles", "")
        try:
            qos_list = load_yaml_text(qos) if qos else []
        except InputError:
            qos_list = []
        try:
            digest = store.hash_rihs01(msgtype)
        except Exception:  # noqa: BLE001 - a type the store does not know
            digest = ""
        connections.append(TopicCount(ch.topic, msgtype, ch.message_encoding or "cdr",
                                      qos_list if isinstance(qos_list, list) else [], digest, counts.get(cid, 0)))
    custom = dict(_read_metadata(folder).get("custom_data") or {})
    if repaired:
        custom[STATE_KEY] = f"reindexed: the MCAP file was unfinished or damaged ({scan.problem})"
    atomic.write_text(folder / "metadata.yaml", metadata_text(mcap.name, connections, start, end, custom))
    per_topic: dict[str, int] = {}
    for c in connections:
        per_topic[c.topic] = per_topic.get(c.topic, 0) + c.message_count
    return ReindexReport(folder, mcap, sum(counts.values()), per_topic, repaired,
                         scan.problem if repaired else None, max(0, scan.size - scan.end_offset) if repaired else 0)


def _count(messages) -> tuple[dict[int, int], int | None, int | None]:
    counts: dict[int, int] = {}
    start = end = None
    for msg in messages:
        counts[msg.channel_id] = counts.get(msg.channel_id, 0) + 1
        start = msg.log_time if start is None else min(start, msg.log_time)
        end = msg.log_time if end is None else max(end, msg.log_time)
    return counts, start, end


def _rewrite(mcap: Path) -> McapScan:
    """Write ``mcap`` again (atomically) from its complete records, as a finished, indexed MCAP
    file with the same schemas and channels; returns the scan of the original."""
    from mcap.writer import CompressionType, Writer

    scan = McapScan(mcap)
    with atomic.atomic_path(mcap) as tmp, tmp.open("wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library=LIBRARY + " (reindex)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}

        def channel(old_id: int) -> int:
            if old_id not in channel_ids:
                ch = scan.channels[old_id]
                sid = schema_ids.get(ch.schema_id, 0)
                if not sid and ch.schema_id in scan.schemas:
                    schema = scan.schemas[ch.schema_id]
                    sid = schema_ids[ch.schema_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                channel_ids[old_id] = writer.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
            return channel_ids[old_id]

        for msg in scan.messages():
            writer.add_message(channel(msg.channel_id), log_time=msg.log_time, data=msg.data,
                               publish_time=msg.publish_time, sequence=msg.sequence)
        for old_id in scan.channels:     # channels that got no message keep their place too
            channel(old_id)
        writer.finish()
        out.flush()
    return scan
