//! GA3C-CADRL (Everett, Chen & How, IROS 2018) from its published checkpoint, converted to
//! ONNX by `models/ga3c_cadrl/convert.py` and verified there against TensorFlow. The paper
//! compares against it; here it runs on exactly the observation every other policy gets.
//!
//! Input layout (138 floats, see models/ga3c_cadrl/README.md): `[k, ‖g−p‖, ψ_ego, v_pref, r]`
//! then 19 rows `[p̃x, p̃y, ṽx, ṽy, r_j, r+r_j, ‖p_j−p‖−r−r_j]` of the 19 nearest others,
//! farthest first, closest last, zero-padded. Output: softmax over 11 (speed factor, Δψ)
//! actions, taken by argmax.

use crate::features::{EgoFrame, ego_state};
use crate::onnx::{self, Port};
use crate::policy::{Decision, Policy, PolicyError, Reply, argmax, check, is_finished};
use murmur_protocol::Observation;
use murmur_protocol::PolicyKind;
use ort::session::Session;
use ort::value::TensorRef;
use std::f64::consts::PI;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// Others the network reads (its LSTM input is fixed at 19 rows).
pub const ROWS: usize = 19;
/// Length of the network input.
pub const INPUT_LEN: usize = 5 + 7 * ROWS;

/// The 11 actions of the package's `network.Actions`: (speed factor, Δψ).
pub const ACTIONS: [(f64, f64); 11] = [
    (1.0, -PI / 6.0),
    (1.0, -PI / 12.0),
    (1.0, 0.0),
    (1.0, PI / 12.0),
    (1.0, PI / 6.0),
    (0.5, -PI / 6.0),
    (0.5, 0.0),
    (0.5, PI / 6.0),
    (0.0, -PI / 6.0),
    (0.0, 0.0),
    (0.0, PI / 6.0),
];

const INPUTS: [Port; 1] = [Port {
    name: "X",
    shape: &[-1, INPUT_LEN as i64],
}];
const OUTPUTS: [Port; 1] = [Port {
    name: "Softmax",
    shape: &[-1, 11],
}];

/// The converted checkpoint shipped in `models/ga3c_cadrl/`.
pub fn default_model() -> std::path::PathBuf {
    crate::models_dir()
        .join("ga3c_cadrl")
        .join("ga3c_cadrl.onnx")
}

/// The network input for `obs` (pure, so it is tested apart from the runtime).
pub fn network_input(obs: &Observation) -> [f32; INPUT_LEN] {
    let frame = EgoFrame::of(obs);
    let ego = ego_state(obs, &frame);
    let r = f64::from(obs.ego.radius);
    let mut rows: Vec<([f32; 7], f64, f64)> = obs
        .neighbors()
        .iter()
        .map(|n| {
            let p = frame.point([f64::from(n.position[0]), f64::from(n.position[1])]);
            let v = frame.rotate([f64::from(n.velocity[0]), f64::from(n.velocity[1])]);
            let rj = f64::from(n.radius);
            let surface = p[0].hypot(p[1]) - r - rj;
            let row = [
                p[0] as f32,
                p[1] as f32,
                v[0] as f32,
                v[1] as f32,
                rj as f32,
                (r + rj) as f32,
                surface as f32,
            ];
            // The package sorts on the surface distance rounded to 1 cm, ties by p̃y.
            (row, (surface * 100.0).round() / 100.0, p[1])
        })
        .collect();
    rows.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.2.total_cmp(&b.2)));
    rows.truncate(ROWS);
    rows.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.2.total_cmp(&b.2)));
    let mut x = [0.0f32; INPUT_LEN];
    x[0] = rows.len() as f32;
    x[1] = ego[0];
    x[2] = ego[2];
    x[3] = ego[1];
    x[4] = ego[3];
    for (k, (row, _, _)) in rows.iter().enumerate() {
        x[5 + 7 * k..12 + 7 * k].copy_from_slice(row);
    }
    x
}

/// The converted network: one ort session, loaded and checked once and then shared by every
/// agent an evaluation worker builds (a 16-agent episode used to load 16 sessions).
pub struct Ga3cNetwork {
    session: Session,
}

impl Ga3cNetwork {
    /// Loads the converted checkpoint and checks its contract.
    pub fn load(model: &Path) -> Result<Self, PolicyError> {
        let session =
            onnx::load(model, &INPUTS, &OUTPUTS).map_err(|e| PolicyError::Model(e.to_string()))?;
        Ok(Self { session })
    }

    /// The 11 action probabilities for the network input `x` ([`network_input`]).
    pub fn probabilities(&mut self, x: &[f32; INPUT_LEN]) -> Result<[f32; 11], PolicyError> {
        let run = |s: &mut Session| -> ort::Result<[f32; 11]> {
            let out = s.run(
                ort::inputs!["X" => TensorRef::from_array_view(([1usize, INPUT_LEN], &x[..]))?],
            )?;
            let (_, p) = out["Softmax"].try_extract_tensor::<f32>()?;
            let mut probs = [0.0f32; 11];
            probs.copy_from_slice(&p[..11]);
            Ok(probs)
        };
        run(&mut self.session).map_err(|e| PolicyError::Model(format!("GA3C-CADRL inference: {e}")))
    }

