//! Animated replays: a GIF of a recording, one frame every `stride` ticks, showing what a
//! still figure cannot: time, headings, the trail behind each robot, and the requests of the
//! frame's tick as lines from requester to peer coloured by how they ended (answered, late, lost, out
//! of range, timed out, gone, over budget), with collisions and arrivals marked.
//!
//! Frames are drawn with plotters into an RGB buffer over a background drawn once (obstacles,
//! goals, legend), then mapped to a fixed 216-colour palette (6 levels per channel, plus one
//! transparent index) by arithmetic rather than by a quantiser, and every pixel that did not
//! change since the previous frame is written transparent. Most of a frame is unchanged, so
//! LZW packs it into little: that keeps a 50-robot, 500-tick episode at a few MB.

use crate::plot::{agent_colour, fonts_available, square_extent};
use anyhow::{Context, Result};
use murmur_protocol::{AgentStatus, LinkOutcome};
use murmur_world::Recording;
use plotters::prelude::*;
use std::path::Path;
use std::time::Instant;

/// How an animation is drawn.
#[derive(Debug, Clone, Copy, PartialEq, clap::Args)]
pub struct GifArgs {
    /// Ticks per GIF frame (1 = every tick).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub gif_stride: u32,
    /// GIF frames per second (at the default stride 2 and 10 fps the replay runs at twice the
    /// simulated speed).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub gif_fps: u32,
    /// Width of the GIF, pixels (the map is square; a header and the legend add to the height).
    #[arg(long, default_value_t = 560, value_parser = clap::value_parser!(u32).range(200..=2000))]
    pub gif_width: u32,
    /// Ticks of trail drawn behind each robot.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(0..=100000))]
    pub gif_trail: u32,
}

impl Default for GifArgs {
    fn default() -> Self {
        Self {
            gif_stride: 2,
            gif_fps: 10,
            gif_width: 560,
            gif_trail: 30,
        }
    }
}

/// What writing a GIF made and took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GifStats {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub bytes: u64,
    pub seconds: f64,
}

/// The recording's frames drawn: every `stride`-th from the first, and always the last.
pub fn drawn_frames(n: usize, stride: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).step_by(stride.max(1)).collect();
    if n > 0 && v.last() != Some(&(n - 1)) {
        v.push(n - 1);
    }
    v
}

/// The colour of a request by its outcome (each a palette colour, so it stays exact).
pub fn outcome_colour(o: LinkOutcome) -> RGBColor {
    match o {
        LinkOutcome::Answered => RGBColor(102, 204, 102),
        LinkOutcome::Late => RGBColor(255, 153, 0),
        LinkOutcome::Lost => RGBColor(204, 0, 0),
        LinkOutcome::OutOfRange => RGBColor(153, 0, 204),
        LinkOutcome::TimedOut => RGBColor(255, 0, 255),
        LinkOutcome::Gone => RGBColor(0, 0, 0),
        LinkOutcome::OverBudget => RGBColor(153, 153, 153),
    }
}

/// The palette: 6 levels (0, 51, …, 255) per channel, index r·36 + g·6 + b; index
/// [`TRANSPARENT`] is "as in the previous frame".
fn palette() -> Vec<u8> {
    let mut p = Vec::with_capacity(217 * 3);
    for r in 0..6u8 {
        for g in 0..6u8 {
            for b in 0..6u8 {
                p.extend_from_slice(&[r * 51, g * 51, b * 51]);
            }
        }
    }
    p.extend_from_slice(&[255, 255, 255]);
    p
}

const TRANSPARENT: u8 = 216;

/// The palette index nearest to an RGB colour (per channel: 6 levels).
pub fn palette_index(r: u8, g: u8, b: u8) -> u8 {
    let level = |c: u8| (u16::from(c) * 5 + 127) / 255;
    (level(r) * 36 + level(g) * 6 + level(b)) as u8
}

/// Where the map sits in the picture: metres to pixels, y up.
struct View {
    lo: [f64; 2],
    px_per_m: f64,
    top: i32,
    side: i32,
}

impl View {
    fn px(&self, p: [f64; 2]) -> (i32, i32) {
        let x = ((p[0] - self.lo[0]) * self.px_per_m).round() as i32;
        let y = ((p[1] - self.lo[1]) * self.px_per_m).round() as i32;
        (x, self.top + self.side - y)
    }

    fn len(&self, metres: f64) -> i32 {
        ((metres * self.px_per_m).round() as i32).max(2)
    }
}

const HEADER: u32 = 40;
const LEGEND: u32 = 40;

