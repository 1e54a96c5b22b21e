//! The MAVLink vehicle: a [`Vehicle`] whose ticks an autopilot flies. The protocol,
//! rates and frames are docs/mavlink.md's; in short:
//!
//! - at the start, wait for the vehicle's HEARTBEAT (at most `--mavlink-timeout-s`,
//!   or a one-line error naming the address); its `autopilot` says whether it is
//!   ArduPlane or PX4 ([`Autopilot`]; `--mavlink-autopilot` overrides it, any other
//!   is refused). `AUTOPILOT_VERSION` (asked for with `MAV_CMD_REQUEST_MESSAGE`) and
//!   a few parameters (its roll limit; PX4's offboard-loss timeout and trims) are
//!   read where the vehicle answers. Then the swarm's mode: ArduPlane's GUIDED with
//!   `MAV_CMD_DO_SET_MODE` 15; PX4's OFFBOARD only once the setpoint stream runs, with
//!   `DO_SET_MODE` main mode 6. The request's COMMAND_ACK is checked (a refusal is an
//!   error), and so is the mode the HEARTBEAT then reports: a vehicle that does not
//!   report it within `--mavlink-mode-timeout-s` fails the agent. The shim's own
//!   HEARTBEAT (a ground station) goes out at 1 Hz from a thread of its own;
//! - per tick, the planner's bank angle goes out as `SET_ATTITUDE_TARGET`: for
//!   ArduPlane the roll alone (it holds height and speed itself); for PX4 the roll
//!   with the pitch and thrust of the shim's own height and speed hold ([`Hold`]: PX4
//!   runs no TECS in offboard attitude control). The sender thread repeats it (10 Hz)
//!   so the autopilot's timeout never lapses; under lockstep PX4's tick is flown in
//!   sub-steps of 100 ms of its time, so its stream is 10 Hz in the vehicle's time;
//! - the tick's sample is the roll the vehicle reported in `ATTITUDE` during the tick,
//!   as the one bank that turns it as much ([`frames::equivalent_bank`]), and the last
//!   `NAMED_VALUE_FLOAT` named `SNR`, but only if the vehicle was in the swarm's mode
//!   all the while (as far as its HEARTBEATs tell): a vehicle that is not flying the
//!   swarm's commands never gives a sample. The truth (for scoring only) is its last
//!   GPS fix on the scenario's `[origin]` or `LOCAL_POSITION_NED`, and `ATTITUDE` yaw;
//! - no HEARTBEAT for [`LINK_LOST`]: the vehicle is lost; its samples go out as NaN
//!   (the estimator's gate rejects them: a missing agent) until it is heard again,
//!   when it rejoins at the current tick. An ArduPlane that left GUIDED is asked back;
//!   a PX4 that left OFFBOARD (a failsafe, a pilot) is not: the agent ends with an
//!   error naming the mode, and the swarm counts it lost.

use super::autopilot::{self, Autopilot, CAPABILITY_SET_ATTITUDE_TARGET, Param, ParamUse, Version};
use super::frames;
use super::hold::{Gains, Hold, Kinematics, PitchThrust};
use super::options::{LINK_LOST, MavlinkConfig};
use super::tlog::Tlog;
use crate::runtime::agent::flight::{Step, Vehicle};
use ::mavlink::dialects::common::{
    ATTITUDE_DATA, AttitudeTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd,
    MavMessage, MavModeFlag, MavResult, MavState, MavType, PARAM_REQUEST_READ_DATA, SET_ATTITUDE_TARGET_DATA,
};
use ::mavlink::error::MessageReadError;
use ::mavlink::{Connectable, ConnectionAddress, MavConnection, MavHeader, MavlinkVersion};
use anyhow::{Context, Result, anyhow, bail};
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use swarmloc_common::Scenario;
use swarmloc_common::scenario::GeoOrigin;

pub use super::autopilot::{
    ARDUPLANE_GUIDED, ARDUPLANE_ROLL_ONLY, DEFINITION_ATTITUDE_ONLY, PX4_ATTITUDE_AND_THRUST,
};

/// This shim's MAVLink identity: a ground station's system id and Mission Planner's
/// component id.
pub const SYSTEM_ID: u32 = 255;
pub const COMPONENT_ID: u8 = 190;
/// How long after its last send the setpoint is sent again (10 Hz): between ticks
/// free-running, so that the autopilot's timeout never lapses; under lockstep only
/// while a tick waits for its report (a lost datagram), never as a duplicate of a
/// setpoint just sent or of a tick already reported. For a free-running PX4 it is
/// 100 ms of the vehicle's time (a simulator sped up K times gets it K times as
/// often), so the stream stays at 10 Hz where PX4's timeout counts.
pub const SETPOINT_PERIOD: Duration = Duration::from_millis(100);
/// How often the sender thread looks whether a repeat or a HEARTBEAT is due: also the
/// shortest repeat period.
const SENDER_POLL: Duration = Duration::from_millis(10);
/// How often the shim's own HEARTBEAT goes out.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// The largest reported bank taken as an overshoot of the roll loop and clamped to
/// ±u_max (the model's action space): 60°, past any fixed wing's roll limit. Beyond
/// it the value is absurd and is passed on for the estimator's gate to reject. (A
/// rejected sample makes the agent lost, and under `--pace asap` the rest of the
/// swarm does not wait for it again: an overshoot must not be rejected.)
pub const ABSURD_BANK_RAD: f64 = std::f64::consts::FRAC_PI_3;
/// Free-running, the part of a tick the sample covers: the tick's telemetry must reach
/// the estimator before the tick's end under `--pace realtime`, so the shim closes it
/// at 3/4 of dt of the vehicle's time after the command (the SNR is then measured a
/// quarter tick before the tick's end).
pub const FREE_WINDOW: f64 = 0.75;
/// How long PX4's setpoint stream runs before the shim asks for OFFBOARD: PX4 takes
/// the switch only while its offboard signal is recent (`OffboardChecks`), and its
/// documentation asks for the stream to run "for more than a second" first.
pub const PX4_PRESTREAM: Duration = Duration::from_millis(1200);
/// A lockstep PX4 flies each tick in steps of this much of its time, one setpoint
/// each: one setpoint per tick is 1 Hz in the vehicle's time, and PX4's default
/// offboard-loss timeout (`COM_OF_LOSS_T`) is 1 s.
pub const PX4_SUBSTEP_MS: u32 = 100;
/// How long the shim waits for `AUTOPILOT_VERSION` and the parameters it reads: a
/// vehicle that does not answer (not every one does) flies with what the shim
/// assumes (docs/mavlink.md).
pub const IDENTIFY_WAIT: Duration = Duration::from_millis(1000);
/// `AUTOPILOT_VERSION`'s message id, for `MAV_CMD_REQUEST_MESSAGE`.
const AUTOPILOT_VERSION_ID: f32 = 148.0;
/// PX4's defaults where the vehicle does not say: `FW_PSP_OFF` 0°, `FW_THR_TRIM` 0.6.
const PX4_DEFAULT_PITCH_TRIM: f64 = 0.0;
const PX4_DEFAULT_THRUST_TRIM: f64 = 0.6;
/// The `ATTITUDE` reports kept for the tick windows.
const KEEP_ATTITUDES: usize = 4096;

