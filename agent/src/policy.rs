//! What every policy offers the runners: one decision per observation.
//!
//! The runners (in-process, multi-process, training) only know this trait, so policies can be
//! swapped by name without the runners learning anything about them.

use murmur_protocol::{
    ACTIONS, Action, AgentStatus, MSG_DIM, Observation, PolicyKind, TURN_ANGLES,
};

use crate::features::{FeatureError, check_observation};
use crate::wrap_angle;

/// Why a policy could not decide.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    /// One instance serves one agent; an observation for another agent means mis-wiring, and
    /// deciding on it would silently steer the wrong robot.
    #[error("policy of agent {expected} received an observation for agent {found}")]
    WrongAgent { expected: u32, found: u32 },
    #[error(transparent)]
    Observation(#[from] FeatureError),
    /// A model could not be loaded or run (missing runtime or file, contract mismatch).
    #[error("{0}")]
    Model(String),
}

/// A policy's choice for one tick, before it is stamped into a wire [`Action`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// Speed, m/s (the world clamps it to [0, v_pref]).
    pub speed: f64,
    /// Heading change, radians (the world wraps it to (−π, π]).
    pub turn: f64,
    /// Index into [`ACTIONS`] when the policy chose a discrete action; `None` when continuous.
    pub action_index: Option<u8>,
    /// Message requests sent this tick (0 for policies that do not talk).
    pub requests_sent: u16,
    /// Neighbours the agent observed, i.e. those a broadcast policy would have asked: the
    /// denominator of the NCR metric.
    pub neighbors_observed: u16,
    /// The collision shield replaced the policy's own best action ([`crate::shield`]).
    pub shield_overrode: bool,
    /// Some output of the model behind this decision was NaN or infinite (a learned policy
    /// whose every logit is so refuses instead: `LearnedModel::logits`).
    pub nonfinite_outputs: bool,
}

impl Decision {
    /// A continuous command.
    pub fn continuous(obs: &Observation, speed: f64, turn: f64) -> Self {
        Self {
            speed,
            turn,
            action_index: None,
            requests_sent: 0,
            neighbors_observed: observed(obs),
            shield_overrode: false,
            nonfinite_outputs: false,
        }
    }

    /// Discrete action `index` of [`ACTIONS`], scaled by the agent's preferred speed. `None` if
    /// `index` is out of range.
    pub fn discrete(obs: &Observation, index: u8) -> Option<Self> {
        let a = ACTIONS.get(usize::from(index))?;
        Some(Self {
            speed: a.speed_factor * f64::from(obs.ego.v_pref),
            turn: a.turn,
            action_index: Some(index),
            requests_sent: 0,
            neighbors_observed: observed(obs),
            shield_overrode: false,
            nonfinite_outputs: false,
        })
    }

    /// Stand still and keep the heading.
    pub fn stop(obs: &Observation) -> Self {
        Self::continuous(obs, 0.0, 0.0)
    }

    /// Stamps the decision with the observation's tick and agent id.
    pub fn to_action(&self, obs: &Observation) -> Action {
        let index = self.action_index.map_or(-1, i32::from);
        let mut a = Action::new(
            obs.tick,
            obs.agent_id,
            index,
            self.speed as f32,
            self.turn as f32,
        );
        a.requests_sent = self.requests_sent;
        a.shield_overrides = u8::from(self.shield_overrode);
        a.nonfinite_outputs = u8::from(self.nonfinite_outputs);
        a.neighbors_observed = self.neighbors_observed;
        a
    }
}

fn observed(obs: &Observation) -> u16 {
    // At most MAX_NEIGHBORS = 32, so the conversion cannot saturate in practice.
    u16::try_from(obs.neighbors().len()).unwrap_or(u16::MAX)
}

/// A message received from a neighbour: what it made at `tick` (earlier than ours).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reply {
    pub sender: u32,
    pub tick: u32,
    pub message: [f32; MSG_DIM],
}

/// What a policy wants to say and whom it would ask, before any message moves.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommPlan {
    /// This tick's own message; peers are served it from the next tick on. `None`: silent.
    pub message: Option<[f32; MSG_DIM]>,
    /// Neighbour ids the policy would request messages from (its *selective* choice; the
    /// runtime replaces it by all or none for the broadcast / no-comm variants).
    pub links: Vec<u32>,
}

