//! Trajectory figures: paths, starts, goals, obstacles and collisions of one episode.

use anyhow::{Context, Result};
use murmur_protocol::AgentStatus;
use murmur_world::{Scenario, Trajectory};
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::OnceLock;

/// Candidate fonts, in order of preference. Text is optional: without a font the figure is
/// drawn without captions and labels rather than not at all.
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers a system font with plotters once; reports whether text can be drawn.
pub fn fonts_available() -> bool {
    static LOADED: OnceLock<bool> = OnceLock::new();
    *LOADED.get_or_init(|| {
        for path in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// Distinct colours for up to many agents (hue wheel).
pub fn agent_colour(i: usize, n: usize) -> RGBColor {
    let h = i as f64 / n.max(1) as f64;
    let c = HSLColor(h, 0.75, 0.45).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// The centre and side, metres, of a square holding the starts, goals, paths (`frames` of
/// positions) and obstacles of an episode with a 0.5 m margin: equal aspect, so that a disk
/// stays a disk.
pub fn square_extent<'a>(
    scenario: &Scenario,
    frames: impl IntoIterator<Item = &'a [[f64; 2]]>,
) -> ([f64; 2], f64) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut extend = |p: [f64; 2], r: f64| {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k] - r);
            hi[k] = hi[k].max(p[k] + r);
        }
    };
    for a in &scenario.agents {
        extend(a.start, a.radius);
        extend(a.goal, a.radius);
    }
    for frame in frames {
        for (p, a) in frame.iter().zip(&scenario.agents) {
            extend(*p, a.radius);
        }
    }
    for s in &scenario.obstacles {
        let (a, b) = s.bounds();
        extend([a.x, a.y], 0.0);
        extend([b.x, b.y], 0.0);
    }
    if !lo[0].is_finite() {
        return ([0.0; 2], 1.0);
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]) + 1.0;
    ([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0], span)
}

