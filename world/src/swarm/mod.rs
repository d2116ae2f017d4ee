//! The multi-process swarm, world side (architecture §2, §3, §7): the world owns physics and sensing,
//! publishes each agent's [`Observation`] over iceoryx2, collects each agent's [`Action`], and
//! spawns and supervises the `murmur-agent` processes. It follows "The exchange" of the
//! `murmur_protocol` crate doc exactly; [`run`] is the whole of it.
//!
//! Services the world creates (it is their creator, so these limits are the ones in force; an
//! agent should `open` them and may only ask for less):
//!
//! | service | pattern | limits |
//! |---|---|---|
//! | `agent/i/obs` | pub-sub `Observation` + event | 1 publisher, 4 subscribers, history 1, buffer ≤ 4 |
//! | `agent/i/action` | pub-sub `Action` | **1 publisher**, 4 subscribers, history 1, buffer ≤ 16 |
//! | `world/actions` | event | notifiers per [`murmur_protocol::ipc::config`] (2N+4), 2 listeners |
//! | `control` | pub-sub `Control` + event | 1 publisher, 2N+4 subscribers / listeners, history 1 |
//!
//! Every wait is a WaitSet wait of at most 50 ms, so that the stop flag (SIGINT/SIGTERM) and
//! the children's exits are seen at least that often; nothing busy-polls.

pub mod children;
pub mod config;
pub mod recording;
pub mod stats;
pub mod supervise;

pub use config::{BadInput, Kill, RunArgs, RunConfig};
pub use recording::{Frame, Recording};

use crate::episode::outcome;
use crate::sim::{Command, World};
use anyhow::{Context, Result, bail};
use children::AgentChild;
use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use mipc::IpcError;
use murmur_protocol::{
    Action, AgentStatus, Control, ControlKind, DT, Observation, PROTOCOL_VERSION, READY_TICK,
    RunId, TickMode, ipc as mipc,
};
use stats::{Cpu, Stats, Summary};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

type Svc = ipc::Service;

/// The longest any wait blocks: the stop flag and child exits are looked at this often.
const POLL: Duration = Duration::from_millis(50);
/// How often the nodes of hand-started (`--no-spawn`) agents are checked for liveness.
const NODE_CHECK: Duration = Duration::from_millis(250);
/// How long agents get to exit by themselves after `Control{Shutdown}`.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);
/// How long a run waits for the services of an earlier run with the same id to go away.
const STALE_WAIT: Duration = Duration::from_secs(5);

/// Why a run stopped early on request.
#[derive(Debug, thiserror::Error)]
#[error("interrupted (SIGINT/SIGTERM): the agents were shut down and nothing was written")]
pub struct Interrupted;

/// What a finished run produced.
#[derive(Debug)]
pub struct RunOutcome {
    pub summary: Summary,
    pub summary_path: PathBuf,
    pub recording_path: PathBuf,
}

type ObsPublisher = Publisher<Svc, Observation, ()>;
type ActionService = PubSubFactory<Svc, Action, ()>;
type ActionSubscriber = Subscriber<Svc, Action, ()>;
type ControlPublisher = Publisher<Svc, Control, ()>;

/// The world's ports of one swarm.
struct Ports {
    obs: Vec<ObsPublisher>,
    obs_wake: Vec<Notifier<Svc>>,
    action_services: Vec<ActionService>,
    actions: Vec<ActionSubscriber>,
    actions_ready: Listener<Svc>,
    control: ControlPublisher,
    control_wake: Notifier<Svc>,
}

/// A failed `create()` of one of the run's services. One that exists already was made by
/// agents started by hand (`--no-spawn`) before the world: they only open what it creates.
fn creating<E: mipc::CreateError>(what: String) -> impl FnOnce(E) -> anyhow::Error {
    move |e| match IpcError::creating(what, e) {
        e @ IpcError::AlreadyExists { .. } => anyhow::Error::new(e).context(
            "the world must create its services: with --no-spawn, start the agents only once \
             the world is waiting for them",
        ),
        e => e.into(),
    }
}

/// Creates the pub-sub service `sn` (called `name`) of payload `T` the way all of the world's
/// are made: one publisher (the world or the agent, never a stranger), the last sample kept for
/// a subscriber that comes late, and the oldest of a subscriber's `buffer` samples overwritten
/// rather than the publisher blocked.
fn pubsub<T: std::fmt::Debug + IceoryxSend + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    sn: &ServiceName,
    name: &str,
    subscribers: usize,
    buffer: usize,
) -> Result<PubSubFactory<Svc, T, ()>> {
    node.service_builder(sn)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(subscribers)
        .history_size(1)
        .subscriber_max_buffer_size(buffer)
        .enable_safe_overflow(true)
        .create()
        .map_err(creating(format!("creating {name}")))
}

