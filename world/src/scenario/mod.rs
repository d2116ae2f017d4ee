//! Scenarios: who starts where, who goes where, and what stands in the way.
//!
//! Built-in scenarios are generated from a name, a few options and a seed (see [`builtin`]);
//! any other setup comes from a TOML file (see [`file`]). Both end in the same [`Scenario`],
//! which is validated once, with messages that name the offending field and value, before any
//! episode (or process) starts.

#[cfg(feature = "cli")]
mod args;
pub mod builtin;
pub mod file;
mod partial;

use crate::geometry::{Shape, v2};
use murmur_protocol::{MAX_AGENTS, MAX_TICKS};
use serde::{Deserialize, Serialize};

#[cfg(feature = "cli")]
pub use args::ScenarioArgs;
pub use builtin::{BUILTIN_NAMES, ScenarioOptions, builtin};

/// Largest |coordinate| (metres) of any start, goal or obstacle point. The occupancy grid
/// (0.1 m cells) spans the obstacles' bounding box, so ±250 m bounds it by 5 000 × 5 000 cells
/// (25 MB), and `f32` observations still resolve 0.03 mm there. Without a bound a 1e5 m
/// obstacle asked for a 1.1 TB grid, and a 1e308 m wall overflowed the grid size, invisible to
/// sensing while it still collided.
pub const MAX_COORD_M: f64 = 250.0;
/// Largest robot radius, metres (a robot larger than its own 3 m crop cannot see its edge).
pub const MAX_RADIUS_M: f64 = 1.5;
/// Largest preferred speed, m/s: 100 m per tick of 0.1 s already crosses any map at once.
pub const MAX_SPEED_MPS: f64 = 100.0;
/// Largest episode limit, ticks (200 times the paper's 500; the trajectories of 128 agents
/// over it take about 1.6 GB, past which memory, not the limit, would stop the run).
pub const MAX_EPISODE_TICKS: u32 = 100_000;
/// Most vertices of one polygon obstacle, and of all the obstacles of a scenario. Every
/// segment test (a collision check, a line of sight, the channel's wall count) walks them, so a
/// map of 100 000-vertex polygons made three episodes take 154 s (issue 35); a building's
/// floor plan needs hundreds.
pub const MAX_POLYGON_VERTICES: usize = 1_000;
pub const MAX_TOTAL_VERTICES: usize = 20_000;
/// Largest |heading| a scenario may give, radians: the world wraps it, and beyond a few
/// thousand the f32 the observation carries has lost the angle's fraction.
pub const MAX_HEADING_RAD: f64 = 1_000.0;
/// Largest scenario file read, bytes (a scenario of 128 agents and a detailed map is tens of
/// kB; a path linked to /dev/zero must not be read until memory runs out).
pub const MAX_FILE_BYTES: u64 = 4 * 1024 * 1024;

/// A number as an error message should show it: plain, or in exponent form when huge or tiny
/// (`1e308` rather than 309 digits).
pub fn num(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-4..1e9).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// `x` is finite and within `lo..=hi`, also after the `f32` rounding of the wire protocol.
pub fn within(x: f64, lo: f64, hi: f64) -> bool {
    x.is_finite() && (x as f32).is_finite() && x >= lo && x <= hi
}
pub use file::{from_toml_file, from_toml_str};

/// One robot's task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentSpec {
    pub start: [f64; 2],
    pub goal: [f64; 2],
    pub radius: f64,
    pub v_pref: f64,
    /// Initial heading; `None` faces the goal (as gym-collision-avoidance does).
    pub heading: Option<f64>,
}

/// A fully specified episode setup.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    pub name: String,
    pub agents: Vec<AgentSpec>,
    pub obstacles: Vec<Shape>,
    pub max_ticks: u32,
    /// Every parameter the paper does not give, as chosen here, printed with the results.
    pub params: Vec<(String, String)>,
    /// Show each robot a subgoal along a grid route round the obstacles instead of its goal
    /// when the goal is out of straight sight ([`crate::route`]); off: the paper's observation.
    #[serde(default)]
    pub subgoals: bool,
}

