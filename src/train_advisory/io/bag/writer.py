"""The crash-safe bag writer: raw CDR messages into a new rosbag2 MCAP folder.

What a recording leaves on disk at any moment (:class:`BagWriter`): the MCAP file holds complete
chunks up to the last flush (at least once a second, fsynced), and ``metadata.yaml`` (written at
the start, then atomically rewritten after every flush) counts exactly those messages. After a
SIGKILL or a power loss the MCAP file has no summary and no footer, which readers that seek to
the footer (rosbags, ``mcap``'s seeking reader) refuse; :func:`~train_advisory.io.bag.salvage.reindex`
makes it readable again. A write error (a full disk, a file-size limit) stops the recording: the
MCAP file is cut back to the last flush and closed with a footer when there is room for one, and
``metadata.yaml`` says what happened (``custom_data``).
"""

from __future__ import annotations

import contextlib
import os
import struct
import time
from collections.abc import Callable
from pathlib import Path

from train_advisory.io import atomic, topics
from train_advisory.io.bag.metadata import STATE_KEY, TopicCount, metadata_text, offered_qos, typestore
from train_advisory.io.bag.scan import MAGIC, OP_DATA_END, OP_FOOTER
from train_advisory.io.checker import dump_yaml_text

PROFILE = "ros2"
LIBRARY = "train_advisory recorder"
# DataEnd (crc 0) and a Footer without a summary (rosbags and mcap then scan the data section)
BARE_END = (bytes([OP_DATA_END]) + struct.pack("<QI", 4, 0) + bytes([OP_FOOTER]) + struct.pack("<QQQI", 20, 0, 0, 0)
            + MAGIC)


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

