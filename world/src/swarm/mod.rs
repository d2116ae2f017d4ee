//! The multi-process swarm, world side (architecture §2, §3, §7): the world owns physics and sensing,
//! publishes each agent's [`Observation`] over iceoryx2, collects each agent's [`Action`], and
//! spawns and supervises the `murmur-agent` processes. It follows "The exchange" of the
//! `murmur_protocol` crate doc exactly; [`run`] is the whole of it.
//!
//! The tick loop is written once over the transport seam of [`ports`] (iceoryx2 shared memory
//! in [`iox`]). Every wait blocks at most 50 ms, so that the stop flag (SIGINT/SIGTERM) and
//! the children's exits are seen at least that often; nothing busy-polls.

pub mod children;
pub mod config;
pub mod iox;
pub mod ports;

pub mod stats;
pub mod supervise;
pub mod zenoh;

use crate::recording::{self, Frame, Recording, TickLog};
pub use config::{BadInput, Kill, RunArgs, RunConfig};

use crate::episode::outcome;
use crate::sim::{Command, World};
use anyhow::{Context, Result, bail};
use children::AgentChild;
pub use iox::{remove_dead_nodes, services_of_run};
use murmur_protocol::{
    Action, AgentStatus, Control, ControlKind, DT, PROTOCOL_VERSION, READY_TICK, TickMode,
    Transport,
};
use ports::WorldPorts;
use stats::{Cpu, Stats, Summary};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The longest any wait blocks: the stop flag and child exits are looked at this often.
const POLL: Duration = Duration::from_millis(50);
/// How often the nodes of hand-started (`--no-spawn`) agents are checked for liveness.
const NODE_CHECK: Duration = Duration::from_millis(250);
/// How long agents get to exit by themselves after `Control{Shutdown}`.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// How often a running episode says where it is (stderr, a plain line: it goes to logs and
/// terminals alike).
const PROGRESS_EVERY: Duration = Duration::from_secs(5);

/// Where a running episode is: its tick, the robots arrived and collided so far, the SR so
/// far, and the deadline misses.
fn progress_line(world: &World, stats: &Stats) -> String {
    use murmur_protocol::AgentStatus;
    let n = world.agents.len().max(1);
    let count = |s: AgentStatus| world.agents.iter().filter(|a| a.status == s).count();
    let arrived = count(AgentStatus::Arrived);
    let misses: u64 = stats.miss_ticks.iter().map(|m| m.agents).sum();
    format!(
        "tick {}/{}: {arrived} arrived (SR so far {:.2}), {} collided, {} crashed, {misses} deadline misses",
        world.tick,
        world.max_ticks,
        arrived as f64 / n as f64,
        count(AgentStatus::Collided),
        count(AgentStatus::Crashed),
    )
}

/// Progress of a running episode on stderr: a bar with the tick and [`progress_line`]'s
/// figures on a terminal, else that line every [`PROGRESS_EVERY`] (a log stays readable).
enum Progress {
    Bar(indicatif::ProgressBar),
    Lines(Instant),
}

impl Progress {
    fn new(max_ticks: u32) -> Self {
        use std::io::IsTerminal;
        if !std::io::stderr().is_terminal() {
            return Progress::Lines(Instant::now());
        }
        let bar = indicatif::ProgressBar::new(u64::from(max_ticks));
        if let Ok(style) =
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {msg}")
        {
            bar.set_style(style.progress_chars("=> "));
        }
        Progress::Bar(bar)
    }

    fn update(&mut self, world: &World, stats: &Stats) {
        match self {
            Progress::Bar(bar) => {
                bar.set_position(u64::from(world.tick));
                bar.set_message(progress_line(world, stats));
            }
            Progress::Lines(last) => {
                if last.elapsed() >= PROGRESS_EVERY {
                    eprintln!("murmur-world: {}", progress_line(world, stats));
                    *last = Instant::now();
                }
            }
        }
    }

    fn finish(&self) {
        if let Progress::Bar(bar) = self {
            bar.finish_and_clear();
        }
    }
}

