//! Convex hulls: 2-D (segmentation, section 3.3) and 3-D volume (section 3.4).
//!
//! Both run on integer grid keys with exact integer predicates (`i128` determinants), so
//! coplanar, collinear, duplicate and tiny inputs are decided exactly: a degenerate 3-D
//! input (fewer than four points, all collinear or coplanar) has volume zero, never a crash
//! or a sliver of round-off. The 3-D hull is Quickhull (Barber, Dobkin & Huhdanpaa, 1996 —
//! the report's reference): a start tetrahedron, outside sets per face, the farthest point
//! first, horizon by adjacency.

use super::keys::{KeyMap, key_map};

/// Twice the signed area of (o, a, b): > 0 for a left turn.
#[inline]
fn cross2(o: [i64; 2], a: [i64; 2], b: [i64; 2]) -> i128 {
    (a[0] - o[0]) as i128 * (b[1] - o[1]) as i128 - (a[1] - o[1]) as i128 * (b[0] - o[0]) as i128
}

/// 2-D convex hull (Andrew's monotone chain), counter-clockwise, without collinear vertices.
/// Fewer than three distinct points come back as they are (deduplicated).
///
/// Only the lowest and highest point of each x can be a vertex (any other lies on the
/// segment between them), so where the x extent is small beside the input (a segmented
/// plant: ~10⁵ points over a few hundred columns) the input is first reduced to those,
/// already in sorted order — the same hull, without sorting every point.
pub fn hull_2d(points: &[[i64; 2]]) -> Vec<[i64; 2]> {
    let p = column_extremes(points).unwrap_or_else(|| {
        let mut p = points.to_vec();
        p.sort_unstable();
        p.dedup();
        p
    });
    monotone_chain(p)
}

/// The lowest and highest point of each x, sorted and distinct; `None` when the x extent
/// is too wide for a dense pass.
fn column_extremes(points: &[[i64; 2]]) -> Option<Vec<[i64; 2]>> {
    let (x0, x1) = points
        .iter()
        .fold((i64::MAX, i64::MIN), |(a, b), q| (a.min(q[0]), b.max(q[0])));
    let span = (x1 as i128 - x0 as i128 + 1).max(0) as u128;
    if points.len() < 64 || span > (points.len() as u128 / 4).max(16) {
        return None;
    }
    let mut lo = vec![i64::MAX; span as usize];
    let mut hi = vec![i64::MIN; span as usize];
    for q in points {
        let i = (q[0] - x0) as usize;
        lo[i] = lo[i].min(q[1]);
        hi[i] = hi[i].max(q[1]);
    }
    let mut p = Vec::with_capacity(2 * lo.len());
    for (i, (&l, &h)) in lo.iter().zip(&hi).enumerate() {
        if l > h {
            continue; // no point at this x
        }
        let x = x0 + i as i64;
        p.push([x, l]);
        if h != l {
            p.push([x, h]);
        }
    }
    Some(p)
}

/// Andrew's monotone chain on sorted, distinct points.
fn monotone_chain(p: Vec<[i64; 2]>) -> Vec<[i64; 2]> {
    if p.len() < 3 {
        return p;
    }
    let mut h: Vec<[i64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = h.len();
        let it: Box<dyn Iterator<Item = &[i64; 2]>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in it {
            while h.len() >= start + 2 && cross2(h[h.len() - 2], h[h.len() - 1], q) <= 0 {
                h.pop();
            }
            h.push(q);
        }
        h.pop();
    }
    h
}

/// Whether `p` lies inside the convex CCW polygon `poly`, or within `margin` of it.
/// An empty polygon contains nothing; a point or segment contains points within `margin`.
pub fn inside_convex(poly: &[[f64; 2]], p: [f64; 2], margin: f64) -> bool {
    match poly.len() {
        0 => false,
        1 => (p[0] - poly[0][0]).hypot(p[1] - poly[0][1]) <= margin,
        2 => segment_distance(poly[0], poly[1], p) <= margin,
        n => (0..n).all(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let c = ex * (p[1] - a[1]) - ey * (p[0] - a[0]);
            c >= -margin * ex.hypot(ey)
        }),
    }
}

/// [`inside_convex`] for many points against one polygon: the edges and their lengths are
/// taken once (the same arithmetic, so the same answers bit for bit).
pub struct ConvexTest<'a> {
    poly: &'a [[f64; 2]],
    margin: f64,
    /// Per edge of a polygon of three or more vertices: its start, direction and the
    /// smallest cross product still inside (−margin · length).
    edges: Vec<([f64; 2], [f64; 2], f64)>,
}

