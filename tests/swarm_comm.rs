//! Messaging across real processes: link choices show in NCR, the channel's losses are counted,
//! and a lossy, delayed, budgeted channel gives the same run in lockstep as in-process.

mod common;

use murmur_world::swarm::stats::Summary;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The scenario every swarm of [`swarm_at`] runs, resolved here for the in-process runner.
fn circle6() -> murmur_world::Scenario {
    use murmur_world::scenario::{ScenarioOptions, resolve};
    resolve(
        "circle",
        &ScenarioOptions {
            agents: Some(6),
            seed: 3,
            ..Default::default()
        },
    )
    .expect("circle resolves")
}

/// Asserts that the swarm whose output is `out` made exactly the moves of the in-process
/// runner (`murmur eval`'s) for `kind` with `comm` under `channel`, tick for tick; returns the
/// in-process episode for its counts.
fn same_moves_as_in_process(
    out: &Path,
    kind: murmur_agent::PolicyKind,
    comm: murmur_agent::CommMode,
    channel: &murmur_world::Channel,
) -> murmur_world::EpisodeResult {
    use murmur::eval::{PolicySpec, run_one};
    let spec = PolicySpec {
        kind,
        comm,
        shielded: false,
    };
    let (expected, _) = run_one(
        &circle6(),
        channel,
        &murmur_world::Sensing::default(),
        spec,
        None,
    )
    .expect("in-process episode");
    let rec = murmur_world::recording::read(&out.join("recording.bin")).expect("recording.bin");
    let got = rec.trajectory();
    assert_eq!(
        got.positions.len(),
        expected.trajectory().positions.len(),
        "{kind} {comm}: episode length differs"
    );
    for (t, (a, b)) in got
        .positions
        .iter()
        .zip(&expected.trajectory().positions)
        .enumerate()
    {
        assert_eq!(a, b, "{kind} {comm}: positions differ at tick {t}");
    }
    assert_eq!(got.final_status, expected.trajectory().final_status);
    expected
}

fn swarm(tag: &str, extra: &[&str]) -> Summary {
    swarm_at(tag, extra).0
}

