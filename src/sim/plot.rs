//! The study's figures, drawn with plotters from the CSV files alone, as PNG and SVG:
//! `target_error` and `agent_error` (one panel per noise level: mean line and Q1–Q3
//! band per method, as the paper's figures mc_target and mc_agent, and the method's
//! mean posterior Cramér–Rao bound as a dashed line where `errors.csv` has it) and `snapshots`
//! (the paper's figure 2P). `swarmloc plot DIR` redraws them.

use crate::args::InputError;
use crate::figure::{AXIS_LABELS, DrawResult, FONT, Scale, TickFormat, both_formats, labelled_line, legend};
use crate::output::Csv;
use crate::sim::report::{CurvePoint, read_errors};
use anyhow::{Context, Result};
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use swarmloc_common::Method;

fn color(m: Method) -> RGBColor {
    match m {
        Method::Proposed => RGBColor(31, 119, 180),
        Method::PfOnly => RGBColor(214, 39, 40),
        Method::Lookahead => RGBColor(44, 160, 44),
    }
}

/// Which error a curve figure shows.
#[derive(Debug, Clone, Copy)]
pub enum ErrorKind {
    Target,
    Agent,
}

impl ErrorKind {
    fn pick(self, p: &CurvePoint) -> [f64; 3] {
        match self {
            ErrorKind::Target => p.stats.target,
            ErrorKind::Agent => p.stats.agent,
        }
    }
    /// The mean posterior Cramér–Rao bound beside the error (NaN if the study had none).
    fn bound(self, p: &CurvePoint) -> f64 {
        match self {
            ErrorKind::Target => p.stats.pcrb[0],
            ErrorKind::Agent => p.stats.pcrb[1],
        }
    }
    fn title(self) -> &'static str {
        match self {
            ErrorKind::Target => "Target localization error (mean and Q1–Q3 across trials)",
            ErrorKind::Agent => "Agent localization error, mean over agents (mean and Q1–Q3 across trials)",
        }
    }
    fn axis(self) -> &'static str {
        match self {
            ErrorKind::Target => "target error [m]",
            ErrorKind::Agent => "agent error [m]",
        }
    }
}

fn draw_errors<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    points: &[CurvePoint],
    kind: ErrorKind,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled(kind.title(), (FONT, 26))?;
    // level (as bits, for ordering) -> method -> points
    let mut by_level: BTreeMap<u64, BTreeMap<&'static str, Vec<&CurvePoint>>> = BTreeMap::new();
    for p in points {
        by_level
            .entry(p.stats.noise.to_bits())
            .or_default()
            .entry(p.stats.method.name())
            .or_default()
            .push(p);
    }
    let mut levels: Vec<(f64, _)> = by_level
        .into_iter()
        .map(|(k, v)| (f64::from_bits(k), v))
        .collect();
    levels.sort_by(|a, b| a.0.total_cmp(&b.0));
    let cols = levels.len().clamp(1, 3);
    let rows = levels.len().div_ceil(cols).max(1);
    let panels = root.split_evenly((rows, cols));
    for ((noise, methods), panel) in levels.iter().zip(panels.iter()) {
        let t_max = methods
            .values()
            .flatten()
            .map(|p| p.tick)
            .max()
            .unwrap_or(1)
            .max(1);
        let y_max = methods
            .values()
            .flatten()
            .map(|p| kind.pick(p)[1].max(kind.pick(p)[2]))
            .fold(0.0, f64::max);
        // At least 0.1 m of range, so rounding-level errors (noise 0) draw as a flat zero.
        let y_max = (y_max * 1.08).max(0.1);
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("noise {noise} × P0"), (FONT, 20))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0f64..f64::from(t_max), 0f64..y_max)?;
        let (xf, yf) = (
            TickFormat::for_axis(chart.as_coord_spec().x_spec(), Scale::Linear),
            TickFormat::for_axis(chart.as_coord_spec().y_spec(), Scale::Linear),
        );
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .y_desc(kind.axis())
            .x_labels(AXIS_LABELS)
            .y_labels(AXIS_LABELS)
            .x_label_formatter(&|v| xf.label(*v))
            .y_label_formatter(&|v| yf.label(*v))
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (name, pts) in methods {
            let m: Method = name.parse().map_err(|e: String| e)?;
            let c = color(m);
            let mut band: Vec<(f64, f64)> =
                pts.iter().map(|p| (f64::from(p.tick), kind.pick(p)[0])).collect();
            band.extend(pts.iter().rev().map(|p| (f64::from(p.tick), kind.pick(p)[2])));
            chart
                .draw_series(std::iter::once(Polygon::new(band, c.mix(0.2).filled())))?
                .label(format!("{name} Q1–Q3"))
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 18, y + 5)], c.mix(0.2).filled()));
            let mean = pts.iter().map(|p| (f64::from(p.tick), kind.pick(p)[1])).collect();
            labelled_line(&mut chart, mean, c.to_rgba(), 2, format!("{name} mean"), false)?;
            let bound: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (f64::from(p.tick), kind.bound(p)))
                .filter(|p| p.1.is_finite())
                .collect();
            if !bound.is_empty() {
                let style = c.stroke_width(1);
                chart
                    .draw_series(DashedLineSeries::new(bound, 6, 4, style))?
                    .label(format!("{name} PCRB"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 6, y)], style));
            }
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight, 14)?;
    }
    root.present()?;
    Ok(())
}

