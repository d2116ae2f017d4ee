//! One agent as an OS process: it subscribes to its observation, decides with the library's
//! [`exchange`], serves its own message at any time (from a second thread in realtime; in
//! lockstep from its own waits, [`AgentPorts::serve_from_waits`]), asks its chosen peers for
//! theirs in parallel with a deadline, and publishes its action.
//!
//! The tick logic is written once over the transport seam of [`transport`] (iceoryx2 here,
//! [`iox`]). It never busy-polls: the decision loop blocks on its observation event (which the
//! world also rings for control samples), the fan-out on its replies event with the remaining
//! deadline, and the server on its request event. Whenever 250 ms pass without an observation it checks
//! that the world's node is alive and that its parent has not changed, and exits otherwise,
//! so a SIGKILLed world leaves no agents behind.

mod iox;
mod sched;
mod server;
pub mod transport;
mod zenoh;

use crate::comm::{Ask, MessageBoard, Settled, Tally, exchange, settle};
use crate::make_policy;
use crate::policy::{PolicyError, Reply};
use anyhow::{Result, anyhow, bail};
use murmur_protocol::ipc::quiet_logs;
use murmur_protocol::{
    Action, AgentStatus, CommMode, ControlKind, MAX_NEIGHBORS, MsgRequest, Observation,
    PROTOCOL_VERSION, PolicyKind, READY_TICK, REPLY_MESSAGE, RunId, SchedClass, SchedPolicy,
    TickMode, Transport,
};
use server::ServerStats;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use transport::{AgentPorts, RequestServer};

/// Most ticks an observation may run ahead of the agent's last one (100 s of a 0.1 s cycle).
const MAX_TICK_JUMP: u32 = 1000;

/// How long the decision loop waits for an observation before checking the world is alive.
const LIVENESS_CHECK: Duration = Duration::from_millis(250);

pub use murmur_protocol::agent_cli::AgentArgs;
use murmur_protocol::agent_cli::MAX_SPIN_US;

/// Lower bound of the comm deadline in lockstep: only a stalled or dead peer reaches it.
pub const LOCKSTEP_DEADLINE: Duration = Duration::from_secs(2);

/// The agent's policy did not load (its model, or the ONNX Runtime): bad input, exit 2. The
/// agent has said so to the world in its ready sample before returning this.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PolicyDidNotLoad(pub PolicyError);

/// The validated settings of one agent.
struct Settings {
    run: RunId,
    id: u32,
    agents: usize,
    kind: PolicyKind,
    model: Option<std::path::PathBuf>,
    comm: CommMode,
    mode: TickMode,
    /// How long the fan-out really waits (in lockstep at least [`LOCKSTEP_DEADLINE`]).
    deadline: Duration,
    /// `--comm-deadline-ms`, µs: the deadline a channel delay is settled against.
    nominal_deadline_us: u32,
    /// `--sched`; `Default` after the start-up probe where the reply wait cannot be boosted.
    sched: SchedPolicy,
    /// How long to poll for replies before blocking (0 = block at once).
    spin: Duration,
    /// `--port-idle-ticks`.
    port_idle_ticks: u32,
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
    if a.spin_us > MAX_SPIN_US {
        bail!("--spin-us = {}: must be in 0..={MAX_SPIN_US}", a.spin_us);
    }
    let deadline = Duration::from_millis(a.comm_deadline_ms);
    Ok(Settings {
        run,
        id: a.id,
        agents: a.agents,
        kind: a.policy,
        model: a.model.clone(),
        comm: a.comm,
        mode: a.mode,
        deadline: match a.mode {
            TickMode::Lockstep => deadline.max(LOCKSTEP_DEADLINE),
            TickMode::Realtime => deadline,
        },
        nominal_deadline_us: micros(deadline),
        sched: a.sched,
        spin: Duration::from_micros(a.spin_us),
        port_idle_ticks: a.port_idle_ticks,
    })
}

