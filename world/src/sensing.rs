//! What each robot perceives of the others (architecture §15): which neighbours enter its
//! observation, and how exactly it sees them. The occupancy crop is not affected (a lidar sees
//! the walls themselves).
//!
//! One implementation for every runtime, the way the channel is: [`crate::World`] asks
//! [`Sensing::sensed`] which neighbours agent `i` perceives when it builds `i`'s observation,
//! so the in-process evaluator, the multi-process world (both modes, both transports) and the
//! training binding see the same neighbours. Only sensed neighbours enter the observation, so
//! only they can be asked for a message (the paper's C_i ⊂ N_i). Every verdict and every noise
//! draw is a pure function of the world state, the tick and the seed, so a lockstep swarm still
//! equals the in-process run bit for bit.
//!
//! `full` is the paper's sensing (every robot within 8 m, exact, through walls). `lidar` adds
//! line of sight: a neighbour is sensed only when the segment between the two centres crosses
//! no static obstacle (the exact test the channel's wall loss uses, [`Shape::blocks`]).

use crate::channel::radio::{self, Stream};
use crate::geometry::{Shape, Vec2, point_segment_distance};
use murmur_protocol::{MAX_NEIGHBORS, SENSING_RADIUS};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What hides one robot from another.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Occlusion {
    /// Nothing: the paper's sensing, through walls.
    #[default]
    None,
    /// Static obstacles on the segment between the two centres.
    Walls,
    /// Static obstacles, and other robots' disks on that segment.
    WallsAndRobots,
}

/// Gaussian noise on what is sensed of each neighbour, drawn per (tick, observer, neighbour).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensingNoise {
    /// σ of each position coordinate, metres.
    pub position_m: f64,
    /// σ of each velocity component, m/s.
    pub velocity_m_s: f64,
}

/// A sensing model as a user writes it (`--sensing FILE.toml`, or one of the presets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensingConfig {
    /// Shown with the results (default: the preset's name or the file's stem).
    #[serde(default)]
    pub name: String,
    /// Neighbours strictly closer than this are candidates, metres (≤ the 8 m radius the
    /// protocol and the learned features are built for).
    #[serde(default = "default_range")]
    pub range_m: f64,
    #[serde(default)]
    pub occlusion: Occlusion,
    /// Full opening angle of a forward cone around the heading, degrees (360: all around).
    #[serde(default = "all_around")]
    pub fov_deg: f64,
    #[serde(default)]
    pub noise: SensingNoise,
}

fn default_range() -> f64 {
    SENSING_RADIUS
}

fn all_around() -> f64 {
    360.0
}

/// Why a sensing model cannot be used; the message names the field and its value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensingError {
    #[error(
        "unknown sensing {0:?}: expected a preset ({presets}) or a .toml file",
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

/// The built-in sensing models, documented in architecture §15.
pub const PRESETS: [&str; 4] = ["full", "lidar", "lidar-robots", "camera"];

/// Largest noise σ a file may ask for: beyond it a "neighbour" is anywhere, which is a typo.
const MAX_NOISE: f64 = 2.0;

/// Largest file `--sensing FILE` reads: a sensing model is a handful of lines.
const MAX_FILE_BYTES: u64 = 64 * 1024;

impl Default for SensingConfig {
    fn default() -> Self {
        Self::full()
    }
}