    /// The action probabilities of many inputs in one network call: `xs` holds whole
    /// [`network_input`] rows back to back. The graph treats rows independently, so each row's
    /// answer equals [`Ga3cNetwork::probabilities`] of it (tested); one call instead of one
    /// per agent is what makes labelling a training batch cheap.
    pub fn probabilities_batch(&mut self, xs: &[f32]) -> Result<Vec<[f32; 11]>, PolicyError> {
        if !xs.len().is_multiple_of(INPUT_LEN) {
            return Err(PolicyError::Model(format!(
                "GA3C-CADRL batch: {} floats is not a whole number of {INPUT_LEN}-float rows",
                xs.len()
            )));
        }
        let n = xs.len() / INPUT_LEN;
        if n == 0 {
            return Ok(Vec::new());
        }
        let run = |s: &mut Session| -> ort::Result<Vec<[f32; 11]>> {
            let out =
                s.run(ort::inputs!["X" => TensorRef::from_array_view(([n, INPUT_LEN], xs))?])?;
            let (_, p) = out["Softmax"].try_extract_tensor::<f32>()?;
            Ok(p.chunks_exact(11)
                .map(|c| {
                    let mut probs = [0.0f32; 11];
                    probs.copy_from_slice(c);
                    probs
                })
                .collect())
        };
        let probs = run(&mut self.session)
            .map_err(|e| PolicyError::Model(format!("GA3C-CADRL inference: {e}")))?;
        if probs.len() != n {
            return Err(PolicyError::Model(format!(
                "GA3C-CADRL batch: {} answers for {n} rows",
                probs.len()
            )));
        }
        Ok(probs)
    }
}

/// One agent driven by a (possibly shared) [`Ga3cNetwork`]; the network is stateless between
/// calls, so sharing it changes no decision.
pub struct Ga3cCadrl {
    agent_id: u32,
    network: Arc<Mutex<Ga3cNetwork>>,
}

impl std::fmt::Debug for Ga3cCadrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ga3cCadrl")
            .field("agent_id", &self.agent_id)
            .finish()
    }
}

impl Ga3cCadrl {
    /// An agent with a network of its own (an agent process).
    pub fn load(agent_id: u32, model: &Path) -> Result<Self, PolicyError> {
        Ok(Self::new(
            agent_id,
            Arc::new(Mutex::new(Ga3cNetwork::load(model)?)),
        ))
    }

    /// An agent on a network loaded once for many.
    pub fn new(agent_id: u32, network: Arc<Mutex<Ga3cNetwork>>) -> Self {
        Self { agent_id, network }
    }

    /// The 11 action probabilities for `obs`.
    pub fn probabilities(&mut self, obs: &Observation) -> Result<[f32; 11], PolicyError> {
        let x = network_input(obs);
        self.network
            .lock()
            .map_err(|_| PolicyError::Model("GA3C-CADRL network lock poisoned".into()))?
            .probabilities(&x)
    }
}

