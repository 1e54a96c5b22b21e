//! The fixed-wing motion model f [eq:motion] and the SNR sensor model h
//! [eq:sensor_model], each with its analytic Jacobian with respect to the agent state.
//!
//! Agent state x = (x, y, ψ) in metres and radians. The heading is not wrapped in the
//! state (it grows with every turn); the bearing φ used by h is wrapped to [−π, π).

use nalgebra::{Matrix3, RowVector3, Vector2, Vector3};
use std::f64::consts::PI;

/// Agent pose (x_m, y_m, psi_rad).
pub type Pose = Vector3<f64>;

/// Wraps an angle to [−π, π). An angle already in range is returned unchanged; one
/// within a turn of the range takes one addition (the planner's hot loop lives there).
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    const TAU: f64 = 2.0 * PI;
    if (-PI..PI).contains(&a) {
        return a;
    }
    let w = if (PI..3.0 * PI).contains(&a) {
        a - TAU
    } else if (-3.0 * PI..-PI).contains(&a) {
        a + TAU
    } else {
        (a + PI).rem_euclid(TAU) - PI
    };
    // Rounding can land exactly on π (or just below −π).
    if w >= PI {
        w - TAU
    } else if w < -PI {
        w + TAU
    } else {
        w
    }
}

/// The fixed-wing kinematic model at constant speed and altitude [eq:motion].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionModel {
    /// Airspeed V.
    pub speed_mps: f64,
    /// Gravity g.
    pub gravity_mps2: f64,
    /// Tick length.
    pub dt_s: f64,
}

impl MotionModel {
    /// f(x, u) = x + (V cos ψ, V sin ψ, (g/V) tan u)·dt.
    #[inline]
    pub fn f(&self, x: &Pose, bank_rad: f64) -> Pose {
        self.f_and_jacobian(x, self.turn_rad(bank_rad)).0
    }

    /// The heading change of one tick at bank angle u: (g/V) tan u · dt.
    #[inline]
    pub fn turn_rad(&self, bank_rad: f64) -> f64 {
        self.heading_rate(bank_rad) * self.dt_s
    }

    /// f and F = ∇ₓ f for a heading change `turn_rad` (from [`Self::turn_rad`]),
    /// sharing one sin/cos; what the filter's hot loop calls.
    #[inline]
    pub fn f_and_jacobian(&self, x: &Pose, turn_rad: f64) -> (Pose, Matrix3<f64>) {
        self.f_and_jacobian_from(x, turn_rad, self.step(x.z))
    }

    /// One tick's displacement at heading ψ: (V cos ψ dt, V sin ψ dt), the one `sin_cos`
    /// of [`Self::f_and_jacobian`].
    #[inline]
    pub fn step(&self, heading_rad: f64) -> [f64; 2] {
        let (s, c) = heading_rad.sin_cos();
        [self.speed_mps * c * self.dt_s, self.speed_mps * s * self.dt_s]
    }

    /// [`Self::f_and_jacobian`] from the displacement [`Self::step`] of `x`'s heading.
    #[inline]
    pub fn f_and_jacobian_from(&self, x: &Pose, turn_rad: f64, step: [f64; 2]) -> (Pose, Matrix3<f64>) {
        let [vc, vs] = step;
        let f = Pose::new(x.x + vc, x.y + vs, x.z + turn_rad);
        (f, Matrix3::new(1.0, 0.0, -vs, 0.0, 1.0, vc, 0.0, 0.0, 1.0))
    }

    /// (g/V) tan u: the coordinated-turn heading rate for bank angle u.
    #[inline]
    pub fn heading_rate(&self, bank_rad: f64) -> f64 {
        self.gravity_mps2 / self.speed_mps * bank_rad.tan()
    }

    /// F = ∇ₓ f(x, u). It does not depend on u.
    #[inline]
    pub fn jacobian(&self, x: &Pose) -> Matrix3<f64> {
        self.f_and_jacobian(x, 0.0).1
    }

    /// Σ̄ = F Σ Fᵀ + P [eq:EKFprior] for the F of pose `x`, using F's sparsity
    /// (F = I except F₀₂ = −V sin ψ dt, F₁₂ = V cos ψ dt); equals the dense product up
    /// to rounding and is what the filter's hot loop calls.
    #[inline]
    pub fn predict_cov(&self, f_x: &Matrix3<f64>, sigma: &Matrix3<f64>, p: &Matrix3<f64>) -> Matrix3<f64> {
        let (a, b) = (f_x[(0, 2)], f_x[(1, 2)]);
        let (s00, s01, s02, s11, s12, s22) = (
            sigma[(0, 0)],
            sigma[(0, 1)],
            sigma[(0, 2)],
            sigma[(1, 1)],
            sigma[(1, 2)],
            sigma[(2, 2)],
        );
        let r02 = s02 + a * s22;
        let r12 = s12 + b * s22;
        let q00 = s00 + a * s02 + a * r02;
        let q01 = s01 + a * s12 + b * r02;
        let q11 = s11 + b * s12 + b * r12;
        Matrix3::new(q00, q01, r02, q01, q11, r12, r02, r12, s22) + p
    }

