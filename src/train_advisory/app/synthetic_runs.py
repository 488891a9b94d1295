"""Generate "measured" runs: a truth model drives the bundled line and a recorder writes bags.

This is the stand-in for a fleet's on-board recorders: how a user makes runs to test a
calibration. It lives apart from the calibration code (``train_advisory.calibration`` never
imports it nor reads its settings): calibration only sees the bags, exactly as it would see bags
recorded on a real train. It sits in ``app/``, above ``planning/`` and ``calibration/``: the
eco-driver's advice is the optimiser's plan, and ``calibration/`` may not import ``planning/``.

The truth model is the nominal train file with

- its calibration parameters moved (Davis A, B, C, the efficiency lines, the auxiliary power), so
  identification has something to find, and
- *undeclared effects*: ``ModelEffects`` terms (``tunnel_drag`` in the bundled runs) that the
  nominal train file does not have, and optionally ``section_power`` — extra power drawn over a
  stretch of line, an effect that is deliberately **not** in the calibration's effect library
  (tests use it to check that calibration says "unexplained" instead of picking a wrong effect).

Drivers of several styles (how close to the limit they cruise, how hard they pull and brake, how
early they coast) drive each run in closed loop against the truth model (RK4, 0.5 s). An
*eco-driver* (a style with ``follows_plan``) follows the project's own advice instead: the
driveable plan of ``planning/optimizer.py`` for the journey, computed with the **nominal** train
file (the run's declared mass, the forecast wind, the bundled optimiser settings) on the minimum
running time plus the style's margin, as a real DAS would advise — and driven in the truth world
by a human (:class:`PlanFollower`): he acts on each phase change ``reaction_s`` after passing it,
goes to full power in a power phase, holds the phase's planned speed with a proportional
correction around the advised notch (not the exact ``u``), coasts, brakes at the advised level
down to the phase's planned exit speed, and in the final braking trims the advised level to the
plan's braking curve (speed against position, as the DAS shows it) to stop at the platform; he
never runs over the limit (the braking curves of the other drivers, at ``cruise_fraction`` of the
limit, cap every phase). The truth train is not the nominal one, so the run is not the plan: it
arrives some 2-3 % late, draws what the truth draws. The recorder samples the kinematics at
about 4 Hz with jitter and noise and the energy meter at 1 Hz, quantised and possibly delayed
(``meter_delay_s``). Bags follow the contract of ``bags/README.md``: ``/run/info`` first,
``/wind/forecast``, ``/train/state``, ``/train/energy``; the driver command is not recorded.

    train-advisory generate-runs --out bags/runs                  # the bundled bags, from bags/generator.yaml
    train-advisory generate-runs --settings X.yaml --out DIR      # (app/cli/generate_runs.py)
"""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from train_advisory.io.bag import BagWriter, typestore
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.resources import bags_dir, config_dir, line_path, train_path
from train_advisory.io.topics import ENERGY, RUN_INFO, STATE, WIND, Topic
from train_advisory.model.journey import route_between
from train_advisory.model.train import Davis, LinearEfficiency, Train
from train_advisory.model.wind import WindProfile
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.optimizer import OptimizerSettings, optimize
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim.simulator import Simulator, Trajectory

DEFAULT_SETTINGS = bags_dir() / "generator.yaml"   # the truth and runs of the bundled bags
EPOCH_NS = 1_772_352_000 * 10**9  # 2026-03-01T08:00:00Z, the first run's departure


@dataclass(frozen=True)
class DriverStyle:
    """How a driver drives: cruise at ``cruise_fraction`` of the limit, pull at ``traction_level``,
    brake at ``brake_decel_mps2`` and coast over the last ``coast_m`` before the final braking."""

    name: str
    cruise_fraction: float = 0.97
    traction_level: float = 1.0
    brake_decel_mps2: float = 0.5
    coast_m: float = 0.0
    gain_per_mps: float = 1.5
    # an eco-driver (PlanFollower): follows the DAS plan made with the nominal train file
    follows_plan: bool = False
    reaction_s: float = 0.0                 # acts on a phase change this long after passing it
    running_time_margin_pct: float = 10.0   # the plan's running time: the minimum + this margin
    hold_gain_per_mps: float = 0.25         # notch correction per m/s off the planned speed in a hold


