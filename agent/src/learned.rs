//! The learned selective-communication policy (paper §IV) from its two ONNX graphs.
//!
//! The network is split at the message exchange, because that is where the tick is split:
//! `encoder.onnx` turns the agent's own features into its message, one link probability per
//! neighbour slot and an encoding ([`Policy::plan`]); the runtime then fetches the chosen
//! peers' messages of the previous tick; `actor.onnx` turns the encoding and whatever came
//! back into 27 logits ([`Policy::act`]). The contract both graphs must meet is
//! [`CONTRACT`], documented in `models/<name>/MODEL.md`; it is checked at load, so a model of
//! another size, version or layout fails at start with what was expected and what was found.
//!
//! Every call runs at batch 1 with one intra-op thread: that is what one agent process does,
//! and the in-process runner does exactly the same so that the two agree action for action.

use crate::features::{FLAT_LEN, Features, OBS_LEN};
use crate::onnx::{self, Port};
use crate::policy::{CommPlan, Decision, Policy, PolicyError, Reply, argmax, check, is_finished};
use murmur_protocol::{ACTIONS, MAX_NEIGHBORS, MSG_DIM, Observation, PolicyKind};
use ort::session::Session;
use ort::value::TensorRef;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The contract version both graphs carry in their `murmur.contract` metadata property.
pub const CONTRACT: &str = "murmur-selcomm-v1";
/// The model shipped in `models/` and used when no `--model` is given.
pub const DEFAULT_MODEL: &str = "selcomm_small";

/// The metadata every graph must carry with exactly these values (the Rust side's constants):
/// a model trained against another feature layout would otherwise run and steer garbage.
fn required_metadata() -> [(&'static str, String); 5] {
    [
        ("murmur.contract", CONTRACT.to_string()),
        ("murmur.flat_len", FLAT_LEN.to_string()),
        ("murmur.msg_dim", MSG_DIM.to_string()),
        ("murmur.max_neighbors", MAX_NEIGHBORS.to_string()),
        ("murmur.num_actions", ACTIONS.len().to_string()),
    ]
}

/// The two sessions of one model and the numbers read from its metadata.
pub struct LearnedModel {
    dir: PathBuf,
    encoder: Session,
    actor: Session,
    encoding_dim: usize,
    link_threshold: f32,
    shield_margin: Option<f64>,
    /// The encoder's `murmur.action`: whether the model ships drawing its move from its
    /// action distribution instead of taking the argmax.
    samples: bool,
    /// The encoder's `murmur.links`: whether whom to ask is drawn with p_link.
    draws_links: bool,
}

impl std::fmt::Debug for LearnedModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnedModel")
            .field("dir", &self.dir)
            .field("encoding_dim", &self.encoding_dim)
            .field("link_threshold", &self.link_threshold)
            .field("shield_margin", &self.shield_margin)
            .field("samples", &self.samples)
            .field("draws_links", &self.draws_links)
            .finish()
    }
}

/// What one encoder call gives.
#[derive(Debug, Clone, PartialEq)]
pub struct Encoded {
    pub message: [f32; MSG_DIM],
    pub link_prob: [f32; MAX_NEIGHBORS],
    pub encoding: Vec<f32>,
}

impl Encoded {
    /// Whether every output is finite: a NaN message is refused by its receivers, a NaN link
    /// probability asks nobody, and a NaN encoding reaches the actor, so each is counted.
    pub fn all_finite(&self) -> bool {
        self.message
            .iter()
            .chain(&self.link_prob)
            .chain(&self.encoding)
            .all(|x| x.is_finite())
    }
}

fn model_error(path: &Path, detail: impl std::fmt::Display) -> PolicyError {
    PolicyError::Model(format!("model {}: {detail}", path.display()))
}

/// Reads metadata property `key` of the graph at `path`, naming the file and key if absent.
fn property(path: &Path, session: &Session, key: &str) -> Result<String, PolicyError> {
    onnx::metadata(session, key).ok_or_else(|| {
        model_error(
            path,
            format!("metadata property `{key}` missing (expected a {CONTRACT} export)"),
        )
    })
}

fn parse_property<T: std::str::FromStr>(
    path: &Path,
    session: &Session,
    key: &str,
) -> Result<T, PolicyError> {
    let v = property(path, session, key)?;
    v.trim().parse().map_err(|_| {
        model_error(
            path,
            format!("metadata property `{key}` = {v:?} is not a number"),
        )
    })
}

/// What a model's metadata says beyond the contract's fixed properties.
struct Metadata {
    encoding_dim: usize,
    link_threshold: f32,
    shield_margin: Option<f64>,
    samples: bool,
    draws_links: bool,
}

