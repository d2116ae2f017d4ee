//! What a swarm run counts, and `summary.json` (architecture §6 keys plus the swarm's own).

use super::config::RunConfig;
use crate::channel::ChannelConfig;
use crate::metrics::{EpisodeOutcome, LinkCounts, Scores, metrics};
use hdrhistogram::Histogram;
use murmur_protocol::{Action, LinkOutcome, MsgReply, MsgRequest, Observation, SchedClass};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

const OBS_BYTES: u64 = std::mem::size_of::<Observation>() as u64;
const REQ_BYTES: u64 = std::mem::size_of::<MsgRequest>() as u64;
const REPLY_BYTES: u64 = std::mem::size_of::<MsgReply>() as u64;

fn histogram() -> Histogram<u64> {
    // 1 µs to 100 s at 3 significant digits. Fixed bounds, not auto-resizing: hdrhistogram's
    // `saturating_record` clamps to the *current* range of an auto-resizing histogram, which
    // capped every figure at 2047 µs.
    Histogram::new_with_bounds(1, 100_000_000, 3).expect("valid histogram bounds")
}

/// Counters and histograms over every action the world received.
#[derive(Debug)]
pub struct Stats {
    pub rtt_us: Histogram<u64>,
    pub decision_us: Histogram<u64>,
    pub comm_us: Histogram<u64>,
    /// The phases of a tick: the agents' planning and acting (per action), the world's
    /// publishing of every observation and its collecting of the actions (per tick), µs.
    pub plan_us: Histogram<u64>,
    pub act_us: Histogram<u64>,
    pub publish_us: Histogram<u64>,
    pub collect_us: Histogram<u64>,
    /// decision + comm per action, µs (for the share of the cycle).
    pub busy_us: Histogram<u64>,
    /// Sent, answered, and the channel's causes (and the links the budget held back).
    pub links: LinkCounts,
    pub requests_timed_out: u64,
    pub requests_gone: u64,
    /// Refused by the agents: replies that failed their check, requests from outside the
    /// swarm, observations that failed validation.
    pub replies_invalid: u64,
    pub requests_refused: u64,
    pub observations_refused: u64,
    /// Control samples the agents refused ([`murmur_protocol::Control::check`]).
    pub controls_refused: u64,
    /// Actions whose learned model had a NaN or infinite output.
    pub nonfinite_outputs: u64,
    /// Actions the world refused, by cause ([`murmur_protocol::ActionError::cause`]).
    pub invalid_actions: BTreeMap<&'static str, u64>,
    pub neighbors_observed: u64,
    pub observations_published: u64,
    /// Peer ports the agents opened on their request path and closed as idle, and how long
    /// each opening tick spent opening, µs.
    pub ports_opened: u64,
    pub ports_closed: u64,
    pub open_us: Histogram<u64>,
    /// Actions the learned policy's collision shield chose (of `decision_us.len()` received).
    pub shield_overrides: u64,
    /// The ticks that missed their deadline and how many actions each lacked, in tick order
    /// (their sum is [`Stats::deadline_misses`]).
    pub miss_ticks: Vec<TickMisses>,
    pub late_actions: u64,
    pub agents_killed: u64,
    /// Where the wall time went: spawning the agents until every one is READY, and the ticks
    /// themselves (first publish to the last step), seconds.
    pub startup_s: f64,
    pub ticking_s: f64,
    /// SIGINT/SIGTERM ended the episode before every robot was done.
    pub interrupted: bool,
    /// Agents by the scheduling class their message server got, and their decision thread
    /// while waiting for replies (from the ready samples).
    pub server_sched: BTreeMap<&'static str, u64>,
    pub requester_sched: BTreeMap<&'static str, u64>,
}

impl Default for Stats {
    fn default() -> Self {
        Self {
            rtt_us: histogram(),
            decision_us: histogram(),
            comm_us: histogram(),
            plan_us: histogram(),
            act_us: histogram(),
            publish_us: histogram(),
            collect_us: histogram(),
            busy_us: histogram(),
            links: LinkCounts::default(),
            requests_timed_out: 0,
            requests_gone: 0,
            replies_invalid: 0,
            requests_refused: 0,
            observations_refused: 0,
            controls_refused: 0,
            nonfinite_outputs: 0,
            invalid_actions: Default::default(),
            neighbors_observed: 0,
            observations_published: 0,
            ports_opened: 0,
            ports_closed: 0,
            open_us: histogram(),
            shield_overrides: 0,
            miss_ticks: Vec::new(),
            late_actions: 0,
            agents_killed: 0,
            startup_s: 0.0,
            ticking_s: 0.0,
            interrupted: false,
            server_sched: Default::default(),
            requester_sched: Default::default(),
        }
    }
}

