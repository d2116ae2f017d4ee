//! Fixed-size payloads (architecture §3). Plain `#[repr(C)]` data: no pointers, no padding surprises
//! (sizes are asserted at compile time), so the same bytes can live in shared memory.

use crate::{MAP_LEN, MAX_AGENTS, MAX_NEIGHBORS, MSG_DIM, PROTOCOL_VERSION};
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

/// What the radio channel does to one link at one tick (architecture §13): whether a request
/// from the observing agent to that neighbour gets its reply, and how late. The world decides it,
/// because only the world knows both ends' positions and the obstacles between them at that
/// tick, so every runtime (in-process, lockstep, realtime, training) enacts one verdict. It
/// stands for what the air does, not for anything a robot perceives: policies and features
/// never read it; the requester's transport does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::LinkState"))]
pub struct LinkState {
    /// [`LinkFate`] as `u32`.
    pub fate: u32,
    /// Extra one-way-and-back delay of a delivered exchange, microseconds.
    pub delay_us: u32,
}

/// The fate of one request-reply exchange on one link, as the channel decided it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum LinkFate {
    /// The reply comes back, `delay_us` later than the transport alone would bring it.
    Delivered = 0,
    /// The peer is beyond the channel's range: nothing comes back.
    OutOfRange = 1,
    /// Lost on the way (uniform loss, or packet error from a weak signal): nothing comes back.
    Lost = 2,
}

impl LinkFate {
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Delivered,
            1 => Self::OutOfRange,
            2 => Self::Lost,
            _ => return None,
        })
    }
}

impl LinkState {
    pub fn delivered(delay_us: u32) -> Self {
        Self {
            fate: LinkFate::Delivered as u32,
            delay_us,
        }
    }

    pub fn failed(fate: LinkFate) -> Self {
        Self {
            fate: fate as u32,
            delay_us: 0,
        }
    }

    pub fn fate(&self) -> Option<LinkFate> {
        LinkFate::from_u32(self.fate)
    }
}

/// How one link a policy chose ended in its tick (protocol v8). Every chosen link ends in
/// exactly one: the seven causes of the [`Action`] counters, which are these records counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum LinkOutcome {
    /// A reply came back before the comm deadline.
    Answered = 1,
    /// The channel's verdicts: out of range, lost, delayed past the deadline.
    OutOfRange = 2,
    Lost = 3,
    Late = 4,
    /// Delivered by the channel, but not back in time: the transport or host was too slow.
    TimedOut = 5,
    /// Not sent: the peer is gone or its service refused the request.
    Gone = 6,
    /// Chosen, but the channel's bandwidth budget did not let it out.
    OverBudget = 7,
}

impl LinkOutcome {
    pub const ALL: [LinkOutcome; 7] = [
        Self::Answered,
        Self::OutOfRange,
        Self::Lost,
        Self::Late,
        Self::TimedOut,
        Self::Gone,
        Self::OverBudget,
    ];

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|o| *o as u8 == v)
    }

    /// The name used in legends, MCAP topics and summaries.
    pub fn name(self) -> &'static str {
        match self {
            Self::Answered => "answered",
            Self::OutOfRange => "out_of_range",
            Self::Lost => "lost",
            Self::Late => "late",
            Self::TimedOut => "timed_out",
            Self::Gone => "gone",
            Self::OverBudget => "over_budget",
        }
    }

    /// Whether the request went out (every outcome but over budget).
    pub fn sent(self) -> bool {
        self != Self::OverBudget
    }
}

/// One chosen link of an [`Action`]: whom, how it ended and, answered, its round trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::LinkRecord"))]
pub struct LinkRecord {
    /// Round trip, microseconds (answered links only; 0 otherwise).
    pub rtt_us: u32,
    pub peer: u16,
    /// [`LinkOutcome`] as `u8`.
    pub outcome: u8,
    /// Zero (explicit, so that the struct has no padding bytes on the wire).
    pub reserved: u8,
}

impl LinkRecord {
    pub fn new(peer: u32, outcome: LinkOutcome, rtt_us: u32) -> Self {
        Self {
            rtt_us,
            peer: u16::try_from(peer).unwrap_or(u16::MAX),
            outcome: outcome as u8,
            reserved: 0,
        }
    }

    pub fn outcome(&self) -> Option<LinkOutcome> {
        LinkOutcome::from_u8(self.outcome)
    }
}

