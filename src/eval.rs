//! `murmur eval`: many episodes in this process, paper-style tables, results.json and plots.

use crate::BadInput;
use crate::plot;
use crate::report::{self, Row};
use anyhow::{Context, Result, anyhow};
use indicatif::{ProgressBar, ProgressStyle};
use murmur_agent::shield::{self, ShieldedPolicy};
use murmur_agent::{
    CommMode, MessageBoard, Policy, PolicyFactory, PolicyKind, Tally, exchange, make_policies,
};
use murmur_protocol::DEFAULT_COMM_DEADLINE_MS;
use murmur_world::metrics::{CommByDistance, senses_more};
use murmur_world::scenario::{ScenarioOptions, resolve};
use murmur_world::{
    Channel, ChannelConfig, EpisodeResult, Scenario, Sensing, SensingConfig, run_episode,
};
use std::io::IsTerminal;
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

/// One table row's setup: a scenario with its options (the seed varies per episode), under a
/// channel and a sensing model (both seeded by the episode's seed).
#[derive(Debug, Clone)]
pub struct Setup {
    pub scenario: String,
    pub options: ScenarioOptions,
    pub channel: ChannelConfig,
    pub sensing: SensingConfig,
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
            channel: ChannelConfig::ideal(),
            sensing: SensingConfig::full(),
        })
        .collect();
    v.extend([0.4, 0.5, 0.6].iter().map(|&r| Setup {
        scenario: "formation".into(),
        options: ScenarioOptions {
            radius: Some(r),
            ..Default::default()
        },
        channel: ChannelConfig::ideal(),
        sensing: SensingConfig::full(),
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
                    channel: ChannelConfig::ideal(),
                    sensing: SensingConfig::full(),
                });
            }
        }
    }
    v
}

/// The channels of `--suite robustness`: uniform loss 0–70 %, disk ranges 2–8 m, and the
/// presets. Loss 0 is `ideal`, shared by both sweeps.
pub const ROBUSTNESS_DROPS: [f64; 5] = [0.0, 0.1, 0.3, 0.5, 0.7];
pub const ROBUSTNESS_RANGES: [f64; 3] = [2.0, 4.0, 8.0];

pub fn robustness_channels() -> Vec<ChannelConfig> {
    let mut v = vec![ChannelConfig::ideal()];
    for p in &ROBUSTNESS_DROPS[1..] {
        v.extend(ChannelConfig::resolve(&format!("drop:{p}")).ok());
    }
    for r in ROBUSTNESS_RANGES {
        v.extend(ChannelConfig::resolve(&format!("disk:{r}")).ok());
    }
    for p in &murmur_world::channel::PRESETS[1..] {
        v.extend(ChannelConfig::preset(p));
    }
    v
}

/// `--suite robustness`: circle 16 and 32 and formation (r 0.5) under every channel of
/// [`robustness_channels`].
pub fn robustness_suite() -> Vec<Setup> {
    let scenarios = [
        ("circle", Some(16), None),
        ("circle", Some(32), None),
        ("formation", None, Some(0.5)),
    ];
    let mut v = Vec::new();
    for (scenario, agents, radius) in scenarios {
        for channel in robustness_channels() {
            v.push(Setup {
                scenario: scenario.into(),
                options: ScenarioOptions {
                    agents,
                    radius,
                    ..Default::default()
                },
                channel,
                sensing: SensingConfig::full(),
            });
        }
    }
    v
}

/// The layouts of `--suite partial` with their agent counts and whether their robots are
/// shown subgoals: walls hide robots from each other, and a robot's nearest danger is often
/// seen by a neighbour it can see (architecture §15). The four new layouts put most goals round
/// a corner or behind a wall, where a robot steering straight at its goal meets the wall
/// whatever it senses, so they route; intersection and narrow were built without (their goals
/// are reachable straight on), and with subgoals narrow's robots all meet at the gap's mouth
/// (the shipped model: 0.85 without, 0.01 with, under full sensing).
pub const PARTIAL_LAYOUTS: [(&str, usize, bool); 6] = [
    ("blind-l", 12, true),
    ("blind-t", 12, true),
    ("doorway", 8, true),
    ("warehouse", 24, true),
    ("intersection", 12, false),
    ("narrow", 8, false),
];