/// Why a run stopped early on request, before its episode started (during start-up nothing is
/// there to write). A stop once ticking ends the episode where it is and writes it, marked
/// `interrupted` ([`RunOutcome::summary`]).
#[derive(Debug, thiserror::Error)]
#[error(
    "interrupted (SIGINT/SIGTERM) during start-up: the agents were shut down and nothing was written"
)]
pub struct Interrupted;

/// What a finished run produced.
#[derive(Debug)]
pub struct RunOutcome {
    pub summary: Summary,
    pub summary_path: PathBuf,
    pub recording_path: PathBuf,
}

/// The last lines of an agent's log, for error messages.
pub fn log_tail(path: &std::path::Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let tail = &lines[lines.len().saturating_sub(8)..];
    if tail.is_empty() {
        format!("(its log {} is empty)", path.display())
    } else {
        format!("last lines of {}:\n  {}", path.display(), tail.join("\n  "))
    }
}

/// Runs one swarm episode end to end: services, agents, READY, ticks, shutdown, cleanup,
/// `summary.json` and `recording.bin`. `stop` is the SIGINT/SIGTERM flag.
pub fn run(cfg: &RunConfig, stop: Arc<AtomicBool>) -> Result<RunOutcome> {
    let started = Instant::now();
    murmur_protocol::ipc::quiet_logs();
    std::fs::create_dir_all(&cfg.out)
        .with_context(|| format!("creating output directory {}", cfg.out.display()))?;
    match cfg.transport {
        Transport::Iceoryx2 => {
            let mut ports = iox::IoxWorld::create(&cfg.run_id, cfg.agents)?;
            run_over(cfg, &stop, &mut ports, started)
        }
        Transport::Zenoh => {
            // Realtime: ten requests a tick from each process to each robot at most, where an
            // honest one makes one (a flood is dropped at the router; SECURITY.md).
            let limit = (cfg.mode == TickMode::Realtime)
                .then(|| REQUESTS_PER_TICK_LIMIT / cfg.dt.as_secs_f64());
            let mut ports = zenoh::ZenohWorld::create(
                &cfg.run_id,
                cfg.agents,
                &cfg.zenoh_listen,
                cfg.zenoh_tls.as_deref(),
                limit,
            )?;
            let tls = cfg
                .zenoh_tls
                .as_ref()
                .map(|d| format!(" --zenoh-tls {}", d.display()))
                .unwrap_or_default();
            eprintln!(
                "murmur-world: run `{}` listening on {} (agents elsewhere: murmur-agent --run-id {} \
                 --agents {} --transport zenoh --zenoh-connect ENDPOINT{tls} --id I ...)",
                cfg.run_id,
                cfg.zenoh_listen.join(", "),
                cfg.run_id,
                cfg.agents
            );
            if cfg.zenoh_insecure {
                eprintln!(
                    "murmur-world: warning: --zenoh-insecure: plain TCP beyond this host, so \
                     anyone who reaches {} can read and forge this run's samples (SECURITY.md)",
                    cfg.zenoh_listen.join(", ")
                );
            }
            run_over(cfg, &stop, &mut ports, started)
        }
    }
}

/// Requests a tick the Zenoh router passes from one process to one robot in realtime: an
/// honest robot sends one, so ten leave room for jitter (two requests of adjacent ticks a
/// tenth of a tick apart) and cut a flood to ten a tick.
const REQUESTS_PER_TICK_LIMIT: f64 = 10.0;