/// No bandwidth budget: [`Observation::link_budget`] of an ideal channel.
pub const UNLIMITED_LINKS: u32 = u32::MAX;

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
    /// `links[k]`: the channel's verdict on asking `neighbors[k]` this tick (see [`LinkState`];
    /// not an observation: the transport's, never the policy's).
    pub links: [LinkState; MAX_NEIGHBORS],
    /// Most requests this agent's radio can carry this tick (the channel's bandwidth budget);
    /// the exchange sends the first ones of its link list and counts the rest as over budget.
    /// [`UNLIMITED_LINKS`] without a budget.
    pub link_budget: u32,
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
            links: [LinkState::default(); MAX_NEIGHBORS],
            link_budget: UNLIMITED_LINKS,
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
    #[error("neighbors[{index}].id = {id}: not another agent of a swarm of at most {MAX_AGENTS}")]
    NeighborId { index: usize, id: u32 },
    #[error("{0} is not finite")]
    NotFinite(&'static str),
    #[error("tick = {0} is beyond {MAX_OBSERVED_TICK}")]
    Tick(u32),
    #[error("agent_id = {found} on the observation service of agent {expected}")]
    AgentId { found: u32, expected: u32 },
    #[error("links[{index}].fate = {fate} is not a known link fate")]
    LinkFate { index: usize, fate: u32 },
}

/// Largest tick an observation may carry: no episode runs that long (the world's own limit is
/// far lower), and a rogue sample with a huge tick would otherwise make an agent, which only
/// acts on ticks newer than its last, ignore every later observation.
pub const MAX_OBSERVED_TICK: u32 = 10_000_000;

impl Observation {
    /// Agent `agent_id`'s observation with `ego` and the first [`MAX_NEIGHBORS`] of
    /// `neighbors` (in the order given: the world sends them nearest first), no occupancy and
    /// ideal links: how tests and tools build one without the world.
    pub fn of(agent_id: u32, ego: EgoState, neighbors: &[Neighbor]) -> Self {
        let n = neighbors.len().min(MAX_NEIGHBORS);
        let mut o = Observation {
            agent_id,
            ego,
            neighbor_count: n as u32,
            ..Observation::default()
        };
        o.neighbors[..n].copy_from_slice(&neighbors[..n]);
        o
    }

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
        if self.tick > MAX_OBSERVED_TICK {
            return Err(ObservationError::Tick(self.tick));
        }
        let e = &self.ego;
        let finite = |xs: &[f32]| xs.iter().all(|x| x.is_finite());
        for (name, ok) in [
            ("ego.position", finite(&e.position)),
            ("ego.velocity", finite(&e.velocity)),
            ("ego.goal", finite(&e.goal)),
            (
                "ego.heading/radius/v_pref",
                finite(&[e.heading, e.radius, e.v_pref, e.initial_goal_distance]),
            ),
        ] {
            if !ok {
                return Err(ObservationError::NotFinite(name));
            }
        }
        for (index, n) in self.neighbors().iter().enumerate() {
            if n.id as usize >= MAX_AGENTS || n.id == self.agent_id {
                return Err(ObservationError::NeighborId { index, id: n.id });
            }
            if !(finite(&n.position) && finite(&n.velocity) && n.radius.is_finite()) {
                return Err(ObservationError::NotFinite(
                    "a neighbour's position/velocity/radius",
                ));
            }
            let fate = self.links[index].fate;
            if LinkFate::from_u32(fate).is_none() {
                return Err(ObservationError::LinkFate { index, fate });
            }
        }
        Ok(())
    }

    /// [`Observation::validate`], and addressed to agent `agent`.
    pub fn validate_for(&self, agent: u32) -> Result<(), ObservationError> {
        self.validate()?;
        if self.agent_id != agent {
            return Err(ObservationError::AgentId {
                found: self.agent_id,
                expected: agent,
            });
        }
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
    /// Of `decision_us`: planning (features, encoder, link choice) and acting (actor, the
    /// command), microseconds; the rest is bookkeeping.
    pub plan_us: u32,
    pub act_us: u32,
    /// Neighbours this agent could have asked this tick (what broadcast would send).
    pub neighbors_observed: u16,
    /// Requests sent this tick (the policy's links within the bandwidth budget):
    /// `requests_answered + requests_out_of_range + requests_lost + requests_late +
    /// requests_timed_out + requests_gone`, each request counted in exactly one of them.
    pub requests_sent: u16,
    /// A reply came back in time (with a message, or [`REPLY_EMPTY`] on a first tick).
    pub requests_answered: u16,
    /// The channel's causes ([`LinkFate`]): the peer was out of range; the exchange was lost;
    /// its reply was delayed past the comm deadline. In realtime the requester still waits
    /// out its deadline for them, as it would on a real radio.
    pub requests_out_of_range: u16,
    pub requests_lost: u16,
    pub requests_late: u16,
    /// Nothing came back before the comm deadline although the channel delivered it: the
    /// transport or the host was too slow.
    pub requests_timed_out: u16,
    /// Not sent: the world said the peer is gone (crashed or killed), or its service refused
    /// the request.
    pub requests_gone: u16,
    /// Of the timed-out requests, those whose reply came but failed [`MsgReply::check`].
    pub replies_invalid: u16,
    /// Requests this agent's server refused since its previous action (wrong version,
    /// requester id out of range or its own).
    pub requests_refused: u16,
    /// Observations this agent refused since its previous action
    /// ([`Observation::validate`]): dropped, never decided on.
    pub observations_refused: u32,
    /// Requests this agent's server answered since its previous action.
    pub replies_served: u16,
    /// Links the policy chose but the bandwidth budget did not let out (not sent, so not
    /// in `requests_sent`).
    pub requests_over_budget: u16,
    /// Ports to peers this agent opened this tick, on its request path (a first request to a
    /// peer whose ports were not open) and how long that took, microseconds; and the ports it
    /// closed after this tick because their peer went unasked for `--port-idle-ticks`. The
    /// opening happens before the comm deadline starts, so it delays the action but never
    /// times a request out; counted so that a run shows what it cost.
    pub ports_opened: u16,
    pub ports_closed: u16,
    pub open_us: u32,
    /// Every link the policy chose this tick, in its order (first `link_count` entries;
    /// protocol v8, replacing v7's bare `rtt_us`): the peer, how it ended and an answered
    /// one's round trip. The world builds the latency histogram from it and records it per
    /// tick, so that a replay draws who asked whom and what came of it. The request counters
    /// above are these records counted ([`Action::set_links`]).
    pub links: [LinkRecord; MAX_NEIGHBORS],
    /// Only in the ready sample (`tick == READY_TICK`): empty (all zero) when the agent can
    /// run; else why it cannot, as UTF-8 padded with zeros (its policy did not load: a missing
    /// model file, a broken one, no ONNX Runtime). The agent, not the world, loads the model,
    /// so this is how the world learns of it and ends the run as bad input before the first
    /// tick. See [`Action::ready_refused`] and [`Action::refusal`].
    pub refusal: [u8; REFUSAL_LEN],
    /// Only in the ready sample: the [`crate::SchedClass`] code its message server thread got,
    /// and the one its decision thread gets while it waits for replies.
    pub server_sched: u16,
    pub requester_sched: u16,
    /// 1 when the learned policy's collision shield replaced the policy's own best action this
    /// tick, else 0 (protocol v6), so that a run says how often it stepped in.
    pub shield_overrides: u8,
    /// 1 when some output of the learned model behind this action was NaN or infinite
    /// (protocol v7), counted per run in summary.json's `refused.model_outputs`.
    pub nonfinite_outputs: u8,
    /// Control samples this agent refused since its previous action ([`Control::check`]:
    /// a kind it does not know, or a mask naming agents outside the run; protocol v7).
    pub controls_refused: u16,
    /// Entries of `links` in use.
    pub link_count: u32,
}

