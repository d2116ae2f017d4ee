//! The world's ports over Zenoh (`--transport zenoh`, a swarm across hosts; architecture §14).
//!
//! The world is the Zenoh router of its swarm: it listens on `--zenoh-listen` and every agent
//! connects to it as a client, so agents on other hosts need a route to the world's host and
//! nothing else (no multicast). It publishes each agent's observation and the control samples
//! on the iceoryx2 service names as key expressions, with the same `#[repr(C)]` bytes; all
//! agents' actions arrive through one subscription (`murmur/R/agent/*/action`) into one
//! channel, so that one blocking receive waits for any of them, as the iceoryx2 world waits on
//! one event. Liveliness tokens stand for nodes: the world declares `murmur/R/alive/world`,
//! and a hand-started agent whose `murmur/R/alive/agent/i` vanishes (its session closed) is
//! gone.

use super::ports::WorldPorts;
use anyhow::Result;
use murmur_protocol::zenoh_link::zenoh::Session;
use murmur_protocol::zenoh_link::zenoh::Wait;
use murmur_protocol::zenoh_link::zenoh::liveliness::LivelinessToken;
use murmur_protocol::zenoh_link::zenoh::pubsub::{Publisher, Subscriber};
use murmur_protocol::zenoh_link::zenoh::qos::CongestionControl;
use murmur_protocol::zenoh_link::zenoh::sample::SampleKind;
use murmur_protocol::zenoh_link::{
    Role, TlsFiles, WORLD_CERT_NAME, ZenohError, access_control, agent_in_key, open,
    request_rate_limit, world_token,
};
use murmur_protocol::{Action, Control, Observation, RunId, from_bytes_or_refused, to_bytes};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Duration;

fn z(what: String) -> impl FnOnce(murmur_protocol::zenoh_link::zenoh::Error) -> anyhow::Error {
    move |e| ZenohError::new(what, e).into()
}

/// Actions the subscription holds for the world before it drops (and counts) the newest:
/// far more than all agents send in a tick, so only a flood reaches it, and memory stays
/// bounded whatever an authenticated peer sends.
const ACTION_QUEUE: usize = 4096;

pub struct ZenohWorld {
    obs: Vec<Publisher<'static>>,
    control: Publisher<'static>,
    actions: mpsc::Receiver<(usize, Vec<u8>)>,
    overflowed: Arc<AtomicU64>,
    queued: Vec<VecDeque<Vec<u8>>>,
    _actions_sub: Subscriber<()>,
    alive: Arc<Vec<AtomicBool>>,
    seen: Vec<bool>,
    _agents_watch: Subscriber<()>,
    _token: LivelinessToken,
    session: Session,
}

fn publisher(session: &Session, key: String) -> Result<Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(z(format!("declaring a publisher on {key}")))
}

