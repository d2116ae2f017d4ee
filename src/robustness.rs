//! `murmur eval --suite robustness`: how each policy holds up as the channel degrades
//! (architecture §13). From the rows of one evaluation it draws SR (solid) and CR (dashed)
//! against the uniform loss and against the disk range, one figure per scenario, and writes
//! robustness.md: an SR matrix (policy × channel) per scenario and every figure in full.

use crate::plot::fonts_available;
use crate::report::Row;
use anyhow::{Context, Result};
use murmur_world::channel::Model;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The two sweeps of the suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Uniform loss, %: `ideal` is 0, `drop:P` is 100·P.
    Loss,
    /// Disk range, m (`disk:R` only).
    Range,
}

impl Axis {
    /// Where `row` sits on this axis, if it belongs to the sweep.
    pub fn x(self, row: &Row) -> Option<f64> {
        let c = &row.channel;
        match (self, c.model) {
            (Axis::Loss, Model::Ideal) if c.is_ideal() => Some(0.0),
            (Axis::Loss, Model::Drop) if c.delay.base_ms == 0.0 => Some(100.0 * c.loss),
            (Axis::Range, Model::Disk) if c.loss == 0.0 && c.delay.base_ms == 0.0 => c.range_m,
            _ => None,
        }
    }

    fn label(self) -> &'static str {
        match self {
            Axis::Loss => "replies lost (%)",
            Axis::Range => "radio range (m)",
        }
    }
}

/// One scenario setup: what the rows of one figure share.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    pub scenario: String,
    pub agents: usize,
    pub radius: f64,
}

impl Group {
    fn of(r: &Row) -> Self {
        Self {
            scenario: r.scenario.clone(),
            agents: r.agents,
            radius: r.radius,
        }
    }

    fn holds(&self, r: &Row) -> bool {
        *self == Self::of(r)
    }

    fn title(&self) -> String {
        format!(
            "{}, {} agents, r {} m",
            self.scenario, self.agents, self.radius
        )
    }

    fn stem(&self) -> String {
        format!("{}-n{}-r{}", self.scenario, self.agents, self.radius)
    }
}

/// One policy's line on one axis: (x, SR, CR), by x.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub policy: String,
    pub points: Vec<(f64, f64, f64)>,
}

/// Each policy's curve along `axis` over the rows of `group`, in the order policies appear.
pub fn curves(rows: &[Row], group: &Group, axis: Axis) -> Vec<Curve> {
    let mut out: Vec<Curve> = Vec::new();
    for r in rows.iter().filter(|r| group.holds(r)) {
        let Some(x) = axis.x(r) else { continue };
        let point = (x, r.scores.sr, r.scores.cr);
        match out.iter_mut().find(|c| c.policy == r.policy) {
            Some(c) => c.points.push(point),
            None => out.push(Curve {
                policy: r.policy.clone(),
                points: vec![point],
            }),
        }
    }
    for c in &mut out {
        c.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    out.retain(|c| !c.points.is_empty());
    out
}

/// The distinct scenario setups of `rows`, in order.
pub fn groups(rows: &[Row]) -> Vec<Group> {
    let mut g: Vec<Group> = Vec::new();
    for r in rows {
        let k = Group::of(r);
        if !g.contains(&k) {
            g.push(k);
        }
    }
    g
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.2}"))
}

/// robustness.md: per scenario an SR matrix (policy × channel, in the rows' order), then one
/// line per row with SR, CR, path ratio, NCR and the share of requests delivered.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::new();
    for g in groups(rows) {
        let mine: Vec<&Row> = rows.iter().filter(|r| g.holds(r)).collect();
        let mut channels: Vec<String> = Vec::new();
        let mut policies: Vec<String> = Vec::new();
        for r in &mine {
            if !channels.contains(&r.channel.name) {
                channels.push(r.channel.name.clone());
            }
            if !policies.contains(&r.policy) {
                policies.push(r.policy.clone());
            }
        }
        s += &format!("### {}: SR by channel\n\n| Policy |", g.title());
        for c in &channels {
            s += &format!(" {c} |");
        }
        s += "\n|---|";
        s += &"---:|".repeat(channels.len());
        s.push('\n');
        for p in &policies {
            s += &format!("| {p} |");
            for c in &channels {
                let sr = mine
                    .iter()
                    .find(|r| &r.policy == p && &r.channel.name == c)
                    .map(|r| r.scores.sr);
                s += &format!(" {} |", opt(sr));
            }
            s.push('\n');
        }
        s += "\n| Policy | Channel | SR | CR | TR | Path ratio | NCR | Delivered | Lost | Out of range | Late | Over budget |\n\
              |---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
        for r in &mine {
            let q = &r.requests;
            let share = |n: u64| (q.sent > 0).then(|| n as f64 / q.sent as f64);
            s += &format!(
                "| {} | {} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.policy,
                r.channel.name,
                r.scores.sr,
                r.scores.cr,
                r.scores.tr,
                opt(r.scores.path_ratio),
                opt(r.scores.ncr),
                opt(share(q.answered)),
                q.lost,
                q.out_of_range,
                q.late,
                q.over_budget
            );
        }
        s.push('\n');
    }
    s
}

/// A colour per policy, stable across figures.
fn colour(k: usize) -> RGBColor {
    const C: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    C[k % C.len()]
}