impl<'a> ConvexTest<'a> {
    /// The test of `poly` (convex, CCW) with `margin`, as [`inside_convex`] takes them.
    pub fn new(poly: &'a [[f64; 2]], margin: f64) -> Self {
        let n = poly.len();
        let edges = if n >= 3 {
            (0..n)
                .map(|i| {
                    let (a, b) = (poly[i], poly[(i + 1) % n]);
                    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                    (a, [ex, ey], -margin * ex.hypot(ey))
                })
                .collect()
        } else {
            Vec::new()
        };
        ConvexTest {
            poly,
            margin,
            edges,
        }
    }

    /// [`inside_convex`]`(poly, p, margin)`.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        if self.poly.len() < 3 {
            return inside_convex(self.poly, p, self.margin);
        }
        self.edges.iter().all(|&(a, [ex, ey], lim)| {
            let c = ex * (p[1] - a[1]) - ey * (p[0] - a[0]);
            c >= lim
        })
    }
}

fn segment_distance(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let l2 = ex * ex + ey * ey;
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * ex).hypot(p[1] - a[1] - t * ey)
}

#[inline]
fn sub(a: [i64; 3], b: [i64; 3]) -> [i128; 3] {
    [
        (a[0] - b[0]) as i128,
        (a[1] - b[1]) as i128,
        (a[2] - b[2]) as i128,
    ]
}

/// det[b − a, c − a, d − a]: six times the signed volume of the tetrahedron (a, b, c, d).
#[inline]
fn orient(a: [i64; 3], b: [i64; 3], c: [i64; 3], d: [i64; 3]) -> i128 {
    let (u, v, w) = (sub(b, a), sub(c, a), sub(d, a));
    u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
        + u[2] * (v[0] * w[1] - v[1] * w[0])
}

struct Face {
    v: [u32; 3],
    alive: bool,
    outside: Vec<u32>,
}

/// Six times the volume of the convex hull of `points` (integer coordinates; keep their
/// spread below ~10⁹ so determinants fit `i128` with room). Zero for degenerate input.
///
/// A hull vertex is a vertex of the 2-D hull of the points sharing its x (the slice of the
/// hull at that x contains them and it is extreme there), so each such row is first reduced
/// to its 2-D hull in (y, z): the same hull from a fraction of the points (a segmented plant:
/// ~10⁴ points → a few thousand), and the volume is an exact integer either way.
pub fn hull_volume6(points: &[[i64; 3]]) -> i128 {
    let mut p = points.to_vec();
    p.sort_unstable();
    p.dedup();
    hull_volume6_sorted(row_hull_vertices(&p))
}

/// A convex hull reduced to what a union of hulls needs: its vertices and its volume.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hull {
    /// A small set of the input points with the same convex hull, sorted: the vertices of
    /// the Quickhull polytope (every extreme point, possibly a few boundary points besides).
    /// For degenerate input (fewer than four points, collinear or coplanar: no volume) the
    /// points, or those of them that are vertices of their x-row's 2-D hull, which span the
    /// same flat hull.
    pub vertices: Vec<[i64; 3]>,
    /// [`hull_volume6`] of the input.
    pub volume6: i128,
}

/// The [`Hull`] of `points` (sorted in place first, unless they already are).
///
/// The hull of a union is the hull of its parts' vertices, so a union's volume can be taken
/// over its parts' vertices instead of all their points — the same exact integer.
pub fn hull(points: &mut Vec<[i64; 3]>) -> Hull {
    if !points.is_sorted() {
        points.sort_unstable();
    }
    points.dedup();
    if points.len() < 4 {
        // No volume; the points are their own hull (as a cluster of one or two cells is).
        return Hull {
            vertices: points.clone(),
            volume6: 0,
        };
    }
    let p = row_hull_vertices(points);
    match quickhull(&p) {
        Some(faces) => {
            let mut used = vec![false; p.len()];
            let r = p[0];
            let mut six: i128 = 0;
            for f in faces.iter().filter(|f| f.alive) {
                for &v in &f.v {
                    used[v as usize] = true;
                }
                six += orient(
                    r,
                    p[f.v[0] as usize],
                    p[f.v[1] as usize],
                    p[f.v[2] as usize],
                );
            }
            Hull {
                vertices: p
                    .iter()
                    .zip(&used)
                    .filter(|(_, u)| **u)
                    .map(|(q, _)| *q)
                    .collect(),
                volume6: six.abs(),
            }
        }
        None => Hull {
            vertices: p,
            volume6: 0,
        },
    }
}

