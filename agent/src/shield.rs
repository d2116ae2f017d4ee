//! A one-step collision shield over the 27 discrete actions, from the observation alone.
//!
//! Why it exists: the shipped learned policy loses about one agent pair in five 32-agent
//! circles, and 8 of the 11 collisions on seeds 100..149 are two ring neighbours that touch
//! 17–23 ticks after the start, both driving inward at speed (models/train/README.md, "who collides
//! on circle 32"). Ring neighbours start 0.37 m apart and their straight paths to the centre converge, so
//! the gap closes by a few centimetres per tick: one step ahead is enough to see it coming, and
//! the policy's own second choice is almost always a safe one. PPO did not unlearn it in
//! five runs without losing another row.
//!
//! The rule, per active agent and tick: predict where each action puts the agent after one
//! tick ([`murmur_protocol::unicycle`], the motion the world applies); an action is *safe* when
//! that point keeps more than `margin` metres of clearance from every observed neighbour, both
//! where the neighbour is and where it will be if it keeps its observed velocity (a neighbour
//! that stops and one that goes on are both covered; an arrived or collided neighbour has zero
//! velocity, so against those the check is exact). The policy's best action is kept when it is
//! safe; otherwise its best-scored safe action; when none is safe, the action that keeps the
//! most clearance. Static obstacles count too ([`wall_clearance`], from the occupancy crop):
//! a greedy policy failed the obstacle maps by standing still, but a policy that
//! draws its move (`learned-sampled`, or a model that imitated `teacher-cw`'s distribution)
//! drives into walls (a student of `teacher-cw` on intersection, seeds 100..149,
//! CR 0.30 with a shield blind to walls).
//!
//! This is a deviation from the paper, which acts on the policy's argmax alone; the model
//! card says so, and `learned-unshielded` runs the same model without it.

use crate::policy::{CommPlan, Decision, Policy, PolicyError, Reply};
use murmur_protocol::{ACTIONS, DT, MAP_CELLS, MAP_RESOLUTION, Observation, PolicyKind, unicycle};

/// The shield's choice for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shielded {
    /// Index into [`ACTIONS`] of the action to take.
    pub index: usize,
    /// Whether it differs from the policy's own best action.
    pub overrode: bool,
}

/// Clearance of action `index` for the agent of `obs`: the least of [`wall_clearance`] and,
/// over observed neighbours, the distance from the agent's position after the action to the
/// neighbour's position now and to its position one tick on at its observed velocity, minus the
/// two radii. Metres; +∞ with no neighbours and an empty crop.
pub fn clearance(obs: &Observation, index: usize) -> f64 {
    clearance_within(obs, &Walls::of(obs), index)
}

/// [`clearance`] against walls already collected from the crop.
fn clearance_within(obs: &Observation, walls: &Walls, index: usize) -> f64 {
    let q = after(obs, index);
    agent_clearance(obs, q).min(walls.clearance(obs, q))
}

/// Where action `index` puts the agent one tick on (world frame).
fn after(obs: &Observation, index: usize) -> [f64; 2] {
    let e = &obs.ego;
    let a = &ACTIONS[index];
    let speed = a.speed_factor * f64::from(e.v_pref);
    let p = [f64::from(e.position[0]), f64::from(e.position[1])];
    unicycle(p, f64::from(e.heading), speed, a.turn, DT).0
}

/// Clearance of action `index` from the static obstacles the crop shows: the distance from the
/// agent's position after the action, in this tick's robot frame, to the nearest occupied
/// cell's square, minus the radius. Metres; +∞ when the crop is empty. The crop is accurate to
/// about a cell (orca::OBSTACLE_CLEARANCE says why), so a margin below 0.1 m can still graze.
pub fn wall_clearance(obs: &Observation, index: usize) -> f64 {
    Walls::of(obs).clearance(obs, after(obs, index))
}

/// The occupied cells of a crop as (row, column), collected once per decision: a fallback
/// checks all 27 actions, and scanning the 900 cells for each cost 24 300 cell visits a tick.
/// Crowd scenarios have an empty crop, and an empty `Vec` does not allocate.
struct Walls {
    cells: Vec<(u16, u16)>,
}

