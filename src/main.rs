//! `murmur`: the command-line front of the murmur swarm (evaluation now; the multi-process
//! `run` and `replay` commands build on the same scenarios and metrics).

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use murmur::{BadInput, eval, report, run};
use murmur_world::ScenarioOptions;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Parser)]
#[command(
    name = "murmur",
    version,
    about = "Decentralized multi-robot navigation with learned selective communication"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run many episodes in this process and print paper-style tables (fast, deterministic).
    Eval(EvalArgs),
    /// Run one episode as a swarm of processes over iceoryx2 (murmur-world + one murmur-agent
    /// per robot): prints the metrics table, writes summary.json, recording.bin and
    /// trajectory.png to --out.
    Run(murmur_world::swarm::RunArgs),
    /// Draw the trajectory figure of a recorded run again.
    Replay(run::ReplayArgs),
}

#[derive(Args)]
struct EvalArgs {
    /// Built-in scenario name (circle, formation, obstacles, free, intersection, narrow,
    /// sparse, crossing, pair-parallel, pair-opposite) or a path to a TOML scenario file.
    #[arg(long, conflicts_with = "suite", required_unless_present = "suite")]
    scenario: Option<String>,
    /// A named set of scenarios: `paper` = circle 4/8/16/32/50 and formation r 0.4/0.5/0.6;
    /// `fig5` = pair-parallel and pair-opposite at x 2/3 m and v 1/0.2 m/s, with an NCR heatmap
    /// per policy (fig5-<policy>.png).
    #[arg(long)]
    suite: Option<String>,
    /// Number of agents (built-in scenarios only).
    #[arg(long)]
    agents: Option<usize>,
    /// Robot radius in metres (built-in scenarios only).
    #[arg(long)]
    radius: Option<f64>,
    /// Preferred speed in m/s (built-in scenarios only).
    #[arg(long)]
    speed: Option<f64>,
    /// Lateral offset x in metres (pair-parallel, pair-opposite).
    #[arg(long)]
    offset: Option<f64>,
    /// Policies to evaluate, comma separated (orca, orca-intent, go-straight, ga3c-cadrl,
    /// learned, teacher), each optionally suffixed -selective, -broadcast or -none.
    #[arg(
        long = "policy",
        alias = "policies",
        value_delimiter = ',',
        default_value = "orca"
    )]
    policies: Vec<String>,
    /// Episodes per row, with consecutive seeds.
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory for results.json, results.md and trajectory PNGs
    /// (default: runs/eval-<unix time>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Skip the trajectory figures.
    #[arg(long)]
    no_plot: bool,
    /// Model directory of the `learned` policies (default: the shipped model in models/).
    #[arg(long)]
    model: Option<PathBuf>,
}

fn eval_command(a: EvalArgs) -> Result<()> {
    let setups = match (&a.suite, &a.scenario) {
        (Some(s), _) => {
            if a.agents.is_some() || a.radius.is_some() {
                return Err(BadInput(
                    "--agents/--radius: not allowed with --suite (the suite fixes them)".into(),
                )
                .into());
            }
            eval::suite(s)?
        }
        (None, Some(name)) => vec![eval::Setup {
            scenario: name.clone(),
            options: ScenarioOptions {
                agents: a.agents,
                radius: a.radius,
                speed: a.speed,
                offset: a.offset,
                seed: 0,
            },
        }],
        (None, None) => return Err(BadInput("--scenario or --suite is required".into()).into()),
    };
    let out = a.out.unwrap_or_else(eval::default_out);
    let started = std::time::Instant::now();
    // SIGINT/SIGTERM: finish the episodes in flight, then write what finished (marked
    // interrupted); a second signal exits at once.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 130, Arc::clone(&stop))
            .and_then(|_| signal_hook::flag::register(sig, Arc::clone(&stop)))
            .with_context(|| format!("installing the handler of signal {sig}"))?;
    }
    let evaluation = eval::evaluate(
        &setups,
        &a.policies,
        a.seeds,
        a.seed,
        &out,
        !a.no_plot,
        a.model.as_deref(),
        &stop,
    )?;
    let rows = evaluation.rows;
    let mut table = report::markdown(&rows);
    let likelihood = report::comm_likelihood_markdown(&rows, "circle", 1000);
    if !likelihood.is_empty() {
        table += &format!(
            "\nCommunication likelihood by inter-agent distance (Table IV; circle rows pooled):\n\n{likelihood}"
        );
    }
    let params = report::params_lines(&rows);
    println!("{table}");
    println!("Parameters not given by the paper, as used:\n{params}");
    // `setup` states what was evaluated in fields, so that scripts (select_model.sh reuses a
    // finished candidate) need not parse `command`.
    let json = serde_json::json!({
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "setup": {
            "suite": a.suite,
            "scenario": a.scenario,
            "policies": a.policies,
            "seed": a.seed,
            "seeds": a.seeds,
            "model": a.model.as_ref().map(|m| m.display().to_string()),
        },
        "wall_s": started.elapsed().as_secs_f64(),
        "episodes": {
            "planned": evaluation.planned,
            "finished": evaluation.finished,
            "failed": evaluation.failed.len(),
        },
        "interrupted": evaluation.interrupted,
        "failed": evaluation.failed,
        "rows": rows,
    });
    if !a.no_plot {
        let mut policies: Vec<&str> = Vec::new();
        for r in &rows {
            if !policies.contains(&r.policy.as_str()) {
                policies.push(&r.policy);
            }
        }
        for p in policies {
            let cells = murmur::plot::ncr_cells(&rows, p);
            if cells.len() > 1 {
                let png = out.join(format!("fig5-{p}.png"));
                murmur::plot::ncr_heatmap_png(
                    &png,
                    &cells,
                    &format!("NCR of {p}: two agents, offset x, speed v"),
                )?;
                eprintln!("wrote {}", png.display());
            }
        }
    }
    let path = out.join("results.json");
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => eval_command(a),
        Command::Run(a) => run::run(a),
        Command::Replay(a) => run::replay(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(run::ChildExit(code)) = e.downcast_ref::<run::ChildExit>() {
                // murmur-world has already said why.
                return ExitCode::from(*code);
            }
            eprintln!("error: {e:#}");
            if e.downcast_ref::<BadInput>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
