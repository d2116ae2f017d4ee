//! The built-in scenarios of architecture §5. Every number the paper does not state is chosen here,
//! written in the generator's doc comment, and recorded in [`Scenario::params`] so that it is
//! printed with every result.

use super::{AgentSpec, Scenario, ScenarioError, partial};
use crate::geometry::{Shape, v2};
use murmur_protocol::{DEFAULT_RADIUS, DEFAULT_V_PREF, MAX_TICKS};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use std::f64::consts::TAU;

pub const BUILTIN_NAMES: &[&str] = &[
    "circle",
    "formation",
    "obstacles",
    "free",
    "intersection",
    "narrow",
    "sparse",
    "crossing",
    "pair-parallel",
    "pair-opposite",
    "blind-l",
    "blind-t",
    "doorway",
    "warehouse",
];

/// The knobs a user may turn on a built-in scenario; `None` takes the scenario's default.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScenarioOptions {
    pub agents: Option<usize>,
    pub radius: Option<f64>,
    /// Preferred speed of every agent, m/s.
    pub speed: Option<f64>,
    /// Lateral offset `x` of the pair scenarios, metres.
    pub offset: Option<f64>,
    pub seed: u64,
    /// Subgoals along grid routes ([`Scenario::subgoals`]); applies to scenario files too.
    pub subgoals: bool,
}

impl ScenarioOptions {
    /// A scenario file states everything itself; silently overriding it would hide mistakes.
    pub fn refuse_for_files(&self) -> Result<(), ScenarioError> {
        for (flag, set) in [
            ("--agents", self.agents.is_some()),
            ("--radius", self.radius.is_some()),
            ("--speed", self.speed.is_some()),
            ("--offset", self.offset.is_some()),
        ] {
            if set {
                return Err(ScenarioError::Invalid(format!(
                    "{flag}: does not apply to a scenario file (set it in the file)"
                )));
            }
        }
        Ok(())
    }
}

/// Uniform draws from a seeded ChaCha8 stream: the same seed gives the same scenario on every
/// machine (no thread-local randomness anywhere in murmur).
pub(super) struct Draw(ChaCha8Rng);

