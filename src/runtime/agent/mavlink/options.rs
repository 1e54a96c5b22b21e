//! The MAVLink shim's options as the command line gives them, and checked. Parsed in
//! every build: a binary without the `mavlink` feature still knows them and says
//! which feature they need.

use super::autopilot::{Autopilot, MaskReading};
use crate::args::InputError;
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The longest name a `NAMED_VALUE_FLOAT` carries (its `name` is `char[10]`).
pub const MAX_NAME_LEN: usize = 10;

/// How long without a HEARTBEAT before the vehicle counts as lost.
pub const LINK_LOST: Duration = Duration::from_secs(3);

#[derive(Debug, Clone, Args)]
pub struct MavlinkArgs {
    /// With `--shim mavlink`: the vehicle's MAVLink address, `udpin:HOST:PORT` (wait
    /// for the vehicle's packets and answer where they come from, as a ground
    /// station does), `udpout:HOST:PORT`, `tcpout:HOST:PORT` or `serial:PORT:BAUD`.
    #[arg(long, value_name = "ADDR")]
    pub mavlink: Option<String>,
    /// The simulator convention of docs/mavlink.md: tick t's setpoint is stamped
    /// `time_boot_ms` = t·dt and the vehicle advances to that time, exactly one tick
    /// of simulated time per tick. Without it the vehicle runs on its own clock (a
    /// real aircraft, or a simulator with a speed-up).
    #[arg(long, requires = "mavlink")]
    pub mavlink_lockstep: bool,
    /// The `NAMED_VALUE_FLOAT` that carries the SNR (at most 10 ASCII characters).
    #[arg(long, value_name = "NAME", default_value = "SNR", requires = "mavlink")]
    pub mavlink_snr_name: String,
    /// How long to wait for the vehicle's first HEARTBEAT, its COMMAND_ACK and its
    /// first position (s).
    #[arg(long, value_name = "S", default_value_t = 10.0, requires = "mavlink")]
    pub mavlink_timeout_s: f64,
    /// Write every MAVLink message sent and received to this telemetry log (`.tlog`:
    /// per message an 8-byte big-endian UNIX time in µs, then the MAVLink 2 packet),
    /// as Mission Planner and MAVProxy write it.
    #[arg(long, value_name = "FILE", requires = "mavlink")]
    pub mavlink_tlog: Option<PathBuf>,
    /// The agent's prior: `fix`, the vehicle's position fix at tick 0 (its last
    /// LOCAL_POSITION_NED and ATTITUDE yaw), sent to the estimator as the agent's start
    /// message; `scenario`, the scenario's `[[agents.start]]`. Default: `fix`, but
    /// `scenario` with `--mavlink-lockstep` (a lockstep vehicle starts there).
    #[arg(long, value_enum, value_name = "FROM", requires = "mavlink")]
    pub mavlink_start: Option<StartFrom>,
    /// How an ArduPilot vehicle reads SET_ATTITUDE_TARGET's `type_mask`: `arduplane`
    /// (its handler's own reading, the default: the shim sends 198, which ArduPlane
    /// takes as "roll from q, nothing else"), or `definition` (the MAVLink
    /// definition's: the shim sends 71, "attitude from q, no rates, no thrust";
    /// ArduPlane reads 71 as "roll, pitch and yaw from q", forcing pitch 0). PX4 reads
    /// the definition and is always sent 7 (attitude and thrust). docs/mavlink.md, "A
    /// real Pixhawk".
    #[arg(long, value_enum, value_name = "READING", requires = "mavlink")]
    pub mavlink_type_mask: Option<MaskReading>,
    /// Which autopilot flies the vehicle: `auto` (the default: its HEARTBEAT's
    /// `autopilot` says, ArduPilot 3 or PX4 12; any other is refused), `arduplane`
    /// (GUIDED) or `px4` (OFFBOARD), whatever its HEARTBEAT says.
    #[arg(
        long,
        value_enum,
        value_name = "AUTOPILOT",
        default_value = "auto",
        requires = "mavlink"
    )]
    pub mavlink_autopilot: AutopilotChoice,
    /// How long after its first MAV_CMD_DO_SET_MODE the vehicle has to report the
    /// swarm's mode (GUIDED, OFFBOARD) in its HEARTBEAT before the agent fails (s).
    #[arg(long, value_name = "S", default_value_t = 5.0, requires = "mavlink")]
    pub mavlink_mode_timeout_s: f64,
}

/// `--mavlink-autopilot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AutopilotChoice {
    /// From the vehicle's HEARTBEAT.
    Auto,
    /// ArduPilot's ArduPlane.
    Arduplane,
    /// PX4.
    Px4,
}

/// Where a MAVLink agent's prior comes from (`--mavlink-start`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StartFrom {
    /// The vehicle's fix at tick 0, reported as the agent's start.
    Fix,
    /// The scenario's start.
    Scenario,
}

