//! The partial-observation suite: built-in scenarios in which a robot's nearest danger is
//! hidden from it behind walls (the segment between the two centres crosses a static obstacle,
//! the test of `lidar` sensing, [`Shape::blocks`]) while a neighbour it can see sees it.
//!
//! Every layout is a fixed set of slots (noiseless start and goal of each agent), sized for
//! the default radius of 0.5 m, with the noise of `circle` added from the seed: uniform ±0.1 m
//! on x and y of every start and goal, drawn again (up to [`NOISE_TRIES`] times, then the
//! noiseless slot) when it brings a disk within 0.2 m of a wall or of another start or goal.
//! A count or radius the slots cannot hold is refused, naming `--agents`. Every number is
//! written in its generator's doc comment and recorded in [`Scenario::params`]. The seed-0
//! instances at their default counts are committed as `scenarios/partial/<name>.toml`.

use super::builtin::{Draw, scenario, spec, with_common};
use super::{AgentSpec, Scenario, ScenarioError};
use crate::geometry::{Shape, v2};

/// Noise draws per agent before its slot is used without noise.
pub const NOISE_TRIES: usize = 64;
/// Half-width of the uniform start and goal noise on each axis, metres.
const NOISE_M: f64 = 0.1;
/// Least gap between a disk and a wall, and between two starts or two goals, metres.
const CLEARANCE_M: f64 = 0.2;
/// Distances from a corridor's inner wall (the one whose corner hides the other arm) of the
/// two lanes of `blind-l` and `blind-t`: 0.5 m between a robot of radius 0.5 and either wall
/// of a 3.5 m corridor.
const LANES_M: [f64; 2] = [1.0, 2.5];

fn rect(center: [f64; 2], size: [f64; 2]) -> Shape {
    Shape::Rect { center, size }
}

/// The refusal of a count that exceeds the layout's slots.
fn too_many(name: &str, n: usize, max: usize) -> ScenarioError {
    ScenarioError::Invalid(format!(
        "--agents = {n}: `{name}` has room for at most {max} agents"
    ))
}

/// Adds the seeded noise to each slot `(start, goal)` in order (see the module comment); an
/// error naming `--agents` when a noiseless slot itself is within 0.2 m of a wall or of a start
/// or goal placed before it (a radius the layout was not sized for).
fn place_slots(
    name: &str,
    radius: f64,
    v_pref: f64,
    walls: &[Shape],
    d: &mut Draw,
    slots: &[([f64; 2], [f64; 2])],
) -> Result<Vec<AgentSpec>, ScenarioError> {
    let fits = |p: [f64; 2], taken: &[[f64; 2]]| {
        walls
            .iter()
            .all(|w| w.signed_distance(v2(p)) - radius >= CLEARANCE_M)
            && taken
                .iter()
                .all(|q| (v2(p) - v2(*q)).norm() > 2.0 * radius + CLEARANCE_M)
    };
    let (mut starts, mut goals) = (Vec::with_capacity(slots.len()), Vec::new());
    for &(s, g) in slots {
        let jitter = |p: [f64; 2], d: &mut Draw| {
            [
                p[0] + d.range(-NOISE_M, NOISE_M),
                p[1] + d.range(-NOISE_M, NOISE_M),
            ]
        };
        let drawn = (0..NOISE_TRIES)
            .map(|_| (jitter(s, d), jitter(g, d)))
            .find(|&(s, g)| fits(s, &starts) && fits(g, &goals));
        let (s, g) = match drawn {
            Some(pair) => pair,
            None if fits(s, &starts) && fits(g, &goals) => (s, g),
            None => {
                return Err(ScenarioError::Invalid(format!(
                    "--agents = {}: cannot place that many agents of radius {radius} in `{name}`",
                    slots.len()
                )));
            }
        };
        starts.push(s);
        goals.push(g);
    }
    Ok(starts
        .into_iter()
        .zip(goals)
        .map(|(s, g)| spec(s, g, radius, v_pref))
        .collect())
}

