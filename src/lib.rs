//! The `murmur` command's library: the in-process evaluation runner (`murmur eval`), its
//! paper-style reports and plots, and the front of the multi-process swarm (`murmur run`,
//! `murmur replay`). It is a library beside the binary so that the integration tests can run
//! the very in-process runner the command uses and compare it with the swarm, tick for tick.

pub mod animate;
pub mod certs;
pub mod eval;
pub mod eval_cli;
pub mod mcap_export;
pub mod plot;
pub mod report;
pub mod robustness;
pub mod run;

/// Input the user can fix: reported with exit code 2 (architecture §6), naming field and value. One
/// type for the whole workspace, so a refusal deep in the world's flag checks and one of the
/// CLI's own exit alike.
pub use murmur_world::BadInput;
