use super::*;
use nalgebra::{Matrix3, RowVector3};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use swarmloc_common::Scenario;
use swarmloc_common::belief::unpack_agent;

fn rng(seed: u64) -> ChaCha20Rng {
    ChaCha20Rng::seed_from_u64(seed)
}

fn small_scenario(particles: usize) -> Scenario {
    Scenario::default_paper()
        .modified(|f| f.filter.particles = particles)
        .unwrap()
}

/// [`small_scenario`] with `lookahead`'s move step after every resampling.
fn moving_scenario(particles: usize) -> Scenario {
    let s = small_scenario(particles);
    s.modified(|f| {
        f.lookahead = Some(swarmloc_common::scenario::Lookahead {
            move_step: true,
            move_below: 0.0,
            ..Default::default()
        })
    })
    .unwrap()
}

fn filter(s: &Scenario, method: Method, seed: u64) -> Filter {
    Filter::new(
        FilterConfig::new(s, method),
        s.filter().particles,
        &s.initial_poses(),
        s.region(),
        &mut rng(seed),
    )
}

/// Closed-form Kalman filter in information form, independent of the EKF's
/// covariance form: Σ⁻¹ = Σ̄⁻¹ + HᵀR⁻¹H, μ = Σ(Σ̄⁻¹μ̄ + HᵀR⁻¹z).
#[test]
fn ekf_equals_the_closed_form_kalman_filter_on_a_linear_gaussian_model() {
    let a = Matrix3::new(1.0, 0.1, 0.0, 0.0, 1.0, 0.2, 0.05, 0.0, 0.9);
    let b = Vector3::new(0.3, -0.1, 0.05);
    let p = Matrix3::from_diagonal(&Vector3::new(0.01, 0.02, 0.005));
    let h = RowVector3::new(0.7, -0.4, 1.3);
    let d = 0.5;
    let r = 0.3;
    let mut mu = Vector3::new(1.0, 2.0, -1.0);
    let mut sigma = Matrix3::identity() * 0.5;
    let (mut mu_kf, mut sigma_kf) = (mu, sigma);
    for t in 0..50 {
        let z = (t as f64 * 0.37).sin() * 3.0;
        // EKF path: f(x) = A x + b, h(x) = H x + d.
        let mu_bar = a * mu + b;
        let sigma_bar = a * sigma * a.transpose() + p;
        let c = ekf_correct(&mu_bar, &sigma_bar, (h * mu_bar).x + d, &h, r, z);
        mu = c.mu;
        sigma = c.sigma;
        // Closed form.
        let mu_bar_kf = a * mu_kf + b;
        let info_bar = (a * sigma_kf * a.transpose() + p).try_inverse().unwrap();
        let info = info_bar + h.transpose() * h / r;
        sigma_kf = info.try_inverse().unwrap();
        mu_kf = sigma_kf * (info_bar * mu_bar_kf + h.transpose() * (z - d) / r);
        assert!((mu - mu_kf).abs().max() < 1e-10, "tick {t}: {mu} vs {mu_kf}");
        assert!((sigma - sigma_kf).abs().max() < 1e-10, "tick {t}");
    }
}

#[test]
fn ekf_log_likelihood_is_the_predictive_gaussian_density() {
    let sigma_bar = Matrix3::new(0.2, 0.01, 0.0, 0.01, 0.3, 0.02, 0.0, 0.02, 0.1);
    let h = RowVector3::new(0.5, 1.0, -2.0);
    let c = ekf_correct(&Pose::zeros(), &sigma_bar, 3.0, &h, 2.0, 4.0);
    let s = (h * sigma_bar * h.transpose()).x + 2.0;
    let density = (-(1.0f64).powi(2) / (2.0 * s)).exp() / (2.0 * std::f64::consts::PI * s).sqrt();
    assert!((c.loglik - density.ln()).abs() < 1e-12);
}

