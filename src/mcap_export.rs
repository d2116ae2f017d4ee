//! MCAP export of a recording, in Foxglove's published schemas (protobuf, through the
//! `foxglove` SDK), so that Foxglove or Lichtblick open it without configuration:
//!
//! - `/scene/map` (`foxglove.SceneUpdate`, once): obstacles and goals;
//! - `/scene` (`foxglove.SceneUpdate`, every tick): robots (cylinders coloured by agent, red
//!   once collided, faint once arrived) with heading arrows, and the tick's requests as lines
//!   coloured by outcome (the GIF's colours);
//! - `/agent/I/pose` (`foxglove.PoseInFrame`, every tick): robot I in frame `world`;
//! - `/agent/I/action` (JSON, `murmur.Action`): each decision (action index, speed, turn,
//!   whether the shield stepped in);
//! - `/agent/I/requests` (JSON, `murmur.Requests`): each decision's requests with peer,
//!   outcome and round trip;
//! - metadata `murmur` (the run or row: scenario, policy, …, and the summary's figures).
//!
//! Log times are simulated time (tick × dt, from 0) unless the recording followed the wall
//! clock (a realtime swarm): then the wall time of each tick.

use crate::animate::outcome_colour;
use crate::plot::agent_colour;
use anyhow::{Context, Result};
use foxglove::schemas::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, LinePrimitive, Point3, Pose,
    PoseInFrame, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
    line_primitive,
};
use foxglove::{Context as FoxContext, McapWriteOptions, PartialMetadata, Schema};
use murmur_protocol::AgentStatus;
use murmur_world::{Frame, Recording, Shape};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// What writing an MCAP file made and took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McapStats {
    pub messages: u64,
    pub channels: usize,
    pub bytes: u64,
    pub seconds: f64,
}

/// JSON Schemas of the topics Foxglove has no schema of its own for (messages are JSON).
const ACTION_SCHEMA: &str = r#"{"title":"murmur.Action","type":"object","properties":{"tick":{"type":"integer"},"action_index":{"type":"integer","description":"index into the 27 actions, -1 for a continuous action"},"speed":{"type":"number","description":"m/s, before the world's clamp"},"turn":{"type":"number","description":"rad"},"shielded":{"type":"boolean","description":"the collision shield replaced the policy's choice"}}}"#;
const REQUESTS_SCHEMA: &str = r#"{"title":"murmur.Requests","type":"object","properties":{"tick":{"type":"integer"},"requests":{"type":"array","items":{"type":"object","properties":{"peer":{"type":"integer"},"outcome":{"type":"string","enum":["answered","out_of_range","lost","late","timed_out","gone","over_budget"]},"rtt_us":{"type":"integer","description":"round trip of an answered request, microseconds (simulated time: the channel's delay)"}}}}}}"#;

/// The log time of frame `f`, ns.
fn log_time(rec: &Recording, f: &Frame) -> u64 {
    if rec.realtime && rec.started_unix_ns > 0 {
        rec.started_unix_ns + f.wall_us * 1000
    } else {
        (f64::from(f.tick) * rec.dt * 1e9).round() as u64
    }
}

fn stamp(ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        (ns % 1_000_000_000) as u32,
    )
}

fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Pose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: (yaw / 2.0).sin(),
            w: (yaw / 2.0).cos(),
        }),
    }
}

fn colour(c: plotters::style::RGBColor, a: f64) -> Color {
    Color {
        r: f64::from(c.0) / 255.0,
        g: f64::from(c.1) / 255.0,
        b: f64::from(c.2) / 255.0,
        a,
    }
}

/// What does not move: the obstacles (rectangles as boxes, circles as cylinders, polygons as
/// outlines, 0.5 m tall) and each robot's goal (a sphere in its colour). One message at the
/// start on its own topic: a player that seeks backfills the newest message of every topic,
/// so the map stays drawn without being repeated every tick.
fn map(rec: &Recording, ts: Timestamp) -> SceneUpdate {
    let n = rec.scenario.agents.len();
    let goals = SceneEntity {
        timestamp: Some(ts),
        frame_id: "world".into(),
        id: "goals".into(),
        spheres: rec
            .scenario
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| SpherePrimitive {
                pose: Some(pose(a.goal[0], a.goal[1], 0.05, 0.0)),
                size: Some(Vector3 {
                    x: 0.2,
                    y: 0.2,
                    z: 0.2,
                }),
                color: Some(colour(agent_colour(i, n), 1.0)),
            })
            .collect(),
        ..Default::default()
    };
    SceneUpdate {
        deletions: vec![],
        entities: vec![obstacles(rec, ts), goals],
    }
}