type Conn = ::mavlink::Connection<MavMessage>;

/// The setpoint the sender thread repeats, and when it last went out.
type Setpoint = Arc<Mutex<Option<(MavMessage, Instant)>>>;

/// Sends `msg` with this shim's header and the next sequence number, and logs it.
fn send(conn: &Conn, seq: &AtomicU8, tlog: Option<&Tlog>, msg: &MavMessage) {
    let header = MavHeader {
        system_id: SYSTEM_ID,
        component_id: COMPONENT_ID,
        sequence: seq.fetch_add(1, Ordering::Relaxed),
    };
    // A udpin link has nowhere to send before the vehicle's first packet: the send is
    // skipped. Other failures (a serial port gone) show as a lost link.
    if conn.send(&header, msg).is_ok()
        && let Some(t) = tlog
    {
        t.write(header, msg);
    }
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// ArduPlane's setpoint of one tick: `roll` (rad) in the quaternion, the rest left to
/// the autopilot (it holds speed and height itself), with `type_mask`.
pub fn attitude_target(time_boot_ms: u32, roll: f32, target: (u8, u8), type_mask: u8) -> MavMessage {
    let q = frames::quaternion_from_roll(f64::from(roll)).map(|c| c as f32);
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q,
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: 0.0,
        target_system: target.0,
        target_component: target.1,
        type_mask: AttitudeTargetTypemask::from_bits_retain(type_mask),
    })
}

/// PX4's setpoint: the attitude (roll, the hold's pitch, and the yaw the aircraft
/// has, which PX4's fixed-wing attitude control does not use) and the hold's thrust,
/// with [`PX4_ATTITUDE_AND_THRUST`].
pub fn px4_attitude_target(
    time_boot_ms: u32,
    roll: f64,
    yaw: f64,
    pt: PitchThrust,
    target: (u8, u8),
) -> MavMessage {
    let q = frames::quaternion_from_euler(roll, pt.pitch_rad, yaw).map(|c| c as f32);
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q,
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: pt.thrust as f32,
        target_system: target.0,
        target_component: target.1,
        type_mask: AttitudeTargetTypemask::from_bits_retain(PX4_ATTITUDE_AND_THRUST),
    })
}

/// `MAV_CMD_DO_SET_MODE` to the swarm's mode of `autopilot`.
fn set_mode(autopilot: Autopilot, target: (u8, u8)) -> MavMessage {
    let (param1, param2, param3) = autopilot.set_mode_params();
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        param1,
        param2,
        param3,
        target_system: target.0,
        target_component: target.1,
        ..Default::default()
    })
}

/// Opens `address` with read timeouts short enough for the reader thread to notice
/// that it should stop.
fn open(address: &str) -> Result<Conn> {
    let addr = ConnectionAddress::parse_address(address)
        .with_context(|| format!("cannot parse the MAVLink address {address}"))?;
    let addr = match addr {
        ConnectionAddress::Udp(c) => ConnectionAddress::Udp(c.read_timeout(Duration::from_millis(100))),
        ConnectionAddress::Serial(c) => ConnectionAddress::Serial(c.timeout(Duration::from_millis(100))),
        other => other,
    };
    let mut conn = addr
        .connect::<MavMessage>()
        .with_context(|| format!("cannot open the MAVLink link {address}"))?;
    conn.set_protocol_version(MavlinkVersion::V2);
    conn.set_allow_recv_any_version(true);
    Ok(conn)
}

/// A position fix in the scenario's frame: (`time_boot_ms`, x, y).
type Fix = (u32, f64, f64);

/// What the vehicle last said, as the shim keeps it.
#[derive(Debug, Default)]
struct Telemetry {
    /// (`time_boot_ms`, roll, yaw) of recent `ATTITUDE` reports, oldest first.
    attitudes: VecDeque<(u32, f64, f64)>,
    /// The last `LOCAL_POSITION_NED`, in the scenario's frame, and what the hold needs.
    local: Option<Fix>,
    local_kin: Option<Kinematics>,
    /// The last `GLOBAL_POSITION_INT` on the scenario's `[origin]`, likewise.
    gps: Option<Fix>,
    gps_kin: Option<Kinematics>,
    /// (`time_boot_ms`, value) of the last SNR, and when the reader thread received it.
    snr: Option<(u32, f64)>,
    snr_at: Option<Instant>,
    /// The latest `time_boot_ms` the vehicle reported.
    clock_ms: Option<u32>,
    /// The custom mode of its last HEARTBEAT.
    mode: Option<u32>,
    /// Set by a HEARTBEAT outside the swarm's mode once the vehicle was in it (the
    /// tick's sample is then not the swarm's command), and the first such mode.
    off_mode: bool,
    left_mode: Option<u32>,
    /// The last COMMAND_ACK of `MAV_CMD_DO_SET_MODE`, and of `MAV_CMD_REQUEST_MESSAGE`.
    mode_ack: Option<MavResult>,
    request_ack: Option<MavResult>,
    /// `AUTOPILOT_VERSION`: (`flight_sw_version`, capabilities).
    version: Option<(u32, u64)>,
    /// The parameters read, by name.
    params: BTreeMap<String, f32>,
    /// The sequence number of the vehicle's last message, the messages received
    /// from it and the ones its sequence numbers say were lost on the way.
    last_seq: Option<u8>,
    received: u64,
    lost_msgs: u64,
}

/// The vehicle's clock against the wall's, for a free-running PX4's repeats: its
/// time rate (1 for a real aircraft, K for a simulator sped up K times).
#[derive(Debug, Default)]
struct ClockRate {
    first: Option<(Instant, u32)>,
}

impl ClockRate {
    /// The repeat period for a vehicle clock now at `clock_ms`.
    fn period(&mut self, clock_ms: u32) -> Duration {
        let now = Instant::now();
        let (t0, c0) = *self.first.get_or_insert((now, clock_ms));
        let wall = now.duration_since(t0).as_secs_f64();
        if wall < 1.0 || clock_ms <= c0 {
            return SETPOINT_PERIOD;
        }
        let rate = (f64::from(clock_ms - c0) / 1000.0 / wall).clamp(1.0, 100.0);
        SETPOINT_PERIOD.div_f64(rate).max(SENDER_POLL)
    }
}

