//! The world state and its tick (architecture §4): move everyone, then arrivals, then collisions,
//! then sensing. Pure data in, pure data out: the in-process runner, the multi-process world
//! and the training binding all step this same type.

use crate::channel::Channel;
use crate::geometry::{Shape, Vec2, v2};
use crate::grid::OccupancyGrid;
use crate::kinematics::{sanitize_command, unicycle_step};
use crate::route::Routes;
use crate::scenario::Scenario;
use crate::sensing::Sensing;
use murmur_protocol::{
    AgentStatus, DT, EgoState, GOAL_TOLERANCE, LinkState, MAP_RESOLUTION, Neighbor, Observation,
    PROTOCOL_VERSION,
};

/// One robot's dynamic state and its episode bookkeeping.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentState {
    pub position: Vec2,
    pub heading: f64,
    pub velocity: Vec2,
    pub radius: f64,
    pub v_pref: f64,
    pub start: Vec2,
    pub goal: Vec2,
    pub status: AgentStatus,
    /// Distance travelled so far, metres.
    pub path_length: f64,
    /// Tick at which the final status was reached (arrival, collision, timeout, crash).
    pub final_tick: Option<u32>,
}

/// A speed and heading change for one agent; `None` in a step means "no action arrived".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub speed: f64,
    pub turn: f64,
}

impl From<&murmur_protocol::Action> for Command {
    /// The command an agent's action asks for (the world clamps it when it steps).
    fn from(a: &murmur_protocol::Action) -> Self {
        Self {
            speed: f64::from(a.speed),
            turn: f64::from(a.turn),
        }
    }
}

/// What changed for one agent in one tick (the reward needs it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AgentEvents {
    pub arrived: bool,
    pub collided: bool,
    pub timed_out: bool,
    /// Goal distance before and after the move.
    pub goal_distance_before: f64,
    pub goal_distance_after: f64,
    /// Heading change actually applied, radians.
    pub turn: f64,
    /// Distance moved this tick, metres.
    pub moved: f64,
}

#[derive(Debug, Clone)]
pub struct World {
    pub agents: Vec<AgentState>,
    pub obstacles: Vec<Shape>,
    pub grid: OccupancyGrid,
    pub tick: u32,
    pub max_ticks: u32,
    /// Decides every link's fate in the observations (ideal unless [`World::with_channel`]).
    pub channel: Channel,
    /// Decides which neighbours each observation holds (the paper's `full` unless
    /// [`World::with_sensing`]).
    pub sensing: Sensing,
    /// With [`Scenario::subgoals`] and obstacles: the routes the observed goals lie on.
    pub routes: Option<Routes>,
}

impl World {
    /// Places every agent at its start, facing its goal unless the scenario sets a heading.
    pub fn new(scenario: &Scenario) -> Self {
        let agents = scenario
            .agents
            .iter()
            .map(|a| {
                let (start, goal) = (v2(a.start), v2(a.goal));
                let to_goal = goal - start;
                AgentState {
                    position: start,
                    heading: a.heading.unwrap_or_else(|| to_goal.y.atan2(to_goal.x)),
                    velocity: Vec2::zeros(),
                    radius: a.radius,
                    v_pref: a.v_pref,
                    start,
                    goal,
                    status: AgentStatus::Active,
                    path_length: 0.0,
                    final_tick: None,
                }
            })
            .collect::<Vec<AgentState>>();
        let routes = if scenario.subgoals {
            let starts: Vec<Vec2> = agents.iter().map(|a| a.start).collect();
            let goals: Vec<(Vec2, f64)> = agents.iter().map(|a| (a.goal, a.radius)).collect();
            Routes::plan(&scenario.obstacles, &starts, &goals)
        } else {
            None
        };
        Self {
            routes,
            agents,
            obstacles: scenario.obstacles.clone(),
            grid: OccupancyGrid::rasterize(&scenario.obstacles, MAP_RESOLUTION),
            tick: 0,
            max_ticks: scenario.max_ticks,
            channel: Channel::default(),
            sensing: Sensing::default(),
        }
    }