/// Bytes of [`Action::refusal`]: room for a reason naming a long model path.
pub const REFUSAL_LEN: usize = 256;

/// Why an action from an agent process was refused (counted and dropped by the world).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ActionError {
    #[error("protocol version {0}")]
    Version(u32),
    #[error("agent_id {found} on the action service of agent {expected}")]
    AgentId { found: u32, expected: u32 },
    #[error("speed {speed} or turn {turn} is not finite")]
    Command { speed: f32, turn: f32 },
    #[error(
        "requests do not add up: sent {sent} != answered {answered} + out of range {out_of_range} + lost {lost} + late {late} + timed out {timed_out} + gone {gone}"
    )]
    Counters {
        sent: u16,
        answered: u16,
        out_of_range: u16,
        lost: u16,
        late: u16,
        timed_out: u16,
        gone: u16,
    },
    #[error("replies_invalid {0} exceeds requests_timed_out {1}")]
    Invalid(u16, u16),
    #[error("link records do not match the counters: {0}")]
    Links(&'static str),
}

impl ActionError {
    /// A short name per cause, for the counters of summary.json.
    pub fn cause(&self) -> &'static str {
        match self {
            ActionError::Version(_) => "version",
            ActionError::AgentId { .. } => "agent_id",
            ActionError::Command { .. } => "command",
            ActionError::Counters { .. } => "counters",
            ActionError::Invalid(..) => "replies_invalid",
            ActionError::Links(_) => "links",
        }
    }
}