/// The MAVLink shim's configuration, checked.
#[derive(Debug, Clone)]
pub struct MavlinkConfig {
    address: String,
    lockstep: bool,
    snr_name: String,
    timeout: Duration,
    tlog: Option<PathBuf>,
    reports_start: bool,
    mask: Option<MaskReading>,
    autopilot: Option<Autopilot>,
    mode_timeout: Duration,
}

/// The address forms `--mavlink` takes.
const FORMS: &str = "udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT or serial:PORT:BAUD";

impl MavlinkConfig {
    /// `--mavlink` and its companions, checked: `None` without `--mavlink`.
    pub fn from_args(args: &MavlinkArgs) -> Result<Option<Self>, InputError> {
        let Some(address) = &args.mavlink else {
            return Ok(None);
        };
        check_address(address)?;
        let name = &args.mavlink_snr_name;
        if name.is_empty() || name.len() > MAX_NAME_LEN || !name.is_ascii() || name.contains('\0') {
            return Err(InputError(format!(
                "`--mavlink-snr-name` must be 1 to {MAX_NAME_LEN} ASCII characters (a NAMED_VALUE_FLOAT name), got {name:?}"
            )));
        }
        for (option, s) in [
            ("--mavlink-timeout-s", args.mavlink_timeout_s),
            ("--mavlink-mode-timeout-s", args.mavlink_mode_timeout_s),
        ] {
            if !(s.is_finite() && s > 0.0 && s < 1e6) {
                return Err(InputError(format!(
                    "`{option}` must be a finite number > 0, got {s}"
                )));
            }
        }
        let autopilot = match args.mavlink_autopilot {
            AutopilotChoice::Auto => None,
            AutopilotChoice::Arduplane => Some(Autopilot::ArduPlane),
            AutopilotChoice::Px4 => Some(Autopilot::Px4),
        };
        if let (Some(Autopilot::Px4), Some(_)) = (autopilot, args.mavlink_type_mask) {
            return Err(InputError(
                "`--mavlink-type-mask` chooses an ArduPilot vehicle's reading of the mask: PX4 reads the \
                 MAVLink definition, and the shim sends it 7 (attitude and thrust)"
                    .into(),
            ));
        }
        Ok(Some(Self {
            address: address.clone(),
            lockstep: args.mavlink_lockstep,
            snr_name: name.clone(),
            timeout: Duration::from_secs_f64(args.mavlink_timeout_s),
            tlog: args.mavlink_tlog.clone(),
            reports_start: match args.mavlink_start {
                Some(StartFrom::Fix) => true,
                Some(StartFrom::Scenario) => false,
                None => !args.mavlink_lockstep,
            },
            mask: args.mavlink_type_mask,
            autopilot,
            mode_timeout: Duration::from_secs_f64(args.mavlink_mode_timeout_s),
        }))
    }

    /// The vehicle's address as given.
    pub fn address(&self) -> &str {
        &self.address
    }
    /// Whether the vehicle follows the lockstep convention.
    pub fn lockstep(&self) -> bool {
        self.lockstep
    }
    pub fn snr_name(&self) -> &str {
        &self.snr_name
    }
    /// How long to wait for the first HEARTBEAT, the COMMAND_ACK and the first fix.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }
    pub fn tlog(&self) -> Option<&Path> {
        self.tlog.as_deref()
    }
    /// Whose reading of `type_mask` an ArduPilot vehicle's setpoints are written for.
    pub fn mask_reading(&self) -> MaskReading {
        self.mask.unwrap_or(MaskReading::Arduplane)
    }
    /// Whether `--mavlink-type-mask` was given.
    pub fn mask_given(&self) -> bool {
        self.mask.is_some()
    }
    /// The autopilot `--mavlink-autopilot` names; `None` for `auto` (its HEARTBEAT says).
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.autopilot
    }
    /// How long the vehicle has to report the swarm's mode after the first request.
    pub fn mode_timeout(&self) -> Duration {
        self.mode_timeout
    }
    /// Whether the vehicle's fix at tick 0 goes to the estimator as the agent's start.
    pub fn reports_start(&self) -> bool {
        self.reports_start
    }
}

