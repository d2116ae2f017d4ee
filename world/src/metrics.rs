//! The paper's evaluation metrics (§V-B, architecture §4), from per-agent episode outcomes.

use murmur_protocol::{Action, AgentStatus};
use serde::{Deserialize, Serialize};

/// How one agent's episode ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentOutcome {
    pub status: AgentStatus,
    /// Tick of the final status (for arrivals: the time to goal in ticks).
    pub final_tick: Option<u32>,
    pub path_length: f64,
    /// Straight-line distance from start to goal.
    pub straight_line: f64,
}

/// One episode's outcomes plus its communication counters.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeOutcome {
    pub agents: Vec<AgentOutcome>,
    pub ticks: u32,
    /// Message requests the policies made.
    pub requests_sent: u64,
    /// Requests a broadcast policy would have made to the same neighbour sets.
    pub broadcast_requests: u64,
    /// What the channel did to the requests.
    pub links: LinkCounts,
    /// Actions the agents decided, and of those the ones the learned policy's collision
    /// shield chose instead of the policy's own best (0 for every other policy).
    pub decisions: u64,
    pub shield_overrides: u64,
}

/// What became of the requests, by cause (architecture §13): `sent = answered + out_of_range +
/// lost + late + timed_out + gone`; `over_budget` were chosen but never sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LinkCounts {
    pub sent: u64,
    pub answered: u64,
    pub out_of_range: u64,
    pub lost: u64,
    pub late: u64,
    pub over_budget: u64,
}

impl LinkCounts {
    /// Adds one action's counters.
    pub fn add(&mut self, a: &Action) {
        self.sent += u64::from(a.requests_sent);
        self.answered += u64::from(a.requests_answered);
        self.out_of_range += u64::from(a.requests_out_of_range);
        self.lost += u64::from(a.requests_lost);
        self.late += u64::from(a.requests_late);
        self.over_budget += u64::from(a.requests_over_budget);
    }

    /// What the channel took: `out_of_range + lost + late` (summary.json's `requests.dropped`).
    pub fn dropped(&self) -> u64 {
        self.out_of_range + self.lost + self.late
    }

    pub fn merge(&mut self, o: &LinkCounts) {
        self.sent += o.sent;
        self.answered += o.answered;
        self.out_of_range += o.out_of_range;
        self.lost += o.lost;
        self.late += o.late;
        self.over_budget += o.over_budget;
    }
}

/// The paper's figures of merit under their architecture §6 names: the part of [`Metrics`] that
/// `summary.json` and `results.json` both report as is. It is its own struct so that their row
/// types flatten it (`#[serde(flatten)]`) instead of copying it field by field, while the
/// counts around it (agents, ticks, episodes) stay theirs: each file states them its own way.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Scores {
    pub sr: f64,
    pub cr: f64,
    pub tr: f64,
    /// Share of agents whose process died (multi-process runs); never counted as collided.
    pub crashed: f64,
    /// Mean over episodes in which every agent arrived without collision of the tick at which
    /// the last one arrived.
    pub tg_total: Option<f64>,
    /// Mean ticks to goal over arrived agents.
    pub tg_agent: Option<f64>,
    /// Mean of path length / straight-line distance over arrived agents.
    pub path_ratio: Option<f64>,
    /// Requests made / requests broadcast would make; `None` when nobody had a neighbour.
    pub ncr: Option<f64>,
}

/// Metrics over one or more episodes. Ratios pool all agents of all episodes; times and path
/// ratios average over the agents (or episodes) for which they are defined, and are `None`
/// where they are defined nowhere (the paper's "-").
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    pub episodes: usize,
    pub agents: usize,
    #[serde(flatten)]
    pub scores: Scores,
    /// Episodes in which `tg_total` is defined.
    pub tg_total_episodes: usize,
    /// Mean episode length in ticks.
    pub ticks: f64,
    /// The requests of all episodes by fate.
    pub links: LinkCounts,
    /// Decisions of all episodes, and those the collision shield overrode.
    pub decisions: u64,
    pub shield_overrides: u64,
}