@dataclass(frozen=True)
class Recorder:
    """The on-board recorder: sampling, jitter, noise and quantisation."""

    state_period_s: float = 0.25
    state_jitter_s: float = 0.05
    position_noise_m: float = 0.3
    speed_noise_mps: float = 0.03
    meter_period_s: float = 1.0
    meter_quantum_j: float = 0.1 * 3.6e6   # 0.1 kWh
    meter_delay_s: float = 0.0             # the meter's clock lags the kinematics


@dataclass(frozen=True)
class Truth:
    """The truth model: relative changes of the nominal parameters, ModelEffects values and the
    out-of-library ``section_power`` (start_m, end_m, power_w)."""

    relative: dict = field(default_factory=dict)   # e.g. {"a_n": 0.12} = A is 12 % higher
    effects: dict = field(default_factory=dict)    # ModelEffects fields
    section_power: tuple | None = None


@dataclass(frozen=True)
class RunSpec:
    run_id: str
    departure_m: float
    arrival_m: float
    driver: DriverStyle
    mass_kg: float
    wind_mps: float            # mean along-track wind of the forecast (+ tailwind)
    wind_swing_mps: float = 0.0  # amplitude of its variation along the line


def truth_train(nominal: Train, truth: Truth) -> Train:
    r = {k: 1.0 + float(v) for k, v in truth.relative.items()}
    unknown = set(r) - {"a_n", "b_n_per_mps", "c_n_per_mps2", "a_eta", "b_eta", "c_eta", "d_eta", "aux_power_w"}
    if unknown:
        raise ValueError(f"truth.relative: unknown parameters {sorted(unknown)}")
    d, et, er = nominal.davis, nominal.traction_efficiency, nominal.recovery_efficiency
    train = nominal.replace(
        davis=Davis(d.a_n * r.get("a_n", 1.0), d.b_n_per_mps * r.get("b_n_per_mps", 1.0),
                    d.c_n_per_mps2 * r.get("c_n_per_mps2", 1.0)),
        traction_efficiency=LinearEfficiency(et.slope_per_w * r.get("a_eta", 1.0), et.intercept * r.get("b_eta", 1.0)),
        recovery_efficiency=LinearEfficiency(er.slope_per_w * r.get("c_eta", 1.0), er.intercept * r.get("d_eta", 1.0)),
        aux_power_w=nominal.aux_power_w * r.get("aux_power_w", 1.0),
    )
    if "curve_resistance_k_m" in truth.effects:   # a Train field, not a ModelEffects one
        train = train.replace(curve_resistance_k_m=float(truth.effects["curve_resistance_k_m"]))
    fx = {k: v for k, v in truth.effects.items() if k not in ("meter_delay_s", "curve_resistance_k_m")}
    return train.with_effects(**fx) if fx else train


def forecast(line_length_m: float, spec: RunSpec) -> WindProfile:
    pos = np.linspace(0.0, line_length_m, 15)
    along = spec.wind_mps + spec.wind_swing_mps * np.sin(2 * np.pi * pos / 60_000.0 + len(spec.run_id))
    return WindProfile.from_arrays(pos, along)


class Driver:
    """A human-like closed-loop driver: follows a target speed with a proportional gain."""

    def __init__(self, sim: Simulator, spec: RunSpec):
        self.style = spec.driver
        prof = sim.profile
        self.step = prof.step_m
        grid = prof.position_m
        target = prof.lowest_limit_mps(grid, grid + self.step) * self.style.cruise_fraction
        n = len(target)
        i_stop = min(int(spec.arrival_m / self.step), n - 1)
        target[i_stop:] = 0.0
        b = self.style.brake_decel_mps2
        for i in range(i_stop - 1, -1, -1):  # braking curves in front of every drop
            target[i] = min(target[i], np.sqrt(target[i + 1] ** 2 + 2 * b * self.step))
        self.target = target
        self.brake_start_m = self._last_brake_start(i_stop)
        self.arrival_m = spec.arrival_m

    def _last_brake_start(self, i_stop: int) -> float:
        t = self.target
        i = i_stop - 1
        while i > 0 and t[i - 1] > t[i]:
            i -= 1
        return i * self.step

    def __call__(self, s: float, v: float, t: float) -> float:
        st = self.style
        i = min(int((s + v * 0.5) / self.step), len(self.target) - 1)
        vt = self.target[i]
        if self.arrival_m - s < 150.0:
            vt -= 0.5  # aim below zero for the last metres, else the stop is only approached
        if self.brake_start_m - st.coast_m <= s < self.brake_start_m and v <= vt + 0.3:
            return 0.0  # coasting before the final braking
        u = st.gain_per_mps * (vt - v)
        return float(np.clip(u, -1.0, st.traction_level))


