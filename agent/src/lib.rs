//! murmur's decision library: everything one robot needs to turn an [`Observation`] into an
//! [`Action`].
//!
//! It exists apart from the simulator so that the same decision code runs unchanged wherever an
//! agent lives — inside the world's process (the fast in-process runner), in its own OS process
//! (the iceoryx2 swarm), and behind the training binding. It therefore depends on nothing but the
//! wire types of `murmur-protocol`: a policy sees exactly what an agent process would receive,
//! never the world's private state.
//!
//! - [`features`]: the feature encoding of the learned policy, computed from an observation
//!   only (one implementation for training and deployment).
//! - [`policy`]: the [`Policy`] trait, the [`Decision`] it returns and the [`GoStraight`]
//!   baseline.
//! - [`orca`]: the ORCA baseline of the paper, built on `dodgy_2d`; [`orca_intent`] adds
//!   communicated intents.
//! - [`ga3c`]: GA3C-CADRL from its published checkpoint; [`learned`]: murmur's trained
//!   selective-communication policy. Both run ONNX graphs through [`onnx`]. [`shield`]: the
//!   one-step collision shield the learned policy's actions pass through.
//! - [`comm`]: the message exchange between a tick's two phases, shared by every runtime.
//!
//! [`Observation`]: murmur_protocol::Observation
//! [`Action`]: murmur_protocol::Action

pub mod comm;
pub mod features;
pub mod ga3c;
pub mod learned;
pub mod onnx;
pub mod orca;
pub mod orca_intent;
pub mod policy;
#[cfg(feature = "ipc")]
pub mod process;
pub mod shield;
pub mod teacher;

pub use comm::{Ask, Exchanged, MessageBoard, Settled, Tally, asks, exchange, links, settle};
pub use features::{FLAT_LEN, FeatureError, Features, OCC_SIGMA_CELLS};
pub use learned::{Learned, LearnedModel};
pub use orca::{Orca, OrcaOptions};
pub use orca_intent::{IntentUse, OrcaIntent};
pub use policy::{CommPlan, Decision, GoStraight, Policy, PolicyError, Reply};

pub use murmur_protocol::{CommMode, PolicyKind, TickMode, UnknownName, wrap_angle};

/// Where shipped models are found: `$MURMUR_MODELS`, else the repository's `models/`.
pub fn models_dir() -> std::path::PathBuf {
    std::env::var_os("MURMUR_MODELS")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("..")
                .join("models")
        })
}

/// Builds the policy of one agent. Each agent gets its own instance (as each agent process
/// would), bound to `agent_id` so that a misrouted observation is refused instead of being
/// decided on. Model-backed policies load (and check) their model here, so a missing runtime
/// or file fails before the first tick. `model` is the model directory of `learned` (default:
/// [`learned::DEFAULT_MODEL`] under [`models_dir`]); the other policies ignore it.
pub fn make_policy(
    kind: PolicyKind,
    agent_id: u32,
    model: Option<&std::path::Path>,
) -> Result<Box<dyn Policy + Send>, PolicyError> {
    let mut v = make_policies(kind, &[agent_id], model)?;
    v.pop()
        .ok_or_else(|| PolicyError::Model("no policy built".into()))
}

/// [`make_policy`] for several agents of one process: a learned model is loaded once and
/// shared (each call still runs at batch 1, so results equal one process per agent).
pub fn make_policies(
    kind: PolicyKind,
    agent_ids: &[u32],
    model: Option<&std::path::Path>,
) -> Result<Vec<Box<dyn Policy + Send>>, PolicyError> {
    PolicyFactory::new(kind, model)?.make(agent_ids)
}

/// Builds agents of one policy kind from what it loaded once: the learned model or the
/// GA3C-CADRL network (either shared by every agent it builds, in this and later episodes). An
/// evaluation keeps one per worker thread, so that hundreds of episodes do not each load and
/// check the model again; agents of one episode never share anything but the model, whose
/// calls are stateless.
pub struct PolicyFactory {
    kind: PolicyKind,
    make: MakePolicy,
}

