//! Result rows: the architecture §6 keys in results.json, and paper-style Markdown tables.

use murmur_protocol::DT;
use murmur_world::metrics::{CommByDistance, RESAMPLES, mean_interval};
use murmur_world::{
    ChannelConfig, EpisodeResult, Metrics, Scenario, Scores, SensingConfig, metrics,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Message counters (all zero for in-process policies that do not talk). `dropped` is what
/// the channel took (`out_of_range + lost + late`); in-process nothing times out.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Requests {
    pub sent: u64,
    pub answered: u64,
    pub dropped: u64,
    pub timed_out: u64,
    #[serde(default)]
    pub out_of_range: u64,
    #[serde(default)]
    pub lost: u64,
    #[serde(default)]
    pub late: u64,
    /// Chosen, but beyond the bandwidth budget: never sent.
    #[serde(default)]
    pub over_budget: u64,
}

/// Per-seed figures kept next to the aggregate, so a surprising mean can be traced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRow {
    pub seed: u64,
    pub ticks: u32,
    pub sr: f64,
    pub cr: f64,
    pub tr: f64,
    pub tg_total: Option<f64>,
}

/// One scenario × agent count × policy, over all its seeds: a row of `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub scenario: String,
    pub agents: usize,
    pub radius: f64,
    pub policy: String,
    pub comm: String,
    pub mode: String,
    /// The radio channel (architecture §13), seeded per episode by its scenario seed.
    #[serde(default)]
    pub channel: ChannelConfig,
    /// What the robots sense of each other (architecture §15), seeded like the channel.
    #[serde(default)]
    pub sensing: SensingConfig,
    /// First seed; the row covers `seeds` consecutive seeds.
    pub seed: u64,
    pub seeds: usize,
    /// Mean episode length.
    pub ticks: f64,
    #[serde(flatten)]
    pub scores: Scores,
    /// 95 % bootstrap interval of `sr` over the row's episodes
    /// ([`murmur_world::metrics::mean_interval`], resampling seed 0); none for one episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sr_interval: Option<[f64; 2]>,
    /// Episodes that lost at least one agent (collided, timed out or crashed).
    #[serde(default)]
    pub lossy_episodes: usize,
    /// Episodes in which `tg_total` is defined (of `seeds`).
    pub tg_total_episodes: usize,
    pub requests: Requests,
    /// Decisions of the row's episodes, and those the learned policy's collision shield made
    /// instead of the policy's own best action (0 for every other policy).
    #[serde(default)]
    pub decisions: u64,
    #[serde(default)]
    pub shield_overrides: u64,
    /// Request round trips: none in-process (messages are not transported here).
    pub latency_us: Option<BTreeMap<String, f64>>,
    pub cycle_ms: f64,
    pub deadline_misses: u64,
    pub bytes_per_tick: Option<f64>,
    pub faults: BTreeMap<String, u64>,
    /// Table IV data: requests per observed neighbour by distance (rows whose agents talk).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub comm_by_distance: Option<CommByDistance>,
    /// Every parameter the paper does not give, as used.
    pub params: BTreeMap<String, String>,
    pub episodes: Vec<EpisodeRow>,
}

pub fn metrics_of(episodes: &[EpisodeResult]) -> Metrics {
    let outcomes: Vec<_> = episodes.iter().map(|e| e.outcome.clone()).collect();
    metrics(&outcomes)
}

impl Row {
    /// The row of `episodes`, which ran at `seeds` (the same order); `seed` is the row's
    /// first planned seed (a failed or unfinished episode leaves a gap in `seeds`).
    pub fn from_episodes(
        scenario: &Scenario,
        policy: &str,
        seed: u64,
        episodes: &[EpisodeResult],
        seeds: &[u64],
    ) -> Self {
        let m = metrics_of(episodes);
        let l = m.links;
        let radius = scenario.agents.first().map_or(0.0, |a| a.radius);
        let rows: Vec<EpisodeRow> = episodes
            .iter()
            .zip(seeds)
            .map(|(e, &seed)| {
                let one = metrics(std::slice::from_ref(&e.outcome)).scores;
                EpisodeRow {
                    seed,
                    ticks: e.outcome.ticks,
                    sr: one.sr,
                    cr: one.cr,
                    tr: one.tr,
                    tg_total: one.tg_total,
                }
            })
            .collect();
        let per_episode: Vec<f64> = rows.iter().map(|e| e.sr).collect();
        Row {
            scenario: scenario.name.clone(),
            agents: scenario.agents.len(),
            radius,
            policy: policy.to_string(),
            comm: "none".into(),
            mode: "in-process".into(),
            channel: ChannelConfig::ideal(),
            sensing: SensingConfig::full(),
            seed,
            seeds: episodes.len(),
            ticks: m.ticks,
            scores: m.scores,
            sr_interval: mean_interval(&per_episode, RESAMPLES, 0).map(|(lo, hi)| [lo, hi]),
            lossy_episodes: per_episode.iter().filter(|&&sr| sr < 1.0).count(),
            tg_total_episodes: m.tg_total_episodes,
            requests: Requests {
                sent: episodes.iter().map(|e| e.outcome.requests_sent).sum(),
                answered: l.answered,
                dropped: l.dropped(),
                timed_out: 0,
                out_of_range: l.out_of_range,
                lost: l.lost,
                late: l.late,
                over_budget: l.over_budget,
            },
            decisions: m.decisions,
            shield_overrides: m.shield_overrides,
            latency_us: None,
            cycle_ms: DT * 1000.0,
            deadline_misses: 0,
            bytes_per_tick: None,
            faults: BTreeMap::new(),
            comm_by_distance: None,
            params: scenario
                .params
                .iter()
                .filter(|(k, _)| k != "seed")
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect(),
            episodes: rows,
        }
    }