fn obstacles(rec: &Recording, ts: Timestamp) -> SceneEntity {
    let grey = Color {
        r: 0.4,
        g: 0.4,
        b: 0.4,
        a: 1.0,
    };
    let mut e = SceneEntity {
        timestamp: Some(ts),
        frame_id: "world".into(),
        id: "obstacles".into(),
        ..Default::default()
    };
    for s in &rec.scenario.obstacles {
        match s {
            Shape::Rect { center, size } => e.cubes.push(CubePrimitive {
                pose: Some(pose(center[0], center[1], 0.25, 0.0)),
                size: Some(Vector3 {
                    x: size[0],
                    y: size[1],
                    z: 0.5,
                }),
                color: Some(grey),
            }),
            Shape::Circle { center, radius } => e.cylinders.push(CylinderPrimitive {
                pose: Some(pose(center[0], center[1], 0.25, 0.0)),
                size: Some(Vector3 {
                    x: 2.0 * radius,
                    y: 2.0 * radius,
                    z: 0.5,
                }),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Some(grey),
            }),
            Shape::Polygon { vertices } => e.lines.push(LinePrimitive {
                r#type: line_primitive::Type::LineLoop as i32,
                pose: Some(pose(0.0, 0.0, 0.0, 0.0)),
                thickness: 0.08,
                points: vertices
                    .iter()
                    .map(|v| Point3 {
                        x: v[0],
                        y: v[1],
                        z: 0.0,
                    })
                    .collect(),
                color: Some(grey),
                ..Default::default()
            }),
        }
    }
    e
}

/// The robots and the tick's requests.
fn scene(rec: &Recording, f: &Frame, ts: Timestamp) -> SceneUpdate {
    let n = rec.scenario.agents.len();
    let mut robots = SceneEntity {
        timestamp: Some(ts),
        frame_id: "world".into(),
        id: "robots".into(),
        ..Default::default()
    };
    for (i, a) in rec.scenario.agents.iter().enumerate() {
        let (p, yaw) = (f.positions[i], f.headings[i]);
        let c = agent_colour(i, n);
        let (fill, alpha) = match f.status(i) {
            AgentStatus::Collided => (plotters::style::RGBColor(255, 0, 0), 1.0),
            AgentStatus::Crashed => (plotters::style::RGBColor(0, 0, 0), 1.0),
            AgentStatus::Arrived => (c, 0.25),
            _ => (c, 0.9),
        };
        robots.cylinders.push(CylinderPrimitive {
            pose: Some(pose(p[0], p[1], 0.15, 0.0)),
            size: Some(Vector3 {
                x: 2.0 * a.radius,
                y: 2.0 * a.radius,
                z: 0.3,
            }),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(colour(fill, alpha)),
        });
        robots.arrows.push(ArrowPrimitive {
            pose: Some(pose(p[0], p[1], 0.35, yaw)),
            shaft_length: a.radius,
            shaft_diameter: 0.06,
            head_length: 0.15,
            head_diameter: 0.15,
            color: Some(Color {
                r: 0.0,
                g: 0.0,
                b: 0.0,
                a: 1.0,
            }),
        });
    }
    let mut links = LinePrimitive {
        r#type: line_primitive::Type::LineList as i32,
        pose: Some(pose(0.0, 0.0, 0.0, 0.0)),
        thickness: 0.05,
        ..Default::default()
    };
    for (o, a, b) in f.links.iter().filter_map(|l| f.segment(l)) {
        for p in [a, b] {
            links.points.push(Point3 {
                x: p[0],
                y: p[1],
                z: 0.4,
            });
            links.colors.push(colour(outcome_colour(o), 1.0));
        }
    }
    let requests = SceneEntity {
        timestamp: Some(ts),
        frame_id: "world".into(),
        id: "requests".into(),
        lines: vec![links],
        ..Default::default()
    };
    SceneUpdate {
        deletions: vec![],
        entities: vec![robots, requests],
    }
}

/// The per-agent channels: pose (Foxglove's schema), action and requests (JSON).
struct AgentChannels {
    poses: Vec<foxglove::Channel<PoseInFrame>>,
    actions: Vec<std::sync::Arc<foxglove::RawChannel>>,
    requests: Vec<std::sync::Arc<foxglove::RawChannel>>,
}

