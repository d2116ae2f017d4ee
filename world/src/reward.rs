//! The training reward of the paper's eq. (6), one agent, one tick.

/// Weights of eq. (6).
pub const R_GOAL: f64 = 0.75;
pub const R_PROGRESS: f64 = 0.25;
pub const R_COLLISION: f64 = -0.5;
pub const PROXIMITY_THRESHOLD: f64 = 0.2;
pub const R_ACTION: f64 = -0.005;
pub const R_COMM: f64 = -0.0005;

/// What the reward of one tick depends on.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardInput {
    pub arrived: bool,
    pub collided: bool,
    pub goal_distance_before: f64,
    pub goal_distance_after: f64,
    pub initial_goal_distance: f64,
    /// Heading change applied this tick, radians.
    pub turn: f64,
    /// Messages requested this tick.
    pub requests: u32,
    /// Distance from the disk's edge to the nearest static obstacle, metres.
    pub obstacle_clearance: f64,
    /// Distance the agent moved this tick, metres (what the path length grows by).
    pub moved: f64,
}

/// Each term of eq. (6) and their combination, kept apart so that training can log them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    pub goal: f64,
    pub progress: f64,
    pub collision: f64,
    pub proximity: f64,
    pub action: f64,
    pub comm: f64,
    /// murmur's detour cost (0 at eq. (6)'s weights); see [`RewardWeights::detour`].
    pub detour: f64,
    pub total: f64,
}

/// Weights murmur may set apart from eq. (6), for training only.
///
/// `action` scales r_a, the turning cost. The shipped policy zig-zags in crowds: on a 50-agent
/// circle 73 % of its moving ticks turn and 36 % of its ticks reverse the previous turn, and
/// smoothing its paths over 11 ticks takes the path ratio from 1.44 to 1.32 (models/train/README.md,
/// "where the path length goes"). At eq. (6)'s weight a π/12 turn costs a fifth of a full-speed
/// tick's progress, which imitation's zig-zag never had to pay for.
///
/// `proximity` scales r_prox. The paper's `-0.1 - d_obs` per tick within 0.2 m of an obstacle
/// is fine where agents rarely pass that close, but murmur's narrow and intersection maps keep
/// even the teacher 16-85 ticks that close: a success there is worth -2.8 to -17, a collision
/// -0.5, and PPO learned to collide (models/train/README.md, "what PPO did to `rl3`").
///
/// `collision` scales r_coll. With γ 0.99 an agent that arrives 70 ticks sooner gains about
/// as much as a collision costs at the paper's -0.5, and every early PPO fork that
/// moved the warm start traded collisions for earlier arrivals; a larger weight makes PPO pay
/// for its shorter paths with something other than collisions.
///
/// `detour` weighs a term eq. (6) does not have: `-detour · r_p · (moved − progress) / d0`, the
/// part of this tick's move that did not bring the agent closer to its goal, in r_p's units.
/// Over a finished episode it sums to `-detour · 0.25 · (path ratio − 1)`, so it prices the
/// metric the target is written in. Eq. (6) prices only time (through γ), and in a
/// crowded circle the wide way round the centre is the faster one: every PPO fork before this term
/// kept circle 32 / 50 at path ratio 1.33-1.42 (models/train/README.md). Waiting costs
/// nothing here; γ and the timeout still make it cost time.
///
/// `comm` scales r_c, the cost per requested message. At eq. (6)'s -0.0005 a request costs a
/// quarter of a full-speed tick's progress on a 10 m run (+0.002), so four requests a tick cost
/// as much as the tick earns: every PPO fork that reopened the links (models/train/README.md) closed them again before messages had changed any move, and the
/// shipped policies ask nobody. A smaller weight lets PPO find out whether a message pays
/// before it has to pay for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardWeights {
    pub proximity: f64,
    pub action: f64,
    pub collision: f64,
    pub detour: f64,
    pub comm: f64,
}

impl RewardWeights {
    /// Eq. (6) as published.
    pub const PAPER: RewardWeights = RewardWeights {
        proximity: 1.0,
        action: 1.0,
        collision: 1.0,
        detour: 0.0,
        comm: 1.0,
    };
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self::PAPER
    }
}

/// `R = I_coll·r_coll + (1 − I_coll)·(r_p + r_g + r_a + r_c + r_prox)`.
pub fn reward(x: &RewardInput) -> RewardTerms {
    reward_weighted(x, &RewardWeights::PAPER)
}

