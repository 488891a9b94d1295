"""The node stack over real DDS between processes (loopback only, a ROS_DOMAIN_ID per test)."""

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from ros_support import BIN, PARAMS, Probe, env_for  # noqa: E402
from train_advisory_msgs.msg import Advice, TrainState  # noqa: E402

from train_advisory.app.supervisor import load_stack  # noqa: E402
from train_advisory.errors import InputError  # noqa: E402
from train_advisory.io import resources as bundled  # noqa: E402
from train_advisory.ros.common import STREAM, to_stamp  # noqa: E402


def test_demo_closed_loop_arrives_on_time_with_less_energy_and_the_display_follows(ros_domain, tmp_path):
    from browser import Chromium, free_port

    port = free_port()
    proc = subprocess.Popen([str(BIN / "train-advisory"), "demo", "--rate", "10", "--json", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env_for(ros_domain))
    shown = []
    have_browser = bool(shutil.which("chromium") or os.environ.get("CI"))  # CI has it (scripts/test.sh)
    try:
        browser = Chromium(tmp_path) if have_browser else None
        try:
            deadline = time.monotonic() + 120
            while browser and time.monotonic() < deadline:   # the page loads once the bridge is up
                try:
                    browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")
                except RuntimeError:
                    pass
                time.sleep(1.0)
                if browser.display().get("conn") == "connected":
                    break
            while browser and time.monotonic() < deadline and len({v["speed"] for v in shown if v["speed"] != "–"}) < 4:
                shown.append(browser.display())
                time.sleep(1.0)
        finally:
            if browser:
                browser.close()
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:] + err[-3000:]
    if have_browser:
        speeds = [float(v["speed"]) for v in shown if v.get("speed") not in (None, "–")]
        assert len(set(speeds)) >= 4 and max(speeds) > 0, shown   # the display follows the simulated train
        assert any(v["action"] in ("ACCELERATE", "HOLD", "COAST", "BRAKE") for v in shown)
    summary = json.loads(out)     # stdout is the summary alone: the nodes' and the stack's lines are on stderr
    assert abs(summary["arrival_time_error_s"]) <= 10.0, summary
    assert abs(summary["final_position_error_m"]) <= 10.0, summary
    assert summary["max_overspeed_mps"] <= 0.5 / 3.6
    # on failure, the replanner's line per installed plan says where the energy went
    plans = [line for line in err.splitlines() if "[replanner]" in line][-40:]
    assert summary["net_energy_kwh"] < summary["baseline_energy_kwh"], (summary, plans)
    # the set-up compiled every variant: the replanner only loaded them, and compiled nothing later
    assert "[replanner]: ready in" in err and "(all loaded from the cache)" in err, err[-3000:]
    assert "after ready" not in err, [line for line in err.splitlines() if "after ready" in line]
    # what the first plan promised, against the same baseline, and what the execution lost of it
    assert 0.0 < summary["planned_energy_kwh"] < summary["baseline_energy_kwh"], summary
    assert summary["execution_loss_pct"] == pytest.approx(summary["planned_saving_pct"] - summary["saving_pct"])
    # judged with the driver of config/nodes.yaml (a person: a 1 s reaction delay, a 0.5 m/s band)
    # shown each change 1 s before its point (the replanner's advice_lead_s), and says so
    assert summary["driver"] == {"reaction_delay_s": 1.0, "speed_band_mps": 0.5, "speed_gain_per_mps": 0.1}
    assert summary["advice_lead_s"] == 1.0


def start_replanner_stack(tmp_path, domain: int):
    """``train-advisory stack`` with a replanner and a simulated train at x2 (not restarted), its
    output collected in a thread: (process, a probe on the domain, the output lines, the thread)."""
    import threading
    config = {"nodes": [
        {"name": "replanner", "command": ["train-advisory-replanner", "--ros-args", "--params-file", PARAMS]},
        {"name": "simulated_train", "command": ["train-advisory-simulated-train", "--ros-args", "--params-file",
                                                PARAMS, "-p", "rate:=2.0"], "restart": False},
    ]}
    cfg = tmp_path / "stack.yaml"
    cfg.write_text(yaml.safe_dump(config))
    stack = subprocess.Popen([str(BIN / "train-advisory"), "stack", "--config", str(cfg)], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, env=env_for(domain))
    probe = Probe(domain)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(stack.stdout.readline, "")), daemon=True)
    reader.start()
    return stack, probe, lines, reader


