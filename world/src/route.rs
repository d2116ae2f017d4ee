//! Grid routes round static obstacles, and the subgoal a robot is shown along its route.
//!
//! The paper's observation gives each robot its goal and a 3 m occupancy crop, nothing more.
//! A goal behind a wall then points the policy at the wall: the learned policy stands still
//! in front of it (narrow map, seeds 0..9: SR 0.03, 97 % timeouts; models/train/README.md,
//! "a detour cost, and subgoals"). A navigation stack would put a global planner above the local policy; this is
//! that planner, kept in the world so that every policy (learned, ORCA, GA3C-CADRL) sees the
//! same observation when it is on, and off by default so the paper's setting stays the default.
//!
//! The route is a shortest 8-connected path on a 0.1 m grid of *clearance* (distance from a
//! cell centre to the nearest obstacle), through cells that keep [`ROUTE_CLEARANCE`] more than
//! the robot's radius. The subgoal is the farthest point of that path still in straight sight
//! of the robot, or the goal itself when the goal is in sight: in an open map the observation
//! is exactly the paper's.

use crate::geometry::{Shape, Vec2};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Clearance beyond the robot's radius a route keeps where it can: the reward's proximity
/// threshold (0.2 m), so a route does not lead through the band that eq. (6) penalises.
pub const ROUTE_CLEARANCE: f64 = 0.2;

/// Clearance beyond the radius the straight sight line to a subgoal keeps (never more than the
/// robot already has where it stands).
pub const SIGHT_CLEARANCE: f64 = 0.1;

/// Margin of the route grid round every obstacle, start and goal, metres.
const PAD_M: f64 = 3.0;

/// Largest route grid, in cells (2000 × 2000 at 0.1 m): beyond it the world shows the goal.
const MAX_CELLS: usize = 4_000_000;

const NONE: u32 = u32::MAX;

/// Clearance of every cell of a grid that covers the obstacles and the given points.
#[derive(Debug, Clone, PartialEq)]
pub struct ClearanceGrid {
    /// World position of the corner of cell (0, 0).
    pub origin: Vec2,
    pub resolution: f64,
    pub width: usize,
    pub height: usize,
    /// Row-major: distance from each cell centre to the nearest obstacle (negative inside).
    pub clearance: Vec<f32>,
}

impl ClearanceGrid {
    /// The grid over the bounding box of `shapes` and `points`, padded by 3 m; `None` without
    /// obstacles (nothing to route round) or when it would exceed 4 M cells.
    pub fn new(shapes: &[Shape], points: &[Vec2], resolution: f64) -> Option<Self> {
        let first = shapes.first()?;
        let (mut lo, mut hi) = first.bounds();
        for s in &shapes[1..] {
            let (a, b) = s.bounds();
            lo = lo.inf(&a);
            hi = hi.sup(&b);
        }
        for p in points {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let pad = Vec2::new(PAD_M, PAD_M);
        let origin = lo - pad;
        let span = hi + pad - origin;
        let width = (span.x / resolution).ceil() as usize + 1;
        let height = (span.y / resolution).ceil() as usize + 1;
        if width.saturating_mul(height) > MAX_CELLS {
            return None;
        }
        let mut clearance = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                let p = origin + Vec2::new(c as f64 + 0.5, r as f64 + 0.5) * resolution;
                let d = shapes
                    .iter()
                    .map(|s| s.signed_distance(p))
                    .fold(f64::INFINITY, f64::min);
                clearance.push(d as f32);
            }
        }
        Some(Self {
            origin,
            resolution,
            width,
            height,
            clearance,
        })
    }

    /// The cell holding `p`, if it is on the grid.
    pub fn cell(&self, p: Vec2) -> Option<usize> {
        let q = (p - self.origin) / self.resolution;
        let (c, r) = (q.x.floor(), q.y.floor());
        if c < 0.0 || r < 0.0 || c >= self.width as f64 || r >= self.height as f64 {
            return None;
        }
        Some(r as usize * self.width + c as usize)
    }

    /// The centre of cell `k`.
    pub fn centre(&self, k: usize) -> Vec2 {
        let (r, c) = (k / self.width, k % self.width);
        self.origin + Vec2::new(c as f64 + 0.5, r as f64 + 0.5) * self.resolution
    }

    /// Clearance at `p` (the cell's; off the grid: unbounded, the grid covers every obstacle).
    pub fn at(&self, p: Vec2) -> f64 {
        self.cell(p)
            .map_or(f64::INFINITY, |k| f64::from(self.clearance[k]))
    }

    /// Whether every point of the segment `a`–`b`, sampled every half cell, has clearance
    /// at least `need`.
    pub fn segment_clear(&self, a: Vec2, b: Vec2, need: f64) -> bool {
        let n = ((b - a).norm() / (0.5 * self.resolution)).ceil().max(1.0) as usize;
        (0..=n).all(|k| self.at(a + (b - a) * (k as f64 / n as f64)) >= need)
    }
}

