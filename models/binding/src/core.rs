//! Many episodes stepped side by side, without Python: what [`crate::BatchEnv`] wraps.
//!
//! Row `r = env * agents + agent` of every array is agent `agent` of environment `env`. Each
//! environment runs one built-in scenario (`scenarios[env % scenarios.len()]`); episode `k` of
//! environment `env` uses the scenario seed `seed + env + k * n_envs` (wrapping), so two
//! batches made with the same arguments produce identical arrays, and no two episodes of one
//! batch share a seed. When every agent of an environment is final (arrived, collided or timed
//! out) the environment restarts at once with its next seed; the observation returned for its
//! rows is then the first one of the new episode (tick 0).
//!
//! Features come from [`murmur_agent::Features`] applied to the observations of
//! [`World::observe_all`]; actions go through [`Decision::discrete`] and [`Decision::to_action`]
//! exactly as an agent process would send them; rewards are [`murmur_world::reward::reward`].

use murmur_agent::teacher::TeacherBatch;
use murmur_agent::{Decision, FLAT_LEN, Features, Settled, settle};
use murmur_protocol::{
    AgentStatus, DEFAULT_COMM_DEADLINE_MS, MAX_AGENTS, MAX_NEIGHBORS, NUM_ACTIONS, Observation,
};
use murmur_world::reward::{RewardInput, RewardTerms, RewardWeights, reward_weighted};
use murmur_world::scenario::{BUILTIN_NAMES, ScenarioOptions, builtin};
use murmur_world::{Channel, ChannelConfig, Command, Scenario, Sensing, SensingConfig, World};
use std::borrow::Cow;

/// Names of the reward components, in the column order of [`StepOut::terms`].
pub const REWARD_TERMS: [&str; 8] = [
    "goal",
    "progress",
    "collision",
    "proximity",
    "action",
    "comm",
    "detour",
    "total",
];

/// How a batch is built.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchConfig {
    /// Built-in scenario names; environment `e` runs `scenarios[e % len]`.
    pub scenarios: Vec<String>,
    pub n_envs: usize,
    /// Agents per environment (the same for every environment, so rows are fixed).
    pub agents: usize,
    pub seed: u64,
    /// Episode limit override (default: the scenario's, 500 ticks).
    pub max_ticks: Option<u32>,
    /// Robot radius and preferred speed overrides (default: the scenario's).
    pub radius: Option<f64>,
    pub speed: Option<f64>,
    /// Radio channels (`--channel` values: presets, `drop:P`, `disk:M`, TOML files);
    /// environment `e` uses `channels[e % len]`, seeded by its episode's seed. Empty: ideal.
    pub channels: Vec<String>,
    /// What the robots sense of each other (`--sensing` values: presets or a TOML file), for
    /// every environment of the batch, noise seeded by its episode's seed. The teacher is
    /// privileged: it always observes through `full` ([`BatchCore::teacher_view`]).
    pub sensing: String,
    /// How the reward weighs eq. (6)'s terms ([`RewardWeights::PAPER`] = as published).
    pub reward: RewardWeights,
    /// The deployed collision shield's margin, metres ([`murmur_agent::shield`]), or `None`.
    /// With a margin, every active row's action passes the shield before the world applies it,
    /// as it would in an agent process: training then learns on the dynamics it is deployed
    /// with, and the reward (turning cost included) is that of the executed action.
    pub shield_margin: Option<f64>,
    /// Subgoals along grid routes in every observation ([`murmur_world::route`]), as
    /// `murmur eval --subgoals` shows them.
    pub subgoals: bool,
}

/// One finished episode, reported once when its environment restarts.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSummary {
    pub env: usize,
    pub scenario: String,
    pub seed: u64,
    pub agents: usize,
    pub ticks: u32,
    pub arrived: usize,
    pub collided: usize,
    pub timed_out: usize,
    /// Mean over agents of the undiscounted sum of eq. (6).
    pub mean_return: f64,
    /// Links requested, and what broadcast would have requested, over the episode.
    pub requests: u64,
    pub broadcast: u64,
    /// Mean path length / straight line over arrived agents (NaN if none arrived).
    pub path_ratio: f64,
    /// Mean ticks to goal over arrived agents (NaN if none arrived).
    pub tg_agent: f64,
}

/// Where the observation arrays of all rows go (`n_rows` = `n_envs * agents`).
pub struct ObsOut<'a> {
    /// `[n_rows, FLAT_LEN]`, the flat features of `murmur_agent`.
    pub features: &'a mut [f32],
    /// `[n_rows, MAX_NEIGHBORS]`: row index of each observed neighbour (the observation's
    /// neighbour order, nearest first), −1 past the neighbour count.
    pub nbr_rows: &'a mut [i64],
    /// `[n_rows]`: number of observed neighbours.
    pub nbr_count: &'a mut [i32],
    /// `[n_rows]`: the observation's `AgentStatus` as an integer (0 = active).
    pub status: &'a mut [i32],
    /// `[n_rows]`: the observation's tick (0 = first observation of an episode).
    pub tick: &'a mut [i32],
    /// `[n_rows, MAX_NEIGHBORS]`: a request to that neighbour would be answered in time
    /// (the channel's verdict settled against the default comm deadline, as in-process).
    pub nbr_delivered: &'a mut [bool],
    /// `[n_rows]`: most requests the row's radio carries this tick (`i32::MAX`: no cap);
    /// the first ones in slot order go out.
    pub link_budget: &'a mut [i32],
}

/// Where the per-step results go.
pub struct StepOut<'a> {
    /// `[n_rows]`: eq. (6) for rows that were active before the step, else 0.
    pub reward: &'a mut [f32],
    /// `[n_rows, 8]`: the components of [`REWARD_TERMS`] (0 for rows that did not act).
    pub terms: &'a mut [f32],
    /// `[n_rows]`: the row was active before the step (it acted and got a reward).
    pub acted: &'a mut [bool],
    /// `[n_rows]`: the row's episode ended for it in this step (arrived, collided, timed out).
    pub done: &'a mut [bool],
    /// `[n_rows]`: status after the step, before any restart.
    pub outcome: &'a mut [i32],
    /// `[n_envs]`: the environment finished and restarted with its next seed.
    pub env_reset: &'a mut [bool],
    /// `[n_rows]`: the action the world applied (the given one unless the shield replaced it;
    /// the given one for rows that did not act).
    pub executed: &'a mut [i64],
    /// `[n_rows]`: the shield replaced the given action.
    pub overrode: &'a mut [bool],
    /// Rows of the environments that restarted, and their final observation's flat features
    /// (`[final_rows.len(), FLAT_LEN]`): the state each agent ended in, which the restart
    /// replaced in the observation arrays. Cleared at the start of the step.
    pub final_rows: &'a mut Vec<i64>,
    pub final_features: &'a mut Vec<f32>,
}

struct Slot {
    scenario: String,
    world: World,
    seed: u64,
    /// Index `k` of the running episode in this environment.
    episode: u64,
    obs: Vec<Observation>,
    returns: Vec<f64>,
    /// Each agent's d_0 of eq. (6): [`World::initial_goal_distance`] (along its route with
    /// subgoals on), fixed for the episode.
    d0: Vec<f64>,
    /// Each agent's [`World::goal_distance`] now: the last step's "after" is the next one's
    /// "before", so a route's subgoal is not searched again for it.
    distance: Vec<f64>,
    requests: u64,
    broadcast: u64,
    /// The privileged teacher's intended velocities: (world tick, one per agent), the newest
    /// and the one before (a second teacher call in one tick must still find tick t − 1's).
    intents: [Option<(u32, Vec<[f32; 2]>)>; 2],
}

