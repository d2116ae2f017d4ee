//! What a swarm run counts, and `summary.json` (DESIGN §6 keys plus the swarm's own).

use super::config::RunConfig;
use crate::metrics::{EpisodeOutcome, metrics};
use hdrhistogram::Histogram;
use murmur_protocol::{Action, MAX_NEIGHBORS, MsgReply, MsgRequest, Observation, SchedClass};
use serde_json::{Value, json};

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
    /// decision + comm per action, µs (for the share of the cycle).
    pub busy_us: Histogram<u64>,
    pub requests_sent: u64,
    pub requests_answered: u64,
    pub requests_dropped: u64,
    pub requests_timed_out: u64,
    pub requests_gone: u64,
    pub replies_dropped: u64,
    /// Refused by the agents: replies that failed their check, requests from outside the
    /// swarm, observations that failed validation.
    pub replies_invalid: u64,
    pub requests_refused: u64,
    pub observations_refused: u64,
    /// Actions the world refused, by cause ([`murmur_protocol::ActionError::cause`]).
    pub invalid_actions: std::collections::BTreeMap<&'static str, u64>,
    pub neighbors_observed: u64,
    pub observations_published: u64,
    pub deadline_misses: u64,
    pub late_actions: u64,
    pub agents_killed: u64,
    /// Agents by the scheduling class their message server got, and their decision thread
    /// while waiting for replies (from the ready samples).
    pub server_sched: std::collections::BTreeMap<&'static str, u64>,
    pub requester_sched: std::collections::BTreeMap<&'static str, u64>,
}

impl Default for Stats {
    fn default() -> Self {
        Self {
            rtt_us: histogram(),
            decision_us: histogram(),
            comm_us: histogram(),
            busy_us: histogram(),
            requests_sent: 0,
            requests_answered: 0,
            requests_dropped: 0,
            requests_timed_out: 0,
            requests_gone: 0,
            replies_dropped: 0,
            replies_invalid: 0,
            requests_refused: 0,
            observations_refused: 0,
            invalid_actions: Default::default(),
            neighbors_observed: 0,
            observations_published: 0,
            deadline_misses: 0,
            late_actions: 0,
            agents_killed: 0,
            server_sched: Default::default(),
            requester_sched: Default::default(),
        }
    }
}

impl Stats {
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
        self.busy_us
            .saturating_record(u64::from(a.decision_us) + u64::from(a.comm_us));
        self.requests_sent += u64::from(a.requests_sent);
        self.requests_answered += u64::from(a.requests_answered);
        self.requests_dropped += u64::from(a.requests_dropped);
        self.requests_timed_out += u64::from(a.requests_timed_out);
        self.requests_gone += u64::from(a.requests_gone);
        self.replies_dropped += u64::from(a.replies_dropped);
        self.replies_invalid += u64::from(a.replies_invalid);
        self.requests_refused += u64::from(a.requests_refused);
        self.observations_refused += u64::from(a.observations_refused);
        self.neighbors_observed += u64::from(a.neighbors_observed);
        let n = usize::from(a.requests_answered).min(MAX_NEIGHBORS);
        for &rtt in &a.rtt_us[..n] {
            self.rtt_us.saturating_record(u64::from(rtt));
        }
    }
}

fn pct(h: &Histogram<u64>, q: f64) -> Value {
    if h.is_empty() {
        Value::Null
    } else {
        json!(h.value_at_quantile(q))
    }
}

fn max(h: &Histogram<u64>) -> Value {
    if h.is_empty() {
        Value::Null
    } else {
        json!(h.max())
    }
}

/// CPU time of the agent processes (absent with `--no-spawn`).
#[derive(Debug, Clone, Default)]
pub struct Cpu {
    /// utime + stime per agent, seconds.
    pub seconds: Vec<f64>,
    /// The same divided by each agent's wall time.
    pub shares: Vec<f64>,
}

