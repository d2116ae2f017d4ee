//! One agent as an OS process: it subscribes to its observation, decides with the library's
//! [`exchange`], serves its own message at any time from a second thread, asks its chosen peers
//! for theirs in parallel with a deadline, and publishes its action.
//!
//! It never busy-polls: the decision loop blocks on a WaitSet (observation and control
//! events), the fan-out waits on its `replies` event with the remaining deadline, and the
//! server blocks on its request event. Whenever 250 ms pass without an observation it checks
//! that the world's node is alive and that its parent has not changed, and exits otherwise,
//! so a SIGKILLed world leaves no agents behind.

mod server;

use crate::comm::MessageBoard;
use crate::comm::{CommMode, exchange};
use crate::policy::Reply;
use crate::{PolicyKind, make_policy};
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::client::Client;
use iceoryx2::prelude::*;
use murmur_protocol::ipc::{IpcError, config, node, node_alive, quiet_logs, service_name, waitset};
use murmur_protocol::{
    Action, AgentStatus, Control, ControlKind, MAX_NEIGHBORS, MsgReply, MsgRequest, Observation,
    PROTOCOL_VERSION, READY_TICK, REPLY_DROPPED, REPLY_MESSAGE, RunId,
};
use server::ServerStats;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most ticks an observation may run ahead of the agent's last one (100 s of a 0.1 s cycle).
const MAX_TICK_JUMP: u32 = 1000;

/// How long the decision loop waits for an observation before checking the world is alive.
const LIVENESS_CHECK: Duration = Duration::from_millis(250);

