"""Measured runs: read a rosbag2 bag (metadata.yaml + MCAP, CDR) of one run and check it.

The bag contract (``bags/README.md``): ``/run/info`` (RunInfo, once, first), ``/wind/forecast``
(WindProfile, at least once), ``/train/state`` (TrainState, a few Hz, not necessarily regular) and
``/train/energy`` (EnergyMeter, about 1 Hz, cumulative, quantised). Times are the header stamps.
The driver command is not in the bag. Bags written by other tools are read the same way (rosbags'
reader; the message definitions are this project's, registered by :func:`bags.typestore`); a bare
MCAP file without rosbag2's ``metadata.yaml`` (Foxglove, ``mcap`` writers) is decoded with the
ros2msg schemas it carries.

Every problem raises :class:`BagError` naming the bag, the topic (and message index) and what is
wrong; :func:`read_runs` collects those errors and goes on with the other bags.

A bag cut short at the end (a recorder killed, a machine that lost power, a copy that stopped)
is salvaged: its records are read in order (:class:`~train_advisory.io.bag.McapScan`) up to
the first incomplete one, the run is checked as usual on that complete part, and a
:class:`BagSalvageWarning` says how many messages were kept (``MeasuredRun.salvaged`` too). A bag
so damaged that no run message is left is still a :class:`BagError`. So is a rosbag2 folder
without ``metadata.yaml`` unless it holds an MCAP file (an unfinished recording), read as above.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from train_advisory.errors import InputError
from train_advisory.io import topics
from train_advisory.io.bag import McapScan, mcap_file_of, typestore
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.resources import config_dir
from train_advisory.model.line import Direction, Line
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile

TOPIC_INFO = topics.RUN_INFO.name
TOPIC_WIND = topics.WIND.name
TOPIC_STATE = topics.STATE.name
TOPIC_ENERGY = topics.ENERGY.name
TYPES = {t.name: t.type for t in topics.MEASURED_RUN_TOPICS}   # in bag order: the run info first
MAX_SPEED_MPS = 150.0       # no train measured here goes faster; above: a sensor fault
POSITION_SLACK_M = 20.0     # a position may differ this much from what the speeds allow
MAX_BACKWARD_M = 20.0       # odometry noise; a train does not reverse during a run
STATE_GAP_S = 30.0          # longest gap between two kinematic samples


class BagError(InputError):
    """A bag that cannot be used; ``source`` is the bag, ``field`` the topic."""


class BagSalvageWarning(UserWarning):
    """A bag truncated or damaged at the end was read up to its last complete record."""


@dataclass(frozen=True)
class MeasuredRun:
    """One run as measured. Times are seconds from the first ``/train/state`` stamp. ``line`` is
    the line as the run travelled it (:meth:`Line.in_direction`), and ``departure_m``,
    ``arrival_m`` and ``position_m`` are run positions on it: a run towards decreasing chainage
    reads like any other; ``line.chainage`` converts back to the bag's positions."""

    run_id: str
    bag: Path
    line: Line
    train: Train            # the train file's train with this run's declared mass
    wind: WindProfile       # the (last) forecast in the bag
    departure_m: float
    arrival_m: float
    scheduled_running_time_s: float
    state_t_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    meter_t_s: np.ndarray
    consumed_j: np.ndarray
    regenerated_j: np.ndarray
    start_stamp_ns: int
    salvaged: str | None = None   # why only the complete part of a damaged bag was read; None: read whole

    @property
    def net_j(self) -> np.ndarray:
        return self.consumed_j - self.regenerated_j

    @property
    def duration_s(self) -> float:
        return float(self.state_t_s[-1] - self.state_t_s[0])


@dataclass(frozen=True)
class RunSet:
    runs: list[MeasuredRun]
    errors: list[BagError]


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def _bag_location(path: Path) -> Path:
    """The rosbag2 folder, or a bare MCAP file (as written by tools without rosbag2's metadata, or
    the only MCAP file of a folder whose recording never wrote its metadata.yaml)."""
    if path.is_file() and path.suffix == ".mcap":
        return path.parent if (path.parent / "metadata.yaml").is_file() else path
    if not path.exists():
        raise BagError(str(path), None, "no such bag")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        mcaps = sorted(p for p in path.glob("*.mcap") if not p.name.startswith("."))
        if len(mcaps) == 1:
            return mcaps[0]
    if not path.is_dir() or not (path / "metadata.yaml").is_file():
        raise BagError(str(path), None, "not a rosbag2 folder (expected a folder with metadata.yaml and an MCAP "
                                        "file) nor an .mcap file")
    return path


