//! Maps to scale: the field map (plots coloured by their latest flag) and a plot's Δz
//! change map (top-down heat map with the plot outline and a colour scale in cm).
//!
//! Both are drawn in the archive's local ENU frame (metres, east right, north up) with one
//! metre the same number of pixels on both axes: the plotting area's pixel size is chosen
//! from the data's extent (and the extent widened when the canvas would be too tall or too
//! flat), so shapes and distances read true. A north arrow and a scale bar are drawn on
//! each.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::charts::{SCALE, flag_color, font, png, stroke, tick};
use super::model::{ChangeMap, Flag, PlotView};
use crate::Result;

const MARGIN: u32 = 12;
const X_LABELS: u32 = 36;
const Y_LABELS: u32 = 56;

/// Canvas size (CSS px) and data ranges with one metre the same length on both axes.
struct Layout {
    w: u32,
    h: u32,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
}

/// Fit the extent `(x0, x1, y0, y1)` into a plotting area `plot_w` wide, with the height
/// between `min_h` and `max_h` (CSS px); `extra_w` is added to the width for a side panel.
fn layout(ext: [f64; 4], plot_w: u32, min_h: u32, max_h: u32, extra_w: u32) -> Layout {
    let [mut x0, mut x1, mut y0, mut y1] = ext;
    let (dx, dy) = ((x1 - x0).max(1e-3), (y1 - y0).max(1e-3));
    let want_h = (f64::from(plot_w) * dy / dx).round();
    let plot_h = want_h.clamp(f64::from(min_h), f64::from(max_h));
    // Widen whichever range is short so metres per pixel match.
    let m_per_px = (dx / f64::from(plot_w)).max(dy / plot_h);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (hx, hy) = (0.5 * m_per_px * f64::from(plot_w), 0.5 * m_per_px * plot_h);
    (x0, x1, y0, y1) = (cx - hx, cx + hx, cy - hy, cy + hy);
    Layout {
        w: plot_w + 2 * MARGIN + Y_LABELS + extra_w,
        h: plot_h as u32 + 2 * MARGIN + X_LABELS,
        x: x0..x1,
        y: y0..y1,
    }
}

fn extent<'a>(pts: impl Iterator<Item = &'a [f64; 2]>) -> Option<[f64; 4]> {
    let mut e = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in pts {
        if p[0].is_finite() && p[1].is_finite() {
            e = [
                e[0].min(p[0]),
                e[1].max(p[0]),
                e[2].min(p[1]),
                e[3].max(p[1]),
            ];
        }
    }
    e[0].is_finite().then_some(e)
}

/// Pad the extent by `frac` of its larger side, plus room at the bottom for the scale bar
/// and at the right for the north arrow, so neither covers data.
fn pad(e: [f64; 4], frac: f64) -> [f64; 4] {
    let p = frac * (e[1] - e[0]).max(e[3] - e[2]).max(0.5);
    let u = (e[1] - e[0]).min(e[3] - e[2]).max(0.5);
    [
        e[0] - p,
        e[1] + p + 0.16 * u,
        e[2] - p - 0.16 * (e[3] - e[2]).max(0.5),
        e[3] + p,
    ]
}

/// A "nice" scale-bar length (1, 2 or 5 × 10^k) near a fifth of `span` metres.
pub fn nice_length(span: f64) -> f64 {
    let target = (span / 5.0).max(1e-3);
    let k = 10f64.powf(target.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * k)
        .rfind(|&l| l <= target)
        .unwrap_or(k)
}

