//! The teacher the learned policy imitates before RL (DAgger warm start, models/train).
//!
//! No single hand-made or published policy solves every situation of murmur's world: the
//! published GA3C-CADRL checkpoint ([`crate::ga3c`]) crosses dense open crowds (circle 32 / 50,
//! formations) but does not see static obstacles, and ORCA ([`crate::orca`]) keeps off walls
//! but deadlocks in symmetric crowds. The teacher therefore *switches per agent and tick*: when
//! the occupancy crop shows an obstacle closer than [`TeacherOptions::switch_distance`] to the
//! robot's edge it follows ORCA, otherwise GA3C-CADRL. Both see exactly the observation every
//! other policy gets, so the teacher is as decentralised as the student.
//!
//! Its answer is always one of the paper's 27 discrete actions, the student's action space:
//! GA3C-CADRL's 11 actions are members of that set already (speed 0 / ½ / 1 × v_pref, turns
//! 0, ±π/12, ±π/6), and ORCA's continuous command is mapped to the nearest speed and the nearest
//! turn ([`nearest_action`]). As a [`Policy`] (`--policy teacher`) it is evaluated like any other
//! policy, which is how the teacher table of the model card is made; [`TeacherBatch`] labels
//! many observations with one network call, which is what the training binding uses.

use crate::ga3c::{self, Ga3cNetwork, INPUT_LEN};
use crate::orca::{Lean, Orca, unicycle_command};
use crate::policy::{CommPlan, Decision, Policy, PolicyError, Reply, argmax, check, is_finished};
use murmur_protocol::{
    ACTIONS, MAP_CELLS, MAP_LEN, MAP_RESOLUTION, NUM_ACTIONS, Observation, PolicyKind,
    SPEED_FACTORS, TURN_ANGLES,
};
use std::sync::{Arc, Mutex};

/// Index of "stand still, keep heading" in the action table.
pub const STAND_STILL: u8 = 4;

/// Default [`TeacherOptions::switch_distance`], metres from the robot's edge. ORCA's obstacle
/// horizon is 1 s ([`crate::orca::OBSTACLE_TIME_HORIZON`]): at v_pref = 1 m/s a wall closer than
/// about 1 m is one GA3C-CADRL could hit before it turns away, while farther walls do not yet
/// constrain ORCA either, so there the crowd-savvy network may lead.
pub const SWITCH_DISTANCE: f64 = 1.0;

/// Default [`Crowd::OrcaUnlessSlow`] threshold: ORCA leads while its command makes at least
/// this fraction of v_pref of progress toward the goal.
pub const MIN_PROGRESS: f64 = 0.5;

/// The shield margin of `--policy teacher-cw` (metres): the shipped learned model's.
pub const SAMPLED_SHIELD_MARGIN: f64 = 0.05;

/// Who leads in open space (no obstacle within the switch distance).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Crowd {
    /// GA3C-CADRL always (`--policy teacher`): it crosses dense crowds, with long detours
    /// (path ratio 1.3 to 2.4 on the paper suite).
    Ga3c,
    /// ORCA while its command, mapped to the 27 actions, makes at least `min_progress` × v_pref
    /// of progress toward the goal; GA3C-CADRL where ORCA slows or turns away (`--policy
    /// teacher-orca`). ORCA's paths are short (1.0 to 1.1) but it deadlocks in symmetric
    /// crowds, and a deadlock is exactly ORCA making no progress, so the network takes over
    /// there and hands back once the way is open. Needs no memory: the test is on this tick's
    /// command alone.
    OrcaUnlessSlow { min_progress: f64 },
    /// ORCA with its preferred velocity leaning clockwise ([`Lean`]; `--policy teacher-cw`):
    /// the lean turns the symmetric jams of plain ORCA into roundabouts, and its paths stay
    /// short (paper suite, continuous: path ratio 1.00-1.15 on circles, 1.18-1.39 on the
    /// formations, SR 0.96-1.00 except circle 50 at 0.86; models/train/teachers.md).
    OrcaLeaning(Lean),
    /// ORCA splitting each avoidance by right of way, the agent nearer its goal first
    /// ([`crate::orca_intent::priority_share`]; `--policy teacher-priority`), near obstacles
    /// too. The goal distances are private, so the teacher needs its neighbours' messages
    /// (as a policy it asks for them as `orca-priority` does; in training the batch knows
    /// them): a student can match it only by asking, which gives links and messages something
    /// real to carry. With no answers it is plain ORCA.
    OrcaPriority,
}