/// `--suite partial`: [`PARTIAL_LAYOUTS`] under `lidar` sensing (walls block sight).
pub fn partial_suite() -> Vec<Setup> {
    let lidar = SensingConfig::preset("lidar").unwrap_or_default();
    PARTIAL_LAYOUTS
        .iter()
        .map(|&(scenario, n, subgoals)| Setup {
            scenario: scenario.into(),
            options: ScenarioOptions {
                agents: Some(n),
                subgoals,
                ..Default::default()
            },
            channel: ChannelConfig::ideal(),
            sensing: lidar.clone(),
        })
        .collect()
}

pub fn suite(name: &str) -> Result<Vec<Setup>, BadInput> {
    match name {
        "paper" => Ok(paper_suite()),
        "fig5" => Ok(fig5_suite()),
        "robustness" => Ok(robustness_suite()),
        "partial" => Ok(partial_suite()),
        other => Err(BadInput(format!(
            "--suite = {other}: unknown suite, expected one of: paper, fig5, robustness, partial"
        ))),
    }
}

/// A policy as the command line names it: `NAME` (its own link choice, i.e. selective) or
/// `NAME-broadcast` / `NAME-none` / `NAME-selective` for the communication variants, each
/// optionally followed by `-shielded`: behind the one-step collision shield
/// ([`murmur_agent::shield::ShieldedPolicy`], margin [`murmur_agent::shield::BASELINE_MARGIN`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicySpec {
    pub kind: PolicyKind,
    pub comm: CommMode,
    pub shielded: bool,
}

impl PolicySpec {
    pub fn parse(s: &str) -> Result<Self, BadInput> {
        let (base, shielded) = match s.strip_suffix("-shielded") {
            Some(b) => (b, true),
            None => (s, false),
        };
        let mut spec = Self::parse_unshielded(base)?;
        if shielded {
            if spec.kind.name().starts_with("learned") {
                return Err(BadInput(format!(
                    "--policy = {s}: the learned policies choose their own shield (learned is \
                     behind it, learned-unshielded is not)"
                )));
            }
            spec.shielded = true;
        }
        Ok(spec)
    }

    fn parse_unshielded(s: &str) -> Result<Self, BadInput> {
        for mode in CommMode::ALL {
            if let Some(base) = s.strip_suffix(&format!("-{}", mode.name()))
                && let Ok(kind) = base.parse::<PolicyKind>()
            {
                return Ok(Self {
                    kind,
                    comm: mode,
                    shielded: false,
                });
            }
        }
        let kind = s.parse::<PolicyKind>().map_err(|e| {
            BadInput(format!(
                "--policy: {e} (optionally suffixed -selective, -broadcast or -none, then -shielded)"
            ))
        })?;
        Ok(Self {
            kind,
            comm: CommMode::Selective,
            shielded: false,
        })
    }
}

struct Job {
    row: usize,
    seed: u64,
    scenario: Scenario,
    channel: Channel,
    sensing: Sensing,
}

/// One row's setup: its first scenario (for names, parameters and the figure), its policy as
/// parsed, and as the user wrote it, its channel and its sensing model.
struct RowMeta {
    scenario: Scenario,
    spec: PolicySpec,
    policy: String,
    channel: ChannelConfig,
    sensing: SensingConfig,
}

/// An episode that ran but did not finish: its error, or the message of the panic it raised.
/// Reported on stderr and in results.json, and left out of its row's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FailedEpisode {
    pub scenario: String,
    pub agents: usize,
    pub policy: String,
    pub seed: u64,
    pub error: String,
}

/// What an evaluation produced: a row per setup × policy over the episodes that finished,
/// the episodes that failed, and whether SIGINT/SIGTERM cut it short (then the episodes not yet
/// started are missing from their rows, and `planned` says how many there were to be).
#[derive(Debug)]
pub struct Evaluation {
    pub rows: Vec<Row>,
    pub failed: Vec<FailedEpisode>,
    pub interrupted: bool,
    pub planned: usize,
    pub finished: usize,
}

/// Runs every setup × policy × seed and returns one row per setup × policy. One episode that
/// fails or panics costs only itself; `stop` (the SIGINT/SIGTERM flag) ends the evaluation
/// after the episodes in flight, with what finished still returned.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    setups: &[Setup],
    policies: &[String],
    seeds: u64,
    seed_base: u64,
    out: &Path,
    figures: &Figures,
    model: Option<&Path>,
    stop: &AtomicBool,
) -> Result<Evaluation> {
    let (jobs, rows_meta) = plan(setups, policies, seeds, seed_base, model)?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output directory {}", out.display()))?;
    let outcomes = run_jobs(&jobs, &rows_meta, model, stop)?;
    let interrupted = outcomes.iter().any(Option::is_none);
    let (per_row, failed) = collate(&jobs, &rows_meta, outcomes);
    let finished = per_row.iter().map(|done| done.results.len()).sum();
    let mut rows = Vec::new();
    for (meta, done) in rows_meta.into_iter().zip(per_row) {
        if let Some(row) = finish_row(&jobs, meta, done, seed_base, out, figures)? {
            rows.push(row);
        }
    }
    Ok(Evaluation {
        rows,
        failed,
        interrupted,
        planned: jobs.len(),
        finished,
    })
}