def test_a_killed_replanner_is_restarted_and_advice_resumes(ros_domain, tmp_path):
    stack, probe, lines, reader = start_replanner_stack(tmp_path, ros_domain)
    try:
        got = []
        probe.node.create_subscription(Advice, "/advisory/advice", lambda m: got.append(m), STREAM)
        assert probe.spin_until(lambda: any(m.status == Advice.STATUS_OK for m in got), 90), "no advice"
        # the stack prints the pids it started
        pid = int(next(re.search(r"started replanner \(pid (\d+)\)", x).group(1) for x in list(lines)
                       if "started replanner" in x))
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any("restarting replanner" in x for x in list(lines)):
            time.sleep(0.2)
        assert any("restarting replanner" in x for x in list(lines)), lines
        got.clear()
        assert probe.spin_until(lambda: any(m.status == Advice.STATUS_OK for m in got), 90), "advice did not resume"
    finally:
        probe.close()
        stack.send_signal(signal.SIGINT)
        stack.wait(timeout=30)
        reader.join(timeout=5)
    assert stack.returncode == 0
    assert any("stopped" in x for x in lines)


def test_the_replanner_rejects_bad_states_and_stays_up(ros_domain):
    node = subprocess.Popen([str(BIN / "train-advisory-replanner"), "--ros-args", "--params-file", PARAMS, "-p",
                             "use_sim_time:=false", "-p", "initial_budget_s:=2.0"], env=env_for(ros_domain),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe(ros_domain)
    try:
        diags = []
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.append(m), STREAM)
        pub = probe.node.create_publisher(TrainState, "/train/state", STREAM)

        def send(position, speed, stamp):
            msg = TrainState(position_m=position, speed_mps=speed)
            msg.header.stamp = to_stamp(stamp)
            pub.publish(msg)

        assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 30)
        now = time.time()
        send(60_000.0, 50.0, now)
        send(60_100.0, math.nan, now + 0.1)        # NaN speed
        send(60_100.0, -3.0, now + 0.2)            # negative speed
        send(55_000.0, 50.0, now + 0.3)            # position jumping back
        send(60_200.0, 50.0, now - 100.0)          # time going backwards

        def values():
            if not diags:
                return {}
            return {kv.key: kv.value for kv in diags[-1].status[0].values}

        assert probe.spin_until(lambda: int(values().get("rejected_inputs", 0)) >= 4, 20), values()
        assert "goes back" in values()["last_rejection"]
        # still alive and answering, and stale state is flagged once the stream stops
        diags.clear()
        assert probe.spin_until(lambda: bool(diags) and "stale" in diags[-1].status[0].message, 20)
        assert node.poll() is None
    finally:
        probe.close()
        node.send_signal(signal.SIGINT)
        node.communicate(timeout=30)


@pytest.mark.parametrize("text, fragment", [
    ("nodes: []\n", "non-empty list of nodes"),
    ("nodes:\n  - {name: a, command: [x]}\n  - {name: a, command: [y]}\n", "duplicate node name 'a'"),
    ("nodes:\n  - {name: a, command: x}\n", "command: must be a non-empty list"),
    ("nodes:\n  - {name: a, command: [x], restrat: true}\n", "restrat: unknown key"),
    ("nodes: [\n", "not valid YAML"),
])
def test_bad_stack_files(tmp_path, text, fragment):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_stack(path)
    assert fragment in str(info.value) and str(path) in str(info.value)


