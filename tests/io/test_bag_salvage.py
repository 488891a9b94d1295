"""Crash-safe bags without DDS: what the writer leaves on disk at any moment, the salvage of a bag
cut short by the measured-run reader, ``bag-reindex``, and a write error (RLIMIT_FSIZE)."""

from __future__ import annotations

import itertools
import json
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from train_advisory.app.cli import main as cli
from train_advisory.errors import InputError
from train_advisory.io.bag import STATE_KEY, BagWriter, McapScan, reindex, typestore
from train_advisory.io.measured_run import BagError, BagSalvageWarning, read_run
from train_advisory.io.resources import bundled_runs

PFX = "train_advisory_msgs/msg/"
STORE = typestore()
T = STORE.types


@pytest.fixture(scope="module")
def good():
    ident, _ = bundled_runs()
    return read_run(next(p for p in ident if "vil_bes" in p.name))


def _header(t_ns):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
                                    frame_id="")


def run_messages(run):
    """The run's messages as a recorder receives them: (topic, type, log time, CDR), in time order."""
    t0 = run.start_stamp_ns

    def cdr(typ, msg):
        return STORE.serialize_cdr(msg, PFX + typ)

    out = [("/run/info", "RunInfo", t0, cdr("RunInfo", T[PFX + "RunInfo"](
        header=_header(t0), run_id=run.run_id, line_id=run.line.line_id, train_id=run.train.train_id,
        mass_kg=run.train.mass_kg, departure_position_m=run.departure_m, arrival_position_m=run.arrival_m,
        scheduled_running_time_s=run.scheduled_running_time_s))),
        ("/wind/forecast", "WindProfile", t0 + 1, cdr("WindProfile", T[PFX + "WindProfile"](
            header=_header(t0), position_m=run.wind.position_m, along_track_mps=run.wind.along_track_mps)))]
    events = []
    for i, t in enumerate(run.state_t_s):
        t_ns = t0 + 2 + int(round(t * 1e9))
        events.append((t_ns, 0, ("/train/state", "TrainState", t_ns, cdr("TrainState", T[PFX + "TrainState"](
            header=_header(t_ns), position_m=float(run.position_m[i]), speed_mps=float(run.speed_mps[i]))))))
    for i, t in enumerate(run.meter_t_s):
        t_ns = t0 + 2 + int(round(t * 1e9))
        events.append((t_ns, 1, ("/train/energy", "EnergyMeter", t_ns, cdr("EnergyMeter", T[PFX + "EnergyMeter"](
            header=_header(t_ns), consumed_j=float(run.consumed_j[i]), regenerated_j=float(run.regenerated_j[i]))))))
    return out + [e[2] for e in sorted(events, key=lambda e: (e[0], e[1]))]


def record(path: Path, run, *, flush_every: int = 250, close: bool = False, first: int | None = None) -> BagWriter:
    """The run written as the recorder writes it, flushed about every ``flush_every`` messages
    (a clock that ticks once per call); left unfinished, as a killed recorder leaves it, unless
    ``close``; only the ``first`` messages if given."""
    ticks = itertools.count()
    bag = BagWriter(path, flush_period_s=flush_every, clock=lambda: float(next(ticks)))
    for topic, typ, t_ns, data in run_messages(run)[:first]:
        bag.write(topic, PFX + typ, t_ns, data)
    if close:
        bag.close()
    else:
        bag.abandon()
    return bag


def cut(path: Path, keep: int) -> None:
    """Keep the first ``keep`` bytes (all but the last ``-keep`` when negative)."""
    path.write_bytes(path.read_bytes()[:keep])


def count_with_rosbags(folder: Path) -> tuple[int, int]:
    """(messages read, messages metadata.yaml says) with rosbags' rosbag2 Reader."""
    from rosbags.rosbag2 import Reader
    with Reader(folder) as reader:
        return sum(1 for _ in reader.messages()), reader.message_count


def test_the_writer_keeps_metadata_yaml_current_from_the_start(tmp_path, good):
    ticks = itertools.count()
    bag = BagWriter(tmp_path / "run", flush_period_s=100, clock=lambda: float(next(ticks)))
    meta = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["message_count"] == 0
    assert meta["relative_file_paths"] == ["run.mcap"] and meta["custom_data"][STATE_KEY] == "in progress"
    assert bag.mcap_path.stat().st_size > 0                     # the MCAP header is on disk already
    messages = run_messages(good)
    for topic, typ, t_ns, data in messages[:160]:
        bag.write(topic, PFX + typ, t_ns, data)
    meta = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    on_disk = sum(bag.durable_counts.values())
    assert 0 < on_disk < 160 and meta["message_count"] == on_disk      # what is on disk, not what is buffered
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts == bag.durable_counts
    # what a SIGKILL now leaves is read back after a reindex: everything flushed
    shutil.copytree(tmp_path / "run", tmp_path / "killed")
    assert reindex(tmp_path / "killed").messages == on_disk
    bag.close()
    assert count_with_rosbags(tmp_path / "run") == (160, 160)
    meta = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"][STATE_KEY] == "complete"
    qos = meta["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"]
    assert qos[0]["durability"] == "transient_local"            # /run/info is latched in the topic contract