/// A failed creation of a port on a service the world just created.
fn port<E: std::error::Error + Send + Sync + 'static>(what: String) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::new(what, e)
}

impl Ports {
    fn create(node: &Node<Svc>, run: &RunId, n: usize) -> Result<Self> {
        let mut obs = Vec::with_capacity(n);
        let mut obs_wake = Vec::with_capacity(n);
        let mut action_services = Vec::with_capacity(n);
        let mut actions = Vec::with_capacity(n);
        for i in 0..n as u32 {
            let (publisher, wake) = Self::observations(node, run, i)?;
            obs.push(publisher);
            obs_wake.push(wake);
            let (service, subscriber) = Self::actions(node, run, i)?;
            actions.push(subscriber);
            action_services.push(service);
        }
        let (actions_ready, control, control_wake) = Self::shared(node, run, mipc::max_nodes(n))?;
        Ok(Self {
            obs,
            obs_wake,
            action_services,
            actions,
            actions_ready,
            control,
            control_wake,
        })
    }

    /// Agent `i`'s observation publisher and the notifier that wakes it.
    fn observations(
        node: &Node<Svc>,
        run: &RunId,
        i: u32,
    ) -> Result<(ObsPublisher, Notifier<Svc>)> {
        let name = run.obs(i);
        let sn = mipc::service_name(&name).context("obs service name")?;
        let publisher = pubsub::<Observation>(node, &sn, &name, 4, 4)?
            .publisher_builder()
            .create()
            .map_err(port(format!("publisher on {name}")))?;
        let wake = node
            .service_builder(&sn)
            .event()
            .max_listeners(4)
            .create()
            .map_err(creating(format!("creating event {name}")))?
            .notifier_builder()
            .create()
            .map_err(port(format!("notifier on {name}")))?;
        Ok((publisher, wake))
    }

    /// Agent `i`'s action service (kept: it tells whose node publishes there) and the world's
    /// subscriber on it.
    fn actions(node: &Node<Svc>, run: &RunId, i: u32) -> Result<(ActionService, ActionSubscriber)> {
        let name = run.action(i);
        let sn = mipc::service_name(&name).context("action service name")?;
        let svc = pubsub::<Action>(node, &sn, &name, 4, 16)?;
        let subscriber = svc
            .subscriber_builder()
            .create()
            .map_err(port(format!("subscriber on {name}")))?;
        Ok((svc, subscriber))
    }

    /// The services of the whole swarm: the actions-ready listener, and the control publisher
    /// with its notifier, open to `max_nodes` nodes.
    fn shared(
        node: &Node<Svc>,
        run: &RunId,
        max_nodes: usize,
    ) -> Result<(Listener<Svc>, ControlPublisher, Notifier<Svc>)> {
        let name = run.actions_ready();
        let sn = mipc::service_name(&name).context("service name")?;
        let actions_ready = node
            .service_builder(&sn)
            .event()
            .max_notifiers(max_nodes)
            .max_listeners(2)
            .create()
            .map_err(creating(format!("creating event {name}")))?
            .listener_builder()
            .create()
            .map_err(port(format!("listener on {name}")))?;
        let name = run.control();
        let sn = mipc::service_name(&name).context("service name")?;
        let control = pubsub::<Control>(node, &sn, &name, max_nodes, 4)?
            .publisher_builder()
            .create()
            .map_err(port(format!("publisher on {name}")))?;
        let control_wake = node
            .service_builder(&sn)
            .event()
            .max_listeners(max_nodes)
            .max_notifiers(max_nodes)
            .create()
            .map_err(creating(format!("creating event {name}")))?
            .notifier_builder()
            .create()
            .map_err(port(format!("notifier on {name}")))?;
        Ok((actions_ready, control, control_wake))
    }

