//! The agent's ports over iceoryx2 shared memory (one host; the default transport).
//!
//! Observations, actions and control are publish-subscribe services the world creates; the
//! request path is iceoryx2 request-response, with event services beside it because its
//! responses have no wake-up of their own (0.10). Nobody busy-polls: the agent blocks on its
//! observation event (the world also rings it for control samples) and, while it waits for
//! replies, on its replies event. In lockstep the decision thread serves its own message from
//! those waits (one `ppoll` over the events and the request event), with no server thread: a
//! 50-agent orca-intent lockstep circle makes 23 % fewer context switches that way, for 2-5 %
//! less CPU and 1-3 % less wall time (benches/results/2026-12-17-ports).

use super::server::{ServerConfig, answer};
use super::transport::{AgentPorts, RequestServer};
use anyhow::{Context, Result};
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use murmur_protocol::ipc::{
    IpcError, config, listener_timeout, node, node_alive, service_name, wait_result,
};
use murmur_protocol::{Action, Control, MsgReply, MsgRequest, Observation, RunId};
use std::collections::HashMap;
use std::time::{Duration, Instant};

type Svc = ipc::Service;
type PendingResponse =
    iceoryx2::pending_response::PendingResponse<Svc, MsgRequest, (), MsgReply, ()>;

fn ipc<E: std::error::Error + Clone + Send + Sync + 'static>(what: &str, e: &E) -> IpcError {
    IpcError::new(what, e.clone())
}

/// A peer's message service as seen by a requester: the client and the event that wakes the
/// peer's server.
struct Peer {
    client: Client<Svc, MsgRequest, (), MsgReply, ()>,
    wake: Notifier<Svc>,
}

/// One agent's iceoryx2 node and ports.
pub struct IoxPorts {
    run: RunId,
    /// The swarm's iceoryx2 configuration (for the world's liveness, without rebuilding it).
    cfg: iceoryx2::config::Config,
    node: Node<Svc>,
    obs_svc: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, Observation, ()>,
    obs: iceoryx2::port::subscriber::Subscriber<Svc, Observation, ()>,
    obs_event: Listener<Svc>,
    action: iceoryx2::port::publisher::Publisher<Svc, Action, ()>,
    world_wake: Notifier<Svc>,
    control: iceoryx2::port::subscriber::Subscriber<Svc, Control, ()>,
    control_event: Listener<Svc>,
    replies: Listener<Svc>,
    peers: HashMap<u32, Peer>,
    /// The world's node, once known (the publisher of our observations).
    world: Option<UniqueNodeId>,
    /// The message service, when the waits serve it ([`AgentPorts::serve_from_waits`]).
    inline: Option<(IoxServer, ServerConfig)>,
}

/// Blocks until one of `p` is readable or `timeout` passed, leaving in each `revents` whether
/// it is. An interrupted wait counts as a timeout (the callers loop on their own deadlines).
fn poll_readable(p: &mut [libc::pollfd], timeout: Duration) -> Result<()> {
    for x in p.iter_mut() {
        x.revents = 0;
    }
    let ts = libc::timespec {
        tv_sec: libc::time_t::try_from(timeout.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
    };
    // SAFETY: `p` is a valid array of `p.len()` pollfd; the signal mask is left alone.
    let n = unsafe {
        libc::ppoll(
            p.as_mut_ptr(),
            p.len() as libc::nfds_t,
            &ts,
            std::ptr::null(),
        )
    };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(anyhow::Error::new(e).context("ppoll on the agent's events"));
        }
    }
    Ok(())
}

/// A `pollfd` waiting for `fd` to become readable.
fn readable(fd: i32) -> libc::pollfd {
    libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    }
}

