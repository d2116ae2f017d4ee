//! The message exchange between the two phases of a tick, written once for every runtime.
//!
//! [`exchange`] turns a policy's [`CommPlan`] into the set of peers actually asked (by the
//! communication mode, then the channel's bandwidth budget), lets the runtime fetch their
//! replies, and hands those to [`Policy::act`]. Each request goes out with the channel's
//! verdict on its link, which the world wrote into the observation (architecture §13). The
//! in-process runner fetches from a [`MessageBoard`] and the lockstep agent process over
//! iceoryx2, both settling every verdict with [`settle`] (time is simulated); a realtime agent
//! process enacts it against its clock. All of them count requests, and choose links,
//! identically, which is what makes lockstep runs reproduce in-process runs exactly, channel
//! included.

use crate::policy::{CommPlan, Decision, Policy, PolicyError, Reply};
use murmur_protocol::{
    CommMode, LinkFate, LinkOutcome, LinkRecord, LinkState, MSG_DIM, Observation,
};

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

/// One request the exchange lets out: the peer, and the channel's verdict on the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ask {
    pub peer: u32,
    pub link: LinkState,
}

/// The first `obs.link_budget` of `links` (link order: the policy's, nearest first) with their
/// verdicts, and how many the budget held back.
pub fn asks(obs: &Observation, links: &[u32]) -> (Vec<Ask>, u16) {
    let budget = usize::try_from(obs.link_budget).unwrap_or(usize::MAX);
    let nbrs = obs.neighbors();
    let asks: Vec<Ask> = links
        .iter()
        .take(budget)
        .map(|&peer| Ask {
            peer,
            link: nbrs
                .iter()
                .position(|n| n.id == peer)
                .map_or(LinkState::default(), |k| obs.links[k]),
        })
        .collect();
    let held = u16::try_from(links.len() - asks.len()).unwrap_or(u16::MAX);
    (asks, held)
}

/// How a request ends where time is simulated (the in-process runner, a lockstep swarm): a
/// delivered reply is on time if the channel delays it by less than the comm deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Settled {
    Answered,
    OutOfRange,
    Lost,
    Late,
}

pub fn settle(link: LinkState, deadline_us: u32) -> Settled {
    match link.fate() {
        Some(LinkFate::Delivered) if link.delay_us < deadline_us => Settled::Answered,
        Some(LinkFate::Delivered) => Settled::Late,
        Some(LinkFate::OutOfRange) => Settled::OutOfRange,
        // An unknown fate never passes `Observation::validate`; lost is the safe reading.
        Some(LinkFate::Lost) | None => Settled::Lost,
    }
}

impl Settled {
    pub fn outcome(self) -> LinkOutcome {
        match self {
            Settled::Answered => LinkOutcome::Answered,
            Settled::OutOfRange => LinkOutcome::OutOfRange,
            Settled::Lost => LinkOutcome::Lost,
            Settled::Late => LinkOutcome::Late,
        }
    }
}

/// How this tick's requests ended, peer by peer, as the fetch learnt it: `(peer, outcome,
/// round trip µs)`. A request with no entry timed out. [`Tally::records`] turns it into the
/// wire `Action`'s link records (and so its counters).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Tally {
    events: Vec<(u32, LinkOutcome, u32)>,
}

impl Tally {
    /// The channel's verdict on a request to `peer`; `rtt_us` for an answered one.
    pub fn settled(&mut self, peer: u32, s: Settled, rtt_us: u32) {
        self.events.push((peer, s.outcome(), rtt_us));
    }

    /// Not sent: `peer` is gone or its service refused the request.
    pub fn gone(&mut self, peer: u32) {
        self.events.push((peer, LinkOutcome::Gone, 0));
    }

    /// How many requests ended as `o` so far.
    pub fn count(&self, o: LinkOutcome) -> usize {
        self.events.iter().filter(|e| e.1 == o).count()
    }

    /// One record per chosen link, in link order: the first `requested` were sent (their
    /// outcome as learnt, else timed out), the rest were held back by the budget.
    pub fn records(&self, links: &[u32], requested: u16) -> Vec<LinkRecord> {
        let mut used = vec![false; self.events.len()];
        links
            .iter()
            .enumerate()
            .map(|(k, &peer)| {
                if k >= usize::from(requested) {
                    return LinkRecord::new(peer, LinkOutcome::OverBudget, 0);
                }
                let found = self
                    .events
                    .iter()
                    .enumerate()
                    .position(|(e, ev)| !used[e] && ev.0 == peer);
                match found {
                    Some(e) => {
                        used[e] = true;
                        LinkRecord::new(peer, self.events[e].1, self.events[e].2)
                    }
                    None => LinkRecord::new(peer, LinkOutcome::TimedOut, 0),
                }
            })
            .collect()
    }
}

/// What one tick's exchange did, for the counters of the wire `Action`.
#[derive(Debug, Clone, PartialEq)]
pub struct Exchanged {
    pub decision: Decision,
    /// This tick's own message, to be served from the next tick on.
    pub message: Option<[f32; MSG_DIM]>,
    /// The peers the policy chose (in link order), before the budget.
    pub links: Vec<u32>,
    /// Requests sent (within the budget), and chosen links the budget held back.
    pub requested: u16,
    pub over_budget: u16,
    pub answered: u16,
}