/// A vehicle behind a MAVLink link.
pub struct MavlinkVehicle {
    name: String,
    cfg: MavlinkConfig,
    conn: Arc<Conn>,
    /// What the reader thread received, with when it did.
    rx: Receiver<(MavHeader, MavMessage, Instant)>,
    seq: Arc<AtomicU8>,
    tlog: Option<Arc<Tlog>>,
    stop: Arc<AtomicBool>,
    setpoint: Setpoint,
    /// The sender's repeat period (ns).
    repeat_ns: Arc<AtomicU64>,
    /// The vehicle's (system, component), and the autopilot flying it.
    target: (u8, u8),
    autopilot: Autopilot,
    /// The `type_mask` of an ArduPlane's setpoints.
    mask: u8,
    /// PX4's height and speed hold.
    hold: Option<Hold>,
    /// Whether the vehicle has been in the swarm's mode (after the start).
    entered: bool,
    /// Whether the last tick's sample was left out for the mode (said once a stretch).
    said_off_mode: bool,
    tm: Telemetry,
    last_heartbeat: Instant,
    lost: bool,
    last_mode_request: Instant,
    /// Tick length (ms), u_max and the scenario's origin.
    dt_ms: u32,
    u_max: f64,
    origin: Option<GeoOrigin>,
    said_no_origin: bool,
    rate: ClockRate,
    /// Free-running: the vehicle's time the last tick's window ended (the fix's at
    /// the start): the next tick's applied bank covers the motion from there.
    bank_from_ms: Option<u32>,
    started: Instant,
    /// The ticks flown and the wall time they took (setpoint to last report), and of
    /// that, the hand-off of the tick's last report from the reader thread to this one.
    ticks: u64,
    step_time: Duration,
    handoff: Duration,
}