/// Runs the agent until the world says stop or is gone; returns why it stopped.
pub fn run(args: &AgentArgs) -> Result<&'static str> {
    let s = validate(args)?;
    let (run, id, agents) = (s.run.clone(), s.id, s.agents);
    quiet_logs();
    murmur_protocol::ipc::ensure_fd_limit(
        murmur_protocol::ipc::fds_needed_by_agent(s.agents),
        &format!("an agent of a {}-agent swarm", s.agents),
    )
    .map_err(anyhow::Error::msg)?;
    match args.transport {
        Transport::Iceoryx2 => run_over(s, |wait| iox::IoxPorts::open(&run, id, agents, wait), {
            let run = run.clone();
            move || iox::IoxServer::open(&run, id, agents)
        }),
        Transport::Zenoh => {
            // One session for the ports and the server (its queryable is declared from the
            // server thread). A refusal publishes through it too.
            let tls = zenoh_tls(args)?;
            let (ports, session) =
                zenoh::ZenohPorts::open(&run, id, &args.zenoh_connect, tls, WORLD_WAIT)?;
            let ports = std::cell::RefCell::new(Some(ports));
            run_over(
                s,
                move |_| {
                    ports
                        .borrow_mut()
                        .take()
                        .ok_or_else(|| anyhow!("the Zenoh ports were opened once already"))
                },
                move || zenoh::ZenohServer::open(&session, &run, id),
            )
        }
    }
}

/// This agent's TLS files (`--zenoh-tls DIR`: ca.pem and its own agent-ID.pem / .key), with
/// endpoints of the matching scheme: quic/ with them, tcp/ without.
fn zenoh_tls(args: &AgentArgs) -> Result<Option<murmur_protocol::zenoh_link::TlsFiles>> {
    use murmur_protocol::zenoh_link::{TlsFiles, agent_cert_name};
    let scheme = if args.zenoh_tls.is_some() {
        "quic/"
    } else {
        "tcp/"
    };
    if let Some(e) = args.zenoh_connect.iter().find(|e| !e.starts_with(scheme)) {
        bail!(
            "--zenoh-connect = {e}: expected {scheme}HOST:PORT ({})",
            if args.zenoh_tls.is_some() {
                "with --zenoh-tls every link is TLS 1.3 over QUIC"
            } else {
                "a quic/ endpoint needs --zenoh-tls DIR"
            }
        );
    }
    args.zenoh_tls
        .as_deref()
        .map(|dir| TlsFiles::in_dir(dir, &agent_cert_name(args.id)).map_err(anyhow::Error::msg))
        .transpose()
}