impl SensingConfig {
    /// The paper's: every robot within 8 m, exactly, through walls.
    pub fn full() -> Self {
        Self {
            name: "full".into(),
            range_m: SENSING_RADIUS,
            occlusion: Occlusion::None,
            fov_deg: 360.0,
            noise: SensingNoise::default(),
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        let base = Self {
            name: name.into(),
            ..Self::full()
        };
        Some(match name {
            "full" => base,
            // A 360° planar lidar with tracking: exact, but not through walls.
            "lidar" => Self {
                occlusion: Occlusion::Walls,
                ..base
            },
            // The same lidar in a crowd: a robot hides the robots behind it.
            "lidar-robots" => Self {
                occlusion: Occlusion::WallsAndRobots,
                ..base
            },
            // A forward stereo camera: a 120° cone, 6 m, occluded by walls and robots, with
            // 5 cm / 0.1 m/s of tracking noise (the order of a depth camera at a few metres).
            "camera" => Self {
                range_m: 6.0,
                occlusion: Occlusion::WallsAndRobots,
                fov_deg: 120.0,
                noise: SensingNoise {
                    position_m: 0.05,
                    velocity_m_s: 0.1,
                },
                ..base
            },
            _ => return None,
        })
    }

    /// `--sensing`'s value: a preset or a TOML file.
    pub fn resolve(spec: &str) -> Result<Self, SensingError> {
        let cfg = if let Some(p) = Self::preset(spec) {
            p
        } else if spec.ends_with(".toml") || Path::new(spec).is_file() {
            Self::from_file(Path::new(spec))?
        } else {
            return Err(SensingError::Unknown(spec.into()));
        };
        cfg.validate()?;
        Ok(cfg)
    }

    fn from_file(path: &Path) -> Result<Self, SensingError> {
        let file = |message: String| SensingError::File {
            path: path.display().to_string(),
            message,
        };
        let text = read_bounded(path, MAX_FILE_BYTES).map_err(file)?;
        let mut cfg: Self = toml::from_str(&text)
            .map_err(|e| file(e.to_string().trim_end().replace('\n', " | ")))?;
        if cfg.name.is_empty() {
            cfg.name = path
                .file_stem()
                .map_or_else(|| "sensing".into(), |s| s.to_string_lossy().into_owned());
        }
        Ok(cfg)
    }

    /// Every field within its meaning; the error names the first that is not.
    pub fn validate(&self) -> Result<(), SensingError> {
        let bad = |field, value: f64, why| {
            Err(SensingError::Field {
                field,
                value: value.to_string(),
                why,
            })
        };
        if !(self.range_m.is_finite() && self.range_m > 0.0 && self.range_m <= SENSING_RADIUS) {
            return bad("range_m", self.range_m, "must be > 0 and <= 8 m");
        }
        if !(self.fov_deg.is_finite() && self.fov_deg > 0.0 && self.fov_deg <= 360.0) {
            return bad("fov_deg", self.fov_deg, "must be > 0 and <= 360 degrees");
        }
        for (field, v) in [
            ("noise.position_m", self.noise.position_m),
            ("noise.velocity_m_s", self.noise.velocity_m_s),
        ] {
            if !(v.is_finite() && (0.0..=MAX_NOISE).contains(&v)) {
                return bad(field, v, "must be in [0, 2]");
            }
        }
        Ok(())
    }

    /// Whether this is the paper's sensing (nothing hidden, nothing perturbed).
    pub fn is_full(&self) -> bool {
        self.range_m == SENSING_RADIUS
            && self.occlusion == Occlusion::None
            && self.fov_deg >= 360.0
            && self.noise.position_m == 0.0
            && self.noise.velocity_m_s == 0.0
    }
}

/// Reads at most `limit` bytes of `path` as UTF-8; a longer file is an error, not a hang (a
/// path linked to /dev/zero must not be read until memory runs out). Shared by every input file
/// the world reads: scenarios, channels, sensing models.
pub fn read_bounded(path: &Path, limit: u64) -> Result<String, String> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut text = String::new();
    f.take(limit + 1)
        .read_to_string(&mut text)
        .map_err(|e| e.to_string())?;
    if text.len() as u64 > limit {
        return Err(format!(
            "longer than {limit} bytes, the most this file may have"
        ));
    }
    Ok(text)
}

/// A sensing model with the seed of its noise (the episode's seed, as for the channel).
#[derive(Debug, Clone, PartialEq)]
pub struct Sensing {
    pub config: SensingConfig,
    pub seed: u64,
    full: bool,
    /// cos of half the field of view (−1: all around).
    cos_half_fov: f64,
}

impl Default for Sensing {
    fn default() -> Self {
        Self::new(SensingConfig::full(), 0)
    }
}

impl Sensing {
    pub fn new(config: SensingConfig, seed: u64) -> Self {
        Self {
            full: config.is_full(),
            cos_half_fov: if config.fov_deg >= 360.0 {
                -1.0
            } else {
                (config.fov_deg.to_radians() / 2.0).cos()
            },
            config,
            seed,
        }
    }

    pub fn is_full(&self) -> bool {
        self.full
    }

    pub fn has_noise(&self) -> bool {
        self.config.noise.position_m > 0.0 || self.config.noise.velocity_m_s > 0.0
    }

