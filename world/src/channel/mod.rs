//! The radio channel between robots (architecture §13): which request-reply exchanges get
//! through, how late, and how many a robot may make per tick.
//!
//! One implementation for every runtime: the [`crate::World`] asks [`Channel::link`] about each
//! observed neighbour when it builds an observation, and writes the verdict into
//! `Observation::links`; the in-process runner, the training binding and the agent processes
//! only enact it. Every verdict is a pure function of (seed, tick, sender, receiver, the two
//! positions, the obstacles), so a lockstep swarm and the in-process runner see the same lost
//! and late replies.
//!
//! Models, after the simulators people know: `ideal` (every reply, at once), `drop` (uniform
//! loss, ARGoS's range-and-bearing drop probability), `disk` (a hard range, plus that loss),
//! `log-distance` (Gazebo RFComms / ns-3: path loss `L0 + 10·n·log10 d`, Gaussian shadowing,
//! a loss per static obstacle crossing the line of sight, QPSK bit errors from the SNR, packet
//! error from the exchange's size). Any model adds a per-link delay (base + jitter) and may cap
//! each robot's bandwidth per tick.

pub mod radio;

pub use radio::Jitter;
use radio::Stream;

use crate::geometry::{Shape, Vec2};
use murmur_protocol::{DT, LinkFate, LinkState, MsgReply, MsgRequest, UNLIMITED_LINKS};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Bits on the air for one exchange: the request and its reply.
pub const EXCHANGE_BITS: u32 =
    8 * (std::mem::size_of::<MsgRequest>() + std::mem::size_of::<MsgReply>()) as u32;

/// The propagation model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    #[default]
    Ideal,
    Drop,
    Disk,
    LogDistance,
}

/// Log-distance parameters. Defaults are those of Gazebo's RFComms example world
/// (`rf_comms.sdf`: L0 40 dB, exponent 2.5, tx 20 dBm, noise floor −90 dBm); its σ of 10 dB is
/// replaced by 6 dB, within the 3–14 dB that measurement campaigns report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PathLoss {
    pub tx_power_dbm: f64,
    /// Loss at the 1 m reference distance, dB.
    pub l0_db: f64,
    /// Path-loss exponent n (2 free space, 2.5–4 indoors).
    pub exponent: f64,
    /// Standard deviation of the log-normal shadowing, dB, drawn per exchange.
    pub shadowing_db: f64,
    /// Extra loss per static obstacle on the line of sight, dB (0: obstacles do not matter).
    pub wall_db: f64,
    pub noise_floor_dbm: f64,
}

impl Default for PathLoss {
    fn default() -> Self {
        Self {
            tx_power_dbm: 20.0,
            l0_db: 40.0,
            exponent: 2.5,
            shadowing_db: 6.0,
            wall_db: 0.0,
            noise_floor_dbm: -90.0,
        }
    }
}

/// Per-exchange delay: `base_ms` plus a jitter drawn from `jitter`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Delay {
    pub base_ms: f64,
    pub jitter: Jitter,
    pub jitter_ms: f64,
}

/// A channel as a user writes it (`--channel FILE.toml`, or one of the presets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelConfig {
    /// Shown with the results (default: the preset's name or the file's stem).
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub model: Model,
    /// Uniform loss probability on top of the model (the whole of `drop`).
    #[serde(default)]
    pub loss: f64,
    /// Hard range, m: beyond it nothing arrives. Required by `disk`, optional for
    /// `log-distance`, not allowed for the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range_m: Option<f64>,
    /// Only for `log-distance`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path_loss: Option<PathLoss>,
    #[serde(default)]
    pub delay: Delay,
    /// Each robot's radio capacity, kbit/s: per tick it carries `⌊kbit/s · 1000 · dt /
    /// EXCHANGE_BITS⌋` exchanges, and the links beyond are not asked (counted as over budget).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bandwidth_kbit_s: Option<f64>,
}

/// Why a channel cannot be used; the message names the field and its value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChannelError {
    #[error(
        "unknown channel {0:?}: expected a preset ({presets}), drop:P, disk:METRES or a .toml file",
        presets = PRESETS.join(", ")
    )]
    Unknown(String),
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error("{field} = {value}: {why}")]
    Field {
        field: &'static str,
        value: String,
        why: &'static str,
    },
}

