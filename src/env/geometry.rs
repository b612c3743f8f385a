//! Plane geometry of the arena: points, the arena rectangle, Voronoi cells clipped to it (for
//! Lloyd coverage) and the area of a union of discs inside it (for the coverage reward).
//!
//! - A site's clipped Voronoi cell is the arena rectangle cut by one half-plane per other site,
//!   `{q : (q - (p_i + p_j) / 2) . (p_j - p_i) <= 0}` (Sutherland-Hodgman clipping of a convex
//!   polygon), so it is always a convex polygon inside the arena.
//! - The covered area `|(D_1 u ... u D_n) n A|` is exact: by Green's theorem it is
//!   `1/2 oint (x dy - y dx)` around the region's boundary, which is made of circle arcs that lie
//!   inside the arena and outside every other disc, and of pieces of the arena's edges that lie
//!   inside some disc; each arc `[a, b]` of the circle `(c, r)` contributes
//!   `r^2 (b - a) + r c_x (sin b - sin a) - r c_y (cos b - cos a)` and each segment `P -> Q`
//!   contributes `P_x Q_y - Q_x P_y` to twice the area.
//!
//! Nothing here allocates per call beyond the buffers it is handed or small vectors, and nothing
//! panics on degenerate input: coincident sites, identical or nested discs, discs outside the
//! arena and zero radii are handled (identical discs count once, a site equal to another keeps
//! its cell uncut by it).

use std::f64::consts::TAU;

/// A point (or a vector) of the plane, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Point {
    pub x: f64,
    pub y: f64,
}

impl Point {
    pub const fn new(x: f64, y: f64) -> Self {
        Point { x, y }
    }

    pub fn dot(self, other: Point) -> f64 {
        self.x * other.x + self.y * other.y
    }

    pub fn cross(self, other: Point) -> f64 {
        self.x * other.y - self.y * other.x
    }

    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }

    pub fn norm2(self) -> f64 {
        self.dot(self)
    }

    pub fn scale(self, k: f64) -> Point {
        Point::new(self.x * k, self.y * k)
    }
}

impl std::ops::Add for Point {
    type Output = Point;
    fn add(self, o: Point) -> Point {
        Point::new(self.x + o.x, self.y + o.y)
    }
}

impl std::ops::Sub for Point {
    type Output = Point;
    fn sub(self, o: Point) -> Point {
        Point::new(self.x - o.x, self.y - o.y)
    }
}

/// An axis-aligned rectangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
}

/// The Robotarium arena: 3.2 m x 2 m centred on the origin.
pub const ARENA: Rect = Rect {
    x_min: -1.6,
    x_max: 1.6,
    y_min: -1.0,
    y_max: 1.0,
};

impl Rect {
    pub fn width(&self) -> f64 {
        self.x_max - self.x_min
    }

    pub fn height(&self) -> f64 {
        self.y_max - self.y_min
    }

    pub fn area(&self) -> f64 {
        self.width() * self.height()
    }

    /// Whether `p` lies in the closed rectangle.
    pub fn contains(&self, p: Point) -> bool {
        p.x >= self.x_min && p.x <= self.x_max && p.y >= self.y_min && p.y <= self.y_max
    }

    /// The nearest point of the rectangle.
    pub fn clamp(&self, p: Point) -> Point {
        Point::new(
            p.x.clamp(self.x_min, self.x_max),
            p.y.clamp(self.y_min, self.y_max),
        )
    }

    /// The corners, counter-clockwise from the lower left.
    pub fn corners(&self) -> [Point; 4] {
        [
            Point::new(self.x_min, self.y_min),
            Point::new(self.x_max, self.y_min),
            Point::new(self.x_max, self.y_max),
            Point::new(self.x_min, self.y_max),
        ]
    }
}

/// Clips the convex polygon `poly` to the half-plane `{q : (q - m) . n <= 0}` into `out`.
fn clip_half_plane(poly: &[Point], m: Point, n: Point, out: &mut Vec<Point>) {
    out.clear();
    let Some(&last) = poly.last() else {
        return;
    };
    let mut prev = last;
    let mut prev_side = (prev - m).dot(n);
    for &cur in poly {
        let side = (cur - m).dot(n);
        if side <= 0.0 {
            if prev_side > 0.0 {
                out.push(crossing(prev, prev_side, cur, side));
            }
            out.push(cur);
        } else if prev_side <= 0.0 {
            out.push(crossing(prev, prev_side, cur, side));
        }
        prev = cur;
        prev_side = side;
    }
}

