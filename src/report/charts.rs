//! The charts, drawn with plotters into PNG (in memory; the caller writes the file).
//!
//! PNG rather than SVG because text must render with the embedded DejaVu Sans on a machine
//! without system fonts: plotters' SVG backend would leave text to the viewer's fonts.
//! Everything is drawn at [`SCALE`]× the CSS size so it stays sharp on high-density screens.
//!
//! - dry matter over the season with its interval band, the field median, sampling events;
//! - growth rate per week with its interval, flagged weeks coloured;
//! - the calibration figures after the seed report's figures 9–11: LOOCV RMSE against C_th
//!   per ΔExGR_th and volume method; volume vs observed dry matter with the fitted line;
//!   predicted vs observed with the 1:1 line, R² and RMSE, train/test and excluded marked.
//!
//! Dates are drawn as days from a season origin and labelled as calendar dates.

use std::collections::BTreeMap;
use std::error::Error as StdError;

use chrono::{Duration, NaiveDate};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::font::{self, FAMILY};
use super::model::{CalibrationView, Candidate, FitView, Flag, PlotView};
use crate::{Error, Result};

/// Device pixels per CSS pixel.
pub const SCALE: u32 = 2;

/// The drawing area every chart gets.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Draw = std::result::Result<(), Box<dyn StdError>>;

/// Colour of a flag, shared by the map, the charts and the CSS.
pub fn flag_color(f: Flag) -> RGBColor {
    match f {
        Flag::None => RGBColor(0x2e, 0x7d, 0x32),
        Flag::Watch => RGBColor(0xe0, 0xa1, 0x00),
        Flag::Alert => RGBColor(0xc6, 0x28, 0x28),
    }
}

/// The series colour for estimates.
pub const INK_BLUE: RGBColor = RGBColor(0x1f, 0x5f, 0xa8);
/// Muted grey for comparison lines.
pub const GREY: RGBColor = RGBColor(0x80, 0x88, 0x90);
const PALETTE: [RGBColor; 6] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
];

/// A font of `px` CSS pixels.
pub fn font(px: u32) -> TextStyle<'static> {
    (FAMILY, f64::from(px * SCALE)).into_font().into()
}

/// A line style of `w` CSS pixels.
pub fn stroke(c: RGBColor, w: u32) -> ShapeStyle {
    c.stroke_width(w * SCALE)
}

/// Draw with `f` on a white `w`×`h` (CSS px) canvas and return the PNG bytes.
pub fn png(w: u32, h: u32, what: &str, f: impl FnOnce(&Area) -> Draw) -> Result<Vec<u8>> {
    font::ensure_registered()?;
    let (pw, ph) = (w * SCALE, h * SCALE);
    let mut buf = vec![255u8; (pw as usize) * (ph as usize) * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (pw, ph)).into_drawing_area();
        f(&root).map_err(|e| Error::Other(format!("drawing {what}: {e}")))?;
        root.present()
            .map_err(|e| Error::Other(format!("drawing {what}: {e}")))?;
    }
    encode_png(pw, ph, &buf, what)
}

/// Encode an RGB8 buffer as PNG.
pub fn encode_png(w: u32, h: u32, rgb: &[u8], what: &str) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::Other(format!("encoding {what} as PNG: {e}")))?;
    Ok(out)
}

/// Days from `origin`, as the charts' x coordinate.
pub fn day(origin: NaiveDate, d: NaiveDate) -> f64 {
    (d - origin).num_days() as f64
}

fn date_label(origin: NaiveDate, x: f64) -> String {
    (origin + Duration::days(x.round() as i64))
        .format("%-d %b")
        .to_string()
}

/// A tick label with as many decimals as an axis spanning `span` needs.
pub(crate) fn tick(v: f64, span: f64) -> String {
    let dp = if span >= 20.0 {
        0
    } else if span >= 2.0 {
        1
    } else {
        2
    };
    format!("{v:.dp$}")
}