#[test]
fn weights_stay_finite_and_normalized_when_every_likelihood_underflows() {
    let s = small_scenario(500);
    let mut f = filter(&s, Method::Proposed, 1);
    let mut r = rng(2);
    for _ in 0..3 {
        let rep = f.update(&[0.0; 4], &[Some(1e6); 4], &mut r);
        assert!(rep.n_eff.is_finite() && rep.n_eff >= 1.0);
        let w = f.belief().weights();
        assert!(w.iter().all(|v| v.is_finite() && *v >= 0.0));
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(f.belief().data.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn resampling_keeps_particle_count_and_carries_each_particles_ekfs() {
    let s = small_scenario(200);
    let mut f = filter(&s, Method::Proposed, 3);
    // Tag each particle's agent-1 EKF with its own target hypothesis.
    let mut b = f.belief.clone();
    for k in 0..200 {
        let mu = Pose::new(b.data[k], b.data[200 + k], 0.0);
        let sig = Matrix3::identity() * b.data[k].abs();
        b.set_agent(1, k, &mu, &sig);
        b.data[400 + k] = if k % 7 == 0 { 1.0 } else { 0.0 };
    }
    let total: f64 = b.data[400..600].iter().sum();
    b.data[400..600].iter_mut().for_each(|w| *w /= total);
    f.belief = b;
    f.resample(&mut rng(4));
    let v = f.belief();
    assert_eq!(v.layout.n_particles, 200);
    assert_eq!(v.data.len(), v.layout.len());
    for k in 0..200 {
        assert_eq!(v.mu(1, k).x, v.theta_x()[k]);
        assert_eq!(v.mu(1, k).y, v.theta_y()[k]);
        assert_eq!(v.sigma(1, k)[(0, 0)], v.theta_x()[k].abs());
        assert_eq!(v.weights()[k], 1.0 / 200.0);
    }
    // Only the particles that had weight survive.
    let survivors: Vec<f64> = (0..200).filter(|k| k % 7 == 0).map(|k| f.scratch[k]).collect();
    assert!(v.theta_x().iter().all(|x| survivors.contains(x)));
}

/// Systematic resampling gives particle k between ⌊n w_k⌋ and ⌈n w_k⌉ copies, n w_k in
/// expectation. Over 4000 seeded repetitions the mean count has a standard error below
/// 0.5/√4000 ≈ 0.008; the tolerance 0.04 is five of those.
#[test]
fn resampling_is_unbiased() {
    let n = 10;
    let weights = [0.01, 0.04, 0.05, 0.1, 0.2, 0.003, 0.297, 0.15, 0.1, 0.05];
    let s = small_scenario(n);
    let mut r = rng(5);
    let mut counts = [0.0f64; 10];
    let reps = 4000;
    for _ in 0..reps {
        let mut f = filter(&s, Method::Proposed, 6);
        f.belief.data[..n]
            .iter_mut()
            .enumerate()
            .for_each(|(k, x)| *x = k as f64);
        f.belief.data[2 * n..3 * n].copy_from_slice(&weights);
        f.resample(&mut r);
        for &x in f.belief().theta_x() {
            counts[x as usize] += 1.0;
        }
    }
    for k in 0..n {
        let mean = counts[k] / reps as f64;
        let expect = n as f64 * weights[k];
        assert!(
            (mean - expect).abs() < 0.04,
            "particle {k}: mean copies {mean}, expected {expect}"
        );
        assert!(mean >= expect.floor() - 1e-12 && mean <= expect.ceil() + 1e-12);
    }
}

fn drive(f: &mut Filter, ticks: usize, seed: u64) -> Vec<UpdateReport> {
    let mut r = rng(seed);
    let mut z_rng = rng(seed + 100);
    (0..ticks)
        .map(|t| {
            let controls = [0.02, -0.03, 0.0, 0.033];
            let z: Vec<Option<f64>> = (0..4)
                .map(|i| Some(2.0 + 3.0 * z_rng.random::<f64>() + (t * i) as f64 * 0.01))
                .collect();
            f.update(&controls, &z, &mut r)
        })
        .collect()
}

#[test]
fn pf_only_is_the_proposed_filter_with_zero_process_noise() {
    let s = small_scenario(300);
    let mut pf = filter(&s, Method::PfOnly, 7);
    let mut cfg = FilterConfig::new(&s, Method::Proposed);
    cfg.process_noise = Matrix3::zeros();
    let mut prop0 = Filter::new(cfg, 300, &s.initial_poses(), s.region(), &mut rng(7));
    assert_eq!(drive(&mut pf, 40, 8), drive(&mut prop0, 40, 8));
    assert_eq!(pf.belief().data, prop0.belief().data);
}

/// PF-only trusts dead reckoning: every EKF mean is the commanded trajectory, Σ stays
/// 0, and the weights are those of a plain bootstrap filter with likelihood
/// N(z; h(x_dr, θ), R), bit for bit.
#[test]
fn pf_only_agent_beliefs_are_dead_reckoning() {
    let s = small_scenario(100)
        .modified(|f| f.filter.resample_ratio = 0.0)
        .unwrap();
    let mut pf = filter(&s, Method::PfOnly, 9);
    let mut w: Vec<f64> = pf.belief().weights().to_vec();
    let theta: Vec<Vector2<f64>> = (0..100).map(|k| pf.belief().theta(k)).collect();
    let (m, sensor) = (s.motion_model(), s.sensor_model());
    let mut dr = s.initial_poses();
    let controls = [0.02, -0.03, 0.0, 0.033];
    let mut r = rng(10);
    for t in 0..5 {
        let z = [5.0, 4.0 + t as f64, 3.0, 6.0];
        let rep = pf.update(&controls, &z.map(Some), &mut r);
        assert!(!rep.resampled, "keep the comparison free of resampling");
        for i in 0..4 {
            dr[i] = m.f(&dr[i], controls[i]);
        }
        let lw: Vec<f64> = (0..100)
            .map(|k| {
                let ll: f64 = (0..4)
                    .map(|i| {
                        let innov = z[i] - sensor.h(&dr[i], &theta[k]);
                        -0.5 * (LN_2PI + sensor.noise_var().ln() + innov * innov / sensor.noise_var())
                    })
                    .fold(0.0, |a, b| a + b);
                ll + w[k].ln()
            })
            .collect();
        let max = lw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = lw.iter().map(|v| (v - max).exp()).collect();
        let sum: f64 = e.iter().sum();
        w = e.iter().map(|v| v / sum).collect();
        assert_eq!(pf.belief().weights(), &w[..]);
        for (i, dr_i) in dr.iter().enumerate() {
            for k in 0..100 {
                assert_eq!(pf.belief().mu(i, k), *dr_i);
                assert_eq!(pf.belief().sigma(i, k), Matrix3::zeros());
            }
        }
    }
}

#[test]
fn covariances_stay_symmetric_positive_semidefinite_over_many_updates() {
    let s = small_scenario(50);
    let mut f = filter(&s, Method::Proposed, 11);
    drive(&mut f, 2000, 12);
    let v = f.belief();
    for i in 0..4 {
        for k in 0..50 {
            let sig = v.sigma(i, k);
            let eig = sig.symmetric_eigenvalues();
            assert!(
                eig.iter().all(|e| *e >= -1e-12 * (1.0 + sig.abs().max())),
                "agent {i} particle {k}: {eig}"
            );
        }
    }
}

#[test]
fn a_missing_sample_only_predicts() {
    let s = small_scenario(20);
    let mut f = filter(&s, Method::Proposed, 13);
    let before = f.belief.clone();
    f.update(&[0.0; 4], &[None, Some(3.0), None, None], &mut rng(14));
    let p = s.motion_noise_cov();
    let m = s.motion_model();
    for k in 0..20 {
        let (mu_bar, fx) = m.f_and_jacobian(&before.view().mu(0, k), 0.0);
        assert_eq!(f.belief().mu(0, k), mu_bar);
        let sb = fx * before.view().sigma(0, k) * fx.transpose() + p;
        assert!((f.belief().sigma(0, k) - sb).abs().max() < 1e-15);
    }
}

/// Copies of a particle are updated once and the result reused; that must equal
/// updating each copy in full (here: a copy that is not adjacent to its original).
#[test]
fn adjacent_copies_get_exactly_the_result_of_a_full_update() {
    let s = small_scenario(3);
    let base = filter(&s, Method::Proposed, 15);
    let mut r0 = rng(16);
    let mut warm = base.clone();
    for _ in 0..3 {
        warm.update(
            &[0.01, 0.0, -0.02, 0.03],
            &[Some(4.0), Some(5.0), Some(3.5), Some(6.0)],
            &mut r0,
        );
    }
    let v = warm.belief();
    let copy = |order: [usize; 3]| {
        let mut b = Belief::zeros(v.layout);
        for (dst, &src) in order.iter().enumerate() {
            for blk in 0..v.layout.len() / 3 {
                b.data[blk * 3 + dst] = v.data[blk * 3 + src];
            }
        }
        let total: f64 = b.data[6..9].iter().sum();
        b.data[6..9].iter_mut().for_each(|w| *w /= total);
        Filter::from_belief(FilterConfig::new(&s, Method::Proposed), b)
    };
    // Particle 0 twice: adjacent (deduplicated) and apart (computed in full).
    let (mut adjacent, mut apart) = (copy([0, 0, 1]), copy([0, 1, 0]));
    let controls = [0.02, -0.01, 0.0, 0.01];
    let z = [Some(4.5), Some(2.0), Some(7.0), Some(3.0)];
    let mut cfg = FilterConfig::new(&s, Method::Proposed);
    cfg.resample_ratio = 0.0;
    adjacent.core.emitters[0].cfg = cfg.clone();
    apart.core.emitters[0].cfg = cfg;
    adjacent.update(&controls, &z, &mut rng(17));
    apart.update(&controls, &z, &mut rng(17));
    let (a, b) = (adjacent.belief(), apart.belief());
    for i in 0..4 {
        assert_eq!(a.mu(i, 0), b.mu(i, 0));
        assert_eq!(a.mu(i, 1), b.mu(i, 2));
        assert_eq!(a.sigma(i, 1), b.sigma(i, 2));
    }
    assert_eq!(a.weights()[1], b.weights()[2]);
}

fn assert_valid(f: &Filter) {
    let v = f.belief();
    assert!(
        v.data.iter().all(|x| x.is_finite()),
        "no NaN or infinity anywhere in the belief"
    );
    let w = v.weights();
    assert!(w.iter().all(|x| *x >= 0.0));
    assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-9);
}

#[test]
fn non_finite_samples_are_used_as_missing_and_counted() {
    let s = small_scenario(50);
    let mut with_bad = filter(&s, Method::Proposed, 18);
    let mut without = with_bad.clone();
    let rep = with_bad.update(
        &[0.0; 4],
        &[Some(f64::NAN), Some(3.0), Some(f64::INFINITY), None],
        &mut rng(19),
    );
    let clean = without.update(&[0.0; 4], &[None, Some(3.0), None, None], &mut rng(19));
    assert_eq!(rep.non_finite_samples, 2);
    assert_eq!(clean.non_finite_samples, 0);
    assert_eq!(with_bad.belief().data, without.belief().data);
    assert_valid(&with_bad);
}

#[test]
fn an_agent_exactly_over_a_particle_or_the_target_stays_finite() {
    let s = small_scenario(30);
    let mut f = filter(&s, Method::Proposed, 20);
    // Put agent 0's predicted position exactly on particle 5's target hypothesis, and
    // agent 1's on particle 6's (straight flight for one tick moves by V dt along ψ).
    let mut b = f.belief.clone();
    for (i, k) in [(0usize, 5usize), (1, 6)] {
        let theta = b.view().theta(k);
        for kk in 0..30 {
            let psi: f64 = 0.3;
            let mu = Pose::new(theta.x - psi.cos(), theta.y - psi.sin(), psi);
            b.set_agent(i, kk, &mu, &(Matrix3::identity() * 0.01));
        }
    }
    f.belief = b;
    for _ in 0..5 {
        f.update(
            &[0.0; 4],
            &[Some(10.0), Some(9.0), Some(4.0), Some(2.0)],
            &mut rng(21),
        );
        assert_valid(&f);
    }
}

#[test]
fn ten_thousand_ticks_keep_covariances_symmetric_psd_and_the_belief_valid() {
    let s = small_scenario(20);
    let mut f = filter(&s, Method::Proposed, 22);
    drive(&mut f, 10_000, 23);
    assert_valid(&f);
    let v = f.belief();
    for i in 0..4 {
        for k in 0..20 {
            let sig = v.sigma(i, k);
            assert_eq!(sig, sig.transpose());
            let eig = sig.symmetric_eigenvalues();
            assert!(
                eig.iter().all(|e| *e >= -1e-9 * (1.0 + sig.abs().max())),
                "agent {i} particle {k}: {eig}"
            );
        }
    }
}

#[test]
fn all_weight_on_one_particle_resamples_to_copies_of_it() {
    let s = small_scenario(40);
    let mut f = filter(&s, Method::Proposed, 24);
    let n = 40;
    f.belief.data[2 * n..3 * n].fill(0.0);
    f.belief.data[2 * n + 17] = 1.0;
    let theta17 = f.belief().theta(17);
    let rep = f.update(&[0.0; 4], &[Some(3.0); 4], &mut rng(25));
    assert!(rep.resampled && (rep.n_eff - 1.0).abs() < 1e-12);
    assert_valid(&f);
    assert!((0..n).all(|k| f.belief().theta(k) == theta17));
    // And it goes on: further updates keep a valid belief.
    drive(&mut f, 20, 26);
    assert_valid(&f);
}

#[test]
fn a_start_covariance_is_every_ekfs_prior_and_draws_nothing_more() {
    let plain = small_scenario(50);
    let field = plain.clone();
    let c = [[0.25, 0.01, 0.0], [0.01, 0.25, 0.0], [0.0, 0.0, 0.003]];
    let field = field.modified(|f| f.agents.start_cov = Some(c)).unwrap();
    let (a, mut rng_a) = Filter::prior(&plain, Method::Proposed);
    let (b, mut rng_b) = Filter::prior(&field, Method::Proposed);
    let (va, vb) = (a.belief(), b.belief());
    assert_eq!(va.theta_x(), vb.theta_x());
    assert_eq!(va.theta_y(), vb.theta_y());
    assert_eq!(rng_a.random::<u64>(), rng_b.random::<u64>());
    for i in 0..plain.n_agents() {
        for k in 0..50 {
            assert_eq!(va.sigma(i, k), Matrix3::zeros());
            assert_eq!(vb.sigma(i, k), Matrix3::from_fn(|r, q| c[r][q]));
            assert_eq!(va.mu(i, k), vb.mu(i, k));
        }
    }
}

/// The estimator process's path: belief t − 1 read from one buffer, belief t written
/// into a second that comes in holding a sentinel bit pattern (no value of it is read,
/// and every one is written: no sentinel is left), a resampled belief gathered into a
/// third value by value; over ticks that resample and ticks that do not, with a
/// missing and a non-finite sample, it gives exactly the bits of the in-place update,
/// on every other tick with the estimator's own predictions of belief t − 1
/// ([`Stepper::predict`]), which are all used, at motion noise 0 and above.
#[test]
fn the_out_of_place_step_gives_the_bits_of_the_in_place_update() {
    for (method, level) in [
        (Method::Proposed, 1.0),
        (Method::PfOnly, 1.0),
        (Method::Proposed, 0.0),
        (Method::Proposed, 4.0),
    ] {
        let s = small_scenario(300).modified(|f| f.noise.level = level).unwrap();
        let mut ahead = Vec::new();
        let mut made = 0;
        let mut in_place = filter(&s, method, 5);
        let mut stepper = in_place.clone().into_stepper();
        let mut prev = in_place.belief().data.to_vec();
        let (mut r_a, mut r_b, mut z_rng) = (rng(9), rng(9), rng(10));
        let mut resampled = 0;
        for t in 0..60 {
            let controls = [0.02, -0.03, 0.0, 0.033];
            let z: Vec<Option<f64>> = (0..4)
                .map(|i| match (t % 7, i) {
                    (3, 1) => None,
                    (5, 2) => Some(f64::NAN),
                    _ => Some(2.0 + 3.0 * z_rng.random::<f64>()),
                })
                .collect();
            let a = in_place.update(&controls, &z, &mut r_a);
            // A signalling NaN no arithmetic produces.
            const SENTINEL: u64 = 0x7ff4_5e17_1e1d_dead;
            let mut next = vec![f64::from_bits(SENTINEL); prev.len()];
            let shared = (t % 2 == 1).then(|| {
                made += stepper.predict(&prev, &mut ahead);
                ahead.as_slice()
            });
            let b = stepper.step_into(&prev, &mut next, &controls, &z, &mut r_b, shared);
            assert_eq!(a, b, "{method:?} at {level}, tick {t}");
            let left = next.iter().position(|v| v.to_bits() == SENTINEL);
            assert_eq!(left, None, "tick {t}: a value of belief t not written");
            if b.resampled {
                resampled += 1;
                next = (0..prev.len()).map(stepper.gather_from(&next)).collect();
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&next), bits(in_place.belief().data), "tick {t}");
            prev = next;
        }
        assert!(resampled > 3 && resampled < 60, "{resampled} resamplings");
        assert!(made > 0, "{method:?} at {level}: no prediction made");
        assert_eq!(stepper.shared_predictions_used(), made, "{method:?} at {level}");
    }
}

/// A `lookahead` filter at noise 0 with a known start (Σ = 0, P = 0), so each agent's
/// pose is dead reckoning and L(θ) = ∏ N(z; h(x_t, θ), R) is known in closed form.
fn move_case(particles: usize, noise_var: f64) -> (Scenario, Filter, Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let s = small_scenario(particles)
        .modified(|f| {
            f.noise.level = 0.0;
            f.sensor.noise_var = noise_var;
            f.filter.resample_ratio = 0.0;
        })
        .unwrap();
    let s = s
        .modified(|f| {
            f.lookahead = Some(swarmloc_common::scenario::Lookahead {
                move_step: true,
                move_below: 0.0,
                ..Default::default()
            })
        })
        .unwrap();
    let (mut f, _) = Filter::prior(&s, Method::Lookahead);
    let (m, sensor) = (s.motion_model(), s.sensor_model());
    let truth = Vector2::new(4.0, -6.0);
    let mut poses = s.initial_poses();
    let (mut controls, mut zs) = (Vec::new(), Vec::new());
    for t in 0..4 {
        let u: Vec<f64> = (0..4).map(|i| 0.3 * ((t + i) as f64).sin()).collect();
        poses = poses.iter().zip(&u).map(|(x, &u)| m.f(x, u)).collect();
        let z: Vec<f64> = poses
            .iter()
            .enumerate()
            .map(|(i, x)| sensor.h(x, &truth) + 0.2 * ((3 * t + i) as f64 * 1.3).cos())
            .collect();
        f.update(
            &u,
            &z.iter().map(|&v| Some(v)).collect::<Vec<_>>(),
            &mut rng(40 + t as u64),
        );
        controls.push(u);
        zs.push(z);
    }
    (s, f, controls, zs)
}

/// Mean and covariance (xx, xy, yy) of the exact posterior on a 400 × 400 grid.
fn grid_posterior(s: &Scenario, controls: &[Vec<f64>], zs: &[Vec<f64>]) -> (Vector2<f64>, [f64; 3]) {
    let (m, sensor) = (s.motion_model(), s.sensor_model());
    let mut traj = vec![s.initial_poses()];
    for u in controls {
        let next = traj
            .last()
            .unwrap()
            .iter()
            .zip(u)
            .map(|(x, &u)| m.f(x, u))
            .collect();
        traj.push(next);
    }
    let n = 400;
    let r = s.region();
    let mut cells = Vec::with_capacity(n * n);
    for a in 0..n {
        for b in 0..n {
            let th = Vector2::new(
                r.x_min_m + (r.x_max_m - r.x_min_m) * (a as f64 + 0.5) / n as f64,
                r.y_min_m + (r.y_max_m - r.y_min_m) * (b as f64 + 0.5) / n as f64,
            );
            let ll: f64 = zs
                .iter()
                .enumerate()
                .flat_map(|(t, z)| z.iter().zip(&traj[t + 1]).map(move |(z, x)| (t, *z, *x)))
                .map(|(_, z, x)| -0.5 * (z - sensor.h(&x, &th)).powi(2) / sensor.noise_var())
                .sum();
            cells.push((th, ll));
        }
    }
    let max = cells.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max);
    let total: f64 = cells.iter().map(|c| (c.1 - max).exp()).sum();
    let mean = cells
        .iter()
        .map(|c| c.0 * ((c.1 - max).exp() / total))
        .sum::<Vector2<f64>>();
    let mut cov = [0.0; 3];
    for (th, ll) in &cells {
        let (w, d) = ((ll - max).exp() / total, th - mean);
        cov[0] += w * d.x * d.x;
        cov[1] += w * d.x * d.y;
        cov[2] += w * d.y * d.y;
    }
    (mean, cov)
}

