//! The study's figures, drawn with plotters from the CSV files alone, as PNG and SVG:
//! `target_error` and `agent_error` (the paper's figures mc_target and mc_agent) and
//! `snapshots` (the paper's figure 2P). `swarmloc plot DIR` redraws them.
//!
//! The error figures give every noise level two panels: above, the whole run; below,
//! its steady state, the last 60 % of the ticks. Each draws, per method, the mean line,
//! the Q1–Q3 band across trials and, where `errors.csv` has it, the method's mean
//! posterior Cramér–Rao bound dashed. One legend for the whole figure sits in a strip
//! under the title, outside every panel, so no legend hides a curve.
//!
//! The steady-state panel is linear from zero, its top fitted to what it draws (a band
//! counted only up to 1.5× the highest mean or bound, and cut there): the first ticks'
//! 10–20 m no longer set the scale, and from zero a ratio (0.8× the proposed method,
//! 1.5× the bound) reads as a ratio of heights. A log axis was not chosen: at noise 0 the agents' errors are at
//! rounding level (1e-13 m) and their bound is 0, which a log axis shows only above an
//! arbitrary floor, and plotters' log ticks label no value inside a range of less than a
//! decade that holds no power of ten (0.3–0.9 m, say).

use crate::args::InputError;
use crate::figure::{AXIS_LABELS, DrawResult, FONT, Scale, TickFormat, both_formats};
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

/// The share of the ticks, counted from the end, that the steady-state panel shows.
const STEADY_SHARE: f64 = 0.6;
/// The least range of the whole-run panel's y axis, so that rounding-level errors
/// (noise 0) draw as a flat zero.
const MIN_RANGE_M: f64 = 0.1;
/// The least range of the steady-state panel's y axis.
const MIN_STEADY_RANGE_M: f64 = 0.01;
/// The error figures' width, the height of a row of levels (both panels) and of the
/// title and legend above them.
const ERROR_FIGURE_WIDTH: u32 = 1500;
const ERROR_ROW_HEIGHT: u32 = 700;
const ERROR_HEADER_HEIGHT: u32 = 90;
const LEGEND_STRIP_HEIGHT: u32 = 40;

/// One noise level's curves: per method (in [`Method::ALL`]'s order), its points by tick.
type Level<'a> = (f64, Vec<(Method, Vec<&'a CurvePoint>)>);

fn levels(points: &[CurvePoint]) -> Vec<Level<'_>> {
    // level (as bits, for grouping) -> points
    let mut by_level: BTreeMap<u64, Vec<&CurvePoint>> = BTreeMap::new();
    for p in points {
        by_level.entry(p.stats.noise.to_bits()).or_default().push(p);
    }
    let mut levels: Vec<Level> = by_level
        .into_iter()
        .map(|(bits, pts)| {
            let methods = Method::ALL
                .iter()
                .map(|&m| {
                    let mut of_m: Vec<&CurvePoint> =
                        pts.iter().copied().filter(|p| p.stats.method == m).collect();
                    of_m.sort_by_key(|p| p.tick);
                    (m, of_m)
                })
                .filter(|(_, of_m)| !of_m.is_empty())
                .collect();
            (f64::from_bits(bits), methods)
        })
        .collect();
    levels.sort_by(|a, b| a.0.total_cmp(&b.0));
    levels
}

/// (rows, columns) of levels: three to a row.
fn grid(n_levels: usize) -> (usize, usize) {
    let cols = n_levels.clamp(1, 3);
    (n_levels.div_ceil(cols).max(1), cols)
}

/// The size of an error figure of `points`: each row of levels gets its two panels.
fn error_figure_size(points: &[CurvePoint]) -> (u32, u32) {
    let rows = grid(levels(points).len()).0 as u32;
    (ERROR_FIGURE_WIDTH, ERROR_HEADER_HEIGHT + rows * ERROR_ROW_HEIGHT)
}

