//! murmur-transport-bench: does iceoryx2 earn its place? Two-process latency of
//! (a) a request -> reply round trip (u64 -> 32 x f32 + u64) and (b) one-way observation
//! delivery (4 KiB / 64 KiB / 1 MiB), iceoryx2 against Unix sockets, TCP loopback and Zenoh.
//!
//! The binary spawns itself as the peer (`--role server --transport X ...`). All transports are
//! measured in one run, round-robin in blocks (a fresh peer per block, the order rotated each
//! block) so background load on a shared machine hits all of them alike.

mod floor;
mod iox;
mod report;
mod sock;
mod util;
mod zen;

use anyhow::{Result, anyhow, bail};
use clap::{Parser, ValueEnum};
use hdrhistogram::Histogram;
use iceoryx2::prelude::ZeroCopySend;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use util::{Peer, stopped};

/// Reply payload: the shape of murmur's MsgReply (32 x f32 message + a u64), 136 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("murmur_bench::Reply")]
pub struct BenchReply {
    pub seq: u64,
    pub message: [f32; 32],
}
pub const REPLY_BYTES: usize = std::mem::size_of::<BenchReply>();
const _: () = assert!(REPLY_BYTES == 136);

/// The same 136 bytes for the byte-stream transports: seq first, then 32 f32.
pub fn reply_bytes(seq: u64) -> [u8; REPLY_BYTES] {
    let mut b = [0u8; REPLY_BYTES];
    b[0..8].copy_from_slice(&seq.to_ne_bytes());
    for i in 0..32 {
        b[8 + 4 * i..12 + 4 * i].copy_from_slice(&0.5f32.to_ne_bytes());
    }
    b
}

/// A block's measuring loop, handed `call(seq) -> reply seq` by the transport's client.
pub type RttBody<'a> = dyn FnMut(&mut dyn FnMut(u64) -> Result<u64>) -> Result<()> + 'a;
/// A block's measuring loop, handed `ack()` (go / next) and `recv() -> (latency ns, seq)`.
pub type ObsBody<'a> = dyn FnMut(&mut dyn FnMut() -> Result<()>, &mut dyn FnMut() -> Result<(u64, u64)>) -> Result<()>
    + 'a;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Poll,
    Wait,
    /// Blocking in `Listener::timed_wait` instead of a WaitSet.
    Listener,
    Spin,
    /// Spin-then-block with the client pinned to CPU 0 and the server to CPU 1.
    SpinPinned,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Role {
    Client,
    Server,
}

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Two-process transport latency: iceoryx2 vs Unix socket, TCP, Zenoh"
)]
struct Cli {
    /// Timed iterations per transport per block.
    #[arg(long, default_value_t = 1000)]
    iterations: usize,
    /// Blocks; every block runs every transport once (fresh peer, rotated order).
    #[arg(long, default_value_t = 10)]
    blocks: usize,
    /// Untimed warm-up iterations at the start of every block.
    #[arg(long, default_value_t = 200)]
    warmup: usize,
    /// Write transport.csv, transport.md, transport.png and machine.txt here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Comma-separated transport ids or prefixes (iox-poll, iox-wait, iox-listener, iox-spin, iox-spin-pinned, uds, tcp,
    /// zenoh-get, zenoh-pub, floor, obs-iox, obs-uds; e.g. "iox,obs" or "zenoh").
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Spin-then-block: spin this many microseconds before blocking (both sides).
    #[arg(long, default_value_t = 20)]
    spin_us: u64,
    /// Observation payload sizes in bytes.
    #[arg(long, value_delimiter = ',', default_values_t = [4096usize, 65536, 1048576])]
    sizes: Vec<usize>,
    /// Observation delivery: the sender sleeps this long before each message, so the
    /// receiver is really asleep when it arrives (as with a periodic sensor stream).
    #[arg(long, default_value_t = 200)]
    obs_gap_us: u64,
    /// Internal: the peer process.
    #[arg(long, value_enum, default_value = "client", hide = true)]
    role: Role,
    #[arg(long, hide = true)]
    transport: Option<String>,
    #[arg(long, hide = true, default_value = "")]
    run: String,
    #[arg(long, hide = true, default_value_t = 0)]
    payload: usize,
    #[arg(long, hide = true, default_value_t = 0)]
    parent_pid: i32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    IoxRr(Mode),
    Uds,
    Tcp,
    ZenohGet,
    ZenohPub,
    Floor,
    ObsIox,
    ObsUds,
}

#[derive(Debug, Clone)]
pub struct Case {
    pub id: &'static str,
    pub kind: Kind,
    pub transport: &'static str,
    pub mode: String,
    pub payload: usize,
    pub label: String,
}

