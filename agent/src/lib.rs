//! The simulated world: the true emitters and the simulated UAVs (true pose, noisy
//! motion, noisy SNR per emitter).
//!
//! Each agent draws, every tick and in this order, three standard normals for its
//! motion noise ν ~ N(0, level · P0) and then one per emitter for its sensor noise
//! n ~ N(0, R), heard or not, from its own stream. The draws do not depend on the
//! control, so every method sees identical noise for the same seed; with one emitter
//! they are the paper's four draws a tick.

use nalgebra::{Vector2, Vector3};
use rand::RngExt;
use rand_distr::StandardNormal;
use swarmloc_common::rng::{self, Role, StreamRng};
use swarmloc_common::scenario::{Emitter, EmitterPrior, MAX_EMITTERS};
use swarmloc_common::{MotionModel, Pose, Scenario, SensorModel};

/// Emitter `e`'s true start for `seed`: surveyed (nothing drawn), or drawn from its
/// prior on its own stream (emitter 0 on [`Role::Target`]: uniform x then y over the
/// region, the paper's one target).
pub fn true_emitter_start(scenario: &Scenario, e: usize, seed: u64) -> Vector2<f64> {
    let emitter = &scenario.emitters()[e];
    if let Some(p) = emitter.surveyed_start() {
        return p;
    }
    let role = if e == 0 { Role::Target } else { Role::Emitter(e) };
    let mut r = rng::stream(seed, role);
    match emitter.prior() {
        EmitterPrior::Uniform(reg) => {
            let x = reg.x_min_m + (reg.x_max_m - reg.x_min_m) * r.random::<f64>();
            let y = reg.y_min_m + (reg.y_max_m - reg.y_min_m) * r.random::<f64>();
            Vector2::new(x, y)
        }
        EmitterPrior::Gaussian { mean, sigma_m } => {
            let dx: f64 = r.sample(StandardNormal);
            let dy: f64 = r.sample(StandardNormal);
            mean + Vector2::new(dx, dy) * *sigma_m
        }
    }
}

/// The true emitters of a trial: where each is now, and the random walks of the
/// moving ones, each on its own stream ([`Role::EmitterWalk`]).
#[derive(Debug, Clone)]
pub struct TrueEmitters {
    specs: Vec<Emitter>,
    positions: Vec<Vector2<f64>>,
    /// Per emitter: σ dt of its walk and its stream (`None`: static).
    walks: Vec<Option<(f64, StreamRng)>>,
    tick: u32,
}

impl TrueEmitters {
    /// At tick 0, for `seed`.
    pub fn new(scenario: &Scenario, seed: u64) -> Self {
        let specs = scenario.emitters().to_vec();
        let dt = scenario.motion().dt_s;
        let walks = specs
            .iter()
            .enumerate()
            .map(|(e, s)| {
                (!s.is_static()).then(|| (s.step_sigma_m(dt), rng::stream(seed, Role::EmitterWalk(e))))
            })
            .collect();
        Self {
            positions: (0..specs.len())
                .map(|e| true_emitter_start(scenario, e, seed))
                .collect(),
            specs,
            walks,
            tick: 0,
        }
    }

    /// The next tick: every moving emitter takes one step of its walk (two standard
    /// normals, x then y), before the agents measure it.
    pub fn advance(&mut self) {
        self.tick += 1;
        for (p, walk) in self.positions.iter_mut().zip(&mut self.walks) {
            if let Some((sigma, r)) = walk {
                let dx: f64 = r.sample(StandardNormal);
                let dy: f64 = r.sample(StandardNormal);
                *p += Vector2::new(dx, dy) * *sigma;
            }
        }
    }

    /// The tick the positions are of.
    pub fn tick(&self) -> u32 {
        self.tick
    }

    /// Every emitter's true position now, in index order.
    pub fn positions(&self) -> &[Vector2<f64>] {
        &self.positions
    }

