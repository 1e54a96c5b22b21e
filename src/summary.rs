//! `summary.json`: what `run` and `launch` say about a finished trial, built by the same
//! types so both write the same fields; a launch adds its [`SwarmReport`].

use crate::trace::{Columns, TickRecord};
use serde::Serialize;
use swarmloc_common::{Method, Scenario};

#[derive(Debug, Serialize)]
pub struct MethodSummary {
    pub method: Method,
    pub final_target_err_m: f64,
    pub final_agent_err_m: f64,
    pub mean_target_err_m: f64,
    pub mean_agent_err_m: f64,
    pub resamples: u32,
    pub elapsed_ms: f64,
    /// Per emitter, for a scenario beyond the paper's one static emitter (absent
    /// otherwise): the errors above are then their mean over emitters.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub emitters: Vec<EmitterErrors>,
}

/// One emitter's errors in a trial (m).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EmitterErrors {
    pub id: String,
    pub final_err_m: f64,
    /// Over ticks 1..=T.
    pub mean_err_m: f64,
    /// Over the second half of the mission (ticks > T/2): a moving emitter's tracking
    /// error once the filter has found it.
    pub mean_err_second_half_m: f64,
}

#[derive(Debug, Serialize)]
pub struct Summary {
    pub swarmloc_version: &'static str,
    pub scenario_origin: String,
    pub seed: u64,
    pub ticks: u32,
    pub n_particles: usize,
    pub n_agents: usize,
    pub noise_level: f64,
    pub true_target: [f64; 2],
    /// Every emitter's id and true start, for a scenario beyond the paper's one static
    /// emitter (absent otherwise; `true_target` is emitter 0's).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub emitters: Vec<EmitterStart>,
    pub methods: Vec<MethodSummary>,
    /// Only for a launched swarm: lost agents, missing and rejected samples.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub swarm: Option<SwarmReport>,
}

impl Summary {
    /// The summary of a trial of `scenario`, named as the command line named it.
    pub fn new(scenario: &Scenario, scenario_origin: String, methods: Vec<MethodSummary>) -> Self {
        Self {
            swarmloc_version: env!("CARGO_PKG_VERSION"),
            scenario_origin,
            seed: scenario.seed(),
            ticks: scenario.ticks(),
            n_particles: scenario.filter().particles,
            n_agents: scenario.n_agents(),
            noise_level: scenario.noise().level,
            true_target: swarmloc_agent::true_emitter_start(scenario, 0, scenario.seed()).into(),
            emitters: match Columns::of(scenario).emitters {
                None => Vec::new(),
                Some(k) => (0..k)
                    .map(|e| EmitterStart {
                        id: scenario.emitters()[e].id().to_string(),
                        true_start: swarmloc_agent::true_emitter_start(scenario, e, scenario.seed()).into(),
                    })
                    .collect(),
            },
            methods,
            swarm: None,
        }
    }
}

/// An emitter's id and true position at tick 0.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EmitterStart {
    pub id: String,
    pub true_start: [f64; 2],
}

/// Running sums over one emitter's errors.
#[derive(Debug, Clone, Default, PartialEq)]
struct EmitterAcc {
    sum: f64,
    sum_second_half: f64,
    second_half_rows: usize,
    last: f64,
}

/// Running sums over a method's trace rows, so a summary of any length of run takes
/// constant memory; rows are added in tick order, as `run` and the recorder write them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SummaryAcc {
    /// Rows added, the prior (tick 0) included.
    pub rows: usize,
    sum_target_err_m: f64,
    sum_agent_err_m: f64,
    resamples: u32,
    last: (f64, f64),
    /// Per emitter, when the scenario reports them ([`Columns::of`]): their ids, the
    /// first tick of the mission's second half, and the sums.
    per_emitter: Option<PerEmitter>,
}

#[derive(Debug, Clone, PartialEq)]
struct PerEmitter {
    ids: Vec<String>,
    second_half_from: u32,
    acc: Vec<EmitterAcc>,
}

impl SummaryAcc {
    /// The sums of a trial of `scenario`: per emitter too when its trace reports them.
    pub fn of(scenario: &Scenario) -> Self {
        let per_emitter = Columns::of(scenario).emitters.map(|k| PerEmitter {
            ids: scenario.emitters().iter().map(|e| e.id().to_string()).collect(),
            second_half_from: scenario.ticks() / 2 + 1,
            acc: vec![EmitterAcc::default(); k],
        });
        Self {
            per_emitter,
            ..Self::default()
        }
    }

    pub fn add(&mut self, r: &TickRecord) {
        if let Some(p) = &mut self.per_emitter {
            for (a, e) in p.acc.iter_mut().zip(&r.emitters) {
                a.last = e.err_m;
                if r.tick > 0 {
                    a.sum += e.err_m;
                }
                if r.tick >= p.second_half_from {
                    a.sum_second_half += e.err_m;
                    a.second_half_rows += 1;
                }
            }
        }
        self.rows += 1;
        self.last = (r.target_err_m, r.agent_err_m);
        if r.tick > 0 {
            self.sum_target_err_m += r.target_err_m;
            self.sum_agent_err_m += r.agent_err_m;
            self.resamples += u32::from(r.resampled);
        }
    }