type Xy = (f64, f64);
/// (method name, tick or agent index).
type Key<T> = (String, T);
/// An estimated position and its covariance (xx, xy, yy).
type Ellipse = (Xy, f64, f64, f64);

/// The snapshot data read back from the `snapshot_*.csv` files.
struct SnapshotData {
    /// (method, tick) -> particles (x, y)
    particles: BTreeMap<Key<u32>, Vec<Xy>>,
    /// (method, agent) -> [(tick, true, est)]
    agents: BTreeMap<Key<usize>, Vec<(u32, Xy, Xy)>>,
    /// (method, tick) -> [(est, cov_xx, cov_xy, cov_yy)]
    ellipses: BTreeMap<Key<u32>, Vec<Ellipse>>,
    /// (method, tick) -> (true, est)
    target: BTreeMap<Key<u32>, (Xy, Xy)>,
    /// (noise level, seed) of the trial.
    trial: Option<(f64, u64)>,
}

fn read_snapshots(dir: &Path) -> Result<SnapshotData> {
    let mut d = SnapshotData {
        particles: BTreeMap::new(),
        agents: BTreeMap::new(),
        ellipses: BTreeMap::new(),
        target: BTreeMap::new(),
        trial: None,
    };
    let p = Csv::read(&dir.join("snapshot_particles.csv"))?;
    let (m, t, x, y) = (p.col("method")?, p.col("tick")?, p.col("x")?, p.col("y")?);
    for r in 0..p.rows.len() {
        d.particles
            .entry((p.rows[r][m].clone(), p.f64(r, t)? as u32))
            .or_default()
            .push((p.f64(r, x)?, p.f64(r, y)?));
    }
    let a = Csv::read(&dir.join("snapshot_agents.csv"))?;
    let c: Vec<usize> = ["method", "tick", "agent", "true_x", "true_y", "est_x", "est_y"]
        .iter()
        .map(|n| a.col(n))
        .collect::<Result<_>>()?;
    for r in 0..a.rows.len() {
        let v = |i: usize| a.f64(r, c[i]);
        d.agents
            .entry((a.rows[r][c[0]].clone(), v(2)? as usize))
            .or_default()
            .push((v(1)? as u32, (v(3)?, v(4)?), (v(5)?, v(6)?)));
    }
    let e = Csv::read(&dir.join("snapshot_ellipses.csv"))?;
    let c: Vec<usize> = ["method", "tick", "est_x", "est_y", "cov_xx", "cov_xy", "cov_yy"]
        .iter()
        .map(|n| e.col(n))
        .collect::<Result<_>>()?;
    for r in 0..e.rows.len() {
        let v = |i: usize| e.f64(r, c[i]);
        d.ellipses
            .entry((e.rows[r][c[0]].clone(), v(1)? as u32))
            .or_default()
            .push(((v(2)?, v(3)?), v(4)?, v(5)?, v(6)?));
    }
    let g = Csv::read(&dir.join("snapshot_target.csv"))?;
    let c: Vec<usize> = ["method", "tick", "true_x", "true_y", "est_x", "est_y"]
        .iter()
        .map(|n| g.col(n))
        .collect::<Result<_>>()?;
    let (noise, seed) = (g.col("noise")?, g.col("seed")?);
    for r in 0..g.rows.len() {
        let v = |i: usize| g.f64(r, c[i]);
        d.target.insert(
            (g.rows[r][c[0]].clone(), v(1)? as u32),
            ((v(2)?, v(3)?), (v(4)?, v(5)?)),
        );
        d.trial = Some((g.f64(r, noise)?, g.f64(r, seed)? as u64));
    }
    Ok(d)
}

/// Points of the 2σ ellipse of a 2×2 covariance around `c`.
fn ellipse(c: (f64, f64), xx: f64, xy: f64, yy: f64) -> Vec<(f64, f64)> {
    let mean = 0.5 * (xx + yy);
    let half = (0.25 * (xx - yy).powi(2) + xy * xy).sqrt();
    let (l1, l2) = ((mean + half).max(0.0), (mean - half).max(0.0));
    let angle = 0.5 * (2.0 * xy).atan2(xx - yy);
    let (s, co) = angle.sin_cos();
    (0..=64)
        .map(|k| {
            let t = std::f64::consts::TAU * f64::from(k) / 64.0;
            let (a, b) = (2.0 * l1.sqrt() * t.cos(), 2.0 * l2.sqrt() * t.sin());
            (c.0 + a * co - b * s, c.1 + a * s + b * co)
        })
        .collect()
}

