//! Fixed-size payloads (DESIGN §3). Plain `#[repr(C)]` data: no pointers, no padding surprises
//! (sizes are asserted at compile time), so the same bytes can live in shared memory.

use crate::{MAP_LEN, MAX_NEIGHBORS, MSG_DIM, PROTOCOL_VERSION};
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// Where an agent stands in its episode, as the world sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum AgentStatus {
    /// Still on its way: the agent must decide.
    Active = 0,
    /// Reached its goal; stays there and remains an obstacle for others.
    Arrived = 1,
    /// Collided; frozen where it is and still an obstacle for others.
    Collided = 2,
    /// Neither arrived nor collided within the episode limit.
    TimedOut = 3,
    /// Its process died (multi-process runs): it stands still, counted apart from collisions.
    Crashed = 4,
}

impl AgentStatus {
    /// Decodes the wire value; unknown values are refused rather than guessed.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Active,
            1 => Self::Arrived,
            2 => Self::Collided,
            3 => Self::TimedOut,
            4 => Self::Crashed,
            _ => return None,
        })
    }

    /// Active agents are the only ones that move; every other status is final.
    pub fn is_final(self) -> bool {
        self != Self::Active
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Active => "active",
            Self::Arrived => "arrived",
            Self::Collided => "collided",
            Self::TimedOut => "timed_out",
            Self::Crashed => "crashed",
        }
    }
}

/// The observing agent's own full state (observable and hidden parts), world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::EgoState"))]
pub struct EgoState {
    pub position: [f32; 2],
    pub velocity: [f32; 2],
    pub goal: [f32; 2],
    /// Heading ψ in the world frame, radians, in (−π, π].
    pub heading: f32,
    pub radius: f32,
    pub v_pref: f32,
    /// Distance from the start to the goal, kept for the progress reward (eq. 6).
    pub initial_goal_distance: f32,
}

/// What an agent can observe of a neighbour (its *observable* state only), world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::Neighbor"))]
pub struct Neighbor {
    pub id: u32,
    pub position: [f32; 2],
    pub velocity: [f32; 2],
    pub radius: f32,
}

/// Everything one agent learns from the world at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("murmur::Observation")
)]
pub struct Observation {
    pub version: u32,
    pub tick: u32,
    pub agent_id: u32,
    /// [`AgentStatus`] as `u32`.
    pub status: u32,
    pub ego: EgoState,
    pub neighbor_count: u32,
    /// The first `neighbor_count` entries are valid, nearest first; the rest are zero.
    pub neighbors: [Neighbor; MAX_NEIGHBORS],
    /// Heading-aligned crop of the occupancy grid, row-major, 1 = obstacle. Cell `(row, col)`
    /// has its centre at `((col + 0.5 − 15)·res, (row + 0.5 − 15)·res)` in the robot frame
    /// (x forward along the heading, y to the left).
    pub occupancy: [u8; MAP_LEN],
}

impl Default for Observation {
    fn default() -> Self {
        Self {
            version: PROTOCOL_VERSION,
            tick: 0,
            agent_id: 0,
            status: AgentStatus::Active as u32,
            ego: EgoState::default(),
            neighbor_count: 0,
            neighbors: [Neighbor::default(); MAX_NEIGHBORS],
            occupancy: [0; MAP_LEN],
        }
    }
}

/// Why an observation cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    #[error("protocol version mismatch: expected {expected}, found {found}")]
    Version { expected: u32, found: u32 },
    #[error("neighbor_count = {0} exceeds MAX_NEIGHBORS = {MAX_NEIGHBORS}")]
    NeighborCount(u32),
    #[error("status = {0} is not a known agent status")]
    Status(u32),
}

impl Observation {
    /// Checks what a receiver must not take on trust: the version and the counts.
    pub fn validate(&self) -> Result<(), ObservationError> {
        if self.version != PROTOCOL_VERSION {
            return Err(ObservationError::Version {
                expected: PROTOCOL_VERSION,
                found: self.version,
            });
        }
        if self.neighbor_count as usize > MAX_NEIGHBORS {
            return Err(ObservationError::NeighborCount(self.neighbor_count));
        }
        AgentStatus::from_u32(self.status).ok_or(ObservationError::Status(self.status))?;
        Ok(())
    }

    /// The valid neighbour entries (clamped, so a corrupt count cannot read past the array).
    pub fn neighbors(&self) -> &[Neighbor] {
        let n = (self.neighbor_count as usize).min(MAX_NEIGHBORS);
        &self.neighbors[..n]
    }

    pub fn status(&self) -> Option<AgentStatus> {
        AgentStatus::from_u32(self.status)
    }
}

/// An agent's decision for one tick, plus its counters for that tick.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::Action"))]
pub struct Action {
    pub version: u32,
    pub tick: u32,
    pub agent_id: u32,
    /// Index into [`crate::ACTIONS`], or −1 when the policy chose a continuous action.
    pub action_index: i32,
    /// Speed, m/s; the world clamps it to [0, v_pref].
    pub speed: f32,
    /// Heading change, radians; the world wraps it to (−π, π].
    pub turn: f32,
    /// Time spent deciding (features + inference), microseconds.
    pub decision_us: u32,
    /// Time spent waiting for replies, microseconds.
    pub comm_us: u32,
    /// Neighbours this agent could have asked this tick (what broadcast would send).
    pub neighbors_observed: u16,
    pub requests_sent: u16,
    pub requests_answered: u16,
    pub requests_timed_out: u16,
    /// Requests this agent's server answered / deliberately dropped (fault injection) since
    /// its previous action.
    pub replies_served: u16,
    pub replies_dropped: u16,
    /// Round trip of each answered request this tick, microseconds (first
    /// `requests_answered` entries), so the world can build the swarm's latency histogram.
    pub rtt_us: [u32; MAX_NEIGHBORS],
}