def _read_bare_mcap(path: Path) -> dict[str, list]:
    """An MCAP file on its own: messages decoded with the ros2msg schemas the file carries."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    src = str(path)
    out: dict[str, list] = {}
    try:
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, _, msg in reader.iter_decoded_messages(topics=list(TYPES), log_time_order=True):
                want = TYPES[channel.topic]
                if schema is None or schema.name != want:
                    raise BagError(src, channel.topic, f"has type {schema.name if schema else '?'}, expected {want}")
                out.setdefault(channel.topic, []).append(msg)
    except BagError:
        raise
    except Exception as exc:  # the mcap reader raises many kinds on a damaged file
        raise BagError(src, None, f"cannot be read ({type(exc).__name__}: {exc}); truncated or corrupt MCAP?") from exc
    return out


def _salvage(src: str, mcap: Path, cause: Exception) -> tuple[dict[str, list], str]:
    """The run topics' messages of every complete record of ``mcap``, decoded with this project's
    types, each topic in log-time order; and what was salvaged. A :class:`BagError` when none is left."""
    why = f"cannot be read ({type(cause).__name__}: {cause}); truncated or corrupt MCAP?"
    scan = McapScan(mcap)
    store = typestore()
    stamped: dict[str, list] = {}
    for msg in scan.messages():
        channel = scan.channels[msg.channel_id]
        want = TYPES.get(channel.topic)
        if want is None:
            continue
        schema = scan.schemas.get(channel.schema_id)
        if schema is None or schema.name != want:
            raise BagError(src, channel.topic, f"has type {schema.name if schema else '?'}, expected {want}")
        try:
            decoded = store.deserialize_cdr(msg.data, want)
        except Exception as exc:  # noqa: BLE001 - a complete record with a bad payload
            raise BagError(src, channel.topic, f"{why} A message at log time {msg.log_time} does not decode "
                                               f"({type(exc).__name__}: {exc})") from exc
        stamped.setdefault(channel.topic, []).append((msg.log_time, decoded))
    kept = sum(len(v) for v in stamped.values())
    if not kept:
        raise BagError(src, None, f"{why} Nothing usable is left: no complete run message in {mcap.name} "
                                  f"({scan.problem or 'no messages'})") from cause
    out = {topic: [m for _, m in sorted(items, key=lambda x: x[0])] for topic, items in stamped.items()}
    where = scan.problem or f"rosbags cannot read it ({type(cause).__name__}: {cause}), its records can"
    note = (f"{mcap.name}: {where}; the complete part is used: {kept} messages kept "
            f"({', '.join(f'{t} {len(v)}' for t, v in out.items())})")
    return out, note


def _read_messages(folder: Path) -> tuple[dict[str, list], str | None]:
    """The run topics' messages, and a note when only the complete part of a damaged bag was read."""
    try:
        return (_read_bare_mcap(folder) if folder.is_file() else _read_folder(folder)), None
    except BagError as exc:
        if exc.__cause__ is None:
            raise      # a type mismatch, not damage
        cause = exc.__cause__
    try:
        mcap = folder if folder.is_file() else mcap_file_of(folder)
    except InputError as exc:
        raise BagError(str(folder), None, f"cannot be read ({type(cause).__name__}: {cause}); {exc.problem}") \
            from cause
    return _salvage(str(folder), mcap, cause)