fn draw_snapshots<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, d: &SnapshotData) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    // The paper's two methods, one row each; a study of neither (`--methods
    // lookahead`) gets a row per method it ran.
    let mut methods: Vec<String> = ["pf-only", "proposed"]
        .iter()
        .map(|s| s.to_string())
        .filter(|m| d.particles.keys().any(|k| &k.0 == m))
        .collect();
    if methods.is_empty() {
        methods = d.particles.keys().map(|k| k.0.clone()).collect();
        methods.sort_unstable();
        methods.dedup();
    }
    let rows = match methods.as_slice() {
        [a, b] if a == "pf-only" && b == "proposed" => "top: PF-only, bottom: proposed".to_string(),
        [a] if a == "pf-only" => "PF-only".to_string(),
        _ => methods.join(", "),
    };
    let title = match d.trial {
        Some((noise, seed)) => format!("Snapshots of one trial, noise {noise} × P0, seed {seed} ({rows})"),
        None => format!("Snapshots of one trial ({rows})"),
    };
    let root = root.titled(&title, (FONT, 26))?;
    let (height, width) = (root.dim_in_pixel().1, root.dim_in_pixel().0);
    let (root, strip) = root.split_vertically(height - 40);
    draw_snapshot_legend(&strip, width)?;
    let mut ticks: Vec<u32> = d.particles.keys().map(|k| k.1).collect();
    ticks.sort_unstable();
    ticks.dedup();
    if ticks.is_empty() || methods.is_empty() {
        return Err("no snapshot data".into());
    }
    // One square extent for every panel: everything drawn, plus a margin.
    let xs = d
        .particles
        .values()
        .flatten()
        .map(|p| p.0)
        .chain(d.agents.values().flatten().flat_map(|a| [a.1.0, a.2.0]));
    let ys = d
        .particles
        .values()
        .flatten()
        .map(|p| p.1)
        .chain(d.agents.values().flatten().flat_map(|a| [a.1.1, a.2.1]));
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let (y0, y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let half = 0.5 * (x1 - x0).max(y1 - y0) + 2.0;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let panels = root.split_evenly((methods.len(), ticks.len()));
    for (r, method) in methods.iter().enumerate() {
        for (c, &tick) in ticks.iter().enumerate() {
            let panel = &panels[r * ticks.len() + c];
            let mut chart = ChartBuilder::on(panel)
                .caption(format!("{method}, t = {tick} s"), (FONT, 20))
                .margin(8)
                .x_label_area_size(35)
                .y_label_area_size(45)
                .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)?;
            let (xf, yf) = (
                TickFormat::for_axis(chart.as_coord_spec().x_spec(), Scale::Linear),
                TickFormat::for_axis(chart.as_coord_spec().y_spec(), Scale::Linear),
            );
            chart
                .configure_mesh()
                .x_desc("x [m]")
                .y_desc("y [m]")
                .x_labels(AXIS_LABELS)
                .y_labels(AXIS_LABELS)
                .x_label_formatter(&|v| xf.label(*v))
                .y_label_formatter(&|v| yf.label(*v))
                .label_style((FONT, 13))
                .axis_desc_style((FONT, 14))
                .light_line_style(RGBColor(240, 240, 240))
                .draw()?;
            if let Some(ps) = d.particles.get(&(method.clone(), tick)) {
                let blue = RGBColor(70, 110, 230).mix(0.5).filled();
                chart.draw_series(ps.iter().map(|&p| Circle::new(p, 1, blue)))?;
            }
            let n_agents = d.agents.keys().filter(|k| &k.0 == method).count();
            for i in 0..n_agents {
                let Some(path) = d.agents.get(&(method.clone(), i)) else {
                    continue;
                };
                let upto: Vec<_> = path.iter().filter(|a| a.0 <= tick).collect();
                let dashed = BLACK.mix(0.6).stroke_width(1);
                chart.draw_series(DashedLineSeries::new(upto.iter().map(|a| a.1), 4, 3, dashed))?;
                if let Some(now) = upto.last() {
                    chart.draw_series(std::iter::once(TriangleMarker::new(now.1, 7, BLACK.filled())))?;
                }
            }
            if let Some(es) = d.ellipses.get(&(method.clone(), tick)) {
                let orange = RGBColor(230, 120, 0);
                for &(m, xx, xy, yy) in es {
                    chart.draw_series(std::iter::once(TriangleMarker::new(m, 7, orange.stroke_width(2))))?;
                    if method == "proposed" {
                        let ring = PathElement::new(ellipse(m, xx, xy, yy), orange.stroke_width(1));
                        chart.draw_series(std::iter::once(ring))?;
                    }
                }
            }
            if let Some(&(truth, est)) = d.target.get(&(method.clone(), tick)) {
                let square = Rectangle::new([(-5, -5), (5, 5)], RGBColor(220, 20, 20).filled());
                chart.draw_series(std::iter::once(EmptyElement::at(truth) + square))?;
                chart.draw_series(std::iter::once(Cross::new(
                    est,
                    7,
                    RGBColor(0, 150, 0).stroke_width(3),
                )))?;
            }
        }
    }
    root.present()?;
    Ok(())
}

