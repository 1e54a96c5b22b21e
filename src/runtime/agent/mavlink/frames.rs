//! The one place where the scenario's frame meets MAVLink's (docs/mavlink.md,
//! "Frames"). Pure functions, no I/O.
//!
//! - The scenario: x east, y north (m); heading ψ counter-clockwise from east (rad); a
//!   positive bank angle u turns left (ψ grows: ψ̇ = (g/V) tan u).
//! - MAVLink (`LOCAL_POSITION_NED`, `ATTITUDE`): x north, y east, z down (m); yaw
//!   clockwise from north (rad); a positive roll banks the right wing down, so the
//!   aircraft turns right (yaw grows).
//!
//! So x_scenario = y_ned, y_scenario = x_ned, ψ = π/2 − yaw, and u = −roll.

use swarmloc_common::models::wrap_angle;

/// The scenario's (x, y) of a `LOCAL_POSITION_NED` (north, east).
pub fn scenario_xy_from_ned(north_m: f64, east_m: f64) -> (f64, f64) {
    (east_m, north_m)
}

/// `LOCAL_POSITION_NED`'s (north, east) of the scenario's (x, y).
pub fn ned_from_scenario_xy(x_m: f64, y_m: f64) -> (f64, f64) {
    (y_m, x_m)
}

/// The scenario's heading ψ (counter-clockwise from east, in [−π, π)) of a MAVLink
/// yaw (clockwise from north).
pub fn heading_from_yaw(yaw_rad: f64) -> f64 {
    wrap_angle(std::f64::consts::FRAC_PI_2 - yaw_rad)
}

/// The MAVLink yaw (clockwise from north, in [−π, π)) of a scenario heading ψ.
pub fn yaw_from_heading(psi_rad: f64) -> f64 {
    wrap_angle(std::f64::consts::FRAC_PI_2 - psi_rad)
}

/// The scenario's bank angle u of a MAVLink roll: positive roll (right wing down)
/// turns right, which is a negative u.
pub fn bank_from_roll(roll_rad: f64) -> f64 {
    -roll_rad
}

/// The MAVLink roll that flies the scenario's bank angle u.
pub fn roll_from_bank(bank_rad: f64) -> f64 {
    -bank_rad
}

/// The attitude quaternion (w, x, y, z) of `SET_ATTITUDE_TARGET` for a roll, wings
/// otherwise level: pitch 0, yaw 0 (a fixed wing's autopilot ignores the yaw).
pub fn quaternion_from_roll(roll_rad: f64) -> [f64; 4] {
    let (s, c) = (0.5 * roll_rad).sin_cos();
    [c, s, 0.0, 0.0]
}

/// The roll of an attitude quaternion (w, x, y, z), ZYX Euler angles as MAVLink
/// defines them: atan2(2(wx + yz), 1 − 2(x² + y²)).
pub fn roll_from_quaternion(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y))
}

/// The one bank angle that turns the aircraft as much in a tick as the rolls it
/// reported during the tick did: in a coordinated turn the heading rate is
/// (g/V) tan φ, so the tick's heading change is (g/V)·dt times the mean of tan φ,
/// and the constant bank of the paper's motion model that gives it is
/// atan(mean tan φ). `None` without a roll.
pub fn equivalent_bank(banks_rad: &[f64]) -> Option<f64> {
    if banks_rad.is_empty() {
        return None;
    }
    let mean = banks_rad.iter().map(|u| u.tan()).sum::<f64>() / banks_rad.len() as f64;
    Some(mean.atan())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn positions_swap_axes_both_ways() {
        // 100 m north, 30 m east of the origin: x = 30 (east), y = 100 (north).
        assert_eq!(scenario_xy_from_ned(100.0, 30.0), (30.0, 100.0));
        assert_eq!(ned_from_scenario_xy(30.0, 100.0), (100.0, 30.0));
    }

    #[test]
    fn headings_map_the_compass_onto_the_scenario() {
        // (yaw clockwise from north, ψ counter-clockwise from east)
        for (yaw, psi) in [
            (0.0, FRAC_PI_2),              // north
            (FRAC_PI_2, 0.0),              // east
            (PI, -FRAC_PI_2),              // south
            (-FRAC_PI_2, -PI),             // west (ψ wraps to −π)
            (FRAC_PI_4, FRAC_PI_4),        // north-east
            (-FRAC_PI_4, 3.0 * FRAC_PI_4), // north-west
        ] {
            assert!(
                close(heading_from_yaw(yaw), psi),
                "yaw {yaw}: {}",
                heading_from_yaw(yaw)
            );
            assert!(close(wrap_angle(yaw_from_heading(psi) - yaw), 0.0), "psi {psi}");
        }
    }

    #[test]
    fn a_right_wing_down_roll_is_a_right_turn_which_is_a_negative_bank() {
        // Flying east (ψ = 0, yaw = π/2), a right turn heads south: yaw grows, ψ falls.
        let roll = 0.3;
        let u = bank_from_roll(roll);
        assert!(u < 0.0);
        let (g, v, dt) = (9.81, 45.0, 1.0);
        let psi_next = 0.0 + g / v * u.tan() * dt;
        let yaw_next = FRAC_PI_2 + g / v * roll.tan() * dt;
        assert!(close(heading_from_yaw(yaw_next), psi_next));
        assert_eq!(roll_from_bank(u), roll);
    }

    #[test]
    fn the_setpoint_quaternion_carries_the_roll_and_nothing_else() {
        for roll in [-0.6, -0.1, 0.0, 0.25, 0.5] {
            let q = quaternion_from_roll(roll);
            let norm: f64 = q.iter().map(|c| c * c).sum();
            assert!(close(norm, 1.0));
            assert!(close(roll_from_quaternion(q), roll));
            // Pitch and yaw zero: no y or z component.
            assert_eq!((q[2], q[3]), (0.0, 0.0));
        }
    }

    #[test]
    fn the_equivalent_bank_matches_the_heading_change() {
        assert_eq!(equivalent_bank(&[]), None);
        assert!(close(equivalent_bank(&[0.2, 0.2, 0.2]).unwrap(), 0.2));
        // A roll-in from 0 to 0.4: the heading change is that of a bank between
        // the mean roll (tan is convex there) and the final roll.
        let rolls: Vec<f64> = (1..=10).map(|k| 0.04 * f64::from(k)).collect();
        let u = equivalent_bank(&rolls).unwrap();
        let turn: f64 = rolls.iter().map(|r| r.tan()).sum::<f64>() / 10.0;
        assert!(close(u.tan(), turn));
        let mean = rolls.iter().sum::<f64>() / 10.0;
        assert!(u > mean && u < 0.4, "{u}");
    }
}