fn fmt_len(m: f64) -> String {
    if m >= 1.0 {
        format!("{m} m")
    } else {
        format!("{} cm", (m * 100.0).round())
    }
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// North arrow in the upper right and scale bar in the lower left of the plotting area.
fn north_and_scale(
    c: &mut Chart,
    l: &Layout,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let (dx, dy) = (l.x.end - l.x.start, l.y.end - l.y.start);
    let u = dx.min(dy);
    let (ax, ay) = (l.x.end - 0.06 * u, l.y.end - 0.2 * u);
    let len = 0.12 * u;
    c.draw_series(std::iter::once(Polygon::new(
        vec![
            (ax, ay + len),
            (ax - 0.035 * u, ay),
            (ax, ay + 0.03 * u),
            (ax + 0.035 * u, ay),
        ],
        BLACK.filled(),
    )))?;
    c.draw_series(std::iter::once(Text::new(
        "N",
        (ax, ay + len + 0.015 * u),
        font(14).pos(Pos::new(HPos::Center, VPos::Bottom)),
    )))?;
    let bar = nice_length(dx);
    let (bx, by) = (l.x.start + 0.04 * dx, l.y.start + 0.03 * dy);
    c.draw_series(std::iter::once(Rectangle::new(
        [(bx, by), (bx + bar, by + 0.012 * dy)],
        BLACK.filled(),
    )))?;
    c.draw_series(std::iter::once(Text::new(
        fmt_len(bar),
        (bx + 0.5 * bar, by + 0.025 * dy),
        font(12).pos(Pos::new(HPos::Center, VPos::Bottom)),
    )))?;
    Ok(())
}

/// The field: every plot polygon to scale, filled by its latest flag, labelled by id.
pub fn field_map(plots: &[PlotView]) -> Result<Vec<u8>> {
    let ext =
        extent(plots.iter().flat_map(|p| p.polygon_local.iter())).unwrap_or([0.0, 10.0, 0.0, 10.0]);
    let l = layout(pad(ext, 0.12), 760, 260, 760, 0);
    png(l.w, l.h, "field map", |root| {
        root.fill(&WHITE)?;
        let mut c = ChartBuilder::on(root)
            .margin(MARGIN * SCALE)
            .x_label_area_size(X_LABELS * SCALE)
            .y_label_area_size(Y_LABELS * SCALE)
            .build_cartesian_2d(l.x.clone(), l.y.clone())?;
        c.configure_mesh()
            .x_desc("east (m)")
            .y_desc("north (m)")
            .label_style(font(11))
            .axis_desc_style(font(12))
            .light_line_style(RGBColor(0xf2, 0xf2, 0xf2))
            .bold_line_style(RGBColor(0xe4, 0xe4, 0xe4))
            .draw()?;
        let legend_done = std::cell::Cell::new([false; 3]);
        for p in plots {
            if p.polygon_local.len() < 3 {
                continue;
            }
            let f = p.flag();
            let col = flag_color(f);
            let ring: Vec<(f64, f64)> = p.polygon_local.iter().map(|q| (q[0], q[1])).collect();
            let s = c.draw_series(std::iter::once(Polygon::new(
                ring.clone(),
                col.mix(0.55).filled(),
            )))?;
            let mut done = legend_done.get();
            let i = f as usize;
            if !done[i] {
                done[i] = true;
                legend_done.set(done);
                s.label(f.as_str()).legend(move |(x, y)| {
                    Rectangle::new(
                        [
                            (x, y - 5 * SCALE as i32),
                            (x + 14 * SCALE as i32, y + 5 * SCALE as i32),
                        ],
                        col.mix(0.55).filled(),
                    )
                });
            }
            let mut closed = ring.clone();
            closed.push(ring[0]);
            c.draw_series(std::iter::once(PathElement::new(closed, stroke(BLACK, 1))))?;
            let (sx, sy) = ring.iter().fold((0.0, 0.0), |a, q| (a.0 + q.0, a.1 + q.1));
            let n = ring.len() as f64;
            c.draw_series(std::iter::once(Text::new(
                p.id.clone(),
                (sx / n, sy / n),
                font(12).pos(Pos::new(HPos::Center, VPos::Center)),
            )))?;
        }
        north_and_scale(&mut c, &l)?;
        c.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(font(11))
            .legend_area_size(26 * SCALE)
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(0xcc, 0xcc, 0xcc))
            .draw()?;
        Ok(())
    })
}

/// At most this many cells across a drawn change map: finer grids are averaged in blocks
/// (a 3 mm grid of a 3 m plot would be 1000 cells, far more than the pixels).
const MAX_CELLS: usize = 320;

/// Average `cm` in square blocks so neither side exceeds [`MAX_CELLS`].
fn coarsen(cm: &ChangeMap) -> (usize, usize, usize, Vec<f32>) {
    let k = cm.nx.max(cm.ny).div_ceil(MAX_CELLS).max(1);
    let (nx, ny) = (cm.nx.div_ceil(k), cm.ny.div_ceil(k));
    let mut sum = vec![0f64; nx * ny];
    let mut cnt = vec![0u32; nx * ny];
    for iy in 0..cm.ny {
        for ix in 0..cm.nx {
            if let Some(v) = cm.get(ix, iy) {
                let j = (iy / k) * nx + ix / k;
                sum[j] += f64::from(v);
                cnt[j] += 1;
            }
        }
    }
    let out = sum
        .iter()
        .zip(&cnt)
        .map(|(s, &n)| {
            if n > 0 {
                (*s / f64::from(n)) as f32
            } else {
                f32::NAN
            }
        })
        .collect();
    (k, nx, ny, out)
}

/// The colour range in cm: from min(0, 2nd percentile) to the 98th percentile, so a few
/// outliers (a stake, a bird) do not wash out the canopy.
pub fn color_range_cm(values_m: &[f32]) -> (f64, f64) {
    let mut v: Vec<f64> = values_m
        .iter()
        .filter(|x| x.is_finite())
        .map(|&x| f64::from(x) * 100.0)
        .collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let lo = q(0.02).min(0.0);
    let hi = q(0.98).max(lo + 1.0);
    (lo, hi)
}