/// One tick of one agent: plan, ask the peers `mode` picks within the channel's budget
/// (through `fetch`, which returns the replies that arrived in time, in any order), act on them.
pub fn exchange(
    policy: &mut dyn Policy,
    obs: &Observation,
    mode: CommMode,
    fetch: impl FnOnce(&[Ask]) -> Vec<Reply>,
) -> Result<Exchanged, PolicyError> {
    let plan = policy.plan(obs)?;
    let links = links(mode, &plan, obs);
    let (asks, over_budget) = asks(obs, &links);
    let mut replies = if asks.is_empty() {
        Vec::new()
    } else {
        fetch(&asks)
    };
    // Replies arrive in whatever order the peers answered; the policy sees them in link order,
    // so its floating-point work (and a lockstep run) does not depend on scheduling.
    replies.sort_by_key(|r| links.iter().position(|&j| j == r.sender));
    let mut decision = policy.act(obs, &replies)?;
    let requested = u16::try_from(asks.len()).unwrap_or(u16::MAX);
    decision.requests_sent = requested;
    Ok(Exchanged {
        decision,
        message: plan.message,
        links,
        requested,
        over_budget,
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

    /// The replies to `asks` made at `tick`, each settled by its verdict against a simulated
    /// comm deadline (the in-process runner's fetch); records every ask in `tally`, an
    /// answered one with the channel's delay as its (simulated) round trip.
    pub fn answer(
        &self,
        asks: &[Ask],
        tick: u32,
        deadline_us: u32,
        tally: &mut Tally,
    ) -> Vec<Reply> {
        asks.iter()
            .filter_map(|a| {
                let s = settle(a.link, deadline_us);
                let rtt = if s == Settled::Answered {
                    a.link.delay_us
                } else {
                    0
                };
                tally.settled(a.peer, s, rtt);
                (s == Settled::Answered)
                    .then(|| self.serve(a.peer, tick))
                    .flatten()
            })
            .collect()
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
    use murmur_protocol::{Action, Neighbor};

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
    fn the_budget_lets_out_the_first_links_with_their_verdicts() {
        let mut o = obs_with(&[4, 2, 9]);
        o.links[1] = LinkState::failed(LinkFate::Lost);
        o.links[2] = LinkState::delivered(25_000);
        let (a, held) = asks(&o, &[2, 9, 4]);
        assert_eq!(held, 0);
        assert_eq!(
            a.iter().map(|a| (a.peer, a.link)).collect::<Vec<_>>(),
            vec![
                (2, LinkState::failed(LinkFate::Lost)),
                (9, LinkState::delivered(25_000)),
                (4, LinkState::default())
            ]
        );
        o.link_budget = 2;
        let (a, held) = asks(&o, &[2, 9, 4]);
        assert_eq!((a.len(), held), (2, 1));
        o.link_budget = 0;
        assert_eq!(asks(&o, &[2]).1, 1);
    }

    #[test]
    fn simulated_time_settles_by_the_deadline() {
        assert_eq!(
            settle(LinkState::delivered(19_999), 20_000),
            Settled::Answered
        );
        assert_eq!(settle(LinkState::delivered(20_000), 20_000), Settled::Late);
        assert_eq!(
            settle(LinkState::failed(LinkFate::OutOfRange), 20_000),
            Settled::OutOfRange
        );
        assert_eq!(
            settle(
                LinkState {
                    fate: 9,
                    delay_us: 0
                },
                20_000
            ),
            Settled::Lost
        );
        let mut b = MessageBoard::new(3);
        b.post(1, 0, [1.0; MSG_DIM]);
        b.post(2, 0, [2.0; MSG_DIM]);
        let asks = [
            Ask {
                peer: 1,
                link: LinkState::delivered(3_000),
            },
            Ask {
                peer: 2,
                link: LinkState::delivered(30_000),
            },
            Ask {
                peer: 0,
                link: LinkState::default(),
            }, // answered, but nothing to serve yet
        ];
        let mut t = Tally::default();
        let got = b.answer(&asks, 1, 20_000, &mut t);
        assert_eq!(got.iter().map(|r| r.sender).collect::<Vec<_>>(), vec![1]);
        assert_eq!(
            t.records(&[1, 2, 0], 3),
            vec![
                LinkRecord::new(1, LinkOutcome::Answered, 3_000),
                LinkRecord::new(2, LinkOutcome::Late, 0),
                LinkRecord::new(0, LinkOutcome::Answered, 0),
            ]
        );
    }

    #[test]
    fn records_follow_link_order_unheard_ones_timed_out_the_rest_over_budget() {
        let mut t = Tally::default();
        // Learnt in any order: a reply from 7, 3 gone; 5 was sent and never heard of.
        t.settled(7, Settled::Answered, 812);
        t.gone(3);
        let recs = t.records(&[3, 5, 7, 9, 11], 3);
        assert_eq!(
            recs,
            vec![
                LinkRecord::new(3, LinkOutcome::Gone, 0),
                LinkRecord::new(5, LinkOutcome::TimedOut, 0),
                LinkRecord::new(7, LinkOutcome::Answered, 812),
                LinkRecord::new(9, LinkOutcome::OverBudget, 0),
                LinkRecord::new(11, LinkOutcome::OverBudget, 0),
            ]
        );
        let mut a = Action::new(4, 0, 0, 0.0, 0.0);
        a.set_links(&recs);
        assert_eq!(
            (
                a.requests_sent,
                a.requests_answered,
                a.requests_gone,
                a.requests_timed_out,
                a.requests_over_budget
            ),
            (3, 1, 1, 1, 2)
        );
        assert_eq!(a.links(), &recs[..]);
        assert_eq!(a.check(0), Ok(()));
        a.requests_lost = 1;
        a.requests_answered = 0;
        assert!(matches!(
            a.check(0),
            Err(murmur_protocol::ActionError::Links(_))
        ));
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
