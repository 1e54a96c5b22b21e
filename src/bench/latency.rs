//! `swarmloc bench latency`: launches a swarm (`swarmloc launch --pace asap`, started
//! from `current_exe()`, so it is the launch code path itself), then runs the
//! in-process trial (`swarmloc run`'s loop) of the same scenario and seed, timing its
//! ticks, adds the comparison to the `latency.json` the launcher wrote, prints its
//! per-hop and per-stage table with the ratio of the tick periods, and draws
//! `latency.png`/`.svg`: the percentiles of each hop and stage on log axes.

use crate::args::{InputError, ScenarioBaseArgs};
use crate::figure::{AXIS_LABELS, DrawResult, FONT, Scale, TickFormat, both_formats, labelled_line, legend};
use crate::output;
use crate::runtime::latency::{self, InProcess, LatencyReport, Stats, new_hist};
use crate::sim::trial::{Bound, Observer, World, run_method_into};
use anyhow::{Context, Result, bail};
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;
use swarmloc_common::{BeliefView, Method, Scenario};

#[derive(Debug, Clone, Args)]
pub struct LatencyArgs {
    #[arg(long, default_value_t = 4)]
    pub agents: usize,
    #[arg(long, default_value_t = 2000)]
    pub particles: usize,
    #[arg(long, default_value_t = 5000)]
    pub ticks: u32,
    /// Every process polls instead of blocking (burns the cores).
    #[arg(long)]
    pub spin: bool,
    /// Every process spins on its waitset for a learned time before it blocks
    /// (`launch --adaptive-wait`).
    #[arg(long)]
    pub adaptive_wait: bool,
    /// Print the JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Pin the estimator, planner and agents to CPU N (`launch --pin-roles`).
    #[arg(long, value_name = "N")]
    pub pin_roles: Option<usize>,
    /// Output directory (default: runs/bench-latency-<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `bench latency`'s options, validated: the scenario both sides run, checked before
/// the swarm starts, and the `launch` command line built from it in one place.
pub struct LatencyConfig {
    scenario: Scenario,
    out: PathBuf,
    spin: bool,
    adaptive_wait: bool,
    pin_roles: Option<usize>,
    json: bool,
}

impl LatencyConfig {
    /// Validates `args` once: positive counts and a scenario that validates.
    pub fn from_args(args: &LatencyArgs) -> Result<Self> {
        if args.agents == 0 || args.particles == 0 || args.ticks == 0 {
            return Err(InputError("`--agents`, `--particles` and `--ticks` must be > 0".into()).into());
        }
        // The default scenario with these counts, its seed, the proposed method: what
        // `launch` runs by default.
        let scenario = ScenarioBaseArgs {
            particles: Some(args.particles),
            agents: Some(args.agents),
            ticks: Some(args.ticks),
            ..ScenarioBaseArgs::default()
        }
        .load_with_noise(None)?;
        Ok(Self {
            scenario,
            out: args
                .out
                .clone()
                .unwrap_or_else(|| output::fresh_run_dir(Path::new("runs"), "bench-latency-")),
            spin: args.spin,
            adaptive_wait: args.adaptive_wait,
            pin_roles: args.pin_roles,
            json: args.json,
        })
    }

