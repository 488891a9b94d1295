"""Reading measured-run bags: the contract, and a clear error for every kind of bad bag."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from measured_bags import PFX, write_run

from train_advisory.io.bag import BagWriter
from train_advisory.io.measured_run import BagError, read_run, read_runs
from train_advisory.io.resources import bundled_runs


@pytest.fixture(scope="module")
def good():
    ident, _ = bundled_runs()
    return read_run(next(p for p in ident if "vil_bes" in p.name))


def test_bundled_bag_follows_the_contract(good):
    assert good.line.line_id == "lgv_rhin_rhone_est" and good.train.train_id == "tgv_dasye"
    assert 3.0 < len(good.state_t_s) / good.duration_s < 5.0          # a few Hz
    assert 0.9 < len(good.meter_t_s) / good.duration_s < 1.1          # about 1 Hz
    assert np.all(np.diff(good.consumed_j) >= 0) and np.all(np.diff(good.regenerated_j) >= 0)
    assert good.net_j[-1] > 0 and good.regenerated_j[-1] > 0
    assert good.position_m[0] == pytest.approx(good.departure_m, abs=2.0)
    assert good.position_m[-1] == pytest.approx(good.arrival_m, abs=5.0)


def test_a_rewritten_bag_reads_back_the_same(tmp_path, good):
    again = read_run(write_run(tmp_path / "copy", good))
    assert again.run_id == good.run_id
    np.testing.assert_allclose(again.position_m, good.position_m)
    np.testing.assert_allclose(again.consumed_j, good.consumed_j)
    mcap = next((tmp_path / "copy").glob("*.mcap"))
    assert read_run(mcap).run_id == good.run_id   # the MCAP file itself names the bag too


def _bad_cases(good):
    t, s, v = good.state_t_s.copy(), good.position_m.copy(), good.speed_mps.copy()
    nan_v = v.copy()
    nan_v[100] = np.nan
    neg_v = v.copy()
    neg_v[200] = -3.0
    t_back = t.copy()
    t_back[300] = t_back[298]
    t_back[301] = t_back[297]
    jump = s.copy()
    jump[400:] += 800.0
    return {
        "missing topic": (dict(skip=("/train/energy",)), "/train/energy", "missing topic"),
        "no RunInfo": (dict(info=False), "/run/info", "no RunInfo"),
        "NaN speed": (dict(states=(t, s, nan_v)), "/train/state[100].speed_mps", "nan"),
        "negative speed": (dict(states=(t, s, neg_v)), "/train/state[200].speed_mps", "-3 m/s"),
        "time backwards": (dict(states=(t_back, s, v)), "/train/state[300].header.stamp", "backwards"),
        "position jump": (dict(states=(t, jump, v)), "/train/state[400].position_m", "jumps"),
        "unknown line": (dict(info_overrides={"line_id": "no_such_line"}), "/run/info.line_id", "no_such_line"),
        "meter decreasing": (dict(meters=(good.meter_t_s, good.consumed_j[::-1].copy(), good.regenerated_j)),
                             "/train/energy", "must not decrease"),
    }


@pytest.mark.parametrize("case", ["missing topic", "no RunInfo", "NaN speed", "negative speed", "time backwards",
                                  "position jump", "unknown line", "meter decreasing"])
def test_a_bad_bag_is_a_clear_error_and_the_others_are_still_read(tmp_path, good, case):
    kwargs, field, problem = _bad_cases(good)[case]
    bad = write_run(tmp_path / "bad", good, **kwargs)
    with pytest.raises(BagError) as info:
        read_run(bad)
    assert info.value.source == str(bad)
    assert field in (info.value.field or "")
    assert problem.lower() in str(info.value).lower()
    ok = write_run(tmp_path / "ok", good)
    result = read_runs([bad, ok])
    assert [r.run_id for r in result.runs] == [good.run_id]
    assert len(result.errors) == 1 and result.errors[0].source == str(bad)


def test_a_truncated_mcap_is_a_clear_error(tmp_path, good):
    bag = tmp_path / "cut"
    shutil.copytree(good.bag, bag)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="truncated or corrupt"):
        read_run(bag)


def test_an_empty_bag_is_a_clear_error(tmp_path, good):
    bag = tmp_path / "empty"
    BagWriter(bag).close()
    with pytest.raises(BagError, match="empty bag"):
        read_run(bag)


def test_not_a_bag_and_no_bag(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        read_run(tmp_path / "nothing")
    (tmp_path / "folder").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 folder"):
        read_run(tmp_path / "folder")


def test_the_same_run_twice_is_reported(tmp_path, good):
    a = write_run(tmp_path / "a", good)
    b = write_run(tmp_path / "b", good)
    result = read_runs([a, b])
    assert len(result.runs) == 1
    assert "given twice" in str(result.errors[0])


def _msgdef(name: str) -> str:
    """ros2msg schema text with its dependencies, as MCAP writers store it."""
    share = Path(sys.prefix) / "share"
    root = Path(__file__).resolve().parents[2] / "msg" / "msg"
    sep = "=" * 80
    text = (root / f"{name}.msg").read_text()
    if "Header" in text:
        text += f"\n{sep}\nMSG: std_msgs/Header\n" + (share / "std_msgs/msg/Header.msg").read_text()
        text += f"\n{sep}\nMSG: builtin_interfaces/Time\n" + (share / "builtin_interfaces/msg/Time.msg").read_text()
    return text


def test_a_bare_mcap_written_by_another_tool_reads_the_same(tmp_path, good):
    """An MCAP file from the ``mcap`` library's ROS 2 writer (no rosbag2 metadata.yaml)."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    path = tmp_path / "other_tool.mcap"
    t0 = good.start_stamp_ns

    def header(t_ns):
        return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": ""}

    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.LZ4)
        schema = {n: w.register_msgdef(PFX + n, _msgdef(n)) for n in ("RunInfo", "WindProfile", "TrainState",
                                                                     "EnergyMeter")}
        w.write_message("/run/info", schema["RunInfo"], {
            "header": header(t0), "run_id": "from_mcap", "line_id": good.line.line_id, "train_id": good.train.train_id,
            "mass_kg": good.train.mass_kg, "departure_position_m": good.departure_m,
            "arrival_position_m": good.arrival_m, "scheduled_running_time_s": good.scheduled_running_time_s},
            log_time=t0)
        w.write_message("/wind/forecast", schema["WindProfile"], {
            "header": header(t0), "position_m": good.wind.position_m.tolist(),
            "along_track_mps": good.wind.along_track_mps.tolist()}, log_time=t0)
        events = [(t0 + int(round(t * 1e9)), "s", i) for i, t in enumerate(good.state_t_s)]
        events += [(t0 + int(round(t * 1e9)), "e", i) for i, t in enumerate(good.meter_t_s)]
        for t_ns, kind, i in sorted(events):
            if kind == "s":
                w.write_message("/train/state", schema["TrainState"], {
                    "header": header(t_ns), "position_m": float(good.position_m[i]),
                    "speed_mps": float(good.speed_mps[i])}, log_time=t_ns)
            else:
                w.write_message("/train/energy", schema["EnergyMeter"], {
                    "header": header(t_ns), "consumed_j": float(good.consumed_j[i]),
                    "regenerated_j": float(good.regenerated_j[i])}, log_time=t_ns)
        w.finish()
    run = read_run(path)
    assert run.run_id == "from_mcap" and run.bag == path
    np.testing.assert_allclose(run.position_m, good.position_m)
    np.testing.assert_allclose(run.speed_mps, good.speed_mps)
    np.testing.assert_allclose(run.net_j, good.net_j)
    np.testing.assert_allclose(run.state_t_s, good.state_t_s, atol=1e-9)
    # and a truncated one is a clear error there too
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 3])
    with pytest.raises(BagError, match="truncated or corrupt"):
        read_run(cut)