/// Checks both graphs' contract properties and reads the ones murmur acts on.
fn read_metadata(
    dir: &Path,
    (enc_path, encoder): (&Path, &Session),
    (act_path, actor): (&Path, &Session),
) -> Result<Metadata, PolicyError> {
    for (path, session) in [(enc_path, encoder), (act_path, actor)] {
        for (key, want) in required_metadata() {
            let got = property(path, session, key)?;
            if got != want {
                return Err(model_error(
                    path,
                    format!("metadata `{key}` is {got:?}, expected {want:?}"),
                ));
            }
        }
    }
    let encoding_dim: usize = parse_property(enc_path, encoder, "murmur.encoding_dim")?;
    let actor_dim: usize = parse_property(act_path, actor, "murmur.encoding_dim")?;
    if actor_dim != encoding_dim {
        return Err(model_error(
            dir,
            format!(
                "encoder encoding_dim {encoding_dim} but actor encoding_dim {actor_dim}: the two graphs come from different models"
            ),
        ));
    }
    let link_threshold: f32 = parse_property(enc_path, encoder, "murmur.link_threshold")?;
    if !(0.0..=1.0).contains(&link_threshold) {
        return Err(model_error(
            enc_path,
            format!("murmur.link_threshold = {link_threshold} is outside [0, 1]"),
        ));
    }
    // Optional: models exported before the shield have none and act on their argmax alone,
    // as they were evaluated.
    let shield_margin = match onnx::metadata(encoder, "murmur.shield_margin") {
        None => None,
        Some(_) => {
            let m: f64 = parse_property(enc_path, encoder, "murmur.shield_margin")?;
            if let Some(why) = crate::shield::margin_error(m) {
                return Err(model_error(enc_path, format!("metadata {why}")));
            }
            Some(m)
        }
    };
    // Optional: absent = argmax, the choice of every model exported before sampling existed.
    let samples = switch(enc_path, encoder, "murmur.action", "argmax", "sample")?;
    // Optional: absent = the threshold, the rule of every model exported before drawn links.
    let draws_links = switch(enc_path, encoder, "murmur.links", "threshold", "sample")?;
    Ok(Metadata {
        encoding_dim,
        link_threshold,
        shield_margin,
        samples,
        draws_links,
    })
}

/// An optional two-way metadata property: false when absent or `off`, true when `on`, else an
/// error naming the key and both values.
fn switch(
    path: &Path,
    session: &Session,
    key: &str,
    off: &str,
    on: &str,
) -> Result<bool, PolicyError> {
    match onnx::metadata(session, key) {
        None => Ok(false),
        Some(v) if v == off => Ok(false),
        Some(v) if v == on => Ok(true),
        Some(other) => Err(model_error(
            path,
            format!("metadata {key} = {other:?}: must be {off:?} or {on:?}"),
        )),
    }
}

/// Checks both graphs' declared inputs and outputs against [`CONTRACT`]'s names and shapes.
fn check_ports(
    (enc_path, encoder): (&Path, &Session),
    (act_path, actor): (&Path, &Session),
    encoding_dim: usize,
) -> Result<(), PolicyError> {
    fn port<'a>(name: &'a str, shape: &'a [i64]) -> Port<'a> {
        Port { name, shape }
    }
    let e = encoding_dim as i64;
    let (flat, msg, k) = (FLAT_LEN as i64, MSG_DIM as i64, MAX_NEIGHBORS as i64);
    let check = |path: &Path, s: &Session, i: &[Port], o: &[Port]| {
        onnx::check_contract(path, s, i, o).map_err(|e| PolicyError::Model(e.to_string()))
    };
    check(
        enc_path,
        encoder,
        &[port("features", &[-1, flat])],
        &[
            port("message", &[-1, msg]),
            port("link_prob", &[-1, k]),
            port("encoding", &[-1, e]),
        ],
    )?;
    check(
        act_path,
        actor,
        &[
            port("encoding", &[-1, e]),
            port("nbr_features", &[-1, -1, OBS_LEN as i64]),
            port("messages", &[-1, -1, msg]),
            port("msg_mask", &[-1, -1]),
        ],
        &[port("logits", &[-1, ACTIONS.len() as i64])],
    )
}

impl LearnedModel {
    /// Loads `dir/encoder.onnx` and `dir/actor.onnx` and checks them against [`CONTRACT`].
    pub fn load(dir: &Path) -> Result<Self, PolicyError> {
        if !dir.is_dir() {
            return Err(model_error(
                dir,
                "not a directory (expected a model directory holding encoder.onnx and actor.onnx)",
            ));
        }
        let enc_path = dir.join("encoder.onnx");
        let act_path = dir.join("actor.onnx");
        let open = |p: &Path| onnx::open(p).map_err(|e| PolicyError::Model(e.to_string()));
        let encoder = open(&enc_path)?;
        let actor = open(&act_path)?;
        let (enc, act) = ((enc_path.as_path(), &encoder), (act_path.as_path(), &actor));
        let meta = read_metadata(dir, enc, act)?;
        check_ports(enc, act, meta.encoding_dim)?;
        let mut model = Self {
            dir: dir.to_path_buf(),
            encoder,
            actor,
            encoding_dim: meta.encoding_dim,
            link_threshold: meta.link_threshold,
            shield_margin: meta.shield_margin,
            samples: meta.samples,
            draws_links: meta.draws_links,
        };
        model.probe()?;
        Ok(model)
    }

