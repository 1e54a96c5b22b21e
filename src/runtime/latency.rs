//! Latency measurement of the running swarm.
//!
//! Every process role keeps a [`Probe`]: the hop latency of each message it receives
//! (CLOCK_MONOTONIC now minus the message's `stamp_ns`) and its own compute time per
//! tick, in HDR histograms of nanoseconds (constant memory, however long the run). At
//! its end it writes them into the run's `latency/` directory as `<role>.<stage>.hdr`
//! (hdrhistogram's V2 format). The launcher splits each tick's period as the ticks
//! go, from what the wire carries ([`TickTiming`]: the estimates' stamps and update
//! times, the controls' planning times), and [`merge`]s everything into
//! `latency.json`.
//!
//! A stamp from the future (a clock the sender does not share) is counted, never
//! recorded and never a panic.

use crate::output;
use anyhow::{Context, Result, anyhow};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Nanoseconds of CLOCK_MONOTONIC: system-wide on Linux, so stamps taken in one process
/// can be compared in another (`std::time::Instant` reads the same clock but does not
/// expose its value).
pub fn mono_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    let s = u64::try_from(t.tv_sec).unwrap_or(0);
    let ns = u64::try_from(t.tv_nsec).unwrap_or(0);
    s.saturating_mul(1_000_000_000).saturating_add(ns)
}

/// A histogram of nanoseconds from 1 ns to 60 s with 3 significant digits (a longer
/// value is recorded as 60 s).
pub fn new_hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

/// What one process measures.
pub struct Probe {
    dir: Option<PathBuf>,
    role: String,
    hists: BTreeMap<&'static str, Histogram<u64>>,
    future_stamps: u64,
}

impl Probe {
    /// A probe that writes into `dir` at the end (nothing without a directory).
    pub fn new(dir: Option<&Path>, role: &str) -> Self {
        Self {
            dir: dir.map(Path::to_path_buf),
            role: role.to_string(),
            hists: BTreeMap::new(),
            future_stamps: 0,
        }
    }

    fn record(&mut self, stage: &'static str, ns: u64) {
        self.hists
            .entry(stage)
            .or_insert_with(new_hist)
            .saturating_record(ns);
    }

    /// A message of kind `hop` stamped `stamp_ns` arrived now.
    pub fn hop(&mut self, hop: &'static str, stamp_ns: u64) {
        match mono_ns().checked_sub(stamp_ns) {
            Some(d) => self.record(hop, d),
            None => self.future_stamps += 1,
        }
    }

