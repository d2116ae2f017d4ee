//! ORCA (optimal reciprocal collision avoidance), the paper's non-learned baseline, on top of
//! `dodgy_2d`'s single-agent solver.
//!
//! Only [`dodgy_2d::Agent::compute_avoiding_velocity`] is used — its bundled `Simulator` is
//! broken — and it is fed only what the observation holds, so this baseline is as decentralised
//! as the learned policy: neighbours as observed (positions, velocities, radii), and obstacles
//! rebuilt every tick from the 30×30 occupancy crop. ORCA's holonomic velocity is then turned
//! into the unicycle command of the protocol (speed, heading change).
//!
//! Reciprocity: ORCA (and RVO2, which gym-collision-avoidance's baseline runs) lets each of two
//! agents take *half* of the correction `u` that moves their relative velocity out of the
//! velocity obstacle, so that together they just clear it. `dodgy_2d` 0.5 departs from this: it
//! applies the avoidance-responsibility ratio only when the relative velocity is already inside
//! the obstacle and the *whole* `u` otherwise, so two ORCA agents both take all of it and
//! overshoot into each other: fed plain velocities with responsibility 1, the head-on swap of
//! the tests collides after 3.2 s (centres 0.98 m apart for radii 0.5 m). We restore RVO2's
//! constraint exactly through the public API, using that velocity obstacles are similar:
//! `½·VO_τ = VO_2τ`. Each neighbour is handed to `dodgy_2d` with the mean velocity
//! `(v_i + v_j)/2` (so the relative velocity is halved), responsibility 0 (so the whole of the
//! now halved `u` is taken, inside or outside), and a time horizon and time step of 2τ and 2·dt.
//! The resulting line passes through `v_i + ½u` with RVO2's normal: reciprocal ORCA with
//! horizon τ (a test checks the velocity against an RVO2 transcription on random cases).
//!
//! Determinism: `dodgy_2d` draws a thread-local random direction when the agent overlaps a
//! neighbour (in the radii it was given) and the relative velocity is degenerate. [`Orca`]
//! never lets it get there: an agent that truly overlaps a neighbour is already collided
//! (architecture §4: centre distance ≤ r_i + r_j) and stands still without calling the solver; inside
//! the extra [`AGENT_CLEARANCE`] the solver separates the pair deterministically, and the one
//! degenerate case it would randomise is detected beforehand with the solver's own `f32`
//! expressions (and also answered by standing still). Same observation, same decision, bit for
//! bit.

use std::borrow::Cow;
use std::f64::consts::PI;

use dodgy_2d::{Agent, AvoidanceOptions, Obstacle, Vec2};
use murmur_protocol::{DT, MAP_CELLS, MAP_LEN, MAP_RESOLUTION, Neighbor, Observation, PolicyKind};

use crate::features::GOAL_DIRECTION_EPS;
use crate::policy::{Decision, Policy, PolicyError, Reply, check, is_finished};
use crate::wrap_angle;

/// How far ahead ORCA looks for other agents, seconds: gym-collision-avoidance's RVO policy
/// (the baseline the paper compares against) uses 5 s. In closed-loop circle swaps (4–32
/// agents, 7 m) 2 s and 3 s jammed more often than 5 s: with a short horizon agents notice each
/// other only when there is no room left to veer.
pub const TIME_HORIZON: f64 = 5.0;

/// How far ahead ORCA looks for obstacles, seconds. The crop only shows obstacles up to 1.5 m
/// from the centre (1 m beyond a default robot's edge), so a longer horizon would slow the robot
/// next to every wall it can see at all; with 1 s a robot at v_pref = 1 m/s starts braking
/// about where a wall appears in its crop, and it can always stop within one tick (the world
/// applies any speed at once).
pub const OBSTACLE_TIME_HORIZON: f64 = 1.0;

/// Clearance kept from obstacles beyond the robot's radius, metres (one cell). The crop's
/// boundaries are only accurate to a cell: the global grid marks a cell by its centre (±½ cell)
/// and the heading-aligned crop resamples it (up to ½√2 cell more), so a margin of exactly the
/// radius would let the disk graze walls it was told it cleared.
pub const OBSTACLE_CLEARANCE: f64 = 0.1;

/// Distance ORCA keeps between robots beyond touching, metres (added to each neighbour's
/// radius). ORCA picks velocities on the very boundary of what is allowed, so without it robots
/// pass each other exactly touching, and the world counts touching (distance ≤ r_i + r_j) as
/// a collision; rounding (`f32` observations) and the unicycle's imperfect tracking of ORCA's
/// velocity then turn a large share of grazes into collisions.
pub const AGENT_CLEARANCE: f64 = 0.05;

/// Largest heading change per tick, radians: the largest turn of the paper's action set, so
/// ORCA is held to the same turning ability as the learned policy.
pub const MAX_TURN: f64 = PI / 6.0;

/// ORCA velocities slower than this (m/s) are treated as "stand still": their direction is
/// rounding noise and would make the robot twitch on the spot.
pub const MIN_SPEED: f64 = 1e-6;

/// The tunable parameters of [`Orca`]; [`Default`] gives the documented constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrcaOptions {
    /// Seconds, see [`TIME_HORIZON`].
    pub time_horizon: f64,
    /// Seconds, see [`OBSTACLE_TIME_HORIZON`].
    pub obstacle_time_horizon: f64,
    /// Metres beyond the robot's radius, see [`OBSTACLE_CLEARANCE`].
    pub obstacle_clearance: f64,
    /// Metres added to every neighbour's radius, see [`AGENT_CLEARANCE`].
    pub agent_clearance: f64,
    /// How the preferred velocity leans off the goal direction: [`Lean::NONE`] (the paper's
    /// ORCA) or [`Lean::CLOCKWISE`] (`--policy orca-cw`).
    pub lean: Lean,
}

/// A clockwise turn of ORCA's preferred velocity, the classic way to break the symmetric
/// deadlocks of reciprocal avoidance: when every agent leans the same way, head-on pairs pass
/// on the same side and a dense circle swap turns into a roundabout instead of a jam at its
/// centre. Stateless, so it stays decentralised: the agent leans harder while its observed
/// velocity makes little progress toward its goal (it is stalled, usually in a jam).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lean {
    /// Clockwise turn, radians, while the agent makes progress.
    pub cruise: f64,
    /// Clockwise turn, radians, while its progress is below `stall_progress`.
    pub stalled: f64,
    /// Progress toward the goal (observed velocity along the goal direction, as a fraction of
    /// v_pref) below which the agent counts as stalled.
    pub stall_progress: f64,
}

impl Lean {
    /// No lean: ORCA as the paper runs it.
    pub const NONE: Lean = Lean {
        cruise: 0.0,
        stalled: 0.0,
        stall_progress: 0.0,
    };

    /// `--policy orca-cw`. Measured on the paper suite, seeds 100..104 (models/train/
    /// teachers.md): a constant 5° lifts circle 32 / 50 SR from 0.59 / 0.27 to
    /// 1.00 / 0.97 at path ratio 1.12 / 1.11 but leaves the formations jammed; turning 45°
    /// while progress is below 0.2 of v_pref also solves formations r 0.4 / 0.5 / 0.6 (SR 1.00)
    /// at path ratio 1.18 / 1.27 / 1.39. Larger constant angles lengthen every path (20°:
    /// circle 32 at 1.29).
    pub const CLOCKWISE: Lean = Lean {
        cruise: 5.0 * PI / 180.0,
        stalled: 45.0 * PI / 180.0,
        stall_progress: 0.2,
    };

