//! PNG figures of a run, the ones a reader of the paper looks for:
//! trajectories with obstacles (Fig. 2), close-ups of each avoidance
//! (Fig. 3), tracking error (Fig. 4), h per follower × obstacle (Fig. 5) and
//! control input against the nominal law (Fig. 6).
//!
//! Drawn from the recorder's decimated [`PlotSeries`] with plotters; the font
//! (DejaVu Sans) is compiled in so no system font library is needed.

use std::path::Path;
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;

use scenario::Scenario;
use swarm::record::{PlotSeries, RunMetrics};

static FONT: Once = Once::new();

/// Register the compiled-in DejaVu Sans as plotters' "sans-serif" (once).
pub fn register_font() {
    FONT.call_once(|| {
        // The bytes are a valid TrueType font shipped in the repository; a
        // failure here would only mean text-less figures, so it is ignored.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("../../assets/DejaVuSans.ttf"),
        );
    });
}

/// Colours per follower (cycled for large swarms).
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 189),
    RGBColor(217, 83, 25),
    RGBColor(237, 177, 32),
    RGBColor(126, 47, 142),
    RGBColor(119, 172, 48),
    RGBColor(77, 190, 238),
    RGBColor(162, 20, 47),
    RGBColor(80, 80, 80),
];

/// The colour of follower `i` (0-based) in every figure.
pub(crate) fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("{e}")
}

/// A fault interval to shade: start and end (None: to the end) in seconds.
pub type FaultSpan = (f64, Option<f64>);

/// Draw every figure into `dir` (created by the caller). Fault intervals
/// are shaded grey in the time plots (Figs. 4–6).
pub fn draw_all(
    scenario: &Scenario,
    metrics: &RunMetrics,
    faults: &[FaultSpan],
    dir: &Path,
) -> Result<()> {
    register_font();
    let s = &metrics.series;
    if s.t.len() < 2 {
        return Ok(());
    }
    let end = *s.t.last().unwrap_or(&0.0);
    let spans: Vec<(f64, f64)> = faults
        .iter()
        .map(|&(a, b)| (a, b.unwrap_or(end).min(end)))
        .filter(|(a, b)| b > a)
        .collect();
    draw(dir, "fig2_trajectories.png", |p| {
        trajectories(scenario, s, p)
    })?;
    if !s.obstacle_radius.is_empty() {
        draw(dir, "fig3_avoidance.png", |p| snapshots(s, p))?;
        draw(dir, "fig5_barrier_h.png", |p| barrier(s, &spans, p))?;
    }
    draw(dir, "fig4_tracking_error.png", |p| tracking(s, &spans, p))?;
    draw(dir, "fig6_control_input.png", |p| control(s, &spans, p))?;
    Ok(())
}

/// Draw `dir/name` with `figure`: the file is created new
/// ([`swarm::outfile::create`]: never an existing file, never through a
/// link) for the plotting backend to fill, and removed if drawing fails (a
/// full disk leaves no torn PNG).
fn draw(dir: &Path, name: &str, figure: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let path = dir.join(name);
    swarm::outfile::create(&path).with_context(|| format!("creating {}", path.display()))?;
    figure(&path).map_err(|e| {
        let _ = std::fs::remove_file(&path);
        e.context(format!("drawing {}", path.display()))
    })
}

/// Grey bands over the fault intervals, from `lo` to `hi` on the y axis.
fn fault_bands(
    spans: &[(f64, f64)],
    lo: f64,
    hi: f64,
) -> impl Iterator<Item = Rectangle<(f64, f64)>> + '_ {
    spans
        .iter()
        .map(move |&(a, b)| Rectangle::new([(a, lo), (b, hi)], BLACK.mix(0.12).filled()))
}

fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Intervals [t0, t1] where `active` holds, for shading.
fn intervals(t: &[f64], active: &[bool]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start: Option<f64> = None;
    for (k, (&tk, &a)) in t.iter().zip(active).enumerate() {
        match (a, start) {
            (true, None) => start = Some(if k > 0 { t[k - 1] } else { tk }),
            (false, Some(s0)) => {
                out.push((s0, tk));
                start = None;
            }
            _ => {}
        }
    }
    if let (Some(s0), Some(&last)) = (start, t.last()) {
        out.push((s0, last));
    }
    out
}

/// Union over followers of the "safety filter active" intervals.
fn any_active(s: &PlotSeries) -> Vec<(f64, f64)> {
    let n = s.t.len();
    let mut any = vec![false; n];
    for a in &s.qp_active {
        for (k, &x) in a.iter().enumerate().take(n) {
            any[k] |= x;
        }
    }
    intervals(&s.t, &any)
}

/// Fig. 2: 3-D trajectories, leader, obstacles (moving ones at a few times).
fn trajectories(scenario: &Scenario, s: &PlotSeries, path: &Path) -> Result<()> {
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let xs = s.p.iter().flatten().chain(&s.leader).map(|p| p[0]);
    let ys = s.p.iter().flatten().chain(&s.leader).map(|p| p[1]);
    let zs = s.p.iter().flatten().chain(&s.leader).map(|p| p[2]);
    let (x0, x1) = bounds(xs);
    let (y0, y1) = bounds(ys);
    let (z0, z1) = bounds(zs);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: trajectories (Fig. 2)", scenario.name),
            ("sans-serif", 28),
        )
        .margin(20)
        // plotters' 3-D y axis is vertical: plot (x, altitude z, y).
        .build_cartesian_3d(x0..x1, z0..z1, y0..y1)
        .map_err(err)?;
    chart.with_projection(|mut pb| {
        pb.yaw = 0.6;
        pb.pitch = 0.25;
        pb.scale = 0.85;
        pb.into_matrix()
    });
    chart
        .configure_axes()
        .x_labels(6)
        .y_labels(6)
        .z_labels(6)
        .draw()
        .map_err(err)?;
    // Obstacles: three great circles per sphere, at up to 4 instants if moving.
    for (j, centres) in s.obstacles.iter().enumerate() {
        let r = s.obstacle_radius[j];
        let moving = centres.windows(2).any(|w| w[0] != w[1]);
        let picks: Vec<usize> = if moving {
            (0..4).map(|q| q * (centres.len() - 1) / 3).collect()
        } else {
            vec![0]
        };
        for &k in &picks {
            let c = centres[k];
            for plane in 0..3 {
                let pts = (0..=48).map(|q| {
                    let a = q as f64 / 48.0 * std::f64::consts::TAU;
                    let (u, v) = (r * a.cos(), r * a.sin());
                    let p = match plane {
                        0 => [c[0] + u, c[1] + v, c[2]],
                        1 => [c[0] + u, c[1], c[2] + v],
                        _ => [c[0], c[1] + u, c[2] + v],
                    };
                    (p[0], p[2], p[1])
                });
                chart
                    .draw_series(LineSeries::new(pts, BLACK.mix(0.35)))
                    .map_err(err)?;
            }
        }
        if moving {
            chart
                .draw_series(LineSeries::new(
                    centres.iter().map(|c| (c[0], c[2], c[1])),
                    BLACK.mix(0.5),
                ))
                .map_err(err)?;
        }
    }
    chart
        .draw_series(LineSeries::new(
            s.leader.iter().map(|p| (p[0], p[2], p[1])),
            BLACK.stroke_width(2),
        ))
        .map_err(err)?
        .label("leader")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    for (i, p) in s.p.iter().enumerate() {
        let c = colour(i);
        chart
            .draw_series(LineSeries::new(
                p.iter().map(|p| (p[0], p[2], p[1])),
                c.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("UAV {}", i + 1))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 3: top views (x–y) around the closest approach to each obstacle.
fn snapshots(s: &PlotSeries, path: &Path) -> Result<()> {
    let m = s.obstacle_radius.len();
    let cols = m.clamp(1, 3);
    let rows = m.div_ceil(cols);
    let root = BitMapBackend::new(path, (560 * cols as u32, 520 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((rows, cols));
    for (j, panel) in panels.iter().enumerate().take(m) {
        // Sample of the closest approach over all followers.
        let mut best = (f64::INFINITY, 0usize);
        for hi in &s.h {
            for (k, &h) in hi[j].iter().enumerate() {
                if h < best.0 {
                    best = (h, k);
                }
            }
        }
        let k_star = best.1;
        let t_star = s.t[k_star];
        let (ta, tb) = (t_star - 10.0, t_star + 10.0);
        let window: Vec<usize> = (0..s.t.len())
            .filter(|&k| s.t[k] >= ta && s.t[k] <= tb)
            .collect();
        draw_snapshot(s, panel, j, k_star, &window)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

fn draw_snapshot(
    s: &PlotSeries,
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    j: usize,
    k_star: usize,
    window: &[usize],
) -> Result<()> {
    let c = s.obstacles[j][k_star];
    let r = s.obstacle_radius[j];
    let half = (3.0 * r).max(12.0);

    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "obstacle {}, t = {:.1} s ± 10 s, min h = {:.2} m² (circles: section at each UAV's altitude)",
                j + 1,
                s.t[k_star],
                s.h.iter().map(|h| h[j][k_star]).fold(f64::INFINITY, f64::min),
            ),
            ("sans-serif", 13),
        )
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(c[0] - half..c[0] + half, c[1] - half..c[1] + half)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    // The sphere's outline seen from above (grey disk), and for each
    // follower, in its colour, the sphere's horizontal section at that
    // follower's altitude at the marked instant: a follower's marker must lie
    // outside its own circle (a follower passing over or under the sphere
    // may cross the grey disk).
    let ring = |radius: f64| -> Vec<(f64, f64)> {
        (0..=64)
            .map(|q| {
                let a = q as f64 / 64.0 * std::f64::consts::TAU;
                (c[0] + radius * a.cos(), c[1] + radius * a.sin())
            })
            .collect()
    };
    chart
        .draw_series(std::iter::once(Polygon::new(
            ring(r),
            BLACK.mix(0.12).filled(),
        )))
        .map_err(err)?;
    for (i, p) in s.p.iter().enumerate() {
        let dz = p[k_star][2] - c[2];
        if dz.abs() < r {
            let cut = (r * r - dz * dz).sqrt();
            chart
                .draw_series(LineSeries::new(
                    ring(cut),
                    colour(i).mix(0.8).stroke_width(1),
                ))
                .map_err(err)?;
        }
    }
    for (i, p) in s.p.iter().enumerate() {
        let col = colour(i);
        chart
            .draw_series(LineSeries::new(
                window.iter().map(|&k| (p[k][0], p[k][1])),
                col.stroke_width(2),
            ))
            .map_err(err)?;
        let q = p[k_star];
        chart
            .draw_series(std::iter::once(Circle::new((q[0], q[1]), 4, col.filled())))
            .map_err(err)?;
    }
    Ok(())
}

/// Fig. 4: tracking error per follower, with the intervals where the safety
/// filter modified the input shaded.
fn tracking(s: &PlotSeries, spans: &[(f64, f64)], path: &Path) -> Result<()> {
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (t0, t1) = (s.t[0], *s.t.last().unwrap_or(&1.0));
    let (_, e1) = bounds(s.err.iter().flatten().copied());
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "tracking error |p_i - (p_0 + p_i*)| (Fig. 4; red: safety filter active, grey: faults)",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(t0..t1, 0.0..e1.max(0.2))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("error (m)")
        .draw()
        .map_err(err)?;
    let top = e1.max(0.2);
    chart
        .draw_series(
            any_active(s)
                .into_iter()
                .map(|(a, b)| Rectangle::new([(a, 0.0), (b, top)], RED.mix(0.15).filled())),
        )
        .map_err(err)?;
    chart
        .draw_series(fault_bands(spans, 0.0, top))
        .map_err(err)?;
    for (i, e) in s.err.iter().enumerate() {
        let c = colour(i);
        chart
            .draw_series(LineSeries::new(
                s.t.iter().copied().zip(e.iter().copied()),
                c.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("UAV {}", i + 1))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 5: h_ij(t) per obstacle, one panel each, every follower a line.
/// The y axis is clipped so the approach to h = 0 stays visible.
fn barrier(s: &PlotSeries, spans: &[(f64, f64)], path: &Path) -> Result<()> {
    let m = s.obstacle_radius.len();
    let cols = m.clamp(1, 3);
    let rows = m.div_ceil(cols);
    let root = BitMapBackend::new(path, (500 * cols as u32, 330 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (t0, t1) = (s.t[0], *s.t.last().unwrap_or(&1.0));
    for (j, panel) in root.split_evenly((rows, cols)).iter().enumerate().take(m) {
        let min_h =
            s.h.iter()
                .flat_map(|h| h[j].iter().copied())
                .fold(f64::INFINITY, f64::min);
        let r = s.obstacle_radius[j];
        let cap = (20.0 * r * r).max(4.0 * min_h.max(0.0)).max(50.0);
        let lo = (min_h.min(0.0)) - 0.05 * cap;
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("h_i,{} (min {:.2} m²)", j + 1, min_h),
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(t0..t1, lo..cap)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(fault_bands(spans, lo, cap))
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                vec![(t0, 0.0), (t1, 0.0)],
                RED.stroke_width(1),
            ))
            .map_err(err)?;
        for (i, h) in s.h.iter().enumerate() {
            let c = colour(i);
            chart
                .draw_series(LineSeries::new(
                    s.t.iter().copied().zip(h[j].iter().map(|&v| v.min(cap))),
                    c.stroke_width(2),
                ))
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 6: applied input u (solid) against the nominal u_n (thin), per
/// follower (rows) and axis (columns).
fn control(s: &PlotSeries, spans: &[(f64, f64)], path: &Path) -> Result<()> {
    let n = s.u.len().min(8);
    let root = BitMapBackend::new(path, (1500, 260 * n as u32 + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (title, body) = root.split_vertically(40);
    title
        .titled(
            "control input u (thick) vs nominal u_n (thin) (Fig. 6)",
            ("sans-serif", 24),
        )
        .map_err(err)?;
    let (t0, t1) = (s.t[0], *s.t.last().unwrap_or(&1.0));
    let panels = body.split_evenly((n, 3));
    for i in 0..n {
        for axis in 0..3 {
            let panel = &panels[i * 3 + axis];
            let (lo, hi) = bounds(s.u[i].iter().chain(&s.u_nominal[i]).map(|u| u[axis]));
            let mut chart = ChartBuilder::on(panel)
                .caption(
                    format!("UAV {} u_{}", i + 1, ["x", "y", "z"][axis]),
                    ("sans-serif", 14),
                )
                .margin(6)
                .x_label_area_size(25)
                .y_label_area_size(45)
                .build_cartesian_2d(t0..t1, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(err)?;
            chart.draw_series(fault_bands(spans, lo, hi)).map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    s.t.iter()
                        .copied()
                        .zip(s.u_nominal[i].iter().map(|u| u[axis])),
                    BLACK.mix(0.6).stroke_width(1),
                ))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    s.t.iter().copied().zip(s.u[i].iter().map(|u| u[axis])),
                    colour(i).stroke_width(2),
                ))
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_cover_active_runs() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let a = [false, true, true, false, false, true];
        assert_eq!(intervals(&t, &a), vec![(0.0, 3.0), (4.0, 5.0)]);
    }

    #[test]
    fn bounds_pad_and_handle_constants() {
        assert_eq!(bounds([2.0, 2.0].into_iter()), (1.5, 2.5));
        let (lo, hi) = bounds([0.0, 10.0, f64::NAN].into_iter());
        assert!(lo < 0.0 && hi > 10.0);
    }
}