/// `blind-l` (12 agents): an L-bend of two corridors 3.5 m wide, arm A along −x and arm B
/// along +y, each 14 m long past the 3.5 m square corner [0, 3.5]², open at its far end. A solid
/// 14 m square block fills the inside corner ([−14, 0] × [3.5, 17.5]), so a robot in one arm
/// sees into the other only near the corner; walls 0.5 m thick run along the outer sides. Two
/// streams that keep to the right: even agents start in arm A and go to arm B in the lane
/// 2.5 m from the inner wall (the outside of the bend), odd ones the other way in the lane at
/// 1 m (the inside). The j-th robot of a stream starts 1.5 + 1.25·j m past the corner line of
/// its arm and goes to 13 − 1.25·j m along the other arm: the leader, at the corner, sees the
/// oncoming leader that the robots behind it cannot, and goes farthest (a stream keeps its
/// order). Streams that both started at the corner, packed 0.75 m apart in both lanes, jammed
/// every policy even seeing through the walls (ORCA SR 0.00 at seed 0): a layout every policy
/// fails says nothing about sensing. At most 20 agents.
pub(super) fn blind_l(
    n: usize,
    radius: f64,
    v_pref: f64,
    seed: u64,
) -> Result<Scenario, ScenarioError> {
    const WIDTH: f64 = 3.5;
    const ARM: f64 = 14.0;
    const WALL: f64 = 0.5;
    const LEAD: f64 = 1.5;
    const STAGGER: f64 = 1.25;
    if n > 20 {
        return Err(too_many("blind-l", n, 20));
    }
    let walls = vec![
        rect([-ARM / 2.0, WIDTH + ARM / 2.0], [ARM, ARM]),
        rect(
            [(WIDTH + WALL - ARM) / 2.0, -WALL / 2.0],
            [ARM + WIDTH + WALL, WALL],
        ),
        rect(
            [WIDTH + WALL / 2.0, (WIDTH + ARM) / 2.0],
            [WALL, WIDTH + ARM],
        ),
    ];
    // (distance past the corner line, distance from the inner wall) in each arm.
    let arm_a = |along: f64, lane: f64| [-along, WIDTH - lane];
    let arm_b = |along: f64, lane: f64| [lane, WIDTH + along];
    let slots: Vec<_> = (0..n)
        .map(|k| {
            let j = k / 2;
            let (from, to) = (LEAD + STAGGER * j as f64, ARM - 1.0 - STAGGER * j as f64);
            if k % 2 == 0 {
                (arm_a(from, LANES_M[1]), arm_b(to, LANES_M[1]))
            } else {
                (arm_b(from, LANES_M[0]), arm_a(to, LANES_M[0]))
            }
        })
        .collect();
    let agents = place_slots(
        "blind-l",
        radius,
        v_pref,
        &walls,
        &mut Draw::new(seed, 6),
        &slots,
    )?;
    Ok(scenario(
        "blind-l",
        agents,
        walls,
        with_common(
            n,
            radius,
            v_pref,
            vec![
                ("corridor_width_m", WIDTH.to_string()),
                ("arm_length_m", ARM.to_string()),
                ("wall_m", WALL.to_string()),
                ("lead_m", LEAD.to_string()),
                ("stagger_m", STAGGER.to_string()),
                ("lanes_m", "2.5 (A to B), 1 (B to A)".into()),
                ("noise_m", NOISE_M.to_string()),
            ],
        ),
    ))
}

