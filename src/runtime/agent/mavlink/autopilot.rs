//! The two autopilots the shim speaks to, and what differs between them: how each is
//! recognised (`HEARTBEAT.autopilot`), its mode numbers and how a mode is asked for
//! (`MAV_CMD_DO_SET_MODE`), how it reads `SET_ATTITUDE_TARGET.type_mask`, and the
//! parameters the shim reads from it. Pure (plain numbers, no link): built and tested
//! without the `mavlink` feature. docs/mavlink.md, "What each autopilot reads", has
//! the table and the source file each row comes from.

/// `MAV_AUTOPILOT_ARDUPILOTMEGA`.
pub const MAV_AUTOPILOT_ARDUPILOTMEGA: u8 = 3;
/// `MAV_AUTOPILOT_PX4`.
pub const MAV_AUTOPILOT_PX4: u8 = 12;

/// ArduPlane's GUIDED (`ArduPlane/mode.h`, `Mode::Number::GUIDED`).
pub const ARDUPLANE_GUIDED: u32 = 15;
/// PX4's OFFBOARD main mode (`src/modules/commander/px4_custom_mode.h`,
/// `PX4_CUSTOM_MAIN_MODE_OFFBOARD`).
pub const PX4_MAIN_OFFBOARD: u8 = 6;
/// PX4's AUTO main mode and its LOITER sub-mode (Hold), where an offboard-loss
/// failsafe of a fixed wing without RC ends.
pub const PX4_MAIN_AUTO: u8 = 4;
pub const PX4_SUB_AUTO_LOITER: u8 = 3;

/// `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`: `DO_SET_MODE`'s param1 for both autopilots.
pub const CUSTOM_MODE_ENABLED: f32 = 1.0;
/// `MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET` in `AUTOPILOT_VERSION.capabilities`.
pub const CAPABILITY_SET_ATTITUDE_TARGET: u64 = 64;

/// Whose reading of `type_mask` the setpoints are written for (`--mavlink-type-mask`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MaskReading {
    /// ArduPlane's `GCS_MAVLINK_Plane::handle_set_attitude_target`.
    Arduplane,
    /// The letter of the MAVLink definition (ATTITUDE_TARGET_TYPEMASK).
    Definition,
}

/// Which autopilot flies the vehicle (`--mavlink-autopilot`, or its HEARTBEAT).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autopilot {
    /// ArduPilot's ArduPlane: GUIDED, its own reading of `type_mask`.
    ArduPlane,
    /// PX4 (fixed wing): OFFBOARD, the definition's reading of `type_mask`.
    Px4,
}

/// The `MAV_TYPE`s a fixed-wing ArduPlane reports: a plane and ArduPlane's
/// QuadPlanes (VTOL types 19 to 22 and 24 to 25).
fn is_plane_type(mavtype: u8) -> bool {
    matches!(mavtype, 1 | 19..=22 | 24 | 25)
}

/// The `MAV_AUTOPILOT` name of `id` (for the messages).
pub fn autopilot_name(id: u8) -> String {
    match id {
        0 => "MAV_AUTOPILOT_GENERIC".into(),
        MAV_AUTOPILOT_ARDUPILOTMEGA => "MAV_AUTOPILOT_ARDUPILOTMEGA".into(),
        8 => "MAV_AUTOPILOT_INVALID".into(),
        MAV_AUTOPILOT_PX4 => "MAV_AUTOPILOT_PX4".into(),
        other => format!("MAV_AUTOPILOT {other}"),
    }
}

impl Autopilot {
    /// The autopilot a HEARTBEAT names (`autopilot`, and `mavtype` for ArduPilot,
    /// whose vehicles share one autopilot id), or why the shim does not know it.
    pub fn from_heartbeat(autopilot: u8, mavtype: u8) -> Result<Self, String> {
        match autopilot {
            MAV_AUTOPILOT_PX4 => Ok(Self::Px4),
            MAV_AUTOPILOT_ARDUPILOTMEGA if is_plane_type(mavtype) => Ok(Self::ArduPlane),
            MAV_AUTOPILOT_ARDUPILOTMEGA => Err(format!(
                "an ArduPilot vehicle of MAV_TYPE {mavtype}, not ArduPlane (its custom modes are another \
                 vehicle's: ArduPlane's GUIDED 15 is ArduCopter's AUTOTUNE)"
            )),
            other => Err(format!(
                "autopilot {} ({other}), neither ArduPilot ({MAV_AUTOPILOT_ARDUPILOTMEGA}) nor PX4 \
                 ({MAV_AUTOPILOT_PX4})",
                autopilot_name(other)
            )),
        }
    }