/// The built-in channels, documented (with their sources) in architecture §13.
pub const PRESETS: [&str; 4] = ["ideal", "wifi-open", "wifi-indoor", "lossy"];

impl Default for ChannelConfig {
    fn default() -> Self {
        Self::ideal()
    }
}

impl ChannelConfig {
    pub fn ideal() -> Self {
        Self {
            name: "ideal".into(),
            model: Model::Ideal,
            loss: 0.0,
            range_m: None,
            path_loss: None,
            delay: Delay::default(),
            bandwidth_kbit_s: None,
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        let base = Self {
            name: name.into(),
            ..Self::ideal()
        };
        Some(match name {
            "ideal" => base,
            // Outdoor 802.11 among robots a few metres apart: Gazebo RFComms' path loss, and a
            // one-hop exchange of 1–3 ms. Within the 8 m sensing radius nothing is lost: what
            // it changes is timing.
            "wifi-open" => Self {
                model: Model::LogDistance,
                range_m: Some(100.0),
                path_loss: Some(PathLoss::default()),
                delay: Delay {
                    base_ms: 1.0,
                    jitter: Jitter::Exponential,
                    jitter_ms: 1.0,
                },
                ..base
            },
            // Indoors, low power: exponent 3 (ITU-R P.1238, office), σ 8 dB, 10 dB per wall,
            // a noise floor raised by other traffic; replies queue (exponential jitter, mean
            // 5 ms: 3.3 % beyond a 20 ms deadline) and each robot carries 250 kbit/s, i.e. 20
            // exchanges per 0.1 s tick.
            "wifi-indoor" => Self {
                model: Model::LogDistance,
                range_m: Some(30.0),
                path_loss: Some(PathLoss {
                    tx_power_dbm: 0.0,
                    l0_db: 40.0,
                    exponent: 3.0,
                    shadowing_db: 8.0,
                    wall_db: 10.0,
                    noise_floor_dbm: -85.0,
                }),
                delay: Delay {
                    base_ms: 3.0,
                    jitter: Jitter::Exponential,
                    jitter_ms: 5.0,
                },
                bandwidth_kbit_s: Some(250.0),
                ..base
            },
            // A bad day: a 6 m disk, a fifth of the exchanges lost, and up to 25 ms of delay
            // (a quarter of the replies late at the 20 ms default deadline).
            "lossy" => Self {
                model: Model::Disk,
                loss: 0.2,
                range_m: Some(6.0),
                delay: Delay {
                    base_ms: 5.0,
                    jitter: Jitter::Uniform,
                    jitter_ms: 20.0,
                },
                ..base
            },
            _ => return None,
        })
    }

    /// `--channel`'s value: a preset, `drop:P`, `disk:METRES`, or a TOML file.
    pub fn resolve(spec: &str) -> Result<Self, ChannelError> {
        let cfg = if let Some(p) = Self::preset(spec) {
            p
        } else if let Some(p) = spec.strip_prefix("drop:") {
            Self {
                name: spec.into(),
                model: Model::Drop,
                loss: number("drop:P", p)?,
                ..Self::ideal()
            }
        } else if let Some(r) = spec.strip_prefix("disk:") {
            Self {
                name: spec.into(),
                model: Model::Disk,
                range_m: Some(number("disk:METRES", r)?),
                ..Self::ideal()
            }
        } else if spec.ends_with(".toml") || Path::new(spec).is_file() {
            Self::from_file(Path::new(spec))?
        } else {
            return Err(ChannelError::Unknown(spec.into()));
        };
        cfg.validate()?;
        Ok(cfg)
    }

    fn from_file(path: &Path) -> Result<Self, ChannelError> {
        let file = |message: String| ChannelError::File {
            path: path.display().to_string(),
            message,
        };
        // A channel is a few dozen lines: 64 KiB is plenty, and /dev/zero is refused.
        let text = crate::sensing::read_bounded(path, 64 * 1024).map_err(file)?;
        let mut cfg: Self = toml::from_str(&text).map_err(|e| file(e.to_string()))?;
        if cfg.name.is_empty() {
            cfg.name = path
                .file_stem()
                .map_or_else(|| "channel".into(), |s| s.to_string_lossy().into_owned());
        }
        Ok(cfg)
    }

    /// Every field within its meaning; the error names the first that is not.
    pub fn validate(&self) -> Result<(), ChannelError> {
        let bad = |field, value: f64, why| {
            Err(ChannelError::Field {
                field,
                value: value.to_string(),
                why,
            })
        };
        if !(0.0..=1.0).contains(&self.loss) {
            return bad("loss", self.loss, "must be a probability in [0, 1]");
        }
        match (self.model, self.range_m) {
            (Model::Disk, None) => {
                return Err(ChannelError::Field {
                    field: "range_m",
                    value: "(missing)".into(),
                    why: "the disk model needs a range",
                });
            }
            (Model::Ideal | Model::Drop, Some(r)) => {
                return bad("range_m", r, "only disk and log-distance have a range");
            }
            (_, Some(r)) if !(r.is_finite() && r > 0.0) => {
                return bad("range_m", r, "must be finite and > 0");
            }
            _ => {}
        }
        match (self.model, &self.path_loss) {
            (Model::LogDistance, None) => {
                return Err(ChannelError::Field {
                    field: "path_loss",
                    value: "(missing)".into(),
                    why: "the log-distance model needs a [path_loss] table",
                });
            }
            (Model::LogDistance, Some(p)) => {
                for (field, v) in [
                    ("path_loss.tx_power_dbm", p.tx_power_dbm),
                    ("path_loss.l0_db", p.l0_db),
                    ("path_loss.noise_floor_dbm", p.noise_floor_dbm),
                ] {
                    if !v.is_finite() {
                        return bad(field, v, "must be finite");
                    }
                }
                for (field, v) in [
                    ("path_loss.exponent", p.exponent),
                    ("path_loss.shadowing_db", p.shadowing_db),
                    ("path_loss.wall_db", p.wall_db),
                ] {
                    if !(v.is_finite() && v >= 0.0) {
                        return bad(field, v, "must be finite and >= 0");
                    }
                }
            }
            (_, Some(_)) => {
                return Err(ChannelError::Field {
                    field: "path_loss",
                    value: "(a table)".into(),
                    why: "only the log-distance model has a path loss",
                });
            }
            (_, None) => {}
        }
        for (field, v) in [
            ("delay.base_ms", self.delay.base_ms),
            ("delay.jitter_ms", self.delay.jitter_ms),
        ] {
            if !(v.is_finite() && (0.0..=60_000.0).contains(&v)) {
                return bad(field, v, "must be in [0, 60000] ms");
            }
        }
        if let Some(b) = self.bandwidth_kbit_s
            && !(b.is_finite() && b > 0.0)
        {
            return bad("bandwidth_kbit_s", b, "must be finite and > 0");
        }
        Ok(())
    }

    /// Whether it can change anything at all (the world skips all draws when not).
    pub fn is_ideal(&self) -> bool {
        self.model == Model::Ideal
            && self.loss == 0.0
            && self.delay.base_ms == 0.0
            && (self.delay.jitter == Jitter::None || self.delay.jitter_ms == 0.0)
            && self.bandwidth_kbit_s.is_none()
    }

    /// Exchanges per robot per tick the bandwidth allows ([`UNLIMITED_LINKS`] without a cap).
    pub fn budget(&self) -> u32 {
        match self.bandwidth_kbit_s {
            None => UNLIMITED_LINKS,
            Some(kbit) => {
                let bits = kbit * 1000.0 * DT;
                (bits / f64::from(EXCHANGE_BITS))
                    .floor()
                    .min(f64::from(u32::MAX)) as u32
            }
        }
    }
}

fn number(field: &'static str, s: &str) -> Result<f64, ChannelError> {
    s.parse::<f64>().map_err(|_| ChannelError::Field {
        field,
        value: s.into(),
        why: "not a number",
    })
}

/// A channel in use: its configuration and the seed of its draws.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub config: ChannelConfig,
    pub seed: u64,
    ideal: bool,
    budget: u32,
}