    /// `pref` (world frame) turned clockwise by this lean for the agent of `obs`; unturned
    /// while it observes no neighbour (nobody to pass, so the straight line is the way: a
    /// lean from the first tick, when every agent is at rest and so counts as stalled, cost
    /// circle 4 a path ratio of 1.14 instead of 1.00).
    pub fn apply(&self, obs: &Observation, pref: [f64; 2]) -> [f64; 2] {
        if obs.neighbors().is_empty() {
            return pref;
        }
        let angle = if progress_fraction(obs) < self.stall_progress {
            self.stalled
        } else {
            self.cruise
        };
        if angle == 0.0 {
            return pref;
        }
        let (s, c) = (-angle).sin_cos();
        [c * pref[0] - s * pref[1], s * pref[0] + c * pref[1]]
    }
}

/// The agent's observed velocity along the direction to its goal, as a fraction of v_pref (0
/// on the goal or with v_pref 0).
pub fn progress_fraction(obs: &Observation) -> f64 {
    let e = &obs.ego;
    let d = [
        f64::from(e.goal[0]) - f64::from(e.position[0]),
        f64::from(e.goal[1]) - f64::from(e.position[1]),
    ];
    let dist = d[0].hypot(d[1]);
    let v_pref = f64::from(e.v_pref);
    if dist < GOAL_DIRECTION_EPS || v_pref <= 0.0 {
        return 0.0;
    }
    (f64::from(e.velocity[0]) * d[0] + f64::from(e.velocity[1]) * d[1]) / dist / v_pref
}

impl Default for OrcaOptions {
    fn default() -> Self {
        Self {
            time_horizon: TIME_HORIZON,
            obstacle_time_horizon: OBSTACLE_TIME_HORIZON,
            obstacle_clearance: OBSTACLE_CLEARANCE,
            agent_clearance: AGENT_CLEARANCE,
            lean: Lean::NONE,
        }
    }
}

/// An edge of the crop's obstacle boundary on the lattice of cell corners: corner `[i, j]`
/// (0 ≤ i, j ≤ 30) is the corner at column edge `i`, row edge `j`, i.e. robot-frame point
/// `((i − 15)·res, (j − 15)·res)`. The occupied side is on the LEFT of `a → b`, which is what
/// `dodgy_2d` means by an open obstacle's solid side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridSegment {
    pub a: [i32; 2],
    pub b: [i32; 2],
}

const HALF: i32 = (MAP_CELLS / 2) as i32;

impl GridSegment {
    /// Endpoints in the robot frame (x forward along the heading, y left), metres.
    pub fn robot_frame(&self) -> [[f64; 2]; 2] {
        let m = |c: [i32; 2]| {
            [
                f64::from(c[0] - HALF) * MAP_RESOLUTION,
                f64::from(c[1] - HALF) * MAP_RESOLUTION,
            ]
        };
        [m(self.a), m(self.b)]
    }
}

/// Robot-frame point to world frame, for a robot at `position` with `heading`.
pub fn robot_to_world(position: [f64; 2], heading: f64, local: [f64; 2]) -> [f64; 2] {
    let (s, c) = heading.sin_cos();
    [
        position[0] + c * local[0] - s * local[1],
        position[1] + s * local[0] + c * local[1],
    ]
}

fn occupied(occ: &[u8; MAP_LEN], row: i32, col: i32) -> bool {
    let n = MAP_CELLS as i32;
    (0..n).contains(&row) && (0..n).contains(&col) && occ[(row * n + col) as usize] != 0
}

/// Extracts the boundary between occupied and free cells of a crop as maximal straight
/// segments (collinear unit edges with the same solid side merged), solid side on the left.
/// Outside the crop counts as free, so occupied cells on the border get an edge there too (it
/// faces away from the robot, and ORCA culls it).
///
/// Order: horizontal segments by row edge then column, then vertical ones by column edge then
/// row. `out` is cleared first; it is a parameter so the buffer can be reused every tick.
pub fn boundary_segments(occupancy: &[u8; MAP_LEN], out: &mut Vec<GridSegment>) {
    out.clear();
    let n = MAP_CELLS as i32;
    // Side of a unit edge: +1 when the cell with the larger index is occupied, −1 when the one
    // with the smaller index is, 0 when the edge separates equal cells.
    let flush =
        |out: &mut Vec<GridSegment>, side: i32, start: i32, end: i32, line: i32, horiz: bool| {
            let (a, b) = match (horiz, side) {
                // Solid above (+y): run along +x.
                (true, 1) => ([start, line], [end, line]),
                // Solid below: run along −x.
                (true, -1) => ([end, line], [start, line]),
                // Solid to the right (+x): run along −y.
                (false, 1) => ([line, end], [line, start]),
                // Solid to the left: run along +y.
                (false, -1) => ([line, start], [line, end]),
                _ => return,
            };
            out.push(GridSegment { a, b });
        };
    for horiz in [true, false] {
        for line in 0..=n {
            let mut side = 0;
            let mut start = 0;
            for t in 0..n {
                let (lo, hi) = if horiz {
                    (
                        occupied(occupancy, line - 1, t),
                        occupied(occupancy, line, t),
                    )
                } else {
                    (
                        occupied(occupancy, t, line - 1),
                        occupied(occupancy, t, line),
                    )
                };
                let s = i32::from(hi) - i32::from(lo);
                if s != side {
                    flush(out, side, start, t, line, horiz);
                    side = s;
                    start = t;
                }
            }
            flush(out, side, start, n, line, horiz);
        }
    }
}

/// Half-width (metres) of the band around the obstacle margin in which no segment end may lie:
/// far above `f32` rounding at the positions of murmur's maps (1e-5 m at 100 m), far below
/// anything that changes a trajectory.
pub const VERTEX_BAND: f32 = 1e-3;

/// The obstacle margin to hand `dodgy_2d`, moved off any segment end that lies at (within
/// [`VERTEX_BAND`] of) exactly the margin from the robot.
///
/// Why: `dodgy_2d` 0.5.5 (`obstacles.rs`, `get_line_for_agent_to_edge`) decides "the agent
/// collides with this edge" from the distance to the edge's *line* and the projection `edge_t`,
/// and then, for an edge it believes clear, takes the tangent leg `sqrt(|v − p|² − m²)` at a
/// convex end `v`. The two are different `f32` expressions: with the end at exactly `m` from the
/// robot and `edge_t` rounding to 1.0 (so the end is the nearest point), the first says "clear"
/// while `|v − p|² − m²` is a rounding-size negative, the tangent is NaN, and the linear program
/// panics in `f32::clamp` ("min > max, or either was NaN"). `murmur eval --scenario narrow
/// --policy orca --seed 1` met it: a crop-boundary corner 0.59999996 m from a robot with margin
/// 0.6 m. Shrinking the margin by twice the band (repeated while another end falls into the new
/// band; at most 8 times, i.e. 1.6 cm of the 10 cm clearance) takes every end clearly outside
/// the margin, where both expressions agree.
pub fn margin_clear_of_vertices(
    position: Vec2,
    vertices: impl Iterator<Item = Vec2> + Clone,
    margin: f32,
) -> f32 {
    let mut m = margin;
    for _ in 0..8 {
        let near = |v: Vec2| {
            let d = (v - position).length();
            (d - m).abs() <= VERTEX_BAND
        };
        if !vertices.clone().any(near) {
            break;
        }
        m -= 2.0 * VERTEX_BAND;
    }
    m
}