impl AgentChannels {
    fn new(ctx: &std::sync::Arc<FoxContext>, n: usize) -> Result<Self> {
        let json = |topic: String, name: &'static str, schema: &'static str| {
            ctx.channel_builder(topic)
                .message_encoding("json")
                .schema(Schema::new(name, "jsonschema", schema.as_bytes().to_vec()))
                .build_raw()
        };
        let mut c = AgentChannels {
            poses: Vec::with_capacity(n),
            actions: Vec::with_capacity(n),
            requests: Vec::with_capacity(n),
        };
        for i in 0..n {
            c.poses.push(
                ctx.channel_builder(format!("/agent/{i}/pose"))
                    .build::<PoseInFrame>(),
            );
            c.actions.push(json(
                format!("/agent/{i}/action"),
                "murmur.Action",
                ACTION_SCHEMA,
            )?);
            c.requests.push(json(
                format!("/agent/{i}/requests"),
                "murmur.Requests",
                REQUESTS_SCHEMA,
            )?);
        }
        Ok(c)
    }

    /// Frame `f`'s poses, decisions and requests at log time `t`; returns the messages written.
    fn log(&self, f: &Frame, t: u64, ts: Timestamp) -> Result<u64> {
        let mut messages = 0;
        for (i, ch) in self.poses.iter().enumerate() {
            let p = f.positions[i];
            ch.log_with_time(
                &PoseInFrame {
                    timestamp: Some(ts),
                    frame_id: "world".into(),
                    pose: Some(pose(p[0], p[1], 0.0, f.headings[i])),
                },
                t,
            );
            messages += 1;
        }
        for d in &f.decisions {
            let i = d.agent as usize;
            let body = serde_json::to_vec(&serde_json::json!({
                "tick": f.tick, "action_index": d.action_index, "speed": d.speed,
                "turn": d.turn, "shielded": d.shielded,
            }))?;
            self.actions[i].log_with_meta(&body, PartialMetadata::with_log_time(t));
            let mine: Vec<serde_json::Value> = f
                .links
                .iter()
                .filter(|l| l.from == d.agent)
                .map(|l| {
                    serde_json::json!({
                        "peer": l.to,
                        "outcome": l.outcome().map_or("unknown", |o| o.name()),
                        "rtt_us": l.rtt_us,
                    })
                })
                .collect();
            let body = serde_json::to_vec(&serde_json::json!({"tick": f.tick, "requests": mine}))?;
            self.requests[i].log_with_meta(&body, PartialMetadata::with_log_time(t));
            messages += 2;
        }
        Ok(messages)
    }
}

/// Writes `rec` to `path` as MCAP (an existing file is replaced), with `metadata` as the
/// `murmur` metadata record.
pub fn write_mcap(
    path: &Path,
    rec: &Recording,
    metadata: &BTreeMap<String, String>,
) -> Result<McapStats> {
    let started = Instant::now();
    if path.exists() {
        std::fs::remove_file(path).with_context(|| format!("replacing {}", path.display()))?;
    }
    // A context of our own: the SDK's global one would also feed any other sink.
    let ctx = FoxContext::new();
    let writer = ctx
        .mcap_writer_with_options(McapWriteOptions::new().compression(None))
        .create_new_buffered_file(path)
        .with_context(|| format!("creating {}", path.display()))?;
    let map_ch = ctx.channel_builder("/scene/map").build::<SceneUpdate>();
    let scene_ch = ctx.channel_builder("/scene").build::<SceneUpdate>();
    let n = rec.scenario.agents.len();
    let agents = AgentChannels::new(&ctx, n)?;
    let mut messages = 0u64;
    if let Some(f) = rec.frames.first() {
        let t = log_time(rec, f);
        map_ch.log_with_time(&map(rec, stamp(t)), t);
        messages += 1;
    }
    for f in &rec.frames {
        let t = log_time(rec, f);
        let ts = stamp(t);
        scene_ch.log_with_time(&scene(rec, f, ts), t);
        messages += 1 + agents.log(f, t, ts)?;
    }
    writer
        .write_metadata("murmur", metadata.clone())
        .context("writing MCAP metadata")?;
    writer
        .close()
        .with_context(|| format!("finishing {}", path.display()))?;
    Ok(McapStats {
        messages,
        channels: 2 + 3 * n,
        bytes: std::fs::metadata(path).map_or(0, |m| m.len()),
        seconds: started.elapsed().as_secs_f64(),
    })
}