/// Writes a PNG of `trajectory` in `scenario` to `path`.
pub fn trajectory_png(
    path: &Path,
    scenario: &Scenario,
    trajectory: &Trajectory,
    title: &str,
) -> Result<()> {
    let text = fonts_available();
    let (centre, span) = square_extent(scenario, trajectory.positions.iter().map(Vec::as_slice));
    let (x0, x1) = (centre[0] - span / 2.0, centre[0] + span / 2.0);
    let (y0, y1) = (centre[1] - span / 2.0, centre[1] + span / 2.0);

    let size = 900u32;
    let root =
        BitMapBackend::new(path, (size, size + if text { 40 } else { 0 })).into_drawing_area();
    root.fill(&WHITE).context("drawing background")?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(10);
    if text {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(30)
            .y_label_area_size(40);
    }
    let mut chart = builder
        .build_cartesian_2d(x0..x1, y0..y1)
        .context("building chart")?;
    if text {
        chart
            .configure_mesh()
            .light_line_style(WHITE.mix(0.0))
            .x_desc("x [m]")
            .y_desc("y [m]")
            .draw()?;
    }
    let px_per_m = chart.plotting_area().dim_in_pixel().0 as f64 / span;

    for s in &scenario.obstacles {
        let pts: Vec<(f64, f64)> = s.outline().iter().map(|v| (v.x, v.y)).collect();
        chart.draw_series(std::iter::once(Polygon::new(
            pts,
            RGBColor(90, 90, 90).filled(),
        )))?;
    }
    let n = scenario.agents.len();
    for (i, a) in scenario.agents.iter().enumerate() {
        let colour = agent_colour(i, n);
        let path: Vec<(f64, f64)> = trajectory
            .positions
            .iter()
            .map(|f| (f[i][0], f[i][1]))
            .collect();
        chart.draw_series(LineSeries::new(path, colour.stroke_width(2)))?;
        let r_px = ((a.radius * px_per_m).round() as i32).max(2);
        chart.draw_series(std::iter::once(Circle::new(
            (a.start[0], a.start[1]),
            r_px,
            colour.stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(Cross::new(
            (a.goal[0], a.goal[1]),
            5,
            colour.stroke_width(2),
        )))?;
        if let (Some(last), Some(status)) =
            (trajectory.positions.last(), trajectory.final_status.get(i))
        {
            let p = (last[i][0], last[i][1]);
            let style = match status {
                AgentStatus::Collided => RED.filled(),
                AgentStatus::Crashed => BLACK.filled(),
                _ => colour.mix(0.35).filled(),
            };
            chart.draw_series(std::iter::once(Circle::new(p, r_px, style)))?;
            if *status == AgentStatus::Collided {
                chart.draw_series(std::iter::once(Cross::new(
                    p,
                    r_px.max(6),
                    BLACK.stroke_width(3),
                )))?;
            }
        }
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// One cell of the Fig. 5 heatmap: a pair scenario at lateral offset x and speed v, and the
/// NCR the policy reached there.
#[derive(Debug, Clone, PartialEq)]
pub struct NcrCell {
    pub scenario: String,
    pub offset_m: f64,
    pub speed: f64,
    pub ncr: f64,
}

/// The cells of `rows` of `policy` that are pair scenarios with an NCR.
pub fn ncr_cells(rows: &[crate::report::Row], policy: &str) -> Vec<NcrCell> {
    rows.iter()
        .filter(|r| r.policy == policy && r.scenario.starts_with("pair-"))
        .filter_map(|r| {
            let num = |k: &str| r.params.get(k).and_then(|v| v.parse::<f64>().ok());
            Some(NcrCell {
                scenario: r.scenario.clone(),
                offset_m: num("offset_m")?,
                speed: num("v_pref")?,
                ncr: r.scores.ncr?,
            })
        })
        .collect()
}

/// Paper Fig. 5: one panel per pair scenario (parallel, opposite), offset x across, speed v
/// up, each cell coloured and labelled with its NCR (0 white … 1 dark blue).
pub fn ncr_heatmap_png(path: &Path, cells: &[NcrCell], title: &str) -> Result<()> {
    let text = fonts_available();
    // Panels in the order the rows came (the suite puts pair-parallel, the paper's case 1, first).
    let mut panels: Vec<String> = Vec::new();
    for c in cells {
        if !panels.contains(&c.scenario) {
            panels.push(c.scenario.clone());
        }
    }
    let mut xs: Vec<f64> = cells.iter().map(|c| c.offset_m).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    let mut vs: Vec<f64> = cells.iter().map(|c| c.speed).collect();
    vs.sort_by(f64::total_cmp);
    vs.dedup();
    if panels.is_empty() {
        anyhow::bail!("no pair-scenario rows with an NCR to draw");
    }
    let (pw, ph) = (420u32, 360u32);
    let top = if text { 50 } else { 0 };
    let root = BitMapBackend::new(path, (pw * panels.len() as u32, ph + top)).into_drawing_area();
    root.fill(&WHITE).context("drawing background")?;
    if text {
        root.draw(&Text::new(title, (12, 12), ("sans-serif", 22)))?;
    }
    let body = root.margin(top, 0, 0, 0);
    let areas = body.split_evenly((1, panels.len()));
    for (panel, area) in panels.iter().zip(&areas) {
        let mut b = ChartBuilder::on(area);
        b.margin(12);
        if text {
            b.caption(panel, ("sans-serif", 18))
                .x_label_area_size(36)
                .y_label_area_size(56);
        }
        let mut chart = b
            .build_cartesian_2d(0.0..xs.len() as f64, 0.0..vs.len() as f64)
            .context("building heatmap")?;
        if text {
            let x_names = xs.clone();
            let v_names = vs.clone();
            chart
                .configure_mesh()
                .disable_mesh()
                .x_labels(xs.len() * 2 + 1)
                .y_labels(vs.len() * 2 + 1)
                .x_label_formatter(&|x| label_at(*x, &x_names, "x = ", " m"))
                .y_label_formatter(&|y| label_at(*y, &v_names, "v = ", " m/s"))
                .draw()?;
        }
        for c in cells.iter().filter(|c| &c.scenario == panel) {
            let (Some(i), Some(j)) = (
                xs.iter().position(|&x| x == c.offset_m),
                vs.iter().position(|&v| v == c.speed),
            ) else {
                continue;
            };
            let (i, j) = (i as f64, j as f64);
            let t = c.ncr.clamp(0.0, 1.0);
            let shade = |lo: f64, hi: f64| (lo + (hi - lo) * t).round() as u8;
            let fill = RGBColor(shade(255.0, 8.0), shade(255.0, 48.0), shade(255.0, 107.0));
            chart.draw_series(std::iter::once(Rectangle::new(
                [(i, j), (i + 1.0, j + 1.0)],
                fill.filled(),
            )))?;
            if text {
                let ink = if t > 0.5 { WHITE } else { BLACK };
                chart.draw_series(std::iter::once(Text::new(
                    format!("NCR {:.2}", c.ncr),
                    (i + 0.28, j + 0.55),
                    ("sans-serif", 18).into_font().color(&ink),
                )))?;
            }
        }
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Axis label of the cell centred at `pos` (cells span [k, k+1)); empty between centres.
fn label_at(pos: f64, values: &[f64], prefix: &str, unit: &str) -> String {
    let k = pos - 0.5;
    if (k - k.round()).abs() > 1e-6 || k < 0.0 {
        return String::new();
    }
    values
        .get(k.round() as usize)
        .map_or(String::new(), |v| format!("{prefix}{v}{unit}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heatmap_labels_sit_at_cell_centres_only() {
        let v = [0.2, 1.0];
        assert_eq!(label_at(0.5, &v, "v = ", " m/s"), "v = 0.2 m/s");
        assert_eq!(label_at(1.5, &v, "v = ", " m/s"), "v = 1 m/s");
        assert_eq!(label_at(1.0, &v, "v = ", ""), "");
        assert_eq!(label_at(2.5, &v, "v = ", ""), "");
        assert_eq!(label_at(-0.5, &v, "v = ", ""), "");
    }

    #[test]
    fn a_heatmap_without_pair_rows_is_an_error_not_an_empty_png() {
        let p = std::env::temp_dir().join(format!("murmur-empty-{}.png", std::process::id()));
        assert!(ncr_heatmap_png(&p, &[], "t").is_err());
        assert!(!p.exists());
    }
}
