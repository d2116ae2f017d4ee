//! The multi-process swarm as a user runs it: real `murmur`, `murmur-world` and `murmur-agent`
//! processes over iceoryx2, each test with its own run id (tests run in parallel).
//!
//! The binaries are looked up next to `murmur` (target/<profile>/); `cargo test --workspace`
//! builds them all. Tests b (NCR) and c (dropped replies) live with the agent's tests.

mod common;

use iceoryx2::prelude::*;
use murmur_agent::{PolicyKind, make_policy};
use murmur_protocol::{Action, AgentStatus, RunId, ipc as mipc};
use murmur_world::recording::{self, Recording};
use murmur_world::scenario::{ScenarioOptions, resolve};
use murmur_world::swarm::stats::Summary;
use murmur_world::{EpisodeOutcome, metrics, run_episode};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

fn world_bin() -> PathBuf {
    common::binary("murmur-world")
}

fn agent_bin() -> PathBuf {
    common::binary("murmur-agent")
}

/// A run id no other test (or test process) uses.
fn run_id(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    format!(
        "t{tag}-{}-{}-{nanos}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

fn out_dir(run: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("murmur-swarm-{run}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Pids of live processes (other than this one) whose command line mentions `run`.
fn processes_of(run: &str) -> Vec<u32> {
    let me = std::process::id();
    let mut pids = vec![];
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == me {
            continue;
        }
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline"))
            && String::from_utf8_lossy(&cmd).contains(run)
        {
            pids.push(pid);
        }
    }
    pids
}

/// `open()` until it succeeds, failing the test with `what` once `until` has passed.
fn retry_until<T, E>(until: Instant, what: &str, mut open: impl FnMut() -> Result<T, E>) -> T {
    loop {
        if let Ok(v) = open() {
            return v;
        }
        assert!(Instant::now() < until, "{what} did not appear");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn wait_for(child: &mut Child, limit: Duration, what: &str) -> ExitStatus {
    let until = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() >= until {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn output_within(mut cmd: Command, limit: Duration, what: &str) -> Output {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawning {what}: {e}"));
    let ho = common::drain(child.stdout.take().expect("stdout piped"));
    let he = common::drain(child.stderr.take().expect("stderr piped"));
    let status = wait_for(&mut child, limit, what);
    Output {
        status,
        stdout: ho.join().unwrap(),
        stderr: he.join().unwrap(),
    }
}

/// `murmur run ARGS --run-id RUN --out OUT`, with a time limit.
fn murmur_run(run: &str, out: &Path, args: &[&str]) -> Output {
    world_bin();
    agent_bin();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_murmur"));
    cmd.arg("run")
        .args(args)
        .args(["--run-id", run, "--out"])
        .arg(out);
    output_within(cmd, Duration::from_secs(180), "murmur run")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn assert_ok(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what}: {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        text(&o.stdout),
        text(&o.stderr)
    );
}

/// summary.json as JSON, for what the contract says of the file itself (its keys, their types).
fn summary_json(out: &Path) -> Value {
    let s = std::fs::read_to_string(out.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&s).expect("summary.json is JSON")
}

/// summary.json as the world wrote it.
fn summary(out: &Path) -> Summary {
    let s = std::fs::read_to_string(out.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&s).expect("summary.json parses as a Summary")
}

/// The same episode in this process: ORCA per agent, exactly as the in-process runner does it.
fn in_process(
    name: &str,
    options: &ScenarioOptions,
) -> (murmur_world::Scenario, murmur_world::EpisodeResult) {
    let scenario = resolve(name, options).unwrap();
    let n = scenario.agents.len();
    let mut policies: Vec<_> = (0..n as u32)
        .map(|i| make_policy(PolicyKind::Orca, i, None).expect("orca"))
        .collect();
    let result = run_episode(
        &scenario,
        &murmur_world::Channel::default(),
        &murmur_world::Sensing::default(),
        |obs, _| {
            policies[obs.agent_id as usize]
                .decide(obs)
                .map(|d| d.to_action(obs))
        },
    )
    .unwrap();
    (scenario, result)
}

/// Every tick's positions of the recording equal the in-process runner's, bit for bit.
fn assert_same_as_in_process(rec: &Recording, name: &str, options: &ScenarioOptions, s: &Summary) {
    let (scenario, expected) = in_process(name, options);
    assert_eq!(rec.scenario, scenario, "the swarm ran another scenario");
    let got = rec.trajectory();
    assert_eq!(
        got.positions.len(),
        expected.trajectory().positions.len(),
        "episode length differs from the in-process runner"
    );
    for (t, (a, b)) in got
        .positions
        .iter()
        .zip(&expected.trajectory().positions)
        .enumerate()
    {
        assert_eq!(a, b, "positions differ at tick {t}");
        assert_eq!(rec.frames[t].tick as usize, t);
    }
    assert_eq!(got.final_status, expected.trajectory().final_status);
    let m = metrics(std::slice::from_ref::<EpisodeOutcome>(&expected.outcome)).scores;
    assert_eq!(s.scores.sr, m.sr);
    assert_eq!(s.scores.cr, m.cr);
    assert_eq!(s.scores.tg_total, m.tg_total);
    assert_eq!(s.scores.tg_agent, m.tg_agent);
    assert_eq!(s.ticks, expected.outcome.ticks);
}

/// Keys summary.json has beyond the architecture §6 contract.
const EXTRA_SUMMARY_KEYS: &[&str] = &[
    "crashed",
    "decision_us",
    "comm_wait_us",
    "cycle_share_p99",
    "cpu",
    "wall_s",
    "startup_s",
    "ticking_s",
    "deadline_misses_by_tick",
    "refused",
    "sched",
    "phases_us",
    "ports",
    "channel",
    "sensing",
    "shield",
    "interrupted",
    "tls",
    "insecure",
];

/// (a) Lockstep ORCA over processes = the in-process runner, every tick, exactly.
#[test]
fn a_lockstep_orca_matches_the_in_process_runner_bit_for_bit() {
    let run = run_id("a");
    let out = out_dir(&run);
    let o = murmur_run(
        &run,
        &out,
        &[
            "--scenario",
            "circle",
            "--agents",
            "8",
            "--policy",
            "orca",
            "--comm",
            "none",
            "--mode",
            "lockstep",
            "--seed",
            "3",
        ],
    );
    assert_ok(&o, "murmur run");
    assert!(text(&o.stdout).contains("| circle | 8 | orca | none | lockstep |"));
    let s = summary_json(&out);
    let mut keys: Vec<&str> = s.as_object().unwrap().keys().map(String::as_str).collect();
    keys.sort();
    let mut want: Vec<&str> = common::DESIGN_KEYS
        .iter()
        .chain(EXTRA_SUMMARY_KEYS)
        .copied()
        .collect();
    want.sort();
    assert_eq!(keys, want, "summary.json keys");
    // Every agent said in its ready sample what its threads got: lockstep's default --sched
    // is the default class, so every thread stayed in it.
    assert_eq!(s["sched"]["requested"], "default");
    for side in ["server", "requester"] {
        assert_eq!(s["sched"][side], serde_json::json!({"normal": 8}), "{side}");
    }
    for k in ["sent", "answered", "dropped", "timed_out", "gone"] {
        assert!(s["requests"][k].is_u64(), "requests.{k}");
    }
    for k in ["observations", "requests", "replies", "total", "broadcast"] {
        assert!(s["bytes_per_tick"][k].is_f64(), "bytes_per_tick.{k}");
    }
    let s = summary(&out);
    assert_eq!(s.deadline_misses, 0);
    assert_eq!(s.faults.agents_crashed, 0);
    let rec = recording::read(&out.join("recording.bin")).unwrap();
    let options = ScenarioOptions {
        agents: Some(8),
        seed: 3,
        ..Default::default()
    };
    assert_same_as_in_process(&rec, "circle", &options, &s);
    assert!(out.join("trajectory.png").is_file(), "trajectory.png drawn");
    for i in 0..8 {
        assert!(out.join(format!("agent-{i}.log")).is_file());
    }
    assert!(processes_of(&run).is_empty(), "processes of the run left");

    // `murmur replay` draws the same recording again.
    let png = out.join("again.png");
    let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .arg("replay")
        .arg(&out)
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    assert_ok(&o, "murmur replay");
    assert!(png.is_file());
    let _ = std::fs::remove_dir_all(&out);
}

/// (a2) `--subgoals` reaches the world process: on the narrow map its lockstep ORCA swarm is
/// the in-process runner with subgoals, bit for bit, and not the one without them.
#[test]
fn a2_subgoals_reach_the_world_process() {
    let run = run_id("a2");
    let out = out_dir(&run);
    let o = murmur_run(
        &run,
        &out,
        &[
            "--scenario",
            "narrow",
            "--subgoals",
            "--policy",
            "orca",
            "--comm",
            "none",
            "--seed",
            "3",
        ],
    );
    assert_ok(&o, "murmur run --subgoals");
    assert!(text(&o.stdout).contains("subgoals=on"));
    let s = summary(&out);
    let rec = recording::read(&out.join("recording.bin")).unwrap();
    let options = ScenarioOptions {
        seed: 3,
        subgoals: true,
        ..Default::default()
    };
    assert_same_as_in_process(&rec, "narrow", &options, &s);
    let (_, paper) = in_process(
        "narrow",
        &ScenarioOptions {
            subgoals: false,
            ..options
        },
    );
    assert_ne!(
        rec.trajectory().positions,
        paper.trajectory().positions,
        "the subgoals changed nothing"
    );
    assert!(processes_of(&run).is_empty(), "processes of the run left");
    let _ = std::fs::remove_dir_all(&out);
}

/// (d) An agent SIGKILLed at tick 20 is reported crashed, the others finish, nothing of the
/// run is left, and the same run id starts again.
#[test]
fn d_killed_agent_is_crashed_others_finish_and_the_run_id_is_reusable() {
    let run = run_id("d");
    let out = out_dir(&run);
    let args = [
        "--scenario",
        "circle",
        "--agents",
        "6",
        "--policy",
        "orca",
        "--comm",
        "none",
        "--seed",
        "1",
    ];
    let mut with_kill = args.to_vec();
    with_kill.extend(["--kill-agent", "3@20"]);
    let o = murmur_run(&run, &out, &with_kill);
    assert_ok(&o, "murmur run --kill-agent 3@20");
    let s = summary(&out);
    assert_eq!(s.faults.agents_killed, 1);
    assert_eq!(s.faults.agents_crashed, 1);
    assert_eq!(s.scores.crashed, 1.0 / 6.0);
    assert_eq!(s.scores.cr, 0.0, "a crash is not a collision");
    let rec = recording::read(&out.join("recording.bin")).unwrap();
    let last = rec.frames.last().unwrap();
    assert!(
        u64::from(last.tick) < 500,
        "the episode finished before the limit"
    );
    for (i, &st) in last.statuses.iter().enumerate() {
        let st = AgentStatus::from_u32(u32::from(st)).unwrap();
        if i == 3 {
            assert_eq!(st, AgentStatus::Crashed);
        } else {
            assert!(
                st.is_final() && st != AgentStatus::Crashed,
                "agent {i}: {st:?}"
            );
        }
    }
    // Agent 3 stands still from tick 20 on.
    let at20 = rec.frames[20].positions[3];
    assert!(rec.frames[20..].iter().all(|f| f.positions[3] == at20));
    assert!(processes_of(&run).is_empty(), "processes of the run left");

    let out2 = out_dir(&format!("{run}-again"));
    let o = murmur_run(&run, &out2, &args);
    assert_ok(&o, "second run with the same run id");
    assert_eq!(summary(&out2).scores.crashed, 0.0);
    assert!(processes_of(&run).is_empty());
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&out2);
}

/// (e) SIGKILL of the world: every agent of its run is gone within 3 s, and the run id can be
/// used again (stale shared memory is cleaned).
#[test]
fn e_agents_do_not_outlive_a_killed_world() {
    let run = run_id("e");
    let out = out_dir(&run);
    let agent = agent_bin();
    let mut world = Command::new(world_bin())
        .args([
            "--scenario",
            "circle",
            "--agents",
            "6",
            "--policy",
            "orca",
            "--comm",
            "none",
            "--mode",
            "realtime",
            "--run-id",
            &run,
        ])
        .arg("--out")
        .arg(&out)
        .arg("--agent-bin")
        .arg(&agent)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until all six agents run and a few realtime ticks (100 ms each) have passed.
    let until = Instant::now() + Duration::from_secs(20);
    while processes_of(&run).len() < 7 {
        assert!(Instant::now() < until, "the agents did not start");
        assert!(world.try_wait().unwrap().is_none(), "the world ended early");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(800));
    assert!(world.try_wait().unwrap().is_none(), "the world ended early");
    world.kill().unwrap(); // SIGKILL
    world.wait().unwrap();
    let killed = Instant::now();
    loop {
        let left = processes_of(&run);
        if left.is_empty() {
            break;
        }
        assert!(
            killed.elapsed() < Duration::from_secs(3),
            "agents still alive 3 s after the world's SIGKILL: {left:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let out2 = out_dir(&format!("{run}-again"));
    let o = murmur_run(
        &run,
        &out2,
        &[
            "--scenario",
            "circle",
            "--agents",
            "4",
            "--policy",
            "orca",
            "--comm",
            "none",
        ],
    );
    assert_ok(&o, "a run with the id of the killed world");
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&out2);
}

/// (f) Two swarms at once, with different run ids, both complete with the right results.
#[test]
fn f_two_swarms_at_once_do_not_meet() {
    let runs = [run_id("f1"), run_id("f2")];
    let outs: Vec<PathBuf> = runs.iter().map(|r| out_dir(r)).collect();
    let seeds = ["5", "6"];
    let handles: Vec<_> = (0..2)
        .map(|k| {
            let (run, out, seed) = (runs[k].clone(), outs[k].clone(), seeds[k]);
            std::thread::spawn(move || {
                murmur_run(
                    &run,
                    &out,
                    &[
                        "--scenario",
                        "circle",
                        "--agents",
                        "5",
                        "--policy",
                        "orca",
                        "--comm",
                        "none",
                        "--seed",
                        seed,
                    ],
                )
            })
        })
        .collect();
    for (k, h) in handles.into_iter().enumerate() {
        let o = h.join().unwrap();
        assert_ok(&o, &format!("swarm {k}"));
        let s = summary(&outs[k]);
        let rec = recording::read(&outs[k].join("recording.bin")).unwrap();
        let options = ScenarioOptions {
            agents: Some(5),
            seed: seeds[k].parse().unwrap(),
            ..Default::default()
        };
        assert_same_as_in_process(&rec, "circle", &options, &s);
        assert!(processes_of(&runs[k]).is_empty());
        let _ = std::fs::remove_dir_all(&outs[k]);
    }
}

/// (g) An agent's action service takes exactly one publisher: with a real agent holding it, a
/// second one (from this process) is refused. The world (`--no-spawn`, waiting for the agent
/// that never comes) then fails with the missing id, and the hand-started agent exits.
#[test]
fn g_second_publisher_on_an_action_service_is_refused() {
    let run = run_id("g");
    let out = out_dir(&run);
    let mut world = Command::new(world_bin())
        .args([
            "--scenario",
            "circle",
            "--agents",
            "2",
            "--policy",
            "orca",
            "--comm",
            "none",
            "--no-spawn",
            "--ready-timeout-s",
            "8",
            "--run-id",
            &run,
        ])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let cfg = mipc::config(2);
    let rid = RunId::new(&run).unwrap();
    let node = mipc::node("swarm-test", &cfg).unwrap();
    let name = mipc::service_name(&rid.action(0)).unwrap();
    // The world creates the services first; agents open them.
    let until = Instant::now() + Duration::from_secs(10);
    let service = retry_until(until, "the world's services", || {
        node.service_builder(&name)
            .publish_subscribe::<Action>()
            .open()
    });
    // ... and the control event last: once it exists, all of them do.
    let control = mipc::service_name(&rid.control()).unwrap();
    while node.service_builder(&control).event().open().is_err() {
        assert!(
            Instant::now() < until,
            "the world's control service did not appear"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut agent = Command::new(agent_bin())
        .args([
            "--run-id", &run, "--id", "0", "--agents", "2", "--policy", "orca", "--comm", "none",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    while service.dynamic_config().number_of_publishers() < 1 {
        assert!(
            Instant::now() < until,
            "agent 0 did not create its publisher"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = service.publisher_builder().create();
    assert!(
        second.is_err(),
        "a second publisher on agent 0's action service was accepted"
    );
    drop(second);
    drop(service);
    drop(node);

    let status = wait_for(
        &mut world,
        Duration::from_secs(30),
        "murmur-world --no-spawn",
    );
    let mut err = String::new();
    std::io::Read::read_to_string(&mut world.stderr.take().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("missing ids 1"), "{err}");
    // The hand-started agent is told to shut down (or sees the world gone) and exits.
    wait_for(&mut agent, Duration::from_secs(5), "hand-started agent 0");
    assert!(processes_of(&run).is_empty());
    let _ = std::fs::remove_dir_all(&out);
}

/// (h) Bad input exits 2, names the flag or field and the value, and spawns nothing.
#[test]
fn h_bad_input_exits_2_naming_the_field_and_spawns_nothing() {
    let cases: &[(&[&str], &str)] = &[
        (&["--drop-replies", "1.5"], "--drop-replies = 1.5"),
        (
            &["--channel", "disk:-1"],
            "--channel = disk:-1: range_m = -1",
        ),
        (
            &["--channel", "/nonexistent/radio.toml"],
            "/nonexistent/radio.toml",
        ),
        (&["--kill-agent", "9@3"], "--kill-agent = 9@3"),
        (&["--kill-agent", "x"], "--kill-agent = x"),
        (&["--dt-ms", "0"], "--dt-ms = 0"),
        (&["--policy", "nope"], "--policy = nope"),
        (&["--radius=-1"], "--radius = -1"),
        (&["--mode", "sometimes"], "sometimes"),
        (
            &["--agent-bin", "/nonexistent/agent"],
            "--agent-bin = /nonexistent/agent",
        ),
    ];
    for (extra, needle) in cases {
        for front in ["murmur", "murmur-world"] {
            let run = run_id("h");
            let out = out_dir(&run);
            let mut cmd = if front == "murmur" {
                let mut c = Command::new(env!("CARGO_BIN_EXE_murmur"));
                c.arg("run");
                c
            } else {
                Command::new(world_bin())
            };
            cmd.args(["--scenario", "circle", "--agents", "4"])
                .args(*extra)
                .args(["--run-id", &run, "--out"])
                .arg(&out);
            let o = output_within(cmd, Duration::from_secs(30), front);
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{front} {extra:?}: {err}");
            assert!(
                err.contains(needle),
                "{front} {extra:?}: `{needle}` not in: {err}"
            );
            assert!(
                !out.exists(),
                "{front} {extra:?}: created {}",
                out.display()
            );
            assert!(processes_of(&run).is_empty());
        }
    }
    let run = run_id("h");
    let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .args(["run", "--scenario", "circle", "--run-id", "a b"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("--run-id: run id `a b`"),
        "{}",
        text(&o.stderr)
    );
    assert!(processes_of(&run).is_empty());
    let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .args(["replay", "/nonexistent/run"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("/nonexistent/run"));
}

/// (i) A peer killed in lockstep costs nothing: the world announces it gone, requests to it
/// return at once as `gone` (they used to wait out the 2 s lockstep deadline every tick: this
/// run took 259 s), and every request is counted exactly once.
#[test]
fn i_a_dead_peer_in_lockstep_costs_nothing() {
    let run = run_id("i");
    let out = out_dir(&run);
    let started = Instant::now();
    let o = murmur_run(
        &run,
        &out,
        &[
            "--scenario",
            "circle",
            "--agents",
            "8",
            "--policy",
            "orca-intent",
            "--comm",
            "selective",
            "--mode",
            "lockstep",
            "--kill-agent",
            "3@100",
        ],
    );
    let wall = started.elapsed();
    assert_ok(&o, "murmur run --kill-agent 3@100 (lockstep)");
    assert!(wall < Duration::from_secs(15), "took {wall:?}");
    let s = summary(&out);
    let r = &s.requests;
    assert!(
        r.gone > 0,
        "requests to the dead peer counted as gone: {r:?}"
    );
    assert_eq!(r.timed_out, 0, "nothing waited out its deadline: {r:?}");
    assert_eq!(r.sent, r.answered + r.dropped + r.timed_out + r.gone);
    assert_eq!(s.faults.agents_crashed, 1);
    assert!(processes_of(&run).is_empty(), "processes of the run left");
    let _ = std::fs::remove_dir_all(&out);
}

/// Open descriptors of process `pid`.
fn fd_count(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

/// (j) A rogue process of the same user floods agent 0's message service with garbage
/// requests (wrong versions, its own id, ids outside the swarm, thousands of made-up
/// requesters): the run finishes, the garbage is counted as refused, and agent 0's
/// descriptors stay bounded (made-up ids once cost one event service each).
#[test]
fn j_garbage_requests_from_a_rogue_process_are_refused_and_cost_nothing() {
    let run = run_id("j");
    let out = out_dir(&run);
    let mut world = Command::new(world_bin())
        .args([
            "--scenario",
            "circle",
            "--agents",
            "4",
            "--policy",
            "orca-intent",
            "--comm",
            "selective",
            "--mode",
            "realtime",
            "--run-id",
            &run,
        ])
        .arg("--out")
        .arg(&out)
        .arg("--agent-bin")
        .arg(agent_bin())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let cfg = mipc::config(4);
    let rid = RunId::new(&run).unwrap();
    let node = mipc::node("rogue", &cfg).unwrap();
    let name = mipc::service_name(&rid.msg(0)).unwrap();
    let until = Instant::now() + Duration::from_secs(20);
    let service = retry_until(until, "agent 0's message service", || {
        node.service_builder(&name)
            .request_response::<murmur_protocol::MsgRequest, murmur_protocol::MsgReply>()
            .open()
    });
    let client = service.client_builder().create().unwrap();
    let wake = node
        .service_builder(&name)
        .event()
        .open()
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let agent0 = processes_of(&run)
        .into_iter()
        .find(|&p| {
            std::fs::read(format!("/proc/{p}/cmdline"))
                .is_ok_and(|c| String::from_utf8_lossy(&c).contains("--id\u{0}0\u{0}"))
        })
        .expect("agent 0's process");
    // Agent 0 opens its peers' ports at start-up (realtime) after its server is up: measure
    // once its descriptors have settled (unchanged over 0.3 s, bounded by 10 s).
    let settle_until = Instant::now() + Duration::from_secs(10);
    let mut fds_before = fd_count(agent0);
    let mut unchanged = 0;
    while unchanged < 3 && Instant::now() < settle_until {
        std::thread::sleep(Duration::from_millis(100));
        let n = fd_count(agent0);
        unchanged = if n == fds_before { unchanged + 1 } else { 0 };
        fds_before = n;
    }
    let mut sent = 0u32;
    let mut max_fds = fds_before;
    let flood_until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < flood_until && sent < 20_000 {
        let k = sent;
        let request = murmur_protocol::MsgRequest {
            version: if k.is_multiple_of(7) {
                99
            } else {
                murmur_protocol::PROTOCOL_VERSION
            },
            requester: match k % 3 {
                0 => 0,            // the server's own id
                1 => 4 + k,        // made-up ids beyond the swarm
                _ => u32::MAX - k, // huge ids
            },
            tick: k,
        };
        // Pending responses that nobody answers fill the client's buffer; drop them.
        if let Ok(p) = client.send_copy(request) {
            drop(p);
        }
        let _ = wake.notify();
        sent += 1;
        if sent.is_multiple_of(500) {
            max_fds = max_fds.max(fd_count(agent0));
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    drop(client);
    drop(wake);
    drop(service);
    drop(node);
    let status = wait_for(&mut world, Duration::from_secs(120), "murmur-world");
    assert!(status.success(), "the run finished: {status:?}");
    let s = summary(&out);
    let refused = s.refused.requests;
    eprintln!(
        "rogue: {sent} garbage requests sent, {refused} refused by the servers; agent 0 fds {fds_before} -> max {max_fds}; requests {:?}",
        s.requests
    );
    assert!(
        refused > 0,
        "garbage requests counted as refused ({sent} sent)"
    );
    assert!(
        max_fds <= fds_before + 16,
        "agent 0's descriptors grew from {fds_before} to {max_fds} under {sent} garbage requests"
    );
    assert!(processes_of(&run).is_empty(), "processes of the run left");
    let _ = std::fs::remove_dir_all(&out);
}

/// `murmur run` of a 4-agent ORCA circle in realtime (about 16 s of wall time), to be signalled.
fn realtime_circle4(run: &str, out: &Path) -> Command {
    world_bin();
    agent_bin();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_murmur"));
    cmd.args([
        "run",
        "--scenario",
        "circle",
        "--agents",
        "4",
        "--policy",
        "orca",
        "--comm",
        "none",
        "--mode",
        "realtime",
        "--seed",
        "1",
        "--run-id",
        run,
        "--out",
    ])
    .arg(out)
    .stdout(Stdio::null());
    cmd
}

/// The pid of agent `id`'s process of the run, once it is there.
fn agent_process(run: &str, id: u32) -> Option<u32> {
    processes_of(run).into_iter().find(|&p| {
        std::fs::read(format!("/proc/{p}/cmdline")).is_ok_and(|c| {
            let c = String::from_utf8_lossy(&c);
            c.contains("murmur-agent") && c.contains(&format!("--id\u{0}{id}\u{0}"))
        })
    })
}

/// The pid of the run's world process, once it is there.
fn world_process(run: &str) -> Option<u32> {
    processes_of(run).into_iter().find(|&p| {
        std::fs::read(format!("/proc/{p}/comm"))
            .is_ok_and(|c| String::from_utf8_lossy(&c).trim() == "murmur-world")
    })
}

/// Issue 35: a pause is not a crash. SIGSTOP then SIGCONT (Ctrl-Z and `fg`, `docker pause`, a
/// debugger) interrupts the blocked iceoryx2 waits with EINTR; a realtime run whose agent, and
/// then whose world, is paused for a while still finishes with exit 0, nobody crashed, and the
/// pause shows only as missed deadlines.
#[test]
fn k_a_paused_agent_or_world_is_not_a_crash() {
    let run = run_id("k");
    let out = out_dir(&run);
    let mut cmd = realtime_circle4(&run, &out);
    cmd.stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("spawn murmur run");
    let until = Instant::now() + Duration::from_secs(20);
    let world = || world_process(&run);
    let a1 = retry_until(until, "agent 1's process", || {
        agent_process(&run, 1).ok_or(())
    });
    let w = retry_until(until, "the world's process", || world().ok_or(()));
    // Let the episode start ticking, then pause agent 1 for 0.3 s and the world for 0.5 s.
    std::thread::sleep(Duration::from_secs(2));
    common::pause(&[(a1, 300), (w, 500)], 500);
    let err = common::drain(child.stderr.take().expect("stderr"));
    let status = wait_for(&mut child, Duration::from_secs(120), "murmur run");
    let err = text(&err.join().unwrap_or_default());
    assert!(status.success(), "murmur run after pauses: {status}\n{err}");
    let s = summary(&out);
    assert_eq!(s.faults.agents_crashed, 0, "{err}");
    assert_eq!(s.scores.crashed, 0.0);
    assert!(!s.interrupted);
    // The paused world missed the cycle it was stopped in (every agent's action of that tick
    // came late or not at all). Whether the robots then still arrive is the policy's business:
    // four ORCA robots that all stood still for one tick can jam at the centre (seen here).
    assert!(s.deadline_misses > 0, "the pause left no trace: {err}");
    assert!(processes_of(&run).is_empty(), "processes of the run left");
    let _ = std::fs::remove_dir_all(&out);
}

/// Issue 35: Ctrl-C (and SIGTERM) of a running swarm takes the interrupted path: the agents are
/// stopped, the ticks that ran are written (summary.json marked `interrupted`, recording.bin),
/// and `murmur run` exits 130 (143 after SIGTERM, as a shell reports either). It used to exit
/// 1 with nothing written.
#[test]
fn l_ctrl_c_of_a_running_swarm_writes_what_ran_and_exits_130() {
    for (signal, code, tag) in [(libc::SIGINT, 130, "l"), (libc::SIGTERM, 143, "lt")] {
        let run = run_id(tag);
        let out = out_dir(&run);
        let mut cmd = realtime_circle4(&run, &out);
        let mut child = cmd.stderr(Stdio::null()).spawn().expect("spawn murmur run");
        let until = Instant::now() + Duration::from_secs(20);
        retry_until(until, "the world's process", || {
            world_process(&run).ok_or(())
        });
        std::thread::sleep(Duration::from_secs(4));
        // SAFETY: plain kill(2) on our own child.
        unsafe { libc::kill(child.id() as i32, signal) };
        let status = wait_for(
            &mut child,
            Duration::from_secs(30),
            "murmur run after the signal",
        );
        assert_eq!(status.code(), Some(code), "signal {signal}: {status}");
        let s = summary(&out);
        assert!(s.interrupted);
        assert!(s.ticks > 0 && s.ticks < 150, "ticks {}", s.ticks);
        let rec = recording::read(&out.join("recording.bin")).expect("recording.bin written");
        assert_eq!(rec.frames.len(), s.ticks as usize + 1);
        let until = Instant::now() + Duration::from_secs(5);
        while !processes_of(&run).is_empty() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(50));
        }
        assert!(processes_of(&run).is_empty(), "processes of the run left");
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// Issue 35: long pauses, in both tick modes over both transports: agent 1 stopped for 3 s,
/// then the world for 1 s. Nobody is counted crashed and the run ends normally; in realtime
/// the pauses show as deadline misses, in lockstep as nothing but time.
fn paused_for_seconds(transport: &str, tag: &str) {
    for mode in ["realtime", "lockstep"] {
        let run = run_id(&format!("{tag}{}", &mode[..1]));
        let out = out_dir(&run);
        world_bin();
        agent_bin();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_murmur"));
        cmd.args([
            "run",
            "--scenario",
            "circle",
            "--agents",
            "4",
            "--policy",
            "orca",
            "--comm",
            "none",
            "--mode",
            mode,
            "--seed",
            "1",
            "--transport",
            transport,
            "--run-id",
        ])
        .arg(&run)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
        if mode == "lockstep" {
            // Lockstep runs faster than the pauses; slow ticks keep it going through them.
            cmd.args(["--speed", "0.2"]);
        }
        let mut child = cmd.spawn().expect("spawn murmur run");
        let until = Instant::now() + Duration::from_secs(20);
        let a1 = retry_until(until, "agent 1's process", || {
            agent_process(&run, 1).ok_or(())
        });
        let w = retry_until(until, "the world's process", || {
            world_process(&run).ok_or(())
        });
        std::thread::sleep(Duration::from_millis(500));
        common::pause(&[(a1, 3000), (w, 1000)], 300);
        let err = common::drain(child.stderr.take().expect("stderr"));
        let status = wait_for(&mut child, Duration::from_secs(180), "murmur run");
        let err = text(&err.join().unwrap_or_default());
        assert!(status.success(), "{transport} {mode}: {status}\n{err}");
        let s = summary(&out);
        assert_eq!(s.faults.agents_crashed, 0, "{transport} {mode}: {err}");
        assert!(!s.interrupted);
        if mode == "realtime" {
            assert!(
                s.deadline_misses > 0,
                "{transport}: the pauses left no trace"
            );
        }
        assert!(processes_of(&run).is_empty(), "processes of the run left");
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn k2_long_pauses_over_iceoryx2_are_not_crashes() {
    paused_for_seconds("iceoryx2", "k2");
}

#[test]
fn k3_long_pauses_over_zenoh_are_not_crashes() {
    paused_for_seconds("zenoh", "k3");
}
