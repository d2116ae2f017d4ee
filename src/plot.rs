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
fn agent_colour(i: usize, n: usize) -> RGBColor {
    let h = i as f64 / n.max(1) as f64;
    let c = HSLColor(h, 0.75, 0.45).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// Writes a PNG of `trajectory` in `scenario` to `path`.
pub fn trajectory_png(
    path: &Path,
    scenario: &Scenario,
    trajectory: &Trajectory,
    title: &str,
) -> Result<()> {
    let text = fonts_available();
    // Equal-aspect bounds over starts, goals, paths and obstacles, plus a margin.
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
    for frame in &trajectory.positions {
        for (i, p) in frame.iter().enumerate() {
            extend(*p, scenario.agents[i].radius);
        }
    }
    for s in &scenario.obstacles {
        let (a, b) = s.bounds();
        extend([a.x, a.y], 0.0);
        extend([b.x, b.y], 0.0);
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]) + 1.0;
    let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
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
