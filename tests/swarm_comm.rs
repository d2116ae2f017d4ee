//! Messaging across real processes: link choices show in NCR, and dropped replies are counted.

use murmur_world::swarm::stats::Summary;
use std::path::{Path, PathBuf};
use std::process::Command;

/// murmur-world and murmur-agent sit next to the murmur binary (`cargo test` builds the
/// workspace's binaries before running tests).
fn bin(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_BIN_EXE_murmur"))
        .parent()
        .expect("bin dir")
        .to_path_buf();
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} not built: run `cargo build --workspace` (or `cargo test` from the root)",
        p.display()
    );
    p
}

fn swarm(tag: &str, extra: &[&str]) -> Summary {
    swarm_at(tag, extra).0
}

/// Runs a lockstep 6-agent circle (seed 3) with `extra` flags; its summary and output dir.
fn swarm_at(tag: &str, extra: &[&str]) -> (Summary, PathBuf) {
    let out = std::env::temp_dir().join(format!("murmur-comm-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run_id = format!("tc-{}-{tag}", std::process::id());
    let mut args = vec![
        "--scenario",
        "circle",
        "--agents",
        "6",
        "--mode",
        "lockstep",
        "--seed",
        "3",
        "--run-id",
        &run_id,
        "--out",
        out.to_str().expect("utf-8 path"),
    ];
    args.extend_from_slice(extra);
    let o = Command::new(bin("murmur-world"))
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
    // Lockstep does not depend on machine load, even for policies that talk.
    let again = swarm("sel2", &["--policy", "orca-intent", "--comm", "selective"]);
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
    let sent = s.requests.sent as f64;
    let dropped = s.faults.replies_dropped as f64;
    assert!(sent > 1000.0, "enough requests to judge the rate: {sent}");
    let rate = dropped / sent;
    // Binomial: σ = √(0.3·0.7/n) < 0.015 for n > 1000; allow 4σ.
    assert!(
        (rate - 0.3).abs() < 0.06,
        "dropped {dropped} of {sent} = {rate}"
    );
    // In lockstep a dropped request is answered by a marker at once: the requesters count
    // exactly what the servers dropped as `dropped`, and nothing waits out its deadline.
    let r = &s.requests;
    // The servers' own count (faults.replies_dropped) can only be lower: an agent that has
    // arrived keeps serving but publishes no more actions, so its last drops are never
    // reported (4 of 4352 in one run).
    assert!(
        r.dropped as f64 >= dropped && r.dropped as f64 <= 1.01 * dropped,
        "requesters saw {} drops, the servers reported {dropped}",
        r.dropped
    );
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

/// The learned policy over processes (one ONNX Runtime per agent, messages over iceoryx2)
/// makes exactly the moves of the in-process runner `murmur eval` uses, tick for tick, and
/// asks for exactly as many messages.
#[test]
fn learned_lockstep_swarm_equals_the_in_process_runner_action_for_action() {
    use murmur::eval::{PolicySpec, run_one};
    use murmur_agent::{CommMode, PolicyKind};
    use murmur_world::scenario::{ScenarioOptions, resolve};
    use murmur_world::swarm::recording;

    let scenario = resolve(
        "circle",
        &ScenarioOptions {
            agents: Some(6),
            seed: 3,
            ..Default::default()
        },
    )
    .expect("circle resolves");
    for comm in [CommMode::Selective, CommMode::Broadcast] {
        let (s, out) = swarm_at(
            &format!("learned-{comm}"),
            &["--policy", "learned", "--comm", comm.name()],
        );
        let spec = PolicySpec {
            kind: PolicyKind::Learned,
            comm,
        };
        let (expected, _) = run_one(&scenario, spec, None).expect("in-process learned episode");
        let rec = recording::read(&out.join("recording.bin")).expect("recording.bin");
        let got = rec.trajectory();
        assert_eq!(
            got.positions.len(),
            expected.trajectory.positions.len(),
            "{comm}: episode length differs"
        );
        for (t, (a, b)) in got
            .positions
            .iter()
            .zip(&expected.trajectory.positions)
            .enumerate()
        {
            assert_eq!(a, b, "{comm}: positions differ at tick {t}");
        }
        assert_eq!(got.final_status, expected.trajectory.final_status);
        let sent = s.requests.sent;
        assert_eq!(
            sent, expected.outcome.requests_sent,
            "{comm}: requests sent"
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
        let mut c = Command::new(bin("murmur-world"));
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

    let o = Command::new(bin("murmur-agent"))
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