fn mean(xs: &[f64]) -> Option<f64> {
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}

/// Aggregates episodes into the paper's metrics.
pub fn metrics(episodes: &[EpisodeOutcome]) -> Metrics {
    let all: Vec<&AgentOutcome> = episodes.iter().flat_map(|e| &e.agents).collect();
    let n = all.len().max(1) as f64;
    let share = |s: AgentStatus| all.iter().filter(|a| a.status == s).count() as f64 / n;
    let arrived: Vec<&&AgentOutcome> = all
        .iter()
        .filter(|a| a.status == AgentStatus::Arrived)
        .collect();
    let tg_agent: Vec<f64> = arrived
        .iter()
        .filter_map(|a| a.final_tick)
        .map(f64::from)
        .collect();
    let ratios: Vec<f64> = arrived
        .iter()
        .filter(|a| a.straight_line > 0.0)
        .map(|a| a.path_length / a.straight_line)
        .collect();
    let tg_total: Vec<f64> = episodes
        .iter()
        .filter(|e| {
            !e.agents.is_empty() && e.agents.iter().all(|a| a.status == AgentStatus::Arrived)
        })
        .filter_map(|e| e.agents.iter().filter_map(|a| a.final_tick).max())
        .map(f64::from)
        .collect();
    let sent: u64 = episodes.iter().map(|e| e.requests_sent).sum();
    let possible: u64 = episodes.iter().map(|e| e.broadcast_requests).sum();
    Metrics {
        episodes: episodes.len(),
        agents: all.len(),
        scores: Scores {
            sr: share(AgentStatus::Arrived),
            cr: share(AgentStatus::Collided),
            tr: share(AgentStatus::TimedOut),
            crashed: share(AgentStatus::Crashed),
            tg_total: mean(&tg_total),
            tg_agent: mean(&tg_agent),
            path_ratio: mean(&ratios),
            ncr: (possible > 0).then(|| sent as f64 / possible as f64),
        },
        tg_total_episodes: tg_total.len(),
        ticks: mean(
            &episodes
                .iter()
                .map(|e| f64::from(e.ticks))
                .collect::<Vec<_>>(),
        )
        .unwrap_or(0.0),
        links: episodes.iter().fold(LinkCounts::default(), |mut t, e| {
            t.merge(&e.links);
            t
        }),
        decisions: episodes.iter().map(|e| e.decisions).sum(),
        shield_overrides: episodes.iter().map(|e| e.shield_overrides).sum(),
    }
}

/// Communication likelihood by inter-agent distance (paper Table IV): for every (agent,
/// observed neighbour, tick) whether the agent asked that neighbour, binned by the centre
/// distance rounded to the nearest metre, as the paper bins it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CommByDistance {
    /// Per bin (index = metres): observed (agent, neighbour, tick) triples.
    pub observed: Vec<u64>,
    /// Per bin: how many of those asked the neighbour for its message.
    pub requested: Vec<u64>,
    /// The same triples split by what the neighbour knows: whether it senses a robot the asker
    /// does not (the evidence that a policy asks *because* of hidden information).
    #[serde(default)]
    pub by_view: ViewSplit,
}

/// Observed and asked (agent, neighbour, tick) triples, by whether the neighbour senses a
/// robot that the agent does not ([`CommByDistance::by_view`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ViewSplit {
    pub sees_more_observed: u64,
    pub sees_more_requested: u64,
    pub sees_no_more_observed: u64,
    pub sees_no_more_requested: u64,
}

impl ViewSplit {
    /// (likelihood when the neighbour senses a robot the agent does not, when it does not);
    /// `None` for an empty side.
    pub fn likelihoods(&self) -> (Option<f64>, Option<f64>) {
        let l = |r: u64, o: u64| (o > 0).then(|| r as f64 / o as f64);
        (
            l(self.sees_more_requested, self.sees_more_observed),
            l(self.sees_no_more_requested, self.sees_no_more_observed),
        )
    }
}