impl Walls {
    fn of(obs: &Observation) -> Self {
        let cells = obs
            .occupancy
            .iter()
            .enumerate()
            .filter(|&(_, &cell)| cell != 0)
            .map(|(i, _)| ((i / MAP_CELLS) as u16, (i % MAP_CELLS) as u16))
            .collect();
        Walls { cells }
    }

    /// Gap from the agent's disk at `q` (world frame) to the nearest occupied cell's square.
    fn clearance(&self, obs: &Observation, q: [f64; 2]) -> f64 {
        if self.cells.is_empty() {
            return f64::INFINITY;
        }
        let e = &obs.ego;
        let d = [
            q[0] - f64::from(e.position[0]),
            q[1] - f64::from(e.position[1]),
        ];
        let (s, c) = f64::from(e.heading).sin_cos();
        // Robot frame (x ahead, y to the left), in cells from the crop's centre corner.
        let x = (d[0] * c + d[1] * s) / MAP_RESOLUTION + (MAP_CELLS / 2) as f64;
        let y = (-d[0] * s + d[1] * c) / MAP_RESOLUTION + (MAP_CELLS / 2) as f64;
        let gap = |v: f64, lo: f64| (lo - v).max(v - (lo + 1.0)).max(0.0);
        let best = self
            .cells
            .iter()
            .map(|&(row, col)| gap(x, f64::from(col)).hypot(gap(y, f64::from(row))))
            .fold(f64::INFINITY, f64::min);
        best * MAP_RESOLUTION - f64::from(e.radius)
    }
}

/// The least gap between the agent at `q` and the observed neighbours (see [`clearance`]).
fn agent_clearance(obs: &Observation, q: [f64; 2]) -> f64 {
    let e = &obs.ego;
    let count = (obs.neighbor_count as usize).min(obs.neighbors.len());
    obs.neighbors[..count]
        .iter()
        .map(|n| {
            let now = [f64::from(n.position[0]), f64::from(n.position[1])];
            let next = [
                now[0] + f64::from(n.velocity[0]) * DT,
                now[1] + f64::from(n.velocity[1]) * DT,
            ];
            let gap = |c: [f64; 2]| (q[0] - c[0]).hypot(q[1] - c[1]);
            gap(now).min(gap(next)) - f64::from(e.radius) - f64::from(n.radius)
        })
        .fold(f64::INFINITY, f64::min)
}

/// The action to take given the policy's `scores` (one per action, higher is better; ties go
/// to the lower index, as [`crate::policy::argmax`]) and the clearance `margin`, metres.
pub fn choose(obs: &Observation, scores: &[f32; ACTIONS.len()], margin: f64) -> Shielded {
    choose_from(obs, scores, crate::policy::argmax(scores), margin)
}

/// The shield applied to a `proposed` action that need not be the argmax: a sampled one, as in
/// training, where the shield is part of what the policy acts on (`murmur-py`'s `BatchEnv`
/// with a shield margin). `proposed` is kept if safe; otherwise as [`choose`]. `overrode` says
/// whether the result differs from `proposed`.
pub fn choose_from(
    obs: &Observation,
    scores: &[f32; ACTIONS.len()],
    proposed: usize,
    margin: f64,
) -> Shielded {
    let walls = Walls::of(obs);
    if clearance_within(obs, &walls, proposed) > margin {
        return Shielded {
            index: proposed,
            overrode: false,
        };
    }
    let clear: Vec<f64> = (0..ACTIONS.len())
        .map(|k| clearance_within(obs, &walls, k))
        .collect();
    let index = if clear.iter().any(|&c| c > margin) {
        // The policy's own argmax over the safe actions only (same tie rule).
        let mut safe = *scores;
        for (s, &c) in safe.iter_mut().zip(&clear) {
            if c <= margin {
                *s = f32::NEG_INFINITY;
            }
        }
        crate::policy::argmax(&safe)
    } else {
        (0..ACTIONS.len()).fold(0, |j, k| if clear[k] > clear[j] { k } else { j })
    };
    Shielded {
        index,
        overrode: index != proposed,
    }
}

/// The margin [`ShieldedPolicy`] gives a baseline: the one the shipped learned model is
/// deployed with (its card), so `orca-shielded` and `learned` stand behind the same shield.
pub const BASELINE_MARGIN: f64 = 0.05;