/// The teacher's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherOptions {
    /// Follow ORCA when an obstacle is closer than this (metres from the robot's edge).
    pub switch_distance: f64,
    /// Who leads in open space.
    pub crowd: Crowd,
    /// ORCA's command as a distribution over the two nearest speeds times the two nearest
    /// turns, weighted so that its mean is the command ([`interpolated_target`]), instead of
    /// all of the mass on the nearest action. Rounding loses ORCA's slow creep through a crowd
    /// (a speed under ¼ v_pref rounds to standing still), and rounded ORCA jams where ORCA
    /// does not: paper suite seeds 100..104, clockwise ORCA rounded to the nearest action
    /// behind the shield, circle 32 SR 0.69 against 1.00 continuous, formations 0.00.
    pub interpolate: bool,
    /// How the teacher acts as a policy (`murmur eval --policy teacher-cw`): `None`, on its
    /// targets' argmax; `Some(margin)`, on a draw from its targets ([`crate::learned::draw`]
    /// of agent id and tick, so runs repeat) passed through the collision shield at `margin`
    /// ([`crate::shield`]): the teacher as a stochastic student behind the shield would act.
    /// Clockwise ORCA on its argmax jams (the interpolated mass rounds back to the nearest
    /// action) and collides without the shield (circle 32 SR 0.41, CR 0.39).
    pub act_sampled_margin: Option<f64>,
}

impl Default for TeacherOptions {
    fn default() -> Self {
        Self {
            switch_distance: SWITCH_DISTANCE,
            crowd: Crowd::Ga3c,
            interpolate: false,
            act_sampled_margin: None,
        }
    }
}

impl TeacherOptions {
    /// The options of `--policy teacher-orca`.
    pub fn orca_unless_slow() -> Self {
        Self {
            crowd: Crowd::OrcaUnlessSlow {
                min_progress: MIN_PROGRESS,
            },
            ..Self::default()
        }
    }

    /// The options of the teacher `--policy` names `kind`, or `None` when `kind` is no teacher.
    pub fn for_kind(kind: PolicyKind) -> Option<Self> {
        use PolicyKind;
        match kind {
            PolicyKind::Teacher => Some(Self::default()),
            PolicyKind::TeacherOrca => Some(Self::orca_unless_slow()),
            PolicyKind::TeacherCw => Some(Self::clockwise()),
            PolicyKind::TeacherPriority => Some(Self::priority()),
            _ => None,
        }
    }

    /// The options of `--policy teacher-cw`: plain ORCA near obstacles, clockwise ORCA
    /// elsewhere, interpolated targets.
    pub fn clockwise() -> Self {
        Self {
            crowd: Crowd::OrcaLeaning(Lean::CLOCKWISE),
            interpolate: true,
            act_sampled_margin: Some(SAMPLED_SHIELD_MARGIN),
            ..Self::default()
        }
    }

    /// The options of `--policy teacher-priority`: ORCA by right of way everywhere,
    /// interpolated targets, drawn behind the shield as `teacher-cw`.
    pub fn priority() -> Self {
        Self {
            crowd: Crowd::OrcaPriority,
            ..Self::clockwise()
        }
    }
}

