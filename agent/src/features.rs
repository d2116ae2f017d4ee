//! The feature encoding of the learned policy (paper §III-B, architecture §4), computed from an
//! [`Observation`] alone.
//!
//! This is the one implementation used by training (through the Python binding) and by
//! deployment, so a model never sees features that were computed differently from those it was
//! trained on. It is pure (a function of the observation only) and allocation-free: results go
//! into fixed-size arrays that callers can reuse across ticks with [`Features::write_into`].
//!
//! Frames: the *ego frame* is CADRL's — origin at the robot, x axis toward the goal, y axis
//! the x axis rotated by +90°. When the robot sits on its goal the direction to it is undefined
//! and the heading is used as x instead. Arithmetic is done in `f64` and rounded to `f32` once
//! at the end, so the features are as exact as the `f32` wire values allow.

use murmur_protocol::{MAP_CELLS, MAP_LEN, MAX_NEIGHBORS, Observation, ObservationError};

use crate::wrap_angle;

/// Width of the Gaussian that turns the distance transform into the occupancy feature
/// `exp(−d²/σ²)`, in cells (5 cells = 0.5 m, one default robot radius).
///
/// The paper feeds the network this transform but does not give σ. One robot radius keeps the
/// feature informative over the distances where an obstacle matters within a planning horizon
/// (≈ 0.37 at 0.5 m, ≈ 0.02 at 1 m) while the 3 m crop still resolves its edges.
pub const OCC_SIGMA_CELLS: f64 = 5.0;

/// Length of `s_ego = [‖g−p‖, v_pref, ψ_ego, r]`.
pub const EGO_LEN: usize = 4;
/// Length of one observed-agent entry `[p̃x, p̃y, ṽx, ṽy, r_j, d_a, r_i+r_j]`.
pub const OBS_LEN: usize = 7;

/// Offset of `ego` in the flat layout.
pub const FLAT_EGO: usize = 0;
/// Offset of `ego_token` in the flat layout.
pub const FLAT_EGO_TOKEN: usize = FLAT_EGO + EGO_LEN;
/// Offset of the neighbour rows (`MAX_NEIGHBORS × OBS_LEN`, row-major, zero-padded).
pub const FLAT_NEIGHBORS: usize = FLAT_EGO_TOKEN + OBS_LEN;
/// Offset of the neighbour mask (`MAX_NEIGHBORS` values, 1.0 for a valid row, else 0.0).
pub const FLAT_MASK: usize = FLAT_NEIGHBORS + MAX_NEIGHBORS * OBS_LEN;
/// Offset of the occupancy feature (`MAP_LEN` values, row-major as the crop).
pub const FLAT_OCCUPANCY: usize = FLAT_MASK + MAX_NEIGHBORS;
/// Length of the flat packing: 4 + 7 + 32·7 + 32 + 900 = 1167.
pub const FLAT_LEN: usize = FLAT_OCCUPANCY + MAP_LEN;

