//! `murmur eval`: many episodes in this process, paper-style tables, results.json and plots.

use crate::BadInput;
use crate::plot;
use crate::report::{self, Row};
use anyhow::{Context, Result, anyhow};
use indicatif::{ProgressBar, ProgressStyle};
use murmur_agent::{CommMode, MessageBoard, PolicyFactory, PolicyKind, exchange, make_policies};
use murmur_world::metrics::CommByDistance;
use murmur_world::scenario::{ScenarioOptions, resolve};
use murmur_world::{EpisodeResult, Scenario, run_episode};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// One table row's setup: a scenario with its options (the seed varies per episode).
#[derive(Debug, Clone)]
pub struct Setup {
    pub scenario: String,
    pub options: ScenarioOptions,
}

/// The `--suite paper` setups: Table II (circle, 4 to 50 agents) and Table III (formation of
/// 16, radius 0.4 / 0.5 / 0.6 m).
pub fn paper_suite() -> Vec<Setup> {
    let mut v: Vec<Setup> = [4, 8, 16, 32, 50]
        .iter()
        .map(|&n| Setup {
            scenario: "circle".into(),
            options: ScenarioOptions {
                agents: Some(n),
                ..Default::default()
            },
        })
        .collect();
    v.extend([0.4, 0.5, 0.6].iter().map(|&r| Setup {
        scenario: "formation".into(),
        options: ScenarioOptions {
            radius: Some(r),
            ..Default::default()
        },
    }));
    v
}

/// The `--suite fig5` setups (paper Fig. 5): two agents side by side going the same way
/// (pair-parallel) or towards each other (pair-opposite), lateral offset x ∈ {2, 3} m, speed
/// v ∈ {1, 0.2} m/s.
pub fn fig5_suite() -> Vec<Setup> {
    let mut v = Vec::new();
    for scenario in ["pair-parallel", "pair-opposite"] {
        for speed in [1.0, 0.2] {
            for offset in [2.0, 3.0] {
                v.push(Setup {
                    scenario: scenario.into(),
                    options: ScenarioOptions {
                        offset: Some(offset),
                        speed: Some(speed),
                        ..Default::default()
                    },
                });
            }
        }
    }
    v
}

pub fn suite(name: &str) -> Result<Vec<Setup>, BadInput> {
    match name {
        "paper" => Ok(paper_suite()),
        "fig5" => Ok(fig5_suite()),
        other => Err(BadInput(format!(
            "--suite = {other}: unknown suite, expected one of: paper, fig5"
        ))),
    }
}

/// A policy as the command line names it: `NAME` (its own link choice, i.e. selective) or
/// `NAME-broadcast` / `NAME-none` / `NAME-selective` for the communication variants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicySpec {
    pub kind: PolicyKind,
    pub comm: CommMode,
}

impl PolicySpec {
    pub fn parse(s: &str) -> Result<Self, BadInput> {
        for mode in CommMode::ALL {
            if let Some(base) = s.strip_suffix(&format!("-{}", mode.name()))
                && let Ok(kind) = base.parse::<PolicyKind>()
            {
                return Ok(Self { kind, comm: mode });
            }
        }
        let kind = s.parse::<PolicyKind>().map_err(|e| {
            BadInput(format!(
                "--policy: {e} (optionally suffixed -selective, -broadcast or -none)"
            ))
        })?;
        Ok(Self {
            kind,
            comm: CommMode::Selective,
        })
    }
}

struct Job {
    row: usize,
    seed_index: usize,
    scenario: Scenario,
}