    /// The emitters as the scenario gives them (their schedules).
    pub fn specs(&self) -> &[Emitter] {
        &self.specs
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Whether an aircraft at `xy` hears emitter `e` at this tick: it transmits now and
    /// the aircraft is within its range.
    pub fn heard(&self, e: usize, xy: &Vector2<f64>) -> bool {
        let s = &self.specs[e];
        s.transmits_at(self.tick) && s.within_range((self.positions[e] - xy).norm_squared())
    }
}

/// Agent `agent_idx`'s true starting pose for `seed`: its scenario start, or with a
/// start covariance Σ0 a draw from N(start, Σ0) (three standard normals from the
/// agent's own start stream, so no other draw moves). Without Σ0 nothing is drawn.
pub fn true_start(scenario: &Scenario, agent_idx: usize, seed: u64) -> Pose {
    let start = scenario.initial_poses()[agent_idx];
    if scenario.agents().start_cov.is_none() {
        return start;
    }
    // Validation guarantees Σ0 is positive definite.
    let Some(chol) = scenario.start_cov().cholesky() else {
        return start;
    };
    let mut r = rng::stream(seed, Role::Start(agent_idx));
    let z = Vector3::from_fn(|_, _| r.sample::<f64, _>(StandardNormal));
    start + chol.l() * z
}

/// One simulated UAV.
#[derive(Debug, Clone)]
pub struct SimAgent {
    pub pose: Pose,
    motion: MotionModel,
    sensor: SensorModel,
    motion_std: Vector3<f64>,
    rng: StreamRng,
}

impl SimAgent {
    /// Agent `agent_idx` of `scenario` at its initial pose, with its noise stream for `seed`.
    pub fn new(scenario: &Scenario, agent_idx: usize, seed: u64) -> Self {
        Self {
            pose: true_start(scenario, agent_idx, seed),
            motion: scenario.motion_model(),
            sensor: scenario.sensor_model(),
            motion_std: scenario.motion_noise_std(),
            rng: rng::stream(seed, Role::Agent(agent_idx)),
        }
    }

    /// Applies bank angle `bank_rad` for one tick and measures every emitter at the new
    /// pose: x ← f(x, u) + ν, then per emitter e z_e = h(x, θ_e) + n_e into `out[e]`,
    /// `None` where it is not heard ([`TrueEmitters::heard`]). Panics if `out` is not
    /// one slot per emitter, a caller's bug.
    pub fn step_all(&mut self, bank_rad: f64, emitters: &TrueEmitters, out: &mut [Option<f64>]) {
        assert_eq!(out.len(), emitters.len(), "one sample slot per emitter");
        let nu = Vector3::from_fn(|c, _| self.motion_std[c] * self.rng.sample::<f64, _>(StandardNormal));
        let sd = self.sensor.noise_var().sqrt();
        let mut noise = [0.0; MAX_EMITTERS];
        for n in &mut noise[..emitters.len()] {
            *n = sd * self.rng.sample::<f64, _>(StandardNormal);
        }
        self.pose = self.motion.f(&self.pose, bank_rad) + nu;
        let xy = self.pose.xy();
        for (e, (slot, n)) in out.iter_mut().zip(noise).enumerate() {
            *slot = emitters
                .heard(e, &xy)
                .then(|| self.sensor.h(&self.pose, &emitters.positions()[e]) + n);
        }
    }