/// An x range in days covering `xs`, padded by 3 days each side.
fn day_range(xs: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    if !lo.is_finite() {
        return -3.0..10.0;
    }
    (lo - 3.0)..(hi + 3.0).max(lo + 7.0)
}

/// Dry matter over the season: the plot's estimate with its interval band, the field
/// median, flagged weeks coloured, sampling dates as dashed verticals.
pub fn dry_matter(
    plot: &PlotView,
    median: &[(NaiveDate, f64)],
    origin: NaiveDate,
) -> Result<Vec<u8>> {
    let pts: Vec<(f64, f64, f64, f64, Flag)> = plot
        .weeks
        .iter()
        .filter_map(|w| {
            let dm = w.dm_g_m2?;
            let x = day(origin, w.date);
            Some((
                x,
                dm.value,
                dm.lower.unwrap_or(dm.value),
                dm.upper.unwrap_or(dm.value),
                w.flag,
            ))
        })
        .collect();
    let med: Vec<(f64, f64)> = median.iter().map(|(d, v)| (day(origin, *d), *v)).collect();
    let samp: Vec<f64> = plot.samplings.iter().map(|d| day(origin, *d)).collect();
    let xr = day_range(
        pts.iter()
            .map(|p| p.0)
            .chain(med.iter().map(|m| m.0))
            .chain(samp.iter().copied()),
    );
    let ymax = pts
        .iter()
        .map(|p| p.3)
        .chain(med.iter().map(|m| m.1))
        .fold(0.0_f64, f64::max)
        .max(1.0)
        * 1.12;
    png(820, 380, "dry-matter chart", |root| {
        root.fill(&WHITE)?;
        let mut c = ChartBuilder::on(root)
            .margin(12 * SCALE)
            .x_label_area_size(36 * SCALE)
            .y_label_area_size(62 * SCALE)
            .build_cartesian_2d(xr.clone(), 0.0..ymax)?;
        c.configure_mesh()
            .x_desc("date")
            .y_desc("dry matter (g/m²)")
            .y_label_formatter(&|y| tick(*y, ymax))
            .x_label_formatter(&|x| date_label(origin, *x))
            .label_style(font(12))
            .axis_desc_style(font(13))
            .light_line_style(RGBColor(0xee, 0xee, 0xee))
            .bold_line_style(RGBColor(0xdd, 0xdd, 0xdd))
            .draw()?;
        if pts.len() >= 2 {
            let band: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (p.0, p.3))
                .chain(pts.iter().rev().map(|p| (p.0, p.2)))
                .collect();
            c.draw_series(std::iter::once(Polygon::new(
                band,
                INK_BLUE.mix(0.18).filled(),
            )))?
            .label("interval")
            .legend(|(x, y)| {
                Rectangle::new(
                    [
                        (x, y - 5 * SCALE as i32),
                        (x + 18 * SCALE as i32, y + 5 * SCALE as i32),
                    ],
                    INK_BLUE.mix(0.18).filled(),
                )
            });
        } else {
            c.draw_series(pts.iter().map(|p| {
                ErrorBar::new_vertical(p.0, p.2, p.1, p.3, stroke(INK_BLUE, 1), 8 * SCALE)
            }))?;
        }
        if !med.is_empty() {
            c.draw_series(DashedLineSeries::new(
                med.iter().copied(),
                6 * SCALE,
                4 * SCALE,
                stroke(GREY, 2),
            ))?
            .label("field median")
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 18 * SCALE as i32, y)], stroke(GREY, 2))
            });
        }
        c.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            stroke(INK_BLUE, 2),
        ))?
        .label("this plot")
        .legend(|(x, y)| {
            PathElement::new(
                vec![(x, y), (x + 18 * SCALE as i32, y)],
                stroke(INK_BLUE, 2),
            )
        });
        c.draw_series(pts.iter().map(|p| {
            let col = if p.4 == Flag::None {
                INK_BLUE
            } else {
                flag_color(p.4)
            };
            Circle::new((p.0, p.1), 4 * SCALE, col.filled())
        }))?;
        for (i, &x) in samp.iter().enumerate() {
            let s = c.draw_series(DashedLineSeries::new(
                [(x, 0.0), (x, ymax)],
                5 * SCALE,
                4 * SCALE,
                stroke(BLACK, 1),
            ))?;
            if i == 0 {
                s.label("destructive sampling").legend(|(x, y)| {
                    PathElement::new(
                        vec![
                            (x + 9 * SCALE as i32, y - 6 * SCALE as i32),
                            (x + 9 * SCALE as i32, y + 6 * SCALE as i32),
                        ],
                        stroke(BLACK, 1),
                    )
                });
            }
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(font(12))
            .legend_area_size(26 * SCALE)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(0xcc, 0xcc, 0xcc))
            .draw()?;
        Ok(())
    })
}