/// The point of the segment `a -> b` where the signed side value goes through zero.
fn crossing(a: Point, side_a: f64, b: Point, side_b: f64) -> Point {
    let t = side_a / (side_a - side_b);
    a + (b - a).scale(t)
}

/// The Voronoi cell of `sites[i]` clipped to `rect`, counter-clockwise, into `cell` (`scratch`
/// is a work buffer). Sites equal to `sites[i]` do not cut it.
pub fn voronoi_cell(
    sites: &[Point],
    i: usize,
    rect: &Rect,
    cell: &mut Vec<Point>,
    scratch: &mut Vec<Point>,
) {
    cell.clear();
    cell.extend_from_slice(&rect.corners());
    let Some(&p) = sites.get(i) else {
        return;
    };
    for (j, &q) in sites.iter().enumerate() {
        let n = q - p;
        if j == i || n.norm2() == 0.0 {
            continue;
        }
        let m = (p + q).scale(0.5);
        // Skip the copy when every vertex is already on p's side.
        if cell.iter().all(|&v| (v - m).dot(n) <= 0.0) {
            continue;
        }
        clip_half_plane(cell, m, n, scratch);
        std::mem::swap(cell, scratch);
        if cell.is_empty() {
            return;
        }
    }
}

/// Area and centroid of a simple polygon (either orientation); `None` when it has no area.
pub fn area_centroid(poly: &[Point]) -> Option<(f64, Point)> {
    let n = poly.len();
    if n < 3 {
        return None;
    }
    let (mut twice, mut cx, mut cy) = (0.0, 0.0, 0.0);
    // Relative to the first vertex, for accuracy far from the origin.
    let o = poly[0];
    for k in 1..n - 1 {
        let (a, b) = (poly[k] - o, poly[k + 1] - o);
        let c = a.cross(b);
        twice += c;
        cx += c * (a.x + b.x);
        cy += c * (a.y + b.y);
    }
    if twice.abs() <= f64::EPSILON * rect_scale(poly) {
        return None;
    }
    Some((
        0.5 * twice.abs(),
        Point::new(o.x + cx / (3.0 * twice), o.y + cy / (3.0 * twice)),
    ))
}

fn rect_scale(poly: &[Point]) -> f64 {
    poly.iter().map(|p| p.norm2()).fold(1e-300, f64::max)
}

/// A disc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    pub centre: Point,
    pub radius: f64,
}

impl Disc {
    fn at(&self, angle: f64) -> Point {
        Point::new(
            self.centre.x + self.radius * angle.cos(),
            self.centre.y + self.radius * angle.sin(),
        )
    }

    fn strictly_contains(&self, p: Point) -> bool {
        (p - self.centre).norm2() < self.radius * self.radius
    }
}

/// The area of `(D_1 u ... u D_n) n rect`, exactly (Green's theorem, see the module
/// documentation). Discs with a radius that is not a positive finite number are ignored.
pub fn union_area_in(discs: &[Disc], rect: &Rect) -> f64 {
    let mut kept: Vec<Disc> = Vec::with_capacity(discs.len());
    for d in discs {
        let finite = d.centre.x.is_finite() && d.centre.y.is_finite() && d.radius.is_finite();
        if finite && d.radius > 0.0 && !kept.contains(d) {
            kept.push(*d);
        }
    }
    let mut twice = 0.0;
    let mut angles: Vec<f64> = Vec::new();
    for (i, d) in kept.iter().enumerate() {
        angles.clear();
        for (j, e) in kept.iter().enumerate() {
            if j != i {
                circle_circle_angles(d, e, &mut angles);
            }
        }
        circle_rect_angles(d, rect, &mut angles);
        for angle in &mut angles {
            *angle = angle.rem_euclid(TAU);
        }
        angles.sort_by(f64::total_cmp);
        let arcs = angles.len().max(1);
        for k in 0..arcs {
            let (a, b) = match angles.len() {
                0 => (0.0, TAU),
                n if k + 1 < n => (angles[k], angles[k + 1]),
                _ => (angles[k], angles[0] + TAU),
            };
            if b <= a {
                continue;
            }
            let mid = d.at(0.5 * (a + b));
            let hidden = kept
                .iter()
                .enumerate()
                .any(|(j, e)| j != i && e.strictly_contains(mid));
            if rect.contains(mid) && !hidden {
                let (r, c) = (d.radius, d.centre);
                twice +=
                    r * r * (b - a) + r * c.x * (b.sin() - a.sin()) - r * c.y * (b.cos() - a.cos());
            }
        }
    }
    let corners = rect.corners();
    let mut ts: Vec<f64> = Vec::new();
    for k in 0..4 {
        let (p, q) = (corners[k], corners[(k + 1) % 4]);
        ts.clear();
        ts.extend([0.0, 1.0]);
        for d in &kept {
            segment_circle_params(p, q, d, &mut ts);
        }
        ts.sort_by(f64::total_cmp);
        for w in ts.windows(2) {
            let (t0, t1) = (w[0], w[1]);
            if t1 <= t0 {
                continue;
            }
            let at = |t: f64| p + (q - p).scale(t);
            let mid = at(0.5 * (t0 + t1));
            if kept.iter().any(|d| d.strictly_contains(mid)) {
                twice += at(t0).cross(at(t1));
            }
        }
    }
    0.5 * twice
}