def _read_folder(folder: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    src = str(folder)
    out: dict[str, list] = {}
    try:
        with AnyReader([folder], default_typestore=typestore()) as reader:
            for conn in reader.connections:
                want = TYPES.get(conn.topic)
                if want is not None and conn.msgtype != want:
                    raise BagError(src, conn.topic, f"has type {conn.msgtype}, expected {want}")
            conns = [c for c in reader.connections if c.topic in TYPES]
            for conn, _, raw in reader.messages(connections=conns):
                out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    except BagError:
        raise
    except Exception as exc:  # rosbags raises many kinds on a damaged file
        raise BagError(src, None, f"cannot be read ({type(exc).__name__}: {exc}); truncated or corrupt MCAP?") from exc
    return out


def _resolve(kind: str, item_id: str, given, loader, src: str, field: str):
    if given is not None:
        return given
    path = config_dir() / kind / f"{item_id}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (config_dir() / kind).glob("*.yaml"))
        raise BagError(src, field, f"{item_id!r} is not in {config_dir() / kind} (known: {', '.join(known)}); "
                                   f"pass --{kind[:-1]} FILE")
    return loader(path)


def _check_series(src: str, topic: str, t_ns: np.ndarray, values: dict[str, np.ndarray]) -> None:
    for name, x in values.items():
        bad = np.flatnonzero(~np.isfinite(x))
        if len(bad):
            raise BagError(src, f"{topic}[{bad[0]}].{name}", f"is {x[bad[0]]} ({len(bad)} such messages)")
    back = np.flatnonzero(np.diff(t_ns) < 0)
    if len(back):
        i = back[0] + 1
        raise BagError(src, f"{topic}[{i}].header.stamp",
                       f"time goes backwards by {(t_ns[i - 1] - t_ns[i]) / 1e9:.3f} s")


def read_run(path: str | Path, line: Line | None = None, train: Train | None = None) -> MeasuredRun:
    """Read and check one bag; ``line``/``train`` default to ``config/`` entries named by RunInfo."""
    folder = _bag_location(Path(path))
    src = str(folder)
    msgs, salvaged = _read_messages(folder)
    if salvaged:
        warnings.warn(BagSalvageWarning(f"{src}: {salvaged}"), stacklevel=2)
    try:
        return _checked_run(folder, msgs, line, train, salvaged)
    except BagError as exc:
        if not salvaged:
            raise
        raise BagError(exc.source, exc.field, f"{exc.problem} (the bag is damaged at the end: {salvaged})") from exc


def _checked_run(folder: Path, msgs: dict[str, list], line: Line | None, train: Train | None,
                 salvaged: str | None) -> MeasuredRun:
    src = str(folder)
    if not msgs:
        raise BagError(src, None, "the bag holds no messages on the run topics "
                                  f"({', '.join(TYPES)}): empty bag")
    if not msgs.get(TOPIC_INFO):
        raise BagError(src, TOPIC_INFO, "no RunInfo message: the run cannot be identified")
    for topic in (TOPIC_WIND, TOPIC_STATE, TOPIC_ENERGY):
        if not msgs.get(topic):
            raise BagError(src, topic, "missing topic (no message)")
    info = msgs[TOPIC_INFO][0]
    if len(msgs[TOPIC_STATE]) < 10:
        raise BagError(src, TOPIC_STATE, f"only {len(msgs[TOPIC_STATE])} messages: not a run")
    line = _resolve("lines", info.line_id, line, load_line, src, f"{TOPIC_INFO}.line_id")
    train = _resolve("trains", info.train_id, train, load_train, src, f"{TOPIC_INFO}.train_id")
    if line.line_id != info.line_id:
        raise BagError(src, f"{TOPIC_INFO}.line_id", f"{info.line_id!r} but the line given is {line.line_id!r}")
    for name in ("mass_kg", "departure_position_m", "arrival_position_m", "scheduled_running_time_s"):
        x = float(getattr(info, name))
        if not np.isfinite(x) or x < 0:
            raise BagError(src, f"{TOPIC_INFO}.{name}", f"must be finite and >= 0, got {x}")
    if not info.mass_kg > 0:
        raise BagError(src, f"{TOPIC_INFO}.mass_kg", "must be > 0")
    dep, arr = float(info.departure_position_m), float(info.arrival_position_m)
    if not (max(dep, arr) <= line.length_m and dep != arr):
        raise BagError(src, f"{TOPIC_INFO}.arrival_position_m",
                       f"departure {dep:g} m / arrival {arr:g} m are not two places on line {line.line_id} "
                       f"(0 - {line.length_m:g} m)")
    # a run towards decreasing chainage is read on the line as travelled: every position below is
    # a run position on `line` (line.chainage gives the bag's chainage back)
    line = line.in_direction(Direction.of(dep, arr))
    dep, arr = float(line.chainage.position_m(dep)), float(line.chainage.position_m(arr))

    wind_msg = msgs[TOPIC_WIND][-1]
    try:
        wind = WindProfile.from_arrays(np.asarray(wind_msg.position_m, float),
                                       np.asarray(wind_msg.along_track_mps, float), source=f"{src}: {TOPIC_WIND}")
    except InputError as exc:
        raise BagError(src, TOPIC_WIND, exc.problem) from exc

    states = msgs[TOPIC_STATE]
    t_ns = np.array([_stamp_ns(m) for m in states], dtype=np.int64)
    pos = np.array([m.position_m for m in states], float)
    speed = np.array([m.speed_mps for m in states], float)
    _check_series(src, TOPIC_STATE, t_ns, {"position_m": pos, "speed_mps": speed})
    pos = np.asarray(line.chainage.position_m(pos), dtype=float)
    neg = np.flatnonzero((speed < 0) | (speed > MAX_SPEED_MPS))
    if len(neg):
        raise BagError(src, f"{TOPIC_STATE}[{neg[0]}].speed_mps",
                       f"{speed[neg[0]]:g} m/s is outside [0, {MAX_SPEED_MPS:g}] ({len(neg)} such messages)")
    dt = np.diff(t_ns) / 1e9
    gap = np.flatnonzero(dt > STATE_GAP_S)
    if len(gap):
        raise BagError(src, f"{TOPIC_STATE}[{gap[0] + 1}].header.stamp", f"{dt[gap[0]]:.1f} s without kinematics")
    ds = np.diff(pos)
    allowed = 0.5 * (speed[1:] + speed[:-1]) * dt
    jump = np.flatnonzero((np.abs(ds - allowed) > POSITION_SLACK_M + 0.2 * allowed) | (ds < -MAX_BACKWARD_M))
    if len(jump):
        i = jump[0] + 1
        raise BagError(src, f"{TOPIC_STATE}[{i}].position_m",
                       f"position jumps {ds[i - 1]:+.1f} m in {dt[i - 1]:.2f} s at {pos[i - 1]:.0f} m "
                       f"(the speeds allow about {allowed[i - 1]:.1f} m)")
    if pos.min() < -POSITION_SLACK_M or pos.max() > line.length_m + POSITION_SLACK_M:
        raise BagError(src, f"{TOPIC_STATE}.position_m",
                       f"positions leave line {line.line_id} (0 - {line.length_m:g} m)")

    meters = msgs[TOPIC_ENERGY]
    m_ns = np.array([_stamp_ns(m) for m in meters], dtype=np.int64)
    cons = np.array([m.consumed_j for m in meters], float)
    regen = np.array([m.regenerated_j for m in meters], float)
    _check_series(src, TOPIC_ENERGY, m_ns, {"consumed_j": cons, "regenerated_j": regen})
    for name, x in (("consumed_j", cons), ("regenerated_j", regen)):
        down = np.flatnonzero(np.diff(x) < -1e-6 * max(1.0, float(np.abs(x).max())))
        if len(down) or x.min() < 0:
            i = down[0] + 1 if len(down) else int(np.argmin(x))
            raise BagError(src, f"{TOPIC_ENERGY}[{i}].{name}", "a cumulative meter must not decrease or be negative")
    if len(meters) < 3:
        raise BagError(src, TOPIC_ENERGY, f"only {len(meters)} messages: not enough to compare energies")

    t0 = int(t_ns[0])
    return MeasuredRun(
        run_id=str(info.run_id) or folder.stem, bag=folder, line=line, train=train.with_mass(float(info.mass_kg)),
        wind=wind, departure_m=dep, arrival_m=arr, scheduled_running_time_s=float(info.scheduled_running_time_s),
        state_t_s=(t_ns - t0) / 1e9, position_m=pos, speed_mps=speed, meter_t_s=(m_ns - t0) / 1e9,
        consumed_j=cons, regenerated_j=regen, start_stamp_ns=t0, salvaged=salvaged,
    )


def read_runs(paths: Iterable[str | Path], line: Line | None = None, train: Train | None = None) -> RunSet:
    """Read every bag; a bad bag's error is collected and the others are still read."""
    runs, errors = [], []
    seen = set()
    for path in paths:
        try:
            run = read_run(path, line, train)
        except BagError as exc:
            errors.append(exc)
            continue
        if run.run_id in seen:
            errors.append(BagError(str(run.bag), f"{TOPIC_INFO}.run_id", f"run id {run.run_id!r} given twice"))
            continue
        seen.add(run.run_id)
        runs.append(run)
    return RunSet(runs, errors)