/// Runs a 6-agent circle (seed 3; lockstep unless `extra` sets `--mode`) with `extra` flags;
/// its summary and output dir.
fn swarm_at(tag: &str, extra: &[&str]) -> (Summary, PathBuf) {
    let out = std::env::temp_dir().join(format!("murmur-comm-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run_id = format!("tc-{}-{tag}", std::process::id());
    let mode = if extra.contains(&"--mode") {
        &[][..]
    } else {
        &["--mode", "lockstep"][..]
    };
    let mut args = vec![
        "--scenario",
        "circle",
        "--agents",
        "6",
        "--seed",
        "3",
        "--run-id",
        &run_id,
        "--out",
        out.to_str().expect("utf-8 path"),
    ];
    args.extend_from_slice(mode);
    args.extend_from_slice(extra);
    let o = Command::new(common::binary("murmur-world"))
        .args(&args)
        .output()
        .expect("spawn murmur-world");
    assert!(
        o.status.success(),
        "murmur-world {args:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    (
        serde_json::from_str(&text).expect("summary.json parses as a Summary"),
        out,
    )
}

/// NCR, which every run with neighbours has.
fn ncr(s: &Summary) -> f64 {
    s.scores.ncr.expect("ncr: no agent had a neighbour")
}

#[test]
fn ncr_follows_the_comm_mode() {
    let selective = swarm("sel", &["--policy", "orca-intent", "--comm", "selective"]);
    // Lockstep does not depend on machine load, even for policies that talk; nor on when the
    // agents close and reopen their ports (here after a single tick unasked), nor on who
    // answers requests: by default the decision thread from its waits, with `--sched realtime`
    // a server thread (in SCHED_FIFO where allowed).
    let again = swarm(
        "sel2",
        &[
            "--policy",
            "orca-intent",
            "--comm",
            "selective",
            "--port-idle-ticks",
            "1",
            "--sched",
            "realtime",
        ],
    );
    let same = |s: &Summary| {
        (
            s.ticks,
            s.scores.ncr,
            s.scores.tg_total,
            s.scores.path_ratio,
        )
    };
    assert_eq!(
        same(&selective),
        same(&again),
        "ticks, ncr, tg_total or path_ratio differ between identical lockstep runs"
    );
    assert_eq!(selective.requests, again.requests);
    // Every peer asked had its ports opened on the way (none were open at start-up in
    // lockstep), and ports unasked for a tick were closed.
    assert!(selective.ports.opened > 0, "{:?}", selective.ports);
    assert!(selective.ports.open_us.p50.is_some());
    assert!(again.ports.closed > 0, "{:?}", again.ports);
    assert!(again.ports.opened >= selective.ports.opened);
    assert!(again.ports.closed <= again.ports.opened);
    let broadcast = swarm("bc", &["--policy", "orca-intent", "--comm", "broadcast"]);
    let none = swarm("none", &["--policy", "orca-intent", "--comm", "none"]);
    let selective_ncr = ncr(&selective);
    assert!(
        selective_ncr > 0.0 && selective_ncr < 1.0,
        "selective NCR {selective_ncr}"
    );
    assert_eq!(ncr(&broadcast), 1.0);
    assert_eq!(ncr(&none), 0.0);
    assert_eq!(none.requests.sent, 0);
    // Without faults every request is answered in lockstep (on the first tick without a
    // message, as nobody has one yet).
    assert_eq!(broadcast.requests.sent, broadcast.requests.answered);
    assert_eq!(broadcast.requests.timed_out, 0);
}

#[test]
fn dropped_replies_are_counted_and_the_swarm_finishes() {
    let s = swarm(
        "drop",
        &[
            "--policy",
            "orca-intent",
            "--comm",
            "broadcast",
            "--drop-replies",
            "0.3",
            "--comm-deadline-ms",
            "5",
        ],
    );
    // --drop-replies is the channel's uniform loss, stated with the results.
    assert_eq!((s.channel.config.loss, s.channel.seed), (0.3, 3));
    let r = &s.requests;
    let sent = r.sent as f64;
    assert!(sent > 1000.0, "enough requests to judge the rate: {sent}");
    let rate = r.lost as f64 / sent;
    // Binomial: σ = √(0.3·0.7/n) < 0.015 for n > 1000; allow 4σ.
    assert!(
        (rate - 0.3).abs() < 0.06,
        "lost {} of {sent} = {rate}",
        r.lost
    );
    // In lockstep a lost request is not sent at all (time is simulated): nothing waits out
    // its deadline, and every loss is the channel's.
    assert_eq!(r.dropped, r.lost);
    assert_eq!((r.out_of_range, r.late, r.over_budget), (0, 0, 0));
    // Each request counted once (the world refuses actions whose counters do not add up).
    assert_eq!(
        r.sent,
        r.answered + r.dropped + r.timed_out + r.gone,
        "{r:?}"
    );
    // A request to a peer whose service is momentarily full would count as gone.
    assert!(
        r.timed_out + r.gone <= (sent * 0.001) as u64,
        "{} timed out, {} gone",
        r.timed_out,
        r.gone
    );
    assert!(s.refused.actions.is_empty(), "{:?}", s.refused.actions);
    assert!(s.ticks > 0);
}

/// Lockstep over processes equals the in-process runner under a channel that loses (by
/// range and at random), delays past the deadline and caps the bandwidth: the verdicts are the
/// world's, so both runtimes enact the same ones, move for move and count for count.
#[test]
fn a_lossy_delayed_budgeted_channel_gives_the_same_run_in_lockstep_and_in_process() {
    use murmur_agent::{CommMode, PolicyKind};
    use murmur_world::{Channel, ChannelConfig};

    let dir = std::env::temp_dir().join(format!("murmur-channel-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let file = dir.join("harsh.toml");
    // 40 kbit/s = 3 exchanges of 1248 bits per 0.1 s tick; delays 5–30 ms against the 20 ms
    // deadline: 40 % late.
    std::fs::write(
        &file,
        "model = \"disk\"\nrange_m = 7.0\nloss = 0.2\nbandwidth_kbit_s = 40.0\n\
         [delay]\nbase_ms = 5.0\njitter = \"uniform\"\njitter_ms = 25.0\n",
    )
    .expect("channel file");
    let file = file.to_str().expect("utf-8 path");
    let channel = Channel::new(
        ChannelConfig::resolve(file).expect("channel file parses"),
        3,
    );
    for kind in [PolicyKind::OrcaIntent, PolicyKind::Learned] {
        let (s, out) = swarm_at(
            &format!("harsh-{kind}"),
            &[
                "--policy",
                kind.name(),
                "--comm",
                "broadcast",
                "--channel",
                file,
            ],
        );
        let expected = same_moves_as_in_process(&out, kind, CommMode::Broadcast, &channel);
        let (r, l) = (&s.requests, &expected.outcome.links);
        assert_eq!(
            (
                r.sent,
                r.answered,
                r.out_of_range,
                r.lost,
                r.late,
                r.over_budget
            ),
            (
                l.sent,
                l.answered,
                l.out_of_range,
                l.lost,
                l.late,
                l.over_budget
            ),
            "{kind}: counts by cause"
        );
        assert!(
            r.out_of_range > 0 && r.lost > 0 && r.late > 0 && r.over_budget > 0,
            "{kind}: every cause shows: {r:?}"
        );
        assert_eq!((r.timed_out, r.gone), (0, 0), "{kind}");
        assert_eq!(s.channel.budget_per_tick, Some(3));
        let _ = std::fs::remove_dir_all(&out);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Over Zenoh (the world a router on loopback TCP, every agent a client) a lockstep swarm
/// makes exactly the moves of the in-process runner, as over iceoryx2: the transport changes
/// how the bytes travel, not what they say.
#[test]
fn a_lockstep_swarm_over_zenoh_equals_the_in_process_runner() {
    use murmur_agent::{CommMode, PolicyKind};

    for kind in [PolicyKind::OrcaIntent, PolicyKind::Learned] {
        let (s, out) = swarm_at(
            &format!("zenoh-{kind}"),
            &[
                "--policy",
                kind.name(),
                "--comm",
                "broadcast",
                "--transport",
                "zenoh",
            ],
        );
        let channel = murmur_world::Channel::default();
        let expected = same_moves_as_in_process(&out, kind, CommMode::Broadcast, &channel);
        let r = &s.requests;
        assert_eq!(r.sent, expected.outcome.requests_sent, "{kind}");
        assert!(r.sent > 0 && r.answered == r.sent, "{kind}: {r:?}");
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// In realtime the channel's delay is real time: a reply is held until its delay has passed
/// since the request (so every round trip is at least that long), and one delayed past the
/// deadline is waited for until the deadline and counted late, not timed out.
#[test]
fn realtime_replies_take_the_channels_delay() {
    let run = |tag: &str, delay_ms: &str| {
        swarm(
            tag,
            &[
                "--policy",
                "orca-intent",
                "--comm",
                "broadcast",
                "--mode",
                "realtime",
                "--dt-ms",
                "40",
                "--comm-deadline-ms",
                "30",
                "--reply-delay-ms",
                delay_ms,
            ],
        )
    };
    let s = run("rt-delay", "6");
    let r = &s.requests;
    assert!(r.answered > 100, "{r:?}");
    assert_eq!((r.late, r.lost, r.out_of_range), (0, 0, 0), "{r:?}");
    let p50 = s.latency_us.p50.expect("round trips measured");
    assert!(p50 >= 6_000, "RTT p50 {p50} µs under the 6 ms delay");
    let s = run("rt-late", "35");
    let r = &s.requests;
    assert!(r.sent > 100, "{r:?}");
    assert_eq!((r.answered, r.late), (0, r.sent), "{r:?}");
    // The agents waited out their deadline for what never came in time.
    let waited = s.comm_wait_us.p50.expect("waits measured");
    assert!(waited >= 29_000, "comm wait p50 {waited} µs");
}

/// The learned policy over processes (one ONNX Runtime per agent, messages over iceoryx2)
/// makes exactly the moves of the in-process runner `murmur eval` uses, tick for tick, and
/// asks for exactly as many messages.
#[test]
fn learned_lockstep_swarm_equals_the_in_process_runner_action_for_action() {
    use murmur_agent::{CommMode, PolicyKind};

    for comm in [CommMode::Selective, CommMode::Broadcast] {
        let (s, out) = swarm_at(
            &format!("learned-{comm}"),
            &["--policy", "learned", "--comm", comm.name()],
        );
        let channel = murmur_world::Channel::default();
        let expected = same_moves_as_in_process(&out, PolicyKind::Learned, comm, &channel);
        let sent = s.requests.sent;
        assert_eq!(
            sent, expected.outcome.requests_sent,
            "{comm}: requests sent"
        );
        // The shield ran in every agent process as it does in-process, and said so.
        assert_eq!(
            (s.shield.actions, s.shield.overrides),
            (
                expected.outcome.decisions,
                expected.outcome.shield_overrides
            ),
            "{comm}: decisions and shield overrides"
        );
        if comm == CommMode::Broadcast {
            assert!(sent > 0, "broadcast asked nobody");
            assert_eq!(ncr(&s), 1.0);
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// A model directory that does not exist fails the run at start, naming the path, with no
/// agent spawned (exit 2: the user can fix it).
#[test]
fn a_missing_learned_model_is_a_clear_error_at_start() {
    let learned_world = |tag: &str| {
        let mut c = Command::new(common::binary("murmur-world"));
        c.args([
            "--scenario",
            "circle",
            "--agents",
            "4",
            "--policy",
            "learned",
        ])
        .args(["--run-id", &format!("tc-{}-{tag}", std::process::id())]);
        c
    };
    let o = learned_world("nomodel")
        .args(["--model", "/nonexistent/murmur-model"])
        .output()
        .expect("spawn murmur-world");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("/nonexistent/murmur-model") && err.contains("encoder.onnx"),
        "{err}"
    );
    // No ONNX Runtime library where the agent looks: the same, naming the path and the fix,
    // in the swarm and in the in-process evaluator.
    let lib = "/nonexistent/libonnxruntime.so.1.31.1";
    let o = learned_world("nolib")
        .env("MURMUR_ORT_DYLIB", lib)
        .output()
        .expect("spawn murmur-world");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("ONNX Runtime library not usable at {lib}"))
            && err.contains("scripts/setup_ort.sh"),
        "{err}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .env("MURMUR_ORT_DYLIB", lib)
        .args(["eval", "--scenario", "circle", "--agents", "4"])
        .args(["--policy", "orca,learned", "--seeds", "1", "--no-plot"])
        .args(["--out", "/tmp/murmur-never-written"])
        .output()
        .expect("spawn murmur eval");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--policy = learned") && err.contains(lib),
        "{err}"
    );
    assert!(!Path::new("/tmp/murmur-never-written").exists());

    let o = Command::new(common::binary("murmur-agent"))
        .args([
            "--run-id",
            "x",
            "--id",
            "0",
            "--agents",
            "1",
            "--policy",
            "learned",
            "--model",
            "/nonexistent/murmur-model",
        ])
        .output()
        .expect("spawn murmur-agent");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/nonexistent/murmur-model"), "{err}");
}

/// `orca-priority` splits each avoidance by the goal distances its peers send back, so its
/// moves depend on the replies: across processes it makes the in-process runner's moves, tick
/// for tick, and asking nobody makes other moves (those of plain ORCA).
#[test]
fn orca_priority_moves_on_what_its_peers_answer() {
    use murmur_agent::{CommMode, PolicyKind};

    let channel = murmur_world::Channel::default();
    let (asking, out) = swarm_at(
        "prio-sel",
        &["--policy", "orca-priority", "--comm", "selective"],
    );
    let asked = same_moves_as_in_process(
        &out,
        PolicyKind::OrcaPriority,
        CommMode::Selective,
        &channel,
    );
    let r = &asking.requests;
    assert!(r.sent > 0 && r.answered == r.sent, "{r:?}");
    let _ = std::fs::remove_dir_all(&out);

    let (_, out) = swarm_at(
        "prio-none",
        &["--policy", "orca-priority", "--comm", "none"],
    );
    let silent = same_moves_as_in_process(&out, PolicyKind::OrcaPriority, CommMode::None, &channel);
    let _ = std::fs::remove_dir_all(&out);
    let orca = same_moves_as_in_process_of_orca(&silent);
    assert!(orca, "asking nobody, orca-priority is plain ORCA");
    assert_ne!(
        asked.trajectory().positions,
        silent.trajectory().positions,
        "the replies changed no move"
    );
}

/// Whether `episode` made exactly the moves plain ORCA makes in-process on the same circle.
fn same_moves_as_in_process_of_orca(episode: &murmur_world::EpisodeResult) -> bool {
    use murmur::eval::{PolicySpec, run_one};
    let spec = PolicySpec {
        kind: murmur_agent::PolicyKind::Orca,
        comm: murmur_agent::CommMode::None,
        shielded: false,
    };
    let (orca, _) = run_one(
        &circle6(),
        &murmur_world::Channel::default(),
        &murmur_world::Sensing::default(),
        spec,
        None,
    )
    .expect("orca episode");
    orca.trajectory().positions == episode.trajectory().positions
}

/// Sensing is the world's: a lockstep swarm under `camera` (a 120° cone, walls and robots
/// occluding, seeded noise) makes exactly the in-process runner's moves on a map whose walls
/// hide robots, and those moves are not the ones `full` sensing gives (so the flag reached the
/// world's observations and was not ignored).
#[test]
fn a_lockstep_swarm_under_occluding_noisy_sensing_equals_the_in_process_runner() {
    use murmur::eval::{PolicySpec, run_one};
    use murmur_world::scenario::{ScenarioOptions, resolve};
    use murmur_world::{Channel, Sensing, SensingConfig};
    let tag = "sense";
    let out = std::env::temp_dir().join(format!("murmur-comm-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run_id = format!("tc-{}-{tag}", std::process::id());
    let args = [
        "--scenario",
        "blind-t",
        "--agents",
        "8",
        "--seed",
        "3",
        "--mode",
        "lockstep",
        "--policy",
        "orca-intent",
        "--comm",
        "broadcast",
        "--sensing",
        "camera",
        "--run-id",
        &run_id,
        "--out",
        out.to_str().expect("utf-8 path"),
    ];
    let o = Command::new(common::binary("murmur-world"))
        .args(args)
        .output()
        .expect("spawn murmur-world");
    assert!(
        o.status.success(),
        "murmur-world {args:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let summary: Summary = serde_json::from_str(&text).expect("summary.json parses");
    assert_eq!(summary.sensing.name, "camera");
    let scenario = resolve(
        "blind-t",
        &ScenarioOptions {
            agents: Some(8),
            seed: 3,
            ..Default::default()
        },
    )
    .expect("blind-t resolves");
    let spec = PolicySpec {
        kind: murmur_agent::PolicyKind::OrcaIntent,
        comm: murmur_agent::CommMode::Broadcast,
        shielded: false,
    };
    let camera = Sensing::new(SensingConfig::preset("camera").expect("a preset"), 3);
    let run = |sensing: &Sensing| {
        run_one(&scenario, &Channel::default(), sensing, spec, None)
            .expect("in-process episode")
            .0
            .trajectory()
    };
    let expected = run(&camera);
    let got = murmur_world::recording::read(&out.join("recording.bin"))
        .expect("recording.bin")
        .trajectory();
    assert_eq!(
        got.positions.len(),
        expected.positions.len(),
        "episode length"
    );
    for (t, (a, b)) in got.positions.iter().zip(&expected.positions).enumerate() {
        assert_eq!(a, b, "positions differ at tick {t}");
    }
    assert_eq!(got.final_status, expected.final_status);
    assert_ne!(
        run(&Sensing::default()).positions,
        expected.positions,
        "full sensing made the same moves: the layout does not test sensing"
    );
    let _ = std::fs::remove_dir_all(&out);
}