impl Stats {
    /// Counts the `agents` whose action for tick `tick` missed the cycle's deadline.
    pub fn add_misses(&mut self, tick: u32, agents: u64) {
        if agents == 0 {
            return;
        }
        match self.miss_ticks.last_mut() {
            Some(last) if last.tick == tick => last.agents += agents,
            _ => self.miss_ticks.push(TickMisses { tick, agents }),
        }
    }

    /// Actions that missed their cycle's deadline, over the run.
    pub fn deadline_misses(&self) -> u64 {
        self.miss_ticks.iter().map(|m| m.agents).sum()
    }

    /// Counts the scheduling classes an agent reports in its ready sample.
    pub fn add_ready(&mut self, a: &Action) {
        let name = |c| SchedClass::from_code(c).map_or("unknown", SchedClass::name);
        *self.server_sched.entry(name(a.server_sched)).or_insert(0) += 1;
        *self
            .requester_sched
            .entry(name(a.requester_sched))
            .or_insert(0) += 1;
    }

    /// Counts an action's per-tick counters. Late actions are counted too: their requests
    /// were really sent, only their command is discarded.
    pub fn add_action(&mut self, a: &Action) {
        self.decision_us.saturating_record(u64::from(a.decision_us));
        self.comm_us.saturating_record(u64::from(a.comm_us));
        self.plan_us.saturating_record(u64::from(a.plan_us));
        self.act_us.saturating_record(u64::from(a.act_us));
        self.busy_us
            .saturating_record(u64::from(a.decision_us) + u64::from(a.comm_us));
        self.links.add(a);
        self.requests_timed_out += u64::from(a.requests_timed_out);
        self.requests_gone += u64::from(a.requests_gone);
        self.replies_invalid += u64::from(a.replies_invalid);
        self.requests_refused += u64::from(a.requests_refused);
        self.observations_refused += u64::from(a.observations_refused);
        self.controls_refused += u64::from(a.controls_refused);
        self.nonfinite_outputs += u64::from(a.nonfinite_outputs.min(1));
        self.neighbors_observed += u64::from(a.neighbors_observed);
        self.ports_opened += u64::from(a.ports_opened);
        self.ports_closed += u64::from(a.ports_closed);
        self.shield_overrides += u64::from(a.shield_overrides.min(1));
        if a.ports_opened > 0 {
            self.open_us.saturating_record(u64::from(a.open_us));
        }
        for r in a.links() {
            if r.outcome == LinkOutcome::Answered as u8 {
                self.rtt_us.saturating_record(u64::from(r.rtt_us));
            }
        }
    }
}

fn pct(h: &Histogram<u64>, q: f64) -> Option<u64> {
    (!h.is_empty()).then(|| h.value_at_quantile(q))
}

fn max(h: &Histogram<u64>) -> Option<u64> {
    (!h.is_empty()).then(|| h.max())
}

/// CPU time of the agent processes (absent with `--no-spawn`).
#[derive(Debug, Clone, Default)]
pub struct Cpu {
    /// utime + stime per agent, seconds.
    pub seconds: Vec<f64>,
    /// The same divided by each agent's wall time.
    pub shares: Vec<f64>,
}

/// Mean and maximum over the agents; both `null` when there is no agent figure.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MeanMax {
    pub mean: Option<f64>,
    pub max: Option<f64>,
}

impl MeanMax {
    fn of(v: &[f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        Self {
            mean: Some(v.iter().sum::<f64>() / v.len() as f64),
            max: Some(v.iter().cloned().fold(f64::NEG_INFINITY, f64::max)),
        }
    }
}

/// Request counters. sent = answered + dropped + timed_out + gone (each request once; the
/// world refuses actions whose counters do not add up). `dropped` is what the channel took,
/// `out_of_range + lost + late` (architecture §13); `timed_out` is what the transport or the
/// host was too slow for. `over_budget` links were chosen but never sent.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Requests {
    pub sent: u64,
    pub answered: u64,
    pub dropped: u64,
    pub timed_out: u64,
    pub gone: u64,
    pub out_of_range: u64,
    pub lost: u64,
    pub late: u64,
    pub over_budget: u64,
}

