//! Replays as a user makes them: `murmur run`, `murmur eval` and `murmur replay` writing GIFs
//! and MCAP files, read back here with the `gif` and `mcap` crates' own readers.

mod common;

use murmur::animate::drawn_frames;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

use common::scratch;

fn murmur(args: &[&str]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_murmur"))
        .args(args)
        .output()
        .expect("spawn murmur");
    assert!(
        o.status.success(),
        "murmur {args:?}: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Frame count and the first frame's size of a GIF, decoded by the `gif` crate.
fn gif_frames(path: &Path) -> (usize, (u16, u16)) {
    let file = std::fs::File::open(path).expect("GIF written");
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::Indexed);
    let mut dec = opts.read_info(file).expect("a GIF");
    let mut n = 0;
    let mut first = None;
    while let Some(f) = dec.read_next_frame().expect("frame decodes") {
        first.get_or_insert((f.width, f.height));
        n += 1;
    }
    (n, first.expect("at least one frame"))
}

/// An MCAP file read back by the `mcap` crate: per topic (schema name, schema encoding,
/// message count), the messages' bodies of the JSON topics, and the metadata records.
struct Mcap {
    topics: BTreeMap<String, (String, String, u64)>,
    json: BTreeMap<String, Vec<Value>>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
}

fn read_mcap(path: &Path) -> Mcap {
    let bytes = std::fs::read(path).expect("MCAP written");
    let summary = mcap::Summary::read(&bytes)
        .expect("MCAP summary reads")
        .expect("MCAP has a summary");
    let mut topics = BTreeMap::new();
    for c in summary.channels.values() {
        let (name, enc) = c
            .schema
            .as_ref()
            .map(|s| (s.name.clone(), s.encoding.clone()))
            .unwrap_or_default();
        topics.insert(c.topic.clone(), (name, enc, 0u64));
    }
    let mut json: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("MCAP messages") {
        let m = m.expect("message reads");
        topics.get_mut(&m.channel.topic).expect("known channel").2 += 1;
        if m.channel.message_encoding == "json" {
            json.entry(m.channel.topic.clone())
                .or_default()
                .push(serde_json::from_slice(&m.data).expect("JSON message"));
        }
    }
    let mut metadata = BTreeMap::new();
    for idx in &summary.metadata_indexes {
        let md = mcap::read::metadata(&bytes, idx).expect("metadata reads");
        metadata.insert(md.name, md.metadata);
    }
    Mcap {
        topics,
        json,
        metadata,
    }
}

/// A 6-agent selective lockstep swarm on a lossy channel: every outcome but the realtime ones
/// shows up, and the MCAP file holds exactly what summary.json counts.
#[test]
fn a_lockstep_swarm_exports_a_gif_and_an_mcap_that_read_back() {
    common::binary("murmur-world");
    common::binary("murmur-agent");
    let dir = scratch("run");
    let (gif, mcap) = (dir.join("run.gif"), dir.join("run.mcap"));
    let run_id = format!("treplay-{}", std::process::id());
    murmur(&[
        "run",
        "--scenario",
        "circle",
        "--agents",
        "6",
        "--policy",
        "orca-intent",
        "--comm",
        "selective",
        "--channel",
        "drop:0.3",
        "--mode",
        "lockstep",
        "--run-id",
        &run_id,
        "--out",
        dir.to_str().unwrap(),
        "--gif",
        gif.to_str().unwrap(),
        "--gif-stride",
        "3",
        "--gif-width",
        "320",
        "--mcap",
        mcap.to_str().unwrap(),
    ]);
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let ticks = summary["ticks"].as_u64().unwrap() as usize;
    let (n, size) = gif_frames(&gif);
    assert_eq!(
        n,
        drawn_frames(ticks + 1, 3).len(),
        "one frame per 3 ticks and the last"
    );
    assert_eq!(
        size,
        (320, 320 + 80),
        "width as asked; header and legend below"
    );

    let m = read_mcap(&mcap);
    assert_eq!(m.topics.len(), 2 + 3 * 6, "{:?}", m.topics.keys());
    let scene = &m.topics["/scene"];
    assert_eq!(
        (scene.0.as_str(), scene.1.as_str(), scene.2),
        ("foxglove.SceneUpdate", "protobuf", ticks as u64 + 1)
    );
    assert_eq!(m.topics["/scene/map"].2, 1);
    for i in 0..6 {
        let pose = &m.topics[&format!("/agent/{i}/pose")];
        assert_eq!(
            (pose.0.as_str(), pose.2),
            ("foxglove.PoseInFrame", ticks as u64 + 1)
        );
        let act = &m.topics[&format!("/agent/{i}/action")];
        assert_eq!(
            (act.0.as_str(), act.1.as_str()),
            ("murmur.Action", "jsonschema")
        );
        assert_eq!(act.2, m.topics[&format!("/agent/{i}/requests")].2);
    }
    // Every request the summary counts is in the file, with its outcome.
    let mut by_outcome: BTreeMap<String, u64> = BTreeMap::new();
    for (topic, msgs) in &m.json {
        if topic.ends_with("/requests") {
            for msg in msgs {
                for r in msg["requests"].as_array().unwrap() {
                    *by_outcome
                        .entry(r["outcome"].as_str().unwrap().to_string())
                        .or_default() += 1;
                }
            }
        }
    }
    let req = &summary["requests"];
    for (k, key) in [
        ("answered", "answered"),
        ("lost", "lost"),
        ("out_of_range", "out_of_range"),
    ] {
        assert_eq!(
            by_outcome.get(k).copied().unwrap_or(0),
            req[key].as_u64().unwrap(),
            "{k}: {by_outcome:?} vs {req}"
        );
    }
    assert!(
        by_outcome["lost"] > 0 && by_outcome["answered"] > 0,
        "{by_outcome:?}"
    );
    let md = &m.metadata["murmur"];
    assert_eq!(md["policy"], "orca-intent");
    assert_eq!(md["clock"], "simulated");
    assert!(
        md.contains_key("requests"),
        "summary figures in the metadata: {md:?}"
    );

    // The same recording replays to the same GIF frame count, without a PNG unless asked.
    let again = dir.join("again.gif");
    let _ = std::fs::remove_file(dir.join("trajectory.png"));
    murmur(&[
        "replay",
        dir.to_str().unwrap(),
        "--gif",
        again.to_str().unwrap(),
        "--gif-stride",
        "3",
        "--gif-width",
        "320",
    ]);
    assert_eq!(gif_frames(&again).0, n);
    assert!(!dir.join("trajectory.png").exists());
}

/// `murmur eval --gif --mcap`: the first seed of each row, beside its PNG.
#[test]
fn eval_draws_the_first_seed_of_each_row() {
    let dir = scratch("eval");
    murmur(&[
        "eval",
        "--scenario",
        "circle",
        "--agents",
        "4",
        "--policy",
        "orca,orca-intent",
        "--seeds",
        "2",
        "--out",
        dir.to_str().unwrap(),
        "--gif",
        "--gif-stride",
        "1",
        "--gif-width",
        "200",
        "--mcap",
    ]);
    for policy in ["orca", "orca-intent"] {
        let stem = format!("circle-n4-r0.5-{policy}");
        assert!(dir.join(format!("{stem}.png")).is_file());
        let m = read_mcap(&dir.join(format!("{stem}.mcap")));
        let frames = m.topics["/scene"].2 as usize;
        assert_eq!(
            gif_frames(&dir.join(format!("{stem}.gif"))),
            (frames, (200, 280))
        );
        assert_eq!(m.metadata["murmur"]["policy"], policy);
        let asked: usize = (0..4)
            .map(|i| {
                m.json.get(&format!("/agent/{i}/requests")).map_or(0, |v| {
                    v.iter()
                        .map(|msg| msg["requests"].as_array().unwrap().len())
                        .sum()
                })
            })
            .sum();
        // ORCA asks nobody; orca-intent asks whoever is in its way.
        assert_eq!(asked == 0, policy == "orca", "{policy}: {asked} requests");
    }
}

/// A recording of version 1 (murmrec1, written by the world before requests were recorded:
/// tests/data/recording-v1.bin, a 4-agent circle of 154 ticks) still replays.
#[test]
fn a_version_1_recording_still_replays() {
    let dir = scratch("v1");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/recording-v1.bin");
    assert_eq!(&std::fs::read(&fixture).unwrap()[..8], b"murmrec1");
    let (gif, png) = (dir.join("v1.gif"), dir.join("v1.png"));
    murmur(&[
        "replay",
        fixture.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--gif",
        gif.to_str().unwrap(),
    ]);
    assert!(png.is_file());
    assert_eq!(gif_frames(&gif), (drawn_frames(155, 2).len(), (560, 640)));
    let mcap = dir.join("v1.mcap");
    murmur(&[
        "replay",
        fixture.to_str().unwrap(),
        "--mcap",
        mcap.to_str().unwrap(),
    ]);
    let m = read_mcap(&mcap);
    assert_eq!(m.topics["/scene"].2, 155);
    assert!(
        m.json.is_empty(),
        "no decisions or requests in a version 1 recording"
    );
}