/// A decision maker for ONE agent (as one agent process would be): it may keep state from tick
/// to tick, which is why its methods take `&mut self`.
///
/// A tick has two phases so that the message exchange can sit between them wherever the agent
/// runs: [`Policy::plan`] (own message, links), then the runtime fetches the chosen peers'
/// messages (in-process from a board, multi-process over iceoryx2 with a deadline), then
/// [`Policy::act`] with whatever replies came back in time.
pub trait Policy {
    /// Which policy this is (its command-line name is `kind().name()`: spelt once, in the
    /// kinds' table). A wrapper such as the shield's says its inner policy's kind.
    fn kind(&self) -> PolicyKind;
    /// Phase 1: the own message and the peers to ask. Policies that do not talk keep the
    /// default (silent, no links).
    fn plan(&mut self, obs: &Observation) -> Result<CommPlan, PolicyError> {
        let _ = obs;
        Ok(CommPlan::default())
    }
    /// Phase 2: decides for the tick of `obs` from the replies that arrived; refuses
    /// observations that fail validation.
    fn act(&mut self, obs: &Observation, replies: &[Reply]) -> Result<Decision, PolicyError>;
    /// Both phases without any communication.
    fn decide(&mut self, obs: &Observation) -> Result<Decision, PolicyError> {
        self.plan(obs)?;
        self.act(obs, &[])
    }
}

/// Index of the largest score (the first on ties): how the network policies turn
/// probabilities or logits into their deterministic action.
pub fn argmax(scores: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in scores.iter().enumerate() {
        if v > scores[best] {
            best = i;
        }
    }
    best
}

/// Checks shared by every policy: the observation is usable and addressed to this agent.
pub(crate) fn check(agent_id: u32, obs: &Observation) -> Result<(), PolicyError> {
    check_observation(obs)?;
    if obs.agent_id != agent_id {
        return Err(PolicyError::WrongAgent {
            expected: agent_id,
            found: obs.agent_id,
        });
    }
    Ok(())
}

/// Whether the agent's episode is over (arrived, collided, ...): the world no longer moves it,
/// so policies answer with [`Decision::stop`] without deciding.
pub(crate) fn is_finished(obs: &Observation) -> bool {
    obs.status().is_some_and(AgentStatus::is_final)
}

/// Turns toward the goal by the nearest of the discrete turns, at full speed, ignoring every
/// neighbour and obstacle.
///
/// It is the simplest policy that still reaches goals in free space, so runner tests can check
/// arrivals and collisions against trajectories that are easy to predict, and any real policy
/// can be compared against it.
#[derive(Debug, Clone)]
pub struct GoStraight {
    agent_id: u32,
}

impl GoStraight {
    pub fn new(agent_id: u32) -> Self {
        Self { agent_id }
    }

    /// Index into [`TURN_ANGLES`] nearest to `turn`; on a tie the lower index wins, so the
    /// choice is deterministic.
    fn nearest_turn(turn: f64) -> usize {
        let mut best = 0;
        for (k, &a) in TURN_ANGLES.iter().enumerate() {
            if (a - turn).abs() < (TURN_ANGLES[best] - turn).abs() {
                best = k;
            }
        }
        best
    }
}

/// First action index of the full-speed row of [`ACTIONS`] (speed factor 1.0).
const FULL_SPEED_ROW: usize = 2 * TURN_ANGLES.len();

impl Policy for GoStraight {
    fn kind(&self) -> PolicyKind {
        PolicyKind::GoStraight
    }