/// The episodes of one row that finished, in job order.
#[derive(Default)]
struct Finished {
    /// Index of each one's job.
    jobs: Vec<usize>,
    results: Vec<EpisodeResult>,
    /// Their Table IV counts, merged.
    comm: CommByDistance,
}

/// Sorts the outcomes of `jobs` into their rows' finished episodes and the failures.
fn collate(
    jobs: &[Job],
    rows_meta: &[RowMeta],
    outcomes: Vec<JobOutcome>,
) -> (Vec<Finished>, Vec<FailedEpisode>) {
    let mut per_row: Vec<Finished> = rows_meta.iter().map(|_| Finished::default()).collect();
    let mut failed = Vec::new();
    for (k, (job, outcome)) in jobs.iter().zip(outcomes).enumerate() {
        match outcome {
            Some(Ok((r, c))) => {
                let done = &mut per_row[job.row];
                done.jobs.push(k);
                done.results.push(r);
                done.comm.merge(&c);
            }
            Some(Err(error)) => failed.push(FailedEpisode {
                scenario: job.scenario.name.clone(),
                agents: job.scenario.agents.len(),
                policy: rows_meta[job.row].policy.clone(),
                seed: job.seed,
                error,
            }),
            None => {}
        }
    }
    (per_row, failed)
}

/// Which figures of each row's first seed an evaluation draws (into its output directory,
/// named by the row's stem).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Figures {
    /// The trajectory PNG.
    pub png: bool,
    /// An animated GIF, drawn so.
    pub gif: Option<crate::animate::GifArgs>,
    /// An MCAP file (Foxglove's schemas).
    pub mcap: bool,
}

/// The row of one setup × policy over its finished episodes (none when none finished), and
/// the `figures` of the first of them, drawn on the scenario of its own seed.
fn finish_row(
    jobs: &[Job],
    RowMeta {
        scenario,
        spec,
        policy,
        channel,
        sensing,
    }: RowMeta,
    done: Finished,
    seed_base: u64,
    out: &Path,
    figures: &Figures,
) -> Result<Option<Row>> {
    let Some(&first) = done.jobs.first() else {
        return Ok(None);
    };
    let seeds_done: Vec<u64> = done.jobs.iter().map(|&k| jobs[k].seed).collect();
    let episodes = &done.results;
    let mut row = Row::from_episodes(&scenario, &policy, seed_base, episodes, &seeds_done);
    row.comm = spec.comm.name().to_string();
    row.channel = channel;
    row.sensing = sensing;
    if spec.comm != CommMode::None && spec.kind.communicates() {
        row.comm_by_distance = Some(done.comm);
    }
    // Only the first seed of a row keeps its frames (see `Queue::work`): none when it failed.
    if let Some(drawn) = episodes.first().filter(|e| !e.frames.is_empty()) {
        let title = format!(
            "{} · {} agents · {}{}{} · seed {} · SR {:.2}",
            scenario.name,
            scenario.agents.len(),
            policy,
            if row.channel.is_ideal() {
                String::new()
            } else {
                format!(" · {}", row.channel.name)
            },
            if row.sensing.is_full() {
                String::new()
            } else {
                format!(" · sensing {}", row.sensing.name)
            },
            seeds_done[0],
            report::metrics_of(&episodes[..1]).scores.sr
        );
        draw_figures(&jobs[first].scenario, drawn, &row, &title, out, figures)?;
    }
    Ok(Some(row))
}