    /// Indices of the agents that `me` senses, nearest first (ties by index), at most 32: those
    /// strictly inside the range, inside the field of view around `heading`, and not hidden by
    /// what [`Occlusion`] counts. `radii[k]` is agent `k`'s radius (a robot hides what lies
    /// behind its disk).
    pub fn sensed(
        &self,
        me: usize,
        positions: &[Vec2],
        radii: &[f64],
        heading: f64,
        obstacles: &[Shape],
    ) -> Vec<usize> {
        let p = positions[me];
        let mut found: Vec<(f64, usize)> = positions
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != me)
            .map(|(j, q)| ((q - p).norm(), j))
            .filter(|&(d, _)| d < self.config.range_m)
            .collect();
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        if !self.full {
            let forward = Vec2::new(heading.cos(), heading.sin());
            found.retain(|&(d, j)| {
                let q = positions[j];
                in_cone(forward, q - p, d, self.cos_half_fov)
                    && match self.config.occlusion {
                        Occlusion::None => true,
                        Occlusion::Walls => !walls_block(obstacles, p, q),
                        Occlusion::WallsAndRobots => {
                            !walls_block(obstacles, p, q) && !robots_block(positions, radii, me, j)
                        }
                    }
            });
        }
        found.truncate(MAX_NEIGHBORS);
        found.into_iter().map(|(_, j)| j).collect()
    }

    /// What `observer` senses of `target` at `tick`: its position and velocity, with this
    /// model's Gaussian noise (exact without noise).
    pub fn perceive(
        &self,
        tick: u32,
        observer: usize,
        target: usize,
        position: Vec2,
        velocity: Vec2,
    ) -> (Vec2, Vec2) {
        if !self.has_noise() {
            return (position, velocity);
        }
        let n = self.config.noise;
        let u = |s| radio::unit(self.seed, tick, target as u32, observer as u32, s);
        let (px, py) = normal_pair(u(Stream::SensePositionA), u(Stream::SensePositionB));
        let (vx, vy) = normal_pair(u(Stream::SenseVelocityA), u(Stream::SenseVelocityB));
        (
            position + n.position_m * Vec2::new(px, py),
            velocity + n.velocity_m_s * Vec2::new(vx, vy),
        )
    }
}

/// Whether `offset` (at distance `d`) lies inside the cone of half-angle acos(`cos_half`)
/// around the unit vector `forward`. A robot at the same point is inside.
pub fn in_cone(forward: Vec2, offset: Vec2, d: f64, cos_half: f64) -> bool {
    cos_half <= -1.0 || d == 0.0 || forward.dot(&offset) >= cos_half * d
}

/// Whether a static obstacle crosses the segment `p`–`q`. Shapes whose bounding box misses
/// the segment's are skipped before the exact test.
pub fn walls_block(obstacles: &[Shape], p: Vec2, q: Vec2) -> bool {
    let (lo, hi) = (p.inf(&q), p.sup(&q));
    obstacles.iter().any(|s| {
        let (a, b) = s.bounds();
        a.x <= hi.x && a.y <= hi.y && b.x >= lo.x && b.y >= lo.y && s.blocks(p, q)
    })
}

/// Whether another robot's disk (not `i`'s, not `j`'s) cuts the segment between their centres.
pub fn robots_block(positions: &[Vec2], radii: &[f64], i: usize, j: usize) -> bool {
    let (p, q) = (positions[i], positions[j]);
    positions
        .iter()
        .zip(radii)
        .enumerate()
        .any(|(k, (&c, &r))| k != i && k != j && point_segment_distance(c, p, q) < r)
}

