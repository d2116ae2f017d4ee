//! `murmur-agent`: one robot as its own OS process (see `murmur_agent::process`).

use clap::Parser;
use murmur_agent::process::{AgentArgs, PolicyDidNotLoad, run};
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = AgentArgs::parse();
    match run(&args) {
        Ok(reason) => {
            if std::env::var_os("MURMUR_AGENT_VERBOSE").is_some() {
                eprintln!("murmur-agent {}: exit: {reason}", args.id);
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("murmur-agent {}: error: {e:#}", args.id);
            // A policy that does not load is bad input (the world says so too, from the
            // ready sample); anything else is a failure.
            ExitCode::from(if e.is::<PolicyDidNotLoad>() {
                murmur_protocol::EXIT_BAD_INPUT
            } else {
                1
            })
        }
    }
}