    /// Publishes `Control{Shutdown}` and wakes every agent.
    fn shutdown(&self, tick: u32) {
        let c = Control {
            version: PROTOCOL_VERSION,
            kind: ControlKind::Shutdown as u32,
            tick,
            ..Control::default()
        };
        if let Err(e) = self.control.send_copy(c) {
            eprintln!("murmur-world: publishing Control{{Shutdown}}: {e:?}");
        }
        let _ = self.control_wake.notify();
        // An agent blocks on its observation event, so that is where it is woken to read it.
        for w in &self.obs_wake {
            let _ = w.notify();
        }
    }

    /// Publishes `Control{PeersGone}` with every agent whose process is not live, so that the
    /// others stop asking them (a dead peer used to cost the whole lockstep deadline, 2 s, on
    /// every request of every tick). Sent before the tick's observations: an agent reads its
    /// control samples before its observation.
    fn announce_gone(&self, live: &[bool], tick: u32) -> Result<()> {
        let mut c = Control {
            version: PROTOCOL_VERSION,
            kind: ControlKind::PeersGone as u32,
            tick,
            ..Control::default()
        };
        for (i, _) in live.iter().enumerate().filter(|(_, l)| !**l) {
            c.set_gone(i as u32);
        }
        self.control
            .send_copy(c)
            .map_err(|e| IpcError::new("publishing Control{PeersGone}", e))?;
        let _ = self.control_wake.notify();
        Ok(())
    }

    /// The node of the one publisher on agent `i`'s action service.
    fn action_publisher_node(&self, i: usize) -> Option<UniqueNodeId> {
        let mut id = None;
        self.action_services[i]
            .dynamic_config()
            .list_publishers(|p| {
                id = Some(p.node_id);
                CallbackProgression::Stop
            });
        id
    }
}

