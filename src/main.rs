//! `murmur`: the command-line front of murmur: `eval` (many episodes in this process),
//! `run` (one swarm of processes) and `replay`. The commands live in the library
//! (`murmur::eval_cli`, `murmur::run`); this file only dispatches and maps errors to exit
//! codes (2: bad input, else 1, or the world's own code).

use clap::{Parser, Subcommand};
use murmur::{BadInput, eval_cli, run};
use std::process::ExitCode;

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
    Eval(eval_cli::EvalArgs),
    /// Run one episode as a swarm of processes over iceoryx2 (murmur-world + one murmur-agent
    /// per robot): prints the metrics table, writes summary.json, recording.bin and
    /// trajectory.png to --out (and, asked, an animated GIF and an MCAP file).
    Run(Box<run::RunCmd>),
    /// Draw a recorded run again: the trajectory figure, an animated GIF (--gif), an MCAP
    /// file for Foxglove (--mcap).
    Replay(run::ReplayArgs),
    /// Make a CA and one certificate per process (world, agent-0 … agent-N-1) for a swarm
    /// across hosts over mutual TLS (`--zenoh-tls DIR`; SECURITY.md).
    Certs(murmur::certs::CertsArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => eval_cli::eval(a),
        Command::Run(a) => run::run(*a),
        Command::Replay(a) => run::replay(a),
        Command::Certs(a) => murmur::certs::certs(a),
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
