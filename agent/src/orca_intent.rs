//! `orca-intent`: ORCA that talks. Communication that is real before a learned model exists:
//! an agent's message carries its *intent* (where it wants to go), and a requester plans
//! against its peers' intended velocities instead of the velocities it merely observes.
//!
//! Message layout (the first 6 of the 32 floats; the rest are zero):
//! | index | meaning |
//! |---|---|
//! | 0, 1 | preferred velocity, world frame, m/s (v_pref toward the goal, slowed near it) |
//! | 2, 3 | unit direction to the goal, world frame (0, 0 on the goal) |
//! | 4 | preferred speed v_pref, m/s |
//! | 5 | distance to the goal, m |
//!
//! Links (whom to ask): a neighbour whose disk is within [`LINK_DISTANCE`] of ours, or that
//! would touch us within [`LINK_TTC`] at the current observed velocities.
//!
//! What a requester does with the replies is the variant's ([`IntentUse`]):
//! - `orca-intent` plans against each answering peer's preferred velocity as an extra disk;
//! - `orca-priority` splits each avoidance by right of way instead: the agent nearer its goal
//!   has it ([`priority_share`]), so of two agents that meet, one yields and the other keeps
//!   on. Plain ORCA splits every avoidance in equal halves, which is what lets a symmetric
//!   crowd jam; the goal distance that breaks the tie is private (a robot sees where its
//!   neighbours are, not where they are going), so only a message can carry it. A peer that
//!   does not answer gets the equal half, so asking nobody is plain ORCA.

use crate::orca::{Orca, RECIPROCAL_SHARE, preferred_velocity};
use crate::policy::{CommPlan, Decision, Policy, PolicyError, Reply, check, is_finished};
use murmur_protocol::{MSG_DIM, Neighbor, Observation, PolicyKind};

/// Surface-to-surface distance under which a neighbour is always asked, metres.
pub const LINK_DISTANCE: f64 = 1.0;
/// Time to collision under which a neighbour is asked, seconds (ORCA's horizon is 5 s; asking
/// only for the nearer part keeps NCR low while covering every conflict ORCA acts on first).
pub const LINK_TTC: f64 = 3.0;

/// Time until the two disks touch if both keep their velocities; ∞ if they never do, 0 if
/// they already touch.
pub fn time_to_collision(obs: &Observation, n: &Neighbor) -> f64 {
    let e = &obs.ego;
    let p = [
        f64::from(n.position[0] - e.position[0]),
        f64::from(n.position[1] - e.position[1]),
    ];
    let v = [
        f64::from(n.velocity[0] - e.velocity[0]),
        f64::from(n.velocity[1] - e.velocity[1]),
    ];
    let r = f64::from(e.radius + n.radius);
    let c = p[0] * p[0] + p[1] * p[1] - r * r;
    if c <= 0.0 {
        return 0.0;
    }
    let a = v[0] * v[0] + v[1] * v[1];
    let b = p[0] * v[0] + p[1] * v[1];
    if a == 0.0 || b >= 0.0 {
        return f64::INFINITY;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return f64::INFINITY;
    }
    (-b - disc.sqrt()) / a
}

/// The distance from `obs`'s agent to its (shown) goal, metres: index 5 of its intent message,
/// and what the right of way compares.
pub fn goal_distance(obs: &Observation) -> f64 {
    let e = &obs.ego;
    f64::from(e.goal[0] - e.position[0]).hypot(f64::from(e.goal[1] - e.position[1]))
}

/// The intent message of `obs`'s agent (layout in the module doc).
pub fn intent_message(obs: &Observation) -> [f32; MSG_DIM] {
    let e = &obs.ego;
    let v = preferred_velocity(obs);
    let d = [
        f64::from(e.goal[0] - e.position[0]),
        f64::from(e.goal[1] - e.position[1]),
    ];
    let dist = goal_distance(obs);
    let dir = if dist > 0.0 {
        [d[0] / dist, d[1] / dist]
    } else {
        [0.0, 0.0]
    };
    let mut m = [0.0f32; MSG_DIM];
    m[0] = v[0] as f32;
    m[1] = v[1] as f32;
    m[2] = dir[0] as f32;
    m[3] = dir[1] as f32;
    m[4] = e.v_pref;
    m[5] = dist as f32;
    m
}