impl Case {
    pub fn is_obs(&self) -> bool {
        matches!(self.kind, Kind::ObsIox | Kind::ObsUds)
    }
}

fn all_cases(cli: &Cli) -> Vec<Case> {
    let rtt = |id, kind, transport, mode: &str, label: &str| Case {
        id,
        kind,
        transport,
        mode: format!("rtt/{mode}"),
        payload: REPLY_BYTES,
        label: label.to_string(),
    };
    let s = cli.spin_us;
    let mut v = vec![
        rtt(
            "iox-poll",
            Kind::IoxRr(Mode::Poll),
            "iceoryx2",
            "busy-poll",
            "iceoryx2 busy-poll",
        ),
        rtt(
            "iox-wait",
            Kind::IoxRr(Mode::Wait),
            "iceoryx2",
            "event-waitset",
            "iceoryx2 event/WaitSet",
        ),
        rtt(
            "iox-listener",
            Kind::IoxRr(Mode::Listener),
            "iceoryx2",
            "event-listener-wait",
            "iceoryx2 event/Listener wait",
        ),
        rtt(
            "iox-spin",
            Kind::IoxRr(Mode::Spin),
            "iceoryx2",
            &format!("spin{s}us-then-block"),
            &format!("iceoryx2 spin {s}us+block"),
        ),
        rtt(
            "iox-spin-pinned",
            Kind::IoxRr(Mode::SpinPinned),
            "iceoryx2",
            &format!("spin{s}us-then-block-pinned"),
            &format!("iceoryx2 spin {s}us+block, pinned"),
        ),
        rtt(
            "uds",
            Kind::Uds,
            "unix-socket",
            "stream-blocking",
            "Unix socket (stream)",
        ),
        rtt(
            "tcp",
            Kind::Tcp,
            "tcp-loopback",
            "nodelay-blocking",
            "TCP loopback nodelay",
        ),
        rtt(
            "zenoh-get",
            Kind::ZenohGet,
            "zenoh",
            "querier-get-queryable",
            "Zenoh get/queryable",
        ),
        rtt(
            "zenoh-pub",
            Kind::ZenohPub,
            "zenoh",
            "pubsub-ping-pong",
            "Zenoh pub/sub ping-pong",
        ),
        rtt(
            "floor",
            Kind::Floor,
            "floor",
            "atomic-cacheline-1proc",
            "floor: cache-line ping-pong",
        ),
    ];
    for &n in &cli.sizes {
        let kib = if n % 1024 == 0 {
            format!("{} KiB", n / 1024)
        } else {
            format!("{n} B")
        };
        let kib = if n >= 1 << 20 && n % (1 << 20) == 0 {
            format!("{} MiB", n >> 20)
        } else {
            kib
        };
        v.push(Case {
            id: "obs-iox",
            kind: Kind::ObsIox,
            transport: "iceoryx2",
            mode: "oneway/pubsub-event".into(),
            payload: n,
            label: format!("iceoryx2 pub/sub {kib}"),
        });
        v.push(Case {
            id: "obs-uds",
            kind: Kind::ObsUds,
            transport: "unix-socket",
            mode: "oneway/stream-blocking".into(),
            payload: n,
            label: format!("Unix socket {kib}"),
        });
    }
    if !cli.only.is_empty() {
        v.retain(|c| {
            cli.only
                .iter()
                .any(|o| c.id == o || c.id.starts_with(&format!("{o}-")))
        });
    }
    v
}

pub struct Stats {
    pub case: Case,
    pub hist: Histogram<u64>,
    pub block_p50_ns: Vec<u64>,
    pub errors: Vec<String>,
}

fn main() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let code = match cli.role {
        Role::Server => match server_main(&cli) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("peer {:?}: {e:#}", cli.transport);
                1
            }
        },
        Role::Client => {
            util::install_parent_signal_thread();
            let r = client_main(&cli);
            let cleaned = cleanup_stale_iceoryx2();
            if cleaned > 0 {
                eprintln!("removed stale iceoryx2 resources of {cleaned} dead peer node(s)");
            }
            match r {
                Ok(()) => 0,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    if stopped() { 130 } else { 1 }
                }
            }
        }
    };
    std::process::exit(code);
}

// ------------------------------------------------------------------ peer