/// Growth rate per week (g/m²/day) with its interval; bars coloured by the week's flag.
pub fn growth_rate(plot: &PlotView, origin: NaiveDate) -> Result<Vec<u8>> {
    let bars: Vec<(f64, f64, f64, f64, Flag)> = plot
        .weeks
        .iter()
        .filter_map(|w| {
            let g = w.growth_rate?;
            Some((
                day(origin, w.date),
                g.value,
                g.lower.unwrap_or(g.value),
                g.upper.unwrap_or(g.value),
                w.flag,
            ))
        })
        .collect();
    let samp: Vec<f64> = plot.samplings.iter().map(|d| day(origin, *d)).collect();
    let xr = day_range(
        plot.weeks
            .iter()
            .map(|w| day(origin, w.date))
            .chain(samp.iter().copied()),
    );
    let hi = bars.iter().map(|b| b.3).fold(0.0_f64, f64::max).max(0.5) * 1.15;
    let lo = bars.iter().map(|b| b.2).fold(0.0_f64, f64::min) * 1.15;
    png(820, 300, "growth-rate chart", |root| {
        root.fill(&WHITE)?;
        let mut c = ChartBuilder::on(root)
            .margin(12 * SCALE)
            .x_label_area_size(36 * SCALE)
            .y_label_area_size(62 * SCALE)
            .build_cartesian_2d(xr.clone(), lo..hi)?;
        c.configure_mesh()
            .x_desc("date")
            .y_desc("growth rate (g/m²/day)")
            .y_label_formatter(&|y| tick(*y, hi - lo))
            .x_label_formatter(&|x| date_label(origin, *x))
            .label_style(font(12))
            .axis_desc_style(font(13))
            .light_line_style(RGBColor(0xee, 0xee, 0xee))
            .bold_line_style(RGBColor(0xdd, 0xdd, 0xdd))
            .draw()?;
        c.draw_series(std::iter::once(PathElement::new(
            vec![(xr.start, 0.0), (xr.end, 0.0)],
            stroke(BLACK, 1),
        )))?;
        for f in [Flag::None, Flag::Watch, Flag::Alert] {
            let col = if f == Flag::None {
                INK_BLUE
            } else {
                flag_color(f)
            };
            let these: Vec<_> = bars.iter().filter(|b| b.4 == f).collect();
            if these.is_empty() {
                continue;
            }
            let label = match f {
                Flag::None => "growth rate",
                Flag::Watch => "flagged: watch",
                Flag::Alert => "flagged: alert",
            };
            c.draw_series(these.iter().map(|b| {
                Rectangle::new([(b.0 - 2.0, 0.0), (b.0 + 2.0, b.1)], col.mix(0.85).filled())
            }))?
            .label(label)
            .legend(move |(x, y)| {
                Rectangle::new(
                    [
                        (x, y - 5 * SCALE as i32),
                        (x + 14 * SCALE as i32, y + 5 * SCALE as i32),
                    ],
                    col.filled(),
                )
            });
        }
        c.draw_series(
            bars.iter()
                .filter(|b| b.2 != b.3)
                .map(|b| ErrorBar::new_vertical(b.0, b.2, b.1, b.3, stroke(BLACK, 1), 6 * SCALE)),
        )?;
        for &x in &samp {
            c.draw_series(DashedLineSeries::new(
                [(x, lo), (x, hi)],
                5 * SCALE,
                4 * SCALE,
                stroke(BLACK, 1),
            ))?;
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(font(12))
            .legend_area_size(26 * SCALE)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(0xcc, 0xcc, 0xcc))
            .draw()?;
        Ok(())
    })
}

