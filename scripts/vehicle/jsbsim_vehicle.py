#!/usr/bin/env python3
"""A fixed-wing vehicle to fly `swarmloc agent --shim mavlink` against: JSBSim's
six-degree-of-freedom flight dynamics (c172x by default) behind MAVLink 2, speaking as
ArduPlane does in GUIDED or, with `--personality px4`, as PX4 does in OFFBOARD
(docs/mavlink.md).

- HEARTBEAT at 1 Hz (wall time) as a fixed wing (MAV_TYPE_FIXED_WING), and at once
  when its mode changes; its AUTOPILOT_VERSION when MAV_CMD_REQUEST_MESSAGE asks, and
  the parameters the shim reads (PARAM_REQUEST_READ), with the values of this
  airframe.
- `--personality arduplane` (the default): MAV_AUTOPILOT_ARDUPILOTMEGA, custom mode 5
  (FBWA: wings level) until MAV_CMD_DO_SET_MODE asks for custom mode 15 (GUIDED),
  which it ACKs. In GUIDED, SET_ATTITUDE_TARGET's quaternion gives the roll setpoint
  (ArduPlane's reading of type_mask), limited to --roll-limit-deg; it holds height
  and speed itself. In lockstep a setpoint is kept until the next; free-running, one
  older than --guided-timeout-s (simulated time) is dropped and the wings are
  levelled, as ArduPlane's guided_timeout does.
- `--personality px4`: MAV_AUTOPILOT_PX4, PX4's custom_mode (main mode in bits
  16-23, sub-mode in 24-31), in POSCTL (main mode 3, wings level, its own height and
  speed loops) until DO_SET_MODE asks for main mode 6 (OFFBOARD), which it takes only
  while a setpoint stream runs: at least 2 setpoints within the last second, the
  last within COM_OF_LOSS_T (1 s), else MAV_RESULT_TEMPORARILY_REJECTED. A main mode
  it does not know is ACKed and ignored, as PX4's Commander does. SET_ATTITUDE_TARGET
  is read by the MAVLink definition, as PX4's MavlinkReceiver does: the attitude
  unless ATTITUDE_IGNORE (128), the thrust unless THROTTLE_IGNORE (64), else 0; in
  OFFBOARD the aircraft flies the setpoint's roll and pitch and its thrust as the
  throttle (PX4's fixed-wing offboard attitude control holds neither height nor
  speed). No setpoint for COM_OF_LOSS_T in OFFBOARD: the offboard-loss failsafe, to
  AUTO.LOITER (Hold: wings level here, its own loops).
- Inner loops at JSBSim's 120 Hz: roll on the ailerons (PID on roll, damped by the
  roll rate),
  height on the elevator (a pitch command from the height error), airspeed on the
  throttle (PI). The speed and height held are the scenario's speed and
  --altitude-m.
- Telemetry: ATTITUDE and LOCAL_POSITION_NED at 10 Hz of simulated time, and the
  target's SNR as NAMED_VALUE_FLOAT `SNR` (what a companion radio would send): the
  scenario's sensor model at the true pose and the scenario's target, plus seeded
  Gaussian noise of the scenario's variance.
- LOCAL_POSITION_NED's origin is the scenario's origin (x east = NED y, y north =
  NED x), so the pose at time 0 is the agent's `[[agents.start]]`. With the
  scenario's `[origin]` (lat_deg, lon_deg) the aircraft flies there on the Earth: it
  starts at the start's point of the tangent plane at the origin, sends its GPS fix
  (GLOBAL_POSITION_INT, from JSBSim's WGS-84 position), and LOCAL_POSITION_NED is on
  the tangent plane at its EKF origin, --ekf-origin-offset-m from the scenario's.

Two clocks:
- `--clock lockstep` (the project's simulator convention, docs/mavlink.md): the
  vehicle stands at time_boot_ms 0 until a SET_ATTITUDE_TARGET stamped T > its clock
  comes; it then flies to exactly T (T·120/1000 steps of 1/120 s) under that
  setpoint, sending ATTITUDE every 100 ms of simulated time on the way, and at T
  the end-of-step report: ATTITUDE, LOCAL_POSITION_NED (and GLOBAL_POSITION_INT with
  an [origin]), then NAMED_VALUE_FLOAT SNR, all stamped T (a mode changed during the
  step is in a HEARTBEAT sent before it). A setpoint stamped T again (the shim's repeats) re-sends that
  report; one stamped earlier is stale and ignored. Same seed, same commands: the
  same bytes.
- `--clock free --speedup K`: K simulated seconds per wall second, telemetry at its
  own rates (SNR at 5 Hz), setpoints applied when they come (time_boot_ms ignored).
  The clock starts at the first setpoint (a PX4: the first in OFFBOARD; until then
  it stands at time 0 like the lockstep vehicle, so that its tick-0 pose is the
  scenario's start; a real aircraft is already flying, docs/mavlink.md).
  PX4's timers (the stream before OFFBOARD, COM_OF_LOSS_T) count the vehicle's
  simulated time once it flies, the wall clock while it stands at time 0.

Usage (the shim listens with `--mavlink udpin:127.0.0.1:14550`):
  jsbsim_vehicle.py --scenario common/scenarios/jsbsim-c172.toml --agent 2 \\
      --mavlink udpout:127.0.0.1:14550 --clock lockstep
"""

