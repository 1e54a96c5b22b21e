//! The MAVLink vehicle: a [`Vehicle`] whose ticks an autopilot flies. The protocol,
//! rates and frames are docs/mavlink.md's; in short:
//!
//! - at the start, wait for the vehicle's HEARTBEAT (at most `--mavlink-timeout-s`,
//!   or a one-line error naming the address), then put it in GUIDED with
//!   `MAV_CMD_DO_SET_MODE` (custom mode 15, ArduPlane's GUIDED) and check its
//!   COMMAND_ACK (a refusal is an error). The shim's own HEARTBEAT (a ground station)
//!   goes out at 1 Hz from a thread of its own;
//! - per tick, the planner's bank angle goes out as `SET_ATTITUDE_TARGET` (roll in the
//!   quaternion, wings otherwise level), repeated at 10 Hz by that thread until the
//!   next tick so GUIDED's timeout never lapses;
//! - the tick's sample is the roll the vehicle reported in `ATTITUDE` during the tick,
//!   as the one bank that turns it as much ([`frames::equivalent_bank`]), and the last
//!   `NAMED_VALUE_FLOAT` named `SNR`; the truth (for scoring only) is its last
//!   `LOCAL_POSITION_NED` and `ATTITUDE` yaw;
//! - no HEARTBEAT for [`LINK_LOST`]: the vehicle is lost; its samples go out as NaN
//!   (the estimator's gate rejects them: a missing agent) until it is heard again,
//!   when it rejoins at the current tick (put back in GUIDED if it left it).

use super::frames;
use super::options::{LINK_LOST, MaskReading, MavlinkConfig};
use super::tlog::Tlog;
use crate::runtime::agent::flight::{Step, Vehicle};
use ::mavlink::dialects::common::{
    ATTITUDE_DATA, AttitudeTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd,
    MavMessage, MavModeFlag, MavResult, MavState, MavType, SET_ATTITUDE_TARGET_DATA,
};
use ::mavlink::error::MessageReadError;
use ::mavlink::{Connectable, ConnectionAddress, MavConnection, MavHeader, MavlinkVersion};
use anyhow::{Context, Result, bail};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// ArduPlane's GUIDED (`Mode::Number::GUIDED`).
pub const ARDUPLANE_GUIDED: u32 = 15;
/// This shim's MAVLink identity: a ground station's system id and Mission Planner's
/// component id.
pub const SYSTEM_ID: u32 = 255;
pub const COMPONENT_ID: u8 = 190;
/// How long after its last send the setpoint is sent again (10 Hz): between ticks
/// free-running, so that GUIDED's timeout never lapses; under lockstep only while a
/// tick waits for its report (a lost datagram), never as a duplicate of a setpoint
/// just sent or of a tick already reported.
pub const SETPOINT_PERIOD: Duration = Duration::from_millis(100);
/// How often the sender thread looks whether a repeat or a HEARTBEAT is due.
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

/// The setpoint of one tick: `roll` (rad) in the quaternion, the rest left to the
/// autopilot (it holds speed and height itself), with the `type_mask` of `reading`.
pub fn attitude_target(time_boot_ms: u32, roll: f32, target: (u8, u8), reading: MaskReading) -> MavMessage {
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
        type_mask: match reading {
            MaskReading::Arduplane => ARDUPLANE_ROLL_ONLY,
            MaskReading::Definition => DEFINITION_ATTITUDE_ONLY,
        },
    })
}

/// 198 = 2 + 4 + 64 + 128: "roll from `q`, nothing else" as ArduPlane reads it.
/// ArduPlane's handler (`GCS_MAVLINK_Plane::handle_set_attitude_target`, ArduPilot's
/// sources in the search index, 4.x) inverts the mask, keeps `a = inverted & 0b1000_0111`
/// and forces the roll if `a & 0b1000_0001 != 0`, the pitch if `a & 0b1000_0010 != 0`,
/// the yaw if `a & 0b1000_0100 != 0` (or `a == 0b1000_0000`, "all angles"), and the
/// throttle if `inverted & 0b0100_0000 != 0`. Each angle test includes bit 7 (the
/// attitude used), so any mask with bit 7 clear forces all three angles; only with
/// ATTITUDE_IGNORE set do the rate bits pick angles: bit 0 clear (roll) with bits 1, 2
/// and 6 set (pitch, yaw, throttle left alone) forces the roll alone and leaves pitch
/// (the height loop) and throttle (the speed loop) to TECS. `attitude_mask_forces`
/// below transcribes that reading, and its test pins this value.
pub const ARDUPLANE_ROLL_ONLY: AttitudeTargetTypemask =
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE);