/// `ADDR` is one of [`FORMS`], with a port or a baud rate that is a number.
fn check_address(address: &str) -> Result<(), InputError> {
    let bad = |why: &str| InputError(format!("`--mavlink` must be {FORMS}, got {address:?}: {why}"));
    let (kind, rest) = address.split_once(':').ok_or_else(|| bad("no `KIND:`"))?;
    let (host, last) = rest
        .rsplit_once(':')
        .ok_or_else(|| bad("no `:PORT` or `:BAUD`"))?;
    if host.is_empty() {
        return Err(bad("no host or port name"));
    }
    match kind {
        "udpin" | "udpout" | "tcpout" => last
            .parse::<u16>()
            .map(drop)
            .map_err(|_| bad("the port is not a number in 0..=65535")),
        "serial" => match last.parse::<u32>() {
            Ok(b) if b > 0 => Ok(()),
            _ => Err(bad("the baud rate is not a positive number")),
        },
        _ => Err(bad("unknown kind")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(addr: &str) -> MavlinkArgs {
        MavlinkArgs {
            mavlink: Some(addr.into()),
            mavlink_lockstep: false,
            mavlink_snr_name: "SNR".into(),
            mavlink_timeout_s: 10.0,
            mavlink_tlog: None,
            mavlink_start: None,
            mavlink_type_mask: None,
            mavlink_autopilot: AutopilotChoice::Auto,
            mavlink_mode_timeout_s: 5.0,
        }
    }

    #[test]
    fn a_free_running_vehicle_reports_its_start_and_a_lockstep_one_does_not_unless_asked() {
        let cfg = |lockstep, start| {
            MavlinkConfig::from_args(&MavlinkArgs {
                mavlink_lockstep: lockstep,
                mavlink_start: start,
                ..args("udpin:0.0.0.0:1")
            })
            .unwrap()
            .unwrap()
            .reports_start()
        };
        assert!(cfg(false, None));
        assert!(!cfg(true, None));
        assert!(cfg(true, Some(StartFrom::Fix)));
        assert!(!cfg(false, Some(StartFrom::Scenario)));
    }

    #[test]
    fn the_address_forms_of_the_issue_are_accepted_and_others_named() {
        for ok in [
            "udpin:0.0.0.0:14550",
            "udpout:127.0.0.1:14551",
            "tcpout:localhost:5760",
            "serial:/dev/ttyUSB0:57600",
        ] {
            assert!(MavlinkConfig::from_args(&args(ok)).unwrap().is_some(), "{ok}");
        }
        for (bad, why) in [
            ("udp:1.2.3.4:5", "unknown kind"),
            ("udpin:1.2.3.4", "no `:PORT` or `:BAUD`"),
            ("udpin::5", "no host or port name"),
            ("udpin:1.2.3.4:99999", "the port"),
            ("serial:/dev/ttyS0:fast", "baud"),
            ("14550", "no `KIND:`"),
        ] {
            let e = MavlinkConfig::from_args(&args(bad)).unwrap_err().0;
            assert!(
                e.contains(why) && e.contains("`--mavlink` must be") && e.contains(bad),
                "{bad}: {e}"
            );
        }
        assert!(
            MavlinkConfig::from_args(&MavlinkArgs {
                mavlink: None,
                ..args("x")
            })
            .unwrap()
            .is_none()
        );
    }

    #[test]
    fn the_autopilot_is_auto_by_default_and_a_mask_is_arduplanes_alone() {
        let cfg = MavlinkConfig::from_args(&args("udpin:0.0.0.0:1"))
            .unwrap()
            .unwrap();
        assert_eq!((cfg.autopilot(), cfg.mask_given()), (None, false));
        assert_eq!(cfg.mask_reading(), MaskReading::Arduplane);
        let px4 = MavlinkArgs {
            mavlink_autopilot: AutopilotChoice::Px4,
            ..args("udpin:0.0.0.0:1")
        };
        let cfg = MavlinkConfig::from_args(&px4).unwrap().unwrap();
        assert_eq!(cfg.autopilot(), Some(Autopilot::Px4));
        let e = MavlinkConfig::from_args(&MavlinkArgs {
            mavlink_type_mask: Some(MaskReading::Definition),
            ..px4
        })
        .unwrap_err()
        .0;
        assert!(e.contains("PX4 reads the MAVLink definition"), "{e}");
        let e = MavlinkConfig::from_args(&MavlinkArgs {
            mavlink_mode_timeout_s: 0.0,
            ..args("udpin:0.0.0.0:1")
        })
        .unwrap_err()
        .0;
        assert_eq!(e, "`--mavlink-mode-timeout-s` must be a finite number > 0, got 0");
    }

    #[test]
    fn the_snr_name_and_the_timeout_are_checked() {
        let long = MavlinkArgs {
            mavlink_snr_name: "ELEVENCHARS".into(),
            ..args("udpin:0.0.0.0:1")
        };
        assert!(
            MavlinkConfig::from_args(&long)
                .unwrap_err()
                .0
                .contains("1 to 10 ASCII")
        );
        let never = MavlinkArgs {
            mavlink_timeout_s: f64::INFINITY,
            ..args("udpin:0.0.0.0:1")
        };
        assert!(
            MavlinkConfig::from_args(&never)
                .unwrap_err()
                .0
                .contains("--mavlink-timeout-s")
        );
    }
}