/// [`run`] over a transport: `open(wait)` opens the ports to the world and the peers
/// (waiting at most `wait` for the world), `open_server` the message service (on the server
/// thread).
fn run_over<P: AgentPorts, S: RequestServer>(
    mut s: Settings,
    open: impl Fn(Duration) -> Result<P>,
    open_server: impl FnOnce() -> Result<S> + Send + 'static,
) -> Result<&'static str> {
    // Loaded before anything is announced: a missing runtime or model, or one that breaks the
    // contract, is refused in the ready sample, naming what was expected, and the world ends
    // the run before its first tick.
    let policy = match make_policy(s.kind, s.id, s.model.as_deref()) {
        Ok(p) => p,
        Err(e) => {
            // Tell the world if there is one (a spawned agent's world always is); an agent
            // started by hand before its world just says it here.
            if let Ok(mut ports) = open(REFUSAL_WAIT) {
                ports.publish(&Action::ready_refused(s.id, &e.to_string()))?;
            }
            return Err(PolicyDidNotLoad(e).into());
        }
    };
    let mut ports = open(WORLD_WAIT)?;
    if !ports.world_alive() {
        bail!(
            "no world publishes this agent's observations (is the world running with this run id?)"
        );
    }

    // The message server runs beside the decision loop, answering at any time.
    let slots = Arc::new(Mutex::new(MessageBoard::new(1)));
    let stats = Arc::new(ServerStats::default());
    let stop = Arc::new(AtomicBool::new(false));
    let now = Arc::new(AtomicU32::new(0));
    let cfg = server::ServerConfig {
        id: s.id,
        agents: s.agents,
        slots: slots.clone(),
        stats: stats.clone(),
        stop: stop.clone(),
        sched: s.sched,
        tick: now.clone(),
        rate: Arc::new(Mutex::new(server::RequestRate::new(s.agents))),
    };
    // Lockstep, default scheduling: the decision thread answers requests from its own waits
    // where the transport can, with no server thread (fewer hand-offs per tick; nothing has a
    // deadline there). Realtime keeps the thread: a request must be answered while the agent
    // computes. So does `--sched realtime`, which asks for a server in a real-time class.
    let inline = s.mode == TickMode::Lockstep
        && s.sched == SchedPolicy::Default
        && ports.serve_from_waits(cfg.clone())?;
    let (server, server_sched) = if inline {
        (None, SchedClass::Normal)
    } else {
        let (handle, class) = server::spawn(cfg, open_server)?;
        (Some(handle), class)
    };
    // Whether the reply wait can be boosted is tried once, here: where it is not allowed,
    // every tick would otherwise repeat a failing system call on the request path.
    let boosted = sched::Boost::new(s.sched).raised();
    if !boosted {
        s.sched = SchedPolicy::Default;
    }
    // Realtime: every peer this agent may ask, opened now rather than on the first request to
    // it. A first request that opens ports pays for it on the request path, and at tick 0
    // every agent's first requests come at once: at 50-64 agents all of the orca-intent
    // deadline misses were at tick 0, with first requests timing out (0 of either since).
    // Lockstep has no deadline to miss, and there opening only the peers actually asked is
    // less work than opening all of them (50 agents: start-up 0.6 s, against 3 s for all).
    if s.mode == TickMode::Realtime && s.comm != CommMode::None && s.kind.communicates() {
        let peers: Vec<u32> = (0..s.agents as u32).filter(|&j| j != s.id).collect();
        ports.open_peers(&peers);
    }
    let mut ready = Action::new(READY_TICK, s.id, -1, 0.0, 0.0);
    ready.server_sched = server_sched as u16;
    ready.requester_sched = if boosted {
        SchedClass::Fifo as u16
    } else {
        SchedClass::Normal as u16
    };
    ports.publish(&ready)?;
    let mut agent = Agent {
        gone: vec![false; s.agents],
        peer_use: PeerUse::new(s.agents, s.port_idle_ticks),
        ports_closed: 0,
        s,
        policy,
        last_tick: None,
        refused_obs: 0,
        refused_total: 0,
        controls_refused: 0,
        slots,
        stats,
        now,
    };
    let parent = unsafe { libc::getppid() };
    let result = agent.run_ticks(&mut ports, parent);
    stop.store(true, Ordering::Relaxed);
    if let Some(server) = server {
        let _ = server.join();
    }
    result
}

/// The decision side of one agent between ticks.
struct Agent {
    s: Settings,
    policy: Box<dyn crate::Policy + Send>,
    /// Peers the world said are gone (Control{PeersGone}): never asked again.
    gone: Vec<bool>,
    /// When each peer was last asked, for closing idle ports.
    peer_use: PeerUse,
    /// Ports closed since the last action (reported in the next one).
    ports_closed: u16,
    last_tick: Option<u32>,
    /// Refused observations since the last action, and in all (for the log).
    refused_obs: u32,
    refused_total: u64,
    /// Control samples refused since the last action ([`Control::check`]).
    controls_refused: u16,
    /// This agent's messages, served by the server thread.
    slots: Arc<Mutex<MessageBoard>>,
    stats: Arc<ServerStats>,
    /// The newest observed tick, for the server's [`server::RequestRate`].
    now: Arc<AtomicU32>,
}