/// The figures of one episode of `row`, as `figures` asks.
fn draw_figures(
    scenario: &Scenario,
    episode: &EpisodeResult,
    row: &Row,
    title: &str,
    out: &Path,
    figures: &Figures,
) -> Result<()> {
    if figures.png {
        let file = out.join(format!("{}.png", row.stem()));
        plot::trajectory_png(&file, scenario, &episode.trajectory(), title)?;
    }
    if figures.gif.is_none() && !figures.mcap {
        return Ok(());
    }
    let rec = murmur_world::Recording {
        scenario: scenario.clone(),
        dt: murmur_protocol::DT,
        realtime: false,
        started_unix_ns: 0,
        frames: episode.frames.clone(),
    };
    if let Some(opt) = &figures.gif {
        let file = out.join(format!("{}.gif", row.stem()));
        let st = crate::animate::write_gif(&file, &rec, title, opt)?;
        eprintln!(
            "wrote {} ({} frames, {:.1} MB, {:.1} s)",
            file.display(),
            st.frames,
            st.bytes as f64 / 1e6,
            st.seconds
        );
    }
    if figures.mcap {
        let file = out.join(format!("{}.mcap", row.stem()));
        let mut meta = std::collections::BTreeMap::new();
        meta.insert("title".to_string(), title.to_string());
        meta.insert("scenario".to_string(), row.scenario.clone());
        meta.insert("policy".to_string(), row.policy.clone());
        meta.insert("channel".to_string(), row.channel.name.clone());
        meta.insert("sensing".to_string(), row.sensing.name.clone());
        meta.insert("clock".to_string(), "simulated".to_string());
        meta.insert(
            "row".to_string(),
            serde_json::to_string(row).unwrap_or_default(),
        );
        let st = crate::mcap_export::write_mcap(&file, &rec, &meta)?;
        eprintln!(
            "wrote {} ({} messages on {} channels, {:.1} MB, {:.1} s)",
            file.display(),
            st.messages,
            st.channels,
            st.bytes as f64 / 1e6,
            st.seconds
        );
    }
    Ok(())
}

/// Parses the policies, loads each model once (a missing runtime, file or contract is one
/// clear error before any episode runs) and resolves every scenario (bad input fails first).
fn plan(
    setups: &[Setup],
    policies: &[String],
    seeds: u64,
    seed_base: u64,
    model: Option<&Path>,
) -> Result<(Vec<Job>, Vec<RowMeta>)> {
    let kinds: Vec<PolicySpec> = policies
        .iter()
        .map(|p| PolicySpec::parse(p))
        .collect::<Result<_, _>>()?;
    if seeds == 0 {
        return Err(BadInput("--seeds = 0: must be at least 1".into()).into());
    }
    for (spec, name) in kinds.iter().zip(policies) {
        make_policies(spec.kind, &[0], model)
            .map_err(|e| BadInput(format!("--policy = {name}: {e}")))?;
    }
    let mut jobs = Vec::new();
    let mut rows_meta = Vec::new();
    for setup in setups {
        for (p, kind) in kinds.iter().enumerate() {
            let row = rows_meta.len();
            let mut first = None;
            for s in 0..seeds {
                let seed = seed_base.checked_add(s).ok_or_else(|| {
                    BadInput(format!(
                        "--seed = {seed_base}: seed + --seeds overflows u64"
                    ))
                })?;
                let options = ScenarioOptions {
                    seed,
                    ..setup.options.clone()
                };
                let scenario =
                    resolve(&setup.scenario, &options).map_err(|e| BadInput(e.to_string()))?;
                first.get_or_insert_with(|| scenario.clone());
                jobs.push(Job {
                    row,
                    seed,
                    scenario,
                    channel: Channel::new(setup.channel.clone(), seed),
                    sensing: Sensing::new(setup.sensing.clone(), seed),
                });
            }
            rows_meta.push(RowMeta {
                scenario: first.context("no seeds")?,
                spec: *kind,
                policy: policies[p].clone(),
                channel: setup.channel.clone(),
                sensing: setup.sensing.clone(),
            });
        }
    }
    Ok((jobs, rows_meta))
}

thread_local! {
    /// Where the last panic of this thread happened (set by the hook of [`run_jobs`]).
    static PANIC_AT: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
}

/// What became of one job: `None` = never started (interrupted), else its result or why it
/// failed.
type JobOutcome = Option<Result<(EpisodeResult, CommByDistance), String>>;