/// The y-axis top for figure 9: the largest RMSE, but at most three times the median, so
/// a few candidates that blow up (tiny clusters, a threshold that drops the plant) do not
/// flatten the curves that matter; clipped curves leave the top of the panel.
pub fn rmse_axis_top(rmse: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = rmse.filter(|v| v.is_finite()).collect();
    let hi = v.iter().copied().fold(0.0_f64, f64::max);
    match crate::stats::finite_median(v) {
        Some(m) => (hi.min(3.0 * m) * 1.1).max(1.0),
        None => 1.0,
    }
}

/// Figure 9: LOOCV RMSE against C_th (log axis), one line per ΔExGR_th, one panel per
/// volume method stacked as in the report; solid with small clusters kept, dashed without;
/// the chosen candidate ringed.
pub fn loocv_rmse(cal: &CalibrationView) -> Result<Vec<u8>> {
    let mut by_method: BTreeMap<&str, Vec<&Candidate>> = BTreeMap::new();
    for c in &cal.candidates {
        if c.c_th > 0.0 && c.loocv_rmse_g.is_finite() {
            by_method.entry(c.method.as_str()).or_default().push(c);
        }
    }
    let n = by_method.len().max(1);
    let ths: Vec<f64> = {
        let mut t: Vec<f64> = cal.candidates.iter().map(|c| c.delta_exgr_th).collect();
        t.sort_by(f64::total_cmp);
        t.dedup();
        t
    };
    let cur = &cal.current;
    png(920, 330 * n as u32, "LOOCV RMSE chart", |root| {
        root.fill(&WHITE)?;
        let panels = root.split_evenly((n, 1));
        for (whole, (method, cands)) in panels.iter().zip(by_method.iter()) {
            // A legend column on the right, drawn by hand: ten series would cover the curves.
            let (panel, legend) = whole.split_horizontally(whole.dim_in_pixel().0 - 200 * SCALE);
            let panel = &panel;
            let (cmin, cmax) = cands.iter().fold((f64::INFINITY, 0.0_f64), |(a, b), c| {
                (a.min(c.c_th), b.max(c.c_th))
            });
            let top = rmse_axis_top(cands.iter().map(|c| c.loocv_rmse_g));
            let mut ch = ChartBuilder::on(panel)
                .caption(format!("volume method: {method}"), font(14))
                .margin(10 * SCALE)
                .x_label_area_size(36 * SCALE)
                .y_label_area_size(56 * SCALE)
                .build_cartesian_2d((cmin * 0.8..cmax * 1.25).log_scale(), 0.0..top)?;
            ch.configure_mesh()
                .x_desc("cluster size threshold C_th (points)")
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_label_formatter(&|y| tick(*y, top))
                .y_desc("LOOCV RMSE (g)")
                .label_style(font(11))
                .axis_desc_style(font(12))
                .light_line_style(RGBColor(0xee, 0xee, 0xee))
                .draw()?;
            for (ti, th) in ths.iter().enumerate() {
                let col = PALETTE[ti % PALETTE.len()];
                for small in [true, false] {
                    let mut line: Vec<(f64, f64)> = cands
                        .iter()
                        .filter(|c| c.delta_exgr_th == *th && c.small_clusters == small)
                        .map(|c| (c.c_th, c.loocv_rmse_g))
                        .collect();
                    if line.is_empty() {
                        continue;
                    }
                    line.sort_by(|a, b| a.0.total_cmp(&b.0));
                    if small {
                        ch.draw_series(LineSeries::new(line.clone(), stroke(col, 2)))?;
                    } else {
                        ch.draw_series(DashedLineSeries::new(
                            line.clone(),
                            5 * SCALE,
                            3 * SCALE,
                            stroke(col, 1),
                        ))?;
                    }
                    ch.draw_series(
                        line.iter()
                            .filter(|p| p.1 <= top)
                            .map(|p| Circle::new(*p, 2 * SCALE, col.filled())),
                    )?;
                }
            }
            let mut chosen = false;
            if cur.method == *method {
                let best = cands
                    .iter()
                    .filter(|c| c.delta_exgr_th == cur.delta_exgr_th && c.c_th == cur.c_th)
                    .min_by(|a, b| a.loocv_rmse_g.total_cmp(&b.loocv_rmse_g));
                if let Some(b) = best {
                    chosen = true;
                    ch.draw_series(std::iter::once(Circle::new(
                        (b.c_th, b.loocv_rmse_g),
                        7 * SCALE,
                        stroke(BLACK, 2),
                    )))?;
                }
            }
            // The legend: one colour per threshold, the dash and the ring explained once.
            let (x0, row) = (6 * SCALE as i32, 18 * SCALE as i32);
            let mut y = 34 * SCALE as i32;
            let text = |s: String, y: i32| {
                Text::new(
                    s,
                    (x0 + 24 * SCALE as i32, y),
                    font(11).pos(plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Left,
                        plotters::style::text_anchor::VPos::Center,
                    )),
                )
            };
            for (ti, th) in ths.iter().enumerate() {
                let col = PALETTE[ti % PALETTE.len()];
                legend.draw(&PathElement::new(
                    vec![(x0, y), (x0 + 18 * SCALE as i32, y)],
                    stroke(col, 2),
                ))?;
                legend.draw(&text(format!("ΔExGR_th = {th:.2}"), y))?;
                y += row;
            }
            if cands.iter().any(|c| !c.small_clusters) {
                y += row / 2;
                legend.draw(&PathElement::new(
                    vec![(x0, y), (x0 + 6 * SCALE as i32, y)],
                    stroke(GREY, 1),
                ))?;
                legend.draw(&PathElement::new(
                    vec![(x0 + 11 * SCALE as i32, y), (x0 + 18 * SCALE as i32, y)],
                    stroke(GREY, 1),
                ))?;
                legend.draw(&text("without small clusters".into(), y))?;
                y += row;
            }
            if chosen {
                legend.draw(&Circle::new(
                    (x0 + 9 * SCALE as i32, y),
                    6 * SCALE,
                    stroke(BLACK, 2),
                ))?;
                legend.draw(&text("chosen".into(), y))?;
            }
        }
        Ok(())
    })
}