def test_a_recorder_restarted_on_its_folder_takes_a_new_one_with_a_suffix(tmp_path):
    first = BagWriter(tmp_path / "run")
    again = BagWriter(tmp_path / "run", suffix_if_exists=True)
    third = BagWriter(tmp_path / "run", suffix_if_exists=True)
    assert (first.path.name, again.path.name, third.path.name) == ("run", "run_1", "run_2")
    assert again.mcap_path == tmp_path / "run_1" / "run_1.mcap"
    with pytest.raises(FileExistsError, match="exists already"):
        BagWriter(tmp_path / "run")
    for bag in (first, again, third):
        bag.close()
        assert count_with_rosbags(bag.path) == (0, 0)


def test_a_bag_missing_only_its_last_100_bytes_is_read_whole_with_a_warning(tmp_path, good):
    bag = tmp_path / "cut"
    shutil.copytree(good.bag, bag)
    mcap = next(bag.glob("*.mcap"))
    cut(mcap, -100)
    total = 2 + len(good.state_t_s) + len(good.meter_t_s)
    with pytest.warns(BagSalvageWarning, match=f"the complete part is used: {total} messages kept"):
        run = read_run(bag)
    np.testing.assert_array_equal(run.position_m, good.position_m)
    np.testing.assert_array_equal(run.consumed_j, good.consumed_j)
    assert run.salvaged and f"{total} messages kept" in run.salvaged and good.salvaged is None