/// [`reward`] with r_prox scaled by `w.proximity`, r_a by `w.action`, r_coll by
/// `w.collision` and r_c by `w.comm`, plus the detour cost at `w.detour`.
pub fn reward_weighted(x: &RewardInput, w: &RewardWeights) -> RewardTerms {
    let (progress, detour) = if x.initial_goal_distance > 0.0 {
        let closer = x.goal_distance_before - x.goal_distance_after;
        // By the triangle inequality moved >= closer; the max only absorbs rounding.
        let wasted = (x.moved - closer).max(0.0);
        (
            R_PROGRESS * closer / x.initial_goal_distance,
            -w.detour * R_PROGRESS * wasted / x.initial_goal_distance,
        )
    } else {
        (0.0, 0.0)
    };
    let mut t = RewardTerms {
        goal: if x.arrived { R_GOAL } else { 0.0 },
        progress,
        collision: if x.collided {
            w.collision * R_COLLISION
        } else {
            0.0
        },
        proximity: if x.obstacle_clearance < PROXIMITY_THRESHOLD {
            w.proximity * (-0.1 - x.obstacle_clearance)
        } else {
            0.0
        },
        action: w.action * R_ACTION * x.turn * x.turn,
        comm: w.comm * R_COMM * f64::from(x.requests),
        detour,
        total: 0.0,
    };
    t.total = if x.collided {
        t.collision
    } else {
        t.progress + t.goal + t.action + t.comm + t.proximity + t.detour
    };
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_action_and_comm() {
        let r = reward(&RewardInput {
            goal_distance_before: 10.0,
            goal_distance_after: 9.9,
            initial_goal_distance: 10.0,
            turn: 0.2,
            requests: 4,
            obstacle_clearance: f64::INFINITY,
            ..Default::default()
        });
        assert!((r.progress - 0.0025).abs() < 1e-15);
        assert!((r.action + 0.0002).abs() < 1e-15);
        assert!((r.comm + 0.002).abs() < 1e-15);
        assert_eq!(r.proximity, 0.0);
        assert!((r.total - (0.0025 - 0.0002 - 0.002)).abs() < 1e-15);
    }

    #[test]
    fn the_proximity_weight_scales_only_the_proximity_term() {
        let x = RewardInput {
            goal_distance_before: 10.0,
            goal_distance_after: 9.9,
            initial_goal_distance: 10.0,
            obstacle_clearance: 0.05,
            ..Default::default()
        };
        let paper = reward(&x);
        assert!((paper.proximity + 0.15).abs() < 1e-15);
        let w = reward_weighted(
            &x,
            &RewardWeights {
                proximity: 0.02,
                ..RewardWeights::PAPER
            },
        );
        assert!((w.proximity + 0.003).abs() < 1e-15);
        assert_eq!(
            (w.progress, w.goal, w.action),
            (paper.progress, paper.goal, paper.action)
        );
        assert!((w.total - (0.0025 - 0.003)).abs() < 1e-15);
        assert_eq!(reward_weighted(&x, &RewardWeights::default()), paper);
    }

    #[test]
    fn the_collision_weight_scales_only_the_collision_penalty() {
        let x = RewardInput {
            collided: true,
            goal_distance_before: 10.0,
            goal_distance_after: 9.9,
            initial_goal_distance: 10.0,
            turn: 0.2,
            ..Default::default()
        };
        let w = RewardWeights {
            collision: 3.0,
            ..RewardWeights::PAPER
        };
        let r = reward_weighted(&x, &w);
        assert_eq!((r.collision, r.total), (-1.5, -1.5));
        let free = RewardInput {
            collided: false,
            ..x
        };
        assert_eq!(reward_weighted(&free, &w), reward(&free));
    }

    #[test]
    fn the_comm_weight_scales_only_the_request_cost() {
        let x = RewardInput {
            goal_distance_before: 10.0,
            goal_distance_after: 9.9,
            initial_goal_distance: 10.0,
            turn: 0.2,
            requests: 4,
            obstacle_clearance: 0.05,
            ..Default::default()
        };
        let paper = reward(&x);
        let w = reward_weighted(
            &x,
            &RewardWeights {
                comm: 0.1,
                ..RewardWeights::PAPER
            },
        );
        assert!((paper.comm + 0.002).abs() < 1e-15);
        assert!((w.comm + 0.0002).abs() < 1e-15);
        assert_eq!(
            (w.progress, w.goal, w.proximity, w.action),
            (paper.progress, paper.goal, paper.proximity, paper.action)
        );
        assert!((w.total - (paper.total + 0.0018)).abs() < 1e-15);
        let silent = RewardInput { requests: 0, ..x };
        assert_eq!(
            reward_weighted(
                &silent,
                &RewardWeights {
                    comm: 0.1,
                    ..RewardWeights::PAPER
                }
            ),
            reward(&silent)
        );
    }

    #[test]
    fn the_action_weight_scales_only_the_turning_cost() {
        let x = RewardInput {
            goal_distance_before: 10.0,
            goal_distance_after: 9.9,
            initial_goal_distance: 10.0,
            turn: 0.2,
            obstacle_clearance: 0.05,
            ..Default::default()
        };
        let paper = reward(&x);
        let w = reward_weighted(
            &x,
            &RewardWeights {
                action: 4.0,
                ..RewardWeights::PAPER
            },
        );
        assert!((paper.action + 0.0002).abs() < 1e-15);
        assert!((w.action + 0.0008).abs() < 1e-15);
        assert_eq!(
            (w.progress, w.goal, w.proximity, w.comm),
            (paper.progress, paper.goal, paper.proximity, paper.comm)
        );
        assert!((w.total - (paper.total - 0.0006)).abs() < 1e-15);
    }

    #[test]
    fn the_detour_weight_prices_what_a_move_did_not_bring_closer() {
        // 0.1 m moved, 0.06 m of it towards the goal: 0.04 m wasted out of d0 = 10 m.
        let x = RewardInput {
            goal_distance_before: 10.0,
            goal_distance_after: 9.94,
            initial_goal_distance: 10.0,
            moved: 0.1,
            obstacle_clearance: f64::INFINITY,
            ..Default::default()
        };
        let paper = reward(&x);
        assert_eq!(paper.detour, 0.0);
        let w = RewardWeights {
            detour: 2.0,
            ..RewardWeights::PAPER
        };
        let r = reward_weighted(&x, &w);
        assert!((r.detour + 2.0 * 0.25 * 0.004).abs() < 1e-15);
        assert!((r.total - (paper.total + r.detour)).abs() < 1e-15);
        // Standing still, and moving straight at the goal, waste nothing.
        let still = RewardInput {
            goal_distance_after: 10.0,
            moved: 0.0,
            ..x
        };
        assert_eq!(reward_weighted(&still, &w).detour, 0.0);
        let straight = RewardInput { moved: 0.06, ..x };
        assert!(reward_weighted(&straight, &w).detour.abs() < 1e-15);
        // A collision still replaces every other term.
        let hit = RewardInput {
            collided: true,
            ..x
        };
        assert_eq!(reward_weighted(&hit, &w).total, -0.5);
    }

    #[test]
    fn the_detour_cost_of_an_episode_is_its_excess_path_ratio() {
        // Half a circle round the goal line: 2 m apart, a semicircle of radius 1 m (path ratio
        // pi / 2), in 1000 chords.
        let (d0, n) = (2.0_f64, 1000);
        let w = RewardWeights {
            detour: 3.0,
            ..RewardWeights::PAPER
        };
        let at = |k: usize| {
            let a = std::f64::consts::PI * k as f64 / n as f64;
            nalgebra::Vector2::new(-a.cos(), a.sin())
        };
        let goal = nalgebra::Vector2::new(1.0, 0.0);
        let (mut cost, mut path) = (0.0, 0.0);
        for k in 0..n {
            let (p, q) = (at(k), at(k + 1));
            path += (q - p).norm();
            cost += reward_weighted(
                &RewardInput {
                    goal_distance_before: (goal - p).norm(),
                    goal_distance_after: (goal - q).norm(),
                    initial_goal_distance: d0,
                    moved: (q - p).norm(),
                    obstacle_clearance: f64::INFINITY,
                    ..Default::default()
                },
                &w,
            )
            .detour;
        }
        let ratio = path / d0;
        assert!((ratio - std::f64::consts::FRAC_PI_2).abs() < 1e-5);
        assert!((cost + 3.0 * 0.25 * (ratio - 1.0)).abs() < 1e-12);
    }

    #[test]
    fn collision_overrides_everything() {
        let r = reward(&RewardInput {
            collided: true,
            goal_distance_before: 5.0,
            goal_distance_after: 4.9,
            initial_goal_distance: 10.0,
            requests: 3,
            obstacle_clearance: 0.05,
            ..Default::default()
        });
        assert_eq!(r.total, -0.5);
        assert!((r.proximity + 0.15).abs() < 1e-15);
    }

    #[test]
    fn goal_and_progress_sum_to_one_over_a_straight_run() {
        let mut total = 0.0;
        let d0 = 2.0;
        let mut d: f64 = d0;
        while d > 0.0 {
            let next = (d - 0.1).max(0.0);
            total += reward(&RewardInput {
                arrived: next == 0.0,
                goal_distance_before: d,
                goal_distance_after: next,
                initial_goal_distance: d0,
                obstacle_clearance: f64::INFINITY,
                ..Default::default()
            })
            .total;
            d = next;
        }
        assert!((total - 1.0).abs() < 1e-12);
    }
}
