//! The height and speed a PX4 fixed wing holds while the swarm banks it. In offboard
//! attitude control PX4 runs no TECS: `getVehicleControlMode` gives OFFBOARD with an
//! attitude setpoint the attitude and rate loops alone (no altitude, no climb rate;
//! src/modules/commander/ModeUtil/control_mode.cpp), and the fixed-wing attitude
//! controller flies the setpoint's roll and pitch and passes its `thrust_body[0]` to
//! the throttle (src/modules/fw_att_control/FixedwingAttitudeControl.cpp). So the
//! shim sends the pitch and the thrust, from this loop: the pitch from the height
//! error and the climb rate (plus what a bank costs in lift), the thrust from the
//! speed error, each with a slow integral, starting from the vehicle's trims (PX4's
//! `FW_PSP_OFF` and `FW_THR_TRIM`). ArduPlane holds both itself (TECS in GUIDED).
//! Pure: the shim feeds it the vehicle's reports and their `time_boot_ms`, so under
//! lockstep the same reports give the same setpoints.

/// What the loop needs of one report: the vehicle's time, its height above the
/// local origin, its climb rate and its speed over the ground (the scenario's motion
/// model is over the ground).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub time_ms: u32,
    pub height_m: f64,
    pub climb_mps: f64,
    pub speed_mps: f64,
}

/// The loop's gains and limits (the shim's defaults suit a light aircraft at
/// 30–60 m/s; `Hold::new` takes them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Pitch per metre of height error (rad/m) and per m/s of climb (rad·s/m).
    pub pitch_per_m: f64,
    pub pitch_per_mps: f64,
    /// The integral of the height error (rad per m·s), and its bound (rad).
    pub pitch_i_per_m_s: f64,
    pub pitch_i_max: f64,
    /// The pitch added in a bank φ: this times (1/cos φ − 1) (rad).
    pub pitch_per_load: f64,
    /// Throttle per m/s of speed error, the integral's gain (per m) and bound.
    pub thrust_per_mps: f64,
    pub thrust_i_per_m: f64,
    pub thrust_i_max: f64,
    /// The pitch limits (rad).
    pub pitch_min: f64,
    pub pitch_max: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            pitch_per_m: 0.01,
            pitch_per_mps: 0.02,
            pitch_i_per_m_s: 0.000_5,
            pitch_i_max: 0.1,
            pitch_per_load: 0.5,
            thrust_per_mps: 0.08,
            thrust_i_per_m: 0.02,
            thrust_i_max: 0.5,
            pitch_min: -0.26,
            pitch_max: 0.26,
        }
    }
}

/// The loop's state: its references, trims and integrals.
#[derive(Debug, Clone, PartialEq)]
pub struct Hold {
    gains: Gains,
    pitch_trim: f64,
    thrust_trim: f64,
    speed_ref: f64,
    /// The height held: the first report's.
    height_ref: Option<f64>,
    pitch_i: f64,
    thrust_i: f64,
    last_ms: Option<u32>,
}

/// One setpoint's pitch (rad, nose up) and thrust (0..1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PitchThrust {
    pub pitch_rad: f64,
    pub thrust: f64,
}

/// The longest step the integrals take at once (s): a report after a gap (a lost
/// link) must not wind them up.
const MAX_STEP_S: f64 = 1.0;

impl Hold {
    /// A loop holding `speed_mps` and the height of the first report, from the trims.
    pub fn new(gains: Gains, speed_mps: f64, pitch_trim: f64, thrust_trim: f64) -> Self {
        Self {
            gains,
            pitch_trim,
            thrust_trim: thrust_trim.clamp(0.0, 1.0),
            speed_ref: speed_mps,
            height_ref: None,
            pitch_i: 0.0,
            thrust_i: 0.0,
            last_ms: None,
        }
    }

    /// The trims alone (no report yet).
    pub fn trim(&self) -> PitchThrust {
        PitchThrust {
            pitch_rad: self.pitch_trim,
            thrust: self.thrust_trim,
        }
    }

    /// The height held, once the first report set it.
    pub fn height_ref(&self) -> Option<f64> {
        self.height_ref
    }

