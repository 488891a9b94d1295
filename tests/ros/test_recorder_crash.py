"""The recorder process over real DDS when things go wrong: SIGKILL (and a restart into the same
folder), and a write error (RLIMIT_FSIZE, as a full disk gives EFBIG). Loopback only."""

import os
import resource
import signal
import time
import warnings

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from ros_support import Probe, start_recorder  # noqa: E402
from train_advisory_msgs.msg import EnergyMeter, RunInfo, TrainState, WindProfile  # noqa: E402

from train_advisory.io.bag import reindex  # noqa: E402
from train_advisory.io.measured_run import BagSalvageWarning, read_run  # noqa: E402
from train_advisory.ros.common import LATCHED, STREAM, to_stamp  # noqa: E402

RUN_TOPICS = "topics:=[/run/info,/wind/forecast,/train/state,/train/energy]"


class Train:
    """A measured run as the train publishes it: run info and forecast (latched), 10 Hz states
    at 20 m/s, a 2 Hz meter."""

    def __init__(self, probe: Probe):
        node = probe.node
        self.probe = probe
        self.info = node.create_publisher(RunInfo, "/run/info", LATCHED)
        self.wind = node.create_publisher(WindProfile, "/wind/forecast", LATCHED)
        self.state = node.create_publisher(TrainState, "/train/state", STREAM)
        self.energy = node.create_publisher(EnergyMeter, "/train/energy", STREAM)
        self.t0 = time.time()
        self.sent: list[tuple[float, float]] = []    # (wall time sent, position)
        self.info.publish(RunInfo(run_id="killed", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye",
                                  mass_kg=424_000.0, departure_position_m=1_000.0, arrival_position_m=9_000.0,
                                  scheduled_running_time_s=400.0))
        self.wind.publish(WindProfile(position_m=[0.0, 137_500.0], along_track_mps=[0.0, 0.0]))

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in (self.info, self.wind, self.state, self.energy))

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t = time.time()
            position = 1_000.0 + 20.0 * (t - self.t0)
            msg = TrainState(position_m=position, speed_mps=20.0)
            msg.header.stamp = to_stamp(t)
            self.state.publish(msg)
            self.sent.append((time.monotonic(), position))
            if len(self.sent) % 5 == 0:
                meter = EnergyMeter(consumed_j=1e5 * len(self.sent), regenerated_j=0.0)
                meter.header.stamp = to_stamp(t)
                self.energy.publish(meter)
            self.probe.executor.spin_once(timeout_sec=0.1)


def recorded_states(folder) -> int:
    """The /train/state messages a running recorder's metadata.yaml counts (0 while unreadable)."""
    try:
        meta = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return sum(int(t["message_count"]) for t in meta["topics_with_message_count"]
                   if t["topic_metadata"]["name"] == "/train/state")
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return 0


