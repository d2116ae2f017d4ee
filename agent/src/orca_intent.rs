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

use crate::orca::{Orca, preferred_velocity};
use crate::policy::{CommPlan, Decision, Policy, PolicyError, Reply, check, is_finished};
use murmur_protocol::{MSG_DIM, Neighbor, Observation};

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

/// The intent message of `obs`'s agent (layout in the module doc).
pub fn intent_message(obs: &Observation) -> [f32; MSG_DIM] {
    let e = &obs.ego;
    let v = preferred_velocity(obs);
    let d = [
        f64::from(e.goal[0] - e.position[0]),
        f64::from(e.goal[1] - e.position[1]),
    ];
    let dist = d[0].hypot(d[1]);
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

/// ORCA over communicated intents; see the module doc.
#[derive(Debug, Clone)]
pub struct OrcaIntent {
    agent_id: u32,
    orca: Orca,
}

impl OrcaIntent {
    pub fn new(agent_id: u32) -> Self {
        Self {
            agent_id,
            orca: Orca::new(agent_id),
        }
    }
}

impl Policy for OrcaIntent {
    fn name(&self) -> &str {
        "orca-intent"
    }

    fn plan(&mut self, obs: &Observation) -> Result<CommPlan, PolicyError> {
        check(self.agent_id, obs)?;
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
        Ok(CommPlan {
            message: Some(intent_message(obs)),
            links,
        })
    }

    fn act(&mut self, obs: &Observation, replies: &[Reply]) -> Result<Decision, PolicyError> {
        check(self.agent_id, obs)?;
        if is_finished(obs) {
            return Ok(Decision::stop(obs));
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
    use murmur_protocol::EgoState;

    fn pair(other_pos: [f32; 2], other_vel: [f32; 2]) -> Observation {
        let mut o = Observation {
            agent_id: 0,
            ego: EgoState {
                position: [0.0, 0.0],
                velocity: [1.0, 0.0],
                goal: [10.0, 0.0],
                heading: 0.0,
                radius: 0.5,
                v_pref: 1.0,
                initial_goal_distance: 10.0,
            },
            ..Observation::default()
        };
        o.neighbors[0] = Neighbor {
            id: 5,
            position: other_pos,
            velocity: other_vel,
            radius: 0.5,
        };
        o.neighbor_count = 1;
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
    fn a_reply_replaces_the_observed_velocity() {
        // The neighbour is seen standing 3 m ahead, but says it is coming at us at 1 m/s:
        // with the reply the agent must not keep full speed straight on.
        let o = pair([3.0, 0.2], [0.0, 0.0]);
        let mut p = OrcaIntent::new(0);
        let silent = p.act(&o, &[]).unwrap();
        let mut msg = [0.0f32; MSG_DIM];
        msg[0] = -1.0;
        let told = p
            .act(
                &o,
                &[Reply {
                    sender: 5,
                    tick: 0,
                    message: msg,
                }],
            )
            .unwrap();
        assert_ne!(silent, told);
    }
}