/// Two independent standard normal values from two uniforms in [0, 1) (Box–Muller).
fn normal_pair(u1: f64, u2: f64) -> (f64, f64) {
    let r = (-2.0 * (1.0 - u1).ln()).sqrt();
    let t = std::f64::consts::TAU * u2;
    (r * t.cos(), r * t.sin())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn full() -> Sensing {
        Sensing::default()
    }

    fn sense(s: &Sensing, me: usize, ps: &[Vec2], heading: f64, obstacles: &[Shape]) -> Vec<usize> {
        s.sensed(me, ps, &vec![0.5; ps.len()], heading, obstacles)
    }

    fn preset(name: &str) -> Sensing {
        Sensing::new(SensingConfig::preset(name).unwrap(), 7)
    }

    fn wall() -> Shape {
        // A 0.2 m thick wall along x = 2, from y = -1 to y = 1.
        Shape::Rect {
            center: [2.0, 0.0],
            size: [0.2, 2.0],
        }
    }

    #[test]
    fn full_is_nearest_first_and_strictly_inside_radius() {
        let ps = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(8.0, 0.0), // exactly at the sensing radius: not observed
            Vec2::new(0.0, 3.0),
            Vec2::new(-1.0, 0.0),
            Vec2::new(7.999, 0.0),
            Vec2::new(0.0, -3.0), // ties with 2: lower index first
        ];
        assert_eq!(sense(&full(), 0, &ps, 0.0, &[]), vec![3, 2, 5, 4]);
        // From (8, 0) only agent 4 is closer than 8 m; agent 0 sits exactly at 8 m.
        assert_eq!(sense(&full(), 1, &ps, 0.0, &[]), vec![4]);
    }

    #[test]
    fn at_most_max_neighbors() {
        let ps: Vec<Vec2> = (0..50).map(|k| Vec2::new(0.1 * k as f64, 0.0)).collect();
        let n = sense(&full(), 0, &ps, 0.0, &[]);
        assert_eq!(n, (1..=32).collect::<Vec<_>>());
    }

    #[test]
    fn full_sees_through_walls_lidar_does_not() {
        let ps = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(4.0, 0.0),  // behind the wall
            Vec2::new(4.0, 2.2),  // the segment passes above the wall's end (y = 1.045 at x = 1.9)
            Vec2::new(4.0, 1.25), // the segment is at y = 0.59..0.66 across the wall: hidden
            Vec2::new(0.0, 3.0),
        ];
        let w = [wall()];
        assert_eq!(sense(&full(), 0, &ps, 0.0, &w), vec![4, 1, 3, 2]);
        assert_eq!(sense(&preset("lidar"), 0, &ps, 0.0, &w), vec![4, 2]);
        // Sight is symmetric: 1 does not see 0 either, but sees 3 and 2 on its own side, and 4
        // over the wall's end.
        assert_eq!(sense(&preset("lidar"), 1, &ps, 0.0, &w), vec![3, 2, 4]);
    }

    #[test]
    fn a_hidden_robot_does_not_take_a_slot() {
        // 40 robots behind the wall, 1 in the open farther away: lidar's list is the open one.
        let mut ps = vec![Vec2::new(0.0, 0.0)];
        ps.extend((0..40).map(|k| Vec2::new(3.0 + 0.01 * k as f64, 0.0)));
        ps.push(Vec2::new(0.0, 5.0));
        let w = [wall()];
        assert_eq!(sense(&preset("lidar"), 0, &ps, 0.0, &w), vec![41]);
        assert_eq!(sense(&full(), 0, &ps, 0.0, &w).len(), 32);
    }

    #[test]
    fn robots_hide_what_is_behind_them_only_with_walls_and_robots() {
        let ps = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(4.0, 0.0),  // behind 1
            Vec2::new(4.0, 0.49), // segment passes 0.245 m from 1's centre: hidden
            Vec2::new(4.0, 1.2),  // 0.6 m from 1's centre at the nearest point: seen
        ];
        assert_eq!(sense(&preset("lidar"), 0, &ps, 0.0, &[]), vec![1, 2, 3, 4]);
        assert_eq!(sense(&preset("lidar-robots"), 0, &ps, 0.0, &[]), vec![1, 4]);
        assert!(robots_block(&ps, &[0.5; 5], 0, 2));
        assert!(
            !robots_block(&ps, &[0.5; 5], 0, 1),
            "the two ends never block"
        );
    }

    #[test]
    fn field_of_view_is_a_forward_cone() {
        let cfg = SensingConfig {
            fov_deg: 90.0,
            ..SensingConfig::full()
        };
        let s = Sensing::new(cfg, 0);
        assert!(!s.is_full());
        let ps = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(3.0, 0.0),  // straight ahead
            Vec2::new(3.0, 2.9),  // 44°: inside
            Vec2::new(3.0, 3.1),  // 46°: outside
            Vec2::new(-3.0, 0.0), // behind
        ];
        assert_eq!(sense(&s, 0, &ps, 0.0, &[]), vec![1, 2]);
        // Facing the other way (heading π) only the one behind is ahead.
        assert_eq!(sense(&s, 0, &ps, std::f64::consts::PI, &[]), vec![4]);
    }

    #[test]
    fn shorter_range() {
        let cfg = SensingConfig {
            range_m: 3.0,
            ..SensingConfig::full()
        };
        let ps = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(2.9, 0.0),
            Vec2::new(3.0, 0.0),
        ];
        assert_eq!(sense(&Sensing::new(cfg, 0), 0, &ps, 0.0, &[]), vec![1]);
    }

    #[test]
    fn noise_is_a_pure_function_of_seed_tick_and_pair() {
        let exact = (Vec2::new(1.0, 2.0), Vec2::new(0.5, 0.0));
        assert_eq!(full().perceive(3, 0, 1, exact.0, exact.1), exact);
        let cam = preset("camera");
        let a = cam.perceive(3, 0, 1, exact.0, exact.1);
        assert_eq!(a, cam.perceive(3, 0, 1, exact.0, exact.1));
        assert_ne!(a, exact);
        assert_ne!(a, cam.perceive(4, 0, 1, exact.0, exact.1), "another tick");
        assert_ne!(
            a,
            cam.perceive(3, 1, 0, exact.0, exact.1),
            "the other direction"
        );
        let other_seed = Sensing::new(SensingConfig::preset("camera").unwrap(), 8);
        assert_ne!(a, other_seed.perceive(3, 0, 1, exact.0, exact.1));
    }

    #[test]
    fn noise_has_the_configured_spread() {
        let cam = preset("camera");
        let n = 20_000;
        let (mut sum, mut sq) = (0.0, 0.0);
        for t in 0..n {
            let (p, _) = cam.perceive(t, 0, 1, Vec2::zeros(), Vec2::zeros());
            sum += p.x;
            sq += p.x * p.x;
        }
        let mean = sum / f64::from(n);
        let sd = (sq / f64::from(n) - mean * mean).sqrt();
        assert!(mean.abs() < 0.002, "mean {mean}");
        assert!((sd - 0.05).abs() < 0.002, "sd {sd}");
    }

    #[test]
    fn presets_and_files_resolve_and_bad_fields_are_named() {
        for p in PRESETS {
            let c = SensingConfig::resolve(p).unwrap();
            assert_eq!(c.name, p);
            assert_eq!(c.is_full(), p == "full");
        }
        let err = |c: SensingConfig| c.validate().unwrap_err().to_string();
        let base = SensingConfig::full;
        assert_eq!(
            err(SensingConfig {
                range_m: 9.0,
                ..base()
            }),
            "range_m = 9: must be > 0 and <= 8 m"
        );
        assert_eq!(
            err(SensingConfig {
                fov_deg: 0.0,
                ..base()
            }),
            "fov_deg = 0: must be > 0 and <= 360 degrees"
        );
        let mut c = base();
        c.noise.velocity_m_s = f64::NAN;
        assert_eq!(err(c), "noise.velocity_m_s = NaN: must be in [0, 2]");
        assert!(
            SensingConfig::resolve("sonar")
                .unwrap_err()
                .to_string()
                .starts_with("unknown sensing \"sonar\": expected a preset (full, lidar")
        );
        let dir = std::env::temp_dir().join(format!("murmur-sensing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("my_lidar.toml");
        std::fs::write(&good, "range_m = 5.0\nocclusion = \"walls-and-robots\"\nfov_deg = 270\n[noise]\nposition_m = 0.02\n").unwrap();
        let c = SensingConfig::resolve(good.to_str().unwrap()).unwrap();
        assert_eq!(c.name, "my_lidar");
        assert_eq!(
            (c.range_m, c.occlusion, c.fov_deg),
            (5.0, Occlusion::WallsAndRobots, 270.0)
        );
        assert_eq!(c.noise.position_m, 0.02);
        let typo = dir.join("typo.toml");
        std::fs::write(&typo, "oclusion = \"walls\"\n").unwrap();
        let e = SensingConfig::resolve(typo.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `oclusion`"), "{e}");
        let big = dir.join("big.toml");
        std::fs::write(&big, vec![b'#'; 70_000]).unwrap();
        let e = SensingConfig::resolve(big.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("longer than 65536 bytes"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