/// One robot's route: from every reachable cell, the next cell towards the goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pub goal: Vec2,
    /// The radius the route was planned for.
    pub radius: f64,
    /// `next[k]`: the neighbour of cell k one step closer to the goal (`u32::MAX`: the goal
    /// cell, or k cannot reach the goal).
    next: Vec<u32>,
    /// Path length from each cell to the goal cell, metres (infinite: unreachable).
    cost: Vec<f32>,
}

impl Route {
    /// Dijkstra from the goal's cell over the cells with clearance of at least `radius +
    /// ROUTE_CLEARANCE`; `None` when the goal is off the grid or on a cell that tight.
    pub fn plan(grid: &ClearanceGrid, goal: Vec2, radius: f64) -> Option<Self> {
        let need = (radius + ROUTE_CLEARANCE) as f32;
        let g = grid.cell(goal)?;
        if grid.clearance[g] < need {
            return None;
        }
        let n = grid.width * grid.height;
        let (mut next, mut cost) = (vec![NONE; n], vec![f32::INFINITY; n]);
        let mut heap = BinaryHeap::new();
        cost[g] = 0.0;
        heap.push((Reverse(0u64), g));
        let (w, h) = (grid.width as i64, grid.height as i64);
        let res = grid.resolution as f32;
        while let Some((Reverse(key), k)) = heap.pop() {
            let d = f32::from_bits(key as u32);
            if d > cost[k] {
                continue;
            }
            let (r, c) = ((k / grid.width) as i64, (k % grid.width) as i64);
            for (dr, dc) in [
                (-1, -1),
                (-1, 0),
                (-1, 1),
                (0, -1),
                (0, 1),
                (1, -1),
                (1, 0),
                (1, 1),
            ] {
                let (nr, nc) = (r + dr, c + dc);
                if nr < 0 || nc < 0 || nr >= h || nc >= w {
                    continue;
                }
                let m = (nr * w + nc) as usize;
                if grid.clearance[m] < need {
                    continue;
                }
                let step = if dr != 0 && dc != 0 {
                    res * std::f32::consts::SQRT_2
                } else {
                    res
                };
                let nd = d + step;
                if nd < cost[m] {
                    cost[m] = nd;
                    next[m] = k as u32;
                    // Non-negative f32s order as their bit patterns do.
                    heap.push((Reverse(u64::from(nd.to_bits())), m));
                }
            }
        }
        Some(Self {
            goal,
            radius,
            next,
            cost,
        })
    }

    /// Path length from `p`'s cell to the goal, metres (infinite: unreachable or off the grid).
    pub fn cost_at(&self, grid: &ClearanceGrid, p: Vec2) -> f64 {
        grid.cell(p)
            .map_or(f64::INFINITY, |k| f64::from(self.cost[k]))
    }

    /// What the robot at `p` is shown as its goal: the goal itself when it is in sight (the
    /// straight segment keeps `radius + SIGHT_CLEARANCE`, or the clearance the robot has at
    /// `p` if that is less), else the farthest point of the route in sight. A robot on a cell
    /// the route does not reach starts from the best reachable cell within 0.3 m; failing
    /// that it is shown the goal.
    pub fn subgoal(&self, grid: &ClearanceGrid, p: Vec2) -> Vec2 {
        let need = (self.radius + SIGHT_CLEARANCE).min(grid.at(p));
        if grid.segment_clear(p, self.goal, need) {
            return self.goal;
        }
        let Some(start) = self.entry(grid, p) else {
            return self.goal;
        };
        let mut seen = grid.centre(start);
        let mut k = start;
        // The path is at most one cell per step; the step limit only guards a corrupt table.
        for _ in 0..self.next.len() {
            let nk = self.next[k];
            if nk == NONE {
                // Every cell of the route is in sight, the goal's own included.
                return self.goal;
            }
            k = nk as usize;
            let q = grid.centre(k);
            if !grid.segment_clear(p, q, need) {
                break;
            }
            seen = q;
        }
        seen
    }