/// The first tick of the steady-state window of a run whose last tick is `t_max`.
fn steady_start(t_max: u32) -> u32 {
    (f64::from(t_max) * (1.0 - STEADY_SHARE)).round() as u32
}

/// How far above the highest mean or bound of the steady-state window a band may reach
/// before the panel cuts it, so one wide band cannot flatten every mean.
const BAND_HEADROOM: f64 = 1.5;

/// The top of the steady-state panel's y axis: the highest mean, bound or Q3 from tick
/// `t0` on (a Q3 counted up to [`BAND_HEADROOM`] × the highest mean or bound), with a
/// margin.
fn steady_top(methods: &[(Method, Vec<&CurvePoint>)], kind: ErrorKind, t0: u32) -> f64 {
    let window = || {
        methods
            .iter()
            .flat_map(|(_, pts)| pts.iter().filter(|p| p.tick >= t0))
    };
    let highest =
        |values: &mut dyn Iterator<Item = f64>| values.filter(|v| v.is_finite()).fold(0.0, f64::max);
    let lines = highest(&mut window().flat_map(|p| [kind.pick(p)[1], kind.bound(p)]));
    let q3 = highest(&mut window().map(|p| kind.pick(p)[2]));
    (lines.max(q3.min(BAND_HEADROOM * lines)) * 1.08).max(MIN_STEADY_RANGE_M)
}

/// Where the segment a→b crosses the line y = `top`.
fn crossing(a: Xy, b: Xy, top: f64) -> Xy {
    let s = (top - a.1) / (b.1 - a.1);
    (a.0 + s * (b.0 - a.0), top)
}

/// The polygon `poly` cut to y ≤ `top` (Sutherland–Hodgman against one edge): plotters
/// draws past its plotting area, over the axes and the caption, if nothing cuts.
fn clip_polygon(poly: &[Xy], top: f64) -> Vec<Xy> {
    let mut out = Vec::with_capacity(poly.len());
    for (i, &b) in poly.iter().enumerate() {
        let a = poly[(i + poly.len() - 1) % poly.len()];
        match (a.1 <= top, b.1 <= top) {
            (true, true) => out.push(b),
            (true, false) => out.push(crossing(a, b, top)),
            (false, true) => out.extend([crossing(a, b, top), b]),
            (false, false) => {}
        }
    }
    out
}

/// The polyline `line` cut to y ≤ `top`: the runs of it under that line.
fn clip_line(line: &[Xy], top: f64) -> Vec<Vec<Xy>> {
    let mut runs = Vec::new();
    let mut run = Vec::new();
    for (i, &b) in line.iter().enumerate() {
        let inside = b.1 <= top;
        if i > 0 && (line[i - 1].1 <= top) != inside {
            run.push(crossing(line[i - 1], b, top));
        }
        if inside {
            run.push(b);
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        runs.push(run);
    }
    runs
}

/// The dash pattern of a bound: 6 px drawn, 4 px left out.
const DASH: (u32, u32) = (6, 4);

/// One panel: every method's band, bound and mean from tick `t0` to `t_max`, on a y axis
/// from 0 to `y_top` that cuts whatever passes it.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    kind: ErrorKind,
    methods: &[(Method, Vec<&CurvePoint>)],
    (t0, t_max): (u32, u32),
    y_top: f64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 19))
        .margin(8)
        .margin_right(16)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(f64::from(t0)..f64::from(t_max), 0f64..y_top)?;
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
    fn window<'a>(pts: &[&'a CurvePoint], t0: u32) -> Vec<&'a CurvePoint> {
        pts.iter().copied().filter(|p| p.tick >= t0).collect()
    }
    let curve = |pts: &[&CurvePoint], value: &dyn Fn(&CurvePoint) -> f64| -> Vec<Xy> {
        pts.iter()
            .map(|p| (f64::from(p.tick), value(p)))
            .filter(|p| p.1.is_finite())
            .collect()
    };
    let methods: Vec<(Method, Vec<&CurvePoint>)> =
        methods.iter().map(|(m, pts)| (*m, window(pts, t0))).collect();
    // Bands first, then bounds, then means, so no band covers another method's line.
    for (m, pts) in &methods {
        let mut band = curve(pts, &|p| kind.pick(p)[0]);
        band.extend(curve(pts, &|p| kind.pick(p)[2]).into_iter().rev());
        let band = clip_polygon(&band, y_top);
        if band.len() >= 3 {
            chart.draw_series(std::iter::once(Polygon::new(band, color(*m).mix(0.2).filled())))?;
        }
    }
    for (m, pts) in &methods {
        for run in clip_line(&curve(pts, &|p| kind.bound(p)), y_top) {
            let style = color(*m).stroke_width(1);
            chart.draw_series(DashedLineSeries::new(run, DASH.0, DASH.1, style))?;
        }
    }
    for (m, pts) in &methods {
        for run in clip_line(&curve(pts, &|p| kind.pick(p)[1]), y_top) {
            chart.draw_series(LineSeries::new(run, color(*m).stroke_width(2)))?;
        }
    }
    Ok(())
}