/// Largest departure of [`priority_share`] from the equal half: the agent that yields takes
/// 0.8 of the avoidance, the one with the right of way 0.2, so it still reacts to a neighbour
/// that does not yield (one that did not ask, or lost the reply).
pub const PRIORITY_SPREAD: f64 = 0.3;

/// Goal-distance difference (metres) over which [`priority_share`] turns from equal to full
/// priority. Smooth rather than a step, so that two agents at nearly the same distance do not
/// flip who yields from tick to tick.
pub const PRIORITY_SCALE: f64 = 0.25;

/// Goal distance (metres) that a lower id is worth in [`priority_share`]: it breaks the ties
/// of symmetric layouts, where two robots are exactly as far from their goals and equal
/// shares would jam them as in plain ORCA.
pub const ID_TIE_BREAK: f64 = 0.1;

/// This agent's share of avoiding a neighbour when this agent (id `me`) is `mine` metres from
/// its goal and the neighbour (id `them`) `theirs`: the one nearer its goal has the right of
/// way (it is about to leave the crowd, and a finished robot standing on its goal cannot yield
/// at all), and the lower id when the distances are (nearly) equal.
/// `0.5 + PRIORITY_SPREAD · tanh((mine − theirs ± ID_TIE_BREAK) / PRIORITY_SCALE)`, `+` when
/// `me > them`, so the two shares of a pair always add up to 1.
pub fn priority_share(me: u32, mine: f64, them: u32, theirs: f64) -> f64 {
    let tie = match me.cmp(&them) {
        std::cmp::Ordering::Greater => ID_TIE_BREAK,
        std::cmp::Ordering::Less => -ID_TIE_BREAK,
        std::cmp::Ordering::Equal => 0.0,
    };
    RECIPROCAL_SHARE + PRIORITY_SPREAD * ((mine - theirs + tie) / PRIORITY_SCALE).tanh()
}

/// What a requester does with its peers' intents (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntentUse {
    /// `orca-intent`: each answering peer's preferred velocity is one more disk to avoid.
    Velocity,
    /// `orca-priority`: each answering peer's goal distance decides who yields.
    RightOfWay,
}

/// ORCA over communicated intents; see the module doc.
#[derive(Debug, Clone)]
pub struct OrcaIntent {
    agent_id: u32,
    orca: Orca,
    use_: IntentUse,
    shares: Vec<f64>,
}

impl OrcaIntent {
    pub fn new(agent_id: u32) -> Self {
        Self::with_use(agent_id, IntentUse::Velocity)
    }

    pub fn with_use(agent_id: u32, use_: IntentUse) -> Self {
        Self {
            agent_id,
            orca: Orca::new(agent_id),
            use_,
            shares: Vec::with_capacity(murmur_protocol::MAX_NEIGHBORS),
        }
    }
}

/// This agent's share of the avoidance of each observed neighbour (in observation order)
/// given the replies: [`priority_share`] of the goal distances for a peer that answered, the
/// equal half for the others.
pub fn right_of_way_shares(obs: &Observation, replies: &[Reply], out: &mut Vec<f64>) {
    right_of_way_shares_from(
        obs,
        |id| {
            replies
                .iter()
                .find(|r| r.sender == id)
                .map(|r| r.message[5])
        },
        out,
    );
}

/// As [`right_of_way_shares`], with `said(id)` the goal distance neighbour `id` sent (its
/// message's f32 field), `None` for one that did not answer. The training binding, which knows
/// every agent's message, passes those directly.
pub fn right_of_way_shares_from(
    obs: &Observation,
    said: impl Fn(u32) -> Option<f32>,
    out: &mut Vec<f64>,
) {
    let mine = goal_distance(obs);
    out.clear();
    out.extend(obs.neighbors().iter().map(|n| {
        said(n.id).map_or(RECIPROCAL_SHARE, |theirs| {
            priority_share(obs.agent_id, mine, n.id, f64::from(theirs))
        })
    }));
}