impl Action {
    /// Checks an action received on agent `agent`'s action service before the world uses it.
    pub fn check(&self, agent: u32) -> Result<(), ActionError> {
        if self.version != PROTOCOL_VERSION {
            return Err(ActionError::Version(self.version));
        }
        if self.agent_id != agent {
            return Err(ActionError::AgentId {
                found: self.agent_id,
                expected: agent,
            });
        }
        if !(self.speed.is_finite() && self.turn.is_finite()) {
            return Err(ActionError::Command {
                speed: self.speed,
                turn: self.turn,
            });
        }
        let parts = u32::from(self.requests_answered)
            + u32::from(self.requests_out_of_range)
            + u32::from(self.requests_lost)
            + u32::from(self.requests_late)
            + u32::from(self.requests_timed_out)
            + u32::from(self.requests_gone);
        if parts != u32::from(self.requests_sent) {
            return Err(ActionError::Counters {
                sent: self.requests_sent,
                answered: self.requests_answered,
                out_of_range: self.requests_out_of_range,
                lost: self.requests_lost,
                late: self.requests_late,
                timed_out: self.requests_timed_out,
                gone: self.requests_gone,
            });
        }
        if self.replies_invalid > self.requests_timed_out {
            return Err(ActionError::Invalid(
                self.replies_invalid,
                self.requests_timed_out,
            ));
        }
        self.check_links()
    }

    /// The link records against the counters: in range, each a known outcome, and counted
    /// they give the counters (a replay must not draw what the summary does not count).
    fn check_links(&self) -> Result<(), ActionError> {
        if self.link_count as usize > MAX_NEIGHBORS {
            return Err(ActionError::Links("link_count exceeds MAX_NEIGHBORS"));
        }
        let mut counts = [0u32; 8];
        for r in self.links() {
            let Some(o) = r.outcome() else {
                return Err(ActionError::Links("unknown outcome"));
            };
            counts[o as usize] += 1;
        }
        let expect = [
            (LinkOutcome::Answered, self.requests_answered),
            (LinkOutcome::OutOfRange, self.requests_out_of_range),
            (LinkOutcome::Lost, self.requests_lost),
            (LinkOutcome::Late, self.requests_late),
            (LinkOutcome::TimedOut, self.requests_timed_out),
            (LinkOutcome::Gone, self.requests_gone),
            (LinkOutcome::OverBudget, self.requests_over_budget),
        ];
        if expect
            .iter()
            .any(|&(o, c)| counts[o as usize] != u32::from(c))
        {
            return Err(ActionError::Links(
                "a cause's count differs from its records",
            ));
        }
        Ok(())
    }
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
            plan_us: 0,
            act_us: 0,
            neighbors_observed: 0,
            requests_sent: 0,
            requests_answered: 0,
            requests_out_of_range: 0,
            requests_lost: 0,
            requests_late: 0,
            requests_timed_out: 0,
            requests_gone: 0,
            replies_invalid: 0,
            requests_refused: 0,
            observations_refused: 0,
            replies_served: 0,
            requests_over_budget: 0,
            ports_opened: 0,
            ports_closed: 0,
            open_us: 0,
            links: [LinkRecord::default(); MAX_NEIGHBORS],
            refusal: [0; REFUSAL_LEN],
            server_sched: 0,
            requester_sched: 0,
            shield_overrides: 0,
            nonfinite_outputs: 0,
            controls_refused: 0,
            link_count: 0,
        }
    }

    /// The chosen links of this tick (at most [`MAX_NEIGHBORS`]; a policy chooses among the
    /// observed neighbours only), and the request counters they make: `requests_sent` (all but
    /// the over-budget ones), each cause's count and `requests_over_budget`. One place counts,
    /// so the counters and the records cannot disagree.
    pub fn set_links(&mut self, records: &[LinkRecord]) {
        let n = records.len().min(MAX_NEIGHBORS);
        self.links = [LinkRecord::default(); MAX_NEIGHBORS];
        self.links[..n].copy_from_slice(&records[..n]);
        self.link_count = n as u32;
        let count = |o: LinkOutcome| {
            let c = records[..n].iter().filter(|r| r.outcome == o as u8).count();
            u16::try_from(c).unwrap_or(u16::MAX)
        };
        self.requests_answered = count(LinkOutcome::Answered);
        self.requests_out_of_range = count(LinkOutcome::OutOfRange);
        self.requests_lost = count(LinkOutcome::Lost);
        self.requests_late = count(LinkOutcome::Late);
        self.requests_timed_out = count(LinkOutcome::TimedOut);
        self.requests_gone = count(LinkOutcome::Gone);
        self.requests_over_budget = count(LinkOutcome::OverBudget);
        self.requests_sent = u16::try_from(n).unwrap_or(u16::MAX) - self.requests_over_budget;
    }

    /// The records in use (`link_count` clamped to the array).
    pub fn links(&self) -> &[LinkRecord] {
        &self.links[..(self.link_count as usize).min(MAX_NEIGHBORS)]
    }

    /// The ready sample of an agent that cannot run, saying why (cut at a character boundary
    /// to fit [`REFUSAL_LEN`]; an empty reason still reads as a refusal).
    pub fn ready_refused(agent_id: u32, why: &str) -> Self {
        let mut a = Action::new(READY_TICK, agent_id, -1, 0.0, 0.0);
        let why = if why.is_empty() { "refused" } else { why };
        let mut end = why.len().min(REFUSAL_LEN);
        while !why.is_char_boundary(end) {
            end -= 1;
        }
        a.refusal[..end].copy_from_slice(&why.as_bytes()[..end]);
        a
    }

    /// Why the agent cannot run, if this ready sample says so.
    pub fn refusal(&self) -> Option<String> {
        let end = self
            .refusal
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(REFUSAL_LEN);
        (end > 0).then(|| String::from_utf8_lossy(&self.refusal[..end]).into_owned())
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

/// Agent `j`'s answer: its message of the previous tick (architecture §2).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::MsgReply"))]
pub struct MsgReply {
    pub version: u32,
    pub sender: u32,
    /// Tick at which the message was made.
    pub tick: u32,
    /// [`REPLY_MESSAGE`] or [`REPLY_EMPTY`] (no message older than the request's tick yet).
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

/// Largest |value| a message float may have. The learned policy's messages are tanh outputs in
/// [−1, 1] and orca-intent's are velocities of a few m/s; anything beyond is garbage, and a
/// NaN would reach the network (whose argmax then silently picks action 0).
pub const MAX_MESSAGE_ABS: f32 = 1e4;

/// Why a received reply was refused (counted and dropped, never acted on).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ReplyError {
    #[error("protocol version {0}")]
    Version(u32),
    #[error("sender {found} answered a request to {asked}")]
    Sender { found: u32, asked: u32 },
    #[error("valid = {0} is not 0 or 1")]
    Valid(u32),
    #[error("message of tick {tick} answers a request of tick {request}")]
    Tick { tick: u32, request: u32 },
    #[error("message[{index}] = {value} is not finite within ±{bound}")]
    Message {
        index: usize,
        value: f32,
        bound: f32,
    },
}

impl ReplyError {
    /// A short name per cause, for the counters of summary.json.
    pub fn cause(&self) -> &'static str {
        match self {
            ReplyError::Version(_) => "version",
            ReplyError::Sender { .. } => "sender",
            ReplyError::Valid(_) => "valid",
            ReplyError::Tick { .. } => "tick",
            ReplyError::Message { .. } => "message",
        }
    }
}