/// Waits until one of `own` (at most two listeners' descriptors) is readable or `timeout`
/// passed, answering the requests of `inline`'s server as they come.
fn wait_serving(
    inline: &mut (IoxServer, ServerConfig),
    own: &[i32],
    timeout: Duration,
) -> Result<()> {
    let (server, cfg) = inline;
    let n = own.len();
    // The listeners, then the request event; a negative descriptor is ignored by ppoll.
    let mut p = [readable(-1); 3];
    for (slot, &fd) in p.iter_mut().zip(own) {
        *slot = readable(fd);
    }
    p[n] = readable(fd_of(&server.requests));
    let p = &mut p[..=n];
    let deadline = Instant::now() + timeout;
    loop {
        poll_readable(p, deadline.saturating_duration_since(Instant::now()))?;
        if p[n].revents != 0 {
            let served = server.answer_pending(&mut |req| answer(cfg, req))?;
            cfg.count_served(served);
        }
        if p[..n].iter().any(|x| x.revents != 0) || Instant::now() >= deadline {
            return Ok(());
        }
    }
}

/// The descriptor a listener's notifications arrive on, for `ppoll`.
fn fd_of(l: &Listener<Svc>) -> i32 {
    // SAFETY: only used while `l` lives (the listener is a field of the struct that polls).
    unsafe { l.file_descriptor().native_handle() }
}

/// Opens a service the world owns, waiting for it to appear (an agent started by hand may come
/// up before the world). Creating it here instead would give it our limits, not the world's.
fn open_world_service<T, E: std::error::Error + Send + Sync + 'static>(
    wait: Duration,
    what: &str,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T> {
    let deadline = Instant::now() + wait;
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

impl IoxPorts {
    /// Opens agent `id`'s ports of run `run`, waiting at most `wait` for the world's services.
    pub fn open(run: &RunId, id: u32, agents: usize, wait: Duration) -> Result<IoxPorts> {
        let cfg = config(agents);
        let node = node(&format!("agent-{id}"), &cfg)?;
        let obs_name = service_name(&run.obs(id))?;
        let obs_svc = open_world_service(wait, "observation service", || {
            node.service_builder(&obs_name)
                .publish_subscribe::<Observation>()
                .open()
        })?;
        let obs = obs_svc
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("observation subscriber", &e))?;
        let obs_event = open_world_service(wait, "observation event", || {
            node.service_builder(&obs_name).event().open()
        })?
        .listener_builder()
        .create()
        .map_err(|e| ipc("observation listener", &e))?;
        let action_name = service_name(&run.action(id))?;
        let action = open_world_service(wait, "action service", || {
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
        let ready_name = service_name(&run.actions_ready())?;
        let world_wake = open_world_service(wait, "world/actions event", || {
            node.service_builder(&ready_name).event().open()
        })?
        .notifier_builder()
        .create()
        .map_err(|e| ipc("world/actions notifier", &e))?;
        let control_name = service_name(&run.control())?;
        let control = open_world_service(wait, "control service", || {
            node.service_builder(&control_name)
                .publish_subscribe::<Control>()
                .open()
        })?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc("control subscriber", &e))?;
        let control_event = open_world_service(wait, "control event", || {
            node.service_builder(&control_name).event().open()
        })?
        .listener_builder()
        .create()
        .map_err(|e| ipc("control listener", &e))?;
        // Replies wake us here; created before any request goes out.
        let replies = node
            .service_builder(&service_name(&run.replies(id))?)
            .event()
            .open_or_create()
            .map_err(|e| ipc("opening replies event", &e))?
            .listener_builder()
            .create()
            .map_err(|e| ipc("replies listener", &e))?;
        let mut p = IoxPorts {
            run: run.clone(),
            cfg,
            node,
            obs_svc,
            obs,
            obs_event,
            action,
            world_wake,
            control,
            control_event,
            replies,
            peers: HashMap::new(),
            world: None,
            inline: None,
        };
        p.world = p.publisher_of_observations();
        Ok(p)
    }

    /// The world is whoever publishes our observations.
    fn publisher_of_observations(&self) -> Option<UniqueNodeId> {
        let mut world = None;
        self.obs_svc.dynamic_config().list_publishers(|p| {
            world = Some(p.node_id);
            CallbackProgression::Stop
        });
        world
    }

    fn open_peer(&self, j: u32) -> Result<Peer> {
        let name = service_name(&self.run.msg(j))?;
        let client = self
            .node
            .service_builder(&name)
            .request_response::<MsgRequest, MsgReply>()
            .open_or_create()
            .map_err(|e| IpcError::new(format!("opening message service of agent {j}"), e))?
            .client_builder()
            .create()
            .map_err(|e| IpcError::new(format!("client for agent {j}"), e))?;
        let wake = self
            .node
            .service_builder(&name)
            .event()
            .open_or_create()
            .map_err(|e| IpcError::new(format!("opening request event of agent {j}"), e))?
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::new(format!("notifier for agent {j}"), e))?;
        Ok(Peer { client, wake })
    }
}