/// Removes what dead iceoryx2 nodes (of any run: a crashed world, SIGKILLed agents) left
/// behind. Returns how many were removed.
pub fn remove_dead_nodes(cfg: &Config) -> usize {
    let mut removed = 0;
    let _ = Node::<Svc>::list(cfg, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// A service of one run and how many of the nodes attached to it are alive.
#[derive(Debug, Clone)]
pub struct RunService {
    pub name: String,
    pub pattern: MessagingPattern,
    pub alive_nodes: usize,
    pub other_nodes: usize,
}

/// The services that exist for run `run`.
pub fn services_of_run(cfg: &Config, run: &RunId) -> Vec<RunService> {
    let prefix = format!("murmur/{}/", run.as_str());
    let mut found = Vec::new();
    let _ = <Svc as iceoryx2::service::Service>::list(cfg, |details| {
        let name = details.static_details.name().as_str();
        if name.starts_with(&prefix) {
            let nodes = details
                .dynamic_details
                .as_ref()
                .map_or(&[][..], |d| &d.nodes[..]);
            let alive_nodes = nodes
                .iter()
                .filter(|n| matches!(n, NodeState::Alive(_)))
                .count();
            found.push(RunService {
                name: name.to_string(),
                pattern: match details
                    .static_details
                    .messaging_pattern()
                    .to_string()
                    .as_str()
                {
                    "Event" => MessagingPattern::Event,
                    "RequestResponse" => MessagingPattern::RequestResponse,
                    "Blackboard" => MessagingPattern::Blackboard,
                    _ => MessagingPattern::PublishSubscribe,
                },
                alive_nodes,
                other_nodes: nodes.len() - alive_nodes,
            });
        }
        CallbackProgression::Continue
    });
    found.sort_by(|a, b| a.name.cmp(&b.name));
    found
}

/// Cleans what an earlier run with this id left behind (architecture §7: a crashed run never blocks
/// the next one). Dead nodes are removed (another process may be removing them at the same
/// time, hence the waits); agents of an earlier world that are still shutting down get
/// [`STALE_WAIT`]; remnants without any live node are then removed by force. A live swarm
/// with the same id is an error.
fn clear_stale(node: &Node<Svc>, run: &RunId) -> Result<()> {
    let until = Instant::now() + STALE_WAIT;
    let mut orphans_since: Option<Instant> = None;
    loop {
        node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
        let left = services_of_run(node.config(), run);
        if left.is_empty() {
            return Ok(());
        }
        let alive: Vec<&RunService> = left.iter().filter(|s| s.alive_nodes > 0).collect();
        if alive.is_empty() {
            // Nothing alive uses them: wait a moment (a cleanup may be finishing), then force.
            let since = *orphans_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= Duration::from_secs(1) {
                for s in &left {
                    let name = mipc::service_name(&s.name)?;
                    // SAFETY: no live process is attached to the service (checked above).
                    let removed = unsafe { node.force_remove_service(&name, s.pattern) };
                    if let Err(e) = removed {
                        eprintln!("murmur-world: removing stale service {}: {e:?}", s.name);
                    }
                }
                orphans_since = None;
            }
        } else {
            orphans_since = None;
            if Instant::now() >= until {
                bail!(
                    "run id `{run}` is in use: {} service(s) of it have live processes attached \
                     (another swarm with this run id?), e.g. {} with {} live node(s)",
                    alive.len(),
                    alive[0].name,
                    alive[0].alive_nodes
                );
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Removes the services of this run that a process died while creating. iceoryx2 marks a
/// service's static config file finished by making it read-only; one a process died while
/// writing stays writable, iceoryx2 neither lists nor removes it (`force_remove_service` reads
/// it as absent), and every later `open_or_create` of that service fails with
/// `HangsInCreation`. Measured: a world SIGKILLed 0.3 s into spawning 32 agents left three
/// agents' message services so, and every later run with that id failed at start. Called after
/// [`clear_stale`] found nothing of this run alive and before anything of this run exists, so a
/// writable config of this run's names is a remnant. Returns how many were removed.
fn remove_half_made(cfg: &Config, run: &RunId) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::path::PathBuf::from(cfg.global.root_path().to_string())
        .join(cfg.global.service.directory.to_string());
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return 0;
    };
    let needle = format!("service_name = \"murmur/{}/", run.as_str());
    let suffix = format!("{}", cfg.global.service.static_config_storage_suffix);
    let mut removed = 0;
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        let unfinished = e
            .metadata()
            .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o200 != 0);
        if !unfinished || !name.ends_with(suffix.trim_start_matches('.')) {
            continue;
        }
        let ours = std::fs::read_to_string(&path).is_ok_and(|t| t.contains(&needle));
        if ours && std::fs::remove_file(&path).is_ok() {
            eprintln!(
                "murmur-world: removed the half-made service config {name} of an earlier run"
            );
            removed += 1;
        }
    }
    removed
}

/// The last lines of an agent's log, for error messages.
fn log_tail(path: &std::path::Path) -> String {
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
    mipc::quiet_logs();
    std::fs::create_dir_all(&cfg.out)
        .with_context(|| format!("creating output directory {}", cfg.out.display()))?;
    let icfg = mipc::config(cfg.agents);
    let node = mipc::node("murmur-world", &icfg)?;
    clear_stale(&node, &cfg.run_id)?;
    remove_half_made(node.config(), &cfg.run_id);
    let ports = Ports::create(&node, &cfg.run_id, cfg.agents)?;
    let mut kids: Vec<AgentChild> = Vec::new();
    let mut ex = Exchange {
        cfg,
        icfg: &icfg,
        ports: &ports,
        stop: &stop,
        stats: Stats::default(),
        live: vec![true; cfg.agents],
        died: 0,
        nodes: vec![None; cfg.agents],
        last_poll: Instant::now(),
        last_node_check: Instant::now(),
    };
    let result = ex.episode(&mut kids);
    let last_tick = result.as_ref().map_or(0, |(w, _)| w.tick);
    ports.shutdown(last_tick);
    children::stop_all(&mut kids, SHUTDOWN_GRACE);
    let Exchange { stats, died, .. } = ex;
    drop(ports);
    drop(node);
    remove_dead_nodes(&icfg);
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
            frames,
        },
    )?;
    Ok(RunOutcome {
        summary,
        summary_path,
        recording_path,
    })
}

/// The state of the exchange between the world and its agents.
struct Exchange<'a> {
    cfg: &'a RunConfig,
    icfg: &'a Config,
    ports: &'a Ports,
    stop: &'a AtomicBool,
    stats: Stats,
    /// Whether agent i's process is (as far as we know) alive.
    live: Vec<bool>,
    /// Agent processes that died before shutdown (killed ones included).
    died: u64,
    /// With `--no-spawn`: the node of each agent's action publisher, to see it die.
    nodes: Vec<Option<UniqueNodeId>>,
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