    fn act(&mut self, obs: &Observation, _replies: &[Reply]) -> Result<Decision, PolicyError> {
        check(self.agent_id, obs)?;
        if is_finished(obs) {
            return Ok(Decision::stop(obs));
        }
        let e = &obs.ego;
        let dx = f64::from(e.goal[0]) - f64::from(e.position[0]);
        let dy = f64::from(e.goal[1]) - f64::from(e.position[1]);
        // On the goal itself any direction is as good: keep the heading.
        let needed = if dx.hypot(dy) < crate::features::GOAL_DIRECTION_EPS {
            0.0
        } else {
            wrap_angle(dy.atan2(dx) - f64::from(e.heading))
        };
        let index = FULL_SPEED_ROW + Self::nearest_turn(needed);
        // index < 27 by construction.
        let index = u8::try_from(index).unwrap_or(u8::MAX);
        Ok(Decision::discrete(obs, index).unwrap_or_else(|| Decision::stop(obs)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use murmur_protocol::{EgoState, Neighbor, PROTOCOL_VERSION};
    use std::f64::consts::PI;

    fn at(position: [f32; 2], heading: f32, goal: [f32; 2]) -> Observation {
        Observation {
            agent_id: 3,
            tick: 41,
            ego: EgoState {
                position,
                velocity: [0.0, 0.0],
                goal,
                heading,
                radius: 0.5,
                v_pref: 1.5,
                initial_goal_distance: 5.0,
            },
            ..Observation::default()
        }
    }

    #[test]
    fn go_straight_picks_the_nearest_turn_at_full_speed() {
        let mut p = GoStraight::new(3);
        // Goal dead ahead: index 22 (full speed, no turn).
        let d = p.decide(&at([0.0, 0.0], 0.0, [5.0, 0.0])).unwrap();
        assert_eq!(d.action_index, Some(22));
        assert_eq!((d.speed, d.turn), (1.5, 0.0));
        // Goal behind on the left (needed turn +3π/4): clamp to the largest left turn, 26.
        let d = p.decide(&at([0.0, 0.0], 0.0, [-1.0, 1.0])).unwrap();
        assert_eq!(d.action_index, Some(26));
        assert_eq!(d.turn, PI / 6.0);
        // Goal at −π/10 to the right: nearest of −π/8 (|Δ| = π/40) and −π/12 (π/60) is −π/12.
        let (s, c) = (-PI / 10.0).sin_cos();
        let d = p
            .decide(&at([0.0, 0.0], 0.0, [c as f32, s as f32]))
            .unwrap();
        assert_eq!(d.action_index, Some(20));
        assert_eq!(d.turn, -PI / 12.0);
        // On the goal: keep the heading.
        let d = p.decide(&at([1.0, 1.0], 2.0, [1.0, 1.0])).unwrap();
        assert_eq!(d.action_index, Some(22));
    }

    #[test]
    fn go_straight_stops_once_the_episode_is_over() {
        let mut p = GoStraight::new(3);
        let mut o = at([0.0, 0.0], 0.0, [5.0, 0.0]);
        o.status = AgentStatus::Arrived as u32;
        assert_eq!(p.decide(&o).unwrap(), Decision::stop(&o));
    }

    #[test]
    fn ties_go_to_the_lower_index() {
        // Exactly between −π/6 (index 0) and −π/8 (index 1).
        assert_eq!(GoStraight::nearest_turn(-(PI / 6.0 + PI / 8.0) / 2.0), 0);
        assert_eq!(GoStraight::nearest_turn(-PI), 0);
        assert_eq!(GoStraight::nearest_turn(PI), 8);
    }

    #[test]
    fn decision_becomes_a_stamped_action() {
        let mut o = at([0.0, 0.0], 0.0, [5.0, 0.0]);
        o.neighbor_count = 2;
        o.neighbors[0] = Neighbor {
            id: 1,
            position: [3.0, 0.0],
            ..Neighbor::default()
        };
        o.neighbors[1] = Neighbor {
            id: 2,
            position: [0.0, 3.0],
            ..Neighbor::default()
        };
        let d = Decision::discrete(&o, 13).unwrap();
        assert_eq!(d.neighbors_observed, 2);
        assert_eq!((d.speed, d.turn), (0.75, 0.0)); // half of v_pref = 1.5, no turn
        let a = Decision {
            requests_sent: 1,
            ..d
        }
        .to_action(&o);
        assert_eq!(
            (a.version, a.tick, a.agent_id, a.action_index),
            (PROTOCOL_VERSION, 41, 3, 13)
        );
        assert_eq!((a.speed, a.turn), (0.75, 0.0));
        assert_eq!((a.neighbors_observed, a.requests_sent), (2, 1));
        assert_eq!((a.requests_answered, a.requests_timed_out), (0, 0));
        let c = Decision::continuous(&o, 0.3, -0.2).to_action(&o);
        assert_eq!((c.action_index, c.speed, c.turn), (-1, 0.3, -0.2));
        assert_eq!(Decision::discrete(&o, 27), None);
    }

    #[test]
    fn refuses_invalid_observations() {
        let mut p = GoStraight::new(3);
        let o = Observation {
            status: 99,
            ..at([0.0, 0.0], 0.0, [1.0, 0.0])
        };
        assert!(matches!(p.decide(&o), Err(PolicyError::Observation(_))));
    }

    #[test]
    fn argmax_takes_the_first_maximum() {
        assert_eq!(argmax(&[0.1, 0.4, 0.4, 0.1]), 1);
        assert_eq!(argmax(&[-3.0]), 0);
        assert_eq!(argmax(&[0.0, 2.0, -1.0, 2.0]), 1);
    }
}