/// 71 = 1 + 2 + 4 + 64: by the MAVLink definition, the attitude in `q` with the body
/// rates and the thrust ignored (a vehicle that reads the definition, such as PX4).
/// ArduPlane reads it as "roll, pitch and yaw from `q`": pitch 0.
pub const DEFINITION_ATTITUDE_ONLY: AttitudeTargetTypemask =
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE);

/// What ArduPlane forces from a `SET_ATTITUDE_TARGET` with this `type_mask`: (roll,
/// pitch, yaw, throttle), as its handler's bit tests read it ([`ARDUPLANE_ROLL_ONLY`]).
#[cfg(test)]
fn attitude_mask_forces(type_mask: u8) -> (bool, bool, bool, bool) {
    let inverted = type_mask ^ 0xFF;
    let a = inverted & 0b1000_0111;
    let all = a == 0b1000_0000;
    (
        a & 0b1000_0001 != 0 || all,
        a & 0b1000_0010 != 0 || all,
        a & 0b1000_0100 != 0 || all,
        inverted & 0b0100_0000 != 0,
    )
}

/// `MAV_CMD_DO_SET_MODE` to ArduPlane's GUIDED.
fn set_guided(target: (u8, u8)) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        param1: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
        param2: ARDUPLANE_GUIDED as f32,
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

/// What the vehicle last said, as the shim keeps it.
#[derive(Debug, Default)]
struct Telemetry {
    /// (`time_boot_ms`, roll, yaw) of recent `ATTITUDE` reports, oldest first.
    attitudes: VecDeque<(u32, f64, f64)>,
    /// (`time_boot_ms`, north, east) of the last `LOCAL_POSITION_NED`.
    position: Option<(u32, f64, f64)>,
    /// (`time_boot_ms`, value) of the last SNR, and when the reader thread received it.
    snr: Option<(u32, f64)>,
    snr_at: Option<Instant>,
    /// The latest `time_boot_ms` the vehicle reported.
    clock_ms: Option<u32>,
    /// The custom mode of its last HEARTBEAT.
    mode: Option<u32>,
    /// The last COMMAND_ACK of `MAV_CMD_DO_SET_MODE`.
    mode_ack: Option<MavResult>,
    /// The sequence number of the vehicle's last message, the messages received
    /// from it and the ones its sequence numbers say were lost on the way.
    last_seq: Option<u8>,
    received: u64,
    lost_msgs: u64,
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
    /// The vehicle's (system, component).
    target: (u8, u8),
    tm: Telemetry,
    last_heartbeat: Instant,
    lost: bool,
    last_mode_request: Instant,
    /// Tick length (ms) and u_max of the scenario.
    dt_ms: u32,
    u_max: f64,
    started: Instant,
    /// The ticks flown and the wall time they took (setpoint to last report), and of
    /// that, the hand-off of the tick's last report from the reader thread to this one.
    ticks: u64,
    step_time: Duration,
    handoff: Duration,
}