    /// The compute stage `stage` of one tick took `d`.
    pub fn compute(&mut self, stage: &'static str, d: Duration) {
        self.record(stage, u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    }

    /// Writes the histograms into the directory, if any.
    pub fn write(&self) -> Result<()> {
        let Some(dir) = &self.dir else { return Ok(()) };
        std::fs::create_dir_all(dir).with_context(|| format!("failed to create {}", dir.display()))?;
        for (stage, h) in &self.hists {
            let mut buf = Vec::new();
            V2Serializer::new()
                .serialize(h, &mut buf)
                .map_err(|e| anyhow!("failed to serialize the {stage} histogram: {e:?}"))?;
            let path = dir.join(format!("{}.{stage}.hdr", self.role));
            std::fs::write(&path, buf).with_context(|| format!("failed to write {}", path.display()))?;
        }
        if self.future_stamps > 0 {
            tracing::warn!(
                "{}: {} messages carried a stamp from the future (not recorded)",
                self.role,
                self.future_stamps
            );
            output::write_file(
                dir,
                &format!("{}.future_stamps", self.role),
                &format!("{}\n", self.future_stamps),
            )?;
        }
        Ok(())
    }
}

/// The hops, who receives them, and the compute stages.
pub const HOPS: [&str; 3] = ["sample", "belief", "control"];

/// The hops of a run with remote agents (`runtime::remote::bridge`), on the ground
/// station's clock alone: `remote_round_trip`, from the bridge relaying the control
/// of tick t over Zenoh to the bridge receiving a remote agent's sample of t (two
/// Zenoh hops and the agent's step). (A remote agent's `sample` hop compares its
/// host's clock with the ground's: meaningful only when they share one.)
pub const REMOTE_HOPS: [&str; 1] = ["remote_round_trip"];
/// The compute stages: the two the method needs, and the runtime's own work inside
/// the overhead (the estimator's summary statistics and its belief send), and the
/// estimator's prediction ahead (the bank-independent `sin_cos` and `atan2` of the next
/// update, made from the belief it just sent while the planner plans on it, for a
/// belief of at most `AHEAD_MAX_BYTES`: off the tick's path unless it outlasts the
/// planning step and the agents' round trip). (The planner's finiteness check is part
/// of the planning step: it runs in planning's first pass over the belief; the filter
/// update writes belief t straight into its shared-memory loan, so there is no
/// preparation of it.)
pub const STAGES: [&str; 5] = [
    "filter_update",
    "planning_step",
    "estimates",
    "belief_publish",
    "filter_predict",
];

/// The launcher's split of each tick's period, as the estimates arrive: period(t) =
/// stamp(estimate t) − stamp(estimate t − 1), and overhead(t) = period(t) − the filter
/// update of t (`update_ns` of estimate t) − the planning step that chose the controls
/// of t (`plan_us` of control t).
pub struct TickTiming {
    pub period: Histogram<u64>,
    pub overhead: Histogram<u64>,
    /// Ticks without a control to pair with (a planner that skipped under realtime).
    pub unpaired: u64,
    last: Option<(u32, u64)>,
}

impl Default for TickTiming {
    fn default() -> Self {
        Self {
            period: new_hist(),
            overhead: new_hist(),
            unpaired: 0,
            last: None,
        }
    }
}

impl TickTiming {
    /// Estimate `tick`, stamped `stamp_ns`, took `update_ns` of filter update; the
    /// control of that tick reported `plan_us` of planning (none: no control came).
    pub fn add(&mut self, tick: u32, stamp_ns: u64, update_ns: u64, plan_us: Option<u32>) {
        if let Some((t0, s0)) = self.last
            && t0.checked_add(1) == Some(tick)
        {
            let p = stamp_ns.saturating_sub(s0);
            self.period.saturating_record(p);
            match plan_us {
                Some(us) => self
                    .overhead
                    .saturating_record(p.saturating_sub(update_ns.saturating_add(u64::from(us) * 1000))),
                None => self.unpaired += 1,
            }
        }
        self.last = Some((tick, stamp_ns));
    }
}

/// One histogram in microseconds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Stats {
    pub count: u64,
    pub min_us: f64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

impl Stats {
    pub fn of(h: &Histogram<u64>) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        if h.is_empty() {
            return Stats {
                count: 0,
                min_us: 0.0,
                p50_us: 0.0,
                p90_us: 0.0,
                p99_us: 0.0,
                p999_us: 0.0,
                max_us: 0.0,
            };
        }
        Stats {
            count: h.len(),
            min_us: us(h.min()),
            p50_us: us(h.value_at_quantile(0.5)),
            p90_us: us(h.value_at_quantile(0.9)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
        }
    }

    /// The percentile points of a plot: (1 / (1 − q), µs), max at 10⁴.
    pub fn curve(&self) -> [(f64, f64); 5] {
        [
            (0.0, self.p50_us),
            (1.0, self.p90_us),
            (2.0, self.p99_us),
            (3.0, self.p999_us),
            (4.0, self.max_us),
        ]
    }
}

/// `latency.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LatencyReport {
    pub clock: String,
    pub n_agents: usize,
    pub n_particles: usize,
    pub ticks: u32,
    /// Message hops (sample: agent → estimator, every agent; belief: estimator →
    /// planner; control: planner → agent, every agent), stamp to receipt.
    pub hops: BTreeMap<String, Stats>,
    /// The estimator's filter update and the planner's planning step, per tick.
    pub compute: BTreeMap<String, Stats>,
    /// `period`: between the stamps of consecutive estimate summaries (ticks 1..=T);
    /// `runtime_overhead`: per tick, period − filter update − planning step.
    pub tick: BTreeMap<String, Stats>,
    /// How `runtime_overhead` is computed.
    pub overhead_method: String,
    /// Messages whose stamp was later than their receipt (not in the histograms).
    pub future_stamps: u64,
    /// `bench latency` only: the in-process trial on the same scenario and seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_process: Option<InProcess>,
}

