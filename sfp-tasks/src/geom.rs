//! Exact planar geometry used by the tasks: convex polygon clipping (Sutherland–Hodgman),
//! polygon areas, the T shape, segment/convex-polygon tests and convex offsetting.
//!
//! Everything is `f64`: coverage is a ratio of areas around 6 300 px², and `f64` keeps it exact
//! to far below the 0.95 success threshold's resolution.

/// A point or vector in the plane.
pub type Pt = [f64; 2];

/// A planar pose: translation of the body frame's origin and rotation angle (radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// x of the body frame's origin.
    pub x: f64,
    /// y of the body frame's origin.
    pub y: f64,
    /// Rotation angle in radians (counter-clockwise).
    pub theta: f64,
}

impl Pose {
    /// A pose from its parts.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// Maps a point from the body frame to the world frame.
    pub fn apply(&self, p: Pt) -> Pt {
        let (s, c) = self.theta.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }

    /// Maps a direction (no translation) from the body frame to the world frame.
    pub fn apply_dir(&self, v: Pt) -> Pt {
        let (s, c) = self.theta.sin_cos();
        [c * v[0] - s * v[1], s * v[0] + c * v[1]]
    }

    /// Maps a point from the world frame into the body frame.
    pub fn inverse_apply(&self, p: Pt) -> Pt {
        let (s, c) = self.theta.sin_cos();
        let d = [p[0] - self.x, p[1] - self.y];
        [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
    }
}

/// Wraps an angle into `(-π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

/// 2D cross product `a × b`.
pub fn cross(a: Pt, b: Pt) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// `a − b`.
pub fn sub(a: Pt, b: Pt) -> Pt {
    [a[0] - b[0], a[1] - b[1]]
}

/// `a + s·b`.
pub fn add_scaled(a: Pt, b: Pt, s: f64) -> Pt {
    [a[0] + s * b[0], a[1] + s * b[1]]
}

/// Euclidean norm.
pub fn norm(a: Pt) -> f64 {
    a[0].hypot(a[1])
}

/// Dot product.
pub fn dot(a: Pt, b: Pt) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// Signed area by the shoelace formula: positive for counter-clockwise vertex order.
pub fn signed_area(poly: &[Pt]) -> f64 {
    let n = poly.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        s += cross(poly[i], poly[(i + 1) % n]);
    }
    0.5 * s
}

/// Unsigned area of a simple polygon.
pub fn area(poly: &[Pt]) -> f64 {
    signed_area(poly).abs()
}

/// Clips `subject` (any simple polygon) by the convex polygon `clip` (either orientation) with
/// Sutherland–Hodgman. For a convex `subject` the result is exactly their intersection (possibly
/// empty or degenerate, which has area 0).
pub fn clip_convex(subject: &[Pt], clip: &[Pt]) -> Vec<Pt> {
    let orient = if signed_area(clip) >= 0.0 { 1.0 } else { -1.0 };
    let mut output: Vec<Pt> = subject.to_vec();
    let n = clip.len();
    for i in 0..n {
        if output.is_empty() {
            break;
        }
        let a = clip[i];
        let b = clip[(i + 1) % n];
        let edge = sub(b, a);
        // Inside means on the left of a→b for a counter-clockwise clip polygon.
        let side = |p: Pt| orient * cross(edge, sub(p, a));
        let input = std::mem::take(&mut output);
        let m = input.len();
        for j in 0..m {
            let cur = input[j];
            let prev = input[(j + m - 1) % m];
            let (sc, sp) = (side(cur), side(prev));
            if sc >= 0.0 {
                if sp < 0.0 {
                    output.push(lerp_at_zero(prev, cur, sp, sc));
                }
                output.push(cur);
            } else if sp >= 0.0 {
                output.push(lerp_at_zero(prev, cur, sp, sc));
            }
        }
    }
    output
}

fn lerp_at_zero(p: Pt, q: Pt, sp: f64, sq: f64) -> Pt {
    let t = sp / (sp - sq);
    [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]
}

/// Area of the intersection of two convex polygons.
pub fn convex_intersection_area(a: &[Pt], b: &[Pt]) -> f64 {
    area(&clip_convex(a, b))
}

/// Area of the intersection of two unions of convex parts. Exact when the parts of each union
/// have pairwise disjoint interiors (as the T's bar and stem do: they share only an edge).
pub fn union_intersection_area(a: &[Vec<Pt>], b: &[Vec<Pt>]) -> f64 {
    a.iter().flat_map(|pa| b.iter().map(move |pb| convex_intersection_area(pa, pb))).sum()
}

/// An axis-aligned rectangle `(x0, y0)–(x1, y1)` as a counter-clockwise polygon.
pub fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<Pt> {
    vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
}