@dataclass(frozen=True)
class EcoPlan:
    """The DAS advice an eco-driver follows: the plan (run positions) and its running time."""

    plan: Plan
    scheduled_s: float
    driveable: bool


def eco_plan(line, nominal: Train, spec: RunSpec, wind: WindProfile) -> EcoPlan:
    """The driveable plan the project's optimiser advises for ``spec``'s journey, made with the
    nominal train (the run's declared mass) and the forecast wind: what a DAS would show. The
    running time is the minimum plus the style's margin, rounded up to a whole minute."""
    sim = Simulator(line, nominal.with_mass(spec.mass_kg), wind)
    fastest = minimum_time_run(sim, spec.departure_m, spec.arrival_m)
    scheduled = 60.0 * np.ceil(fastest.running_time_s * (1 + spec.driver.running_time_margin_pct / 100) / 60.0)
    problem = JourneyProblem(sim, spec.departure_m, spec.arrival_m, scheduled)
    settings = OptimizerSettings.load(config_dir() / "optimizer.yaml")
    result = optimize(problem, settings)
    driveable = result.driveability is not None and result.driveability.meets_rule
    return EcoPlan(Plan.from_command(problem, result.u, result.trajectory), scheduled, driveable)


FINAL_APPROACH_MPS2 = 0.3   # the eco-driver's last metres to the stopping mark


class PlanFollower(Driver):
    """An eco-driver following a plan's phases in the truth world, with a human's imperfection
    (see the module docstring): reaction delay, speed holding instead of the exact command, his
    own stop at the platform, and the limit's braking curves of :class:`Driver` as a ceiling."""

    def __init__(self, sim: Simulator, spec: RunSpec, advice: EcoPlan):
        super().__init__(sim, spec)
        phases = [p for p in advice.plan.phases if p.end_m > p.start_m]
        if not phases or phases[-1].kind != "brake":
            raise ValueError(f"run {spec.run_id}: the plan does not end with a braking phase")
        self.phases = phases
        self.starts = np.array([p.start_m for p in phases])
        traj = advice.plan.trajectory
        self.plan_position_m, order = np.unique(traj.position_m, return_index=True)
        self.plan_speed_mps = traj.speed_mps[order]

    def __call__(self, s: float, v: float, t: float) -> float:
        st = self.style
        i = min(int((s + v * 0.5) / self.step), len(self.target) - 1)
        ceiling = self.target[i] - 0.3
        seen = s - v * st.reaction_s          # the phase change he has reacted to by now
        k = max(int(np.searchsorted(self.starts, seen, side="right")) - 1, 0)
        phase = self.phases[k]
        if k == len(self.phases) - 1:         # the final stop: the advised level, trimmed to the plan's curve
            vt = float(np.interp(s, self.plan_position_m, self.plan_speed_mps))
            # the platform's stopping mark, not where the plan happens to stop (within its tolerance)
            vt = max(vt, float(np.sqrt(2 * FINAL_APPROACH_MPS2 * max(self.arrival_m - s, 0.0))))
            if self.arrival_m - s < 150.0:
                vt -= 0.5                     # aim below zero for the last metres, else the stop is only approached
            u = phase.u + st.gain_per_mps * (vt - v)   # a little power when short of the curve
        elif phase.kind == "power":
            u = st.traction_level
        elif phase.kind == "hold":
            u = float(np.clip(phase.u + st.hold_gain_per_mps * (phase.target_speed_mps - v), 0.0, st.traction_level))
        elif phase.kind == "coast":
            u = 0.0
        else:                                 # a braking phase on the way: the advised level, to its exit speed
            u = phase.u if v > phase.target_speed_mps else 0.0
        if v > ceiling:                       # never over the limit
            u = min(u, st.gain_per_mps * (ceiling - v))
        return float(np.clip(u, -1.0, st.traction_level))