impl ZenohWorld {
    /// Opens the router on `listen` and declares the run's keys; with `tls` (a `murmur certs`
    /// directory) every link is mutual TLS and the run's access control is in force.
    /// `request_limit`: at most this many requests a second from each connected process to
    /// each robot, in realtime ([`request_rate_limit`]).
    pub fn create(
        run: &RunId,
        agents: usize,
        listen: &[String],
        tls: Option<&std::path::Path>,
        request_limit: Option<f64>,
    ) -> Result<ZenohWorld> {
        let tls = tls
            .map(|d| TlsFiles::in_dir(d, WORLD_CERT_NAME))
            .transpose()
            .map_err(anyhow::Error::msg)?;
        let acl = tls.as_ref().map(|_| access_control(run, agents));
        let session = open(
            &Role::Router {
                listen: listen.to_vec(),
                tls,
                acl,
                downsampling: request_limit.map(|f| request_rate_limit(run, agents, f)),
            },
            Duration::ZERO,
        )?;
        let obs = (0..agents as u32)
            .map(|i| publisher(&session, run.obs(i)))
            .collect::<Result<Vec<_>>>()?;
        let control = publisher(&session, run.control())?;
        let (tx, actions) = mpsc::sync_channel(ACTION_QUEUE);
        let overflowed = Arc::new(AtomicU64::new(0));
        let dropped = overflowed.clone();
        let r = run.clone();
        let actions_sub = session
            .declare_subscriber(format!("murmur/{}/agent/*/action", run.as_str()))
            .callback(move |s| {
                if let Some(i) = agent_in_key(s.key_expr().as_str(), &r, "agent")
                    && tx
                        .try_send((i as usize, s.payload().to_bytes().into_owned()))
                        .is_err()
                {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(z("subscribing to the actions".into()))?;
        let alive: Arc<Vec<AtomicBool>> =
            Arc::new((0..agents).map(|_| AtomicBool::new(false)).collect());
        let a = alive.clone();
        let r = run.clone();
        let agents_watch = session
            .liveliness()
            .declare_subscriber(format!("murmur/{}/alive/agent/*", run.as_str()))
            .history(true)
            .callback(move |s| {
                if let Some(i) = agent_in_key(s.key_expr().as_str(), &r, "alive/agent")
                    && let Some(flag) = a.get(i as usize)
                {
                    flag.store(s.kind() == SampleKind::Put, Ordering::SeqCst);
                }
            })
            .wait()
            .map_err(z("watching the agents' liveliness".into()))?;
        let token = session
            .liveliness()
            .declare_token(world_token(run))
            .wait()
            .map_err(z("declaring the world's liveliness".into()))?;
        Ok(ZenohWorld {
            obs,
            control,
            actions,
            overflowed,
            queued: vec![VecDeque::new(); agents],
            _actions_sub: actions_sub,
            alive,
            seen: vec![false; agents],
            _agents_watch: agents_watch,
            _token: token,
            session,
        })
    }

    fn drain(&mut self) {
        while let Ok((i, b)) = self.actions.try_recv() {
            if let Some(q) = self.queued.get_mut(i) {
                q.push_back(b);
            }
        }
    }
}

impl Drop for ZenohWorld {
    fn drop(&mut self) {
        let _ = self.session.close().wait();
    }
}

impl WorldPorts for ZenohWorld {
    fn publish(&mut self, i: usize, fill: &mut dyn FnMut(&mut Observation)) -> Result<()> {
        let mut obs = Observation::default();
        fill(&mut obs);
        self.obs[i]
            .put(to_bytes(&obs).to_vec())
            .wait()
            .map_err(z(format!("publishing agent {i}'s observation")))
    }

    /// A Zenoh sample wakes its subscriber by itself.
    fn wake(&mut self, _i: usize) -> Result<()> {
        Ok(())
    }

    fn control(&mut self, c: &Control) -> Result<()> {
        self.control
            .put(to_bytes(c).to_vec())
            .wait()
            .map_err(z("publishing a control sample".into()))
    }

    fn recv_action(&mut self, i: usize) -> Result<Option<Action>> {
        self.drain();
        // A sample of the wrong length is refused by the caller's check (version 0).
        Ok(self.queued[i]
            .pop_front()
            .map(|b| from_bytes_or_refused(&b)))
    }

    fn wait(&mut self, timeout: Duration) -> Result<()> {
        if self.queued.iter().any(|q| !q.is_empty()) {
            return Ok(());
        }
        if let Ok((i, b)) = self.actions.recv_timeout(timeout)
            && let Some(q) = self.queued.get_mut(i)
        {
            q.push_back(b);
        }
        Ok(())
    }

    fn note_ready(&mut self, i: usize) {
        self.seen[i] = true;
    }

    fn agent_gone(&mut self, i: usize) -> bool {
        self.seen[i] && !self.alive[i].load(Ordering::SeqCst)
    }

    /// A Zenoh session leaves nothing behind in the routers when it dies.
    fn agents_died(&mut self) {}

    fn overflowed(&self) -> u64 {
        self.overflowed.load(Ordering::Relaxed)
    }
}
