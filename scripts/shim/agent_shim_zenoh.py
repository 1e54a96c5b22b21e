#!/usr/bin/env python3
"""Speak for agent I of a `swarmloc launch --remote-agent I --listen ENDPOINT` swarm
from another host, over Zenoh (the `eclipse-zenoh` package from PyPI, 1.10.2).

The remote end of the link in Python: what `swarmloc agent --id I --connect ENDPOINT`
does (src/runtime/agent/remote.rs), with the wire types, checks and drivers of
`agent_shim.py` beside it (which needs no iceoryx2 for that). Key expressions and
payloads: docs/wire.md, "Over Zenoh". It declares its subscriptions (the verdict on
`swarmloc/<run-id>/agent/<i>/link/<zid>/verdict` among them), then its liveliness
token `swarmloc/<run-id>/agent/<i>/link/<zid>` (`<zid>` its session's id): its claim
on index i. Once the ground station grants it, it answers each control through its
driver and publishes `Truth` and `AgentSample` of the tick, each with its session id
attached. A claim the ground station refuses (another live link holds index i) is
said at once in the ground station's one line; the shim then flies nothing and exits
with that line (status 1) after `--link-timeout-s` or at STOP, unless the holder's
link closes first and the index is granted to it. It exits on STOP, SIGINT or
SIGTERM, after `--link-timeout-s` without the ground station, or at once (status 1)
when a ground station it was linked to is gone (its endpoint refuses connections: the
launcher ended without STOP).

Exit codes: 0 after STOP or a signal, 1 when the driver or the link fails, 2 for bad
command-line input (including a malformed replay file).
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import queue
import signal
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from agent_shim import (  # noqa: E402 (the shared wire, beside this file)
    LIFECYCLE,
    MAX_AGENTS,
    PROTOCOL_VERSION,
    Control,
    DriverError,
    Flight,
    ReplayDriver,
    Truth,
    names,
    now_ns,
    valid_run_id,
)

WAKE_PERIOD_S = 0.1
# Without the ground station: how often its endpoint is probed, and how long a probe
# waits (src/runtime/agent/remote.rs PROBE_PERIOD, src/runtime/remote/link.rs PROBE_TIMEOUT).
PROBE_PERIOD_S = 0.5
PROBE_TIMEOUT_S = 0.5


def reach(endpoint: str):
    """What a plain TCP connection to the endpoint's address finds, as
    `runtime::remote::link::reach`: "listening", "refused", "unreachable", "timed out"
    or "unknown", and a clause for an error message."""
    import errno
    import socket

    proto, _, rest = endpoint.partition("/")
    addr = rest.split("?")[0].split("#")[0]
    host, _, port = addr.rpartition(":")
    host = host.strip("[]")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return "unknown", f"{endpoint} cannot be probed"
    try:
        with socket.create_connection((host, int(port)), timeout=PROBE_TIMEOUT_S):
            pass
        return "listening", (
            f"a process listens at {endpoint} but no Zenoh session opened: the ground station refused this end "
            "(a wrong user name or password, a certificate authority it does not trust, or `tcp/` against a "
            '`tls/` listener: README, "Troubleshooting a link")'
        )
    except ConnectionRefusedError:
        return "refused", (
            f"connection refused at {endpoint}: nothing listens there (the launcher is not started, has ended, "
            "or listens on another address)"
        )
    except socket.timeout:
        return "timed out", (
            f"no answer from {endpoint} within {PROBE_TIMEOUT_S} s (its host is down, or a firewall drops the connection)"
        )
    except OSError as e:
        if e.errno in (errno.EHOSTUNREACH, errno.ENETUNREACH):
            return "unreachable", f"{endpoint} is unreachable ({e.strerror})"
        return "unknown", f"{endpoint}: {e}"
# The lease the Rust ends set when the configuration file leaves Zenoh's 10 s.
DEFAULT_LEASE_MS = 2000


# The file names a Zenoh configuration may hold; relative ones are resolved against
# the configuration file's directory (src/runtime/remote/link.rs PATH_KEYS).
PATH_KEYS = [
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
]


class ConfigError(Exception):
    """A Zenoh configuration that cannot be used (exit 2, one line)."""


def config(connect: str, path):
    """The remote end's Zenoh configuration, as `runtime::remote::link::config`: a file
    it names that is not there is a ConfigError naming the key and the path."""
    import json

    import zenoh

    if path:
        try:
            c = zenoh.Config.from_file(path)
        except Exception as e:
            raise ConfigError(f"the Zenoh config {path} cannot be used: {' '.join(str(e).split())}") from None
    else:
        c = zenoh.Config()
    if path:
        base = os.path.dirname(os.path.abspath(path))
        for key in PATH_KEYS:
            try:
                value = json.loads(c.get_json(key))
            except Exception:  # not set
                continue
            if not (isinstance(value, str) and value):
                continue
            resolved = value if os.path.isabs(value) else os.path.join(base, value)
            if not os.path.isfile(resolved):
                raise ConfigError(
                    f"the Zenoh config {path} names {key} = {json.dumps(value)}, but {resolved} is not a file "
                    "(relative paths are relative to the config file's directory)"
                )
            c.insert_json5(key, json.dumps(resolved))
    for key, value in [
        ("mode", '"peer"'),
        ("scouting/multicast/enabled", "false"),
        ("scouting/gossip/enabled", "false"),
        ("connect/endpoints", f'["{connect}"]'),
        ("listen/endpoints", "[]"),
        ("connect/timeout_ms", "-1"),
        ("connect/exit_on_failure", "false"),
        ("connect/retry", '{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}'),
    ]:
        c.insert_json5(key, value)
    if c.get_json("transport/link/tx/lease").strip() == "10000":
        c.insert_json5("transport/link/tx/lease", str(DEFAULT_LEASE_MS))
    return c


class ZenohShim:
    def __init__(self, args, driver):
        self.run_id, self.i, self.n_agents, self.ticks = args.run_id, args.id, args.agents, args.ticks
        self.args, self.driver = args, driver
        self.name = f"agent-{self.i}"
        self.q: queue.Queue = queue.Queue()
        self._stop_signal = False
        self.session = None

    def request_stop(self, *_):
        self._stop_signal = True

    def open(self):
        import zenoh

        self.zenoh = zenoh
        self.session = zenoh.open(config(self.args.connect, self.args.zenoh_config))
        s, q, run = self.session, self.q, self.run_id
        # This link's id (its session's ZID, as Zenoh prints it): in its token's key and
        # attached to every message (src/runtime/remote/link.rs, link_id).
        self.link_id = str(s.zid())
        self.attachment = self.link_id.encode()
        self.subs = [
            s.declare_subscriber(names.control(run), lambda m: q.put(("control", m.payload.to_bytes()))),
            s.declare_subscriber(names.lifecycle(run), lambda m: q.put(("event", m.payload.to_bytes()))),
            # Before the token: the verdict's subscription reaches the ground station first.
            s.declare_subscriber(
                f"swarmloc/{run}/agent/{self.i}/link/{self.link_id}/verdict",
                lambda m: q.put(("verdict", m.payload.to_bytes())),
            ),
            s.liveliness().declare_subscriber(
                f"swarmloc/{run}/ground",
                lambda m: q.put(("ground", m.kind == zenoh.SampleKind.PUT)),
                history=True,
            ),
        ]
        pub = lambda key: s.declare_publisher(  # noqa: E731
            key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self.sample_pub = pub(names.sample(run, self.i))
        self.truth_pub = pub(names.truth(run, self.i))
        print(f"{self.name}: linking to the ground station at {self.args.connect}", file=sys.stderr)

    def close(self):
        if self.session is not None:
            self.session.close()
            self.session = None

    def _publish_truth(self, tick, pose):
        if not self.granted:
            return
        p = pose if pose is not None else (math.nan, math.nan, math.nan)
        t = Truth(PROTOCOL_VERSION, tick, self.i, 0, now_ns(), (ctypes.c_double * 3)(*p))
        self.truth_pub.put(bytes(t), attachment=self.attachment)

    def _publish_sample(self, s):
        if self.granted:
            self.sample_pub.put(bytes(s), attachment=self.attachment)

    def run(self) -> int:
        """The loop of src/runtime/agent/flight.rs (`fly_over`) over Zenoh; returns the
        last tick."""
        self.granted = False
        self.token = self.session.liveliness().declare_token(
            f"swarmloc/{self.run_id}/agent/{self.i}/link/{self.link_id}"
        )
        flight = Flight(self.name, self.i, self.n_agents, self.ticks, self.driver,
                        self._publish_truth, self._publish_sample)
        started = stopped = False
        # The ground station's line refusing this link's claim and when it came; since
        # when the ground station is there without having answered the claim; the
        # swarm's messages that came before the answer (each subscription's callback
        # runs in a thread of its own here, so the verdict can be handed over after
        # START and the first control: START and RESEND are kept, and the newest
        # control, an older one being of a closed tick; all taken once granted).
        refused, refused_since, unanswered_since = None, None, None
        pending_events, pending_control = [], None
        ground, gone_since = False, time.monotonic()
        # Once linked, a ground station that nothing listens for any more is gone.
        linked_once, next_probe, last_reach = False, time.monotonic(), None
        while True:
            msgs = []
            try:
                msgs.append(self.q.get(timeout=WAKE_PERIOD_S))
                while True:
                    msgs.append(self.q.get_nowait())
            except queue.Empty:
                pass
            if self._stop_signal:
                print(f"{self.name}: terminated by a signal after tick {flight.tick}", file=sys.stderr)
                return flight.tick
            controls = []
            while msgs:
                kind, value = msgs.pop(0)
                if kind == "ground":
                    if value and not ground:
                        linked_once, last_reach = True, None
                        print(f"{self.name}: linked to the ground station at {self.args.connect}", file=sys.stderr)
                    if not value and ground:
                        print(f"{self.name}: lost the ground station at {self.args.connect}", file=sys.stderr)
                        gone_since = time.monotonic()
                        # The ground station releases the index after the lease; back,
                        # this link claims it again.
                        self.granted = False
                    if value and not self.granted and refused is None and unanswered_since is None:
                        unanswered_since = time.monotonic()
                    ground = value
                elif kind == "verdict":
                    text = value.decode("utf-8", "replace")
                    if text == "granted":
                        if not self.granted and refused is not None:
                            print(f"{self.name}: the ground station now takes this link for agent {self.i} "
                                  "(the link holding it closed)", file=sys.stderr)
                        if not self.granted:
                            kept = pending_events + ([("control", pending_control)] if pending_control else [])
                            msgs[:0], pending_events, pending_control = kept, [], None
                        self.granted, refused, unanswered_since = True, None, None
                    elif text.startswith("refused: "):
                        self.granted, unanswered_since = False, None
                        pending_events, pending_control = [], None
                        if refused is None:
                            refused, refused_since = text[len("refused: "):], time.monotonic()
                            print(f"{self.name}: {refused}", file=sys.stderr)
                    else:
                        print(f"{self.name}: rejected a verdict that is neither `granted` nor `refused: …`: "
                              f"{text!r}", file=sys.stderr)
                elif not self.granted and (kind == "control" or (
                        kind == "event" and value != LIFECYCLE.STOP.to_bytes(8, "little"))):
                    # Not this link's swarm until the index is granted: refused, it flies
                    # nothing; before any answer, kept.
                    if refused is None:
                        if kind == "control":
                            pending_control = value
                        elif (kind, value) not in pending_events:
                            pending_events.append((kind, value))
                    continue
                elif kind == "event":
                    if len(value) != 8:
                        print(f"{self.name}: rejected a lifecycle event that is not 8 bytes", file=sys.stderr)
                        continue
                    eid = int.from_bytes(value, "little")
                    if eid == LIFECYCLE.START:
                        started = True
                    elif eid == LIFECYCLE.STOP:
                        stopped = True
                    elif eid == LIFECYCLE.RESEND and flight.last_sample is not None:
                        flight.last_sample.stamp_ns = now_ns()
                        self._publish_sample(flight.last_sample)
                elif len(value) == ctypes.sizeof(Control):
                    controls.append(Control.from_buffer_copy(value))
                else:
                    print(f"{self.name}: rejected a control of {len(value)} bytes", file=sys.stderr)
            if refused is not None and not self.granted:
                if stopped:
                    raise DriverError(f"{refused} (the run ended with this link refused)")
                if time.monotonic() - refused_since > self.args.link_timeout_s:
                    raise DriverError(
                        f"{refused} (that link was still there after {self.args.link_timeout_s:g} s, `--link-timeout-s`)"
                    )
            if (unanswered_since is not None and not self.granted
                    and time.monotonic() - unanswered_since > self.args.link_timeout_s):
                raise DriverError(
                    f"the ground station at {self.args.connect} did not answer this link's claim on agent {self.i} "
                    f"within {self.args.link_timeout_s} s (`--link-timeout-s`; a ground station of an older swarmloc?)"
                )
            if not ground and not stopped and time.monotonic() >= next_probe:
                kind, why = reach(self.args.connect)
                next_probe = time.monotonic() + PROBE_PERIOD_S
                if linked_once and kind == "refused":
                    raise DriverError(
                        f"the ground station at {self.args.connect} is gone: its link closed and nothing listens "
                        "there any more (connection refused); its launcher ended without STOP"
                    )
                last_reach = why
            if not ground and not stopped and time.monotonic() - gone_since > self.args.link_timeout_s:
                why = f": {last_reach}" if last_reach else ""
                raise DriverError(
                    f"no ground station at {self.args.connect} for {self.args.link_timeout_s} s (`--link-timeout-s`){why}"
                )
            if stopped:
                print(f"{self.name}: stopped after tick {flight.tick}", file=sys.stderr)
                return flight.tick
            if started:
                flight.start()
            for c in controls:
                flight.control(c, started)


def parse_args(argv):
    p = argparse.ArgumentParser(description="Speak for remote agent I of a `swarmloc launch` over Zenoh.")
    p.add_argument("--run-id", required=True, help="the launcher's run id (its --run-id)")
    p.add_argument("--id", type=int, required=True, help="this agent's index (0-based)")
    p.add_argument("--agents", type=int, required=True, help="the scenario's agent count")
    p.add_argument("--ticks", type=int, help="the scenario's tick count (default: not checked)")
    p.add_argument("--connect", required=True, help="the ground station's endpoint (its --listen)")
    p.add_argument("--zenoh-config", help="a Zenoh configuration file (TLS, user/password)")
    p.add_argument("--link-timeout-s", type=float, default=30.0, help="how long to wait for the ground station")
    p.add_argument("--replay", metavar="CSV", required=True, help="answer from tick,bank_rad,snr[,true_x,true_y,true_psi]")
    a = p.parse_args(argv)
    if not valid_run_id(a.run_id):
        p.error(f"`--run-id` must be 1 to 40 letters, digits or `-`, got {a.run_id!r}")
    if not 1 <= a.agents <= MAX_AGENTS:
        p.error(f"`--agents` must be 1 to {MAX_AGENTS}, got {a.agents}")
    if not 0 <= a.id < a.agents:
        p.error(f"`--id` must be < {a.agents} agents, got {a.id}")
    if not (a.link_timeout_s > 0 and math.isfinite(a.link_timeout_s)):
        p.error(f"`--link-timeout-s` must be a finite number > 0, got {a.link_timeout_s}")
    return a


def main(argv=None) -> int:
    args = parse_args(argv)
    name = f"agent-{args.id}"
    try:
        driver = ReplayDriver(args.replay)
    except DriverError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    shim = ZenohShim(args, driver)
    signal.signal(signal.SIGINT, shim.request_stop)
    signal.signal(signal.SIGTERM, shim.request_stop)
    try:
        shim.open()
        shim.run()
        return 0
    except ConfigError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    except DriverError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # a Zenoh failure: one line, not a traceback
        print(f"{name}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        shim.close()


if __name__ == "__main__":
    sys.exit(main())
