//! The 27 discrete actions of the paper (§III-D): speed × heading change.

use std::f64::consts::PI;

/// Speeds as fractions of the preferred speed.
pub const SPEED_FACTORS: [f64; 3] = [0.0, 0.5, 1.0];
/// Heading changes, radians, in increasing order.
pub const TURN_ANGLES: [f64; 9] = [
    -PI / 6.0,
    -PI / 8.0,
    -PI / 12.0,
    -PI / 24.0,
    0.0,
    PI / 24.0,
    PI / 12.0,
    PI / 8.0,
    PI / 6.0,
];
/// Number of discrete actions.
pub const NUM_ACTIONS: usize = SPEED_FACTORS.len() * TURN_ANGLES.len();

/// One discrete action: speed as a fraction of `v_pref`, and the heading change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionSpec {
    pub speed_factor: f64,
    pub turn: f64,
}

/// The action table; index `k = 9 * speed_index + turn_index`, so index 4 is "stand still,
/// keep heading" and index 22 is "full speed, straight on".
pub const ACTIONS: [ActionSpec; NUM_ACTIONS] = {
    let mut table = [ActionSpec {
        speed_factor: 0.0,
        turn: 0.0,
    }; NUM_ACTIONS];
    let mut s = 0;
    while s < SPEED_FACTORS.len() {
        let mut t = 0;
        while t < TURN_ANGLES.len() {
            table[s * TURN_ANGLES.len() + t] = ActionSpec {
                speed_factor: SPEED_FACTORS[s],
                turn: TURN_ANGLES[t],
            };
            t += 1;
        }
        s += 1;
    }
    table
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_has_every_combination_once() {
        assert_eq!(NUM_ACTIONS, 27);
        for (s, &v) in SPEED_FACTORS.iter().enumerate() {
            for (t, &w) in TURN_ANGLES.iter().enumerate() {
                assert_eq!(
                    ACTIONS[s * 9 + t],
                    ActionSpec {
                        speed_factor: v,
                        turn: w
                    }
                );
            }
        }
        assert_eq!(
            ACTIONS[4],
            ActionSpec {
                speed_factor: 0.0,
                turn: 0.0
            }
        );
        assert_eq!(
            ACTIONS[22],
            ActionSpec {
                speed_factor: 1.0,
                turn: 0.0
            }
        );
        assert_eq!(ACTIONS[26].turn, PI / 6.0);
    }
}
