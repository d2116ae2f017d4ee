//! `murmur run` (one multi-process swarm: validates, runs `murmur-world`, plots the result) and
//! `murmur replay` (plots a recording again).

use crate::BadInput;
use crate::plot;
use anyhow::{Context, Result};
use clap::Args;
use murmur_world::swarm::config::sibling_executable;
use murmur_world::swarm::{RunArgs, RunConfig, recording, supervise};
use std::path::{Path, PathBuf};

/// `murmur-world` ended unsuccessfully: `murmur` exits with the same code (it has already said
/// why on stderr).
#[derive(Debug, thiserror::Error)]
#[error("murmur-world exited with code {0}")]
pub struct ChildExit(pub u8);

#[derive(Args)]
pub struct ReplayArgs {
    /// A run's output directory (its recording.bin) or a recording file.
    pub path: PathBuf,
    /// Where to write the figure (default: trajectory.png beside the recording).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `murmur run`: everything is validated here first (exit 2, nothing spawned), then
/// `murmur-world` runs the swarm with the same, fully resolved flags, receiving our SIGINT and
/// SIGTERM; its exit code becomes ours. On success the trajectory is drawn.
pub fn run(args: RunArgs) -> Result<()> {
    let cfg = RunConfig::parse_and_validate(args)?;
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
    Ok(())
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
    let png = a.out.unwrap_or_else(|| match file.parent() {
        Some(d) => d.join("trajectory.png"),
        None => PathBuf::from("trajectory.png"),
    });
    let ticks = rec.frames.last().map_or(0, |f| f.tick);
    let title = format!(
        "{} — {} agents, {ticks} ticks (replay)",
        rec.scenario.name,
        rec.scenario.agents.len()
    );
    plot::trajectory_png(&png, &rec.scenario, &rec.trajectory(), &title)
        .with_context(|| format!("drawing {}", png.display()))?;
    eprintln!("wrote {}", png.display());
    Ok(())
}
