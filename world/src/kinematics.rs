//! Unicycle kinematics (architecture §4): heading first, then position.

use crate::geometry::Vec2;

pub use murmur_protocol::wrap_angle;

/// The world's reading of a commanded action: speed clamped to [0, v_pref] (NaN reads as 0, so
/// a broken policy stands still instead of poisoning the state), turn wrapped to (−π, π].
pub fn sanitize_command(speed: f64, turn: f64, v_pref: f64) -> (f64, f64) {
    let speed = if speed.is_nan() {
        0.0
    } else {
        speed.clamp(0.0, v_pref)
    };
    let turn = if turn.is_finite() {
        wrap_angle(turn)
    } else {
        0.0
    };
    (speed, turn)
}

/// One unicycle step: returns the new (position, heading, velocity).
pub fn unicycle_step(p: Vec2, heading: f64, speed: f64, turn: f64, dt: f64) -> (Vec2, f64, Vec2) {
    let (q, h, v) = murmur_protocol::unicycle([p.x, p.y], heading, speed, turn, dt);
    (Vec2::new(q[0], q[1]), h, Vec2::new(v[0], v[1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn heading_turns_before_moving() {
        let (p, h, v) = unicycle_step(Vec2::new(1.0, 2.0), 0.0, 1.0, PI / 2.0, 0.1);
        assert_eq!(h, PI / 2.0);
        assert!((p - Vec2::new(1.0, 2.1)).norm() < 1e-12);
        assert!((v - Vec2::new(0.0, 1.0)).norm() < 1e-12);
    }

    #[test]
    fn commands_are_clamped_and_wrapped() {
        assert_eq!(sanitize_command(2.0, 0.1, 1.0), (1.0, 0.1));
        assert_eq!(sanitize_command(-1.0, 3.0 * PI, 1.0), (0.0, PI));
        assert_eq!(sanitize_command(f64::NAN, f64::NAN, 1.0), (0.0, 0.0));
    }
}