/// Any policy behind the shield (`murmur eval --policy orca-shielded`, ...), so that the tables
/// show what the shield buys each policy, not only the learned one (issue 33, item 6).
///
/// The policy's own command is kept when the point it reaches in one tick keeps more than
/// `margin` of clearance (the same test as for an action, [`clearance`]); a continuous command
/// (ORCA's) is not snapped to the 27 actions unless it is unsafe. Otherwise the shield picks
/// among the 27 actions as [`choose`] does, scoring each by how close its one-tick end point is
/// to the command's, so the replacement is the safe action nearest to what the policy wanted.
pub struct ShieldedPolicy {
    inner: Box<dyn Policy + Send>,
    margin: f64,
}

impl ShieldedPolicy {
    pub fn new(inner: Box<dyn Policy + Send>, margin: f64) -> Self {
        Self { inner, margin }
    }
}

impl Policy for ShieldedPolicy {
    fn kind(&self) -> PolicyKind {
        self.inner.kind()
    }

    fn plan(&mut self, obs: &Observation) -> Result<CommPlan, PolicyError> {
        self.inner.plan(obs)
    }

    fn act(&mut self, obs: &Observation, replies: &[Reply]) -> Result<Decision, PolicyError> {
        let d = self.inner.act(obs, replies)?;
        Ok(shield_decision(obs, d, self.margin))
    }
}

/// [`ShieldedPolicy`]'s rule on one decision.
pub fn shield_decision(obs: &Observation, mut d: Decision, margin: f64) -> Decision {
    let e = &obs.ego;
    let p = [f64::from(e.position[0]), f64::from(e.position[1])];
    let speed = d.speed.clamp(0.0, f64::from(e.v_pref));
    let wanted = unicycle(p, f64::from(e.heading), speed, d.turn, DT).0;
    let walls = Walls::of(obs);
    if agent_clearance(obs, wanted).min(walls.clearance(obs, wanted)) > margin {
        return d;
    }
    let mut scores = [0f32; ACTIONS.len()];
    for (k, s) in scores.iter_mut().enumerate() {
        let q = after(obs, k);
        *s = -((q[0] - wanted[0]).hypot(q[1] - wanted[1]) as f32);
    }
    let pick = choose(obs, &scores, margin);
    let a = &ACTIONS[pick.index];
    d.speed = a.speed_factor * f64::from(e.v_pref);
    d.turn = a.turn;
    d.action_index = Some(pick.index as u8);
    d.shield_overrode = true;
    d
}

/// Why a margin cannot be used, or `None`: it is metres of clearance, so finite, at least 0
/// and below 1 m (a margin of a robot's diameter would forbid ordinary passing).
pub fn margin_error(margin: f64) -> Option<String> {
    if margin.is_finite() && (0.0..1.0).contains(&margin) {
        None
    } else {
        Some(format!(
            "shield margin = {margin}: must be a finite number of metres in [0, 1)"
        ))
    }
}