impl MavlinkVehicle {
    /// Opens the link, waits for the vehicle's HEARTBEAT, tells its autopilot and puts
    /// it in the swarm's mode, for agent `name` of `scenario`.
    pub fn connect(name: &str, cfg: &MavlinkConfig, scenario: &Scenario) -> Result<Self> {
        let address = cfg.address();
        let conn = Arc::new(open(address)?);
        let tlog = cfg.tlog().map(Tlog::create).transpose()?.map(Arc::new);
        let stop = Arc::new(AtomicBool::new(false));
        let seq = Arc::new(AtomicU8::new(0));
        let (tx, rx) = mpsc::channel();
        {
            let (conn, stop, tlog) = (conn.clone(), stop.clone(), tlog.clone());
            std::thread::Builder::new()
                .name("mavlink-rx".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        match conn.recv() {
                            Ok((h, m)) => {
                                if let Some(t) = &tlog {
                                    t.write(h, &m);
                                }
                                if tx.send((h, m, Instant::now())).is_err() {
                                    break;
                                }
                            }
                            Err(MessageReadError::Io(e))
                                if matches!(
                                    e.kind(),
                                    std::io::ErrorKind::WouldBlock
                                        | std::io::ErrorKind::TimedOut
                                        | std::io::ErrorKind::Interrupted
                                ) => {}
                            // A closed TCP peer, a refused datagram, a bad frame: keep
                            // listening; silence shows as a lost link.
                            Err(_) => std::thread::sleep(Duration::from_millis(20)),
                        }
                    }
                })
                .context("cannot start the MAVLink reader")?;
        }
        let now = Instant::now();
        let mut v = Self {
            name: name.to_string(),
            cfg: cfg.clone(),
            conn,
            rx,
            seq,
            tlog,
            stop,
            setpoint: Arc::new(Mutex::new(None)),
            repeat_ns: Arc::new(AtomicU64::new(SETPOINT_PERIOD.as_nanos() as u64)),
            target: (0, 0),
            autopilot: Autopilot::ArduPlane,
            mask: ARDUPLANE_ROLL_ONLY,
            hold: None,
            entered: false,
            said_off_mode: false,
            tm: Telemetry::default(),
            last_heartbeat: now,
            lost: false,
            last_mode_request: now,
            dt_ms: (scenario.motion().dt_s * 1000.0).round() as u32,
            u_max: scenario.max_bank_rad(),
            origin: scenario.origin().copied(),
            said_no_origin: false,
            rate: ClockRate::default(),
            bank_from_ms: None,
            started: now,
            ticks: 0,
            step_time: Duration::ZERO,
            handoff: Duration::ZERO,
        };
        v.spawn_sender()?;
        let hb = v.wait_heartbeat()?;
        v.choose_autopilot(&hb)?;
        v.identify(&hb, scenario.motion().speed_mps);
        v.enter_mode()?;
        Ok(v)
    }

    /// The thread that sends the shim's HEARTBEAT at 1 Hz and repeats the setpoint
    /// its period after it last went out.
    fn spawn_sender(&self) -> Result<()> {
        let (conn, stop, seq, tlog, setpoint, period) = (
            self.conn.clone(),
            self.stop.clone(),
            self.seq.clone(),
            self.tlog.clone(),
            self.setpoint.clone(),
            self.repeat_ns.clone(),
        );
        std::thread::Builder::new()
            .name("mavlink-tx".into())
            .spawn(move || {
                let mut next_heartbeat = Instant::now();
                while !stop.load(Ordering::Relaxed) {
                    let now = Instant::now();
                    if now >= next_heartbeat {
                        send(&conn, &seq, tlog.as_deref(), &heartbeat());
                        next_heartbeat = now + HEARTBEAT_PERIOD;
                    }
                    let every = Duration::from_nanos(period.load(Ordering::Relaxed));
                    let due = match setpoint.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
                        Some((m, at)) if now.duration_since(*at) >= every => {
                            *at = now;
                            Some(m.clone())
                        }
                        _ => None,
                    };
                    if let Some(m) = due {
                        send(&conn, &seq, tlog.as_deref(), &m);
                    }
                    std::thread::sleep(SENDER_POLL);
                }
            })
            .context("cannot start the MAVLink sender")?;
        Ok(())
    }

    fn send(&self, msg: &MavMessage) {
        send(&self.conn, &self.seq, self.tlog.as_deref(), msg);
    }

    /// Sends `msg` now and has the sender repeat it.
    fn send_setpoint(&self, msg: MavMessage) {
        self.send(&msg);
        *self.setpoint.lock().unwrap_or_else(|p| p.into_inner()) = Some((msg, Instant::now()));
    }

    /// Replaces what the sender repeats, keeping when it last went out.
    fn refresh_setpoint(&self, msg: MavMessage) {
        if let Some((m, _)) = self.setpoint.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
            *m = msg;
        }
    }

    /// Takes in one message from the vehicle (the vehicle's system only, once known).
    fn absorb(&mut self, h: MavHeader, msg: MavMessage, at: Instant) {
        if self.target != (0, 0) && h.system_id != u32::from(self.target.0) {
            return;
        }
        if self.target != (0, 0) {
            let tm = &mut self.tm;
            tm.received += 1;
            if let Some(last) = tm.last_seq {
                // MAVLink numbers each sender's messages modulo 256: a gap is loss.
                tm.lost_msgs += u64::from(h.sequence.wrapping_sub(last).wrapping_sub(1));
            }
            tm.last_seq = Some(h.sequence);
        }
        let tm = &mut self.tm;
        let mut clock = |ms: u32| tm.clock_ms = Some(tm.clock_ms.map_or(ms, |c| c.max(ms)));
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                if hb.mavtype == MavType::MAV_TYPE_GCS {
                    return;
                }
                self.last_heartbeat = Instant::now();
                self.tm.mode = Some(hb.custom_mode);
                if self.entered && !self.autopilot.in_mode(hb.custom_mode) {
                    self.tm.off_mode = true;
                    self.tm.left_mode.get_or_insert(hb.custom_mode);
                }
                if self.lost {
                    self.lost = false;
                    tracing::info!(
                        "{}: the vehicle at {} is back: it rejoins at the next tick",
                        self.name,
                        self.cfg.address()
                    );
                }
            }
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                roll,
                yaw,
                ..
            }) => {
                clock(time_boot_ms);
                let a = &mut self.tm.attitudes;
                if a.back().is_none_or(|b| b.0 != time_boot_ms) {
                    a.push_back((time_boot_ms, f64::from(roll), f64::from(yaw)));
                    if a.len() > KEEP_ATTITUDES {
                        a.pop_front();
                    }
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                clock(p.time_boot_ms);
                let (x, y) = frames::scenario_xy_from_ned(f64::from(p.x), f64::from(p.y));
                self.tm.local = Some((p.time_boot_ms, x, y));
                self.tm.local_kin = Some(Kinematics {
                    time_ms: p.time_boot_ms,
                    height_m: -f64::from(p.z),
                    climb_mps: -f64::from(p.vz),
                    speed_mps: f64::from(p.vx).hypot(f64::from(p.vy)),
                });
            }
            MavMessage::GLOBAL_POSITION_INT(p) => {
                clock(p.time_boot_ms);
                // lat = lon = 0: no fix (what an autopilot without one sends).
                if p.lat == 0 && p.lon == 0 {
                    return;
                }
                let Some(o) = self.origin else {
                    if !self.said_no_origin {
                        self.said_no_origin = true;
                        tracing::info!(
                            "{}: GLOBAL_POSITION_INT is not used: the scenario has no [origin] to put it on \
                             (LOCAL_POSITION_NED is the truth)",
                            self.name
                        );
                    }
                    return;
                };
                let (lat, lon) = (f64::from(p.lat) * 1e-7, f64::from(p.lon) * 1e-7);
                let (x, y) = frames::scenario_xy_from_geodetic(o.lat_deg, o.lon_deg, lat, lon);
                self.tm.gps = Some((p.time_boot_ms, x, y));
                self.tm.gps_kin = Some(Kinematics {
                    time_ms: p.time_boot_ms,
                    height_m: f64::from(p.relative_alt) / 1000.0,
                    climb_mps: -f64::from(p.vz) / 100.0,
                    speed_mps: f64::from(p.vx).hypot(f64::from(p.vy)) / 100.0,
                });
            }
            MavMessage::NAMED_VALUE_FLOAT(n) if n.name.to_str().is_ok_and(|s| s == self.cfg.snr_name()) => {
                clock(n.time_boot_ms);
                self.tm.snr = Some((n.time_boot_ms, f64::from(n.value)));
                self.tm.snr_at = Some(at);
            }
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                self.tm.mode_ack = Some(a.result);
            }
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                self.tm.request_ack = Some(a.result);
            }
            MavMessage::AUTOPILOT_VERSION(v) => {
                self.tm.version = Some((v.flight_sw_version, v.capabilities.bits()));
            }
            MavMessage::PARAM_VALUE(p) => {
                if let Ok(id) = p.param_id.to_str() {
                    self.tm.params.insert(id.to_string(), p.param_value);
                }
            }
            _ => {}
        }
    }

    /// Takes in what came within `wait`; whether anything came.
    fn pump(&mut self, wait: Duration) -> bool {
        match self.rx.recv_timeout(wait) {
            Ok((h, m, at)) => {
                self.absorb(h, m, at);
                while let Ok((h, m, at)) = self.rx.try_recv() {
                    self.absorb(h, m, at);
                }
                true
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => false,
        }
    }

    /// Waits for the vehicle's first HEARTBEAT, and takes its system and component.
    fn wait_heartbeat(&mut self) -> Result<HEARTBEAT_DATA> {
        let deadline = Instant::now() + self.cfg.timeout();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                bail!(
                    "{}: no HEARTBEAT from a vehicle at {} within {} s (is the vehicle running and \
                     sending to that address?)",
                    self.name,
                    self.cfg.address(),
                    self.cfg.timeout().as_secs_f64()
                );
            }
            match self.rx.recv_timeout(left) {
                Ok((h, MavMessage::HEARTBEAT(hb), _)) if hb.mavtype != MavType::MAV_TYPE_GCS => {
                    self.target = (h.system_id as u8, h.component_id);
                    self.tm.mode = Some(hb.custom_mode);
                    self.last_heartbeat = Instant::now();
                    return Ok(hb);
                }
                Ok((h, m, at)) => self.absorb(h, m, at),
                Err(_) => {}
            }
        }
    }

    /// The autopilot: `--mavlink-autopilot`'s, else the HEARTBEAT's (one the shim does
    /// not know is refused).
    fn choose_autopilot(&mut self, hb: &HEARTBEAT_DATA) -> Result<()> {
        let (id, mavtype) = (hb.autopilot as u8, hb.mavtype as u8);
        let said = Autopilot::from_heartbeat(id, mavtype);
        self.autopilot = match self.cfg.autopilot() {
            Some(a) => {
                if said.as_ref() != Ok(&a) {
                    tracing::warn!(
                        "{}: flying the vehicle at {} as {} (`--mavlink-autopilot`), though its HEARTBEAT says {}",
                        self.name,
                        self.cfg.address(),
                        a.name(),
                        autopilot::autopilot_name(id)
                    );
                }
                a
            }
            None => said.map_err(|why| {
                anyhow!(
                    "{}: the vehicle at {} is {why}: the shim flies ArduPlane (GUIDED) and PX4 (OFFBOARD); \
                     `--mavlink-autopilot arduplane` or `px4` flies it as one of them",
                    self.name,
                    self.cfg.address()
                )
            })?,
        };
        self.mask = self.autopilot.type_mask(self.cfg.mask_reading());
        if self.autopilot == Autopilot::Px4 && self.cfg.mask_given() {
            tracing::warn!(
                "{}: `--mavlink-type-mask` is for ArduPilot: PX4 reads the MAVLink definition and is sent \
                 {PX4_ATTITUDE_AND_THRUST} (attitude and thrust)",
                self.name
            );
        }
        Ok(())
    }

    /// Asks for `AUTOPILOT_VERSION` and the autopilot's parameters, and takes what
    /// comes within [`IDENTIFY_WAIT`]; says what it found; sets up PX4's hold.
    fn identify(&mut self, hb: &HEARTBEAT_DATA, speed_mps: f64) {
        let a = self.autopilot;
        let request = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            param1: AUTOPILOT_VERSION_ID,
            target_system: self.target.0,
            target_component: self.target.1,
            ..Default::default()
        });
        let read = |name: &str, target: (u8, u8)| {
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: target.0,
                target_component: target.1,
                param_id: name.into(),
            })
        };
        let params = a.parameters(None);
        self.send(&request);
        for p in &params {
            self.send(&read(p.name, self.target));
        }
        let deadline = Instant::now() + IDENTIFY_WAIT;
        let mut resent = false;
        loop {
            let version_done = self.tm.version.is_some()
                || self.tm.request_ack.is_some_and(|r| {
                    !matches!(
                        r,
                        MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS
                    )
                });
            // ArduPlane answers one of its two roll-limit names.
            let params_done = match a {
                Autopilot::ArduPlane => params.iter().any(|p| self.tm.params.contains_key(p.name)),
                Autopilot::Px4 => params.iter().all(|p| self.tm.params.contains_key(p.name)),
            };
            if (version_done && params_done) || Instant::now() >= deadline {
                break;
            }
            if !resent && Instant::now() + IDENTIFY_WAIT / 2 >= deadline {
                // Half the wait gone: ask again for what has not come (a lost datagram).
                resent = true;
                if !version_done {
                    self.send(&request);
                }
                for p in params.iter().filter(|p| !self.tm.params.contains_key(p.name)) {
                    self.send(&read(p.name, self.target));
                }
            }
            self.pump(Duration::from_millis(20));
        }
        let version = self.tm.version.and_then(|(v, _)| Version::from_flight_sw(v));
        let value = |what: ParamUse| -> Option<(Param, f64)> {
            a.parameters(version)
                .into_iter()
                .chain(params.iter().copied())
                .filter(|p| p.what == what)
                .find_map(|p| self.tm.params.get(p.name).map(|v| (p, f64::from(*v) * p.scale)))
        };
        tracing::info!(
            "{}: vehicle {}/{} at {}: {} ({}, {}{}, custom mode {}), flown in {}",
            self.name,
            self.target.0,
            self.target.1,
            self.cfg.address(),
            a.name(),
            autopilot::autopilot_name(hb.autopilot as u8),
            version.map_or_else(|| "version not reported".into(), |v| format!("version {v}")),
            match hb.mavtype {
                MavType::MAV_TYPE_FIXED_WING => ", a fixed wing".to_string(),
                t => format!(", {t:?}"),
            },
            hb.custom_mode,
            a.mode_name()
        );
        if let Some((_, caps)) = self.tm.version
            && caps & CAPABILITY_SET_ATTITUDE_TARGET == 0
        {
            tracing::warn!(
                "{}: the vehicle's AUTOPILOT_VERSION does not list MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET: \
                 it may ignore the setpoints (the mode and the samples will tell)",
                self.name
            );
        }
        if !hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED) {
            tracing::warn!(
                "{}: the vehicle's HEARTBEAT says it is not armed: the shim does not arm an aircraft",
                self.name
            );
        }
        match value(ParamUse::RollLimit) {
            Some((p, limit)) if limit + 1e-6 < self.u_max => tracing::warn!(
                "{}: the vehicle's roll limit {} = {:.1}° is below the scenario's u_max {:.1}°: banks beyond it \
                 are flown at the limit (the samples report the bank flown)",
                self.name,
                p.name,
                limit.to_degrees(),
                self.u_max.to_degrees()
            ),
            Some(_) => {}
            None => tracing::info!(
                "{}: the vehicle did not report its roll limit ({}): it must be at least the scenario's u_max {:.1}°",
                self.name,
                params
                    .iter()
                    .filter(|p| p.what == ParamUse::RollLimit)
                    .map(|p| p.name)
                    .collect::<Vec<_>>()
                    .join(" or "),
                self.u_max.to_degrees()
            ),
        }
        if a == Autopilot::Px4 {
            if let Some((_, t)) = value(ParamUse::OffboardLoss)
                && t > 0.0
                && t < 2.0 * SETPOINT_PERIOD.as_secs_f64()
            {
                tracing::warn!(
                    "{}: PX4's COM_OF_LOSS_T {t} s is less than two setpoint periods ({} ms): a late setpoint \
                     makes it leave OFFBOARD",
                    self.name,
                    SETPOINT_PERIOD.as_millis()
                );
            }
            let pitch = value(ParamUse::PitchTrim).map_or(PX4_DEFAULT_PITCH_TRIM, |(_, v)| v);
            let thrust = value(ParamUse::ThrottleTrim).map_or(PX4_DEFAULT_THRUST_TRIM, |(_, v)| v);
            tracing::info!(
                "{}: PX4 runs no height or speed loop in offboard attitude control: the shim holds {speed_mps} m/s \
                 and the height at OFFBOARD, from pitch {:.2}° and thrust {thrust:.2} (FW_PSP_OFF, FW_THR_TRIM{})",
                self.name,
                pitch.to_degrees(),
                if value(ParamUse::PitchTrim).is_some() && value(ParamUse::ThrottleTrim).is_some() {
                    ""
                } else {
                    ", or PX4's defaults where not reported"
                }
            );
            self.hold = Some(Hold::new(Gains::default(), speed_mps, pitch, thrust));
        }
    }

    /// The kinematics the hold flies from: the fix the truth comes from.
    fn kinematics(&self) -> Option<Kinematics> {
        if self.tm.gps.is_some() {
            self.tm.gps_kin
        } else {
            self.tm.local_kin
        }
    }

    /// PX4's setpoint now for `roll`, stamped `stamp`: the hold's pitch and thrust from
    /// the newest report.
    fn px4_setpoint(&mut self, stamp: u32, roll: f64) -> MavMessage {
        let yaw = self.tm.attitudes.back().map_or(0.0, |a| a.2);
        let flown_roll = self.tm.attitudes.back().map_or(0.0, |a| a.1);
        let k = self.kinematics();
        let hold = self.hold.as_mut().expect("PX4 has a hold");
        let pt = match k {
            Some(k) => hold.update(k, flown_roll),
            None => hold.trim(),
        };
        px4_attitude_target(stamp, roll, yaw, pt, self.target)
    }

    /// The swarm's mode: PX4's setpoint stream first; then `MAV_CMD_DO_SET_MODE`,
    /// resent every second until its COMMAND_ACK; then the HEARTBEAT must report the
    /// mode within `--mavlink-mode-timeout-s` of the first request.
    fn enter_mode(&mut self) -> Result<()> {
        let a = self.autopilot;
        let mode = a.mode_name();
        if a == Autopilot::Px4 {
            // Wings level at the vehicle's clock: under lockstep a setpoint stamped at
            // its clock does not advance it.
            let stamp = if self.cfg.lockstep() {
                self.tm.clock_ms.unwrap_or(0)
            } else {
                self.own_clock_ms()
            };
            let sp = self.px4_setpoint(stamp, 0.0);
            self.send_setpoint(sp);
            let until = Instant::now() + PX4_PRESTREAM;
            while Instant::now() < until {
                self.pump(Duration::from_millis(20));
            }
        }
        let first = Instant::now();
        let ack_deadline = first + self.cfg.timeout();
        let mode_deadline = first + self.cfg.mode_timeout();
        self.tm.mode_ack = None;
        let mut acked = false;
        let mut rejected: Option<MavResult> = None;
        let mut next_send = first;
        let who = format!("the vehicle at {} ({})", self.cfg.address(), a.name());
        loop {
            let now = Instant::now();
            if acked && self.tm.mode.is_some_and(|m| a.in_mode(m)) {
                self.entered = true;
                self.tm.off_mode = false;
                self.tm.left_mode = None;
                tracing::info!("{}: {who} is in {mode}", self.name);
                return Ok(());
            }
            if now >= mode_deadline {
                let reports = self
                    .tm
                    .mode
                    .map_or_else(|| "nothing".into(), |m| a.describe_mode(m));
                match (acked, rejected) {
                    (true, _) => bail!(
                        "{}: {who} accepted MAV_CMD_DO_SET_MODE but did not enter {mode} within {} s: its HEARTBEAT \
                         reports {reports}",
                        self.name,
                        self.cfg.mode_timeout().as_secs_f64()
                    ),
                    (false, Some(r)) => bail!(
                        "{}: {who} refused {mode} (MAV_CMD_DO_SET_MODE) for {} s: {r:?}; its HEARTBEAT reports \
                         {reports}",
                        self.name,
                        self.cfg.mode_timeout().as_secs_f64()
                    ),
                    (false, None) => bail!(
                        "{}: {who} did not enter {mode} within {} s: no COMMAND_ACK to MAV_CMD_DO_SET_MODE; its \
                         HEARTBEAT reports {reports}",
                        self.name,
                        self.cfg.mode_timeout().as_secs_f64()
                    ),
                }
            }
            if !acked && now >= ack_deadline {
                bail!(
                    "{}: {who} did not acknowledge MAV_CMD_DO_SET_MODE ({mode}) within {} s",
                    self.name,
                    self.cfg.timeout().as_secs_f64()
                );
            }
            if !acked && now >= next_send {
                self.send(&set_mode(a, self.target));
                self.last_mode_request = now;
                next_send = now + Duration::from_secs(1);
            }
            self.pump(Duration::from_millis(20));
            match self.tm.mode_ack.take() {
                None | Some(MavResult::MAV_RESULT_IN_PROGRESS) => {}
                Some(MavResult::MAV_RESULT_ACCEPTED) => acked = true,
                // PX4's answer while its offboard signal is not there yet: asked again.
                Some(r @ MavResult::MAV_RESULT_TEMPORARILY_REJECTED) => {
                    if rejected.is_none() {
                        tracing::warn!(
                            "{}: {who} refused {mode} for now ({r:?}): asking again",
                            self.name
                        );
                    }
                    rejected = Some(r);
                }
                Some(r) => bail!(
                    "{}: the vehicle at {} refused {mode} (MAV_CMD_DO_SET_MODE, {}): {r:?}",
                    self.name,
                    self.cfg.address(),
                    match a {
                        Autopilot::ArduPlane => format!("custom mode {ARDUPLANE_GUIDED}"),
                        Autopilot::Px4 => format!("main mode {}", autopilot::PX4_MAIN_OFFBOARD),
                    }
                ),
            }
        }
    }

    /// The shim's own clock (ms since it connected), for free-running stamps.
    fn own_clock_ms(&self) -> u32 {
        self.started.elapsed().as_millis().min(u128::from(u32::MAX)) as u32
    }

    /// Whether the link counts as lost now (no HEARTBEAT for [`LINK_LOST`]); says so
    /// once.
    fn check_lost(&mut self) -> bool {
        if !self.lost && self.last_heartbeat.elapsed() > LINK_LOST {
            self.lost = true;
            tracing::warn!(
                "{}: lost the vehicle at {} (no HEARTBEAT for {} s): a missing agent until it is heard again",
                self.name,
                self.cfg.address(),
                LINK_LOST.as_secs_f64()
            );
        }
        self.lost
    }

    /// An ArduPlane that left GUIDED (a restart, a pilot's switch) is asked back, at
    /// most once a second; its COMMAND_ACK is not waited for.
    fn keep_guided(&mut self) {
        if self.tm.mode.is_some_and(|m| !self.autopilot.in_mode(m))
            && self.last_mode_request.elapsed() > Duration::from_secs(1)
        {
            tracing::warn!(
                "{}: the vehicle left GUIDED (it reports {}): asking it back",
                self.name,
                self.tm
                    .mode
                    .map_or_else(String::new, |m| self.autopilot.describe_mode(m))
            );
            self.send(&set_mode(self.autopilot, self.target));
            self.last_mode_request = Instant::now();
        }
    }

    /// A PX4 that left OFFBOARD: the error that ends the agent (the swarm counts it
    /// lost), naming the mode it reports.
    fn check_left(&self, tick: u32) -> Result<()> {
        if self.autopilot.asked_back() {
            return Ok(());
        }
        if let Some(m) = self.tm.left_mode {
            bail!(
                "{}: the vehicle at {} ({}) left {} during tick {tick}: its HEARTBEAT reports {} (a failsafe, or a \
                 pilot taking over); it no longer flies the swarm's commands and is not asked back: agent lost",
                self.name,
                self.cfg.address(),
                self.autopilot.name(),
                self.autopilot.mode_name(),
                self.autopilot.describe_mode(m)
            );
        }
        Ok(())
    }

    /// The fix the truth comes from: GPS on the scenario's `[origin]` once one came,
    /// else `LOCAL_POSITION_NED`.
    fn fix(&self) -> Option<Fix> {
        self.tm.gps.or(self.tm.local)
    }

    /// The true pose from the last fix and attitude, in the scenario's frame.
    fn true_pose(&self) -> Option<[f64; 3]> {
        let (_, x, y) = self.fix()?;
        let &(_, _, yaw) = self.tm.attitudes.back()?;
        Some([x, y, frames::heading_from_yaw(yaw)])
    }

    /// The bank angle applied over (`from_ms`, `to_ms`] from the `ATTITUDE` rolls of
    /// that window ([`frames::equivalent_bank`]), with a roll-loop overshoot (up to
    /// [`ABSURD_BANK_RAD`]) clamped to ±u_max; NaN without a report.
    fn applied_bank(&self, from_ms: u32, to_ms: u32) -> f64 {
        let banks: Vec<f64> = self
            .tm
            .attitudes
            .iter()
            .filter(|a| a.0 > from_ms && a.0 <= to_ms)
            .map(|a| frames::bank_from_roll(a.1))
            .collect();
        let Some(u) = frames::equivalent_bank(&banks) else {
            return f64::NAN;
        };
        if u.abs() > self.u_max && u.abs() <= ABSURD_BANK_RAD {
            self.u_max.copysign(u)
        } else {
            u
        }
    }

    fn missing(&self) -> Step {
        Step {
            applied_bank_rad: f64::NAN,
            snr: f64::NAN,
            true_pose: None,
        }
    }
}