    /// The first inference, at load: output widths (and an actor that cannot choose) are load
    /// errors, i.e. exit 2 before any episode, not a failure of every agent's first tick.
    fn probe(&mut self) -> Result<(), PolicyError> {
        let dir = self.dir.clone();
        let probe = self
            .encode(&[0.0; FLAT_LEN])
            .map_err(|e| model_error(&dir, e.to_string()))?;
        self.logits(&probe.encoding, &[])
            .map_err(|e| model_error(&dir, e.to_string()))?;
        Ok(())
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// p_link above which a neighbour is asked (the model card's threshold).
    pub fn link_threshold(&self) -> f32 {
        self.link_threshold
    }

    /// The clearance margin of the collision shield ([`crate::shield`]), metres, from the
    /// encoder's `murmur.shield_margin` metadata; `None` when the model has no shield.
    pub fn shield_margin(&self) -> Option<f64> {
        self.shield_margin
    }

    /// Whether `learned` draws the move from softmax(logits) (the encoder's `murmur.action` is
    /// "sample") rather than taking the argmax: a model imitating a teacher's distribution
    /// (`teacher-cw`) keeps the teacher's slow creep through a crowd only in its draws, and its
    /// argmax freezes the crowd (models/train/README.md, "the model draws its move").
    pub fn samples(&self) -> bool {
        self.samples
    }

    /// Whether whom to ask is drawn (each neighbour with its p_link, [`links_drawn`]: the
    /// encoder's `murmur.links` is "sample") rather than thresholded: a link head trained
    /// with Bernoulli links and a cost per request can put every useful neighbour below 0.5
    /// and still ask them as often as they pay; a threshold then asks nobody.
    pub fn draws_links(&self) -> bool {
        self.draws_links
    }

    pub fn encoding_dim(&self) -> usize {
        self.encoding_dim
    }

    /// The encoder at batch 1 on one flat feature vector. An output narrower than the contract
    /// says (a graph whose declared shapes are right but whose real ones are not) is an error
    /// naming it, not a slice out of range.
    pub fn encode(&mut self, flat: &[f32; FLAT_LEN]) -> Result<Encoded, PolicyError> {
        let dim = self.encoding_dim;
        let run = |s: &mut Session| -> ort::Result<[Vec<f32>; 3]> {
            let out = s.run(ort::inputs![
                "features" => TensorRef::from_array_view(([1usize, FLAT_LEN], &flat[..]))?
            ])?;
            let take = |name: &str| -> ort::Result<Vec<f32>> {
                Ok(out[name].try_extract_tensor::<f32>()?.1.to_vec())
            };
            Ok([take("message")?, take("link_prob")?, take("encoding")?])
        };
        let [m, p, e] = run(&mut self.encoder)
            .map_err(|e| PolicyError::Model(format!("encoder inference: {e}")))?;
        let mut message = [0.0; MSG_DIM];
        message.copy_from_slice(output("encoder", "message", &m, MSG_DIM)?);
        let mut link_prob = [0.0; MAX_NEIGHBORS];
        link_prob.copy_from_slice(output("encoder", "link_prob", &p, MAX_NEIGHBORS)?);
        Ok(Encoded {
            message,
            link_prob,
            encoding: output("encoder", "encoding", &e, dim)?.to_vec(),
        })
    }

    /// The actor at batch 1: `rows` are (receiver's neighbour row of the sender, message).
    /// With no rows it passes one masked row, which the contract defines as "no message".
    pub fn logits(
        &mut self,
        encoding: &[f32],
        rows: &[([f32; OBS_LEN], [f32; MSG_DIM])],
    ) -> Result<[f32; 27], PolicyError> {
        if encoding.len() != self.encoding_dim {
            return Err(PolicyError::Model(format!(
                "actor: encoding has {} floats, expected {}",
                encoding.len(),
                self.encoding_dim
            )));
        }
        let k = rows.len().max(1);
        let mut nbr = vec![0.0f32; k * OBS_LEN];
        let mut msgs = vec![0.0f32; k * MSG_DIM];
        let mut mask = vec![0.0f32; k];
        for (i, (row, m)) in rows.iter().enumerate() {
            nbr[i * OBS_LEN..(i + 1) * OBS_LEN].copy_from_slice(row);
            msgs[i * MSG_DIM..(i + 1) * MSG_DIM].copy_from_slice(m);
            mask[i] = 1.0;
        }
        let dim = self.encoding_dim;
        let run = |s: &mut Session| -> ort::Result<Vec<f32>> {
            let out = s.run(ort::inputs![
                "encoding" => TensorRef::from_array_view(([1usize, dim], encoding))?,
                "nbr_features" => TensorRef::from_array_view(([1usize, k, OBS_LEN], &nbr[..]))?,
                "messages" => TensorRef::from_array_view(([1usize, k, MSG_DIM], &msgs[..]))?,
                "msg_mask" => TensorRef::from_array_view(([1usize, k], &mask[..]))?,
            ])?;
            Ok(out["logits"].try_extract_tensor::<f32>()?.1.to_vec())
        };
        let l = run(&mut self.actor)
            .map_err(|e| PolicyError::Model(format!("actor inference: {e}")))?;
        let mut logits = [0.0f32; 27];
        logits.copy_from_slice(output("actor", "logits", &l, ACTIONS.len())?);
        if logits.iter().all(|x| !x.is_finite()) {
            return Err(PolicyError::Model(
                "actor output `logits`: all 27 values are NaN or infinite; the model cannot choose"
                    .into(),
            ));
        }
        Ok(logits)
    }
}

/// The first `width` floats of output `name` of `graph`, or the error that names the output and
/// the width it has at run time (issue 35: such a model passed the load checks and panicked
/// in every agent on its first tick).
pub fn output<'a>(
    graph: &str,
    name: &str,
    values: &'a [f32],
    width: usize,
) -> Result<&'a [f32], PolicyError> {
    values.get(..width).ok_or_else(|| {
        PolicyError::Model(format!(
            "{graph} output `{name}` has {} floats at run time, the contract {CONTRACT} says {width}",
            values.len()
        ))
    })
}

