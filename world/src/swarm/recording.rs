//! `recording.bin`: every tick of a swarm run (tick 0 included), for plots and replays.
//!
//! The file is bincode 2 (serde, standard configuration) of [`Recording`], preceded by nothing.
//! The scenario's obstacles travel as a mirror of [`Shape`] without serde's internal tag
//! (bincode cannot read internally tagged enums back); readers only see [`Recording`].

use crate::episode::Trajectory;
use crate::geometry::Shape;
use crate::scenario::{AgentSpec, Scenario};
use crate::sim::World;
use anyhow::{Context, Result};
use murmur_protocol::AgentStatus;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The state of every agent after one tick (`tick` 0 = the starts).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    pub tick: u32,
    pub positions: Vec<[f64; 2]>,
    pub headings: Vec<f64>,
    /// [`AgentStatus`] as `u8`.
    pub statuses: Vec<u8>,
}

impl Frame {
    pub fn of(world: &World) -> Self {
        Self {
            tick: world.tick,
            positions: world
                .agents
                .iter()
                .map(|a| [a.position.x, a.position.y])
                .collect(),
            headings: world.agents.iter().map(|a| a.heading).collect(),
            statuses: world.agents.iter().map(|a| a.status as u8).collect(),
        }
    }
}

/// A whole run: the scenario, the physics step and one frame per tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub scenario: Scenario,
    /// Physics step, seconds.
    pub dt: f64,
    pub frames: Vec<Frame>,
}

impl Recording {
    /// Positions per tick and the last frame's statuses, as the plots take them.
    pub fn trajectory(&self) -> Trajectory {
        Trajectory {
            positions: self.frames.iter().map(|f| f.positions.clone()).collect(),
            final_status: self
                .frames
                .last()
                .map(|f| {
                    f.statuses
                        .iter()
                        .map(|&s| {
                            AgentStatus::from_u32(u32::from(s)).unwrap_or(AgentStatus::Active)
                        })
                        .collect()
                })
                .unwrap_or_default(),
        }
    }
}

#[derive(Serialize, Deserialize)]
enum WireShape {
    Rect { center: [f64; 2], size: [f64; 2] },
    Circle { center: [f64; 2], radius: f64 },
    Polygon { vertices: Vec<[f64; 2]> },
}

#[derive(Serialize, Deserialize)]
struct WireScenario {
    name: String,
    agents: Vec<AgentSpec>,
    obstacles: Vec<WireShape>,
    max_ticks: u32,
    params: Vec<(String, String)>,
}

#[derive(Serialize, Deserialize)]
struct WireRecording {
    /// Format marker and version, so that a foreign file is refused with a clear message.
    magic: [u8; 8],
    scenario: WireScenario,
    dt: f64,
    frames: Vec<Frame>,
}

const MAGIC: [u8; 8] = *b"murmrec1";

fn to_wire(s: &Shape) -> WireShape {
    match s.clone() {
        Shape::Rect { center, size } => WireShape::Rect { center, size },
        Shape::Circle { center, radius } => WireShape::Circle { center, radius },
        Shape::Polygon { vertices } => WireShape::Polygon { vertices },
    }
}

fn from_wire(s: WireShape) -> Shape {
    match s {
        WireShape::Rect { center, size } => Shape::Rect { center, size },
        WireShape::Circle { center, radius } => Shape::Circle { center, radius },
        WireShape::Polygon { vertices } => Shape::Polygon { vertices },
    }
}

/// Encodes a recording (bincode 2, serde, standard configuration).
pub fn encode(r: &Recording) -> Result<Vec<u8>> {
    let w = WireRecording {
        magic: MAGIC,
        scenario: WireScenario {
            name: r.scenario.name.clone(),
            agents: r.scenario.agents.clone(),
            obstacles: r.scenario.obstacles.iter().map(to_wire).collect(),
            max_ticks: r.scenario.max_ticks,
            params: r.scenario.params.clone(),
        },
        dt: r.dt,
        frames: r.frames.clone(),
    };
    bincode::serde::encode_to_vec(&w, bincode::config::standard()).context("encoding recording")
}

/// Decodes what [`encode`] wrote.
pub fn decode(bytes: &[u8]) -> Result<Recording> {
    let (w, _): (WireRecording, usize) =
        bincode::serde::decode_from_slice(bytes, bincode::config::standard())
            .context("not a murmur recording (bincode decoding failed)")?;
    anyhow::ensure!(
        w.magic == MAGIC,
        "not a murmur recording (format marker {:?})",
        String::from_utf8_lossy(&w.magic)
    );
    let n = w.scenario.agents.len();
    for f in &w.frames {
        anyhow::ensure!(
            f.positions.len() == n && f.headings.len() == n && f.statuses.len() == n,
            "corrupt recording: frame of tick {} has {} positions for {n} agents",
            f.tick,
            f.positions.len()
        );
    }
    Ok(Recording {
        scenario: Scenario {
            name: w.scenario.name,
            agents: w.scenario.agents,
            obstacles: w.scenario.obstacles.into_iter().map(from_wire).collect(),
            max_ticks: w.scenario.max_ticks,
            subgoals: w
                .scenario
                .params
                .iter()
                .any(|(k, v)| k == "subgoals" && v == "on"),
            params: w.scenario.params,
        },
        dt: w.dt,
        frames: w.frames,
    })
}

/// Writes `r` to `path` (through a temporary file, so a reader never sees half a recording).
pub fn write(path: &Path, r: &Recording) -> Result<()> {
    let bytes = encode(r)?;
    let tmp = path.with_extension("bin.tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// Reads a recording written by [`write`].
pub fn read(path: &Path) -> Result<Recording> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    decode(&bytes).with_context(|| format!("reading {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Command;

    #[test]
    fn round_trips_with_obstacles_and_converts_to_a_trajectory() {
        let mut s = crate::scenario::resolve("sparse", &Default::default()).unwrap();
        s.obstacles.push(Shape::Polygon {
            vertices: vec![[30.0, 30.0], [31.0, 30.0], [30.0, 31.0]],
        });
        let mut w = World::new(&s);
        let mut frames = vec![Frame::of(&w)];
        for _ in 0..3 {
            let cmds = vec![
                Some(Command {
                    speed: 1.0,
                    turn: 0.1
                });
                w.agents.len()
            ];
            w.step(&cmds);
            frames.push(Frame::of(&w));
        }
        let r = Recording {
            scenario: s,
            dt: 0.1,
            frames,
        };
        let back = decode(&encode(&r).unwrap()).unwrap();
        assert_eq!(back, r);
        let t = back.trajectory();
        assert_eq!(t.positions.len(), 4);
        assert_eq!(
            t.final_status,
            vec![AgentStatus::Active; r.scenario.agents.len()]
        );
        assert!(decode(b"garbage").is_err());
    }
}