impl Vehicle for MavlinkVehicle {
    /// The pose at tick 0: the vehicle's newest fix (the first is waited for at most
    /// the timeout); unknown without one. With `--mavlink-start fix` it is also the
    /// agent's start, its prior.
    fn start(&mut self) -> Result<Option<[f64; 3]>> {
        // The newest fix: whatever came since the connection first.
        self.pump(Duration::ZERO);
        let deadline = Instant::now() + self.cfg.timeout();
        while self.true_pose().is_none() && Instant::now() < deadline {
            self.pump(Duration::from_millis(50));
        }
        // Under the lockstep convention, tick 0 is the vehicle's time 0.
        if self.cfg.lockstep() {
            let at_zero = self.fix().is_some_and(|p| p.0 == 0);
            if !at_zero {
                tracing::warn!("{}: the vehicle's first fix is not at time_boot_ms 0", self.name);
            }
        }
        let pose = self.true_pose();
        self.bank_from_ms = self.fix().map(|f| f.0);
        match (pose, self.tm.gps, self.origin) {
            (None, ..) => tracing::warn!(
                "{}: no position fix and ATTITUDE from the vehicle within {} s: its true pose is unknown",
                self.name,
                self.cfg.timeout().as_secs_f64()
            ),
            (Some(_), Some(_), Some(o)) => tracing::info!(
                "{}: the vehicle's fixes are its GPS (GLOBAL_POSITION_INT) on the tangent plane at the scenario's \
                 origin ({}, {})",
                self.name,
                o.lat_deg,
                o.lon_deg
            ),
            (Some(_), ..) => tracing::info!("{}: the vehicle's fixes are its LOCAL_POSITION_NED", self.name),
        }
        Ok(pose)
    }

