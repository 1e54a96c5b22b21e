#!/usr/bin/env python3
"""An independent, clean-room MAVLink 2 fixed-wing vehicle for swarmloc's MAVLink shim.

Issue 25's acceptance vehicle: written by an engineer who read only docs/mavlink.md, the
README's "Flying a real aircraft", the scenario file and the paper's sensor model (as of
main at c2b9606, when the shim sent type_mask 71), never the shim, the tests or
scripts/vehicle/. Kept as it was written; tests/mavlink.rs flies it. Its findings on
the docs are in docs/mavlink.md, "Written from this page alone".

Written only from docs/mavlink.md, the README's "Flying a real aircraft", the scenario
file and the paper's sensor model, plus ArduPlane's public MAVLink conventions. It is
NOT JSBSim: a point-mass aircraft of its own (see `Aircraft`).

It speaks as ArduPlane does:
  * HEARTBEAT (MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_ARDUPILOTMEGA) at 1 Hz wall clock,
    custom mode 5 (FBWA) until DO_SET_MODE puts it in 15 (GUIDED);
  * COMMAND_LONG MAV_CMD_DO_SET_MODE -> COMMAND_ACK;
  * in GUIDED, SET_ATTITUDE_TARGET's roll (from q) is the bank command; an attitude
    target older than --guided-timeout-s levels the wings;
  * ATTITUDE, LOCAL_POSITION_NED, NAMED_VALUE_FLOAT "SNR" and VFR_HUD at their own
    rates (of simulated time).

Clocks:
  * free (default): the vehicle stands at time 0 (sending its pose stamped 0) until the
    first attitude setpoint in GUIDED, then flies on its own clock at --speedup K
    simulated seconds per wall second. For `launch --pace realtime --time-scale K`.
  * lockstep: docs/mavlink.md "Lockstep" (the setpoint's time_boot_ms is the step's end).

Run with the venv that has pymavlink 2.4.50 and numpy:
  python vehicle.py --scenario jsbsim-c172.toml --agent 2 --mavlink udpout:127.0.0.1:14550 --speedup 2
"""

import argparse
import math
import os
import select
import sys
import time
import tomllib

os.environ["MAVLINK20"] = "1"  # MAVLink 2 framing (before pymavlink is imported)

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

# ArduPlane custom modes (ArduPlane/mode.h, Mode::Number)
PLANE_MODES = {
    0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 3: "TRAINING", 4: "ACRO", 5: "FBWA",
    6: "FBWB", 7: "CRUISE", 8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER",
    13: "TAKEOFF", 14: "AVOID_ADSB", 15: "GUIDED", 17: "QSTABILIZE", 18: "QHOVER",
    19: "QLOITER", 20: "QLAND", 21: "QRTL", 22: "QAUTOTUNE", 23: "QACRO", 24: "THERMAL",
    25: "LOITER_ALT_QLAND",
}
MODE_FBWA = 5
MODE_GUIDED = 15

G_DEFAULT = 9.81


def log(*a):
    print("vehicle:", *a, file=sys.stderr, flush=True)