/// The points of sorted, distinct `p` that are vertices of their x-row's 2-D hull in (y, z)
/// (rows of fewer than three points kept whole), still sorted.
fn row_hull_vertices(p: &[[i64; 3]]) -> Vec<[i64; 3]> {
    let mut out = Vec::with_capacity(p.len() / 4 + 16);
    for row in p.chunk_by(|a, b| a[0] == b[0]) {
        let x = row[0][0];
        let yz: Vec<[i64; 2]> = row.iter().map(|q| [q[1], q[2]]).collect();
        let mut h: Vec<[i64; 3]> = monotone_chain(yz)
            .into_iter()
            .map(|v| [x, v[0], v[1]])
            .collect();
        h.sort_unstable();
        out.extend(h);
    }
    out
}

/// [`hull_volume6`] of sorted, distinct points.
fn hull_volume6_sorted(p: Vec<[i64; 3]>) -> i128 {
    let Some(faces) = quickhull(&p) else {
        return 0;
    };
    let r = p[0];
    let six: i128 = faces
        .iter()
        .filter(|f| f.alive)
        .map(|f| {
            orient(
                r,
                p[f.v[0] as usize],
                p[f.v[1] as usize],
                p[f.v[2] as usize],
            )
        })
        .sum();
    six.abs()
}