    /// Its name in messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::ArduPlane => "ArduPlane",
            Self::Px4 => "PX4",
        }
    }

    /// The mode the swarm flies it in.
    pub fn mode_name(self) -> &'static str {
        match self {
            Self::ArduPlane => "GUIDED",
            Self::Px4 => "OFFBOARD",
        }
    }

    /// `MAV_CMD_DO_SET_MODE`'s (param1, param2, param3) for that mode. ArduPlane takes
    /// the mode number in param2 (`GCS_MAVLINK::handle_command_do_set_mode`); PX4 the
    /// main mode in param2 and the sub-mode in param3 (`Commander::handle_command`,
    /// `VEHICLE_CMD_DO_SET_MODE`), not the packed `custom_mode` of its HEARTBEAT.
    pub fn set_mode_params(self) -> (f32, f32, f32) {
        match self {
            Self::ArduPlane => (CUSTOM_MODE_ENABLED, ARDUPLANE_GUIDED as f32, 0.0),
            Self::Px4 => (CUSTOM_MODE_ENABLED, f32::from(PX4_MAIN_OFFBOARD), 0.0),
        }
    }

    /// Whether a HEARTBEAT's `custom_mode` is the swarm's mode.
    pub fn in_mode(self, custom_mode: u32) -> bool {
        match self {
            Self::ArduPlane => custom_mode == ARDUPLANE_GUIDED,
            Self::Px4 => px4_main_mode(custom_mode) == PX4_MAIN_OFFBOARD,
        }
    }

    /// A HEARTBEAT's `custom_mode` as this autopilot names it, with the number.
    pub fn describe_mode(self, custom_mode: u32) -> String {
        match self {
            Self::ArduPlane => {
                let name = arduplane_mode_name(custom_mode).unwrap_or("an unknown mode");
                format!("{name} (custom mode {custom_mode})")
            }
            Self::Px4 => {
                let (main, sub) = (px4_main_mode(custom_mode), px4_sub_mode(custom_mode));
                format!(
                    "{} (custom mode {custom_mode:#010x}: main mode {main}, sub-mode {sub})",
                    px4_mode_name(main, sub)
                )
            }
        }
    }

    /// What a vehicle that leaves the swarm's mode becomes: ArduPlane is asked back
    /// into GUIDED (a restarted vehicle boots into its initial mode); PX4 is not,
    /// since leaving OFFBOARD is a failsafe or a pilot taking over, which a companion
    /// must not fight (the offboard-loss failsafe also changes PX4's intended mode,
    /// so OFFBOARD does not come back by itself): the agent is lost.
    pub fn asked_back(self) -> bool {
        self == Self::ArduPlane
    }

    /// The `type_mask` of the shim's setpoints: for ArduPlane whose reading `reading`
    /// says ([`ARDUPLANE_ROLL_ONLY`] or [`DEFINITION_ATTITUDE_ONLY`]); for PX4 always
    /// [`PX4_ATTITUDE_AND_THRUST`] (PX4 reads the definition, and a fixed wing in
    /// offboard attitude control takes its throttle from `thrust`).
    pub fn type_mask(self, reading: MaskReading) -> u8 {
        match (self, reading) {
            (Self::Px4, _) => PX4_ATTITUDE_AND_THRUST,
            (Self::ArduPlane, MaskReading::Arduplane) => ARDUPLANE_ROLL_ONLY,
            (Self::ArduPlane, MaskReading::Definition) => DEFINITION_ATTITUDE_ONLY,
        }
    }

    /// The parameters the shim reads from the vehicle (`PARAM_REQUEST_READ`), by name:
    /// its roll limit and, for PX4, the offboard-loss timeout and the trims its
    /// setpoints start from. ArduPlane 4.5 renamed its roll limit: both names are
    /// asked for and the one that answers is used (`version` may say which).
    pub fn parameters(self, version: Option<Version>) -> Vec<Param> {
        match self {
            Self::ArduPlane => match version {
                Some(v) if (v.major, v.minor) >= (4, 5) => vec![Param::ROLL_LIMIT_DEG],
                Some(_) => vec![Param::LIM_ROLL_CD],
                None => vec![Param::ROLL_LIMIT_DEG, Param::LIM_ROLL_CD],
            },
            Self::Px4 => vec![
                Param::FW_R_LIM,
                Param::COM_OF_LOSS_T,
                Param::FW_THR_TRIM,
                Param::FW_PSP_OFF,
            ],
        }
    }
}