    /// u_max = atan(V² / (g r_min)): the bank angle of the tightest allowed turn.
    pub fn max_bank_rad(&self, r_min_m: f64) -> f64 {
        (self.speed_mps * self.speed_mps / (self.gravity_mps2 * r_min_m)).atan()
    }
}

/// Below this squared range (m²) the bearing to the target is undefined: h uses
/// atan2(0, 0) = 0 and the bearing terms of its Jacobian are set to zero.
pub const MIN_RANGE_SQ_M2: f64 = 1e-12;

/// The SNR sensor with a boresight along the heading [eq:sensor_model].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    alpha: f64,
    beta: f64,
    gamma: f64,
    noise_var: f64,
    /// ln γ, cached: h and H use it for every particle.
    ln_gamma: f64,
}

/// The action-independent geometry between one agent position and one target: what
/// h and its Jacobian share across headings.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    /// atan2(θy − y, θx − x).
    pub bearing_rad: f64,
    /// ‖θ − Lx‖² + β.
    pub range_sq_beta: f64,
    /// ∂bearing/∂(x, y): (dy/d², −dx/d²); zero below [`MIN_RANGE_SQ_M2`].
    pub dbearing_dxy: Vector2<f64>,
    /// −∂ln(d² + β)/∂(x, y) = (2dx, 2dy)/(d² + β).
    pub dlnrange_dxy: Vector2<f64>,
}

/// The action-independent part of one agent's EKF prediction under one particle, made
/// from belief t − 1: μ̄'s position, Σ̄ = F Σ Fᵀ + P and the geometry from μ̄ to θ.
/// The planner computes it for its objective and the filter's next update needs the
/// same values bit for bit (the bank angle changes only μ̄'s heading), so the planner
/// hands them on ([`Predictions`]) and the filter skips that part (`sin_cos`, `atan2`).
#[derive(Debug, Clone, Copy)]
pub struct Predicted {
    /// The particle it was made for, and what it was made from: θx, θy, μ, Σ's upper
    /// triangle (the filter uses it only where its own inputs are these).
    pub k: usize,
    pub input: [f64; 11],
    /// μ̄'s position.
    pub mu_bar_xy: [f64; 2],
    pub sigma_bar: Matrix3<f64>,
    pub geometry: Geometry,
}

/// Per agent, [`Predicted`] values in ascending particle order, and the models they
/// were made with (the filter checks they are its own).
#[derive(Debug, Clone, Default)]
pub struct Predictions {
    pub models: Option<(MotionModel, SensorModel, Matrix3<f64>)>,
    pub per_agent: Vec<Vec<Predicted>>,
}

/// The two transcendental parts of one agent's next EKF prediction under one particle,
/// made ahead from belief t − 1 by the estimator while the planner plans on it (the
/// bank angle changes neither): the displacement [`MotionModel::step`] (its `sin_cos`)
/// and the bearing atan2 from μ̄'s position to θ. The update computes the rest, the
/// same arithmetic as without them ([`MotionModel::f_and_jacobian_from`],
/// [`SensorModel::geometry_with`]), so the same bits.
#[derive(Debug, Clone, Copy, Default)]
pub struct Ahead {
    pub step: [f64; 2],
    pub bearing_rad: f64,
}

impl Ahead {
    /// For pose `mu` under target `theta`.
    #[inline]
    pub fn make(motion: &MotionModel, mu: &Pose, theta: &Vector2<f64>) -> Self {
        let step = motion.step(mu.z);
        // μ̄'s position as `f_and_jacobian_from` makes it, and dx, dy as `geometry_with`.
        let (x, y) = (mu.x + step[0], mu.y + step[1]);
        let (dx, dy) = (theta.x - x, theta.y - y);
        Self {
            step,
            bearing_rad: dy.atan2(dx),
        }
    }
}

impl SensorModel {
    /// h = α γ^(−φ²) / (d² + β) with measurement noise variance R = `noise_var`.
    pub fn new(alpha: f64, beta: f64, gamma: f64, noise_var: f64) -> Self {
        Self {
            alpha,
            beta,
            gamma,
            noise_var,
            ln_gamma: gamma.ln(),
        }
    }