    /// [`Self::step_all`] for one emitter at `target`, heard every tick (the paper's
    /// case): the same draws, and the SNR.
    pub fn step(&mut self, bank_rad: f64, target: &Vector2<f64>) -> f64 {
        let nu = Vector3::from_fn(|c, _| self.motion_std[c] * self.rng.sample::<f64, _>(StandardNormal));
        let n: f64 = self.sensor.noise_var().sqrt() * self.rng.sample::<f64, _>(StandardNormal);
        self.pose = self.motion.f(&self.pose, bank_rad) + nu;
        self.sensor.h(&self.pose, target) + n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_does_not_depend_on_the_control() {
        let s = Scenario::default_paper();
        let t = true_emitter_start(&s, 0, 3);
        let mut a = SimAgent::new(&s, 1, 3);
        let mut b = SimAgent::new(&s, 1, 3);
        let za = a.step(0.03, &t);
        let zb = b.step(-0.03, &t);
        // Same noise draws: the difference is only the model's response to the control.
        let ha = s.sensor_model().h(&a.pose, &t);
        let hb = s.sensor_model().h(&b.pose, &t);
        assert!(((za - ha) - (zb - hb)).abs() < 1e-12);
    }

    #[test]
    fn a_fixed_target_is_the_target_and_a_start_cov_moves_only_the_start() {
        let s = Scenario::default_paper()
            .modified(|f| f.target = Some(swarmloc_common::scenario::FixedTarget { x_m: 1.5, y_m: -2.0 }))
            .unwrap();
        assert_eq!(true_emitter_start(&s, 0, 9), Vector2::new(1.5, -2.0));
        let plain = Scenario::default_paper();
        let mut a = SimAgent::new(&plain, 1, 3);
        let s = s
            .modified(|f| f.agents.start_cov = Some([[0.25, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.0, 0.01]]))
            .unwrap();
        let mut b = SimAgent::new(&s, 1, 3);
        assert_ne!(a.pose, b.pose, "the start is drawn");
        // The start has its own stream: the agent's noise draws are unchanged.
        let t = Vector2::new(0.0, 0.0);
        let (za, zb) = (a.step(0.0, &t), b.step(0.0, &t));
        let (ha, hb) = (s.sensor_model().h(&a.pose, &t), s.sensor_model().h(&b.pose, &t));
        assert!(((za - ha) - (zb - hb)).abs() < 1e-12);
    }

    #[test]
    fn target_lies_in_the_region() {
        let s = Scenario::default_paper();
        for seed in 0..50 {
            let t = true_emitter_start(&s, 0, seed);
            assert!(t.x.abs() <= 20.0 && t.y.abs() <= 20.0);
        }
    }

    fn three(extra: &str) -> Scenario {
        let text = format!(
            "{}\n[[targets]]\nid = \"a\"\n[[targets]]\nid = \"b\"\n[[targets]]\nid = \"c\"\n{extra}",
            swarmloc_common::scenario::DEFAULT_SCENARIO_TOML
        );
        Scenario::from_toml(&text, "x.toml").unwrap()
    }

    #[test]
    fn one_emitter_heard_every_tick_is_the_papers_measurement() {
        let s = Scenario::default_paper();
        let mut world = TrueEmitters::new(&s, 4);
        let (mut a, mut b) = (SimAgent::new(&s, 2, 4), SimAgent::new(&s, 2, 4));
        assert_eq!(world.positions(), &[true_emitter_start(&s, 0, 4)]);
        for t in 0..20 {
            world.advance();
            let u = 0.02 * t as f64;
            let mut out = [None];
            a.step_all(u, &world, &mut out);
            let z = b.step(u, &world.positions()[0]);
            assert_eq!((out[0].map(f64::to_bits), a.pose), (Some(z.to_bits()), b.pose));
        }
        assert_eq!(world.positions(), &[true_emitter_start(&s, 0, 4)], "static");
    }

    #[test]
    fn each_emitter_draws_its_own_noise_and_emitter_0_keeps_the_papers_draws() {
        let s = three("");
        let world0 = TrueEmitters::new(&Scenario::default_paper(), 6);
        let mut world = TrueEmitters::new(&s, 6);
        assert_eq!(world.positions()[0], world0.positions()[0]);
        assert!(world.positions()[1] != world.positions()[0] && world.positions()[2] != world.positions()[1]);
        world.advance();
        let mut one = SimAgent::new(&Scenario::default_paper(), 0, 6);
        let mut all = SimAgent::new(&s, 0, 6);
        let z = one.step(0.1, &world.positions()[0]);
        let mut out = [None; 3];
        all.step_all(0.1, &world, &mut out);
        // The first tick: the same motion draws, then emitter 0's noise is the paper's.
        assert_eq!((all.pose, out[0]), (one.pose, Some(z)));
        let h = |e: usize| s.sensor_model().h(&all.pose, &world.positions()[e]);
        assert!(
            out.iter()
                .enumerate()
                .all(|(e, z)| z.is_some_and(|z| (z - h(e)).abs() < 10.0))
        );
        assert_ne!(out[1].unwrap() - h(1), out[2].unwrap() - h(2));
    }

    #[test]
    fn an_emitter_is_heard_on_its_schedule_and_within_its_range() {
        let s = three(
            "[[targets]]\nid = \"p\"\nperiod_ticks = 3\nphase_ticks = 1\n[[targets]]\nid = \"near\"\nrange_m = 0.001\n",
        );
        let mut world = TrueEmitters::new(&s, 1);
        let mut a = SimAgent::new(&s, 0, 1);
        for t in 1..=9 {
            world.advance();
            let mut out = [None; 5];
            a.step_all(0.0, &world, &mut out);
            assert!(out[..3].iter().all(Option::is_some));
            assert_eq!(out[3].is_some(), t % 3 == 1, "tick {t}");
            assert!(out[4].is_none(), "out of range");
        }
    }

    #[test]
    fn a_random_walk_moves_by_sigma_dt_per_tick_and_leaves_the_static_ones() {
        let s = three("[[targets]]\nid = \"w\"\nmotion = \"random-walk\"\nsigma_mps = 0.5\n");
        let mut world = TrueEmitters::new(&s, 3);
        let start = world.positions().to_vec();
        let n = 4000;
        let mut sq = 0.0;
        for _ in 0..n {
            let before = world.positions()[3];
            world.advance();
            sq += (world.positions()[3] - before).norm_squared();
        }
        assert_eq!(&world.positions()[..3], &start[..3]);
        // E‖w‖² = 2 (σ dt)² = 0.5; 4000 steps: a standard error of about 1.1 %.
        let mean = sq / n as f64;
        assert!((mean - 0.5).abs() < 0.03, "{mean}");
    }
}