/// [`run`] over a transport's ports.
fn run_over<P: WorldPorts>(
    cfg: &RunConfig,
    stop: &AtomicBool,
    ports: &mut P,
    started: Instant,
) -> Result<RunOutcome> {
    let mut kids: Vec<AgentChild> = Vec::new();
    let mut ex = Exchange {
        cfg,
        ports,
        stop,
        stats: Stats::default(),
        live: vec![true; cfg.agents],
        died: 0,
        readied: vec![false; cfg.agents],
        tick_log: TickLog::default(),
        started_unix_ns: 0,
        last_poll: Instant::now(),
        last_node_check: Instant::now(),
    };
    let result = ex.episode(&mut kids);
    let last_tick = result.as_ref().map_or(0, |(w, _)| w.tick);
    shutdown(ex.ports, last_tick);
    let overflowed = ex.ports.overflowed();
    if overflowed > 0 {
        ex.stats.invalid_actions.insert("queue_full", overflowed);
    }
    children::stop_all(&mut kids, SHUTDOWN_GRACE);
    let Exchange {
        stats,
        died,
        started_unix_ns,
        ..
    } = ex;
    let (world, frames) = result?;
    let wall_s = started.elapsed().as_secs_f64();

    let cpu = cfg.agent_bin.is_some().then(|| Cpu {
        seconds: kids.iter().filter_map(|c| c.cpu_s).collect(),
        shares: kids
            .iter()
            .filter_map(|c| Some(c.cpu_s? / c.wall_s?.max(1e-9)))
            .collect(),
    });
    let mut out = outcome(&world);
    out.requests_sent = stats.links.sent;
    out.links = stats.links;
    out.broadcast_requests = stats.neighbors_observed;
    out.decisions = stats.decision_us.len();
    out.shield_overrides = stats.shield_overrides;
    let summary = stats::summary(cfg, &out, &stats, cpu.as_ref(), died, wall_s);
    let summary_path = cfg.out.join("summary.json");
    std::fs::write(
        &summary_path,
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("writing {}", summary_path.display()))?;
    let recording_path = cfg.out.join("recording.bin");
    recording::write(
        &recording_path,
        &Recording {
            scenario: cfg.scenario.clone(),
            dt: DT,
            realtime: cfg.mode == TickMode::Realtime,
            started_unix_ns,
            frames,
        },
    )?;
    Ok(RunOutcome {
        summary,
        summary_path,
        recording_path,
    })
}

/// Publishes `Control{Shutdown}` and wakes every agent.
fn shutdown<P: WorldPorts>(ports: &mut P, tick: u32) {
    let c = Control {
        version: PROTOCOL_VERSION,
        kind: ControlKind::Shutdown as u32,
        tick,
        ..Control::default()
    };
    if let Err(e) = ports.control(&c) {
        eprintln!("murmur-world: publishing Control{{Shutdown}}: {e:#}");
    }
}

/// Publishes `Control{PeersGone}` with every agent whose process is not live, so that the
/// others stop asking them (a dead peer used to cost the whole lockstep deadline, 2 s, on
/// every request of every tick). Sent before the tick's observations: an agent reads its
/// control samples before its observation.
fn announce_gone<P: WorldPorts>(ports: &mut P, live: &[bool], tick: u32) -> Result<()> {
    let mut c = Control {
        version: PROTOCOL_VERSION,
        kind: ControlKind::PeersGone as u32,
        tick,
        ..Control::default()
    };
    for (i, _) in live.iter().enumerate().filter(|(_, l)| !**l) {
        c.set_gone(i as u32);
    }
    ports.control(&c)
}

/// The state of the exchange between the world and its agents.
struct Exchange<'a, P: WorldPorts> {
    cfg: &'a RunConfig,
    ports: &'a mut P,
    stop: &'a AtomicBool,
    stats: Stats,
    /// Whether agent i's process is (as far as we know) alive.
    live: Vec<bool>,
    /// Agent processes that died before shutdown (killed ones included).
    died: u64,
    /// Whether agent i's READY has been taken: the handshake happens once, and a READY
    /// after it (a forged or replayed one) is refused and counted, never read as a refusal
    /// or a version mismatch that would end the run.
    readied: Vec<bool>,
    /// The decisions and requests of the tick being collected, from the actions taken for it
    /// (a late action's requests are counted in the summary, but it moved nothing, so it is
    /// not recorded).
    tick_log: TickLog,
    /// When the first tick began, ns since the Unix epoch (the recording's wall clock).
    started_unix_ns: u64,
    last_poll: Instant,
    last_node_check: Instant,
}

/// One received action, already checked.
// Passed by value to a callback and dropped there, never stored: boxing would only add an
// allocation per action.
#[allow(clippy::large_enum_variant)]
enum Received {
    Ready(Action),
    Action(Action),
}

