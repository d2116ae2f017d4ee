//! `recording.bin`: every tick of an episode (tick 0 included) with the requests of each, for
//! plots, animated replays and MCAP exports. The multi-process world writes one per run; the
//! in-process evaluator keeps the same [`Frame`]s of its episodes.
//!
//! The file is bincode 2 (serde, standard configuration) of the wire form below, preceded by
//! nothing; its first field is an 8-byte marker naming the version. Version 2 (`murmrec2`)
//! added the requests of each tick ([`Frame::links`]); version 1 (`murmrec1`) files still
//! read, with no requests. The scenario's obstacles travel as a mirror of [`Shape`] without
//! serde's internal tag (bincode cannot read internally tagged enums back); readers only see
//! [`Recording`].

use crate::episode::Trajectory;
use crate::geometry::Shape;
use crate::scenario::{AgentSpec, Scenario};
use crate::sim::World;
use murmur_protocol::{Action, AgentStatus, LinkOutcome};
use serde::{Deserialize, Serialize};
#[cfg(feature = "recording")]
use {anyhow::Context, anyhow::Result, std::path::Path};

/// One request of a tick (one chosen link of one agent's action): who asked whom, how it
/// ended and, answered, its round trip (measured in a swarm, the channel's delay where time
/// is simulated).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Link {
    pub from: u32,
    pub to: u32,
    /// [`LinkOutcome`] as `u8`.
    pub outcome: u8,
    pub rtt_us: u32,
}

impl Link {
    /// The links of `a`, agent `a.agent_id`'s action.
    pub fn of(a: &Action) -> impl Iterator<Item = Link> + '_ {
        a.links().iter().map(|r| Link {
            from: a.agent_id,
            to: u32::from(r.peer),
            outcome: r.outcome,
            rtt_us: r.rtt_us,
        })
    }

    pub fn outcome(&self) -> Option<LinkOutcome> {
        LinkOutcome::from_u8(self.outcome)
    }
}

/// One agent's decision of a tick, as its action said it (before the world's clamps).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Decided {
    pub agent: u32,
    /// Index into the 27 actions, or −1 for a continuous one.
    pub action_index: i32,
    pub speed: f32,
    pub turn: f32,
    /// The collision shield replaced the policy's own choice.
    pub shielded: bool,
}

/// What the actions taken for one tick said beyond the commands: their decisions and
/// requests, gathered as they come in by both runtimes (the in-process loop and the swarm).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TickLog {
    pub decisions: Vec<Decided>,
    pub links: Vec<Link>,
}

impl TickLog {
    pub fn add(&mut self, a: &Action) {
        self.decisions.push(Decided {
            agent: a.agent_id,
            action_index: a.action_index,
            speed: a.speed,
            turn: a.turn,
            shielded: a.shield_overrides > 0,
        });
        self.links.extend(Link::of(a));
    }
}

/// The state of every agent after one tick (`tick` 0 = the starts), and the decisions and
/// requests that made that tick's step (empty at tick 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    pub tick: u32,
    /// Microseconds from the first frame to this one on the world's clock (0 where time is
    /// simulated: the in-process evaluator).
    pub wall_us: u64,
    pub positions: Vec<[f64; 2]>,
    pub headings: Vec<f64>,
    /// [`AgentStatus`] as `u8`.
    pub statuses: Vec<u8>,
    pub decisions: Vec<Decided>,
    pub links: Vec<Link>,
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
            wall_us: 0,
            decisions: Vec::new(),
            links: Vec::new(),
        }
    }

    /// This frame with the tick's decisions and requests (taken out of `log`).
    pub fn with(mut self, log: &mut TickLog) -> Self {
        self.decisions = std::mem::take(&mut log.decisions);
        self.links = std::mem::take(&mut log.links);
        self
    }

    pub fn at_wall_us(mut self, us: u64) -> Self {
        self.wall_us = us;
        self
    }

    /// Request `l` as a segment between its two robots where they stand in this frame, with
    /// its outcome (none for an unknown outcome or agent).
    pub fn segment(&self, l: &Link) -> Option<(LinkOutcome, [f64; 2], [f64; 2])> {
        Some((
            l.outcome()?,
            *self.positions.get(l.from as usize)?,
            *self.positions.get(l.to as usize)?,
        ))
    }

    pub fn status(&self, i: usize) -> AgentStatus {
        self.statuses
            .get(i)
            .and_then(|&s| AgentStatus::from_u32(u32::from(s)))
            .unwrap_or(AgentStatus::Active)
    }
}

/// Positions per tick and the last frame's statuses, as the plots take them.
pub fn trajectory_of(frames: &[Frame]) -> Trajectory {
    Trajectory {
        positions: frames.iter().map(|f| f.positions.clone()).collect(),
        final_status: frames
            .last()
            .map(|f| (0..f.statuses.len()).map(|i| f.status(i)).collect())
            .unwrap_or_default(),
    }
}

