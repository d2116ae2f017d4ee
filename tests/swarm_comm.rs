//! Messaging across real processes: link choices show in NCR, and dropped replies are counted.

use std::path::PathBuf;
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

fn swarm(tag: &str, extra: &[&str]) -> serde_json::Value {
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
    serde_json::from_str(&text).expect("summary.json parses")
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` missing or not a number in {v}"))
}

#[test]
fn ncr_follows_the_comm_mode() {
    let selective = swarm("sel", &["--policy", "orca-intent", "--comm", "selective"]);
    // Lockstep does not depend on machine load, even for policies that talk.
    let again = swarm("sel2", &["--policy", "orca-intent", "--comm", "selective"]);
    for key in ["ticks", "ncr", "tg_total", "path_ratio"] {
        assert_eq!(
            selective[key], again[key],
            "`{key}` differs between identical lockstep runs"
        );
    }
    assert_eq!(selective["requests"], again["requests"]);
    let broadcast = swarm("bc", &["--policy", "orca-intent", "--comm", "broadcast"]);
    let none = swarm("none", &["--policy", "orca-intent", "--comm", "none"]);
    let ncr = f(&selective, "ncr");
    assert!(ncr > 0.0 && ncr < 1.0, "selective NCR {ncr}");
    assert_eq!(f(&broadcast, "ncr"), 1.0);
    assert_eq!(f(&none, "ncr"), 0.0);
    assert_eq!(none["requests"]["sent"], 0);
    // Without faults every request is answered in lockstep (on the first tick without a
    // message, as nobody has one yet).
    assert_eq!(
        broadcast["requests"]["sent"],
        broadcast["requests"]["answered"]
    );
    assert_eq!(broadcast["requests"]["timed_out"], 0);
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
    let sent = s["requests"]["sent"].as_f64().expect("requests.sent");
    let dropped = f(&s["faults"], "replies_dropped");
    assert!(sent > 1000.0, "enough requests to judge the rate: {sent}");
    let rate = dropped / sent;
    // Binomial: σ = √(0.3·0.7/n) < 0.015 for n > 1000; allow 4σ.
    assert!(
        (rate - 0.3).abs() < 0.06,
        "dropped {dropped} of {sent} = {rate}"
    );
    // In lockstep a dropped request is answered by a marker and counted as timed out at once.
    let timed_out = s["requests"]["timed_out"]
        .as_f64()
        .expect("requests.timed_out");
    assert!(
        timed_out >= dropped,
        "every dropped reply counts as timed out: {timed_out} < {dropped}"
    );
    // Besides the dropped ones almost nothing times out in lockstep (a request to a peer whose
    // service is momentarily full counts too).
    assert!(
        timed_out - dropped <= sent * 0.001,
        "{timed_out} timed out, {dropped} dropped"
    );
    assert!(f(&s, "ticks") > 0.0);
}