def test_a_recording_cut_mid_way_is_read_up_to_its_last_complete_chunk(tmp_path, good):
    bag = record(tmp_path / "killed", good).path      # unfinished: no summary, no footer
    mcap = bag / "killed.mcap"
    cut(mcap, mcap.stat().st_size * 2 // 3)           # and cut inside a chunk
    with pytest.warns(BagSalvageWarning) as caught:
        run = read_run(bag)
    n = len(run.state_t_s)
    assert 0.4 * len(good.state_t_s) < n < 0.9 * len(good.state_t_s)
    np.testing.assert_array_equal(run.position_m, good.position_m[:n])
    np.testing.assert_array_equal(run.speed_mps, good.speed_mps[:n])
    np.testing.assert_array_equal(run.consumed_j, good.consumed_j[:len(run.meter_t_s)])
    kept = 2 + n + len(run.meter_t_s)
    text = str(caught[0].message)
    assert str(bag) in text and f"{kept} messages kept" in text and "truncated" in text
    # the bare MCAP file is salvaged the same way
    with pytest.warns(BagSalvageWarning, match=f"{kept} messages kept"):
        assert len(read_run(mcap).state_t_s) == n


@pytest.mark.parametrize("keep", [0, 7, 100])
def test_a_bag_cut_so_early_that_nothing_is_left_is_a_clear_error(tmp_path, good, keep):
    bag = record(tmp_path / "killed", good).path
    cut(bag / "killed.mcap", keep)
    with pytest.raises(BagError, match="truncated or corrupt MCAP") as info:
        read_run(bag)
    assert info.value.source == str(bag) and "Nothing usable is left" in str(info.value)


def test_a_damaged_bag_whose_part_is_not_a_run_names_both_problems(tmp_path, good):
    bag = record(tmp_path / "killed", good, flush_every=3, first=30).path
    mcap = bag / "killed.mcap"
    scan = McapScan(mcap)
    offsets = []
    for _ in scan.messages():
        offsets.append(scan.end_offset)
    cut(mcap, offsets[4] + 5)                           # the run info, the forecast and a few states
    with pytest.raises(BagError, match=r"only 3 messages: not a run \(the bag is damaged at the end: .*; the "
                                       r"complete part is used: 6 messages kept"), pytest.warns(BagSalvageWarning):
        read_run(bag)


def test_reindex_makes_an_unfinished_recording_readable_by_every_reader(tmp_path, good):
    from mcap.reader import NonSeekingReader, SeekingReader
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    bag = record(tmp_path / "killed", good).path
    mcap = bag / "killed.mcap"
    cut(mcap, mcap.stat().st_size * 2 // 3)
    with pytest.raises(ReaderError), Reader(bag) as reader:      # what the issue saw: no footer, no reader
        list(reader.messages())
    with pytest.warns(BagSalvageWarning):
        salvaged = read_run(bag)
    report = reindex(bag)
    kept = 2 + len(salvaged.state_t_s) + len(salvaged.meter_t_s)
    assert report.repaired and report.messages == kept and "truncated" in report.problem
    assert report.dropped_bytes > 0 and report.per_topic["/train/state"] == len(salvaged.state_t_s)
    assert count_with_rosbags(bag) == (kept, kept)
    with mcap.open("rb") as f:
        assert sum(1 for _ in SeekingReader(f).iter_messages()) == kept
    with mcap.open("rb") as f:
        assert sum(1 for _ in NonSeekingReader(f).iter_messages()) == kept
    with warnings.catch_warnings():
        warnings.simplefilter("error")                           # whole now: no warning
        again = read_run(bag)
    np.testing.assert_array_equal(again.position_m, salvaged.position_m)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == kept and "reindexed" in meta["custom_data"][STATE_KEY]
    # reindexing again finds it complete
    assert not reindex(bag).repaired


def test_reindex_leaves_a_complete_bag_as_it_is(tmp_path, good):
    bag = record(tmp_path / "done", good, close=True).path
    mcap = bag / "done.mcap"
    before = mcap.read_bytes()
    (bag / "metadata.yaml").unlink()                               # lost: rebuilt from the MCAP file
    report = reindex(bag)
    total = 2 + len(good.state_t_s) + len(good.meter_t_s)
    assert not report.repaired and report.messages == total and mcap.read_bytes() == before
    assert count_with_rosbags(bag) == (total, total)
    assert "was complete" in report.describe()


def test_bag_reindex_on_the_command_line(tmp_path, good, capsys):
    bag = record(tmp_path / "killed", good).path
    assert cli(["bag-reindex", str(bag)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"bag-reindex: {bag}: ") and "rewritten with its index" in out
    (tmp_path / "empty").mkdir()
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"not an mcap file at all")
    for folder, fragment in ((tmp_path / "nothing", "no such bag folder"), (tmp_path / "empty", "no MCAP file"),
                             (tmp_path / "junk", "not an MCAP file (bad magic)")):
        with pytest.raises(InputError, match=re.escape(fragment)):
            reindex(folder)
        assert cli(["bag-reindex", str(folder)]) == 2
        assert fragment in capsys.readouterr().err


WRITE_UNTIL_EFBIG = r"""
import json, os, resource, sys
from pathlib import Path
from train_advisory.io.bag import BagWriteError, BagWriter
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))   # as a full disk does, with EFBIG
ticks = iter(range(10**9))
bag = BagWriter(Path(sys.argv[1]), flush_period_s=10, clock=lambda: float(next(ticks)))
sent, error = 0, None
try:
    while sent < 100_000:   # std_msgs/String CDR of 2 kB that does not compress
        text = os.urandom(1024).hex().encode() + b"\x00"
        bag.write("/blob", "std_msgs/msg/String", 10**9 + sent, b"\x00\x01\x00\x00" + len(text).to_bytes(4, "little")
                  + text)
        sent += 1
except BagWriteError as exc:
    error = str(exc)
try:
    bag.write("/blob", "std_msgs/msg/String", 1, b"")
    again = None
except BagWriteError as exc:
    again = str(exc)
bag.close()
print(json.dumps({"sent": sent, "on_disk": sum(bag.durable_counts.values()), "error": error, "again": again}))
"""


def test_a_write_error_stops_the_recording_and_leaves_a_readable_bag(tmp_path):
    bag = tmp_path / "full"
    proc = subprocess.run([sys.executable, "-c", WRITE_UNTIL_EFBIG, str(bag)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr             # no traceback: an error the writer reports
    out = json.loads(proc.stdout)
    assert out["error"] and "File too large" in out["error"] and "the recording stopped" in out["error"]
    assert out["again"] and "stopped at a write error" in out["again"]
    assert 0 < out["on_disk"] < out["sent"] + 1
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == out["on_disk"] and "write error" in meta["custom_data"][STATE_KEY]
    assert (bag / "full.mcap").stat().st_size <= 200_000
    if "closed with a footer" in meta["custom_data"][STATE_KEY]:
        assert count_with_rosbags(bag) == (out["on_disk"], out["on_disk"])   # readable as it is
    assert reindex(bag).messages == out["on_disk"]
    assert count_with_rosbags(bag) == (out["on_disk"], out["on_disk"])

