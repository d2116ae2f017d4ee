//! The agent's message server: a thread that blocks on its request event and answers every
//! request with the agent's newest message of an earlier tick (architecture §2), so serving never
//! waits for the agent's own inference. It answers every acceptable request: what the radio
//! loses or delays is the channel's verdict, which the requester enacts (architecture §13).

use super::sched::{SchedClass, SchedPolicy, raise_server_thread};
use crate::comm::MessageBoard;
use anyhow::{Result, anyhow};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use murmur_protocol::ipc::{IpcError, config, node, service_name, waitset};
use murmur_protocol::{MsgReply, MsgRequest, PROTOCOL_VERSION, REPLY_EMPTY, REPLY_MESSAGE, RunId};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

/// Replies served and requests refused since the decision loop last looked.
#[derive(Debug, Default)]
pub struct ServerStats {
    served: AtomicU32,
    refused: AtomicU32,
}

impl ServerStats {
    /// Takes (and resets) the counters: (served, refused).
    pub fn take(&self) -> (u16, u16) {
        let take = |c: &AtomicU32| u16::try_from(c.swap(0, Ordering::Relaxed)).unwrap_or(u16::MAX);
        (take(&self.served), take(&self.refused))
    }
}

/// Whether a request may be answered: our protocol version, and a requester that is another
/// agent of this swarm. Anything else (a rogue or stale process of the same user) is refused
/// before it costs anything: in particular before a notifier is opened for its requester id,
/// which once let 7 000 made-up ids take 19 995 of 20 000 file descriptors.
pub fn acceptable(req: &MsgRequest, server: u32, agents: usize) -> bool {
    req.version == PROTOCOL_VERSION && req.requester != server && (req.requester as usize) < agents
}

pub struct ServerConfig {
    pub run: RunId,
    pub id: u32,
    pub agents: usize,
    /// This agent's messages (agent index 0 of a one-agent board).
    pub slots: Arc<Mutex<MessageBoard>>,
    pub stats: Arc<ServerStats>,
    pub stop: Arc<AtomicBool>,
    /// How to schedule the server thread (see [`super::sched`]).
    pub sched: SchedPolicy,
}

/// Starts the server thread; returns once its ports are up (or with why they are not), with
/// the scheduling class the thread got.
pub fn spawn(c: ServerConfig) -> Result<(JoinHandle<()>, SchedClass)> {
    let (ready_tx, ready_rx) = mpsc::channel::<Result<SchedClass, String>>();
    let handle = std::thread::Builder::new()
        .name(format!("msg-server-{}", c.id))
        .spawn(move || {
            if let Err(e) = serve(&c, &ready_tx) {
                // Startup errors went through the channel; later ones end the server only.
                let _ = ready_tx.send(Err(format!("{e:#}")));
                eprintln!("murmur-agent {}: message server stopped: {e:#}", c.id);
            }
        })?;
    match ready_rx.recv_timeout(Duration::from_secs(10)) {
        Ok(Ok(class)) => Ok((handle, class)),
        Ok(Err(e)) => Err(anyhow!("message server: {e}")),
        Err(_) => Err(anyhow!("message server did not start within 10 s")),
    }
}

fn serve(c: &ServerConfig, ready: &mpsc::Sender<Result<SchedClass, String>>) -> Result<()> {
    // First, so that even opening the ports runs in the class the requests will be served in.
    let class = raise_server_thread(c.sched);
    let cfg = config(c.agents);
    let node = node(&format!("agent-{}-server", c.id), &cfg)?;
    let name = service_name(&c.run.msg(c.id))?;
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
    let ws = waitset()?;
    let _guard = ws
        .attach_notification(&requests)
        .map_err(|e| IpcError::new("attaching requests", e))?;
    // Every possible requester's wake-up, opened before the first request: opened on a first
    // request instead, it delayed that reply by the open, and with 50 agents about 2 % of all
    // requests were first ones, enough to set the p99. A requester that cannot be opened now
    // (its process not up yet and the event not creatable) is opened on its first request.
    let mut wake_requester: HashMap<u32, Notifier<ipc::Service>> = HashMap::new();
    for r in (0..c.agents as u32).filter(|&r| r != c.id) {
        if let Ok(n) = open_wake(&node, &c.run, r) {
            wake_requester.insert(r, n);
        }
    }
    let _ = ready.send(Ok(class));
    while !c.stop.load(Ordering::Relaxed) {
        // The timeout only bounds how late the stop flag is seen.
        ws.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(100),
        )
        .map_err(|e| IpcError::new("waiting for requests", e))?;
        let _ = requests.try_wait(|_| {});
        while let Some(req) = server
            .receive()
            .map_err(|e| IpcError::new("receiving request", e))?
        {
            if !acceptable(&req, c.id, c.agents) {
                c.stats.refused.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            let (requester, tick) = (req.requester, req.tick);
            let served = c.slots.lock().ok().and_then(|b| b.serve(0, tick));
            let reply = match served {
                Some(r) => MsgReply {
                    version: PROTOCOL_VERSION,
                    sender: c.id,
                    tick: r.tick,
                    valid: REPLY_MESSAGE,
                    message: r.message,
                },
                None => MsgReply {
                    sender: c.id,
                    valid: REPLY_EMPTY,
                    ..MsgReply::default()
                },
            };
            if req.send_copy(reply).is_ok() {
                c.stats.served.fetch_add(1, Ordering::Relaxed);
            }
            drop(req);
            if !wake_requester.contains_key(&requester)
                && let Ok(n) = open_wake(&node, &c.run, requester)
            {
                wake_requester.insert(requester, n);
            }
            if let Some(n) = wake_requester.get(&requester) {
                let _ = n.notify();
            }
        }
    }
    Ok(())
}

fn open_wake(
    node: &Node<ipc::Service>,
    run: &RunId,
    requester: u32,
) -> Result<Notifier<ipc::Service>> {
    Ok(node
        .service_builder(&service_name(&run.replies(requester))?)
        .event()
        .open_or_create()
        .map_err(|e| IpcError::new(format!("opening replies event of agent {requester}"), e))?
        .notifier_builder()
        .create()
        .map_err(|e| IpcError::new(format!("notifier for agent {requester}"), e))?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_from_outside_the_swarm_are_refused() {
        let req = |version, requester| MsgRequest {
            version,
            requester,
            tick: 3,
        };
        assert!(acceptable(&req(PROTOCOL_VERSION, 1), 0, 4));
        assert!(!acceptable(&req(PROTOCOL_VERSION, 0), 0, 4), "self");
        assert!(!acceptable(&req(PROTOCOL_VERSION, 4), 0, 4), "out of range");
        assert!(!acceptable(&req(PROTOCOL_VERSION, u32::MAX), 0, 4));
        assert!(!acceptable(&req(PROTOCOL_VERSION + 1, 1), 0, 4), "version");
    }
}