/// A plot's Δz change map: cells coloured by Δz (cm, viridis), no-data cells light grey,
/// the plot outline on top, a colour scale in cm at the right.
pub fn change_map(plot: &PlotView, cm: &ChangeMap) -> Result<Vec<u8>> {
    let (k, nx, ny, cells) = coarsen(cm);
    let cell = cm.cell_m * k as f64;
    let (lo, hi) = color_range_cm(&cm.dz_m);
    let grid_ext = [
        cm.x0_m,
        cm.x0_m + cm.cell_m * cm.nx as f64,
        cm.y0_m,
        cm.y0_m + cm.cell_m * cm.ny as f64,
    ];
    let ext = extent(plot.polygon_local.iter())
        .map(|e| {
            [
                e[0].min(grid_ext[0]),
                e[1].max(grid_ext[1]),
                e[2].min(grid_ext[2]),
                e[3].max(grid_ext[3]),
            ]
        })
        .unwrap_or(grid_ext);
    let bar_w = 110;
    let l = layout(pad(ext, 0.08), 520, 220, 620, bar_w);
    png(l.w, l.h, "change map", |root| {
        root.fill(&WHITE)?;
        let (left, right) = root.split_horizontally((l.w - bar_w) * SCALE);
        let mut c = ChartBuilder::on(&left)
            .margin(MARGIN * SCALE)
            .x_label_area_size(X_LABELS * SCALE)
            .y_label_area_size(Y_LABELS * SCALE)
            .build_cartesian_2d(l.x.clone(), l.y.clone())?;
        c.configure_mesh()
            .x_desc("east (m)")
            .y_desc("north (m)")
            .label_style(font(11))
            .axis_desc_style(font(12))
            .disable_mesh()
            .draw()?;
        let nodata = RGBColor(0xe6, 0xe6, 0xe6);
        c.draw_series(
            (0..ny)
                .flat_map(|iy| (0..nx).map(move |ix| (ix, iy)))
                .map(|(ix, iy)| {
                    let v = cells[iy * nx + ix];
                    let col = if v.is_finite() {
                        ViridisRGB::get_color_normalized(f64::from(v) * 100.0, lo, hi)
                    } else {
                        nodata
                    };
                    let x = cm.x0_m + ix as f64 * cell;
                    let y = cm.y0_m + iy as f64 * cell;
                    Rectangle::new([(x, y), (x + cell, y + cell)], col.filled())
                }),
        )?;
        if plot.polygon_local.len() >= 3 {
            let mut ring: Vec<(f64, f64)> =
                plot.polygon_local.iter().map(|q| (q[0], q[1])).collect();
            ring.push(ring[0]);
            c.draw_series(std::iter::once(PathElement::new(
                ring.clone(),
                stroke(WHITE, 4),
            )))?;
            c.draw_series(std::iter::once(PathElement::new(ring, stroke(BLACK, 2))))?;
        }
        north_and_scale(&mut c, &l)?;
        // The colour scale: a thin chart whose y axis is Δz in cm.
        let mut b = ChartBuilder::on(&right)
            .margin_top(MARGIN * SCALE)
            .margin_bottom((MARGIN + X_LABELS) * SCALE)
            .margin_right(52 * SCALE)
            .y_label_area_size(0)
            .right_y_label_area_size(44 * SCALE)
            .build_cartesian_2d(0.0..1.0, lo..hi)?;
        let steps = 120;
        b.draw_series((0..steps).map(|i| {
            let a = lo + (hi - lo) * f64::from(i) / f64::from(steps);
            let z = lo + (hi - lo) * f64::from(i + 1) / f64::from(steps);
            Rectangle::new(
                [(0.0, a), (1.0, z)],
                ViridisRGB::get_color_normalized(0.5 * (a + z), lo, hi).filled(),
            )
        }))?;
        b.configure_mesh()
            .disable_x_mesh()
            .disable_y_mesh()
            .disable_x_axis()
            .y_desc("Δz (cm)")
            .y_label_formatter(&|y| tick(*y, hi - lo))
            .label_style(font(11))
            .axis_desc_style(font(12))
            .draw()?;
        Ok(())
    })
}

