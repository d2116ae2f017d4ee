//! A swarm across hosts: the world in one network namespace, agents in others, joined by veth
//! pairs and talking Zenoh (architecture §14). The namespaces, links and addresses (198.18.0.0/15,
//! the benchmarking range, with no route anywhere else) are made by the test and removed
//! afterwards, also when it fails. Needs root (`ip netns`); where namespaces cannot be made the
//! test fails and says why.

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

fn bin(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_murmur"))
        .parent()
        .expect("bin dir")
        .join(name)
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

/// A swarm's output directory and run id.
struct Swarm {
    out: PathBuf,
    run_id: String,
}

const PORT: u16 = 7447;

fn start_world(
    h: &mut Hosts,
    tag: &str,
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
        "--zenoh-listen",
        &format!("tcp/0.0.0.0:{PORT}"),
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
    args.extend(extra.iter().map(|s| s.to_string()));
    let log = std::fs::File::create(out.join("world.log")).expect("log");
    let world = Command::new("ip")
        .args(["netns", "exec", &h.ns("w")])
        .arg(bin("murmur-world"))
        .args(&args)
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .spawn()
        .expect("spawn world");
    (Swarm { out, run_id }, world)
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
        "--zenoh-connect",
        &format!("tcp/{}:{PORT}", h.world_addr(side)),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    let log = s.out.join(format!("remote-{id}.log"));
    h.spawn_in(side, &bin("murmur-agent"), &args, &log);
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
    use murmur_world::scenario::{ScenarioOptions, resolve};
    use murmur_world::swarm::recording;
    use murmur_world::{Channel, ChannelConfig};

    let mut h = Hosts::new("e", 10);
    let (s, world) = start_world(
        &mut h,
        "equal",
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
    assert_eq!(got.positions, expected.trajectory.positions, "positions");
    assert_eq!(got.final_status, expected.trajectory.final_status);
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
    eprintln!(
        "across namespaces: {} ticks, RTT p50/p99 {:?}/{:?} µs, {} requests: {} answered, {} out of range, {} lost, {} late",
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
}

/// A remote agent that dies (SIGKILL in its namespace) is counted as crashed, and so are a
/// local and a remote one killed by the world's --kill-agent; the run finishes.
#[test]
fn killed_agents_across_hosts_are_crashed_and_the_run_finishes() {
    let _alone = one_swarm_at_a_time();
    let mut h = Hosts::new("k", 20);
    let (s, world) = start_world(
        &mut h,
        "kill",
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
        let (s, world) = start_world(
            h,
            tag,
            6,
            &[2, 3, 4, 5],
            &[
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
            ],
        );
        for (id, side) in [(2, "a"), (3, "a"), (4, "b"), (5, "b")] {
            let flags = [
                "--policy",
                "orca-intent",
                "--comm",
                "broadcast",
                "--mode",
                "realtime",
            ];
            start_remote(
                h,
                &s,
                6,
                id,
                side,
                &[&flags[..], &["--comm-deadline-ms", "30"]].concat(),
            );
        }
        let (code, summary) = finish(&s, world, Duration::from_secs(150));
        assert_eq!(code, Some(0), "{tag}: world failed:\n{}", world_log(&s));
        let _ = std::fs::remove_dir_all(&s.out);
        summary.expect("summary.json")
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
    let show = |name: &str, s: &Summary| {
        eprintln!(
            "{name}: ticks {}, RTT p50/p99/max {:?}/{:?}/{:?} µs, timed out {} of {}, deadline misses {}",
            s.ticks,
            s.latency_us.p50,
            s.latency_us.p99,
            s.latency_us.max,
            s.requests.timed_out,
            s.requests.sent,
            s.deadline_misses
        );
    };
    show("clean", &clean);
    show("25 % loss", &lossy);
    show("200 kbit/s", &capped);
    let bad = |s: &Summary| s.requests.timed_out + s.deadline_misses;
    assert!(bad(&lossy) > bad(&clean), "25 % loss did not show");
    assert!(bad(&capped) > bad(&clean), "the rate cap did not show");
}