    /// The setpoint for a report `k` and the roll the aircraft flies (rad). The
    /// integrals advance by the time since the last report (none for a report of the
    /// same or an older time, so a report given twice gives the same setpoint).
    pub fn update(&mut self, k: Kinematics, roll_rad: f64) -> PitchThrust {
        let g = self.gains;
        if !(k.height_m.is_finite() && k.climb_mps.is_finite() && k.speed_mps.is_finite()) {
            return self.trim();
        }
        let h_ref = *self.height_ref.get_or_insert(k.height_m);
        let dt = match self.last_ms {
            Some(last) if k.time_ms > last => (f64::from(k.time_ms - last) / 1000.0).min(MAX_STEP_S),
            Some(_) => 0.0,
            None => 0.0,
        };
        if self.last_ms.is_none_or(|last| k.time_ms > last) {
            self.last_ms = Some(k.time_ms);
        }
        let h_err = h_ref - k.height_m;
        let v_err = self.speed_ref - k.speed_mps;
        self.pitch_i = (self.pitch_i + g.pitch_i_per_m_s * h_err * dt).clamp(-g.pitch_i_max, g.pitch_i_max);
        self.thrust_i =
            (self.thrust_i + g.thrust_i_per_m * v_err * dt).clamp(-g.thrust_i_max, g.thrust_i_max);
        let load = 1.0 / roll_rad.cos().max(0.5) - 1.0;
        let pitch = self.pitch_trim + g.pitch_per_m * h_err - g.pitch_per_mps * k.climb_mps
            + self.pitch_i
            + g.pitch_per_load * load;
        let thrust = self.thrust_trim + g.thrust_per_mps * v_err + self.thrust_i;
        PitchThrust {
            pitch_rad: pitch.clamp(g.pitch_min, g.pitch_max),
            thrust: thrust.clamp(0.0, 1.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(time_ms: u32, height_m: f64, climb_mps: f64, speed_mps: f64) -> Kinematics {
        Kinematics {
            time_ms,
            height_m,
            climb_mps,
            speed_mps,
        }
    }

    #[test]
    fn on_height_and_speed_it_flies_the_trims_and_corrects_each_error_the_right_way() {
        let mut h = Hold::new(Gains::default(), 45.0, 0.03, 0.6);
        let first = h.update(at(0, 450.0, 0.0, 45.0), 0.0);
        assert_eq!(first, h.trim());
        assert_eq!(h.height_ref(), Some(450.0));
        // Below the height: nose up; slow: more throttle.
        let mut h2 = h.clone();
        let s = h2.update(at(100, 440.0, 0.0, 40.0), 0.0);
        assert!(s.pitch_rad > first.pitch_rad && s.thrust > first.thrust, "{s:?}");
        // Above and fast: nose down, less throttle.
        let mut h3 = h.clone();
        let s = h3.update(at(100, 460.0, 0.0, 50.0), 0.0);
        assert!(s.pitch_rad < first.pitch_rad && s.thrust < first.thrust, "{s:?}");
        // Sinking: nose up. Banked: nose up (a bank costs lift).
        let mut h4 = h.clone();
        assert!(h4.update(at(100, 450.0, -2.0, 45.0), 0.0).pitch_rad > first.pitch_rad);
        let mut h5 = h.clone();
        assert!(h5.update(at(100, 450.0, 0.0, 45.0), 0.43).pitch_rad > first.pitch_rad);
    }

    #[test]
    fn the_same_report_twice_gives_the_same_setpoint_and_the_limits_hold() {
        let mut h = Hold::new(Gains::default(), 45.0, 0.0, 0.6);
        h.update(at(0, 450.0, 0.0, 45.0), 0.0);
        let a = h.update(at(1000, 430.0, -1.0, 42.0), 0.2);
        let b = h.update(at(1000, 430.0, -1.0, 42.0), 0.2);
        assert_eq!(a, b);
        // Far off: clamped.
        let s = h.update(at(2000, 0.0, -30.0, 0.0), 0.0);
        assert_eq!((s.pitch_rad, s.thrust), (Gains::default().pitch_max, 1.0));
        // A report that is not a number: the trims.
        assert_eq!(h.update(at(3000, f64::NAN, 0.0, 45.0), 0.0), h.trim());
    }

    #[test]
    fn a_point_mass_at_the_wrong_speed_and_height_is_brought_to_both() {
        // dh/dt = V sin(θ − θ_trim), dV/dt = 2 (thrust − trim) − g sin(θ − θ_trim): the
        // loop at 10 Hz takes it from 20 m low and 5 m/s slow to within 1 m and 0.5 m/s.
        let mut hold = Hold::new(Gains::default(), 45.0, 0.05, 0.6);
        hold.update(at(0, 450.0, 0.0, 45.0), 0.0);
        let (mut h, mut v, mut climb) = (430.0, 40.0, 0.0);
        for k in 1..=1200u32 {
            let s = hold.update(at(k * 100, h, climb, v), 0.0);
            let gamma = s.pitch_rad - 0.05;
            climb = v * gamma.sin();
            v += 0.1 * (2.0 * (s.thrust - 0.6) * 10.0 - 9.81 * gamma.sin());
            h += 0.1 * climb;
        }
        assert!((h - 450.0).abs() < 1.0 && (v - 45.0).abs() < 0.5, "h {h}, v {v}");
    }
}
