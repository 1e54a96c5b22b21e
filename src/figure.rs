//! What every figure shares: the bundled font, PNG and SVG from one drawing function,
//! and the legend and line styles, so the study's figures and the benches' look alike.

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

pub const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// Registers the bundled font under [`FONT`] (once; every drawing needs it first).
pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
            .unwrap_or_else(|_| panic!("the bundled DejaVu Sans font is valid"));
    });
}

pub type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// Writes `<stem>.png` and `<stem>.svg`; the caller passes the same drawing code twice
/// (once per backend type).
pub fn both_formats(
    dir: &Path,
    stem: &str,
    size: (u32, u32),
    png: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> DrawResult,
    svg: impl FnOnce(DrawingArea<SVGBackend<'_>, Shift>) -> DrawResult,
) -> Result<()> {
    register_font();
    let png_path = dir.join(format!("{stem}.png"));
    let svg_path = dir.join(format!("{stem}.svg"));
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    png(BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area())
        .map_err(|e| anyhow!("drawing {}: {e}", png_path.display()))?;
    write_png(&png_path, size, &rgb).map_err(|e| anyhow!("writing {}: {e}", png_path.display()))?;
    svg(SVGBackend::new(&svg_path, size).into_drawing_area())
        .map_err(|e| anyhow!("drawing {}: {e}", svg_path.display()))?;
    Ok(())
}

/// Writes an 8-bit RGB image as PNG with the settings of `image` 0.24's default
/// `PngEncoder` (fast compression, adaptive filtering from `Sub`), which plotters used
/// to write the figures: the same `png` crate and settings give the same bytes.
fn write_png(path: &Path, (w, h): (u32, u32), rgb: &[u8]) -> std::result::Result<(), png::EncodingError> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    enc.set_filter(png::FilterType::Sub);
    enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut writer = enc.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()
}

/// A labelled line of `width` px, with its legend entry (and a dot on every point when
/// `dots`).
pub fn labelled_line<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    points: Vec<(f64, f64)>,
    color: RGBAColor,
    width: u32,
    label: impl Into<String>,
    dots: bool,
) -> DrawResult
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: CoordTranslate<From = (f64, f64)>,
{
    chart
        .draw_series(LineSeries::new(points.clone(), color.stroke_width(width)))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(width)));
    if dots {
        chart.draw_series(points.into_iter().map(|p| Circle::new(p, 3, color.filled())))?;
    }
    Ok(())
}

/// The legend box of every figure, at `position`, labels at `font_px`.
pub fn legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    font_px: u32,
) -> DrawResult
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FONT, font_px))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()?;
    Ok(())
}

/// How many labels every axis asks plotters for (its default is 11).
pub const AXIS_LABELS: usize = 11;

/// How an axis spaces its values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// Evenly spaced ticks: one number of decimals for every label.
    Linear,
    /// Ticks spread over decades: one number of significant digits for every label.
    Log,
}

/// Tick labels of one axis: the fewest decimals (linear) or significant digits (log)
/// at which every tick the axis draws gets its own label, so a range of 0 to 0.1 reads
/// "0.00, 0.01, …" rather than "0.0, 0.0, 0.1, …".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickFormat {
    scale: Scale,
    digits: usize,
}

impl TickFormat {
    /// The most decimals or significant digits a label gets.
    const MAX_DIGITS: usize = 15;

    /// The format for the ticks `ticks` of an axis of `scale`.
    pub fn for_ticks(ticks: &[f64], scale: Scale) -> Self {
        let start = match scale {
            Scale::Linear => 0,
            Scale::Log => 1,
        };
        let digits = (start..=Self::MAX_DIGITS)
            .find(|&digits| {
                let f = Self { scale, digits };
                let mut labels: Vec<String> = ticks.iter().map(|&v| f.label(v)).collect();
                labels.sort();
                labels.dedup();
                labels.len() == ticks.len()
            })
            .unwrap_or(Self::MAX_DIGITS);
        Self { scale, digits }
    }

    /// The format for the ticks plotters draws on `spec` with [`AXIS_LABELS`] labels.
    pub fn for_axis<R: plotters::coord::ranged1d::Ranged<ValueType = f64>>(spec: &R, scale: Scale) -> Self {
        Self::for_ticks(
            &spec.key_points(plotters::coord::ranged1d::BoldPoints(AXIS_LABELS)),
            scale,
        )
    }

    /// The label of `v`.
    pub fn label(&self, v: f64) -> String {
        let decimals = match self.scale {
            Scale::Linear => self.digits,
            Scale::Log if v == 0.0 || !v.is_finite() => 0,
            Scale::Log => {
                let magnitude = v.abs().log10().floor() as i64;
                (self.digits as i64 - 1 - magnitude).max(0) as usize
            }
        };
        let s = format!("{v:.decimals$}");
        // "-0.00" reads as a different tick from "0.00"; it is the same.
        if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
            s[1..].to_string()
        } else {
            s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::coord::ranged1d::{BoldPoints, Ranged};
    use plotters::coord::types::RangedCoordf64;

    fn linear_labels(lo: f64, hi: f64) -> Vec<String> {
        let spec = RangedCoordf64::from(lo..hi);
        let f = TickFormat::for_axis(&spec, Scale::Linear);
        spec.key_points(BoldPoints(AXIS_LABELS))
            .into_iter()
            .map(|v| f.label(v))
            .collect()
    }

    fn assert_distinct(labels: &[String]) {
        let mut sorted = labels.to_vec();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), labels.len(), "{labels:?}");
        assert!(labels.len() >= 2, "{labels:?}");
        assert!(
            labels.iter().all(|l| !l.starts_with("-0") || l.len() > 2),
            "{labels:?}"
        );
    }

    #[test]
    fn the_noise_0_panel_of_agent_error_gets_distinct_labels() {
        // The panel's y axis: 0 to at least 0.1 m, which "{:.1}" labelled 0.0, 0.0, 0.1 ….
        let labels = linear_labels(0.0, 0.1);
        assert_distinct(&labels);
        assert!(labels.contains(&"0.05".to_string()), "{labels:?}");
    }

    #[test]
    fn every_linear_range_gets_distinct_readable_labels() {
        for (lo, hi) in [
            (0.0, 1e-4),
            (0.0, 0.1),
            (0.0, 1.0),
            (0.0, 2.7),
            (0.0, 100.0),
            (-22.5, 22.5),
            (0.0, 5000.0),
            (0.0, 1e7),
            (1234.5, 1234.6),
        ] {
            let labels = linear_labels(lo, hi);
            assert_distinct(&labels);
            assert!(labels.iter().all(|l| l.len() <= 12), "{lo}..{hi}: {labels:?}");
        }
    }

    #[test]
    fn log_axes_get_distinct_labels_in_significant_digits() {
        use plotters::prelude::IntoLogRange;
        // The benches' axes: latencies of 1 µs to 0.1 s, payloads of 64 B to 31 MB.
        for (lo, hi) in [(1e-3, 1.0), (0.5, 7000.0), (1.9, 1.1e5), (40.0, 3e7)] {
            let spec: plotters::coord::combinators::LogCoord<f64> = (lo..hi).log_scale().into();
            let f = TickFormat::for_axis(&spec, Scale::Log);
            let labels: Vec<String> = spec
                .key_points(BoldPoints(AXIS_LABELS))
                .into_iter()
                .map(|v| f.label(v))
                .collect();
            assert_distinct(&labels);
            assert!(labels.iter().all(|l| l.len() <= 10), "{lo}..{hi}: {labels:?}");
        }
    }
}