impl MsgReply {
    /// Checks a reply from `asked` to a request of `request_tick` before anything is taken
    /// from it; on success, its `valid` value ([`REPLY_MESSAGE`] or [`REPLY_EMPTY`]). A
    /// message must be of an earlier tick (architecture §2), finite and within `bound`
    /// ([`crate::PolicyKind::message_bound`] of the run's policy, at most [`MAX_MESSAGE_ABS`]).
    pub fn check(&self, asked: u32, request_tick: u32, bound: f32) -> Result<u32, ReplyError> {
        let bound = bound.min(MAX_MESSAGE_ABS);
        if self.version != PROTOCOL_VERSION {
            return Err(ReplyError::Version(self.version));
        }
        if self.sender != asked {
            return Err(ReplyError::Sender {
                found: self.sender,
                asked,
            });
        }
        match self.valid {
            REPLY_EMPTY => Ok(self.valid),
            REPLY_MESSAGE => {
                if self.tick >= request_tick {
                    return Err(ReplyError::Tick {
                        tick: self.tick,
                        request: request_tick,
                    });
                }
                if let Some((index, &value)) = self
                    .message
                    .iter()
                    .enumerate()
                    .find(|(_, v)| !(v.is_finite() && v.abs() <= bound))
                {
                    return Err(ReplyError::Message {
                        index,
                        value,
                        bound,
                    });
                }
                Ok(REPLY_MESSAGE)
            }
            other => Err(ReplyError::Valid(other)),
        }
    }
}

/// `MsgReply::valid`: the reply carries a message.
pub const REPLY_MESSAGE: u32 = 1;
/// `MsgReply::valid`: the sender has no message of an earlier tick yet (first tick).
pub const REPLY_EMPTY: u32 = 0;

/// What the world tells every agent at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// The episode is over (or the world is stopping): exit.
    Shutdown = 1,
    /// The agents in [`Control::gone`] are gone (crashed or killed): requests to them would
    /// only wait out the deadline. Published whenever that set grows, always the whole set.
    PeersGone = 2,
    /// The agents in [`Control::gone`] must die at once, as if SIGKILLed (`--kill-agent` of an
    /// agent the world did not spawn, e.g. on another host): fault injection across hosts.
    Kill = 3,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("murmur::Control"))]