fn mean_max(v: &[f64]) -> Value {
    if v.is_empty() {
        return json!({ "mean": null, "max": null });
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    json!({ "mean": mean, "max": max })
}

/// `summary.json`: exactly the DESIGN §6 keys plus `crashed`, `decision_us`, `comm_wait_us`,
/// `cycle_share_p99`, `cpu` and `wall_s`.
pub fn summary(
    cfg: &RunConfig,
    outcome: &EpisodeOutcome,
    stats: &Stats,
    cpu: Option<&Cpu>,
    agents_crashed: u64,
    wall_s: f64,
) -> Value {
    let m = metrics(std::slice::from_ref(outcome));
    let ticks = u64::from(outcome.ticks).max(1) as f64;
    let obs = (stats.observations_published * OBS_BYTES) as f64 / ticks;
    let req = (stats.requests_sent * REQ_BYTES) as f64 / ticks;
    let rep = (stats.requests_answered * REPLY_BYTES) as f64 / ticks;
    let broadcast = obs + (stats.neighbors_observed * (REQ_BYTES + REPLY_BYTES)) as f64 / ticks;
    let cycle_us = cfg.dt.as_secs_f64() * 1e6;
    let cycle_share_p99 = if stats.busy_us.is_empty() {
        Value::Null
    } else {
        json!(stats.busy_us.value_at_quantile(0.99) as f64 / cycle_us)
    };
    json!({
        "scenario": cfg.scenario.name,
        "agents": cfg.agents,
        "policy": cfg.policy.name(),
        "comm": cfg.comm.name(),
        "mode": cfg.mode.name(),
        "seed": cfg.seed,
        "ticks": outcome.ticks,
        "sr": m.sr,
        "cr": m.cr,
        "tr": m.tr,
        "crashed": m.crashed,
        "tg_total": m.tg_total,
        "tg_agent": m.tg_agent,
        "path_ratio": m.path_ratio,
        "ncr": m.ncr,
        // sent = answered + dropped + timed_out + gone (each request once; the world refuses
        // actions whose counters do not add up). `dropped` is what requesters saw: lockstep
        // markers; in realtime a dropped request times out (faults.replies_dropped counts
        // what the servers dropped).
        "requests": {
            "sent": stats.requests_sent,
            "answered": stats.requests_answered,
            "dropped": stats.requests_dropped,
            "timed_out": stats.requests_timed_out,
            "gone": stats.requests_gone,
        },
        // What the run's threads were scheduled with (`--sched`; the classes agents got).
        "sched": {
            "requested": cfg.sched.name(),
            "server": &stats.server_sched,
            "requester": &stats.requester_sched,
        },
        "refused": {
            "replies_invalid": stats.replies_invalid,
            "requests": stats.requests_refused,
            "observations": stats.observations_refused,
            "actions": &stats.invalid_actions,
        },
        "latency_us": {
            "p50": pct(&stats.rtt_us, 0.5),
            "p90": pct(&stats.rtt_us, 0.9),
            "p99": pct(&stats.rtt_us, 0.99),
            "p999": pct(&stats.rtt_us, 0.999),
            "max": max(&stats.rtt_us),
        },
        "decision_us": {
            "p50": pct(&stats.decision_us, 0.5),
            "p99": pct(&stats.decision_us, 0.99),
            "max": max(&stats.decision_us),
        },
        "comm_wait_us": {
            "p50": pct(&stats.comm_us, 0.5),
            "p99": pct(&stats.comm_us, 0.99),
            "max": max(&stats.comm_us),
        },
        "cycle_ms": cfg.dt.as_secs_f64() * 1e3,
        "cycle_share_p99": cycle_share_p99,
        "deadline_misses": stats.deadline_misses,
        "bytes_per_tick": {
            "observations": obs,
            "requests": req,
            "replies": rep,
            "total": obs + req + rep,
            "broadcast": broadcast,
        },
        "cpu": match cpu {
            Some(c) => json!({
                "per_agent_s": mean_max(&c.seconds),
                "per_agent_share": mean_max(&c.shares),
            }),
            None => Value::Null,
        },
        "wall_s": wall_s,
        "faults": {
            "replies_dropped": stats.replies_dropped,
            "reply_delay_ms": cfg.reply_delay_ms.unwrap_or(0),
            "agents_killed": stats.agents_killed,
            "agents_crashed": agents_crashed,
            "late_actions": stats.late_actions,
        },
    })
}

fn opt(v: &Value, digits: usize) -> String {
    v.as_f64()
        .map_or("-".to_string(), |x| format!("{x:.digits$}"))
}

/// A compact Markdown table of a summary (the layout of `murmur eval`'s tables, plus the
/// swarm's transport figures).
pub fn markdown(s: &Value) -> String {
    let mut out = String::from(
        "| Scenario | Agents | Policy | Comm | Mode | SR | CR | TR | Crashed | T_g total | T_g agent | Path ratio | NCR |\n\
         |---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    out += &format!(
        "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n\n",
        s["scenario"].as_str().unwrap_or("?"),
        s["agents"],
        s["policy"].as_str().unwrap_or("?"),
        s["comm"].as_str().unwrap_or("?"),
        s["mode"].as_str().unwrap_or("?"),
        opt(&s["sr"], 2),
        opt(&s["cr"], 2),
        opt(&s["tr"], 2),
        opt(&s["crashed"], 2),
        opt(&s["tg_total"], 1),
        opt(&s["tg_agent"], 1),
        opt(&s["path_ratio"], 2),
        opt(&s["ncr"], 2),
    );
    out += "| Ticks | Requests sent / answered / timed out / dropped | RTT p50 / p99 / max µs | Decision p99 µs | Cycle share p99 | Deadline misses | Late | Bytes/tick (broadcast) | Agent CPU mean s | Wall s |\n\
            |---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
    let r = &s["requests"];
    let l = &s["latency_us"];
    let b = &s["bytes_per_tick"];
    out += &format!(
        "| {} | {} / {} / {} / {} | {} / {} / {} | {} | {} | {} | {} | {} ({}) | {} | {} |\n",
        s["ticks"],
        r["sent"],
        r["answered"],
        r["timed_out"],
        r["dropped"],
        opt(&l["p50"], 0),
        opt(&l["p99"], 0),
        opt(&l["max"], 0),
        opt(&s["decision_us"]["p99"], 0),
        opt(&s["cycle_share_p99"], 3),
        s["deadline_misses"],
        s["faults"]["late_actions"],
        opt(&b["total"], 0),
        opt(&b["broadcast"], 0),
        opt(&s["cpu"]["per_agent_s"]["mean"], 2),
        opt(&s["wall_s"], 2),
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