impl Agent {
    /// The decision loop: blocks on observations and control, decides, acts; checks that the
    /// world is alive (and our parent the same) whenever no observation came for
    /// [`LIVENESS_CHECK`].
    fn run_ticks<P: AgentPorts>(&mut self, ports: &mut P, parent: i32) -> Result<&'static str> {
        loop {
            let woken = ports.wait_world(LIVENESS_CHECK)?;
            if let Some(end) = self.read_control(ports)? {
                return end;
            }
            match self.next_observation(ports)? {
                Some(obs) => {
                    let action = self.decide(ports, &obs)?;
                    ports.publish(&action)?;
                    // Between ticks, off the request path: the next observation cannot come
                    // before the world has every action.
                    self.close_idle_ports(ports, obs.tick);
                }
                None if !woken && !self.world_is_there(ports, parent) => return Ok("world gone"),
                None => {}
            }
        }
    }

    /// Closes the ports to peers unasked for `--port-idle-ticks` (counted in the next action).
    fn close_idle_ports<P: AgentPorts>(&mut self, ports: &mut P, tick: u32) {
        if self.s.port_idle_ticks == 0 {
            return;
        }
        let uses = &self.peer_use;
        let closed = ports.retain_peers(&mut |j| uses.keep(j, tick));
        self.ports_closed = self
            .ports_closed
            .saturating_add(u16::try_from(closed).unwrap_or(u16::MAX));
    }

    /// The world is alive and our parent the same (a SIGKILLed world leaves no agents behind).
    fn world_is_there<P: AgentPorts>(&self, ports: &mut P, parent: i32) -> bool {
        ports.world_alive() && unsafe { libc::getppid() } == parent
    }

    /// Applies the world's control samples; `Some` when the agent must stop (and how).
    fn read_control<P: AgentPorts>(
        &mut self,
        ports: &mut P,
    ) -> Result<Option<Result<&'static str>>> {
        while let Some(c) = ports.recv_control()? {
            if c.version != PROTOCOL_VERSION {
                return Ok(Some(Err(anyhow!(
                    "control: protocol version {} from the world, this agent speaks {PROTOCOL_VERSION}",
                    c.version
                ))));
            }
            if let Err(e) = c.check(self.s.agents) {
                // Not from this run's world (a stale or forged sample): never obeyed.
                self.controls_refused = self.controls_refused.saturating_add(1);
                if self.controls_refused.is_power_of_two() {
                    eprintln!("murmur-agent {}: refused a control sample: {e}", self.s.id);
                }
                continue;
            }
            if c.kind == ControlKind::Shutdown as u32 {
                return Ok(Some(Ok("shutdown")));
            }
            if c.kind == ControlKind::Kill as u32 && c.is_gone(self.s.id) {
                // Fault injection: die as a SIGKILLed process would, with no goodbye.
                eprintln!(
                    "murmur-agent {}: killed by the world (--kill-agent)",
                    self.s.id
                );
                unsafe { libc::kill(libc::getpid(), libc::SIGKILL) };
            }
            if c.kind == ControlKind::PeersGone as u32 {
                for (j, g) in self.gone.iter_mut().enumerate() {
                    *g = c.is_gone(j as u32);
                }
                // Their ports are of no more use; dropping them frees the descriptors.
                ports.retain_peers(&mut |j| !c.is_gone(j));
            }
        }
        Ok(None)
    }

    /// The newest observation, if it is one to decide on: valid, for this agent, of a later
    /// tick than the last, and for an active robot. Refused ones are counted and dropped: a
    /// bad sample (another process on the same service) must neither end this agent nor be
    /// decided on.
    fn next_observation<P: AgentPorts>(&mut self, ports: &mut P) -> Result<Option<Observation>> {
        // Newest only: an older one would be a tick the world has moved past.
        let mut newest: Option<Observation> = None;
        while let Some(sample) = ports.recv_observation()? {
            newest = Some(sample);
        }
        let Some(obs) = newest else { return Ok(None) };
        // Near the current tick too: the world advances one tick at a time, and even a
        // stalled agent cannot miss this many, so a sample far ahead is garbage (kept, it would
        // make every later real observation look old).
        let jump = obs.tick.saturating_sub(self.last_tick.unwrap_or(0));
        let near = if jump > MAX_TICK_JUMP {
            Err(murmur_protocol::ObservationError::Tick(obs.tick))
        } else {
            Ok(())
        };
        if let Err(e) = obs.validate_for(self.s.id).and(near) {
            self.refused_obs += 1;
            self.refused_total += 1;
            if self.refused_total.is_power_of_two() {
                eprintln!(
                    "murmur-agent {}: refused an observation ({e}); {} so far",
                    self.s.id, self.refused_total
                );
            }
            return Ok(None);
        }
        // The server's clock follows the world also once this robot is done: an arrived robot
        // still answers its peers, and a frozen clock would refuse them as too far ahead.
        self.now.fetch_max(obs.tick, Ordering::Relaxed);
        if self.last_tick.is_some_and(|t| obs.tick <= t)
            || obs.status() != Some(AgentStatus::Active)
        {
            return Ok(None);
        }
        self.last_tick = Some(obs.tick);
        Ok(Some(obs))
    }

    /// One tick: plan, fetch the chosen peers' messages, act; the action with every counter.
    fn decide<P: AgentPorts>(&mut self, ports: &mut P, obs: &Observation) -> Result<Action> {
        let started = Instant::now();
        let mut waited = Duration::ZERO;
        let mut fetched = Fetched::default();
        let (s, gone, uses) = (&self.s, &self.gone, &mut self.peer_use);
        uses.started(obs.tick);
        let mut planned = None;
        let done = exchange(self.policy.as_mut(), obs, s.comm, |asks| {
            let t = Instant::now();
            planned = Some(t);
            let got = fetch(ports, s, gone, uses, asks, obs.tick, &mut fetched);
            waited = t.elapsed();
            got.unwrap_or_default()
        })?;
        if let Some(m) = done.message
            && let Ok(mut g) = self.slots.lock()
        {
            g.post(0, obs.tick, m);
        }
        let mut action = done.decision.to_action(obs);
        // Every chosen link in exactly one of answered / out of range / lost / late / gone /
        // timed out (nothing learnt) / over budget; the counters are the records counted.
        action.set_links(&fetched.tally.records(&done.links, done.requested));
        action.replies_invalid = fetched.invalid;
        action.ports_opened = fetched.opened;
        action.open_us = micros(fetched.open_time);
        action.ports_closed = std::mem::take(&mut self.ports_closed);
        let total = started.elapsed();
        // Port opening is its own figure, in neither planning nor the wait.
        let waited = waited.saturating_sub(fetched.open_time);
        action.comm_us = micros(waited);
        action.decision_us = micros(total.saturating_sub(waited));
        // Without requests the exchange never called fetch: planning and acting are not told
        // apart, and all of it counts as planning.
        let plan = planned.map_or(total, |t| t - started);
        action.plan_us = micros(plan);
        action.act_us = micros(
            total
                .saturating_sub(plan)
                .saturating_sub(waited)
                .saturating_sub(fetched.open_time),
        );
        let (served, refused) = self.stats.take();
        action.replies_served = served;
        action.requests_refused = refused;
        action.observations_refused = std::mem::take(&mut self.refused_obs);
        action.controls_refused = std::mem::take(&mut self.controls_refused);
        Ok(action)
    }
}