    /// File-name stem for this row's figures (the channel and the sensing only when not ideal
    /// and full, so the names of existing figures do not change).
    pub fn stem(&self) -> String {
        let mut stem = format!(
            "{}-n{}-r{}-{}",
            self.scenario, self.agents, self.radius, self.policy
        );
        if !self.channel.is_ideal() {
            stem = format!("{stem}-{}", file_safe(&self.channel.name));
        }
        if !self.sensing.is_full() {
            stem = format!("{stem}-sense-{}", file_safe(&self.sensing.name));
        }
        stem
    }
}

/// `name` with everything but ASCII letters, digits and dots replaced by `-`.
fn file_safe(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' {
                c
            } else {
                '-'
            }
        })
        .collect()
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.digits$}"))
}

/// The paper's table layout (Table II columns; Table III is its SR/CR/TR part), with a
/// Channel column and the delivered share of the requests when any row's channel is not ideal,
/// and a Sensing column when any row's sensing is not `full`.
pub fn markdown(rows: &[Row]) -> String {
    let channels = rows.iter().any(|r| !r.channel.is_ideal());
    let sensings = rows.iter().any(|r| !r.sensing.is_full());
    let mut s = String::from(
        "| Scenario | Agents | Radius | Policy | SR | CR | TR | T_g total | T_g agent | Path ratio | NCR |",
    );
    if channels {
        s += " Channel | Delivered |";
    }
    if sensings {
        s += " Sensing |";
    }
    s += "\n|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|";
    if channels {
        s += "---|---:|";
    }
    if sensings {
        s += "---|";
    }
    s.push('\n');
    for r in rows {
        let m = &r.scores;
        let tg_total = match m.tg_total {
            Some(t) if r.tg_total_episodes < r.seeds => {
                format!("{t:.1} ({}/{})", r.tg_total_episodes, r.seeds)
            }
            other => opt(other, 1),
        };
        s += &format!(
            "| {} | {} | {} | {} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {} |",
            label(r),
            r.agents,
            r.radius,
            r.policy,
            m.sr,
            m.cr,
            m.tr,
            tg_total,
            opt(m.tg_agent, 1),
            opt(m.path_ratio, 2),
            opt(m.ncr, 2),
        );
        if channels {
            let q = &r.requests;
            let delivered = (q.sent > 0).then(|| q.answered as f64 / q.sent as f64);
            s += &format!(" {} | {} |", r.channel.name, opt(delivered, 2));
        }
        if sensings {
            s += &format!(" {} |", r.sensing.name);
        }
        s.push('\n');
    }
    s
}

/// The scenario as the tables name it. Pair scenarios differ only in offset and speed: show
/// them, or the rows look alike.
fn label(r: &Row) -> String {
    match (r.params.get("offset_m"), r.params.get("v_pref")) {
        (Some(x), Some(v)) => format!("{} x={x} v={v}", r.scenario),
        _ => r.scenario.clone(),
    }
}

/// How far each row's SR can be trusted: the episodes, the SR with its 95 % bootstrap
/// interval, and the episodes that lost an agent. Empty when no row has two episodes. Ten
/// seeds give a circle-32 row of SR 0.98 an interval of about ±0.02, which is the size of
/// the differences between checkpoints (models/train/README.md).
pub fn sr_interval_markdown(rows: &[Row]) -> String {
    if rows.iter().all(|r| r.sr_interval.is_none()) {
        return String::new();
    }
    let mut s = String::from(
        "| Scenario | Agents | Radius | Policy | Episodes | SR | SR 95 % interval | Episodes with a loss |\n|---|---:|---:|---|---:|---:|---|---:|\n",
    );
    for r in rows {
        let interval = r
            .sr_interval
            .map_or("-".to_string(), |[lo, hi]| format!("{lo:.3}–{hi:.3}"));
        s += &format!(
            "| {} | {} | {} | {} | {} | {:.3} | {} | {} |\n",
            label(r),
            r.agents,
            r.radius,
            r.policy,
            r.seeds,
            r.scores.sr,
            interval,
            r.lossy_episodes
        );
    }
    s
}