/// The snapshot legend, in a strip under the panels so it never hides data.
fn draw_snapshot_legend<DB: DrawingBackend>(strip: &DrawingArea<DB, Shift>, width: u32) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let items: [&str; 7] = [
        "particles",
        "true trajectory",
        "true agent",
        "estimated agent (PF-only: dead reckoning)",
        "2σ ellipse (proposed)",
        "true target",
        "target estimate",
    ];
    let font = (FONT, 14).into_font();
    let widths: Vec<i32> = items
        .iter()
        .map(|l| font.box_size(l).map_or(8 * l.len() as i32, |(w, _)| w as i32))
        .collect();
    // Items spread evenly over the strip, each as wide as its text plus its marker.
    let used: i32 = widths.iter().map(|w| w + 24).sum();
    let gap = ((i32::try_from(width).unwrap_or(1500) - 40 - used) / (items.len() as i32 - 1)).max(10);
    let y = 20;
    let text = font.color(&BLACK);
    let mut x = 20;
    for (n, label) in items.iter().enumerate() {
        if n > 0 {
            x += widths[n - 1] + 24 + gap;
        }
        let orange = RGBColor(230, 120, 0);
        match n {
            0 => strip.draw(&Circle::new((x + 8, y), 3, RGBColor(70, 110, 230).filled()))?,
            1 => strip.draw(&PathElement::new(vec![(x, y), (x + 18, y)], BLACK.mix(0.6)))?,
            2 => strip.draw(&TriangleMarker::new((x + 8, y), 7, BLACK.filled()))?,
            3 => strip.draw(&TriangleMarker::new((x + 8, y), 7, orange.stroke_width(2)))?,
            4 => strip.draw(&Circle::new((x + 8, y), 7, orange.stroke_width(1)))?,
            5 => strip.draw(&Rectangle::new(
                [(x + 3, y - 5), (x + 13, y + 5)],
                RGBColor(220, 20, 20).filled(),
            ))?,
            _ => strip.draw(&Cross::new((x + 8, y), 6, RGBColor(0, 150, 0).stroke_width(3)))?,
        }
        strip.draw(&Text::new(*label, (x + 24, y - 8), text.clone()))?;
    }
    Ok(())
}

/// Draws every figure of a study directory from its CSV files.
pub fn plot_dir(dir: &Path) -> Result<Vec<String>> {
    let points = read_errors(&dir.join("errors.csv"))?;
    let mut written = Vec::new();
    for (kind, stem) in [
        (ErrorKind::Target, "target_error"),
        (ErrorKind::Agent, "agent_error"),
    ] {
        both_formats(
            dir,
            stem,
            (1500, 950),
            |r| draw_errors(r, &points, kind),
            |r| draw_errors(r, &points, kind),
        )
        .with_context(|| format!("failed to draw {stem}"))?;
        written.push(stem.to_string());
    }
    if dir.join("snapshot_particles.csv").exists() {
        let d = read_snapshots(dir)?;
        both_formats(
            dir,
            "snapshots",
            (1500, 1000),
            |r| draw_snapshots(r, &d),
            |r| draw_snapshots(r, &d),
        )
        .context("failed to draw snapshots")?;
        written.push("snapshots".to_string());
    }
    Ok(written)
}

#[derive(Debug, Clone, Args)]
pub struct PlotArgs {
    /// A directory written by `swarmloc montecarlo`.
    pub dir: PathBuf,
}

/// `swarmloc plot DIR`: redraws a study's figures from its CSV files.
pub fn run(args: &PlotArgs) -> Result<()> {
    if !args.dir.join("errors.csv").exists() {
        return Err(InputError(format!(
            "{} has no errors.csv (is it a montecarlo directory?)",
            args.dir.display()
        ))
        .into());
    }
    for stem in plot_dir(&args.dir)? {
        println!("{}", args.dir.join(format!("{stem}.png")).display());
        println!("{}", args.dir.join(format!("{stem}.svg")).display());
    }
    Ok(())
}
