//! Plot polygons: ring validation, area, centroid and point-in-polygon.
//!
//! # Method
//!
//! A ring is a closed list of vertices (first == last, as in GeoJSON). Validation checks in
//! order: enough vertices, closure, finite coordinates, no two non-adjacent edges touching
//! (non-self-intersecting, by exact orientation tests) and a non-zero shoelace area. Area and
//! centroid are the shoelace formulas; point-in-polygon is the even–odd crossing rule.
//!
//! # Frames and units
//!
//! Everything here is planar: call it on local ENU metres (see [`crate::geo::LocalFrame`]),
//! never on degrees, where east and north have different scales. The one function on degrees
//! is [`check_lon_lat`], which only looks at ranges.
//!
//! # Failure modes
//!
//! [`validate_ring`] returns a sentence saying what is wrong (which vertex or edges), for the
//! caller to prefix with the file and feature.

/// A 2-D point `[x, y]` (east, north in metres; or lon, lat in degrees where stated).
pub type Point = [f64; 2];

/// Remove consecutive duplicate vertices (QGIS exports sometimes repeat one), keeping the ring
/// closed.
pub fn dedup_ring(ring: &[Point]) -> Vec<Point> {
    let mut out: Vec<Point> = Vec::with_capacity(ring.len());
    for &p in ring {
        if out.last() != Some(&p) {
            out.push(p);
        }
    }
    out
}

/// Check a closed ring in planar coordinates: ≥ 4 positions (a triangle plus closure), first ==
/// last, finite, not self-intersecting, non-zero area.
pub fn validate_ring(ring: &[Point]) -> Result<(), String> {
    if ring.len() < 4 {
        return Err(format!(
            "a ring needs at least 4 positions (3 corners and the closing one), has {}",
            ring.len()
        ));
    }
    if let Some(i) = ring
        .iter()
        .position(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return Err(format!("vertex {i} is not a finite number"));
    }
    if ring.first() != ring.last() {
        return Err("the ring is not closed (its last position differs from its first)".into());
    }
    if let Some((a, b)) = self_intersection(ring) {
        return Err(format!(
            "the ring intersects itself (edge {a} crosses or touches edge {b})"
        ));
    }
    if signed_area(ring).abs() <= f64::EPSILON {
        return Err("the ring has zero area".into());
    }
    Ok(())
}

/// Shoelace signed area of a ring, open or closed (a closing vertex adds an exact zero):
/// positive counter-clockwise; 0 below three vertices.
pub fn signed_area(ring: &[Point]) -> f64 {
    let n = ring.len();
    if n < 3 {
        return 0.0;
    }
    let mut a = 0.0;
    for i in 0..n {
        let ([x0, y0], [x1, y1]) = (ring[i], ring[(i + 1) % n]);
        a += x0 * y1 - x1 * y0;
    }
    0.5 * a
}

/// Area of a ring, open or closed (absolute shoelace), m² for metric rings.
pub fn area(ring: &[Point]) -> f64 {
    signed_area(ring).abs()
}

/// Axis-aligned bounds (min x, min y, max x, max y), for a quick reject before
/// [`contains`].
pub fn bounds(ring: &[Point]) -> [f64; 4] {
    ring.iter().fold(
        [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ],
        |b, &[x, y]| [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)],
    )
}

/// Area centroid of a closed, non-degenerate ring.
pub fn centroid(ring: &[Point]) -> Point {
    // Shift to the first vertex first: the products lose digits far from the origin.
    let o = ring[0];
    let (mut cx, mut cy, mut a2) = (0.0, 0.0, 0.0);
    for w in ring.windows(2) {
        let (x0, y0) = (w[0][0] - o[0], w[0][1] - o[1]);
        let (x1, y1) = (w[1][0] - o[0], w[1][1] - o[1]);
        let cross = x0 * y1 - x1 * y0;
        a2 += cross;
        cx += (x0 + x1) * cross;
        cy += (y0 + y1) * cross;
    }
    [o[0] + cx / (3.0 * a2), o[1] + cy / (3.0 * a2)]
}