/// The channel of the run as configured, with its seed and the budget it works out to.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ChannelSummary {
    #[serde(flatten)]
    pub config: ChannelConfig,
    pub seed: u64,
    /// Exchanges per robot per tick; `null` without a bandwidth cap.
    pub budget_per_tick: Option<u32>,
}

impl ChannelSummary {
    pub fn of(config: &ChannelConfig, seed: u64) -> Self {
        let b = config.budget();
        Self {
            config: config.clone(),
            seed,
            budget_per_tick: (b != murmur_protocol::UNLIMITED_LINKS).then_some(b),
        }
    }
}

/// What the agents and the world refused as invalid (architecture §7: counted, not acted on).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Refused {
    pub replies_invalid: u64,
    /// Requests the agents' servers refused: not of this swarm, or beyond one per requester
    /// and tick ([`murmur_agent`'s `RequestRate`]).
    pub requests: u64,
    pub observations: u64,
    /// Control samples the agents refused (absent before protocol v7).
    #[serde(default)]
    pub controls: u64,
    /// Decisions whose learned model gave a NaN or infinite output (protocol v7): a model
    /// that has gone bad is seen here, not only as a lower SR.
    #[serde(default)]
    pub model_outputs: u64,
    /// Actions the world refused, by cause.
    pub actions: BTreeMap<String, u64>,
}

/// The actions one tick lacked at its deadline (realtime).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TickMisses {
    pub tick: u32,
    pub agents: u64,
}

/// Where a tick's time goes, µs: per action, an agent's planning (features, encoder, link
/// choice), its request fan-out and wait (= `comm_wait_us`) and its acting; per tick, the
/// world publishing every observation and collecting the actions (in realtime the collecting
/// lasts until the last action or the cycle's deadline).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Phases {
    pub agent_plan: Spread,
    pub agent_fetch: Spread,
    pub agent_act: Spread,
    pub world_publish: Spread,
    pub world_collect: Spread,
}

/// Peer ports opened and closed while ticking (the ones opened at start-up are in
/// `startup_s`): `opened` on a request path, by a first request to a peer or one whose ports
/// had been closed; `open_us` per action that opened any (before its comm deadline started);
/// `closed` after `--port-idle-ticks` unasked.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Ports {
    pub opened: u64,
    pub closed: u64,
    pub open_us: Spread,
}

/// What the agents' threads were scheduled with: the `--sched` asked for, and how many
/// agents' message servers (and decision threads, while waiting for replies) got each class.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Sched {
    pub requested: String,
    pub server: BTreeMap<String, u64>,
    pub requester: BTreeMap<String, u64>,
}

fn names(counts: &BTreeMap<&'static str, u64>) -> BTreeMap<String, u64> {
    counts.iter().map(|(&k, &n)| (k.to_string(), n)).collect()
}

/// Request round-trip percentiles, µs; `null` when no request was answered.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Latency {
    pub p50: Option<u64>,
    pub p90: Option<u64>,
    pub p99: Option<u64>,
    pub p999: Option<u64>,
    pub max: Option<u64>,
}

/// A per-action time, µs; `null` when no action arrived.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Spread {
    pub p50: Option<u64>,
    pub p99: Option<u64>,
    pub max: Option<u64>,
}

impl Spread {
    fn of(h: &Histogram<u64>) -> Self {
        Self {
            p50: pct(h, 0.5),
            p99: pct(h, 0.99),
            max: max(h),
        }
    }
}

/// Bytes moved per tick; `broadcast` is what broadcasting to the same neighbours would move.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BytesPerTick {
    pub observations: f64,
    pub requests: f64,
    pub replies: f64,
    pub total: f64,
    pub broadcast: f64,
}

/// CPU of the agent processes, per agent.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AgentCpu {
    pub per_agent_s: MeanMax,
    pub per_agent_share: MeanMax,
}

/// Every fault the run saw (architecture §7), injected or not.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Faults {
    pub agents_killed: u64,
    pub agents_crashed: u64,
    pub late_actions: u64,
}

