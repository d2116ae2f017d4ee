//! Fixed-size payloads (DESIGN §3). Plain `#[repr(C)]` data: no pointers, no padding surprises
//! (sizes are asserted at compile time), so the same bytes can live in shared memory.

use crate::{MAP_LEN, MAX_NEIGHBORS, PROTOCOL_VERSION};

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
pub struct Neighbor {
    pub id: u32,
    pub position: [f32; 2],
    pub velocity: [f32; 2],
    pub radius: f32,
}

/// Everything one agent learns from the world at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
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
}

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
        }
    }
}

// Layout is part of the protocol: a change here must be a deliberate version bump.
const _: () = assert!(std::mem::size_of::<EgoState>() == 40);
const _: () = assert!(std::mem::size_of::<Neighbor>() == 24);
const _: () =
    assert!(std::mem::size_of::<Observation>() == 16 + 40 + 4 + 24 * MAX_NEIGHBORS + MAP_LEN);
const _: () =
    assert!(std::mem::size_of::<Observation>() % std::mem::align_of::<Observation>() == 0);
const _: () = assert!(std::mem::size_of::<Action>() == 40);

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