/// A scenario that cannot be run; the message names the field and the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("{0}")]
    Invalid(String),
    #[error("unknown scenario `{name}`: expected one of {}, or a path to a .toml file", BUILTIN_NAMES.join(", "))]
    UnknownName { name: String },
    #[error("cannot read scenario file {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("scenario file {path}: {reason}")]
    Parse { path: String, reason: String },
}

impl Scenario {
    /// A scenario assembled in code (tests, tools), with the defaults of the paper.
    pub fn custom(name: &str, agents: Vec<AgentSpec>, obstacles: Vec<Shape>) -> Self {
        Self {
            name: name.to_string(),
            agents,
            obstacles,
            max_ticks: MAX_TICKS,
            params: vec![],
            subgoals: false,
        }
    }

    /// Refuses what cannot be simulated meaningfully: non-positive sizes and speeds, too many
    /// agents for the protocol, robots that start overlapping each other or an obstacle, goals
    /// inside obstacles or on top of each other.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |m: String| Err(ScenarioError::Invalid(m));
        let n = self.agents.len();
        if n == 0 {
            return bad("agents: a scenario needs at least 1 agent, found 0".into());
        }
        if n > MAX_AGENTS {
            return bad(format!(
                "agents: {n} agents, but the protocol carries at most {MAX_AGENTS}"
            ));
        }
        if self.max_ticks == 0 || self.max_ticks > MAX_EPISODE_TICKS {
            return bad(format!(
                "max_ticks = {}: must be in 1..={MAX_EPISODE_TICKS}",
                self.max_ticks
            ));
        }
        let mut vertices = 0usize;
        for (i, s) in self.obstacles.iter().enumerate() {
            let field = format!("obstacles[{i}]");
            s.validate(&field).map_err(ScenarioError::Invalid)?;
            if let Shape::Polygon { vertices: v } = s {
                if v.len() > MAX_POLYGON_VERTICES {
                    return bad(format!(
                        "{field}.vertices: {} vertices; a polygon may have at most {MAX_POLYGON_VERTICES}",
                        v.len()
                    ));
                }
                vertices += v.len();
            } else {
                vertices += 4;
            }
            if vertices > MAX_TOTAL_VERTICES {
                return bad(format!(
                    "obstacles: more than {MAX_TOTAL_VERTICES} vertices in all (counting 4 per rect and circle) by obstacles[{i}]"
                ));
            }
            let (lo, hi) = s.bounds();
            if ![lo.x, lo.y, hi.x, hi.y]
                .iter()
                .all(|&c| within(c, -MAX_COORD_M, MAX_COORD_M))
            {
                return bad(format!(
                    "{field}: spans [{}, {}] to [{}, {}]; every point must lie within ±{MAX_COORD_M} m",
                    num(lo.x),
                    num(lo.y),
                    num(hi.x),
                    num(hi.y)
                ));
            }
        }
        for (i, a) in self.agents.iter().enumerate() {
            if !(within(a.radius, 0.0, MAX_RADIUS_M) && a.radius > 0.0) {
                return bad(format!(
                    "agents[{i}].radius = {}: must be > 0 and <= {MAX_RADIUS_M} m",
                    num(a.radius)
                ));
            }
            if !(within(a.v_pref, 0.0, MAX_SPEED_MPS) && a.v_pref > 0.0) {
                return bad(format!(
                    "agents[{i}].v_pref = {}: must be > 0 and <= {MAX_SPEED_MPS} m/s",
                    num(a.v_pref)
                ));
            }
            for (field, p) in [("start", a.start), ("goal", a.goal)] {
                if !p.iter().all(|&x| within(x, -MAX_COORD_M, MAX_COORD_M)) {
                    return bad(format!(
                        "agents[{i}].{field} = [{}, {}]: must be finite and within ±{MAX_COORD_M} m",
                        num(p[0]),
                        num(p[1])
                    ));
                }
                for (k, s) in self.obstacles.iter().enumerate() {
                    let clearance = s.signed_distance(v2(p)) - a.radius;
                    if clearance <= 0.0 {
                        return bad(format!(
                            "agents[{i}].{field} = [{}, {}]: the robot (radius {}) overlaps obstacles[{k}]",
                            p[0], p[1], a.radius
                        ));
                    }
                }
            }
            if let Some(h) = a.heading
                && !within(h, -MAX_HEADING_RAD, MAX_HEADING_RAD)
            {
                return bad(format!(
                    "agents[{i}].heading = {}: must be finite and within ±{MAX_HEADING_RAD} rad",
                    num(h)
                ));
            }
        }
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (&self.agents[i], &self.agents[j]);
                let reach = a.radius + b.radius;
                for (field, pa, pb) in [("start", a.start, b.start), ("goal", a.goal, b.goal)] {
                    let d = (v2(pa) - v2(pb)).norm();
                    if d <= reach {
                        return bad(format!(
                            "agents[{i}].{field} = [{}, {}] and agents[{j}].{field} = [{}, {}] overlap: \
                             centres {d:.3} m apart, radii sum to {reach} m",
                            pa[0], pa[1], pb[0], pb[1]
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The same scenario with subgoals on or off; on, the parameters say so (`subgoals=on`).
    pub fn with_subgoals(mut self, on: bool) -> Self {
        self.subgoals = on;
        self.params.retain(|(k, _)| k != "subgoals");
        if on {
            self.params.push(("subgoals".into(), "on".into()));
        }
        self
    }

    /// Parameters as `key=value` pairs on one line, for printing next to results.
    pub fn params_line(&self) -> String {
        self.params
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// Resolves a `--scenario` argument: a built-in name, or else a path to a TOML file.
pub fn resolve(name_or_path: &str, options: &ScenarioOptions) -> Result<Scenario, ScenarioError> {
    let scenario = if BUILTIN_NAMES.contains(&name_or_path) {
        builtin(name_or_path, options)?
    } else if name_or_path.ends_with(".toml") || std::path::Path::new(name_or_path).exists() {
        options.refuse_for_files()?;
        from_toml_file(std::path::Path::new(name_or_path))?.with_subgoals(options.subgoals)
    } else {
        return Err(ScenarioError::UnknownName {
            name: name_or_path.to_string(),
        });
    };
    scenario.validate()?;
    Ok(scenario)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_the_runtime_cannot_carry_and_maps_too_detailed_are_refused_by_name() {
        let one = |heading| {
            let mut s = Scenario::custom("t", vec![a([0.0, 0.0], [3.0, 0.0])], vec![]);
            s.agents[0].heading = Some(heading);
            s.validate().map_err(|e| e.to_string())
        };
        // f64-finite, f32-infinite: the runtimes used to disagree on it (issue 35).
        assert_eq!(
            one(1e308),
            Err("agents[0].heading = 1e308: must be finite and within ±1000 rad".into())
        );
        assert_eq!(
            one(3.5e38).unwrap_err().split(':').next(),
            Some("agents[0].heading = 3.5e38")
        );
        assert_eq!(one(-3.0), Ok(()));
        let ring = |n: usize| Shape::Polygon {
            vertices: (0..n)
                .map(|k| {
                    let t = std::f64::consts::TAU * k as f64 / n as f64;
                    [10.0 + t.cos(), 10.0 + t.sin()]
                })
                .collect(),
        };
        let map = |obstacles| {
            Scenario::custom("t", vec![a([0.0, 0.0], [3.0, 0.0])], obstacles)
                .validate()
                .map_err(|e| e.to_string())
        };
        assert_eq!(map(vec![ring(MAX_POLYGON_VERTICES)]), Ok(()));
        assert_eq!(
            map(vec![ring(MAX_POLYGON_VERTICES + 1)]),
            Err("obstacles[0].vertices: 1001 vertices; a polygon may have at most 1000".into())
        );
        let e = map(vec![ring(MAX_POLYGON_VERTICES); 21]).unwrap_err();
        assert!(
            e.starts_with("obstacles: more than 20000 vertices in all"),
            "{e}"
        );
        assert!(e.ends_with("by obstacles[20]"), "{e}");
    }

    #[test]
    fn a_scenario_file_is_read_to_a_bounded_size() {
        let e = from_toml_file(std::path::Path::new("/dev/zero"))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "cannot read scenario file /dev/zero: longer than 4194304 bytes, the most this file may have"
        );
    }

    fn a(start: [f64; 2], goal: [f64; 2]) -> AgentSpec {
        AgentSpec {
            start,
            goal,
            radius: 0.5,
            v_pref: 1.0,
            heading: None,
        }
    }

    fn err(s: &Scenario) -> String {
        s.validate().unwrap_err().to_string()
    }

    #[test]
    fn overlapping_starts_are_named() {
        let s = Scenario::custom(
            "t",
            vec![a([0.0, 0.0], [5.0, 0.0]), a([0.9, 0.0], [5.0, 3.0])],
            vec![],
        );
        assert_eq!(
            err(&s),
            "agents[0].start = [0, 0] and agents[1].start = [0.9, 0] overlap: centres 0.900 m apart, radii sum to 1 m"
        );
    }

    #[test]
    fn start_or_goal_in_obstacle_is_named() {
        let wall = Shape::Rect {
            center: [5.0, 0.0],
            size: [1.0, 1.0],
        };
        let s = Scenario::custom("t", vec![a([0.0, 0.0], [5.0, 0.0])], vec![wall.clone()]);
        assert_eq!(
            err(&s),
            "agents[0].goal = [5, 0]: the robot (radius 0.5) overlaps obstacles[0]"
        );
        let s = Scenario::custom("t", vec![a([5.0, 0.8], [0.0, 0.0])], vec![wall]);
        assert!(err(&s).starts_with("agents[0].start = [5, 0.8]"));
    }

    #[test]
    fn radius_speed_and_count_are_checked() {
        let mut s = Scenario::custom("t", vec![a([0.0, 0.0], [5.0, 0.0])], vec![]);
        s.agents[0].radius = 0.0;
        assert_eq!(err(&s), "agents[0].radius = 0: must be > 0 and <= 1.5 m");
        s.agents[0].radius = 0.5;
        s.agents[0].v_pref = -1.0;
        assert_eq!(err(&s), "agents[0].v_pref = -1: must be > 0 and <= 100 m/s");
        // Finite in f64 but not in f32 (the wire's type): refused.
        s.agents[0].v_pref = 1e39;
        assert_eq!(
            err(&s),
            "agents[0].v_pref = 1e39: must be > 0 and <= 100 m/s"
        );
        s.agents[0].v_pref = 1.0;
        s.agents[0].goal = [1e308, 0.0];
        assert_eq!(
            err(&s),
            "agents[0].goal = [1e308, 0]: must be finite and within ±250 m"
        );
        s.agents[0].goal = [5.0, 0.0];
        s.max_ticks = u32::MAX;
        assert_eq!(err(&s), "max_ticks = 4294967295: must be in 1..=100000");
        s.max_ticks = 500;
        s.obstacles = vec![Shape::Rect {
            center: [0.0, 10.0],
            size: [1e5, 1.0],
        }];
        assert_eq!(
            err(&s),
            "obstacles[0]: spans [-50000, 9.5] to [50000, 10.5]; every point must lie within ±250 m"
        );
        s.obstacles.clear();
        let many = (0..MAX_AGENTS + 1)
            .map(|k| a([3.0 * k as f64, 0.0], [3.0 * k as f64, 5.0]))
            .collect();
        let s = Scenario::custom("t", many, vec![]);
        assert_eq!(
            err(&s),
            format!(
                "agents: {} agents, but the protocol carries at most {MAX_AGENTS}",
                MAX_AGENTS + 1
            )
        );
    }

    #[test]
    fn unknown_names_list_the_choices() {
        let e = resolve("circel", &ScenarioOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("unknown scenario `circel`: expected one of circle, formation"),
            "{e}"
        );
    }
}