impl Policy for Ga3cCadrl {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Ga3cCadrl
    }

    fn act(&mut self, obs: &Observation, _replies: &[Reply]) -> Result<Decision, PolicyError> {
        check(self.agent_id, obs)?;
        if is_finished(obs) {
            return Ok(Decision::stop(obs));
        }
        let (factor, turn) = ACTIONS[argmax(&self.probabilities(obs)?)];
        Ok(Decision::continuous(
            obs,
            factor * f64::from(obs.ego.v_pref),
            turn,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use murmur_protocol::{EgoState, Neighbor};

    fn obs() -> Observation {
        let mut o = Observation {
            ego: EgoState {
                position: [1.0, 1.0],
                velocity: [0.0, 0.5],
                goal: [1.0, 5.0],
                heading: 0.0,
                radius: 0.5,
                v_pref: 1.0,
                initial_goal_distance: 4.0,
            },
            ..Observation::default()
        };
        // Ego x axis = +y (world), ego y axis = −x (world).
        o.neighbors[0] = Neighbor {
            id: 1,
            position: [1.0, 3.0],
            velocity: [0.0, -1.0],
            radius: 0.5,
        };
        o.neighbors[1] = Neighbor {
            id: 2,
            position: [-3.0, 1.0],
            velocity: [1.0, 0.0],
            radius: 0.4,
        };
        o.neighbor_count = 2;
        o
    }

    #[test]
    fn input_layout_by_hand() {
        let x = network_input(&obs());
        assert_eq!(&x[..5], &[2.0, 4.0, (-PI / 2.0) as f32, 1.0, 0.5]);
        // Farthest first: agent 2 is 4 m away (surface 3.1), agent 1 2 m (surface 1.0).
        // Agent 2 at world (−4, 0) relative → ego (0, 4); velocity (1, 0) → ego (0, −1).
        assert_eq!(&x[5..12], &[0.0, 4.0, 0.0, -1.0, 0.4, 0.9, 3.1]);
        // Agent 1 at world (0, 2) relative → ego (2, 0); velocity (0, −1) → ego (−1, 0).
        assert_eq!(&x[12..19], &[2.0, 0.0, -1.0, 0.0, 0.5, 1.0, 1.0]);
        assert!(x[19..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn at_most_nineteen_nearest_rows() {
        let mut o = obs();
        for k in 0..25 {
            o.neighbors[k] = Neighbor {
                id: k as u32 + 1,
                position: [1.0 + 1.2 * (k as f32 + 1.0), 1.0],
                velocity: [0.0; 2],
                radius: 0.5,
            };
        }
        o.neighbor_count = 25;
        let x = network_input(&o);
        assert_eq!(x[0], 19.0);
        // The last row is the closest (1.2 m centre distance, surface 0.2).
        assert!((x[5 + 7 * 18 + 6] - 0.2).abs() < 1e-6);
        // The first row is the 19th closest: 19 × 1.2 m = 22.8 m, surface 21.8 m.
        assert!((x[5 + 6] - 21.8).abs() < 1e-4);
    }
}

/// The Rust runtime path against TensorFlow itself: probabilities the package's TF session
/// returned on inputs recorded in its own simulator (models/ga3c_cadrl/tf_fixtures.json).
#[cfg(test)]
mod against_tensorflow {
    use super::*;

    fn fixtures() -> Vec<(Vec<f32>, Vec<f32>)> {
        let path = crate::models_dir()
            .join("ga3c_cadrl")
            .join("tf_fixtures.json");
        let text = std::fs::read_to_string(&path).expect("fixture file");
        // A tiny reader for {"rows":[{"x":[..],"p_tf":[..]},..]}: numbers in order, 138 + 11 a row.
        let body = &text[text.find("\"rows\"").expect("rows")..];
        let nums: Vec<f32> = body
            .split(|c: char| {
                !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e' || c == 'E' || c == '+')
            })
            .filter(|s| !s.is_empty() && s.chars().any(|c| c.is_ascii_digit()))
            .map(|s| s.parse().expect("number"))
            .collect();
        nums.chunks(INPUT_LEN + 11)
            .map(|c| (c[..INPUT_LEN].to_vec(), c[INPUT_LEN..].to_vec()))
            .collect()
    }

    #[test]
    fn ort_matches_tensorflow_on_recorded_inputs() {
        let model = crate::models_dir()
            .join("ga3c_cadrl")
            .join("ga3c_cadrl.onnx");
        let mut net = Ga3cNetwork::load(&model).expect("model loads (run scripts/setup_ort.sh)");
        let rows = fixtures();
        assert_eq!(rows.len(), 24);
        for (x, p_tf) in rows {
            let x: [f32; INPUT_LEN] = x.try_into().expect("138 floats a row");
            let probs = net.probabilities(&x).unwrap();
            let diff = probs
                .iter()
                .zip(&p_tf)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(diff < 1e-5, "max abs diff {diff}");
            assert_eq!(argmax(&probs), argmax(&p_tf));
        }
    }

    #[test]
    fn one_batched_call_equals_one_call_per_row() {
        let mut net = Ga3cNetwork::load(&default_model()).expect("model loads");
        let rows = fixtures();
        let flat: Vec<f32> = rows.iter().flat_map(|(x, _)| x.iter().copied()).collect();
        let batch = net.probabilities_batch(&flat).unwrap();
        assert_eq!(batch.len(), rows.len());
        for ((x, _), b) in rows.iter().zip(&batch) {
            let x: [f32; INPUT_LEN] = x.clone().try_into().expect("138 floats a row");
            let one = net.probabilities(&x).unwrap();
            let diff = one
                .iter()
                .zip(b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(diff < 1e-6, "max abs diff {diff}");
            assert_eq!(argmax(&one), argmax(b));
        }
        assert!(net.probabilities_batch(&flat[..INPUT_LEN + 1]).is_err());
        assert!(net.probabilities_batch(&[]).unwrap().is_empty());
    }

    #[test]
    fn a_model_with_another_contract_is_refused_at_load() {
        let wrong =
            std::env::temp_dir().join(format!("murmur-not-a-model-{}.onnx", std::process::id()));
        std::fs::write(&wrong, b"not onnx").unwrap();
        let e = Ga3cCadrl::load(0, &wrong).unwrap_err().to_string();
        assert!(e.contains("murmur-not-a-model"), "{e}");
        let e = Ga3cCadrl::load(0, std::path::Path::new("/nonexistent/model.onnx"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/model.onnx: file not found"), "{e}");
    }
}