    /// Sends the setpoint of `tick` (and has it repeated), then waits for the end of
    /// the tick: under lockstep the vehicle's SNR stamped t·dt, otherwise an
    /// `ATTITUDE` [`FREE_WINDOW`]·dt after the vehicle's clock at the command.
    fn step(&mut self, tick: u32, bank: f64) -> Result<Step> {
        let began = Instant::now();
        let step = self.fly_tick(tick, bank)?;
        self.ticks += 1;
        self.step_time += began.elapsed();
        Ok(step)
    }

    fn joins_running_swarms(&self) -> bool {
        true
    }
}

/// How a wait for the vehicle's telemetry ended.
enum Waited {
    Done,
    /// The link is lost, or the telemetry did not come: the tick is missing.
    Missing,
}

impl MavlinkVehicle {
    /// Waits until `done` holds for the telemetry, for at most [`LINK_LOST`]; for a
    /// free-running PX4 the repeated setpoint follows each new report meanwhile.
    fn wait_for(&mut self, tick: u32, roll: f64, done: impl Fn(&Telemetry) -> bool) -> Result<Waited> {
        let deadline = Instant::now() + LINK_LOST;
        let mut seen = self.kinematics().map(|k| k.time_ms);
        loop {
            self.check_left(tick)?;
            if done(&self.tm) {
                return Ok(Waited::Done);
            }
            if self.check_lost() {
                return Ok(Waited::Missing);
            }
            if Instant::now() > deadline {
                tracing::warn!(
                    "{}: no telemetry for tick {tick} from the vehicle within {} s",
                    self.name,
                    LINK_LOST.as_secs_f64()
                );
                return Ok(Waited::Missing);
            }
            self.pump(Duration::from_millis(20));
            if self.hold.is_some() && !self.cfg.lockstep() {
                let now = self.kinematics().map(|k| k.time_ms);
                if now != seen {
                    seen = now;
                    let sp = self.px4_setpoint(self.own_clock_ms(), roll);
                    self.refresh_setpoint(sp);
                }
            }
        }
    }

