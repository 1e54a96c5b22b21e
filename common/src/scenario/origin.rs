//! `[origin]`: where the scenario's (0, 0) is on the Earth, for a vehicle that reports
//! GPS fixes (`GLOBAL_POSITION_INT`): the MAVLink shim puts each fix on the local
//! tangent plane at this point (x east, y north; docs/mavlink.md, "Frames").
//! Optional; a scenario without it has no place on the Earth, and its agents report
//! local positions only.

use super::ScenarioError;
use serde::{Deserialize, Serialize};

/// `[origin]`: a WGS-84 latitude and longitude, in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoOrigin {
    /// North positive, strictly between the poles (east is undefined at a pole).
    pub lat_deg: f64,
    /// East positive, in [−180, 180].
    pub lon_deg: f64,
}

impl GeoOrigin {
    /// Checks both fields' domains; the error names the bad one.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if !(self.lat_deg.is_finite() && self.lat_deg.abs() < 90.0) {
            return Err(ScenarioError::Invalid {
                field: "origin.lat_deg",
                requirement: "must be a latitude strictly between -90 and 90 (degrees)",
                got: self.lat_deg.to_string(),
            });
        }
        if !(self.lon_deg.is_finite() && self.lon_deg.abs() <= 180.0) {
            return Err(ScenarioError::Invalid {
                field: "origin.lon_deg",
                requirement: "must be a longitude in [-180, 180] (degrees)",
                got: self.lon_deg.to_string(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::Scenario;

    const WITH: &str = "[origin]\nlat_deg = 47.397742\nlon_deg = 8.545594\n";

    #[test]
    fn an_origin_is_read_written_and_absent_by_default() {
        let base = crate::scenario::DEFAULT_SCENARIO_TOML;
        let plain = Scenario::from_toml(base, "t").unwrap();
        assert_eq!(plain.origin(), None);
        assert!(!plain.to_toml().contains("[origin]"));
        let s = Scenario::from_toml(&format!("{base}\n{WITH}"), "t").unwrap();
        let o = s.origin().unwrap();
        assert_eq!((o.lat_deg, o.lon_deg), (47.397742, 8.545594));
        assert_eq!(Scenario::from_toml(&s.to_toml(), "t").unwrap(), s);
    }

    #[test]
    fn an_origin_out_of_its_domain_or_with_another_key_is_named() {
        let base = crate::scenario::DEFAULT_SCENARIO_TOML;
        for (table, want) in [
            (
                "[origin]\nlat_deg = 90.0\nlon_deg = 0.0\n",
                "`origin.lat_deg` must be a latitude strictly between -90 and 90 (degrees), got 90",
            ),
            (
                "[origin]\nlat_deg = 10.0\nlon_deg = 200.0\n",
                "`origin.lon_deg` must be a longitude in [-180, 180] (degrees), got 200",
            ),
            ("[origin]\nlat_deg = nan\nlon_deg = 0.0\n", "`origin.lat_deg`"),
        ] {
            let e = Scenario::from_toml(&format!("{base}\n{table}"), "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{e}");
        }
        let e = Scenario::from_toml(
            &format!("{base}\n[origin]\nlat_deg = 1.0\nlon_deg = 2.0\nalt_m = 3.0\n"),
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("alt_m"), "{e}");
        let e = Scenario::from_toml(&format!("{base}\n[origin]\nlat_deg = 1.0\n"), "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("lon_deg"), "{e}");
    }
}