/// Writes an animated GIF of `rec` to `path`, titled `title`.
pub fn write_gif(path: &Path, rec: &Recording, title: &str, opt: &GifArgs) -> Result<GifStats> {
    let started = Instant::now();
    anyhow::ensure!(
        !rec.frames.is_empty(),
        "the recording has no frames to draw"
    );
    let (w, h) = (opt.gif_width, opt.gif_width + HEADER + LEGEND);
    let (centre, span) = square_extent(
        &rec.scenario,
        rec.frames.iter().map(|f| f.positions.as_slice()),
    );
    let view = View {
        lo: [centre[0] - span / 2.0, centre[1] - span / 2.0],
        px_per_m: f64::from(w) / span,
        top: HEADER as i32,
        side: w as i32,
    };
    let text = fonts_available();
    let background = draw_background(rec, &view, (w, h), title, text)?;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = gif::Encoder::new(
        std::io::BufWriter::new(file),
        u16::try_from(w).context("GIF width")?,
        u16::try_from(h).context("GIF height")?,
        &palette(),
    )
    .with_context(|| format!("writing {}", path.display()))?;
    enc.set_repeat(gif::Repeat::Infinite)?;
    let delay = (100 / opt.gif_fps).max(1) as u16;
    let shown = drawn_frames(rec.frames.len(), opt.gif_stride as usize);
    let mut previous: Option<Vec<u8>> = None;
    let mut rgb = background.clone();
    for (n, &k) in shown.iter().enumerate() {
        rgb.copy_from_slice(&background);
        draw_frame(&mut rgb, (w, h), rec, &view, k, opt, text)?;
        let idx: Vec<u8> = rgb
            .chunks_exact(3)
            .map(|c| palette_index(c[0], c[1], c[2]))
            .collect();
        let mut out = idx.clone();
        if let Some(prev) = &previous {
            for (o, p) in out.iter_mut().zip(prev) {
                if *o == *p {
                    *o = TRANSPARENT;
                }
            }
        }
        let mut frame = gif::Frame {
            width: w as u16,
            height: h as u16,
            buffer: std::borrow::Cow::Owned(out),
            delay: if n + 1 == shown.len() {
                delay * 20 // hold the end a moment before the loop starts again
            } else {
                delay
            },
            dispose: gif::DisposalMethod::Keep,
            ..gif::Frame::default()
        };
        if previous.is_some() {
            frame.transparent = Some(TRANSPARENT);
        }
        enc.write_frame(&frame)
            .with_context(|| format!("writing {}", path.display()))?;
        previous = Some(idx);
    }
    drop(enc);
    let bytes = std::fs::metadata(path).map_or(0, |m| m.len());
    Ok(GifStats {
        frames: shown.len(),
        width: w,
        height: h,
        bytes,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// What every frame shares: white, the obstacles, each robot's goal, the title and the legend.
fn draw_background(
    rec: &Recording,
    view: &View,
    (w, h): (u32, u32),
    title: &str,
    text: bool,
) -> Result<Vec<u8>> {
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        for s in &rec.scenario.obstacles {
            let pts: Vec<(i32, i32)> = s.outline().iter().map(|v| view.px([v.x, v.y])).collect();
            root.draw(&Polygon::new(pts, RGBColor(102, 102, 102).filled()))?;
        }
        let n = rec.scenario.agents.len();
        for (i, a) in rec.scenario.agents.iter().enumerate() {
            root.draw(&Cross::new(
                view.px(a.goal),
                4,
                agent_colour(i, n).stroke_width(2),
            ))?;
        }
        root.draw(&PathElement::new(
            vec![
                (0, view.top + view.side + 1),
                (w as i32, view.top + view.side + 1),
            ],
            RGBColor(204, 204, 204),
        ))?;
        if text {
            root.draw(&Text::new(
                title.to_string(),
                (6, 5),
                ("sans-serif", 15).into_font().color(&BLACK),
            ))?;
            legend(&root, view.top + view.side + 6, w)?;
        }
        root.present()?;
    }
    Ok(buf)
}

/// The outcome colours and the robot marks, in two rows under the map.
fn legend<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    y: i32,
    w: u32,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let font = ("sans-serif", 12).into_font().color(&BLACK);
    let col = (w as i32 - 8) / 4;
    for (k, o) in LinkOutcome::ALL.iter().enumerate() {
        let (x, yy) = (6 + (k as i32 % 4) * col, y + (k as i32 / 4) * 16);
        root.draw(&PathElement::new(
            vec![(x, yy + 6), (x + 18, yy + 6)],
            outcome_colour(*o).stroke_width(3),
        ))?;
        root.draw(&Text::new(
            o.name().replace('_', " "),
            (x + 22, yy),
            font.clone(),
        ))?;
    }
    let (x, yy) = (6 + 3 * col, y + 16);
    root.draw(&Circle::new((x + 6, yy + 6), 5, RED.filled()))?;
    root.draw(&Text::new("collided", (x + 14, yy), font.clone()))?;
    root.draw(&Circle::new(
        (x + 72, yy + 6),
        5,
        RGBColor(0, 153, 0).stroke_width(2),
    ))?;
    root.draw(&Text::new("arrived", (x + 80, yy), font))?;
    Ok(())
}

/// Frame `k` of `rec` over the background in `rgb`: trails, the requests of its tick (the
/// answered ones pale and under the robots, the failed ones over them: in a crowd that asks
/// everyone the failures are what one looks for), robots with headings and status, the tick
/// and time.
fn draw_frame(
    rgb: &mut [u8],
    (w, h): (u32, u32),
    rec: &Recording,
    view: &View,
    k: usize,
    opt: &GifArgs,
    text: bool,
) -> Result<()> {
    let root = BitMapBackend::with_buffer(rgb, (w, h)).into_drawing_area();
    let f = &rec.frames[k];
    let n = rec.scenario.agents.len();
    let from = k.saturating_sub(opt.gif_trail as usize);
    for i in 0..n {
        if k > from {
            let pts: Vec<(i32, i32)> = rec.frames[from..=k]
                .iter()
                .map(|g| view.px(g.positions[i]))
                .collect();
            root.draw(&PathElement::new(
                pts,
                agent_colour(i, n).mix(0.5).stroke_width(2),
            ))?;
        }
    }
    let mut counts = [0usize; 8];
    for (o, a, b) in f.links.iter().filter_map(|l| f.segment(l)) {
        counts[o as usize] += 1;
        if o == LinkOutcome::Answered {
            root.draw(&PathElement::new(
                vec![view.px(a), view.px(b)],
                outcome_colour(o),
            ))?;
        }
    }
    draw_robots(&root, rec, f, view)?;
    for (o, a, b) in f.links.iter().filter_map(|l| f.segment(l)) {
        if o != LinkOutcome::Answered {
            root.draw(&PathElement::new(
                vec![view.px(a), view.px(b)],
                outcome_colour(o).stroke_width(2),
            ))?;
        }
    }
    if text {
        let t = f64::from(f.tick) * rec.dt;
        let sent: usize = LinkOutcome::ALL
            .iter()
            .filter(|o| o.sent())
            .map(|o| counts[*o as usize])
            .sum();
        let label = format!(
            "tick {} · {t:.1} s · {sent} requests, {} answered",
            f.tick,
            counts[LinkOutcome::Answered as usize]
        );
        root.draw(&Text::new(
            label,
            (6, 22),
            ("sans-serif", 13).into_font().color(&BLACK),
        ))?;
    }
    root.present()?;
    Ok(())
}

/// The robots of frame `f`: a disk in its colour with a heading tick, red with a cross once
/// collided, black once crashed, a green ring once arrived.
fn draw_robots(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    rec: &Recording,
    f: &murmur_world::Frame,
    view: &View,
) -> Result<()> {
    let n = rec.scenario.agents.len();
    for (i, a) in rec.scenario.agents.iter().enumerate() {
        let c = view.px(f.positions[i]);
        let r = view.len(a.radius);
        let colour = agent_colour(i, n);
        match f.status(i) {
            AgentStatus::Collided => {
                root.draw(&Circle::new(c, r, RED.filled()))?;
                root.draw(&Cross::new(c, r.max(4), BLACK.stroke_width(2)))?;
            }
            AgentStatus::Crashed => root.draw(&Circle::new(c, r, BLACK.filled()))?,
            AgentStatus::Arrived => {
                root.draw(&Circle::new(c, r, RGBColor(0, 153, 0).stroke_width(2)))?
            }
            _ => {
                root.draw(&Circle::new(c, r, colour.filled()))?;
                let hd = f.headings[i];
                let tip = [
                    f.positions[i][0] + a.radius * hd.cos(),
                    f.positions[i][1] + a.radius * hd.sin(),
                ];
                root.draw(&PathElement::new(
                    vec![c, view.px(tip)],
                    BLACK.stroke_width(2),
                ))?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_drawn_are_every_stride_and_the_last() {
        assert_eq!(drawn_frames(5, 2), vec![0, 2, 4]);
        assert_eq!(drawn_frames(6, 2), vec![0, 2, 4, 5]);
        assert_eq!(drawn_frames(1, 3), vec![0]);
        assert_eq!(drawn_frames(0, 3), Vec::<usize>::new());
        assert_eq!(drawn_frames(4, 1), vec![0, 1, 2, 3]);
    }

    #[test]
    fn outcome_colours_are_palette_colours_and_distinct() {
        let p = palette();
        let mut seen = std::collections::HashSet::new();
        for o in LinkOutcome::ALL {
            let c = outcome_colour(o);
            let i = palette_index(c.0, c.1, c.2) as usize;
            assert_eq!(&p[3 * i..3 * i + 3], &[c.0, c.1, c.2], "{o:?}");
            assert!(seen.insert(i), "{o:?} shares a colour");
        }
        assert_eq!(palette_index(255, 255, 255), 215);
        assert_eq!(palette_index(0, 0, 0), 0);
        assert_eq!(palette_index(26, 25, 128), 39); // rounds to 51, 0, 153: 1·36 + 0·6 + 3
        assert_eq!(p.len(), 217 * 3);
    }
}