/// The T block in its body frame, as diffusion_policy's Push-T defines it: the bar
/// `(−60, 0)–(60, 30)` and the stem `(−15, 30)–(15, 120)`.
pub fn t_parts_local() -> [Vec<Pt>; 2] {
    [rect(-60.0, 0.0, 60.0, 30.0), rect(-15.0, 30.0, 15.0, 120.0)]
}

/// The T's outline (8 vertices, counter-clockwise) in its body frame.
pub const T_OUTLINE: [Pt; 8] = [
    [-60.0, 0.0],
    [60.0, 0.0],
    [60.0, 30.0],
    [15.0, 30.0],
    [15.0, 120.0],
    [-15.0, 120.0],
    [-15.0, 30.0],
    [-60.0, 30.0],
];

/// Area of the T: 120·30 + 30·90 = 6 300.
pub const T_AREA: f64 = 6300.0;

/// The T's two parts placed at `pose`.
pub fn t_parts_world(pose: &Pose) -> Vec<Vec<Pt>> {
    t_parts_local().iter().map(|part| part.iter().map(|&p| pose.apply(p)).collect()).collect()
}

/// Fraction of the T at `goal` covered by the T at `block`: `area(block ∩ goal) / area(goal)`.
pub fn t_coverage(block: &Pose, goal: &Pose) -> f64 {
    union_intersection_area(&t_parts_world(block), &t_parts_world(goal)) / T_AREA
}