/// Command line of `murmur-agent` (the world passes these when it spawns an agent).
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "murmur-agent",
    version,
    about = "One murmur robot as its own process"
)]
pub struct AgentArgs {
    /// Run id of the swarm (all service names are scoped by it).
    #[arg(long)]
    pub run_id: String,
    /// This agent's id (0-based).
    #[arg(long)]
    pub id: u32,
    /// Number of agents in the swarm (sizes the iceoryx2 limits).
    #[arg(long)]
    pub agents: usize,
    /// Policy name (orca, orca-intent, go-straight, ga3c-cadrl, learned, teacher).
    #[arg(long)]
    pub policy: String,
    /// Model directory of `--policy learned` (encoder.onnx + actor.onnx); default: the
    /// shipped model under models/. Other policies ignore it.
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Whom to ask for messages: selective (the policy's choice), broadcast, none.
    #[arg(long, default_value = "selective")]
    pub comm: String,
    /// How long to wait for replies each tick, milliseconds.
    #[arg(long, default_value_t = 20)]
    pub comm_deadline_ms: u64,
    /// Fault injection: ignore this fraction of incoming requests (seeded, deterministic).
    #[arg(long, default_value_t = 0.0)]
    pub drop_replies: f64,
    /// Fault injection: delay every batch of replies by this many milliseconds.
    #[arg(long, default_value_t = 0)]
    pub reply_delay_ms: u64,
    /// Seed of the fault injection.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The world's tick mode. In lockstep every request is answered (a dropped one with a
    /// "dropped" marker) and the comm deadline is at least [`LOCKSTEP_DEADLINE`], so results do
    /// not depend on machine load; in realtime a dropped request is simply never answered.
    #[arg(long, default_value = "realtime", value_parser = ["lockstep", "realtime"])]
    pub mode: String,
}

/// Lower bound of the comm deadline in lockstep: only a stalled or dead peer reaches it.
pub const LOCKSTEP_DEADLINE: Duration = Duration::from_secs(2);

/// The validated settings of one agent.
struct Settings {
    run: RunId,
    id: u32,
    agents: usize,
    kind: PolicyKind,
    model: Option<std::path::PathBuf>,
    comm: CommMode,
    deadline: Duration,
}

fn validate(a: &AgentArgs) -> Result<Settings> {
    let run = RunId::new(&a.run_id).map_err(|e| anyhow!("--run-id: {e}"))?;
    if a.agents == 0 || a.agents > murmur_protocol::MAX_AGENTS {
        bail!(
            "--agents = {}: must be 1..={}",
            a.agents,
            murmur_protocol::MAX_AGENTS
        );
    }
    if a.id as usize >= a.agents {
        bail!("--id = {}: must be below --agents = {}", a.id, a.agents);
    }
    if !(0.0..=1.0).contains(&a.drop_replies) {
        bail!("--drop-replies = {}: must be in [0, 1]", a.drop_replies);
    }
    Ok(Settings {
        run,
        id: a.id,
        agents: a.agents,
        kind: a.policy.parse().map_err(|e| anyhow!("--policy: {e}"))?,
        model: a.model.clone(),
        comm: a.comm.parse().map_err(|e| anyhow!("--comm: {e}"))?,
        deadline: if a.mode == "lockstep" {
            Duration::from_millis(a.comm_deadline_ms).max(LOCKSTEP_DEADLINE)
        } else {
            Duration::from_millis(a.comm_deadline_ms)
        },
    })
}

type Svc = ipc::Service;

/// A peer's message service as seen by a requester: the client and the event that wakes the
/// peer's server.
struct Peer {
    client: Client<Svc, MsgRequest, (), MsgReply, ()>,
    wake: iceoryx2::port::notifier::Notifier<Svc>,
}

/// Runs the agent until the world says stop or is gone; returns why it stopped.
pub fn run(args: &AgentArgs) -> Result<&'static str> {
    let s = validate(args)?;
    // Loaded before anything is announced: a missing runtime or model, or one that breaks the
    // contract, fails here, naming what was expected, before the world counts this agent ready.
    let mut policy = make_policy(s.kind, s.id, s.model.as_deref())?;
    quiet_logs();
    murmur_protocol::ipc::ensure_fd_limit(
        murmur_protocol::ipc::fds_needed_by_agent(s.agents),
        &format!("an agent of a {}-agent swarm", s.agents),
    )
    .map_err(anyhow::Error::msg)?;
    let cfg = config(s.agents);
    let node = node(&format!("agent-{}", s.id), &cfg)?;
    fn ipc<E: std::error::Error + Clone + Send + Sync + 'static>(what: &str, e: &E) -> IpcError {
        IpcError::new(what, e.clone())
    }

    // Observation in, action out.
    let obs_name = service_name(&s.run.obs(s.id))?;
    let obs_svc = open_world_service("observation service", || {
        node.service_builder(&obs_name)
            .publish_subscribe::<Observation>()
            .open()
    })?;
    let obs_sub = obs_svc
        .subscriber_builder()
        .create()
        .map_err(|e| ipc("observation subscriber", &e))?;
    let obs_event = open_world_service("observation event", || {
        node.service_builder(&obs_name).event().open()
    })?
    .listener_builder()
    .create()
    .map_err(|e| ipc("observation listener", &e))?;
    let action_name = service_name(&s.run.action(s.id))?;
    let action_pub = open_world_service("action service", || {
        node.service_builder(&action_name)
            .publish_subscribe::<Action>()
            .open()
    })?
    .publisher_builder()
    .create()
    .map_err(|e| {
        ipc(
            "action publisher (is another process publishing for this agent?)",
            &e,
        )
    })?;
    let ready_name = service_name(&s.run.actions_ready())?;
    let world_wake = open_world_service("world/actions event", || {
        node.service_builder(&ready_name).event().open()
    })?
    .notifier_builder()
    .create()
    .map_err(|e| ipc("world/actions notifier", &e))?;
    let control_name = service_name(&s.run.control())?;
    let control_sub = open_world_service("control service", || {
        node.service_builder(&control_name)
            .publish_subscribe::<Control>()
            .open()
    })?
    .subscriber_builder()
    .create()
    .map_err(|e| ipc("control subscriber", &e))?;
    let control_event = open_world_service("control event", || {
        node.service_builder(&control_name).event().open()
    })?
    .listener_builder()
    .create()
    .map_err(|e| ipc("control listener", &e))?;
    // Replies wake us here; create it before any request goes out.
    let replies = node
        .service_builder(&service_name(&s.run.replies(s.id))?)
        .event()
        .open_or_create()
        .map_err(|e| ipc("opening replies event", &e))?
        .listener_builder()
        .create()
        .map_err(|e| ipc("replies listener", &e))?;

    // The world is whoever publishes our observations.
    let mut world = None;
    obs_svc.dynamic_config().list_publishers(|p| {
        world = Some(p.node_id);
        CallbackProgression::Stop
    });
    let world = world.context(
        "no world publishes this agent's observations (is the world running with this run id?)",
    )?;
    let parent = unsafe { libc::getppid() };

    // The message server runs beside the decision loop, answering at any time.
    let slots = Arc::new(Mutex::new(MessageBoard::new(1)));
    let stats = Arc::new(ServerStats::default());
    let stop = Arc::new(AtomicBool::new(false));
    let server = server::spawn(server::ServerConfig {
        run: s.run.clone(),
        id: s.id,
        agents: s.agents,
        drop_replies: args.drop_replies,
        lockstep: args.mode == "lockstep",
        reply_delay: Duration::from_millis(args.reply_delay_ms),
        seed: args.seed,
        slots: slots.clone(),
        stats: stats.clone(),
        stop: stop.clone(),
    })?;

    let ready = Action::new(READY_TICK, s.id, -1, 0.0, 0.0);
    action_pub
        .send_copy(ready)
        .map_err(|e| ipc("publishing ready", &e))?;
    world_wake
        .notify()
        .map_err(|e| ipc("notifying world", &e))?;

    let mut peers: HashMap<u32, Peer> = HashMap::new();
    let replies_ws = waitset()?;
    let _replies_guard = replies_ws
        .attach_notification(&replies)
        .map_err(|e| ipc("attaching replies", &e))?;
    let ws = waitset()?;
    let obs_guard = ws
        .attach_deadline(&obs_event, LIVENESS_CHECK)
        .map_err(|e| ipc("attaching observations", &e))?;
    let _control_guard = ws
        .attach_notification(&control_event)
        .map_err(|e| ipc("attaching control", &e))?;
    let mut last_tick: Option<u32> = None;
    // Peers the world said are gone (Control{PeersGone}): never asked again.
    let mut gone = vec![false; s.agents];
    // Refused observations since the last action, and in all (for the log).
    let (mut refused_obs, mut refused_total): (u32, u64) = (0, 0);
    let result = loop {
        let mut check_liveness = false;
        ws.wait_and_process_once_with_timeout(
            |id| {
                if id.has_missed_deadline(&obs_guard) {
                    check_liveness = true;
                }
                CallbackProgression::Continue
            },
            LIVENESS_CHECK,
        )
        .map_err(|e| ipc("waiting for observations", &e))?;
        let _ = obs_event.try_wait(|_| {});
        let _ = control_event.try_wait(|_| {});
        let mut shutdown = None;
        while let Some(c) = control_sub
            .receive()
            .map_err(|e| ipc("receiving control", &e))?
        {
            if c.version != PROTOCOL_VERSION {
                shutdown = Some(Err(anyhow!(
                    "control: protocol version {} from the world, this agent speaks {PROTOCOL_VERSION}",
                    c.version
                )));
                break;
            }
            if c.kind == ControlKind::Shutdown as u32 {
                shutdown = Some(Ok("shutdown"));
                break;
            }
            if c.kind == ControlKind::PeersGone as u32 {
                for (j, g) in gone.iter_mut().enumerate() {
                    *g = c.is_gone(j as u32);
                }
                // Their ports are of no more use; dropping them frees the descriptors.
                peers.retain(|&j, _| !c.is_gone(j));
            }
        }
        if let Some(r) = shutdown {
            break r;
        }
        // Newest observation only: an older one would be a tick the world has moved past.
        let mut newest: Option<Observation> = None;
        while let Some(sample) = obs_sub
            .receive()
            .map_err(|e| ipc("receiving observation", &e))?
        {
            newest = Some(*sample);
        }
        let Some(obs) = newest else {
            if check_liveness && (!node_alive(&cfg, world) || unsafe { libc::getppid() } != parent)
            {
                break Ok("world gone");
            }
            continue;
        };
        // Refused, counted and dropped: a bad sample (another process on the same service)
        // must neither end this agent nor be decided on.
        let jump = obs.tick.saturating_sub(last_tick.unwrap_or(0));
        // Near the current tick too: the world advances one tick at a time, and even a
        // stalled agent cannot miss this many, so a sample far ahead is garbage (kept, it would
        // make every later real observation look old).
        let near = if jump > MAX_TICK_JUMP {
            Err(murmur_protocol::ObservationError::Tick(obs.tick))
        } else {
            Ok(())
        };
        let checked = obs.validate_for(s.id).and(near);
        if let Err(e) = checked {
            refused_obs += 1;
            refused_total += 1;
            if refused_total.is_power_of_two() {
                eprintln!(
                    "murmur-agent {}: refused an observation ({e}); {refused_total} so far",
                    s.id
                );
            }
            continue;
        }
        if last_tick.is_some_and(|t| obs.tick <= t) || obs.status() != Some(AgentStatus::Active) {
            continue;
        }
        last_tick = Some(obs.tick);
        let started = Instant::now();
        let mut waited = Duration::ZERO;
        let mut rtts: Vec<u32> = Vec::new();
        let mut fetched = Fetched::default();
        let done = exchange(policy.as_mut(), &obs, s.comm, |links| {
            let t = Instant::now();
            let got = fetch(
                &node,
                &s,
                &mut peers,
                &gone,
                &replies_ws,
                &replies,
                links,
                obs.tick,
                &mut rtts,
                &mut fetched,
            );
            waited = t.elapsed();
            got.unwrap_or_default()
        })?;
        if let Some(m) = done.message
            && let Ok(mut g) = slots.lock()
        {
            g.post(0, obs.tick, m);
        }
        let mut action = done.decision.to_action(&obs);
        // Every request in exactly one of answered / dropped / gone / timed out.
        action.requests_answered = fetched.answered;
        action.requests_dropped = fetched.dropped;
        action.requests_gone = fetched.gone;
        action.replies_invalid = fetched.invalid;
        action.requests_timed_out = done
            .requested
            .saturating_sub(fetched.answered + fetched.dropped + fetched.gone);
        for (slot, rtt) in action.rtt_us.iter_mut().zip(&rtts) {
            *slot = *rtt;
        }
        let total = started.elapsed();
        action.comm_us = micros(waited);
        action.decision_us = micros(total.saturating_sub(waited));
        let (served, dropped, refused) = stats.take();
        action.replies_served = served;
        action.replies_dropped = dropped;
        action.requests_refused = refused;
        action.observations_refused = std::mem::take(&mut refused_obs);
        action_pub
            .send_copy(action)
            .map_err(|e| ipc("publishing action", &e))?;
        world_wake
            .notify()
            .map_err(|e| ipc("notifying world", &e))?;
    };
    stop.store(true, Ordering::Relaxed);
    let _ = server.join();
    result
}