/// One parameter the shim reads, and how its value becomes what the shim uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Param {
    pub name: &'static str,
    pub what: ParamUse,
    /// Its value in the unit the shim uses, per unit of the parameter.
    pub scale: f64,
}

/// What the shim does with a parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamUse {
    /// The largest bank the autopilot flies (rad): compared with the scenario's u_max.
    RollLimit,
    /// PX4's offboard-loss timeout (s): the setpoint stream must be well inside it.
    OffboardLoss,
    /// PX4's trim throttle (0..1): the thrust the setpoints start from.
    ThrottleTrim,
    /// PX4's pitch setpoint offset (rad): the level-flight pitch the setpoints start from.
    PitchTrim,
}

impl Param {
    /// ArduPlane 4.5+ (degrees).
    pub const ROLL_LIMIT_DEG: Param = Param::new("ROLL_LIMIT_DEG", ParamUse::RollLimit, DEG);
    /// ArduPlane before 4.5 (centidegrees).
    pub const LIM_ROLL_CD: Param = Param::new("LIM_ROLL_CD", ParamUse::RollLimit, DEG / 100.0);
    /// PX4 (degrees), `src/modules/fw_pos_control` parameters.
    pub const FW_R_LIM: Param = Param::new("FW_R_LIM", ParamUse::RollLimit, DEG);
    /// PX4 (s), `src/modules/commander/commander_params.c`.
    pub const COM_OF_LOSS_T: Param = Param::new("COM_OF_LOSS_T", ParamUse::OffboardLoss, 1.0);
    /// PX4 (normalized), default 0.6.
    pub const FW_THR_TRIM: Param = Param::new("FW_THR_TRIM", ParamUse::ThrottleTrim, 1.0);
    /// PX4 (degrees), `src/modules/fw_att_control` parameters, default 0.
    pub const FW_PSP_OFF: Param = Param::new("FW_PSP_OFF", ParamUse::PitchTrim, DEG);

    const fn new(name: &'static str, what: ParamUse, scale: f64) -> Self {
        Self { name, what, scale }
    }
}

const DEG: f64 = std::f64::consts::PI / 180.0;

/// The `flight_sw_version` of `AUTOPILOT_VERSION`: major, minor, patch in its three
/// high bytes (both autopilots), the release type in the low one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Version {
    pub major: u8,
    pub minor: u8,
    pub patch: u8,
    pub kind: u8,
}

impl Version {
    pub fn from_flight_sw(v: u32) -> Option<Self> {
        let [major, minor, patch, kind] = v.to_be_bytes();
        (v != 0).then_some(Self {
            major,
            minor,
            patch,
            kind,
        })
    }
}

impl std::fmt::Display for Version {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // FIRMWARE_VERSION_TYPE: 0 dev, 64 alpha, 128 beta, 192 rc, 255 official.
        let kind = match self.kind {
            0 => "-dev",
            64 => "-alpha",
            128 => "-beta",
            192 => "-rc",
            _ => "",
        };
        write!(f, "{}.{}.{}{kind}", self.major, self.minor, self.patch)
    }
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
/// (the height loop) and throttle (the speed loop) to TECS. [`arduplane_forces`]
/// transcribes that reading, and its test pins this value.
pub const ARDUPLANE_ROLL_ONLY: u8 = 2 | 4 | 64 | 128;

/// 71 = 1 + 2 + 4 + 64: by the MAVLink definition, the attitude in `q` with the body
/// rates and the thrust ignored. ArduPlane reads it as "roll, pitch and yaw from `q`":
/// pitch 0. PX4 reads it as the attitude with the thrust left at 0 (below).
pub const DEFINITION_ATTITUDE_ONLY: u8 = 1 | 2 | 4 | 64;

/// 7 = 1 + 2 + 4: by the MAVLink definition (PX4's reading), the attitude in `q` and
/// the throttle from `thrust`, the body rates ignored. PX4's handler
/// (`MavlinkReceiver::handle_message_set_attitude_target`,
/// src/modules/mavlink/mavlink_receiver.cpp) takes the attitude unless bit 7
/// (ATTITUDE_IGNORE) is set, and fills `thrust_body[0]` from `thrust` for a fixed wing
/// unless bit 6 (THROTTLE_IGNORE) is set: with bit 6 set the setpoint's thrust stays
/// 0, and a fixed wing in offboard attitude control (no TECS runs there) would glide.
/// [`px4_reads`] transcribes it.
pub const PX4_ATTITUDE_AND_THRUST: u8 = 1 | 2 | 4;

