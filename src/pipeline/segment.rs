//! Segmenting the removed plant in the change cloud (report section 3.3).
//!
//! # Method
//!
//! 1. Threshold: keep points with ΔExGR > ΔExGR_th (0.1, section 4.1): green before, soil after.
//! 2. Euclidean clusters: points within √(3δ²) ≈ 5.2 mm of each other are in one cluster —
//!    exact connected components, not an approximation. The change cloud lives on the δ grid
//!    in x, y *and* Δz (both z were snapped), so "within √3·δ" is the integer test
//!    `Δi² + Δj² + Δk² ≤ 3` (the 26-neighbourhood), done with union–find. The column
//!    path's clouds (one point per column, row-major) find a point's earlier neighbours by
//!    walking the row below alongside its row; other clouds through a dense column index.
//!    Cluster ids are numbered by their first point: deterministic.
//! 3. Clusters with more than C_th (282) points are large: the sampled plant.
//! 4. Small clusters whose centre of mass (xy) lies inside the 2-D convex hull of the large
//!    clusters are added (section 3.3; section 4.2 uses them).
//!
//! *Decision* — steep canopy flanks. Where leaves hang steeply at the plant's edge, the
//!    thresholded points there fall apart into small clusters whose centres lie just outside
//!    the hull of the large ones, and the report's rule drops them. `hull_margin_m` (default
//!    0, the report) also admits small clusters within that distance of the hull.
//!
//! The calibration search calls this for many (ΔExGR_th, C_th): the clustering depends only on
//! ΔExGR_th, so [`cluster`] can be run once per threshold and [`segment_clusters`] per C_th.

use serde::{Deserialize, Serialize};

use super::hull::{hull_2d, inside_convex};
use super::resample::ColumnIndex;
use super::subtract::ChangeCloud;

/// Segmentation parameters (section 3.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentParams {
    /// ΔExGR_th (3.3; best value 0.1, 4.1): points with a larger ΔExGR are kept.
    pub dexgr_th: f64,
    /// Cluster distance in grid cells, as a multiple of δ (3.3: √3 ≈ 1.732, i.e. 5.2 mm).
    pub cluster_radius_cells: f64,
    /// C_th (3.3; best value 282, 4.1): clusters with more points are large.
    pub c_th: usize,
    /// Add small clusters whose centre of mass is inside the large clusters' hull (3.3, 4.2).
    /// Default true.
    pub include_small: bool,
    /// Also add small clusters within this distance outside the hull, metres. Default 0.
    pub hull_margin_m: f64,
}

impl Default for SegmentParams {
    fn default() -> Self {
        SegmentParams {
            dexgr_th: 0.1,
            cluster_radius_cells: 3f64.sqrt(),
            c_th: 282,
            include_small: true,
            hull_margin_m: 0.0,
        }
    }
}

/// The clusters of the thresholded change cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct Clusters {
    /// Per change-cloud point: its cluster, or `u32::MAX` when below the threshold.
    pub cluster_of: Vec<u32>,
    /// Points per cluster.
    pub sizes: Vec<usize>,
    /// Points above the threshold.
    pub thresholded: usize,
}

/// The segmented plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segmentation {
    /// Indices of the segmented points in the change cloud, ascending.
    pub selected: Vec<usize>,
    /// Per change-cloud point: its cluster, or `u32::MAX` when below the threshold.
    pub cluster_of: Vec<u32>,
    /// Points above the ΔExGR threshold.
    pub thresholded: usize,
    /// Clusters of those points.
    pub clusters: usize,
    /// Clusters larger than C_th.
    pub large_clusters: usize,
    /// Small clusters added because their centre of mass is inside the hull.
    pub small_added: usize,
    /// The large clusters' 2-D hull, CCW, metres.
    pub hull: Vec<[f64; 2]>,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