/// What became of this tick's requests (the rest timed out).
#[derive(Debug, Default)]
struct Fetched {
    /// Per peer: answered in time (with a message or, on the first tick, without, and its
    /// round trip), ended by the channel's verdict, or not sent because the peer is gone or
    /// its service refused the request. A sent request with no entry timed out.
    tally: Tally,
    /// A reply came but failed [`MsgReply::check`] (counted as timed out too).
    invalid: u16,
    /// Peers whose ports this tick's requests had to open first, and how long that took.
    opened: u16,
    open_time: Duration,
}

/// When each peer was last asked, so that the ports of peers gone quiet can be closed.
#[derive(Debug)]
struct PeerUse {
    last: Vec<Option<u32>>,
    /// The first tick this agent decided on: ports opened at start-up and never asked count
    /// as used then.
    first: Option<u32>,
    idle_ticks: u32,
}

impl PeerUse {
    fn new(agents: usize, idle_ticks: u32) -> Self {
        Self {
            last: vec![None; agents],
            first: None,
            idle_ticks,
        }
    }

    fn started(&mut self, tick: u32) {
        self.first.get_or_insert(tick);
    }

    fn asked(&mut self, peer: u32, tick: u32) {
        if let Some(t) = self.last.get_mut(peer as usize) {
            *t = Some(tick);
        }
    }