    pub fn alpha(&self) -> f64 {
        self.alpha
    }
    pub fn beta(&self) -> f64 {
        self.beta
    }
    pub fn gamma(&self) -> f64 {
        self.gamma
    }
    pub fn ln_gamma(&self) -> f64 {
        self.ln_gamma
    }
    /// The measurement noise variance R.
    pub fn noise_var(&self) -> f64 {
        self.noise_var
    }

    /// The geometry of agent position (x, y) relative to target θ.
    #[inline]
    pub fn geometry(&self, x_m: f64, y_m: f64, theta: &Vector2<f64>) -> Geometry {
        self.geometry_with(x_m, y_m, theta, |dy, dx| dy.atan2(dx))
    }

    /// [`Self::geometry`] with its bearing atan2(dy, dx) from `bearing`: given the
    /// bearing computed before ([`Ahead`]), the rest without the `atan2`.
    #[inline]
    pub fn geometry_with(
        &self,
        x_m: f64,
        y_m: f64,
        theta: &Vector2<f64>,
        bearing: impl FnOnce(f64, f64) -> f64,
    ) -> Geometry {
        let dx = theta.x - x_m;
        let dy = theta.y - y_m;
        let d2 = dx * dx + dy * dy;
        let range_sq_beta = d2 + self.beta;
        let dbearing_dxy = if d2 < MIN_RANGE_SQ_M2 {
            Vector2::zeros()
        } else {
            let inv_d2 = 1.0 / d2;
            Vector2::new(dy * inv_d2, -dx * inv_d2)
        };
        let two_inv = 2.0 / range_sq_beta;
        Geometry {
            bearing_rad: bearing(dy, dx),
            range_sq_beta,
            dbearing_dxy,
            dlnrange_dxy: Vector2::new(dx * two_inv, dy * two_inv),
        }
    }

    /// φ = wrap(bearing − ψ): the target's angle off the boresight.
    #[inline]
    pub fn off_boresight(&self, g: &Geometry, psi_rad: f64) -> f64 {
        wrap_angle(g.bearing_rad - psi_rad)
    }

    /// h from a precomputed geometry and the off-boresight angle φ.
    #[inline]
    pub fn h_from(&self, g: &Geometry, phi: f64) -> f64 {
        self.alpha * (-(phi * phi) * self.ln_gamma).exp() / g.range_sq_beta
    }

    /// H = ∇ₓ h from a precomputed geometry, φ and h:
    /// H = h · (−2φ ln γ · ∇φ − ∇ ln(d² + β)), with ∇φ = (∂bearing/∂x, ∂bearing/∂y, −1).
    #[inline]
    pub fn jacobian_from(&self, g: &Geometry, phi: f64, h: f64) -> RowVector3<f64> {
        let c = -2.0 * phi * self.ln_gamma;
        RowVector3::new(
            h * (c * g.dbearing_dxy.x + g.dlnrange_dxy.x),
            h * (c * g.dbearing_dxy.y + g.dlnrange_dxy.y),
            h * (-c),
        )
    }

    /// h(x, θ) = α γ^(−φ²) / (‖θ − Lx‖² + β).
    #[inline]
    pub fn h(&self, x: &Pose, theta: &Vector2<f64>) -> f64 {
        let g = self.geometry(x.x, x.y, theta);
        self.h_from(&g, self.off_boresight(&g, x.z))
    }

