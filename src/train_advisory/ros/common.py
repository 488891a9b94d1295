"""Shared pieces of the nodes: QoS profiles (built from the topic contract,
:mod:`train_advisory.io.topics`), parameter declaration with descriptors, time, the Jazzy
entry-point pattern."""

from __future__ import annotations

import array
import math
import sys
import threading
import time
from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from train_advisory.io import topics
from train_advisory.io.topics import QosSpec, Topic

_DURABILITY = {"transient_local": DurabilityPolicy.TRANSIENT_LOCAL, "volatile": DurabilityPolicy.VOLATILE}
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}


def qos_profile(spec: QosSpec) -> QoSProfile:
    """The rclpy profile of a contract :class:`~train_advisory.io.topics.QosSpec`."""
    return QoSProfile(depth=spec.depth, history=_HISTORY[spec.history], reliability=_RELIABILITY[spec.reliability],
                      durability=_DURABILITY[spec.durability])


def qos_spec(profile: QoSProfile) -> QosSpec:
    """A profile as contract data (the inverse of :func:`qos_profile`); policies outside the
    contract's (system default, unknown) read as the ROS defaults: keep last, reliable, volatile."""
    def name(policy, table, default):
        return next((key for key, value in table.items() if value == policy), default)
    return QosSpec(depth=max(int(profile.depth), 1), durability=name(profile.durability, _DURABILITY, "volatile"),
                   reliability=name(profile.reliability, _RELIABILITY, "reliable"),
                   history=name(profile.history, _HISTORY, "keep_last"))


def recording_qos(topic: str, offered: list[QosSpec]) -> QoSProfile:
    """The subscription a recorder takes on ``topic`` given what its publishers offer (as ``ros2
    bag record`` adapts it): transient-local when every publisher is, best-effort when any is;
    with no publisher known, the contract's."""
    if not offered:
        return qos_for(topic)
    latched = all(spec.durability == "transient_local" for spec in offered)
    best_effort = any(spec.reliability == "best_effort" for spec in offered)
    base = topics.LATCHED_QOS if latched else topics.STREAM_QOS
    return qos_profile(QosSpec(depth=max(base.depth, max(spec.depth for spec in offered)),
                               durability=base.durability, reliability="best_effort" if best_effort else "reliable"))


# latched topics (a plan, a forecast, a journey): late subscribers get the last message
LATCHED = qos_profile(topics.LATCHED_QOS)
STREAM = qos_profile(topics.STREAM_QOS)


def qos_for(topic: Topic | str) -> QoSProfile:
    """The contract's QoS of a topic (a :class:`~train_advisory.io.topics.Topic` or its name):
    :data:`LATCHED` or :data:`STREAM`; a name outside the contract gets :data:`STREAM`."""
    latched = topic.latched if isinstance(topic, Topic) else topics.is_latched(topic)
    return LATCHED if latched else STREAM


TOPIC_STATE = topics.STATE.name
TOPIC_ENERGY = topics.ENERGY.name
TOPIC_WIND = topics.WIND.name
TOPIC_JOURNEY = topics.JOURNEY.name
TOPIC_PLAN = topics.PLAN.name
TOPIC_ADVICE = topics.ADVICE.name
TOPIC_DIAGNOSTICS = topics.DIAGNOSTICS.name
TOPIC_RUN_INFO = topics.RUN_INFO.name
TOPIC_CLOCK = topics.CLOCK.name