/// Progress toward the goal of taking action `k`, as a fraction of v_pref: the component of
/// the action's velocity along the direction to the goal (1 = full speed straight at it, ≤ 0 =
/// standing still or moving away). 0 when the agent is on its goal.
pub fn progress(obs: &Observation, k: u8) -> f64 {
    let e = &obs.ego;
    let v = action_velocity(k, e.heading, e.v_pref);
    let g = [
        f64::from(e.goal[0] - e.position[0]),
        f64::from(e.goal[1] - e.position[1]),
    ];
    let d = g[0].hypot(g[1]);
    if d < 1e-9 || e.v_pref <= 0.0 {
        return 0.0;
    }
    (f64::from(v[0]) * g[0] + f64::from(v[1]) * g[1]) / (d * f64::from(e.v_pref))
}

/// The nearest of the 27 actions to a continuous command: nearest speed factor, then nearest
/// turn (ties to the lower index, i.e. the slower speed and the more clockwise turn).
pub fn nearest_action(speed: f64, turn: f64, v_pref: f64) -> u8 {
    let factor = if v_pref > 0.0 { speed / v_pref } else { 0.0 };
    let nearest = |table: &[f64], x: f64| {
        let mut best = 0;
        for (k, &v) in table.iter().enumerate() {
            if (v - x).abs() < (table[best] - x).abs() {
                best = k;
            }
        }
        best
    };
    let s = nearest(&SPEED_FACTORS, factor);
    let t = nearest(&TURN_ANGLES, turn);
    let k = s * TURN_ANGLES.len() + t;
    debug_assert!(k < NUM_ACTIONS);
    k as u8
}

/// A distribution over the 27 actions whose mean speed factor and mean turn are those of the
/// continuous command (`speed` m/s, `turn` rad; clamped to the table's range): linear weights
/// on the two bracketing speed factors times linear weights on the two bracketing turns. At
/// most four actions get mass; a command on a table entry is one-hot on it.
pub fn interpolated_target(speed: f64, turn: f64, v_pref: f64) -> [f32; NUM_ACTIONS] {
    let factor = if v_pref > 0.0 { speed / v_pref } else { 0.0 };
    let speeds = bracket(&SPEED_FACTORS, factor);
    let turns = bracket(&TURN_ANGLES, turn);
    let mut t = [0.0f32; NUM_ACTIONS];
    for &(s, ws) in &speeds {
        for &(k, wt) in &turns {
            t[s * TURN_ANGLES.len() + k] += (ws * wt) as f32;
        }
    }
    t
}

/// The two entries of the increasing `table` around `x` with linear weights summing to 1
/// (`x` clamped to the table's range; NaN counts as its first entry).
fn bracket(table: &[f64], x: f64) -> [(usize, f64); 2] {
    let last = table.len() - 1;
    let x = if x.is_nan() {
        table[0]
    } else {
        x.clamp(table[0], table[last])
    };
    let hi = table.iter().position(|&v| v >= x).unwrap_or(last).max(1);
    let (a, b) = (table[hi - 1], table[hi]);
    let w = ((x - a) / (b - a)).clamp(0.0, 1.0);
    [(hi - 1, 1.0 - w), (hi, w)]
}

/// The 27-action index of GA3C-CADRL's action `k` (one of its 11).
pub fn ga3c_action(k: usize) -> u8 {
    let (factor, turn) = ga3c::ACTIONS[k.min(ga3c::ACTIONS.len() - 1)];
    nearest_action(factor, turn, 1.0)
}

/// Distance (metres) from the robot's centre to the nearest occupied cell of the crop (to the
/// cell's nearest point), or `None` when the crop is empty. The robot's centre is the corner
/// shared by the four middle cells.
pub fn nearest_obstacle(occupancy: &[u8; MAP_LEN]) -> Option<f64> {
    let half = (MAP_CELLS / 2) as f64;
    let mut best: Option<f64> = None;
    for (i, &c) in occupancy.iter().enumerate() {
        if c == 0 {
            continue;
        }
        let (row, col) = ((i / MAP_CELLS) as f64, (i % MAP_CELLS) as f64);
        // Gap between the centre (half, half) and the cell [col, col+1] x [row, row+1].
        let gap = |lo: f64| (lo - half).max(half - (lo + 1.0)).max(0.0);
        let d = gap(col).hypot(gap(row)) * MAP_RESOLUTION;
        if best.is_none_or(|b| d < b) {
            best = Some(d);
        }
    }
    best
}