/// The `tick` of the Action an agent publishes once its ports are up: "ready".
pub const READY_TICK: u32 = u32::MAX;

impl Action {
    /// A decision with no communication counters yet.
    pub fn new(tick: u32, agent_id: u32, action_index: i32, speed: f32, turn: f32) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            tick,
            agent_id,
            action_index,
            speed,
            turn,
            decision_us: 0,
            comm_us: 0,
            neighbors_observed: 0,
            requests_sent: 0,
            requests_answered: 0,
            requests_timed_out: 0,
            replies_served: 0,
            replies_dropped: 0,
            rtt_us: [0; MAX_NEIGHBORS],
        }
    }
}

/// A peer asks agent `j` for its message.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::MsgRequest"))]
pub struct MsgRequest {
    pub version: u32,
    pub requester: u32,
    /// The requester's current tick: the server answers with its message of an earlier tick.
    pub tick: u32,
}

/// Agent `j`'s answer: its message of the previous tick (DESIGN §2).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::MsgReply"))]
pub struct MsgReply {
    pub version: u32,
    pub sender: u32,
    /// Tick at which the message was made.
    pub tick: u32,
    /// [`REPLY_MESSAGE`], [`REPLY_EMPTY`] (no message older than the request's tick yet) or
    /// [`REPLY_DROPPED`] (lockstep fault injection: stands for a reply that never came).
    pub valid: u32,
    pub message: [f32; MSG_DIM],
}

impl Default for MsgReply {
    fn default() -> Self {
        Self {
            version: PROTOCOL_VERSION,
            sender: 0,
            tick: 0,
            valid: 0,
            message: [0.0; MSG_DIM],
        }
    }
}

/// `MsgReply::valid`: the reply carries a message.
pub const REPLY_MESSAGE: u32 = 1;
/// `MsgReply::valid`: the sender has no message of an earlier tick yet (first tick).
pub const REPLY_EMPTY: u32 = 0;
/// `MsgReply::valid`: in lockstep runs a dropped request is answered with this marker instead
/// of silence, so the requester acts without it at once instead of waiting out its deadline:
/// the outcome is the same as a lost reply, and lockstep stays independent of machine speed.
pub const REPLY_DROPPED: u32 = 2;

/// What the world tells every agent at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// The episode is over (or the world is stopping): exit.
    Shutdown = 1,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::Control"))]
pub struct Control {
    pub version: u32,
    /// [`ControlKind`] as `u32`.
    pub kind: u32,
    pub tick: u32,
}

// Layout is part of the protocol: a change here must be a deliberate version bump.
const _: () = assert!(std::mem::size_of::<EgoState>() == 40);
const _: () = assert!(std::mem::size_of::<Neighbor>() == 24);
const _: () =
    assert!(std::mem::size_of::<Observation>() == 16 + 40 + 4 + 24 * MAX_NEIGHBORS + MAP_LEN);
const _: () =
    assert!(std::mem::size_of::<Observation>().is_multiple_of(std::mem::align_of::<Observation>()));
const _: () = assert!(std::mem::size_of::<Action>() == 44 + 4 * MAX_NEIGHBORS);
const _: () = assert!(std::mem::size_of::<MsgRequest>() == 12);
const _: () = assert!(std::mem::size_of::<MsgReply>() == 16 + 4 * MSG_DIM);
const _: () = assert!(std::mem::size_of::<Control>() == 12);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_observation_is_valid() {
        assert_eq!(Observation::default().validate(), Ok(()));
    }

    #[test]
    fn version_mismatch_is_refused() {
        let obs = Observation {
            version: PROTOCOL_VERSION + 1,
            ..Observation::default()
        };
        assert_eq!(
            obs.validate(),
            Err(ObservationError::Version {
                expected: PROTOCOL_VERSION,
                found: PROTOCOL_VERSION + 1
            })
        );
    }

    #[test]
    fn corrupt_counts_are_refused_and_never_read_past_the_array() {
        let obs = Observation {
            neighbor_count: 99,
            ..Observation::default()
        };
        assert_eq!(obs.validate(), Err(ObservationError::NeighborCount(99)));
        assert_eq!(obs.neighbors().len(), MAX_NEIGHBORS);
        let obs = Observation {
            status: 17,
            ..Observation::default()
        };
        assert_eq!(obs.validate(), Err(ObservationError::Status(17)));
    }

    #[test]
    fn status_round_trips() {
        for s in [
            AgentStatus::Active,
            AgentStatus::Arrived,
            AgentStatus::Collided,
            AgentStatus::TimedOut,
            AgentStatus::Crashed,
        ] {
            assert_eq!(AgentStatus::from_u32(s as u32), Some(s));
        }
    }
}