/// The angles (on `d`) where the circles of `d` and `e` cross, if they cross at two points.
fn circle_circle_angles(d: &Disc, e: &Disc, out: &mut Vec<f64>) {
    let v = e.centre - d.centre;
    let dist = v.norm();
    if dist <= (d.radius - e.radius).abs() || dist >= d.radius + e.radius || dist == 0.0 {
        return;
    }
    let along = (d.radius * d.radius - e.radius * e.radius + dist * dist) / (2.0 * dist);
    let half = (along / d.radius).clamp(-1.0, 1.0).acos();
    let base = v.y.atan2(v.x);
    out.extend([base - half, base + half]);
}

/// The angles (on `d`) where its circle crosses the lines through the rectangle's edges.
fn circle_rect_angles(d: &Disc, rect: &Rect, out: &mut Vec<f64>) {
    let (c, r) = (d.centre, d.radius);
    for x in [rect.x_min, rect.x_max] {
        let s = (x - c.x) / r;
        if s.abs() < 1.0 {
            let a = s.acos();
            out.extend([a, -a]);
        }
    }
    for y in [rect.y_min, rect.y_max] {
        let s = (y - c.y) / r;
        if s.abs() < 1.0 {
            let a = s.asin();
            out.extend([a, std::f64::consts::PI - a]);
        }
    }
}

/// The parameters `t` in `(0, 1)` where the segment `p + t (q - p)` crosses the circle of `d`.
fn segment_circle_params(p: Point, q: Point, d: &Disc, out: &mut Vec<f64>) {
    let dir = q - p;
    let f = p - d.centre;
    let a = dir.norm2();
    if a == 0.0 {
        return;
    }
    let b = 2.0 * f.dot(dir);
    let c = f.norm2() - d.radius * d.radius;
    let disc = b * b - 4.0 * a * c;
    if disc <= 0.0 {
        return;
    }
    let root = disc.sqrt();
    for t in [(-b - root) / (2.0 * a), (-b + root) / (2.0 * a)] {
        if t > 0.0 && t < 1.0 {
            out.push(t);
        }
    }
}