/// Join `a` and `b`: the smaller root wins, so labels follow point order.
#[inline]
fn unite(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// The unions of [`cluster`] for row-major keys, one per column, radius under two cells.
fn unite_row_major(keys: &[[i64; 3]], r2: f64, parent: &mut [u32]) {
    // The points of the row below the current one (empty when that row holds none), and
    // the first of them that may still be a neighbour.
    let (mut below, mut row_start, mut cursor) = (0..0, 0, 0);
    for (s, k) in keys.iter().enumerate() {
        if s > 0 && keys[s - 1][1] != k[1] {
            below = if keys[s - 1][1] == k[1] - 1 {
                row_start..s
            } else {
                s..s
            };
            row_start = s;
            cursor = below.start;
        }
        let near = |t: usize, dxy: i64| {
            let dk = keys[t][2] - k[2];
            (dxy + dk * dk) as f64 <= r2
        };
        if s > row_start && keys[s - 1][0] == k[0] - 1 && near(s - 1, 1) {
            unite(parent, s as u32, (s - 1) as u32);
        }
        while cursor < below.end && keys[cursor][0] < k[0] - 1 {
            cursor += 1;
        }
        let mut t = cursor;
        while t < below.end && keys[t][0] <= k[0] + 1 {
            let di = keys[t][0] - k[0];
            if near(t, 1 + di * di) {
                unite(parent, s as u32, t as u32);
            }
            t += 1;
        }
    }
}

/// The unions of [`cluster`] for any keys: a dense column index with a list of the points
/// in each column.
fn unite_indexed(keys: &[[i64; 3]], r2: f64, radius_cells: f64, parent: &mut [u32]) {
    let mut b = [keys[0][0], keys[0][1], keys[0][0], keys[0][1]];
    for k in keys {
        b = [
            b[0].min(k[0]),
            b[1].min(k[1]),
            b[2].max(k[0]),
            b[3].max(k[1]),
        ];
    }
    // Column → first point of a linked list of the thresholded points in that column.
    let mut head = ColumnIndex::new(b, keys.len());
    let mut next = vec![u32::MAX; keys.len()];
    for (s, k) in keys.iter().enumerate().rev() {
        if let Some(h) = head.get(k[0], k[1]) {
            next[s] = h;
        }
        head.set(k[0], k[1], s as u32);
    }
    let rc = radius_cells.floor() as i64;
    let mut offsets = Vec::new();
    for dj in -rc..=rc {
        for di in -rc..=rc {
            if ((di * di + dj * dj) as f64) <= r2 {
                offsets.push((di, dj));
            }
        }
    }
    for (s, k) in keys.iter().enumerate() {
        for &(di, dj) in &offsets {
            let mut t = head.get(k[0] + di, k[1] + dj).unwrap_or(u32::MAX);
            let dxy = (di * di + dj * dj) as f64;
            while t != u32::MAX {
                if (t as usize) < s {
                    let dk = (keys[t as usize][2] - k[2]) as f64;
                    if dxy + dk * dk <= r2 {
                        unite(parent, s as u32, t);
                    }
                }
                t = next[t as usize];
            }
        }
    }
}

/// Threshold and cluster (steps 1–2).
pub fn cluster(change: &ChangeCloud, dexgr_th: f64, radius_cells: f64) -> Clusters {
    let n = change.len();
    let sel: Vec<u32> = (0..n as u32)
        .filter(|&i| change.dexgr[i as usize] > dexgr_th)
        .collect();
    let mut cluster_of = vec![u32::MAX; n];
    if sel.is_empty() {
        return Clusters {
            cluster_of,
            sizes: Vec::new(),
            thresholded: 0,
        };
    }
    let keys: Vec<[i64; 3]> = sel.iter().map(|&i| change.cell[i as usize]).collect();
    let r2 = radius_cells * radius_cells * (1.0 + 1e-9);
    let mut parent: Vec<u32> = (0..keys.len() as u32).collect();
    // The change cloud of the column path lists one point per column in row-major order
    // (y, then x). With a radius under two cells a point's neighbours listed before it are
    // then the previous point of its row and up to three points of the row below, found by
    // walking that row alongside: no index over the cloud's bounds.
    let row_major = keys
        .windows(2)
        .all(|w| (w[0][1], w[0][0]) < (w[1][1], w[1][0]));
    if row_major && radius_cells < 2.0 {
        unite_row_major(&keys, r2, &mut parent);
    } else {
        unite_indexed(&keys, r2, radius_cells, &mut parent);
    }
    let mut label = vec![u32::MAX; keys.len()];
    let mut sizes = Vec::new();
    for s in 0..keys.len() {
        let r = find(&mut parent, s as u32) as usize;
        if label[r] == u32::MAX {
            label[r] = sizes.len() as u32;
            sizes.push(0);
        }
        let l = label[r];
        sizes[l as usize] += 1;
        cluster_of[sel[s] as usize] = l;
    }
    Clusters {
        cluster_of,
        sizes,
        thresholded: sel.len(),
    }
}

/// Steps 3–4 on given clusters.
pub fn segment_clusters(change: &ChangeCloud, c: &Clusters, p: &SegmentParams) -> Segmentation {
    let large: Vec<bool> = c.sizes.iter().map(|&s| s > p.c_th).collect();
    let mut hull_keys = Vec::new();
    let mut sum = vec![[0.0f64; 2]; c.sizes.len()];
    for (i, &l) in c.cluster_of.iter().enumerate() {
        if l == u32::MAX {
            continue;
        }
        if large[l as usize] {
            hull_keys.push([change.cell[i][0], change.cell[i][1]]);
        } else {
            sum[l as usize][0] += change.xy[i][0];
            sum[l as usize][1] += change.xy[i][1];
        }
    }
    let d = change.delta_m;
    let hull: Vec<[f64; 2]> = hull_2d(&hull_keys)
        .into_iter()
        .map(|k| [k[0] as f64 * d, k[1] as f64 * d])
        .collect();
    let mut keep = large.clone();
    let mut small_added = 0;
    if p.include_small && !hull.is_empty() {
        for (l, s) in sum.iter().enumerate() {
            if large[l] {
                continue;
            }
            let n = c.sizes[l] as f64;
            if inside_convex(&hull, [s[0] / n, s[1] / n], p.hull_margin_m) {
                keep[l] = true;
                small_added += 1;
            }
        }
    }
    let selected = (0..c.cluster_of.len())
        .filter(|&i| c.cluster_of[i] != u32::MAX && keep[c.cluster_of[i] as usize])
        .collect();
    Segmentation {
        selected,
        cluster_of: c.cluster_of.clone(),
        thresholded: c.thresholded,
        clusters: c.sizes.len(),
        large_clusters: large.iter().filter(|&&l| l).count(),
        small_added,
        hull,
    }
}

/// Section 3.3: threshold, cluster, select.
pub fn segment(change: &ChangeCloud, p: &SegmentParams) -> Segmentation {
    let c = cluster(change, p.dexgr_th, p.cluster_radius_cells);
    segment_clusters(change, &c, p)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::pipeline::rng::SplitMix64;

    /// A change cloud on the 3 mm grid from its cell keys (x, y, Δz) and ΔExGR.
    pub(crate) fn change(cells: &[[i64; 3]], dexgr: &[f64]) -> ChangeCloud {
        let d = 0.003;
        ChangeCloud {
            delta_m: d,
            xy: cells
                .iter()
                .map(|k| [k[0] as f64 * d, k[1] as f64 * d])
                .collect(),
            dz: cells.iter().map(|k| k[2] as f64 * d).collect(),
            dexgr: dexgr.to_vec(),
            cell: cells.to_vec(),
        }
    }

    /// O(n²) reference: components of the graph "float distance ≤ √3·δ".
    #[allow(clippy::needless_range_loop)]
    fn brute(c: &ChangeCloud, th: f64) -> Vec<u32> {
        let n = c.len();
        let pos = |i: usize| [c.xy[i][0], c.xy[i][1], c.dz[i]];
        let r = 3f64.sqrt() * c.delta_m * (1.0 + 1e-9);
        let mut lab = vec![u32::MAX; n];
        let mut next = 0;
        for s in 0..n {
            if c.dexgr[s] <= th || lab[s] != u32::MAX {
                continue;
            }
            lab[s] = next;
            let mut stack = vec![s];
            while let Some(i) = stack.pop() {
                for j in 0..n {
                    if lab[j] == u32::MAX && c.dexgr[j] > th {
                        let (a, b) = (pos(i), pos(j));
                        let d =
                            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2))
                                .sqrt();
                        if d <= r {
                            lab[j] = next;
                            stack.push(j);
                        }
                    }
                }
            }
            next += 1;
        }
        lab
    }

    /// Same partition (labels may differ by a permutation).
    fn same_partition(a: &[u32], b: &[u32]) -> bool {
        let mut m = std::collections::HashMap::new();
        let mut r = std::collections::HashMap::new();
        a.iter()
            .zip(b)
            .all(|(&x, &y)| *m.entry(x).or_insert(y) == y && *r.entry(y).or_insert(x) == x)
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn clusters_equal_the_brute_force_reference(seed in 0u64..1_000_000, n in 1usize..300) {
            let mut rng = SplitMix64::new(seed);
            let cells: Vec<[i64; 3]> = (0..n)
                .map(|_| [rng.below(20) as i64 - 10, rng.below(20) as i64, rng.below(4) as i64 - 1])
                .collect();
            let dexgr: Vec<f64> = (0..n).map(|_| rng.unit() - 0.3).collect();
            let c = change(&cells, &dexgr);
            let got = cluster(&c, 0.1, 3f64.sqrt());
            let want = brute(&c, 0.1);
            proptest::prop_assert!(same_partition(&got.cluster_of, &want));
            proptest::prop_assert_eq!(got.sizes.iter().sum::<usize>(), dexgr.iter().filter(|&&d| d > 0.1).count());
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// One point per column in row-major order, as the column path's change cloud: the
        /// backward-neighbour search gives the same labels as the full one, and the
        /// reference's partition.
        #[test]
        fn row_major_columns_equal_the_full_search(seed in 0u64..1_000_000, n in 1usize..300) {
            let mut rng = SplitMix64::new(seed);
            let mut cells: Vec<[i64; 3]> = (0..n)
                .map(|_| [rng.below(24) as i64 - 12, rng.below(16) as i64, rng.below(4) as i64 - 1])
                .collect();
            cells.sort_by_key(|k| (k[1], k[0]));
            cells.dedup_by_key(|k| (k[0], k[1]));
            let dexgr: Vec<f64> = (0..cells.len()).map(|_| rng.unit() - 0.3).collect();
            let c = change(&cells, &dexgr);
            let got = cluster(&c, 0.1, 3f64.sqrt());
            proptest::prop_assert!(same_partition(&got.cluster_of, &brute(&c, 0.1)));
            // The full search: the same cloud listed in reverse row order is not row-major.
            let order: Vec<usize> = (0..c.len()).rev().collect();
            let rev = cluster(&c.select(&order), 0.1, 3f64.sqrt());
            let back: Vec<u32> = (0..c.len()).map(|i| rev.cluster_of[c.len() - 1 - i]).collect();
            proptest::prop_assert!(same_partition(&got.cluster_of, &back));
        }
    }

    #[test]
    fn small_clusters_inside_the_hull_are_added_outside_dropped() {
        let mut cells = Vec::new();
        // A large 20×20 ring-shaped plant (hole in the middle) and two specks.
        for i in 0..20 {
            for j in 0..20 {
                if !(5..15).contains(&i) || !(5..15).contains(&j) {
                    cells.push([i, j, 30]);
                }
            }
        }
        let big = cells.len();
        cells.push([10, 10, 5]); // inside the hull (in the hole)
        cells.push([40, 10, 5]); // outside
        cells.push([21, 10, 5]); // 1 cell outside the hull edge at x = 19: 6 mm away
        let dexgr = vec![0.5; cells.len()];
        let c = change(&cells, &dexgr);
        let p = SegmentParams {
            c_th: 100,
            ..SegmentParams::default()
        };
        let s = segment(&c, &p);
        assert_eq!(s.large_clusters, 1);
        assert_eq!(s.clusters, 4);
        assert_eq!(s.small_added, 1);
        assert_eq!(s.selected.len(), big + 1);
        assert!(s.selected.contains(&big));
        let wide = SegmentParams {
            hull_margin_m: 0.0065,
            ..p.clone()
        };
        assert_eq!(
            segment(&c, &wide).small_added,
            2,
            "the flank speck within 6.5 mm is admitted"
        );
        let none = SegmentParams {
            include_small: false,
            ..p
        };
        assert_eq!(segment(&c, &none).selected.len(), big);
    }

    #[test]
    fn threshold_is_strict_and_diagonal_neighbours_join() {
        let cells = [[0, 0, 0], [1, 1, 1], [3, 0, 0], [2, 2, 3]];
        let c = change(&cells, &[0.2, 0.2, 0.1, 0.2]);
        let k = cluster(&c, 0.1, 3f64.sqrt());
        assert_eq!(k.thresholded, 3, "ΔExGR = 0.1 is not above 0.1");
        assert_eq!(
            k.cluster_of[0], k.cluster_of[1],
            "the cube diagonal √3·δ joins"
        );
        assert_ne!(k.cluster_of[1], k.cluster_of[3], "Δk = 2 is too far");
    }
}