/// Why features could not be computed (or packed).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureError {
    #[error("invalid observation: {0}")]
    Observation(#[from] ObservationError),
    #[error("observation has a non-finite ego {field}")]
    EgoNotFinite { field: &'static str },
    #[error("observation has a non-finite {field} for neighbour #{index} (id {id})")]
    NeighborNotFinite {
        index: usize,
        id: u32,
        field: &'static str,
    },
    #[error("flat feature buffer has length {found}, expected {expected}")]
    FlatLength { expected: usize, found: usize },
}

/// Checks everything the encoders and policies rely on: the protocol's own validation plus
/// finiteness of every value used. A NaN would otherwise flow silently into a network, or into
/// ORCA, where it can even reach a random branch and break determinism.
pub fn check_observation(obs: &Observation) -> Result<(), FeatureError> {
    obs.validate()?;
    let e = &obs.ego;
    let ego_fields: [(&'static str, &[f32]); 6] = [
        ("position", &e.position),
        ("velocity", &e.velocity),
        ("goal", &e.goal),
        ("heading", std::slice::from_ref(&e.heading)),
        ("radius", std::slice::from_ref(&e.radius)),
        ("v_pref", std::slice::from_ref(&e.v_pref)),
    ];
    for (field, values) in ego_fields {
        if !values.iter().all(|v| v.is_finite()) {
            return Err(FeatureError::EgoNotFinite { field });
        }
    }
    for (index, n) in obs.neighbors().iter().enumerate() {
        let fields: [(&'static str, &[f32]); 3] = [
            ("position", &n.position),
            ("velocity", &n.velocity),
            ("radius", std::slice::from_ref(&n.radius)),
        ];
        for (field, values) in fields {
            if !values.iter().all(|v| v.is_finite()) {
                return Err(FeatureError::NeighborNotFinite {
                    index,
                    id: n.id,
                    field,
                });
            }
        }
    }
    Ok(())
}

/// The ego frame of one observation: where it is and which way its x axis points (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoFrame {
    pub origin: [f64; 2],
    /// Unit x axis of the ego frame in world coordinates; y is `(−x[1], x[0])`.
    pub x_axis: [f64; 2],
    /// ‖g − p‖, metres.
    pub goal_distance: f64,
}

/// Below this goal distance (metres) the direction to the goal is numerically meaningless and
/// the heading defines the ego x axis instead.
pub const GOAL_DIRECTION_EPS: f64 = 1e-6;

impl EgoFrame {
    pub fn of(obs: &Observation) -> Self {
        let e = &obs.ego;
        let p = [f64::from(e.position[0]), f64::from(e.position[1])];
        let d = [f64::from(e.goal[0]) - p[0], f64::from(e.goal[1]) - p[1]];
        let goal_distance = d[0].hypot(d[1]);
        let x_axis = if goal_distance < GOAL_DIRECTION_EPS {
            let (s, c) = f64::from(e.heading).sin_cos();
            [c, s]
        } else {
            [d[0] / goal_distance, d[1] / goal_distance]
        };
        Self {
            origin: p,
            x_axis,
            goal_distance,
        }
    }

    /// Rotates a world-frame vector (a velocity, or a position difference) into the ego frame.
    pub fn rotate(&self, v: [f64; 2]) -> [f64; 2] {
        let [cx, cy] = self.x_axis;
        [v[0] * cx + v[1] * cy, -v[0] * cy + v[1] * cx]
    }

    /// Expresses a world-frame point in the ego frame.
    pub fn point(&self, p: [f64; 2]) -> [f64; 2] {
        self.rotate([p[0] - self.origin[0], p[1] - self.origin[1]])
    }
}

fn to_f64(v: [f32; 2]) -> [f64; 2] {
    [f64::from(v[0]), f64::from(v[1])]
}

/// `s_ego = [‖g−p‖, v_pref, ψ_ego, r]`, with ψ_ego the heading relative to the ego x axis in
/// (−π, π]; exactly 0 when the heading defines the frame (robot on its goal).
pub fn ego_state(obs: &Observation, frame: &EgoFrame) -> [f32; EGO_LEN] {
    let e = &obs.ego;
    let psi = if frame.goal_distance < GOAL_DIRECTION_EPS {
        0.0
    } else {
        wrap_angle(f64::from(e.heading) - frame.x_axis[1].atan2(frame.x_axis[0]))
    };
    [frame.goal_distance as f32, e.v_pref, psi as f32, e.radius]
}

/// One observed-agent entry `[p̃x, p̃y, ṽx, ṽy, r_j, d_a, r_i+r_j]` in the ego frame, with
/// `d_a` = centre distance − r_i − r_j (negative when the disks overlap).
fn observed_entry(
    frame: &EgoFrame,
    r_i: f64,
    position: [f64; 2],
    velocity: [f64; 2],
    r_j: f64,
) -> [f32; OBS_LEN] {
    let p = frame.point(position);
    let v = frame.rotate(velocity);
    let dist = p[0].hypot(p[1]);
    [
        p[0] as f32,
        p[1] as f32,
        v[0] as f32,
        v[1] as f32,
        r_j as f32,
        (dist - r_i - r_j) as f32,
        (r_i + r_j) as f32,
    ]
}

/// The robot's own observable state as the "ego token" the paper appends to the neighbour
/// sequence: the neighbour formula applied to itself, i.e.
/// `[0, 0, ṽx_i, ṽy_i, r_i, −2 r_i, 2 r_i]`, so the attention layer sees it in the same units as
/// any neighbour.
pub fn ego_token(obs: &Observation, frame: &EgoFrame) -> [f32; OBS_LEN] {
    let e = &obs.ego;
    let r = f64::from(e.radius);
    observed_entry(frame, r, frame.origin, to_f64(e.velocity), r)
}

/// Squared Euclidean distance transform of a crop, in cells²: for every cell, the squared
/// distance from its centre to the nearest occupied cell's centre (0 on occupied cells,
/// +∞ everywhere when nothing is occupied). Any non-zero byte counts as occupied.
///
/// Felzenszwalb & Huttenlocher's separable algorithm: an exact 1-D lower-envelope-of-parabolas
/// pass down every column, then along every row, O(cells) in total. Values are integers below
/// 2·29², so they are exact in `f32`.
pub fn squared_distance_transform(occupancy: &[u8; MAP_LEN], out: &mut [f32; MAP_LEN]) {
    let mut f = [0.0f64; MAP_CELLS];
    let mut d = [0.0f64; MAP_CELLS];
    for col in 0..MAP_CELLS {
        for row in 0..MAP_CELLS {
            f[row] = if occupancy[row * MAP_CELLS + col] != 0 {
                0.0
            } else {
                f64::INFINITY
            };
        }
        squared_edt_1d(&f, &mut d);
        for row in 0..MAP_CELLS {
            out[row * MAP_CELLS + col] = d[row] as f32;
        }
    }
    for row in out.chunks_exact_mut(MAP_CELLS) {
        for (fi, &v) in f.iter_mut().zip(row.iter()) {
            *fi = f64::from(v);
        }
        squared_edt_1d(&f, &mut d);
        for (o, &v) in row.iter_mut().zip(d.iter()) {
            *o = v as f32;
        }
    }
}

/// Euclidean distance transform in cells (the square root of [`squared_distance_transform`]).
pub fn distance_transform(occupancy: &[u8; MAP_LEN], out: &mut [f32; MAP_LEN]) {
    squared_distance_transform(occupancy, out);
    for v in out.iter_mut() {
        *v = v.sqrt();
    }
}

/// 1-D squared distance transform `d(q) = min_p (q − p)² + f(p)` over the finite samples of `f`
/// (FH 2012, Algorithm 1). Infinite samples are left out of the envelope instead of being
/// carried as a large number, so an all-infinite line stays infinite and no ∞ − ∞ arises.
fn squared_edt_1d(f: &[f64; MAP_CELLS], d: &mut [f64; MAP_CELLS]) {
    // Parabola apexes of the lower envelope and the boundaries between them.
    let mut v = [0usize; MAP_CELLS];
    let mut z = [0.0f64; MAP_CELLS + 1];
    let mut k: Option<usize> = None;
    for q in 0..MAP_CELLS {
        if !f[q].is_finite() {
            continue;
        }
        let Some(mut top) = k else {
            v[0] = q;
            z[0] = f64::NEG_INFINITY;
            z[1] = f64::INFINITY;
            k = Some(0);
            continue;
        };
        let qf = q as f64;
        let mut s;
        loop {
            let p = v[top];
            let pf = p as f64;
            s = ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * (qf - pf));
            // z[0] = −∞, so this never pops the first parabola.
            if s <= z[top] {
                top -= 1;
            } else {
                break;
            }
        }
        top += 1;
        v[top] = q;
        z[top] = s;
        z[top + 1] = f64::INFINITY;
        k = Some(top);
    }
    if k.is_none() {
        d.fill(f64::INFINITY);
        return;
    }
    let mut j = 0;
    for (q, dq) in d.iter_mut().enumerate() {
        let qf = q as f64;
        while z[j + 1] < qf {
            j += 1;
        }
        let p = v[j];
        let dp = qf - p as f64;
        *dq = dp * dp + f[p];
    }
}

/// The occupancy feature: `exp(−d²/σ²)` of the distance transform (σ = [`OCC_SIGMA_CELLS`]),
/// row-major as the crop: 1 on obstacles, falling to 0 far from them (and 0 everywhere when the
/// crop holds no obstacle).
pub fn occupancy_feature(occupancy: &[u8; MAP_LEN], out: &mut [f32; MAP_LEN]) {
    squared_distance_transform(occupancy, out);
    let inv_sigma2 = 1.0 / (OCC_SIGMA_CELLS * OCC_SIGMA_CELLS);
    for v in out.iter_mut() {
        *v = (-f64::from(*v) * inv_sigma2).exp() as f32;
    }
}

/// All inputs of the learned policy for one agent at one tick, fixed-size so it can be reused
/// and copied into batches without allocation.
#[derive(Clone, Debug, PartialEq)]
pub struct Features {
    /// `s_ego = [‖g−p‖, v_pref, ψ_ego, r]`.
    pub ego: [f32; EGO_LEN],
    /// The robot itself as an observed agent (see [`ego_token`]).
    pub ego_token: [f32; OBS_LEN],
    /// `s_obs_j` per neighbour, nearest first as observed; rows past `neighbor_count` are zero.
    pub neighbors: [[f32; OBS_LEN]; MAX_NEIGHBORS],
    pub neighbor_count: usize,
    /// Agent id of each neighbour row (0 past `neighbor_count`), to address messages to them.
    pub neighbor_ids: [u32; MAX_NEIGHBORS],
    /// [`occupancy_feature`] of the crop.
    pub occupancy: [f32; MAP_LEN],
}

impl Default for Features {
    fn default() -> Self {
        Self {
            ego: [0.0; EGO_LEN],
            ego_token: [0.0; OBS_LEN],
            neighbors: [[0.0; OBS_LEN]; MAX_NEIGHBORS],
            neighbor_count: 0,
            neighbor_ids: [0; MAX_NEIGHBORS],
            occupancy: [0.0; MAP_LEN],
        }
    }
}

impl Features {
    /// Encodes one observation; refuses an observation that fails [`check_observation`].
    pub fn from_observation(obs: &Observation) -> Result<Self, FeatureError> {
        let mut f = Self::default();
        f.write_into(obs)?;
        Ok(f)
    }

    /// Same as [`Features::from_observation`] but reuses `self`, for per-tick loops. On error
    /// `self` is left unchanged.
    pub fn write_into(&mut self, obs: &Observation) -> Result<(), FeatureError> {
        check_observation(obs)?;
        let frame = EgoFrame::of(obs);
        let r_i = f64::from(obs.ego.radius);
        self.ego = ego_state(obs, &frame);
        self.ego_token = ego_token(obs, &frame);
        let neighbors = obs.neighbors();
        self.neighbor_count = neighbors.len();
        for (k, (row, id)) in self
            .neighbors
            .iter_mut()
            .zip(self.neighbor_ids.iter_mut())
            .enumerate()
        {
            match neighbors.get(k) {
                Some(n) => {
                    *row = observed_entry(
                        &frame,
                        r_i,
                        to_f64(n.position),
                        to_f64(n.velocity),
                        f64::from(n.radius),
                    );
                    *id = n.id;
                }
                None => {
                    *row = [0.0; OBS_LEN];
                    *id = 0;
                }
            }
        }
        occupancy_feature(&obs.occupancy, &mut self.occupancy);
        Ok(())
    }

    /// Packs into the flat layout training uses, at the `FLAT_*` offsets: ego (4), ego token (7),
    /// neighbours (32 × 7, zero-padded), mask (32: 1.0 per valid neighbour), occupancy (900).
    /// `out` may be any slice (e.g. one row of a NumPy batch) but must be exactly
    /// [`FLAT_LEN`] long.
    pub fn write_flat(&self, out: &mut [f32]) -> Result<(), FeatureError> {
        if out.len() != FLAT_LEN {
            return Err(FeatureError::FlatLength {
                expected: FLAT_LEN,
                found: out.len(),
            });
        }
        out[FLAT_EGO..FLAT_EGO_TOKEN].copy_from_slice(&self.ego);
        out[FLAT_EGO_TOKEN..FLAT_NEIGHBORS].copy_from_slice(&self.ego_token);
        for (dst, row) in out[FLAT_NEIGHBORS..FLAT_MASK]
            .chunks_exact_mut(OBS_LEN)
            .zip(&self.neighbors)
        {
            dst.copy_from_slice(row);
        }
        for (k, m) in out[FLAT_MASK..FLAT_OCCUPANCY].iter_mut().enumerate() {
            *m = if k < self.neighbor_count { 1.0 } else { 0.0 };
        }
        out[FLAT_OCCUPANCY..].copy_from_slice(&self.occupancy);
        Ok(())
    }

    /// [`Features::write_flat`] into a new array.
    pub fn to_flat(&self) -> [f32; FLAT_LEN] {
        let mut out = [0.0; FLAT_LEN];
        // Cannot fail: the array has exactly FLAT_LEN elements.
        let _ = self.write_flat(&mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use murmur_protocol::{EgoState, Neighbor};
    use std::f32::consts::{FRAC_PI_2, PI};

    const TOL: f32 = 1e-6;

    fn assert_close(actual: &[f32], expected: &[f32]) {
        assert_eq!(actual.len(), expected.len());
        for (k, (a, e)) in actual.iter().zip(expected).enumerate() {
            assert!(
                (a - e).abs() <= TOL,
                "index {k}: got {a}, expected {e}\n{actual:?}"
            );
        }
    }

    fn obs(ego: EgoState, neighbors: &[Neighbor]) -> Observation {
        Observation::of(0, ego, neighbors)
    }

    /// Robot at (1,2) heading π/2 toward goal (1,5); neighbour at (3,2) moving (0,−1).
    fn worked_example() -> Observation {
        obs(
            EgoState {
                position: [1.0, 2.0],
                velocity: [0.0, 1.0],
                goal: [1.0, 5.0],
                heading: FRAC_PI_2,
                radius: 0.5,
                v_pref: 1.0,
                initial_goal_distance: 3.0,
            },
            &[Neighbor {
                id: 9,
                position: [3.0, 2.0],
                velocity: [0.0, -1.0],
                radius: 0.4,
            }],
        )
    }

    #[test]
    fn worked_example_by_hand() {
        let f = Features::from_observation(&worked_example()).unwrap();
        // x̂ = (0,3)/3 = (0,1), ŷ = (−1,0). ‖g−p‖ = 3, ψ_ego = π/2 − π/2 = 0.
        assert_close(&f.ego, &[3.0, 1.0, 0.0, 0.5]);
        // Own velocity (0,1): ṽ = ((0,1)·x̂, (0,1)·ŷ) = (1, 0); d_a = 0 − 2·0.5, sum = 2·0.5.
        assert_close(&f.ego_token, &[0.0, 0.0, 1.0, 0.0, 0.5, -1.0, 1.0]);
        // Relative position (2,0): p̃ = (2·0 + 0·1, 2·(−1) + 0·0) = (0, −2): on the right.
        // Velocity (0,−1): ṽ = (−1, 0). d_a = 2 − 0.5 − 0.4 = 1.1, r_i + r_j = 0.9.
        assert_close(&f.neighbors[0], &[0.0, -2.0, -1.0, 0.0, 0.4, 1.1, 0.9]);
        assert_eq!(f.neighbor_count, 1);
        assert_eq!(f.neighbor_ids[0], 9);
        assert!(f.neighbors[1..].iter().all(|r| *r == [0.0; OBS_LEN]));
        assert!(f.neighbor_ids[1..].iter().all(|&id| id == 0));
        // No obstacle in the crop: exp(−∞) everywhere.
        assert!(f.occupancy.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn goal_straight_along_negative_x() {
        let o = obs(
            EgoState {
                position: [0.0, 0.0],
                velocity: [1.0, 0.0],
                goal: [-4.0, 0.0],
                heading: 0.0,
                radius: 0.5,
                v_pref: 1.0,
                initial_goal_distance: 4.0,
            },
            &[Neighbor {
                id: 3,
                position: [-2.0, 1.0],
                velocity: [0.5, 0.0],
                radius: 0.5,
            }],
        );
        let f = Features::from_observation(&o).unwrap();
        // x̂ = (−1,0), ŷ = (0,−1). Heading 0 relative to x̂ (angle π) is −π, wrapped to +π.
        assert_close(&f.ego, &[4.0, 1.0, PI, 0.5]);
        assert_eq!(f.ego[2], PI);
        // Own velocity (1,0) points away from the goal: ṽ = (−1, 0).
        assert_close(&f.ego_token, &[0.0, 0.0, -1.0, 0.0, 0.5, -1.0, 1.0]);
        // Relative (−2,1): p̃ = (2, −1) (ahead, to the right); ṽ = (−0.5, 0);
        // d_a = √5 − 1.
        let da = 5.0f32.sqrt() - 1.0;
        assert_close(&f.neighbors[0], &[2.0, -1.0, -0.5, 0.0, 0.5, da, 1.0]);
    }

    #[test]
    fn on_the_goal_the_heading_defines_the_frame() {
        let o = obs(
            EgoState {
                position: [2.0, -1.0],
                velocity: [0.0, 0.0],
                goal: [2.0, -1.0],
                heading: FRAC_PI_2,
                radius: 0.5,
                v_pref: 1.0,
                initial_goal_distance: 6.0,
            },
            // Straight ahead along the heading (+y world), 1.5 m away.
            &[Neighbor {
                id: 1,
                position: [2.0, 0.5],
                velocity: [1.0, 0.0],
                radius: 0.25,
            }],
        );
        let f = Features::from_observation(&o).unwrap();
        assert_eq!(f.ego, [0.0, 1.0, 0.0, 0.5]);
        assert_close(&f.ego_token, &[0.0, 0.0, 0.0, 0.0, 0.5, -1.0, 1.0]);
        // x̂ = (0,1), ŷ = (−1,0): relative (0,1.5) → (1.5, 0); velocity (1,0) → (0, −1).
        assert_close(&f.neighbors[0], &[1.5, 0.0, 0.0, -1.0, 0.25, 0.75, 0.75]);
    }

    #[test]
    fn invalid_or_non_finite_observations_are_refused() {
        let bad = Observation {
            neighbor_count: 33,
            ..Observation::default()
        };
        assert_eq!(
            Features::from_observation(&bad),
            Err(FeatureError::Observation(ObservationError::NeighborCount(
                33
            )))
        );
        let mut nan = worked_example();
        nan.ego.goal[1] = f32::NAN;
        // Non-finite values are refused by the observation's own validation, before any
        // feature is computed.
        assert_eq!(
            Features::from_observation(&nan),
            Err(FeatureError::Observation(ObservationError::NotFinite(
                "ego.goal"
            )))
        );
        let mut inf = worked_example();
        inf.neighbors[0].velocity[0] = f32::INFINITY;
        assert!(matches!(
            Features::from_observation(&inf),
            Err(FeatureError::Observation(ObservationError::NotFinite(_)))
        ));
        // Garbage past neighbor_count is ignored.
        let mut tail = worked_example();
        tail.neighbors[5].position[0] = f32::NAN;
        assert!(Features::from_observation(&tail).is_ok());
    }

    #[test]
    fn write_into_reuses_the_buffer_and_clears_stale_rows() {
        let mut three = worked_example();
        three.neighbor_count = 3;
        three.neighbors[1] = Neighbor {
            id: 4,
            position: [0.0, 0.0],
            velocity: [1.0, 1.0],
            radius: 0.5,
        };
        three.neighbors[2] = Neighbor {
            id: 5,
            position: [5.0, 5.0],
            velocity: [0.0, 0.0],
            radius: 0.5,
        };
        three.occupancy[0] = 1;
        let mut f = Features::from_observation(&three).unwrap();
        let one = worked_example();
        f.write_into(&one).unwrap();
        assert_eq!(f, Features::from_observation(&one).unwrap());
        // A refused observation leaves the buffer as it was.
        let before = f.clone();
        let bad = Observation { version: 0, ..one };
        assert!(f.write_into(&bad).is_err());
        assert_eq!(f, before);
    }

    #[test]
    fn flat_layout() {
        assert_eq!(
            (
                FLAT_EGO,
                FLAT_EGO_TOKEN,
                FLAT_NEIGHBORS,
                FLAT_MASK,
                FLAT_OCCUPANCY,
                FLAT_LEN
            ),
            (0, 4, 11, 235, 267, 1167)
        );
        let mut o = worked_example();
        o.occupancy[0] = 1;
        let f = Features::from_observation(&o).unwrap();
        let flat = f.to_flat();
        assert_eq!(flat[..4], f.ego);
        assert_eq!(flat[4..11], f.ego_token);
        assert_eq!(flat[11..18], f.neighbors[0]);
        assert!(flat[18..235].iter().all(|&v| v == 0.0));
        assert_eq!(flat[235], 1.0);
        assert!(flat[236..267].iter().all(|&v| v == 0.0));
        assert_eq!(flat[267], 1.0); // obstacle cell (0, 0)
        assert_eq!(flat[268], (-1.0f64 / 25.0).exp() as f32); // its neighbour, d = 1 cell
        assert_eq!(flat[267..], f.occupancy);
        let mut short = vec![0.0; FLAT_LEN - 1];
        assert_eq!(
            f.write_flat(&mut short),
            Err(FeatureError::FlatLength {
                expected: FLAT_LEN,
                found: FLAT_LEN - 1
            })
        );
    }

    fn brute_force_sq(occ: &[u8; MAP_LEN]) -> [f32; MAP_LEN] {
        let mut out = [f32::INFINITY; MAP_LEN];
        for r in 0..MAP_CELLS {
            for c in 0..MAP_CELLS {
                for rr in 0..MAP_CELLS {
                    for cc in 0..MAP_CELLS {
                        if occ[rr * MAP_CELLS + cc] != 0 {
                            let dr = r as f32 - rr as f32;
                            let dc = c as f32 - cc as f32;
                            let d = dr * dr + dc * dc;
                            let o = &mut out[r * MAP_CELLS + c];
                            *o = o.min(d);
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn distance_transform_of_a_single_cell() {
        let mut occ = [0u8; MAP_LEN];
        occ[10 * MAP_CELLS + 12] = 1;
        let mut d = [0.0; MAP_LEN];
        distance_transform(&occ, &mut d);
        let at = |r: usize, c: usize| d[r * MAP_CELLS + c];
        assert_eq!(at(10, 12), 0.0);
        assert_eq!(at(10, 13), 1.0);
        assert_eq!(at(9, 12), 1.0);
        assert_eq!(at(11, 13), 2.0f32.sqrt());
        assert_eq!(at(12, 12), 2.0);
        assert_eq!(at(13, 16), 5.0);
        assert_eq!(at(0, 0), (100.0f32 + 144.0).sqrt());
        assert_eq!(at(29, 29), (19.0f32 * 19.0 + 17.0 * 17.0).sqrt());
    }

    #[test]
    fn distance_transform_matches_brute_force() {
        let mut patterns: Vec<[u8; MAP_LEN]> = Vec::new();
        // Corners only.
        let mut corners = [0u8; MAP_LEN];
        for k in [0, MAP_CELLS - 1, MAP_LEN - MAP_CELLS, MAP_LEN - 1] {
            corners[k] = 1;
        }
        patterns.push(corners);
        // A wall with a gap, and a diagonal.
        let mut wall = [0u8; MAP_LEN];
        for r in 0..MAP_CELLS {
            if !(12..15).contains(&r) {
                wall[r * MAP_CELLS + 20] = 1;
            }
            wall[r * MAP_CELLS + r] = 1;
        }
        patterns.push(wall);
        // Pseudo-random sparse and dense patterns (fixed LCG).
        let mut state = 0x2545_f491_u32;
        for density in [2u32, 20, 60, 95] {
            let mut p = [0u8; MAP_LEN];
            for v in p.iter_mut() {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                *v = u8::from((state >> 8) % 100 < density);
            }
            patterns.push(p);
        }
        for occ in &patterns {
            let mut fast = [0.0; MAP_LEN];
            squared_distance_transform(occ, &mut fast);
            assert_eq!(fast, brute_force_sq(occ));
        }
    }

    #[test]
    fn empty_crop_is_all_infinite_and_its_feature_all_zero() {
        let occ = [0u8; MAP_LEN];
        let mut d = [0.0; MAP_LEN];
        distance_transform(&occ, &mut d);
        assert!(d.iter().all(|&v| v == f32::INFINITY));
        occupancy_feature(&occ, &mut d);
        assert!(d.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn full_crop_is_all_zero_and_its_feature_all_one() {
        let occ = [1u8; MAP_LEN];
        let mut d = [9.0; MAP_LEN];
        distance_transform(&occ, &mut d);
        assert!(d.iter().all(|&v| v == 0.0));
        occupancy_feature(&occ, &mut d);
        assert!(d.iter().all(|&v| v == 1.0));
    }

    #[test]
    fn occupancy_feature_is_a_gaussian_of_the_distance() {
        let mut occ = [0u8; MAP_LEN];
        occ[15 * MAP_CELLS + 15] = 1;
        let mut f = [0.0; MAP_LEN];
        occupancy_feature(&occ, &mut f);
        let at = |r: usize, c: usize| f[r * MAP_CELLS + c];
        assert_eq!(at(15, 15), 1.0);
        assert_eq!(at(15, 20), (-1.0f64).exp() as f32); // d = σ = 5 cells
        assert_eq!(at(16, 16), (-2.0f64 / 25.0).exp() as f32);
    }
}