/// A whole run: the scenario, the physics step and one frame per tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub scenario: Scenario,
    /// Physics step, seconds.
    pub dt: f64,
    /// Whether the ticks followed the wall clock (a realtime swarm): then a replay's time is
    /// `started_unix_ns` plus each frame's `wall_us`, else tick × dt.
    pub realtime: bool,
    /// Wall-clock time of the first frame, ns since the Unix epoch (0 if not known: eval).
    pub started_unix_ns: u64,
    pub frames: Vec<Frame>,
}

impl Recording {
    /// Positions per tick and the last frame's statuses, as the plots take them.
    pub fn trajectory(&self) -> Trajectory {
        trajectory_of(&self.frames)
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
struct WireRecording<F> {
    /// Format marker and version, so that a foreign file is refused with a clear message.
    magic: [u8; 8],
    scenario: WireScenario,
    dt: f64,
    frames: Vec<F>,
}

/// Version 2: version 1's layout, then the clock. (Appended, so that the marker, scenario and
/// step read the same in both versions.)
#[derive(Serialize, Deserialize)]
struct WireRecordingV2 {
    head: WireRecording<Frame>,
    realtime: bool,
    started_unix_ns: u64,
}

/// Version 1's frame: no requests.
#[derive(Serialize, Deserialize)]
struct FrameV1 {
    tick: u32,
    positions: Vec<[f64; 2]>,
    headings: Vec<f64>,
    statuses: Vec<u8>,
}

const MAGIC: [u8; 8] = *b"murmrec2";
const MAGIC_V1: [u8; 8] = *b"murmrec1";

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

/// Encodes a recording (bincode 2, serde, standard configuration), version 2.
#[cfg(feature = "recording")]
pub fn encode(r: &Recording) -> Result<Vec<u8>> {
    let w = WireRecordingV2 {
        head: WireRecording {
            magic: MAGIC,
            scenario: wire_scenario(&r.scenario),
            dt: r.dt,
            frames: r.frames.clone(),
        },
        realtime: r.realtime,
        started_unix_ns: r.started_unix_ns,
    };
    bincode::serde::encode_to_vec(&w, bincode::config::standard()).context("encoding recording")
}

/// The 8-byte marker at the start of an encoding (bincode writes a fixed array as its bytes).
#[cfg(feature = "recording")]
fn marker(bytes: &[u8]) -> Option<[u8; 8]> {
    bytes.get(..8)?.try_into().ok()
}

/// Decodes what [`encode`] wrote, or a version 1 recording (its frames without requests).
#[cfg(feature = "recording")]
pub fn decode(bytes: &[u8]) -> Result<Recording> {
    let cfg = bincode::config::standard();
    let (w, realtime, started_unix_ns) = match marker(bytes) {
        Some(MAGIC) => {
            let (v2, _): (WireRecordingV2, usize) =
                bincode::serde::decode_from_slice(bytes, cfg)
                    .context("corrupt murmur recording (version 2)")?;
            (v2.head, v2.realtime, v2.started_unix_ns)
        }
        Some(MAGIC_V1) => {
            let (v1, _): (WireRecording<FrameV1>, usize) =
                bincode::serde::decode_from_slice(bytes, cfg)
                    .context("corrupt murmur recording (version 1)")?;
            (upgrade_v1(v1), false, 0)
        }
        m => anyhow::bail!(
            "not a murmur recording (format marker {:?}; this build reads murmrec1 and murmrec2)",
            m.map(|m| String::from_utf8_lossy(&m).into_owned())
                .unwrap_or_else(|| "missing".into())
        ),
    };
    check_frames(w.scenario.agents.len(), &w.frames)?;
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
        realtime,
        started_unix_ns,
        frames: w.frames,
    })
}

/// Version 1's frames as version 2's: no decisions, no requests, no wall clock.
#[cfg(feature = "recording")]
fn upgrade_v1(v1: WireRecording<FrameV1>) -> WireRecording<Frame> {
    WireRecording {
        magic: v1.magic,
        scenario: v1.scenario,
        dt: v1.dt,
        frames: v1
            .frames
            .into_iter()
            .map(|f| Frame {
                tick: f.tick,
                wall_us: 0,
                positions: f.positions,
                headings: f.headings,
                statuses: f.statuses,
                decisions: Vec::new(),
                links: Vec::new(),
            })
            .collect(),
    }
}

