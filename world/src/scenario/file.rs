//! Scenario files in TOML. Unknown keys are errors (a typo must not silently fall back to a
//! default), and every value is validated with the field named.
//!
//! ```toml
//! name = "corridor"            # optional; default: the file name without extension
//! max_ticks = 500              # optional
//! [defaults]                   # optional; per-agent values override these
//! radius = 0.5
//! v_pref = 1.0
//! [[agents]]
//! start = [0.0, 0.0]
//! goal = [6.0, 0.0]
//! [[agents]]
//! start = [6.0, 0.3]
//! goal = [0.0, 0.3]
//! radius = 0.4
//! heading = 3.14               # optional; default: facing the goal
//! [[obstacles]]
//! kind = "rect"                # rect {center, size} | circle {center, radius} | polygon {vertices}
//! center = [3.0, 2.0]
//! size = [1.0, 2.0]
//! ```

use super::{AgentSpec, Scenario, ScenarioError};
use crate::geometry::Shape;
use murmur_protocol::{DEFAULT_RADIUS, DEFAULT_V_PREF, MAX_TICKS};
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileDefaults {
    radius: Option<f64>,
    v_pref: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileAgent {
    start: [f64; 2],
    goal: [f64; 2],
    radius: Option<f64>,
    v_pref: Option<f64>,
    heading: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileScenario {
    name: Option<String>,
    max_ticks: Option<u32>,
    defaults: Option<FileDefaults>,
    agents: Vec<FileAgent>,
    #[serde(default)]
    obstacles: Vec<Shape>,
}

/// Parses a scenario from TOML text; `origin` names the source in messages. The result is
/// validated.
pub fn from_toml_str(
    text: &str,
    origin: &str,
    default_name: &str,
) -> Result<Scenario, ScenarioError> {
    let f: FileScenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
        path: origin.to_string(),
        reason: e.to_string().trim_end().replace('\n', " | "),
    })?;
    let defaults = f.defaults.unwrap_or(FileDefaults {
        radius: None,
        v_pref: None,
    });
    let radius = defaults.radius.unwrap_or(DEFAULT_RADIUS);
    let v_pref = defaults.v_pref.unwrap_or(DEFAULT_V_PREF);
    let agents = f
        .agents
        .into_iter()
        .map(|a| AgentSpec {
            start: a.start,
            goal: a.goal,
            radius: a.radius.unwrap_or(radius),
            v_pref: a.v_pref.unwrap_or(v_pref),
            heading: a.heading,
        })
        .collect();
    let s = Scenario {
        name: f.name.unwrap_or_else(|| default_name.to_string()),
        agents,
        obstacles: f.obstacles,
        max_ticks: f.max_ticks.unwrap_or(MAX_TICKS),
        params: vec![("file".into(), origin.to_string())],
        subgoals: false,
    };
    s.validate().map_err(|e| match e {
        ScenarioError::Invalid(m) => ScenarioError::Parse {
            path: origin.to_string(),
            reason: m,
        },
        other => other,
    })?;
    Ok(s)
}

/// Reads and parses a scenario file, at most [`super::MAX_FILE_BYTES`] of it.
pub fn from_toml_file(path: &Path) -> Result<Scenario, ScenarioError> {
    let shown = path.display().to_string();
    let text = crate::sensing::read_bounded(path, super::MAX_FILE_BYTES).map_err(|reason| {
        ScenarioError::Io {
            path: shown.clone(),
            reason,
        }
    })?;
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scenario");
    from_toml_str(&text, &shown, stem)
}