fn particle_moments(f: &Filter) -> (Vector2<f64>, [f64; 3]) {
    let b = f.belief();
    let n = b.layout.n_particles as f64;
    let mean = (0..b.layout.n_particles)
        .map(|k| b.theta(k))
        .sum::<Vector2<f64>>()
        / n;
    let mut cov = [0.0; 3];
    for k in 0..b.layout.n_particles {
        let d = b.theta(k) - mean;
        cov[0] += d.x * d.x / n;
        cov[1] += d.x * d.y / n;
        cov[2] += d.y * d.y / n;
    }
    (mean, cov)
}

/// Starting every particle at one wrong point, repeated moves must reach the exact
/// posterior (which they then leave unchanged in distribution): its mean within 0.1 σ
/// and each covariance entry within 10 % of the largest. A rule that accepted every
/// proposal (or compared with the wrong sign) spreads the set over the prior and fails.
#[test]
fn repeated_moves_reach_and_keep_the_exact_posterior_on_a_grid() {
    const MOVES: u64 = 300;
    let (s, mut f, controls, zs) = move_case(2000, 0.05);
    let (mean, cov) = grid_posterior(&s, &controls, &zs);
    let sd = cov[0].max(cov[2]).sqrt();
    assert!(sd > 1.0, "a broad enough posterior to test: σ = {sd}");
    // Every particle at one point, equal weights, its history likelihood recomputed.
    let n_p = f.layout().n_particles;
    let start = Vector2::new(-15.0, 15.0);
    f.belief.data[..n_p].fill(start.x);
    f.belief.data[n_p..2 * n_p].fill(start.y);
    f.belief.data[2 * n_p..3 * n_p].fill(1.0 / n_p as f64);
    let cfg = f.core.emitters[0].cfg.clone();
    let h = f.core.emitters[0].history.as_mut().unwrap();
    let ll = h.rerun(&cfg, &start, None).unwrap();
    h.cum_loglik.fill(ll);
    let mut r = rng(77);
    for _ in 0..MOVES {
        f.move_step(&mut r);
    }
    let (pm, pc) = particle_moments(&f);
    assert!(
        (pm - mean).norm() < 0.1 * sd,
        "mean {pm} vs exact {mean} (σ {sd})"
    );
    for c in 0..3 {
        assert!(
            (pc[c] - cov[c]).abs() < 0.1 * sd * sd,
            "cov {pc:?} vs exact {cov:?}"
        );
    }
    let (moves, accepted) = f.move_counts();
    assert_eq!(moves, MOVES);
    assert!(accepted > 0);
}