/// The area of the union of `discs` inside `rect` by midpoint sampling, `per_metre` cells per
/// metre along each side: the straightforward method [`union_area_in`] is checked and timed
/// against (its error shrinks with the cell, its cost grows with its square).
pub fn sampled_union_area(discs: &[Disc], rect: &Rect, per_metre: usize) -> f64 {
    let (nx, ny) = (
        (rect.width() * per_metre as f64) as usize,
        (rect.height() * per_metre as f64) as usize,
    );
    let (hx, hy) = (rect.width() / nx as f64, rect.height() / ny as f64);
    let mut hits = 0usize;
    for i in 0..nx {
        for j in 0..ny {
            let p = Point::new(
                rect.x_min + (i as f64 + 0.5) * hx,
                rect.y_min + (j as f64 + 0.5) * hy,
            );
            if discs
                .iter()
                .any(|d| (p - d.centre).norm2() <= d.radius * d.radius)
            {
                hits += 1;
            }
        }
    }
    hits as f64 * hx * hy
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn disc(x: f64, y: f64, r: f64) -> Disc {
        Disc {
            centre: Point::new(x, y),
            radius: r,
        }
    }

    #[test]
    fn closed_forms_of_one_and_two_discs() {
        let r = 0.3;
        let inside = union_area_in(&[disc(0.1, 0.2, r)], &ARENA);
        assert!((inside - PI * r * r).abs() < 1e-12, "{inside}");
        // Centred on an edge: half; on a corner: a quarter.
        let half = union_area_in(&[disc(0.0, -1.0, r)], &ARENA);
        assert!((half - PI * r * r / 2.0).abs() < 1e-12, "{half}");
        let quarter = union_area_in(&[disc(1.6, 1.0, r)], &ARENA);
        assert!((quarter - PI * r * r / 4.0).abs() < 1e-12, "{quarter}");
        // Two equal discs at distance d: 2 pi r^2 minus the lens.
        let d: f64 = 0.4;
        let lens = 2.0 * r * r * (d / (2.0 * r)).acos() - 0.5 * d * (4.0 * r * r - d * d).sqrt();
        let two = union_area_in(&[disc(-0.2, 0.0, r), disc(0.2, 0.0, r)], &ARENA);
        assert!((two - (2.0 * PI * r * r - lens)).abs() < 1e-12, "{two}");
        // A disc inside another, identical discs, a disc outside the arena, radius zero.
        let nested = union_area_in(&[disc(0.0, 0.0, 0.5), disc(0.1, 0.0, 0.2)], &ARENA);
        assert!((nested - PI * 0.25).abs() < 1e-12);
        let twins = union_area_in(&[disc(0.3, 0.3, r), disc(0.3, 0.3, r)], &ARENA);
        assert!((twins - PI * r * r).abs() < 1e-12);
        assert_eq!(union_area_in(&[disc(5.0, 5.0, 1.0)], &ARENA), 0.0);
        assert_eq!(union_area_in(&[disc(0.0, 0.0, 0.0)], &ARENA), 0.0);
        assert_eq!(union_area_in(&[], &ARENA), 0.0);
        // A disc larger than the arena covers all of it.
        let all = union_area_in(&[disc(0.0, 0.0, 3.0)], &ARENA);
        assert!((all - ARENA.area()).abs() < 1e-12, "{all}");
    }

    #[test]
    fn random_unions_match_a_fine_grid() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let n = rng.random_range(1..9);
            let discs: Vec<Disc> = (0..n)
                .map(|_| {
                    disc(
                        rng.random_range(-1.9..1.9),
                        rng.random_range(-1.3..1.3),
                        rng.random_range(0.05..0.6),
                    )
                })
                .collect();
            let exact = union_area_in(&discs, &ARENA);
            let grid = sampled_union_area(&discs, &ARENA, 400);
            // The grid's error is of the order of the perimeter times the cell size.
            assert!(
                (exact - grid).abs() < 4e-3,
                "{exact} vs {grid} for {discs:?}"
            );
            let sum: f64 = discs.iter().map(|d| PI * d.radius * d.radius).sum();
            assert!(exact <= sum + 1e-12 && exact <= ARENA.area() + 1e-12);
        }
    }

    #[test]
    fn voronoi_cells_tile_the_arena_and_split_at_bisectors() {
        let sites = [
            Point::new(-1.0, 0.0),
            Point::new(1.0, 0.0),
            Point::new(0.3, 0.7),
            Point::new(0.3, 0.7),
        ];
        let (mut cell, mut scratch) = (Vec::new(), Vec::new());
        let mut total = 0.0;
        for i in 0..3 {
            voronoi_cell(&sites[..3], i, &ARENA, &mut cell, &mut scratch);
            let (area, centroid) = area_centroid(&cell).unwrap();
            assert!(ARENA.contains(centroid));
            for v in &cell {
                // Every vertex is at least as near its own site as any other.
                let own = (*v - sites[i]).norm();
                for s in &sites[..3] {
                    assert!(own <= (*v - *s).norm() + 1e-12);
                }
            }
            total += area;
        }
        assert!((total - ARENA.area()).abs() < 1e-12, "{total}");
        // Two sites: the cells are the halves left and right of x = 0.
        voronoi_cell(&sites[..2], 0, &ARENA, &mut cell, &mut scratch);
        let (area, centroid) = area_centroid(&cell).unwrap();
        assert!((area - 3.2).abs() < 1e-12);
        assert!((centroid.x + 0.8).abs() < 1e-12 && centroid.y.abs() < 1e-12);
        // A coincident site does not cut the cell; one site owns the whole arena.
        voronoi_cell(&sites[2..], 0, &ARENA, &mut cell, &mut scratch);
        assert!((area_centroid(&cell).unwrap().0 - ARENA.area()).abs() < 1e-12);
    }
}
