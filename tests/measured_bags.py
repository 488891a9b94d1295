"""Measured runs written back as bags, with changes: the bag writer of the measured-run tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from train_advisory.io.bag import BagWriter, typestore

PFX = "train_advisory_msgs/msg/"


def write_run(path: Path, run, *, skip=(), info_overrides=None, states=None, meters=None, info=True):
    """Rewrite a measured run as a bag (rosbags), with changes."""
    store = typestore()
    T = store.types

    def header(t_ns):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9,
                                                                               nanosec=t_ns % 10**9), frame_id="")

    w = BagWriter(path)
    t0 = run.start_stamp_ns

    def put(topic, typ, t_ns, msg):
        w.write(topic, PFX + typ, t_ns, store.serialize_cdr(msg, PFX + typ))

    if info and "/run/info" not in skip:
        fields = dict(run_id=run.run_id, line_id=run.line.line_id, train_id=run.train.train_id,
                      mass_kg=run.train.mass_kg, departure_position_m=run.departure_m,
                      arrival_position_m=run.arrival_m, scheduled_running_time_s=run.scheduled_running_time_s)
        fields.update(info_overrides or {})
        put("/run/info", "RunInfo", t0, T[PFX + "RunInfo"](header=header(t0), **fields))
    if "/wind/forecast" not in skip:
        put("/wind/forecast", "WindProfile", t0, T[PFX + "WindProfile"](
            header=header(t0), position_m=run.wind.position_m, along_track_mps=run.wind.along_track_mps))
    t, s, v = states if states is not None else (run.state_t_s, run.position_m, run.speed_mps)
    if "/train/state" not in skip:
        # the recorder's log time only grows; the header stamps are what the train said
        for ti, log_t, si, vi in zip(t, np.maximum.accumulate(t), s, v):
            t_ns = t0 + int(round(ti * 1e9))
            put("/train/state", "TrainState", t0 + int(round(log_t * 1e9)), T[PFX + "TrainState"](
                header=header(t_ns), position_m=float(si), speed_mps=float(vi)))
    tm, c, r = meters if meters is not None else (run.meter_t_s, run.consumed_j, run.regenerated_j)
    if "/train/energy" not in skip:
        for ti, ci, ri in zip(tm, c, r):
            t_ns = t0 + int(round(ti * 1e9))
            put("/train/energy", "EnergyMeter", t_ns, T[PFX + "EnergyMeter"](
                header=header(t_ns), consumed_j=float(ci), regenerated_j=float(ri)))
    w.close()
    return path