/// One figure: SR (solid) and CR (dashed) against loss (left) and range (right).
pub fn png(path: &Path, group: &Group, rows: &[Row]) -> Result<()> {
    let text = fonts_available();
    let panels = [Axis::Loss, Axis::Range].map(|a| (a, curves(rows, group, a)));
    let policies: Vec<String> = {
        let mut p: Vec<String> = Vec::new();
        for (_, cs) in &panels {
            for c in cs {
                if !p.contains(&c.policy) {
                    p.push(c.policy.clone());
                }
            }
        }
        p
    };
    if policies.is_empty() {
        anyhow::bail!("{}: no rows on a loss or range sweep", group.title());
    }
    let top = if text { 44 } else { 0 };
    let root = BitMapBackend::new(path, (1000, 420 + top)).into_drawing_area();
    root.fill(&WHITE).context("drawing background")?;
    if text {
        let title = format!(
            "{}: SR (solid) and CR (dashed) as the channel degrades",
            group.title()
        );
        root.draw(&Text::new(title, (12, 12), ("sans-serif", 20)))?;
    }
    let areas = root.margin(top, 0, 0, 0).split_evenly((1, 2));
    for ((axis, cs), area) in panels.iter().zip(&areas) {
        let xmax = cs
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.0))
            .fold(1.0, f64::max);
        let mut b = ChartBuilder::on(area);
        b.margin(14);
        if text {
            b.x_label_area_size(40).y_label_area_size(48);
        }
        let mut chart = b
            .build_cartesian_2d(0.0..xmax * 1.05, 0.0..1.02)
            .context("building chart")?;
        if text {
            chart
                .configure_mesh()
                .x_desc(axis.label())
                .y_desc("share of agents")
                .draw()?;
        }
        for c in cs {
            let k = policies.iter().position(|p| *p == c.policy).unwrap_or(0);
            let col = colour(k);
            // Later policies thinner, so that coinciding lines stay visible.
            let w = (6 - k.min(4)) as u32;
            let sr: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, p.1)).collect();
            let cr: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, p.2)).collect();
            let line = chart.draw_series(LineSeries::new(sr.clone(), col.stroke_width(w)))?;
            if text {
                let name = c.policy.clone();
                line.label(name).legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], col.stroke_width(w))
                });
            }
            chart.draw_series(sr.iter().map(|&p| Circle::new(p, w + 1, col.filled())))?;
            chart.draw_series(DashedLineSeries::new(cr, 6, 4, col.stroke_width(2)))?;
        }
        if text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .position(SeriesLabelPosition::MiddleRight)
                .draw()?;
        }
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Writes robustness.md and one robustness-<scenario>.png per scenario into `out`; returns
/// the files written.
pub fn write(rows: &[Row], out: &Path, plots: bool) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let md = out.join("robustness.md");
    std::fs::write(&md, markdown(rows)).with_context(|| format!("writing {}", md.display()))?;
    files.push(md);
    if plots {
        for g in groups(rows) {
            let p = out.join(format!("robustness-{}.png", g.stem()));
            png(&p, &g, rows)?;
            files.push(p);
        }
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use murmur_world::{ChannelConfig, Scores};

    fn row(policy: &str, channel: &str, sr: f64) -> Row {
        let mut r: Row = serde_json::from_value(serde_json::json!({
            "scenario": "circle", "agents": 16, "radius": 0.5, "policy": policy,
            "comm": "selective", "mode": "in-process", "seed": 0, "seeds": 10, "ticks": 100.0,
            "sr": 0.0, "cr": 0.0, "tr": 0.0, "crashed": 0.0, "tg_total": null, "tg_agent": null,
            "path_ratio": null, "ncr": null, "tg_total_episodes": 0,
            "requests": {"sent": 10, "answered": 7, "dropped": 3, "timed_out": 0, "lost": 3},
            "latency_us": null, "cycle_ms": 100.0, "deadline_misses": 0,
            "bytes_per_tick": null, "faults": {}, "params": {}, "episodes": []
        }))
        .expect("a row");
        r.channel = ChannelConfig::resolve(channel).expect("channel");
        r.scores = Scores {
            sr,
            cr: 1.0 - sr,
            ..Scores::default()
        };
        r
    }

    #[test]
    fn rows_fall_on_their_sweep_in_order() {
        let rows = vec![
            row("learned", "drop:0.3", 0.5),
            row("learned", "ideal", 0.9),
            row("learned", "disk:4", 0.7),
            row("orca", "drop:0.3", 0.8),
            row("learned", "lossy", 0.1),
        ];
        let g = &groups(&rows)[0];
        let loss = curves(&rows, g, Axis::Loss);
        assert_eq!(loss.len(), 2);
        assert_eq!(loss[0].policy, "learned");
        assert_eq!(
            loss[0].points,
            vec![(0.0, 0.9, 0.09999999999999998), (30.0, 0.5, 0.5)]
        );
        let range = curves(&rows, g, Axis::Range);
        assert_eq!(range.len(), 1);
        assert_eq!(range[0].points[0].0, 4.0);
        let md = markdown(&rows);
        assert!(
            md.contains("| Policy | drop:0.3 | ideal | disk:4 | lossy |"),
            "{md}"
        );
        assert!(md.contains("| orca | 0.80 | - | - | - |"), "{md}");
        assert!(
            md.contains(
                "| learned | drop:0.3 | 0.50 | 0.50 | 0.00 | - | - | 0.70 | 3 | 0 | 0 | 0 |"
            ),
            "{md}"
        );
    }
}
