//! Wire types and shared numbers of murmur.
//!
//! Every process of a swarm (the world, each agent) and the in-process runner agree on exactly
//! these types and constants, so an agent decides from the same bytes whether it runs in the
//! world's process or in its own. The payloads are fixed-size `#[repr(C)]` structs without
//! pointers: they can be placed in shared memory as they are (iceoryx2 zero-copy) and their
//! layout is checked at compile time below, so a change of size is a deliberate protocol change
//! (bump [`PROTOCOL_VERSION`]).
//!
//! # The exchange (multi-process swarm)
//! Services are named in [`names`]; all processes use [`ipc::config`] sized for the swarm.
//! 1. **Start.** The world creates, per agent `i`, the `obs` publisher (+ its event notifier),
//!    the `action` subscriber (service with exactly one publisher), the `world/actions` event
//!    listener and the `control` publisher (+ event), then spawns the agents (or waits for
//!    agents started by hand). Each agent opens its services, creates its message server
//!    (`msg`, with its event listener) and its `replies` listener, and publishes one [`Action`]
//!    with `tick = READY_TICK` (notifying `world/actions`); an agent whose policy cannot
//!    load says why in that sample's `refusal` and exits, and the world ends the run as bad
//!    input (exit 2) before the first tick. The world refuses a
//!    [`PROTOCOL_VERSION`] mismatch on that first sample, and an agent refuses one on its
//!    first observation.
//! 2. **Tick t.** The world publishes `Observation(t)` to every live agent and notifies its
//!    `obs` event. An agent whose status is `Active` plans (own message for t, served from t+1
//!    on), requests the messages of the peers it chose (`MsgRequest{tick: t}`; the server
//!    answers with its newest message of a tick < t, so lockstep is deterministic), waits for
//!    replies until its comm deadline, acts, and publishes `Action(t)` (notifying
//!    `world/actions`). Agents whose episode is over publish nothing but keep serving.
//!    Lockstep: the world waits for every active live agent's action; realtime: until the cycle
//!    deadline. A missing action means the agent keeps still this tick (a deadline miss).
//!    When agents crash or are killed, the world publishes `Control{PeersGone}` with the
//!    whole set before the next tick's observations, and agents stop asking them.
//! 3. **End.** The world publishes `Control{Shutdown}` and notifies `control`; agents exit.
//!    An agent also exits by itself within 2 s when the world's node is dead (checked
//!    whenever no observation came for 250 ms) or its parent process changed.

pub mod actions;
pub mod agent_cli;
pub mod argv;
pub mod hash;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod kinds;
pub mod names;
pub mod wire;
#[cfg(feature = "zenoh")]
pub mod zenoh_link;

pub use actions::{ACTIONS, ActionSpec, NUM_ACTIONS, SPEED_FACTORS, TURN_ANGLES};
pub use kinds::{CommMode, PolicyKind, SchedClass, SchedPolicy, TickMode, Transport, UnknownName};
pub use names::{RunId, RunIdError};
pub use wire::{
    Action, ActionError, AgentStatus, Control, ControlError, ControlKind, EgoState, LinkFate,
    LinkOutcome, LinkRecord, LinkState, MAX_MESSAGE_ABS, MAX_OBSERVED_TICK, MsgReply, MsgRequest,
    Neighbor, Observation, ObservationError, Plain, READY_TICK, REFUSAL_LEN, REPLY_EMPTY,
    REPLY_MESSAGE, ReplyError, UNLIMITED_LINKS, from_bytes, from_bytes_or_refused, to_bytes,
};

/// Wraps an angle to (−π, π], the protocol's convention for headings and turns. It lives here
/// because the world (applying turns) and the agents (computing them) must agree on the branch
/// cut: −π maps to +π, never the other way round.
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// One unicycle step (architecture §4): the heading turns first, then the position moves
/// `speed · dt` along it. Returns (position, heading, velocity). It lives here, beside the
/// action table, because an action means this motion to the world that applies it and to an
/// agent that predicts it (the learned policy's shield), and both must agree to the bit.
pub fn unicycle(
    p: [f64; 2],
    heading: f64,
    speed: f64,
    turn: f64,
    dt: f64,
) -> ([f64; 2], f64, [f64; 2]) {
    let h = wrap_angle(heading + turn);
    let v = [h.cos() * speed, h.sin() * speed];
    ([p[0] + v[0] * dt, p[1] + v[1] * dt], h, v)
}