/// The in-process trial (`swarmloc run`'s loop) of the scenario the swarm ran, timed
/// tick by tick in the same invocation, and the swarm's tick period over it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct InProcess {
    /// Between the ends of consecutive ticks (plan, agents' step, filter update, trace
    /// row), ticks 1..=T.
    pub period: Stats,
    /// Swarm period p50 / in-process period p50.
    pub ratio_p50: f64,
    /// Swarm period p99 / in-process period p99.
    pub ratio_p99: f64,
}

impl InProcess {
    /// The comparison of the swarm's `r` with the in-process periods `period`.
    pub fn of(r: &LatencyReport, period: &Histogram<u64>) -> Self {
        let period = Stats::of(period);
        let swarm = &r.tick["period"];
        Self {
            ratio_p50: swarm.p50_us / period.p50_us,
            ratio_p99: swarm.p99_us / period.p99_us,
            period,
        }
    }
}

fn read_hist(path: &Path) -> Result<Histogram<u64>> {
    let bytes = std::fs::read(path).with_context(|| format!("failed to read {}", path.display()))?;
    Deserializer::new()
        .deserialize(&mut bytes.as_slice())
        .map_err(|e| anyhow!("{} is not a V2 histogram: {e:?}", path.display()))
}

/// Merges every `<role>.<stage>.hdr` of `dir` by stage (the agents' control hops into
/// one histogram), with the launcher's `timing`. A stage nobody recorded is an empty
/// entry.
pub fn merge(
    dir: &Path,
    n_agents: usize,
    n_particles: usize,
    ticks: u32,
    timing: &TickTiming,
) -> Result<LatencyReport> {
    let mut merged: BTreeMap<String, Histogram<u64>> = BTreeMap::new();
    let mut future_stamps = 0;
    let entries = std::fs::read_dir(dir).with_context(|| format!("failed to read {}", dir.display()))?;
    for e in entries {
        let path = e?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if let Some(stem) = name.strip_suffix(".hdr")
            && let Some((_, stage)) = stem.rsplit_once('.')
        {
            let h = read_hist(&path)?;
            merged
                .entry(stage.to_string())
                .or_insert_with(new_hist)
                .add(&h)
                .map_err(|e| anyhow!("failed to merge {}: {e:?}", path.display()))?;
        } else if name.ends_with(".future_stamps") {
            let text = std::fs::read_to_string(&path)?;
            future_stamps += text.trim().parse::<u64>().unwrap_or(0);
        }
    }
    let stats = |names: &[&str]| -> BTreeMap<String, Stats> {
        names
            .iter()
            .map(|n| {
                (
                    n.to_string(),
                    merged.get(*n).map_or_else(|| Stats::of(&new_hist()), Stats::of),
                )
            })
            .collect()
    };
    let mut hops = stats(&HOPS);
    // The remote link's hops, only in a run that had remote agents.
    for h in REMOTE_HOPS {
        if let Some(m) = merged.get(h) {
            hops.insert(h.to_string(), Stats::of(m));
        }
    }
    let compute = stats(&STAGES);

    // Tick t runs from the estimate of t − 1 to the estimate of t: the planning step on
    // belief t − 1, the agents' step and the filter update of t fall in it.
    let unpaired = timing.unpaired;
    let mut tick = BTreeMap::new();
    tick.insert("period".to_string(), Stats::of(&timing.period));
    tick.insert("runtime_overhead".to_string(), Stats::of(&timing.overhead));
    let mut overhead_method = "paired per tick: period(t) − filter_update(t) − planning_step(belief t − 1); \
         estimates and belief_publish are parts of it"
        .to_string();
    if unpaired > 0 {
        overhead_method.push_str(&format!(
            " ({unpaired} ticks could not be paired and are left out)"
        ));
    }
    Ok(LatencyReport {
        clock: "CLOCK_MONOTONIC".into(),
        n_agents,
        n_particles,
        ticks,
        hops,
        compute,
        tick,
        overhead_method,
        future_stamps,
        in_process: None,
    })
}

/// The launcher's end of a complete run: merges `<out>/latency/` into
/// `<out>/latency.json`.
pub fn write_json(
    out: &Path,
    scenario: &swarmloc_common::Scenario,
    timing: &TickTiming,
) -> Result<LatencyReport> {
    let r = merge(
        &out.join("latency"),
        scenario.n_agents(),
        scenario.filter().particles,
        scenario.ticks(),
        timing,
    )?;
    output::write_file(out, "latency.json", &serde_json::to_string_pretty(&r)?)?;
    Ok(r)
}