    /// h(x, θ) and H = ∇ₓ h(x, θ).
    #[inline]
    pub fn h_and_jacobian(&self, x: &Pose, theta: &Vector2<f64>) -> (f64, RowVector3<f64>) {
        let g = self.geometry(x.x, x.y, theta);
        let phi = self.off_boresight(&g, x.z);
        let h = self.h_from(&g, phi);
        (h, self.jacobian_from(&g, phi, h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn paper_motion() -> MotionModel {
        MotionModel {
            speed_mps: 1.0,
            gravity_mps2: 9.81,
            dt_s: 1.0,
        }
    }
    fn paper_sensor() -> SensorModel {
        SensorModel::new(1000.0, 100.0, 3.375, 2.0)
    }

    #[test]
    fn wrap_angle_lands_in_half_open_interval() {
        for a in [-10.0, -PI, -1.0, 0.0, 1.0, PI, 7.0, 100.0] {
            let w = wrap_angle(a);
            assert!((-PI..PI).contains(&w), "{a} -> {w}");
            assert_relative_eq!(
                (a - w)
                    .rem_euclid(2.0 * PI)
                    .min(2.0 * PI - (a - w).rem_euclid(2.0 * PI)),
                0.0,
                epsilon = 1e-9
            );
        }
    }

    #[test]
    fn max_bank_gives_the_minimum_turn_radius() {
        let m = paper_motion();
        let u_max = m.max_bank_rad(3.0);
        // One tick at u_max turns by V/r_min radians.
        assert_relative_eq!(m.heading_rate(u_max) * m.dt_s, 1.0 / 3.0, epsilon = 1e-12);
    }

    #[test]
    fn h_is_finite_when_the_agent_is_over_the_target() {
        let s = paper_sensor();
        let x = Pose::new(3.0, -2.0, 0.7);
        let (h, jac) = s.h_and_jacobian(&x, &Vector2::new(3.0, -2.0));
        assert!(h.is_finite() && jac.iter().all(|v| v.is_finite()));
        assert!(h > 0.0);
    }

    #[test]
    fn h_peaks_on_boresight_at_alpha_over_beta() {
        let s = paper_sensor();
        // Target straight ahead along the heading, at range 0+: h → α/β.
        let x = Pose::new(0.0, 0.0, 0.0);
        assert_relative_eq!(s.h(&x, &Vector2::new(1e-9, 0.0)), 10.0, epsilon = 1e-9);
    }

    fn central_difference<F: Fn(&Pose) -> Vector3<f64>>(f: F, x: &Pose, eps: f64) -> Matrix3<f64> {
        let mut j = Matrix3::zeros();
        for c in 0..3 {
            let mut xp = *x;
            let mut xm = *x;
            xp[c] += eps;
            xm[c] -= eps;
            j.set_column(c, &((f(&xp) - f(&xm)) / (2.0 * eps)));
        }
        j
    }

    proptest! {
        #[test]
        fn sparse_covariance_prediction_equals_the_dense_product(
            psi in -20.0..20.0f64, v in prop::collection::vec(-1.0..1.0f64, 9),
        ) {
            let m = paper_motion();
            let l = Matrix3::from_row_slice(&v);
            let sigma = l * l.transpose();
            let p = Matrix3::from_diagonal(&Vector3::new(0.01, 0.02, 0.003));
            let f_x = m.jacobian(&Pose::new(1.0, 2.0, psi));
            let dense = f_x * sigma * f_x.transpose() + p;
            let sparse = m.predict_cov(&f_x, &sigma, &p);
            prop_assert!((dense - sparse).abs().max() <= 1e-14 * (1.0 + dense.abs().max()));
            prop_assert_eq!(sparse, sparse.transpose());
        }

        #[test]
        fn motion_jacobian_matches_central_differences(
            x in -30.0..30.0f64, y in -30.0..30.0f64, psi in -20.0..20.0f64, u in -0.05..0.05f64,
        ) {
            let m = paper_motion();
            let p = Pose::new(x, y, psi);
            let fd = central_difference(|q| m.f(q, u), &p, 1e-6);
            let an = m.jacobian(&p);
            prop_assert!((fd - an).abs().max() < 1e-7, "fd {fd} analytic {an}");
        }

        #[test]
        fn sensor_jacobian_matches_central_differences(
            x in -25.0..25.0f64, y in -25.0..25.0f64, psi in -20.0..20.0f64,
            tx in -20.0..20.0f64, ty in -20.0..20.0f64,
        ) {
            let s = paper_sensor();
            let p = Pose::new(x, y, psi);
            let theta = Vector2::new(tx, ty);
            let g = s.geometry(x, y, &theta);
            let phi = s.off_boresight(&g, psi);
            let d2 = (tx - x).powi(2) + (ty - y).powi(2);
            // h has a kink where the target is directly behind (φ = ±π) and the
            // bearing is undefined over the target: finite differences need room.
            prop_assume!(PI - phi.abs() > 1e-3 && d2 > 1e-2);
            let eps = 1e-6;
            let (_, an) = s.h_and_jacobian(&p, &theta);
            for c in 0..3 {
                let mut xp = p;
                let mut xm = p;
                xp[c] += eps;
                xm[c] -= eps;
                let fd = (s.h(&xp, &theta) - s.h(&xm, &theta)) / (2.0 * eps);
                prop_assert!((fd - an[c]).abs() <= 1e-6 * (1.0 + an[c].abs()),
                    "component {c}: fd {fd} analytic {}", an[c]);
            }
        }

        #[test]
        fn h_depends_on_heading_only_modulo_two_pi(
            x in -25.0..25.0f64, y in -25.0..25.0f64, psi in -4.0..4.0f64, k in -3i32..3,
        ) {
            let s = paper_sensor();
            let theta = Vector2::new(1.0, 2.0);
            let a = s.h(&Pose::new(x, y, psi), &theta);
            let b = s.h(&Pose::new(x, y, psi + f64::from(k) * 2.0 * PI), &theta);
            prop_assert!((a - b).abs() <= 1e-9 * a.abs());
        }
    }
}