/// The message and links of `orca-intent` and `orca-priority` (module doc): the intent
/// message, and the neighbours close enough or converging fast enough to matter.
pub fn intent_plan(obs: &Observation) -> CommPlan {
    let links = obs
        .neighbors()
        .iter()
        .filter(|n| {
            let e = &obs.ego;
            let gap = f64::from(n.position[0] - e.position[0])
                .hypot(f64::from(n.position[1] - e.position[1]))
                - f64::from(e.radius + n.radius);
            gap < LINK_DISTANCE || time_to_collision(obs, n) < LINK_TTC
        })
        .map(|n| n.id)
        .collect();
    CommPlan {
        message: Some(intent_message(obs)),
        links,
    }
}

impl Policy for OrcaIntent {
    fn kind(&self) -> PolicyKind {
        match self.use_ {
            IntentUse::Velocity => PolicyKind::OrcaIntent,
            IntentUse::RightOfWay => PolicyKind::OrcaPriority,
        }
    }

    fn plan(&mut self, obs: &Observation) -> Result<CommPlan, PolicyError> {
        check(self.agent_id, obs)?;
        Ok(intent_plan(obs))
    }

    fn act(&mut self, obs: &Observation, replies: &[Reply]) -> Result<Decision, PolicyError> {
        check(self.agent_id, obs)?;
        if is_finished(obs) {
            return Ok(Decision::stop(obs));
        }
        if self.use_ == IntentUse::RightOfWay {
            right_of_way_shares(obs, replies, &mut self.shares);
            return self.orca.decide_sharing(obs, &self.shares);
        }
        // Plan against what the peers that answered intend *as well as* what they were seen
        // doing: an intent alone ignores the peer's own avoidance (replacing the observed
        // velocity by it collided in 35 % of 16-agent circle runs).
        let intents: Vec<Neighbor> = replies
            .iter()
            .filter_map(|r| {
                let n = obs.neighbors().iter().find(|n| n.id == r.sender)?;
                Some(Neighbor {
                    velocity: [r.message[0], r.message[1]],
                    ..*n
                })
            })
            .collect();
        self.orca.decide_with(obs, &intents)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `shield::facing_x`'s robot with one neighbour, whose id is 5.
    fn pair(other_pos: [f32; 2], other_vel: [f32; 2]) -> Observation {
        let mut o = crate::shield::facing_x(&[(other_pos, other_vel)]);
        o.neighbors[0].id = 5;
        o
    }

    #[test]
    fn time_to_collision_by_hand() {
        // Head-on at 2 m/s closing speed, centres 5 m apart, radii sum 1: touch after 2 s.
        assert_eq!(
            time_to_collision(
                &pair([5.0, 0.0], [-1.0, 0.0]),
                &pair([5.0, 0.0], [-1.0, 0.0]).neighbors[0]
            ),
            2.0
        );
        // Moving apart: never.
        let o = pair([5.0, 0.0], [2.0, 0.0]);
        assert_eq!(time_to_collision(&o, &o.neighbors[0]), f64::INFINITY);
        // Already touching.
        let o = pair([1.0, 0.0], [0.0, 0.0]);
        assert_eq!(time_to_collision(&o, &o.neighbors[0]), 0.0);
    }

    #[test]
    fn links_only_to_close_or_converging_neighbours() {
        let mut p = OrcaIntent::new(0);
        assert_eq!(
            p.plan(&pair([5.0, 0.0], [-1.0, 0.0])).unwrap().links,
            vec![5]
        ); // ttc 2 s
        assert!(
            p.plan(&pair([5.0, 3.0], [1.0, 0.0]))
                .unwrap()
                .links
                .is_empty()
        ); // parallel, 2 m gap
        assert_eq!(
            p.plan(&pair([0.0, 1.8], [1.0, 0.0])).unwrap().links,
            vec![5]
        ); // 0.8 m gap
    }

    #[test]
    fn message_carries_intent() {
        let m = intent_message(&pair([5.0, 3.0], [0.0, 0.0]));
        assert_eq!(&m[..6], &[1.0, 0.0, 1.0, 0.0, 1.0, 10.0]);
        assert!(m[6..].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn priority_share_by_hand() {
        // Equal distances: the lower id has the right of way, by the 0.1 m tie-break.
        let t = 0.3 * (0.1f64 / 0.25).tanh();
        assert_eq!(priority_share(0, 5.0, 1, 5.0), 0.5 - t);
        assert_eq!(priority_share(1, 5.0, 0, 5.0), 0.5 + t);
        // Same id (never two agents): the equal half.
        assert_eq!(priority_share(3, 2.0, 3, 2.0), 0.5);
        // 1 m farther from the goal than the neighbour: this one yields, nearly fully.
        let y = priority_share(0, 6.0, 1, 5.0);
        assert_eq!(y, 0.5 + 0.3 * (0.9f64 / 0.25).tanh());
        assert!(y > 0.79 && y < 0.8);
        // The two shares of any pair add up to 1.
        for (a, b) in [(0.0, 7.0), (3.2, 3.25), (4.0, 1.0)] {
            let sum = priority_share(2, a, 9, b) + priority_share(9, b, 2, a);
            assert!((sum - 1.0).abs() < 1e-15, "{a} {b}: {sum}");
        }
    }

    #[test]
    fn only_a_neighbour_that_answered_gets_a_share_off_the_half() {
        let mut o = pair([3.0, 0.2], [0.0, 0.0]);
        o.neighbors[1] = Neighbor {
            id: 7,
            position: [-3.0, 0.0],
            velocity: [0.0, 0.0],
            radius: 0.5,
        };
        o.neighbor_count = 2;
        let mut shares = Vec::new();
        right_of_way_shares(&o, &[reply_with(7, 4.0)], &mut shares);
        // Agent 0 is 10 m from its goal, agent 7 says 4 m: agent 0 yields to 7.
        assert_eq!(shares, vec![0.5, priority_share(0, 10.0, 7, 4.0)]);
        right_of_way_shares(&o, &[], &mut shares);
        assert_eq!(shares, vec![0.5, 0.5]);
    }

    #[test]
    fn orca_priority_asking_nobody_is_plain_orca() {
        use crate::orca::Orca;
        for o in [pair([3.0, 0.2], [-1.0, 0.0]), pair([1.5, -0.4], [0.0, 0.5])] {
            let mut p = OrcaIntent::with_use(0, IntentUse::RightOfWay);
            assert_eq!(p.kind(), PolicyKind::OrcaPriority);
            assert_eq!(p.plan(&o).unwrap().message, Some(intent_message(&o)));
            assert_eq!(p.act(&o, &[]).unwrap(), Orca::new(0).act(&o, &[]).unwrap());
        }
    }

    #[test]
    fn a_reply_that_takes_the_right_of_way_changes_the_move() {
        // The neighbour, 3 m ahead and coming at us, is 1 m from its goal (we are 10 m from
        // ours): we take 0.8 of the avoidance instead of half.
        let o = pair([3.0, 0.2], [-1.0, 0.0]);
        let mut p = OrcaIntent::with_use(0, IntentUse::RightOfWay);
        let silent = p.act(&o, &[]).unwrap();
        let told = p.act(&o, &[reply_with(5, 1.0)]).unwrap();
        assert_ne!(silent, told);
        // Yielding, it turns away harder than with the equal half.
        assert!(told.turn.abs() > silent.turn.abs(), "{told:?} {silent:?}");
    }

    /// A reply from neighbour `sender` whose message holds `value` at index `k` (0 elsewhere).
    fn reply_at(sender: u32, k: usize, value: f32) -> Reply {
        let mut message = [0.0f32; MSG_DIM];
        message[k] = value;
        Reply {
            sender,
            tick: 0,
            message,
        }
    }

    fn reply_with(sender: u32, goal_distance: f32) -> Reply {
        reply_at(sender, 5, goal_distance)
    }

    #[test]
    fn a_reply_replaces_the_observed_velocity() {
        // The neighbour is seen standing 3 m ahead, but says it is coming at us at 1 m/s:
        // with the reply the agent must not keep full speed straight on.
        let o = pair([3.0, 0.2], [0.0, 0.0]);
        let mut p = OrcaIntent::new(0);
        let silent = p.act(&o, &[]).unwrap();
        let told = p.act(&o, &[reply_at(5, 0, -1.0)]).unwrap();
        assert_ne!(silent, told);
    }
}