pub struct Control {
    pub version: u32,
    /// [`ControlKind`] as `u32`.
    pub kind: u32,
    pub tick: u32,
    /// Bit `i % 32` of word `i / 32` set: agent `i` is gone (with [`ControlKind::PeersGone`]).
    pub gone: [u32; MAX_AGENTS / 32],
}

/// Why an agent refused a control sample (counted, never obeyed).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("kind {0} is not shutdown (1), peers-gone (2) or kill (3)")]
    Kind(u32),
    #[error("its mask names agent {0}, outside this run of {1}")]
    Mask(u32, usize),
    #[error("a kill naming nobody")]
    EmptyKill,
}

impl Control {
    /// Checks a control sample of a run of `agents`: a known kind, and a mask naming only
    /// agents of the run (a kill with every bit set, once obeyed by every robot of any run
    /// that saw it, names agents beyond the run's count, so it is refused whole).
    pub fn check(&self, agents: usize) -> Result<(), ControlError> {
        let kind = self.kind;
        if ![
            ControlKind::Shutdown as u32,
            ControlKind::PeersGone as u32,
            ControlKind::Kill as u32,
        ]
        .contains(&kind)
        {
            return Err(ControlError::Kind(kind));
        }
        if let Some(i) =
            (agents.min(MAX_AGENTS) as u32..MAX_AGENTS as u32).find(|&i| self.is_gone(i))
        {
            return Err(ControlError::Mask(i, agents));
        }
        if kind == ControlKind::Kill as u32 && self.gone.iter().all(|&w| w == 0) {
            return Err(ControlError::EmptyKill);
        }
        Ok(())
    }

    /// Whether agent `i` is marked gone.
    pub fn is_gone(&self, i: u32) -> bool {
        let (w, b) = ((i / 32) as usize, i % 32);
        self.gone.get(w).is_some_and(|word| word & (1 << b) != 0)
    }

    /// Marks agent `i` gone (ids beyond [`MAX_AGENTS`] are ignored).
    pub fn set_gone(&mut self, i: u32) {
        let (w, b) = ((i / 32) as usize, i % 32);
        if let Some(word) = self.gone.get_mut(w) {
            *word |= 1 << b;
        }
    }
}

// Layout is part of the protocol: a change here must be a deliberate version bump.
const _: () = assert!(std::mem::size_of::<EgoState>() == 40);
const _: () = assert!(std::mem::size_of::<Neighbor>() == 24);
const _: () = assert!(
    std::mem::size_of::<Observation>()
        == 16 + 40 + 4 + 24 * MAX_NEIGHBORS + MAP_LEN + 8 * MAX_NEIGHBORS + 4
);
const _: () =
    assert!(std::mem::size_of::<Observation>().is_multiple_of(std::mem::align_of::<Observation>()));