    /// [`Vehicle::step`] without its bookkeeping.
    fn fly_tick(&mut self, tick: u32, bank: f64) -> Result<Step> {
        // Whatever came since the last tick first.
        self.pump(Duration::ZERO);
        self.check_left(tick)?;
        let roll = frames::roll_from_bank(bank);
        let lockstep = self.cfg.lockstep();
        let (start_ms, end_ms, stamp) = if lockstep {
            let end = tick.saturating_mul(self.dt_ms);
            (end.saturating_sub(self.dt_ms), end, end)
        } else {
            let now = self.tm.clock_ms.unwrap_or(0);
            let window = (f64::from(self.dt_ms) * FREE_WINDOW).round() as u32;
            (now, now.saturating_add(window), self.own_clock_ms())
        };
        // The bank of the tick's motion: lockstep, the tick itself; free-running, from
        // the end of the last tick's window (what the filter propagates from: the
        // truth and the estimate of tick t − 1 are of that instant) to this one's end,
        // so that the part flown before the command came, on the bank before, is
        // counted where it was flown.
        let bank_from = if lockstep {
            start_ms
        } else {
            self.bank_from_ms
                .replace(end_ms)
                .map_or(start_ms, |b| b.min(start_ms))
        };
        if self.autopilot.asked_back() {
            self.keep_guided();
        }
        // The tick counts only if no HEARTBEAT outside the mode comes before its end.
        self.tm.off_mode = self.tm.mode.is_some_and(|m| !self.autopilot.in_mode(m));
        let px4_lockstep = lockstep && self.hold.is_some();
        if px4_lockstep {
            // Sub-steps of PX4_SUBSTEP_MS of the vehicle's time, each a setpoint from
            // the last report; the tick ends with the last one's report.
            let n = self.dt_ms.div_ceil(PX4_SUBSTEP_MS).max(1);
            for k in 1..=n {
                let sub = start_ms + (u64::from(self.dt_ms) * u64::from(k) / u64::from(n)) as u32;
                let sp = self.px4_setpoint(sub, roll);
                self.send_setpoint(sp);
                if self.check_lost() {
                    return Ok(self.missing());
                }
                if let Waited::Missing = self.wait_for(tick, roll, |tm| tm.snr.is_some_and(|s| s.0 >= sub))? {
                    return Ok(self.missing());
                }
            }
        } else {
            let setpoint = match self.hold {
                Some(_) => self.px4_setpoint(stamp, roll),
                None => attitude_target(stamp, roll as f32, self.target, self.mask),
            };
            self.send_setpoint(setpoint);
            if self.check_lost() {
                return Ok(self.missing());
            }
            let waited = if lockstep {
                self.wait_for(tick, roll, |tm| tm.snr.is_some_and(|s| s.0 >= end_ms))?
            } else {
                self.wait_for(tick, roll, |tm| {
                    tm.attitudes.back().is_some_and(|a| a.0 >= end_ms)
                })?
            };
            if let Waited::Missing = waited {
                return Ok(self.missing());
            }
        }
        if lockstep {
            // Reported: nothing to make good until the next tick's setpoint.
            *self.setpoint.lock().unwrap_or_else(|p| p.into_inner()) = None;
            if let Some(at) = self.tm.snr_at {
                self.handoff += at.elapsed();
            }
        } else if self.hold.is_some()
            && let Some(c) = self.tm.clock_ms
        {
            let period = self.rate.period(c);
            self.repeat_ns.store(period.as_nanos() as u64, Ordering::Relaxed);
        }
        let truth = self.true_pose();
        if self.tm.off_mode {
            // Not flown in the swarm's mode (as far as the HEARTBEATs say): not a
            // sample of the swarm's command.
            if !self.said_off_mode {
                self.said_off_mode = true;
                tracing::warn!(
                    "{}: tick {tick}: the vehicle is not in {} (it reports {}): its sample is left out, it did not fly \
                     the swarm's command",
                    self.name,
                    self.autopilot.mode_name(),
                    self.tm
                        .mode
                        .map_or_else(String::new, |m| self.autopilot.describe_mode(m))
                );
            }
            return Ok(Step {
                true_pose: truth,
                ..self.missing()
            });
        }
        if self.said_off_mode {
            self.said_off_mode = false;
            tracing::info!(
                "{}: tick {tick}: the vehicle is in {} again: its samples count again",
                self.name,
                self.autopilot.mode_name()
            );
        }
        let snr = match self.tm.snr {
            Some((ms, z)) if ms > start_ms => z,
            _ => f64::NAN,
        };
        let step = Step {
            applied_bank_rad: self.applied_bank(bank_from, end_ms),
            snr,
            true_pose: truth,
        };
        tracing::debug!(
            "{}: tick {tick}: commanded {bank}, applied {}, SNR {snr}, pose {:?}",
            self.name,
            step.applied_bank_rad,
            step.true_pose
        );
        Ok(step)
    }
}

