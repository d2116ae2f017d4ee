//! `murmur_sim`: murmur's simulator for Python training (pyo3 + numpy, built by maturin).
//!
//! [`BatchEnv`] steps many episodes at once with `murmur_world::World` and the built-in
//! scenarios, and returns per agent exactly the features `murmur_agent` computes (no Python
//! copy of the encoding), the neighbour rows to gather messages by, the reward of eq. (6) with
//! its components, and done flags; finished environments restart by themselves. The batching
//! lives in [`core`] (plain Rust, tested with `cargo test --no-default-features`); this file
//! only converts to and from NumPy.
//!
//! ```python
//! import numpy as np, murmur_sim
//! env = murmur_sim.BatchEnv(["free", "narrow"], n_envs=8, agents=4, seed=0)
//! obs = env.reset()                      # dict of arrays, rows = env * agents + agent
//! out = env.step(np.full(env.n_rows, 22), np.zeros(env.n_rows, dtype=np.int64))
//! out["features"].shape, out["reward"].shape   # (32, 1167), (32,)
//! ```

pub mod core;

pub use core::{
    BatchConfig, BatchCore, EpisodeSummary, ObsArrays, ObsOut, REWARD_TERMS, StepArrays, StepOut,
};

#[cfg(feature = "python")]
mod python {
    use super::core::{BatchConfig, BatchCore, ObsArrays, REWARD_TERMS, StepArrays};
    use murmur_agent::features::{
        EGO_LEN, FLAT_EGO, FLAT_EGO_TOKEN, FLAT_MASK, FLAT_NEIGHBORS, FLAT_OCCUPANCY, OBS_LEN,
    };
    use murmur_agent::teacher::{TeacherBatch, TeacherOptions};
    use murmur_agent::{FLAT_LEN, Features, OCC_SIGMA_CELLS};
    use murmur_protocol::{
        ACTIONS, AgentStatus, EgoState, MAP_CELLS, MAP_LEN, MAX_NEIGHBORS, MSG_DIM, NUM_ACTIONS,
        Neighbor, Observation,
    };
    use murmur_world::reward::RewardWeights;
    use numpy::ndarray::Array2;
    use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1, PyReadonlyArray2};
    use pyo3::exceptions::PyValueError;
    use pyo3::prelude::*;
    use pyo3::types::{PyDict, PyList};

    fn err(e: String) -> PyErr {
        PyValueError::new_err(e)
    }

    /// Moves a row-major buffer into a 2-D NumPy array (no copy: NumPy takes the Vec).
    fn array2<'py, T: numpy::Element>(
        py: Python<'py>,
        v: Vec<T>,
        cols: usize,
    ) -> PyResult<Bound<'py, PyAny>> {
        let rows = v.len() / cols;
        let a = Array2::from_shape_vec((rows, cols), v).map_err(|e| err(e.to_string()))?;
        Ok(a.into_pyarray(py).into_any())
    }

    fn array1<'py, T: numpy::Element>(py: Python<'py>, v: Vec<T>) -> Bound<'py, PyAny> {
        PyArray1::from_vec(py, v).into_any()
    }

    fn put_obs<'py>(py: Python<'py>, d: &Bound<'py, PyDict>, o: ObsArrays) -> PyResult<()> {
        d.set_item("features", array2(py, o.features, FLAT_LEN)?)?;
        d.set_item("nbr_rows", array2(py, o.nbr_rows, MAX_NEIGHBORS)?)?;
        d.set_item("nbr_count", array1(py, o.nbr_count))?;
        d.set_item("status", array1(py, o.status))?;
        d.set_item("tick", array1(py, o.tick))?;
        d.set_item("nbr_delivered", array2(py, o.nbr_delivered, MAX_NEIGHBORS)?)?;
        d.set_item("link_budget", array1(py, o.link_budget))?;
        Ok(())
    }

    /// What a teacher was loaded with: a call that asks for another one reloads it.
    #[derive(PartialEq)]
    struct TeacherKey {
        name: String,
        switch_distance: Option<f64>,
        model: std::path::PathBuf,
    }

    /// The batch's teacher for these arguments, loaded (and its options checked) on first use
    /// and again whenever a call names another teacher, distance or model (a batch used to keep
    /// its first teacher and label with it whatever later calls asked for).
    fn load_teacher<'a>(
        slot: &'a mut Option<(TeacherKey, TeacherBatch)>,
        switch_distance: Option<f64>,
        model: Option<std::path::PathBuf>,
        kind: Option<&str>,
    ) -> PyResult<&'a mut TeacherBatch> {
        let key = TeacherKey {
            name: kind.unwrap_or("teacher").to_string(),
            switch_distance,
            model: model.unwrap_or_else(murmur_agent::ga3c::default_model),
        };
        if let Some(kept) = slot.take().filter(|(k, _)| *k == key) {
            return Ok(&mut slot.insert(kept).1);
        }
        let name = &key.name;
        let mut options = name
            .parse()
            .ok()
            .and_then(TeacherOptions::for_kind)
            .ok_or_else(|| {
                err(format!(
                    "teacher = {name:?}: must be teacher, teacher-orca, teacher-cw or teacher-priority (murmur eval --policy names)"
                ))
            })?;
        if let Some(d) = switch_distance {
            if !d.is_finite() || d < 0.0 {
                return Err(err(format!(
                    "switch_distance = {d}: must be a finite distance >= 0 (metres)"
                )));
            }
            options.switch_distance = d;
        }
        let t = TeacherBatch::load(&key.model, options).map_err(|e| err(e.to_string()))?;
        Ok(&mut slot.insert((key, t)).1)
    }

    /// A batch of `n_envs` environments with `agents` robots each.
    ///
    /// Row `r = env * agents + agent`. Environment `e` runs `scenarios[e % len(scenarios)]`
    /// under `channels[e % len(channels)]` (a preset, `drop:P`, `disk:M` or a TOML file;
    /// none: ideal), with eq. (6)'s proximity term scaled by `proximity_scale`, its turning
    /// cost by `action_scale` and its collision penalty by `collision_scale` (1.0 = the paper;
    /// murmur_world::reward::RewardWeights says why training may change them), plus murmur's
    /// detour cost at `detour_scale` (0 = the paper) and its cost per request by `comm_scale`, with `subgoals` the observation's goal
    /// along a grid route round the obstacles (`murmur eval --subgoals`) and progress measured
    /// along that route, every observation made through `sensing` (a `--sensing` preset or
    /// TOML file; the teacher always observes through `full`); its episode `k` uses scenario (and
    /// channel and sensing) seed `seed + e + k * n_envs`. An environment whose agents
    /// are all final restarts by itself inside `step` with its next seed (`env_reset`).
    #[pyclass(module = "murmur_sim")]
    pub struct BatchEnv {
        core: BatchCore,
        /// Loaded on the first teacher call (it needs the ONNX Runtime library), with what
        /// it was asked for.
        teacher: Option<(TeacherKey, TeacherBatch)>,
    }

    #[pymethods]
    impl BatchEnv {
        #[new]
        #[pyo3(signature = (scenarios, n_envs, agents, seed = 0, max_ticks = None, radius = None, speed = None, channels = Vec::new(), proximity_scale = 1.0, action_scale = 1.0, collision_scale = 1.0, shield_margin = None, detour_scale = 0.0, subgoals = false, comm_scale = 1.0, sensing = String::from("full")))]
        #[allow(clippy::too_many_arguments)]
        fn new(
            scenarios: Vec<String>,
            n_envs: usize,
            agents: usize,
            seed: u64,
            max_ticks: Option<u32>,
            radius: Option<f64>,
            speed: Option<f64>,
            channels: Vec<String>,
            proximity_scale: f64,
            action_scale: f64,
            collision_scale: f64,
            shield_margin: Option<f64>,
            detour_scale: f64,
            subgoals: bool,
            comm_scale: f64,
            sensing: String,
        ) -> PyResult<Self> {
            let core = BatchCore::new(BatchConfig {
                scenarios,
                n_envs,
                agents,
                seed,
                max_ticks,
                radius,
                speed,
                channels,
                sensing,
                reward: RewardWeights {
                    proximity: proximity_scale,
                    action: action_scale,
                    collision: collision_scale,
                    detour: detour_scale,
                    comm: comm_scale,
                },
                shield_margin,
                subgoals,
            })
            .map_err(err)?;
            Ok(Self {
                core,
                teacher: None,
            })
        }

        #[getter]
        fn n_envs(&self) -> usize {
            self.core.config().n_envs
        }

        #[getter]
        fn agents(&self) -> usize {
            self.core.config().agents
        }

        #[getter]
        fn n_rows(&self) -> usize {
            self.core.n_rows()
        }

        #[getter]
        fn seed(&self) -> u64 {
            self.core.config().seed
        }

        /// The scenario name of every environment.
        #[getter]
        fn env_scenarios(&self) -> Vec<String> {
            (0..self.core.config().n_envs)
                .map(|e| self.core.scenario_name(e).to_string())
                .collect()
        }

        /// Restarts the environments and returns the observation dict (see `observe`). With
        /// `seed`: all from episode 0 of that base seed. Without: every environment that was
        /// stepped moves on to its next episode; one at tick 0 (new, or just restarted) stays.
        #[pyo3(signature = (seed = None))]
        fn reset<'py>(
            &mut self,
            py: Python<'py>,
            seed: Option<u64>,
        ) -> PyResult<Bound<'py, PyDict>> {
            let core = &mut self.core;
            py.detach(|| core.reset(seed)).map_err(err)?;
            self.observe(py)
        }

        /// The current observation of every row: `features` f32 [n_rows, 1167],
        /// `nbr_rows` i64 [n_rows, 32] (row of each observed neighbour, nearest first, −1
        /// padded), `nbr_count` i32 [n_rows], `status` i32 [n_rows] (0 active, 1 arrived,
        /// 2 collided, 3 timed out), `tick` i32 [n_rows] (0 = first tick of an episode),
        /// `nbr_delivered` bool [n_rows, 32] (a request to that slot's neighbour would be
        /// answered in time through the channel) and `link_budget` i32 [n_rows] (most requests
        /// the row may send; the first chosen slots go out; 2^31 − 1 = no cap).
        fn observe<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
            let n = self.core.n_rows();
            let core = &mut self.core;
            let o = py
                .detach(|| {
                    let mut o = ObsArrays::new(n);
                    core.write_obs(o.out()).map(|()| o)
                })
                .map_err(err)?;
            let d = PyDict::new(py);
            put_obs(py, &d, o)?;
            Ok(d)
        }

        /// One tick. `actions` i64 [n_rows] (index into `ACTIONS`), `links` i64 [n_rows]
        /// (messages requested this tick, 0..=nbr_count; the comm term of eq. 6). Returns the
        /// next observation (after restarts) plus `reward` f32 [n_rows], `terms` f32
        /// [n_rows, 8] (`REWARD_TERMS`), `acted` bool, `done` bool (the row's episode ended in
        /// this step), `outcome` i32 (status after the step, before restart), `env_reset` bool
        /// [n_envs], `final_rows` i64 [M] and `final_features` f32 [M, 1167]: the last
        /// observation of the rows whose environment restarted. With a `shield_margin`, `scores`
        /// f32 [n_rows, 27] (the policy's logits) is required: each active row's action passes
        /// the deployed shield first, and `executed` i64 / `shield_overrode` bool [n_rows] say
        /// what the world applied (without a margin, `executed` = `actions`).
        #[pyo3(signature = (actions, links, scores = None))]
        fn step<'py>(
            &mut self,
            py: Python<'py>,
            actions: PyReadonlyArray1<'py, i64>,
            links: PyReadonlyArray1<'py, i64>,
            scores: Option<PyReadonlyArray2<'py, f32>>,
        ) -> PyResult<Bound<'py, PyDict>> {
            let actions = actions.as_slice()?;
            let links = links.as_slice()?;
            let scores = scores.as_ref().map(|s| s.as_slice()).transpose()?;
            let n = self.core.n_rows();
            let envs = self.core.config().n_envs;
            let core = &mut self.core;
            let (s, o) = py
                .detach(|| {
                    let mut s = StepArrays::new(n, envs);
                    core.step_with(actions, links, scores, s.out())?;
                    let mut o = ObsArrays::new(n);
                    core.write_obs(o.out())?;
                    Ok::<_, String>((s, o))
                })
                .map_err(err)?;
            let d = PyDict::new(py);
            put_obs(py, &d, o)?;
            d.set_item("reward", array1(py, s.reward))?;
            d.set_item("terms", array2(py, s.terms, REWARD_TERMS.len())?)?;
            d.set_item("acted", array1(py, s.acted))?;
            d.set_item("done", array1(py, s.done))?;
            d.set_item("outcome", array1(py, s.outcome))?;
            d.set_item("env_reset", array1(py, s.env_reset))?;
            d.set_item("executed", array1(py, s.executed))?;
            d.set_item("shield_overrode", array1(py, s.overrode))?;
            d.set_item("final_rows", array1(py, s.final_rows))?;
            let final_features = if s.final_features.is_empty() {
                Array2::<f32>::zeros((0, FLAT_LEN))
                    .into_pyarray(py)
                    .into_any()
            } else {
                array2(py, s.final_features, FLAT_LEN)?
            };
            d.set_item("final_features", final_features)?;
            Ok(d)
        }

        /// The imitation teacher's action for every row's current observation: i64
        /// [n_rows], indices into `ACTIONS` (`murmur_agent::teacher`: GA3C-CADRL in open
        /// space, ORCA within `switch_distance` metres of an obstacle; 4 = stand still for
        /// finished rows). The first teacher call loads the GA3C-CADRL network (`model`,
        /// default the shipped `models/ga3c_cadrl/ga3c_cadrl.onnx`) and keeps it; a later call
        /// with another `switch_distance`, `model` or `teacher` loads that teacher instead.
        /// `teacher` names the teacher as `murmur eval --policy` does: "teacher" (the
        /// default), "teacher-orca", "teacher-cw" (ORCA near obstacles, clockwise-leaning
        /// ORCA elsewhere, interpolated targets) or "teacher-priority" (ORCA by right of way,
        /// from every neighbour's goal distance, which the batch knows: privileged).
        #[pyo3(signature = (switch_distance = None, model = None, teacher = None))]
        fn teacher_actions<'py>(
            &mut self,
            py: Python<'py>,
            switch_distance: Option<f64>,
            model: Option<std::path::PathBuf>,
            teacher: Option<String>,
        ) -> PyResult<Bound<'py, PyAny>> {
            let core = &self.core;
            let teacher = load_teacher(
                &mut self.teacher,
                switch_distance,
                model,
                teacher.as_deref(),
            )?;
            let labels = py.detach(|| core.teacher_actions(teacher)).map_err(err)?;
            Ok(array1(py, labels.into_iter().map(i64::from).collect()))
        }

        /// The teacher's distribution over the 27 actions for every row: f32 [n_rows, 27]
        /// (GA3C-CADRL's softmax on its 11 actions, or one-hot on ORCA's or "stand still");
        /// without `intents` its argmax is `teacher_actions`. With `intents=True` the teacher
        /// is privileged: it sees each neighbour moving with the velocity the teacher chose for
        /// it at the previous tick (call it every tick for that). Other arguments as
        /// `teacher_actions`.
        #[pyo3(signature = (switch_distance = None, model = None, intents = false, teacher = None))]
        fn teacher_targets<'py>(
            &mut self,
            py: Python<'py>,
            switch_distance: Option<f64>,
            model: Option<std::path::PathBuf>,
            intents: bool,
            teacher: Option<String>,
        ) -> PyResult<Bound<'py, PyAny>> {
            let core = &mut self.core;
            let teacher = load_teacher(
                &mut self.teacher,
                switch_distance,
                model,
                teacher.as_deref(),
            )?;
            let t = py
                .detach(|| core.teacher_targets(teacher, intents))
                .map_err(err)?;
            array2(py, t, NUM_ACTIONS)
        }

        /// Episodes finished since the last call: a list of dicts with `env, scenario, seed,
        /// agents, ticks, arrived, collided, timed_out, mean_return, requests, broadcast,
        /// path_ratio, tg_agent`.
        fn pop_episodes<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
            let list = PyList::empty(py);
            for e in self.core.pop_episodes() {
                let d = PyDict::new(py);
                d.set_item("env", e.env)?;
                d.set_item("scenario", e.scenario)?;
                d.set_item("seed", e.seed)?;
                d.set_item("agents", e.agents)?;
                d.set_item("ticks", e.ticks)?;
                d.set_item("arrived", e.arrived)?;
                d.set_item("collided", e.collided)?;
                d.set_item("timed_out", e.timed_out)?;
                d.set_item("mean_return", e.mean_return)?;
                d.set_item("requests", e.requests)?;
                d.set_item("broadcast", e.broadcast)?;
                d.set_item("path_ratio", e.path_ratio)?;
                d.set_item("tg_agent", e.tg_agent)?;
                list.append(d)?;
            }
            Ok(list)
        }

        /// World state of environment `env` for plots: dict of f64 arrays `position` [A, 2],
        /// `goal` [A, 2], `heading` [A], `radius` [A], and `tick`.
        fn world_state<'py>(&self, py: Python<'py>, env: usize) -> PyResult<Bound<'py, PyDict>> {
            if env >= self.core.config().n_envs {
                return Err(err(format!(
                    "env = {env}: only {} environments",
                    self.core.config().n_envs
                )));
            }
            let w = self.core.world(env);
            let d = PyDict::new(py);
            let pos: Vec<f64> = w
                .agents
                .iter()
                .flat_map(|a| [a.position.x, a.position.y])
                .collect();
            let goal: Vec<f64> = w.agents.iter().flat_map(|a| [a.goal.x, a.goal.y]).collect();
            d.set_item("position", array2(py, pos, 2)?)?;
            d.set_item("goal", array2(py, goal, 2)?)?;
            d.set_item(
                "heading",
                array1(py, w.agents.iter().map(|a| a.heading).collect::<Vec<_>>()),
            )?;
            d.set_item(
                "radius",
                array1(py, w.agents.iter().map(|a| a.radius).collect::<Vec<_>>()),
            )?;
            d.set_item("tick", w.tick)?;
            Ok(d)
        }
    }

    /// Features of one hand-made observation, computed by `murmur_agent::Features` (the same
    /// code the agents deploy): returns (flat f32 [1167], neighbour ids u32 [count]).
    /// `neighbors`: list of `(id, px, py, vx, vy, radius)`; `occupancy`: u8 [900] or None.
    #[pyfunction]
    #[pyo3(signature = (position, velocity, goal, heading, radius, v_pref, initial_goal_distance, neighbors, occupancy = None, status = 0, tick = 0, agent_id = 0))]
    #[allow(clippy::too_many_arguments)]
    fn features_from_observation<'py>(
        py: Python<'py>,
        position: [f32; 2],
        velocity: [f32; 2],
        goal: [f32; 2],
        heading: f32,
        radius: f32,
        v_pref: f32,
        initial_goal_distance: f32,
        neighbors: Vec<(u32, f32, f32, f32, f32, f32)>,
        occupancy: Option<PyReadonlyArray1<'py, u8>>,
        status: u32,
        tick: u32,
        agent_id: u32,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        if neighbors.len() > MAX_NEIGHBORS {
            return Err(err(format!(
                "neighbors: {} entries, at most {MAX_NEIGHBORS}",
                neighbors.len()
            )));
        }
        let mut obs = Observation {
            tick,
            agent_id,
            status,
            ego: EgoState {
                position,
                velocity,
                goal,
                heading,
                radius,
                v_pref,
                initial_goal_distance,
            },
            neighbor_count: neighbors.len() as u32,
            ..Observation::default()
        };
        for (slot, &(id, px, py_, vx, vy, r)) in obs.neighbors.iter_mut().zip(&neighbors) {
            *slot = Neighbor {
                id,
                position: [px, py_],
                velocity: [vx, vy],
                radius: r,
            };
        }
        if let Some(occ) = occupancy {
            let occ = occ.as_slice()?;
            if occ.len() != MAP_LEN {
                return Err(err(format!(
                    "occupancy: length {}, expected {MAP_LEN}",
                    occ.len()
                )));
            }
            obs.occupancy.copy_from_slice(occ);
        }
        let f = Features::from_observation(&obs).map_err(|e| err(e.to_string()))?;
        let ids: Vec<u32> = f.neighbor_ids[..f.neighbor_count].to_vec();
        Ok((array1(py, f.to_flat().to_vec()), array1(py, ids)))
    }

    #[pymodule]
    fn murmur_sim(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add_class::<BatchEnv>()?;
        m.add_function(wrap_pyfunction!(features_from_observation, m)?)?;
        m.add("FLAT_LEN", FLAT_LEN)?;
        m.add("FLAT_EGO", FLAT_EGO)?;
        m.add("FLAT_EGO_TOKEN", FLAT_EGO_TOKEN)?;
        m.add("FLAT_NEIGHBORS", FLAT_NEIGHBORS)?;
        m.add("FLAT_MASK", FLAT_MASK)?;
        m.add("FLAT_OCCUPANCY", FLAT_OCCUPANCY)?;
        m.add("EGO_LEN", EGO_LEN)?;
        m.add("OBS_LEN", OBS_LEN)?;
        m.add("MAX_NEIGHBORS", MAX_NEIGHBORS)?;
        m.add("MAP_CELLS", MAP_CELLS)?;
        m.add("MSG_DIM", MSG_DIM)?;
        m.add("NUM_ACTIONS", NUM_ACTIONS)?;
        m.add("OCC_SIGMA_CELLS", OCC_SIGMA_CELLS)?;
        m.add("REWARD_TERMS", REWARD_TERMS.to_vec())?;
        m.add(
            "ACTIONS",
            ACTIONS
                .iter()
                .map(|a| (a.speed_factor, a.turn))
                .collect::<Vec<_>>(),
        )?;
        m.add(
            "STATUS",
            [
                AgentStatus::Active,
                AgentStatus::Arrived,
                AgentStatus::Collided,
                AgentStatus::TimedOut,
                AgentStatus::Crashed,
            ]
            .iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>(),
        )?;
        m.add(
            "BUILTIN_SCENARIOS",
            murmur_world::scenario::BUILTIN_NAMES.to_vec(),
        )?;
        Ok(())
    }
}