/// The batch of environments.
pub struct BatchCore {
    cfg: BatchConfig,
    /// `cfg.channels` resolved (one ideal channel when none is given).
    channels: Vec<ChannelConfig>,
    /// `cfg.sensing` resolved.
    sensing: SensingConfig,
    slots: Vec<Slot>,
    finished: Vec<EpisodeSummary>,
    features: Features,
}

fn scenario_for(cfg: &BatchConfig, name: &str, seed: u64) -> Result<Scenario, String> {
    let opts = ScenarioOptions {
        agents: Some(cfg.agents),
        radius: cfg.radius,
        speed: cfg.speed,
        offset: None,
        seed,
        subgoals: cfg.subgoals,
    };
    let mut s = builtin(name, &opts).map_err(|e| e.to_string())?;
    if let Some(t) = cfg.max_ticks {
        s.max_ticks = t;
    }
    s.validate().map_err(|e| e.to_string())?;
    if s.agents.len() != cfg.agents {
        return Err(format!(
            "scenario `{name}` made {} agents, expected {}",
            s.agents.len(),
            cfg.agents
        ));
    }
    Ok(s)
}

impl BatchCore {
    /// Checks the configuration and starts episode 0 of every environment.
    pub fn new(cfg: BatchConfig) -> Result<Self, String> {
        if cfg.scenarios.is_empty() {
            return Err("scenarios: need at least one scenario name".into());
        }
        for s in &cfg.scenarios {
            if !BUILTIN_NAMES.contains(&s.as_str()) {
                return Err(format!(
                    "scenarios: unknown scenario `{s}`; expected one of {}",
                    BUILTIN_NAMES.join(", ")
                ));
            }
            if s.starts_with("pair-") && cfg.agents != 2 {
                return Err(format!(
                    "agents = {}: `{s}` has exactly 2 agents",
                    cfg.agents
                ));
            }
        }
        if cfg.n_envs == 0 {
            return Err("n_envs = 0: need at least one environment".into());
        }
        if cfg.agents == 0 || cfg.agents > MAX_AGENTS {
            return Err(format!(
                "agents = {}: must be in 1..={MAX_AGENTS}",
                cfg.agents
            ));
        }
        if cfg.max_ticks == Some(0) {
            return Err("max_ticks = 0: must be > 0".into());
        }
        if let Some(e) = cfg
            .shield_margin
            .and_then(murmur_agent::shield::margin_error)
        {
            return Err(e);
        }
        let w = &cfg.reward;
        for (name, v) in [
            ("proximity_scale", w.proximity),
            ("action_scale", w.action),
            ("collision_scale", w.collision),
            ("detour_scale", w.detour),
            ("comm_scale", w.comm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                let paper = if name == "detour_scale" { 0.0 } else { 1.0 };
                return Err(format!(
                    "{name} = {v}: must be a finite number >= 0 ({paper:.1} = eq. (6))"
                ));
            }
        }
        let mut channels = cfg
            .channels
            .iter()
            .map(|c| ChannelConfig::resolve(c).map_err(|e| format!("channels: {c}: {e}")))
            .collect::<Result<Vec<_>, _>>()?;
        if channels.is_empty() {
            channels.push(ChannelConfig::ideal());
        }
        let sensing = SensingConfig::resolve(&cfg.sensing)
            .map_err(|e| format!("sensing = {}: {e}", cfg.sensing))?;
        let mut core = Self {
            channels,
            sensing,
            slots: Vec::with_capacity(cfg.n_envs),
            cfg,
            finished: Vec::new(),
            features: Features::default(),
        };
        for e in 0..core.cfg.n_envs {
            let name = core.cfg.scenarios[e % core.cfg.scenarios.len()].clone();
            let slot = core.start(e, name, 0)?;
            core.slots.push(slot);
        }
        Ok(core)
    }

    pub fn config(&self) -> &BatchConfig {
        &self.cfg
    }

    pub fn n_rows(&self) -> usize {
        self.cfg.n_envs * self.cfg.agents
    }

    /// Scenario seed of episode `k` of environment `env`.
    pub fn episode_seed(&self, env: usize, k: u64) -> u64 {
        self.cfg
            .seed
            .wrapping_add(env as u64)
            .wrapping_add(k.wrapping_mul(self.cfg.n_envs as u64))
    }

    /// Builds episode `k` (or the first later one whose scenario can be placed) of `env`.
    fn start(&self, env: usize, scenario: String, mut k: u64) -> Result<Slot, String> {
        let mut last_err = String::new();
        for _ in 0..1000 {
            let seed = self.episode_seed(env, k);
            match scenario_for(&self.cfg, &scenario, seed) {
                Ok(s) => {
                    let channel = self.channels[env % self.channels.len()].clone();
                    let world = World::new(&s)
                        .with_channel(Channel::new(channel, seed))
                        .with_sensing(Sensing::new(self.sensing.clone(), seed));
                    let mut obs = Vec::new();
                    world.observe_all(&mut obs);
                    return Ok(Slot {
                        scenario,
                        seed,
                        episode: k,
                        returns: vec![0.0; world.agents.len()],
                        d0: (0..world.agents.len())
                            .map(|i| world.initial_goal_distance(i))
                            .collect(),
                        distance: (0..world.agents.len())
                            .map(|i| world.goal_distance(i))
                            .collect(),
                        world,
                        obs,
                        requests: 0,
                        broadcast: 0,
                        intents: [None, None],
                    });
                }
                Err(e) => last_err = e,
            }
            k += 1;
        }
        Err(format!(
            "environment {env}: no placeable `{scenario}` episode in 1000 seeds: {last_err}"
        ))
    }

