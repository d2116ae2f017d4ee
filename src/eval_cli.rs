//! `murmur eval`: its flags, and the command from flags to results.json, results.md and the
//! figures. The episodes themselves run in [`crate::eval`]; this module is the edge where
//! input is checked, signals are taken and files are written.

use crate::{BadInput, eval, report};
use anyhow::{Context, Result};
use clap::Args;
use murmur_world::scenario::ScenarioArgs;
use murmur_world::{ChannelConfig, SensingConfig};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Args)]
pub struct EvalArgs {
    /// Built-in scenario name (circle, formation, obstacles, free, intersection, narrow,
    /// sparse, crossing, pair-parallel, pair-opposite) or a path to a TOML scenario file.
    #[arg(long, conflicts_with = "suite", required_unless_present = "suite")]
    pub scenario: Option<String>,
    /// A named set of scenarios: `paper` = circle 4/8/16/32/50 and formation r 0.4/0.5/0.6;
    /// `fig5` = pair-parallel and pair-opposite at x 2/3 m and v 1/0.2 m/s, with an NCR heatmap
    /// per policy (fig5-<policy>.png); `robustness` = circle 16/32 and formation under loss
    /// 0–70 %, disk ranges 2/4/8 m and the channel presets, with SR-versus-channel curves
    /// (robustness-*.png) and robustness.md; `partial` = layouts where walls hide robots from
    /// each other (blind-l, blind-t, doorway, warehouse with subgoals; intersection 12, narrow 8
    /// without), under `lidar` sensing unless --sensing says otherwise.
    #[arg(long)]
    pub suite: Option<String>,
    /// The radio channel: a preset (ideal, wifi-open, wifi-indoor, lossy), drop:P,
    /// disk:METRES or a TOML file (architecture §13); seeded by each episode's seed. Not with
    /// --suite robustness, which sets its own.
    #[arg(long, default_value = "ideal")]
    pub channel: String,
    /// What robots sense of each other: a preset (full, lidar, lidar-robots, camera) or a TOML
    /// file (architecture §15); noise seeded by each episode's seed. Default: `full` (the
    /// paper's), or `lidar` for --suite partial.
    #[arg(long)]
    pub sensing: Option<String>,
    #[command(flatten)]
    pub scenario_args: ScenarioArgs,
    #[arg(
        long = "policy",
        alias = "policies",
        value_delimiter = ',',
        default_value = "orca",
        help = format!(
            "Policies to evaluate, comma separated ({}), each optionally suffixed -selective, \
             -broadcast or -none, and then -shielded (behind the learned model's one-step \
             collision shield, margin 0.05 m; not for the learned policies, which have their own)",
            murmur_protocol::PolicyKind::names()
        )
    )]
    pub policies: Vec<String>,
    /// Episodes per row, with consecutive seeds.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory for results.json, results.md and trajectory PNGs
    /// (default: runs/eval-<unix time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip the trajectory figures.
    #[arg(long)]
    pub no_plot: bool,
    /// Also write an animated GIF of each row's first seed (ROW.gif beside ROW.png).
    #[arg(long)]
    pub gif: bool,
    #[command(flatten)]
    pub gif_opts: crate::animate::GifArgs,
    /// Also write an MCAP file of each row's first seed (ROW.mcap; Foxglove opens it).
    #[arg(long)]
    pub mcap: bool,
    /// Model directory of the `learned` policies (default: the shipped model in models/).
    #[arg(long)]
    pub model: Option<PathBuf>,
}