/// The linear axes of a calibration scatter chart (figures 10–11): both from 0, light grid.
type FitChart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn fit_axes<'a, 'b>(
    root: &'a Area<'b>,
    (xmax, x_desc): (f64, &str),
    (ymax, y_desc): (f64, &str),
) -> std::result::Result<FitChart<'a, 'b>, Box<dyn StdError>> {
    root.fill(&WHITE)?;
    let mut ch = ChartBuilder::on(root)
        .margin(12 * SCALE)
        .x_label_area_size(38 * SCALE)
        .y_label_area_size(58 * SCALE)
        .build_cartesian_2d(0.0..xmax, 0.0..ymax)?;
    ch.configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&|x| tick(*x, xmax))
        .y_label_formatter(&|y| tick(*y, ymax))
        .label_style(font(12))
        .axis_desc_style(font(13))
        .light_line_style(RGBColor(0xee, 0xee, 0xee))
        .draw()?;
    Ok(ch)
}

/// The legend box of a calibration scatter chart, upper left.
fn fit_legend<'a, 'b: 'a>(ch: &mut FitChart<'a, 'b>) -> Draw {
    ch.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(font(11))
        .legend_area_size(26 * SCALE)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(0xcc, 0xcc, 0xcc))
        .draw()?;
    Ok(())
}