def wrap_pi(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ----------------------------------------------------------------------------------
# Scenario
# ----------------------------------------------------------------------------------
class Scenario:
    def __init__(self, path, agent, seed_override=None):
        with open(path, "rb") as f:
            s = tomllib.load(f)
        self.seed = int(s["seed"] if seed_override is None else seed_override)
        m = s["motion"]
        self.speed = float(m["speed_mps"])
        self.g = float(m.get("gravity_mps2", G_DEFAULT))
        self.dt = float(m["dt_s"])
        self.r_min = float(m["r_min_m"])
        self.u_max = math.atan(self.speed ** 2 / (self.g * self.r_min))
        sen = s["sensor"]
        self.alpha = float(sen["alpha"])
        self.beta = float(sen["beta"])
        self.gamma = float(sen["gamma"])
        self.noise_var = float(sen["noise_var"])
        if "target" not in s:
            raise SystemExit("vehicle: the scenario has no [target]: the SNR needs a fixed target")
        self.target = (float(s["target"]["x_m"]), float(s["target"]["y_m"]))
        starts = s.get("agents", {}).get("start")
        if not starts or agent >= len(starts):
            raise SystemExit(f"vehicle: the scenario has no [[agents.start]] for agent {agent}")
        st = starts[agent]
        # scenario frame: x east, y north, heading counter-clockwise from east
        self.start = (float(st["x_m"]), float(st["y_m"]), float(st["heading_rad"]))

    def snr_mean(self, x, y, psi):
        """[eq:sensor_model]: h = alpha gamma^(-phi^2) / (|theta - Lx|^2 + beta), phi the
        bearing to the target off the boresight (the heading), in the scenario frame."""
        tx, ty = self.target
        dx, dy = tx - x, ty - y
        phi = wrap_pi(math.atan2(dy, dx) - psi)
        return self.alpha * self.gamma ** (-(phi * phi)) / (dx * dx + dy * dy + self.beta)


# ----------------------------------------------------------------------------------
# Flight dynamics: a point-mass fixed wing with its own inner loops
# ----------------------------------------------------------------------------------
class Aircraft:
    """Point mass over flat earth, no wind. State in NED-ish terms:
    north, east (m), h (m up), yaw (rad, clockwise from north), roll phi (rad, right wing
    down positive), V (true airspeed, m/s), vz_up (m/s), throttle (0..1).

    Roll:     the autopilot's roll loop is first order toward the (limited) commanded bank,
              time constant tau_roll, roll rate limited to p_max; a gust roll-rate
              disturbance (Ornstein-Uhlenbeck) that the loop has to fight.
    Heading:  coordinated turn, yaw_dot = g tan(phi) / V.
    Speed:    dV/dt = T/m - D/m - g sin(gamma): parasite drag ~ V^2, induced drag
              ~ n^2 / V^2 with load factor n = 1/cos(phi), so a bank bleeds airspeed;
              a PI throttle loop (with engine lag) catches it back.
    Height:   a height-hold loop (P on height error -> climb-rate demand, first-order
              climb response), a sink while turning that the loop trims out, and an OU
              vertical-gust wander.
    """

    def __init__(self, sc, rng, alt_m=450.0, tau_roll=0.6, p_max_deg=20.0,
                 roll_limit_rad=None):
        self.sc = sc
        self.rng = rng
        x, y, psi = sc.start
        self.north, self.east = y, x
        self.h = alt_m
        self.h_ref = alt_m
        self.yaw = wrap_pi(math.pi / 2 - psi)
        self.phi = 0.0
        self.p = 0.0
        self.V0 = sc.speed
        self.V = sc.speed
        self.vz = 0.0
        self.g = sc.g
        self.tau_roll = tau_roll
        self.p_max = math.radians(p_max_deg)
        self.roll_limit = sc.u_max if roll_limit_rad is None else roll_limit_rad
        # drag: at V0 and n = 1, parasite 0.9 m/s^2 and induced 0.9 m/s^2
        self.cd0 = 0.9 / self.V0 ** 2
        self.cdi = 0.9 * self.V0 ** 2
        self.a_thrust_max = 3.0  # m/s^2 at full throttle
        self.thr_trim = (0.9 + 0.9) / self.a_thrust_max
        self.thr = self.thr_trim
        self.thr_int = 0.0
        self.kp_thr, self.ki_thr, self.tau_engine = 0.05, 0.01, 0.8
        # gusts
        self.gust_p = 0.0          # roll-rate disturbance, rad/s
        self.gust_p_sigma = math.radians(1.5)
        self.gust_p_tau = 1.5
        self.gust_w = 0.0          # vertical gust, m/s
        self.gust_w_sigma = 0.4
        self.gust_w_tau = 8.0
        self.yaw_rate = 0.0

    def bank_cmd_limited(self, phi_cmd):
        return max(-self.roll_limit, min(self.roll_limit, phi_cmd))

    def step(self, h, phi_cmd, pitch_force=None):
        """Advance h seconds under the commanded bank phi_cmd (rad, right wing down +).
        pitch_force: a forced pitch attitude (rad) replacing the height loop (ArduPlane's
        reading of an attitude target whose q carries the pitch too)."""
        rng = self.rng
        # gusts (exact OU discretisation)
        a = math.exp(-h / self.gust_p_tau)
        self.gust_p = a * self.gust_p + self.gust_p_sigma * math.sqrt(1 - a * a) * rng.standard_normal()
        a = math.exp(-h / self.gust_w_tau)
        self.gust_w = a * self.gust_w + self.gust_w_sigma * math.sqrt(1 - a * a) * rng.standard_normal()

        # roll loop
        phi_c = self.bank_cmd_limited(phi_cmd)
        p_cmd = (phi_c - self.phi) / self.tau_roll
        p_cmd = max(-self.p_max, min(self.p_max, p_cmd))
        self.p = p_cmd + self.gust_p
        self.phi += self.p * h
        n = 1.0 / math.cos(self.phi)

        # coordinated turn
        self.yaw_rate = self.g * math.tan(self.phi) / self.V
        self.yaw = wrap_pi(self.yaw + self.yaw_rate * h)

        # height loop: climb-rate demand from the height error, a sink in turns
        if pitch_force is None:
            vz_dem = max(-3.0, min(3.0, 0.25 * (self.h_ref - self.h)))
            vz_target = vz_dem - 3.0 * (n - 1.0)
        else:
            aoa = math.radians(2.0) * n * (self.V0 / self.V) ** 2
            vz_target = self.V * math.sin(pitch_force - aoa)
        self.vz += (vz_target - self.vz) * (h / 1.5)
        climb = self.vz + self.gust_w
        gamma = math.asin(max(-0.3, min(0.3, climb / self.V)))

        # throttle PI on airspeed, engine lag
        err = self.V0 - self.V
        thr_dem = self.thr_trim + self.kp_thr * err + self.ki_thr * self.thr_int
        if 0.0 < thr_dem < 1.0 or (thr_dem >= 1.0 and err < 0) or (thr_dem <= 0.0 and err > 0):
            self.thr_int += err * h  # anti-windup: integrate only when not pushing a limit
        thr_dem = max(0.0, min(1.0, thr_dem))
        self.thr += (thr_dem - self.thr) * (h / self.tau_engine)

        # airspeed
        drag = self.cd0 * self.V ** 2 + self.cdi * n * n / self.V ** 2
        self.V += (self.a_thrust_max * self.thr - drag - self.g * math.sin(self.vz / self.V)) * h
        self.V = max(20.0, self.V)

        # kinematics (no wind: ground track = heading)
        vh = self.V * math.cos(gamma)
        self.north += vh * math.cos(self.yaw) * h
        self.east += vh * math.sin(self.yaw) * h
        self.h += climb * h

    # scenario-frame pose
    def pose(self):
        return self.east, self.north, wrap_pi(math.pi / 2 - self.yaw)

    def pitch(self):
        n = 1.0 / math.cos(self.phi)
        aoa = math.radians(2.0) * n * (self.V0 / self.V) ** 2
        return math.asin(max(-0.3, min(0.3, self.vz / self.V))) + aoa


# ----------------------------------------------------------------------------------
# The MAVLink vehicle
# ----------------------------------------------------------------------------------
class Vehicle:
    H = 0.01                 # physics step (s of simulated time)
    STEPS_PER_S = 100

    def __init__(self, args):
        self.args = args
        self.sc = Scenario(args.scenario, args.agent, args.seed)
        ss = np.random.SeedSequence([self.sc.seed, args.agent, 0x1D3])
        rng_dyn, rng_snr = (np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(2))
        self.rng_snr = rng_snr
        roll_limit = math.radians(args.roll_limit_deg) if args.roll_limit_deg else None
        self.ac = Aircraft(self.sc, rng_dyn, alt_m=args.altitude_m, tau_roll=args.tau_roll_s,
                           p_max_deg=args.roll_rate_deg_s, roll_limit_rad=roll_limit)
        self.mode = MODE_FBWA
        self.sysid, self.compid = args.sysid, 1
        self.conn = mavutil.mavlink_connection(args.mavlink, source_system=self.sysid,
                                               source_component=self.compid,
                                               dialect="common")
        self.mav = self.conn.mav
        self.step_n = 0          # physics steps flown; time = step_n * H
        self.started = False     # free clock running
        self.wall0 = None
        self.phi_target = 0.0
        self.target_t = None     # sim time of the last attitude target
        self.timed_out = False
        self.last_snr_msg = None
        self.gcs_seen_wall = None
        self.stats = {"setpoints": 0, "modes": 0, "sent": 0, "ignored_setpoints": 0}
        self.unknown = set()
        self.mask_logged = False
        self.pitch_target = None
        self.att_every = self._every(args.attitude_hz)
        self.pos_every = self._every(args.position_hz)
        self.snr_every = self._every(args.snr_hz)
        self.hud_every = self._every(1.0)
        self.report_log = None
        if args.truth_csv:
            self.report_log = open(args.truth_csv, "w")
            self.report_log.write("t_s,x_m,y_m,psi_rad,roll_rad,roll_cmd_rad,V_mps,h_m,throttle,snr\n")
        log(f"agent {args.agent}: start x {self.sc.start[0]} y {self.sc.start[1]} psi "
            f"{self.sc.start[2]} (yaw {math.degrees(self.ac.yaw):.2f} deg), {self.sc.speed} m/s, "
            f"{args.altitude_m} m, roll limit {math.degrees(self.ac.roll_limit):.2f} deg, "
            f"clock {args.clock}" + (f" x{args.speedup}" if args.clock == "free" else "")
            + f", target {self.sc.target}, link {args.mavlink}")

    def _every(self, hz):
        n = int(round(self.STEPS_PER_S / hz))
        if n < 1 or abs(self.STEPS_PER_S / n - hz) > 1e-9:
            raise SystemExit(f"vehicle: a rate of {hz} Hz is not a divisor of {self.STEPS_PER_S} Hz")
        return n

    # -- time ---------------------------------------------------------------------
    def t_sim(self):
        return self.step_n * self.H

    def ms(self):
        return int(round(self.step_n * 1000 / self.STEPS_PER_S))

    # -- sending ------------------------------------------------------------------
    def send(self, msg):
        try:
            self.conn.mav.send(msg)
            self.stats["sent"] += 1
        except OSError:
            pass  # nobody listening yet (udpout before the shim binds)

    def heartbeat(self):
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED \
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode == MODE_GUIDED:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_FIXED_WING,
                                            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            base, self.mode, mavlink.MAV_STATE_ACTIVE))

    def attitude(self):
        ac = self.ac
        self.send(self.mav.attitude_encode(self.ms(), ac.phi, ac.pitch(), ac.yaw,
                                           ac.p, 0.0, ac.yaw_rate))

    def local_position(self):
        ac = self.ac
        vh = ac.V
        self.send(self.mav.local_position_ned_encode(
            self.ms(), ac.north, ac.east, -ac.h,
            vh * math.cos(ac.yaw), vh * math.sin(ac.yaw), -ac.vz))

    def snr(self, fresh=True):
        if fresh or self.last_snr_msg is None:
            x, y, psi = self.ac.pose()
            z = self.sc.snr_mean(x, y, psi) + math.sqrt(self.sc.noise_var) * self.rng_snr.standard_normal()
            self.last_snr = z
            self.last_snr_msg = self.mav.named_value_float_encode(self.ms(), self.args.snr_name.encode(), z)
        self.send(self.last_snr_msg)

    def vfr_hud(self):
        ac = self.ac
        hdg = int(round(math.degrees(ac.yaw))) % 360
        self.send(self.mav.vfr_hud_encode(ac.V, ac.V, hdg, int(round(ac.thr * 100)), ac.h, ac.vz))

    def truth_row(self):
        if self.report_log:
            x, y, psi = self.ac.pose()
            self.report_log.write(f"{self.t_sim():.2f},{x:.3f},{y:.3f},{psi:.5f},{self.ac.phi:.5f},"
                                  f"{self.current_cmd():.5f},{self.ac.V:.3f},{self.ac.h:.2f},"
                                  f"{self.ac.thr:.3f},{getattr(self, 'last_snr', float('nan')):.4f}\n")

    # -- control ------------------------------------------------------------------
    def current_cmd(self):
        if self.mode != MODE_GUIDED or self.target_t is None:
            return 0.0  # FBWA with centred sticks / no target: wings level
        if self.t_sim() - self.target_t > self.args.guided_timeout_s:
            if not self.timed_out:
                self.timed_out = True
                log(f"t {self.t_sim():.2f} s: attitude target older than "
                    f"{self.args.guided_timeout_s} s: wings level")
            return 0.0
        return self.phi_target

    def fly_one_step(self):
        pf = None
        if self.pitch_target is not None and self.mode == MODE_GUIDED and \
                self.t_sim() - self.target_t <= self.args.guided_timeout_s:
            pf = self.pitch_target
        self.ac.step(self.H, self.current_cmd(), pf)
        self.step_n += 1

    def free_reports(self):
        n = self.step_n
        if self.args.attitude_first and n % self.att_every == 0:
            self.attitude()
        # order at one instant: SNR, position, then ATTITUDE last (the shim ends a
        # free-running tick on an ATTITUDE, so what belongs to it must come before)
        if n % self.snr_every == 0:
            self.snr()
        if n % self.pos_every == 0:
            self.local_position()
            self.truth_row()
        if n % self.hud_every == 0:
            self.vfr_hud()
        if n % self.att_every == 0 and not self.args.attitude_first:
            self.attitude()

    # -- receiving ----------------------------------------------------------------
    def for_me(self, msg):
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def handle(self, msg):
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        if t == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                if self.gcs_seen_wall is None:
                    log(f"GCS heartbeat from {msg.get_srcSystem()}/{msg.get_srcComponent()}")
                self.gcs_seen_wall = time.monotonic()
            return
        if t == "COMMAND_LONG":
            if not self.for_me(msg):
                return
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                mode = int(round(msg.param2))
                ok = (int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and mode in PLANE_MODES
                if self.args.refuse_guided and mode == MODE_GUIDED:
                    ok = False
                res = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
                if ok and mode != self.mode:
                    log(f"t {self.t_sim():.2f} s: mode {PLANE_MODES.get(self.mode)} -> {PLANE_MODES[mode]}")
                    self.mode = mode
                    self.stats["modes"] += 1
                    if mode == MODE_GUIDED:
                        self.ac.h_ref = self.ac.h  # GUIDED holds the height at entry
                self.send(self.mav.command_ack_encode(msg.command, res, 0, 0,
                                                      msg.get_srcSystem(), msg.get_srcComponent()))
                self.heartbeat()  # let the GCS see the new mode at once, as ArduPilot does
            else:
                log(f"COMMAND_LONG {msg.command} unsupported")
                self.send(self.mav.command_ack_encode(msg.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                                                      msg.get_srcSystem(), msg.get_srcComponent()))
            return
        if t == "SET_ATTITUDE_TARGET":
            if not self.for_me(msg):
                return
            # ArduPlane's reading of type_mask (GCS_MAVLINK_Plane, SET_ATTITUDE_TARGET): the
            # mask inverted; with the attitude used, the body-rate bits say which Euler
            # angles of q are used: all three rate bits "ignored" means all angles.
            inv = msg.type_mask ^ 0xFF
            am = inv & 0b10000111
            use = {"roll": bool(am & 1) or am == 0x80, "pitch": bool(am & 2) or am == 0x80,
                   "yaw": bool(am & 4) or am == 0x80}
            if not self.mask_logged:
                self.mask_logged = True
                log(f"SET_ATTITUDE_TARGET type_mask {msg.type_mask}: ArduPlane would take "
                    + (", ".join(k for k, v in use.items() if v) if am & 0x80 else "no attitude")
                    + f" from q; throttle {'ignored' if msg.type_mask & 64 else 'used'}")
            if self.mode != MODE_GUIDED or not (am & 0x80) or not use["roll"]:
                self.stats["ignored_setpoints"] += 1
                return
            w, x, y, z = msg.q
            roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
            pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
            self.stats["setpoints"] += 1
            self.pitch_target = pitch if (self.args.ardupilot_pitch and use["pitch"]) else None
            if self.args.clock == "free":
                if not self.started:
                    self.started = True
                    self.wall0 = time.monotonic()
                    log(f"first setpoint (roll {math.degrees(roll):.2f} deg): the clock starts")
                else:
                    self.advance_free()  # fly up to now under the old command first
                self.set_target(roll)
            else:
                self.lockstep_setpoint(msg.time_boot_ms, roll)
            return
        if t not in self.unknown:
            self.unknown.add(t)
            log(f"ignoring {t} (first one)")

    def set_target(self, roll):
        self.phi_target = roll
        self.target_t = self.t_sim()
        if self.timed_out:
            log(f"t {self.t_sim():.2f} s: attitude target again")
        self.timed_out = False

    def drain(self):
        while True:
            try:
                msg = self.conn.recv_msg()
            except (OSError, ConnectionError):
                return
            if msg is None:
                return
            self.handle(msg)

    # -- free-running ---------------------------------------------------------------
    def advance_free(self):
        if not self.started:
            return
        target_steps = int((time.monotonic() - self.wall0) * self.args.speedup * self.STEPS_PER_S)
        while self.step_n < target_steps:
            self.fly_one_step()
            self.free_reports()

    def wall_of_step(self, n):
        return self.wall0 + n / (self.STEPS_PER_S * self.args.speedup)

    # -- lockstep -------------------------------------------------------------------
    def end_report(self, fresh):
        self.attitude()
        self.local_position()
        self.snr(fresh=fresh)

    def lockstep_setpoint(self, stamp_ms, roll):
        now = self.ms()
        if stamp_ms < now:
            return  # stale
        if stamp_ms == now:
            if stamp_ms > 0:
                self.end_report(fresh=False)  # a repeat: make a lost datagram good
            return
        self.started = True
        self.set_target(roll)
        end = int(round(stamp_ms * self.STEPS_PER_S / 1000))
        while self.step_n < end:
            self.fly_one_step()
            if self.step_n < end and self.step_n % (self.STEPS_PER_S // 10) == 0:
                self.attitude()
            if self.step_n % self.pos_every == 0:
                self.truth_row()
        self.end_report(fresh=True)

    # -- main loop ------------------------------------------------------------------
    def run(self):
        args = self.args
        wall_start = time.monotonic()
        next_hb = wall_start
        next_idle_report = wall_start
        fd = getattr(self.conn, "fd", None)
        while True:
            now = time.monotonic()
            if args.max_wall_s and now - wall_start > args.max_wall_s:
                log(f"--max-wall-s {args.max_wall_s} reached")
                break
            if self.gcs_seen_wall is not None and now - self.gcs_seen_wall > args.exit_after_silence_s:
                log(f"no GCS heartbeat for {args.exit_after_silence_s} s: exiting")
                break
            if now >= next_hb:
                self.heartbeat()
                next_hb += 1.0
                if next_hb < now:
                    next_hb = now + 1.0
            if not self.started and now >= next_idle_report:
                # standing at time 0: the tick-0 pose, stamped 0
                self.attitude()
                self.local_position()
                next_idle_report = now + 0.2
            if args.clock == "free" and self.started:
                self.advance_free()
                wake = min(next_hb, self.wall_of_step(self.step_n + 1))
            else:
                wake = min(next_hb, next_idle_report if not self.started else next_hb)
            timeout = max(0.0, wake - time.monotonic())
            if fd is not None:
                r, _, _ = select.select([fd], [], [], timeout)
            else:
                time.sleep(min(timeout, 0.002))
            self.drain()
        self.finish()

    def finish(self):
        if self.report_log:
            self.report_log.close()
        x, y, psi = self.ac.pose()
        log(f"done at t {self.t_sim():.2f} s: pose ({x:.1f}, {y:.1f}, {psi:.3f}), V {self.ac.V:.2f}, "
            f"h {self.ac.h:.1f}; setpoints {self.stats['setpoints']}, ignored "
            f"{self.stats['ignored_setpoints']}, messages sent {self.stats['sent']}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True)
    p.add_argument("--agent", type=int, required=True)
    p.add_argument("--mavlink", required=True, help="pymavlink address, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--clock", choices=["free", "lockstep"], default="free")
    p.add_argument("--speedup", type=float, default=1.0, help="free clock: simulated s per wall s")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--altitude-m", type=float, default=450.0)
    p.add_argument("--roll-limit-deg", type=float, default=None, help="default: the scenario's u_max")
    p.add_argument("--tau-roll-s", type=float, default=0.6)
    p.add_argument("--roll-rate-deg-s", type=float, default=20.0)
    p.add_argument("--guided-timeout-s", type=float, default=3.0)
    p.add_argument("--attitude-hz", type=float, default=20.0)
    p.add_argument("--position-hz", type=float, default=10.0)
    p.add_argument("--snr-hz", type=float, default=10.0)
    p.add_argument("--snr-name", default="SNR")
    p.add_argument("--refuse-guided", action="store_true")
    p.add_argument("--attitude-first", action="store_true",
                   help="free clock: send ATTITUDE before the SNR and position of the same instant "
                        "(default: after them, since the shim ends a tick on an ATTITUDE)")
    p.add_argument("--ardupilot-pitch", action="store_true",
                   help="as ArduPlane: when the type_mask makes q's pitch used, hold that pitch "
                        "instead of the height (default: roll only, height held)")
    p.add_argument("--truth-csv", default=None, help="write the vehicle's own truth here")
    p.add_argument("--max-wall-s", type=float, default=0.0)
    p.add_argument("--exit-after-silence-s", type=float, default=5.0)
    args = p.parse_args()
    if args.speedup <= 0:
        p.error("--speedup must be > 0")
    if len(args.snr_name) > 10:
        p.error("--snr-name: at most 10 characters")
    v = Vehicle(args)
    try:
        v.run()
    except KeyboardInterrupt:
        v.finish()


if __name__ == "__main__":
    main()
