//! The global occupancy grid (0.1 m) and each robot's heading-aligned 30×30 crop.

use crate::geometry::{Shape, Vec2};
use murmur_protocol::{MAP_CELLS, MAP_LEN, MAP_RESOLUTION};

/// Occupancy of the whole map: a cell is occupied when its centre lies in an obstacle.
/// Everything outside the grid reads as free: the maps are open worlds unless they draw walls.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    /// World position of the corner of cell (0, 0).
    pub origin: Vec2,
    pub resolution: f64,
    pub width: usize,
    pub height: usize,
    /// Row-major, row = y index.
    pub cells: Vec<u8>,
}

impl OccupancyGrid {
    /// Rasterises `shapes` over their bounding box (plus one cell). An empty map is a 0×0 grid.
    pub fn rasterize(shapes: &[Shape], resolution: f64) -> Self {
        if shapes.is_empty() {
            return Self {
                origin: Vec2::zeros(),
                resolution,
                width: 0,
                height: 0,
                cells: vec![],
            };
        }
        let (mut lo, mut hi) = shapes[0].bounds();
        for s in &shapes[1..] {
            let (a, b) = s.bounds();
            lo = lo.inf(&a);
            hi = hi.sup(&b);
        }
        let origin = Vec2::new(
            (lo.x / resolution).floor() * resolution - resolution,
            (lo.y / resolution).floor() * resolution - resolution,
        );
        let width = ((hi.x - origin.x) / resolution).ceil() as usize + 2;
        let height = ((hi.y - origin.y) / resolution).ceil() as usize + 2;
        let mut cells = vec![0u8; width * height];
        for s in shapes {
            let (a, b) = s.bounds();
            let (c0, r0) = cell_index(origin, resolution, a);
            let (c1, r1) = cell_index(origin, resolution, b);
            for r in r0.max(0)..=r1.min(height as i64 - 1) {
                for c in c0.max(0)..=c1.min(width as i64 - 1) {
                    let centre = origin + Vec2::new(c as f64 + 0.5, r as f64 + 0.5) * resolution;
                    if s.contains(centre) {
                        cells[r as usize * width + c as usize] = 1;
                    }
                }
            }
        }
        Self {
            origin,
            resolution,
            width,
            height,
            cells,
        }
    }

    /// Occupancy at a world point (outside the grid: free).
    pub fn at(&self, p: Vec2) -> u8 {
        let (c, r) = cell_index(self.origin, self.resolution, p);
        if c < 0 || r < 0 || c >= self.width as i64 || r >= self.height as i64 {
            return 0;
        }
        self.cells[r as usize * self.width + c as usize]
    }

    /// The 30×30 crop centred on `p`, aligned with `heading`, in the layout documented on
    /// `Observation::occupancy`: cell (row, col) samples the robot-frame point
    /// ((col + 0.5 − 15)·res, (row + 0.5 − 15)·res), x forward, y left.
    pub fn crop(&self, p: Vec2, heading: f64, out: &mut [u8; MAP_LEN]) {
        let (s, c) = heading.sin_cos();
        let half = MAP_CELLS as f64 / 2.0;
        for row in 0..MAP_CELLS {
            let y = (row as f64 + 0.5 - half) * MAP_RESOLUTION;
            for col in 0..MAP_CELLS {
                let x = (col as f64 + 0.5 - half) * MAP_RESOLUTION;
                let w = p + Vec2::new(c * x - s * y, s * x + c * y);
                out[row * MAP_CELLS + col] = self.at(w);
            }
        }
    }
}

fn cell_index(origin: Vec2, resolution: f64, p: Vec2) -> (i64, i64) {
    (
        ((p.x - origin.x) / resolution).floor() as i64,
        ((p.y - origin.y) / resolution).floor() as i64,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn count(crop: &[u8; MAP_LEN]) -> usize {
        crop.iter().filter(|&&v| v == 1).count()
    }

    #[test]
    fn rasterizes_rect_by_cell_centres() {
        // 0.4 m × 0.2 m rect at (1.05, 1.05)±: covers exactly 4 × 2 cell centres.
        let g = OccupancyGrid::rasterize(
            &[Shape::Rect {
                center: [1.0, 1.0],
                size: [0.4, 0.2],
            }],
            0.1,
        );
        assert_eq!(g.cells.iter().filter(|&&v| v == 1).count(), 4 * 2);
        assert_eq!(g.at(Vec2::new(0.85, 1.0)), 1);
        assert_eq!(g.at(Vec2::new(0.75, 1.0)), 0);
        assert_eq!(g.at(Vec2::new(100.0, 100.0)), 0);
    }

    #[test]
    fn crop_is_heading_aligned() {
        // A 0.25 m square obstacle centred 1 m north of the robot: it covers the four global
        // cells centred at x = ±0.05, y = 0.95 and 1.05.
        let g = OccupancyGrid::rasterize(
            &[Shape::Rect {
                center: [0.0, 1.0],
                size: [0.25, 0.25],
            }],
            0.1,
        );
        let mut crop = [0u8; MAP_LEN];
        // Heading east: north is the robot's left (+y): rows 24, 25 (y = 0.95, 1.05) and
        // columns 14, 15 (x = ∓0.05).
        g.crop(Vec2::zeros(), 0.0, &mut crop);
        assert_eq!(count(&crop), 4);
        for row in 22..=27 {
            for col in 12..=17 {
                let y = (row as f64 + 0.5 - 15.0) * 0.1;
                let x = (col as f64 + 0.5 - 15.0) * 0.1;
                let inside = x.abs() < 0.1 && (y - 1.0).abs() < 0.1;
                assert_eq!(crop[row * 30 + col] == 1, inside, "row {row} col {col}");
            }
        }
        // Heading north: the obstacle is straight ahead (+x), so it moves to the columns.
        let mut rotated = [0u8; MAP_LEN];
        g.crop(Vec2::zeros(), FRAC_PI_2, &mut rotated);
        assert_eq!(count(&rotated), count(&crop));
        for row in 0..30 {
            for col in 0..30 {
                // (x, y) in the north-facing frame is (y, −x) in the east-facing one.
                let east_row = col;
                let east_col = 29 - row;
                assert_eq!(
                    rotated[row * 30 + col],
                    crop[east_row * 30 + east_col],
                    "row {row} col {col}"
                );
            }
        }
    }

    #[test]
    fn empty_map_crops_to_free_space() {
        let g = OccupancyGrid::rasterize(&[], 0.1);
        let mut crop = [1u8; MAP_LEN];
        g.crop(Vec2::new(3.0, -2.0), 1.0, &mut crop);
        assert_eq!(count(&crop), 0);
    }
}