impl AgentPorts for IoxPorts {
    type Pending = PendingResponse;

    fn wait_world(&mut self, timeout: Duration) -> Result<bool> {
        let mut woken = false;
        if let Some(inline) = self.inline.as_mut() {
            let own = [fd_of(&self.obs_event), fd_of(&self.control_event)];
            wait_serving(inline, &own, timeout)?;
            self.obs_event
                .try_wait(|_| woken = true)
                .map_err(|e| ipc("draining observations", &e))?;
        } else {
            wait_result(
                self.obs_event
                    .timed_wait(|_| woken = true, listener_timeout(timeout)),
            )
            .map_err(|e| ipc("waiting for observations", &e))?;
        }
        let _ = self.control_event.try_wait(|_| woken = true);
        Ok(woken)
    }

    fn recv_control(&mut self) -> Result<Option<Control>> {
        Ok(self
            .control
            .receive()
            .map_err(|e| ipc("receiving control", &e))?
            .map(|s| *s))
    }

    fn recv_observation(&mut self) -> Result<Option<Observation>> {
        Ok(self
            .obs
            .receive()
            .map_err(|e| ipc("receiving observation", &e))?
            .map(|s| *s))
    }

    fn publish(&mut self, a: &Action) -> Result<()> {
        self.action
            .send_copy(*a)
            .map_err(|e| ipc("publishing action", &e))?;
        self.world_wake
            .notify()
            .map_err(|e| ipc("notifying world", &e))?;
        Ok(())
    }

    fn world_alive(&mut self) -> bool {
        if self.world.is_none() {
            self.world = self.publisher_of_observations();
        }
        self.world.is_some_and(|w| node_alive(&self.cfg, w))
    }

    fn open_peers(&mut self, peers: &[u32]) -> usize {
        let mut opened = 0;
        for &j in peers {
            if !self.peers.contains_key(&j)
                && let Ok(p) = self.open_peer(j)
            {
                self.peers.insert(j, p);
                opened += 1;
            }
        }
        opened
    }

    fn ask(&mut self, peer: u32, req: &MsgRequest) -> Result<Option<PendingResponse>> {
        if !self.peers.contains_key(&peer) {
            let p = self.open_peer(peer)?;
            self.peers.insert(peer, p);
        }
        let p = self.peers.get(&peer).context("peer just opened")?;
        match p.client.send_copy(*req) {
            Ok(pending) => {
                let _ = p.wake.notify();
                Ok(Some(pending))
            }
            // A peer whose service is full or gone.
            Err(_) => Ok(None),
        }
    }

    fn try_reply(&mut self, p: &mut PendingResponse) -> Result<Option<MsgReply>> {
        Ok(p.receive().ok().flatten().map(|r| *r))
    }

    fn wait_replies(&mut self, timeout: Duration) -> Result<()> {
        if let Some(inline) = self.inline.as_mut() {
            wait_serving(inline, &[fd_of(&self.replies)], timeout)?;
            self.replies
                .try_wait(|_| {})
                .map_err(|e| ipc("draining replies", &e))?;
        } else {
            wait_result(self.replies.timed_wait(|_| {}, listener_timeout(timeout)))
                .map_err(|e| ipc("waiting for replies", &e))?;
        }
        Ok(())
    }

    fn retain_peers(&mut self, keep: &mut dyn FnMut(u32) -> bool) -> usize {
        let before = self.peers.len();
        self.peers.retain(|&j, _| keep(j));
        before - self.peers.len()
    }