/// The model directory `--model` names, or the shipped default under [`crate::models_dir`].
pub fn model_dir(model: Option<&Path>) -> PathBuf {
    model.map_or_else(
        || crate::models_dir().join(DEFAULT_MODEL),
        Path::to_path_buf,
    )
}

/// Links of the selective mode: the ids of the observed neighbours whose p_link exceeds the
/// threshold, nearest first (pure, so it is tested without a model).
pub fn links_above(
    features: &Features,
    link_prob: &[f32; MAX_NEIGHBORS],
    threshold: f32,
) -> Vec<u32> {
    (0..features.neighbor_count)
        .filter(|&k| link_prob[k] > threshold)
        .map(|k| features.neighbor_ids[k])
        .collect()
}

/// Links drawn as training draws them: each observed neighbour asked with probability
/// p_link, by a uniform number that is a pure function of (agent, tick, neighbour id) on its
/// own stream (not the move's draw), so runs repeat exactly in every process; nearest first.
pub fn links_drawn(
    features: &Features,
    link_prob: &[f32; MAX_NEIGHBORS],
    agent_id: u32,
    tick: u32,
) -> Vec<u32> {
    use murmur_protocol::hash::{splitmix64, unit_interval};
    /// "LINK" in ASCII: the link draws' stream, apart from the move's.
    const STREAM: u64 = 0x4C49_4E4B << 32;
    let base = splitmix64(u64::from(agent_id) << 32 | u64::from(tick));
    (0..features.neighbor_count)
        .filter(|&k| {
            let id = features.neighbor_ids[k];
            unit_interval(splitmix64(base ^ STREAM ^ u64::from(id))) < f64::from(link_prob[k])
        })
        .map(|k| features.neighbor_ids[k])
        .collect()
}

/// The actor's rows for the replies: the receiver's own feature row of each sender (so the
/// message is read relative to where the receiver sees it), paired with the message. Replies
/// from ids no longer observed are dropped: the actor could not place them.
pub fn reply_rows(features: &Features, replies: &[Reply]) -> Vec<([f32; OBS_LEN], [f32; MSG_DIM])> {
    replies
        .iter()
        .filter_map(|r| {
            let k = features.neighbor_ids[..features.neighbor_count]
                .iter()
                .position(|&id| id == r.sender)?;
            Some((features.neighbors[k], r.message))
        })
        .collect()
}

/// One agent's learned policy. The model may be shared by the agents of one in-process
/// episode (they run one after another, so the lock is never contended); an agent process
/// holds its own.
pub struct Learned {
    agent_id: u32,
    model: Arc<Mutex<LearnedModel>>,
    features: Features,
    flat: Box<[f32; FLAT_LEN]>,
    /// The tick `plan` encoded, with its encoding, so `act` reuses it.
    /// The tick's encoding from `plan`, and whether any encoder output of it was NaN or
    /// infinite.
    planned: Option<(u32, Vec<f32>, bool)>,
    /// How the move is chosen from the logits.
    choice: Choice,
}

/// How [`Learned`] turns its logits into a move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Choice {
    /// As the model ships: its argmax, or a draw when its metadata says so
    /// ([`LearnedModel::samples`]), behind its shield if it has one (`learned`).
    AsShipped,
    /// The argmax behind the model's shield, whatever the model's own choice
    /// (`learned-greedy`).
    Argmax,
    /// The argmax alone, whatever shield the model carries (`learned-unshielded`).
    BareArgmax,
    /// A draw from softmax(logits), behind the model's shield (`learned-sampled`).
    Sampled,
}

impl std::fmt::Debug for Learned {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Learned")
            .field("agent_id", &self.agent_id)
            .finish()
    }
}

impl Learned {
    /// The policy as the model ships it: its own choice of move (argmax or draw) and its
    /// collision shield when it has one.
    pub fn new(agent_id: u32, model: Arc<Mutex<LearnedModel>>) -> Self {
        Self {
            agent_id,
            model,
            features: Features::default(),
            flat: Box::new([0.0; FLAT_LEN]),
            planned: None,
            choice: Choice::AsShipped,
        }
    }

    /// The model on its argmax behind its shield, whatever it ships with (`learned-greedy`:
    /// what drawing adds to a model that ships drawing is measured against it).
    pub fn greedy(agent_id: u32, model: Arc<Mutex<LearnedModel>>) -> Self {
        Self {
            choice: Choice::Argmax,
            ..Self::new(agent_id, model)
        }
    }

    /// The model drawing its move from softmax(logits), as PPO's rollouts do, behind its
    /// shield (`learned-sampled`). Greedy agents facing each other in a gap each wait for the
    /// other for ever; a drawn move breaks the tie. The draw is [`draw`] of agent id and tick,
    /// so an episode repeats exactly, in-process and over processes alike.
    pub fn sampled(agent_id: u32, model: Arc<Mutex<LearnedModel>>) -> Self {
        Self {
            choice: Choice::Sampled,
            ..Self::new(agent_id, model)
        }
    }

    /// The same model acting on its argmax alone, whatever shield it carries
    /// (`learned-unshielded`: what the shield adds is measured against it).
    pub fn unshielded(agent_id: u32, model: Arc<Mutex<LearnedModel>>) -> Self {
        Self {
            choice: Choice::BareArgmax,
            ..Self::new(agent_id, model)
        }
    }