/// Writes `s` in the format [`from_toml_str`] reads, which gives back its name, `max_ticks`,
/// agents (every agent with its own radius and speed, its heading when set) and obstacles
/// exactly: numbers are written as the shortest text that parses to the same `f64`. The
/// parameters and `subgoals` are not part of the format.
pub fn to_toml_string(s: &Scenario) -> String {
    use std::fmt::Write;
    fn num(x: f64) -> String {
        match x {
            x if x.is_nan() => "nan".into(),
            x if x.is_infinite() => if x > 0.0 { "inf" } else { "-inf" }.into(),
            x => format!("{x:?}"),
        }
    }
    fn pair(p: [f64; 2]) -> String {
        format!("[{}, {}]", num(p[0]), num(p[1]))
    }
    let mut name = String::from('"');
    for c in s.name.chars() {
        match c {
            '"' => name.push_str("\\\""),
            '\\' => name.push_str("\\\\"),
            c if c.is_control() => write!(name, "\\u{:04X}", c as u32).unwrap(),
            c => name.push(c),
        }
    }
    name.push('"');
    let mut t = format!("name = {name}\nmax_ticks = {}\n", s.max_ticks);
    for a in &s.agents {
        t += &format!(
            "\n[[agents]]\nstart = {}\ngoal = {}\nradius = {}\nv_pref = {}\n",
            pair(a.start),
            pair(a.goal),
            num(a.radius),
            num(a.v_pref)
        );
        if let Some(h) = a.heading {
            t += &format!("heading = {}\n", num(h));
        }
    }
    for o in &s.obstacles {
        t += "\n[[obstacles]]\n";
        match o {
            Shape::Rect { center, size } => {
                t += &format!(
                    "kind = \"rect\"\ncenter = {}\nsize = {}\n",
                    pair(*center),
                    pair(*size)
                )
            }
            Shape::Circle { center, radius } => {
                t += &format!(
                    "kind = \"circle\"\ncenter = {}\nradius = {}\n",
                    pair(*center),
                    num(*radius)
                )
            }
            Shape::Polygon { vertices } => {
                let v: Vec<String> = vertices.iter().map(|&p| pair(p)).collect();
                t += &format!("kind = \"polygon\"\nvertices = [{}]\n", v.join(", "));
            }
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "corridor"
[defaults]
radius = 0.4
[[agents]]
start = [0, 0]
goal = [6.0, 0.0]
[[agents]]
start = [6.0, 1.0]
goal = [0.0, 1.0]
v_pref = 0.5
[[obstacles]]
kind = "circle"
center = [3.0, 4.0]
radius = 1.0
"#;

    fn err(text: &str) -> String {
        from_toml_str(text, "t.toml", "t").unwrap_err().to_string()
    }

    #[test]
    fn parses_defaults_and_overrides() {
        let s = from_toml_str(GOOD, "t.toml", "t").unwrap();
        assert_eq!(s.name, "corridor");
        assert_eq!(s.agents.len(), 2);
        assert_eq!(s.agents[0].radius, 0.4);
        assert_eq!(s.agents[0].v_pref, 1.0);
        assert_eq!(s.agents[1].v_pref, 0.5);
        assert_eq!(
            s.obstacles,
            vec![Shape::Circle {
                center: [3.0, 4.0],
                radius: 1.0
            }]
        );
        assert_eq!(s.max_ticks, 500);
    }

    #[test]
    fn unknown_and_missing_keys_are_named() {
        let e = err(&GOOD.replace("v_pref = 0.5", "vpref = 0.5"));
        assert!(e.contains("unknown field `vpref`"), "{e}");
        let e = err(&GOOD.replace("goal = [0.0, 1.0]\n", ""));
        assert!(e.contains("missing field `goal`"), "{e}");
        let e = err(&GOOD.replace("kind = \"circle\"", "kind = \"blob\""));
        assert!(e.contains("blob"), "{e}");
    }

    #[test]
    fn written_files_read_back_the_same_scenario() {
        let agent = |start, goal, heading| AgentSpec {
            start,
            goal,
            radius: 0.35,
            v_pref: 0.1 + 0.2,
            heading,
        };
        let s = Scenario {
            name: "odd \"name\" \\ é\ttab".into(),
            agents: vec![
                agent([0.0, -0.0], [1e-7, 6.25], None),
                agent(
                    [-3.000000000000001, 1e16 / 1e15],
                    [7.0, 1.0 / 3.0],
                    Some(-2.75),
                ),
            ],
            obstacles: vec![
                Shape::Rect {
                    center: [3.0, 2.5],
                    size: [1.0, 0.1],
                },
                Shape::Circle {
                    center: [-4.0, 4.0],
                    radius: 2.0 / 3.0,
                },
                Shape::Polygon {
                    vertices: vec![[10.0, 10.0], [12.5, 10.0], [11.0, 12.0 + 1e-9]],
                },
            ],
            max_ticks: 321,
            params: vec![],
            subgoals: false,
        };
        let text = to_toml_string(&s);
        let back = from_toml_str(&text, "w.toml", "w").unwrap();
        assert_eq!(back.name, s.name);
        assert_eq!(back.agents, s.agents);
        assert_eq!(back.obstacles, s.obstacles);
        assert_eq!(back.max_ticks, s.max_ticks);
        assert!(text.contains("heading = -2.75\n") && text.matches("heading").count() == 1);
        assert!(text.contains("kind = \"polygon\"\nvertices = [[10.0, 10.0], [12.5, 10.0], "));
    }

    #[test]
    fn malformed_toml_is_reported_with_the_file() {
        let e = err("agents = [[[");
        assert!(e.starts_with("scenario file t.toml:"), "{e}");
    }

    #[test]
    fn invalid_values_name_field_and_value() {
        let e = err(&GOOD.replace("radius = 0.4", "radius = -0.4"));
        assert_eq!(
            e,
            "scenario file t.toml: agents[0].radius = -0.4: must be > 0 and <= 1.5 m"
        );
        let e = err(&GOOD.replace("start = [6.0, 1.0]", "start = [0.2, 0.1]"));
        assert!(
            e.contains("agents[0].start = [0, 0] and agents[1].start = [0.2, 0.1] overlap"),
            "{e}"
        );
        let e = err(&GOOD.replace("goal = [6.0, 0.0]", "goal = [3.0, 4.0]"));
        assert!(
            e.contains("agents[0].goal = [3, 4]: the robot (radius 0.4) overlaps obstacles[0]"),
            "{e}"
        );
    }
}

/// Generated scenario files: a fuzz of the parser and of validation that runs in CI time.
#[cfg(test)]
mod generated {
    use super::*;
    use crate::sim::{Command, World};
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::{RngCore, SeedableRng};

    struct Gen(ChaCha8Rng);

    impl Gen {
        fn below(&mut self, n: u32) -> u32 {
            self.0.next_u32() % n
        }

        /// A number as TOML text: mostly plausible, often extreme or not a number at all.
        fn number(&mut self) -> String {
            let plausible = (self.0.next_u32() as f64 / u32::MAX as f64) * 20.0 - 10.0;
            match self.below(60) {
                0 => "nan".into(),
                1 => "inf".into(),
                2 => "-inf".into(),
                3 => "1e308".into(),
                4 => "1e39".into(),
                5 => "-0.0".into(),
                6 => "0".into(),
                7 => "1e-300".into(),
                8 => format!("{}", 240.0 + plausible),
                9 => "\"x\"".into(),
                10 => "18446744073709551615".into(),
                _ => format!("{plausible:.3}"),
            }
        }

        fn pair(&mut self) -> String {
            match self.below(40) {
                0 => "[]".into(),
                1 => format!("[{}]", self.number()),
                2 => format!("[{}, {}, {}]", self.number(), self.number(), self.number()),
                3 => self.number(),
                _ => format!("[{}, {}]", self.number(), self.number()),
            }
        }

        fn scenario(&mut self) -> String {
            let mut t = String::new();
            if self.below(3) == 0 {
                let v = match self.below(5) {
                    0 => "0".to_string(),
                    1 => "4294967295".to_string(),
                    2 => "-3".to_string(),
                    3 => "100001".to_string(),
                    _ => format!("{}", 1 + self.below(600)),
                };
                t += &format!("max_ticks = {v}\n");
            }
            if self.below(4) == 0 {
                t += "name = \"g\"\n";
            }
            if self.below(3) == 0 {
                t += &format!("[defaults]\nradius = {}\n", self.number());
                if self.below(2) == 0 {
                    t += &format!("v_pref = {}\n", self.number());
                }
            }
            for _ in 0..self.below(5) {
                t += "[[agents]]\n";
                if self.below(40) != 0 {
                    t += &format!("start = {}\n", self.pair());
                }
                if self.below(40) != 0 {
                    t += &format!("goal = {}\n", self.pair());
                }
                for key in ["radius", "v_pref", "heading"] {
                    if self.below(8) == 0 {
                        t += &format!("{key} = {}\n", self.number());
                    }
                }
                if self.below(60) == 0 {
                    t += "gaol = [1.0, 2.0]\n";
                }
            }
            for _ in 0..self.below(3) {
                t += "[[obstacles]]\n";
                match self.below(5) {
                    0 => {
                        t += &format!(
                            "kind = \"rect\"\ncenter = {}\nsize = {}\n",
                            self.pair(),
                            self.pair()
                        )
                    }
                    1 => {
                        t += &format!(
                            "kind = \"circle\"\ncenter = {}\nradius = {}\n",
                            self.pair(),
                            self.number()
                        )
                    }
                    2 => {
                        t += "kind = \"polygon\"\nvertices = [";
                        for _ in 0..self.below(6) {
                            t += &format!("{}, ", self.pair());
                        }
                        t += "]\n";
                    }
                    3 => t += "kind = \"blob\"\n",
                    _ => t += &format!("center = {}\n", self.pair()),
                }
            }
            t
        }
    }

    /// What an error message must contain so a user can find what to fix: a field path, a
    /// value, or the TOML parser's own location.
    fn names_something(m: &str) -> bool {
        [
            "agents",
            "obstacles",
            "max_ticks",
            "radius",
            "v_pref",
            "=",
            "field",
            "line",
            "TOML",
        ]
        .iter()
        .any(|k| m.contains(k))
    }

    #[test]
    fn ten_thousand_generated_files_never_panic_and_every_rejection_names_a_field() {
        let mut g = Gen(ChaCha8Rng::seed_from_u64(2026));
        let (mut accepted, mut rejected) = (0, 0);
        for case in 0..10_000 {
            let text = g.scenario();
            let run = std::panic::catch_unwind(|| {
                match from_toml_str(&text, "g.toml", "g") {
                    Ok(s) => {
                        // Whatever validation lets through must simulate.
                        let mut w = World::new(&s);
                        let n = s.agents.len();
                        for _ in 0..3 {
                            w.step(&vec![
                                Some(Command {
                                    speed: 1.0,
                                    turn: 0.1
                                });
                                n
                            ]);
                        }
                        let mut obs = Vec::new();
                        w.observe_all(&mut obs);
                        assert!(obs.iter().all(|o| o.validate().is_ok()));
                        Ok(())
                    }
                    Err(e) => Err(e.to_string()),
                }
            });
            match run {
                Ok(Ok(())) => accepted += 1,
                Ok(Err(m)) => {
                    assert!(
                        m.starts_with("scenario file g.toml"),
                        "case {case}: {m}\n{text}"
                    );
                    assert!(names_something(&m), "case {case}: {m}\n{text}");
                    rejected += 1;
                }
                Err(_) => panic!("case {case} panicked:\n{text}"),
            }
        }
        // Both sides exercised (the generator is seeded, so these are fixed).
        assert!(
            accepted > 200 && rejected > 5_000,
            "{accepted} accepted, {rejected} rejected"
        );
    }
}