/// A particle's stored history log-likelihood and EKFs are what rerunning its θ from
/// tick 0 gives, bit for bit (so the acceptance ratio compares like with like), also
/// with motion noise, where the EKFs depend on θ. Without the split: a split particle's
/// EKFs are no longer a function of its θ (split.rs).
#[test]
fn rerunning_a_particle_reproduces_its_likelihood_and_ekfs_bit_for_bit() {
    for spread in [0.0, 3f64.sqrt()] {
        let s = moving_scenario(300)
            .modified(|f| {
                let l = f.lookahead.as_mut().unwrap();
                (l.unscented_spread, l.split_keep) = (spread, 1.0);
            })
            .unwrap();
        rerun_reproduces(&s);
    }
}

/// After a resampling the copies of one particle share θ but hold split Gaussians:
/// distinct means, the same covariance; with `split_keep = 1` they stay identical.
#[test]
fn after_a_resampling_the_copies_of_a_particle_hold_split_gaussians() {
    for keep in [0.75, 1.0] {
        let s = small_scenario(200).modified(|f| f.noise.level = 2.0).unwrap();
        let s = s
            .modified(|f| {
                f.lookahead = Some(swarmloc_common::scenario::Lookahead {
                    move_step: false,
                    split_keep: keep,
                    ..Default::default()
                })
            })
            .unwrap();
        let (mut f, mut r) = Filter::prior(&s, Method::Lookahead);
        let mut resampled = false;
        for t in 0..15 {
            let u = [0.1 * t as f64; 4];
            let z = [Some(2.0 + t as f64 * 0.1); 4];
            resampled |= f.update(&u, &z, &mut r).resampled;
        }
        assert!(resampled, "the test needs a resampling");
        let v = f.belief();
        let copies: Vec<usize> = (1..200).filter(|&k| v.theta(k) == v.theta(k - 1)).collect();
        assert!(!copies.is_empty());
        for k in copies {
            for i in 0..4 {
                assert_eq!(
                    v.mu(i, k) == v.mu(i, k - 1),
                    keep == 1.0,
                    "keep {keep}, agent {i}, particle {k}"
                );
            }
        }
    }
}