class TruthRun(NamedTuple):
    """A run in the truth world: its trajectory, the meter's cumulative energies along it (with
    the out-of-library ``section_power``) and the forecast wind it ran in."""

    trajectory: Trajectory
    consumed_j: np.ndarray
    regenerated_j: np.ndarray
    wind: WindProfile


def simulate(line, nominal: Train, truth: Truth, spec: RunSpec, advice: EcoPlan | None = None) -> TruthRun:
    """The truth run of ``spec`` on ``line`` as travelled (run positions; see ``generate``);
    an eco-driver follows ``advice``."""
    train = truth_train(nominal, truth).with_mass(spec.mass_kg)
    wind = forecast(line.length_m, spec)
    sim = Simulator(line, train, wind)
    driver = PlanFollower(sim, spec, advice) if advice is not None else Driver(sim, spec)
    traj = sim.run(driver, start_m=spec.departure_m, time_limit_s=3 * 3600.0)
    consumed, regenerated = traj.consumed_j.copy(), traj.regenerated_j.copy()
    if truth.section_power is not None:
        s0, s1, p_w = truth.section_power
        inside = (traj.position_m >= s0) & (traj.position_m < s1)
        extra = np.concatenate([[0.0], np.cumsum(np.diff(traj.t_s) * p_w * inside[:-1])])
        consumed = consumed + extra
    return TruthRun(traj, consumed, regenerated, wind)


class Samples(NamedTuple):
    """What the recorder wrote: states (times from the run's start, positions, speeds) and meter
    readings (times, cumulative consumed and regenerated energy)."""

    state_t_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    meter_t_s: np.ndarray
    consumed_j: np.ndarray
    regenerated_j: np.ndarray


def measure(traj, consumed, regenerated, recorder: Recorder, rng: np.random.Generator, t_end_s: float) -> Samples:
    """Sample what the recorder would have written (times from the run's start)."""
    n = int(t_end_s / recorder.state_period_s) + 2
    t_state = np.arange(n) * recorder.state_period_s + rng.uniform(-1, 1, n) * recorder.state_jitter_s
    t_state = np.sort(np.clip(t_state, 0.0, t_end_s))
    t_state = np.unique(np.round(t_state, 3))
    pos = np.interp(t_state, traj.t_s, traj.position_m) + rng.normal(0, recorder.position_noise_m, len(t_state))
    speed = np.interp(t_state, traj.t_s, traj.speed_mps)
    speed = np.maximum(speed + rng.normal(0, recorder.speed_noise_mps, len(t_state)) * (speed > 0.05), 0.0)
    t_meter = np.arange(0.0, t_end_s + 1e-9, recorder.meter_period_s)
    lagged = t_meter - recorder.meter_delay_s  # a lagging meter shows what was true a while ago
    q = recorder.meter_quantum_j
    cons = np.floor(np.interp(lagged, traj.t_s, consumed, left=0.0) / q) * q
    regen = np.floor(np.interp(lagged, traj.t_s, regenerated, left=0.0) / q) * q
    return Samples(t_state, pos, speed, t_meter, cons, regen)