/// `blind-t` (12 agents): a T-junction of corridors 3.5 m wide: the main corridor along x
/// (y ∈ [0, 3.5]) with a wall 0.5 m thick along its north side, the stem along −y
/// (x ∈ [−1.75, 1.75]); each of the three arms runs 12 m past the 3.5 m square junction and is
/// open at its far end. Two solid 12 m square blocks fill the corners beside the stem, so the
/// stem and a main arm see each other only near the junction (the two main arms see each other
/// along the corridor). Agent k starts in arm k mod 3 (west, east, stem), the j-th of its arm
/// (j = k div 3) 1.5 + 1.25·j m past the junction, in the lane at 1 m from the arm's inner wall
/// (the side of the corner block; the west side for the stem) for even j and 2.5 m for odd j.
/// Even j go to the next arm, odd j to the one after; the g-th goal of an arm lies
/// 11 − 1.25·g m along it, in the lane of g's parity. (Robots packed 0.75 m apart from 1 m
/// past the junction jammed it under every policy.) At most 24 agents.
pub(super) fn blind_t(
    n: usize,
    radius: f64,
    v_pref: f64,
    seed: u64,
) -> Result<Scenario, ScenarioError> {
    const WIDTH: f64 = 3.5;
    const HALF: f64 = WIDTH / 2.0;
    const ARM: f64 = 12.0;
    const WALL: f64 = 0.5;
    const LEAD: f64 = 1.5;
    const STAGGER: f64 = 1.25;
    if n > 24 {
        return Err(too_many("blind-t", n, 24));
    }
    let walls = vec![
        rect([0.0, WIDTH + WALL / 2.0], [2.0 * (HALF + ARM), WALL]),
        rect([-HALF - ARM / 2.0, -ARM / 2.0], [ARM, ARM]),
        rect([HALF + ARM / 2.0, -ARM / 2.0], [ARM, ARM]),
    ];
    // (distance past the junction, distance from the inner wall) in arm 0 (west), 1 (east), 2.
    let point = |arm: usize, along: f64, lane: f64| match arm {
        0 => [-HALF - along, lane],
        1 => [HALF + along, lane],
        _ => [-HALF + lane, -along],
    };
    let mut goals_in = [0usize; 3];
    let slots: Vec<_> = (0..n)
        .map(|k| {
            let (from, j) = (k % 3, k / 3);
            let to = (from + 1 + j % 2) % 3;
            let g = goals_in[to];
            goals_in[to] += 1;
            (
                point(from, LEAD + STAGGER * j as f64, LANES_M[j % 2]),
                point(to, ARM - 1.0 - STAGGER * g as f64, LANES_M[g % 2]),
            )
        })
        .collect();
    let agents = place_slots(
        "blind-t",
        radius,
        v_pref,
        &walls,
        &mut Draw::new(seed, 7),
        &slots,
    )?;
    Ok(scenario(
        "blind-t",
        agents,
        walls,
        with_common(
            n,
            radius,
            v_pref,
            vec![
                ("corridor_width_m", WIDTH.to_string()),
                ("arm_length_m", ARM.to_string()),
                ("wall_m", WALL.to_string()),
                ("lead_m", LEAD.to_string()),
                ("stagger_m", STAGGER.to_string()),
                ("lanes_m", "1,2.5".into()),
                ("noise_m", NOISE_M.to_string()),
            ],
        ),
    ))
}

