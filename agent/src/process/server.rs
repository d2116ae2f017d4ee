//! The agent's message server: a thread that blocks on its request event and answers every
//! request with the agent's newest message of an earlier tick (architecture §2), so serving never
//! waits for the agent's own inference. It answers every acceptable request: what the radio
//! loses or delays is the channel's verdict, which the requester enacts (architecture §13).

use super::sched::{SchedClass, SchedPolicy, raise_server_thread};
use super::transport::RequestServer;
use crate::comm::MessageBoard;
use anyhow::{Result, anyhow};
use murmur_protocol::{MsgReply, MsgRequest, PROTOCOL_VERSION, REPLY_EMPTY, REPLY_MESSAGE};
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

/// How far past this agent's newest observation a request's tick may be: an honest peer is
/// at most a tick or two ahead (lockstep: one; realtime: a late agent), so ten is a second of
/// slack at 10 Hz and anything further is made up.
pub const MAX_TICKS_AHEAD: u32 = 10;

/// Each requester's last answered tick: an honest peer asks this agent at most once per
/// tick, in increasing ticks, so a second request of the same or an older tick, or one too far
/// ahead, is refused before it costs a reply. That bounds what one peer (an authenticated but
/// misbehaving one over Zenoh) can make this agent send to one reply per tick, whatever it
/// sends.
#[derive(Debug, Default)]
pub struct RequestRate {
    last: Vec<Option<u32>>,
}

impl RequestRate {
    pub fn new(agents: usize) -> Self {
        Self {
            last: vec![None; agents],
        }
    }

    /// Whether `req` (acceptable) may be answered now that this agent's newest observed tick
    /// is `now`; records it when it may.
    pub fn admit(&mut self, req: &MsgRequest, now: u32) -> bool {
        let Some(last) = self.last.get_mut(req.requester as usize) else {
            return false;
        };
        let fresh = last.is_none_or(|t| req.tick > t);
        if fresh && req.tick <= now.saturating_add(MAX_TICKS_AHEAD) {
            *last = Some(req.tick);
            true
        } else {
            false
        }
    }
}

#[derive(Clone)]
pub struct ServerConfig {
    pub id: u32,
    pub agents: usize,
    /// This agent's messages (agent index 0 of a one-agent board).
    pub slots: Arc<Mutex<MessageBoard>>,
    pub stats: Arc<ServerStats>,
    pub stop: Arc<AtomicBool>,
    /// How to schedule the server thread (see [`super::sched`]).
    pub sched: SchedPolicy,
    /// This agent's newest observed tick (the decision loop sets it), for [`RequestRate`].
    pub tick: Arc<AtomicU32>,
    pub rate: Arc<Mutex<RequestRate>>,
}

/// Starts the server thread, which opens its ports with `open` (in the thread: iceoryx2 ports
/// stay on the thread that made them); returns once they are up (or with why they are not),
/// with the scheduling class the thread got.
pub fn spawn<S: RequestServer>(
    c: ServerConfig,
    open: impl FnOnce() -> Result<S> + Send + 'static,
) -> Result<(JoinHandle<()>, SchedClass)> {
    let (ready_tx, ready_rx) = mpsc::channel::<Result<SchedClass, String>>();
    let handle = std::thread::Builder::new()
        .name(format!("msg-server-{}", c.id))
        .spawn(move || {
            if let Err(e) = serve(&c, open, &ready_tx) {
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

/// The reply to an acceptable request: this agent's newest message of a tick before the
/// request's, or "empty" when it has none yet.
pub fn answer(c: &ServerConfig, req: &MsgRequest) -> Option<MsgReply> {
    let now = c.tick.load(Ordering::Relaxed);
    let admitted =
        acceptable(req, c.id, c.agents) && c.rate.lock().is_ok_and(|mut r| r.admit(req, now));
    if !admitted {
        c.stats.refused.fetch_add(1, Ordering::Relaxed);
        return None;
    }
    let served = c.slots.lock().ok().and_then(|b| b.serve(0, req.tick));
    Some(match served {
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
    })
}

impl ServerConfig {
    /// Counts `n` replies sent (for the next action's `replies_served`).
    pub fn count_served(&self, n: usize) {
        self.stats
            .served
            .fetch_add(u32::try_from(n).unwrap_or(u32::MAX), Ordering::Relaxed);
    }
}

fn serve<S: RequestServer>(
    c: &ServerConfig,
    open: impl FnOnce() -> Result<S>,
    ready: &mpsc::Sender<Result<SchedClass, String>>,
) -> Result<()> {
    // First, so that even opening the ports runs in the class the requests will be served in.
    let class = raise_server_thread(c.sched);
    let mut server = open()?;
    let _ = ready.send(Ok(class));
    while !c.stop.load(Ordering::Relaxed) {
        // The timeout only bounds how late the stop flag is seen.
        let n = server.serve(Duration::from_millis(100), &mut |req| answer(c, req))?;
        c.count_served(n);
        let dropped = server.take_dropped();
        if dropped > 0 {
            c.stats.refused.fetch_add(
                u32::try_from(dropped).unwrap_or(u32::MAX),
                Ordering::Relaxed,
            );
        }
    }
    Ok(())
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

    #[test]
    fn a_peer_is_answered_once_per_tick_in_increasing_ticks_and_not_far_ahead() {
        let req = |requester, tick| MsgRequest {
            version: PROTOCOL_VERSION,
            requester,
            tick,
        };
        let mut r = RequestRate::new(4);
        assert!(r.admit(&req(1, 5), 5));
        assert!(!r.admit(&req(1, 5), 5), "twice in one tick");
        assert!(!r.admit(&req(1, 4), 5), "an older tick");
        assert!(r.admit(&req(2, 5), 5), "another requester has its own");
        assert!(r.admit(&req(1, 6), 5), "one ahead");
        assert!(r.admit(&req(1, 5 + MAX_TICKS_AHEAD), 5));
        assert!(!r.admit(&req(3, 6 + MAX_TICKS_AHEAD), 5), "too far ahead");
        assert!(!r.admit(&req(9, 1), 5), "out of range");
        // A flood of 100 000 requests from one peer with every trick earns it one reply a tick.
        let mut r = RequestRate::new(4);
        let admitted = (0..100_000u32)
            .filter(|k| r.admit(&req(3, k % 50), 20))
            .count();
        assert_eq!(admitted, 31);
    }
}
