//! The agent's ports over Zenoh (between hosts; `--transport zenoh`, architecture §14).
//!
//! The agent is a Zenoh client of the world's router. Its observation and the control key are
//! subscriptions whose callbacks feed one channel, so one blocking receive waits for either
//! (as the iceoryx2 agent blocks on one event); its action is a publication; its requests are
//! session queries on `murmur/R/agent/J/msg/I` (the peer J's key with this agent I as the
//! requester, which the world's access control lets only I use), whose replies arrive
//! through one channel too. Its message server is a queryable on `murmur/R/agent/I/msg/*`,
//! read by the server thread. The payloads are the `#[repr(C)]` bytes of the iceoryx2
//! samples. Every queue is bounded and drops when full: a flood must cost memory nowhere.

use super::transport::{AgentPorts, RequestServer};
use anyhow::{Result, anyhow, bail};
use murmur_protocol::zenoh_link::zenoh::Session;
use murmur_protocol::zenoh_link::zenoh::Wait;
use murmur_protocol::zenoh_link::zenoh::key_expr::KeyExpr;
use murmur_protocol::zenoh_link::zenoh::liveliness::LivelinessToken;
use murmur_protocol::zenoh_link::zenoh::pubsub::{Publisher, Subscriber};
use murmur_protocol::zenoh_link::zenoh::qos::CongestionControl;
use murmur_protocol::zenoh_link::zenoh::query::{ConsolidationMode, Query, QueryTarget, Queryable};
use murmur_protocol::zenoh_link::zenoh::sample::SampleKind;
use murmur_protocol::zenoh_link::{Role, TlsFiles, ZenohError, agent_token, open, world_token};
use murmur_protocol::{
    Action, Control, MsgReply, MsgRequest, Observation, RunId, from_bytes, from_bytes_or_refused,
    to_bytes,
};
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

/// What the world sent, in the order it came.
enum Inbound {
    Observation(Vec<u8>),
    Control(Vec<u8>),
}

fn z(what: &str) -> impl FnOnce(murmur_protocol::zenoh_link::zenoh::Error) -> anyhow::Error + '_ {
    move |e| ZenohError::new(what, e).into()
}

/// Samples from the world held before the newest are dropped.
const INBOX: usize = 256;

/// One agent's Zenoh session and ports.
pub struct ZenohPorts {
    session: Session,
    run: RunId,
    id: u32,
    inbox: mpsc::Receiver<Inbound>,
    observations: VecDeque<Vec<u8>>,
    controls: VecDeque<Vec<u8>>,
    _obs: Subscriber<()>,
    _control: Subscriber<()>,
    action: Publisher<'static>,
    _token: LivelinessToken,
    world: Arc<AtomicBool>,
    _world_watch: Subscriber<()>,
    /// Each asked peer's query key in this agent's name (not a declared querier; see
    /// [`ZenohPorts::querier`]).
    queriers: HashMap<u32, KeyExpr<'static>>,
    replies_tx: mpsc::Sender<(u64, Vec<u8>)>,
    replies: mpsc::Receiver<(u64, Vec<u8>)>,
    arrived: HashMap<u64, Vec<u8>>,
    next_request: u64,
}