/// What `bench latency`'s in-process tick period includes (printed under its table).
pub const IN_PROCESS_REFERENCE: &str = "`swarmloc run`'s loop in one process, same scenario and seed: \
     the planning step, the agents' steps, the filter update (in place) and each tick's trace record \
     (the position estimates); not the PCRB (the swarm does not compute it), no IPC, no recorder";

/// The table `bench latency` prints.
pub fn table(r: &LatencyReport) -> String {
    let mut s = format!(
        "latency of {} agents, {} particles, {} ticks (µs; {})\n",
        r.n_agents, r.n_particles, r.ticks, r.clock
    );
    s.push_str(&format!(
        "{:<26} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "", "count", "min", "p50", "p90", "p99", "p99.9", "max"
    ));
    let rows = [
        ("hop sample (agent→est)", &r.hops, "sample"),
        ("hop belief (est→planner)", &r.hops, "belief"),
        ("hop control (planner→agent)", &r.hops, "control"),
        ("filter update", &r.compute, "filter_update"),
        ("planning step", &r.compute, "planning_step"),
        ("  est. summary statistics", &r.compute, "estimates"),
        ("  est. belief send", &r.compute, "belief_publish"),
        ("est. prediction ahead", &r.compute, "filter_predict"),
        ("tick period", &r.tick, "period"),
        ("runtime overhead", &r.tick, "runtime_overhead"),
    ];
    for (label, m, key) in rows {
        // A stage a run did not have (the prediction ahead of a large belief) is left out.
        if let Some(x) = m.get(key).filter(|x| x.count > 0 || key != "filter_predict") {
            s.push_str(&format!(
                "{label:<26} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
                x.count, x.min_us, x.p50_us, x.p90_us, x.p99_us, x.p999_us, x.max_us
            ));
        }
    }
    if let Some(x) = &r.in_process {
        let p = &x.period;
        s.push_str(&format!(
            "{:<26} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
            "in-process tick period", p.count, p.min_us, p.p50_us, p.p90_us, p.p99_us, p.p999_us, p.max_us
        ));
    }
    s.push_str(&format!("runtime overhead: {}\n", r.overhead_method));
    if let Some(x) = &r.in_process {
        s.push_str(&format!("in-process reference: {IN_PROCESS_REFERENCE}\n"));
        s.push_str(&format!(
            "swarm / in-process tick period: {:.3} at p50, {:.3} at p99\n",
            x.ratio_p50, x.ratio_p99
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stamp_from_the_future_is_counted_not_recorded() {
        let mut p = Probe::new(None, "x");
        p.hop("sample", u64::MAX);
        p.hop("sample", 0);
        assert_eq!(p.future_stamps, 1);
        assert_eq!(p.hists["sample"].len(), 1);
    }

    #[test]
    fn merge_sums_senders_and_pairs_stages_per_tick() {
        let d = tempfile::tempdir().unwrap();
        for (role, us) in [("agent-0", 10), ("agent-1", 20)] {
            let mut p = Probe::new(Some(d.path()), role);
            for _ in 0..3 {
                p.record("control", us * 1000);
            }
            p.write().unwrap();
        }
        let mut e = Probe::new(Some(d.path()), "estimator");
        for _ in 1..=3 {
            e.compute("filter_update", Duration::from_micros(100));
        }
        e.write().unwrap();
        // Ticks 500 µs apart, 100 µs of update and 200 µs of planning each: 200 µs of
        // overhead; tick 3 had no control.
        let mut timing = TickTiming::default();
        for t in 0..=3u32 {
            let plan = (t < 3).then_some(200);
            timing.add(t, 1_000_000 + u64::from(t) * 500_000, 100_000, plan);
        }
        let r = merge(d.path(), 2, 10, 3, &timing).unwrap();
        assert_eq!(r.hops["control"].count, 6);
        assert_eq!(r.hops["sample"].count, 0);
        assert_eq!(r.compute["filter_update"].count, 3);
        assert_eq!(r.tick["period"].count, 3);
        let o = &r.tick["runtime_overhead"];
        assert_eq!(o.count, 2);
        assert!((o.p50_us - 200.0).abs() < 1.0, "{o:?}");
        assert!(r.overhead_method.contains("1 ticks could not be paired"));
    }
}
