//! The message exchange between the two phases of a tick, written once for every runtime.
//!
//! [`exchange`] turns a policy's [`CommPlan`] into the set of peers actually asked (by the
//! communication mode), lets the runtime fetch their replies, and hands those to
//! [`Policy::act`]. The in-process runner fetches from a [`MessageBoard`]; the agent process
//! fetches over iceoryx2 with a deadline. Both therefore count requests, and choose links,
//! identically, which is what makes lockstep runs reproduce in-process runs exactly.

use crate::policy::{CommPlan, Decision, Policy, PolicyError, Reply};
use murmur_protocol::{CommMode, MSG_DIM, Observation};

/// The peers to ask this tick, in the observation's (nearest-first) order.
pub fn links(mode: CommMode, plan: &CommPlan, obs: &Observation) -> Vec<u32> {
    match mode {
        CommMode::None => Vec::new(),
        CommMode::Broadcast => obs.neighbors().iter().map(|n| n.id).collect(),
        // Only observed neighbours can be asked: a policy's stale or invented id is dropped.
        CommMode::Selective => obs
            .neighbors()
            .iter()
            .map(|n| n.id)
            .filter(|id| plan.links.contains(id))
            .collect(),
    }
}

/// What one tick's exchange did, for the counters of the wire `Action`.
#[derive(Debug, Clone, PartialEq)]
pub struct Exchanged {
    pub decision: Decision,
    /// This tick's own message, to be served from the next tick on.
    pub message: Option<[f32; MSG_DIM]>,
    pub requested: u16,
    pub answered: u16,
}

/// One tick of one agent: plan, ask the peers `mode` picks (through `fetch`, which returns
/// the replies that arrived in time, in any order), act on them.
pub fn exchange(
    policy: &mut dyn Policy,
    obs: &Observation,
    mode: CommMode,
    fetch: impl FnOnce(&[u32]) -> Vec<Reply>,
) -> Result<Exchanged, PolicyError> {
    let plan = policy.plan(obs)?;
    let links = links(mode, &plan, obs);
    let mut replies = if links.is_empty() {
        Vec::new()
    } else {
        fetch(&links)
    };
    // Replies arrive in whatever order the peers answered; the policy sees them in link order,
    // so its floating-point work (and a lockstep run) does not depend on scheduling.
    replies.sort_by_key(|r| links.iter().position(|&j| j == r.sender));
    let mut decision = policy.act(obs, &replies)?;
    let requested = u16::try_from(links.len()).unwrap_or(u16::MAX);
    decision.requests_sent = requested;
    Ok(Exchanged {
        decision,
        message: plan.message,
        requested,
        answered: u16::try_from(replies.len()).unwrap_or(u16::MAX),
    })
}

/// In-process message service: each agent's two newest messages, so that a request at tick t
/// is answered with the newest message of a tick < t whatever order agents run in.
#[derive(Debug, Clone, Default)]
pub struct MessageBoard {
    /// Per agent: older, newer `(tick, message)`.
    slots: Vec<[Option<Stamped>; 2]>,
}

type Stamped = (u32, [f32; MSG_DIM]);

impl MessageBoard {
    pub fn new(agents: usize) -> Self {
        Self {
            slots: vec![[None, None]; agents],
        }
    }

    /// Stores `agent`'s message made at `tick`.
    pub fn post(&mut self, agent: u32, tick: u32, message: [f32; MSG_DIM]) {
        if let Some(s) = self.slots.get_mut(agent as usize) {
            if s[1].is_some_and(|(t, _)| t == tick) {
                s[1] = Some((tick, message));
            } else {
                s[0] = s[1];
                s[1] = Some((tick, message));
            }
        }
    }

    /// `agent`'s newest message made before `tick`.
    pub fn serve(&self, agent: u32, tick: u32) -> Option<Reply> {
        let s = self.slots.get(agent as usize)?;
        s.iter()
            .rev()
            .flatten()
            .find(|(t, _)| *t < tick)
            .map(|&(t, message)| Reply {
                sender: agent,
                tick: t,
                message,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use murmur_protocol::Neighbor;

    fn obs_with(ids: &[u32]) -> Observation {
        let mut o = Observation::default();
        for (k, &id) in ids.iter().enumerate() {
            o.neighbors[k] = Neighbor {
                id,
                position: [k as f32 + 1.0, 0.0],
                velocity: [0.0; 2],
                radius: 0.5,
            };
        }
        o.neighbor_count = ids.len() as u32;
        o
    }

    #[test]
    fn modes_pick_links() {
        let o = obs_with(&[4, 2, 9]);
        let plan = CommPlan {
            message: None,
            links: vec![9, 4, 77],
        };
        assert_eq!(links(CommMode::Selective, &plan, &o), vec![4, 9]);
        assert_eq!(links(CommMode::Broadcast, &plan, &o), vec![4, 2, 9]);
        assert!(links(CommMode::None, &plan, &o).is_empty());
    }

    #[test]
    fn board_serves_the_previous_tick_whatever_the_order() {
        let mut b = MessageBoard::new(2);
        assert_eq!(b.serve(1, 0), None);
        b.post(1, 0, [1.0; MSG_DIM]);
        assert_eq!(
            b.serve(1, 0),
            None,
            "a message is never served on the tick it was made"
        );
        assert_eq!(b.serve(1, 1).map(|r| r.tick), Some(0));
        b.post(1, 1, [2.0; MSG_DIM]);
        // A peer asking at tick 1 after agent 1 already moved on still gets tick 0.
        assert_eq!(b.serve(1, 1).map(|r| r.message[0]), Some(1.0));
        assert_eq!(b.serve(1, 2).map(|r| r.message[0]), Some(2.0));
        assert_eq!(b.serve(7, 2), None);
    }
}