/// `doorway` (8 agents): two 8 m × 8 m rooms side by side (x ∈ [−8.15, −0.15] and
/// [0.15, 8.15], y ∈ [−4, 4]), enclosed by walls 0.3 m thick and separated by a 0.3 m wall
/// along x = 0 with one door 3 m wide at y ∈ [−1.5, 1.5] (two robots pass in it; a 2 m door
/// let 16 robots through under no policy): the rooms see each other only through the door. Each room has 16 cells, 1.3, 3.2, 5.1 and 7 m from the dividing wall and at
/// y = ±0.95, ±2.85 m. Even agents start in the west room, odd ones in the east room, filling
/// the cells nearest the wall first (so the robots at the door see through it what those
/// behind them cannot); a robot in the cell at column c (0 nearest the wall) and height y goes
/// to the other room's cell at column 3 − c and height −y, so those that go first stop
/// farthest from the door (arrived robots stay where they are). At most 32 agents.
pub(super) fn doorway(
    n: usize,
    radius: f64,
    v_pref: f64,
    seed: u64,
) -> Result<Scenario, ScenarioError> {
    const ROOM: f64 = 8.0;
    const WALL: f64 = 0.3;
    const DOOR: f64 = 3.0;
    const COLUMNS: [f64; 4] = [1.3, 3.2, 5.1, 7.0];
    const ROWS: [f64; 4] = [-2.85, -0.95, 0.95, 2.85];
    if n > 32 {
        return Err(too_many("doorway", n, 32));
    }
    let (face, half_room) = (WALL / 2.0, ROOM / 2.0);
    let outer = face + ROOM + WALL / 2.0;
    let piece = half_room - DOOR / 2.0;
    let walls = vec![
        rect([0.0, DOOR / 2.0 + piece / 2.0], [WALL, piece]),
        rect([0.0, -DOOR / 2.0 - piece / 2.0], [WALL, piece]),
        rect(
            [0.0, half_room + WALL / 2.0],
            [2.0 * (face + ROOM + WALL), WALL],
        ),
        rect(
            [0.0, -half_room - WALL / 2.0],
            [2.0 * (face + ROOM + WALL), WALL],
        ),
        rect([-outer, 0.0], [WALL, ROOM]),
        rect([outer, 0.0], [WALL, ROOM]),
    ];
    let slots: Vec<_> = (0..n)
        .map(|k| {
            let side = if k % 2 == 0 { -1.0 } else { 1.0 };
            let (c, r) = (k / 2 / ROWS.len(), k / 2 % ROWS.len());
            (
                [side * (face + COLUMNS[c]), ROWS[r]],
                [-side * (face + COLUMNS[3 - c]), -ROWS[r]],
            )
        })
        .collect();
    let agents = place_slots(
        "doorway",
        radius,
        v_pref,
        &walls,
        &mut Draw::new(seed, 8),
        &slots,
    )?;
    Ok(scenario(
        "doorway",
        agents,
        walls,
        with_common(
            n,
            radius,
            v_pref,
            vec![
                ("room_m", "8x8".into()),
                ("wall_m", WALL.to_string()),
                ("door_m", DOOR.to_string()),
                ("columns_m", "1.3,3.2,5.1,7".into()),
                ("rows_m", "±0.95,±2.85".into()),
                ("noise_m", NOISE_M.to_string()),
            ],
        ),
    ))
}

