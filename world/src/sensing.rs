//! What each robot perceives: neighbours inside the sensing radius and the local map crop.

use crate::geometry::Vec2;
use murmur_protocol::{MAX_NEIGHBORS, SENSING_RADIUS};

/// Indices of the agents that `me` observes: centre distance strictly below the sensing radius
/// (the paper's `‖p_j − p_i‖ < r_neighbor`), nearest first, ties by index, at most 32.
pub fn neighbours(me: usize, positions: &[Vec2]) -> Vec<usize> {
    let p = positions[me];
    let mut found: Vec<(f64, usize)> = positions
        .iter()
        .enumerate()
        .filter(|&(j, _)| j != me)
        .map(|(j, q)| ((q - p).norm(), j))
        .filter(|&(d, _)| d < SENSING_RADIUS)
        .collect();
    found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    found.truncate(MAX_NEIGHBORS);
    found.into_iter().map(|(_, j)| j).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_first_and_strictly_inside_radius() {
        let ps = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(8.0, 0.0), // exactly at the sensing radius: not observed
            Vec2::new(0.0, 3.0),
            Vec2::new(-1.0, 0.0),
            Vec2::new(7.999, 0.0),
            Vec2::new(0.0, -3.0), // ties with 2: lower index first
        ];
        assert_eq!(neighbours(0, &ps), vec![3, 2, 5, 4]);
        // From (8, 0) only agent 4 is closer than 8 m; agent 0 sits exactly at 8 m.
        assert_eq!(neighbours(1, &ps), vec![4]);
    }

    #[test]
    fn at_most_max_neighbors() {
        let ps: Vec<Vec2> = (0..50).map(|k| Vec2::new(0.1 * k as f64, 0.0)).collect();
        let n = neighbours(0, &ps);
        assert_eq!(n.len(), MAX_NEIGHBORS);
        assert_eq!(n, (1..=32).collect::<Vec<_>>());
    }
}