/// Whether the teacher hands `obs` to ORCA (an obstacle within the switch distance).
pub fn near_obstacle(obs: &Observation, options: &TeacherOptions) -> bool {
    nearest_obstacle(&obs.occupancy)
        .is_some_and(|d| d - f64::from(obs.ego.radius) < options.switch_distance)
}

/// The world-frame velocity an agent with `heading` and `v_pref` will have after action `k`
/// (its intent: the unicycle turns first, then moves).
pub fn action_velocity(k: u8, heading: f32, v_pref: f32) -> [f32; 2] {
    let a = ACTIONS[usize::from(k).min(NUM_ACTIONS - 1)];
    let h = f64::from(heading) + a.turn;
    let s = a.speed_factor * f64::from(v_pref);
    [(s * h.cos()) as f32, (s * h.sin()) as f32]
}

/// `obs` with each neighbour's observed velocity replaced by the velocity it intended at the
/// previous tick, where `intent(id)` knows it: what a *privileged* teacher sees. The student
/// cannot observe intents; it can only ask for them (messages), which gives its messages and
/// links something to learn.
pub fn with_intents(obs: &Observation, intent: impl Fn(u32) -> Option<[f32; 2]>) -> Observation {
    let mut o = *obs;
    let n = o.neighbors().len();
    for nb in &mut o.neighbors[..n] {
        if let Some(v) = intent(nb.id) {
            nb.velocity = v;
        }
    }
    o
}

/// ORCA's target when ORCA leads for `obs` (near an obstacle; with
/// [`Crowd::OrcaUnlessSlow`], wherever its action makes enough progress; with
/// [`Crowd::OrcaLeaning`] and [`Crowd::OrcaPriority`], everywhere), `None` when GA3C-CADRL
/// does. `shares` are the agent's shares of avoiding each observed neighbour (used by
/// [`Crowd::OrcaPriority`] only; empty = the equal halves of plain ORCA).
fn orca_leads(
    orca: &mut Orca,
    obs: &Observation,
    options: &TeacherOptions,
    shares: &[f64],
) -> Result<Option<[f32; NUM_ACTIONS]>, PolicyError> {
    let shares = if options.crowd == Crowd::OrcaPriority {
        shares
    } else {
        &[]
    };
    if near_obstacle(obs, options) {
        return Ok(Some(orca_target(
            orca,
            obs,
            Lean::NONE,
            options.interpolate,
            shares,
        )?));
    }
    match options.crowd {
        Crowd::Ga3c => Ok(None),
        Crowd::OrcaUnlessSlow { min_progress } => {
            let t = orca_target(orca, obs, Lean::NONE, options.interpolate, &[])?;
            Ok((progress(obs, argmax(&t) as u8) >= min_progress).then_some(t))
        }
        Crowd::OrcaLeaning(lean) => Ok(Some(orca_target(
            orca,
            obs,
            lean,
            options.interpolate,
            &[],
        )?)),
        Crowd::OrcaPriority => Ok(Some(orca_target(
            orca,
            obs,
            Lean::NONE,
            options.interpolate,
            shares,
        )?)),
    }
}

/// ORCA's command for `obs` (with `lean`) over the 27 actions: one-hot on the nearest action,
/// or [`interpolated_target`]; one-hot on standing still when ORCA has no velocity.
fn orca_target(
    orca: &mut Orca,
    obs: &Observation,
    lean: Lean,
    interpolate: bool,
    shares: &[f64],
) -> Result<[f32; NUM_ACTIONS], PolicyError> {
    let v_pref = f64::from(obs.ego.v_pref);
    Ok(match orca.velocity_sharing(obs, lean, shares)? {
        Some(v) => {
            let (speed, turn) = unicycle_command(v, f64::from(obs.ego.heading), v_pref);
            if interpolate {
                interpolated_target(speed, turn, v_pref)
            } else {
                one_hot(nearest_action(speed, turn, v_pref))
            }
        }
        None => one_hot(STAND_STILL),
    })
}