impl Default for Channel {
    fn default() -> Self {
        Self::new(ChannelConfig::ideal(), 0)
    }
}

impl Channel {
    /// `config` must have passed [`ChannelConfig::validate`] (as [`ChannelConfig::resolve`]
    /// does).
    pub fn new(config: ChannelConfig, seed: u64) -> Self {
        Self {
            ideal: config.is_ideal(),
            budget: config.budget(),
            config,
            seed,
        }
    }

    pub fn budget(&self) -> u32 {
        self.budget
    }

    pub fn is_ideal(&self) -> bool {
        self.ideal
    }

    /// The fate of the exchange in which `receiver` asks `sender` at `tick`, the two standing
    /// at `rx` and `tx` among `obstacles` (only read by a log-distance model with a wall loss).
    pub fn link(
        &self,
        tick: u32,
        sender: u32,
        receiver: u32,
        tx: Vec2,
        rx: Vec2,
        obstacles: &[Shape],
    ) -> LinkState {
        if self.ideal {
            return LinkState::default();
        }
        let c = &self.config;
        let u = |s: Stream| radio::unit(self.seed, tick, sender, receiver, s);
        let d = (tx - rx).norm();
        if c.range_m.is_some_and(|r| d > r) {
            return LinkState::failed(LinkFate::OutOfRange);
        }
        if c.loss > 0.0 && u(Stream::Loss) < c.loss {
            return LinkState::failed(LinkFate::Lost);
        }
        if let (Model::LogDistance, Some(p)) = (c.model, &c.path_loss) {
            let walls = if p.wall_db > 0.0 {
                obstacles.iter().filter(|s| s.blocks(tx, rx)).count() as f64
            } else {
                0.0
            };
            let shadow = radio::standard_normal(u(Stream::ShadowA), u(Stream::ShadowB));
            let rx_dbm =
                p.tx_power_dbm - radio::path_loss_db(p.l0_db, p.exponent, d) - walls * p.wall_db
                    + p.shadowing_db * shadow;
            let ber = radio::bit_error_rate(rx_dbm - p.noise_floor_dbm);
            if u(Stream::PacketError) < radio::packet_error_rate(ber, EXCHANGE_BITS) {
                return LinkState::failed(LinkFate::Lost);
            }
        }
        let ms = radio::delay_ms(
            c.delay.base_ms,
            c.delay.jitter,
            c.delay.jitter_ms,
            u(Stream::JitterA),
            u(Stream::JitterB),
        );
        LinkState::delivered((ms * 1000.0).round().min(f64::from(u32::MAX)) as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64) -> Vec2 {
        Vec2::new(x, 0.0)
    }

    fn fates(ch: &Channel, d: f64, obstacles: &[Shape], n: u32) -> [u32; 3] {
        let mut c = [0; 3];
        for k in 0..n {
            let l = ch.link(k / 20, k % 20, 99, at(0.0), at(d), obstacles);
            c[l.fate as usize] += 1;
        }
        c
    }

    #[test]
    fn ideal_delivers_everything_at_once() {
        let ch = Channel::default();
        assert!(ch.is_ideal());
        assert_eq!(ch.budget(), UNLIMITED_LINKS);
        assert_eq!(
            ch.link(3, 1, 2, at(0.0), at(1e6), &[]),
            LinkState::default()
        );
    }

    #[test]
    fn drop_loses_its_fraction_reproducibly() {
        let ch = Channel::new(ChannelConfig::resolve("drop:0.3").unwrap(), 7);
        let [ok, oor, lost] = fates(&ch, 3.0, &[], 20_000);
        assert_eq!(oor, 0);
        assert!((f64::from(lost) / 20_000.0 - 0.3).abs() < 0.015, "{lost}");
        assert_eq!(ok + lost, 20_000);
        let again = Channel::new(ChannelConfig::resolve("drop:0.3").unwrap(), 7);
        assert_eq!(fates(&again, 3.0, &[], 2_000), fates(&ch, 3.0, &[], 2_000));
    }

    #[test]
    fn disk_cuts_at_its_range() {
        let ch = Channel::new(ChannelConfig::resolve("disk:4").unwrap(), 1);
        assert_eq!(
            ch.link(0, 1, 2, at(0.0), at(4.0), &[]).fate(),
            Some(LinkFate::Delivered)
        );
        assert_eq!(
            ch.link(0, 1, 2, at(0.0), at(4.001), &[]).fate(),
            Some(LinkFate::OutOfRange)
        );
    }

    #[test]
    fn log_distance_loses_where_the_snr_says() {
        // No shadowing: the SNR is exact. tx 0 dBm, L0 40, n 3, noise −85: at 10 m the SNR is
        // 0 − 70 + 85 = 15 dB (nothing lost), at 40 m 15 − 30·log10 4 = −3.06 dB (all lost).
        let cfg = ChannelConfig {
            model: Model::LogDistance,
            path_loss: Some(PathLoss {
                tx_power_dbm: 0.0,
                l0_db: 40.0,
                exponent: 3.0,
                shadowing_db: 0.0,
                wall_db: 10.0,
                noise_floor_dbm: -85.0,
            }),
            ..ChannelConfig::ideal()
        };
        cfg.validate().unwrap();
        let ch = Channel::new(cfg, 3);
        assert_eq!(fates(&ch, 10.0, &[], 500), [500, 0, 0]);
        assert_eq!(fates(&ch, 40.0, &[], 500), [0, 0, 500]);
        // One wall on the line of sight takes 10 dB: 15 → 5 dB, where a 1248-bit exchange
        // fails with probability 1 − (1 − erfc(√3.162))^1248 = 1 − (1 − 0.0117)^1248 ≈ 1.
        let wall = [Shape::Rect {
            center: [5.0, 0.0],
            size: [0.2, 4.0],
        }];
        let [ok, _, lost] = fates(&ch, 10.0, &wall, 2_000);
        assert!(ok <= 10 && lost >= 1_990, "{ok} {lost}");
        let aside = [Shape::Rect {
            center: [5.0, 5.0],
            size: [0.2, 4.0],
        }];
        assert_eq!(fates(&ch, 10.0, &aside, 500), [500, 0, 0]);
    }

    #[test]
    fn delays_follow_the_configured_distribution() {
        let cfg = ChannelConfig {
            delay: Delay {
                base_ms: 2.0,
                jitter: Jitter::Uniform,
                jitter_ms: 10.0,
            },
            ..ChannelConfig::ideal()
        };
        let ch = Channel::new(cfg, 11);
        let mut d: Vec<u32> = (0..10_000)
            .map(|k| ch.link(k, 1, 2, at(0.0), at(1.0), &[]).delay_us)
            .collect();
        d.sort_unstable();
        assert!(d[0] >= 2_000 && d[9_999] <= 12_000);
        let median = f64::from(d[5_000]);
        assert!((median - 7_000.0).abs() < 150.0, "median {median}");
    }

    #[test]
    fn the_budget_is_the_bandwidth_over_the_exchange_size() {
        assert_eq!(EXCHANGE_BITS, 8 * (12 + 144));
        // 250 kbit/s · 0.1 s = 25 000 bits = 20.03 exchanges of 1248 bits.
        assert_eq!(ChannelConfig::preset("wifi-indoor").unwrap().budget(), 20);
    }

    #[test]
    fn presets_are_valid_and_bad_input_names_the_field() {
        for p in PRESETS {
            ChannelConfig::resolve(p).unwrap();
        }
        let err = |s: &str| ChannelConfig::resolve(s).unwrap_err().to_string();
        assert_eq!(
            err("drop:1.5"),
            "loss = 1.5: must be a probability in [0, 1]"
        );
        assert_eq!(err("drop:x"), "drop:P = x: not a number");
        assert_eq!(err("disk:-2"), "range_m = -2: must be finite and > 0");
        assert!(err("radio").starts_with("unknown channel \"radio\""));
        let dir = std::env::temp_dir().join(format!("murmur-channel-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p.to_string_lossy().into_owned()
        };
        let ok = write(
            "mine.toml",
            "model = \"log-distance\"\nrange_m = 20\n[path_loss]\nexponent = 3.5\n[delay]\nbase_ms = 2\njitter = \"normal\"\njitter_ms = 1\n",
        );
        let c = ChannelConfig::resolve(&ok).unwrap();
        assert_eq!(c.name, "mine");
        assert_eq!(c.path_loss.unwrap().exponent, 3.5);
        assert_eq!(
            c.path_loss.unwrap().l0_db,
            40.0,
            "unset fields keep their defaults"
        );
        let typo = write("typo.toml", "model = \"disk\"\nrange = 4\n");
        assert!(
            err(&typo).contains("unknown field `range`"),
            "{}",
            err(&typo)
        );
        let neg = write(
            "neg.toml",
            "model = \"drop\"\nloss = 0.1\n[delay]\njitter_ms = -1\n",
        );
        assert_eq!(err(&neg), "delay.jitter_ms = -1: must be in [0, 60000] ms");
        let nodisk = write("nodisk.toml", "model = \"disk\"\n");
        assert_eq!(
            err(&nodisk),
            "range_m = (missing): the disk model needs a range"
        );
        assert!(err(&dir.join("absent.toml").to_string_lossy()).contains("absent.toml"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