def stamp_s(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def to_stamp(seconds: float):
    from builtin_interfaces.msg import Time
    sec = math.floor(seconds)
    return Time(sec=int(sec), nanosec=int(round((seconds - sec) * 1e9)) % 1_000_000_000)


class ParameterSpec:
    """A declared parameter: default, description, optional range and validator."""

    def __init__(self, default, description: str, *, low: float | None = None, high: float | None = None,
                 check: Callable[[object], str | None] | None = None, read_only: bool = True):
        self.default, self.description, self.low, self.high = default, description, low, high
        self.check, self.read_only = check, read_only


def declare(node: Node, specs: dict[str, ParameterSpec]) -> dict:
    """Declare every parameter with a descriptor, validate the values given (--params-file,
    -p ...) and return them; a bad value raises ValueError naming the parameter (one line).

    An integer given for a float parameter (``rate: 10`` in a params file, ``-p rate:=10``) is
    taken as that float (rclpy alone would refuse it as the wrong type); the range check still
    applies. A parameter whose default is an empty list is a string array."""
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter

    overrides = getattr(node, "_parameter_overrides", None)   # rclpy's --params-file / -p values, by name
    values = {}
    for name, spec in specs.items():
        where = f"parameter {node.get_name()}.{name}"
        desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
        if isinstance(spec.default, float) and (spec.low is not None or spec.high is not None):
            desc.type = ParameterType.PARAMETER_DOUBLE
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(spec.low if spec.low is not None else -1e300),
                to_value=float(spec.high if spec.high is not None else 1e300), step=0.0)]
        given = overrides.get(name) if isinstance(overrides, dict) else None
        if given is not None:
            value = given.value
            if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
                overrides[name] = Parameter(name, value=value)
            problem = _type_problem(spec.default, value) or _problem(spec, value)
            if problem:
                raise ValueError(f"{where}: {problem}")
        try:
            if isinstance(spec.default, list) and not spec.default:
                value = node.declare_parameter(name, Parameter.Type.STRING_ARRAY, desc).value
                value = [] if value is None else list(value)
            else:
                value = node.declare_parameter(name, spec.default, desc).value
        except ParameterException as exc:   # a type or range rclpy refuses: one line, not a traceback
            raise ValueError(f"{where}: {exc}") from None
        problem = _problem(spec, value)
        if problem:
            raise ValueError(f"{where}: {problem}")
        values[name] = value

    def on_set(params):
        for p in params:
            spec = specs.get(p.name)
            if spec is not None:
                problem = _problem(spec, p.value)
                if problem:
                    return SetParametersResult(successful=False, reason=f"{p.name}: {problem}")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


def _type_problem(default, value) -> str | None:
    """The mismatch of a given value and the default's type (floats: see :func:`_problem`)."""
    if isinstance(default, bool):
        return None if isinstance(value, bool) else f"must be true or false, got {value!r}"
    if isinstance(default, int):
        return None if isinstance(value, int) and not isinstance(value, bool) else f"must be an integer, got {value!r}"
    if isinstance(default, str):
        return None if isinstance(value, str) else f"must be a string, got {value!r}"
    if isinstance(default, list):
        return None if isinstance(value, (list, tuple, array.array)) else f"must be a list, got {value!r}"
    return None