/// `summary.json`: exactly the architecture §6 keys plus `crashed`, `decision_us`, `comm_wait_us`,
/// `cycle_share_p99`, `cpu`, `wall_s` and `refused`. One struct for the writer and every
/// reader (`murmur-world`'s table, the benches, the tests), so that a key renamed on one side
/// fails to compile or to parse instead of reading as missing.
/// How often the collision shield stepped in (summary.json `shield`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Shield {
    pub actions: u64,
    pub overrides: u64,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Summary {
    pub scenario: String,
    pub agents: usize,
    pub policy: String,
    pub comm: String,
    pub mode: String,
    pub seed: u64,
    pub ticks: u32,
    #[serde(flatten)]
    pub scores: Scores,
    pub requests: Requests,
    pub channel: ChannelSummary,
    /// The sensing model of the run (architecture §15), seeded by the run's seed (absent in
    /// summaries written before it existed: `full`).
    #[serde(default)]
    pub sensing: crate::sensing::SensingConfig,
    pub sched: Sched,
    pub refused: Refused,
    pub latency_us: Latency,
    pub decision_us: Spread,
    pub comm_wait_us: Spread,
    pub phases_us: Phases,
    pub ports: Ports,
    /// Actions the world received, and those the learned policy's collision shield chose
    /// instead of the policy's own best (architecture §3; absent before protocol v6).
    #[serde(default)]
    pub shield: Shield,
    pub cycle_ms: f64,
    /// p99 of decision + comm time per action over the cycle time.
    pub cycle_share_p99: Option<f64>,
    pub deadline_misses: u64,
    /// Where in the episode the misses fell: one entry per tick that had any (a start-up
    /// burst, a crowded middle and a steady trickle look different here, alike in the total).
    pub deadline_misses_by_tick: Vec<TickMisses>,
    pub bytes_per_tick: BytesPerTick,
    /// `null` with `--no-spawn` (the agents are not our children).
    pub cpu: Option<AgentCpu>,
    pub wall_s: f64,
    /// The part of `wall_s` until every agent was READY (spawning, opening ports), and the
    /// part spent ticking; the rest is shutdown and writing.
    pub startup_s: f64,
    pub ticking_s: f64,
    pub faults: Faults,
    /// SIGINT/SIGTERM ended the episode early: the figures are of the ticks that ran, and the
    /// robots still active count as neither arrived nor collided.
    #[serde(default)]
    pub interrupted: bool,
    /// Over Zenoh: every link mutual TLS with the run's access control (`--zenoh-tls`).
    #[serde(default)]
    pub tls: bool,
    /// Over Zenoh: plain TCP beyond loopback (`--zenoh-insecure`): anyone on the network
    /// could have read and forged this run's samples.
    #[serde(default)]
    pub insecure: bool,
}

/// The summary of a finished run.
pub fn summary(
    cfg: &RunConfig,
    outcome: &EpisodeOutcome,
    stats: &Stats,
    cpu: Option<&Cpu>,
    agents_crashed: u64,
    wall_s: f64,
) -> Summary {
    let ticks = u64::from(outcome.ticks).max(1) as f64;
    let obs = (stats.observations_published * OBS_BYTES) as f64 / ticks;
    let req = (stats.links.sent * REQ_BYTES) as f64 / ticks;
    let rep = (stats.links.answered * REPLY_BYTES) as f64 / ticks;
    let broadcast = obs + (stats.neighbors_observed * (REQ_BYTES + REPLY_BYTES)) as f64 / ticks;
    let cycle_us = cfg.dt.as_secs_f64() * 1e6;
    Summary {
        scenario: cfg.scenario.name.clone(),
        agents: cfg.agents,
        policy: cfg.policy.name().to_string(),
        comm: cfg.comm.name().to_string(),
        mode: cfg.mode.name().to_string(),
        seed: cfg.seed,
        ticks: outcome.ticks,
        scores: metrics(std::slice::from_ref(outcome)).scores,
        requests: Requests {
            sent: stats.links.sent,
            answered: stats.links.answered,
            dropped: stats.links.dropped(),
            timed_out: stats.requests_timed_out,
            gone: stats.requests_gone,
            out_of_range: stats.links.out_of_range,
            lost: stats.links.lost,
            late: stats.links.late,
            over_budget: stats.links.over_budget,
        },
        channel: ChannelSummary::of(&cfg.channel, cfg.seed),
        sensing: cfg.sensing.clone(),
        sched: Sched {
            requested: cfg.sched.name().to_string(),
            server: names(&stats.server_sched),
            requester: names(&stats.requester_sched),
        },
        refused: Refused {
            replies_invalid: stats.replies_invalid,
            requests: stats.requests_refused,
            observations: stats.observations_refused,
            controls: stats.controls_refused,
            model_outputs: stats.nonfinite_outputs,
            actions: stats
                .invalid_actions
                .iter()
                .map(|(&cause, &n)| (cause.to_string(), n))
                .collect(),
        },
        latency_us: Latency {
            p50: pct(&stats.rtt_us, 0.5),
            p90: pct(&stats.rtt_us, 0.9),
            p99: pct(&stats.rtt_us, 0.99),
            p999: pct(&stats.rtt_us, 0.999),
            max: max(&stats.rtt_us),
        },
        decision_us: Spread::of(&stats.decision_us),
        phases_us: Phases {
            agent_plan: Spread::of(&stats.plan_us),
            agent_fetch: Spread::of(&stats.comm_us),
            agent_act: Spread::of(&stats.act_us),
            world_publish: Spread::of(&stats.publish_us),
            world_collect: Spread::of(&stats.collect_us),
        },
        comm_wait_us: Spread::of(&stats.comm_us),
        ports: Ports {
            opened: stats.ports_opened,
            closed: stats.ports_closed,
            open_us: Spread::of(&stats.open_us),
        },
        shield: Shield {
            actions: stats.decision_us.len(),
            overrides: stats.shield_overrides,
        },
        cycle_ms: cfg.dt.as_secs_f64() * 1e3,
        cycle_share_p99: pct(&stats.busy_us, 0.99).map(|us| us as f64 / cycle_us),
        deadline_misses: stats.deadline_misses(),
        deadline_misses_by_tick: stats.miss_ticks.clone(),
        bytes_per_tick: BytesPerTick {
            observations: obs,
            requests: req,
            replies: rep,
            total: obs + req + rep,
            broadcast,
        },
        cpu: cpu.map(|c| AgentCpu {
            per_agent_s: MeanMax::of(&c.seconds),
            per_agent_share: MeanMax::of(&c.shares),
        }),
        wall_s,
        startup_s: stats.startup_s,
        ticking_s: stats.ticking_s,
        interrupted: stats.interrupted,
        tls: cfg.zenoh_tls.is_some(),
        insecure: cfg.zenoh_insecure,
        faults: Faults {
            agents_killed: stats.agents_killed,
            agents_crashed,
            late_actions: stats.late_actions,
        },
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.digits$}"))
}

