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
//!   selective-communication policy. Both run ONNX graphs through [`onnx`].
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
pub mod teacher;

use std::fmt;
use std::str::FromStr;

pub use comm::{CommMode, Exchanged, MessageBoard, UnknownCommMode, exchange};
pub use features::{FLAT_LEN, FeatureError, Features, OCC_SIGMA_CELLS};
pub use learned::{Learned, LearnedModel};
pub use orca::{Orca, OrcaOptions};
pub use orca_intent::OrcaIntent;
pub use policy::{CommPlan, Decision, GoStraight, Policy, PolicyError, Reply};

pub use murmur_protocol::wrap_angle;

/// The policies an agent can be started with, by the names the command line uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PolicyKind {
    /// Reciprocal velocity obstacles ([`Orca`]): the paper's non-learned baseline.
    Orca,
    /// ORCA planning against the intents its chosen peers communicate ([`OrcaIntent`]).
    OrcaIntent,
    /// Heads for the goal ignoring everyone ([`GoStraight`]): a sanity baseline.
    GoStraight,
    /// GA3C-CADRL from its published checkpoint ([`ga3c::Ga3cCadrl`], ONNX).
    Ga3cCadrl,
    /// murmur's trained selective-communication policy ([`Learned`], two ONNX graphs).
    Learned,
    /// The imitation teacher ([`teacher::Teacher`]): GA3C-CADRL in open space, ORCA near
    /// obstacles, always one of the 27 actions.
    Teacher,
}

impl PolicyKind {
    /// Every kind, in the order error messages list them.
    pub const ALL: [PolicyKind; 6] = [
        PolicyKind::Orca,
        PolicyKind::OrcaIntent,
        PolicyKind::GoStraight,
        PolicyKind::Ga3cCadrl,
        PolicyKind::Learned,
        PolicyKind::Teacher,
    ];

    /// The command-line name; [`FromStr`] accepts exactly these.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Orca => "orca",
            PolicyKind::OrcaIntent => "orca-intent",
            PolicyKind::GoStraight => "go-straight",
            PolicyKind::Ga3cCadrl => "ga3c-cadrl",
            PolicyKind::Learned => "learned",
            PolicyKind::Teacher => "teacher",
        }
    }

    /// Whether the policy makes messages and chooses links (the others never ask anyone, so
    /// their communication statistics are empty by construction).
    pub fn communicates(self) -> bool {
        matches!(self, PolicyKind::OrcaIntent | PolicyKind::Learned)
    }
}

impl fmt::Display for PolicyKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A policy name that is not one of [`PolicyKind::ALL`]; the message lists the valid ones so a
/// user can fix the flag without reading the source.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown policy {value:?}; valid policies: {}", valid_policy_names())]
pub struct UnknownPolicy {
    pub value: String,
}

fn valid_policy_names() -> String {
    PolicyKind::ALL.map(PolicyKind::name).join(", ")
}

impl FromStr for PolicyKind {
    type Err = UnknownPolicy;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        PolicyKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownPolicy {
                value: s.to_owned(),
            })
    }
}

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
            PolicyKind::OrcaIntent => Box::new(|id| Ok(Box::new(OrcaIntent::new(id)))),
            PolicyKind::GoStraight => Box::new(|id| Ok(Box::new(GoStraight::new(id)))),
            PolicyKind::Ga3cCadrl => {
                let shared = std::sync::Arc::new(std::sync::Mutex::new(ga3c::Ga3cNetwork::load(
                    &ga3c::default_model(),
                )?));
                Box::new(move |id| Ok(Box::new(ga3c::Ga3cCadrl::new(id, shared.clone()))))
            }
            PolicyKind::Teacher => {
                let shared = std::sync::Arc::new(std::sync::Mutex::new(ga3c::Ga3cNetwork::load(
                    &ga3c::default_model(),
                )?));
                Box::new(move |id| Ok(Box::new(teacher::Teacher::new(id, shared.clone()))))
            }
            PolicyKind::Learned => {
                let shared = std::sync::Arc::new(std::sync::Mutex::new(LearnedModel::load(
                    &learned::model_dir(model),
                )?));
                Box::new(move |id| Ok(Box::new(Learned::new(id, shared.clone()))))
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
    fn policy_kinds_parse_by_name_and_round_trip() {
        for k in PolicyKind::ALL {
            assert_eq!(k.name().parse::<PolicyKind>(), Ok(k));
            assert_eq!(k.to_string(), k.name());
        }
        assert_eq!("orca".parse(), Ok(PolicyKind::Orca));
        assert_eq!("go-straight".parse(), Ok(PolicyKind::GoStraight));
    }

    #[test]
    fn unknown_policy_names_the_value_and_the_valid_names() {
        let err = "ORCA".parse::<PolicyKind>().unwrap_err();
        assert_eq!(
            err,
            UnknownPolicy {
                value: "ORCA".into()
            }
        );
        assert_eq!(
            err.to_string(),
            "unknown policy \"ORCA\"; valid policies: orca, orca-intent, go-straight, ga3c-cadrl, learned, teacher"
        );
    }

    #[test]
    fn make_policy_builds_the_named_policy_for_its_agent() {
        for k in PolicyKind::ALL {
            let mut p = make_policy(k, 7, None)
                .expect("policy builds (ga3c-cadrl and learned need scripts/setup_ort.sh)");
            assert_eq!(p.name(), k.name());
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