def _stamp(store, t_ns: int):
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    return Header(stamp=Time(sec=int(t_ns // 10**9), nanosec=int(t_ns % 10**9)), frame_id="")


def write_bag(path: Path, spec: RunSpec, line, train_id: str, scheduled_s: float, wind: WindProfile,
              samples: Samples, start_ns: int) -> None:
    store = typestore()
    T = store.types
    t_state, pos, speed, t_meter, cons, regen = samples
    if path.exists():
        shutil.rmtree(path)
    w = BagWriter(path)

    def put(topic: Topic, t_ns, msg):
        w.write(topic.name, topic.type, t_ns, store.serialize_cdr(msg, topic.type))

    info = T[RUN_INFO.type](header=_stamp(store, start_ns), run_id=spec.run_id, line_id=line.line_id,
                            train_id=train_id, mass_kg=float(spec.mass_kg),
                            departure_position_m=float(spec.departure_m),
                            arrival_position_m=float(spec.arrival_m), scheduled_running_time_s=float(scheduled_s))
    put(RUN_INFO, start_ns, info)
    put(WIND, start_ns + 1,
        T[WIND.type](header=_stamp(store, start_ns + 1), position_m=np.asarray(wind.position_m, float),
                     along_track_mps=np.asarray(wind.along_track_mps, float)))
    events = [(int(start_ns + round(t * 1e9)), 0, i) for i, t in enumerate(t_state)]
    events += [(int(start_ns + round(t * 1e9)), 1, i) for i, t in enumerate(t_meter)]
    for t_ns, kind, i in sorted(events):
        t_ns = max(t_ns, start_ns + 2)
        if kind == 0:
            put(STATE, t_ns, T[STATE.type](
                header=_stamp(store, t_ns), position_m=float(pos[i]), speed_mps=float(speed[i])))
        else:
            put(ENERGY, t_ns, T[ENERGY.type](
                header=_stamp(store, t_ns), consumed_j=float(cons[i]), regenerated_j=float(regen[i])))
    w.close()


@dataclass(frozen=True)
class GeneratedRun:
    run_id: str
    path: Path
    running_time_s: float
    net_energy_j: float
    stop_error_m: float
    advice: EcoPlan | None = None     # what an eco-driver followed


def generate(settings: dict, out_dir: Path, line=None, nominal: Train | None = None,
             progress=None) -> list[GeneratedRun]:
    """Generate every run of ``settings`` (the structure of bags/generator.yaml) into ``out_dir``;
    ``progress(text)`` hears about each eco-driver's plan."""
    line = line or load_line(line_path(settings.get("line_id", "lgv_rhin_rhone_est")))
    nominal = nominal or load_train(train_path(settings.get("train_id", "tgv_dasye")))
    truth_s = settings.get("truth", {})
    truth = Truth(relative=truth_s.get("relative", {}), effects=truth_s.get("effects", {}),
                  section_power=tuple(truth_s["section_power"]) if truth_s.get("section_power") else None)
    rec_s = dict(settings.get("recorder", {}))
    if "meter_delay_s" in truth.effects:
        rec_s["meter_delay_s"] = truth.effects["meter_delay_s"]
    recorder = Recorder(**rec_s)
    drivers = {name: DriverStyle(name=name, **d) for name, d in settings["drivers"].items()}
    rng = np.random.default_rng(int(settings.get("seed", 1)))
    out_dir.mkdir(parents=True, exist_ok=True)
    made = []
    for k, r in enumerate(settings["runs"]):
        # a run may go either way: it is simulated on the line as travelled, written in chainage
        route = route_between(line, r["from"], r["to"], "generator settings", f"runs[{k}].to")
        spec = RunSpec(run_id=r["run_id"], departure_m=route.origin_m, arrival_m=route.destination_m,
                       driver=drivers[r["driver"]],
                       mass_kg=float(r.get("mass_kg", nominal.mass_kg)), wind_mps=float(r.get("wind_mps", 0.0)),
                       wind_swing_mps=float(r.get("wind_swing_mps", 0.0)))
        advice = None
        if spec.driver.follows_plan:   # the DAS advice: the nominal train, the forecast, before the run
            advice = eco_plan(route.line, nominal, spec, forecast(line.length_m, spec))
            if progress:
                progress(f"{spec.run_id}: plan {advice.plan.energy_kwh:.0f} kWh in {advice.scheduled_s:.0f} s, "
                         f"{len(advice.plan.phases)} phases{'' if advice.driveable else ' (NOT driveable)'}")
        traj, cons, regen, wind = simulate(route.line, nominal, truth, spec, advice)
        if traj.status != "stopped":
            raise RuntimeError(f"run {spec.run_id}: the driver did not stop ({traj.status})")
        samples = measure(traj, cons, regen, recorder, rng, traj.running_time_s)
        chainage = route.line.chainage
        samples = samples._replace(position_m=np.asarray(chainage.chainage_m(samples.position_m), dtype=float))
        spec = dataclasses.replace(spec, departure_m=route.origin_chainage_m, arrival_m=route.destination_chainage_m)
        scheduled = advice.scheduled_s if advice is not None else 60.0 * np.ceil(traj.running_time_s * 1.02 / 60.0)
        path = out_dir / spec.run_id
        write_bag(path, spec, line, nominal.train_id, scheduled, wind, samples, EPOCH_NS + k * 7200 * 10**9)
        made.append(GeneratedRun(spec.run_id, path, traj.running_time_s, float(cons[-1] - regen[-1]),
                                 traj.final_position_m - route.destination_m, advice))
    return made


def load_settings(path: Path) -> dict:
    return yaml.safe_load(Path(path).read_text())