fn server_main(cli: &Cli) -> Result<()> {
    util::peer_setup(cli.parent_pid);
    let t = cli
        .transport
        .as_deref()
        .ok_or_else(|| anyhow!("--transport missing"))?;
    let spin_ns = cli.spin_us * 1000;
    let gap = Duration::from_micros(cli.obs_gap_us);
    match t {
        "iox-poll" => iox::rr_server(&cli.run, Mode::Poll, spin_ns),
        "iox-wait" => iox::rr_server(&cli.run, Mode::Wait, spin_ns),
        "iox-listener" => iox::rr_server(&cli.run, Mode::Listener, spin_ns),
        "iox-spin" => iox::rr_server(&cli.run, Mode::Spin, spin_ns),
        "iox-spin-pinned" => iox::rr_server(&cli.run, Mode::SpinPinned, spin_ns),
        "uds" => sock::uds_server(&cli.run),
        "tcp" => sock::tcp_server(),
        "zenoh-get" => zen::server(&cli.run, false),
        "zenoh-pub" => zen::server(&cli.run, true),
        "obs-iox" => iox::obs_sender(&cli.run, cli.payload, gap),
        "obs-uds" => sock::obs_sender(&cli.run, cli.payload, gap),
        _ => bail!("unknown transport {t}"),
    }
}

// ------------------------------------------------------------------ parent

fn measure_rtt(
    warm: usize,
    n: usize,
    call: &mut dyn FnMut(u64) -> Result<u64>,
) -> Result<Vec<u64>> {
    let mut v = Vec::with_capacity(n);
    for i in 0..warm + n {
        let seq = i as u64 + 1;
        let t0 = util::now_ns();
        let got = call(seq)?;
        let t1 = util::now_ns();
        if got != seq {
            bail!("reply for seq {got}, expected {seq}");
        }
        if i >= warm {
            v.push(t1 - t0);
        }
    }
    Ok(v)
}

type Ack<'a> = &'a mut dyn FnMut() -> Result<()>;
type Recv<'a> = &'a mut dyn FnMut() -> Result<(u64, u64)>;

fn measure_obs(warm: usize, n: usize, ack: Ack, recv: Recv) -> Result<Vec<u64>> {
    let mut v = Vec::with_capacity(n);
    ack()?; // go
    for i in 0..warm + n {
        let (lat, seq) = recv()?;
        if seq != i as u64 {
            bail!("observation seq {seq}, expected {i}");
        }
        if i + 1 < warm + n {
            ack()?;
        }
        if i >= warm {
            v.push(lat);
        }
    }
    Ok(v)
}

