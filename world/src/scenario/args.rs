//! The scenario flags every command line shares (`murmur eval`, `murmur run`,
//! `murmur-world`): one definition, flattened into each with `#[command(flatten)]`, so the
//! three cannot drift apart in names, help or meaning.

use super::ScenarioOptions;
use murmur_protocol::argv::Argv;

/// Overrides of a built-in scenario's parameters (refused for scenario files, which say them
/// themselves).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct ScenarioArgs {
    /// Number of agents (built-in scenarios only).
    #[arg(long)]
    pub agents: Option<usize>,
    /// Robot radius in metres (built-in scenarios only).
    #[arg(long)]
    pub radius: Option<f64>,
    /// Preferred speed in m/s (built-in scenarios only).
    #[arg(long)]
    pub speed: Option<f64>,
    /// Lateral offset x in metres (pair-parallel, pair-opposite).
    #[arg(long)]
    pub offset: Option<f64>,
    /// Show each robot a subgoal along a grid route round the static obstacles when its goal
    /// is out of straight sight (every policy alike; off: the paper's observation).
    #[arg(long)]
    pub subgoals: bool,
}

impl ScenarioArgs {
    /// The options of the scenario of `seed`.
    pub fn options(&self, seed: u64) -> ScenarioOptions {
        ScenarioOptions {
            agents: self.agents,
            radius: self.radius,
            speed: self.speed,
            offset: self.offset,
            seed,
            subgoals: self.subgoals,
        }
    }

    /// The flags given, to hand on to a child process.
    pub fn to_argv(&self, argv: Argv) -> Argv {
        argv.opt("--agents", self.agents)
            .opt("--radius", self.radius)
            .opt("--speed", self.speed)
            .opt("--offset", self.offset)
            .switch("--subgoals", self.subgoals)
    }
}