fn rerun_reproduces(s: &Scenario) {
    let (mut f, mut r) = Filter::prior(s, Method::Lookahead);
    for t in 0..12 {
        let u: Vec<f64> = (0..4).map(|i| 0.2 * ((t * 4 + i) as f64).cos()).collect();
        let z: Vec<Option<f64>> = (0..4)
            .map(|i| (i != 2 || t % 3 != 0).then_some(3.0 + i as f64))
            .collect();
        f.update(&u, &z, &mut r);
    }
    let cfg = f.core.emitters[0].cfg.clone();
    let b = f.belief.clone();
    let h = f.core.emitters[0].history.as_mut().unwrap();
    for k in [0, 17, 299] {
        let theta = b.view().theta(k);
        let ll = h.rerun(&cfg, &theta, None).unwrap();
        assert_eq!(ll.to_bits(), h.cum_loglik[k].to_bits(), "particle {k}");
        for i in 0..4 {
            let (mu, sigma) = unpack_agent(&h.state[i]);
            assert_eq!((mu, sigma), (b.view().mu(i, k), b.view().sigma(i, k)));
        }
    }
}

/// A rerun stopped early is one the MH test would have rejected after the full
/// rerun, for proposals near and far and thresholds around the full result: the
/// decisions (and so every trace) are those of full reruns. And the bound stops
/// most hopeless proposals within the first ticks.
#[test]
fn early_rejection_decides_as_the_full_rerun_does() {
    let s = moving_scenario(200).modified(|f| f.noise.level = 2.0).unwrap();
    let (mut f, mut r) = Filter::prior(&s, Method::Lookahead);
    for t in 0..30 {
        let u: Vec<f64> = (0..4).map(|i| 0.2 * ((t * 4 + i) as f64).cos()).collect();
        let z: Vec<Option<f64>> = (0..4).map(|i| Some(3.0 + i as f64 + 0.1 * t as f64)).collect();
        f.update(&u, &z, &mut r);
    }
    let cfg = f.core.emitters[0].cfg.clone();
    let b = f.belief.clone();
    let h = f.core.emitters[0].history.as_mut().unwrap();
    let mut g = rng(5);
    let (mut stopped, mut checked) = (0, 0);
    for k in 0..200 {
        let base = h.cum_loglik[k];
        let theta = b.view().theta(k) + Vector2::new(g.random::<f64>() - 0.5, g.random::<f64>() - 0.5) * 4.0;
        let full = h.rerun(&cfg, &theta, None).unwrap();
        for log_u in [
            -1e-3,
            (1.0 - g.random::<f64>()).ln(),
            full - base - 1e-12,
            full - base,
            full - base + 1e-12,
        ] {
            let early = h.rerun(&cfg, &theta, Some((base, log_u)));
            let accept_full = log_u < full - base;
            match early {
                None => {
                    assert!(!accept_full, "particle {k}: stopped a rerun the test accepts");
                    stopped += 1;
                }
                Some(ll) => assert_eq!(ll.to_bits(), full.to_bits()),
            }
            checked += 1;
        }
    }
    // Both branches must be exercised: a bound that never stops a rerun would pass the
    // checks above trivially (181 of the 1 000 reruns stop early here).
    assert!(stopped >= checked / 10, "{stopped} of {checked} stopped early");
    assert!(stopped < checked, "every rerun stopped early");
}