def _problem(spec: ParameterSpec, value) -> str | None:
    if isinstance(spec.default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"must be a finite number, got {value!r}"
        if spec.low is not None and value < spec.low:
            return f"must be >= {spec.low:g}, got {value:g}"
        if spec.high is not None and value > spec.high:
            return f"must be <= {spec.high:g}, got {value:g}"
    return spec.check(value) if spec.check else None


def spin_node(factory: Callable[[], Node], threads: int = 4) -> int:
    """The Jazzy entry pattern: init, spin a multi-threaded executor, clean shutdown."""
    rclpy.init(args=sys.argv)
    node = None
    try:
        node = factory()
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # a bad parameter or input file
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def spin_counting_errors(executor, node) -> None:
    """rclpy's thread of a node served beside asyncio: spins until shutdown; an exception out of
    the executor is counted (``node.count("ros_thread_errors", ...)``, on /diagnostics) and
    spinning resumes, instead of the thread ending silently."""
    while True:
        try:
            executor.spin()
            return
        except (ExternalShutdownException, KeyboardInterrupt):
            return
        except Exception as exc:  # noqa: BLE001 - the bridge outlives it
            node.count("ros_thread_errors", f"{type(exc).__name__}: {exc}")
            if not executor.context.ok():
                return
            time.sleep(0.05)


def serve_beside_asyncio(make_node: Callable[[], Node], serve) -> int:
    """The main of a node that serves a websocket on asyncio (the rosbridge and Foxglove
    endpoints): rclpy spins in its own thread (:func:`spin_counting_errors`), ``serve(node, stop)``
    runs in the main thread until SIGINT or SIGTERM sets ``stop``. A bad parameter or a port that
    is taken: a one-line error, exit 2; everything is shut down on the way out."""
    import asyncio
    import signal

    rclpy.init(args=sys.argv)
    node = executor = spinner = None
    try:
        node = make_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=spin_counting_errors, args=(executor, node), daemon=True)
        spinner.start()

        async def run():
            stop = asyncio.Event()
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, stop.set)
            await serve(node, stop)

        asyncio.run(run())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # a bad parameter
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:    # the port is taken
        print(f"error: cannot listen: {exc}", file=sys.stderr)
        return 2
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)
        if spinner is not None:
            spinner.join(timeout=5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


class EndpointNode(Node):
    """The ROS side the websocket endpoints share: parameters, subscriptions created on demand
    (``raw``: the serialised CDR bytes, for the Foxglove endpoint), failures counted and logged
    instead of raised into the executor, and the counts (``stats``, a dataclass with
    ``clients``, ``callback_errors``, ``ros_thread_errors``, ``request_errors``,
    ``handoff_dropped``, ``last_error`` and ``values()``) on /diagnostics as ``diagnostic_name``."""

    def __init__(self, name: str, params: dict, stats, diagnostic_name: str, *, raw: bool = False, **kwargs):
        super().__init__(name, **kwargs)
        self.p = declare(self, params)
        self.subs = {}
        self.lock = threading.Lock()
        self.stats = stats
        self.stats_lock = threading.Lock()
        self._raw = raw
        self._diagnostic_name = diagnostic_name
        self._reported = (0, 0)
        from diagnostic_msgs.msg import DiagnosticArray
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, qos_for(TOPIC_DIAGNOSTICS))
        self.create_timer(float(self.p["diagnostics_period_s"]), self.guarded("diagnostics", self.publish_diagnostics))

    def count(self, counter: str, text: str) -> None:
        """Count a failure and log it (one log line every 5 s at most)."""
        with self.stats_lock:
            setattr(self.stats, counter, getattr(self.stats, counter) + 1)
            self.stats.last_error = text[:300]
        self.get_logger().error(f"{counter.replace('_', ' ')}: {text}", throttle_duration_sec=5.0)

    def guarded(self, what: str, fn):
        """``fn`` as a ROS callback that logs and counts an exception instead of raising it into the
        executor (which would end the ROS thread)."""
        def run(*args):
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - the endpoint outlives a failing callback
                self.count("callback_errors", f"{what}: {type(exc).__name__}: {exc}")
        return run

    def ensure_subscription(self, topic: str, callback) -> None:
        """Subscribe ``callback(topic, message)`` to ``topic`` once (the contract's type and QoS)."""
        from train_advisory.io.web_policy import TOPIC_TYPES
        from train_advisory.ros.msg_json import message_class
        with self.lock:
            if topic not in self.subs:
                self.subs[topic] = self.create_subscription(
                    message_class(TOPIC_TYPES[topic]), topic,
                    self.guarded(f"message on {topic}", lambda m, t=topic: callback(t, m)), qos_for(topic),
                    raw=self._raw)

    def publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        s = self.stats
        failures, dropped = s.callback_errors + s.ros_thread_errors + s.request_errors, s.handoff_dropped
        new_failures, new_dropped = failures - self._reported[0], dropped - self._reported[1]
        self._reported = (failures, dropped)
        if new_failures or new_dropped:
            level = DiagnosticStatus.WARN
            message = (f"{new_failures} errors and {new_dropped} messages dropped since the last report "
                       f"(last error: {s.last_error or 'none'})")
        else:
            level, message = DiagnosticStatus.OK, f"{s.clients} clients"
        status = DiagnosticStatus(level=level, name=self._diagnostic_name, message=message, hardware_id="das",
                                  values=[KeyValue(key=k, value=v) for k, v in s.values().items()])
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