/// `warehouse` (24 agents): 3 rows × 4 columns of shelf racks 1 m × 5 m (long side along y),
/// centred at x = ±2, ±6 and y = 0, ±8, inside a perimeter wall 0.3 m thick round
/// [−9.5, 9.5] × [−13.5, 13.5]: five aisles 3 m wide along y (centres x = 0, ±4, ±8) and four
/// cross-aisles 3 m wide along x (centres y = ±4, ±12), so a robot in an aisle sees along it and
/// nothing of the next aisle or of the cross traffic until the rack ends. Each aisle segment
/// beside a rack has three goal and start places, (−0.7, −1.6), (0.7, 0) and (−0.7, 1.6) m from
/// its centre; each cross-aisle has two places between each pair of rack ends, at the rack
/// column's x and ±0.7 m from its centre line. Even agents start at an aisle place and go to
/// a place in another rack row of the same aisle (straight along it, across one or two
/// cross-aisles); odd ones start at a cross-aisle place and go to a place in an aisle at least
/// 6 m along the cross-aisle (past at least one other aisle's end) and in a rack row beside
/// that cross-aisle (one turn). Places, rows and aisles are drawn uniformly from the seed among
/// those no earlier agent starts (or ends) at.
pub(super) fn warehouse(
    n: usize,
    radius: f64,
    v_pref: f64,
    seed: u64,
) -> Result<Scenario, ScenarioError> {
    const RACK_X: [f64; 4] = [-6.0, -2.0, 2.0, 6.0];
    const RACK_Y: [f64; 3] = [-8.0, 0.0, 8.0];
    const AISLE_X: [f64; 5] = [-8.0, -4.0, 0.0, 4.0, 8.0];
    const CROSS_Y: [f64; 4] = [-12.0, -4.0, 4.0, 12.0];
    const RACK: [f64; 2] = [1.0, 5.0];
    const HALF: [f64; 2] = [9.5, 13.5];
    const WALL: f64 = 0.3;
    const AISLE_PLACES: [[f64; 2]; 3] = [[-0.7, -1.6], [0.7, 0.0], [-0.7, 1.6]];
    const CROSS_PLACES: [f64; 2] = [-0.7, 0.7];
    let mut walls: Vec<Shape> = RACK_Y
        .iter()
        .flat_map(|&y| RACK_X.iter().map(move |&x| rect([x, y], RACK)))
        .collect();
    let (span_x, span_y) = (2.0 * (HALF[0] + WALL), 2.0 * HALF[1]);
    walls.extend([
        rect([0.0, HALF[1] + WALL / 2.0], [span_x, WALL]),
        rect([0.0, -HALF[1] - WALL / 2.0], [span_x, WALL]),
        rect([-HALF[0] - WALL / 2.0, 0.0], [WALL, span_y]),
        rect([HALF[0] + WALL / 2.0, 0.0], [WALL, span_y]),
    ]);
    // Places as (aisle, rack row, place) and (cross-aisle, rack column, place).
    let aisle = |(i, r, p): (usize, usize, usize)| {
        [
            AISLE_X[i] + AISLE_PLACES[p][0],
            RACK_Y[r] + AISLE_PLACES[p][1],
        ]
    };
    let cross = |(k, c, p): (usize, usize, usize)| [RACK_X[c], CROSS_Y[k] + CROSS_PLACES[p]];
    let aisle_places: Vec<_> = (0..5)
        .flat_map(|i| (0..3).flat_map(move |r| (0..3).map(move |p| (i, r, p))))
        .collect();
    let cross_places: Vec<_> = (0..4)
        .flat_map(|k| (0..4).flat_map(move |c| (0..2).map(move |p| (k, c, p))))
        .collect();
    let mut d = Draw::new(seed, 9);
    let (mut starts, mut ends) = (Vec::new(), Vec::new());
    let mut crossers = Vec::new();
    let mut slots = Vec::with_capacity(n);
    for k in 0..n {
        let pick = |d: &mut Draw, from: Vec<(usize, usize, usize)>| {
            (!from.is_empty()).then(|| from[d.index(from.len())])
        };
        let placed = if k % 2 == 0 {
            let free = aisle_places.iter().filter(|q| !starts.contains(*q));
            pick(&mut d, free.copied().collect()).and_then(|(i, r, p)| {
                starts.push((i, r, p));
                let to = aisle_places
                    .iter()
                    .filter(|&&(i2, r2, _)| i2 == i && r2 != r)
                    .filter(|q| !ends.contains(*q));
                pick(&mut d, to.copied().collect()).map(|g| (aisle((i, r, p)), g))
            })
        } else {
            let free = cross_places.iter().filter(|q| !crossers.contains(*q));
            pick(&mut d, free.copied().collect()).and_then(|(kc, c, p)| {
                crossers.push((kc, c, p));
                // Rows beside cross-aisle kc: kc − 1 and kc, those that exist.
                let to = aisle_places
                    .iter()
                    .filter(|&&(i2, r2, _)| {
                        (AISLE_X[i2] - RACK_X[c]).abs() >= 6.0 && (r2 + 1 == kc || r2 == kc)
                    })
                    .filter(|q| !ends.contains(*q));
                pick(&mut d, to.copied().collect()).map(|g| (cross((kc, c, p)), g))
            })
        };
        let Some((start, goal)) = placed else {
            return Err(ScenarioError::Invalid(format!(
                "--agents = {n}: cannot place that many agents of radius {radius} in `warehouse`"
            )));
        };
        ends.push(goal);
        slots.push((start, aisle(goal)));
    }
    let agents = place_slots("warehouse", radius, v_pref, &walls, &mut d, &slots)?;
    Ok(scenario(
        "warehouse",
        agents,
        walls,
        with_common(
            n,
            radius,
            v_pref,
            vec![
                ("racks", "3x4 of 1x5 m".into()),
                ("aisle_m", "3".into()),
                ("cross_aisle_m", "3".into()),
                ("area_m", "19x27".into()),
                ("wall_m", WALL.to_string()),
                (
                    "places_m",
                    "aisle (-0.7,-1.6) (0.7,0) (-0.7,1.6); cross ±0.7".into(),
                ),
                ("min_cross_m", "6".into()),
                ("noise_m", NOISE_M.to_string()),
            ],
        ),
    ))
}

