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

/// Reads and parses a scenario file.
pub fn from_toml_file(path: &Path) -> Result<Scenario, ScenarioError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ScenarioError::Io {
        path: shown.clone(),
        reason: e.to_string(),
    })?;
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scenario");
    from_toml_str(&text, &shown, stem)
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