/// The error figures' one legend, in a strip above the panels: per method its name,
/// then a sample and a word for its mean, its Q1–Q3 band and (when `bound`) its PCRB.
fn draw_error_legend<DB: DrawingBackend>(
    strip: &DrawingArea<DB, Shift>,
    width: u32,
    entries: &[(Method, bool)],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    const SAMPLE: i32 = 24;
    const GAP: i32 = 8;
    const ITEM_GAP: i32 = 18;
    const GROUP_GAP: i32 = 56;
    let font = (FONT, 15).into_font();
    let text_width = |s: &str| font.box_size(s).map_or(8 * s.len() as i32, |(w, _)| w as i32);
    let items = |bound: bool| -> Vec<&'static str> {
        if bound {
            vec!["mean", "Q1–Q3", "PCRB"]
        } else {
            vec!["mean", "Q1–Q3"]
        }
    };
    let group_width = |(m, bound): &(Method, bool)| -> i32 {
        text_width(m.name())
            + items(*bound)
                .iter()
                .map(|s| ITEM_GAP + SAMPLE + GAP + text_width(s))
                .sum::<i32>()
    };
    let total: i32 =
        entries.iter().map(group_width).sum::<i32>() + GROUP_GAP * (entries.len() as i32 - 1).max(0);
    let y = i32::try_from(LEGEND_STRIP_HEIGHT / 2).unwrap_or(20);
    let mut x = ((i32::try_from(width).unwrap_or(1500) - total) / 2).max(10);
    let text = font.color(&BLACK);
    for (m, bound) in entries {
        let c = color(*m);
        strip.draw(&Text::new(m.name(), (x, y - 9), text.clone()))?;
        x += text_width(m.name());
        for item in items(*bound) {
            x += ITEM_GAP;
            match item {
                "mean" => strip.draw(&PathElement::new(
                    vec![(x, y), (x + SAMPLE, y)],
                    c.stroke_width(2),
                ))?,
                "Q1–Q3" => strip.draw(&Rectangle::new(
                    [(x, y - 6), (x + SAMPLE, y + 6)],
                    c.mix(0.2).filled(),
                ))?,
                _ => {
                    let (on, off) = (DASH.0 as i32, DASH.1 as i32);
                    let mut s = x;
                    while s < x + SAMPLE {
                        let e = (s + on).min(x + SAMPLE);
                        strip.draw(&PathElement::new(vec![(s, y), (e, y)], c.stroke_width(1)))?;
                        s += on + off;
                    }
                }
            }
            x += SAMPLE + GAP;
            strip.draw(&Text::new(item, (x, y - 9), text.clone()))?;
            x += text_width(item);
        }
        x += GROUP_GAP;
    }
    Ok(())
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
    let levels = levels(points);
    // The legend: every method drawn anywhere, and its bound where one is finite.
    let entries: Vec<(Method, bool)> = Method::ALL
        .iter()
        .filter_map(|&m| {
            let mut of_m = points.iter().filter(|p| p.stats.method == m).peekable();
            of_m.peek()?;
            Some((m, of_m.any(|p| kind.bound(p).is_finite())))
        })
        .collect();
    let width = root.dim_in_pixel().0;
    let (strip, root) = root.split_vertically(LEGEND_STRIP_HEIGHT);
    draw_error_legend(&strip, width, &entries)?;
    let cells = root.split_evenly(grid(levels.len()));
    for ((noise, methods), cell) in levels.iter().zip(cells.iter()) {
        let t_max = methods
            .iter()
            .flat_map(|(_, pts)| pts.iter().map(|p| p.tick))
            .max()
            .unwrap_or(1)
            .max(1);
        let y_max = methods
            .iter()
            .flat_map(|(_, pts)| pts.iter())
            .map(|p| kind.pick(p)[1].max(kind.pick(p)[2]))
            .fold(0.0, f64::max);
        let (whole, steady) = cell.split_vertically(cell.dim_in_pixel().1 / 2);
        draw_panel(
            &whole,
            &format!("noise {noise} × P0"),
            kind,
            methods,
            (0, t_max),
            (y_max * 1.08).max(MIN_RANGE_M),
        )?;
        let t0 = steady_start(t_max);
        draw_panel(
            &steady,
            &format!("noise {noise} × P0, last 60 %: t ≥ {t0} s"),
            kind,
            methods,
            (t0, t_max),
            steady_top(methods, kind, t0),
        )?;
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
            error_figure_size(&points),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::report::Stats;

    /// Two levels, three methods, ticks 0..=50: a transient from 15 m that settles at
    /// 1 m (proposed), 2 m (pf-only) and 0.6 m (lookahead); a bound of half the error
    /// for every method but pf-only.
    fn study() -> Vec<CurvePoint> {
        let mut points = Vec::new();
        for noise in [0.0, 2.0] {
            for (method, settled) in [
                (Method::Proposed, 1.0),
                (Method::PfOnly, 2.0),
                (Method::Lookahead, 0.6),
            ] {
                for tick in 0..=50u32 {
                    let e = 15.0 * (-f64::from(tick) / 5.0).exp() + settled;
                    let bound = if method == Method::PfOnly {
                        f64::NAN
                    } else {
                        0.5 * e
                    };
                    points.push(CurvePoint {
                        tick,
                        stats: Stats {
                            noise,
                            method,
                            trials: 3,
                            target: [0.8 * e, e, 1.2 * e],
                            agent: [0.8 * e, e, 1.2 * e],
                            pcrb: [bound, bound],
                        },
                    });
                }
            }
        }
        points
    }

    /// (y, text) of every text element of the error figure of `points`, as SVG.
    fn texts(points: &[CurvePoint]) -> Vec<(f64, String)> {
        crate::figure::register_font();
        let mut svg = String::new();
        draw_errors(
            SVGBackend::with_string(&mut svg, error_figure_size(points)).into_drawing_area(),
            points,
            ErrorKind::Target,
        )
        .unwrap();
        svg.split("<text")
            .skip(1)
            .map(|t| {
                let (tag, rest) = t.split_once('>').unwrap();
                let y = tag.split(" y=\"").nth(1).unwrap().split('"').next().unwrap();
                (
                    y.parse().unwrap(),
                    rest.split("</text>").next().unwrap().trim().to_string(),
                )
            })
            .collect()
    }

    #[test]
    fn the_error_figure_has_one_legend_above_its_panels() {
        let texts = texts(&study());
        let count = |s: &str| texts.iter().filter(|t| t.1 == s).count();
        // Each method named once, not once per panel; its bound only where it has one.
        for name in ["proposed", "pf-only", "lookahead"] {
            assert_eq!(count(name), 1, "{name}: {texts:?}");
        }
        assert_eq!(
            (count("mean"), count("Q1–Q3"), count("PCRB")),
            (3, 3, 2),
            "{texts:?}"
        );
        // The legend lies above every panel's caption, outside every plotting area.
        let legend_low = texts
            .iter()
            .filter(|t| ["proposed", "pf-only", "lookahead", "mean", "Q1–Q3", "PCRB"].contains(&t.1.as_str()))
            .map(|t| t.0)
            .fold(f64::NEG_INFINITY, f64::max);
        let first_caption = texts
            .iter()
            .filter(|t| t.1.starts_with("noise "))
            .map(|t| t.0)
            .fold(f64::INFINITY, f64::min);
        assert!(
            legend_low < first_caption,
            "legend at y ≤ {legend_low}, captions from {first_caption}"
        );
    }

    #[test]
    fn every_level_gets_a_panel_of_its_last_60_percent() {
        let texts = texts(&study());
        for noise in ["0", "2"] {
            let caption = format!("noise {noise} × P0, last 60 %: t ≥ 20 s");
            assert!(texts.iter().any(|t| t.1 == caption), "{caption}: {texts:?}");
        }
        assert_eq!(steady_start(50), 20);
        assert_eq!(steady_start(100), 40);
        assert_eq!(steady_start(1), 0);
    }

    #[test]
    fn the_steady_state_axis_fits_the_window_not_the_transient() {
        let points = study();
        let levels = levels(&points);
        let top = steady_top(&levels[0].1, ErrorKind::Target, 20);
        // At tick 20 pf-only's mean is 2 + 15 e⁻⁴ = 2.27 m and its Q3 2.73 m, against
        // 20 m in the whole run's panel.
        let q3 = 1.2 * (2.0 + 15.0 * (-4.0f64).exp());
        assert!((top - 1.08 * q3).abs() < 1e-12, "{top}");
        // A band far wider than the means is cut at 1.5× the highest mean.
        let mut wide = points.clone();
        for p in &mut wide {
            p.stats.target[2] *= 10.0;
        }
        let levels = super::levels(&wide);
        let top = steady_top(&levels[0].1, ErrorKind::Target, 20);
        assert!((top - 1.08 * 1.5 * q3 / 1.2).abs() < 1e-12, "{top}");
        // Rounding-level errors get the least range.
        let zero: Vec<CurvePoint> = points
            .iter()
            .cloned()
            .map(|mut p| {
                p.stats.agent = [0.0, 1e-13, 2e-13];
                p.stats.pcrb[1] = 0.0;
                p
            })
            .collect();
        let levels = super::levels(&zero);
        assert_eq!(steady_top(&levels[0].1, ErrorKind::Agent, 20), MIN_STEADY_RANGE_M);
    }

    #[test]
    fn clipping_cuts_at_the_top_and_keeps_what_is_under_it() {
        // A square from y = 0 to 2, cut at 1: the lower half (starting where the edge
        // from the last corner to the first crosses the top).
        let square = [(0.0, 0.0), (1.0, 0.0), (1.0, 2.0), (0.0, 2.0)];
        let cut = clip_polygon(&square, 1.0);
        assert_eq!(cut, vec![(0.0, 1.0), (0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]);
        assert_eq!(clip_polygon(&square, 3.0), square.to_vec());
        // A line up over the top and back: two runs, each ending on the top.
        let line = [(0.0, 0.0), (1.0, 2.0), (2.0, 2.0), (3.0, 0.0)];
        assert_eq!(
            clip_line(&line, 1.0),
            vec![vec![(0.0, 0.0), (0.5, 1.0)], vec![(2.5, 1.0), (3.0, 0.0)]]
        );
        assert_eq!(clip_line(&line, 5.0), vec![line.to_vec()]);
    }
}