/// Runs the jobs on one worker per core. Each episode runs under `catch_unwind`: a panic
/// (a policy bug, a solver's assertion) becomes that episode's failure, and the worker drops
/// the policies it had loaded, since a panic may have left a shared model's lock poisoned.
fn run_jobs(
    jobs: &[Job],
    rows_meta: &[RowMeta],
    model: Option<&Path>,
    stop: &AtomicBool,
) -> Result<Vec<JobOutcome>> {
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} episodes {msg}")
            .map_err(|e| anyhow!("progress template: {e}"))?
            .progress_chars("=> "),
    );
    let queue = Queue {
        jobs,
        rows_meta,
        model,
        stop,
        next: AtomicUsize::new(0),
        results: jobs.iter().map(|_| Mutex::new(None)).collect(),
        lines: (!std::io::stderr().is_terminal()).then(|| Mutex::new(Instant::now())),
        bar,
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(jobs.len());
    // While the workers run, a panic only records where it happened (its episode's failure
    // line says it, with the episode), instead of the default hook interleaving a backtrace
    // with the other workers' output.
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        let at = info
            .location()
            .map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column()));
        PANIC_AT.with(|p| *p.borrow_mut() = at);
    }));
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| queue.work());
        }
    });
    std::panic::set_hook(previous_hook);
    queue.bar.finish_and_clear();
    queue
        .results
        .into_iter()
        .map(|m| {
            m.into_inner()
                .map_err(|_| anyhow!("a result slot was poisoned"))
        })
        .collect()
}

/// What the workers of [`run_jobs`] share: the jobs, the index of the next one to take, and a
/// slot per job for its outcome.
struct Queue<'a> {
    jobs: &'a [Job],
    rows_meta: &'a [RowMeta],
    model: Option<&'a Path>,
    stop: &'a AtomicBool,
    next: AtomicUsize,
    results: Vec<Mutex<JobOutcome>>,
    /// Off a terminal (a log, CI) the bar is not drawn: a plain line every
    /// [`PROGRESS_EVERY`] instead, from when the last one was written.
    lines: Option<Mutex<Instant>>,
    bar: ProgressBar,
}

const PROGRESS_EVERY: std::time::Duration = std::time::Duration::from_secs(10);

impl Queue<'_> {
    /// One worker: takes the next job until none is left or `stop` is set, keeping the
    /// policies it loaded from one episode to the next.
    fn work(&self) {
        let mut factories: Vec<PolicyFactory> = Vec::new();
        while !self.stop.load(Ordering::Relaxed) {
            let k = self.next.fetch_add(1, Ordering::Relaxed);
            let Some(job) = self.jobs.get(k) else { break };
            let RowMeta { spec, policy, .. } = &self.rows_meta[job.row];
            // Which row is running: a suite's rows take minutes each.
            let row = format!(
                "{} n{} · {policy}{}",
                job.scenario.name,
                job.scenario.agents.len(),
                if job.channel.is_ideal() {
                    String::new()
                } else {
                    format!(" · {}", job.channel.config.name)
                }
            );
            self.bar.set_message(row.clone());
            let mut outcome = run_isolated(job, *spec, self.model, &mut factories, self.stop);
            // Only the first seed of a row is drawn: the others' frames (with every request
            // of every tick, megabytes for a broadcast crowd) are dropped as they finish.
            let drawn = k == 0 || self.jobs[k - 1].row != job.row;
            if !drawn && let Ok((r, _)) = &mut outcome {
                r.frames = Vec::new();
            }
            if self.stop.load(Ordering::Relaxed) && outcome.as_ref().is_err_and(|e| e == STOPPED) {
                // Cut short by SIGINT/SIGTERM: neither finished nor failed (the row counts
                // it as not run, like the episodes never started).
                break;
            }
            if let Err(e) = &outcome {
                self.bar.suspend(|| {
                    eprintln!(
                        "episode failed: {} with {} agents, policy {}, seed {}: {e}",
                        job.scenario.name,
                        job.scenario.agents.len(),
                        policy,
                        job.seed
                    )
                });
            }
            if let Ok(mut slot) = self.results[k].lock() {
                *slot = Some(outcome);
            }
            self.bar.inc(1);
            if let Some(Ok(mut last)) = self.lines.as_ref().map(Mutex::lock)
                && last.elapsed() >= PROGRESS_EVERY
            {
                eprintln!(
                    "eval: {}/{} episodes ({:.0} s), now {row}",
                    self.bar.position(),
                    self.jobs.len(),
                    self.bar.elapsed().as_secs_f64()
                );
                *last = Instant::now();
            }
        }
    }
}

/// The error of an episode cut short by the stop flag.
const STOPPED: &str = "stopped by SIGINT/SIGTERM";

