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

/// The attitude quaternion (w, x, y, z) of ZYX Euler angles (roll, pitch, yaw), as
/// MAVLink (and PX4's `matrix::Quatf(Eulerf)`) composes them: q = q_z(yaw) q_y(pitch)
/// q_x(roll). With pitch and yaw 0 it is [`quaternion_from_roll`].
pub fn quaternion_from_euler(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll_rad).sin_cos();
    let (sp, cp) = (0.5 * pitch_rad).sin_cos();
    let (sy, cy) = (0.5 * yaw_rad).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// The pitch of an attitude quaternion (w, x, y, z): asin(2(wy − xz)).
pub fn pitch_from_quaternion(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * y - x * z)).clamp(-1.0, 1.0).asin()
}

/// The roll of an attitude quaternion (w, x, y, z), ZYX Euler angles as MAVLink
/// defines them: atan2(2(wx + yz), 1 − 2(x² + y²)).
pub fn roll_from_quaternion(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y))
}

/// WGS-84: the semi-major axis (m) and the flattening.
pub const WGS84_A_M: f64 = 6_378_137.0;
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// Earth-centred, Earth-fixed (x, y, z) in m of a WGS-84 latitude, longitude (rad)
/// and height above the ellipsoid (m).
fn ecef(lat_rad: f64, lon_rad: f64, height_m: f64) -> [f64; 3] {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let (sl, cl) = lat_rad.sin_cos();
    let n = WGS84_A_M / (1.0 - e2 * sl * sl).sqrt();
    let (so, co) = lon_rad.sin_cos();
    [
        (n + height_m) * cl * co,
        (n + height_m) * cl * so,
        (n * (1.0 - e2) + height_m) * sl,
    ]
}

/// The scenario's (x east, y north) in m of a GPS fix (`GLOBAL_POSITION_INT`'s
/// latitude and longitude, in degrees) on the local tangent plane at the scenario's
/// `[origin]`: the east and north components, in the origin's east-north-up frame, of
/// the offset from the origin to the point of the WGS-84 ellipsoid below the fix (its
/// ground position, as the scenario's flat plane means positions: the sensor model's
/// range is horizontal). The fix's height is left out on purpose: 450 m up, 3 km from
/// the origin, the aircraft itself is 0.2 m off its ground point in that frame, since
/// its vertical is not the origin's.
pub fn scenario_xy_from_geodetic(
    origin_lat_deg: f64,
    origin_lon_deg: f64,
    lat_deg: f64,
    lon_deg: f64,
) -> (f64, f64) {
    let (lat0, lon0) = (origin_lat_deg.to_radians(), origin_lon_deg.to_radians());
    let p0 = ecef(lat0, lon0, 0.0);
    let p = ecef(lat_deg.to_radians(), lon_deg.to_radians(), 0.0);
    let d = [p[0] - p0[0], p[1] - p0[1], p[2] - p0[2]];
    let (sl, cl) = lat0.sin_cos();
    let (so, co) = lon0.sin_cos();
    let east = -so * d[0] + co * d[1];
    let north = -sl * co * d[0] - sl * so * d[1] + cl * d[2];
    (east, north)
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
    fn the_euler_quaternion_carries_roll_pitch_and_yaw_and_is_the_roll_ones_without_them() {
        for (r, p, y) in [(0.3, 0.05, 1.2), (-0.4, -0.1, -2.5), (0.0, 0.2, 0.0)] {
            let q = quaternion_from_euler(r, p, y);
            let norm: f64 = q.iter().map(|c| c * c).sum();
            assert!(close(norm, 1.0));
            assert!(close(roll_from_quaternion(q), r), "{q:?}");
            assert!(close(pitch_from_quaternion(q), p), "{q:?}");
        }
        for roll in [-0.6, 0.0, 0.25] {
            assert_eq!(quaternion_from_euler(roll, 0.0, 0.0), quaternion_from_roll(roll));
        }
    }

    #[test]
    fn gps_fixes_land_on_the_tangent_plane_where_the_geodesy_tables_put_them() {
        let mm = |a: f64, b: f64| (a - b).abs() < 1e-3;
        // The origin is (0, 0).
        let (x, y) = scenario_xy_from_geodetic(47.4, 8.5, 47.4, 8.5);
        assert!(x.abs() < 1e-9 && y.abs() < 1e-9);
        // On the equator a longitude λ east of the origin is a·sin λ east, 0 north (the
        // point's offset lies in the equatorial plane): 0.001° is 111.3195 m, a
        // thousandth of the 111.319 km of a degree of longitude at the equator.
        let (x, y) = scenario_xy_from_geodetic(0.0, 0.0, 0.0, 0.001);
        assert!(mm(x, WGS84_A_M * 0.001f64.to_radians().sin()) && y.abs() < 1e-9);
        assert!((x - 111.3195).abs() < 1e-4, "{x}");
        // At 45°, the tables' degree of latitude is 111.132 km and of longitude
        // 78.847 km: a thousandth of a degree north and east.
        let (x, y) = scenario_xy_from_geodetic(45.0, 10.0, 45.001, 10.0);
        assert!(x.abs() < 1e-6 && (y - 111.132).abs() < 2e-3, "({x}, {y})");
        let (x, y) = scenario_xy_from_geodetic(45.0, 10.0, 45.0, 10.001);
        assert!((x - 78.847).abs() < 2e-3 && y.abs() < 1e-3, "({x}, {y})");
        // South and west are negative (pymap3d: -78.845 m, -111.132 m).
        let (x, y) = scenario_xy_from_geodetic(-45.0, -70.0, -45.001, -70.001);
        assert!(
            (x + 78.8455).abs() < 1e-3 && (y + 111.1323).abs() < 1e-3,
            "({x}, {y})"
        );
        // Across the field (3 km), the plane is not a grid of degrees: a degree of
        // longitude shrinks with the latitude and the meridians converge. A point
        // 0.027° north and 0.038° east of (45°, 10°) is 1.4 m west of what the
        // origin's scale (38 × 78.847 m) gives; an independent evaluation (pymap3d's
        // geodetic2enu, the same WGS-84 point at height 0) gives 2994.772 m, 3001.267 m.
        let (x, y) = scenario_xy_from_geodetic(45.0, 10.0, 45.027, 10.038);
        assert!(
            (x - 2994.772).abs() < 2e-3 && (y - 3001.267).abs() < 2e-3,
            "({x}, {y})"
        );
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