/// Runs every setup × policy × seed and returns one row per setup × policy.
pub fn evaluate(
    setups: &[Setup],
    policies: &[String],
    seeds: u64,
    seed_base: u64,
    out: &Path,
    plots: bool,
    model: Option<&Path>,
) -> Result<Vec<Row>> {
    let kinds: Vec<PolicySpec> = policies
        .iter()
        .map(|p| PolicySpec::parse(p))
        .collect::<Result<_, _>>()?;
    if seeds == 0 {
        return Err(BadInput("--seeds = 0: must be at least 1".into()).into());
    }
    // Model-backed policies load (and check) their model once here, so a missing runtime,
    // model file or contract mismatch is one clear error before any episode runs.
    for (spec, name) in kinds.iter().zip(policies) {
        make_policies(spec.kind, &[0], model)
            .map_err(|e| BadInput(format!("--policy = {name}: {e}")))?;
    }
    // Resolve every scenario first: bad input fails before any episode runs.
    let mut jobs = Vec::new();
    let mut rows_meta = Vec::new();
    for setup in setups {
        for (p, kind) in kinds.iter().enumerate() {
            let row = rows_meta.len();
            let mut first = None;
            for s in 0..seeds {
                let options = ScenarioOptions {
                    seed: seed_base + s,
                    ..setup.options.clone()
                };
                let scenario =
                    resolve(&setup.scenario, &options).map_err(|e| BadInput(e.to_string()))?;
                first.get_or_insert_with(|| scenario.clone());
                jobs.push(Job {
                    row,
                    seed_index: s as usize,
                    scenario,
                });
            }
            rows_meta.push((first.context("no seeds")?, *kind, policies[p].clone()));
        }
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output directory {}", out.display()))?;

    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} episodes {msg}")
            .map_err(|e| anyhow!("progress template: {e}"))?
            .progress_chars("=> "),
    );
    let results: Vec<Mutex<Option<(EpisodeResult, CommByDistance)>>> =
        jobs.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(jobs.len());
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                // Each worker loads a model once per policy kind, not once per episode.
                let mut factories: Vec<PolicyFactory> = Vec::new();
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(k) else { break };
                    if failure.lock().map(|f| f.is_some()).unwrap_or(true) {
                        break;
                    }
                    let spec = rows_meta[job.row].1;
                    let run = factory(&mut factories, spec.kind, model)
                        .and_then(|f| run_with(&job.scenario, spec.comm, f));
                    match run {
                        Ok(r) => {
                            if let Ok(mut slot) = results[k].lock() {
                                *slot = Some(r);
                            }
                        }
                        Err(e) => {
                            if let Ok(mut f) = failure.lock() {
                                f.get_or_insert(e.context(format!(
                                    "{} with {} agents, seed index {}",
                                    job.scenario.name,
                                    job.scenario.agents.len(),
                                    job.seed_index
                                )));
                            }
                        }
                    }
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = failure
        .into_inner()
        .map_err(|_| anyhow!("worker panicked"))?
    {
        return Err(e);
    }

    let mut per_row: Vec<Vec<EpisodeResult>> = rows_meta.iter().map(|_| Vec::new()).collect();
    let mut comm_rows: Vec<CommByDistance> = rows_meta.iter().map(|_| Default::default()).collect();
    for (job, slot) in jobs.iter().zip(results) {
        let (r, c) = slot
            .into_inner()
            .map_err(|_| anyhow!("worker panicked"))?
            .context("episode missing")?;
        per_row[job.row].push(r);
        comm_rows[job.row].merge(&c);
    }
    let mut rows = Vec::new();
    for (((scenario, spec, policy), episodes), comm) in
        rows_meta.into_iter().zip(per_row).zip(comm_rows)
    {
        let mut row = Row::from_episodes(&scenario, &policy, seed_base, &episodes);
        row.comm = spec.comm.name().to_string();
        if spec.comm != CommMode::None && spec.kind.communicates() {
            row.comm_by_distance = Some(comm);
        }
        if plots {
            let file = out.join(format!("{}.png", row.stem()));
            let title = format!(
                "{} · {} agents · {} · seed {} · SR {:.2}",
                scenario.name,
                scenario.agents.len(),
                policy,
                seed_base,
                report::metrics_of(&episodes[..1]).sr
            );
            plot::trajectory_png(&file, &scenario, &episodes[0].trajectory, &title)?;
        }
        rows.push(row);
    }
    Ok(rows)
}

/// One episode in this process, with the same exchange (plan, links, replies of the previous
/// tick, act) as an agent process, served from an in-process board. Also returns who asked
/// whom by distance (Table IV).
pub fn run_one(
    scenario: &Scenario,
    spec: PolicySpec,
    model: Option<&Path>,
) -> Result<(EpisodeResult, CommByDistance)> {
    run_with(scenario, spec.comm, &PolicyFactory::new(spec.kind, model)?)
}

/// The factory of `kind` in `cache`, loaded on first use.
fn factory<'a>(
    cache: &'a mut Vec<PolicyFactory>,
    kind: PolicyKind,
    model: Option<&Path>,
) -> Result<&'a PolicyFactory> {
    let i = match cache.iter().position(|f| f.kind() == kind) {
        Some(i) => i,
        None => {
            cache.push(PolicyFactory::new(kind, model)?);
            cache.len() - 1
        }
    };
    Ok(&cache[i])
}

/// [`run_one`] with agents built by `factory`.
fn run_with(
    scenario: &Scenario,
    mode: CommMode,
    factory: &PolicyFactory,
) -> Result<(EpisodeResult, CommByDistance)> {
    let n = scenario.agents.len();
    let ids: Vec<u32> = (0..n as u32).collect();
    let mut policies = factory.make(&ids)?;
    let mut board = MessageBoard::new(n);
    let mut comm = CommByDistance::default();
    let result = run_episode(scenario, |obs| {
        let policy = policies[obs.agent_id as usize].as_mut();
        let mut asked = Vec::new();
        let done = exchange(policy, obs, mode, |links| {
            asked = links.to_vec();
            links
                .iter()
                .filter_map(|&j| board.serve(j, obs.tick))
                .collect()
        })?;
        let p = obs.ego.position;
        for nb in obs.neighbors() {
            let d = f64::from(nb.position[0] - p[0]).hypot(f64::from(nb.position[1] - p[1]));
            comm.record(d, asked.contains(&nb.id));
        }
        if let Some(m) = done.message {
            board.post(obs.agent_id, obs.tick, m);
        }
        let mut action = done.decision.to_action(obs);
        action.requests_answered = done.answered;
        Ok::<_, anyhow::Error>(action)
    })?;
    Ok((result, comm))
}

/// Default output directory: `runs/eval-<unix seconds>`.
pub fn default_out() -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    PathBuf::from(format!("runs/eval-{secs}"))
}