/// [`opt`] of a histogram figure.
fn opt_us(v: Option<u64>, digits: usize) -> String {
    opt(v.map(|x| x as f64), digits)
}

/// A compact Markdown table of a summary (the layout of `murmur eval`'s tables, plus the
/// swarm's transport figures).
pub fn markdown(s: &Summary) -> String {
    let m = &s.scores;
    let mut out = String::from(
        "| Scenario | Agents | Policy | Comm | Mode | SR | CR | TR | Crashed | T_g total | T_g agent | Path ratio | NCR |\n\
         |---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    out += &format!(
        "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n\n",
        s.scenario,
        s.agents,
        s.policy,
        s.comm,
        s.mode,
        opt(Some(m.sr), 2),
        opt(Some(m.cr), 2),
        opt(Some(m.tr), 2),
        opt(Some(m.crashed), 2),
        opt(m.tg_total, 1),
        opt(m.tg_agent, 1),
        opt(m.path_ratio, 2),
        opt(m.ncr, 2),
    );
    out += "| Ticks | Requests sent / answered / timed out / dropped | RTT p50 / p99 / max µs | Decision p99 µs | Cycle share p99 | Deadline misses | Late | Bytes/tick (broadcast) | Agent CPU mean s | Wall s |\n\
            |---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
    let r = &s.requests;
    let l = &s.latency_us;
    let b = &s.bytes_per_tick;
    out += &format!(
        "| {} | {} / {} / {} / {} | {} / {} / {} | {} | {} | {} | {} | {} ({}) | {} | {} |\n",
        s.ticks,
        r.sent,
        r.answered,
        r.timed_out,
        r.dropped,
        opt_us(l.p50, 0),
        opt_us(l.p99, 0),
        opt_us(l.max, 0),
        opt_us(s.decision_us.p99, 0),
        opt(s.cycle_share_p99, 3),
        s.deadline_misses,
        s.faults.late_actions,
        opt(Some(b.total), 0),
        opt(Some(b.broadcast), 0),
        opt(s.cpu.and_then(|c| c.per_agent_s.mean), 2),
        opt(Some(s.wall_s), 2),
    );
    out
}

#[cfg(test)]
mod histogram_tests {
    use super::histogram;

