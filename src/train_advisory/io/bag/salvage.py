"""The reindex (salvage) of a bag folder, like ``ros2 bag reindex``: ``metadata.yaml`` rebuilt
from what the MCAP file holds and an unfinished MCAP file (a recorder killed, a machine that lost
power: no summary, no footer) written again from its complete records, with its summary, so that
every reader opens it (``train-advisory bag-reindex FOLDER``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from train_advisory.errors import InputError
from train_advisory.io import atomic
from train_advisory.io.bag.metadata import STATE_KEY, TopicCount, mcap_file_of, metadata_text, read_metadata, typestore
from train_advisory.io.bag.scan import McapScan
from train_advisory.io.bag.writer import LIBRARY, PROFILE
from train_advisory.io.checker import load_yaml_text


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
    custom = dict(read_metadata(folder).get("custom_data") or {})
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