/// One episode under `catch_unwind`: its result, or its error or panic (with where it
/// happened, from the hook of [`run_jobs`]) as its failure. A panic also empties `factories`.
fn run_isolated(
    job: &Job,
    spec: PolicySpec,
    model: Option<&Path>,
    factories: &mut Vec<PolicyFactory>,
    stop: &AtomicBool,
) -> Result<(EpisodeResult, CommByDistance), String> {
    let run = std::panic::catch_unwind(AssertUnwindSafe(|| {
        failpoint(job.seed);
        factory(&mut *factories, spec.kind, model)
            .and_then(|f| run_with(&job.scenario, &job.channel, &job.sensing, spec, f, stop))
    }));
    match run {
        Ok(Ok(r)) => Ok(r),
        Ok(Err(e)) => Err(format!("{e:#}")),
        Err(panic) => {
            factories.clear();
            let at = PANIC_AT.with(|p| p.borrow_mut().take());
            Err(format!(
                "panicked at {}: {}",
                at.as_deref().unwrap_or("(unknown place)"),
                panic_message(panic.as_ref())
            ))
        }
    }
}

/// Test hook: `MURMUR_EVAL_PANIC_SEED=S` makes every episode of seed `S` panic, so that the
/// tests can check that one panicking episode costs only itself (no input is known to panic).
fn failpoint(seed: u64) {
    if let Some(s) = std::env::var_os("MURMUR_EVAL_PANIC_SEED")
        && s.to_str().and_then(|s| s.parse::<u64>().ok()) == Some(seed)
    {
        panic!("MURMUR_EVAL_PANIC_SEED={seed}: failpoint");
    }
}

/// The message of a caught panic (`panic!` with a literal or a formatted string).
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = panic.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}

/// One episode in this process, with the same exchange (plan, links, replies of the previous
/// tick, act) as an agent process, served from an in-process board, through `channel` with
/// the default comm deadline simulated, observing through `sensing`. Also returns who asked
/// whom by distance (Table IV).
pub fn run_one(
    scenario: &Scenario,
    channel: &Channel,
    sensing: &Sensing,
    spec: PolicySpec,
    model: Option<&Path>,
) -> Result<(EpisodeResult, CommByDistance)> {
    run_with(
        scenario,
        channel,
        sensing,
        spec,
        &PolicyFactory::new(spec.kind, model)?,
        &AtomicBool::new(false),
    )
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
    channel: &Channel,
    sensing: &Sensing,
    spec: PolicySpec,
    factory: &PolicyFactory,
    stop: &AtomicBool,
) -> Result<(EpisodeResult, CommByDistance)> {
    let n = scenario.agents.len();
    let ids: Vec<u32> = (0..n as u32).collect();
    let mode = spec.comm;
    let mut policies = factory.make(&ids)?;
    if spec.shielded {
        policies = policies
            .into_iter()
            .map(|p| {
                Box::new(ShieldedPolicy::new(p, shield::BASELINE_MARGIN)) as Box<dyn Policy + Send>
            })
            .collect();
    }
    let mut board = MessageBoard::new(n);
    let mut comm = CommByDistance::default();
    let deadline_us = (DEFAULT_COMM_DEADLINE_MS * 1000) as u32;
    let result = run_episode(scenario, channel, sensing, |obs, all| {
        // Checked every decision: SIGINT/SIGTERM ends an episode in flight within a tick, so
        // what finished is written at once (issue 35: the first signal used to wait 154 s for
        // three long episodes, and a second one exited with nothing written).
        if stop.load(Ordering::Relaxed) {
            return Err(anyhow!(STOPPED));
        }
        let policy = policies[obs.agent_id as usize].as_mut();
        let mut tally = Tally::default();
        let done = exchange(policy, obs, mode, |asks| {
            board.answer(asks, obs.tick, deadline_us, &mut tally)
        })?;
        let p = obs.ego.position;
        for nb in obs.neighbors() {
            let d = f64::from(nb.position[0] - p[0]).hypot(f64::from(nb.position[1] - p[1]));
            // Table IV is about whom the policy chose to ask, whatever the channel did.
            let asked = done.links.contains(&nb.id);
            comm.record(d, asked);
            let sees_more = all
                .get(nb.id as usize)
                .is_some_and(|theirs| senses_more(obs, theirs));
            comm.record_view(sees_more, asked);
        }
        if let Some(m) = done.message {
            board.post(obs.agent_id, obs.tick, m);
        }
        let mut action = done.decision.to_action(obs);
        action.set_links(&tally.records(&done.links, done.requested));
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