fn one_hot(k: u8) -> [f32; NUM_ACTIONS] {
    let mut t = [0.0f32; NUM_ACTIONS];
    t[usize::from(k)] = 1.0;
    t
}

/// Labels many observations at once: one GA3C-CADRL network call for every observation that
/// the switch gives to it, ORCA for the others.
pub struct TeacherBatch {
    network: Ga3cNetwork,
    options: TeacherOptions,
    /// One ORCA per agent id (ORCA refuses an observation of another agent).
    orcas: Vec<Orca>,
    inputs: Vec<f32>,
}

impl TeacherBatch {
    /// Loads the GA3C-CADRL network of `model` (checked against its contract).
    pub fn load(model: &std::path::Path, options: TeacherOptions) -> Result<Self, PolicyError> {
        Ok(Self {
            network: Ga3cNetwork::load(model)?,
            options,
            orcas: Vec::new(),
            inputs: Vec::new(),
        })
    }

    /// The teacher's action index for every observation, in order; [`STAND_STILL`] for agents
    /// whose episode is over. The argmax of [`TeacherBatch::targets_sharing`] (`shares` as
    /// there; empty for every teacher but the right-of-way one).
    pub fn labels(
        &mut self,
        observations: &[&Observation],
        shares: &[Vec<f64>],
    ) -> Result<Vec<u8>, PolicyError> {
        Ok(self
            .targets_sharing(observations, shares)?
            .iter()
            .map(|t| argmax(t) as u8)
            .collect())
    }

    /// The teacher's distribution over the 27 actions for every observation: GA3C-CADRL's
    /// softmax moved onto the 27 (its 11 actions are among them; the other 16 get 0), or all
    /// of the mass on ORCA's (or, for finished agents, on "stand still"). The soft targets of
    /// distillation: they tell the student how much the teacher preferred each alternative,
    /// which a single label does not.
    pub fn targets(
        &mut self,
        observations: &[&Observation],
    ) -> Result<Vec<[f32; NUM_ACTIONS]>, PolicyError> {
        self.targets_sharing(observations, &[])
    }

    /// The options the batch labels with.
    pub fn options(&self) -> &TeacherOptions {
        &self.options
    }

    /// As [`TeacherBatch::targets`], with `shares[k]` observation `k`'s shares of avoiding
    /// each of its neighbours, for [`Crowd::OrcaPriority`] (the privileged teacher of
    /// training: the batch knows every agent's goal distance). Empty, or shorter than
    /// `observations`: the equal halves for the rest.
    pub fn targets_sharing(
        &mut self,
        observations: &[&Observation],
        shares: &[Vec<f64>],
    ) -> Result<Vec<[f32; NUM_ACTIONS]>, PolicyError> {
        let mut targets = vec![one_hot(STAND_STILL); observations.len()];
        let mut to_network = Vec::new();
        self.inputs.clear();
        for (k, obs) in observations.iter().enumerate() {
            if is_finished(obs) {
                continue;
            }
            let id = obs.agent_id as usize;
            while self.orcas.len() <= id {
                self.orcas.push(Orca::new(self.orcas.len() as u32));
            }
            let s = shares.get(k).map_or(&[][..], Vec::as_slice);
            if let Some(t) = orca_leads(&mut self.orcas[id], obs, &self.options, s)? {
                targets[k] = t;
            } else {
                to_network.push(k);
                self.inputs.extend_from_slice(&ga3c::network_input(obs));
            }
        }
        if !to_network.is_empty() {
            let probs = self.network.probabilities_batch(&self.inputs)?;
            for (&k, p) in to_network.iter().zip(&probs) {
                targets[k] = ga3c_target(p);
            }
        }
        Ok(targets)
    }
}