/// Distance from point `p` to segment `a`–`b`.
pub fn point_segment_distance(p: Pt, a: Pt, b: Pt) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 { (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    norm(sub(p, add_scaled(a, ab, t)))
}

/// Distance from point `p` to a convex polygon (0 inside).
pub fn point_convex_distance(p: Pt, poly: &[Pt]) -> f64 {
    if point_in_convex(p, poly) {
        return 0.0;
    }
    let n = poly.len();
    (0..n).map(|i| point_segment_distance(p, poly[i], poly[(i + 1) % n])).fold(f64::INFINITY, f64::min)
}

/// Whether `p` lies inside (or on) a convex polygon of either orientation.
pub fn point_in_convex(p: Pt, poly: &[Pt]) -> bool {
    let orient = if signed_area(poly) >= 0.0 { 1.0 } else { -1.0 };
    let n = poly.len();
    (0..n).all(|i| orient * cross(sub(poly[(i + 1) % n], poly[i]), sub(p, poly[i])) >= 0.0)
}

/// Whether segment `a`–`b` passes through the interior of a counter-clockwise convex polygon
/// by more than `eps` of its parameter length (Cyrus–Beck clipping).
pub fn segment_crosses_convex(a: Pt, b: Pt, poly: &[Pt], eps: f64) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let d = sub(b, a);
    let n = poly.len();
    for i in 0..n {
        let p = poly[i];
        let q = poly[(i + 1) % n];
        // Inward normal of a counter-clockwise edge is the edge rotated left.
        let e = sub(q, p);
        let normal = [-e[1], e[0]];
        let num = dot(normal, sub(a, p)); // > 0: a inside this half-plane
        let den = dot(normal, d);
        if den.abs() < 1e-12 {
            // Parallel to this edge: outside, or sliding along it, never through the interior.
            if num <= 0.0 {
                return false;
            }
        } else {
            let t = -num / den;
            if den > 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
        if t0 > t1 {
            return false;
        }
    }
    t1 - t0 > eps
}

/// Convex hull (counter-clockwise, no collinear points) by the monotone chain.
pub fn convex_hull(points: &[Pt]) -> Vec<Pt> {
    let mut pts = points.to_vec();
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let mut hull: Vec<Pt> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Pt>> =
            if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(sub(hull[hull.len() - 1], hull[hull.len() - 2]), sub(p, hull[hull.len() - 2])) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Offsets a counter-clockwise convex polygon outwards by `d`: every edge moves `d` along its
/// outward normal; the result contains the Minkowski sum of the polygon and a disc of radius `d`.
pub fn offset_convex(poly: &[Pt], d: f64) -> Vec<Pt> {
    let n = poly.len();
    let outward = |i: usize| {
        let e = sub(poly[(i + 1) % n], poly[i]);
        let l = norm(e);
        [e[1] / l, -e[0] / l]
    };
    (0..n)
        .map(|i| {
            let n0 = outward((i + n - 1) % n);
            let n1 = outward(i);
            let bis = [n0[0] + n1[0], n0[1] + n1[1]];
            let bl = norm(bis);
            let bis = [bis[0] / bl, bis[1] / bl];
            let cos_half = dot(bis, n1);
            add_scaled(poly[i], bis, d / cos_half)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-9;

    #[test]
    fn rect_intersections_known_cases() {
        let a = rect(0.0, 0.0, 2.0, 2.0);
        // Half overlap.
        assert!((convex_intersection_area(&a, &rect(1.0, 0.0, 3.0, 2.0)) - 2.0).abs() < EPS);
        // Quarter overlap.
        assert!((convex_intersection_area(&a, &rect(1.0, 1.0, 3.0, 3.0)) - 1.0).abs() < EPS);
        // Contained.
        assert!((convex_intersection_area(&a, &rect(0.5, 0.5, 1.5, 1.5)) - 1.0).abs() < EPS);
        // Disjoint and edge-touching.
        assert!(convex_intersection_area(&a, &rect(3.0, 3.0, 4.0, 4.0)).abs() < EPS);
        assert!(convex_intersection_area(&a, &rect(2.0, 0.0, 4.0, 2.0)).abs() < EPS);
        // Identical.
        assert!((convex_intersection_area(&a, &a) - 4.0).abs() < EPS);
        // Clockwise clip polygon gives the same answer.
        let mut cw = rect(1.0, 0.0, 3.0, 2.0);
        cw.reverse();
        assert!((convex_intersection_area(&a, &cw) - 2.0).abs() < EPS);
    }

    #[test]
    fn rotated_square_in_square() {
        // A unit square rotated 45° about the centre of a 2×2 square lies inside it.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let diamond = vec![[1.0, 1.0 - h], [1.0 + h, 1.0], [1.0, 1.0 + h], [1.0 - h, 1.0]];
        assert!((area(&diamond) - 1.0).abs() < EPS);
        let sq = rect(0.0, 0.0, 2.0, 2.0);
        assert!((convex_intersection_area(&diamond, &sq) - 1.0).abs() < EPS);
        // Two squares of side 2 centred together, one rotated 45°: intersection is a regular
        // octagon of area 8(√2 − 1).
        let r = std::f64::consts::SQRT_2;
        let rot = vec![[1.0, 1.0 - r], [1.0 + r, 1.0], [1.0, 1.0 + r], [1.0 - r, 1.0]];
        let want = 8.0 * (std::f64::consts::SQRT_2 - 1.0);
        assert!((convex_intersection_area(&rot, &sq) - want).abs() < 1e-9);
    }

    #[test]
    fn triangle_against_square() {
        let tri = vec![[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]];
        assert!((area(&tri) - 2.0).abs() < EPS);
        assert!((convex_intersection_area(&tri, &rect(0.0, 0.0, 1.0, 1.0)) - 1.0).abs() < EPS);
        assert!((convex_intersection_area(&tri, &rect(1.0, 1.0, 2.0, 2.0))).abs() < EPS);
    }

    #[test]
    fn t_area_and_coverage() {
        let parts = t_parts_local();
        assert!((area(&parts[0]) + area(&parts[1]) - T_AREA).abs() < EPS);
        assert!((area(&T_OUTLINE) - T_AREA).abs() < EPS);
        let goal = Pose::new(256.0, 256.0, std::f64::consts::FRAC_PI_4);
        assert!((t_coverage(&goal, &goal) - 1.0).abs() < 1e-12);
        assert!(t_coverage(&Pose::new(50.0, 50.0, 0.0), &goal) < 1e-12);
        // Shifting an upright T by 10 along x uncovers 10·30 of bar and 10·90 of stem.
        let up = Pose::new(0.0, 0.0, 0.0);
        let cov = t_coverage(&Pose::new(10.0, 0.0, 0.0), &up);
        assert!((cov - (T_AREA - 1200.0) / T_AREA).abs() < 1e-12, "{cov}");
        // Upside down about the bar's top-centre, the T shares nothing but edges.
        assert!(t_coverage(&Pose::new(0.0, 0.0, std::f64::consts::PI), &up) < 1e-9);
    }

    #[test]
    fn poses_round_trip() {
        let pose = Pose::new(3.0, -2.0, 0.7);
        let p = [5.0, 11.0];
        let q = pose.inverse_apply(pose.apply(p));
        assert!((q[0] - p[0]).abs() < 1e-12 && (q[1] - p[1]).abs() < 1e-12);
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn segments_hulls_offsets() {
        let sq = rect(0.0, 0.0, 2.0, 2.0);
        assert!(segment_crosses_convex([-1.0, 1.0], [3.0, 1.0], &sq, 1e-9));
        assert!(!segment_crosses_convex([-1.0, 3.0], [3.0, 3.0], &sq, 1e-9));
        assert!(!segment_crosses_convex([-1.0, 2.0], [3.0, 2.0], &sq, 1e-9), "grazing an edge");
        let hull = convex_hull(&T_OUTLINE);
        assert_eq!(hull.len(), 6);
        assert!(signed_area(&hull) > 0.0);
        let off = offset_convex(&sq, 1.0);
        assert!((area(&off) - 16.0).abs() < 1e-9);
        assert!((point_convex_distance([3.0, 1.0], &sq) - 1.0).abs() < EPS);
        assert!(point_convex_distance([1.0, 1.0], &sq).abs() < EPS);
    }
}