    /// Features of `obs`, the encoder on them, and how links are chosen (drawn, or the
    /// threshold), under one lock.
    fn encode(&mut self, obs: &Observation) -> Result<(Encoded, Option<f32>), PolicyError> {
        self.features.write_into(obs)?;
        self.features.write_flat(&mut self.flat[..])?;
        let mut m = lock(&self.model)?;
        let threshold = (!m.draws_links()).then(|| m.link_threshold());
        Ok((m.encode(&self.flat)?, threshold))
    }
}

fn lock(
    model: &Mutex<LearnedModel>,
) -> Result<std::sync::MutexGuard<'_, LearnedModel>, PolicyError> {
    model
        .lock()
        .map_err(|_| PolicyError::Model("learned model lock poisoned".into()))
}

impl Policy for Learned {
    fn kind(&self) -> PolicyKind {
        match self.choice {
            Choice::AsShipped => PolicyKind::Learned,
            Choice::Argmax => PolicyKind::LearnedGreedy,
            Choice::BareArgmax => PolicyKind::LearnedUnshielded,
            Choice::Sampled => PolicyKind::LearnedSampled,
        }
    }

    fn plan(&mut self, obs: &Observation) -> Result<CommPlan, PolicyError> {
        check(self.agent_id, obs)?;
        let (enc, threshold) = self.encode(obs)?;
        let links = match threshold {
            Some(t) => links_above(&self.features, &enc.link_prob, t),
            None => links_drawn(&self.features, &enc.link_prob, self.agent_id, obs.tick),
        };
        let bad = !enc.all_finite();
        self.planned = Some((obs.tick, enc.encoding, bad));
        Ok(CommPlan {
            message: Some(enc.message),
            links,
        })
    }

    fn act(&mut self, obs: &Observation, replies: &[Reply]) -> Result<Decision, PolicyError> {
        check(self.agent_id, obs)?;
        if is_finished(obs) {
            return Ok(Decision::stop(obs));
        }
        let (encoding, encoder_bad) = match self.planned.take() {
            Some((tick, e, bad)) if tick == obs.tick => (e, bad),
            // `act` without `plan` for this tick: encode now (nothing was requested).
            _ => {
                let enc = self.encode(obs)?.0;
                let bad = !enc.all_finite();
                (enc.encoding, bad)
            }
        };
        let rows = reply_rows(&self.features, replies);
        let (logits, margin, samples) = {
            let mut m = lock(&self.model)?;
            (m.logits(&encoding, &rows)?, m.shield_margin(), m.samples())
        };
        let proposed = match self.choice {
            Choice::Sampled => sample(&logits, draw(self.agent_id, obs.tick)),
            Choice::AsShipped if samples => sample(&logits, draw(self.agent_id, obs.tick)),
            Choice::AsShipped | Choice::Argmax | Choice::BareArgmax => argmax(&logits),
        };
        let (index, overrode) = match margin {
            Some(margin) if self.choice != Choice::BareArgmax => {
                let c = crate::shield::choose_from(obs, &logits, proposed, margin);
                (c.index, c.overrode)
            }
            _ => (proposed, false),
        };
        // 27 logits, so the index always fits and names an action.
        let mut d = Decision::discrete(obs, index as u8)
            .ok_or_else(|| PolicyError::Model(format!("actor chose action {index} of 27")))?;
        d.shield_overrode = overrode;
        d.nonfinite_outputs = encoder_bad || !logits.iter().all(|x| x.is_finite());
        Ok(d)
    }
}

/// A uniform number in [0, 1) from agent id and tick (SplitMix64's finaliser): the same for the
/// same agent and tick in every run and every process.
pub fn draw(agent_id: u32, tick: u32) -> f64 {
    use murmur_protocol::hash::{splitmix64, unit_interval};
    unit_interval(splitmix64(u64::from(agent_id) << 32 | u64::from(tick)))
}

