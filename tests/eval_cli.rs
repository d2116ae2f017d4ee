//! The `murmur eval` command as a user runs it: the real binary, real files, exit codes.

mod common;

use murmur::report::Row;
use std::path::Path;
use std::process::{Command, Output};

fn murmur(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_murmur"))
        .args(args)
        .output()
        .expect("spawn murmur")
}

use common::scratch;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn write_scenario(dir: &Path, text: &str) -> String {
    let p = dir.join("s.toml");
    std::fs::write(&p, text).expect("write scenario");
    p.display().to_string()
}

const GOOD: &str = "[[agents]]\nstart = [0.0, 0.0]\ngoal = [4.0, 0.0]\n[[agents]]\nstart = [4.0, 0.3]\ngoal = [0.0, 0.3]\n";

#[test]
fn bad_scenario_files_exit_2_naming_field_and_value() {
    let dir = scratch("bad-files");
    let cases = [
        (
            GOOD.replace("[4.0, 0.3]", "[0.5, 0.0]"),
            "agents[0].start = [0, 0] and agents[1].start = [0.5, 0] overlap",
        ),
        (
            format!("{GOOD}radius = -1\n"),
            "agents[1].radius = -1: must be > 0",
        ),
        (
            format!("{GOOD}v_pref = 0\n"),
            "agents[1].v_pref = 0: must be > 0",
        ),
        (
            format!("{GOOD}[[obstacles]]\nkind = \"circle\"\ncenter = [4.0, 0.0]\nradius = 0.5\n"),
            "agents[0].goal = [4, 0]",
        ),
        (
            GOOD.replace("goal = [4.0, 0.0]", "gaol = [4.0, 0.0]"),
            "unknown field `gaol`",
        ),
        (
            GOOD.replace("goal = [4.0, 0.0]\n", ""),
            "missing field `goal`",
        ),
        ("[[agents]\nstart = ".to_string(), "scenario file"),
    ];
    for (text, expected) in cases {
        let path = write_scenario(&dir, &text);
        let o = murmur(&[
            "eval",
            "--scenario",
            &path,
            "--seeds",
            "1",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{text}\n{}", stderr(&o));
        assert!(
            stderr(&o).contains(expected),
            "expected `{expected}` in: {}",
            stderr(&o)
        );
    }
    assert!(
        !dir.join("results.json").exists(),
        "nothing is written on bad input"
    );
}

#[test]
fn too_many_agents_and_bad_flags_exit_2() {
    let dir = scratch("bad-flags");
    let out = dir.to_str().unwrap();
    let bad_channel = dir.join("radio.toml");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        &bad_channel,
        "model = \"log-distance\"\n[path_loss]\nexponent = -2\n",
    )
    .unwrap();
    let bad_channel = bad_channel.to_str().unwrap();
    let cases: [(&[&str], &str); 12] = [
        (
            &["--scenario", "circle", "--sensing", "sonar"],
            "--sensing = sonar: unknown sensing \"sonar\"",
        ),
        (
            &["--scenario", "circle", "--policy", "learned-shielded"],
            "--policy = learned-shielded: the learned policies choose their own shield",
        ),
        (
            &["--scenario", "circle", "--policy", "orca-shieldd"],
            "orca-shieldd",
        ),
        (
            &["--scenario", "circle", "--agents", "129"],
            "protocol carries at most 128",
        ),
        (&["--scenario", "circel"], "unknown scenario `circel`"),
        (
            &["--scenario", "circle", "--radius", "0"],
            "--radius = 0: must be > 0",
        ),
        (
            &["--scenario", "circle", "--policy", "telepathy"],
            "telepathy",
        ),
        (&["--scenario", "circle", "--seeds", "0"], "--seeds = 0"),
        (&["--suite", "nope"], "--suite = nope"),
        (
            &["--scenario", "circle", "--channel", "drop:1.2"],
            "--channel = drop:1.2: loss = 1.2: must be a probability in [0, 1]",
        ),
        (
            &["--scenario", "circle", "--channel", bad_channel],
            "path_loss.exponent = -2: must be finite and >= 0",
        ),
        (
            &["--suite", "robustness", "--channel", "lossy"],
            "not allowed with --suite robustness",
        ),
    ];
    for (args, expected) in cases {
        let mut all = vec!["eval", "--out", out];
        all.extend_from_slice(args);
        let o = murmur(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(expected),
            "{args:?}: expected `{expected}` in {}",
            stderr(&o)
        );
    }
    let o = murmur(&["eval", "--scenario", "circle", "--bogus-flag"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn eval_writes_results_table_and_plot_deterministically() {
    let dir = scratch("eval");
    let out = dir.to_str().unwrap();
    let run = || {
        let o = murmur(&[
            "eval",
            "--scenario",
            "circle",
            "--agents",
            "4",
            "--policy",
            "orca",
            "--seeds",
            "2",
            "--out",
            out,
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap())
                .unwrap();
        let setup = &json["setup"];
        assert_eq!(setup["scenario"], "circle");
        assert!(setup["suite"].is_null());
        assert_eq!(setup["policies"], serde_json::json!(["orca"]));
        assert_eq!(
            (setup["seed"].as_u64(), setup["seeds"].as_u64()),
            (Some(0), Some(2))
        );
        (stdout, json["rows"].clone())
    };
    let (table, rows) = run();
    assert!(table.contains("| circle | 4 | 0.5 | orca |"), "{table}");
    assert!(
        table.contains("circle_radius_m=7.000"),
        "parameters are printed: {table}"
    );
    for key in common::DESIGN_KEYS {
        assert!(rows[0].get(key).is_some(), "results.json lacks `{key}`");
    }
    let row = &typed_rows(&rows)[0];
    assert_eq!((row.agents, row.seeds), (4, 2));
    // ORCA swaps a 4-agent circle without trouble (paper Table II: SR 1.00).
    assert_eq!(row.scores.sr, 1.0);
    // Two episodes of SR 1: the interval is the point, no episode lost an agent.
    assert_eq!((row.sr_interval, row.lossy_episodes), (Some([1.0, 1.0]), 0));
    assert!(
        table.contains("| circle | 4 | 0.5 | orca | 2 | 1.000 | 1.000–1.000 | 0 |"),
        "the SR interval table: {table}"
    );
    let png = dir.join("circle-n4-r0.5-orca.png");
    assert!(
        std::fs::metadata(&png)
            .map(|m| m.len() > 1000)
            .unwrap_or(false),
        "trajectory PNG written"
    );
    let (_, again) = run();
    assert_eq!(rows, again, "same seeds, same results");
}

#[test]
fn help_is_available_on_every_command() {
    for args in [&["--help"][..], &["eval", "--help"][..]] {
        let o = murmur(args);
        assert_eq!(o.status.code(), Some(0));
        assert!(String::from_utf8_lossy(&o.stdout).contains("Usage"));
    }
}

/// Every `--policy` help lists every policy (the lists are generated from the kinds' table;
/// hand-written ones had fallen behind it).
#[test]
fn every_policy_help_lists_every_policy() {
    let helps = [
        murmur(&["eval", "--help"]).stdout,
        murmur(&["run", "--help"]).stdout,
        Command::new(common::binary("murmur-agent"))
            .arg("--help")
            .output()
            .expect("murmur-agent --help")
            .stdout,
    ];
    for help in &helps {
        let help = String::from_utf8_lossy(help);
        let line = help
            .lines()
            .skip_while(|l| !l.trim_start().starts_with("--policy"))
            .take(2)
            .collect::<String>();
        for kind in murmur_protocol::PolicyKind::ALL {
            assert!(
                line.contains(kind.name()),
                "{} missing from {line}",
                kind.name()
            );
        }
    }
}

/// `--suite fig5` draws one NCR heatmap per policy, and talking policies on the circle get
/// the Table IV section (likelihood per distance bin) in results.md and results.json.
#[test]
fn fig5_heatmap_and_table_iv_are_written_for_talking_policies() {
    let dir = scratch("fig5");
    let out = dir.join("fig5");
    let o = murmur(&[
        "eval",
        "--suite",
        "fig5",
        "--policy",
        "orca-intent,orca-intent-none",
        "--seeds",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("fig5-orca-intent.png").is_file());
    assert!(out.join("fig5-orca-intent-none.png").is_file());
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| pair-opposite x=3 v=0.2 | 2 |"), "{md}");

    let out = dir.join("circle");
    let o = murmur(&[
        "eval",
        "--scenario",
        "circle",
        "--agents",
        "6",
        "--policy",
        "orca-intent,orca-intent-none,orca",
        "--seeds",
        "1",
        "--no-plot",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("Table IV"), "{md}");
    assert!(
        md.contains("| Inter-agent distance (m) | orca-intent |\n"),
        "only the talking, asking row gets a column:\n{md}"
    );
    let rows = typed_rows(&results(&out)["rows"]);
    let c = rows[0]
        .comm_by_distance
        .as_ref()
        .expect("orca-intent records Table IV");
    let observed: u64 = c.observed.iter().sum();
    let requested: u64 = c.requested.iter().sum();
    assert_eq!(requested, rows[0].requests.sent);
    assert!(observed >= requested && observed > 0);
    assert!(rows[1].comm_by_distance.is_none(), "-none asks nobody");
    assert!(rows[2].comm_by_distance.is_none(), "orca does not talk");
}

fn results(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("results.json")).expect("results.json written");
    serde_json::from_str(&text).expect("results.json parses")
}

/// results.json's `rows`, as `murmur eval` built them.
fn typed_rows(rows: &serde_json::Value) -> Vec<Row> {
    serde_json::from_value(rows.clone()).expect("results.json rows parse as report::Row")
}

#[test]
fn a_panicking_episode_costs_only_itself() {
    let dir = scratch("panic-isolation");
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .args(["eval", "--scenario", "circle", "--agents", "4"])
        .args([
            "--policy",
            "orca,go-straight",
            "--seeds",
            "4",
            "--no-plot",
            "--out",
        ])
        .arg(&out)
        .env("MURMUR_EVAL_PANIC_SEED", "2")
        .output()
        .expect("spawn murmur");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains(
            "episode failed: circle with 4 agents, policy orca, seed 2: panicked at src/eval.rs:"
        ),
        "{err}"
    );
    assert!(err.contains("6 of 8 episodes finished, 2 failed"), "{err}");
    let r = results(&out);
    assert_eq!(r["episodes"]["planned"], 8);
    assert_eq!(r["episodes"]["finished"], 6);
    assert_eq!(r["interrupted"], false);
    let failed = r["failed"].as_array().expect("failed list");
    assert_eq!(failed.len(), 2);
    assert!(
        failed
            .iter()
            .all(|f| f["seed"] == 2 && f["scenario"] == "circle")
    );
    for row in typed_rows(&r["rows"]) {
        let seeds: Vec<u64> = row.episodes.iter().map(|e| e.seed).collect();
        assert_eq!(seeds, [0, 1, 3], "{}", row.policy);
        assert_eq!(row.seeds, 3);
    }
}

#[test]
fn an_interrupted_eval_writes_what_finished() {
    let dir = scratch("interrupted");
    let out = dir.join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .args(["eval", "--scenario", "circle", "--agents", "16"])
        .args(["--policy", "orca", "--seeds", "2000", "--no-plot", "--out"])
        .arg(&out)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn murmur");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "eval did not stop after SIGINT"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert_eq!(status.code(), Some(1));
    let r = results(&out);
    assert_eq!(r["interrupted"], true);
    let finished = r["episodes"]["finished"].as_u64().expect("finished");
    assert!(finished > 0 && finished < 2000, "finished {finished}");
    assert_eq!(typed_rows(&r["rows"])[0].seeds as u64, finished);
}

/// Long episodes in flight do not hold a stop: the first SIGINT ends them within a tick, and a
/// second one right after does not discard the results (issue 35: the first signal waited for
/// the episodes in flight, 154 s for three long ones, and a second exited 130 with nothing).
#[test]
fn a_stop_ends_the_episodes_in_flight_and_a_second_signal_keeps_the_results() {
    let dir = scratch("stop-in-flight");
    let out = dir.join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .args(["eval", "--scenario", "circle", "--agents", "50"])
        .args(["--policy", "orca", "--seeds", "40", "--no-plot", "--out"])
        .arg(&out)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn murmur");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let signalled = std::time::Instant::now();
    // SAFETY: signalling our own child, twice.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    std::thread::sleep(std::time::Duration::from_millis(20));
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            signalled.elapsed() < std::time::Duration::from_secs(10),
            "eval did not stop within 10 s of SIGINT"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(1), "{status}");
    let r = results(&out);
    assert_eq!(r["interrupted"], true);
    assert_eq!(
        r["episodes"]["failed"], 0,
        "a stopped episode is not a failure"
    );
    assert!(r["episodes"]["finished"].as_u64().expect("finished") < 40);
}

/// Seeds on which ORCA's solver (dodgy_2d) used to panic with "min > max, or either was NaN"
/// (exit 101, no results): narrow 1, 3, 4, 6, 15 (orca) and 1, 6, 8, 10, 14, 15, 19
/// (orca-intent); obstacles 2, 5, 19 (orca) and 0, 4, 6 (orca-intent), found among seeds 0..19.
#[test]
fn orca_runs_the_obstacle_seeds_that_used_to_panic() {
    let dir = scratch("orca-seeds");
    for (scenario, seeds) in [("narrow", "20"), ("obstacles", "20")] {
        let out = dir.join(scenario);
        let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
            .args([
                "eval",
                "--scenario",
                scenario,
                "--policy",
                "orca,orca-intent",
            ])
            .args(["--seed", "0", "--seeds", seeds, "--no-plot", "--out"])
            .arg(&out)
            .output()
            .expect("spawn murmur");
        assert_eq!(o.status.code(), Some(0), "{scenario}: {}", stderr(&o));
        let r = results(&out);
        assert_eq!(r["episodes"]["failed"], 0, "{scenario}");
        assert_eq!(r["episodes"]["finished"], 40, "{scenario}");
    }
}

/// `--subgoals` reaches the world of every row (a suite's too) and says so in the results;
/// on the narrow map ORCA then finds the gap more often than when it is shown the goal.
#[test]
fn subgoals_are_shown_and_reported() {
    let dir = scratch("subgoals");
    let mut sr = Vec::new();
    for flag in [None, Some("--subgoals")] {
        let out = dir.join(flag.unwrap_or("paper"));
        let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
            .args(["eval", "--scenario", "narrow", "--policy", "orca"])
            .args(flag)
            .args(["--seed", "0", "--seeds", "10", "--no-plot", "--out"])
            .arg(&out)
            .output()
            .expect("spawn murmur");
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let md = std::fs::read_to_string(out.join("results.md")).expect("results.md");
        assert_eq!(md.contains("subgoals=on"), flag.is_some(), "{md}");
        sr.push(typed_rows(&results(&out)["rows"])[0].scores.sr);
    }
    assert!(
        sr[1] > sr[0] + 0.1,
        "ORCA's SR on narrow, goal vs subgoal: {sr:?}"
    );
    let out = dir.join("suite");
    let o = murmur(&[
        "eval",
        "--suite",
        "fig5",
        "--subgoals",
        "--policy",
        "orca",
        "--seeds",
        "1",
        "--no-plot",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("results.md")).expect("results.md");
    assert!(md.contains("subgoals=on"), "{md}");
}

#[test]
fn clockwise_orca_breaks_the_formation_jam() {
    // Formation r 0.5 jams plain ORCA (every agent times out on the paper suite's seeds
    // 100..104); leaning clockwise turns the jam into a roundabout (models/train/teachers.md).
    let dir = scratch("orca-cw");
    let out = dir.join("out");
    let o = murmur(&[
        "eval",
        "--scenario",
        "formation",
        "--radius",
        "0.5",
        "--policy",
        "orca,orca-cw",
        "--seed",
        "100",
        "--seeds",
        "1",
        "--no-plot",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let rows = typed_rows(&results(&out)["rows"]);
    let sr: Vec<f64> = rows.iter().map(|r| r.scores.sr).collect();
    assert_eq!(
        sr,
        vec![0.0, 1.0],
        "ORCA and clockwise ORCA on formation r 0.5"
    );
}

/// `--sensing` reaches every row and the table, `-shielded` puts a baseline behind the shield,
/// and under `lidar` the blind corner's robots see fewer neighbours, so ORCA's moves change
/// (seed 0: SR 1.00 under `full`, 0.62 with two collisions under `lidar`).
#[test]
fn sensing_and_shielded_baselines_reach_the_rows() {
    let dir = scratch("sensing");
    let run = |sensing: &str, policy: &str| {
        let out = dir.join(format!("{sensing}-{policy}"));
        let o = murmur(&[
            "eval",
            "--scenario",
            "blind-t",
            "--agents",
            "8",
            "--subgoals",
            "--policy",
            policy,
            "--sensing",
            sensing,
            "--seeds",
            "1",
            "--no-plot",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{sensing} {policy}: {}", stderr(&o));
        let r = results(&out);
        let md = std::fs::read_to_string(out.join("results.md")).unwrap();
        (typed_rows(&r["rows"]).remove(0), md)
    };
    let (full, full_md) = run("full", "orca");
    let (lidar, lidar_md) = run("lidar", "orca");
    assert_eq!(
        (full.sensing.name.as_str(), lidar.sensing.name.as_str()),
        ("full", "lidar")
    );
    assert!(!full_md.contains("Sensing"), "{full_md}");
    assert!(
        lidar_md.contains("| Sensing |") && lidar_md.contains(" lidar |"),
        "{lidar_md}"
    );
    assert_ne!(
        full.episodes, lidar.episodes,
        "the same episode under both: the walls hid nobody"
    );
    let (shielded, _) = run("lidar", "orca-shielded");
    assert_eq!(shielded.policy, "orca-shielded");
    assert!(
        shielded.shield_overrides > 0,
        "the shield never acted: {:?}",
        shielded.shield_overrides
    );
}