/// Whether `p` lies inside the ring, open or closed (even–odd rule; a closing vertex is a
/// degenerate edge that never counts). Points exactly on an edge may go either way, which
/// for GNSS positions and 3 mm columns does not matter.
pub fn contains(ring: &[Point], p: Point) -> bool {
    let n = ring.len();
    if n < 3 {
        return false;
    }
    let [x, y] = p;
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let ([xi, yi], [xj, yj]) = (ring[i], ring[j]);
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Distance from `p` to the ring's boundary (0 on it), for messages such as "nearest plot
/// 3.2 m away".
pub fn distance_to_boundary(ring: &[Point], p: Point) -> f64 {
    ring.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len2 = dx * dx + dy * dy;
            let t = if len2 > 0.0 {
                (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            ((a[0] + t * dx - p[0]).powi(2) + (a[1] + t * dy - p[1]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

fn orient(a: Point, b: Point, c: Point) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

fn on_segment(a: Point, b: Point, p: Point) -> bool {
    p[0] >= a[0].min(b[0])
        && p[0] <= a[0].max(b[0])
        && p[1] >= a[1].min(b[1])
        && p[1] <= a[1].max(b[1])
}

/// Whether closed segments ab and cd share a point.
fn segments_touch(a: Point, b: Point, c: Point, d: Point) -> bool {
    let (o1, o2) = (orient(a, b, c), orient(a, b, d));
    let (o3, o4) = (orient(c, d, a), orient(c, d, b));
    if ((o1 > 0.0 && o2 < 0.0) || (o1 < 0.0 && o2 > 0.0))
        && ((o3 > 0.0 && o4 < 0.0) || (o3 < 0.0 && o4 > 0.0))
    {
        return true;
    }
    (o1 == 0.0 && on_segment(a, b, c))
        || (o2 == 0.0 && on_segment(a, b, d))
        || (o3 == 0.0 && on_segment(c, d, a))
        || (o4 == 0.0 && on_segment(c, d, b))
}

/// The first pair of edges (indices into the ring's edges) that touch although they are not
/// neighbours, or `None` for a simple ring. O(n²): plot rings have tens of vertices.
pub fn self_intersection(ring: &[Point]) -> Option<(usize, usize)> {
    let n = ring.len().saturating_sub(1); // edges
    for i in 0..n {
        for j in i + 1..n {
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if adjacent {
                // Neighbours share a vertex; they overlap only if they fold back on each other.
                let (a, b) = (ring[i], ring[i + 1]);
                let (c, d) = (ring[j], ring[j + 1]);
                let (shared, other_i, other_j) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                let folded = orient(shared, other_i, other_j) == 0.0
                    && (other_i[0] - shared[0]) * (other_j[0] - shared[0])
                        + (other_i[1] - shared[1]) * (other_j[1] - shared[1])
                        > 0.0;
                if folded && n > 3 {
                    return Some((i, j));
                }
                continue;
            }
            if segments_touch(ring[i], ring[i + 1], ring[j], ring[j + 1]) {
                return Some((i, j));
            }
        }
    }
    None
}

/// Check that a ring given as GeoJSON (lon, lat) degrees is plausibly in that order and in
/// WGS84 at all. A file in (lat, lon) order or in a projected CRS is refused with a hint.
pub fn check_lon_lat(ring: &[Point]) -> Result<(), String> {
    for (i, p) in ring.iter().enumerate() {
        let (lon, lat) = (p[0], p[1]);
        if !lon.is_finite() || !lat.is_finite() {
            return Err(format!("position {i} is not a finite number"));
        }
        if lon.abs() > 180.0 || lat.abs() > 90.0 {
            let hint = if lat.abs() > 90.0 && lat.abs() <= 180.0 && lon.abs() <= 90.0 {
                "; the file looks like (lat, lon) order, but GeoJSON is (lon, lat): swap them"
            } else {
                "; these are not WGS84 degrees (a projected CRS such as UTM?): export as \
                 EPSG:4326"
            };
            return Err(format!(
                "position {i} [{lon}, {lat}] is outside lon ±180°, lat ±90°{hint}"
            ));
        }
    }
    Ok(())
}

/// The ring closed (first vertex repeated at the end) if it is not already.
fn closed(ring: &[Point]) -> std::borrow::Cow<'_, [Point]> {
    match (ring.first(), ring.last()) {
        (Some(a), Some(b)) if a != b => {
            let mut v = ring.to_vec();
            v.push(*a);
            std::borrow::Cow::Owned(v)
        }
        _ => std::borrow::Cow::Borrowed(ring),
    }
}

/// Whether a ring (closed or open) is convex (every turn the same way; collinear vertices
/// allowed).
pub fn is_convex(ring: &[Point]) -> bool {
    let ring = closed(ring);
    let n = ring.len().saturating_sub(1);
    if n < 3 {
        return false;
    }
    let mut sign = 0.0f64;
    for k in 0..n {
        let (a, b, c) = (ring[k], ring[(k + 1) % n], ring[(k + 2) % n]);
        let cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
        if cross != 0.0 {
            if sign != 0.0 && cross.signum() != sign {
                return false;
            }
            sign = cross.signum();
        }
    }
    sign != 0.0
}

/// `subject ∩ clip` for a convex `clip` ring (Sutherland–Hodgman; either ring closed or
/// open), closed; empty when they do not overlap. `None` when `clip` is not convex (the
/// algorithm would be wrong).
pub fn clip_to_convex(subject: &[Point], clip: &[Point]) -> Option<Vec<Point>> {
    if !is_convex(clip) {
        return None;
    }
    let (subject, clip) = (closed(subject), closed(clip));
    let ccw = signed_area(&clip) > 0.0;
    let inside = |a: Point, b: Point, p: Point| {
        let cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        if ccw { cross >= 0.0 } else { cross <= 0.0 }
    };
    let cut = |a: Point, b: Point, p: Point, q: Point| {
        // Where segment p→q crosses the line a→b.
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let num = dx * (a[1] - p[1]) - dy * (a[0] - p[0]);
        let den = dx * (q[1] - p[1]) - dy * (q[0] - p[0]);
        let t = if den == 0.0 { 0.0 } else { num / den };
        [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]
    };
    let mut out: Vec<Point> = subject[..subject.len().saturating_sub(1)].to_vec();
    for w in clip.windows(2) {
        let (a, b) = (w[0], w[1]);
        let input = std::mem::take(&mut out);
        if input.is_empty() {
            break;
        }
        for k in 0..input.len() {
            let (p, q) = (input[k], input[(k + 1) % input.len()]);
            match (inside(a, b, p), inside(a, b, q)) {
                (true, true) => out.push(q),
                (true, false) => out.push(cut(a, b, p, q)),
                (false, true) => {
                    out.push(cut(a, b, p, q));
                    out.push(q);
                }
                (false, false) => {}
            }
        }
    }
    if out.len() < 3 {
        return Some(Vec::new());
    }
    out.push(out[0]);
    Some(out)
}

/// The closed ring scaled about its area centroid so that its area becomes `target_m2`.
pub fn scale_to_area(ring: &[Point], target_m2: f64) -> Vec<Point> {
    let a = area(ring);
    if !(a > 0.0 && target_m2 > 0.0) {
        return ring.to_vec();
    }
    let c = centroid(ring);
    let k = (target_m2 / a).sqrt();
    ring.iter()
        .map(|p| [c[0] + k * (p[0] - c[0]), c[1] + k * (p[1] - c[1])])
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The closed counter-clockwise square with corner (x0, y0) and side s.
    pub(crate) fn square(x0: f64, y0: f64, s: f64) -> Vec<Point> {
        vec![
            [x0, y0],
            [x0 + s, y0],
            [x0 + s, y0 + s],
            [x0, y0 + s],
            [x0, y0],
        ]
    }

    #[test]
    fn square_area_centroid_and_orientation() {
        let sq = square(10.0, -4.0, 3.0);
        assert!((signed_area(&sq) - 9.0).abs() < 1e-12);
        let cw: Vec<Point> = sq.iter().rev().copied().collect();
        assert!((signed_area(&cw) + 9.0).abs() < 1e-12);
        assert!((area(&cw) - 9.0).abs() < 1e-12);
        let c = centroid(&sq);
        assert!(
            (c[0] - 11.5).abs() < 1e-12 && (c[1] + 2.5).abs() < 1e-12,
            "{c:?}"
        );
        assert_eq!(centroid(&cw), c);
        assert!(validate_ring(&sq).is_ok());
    }

    #[test]
    fn l_shape_centroid_is_the_area_weighted_mean() {
        // 2×1 bar + 1×1 block on top of its left half: area 3, centroid of (1, .5)×2 and (.5, 1.5)×1.
        let l = vec![
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
            [0.0, 0.0],
        ];
        assert!((area(&l) - 3.0).abs() < 1e-12);
        let c = centroid(&l);
        assert!(
            (c[0] - 2.5 / 3.0).abs() < 1e-12 && (c[1] - 2.5 / 3.0).abs() < 1e-12,
            "{c:?}"
        );
        assert!(contains(&l, [0.5, 1.5]));
        assert!(!contains(&l, [1.5, 1.5]), "the notch is outside");
        assert!(validate_ring(&l).is_ok());
    }

    #[test]
    fn containment_far_from_the_origin() {
        let sq = square(350_000.0, 6_100_000.0, 2.0);
        assert!(contains(&sq, [350_001.0, 6_100_001.0]));
        assert!(!contains(&sq, [350_002.01, 6_100_001.0]));
        assert!((distance_to_boundary(&sq, [350_005.0, 6_100_001.0]) - 3.0).abs() < 1e-9);
        assert_eq!(distance_to_boundary(&sq, [350_000.0, 6_100_001.0]), 0.0);
    }

    #[test]
    fn bow_tie_is_self_intersecting() {
        let bow = vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]];
        let err = validate_ring(&bow).unwrap_err();
        assert!(err.contains("intersects itself"), "{err}");
        assert_eq!(self_intersection(&bow), Some((0, 2)));
    }

    #[test]
    fn touching_vertex_and_spike_are_refused() {
        // A vertex of one edge lies on a non-adjacent edge.
        let touch = vec![
            [0.0, 0.0],
            [4.0, 0.0],
            [4.0, 4.0],
            [2.0, 0.0],
            [0.0, 4.0],
            [0.0, 0.0],
        ];
        assert!(self_intersection(&touch).is_some());
        // A spike that folds straight back on itself.
        let spike = vec![
            [0.0, 0.0],
            [4.0, 0.0],
            [6.0, 0.0],
            [4.0, 0.0],
            [4.0, 4.0],
            [0.0, 4.0],
            [0.0, 0.0],
        ];
        assert!(self_intersection(&spike).is_some());
    }

    #[test]
    fn open_short_and_flat_rings_are_refused() {
        let mut open = square(0.0, 0.0, 1.0);
        open.pop();
        assert!(validate_ring(&open).unwrap_err().contains("not closed"));
        assert!(
            validate_ring(&open[..3])
                .unwrap_err()
                .contains("at least 4")
        );
        let flat = vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 0.0]];
        assert!(validate_ring(&flat).is_err());
        let nan = vec![[0.0, 0.0], [1.0, f64::NAN], [1.0, 1.0], [0.0, 0.0]];
        assert!(validate_ring(&nan).unwrap_err().contains("finite"));
    }

    #[test]
    fn duplicate_vertices_are_collapsed() {
        let d = vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.0, 0.0],
        ];
        let r = dedup_ring(&d);
        assert_eq!(r.len(), 5);
        assert!(validate_ring(&r).is_ok());
    }

    proptest::proptest! {
        /// A rotated, translated rectangle keeps its area and centroid, contains the images
        /// of its interior points and not those of points outside.
        #[test]
        fn rigid_motions_keep_area_centroid_and_containment(
            w in 0.5f64..50.0, h in 0.5f64..50.0, theta in -3.2f64..3.2,
            tx in -5e3f64..5e3, ty in -5e3f64..5e3, u in 0.01f64..0.99, v in 0.01f64..0.99,
        ) {
            let (s, c) = theta.sin_cos();
            let m = |x: f64, y: f64| [tx + c * x - s * y, ty + s * x + c * y];
            let ring: Vec<Point> = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]]
                .iter().map(|p| m(p[0], p[1])).collect();
            proptest::prop_assert!(validate_ring(&ring).is_ok());
            proptest::prop_assert!((area(&ring) - w * h).abs() < 1e-9 * (1.0 + tx.abs() + ty.abs()) * (w + h));
            let cen = centroid(&ring);
            let want = m(w / 2.0, h / 2.0);
            proptest::prop_assert!((cen[0] - want[0]).abs() < 1e-6 && (cen[1] - want[1]).abs() < 1e-6);
            proptest::prop_assert!(contains(&ring, m(u * w, v * h)));
            proptest::prop_assert!(!contains(&ring, m(-u * w, v * h)));
            proptest::prop_assert!(!contains(&ring, m(u * w, (1.0 + v) * h)));
        }
    }

    #[test]
    fn lon_lat_order_and_projected_crs_get_hints() {
        // Denmark, right order.
        assert!(check_lon_lat(&[[11.39, 55.33], [11.40, 55.33]]).is_ok());
        // Sydney written (lat, lon): the "latitude" 151.2 is out of range, the "longitude"
        // -33.9 would be a latitude.
        let err = check_lon_lat(&[[-33.9, 151.2]]).unwrap_err();
        assert!(err.contains("(lat, lon)"), "{err}");
        let err = check_lon_lat(&[[650_000.0, 6_130_000.0]]).unwrap_err();
        assert!(err.contains("projected"), "{err}");
    }

    #[test]
    fn convex_clip_and_scaling_are_exact_on_squares() {
        let a = square(0.0, 0.0, 2.0);
        let b = square(1.0, 1.0, 2.0);
        let i = clip_to_convex(&a, &b).unwrap();
        assert!((area(&i) - 1.0).abs() < 1e-12);
        // Open rings work the same.
        let i = clip_to_convex(&a[..4], &b[..4]).unwrap();
        assert!((area(&i) - 1.0).abs() < 1e-12);
        // Either orientation of the clip ring.
        let rev: Vec<Point> = b.iter().rev().copied().collect();
        assert!((area(&clip_to_convex(&a, &rev).unwrap()) - 1.0).abs() < 1e-12);
        assert!(
            clip_to_convex(&a, &square(5.0, 5.0, 1.0))
                .unwrap()
                .is_empty()
        );
        // A subject inside the clip comes back whole.
        assert!((area(&clip_to_convex(&square(0.5, 0.5, 0.5), &a).unwrap()) - 0.25).abs() < 1e-12);
        let l = vec![
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
            [0.0, 0.0],
        ];
        assert!(!is_convex(&l) && clip_to_convex(&a, &l).is_none());
        let s = scale_to_area(&square(1.0, 1.0, 1.0), 4.0);
        assert!((area(&s) - 4.0).abs() < 1e-12);
        let c = centroid(&s);
        assert!((c[0] - 1.5).abs() < 1e-12 && (c[1] - 1.5).abs() < 1e-12);
    }
}