    /// The cell the robot at `p` joins its route at: its own if reachable, else the reachable
    /// cell within 3 cells with the least cost to the goal.
    fn entry(&self, grid: &ClearanceGrid, p: Vec2) -> Option<usize> {
        let k = grid.cell(p)?;
        if self.cost[k].is_finite() {
            return Some(k);
        }
        let (r, c) = ((k / grid.width) as i64, (k % grid.width) as i64);
        let mut best: Option<(f32, usize)> = None;
        for dr in -3..=3_i64 {
            for dc in -3..=3_i64 {
                let (nr, nc) = (r + dr, c + dc);
                if nr < 0 || nc < 0 || nr >= grid.height as i64 || nc >= grid.width as i64 {
                    continue;
                }
                let m = (nr * grid.width as i64 + nc) as usize;
                if self.cost[m].is_finite() && best.is_none_or(|(b, _)| self.cost[m] < b) {
                    best = Some((self.cost[m], m));
                }
            }
        }
        best.map(|(_, m)| m)
    }
}

/// Every robot's route in one map, planned once per episode (the obstacles are static).
#[derive(Debug, Clone, PartialEq)]
pub struct Routes {
    pub grid: ClearanceGrid,
    /// Per robot; `None` where its goal is off the grid or too tight to route to.
    pub routes: Vec<Option<Route>>,
}

impl Routes {
    /// Routes for robots with these `(goal, radius)`, round `shapes`; `None` without obstacles.
    pub fn plan(shapes: &[Shape], starts: &[Vec2], goals: &[(Vec2, f64)]) -> Option<Self> {
        let mut points = starts.to_vec();
        points.extend(goals.iter().map(|g| g.0));
        let grid = ClearanceGrid::new(shapes, &points, murmur_protocol::MAP_RESOLUTION)?;
        let routes = goals
            .iter()
            .map(|&(goal, radius)| Route::plan(&grid, goal, radius))
            .collect();
        Some(Self { grid, routes })
    }

    /// Robot `i`'s subgoal from `p` (its goal when it has no route).
    pub fn subgoal(&self, i: usize, p: Vec2, goal: Vec2) -> Vec2 {
        match self.routes.get(i) {
            Some(Some(r)) => r.subgoal(&self.grid, p),
            _ => goal,
        }
    }