/// The index whose softmax(logits) cumulative mass first exceeds `u` in [0, 1).
///
/// It runs every agent-tick of a drawing model, so it does not allocate: the weights are
/// computed twice (the same values both times, so the draw is what it was with a buffer).
pub fn sample(logits: &[f32], u: f64) -> usize {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let weight = |l: f32| f64::from(l - max).exp();
    let total: f64 = logits.iter().map(|&l| weight(l)).sum();
    let mut acc = 0.0;
    for (i, &l) in logits.iter().enumerate() {
        acc += weight(l) / total;
        if u < acc {
            return i;
        }
    }
    logits.len() - 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::FLAT_NEIGHBORS;
    use murmur_protocol::{EgoState, Neighbor};

    #[test]
    fn a_nan_or_inf_in_any_encoder_output_is_seen() {
        let ok = Encoded {
            message: [0.5; MSG_DIM],
            link_prob: [0.1; MAX_NEIGHBORS],
            encoding: vec![1.0; 8],
        };
        assert!(ok.all_finite());
        let mut m = ok.clone();
        m.message[31] = f32::NAN;
        assert!(!m.all_finite());
        let mut p = ok.clone();
        p.link_prob[0] = f32::INFINITY;
        assert!(!p.all_finite());
        let mut e = ok;
        e.encoding[7] = f32::NEG_INFINITY;
        assert!(!e.all_finite());
        // And the decision carries it to the wire.
        let obs = murmur_protocol::Observation::default();
        let mut d = Decision::discrete(&obs, 0).unwrap();
        assert_eq!(d.to_action(&obs).nonfinite_outputs, 0);
        d.nonfinite_outputs = true;
        assert_eq!(d.to_action(&obs).nonfinite_outputs, 1);
    }

    #[test]
    fn an_output_narrower_than_the_contract_is_named_with_its_width() {
        let short = [0.0f32; 5];
        assert_eq!(
            output("encoder", "message", &short, MSG_DIM)
                .unwrap_err()
                .to_string(),
            "encoder output `message` has 5 floats at run time, the contract murmur-selcomm-v1 says 32"
        );
        let wide = [1.0f32; 30];
        assert_eq!(output("actor", "logits", &wide, 27).unwrap(), &wide[..27]);
    }

    fn obs() -> Observation {
        let mut o = Observation {
            agent_id: 3,
            ego: EgoState {
                position: [0.0, 0.0],
                velocity: [0.0, 0.0],
                goal: [5.0, 0.0],
                heading: 0.0,
                radius: 0.5,
                v_pref: 1.0,
                initial_goal_distance: 5.0,
            },
            ..Observation::default()
        };
        for (k, id) in [7u32, 2, 9].into_iter().enumerate() {
            o.neighbors[k] = Neighbor {
                id,
                position: [1.5 + k as f32, 0.0],
                velocity: [0.0, 0.0],
                radius: 0.5,
            };
        }
        o.neighbor_count = 3;
        o
    }

    #[test]
    fn links_are_the_slots_above_threshold_and_never_padding() {
        let f = Features::from_observation(&obs()).unwrap();
        let mut p = [0.0; MAX_NEIGHBORS];
        p[0] = 0.9;
        p[1] = 0.5; // not strictly above
        p[2] = 0.51;
        p[5] = 1.0; // a padding slot: never a link
        assert_eq!(links_above(&f, &p, 0.5), vec![7, 9]);
        assert_eq!(links_above(&f, &p, 0.95), Vec::<u32>::new());
    }

    #[test]
    fn drawn_links_ask_each_neighbour_with_its_probability_and_repeat() {
        let f = Features::from_observation(&obs()).unwrap(); // neighbours 7, 2, 9
        let mut p = [0.0; MAX_NEIGHBORS];
        p[0] = 1.0; // always
        p[1] = 0.0; // never
        p[2] = 0.3;
        p[5] = 1.0; // a padding slot: never a link
        let mut asked_9 = 0;
        for tick in 0..10_000 {
            let links = links_drawn(&f, &p, 3, tick);
            assert_eq!(links, links_drawn(&f, &p, 3, tick), "a pure function");
            assert_eq!(links[0], 7);
            assert!(!links.contains(&2) && links.len() <= 2, "{links:?}");
            asked_9 += usize::from(links.contains(&9));
        }
        // Binomial(10 000, 0.3): σ ≈ 46, so ±200 is more than 4 σ.
        assert!((2800..=3200).contains(&asked_9), "asked 9 {asked_9} times");
        // Another agent on the same tick draws apart, and not as the move draw does.
        let differ = (0..1000)
            .filter(|&t| links_drawn(&f, &p, 3, t) != links_drawn(&f, &p, 4, t))
            .count();
        assert!(differ > 300, "{differ}");
        let same_as_move = (0..1000)
            .filter(|&t| (draw(3, t) < 0.3) == links_drawn(&f, &p, 3, t).contains(&9))
            .count();
        assert!((450..=800).contains(&same_as_move), "{same_as_move}");
    }

    #[test]
    fn reply_rows_use_the_receivers_row_of_the_sender() {
        let f = Features::from_observation(&obs()).unwrap();
        let reply = |sender, v| Reply {
            sender,
            tick: 0,
            message: [v; MSG_DIM],
        };
        let rows = reply_rows(&f, &[reply(9, 1.0), reply(44, 2.0), reply(7, 3.0)]);
        assert_eq!(rows.len(), 2, "an id not observed is dropped");
        assert_eq!(rows[0], (f.neighbors[2], [1.0; MSG_DIM]));
        assert_eq!(rows[1], (f.neighbors[0], [3.0; MSG_DIM]));
        let flat = f.to_flat();
        assert_eq!(
            &flat[FLAT_NEIGHBORS + 2 * OBS_LEN..FLAT_NEIGHBORS + 3 * OBS_LEN],
            &rows[0].0[..],
            "the row is the flat layout's slice the model card names"
        );
    }

    #[test]
    fn a_missing_model_directory_is_named() {
        let err = LearnedModel::load(Path::new("/nonexistent/murmur-model")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("/nonexistent/murmur-model"), "{msg}");
        assert!(msg.contains("encoder.onnx"), "{msg}");
    }
}

/// The shipped model through the Rust runtime path against PyTorch itself
/// (models/<name>/torch_fixture.json, written by export.py), and contract mismatches.
#[cfg(test)]
mod against_torch {
    use super::*;
    use serde_json::Value;