    /// Restarts the environments. With `seed`: every environment from episode 0 of that base
    /// seed. Without: every environment that has been stepped moves on to its next episode;
    /// one still at tick 0 (just built, or just restarted) keeps its fresh episode, so
    /// `reset()` right after construction is episode 0. Unfinished episodes are not reported.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<(), String> {
        if let Some(s) = seed {
            self.cfg.seed = s;
        }
        for e in 0..self.slots.len() {
            let k = match seed {
                Some(_) => 0,
                None if self.slots[e].world.tick == 0 => continue,
                None => self.slots[e].episode + 1,
            };
            let name = self.slots[e].scenario.clone();
            self.slots[e] = self.start(e, name, k)?;
        }
        Ok(())
    }

    /// The observation of row `row` as the world would publish it.
    pub fn observation(&self, row: usize) -> &Observation {
        let a = self.cfg.agents;
        &self.slots[row / a].obs[row % a]
    }

    /// The world of environment `env` (positions, goals, statuses).
    pub fn world(&self, env: usize) -> &World {
        &self.slots[env].world
    }

    pub fn scenario_name(&self, env: usize) -> &str {
        &self.slots[env].scenario
    }

    /// The teacher's action (an index into the 27 actions) for every row's current
    /// observation, in row order, with one GA3C-CADRL network call for the whole batch
    /// ([`TeacherBatch::labels`]); rows whose episode is over get "stand still". This is the
    /// label of DAgger: whatever action the student then takes, the state it visits is labelled
    /// with what the teacher would have done there.
    pub fn teacher_actions(&self, teacher: &mut TeacherBatch) -> Result<Vec<u8>, String> {
        let view = self.teacher_view();
        let all: Vec<&Observation> = view.iter().map(|o| &**o).collect();
        let shares = self.shares_for(teacher, &view);
        teacher
            .labels(&all, &shares)
            .map_err(|e| format!("teacher: {e}"))
    }

    /// Every row's observation as the privileged teacher sees it: through `full` sensing, so it
    /// sees every robot within 8 m, walls or not, exactly; the student's own observation when
    /// the batch's sensing is `full`. A student that senses through `lidar` can match such a
    /// teacher where a hidden robot matters only by asking a neighbour who sees it.
    pub fn teacher_view(&self) -> Vec<Cow<'_, Observation>> {
        if self.sensing.is_full() {
            return self
                .slots
                .iter()
                .flat_map(|s| &s.obs)
                .map(Cow::Borrowed)
                .collect();
        }
        let full = Sensing::default();
        let mut out = Vec::with_capacity(self.n_rows());
        for slot in &self.slots {
            let bodies = slot.world.bodies();
            for (i, o) in slot.obs.iter().enumerate() {
                let mut seen = *o;
                slot.world.observe_with(i, &bodies, &full, &mut seen);
                // Keep what is not about the neighbours as the student's (the same values).
                seen.status = o.status;
                out.push(Cow::Owned(seen));
            }
        }
        out
    }

    /// Every row's shares of avoiding each of its neighbours for the right-of-way teacher
    /// (`teacher-priority`), empty for the other teachers. Privileged: the goal distances come
    /// from the neighbours' own observations, exactly what their intent messages carry
    /// (`murmur_agent::orca_intent::intent_message`), without the tick of delay a reply has.
    /// `view` is [`BatchCore::teacher_view`]: the shares follow its neighbour order.
    fn shares_for(&self, teacher: &TeacherBatch, view: &[Cow<'_, Observation>]) -> Vec<Vec<f64>> {
        if teacher.options().crowd == murmur_agent::teacher::Crowd::OrcaPriority {
            self.right_of_way(view)
        } else {
            Vec::new()
        }
    }

    /// Every row's shares of avoiding each of its neighbours by right of way, in row and
    /// neighbour order (see [`BatchCore::shares_for`]).
    fn right_of_way(&self, view: &[Cow<'_, Observation>]) -> Vec<Vec<f64>> {
        use murmur_agent::orca_intent::{intent_message, right_of_way_shares_from};
        let mut out = Vec::with_capacity(self.n_rows());
        for env in view.chunks(self.cfg.agents) {
            // What each agent's message says, once per agent: through the message, so its
            // f32 rounding is the deployed one.
            let said: Vec<f32> = env.iter().map(|o| intent_message(o)[5]).collect();
            for o in env {
                let mut shares = Vec::with_capacity(o.neighbors().len());
                right_of_way_shares_from(o, |id| said.get(id as usize).copied(), &mut shares);
                out.push(shares);
            }
        }
        out
    }

    /// The teacher's distribution over the 27 actions for every row, flat `[n_rows * 27]`
    /// ([`TeacherBatch::targets`]; its argmax is [`BatchCore::teacher_actions`]).
    ///
    /// With `intents`, the teacher is privileged: each neighbour's observed velocity is
    /// replaced by the velocity the teacher chose for that neighbour at the previous tick of
    /// the same episode ([`murmur_agent::teacher::with_intents`]; none at an episode's first
    /// tick). What the student can learn of it is exactly what the neighbour could have put in
    /// its message of the previous tick (architecture §2: replies carry the previous tick's message).
    pub fn teacher_targets(
        &mut self,
        teacher: &mut TeacherBatch,
        intents: bool,
    ) -> Result<Vec<f32>, String> {
        use murmur_agent::teacher::{action_velocity, with_intents};
        let view = self.teacher_view();
        let shares = self.shares_for(teacher, &view);
        if !intents {
            let all: Vec<&Observation> = view.iter().map(|o| &**o).collect();
            let t = teacher
                .targets_sharing(&all, &shares)
                .map_err(|e| format!("teacher: {e}"))?;
            return Ok(t.into_iter().flatten().collect());
        }
        let mut seen: Vec<Observation> = Vec::with_capacity(self.n_rows());
        let a = self.cfg.agents;
        for (e, slot) in self.slots.iter().enumerate() {
            let tick = slot.world.tick;
            let prev = slot
                .intents
                .iter()
                .flatten()
                .find(|(t, _)| tick > 0 && *t + 1 == tick)
                .map(|(_, v)| v);
            for o in &view[e * a..(e + 1) * a] {
                seen.push(match prev {
                    Some(v) => with_intents(o, |id| v.get(id as usize).copied()),
                    None => **o,
                });
            }
        }
        let refs: Vec<&Observation> = seen.iter().collect();
        let t = teacher
            .targets_sharing(&refs, &shares)
            .map_err(|e| format!("teacher: {e}"))?;
        for (e, slot) in self.slots.iter_mut().enumerate() {
            let tick = slot.world.tick;
            let new: Vec<[f32; 2]> = slot
                .obs
                .iter()
                .enumerate()
                .map(|(i, o)| {
                    let k = murmur_agent::policy::argmax(&t[e * a + i]) as u8;
                    action_velocity(k, o.ego.heading, o.ego.v_pref)
                })
                .collect();
            if slot.intents[0].as_ref().is_some_and(|(t0, _)| *t0 != tick) {
                slot.intents[1] = slot.intents[0].take();
            }
            slot.intents[0] = Some((tick, new));
        }
        Ok(t.into_iter().flatten().collect())
    }

    /// Writes every row's current observation arrays.
    pub fn write_obs(&mut self, out: ObsOut<'_>) -> Result<(), String> {
        let n = self.n_rows();
        check_len("features", out.features.len(), n * FLAT_LEN)?;
        check_len("nbr_rows", out.nbr_rows.len(), n * MAX_NEIGHBORS)?;
        check_len("nbr_count", out.nbr_count.len(), n)?;
        check_len("status", out.status.len(), n)?;
        check_len("tick", out.tick.len(), n)?;
        check_len("nbr_delivered", out.nbr_delivered.len(), n * MAX_NEIGHBORS)?;
        check_len("link_budget", out.link_budget.len(), n)?;
        let deadline_us = (DEFAULT_COMM_DEADLINE_MS * 1000) as u32;
        let a = self.cfg.agents;
        for (e, slot) in self.slots.iter().enumerate() {
            for (i, obs) in slot.obs.iter().enumerate() {
                let row = e * a + i;
                self.features
                    .write_into(obs)
                    .map_err(|err| format!("env {e} agent {i}: {err}"))?;
                self.features
                    .write_flat(&mut out.features[row * FLAT_LEN..(row + 1) * FLAT_LEN])
                    .map_err(|err| err.to_string())?;
                let ids = &mut out.nbr_rows[row * MAX_NEIGHBORS..(row + 1) * MAX_NEIGHBORS];
                ids.fill(-1);
                for (slot_k, nb) in obs.neighbors().iter().enumerate() {
                    ids[slot_k] = (e * a + nb.id as usize) as i64;
                }
                let heard = &mut out.nbr_delivered[row * MAX_NEIGHBORS..(row + 1) * MAX_NEIGHBORS];
                for (k, h) in heard.iter_mut().enumerate() {
                    *h = k < obs.neighbors().len()
                        && settle(obs.links[k], deadline_us) == Settled::Answered;
                }
                out.link_budget[row] = i32::try_from(obs.link_budget).unwrap_or(i32::MAX);
                out.nbr_count[row] = obs.neighbors().len() as i32;
                out.status[row] = obs.status as i32;
                out.tick[row] = obs.tick as i32;
            }
        }
        Ok(())
    }

    /// One tick of every environment. `actions[row]` indexes the protocol's 27 actions;
    /// `links[row]` is the number of messages the row requests this tick (0 ..= its neighbour
    /// count), used for the communication term. Both are ignored for rows that are not active.
    /// A batch with a shield margin needs [`Self::step_with`] and the policy's scores.
    pub fn step(&mut self, actions: &[i64], links: &[i64], out: StepOut<'_>) -> Result<(), String> {
        self.step_with(actions, links, None, out)
    }

    /// [`Self::step`] with the policy's `scores` (`[n_rows, 27]`, higher is better: logits),
    /// which the shield of a batch with `shield_margin` ranks its safe actions by; ignored
    /// without a margin.
    pub fn step_with(
        &mut self,
        actions: &[i64],
        links: &[i64],
        scores: Option<&[f32]>,
        out: StepOut<'_>,
    ) -> Result<(), String> {
        let n = self.n_rows();
        let a = self.cfg.agents;
        check_len("actions", actions.len(), n)?;
        check_len("links", links.len(), n)?;
        let shield = match (self.cfg.shield_margin, scores) {
            (None, _) => None,
            (Some(_), None) => {
                return Err(
                    "scores: a batch with a shield margin needs the policy's scores".into(),
                );
            }
            (Some(m), Some(sc)) => {
                check_len("scores", sc.len(), n * NUM_ACTIONS)?;
                if let Some(k) = sc.iter().position(|v| v.is_nan()) {
                    return Err(format!(
                        "scores[{}, {}] = NaN",
                        k / NUM_ACTIONS,
                        k % NUM_ACTIONS
                    ));
                }
                Some((m, sc))
            }
        };
        check_len("executed", out.executed.len(), n)?;
        check_len("overrode", out.overrode.len(), n)?;
        check_len("reward", out.reward.len(), n)?;
        check_len("terms", out.terms.len(), n * REWARD_TERMS.len())?;
        check_len("acted", out.acted.len(), n)?;
        check_len("done", out.done.len(), n)?;
        check_len("outcome", out.outcome.len(), n)?;
        check_len("env_reset", out.env_reset.len(), self.cfg.n_envs)?;
        // Validate everything before moving anything, so an error leaves the batch unchanged.
        for (e, slot) in self.slots.iter().enumerate() {
            for (i, obs) in slot.obs.iter().enumerate() {
                let row = e * a + i;
                if slot.world.agents[i].status != AgentStatus::Active {
                    continue;
                }
                let (act, l) = (actions[row], links[row]);
                if !(0..NUM_ACTIONS as i64).contains(&act) {
                    return Err(format!(
                        "actions[{row}] = {act}: must be in 0..{NUM_ACTIONS}"
                    ));
                }
                let count = obs.neighbors().len() as i64;
                if !(0..=count).contains(&l) {
                    return Err(format!(
                        "links[{row}] = {l}: must be in 0..={count} (the row's neighbour count)"
                    ));
                }
            }
        }
        out.final_rows.clear();
        out.final_features.clear();
        let mut commands = Vec::with_capacity(a);
        for e in 0..self.slots.len() {
            let slot = &mut self.slots[e];
            commands.clear();
            let mut active_before = vec![false; a];
            for (i, obs) in slot.obs.iter().enumerate() {
                let row = e * a + i;
                active_before[i] = slot.world.agents[i].status == AgentStatus::Active;
                if !active_before[i] {
                    out.executed[row] = actions[row];
                    out.overrode[row] = false;
                    commands.push(None);
                    continue;
                }
                // Exactly what an agent process sends and the world applies.
                let mut act = actions[row] as usize;
                out.overrode[row] = false;
                if let Some((margin, sc)) = shield {
                    let row_scores: &[f32; NUM_ACTIONS] = sc
                        [row * NUM_ACTIONS..(row + 1) * NUM_ACTIONS]
                        .try_into()
                        .map_err(|_| format!("scores[{row}]: not {NUM_ACTIONS} values"))?;
                    let c = murmur_agent::shield::choose_from(obs, row_scores, act, margin);
                    act = c.index;
                    out.overrode[row] = c.overrode;
                }
                out.executed[row] = act as i64;
                let decision = Decision::discrete(obs, act as u8)
                    .ok_or_else(|| format!("actions[{row}]: not an action index"))?;
                let wire = decision.to_action(obs);
                commands.push(Some(Command::from(&wire)));
                slot.requests += links[row] as u64;
                slot.broadcast += obs.neighbors().len() as u64;
            }
            let events = slot.world.step(&commands);
            for i in 0..a {
                let row = e * a + i;
                let st = &slot.world.agents[i];
                out.outcome[row] = st.status as i32;
                out.acted[row] = active_before[i];
                let terms_row =
                    &mut out.terms[row * REWARD_TERMS.len()..(row + 1) * REWARD_TERMS.len()];
                if !active_before[i] {
                    out.reward[row] = 0.0;
                    out.done[row] = false;
                    terms_row.fill(0.0);
                    continue;
                }
                let ev = &events[i];
                // Progress as World::goal_distance measures it: along the route with subgoals,
                // else straight (then it equals the events' goal distances exactly).
                let before = slot.distance[i];
                let after = slot.world.goal_distance(i);
                slot.distance[i] = after;
                let t: RewardTerms = reward_weighted(
                    &RewardInput {
                        arrived: ev.arrived,
                        collided: ev.collided,
                        goal_distance_before: before,
                        goal_distance_after: after,
                        initial_goal_distance: slot.d0[i],
                        turn: ev.turn,
                        requests: links[row] as u32,
                        obstacle_clearance: slot.world.obstacle_clearance(i),
                        moved: ev.moved,
                    },
                    &self.cfg.reward,
                );
                out.reward[row] = t.total as f32;
                for (dst, v) in terms_row.iter_mut().zip([
                    t.goal,
                    t.progress,
                    t.collision,
                    t.proximity,
                    t.action,
                    t.comm,
                    t.detour,
                    t.total,
                ]) {
                    *dst = v as f32;
                }
                out.done[row] = st.status.is_final();
                slot.returns[i] += t.total;
            }
            out.env_reset[e] = slot.world.is_done();
            slot.world.observe_all(&mut slot.obs);
            if out.env_reset[e] {
                for (i, obs) in slot.obs.iter().enumerate() {
                    self.features
                        .write_into(obs)
                        .map_err(|err| format!("env {e} agent {i}: {err}"))?;
                    out.final_rows.push((e * a + i) as i64);
                    out.final_features
                        .extend_from_slice(&self.features.to_flat());
                }
                let summary = summarize(e, &self.slots[e]);
                self.finished.push(summary);
                let (name, k) = (self.slots[e].scenario.clone(), self.slots[e].episode + 1);
                self.slots[e] = self.start(e, name, k)?;
            }
        }
        Ok(())
    }

    /// Episodes finished since the last call, in the order they finished.
    pub fn pop_episodes(&mut self) -> Vec<EpisodeSummary> {
        std::mem::take(&mut self.finished)
    }
}

fn summarize(env: usize, slot: &Slot) -> EpisodeSummary {
    let w = &slot.world;
    let count = |s: AgentStatus| w.agents.iter().filter(|a| a.status == s).count();
    let arrived: Vec<_> = w
        .agents
        .iter()
        .filter(|a| a.status == AgentStatus::Arrived)
        .collect();
    let mean = |xs: Vec<f64>| {
        if xs.is_empty() {
            f64::NAN
        } else {
            xs.iter().sum::<f64>() / xs.len() as f64
        }
    };
    EpisodeSummary {
        env,
        scenario: slot.scenario.clone(),
        seed: slot.seed,
        agents: w.agents.len(),
        ticks: w.tick,
        arrived: arrived.len(),
        collided: count(AgentStatus::Collided),
        timed_out: count(AgentStatus::TimedOut),
        mean_return: slot.returns.iter().sum::<f64>() / slot.returns.len().max(1) as f64,
        requests: slot.requests,
        broadcast: slot.broadcast,
        path_ratio: mean(
            arrived
                .iter()
                .filter(|a| (a.goal - a.start).norm() > 0.0)
                .map(|a| a.path_length / (a.goal - a.start).norm())
                .collect(),
        ),
        tg_agent: mean(
            arrived
                .iter()
                .filter_map(|a| a.final_tick)
                .map(f64::from)
                .collect(),
        ),
    }
}

fn check_len(name: &str, found: usize, expected: usize) -> Result<(), String> {
    if found == expected {
        Ok(())
    } else {
        Err(format!("{name}: length {found}, expected {expected}"))
    }
}

/// Owned arrays for one observation of the whole batch (what the binding hands to NumPy).
#[derive(Debug, Clone, PartialEq)]
pub struct ObsArrays {
    pub features: Vec<f32>,
    pub nbr_rows: Vec<i64>,
    pub nbr_count: Vec<i32>,
    pub status: Vec<i32>,
    pub tick: Vec<i32>,
    pub nbr_delivered: Vec<bool>,
    pub link_budget: Vec<i32>,
}

impl ObsArrays {
    pub fn new(n_rows: usize) -> Self {
        Self {
            features: vec![0.0; n_rows * FLAT_LEN],
            nbr_rows: vec![-1; n_rows * MAX_NEIGHBORS],
            nbr_count: vec![0; n_rows],
            status: vec![0; n_rows],
            tick: vec![0; n_rows],
            nbr_delivered: vec![false; n_rows * MAX_NEIGHBORS],
            link_budget: vec![0; n_rows],
        }
    }

    pub fn out(&mut self) -> ObsOut<'_> {
        ObsOut {
            features: &mut self.features,
            nbr_rows: &mut self.nbr_rows,
            nbr_count: &mut self.nbr_count,
            status: &mut self.status,
            tick: &mut self.tick,
            nbr_delivered: &mut self.nbr_delivered,
            link_budget: &mut self.link_budget,
        }
    }
}

