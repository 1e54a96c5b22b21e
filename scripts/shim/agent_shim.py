#!/usr/bin/env python3
"""Speak for agent I of a running `swarmloc launch --external-agent I` swarm, directly
through iceoryx2 shared memory (the `iceoryx2` package from PyPI, 0.10.0).

On the wire this process does what `src/runtime/agent/flight.rs` does (the contract is
`docs/wire.md`): it opens the agent's services with the sizes the swarm created them
with, says ready with event id AGENT_BASE + I, publishes the true pose of tick 0 on
START (or on the first control), and for each control of tick t asks its *driver* what
was applied and measured, publishes `Truth` and `AgentSample` of tick t and notifies
`agents/event`. It exits on the lifecycle STOP event, SIGINT or SIGTERM, deleting its
ports and its node so no dead node is left behind.

The driver is any object with the two methods of `Driver` below; `ReplayDriver` answers
from a CSV file (`tick,bank_rad,snr[,true_x,true_y,true_psi]`). See
`scripts/shim/README.md`.

Exit codes: 0 after STOP or a signal, 1 when the driver fails or the swarm cannot be
joined, 2 for bad command-line input (including a malformed replay file).
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import math
import signal
import sys
import time
from dataclasses import dataclass
from typing import Dict, Optional, Protocol, Tuple

# --- the wire (common/src/wire.rs) -------------------------------------------------

PROTOCOL_VERSION = 2
MAX_AGENTS = 64


class READY_ID:  # noqa: N801 (mirrors wire::ready_id)
    ESTIMATOR = 0
    PLANNER = 1
    AGENT_BASE = 2


class LIFECYCLE:  # noqa: N801 (mirrors wire::lifecycle)
    START = 1
    STOP = 2
    RESEND = 3  # a restarted estimator joined: send the last sample again
    REPUBLISH = 4  # for the estimator only


# The Rust roles open the control and truth services with these subscriber buffer
# limits (src/runtime/ipc.rs RECORDER_TOPIC_BUFFER, SAMPLE_BUFFER) and 2 borrowed samples.
RECORDER_BUFFER = 260
SAMPLE_BUFFER = 16
# The agent's own control subscriber buffer (`ipc.control_subscriber(4)` in agent.rs).
CONTROL_BUFFER = 4
# How often the loop wakes at the latest (src/runtime/lifecycle.rs WAKE_PERIOD).
WAKE_PERIOD_MS = 100
# The launcher's iceoryx2 node name, and how often the shim looks for it in the run's
# node list (src/runtime/ipc.rs LAUNCHER_NODE, src/runtime/lifecycle.rs LauncherWatch).
LAUNCHER_NODE = "launcher"
LAUNCHER_CHECK_PERIOD_S = 0.25


def iceoryx2_prefix(run_id: str) -> str:
    return f"swl_{run_id}_"


# Every run's iceoryx2 root path (nodes, service configs, event sockets), on tmpfs
# (docs/wire.md, "Isolation and names"; `wire::ICEORYX2_ROOT`).
ICEORYX2_ROOT = "/dev/shm/iceoryx2/"


def valid_run_id(run_id: str) -> bool:
    return 0 < len(run_id) <= 40 and all(c.isascii() and (c.isalnum() or c == "-") for c in run_id)


class names:  # noqa: N801 (mirrors wire::names)
    @staticmethod
    def lifecycle(run_id: str) -> str:
        return f"swarmloc/{run_id}/lifecycle"

    @staticmethod
    def ready(run_id: str) -> str:
        return f"swarmloc/{run_id}/ready"

    @staticmethod
    def control(run_id: str) -> str:
        return f"swarmloc/{run_id}/control"

    @staticmethod
    def control_event(run_id: str) -> str:
        return f"swarmloc/{run_id}/control/event"

    @staticmethod
    def sample(run_id: str, i: int) -> str:
        return f"swarmloc/{run_id}/agent/{i}/sample"

    @staticmethod
    def truth(run_id: str, i: int) -> str:
        return f"swarmloc/{run_id}/agent/{i}/truth"

    @staticmethod
    def agents_event(run_id: str) -> str:
        return f"swarmloc/{run_id}/agents/event"


class AgentSample(ctypes.Structure):
    """Agent → estimator, recorder: what agent `agent_idx` applied and measured at `tick`."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("tick", ctypes.c_uint32),
        ("agent_idx", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("bank_rad", ctypes.c_double),
        ("snr", ctypes.c_double),
        ("stamp_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarmloc::AgentSample"


class Control(ctypes.Structure):
    """Planner → agents: every agent's bank angle for `tick` (entries >= n_agents are 0)."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("tick", ctypes.c_uint32),
        ("n_agents", ctypes.c_uint32),
        ("plan_us", ctypes.c_uint32),  # the planning step's time (µs), latency only
        ("stamp_ns", ctypes.c_uint64),
        ("bank_rad", ctypes.c_double * MAX_AGENTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarmloc::Control"


class Truth(ctypes.Structure):
    """Agent → recorder: the true pose (x m, y m, psi rad) at the end of `tick`; all NaN = unknown."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("tick", ctypes.c_uint32),
        ("agent_idx", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("stamp_ns", ctypes.c_uint64),
        ("pose", ctypes.c_double * 3),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarmloc::Truth"


# The documented layouts (docs/wire.md); a mismatch here is a protocol change.
for _t, _size, _offsets in [
    (AgentSample, 40, {"tick": 4, "agent_idx": 8, "bank_rad": 16, "snr": 24, "stamp_ns": 32}),
    (Control, 24 + 8 * MAX_AGENTS, {"n_agents": 8, "stamp_ns": 16, "bank_rad": 24}),
    (Truth, 48, {"stamp_ns": 16, "pose": 24}),
]:
    assert ctypes.sizeof(_t) == _size, f"{_t.type_name()} is {ctypes.sizeof(_t)} B, expected {_size}"
    assert ctypes.alignment(_t) == 8, f"{_t.type_name()} is not 8-aligned"
    for _f, _o in _offsets.items():
        assert getattr(_t, _f).offset == _o, f"{_t.type_name()}.{_f} at {getattr(_t, _f).offset}, expected {_o}"
assert sys.byteorder == "little", "the wire is little-endian (docs/wire.md)"


def now_ns() -> int:
    """CLOCK_MONOTONIC in ns, like the Rust side's stamps."""
    return time.monotonic_ns()


def validate_control(c: Control, min_tick: int, n_agents: int) -> Optional[str]:
    """Why a control is rejected (wire::Control::validate), or None."""
    if c.version != PROTOCOL_VERSION:
        return f"protocol version {c.version}, expected {PROTOCOL_VERSION}"
    if c.tick < min_tick:
        return f"tick {c.tick} is stale (wanted {min_tick} or later)"
    if c.n_agents != n_agents:
        return f"agent count {c.n_agents} does not fit {n_agents} agents"
    if not all(math.isfinite(c.bank_rad[k]) for k in range(n_agents)):
        return "`bank_rad` is not finite"
    return None


# --- drivers ------------------------------------------------------------------------

Pose = Tuple[float, float, float]


class DriverError(Exception):
    """A driver cannot answer; the shim ends with this one-line message."""


@dataclass(frozen=True)
class Answer:
    """What the vehicle did during tick t: the bank angle it applied (rad), the SNR it
    measured at the end of the tick, and its true pose then if known."""

    bank_rad: float
    snr: float
    true_pose: Optional[Pose] = None


class Driver(Protocol):
    """What the shim asks the vehicle. Both methods may block (a real vehicle flies the
    tick); raise `DriverError` to end the shim with a message."""

    def start(self) -> Optional[Pose]:
        """The true pose before any command (tick 0), or None if unknown."""

    def step(self, tick: int, bank_rad: float) -> Answer:
        """Fly tick `tick` (>= 1) with the commanded bank angle `bank_rad`."""


class ReplayDriver:
    """Answers from a CSV file, one line per tick: `tick,bank_rad,snr[,true_x,true_y,true_psi]`.

    Blank lines, lines starting with `#` and a first line starting with `tick` (a
    header) are skipped. The tick-0 line, if any, gives only the pose (`0,,,x,y,psi`);
    without it the pose of tick 0 is unknown. A line without the three pose columns
    (or with all three empty) means the pose is unknown (published as all NaN). The
    file is read and checked whole before the shim joins; numbers are parsed with
    Python's `float`, which is exact for the shortest round-trip text Rust writes.
    """

    def __init__(self, path: str):
        self.rows: Dict[int, Tuple[Optional[float], Optional[float], Optional[Pose]]] = {}
        try:
            with open(path, encoding="utf-8") as f:
                lines = f.read().splitlines()
        except (OSError, UnicodeDecodeError) as e:
            raise DriverError(f"cannot read the replay file {path}: {e}") from None
        for n, line in enumerate(lines, start=1):
            text = line.strip()
            if not text or text.startswith("#") or (n == 1 and text.startswith("tick")):
                continue
            try:
                tick, row = self._parse(text)
            except ValueError as e:
                raise DriverError(f"{path}:{n}: {e}: {text[:80]!r}") from None
            if tick in self.rows:
                raise DriverError(f"{path}:{n}: tick {tick} given twice")
            self.rows[tick] = row

    @staticmethod
    def _parse(text: str):
        f = [c.strip() for c in text.split(",")]
        if len(f) not in (3, 6):
            raise ValueError(f"{len(f)} columns, expected 3 or 6")
        try:
            tick = int(f[0])
        except ValueError:
            raise ValueError(f"tick {f[0]!r} is not an integer") from None
        if not 0 <= tick < 2**32:
            raise ValueError(f"tick {tick} is out of range")

        def num(name: str, s: str) -> float:
            try:
                v = float(s)
            except ValueError:
                raise ValueError(f"`{name}` {s!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"`{name}` is not finite")
            return v

        if tick == 0 and f[1] == "" and f[2] == "":
            bank, snr = None, None
        else:
            bank, snr = num("bank_rad", f[1]), num("snr", f[2])
        pose = None
        if len(f) == 6 and any(f[3:]):
            pose = (num("true_x", f[3]), num("true_y", f[4]), num("true_psi", f[5]))
        return tick, (bank, snr, pose)

    def start(self) -> Optional[Pose]:
        row = self.rows.get(0)
        return row[2] if row else None

    def step(self, tick: int, bank_rad: float) -> Answer:
        row = self.rows.get(tick)
        if row is None or row[0] is None:
            raise DriverError(f"the replay file has no line for tick {tick}")
        return Answer(row[0], row[1], row[2])


# --- the agent ----------------------------------------------------------------------


class Flight:
    """The per-control part of the agent loop of src/runtime/agent/flight.rs, shared by
    this shim and agent_shim_zenoh.py: whatever carries the messages, a control is
    checked, flown through the driver tick by tick, and its true pose and sample are
    published with `publish_truth(tick, pose)` and `publish_sample(AgentSample)`."""

    def __init__(self, name: str, i: int, n_agents: int, ticks: Optional[int], driver: Driver,
                 publish_truth, publish_sample):
        self.name, self.i, self.n_agents, self.ticks, self.driver = name, i, n_agents, ticks, driver
        self.publish_truth, self.publish_sample = publish_truth, publish_sample
        self.tick, self.held = 0, 0.0
        self.prior_sent = False
        self.last_sample: Optional[AgentSample] = None  # the sample of the last tick flown, for RESEND

    def _send_prior(self) -> None:
        pose = self.driver.start()
        check_pose(pose, "the driver's pose of tick 0")
        self.publish_truth(0, pose)
        self.prior_sent = True

    def start(self) -> bool:
        """START came: the true pose of tick 0, once. Whether it went out now."""
        if self.prior_sent:
            return False
        self._send_prior()
        return True

    def control(self, c: Control, started: bool) -> bool:
        """Flies control `c`; False when it is dropped (the control just flown, again,
        or a rejected one, which is logged)."""
        if self.tick > 0 and c.tick == self.tick:
            # The control just flown, again: a restarted planner replanned.
            return False
        why = validate_control(c, self.tick + 1, self.n_agents)
        if why is not None:
            print(f"{self.name}: rejected a control: {why}", file=sys.stderr)
            return False
        if self.ticks is not None and c.tick > self.ticks:
            print(f"{self.name}: rejected a control for tick {c.tick} (the last is {self.ticks})", file=sys.stderr)
            return False
        if not self.prior_sent and not started and c.tick > 1:
            # No START seen and a control past tick 1: this shim was (re)started into a
            # running swarm. It joins at this tick; the ticks before are the estimator's
            # missing samples (src/runtime/agent/stdio.rs does the same).
            print(f"{self.name}: joining the running swarm at tick {c.tick}", file=sys.stderr)
            self.tick, self.held, self.prior_sent = c.tick - 1, c.bank_rad[self.i], True
        if not self.prior_sent:
            # START can reach this agent after the first control, which implies it.
            self._send_prior()
        # Ticks the planner skipped (--pace realtime), or missed over a link that was
        # down, are flown with the held command, each with its true pose; only the
        # control's own tick gets a sample (the estimator closed the earlier ones).
        while self.tick < c.tick:
            bank = c.bank_rad[self.i] if self.tick + 1 == c.tick else self.held
            a = self.driver.step(self.tick + 1, bank)
            check_answer(a, self.tick + 1)
            self.tick += 1
            self.held = bank
            self.publish_truth(self.tick, a.true_pose)
            if self.tick == c.tick:
                s = AgentSample(PROTOCOL_VERSION, self.tick, self.i, 0, a.bank_rad, a.snr, now_ns())
                self.publish_sample(s)
                self.last_sample = s
        return True


class Shim:
    """Agent `i` of run `run_id` with `n_agents` agents, on iceoryx2. `open()` creates
    the node and ports; `close()` deletes them (always call it: a node left to the
    interpreter's exit stays behind as a dead node)."""

    def __init__(self, run_id: str, i: int, n_agents: int, driver: Driver, ticks: Optional[int] = None):
        self.run_id, self.i, self.n_agents, self.driver, self.ticks = run_id, i, n_agents, driver, ticks
        self.name = f"agent-{i}"
        self._stop_signal = False
        self._objects = []  # every iceoryx2 object, in creation order

    def _keep(self, obj):
        self._objects.append(obj)
        return obj

    def open(self) -> None:
        import iceoryx2 as iox2

        self.iox2 = iox2
        iox2.set_log_level(iox2.LogLevel.Error)
        config = iox2.config.default()
        config.global_cfg.prefix = iox2.FileName.new(iceoryx2_prefix(self.run_id))
        config.global_cfg.root_path = iox2.Path.new(ICEORYX2_ROOT)
        self.node = self._keep(
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(self.name))
            .config(config)
            # Signals are handled here (a flag checked every wake), not by iceoryx2.
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        n, run = self.n_agents, self.run_id
        # The sizes of src/runtime/ipc.rs: the swarm created every service with them, and
        # `open` fails (naming the service) if the swarm was created for other sizes.
        lifecycle = self._event(names.lifecycle(run), 1, n + 2)
        ready = self._event(names.ready(run), n + 2, 1)
        control = self._pubsub(names.control(run), Control, 1, n + 2, RECORDER_BUFFER)
        control_event = self._event(names.control_event(run), 2, n + 2)
        sample = self._pubsub(names.sample(run, self.i), AgentSample, 1, 1, SAMPLE_BUFFER)
        truth = self._pubsub(names.truth(run, self.i), Truth, 1, 1, RECORDER_BUFFER)
        agents_event = self._event(names.agents_event(run), 2 * n, 1)

        self.life_listener = self._keep(lifecycle.listener_builder().create())
        self.ready_notifier = self._keep(ready.notifier_builder().create())
        self.control_sub = self._keep(control.subscriber_builder().buffer_size(CONTROL_BUFFER).create())
        self.control_listener = self._keep(control_event.listener_builder().create())
        self.sample_pub = self._sole_publisher(sample, names.sample(run, self.i))
        self.truth_pub = self._sole_publisher(truth, names.truth(run, self.i))
        self.notifier = self._keep(agents_event.notifier_builder().create())
        self.waitset = self._keep(
            iox2.WaitSetBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
        )
        self._keep(self.waitset.attach_notification(self.life_listener))
        self._keep(self.waitset.attach_notification(self.control_listener))
        # The services exist (`open` above fails without a swarm); their launcher must
        # be alive too (a killed one leaves them behind).
        self.launcher = self.launcher_pid()
        if self.launcher is None:
            raise DriverError(
                f"no launcher runs the run {run} (start this shim after `swarmloc launch` has printed what to open)"
            )

    def launcher_pid(self) -> Optional[int]:
        """The pid of the run's live launcher (its node alive in the run's node list),
        or None: iceoryx2 sees a node as dead as soon as its process is."""
        iox2 = self.iox2
        for state in iox2.Node.list(iox2.ServiceType.Ipc, self.node.config):
            if isinstance(state, iox2.NodeState.Alive):
                details = state._0.details
                if details is not None and details.name.as_str() == LAUNCHER_NODE:
                    return details.process_id
        return None

    def _sole_publisher(self, service, name: str):
        """The one publisher an agent's service allows: a second live one is refused. A
        killed predecessor's slot is freed by the dead-node cleanup of node creation; if
        another process is mid-cleanup, wait for it once and retry."""
        iox2 = self.iox2
        try:
            return self._keep(service.publisher_builder().create())
        except Exception:  # PublisherCreateError: the slot is taken
            self.node.blocking_cleanup_dead_nodes(iox2.Duration.from_millis(500))
        try:
            return self._keep(service.publisher_builder().create())
        except Exception as e:
            raise DriverError(
                f"{name} already has its one publisher, alive: refusing a second ({type(e).__name__}: {e})"
            ) from None

    def _max_nodes(self) -> int:
        return self.n_agents + 3

    def _event(self, name: str, max_notifiers: int, max_listeners: int):
        iox2 = self.iox2
        try:
            return self._keep(
                self.node.service_builder(iox2.ServiceName.new(name))
                .event()
                .max_notifiers(max_notifiers)
                .max_listeners(max_listeners)
                .max_nodes(self._max_nodes())
                .event_id_max_value(self.n_agents + READY_ID.AGENT_BASE)
                .open()
            )
        except Exception as e:  # iceoryx2's EventOpenError and kin
            raise DriverError(f"failed to open the event service {name}: {type(e).__name__}: {e}") from None

    def _pubsub(self, name: str, payload, max_publishers: int, max_subscribers: int, max_buffer: int):
        iox2 = self.iox2
        try:
            return self._keep(
                self.node.service_builder(iox2.ServiceName.new(name))
                .publish_subscribe(payload)
                .max_publishers(max_publishers)
                .max_subscribers(max_subscribers)
                .max_nodes(self._max_nodes())
                .history_size(0)
                .subscriber_max_buffer_size(max_buffer)
                .subscriber_max_borrowed_samples(2)
                .open()
            )
        except Exception as e:  # iceoryx2's PublishSubscribeOpenError and kin
            raise DriverError(f"failed to open the service {name}: {type(e).__name__}: {e}") from None

    def close(self) -> None:
        """Deletes every port, the waitset, the services and the node, newest first."""
        while self._objects:
            obj = self._objects.pop()
            delete = getattr(obj, "delete", None)
            if delete is not None:
                try:
                    delete()
                except Exception as e:  # keep deleting the rest
                    print(f"{self.name}: failed to delete {type(obj).__name__}: {e}", file=sys.stderr)
            del obj
        for attr in [
            "waitset", "life_listener", "ready_notifier", "control_sub", "control_listener",
            "sample_pub", "truth_pub", "notifier", "node",
        ]:
            self.__dict__.pop(attr, None)
        gc.collect()

    def request_stop(self, *_):
        self._stop_signal = True

    def _publish_truth(self, tick: int, pose: Optional[Pose]) -> None:
        p = pose if pose is not None else (math.nan, math.nan, math.nan)
        t = Truth(PROTOCOL_VERSION, tick, self.i, 0, 0, (ctypes.c_double * 3)(*p))
        t.stamp_ns = now_ns()
        self.truth_pub.send_copy(t)

    def run(self) -> int:
        """The loop of src/runtime/agent/flight.rs over iceoryx2; returns the last tick."""
        iox2 = self.iox2
        self.ready_notifier.notify_with_custom_event_id(iox2.EventId.new(READY_ID.AGENT_BASE + self.i))
        flight = Flight(self.name, self.i, self.n_agents, self.ticks, self.driver,
                        self._publish_truth, self.sample_pub.send_copy)
        started = stopped = False
        timeout = iox2.Duration.from_millis(WAKE_PERIOD_MS)
        next_check = time.monotonic() + LAUNCHER_CHECK_PERIOD_S
        while True:
            _, result = self.waitset.wait_and_process_with_timeout(timeout)
            if self._stop_signal or result in (iox2.WaitSetRunResult.Interrupt, iox2.WaitSetRunResult.TerminationRequest):
                print(f"{self.name}: terminated by a signal after tick {flight.tick}", file=sys.stderr)
                return flight.tick
            events = list(self.life_listener.try_wait())
            # A launcher gone without STOP (killed, crashed): end with an error. One
            # that sent STOP and then ended is not one.
            if time.monotonic() >= next_check and not any(a.id.as_value == LIFECYCLE.STOP for a in events):
                next_check = time.monotonic() + LAUNCHER_CHECK_PERIOD_S
                if self.launcher_pid() != self.launcher:
                    raise DriverError(
                        f"the launcher (pid {self.launcher}) is gone: it ended without STOP "
                        f"(its iceoryx2 node is no longer alive)"
                    )
            for a in events:
                eid = a.id.as_value
                if eid == LIFECYCLE.START:
                    started = True
                elif eid == LIFECYCLE.STOP:
                    stopped = True
                elif eid == LIFECYCLE.RESEND:
                    if flight.last_sample is not None:
                        flight.last_sample.stamp_ns = now_ns()
                        self.sample_pub.send_copy(flight.last_sample)
                        self.notifier.notify()
                elif eid == LIFECYCLE.REPUBLISH:
                    pass
                else:
                    print(f"{self.name}: ignoring unknown lifecycle event {eid}", file=sys.stderr)
            if stopped:
                print(f"{self.name}: stopped after tick {flight.tick}", file=sys.stderr)
                return flight.tick
            if started and flight.start():
                self.notifier.notify()
            self.control_listener.try_wait()
            while True:
                sample = self.control_sub.receive()
                if sample is None:
                    break
                # Copy out of shared memory and give the sample back at once.
                c = Control.from_buffer_copy(ctypes.string_at(sample.payload_ptr, ctypes.sizeof(Control)))
                sample.delete()
                if flight.control(c, started):
                    self.notifier.notify()


def is_finite_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_pose(pose, what: str) -> None:
    if pose is None:
        return
    if not isinstance(pose, (tuple, list)) or len(pose) != 3 or not all(is_finite_number(v) for v in pose):
        raise DriverError(f"{what} is not three finite floats: {pose!r}")


def check_answer(a, tick: int) -> None:
    """What a driver returns is checked before anything is sent."""
    if not isinstance(a, Answer):
        raise DriverError(f"the driver's answer for tick {tick} is not an Answer: {a!r}")
    for name, v in [("bank_rad", a.bank_rad), ("snr", a.snr)]:
        if not is_finite_number(v):
            raise DriverError(f"the driver's `{name}` for tick {tick} is not a finite number: {v!r}")
    check_pose(a.true_pose, f"the driver's true pose for tick {tick}")


# --- command line -------------------------------------------------------------------


def parse_args(argv, has_driver=False):
    p = argparse.ArgumentParser(
        description="Speak for agent I of a running `swarmloc launch --external-agent I` over iceoryx2.",
    )
    p.add_argument("--run-id", required=True, help="the launcher's run id (its --run-id)")
    p.add_argument("--id", type=int, required=True, help="this agent's index (0-based)")
    p.add_argument(
        "--agents",
        type=int,
        required=True,
        help="the scenario's agent count (sizes the services; every control must carry it)",
    )
    p.add_argument(
        "--ticks",
        type=int,
        help="the scenario's tick count: controls for later ticks are rejected (default: not checked)",
    )
    p.add_argument("--replay", metavar="CSV", help="answer from tick,bank_rad,snr[,true_x,true_y,true_psi]")
    a = p.parse_args(argv)
    if a.replay is None and not has_driver:
        p.error("a driver is needed: `--replay CSV`")
    if not valid_run_id(a.run_id):
        p.error(f"`--run-id` must be 1 to 40 letters, digits or `-`, got {a.run_id!r}")
    if not 1 <= a.agents <= MAX_AGENTS:
        p.error(f"`--agents` must be 1 to {MAX_AGENTS}, got {a.agents}")
    if not 0 <= a.id < a.agents:
        p.error(f"`--id` must be < {a.agents} agents, got {a.id}")
    return a


def main(argv=None, make_driver=None) -> int:
    """Runs the shim; `make_driver(args)` builds the driver (default: `ReplayDriver`)."""
    args = parse_args(argv, make_driver is not None)
    name = f"agent-{args.id}"
    try:
        driver = make_driver(args) if make_driver else ReplayDriver(args.replay)
    except DriverError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    shim = Shim(args.run_id, args.id, args.agents, driver, args.ticks)
    signal.signal(signal.SIGINT, shim.request_stop)
    signal.signal(signal.SIGTERM, shim.request_stop)
    try:
        shim.open()
        shim.run()
        return 0
    except DriverError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # an iceoryx2 failure: one line, not a traceback
        print(f"{name}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        shim.close()


if __name__ == "__main__":
    sys.exit(main())