#[test]
fn without_a_move_step_the_lookahead_filter_is_the_proposed_filter() {
    let s = small_scenario(200);
    let s = s
        .modified(|f| {
            f.lookahead = Some(swarmloc_common::scenario::Lookahead {
                move_step: false,
                move_below: 1.0,
                split_keep: 1.0,
                ..Default::default()
            })
        })
        .unwrap();
    let (mut a, mut ra) = Filter::prior(&s, Method::Proposed);
    let (mut b, mut rb) = Filter::prior(&s, Method::Lookahead);
    for t in 0..15 {
        let u = [0.1 * t as f64; 4];
        let z = [Some(2.0 + t as f64 * 0.1); 4];
        assert_eq!(a.update(&u, &z, &mut ra), b.update(&u, &z, &mut rb));
    }
    assert_eq!(a.belief().data, b.belief().data);
}

/// At motion noise 0 (Σ0 = 0, P = 0) the EKFs do not depend on θ, and the rerun
/// computes only the measurement terms: the same log-likelihood, EKF states and early
/// decisions as the full EKF arithmetic, bit for bit, for the particles' own θ and for
/// proposals, with missing samples; with motion noise the full arithmetic runs.
#[test]
fn the_theta_independent_rerun_is_the_full_rerun_bit_for_bit() {
    let s = moving_scenario(200).modified(|f| f.noise.level = 0.0).unwrap();
    let (mut f, mut r) = Filter::prior(&s, Method::Lookahead);
    for t in 0..25 {
        let u: Vec<f64> = (0..4).map(|i| 0.2 * ((t * 4 + i) as f64).cos()).collect();
        let z: Vec<Option<f64>> = (0..4)
            .map(|i| (i != 1 || t % 4 != 0).then_some(3.0 + i as f64 + 0.1 * t as f64))
            .collect();
        f.update(&u, &z, &mut r);
    }
    let cfg = f.core.emitters[0].cfg.clone();
    let b = f.belief.clone();
    let h = f.core.emitters[0].history.as_mut().unwrap();
    assert!(h.is_static(), "Σ0 = 0 and P = 0: a θ-independent bank");
    let mut g = rng(9);
    let (mut stopped, mut checked) = (0, 0);
    for k in 0..200 {
        let own = b.view().theta(k);
        let moved = own + Vector2::new(g.random::<f64>() - 0.5, g.random::<f64>() - 0.5) * 6.0;
        for theta in [own, moved] {
            let fast = h.rerun(&cfg, &theta, None);
            let fast_state = h.state.clone();
            let full = h.rerun_full(&cfg, &theta, None);
            assert_eq!(fast.map(f64::to_bits), full.map(f64::to_bits), "particle {k}");
            assert_eq!(fast_state, h.state, "particle {k}: EKF states");
            if theta == own {
                assert_eq!(full.unwrap().to_bits(), h.cum_loglik[k].to_bits());
                for i in 0..4 {
                    let (mu, sigma) = unpack_agent(&h.state[i]);
                    assert_eq!((mu, sigma), (b.view().mu(i, k), b.view().sigma(i, k)));
                }
            }
            // The early decisions (taken over the factors in another order) are those of
            // the full rerun, and a rerun that is not stopped gives its bits.
            let (base, whole) = (h.cum_loglik[k], full.unwrap());
            for log_u in [
                (1.0 - g.random::<f64>()).ln(),
                whole - base - 1e-12,
                whole - base,
                whole - base + 1e-12,
            ] {
                let reject = Some((base, log_u));
                let fast = h.rerun(&cfg, &theta, reject);
                let accept = |ll: Option<f64>| ll.is_some_and(|ll| log_u < ll - base);
                assert_eq!(accept(fast), log_u < whole - base, "particle {k}, ln u {log_u}");
                if let Some(ll) = fast {
                    assert_eq!(ll.to_bits(), whole.to_bits());
                }
                stopped += u32::from(fast.is_none());
                checked += 1;
            }
        }
    }
    assert!(
        stopped > 0 && stopped < checked,
        "{stopped} of {checked} stopped early"
    );

    let s = moving_scenario(50);
    let (mut f, mut r) = Filter::prior(&s, Method::Lookahead);
    f.update(&[0.0; 4], &[Some(3.0); 4], &mut r);
    assert!(
        !f.core.emitters[0].history.as_ref().unwrap().is_static(),
        "P > 0: θ-dependent EKFs"
    );
}