/// Owned arrays for one step's results.
#[derive(Debug, Clone, PartialEq)]
pub struct StepArrays {
    pub reward: Vec<f32>,
    pub terms: Vec<f32>,
    pub acted: Vec<bool>,
    pub done: Vec<bool>,
    pub outcome: Vec<i32>,
    pub env_reset: Vec<bool>,
    pub executed: Vec<i64>,
    pub overrode: Vec<bool>,
    pub final_rows: Vec<i64>,
    pub final_features: Vec<f32>,
}

impl StepArrays {
    pub fn new(n_rows: usize, n_envs: usize) -> Self {
        Self {
            reward: vec![0.0; n_rows],
            terms: vec![0.0; n_rows * REWARD_TERMS.len()],
            acted: vec![false; n_rows],
            done: vec![false; n_rows],
            outcome: vec![0; n_rows],
            env_reset: vec![false; n_envs],
            executed: vec![0; n_rows],
            overrode: vec![false; n_rows],
            final_rows: Vec::new(),
            final_features: Vec::new(),
        }
    }

    pub fn out(&mut self) -> StepOut<'_> {
        StepOut {
            reward: &mut self.reward,
            terms: &mut self.terms,
            acted: &mut self.acted,
            done: &mut self.done,
            outcome: &mut self.outcome,
            env_reset: &mut self.env_reset,
            executed: &mut self.executed,
            overrode: &mut self.overrode,
            final_rows: &mut self.final_rows,
            final_features: &mut self.final_features,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(seed: u64) -> BatchConfig {
        BatchConfig {
            scenarios: vec!["free".into(), "narrow".into(), "sparse".into()],
            n_envs: 3,
            agents: 3,
            seed,
            max_ticks: Some(40),
            radius: None,
            speed: None,
            channels: Vec::new(),
            sensing: "full".into(),
            reward: RewardWeights::PAPER,
            shield_margin: None,
            subgoals: false,
        }
    }

    #[test]
    fn a_lidar_batch_hides_robots_behind_walls_from_the_student_not_from_its_teacher() {
        let lidar = || BatchConfig {
            scenarios: vec!["blind-t".into(), "doorway".into()],
            n_envs: 2,
            agents: 8,
            sensing: "lidar".into(),
            ..cfg(3)
        };
        let b = BatchCore::new(lidar()).unwrap();
        let view = b.teacher_view();
        let full = BatchCore::new(BatchConfig {
            sensing: "full".into(),
            ..lidar()
        })
        .unwrap();
        let (mut fewer, mut more) = (0, 0);
        for (row, teacher) in view.iter().enumerate() {
            let student = b.observation(row);
            // The privileged view is exactly what full sensing observes of the same tick.
            assert_eq!(&**teacher, full.observation(row), "row {row}");
            let ids = |o: &Observation| o.neighbors().iter().map(|n| n.id).collect::<Vec<_>>();
            assert!(ids(student).iter().all(|id| ids(teacher).contains(id)));
            assert_eq!(student.occupancy, teacher.occupancy);
            fewer += usize::from(student.neighbor_count < teacher.neighbor_count);
            more += usize::from(student.neighbor_count > teacher.neighbor_count);
        }
        assert!(fewer > 0, "the walls hide some robot from someone");
        assert_eq!(more, 0);
        // Under full sensing the teacher sees what the student sees.
        let view = full.teacher_view();
        assert!((0..full.n_rows()).all(|r| &*view[r] == full.observation(r)));
        let bad = BatchCore::new(BatchConfig {
            sensing: "sonar".into(),
            ..cfg(3)
        });
        assert!(
            bad.err()
                .unwrap()
                .starts_with("sensing = sonar: unknown sensing")
        );
    }

    /// Steps a batch at eq. (6)'s weights and one at `weights` alike, with `action` on every
    /// row for `ticks` ticks, and checks that only reward term `term` differs, by `factor`;
    /// returns on how many row-ticks that term was non-zero (so the test shows it was hit).
    fn only_term_scaled(
        weights: RewardWeights,
        action: i64,
        ticks: usize,
        term: usize,
        factor: f32,
    ) -> usize {
        let mut paper = BatchCore::new(cfg(5)).unwrap();
        let mut scaled = BatchCore::new(BatchConfig {
            reward: weights,
            ..cfg(5)
        })
        .unwrap();
        let n = paper.n_rows();
        let (mut sp, mut ss) = (StepArrays::new(n, 3), StepArrays::new(n, 3));
        let k = REWARD_TERMS.len();
        let mut hit = 0;
        for _ in 0..ticks {
            paper.step(&vec![action; n], &vec![0; n], sp.out()).unwrap();
            scaled
                .step(&vec![action; n], &vec![0; n], ss.out())
                .unwrap();
            for row in 0..n {
                let (p, s) = (
                    &sp.terms[row * k..(row + 1) * k],
                    &ss.terms[row * k..(row + 1) * k],
                );
                assert_eq!(s[term], p[term] * factor, "{}", REWARD_TERMS[term]);
                for t in (0..REWARD_TERMS.len() - 1).filter(|&t| t != term) {
                    assert_eq!(s[t], p[t], "term {t}");
                }
                hit += usize::from(p[term] < 0.0);
            }
        }
        hit
    }

    #[test]
    fn the_action_scale_weighs_only_the_turning_cost() {
        // Full speed, turning left by pi/6 (action 26) every tick.
        let weights = RewardWeights {
            action: 4.0,
            ..RewardWeights::PAPER
        };
        let turned = only_term_scaled(weights, 26, 10, 4, 4.0);
        assert!(turned > 0, "the test must turn");
    }

    #[test]
    fn the_detour_scale_prices_only_the_wasted_part_of_each_move() {
        // Full speed, turning by pi/6 every tick: circles, mostly not towards the goal. At
        // eq. (6)'s weights the detour term is 0, so every row's detour is compared with what
        // the row moved and came closer instead.
        let mut paper = BatchCore::new(cfg(5)).unwrap();
        let mut priced = BatchCore::new(BatchConfig {
            reward: RewardWeights {
                detour: 2.0,
                ..RewardWeights::PAPER
            },
            ..cfg(5)
        })
        .unwrap();
        let n = paper.n_rows();
        let (mut sp, mut ss) = (StepArrays::new(n, 3), StepArrays::new(n, 3));
        let k = REWARD_TERMS.len();
        let d = REWARD_TERMS.iter().position(|&t| t == "detour").unwrap();
        let mut wasted = 0;
        for _ in 0..20 {
            paper.step(&vec![26; n], &vec![0; n], sp.out()).unwrap();
            priced.step(&vec![26; n], &vec![0; n], ss.out()).unwrap();
            for row in 0..n {
                let (p, s) = (
                    &sp.terms[row * k..(row + 1) * k],
                    &ss.terms[row * k..(row + 1) * k],
                );
                assert_eq!(p[d], 0.0);
                assert!(s[d] <= 0.0);
                if s[2] == 0.0 {
                    assert!((s[k - 1] - (p[k - 1] + s[d])).abs() < 1e-6, "row {row}");
                }
                wasted += usize::from(s[d] < 0.0);
            }
        }
        assert!(wasted > 0, "the test must waste some motion");
    }

    #[test]
    fn the_comm_scale_weighs_only_the_request_cost() {
        // A circle of 8 where every row asks every neighbour it sees, stepped at eq. (6)'s
        // weights and with requests at a tenth of the cost: only r_c (and the total) differ.
        let circle = || BatchConfig {
            scenarios: vec!["circle".into()],
            agents: 8,
            n_envs: 2,
            ..cfg(3)
        };
        let mut paper = BatchCore::new(circle()).unwrap();
        let mut cheap = BatchCore::new(BatchConfig {
            reward: RewardWeights {
                comm: 0.1,
                ..RewardWeights::PAPER
            },
            ..circle()
        })
        .unwrap();
        let n = paper.n_rows();
        let (mut sp, mut ss) = (StepArrays::new(n, 2), StepArrays::new(n, 2));
        let mut o = ObsArrays::new(n);
        let k = REWARD_TERMS.len();
        let c = REWARD_TERMS.iter().position(|&t| t == "comm").unwrap();
        let mut asked = 0;
        for _ in 0..20 {
            paper.write_obs(o.out()).unwrap();
            let links: Vec<i64> = o.nbr_count.iter().map(|&c| i64::from(c)).collect();
            paper.step(&vec![22; n], &links, sp.out()).unwrap();
            cheap.step(&vec![22; n], &links, ss.out()).unwrap();
            for (row, &asks) in links.iter().enumerate() {
                let (p, s) = (
                    &sp.terms[row * k..(row + 1) * k],
                    &ss.terms[row * k..(row + 1) * k],
                );
                assert!((p[c] + 0.0005 * asks as f32).abs() < 1e-7, "row {row}");
                assert!((s[c] - 0.1 * p[c]).abs() < 1e-7, "row {row}");
                for t in (0..k - 1).filter(|&t| t != c) {
                    assert_eq!(s[t], p[t], "term {t}");
                }
                asked += usize::from(asks > 0);
            }
        }
        assert!(asked > 0, "the test must ask someone");
        let bad = BatchCore::new(BatchConfig {
            reward: RewardWeights {
                comm: -1.0,
                ..RewardWeights::PAPER
            },
            ..cfg(0)
        });
        assert_eq!(
            bad.err().unwrap(),
            "comm_scale = -1: must be a finite number >= 0 (1.0 = eq. (6))"
        );
    }

    #[test]
    fn the_collision_scale_weighs_only_the_collision_penalty() {
        // Everyone at full speed straight on: on these maps some run into walls or each other.
        let weights = RewardWeights {
            collision: 3.0,
            ..RewardWeights::PAPER
        };
        let collided = only_term_scaled(weights, 22, 60, 2, 3.0);
        assert!(collided > 0, "the test must collide");
    }

    #[test]
    fn the_proximity_scale_weighs_only_the_proximity_term() {
        // Two batches of the same episodes, stepped alike: only r_prox differs, by the scale.
        let weights = RewardWeights {
            proximity: 0.25,
            ..RewardWeights::PAPER
        };
        let near_wall = only_term_scaled(weights, 22, 40, 3, 0.25);
        assert!(near_wall > 0, "the test must pass near a wall");
        let bad = BatchCore::new(BatchConfig {
            reward: RewardWeights {
                proximity: -1.0,
                ..RewardWeights::PAPER
            },
            ..cfg(0)
        });
        assert!(bad.err().unwrap().starts_with("proximity_scale = -1"));
        let bad = BatchCore::new(BatchConfig {
            reward: RewardWeights {
                action: f64::NAN,
                ..RewardWeights::PAPER
            },
            ..cfg(0)
        });
        assert!(bad.err().unwrap().starts_with("action_scale = NaN"));
        let bad = BatchCore::new(BatchConfig {
            reward: RewardWeights {
                detour: -0.5,
                ..RewardWeights::PAPER
            },
            ..cfg(0)
        });
        assert_eq!(
            bad.err().unwrap(),
            "detour_scale = -0.5: must be a finite number >= 0 (0.0 = eq. (6))"
        );
    }

    #[test]
    fn each_environment_hears_through_its_own_channel() {
        let mut b = BatchCore::new(BatchConfig {
            scenarios: vec!["circle".into()],
            agents: 8,
            n_envs: 2,
            channels: vec!["ideal".into(), "disk:3".into()],
            ..cfg(0)
        })
        .unwrap();
        let n = b.n_rows();
        let mut o = ObsArrays::new(n);
        b.write_obs(o.out()).unwrap();
        let heard = |row: usize| {
            let c = o.nbr_count[row] as usize;
            let d = &o.nbr_delivered[row * MAX_NEIGHBORS..(row + 1) * MAX_NEIGHBORS];
            assert!(
                d[c..].iter().all(|h| !h),
                "nothing heard past the neighbour count"
            );
            (c, d[..c].iter().filter(|&&h| h).count())
        };
        // Environment 0 (ideal) hears every neighbour; environment 1 only those within 3 m.
        for row in 0..8 {
            let (c, h) = heard(row);
            assert_eq!(h, c, "row {row}");
        }
        let (c, h) = (8..16)
            .map(heard)
            .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        assert!(h < c, "{h} of {c} heard within 3 m");
        for row in 8..16 {
            let obs = b.observation(row);
            let p = obs.ego.position;
            for (k, nb) in obs.neighbors().iter().enumerate() {
                let d = f64::from(nb.position[0] - p[0]).hypot(f64::from(nb.position[1] - p[1]));
                assert_eq!(o.nbr_delivered[row * MAX_NEIGHBORS + k], d <= 3.0);
            }
        }
        assert!(o.link_budget.iter().all(|&b| b == i32::MAX));
        let bad = BatchCore::new(BatchConfig {
            channels: vec!["disk:0".into()],
            ..cfg(0)
        });
        assert_eq!(
            bad.err().unwrap(),
            "channels: disk:0: range_m = 0: must be finite and > 0"
        );
    }

    /// Drives a batch with a fixed action pattern and returns every array it produced.
    #[test]
    fn the_right_of_way_is_what_the_intent_messages_would_give() {
        // The privileged shares of teacher-priority equal those a deployed agent computes
        // from its neighbours' replies (each an intent message), row for row, on a crowd as it
        // moves.
        use murmur_agent::orca_intent::{intent_message, right_of_way_shares};
        use murmur_agent::policy::Reply;
        let mut c = cfg(5);
        c.scenarios = vec!["circle".into()];
        c.agents = 8;
        let mut core = BatchCore::new(c).expect("batch");
        let n = core.n_rows();
        let mut arrays = StepArrays::new(n, 3);
        let mut off_half = 0;
        for _ in 0..30 {
            let got = core.right_of_way(&core.teacher_view());
            assert_eq!(got.len(), n);
            for (row, shares) in got.iter().enumerate() {
                let o = core.observation(row);
                let env = row / core.cfg.agents;
                let replies: Vec<Reply> = o
                    .neighbors()
                    .iter()
                    .map(|nb| Reply {
                        sender: nb.id,
                        tick: o.tick,
                        message: intent_message(&core.slots[env].obs[nb.id as usize]),
                    })
                    .collect();
                let mut want = Vec::new();
                right_of_way_shares(o, &replies, &mut want);
                assert_eq!(shares, &want, "row {row}");
                off_half += shares.iter().filter(|&&s| s != 0.5).count();
            }
            let actions = vec![22i64; n];
            core.step(&actions, &vec![0; n], arrays.out())
                .expect("step");
        }
        assert!(off_half > 0);
    }

    #[test]
    fn the_right_of_way_teacher_labels_with_the_shares_and_the_others_without() {
        use murmur_agent::teacher::{TeacherBatch, TeacherOptions};
        let model = murmur_agent::ga3c::default_model();
        let mut c = cfg(5);
        c.scenarios = vec!["circle".into()];
        c.agents = 8;
        let mut core = BatchCore::new(c).expect("batch");
        let n = core.n_rows();
        let mut priority = TeacherBatch::load(&model, TeacherOptions::priority()).expect("teacher");
        let mut plain = TeacherBatch::load(&model, TeacherOptions::priority()).expect("teacher");
        let mut cw = TeacherBatch::load(&model, TeacherOptions::clockwise()).expect("teacher");
        let mut arrays = StepArrays::new(n, 3);
        let mut differed = 0;
        for _ in 0..30 {
            let all: Vec<Observation> = (0..n).map(|r| *core.observation(r)).collect();
            let refs: Vec<&Observation> = all.iter().collect();
            let got = core.teacher_targets(&mut priority, false).expect("targets");
            let shared = plain
                .targets_sharing(&refs, &core.right_of_way(&core.teacher_view()))
                .expect("targets");
            assert_eq!(got, shared.iter().flatten().copied().collect::<Vec<f32>>());
            let even = plain.targets(&refs).expect("targets");
            differed += shared.iter().zip(&even).filter(|(a, b)| a != b).count();
            // Another teacher gets no shares: teacher-cw's targets are its own.
            let cw_got = core.teacher_targets(&mut cw, false).expect("targets");
            let cw_own: Vec<f32> = cw
                .targets(&refs)
                .expect("targets")
                .into_iter()
                .flatten()
                .collect();
            assert_eq!(cw_got, cw_own);
            let actions: Vec<i64> = got
                .chunks(NUM_ACTIONS)
                .map(|t| murmur_agent::policy::argmax(t) as i64)
                .collect();
            core.step(&actions, &vec![0; n], arrays.out())
                .expect("step");
        }
        assert!(differed > 0, "the shares never changed a target");
    }

    fn roll(seed: u64, ticks: usize) -> (Vec<ObsArrays>, Vec<StepArrays>, Vec<EpisodeSummary>) {
        let mut b = BatchCore::new(cfg(seed)).unwrap();
        let n = b.n_rows();
        let mut obs = Vec::new();
        let mut steps = Vec::new();
        let mut o = ObsArrays::new(n);
        b.write_obs(o.out()).unwrap();
        for t in 0..ticks {
            let actions: Vec<i64> = (0..n).map(|r| ((t * 7 + r * 3) % 27) as i64).collect();
            let links: Vec<i64> = (0..n)
                .map(|r| i64::from(o.nbr_count[r]).min(((t + r) % 3) as i64))
                .collect();
            obs.push(o.clone());
            let mut s = StepArrays::new(n, 3);
            b.step(&actions, &links, s.out()).unwrap();
            steps.push(s);
            b.write_obs(o.out()).unwrap();
        }
        obs.push(o);
        (obs, steps, b.pop_episodes())
    }

    #[test]
    fn same_seed_same_arrays_and_episodes_restart() {
        let (o1, s1, e1) = roll(11, 90);
        let (o2, s2, e2) = roll(11, 90);
        assert_eq!(o1, o2);
        assert_eq!(s1, s2);
        // NaN path ratios (nobody arrived) compare equal through their printed form.
        assert_eq!(format!("{e1:?}"), format!("{e2:?}"));
        // max_ticks 40: every environment finished at least twice in 90 ticks.
        assert!(e1.len() >= 6, "{} episodes", e1.len());
        let (o3, _, _) = roll(12, 5);
        assert_ne!(o1[0].features, o3[0].features);
    }

    #[test]
    fn features_equal_those_of_the_world_observations() {
        let mut b = BatchCore::new(cfg(5)).unwrap();
        let mut o = ObsArrays::new(b.n_rows());
        b.write_obs(o.out()).unwrap();
        for e in 0..3 {
            let mut published = Vec::new();
            b.world(e).observe_all(&mut published);
            for (i, obs) in published.iter().enumerate() {
                let row = e * 3 + i;
                let f = Features::from_observation(obs).unwrap().to_flat();
                assert_eq!(&o.features[row * FLAT_LEN..(row + 1) * FLAT_LEN], &f[..]);
                for (k, nb) in obs.neighbors().iter().enumerate() {
                    assert_eq!(
                        o.nbr_rows[row * MAX_NEIGHBORS + k],
                        (e * 3) as i64 + i64::from(nb.id)
                    );
                }
                let tail = &o.nbr_rows
                    [row * MAX_NEIGHBORS + obs.neighbors().len()..(row + 1) * MAX_NEIGHBORS];
                assert!(tail.iter().all(|&x| x == -1));
            }
        }
    }

    #[test]
    fn reset_keeps_fresh_episodes_and_advances_stepped_ones() {
        let mut b = BatchCore::new(cfg(20)).unwrap();
        b.reset(None).unwrap();
        assert_eq!(b.slots[1].seed, 21);
        let n = b.n_rows();
        let mut s = StepArrays::new(n, 3);
        b.step(&vec![22; n], &vec![0; n], s.out()).unwrap();
        b.reset(None).unwrap();
        assert_eq!((b.slots[1].episode, b.slots[1].seed), (1, 24));
        assert_eq!(b.world(1).tick, 0);
        b.reset(Some(7)).unwrap();
        assert_eq!((b.slots[2].episode, b.slots[2].seed), (0, 9));
    }

    /// A circle of 2: agent 0 drives full speed straight on toward its goal, the spot where
    /// agent 1 stands still, for up to `ticks` ticks through a batch with `margin`; returns
    /// (collided agents, ticks on which the shield replaced an action). (Two agents that both
    /// drive on are not a fair test: each sees the other stopped after an override, predicts it
    /// stays, and both move again; the shield assumes observed velocities hold for one tick.)
    fn into_a_standing_robot(margin: Option<f64>, ticks: usize) -> (usize, usize) {
        let mut b = BatchCore::new(BatchConfig {
            scenarios: vec!["circle".into()],
            n_envs: 1,
            agents: 2,
            max_ticks: Some(ticks as u32),
            shield_margin: margin,
            ..cfg(3)
        })
        .unwrap();
        let (full_straight, stop) = (22usize, 4usize);
        let proposed = [full_straight as i64, stop as i64];
        let mut scores = vec![0f32; 2 * NUM_ACTIONS];
        scores[full_straight] = 1.0;
        scores[NUM_ACTIONS + stop] = 1.0;
        let (mut collided, mut overrides) = (0, 0);
        for _ in 0..ticks {
            let mut s = StepArrays::new(2, 1);
            b.step_with(&proposed, &[0, 0], Some(&scores), s.out())
                .unwrap();
            for (r, &p) in proposed.iter().enumerate() {
                assert_eq!(s.overrode[r], s.executed[r] != p);
                overrides += usize::from(s.overrode[r]);
                collided += usize::from(s.outcome[r] == AgentStatus::Collided as i32);
            }
            if s.env_reset[0] {
                break;
            }
        }
        (collided, overrides)
    }

    #[test]
    fn a_shield_margin_stops_a_robot_short_of_a_standing_one_and_says_when_it_stepped_in() {
        let (collided, overrides) = into_a_standing_robot(None, 300);
        assert_eq!((collided, overrides), (2, 0));
        let (collided, overrides) = into_a_standing_robot(Some(0.05), 300);
        assert_eq!(collided, 0);
        assert!(overrides > 0);
    }

    #[test]
    fn a_shielded_batch_refuses_missing_scores_and_bad_margins() {
        let mut b = BatchCore::new(BatchConfig {
            shield_margin: Some(0.05),
            ..cfg(1)
        })
        .unwrap();
        let n = b.n_rows();
        let mut s = StepArrays::new(n, 3);
        let err = b.step(&vec![22; n], &vec![0; n], s.out()).unwrap_err();
        assert!(err.starts_with("scores:"), "{err}");
        let err = b
            .step_with(&vec![22; n], &vec![0; n], Some(&[0.0; 5]), s.out())
            .unwrap_err();
        assert!(err.starts_with("scores:"), "{err}");
        assert_eq!(b.world(0).tick, 0);
        let err = BatchCore::new(BatchConfig {
            shield_margin: Some(1.5),
            ..cfg(1)
        })
        .err()
        .unwrap();
        assert!(err.contains("shield margin = 1.5"), "{err}");
    }

    #[test]
    fn bad_actions_and_links_are_refused_without_stepping() {
        let mut b = BatchCore::new(cfg(1)).unwrap();
        let n = b.n_rows();
        let mut s = StepArrays::new(n, 3);
        let err = b.step(&vec![27; n], &vec![0; n], s.out()).unwrap_err();
        assert!(err.starts_with("actions[0] = 27"), "{err}");
        let err = b.step(&vec![0; n], &vec![33; n], s.out()).unwrap_err();
        assert!(err.starts_with("links[0] = 33"), "{err}");
        assert_eq!(b.world(0).tick, 0);
        assert!(
            BatchCore::new(BatchConfig {
                scenarios: vec!["nope".into()],
                ..cfg(0)
            })
            .is_err()
        );
    }

    #[test]
    fn standing_still_times_out_and_restarts_with_the_next_seed() {
        let mut c = cfg(3);
        c.max_ticks = Some(2);
        let mut b = BatchCore::new(c).unwrap();
        let n = b.n_rows();
        let mut s = StepArrays::new(n, 3);
        b.step(&vec![4; n], &vec![0; n], s.out()).unwrap();
        assert!(s.env_reset.iter().all(|&r| !r));
        b.step(&vec![4; n], &vec![0; n], s.out()).unwrap();
        assert!(s.env_reset.iter().all(|&r| r));
        assert!(s.done.iter().all(|&d| d));
        assert!(s.outcome.iter().all(|&o| o == AgentStatus::TimedOut as i32));
        assert_eq!(s.final_rows, (0..9).collect::<Vec<i64>>());
        assert_eq!(s.final_features.len(), 9 * FLAT_LEN);
        let mut o = ObsArrays::new(n);
        b.write_obs(o.out()).unwrap();
        assert_ne!(s.final_features, o.features);
        let eps = b.pop_episodes();
        assert_eq!(eps.len(), 3);
        assert_eq!(eps[1].seed, 4);
        assert_eq!(eps[1].timed_out, 3);
        assert_eq!(b.world(1).tick, 0);
        assert_eq!(b.episode_seed(1, 1), 3 + 1 + 3);
    }
}