def test_a_killed_recorder_leaves_a_bag_that_reindex_makes_readable_and_a_restart_takes_a_new_folder(
        ros_domain, tmp_path):
    from rosbags.rosbag2 import Reader

    from train_advisory.io.bag import typestore

    out = tmp_path / "run"
    rec = start_recorder(out, ros_domain, RUN_TOPICS)
    probe = Probe(ros_domain)
    again = None
    try:
        train = Train(probe)
        assert probe.spin_until(train.matched, 30), "the recorder did not subscribe"
        probe.spin_until(lambda: False, 1.0)
        train.run_for(6.0)
        killed_at = time.monotonic()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
        # metadata.yaml was written at the start and kept current: it is there after the kill
        meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["message_count"] > 0 and meta["custom_data"]["train_advisory.recording"] == "in progress"
        # the stack restarts the recorder on the same folder: it records into a new one
        again = start_recorder(out, ros_domain, RUN_TOPICS)
        assert probe.spin_until(lambda: (tmp_path / "run_1" / "metadata.yaml").is_file(), 30)
        assert probe.spin_until(train.matched, 30)
        probe.spin_until(lambda: False, 1.0)
        train.run_for(2.0)
        # "matched" may still count the killed recorder (DDS notices a SIGKILLed participant only when
        # its lease ends): drive on until the restarted one has recorded states (its metadata is
        # rewritten every flush), not for a fixed time
        deadline = time.monotonic() + 30.0
        while recorded_states(tmp_path / "run_1") < 10 and time.monotonic() < deadline:
            train.run_for(0.5)
    finally:
        probe.close()
        if again is not None:
            again.send_signal(signal.SIGINT)
            log = again.communicate(timeout=30)[0]
    assert again.returncode == 0, log
    assert f"{out} exists already" in log and str(tmp_path / "run_1") in log

    # before any reindex, the project's reader salvages the unfinished bag
    with pytest.warns(BagSalvageWarning, match="messages kept"):
        salvaged = read_run(out)
    report = reindex(out)
    assert report.repaired
    store = typestore()
    with Reader(out) as reader:
        states = [store.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
                  if c.topic == "/train/state"]
        assert reader.message_count == report.messages
    positions = [s.position_m for s in states]
    sent_before_kill = [p for t, p in train.sent if t <= killed_at]
    # all but about the last second: every state sent more than 1.5 s before the kill is there
    # (flushed every 0.5 s; the rest is margin for a loaded machine), in order, none invented
    older = [p for t, p in train.sent if t < killed_at - 1.5]
    assert positions == sent_before_kill[:len(positions)], "not the prefix of what was sent"
    assert len(positions) >= len(older), (len(positions), len(older), len(sent_before_kill))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = read_run(out)                       # whole now, no warning
    assert run.run_id == "killed" and list(run.position_m) == positions
    assert len(salvaged.position_m) == len(positions)
    # and the restarted recorder's bag, closed by SIGINT, reads as it is
    with Reader(tmp_path / "run_1") as reader:
        assert sum(1 for c, _, _ in reader.messages() if c.topic == "/train/state") >= 10


def test_a_write_error_is_reported_in_diagnostics_and_the_bag_written_until_then_stays_readable(ros_domain, tmp_path):
    from rosbags.rosbag2 import Reader

    limit = 3_000_000

    def file_size_limit():   # in the recorder's process only: writes past it fail with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "full"
    rec = start_recorder(out, ros_domain, "topics:=[/train/state,/test/blob]", preexec_fn=file_size_limit)
    probe = Probe(ros_domain)
    errors = []

    def on_diagnostics(msg):
        errors.extend(s for s in msg.status if s.name == "train_advisory/recorder" and s.level == s.ERROR)

    try:
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, STREAM)
        blob = probe.node.create_publisher(WindProfile, "/test/blob", STREAM)   # any type; 64 kB that do not compress
        state = probe.node.create_publisher(TrainState, "/train/state", STREAM)
        assert probe.spin_until(lambda: blob.get_subscription_count() > 0 and state.get_subscription_count() > 0, 30)
        probe.spin_until(lambda: False, 1.0)
        deadline = time.monotonic() + 60
        rng = np.random.default_rng(1)
        i = 0
        while not errors and time.monotonic() < deadline:
            state.publish(TrainState(position_m=1_000.0 + i, speed_mps=20.0))
            blob.publish(WindProfile(position_m=rng.standard_normal(4000), along_track_mps=rng.standard_normal(4000)))
            i += 1
            probe.executor.spin_once(timeout_sec=0.05)
        assert errors, "no write error in /diagnostics"
        assert "File too large" in errors[-1].message and "recording stopped" in errors[-1].message
        assert "readable" in errors[-1].message
        values = {kv.key: kv.value for kv in errors[-1].values}
        assert int(values["messages_on_disk"]) > 0 and values["output_dir"] == str(out)
        probe.spin_until(lambda: False, 1.5)
        assert rec.poll() is None            # still up, reporting
    finally:
        probe.close()
        rec.send_signal(signal.SIGINT)
        log = rec.communicate(timeout=30)[0]
    assert rec.returncode == 0 and "Traceback" not in log, log
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == int(values["messages_on_disk"])
    assert "write error" in meta["custom_data"]["train_advisory.recording"]
    assert (out / "full.mcap").stat().st_size <= limit
    if "closed with a footer" in meta["custom_data"]["train_advisory.recording"]:
        with Reader(out) as reader:           # readable as it is
            assert sum(1 for _ in reader.messages()) == meta["message_count"]
    assert reindex(out).messages == meta["message_count"]
    with Reader(out) as reader:
        topics = {c.topic for c in reader.connections}
        assert sum(1 for _ in reader.messages()) == meta["message_count"] and "/test/blob" in topics