/// Whether the observer of `neighbour` (a neighbour of the observer of `me`) senses a robot
/// that `me`'s observer does not: any id in `neighbour`'s list that is neither `me`'s own nor
/// in `me`'s list.
pub fn senses_more(
    me: &murmur_protocol::Observation,
    neighbour: &murmur_protocol::Observation,
) -> bool {
    neighbour
        .neighbors()
        .iter()
        .any(|k| k.id != me.agent_id && !me.neighbors().iter().any(|m| m.id == k.id))
}

impl CommByDistance {
    /// One observed neighbour at centre distance `distance` (m), asked or not. Non-finite or
    /// negative distances are not recorded (they cannot come from a valid observation).
    pub fn record(&mut self, distance: f64, requested: bool) {
        if !distance.is_finite() || distance < 0.0 {
            return;
        }
        let bin = distance.round() as usize;
        if self.observed.len() <= bin {
            self.observed.resize(bin + 1, 0);
            self.requested.resize(bin + 1, 0);
        }
        self.observed[bin] += 1;
        self.requested[bin] += u64::from(requested);
    }

    /// One observed neighbour, asked or not, on the side of [`ViewSplit`] that `sees_more` says.
    pub fn record_view(&mut self, sees_more: bool, requested: bool) {
        let v = &mut self.by_view;
        if sees_more {
            v.sees_more_observed += 1;
            v.sees_more_requested += u64::from(requested);
        } else {
            v.sees_no_more_observed += 1;
            v.sees_no_more_requested += u64::from(requested);
        }
    }

    /// Adds another episode's counts.
    pub fn merge(&mut self, other: &CommByDistance) {
        let (a, b) = (&mut self.by_view, &other.by_view);
        a.sees_more_observed += b.sees_more_observed;
        a.sees_more_requested += b.sees_more_requested;
        a.sees_no_more_observed += b.sees_no_more_observed;
        a.sees_no_more_requested += b.sees_no_more_requested;
        let n = self.observed.len().max(other.observed.len());
        self.observed.resize(n, 0);
        self.requested.resize(n, 0);
        for (k, (&o, &r)) in other.observed.iter().zip(&other.requested).enumerate() {
            self.observed[k] += o;
            self.requested[k] += r;
        }
    }

    /// Fraction of bin `bin`'s observations that asked; `None` for an empty bin.
    pub fn likelihood(&self, bin: usize) -> Option<f64> {
        let o = *self.observed.get(bin)?;
        (o > 0).then(|| self.requested[bin] as f64 / o as f64)
    }

    pub fn is_empty(&self) -> bool {
        self.observed.iter().all(|&o| o == 0)
    }
}

/// Resamples [`mean_interval`] draws: enough that the interval's ends move by less than 0.001
/// between seeds of the resampling for the SR of 50 episodes.
pub const RESAMPLES: usize = 10_000;

