//! The in-process run with its `run.mcap` (multi-process runs: the plant
//! writes it). The file is written on a thread of its own
//! ([`recording::Mcap`]); a file that cannot be written is reported (the
//! summary's `output_errors`) and the run's other results stand.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use scenario::Scenario;
use swarm::inprocess::{self, InProcessError, InProcessOutcome};
use swarm::tap::Tap;

/// [`inprocess::run`], writing `out_dir/run.mcap` too when the scenario's
/// `[output] mcap` is on; the second value: why `run.mcap` is not written.
pub fn in_process(
    scenario: &Scenario,
    out_dir: &Path,
    progress: impl FnMut(u64, u64),
    stop: &AtomicBool,
) -> Result<(InProcessOutcome, Option<String>), InProcessError> {
    let mut mcap = recording::McapOutput::start(out_dir, scenario, || {});
    let o = inprocess::run_with(
        scenario,
        out_dir,
        progress,
        stop,
        mcap.mcap().map(|m| m as &mut dyn Tap),
    )?;
    let mcap_error = mcap.finish(&o.faults);
    Ok((o, mcap_error))
}

/// A top view (x–y) of the `/scene` of an MCAP file, read back from the
/// file: every UAV's and the leader's path, and every obstacle's safety
/// circle where it was last, as a PNG.
pub fn preview(mcap_path: &Path, png: &Path) -> anyhow::Result<()> {
    use anyhow::Context;
    use plotters::prelude::*;
    use serde_json::Value;

    let bytes = std::fs::read(mcap_path).with_context(|| format!("{}", mcap_path.display()))?;
    let scenes = recording::messages(&bytes, mcap_path, "/scene")?;
    anyhow::ensure!(
        !scenes.is_empty(),
        "{}: no /scene messages",
        mcap_path.display()
    );
    let xy = |p: &Value| Some((p["x"].as_f64()?, p["y"].as_f64()?));
    // Entity id → path (spheres or cubes: the first primitive's position).
    let mut paths: std::collections::BTreeMap<String, Vec<(f64, f64)>> = Default::default();
    let mut obstacles: Vec<((f64, f64), f64)> = Vec::new();
    for (k, s) in scenes.iter().enumerate() {
        let last = k + 1 == scenes.len();
        for e in s["entities"].as_array().into_iter().flatten() {
            let id = e["id"].as_str().unwrap_or_default();
            let prim = e["spheres"][0].as_object().or(e["cubes"][0].as_object());
            let Some(prim) = prim else { continue };
            let Some(p) = xy(&prim["pose"]["position"]) else {
                continue;
            };
            if id.starts_with("obstacle/") {
                if last {
                    let r = prim["size"]["x"].as_f64().unwrap_or(0.0) / 2.0;
                    obstacles.push((p, r));
                }
            } else if id.starts_with("uav/") || id == "leader" {
                paths.entry(id.to_string()).or_default().push(p);
            }
        }
    }
    let pts = paths.values().flatten().copied().chain(
        obstacles
            .iter()
            .flat_map(|&((x, y), r)| [(x - r, y - r), (x + r, y + r)]),
    );
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for (x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        lo = (lo.0.min(x), lo.1.min(y));
        hi = (hi.0.max(x), hi.1.max(y));
    }
    anyhow::ensure!(lo.0.is_finite(), "{}: nothing to draw", mcap_path.display());
    // Equal scales on both axes.
    let half = ((hi.0 - lo.0).max(hi.1 - lo.1) / 2.0).max(1.0) * 1.05;
    let c = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
    crate::figures::register_font();
    let plot_err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("plotting: {e:?}");
    let root = BitMapBackend::new(png, (800, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("run.mcap /scene, top view (x–y, m)", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(46)
        .build_cartesian_2d(c.0 - half..c.0 + half, c.1 - half..c.1 + half)
        .map_err(|e| plot_err(&e))?;
    chart.configure_mesh().draw().map_err(|e| plot_err(&e))?;
    for &((x, y), r) in &obstacles {
        let circle: Vec<(f64, f64)> = (0..=64)
            .map(|k| {
                let a = k as f64 / 64.0 * std::f64::consts::TAU;
                (x + r * a.cos(), y + r * a.sin())
            })
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(circle, RED.mix(0.2).filled())))
            .map_err(|e| plot_err(&e))?;
    }
    for (id, path) in &paths {
        let colour = match id
            .strip_prefix("uav/")
            .and_then(|i| i.parse::<usize>().ok())
        {
            Some(i) => crate::figures::colour(i.saturating_sub(1)),
            None => BLACK,
        };
        chart
            .draw_series(LineSeries::new(
                path.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| plot_err(&e))?
            .label(id.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_err(&e))?;
    root.present().map_err(|e| plot_err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One second of the paper run in-process: run.mcap is written and its
    /// scene previews as a PNG.
    #[test]
    fn in_process_run_writes_run_mcap_and_previews_it() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        let mut s = scenario::load(&path).expect("paper scenario");
        s.duration = 1.0;
        let dir = tempfile::tempdir().expect("temp dir");
        let (o, mcap_error) =
            in_process(&s, dir.path(), |_, _| {}, &AtomicBool::new(false)).expect("run");
        assert_eq!(mcap_error, None);
        assert!(o.completed);
        let mcap = dir.path().join(recording::FILE_NAME);
        let bytes = std::fs::read(&mcap).expect("run.mcap");
        let c = recording::contents(&bytes, &mcap).expect("readable");
        assert_eq!(c.channels["/scene"], ("foxglove.SceneUpdate".into(), 10));
        assert_eq!(c.time_ns, Some((0, 900_000_000)));
        let png = dir.path().join("preview.png");
        preview(&mcap, &png).expect("preview");
        assert!(std::fs::metadata(&png).expect("png").len() > 1000);

        s.output.mcap = false;
        let dir = tempfile::tempdir().expect("temp dir");
        in_process(&s, dir.path(), |_, _| {}, &AtomicBool::new(false)).expect("run");
        assert!(!dir.path().join(recording::FILE_NAME).exists());
    }
}