const _: () = assert!(std::mem::size_of::<LinkRecord>() == 8);
const _: () = assert!(std::mem::size_of::<Action>() == 76 + 8 * MAX_NEIGHBORS + REFUSAL_LEN + 12);
const _: () = assert!(std::mem::size_of::<MsgRequest>() == 12);
const _: () = assert!(std::mem::size_of::<MsgReply>() == 16 + 4 * MSG_DIM);
const _: () = assert!(std::mem::size_of::<Control>() == 12 + MAX_AGENTS / 8);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_samples_naming_agents_outside_the_run_are_refused() {
        let mut c = Control {
            version: PROTOCOL_VERSION,
            kind: ControlKind::Kill as u32,
            ..Control::default()
        };
        assert_eq!(c.check(8), Err(ControlError::EmptyKill));
        c.set_gone(7);
        assert_eq!(c.check(8), Ok(()));
        c.set_gone(8);
        assert_eq!(c.check(8), Err(ControlError::Mask(8, 8)));
        let all = Control {
            gone: [u32::MAX; MAX_AGENTS / 32],
            ..c
        };
        assert_eq!(all.check(8), Err(ControlError::Mask(8, 8)));
        assert_eq!(all.check(MAX_AGENTS), Ok(()));
        let odd = Control { kind: 9, ..c };
        assert_eq!(odd.check(16), Err(ControlError::Kind(9)));
        let shutdown = Control {
            kind: ControlKind::Shutdown as u32,
            gone: [0; MAX_AGENTS / 32],
            ..c
        };
        assert_eq!(shutdown.check(1), Ok(()));
    }

    #[test]
    fn a_ready_refusal_carries_its_reason_and_fits() {
        assert_eq!(Action::new(READY_TICK, 3, -1, 0.0, 0.0).refusal(), None);
        let a = Action::ready_refused(3, "--model = /m: no encoder.onnx");
        assert_eq!(a.tick, READY_TICK);
        assert_eq!(a.check(3), Ok(()));
        assert_eq!(
            a.refusal().as_deref(),
            Some("--model = /m: no encoder.onnx")
        );
        // Cut at a character boundary: 255 ASCII bytes and a 2-byte character do not fit.
        let long = format!("{}é", "x".repeat(REFUSAL_LEN - 1));
        assert_eq!(
            Action::ready_refused(0, &long).refusal(),
            Some("x".repeat(REFUSAL_LEN - 1))
        );
        assert_eq!(
            Action::ready_refused(0, "").refusal().as_deref(),
            Some("refused")
        );
    }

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
    fn replies_are_checked_field_by_field() {
        let good = MsgReply {
            sender: 3,
            tick: 9,
            valid: REPLY_MESSAGE,
            ..MsgReply::default()
        };
        assert_eq!(good.check(3, 10, MAX_MESSAGE_ABS), Ok(REPLY_MESSAGE));
        let empty = MsgReply {
            valid: REPLY_EMPTY,
            tick: 0,
            ..good
        };
        assert_eq!(empty.check(3, 0, MAX_MESSAGE_ABS), Ok(REPLY_EMPTY));
        let bad = |r: MsgReply| r.check(3, 10, MAX_MESSAGE_ABS).unwrap_err();
        assert_eq!(bad(MsgReply { version: 9, ..good }), ReplyError::Version(9));
        assert_eq!(
            bad(MsgReply { sender: 4, ..good }),
            ReplyError::Sender { found: 4, asked: 3 }
        );
        assert_eq!(bad(MsgReply { valid: 7, ..good }), ReplyError::Valid(7));
        assert_eq!(
            bad(MsgReply { tick: 10, ..good }),
            ReplyError::Tick {
                tick: 10,
                request: 10
            }
        );
        let mut m = good;
        m.message[5] = f32::NAN;
        assert!(matches!(bad(m), ReplyError::Message { index: 5, .. }));
        m.message[5] = 1e30;
        assert_eq!(bad(m).cause(), "message");
        // A learned model's message is a tanh output: 9 999 passes the ORCA bound, not its.
        m.message[5] = 9_999.0;
        assert_eq!(m.check(3, 10, MAX_MESSAGE_ABS), Ok(REPLY_MESSAGE));
        assert_eq!(
            m.check(3, 10, 1.0),
            Err(ReplyError::Message {
                index: 5,
                value: 9_999.0,
                bound: 1.0
            })
        );
        m.message[5] = -1.0;
        assert_eq!(m.check(3, 10, 1.0), Ok(REPLY_MESSAGE));
    }

    #[test]
    fn actions_are_checked_and_their_counters_must_add_up() {
        let mut a = Action::new(5, 2, 22, 1.0, 0.0);
        a.set_links(&[
            LinkRecord::new(7, LinkOutcome::Answered, 310),
            LinkRecord::new(8, LinkOutcome::Lost, 0),
            LinkRecord::new(9, LinkOutcome::TimedOut, 0),
            LinkRecord::new(1, LinkOutcome::Gone, 0),
        ]);
        assert_eq!(
            (
                a.requests_sent,
                a.requests_answered,
                a.requests_lost,
                a.requests_timed_out,
                a.requests_gone
            ),
            (4, 1, 1, 1, 1)
        );
        assert_eq!(a.check(2), Ok(()));
        assert_eq!(
            a.check(3),
            Err(ActionError::AgentId {
                found: 2,
                expected: 3
            })
        );
        let mut b = a;
        b.requests_answered = 2;
        assert_eq!(b.check(2).unwrap_err().cause(), "counters");
        let mut b = a;
        b.speed = f32::NAN;
        assert_eq!(b.check(2).unwrap_err().cause(), "command");
        let mut b = a;
        b.version = 1;
        assert_eq!(b.check(2), Err(ActionError::Version(1)));
        let mut b = a;
        b.replies_invalid = 2;
        assert_eq!(b.check(2), Err(ActionError::Invalid(2, 1)));
        // Counters that add up but are not what the records say: refused too.
        let mut b = a;
        b.requests_lost = 0;
        b.requests_out_of_range = 1;
        assert_eq!(b.check(2).unwrap_err().cause(), "links");
        let mut b = a;
        b.links[0].outcome = 99;
        assert_eq!(b.check(2).unwrap_err().cause(), "links");
        let mut b = a;
        b.link_count = 33;
        assert_eq!(b.check(2).unwrap_err().cause(), "links");
    }

    #[test]
    fn observations_with_bad_ids_floats_or_ticks_are_refused() {
        let mut o = Observation {
            agent_id: 1,
            neighbor_count: 1,
            ..Observation::default()
        };
        o.neighbors[0].id = 2;
        assert_eq!(o.validate(), Ok(()));
        o.links[0].fate = 3;
        assert_eq!(
            o.validate(),
            Err(ObservationError::LinkFate { index: 0, fate: 3 })
        );
        o.links[1].fate = 3; // past the neighbour count: not looked at
        o.links[0] = LinkState::failed(LinkFate::Lost);
        assert_eq!(o.validate(), Ok(()));
        o.neighbors[0].id = 1;
        assert_eq!(
            o.validate(),
            Err(ObservationError::NeighborId { index: 0, id: 1 })
        );
        o.neighbors[0].id = 500;
        assert!(matches!(
            o.validate(),
            Err(ObservationError::NeighborId { .. })
        ));
        o.neighbors[0].id = 2;
        o.neighbors[0].velocity[1] = f32::INFINITY;
        assert!(matches!(o.validate(), Err(ObservationError::NotFinite(_))));
        o.neighbors[0].velocity[1] = 0.0;
        o.ego.goal[0] = f32::NAN;
        assert_eq!(o.validate(), Err(ObservationError::NotFinite("ego.goal")));
        o.ego.goal[0] = 0.0;
        o.tick = u32::MAX - 1;
        assert_eq!(o.validate(), Err(ObservationError::Tick(u32::MAX - 1)));
    }

    #[test]
    fn gone_bits_round_trip() {
        let mut c = Control::default();
        for i in [0, 31, 32, 127] {
            assert!(!c.is_gone(i));
            c.set_gone(i);
            assert!(c.is_gone(i));
        }
        assert!(!c.is_gone(1) && !c.is_gone(126));
        c.set_gone(500);
        assert!(!c.is_gone(500));
        assert_eq!(c.gone, [1 | 1 << 31, 1, 0, 1 << 31]);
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

/// The wire types: plain `#[repr(C)]` data without padding (the size asserts above), for which
/// every bit pattern is a valid value (enums travel as `u32`). That is what lets a transport
/// without shared memory (Zenoh between hosts, architecture §14) carry exactly the bytes
/// iceoryx2 shares, and read them back without a parser.
///
/// # Safety
/// Implement only for such types.
pub unsafe trait Plain: Copy + 'static {}

unsafe impl Plain for Observation {}
unsafe impl Plain for Action {}
unsafe impl Plain for MsgRequest {}
unsafe impl Plain for MsgReply {}
unsafe impl Plain for Control {}

/// The bytes of `v`, as they sit in shared memory.
pub fn to_bytes<T: Plain>(v: &T) -> &[u8] {
    // SAFETY: `T: Plain` has no padding, so every byte is initialised.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// A value of `T` from exactly `size_of::<T>()` bytes (any alignment); `None` for another
/// length. The caller still validates the value (version, counts, finiteness).
pub fn from_bytes<T: Plain>(b: &[u8]) -> Option<T> {
    if b.len() != std::mem::size_of::<T>() {
        return None;
    }
    // SAFETY: the length matches and every bit pattern is a valid `T` (`Plain`).
    Some(unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) })
}