/// Every frame of a run of `n` agents has a value per agent, and names only agents of the run
/// and known outcomes.
#[cfg(feature = "recording")]
fn check_frames(n: usize, frames: &[Frame]) -> Result<()> {
    for f in frames {
        anyhow::ensure!(
            f.positions.len() == n && f.headings.len() == n && f.statuses.len() == n,
            "corrupt recording: frame of tick {} has {} positions for {n} agents",
            f.tick,
            f.positions.len()
        );
        if let Some(d) = f.decisions.iter().find(|d| d.agent as usize >= n) {
            anyhow::bail!(
                "corrupt recording: tick {} has a decision of agent {} in a run of {n} agents",
                f.tick,
                d.agent
            );
        }
        if let Some(l) = f
            .links
            .iter()
            .find(|l| l.from as usize >= n || l.to as usize >= n || l.outcome().is_none())
        {
            anyhow::bail!(
                "corrupt recording: tick {} has a request {} -> {} (outcome {}) in a run of {n} agents",
                f.tick,
                l.from,
                l.to,
                l.outcome
            );
        }
    }
    Ok(())
}

#[cfg(feature = "recording")]
fn wire_scenario(s: &Scenario) -> WireScenario {
    WireScenario {
        name: s.name.clone(),
        agents: s.agents.clone(),
        obstacles: s.obstacles.iter().map(to_wire).collect(),
        max_ticks: s.max_ticks,
        params: s.params.clone(),
    }
}

/// Writes `r` to `path` (through a temporary file, so a reader never sees half a recording).
#[cfg(feature = "recording")]
pub fn write(path: &Path, r: &Recording) -> Result<()> {
    let bytes = encode(r)?;
    let tmp = path.with_extension("bin.tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// Reads a recording written by [`write`].
#[cfg(feature = "recording")]
pub fn read(path: &Path) -> Result<Recording> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    decode(&bytes).with_context(|| format!("reading {}", path.display()))
}

#[cfg(all(test, feature = "recording"))]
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
        for k in 0..3u32 {
            let cmds = vec![
                Some(Command {
                    speed: 1.0,
                    turn: 0.1
                });
                w.agents.len()
            ];
            w.step(&cmds);
            let mut log = TickLog::default();
            let mut a = Action::new(w.tick - 1, k, 3, 1.0, 0.1);
            a.set_links(&[murmur_protocol::LinkRecord::new(
                k + 1,
                LinkOutcome::Late,
                0,
            )]);
            log.add(&a);
            frames.push(
                Frame::of(&w)
                    .with(&mut log)
                    .at_wall_us(u64::from(k) * 100_000),
            );
            assert_eq!(log, TickLog::default(), "taken out of the log");
        }
        let r = Recording {
            scenario: s,
            dt: 0.1,
            realtime: true,
            started_unix_ns: 1_766_000_000_000_000_000,
            frames,
        };
        assert_eq!(
            r.frames[1].links,
            vec![Link {
                from: 0,
                to: 1,
                outcome: LinkOutcome::Late as u8,
                rtt_us: 0
            }]
        );
        assert_eq!(r.frames[2].decisions[0].agent, 1);
        let back = decode(&encode(&r).unwrap()).unwrap();
        assert_eq!(back, r);
        let t = back.trajectory();
        assert_eq!(t.positions.len(), 4);
        assert_eq!(
            t.final_status,
            vec![AgentStatus::Active; r.scenario.agents.len()]
        );
        assert!(decode(b"garbage").is_err());
        // A request naming an agent outside the run is refused.
        let mut bad = r.clone();
        bad.frames[1].links[0].to = 99;
        let err = decode(&encode(&bad).unwrap()).unwrap_err();
        assert!(
            format!("{err:#}").contains("tick 1 has a request 0 -> 99"),
            "{err:#}"
        );
    }

    #[test]
    fn version_1_still_reads_without_requests() {
        let s = crate::scenario::resolve("sparse", &Default::default()).unwrap();
        let w = World::new(&s);
        let f = Frame::of(&w);
        let v1 = WireRecording {
            magic: MAGIC_V1,
            scenario: wire_scenario(&s),
            dt: 0.1,
            frames: vec![FrameV1 {
                tick: f.tick,
                positions: f.positions.clone(),
                headings: f.headings.clone(),
                statuses: f.statuses.clone(),
            }],
        };
        let bytes = bincode::serde::encode_to_vec(&v1, bincode::config::standard()).unwrap();
        assert_eq!(&bytes[..8], b"murmrec1");
        let back = decode(&bytes).unwrap();
        assert_eq!(back.frames, vec![f]);
        assert!(!back.realtime);
        assert_eq!(back.scenario.agents, s.agents);
        let mut other = bytes.clone();
        other[..8].copy_from_slice(b"murmrec9");
        let err = decode(&other).unwrap_err();
        assert!(format!("{err:#}").contains("murmrec9"), "{err:#}");
    }
}