/// `plot.flag()` colour for CSS/legend use, re-exported for the page builder.
pub fn css_color(f: Flag) -> String {
    let c = flag_color(f);
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::charts::tests::{count, decode};

    #[test]
    fn layout_keeps_one_metre_square() {
        // 20 m × 5 m at 760 px wide: 38 px/m, 190 px tall — inside the bounds, no widening.
        let l = layout([0.0, 20.0, 0.0, 5.0], 760, 100, 800, 0);
        let plot_h = l.h - 2 * MARGIN - X_LABELS;
        let sx = 760.0 / (l.x.end - l.x.start);
        let sy = f64::from(plot_h) / (l.y.end - l.y.start);
        assert!((sx - sy).abs() / sx < 0.01, "px/m x {sx} vs y {sy}");
        assert_eq!(plot_h, 190);
        // Very flat: height clamps, y widens to keep the scale.
        let l = layout([0.0, 100.0, 0.0, 1.0], 760, 200, 800, 0);
        let plot_h = f64::from(l.h - 2 * MARGIN - X_LABELS);
        let (sx, sy) = (
            760.0 / (l.x.end - l.x.start),
            plot_h / (l.y.end - l.y.start),
        );
        assert!((sx - sy).abs() / sx < 0.01, "px/m x {sx} vs y {sy}");
        assert!((l.x.end - l.x.start - 100.0).abs() < 1e-9);
    }

    #[test]
    fn scale_bar_lengths_are_nice() {
        assert_eq!(nice_length(50.0), 10.0);
        assert_eq!(nice_length(12.0), 2.0);
        assert_eq!(nice_length(30.0), 5.0);
        assert!((nice_length(1.2) - 0.2).abs() < 1e-12);
        assert_eq!(fmt_len(0.2), "20 cm");
        assert_eq!(fmt_len(5.0), "5 m");
    }

    #[test]
    fn colour_range_ignores_outliers() {
        let mut v: Vec<f32> = (0..1000).map(|i| i as f32 * 0.0003).collect(); // 0–30 cm
        v.push(5.0); // a 5 m outlier
        v.push(f32::NAN);
        let (lo, hi) = color_range_cm(&v);
        assert_eq!(lo, 0.0);
        assert!((hi - 29.4).abs() < 0.5, "hi {hi}");
    }

    #[test]
    fn coarsen_averages_blocks() {
        let cm = ChangeMap {
            date: chrono::NaiveDate::from_ymd_opt(2026, 6, 1).expect("d"),
            x0_m: 0.0,
            y0_m: 0.0,
            cell_m: 0.003,
            nx: 640,
            ny: 2,
            dz_m: (0..1280)
                .map(|i| if i % 2 == 0 { 0.1 } else { 0.3 })
                .collect(),
        };
        let (k, nx, ny, cells) = coarsen(&cm);
        assert_eq!((k, nx, ny), (2, 320, 1));
        assert!(cells.iter().all(|&c| (c - 0.2).abs() < 1e-6));
    }

    fn square(id: &str, x: f64, flag: Flag) -> PlotView {
        let mut p = crate::report::tests::plot(id, x, 0.0);
        for w in &mut p.weeks {
            w.flag = flag;
        }
        p
    }

    #[test]
    fn field_map_colours_plots_by_flag() {
        let plots = vec![square("A", 0.0, Flag::None), square("B", 4.0, Flag::Alert)];
        let (_, _, rgb) = decode(&field_map(&plots).expect("map"));
        let blend = |c: RGBColor| {
            let m = |v: u8| ((f64::from(v) * 0.55 + 255.0 * 0.45).round()) as u8;
            RGBColor(m(c.0), m(c.1), m(c.2))
        };
        // Plot fill colours are blended with white at 55 %; allow ±1 for rounding.
        let near = |c: RGBColor| {
            rgb.chunks_exact(3)
                .filter(|p| {
                    (i16::from(p[0]) - i16::from(c.0)).abs() <= 1
                        && (i16::from(p[1]) - i16::from(c.1)).abs() <= 1
                        && (i16::from(p[2]) - i16::from(c.2)).abs() <= 1
                })
                .count()
        };
        let green = near(blend(flag_color(Flag::None)));
        let red = near(blend(flag_color(Flag::Alert)));
        let amber = near(blend(flag_color(Flag::Watch)));
        assert!(green > 5000 && red > 5000, "green {green}, red {red}");
        // The two plots have the same area, so the same number of pixels (labels aside).
        let ratio = green as f64 / red as f64;
        assert!((0.9..1.1).contains(&ratio), "ratio {ratio}");
        assert_eq!(amber, 0);
        let _ = count;
    }

    #[test]
    fn change_map_draws_data_and_nodata() {
        let p = crate::report::tests::plot("A", 0.0, 0.0);
        let cm = p.change_map.clone().expect("cm");
        let (w, h, rgb) = decode(&change_map(&p, &cm).expect("png"));
        assert!(w > 0 && h > 0);
        // The fixture has a no-data hole: light grey cells must be present.
        assert!(count(&rgb, RGBColor(0xe6, 0xe6, 0xe6)) > 100);
        // And viridis' top colour (98th percentile and above) appears.
        let top = ViridisRGB::get_color_normalized(1.0, 0.0, 1.0);
        assert!(count(&rgb, top) > 100);
    }
}