/// An agent at the origin facing +x, heading for a goal 10 m ahead at 1 m/s preferred speed,
/// radius 0.5, with `neighbors` (position, velocity) of radius 0.5 (tests here and in
/// [`crate::learned`]).
#[cfg(test)]
pub(crate) fn facing_x(neighbors: &[([f32; 2], [f32; 2])]) -> Observation {
    use murmur_protocol::{EgoState, Neighbor};
    let ego = EgoState {
        position: [0.0, 0.0],
        velocity: [1.0, 0.0],
        goal: [10.0, 0.0],
        heading: 0.0,
        radius: 0.5,
        v_pref: 1.0,
        initial_goal_distance: 10.0,
    };
    let rows: Vec<Neighbor> = neighbors
        .iter()
        .enumerate()
        .map(|(k, &(position, velocity))| Neighbor {
            id: k as u32 + 1,
            position,
            velocity,
            radius: 0.5,
        })
        .collect();
    Observation::of(0, ego, &rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shielded_policy_keeps_a_safe_command_and_replaces_an_unsafe_one() {
        let straight = |speed| Decision {
            speed,
            turn: 0.0,
            action_index: None,
            requests_sent: 0,
            neighbors_observed: 1,
            shield_overrode: false,
            nonfinite_outputs: false,
        };
        // A neighbour standing 2.1 m ahead: full speed ends 1.0 m from its disk: kept.
        let obs = facing_x(&[([2.1, 0.0], [0.0, 0.0])]);
        assert_eq!(shield_decision(&obs, straight(1.0), 0.05), straight(1.0));
        // 1.12 m ahead: full speed ends 0.02 m from its disk, under the margin; stopping keeps
        // 0.12 m, so a safe action exists.
        let obs = facing_x(&[([1.12, 0.0], [0.0, 0.0])]);
        let d = shield_decision(&obs, straight(1.0), 0.05);
        assert!(d.shield_overrode);
        let k = d.action_index.expect("an action") as usize;
        assert!(clearance(&obs, k) > 0.05, "the replacement is safe");
        assert_eq!(d.speed, ACTIONS[k].speed_factor * 1.0);
        assert_eq!((d.requests_sent, d.neighbors_observed), (0, 1));
    }

    /// Action indices: 9 · speed index + turn index (turn index 4 is straight on).
    const STOP: usize = 4;
    const HALF_STRAIGHT: usize = 13;
    const FULL_STRAIGHT: usize = 22;

    fn obs(neighbors: &[([f32; 2], [f32; 2])]) -> Observation {
        facing_x(neighbors)
    }

    fn scores_favouring(k: usize) -> [f32; 27] {
        let mut s = [0.0; 27];
        s[k] = 1.0;
        s
    }

    #[test]
    fn clearance_is_the_gap_after_the_step_to_the_nearer_of_now_and_next() {
        // A static neighbour 1.5 m ahead: full speed straight on ends 0.1 m closer.
        let o = obs(&[([1.5, 0.0], [0.0, 0.0])]);
        assert!((clearance(&o, FULL_STRAIGHT) - 0.4).abs() < 1e-12);
        assert!((clearance(&o, HALF_STRAIGHT) - 0.45).abs() < 1e-12);
        assert!((clearance(&o, STOP) - 0.5).abs() < 1e-12);
        // Coming toward us at 1 m/s: its next position counts (1.4 m away, minus our 0.1 m).
        let o = obs(&[([1.5, 0.0], [-1.0, 0.0])]);
        assert!((clearance(&o, FULL_STRAIGHT) - 0.3).abs() < 1e-6);
        // Going away: its current position is the nearer one.
        let o = obs(&[([1.5, 0.0], [1.0, 0.0])]);
        assert!((clearance(&o, FULL_STRAIGHT) - 0.4).abs() < 1e-6);
    }

    #[test]
    fn walls_in_the_crop_count_from_where_the_step_ends() {
        let mut o = obs(&[]);
        // A wall cell 0.7-0.8 m ahead (col 22), on the centre row below the axis (row 14):
        // its near face is 0.7 m ahead of the centre, touching the axis.
        o.occupancy[14 * MAP_CELLS + 22] = 1;
        let c = wall_clearance(&o, FULL_STRAIGHT);
        // Full speed for one tick moves 0.1 m: 0.7 - 0.1 - radius 0.5 = 0.1.
        assert!((c - 0.1).abs() < 1e-9, "{c}");
        assert!((wall_clearance(&o, STOP) - 0.2).abs() < 1e-9);
        assert_eq!(clearance(&o, FULL_STRAIGHT), c);
        // Heading +y, the same cell is to the right of the robot: the world move is along +y,
        // which in the robot frame is straight ahead again, so the clearance is the same.
        o.ego.heading = std::f32::consts::FRAC_PI_2;
        assert!((wall_clearance(&o, FULL_STRAIGHT) - 0.1).abs() < 1e-6);
        // The wall is unsafe at margin 0.15 straight on, so the shield takes the best safe
        // alternative; an empty crop is clear.
        assert_ne!(
            choose(&o, &scores_favouring(FULL_STRAIGHT), 0.15).index,
            FULL_STRAIGHT
        );
        assert_eq!(wall_clearance(&obs(&[]), FULL_STRAIGHT), f64::INFINITY);
    }

    #[test]
    fn without_neighbours_everything_is_clear() {
        let o = obs(&[]);
        assert_eq!(clearance(&o, FULL_STRAIGHT), f64::INFINITY);
        let c = choose(&o, &scores_favouring(FULL_STRAIGHT), 0.05);
        assert_eq!((c.index, c.overrode), (FULL_STRAIGHT, false));
    }

    #[test]
    fn slots_past_neighbor_count_are_ignored() {
        let mut o = obs(&[([1.05, 0.0], [0.0, 0.0])]);
        o.neighbor_count = 0;
        assert_eq!(clearance(&o, FULL_STRAIGHT), f64::INFINITY);
    }

    #[test]
    fn a_safe_best_action_is_kept() {
        let o = obs(&[([1.5, 0.0], [0.0, 0.0])]);
        let c = choose(&o, &scores_favouring(FULL_STRAIGHT), 0.05);
        assert_eq!((c.index, c.overrode), (FULL_STRAIGHT, false));
    }

    #[test]
    fn an_unsafe_best_action_gives_way_to_the_best_scored_safe_one() {
        // Neighbour 1.12 m ahead: full speed straight leaves 0.02 m, half speed 0.07 m.
        let o = obs(&[([1.12, 0.0], [0.0, 0.0])]);
        let mut s = scores_favouring(FULL_STRAIGHT);
        s[HALF_STRAIGHT] = 0.5;
        let c = choose(&o, &s, 0.05);
        assert_eq!((c.index, c.overrode), (HALF_STRAIGHT, true));
        // With no margin the 0.02 m is enough.
        let c = choose(&o, &s, 0.0);
        assert_eq!((c.index, c.overrode), (FULL_STRAIGHT, false));
    }

    #[test]
    fn a_safe_proposed_action_is_kept_even_when_it_is_not_the_best_scored() {
        // Training samples its actions: a safe sample stands, whatever the scores say.
        let o = obs(&[([1.12, 0.0], [0.0, 0.0])]);
        let mut s = scores_favouring(FULL_STRAIGHT);
        s[HALF_STRAIGHT] = 0.5;
        let c = choose_from(&o, &s, STOP, 0.05);
        assert_eq!((c.index, c.overrode), (STOP, false));
        // An unsafe sample (the best-scored action here) gives way as in `choose`, and the
        // override is counted against the sample.
        let c = choose_from(&o, &s, FULL_STRAIGHT, 0.05);
        assert_eq!((c.index, c.overrode), (HALF_STRAIGHT, true));
        // The best-scored safe action may be the argmax itself once the unsafe sample is out.
        let o = obs(&[([1.5, 0.0], [0.0, 0.0]), ([0.0, 1.05], [0.0, 0.0])]);
        let left = (0..27)
            .find(|&k| clearance(&o, k) <= 0.05)
            .expect("a turn toward the side neighbour");
        let c = choose_from(&o, &scores_favouring(FULL_STRAIGHT), left, 0.05);
        assert_eq!((c.index, c.overrode), (FULL_STRAIGHT, true));
    }

    #[test]
    fn with_nothing_safe_it_keeps_the_most_clearance() {
        // Boxed in at 1.02 m on both sides along x, the nearest coming closer: every action
        // leaves less than the margin, and reversing is not an action, so standing still (or
        // the turn of least approach) keeps the most.
        let o = obs(&[([1.02, 0.0], [-0.1, 0.0]), ([-1.02, 0.0], [0.1, 0.0])]);
        let c = choose(&o, &scores_favouring(FULL_STRAIGHT), 0.05);
        let best = (0..27).map(|k| clearance(&o, k)).fold(f64::MIN, f64::max);
        assert!(c.overrode);
        assert_eq!(clearance(&o, c.index), best);
        assert!(best < 0.05);
    }

    #[test]
    fn ties_among_safe_actions_go_to_the_lower_index() {
        let o = obs(&[([1.12, 0.0], [0.0, 0.0])]);
        let mut s = [0.0f32; 27];
        s[FULL_STRAIGHT] = 1.0;
        // Every other action scores 0: the first safe one (index 0, stop turning right) wins.
        let c = choose(&o, &s, 0.05);
        assert_eq!((c.index, c.overrode), (0, true));
    }

    #[test]
    fn margins_outside_zero_to_one_metre_are_refused() {
        assert_eq!(margin_error(0.0), None);
        assert_eq!(margin_error(0.05), None);
        for bad in [-0.01, 1.0, f64::NAN, f64::INFINITY] {
            let e = margin_error(bad).expect("refused");
            assert!(e.starts_with("shield margin = "), "{e}");
        }
    }
}