/// Markers for fit points: training filled circles, test triangles, excluded grey crosses.
fn fit_markers<DB: DrawingBackend>(
    ch: &mut ChartContext<
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    pts: &[(f64, f64, bool, bool)],
) -> Draw
where
    DB::ErrorType: 'static,
{
    let train: Vec<_> = pts.iter().filter(|p| !p.3 && !p.2).collect();
    let test: Vec<_> = pts.iter().filter(|p| !p.3 && p.2).collect();
    let excl: Vec<_> = pts.iter().filter(|p| p.3).collect();
    if !train.is_empty() {
        ch.draw_series(
            train
                .iter()
                .map(|p| Circle::new((p.0, p.1), 4 * SCALE, INK_BLUE.filled())),
        )?
        .label("training sample")
        .legend(|(x, y)| Circle::new((x + 8 * SCALE as i32, y), 4 * SCALE, INK_BLUE.filled()));
    }
    if !test.is_empty() {
        let col = PALETTE[1];
        ch.draw_series(
            test.iter()
                .map(|p| TriangleMarker::new((p.0, p.1), 6 * SCALE, col.filled())),
        )?
        .label("test sample")
        .legend(move |(x, y)| {
            TriangleMarker::new((x + 8 * SCALE as i32, y), 6 * SCALE, col.filled())
        });
    }
    if !excl.is_empty() {
        ch.draw_series(
            excl.iter()
                .map(|p| Cross::new((p.0, p.1), 5 * SCALE, stroke(GREY, 2))),
        )?
        .label("excluded")
        .legend(|(x, y)| Cross::new((x + 8 * SCALE as i32, y), 5 * SCALE, stroke(GREY, 2)));
    }
    Ok(())
}

/// Figures 10a/11a: removed volume against weighed dry matter, with the fitted line.
pub fn volume_vs_observed(cal: &FitView) -> Result<Vec<u8>> {
    let pts: Vec<(f64, f64, bool, bool)> = cal
        .points
        .iter()
        .filter(|p| p.volume_l.is_finite() && p.observed_g.is_finite())
        .map(|p| (p.volume_l, p.observed_g, p.test, p.excluded.is_some()))
        .collect();
    let xmax = pts.iter().map(|p| p.0).fold(0.0, f64::max).max(0.1) * 1.1;
    let ymax = pts.iter().map(|p| p.1).fold(0.0, f64::max).max(1.0) * 1.1;
    let (a, b) = (cal.intercept_g, cal.slope_g_per_l);
    png(560, 420, "volume vs dry matter chart", |root| {
        let mut ch = fit_axes(
            root,
            (xmax, "removed volume (L)"),
            (ymax, "observed dry matter (g)"),
        )?;
        let line: Vec<(f64, f64)> = (0..=50)
            .map(|i| {
                let x = xmax * f64::from(i) / 50.0;
                (x, a + b * x)
            })
            .filter(|p| p.1 >= 0.0 && p.1 <= ymax)
            .collect();
        ch.draw_series(LineSeries::new(line, stroke(BLACK, 1)))?
            .label(format!("fit: {a:.1} g + {b:.1} g/L · V"))
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 16 * SCALE as i32, y)], stroke(BLACK, 1))
            });
        fit_markers(&mut ch, &pts)?;
        fit_legend(&mut ch)?;
        Ok(())
    })
}