fn distance_to_origin(seg: [[f64; 2]; 2]) -> f64 {
    let [a, b] = seg;
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 {
        (-(a[0] * d[0] + a[1] * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a[0] + t * d[0]).hypot(a[1] + t * d[1])
}

/// Whether `dodgy_2d` would draw a random direction for this pair: it does so when the pair
/// already overlaps (in its radii) and the relative velocity sits exactly on the centre of its
/// one-step cut-off circle. Evaluated with the solver's own `f32` expressions, in its order, so
/// the answer is bit-identical to what the solver will meet; a non-finite intermediate (absurd
/// but finite inputs) counts as degenerate, as it would reach the same draw.
fn reaches_random_branch(agent: &Agent, neighbour: &Agent, time_step: f32) -> bool {
    let relative_neighbour_position = neighbour.position - agent.position;
    let relative_agent_velocity = agent.velocity - neighbour.velocity;
    let distance_squared = relative_neighbour_position.length_squared();
    let sum_radius = agent.radius + neighbour.radius;
    let sum_radius_squared = sum_radius * sum_radius;
    if distance_squared > sum_radius_squared {
        return false;
    }
    let cutoff_circle_center = relative_neighbour_position / time_step;
    let recip = (relative_agent_velocity - cutoff_circle_center).length_recip();
    !(recip.is_finite() && recip > 0.0)
}

/// The world's collision rule (architecture §4): centre distance ≤ r_i + r_j.
fn touching(obs: &Observation, n: &Neighbor) -> bool {
    let e = &obs.ego;
    let dx = f64::from(n.position[0]) - f64::from(e.position[0]);
    let dy = f64::from(n.position[1]) - f64::from(e.position[1]);
    dx.hypot(dy) <= f64::from(e.radius) + f64::from(n.radius)
}

/// The unicycle command that best follows a holonomic velocity `v` (world frame).
///
/// The heading turns toward `v`, at most [`MAX_TURN`]; the speed is ‖v‖ (at most v_pref) when
/// the turn can be made this tick, and zero (turn on the spot) when it cannot: the rule of
/// gym-collision-avoidance's `RVOPolicy`, the ORCA baseline the paper ran. (A smoother rule,
/// `speed·cos(residual turn)`, gave the same circle results at 4, 8 and 16 agents over 10 seeds
/// and 0.92 instead of 0.96 SR at 32, so we keep the paper's.)
pub fn unicycle_command(v: [f64; 2], heading: f64, v_pref: f64) -> (f64, f64) {
    let speed = v[0].hypot(v[1]).min(v_pref.max(0.0));
    if speed.is_nan() || speed < MIN_SPEED {
        return (0.0, 0.0);
    }
    let needed = wrap_angle(v[1].atan2(v[0]) - heading);
    let turn = needed.clamp(-MAX_TURN, MAX_TURN);
    if needed.abs() > MAX_TURN {
        (0.0, turn)
    } else {
        (speed, turn)
    }
}

/// v_pref toward the goal, slowed to arrive in one tick when the goal is closer than
/// v_pref·dt (so it does not overshoot and oscillate), zero on the goal.
pub(crate) fn preferred_velocity(obs: &Observation) -> [f64; 2] {
    let e = &obs.ego;
    let d = [
        f64::from(e.goal[0]) - f64::from(e.position[0]),
        f64::from(e.goal[1]) - f64::from(e.position[1]),
    ];
    let dist = d[0].hypot(d[1]);
    if dist < GOAL_DIRECTION_EPS {
        return [0.0, 0.0];
    }
    let speed = f64::from(e.v_pref).max(0.0).min(dist / DT);
    [d[0] / dist * speed, d[1] / dist * speed]
}

/// The solver's time step, doubled along with the time horizon (module doc). `dodgy_2d` uses it
/// only for neighbours that already overlap (in its radii): it then asks for the velocity that
/// separates them within one step.
fn solver_time_step() -> f32 {
    (2.0 * DT) as f32
}

fn vec2(v: [f64; 2]) -> Vec2 {
    Vec2::new(v[0] as f32, v[1] as f32)
}

/// Each agent's share of avoiding a neighbour in plain (reciprocal) ORCA.
pub const RECIPROCAL_SHARE: f64 = 0.5;

/// The ORCA policy of one agent. Stateless from tick to tick apart from reused buffers.
#[derive(Debug, Clone)]
pub struct Orca {
    agent_id: u32,
    options: OrcaOptions,
    neighbours: Vec<Cow<'static, Agent>>,
    obstacles: Vec<Cow<'static, Obstacle>>,
    segments: Vec<GridSegment>,
}

impl Orca {
    pub fn new(agent_id: u32) -> Self {
        Self::with_options(agent_id, OrcaOptions::default())
    }

    pub fn with_options(agent_id: u32, options: OrcaOptions) -> Self {
        Self {
            agent_id,
            options,
            neighbours: Vec::with_capacity(murmur_protocol::MAX_NEIGHBORS),
            obstacles: Vec::new(),
            segments: Vec::new(),
        }
    }

    pub fn options(&self) -> &OrcaOptions {
        &self.options
    }

    /// ORCA's velocity for this tick (world frame, m/s), or `None` when the robot must stand
    /// still instead: it touches a neighbour or sits on an occupied cell (it is collided, and
    /// the solver would be degenerate there), the solver would draw a random direction (module
    /// doc), or it returned a non-finite velocity.
    pub fn velocity(&mut self, obs: &Observation) -> Result<Option<[f64; 2]>, PolicyError> {
        check(self.agent_id, obs)?;
        Ok(self.velocity_unchecked(obs, &[], self.options.lean, &[]))
    }

    /// As [`Orca::velocity`] with `lean` instead of the options' own (the teacher asks one
    /// agent's ORCA both ways, depending on where the agent is), and with `shares[k]` this
    /// agent's share of the avoidance of its `k`-th observed neighbour instead of the
    /// reciprocal half ([`RECIPROCAL_SHARE`]; empty, or a neighbour past the end of `shares`:
    /// the half). See [`Orca::decide_sharing`].
    pub fn velocity_sharing(
        &mut self,
        obs: &Observation,
        lean: Lean,
        shares: &[f64],
    ) -> Result<Option<[f64; 2]>, PolicyError> {
        check(self.agent_id, obs)?;
        Ok(self.velocity_unchecked(obs, &[], lean, shares))
    }

    /// As [`Orca::velocity`], with `extra` disks to avoid on top of the observed neighbours
    /// (e.g. a neighbour as it *says* it will move, beside the same neighbour as it is seen).
    pub fn velocity_with(
        &mut self,
        obs: &Observation,
        extra: &[Neighbor],
    ) -> Result<Option<[f64; 2]>, PolicyError> {
        check(self.agent_id, obs)?;
        Ok(self.velocity_unchecked(obs, extra, self.options.lean, &[]))
    }

    fn velocity_unchecked(
        &mut self,
        obs: &Observation,
        extra: &[Neighbor],
        lean: Lean,
        shares: &[f64],
    ) -> Option<[f64; 2]> {
        let e = &obs.ego;
        let me = Agent {
            position: Vec2::new(e.position[0], e.position[1]),
            velocity: Vec2::new(e.velocity[0], e.velocity[1]),
            radius: e.radius,
            avoidance_responsibility: 1.0,
        };
        let time_step = solver_time_step();
        self.neighbours.clear();
        let observed = obs.neighbors().len();
        for (k, n) in obs.neighbors().iter().chain(extra).enumerate() {
            // Already collided (the world freezes such agents anyway): stand still.
            if touching(obs, n) {
                return None;
            }
            // Mean velocity and zero responsibility: RVO2's reciprocal half (module doc); the
            // clearance widens the disk the solver keeps out of. Another share s blends the
            // two velocities by s instead ([`Orca::decide_sharing`]).
            let seen = Vec2::new(n.velocity[0], n.velocity[1]);
            let share = if k < observed {
                shares.get(k).copied().unwrap_or(RECIPROCAL_SHARE)
            } else {
                RECIPROCAL_SHARE
            };
            let velocity = if share == RECIPROCAL_SHARE {
                (me.velocity + seen) * 0.5
            } else {
                me.velocity * (1.0 - share) as f32 + seen * share as f32
            };
            let other = Agent {
                position: Vec2::new(n.position[0], n.position[1]),
                velocity,
                radius: n.radius + self.options.agent_clearance as f32,
                avoidance_responsibility: 0.0,
            };
            // Inside the clearance the solver pushes the pair apart deterministically, except
            // in this measure-zero case, where it would draw a random direction.
            if reaches_random_branch(&me, &other, time_step) {
                return None;
            }
            self.neighbours.push(Cow::Owned(other));
        }
        // The crop's centre is the robot's centre, the corner shared by these four cells.
        let c = HALF;
        let occ = &obs.occupancy;
        if [(c - 1, c - 1), (c - 1, c), (c, c - 1), (c, c)]
            .iter()
            .any(|&(r, col)| occupied(occ, r, col))
        {
            return None;
        }

        let v_pref = f64::from(e.v_pref).max(0.0);
        let margin = f64::from(e.radius) + self.options.obstacle_clearance;
        // As RVO2: an edge farther than the robot can travel within the obstacle horizon
        // (plus the margin) cannot constrain it, and leaving it out keeps the LP small.
        let reach = v_pref * self.options.obstacle_time_horizon + margin;
        let position = [f64::from(e.position[0]), f64::from(e.position[1])];
        let heading = f64::from(e.heading);
        boundary_segments(occ, &mut self.segments);
        self.obstacles.clear();
        for seg in &self.segments {
            let local = seg.robot_frame();
            if distance_to_origin(local) > reach {
                continue;
            }
            let a = robot_to_world(position, heading, local[0]);
            let b = robot_to_world(position, heading, local[1]);
            self.obstacles.push(Cow::Owned(Obstacle::Open {
                vertices: vec![vec2(a), vec2(b)],
            }));
        }

        let margin = margin_clear_of_vertices(
            me.position,
            self.obstacles.iter().flat_map(|o| match o.as_ref() {
                Obstacle::Open { vertices } | Obstacle::Closed { vertices } => {
                    vertices.iter().copied()
                }
            }),
            margin as f32,
        );
        let v = me.compute_avoiding_velocity(
            &self.neighbours,
            &self.obstacles,
            vec2(lean.apply(obs, preferred_velocity(obs))),
            v_pref as f32,
            time_step,
            &AvoidanceOptions {
                obstacle_margin: margin,
                // Doubled along with the halved relative velocity (module doc).
                time_horizon: (2.0 * self.options.time_horizon) as f32,
                obstacle_time_horizon: self.options.obstacle_time_horizon as f32,
            },
        );
        v.is_finite().then(|| [f64::from(v.x), f64::from(v.y)])
    }
}

impl Policy for Orca {
    fn kind(&self) -> PolicyKind {
        if self.options.lean == Lean::NONE {
            PolicyKind::Orca
        } else {
            PolicyKind::OrcaClockwise
        }
    }

    fn act(&mut self, obs: &Observation, _replies: &[Reply]) -> Result<Decision, PolicyError> {
        self.decide_with(obs, &[])
    }
}

impl Orca {
    /// The unicycle command toward ORCA's velocity with `extra` disks to avoid (see
    /// [`Orca::velocity_with`]); stands still when the agent is done or ORCA has no velocity.
    pub fn decide_with(
        &mut self,
        obs: &Observation,
        extra: &[Neighbor],
    ) -> Result<Decision, PolicyError> {
        self.decide_unchecked(obs, extra, &[])
    }

    /// The unicycle command with unequal shares of the avoidance: `shares[k]` is this agent's
    /// share of the correction that clears its `k`-th observed neighbour (reciprocal ORCA is
    /// ½ each; [`RECIPROCAL_SHARE`] for a neighbour past the end of `shares`).
    ///
    /// Through the same similarity as the reciprocal half (module doc): handing the solver the
    /// blend `(1 − s)·v_i + s·v_j` makes the relative velocity `s·(v_i − v_j)`, and with the
    /// doubled horizon 2τ the agent takes `s` of the correction that clears `VO_{2sτ}`. So the
    /// agent that yields (s > ½) both takes more of the correction and looks farther ahead,
    /// and the one with the right of way (s < ½) reacts less and later; s = ½ is exactly RVO2.
    pub fn decide_sharing(
        &mut self,
        obs: &Observation,
        shares: &[f64],
    ) -> Result<Decision, PolicyError> {
        self.decide_unchecked(obs, &[], shares)
    }

    fn decide_unchecked(
        &mut self,
        obs: &Observation,
        extra: &[Neighbor],
        shares: &[f64],
    ) -> Result<Decision, PolicyError> {
        check(self.agent_id, obs)?;
        if is_finished(obs) {
            return Ok(Decision::stop(obs));
        }
        Ok(
            match self.velocity_unchecked(obs, extra, self.options.lean, shares) {
                Some(v) => {
                    let (speed, turn) =
                        unicycle_command(v, f64::from(obs.ego.heading), f64::from(obs.ego.v_pref));
                    Decision::continuous(obs, speed, turn)
                }
                None => Decision::stop(obs),
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use murmur_protocol::{EgoState, GOAL_TOLERANCE, MAX_TICKS, Neighbor};

    fn seg(a: [i32; 2], b: [i32; 2]) -> GridSegment {
        GridSegment { a, b }
    }

    fn crop(cells: &[(usize, usize)]) -> [u8; MAP_LEN] {
        let mut occ = [0u8; MAP_LEN];
        for &(r, c) in cells {
            occ[r * MAP_CELLS + c] = 1;
        }
        occ
    }

    fn segments(occ: &[u8; MAP_LEN]) -> Vec<GridSegment> {
        let mut out = vec![seg([9, 9], [9, 9])]; // stale content must be cleared
        boundary_segments(occ, &mut out);
        out
    }

    #[test]
    fn single_cell_gives_four_unit_edges_counter_clockwise() {
        // Cell (row 10, col 12) spans corners x 12..13, y 10..11.
        assert_eq!(
            segments(&crop(&[(10, 12)])),
            vec![
                seg([12, 10], [13, 10]), // bottom, solid above: +x
                seg([13, 11], [12, 11]), // top, solid below: −x
                seg([12, 11], [12, 10]), // left, solid to the right: −y
                seg([13, 10], [13, 11]), // right, solid to the left: +y
            ]
        );
    }

    #[test]
    fn a_row_of_three_merges_its_long_sides() {
        assert_eq!(
            segments(&crop(&[(10, 12), (10, 13), (10, 14)])),
            vec![
                seg([12, 10], [15, 10]),
                seg([15, 11], [12, 11]),
                seg([12, 11], [12, 10]),
                seg([15, 10], [15, 11]),
            ]
        );
    }

    #[test]
    fn diagonal_cells_do_not_merge_across_the_shared_corner() {
        // (0,0) and (1,1): the row edge y = 1 has solid below on x 0..1 and above on x 1..2.
        let s = segments(&crop(&[(0, 0), (1, 1)]));
        assert_eq!(s.len(), 8);
        assert!(s.contains(&seg([1, 1], [0, 1])));
        assert!(s.contains(&seg([1, 1], [2, 1])));
        assert!(s.contains(&seg([1, 0], [1, 1])));
        assert!(s.contains(&seg([1, 2], [1, 1])));
    }

    #[test]
    fn full_and_empty_crops() {
        assert_eq!(segments(&[0; MAP_LEN]), vec![]);
        assert_eq!(
            segments(&[1; MAP_LEN]),
            vec![
                seg([0, 0], [30, 0]),
                seg([30, 30], [0, 30]),
                seg([0, 30], [0, 0]),
                seg([30, 0], [30, 30]),
            ]
        );
    }

    #[test]
    fn solid_side_is_on_the_left_for_any_pattern() {
        let mut state = 0x9e37_79b9_u32;
        let mut occ = [0u8; MAP_LEN];
        for v in occ.iter_mut() {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            *v = u8::from((state >> 8) % 100 < 35);
        }
        let segs = segments(&occ);
        let mut unit_edges = 0;
        for s in &segs {
            let d = [(s.b[0] - s.a[0]).signum(), (s.b[1] - s.a[1]).signum()];
            let len = (s.b[0] - s.a[0]).abs() + (s.b[1] - s.a[1]).abs();
            assert!(d[0] == 0 || d[1] == 0);
            for k in 0..len {
                // Unit edge from p along d; the cell on its left has lower-left corner
                // p + min(0, left) … spelled out per direction.
                let p = [s.a[0] + k * d[0], s.a[1] + k * d[1]];
                let (left, right) = match d {
                    [1, 0] => ((p[1], p[0]), (p[1] - 1, p[0])),
                    [-1, 0] => ((p[1] - 1, p[0] - 1), (p[1], p[0] - 1)),
                    [0, 1] => ((p[1], p[0] - 1), (p[1], p[0])),
                    [0, -1] => ((p[1] - 1, p[0]), (p[1] - 1, p[0] - 1)),
                    _ => unreachable!(),
                };
                assert!(occupied(&occ, left.0, left.1), "{s:?} at {k}");
                assert!(!occupied(&occ, right.0, right.1), "{s:?} at {k}");
                unit_edges += 1;
            }
        }
        // Every occupied/free unit edge is covered exactly once.
        let mut expected = 0;
        for r in -1..=30 {
            for c in -1..=30 {
                let o = occupied(&occ, r, c);
                expected += usize::from(o != occupied(&occ, r + 1, c) && (0..30).contains(&c));
                expected += usize::from(o != occupied(&occ, r, c + 1) && (0..30).contains(&r));
            }
        }
        assert_eq!(unit_edges, expected);
    }

    #[test]
    fn segments_map_to_the_robot_and_world_frames() {
        let s = seg([16, 15], [15, 14]);
        let [a, b] = s.robot_frame();
        assert_eq!(a, [MAP_RESOLUTION, 0.0]);
        assert_eq!(b, [0.0, -MAP_RESOLUTION]);
        // Robot at (1, 2) facing +y: forward (0.1, 0) is world (1, 2.1); right (0, −0.1) is
        // world (1.1, 2).
        let wa = robot_to_world([1.0, 2.0], PI / 2.0, a);
        let wb = robot_to_world([1.0, 2.0], PI / 2.0, b);
        assert!(
            (wa[0] - 1.0).abs() < 1e-15 && (wa[1] - 2.1).abs() < 1e-15,
            "{wa:?}"
        );
        assert!(
            (wb[0] - 1.1).abs() < 1e-15 && (wb[1] - 2.0).abs() < 1e-15,
            "{wb:?}"
        );
    }

    #[test]
    fn unicycle_command_cases() {
        assert_eq!(unicycle_command([1.0, 0.0], 0.0, 1.0), (1.0, 0.0));
        // Faster than v_pref is clamped.
        assert_eq!(unicycle_command([2.0, 0.0], 0.0, 1.0), (1.0, 0.0));
        // Small turn: completed this tick, full speed.
        let (s, t) = unicycle_command([(0.1f64).cos() * 0.5, (0.1f64).sin() * 0.5], 0.0, 1.0);
        assert!((s - 0.5).abs() < 1e-15 && (t - 0.1).abs() < 1e-15);
        // 90° left: more than π/6, so turn π/6 on the spot.
        assert_eq!(unicycle_command([0.0, 1.0], 0.0, 1.0), (0.0, PI / 6.0));
        // Exactly π/6 can be made this tick: full speed.
        let (s, t) = unicycle_command([(PI / 6.0).cos(), (PI / 6.0).sin()], 0.0, 1.0);
        assert!((s - 1.0).abs() < 1e-15 && (t - PI / 6.0).abs() < 1e-15);
        // Straight behind: turn on the spot (to +π/6 by the (−π, π] convention).
        assert_eq!(unicycle_command([-1.0, 0.0], 0.0, 1.0), (0.0, PI / 6.0));
        // Right turn of 3π/4: stand still while turning.
        assert_eq!(unicycle_command([-1.0, -1.0], 0.0, 1.0), (0.0, -PI / 6.0));
        // Negligible velocity: stand still without turning.
        assert_eq!(unicycle_command([0.0, 0.0], 1.0, 1.0), (0.0, 0.0));
    }

    /// A minimal unicycle world for closed-loop tests (architecture §4: turn, then move).
    #[derive(Clone)]
    struct Bot {
        p: [f64; 2],
        heading: f64,
        speed: f64,
        goal: [f64; 2],
        radius: f64,
        arrived: bool,
    }

    impl Bot {
        fn new(p: [f64; 2], goal: [f64; 2]) -> Self {
            let heading = (goal[1] - p[1]).atan2(goal[0] - p[0]);
            Self {
                p,
                heading,
                speed: 0.0,
                goal,
                radius: 0.5,
                arrived: false,
            }
        }
        fn velocity(&self) -> [f32; 2] {
            [
                (self.speed * self.heading.cos()) as f32,
                (self.speed * self.heading.sin()) as f32,
            ]
        }
        fn step(&mut self, d: &Decision) {
            self.heading = wrap_angle(self.heading + d.turn);
            self.speed = d.speed.clamp(0.0, 1.0);
            self.p[0] += self.speed * self.heading.cos() * DT;
            self.p[1] += self.speed * self.heading.sin() * DT;
            let g = (self.goal[0] - self.p[0]).hypot(self.goal[1] - self.p[1]);
            self.arrived |= g <= GOAL_TOLERANCE;
        }
    }

    fn observe(bots: &[Bot], i: usize, wall: Option<fn([f64; 2]) -> bool>) -> Observation {
        let b = &bots[i];
        let mut o = Observation {
            agent_id: i as u32,
            ego: EgoState {
                position: [b.p[0] as f32, b.p[1] as f32],
                velocity: b.velocity(),
                goal: [b.goal[0] as f32, b.goal[1] as f32],
                heading: b.heading as f32,
                radius: b.radius as f32,
                v_pref: 1.0,
                initial_goal_distance: 6.0,
            },
            ..Observation::default()
        };
        let mut k = 0;
        for (j, n) in bots.iter().enumerate() {
            if j != i {
                o.neighbors[k] = Neighbor {
                    id: j as u32,
                    position: [n.p[0] as f32, n.p[1] as f32],
                    velocity: n.velocity(),
                    radius: n.radius as f32,
                };
                k += 1;
            }
        }
        o.neighbor_count = k as u32;
        if let Some(solid) = wall {
            for row in 0..MAP_CELLS {
                for col in 0..MAP_CELLS {
                    let local = [
                        (col as f64 + 0.5 - 15.0) * MAP_RESOLUTION,
                        (row as f64 + 0.5 - 15.0) * MAP_RESOLUTION,
                    ];
                    let w = robot_to_world(b.p, b.heading, local);
                    o.occupancy[row * MAP_CELLS + col] = u8::from(solid(w));
                }
            }
        }
        o
    }

    #[test]
    fn alone_it_drives_straight_to_the_goal_at_v_pref() {
        // 5.05 m: 48 ticks of 0.1 m leave 0.25 m, the 49th arrives (0.15 m ≤ 0.2 m).
        let mut bots = [Bot::new([0.0, 0.0], [3.03, 4.04])];
        let mut p = Orca::new(0);
        let d = p.decide(&observe(&bots, 0, None)).unwrap();
        assert!((d.speed - 1.0).abs() < 1e-6 && d.turn.abs() < 1e-6, "{d:?}");
        assert_eq!((d.action_index, d.neighbors_observed), (None, 0));
        let mut ticks = 0;
        while !bots[0].arrived {
            let d = p.decide(&observe(&bots, 0, None)).unwrap();
            bots[0].step(&d);
            ticks += 1;
            assert!(ticks <= 50);
        }
        assert_eq!(ticks, 49);
    }

    #[test]
    fn near_the_goal_it_slows_to_arrive_without_overshoot() {
        let bots = [Bot::new([0.0, 0.0], [0.05, 0.0])];
        let d = Orca::new(0).decide(&observe(&bots, 0, None)).unwrap();
        assert!((d.speed - 0.5).abs() < 1e-6, "{d:?}");
    }

    /// Agent 0 at the origin heading for (10, 0) with v_pref 1, moving at `velocity`, with one
    /// neighbour 3 m up when `neighbour`.
    fn leaning_case(velocity: [f32; 2], neighbour: bool) -> Observation {
        let mut o = Observation {
            neighbor_count: u32::from(neighbour),
            ..Observation::default()
        };
        o.ego.goal = [10.0, 0.0];
        o.ego.v_pref = 1.0;
        o.ego.radius = 0.5;
        o.ego.velocity = velocity;
        o.neighbors[0].id = 1;
        o.neighbors[0].position = [0.0, 3.0];
        o.neighbors[0].radius = 0.5;
        o
    }

    #[test]
    fn the_lean_turns_clockwise_more_when_stalled_and_not_alone() {
        let pref = [1.0, 0.0];
        let turned = |deg: f64| {
            let a = -deg.to_radians();
            [a.cos(), a.sin()]
        };
        let close = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < 1e-12;
        let lean = Lean::CLOCKWISE;
        // Moving at 0.5 v_pref toward the goal: 5° clockwise.
        let o = leaning_case([0.5, 0.0], true);
        assert_eq!(progress_fraction(&o), 0.5);
        assert!(close(lean.apply(&o, pref), turned(5.0)));
        // At rest, or moving across the goal line, or away from the goal: stalled, 45°.
        for v in [[0.0, 0.0], [0.0, 1.0], [-0.5, 0.0]] {
            let o = leaning_case(v, true);
            assert!(progress_fraction(&o) < 0.2, "{v:?}");
            assert!(close(lean.apply(&o, pref), turned(45.0)), "{v:?}");
        }
        // Nobody observed: straight. No lean: straight.
        assert_eq!(lean.apply(&leaning_case([0.0, 0.0], false), pref), pref);
        assert_eq!(Lean::NONE.apply(&o, pref), pref);
        // On the goal: progress 0.
        let mut o = leaning_case([0.5, 0.0], true);
        o.ego.goal = o.ego.position;
        assert_eq!(progress_fraction(&o), 0.0);
    }

    /// Plays the pair for 200 ticks, each bot that has not arrived moving as `decide(i, its
    /// observation)` says (an arrived one stands), and asserts that they never touch; `seen`
    /// gets every tick's decisions. Returns each bot's path length.
    fn play_pair(
        bots: &mut [Bot; 2],
        mut decide: impl FnMut(usize, &Observation) -> Decision,
        mut seen: impl FnMut(&[Decision]),
    ) -> [f64; 2] {
        let mut length = [0.0f64; 2];
        for _ in 0..200 {
            let obs = [observe(bots, 0, None), observe(bots, 1, None)];
            let d: Vec<Decision> = (0..2)
                .map(|i| {
                    if bots[i].arrived {
                        Decision::stop(&obs[i])
                    } else {
                        decide(i, &obs[i])
                    }
                })
                .collect();
            seen(&d);
            for (i, (b, d)) in bots.iter_mut().zip(&d).enumerate() {
                let before = b.p;
                b.step(d);
                length[i] += (b.p[0] - before[0]).hypot(b.p[1] - before[1]);
            }
            let dist = (bots[0].p[0] - bots[1].p[0]).hypot(bots[0].p[1] - bots[1].p[1]);
            assert!(
                dist > bots[0].radius + bots[1].radius,
                "collision at {dist}"
            );
        }
        length
    }

    #[test]
    fn head_on_pair_passes_without_collision() {
        let mut bots = [
            Bot::new([-3.0, 0.0], [3.0, 0.0]),
            Bot::new([3.0, 0.0], [-3.0, 0.0]),
        ];
        let mut policies = [Orca::new(0), Orca::new(1)];
        let mut turned = false;
        play_pair(
            &mut bots,
            |i, o| policies[i].decide(o).unwrap(),
            |d| {
                turned |= d[0].turn != 0.0
                    && d[1].turn != 0.0
                    && d[0].turn.signum() == d[1].turn.signum();
            },
        );
        assert!(turned, "the pair never swerved to the same side");
        assert!(bots.iter().all(|b| b.arrived));
    }

    #[test]
    fn equal_shares_are_plain_orca_bit_for_bit() {
        let bots = || {
            [
                Bot::new([-1.5, 0.1], [3.0, 0.0]),
                Bot::new([1.5, 0.0], [-3.0, 0.0]),
            ]
        };
        let mut moving = bots();
        moving[0].speed = 1.0;
        moving[1].speed = 0.7;
        for b in [bots(), moving] {
            let o = observe(&b, 0, None);
            let plain = Orca::new(0).decide(&o).unwrap();
            assert_eq!(Orca::new(0).decide_sharing(&o, &[]).unwrap(), plain);
            assert_eq!(
                Orca::new(0)
                    .decide_sharing(&o, &[RECIPROCAL_SHARE])
                    .unwrap(),
                plain
            );
        }
    }

    #[test]
    fn the_agent_that_yields_swerves_more_and_earlier() {
        // Head-on at 1 m/s each, 4 m apart, slightly offset: how far ORCA's velocity departs
        // from the preferred one grows with the agent's share.
        let mut bots = [
            Bot::new([-2.0, 0.05], [5.0, 0.05]),
            Bot::new([2.0, 0.0], [-5.0, 0.0]),
        ];
        bots[0].speed = 1.0;
        bots[1].speed = 1.0;
        let o = observe(&bots, 0, None);
        let departure = |share: f64| {
            let v = Orca::new(0)
                .velocity_sharing(&o, Lean::NONE, &[share])
                .unwrap()
                .unwrap();
            (v[0] - 1.0).hypot(v[1])
        };
        let (bold, even, yielding) = (departure(0.2), departure(0.5), departure(0.8));
        assert!(bold < even && even < yielding, "{bold} {even} {yielding}");

        // Played out with shares 0.8 / 0.2, the pair passes and the one that yields makes the
        // longer path.
        let shares = [[0.8], [0.2]];
        let mut policies = [Orca::new(0), Orca::new(1)];
        let length = play_pair(
            &mut bots,
            |i, o| policies[i].decide_sharing(o, &shares[i]).unwrap(),
            |_| {},
        );
        assert!(bots.iter().all(|b| b.arrived));
        assert!(length[0] > length[1] + 0.01, "{length:?}");
    }

    fn wall_ahead(w: [f64; 2]) -> bool {
        (1.0..=1.6).contains(&w[0])
    }

    #[test]
    fn a_wall_ahead_slows_it_to_a_stop_before_contact() {
        let mut bots = [Bot::new([0.0, 0.0], [5.0, 0.0])];
        let mut p = Orca::new(0);
        // 1.0 m to the wall, margin 0.5 + 0.1: at most (1.0 − 0.6) / 1 s = 0.4 m/s toward it.
        let d = p.decide(&observe(&bots, 0, Some(wall_ahead))).unwrap();
        assert!((d.speed - 0.4).abs() < 1e-5 && d.turn.abs() < 1e-6, "{d:?}");
        for _ in 0..100 {
            let d = p.decide(&observe(&bots, 0, Some(wall_ahead))).unwrap();
            bots[0].step(&d);
            assert!(
                bots[0].p[0] + bots[0].radius < 1.0,
                "touched the wall at {:?}",
                bots[0].p
            );
        }
        assert!(bots[0].p[0] > 0.3, "did not approach: {:?}", bots[0].p);
    }

    fn wall_left(w: [f64; 2]) -> bool {
        w[1] >= 0.7
    }

    #[test]
    fn a_wall_alongside_does_not_slow_it() {
        // Edge 0.7 m to the left, beyond the 0.6 m margin: ORCA leaves the velocity alone.
        let bots = [Bot::new([0.0, 0.0], [5.0, 0.0])];
        let d = Orca::new(0)
            .decide(&observe(&bots, 0, Some(wall_left)))
            .unwrap();
        assert!((d.speed - 1.0).abs() < 1e-6 && d.turn.abs() < 1e-6, "{d:?}");
    }

    #[test]
    fn diagonal_wall_deflects_it_along_the_wall() {
        // Solid where x − y ≥ 1.2 (ahead and to the right, 0.85 m away), goal behind it straight
        // ahead: ORCA slides along the wall, to the left.
        fn diagonal(w: [f64; 2]) -> bool {
            w[0] - w[1] >= 1.2
        }
        let bots = [Bot::new([0.0, 0.0], [5.0, 0.0])];
        let d = Orca::new(0)
            .decide(&observe(&bots, 0, Some(diagonal)))
            .unwrap();
        assert!(d.turn > 0.0 && d.speed < 1.0, "{d:?}");
    }

    #[test]
    fn overlapping_a_neighbour_means_standing_still() {
        let mut bots = [
            Bot::new([0.0, 0.0], [5.0, 0.0]),
            Bot::new([0.9, 0.0], [-5.0, 0.0]),
        ];
        bots[1].speed = 0.0;
        let o = observe(&bots, 0, None);
        let mut p = Orca::new(0);
        assert_eq!(p.velocity(&o), Ok(None));
        assert_eq!(p.decide(&o), Ok(Decision::stop(&o)));
        // Exactly touching (distance = r_i + r_j) is a collision too.
        bots[1].p = [1.0, 0.0];
        assert_eq!(p.velocity(&observe(&bots, 0, None)), Ok(None));
    }

    #[test]
    fn a_segment_end_at_exactly_the_margin_does_not_panic_the_solver() {
        // Recorded from `murmur eval --scenario narrow --policy orca --seed 1 --seeds 1`
        // (exit 101 before the guard): the segment's second end is 0.59999996 m from the robot,
        // the margin is 0.6 m.
        let me = Agent {
            position: Vec2::new(-0.842_158_8, 1.880_82),
            velocity: Vec2::new(0.004_453_819_7, 0.029_784_344),
            radius: 0.5,
            avoidance_responsibility: 1.0,
        };
        let a = Vec2::new(-0.145_232_7, 2.484_387_9);
        let b = Vec2::new(-0.248_756_62, 1.792_085_3);
        let wall = [Cow::Owned(Obstacle::Open {
            vertices: vec![a, b],
        })];
        let opts = |m: f32| AvoidanceOptions {
            obstacle_margin: m,
            time_horizon: 10.0,
            obstacle_time_horizon: 1.0,
        };
        let pref = Vec2::new(0.939_559_7, -0.342_385_1);
        let solve = |m: f32| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                me.compute_avoiding_velocity(&[], &wall, pref, 1.0, 0.2, &opts(m))
            }))
        };
        // The unguarded input still panics inside dodgy_2d (if it ever stops, the guard can go).
        assert!(
            solve(0.6).is_err(),
            "dodgy_2d no longer panics on the recorded input"
        );
        let m = margin_clear_of_vertices(me.position, [a, b].into_iter(), 0.6);
        assert!((m - (0.6 - 2.0 * VERTEX_BAND)).abs() < 1e-7, "{m}");
        let v = solve(m).expect("guarded margin solves");
        assert!(v.is_finite());
        // Far from every end the margin is left as it is.
        assert_eq!(
            margin_clear_of_vertices(Vec2::new(5.0, 5.0), [a, b].into_iter(), 0.6),
            0.6
        );
    }

    #[test]
    fn standing_on_an_obstacle_means_standing_still() {
        let mut o = observe(&[Bot::new([0.0, 0.0], [5.0, 0.0])], 0, None);
        o.occupancy[15 * MAP_CELLS + 14] = 1;
        assert_eq!(Orca::new(0).velocity(&o), Ok(None));
    }

    #[test]
    fn same_observation_same_decision_bit_for_bit() {
        let bots = [
            Bot::new([0.0, 0.0], [4.0, 1.0]),
            Bot::new([2.0, 0.3], [-4.0, 0.0]),
            Bot::new([1.5, -1.2], [1.5, 4.0]),
            Bot::new([-1.0, 1.1], [4.0, -2.0]),
        ];
        let mut bots = bots.to_vec();
        for (k, b) in bots.iter_mut().enumerate() {
            b.speed = 0.3 * k as f64;
        }
        fn blocks(w: [f64; 2]) -> bool {
            ((w[0] - 1.0).abs() < 0.2 && w[1] > 0.9) || w[1] < -1.3
        }
        let o = observe(&bots, 0, Some(blocks));
        let mut p = Orca::new(0);
        let first = p.decide(&o).unwrap();
        for _ in 0..3 {
            for d in [p.decide(&o).unwrap(), Orca::new(0).decide(&o).unwrap()] {
                assert_eq!(d.speed.to_bits(), first.speed.to_bits());
                assert_eq!(d.turn.to_bits(), first.turn.to_bits());
            }
        }
        assert_eq!(first.neighbors_observed, 3);
    }

    #[test]
    fn finished_agents_stand_still() {
        let mut o = observe(&[Bot::new([0.0, 0.0], [5.0, 0.0])], 0, None);
        o.status = murmur_protocol::AgentStatus::Collided as u32;
        assert_eq!(Orca::new(0).decide(&o), Ok(Decision::stop(&o)));
    }

    #[test]
    fn circle_of_eight_swaps_without_collision() {
        // 8 agents on a 7 m circle swap to the antipodes, start and goal offset by a fixed
        // pseudo-noise in ±0.1 m (as the circle scenario): nobody may touch, all must arrive
        // within the episode limit (this one takes 222 ticks).
        let (n, radius) = (8, 7.0);
        let noise = |k: usize, m: u64| {
            let h = (k as u64 * 2_654_435_761 + m * 40_503 + 7_919_393)
                .wrapping_mul(6_364_136_223_846_793_005)
                >> 40;
            (h % 1000) as f64 / 1000.0 * 0.2 - 0.1
        };
        let mut bots: Vec<Bot> = (0..n)
            .map(|k| {
                let (s, c) = (2.0 * PI * k as f64 / n as f64).sin_cos();
                let p = [radius * c + noise(k, 1), radius * s + noise(k, 2)];
                Bot::new(p, [-radius * c + noise(k, 3), -radius * s + noise(k, 4)])
            })
            .collect();
        let mut policies: Vec<Orca> = (0..n).map(|k| Orca::new(k as u32)).collect();
        let mut ticks = 0;
        while !bots.iter().all(|b| b.arrived) {
            ticks += 1;
            assert!(
                ticks <= MAX_TICKS,
                "not all arrived within the episode limit"
            );
            let obs: Vec<Observation> = (0..n).map(|i| observe(&bots, i, None)).collect();
            for i in 0..n {
                let d = if bots[i].arrived {
                    Decision::stop(&obs[i])
                } else {
                    policies[i].decide(&obs[i]).unwrap()
                };
                bots[i].step(&d);
            }
            for i in 0..n {
                for j in 0..i {
                    let dist = (bots[i].p[0] - bots[j].p[0]).hypot(bots[i].p[1] - bots[j].p[1]);
                    assert!(dist > 1.0, "agents {i} and {j} collided at tick {ticks}");
                }
            }
        }
    }

    /// RVO2's ORCA line for one neighbour (Agent.cc, computeNewVelocity, not yet colliding),
    /// in f64: the reference the reciprocal mapping onto `dodgy_2d` must reproduce. Returns
    /// (point, direction); valid velocities v satisfy det(direction, point − v) ≤ 0.
    fn rvo2_line(v: [f64; 2], r: f64, q: [f64; 2], vq: [f64; 2], rq: f64) -> [[f64; 2]; 2] {
        let rv = [v[0] - vq[0], v[1] - vq[1]];
        let dist_sq = q[0] * q[0] + q[1] * q[1];
        let cr = r + rq;
        let cr_sq = cr * cr;
        assert!(dist_sq > cr_sq);
        let tau = TIME_HORIZON;
        let w = [rv[0] - q[0] / tau, rv[1] - q[1] / tau];
        let w_len_sq = w[0] * w[0] + w[1] * w[1];
        let dot1 = w[0] * q[0] + w[1] * q[1];
        let (dir, u);
        if dot1 < 0.0 && dot1 * dot1 > cr_sq * w_len_sq {
            let wl = w_len_sq.sqrt();
            let unit = [w[0] / wl, w[1] / wl];
            dir = [unit[1], -unit[0]];
            u = [(cr / tau - wl) * unit[0], (cr / tau - wl) * unit[1]];
        } else {
            let leg = (dist_sq - cr_sq).sqrt();
            dir = if q[0] * w[1] - q[1] * w[0] > 0.0 {
                [
                    (q[0] * leg - q[1] * cr) / dist_sq,
                    (q[0] * cr + q[1] * leg) / dist_sq,
                ]
            } else {
                [
                    -(q[0] * leg + q[1] * cr) / dist_sq,
                    -(-q[0] * cr + q[1] * leg) / dist_sq,
                ]
            };
            let d2 = rv[0] * dir[0] + rv[1] * dir[1];
            u = [d2 * dir[0] - rv[0], d2 * dir[1] - rv[1]];
        }
        [[v[0] + 0.5 * u[0], v[1] + 0.5 * u[1]], dir]
    }

    /// RVO2's linear program for a single line (linearProgram2 → linearProgram1).
    fn rvo2_solve_one([pt, dir]: [[f64; 2]; 2], max_speed: f64, pref: [f64; 2]) -> [f64; 2] {
        let pl = pref[0].hypot(pref[1]);
        let res = if pl > max_speed {
            [pref[0] / pl * max_speed, pref[1] / pl * max_speed]
        } else {
            pref
        };
        if dir[0] * (pt[1] - res[1]) - dir[1] * (pt[0] - res[0]) <= 0.0 {
            return res;
        }
        let dot = pt[0] * dir[0] + pt[1] * dir[1];
        let disc = dot * dot + max_speed * max_speed - (pt[0] * pt[0] + pt[1] * pt[1]);
        assert!(disc >= 0.0);
        let t = (dir[0] * (pref[0] - pt[0]) + dir[1] * (pref[1] - pt[1]))
            .clamp(-dot - disc.sqrt(), -dot + disc.sqrt());
        [pt[0] + t * dir[0], pt[1] + t * dir[1]]
    }

    #[test]
    fn one_neighbour_velocity_matches_rvo2() {
        // `dodgy_2d` fed the plain velocities disagrees with RVO2 in about a third of these
        // cases (whenever the relative velocity is outside the velocity obstacle).
        let mut state = 0x1234_5678_u32;
        let mut rnd = |lo: f64, hi: f64| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            lo + (hi - lo) * f64::from(state >> 8) / f64::from(1u32 << 24)
        };
        let f = |a: [f32; 2]| [f64::from(a[0]), f64::from(a[1])];
        let mut checked = 0;
        while checked < 200 {
            let heading = rnd(-PI, PI);
            let speed = rnd(0.0, 1.0);
            let q = [rnd(-4.0, 4.0), rnd(-4.0, 4.0)];
            let rq = rnd(0.2, 0.6);
            if q[0].hypot(q[1]) < 0.5 + rq + AGENT_CLEARANCE + 0.01 {
                continue;
            }
            let mut o = Observation {
                ego: EgoState {
                    position: [0.0, 0.0],
                    velocity: [
                        (speed * heading.cos()) as f32,
                        (speed * heading.sin()) as f32,
                    ],
                    goal: [rnd(-6.0, 6.0) as f32, rnd(-6.0, 6.0) as f32],
                    heading: heading as f32,
                    radius: 0.5,
                    v_pref: 1.0,
                    initial_goal_distance: 1.0,
                },
                neighbor_count: 1,
                ..Observation::default()
            };
            o.neighbors[0] = Neighbor {
                id: 1,
                position: [q[0] as f32, q[1] as f32],
                velocity: [rnd(-1.0, 1.0) as f32, rnd(-1.0, 1.0) as f32],
                radius: rq as f32,
            };
            let n = &o.neighbors[0];
            let line = rvo2_line(
                f(o.ego.velocity),
                0.5,
                f(n.position),
                f(n.velocity),
                f64::from(n.radius) + AGENT_CLEARANCE,
            );
            let expected = rvo2_solve_one(line, 1.0, preferred_velocity(&o));
            let got = Orca::new(0).velocity(&o).unwrap().unwrap();
            let err = (got[0] - expected[0]).hypot(got[1] - expected[1]);
            assert!(err < 1e-5, "got {got:?}, RVO2 gives {expected:?} for {o:?}");
            checked += 1;
        }
    }

    #[test]
    fn the_random_branch_is_recognised_exactly() {
        let agent = |p: [f32; 2], v: [f32; 2]| Agent {
            position: Vec2::new(p[0], p[1]),
            velocity: Vec2::new(v[0], v[1]),
            radius: 0.5,
            avoidance_responsibility: 1.0,
        };
        let me = agent([0.0, 0.0], [1.0, 0.0]);
        // Overlapping, relative velocity (1, 0) = relative position (0.5, 0) / 0.5 s.
        assert!(reaches_random_branch(
            &me,
            &agent([0.5, 0.0], [0.0, 0.0]),
            0.5
        ));
        assert!(!reaches_random_branch(
            &me,
            &agent([0.5, 0.0], [0.1, 0.0]),
            0.5
        ));
        // Apart: never.
        assert!(!reaches_random_branch(
            &me,
            &agent([1.5, 0.0], [-2.0, 0.0]),
            1.0
        ));
        // Overflow: ∞ apart, ∞ radii, so ∞ > ∞ fails and the solver meets a zero reciprocal.
        let far = |x: f32| Agent {
            radius: 3e19,
            ..agent([x, 0.0], [0.0, 0.0])
        };
        assert!(reaches_random_branch(&far(-3e38), &far(3e38), 0.5));
    }

    #[test]
    fn inside_the_clearance_it_backs_away_deterministically() {
        // Neighbour 1.02 m to the left: not touching (1.0 m) but inside the 1.05 m the solver
        // keeps. RVO2's rule: separate within one tick, half each, i.e. v_y ≤ −(1.05 − 1.02)
        // / (2 · 0.1 s) = −0.15 m/s, so the robot veers right.
        let bots = [
            Bot::new([0.0, 0.0], [5.0, 0.0]),
            Bot::new([0.0, 1.02], [0.0, 6.0]),
        ];
        let o = observe(&bots, 0, None);
        let v = Orca::new(0).velocity(&o).unwrap().unwrap();
        assert!(v[1] <= -0.15 + 1e-4, "{v:?}");
        let d = Orca::new(0).decide(&o).unwrap();
        assert!(d.turn < 0.0 && d.speed > 0.0, "{d:?}");
        let again = Orca::new(0).decide(&o).unwrap();
        assert_eq!(
            (d.speed.to_bits(), d.turn.to_bits()),
            (again.speed.to_bits(), again.turn.to_bits())
        );
    }
}