    /// The `swarmloc launch` that runs this scenario as a swarm.
    fn launch_command(&self) -> Result<Command> {
        let exe = std::env::current_exe().context("cannot find the swarmloc executable")?;
        let s = &self.scenario;
        let mut cmd = Command::new(exe);
        cmd.args(["launch", "--pace", "asap", "--out"])
            .arg(&self.out)
            .args(["--agents", &s.n_agents().to_string()])
            .args(["--particles", &s.filter().particles.to_string()])
            .args(["--ticks", &s.ticks().to_string()]);
        if self.spin {
            cmd.arg("--spin");
        }
        if self.adaptive_wait {
            cmd.arg("--adaptive-wait");
        }
        if let Some(cpu) = self.pin_roles {
            cmd.args(["--pin-roles", &cpu.to_string()]);
        }
        Ok(cmd)
    }
}

pub fn run(cfg: &LatencyConfig) -> Result<()> {
    let out = &cfg.out;
    let mut cmd = cfg.launch_command()?;
    let launched = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .output()
        .context("failed to start `swarmloc launch`")?;
    if !launched.status.success() {
        // Bad input to launch is bad input to this command.
        if launched.status.code() == Some(2) {
            return Err(InputError("`swarmloc launch` rejected the settings (see above)".into()).into());
        }
        bail!("`swarmloc launch` failed ({})", launched.status);
    }
    let path = out.join("latency.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("failed to read {}", path.display()))?;
    let mut report: LatencyReport =
        serde_json::from_str(&text).with_context(|| format!("bad {}", path.display()))?;
    report.in_process = Some(in_process(&cfg.scenario, &report));
    let text = serde_json::to_string_pretty(&report)?;
    output::write_file(out, "latency.json", &text)?;
    plot_latency(out, &report).context("failed to draw latency.png")?;
    if cfg.json {
        println!("{text}");
    } else {
        print!("{}", String::from_utf8_lossy(&launched.stdout));
        print!("{}", latency::table(&report));
        println!("output: {}", out.display());
    }
    Ok(())
}

/// Times each tick of the in-process trial: from the end of one to the end of the next.
struct TickClock {
    last: Option<Instant>,
    period: hdrhistogram::Histogram<u64>,
}

impl Observer for TickClock {
    fn observe(&mut self, _: u32, _: &BeliefView<'_>, _: &World<'_>) {
        let now = Instant::now();
        if let Some(last) = self.last {
            let ns = u64::try_from((now - last).as_nanos()).unwrap_or(u64::MAX);
            self.period.saturating_record(ns);
        }
        self.last = Some(now);
    }
}

/// The in-process trial of the scenario `launch` ran (the default scenario with these
/// counts, its seed, the proposed method, which `launch` runs by default): `swarmloc
/// run`'s loop, the PCRB left out (the swarm does not compute it), so the two compare
/// like with like ([`latency::IN_PROCESS_REFERENCE`]).
fn in_process(scenario: &Scenario, swarm: &LatencyReport) -> InProcess {
    let mut clock = TickClock {
        last: None,
        period: new_hist(),
    };
    // Its rows are not kept: a long reference holds no more than a short one.
    run_method_into(scenario, Method::Proposed, &mut clock, Bound::Skipped, &mut ());
    InProcess::of(swarm, &clock.period)
}

/// The curves of the latency figure: every hop and stage of `r` that has samples, with
/// its label and colour.
fn latency_series(r: &LatencyReport) -> Vec<(String, &Stats, RGBColor)> {
    [
        (
            "hop sample (agent → estimator)",
            &r.hops,
            "sample",
            RGBColor(31, 119, 180),
        ),
        (
            "hop belief (estimator → planner)",
            &r.hops,
            "belief",
            RGBColor(214, 39, 40),
        ),
        (
            "hop control (planner → agent)",
            &r.hops,
            "control",
            RGBColor(44, 160, 44),
        ),
        (
            "filter update",
            &r.compute,
            "filter_update",
            RGBColor(148, 103, 189),
        ),
        (
            "planning step",
            &r.compute,
            "planning_step",
            RGBColor(140, 86, 75),
        ),
        (
            "runtime overhead per tick",
            &r.tick,
            "runtime_overhead",
            RGBColor(255, 127, 14),
        ),
        ("tick period", &r.tick, "period", RGBColor(80, 80, 80)),
    ]
    .into_iter()
    .filter_map(|(l, m, k, c)| m.get(k).filter(|s| s.count > 0).map(|s| (l.to_string(), s, c)))
    .collect()
}

fn draw_latency<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, r: &LatencyReport) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let series = latency_series(r);
    let ys = series.iter().flat_map(|(_, s, _)| s.curve().map(|p| p.1));
    let (y0, y1) = ys.fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let (y0, y1) = if y0.is_finite() {
        (y0.max(0.01), y1.max(0.02))
    } else {
        (0.01, 1.0)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "Latency percentiles: {} agents, {} particles, {} ticks",
                r.n_agents, r.n_particles, r.ticks
            ),
            (FONT, 24),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        // One column per percentile (evenly spaced: the tail is what matters).
        .build_cartesian_2d(-0.25..4.25, (y0 / 1.5..y1 * 1.5).log_scale())?;
    let yf = TickFormat::for_axis(chart.as_coord_spec().y_spec(), Scale::Log);
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency [µs]")
        .x_labels(5)
        .x_label_formatter(&|v: &f64| {
            let names = ["p50", "p90", "p99", "p99.9", "max"];
            let k = v.round();
            if (v - k).abs() < 1e-6 && (0.0..=4.0).contains(&k) {
                names[k as usize].to_string()
            } else {
                String::new()
            }
        })
        .y_labels(AXIS_LABELS)
        .y_label_formatter(&|v| yf.label(*v))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()?;
    for (label, s, c) in series {
        labelled_line(&mut chart, s.curve().to_vec(), c.to_rgba(), 2, label, true)?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft, 15)?;
    root.present()?;
    Ok(())
}

/// `latency.png` and `latency.svg`.
pub fn plot_latency(dir: &Path, r: &LatencyReport) -> Result<()> {
    both_formats(
        dir,
        "latency",
        (1200, 800),
        |a| draw_latency(a, r),
        |a| draw_latency(a, r),
    )
}