fn run_block(cli: &Cli, case: &Case, block: usize) -> Result<Vec<u64>> {
    let (warm, n) = (cli.warmup, cli.iterations);
    if case.kind == Kind::Floor {
        return floor::run_block(warm, n);
    }
    let run = format!(
        "{}-{}-{}-b{block}",
        std::process::id(),
        case.id,
        case.payload
    );
    let args: Vec<String> = [
        "--role",
        "server",
        "--transport",
        case.id,
        "--run",
        &run,
        "--payload",
        &case.payload.to_string(),
        "--spin-us",
        &cli.spin_us.to_string(),
        "--obs-gap-us",
        &cli.obs_gap_us.to_string(),
        "--parent-pid",
        &std::process::id().to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    // the socket file of the UDS cases goes away on every exit path of this block
    struct RemoveOnDrop(String);
    impl Drop for RemoveOnDrop {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }
    let _sock = RemoveOnDrop(sock::uds_path(&run));
    let mut peer = Peer::spawn(&args)?;
    let info = peer.ready(Duration::from_secs(30))?;
    let spin_ns = cli.spin_us * 1000;
    let mut out = Vec::new();
    {
        let mut rtt_body = |call: &mut dyn FnMut(u64) -> Result<u64>| -> Result<()> {
            out = measure_rtt(warm, n, call)?;
            Ok(())
        };
        match case.kind {
            Kind::IoxRr(m) => iox::rr_client(&run, m, spin_ns, &mut rtt_body)?,
            Kind::Uds => sock::client(false, &info, &mut rtt_body)?,
            Kind::Tcp => sock::client(true, &info, &mut rtt_body)?,
            Kind::ZenohGet => zen::client(&run, info.parse()?, false, &mut rtt_body)?,
            Kind::ZenohPub => zen::client(&run, info.parse()?, true, &mut rtt_body)?,
            Kind::ObsIox | Kind::ObsUds => {
                let mut obs_body = |ack: Ack, recv: Recv| -> Result<()> {
                    out = measure_obs(warm, n, ack, recv)?;
                    Ok(())
                };
                if case.kind == Kind::ObsIox {
                    iox::obs_receiver(&run, case.payload, &mut obs_body)?
                } else {
                    sock::obs_receiver(&info, case.payload, &mut obs_body)?
                }
            }
            Kind::Floor => unreachable!(),
        }
    }
    peer.finish()?;
    Ok(out)
}

fn client_main(cli: &Cli) -> Result<()> {
    if let Some(bad) = cli.sizes.iter().find(|&&n| n < 16) {
        bail!("--sizes: {bad} B is too small (the first 16 bytes carry timestamp and seq)");
    }
    let cases = all_cases(cli);
    if cases.is_empty() {
        bail!("--only {:?} matches no transport", cli.only);
    }
    if let Some(d) = &cli.out {
        std::fs::create_dir_all(d)?;
    }
    // a previous run that was SIGKILLed cannot clean up after itself: do it now
    let stale = cleanup_stale_iceoryx2();
    if stale > 0 {
        eprintln!("removed stale iceoryx2 resources of {stale} dead node(s) from an earlier run");
    }
    let started = Instant::now();
    let load_before = util::loadavg();
    let date = util::sh("date -Is");
    let iox_before = report::iox_file_count();
    eprintln!(
        "murmur-transport-bench: {} cases x {} blocks x ({} warm-up + {} timed), spin {} us, load {}",
        cases.len(),
        cli.blocks,
        cli.warmup,
        cli.iterations,
        cli.spin_us,
        load_before
    );
    let mut stats: Vec<Stats> = cases
        .iter()
        .map(|c| Stats {
            case: c.clone(),
            hist: Histogram::new_with_bounds(1, 600_000_000_000, 3).unwrap(),
            block_p50_ns: vec![],
            errors: vec![],
        })
        .collect();
    'blocks: for b in 0..cli.blocks {
        let tb = Instant::now();
        let k = cases.len();
        for j in 0..k {
            let idx = (j + b) % k; // rotate the order every block
            if stopped() {
                break 'blocks;
            }
            let st = &mut stats[idx];
            if st.errors.len() >= 2 {
                continue; // gave up on this one
            }
            match run_block(cli, &st.case, b) {
                Ok(v) => {
                    let mut h = Histogram::<u64>::new_with_bounds(1, 600_000_000_000, 3).unwrap();
                    for &x in &v {
                        h.saturating_record(x.max(1));
                    }
                    st.block_p50_ns.push(h.value_at_quantile(0.5));
                    st.hist.add(&h).map_err(|e| anyhow!("hist add: {e:?}"))?;
                }
                Err(e) => {
                    if stopped() {
                        break 'blocks;
                    }
                    eprintln!("  block {b} {} {}: {e:#}", st.case.id, st.case.payload);
                    st.errors.push(format!("block {b}: {e:#}"));
                }
            }
        }
        eprintln!(
            "  block {}/{} done in {:.1} s",
            b + 1,
            cli.blocks,
            tb.elapsed().as_secs_f64()
        );
    }
    if stopped() {
        bail!("interrupted");
    }
    let load_after = util::loadavg();
    let iox_after = report::iox_file_count();
    let wall = started.elapsed();
    let ctx = report::Context {
        date,
        cmdline: std::env::args().collect::<Vec<_>>().join(" "),
        load_before,
        load_after,
        wall,
        iox_before,
        iox_after,
        spin_us: cli.spin_us,
        obs_gap_us: cli.obs_gap_us,
        blocks: cli.blocks,
        iterations: cli.iterations,
        warmup: cli.warmup,
    };
    let md = report::markdown(&stats, &ctx);
    println!("{md}");
    if let Some(d) = &cli.out {
        std::fs::write(d.join("transport.csv"), report::csv(&stats))?;
        std::fs::write(d.join("transport.md"), &md)?;
        std::fs::write(d.join("machine.txt"), report::machine(&ctx))?;
        if let Err(e) = report::png(&stats, &d.join("transport.png")) {
            eprintln!("PNG chart not written: {e:#}");
        }
        eprintln!(
            "wrote {}/transport.{{csv,md,png}} and machine.txt",
            d.display()
        );
    }
    Ok(())
}

/// Remove what dead peers (killed, crashed) of this benchmark left in /tmp/iceoryx2 and
/// /dev/shm. Only nodes named `mtb-*` are touched. Returns how many were cleaned.
fn cleanup_stale_iceoryx2() -> usize {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    let cfg = Config::default();
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(&cfg, |st| {
        if let NodeState::Dead(v) = st {
            let ours = v
                .details()
                .as_ref()
                .map(|d| d.name().as_str().starts_with("mtb-"))
                .unwrap_or(false);
            if ours {
                dead.push(v);
            }
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .filter(|v| v.clone().try_remove_stale_resources().is_ok())
        .count()
}