import argparse
import math
import os
import shutil
import signal
import sys
import tempfile
import time

try:
    import tomllib
except ImportError:  # Python < 3.11
    import tomli as tomllib

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402  (jsbsim's own dependency)

try:
    import jsbsim  # noqa: E402
    from pymavlink import mavutil  # noqa: E402
except ImportError as e:
    sys.exit(f"jsbsim_vehicle: {e}: install jsbsim==1.3.3 and pymavlink==2.4.50 (scripts/vehicle/README.md)")

FT = 0.3048
# ArduPlane's custom modes (ArduPlane/mode.h, Mode::Number).
GUIDED = 15
FBWA = 5
LOITER = 12
# PX4's main modes and sub-modes (src/modules/commander/px4_custom_mode.h).
PX4_POSCTL = 3
PX4_AUTO = 4
PX4_OFFBOARD = 6
PX4_AUTO_LOITER = 3
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
# What each personality reports in AUTOPILOT_VERSION: flight_sw_version (major, minor,
# patch, FIRMWARE_VERSION_TYPE_OFFICIAL) and what it can do.
VERSIONS = {"arduplane": (4, 5, 7), "px4": (1, 15, 4)}
# PX4's offboard-loss timeout (COM_OF_LOSS_T, src/modules/commander/commander_params.c)
# and the window of its stream rule.
COM_OF_LOSS_T = 1.0
# JSBSim steps at 120 Hz; telemetry every 12 steps (100 ms).
RATE_HZ = 120
TELEMETRY_STEPS = 12
# Scratch directories (where JSBSim is set up) are named after the vehicle's pid.
SCRATCH_PREFIX = "jsbsim-vehicle-"
# WGS-84 radii at the equator, where the vehicle's initial condition is: metres per
# radian of latitude (meridional) and of longitude.
R_NORTH = 6335439.0
R_EAST = 6378137.0


def wrap(a):
    """An angle in [-pi, pi), as the project's wrap_angle."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# WGS-84, for the GPS fix (the vehicle's own copy of the conversion; the shim's is
# src/runtime/agent/mavlink/frames.rs).
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def ecef(lat, lon):
    """ECEF (m) of a point on the ellipsoid, latitude and longitude in radians."""
    sl = math.sin(lat)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return (n * math.cos(lat) * math.cos(lon), n * math.cos(lat) * math.sin(lon), n * (1.0 - WGS84_E2) * sl)


def enu(lat0, lon0, lat, lon):
    """(east, north) in m of a point (radians) on the tangent plane at (lat0, lon0)."""
    p0, p = ecef(lat0, lon0), ecef(lat, lon)
    d = [p[i] - p0[i] for i in range(3)]
    so, co, sl, cl = math.sin(lon0), math.cos(lon0), math.sin(lat0), math.cos(lat0)
    return (-so * d[0] + co * d[1], -sl * co * d[0] - sl * so * d[1] + cl * d[2])


def geodetic_of(lat0, lon0, east, north):
    """The point (radians) of the tangent plane at (lat0, lon0) at (east, north), by
    Newton steps on enu() (sub-millimetre after a few)."""
    lat, lon = lat0, lon0
    for _ in range(6):
        e, n = enu(lat0, lon0, lat, lon)
        sl = math.sin(lat)
        w = 1.0 - WGS84_E2 * sl * sl
        m_radius = WGS84_A * (1.0 - WGS84_E2) / w ** 1.5
        n_radius = WGS84_A / math.sqrt(w)
        lat += (north - n) / m_radius
        lon += (east - e) / (n_radius * math.cos(lat))
    return lat, lon


def clip(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


def remove_stale_scratch(parent):
    """Removes the scratch directories of vehicles that are gone: one killed while it
    was being set up (named after its pid, which is no longer alive), and those of
    older versions of this script, which never removed theirs (no pid in the name;
    an hour old or more)."""
    try:
        names = os.listdir(parent)
    except OSError:
        return
    for name in names:
        if not name.startswith(SCRATCH_PREFIX):
            continue
        path = os.path.join(parent, name)
        pid = name[len(SCRATCH_PREFIX):].split("-")[0]
        if pid.isdigit() and "-" in name[len(SCRATCH_PREFIX):]:
            if int(pid) == os.getpid() or os.path.exists(f"/proc/{pid}"):
                continue
        else:
            try:
                if time.time() - os.path.getmtime(path) < 3600:
                    continue
            except OSError:
                continue
        shutil.rmtree(path, ignore_errors=True)


class Scenario:
    """What the vehicle needs of a swarmloc scenario TOML."""

    def __init__(self, path, agent, seed, offset=(0.0, 0.0)):
        with open(path, "rb") as f:
            s = tomllib.load(f)
        try:
            m, se = s["motion"], s["sensor"]
            self.speed = float(m["speed_mps"])
            self.g = float(m["gravity_mps2"])
            self.dt = float(m["dt_s"])
            self.r_min = float(m["r_min_m"])
            self.alpha, self.beta = float(se["alpha"]), float(se["beta"])
            self.gamma, self.noise_var = float(se["gamma"]), float(se["noise_var"])
            starts = s["agents"]["start"]
            t = s["target"]
        except KeyError as e:
            sys.exit(f"jsbsim_vehicle: {path}: no {e} (the vehicle needs [motion], [sensor], "
                     "[[agents.start]] and a fixed [target])")
        if not 0 <= agent < len(starts):
            sys.exit(f"jsbsim_vehicle: --agent must be < {len(starts)} agents, got {agent}")
        st = starts[agent]
        # --start-offset-m moves the aircraft off its scenario start (east, north).
        self.x0 = float(st["x_m"]) + offset[0]
        self.y0 = float(st["y_m"]) + offset[1]
        self.psi0 = float(st["heading_rad"])
        self.target = (float(t["x_m"]), float(t["y_m"]))
        # [origin]: where (0, 0) is on the Earth (optional).
        o = s.get("origin")
        self.origin = None if o is None else (math.radians(float(o["lat_deg"])), math.radians(float(o["lon_deg"])))
        self.seed = int(s.get("seed", 0)) if seed is None else seed
        self.u_max = math.atan(self.speed ** 2 / (self.g * self.r_min))

    def snr(self, x, y, psi):
        """h = alpha gamma^(-phi^2) / (d^2 + beta), phi = wrap(bearing - psi)."""
        dx, dy = self.target[0] - x, self.target[1] - y
        phi = wrap(math.atan2(dy, dx) - psi)
        return self.alpha * math.exp(-(phi * phi) * math.log(self.gamma)) / (dx * dx + dy * dy + self.beta)


class Aircraft:
    """JSBSim with ArduPlane-like inner loops (and PX4's offboard attitude control:
    the pitch and throttle commanded, when `pitch_cmd` and `thrust_cmd` are set)."""

    def __init__(self, sc, args):
        self.sc = sc
        # The c172x's model writes a CSV log into the working directory it is set up
        # in: set it up in a scratch directory, not the caller's, and remove that
        # directory as soon as the files are open (Linux keeps an open file of a
        # removed directory), so a vehicle killed at any later point, SIGKILL
        # included, leaves nothing behind; what a kill during the set-up itself left
        # is removed by the next vehicle (remove_stale_scratch).
        cwd = os.getcwd()
        scratch = tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-", dir=args.scratch_dir)
        os.chdir(scratch)
        try:
            f = jsbsim.FGFDMExec(None)
            f.set_debug_level(0)
            ok = f.load_model(args.aircraft)
            if ok:
                self.init(f, sc, args)
        finally:
            os.chdir(cwd)
            shutil.rmtree(scratch, ignore_errors=True)
        if not ok:
            sys.exit(f"jsbsim_vehicle: JSBSim has no aircraft {args.aircraft!r}")

    def init(self, f, sc, args):
        """The initial condition, trimmed, and the loops' state."""
        f["ic/h-sl-ft"] = args.altitude_m / FT
        f["ic/vt-kts"] = sc.speed / 0.514444
        # Heading: the scenario's psi (counter-clockwise from east) as a compass yaw.
        f["ic/psi-true-deg"] = math.degrees(wrap(math.pi / 2 - sc.psi0)) % 360.0
        if sc.origin is None:
            f["ic/lat-geod-deg"] = 0.0
            f["ic/long-gc-deg"] = 0.0
        else:
            # On the Earth: the start's point of the tangent plane at the origin; the
            # EKF origin (LOCAL_POSITION_NED's) --ekf-origin-offset-m from it.
            lat, lon = geodetic_of(sc.origin[0], sc.origin[1], sc.x0, sc.y0)
            f["ic/lat-geod-deg"] = math.degrees(lat)
            f["ic/long-gc-deg"] = math.degrees(lon)
            self.ekf_origin = geodetic_of(sc.origin[0], sc.origin[1], *args.ekf_origin_offset_m)
        f.run_ic()
        f["propulsion/set-running"] = -1
        f["fcs/mixture-cmd-norm"] = 1.0
        f["fcs/throttle-cmd-norm"] = 0.7
        f["simulation/do_simple_trim"] = 1
        self.f = f
        self.h0 = args.altitude_m
        self.lat0 = f["position/lat-geod-rad"]
        self.lon0 = f["position/long-gc-rad"]
        self.throttle_trim = f["fcs/throttle-cmd-norm"]
        self.elevator_trim = f["fcs/elevator-cmd-norm"]
        self.pitch_trim = f["attitude/theta-rad"]
        self.roll_limit = math.radians(args.roll_limit_deg)
        # PX4 in OFFBOARD: the setpoint's pitch (rad) and throttle (0..1); None: its
        # own height and speed loops.
        self.pitch_cmd = None
        self.thrust_cmd = None
        self.throttle_i = 0.0
        self.roll_i = 0.0
        self.roll_cmd = 0.0
        self.steps = 0

    def ms(self):
        return (self.steps * 1000) // RATE_HZ

    def step(self):
        f = self.f
        phi, p = f["attitude/phi-rad"], f["velocities/p-rad_sec"]
        theta, q = f["attitude/theta-rad"], f["velocities/q-rad_sec"]
        vt = f["velocities/vt-fps"] * FT
        h = f["position/h-sl-ft"] * FT
        hdot = f["velocities/h-dot-fps"] * FT
        # Roll: a PID loop on the ailerons (positive aileron: right wing down); the
        # integral takes out the propeller's rolling moment.
        roll_cmd = clip(self.roll_cmd, -self.roll_limit, self.roll_limit)
        err_roll = roll_cmd - phi
        if abs(err_roll) < 0.1:  # anti-windup: integrate near the setpoint only
            self.roll_i = clip(self.roll_i + 0.6 * err_roll / RATE_HZ, -0.3, 0.3)
        f["fcs/aileron-cmd-norm"] = clip(1.6 * err_roll + self.roll_i - 0.25 * p, -1.0, 1.0)
        # Height: a pitch command from the height error, a PD pitch loop on the
        # elevator (positive elevator: nose down), more pitch in a bank.
        if self.pitch_cmd is None:
            theta_cmd = clip(0.01 * (self.h0 - h) - 0.02 * hdot, -0.15, 0.2)
            theta_cmd += 0.5 * (1.0 / max(math.cos(phi), 0.5) - 1.0)
        else:
            # PX4's fixed-wing attitude control: the pitch setpoint, nothing else.
            theta_cmd = clip(self.pitch_cmd, -0.35, 0.35)
        f["fcs/elevator-cmd-norm"] = clip(self.elevator_trim - 3.0 * (theta_cmd - theta) + 0.8 * q, -1.0, 1.0)
        if self.thrust_cmd is None:
            # Airspeed: PI on the throttle.
            err = self.sc.speed - vt
            self.throttle_i = clip(self.throttle_i + 0.02 * err / RATE_HZ, -0.5, 0.5)
            f["fcs/throttle-cmd-norm"] = clip(self.throttle_trim + 0.08 * err + self.throttle_i, 0.0, 1.0)
        else:
            # PX4: the setpoint's thrust_body[0] is the throttle.
            f["fcs/throttle-cmd-norm"] = clip(self.thrust_cmd, 0.0, 1.0)
        f.run()
        self.steps += 1

    def pose(self):
        """(north, east, down) from the scenario's origin (with an [origin]: from the
        EKF origin), (roll, pitch, yaw), rates."""
        f = self.f
        if self.sc.origin is None:
            dn = (f["position/lat-geod-rad"] - self.lat0) * R_NORTH
            de = (f["position/long-gc-rad"] - self.lon0) * R_EAST
            north, east = self.sc.y0 + dn, self.sc.x0 + de
        else:
            east, north = enu(*self.ekf_origin, f["position/lat-geod-rad"], f["position/long-gc-rad"])
        down = -(f["position/h-sl-ft"] * FT - self.h0)
        att = (f["attitude/phi-rad"], f["attitude/theta-rad"], wrap(f["attitude/psi-rad"]))
        rates = (f["velocities/p-rad_sec"], f["velocities/q-rad_sec"], f["velocities/r-rad_sec"])
        vel = (f["velocities/v-north-fps"] * FT, f["velocities/v-east-fps"] * FT, f["velocities/v-down-fps"] * FT)
        return (north, east, down), att, rates, vel

    def geodetic(self):
        """Latitude, longitude (degrees) and altitude above sea level (m)."""
        f = self.f
        return f["position/lat-geod-deg"], f["position/long-gc-deg"], f["position/h-sl-ft"] * FT


class Vehicle:
    def __init__(self, args):
        self.args = args
        self.px4 = args.personality == "px4"
        self.sc = Scenario(args.scenario, args.agent, args.seed, args.start_offset_m)
        self.ac = Aircraft(self.sc, args)
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.sc.seed, 0x5A4E, args.agent])))
        self.link = mavutil.mavlink_connection(
            args.mavlink, baud=args.baud, source_system=args.sysid, source_component=1, dialect="common"
        )
        self.mav = self.link.mav
        # ArduPlane: its custom mode; PX4: (main mode, sub-mode).
        self.mode = (PX4_POSCTL, 0) if self.px4 else FBWA
        self.left_mode = False  # --leave-mode-at-s done
        self.setpoint_ms = 0  # simulated time of the last setpoint (ms)
        self.have_setpoint = False
        # PX4: the attitude setpoints received (for OFFBOARD's stream rule and its
        # loss timeout): (wall time, simulated time, whether it flew then).
        self.offboard_signal = []
        self.report = None  # (T, snr) of the last end-of-step report
        self.next_heartbeat = 0.0
        self.steps_flown = 0
        # Lockstep: the wall time spent flying and reporting the steps, and how many;
        # and the time from the read of a step's setpoint (pymavlink's receive and
        # parse) to the step's start.
        self.step_time = 0.0
        self.ticks = 0
        self.read_time = 0.0
        self.read_started = time.perf_counter()

    def stats(self):
        if self.ticks:
            sim = self.ac.steps / RATE_HZ
            print(f"jsbsim_vehicle: {self.ticks} lockstep ticks, {1000 * self.step_time / self.ticks:.3f} ms "
                  f"each (flying and reporting), {sim / self.step_time:.0f}x real time; reading each step's "
                  f"setpoint {1000 * self.read_time / self.ticks:.3f} ms", file=sys.stderr, flush=True)

    def log(self, text):
        print(f"jsbsim_vehicle: t {self.ac.ms() / 1000:.2f} s: {text}", file=sys.stderr, flush=True)

    # --- modes -----------------------------------------------------------------
    def in_swarm_mode(self):
        return self.mode == (PX4_OFFBOARD, 0) if self.px4 else self.mode == GUIDED

    def custom_mode(self):
        """HEARTBEAT.custom_mode: ArduPlane's number; PX4's px4_custom_mode union
        (16 reserved bits, then main_mode, then sub_mode)."""
        if self.px4:
            main, sub = self.mode
            return (sub << 24) | (main << 16)
        return self.mode

    def mode_name(self):
        if self.px4:
            main, sub = self.mode
            return "AUTO.LOITER" if self.mode == (PX4_AUTO, PX4_AUTO_LOITER) else PX4_MAIN_MODES.get(main, str(main))
        return {FBWA: "FBWA", GUIDED: "GUIDED", LOITER: "LOITER"}.get(self.mode, str(self.mode))

    def set_mode(self, mode, why):
        if mode == self.mode:
            return
        self.mode = mode
        if self.px4 and not self.in_swarm_mode():
            # Out of OFFBOARD: PX4's own loops fly it again (Hold/Position: wings level here).
            self.ac.roll_cmd = 0.0
            self.ac.pitch_cmd = None
            self.ac.thrust_cmd = None
        self.log(f"mode {self.mode_name()} ({why})")
        # The ground station sees a new mode at once, not at the next 1 Hz HEARTBEAT (in
        # lockstep before the step's report, whose SNR ends the tick).
        self.heartbeat()

    def vtime_since(self, rec):
        """The vehicle's time since a setpoint received at rec: simulated seconds once
        it flies (from its clock's start for one received before), else wall seconds."""
        if self.ac.steps > 0:
            return self.ac.steps / RATE_HZ - (rec[1] if rec[2] else 0.0)
        return time.monotonic() - rec[0]

    def px4_timers(self):
        """Each step (and while standing): PX4's offboard-loss failsafe, and the mode
        change --leave-mode-at-s asks for."""
        if self.px4 and self.in_swarm_mode():
            if not self.offboard_signal or self.vtime_since(self.offboard_signal[-1]) >= COM_OF_LOSS_T:
                self.set_mode((PX4_AUTO, PX4_AUTO_LOITER), f"offboard-loss failsafe: no setpoint for COM_OF_LOSS_T "
                                                          f"{COM_OF_LOSS_T} s")
        t = self.args.leave_mode_at_s
        if t is not None and not self.left_mode and self.in_swarm_mode() and self.ac.steps / RATE_HZ >= t:
            self.left_mode = True
            self.set_mode((PX4_AUTO, PX4_AUTO_LOITER) if self.px4 else LOITER, f"--leave-mode-at-s {t}")

    # --- telemetry -------------------------------------------------------------
    def heartbeat(self):
        m = mavutil.mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_SAFETY_ARMED
        if self.in_swarm_mode():
            base |= m.MAV_MODE_FLAG_GUIDED_ENABLED
        autopilot = m.MAV_AUTOPILOT_PX4 if self.px4 else m.MAV_AUTOPILOT_ARDUPILOTMEGA
        if self.args.autopilot_id is not None:
            autopilot = self.args.autopilot_id
        self.mav.heartbeat_send(m.MAV_TYPE_FIXED_WING, autopilot, base, self.custom_mode(), m.MAV_STATE_ACTIVE)

    def attitude(self, ms):
        _, (r, p, y), (pr, qr, rr), _ = self.ac.pose()
        self.mav.attitude_send(ms, r, p, y, pr, qr, rr)

    def position(self, ms):
        (n, e, d), _, _, (vn, ve, vd) = self.ac.pose()
        self.mav.local_position_ned_send(ms, n, e, d, vn, ve, vd)
        if self.sc.origin is not None:
            # The GPS fix: JSBSim's WGS-84 position, as GLOBAL_POSITION_INT carries it.
            lat, lon, alt = self.ac.geodetic()
            _, (_, _, yaw), _, _ = self.ac.pose()
            cm = lambda v: int(round(100 * v))  # noqa: E731
            self.mav.global_position_int_send(ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                              int(round(alt * 1000)), int(round(-d * 1000)), cm(vn), cm(ve),
                                              cm(vd), int(round(math.degrees(yaw) * 100)) % 36000)

    def measure(self):
        """The SNR at the true pose now, with the next seeded noise draw."""
        (n, e, _), (_, _, yaw), _, _ = self.ac.pose()
        if self.sc.origin is not None:
            # The scenario's frame is the tangent plane at its origin, not the EKF's.
            lat, lon, _ = self.ac.geodetic()
            e, n = enu(self.sc.origin[0], self.sc.origin[1], math.radians(lat), math.radians(lon))
        h = self.sc.snr(e, n, wrap(math.pi / 2 - yaw))
        return h + math.sqrt(self.sc.noise_var) * self.rng.standard_normal()

    def snr(self, ms, value):
        self.mav.named_value_float_send(ms, self.args.snr_name.encode(), value)

    def end_report(self):
        t, z = self.report
        self.attitude(t)
        self.position(t)
        self.snr(t, z)

    def parameter(self, name):
        """What this airframe's autopilot would answer for a parameter, or None."""
        roll_limit = math.degrees(self.ac.roll_limit)
        if self.px4:
            return {"FW_R_LIM": roll_limit, "COM_OF_LOSS_T": COM_OF_LOSS_T,
                    # The trims of this airframe at the scenario's speed, as a tuned
                    # PX4 fixed wing has them.
                    "FW_THR_TRIM": self.ac.throttle_trim, "FW_PSP_OFF": math.degrees(self.ac.pitch_trim)}.get(name)
        # ArduPlane 4.5 (VERSIONS): the roll limit has its 4.5 name only.
        return {"ROLL_LIMIT_DEG": roll_limit}.get(name)

    # --- commands --------------------------------------------------------------
    def handle(self, msg):
        m = mavutil.mavlink
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and msg.command == m.MAV_CMD_DO_SET_MODE:
            self.mav.command_ack_send(m.MAV_CMD_DO_SET_MODE, self.px4_set_mode(msg) if self.px4 else
                                      self.arduplane_set_mode(msg))
        elif kind == "COMMAND_LONG" and msg.command == m.MAV_CMD_REQUEST_MESSAGE:
            if int(round(msg.param1)) != m.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self.mav.command_ack_send(m.MAV_CMD_REQUEST_MESSAGE, m.MAV_RESULT_UNSUPPORTED)
                return
            self.mav.command_ack_send(m.MAV_CMD_REQUEST_MESSAGE, m.MAV_RESULT_ACCEPTED)
            major, minor, patch = VERSIONS[self.args.personality]
            caps = (m.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
            self.mav.autopilot_version_send(caps, (major << 24) | (minor << 16) | (patch << 8) | 255, 0, 0, 0,
                                            [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            value = self.parameter(name.rstrip("\0"))
            if value is not None:
                self.mav.param_value_send(name.encode(), float(value), m.MAV_PARAM_TYPE_REAL32, 4, 0)
        elif kind == "SET_ATTITUDE_TARGET":
            if self.px4:
                self.px4_attitude_target(msg)
                return
            # ArduPlane's reading of type_mask (GCS_MAVLINK_Plane::handle_set_attitude_target):
            # inverted, a = inv & 0b10000111; the roll is taken if a & 0b10000001 (or a is
            # 0b10000000). So both the shim's 198 (roll alone) and the definition's 71
            # (every angle: this vehicle holds its height itself and ignores q's pitch) work.
            a = (msg.type_mask ^ 0xFF) & 0b10000111
            if not (a & 0b10000001 or a == 0b10000000):
                return
            w, x, y, z = msg.q
            roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
            if self.mode == GUIDED:
                self.ac.roll_cmd = roll
            if self.args.clock == "lockstep":
                self.lockstep(msg.time_boot_ms)
            else:
                self.setpoint_ms = self.ac.ms()
                self.have_setpoint = True

    def arduplane_set_mode(self, msg):
        m = mavutil.mavlink
        mode = int(round(msg.param2))
        if self.args.refuse_guided or mode not in (GUIDED, FBWA):
            return m.MAV_RESULT_DENIED
        if not self.args.stuck_mode:
            self.set_mode(mode, "MAV_CMD_DO_SET_MODE")
        return m.MAV_RESULT_ACCEPTED

    def px4_set_mode(self, msg):
        """PX4's Commander::handle_command for VEHICLE_CMD_DO_SET_MODE: param1 the base
        mode (custom mode enabled), param2 the main mode, param3 the sub-mode; a main
        mode it does not know changes nothing and is ACKed."""
        m = mavutil.mavlink
        base, main, sub = int(round(msg.param1)), int(round(msg.param2)), int(round(msg.param3))
        if not base & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or main not in PX4_MAIN_MODES:
            return m.MAV_RESULT_ACCEPTED
        if main == PX4_OFFBOARD:
            if self.args.refuse_guided:
                return m.MAV_RESULT_DENIED
            # OFFBOARD's entry rule: a setpoint stream of at least 2 Hz running (two
            # within the last second), the last one within COM_OF_LOSS_T.
            recent = [r for r in self.offboard_signal if self.vtime_since(r) < 1.0]
            if len(recent) < 2 or self.vtime_since(self.offboard_signal[-1]) >= COM_OF_LOSS_T:
                self.log(f"OFFBOARD refused: {len(recent)} setpoint(s) in the last second")
                return m.MAV_RESULT_TEMPORARILY_REJECTED
        if not self.args.stuck_mode:
            self.set_mode((main, sub if main == PX4_AUTO else 0), "MAV_CMD_DO_SET_MODE")
        return m.MAV_RESULT_ACCEPTED

    def px4_attitude_target(self, msg):
        """PX4's MavlinkReceiver::handle_message_set_attitude_target, by the MAVLink
        definition: the attitude unless ATTITUDE_IGNORE; the thrust unless
        THROTTLE_IGNORE (then the setpoint's thrust stays 0). Any attitude setpoint is
        the offboard signal; it is flown only in OFFBOARD."""
        tm = msg.type_mask
        if tm & 128:
            return  # rates or nothing: this vehicle flies attitude setpoints only
        self.offboard_signal.append((time.monotonic(), self.ac.steps / RATE_HZ, self.ac.steps > 0))
        del self.offboard_signal[:-64]
        w, x, y, z = msg.q
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(clip(2.0 * (w * y - x * z), -1.0, 1.0))
        thrust = 0.0 if tm & 64 else msg.thrust
        if self.in_swarm_mode():
            self.ac.roll_cmd, self.ac.pitch_cmd, self.ac.thrust_cmd = roll, pitch, thrust
        if self.args.clock == "lockstep":
            self.lockstep(msg.time_boot_ms)
        elif self.in_swarm_mode():
            # The clock starts at the first setpoint in OFFBOARD.
            self.setpoint_ms = self.ac.ms()
            self.have_setpoint = True

    def guided_timeout(self):
        """ArduPlane's guided_timeout: an old setpoint is dropped, wings level."""
        if self.px4:
            return  # PX4: COM_OF_LOSS_T (px4_timers)
        if self.mode != GUIDED or (self.ac.ms() - self.setpoint_ms) > 1000 * self.args.guided_timeout_s:
            self.ac.roll_cmd = 0.0

    def fly_steps(self, n, stamp_every=TELEMETRY_STEPS):
        for _ in range(n):
            self.px4_timers()
            self.ac.step()
            self.steps_flown += 1
            if self.ac.steps % stamp_every == 0:
                self.attitude(self.ac.ms())
                if self.args.clock == "free":
                    self.position(self.ac.ms())
                    if self.ac.steps % (2 * stamp_every) == 0:
                        self.snr(self.ac.ms(), self.measure())

    def lockstep(self, t_ms):
        clock = self.ac.ms()
        if t_ms < clock:
            return  # stale
        if t_ms == clock:
            if self.report is not None and self.report[0] == t_ms:
                self.end_report()
            return
        self.setpoint_ms = t_ms
        started = time.perf_counter()
        self.read_time += started - self.read_started
        target_steps = (t_ms * RATE_HZ + 500) // 1000
        # Telemetry inside the step; the report at T is the end-of-step one.
        for _ in range(target_steps - self.ac.steps):
            self.px4_timers()
            self.ac.step()
            self.steps_flown += 1
            if self.ac.steps % TELEMETRY_STEPS == 0 and self.ac.steps != target_steps:
                self.attitude(self.ac.ms())
        self.report = (t_ms, self.measure())
        self.end_report()
        self.step_time += time.perf_counter() - started
        self.ticks += 1

    # --- main loop ---------------------------------------------------------------
    def run(self):
        args = self.args
        started = time.monotonic()
        wall_last = started
        sim_debt = 0.0
        while True:
            now = time.monotonic()
            if now >= self.next_heartbeat:
                self.heartbeat()
                if self.ac.steps == 0:
                    # Standing at time 0: the pose at tick 0, until the first step.
                    self.attitude(0)
                    self.position(0)
                self.next_heartbeat = now + 1.0
            if args.exit_after_s and now - started > args.exit_after_s:
                return
            # Wait for data, then read what came (pymavlink: receive and parse), from
            # when the data is there.
            self.link.select(0.02 if args.clock == "free" else 0.1)
            self.read_started = time.perf_counter()
            while (msg := self.link.recv_match(blocking=False)) is not None:
                if msg.get_type() != "BAD_DATA":
                    self.handle(msg)
                self.read_started = time.perf_counter()
            if self.ac.steps == 0:
                # Standing: PX4's offboard-loss timer runs on the wall clock.
                self.px4_timers()
            if args.clock == "free" and not self.have_setpoint:
                # Standing at time 0 until the first setpoint: the mission starts there.
                wall_last = time.monotonic()
            elif args.clock == "free":
                now = time.monotonic()
                sim_debt += (now - wall_last) * args.speedup * RATE_HZ
                wall_last = now
                n = int(sim_debt)
                sim_debt -= n
                self.guided_timeout()
                self.fly_steps(n)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", required=True, help="the swarm's scenario TOML")
    ap.add_argument("--agent", type=int, required=True, help="which agent's start this vehicle flies from")
    ap.add_argument("--seed", type=int, help="the SNR noise seed (default: the scenario's seed)")
    ap.add_argument("--mavlink", default="udpout:127.0.0.1:14550", help="pymavlink address of the ground station")
    ap.add_argument("--baud", type=int, default=57600, help="for a serial device")
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--clock", choices=["lockstep", "free"], default="lockstep")
    ap.add_argument("--speedup", type=float, default=1.0, help="with --clock free: simulated s per wall s")
    ap.add_argument("--aircraft", default="c172x", help="a JSBSim aircraft (c172x, c172p, J3Cub, ...)")
    ap.add_argument("--altitude-m", type=float, default=450.0, help="the height held (m above sea level)")
    ap.add_argument("--roll-limit-deg", type=float, help="the bank limit (default: the scenario's u_max)")
    ap.add_argument("--guided-timeout-s", type=float, default=3.0)
    ap.add_argument("--snr-name", default="SNR")
    ap.add_argument("--personality", choices=["arduplane", "px4"], default="arduplane",
                    help="whose MAVLink it speaks: ArduPlane's GUIDED or PX4's OFFBOARD (module docstring)")
    ap.add_argument("--refuse-guided", action="store_true",
                    help="deny DO_SET_MODE to the swarm's mode, GUIDED or OFFBOARD (to test the shim)")
    ap.add_argument("--stuck-mode", action="store_true",
                    help="ACK DO_SET_MODE as accepted but stay in the mode it is in (to test the shim)")
    ap.add_argument("--leave-mode-at-s", type=float, default=None, metavar="T",
                    help="leave the swarm's mode at this simulated time: to AUTO.LOITER (PX4) or LOITER "
                         "(ArduPlane), as a failsafe or a pilot would")
    ap.add_argument("--autopilot-id", type=int, default=None,
                    help="the HEARTBEAT's autopilot id instead of the personality's (to test the shim)")
    ap.add_argument("--ekf-origin-offset-m", type=float, nargs=2, default=(0.0, 0.0), metavar=("EAST", "NORTH"),
                    help="with the scenario's [origin]: LOCAL_POSITION_NED's origin this far from the scenario's")
    ap.add_argument("--exit-after-s", type=float, default=0.0, help="exit after this many wall seconds (0: never)")
    ap.add_argument("--start-offset-m", type=float, nargs=2, default=(0.0, 0.0), metavar=("EAST", "NORTH"),
                    help="start this far (m) from the agent's [[agents.start]] (an aircraft not at its "
                         "scenario start: its fix at tick 0 is then its start message, docs/mavlink.md)")
    ap.add_argument("--scratch-dir", default=None,
                    help="where JSBSim is set up, in a directory removed once set up (default: the system's "
                         "temporary directory)")
    args = ap.parse_args()
    if args.roll_limit_deg is None:
        sc = Scenario(args.scenario, args.agent, args.seed)
        args.roll_limit_deg = math.degrees(sc.u_max)
    if args.clock == "free" and not (args.speedup > 0 and math.isfinite(args.speedup)):
        sys.exit(f"jsbsim_vehicle: --speedup must be > 0, got {args.speedup}")
    if not all(math.isfinite(v) for v in args.start_offset_m):
        sys.exit(f"jsbsim_vehicle: --start-offset-m must be two finite numbers, got {args.start_offset_m}")
    remove_stale_scratch(args.scratch_dir or tempfile.gettempdir())
    v = Vehicle(args)

    def stop(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    try:
        v.run()
    except KeyboardInterrupt:
        pass
    v.stats()


if __name__ == "__main__":
    main()