impl Drop for MavlinkVehicle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let (n, lost) = (self.tm.received, self.tm.lost_msgs);
        let pct = if n + lost > 0 {
            100.0 * lost as f64 / (n + lost) as f64
        } else {
            0.0
        };
        if self.ticks > 0 {
            let per_tick = |d: Duration| d.as_secs_f64() * 1e3 / self.ticks as f64;
            tracing::info!(
                "{}: {} ticks, {:.3} ms each from the setpoint to the tick's last report ({:.3} ms of it \
                 from the reader thread's receipt of that report to the tick's end)",
                self.name,
                self.ticks,
                per_tick(self.step_time),
                per_tick(self.handoff)
            );
        }
        tracing::info!(
            "{}: received {n} MAVLink messages from the vehicle, {lost} lost on the way ({pct:.1} %, from its sequence numbers)",
            self.name
        );
        if let Some(t) = &self.tlog {
            let n = t.finish();
            tracing::info!(
                "{}: wrote {n} MAVLink messages to {}",
                self.name,
                t.path().display()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_setpoint_carries_the_mask_of_the_chosen_reading() {
        use super::super::autopilot::MaskReading;
        for (reading, bits) in [(MaskReading::Arduplane, 198), (MaskReading::Definition, 71)] {
            match attitude_target(1000, 0.2, (1, 1), Autopilot::ArduPlane.type_mask(reading)) {
                MavMessage::SET_ATTITUDE_TARGET(d) => assert_eq!(d.type_mask.bits(), bits),
                m => panic!("not a SET_ATTITUDE_TARGET: {m:?}"),
            }
        }
    }

    #[test]
    fn px4s_setpoint_carries_roll_pitch_and_thrust_as_its_handler_reads_them() {
        let pt = PitchThrust {
            pitch_rad: 0.05,
            thrust: 0.63,
        };
        match px4_attitude_target(1000, -0.3, 1.1, pt, (1, 1)) {
            MavMessage::SET_ATTITUDE_TARGET(d) => {
                assert_eq!(d.type_mask.bits(), 7);
                assert_eq!(autopilot::px4_reads(d.type_mask.bits()), (true, false, true));
                let q = d.q.map(f64::from);
                // matrix::Eulerf{q}: phi, theta as PX4's handler takes them.
                assert!((frames::roll_from_quaternion(q) + 0.3).abs() < 1e-6);
                assert!((frames::pitch_from_quaternion(q) - 0.05).abs() < 1e-6);
                assert_eq!(d.thrust, 0.63);
            }
            m => panic!("not a SET_ATTITUDE_TARGET: {m:?}"),
        }
    }

    #[test]
    fn the_mode_requests_are_each_autopilots() {
        for (a, p2) in [(Autopilot::ArduPlane, 15.0), (Autopilot::Px4, 6.0)] {
            match set_mode(a, (1, 1)) {
                MavMessage::COMMAND_LONG(c) => {
                    assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
                    assert_eq!((c.param1, c.param2, c.param3), (1.0, p2, 0.0));
                }
                m => panic!("not a COMMAND_LONG: {m:?}"),
            }
        }
    }
}