/// Σ̄ of a pose known to 1 mm in position with heading standard deviation `sd_rad`.
fn heading_only(sd_rad: f64) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1e-6, 1e-6, sd_rad * sd_rad))
}

/// Where Σ̄ is small, h is linear over it and the unscented update is the EKF's: for
/// every spread the relative difference in μ's move, in Σ and in the log-likelihood
/// shrinks in proportion to Σ̄ (a hundredfold smaller Σ̄, a difference at least fifty
/// times smaller), and is under 1e-3 at the smaller one.
#[test]
fn the_unscented_update_is_the_ekfs_where_h_is_linear_over_the_covariance() {
    let sensor = Scenario::default_paper().sensor_model();
    let (mu_bar, theta) = (Pose::new(3.0, -2.0, 0.4), Vector2::new(9.0, 4.0));
    let shape = Matrix3::new(4.0, 1.0, 0.1, 1.0, 3.0, -0.2, 0.1, -0.2, 0.05);
    let (h, h_x) = sensor.h_and_jacobian(&mu_bar, &theta);
    let z = h + 0.3;
    let gap = |spread: f64, scale: f64| {
        let sigma_bar = shape * scale;
        let ekf = ekf_correct(&mu_bar, &sigma_bar, h, &h_x, sensor.noise_var(), z);
        let u = Unscented {
            spread,
            min_heading_var: 0.0,
        };
        let ukf = u.correct(&sensor, &mu_bar, &sigma_bar, &theta, z).unwrap();
        [
            (ukf.mu - ekf.mu).norm() / (ekf.mu - mu_bar).norm(),
            (ukf.sigma - ekf.sigma).norm() / (sigma_bar - ekf.sigma).norm(),
            (ukf.loglik - ekf.loglik).abs() / ekf.loglik.abs(),
        ]
    };
    for spread in [1.0, 3f64.sqrt(), 3.0] {
        let (coarse, fine) = (gap(spread, 1e-2), gap(spread, 1e-4));
        for (c, f) in coarse.iter().zip(&fine) {
            assert!(
                *f < 1e-3 && *f < c / 50.0,
                "spread {spread}: {coarse:?} then {fine:?}"
            );
        }
    }
}