def test_a_replan_over_budget_keeps_the_last_plan_marked_degraded(ros_domain):
    from train_advisory_msgs.msg import AdvisoryPlan

    from train_advisory.ros.common import LATCHED
    start = time.time()
    node = subprocess.Popen([str(BIN / "train-advisory-replanner"), "--ros-args", "--params-file", PARAMS, "-p",
                             "use_sim_time:=false", "-p", f"departure_time_s:={start + 5.0}", "-p",
                             "replan_budget_s:=0.01", "-p", "replan_period_s:=0.2"], env=env_for(ros_domain),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe(ros_domain)
    try:
        plans = []
        probe.node.create_subscription(AdvisoryPlan, "/advisory/plan", lambda m: plans.append(m), LATCHED)
        pub = probe.node.create_publisher(TrainState, "/train/state", STREAM)
        origin = 51_900.0

        def keep_sending():
            msg = TrainState(position_m=origin, speed_mps=0.0)
            msg.header.stamp = to_stamp(time.time())
            pub.publish(msg)
            return False

        probe.node.create_timer(0.1, keep_sending)
        assert probe.spin_until(lambda: any(p.status == AdvisoryPlan.STATUS_OK for p in plans), 90), \
            [p.status for p in plans]
        first_ok = next(p for p in plans if p.status == AdvisoryPlan.STATUS_OK)
        assert probe.spin_until(lambda: plans[-1].status == AdvisoryPlan.STATUS_DEGRADED, 30)
        degraded = plans[-1]
        assert "budget" in degraded.status_reason
        # the last valid plan is kept, not replaced by the over-budget one
        assert degraded.plan_id == first_ok.plan_id and list(degraded.u) == list(first_ok.u)
        assert degraded.max_overspeed_mps <= 0.5 / 3.6
    finally:
        probe.close()
        node.send_signal(signal.SIGINT)
        node.communicate(timeout=30)


def test_the_recorder_writes_a_bag_that_rosbags_reads(ros_domain, tmp_path):
    from rosbags.rosbag2 import Reader

    from train_advisory.io.bag import typestore
    out = tmp_path / "run"
    rec = subprocess.Popen([str(BIN / "train-advisory-recorder"), "--ros-args", "-p", f"output_dir:={out}"],
                           env=env_for(ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wind = subprocess.Popen([str(BIN / "train-advisory-wind")], env=env_for(ros_domain))
    probe = Probe(ros_domain)
    try:
        pub = probe.node.create_publisher(TrainState, "/train/state", STREAM)
        recorder = {}

        def on_diagnostics(msg):
            recorder.update({kv.key: kv.value for s in msg.status if s.name == "train_advisory/recorder"
                             for kv in s.values})

        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, STREAM)

        def on_disk() -> int:
            return int(recorder.get("messages_on_disk", 0))
        # the recorder subscribes once it has discovered the topic, and is recording once the latched
        # forecast is on disk
        assert probe.spin_until(lambda: pub.get_subscription_count() > 0 and on_disk() >= 1, 20), recorder
        for sent in range(40):
            msg = TrainState(position_m=1000.0 + sent, speed_mps=20.0)
            msg.header.stamp = to_stamp(100.0 + sent)
            pub.publish(msg)
            probe.executor.spin_once(timeout_sec=0.05)
        # the forecast and at least the 30 states asserted below are on disk before the recorder is stopped
        assert probe.spin_until(lambda: on_disk() >= 31, 20), recorder
    finally:
        probe.close()
        for p in (rec, wind):
            p.send_signal(signal.SIGINT)
            p.wait(timeout=30)
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    store = typestore()
    with Reader(out) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        states = [store.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
                  if c.topic == "/train/state"]
    assert topics["/train/state"] == "train_advisory_msgs/msg/TrainState"
    assert topics["/wind/forecast"] == "train_advisory_msgs/msg/WindProfile"  # latched, published before
    assert len(states) >= 30
    assert states[-1].speed_mps == 20.0 and states[-1].position_m >= 1029.0


def _write_run_bag(path):
    from rclpy.serialization import serialize_message
    from train_advisory_msgs.msg import RunInfo

    from train_advisory.io.bag import BagWriter
    bag = BagWriter(path)
    info = RunInfo(run_id="r1", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye", mass_kg=424000.0)
    bag.write("/run/info", "train_advisory_msgs/msg/RunInfo", 1_000_000_000, serialize_message(info))
    for i in range(50):
        st = TrainState(position_m=1000.0 + 10 * i, speed_mps=10.0)
        st.header.stamp = to_stamp(1.0 + 0.2 * i)
        bag.write("/train/state", "train_advisory_msgs/msg/TrainState", int((1.0 + 0.2 * i) * 1e9),
                  serialize_message(st))
    bag.close()


def test_the_bag_player_replays_with_clock_and_latched_topics(ros_domain, tmp_path):
    from rosgraph_msgs.msg import Clock as ClockMsg
    from train_advisory_msgs.msg import RunInfo

    from train_advisory.ros.common import LATCHED
    bag = tmp_path / "run"
    _write_run_bag(bag)
    probe = Probe(ros_domain)
    states, clocks, infos = [], [], []
    probe.node.create_subscription(TrainState, "/train/state", states.append, STREAM)
    probe.node.create_subscription(ClockMsg, "/clock", clocks.append, 10)
    player = subprocess.Popen([str(BIN / "train-advisory-bag-player"), "--ros-args", "-p", f"bag:={bag}", "-p",
                               "rate:=5.0", "-p", "start_offset_s:=2.0", "-p", "exit_at_end:=false"],
                              env=env_for(ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert probe.spin_until(lambda: bool(states) and states[-1].position_m >= 1490.0, 30), len(states)
        # a late subscriber still gets the latched run info
        probe.node.create_subscription(RunInfo, "/run/info", infos.append, LATCHED)
        assert probe.spin_until(lambda: bool(infos), 10)
    finally:
        probe.close()
        player.send_signal(signal.SIGINT)
        player.communicate(timeout=30)
    positions = [s.position_m for s in states]
    assert positions == sorted(positions)
    # the bag starts at 1 s; a 2 s offset skips the states stamped before 3 s (the first 10);
    # of the 40 others, the first may go out before discovery has matched the probe (volatile topic)
    assert min(positions) >= 1100.0 and positions[-1] == pytest.approx(1490.0) and len(positions) >= 38
    assert infos[0].run_id == "r1"
    assert clocks and 2.9 <= clocks[-1].clock.sec + clocks[-1].clock.nanosec * 1e-9 <= 12.0


def test_a_bundled_measured_run_replayed_through_the_nodes_gets_plans_and_advice(ros_domain):
    """End to end: the bag player replays a bundled measured run (bags/runs/) into the replanner,
    which gets the run's journey on /journey as an integrator would send it; plans and advice come
    out, and the first plan matches a direct call of the replanner's core."""
    from train_advisory_msgs.msg import AdvisoryPlan, Journey

    from train_advisory.io.measured_run import read_run
    from train_advisory.onboard.replan import replan
    from train_advisory.planning.optimizer import OptimizerSettings
    from train_advisory.planning.problem import JourneyProblem
    from train_advisory.ros.common import LATCHED
    from train_advisory.sim.simulator import Simulator

    ident, _ = bundled.bundled_runs()
    bag = next(p for p in ident if "bes_bel_steady" in p.name)   # the default journey, Besancon -> Belfort
    run = read_run(bag)
    _, line, train = bundled.journey_setup()
    departure_s = run.start_stamp_ns / 1e9
    arrival_s = departure_s + run.scheduled_running_time_s   # the run's own timetable (RunInfo)
    settings = OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml")
    # a plan in another process first: it compiles the kernels into numba's cache, so the
    # replanner does not spend its first minute compiling while the bag runs on (and no numba
    # worker threads of this process compete with the nodes for the two cores meanwhile)
    subprocess.run([sys.executable, "-c", "from train_advisory.app.cli import main; import sys; "
                    "sys.exit(main(['simulate', '--json']))"], check=True, capture_output=True, timeout=300)
    subprocess.run([sys.executable, "-c", "from train_advisory.io import resources as bundled; "
                    "from train_advisory.onboard.replan import replan; "
                    "from train_advisory.planning.problem import JourneyProblem; "
                    "from train_advisory.sim.simulator import Simulator; "
                    "j, line, train = bundled.journey_setup(); replan(JourneyProblem(Simulator(line, "
                    "train), 51900.0, 131000.0, 1200.0), None, budget_s=3.0)"], check=True, capture_output=True,
                   timeout=300)

    env = env_for(ros_domain)
    replanner = subprocess.Popen([str(BIN / "train-advisory-replanner"), "--ros-args", "--params-file", PARAMS,
                                  "-p", f"departure_time_s:={departure_s}"], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe(ros_domain)
    player = None
    plans, advice = [], []
    try:
        probe.node.create_subscription(AdvisoryPlan, "/advisory/plan", plans.append, LATCHED)
        probe.node.create_subscription(Advice, "/advisory/advice", advice.append, STREAM)
        journey = probe.node.create_publisher(Journey, "/journey", LATCHED)
        assert probe.spin_until(lambda: journey.get_subscription_count() > 0, 30)
        journey.publish(Journey(journey_id=run.run_id, line_id=line.line_id, train_id=train.train_id,
                                origin_m=run.departure_m, destination_m=run.arrival_m,
                                departure_time_s=departure_s, scheduled_arrival_time_s=arrival_s))
        probe.spin_until(lambda: False, 1.0)
        player = subprocess.Popen([str(BIN / "train-advisory-bag-player"), "--ros-args", "-p", f"bag:={bag}",
                                   "-p", "rate:=5.0", "-p", "exit_at_end:=false"], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert probe.spin_until(lambda: any(p.status == AdvisoryPlan.STATUS_OK for p in plans), 90), \
            [(p.status, p.status_reason) for p in plans]
        # the train of the bag moves on; the advice follows it, with the meter's energy
        assert probe.spin_until(lambda: sum(1 for a in advice if a.plan_id and a.speed_mps > 1.0) >= 10
                                and advice[-1].consumed_energy_j > 0.0, 60)
    finally:
        probe.close()
        logs = {}
        for name, proc in (("player", player), ("replanner", replanner)):
            if proc is not None:
                proc.send_signal(signal.SIGINT)
                logs[name] = proc.communicate(timeout=30)[0]
    first = next(p for p in plans if p.status == AdvisoryPlan.STATUS_OK)
    # the bag's forecast and its first states reach the replanner in either order: its first plan
    # is made with the wind if the forecast came before the replan began, calm otherwise (the next
    # replan has it). A log line's stamp is when it was written: the plan's when the replan ended.
    def stamp_of(text: str) -> float:
        line = next(x for x in logs["replanner"].splitlines() if text in x)
        return float(re.search(r"\[(\d+\.\d+)\]", line).group(1))

    began = stamp_of(f"plan {first.plan_id}") - first.replan_wall_s
    with_wind = "wind forecast received" in logs["replanner"] and stamp_of("wind forecast received") < began
    assert first.journey_id == run.run_id and first.destination_m == pytest.approx(run.arrival_m)
    assert first.scheduled_arrival_time_s == pytest.approx(arrival_s)
    # planned from the state the replanner had then: the bag runs on while the first plan is made
    t_plan = first.planned_from_time_s - departure_s
    assert 0.0 <= t_plan < 120.0 and run.departure_m - 5.0 <= first.planned_from_position_m < run.departure_m + 5000.0
    v_plan = float(np.interp(t_plan, run.state_t_s, run.speed_mps))
    s_plan = first.planned_from_position_m
    direct = replan(JourneyProblem(Simulator(line, train, run.wind if with_wind else None), s_plan, run.arrival_m,
                                   arrival_s,
                                   start_speed_mps=v_plan, start_time_s=first.planned_from_time_s,
                                   segment_origin_m=run.departure_m), None, budget_s=20.0, settings=settings)
    assert direct.status == "ok"
    assert first.max_overspeed_mps <= 0.5 / 3.6
    assert abs(first.arrival_time_error_s) <= 10.0
    assert first.predicted_energy_j == pytest.approx(direct.plan.energy_j, rel=0.03), \
        (with_wind, first.replan_wall_s, t_plan, v_plan)
    moving = [a for a in advice if a.speed_mps > 1.0 and a.plan_id]
    assert moving and all(-1.0 <= a.u <= 1.0 and math.isfinite(a.time_ahead_s) for a in moving)
    assert all(a.target_speed_mps > 0.0 for a in moving)
    positions = [a.position_m for a in moving]
    assert positions == sorted(positions)


def test_the_track_position_node_publishes_a_measured_run_as_live_odometry(ros_domain):
    from train_advisory_msgs.msg import EnergyMeter

    from train_advisory.io.measured_run import read_run
    ident, _ = bundled.bundled_runs()
    bag = next(p for p in ident if "vil_bes" in p.name)
    run = read_run(bag)
    probe = Probe(ros_domain)
    states, meters = [], []
    probe.node.create_subscription(TrainState, "/train/state", states.append, STREAM)
    probe.node.create_subscription(EnergyMeter, "/train/energy", meters.append, STREAM)
    start = time.time()
    node = subprocess.Popen([str(BIN / "train-advisory-track-position"), "--ros-args", "-p", f"bag:={bag}", "-p",
                             "rate:=100.0", "-p", "start_offset_s:=600.0"], env=env_for(ros_domain),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert probe.spin_until(lambda: node.poll() is not None, 60)
        probe.spin_until(lambda: False, 1.0)   # the last messages in flight
    finally:
        probe.close()
        if node.poll() is None:
            node.kill()
    out = node.communicate(timeout=10)[0]
    assert node.returncode == 0, out
    expected = int((run.state_t_s >= 600.0).sum())
    assert 0.9 * expected <= len(states) <= expected     # the first may go out before the match
    positions = [m.position_m for m in states]
    assert positions[-1] == pytest.approx(run.position_m[-1], abs=1.0)
    assert min(positions) >= run.position_m[np.searchsorted(run.state_t_s, 600.0)] - 1.0
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in states]
    assert stamps == sorted(stamps) and start <= stamps[0] <= time.time()   # re-stamped: a train running now
    # recorded intervals at 100x
    span = stamps[-1] - stamps[0]
    assert span == pytest.approx((run.state_t_s[-1] - 600.0) / 100.0, rel=0.1)
    assert meters and meters[-1].consumed_j == pytest.approx(run.consumed_j[-1])


def test_the_track_position_node_names_a_bad_bag_and_exits_2(ros_domain, tmp_path):
    bad = tmp_path / "nothing"
    proc = subprocess.run([str(BIN / "train-advisory-track-position"), "--ros-args", "-p", f"bag:={bad}"],
                          env=env_for(ros_domain), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "no such bag" in proc.stderr


def test_the_wind_node_publishes_the_forecast_of_a_bag_latched(ros_domain):
    from train_advisory_msgs.msg import WindProfile

    from train_advisory.io.measured_run import read_run
    from train_advisory.ros.common import LATCHED
    ident, _ = bundled.bundled_runs()
    run = read_run(ident[0])
    node = subprocess.Popen([str(BIN / "train-advisory-wind"), "--ros-args", "-p", f"bag:={ident[0]}"],
                            env=env_for(ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe(ros_domain)
    got = []
    try:
        time.sleep(2.0)   # subscribe late: the forecast is latched
        probe.node.create_subscription(WindProfile, "/wind/forecast", got.append, LATCHED)
        assert probe.spin_until(lambda: bool(got), 20)
    finally:
        probe.close()
        node.send_signal(signal.SIGINT)
        node.communicate(timeout=30)
    assert list(got[0].along_track_mps) == pytest.approx(list(run.wind.along_track_mps))
    bad = subprocess.run([str(BIN / "train-advisory-wind"), "--ros-args", "-p", "bag:=/nonexistent"],
                         env=env_for(ros_domain), capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "/nonexistent" in bad.stderr


def test_a_nan_journey_during_a_running_stack_is_rejected_and_the_train_keeps_its_plan(ros_domain, tmp_path):
    """A bad journey (``origin_m`` NaN, arrival Infinity) on /journey while the train
    runs: rejected, counted and noticed in /diagnostics; the plan and the advice go on. The
    journey is latched: a restarted replanner gets it again and rejects it again."""
    from train_advisory_msgs.msg import AdvisoryPlan, Journey

    from train_advisory.ros.common import LATCHED
    stack, probe, lines, reader = start_replanner_stack(tmp_path, ros_domain)
    try:
        advice, plans, diags = [], [], []
        probe.node.create_subscription(Advice, "/advisory/advice", advice.append, STREAM)
        probe.node.create_subscription(AdvisoryPlan, "/advisory/plan", plans.append, LATCHED)
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, STREAM)

        def replanner_values():
            for msg in reversed(diags):
                for s in msg.status:
                    if s.name == "train_advisory/replanner":
                        return {kv.key: kv.value for kv in s.values}
            return {}

        assert probe.spin_until(lambda: any(m.status == Advice.STATUS_OK and m.speed_mps > 0.0 for m in advice), 120)
        plan = next(p for p in reversed(plans) if p.status == AdvisoryPlan.STATUS_OK)
        journey = probe.node.create_publisher(Journey, "/journey", LATCHED)
        assert probe.spin_until(lambda: journey.get_subscription_count() > 0, 30)
        journey.publish(Journey(journey_id="nan_journey", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye",
                                origin_m=math.nan, destination_m=131_000.0, departure_time_s=0.0,
                                scheduled_arrival_time_s=math.inf))
        assert probe.spin_until(lambda: int(replanner_values().get("rejected_journeys", 0)) >= 1, 20), \
            replanner_values()
        notice = replanner_values()["journey_notice"]
        assert "journey 'nan_journey' rejected: origin_m is not finite" in notice
        assert "journey 'besancon_belfort' kept" in notice
        advice.clear()
        probe.spin_until(lambda: False, 6.0)
        assert len(advice) >= 5
        assert all(a.plan_id == plan.plan_id and a.status != Advice.STATUS_NONE and a.action != "none"
                   for a in advice), [(a.plan_id, a.status, a.action) for a in advice]
        assert all(a.lead_s == 1.0 for a in advice)   # config/nodes.yaml's advice_lead_s, carried to the display
        assert advice[-1].position_m > advice[0].position_m          # the train drives on
        assert plans[-1].plan_id == plan.plan_id and plans[-1].journey_id == "besancon_belfort"
        # a restarted replanner gets the latched journey again: rejected again, and it plans its own
        pid = int(next(re.search(r"started replanner \(pid (\d+)\)", x).group(1) for x in list(lines)
                       if "started replanner" in x))
        os.kill(pid, signal.SIGKILL)
        assert probe.spin_until(lambda: any("restarting replanner" in x for x in list(lines)), 30), lines
        diags.clear()
        advice.clear()
        assert probe.spin_until(lambda: any(a.status == Advice.STATUS_OK and a.action != "none" for a in advice), 120)
        assert probe.spin_until(lambda: int(replanner_values().get("rejected_journeys", 0)) >= 1, 20)
        assert "origin_m is not finite" in replanner_values()["journey_notice"]
        assert replanner_values()["journey_id"] == "besancon_belfort"
    finally:
        probe.close()
        stack.send_signal(signal.SIGINT)
        stack.wait(timeout=30)
        reader.join(timeout=5)
    assert any("rejected /journey 'nan_journey'" in x for x in lines), "".join(lines)[-3000:]