    fn serve_from_waits(&mut self, cfg: ServerConfig) -> Result<bool> {
        let server = IoxServer::open(&self.run, cfg.id, cfg.agents)?;
        self.inline = Some((server, cfg));
        Ok(true)
    }
}

/// An agent's message server over iceoryx2: the request-response server, the event its
/// requesters ring, and a notifier per requester to wake it when its reply is in.
pub struct IoxServer {
    run: RunId,
    id: u32,
    node: Node<Svc>,
    server: Server<Svc, MsgRequest, (), MsgReply, ()>,
    requests: Listener<Svc>,
    wake_requester: HashMap<u32, Notifier<Svc>>,
}

impl IoxServer {
    /// Agent `id`'s message service (created if it does not exist yet). Every possible
    /// requester's wake-up is opened now: opened on a first request instead, it delayed that
    /// reply by the open, and with 50 agents about 2 % of all requests were first ones, enough
    /// to set the p99. One that cannot be opened now is opened on its first request.
    pub fn open(run: &RunId, id: u32, agents: usize) -> Result<IoxServer> {
        let node = node(&format!("agent-{id}-server"), &config(agents))?;
        let name = service_name(&run.msg(id))?;
        let server = node
            .service_builder(&name)
            .request_response::<MsgRequest, MsgReply>()
            .open_or_create()
            .map_err(|e| IpcError::new("opening own message service", e))?
            .server_builder()
            .create()
            .map_err(|e| IpcError::new("message server", e))?;
        let requests = node
            .service_builder(&name)
            .event()
            .open_or_create()
            .map_err(|e| IpcError::new("opening own request event", e))?
            .listener_builder()
            .create()
            .map_err(|e| IpcError::new("request listener", e))?;
        let mut s = IoxServer {
            run: run.clone(),
            id,
            node,
            server,
            requests,
            wake_requester: HashMap::new(),
        };
        for r in (0..agents as u32).filter(|&r| r != id) {
            if let Ok(n) = s.open_wake(r) {
                s.wake_requester.insert(r, n);
            }
        }
        Ok(s)
    }

    fn open_wake(&self, requester: u32) -> Result<Notifier<Svc>> {
        Ok(self
            .node
            .service_builder(&service_name(&self.run.replies(requester))?)
            .event()
            .open_or_create()
            .map_err(|e| IpcError::new(format!("opening replies event of agent {requester}"), e))?
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::new(format!("notifier for agent {requester}"), e))?)
    }
}

impl RequestServer for IoxServer {
    fn serve(
        &mut self,
        timeout: Duration,
        answer: &mut dyn FnMut(&MsgRequest) -> Option<MsgReply>,
    ) -> Result<usize> {
        wait_result(self.requests.timed_wait(|_| {}, listener_timeout(timeout)))
            .map_err(|e| IpcError::new(format!("agent {}: waiting for requests", self.id), e))?;
        self.answer_received(answer)
    }
}

impl IoxServer {
    /// Answers the requests that have come, without waiting (the waits of a lockstep agent).
    fn answer_pending(
        &mut self,
        answer: &mut dyn FnMut(&MsgRequest) -> Option<MsgReply>,
    ) -> Result<usize> {
        self.requests
            .try_wait(|_| {})
            .map_err(|e| IpcError::new(format!("agent {}: draining requests", self.id), e))?;
        self.answer_received(answer)
    }

    fn answer_received(
        &mut self,
        answer: &mut dyn FnMut(&MsgRequest) -> Option<MsgReply>,
    ) -> Result<usize> {
        let mut served = 0;
        while let Some(req) = self
            .server
            .receive()
            .map_err(|e| IpcError::new("receiving request", e))?
        {
            let Some(reply) = answer(&req) else { continue };
            let requester = req.requester;
            if req.send_copy(reply).is_ok() {
                served += 1;
            }
            drop(req);
            if !self.wake_requester.contains_key(&requester)
                && let Ok(n) = self.open_wake(requester)
            {
                self.wake_requester.insert(requester, n);
            }
            if let Some(n) = self.wake_requester.get(&requester) {
                let _ = n.notify();
            }
        }
        Ok(served)
    }
}