impl Exchange<'_> {
    fn check_stop(&self) -> Result<()> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(Interrupted.into());
        }
        Ok(())
    }

    /// Waits for a wake-up on `world/actions` or at most `timeout` (capped at [`POLL`]).
    fn wait(&self, ws: &WaitSet<Svc>, timeout: Duration) -> Result<()> {
        let listener = &self.ports.actions_ready;
        ws.wait_and_process_once_with_timeout(
            |_| {
                let _ = listener.try_wait(|_| {});
                CallbackProgression::Continue
            },
            timeout.min(POLL).max(Duration::from_millis(1)),
        )
        .map_err(|e| IpcError::new("waiting for actions", e))?;
        Ok(())
    }

    /// Drains every action subscriber; `f(agent, received)`.
    fn drain(&mut self, mut f: impl FnMut(&mut Self, usize, Received) -> Result<()>) -> Result<()> {
        for i in 0..self.cfg.agents {
            loop {
                let sample = self.ports.actions[i]
                    .receive()
                    .map_err(|e| IpcError::new(format!("receiving agent {i}'s action"), e))?;
                let Some(sample) = sample else { break };
                let a: Action = *sample;
                drop(sample);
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
        if self.cfg.agent_bin.is_some() {
            for c in kids.iter_mut() {
                if self.live[c.id] && !c.poll() {
                    dead.push(c.id);
                }
            }
        } else if self.last_node_check.elapsed() >= NODE_CHECK {
            // Hand-started agents: their nodes' liveness (a directory scan, hence rarer).
            self.last_node_check = Instant::now();
            for i in 0..self.cfg.agents {
                if self.live[i]
                    && let Some(id) = &self.nodes[i]
                    && !mipc::node_alive(self.icfg, *id)
                {
                    dead.push(i);
                }
            }
        }
        for &i in &dead {
            self.live[i] = false;
            self.died += 1;
        }
        dead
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
        for i in 0..self.cfg.agents {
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
    fn await_ready(&mut self, kids: &mut [AgentChild], ws: &WaitSet<Svc>) -> Result<()> {
        let n = self.cfg.agents;
        let mut ready = vec![false; n];
        let until = Instant::now() + self.cfg.ready_timeout;
        loop {
            self.drain(|ex, i, r| {
                match r {
                    Received::Ready(a) => {
                        ready[i] = true;
                        ex.stats.add_ready(&a);
                        if ex.cfg.agent_bin.is_none() {
                            ex.nodes[i] = ex.ports.action_publisher_node(i);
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
            if let Some(&i) = self.poll_agents(kids, false).first() {
                let c = kids.iter().find(|c| c.id == i);
                bail!(
                    "agent {i} {} before it was ready; {}",
                    c.map_or("died".into(), |c| c.describe_exit()),
                    c.map_or(String::new(), |c| log_tail(&c.log))
                );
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
            self.wait(ws, until - now)?;
        }
    }

    /// Publishes `Observation(t)` to every live agent and wakes it.
    fn publish(&mut self, world: &World) -> Result<()> {
        let positions: Vec<crate::Vec2> = world.agents.iter().map(|a| a.position).collect();
        for i in 0..self.cfg.agents {
            if !self.live[i] {
                continue;
            }
            let mut sample = self.ports.obs[i]
                .loan_uninit()
                .map_err(|e| IpcError::new(format!("loaning agent {i}'s observation"), e))?;
            // SAFETY: every field of Observation is a plain integer or float (the status is a
            // u32 on the wire), so the zeroed slot is a valid value that observe_into fills.
            let obs: &mut Observation = unsafe {
                let p = sample.payload_mut().as_mut_ptr();
                std::ptr::write_bytes(p, 0, 1);
                &mut *p
            };
            world.observe_into(i, &positions, obs);
            unsafe { sample.assume_init() }
                .send()
                .map_err(|e| IpcError::new(format!("publishing agent {i}'s observation"), e))?;
            self.stats.observations_published += 1;
        }
        // Wake everyone only once every observation is out: a woken agent may preempt the
        // world (2 cores, many agents), which would otherwise delay the later observations.
        for i in 0..self.cfg.agents {
            if self.live[i] {
                self.ports.obs_wake[i]
                    .notify()
                    .map_err(|e| IpcError::new(format!("waking agent {i}"), e))?;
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
        let ws = mipc::waitset()?;
        let _guard = ws
            .attach_notification(&self.ports.actions_ready)
            .map_err(|e| IpcError::new("attaching the actions listener", e))?;
        self.spawn(kids)?;
        self.await_ready(kids, &ws)?;

        let mut world = World::new(&self.cfg.scenario)
            .with_channel(crate::Channel::new(self.cfg.channel.clone(), self.cfg.seed));
        let mut frames = vec![Frame::of(&world)];
        let mut commands: Vec<Option<Command>> = vec![None; self.cfg.agents];
        let mut cycle_start = Instant::now();
        let mut announced_gone = 0;
        while !world.is_done() {
            self.start_tick(kids, &mut world, &mut announced_gone)?;
            let t = Instant::now();
            self.publish(&world)?;
            self.stats.publish_us.saturating_record(micros_since(t));
            let cycle_end = cycle_start + self.cfg.dt;
            let t = Instant::now();
            self.collect(kids, &ws, &mut world, cycle_end, &mut commands)?;
            self.stats.collect_us.saturating_record(micros_since(t));
            world.step(&commands);
            frames.push(Frame::of(&world));
            if self.cfg.mode == TickMode::Realtime {
                // The next cycle starts dt after this one (or now, after an overrun); until
                // then, late actions are counted and discarded.
                let next = cycle_end.max(Instant::now());
                self.idle_until(kids, &ws, &mut world, next)?;
                cycle_start = next;
            }
        }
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
            self.ports.announce_gone(&self.live, t)?;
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
        ws: &WaitSet<Svc>,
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
            if waiting.is_empty() {
                return Ok(());
            }
            self.check_stop()?;
            let now = Instant::now();
            let timeout = match self.cfg.mode {
                TickMode::Realtime => {
                    if now >= cycle_end {
                        self.stats.deadline_misses += waiting.len() as u64;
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
            self.wait(ws, timeout)?;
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
                    commands[i] = Some(Command {
                        speed: f64::from(a.speed),
                        turn: f64::from(a.turn),
                    });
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
        ws: &WaitSet<Svc>,
        world: &mut World,
        next: Instant,
    ) -> Result<()> {
        loop {
            self.drain_late()?;
            self.reap(kids, world, false);
            self.check_stop()?;
            let now = Instant::now();
            if now >= next || world.is_done() {
                return Ok(());
            }
            self.wait(ws, next - now)?;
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
        }
        self.live[i] = false;
        self.died += 1;
        world.mark_crashed(i);
    }
}

fn micros_since(t: Instant) -> u64 {
    u64::try_from(t.elapsed().as_micros()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_service_that_exists_already_says_how_to_start_agents_by_hand() {
        use iceoryx2::service::builder::event::EventCreateError;
        let e = creating("creating event x".into())(EventCreateError::AlreadyExists);
        assert_eq!(
            format!("{e:#}"),
            "the world must create its services: with --no-spawn, start the agents only once \
             the world is waiting for them: iceoryx2: creating event x: \
             EventCreateError::AlreadyExists"
        );
        assert!(matches!(
            e.downcast_ref::<IpcError>(),
            Some(IpcError::AlreadyExists { .. })
        ));
        let e = creating("creating event x".into())(EventCreateError::InternalFailure);
        assert_eq!(
            format!("{e:#}"),
            "iceoryx2: creating event x: EventCreateError::InternalFailure"
        );
    }

    #[test]
    fn only_unfinished_configs_of_this_run_are_removed() {
        let cfg = mipc::config(2);
        let dir = std::path::PathBuf::from(cfg.global.root_path().to_string())
            .join(cfg.global.service.directory.to_string());
        std::fs::create_dir_all(&dir).unwrap();
        let tag = format!("halfmade-{}", std::process::id());
        let run = RunId::new(&tag).unwrap();
        let other = format!("{tag}x");
        let write = |file: &str, service: &str, mode: u32| {
            let p = dir.join(file);
            std::fs::write(&p, format!("service_name = \"{service}\"\n")).unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            p
        };
        let half = write(
            &format!("iox2_{tag}-a.service"),
            &format!("murmur/{tag}/agent/0/msg"),
            0o600,
        );
        let done = write(
            &format!("iox2_{tag}-b.service"),
            &format!("murmur/{tag}/agent/1/msg"),
            0o400,
        );
        let theirs = write(
            &format!("iox2_{tag}-c.service"),
            &format!("murmur/{other}/agent/0/msg"),
            0o600,
        );
        assert_eq!(remove_half_made(&cfg, &run), 1);
        assert!(
            !half.exists(),
            "the unfinished config of this run is removed"
        );
        assert!(
            done.exists(),
            "a finished one is left to iceoryx2's own cleanup"
        );
        assert!(theirs.exists(), "another run's is not touched");
        for p in [done, theirs] {
            let _ = std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600));
            let _ = std::fs::remove_file(p);
        }
    }
}