    pub fn summary(&self, method: Method, elapsed_ms: f64) -> MethodSummary {
        let n = self.rows.saturating_sub(1).max(1) as f64;
        MethodSummary {
            method,
            final_target_err_m: self.last.0,
            final_agent_err_m: self.last.1,
            mean_target_err_m: self.sum_target_err_m / n,
            mean_agent_err_m: self.sum_agent_err_m / n,
            resamples: self.resamples,
            elapsed_ms,
            emitters: self.per_emitter.as_ref().map_or_else(Vec::new, |p| {
                p.ids
                    .iter()
                    .zip(&p.acc)
                    .map(|(id, a)| EmitterErrors {
                        id: id.clone(),
                        final_err_m: a.last,
                        mean_err_m: a.sum / n,
                        mean_err_second_half_m: a.sum_second_half / a.second_half_rows.max(1) as f64,
                    })
                    .collect()
            }),
        }
    }
}

impl MethodSummary {
    /// The summary of a method's whole trace of `scenario`.
    pub fn of(scenario: &Scenario, method: Method, records: &[TickRecord], elapsed_ms: f64) -> Self {
        let mut acc = SummaryAcc::of(scenario);
        records.iter().for_each(|r| acc.add(r));
        acc.summary(method, elapsed_ms)
    }
}

/// What `summary.json` says about the swarm as a runtime (the `run` summary has none).
#[derive(Debug, Clone, Serialize)]
pub struct SwarmReport {
    pub run_id: String,
    pub external_agents: Vec<usize>,
    /// Agents that flew on other hosts, over Zenoh (absent when none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub remote_agents: Vec<usize>,
    pub sample_timeout_ms: f64,
    pub lost_agents: Vec<LostAgent>,
    /// Links refused because the remote agent index they claimed was held by another
    /// live link (absent when none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub refused_links: Vec<RefusedLink>,
    /// Restarts of the estimator or planner (absent when none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub restarts: Vec<Restart>,
    /// Per agent: ticks at which the filter had no sample of it.
    pub missing_samples: Vec<Missing>,
    /// Samples the estimator rejected, by reason.
    pub rejected_samples: std::collections::BTreeMap<&'static str, u32>,
    /// What `--foxglove` served (absent without it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live_view: Option<LiveReport>,
}

/// What the live view (`launch --foxglove`) served.
#[derive(Debug, Clone, Serialize)]
pub struct LiveReport {
    /// IP:PORT it listened on.
    pub address: String,
    /// Ticks whose messages went onto the channels.
    pub ticks_served: u32,
    /// Ticks not published because the publisher was behind (the newest waiting tick
    /// is published; every tick is still replayed).
    pub ticks_skipped: u32,
    /// Clients that subscribed to a channel.
    pub clients: usize,
    /// Ticks of messages the server queues per client before it drops the oldest
    /// (a slow or stuck client loses those; the SDK does not count them).
    pub client_backlog_ticks: usize,
}

/// An agent process that exited while the swarm ran (or a remote agent whose link
/// closed): the swarm carried on without it.
#[derive(Debug, Clone, Serialize)]
pub struct LostAgent {
    pub agent: usize,
    /// How the process ended, as the OS says (for a remote agent: its link closed).
    pub exit: String,
    /// The last tick whose row was written when the launcher noticed.
    pub noticed_after_tick: u32,
    /// A remote agent whose link came back: the last tick written then (absent when
    /// it did not come back).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rejoined_after_tick: Option<u32>,
}

/// A link refused by the ground station: it claimed remote agent `agent` while
/// another live link held that index (`runtime::remote::binding`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RefusedLink {
    pub agent: usize,
    /// Where the refused link came from, as Zenoh gives it (`tcp/10.0.0.7:41234`).
    pub address: String,
    /// Its Zenoh session id.
    pub zid: String,
    /// The open tick when it was refused: the last control the ground station relayed
    /// (0 before the first).
    pub tick: u32,
    /// The link that held the index then, and the tick it took it at.
    pub held_by: String,
    pub held_since_tick: u32,
}

/// Per agent, the ticks at which the filter had no sample of it, as ranges.
/// A restart of the estimator or the planner while the swarm ran.
#[derive(Debug, Clone, Serialize)]
pub struct Restart {
    pub role: String,
    /// How the process ended, as the OS says.
    pub exit: String,
    /// The last tick whose row was written when the launcher noticed.
    pub after_tick: u32,
    /// From noticing the exit to the new process's proven ready event (ms): its
    /// start, its node and ports, and its rebuild; `None` if it never joined.
    pub joined_ms: Option<f64>,
    /// From noticing the exit to the next row written (ms); `None` if no row came
    /// before the run ended.
    pub recovery_ms: Option<f64>,
}

#[derive(Debug, Default, Clone, Serialize)]
pub struct Missing {
    pub count: u32,
    /// `[first, last]` tick of each run of missing samples, at most [`MAX_RANGES`].
    pub ranges: Vec<[u32; 2]>,
}

/// The most ranges of missing ticks listed per agent (the count is always exact).
pub const MAX_RANGES: usize = 32;

impl Missing {
    /// Tick `tick` had no sample of the agent (ticks come in order).
    pub fn add(&mut self, tick: u32) {
        self.count += 1;
        let n = self.ranges.len();
        match self.ranges.last_mut() {
            Some(r) if r[1] + 1 == tick => r[1] = tick,
            _ if n < MAX_RANGES => self.ranges.push([tick, tick]),
            _ => {}
        }
    }
}
