//! `murmur-world`: the world process of a multi-process swarm. It validates its flags (exit 2
//! on bad input, before anything is created or spawned), creates the iceoryx2 services of the
//! run, spawns one `murmur-agent` per robot, runs the episode (lockstep or realtime), shuts
//! the agents down, writes `summary.json` and `recording.bin` and prints a metrics table.
//! Exit codes: 0 success, 1 runtime failure, 2 bad input, 130 / 143 stopped by SIGINT /
//! SIGTERM (what ran is written once ticking had begun).

use clap::Parser;
use murmur_world::swarm::{self, RunArgs, RunConfig};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "murmur-world",
    version,
    about = "World process of a murmur swarm: physics and sensing, observations out over \
             iceoryx2, actions in, agent processes spawned and supervised"
)]
struct Cli {
    #[command(flatten)]
    args: RunArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let cfg = match RunConfig::parse_and_validate(cli.args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(murmur_protocol::EXIT_BAD_INPUT);
        }
    };
    // Before anything is spawned: a swarm that cannot fit is bad input (exit 2), not a
    // failure deep inside iceoryx2 ("creating event ...: InternalFailure").
    for (needed, who) in [
        (
            murmur_protocol::ipc::fds_needed_by_world(cfg.agents),
            format!("a world of {} agents", cfg.agents),
        ),
        (
            murmur_protocol::ipc::fds_needed_by_agent(cfg.agents),
            format!("each agent of {}", cfg.agents),
        ),
    ] {
        if let Err(e) = murmur_protocol::ipc::ensure_fd_limit(needed, &who) {
            eprintln!("error: {e}");
            return ExitCode::from(murmur_protocol::EXIT_BAD_INPUT);
        }
    }
    let stop = match swarm::supervise::stop_flag() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(1);
        }
    };
    eprintln!(
        "murmur-world: run `{}`: {} ({} agents), policy {}, comm {}, mode {}, seed {} -> {}",
        cfg.run_id,
        cfg.scenario.name,
        cfg.agents,
        cfg.policy,
        cfg.comm,
        cfg.mode,
        cfg.seed,
        cfg.out.display()
    );
    match swarm::run(&cfg, stop) {
        Ok(out) => {
            println!("{}", swarm::stats::markdown(&out.summary));
            let params = cfg.scenario.params_line();
            if !params.is_empty() {
                println!("Parameters not given by the paper, as used: {params}");
            }
            eprintln!(
                "murmur-world: wrote {} and {}",
                out.summary_path.display(),
                out.recording_path.display()
            );
            if out.summary.interrupted {
                eprintln!(
                    "murmur-world: interrupted (SIGINT/SIGTERM) at tick {}: the ticks that ran are written, marked \"interrupted\"",
                    out.summary.ticks
                );
                return ExitCode::from(swarm::supervise::interrupted_exit_code());
            }
            let n = out.summary.agents;
            if n > 0 && out.summary.faults.agents_crashed as usize == n {
                // Every robot's process died: the run measured nothing (issue 35: a model that
                // panicked in every agent made `murmur run` exit 0).
                let first = cfg.out.join("agent-0.log");
                eprintln!(
                    "error: every one of the {n} agents crashed; {}",
                    swarm::log_tail(&first)
                );
                return ExitCode::from(1);
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.is::<swarm::Interrupted>() {
                return ExitCode::from(swarm::supervise::interrupted_exit_code());
            }
            // An agent that refused its policy (its model) is bad input, like a bad flag.
            ExitCode::from(if e.is::<swarm::BadInput>() { 2 } else { 1 })
        }
    }
}