impl MavlinkVehicle {
    /// Opens the link, waits for the vehicle's HEARTBEAT and puts it in GUIDED.
    pub fn connect(name: &str, cfg: &MavlinkConfig, dt_s: f64, u_max: f64) -> Result<Self> {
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
            target: (0, 0),
            tm: Telemetry::default(),
            last_heartbeat: now,
            lost: false,
            last_mode_request: now,
            dt_ms: (dt_s * 1000.0).round() as u32,
            u_max,
            started: now,
            ticks: 0,
            step_time: Duration::ZERO,
            handoff: Duration::ZERO,
        };
        v.spawn_sender()?;
        v.wait_heartbeat()?;
        v.enter_guided()?;
        Ok(v)
    }

    /// The thread that sends the shim's HEARTBEAT at 1 Hz and repeats the setpoint
    /// [`SETPOINT_PERIOD`] after it last went out (10 Hz).
    fn spawn_sender(&self) -> Result<()> {
        let (conn, stop, seq, tlog, setpoint) = (
            self.conn.clone(),
            self.stop.clone(),
            self.seq.clone(),
            self.tlog.clone(),
            self.setpoint.clone(),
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
                    let due = match setpoint.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
                        Some((m, at)) if now.duration_since(*at) >= SETPOINT_PERIOD => {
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
                self.tm.position = Some((p.time_boot_ms, f64::from(p.x), f64::from(p.y)));
            }
            MavMessage::NAMED_VALUE_FLOAT(n) if n.name.to_str().is_ok_and(|s| s == self.cfg.snr_name()) => {
                clock(n.time_boot_ms);
                self.tm.snr = Some((n.time_boot_ms, f64::from(n.value)));
                self.tm.snr_at = Some(at);
            }
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                self.tm.mode_ack = Some(a.result);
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
    fn wait_heartbeat(&mut self) -> Result<()> {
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
                    tracing::info!(
                        "{}: vehicle {}/{} at {} ({:?}, {:?}, custom mode {})",
                        self.name,
                        self.target.0,
                        self.target.1,
                        self.cfg.address(),
                        hb.mavtype,
                        hb.autopilot,
                        hb.custom_mode
                    );
                    return Ok(());
                }
                Ok((h, m, at)) => self.absorb(h, m, at),
                Err(_) => {}
            }
        }
    }

    /// `MAV_CMD_DO_SET_MODE` to GUIDED, resent every second until its COMMAND_ACK.
    fn enter_guided(&mut self) -> Result<()> {
        let deadline = Instant::now() + self.cfg.timeout();
        self.tm.mode_ack = None;
        let mut next_send = Instant::now();
        loop {
            let now = Instant::now();
            if now >= deadline {
                bail!(
                    "{}: the vehicle at {} did not acknowledge MAV_CMD_DO_SET_MODE (GUIDED, custom mode \
                     {ARDUPLANE_GUIDED}) within {} s",
                    self.name,
                    self.cfg.address(),
                    self.cfg.timeout().as_secs_f64()
                );
            }
            if now >= next_send {
                self.send(&set_guided(self.target));
                self.last_mode_request = now;
                next_send = now + Duration::from_secs(1);
            }
            self.pump(Duration::from_millis(50));
            match self.tm.mode_ack.take() {
                None => {}
                Some(MavResult::MAV_RESULT_ACCEPTED) => return Ok(()),
                Some(MavResult::MAV_RESULT_IN_PROGRESS) => {}
                Some(r) => bail!(
                    "{}: the vehicle at {} refused GUIDED (MAV_CMD_DO_SET_MODE, custom mode \
                     {ARDUPLANE_GUIDED}): {r:?}",
                    self.name,
                    self.cfg.address()
                ),
            }
        }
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

    /// A vehicle that left GUIDED (a restart, a pilot's switch) is asked back, at most
    /// once a second; its COMMAND_ACK is not waited for.
    fn keep_guided(&mut self) {
        if self.tm.mode.is_some_and(|m| m != ARDUPLANE_GUIDED)
            && self.last_mode_request.elapsed() > Duration::from_secs(1)
        {
            tracing::warn!(
                "{}: the vehicle left GUIDED (custom mode {:?}): asking it back",
                self.name,
                self.tm.mode
            );
            self.send(&set_guided(self.target));
            self.last_mode_request = Instant::now();
        }
    }

    /// The true pose from the last fix and attitude, in the scenario's frame.
    fn true_pose(&self) -> Option<[f64; 3]> {
        let (_, north, east) = self.tm.position?;
        let &(_, _, yaw) = self.tm.attitudes.back()?;
        let (x, y) = frames::scenario_xy_from_ned(north, east);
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
            let at_zero = self.tm.position.is_some_and(|p| p.0 == 0);
            if !at_zero {
                tracing::warn!("{}: the vehicle's first fix is not at time_boot_ms 0", self.name);
            }
        }
        let pose = self.true_pose();
        if pose.is_none() {
            tracing::warn!(
                "{}: no LOCAL_POSITION_NED and ATTITUDE from the vehicle within {} s: its true pose is unknown",
                self.name,
                self.cfg.timeout().as_secs_f64()
            );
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

impl MavlinkVehicle {
    /// [`Vehicle::step`] without its bookkeeping.
    fn fly_tick(&mut self, tick: u32, bank: f64) -> Result<Step> {
        // Whatever came since the last tick first.
        self.pump(Duration::ZERO);
        let roll = frames::roll_from_bank(bank) as f32;
        let (start_ms, end_ms, stamp) = if self.cfg.lockstep() {
            let end = tick.saturating_mul(self.dt_ms);
            (end.saturating_sub(self.dt_ms), end, end)
        } else {
            let now = self.tm.clock_ms.unwrap_or(0);
            let own = self.started.elapsed().as_millis().min(u128::from(u32::MAX)) as u32;
            let window = (f64::from(self.dt_ms) * FREE_WINDOW).round() as u32;
            (now, now.saturating_add(window), own)
        };
        let setpoint = attitude_target(stamp, roll, self.target, self.cfg.mask_reading());
        self.send(&setpoint);
        *self.setpoint.lock().unwrap_or_else(|p| p.into_inner()) = Some((setpoint, Instant::now()));
        if self.check_lost() {
            return Ok(self.missing());
        }
        self.keep_guided();
        // Silence from a vehicle that still beats: give up after LINK_LOST too.
        let deadline = Instant::now() + LINK_LOST;
        loop {
            let done = if self.cfg.lockstep() {
                self.tm.snr.is_some_and(|s| s.0 >= end_ms)
            } else {
                self.tm.attitudes.back().is_some_and(|a| a.0 >= end_ms)
            };
            if done {
                break;
            }
            if self.check_lost() {
                return Ok(self.missing());
            }
            if Instant::now() > deadline {
                tracing::warn!(
                    "{}: no telemetry for tick {tick} from the vehicle within {} s",
                    self.name,
                    LINK_LOST.as_secs_f64()
                );
                return Ok(self.missing());
            }
            self.pump(Duration::from_millis(20));
        }
        if self.cfg.lockstep() {
            // Reported: nothing to make good until the next tick's setpoint.
            *self.setpoint.lock().unwrap_or_else(|p| p.into_inner()) = None;
            if let Some(at) = self.tm.snr_at {
                self.handoff += at.elapsed();
            }
        }
        let snr = match self.tm.snr {
            Some((ms, z)) if ms > start_ms => z,
            _ => f64::NAN,
        };
        let step = Step {
            applied_bank_rad: self.applied_bank(start_ms, end_ms),
            snr,
            true_pose: self.true_pose(),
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
    fn arduplane_reads_the_shims_mask_as_roll_alone_and_the_definitions_as_every_angle() {
        assert_eq!(ARDUPLANE_ROLL_ONLY.bits(), 198);
        assert_eq!(
            attitude_mask_forces(ARDUPLANE_ROLL_ONLY.bits()),
            (true, false, false, false)
        );
        assert_eq!(DEFINITION_ATTITUDE_ONLY.bits(), 71);
        assert_eq!(
            attitude_mask_forces(DEFINITION_ATTITUDE_ONLY.bits()),
            (true, true, true, false)
        );
        // Bit 0 alone (the shim's mask for a few hours of 2026-12-18): every angle, and
        // the throttle forced to the message's thrust, 0.
        assert_eq!(attitude_mask_forces(1), (true, true, true, true));
    }

    #[test]
    fn the_setpoint_carries_the_mask_of_the_chosen_reading() {
        for (reading, bits) in [(MaskReading::Arduplane, 198), (MaskReading::Definition, 71)] {
            match attitude_target(1000, 0.2, (1, 1), reading) {
                MavMessage::SET_ATTITUDE_TARGET(d) => assert_eq!(d.type_mask.bits(), bits),
                m => panic!("not a SET_ATTITUDE_TARGET: {m:?}"),
            }
        }
    }
}