/// The teacher as a policy of one agent (`--policy teacher`), on a shared network.
pub struct Teacher {
    agent_id: u32,
    network: Arc<Mutex<Ga3cNetwork>>,
    orca: Orca,
    options: TeacherOptions,
    /// This tick's shares of avoiding each neighbour ([`Crowd::OrcaPriority`]), from the
    /// replies.
    shares: Vec<f64>,
}

impl Teacher {
    pub fn new(agent_id: u32, network: Arc<Mutex<Ga3cNetwork>>, options: TeacherOptions) -> Self {
        Self {
            agent_id,
            network,
            orca: Orca::new(agent_id),
            options,
            shares: Vec::new(),
        }
    }

    /// The teacher's distribution over the 27 actions for `obs` (as [`TeacherBatch::targets`]).
    pub fn target(&mut self, obs: &Observation) -> Result<[f32; NUM_ACTIONS], PolicyError> {
        check(self.agent_id, obs)?;
        if is_finished(obs) {
            return Ok(one_hot(STAND_STILL));
        }
        if let Some(t) = orca_leads(&mut self.orca, obs, &self.options, &self.shares)? {
            return Ok(t);
        }
        let x: [f32; INPUT_LEN] = ga3c::network_input(obs);
        let p = self
            .network
            .lock()
            .map_err(|_| PolicyError::Model("GA3C-CADRL network lock poisoned".into()))?
            .probabilities(&x)?;
        Ok(ga3c_target(&p))
    }

    /// The teacher's action index for `obs`: its target's argmax, or with
    /// [`TeacherOptions::act_sampled_margin`] a draw from it behind the shield.
    pub fn label(&mut self, obs: &Observation) -> Result<u8, PolicyError> {
        let t = self.target(obs)?;
        if is_finished(obs) {
            return Ok(STAND_STILL);
        }
        Ok(match self.options.act_sampled_margin {
            None => argmax(&t) as u8,
            Some(margin) => {
                let drawn = draw_index(&t, crate::learned::draw(obs.agent_id, obs.tick));
                crate::shield::choose_from(obs, &t, drawn, margin).index as u8
            }
        })
    }
}

/// The index `u` (in [0, 1)) falls on when the probabilities `p` are laid end to end (the last
/// index with mass if rounding leaves `u` beyond their sum).
pub fn draw_index(p: &[f32], u: f64) -> usize {
    let mut acc = 0.0;
    let mut last = 0;
    for (i, &pi) in p.iter().enumerate() {
        if pi > 0.0 {
            last = i;
        }
        acc += f64::from(pi);
        if u < acc {
            return i;
        }
    }
    last
}

/// GA3C-CADRL's softmax over its 11 actions moved onto the 27.
fn ga3c_target(p: &[f32]) -> [f32; NUM_ACTIONS] {
    let mut t = [0.0f32; NUM_ACTIONS];
    for (a, &pa) in p.iter().enumerate() {
        t[usize::from(ga3c_action(a))] += pa;
    }
    t
}

impl Policy for Teacher {
    fn kind(&self) -> PolicyKind {
        match self.options.crowd {
            Crowd::Ga3c => PolicyKind::Teacher,
            Crowd::OrcaUnlessSlow { .. } => PolicyKind::TeacherOrca,
            Crowd::OrcaLeaning(_) => PolicyKind::TeacherCw,
            Crowd::OrcaPriority => PolicyKind::TeacherPriority,
        }
    }

    /// Only the right-of-way teacher talks: its message and links are `orca-priority`'s.
    fn plan(&mut self, obs: &Observation) -> Result<CommPlan, PolicyError> {
        if self.options.crowd != Crowd::OrcaPriority {
            return Ok(CommPlan::default());
        }
        check(self.agent_id, obs)?;
        Ok(crate::orca_intent::intent_plan(obs))
    }