/// Paper Table IV: communication likelihood per 1 m distance bin, one column per policy, over
/// every row of that policy that recorded it (e.g. all circle sizes). Bins with fewer than
/// `min_points` observations are shown with their count in parentheses, as the paper only
/// reports bins with at least 1000 points. Empty when no row recorded any.
/// Request likelihood split by what the neighbour knows, per talking row: when it senses a robot
/// the asker does not, and when it does not (issue 33's evidence that a policy asks *because*
/// of hidden information), with the number of (agent, neighbour, tick) triples of each side.
/// Empty when no row talked.
pub fn view_split_markdown(rows: &[Row]) -> String {
    let talking: Vec<&Row> = rows
        .iter()
        .filter(|r| r.comm_by_distance.as_ref().is_some_and(|c| !c.is_empty()))
        .collect();
    if talking.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "| Scenario | Agents | Policy | Sensing | P(ask \\| it senses a robot I do not) | triples | P(ask \\| it does not) | triples |\n|---|---:|---|---|---:|---:|---:|---:|\n",
    );
    for r in talking {
        let Some(c) = &r.comm_by_distance else {
            continue;
        };
        let v = c.by_view;
        let (more, none) = v.likelihoods();
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            label(r),
            r.agents,
            r.policy,
            r.sensing.name,
            opt(more, 3),
            v.sees_more_observed,
            opt(none, 3),
            v.sees_no_more_observed
        );
    }
    s
}

pub fn comm_likelihood_markdown(rows: &[Row], scenario: &str, min_points: u64) -> String {
    let mut per_policy: Vec<(String, CommByDistance)> = Vec::new();
    for r in rows.iter().filter(|r| r.scenario == scenario) {
        let Some(c) = &r.comm_by_distance else {
            continue;
        };
        match per_policy.iter_mut().find(|(p, _)| *p == r.policy) {
            Some((_, acc)) => acc.merge(c),
            None => per_policy.push((r.policy.clone(), c.clone())),
        }
    }
    per_policy.retain(|(_, c)| !c.is_empty());
    if per_policy.is_empty() {
        return String::new();
    }
    let bins = per_policy
        .iter()
        .map(|(_, c)| c.observed.len())
        .max()
        .unwrap_or(0);
    let mut s = String::from("| Inter-agent distance (m) |");
    for (p, _) in &per_policy {
        s += &format!(" {p} |");
    }
    s += "\n|---:|";
    s += &"---:|".repeat(per_policy.len());
    s.push('\n');
    for bin in 0..bins {
        s += &format!("| {bin} |");
        for (_, c) in &per_policy {
            let n = c.observed.get(bin).copied().unwrap_or(0);
            s += &match c.likelihood(bin) {
                Some(l) if n >= min_points => format!(" {l:.3} |"),
                Some(l) => format!(" {l:.3} ({n} pts) |"),
                None => " - |".to_string(),
            };
        }
        s.push('\n');
    }
    s
}

/// The chosen parameters of each distinct scenario in `rows`, one line each.
pub fn params_lines(rows: &[Row]) -> String {
    let mut seen = std::collections::BTreeSet::new();
    let mut s = String::new();
    for r in rows {
        let line: Vec<String> = r.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let line = format!("{}: {}", r.scenario, line.join(" "));
        if seen.insert(line.clone()) {
            s += &line;
            s.push('\n');
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(policy: &str, seeds: usize, sr: f64, interval: Option<[f64; 2]>, lossy: usize) -> Row {
        Row {
            scenario: "circle".into(),
            agents: 32,
            radius: 0.5,
            policy: policy.into(),
            comm: "selective".into(),
            mode: "in-process".into(),
            channel: ChannelConfig::ideal(),
            sensing: SensingConfig::full(),
            seed: 100,
            seeds,
            ticks: 300.0,
            scores: Scores {
                sr,
                ..Scores::default()
            },
            sr_interval: interval,
            lossy_episodes: lossy,
            tg_total_episodes: 0,
            requests: Requests::default(),
            decisions: 0,
            shield_overrides: 0,
            latency_us: None,
            cycle_ms: 100.0,
            deadline_misses: 0,
            bytes_per_tick: None,
            faults: BTreeMap::new(),
            comm_by_distance: None,
            params: BTreeMap::new(),
            episodes: Vec::new(),
        }
    }

    #[test]
    fn the_interval_table_shows_each_row_and_a_dash_for_one_episode() {
        let md = sr_interval_markdown(&[
            row("learned", 50, 0.98625, Some([0.978125, 0.99375]), 10),
            row("orca", 1, 1.0, None, 0),
        ]);
        assert!(
            md.contains("| circle | 32 | 0.5 | learned | 50 | 0.986 | 0.978–0.994 | 10 |"),
            "{md}"
        );
        assert!(
            md.contains("| circle | 32 | 0.5 | orca | 1 | 1.000 | - | 0 |"),
            "{md}"
        );
        assert_eq!(sr_interval_markdown(&[row("orca", 1, 1.0, None, 0)]), "");
    }
}
