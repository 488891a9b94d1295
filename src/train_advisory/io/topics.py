"""The stack's topic contract, defined once: every topic's name, ROS message type, QoS, whether
clients may read or write it through the rosbridge endpoint, and whether it is part of a
measured-run bag (``bags/README.md``).

No ROS imports: :mod:`train_advisory.ros.common` builds the rclpy ``QoSProfile`` objects from
:class:`QosSpec` (``qos_for``); the nodes, the bridge, the recorder, the bag player, the
measured-run reader and the synthetic runs' generator (``app/synthetic_runs.py``) take names,
types and the latched set from here.

Two QoS kinds, both RELIABLE and KEEP_LAST:

- *latched* (a plan, a forecast, a journey, the run info): TRANSIENT_LOCAL, depth 1, so a
  subscriber that joins late still gets the last message;
- *stream* (states, meters, advice, diagnostics, the clock): VOLATILE, depth 10.
"""

from __future__ import annotations

from dataclasses import dataclass

MSG_PACKAGE = "train_advisory_msgs"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as data (the values of rclpy's policy enums, by name)."""

    depth: int
    durability: str          # "transient_local" | "volatile"
    reliability: str = "reliable"
    history: str = "keep_last"


LATCHED_QOS = QosSpec(depth=1, durability="transient_local")
STREAM_QOS = QosSpec(depth=10, durability="volatile")


@dataclass(frozen=True)
class Topic:
    """One topic of the stack.

    ``bridge_read``: in the rosbridge endpoint's default ``readable_topics``; ``bridge_write``: in
    its default ``writable_topics`` (clients are read-only except for these inputs);
    ``measured_run``: one of the topics a measured-run bag holds.
    """

    name: str
    type: str                # "pkg/msg/Name"
    qos: QosSpec
    description: str
    bridge_read: bool = False
    bridge_write: bool = False
    measured_run: bool = False

    @property
    def latched(self) -> bool:
        return self.qos.durability == "transient_local"

    @property
    def package(self) -> str:
        return self.type.split("/")[0]

    @property
    def type_name(self) -> str:
        """The message's short name (``TrainState``)."""
        return self.type.rsplit("/", 1)[-1]


def _msg(name: str) -> str:
    return f"{MSG_PACKAGE}/msg/{name}"


STATE = Topic("/train/state", _msg("TrainState"), STREAM_QOS,
              "head position from the line origin and speed, a few Hz", bridge_read=True, measured_run=True)
ENERGY = Topic("/train/energy", _msg("EnergyMeter"), STREAM_QOS,
               "cumulative consumed and regenerated energy, about 1 Hz", bridge_read=True, measured_run=True)
WIND = Topic("/wind/forecast", _msg("WindProfile"), LATCHED_QOS,
             "along-track wind forecast at positions", bridge_read=True, measured_run=True)
JOURNEY = Topic("/journey", _msg("Journey"), LATCHED_QOS,
                "the journey to plan (an input: writable through the bridge)", bridge_read=True, bridge_write=True)
PLAN = Topic("/advisory/plan", _msg("AdvisoryPlan"), LATCHED_QOS,
             "the current energy-optimal plan", bridge_read=True)
ADVICE = Topic("/advisory/advice", _msg("Advice"), STREAM_QOS,
               "the advice to the driver now", bridge_read=True)
DIAGNOSTICS = Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", STREAM_QOS,
                    "the replanner's health", bridge_read=True)
RUN_INFO = Topic("/run/info", _msg("RunInfo"), LATCHED_QOS,
                 "which run, line, train, mass and schedule (first in a measured-run bag)", measured_run=True)
CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock", STREAM_QOS,
              "simulated or bag time, for nodes with use_sim_time")

# in this order: the bridge's default readable list and a measured-run bag's topics keep it
TOPICS: tuple[Topic, ...] = (STATE, ENERGY, WIND, JOURNEY, PLAN, ADVICE, DIAGNOSTICS, RUN_INFO, CLOCK)
BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}

LATCHED_TOPICS: frozenset[str] = frozenset(t.name for t in TOPICS if t.latched)
# a measured-run bag's topics in the order they first appear (bags/README.md): the run info first
# (the same set as the topics flagged measured_run; tests/io/test_topics.py checks it)
MEASURED_RUN_TOPICS: tuple[Topic, ...] = (RUN_INFO, WIND, STATE, ENERGY)
BRIDGE_READABLE: tuple[str, ...] = tuple(t.name for t in TOPICS if t.bridge_read)
BRIDGE_WRITABLE: tuple[str, ...] = tuple(t.name for t in TOPICS if t.bridge_write)


def topic(name: str) -> Topic:
    """The contract's topic of that name; ``KeyError`` naming the known ones otherwise."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"{name!r} is not a topic of the stack (known: {', '.join(sorted(BY_NAME))})") from None


def is_latched(name: str) -> bool:
    """Whether the contract publishes ``name`` latched (False for a topic outside the contract,
    which the recorder and the bag player treat as a stream)."""
    return name in LATCHED_TOPICS


def type_of(name: str) -> str:
    return topic(name).type