    fn floats(v: &Value) -> Vec<f32> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().expect("number") as f32)
            .collect()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    fn shipped() -> PathBuf {
        model_dir(None)
    }

    #[test]
    fn ort_in_rust_matches_torch_on_the_fixture() {
        let dir = shipped();
        let text = std::fs::read_to_string(dir.join("torch_fixture.json")).expect("fixture");
        let fx: Value = serde_json::from_str(&text).expect("fixture is JSON");
        let tol = fx["tolerance"].as_f64().expect("tolerance") as f32;
        let mut m = LearnedModel::load(&dir).expect("shipped model loads (scripts/setup_ort.sh)");
        // The threshold read from the ONNX metadata is the one export.py wrote to model.json.
        let card: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("model.json")).expect("model.json"),
        )
        .expect("model.json is JSON");
        let written = card["link_threshold"].as_f64().expect("link_threshold") as f32;
        assert_eq!(m.link_threshold(), written);
        // So is the shield's margin (null in model.json: no shield).
        assert_eq!(m.shield_margin(), card["shield_margin"].as_f64());
        // model.json's `action` (absent in older models: argmax) is the encoder's.
        assert_eq!(m.samples(), card["action"].as_str() == Some("sample"));
        // So is `links` (absent in older models: the threshold).
        assert_eq!(m.draws_links(), card["links"].as_str() == Some("sample"));
        let cases = fx["cases"].as_array().expect("cases");
        assert!(cases.len() >= 3);
        for c in cases {
            let mut flat = [0.0f32; FLAT_LEN];
            flat.copy_from_slice(&floats(&c["features"]));
            let e = m.encode(&flat).unwrap();
            assert!(max_diff(&e.message, &floats(&c["message"])) < tol);
            assert!(max_diff(&e.link_prob, &floats(&c["link_prob"])) < tol);
            assert!(max_diff(&e.encoding, &floats(&c["encoding"])) < tol);
            let slots: Vec<usize> = c["slots"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| s.as_u64().unwrap() as usize)
                .collect();
            let msgs = c["messages"].as_array().unwrap();
            let rows: Vec<_> = slots
                .iter()
                .zip(msgs)
                .map(|(&k, msg)| {
                    let mut row = [0.0; OBS_LEN];
                    row.copy_from_slice(
                        &flat[crate::features::FLAT_NEIGHBORS + OBS_LEN * k
                            ..crate::features::FLAT_NEIGHBORS + OBS_LEN * (k + 1)],
                    );
                    let mut m = [0.0; MSG_DIM];
                    m.copy_from_slice(&floats(msg));
                    (row, m)
                })
                .collect();
            let logits = m.logits(&e.encoding, &rows).unwrap();
            assert!(max_diff(&logits, &floats(&c["logits"])) < tol);
            let silent = m.logits(&e.encoding, &[]).unwrap();
            assert!(max_diff(&silent, &floats(&c["logits_silent"])) < tol);
        }
    }

    #[test]
    fn sampling_follows_the_softmax_and_the_draw_repeats() {
        // softmax([0, ln 3]) = [0.25, 0.75].
        let l = [0.0f32, 3.0f32.ln()];
        assert_eq!(sample(&l, 0.0), 0);
        assert_eq!(sample(&l, 0.2499), 0);
        assert_eq!(sample(&l, 0.2501), 1);
        assert_eq!(sample(&l, 0.999_999), 1);
        // Large logits do not overflow.
        assert_eq!(sample(&[1000.0, 0.0, -1000.0], 0.5), 0);
        assert_eq!(draw(3, 17), draw(3, 17));
        assert_ne!(draw(3, 17), draw(3, 18));
        assert_ne!(draw(3, 17), draw(4, 17));
        // Uniform enough: 10 000 ticks of one agent fall into 10 bins of 1000 +- 10 %.
        let mut bins = [0u32; 10];
        for t in 0..10_000 {
            let u = draw(7, t);
            assert!((0.0..1.0).contains(&u));
            bins[(u * 10.0) as usize] += 1;
        }
        assert!(bins.iter().all(|&b| (900..=1100).contains(&b)), "{bins:?}");
    }

    #[test]
    fn learned_acts_as_the_model_ships_and_greedy_on_its_argmax() {
        let model = Arc::new(Mutex::new(LearnedModel::load(&shipped()).expect("loads")));
        let samples = lock(&model).unwrap().samples();
        let (mut shipped_as, mut greedy, mut drawn) = (
            Learned::new(0, model.clone()),
            Learned::greedy(0, model.clone()),
            Learned::sampled(0, model.clone()),
        );
        assert_eq!(greedy.kind(), PolicyKind::LearnedGreedy);
        for tick in 0..200 {
            let d = [1.05f32, 1.3, 2.0, 3.0][(tick % 4) as usize];
            let mut o = crate::shield::facing_x(&[([d, 0.3], [-0.5, 0.0])]);
            o.tick = tick;
            let x = shipped_as.act(&o, &[]).unwrap().action_index;
            let twin = if samples { &mut drawn } else { &mut greedy };
            assert_eq!(x, twin.act(&o, &[]).unwrap().action_index, "tick {tick}");
        }
    }

    #[test]
    fn the_sampled_policy_draws_behind_the_shield_and_repeats() {
        let model = Arc::new(Mutex::new(LearnedModel::load(&shipped()).expect("loads")));
        let margin = lock(&model).unwrap().shield_margin().expect("a shield");
        let (mut a, mut b) = (
            Learned::sampled(0, model.clone()),
            Learned::sampled(0, model.clone()),
        );
        assert_eq!(a.kind(), PolicyKind::LearnedSampled);
        let mut left_argmax = 0;
        for tick in 0..400 {
            // A neighbour ahead, nearer or farther, still or coming: from tight to open.
            let d = [1.05f32, 1.3, 2.0, 3.0][(tick % 4) as usize];
            let v = if tick % 8 < 4 { 0.0 } else { -0.5 };
            let mut o = crate::shield::facing_x(&[([d, 0.3], [v, 0.0])]);
            o.tick = tick;
            let (x, y) = (a.act(&o, &[]).unwrap(), b.act(&o, &[]).unwrap());
            assert_eq!(
                x.action_index, y.action_index,
                "tick {tick}: the draw repeats"
            );
            // Exactly the shield applied to the drawn move.
            let logits = {
                let (enc, _) = a.encode(&o).unwrap();
                lock(&model).unwrap().logits(&enc.encoding, &[]).unwrap()
            };
            let drawn = sample(&logits, draw(0, tick));
            let want = crate::shield::choose_from(&o, &logits, drawn, margin);
            assert_eq!(x.action_index, Some(want.index as u8), "tick {tick}");
            assert_eq!(x.shield_overrode, want.overrode);
            left_argmax += usize::from(drawn != argmax(&logits));
        }
        assert!(
            left_argmax > 0,
            "sampling never left the argmax in 400 ticks"
        );
    }

    #[test]
    fn the_shipped_shield_keeps_safe_argmaxes_and_replaces_unsafe_ones() {
        let model = Arc::new(Mutex::new(LearnedModel::load(&shipped()).expect("loads")));
        let margin = lock(&model)
            .unwrap()
            .shield_margin()
            .expect("the shipped model carries a shield (export.py --shield-margin)");
        // The argmax behind the shield against the bare argmax (whichever move choice the
        // shipped model declares: `learned` draws for a model exported with --action sample).
        let (mut shielded, mut bare) = (
            Learned::greedy(0, model.clone()),
            Learned::unshielded(0, model.clone()),
        );
        assert_eq!(
            (shielded.kind(), bare.kind()),
            (PolicyKind::LearnedGreedy, PolicyKind::LearnedUnshielded)
        );
        let mut overrides = 0;
        // Heading for a goal 10 m ahead with one neighbour around it (16 bearings, 1.02 to
        // 1.5 m between centres, still or coming at 0.5 m/s): every kind of case occurs, the
        // argmax safe, replaced by a safe action, or nothing safe.
        for step in 0..16 * 4 * 2 {
            let bearing = std::f32::consts::TAU * (step % 16) as f32 / 16.0;
            let d = [1.02f32, 1.1, 1.2, 1.5][(step / 16) % 4];
            let closing = if step >= 64 { 0.5f32 } else { 0.0 };
            let o = crate::shield::facing_x(&[(
                [d * bearing.cos(), d * bearing.sin()],
                [-closing * bearing.cos(), -closing * bearing.sin()],
            )]);
            let s = shielded.act(&o, &[]).unwrap();
            let b = bare.act(&o, &[]).unwrap();
            let (si, bi) = (
                usize::from(s.action_index.unwrap()),
                usize::from(b.action_index.unwrap()),
            );
            assert!(!b.shield_overrode);
            if crate::shield::clearance(&o, bi) > margin {
                assert_eq!((si, s.shield_overrode), (bi, false), "d = {d}");
            } else {
                let most = (0..27)
                    .map(|k| crate::shield::clearance(&o, k))
                    .fold(f64::MIN, f64::max);
                let got = crate::shield::clearance(&o, si);
                if most > margin {
                    assert!(s.shield_overrode && si != bi && got > margin, "d = {d}");
                    overrides += 1;
                } else {
                    // Too close already: nothing is safe, so the most clearance.
                    assert_eq!(got, most, "d = {d}");
                }
            }
        }
        // Standing still is always safe against a static neighbour, so the loop above checks
        // both branches only if the bare policy does drive into it at some d.
        assert!(
            overrides > 0,
            "the bare policy never closed in: the test saw no override"
        );
    }

    /// A scratch model directory holding `encoder` and `actor` copied from the given files.
    fn scratch(tag: &str, encoder: &Path, actor: Option<&Path>) -> PathBuf {
        let d = std::env::temp_dir().join(format!("murmur-model-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::copy(encoder, d.join("encoder.onnx")).unwrap();
        if let Some(a) = actor {
            std::fs::copy(a, d.join("actor.onnx")).unwrap();
        }
        d
    }

    #[test]
    fn models_that_break_the_contract_are_refused_naming_what_differs() {
        let dir = shipped();
        let (enc, act) = (dir.join("encoder.onnx"), dir.join("actor.onnx"));
        let err = |d: &Path| LearnedModel::load(d).unwrap_err().to_string();

        let d = scratch("noactor", &enc, None);
        let e = err(&d);
        assert!(e.contains("actor.onnx: file not found"), "{e}");

        // The encoder where the actor belongs: metadata agrees, the ports do not.
        let d = scratch("swapped", &enc, Some(&enc));
        let e = err(&d);
        assert!(
            e.contains("actor.onnx")
                && e.contains("[\"features\"]")
                && e.contains("[\"encoding\", \"nbr_features\", \"messages\", \"msg_mask\"]"),
            "{e}"
        );

        // Another network entirely (GA3C-CADRL): no murmur contract in its metadata.
        let ga3c = crate::models_dir()
            .join("ga3c_cadrl")
            .join("ga3c_cadrl.onnx");
        let d = scratch("ga3c", &ga3c, Some(&act));
        let e = err(&d);
        assert!(
            e.contains("encoder.onnx") && e.contains("`murmur.contract` missing"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