/// What became of this tick's requests (the rest timed out).
#[derive(Debug, Default)]
struct Fetched {
    /// A reply came back in time (with a message or, on the first tick, without).
    answered: u16,
    /// The lockstep "dropped" marker came back.
    dropped: u16,
    /// Not sent: the peer is gone, or its service refused the request.
    gone: u16,
    /// A reply came but failed [`MsgReply::check`] (counted as timed out too).
    invalid: u16,
}

/// Opens a service the world owns, waiting for it to appear (an agent started by hand may come
/// up before the world). Creating it here instead would give it our limits, not the world's.
fn open_world_service<T, E: std::error::Error + Send + Sync + 'static>(
    what: &str,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T> {
    let deadline = Instant::now() + WORLD_WAIT;
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) if Instant::now() >= deadline => {
                return Err(IpcError::new(
                    format!("opening {what} (is the world running with this run id?)"),
                    e,
                )
                .into());
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// How long an agent waits for the world's services to exist.
const WORLD_WAIT: Duration = Duration::from_secs(20);

fn micros(d: Duration) -> u32 {
    u32::try_from(d.as_micros()).unwrap_or(u32::MAX)
}

/// Asks every peer in `links` for its message at once, then waits on the replies event until
/// all valid replies are in or the deadline passed. Late replies are discarded with their
/// pending responses.
#[allow(clippy::too_many_arguments)]
fn fetch(
    node: &Node<Svc>,
    s: &Settings,
    peers: &mut HashMap<u32, Peer>,
    gone: &[bool],
    ws: &WaitSet<Svc>,
    wake: &iceoryx2::port::listener::Listener<Svc>,
    links: &[u32],
    tick: u32,
    rtts: &mut Vec<u32>,
    outcome: &mut Fetched,
) -> Result<Vec<Reply>> {
    let deadline = Instant::now() + s.deadline;
    let mut pending = Vec::with_capacity(links.len());
    for &j in links.iter().take(MAX_NEIGHBORS) {
        if gone.get(j as usize).copied().unwrap_or(true) {
            // Gone, or an id outside the swarm: answered at once, as "gone".
            outcome.gone += 1;
            continue;
        }
        let peer = match peers.entry(j) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => e.insert(open_peer(node, s, j)?),
        };
        let sent = Instant::now();
        let request = MsgRequest {
            version: PROTOCOL_VERSION,
            requester: s.id,
            tick,
        };
        match peer.client.send_copy(request) {
            Ok(p) => {
                let _ = peer.wake.notify();
                pending.push(Some((j, p, sent)));
            }
            // A peer whose service is full or gone counts as gone.
            Err(_) => outcome.gone += 1,
        }
    }
    let mut got = Vec::new();
    loop {
        for slot in pending.iter_mut() {
            if let Some((j, p, sent)) = slot
                && let Ok(Some(r)) = p.receive()
            {
                // Checked before anything is taken from it: a garbage reply counts as no
                // reply (timed out) and as invalid, and never reaches the policy.
                match r.check(*j, tick) {
                    Ok(REPLY_DROPPED) => outcome.dropped += 1,
                    Ok(valid) => {
                        rtts.push(micros(sent.elapsed()));
                        outcome.answered += 1;
                        if valid == REPLY_MESSAGE {
                            got.push(Reply {
                                sender: r.sender,
                                tick: r.tick,
                                message: r.message,
                            });
                        }
                    }
                    Err(_) => outcome.invalid += 1,
                }
                *slot = None;
            }
        }
        let now = Instant::now();
        if pending.iter().all(Option::is_none) || now >= deadline {
            break;
        }
        ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, deadline - now)
            .map_err(|e| IpcError::new("waiting for replies", e))?;
        let _ = wake.try_wait(|_| {});
    }
    Ok(got)
}

fn open_peer(node: &Node<Svc>, s: &Settings, j: u32) -> Result<Peer> {
    let name = service_name(&s.run.msg(j))?;
    let client = node
        .service_builder(&name)
        .request_response::<MsgRequest, MsgReply>()
        .open_or_create()
        .map_err(|e| IpcError::new(format!("opening message service of agent {j}"), e))?
        .client_builder()
        .create()
        .map_err(|e| IpcError::new(format!("client for agent {j}"), e))?;
    let wake = node
        .service_builder(&name)
        .event()
        .open_or_create()
        .map_err(|e| IpcError::new(format!("opening request event of agent {j}"), e))?
        .notifier_builder()
        .create()
        .map_err(|e| IpcError::new(format!("notifier for agent {j}"), e))?;
    Ok(Peer { client, wake })
}