/// h in the heading is a Gaussian bump, so for a heading ψ ~ N(m, s²) off boresight
/// the measurement's mean has a closed form: E[γ^(−(b − ψ)²)] = exp(−a(b − m)²/(1 + 2as²))
/// / √(1 + 2as²) with a = ln γ. At c = √3 the unscented points are the three-point
/// Gauss–Hermite rule along the heading, which gets that mean nearly right where the
/// EKF's h(μ̄) is off by over 10 %: a measurement equal to it moves the pose by under 1 %
/// of the EKF's move.
#[test]
fn the_unscented_update_takes_the_measurements_mean_over_a_wide_heading() {
    let sensor = Scenario::default_paper().sensor_model();
    let theta = Vector2::new(10.0, 0.0);
    let (s, m) = (0.35, 0.2);
    let mu_bar = Pose::new(0.0, 0.0, m);
    let a = sensor.ln_gamma();
    let g = sensor.geometry(0.0, 0.0, &theta);
    let b = g.bearing_rad;
    let exact = sensor.alpha() / g.range_sq_beta * (-a * (b - m).powi(2) / (1.0 + 2.0 * a * s * s)).exp()
        / (1.0 + 2.0 * a * s * s).sqrt();
    let u = Unscented {
        spread: 3f64.sqrt(),
        min_heading_var: 0.0,
    };
    let z = exact;
    let c = u.correct(&sensor, &mu_bar, &heading_only(s), &theta, z).unwrap();
    let r = sensor.noise_var();
    let (h, h_x) = sensor.h_and_jacobian(&mu_bar, &theta);
    let ekf = ekf_correct(&mu_bar, &heading_only(s), h, &h_x, r, z);
    assert!(
        (h - exact).abs() > 0.1 * exact,
        "the case must be nonlinear: {h} vs {exact}"
    );
    // A measurement equal to h's exact mean barely moves the sigma-point update's pose
    // (its ẑ is nearly that mean); the EKF, which predicts h(μ̄), moves it.
    assert!(
        (c.mu - mu_bar).norm() < 0.01 * (ekf.mu - mu_bar).norm(),
        "{} {}",
        c.mu,
        ekf.mu
    );
    // The likelihood of the mean is that of a measurement on its prediction, under a
    // Σ̃ above R: at most the EKF's bound −½ ln(2πR) and close to it.
    let top = -0.5 * (LN_2PI + r.ln());
    assert!(c.loglik < top && c.loglik > top - 0.5, "{} vs {top}", c.loglik);
    // Σ̃ ≥ R and Σ stays symmetric positive semi-definite, below Σ̄.
    let eig = c.sigma.symmetric_eigenvalues();
    assert!(eig.iter().all(|&e| e > -1e-15), "{eig}");
    let shrink = (heading_only(s) - c.sigma).symmetric_eigenvalues();
    assert!(shrink.iter().all(|&e| e > -1e-15), "{shrink}");
    // Below the threshold it leaves the update to the EKF.
    let gated = Unscented {
        spread: 3f64.sqrt(),
        min_heading_var: s * s,
    };
    assert!(
        gated
            .correct(&sensor, &mu_bar, &heading_only(s), &theta, z)
            .is_none()
    );
    assert!(
        u.correct(&sensor, &mu_bar, &Matrix3::zeros(), &theta, z)
            .is_none()
    );
}
