"""A day of service in one stack: ``demo --service 2`` runs the default journey and its return
without a restart; the replanner and the simulated train turn at the terminus, and the driver
display (headless Chromium) follows. Real processes over DDS; about four and a
half minutes."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
from browser import Chromium, free_port  # noqa: E402
from ros_support import env_for  # noqa: E402

BIN = Path(sys.executable).parent
NODES = {"replanner", "rosbridge", "simulated_train", "wind"}
pytestmark = pytest.mark.slow


def test_a_day_of_two_journeys_runs_in_one_stack_each_on_time_the_display_follows_and_no_node_grows(
        ros_domain, tmp_path):
    port = free_port()
    # to files, not pipes: nobody reads a pipe while the display is watched, and a full one blocks the demo
    out_file, err_file = (tmp_path / "demo.out").open("w+"), (tmp_path / "demo.err").open("w+")
    proc = subprocess.Popen([str(BIN / "train-advisory"), "demo", "--service", "2", "--json", "--port", str(port)],
                            stdout=out_file, stderr=err_file, text=True,
                            env=env_for(ros_domain))
    journeys_shown = []   # the display's journey line, in the order it changed
    have_browser = bool(shutil.which("chromium") or os.environ.get("CI"))  # CI has it (scripts/test.sh)
    try:
        browser = Chromium(tmp_path) if have_browser else None
        try:
            deadline = time.monotonic() + 700
            while browser and time.monotonic() < deadline and proc.poll() is None:
                try:
                    if browser.display().get("conn") != "connected":
                        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")
                    shown = browser.evaluate("document.getElementById('journey').textContent") or ""
                except RuntimeError:   # the bridge not up yet
                    shown = ""
                journey = shown.split(":", 1)[0] if ": to " in shown else ""
                if journey and (not journeys_shown or journeys_shown[-1] != journey):
                    journeys_shown.append(journey)
                if journeys_shown[-1:] == ["belfort_besancon"]:
                    break
                time.sleep(1.0)
        finally:
            if browser:
                browser.close()
        proc.wait(timeout=900)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out, err = (tmp_path / "demo.out").read_text(), (tmp_path / "demo.err").read_text()
    out_file.close()
    err_file.close()
    assert proc.returncode == 0, err[-3000:]
    if have_browser:   # the driver display followed the train round: the journey there, then the one back
        assert journeys_shown == ["besancon_belfort", "belfort_besancon"], journeys_shown
    day = json.loads(out)
    assert day["arrived_within_tolerances"] and day["problems"] == [], day["problems"]
    out, back = day["journeys"]
    assert (out["journey_id"], back["journey_id"]) == ("besancon_belfort", "belfort_besancon")
    for j in (out, back):
        assert abs(j["arrival_time_error_s"]) <= 10.0 and abs(j["final_position_error_m"]) <= 15.0, j
        # less energy than timetable driving, as in test_ros_stack: how much of the promise the closed loop
        # keeps is #21's (benchmarks/bench_closed_loop.py); in clean-clone CI runs one journey kept 0.25 %
        # of its 11.7 % while replans ran 2-5x slower than in any run by hand (docs/performance.md)
        assert j["saving_pct"] > 0.0 and j["planned_saving_pct"] is not None, j
    # the return departs from the platform the first journey stopped at, after the turnaround
    assert back["departure_time_s"] == pytest.approx(out["arrival_time_s"] + 120.0)
    assert abs(back["final_position_m"] - 51_900.0) <= 15.0 and abs(out["final_position_m"] - 131_000.0) <= 15.0
    assert "turned: journey belfort_besancon" in err, err[-3000:]
    # what each node held at each arrival, and none of it grew from the first to the last
    assert set(day["rss_mb"]) == NODES, day["rss_mb"]
    for node in NODES:
        assert len(day["rss_mb"][node]) == 2 and len(day["threads"][node]) == 2 and len(day["open_fds"][node]) == 2
        for measure, growth in day["growth_pct"][node].items():
            assert growth is not None and growth <= 5.0, (node, measure, day[measure][node])
    assert day["saving_pct"] == pytest.approx(
        100 * (1 - (out["net_energy_kwh"] + back["net_energy_kwh"]) / (out["baseline_energy_kwh"]
                                                                        + back["baseline_energy_kwh"])))
