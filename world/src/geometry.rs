//! Static obstacle shapes and the exact distance queries that collisions and rewards need.
//!
//! Collisions are decided on exact geometry, not on the 0.1 m grid: the grid is what robots
//! *see*, the shapes are what they *hit*.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

pub type Vec2 = Vector2<f64>;

/// A static obstacle. Polygons are simple (non-self-intersecting), either orientation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Shape {
    /// Axis-aligned rectangle given by its centre and full size.
    Rect {
        center: [f64; 2],
        size: [f64; 2],
    },
    Circle {
        center: [f64; 2],
        radius: f64,
    },
    Polygon {
        vertices: Vec<[f64; 2]>,
    },
}

pub fn v2(a: [f64; 2]) -> Vec2 {
    Vec2::new(a[0], a[1])
}

/// Distance from `p` to the segment `a`–`b`.
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

/// Whether the closed segments `p1`–`p2` and `q1`–`q2` share a point (touching counts).
pub fn segments_intersect(p1: Vec2, p2: Vec2, q1: Vec2, q2: Vec2) -> bool {
    let cross = |o: Vec2, a: Vec2, b: Vec2| (a - o).perp(&(b - o));
    let on = |o: Vec2, a: Vec2, b: Vec2| {
        a.x.min(b.x) <= o.x && o.x <= a.x.max(b.x) && a.y.min(b.y) <= o.y && o.y <= a.y.max(b.y)
    };
    let (d1, d2) = (cross(q1, q2, p1), cross(q1, q2, p2));
    let (d3, d4) = (cross(p1, p2, q1), cross(p1, p2, q2));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on(p1, q1, q2))
        || (d2 == 0.0 && on(p2, q1, q2))
        || (d3 == 0.0 && on(q1, p1, p2))
        || (d4 == 0.0 && on(q2, p1, p2))
}

impl Shape {
    /// Whether the segment `a`–`b` passes through the shape (or touches it): the line of sight
    /// between two robots is blocked by it. Exact, like the collisions.
    pub fn blocks(&self, a: Vec2, b: Vec2) -> bool {
        if let Shape::Circle { center, radius } = self {
            return point_segment_distance(v2(*center), a, b) <= *radius;
        }
        if self.contains(a) || self.contains(b) {
            return true;
        }
        let ring = self.outline();
        (0..ring.len()).any(|i| segments_intersect(a, b, ring[i], ring[(i + 1) % ring.len()]))
    }

    /// Whether `p` lies inside or on the boundary.
    pub fn contains(&self, p: Vec2) -> bool {
        self.signed_distance(p) <= 0.0
    }

    /// Distance from `p` to the shape's boundary, negative inside.
    pub fn signed_distance(&self, p: Vec2) -> f64 {
        match self {
            Shape::Rect { center, size } => {
                let d = (p - v2(*center)).abs() - Vec2::new(size[0] / 2.0, size[1] / 2.0);
                let outside = Vec2::new(d.x.max(0.0), d.y.max(0.0)).norm();
                let inside = d.x.max(d.y).min(0.0);
                outside + inside
            }
            Shape::Circle { center, radius } => (p - v2(*center)).norm() - radius,
            Shape::Polygon { vertices } => {
                let n = vertices.len();
                let mut dist = f64::INFINITY;
                let mut inside = false;
                for i in 0..n {
                    let a = v2(vertices[i]);
                    let b = v2(vertices[(i + 1) % n]);
                    dist = dist.min(point_segment_distance(p, a, b));
                    // Even-odd rule by a horizontal ray to +x.
                    if (a.y > p.y) != (b.y > p.y) {
                        let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
                        if p.x < x {
                            inside = !inside;
                        }
                    }
                }
                if inside { -dist } else { dist }
            }
        }
    }

    /// Axis-aligned bounding box (min, max).
    pub fn bounds(&self) -> (Vec2, Vec2) {
        match self {
            Shape::Rect { center, size } => {
                let h = Vec2::new(size[0] / 2.0, size[1] / 2.0);
                (v2(*center) - h, v2(*center) + h)
            }
            Shape::Circle { center, radius } => {
                let r = Vec2::new(*radius, *radius);
                (v2(*center) - r, v2(*center) + r)
            }
            Shape::Polygon { vertices } => {
                let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
                let mut hi = -lo;
                for v in vertices {
                    lo = lo.inf(&v2(*v));
                    hi = hi.sup(&v2(*v));
                }
                (lo, hi)
            }
        }
    }