    /// The same world with its observations made through `sensing`.
    pub fn with_sensing(mut self, sensing: Sensing) -> Self {
        self.sensing = sensing;
        self
    }

    /// The same world with its links decided by `channel`.
    pub fn with_channel(mut self, channel: Channel) -> Self {
        self.channel = channel;
        self
    }

    /// The episode is over when nobody is active any more.
    pub fn is_done(&self) -> bool {
        self.agents.iter().all(|a| a.status.is_final())
    }

    /// Marks an agent whose process died: it stands still, counted apart from collisions.
    pub fn mark_crashed(&mut self, i: usize) {
        let a = &mut self.agents[i];
        if a.status == AgentStatus::Active {
            a.status = AgentStatus::Crashed;
            a.velocity = Vec2::zeros();
            a.final_tick = Some(self.tick);
        }
    }

    /// Distance from agent `i`'s disk edge to the nearest static obstacle (∞ without any).
    pub fn obstacle_clearance(&self, i: usize) -> f64 {
        let a = &self.agents[i];
        self.obstacles
            .iter()
            .map(|s| s.signed_distance(a.position) - a.radius)
            .fold(f64::INFINITY, f64::min)
    }

    /// Advances one tick. `commands[i]` is agent `i`'s action, or `None` when none arrived
    /// (it then keeps still). Commands for agents that are not active are ignored.
    pub fn step(&mut self, commands: &[Option<Command>]) -> Vec<AgentEvents> {
        assert_eq!(
            commands.len(),
            self.agents.len(),
            "one command slot per agent"
        );
        let mut events = vec![AgentEvents::default(); self.agents.len()];
        // 1. Move every active agent.
        for (i, a) in self.agents.iter_mut().enumerate() {
            events[i].goal_distance_before = (a.goal - a.position).norm();
            if a.status == AgentStatus::Active {
                let Command { speed, turn } = commands[i].unwrap_or(Command {
                    speed: 0.0,
                    turn: 0.0,
                });
                let (speed, turn) = sanitize_command(speed, turn, a.v_pref);
                let (p, h, v) = unicycle_step(a.position, a.heading, speed, turn, DT);
                events[i].moved = (p - a.position).norm();
                a.path_length += events[i].moved;
                a.position = p;
                a.heading = h;
                a.velocity = v;
                events[i].turn = turn;
            }
            events[i].goal_distance_after = (a.goal - a.position).norm();
        }
        self.tick += 1;
        let tick = self.tick;
        // 2. Arrivals: an agent at its goal is never marked collided afterwards.
        for (i, a) in self.agents.iter_mut().enumerate() {
            if a.status == AgentStatus::Active && events[i].goal_distance_after <= GOAL_TOLERANCE {
                a.status = AgentStatus::Arrived;
                a.velocity = Vec2::zeros();
                a.final_tick = Some(tick);
                events[i].arrived = true;
            }
        }
        // 3. Collisions, decided on the post-move positions of everyone before any is applied.
        let collided: Vec<bool> = (0..self.agents.len())
            .map(|i| self.agents[i].status == AgentStatus::Active && self.in_collision(i))
            .collect();
        for (i, a) in self.agents.iter_mut().enumerate() {
            if collided[i] {
                a.status = AgentStatus::Collided;
                a.velocity = Vec2::zeros();
                a.final_tick = Some(tick);
                events[i].collided = true;
            } else if a.status == AgentStatus::Active && tick >= self.max_ticks {
                a.status = AgentStatus::TimedOut;
                a.final_tick = Some(tick);
                events[i].timed_out = true;
            }
        }
        events
    }