/// `murmur eval`: exit 1 (after writing what finished) when interrupted or when an episode
/// failed, 2 on bad input.
pub fn eval(a: EvalArgs) -> Result<()> {
    let setups = setups(&a)?;
    let out = a.out.clone().unwrap_or_else(eval::default_out);
    let started = std::time::Instant::now();
    let stop = stop_on_signals()?;
    let evaluation = eval::evaluate(
        &setups,
        &a.policies,
        a.seeds,
        a.seed,
        &out,
        &eval::Figures {
            png: !a.no_plot,
            gif: a.gif.then_some(a.gif_opts),
            mcap: a.mcap,
        },
        a.model.as_deref(),
        &stop,
    )?;
    let rows = &evaluation.rows;
    let table = tables(rows);
    let params = report::params_lines(rows);
    println!("{table}");
    println!("Parameters not given by the paper, as used:\n{params}");
    if !a.no_plot {
        fig5_heatmaps(rows, &out)?;
    }
    if a.suite.as_deref() == Some("robustness") {
        for f in crate::robustness::write(rows, &out, !a.no_plot)? {
            eprintln!("wrote {}", f.display());
        }
    }
    let path = out.join("results.json");
    let json = results_json(&a, &evaluation, started.elapsed().as_secs_f64());
    std::fs::write(&path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let md = out.join("results.md");
    std::fs::write(&md, format!("{table}\n{params}"))
        .with_context(|| format!("writing {}", md.display()))?;
    eprintln!(
        "wrote {} and {} ({:.1} s)",
        path.display(),
        md.display(),
        started.elapsed().as_secs_f64()
    );
    if evaluation.interrupted || !evaluation.failed.is_empty() {
        return Err(anyhow::anyhow!(
            "{} of {} episodes finished, {} failed{} (see \"failed\" in {})",
            evaluation.finished,
            evaluation.planned,
            evaluation.failed.len(),
            if evaluation.interrupted {
                ", interrupted by a signal"
            } else {
                ""
            },
            path.display()
        ));
    }
    Ok(())
}

/// The scenarios to evaluate: a suite, or one scenario with the flags' overrides, under
/// `--channel` and `--sensing`.
fn setups(a: &EvalArgs) -> Result<Vec<eval::Setup>> {
    let mut setups = setups_of_channel(a)?;
    if let Some(spec) = &a.sensing {
        let sensing = SensingConfig::resolve(spec)
            .map_err(|e| BadInput(format!("--sensing = {spec}: {e}")))?;
        for setup in &mut setups {
            setup.sensing = sensing.clone();
        }
    }
    Ok(setups)
}

/// [`setups`] under `--channel`, each with its suite's sensing.
fn setups_of_channel(a: &EvalArgs) -> Result<Vec<eval::Setup>> {
    let channel = ChannelConfig::resolve(&a.channel)
        .map_err(|e| BadInput(format!("--channel = {}: {e}", a.channel)))?;
    match (&a.suite, &a.scenario) {
        (Some(s), _) => {
            if a.scenario_args.agents.is_some() || a.scenario_args.radius.is_some() {
                return Err(BadInput(
                    "--agents/--radius: not allowed with --suite (the suite fixes them)".into(),
                )
                .into());
            }
            let mut setups = eval::suite(s)?;
            if s == "robustness" {
                if !channel.is_ideal() {
                    return Err(BadInput(format!(
                        "--channel = {}: not allowed with --suite robustness (it sweeps the channels)",
                        a.channel
                    ))
                    .into());
                }
            } else {
                for setup in &mut setups {
                    setup.channel = channel.clone();
                }
            }
            for setup in &mut setups {
                setup.options.subgoals |= a.scenario_args.subgoals;
            }
            Ok(setups)
        }
        (None, Some(name)) => Ok(vec![eval::Setup {
            scenario: name.clone(),
            options: a.scenario_args.options(0),
            channel,
            sensing: SensingConfig::full(),
        }]),
        (None, None) => Err(BadInput("--scenario or --suite is required".into()).into()),
    }
}

/// SIGINT/SIGTERM: stop the episodes in flight within a tick and write what finished (marked
/// interrupted). A second signal changes nothing: the first one already ends the evaluation
/// within a tick of each running episode, and exiting at once would discard every finished one.
fn stop_on_signals() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .with_context(|| format!("installing the handler of signal {sig}"))?;
    }
    Ok(stop)
}

/// The metrics table, the SR intervals, and Table IV when there are circle rows.
fn tables(rows: &[report::Row]) -> String {
    let mut table = report::markdown(rows);
    let intervals = report::sr_interval_markdown(rows);
    if !intervals.is_empty() {
        table += &format!(
            "\nSR with its 95 % interval (bootstrap over the row's episodes, {} resamples):\n\n{intervals}",
            murmur_world::metrics::RESAMPLES
        );
    }
    let likelihood = report::comm_likelihood_markdown(rows, "circle", 1000);
    if !likelihood.is_empty() {
        table += &format!(
            "\nCommunication likelihood by inter-agent distance (Table IV; circle rows pooled):\n\n{likelihood}"
        );
    }
    let split = report::view_split_markdown(rows);
    if !split.is_empty() {
        table += &format!(
            "\nRequest likelihood by what the neighbour senses (every talking row):\n\n{split}"
        );
    }
    table
}

/// results.json. `setup` states what was evaluated in fields, so that scripts
/// (select_model.sh reuses a finished candidate) need not parse `command`.
fn results_json(a: &EvalArgs, e: &eval::Evaluation, wall_s: f64) -> serde_json::Value {
    serde_json::json!({
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "setup": {
            "suite": a.suite,
            "scenario": a.scenario,
            "policies": a.policies,
            "seed": a.seed,
            "seeds": a.seeds,
            "channel": a.channel,
            "sensing": a.sensing,
            "model": a.model.as_ref().map(|m| m.display().to_string()),
        },
        "wall_s": wall_s,
        "episodes": {
            "planned": e.planned,
            "finished": e.finished,
            "failed": e.failed.len(),
        },
        "interrupted": e.interrupted,
        "failed": e.failed,
        "rows": e.rows,
    })
}

/// One Fig. 5 NCR heatmap per policy that has pair rows at more than one cell.
fn fig5_heatmaps(rows: &[report::Row], out: &Path) -> Result<()> {
    let mut policies: Vec<&str> = Vec::new();
    for r in rows {
        if !policies.contains(&r.policy.as_str()) {
            policies.push(&r.policy);
        }
    }
    for p in policies {
        let cells = crate::plot::ncr_cells(rows, p);
        if cells.len() > 1 {
            let png = out.join(format!("fig5-{p}.png"));
            crate::plot::ncr_heatmap_png(
                &png,
                &cells,
                &format!("NCR of {p}: two agents, offset x, speed v"),
            )?;
            eprintln!("wrote {}", png.display());
        }
    }
    Ok(())
}