/// Whether robots at `a` and `b` see each other: no obstacle touches the segment between their
/// centres ([`Shape::blocks`], exact).
#[cfg(test)]
fn in_sight(obstacles: &[Shape], a: [f64; 2], b: [f64; 2]) -> bool {
    !obstacles.iter().any(|s| s.blocks(v2(a), v2(b)))
}

/// Pairs of start positions closer than the sensing radius (8 m), and how many of those a wall
/// hides: `(near, hidden)`.
#[cfg(test)]
fn hidden_pairs(s: &Scenario) -> (usize, usize) {
    let range = murmur_protocol::SENSING_RADIUS;
    let (mut near, mut hidden) = (0, 0);
    for (i, a) in s.agents.iter().enumerate() {
        for b in &s.agents[i + 1..] {
            if (v2(a.start) - v2(b.start)).norm() < range {
                near += 1;
                hidden += usize::from(!in_sight(&s.obstacles, a.start, b.start));
            }
        }
    }
    (near, hidden)
}

/// How many robots, at the start positions, have a hidden neighbour that a visible neighbour
/// sees: robot i counts when some h and v, the three pairwise closer than the sensing radius
/// (8 m), have h out of i's sight, v in i's sight and h in v's. Those are the robots to which a
/// message from v could tell what their own sensing misses.
#[cfg(test)]
fn hidden_but_relayed(s: &Scenario) -> usize {
    let range = murmur_protocol::SENSING_RADIUS;
    let p: Vec<[f64; 2]> = s.agents.iter().map(|a| a.start).collect();
    let n = p.len();
    let near = |i: usize, j: usize| i != j && (v2(p[i]) - v2(p[j])).norm() < range;
    let sees: Vec<Vec<bool>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| near(i, j) && in_sight(&s.obstacles, p[i], p[j]))
                .collect()
        })
        .collect();
    (0..n)
        .filter(|&i| {
            (0..n).any(|h| {
                near(i, h) && !sees[i][h] && (0..n).any(|v| v != h && sees[i][v] && sees[v][h])
            })
        })
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::file::{from_toml_str, to_toml_string};
    use crate::scenario::{ScenarioOptions, builtin};

    /// The suite with each scenario's default count and bounds just under its partial-observation
    /// figures measured at seed 0 (hidden fraction of the near start pairs, relayed robots):
    /// blind-l 8/39 = 0.205 and 7 of 12, blind-t 17/40 = 0.425 and 9 of 12, doorway 6/28 = 0.214
    /// and 8 of 8, warehouse 30/63 = 0.476 and 13 of 24.
    const SUITE: [(&str, usize, f64, usize); 4] = [
        ("blind-l", 12, 0.20, 7),
        ("blind-t", 12, 0.42, 9),
        ("doorway", 8, 0.21, 8),
        ("warehouse", 24, 0.45, 13),
    ];

    /// Bounds just under the least hidden fraction and relayed count over seeds 1..9.
    const FAMILY: [(&str, f64, usize); 4] = [
        ("blind-l", 0.20, 7),
        ("blind-t", 0.42, 6),
        ("doorway", 0.21, 8),
        ("warehouse", 0.40, 14),
    ];

    /// Most agents each layout places.
    fn most(name: &str) -> usize {
        match name {
            "blind-l" => 20,
            "blind-t" => 24,
            _ => 32,
        }
    }

    fn build(name: &str, agents: Option<usize>, seed: u64) -> Result<Scenario, ScenarioError> {
        builtin(
            name,
            &ScenarioOptions {
                agents,
                seed,
                ..ScenarioOptions::default()
            },
        )
    }

    /// The committed file of `name`: a header, then [`to_toml_string`] of the seed-0 instance.
    fn suite_file(name: &str) -> String {
        let s = build(name, None, 0).unwrap();
        format!(
            "# `{name}`: the seed-0 instance of the built-in scenario ({} agents).\n\
             # `--scenario {name} --seed S` gives the seeded family.\n\
             # Written by the tests of world/src/scenario/partial.rs; regenerate with\n\
             # MURMUR_WRITE_SCENARIOS=1 cargo test -p murmur-world --lib scenario::partial\n\
             # {}\n\n{}",
            s.agents.len(),
            s.params_line(),
            to_toml_string(&s)
        )
    }

    #[test]
    fn every_count_from_8_to_the_most_is_placed_clear_of_walls_and_each_other() {
        for (name, default, _, _) in SUITE {
            assert_eq!(build(name, None, 0).unwrap().agents.len(), default);
            for n in 8..=most(name) {
                for seed in 0..3 {
                    let s = build(name, Some(n), seed).unwrap();
                    assert_eq!(s.validate(), Ok(()), "{name} n={n} seed={seed}");
                    assert_eq!(s.agents.len(), n);
                    for (i, a) in s.agents.iter().enumerate() {
                        for p in [a.start, a.goal] {
                            for w in &s.obstacles {
                                let gap = w.signed_distance(v2(p)) - a.radius;
                                assert!(gap >= CLEARANCE_M, "{name} n={n} seed={seed} {i}");
                            }
                        }
                        for b in &s.agents[i + 1..] {
                            for (p, q) in [(a.start, b.start), (a.goal, b.goal)] {
                                let gap = (v2(p) - v2(q)).norm() - a.radius - b.radius;
                                assert!(gap > CLEARANCE_M, "{name} n={n} seed={seed} {i}");
                            }
                        }
                        // A trip, and one that fits an episode of 50 s at 1 m/s.
                        let trip = (v2(a.start) - v2(a.goal)).norm();
                        assert!((3.0..25.0).contains(&trip), "{name} n={n} {i}: {trip}");
                    }
                }
            }
        }
    }

    #[test]
    fn seeds_give_the_same_layout_again_and_move_the_starts() {
        for (name, _, _, _) in SUITE {
            let s = build(name, None, 4).unwrap();
            assert_eq!(s, build(name, None, 4).unwrap());
            let other = build(name, None, 5).unwrap();
            assert_eq!(s.obstacles, other.obstacles, "{name}");
            assert!(
                s.agents
                    .iter()
                    .zip(&other.agents)
                    .all(|(a, b)| a.start != b.start),
                "{name}"
            );
        }
    }

    #[test]
    fn counts_beyond_the_layout_name_agents() {
        for (name, n) in [
            ("blind-l", 21),
            ("blind-t", 25),
            ("doorway", 33),
            ("warehouse", 100),
        ] {
            let e = build(name, Some(n), 0).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--agents = {n}: ")), "{e}");
            assert!(e.contains(name), "{e}");
        }
        // A radius the slots were not sized for is refused the same way.
        let big = ScenarioOptions {
            radius: Some(1.0),
            ..ScenarioOptions::default()
        };
        for (name, _, _, _) in SUITE {
            let e = builtin(name, &big).unwrap_err().to_string();
            assert!(
                e.contains("cannot place that many agents of radius 1"),
                "{e}"
            );
        }
    }

    #[test]
    fn walls_hide_near_robots_that_a_visible_neighbour_sees() {
        for (name, _, least_hidden, least_relayed) in SUITE {
            let s = build(name, None, 0).unwrap();
            let (near, hidden) = hidden_pairs(&s);
            let relayed = hidden_but_relayed(&s);
            let fraction = hidden as f64 / near as f64;
            eprintln!("{name}: {hidden}/{near} hidden ({fraction:.3}), {relayed} relayed");
            // The seeded family keeps the property (the least over seeds 1..9, measured, is in
            // FAMILY).
            let (mut least_f, mut least_r) = (f64::INFINITY, usize::MAX);
            for seed in 1..10 {
                let s = build(name, None, seed).unwrap();
                let (near, hidden) = hidden_pairs(&s);
                least_f = least_f.min(hidden as f64 / near as f64);
                least_r = least_r.min(hidden_but_relayed(&s));
            }
            eprintln!("{name}: seeds 1..9 at least {least_f:.3} hidden, {least_r} relayed");
            assert!(fraction >= least_hidden, "{name}: {hidden}/{near} hidden");
            assert!(relayed >= least_relayed, "{name}: {relayed} relayed");
            let (family_f, family_r) = FAMILY
                .iter()
                .find(|f| f.0 == name)
                .map(|f| (f.1, f.2))
                .unwrap();
            assert!(
                least_f >= family_f,
                "{name}: seeds 1..9 {least_f:.3} hidden"
            );
            assert!(least_r >= family_r, "{name}: seeds 1..9 {least_r} relayed");
        }
    }

    #[test]
    fn the_helpers_count_what_they_say() {
        // A wall between 0 and 1; 2 sees both over its end: 0 and 1 each relay through 2.
        let a = |x: f64, y: f64| spec([x, y], [x, y + 5.0], 0.5, 1.0);
        let wall = rect([0.0, 0.0], [0.2, 4.0]);
        let mut s = Scenario::custom(
            "t",
            vec![a(-2.0, 0.0), a(2.0, 0.0), a(0.0, 3.0)],
            vec![wall],
        );
        assert_eq!(hidden_pairs(&s), (3, 1));
        assert_eq!(hidden_but_relayed(&s), 2);
        // Out of range (8 m) nothing counts.
        s.agents[2].start = [0.0, 9.0];
        assert_eq!(hidden_pairs(&s), (1, 1));
        assert_eq!(hidden_but_relayed(&s), 0);
    }

    #[test]
    fn committed_files_are_the_seed_0_instances() {
        let write = std::env::var_os("MURMUR_WRITE_SCENARIOS").is_some_and(|v| v == "1");
        for (name, _, _, _) in SUITE {
            let path = format!(
                "{}/../scenarios/partial/{name}.toml",
                env!("CARGO_MANIFEST_DIR")
            );
            let want = suite_file(name);
            if write {
                std::fs::write(&path, &want).unwrap();
            }
            let have = std::fs::read_to_string(&path).unwrap_or_default();
            assert!(
                have == want,
                "{path} is not the seed-0 instance of `{name}`; regenerate it with \
                 MURMUR_WRITE_SCENARIOS=1 cargo test -p murmur-world --lib scenario::partial"
            );
            let s = build(name, None, 0).unwrap();
            let f = from_toml_str(&have, &path, name).unwrap();
            assert_eq!(
                (&f.name, &f.agents, &f.obstacles, f.max_ticks),
                (&s.name, &s.agents, &s.obstacles, s.max_ticks)
            );
        }
    }
}
