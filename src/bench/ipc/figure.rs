//! The figure of `bench ipc`: one-way latency against payload size, log-log.

use crate::bench::ipc::report::{IpcReport, SizeResult};
use crate::figure::{AXIS_LABELS, DrawResult, FONT, Scale, TickFormat, both_formats, labelled_line, legend};
use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

pub(super) fn draw_ipc<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, r: &IpcReport) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let bytes = |s: &SizeResult| s.bytes as f64;
    let (x0, x1) = r
        .sizes
        .iter()
        .map(bytes)
        .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let ys = r.sizes.iter().flat_map(|s| {
        [
            s.iceoryx2.p50_us,
            s.iceoryx2.p99_us,
            s.socket.p50_us,
            s.socket.p99_us,
        ]
    });
    let (y0, y1) = ys.fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("One-way latency against payload size ({})", r.wakeup),
            (FONT, 24),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (x0 / 1.5..x1 * 1.5).log_scale(),
            (y0.max(1e-3) / 1.5..y1 * 1.5).log_scale(),
        )?;
    let (xf, yf) = (
        TickFormat::for_axis(chart.as_coord_spec().x_spec(), Scale::Log),
        TickFormat::for_axis(chart.as_coord_spec().y_spec(), Scale::Log),
    );
    chart
        .configure_mesh()
        .x_desc("payload")
        .y_desc("one-way latency [µs]")
        .x_labels(AXIS_LABELS)
        .y_labels(AXIS_LABELS)
        // Significant digits do not depend on the unit: scale, then label.
        .x_label_formatter(&|v| match *v {
            v if v >= 1e6 => format!("{} MB", xf.label(v / 1e6)),
            v if v >= 1e3 => format!("{} kB", xf.label(v / 1e3)),
            v => format!("{} B", xf.label(v)),
        })
        .y_label_formatter(&|v| yf.label(*v))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()?;
    let ix_color = RGBColor(31, 119, 180);
    let sock_color = RGBColor(214, 39, 40);
    type Pick = fn(&SizeResult) -> f64;
    let series: [(&str, RGBAColor, Pick, u32); 4] = [
        ("iceoryx2 p50", ix_color.to_rgba(), |s| s.iceoryx2.p50_us, 3),
        ("iceoryx2 p99", ix_color.mix(0.5), |s| s.iceoryx2.p99_us, 1),
        (
            "socket + bincode p50",
            sock_color.to_rgba(),
            |s| s.socket.p50_us,
            3,
        ),
        (
            "socket + bincode p99",
            sock_color.mix(0.5),
            |s| s.socket.p99_us,
            1,
        ),
    ];
    for (label, c, pick, w) in series {
        let pts = r.sizes.iter().map(|s| (bytes(s), pick(s))).collect();
        labelled_line(&mut chart, pts, c, w, label, true)?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft, 15)?;
    root.present()?;
    Ok(())
}

/// `ipc.png` and `ipc.svg`: latency against payload size, log-log.
pub(super) fn plot_ipc(dir: &Path, report: &IpcReport) -> Result<()> {
    both_formats(
        dir,
        "ipc",
        (1200, 800),
        |r| draw_ipc(r, report),
        |r| draw_ipc(r, report),
    )
}