/// What ArduPlane forces from a `SET_ATTITUDE_TARGET` with this `type_mask`: (roll,
/// pitch, yaw, throttle), as its handler's bit tests read it ([`ARDUPLANE_ROLL_ONLY`]).
pub fn arduplane_forces(type_mask: u8) -> (bool, bool, bool, bool) {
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

/// What PX4 takes from a `SET_ATTITUDE_TARGET` with this `type_mask`, as its
/// handler's tests read it ([`PX4_ATTITUDE_AND_THRUST`]): (the attitude from `q`, the
/// body rates instead, the thrust from `thrust`). The attitude wins when both are
/// set (its branch comes first); `thrust_body` (bit 5) is not used by the shim.
pub fn px4_reads(type_mask: u8) -> (bool, bool, bool) {
    let attitude = type_mask & 128 == 0;
    let rates = type_mask & 1 == 0 && type_mask & 2 == 0;
    let thrust = type_mask & 64 == 0 && type_mask & 32 == 0;
    (attitude, !attitude && rates, thrust)
}

/// PX4's main mode in a HEARTBEAT's `custom_mode`: the union `px4_custom_mode`
/// (`px4_custom_mode.h`) puts a 16-bit reserved field, then `main_mode`, then
/// `sub_mode`, little-endian: bits 16–23.
pub fn px4_main_mode(custom_mode: u32) -> u8 {
    (custom_mode >> 16) as u8
}

/// PX4's sub-mode: bits 24–31.
pub fn px4_sub_mode(custom_mode: u32) -> u8 {
    (custom_mode >> 24) as u8
}

/// The `custom_mode` PX4's HEARTBEAT reports for a main mode and sub-mode.
pub fn px4_custom_mode(main: u8, sub: u8) -> u32 {
    (u32::from(sub) << 24) | (u32::from(main) << 16)
}

/// PX4's names (`px4_custom_mode.h`, `PX4_CUSTOM_MAIN_MODE_*` and `PX4_CUSTOM_SUB_MODE_AUTO_*`).
fn px4_mode_name(main: u8, sub: u8) -> String {
    let main_name = match main {
        1 => "MANUAL",
        2 => "ALTCTL",
        3 => "POSCTL",
        4 => "AUTO",
        5 => "ACRO",
        6 => "OFFBOARD",
        7 => "STABILIZED",
        8 => "RATTITUDE",
        _ => return "an unknown mode".into(),
    };
    if main != PX4_MAIN_AUTO {
        return main_name.into();
    }
    let sub_name = match sub {
        1 => "READY",
        2 => "TAKEOFF",
        3 => "LOITER",
        4 => "MISSION",
        5 => "RTL",
        6 => "LAND",
        8 => "FOLLOW_TARGET",
        9 => "PRECLAND",
        _ => return format!("AUTO (sub-mode {sub})"),
    };
    format!("AUTO.{sub_name}")
}

/// ArduPlane's names (`ArduPlane/mode.h`, `Mode::Number`).
fn arduplane_mode_name(mode: u32) -> Option<&'static str> {
    Some(match mode {
        0 => "MANUAL",
        1 => "CIRCLE",
        2 => "STABILIZE",
        3 => "TRAINING",
        4 => "ACRO",
        5 => "FBWA",
        6 => "FBWB",
        7 => "CRUISE",
        8 => "AUTOTUNE",
        10 => "AUTO",
        11 => "RTL",
        12 => "LOITER",
        13 => "TAKEOFF",
        14 => "AVOID_ADSB",
        15 => "GUIDED",
        16 => "INITIALISING",
        17 => "QSTABILIZE",
        18 => "QHOVER",
        19 => "QLOITER",
        20 => "QLAND",
        21 => "QRTL",
        22 => "QAUTOTUNE",
        23 => "QACRO",
        24 => "THERMAL",
        25 => "LOITER_ALT_QLAND",
        26 => "AUTOLAND",
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heartbeat_names_the_autopilot_and_an_unknown_one_is_named_back() {
        assert_eq!(Autopilot::from_heartbeat(3, 1), Ok(Autopilot::ArduPlane));
        // An ArduPlane QuadPlane (MAV_TYPE_VTOL_TILTROTOR).
        assert_eq!(Autopilot::from_heartbeat(3, 21), Ok(Autopilot::ArduPlane));
        assert_eq!(Autopilot::from_heartbeat(12, 1), Ok(Autopilot::Px4));
        let e = Autopilot::from_heartbeat(0, 1).unwrap_err();
        assert!(e.starts_with("autopilot MAV_AUTOPILOT_GENERIC (0)"), "{e}");
        let e = Autopilot::from_heartbeat(3, 2).unwrap_err();
        assert!(e.contains("MAV_TYPE 2, not ArduPlane"), "{e}");
    }

    #[test]
    fn px4_packs_its_main_mode_in_the_third_byte_of_custom_mode() {
        // OFFBOARD as PX4's HEARTBEAT reports it: 6 << 16 = 393216 (what MAVROS and
        // MAVSDK compare against).
        assert_eq!(px4_custom_mode(PX4_MAIN_OFFBOARD, 0), 393_216);
        assert!(Autopilot::Px4.in_mode(393_216));
        // Hold (AUTO.LOITER): main 4, sub 3.
        let hold = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER);
        assert_eq!(hold, 0x0304_0000);
        assert!(!Autopilot::Px4.in_mode(hold));
        assert_eq!(
            Autopilot::Px4.describe_mode(hold),
            "AUTO.LOITER (custom mode 0x03040000: main mode 4, sub-mode 3)"
        );
        // ArduPlane's 15 is not OFFBOARD, nor is PX4's OFFBOARD ArduPlane's GUIDED.
        assert!(!Autopilot::Px4.in_mode(15));
        assert!(!Autopilot::ArduPlane.in_mode(393_216));
        assert_eq!(Autopilot::ArduPlane.describe_mode(5), "FBWA (custom mode 5)");
        // DO_SET_MODE takes the main mode itself, not the packed word.
        assert_eq!(Autopilot::Px4.set_mode_params(), (1.0, 6.0, 0.0));
        assert_eq!(Autopilot::ArduPlane.set_mode_params(), (1.0, 15.0, 0.0));
    }

    #[test]
    fn arduplane_reads_the_shims_mask_as_roll_alone_and_the_definitions_as_every_angle() {
        assert_eq!(ARDUPLANE_ROLL_ONLY, 198);
        assert_eq!(arduplane_forces(ARDUPLANE_ROLL_ONLY), (true, false, false, false));
        assert_eq!(DEFINITION_ATTITUDE_ONLY, 71);
        assert_eq!(
            arduplane_forces(DEFINITION_ATTITUDE_ONLY),
            (true, true, true, false)
        );
        // Bit 0 alone (the shim's mask for a few hours of 2026-12-18): every angle, and
        // the throttle forced to the message's thrust, 0.
        assert_eq!(arduplane_forces(1), (true, true, true, true));
    }

    #[test]
    fn px4_reads_its_mask_as_attitude_and_thrust_and_198_as_nothing_it_flies() {
        assert_eq!(PX4_ATTITUDE_AND_THRUST, 7);
        assert_eq!(px4_reads(PX4_ATTITUDE_AND_THRUST), (true, false, true));
        // The definition's 71: the attitude with the thrust left at 0.
        assert_eq!(px4_reads(DEFINITION_ATTITUDE_ONLY), (true, false, false));
        // ArduPlane's 198 sets ATTITUDE_IGNORE and both rates' bits but the roll
        // rate's: no attitude, and the rates branch needs roll and pitch rates, so
        // PX4 takes nothing from it.
        assert_eq!(px4_reads(ARDUPLANE_ROLL_ONLY), (false, false, false));
        for reading in [MaskReading::Arduplane, MaskReading::Definition] {
            assert_eq!(Autopilot::Px4.type_mask(reading), 7);
        }
        assert_eq!(Autopilot::ArduPlane.type_mask(MaskReading::Arduplane), 198);
        assert_eq!(Autopilot::ArduPlane.type_mask(MaskReading::Definition), 71);
    }

    #[test]
    fn versions_decode_and_choose_arduplanes_roll_limit_name() {
        let v = Version::from_flight_sw(0x0405_03FF).unwrap();
        assert_eq!(v.to_string(), "4.5.3");
        assert_eq!(
            Version::from_flight_sw(0x010E_0040).unwrap().to_string(),
            "1.14.0-alpha"
        );
        assert_eq!(Version::from_flight_sw(0), None);
        let names = |v| {
            Autopilot::ArduPlane
                .parameters(v)
                .iter()
                .map(|p| p.name)
                .collect::<Vec<_>>()
        };
        assert_eq!(names(Some(v)), ["ROLL_LIMIT_DEG"]);
        assert_eq!(names(Version::from_flight_sw(0x0404_0000)), ["LIM_ROLL_CD"]);
        assert_eq!(names(None), ["ROLL_LIMIT_DEG", "LIM_ROLL_CD"]);
        // Centidegrees and degrees give the same radians.
        assert!((4500.0 * Param::LIM_ROLL_CD.scale - 45.0 * Param::ROLL_LIMIT_DEG.scale).abs() < 1e-12);
    }
}
