//! What every figure shares: the bundled font, PNG and SVG from one drawing function,
//! and the legend and line styles, so the study's figures and the benches' look alike.

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

pub const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

fn register_font() {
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
    png(BitMapBackend::new(&png_path, size).into_drawing_area())
        .map_err(|e| anyhow!("drawing {}: {e}", png_path.display()))?;
    svg(SVGBackend::new(&svg_path, size).into_drawing_area())
        .map_err(|e| anyhow!("drawing {}: {e}", svg_path.display()))?;
    Ok(())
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