impl ZenohPorts {
    /// Connects agent `id` of run `run` to the world at `connect` (presenting its certificate
    /// with `tls`), waiting at most `wait` for the world to be there.
    pub fn open(
        run: &RunId,
        id: u32,
        connect: &[String],
        tls: Option<TlsFiles>,
        wait: Duration,
    ) -> Result<(ZenohPorts, Session)> {
        if connect.is_empty() {
            bail!("--transport zenoh needs --zenoh-connect ENDPOINT (the world's --zenoh-listen)");
        }
        let until = Instant::now() + wait;
        let session = open(
            &Role::Client {
                connect: connect.to_vec(),
                tls,
            },
            wait,
        )?;
        let world = Arc::new(AtomicBool::new(false));
        let w = world.clone();
        let world_watch = session
            .liveliness()
            .declare_subscriber(world_token(run))
            .history(true)
            .callback(move |s| w.store(s.kind() == SampleKind::Put, Ordering::SeqCst))
            .wait()
            .map_err(z("watching the world's liveliness"))?;
        // Bounded: the world sends one observation a tick and the rare control sample, so a
        // full queue is a flood, whose newest samples are dropped rather than kept in memory.
        let (tx, inbox) = mpsc::sync_channel(INBOX);
        let t = tx.clone();
        let obs = session
            .declare_subscriber(run.obs(id))
            .callback(move |s| {
                let _ = t.try_send(Inbound::Observation(s.payload().to_bytes().into_owned()));
            })
            .wait()
            .map_err(z("subscribing to the observations"))?;
        let control = session
            .declare_subscriber(run.control())
            .callback(move |s| {
                let _ = tx.try_send(Inbound::Control(s.payload().to_bytes().into_owned()));
            })
            .wait()
            .map_err(z("subscribing to control"))?;
        let action = session
            .declare_publisher(run.action(id))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(z("declaring the action publisher"))?;
        let token = session
            .liveliness()
            .declare_token(agent_token(run, id))
            .wait()
            .map_err(z("declaring this agent's liveliness"))?;
        while !world.load(Ordering::SeqCst) {
            if Instant::now() >= until {
                bail!(
                    "no world of run `{run}` at {} within {:.0} s (is it running with \
                     --transport zenoh and this run id?)",
                    connect.join(", "),
                    wait.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let (replies_tx, replies) = mpsc::channel();
        Ok((
            ZenohPorts {
                session: session.clone(),
                run: run.clone(),
                id,
                inbox,
                observations: VecDeque::new(),
                controls: VecDeque::new(),
                _obs: obs,
                _control: control,
                action,
                _token: token,
                world,
                _world_watch: world_watch,
                queriers: HashMap::new(),
                replies_tx,
                replies,
                arrived: HashMap::new(),
                next_request: 0,
            },
            session,
        ))
    }

    fn stash(&mut self, m: Inbound) {
        match m {
            Inbound::Observation(b) => self.observations.push_back(b),
            Inbound::Control(b) => self.controls.push_back(b),
        }
    }

    fn drain_inbox(&mut self) {
        while let Ok(m) = self.inbox.try_recv() {
            self.stash(m);
        }
    }

    fn drain_replies(&mut self) {
        while let Ok((seq, b)) = self.replies.try_recv() {
            self.arrived.insert(seq, b);
        }
    }

    /// `peer`'s query key in this agent's name, made on first use. Plain session queries,
    /// not a declared `Querier`: a querier's first query can overtake the declaration it
    /// refers to (QUIC carries each priority on its own stream), and the router drops it; in
    /// lockstep over QUIC 1-5 of 268 first requests then waited out the 2 s deadline. A full
    /// key costs some 30 bytes a request.
    fn querier(&mut self, peer: u32) -> Result<()> {
        if !self.queriers.contains_key(&peer) {
            let k = KeyExpr::try_from(self.run.msg_query(peer, self.id))
                .map_err(z("making a query key"))?;
            self.queriers.insert(peer, k);
        }
        Ok(())
    }
}

impl AgentPorts for ZenohPorts {
    type Pending = u64;

    fn wait_world(&mut self, timeout: Duration) -> Result<bool> {
        self.drain_inbox();
        if !self.observations.is_empty() || !self.controls.is_empty() {
            return Ok(true);
        }
        match self.inbox.recv_timeout(timeout) {
            Ok(m) => {
                self.stash(m);
                self.drain_inbox();
                Ok(true)
            }
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(false),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(anyhow!("zenoh: session closed")),
        }
    }

    fn recv_control(&mut self) -> Result<Option<Control>> {
        self.drain_inbox();
        Ok(self.controls.pop_front().map(|b| from_bytes_or_refused(&b)))
    }

    fn recv_observation(&mut self) -> Result<Option<Observation>> {
        self.drain_inbox();
        Ok(self
            .observations
            .pop_front()
            .map(|b| from_bytes_or_refused(&b)))
    }

    fn publish(&mut self, a: &Action) -> Result<()> {
        self.action
            .put(to_bytes(a).to_vec())
            .wait()
            .map_err(z("publishing the action"))
    }

    fn world_alive(&mut self) -> bool {
        self.world.load(Ordering::SeqCst)
    }

    fn open_peers(&mut self, peers: &[u32]) -> usize {
        let before = self.queriers.len();
        for &j in peers {
            let _ = self.querier(j);
        }
        self.queriers.len() - before
    }

    fn ask(&mut self, peer: u32, req: &MsgRequest) -> Result<Option<u64>> {
        self.querier(peer)?;
        let seq = self.next_request;
        self.next_request += 1;
        let tx = self.replies_tx.clone();
        let sent = self
            .session
            .get(&self.queriers[&peer])
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .express(true)
            .payload(to_bytes(req).to_vec())
            .callback(move |reply| {
                if let Ok(s) = reply.result() {
                    let _ = tx.send((seq, s.payload().to_bytes().into_owned()));
                }
            })
            .wait();
        Ok(sent.is_ok().then_some(seq))
    }

    fn try_reply(&mut self, p: &mut u64) -> Result<Option<MsgReply>> {
        self.drain_replies();
        Ok(self.arrived.remove(p).map(|b| from_bytes_or_refused(&b)))
    }

    fn wait_replies(&mut self, timeout: Duration) -> Result<()> {
        if let Ok((seq, b)) = self.replies.recv_timeout(timeout) {
            self.arrived.insert(seq, b);
        }
        Ok(())
    }

    fn retain_peers(&mut self, keep: &mut dyn FnMut(u32) -> bool) -> usize {
        let before = self.queriers.len();
        self.queriers.retain(|&j, _| keep(j));
        // Replies of earlier ticks nobody reads any more.
        self.arrived.clear();
        before - self.queriers.len()
    }
}

/// An agent's message server over Zenoh: a queryable on every requester's key to it
/// (`murmur/R/agent/i/msg/*`), read by the server thread.
pub struct ZenohServer {
    _queryable: Queryable<()>,
    requests: mpsc::Receiver<Query>,
    /// Requests dropped unanswered since the last look: held before the newest (a flood), or
    /// forged (a payload naming another requester than its key); counted as refused.
    dropped: Arc<std::sync::atomic::AtomicU64>,
}

/// Requests held before the newest are dropped (a flood; an honest swarm has at most one per
/// peer per tick waiting).
const REQUEST_QUEUE: usize = 1024;

impl ZenohServer {
    pub fn open(session: &Session, run: &RunId, id: u32) -> Result<ZenohServer> {
        // Not Zenoh's FifoChannel, whose callback blocks when full and so would stall this
        // session's network thread (and its observations) behind a flood: a full queue drops
        // the request, whose querier then gets no reply.
        let (tx, requests) = mpsc::sync_channel(REQUEST_QUEUE);
        let dropped = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let d = dropped.clone();
        let queryable = session
            .declare_queryable(run.msg_queries_to(id))
            .callback(move |q| {
                if tx.try_send(q).is_err() {
                    d.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(z("declaring the message queryable"))?;
        Ok(ZenohServer {
            _queryable: queryable,
            requests,
            dropped,
        })
    }

    /// Answers one query; false when it was refused or could not be answered.
    fn answer_one(
        &self,
        query: &Query,
        answer: &mut dyn FnMut(&MsgRequest) -> Option<MsgReply>,
    ) -> bool {
        let Some(req) = query
            .payload()
            .and_then(|p| from_bytes::<MsgRequest>(&p.to_bytes()))
        else {
            return false;
        };
        // Who asks is the key's last chunk, which the world's access control lets only that
        // robot use; a payload naming someone else is forged: dropped here, before any answer,
        // and counted with the transport's other drops as a refused request.
        let keyed = query
            .key_expr()
            .as_str()
            .rsplit('/')
            .next()
            .and_then(|r| r.parse::<u32>().ok());
        if keyed != Some(req.requester) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let Some(reply) = answer(&req) else {
            return false;
        };
        query
            .reply(query.key_expr().clone(), to_bytes(&reply).to_vec())
            .express(true)
            .wait()
            .is_ok()
    }
}

impl RequestServer for ZenohServer {
    fn serve(
        &mut self,
        timeout: Duration,
        answer: &mut dyn FnMut(&MsgRequest) -> Option<MsgReply>,
    ) -> Result<usize> {
        let mut served = 0;
        let q = match self.requests.recv_timeout(timeout) {
            Ok(q) => q,
            Err(mpsc::RecvTimeoutError::Timeout) => return Ok(0),
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(anyhow!("zenoh: the message queryable closed"));
            }
        };
        served += usize::from(self.answer_one(&q, answer));
        while let Ok(q) = self.requests.try_recv() {
            served += usize::from(self.answer_one(&q, answer));
        }
        Ok(served)
    }

    fn take_dropped(&mut self) -> u64 {
        self.dropped.swap(0, Ordering::Relaxed)
    }
}
