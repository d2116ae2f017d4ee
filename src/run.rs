//! `murmur run` (one multi-process swarm: validates, runs `murmur-world`, plots the result) and
//! `murmur replay` (draws a recording again: PNG, animated GIF, MCAP).

use crate::animate::{self, GifArgs};
use crate::{BadInput, mcap_export, plot};
use anyhow::{Context, Result};
use clap::Args;
use murmur_world::swarm::config::sibling_executable;
use murmur_world::swarm::{RunArgs, RunConfig, supervise};
use murmur_world::{Recording, recording};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `murmur-world` ended unsuccessfully: `murmur` exits with the same code (it has already said
/// why on stderr).
#[derive(Debug, thiserror::Error)]
#[error("murmur-world exited with code {0}")]
pub struct ChildExit(pub u8);

/// What to make of a recording besides the trajectory PNG.
#[derive(Args, Debug, Clone)]
pub struct Exports {
    /// Write an animated GIF of the run here (robots, headings, trails, each tick's
    /// requests coloured by outcome).
    #[arg(long)]
    pub gif: Option<PathBuf>,
    #[command(flatten)]
    pub gif_opts: GifArgs,
    /// Write an MCAP file of the run here, in Foxglove's schemas (README: "Replays").
    #[arg(long)]
    pub mcap: Option<PathBuf>,
}

#[derive(Args)]
pub struct ReplayArgs {
    /// A run's output directory (its recording.bin) or a recording file.
    pub path: PathBuf,
    /// Where to write the figure (default: trajectory.png beside the recording; not drawn
    /// when only --gif or --mcap is asked for).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub exports: Exports,
}

/// `murmur run`: the swarm's flags (shared with `murmur-world`) and what to draw after.
#[derive(Args)]
pub struct RunCmd {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub exports: Exports,
}

/// `murmur run`: everything is validated here first (exit 2, nothing spawned), then
/// `murmur-world` runs the swarm with the same, fully resolved flags, receiving our SIGINT and
/// SIGTERM; its exit code becomes ours. On success the trajectory is drawn.
pub fn run(cmd: RunCmd) -> Result<()> {
    let cfg = RunConfig::parse_and_validate(cmd.run)?;
    let world = sibling_executable("murmur-world").map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        world.is_file(),
        "murmur-world not found at {} (build it: cargo build -p murmur-world)",
        world.display()
    );
    let status =
        supervise::run_forwarding_signals(std::process::Command::new(&world).args(cfg.to_args()))?;
    if !status.success() {
        use std::os::unix::process::ExitStatusExt;
        let code = status
            .code()
            .or_else(|| {
                status.signal().map(|s| {
                    // A killed world says nothing itself: say it here.
                    eprintln!(
                        "error: murmur-world was killed by signal {s}{} before it finished \
                         (nothing was written); its agents exit by themselves within 2 s",
                        if s == 9 { " (SIGKILL)" } else { "" }
                    );
                    128 + s
                })
            })
            .unwrap_or(1);
        return Err(ChildExit(u8::try_from(code).unwrap_or(1)).into());
    }
    let rec = recording::read(&cfg.out.join("recording.bin"))?;
    let png = cfg.out.join("trajectory.png");
    let title = format!(
        "{} — {} agents, {}, comm {}, {}, seed {}",
        rec.scenario.name,
        rec.scenario.agents.len(),
        cfg.policy,
        cfg.comm,
        cfg.mode,
        cfg.seed
    );
    plot::trajectory_png(&png, &rec.scenario, &rec.trajectory(), &title)?;
    eprintln!("wrote {}", png.display());
    export(&rec, &cmd.exports, &title, &cfg.out.join("summary.json"))
}

/// Writes the GIF and MCAP files `e` asks for, saying what each made and took.
fn export(rec: &Recording, e: &Exports, title: &str, summary: &Path) -> Result<()> {
    if let Some(path) = &e.gif {
        let st = animate::write_gif(path, rec, title, &e.gif_opts)
            .with_context(|| format!("drawing {}", path.display()))?;
        eprintln!(
            "wrote {} ({} frames of {}x{}, {:.2} MB, {:.1} s)",
            path.display(),
            st.frames,
            st.width,
            st.height,
            st.bytes as f64 / 1e6,
            st.seconds
        );
    }
    if let Some(path) = &e.mcap {
        let mut meta = summary_metadata(summary);
        meta.insert("title".into(), title.to_string());
        meta.insert(
            "clock".into(),
            if rec.realtime { "wall" } else { "simulated" }.into(),
        );
        let st = mcap_export::write_mcap(path, rec, &meta)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!(
            "wrote {} ({} messages on {} channels, {:.2} MB, {:.1} s)",
            path.display(),
            st.messages,
            st.channels,
            st.bytes as f64 / 1e6,
            st.seconds
        );
    }
    Ok(())
}

/// A run's summary.json as MCAP metadata: each top-level entry, objects as compact JSON
/// (none when the file is missing or unreadable: a bare recording replays too).
fn summary_metadata(path: &Path) -> BTreeMap<String, String> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return BTreeMap::new();
    };
    let Ok(serde_json::Value::Object(map)) = serde_json::from_str::<serde_json::Value>(&text)
    else {
        return BTreeMap::new();
    };
    map.into_iter()
        .map(|(k, v)| {
            let v = match v {
                serde_json::Value::String(s) => s,
                other => other.to_string(),
            };
            (k, v)
        })
        .collect()
}

fn recording_path(p: &Path) -> PathBuf {
    if p.is_dir() {
        p.join("recording.bin")
    } else {
        p.to_path_buf()
    }
}

/// `murmur replay DIR_OR_FILE [--out PNG]`.
pub fn replay(a: ReplayArgs) -> Result<()> {
    let file = recording_path(&a.path);
    if !file.is_file() {
        return Err(BadInput(format!(
            "{}: no recording there (expected a run directory with recording.bin, or the file)",
            a.path.display()
        ))
        .into());
    }
    let rec = recording::read(&file).map_err(|e| BadInput(format!("{e:#}")))?;
    let dir = file.parent().unwrap_or(Path::new("."));
    let ticks = rec.frames.last().map_or(0, |f| f.tick);
    // The run's own title where its summary.json is beside the recording.
    let summary = summary_metadata(&dir.join("summary.json"));
    let title = match ["policy", "comm", "mode", "seed"].map(|k| summary.get(k)) {
        [Some(p), Some(c), Some(m), Some(seed)] => format!(
            "{} — {} agents, {p}, comm {c}, {m}, seed {seed}",
            rec.scenario.name,
            rec.scenario.agents.len()
        ),
        _ => format!(
            "{} — {} agents, {ticks} ticks (replay)",
            rec.scenario.name,
            rec.scenario.agents.len()
        ),
    };
    let only_exports = a.out.is_none() && (a.exports.gif.is_some() || a.exports.mcap.is_some());
    if !only_exports {
        let png = a.out.unwrap_or_else(|| dir.join("trajectory.png"));
        plot::trajectory_png(&png, &rec.scenario, &rec.trajectory(), &title)
            .with_context(|| format!("drawing {}", png.display()))?;
        eprintln!("wrote {}", png.display());
    }
    export(&rec, &a.exports, &title, &dir.join("summary.json"))
}