/// [`from_bytes`] for a sample off the network: one of the wrong length becomes the all-zero
/// value, whose version 0 every receiver's check refuses, so that garbage is counted as refused
/// like any other bad sample instead of vanishing.
pub fn from_bytes_or_refused<T: Plain>(b: &[u8]) -> T {
    from_bytes(b).unwrap_or_else(|| {
        // SAFETY: every bit pattern, all zeros included, is a valid `T` (`Plain`).
        unsafe { std::mem::zeroed() }
    })
}

#[cfg(test)]
mod bytes_tests {
    use super::*;

    #[test]
    fn wire_values_round_trip_through_bytes() {
        let mut a = Action::new(7, 3, 22, 1.0, -0.25);
        a.set_links(&[LinkRecord::new(5, LinkOutcome::Answered, 99)]);
        let b = to_bytes(&a).to_vec();
        assert_eq!(b.len(), std::mem::size_of::<Action>());
        assert_eq!(from_bytes::<Action>(&b), Some(a));
        assert_eq!(
            from_bytes::<Action>(&b[1..]),
            None,
            "a short sample is refused"
        );
        let r = MsgRequest {
            version: PROTOCOL_VERSION,
            requester: 2,
            tick: 9,
        };
        assert_eq!(from_bytes::<MsgRequest>(to_bytes(&r)), Some(r));
        let mut o = Observation::default();
        o.links[3] = LinkState::delivered(1234);
        assert_eq!(from_bytes::<Observation>(to_bytes(&o)), Some(o));
    }
}