    #[test]
    fn large_latencies_are_not_clamped() {
        let mut h = histogram();
        h.saturating_record(30);
        h.saturating_record(5_000);
        h.saturating_record(50_000);
        assert!(h.max() >= 49_950, "max {}", h.max());
        assert!(h.value_at_quantile(0.5) >= 4_990);
    }
}

#[cfg(test)]
mod summary_tests {
    use super::*;

    #[test]
    fn misses_are_counted_per_tick_in_order() {
        let mut s = Stats::default();
        s.add_misses(3, 2);
        s.add_misses(3, 1);
        s.add_misses(4, 0);
        s.add_misses(9, 5);
        assert_eq!(s.deadline_misses(), 8);
        assert_eq!(
            s.miss_ticks,
            vec![
                TickMisses { tick: 3, agents: 3 },
                TickMisses { tick: 9, agents: 5 }
            ]
        );
    }

    /// The keys of architecture §6 and the swarm's own, at the top level of `summary.json`.
    const KEYS: &[&str] = &[
        "agents",
        "bytes_per_tick",
        "channel",
        "comm",
        "comm_wait_us",
        "cpu",
        "cr",
        "crashed",
        "cycle_ms",
        "cycle_share_p99",
        "deadline_misses",
        "deadline_misses_by_tick",
        "decision_us",
        "faults",
        "insecure",
        "interrupted",
        "latency_us",
        "mode",
        "ncr",
        "path_ratio",
        "phases_us",
        "policy",
        "ports",
        "refused",
        "requests",
        "scenario",
        "sched",
        "seed",
        "sensing",
        "shield",
        "sr",
        "startup_s",
        "tg_agent",
        "tg_total",
        "ticking_s",
        "ticks",
        "tls",
        "tr",
        "wall_s",
    ];

    fn sample() -> Summary {
        let mut actions = BTreeMap::new();
        actions.insert("tick".to_string(), 2);
        Summary {
            scenario: "circle".into(),
            agents: 8,
            policy: "orca".into(),
            comm: "selective".into(),
            mode: "lockstep".into(),
            seed: 3,
            ticks: 210,
            scores: Scores {
                sr: 1.0,
                tg_total: Some(210.0),
                ncr: Some(0.25),
                ..Scores::default()
            },
            refused: Refused {
                actions,
                ..Refused::default()
            },
            latency_us: Latency {
                p50: Some(197),
                max: Some(45_055),
                ..Latency::default()
            },
            cycle_share_p99: Some(0.1),
            channel: ChannelSummary::of(
                &ChannelConfig::preset("wifi-indoor").expect("a preset"),
                3,
            ),
            cpu: Some(AgentCpu {
                per_agent_s: MeanMax::of(&[0.5, 1.0]),
                per_agent_share: MeanMax::of(&[]),
            }),
            shield: Shield {
                actions: 1680,
                overrides: 4,
            },
            wall_s: 1.5,
            ..Summary::default()
        }
    }

    #[test]
    fn keys_are_the_contract_and_it_reads_back() {
        let s = sample();
        let v = serde_json::to_value(&s).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, KEYS, "summary.json keys (sorted)");
        assert_eq!(v["ticks"], 210, "ticks is an integer");
        assert!(v["tg_agent"].is_null() && v["cpu"]["per_agent_share"]["max"].is_null());
        assert_eq!(v["refused"]["actions"]["tick"], 2);
        assert_eq!(v["channel"]["name"], "wifi-indoor");
        assert_eq!(v["channel"]["path_loss"]["wall_db"], 10.0);
        assert_eq!(v["channel"]["budget_per_tick"], 20);
        assert_eq!(v["sensing"]["name"], "full");
        assert_eq!(v["sensing"]["occlusion"], "none");
        assert_eq!(
            (
                v["shield"]["actions"].as_u64(),
                v["shield"]["overrides"].as_u64()
            ),
            (Some(1680), Some(4))
        );
        let text = serde_json::to_string_pretty(&s).unwrap();
        assert_eq!(serde_json::from_str::<Summary>(&text).unwrap(), s);
    }

    #[test]
    fn the_table_shows_missing_figures_as_dashes() {
        let md = markdown(&Summary {
            cpu: None,
            ..sample()
        });
        assert!(md.contains("| circle | 8 | orca | selective | lockstep | 1.00 | 0.00 | 0.00 |"));
        assert!(md.contains("| 210 | 0 / 0 / 0 / 0 | 197 / - / 45055 | - | 0.100 |"));
        assert!(md.ends_with("| - | 1.50 |\n"));
    }
}