    /// Disk-disk (centre distance ≤ r_i + r_j, against every other agent whatever its status)
    /// or disk-obstacle (centre within r of the shape).
    pub fn in_collision(&self, i: usize) -> bool {
        let a = &self.agents[i];
        let with_agent = self
            .agents
            .iter()
            .enumerate()
            .any(|(j, b)| j != i && (a.position - b.position).norm() <= a.radius + b.radius);
        with_agent
            || self
                .obstacles
                .iter()
                .any(|s| s.signed_distance(a.position) <= a.radius)
    }

    /// The goal agent `i`'s observation shows: its goal, or with subgoals on the farthest
    /// point of its route in sight ([`crate::route`]).
    pub fn shown_goal(&self, i: usize) -> Vec2 {
        let a = &self.agents[i];
        match &self.routes {
            Some(r) if a.status == AgentStatus::Active => r.subgoal(i, a.position, a.goal),
            _ => a.goal,
        }
    }

    /// Agent `i`'s distance to its goal as training's reward measures progress: along its
    /// route with subgoals on ([`Routes::distance`]), straight otherwise.
    pub fn goal_distance(&self, i: usize) -> f64 {
        self.distance_from(i, self.agents[i].position)
    }

    /// Agent `i`'s [`World::goal_distance`] from its start (eq. (6)'s d_0).
    pub fn initial_goal_distance(&self, i: usize) -> f64 {
        self.distance_from(i, self.agents[i].start)
    }

    fn distance_from(&self, i: usize, p: Vec2) -> f64 {
        let goal = self.agents[i].goal;
        match &self.routes {
            Some(r) => r.distance(i, p, goal),
            None => (goal - p).norm(),
        }
    }

    /// Every robot's position and radius now, taken once per tick so that each observation of
    /// the tick reads them without collecting them again.
    pub fn bodies(&self) -> Bodies {
        Bodies {
            positions: self.agents.iter().map(|a| a.position).collect(),
            radii: self.agents.iter().map(|a| a.radius).collect(),
        }
    }

    /// Writes agent `i`'s observation of the current tick into `out` (reused, no allocation
    /// beyond the neighbour sort), its neighbours as the world's sensing model perceives them.
    /// `bodies` is [`World::bodies`] of this tick.
    pub fn observe_into(&self, i: usize, bodies: &Bodies, out: &mut Observation) {
        self.observe_with(i, bodies, &self.sensing, out);
    }

    /// [`World::observe_into`] through another sensing model: the training binding's
    /// privileged teacher observes the same tick through `full` while its student does not.
    pub fn observe_with(
        &self,
        i: usize,
        bodies: &Bodies,
        sensing: &Sensing,
        out: &mut Observation,
    ) {
        let a = &self.agents[i];
        out.version = PROTOCOL_VERSION;
        out.tick = self.tick;
        out.agent_id = i as u32;
        out.status = a.status as u32;
        out.ego = EgoState {
            position: f32x2(a.position),
            velocity: f32x2(a.velocity),
            goal: f32x2(self.shown_goal(i)),
            heading: a.heading as f32,
            radius: a.radius as f32,
            v_pref: a.v_pref as f32,
            initial_goal_distance: (a.goal - a.start).norm() as f32,
        };
        let seen = sensing.sensed(
            i,
            &bodies.positions,
            &bodies.radii,
            a.heading,
            &self.obstacles,
        );
        out.neighbor_count = seen.len() as u32;
        for (slot, n) in out.neighbors.iter_mut().enumerate() {
            *n = match seen.get(slot) {
                Some(&j) => {
                    let b = &self.agents[j];
                    let (position, velocity) =
                        sensing.perceive(self.tick, i, j, b.position, b.velocity);
                    Neighbor {
                        id: j as u32,
                        position: f32x2(position),
                        velocity: f32x2(velocity),
                        radius: b.radius as f32,
                    }
                }
                None => Neighbor::default(),
            };
        }
        // The reply to a request for neighbours[k] travels from k to i.
        for (slot, l) in out.links.iter_mut().enumerate() {
            *l = match seen.get(slot) {
                Some(&j) if !self.channel.is_ideal() => self.channel.link(
                    self.tick,
                    j as u32,
                    i as u32,
                    bodies.positions[j],
                    bodies.positions[i],
                    &self.obstacles,
                ),
                _ => LinkState::default(),
            };
        }
        out.link_budget = self.channel.budget();
        self.grid.crop(a.position, a.heading, &mut out.occupancy);
    }