    /// The outline as a closed polygon (circles as 32-gons), for plotting.
    pub fn outline(&self) -> Vec<Vec2> {
        match self {
            Shape::Rect { center, size } => {
                let (c, h) = (v2(*center), Vec2::new(size[0] / 2.0, size[1] / 2.0));
                vec![
                    c + Vec2::new(-h.x, -h.y),
                    c + Vec2::new(h.x, -h.y),
                    c + Vec2::new(h.x, h.y),
                    c + Vec2::new(-h.x, h.y),
                ]
            }
            Shape::Circle { center, radius } => (0..32)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 32.0;
                    v2(*center) + Vec2::new(a.cos(), a.sin()) * *radius
                })
                .collect(),
            Shape::Polygon { vertices } => vertices.iter().map(|v| v2(*v)).collect(),
        }
    }

    /// Checks the shape's own parameters; `field` names it in the message (e.g. `obstacle[2]`).
    pub fn validate(&self, field: &str) -> Result<(), String> {
        let finite = |xs: &[f64]| xs.iter().all(|x| x.is_finite());
        match self {
            Shape::Rect { center, size } => {
                if !finite(center) || !finite(size) {
                    return Err(format!("{field}: rect values must be finite"));
                }
                if size[0] <= 0.0 || size[1] <= 0.0 {
                    return Err(format!(
                        "{field}.size = [{}, {}]: both sides must be > 0",
                        size[0], size[1]
                    ));
                }
            }
            Shape::Circle { center, radius } => {
                if !finite(center) || !radius.is_finite() || *radius <= 0.0 {
                    return Err(format!("{field}.radius = {radius}: must be finite and > 0"));
                }
            }
            Shape::Polygon { vertices } => {
                if vertices.len() < 3 {
                    return Err(format!(
                        "{field}.vertices: a polygon needs at least 3 vertices, found {}",
                        vertices.len()
                    ));
                }
                if !vertices.iter().all(|v| finite(v)) {
                    return Err(format!("{field}.vertices: values must be finite"));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rect_signed_distance() {
        let r = Shape::Rect {
            center: [1.0, 1.0],
            size: [2.0, 4.0],
        };
        assert_eq!(r.signed_distance(Vec2::new(1.0, 1.0)), -1.0);
        assert_eq!(r.signed_distance(Vec2::new(3.0, 1.0)), 1.0);
        assert_eq!(r.signed_distance(Vec2::new(5.0, 7.0)), 5.0); // from corner (2, 3): (3, 4)
    }

    #[test]
    fn rect_corner_distance_is_euclidean() {
        let r = Shape::Rect {
            center: [0.0, 0.0],
            size: [2.0, 2.0],
        };
        assert_eq!(r.signed_distance(Vec2::new(4.0, 5.0)), 5.0); // from corner (1,1): (3,4)
        assert!(r.contains(Vec2::new(1.0, 0.0)));
    }

    #[test]
    fn circle_and_polygon() {
        let c = Shape::Circle {
            center: [0.0, 0.0],
            radius: 1.0,
        };
        assert_eq!(c.signed_distance(Vec2::new(3.0, 4.0)), 4.0);
        let tri = Shape::Polygon {
            vertices: vec![[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]],
        };
        assert_eq!(tri.signed_distance(Vec2::new(1.0, 1.0)), -1.0);
        assert_eq!(tri.signed_distance(Vec2::new(-3.0, 0.0)), 3.0);
        assert_eq!(tri.signed_distance(Vec2::new(2.0, -2.0)), 2.0);
        // Clockwise order gives the same answers.
        let cw = Shape::Polygon {
            vertices: vec![[0.0, 0.0], [0.0, 4.0], [4.0, 0.0]],
        };
        assert_eq!(cw.signed_distance(Vec2::new(1.0, 1.0)), -1.0);
    }

    #[test]
    fn segments_cross_touch_or_miss() {
        let v = Vec2::new;
        assert!(segments_intersect(
            v(0.0, 0.0),
            v(2.0, 2.0),
            v(0.0, 2.0),
            v(2.0, 0.0)
        ));
        assert!(!segments_intersect(
            v(0.0, 0.0),
            v(1.0, 0.0),
            v(0.0, 1.0),
            v(1.0, 1.0)
        ));
        // An end point on the other segment counts; collinear but apart does not.
        assert!(segments_intersect(
            v(0.0, 0.0),
            v(1.0, 0.0),
            v(1.0, 0.0),
            v(1.0, 5.0)
        ));
        assert!(segments_intersect(
            v(0.0, 0.0),
            v(2.0, 0.0),
            v(1.0, 0.0),
            v(3.0, 0.0)
        ));
        assert!(!segments_intersect(
            v(0.0, 0.0),
            v(1.0, 0.0),
            v(2.0, 0.0),
            v(3.0, 0.0)
        ));
    }

    #[test]
    fn a_shape_blocks_the_segments_through_it_only() {
        let v = Vec2::new;
        let wall = Shape::Rect {
            center: [0.0, 0.0],
            size: [0.2, 4.0],
        };
        assert!(wall.blocks(v(-3.0, 0.0), v(3.0, 0.0)));
        assert!(
            wall.blocks(v(-3.0, 2.0), v(3.0, 2.0)),
            "grazing the top edge"
        );
        assert!(!wall.blocks(v(-3.0, 2.1), v(3.0, 2.1)));
        assert!(
            !wall.blocks(v(-3.0, 0.0), v(-1.0, 0.0)),
            "short of the wall"
        );
        let c = Shape::Circle {
            center: [0.0, 1.0],
            radius: 1.0,
        };
        assert!(c.blocks(v(-2.0, 0.0), v(2.0, 0.0)), "tangent");
        assert!(!c.blocks(v(-2.0, -0.01), v(2.0, -0.01)));
        let tri = Shape::Polygon {
            vertices: vec![[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]],
        };
        assert!(tri.blocks(v(1.0, 1.0), v(9.0, 9.0)), "starting inside");
        assert!(!tri.blocks(v(3.0, 3.0), v(9.0, 9.0)));
    }

    #[test]
    fn validation_names_the_field_and_value() {
        let r = Shape::Rect {
            center: [0.0, 0.0],
            size: [0.0, 1.0],
        };
        assert_eq!(
            r.validate("obstacle[3]").unwrap_err(),
            "obstacle[3].size = [0, 1]: both sides must be > 0"
        );
        let c = Shape::Circle {
            center: [0.0, 0.0],
            radius: -1.0,
        };
        assert!(
            c.validate("obstacle[0]")
                .unwrap_err()
                .contains("radius = -1")
        );
    }
}
