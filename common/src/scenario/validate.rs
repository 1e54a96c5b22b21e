//! Every field's domain: [`Scenario::validate`], the one check a scenario passes.

use super::*;

fn invalid(field: &'static str, requirement: &'static str, got: impl ToString) -> ScenarioError {
    ScenarioError::Invalid {
        field,
        requirement,
        got: got.to_string(),
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, "must be finite and > 0", v))
    }
}

/// `v` is finite and ≥ 0.
fn non_negative(field: &'static str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, "must be finite and >= 0", v))
    }
}

/// `v` is finite and in [0, 1].
fn fraction(field: &'static str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(invalid(field, "must be in [0, 1]", v))
    }
}

/// A count in 1..=`max`.
fn count(field: &'static str, got: usize, max: usize) -> Result<(), ScenarioError> {
    if (1..=max).contains(&got) {
        Ok(())
    } else {
        Err(ScenarioError::Count { field, max, got })
    }
}

impl ScenarioFields {
    /// Checks every field's domain; the error names the first bad field.
    pub(super) fn validate(&self) -> Result<(), ScenarioError> {
        if self.ticks == 0 {
            return Err(invalid("ticks", "must be > 0", self.ticks));
        }
        self.validate_region()?;
        count("agents.count", self.agents.count, MAX_AGENTS)?;
        self.validate_field_options()?;
        if let Some(o) = &self.origin {
            o.validate()?;
        }
        if let Some(l) = &self.lookahead {
            l.validate()?;
        }
        self.validate_models()?;
        self.validate_filter_and_planner()
    }

    /// The region: finite bounds, a finite and positive width and height.
    fn validate_region(&self) -> Result<(), ScenarioError> {
        let r = &self.region;
        for (f, v) in [
            ("region.x_min_m", r.x_min_m),
            ("region.x_max_m", r.x_max_m),
            ("region.y_min_m", r.y_min_m),
            ("region.y_max_m", r.y_max_m),
        ] {
            if !v.is_finite() {
                return Err(invalid(f, "must be finite", v));
            }
        }
        if !((r.x_max_m - r.x_min_m).is_finite() && (r.y_max_m - r.y_min_m).is_finite()) {
            return Err(invalid(
                "region",
                "must have a finite width and height",
                "an overflowing span",
            ));
        }
        if r.x_max_m <= r.x_min_m {
            return Err(invalid("region.x_max_m", "must be > region.x_min_m", r.x_max_m));
        }
        if r.y_max_m <= r.y_min_m {
            return Err(invalid("region.y_max_m", "must be > region.y_min_m", r.y_max_m));
        }
        Ok(())
    }

    /// The motion and sensor models and the motion noise.
    fn validate_models(&self) -> Result<(), ScenarioError> {
        positive("motion.speed_mps", self.motion.speed_mps)?;
        positive("motion.gravity_mps2", self.motion.gravity_mps2)?;
        positive("motion.dt_s", self.motion.dt_s)?;
        positive("motion.r_min_m", self.motion.r_min_m)?;
        positive("sensor.alpha", self.sensor.alpha)?;
        positive("sensor.beta", self.sensor.beta)?;
        positive("sensor.noise_var", self.sensor.noise_var)?;
        if !(self.sensor.gamma.is_finite() && self.sensor.gamma >= 1.0) {
            return Err(invalid(
                "sensor.gamma",
                "must be finite and >= 1",
                self.sensor.gamma,
            ));
        }
        for (f, v) in ["noise.p0_sigma[0]", "noise.p0_sigma[1]", "noise.p0_sigma[2]"]
            .into_iter()
            .zip(self.noise.p0_sigma)
        {
            non_negative(f, v)?;
        }
        non_negative("noise.level", self.noise.level)
    }

    /// The filter's particles and resampling, the planner's actions and search.
    fn validate_filter_and_planner(&self) -> Result<(), ScenarioError> {
        count("filter.particles", self.filter.particles, MAX_PARTICLES)?;
        fraction("filter.resample_ratio", self.filter.resample_ratio)?;
        count("planner.actions", self.planner.actions, MAX_ACTIONS)?;
        if self.planner.max_joint_actions == 0 {
            return Err(invalid(
                "planner.max_joint_actions",
                "must be > 0",
                self.planner.max_joint_actions,
            ));
        }
        let fits = (self.planner.actions as u64)
            .checked_pow(self.agents.count as u32)
            .is_some_and(|n| n <= self.planner.max_joint_actions);
        if self.planner.search == PlannerSearch::Exhaustive && !fits {
            return Err(invalid(
                "planner.search",
                "can be \"exhaustive\" only while actions^agents.count <= planner.max_joint_actions",
                format!(
                    "\"exhaustive\" with {}^{} joint actions",
                    self.planner.actions, self.agents.count
                ),
            ));
        }
        Ok(())
    }

    /// The optional field-test settings: starts, start covariance, fixed target.
    fn validate_field_options(&self) -> Result<(), ScenarioError> {
        let r = &self.region;
        let inside =
            |x: f64, y: f64| (r.x_min_m..=r.x_max_m).contains(&x) && (r.y_min_m..=r.y_max_m).contains(&y);
        let starts = &self.agents.start;
        if !starts.is_empty() && starts.len() != self.agents.count {
            return Err(invalid(
                "agents.start",
                "must list one start per agent (agents.count)",
                format!("{} starts for {} agents", starts.len(), self.agents.count),
            ));
        }
        for (i, st) in starts.iter().enumerate() {
            if !(st.x_m.is_finite() && st.y_m.is_finite() && inside(st.x_m, st.y_m)) {
                return Err(invalid(
                    "agents.start",
                    "must lie inside the region",
                    format!("({}, {}) for agent {i}", st.x_m, st.y_m),
                ));
            }
            if !st.heading_rad.is_finite() {
                return Err(invalid(
                    "agents.start.heading_rad",
                    "must be finite",
                    format!("{} for agent {i}", st.heading_rad),
                ));
            }
        }
        if let Some(c) = &self.agents.start_cov {
            let m = Matrix3::from_fn(|i, j| c[i][j]);
            let symmetric = (0..3).all(|i| (0..3).all(|j| m[(i, j)] == m[(j, i)]));
            if !(m.iter().all(|v| v.is_finite()) && symmetric && m.cholesky().is_some()) {
                return Err(invalid(
                    "agents.start_cov",
                    "must be a finite, symmetric, positive-definite 3x3 matrix",
                    format!("{c:?}"),
                ));
            }
        }
        if let Some(t) = &self.target
            && !(t.x_m.is_finite() && t.y_m.is_finite() && inside(t.x_m, t.y_m))
        {
            return Err(invalid(
                "target",
                "must lie inside the region",
                format!("({}, {})", t.x_m, t.y_m),
            ));
        }
        Ok(())
    }
}

impl Lookahead {
    /// The `[lookahead]` table's fields.
    fn validate(&self) -> Result<(), ScenarioError> {
        fraction("lookahead.move_below", self.move_below)?;
        let c = self.unscented_spread;
        if !(c == 0.0 || (c.is_finite() && c >= 1.0)) {
            return Err(invalid(
                "lookahead.unscented_spread",
                "must be 0 (off) or finite and ≥ 1",
                c,
            ));
        }
        if !(self.unscented_above_deg.is_finite() && self.unscented_above_deg >= 0.0) {
            return Err(invalid(
                "lookahead.unscented_above_deg",
                "must be finite and ≥ 0",
                self.unscented_above_deg,
            ));
        }
        fraction("lookahead.split_keep", self.split_keep)
    }
}