/// Figures 10b/11b: predicted against observed dry matter, the 1:1 line, R² and RMSE.
pub fn predicted_vs_observed(cal: &FitView) -> Result<Vec<u8>> {
    let pts: Vec<(f64, f64, bool, bool)> = cal
        .points
        .iter()
        .filter_map(|p| {
            let pr = p.predicted_g?;
            (pr.is_finite() && p.observed_g.is_finite()).then_some((
                p.observed_g,
                pr,
                p.test,
                p.excluded.is_some(),
            ))
        })
        .collect();
    let m = pts
        .iter()
        .map(|p| p.0.max(p.1))
        .fold(0.0, f64::max)
        .max(1.0)
        * 1.1;
    let mut stats = Vec::new();
    if let (Some(r2), Some(e)) = (cal.train_r2, cal.train_rmse_g) {
        stats.push(format!("training: R² = {r2:.2}, RMSE = {e:.1} g"));
    }
    if let (Some(r2), Some(e)) = (cal.test_r2, cal.test_rmse_g) {
        stats.push(format!("test: R² = {r2:.2}, RMSE = {e:.1} g"));
    }
    png(560, 420, "predicted vs observed chart", |root| {
        let mut ch = fit_axes(
            root,
            (m, "observed dry matter (g)"),
            (m, "predicted dry matter (g)"),
        )?;
        ch.draw_series(DashedLineSeries::new(
            [(0.0, 0.0), (m, m)],
            6 * SCALE,
            4 * SCALE,
            stroke(BLACK, 1),
        ))?
        .label("1:1")
        .legend(|(x, y)| {
            PathElement::new(vec![(x, y), (x + 16 * SCALE as i32, y)], stroke(BLACK, 1))
        });
        fit_markers(&mut ch, &pts)?;
        fit_legend(&mut ch)?;
        for (i, s) in stats.iter().enumerate() {
            ch.draw_series(std::iter::once(Text::new(
                s.clone(),
                (m * 0.97, m * (0.06 + 0.07 * i as f64)),
                font(12).pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Right,
                    plotters::style::text_anchor::VPos::Center,
                )),
            )))?;
        }
        Ok(())
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Decode a PNG and return (width, height, rgb).
    pub(crate) fn decode(png: &[u8]) -> (u32, u32, Vec<u8>) {
        let img = image::load_from_memory_with_format(png, image::ImageFormat::Png)
            .expect("decodes")
            .to_rgb8();
        (img.width(), img.height(), img.into_raw())
    }

    /// Pixels exactly of colour `c`.
    pub(crate) fn count(rgb: &[u8], c: RGBColor) -> usize {
        rgb.chunks_exact(3)
            .filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2)
            .count()
    }

    #[test]
    fn text_is_drawn_with_the_embedded_font() {
        // A canvas with only a text label: dark pixels appear only if glyphs rasterised.
        let png = png(200, 60, "text", |root| {
            root.fill(&WHITE)?;
            root.draw(&Text::new("R² 12 g/m²", (10, 10), font(20)))?;
            Ok(())
        })
        .expect("png");
        let (w, h, rgb) = decode(&png);
        assert_eq!((w, h), (200 * SCALE, 60 * SCALE));
        let dark = rgb.chunks_exact(3).filter(|p| p[0] < 100).count();
        assert!(dark > 200, "only {dark} dark pixels: text not rendered");
    }

    #[test]
    fn rmse_axis_clips_blow_ups() {
        // Median 30: the axis stops at 3 × 30 (+10 %), not at the 8000 g blow-up.
        assert!((rmse_axis_top([20.0, 30.0, 8000.0].into_iter()) - 99.0).abs() < 1e-9);
        assert!((rmse_axis_top([20.0, 30.0].into_iter()) - 33.0).abs() < 1e-9);
        assert_eq!(rmse_axis_top(std::iter::empty()), 1.0);
    }

    #[test]
    fn day_and_label() {
        let o = NaiveDate::from_ymd_opt(2026, 5, 1).expect("date");
        let d = NaiveDate::from_ymd_opt(2026, 6, 1).expect("date");
        assert_eq!(day(o, d), 31.0);
        assert_eq!(date_label(o, 31.0), "1 Jun");
        let r = day_range([5.0, 40.0].into_iter());
        assert_eq!(r, 2.0..43.0);
        assert_eq!(day_range(std::iter::empty()), -3.0..10.0);
    }
}