impl<P: WorldPorts> Exchange<'_, P> {
    fn check_stop(&self) -> Result<()> {
        if self.stopping() {
            return Err(Interrupted.into());
        }
        Ok(())
    }

    /// SIGINT/SIGTERM arrived: the episode ends after the tick in progress.
    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Waits for a wake-up on `world/actions` or at most `timeout` (capped at [`POLL`]).
    fn wait(&mut self, timeout: Duration) -> Result<()> {
        self.ports
            .wait(timeout.min(POLL).max(Duration::from_millis(1)))
    }

    /// Drains every action subscriber; `f(agent, received)`.
    fn drain(&mut self, mut f: impl FnMut(&mut Self, usize, Received) -> Result<()>) -> Result<()> {
        for i in 0..self.cfg.agents {
            while let Some(a) = self.ports.recv_action(i)? {
                if a.tick == READY_TICK && self.readied[i] {
                    let n = self.stats.invalid_actions.entry("late_ready").or_insert(0);
                    *n += 1;
                    if *n == 1 {
                        eprintln!(
                            "murmur-world: refused a second READY on agent {i}'s service (the \
                             handshake is over)"
                        );
                    }
                    continue;
                }
                if a.tick == READY_TICK && a.version != PROTOCOL_VERSION {
                    // The handshake: an agent built from other sources cannot take part.
                    bail!(
                        "agent {i}: protocol version mismatch: the world speaks version \
                         {PROTOCOL_VERSION}, the agent sent version {} (rebuild both from the \
                         same source)",
                        a.version
                    );
                }
                // After it, a bad action is counted by cause and dropped: one garbage sample
                // (another process on the service) must not end the run.
                if let Err(e) = a.check(i as u32) {
                    let n = self.stats.invalid_actions.entry(e.cause()).or_insert(0);
                    *n += 1;
                    if *n == 1 {
                        eprintln!("murmur-world: refused an action on agent {i}'s service: {e}");
                    }
                    continue;
                }
                if a.tick == READY_TICK {
                    if let Some(why) = a.refusal() {
                        // Its policy did not load: the user's to fix, before any tick.
                        return Err(BadInput(format!(
                            "agent {i} cannot run --policy {}: {why}",
                            self.cfg.policy
                        ))
                        .into());
                    }
                    self.readied[i] = true;
                    f(self, i, Received::Ready(a))?;
                } else {
                    f(self, i, Received::Action(a))?;
                }
            }
        }
        Ok(())
    }

    /// Looks at the agents' processes (at most every [`POLL`] unless `force`); returns the
    /// agents newly found dead.
    fn poll_agents(&mut self, kids: &mut [AgentChild], force: bool) -> Vec<usize> {
        if !force && self.last_poll.elapsed() < POLL {
            return vec![];
        }
        self.last_poll = Instant::now();
        let mut dead = vec![];
        for c in kids.iter_mut() {
            if self.live[c.id] && !c.poll() {
                // Said here, once: an agent that dies by a signal leaves nothing in its log.
                eprintln!(
                    "murmur-world: agent {} {} (counted crashed; its log: agent-{}.log)",
                    c.id,
                    c.describe_exit(),
                    c.id
                );
                dead.push(c.id);
            }
        }
        if self.last_node_check.elapsed() >= NODE_CHECK {
            // Agents started elsewhere: their nodes' (sessions') liveness (for iceoryx2 a
            // directory scan, hence rarer).
            self.last_node_check = Instant::now();
            for i in 0..self.cfg.agents {
                if self.cfg.remote[i] && self.live[i] && self.ports.agent_gone(i) {
                    dead.push(i);
                }
            }
        }
        self.mark_dead(&dead);
        dead
    }

    /// Counts `dead` agents as gone, and frees what they left in the transport: the one place
    /// a death is recorded, whether the world found it (`poll_agents`) or caused it (`kill`).
    fn mark_dead(&mut self, dead: &[usize]) {
        for &i in dead {
            self.live[i] = false;
            self.died += 1;
        }
        if !dead.is_empty() {
            self.ports.agents_died();
        }
    }

    fn spawn(&mut self, kids: &mut Vec<AgentChild>) -> Result<()> {
        let Some(bin) = &self.cfg.agent_bin else {
            eprintln!(
                "murmur-world: --no-spawn: waiting {:.0} s for {} agents of run `{}` \
                 (murmur-agent --run-id {} --id I --agents {} ...)",
                self.cfg.ready_timeout.as_secs_f64(),
                self.cfg.agents,
                self.cfg.run_id,
                self.cfg.run_id,
                self.cfg.agents
            );
            return Ok(());
        };
        let remote = self.cfg.remote_ids();
        if !remote.is_empty() {
            eprintln!(
                "murmur-world: --remote-agents: waiting {:.0} s for agents {} of run `{}` \
                 started elsewhere",
                self.cfg.ready_timeout.as_secs_f64(),
                remote.join(", "),
                self.cfg.run_id
            );
        }
        for i in (0..self.cfg.agents).filter(|&i| !self.cfg.remote[i]) {
            let log = self.cfg.out.join(format!("agent-{i}.log"));
            kids.push(AgentChild::spawn(
                i,
                bin,
                &self.cfg.agent_args(i).to_argv(),
                &log,
            )?);
        }
        Ok(())
    }

    /// Start of the exchange: every agent's READY, version checked.
    fn await_ready(&mut self, kids: &mut [AgentChild]) -> Result<()> {
        let n = self.cfg.agents;
        let mut ready = vec![false; n];
        let until = Instant::now() + self.cfg.ready_timeout;
        loop {
            // Processes first, samples second: an agent that refuses its policy publishes the
            // refusal and then exits, so once it is seen dead its refusal is already queued and
            // the drain below reads it (bad input, exit 2, not a crash).
            let dead = self.poll_agents(kids, false);
            self.drain(|ex, i, r| {
                match r {
                    Received::Ready(a) => {
                        ready[i] = true;
                        ex.stats.add_ready(&a);
                        if ex.cfg.remote[i] {
                            ex.ports.note_ready(i);
                        }
                    }
                    Received::Action(a) => eprintln!(
                        "murmur-world: agent {i} sent an action for tick {} before the start; ignored",
                        a.tick
                    ),
                }
                Ok(())
            })?;
            if ready.iter().all(|&r| r) {
                return Ok(());
            }
            self.check_stop()?;
            if let Some(&i) = dead.first() {
                let c = kids.iter().find(|c| c.id == i);
                let why = format!(
                    "agent {i} {} before it was ready; {}",
                    c.map_or("died".into(), |c| c.describe_exit()),
                    c.map_or(String::new(), |c| log_tail(&c.log))
                );
                // Exit 2 is the agent's own "bad input" (its policy did not load): still the
                // user's to fix where the refusal sample itself never arrived.
                if c.and_then(|c| c.exit).and_then(|e| e.code())
                    == Some(i32::from(murmur_protocol::EXIT_BAD_INPUT))
                {
                    return Err(BadInput(why).into());
                }
                bail!("{why}");
            }
            let now = Instant::now();
            if now >= until {
                let missing: Vec<String> = (0..n)
                    .filter(|&i| !ready[i])
                    .map(|i| i.to_string())
                    .collect();
                bail!(
                    "agents not ready after {:.1} s (--ready-timeout-s): missing ids {}",
                    self.cfg.ready_timeout.as_secs_f64(),
                    missing.join(", ")
                );
            }
            self.wait(until - now)?;
        }
    }

    /// Publishes `Observation(t)` to every live agent and wakes it.
    fn publish(&mut self, world: &World) -> Result<()> {
        let bodies = world.bodies();
        for i in 0..self.cfg.agents {
            if !self.live[i] {
                continue;
            }
            self.ports
                .publish(i, &mut |obs| world.observe_into(i, &bodies, obs))?;
            self.stats.observations_published += 1;
        }
        // Wake everyone only once every observation is out: a woken agent may preempt the
        // world (2 cores, many agents), which would otherwise delay the later observations.
        for i in 0..self.cfg.agents {
            if self.live[i] {
                self.ports.wake(i)?;
            }
        }
        Ok(())
    }

    /// Counts an action that is not the one awaited (late, duplicate or early).
    fn late(&mut self, a: &Action) {
        self.stats.late_actions += 1;
        self.stats.add_action(a);
    }

    /// The whole episode; returns the final world and one frame per tick.
    fn episode(&mut self, kids: &mut Vec<AgentChild>) -> Result<(World, Vec<Frame>)> {
        let started = Instant::now();
        self.spawn(kids)?;
        self.await_ready(kids)?;
        self.stats.startup_s = started.elapsed().as_secs_f64();
        let ticking = Instant::now();
        self.started_unix_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));

        let mut world = World::new(&self.cfg.scenario)
            .with_channel(crate::Channel::new(self.cfg.channel.clone(), self.cfg.seed))
            .with_sensing(crate::Sensing::new(self.cfg.sensing.clone(), self.cfg.seed));
        let mut frames = vec![Frame::of(&world)];
        let mut commands: Vec<Option<Command>> = vec![None; self.cfg.agents];
        let mut cycle_start = Instant::now();
        let mut announced_gone = 0;
        let mut progress = Progress::new(world.max_ticks);
        while !world.is_done() {
            if self.stopping() {
                self.stats.interrupted = true;
                break;
            }
            progress.update(&world, &self.stats);
            self.start_tick(kids, &mut world, &mut announced_gone)?;
            let t = Instant::now();
            self.publish(&world)?;
            self.stats.publish_us.saturating_record(micros_since(t));
            let cycle_end = cycle_start + self.cfg.dt;
            let t = Instant::now();
            self.collect(kids, &mut world, cycle_end, &mut commands)?;
            self.stats.collect_us.saturating_record(micros_since(t));
            world.step(&commands);
            frames.push(
                Frame::of(&world)
                    .with(&mut self.tick_log)
                    .at_wall_us(micros_since(ticking)),
            );
            if self.cfg.mode == TickMode::Realtime {
                // The next cycle starts dt after this one (or now, after an overrun); until
                // then, late actions are counted and discarded.
                let next = cycle_end.max(Instant::now());
                self.idle_until(kids, &mut world, next)?;
                cycle_start = next;
            }
        }
        progress.finish();
        self.stats.ticking_s = ticking.elapsed().as_secs_f64();
        // Actions still in flight at the end are late too.
        self.drain_late()?;
        Ok((world, frames))
    }

    /// Before tick `world.tick`'s observations go out: the `--kill-agent` kills due now, the
    /// agents found dead marked crashed, and the others told who is gone (`announced_gone` is
    /// how many they were last told of).
    fn start_tick(
        &mut self,
        kids: &mut [AgentChild],
        world: &mut World,
        announced_gone: &mut usize,
    ) -> Result<()> {
        let t = world.tick;
        let cfg = self.cfg;
        for k in cfg.kills.iter().filter(|k| k.tick == t) {
            let i = k.agent as usize;
            if self.live[i] {
                self.kill(kids, world, i);
                self.stats.agents_killed += 1;
            }
        }
        self.reap(kids, world, true);
        let gone = self.live.iter().filter(|l| !**l).count();
        if gone != *announced_gone {
            announce_gone(self.ports, &self.live, t)?;
            *announced_gone = gone;
        }
        Ok(())
    }

    /// Collects into `commands` tick `world.tick`'s action of every live, active agent, until
    /// all have come, the cycle ends (realtime: the missing ones are deadline misses and stand
    /// still), or nothing came for the stall timeout (lockstep: the silent agents are killed).
    fn collect(
        &mut self,
        kids: &mut [AgentChild],
        world: &mut World,
        cycle_end: Instant,
        commands: &mut [Option<Command>],
    ) -> Result<()> {
        let t = world.tick;
        let n = self.cfg.agents;
        let mut expected: Vec<bool> = (0..n)
            .map(|i| self.live[i] && world.agents[i].status == AgentStatus::Active)
            .collect();
        commands.iter_mut().for_each(|c| *c = None);
        let mut last_progress = Instant::now();
        loop {
            if self.take_actions(t, &expected, commands)? {
                last_progress = Instant::now();
            }
            for i in self.reap(kids, world, false) {
                expected[i] = false;
                commands[i] = None;
            }
            let waiting: Vec<usize> = (0..n)
                .filter(|&i| expected[i] && commands[i].is_none())
                .collect();
            if waiting.is_empty() || self.stopping() {
                return Ok(());
            }
            let now = Instant::now();
            let timeout = match self.cfg.mode {
                TickMode::Realtime => {
                    if now >= cycle_end {
                        self.stats.add_misses(t, waiting.len() as u64);
                        return Ok(());
                    }
                    cycle_end - now
                }
                TickMode::Lockstep => {
                    let stalled_at = last_progress + self.cfg.ready_timeout;
                    if now >= stalled_at {
                        // Nothing hangs (architecture §7): an agent that stopped answering is
                        // treated as crashed, and the others finish.
                        for &i in &waiting {
                            eprintln!(
                                "murmur-world: agent {i} sent no action for tick {t} within \
                                 {:.1} s; killing it and counting it as crashed",
                                self.cfg.ready_timeout.as_secs_f64()
                            );
                            self.kill(kids, world, i);
                            expected[i] = false;
                        }
                        continue;
                    }
                    stalled_at - now
                }
            };
            self.wait(timeout)?;
        }
    }

    /// Drains the actions: the first one for tick `t` of each agent still `expected` becomes
    /// its command, any other is late. Returns whether a command came.
    fn take_actions(
        &mut self,
        t: u32,
        expected: &[bool],
        commands: &mut [Option<Command>],
    ) -> Result<bool> {
        let mut progress = false;
        self.drain(|ex, i, r| {
            if let Received::Action(a) = r {
                if a.tick == t && expected[i] && commands[i].is_none() {
                    ex.stats.add_action(&a);
                    ex.tick_log.add(&a);
                    commands[i] = Some(Command::from(&a));
                    progress = true;
                } else {
                    ex.late(&a);
                }
            }
            Ok(())
        })?;
        Ok(progress)
    }

    /// Realtime, between a tick's step and the next cycle at `next`: actions that come now are
    /// late, agents that die are marked crashed.
    fn idle_until(
        &mut self,
        kids: &mut [AgentChild],
        world: &mut World,
        next: Instant,
    ) -> Result<()> {
        loop {
            self.drain_late()?;
            self.reap(kids, world, false);
            let now = Instant::now();
            if now >= next || world.is_done() || self.stopping() {
                return Ok(());
            }
            self.wait(next - now)?;
        }
    }

    /// Drains the actions, every one of them late.
    fn drain_late(&mut self) -> Result<()> {
        self.drain(|ex, _, r| {
            if let Received::Action(a) = r {
                ex.late(&a);
            }
            Ok(())
        })
    }

    /// [`Self::poll_agents`], with the agents newly found dead marked crashed in `world`.
    fn reap(&mut self, kids: &mut [AgentChild], world: &mut World, force: bool) -> Vec<usize> {
        let dead = self.poll_agents(kids, force);
        for &i in &dead {
            world.mark_crashed(i);
        }
        dead
    }

    /// Kills agent `i`'s process and counts it crashed: what the world does to an agent it
    /// gives up on (`--kill-agent`, a lockstep stall).
    fn kill(&mut self, kids: &mut [AgentChild], world: &mut World, i: usize) {
        if let Some(c) = kids.iter_mut().find(|c| c.id == i) {
            c.kill();
        } else {
            // Not our child (started elsewhere): told to die by a control sample.
            let mut c = Control {
                version: PROTOCOL_VERSION,
                kind: ControlKind::Kill as u32,
                tick: world.tick,
                ..Control::default()
            };
            c.set_gone(i as u32);
            if let Err(e) = self.ports.control(&c) {
                eprintln!("murmur-world: telling agent {i} to die: {e:#}");
            }
        }
        self.mark_dead(&[i]);
        world.mark_crashed(i);
    }
}

fn micros_since(t: Instant) -> u64 {
    u64::try_from(t.elapsed().as_micros()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{ScenarioOptions, builtin};

    #[test]
    fn the_progress_line_says_tick_outcomes_and_misses() {
        let s = builtin(
            "circle",
            &ScenarioOptions {
                agents: Some(4),
                ..Default::default()
            },
        )
        .unwrap();
        let mut w = World::new(&s);
        w.tick = 42;
        w.agents[0].status = murmur_protocol::AgentStatus::Arrived;
        w.agents[1].status = murmur_protocol::AgentStatus::Collided;
        let mut stats = Stats::default();
        stats.add_misses(7, 3);
        stats.add_misses(9, 2);
        assert_eq!(
            progress_line(&w, &stats),
            "tick 42/500: 1 arrived (SR so far 0.25), 1 collided, 0 crashed, 5 deadline misses"
        );
    }
}
