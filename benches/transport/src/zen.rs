//! Zenoh 1.x, peer mode, loopback TCP only (server listens on tcp/127.0.0.1:PORT, client
//! connects to it and listens nowhere), multicast and gossip scouting off.
//!
//! Two request paths, both measured:
//! * `get`: a queryable (reply sent from its callback) and a pre-declared `Querier`
//!   (consolidation None, so the first reply is delivered without waiting for the final).
//!   This is Zenoh's RPC API, the semantic equivalent of iceoryx2 request-response.
//! * `pubsub`: z_ping/z_pong style ping-pong: two publishers with CongestionControl::Block and
//!   express (no batching), the pong re-published from the subscriber callback, the ping
//!   side blocking on its subscriber's FIFO channel. This is the path Zenoh's own latency
//!   benchmark uses, i.e. the lowest-latency idiomatic one.

use crate::util::stopped;
use crate::{RttBody, reply_bytes};
use anyhow::{Result, anyhow, bail};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, QueryTarget};

fn config(listen: Option<u16>, connect: Option<u16>) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow!("zenoh config {k}={v}: {e}"))
    };
    set(&mut c, "mode", r#""peer""#)?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    let ep = |p: Option<u16>| match p {
        Some(p) => format!(r#"["tcp/127.0.0.1:{p}"]"#),
        None => "[]".to_string(),
    };
    set(&mut c, "listen/endpoints", &ep(listen))?;
    set(&mut c, "connect/endpoints", &ep(connect))?;
    Ok(c)
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn seq_of(b: &[u8]) -> u64 {
    if b.len() >= 8 {
        u64::from_ne_bytes(b[0..8].try_into().unwrap())
    } else {
        u64::MAX
    }
}

pub fn server(run: &str, pubsub: bool) -> Result<()> {
    let port = free_port()?;
    let session = zenoh::open(config(Some(port), None)?)
        .wait()
        .map_err(|e| anyhow!("zenoh open: {e}"))?;
    let served = Arc::new(AtomicU64::new(0));
    let key = format!("murmur-bench/{run}");
    let _keep: Box<dyn std::any::Any> = if pubsub {
        let pong = session
            .declare_publisher(format!("{key}/pong"))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("publisher: {e}"))?;
        let s2 = served.clone();
        let sub = session
            .declare_subscriber(format!("{key}/ping"))
            .callback(move |sample| {
                let seq = seq_of(&sample.payload().to_bytes());
                let _ = pong.put(reply_bytes(seq).to_vec()).wait();
                s2.fetch_add(1, Ordering::Relaxed);
            })
            .wait()
            .map_err(|e| anyhow!("subscriber: {e}"))?;
        Box::new(sub)
    } else {
        let s2 = served.clone();
        let q = session
            .declare_queryable(format!("{key}/rr"))
            .callback(move |query| {
                let seq = query
                    .payload()
                    .map(|p| seq_of(&p.to_bytes()))
                    .unwrap_or(u64::MAX);
                let _ = query
                    .reply(query.key_expr().clone(), reply_bytes(seq).to_vec())
                    .express(true)
                    .wait();
                s2.fetch_add(1, Ordering::Relaxed);
            })
            .wait()
            .map_err(|e| anyhow!("queryable: {e}"))?;
        Box::new(q)
    };
    println!("READY {port}");
    while !stopped() {
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(_keep);
    let _ = session.close().wait();
    Ok(())
}

/// Client side of one block. Declarations travel to the peer after the TCP session is up,
/// so we first retry until one request gets through (not timed), then run `body`.
pub fn client(run: &str, port: u16, pubsub: bool, body: &mut RttBody<'_>) -> Result<()> {
    let session = zenoh::open(config(None, Some(port))?)
        .wait()
        .map_err(|e| anyhow!("zenoh open: {e}"))?;
    let key = format!("murmur-bench/{run}");
    let t_setup = Instant::now();
    let r = if pubsub {
        let sub = session
            .declare_subscriber(format!("{key}/pong"))
            .wait()
            .map_err(|e| anyhow!("subscriber: {e}"))?;
        let ping = session
            .declare_publisher(format!("{key}/ping"))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("publisher: {e}"))?;
        // discovery: ping with seq 0 until a pong comes back
        loop {
            if stopped() || t_setup.elapsed() > Duration::from_secs(15) {
                bail!("zenoh pub/sub: no pong within 15 s");
            }
            ping.put(0u64.to_ne_bytes().to_vec())
                .wait()
                .map_err(|e| anyhow!("put: {e}"))?;
            if sub
                .recv_timeout(Duration::from_millis(100))
                .map_err(|e| anyhow!("recv: {e}"))?
                .is_some()
            {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
        while let Ok(Some(_)) = sub.try_recv() {}
        let mut call = |seq: u64| -> Result<u64> {
            ping.put(seq.to_ne_bytes().to_vec())
                .wait()
                .map_err(|e| anyhow!("put: {e}"))?;
            loop {
                let s = sub
                    .recv_timeout(Duration::from_secs(10))
                    .map_err(|e| anyhow!("recv: {e}"))?
                    .ok_or_else(|| anyhow!("timeout: no pong within 10 s"))?;
                let got = seq_of(&s.payload().to_bytes());
                if got == seq {
                    return Ok(got);
                }
            }
        };
        body(&mut call)
    } else {
        let querier = session
            .declare_querier(format!("{key}/rr"))
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_secs(10))
            .express(true)
            .wait()
            .map_err(|e| anyhow!("querier: {e}"))?;
        let get = |seq: u64, timeout: Duration| -> Result<Option<u64>> {
            let rx = querier
                .get()
                .payload(seq.to_ne_bytes().to_vec())
                .wait()
                .map_err(|e| anyhow!("get: {e}"))?;
            match rx.recv_deadline(Instant::now() + timeout) {
                Ok(Some(reply)) => match reply.result() {
                    Ok(s) => Ok(Some(seq_of(&s.payload().to_bytes()))),
                    Err(e) => bail!("reply error: {e:?}"),
                },
                Ok(None) => Ok(None), // timed out
                Err(_) => Ok(None),   // channel closed: the final came without a reply
            }
        };
        loop {
            if stopped() || t_setup.elapsed() > Duration::from_secs(15) {
                bail!("zenoh get: no reply within 15 s");
            }
            if get(0, Duration::from_millis(200))?.is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut call = |seq: u64| -> Result<u64> {
            get(seq, Duration::from_secs(10))?
                .ok_or_else(|| anyhow!("timeout: no reply within 10 s"))
        };
        body(&mut call)
    };
    let _ = session.close().wait();
    r
}