/// Ticks an agent keeps the ports to a peer it no longer asks (`--port-idle-ticks`); 0, the
/// default, keeps them for the run. Closing is there for long runs whose neighbourhoods change,
/// but on this 2-core machine it cost more than it saved: in a realtime 50-agent orca-intent
/// circle with 100 ticks, the agents closed the ~2 600 ports pre-opened at start-up and never
/// asked at tick 100, all at once, and that tick and the next four missed 170 deadlines (0
/// without closing); the ~450 reopened later took 3.7 ms p50, 12 ms p99 each. The most ports
/// an agent holds is its peers either way, since realtime opens them all at start-up.
pub const DEFAULT_PORT_IDLE_TICKS: u32 = 0;

/// Exit status of every murmur binary for input the user can fix (the message names the flag or
/// field and its value), and of an agent whose policy did not load: the world reads an agent's
/// exit with it as that agent's refusal and ends the run as bad input too.
pub const EXIT_BAD_INPUT: u8 = 2;

/// The agent executable the world spawns (beside its own, unless `--agent-bin` says otherwise).
pub const AGENT_BINARY: &str = "murmur-agent";

/// Bumped on every change of a wire type's layout or meaning.
pub const PROTOCOL_VERSION: u32 = 8;

/// How long an agent waits for its replies each tick unless told otherwise, ms. In lockstep
/// and in-process runs, where time is simulated, a reply the channel delays by this much or
/// more is late (architecture §13); in realtime the agent's own clock decides.
pub const DEFAULT_COMM_DEADLINE_MS: u64 = 20;

/// Most neighbours one observation carries (nearest first).
pub const MAX_NEIGHBORS: usize = 32;
/// Most agents one swarm may hold. Agent ids are `u32` on the wire, but every agent owns
/// services and processes; 128 is far above the paper's 50 and bounds what a run may ask for.
pub const MAX_AGENTS: usize = 128;
/// Side of the local occupancy crop, in cells.
pub const MAP_CELLS: usize = 30;
/// Cells in one local occupancy crop.
pub const MAP_LEN: usize = MAP_CELLS * MAP_CELLS;
/// Size of one occupancy cell, metres (global grid and crop alike).
pub const MAP_RESOLUTION: f64 = 0.1;
/// Length of a communicated message vector.
pub const MSG_DIM: usize = 32;
/// Planning cycle, seconds.
pub const DT: f64 = 0.1;
/// Episode limit in ticks; agents still on their way are timed out.
pub const MAX_TICKS: u32 = 500;
/// Goal reached when the centre is within this distance of the goal, metres.
pub const GOAL_TOLERANCE: f64 = 0.2;
/// Neighbours strictly closer than this (centre to centre) are observed, metres.
pub const SENSING_RADIUS: f64 = 8.0;
/// Default robot radius, metres.
pub const DEFAULT_RADIUS: f64 = 0.5;
/// Default preferred speed, m/s.
pub const DEFAULT_V_PREF: f64 = 1.0;

#[cfg(test)]
mod tests {
    use super::wrap_angle;
    use std::f64::consts::{PI, TAU};

    #[test]
    fn wrap_angle_uses_the_half_open_interval() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(0.0), 0.0);
        assert!((wrap_angle(3.0 * PI / 2.0) - (-PI / 2.0)).abs() < 1e-15);
        assert!((wrap_angle(-5.0 * PI / 2.0) - (-PI / 2.0)).abs() < 1e-15);
        assert!((wrap_angle(7.0) - (7.0 - TAU)).abs() < 1e-15);
    }
}