/// One agent's policy from its id.
type MakePolicy = Box<dyn Fn(u32) -> Result<Box<dyn Policy + Send>, PolicyError>>;

impl PolicyFactory {
    /// Loads (and checks) what `kind` needs; see [`make_policy`] for `model`.
    pub fn new(kind: PolicyKind, model: Option<&std::path::Path>) -> Result<Self, PolicyError> {
        let make: MakePolicy = match kind {
            PolicyKind::Orca => Box::new(|id| Ok(Box::new(Orca::new(id)))),
            PolicyKind::OrcaClockwise => Box::new(|id| {
                let options = orca::OrcaOptions {
                    lean: orca::Lean::CLOCKWISE,
                    ..Default::default()
                };
                Ok(Box::new(Orca::with_options(id, options)))
            }),
            PolicyKind::OrcaIntent => Box::new(|id| Ok(Box::new(OrcaIntent::new(id)))),
            PolicyKind::OrcaPriority => {
                Box::new(|id| Ok(Box::new(OrcaIntent::with_use(id, IntentUse::RightOfWay))))
            }
            PolicyKind::GoStraight => Box::new(|id| Ok(Box::new(GoStraight::new(id)))),
            PolicyKind::Ga3cCadrl => {
                let shared = std::sync::Arc::new(std::sync::Mutex::new(ga3c::Ga3cNetwork::load(
                    &ga3c::default_model(),
                )?));
                Box::new(move |id| Ok(Box::new(ga3c::Ga3cCadrl::new(id, shared.clone()))))
            }
            PolicyKind::Teacher
            | PolicyKind::TeacherOrca
            | PolicyKind::TeacherCw
            | PolicyKind::TeacherPriority => {
                let shared = std::sync::Arc::new(std::sync::Mutex::new(ga3c::Ga3cNetwork::load(
                    &ga3c::default_model(),
                )?));
                let options = teacher::TeacherOptions::for_kind(kind).unwrap_or_default();
                Box::new(move |id| Ok(Box::new(teacher::Teacher::new(id, shared.clone(), options))))
            }
            PolicyKind::Learned
            | PolicyKind::LearnedUnshielded
            | PolicyKind::LearnedGreedy
            | PolicyKind::LearnedSampled => {
                let shared = std::sync::Arc::new(std::sync::Mutex::new(LearnedModel::load(
                    &learned::model_dir(model),
                )?));
                let build: fn(u32, _) -> Learned = match kind {
                    PolicyKind::Learned => Learned::new,
                    PolicyKind::LearnedSampled => Learned::sampled,
                    PolicyKind::LearnedGreedy => Learned::greedy,
                    _ => Learned::unshielded,
                };
                Box::new(move |id| Ok(Box::new(build(id, shared.clone()))))
            }
        };
        Ok(Self { kind, make })
    }

    /// The kind of policy this factory builds.
    pub fn kind(&self) -> PolicyKind {
        self.kind
    }

    /// Fresh policies, one per id, in order.
    pub fn make(&self, agent_ids: &[u32]) -> Result<Vec<Box<dyn Policy + Send>>, PolicyError> {
        agent_ids.iter().map(|&id| (self.make)(id)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use murmur_protocol::Observation;

    #[test]
    fn make_policy_builds_the_named_policy_for_its_agent() {
        for k in PolicyKind::ALL {
            let mut p = make_policy(k, 7, None)
                .expect("policy builds (ga3c-cadrl and learned need scripts/setup_ort.sh)");
            assert_eq!(p.kind(), k);
            let obs = Observation {
                agent_id: 7,
                ..Observation::default()
            };
            assert!(p.decide(&obs).is_ok());
            let other = Observation {
                agent_id: 8,
                ..Observation::default()
            };
            assert_eq!(
                p.decide(&other),
                Err(PolicyError::WrongAgent {
                    expected: 7,
                    found: 8
                })
            );
        }
    }
}