    /// Every agent's observation of the current tick.
    pub fn observe_all(&self, out: &mut Vec<Observation>) {
        let bodies = self.bodies();
        out.resize(self.agents.len(), Observation::default());
        for (i, o) in out.iter_mut().enumerate() {
            self.observe_into(i, &bodies, o);
        }
    }
}

/// Every robot's position and radius at one tick ([`World::bodies`]), what sensing needs of
/// the others.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Bodies {
    pub positions: Vec<Vec2>,
    pub radii: Vec<f64>,
}

fn f32x2(v: Vec2) -> [f32; 2] {
    [v.x as f32, v.y as f32]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{AgentSpec, Scenario};

    fn agent(start: [f64; 2], goal: [f64; 2]) -> AgentSpec {
        AgentSpec {
            start,
            goal,
            radius: 0.5,
            v_pref: 1.0,
            heading: None,
        }
    }

    fn world(agents: Vec<AgentSpec>, obstacles: Vec<Shape>) -> World {
        World::new(&Scenario::custom("test", agents, obstacles))
    }

    fn go(speed: f64) -> Option<Command> {
        Some(Command { speed, turn: 0.0 })
    }

    #[test]
    fn agents_start_facing_their_goals_and_move_straight() {
        let mut w = world(vec![agent([0.0, 0.0], [0.0, 5.0])], vec![]);
        assert_eq!(w.agents[0].heading, std::f64::consts::FRAC_PI_2);
        w.step(&[go(1.0)]);
        assert!((w.agents[0].position - Vec2::new(0.0, 0.1)).norm() < 1e-12);
        assert!((w.agents[0].path_length - 0.1).abs() < 1e-12);
        assert_eq!(w.tick, 1);
    }

    #[test]
    fn missing_action_keeps_still() {
        let mut w = world(vec![agent([0.0, 0.0], [5.0, 0.0])], vec![]);
        w.step(&[None]);
        assert_eq!(w.agents[0].position, Vec2::zeros());
        assert_eq!(w.agents[0].status, AgentStatus::Active);
    }

    #[test]
    fn arrival_within_tolerance_and_agent_stays() {
        let mut w = world(vec![agent([0.0, 0.0], [0.3, 0.0])], vec![]);
        let ev = w.step(&[go(1.0)]);
        assert!(ev[0].arrived);
        assert_eq!(w.agents[0].status, AgentStatus::Arrived);
        assert_eq!(w.agents[0].final_tick, Some(1));
        w.step(&[go(1.0)]);
        assert!((w.agents[0].position - Vec2::new(0.1, 0.0)).norm() < 1e-12);
        assert!(w.is_done());
    }

    #[test]
    fn two_collisions_in_one_tick() {
        // Two head-on pairs, 1.1 m apart centre to centre: after 0.1 m each they overlap.
        let mut w = world(
            vec![
                agent([0.0, 0.0], [5.0, 0.0]),
                agent([1.1, 0.0], [-5.0, 0.0]),
                agent([0.0, 5.0], [5.0, 5.0]),
                agent([1.1, 5.0], [-5.0, 5.0]),
            ],
            vec![],
        );
        let ev = w.step(&[go(1.0), go(1.0), go(1.0), go(1.0)]);
        assert!(ev.iter().all(|e| e.collided));
        assert!(w.agents.iter().all(|a| a.status == AgentStatus::Collided));
        // Collided agents freeze.
        let before: Vec<Vec2> = w.agents.iter().map(|a| a.position).collect();
        w.step(&[go(1.0), go(1.0), go(1.0), go(1.0)]);
        assert_eq!(
            before,
            w.agents.iter().map(|a| a.position).collect::<Vec<_>>()
        );
    }

    #[test]
    fn arrival_and_collision_on_the_same_tick() {
        // Agent 0 reaches its goal on the tick it touches agent 1, which is moving in: 0 is
        // arrived (never collided), 1 is collided.
        let mut w = world(
            vec![
                agent([0.0, 0.0], [0.25, 0.0]),
                agent([1.1, 0.0], [-5.0, 0.0]),
            ],
            vec![],
        );
        let ev = w.step(&[go(1.0), go(1.0)]);
        assert!(ev[0].arrived && !ev[0].collided);
        assert!(ev[1].collided);
        assert_eq!(w.agents[0].status, AgentStatus::Arrived);
        assert_eq!(w.agents[1].status, AgentStatus::Collided);
    }

    #[test]
    fn obstacle_collision_and_arrived_agents_remain_obstacles() {
        let mut w = world(
            vec![agent([0.0, 0.0], [5.0, 0.0])],
            vec![Shape::Rect {
                center: [1.1, 0.0],
                size: [0.3, 2.0],
            }],
        );
        // Wall face at x = 0.95; the disk edge starts at 0.5 and passes it on tick 5.
        for t in 1..=4 {
            w.step(&[go(1.0)]);
            assert_eq!(w.agents[0].status, AgentStatus::Active, "tick {t}");
        }
        w.step(&[go(1.0)]);
        assert_eq!(w.agents[0].status, AgentStatus::Collided);
        assert_eq!(w.agents[0].final_tick, Some(5));
    }

    #[test]
    fn timeout_at_the_episode_limit() {
        let mut scenario = Scenario::custom("t", vec![agent([0.0, 0.0], [50.0, 0.0])], vec![]);
        scenario.max_ticks = 3;
        let mut w = World::new(&scenario);
        for _ in 0..3 {
            w.step(&[go(1.0)]);
        }
        assert_eq!(w.agents[0].status, AgentStatus::TimedOut);
        assert_eq!(w.agents[0].final_tick, Some(3));
    }

    #[test]
    fn observation_carries_ego_neighbours_and_crop() {
        let w = world(
            vec![
                agent([0.0, 0.0], [5.0, 0.0]),
                agent([3.0, 4.0], [0.0, 0.0]),
                agent([9.0, 0.0], [0.0, 0.0]),
            ],
            vec![Shape::Rect {
                center: [1.0, 0.0],
                size: [0.2, 0.2],
            }],
        );
        let mut obs = vec![];
        w.observe_all(&mut obs);
        let o = &obs[0];
        assert_eq!(o.validate(), Ok(()));
        assert_eq!(o.ego.goal, [5.0, 0.0]);
        assert_eq!(o.ego.initial_goal_distance, 5.0);
        assert_eq!(o.neighbor_count, 1); // agent 2 at 9 m is out of range
        assert_eq!(o.neighbors[0].id, 1);
        assert_eq!(o.neighbors[0].position, [3.0, 4.0]);
        // Obstacle 1 m ahead: crop columns 24 and 25 (x = 0.95, 1.05), rows 14 and 15.
        let occupied: Vec<usize> = (0..900).filter(|&k| o.occupancy[k] == 1).collect();
        assert_eq!(
            occupied,
            vec![14 * 30 + 24, 14 * 30 + 25, 15 * 30 + 24, 15 * 30 + 25]
        );
    }

    #[test]
    fn observations_carry_the_channels_verdict_per_neighbour() {
        use crate::channel::ChannelConfig;
        use murmur_protocol::{LinkFate, UNLIMITED_LINKS};
        let agents = vec![
            agent([0.0, 0.0], [5.0, 0.0]),
            agent([3.0, 0.0], [0.0, 0.0]),
            agent([0.0, 5.0], [0.0, 0.0]),
        ];
        let mut obs = vec![];
        world(agents.clone(), vec![]).observe_all(&mut obs);
        assert!(obs[0].links.iter().all(|l| *l == LinkState::default()));
        assert_eq!(obs[0].link_budget, UNLIMITED_LINKS);
        let disk = Channel::new(ChannelConfig::resolve("disk:4").unwrap(), 0);
        world(agents, vec![])
            .with_channel(disk)
            .observe_all(&mut obs);
        // Agent 0 sees 1 (3 m, in range) then 2 (5 m, beyond the 4 m disk).
        assert_eq!(obs[0].neighbors[0].id, 1);
        assert_eq!(obs[0].links[0].fate(), Some(LinkFate::Delivered));
        assert_eq!(obs[0].links[1].fate(), Some(LinkFate::OutOfRange));
        assert_eq!(
            obs[0].links[2],
            LinkState::default(),
            "past the neighbour count"
        );
        assert_eq!(obs[0].validate(), Ok(()));
    }

    #[test]
    fn under_lidar_a_robot_behind_a_wall_is_not_observed_and_cannot_be_asked() {
        use crate::sensing::SensingConfig;
        // A wall between agents 0 and 1; agent 2 in the open sees both.
        let agents = vec![
            agent([0.0, 0.0], [0.0, 5.0]),
            agent([4.0, 0.0], [4.0, 5.0]),
            agent([2.0, 4.0], [2.0, 9.0]),
        ];
        let wall = vec![Shape::Rect {
            center: [2.0, 0.0],
            size: [0.2, 2.0],
        }];
        let mut obs = vec![];
        world(agents.clone(), wall.clone()).observe_all(&mut obs);
        assert_eq!(
            obs[0].neighbors().iter().map(|n| n.id).collect::<Vec<_>>(),
            [1, 2]
        );
        let lidar = Sensing::new(SensingConfig::preset("lidar").unwrap(), 0);
        let w = world(agents, wall).with_sensing(lidar);
        w.observe_all(&mut obs);
        assert_eq!(
            obs[0].neighbors().iter().map(|n| n.id).collect::<Vec<_>>(),
            [2]
        );
        assert_eq!(
            obs[1].neighbors().iter().map(|n| n.id).collect::<Vec<_>>(),
            [2]
        );
        assert_eq!(obs[2].neighbor_count, 2);
        assert_eq!(
            obs[0].links[1],
            LinkState::default(),
            "past the neighbour count"
        );
        assert_eq!(obs[0].validate(), Ok(()));
        // The occupancy crop is the same under either sensing.
        let mut full = Observation::default();
        w.observe_with(0, &w.bodies(), &Sensing::default(), &mut full);
        assert_eq!(full.occupancy, obs[0].occupancy);
        assert_eq!(full.neighbor_count, 2);
    }

    #[test]
    fn with_subgoals_a_goal_behind_a_wall_is_shown_along_the_route() {
        // The narrow map's wall with its gap at y = 0; the goal straight across from y = 5.
        let wall = crate::scenario::builtin("narrow", &Default::default())
            .unwrap()
            .obstacles;
        let s = Scenario::custom("t", vec![agent([-2.0, 5.0], [2.0, 5.0])], wall);
        let mut o = Observation::default();
        let paper = World::new(&s);
        paper.observe_into(0, &paper.bodies(), &mut o);
        assert_eq!(o.ego.goal, [2.0, 5.0]);
        let routed = World::new(&s.with_subgoals(true));
        routed.observe_into(0, &routed.bodies(), &mut o);
        let shown = o.ego.goal;
        assert!(shown[0] < 0.0 && shown[1].abs() < 0.8, "{shown:?}");
        // The goal itself, its initial distance and the world's arrival test are unchanged.
        assert_eq!(routed.agents[0].goal, Vec2::new(2.0, 5.0));
        assert_eq!(o.ego.initial_goal_distance, 4.0);
        // An open map has no routes: the observation is the paper's.
        let open = Scenario::custom("t", vec![agent([0.0, 0.0], [3.0, 0.0])], vec![]);
        assert!(World::new(&open.with_subgoals(true)).routes.is_none());
    }
}