impl Draw {
    pub(super) fn new(seed: u64, salt: u64) -> Self {
        Self(ChaCha8Rng::seed_from_u64(
            seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ))
    }
    fn unit(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    pub(super) fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    pub(super) fn index(&mut self, n: usize) -> usize {
        ((self.unit() * n as f64) as usize).min(n - 1)
    }
}

/// Builds the built-in scenario `name`; the result is validated by the caller.
pub fn builtin(name: &str, o: &ScenarioOptions) -> Result<Scenario, ScenarioError> {
    let radius = o.radius.unwrap_or(DEFAULT_RADIUS);
    let v_pref = o.speed.unwrap_or(DEFAULT_V_PREF);
    for (flag, v, max, unit) in [
        ("--radius", radius, super::MAX_RADIUS_M, "m"),
        ("--speed", v_pref, super::MAX_SPEED_MPS, "m/s"),
    ] {
        if !(super::within(v, 0.0, max) && v > 0.0) {
            return Err(ScenarioError::Invalid(format!(
                "{flag} = {}: must be > 0 and <= {max} {unit}",
                super::num(v)
            )));
        }
    }
    if let Some(x) = o.offset
        && !super::within(x, -super::MAX_COORD_M, super::MAX_COORD_M)
    {
        return Err(ScenarioError::Invalid(format!(
            "--offset = {}: must be finite and within ±{} m",
            super::num(x),
            super::MAX_COORD_M
        )));
    }
    // Checked before any scenario allocates its agents (`--agents 10000000000` used to abort
    // on a 640 GB allocation before validation saw the count).
    match o.agents {
        Some(0) => {
            return Err(ScenarioError::Invalid(
                "--agents = 0: must be at least 1".into(),
            ));
        }
        Some(n) if n > murmur_protocol::MAX_AGENTS => {
            return Err(ScenarioError::Invalid(format!(
                "--agents = {n}: the protocol carries at most {} agents",
                murmur_protocol::MAX_AGENTS
            )));
        }
        _ => {}
    }
    if o.offset.is_some() && !name.starts_with("pair-") {
        return Err(ScenarioError::Invalid(format!(
            "--offset: applies to pair-parallel and pair-opposite only, not to `{name}`"
        )));
    }
    let mut s = match name {
        "circle" => circle(o.agents.unwrap_or(16), radius, v_pref, o.seed),
        "formation" => formation(o.agents.unwrap_or(16), radius, v_pref)?,
        "obstacles" => obstacles(o.agents.unwrap_or(32), radius, v_pref, o.seed),
        "free" => random_map(name, vec![], o.agents.unwrap_or(4), radius, v_pref, o.seed)?,
        "intersection" => intersection(o.agents.unwrap_or(4), radius, v_pref, o.seed)?,
        "narrow" => narrow(o.agents.unwrap_or(4), radius, v_pref, o.seed)?,
        "sparse" => {
            let shapes = sparse_obstacles(o.seed);
            random_map(name, shapes, o.agents.unwrap_or(4), radius, v_pref, o.seed)?
        }
        "crossing" => crossing(o.agents.unwrap_or(16), radius, v_pref, o.seed)?,
        "blind-l" => partial::blind_l(o.agents.unwrap_or(12), radius, v_pref, o.seed)?,
        "blind-t" => partial::blind_t(o.agents.unwrap_or(12), radius, v_pref, o.seed)?,
        "doorway" => partial::doorway(o.agents.unwrap_or(8), radius, v_pref, o.seed)?,
        "warehouse" => partial::warehouse(o.agents.unwrap_or(24), radius, v_pref, o.seed)?,
        "pair-parallel" | "pair-opposite" => {
            if let Some(n) = o.agents
                && n != 2
            {
                return Err(ScenarioError::Invalid(format!(
                    "--agents = {n}: `{name}` has exactly 2 agents"
                )));
            }
            pair(
                name == "pair-opposite",
                o.offset.unwrap_or(2.0),
                o.radius.unwrap_or(0.25),
                v_pref,
            )
        }
        _ => {
            return Err(ScenarioError::UnknownName {
                name: name.to_string(),
            });
        }
    };
    s.params.insert(0, ("seed".into(), o.seed.to_string()));
    s.params.push(("max_ticks".into(), s.max_ticks.to_string()));
    Ok(s.with_subgoals(o.subgoals))
}

/// Prepends the parameters every scenario with `n` agents records.
pub(super) fn with_common(
    n: usize,
    radius: f64,
    v_pref: f64,
    mut rest: Vec<(&'static str, String)>,
) -> Vec<(&'static str, String)> {
    let mut v = vec![
        ("agents", n.to_string()),
        ("radius", radius.to_string()),
        ("v_pref", v_pref.to_string()),
    ];
    v.append(&mut rest);
    v
}

pub(super) fn spec(start: [f64; 2], goal: [f64; 2], radius: f64, v_pref: f64) -> AgentSpec {
    AgentSpec {
        start,
        goal,
        radius,
        v_pref,
        heading: None,
    }
}

pub(super) fn scenario(
    name: &str,
    agents: Vec<AgentSpec>,
    obstacles: Vec<Shape>,
    params: Vec<(&str, String)>,
) -> Scenario {
    Scenario {
        name: name.to_string(),
        agents,
        obstacles,
        max_ticks: MAX_TICKS,
        params: params
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
        subgoals: false,
    }
}

/// Noise draws per agent before `circle` places it without noise.
pub const CIRCLE_NOISE_TRIES: usize = 64;

/// Circle radius of architecture §5: 7 m up to 35 agents (of radius 0.5), then wide enough that
/// neighbours on the circle keep 1.25 diameters of arc between centres.
pub fn circle_radius(n: usize, radius: f64) -> f64 {
    (1.25 * n as f64 * 2.0 * radius / TAU).max(7.0)
}

/// `circle`: N agents evenly on a circle of radius [`circle_radius`], each going to the
/// antipode of its start. Not in the paper, chosen here: start and goal noise uniform ±0.1 m
/// on x and y, drawn independently per agent from the seed; agent 0 starts at angle 0.
///
/// Above 35 agents neighbours are 1.25 diameters apart on the circle, and noise of ±0.1 m on
/// both axes can bring two disks into contact (circle 40 and 50 at seed 113, the only such seed
/// of 0..299): that layout failed validation and `murmur eval` stopped. So an agent whose noisy
/// start or goal touches one already placed draws its noise again. A seed that placed every
/// agent at the first draw gives exactly the layout it gave before (the evaluation's seeds 0..9
/// included). The noiseless point always fits (the nearest noisy neighbour is at least
/// 1.25·2r·0.998 − 0.15 m away), so it is the fallback after [`CIRCLE_NOISE_TRIES`] draws.
pub fn circle(n: usize, radius: f64, v_pref: f64, seed: u64) -> Scenario {
    let big_r = circle_radius(n, radius);
    let mut d = Draw::new(seed, 1);
    let apart = |placed: &[[f64; 2]], p: [f64; 2]| {
        placed
            .iter()
            .all(|q| (v2(*q) - v2(p)).norm() > 2.0 * radius)
    };
    let (mut starts, mut goals) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for i in 0..n {
        let a = TAU * i as f64 / n as f64;
        let (x, y) = (big_r * a.cos(), big_r * a.sin());
        let drawn = (0..CIRCLE_NOISE_TRIES)
            .map(|_| {
                let start = [x + d.range(-0.1, 0.1), y + d.range(-0.1, 0.1)];
                (start, [-x + d.range(-0.1, 0.1), -y + d.range(-0.1, 0.1)])
            })
            .find(|&(s, g)| apart(&starts, s) && apart(&goals, g));
        let (start, goal) = drawn.unwrap_or(([x, y], [-x, -y]));
        starts.push(start);
        goals.push(goal);
    }
    let agents = starts
        .into_iter()
        .zip(goals)
        .map(|(s, g)| spec(s, g, radius, v_pref))
        .collect();
    scenario(
        "circle",
        agents,
        vec![],
        with_common(
            n,
            radius,
            v_pref,
            vec![
                ("circle_radius_m", format!("{big_r:.3}")),
                ("noise_m", "0.1".into()),
            ],
        ),
    )
}

/// `formation`: a k×k grid (k² = N, 4×4 by default), spacing 1.5 m centre to centre, centred
/// on the origin; the agent at (row, col) goes to the place of (k−1−row, k−1−col), i.e. every
/// agent crosses the centre. No noise: the symmetric case in which the paper reports ORCA
/// deadlocking. Spacing 1.5 m is our choice (the paper gives none); it leaves 0.3 m between
/// robots of radius 0.6.
pub fn formation(n: usize, radius: f64, v_pref: f64) -> Result<Scenario, ScenarioError> {
    let k = (n as f64).sqrt().round() as usize;
    if k * k != n {
        return Err(ScenarioError::Invalid(format!(
            "--agents = {n}: `formation` needs a square number of agents (4, 9, 16, ...)"
        )));
    }
    let spacing = 1.5;
    let c = (k as f64 - 1.0) / 2.0;
    let place = |r: usize, col: usize| [(col as f64 - c) * spacing, (c - r as f64) * spacing];
    let mut agents = Vec::with_capacity(n);
    for r in 0..k {
        for col in 0..k {
            agents.push(spec(
                place(r, col),
                place(k - 1 - r, k - 1 - col),
                radius,
                v_pref,
            ));
        }
    }
    Ok(scenario(
        "formation",
        agents,
        vec![],
        with_common(
            n,
            radius,
            v_pref,
            vec![("spacing_m", spacing.to_string()), ("noise_m", "0".into())],
        ),
    ))
}

/// `obstacles` (paper Fig. 3, which shows no dimensions): N = 32 agents on a circle of radius
/// [`circle_radius`] + 2 m swapping to antipodes (noise ±0.1 m), around five static obstacles:
/// a central disc of radius 1 m and four 2 m × 0.8 m bars at 4 m from the centre, two of them
/// turned 90°. Chosen here so that every straight path meets an obstacle or the crowd.
pub fn obstacles(n: usize, radius: f64, v_pref: f64, seed: u64) -> Scenario {
    let mut s = circle(n, radius, v_pref, seed);
    let big_r = circle_radius(n, radius) + 2.0;
    let mut d = Draw::new(seed, 1);
    for (i, a) in s.agents.iter_mut().enumerate() {
        let ang = TAU * i as f64 / n as f64;
        let (x, y) = (big_r * ang.cos(), big_r * ang.sin());
        a.start = [x + d.range(-0.1, 0.1), y + d.range(-0.1, 0.1)];
        a.goal = [-x + d.range(-0.1, 0.1), -y + d.range(-0.1, 0.1)];
    }
    s.name = "obstacles".into();
    s.obstacles = vec![
        Shape::Circle {
            center: [0.0, 0.0],
            radius: 1.0,
        },
        Shape::Rect {
            center: [4.0, 0.0],
            size: [0.8, 2.0],
        },
        Shape::Rect {
            center: [-4.0, 0.0],
            size: [0.8, 2.0],
        },
        Shape::Rect {
            center: [0.0, 4.0],
            size: [2.0, 0.8],
        },
        Shape::Rect {
            center: [0.0, -4.0],
            size: [2.0, 0.8],
        },
    ];
    s.params.retain(|(k, _)| k != "circle_radius_m");
    s.params
        .push(("circle_radius_m".into(), format!("{big_r:.3}")));
    s.params.push((
        "obstacles".into(),
        "disc r1 at centre + 4 bars 2x0.8 m at 4 m".into(),
    ));
    s
}

/// Rejection sampling of N (start, goal) pairs from `draw`, the placement rule of the random
/// maps: disks 0.2 m apart among starts and among goals, 0.1 m from obstacles, start-goal
/// distance ≥ 3 m; an error naming `--agents` after 100 000 tries.
fn place_pairs_apart(
    name: &str,
    n: usize,
    radius: f64,
    v_pref: f64,
    obstacles: &[Shape],
    d: &mut Draw,
    mut draw: impl FnMut(&mut Draw) -> ([f64; 2], [f64; 2]),
) -> Result<Vec<AgentSpec>, ScenarioError> {
    let free = |p: [f64; 2], taken: &[[f64; 2]]| {
        obstacles
            .iter()
            .all(|s| s.signed_distance(v2(p)) > radius + 0.1)
            && taken
                .iter()
                .all(|q| (v2(p) - v2(*q)).norm() > 2.0 * radius + 0.2)
    };
    let (mut starts, mut goals) = (Vec::new(), Vec::new());
    let mut tries = 0;
    while starts.len() < n {
        tries += 1;
        if tries > 100_000 {
            return Err(ScenarioError::Invalid(format!(
                "--agents = {n}: cannot place that many agents of radius {radius} in `{name}`"
            )));
        }
        let (s, g) = draw(d);
        if (v2(s) - v2(g)).norm() >= 3.0 && free(s, &starts) && free(g, &goals) {
            starts.push(s);
            goals.push(g);
        }
    }
    Ok(starts
        .into_iter()
        .zip(goals)
        .map(|(s, g)| spec(s, g, radius, v_pref))
        .collect())
}

/// Draws N non-overlapping starts and goals (clearance 0.2 m between disks, 0.1 m from
/// obstacles, start-goal distance ≥ 3 m) uniformly in the square [−5, 5]² m: the free-space
/// and sparse training maps of Fig. 2 (their extent is our choice).
fn random_map(
    name: &str,
    obstacles: Vec<Shape>,
    n: usize,
    radius: f64,
    v_pref: f64,
    seed: u64,
) -> Result<Scenario, ScenarioError> {
    let mut d = Draw::new(seed, 2);
    let agents = place_pairs_apart(name, n, radius, v_pref, &obstacles, &mut d, |d| {
        let s = [d.range(-5.0, 5.0), d.range(-5.0, 5.0)];
        (s, [d.range(-5.0, 5.0), d.range(-5.0, 5.0)])
    })?;
    Ok(scenario(
        name,
        agents,
        obstacles,
        with_common(
            n,
            radius,
            v_pref,
            vec![
                ("area_m", "[-5,5]^2".into()),
                ("min_start_goal_m", "3".into()),
            ],
        ),
    ))
}

/// `crossing` (a training map, not in the paper): N agents swap through the centre of a disc,
/// the crowd that `circle` and `formation` test but with random places, so that training on it
/// does not train on either test layout. The disc's radius is [`circle_radius`] times a scale
/// drawn uniformly in [1, 2] from the seed: one agent count then meets crowds from circle
/// density down to a quarter of it, where agents travel long stretches alone (a fine-tune on
/// 16-agent crowds of one density forgot how to cross an empty circle). Starts are uniform
/// in the disc (clearance 0.2 m between disks); each goal is its start's point reflection
/// through the origin, rotated by an angle uniform in ±0.4 rad, also clear of the other goals;
/// start-goal distance ≥ 3 m. Chosen here: the ±0.4 rad spreads the crossings over a central
/// region about 2 m wide instead of one point.
fn crossing(n: usize, radius: f64, v_pref: f64, seed: u64) -> Result<Scenario, ScenarioError> {
    let mut d = Draw::new(seed, 4);
    let scale = d.range(1.0, 2.0);
    let big_r = circle_radius(n, radius) * scale;
    let agents = place_pairs_apart("crossing", n, radius, v_pref, &[], &mut d, |d| {
        // sqrt of a uniform draw: uniform over the disc's area, not crowded at the centre.
        let (rho, phi) = (big_r * d.unit().sqrt(), d.range(0.0, TAU));
        let psi = phi + std::f64::consts::PI + d.range(-0.4, 0.4);
        (
            [rho * phi.cos(), rho * phi.sin()],
            [rho * psi.cos(), rho * psi.sin()],
        )
    })?;
    Ok(scenario(
        "crossing",
        agents,
        vec![],
        with_common(
            n,
            radius,
            v_pref,
            vec![
                ("disc_radius_m", format!("{big_r:.3}")),
                ("disc_scale", format!("{scale:.3}")),
                ("goal_rotation_rad", "0.4".into()),
                ("min_start_goal_m", "3".into()),
            ],
        ),
    ))
}

/// Obstacles of the `sparse` map (Fig. 2c): 8 discs and boxes of 0.3-0.5 m half-size, drawn
/// from the seed in [−4.5, 4.5]², at least 1.5 m apart so that robots can pass between them.
fn sparse_obstacles(seed: u64) -> Vec<Shape> {
    let mut d = Draw::new(seed, 3);
    let mut shapes: Vec<Shape> = Vec::new();
    let mut centres: Vec<[f64; 2]> = Vec::new();
    let mut tries = 0;
    while shapes.len() < 8 && tries < 10_000 {
        tries += 1;
        let c = [d.range(-4.5, 4.5), d.range(-4.5, 4.5)];
        if centres.iter().any(|q| (v2(c) - v2(*q)).norm() < 2.5) {
            continue;
        }
        let h = d.range(0.3, 0.5);
        centres.push(c);
        shapes.push(if d.index(2) == 0 {
            Shape::Circle {
                center: c,
                radius: h,
            }
        } else {
            Shape::Rect {
                center: c,
                size: [2.0 * h, 2.0 * h],
            }
        });
    }
    shapes
}

/// `intersection` (Fig. 2a): two 3 m wide corridors crossing at the origin, walls made of four
/// 4.5 m square blocks filling the corners of [−6, 6]². Each agent starts in one arm (1.5 to
/// 5 m from the centre) and goes to a different arm, both drawn from the seed.
fn intersection(n: usize, radius: f64, v_pref: f64, seed: u64) -> Result<Scenario, ScenarioError> {
    let blocks: Vec<Shape> = [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
        .iter()
        .map(|&(sx, sy)| Shape::Rect {
            center: [sx * 3.75, sy * 3.75],
            size: [4.5, 4.5],
        })
        .collect();
    let mut d = Draw::new(seed, 4);
    let arm_point = |arm: usize, d: &mut Draw| {
        let along = d.range(2.0, 5.0);
        let across = d.range(-0.8, 0.8);
        match arm {
            0 => [along, across],
            1 => [across, along],
            2 => [-along, across],
            _ => [across, -along],
        }
    };
    let agents = place_pairs("intersection", n, radius, v_pref, |_| {
        let from = d.index(4);
        let to = (from + 1 + d.index(3)) % 4;
        (arm_point(from, &mut d), arm_point(to, &mut d))
    })?;
    Ok(scenario(
        "intersection",
        agents,
        blocks,
        with_common(n, radius, v_pref, vec![("corridor_width_m", "3".into())]),
    ))
}

/// Rejection sampling of `n` start/goal pairs from `draw(agents placed so far)`: a pair is
/// kept when its start and its goal keep 0.2 m between disks from every kept start and goal.
fn place_pairs(
    name: &str,
    n: usize,
    radius: f64,
    v_pref: f64,
    mut draw: impl FnMut(usize) -> ([f64; 2], [f64; 2]),
) -> Result<Vec<AgentSpec>, ScenarioError> {
    let clear = |p: [f64; 2], q: [f64; 2]| (v2(p) - v2(q)).norm() > 2.0 * radius + 0.2;
    let mut agents: Vec<AgentSpec> = Vec::with_capacity(n);
    for _ in 0..100_000 {
        if agents.len() == n {
            return Ok(agents);
        }
        let (s, g) = draw(agents.len());
        if agents.iter().all(|a| clear(a.start, s) && clear(a.goal, g)) {
            agents.push(spec(s, g, radius, v_pref));
        }
    }
    if agents.len() == n {
        return Ok(agents);
    }
    Err(ScenarioError::Invalid(format!(
        "--agents = {n}: cannot place that many agents of radius {radius} in `{name}`"
    )))
}

/// `narrow` (Fig. 2b): a 0.4 m thick wall along x = 0 from y = ±0.8 m to ±10 m, leaving a
/// 1.6 m passage at the origin. Agents alternate sides: even ones start at x ∈ [−5, −2] and
/// go to x ∈ [2, 5], odd ones the other way; y ∈ [−3, 3], all drawn from the seed.
fn narrow(n: usize, radius: f64, v_pref: f64, seed: u64) -> Result<Scenario, ScenarioError> {
    let walls = vec![
        Shape::Rect {
            center: [0.0, 5.4],
            size: [0.4, 9.2],
        },
        Shape::Rect {
            center: [0.0, -5.4],
            size: [0.4, 9.2],
        },
    ];
    let mut d = Draw::new(seed, 5);
    let agents = place_pairs("narrow", n, radius, v_pref, |placed| {
        let side = if placed % 2 == 0 { -1.0 } else { 1.0 };
        let s = [side * d.range(2.0, 5.0), d.range(-3.0, 3.0)];
        let g = [-side * d.range(2.0, 5.0), d.range(-3.0, 3.0)];
        (s, g)
    })?;
    Ok(scenario(
        "narrow",
        agents,
        walls,
        with_common(n, radius, v_pref, vec![("gap_m", "1.6".into())]),
    ))
}

/// `pair-parallel` / `pair-opposite` (paper Fig. 5): agent 0 goes (0, 0) → (0, 4); agent 1
/// goes (x, 0) → (x, 4) (parallel) or (x, 4) → (x, 0) (opposite). Radius 0.25 m and speed v
/// as in the paper; no noise.
fn pair(opposite: bool, x: f64, radius: f64, v_pref: f64) -> Scenario {
    let second = if opposite {
        spec([x, 4.0], [x, 0.0], radius, v_pref)
    } else {
        spec([x, 0.0], [x, 4.0], radius, v_pref)
    };
    scenario(
        if opposite {
            "pair-opposite"
        } else {
            "pair-parallel"
        },
        vec![spec([0.0, 0.0], [0.0, 4.0], radius, v_pref), second],
        vec![],
        vec![
            ("offset_m", x.to_string()),
            ("radius", radius.to_string()),
            ("v_pref", v_pref.to_string()),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(agents: Option<usize>, seed: u64) -> ScenarioOptions {
        ScenarioOptions {
            agents,
            seed,
            ..ScenarioOptions::default()
        }
    }

    #[test]
    fn every_builtin_is_valid_for_several_seeds() {
        for name in BUILTIN_NAMES {
            for seed in 0..5 {
                let s = builtin(name, &opts(None, seed)).unwrap();
                s.validate()
                    .unwrap_or_else(|e| panic!("{name} seed {seed}: {e}"));
                assert_eq!(s.name, *name);
            }
        }
    }

    #[test]
    fn circle_radius_follows_design() {
        assert_eq!(circle_radius(4, 0.5), 7.0);
        assert_eq!(circle_radius(35, 0.5), 7.0);
        assert!((circle_radius(50, 0.5) - 62.5 / TAU).abs() < 1e-12);
        for n in [4, 8, 16, 32, 50] {
            builtin("circle", &opts(Some(n), 3))
                .unwrap()
                .validate()
                .unwrap();
        }
    }

    /// The layout `circle` drew before it redrew touching noise: one draw per agent.
    fn circle_first_draw(n: usize, seed: u64) -> Vec<([f64; 2], [f64; 2])> {
        let big_r = circle_radius(n, 0.5);
        let mut d = Draw::new(seed, 1);
        (0..n)
            .map(|i| {
                let a = TAU * i as f64 / n as f64;
                let (x, y) = (big_r * a.cos(), big_r * a.sin());
                let start = [x + d.range(-0.1, 0.1), y + d.range(-0.1, 0.1)];
                (start, [-x + d.range(-0.1, 0.1), -y + d.range(-0.1, 0.1)])
            })
            .collect()
    }

    #[test]
    fn crowded_circles_redraw_touching_noise_and_keep_every_layout_that_fitted() {
        let (mut redrawn, mut kept) = (0, 0);
        for n in [40, 50] {
            for seed in 0..300 {
                let s = circle(n, 0.5, 1.0, seed);
                assert_eq!(s.validate(), Ok(()), "circle {n}, seed {seed}");
                let first = circle_first_draw(n, seed);
                let layout: Vec<_> = s.agents.iter().map(|a| (a.start, a.goal)).collect();
                let fitted = Scenario {
                    agents: first.iter().map(|&(st, g)| spec(st, g, 0.5, 1.0)).collect(),
                    ..s.clone()
                }
                .validate()
                .is_ok();
                if fitted {
                    assert_eq!(
                        layout, first,
                        "circle {n}, seed {seed} fitted and must not change"
                    );
                    kept += 1;
                } else {
                    assert_ne!(layout, first);
                    redrawn += 1;
                }
            }
        }
        // Both branches ran: some seeds touched (the bug) and most did not.
        assert!(
            redrawn > 0 && kept > redrawn,
            "redrawn {redrawn}, kept {kept}"
        );
        for seed in 0..10 {
            let s = circle(50, 0.5, 1.0, seed);
            let layout: Vec<_> = s.agents.iter().map(|a| (a.start, a.goal)).collect();
            assert_eq!(
                layout,
                circle_first_draw(50, seed),
                "evaluation seed {seed} moved"
            );
        }
    }

    #[test]
    fn circle_goals_are_noisy_antipodes() {
        let s = circle(4, 0.5, 1.0, 7);
        for a in &s.agents {
            let mid = (v2(a.start) + v2(a.goal)) / 2.0;
            assert!(mid.x.abs() <= 0.1 + 1e-12 && mid.y.abs() <= 0.1 + 1e-12);
            assert!(((v2(a.start) - v2(a.goal)).norm() - 14.0).abs() <= 0.3);
        }
        assert_eq!(s, circle(4, 0.5, 1.0, 7));
        assert_ne!(s, circle(4, 0.5, 1.0, 8));
    }

    #[test]
    fn formation_swaps_through_the_centre() {
        let s = formation(16, 0.5, 1.0).unwrap();
        assert_eq!(s.agents[0].start, [-2.25, 2.25]);
        assert_eq!(s.agents[0].goal, [2.25, -2.25]);
        assert_eq!(s.agents[6].start, [0.75, 0.75]);
        assert_eq!(s.agents[6].goal, [-0.75, -0.75]);
        assert!(
            formation(15, 0.5, 1.0)
                .unwrap_err()
                .to_string()
                .contains("--agents = 15")
        );
    }

    #[test]
    fn crossing_goals_are_rotated_reflections_inside_the_disc() {
        for n in [2, 16, 32] {
            let s = crossing(n, 0.5, 1.0, 5).unwrap();
            s.validate().unwrap();
            assert_eq!(s.agents.len(), n);
            let param = |k: &str| -> f64 {
                s.params
                    .iter()
                    .find(|(key, _)| key == k)
                    .unwrap()
                    .1
                    .parse()
                    .unwrap()
            };
            let (disc, scale) = (param("disc_radius_m"), param("disc_scale"));
            assert!((1.0..=2.0).contains(&scale) && (disc - 7.0 * scale).abs() < 5e-3);
            for a in &s.agents {
                let (p, g) = (v2(a.start), v2(a.goal));
                // same distance from the centre, on the far side within ±0.4 rad of the antipode
                assert!((p.norm() - g.norm()).abs() < 1e-9 && p.norm() <= disc + 1e-3);
                let cos = p.dot(&g) / (p.norm() * g.norm());
                assert!(cos <= -(0.4f64.cos()) + 1e-9, "cos {cos}");
                assert!((p - g).norm() >= 3.0);
            }
        }
        assert_eq!(crossing(16, 0.5, 1.0, 5), crossing(16, 0.5, 1.0, 5));
        // the scale varies with the seed over its range
        let scales: Vec<f64> = (0..20)
            .map(|seed| {
                let s = crossing(16, 0.5, 1.0, seed).unwrap();
                let v = &s.params.iter().find(|(k, _)| k == "disc_scale").unwrap().1;
                v.parse().unwrap()
            })
            .collect();
        assert!(scales.iter().any(|&s| s < 1.3) && scales.iter().any(|&s| s > 1.7));
        assert_ne!(crossing(16, 0.5, 1.0, 5), crossing(16, 0.5, 1.0, 6));
    }

    #[test]
    fn pair_scenarios_follow_fig5() {
        let o = ScenarioOptions {
            offset: Some(3.0),
            speed: Some(0.2),
            ..ScenarioOptions::default()
        };
        let s = builtin("pair-opposite", &o).unwrap();
        assert_eq!(s.agents[1].start, [3.0, 4.0]);
        assert_eq!(s.agents[1].goal, [3.0, 0.0]);
        assert_eq!(s.agents[0].radius, 0.25);
        assert_eq!(s.agents[1].v_pref, 0.2);
        assert!(builtin("pair-parallel", &opts(Some(3), 0)).is_err());
    }

    #[test]
    fn bad_options_name_the_flag() {
        let o = ScenarioOptions {
            radius: Some(-0.5),
            ..ScenarioOptions::default()
        };
        assert_eq!(
            builtin("circle", &o).unwrap_err().to_string(),
            "--radius = -0.5: must be > 0 and <= 1.5 m"
        );
        // Sizes are checked before anything is allocated, and in f32 as the wire carries them.
        for (o, msg) in [
            (
                ScenarioOptions {
                    agents: Some(usize::MAX),
                    ..ScenarioOptions::default()
                },
                "--agents = 18446744073709551615: the protocol carries at most 128 agents",
            ),
            (
                ScenarioOptions {
                    speed: Some(1e308),
                    ..ScenarioOptions::default()
                },
                "--speed = 1e308: must be > 0 and <= 100 m/s",
            ),
            (
                ScenarioOptions {
                    radius: Some(f64::NAN),
                    ..ScenarioOptions::default()
                },
                "--radius = NaN: must be > 0 and <= 1.5 m",
            ),
            (
                ScenarioOptions {
                    offset: Some(1e39),
                    ..ScenarioOptions::default()
                },
                "--offset = 1e39: must be finite and within ±250 m",
            ),
        ] {
            assert_eq!(builtin("pair-parallel", &o).unwrap_err().to_string(), msg);
        }
        let o = ScenarioOptions {
            offset: Some(1.0),
            ..ScenarioOptions::default()
        };
        assert!(
            builtin("circle", &o)
                .unwrap_err()
                .to_string()
                .starts_with("--offset")
        );
    }
}
