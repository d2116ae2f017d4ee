//! murmur's simulator: disk robots with unicycle kinematics among static obstacles.
//!
//! Everything here is pure and deterministic so that the three users of the simulator (the
//! in-process evaluation runner, the multi-process world that serves agents over shared
//! memory, and the training binding) step exactly the same physics and see exactly the same
//! observations. Geometry is exact for collisions; the 0.1 m grid is only what robots *see*.
//! Tick order, thresholds and the reward follow architecture §4 (gym-collision-avoidance where the
//! paper is silent).

pub mod channel;
pub mod episode;
pub mod geometry;
pub mod grid;
pub mod kinematics;
pub mod metrics;
pub mod recording;
pub mod reward;
pub mod route;
pub mod scenario;
pub mod sensing;
pub mod sim;
#[cfg(feature = "ipc")]
pub mod swarm;

/// Input the user can fix: exit code 2 at every binary (architecture §6). The message names the
/// flag or field and its value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

pub use channel::{Channel, ChannelConfig, ChannelError};
pub use episode::{EpisodeResult, Trajectory, run_episode};
pub use geometry::{Shape, Vec2};
pub use metrics::{AgentOutcome, EpisodeOutcome, LinkCounts, Metrics, Scores, metrics};
pub use recording::{Decided, Frame, Link, Recording, TickLog};
pub use scenario::{AgentSpec, Scenario, ScenarioError, ScenarioOptions};
pub use sensing::{Sensing, SensingConfig, SensingError};
pub use sim::{AgentState, Bodies, Command, World};