/// A 95 % percentile-bootstrap interval of the mean of `xs` (e.g. the per-episode SR of a row):
/// `resamples` means of `xs.len()` draws with replacement, their 2.5 and 97.5 % quantiles.
/// Deterministic (ChaCha8 seeded with `seed`), so a results file states the same interval on
/// every machine. Why: ten seeds cannot tell 0.99 from 0.98 on a 32-agent circle (0.978 over
/// ten gives 0.934–1.000), and the interval says so next to the figure (models/train/README.md,
/// "what ten seeds can tell"). `None` for fewer than two values, where resampling says nothing.
pub fn mean_interval(xs: &[f64], resamples: usize, seed: u64) -> Option<(f64, f64)> {
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::{RngCore, SeedableRng};
    let n = xs.len();
    if n < 2 || resamples == 0 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| {
            // The modulo's bias is below n / 2^64: nothing at episode counts.
            let sum: f64 = (0..n)
                .map(|_| xs[(rng.next_u64() % n as u64) as usize])
                .sum();
            sum / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (resamples - 1) as f64).round() as usize).min(resamples - 1)];
    Some((at(0.025), at(0.975)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_neighbour_senses_more_when_it_lists_a_robot_the_agent_does_not() {
        use murmur_protocol::{Neighbor, Observation};
        let with = |me: u32, ids: &[u32]| {
            let mut o = Observation {
                agent_id: me,
                neighbor_count: ids.len() as u32,
                ..Observation::default()
            };
            for (slot, &id) in ids.iter().enumerate() {
                o.neighbors[slot] = Neighbor {
                    id,
                    ..Neighbor::default()
                };
            }
            o
        };
        // 0 sees 1 and 2; 1 sees 0 and 2: nothing new. 2 sees 0, 1 and 3: 3 is new to 0.
        let (a, b, c) = (with(0, &[1, 2]), with(1, &[0, 2]), with(2, &[0, 1, 3]));
        assert!(!senses_more(&a, &b));
        assert!(senses_more(&a, &c));
        assert!(!senses_more(&c, &a), "0 knows nobody 2 does not");
        let mut comm = CommByDistance::default();
        comm.record_view(true, true);
        comm.record_view(true, false);
        comm.record_view(false, false);
        let mut all = CommByDistance::default();
        all.merge(&comm);
        all.merge(&comm);
        assert_eq!(all.by_view.sees_more_observed, 4);
        assert_eq!(all.by_view.likelihoods(), (Some(0.5), Some(0.0)));
        assert_eq!(ViewSplit::default().likelihoods(), (None, None));
    }
    use AgentStatus::*;

    fn a(status: AgentStatus, tick: u32, path: f64, line: f64) -> AgentOutcome {
        AgentOutcome {
            status,
            final_tick: Some(tick),
            path_length: path,
            straight_line: line,
        }
    }

    #[test]
    fn all_arrived_episode() {
        // Two agents arrive at ticks 100 and 120 with paths 10.5/10 and 12/10.
        let e = EpisodeOutcome {
            agents: vec![a(Arrived, 100, 10.5, 10.0), a(Arrived, 120, 12.0, 10.0)],
            ticks: 120,
            requests_sent: 30,
            broadcast_requests: 120,
            links: LinkCounts::default(),
            ..Default::default()
        };
        let m = metrics(&[e]).scores;
        assert_eq!((m.sr, m.cr, m.tr), (1.0, 0.0, 0.0));
        assert_eq!(m.tg_total, Some(120.0));
        assert_eq!(m.tg_agent, Some(110.0));
        assert_eq!(m.path_ratio, Some((1.05 + 1.2) / 2.0));
        assert_eq!(m.ncr, Some(0.25));
    }

    #[test]
    fn mixed_episodes_by_hand() {
        // Episode 1: 4 agents; one collides at 50, one times out at 500, two arrive (150, 170)
        // with path ratios 1.1 and 1.3. T_g total undefined.
        let e1 = EpisodeOutcome {
            agents: vec![
                a(Collided, 50, 5.0, 14.0),
                a(TimedOut, 500, 3.0, 14.0),
                a(Arrived, 150, 15.4, 14.0),
                a(Arrived, 170, 18.2, 14.0),
            ],
            ticks: 500,
            requests_sent: 0,
            broadcast_requests: 0,
            links: LinkCounts {
                sent: 5,
                answered: 2,
                lost: 3,
                ..LinkCounts::default()
            },
            decisions: 900,
            shield_overrides: 3,
        };
        // Episode 2: 4 agents, all arrive at 140, 141, 142, 160, path ratio 1.0 each.
        let e2 = EpisodeOutcome {
            agents: [140, 141, 142, 160]
                .iter()
                .map(|&t| a(Arrived, t, 14.0, 14.0))
                .collect(),
            ticks: 160,
            requests_sent: 10,
            broadcast_requests: 40,
            links: LinkCounts {
                sent: 10,
                answered: 6,
                late: 4,
                over_budget: 1,
                ..LinkCounts::default()
            },
            decisions: 500,
            shield_overrides: 2,
        };
        let all = metrics(&[e1, e2]);
        assert_eq!(
            all.links,
            LinkCounts {
                sent: 15,
                answered: 8,
                out_of_range: 0,
                lost: 3,
                late: 4,
                over_budget: 1
            }
        );
        let m = &all.scores;
        assert_eq!(all.agents, 8);
        assert_eq!(
            (m.sr, m.cr, m.tr, m.crashed),
            (6.0 / 8.0, 1.0 / 8.0, 1.0 / 8.0, 0.0)
        );
        assert_eq!(m.tg_total, Some(160.0));
        assert_eq!(all.tg_total_episodes, 1);
        assert_eq!(
            m.tg_agent,
            Some((150.0 + 170.0 + 140.0 + 141.0 + 142.0 + 160.0) / 6.0)
        );
        let pr = (15.4 / 14.0 + 18.2 / 14.0 + 4.0) / 6.0;
        assert!((m.path_ratio.unwrap() - pr).abs() < 1e-12);
        assert_eq!(m.ncr, Some(0.25));
        assert_eq!(all.ticks, 330.0);
        assert_eq!((all.decisions, all.shield_overrides), (1400, 5));
    }

    #[test]
    fn the_interval_of_identical_values_is_that_value() {
        assert_eq!(mean_interval(&[0.75; 10], RESAMPLES, 0), Some((0.75, 0.75)));
        assert_eq!(mean_interval(&[1.0], RESAMPLES, 0), None);
        assert_eq!(mean_interval(&[], RESAMPLES, 0), None);
    }

    #[test]
    fn the_interval_matches_the_normal_approximation_and_is_deterministic() {
        // 50 episodes, 45 at SR 1 and 5 at SR 0: mean 0.9, standard error
        // sqrt(0.9 · 0.1 / 50) = 0.0424, so about 0.9 ± 0.083.
        let xs: Vec<f64> = (0..50).map(|i| if i < 5 { 0.0 } else { 1.0 }).collect();
        let (lo, hi) = mean_interval(&xs, RESAMPLES, 0).unwrap();
        assert!(
            (lo - 0.817).abs() < 0.025 && (hi - 0.983).abs() < 0.025,
            "{lo} {hi}"
        );
        // Means of 50 values of 0 or 1 are multiples of 0.02.
        for end in [lo, hi] {
            assert!((end * 50.0 - (end * 50.0).round()).abs() < 1e-9, "{end}");
        }
        assert_eq!(mean_interval(&xs, RESAMPLES, 0), Some((lo, hi)));
        // Another resampling seed moves the ends by a step at most.
        let (lo2, hi2) = mean_interval(&xs, RESAMPLES, 1).unwrap();
        assert!((lo2 - lo).abs() <= 0.02 + 1e-12 && (hi2 - hi).abs() <= 0.02 + 1e-12);
    }

    #[test]
    fn nothing_arrives_leaves_times_undefined() {
        let e = EpisodeOutcome {
            agents: vec![a(Collided, 10, 1.0, 5.0), a(Crashed, 20, 2.0, 5.0)],
            ticks: 20,
            ..Default::default()
        };
        let m = metrics(&[e]).scores;
        assert_eq!((m.sr, m.cr, m.crashed), (0.0, 0.5, 0.5));
        assert_eq!(
            (m.tg_total, m.tg_agent, m.path_ratio, m.ncr),
            (None, None, None, None)
        );
    }

    #[test]
    fn comm_by_distance_rounds_to_the_nearest_metre() {
        let mut c = CommByDistance::default();
        c.record(0.4, true);
        c.record(0.6, false);
        c.record(1.49, true);
        c.record(2.5, false); // rounds half away from zero: bin 3
        c.record(f64::NAN, true);
        assert_eq!(c.observed, vec![1, 2, 0, 1]);
        assert_eq!(c.requested, vec![1, 1, 0, 0]);
        assert_eq!(c.likelihood(1), Some(0.5));
        assert_eq!(c.likelihood(2), None);
        assert_eq!(c.likelihood(9), None);
        let mut d = CommByDistance::default();
        d.record(5.0, true);
        d.merge(&c);
        assert_eq!(d.observed, vec![1, 2, 0, 1, 0, 1]);
        assert_eq!(d.requested, vec![1, 1, 0, 0, 0, 1]);
        assert!(!d.is_empty());
        assert!(CommByDistance::default().is_empty());
    }
}