/// Quickhull of sorted, distinct points: every face made (the hull's are `alive`), or `None`
/// when the input is degenerate (fewer than four points, collinear or coplanar).
fn quickhull(p: &[[i64; 3]]) -> Option<Vec<Face>> {
    if p.len() < 4 {
        return None;
    }
    // Start tetrahedron: extreme in x, farthest from it, farthest from that line, then plane.
    let i0 = 0usize;
    let dist2 = |a: [i64; 3], b: [i64; 3]| {
        let d = sub(a, b);
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    };
    let i1 = (0..p.len())
        .max_by_key(|&i| (dist2(p[i], p[i0]), std::cmp::Reverse(i)))
        .unwrap_or(0);
    let line2 = |q: [i64; 3]| {
        let (u, w) = (sub(p[i1], p[i0]), sub(q, p[i0]));
        let c = [
            u[1] * w[2] - u[2] * w[1],
            u[2] * w[0] - u[0] * w[2],
            u[0] * w[1] - u[1] * w[0],
        ];
        c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
    };
    let i2 = (0..p.len())
        .max_by_key(|&i| (line2(p[i]), std::cmp::Reverse(i)))
        .unwrap_or(0);
    if line2(p[i2]) == 0 {
        return None; // collinear
    }
    let i3 = (0..p.len())
        .max_by_key(|&i| {
            (
                orient(p[i0], p[i1], p[i2], p[i]).abs(),
                std::cmp::Reverse(i),
            )
        })
        .unwrap_or(0);
    if orient(p[i0], p[i1], p[i2], p[i3]) == 0 {
        return None; // coplanar
    }
    let simplex = [i0, i1, i2, i3].map(|i| i as u32);
    let mut faces: Vec<Face> = Vec::new();
    let mut edges: KeyMap<(u32, u32), u32> = key_map(64);
    let add_face = |faces: &mut Vec<Face>, edges: &mut KeyMap<(u32, u32), u32>, v: [u32; 3]| {
        let id = faces.len() as u32;
        edges.insert((v[0], v[1]), id);
        edges.insert((v[1], v[2]), id);
        edges.insert((v[2], v[0]), id);
        faces.push(Face {
            v,
            alive: true,
            outside: Vec::new(),
        });
        id
    };
    for skip in 0..4 {
        let mut v: Vec<u32> = (0..4).filter(|&k| k != skip).map(|k| simplex[k]).collect();
        let other = p[simplex[skip] as usize];
        // Outward: the remaining vertex must be on the negative side.
        if orient(p[v[0] as usize], p[v[1] as usize], p[v[2] as usize], other) > 0 {
            v.swap(1, 2);
        }
        add_face(&mut faces, &mut edges, [v[0], v[1], v[2]]);
    }
    let ofs = |f: &Face, q: [i64; 3]| {
        orient(
            p[f.v[0] as usize],
            p[f.v[1] as usize],
            p[f.v[2] as usize],
            q,
        )
    };
    for i in 0..p.len() as u32 {
        if simplex.contains(&i) {
            continue;
        }
        for f in faces.iter_mut() {
            if ofs(f, p[i as usize]) > 0 {
                f.outside.push(i);
                break;
            }
        }
    }
    let mut stack: Vec<u32> = (0..4)
        .filter(|&f| !faces[f as usize].outside.is_empty())
        .collect();
    let mut stamp: Vec<u32> = vec![0; 4];
    let mut round = 0u32;
    while let Some(f0) = stack.pop() {
        if !faces[f0 as usize].alive || faces[f0 as usize].outside.is_empty() {
            continue;
        }
        round += 1;
        let face0 = &faces[f0 as usize];
        let eye = *face0
            .outside
            .iter()
            .max_by_key(|&&q| (ofs(face0, p[q as usize]), std::cmp::Reverse(q)))
            .unwrap_or(&face0.outside[0]);
        let e = p[eye as usize];
        // Visible faces by flood fill over edge adjacency.
        stamp.resize(faces.len(), 0);
        let mut visible = vec![f0];
        stamp[f0 as usize] = round;
        let mut k = 0;
        while k < visible.len() {
            let f = visible[k];
            k += 1;
            let v = faces[f as usize].v;
            for (a, b) in [(v[0], v[1]), (v[1], v[2]), (v[2], v[0])] {
                if let Some(&g) = edges.get(&(b, a))
                    && stamp[g as usize] != round
                    && ofs(&faces[g as usize], e) > 0
                {
                    stamp[g as usize] = round;
                    visible.push(g);
                }
            }
        }
        let mut horizon = Vec::new();
        let mut orphans = Vec::new();
        for &f in &visible {
            let v = faces[f as usize].v;
            for (a, b) in [(v[0], v[1]), (v[1], v[2]), (v[2], v[0])] {
                match edges.get(&(b, a)) {
                    Some(&g) if stamp[g as usize] == round => {}
                    _ => horizon.push((a, b)),
                }
            }
            orphans.append(&mut faces[f as usize].outside);
            faces[f as usize].alive = false;
        }
        for &f in &visible {
            let v = faces[f as usize].v;
            for (a, b) in [(v[0], v[1]), (v[1], v[2]), (v[2], v[0])] {
                if edges.get(&(a, b)) == Some(&f) {
                    edges.remove(&(a, b));
                }
            }
        }
        let first_new = faces.len();
        for &(a, b) in &horizon {
            add_face(&mut faces, &mut edges, [a, b, eye]);
        }
        for q in orphans {
            if q == eye {
                continue;
            }
            for f in &mut faces[first_new..] {
                if ofs(f, p[q as usize]) > 0 {
                    f.outside.push(q);
                    break;
                }
            }
        }
        for (f, face) in faces.iter().enumerate().skip(first_new) {
            if !face.outside.is_empty() {
                stack.push(f as u32);
            }
        }
    }
    Some(faces)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::rng::SplitMix64;

    fn cube(a: i64, b: i64, c: i64) -> Vec<[i64; 3]> {
        let mut v = Vec::new();
        for x in [0, a] {
            for y in [0, b] {
                for z in [0, c] {
                    v.push([x, y, z]);
                }
            }
        }
        v
    }

    #[test]
    fn analytic_solids_are_exact() {
        let mut box_pts = cube(7, 11, 13);
        // Interior, face and edge points must not change anything.
        box_pts.extend([[3, 4, 5], [0, 5, 6], [7, 0, 2], [3, 11, 13], [1, 1, 1]]);
        assert_eq!(hull_volume6(&box_pts), 6 * 7 * 11 * 13);
        let tet = [[0, 0, 0], [10, 0, 0], [0, 20, 0], [0, 0, 30], [1, 1, 1]];
        assert_eq!(hull_volume6(&tet), 10 * 20 * 30);
        // Octahedron |x| + |y| + |z| ≤ r: volume 4r³/3, six times: 8r³.
        let r = 9;
        let oct = [
            [r, 0, 0],
            [-r, 0, 0],
            [0, r, 0],
            [0, -r, 0],
            [0, 0, r],
            [0, 0, -r],
        ];
        assert_eq!(hull_volume6(&oct), 8 * (r * r * r) as i128);
    }

    #[test]
    fn lattice_ball_matches_brute_force_volume_bounds() {
        // All lattice points of a ball: the hull is between the inscribed and the ball.
        let r = 12i64;
        let mut pts = Vec::new();
        for x in -r..=r {
            for y in -r..=r {
                for z in -r..=r {
                    if x * x + y * y + z * z <= r * r {
                        pts.push([x, y, z]);
                    }
                }
            }
        }
        let v = hull_volume6(&pts) as f64 / 6.0;
        let ball = 4.0 / 3.0 * std::f64::consts::PI * (r as f64).powi(3);
        assert!(v < ball && v > 0.9 * ball, "{v} vs {ball}");
    }

    #[test]
    fn degenerate_inputs_are_zero() {
        assert_eq!(hull_volume6(&[]), 0);
        assert_eq!(hull_volume6(&[[1, 2, 3]; 10]), 0);
        assert_eq!(
            hull_volume6(&[[0, 0, 0], [1, 1, 1], [2, 2, 2], [5, 5, 5]]),
            0
        );
        let flat: Vec<[i64; 3]> = (0..50).map(|i| [i % 7, i / 7, 0]).collect();
        assert_eq!(hull_volume6(&flat), 0);
        assert_eq!(hull_volume6(&[[0, 0, 0], [1, 0, 0], [0, 1, 0]]), 0);
    }

    #[test]
    fn random_clouds_match_a_brute_force_hull() {
        // Brute force: a triangle is a hull face iff all points are on one side; the
        // volume is the sum of tetrahedra from an interior point over those faces.
        let mut rng = SplitMix64::new(5);
        for _ in 0..20 {
            let n = 6 + rng.below(12);
            let pts: Vec<[i64; 3]> = (0..n)
                .map(|_| {
                    [
                        rng.below(9) as i64,
                        rng.below(9) as i64,
                        rng.below(9) as i64,
                    ]
                })
                .collect();
            let mut u = pts.clone();
            u.sort_unstable();
            u.dedup();
            // Brute-force via decomposition: volume of hull = sum over faces (fan from a
            // hull vertex), with coplanar faces handled by projecting: use orientation of
            // all triples and keep each plane once via a canonical minimal triple.
            let mut six: i128 = 0;
            let c = u[0];
            let m = u.len();
            for a in 0..m {
                for b in a + 1..m {
                    for d in b + 1..m {
                        let (pa, pb, pd) = (u[a], u[b], u[d]);
                        let s: Vec<i128> = u.iter().map(|&q| orient(pa, pb, pd, q)).collect();
                        let pos = s.iter().any(|&x| x > 0);
                        let neg = s.iter().any(|&x| x < 0);
                        if pos && neg || (!pos && !neg) {
                            continue;
                        }
                        // Coplanar points on this face: triangulate the face polygon once,
                        // from its lexicographically smallest point, by counting only the
                        // triangles whose three points are consecutive hull vertices of the
                        // face's 2-D hull fan — simpler: accept only if no coplanar point lies
                        // strictly inside the triangle's fan wedge. We avoid that by skipping
                        // faces with extra coplanar points and checking those cases below.
                        if s.iter().filter(|&&x| x == 0).count() > 3 {
                            six = -1;
                            break;
                        }
                        six += orient(c, pa, pb, pd).abs();
                    }
                    if six < 0 {
                        break;
                    }
                }
                if six < 0 {
                    break;
                }
            }
            if six < 0 {
                continue; // coplanar quadruples on a face: the simple reference does not apply
            }
            assert_eq!(hull_volume6(&pts), six, "{pts:?}");
        }
    }

    #[test]
    fn hull_2d_on_column_extremes_equals_the_full_sort() {
        let mut rng = SplitMix64::new(9);
        for case in 0..40 {
            let n = 64 + rng.below(3000);
            let w = 1 + rng.below(if case % 2 == 0 { 12 } else { 400 }) as i64;
            let pts: Vec<[i64; 2]> = (0..n)
                .map(|_| [rng.below(w as usize) as i64 - 7, rng.below(60) as i64 - 30])
                .collect();
            let mut u = pts.clone();
            u.sort_unstable();
            u.dedup();
            assert_eq!(hull_2d(&pts), monotone_chain(u), "case {case}");
        }
        // Collinear along x and along y.
        let vertical: Vec<[i64; 2]> = (0..100).map(|i| [3, i % 17]).collect();
        assert_eq!(hull_2d(&vertical), vec![[3, 0], [3, 16]]);
        let horizontal: Vec<[i64; 2]> = (0..100).map(|i| [i % 5, 2]).collect();
        assert_eq!(hull_2d(&horizontal), vec![[0, 2], [4, 2]]);
    }

    #[test]
    fn a_union_of_parts_hull_vertices_has_the_unions_volume() {
        let mut rng = SplitMix64::new(23);
        for case in 0..30 {
            // A few parts, some tiny or flat, as clusters of a change cloud are.
            let parts: Vec<Vec<[i64; 3]>> = (0..1 + rng.below(5))
                .map(|k| {
                    let n = 1 + rng.below(if k % 2 == 0 { 400 } else { 6 });
                    let flat = rng.below(4) == 0;
                    let (cx, cy) = (rng.below(60) as i64, rng.below(60) as i64);
                    (0..n)
                        .map(|_| {
                            let (x, y) = (cx + rng.below(15) as i64, cy + rng.below(15) as i64);
                            let z = if flat { 3 } else { rng.below(30) as i64 - 5 };
                            [x, y, z]
                        })
                        .collect()
                })
                .collect();
            let all: Vec<[i64; 3]> = parts.concat();
            let mut verts = Vec::new();
            for part in &parts {
                let h = hull(&mut part.clone());
                assert!(h.vertices.len() <= part.len(), "case {case}");
                assert_eq!(h.volume6, hull_volume6(part), "case {case}");
                assert_eq!(hull_volume6(&h.vertices), h.volume6, "case {case}");
                verts.extend(h.vertices);
            }
            assert_eq!(hull(&mut verts).volume6, hull_volume6(&all), "case {case}");
        }
        // A box keeps its corners only.
        let mut b = cube(4, 5, 6);
        b.extend([[2, 2, 2], [0, 2, 3], [4, 5, 3]]);
        let h = hull(&mut b);
        assert_eq!((h.vertices, h.volume6), (cube(4, 5, 6), 6 * 4 * 5 * 6));
    }

    #[test]
    fn convex_test_answers_as_inside_convex() {
        let mut rng = SplitMix64::new(31);
        let sq = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let tri = [[0.0, 0.0], [2.0, 0.1], [0.3, 1.7]];
        let seg = [[0.0, 0.0], [1.0, 1.0]];
        let one = [[0.5, 0.5]];
        for poly in [&sq[..], &tri[..], &seg[..], &one[..], &[][..]] {
            for margin in [0.0, 0.05, 0.3] {
                let t = ConvexTest::new(poly, margin);
                let (mut ins, mut out) = (0, 0);
                for _ in 0..2000 {
                    let p = [
                        rng.below(3000) as f64 / 1000.0 - 0.8,
                        rng.below(3000) as f64 / 1000.0 - 0.8,
                    ];
                    let want = inside_convex(poly, p, margin);
                    assert_eq!(t.contains(p), want, "{poly:?} {margin} {p:?}");
                    if want { ins += 1 } else { out += 1 }
                }
                // Both answers occur wherever the polygon has an area to hit.
                let has_area = poly.len() >= 3 || (!poly.is_empty() && margin > 0.0);
                assert!(out > 0 && (!has_area || ins > 0), "{poly:?} {margin}");
            }
        }
    }

    #[test]
    fn row_reduction_keeps_the_hull_volume_exactly() {
        let mut rng = SplitMix64::new(17);
        for case in 0..30 {
            let n = 4 + rng.below(2000);
            let w = 2 + rng.below(30);
            let pts: Vec<[i64; 3]> = (0..n)
                .map(|_| {
                    let (x, y) = (rng.below(w) as i64, rng.below(40) as i64 - 20);
                    // A dome-like cap with noise, and some points on the floor.
                    let z = if rng.below(5) == 0 {
                        0
                    } else {
                        (400 - (x - 10) * (x - 10) - y * y).max(0) / 8 + rng.below(3) as i64
                    };
                    [x - 1_000_000, y, z]
                })
                .collect();
            let mut p = pts.clone();
            p.sort_unstable();
            p.dedup();
            let reduced = row_hull_vertices(&p);
            assert!(reduced.len() <= p.len());
            assert_eq!(hull_volume6(&pts), hull_volume6_sorted(p), "case {case}");
        }
    }
}
