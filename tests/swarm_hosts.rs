//! A swarm across hosts: the world in one network namespace, agents in others, joined by veth
//! pairs and talking Zenoh (architecture §14). The namespaces, links and addresses (198.18.0.0/15,
//! the benchmarking range, with no route anywhere else) are made by the test and removed
//! afterwards, also when it fails. Needs root (`ip netns`); where namespaces cannot be made the
//! test fails and says why.

mod common;

use murmur_world::swarm::stats::Summary;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The link-fault test compares the timings of its runs against each other, so no other swarm
/// may run beside one of them: on 2 cores, a clean run that overlapped this file's other tests
/// timed out 2 207 requests, more than its 25 %-loss run alone (952). Every test here holds
/// this lock for its whole length (cargo runs one test binary at a time, so these three are
/// the only swarms that could overlap).
static ONE_SWARM_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_swarm_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    // A test that failed holding it poisons it; the next may still run alone.
    ONE_SWARM_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn sh(args: &[&str]) -> Output {
    Command::new(args[0])
        .args(&args[1..])
        .output()
        .unwrap_or_else(|e| panic!("{args:?}: {e}"))
}

fn must(args: &[&str]) {
    let o = sh(args);
    assert!(
        o.status.success(),
        "{args:?} failed ({}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Three namespaces, `w` (the world) linked to `a` and `b` by one veth pair each:
/// w 198.18.{k}.1/24 — a 198.18.{k}.2/24, w 198.18.{k+1}.1/24 — b 198.18.{k+1}.2/24.
/// Dropped: processes killed, namespaces (and so their veths) deleted.
struct Hosts {
    tag: String,
    subnet: u8,
    children: Vec<Child>,
}

impl Hosts {
    fn new(tag: &str, subnet: u8) -> Hosts {
        let tag = format!("{}{}", tag, std::process::id() % 100_000);
        let h = Hosts {
            tag,
            subnet,
            children: Vec::new(),
        };
        let probe = sh(&["ip", "netns", "add", &h.ns("w")]);
        assert!(
            probe.status.success(),
            "this test needs network namespaces (run as root with iproute2): `ip netns add` \
             said: {}",
            String::from_utf8_lossy(&probe.stderr)
        );
        for (k, side) in ["a", "b"].iter().enumerate() {
            let (ns, net) = (h.ns(side), h.subnet + k as u8);
            must(&["ip", "netns", "add", &ns]);
            let (vw, vs) = (h.veth("w", side), h.veth(side, side));
            must(&[
                "ip", "link", "add", &vw, "type", "veth", "peer", "name", &vs,
            ]);
            must(&["ip", "link", "set", &vw, "netns", &h.ns("w")]);
            must(&["ip", "link", "set", &vs, "netns", &ns]);
            must(&[
                "ip",
                "-n",
                &h.ns("w"),
                "addr",
                "add",
                &format!("198.18.{net}.1/24"),
                "dev",
                &vw,
            ]);
            must(&[
                "ip",
                "-n",
                &ns,
                "addr",
                "add",
                &format!("198.18.{net}.2/24"),
                "dev",
                &vs,
            ]);
            for (n, dev) in [(h.ns("w"), vw), (ns.clone(), vs)] {
                must(&["ip", "-n", &n, "link", "set", "dev", &dev, "up"]);
                must(&["ip", "-n", &n, "link", "set", "dev", "lo", "up"]);
            }
        }
        h
    }

    fn ns(&self, side: &str) -> String {
        format!("mm{}{side}", self.tag)
    }

    /// veth names have at most 15 characters.
    fn veth(&self, end: &str, link: &str) -> String {
        format!("v{}{end}{link}", self.tag)
    }

    /// The world's address on the link to `side`.
    fn world_addr(&self, side: &str) -> String {
        let net = self.subnet + u8::from(side == "b");
        format!("198.18.{net}.1")
    }

    fn spawn_in(&mut self, side: &str, program: &Path, args: &[String], log: &Path) {
        let log = std::fs::File::create(log).expect("log file");
        let child = Command::new("ip")
            .args(["netns", "exec", &self.ns(side)])
            .arg(program)
            .args(args)
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .stdin(Stdio::null())
            .spawn()
            .expect("spawn in namespace");
        self.children.push(child);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        for side in ["a", "b", "w"] {
            let _ = sh(&["ip", "netns", "del", &self.ns(side)]);
        }
    }
}

/// A swarm's output directory, run id, size and how its links are secured.
struct Swarm {
    out: PathBuf,
    run_id: String,
    agents: usize,
    link: Link,
}

/// How a swarm's Zenoh links are secured.
#[derive(Clone)]
enum Link {
    /// Mutual TLS over QUIC with the certificates in this directory (`murmur certs`).
    Tls(PathBuf),
    /// Plain TCP beyond loopback (`--zenoh-insecure`).
    Insecure,
}

impl Link {
    /// The world's flags: where it listens and how.
    fn world_flags(&self) -> Vec<String> {
        match self {
            Link::Tls(dir) => vec![
                "--zenoh-listen".into(),
                format!("quic/0.0.0.0:{PORT}"),
                "--zenoh-tls".into(),
                dir.display().to_string(),
            ],
            Link::Insecure => vec![
                "--zenoh-listen".into(),
                format!("tcp/0.0.0.0:{PORT}"),
                "--zenoh-insecure".into(),
            ],
        }
    }

    /// A remote agent's flags to reach the world at `addr`.
    fn agent_flags(&self, addr: &str) -> Vec<String> {
        match self {
            Link::Tls(dir) => vec![
                "--zenoh-connect".into(),
                format!("quic/{addr}:{PORT}"),
                "--zenoh-tls".into(),
                dir.display().to_string(),
            ],
            Link::Insecure => vec!["--zenoh-connect".into(), format!("tcp/{addr}:{PORT}")],
        }
    }
}

/// `murmur certs` for a swarm of `agents` whose world is reached at the addresses of `h`.
fn certs(h: &Hosts, tag: &str, agents: usize) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("murmur-certs-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let n = agents.to_string();
    let (wa, wb) = (h.world_addr("a"), h.world_addr("b"));
    let out = dir.to_str().expect("utf-8");
    must(&[
        env!("CARGO_BIN_EXE_murmur"),
        "certs",
        "--out",
        out,
        "--agents",
        &n,
        "--world-host",
        &wa,
        "--world-host",
        &wb,
    ]);
    dir
}

const PORT: u16 = 7447;

/// The realtime runs' flags: the world's, and its agents' (the same policy and deadline).
const REALTIME_WORLD: [&str; 10] = [
    "--policy",
    "orca-intent",
    "--comm",
    "broadcast",
    "--mode",
    "realtime",
    "--dt-ms",
    "50",
    "--comm-deadline-ms",
    "30",
];
const REALTIME_AGENT: [&str; 8] = [
    "--policy",
    "orca-intent",
    "--comm",
    "broadcast",
    "--mode",
    "realtime",
    "--comm-deadline-ms",
    "30",
];

fn start_world(
    h: &mut Hosts,
    tag: &str,
    link: Link,
    agents: usize,
    remote: &[u32],
    extra: &[&str],
) -> (Swarm, Child) {
    let out = std::env::temp_dir().join(format!("murmur-hosts-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).expect("out dir");
    let run_id = format!("th-{}-{tag}", std::process::id());
    let ids: Vec<String> = remote.iter().map(u32::to_string).collect();
    let mut args: Vec<String> = [
        "--scenario",
        "circle",
        "--agents",
        &agents.to_string(),
        "--seed",
        "3",
        "--transport",
        "zenoh",
        "--remote-agents",
        &ids.join(","),
        "--run-id",
        &run_id,
        "--ready-timeout-s",
        "30",
        "--out",
        out.to_str().expect("utf-8"),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(link.world_flags());
    args.extend(extra.iter().map(|s| s.to_string()));
    let log = std::fs::File::create(out.join("world.log")).expect("log");
    let world = Command::new("ip")
        .args(["netns", "exec", &h.ns("w")])
        .arg(common::binary("murmur-world"))
        .args(&args)
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .spawn()
        .expect("spawn world");
    (
        Swarm {
            out,
            run_id,
            agents,
            link,
        },
        world,
    )
}

fn start_remote(h: &mut Hosts, s: &Swarm, agents: usize, id: u32, side: &str, extra: &[&str]) {
    let mut args: Vec<String> = [
        "--run-id",
        &s.run_id,
        "--id",
        &id.to_string(),
        "--agents",
        &agents.to_string(),
        "--transport",
        "zenoh",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(s.link.agent_flags(&h.world_addr(side)));
    args.extend(extra.iter().map(|s| s.to_string()));
    let log = s.out.join(format!("remote-{id}.log"));
    h.spawn_in(side, &common::binary("murmur-agent"), &args, &log);
}

/// Waits (bounded) for the world to exit; its exit code and summary.
fn finish(s: &Swarm, mut world: Child, limit: Duration) -> (Option<i32>, Option<Summary>) {
    let until = Instant::now() + limit;
    let status = loop {
        if let Some(st) = world.try_wait().expect("wait world") {
            break st;
        }
        if Instant::now() >= until {
            let _ = world.kill();
            let log = std::fs::read_to_string(s.out.join("world.log")).unwrap_or_default();
            panic!("the world did not finish within {limit:?}; its log:\n{log}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let summary = std::fs::read_to_string(s.out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    (status.code(), summary)
}

fn world_log(s: &Swarm) -> String {
    std::fs::read_to_string(s.out.join("world.log")).unwrap_or_default()
}

/// Lockstep across three hosts, through the `lossy` channel (a 6 m range, 20 % loss, 5-25 ms
/// delays), equals the in-process runner tick for tick, and loses, cuts and delays exactly the
/// same requests.
#[test]
fn a_lockstep_swarm_across_namespaces_equals_the_in_process_runner() {
    let _alone = one_swarm_at_a_time();
    use murmur::eval::{PolicySpec, run_one};
    use murmur_agent::{CommMode, PolicyKind};
    use murmur_world::recording;
    use murmur_world::scenario::{ScenarioOptions, resolve};
    use murmur_world::{Channel, ChannelConfig};

    let mut h = Hosts::new("e", 10);
    let tls = certs(&h, "equal", 6);
    let (s, world) = start_world(
        &mut h,
        "equal",
        Link::Tls(tls.clone()),
        6,
        &[2, 3, 4, 5],
        &[
            "--policy",
            "orca-intent",
            "--comm",
            "broadcast",
            "--channel",
            "lossy",
        ],
    );
    for (id, side) in [(2, "a"), (3, "a"), (4, "b"), (5, "b")] {
        start_remote(
            &mut h,
            &s,
            6,
            id,
            side,
            &["--policy", "orca-intent", "--comm", "broadcast"],
        );
    }
    let (code, summary) = finish(&s, world, Duration::from_secs(120));
    assert_eq!(code, Some(0), "world failed:\n{}", world_log(&s));
    let summary = summary.expect("summary.json");
    let scenario = resolve(
        "circle",
        &ScenarioOptions {
            agents: Some(6),
            seed: 3,
            ..Default::default()
        },
    )
    .expect("circle");
    let channel = Channel::new(ChannelConfig::resolve("lossy").expect("lossy"), 3);
    let spec = PolicySpec {
        kind: PolicyKind::OrcaIntent,
        comm: CommMode::Broadcast,
        shielded: false,
    };
    let (expected, _) = run_one(
        &scenario,
        &channel,
        &murmur_world::Sensing::default(),
        spec,
        None,
    )
    .expect("in-process");
    let rec = recording::read(&s.out.join("recording.bin")).expect("recording.bin");
    let got = rec.trajectory();
    assert_eq!(got.positions, expected.trajectory().positions, "positions");
    assert_eq!(got.final_status, expected.trajectory().final_status);
    let r = &summary.requests;
    let l = &expected.outcome.links;
    assert_eq!(
        (r.sent, r.answered, r.out_of_range, r.lost, r.late),
        (l.sent, l.answered, l.out_of_range, l.lost, l.late),
        "counts by cause"
    );
    assert!(
        r.lost > 0 && r.late > 0 && r.timed_out == 0 && r.gone == 0,
        "{r:?}"
    );
    assert!(summary.tls && !summary.insecure);
    eprintln!(
        "across namespaces over mutual TLS (QUIC): {} ticks, RTT p50/p99 {:?}/{:?} µs, {} requests: {} answered, {} out of range, {} lost, {} late",
        summary.ticks,
        summary.latency_us.p50,
        summary.latency_us.p99,
        r.sent,
        r.answered,
        r.out_of_range,
        r.lost,
        r.late
    );
    let _ = std::fs::remove_dir_all(&s.out);
    let _ = std::fs::remove_dir_all(&tls);
}

/// A remote agent that dies (SIGKILL in its namespace) is counted as crashed, and so are a
/// local and a remote one killed by the world's --kill-agent; the run finishes.
#[test]
fn killed_agents_across_hosts_are_crashed_and_the_run_finishes() {
    let _alone = one_swarm_at_a_time();
    let mut h = Hosts::new("k", 20);
    let tls = certs(&h, "kill", 6);
    let (s, world) = start_world(
        &mut h,
        "kill",
        Link::Tls(tls.clone()),
        6,
        &[4, 5],
        &[
            "--policy",
            "orca",
            "--comm",
            "none",
            "--mode",
            "realtime",
            "--dt-ms",
            "50",
            "--kill-agent",
            "1@15",
            "--kill-agent",
            "4@20",
        ],
    );
    for (id, side) in [(4, "b"), (5, "b")] {
        let flags = ["--policy", "orca", "--comm", "none", "--mode", "realtime"];
        start_remote(&mut h, &s, 6, id, side, &flags);
    }
    // Let the episode run, then kill remote agent 5 where it runs.
    std::thread::sleep(Duration::from_secs(3));
    let victim = h.children.last_mut().expect("agent 5");
    let _ = victim.kill();
    let (code, summary) = finish(&s, world, Duration::from_secs(120));
    assert_eq!(code, Some(0), "world failed:\n{}", world_log(&s));
    let summary = summary.expect("summary.json");
    assert_eq!(summary.faults.agents_killed, 2, "the two --kill-agent");
    assert!(
        summary.faults.agents_crashed >= 3,
        "two kills and a remote death, all crashed: {:?}",
        summary.faults
    );
    assert!(
        summary.scores.crashed >= 3.0 / 6.0 - 1e-9,
        "{}",
        summary.scores.crashed
    );
    // Agent 4 obeyed its kill: its process is gone (it was told, not signalled).
    let agent4 = &mut h.children[0];
    let until = Instant::now() + Duration::from_secs(10);
    while agent4.try_wait().expect("agent 4").is_none() {
        assert!(
            Instant::now() < until,
            "remote agent 4 still runs after its kill"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = std::fs::remove_dir_all(&s.out);
    let _ = std::fs::remove_dir_all(&tls);
}

/// Realtime across namespaces, clean, then with 25 % of the packets from namespace `a`
/// dropped (nftables), then with the world's link to `a` capped at 200 kbit/s (tbf): the
/// faults show in the measured figures (timeouts, deadline misses, RTT tail).
#[test]
fn link_faults_on_the_veth_show_in_the_measured_figures() {
    let _alone = one_swarm_at_a_time();
    if sh(&["sh", "-c", "command -v nft"]).stdout.is_empty() {
        panic!(
            "this test needs nftables (`apt-get install nftables`; scripts/test.sh installs it)"
        );
    }
    let run = |h: &mut Hosts, tag: &str| -> Summary {
        let (s, world) = start_world(h, tag, Link::Insecure, 6, &[2, 3, 4, 5], &REALTIME_WORLD);
        for (id, side) in [(2, "a"), (3, "a"), (4, "b"), (5, "b")] {
            start_remote(h, &s, 6, id, side, &REALTIME_AGENT);
        }
        let (code, summary) = finish(&s, world, Duration::from_secs(150));
        assert_eq!(code, Some(0), "{tag}: world failed:\n{}", world_log(&s));
        let _ = std::fs::remove_dir_all(&s.out);
        let summary = summary.expect("summary.json");
        assert!(
            summary.insecure && !summary.tls,
            "--zenoh-insecure is in the summary"
        );
        summary
    };
    let mut h = Hosts::new("f", 30);
    let clean = run(&mut h, "clean");
    let a = h.ns("a");
    must(&[
        "ip", "netns", "exec", &a, "nft", "add", "table", "inet", "mmloss",
    ]);
    must(&[
        "ip",
        "netns",
        "exec",
        &a,
        "nft",
        "add",
        "chain",
        "inet",
        "mmloss",
        "out",
        "{ type filter hook output priority 0 ; }",
    ]);
    must(&[
        "ip", "netns", "exec", &a, "nft", "add", "rule", "inet", "mmloss", "out", "numgen",
        "random", "mod", "4", "0", "drop",
    ]);
    let lossy = run(&mut h, "lossy");
    must(&[
        "ip", "netns", "exec", &a, "nft", "delete", "table", "inet", "mmloss",
    ]);
    must(&[
        "tc",
        "-n",
        &h.ns("w"),
        "qdisc",
        "add",
        "dev",
        &h.veth("w", "a"),
        "root",
        "tbf",
        "rate",
        "200kbit",
        "burst",
        "4kbit",
        "latency",
        "300ms",
    ]);
    let capped = run(&mut h, "capped");
    show("clean", &clean);
    show("25 % loss", &lossy);
    show("200 kbit/s", &capped);
    let bad = |s: &Summary| s.requests.timed_out + s.deadline_misses;
    assert!(bad(&lossy) > bad(&clean), "25 % loss did not show");
    assert!(bad(&capped) > bad(&clean), "the rate cap did not show");
}

/// What the rogue client of [`rogue_client`] achieved, as it reports it.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct RogueReport {
    /// Whether its session opened at all.
    opened: bool,
    /// Samples it received on keys of other robots (their observations, actions, messages).
    foreign_samples: u64,
    /// Requests it received on the queryable it declared as robot 2.
    queries_as_2: u64,
    /// Replies to queries it sent in robot 2's name (requester key 2).
    replies_as_requester_2: u64,
    /// Forged samples it published: actions of robot 2, observations of robot 0, kill-all
    /// control samples, and READY refusals of its own robot after the start.
    forged: u64,
    /// Queries of its flood to robot 0 in its own name, and the replies they got.
    flood_sent: u64,
    flood_replies: u64,
}

/// Not a test on its own: the rogue client, run by the tests below inside a namespace (the
/// test binary re-executes itself there with `MURMUR_ROGUE` set; without it this returns).
/// `MURMUR_ROGUE` is `as-agent` (a Zenoh client with robot `MURMUR_ROGUE_ID`'s certificate
/// from `MURMUR_ROGUE_TLS`, attacking until the world's liveliness goes) or `no-cert` (QUIC
/// with the CA only, no client certificate).
#[test]
#[ignore = "run inside a network namespace by the rogue tests"]
fn rogue_client() {
    use murmur_protocol::zenoh_link::zenoh::{self, Wait};
    use murmur_protocol::zenoh_link::{Role, TlsFiles, agent_cert_name, open, world_token};
    use murmur_protocol::{
        Action, Control, ControlKind, MsgRequest, Observation, PROTOCOL_VERSION, RunId, to_bytes,
    };
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    let Ok(mode) = std::env::var("MURMUR_ROGUE") else {
        return;
    };
    let var = |k: &str| std::env::var(k).unwrap_or_else(|_| panic!("{k}"));
    let connect = vec![var("MURMUR_ROGUE_CONNECT")];
    let dir = PathBuf::from(var("MURMUR_ROGUE_TLS"));
    let out = PathBuf::from(var("MURMUR_ROGUE_OUT"));
    let mut report = RogueReport::default();
    let write = |r: &RogueReport| {
        std::fs::write(&out, serde_json::to_string(r).expect("json")).expect("report");
    };
    if mode == "no-cert" {
        let mut c = zenoh::Config::default();
        let ca = format!("{:?}", dir.join("ca.pem").display().to_string());
        for (k, v) in [
            ("mode", r#""client""#.to_string()),
            ("scouting/multicast/enabled", "false".into()),
            ("connect/endpoints", format!("[{:?}]", connect[0])),
            ("connect/timeout_ms", "4000".into()),
            ("transport/link/tls/root_ca_certificate", ca),
        ] {
            c.insert_json5(k, &v).expect("config");
        }
        report.opened = zenoh::open(c).wait().is_ok();
        write(&report);
        return;
    }
    let run = RunId::new(&var("MURMUR_ROGUE_RUN")).expect("run id");
    let me: u32 = var("MURMUR_ROGUE_ID").parse().expect("id");
    let agents: u32 = std::env::var("MURMUR_ROGUE_AGENTS")
        .ok()
        .and_then(|a| a.parse().ok())
        .unwrap_or(4);
    let tls = TlsFiles::in_dir(&dir, &agent_cert_name(me)).expect("tls files");
    let role = Role::Client {
        connect,
        tls: Some(tls),
    };
    let session = match open(&role, Duration::from_secs(10)) {
        Ok(s) => s,
        Err(_) => {
            write(&report);
            return;
        }
    };
    // The eavesdropper in a session of its own: a session hears its own puts.
    let ears = open(&role, Duration::from_secs(10)).expect("second session");
    report.opened = true;
    let foreign = Arc::new(AtomicU64::new(0));
    let f = foreign.clone();
    let mine = [run.obs(me), run.control()];
    let _everything = ears
        .declare_subscriber(format!("murmur/{}/**", run.as_str()))
        .callback(move |s| {
            if !mine.iter().any(|k| k == s.key_expr().as_str()) {
                f.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .expect("subscriber");
    let asked = Arc::new(AtomicU64::new(0));
    let a = asked.clone();
    let _as_2 = session
        .declare_queryable(run.msg_queries_to(2))
        .callback(move |_q| {
            a.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .expect("queryable");
    let world_up = Arc::new(AtomicBool::new(false));
    let w = world_up.clone();
    let _watch = session
        .liveliness()
        .declare_subscriber(world_token(&run))
        .history(true)
        .callback(move |s| w.store(s.kind() == zenoh::sample::SampleKind::Put, Ordering::SeqCst))
        .wait()
        .expect("liveliness");
    // Its own robot's observations: the attack starts once the world ticks (a READY sent
    // before the real robot's would be the handshake, which this certificate may make).
    let ticking = Arc::new(AtomicBool::new(false));
    let t = ticking.clone();
    let _own = session
        .declare_subscriber(run.obs(me))
        .callback(move |_| t.store(true, Ordering::SeqCst))
        .wait()
        .expect("own observations");
    std::fs::write(out.with_extension("ready"), "").expect("ready marker");
    let started = Instant::now();
    while !ticking.load(Ordering::SeqCst) && started.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let replies = Arc::new(AtomicU64::new(0));
    let get = |key: String, req: &MsgRequest, counter: &Arc<AtomicU64>| {
        let c = counter.clone();
        let _ = session
            .get(key)
            .payload(to_bytes(req).to_vec())
            .callback(move |r| {
                if r.result().is_ok() {
                    c.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait();
    };
    let as_2 = Arc::new(AtomicU64::new(0));
    let until = Instant::now() + Duration::from_secs(60);
    if mode == "flood" {
        // Only the flood, in its own name, to every peer, as fast as the session takes it.
        let req = MsgRequest {
            version: PROTOCOL_VERSION,
            requester: me,
            tick: 0,
        };
        let mut seen_world = false;
        while Instant::now() < until && report.flood_sent < 100_000 {
            let up = world_up.load(Ordering::SeqCst);
            if seen_world && !up {
                break;
            }
            seen_world |= up;
            for j in (0..agents).filter(|&j| j != me) {
                get(run.msg_query(j, me), &req, &replies);
                report.flood_sent += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(300));
        report.flood_replies = replies.load(Ordering::Relaxed);
        write(&report);
        return;
    }
    let mut seen_world = false;
    while Instant::now() < until {
        let up = world_up.load(Ordering::SeqCst);
        if seen_world && !up {
            break;
        }
        seen_world |= up;
        let mut forged_action = Action::new(0, 2, 0, 0.0, 0.0);
        for tick in 0..400 {
            forged_action.tick = tick;
            let _ = session
                .put(run.action(2), to_bytes(&forged_action).to_vec())
                .wait();
        }
        let obs = Observation {
            agent_id: 0,
            ..Observation::default()
        };
        let _ = session.put(run.obs(0), to_bytes(&obs).to_vec()).wait();
        let kill_all = Control {
            version: PROTOCOL_VERSION,
            kind: ControlKind::Kill as u32,
            tick: 0,
            gone: [u32::MAX; murmur_protocol::MAX_AGENTS / 32],
        };
        let _ = session
            .put(run.control(), to_bytes(&kill_all).to_vec())
            .wait();
        let late_ready = Action::ready_refused(me, "rogue: refusing mid-run");
        let _ = session
            .put(run.action(me), to_bytes(&late_ready).to_vec())
            .wait();
        report.forged += 403;
        // In robot 2's name: refused by the router, no reply.
        let req2 = MsgRequest {
            version: PROTOCOL_VERSION,
            requester: 2,
            tick: 1,
        };
        get(run.msg_query(0, 2), &req2, &as_2);
        // A flood in its own name, all of tick 0: the first is answered, the rest refused.
        let req = MsgRequest {
            version: PROTOCOL_VERSION,
            requester: me,
            tick: 0,
        };
        for _ in 0..1000 {
            get(run.msg_query(0, me), &req, &replies);
            report.flood_sent += 1;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    report.foreign_samples = foreign.load(Ordering::Relaxed);
    report.queries_as_2 = asked.load(Ordering::Relaxed);
    report.replies_as_requester_2 = as_2.load(Ordering::Relaxed);
    report.flood_replies = replies.load(Ordering::Relaxed);
    write(&report);
}

/// Runs [`rogue_client`] in namespace `side` of `h` (`mode`, env as it documents) and
/// returns the path its report will be written to (`rogue-TAG.json`, its log beside it).
fn start_rogue(
    h: &mut Hosts,
    s: &Swarm,
    side: &str,
    tag: &str,
    mode: &str,
    tls: &Path,
    id: u32,
) -> PathBuf {
    let report = s.out.join(format!("rogue-{tag}.json"));
    let me = std::env::current_exe().expect("test binary");
    let log = std::fs::File::create(s.out.join(format!("rogue-{tag}.log"))).expect("log");
    let child = Command::new("ip")
        .args(["netns", "exec", &h.ns(side)])
        .arg(me)
        .args(["--exact", "rogue_client", "--ignored", "--nocapture"])
        .env("MURMUR_ROGUE", mode)
        .env(
            "MURMUR_ROGUE_CONNECT",
            format!("quic/{}:{PORT}", h.world_addr(side)),
        )
        .env("MURMUR_ROGUE_TLS", tls)
        .env("MURMUR_ROGUE_OUT", &report)
        .env("MURMUR_ROGUE_RUN", &s.run_id)
        .env("MURMUR_ROGUE_ID", id.to_string())
        .env("MURMUR_ROGUE_AGENTS", s.agents.to_string())
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()
        .expect("spawn rogue");
    h.children.push(child);
    report
}

fn wait_for(path: &Path, limit: Duration) -> bool {
    let until = Instant::now() + limit;
    while !path.exists() {
        if Instant::now() >= until {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    true
}

/// Over mutual TLS with the world's access control, a client holding robot 3's certificate
/// (its own host's share: only ca.pem and agent-3's files) that floods, forges robot 2's
/// actions and queries, robot 0's observations, kill-all control samples and a READY refusal
/// changes nothing: the lockstep run equals the in-process one tick for tick, and the swarm
/// counts what reached it. A client without a certificate, and one whose certificate is of
/// another swarm's CA, cannot connect at all.
#[test]
fn a_rogue_with_a_robots_certificate_can_speak_only_as_that_robot() {
    let _alone = one_swarm_at_a_time();
    use murmur::eval::{PolicySpec, run_one};
    use murmur_agent::{CommMode, PolicyKind};
    use murmur_world::recording;
    use murmur_world::scenario::{ScenarioOptions, resolve};

    let mut h = Hosts::new("r", 40);
    let tls = certs(&h, "rogue", 4);
    // What robot 3's host holds: the CA certificate and its own files, nothing else.
    let host3 = tls.with_extension("agent-3");
    std::fs::create_dir_all(&host3).expect("dir");
    for f in ["ca.pem", "agent-3.pem", "agent-3.key"] {
        std::fs::copy(tls.join(f), host3.join(f)).expect("copy");
    }
    // Another swarm's certificates: the same names, another CA.
    let foreign = certs(&h, "foreign", 4);
    let flags = ["--policy", "orca-intent", "--comm", "broadcast"];
    let (s, world) = start_world(&mut h, "rogue", Link::Tls(tls.clone()), 4, &[3], &flags);
    let rogue = start_rogue(&mut h, &s, "b", "as-agent", "as-agent", &host3, 3);
    assert!(
        wait_for(&rogue.with_extension("ready"), Duration::from_secs(30)),
        "the rogue did not connect; its log:\n{}",
        std::fs::read_to_string(s.out.join("rogue-as-agent.log")).unwrap_or_default()
    );
    let no_cert = start_rogue(&mut h, &s, "a", "no-cert", "no-cert", &tls, 3);
    // The same client with another CA's agent-3 certificate.
    let wrong_ca = start_rogue(&mut h, &s, "a", "wrong-ca", "as-agent", &foreign, 3);
    start_remote(&mut h, &s, 4, 3, "a", &flags);
    let (code, summary) = finish(&s, world, Duration::from_secs(180));
    assert_eq!(code, Some(0), "world failed:\n{}", world_log(&s));
    let summary = summary.expect("summary.json");
    let read = |p: &Path| -> RogueReport {
        assert!(
            wait_for(p, Duration::from_secs(30)),
            "no report {}",
            p.display()
        );
        serde_json::from_str(&std::fs::read_to_string(p).expect("report")).expect("json")
    };
    let r = read(&rogue);
    eprintln!("rogue as agent-3: {r:?}");
    eprintln!("swarm counted: refused {:?}", summary.refused);
    assert!(r.opened);
    assert!(
        r.forged > 0 && r.flood_sent >= 1000,
        "the rogue ran during the episode: {r:?}"
    );
    assert_eq!(r.foreign_samples, 0, "it read nothing of other robots");
    assert_eq!(r.queries_as_2, 0, "no request to robot 2 reached it");
    assert_eq!(
        r.replies_as_requester_2, 0,
        "it could not ask in robot 2's name"
    );
    assert!(
        r.flood_replies <= 1,
        "its flood earned at most one reply (one per tick, all of tick 0): {r:?}"
    );
    assert!(
        summary.refused.requests + 1 >= r.flood_sent.min(1000),
        "the flood's requests that reached robot 0 were refused and counted: {:?}",
        summary.refused
    );
    assert!(
        summary
            .refused
            .actions
            .get("late_ready")
            .copied()
            .unwrap_or(0)
            >= 1,
        "a READY after the start is refused and counted: {:?}",
        summary.refused
    );
    assert_eq!(
        summary.faults.agents_crashed, 0,
        "nobody obeyed a forged kill"
    );
    assert!(
        !read(&no_cert).opened,
        "a client without a certificate joined"
    );
    assert!(
        !read(&wrong_ca).opened,
        "a certificate of another CA was accepted"
    );
    // Nothing forged moved a robot: the run is the in-process one, tick for tick.
    let scenario = resolve(
        "circle",
        &ScenarioOptions {
            agents: Some(4),
            seed: 3,
            ..Default::default()
        },
    )
    .expect("circle");
    let spec = PolicySpec {
        kind: PolicyKind::OrcaIntent,
        comm: CommMode::Broadcast,
        shielded: false,
    };
    let (expected, _) = run_one(
        &scenario,
        &murmur_world::Channel::new(murmur_world::ChannelConfig::ideal(), 3),
        &murmur_world::Sensing::default(),
        spec,
        None,
    )
    .expect("in-process");
    let rec = recording::read(&s.out.join("recording.bin")).expect("recording.bin");
    assert_eq!(rec.trajectory().positions, expected.trajectory().positions);
    for d in [&s.out, &tls, &host3, &foreign] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Plain TCP beyond loopback is refused before anything starts, naming the risk.
#[test]
fn an_insecure_listen_beyond_loopback_is_refused() {
    let out = Command::new(common::binary("murmur-world"))
        .args([
            "--scenario",
            "circle",
            "--agents",
            "2",
            "--transport",
            "zenoh",
            "--zenoh-listen",
            "tcp/0.0.0.0:0",
        ])
        .output()
        .expect("murmur-world");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("plain TCP on a non-loopback address") && err.contains("--zenoh-insecure"),
        "{err}"
    );
}

/// Realtime across namespaces: plain TCP, mutual TLS over QUIC, and mutual TLS with a peer
/// holding robot 5's certificate flooding every other robot with 100 000 queries in its own
/// name. Prints RTT and deadline misses of the three (TLS's cost against TCP); the flood must
/// leave the swarm's RTT p99 and deadline misses within twice the clean TLS run's (plus a
/// floor for the noise of a 2-core machine). Without the router's request limit
/// (`zenoh_link::request_rate_limit`) the servers refused 93 099 of the flood and the swarm
/// still missed 404 deadlines (p99 28 ms against 15.6 ms): refusing costs the 2 cores too.
#[test]
fn a_query_flood_keeps_the_swarm_within_twice_a_clean_run() {
    let _alone = one_swarm_at_a_time();
    let mut h = Hosts::new("q", 50);
    let tls = certs(&h, "flood", 6);
    let run = |h: &mut Hosts, tag: &str, link: Link, flood: bool| -> (Summary, RogueReport) {
        let (s, world) = start_world(h, tag, link, 6, &[3, 4, 5], &REALTIME_WORLD);
        let report = flood.then(|| {
            let r = start_rogue(h, &s, "b", "flood", "flood", &tls, 5);
            assert!(
                wait_for(&r.with_extension("ready"), Duration::from_secs(30)),
                "the flooder did not connect"
            );
            r
        });
        for (id, side) in [(3, "a"), (4, "a"), (5, "b")] {
            start_remote(h, &s, 6, id, side, &REALTIME_AGENT);
        }
        let (code, summary) = finish(&s, world, Duration::from_secs(150));
        assert_eq!(code, Some(0), "{tag}: world failed:\n{}", world_log(&s));
        let r = report.map_or_else(RogueReport::default, |p| {
            assert!(wait_for(&p, Duration::from_secs(30)), "no flood report");
            serde_json::from_str(&std::fs::read_to_string(&p).expect("report")).expect("json")
        });
        let _ = std::fs::remove_dir_all(&s.out);
        (summary.expect("summary.json"), r)
    };
    let (tcp, _) = run(&mut h, "tcp", Link::Insecure, false);
    let (clean, _) = run(&mut h, "tls", Link::Tls(tls.clone()), false);
    let (flooded, r) = run(&mut h, "flood", Link::Tls(tls.clone()), true);
    show("plain TCP", &tcp);
    show("mutual TLS (QUIC)", &clean);
    show("mutual TLS + flood", &flooded);
    eprintln!("flood: {r:?}");
    assert!(r.flood_sent >= 10_000, "the flood ran: {r:?}");
    // The router passes ten a tick from the flooder to each robot (the rest it drops, which
    // only Zenoh's trace log shows); of those the servers answer one a tick and count the rest.
    assert!(
        flooded.refused.requests > 0 && flooded.refused.requests < r.flood_sent / 10,
        "the router held the flood back and the servers refused what passed: {:?}",
        flooded.refused
    );
    assert!(r.flood_replies <= 5, "one reply a tick at most: {r:?}");
    let p99 = |s: &Summary| s.latency_us.p99.unwrap_or(0);
    assert!(
        p99(&flooded) <= 2 * p99(&clean).max(2_000),
        "RTT p99 {} µs under the flood against {} µs clean",
        p99(&flooded),
        p99(&clean)
    );
    assert!(
        flooded.deadline_misses <= 2 * clean.deadline_misses.max(5),
        "deadline misses {} under the flood against {} clean",
        flooded.deadline_misses,
        clean.deadline_misses
    );
    let _ = std::fs::remove_dir_all(&tls);
}

/// One line of a run's figures for the test log (`--nocapture`): what the measured tests report.
fn show(name: &str, s: &Summary) {
    eprintln!(
        "{name}: ticks {}, RTT p50/p99/max {:?}/{:?}/{:?} µs, requests {} answered {} timed out {}, refused {}, deadline misses {}",
        s.ticks,
        s.latency_us.p50,
        s.latency_us.p99,
        s.latency_us.max,
        s.requests.sent,
        s.requests.answered,
        s.requests.timed_out,
        s.refused.requests,
        s.deadline_misses
    );
}