    fn act(&mut self, obs: &Observation, replies: &[Reply]) -> Result<Decision, PolicyError> {
        if self.options.crowd == Crowd::OrcaPriority {
            crate::orca_intent::right_of_way_shares(obs, replies, &mut self.shares);
        }
        let k = self.label(obs)?;
        if is_finished(obs) {
            return Ok(Decision::stop(obs));
        }
        Decision::discrete(obs, k)
            .ok_or_else(|| PolicyError::Model(format!("teacher chose action {k} of 27")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn nearest_action_picks_speed_and_turn_separately() {
        assert_eq!(nearest_action(0.0, 0.0, 1.0), STAND_STILL);
        assert_eq!(nearest_action(1.0, 0.0, 1.0), 22);
        assert_eq!(nearest_action(2.0, 0.0, 2.0), 22);
        // 0.7 of v_pref is nearer 0.5 than 1.0; π/10 is nearer π/12 than π/8.
        let k = nearest_action(0.7, PI / 10.0, 1.0) as usize;
        assert_eq!(ACTIONS[k].speed_factor, 0.5);
        assert_eq!(ACTIONS[k].turn, PI / 12.0);
        // Beyond the largest turn: the largest turn; v_pref 0: stand still.
        assert_eq!(
            ACTIONS[nearest_action(1.0, -3.0, 1.0) as usize].turn,
            -PI / 6.0
        );
        assert_eq!(nearest_action(1.0, 0.0, 0.0), STAND_STILL);
    }

    #[test]
    fn every_ga3c_action_is_one_of_the_27_exactly() {
        for (k, &(factor, turn)) in ga3c::ACTIONS.iter().enumerate() {
            let a = ACTIONS[ga3c_action(k) as usize];
            assert_eq!((a.speed_factor, a.turn), (factor, turn), "GA3C action {k}");
        }
    }

    #[test]
    fn intents_replace_only_the_known_neighbours_velocities() {
        let mut o = Observation {
            neighbor_count: 2,
            ..Observation::default()
        };
        o.neighbors[0].id = 1;
        o.neighbors[0].velocity = [0.5, 0.0];
        o.neighbors[1].id = 2;
        o.neighbors[1].velocity = [0.0, 0.5];
        // Agent 1 intended full speed straight on, heading +y; agent 2's intent is unknown.
        let v = action_velocity(22, std::f32::consts::FRAC_PI_2, 1.0);
        assert!(v[0].abs() < 1e-6 && (v[1] - 1.0).abs() < 1e-6, "{v:?}");
        let p = with_intents(&o, |id| (id == 1).then_some(v));
        assert_eq!(p.neighbors[0].velocity, v);
        assert_eq!(p.neighbors[1].velocity, [0.0, 0.5]);
        assert_eq!(action_velocity(STAND_STILL, 1.0, 1.0), [0.0, 0.0]);
    }

    #[test]
    fn progress_is_the_actions_velocity_along_the_goal_direction() {
        let mut o = Observation::default();
        o.ego.position = [1.0, 1.0];
        o.ego.goal = [1.0, 5.0];
        o.ego.heading = std::f32::consts::FRAC_PI_2;
        o.ego.v_pref = 2.0;
        // Full speed straight on (heading +y, the goal's way): 1.
        assert!((progress(&o, 22) - 1.0).abs() < 1e-6);
        // Standing still: 0. Half speed with the largest left turn (π/6 off the goal line).
        assert_eq!(progress(&o, STAND_STILL), 0.0);
        let k = (0..NUM_ACTIONS as u8)
            .find(|&k| {
                ACTIONS[k as usize].speed_factor == 0.5 && ACTIONS[k as usize].turn == PI / 6.0
            })
            .unwrap();
        assert!((progress(&o, k) - 0.5 * (PI / 6.0).cos()).abs() < 1e-6);
        // Heading away from the goal: negative. On the goal: 0.
        o.ego.heading = -std::f32::consts::FRAC_PI_2;
        assert!((progress(&o, 22) + 1.0).abs() < 1e-6);
        o.ego.goal = o.ego.position;
        assert_eq!(progress(&o, 22), 0.0);
    }

    #[test]
    fn interpolated_target_has_the_commands_mean_speed_and_turn() {
        let mean = |t: &[f32; NUM_ACTIONS]| {
            let total: f64 = t.iter().map(|&p| f64::from(p)).sum();
            let speed: f64 = (0..NUM_ACTIONS)
                .map(|k| f64::from(t[k]) * ACTIONS[k].speed_factor)
                .sum();
            let turn: f64 = (0..NUM_ACTIONS)
                .map(|k| f64::from(t[k]) * ACTIONS[k].turn)
                .sum();
            (total, speed, turn)
        };
        // A quarter of v_pref straight on: half standing still, half at half speed.
        let t = interpolated_target(0.5, 0.0, 2.0);
        assert_eq!(t[usize::from(STAND_STILL)], 0.5);
        assert_eq!(t[13], 0.5);
        assert_eq!(ACTIONS[13].speed_factor, 0.5);
        assert_eq!(ACTIONS[13].turn, 0.0);
        assert_eq!(t.iter().filter(|&&p| p > 0.0).count(), 2);
        // Between two speeds and two turns: four actions, the command's mean exactly.
        let (speed, turn) = (0.8, 0.3);
        let t = interpolated_target(speed, turn, 1.0);
        let (total, s, w) = mean(&t);
        assert!((total - 1.0).abs() < 1e-6, "{total}");
        assert!((s - speed).abs() < 1e-6, "{s}");
        assert!((w - turn).abs() < 1e-6, "{w}");
        assert_eq!(t.iter().filter(|&&p| p > 0.0).count(), 4);
        // On a table entry: one-hot on it, as nearest_action. Beyond the table: clamped.
        assert_eq!(
            interpolated_target(1.0, PI / 8.0, 1.0),
            one_hot(nearest_action(1.0, PI / 8.0, 1.0))
        );
        assert_eq!(
            interpolated_target(3.0, -1.0, 1.0),
            one_hot(nearest_action(1.0, -PI / 6.0, 1.0))
        );
        assert_eq!(interpolated_target(1.0, 0.0, 0.0), one_hot(STAND_STILL));
    }

    #[test]
    fn draw_index_lays_the_probabilities_end_to_end() {
        let p = [0.0, 0.25, 0.0, 0.75, 0.0];
        assert_eq!(draw_index(&p, 0.0), 1);
        assert_eq!(draw_index(&p, 0.2499), 1);
        assert_eq!(draw_index(&p, 0.25), 3);
        assert_eq!(draw_index(&p, 0.9999), 3);
        // Mass that rounds short of 1: the last index with mass, never an empty one.
        assert_eq!(draw_index(&[0.3, 0.3, 0.0], 0.9), 1);
    }

    #[test]
    fn nearest_obstacle_measures_from_the_centre_corner() {
        let mut occ = [0u8; MAP_LEN];
        assert_eq!(nearest_obstacle(&occ), None);
        // The cell just right of the centre, one row up: touching the centre corner.
        occ[14 * MAP_CELLS + 15] = 1;
        assert_eq!(nearest_obstacle(&occ), Some(0.0));
        let mut occ = [0u8; MAP_LEN];
        // Five cells to the right of the centre on the centre row: 0.5 m away.
        occ[15 * MAP_CELLS + 20] = 1;
        let d = nearest_obstacle(&occ).unwrap();
        assert!((d - 0.5).abs() < 1e-12, "{d}");
        // Diagonal corner cell: gap (14, 14) cells.
        let mut occ = [0u8; MAP_LEN];
        occ[0] = 1;
        let d = nearest_obstacle(&occ).unwrap();
        assert!((d - 1.4 * 2f64.sqrt()).abs() < 1e-12, "{d}");
    }
}