    /// Whether the ports to `peer` are worth keeping after tick `tick`: it was asked (or,
    /// never asked, the agent started) fewer than `idle_ticks` ticks ago; always with 0.
    fn keep(&self, peer: u32, tick: u32) -> bool {
        if self.idle_ticks == 0 {
            return true;
        }
        let used = self
            .last
            .get(peer as usize)
            .copied()
            .flatten()
            .or(self.first);
        used.is_some_and(|t| tick.saturating_sub(t) < self.idle_ticks)
    }
}

/// How long an agent waits for the world's services to exist.
const WORLD_WAIT: Duration = Duration::from_secs(20);
/// ... and, when its policy did not load, to tell the world so before it exits.
const REFUSAL_WAIT: Duration = Duration::from_secs(2);

fn micros(d: Duration) -> u32 {
    u32::try_from(d.as_micros()).unwrap_or(u32::MAX)
}

/// Asks every peer in `asks` for its message at once, then waits on the replies event until
/// all valid replies are in or the deadline passed. Late replies are discarded with their
/// pending responses.
///
/// The channel's verdicts are enacted here. In lockstep time is simulated: a request the
/// channel loses, or delays past the comm deadline, is not sent, and the others are answered
/// as fast as the transport goes ([`settle`], exactly as the in-process runner). In realtime
/// the requester lives with the verdict as on a real radio: a reply is held until the channel's
/// delay has passed since its request, and a lost or late one is waited for until the deadline.
#[allow(clippy::too_many_arguments)]
fn fetch<P: AgentPorts>(
    ports: &mut P,
    s: &Settings,
    gone: &[bool],
    uses: &mut PeerUse,
    asks: &[Ask],
    tick: u32,
    outcome: &mut Fetched,
) -> Result<Vec<Reply>> {
    let realtime = s.mode == TickMode::Realtime;
    // Realtime only: some request will never be answered in time, so the wait runs out.
    let mut wait_out = false;
    let mut to_send = Vec::with_capacity(asks.len());
    for ask in asks.iter().take(MAX_NEIGHBORS) {
        let j = ask.peer;
        if gone.get(j as usize).copied().unwrap_or(true) {
            // Gone, or an id outside the swarm: answered at once, as "gone".
            outcome.tally.gone(j);
            continue;
        }
        let verdict = settle(ask.link, s.nominal_deadline_us);
        if verdict != Settled::Answered {
            outcome.tally.settled(j, verdict, 0);
            wait_out |= realtime;
            continue;
        }
        uses.asked(j, tick);
        to_send.push(ask);
    }
    // Ports not open yet (a peer asked for the first time, or again after its ports were
    // closed as idle) are opened before the deadline starts: an open takes 1-2 ms, which
    // would otherwise time out a first request under load. Counted and timed in the action.
    let t = Instant::now();
    let peers: Vec<u32> = to_send.iter().map(|a| a.peer).collect();
    outcome.opened = u16::try_from(ports.open_peers(&peers)).unwrap_or(u16::MAX);
    outcome.open_time = t.elapsed();
    let deadline = Instant::now() + s.deadline;
    // Sending, the wait and reading the replies run in a real-time class where allowed (see
    // `sched`): the reply must not wait behind other agents' inference to be read.
    let _boost = sched::Boost::new(s.sched);
    let mut pending = Vec::with_capacity(to_send.len());
    for ask in to_send {
        let j = ask.peer;
        let sent = Instant::now();
        let due = if realtime {
            sent + Duration::from_micros(u64::from(ask.link.delay_us))
        } else {
            sent
        };
        let request = MsgRequest {
            version: PROTOCOL_VERSION,
            requester: s.id,
            tick,
        };
        match ports.ask(j, &request)? {
            Some(p) => pending.push(Some((j, p, sent, due))),
            // A peer whose service is full or gone counts as gone.
            None => outcome.tally.gone(j),
        }
    }
    let mut got = Vec::new();
    // Replies in before their channel delay passed: (due, sent, reply, valid).
    let mut held: Vec<(Instant, Instant, murmur_protocol::MsgReply, u32)> = Vec::new();
    let spin_until = Instant::now() + s.spin;
    let mut accept =
        |r: &murmur_protocol::MsgReply, valid: u32, sent: Instant, outcome: &mut Fetched| {
            let rtt = micros(sent.elapsed());
            outcome.tally.settled(r.sender, Settled::Answered, rtt);
            if valid == REPLY_MESSAGE {
                got.push(Reply {
                    sender: r.sender,
                    tick: r.tick,
                    message: r.message,
                });
            }
        };
    loop {
        let now = Instant::now();
        for slot in pending.iter_mut() {
            if let Some((j, p, sent, due)) = slot
                && let Some(r) = ports.try_reply(p)?
            {
                // Checked before anything is taken from it: a garbage reply counts as no
                // reply (timed out) and as invalid, and never reaches the policy.
                match r.check(*j, tick, s.kind.message_bound()) {
                    Ok(valid) if *due <= now => accept(&r, valid, *sent, outcome),
                    Ok(valid) => held.push((*due, *sent, r, valid)),
                    Err(_) => outcome.invalid += 1,
                }
                *slot = None;
            }
        }
        held.retain(|(due, sent, r, valid)| {
            let ready = *due <= now;
            if ready {
                accept(r, *valid, *sent, outcome);
            }
            !ready
        });
        if (pending.iter().all(Option::is_none) && held.is_empty() && !wait_out) || now >= deadline
        {
            break;
        }
        if now < spin_until {
            std::hint::spin_loop();
            continue;
        }
        let until = held.iter().map(|h| h.0).fold(deadline, Instant::min);
        ports.wait_replies(until.saturating_duration_since(now))?;
    }
    if !realtime {
        // In lockstep only a stalled or dead peer, or a transport that lost the request,
        // leaves one unanswered for this long: worth a line in the log.
        for (j, ..) in pending.iter().flatten() {
            eprintln!(
                "murmur-agent {}: no reply from agent {j} to the request of tick {tick} within {:.1} s",
                s.id,
                s.deadline.as_secs_f64()
            );
        }
    }
    // Still held at the deadline: the peer answered, and the channel's delay was under the
    // deadline (longer ones were settled late above and never sent), so the request was sent
    // or read too late: the host was too slow. They stay out of the tally and count as timed
    // out, as the action's counters define it. (Counted late before: under load a 6 ms delay
    // with a 30 ms deadline read as the channel's fault, 5 of 14 432 requests in CI.)
    Ok(got)
}

#[cfg(test)]
mod tests {
    use super::PeerUse;

    #[test]
    fn ports_close_after_idle_ticks_unasked() {
        let mut u = PeerUse::new(4, 3);
        // Before the first tick nothing counts as used.
        assert!(!u.keep(1, 0));
        u.started(10);
        u.started(11); // the first tick stays the first
        // Opened at start-up and never asked: used at the first tick.
        assert!(u.keep(1, 12));
        assert!(!u.keep(1, 13));
        u.asked(2, 20);
        assert!(u.keep(2, 20));
        assert!(u.keep(2, 22));
        assert!(!u.keep(2, 23));
        // An id outside the swarm is never asked; it counts from the first tick.
        u.asked(9, 20);
        assert!(!u.keep(9, 20));
        // 0 ticks: never close.
        let z = PeerUse::new(4, 0);
        assert!(z.keep(1, 1_000_000));
    }
}