    /// Robot `i`'s distance to its goal along its route: straight to its subgoal, then the
    /// route's length from there (straight to the goal while the goal is in sight, or without
    /// a route). It is what progress means once the robot is shown subgoals: straight-line
    /// progress would pay a robot for walking into the wall the subgoal leads it round.
    pub fn distance(&self, i: usize, p: Vec2, goal: Vec2) -> f64 {
        match self.routes.get(i) {
            Some(Some(r)) => {
                let s = r.subgoal(&self.grid, p);
                if s == goal {
                    (goal - p).norm()
                } else {
                    (s - p).norm() + r.cost_at(&self.grid, s)
                }
            }
            _ => (goal - p).norm(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The narrow map's wall: x = 0, 0.4 m thick, from y = ±0.8 to ±10 (a 1.6 m gap).
    fn wall_with_gap() -> Vec<Shape> {
        let narrow = crate::scenario::builtin("narrow", &Default::default()).unwrap();
        assert!(narrow.params_line().contains("gap_m=1.6"));
        narrow.obstacles
    }

    fn plan(shapes: &[Shape], start: Vec2, goal: Vec2) -> Routes {
        Routes::plan(shapes, &[start], &[(goal, 0.5)]).unwrap()
    }

    #[test]
    fn clearance_is_the_distance_to_the_nearest_obstacle() {
        let g = ClearanceGrid::new(&wall_with_gap(), &[Vec2::new(-3.0, 0.0)], 0.1).unwrap();
        // Cell centre (0.05, 0.05) in the gap: 0.75 m below the upper wall's end at y = 0.8.
        assert!((g.at(Vec2::new(0.01, 0.01)) - 0.75).abs() < 1e-6);
        // Cell centre (-1.05, 3.05): 0.85 m left of the wall's face at x = -0.2.
        assert!((g.at(Vec2::new(-1.01, 3.01)) - 0.85).abs() < 1e-6);
        assert!(g.at(Vec2::new(0.0, 3.0)) < 0.0);
        assert_eq!(g.at(Vec2::new(1e4, 0.0)), f64::INFINITY);
        assert!(ClearanceGrid::new(&[], &[Vec2::zeros()], 0.1).is_none());
    }

    #[test]
    fn an_open_goal_is_shown_as_it_is() {
        let shapes = wall_with_gap();
        let (start, goal) = (Vec2::new(-3.0, 0.2), Vec2::new(3.0, -0.1));
        let r = plan(&shapes, start, goal);
        assert_eq!(r.subgoal(0, start, goal), goal);
        // Beside the wall, with the goal on the same side.
        let same_side = Vec2::new(-3.0, 6.0);
        let r = plan(&shapes, start, same_side);
        assert_eq!(r.subgoal(0, Vec2::new(-2.0, 2.0), same_side), same_side);
    }

    #[test]
    fn a_goal_behind_the_wall_is_shown_through_the_gap() {
        let shapes = wall_with_gap();
        let (start, goal) = (Vec2::new(-2.0, 5.0), Vec2::new(2.0, 5.0));
        let r = plan(&shapes, start, goal);
        let s = r.subgoal(0, start, goal);
        // The farthest route point in sight lies where the route rounds the wall's end at
        // (-0.2, 0.8), on the near side of the gap.
        assert!(s.y < 0.8 && s.y > -0.8, "{s:?}");
        assert!(s.x > -1.0 && s.x < 1.0, "{s:?}");
        assert!(r.grid.segment_clear(start, s, 0.6));
        // The route's length: down to the gap and back up, at least 2 * hypot(2, 5) = 10.8 m,
        // and an 8-connected path is at most 8 % longer.
        let cost = r.routes[0].as_ref().unwrap().cost_at(&r.grid, start);
        assert!(cost > 10.7 && cost < 12.5, "{cost}");
        // Once through the gap, the goal is in sight again.
        assert_eq!(r.subgoal(0, Vec2::new(1.0, 0.5), goal), goal);
    }

    #[test]
    fn the_route_distance_is_straight_in_sight_and_round_the_wall_behind_it() {
        let shapes = wall_with_gap();
        let (start, goal) = (Vec2::new(-2.0, 5.0), Vec2::new(2.0, 5.0));
        let r = plan(&shapes, start, goal);
        // Behind the wall: at least the two straight legs through the gap, 2 * hypot(2, 5) =
        // 10.8 m, plus what keeping 0.7 m off the wall's ends and the grid's steps add.
        let d = r.distance(0, start, goal);
        assert!(d > 10.7 && d < 12.5, "{d}");
        // In sight: the straight distance, exactly.
        let p = Vec2::new(1.0, 1.0);
        assert_eq!(r.distance(0, p, goal), (goal - p).norm());
        // A step along the way through the gap brings it closer; a step into the wall does not.
        let toward_gap = Vec2::new(-1.9, 4.8);
        let into_wall = Vec2::new(-1.9, 5.0);
        assert!(r.distance(0, toward_gap, goal) < d - 0.1);
        assert!(r.distance(0, into_wall, goal) > d - 0.05);
    }

    #[test]
    fn a_walled_in_goal_leaves_the_goal_shown() {
        // A goal inside a closed box: no route, so the robot is shown its goal.
        let wall = |center: [f64; 2], size: [f64; 2]| Shape::Rect { center, size };
        let boxed = vec![
            wall([5.0, 6.5], [4.0, 0.4]),
            wall([5.0, 3.5], [4.0, 0.4]),
            wall([3.5, 5.0], [0.4, 4.0]),
            wall([6.5, 5.0], [0.4, 4.0]),
        ];
        let goal = Vec2::new(5.0, 5.0);
        let r = Routes::plan(&boxed, &[Vec2::zeros()], &[(goal, 0.5)]).unwrap();
        assert!(
            r.routes[0]
                .as_ref()
                .unwrap()
                .cost_at(&r.grid, Vec2::zeros())
                .is_infinite()
        );
        assert_eq!(r.subgoal(0, Vec2::zeros(), goal), goal);
        // A goal on top of an obstacle has no route at all.
        let r = Routes::plan(&boxed, &[Vec2::zeros()], &[(Vec2::new(5.0, 6.5), 0.5)]).unwrap();
        assert!(r.routes[0].is_none());
    }

    #[test]
    fn following_the_subgoals_gets_through_the_gap() {
        // Step 0.1 m at a time towards whatever is shown: the robot reaches the goal without
        // its centre ever coming within its radius of the wall.
        let shapes = wall_with_gap();
        let (mut p, goal) = (Vec2::new(-2.5, 4.0), Vec2::new(2.5, -3.0));
        let r = plan(&shapes, p, goal);
        let mut steps = 0;
        while (goal - p).norm() > 0.1 && steps < 500 {
            let s = r.subgoal(0, p, goal);
            let d = s - p;
            p += d * (0.1 / d.norm()).min(1.0);
            assert!(r.grid.at(p) > 0.5, "at {p:?} after {steps} steps");
            steps += 1;
        }
        assert!((goal - p).norm() <= 0.1, "stuck at {p:?}");
        assert!(steps < 150, "{steps} steps");
    }
}
