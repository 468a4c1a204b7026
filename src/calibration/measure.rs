//! The pipeline side of the search: one change cloud per sample, then cheap re-segmentations.
//!
//! # Method
//!
//! The expensive part of the report's pipeline — back-projection, ground fit, ICP, resampling,
//! subtraction (§3.1–3.2) — runs once per sample ([`change_cloud`]). Everything the search
//! varies lives after it: for each ΔExGR_th the change cloud is thresholded and clustered once
//! ([`pipeline::cluster`]), and each (C_th, small clusters) selection only re-selects clusters
//! ([`pipeline::segment_clusters`]) and sums the volume. Consecutive C_th values often select
//! the same clusters; their volumes (the convex hull is the costly one) are reused.
//!
//! # Frames
//!
//! The change cloud is in the *after* frame's ground frame (x right, y forward, metres); the
//! footprint ring is mapped to the field frame with that frame's GNSS pose when it has one.

use rayon::prelude::*;

use super::search::{SampleVolumes, SearchParams, Selection, VolumeMethod};
use crate::Result;
use crate::frame::{Frame, GeoPosition, Heading};
use crate::geo::{GroundPose, LocalFrame};
use crate::pipeline::{self, ChangeCloud, Clusters, PipelineParams, SegmentParams, Segmentation};

/// A sample's change cloud and what the report's fig. 11 needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleCloud {
    /// The change cloud (after frame's ground frame).
    pub change: ChangeCloud,
    /// Sum of columns of the whole change cloud, L (fig. 11).
    pub unsegmented_l: f64,
    /// ICP inlier RMSE, metres (QA; shown with `-v`).
    pub icp_rmse_m: f64,
    /// The before scan from above in the same frame: the canopy cover a share needs when
    /// the sample's plot has no bare-soil reference ([`crate::canopy`]).
    pub top: crate::canopy::TopView,
}

/// A before/after sample pair up to the change cloud, as `haulm volume` takes it
/// ([`pipeline::pair_change`]: static robot parts masked, the GNSS guess, texture, ICP under
/// the prior, the views' visibility; from the identity, the report's way, when the bags
/// carry no GNSS). A moving pair registered from the identity alone can snap a plant
/// spacing off, and the sample's volume with it.
///
/// # Errors
/// The pipeline's error when a frame has no usable ground or the alignment fails.
pub fn change_cloud(before: &Frame, after: &Frame, p: &PipelineParams) -> Result<SampleCloud> {
    let pc = pipeline::pair_change(before, after, p, &mut pipeline::StageTimes::new())?;
    let unsegmented_l = pipeline::sum_of_columns_l(&pc.change, 0..pc.change.len());
    let top = crate::canopy::TopView::new(&pc.before.cloud, &pc.icp.isometry());
    Ok(SampleCloud {
        change: pc.change,
        unsegmented_l,
        icp_rmse_m: pc.icp.inlier_rmse_m,
        top,
    })
}

/// The segmentation parameters of one search point (other fields from `base`).
pub fn segment_params(base: &SegmentParams, exgr_th: f64, sel: &Selection) -> SegmentParams {
    SegmentParams {
        dexgr_th: exgr_th,
        // "Larger than C_th" on integer sizes: s > c ⇔ s > ⌊c⌋.
        c_th: sel.c_th.floor() as usize,
        include_small: sel.small_clusters,
        ..base.clone()
    }
}

/// What the search needs of one clustering, computed once per (sample, ΔExGR_th).
struct ClusterSummary {
    /// The thresholded points (those in a cluster), ascending, and their clusters.
    members: Vec<(u32, u32)>,
    /// Points per cluster.
    sizes: Vec<usize>,
    /// Σ xy per cluster, accumulated in point order exactly as
    /// [`pipeline::segment_clusters`] does, so centroids are bit-identical.
    xy_sum: Vec<[f64; 2]>,
    /// Each cluster's 2-D hull vertices (integer cell keys).
    hull_keys: Vec<Vec<[i64; 2]>>,
    /// The cell key the 3-D keys are taken relative to (x, y).
    origin: [i64; 2],
    /// With the convex hull wanted: each cluster's 3-D hull vertices as (y, x, z) keys
    /// relative to `origin` ([`yxz`]); `verts[vstart[l]..vstart[l + 1]]`.
    verts: Vec<[i64; 3]>,
    vstart: Vec<usize>,
}

impl ClusterSummary {
    fn new(cloud: &ChangeCloud, c: Clusters, want_hull: bool) -> Self {
        let nc = c.sizes.len();
        let mut xy_sum = vec![[0.0f64; 2]; nc];
        // Keys grouped by cluster (a counting sort: one allocation, not one per cluster).
        let mut start = vec![0usize; nc + 1];
        for (l, &n) in c.sizes.iter().enumerate() {
            start[l + 1] = start[l] + n;
        }
        let mut fill = start.clone();
        let mut keys = vec![[0i64; 3]; start[nc]];
        let mut members = Vec::with_capacity(start[nc]);
        for (i, &l) in c.cluster_of.iter().enumerate() {
            if l == u32::MAX {
                continue;
            }
            members.push((i as u32, l));
            let l = l as usize;
            xy_sum[l][0] += cloud.xy[i][0];
            xy_sum[l][1] += cloud.xy[i][1];
            keys[fill[l]] = cloud.cell[i];
            fill[l] += 1;
        }
        let origin = cloud.cell.first().map_or([0, 0], |k| [k[0], k[1]]);
        let hull_keys: Vec<Vec<[i64; 2]>> = (0..nc)
            .map(|l| {
                let k: Vec<[i64; 2]> = keys[start[l]..start[l + 1]]
                    .iter()
                    .map(|k| [k[0], k[1]])
                    .collect();
                // One or two cells are their own hull (dedup as hull_2d would).
                if k.len() <= 2 {
                    let mut v = k;
                    v.sort_unstable();
                    v.dedup();
                    v
                } else {
                    pipeline::hull::hull_2d(&k)
                }
            })
            .collect();
        // The hull of the selected clusters with their zero-height copies is the hull of
        // every selected cluster's own hull vertices ([`pipeline::hull::hull`]) and the
        // zero-height copies of the selection's footprint hull: a point that is no vertex of
        // its own cluster's hull lies inside it, so inside any union's hull, and the lowest
        // and highest point of each column on a cluster's footprint hull stay among the
        // vertices, so the footprint hull is the same. Each cluster is reduced once; a
        // cluster of a few points is its own vertices. Keys are stored as (y, x, z): the
        // change cloud lists its points row by row, so a cluster's points come already
        // sorted that way, and the volume of a hull does not depend on the order of the axes.
        let (mut verts, mut vstart) = (Vec::new(), vec![0usize]);
        if want_hull {
            let mut own = Vec::new();
            for l in 0..nc {
                own.clear();
                own.extend(
                    keys[start[l]..start[l + 1]]
                        .iter()
                        .map(|k| yxz(origin, [k[0], k[1]], k[2])),
                );
                if own.len() <= TINY_CLUSTER {
                    verts.extend_from_slice(&own);
                } else {
                    verts.extend(pipeline::hull::hull(&mut own).vertices);
                }
                vstart.push(verts.len());
            }
        }
        ClusterSummary {
            members,
            sizes: c.sizes,
            xy_sum,
            hull_keys,
            origin,
            verts,
            vstart,
        }
    }

    /// The 2-D hull of the clusters of more than `c` points for each `c` of `c_ths`
    /// (integer keys, as [`pipeline::hull::hull_2d`] gives it), built from the largest `c`
    /// down: each from the previous hull's vertices and the clusters it adds (the hull of a
    /// union is the hull of its parts' hulls, and `hull_2d` returns a hull's vertices in one
    /// canonical order, so the result is the one of all the keys).
    fn large_hulls(&self, c_ths: &[usize]) -> Vec<(usize, Vec<[i64; 2]>)> {
        let mut cs = c_ths.to_vec();
        cs.sort_unstable_by(|a, b| b.cmp(a));
        cs.dedup();
        let mut by_size: Vec<usize> = (0..self.sizes.len()).collect();
        by_size.sort_unstable_by_key(|&l| std::cmp::Reverse(self.sizes[l]));
        let (mut next, mut hull, mut out) = (0, Vec::new(), Vec::new());
        for c in cs {
            let mut keys = hull;
            while next < by_size.len() && self.sizes[by_size[next]] > c {
                keys.extend_from_slice(&self.hull_keys[by_size[next]]);
                next += 1;
            }
            hull = pipeline::hull::hull_2d(&keys);
            out.push((c, hull.clone()));
        }
        out
    }

    /// Which clusters [`pipeline::segment_clusters`] keeps under `p` (steps 3–4, same rule),
    /// `large_hull` being the 2-D hull of the clusters of more than `p.c_th` points.
    fn keep(&self, delta_m: f64, p: &SegmentParams, large_hull: &[[i64; 2]]) -> Vec<bool> {
        let large: Vec<bool> = self.sizes.iter().map(|&s| s > p.c_th).collect();
        let mut keep = large.clone();
        if p.include_small {
            let hull: Vec<[f64; 2]> = large_hull
                .iter()
                .map(|k| [k[0] as f64 * delta_m, k[1] as f64 * delta_m])
                .collect();
            if !hull.is_empty() {
                let inside = pipeline::hull::ConvexTest::new(&hull, p.hull_margin_m);
                for l in 0..self.sizes.len() {
                    if large[l] {
                        continue;
                    }
                    let n = self.sizes[l] as f64;
                    let c = [self.xy_sum[l][0] / n, self.xy_sum[l][1] / n];
                    if inside.contains(c) {
                        keep[l] = true;
                    }
                }
            }
        }
        keep
    }

    /// The hull of the clusters `keep` accepts with their zero-height copies, from the one
    /// of a subset `base` of them (its vertices and footprint hull stand for its clusters),
    /// the other clusters' own vertices and the zero-height copies of the footprint hull.
    fn hull(&self, keep: &[bool], base: Option<(&[bool], &SelectionHull)>) -> SelectionHull {
        let (mut pts, mut foot) = (Vec::new(), Vec::new());
        if let Some((_, b)) = base {
            pts.extend_from_slice(&b.hull.vertices);
            foot.extend_from_slice(&b.foot);
        }
        for (l, _) in keep.iter().enumerate().filter(|(_, k)| **k) {
            if base.is_some_and(|(b, _)| b[l]) {
                continue;
            }
            pts.extend_from_slice(&self.verts[self.vstart[l]..self.vstart[l + 1]]);
            foot.extend_from_slice(&self.hull_keys[l]);
        }
        let foot = pipeline::hull::hull_2d(&foot);
        pts.extend(foot.iter().map(|&k| yxz(self.origin, k, 0)));
        SelectionHull {
            hull: pipeline::hull::hull(&mut pts),
            foot,
        }
    }
}

/// Clusters of at most this many points are not reduced to their hull vertices: they are
/// nearly all vertices, and the selection's hull sorts them out as fast.
const TINY_CLUSTER: usize = 8;

/// A cell key (x, y) and height key as the summary's 3-D keys: (y, x, z) relative to `origin`.
fn yxz(origin: [i64; 2], k: [i64; 2], z: i64) -> [i64; 3] {
    [k[1] - origin[1], k[0] - origin[0], z]
}

/// The convex hull of one cluster selection with its zero-height points, and its footprint's
/// 2-D hull (integer cell keys).
struct SelectionHull {
    hull: pipeline::hull::Hull,
    foot: Vec<[i64; 2]>,
}

/// The volumes of every selection for one sample and ΔExGR_th: cluster once, select many.
///
/// Equal to [`pipeline::segment`] + [`pipeline::volumes`] for each selection (tested), but
/// the per-selection work is over clusters, not points, except the sum of columns (summed
/// over the selected points in point order, as the pipeline does). Selections that keep the
/// same clusters share their volumes. The convex hulls are built from the smallest
/// selection up: each from the hull of the largest selection already built that it contains
/// (usually the one of the next larger C_th) and the clusters it adds, so the points of a
/// cluster enter one hull, not every hull that contains them. Each hull is exact, so the
/// volume is the same integer (and the same litres, bit for bit) as from all the points.
pub fn volumes_for(
    cloud: &ChangeCloud,
    base: &SegmentParams,
    exgr_th: f64,
    selections: &[Selection],
    methods: &[VolumeMethod],
) -> Vec<SampleVolumes> {
    let want_hull = methods.contains(&VolumeMethod::ConvexHull);
    let summary = ClusterSummary::new(
        cloud,
        pipeline::cluster(cloud, exgr_th, base.cluster_radius_cells),
        want_hull,
    );
    // The distinct cluster selections, and which one each grid selection makes.
    let params: Vec<SegmentParams> = selections
        .iter()
        .map(|sel| segment_params(base, exgr_th, sel))
        .collect();
    let small_c: Vec<usize> = params
        .iter()
        .filter(|p| p.include_small)
        .map(|p| p.c_th)
        .collect();
    let large_hulls = summary.large_hulls(&small_c);
    let mut distinct: Vec<Vec<bool>> = Vec::new();
    let which: Vec<usize> = params
        .iter()
        .map(|p| {
            let large_hull = large_hulls
                .iter()
                .find(|(c, _)| *c == p.c_th)
                .map_or(&[][..], |(_, h)| &h[..]);
            let keep = summary.keep(cloud.delta_m, p, large_hull);
            match distinct.iter().position(|k| *k == keep) {
                Some(k) => k,
                None => {
                    distinct.push(keep);
                    distinct.len() - 1
                }
            }
        })
        .collect();
    let sums: Vec<f64> = distinct
        .iter()
        .map(|keep| {
            let selected = summary
                .members
                .iter()
                .filter(|(_, l)| keep[*l as usize])
                .map(|(i, _)| *i as usize);
            pipeline::sum_of_columns_l(cloud, selected)
        })
        .collect();
    let mut hull_l = vec![0.0; distinct.len()];
    if want_hull {
        let count = |k: &[bool]| k.iter().filter(|&&b| b).count();
        let mut order: Vec<usize> = (0..distinct.len()).collect();
        order.sort_by_key(|&k| count(&distinct[k]));
        let mut built: Vec<(usize, usize, SelectionHull)> = Vec::new();
        for &k in &order {
            let keep = &distinct[k];
            let base = built
                .iter()
                .filter(|(b, _, _)| distinct[*b].iter().zip(keep).all(|(p, c)| !p || *c))
                .max_by_key(|(_, n, _)| *n)
                .map(|(b, _, h)| (&distinct[*b][..], h));
            let h = summary.hull(keep, base);
            let d = cloud.delta_m;
            hull_l[k] = h.hull.volume6 as f64 / 6.0 * d * d * d * 1e3;
            built.push((k, count(keep), h));
        }
    }
    which
        .iter()
        .map(|&k| SampleVolumes {
            sum_of_columns_l: sums[k],
            convex_hull_l: hull_l[k],
        })
        .collect()
}

/// A volume source for [`super::search::measure`] over `clouds`.
pub fn source<'a>(
    clouds: &'a [SampleCloud],
    pipeline: &'a PipelineParams,
    search: &'a SearchParams,
) -> impl Fn(usize, f64, &[Selection]) -> Vec<SampleVolumes> + Sync + 'a {
    move |i, exgr_th, sels| {
        volumes_for(
            &clouds[i].change,
            &pipeline.segment,
            exgr_th,
            sels,
            &search.volume_methods,
        )
    }
}

/// Height loss below which a segmented point does not count toward the removed footprint, m.
///
/// A cut plant leaves a hole tens of centimetres deep; 5 cm is ten times the stereo noise at
/// 1.7 m (σ_z ≈ 5 mm) and above the flutter of wind-moved leaves, so scattered change points
/// far from the cut cannot stretch the convex ring over the whole frame (which would mask the
/// whole plot from the season).
pub const FOOTPRINT_MIN_DZ_M: f64 = 0.05;

/// Side of the patches a footprint's points are joined in, metres: 2 cm, a leaf's width,
/// so that the columns one cut plant leaves bare (a few holes from missing depth included)
/// join into one patch and a stray leaf fragment or a neighbour's stereo edge stays apart.
pub const FOOTPRINT_PATCH_M: f64 = 0.02;

/// A patch of the footprint counts when it holds at least this share of the largest one's
/// points: a second cut plant's patch (a sample of two plants not side by side) is about
/// as large as the first, while fragments are a few percent of it.
pub const FOOTPRINT_PATCH_SHARE: f64 = 0.25;

/// The removed footprint: the convex ring (closed) of the segmented points that lost at least
/// [`FOOTPRINT_MIN_DZ_M`] of height, and its area. The ring is taken over the patches those
/// points form ([`FOOTPRINT_PATCH_M`], 8-connected) that hold at least
/// [`FOOTPRINT_PATCH_SHARE`] of the largest one's points: a convex ring is stretched by any
/// point outside the cut, and the segmentation's small clusters and a neighbour's edge
/// leave a few (measured on the same change clouds, two-plant samples of the blight-kinds
/// preset: 0.613 → 0.359 m² and 0.519 → 0.424 m²; samples without strays keep their ring).
pub fn footprint(cloud: &ChangeCloud, seg: &Segmentation) -> (Vec<[f64; 2]>, f64) {
    let keys: Vec<[i64; 2]> = seg
        .selected
        .iter()
        .filter(|&&i| cloud.dz[i] >= FOOTPRINT_MIN_DZ_M)
        .map(|&i| [cloud.cell[i][0], cloud.cell[i][1]])
        .collect();
    let d = cloud.delta_m;
    let keys = main_patches(&keys, d);
    let mut ring: Vec<[f64; 2]> = pipeline::hull::hull_2d(&keys)
        .into_iter()
        .map(|k| [k[0] as f64 * d, k[1] as f64 * d])
        .collect();
    let area = crate::geo::polygon::area(&ring);
    if let Some(&first) = ring.first() {
        ring.push(first);
    }
    (ring, area)
}

/// The keys (cells of step `d`) of the patches [`footprint`] keeps.
fn main_patches(keys: &[[i64; 2]], d: f64) -> Vec<[i64; 2]> {
    let per = (FOOTPRINT_PATCH_M / d).round().max(1.0) as i64;
    let patch = |k: &[i64; 2]| (k[0].div_euclid(per), k[1].div_euclid(per));
    // Points per patch, then the 8-connected components of the patches (a flood fill in
    // sorted order: deterministic).
    let mut count: std::collections::BTreeMap<(i64, i64), usize> = Default::default();
    for k in keys {
        *count.entry(patch(k)).or_default() += 1;
    }
    let mut comp: std::collections::BTreeMap<(i64, i64), usize> = Default::default();
    let mut sizes: Vec<usize> = Vec::new();
    for &start in count.keys() {
        if comp.contains_key(&start) {
            continue;
        }
        let id = sizes.len();
        let (mut stack, mut n) = (vec![start], 0usize);
        comp.insert(start, id);
        while let Some(c) = stack.pop() {
            n += count[&c];
            for dj in -1..=1 {
                for di in -1..=1 {
                    let q = (c.0 + di, c.1 + dj);
                    if count.contains_key(&q) && !comp.contains_key(&q) {
                        comp.insert(q, id);
                        stack.push(q);
                    }
                }
            }
        }
        sizes.push(n);
    }
    let largest = sizes.iter().copied().max().unwrap_or(0) as f64;
    keys.iter()
        .copied()
        .filter(|k| sizes[comp[&patch(k)]] as f64 >= FOOTPRINT_PATCH_SHARE * largest)
        .collect()
}

/// A ground-frame ring in the field frame, when the frame has a GNSS position and heading.
pub fn ring_in_field(
    ring_ground: &[[f64; 2]],
    position: Option<GeoPosition>,
    heading: Option<Heading>,
    field: Option<&LocalFrame>,
) -> Option<Vec<[f64; 2]>> {
    let (field, pos, heading) = (field?, position?, heading?);
    if !(pos.lat_deg.is_finite() && pos.lon_deg.is_finite() && heading.yaw_rad.is_finite()) {
        return None;
    }
    let [east_m, north_m] = field.to_en(pos.lat_deg, pos.lon_deg);
    let pose = GroundPose {
        east_m,
        north_m,
        yaw_rad: heading.yaw_rad,
    };
    Some(ring_ground.iter().map(|p| pose.to_en(p[0], p[1])).collect())
}

/// Change clouds of many samples, in parallel; each sample's result separately, in order.
pub fn change_clouds<F>(n: usize, pair: F, p: &PipelineParams) -> Vec<Result<SampleCloud>>
where
    F: Fn(usize) -> Result<(Frame, Frame)> + Sync,
{
    (0..n)
        .into_par_iter()
        .map(|i| {
            let (before, after) = pair(i)?;
            change_cloud(&before, &after, p)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two boxes of removed canopy (ΔExGR 0.5) far apart plus scattered specks.
    fn scene() -> ChangeCloud {
        let d = 0.003;
        let mut c = ChangeCloud {
            delta_m: d,
            ..Default::default()
        };
        let mut put = |x: i64, y: i64, h: i64, dexgr: f64| {
            c.xy.push([x as f64 * d, y as f64 * d]);
            c.dz.push(h as f64 * d);
            c.dexgr.push(dexgr);
            c.cell.push([x, y, h]);
        };
        for x in 0..30 {
            for y in 0..20 {
                put(x, y, 40, 0.5); // 600 points, one cluster
            }
        }
        for x in 100..110 {
            for y in 0..10 {
                put(x, y, 10, 0.15); // 100 points, only above ΔExGR 0.1
            }
        }
        put(15, 10, 80, 0.5); // a lone speck above the big box: a small cluster inside its hull
        put(200, 200, 5, -0.3); // soil that got covered: never selected
        c
    }

    #[test]
    fn reselection_matches_a_full_segmentation() {
        let c = scene();
        let base = SegmentParams::default();
        let sels: Vec<Selection> = [1.0, 50.0, 150.0, 700.0]
            .iter()
            .flat_map(|&c_th| {
                [false, true].map(|small_clusters| Selection {
                    c_th,
                    small_clusters,
                })
            })
            .collect();
        let methods = [VolumeMethod::SumOfColumns, VolumeMethod::ConvexHull];
        for exgr in [-0.2, 0.1, 0.2] {
            let got = volumes_for(&c, &base, exgr, &sels, &methods);
            for (s, v) in sels.iter().zip(&got) {
                let seg = pipeline::segment(&c, &segment_params(&base, exgr, s));
                let want = pipeline::volumes(&c, &seg, &pipeline::VolumeParams::default());
                assert_eq!(v.sum_of_columns_l, want.sum_of_columns_l, "{exgr} {s:?}");
                assert_eq!(v.convex_hull_l, want.convex_hull_l, "{exgr} {s:?}");
            }
        }
        // At ΔExGR 0.2 the 100-point box is gone; C_th 150 keeps the big box only.
        let v = volumes_for(&c, &base, 0.2, &sels[4..5], &methods)[0];
        let d = 0.003f64;
        let big = 600.0 * d * d * 40.0 * d * 1e3;
        assert!(v.sum_of_columns_l >= big - 1e-12, "{v:?}");
    }

    /// Bumpy mounds with holes, negative Δz, noise in ΔExGR: many clusters of odd shapes.
    fn rough_scene() -> ChangeCloud {
        let d = 0.003;
        let mut c = ChangeCloud {
            delta_m: d,
            ..Default::default()
        };
        let mut state = 99u64;
        let mut unit = || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        for x in -40i64..40 {
            for y in -30i64..30 {
                let r2 = ((x * x + y * y) as f64) / 900.0;
                let mound = (60.0 * (1.0 - r2)).max(0.0) + 8.0 * ((x as f64) / 5.0).sin();
                let h = (mound + 6.0 * (unit() - 0.5)).round() as i64 - 3;
                let dexgr = if r2 < 1.0 { 0.4 } else { 0.0 } + 0.5 * (unit() - 0.5);
                if unit() < 0.1 {
                    continue; // missing columns break lines and clusters
                }
                c.xy.push([x as f64 * d, y as f64 * d]);
                c.dz.push(h as f64 * d);
                c.dexgr.push(dexgr);
                c.cell.push([x, y, h]);
            }
        }
        c
    }

    #[test]
    fn cluster_hull_vertices_change_no_volume_on_rough_clouds() {
        let c = rough_scene();
        let base = SegmentParams::default();
        let p = SearchParams::default();
        let methods = [VolumeMethod::SumOfColumns, VolumeMethod::ConvexHull];
        let mut distinct = std::collections::BTreeSet::new();
        for &exgr in &p.exgr_th {
            let got = volumes_for(&c, &base, exgr, &p.selections(), &methods);
            for (s, v) in p.selections().iter().zip(&got) {
                let seg = pipeline::segment(&c, &segment_params(&base, exgr, s));
                let want = pipeline::volumes(&c, &seg, &pipeline::VolumeParams::default());
                assert_eq!(v.sum_of_columns_l, want.sum_of_columns_l, "{exgr} {s:?}");
                assert_eq!(v.convex_hull_l, want.convex_hull_l, "{exgr} {s:?}");
                distinct.insert(want.convex_hull_l.to_bits());
            }
        }
        // The scene exercises many different segmentations, not one.
        assert!(distinct.len() > 10, "{}", distinct.len());
        // And the clusters of many points keep a small part of them as hull vertices (the
        // noise splits the mounds into many clusters, most of a few points, all vertices).
        let cl = pipeline::cluster(&c, -1.0, base.cluster_radius_cells);
        let s = ClusterSummary::new(&c, cl, true);
        let (mut pts, mut verts) = (0, 0);
        for (l, &n) in s.sizes.iter().enumerate().filter(|(_, n)| **n >= 100) {
            pts += n;
            verts += s.vstart[l + 1] - s.vstart[l];
        }
        assert!(pts > 1000, "{pts}");
        assert!(verts * 3 < pts, "{verts} of {pts}");
    }

    #[test]
    fn segment_params_floor_c_th() {
        let s = segment_params(
            &SegmentParams::default(),
            -0.1,
            &Selection {
                c_th: 251.188,
                small_clusters: false,
            },
        );
        assert_eq!((s.c_th, s.include_small, s.dexgr_th), (251, false, -0.1));
    }

    #[test]
    fn footprint_of_a_box_is_its_hull() {
        let c = scene();
        let seg = pipeline::segment(
            &c,
            &SegmentParams {
                dexgr_th: 0.2,
                c_th: 500,
                ..SegmentParams::default()
            },
        );
        let (ring, area) = footprint(&c, &seg);
        let d = 0.003f64;
        // Cell centres span 29 × 19 cells.
        assert!((area - 29.0 * 19.0 * d * d).abs() < 1e-12, "{area}");
        assert_eq!(ring.first(), ring.last());
        assert!(
            (crate::geo::polygon::area(&[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]) - 2.0)
                .abs()
                < 1e-15
        );
    }

    /// A cut plant's patch (a 0.3 × 0.2 m square of 3 mm columns, 0.2 m deep) and, 0.3 m
    /// away, a 6 cm patch 9 cm deep that the segmentation keeps too (a neighbour's edge the
    /// pose leaves, 400 points, a large cluster): the ring is the plant's alone.
    #[test]
    fn stray_points_do_not_stretch_the_footprint() {
        let d = 0.003;
        let mut cells = Vec::new();
        for j in 0..67 {
            for i in 0..100 {
                cells.push([i, j, 67]);
            }
        }
        for j in 0..20 {
            for i in 0..20 {
                cells.push([200 + i, -120 + j, 30]);
            }
        }
        let n = cells.len();
        let cloud = pipeline::segment::tests::change(&cells, &vec![0.5; n]);
        let seg = pipeline::segment(&cloud, &SegmentParams::default());
        assert_eq!(seg.selected.len(), n, "the strays are selected");
        let (_, area) = footprint(&cloud, &seg);
        let want = 99.0 * 66.0 * d * d;
        assert!((area - want).abs() < 1e-12, "{area} m², want {want}");
    }

    #[test]
    fn shallow_change_does_not_stretch_the_footprint() {
        let c = scene();
        // Permissive: both boxes are selected, 70 cells apart.
        let seg = pipeline::segment(
            &c,
            &SegmentParams {
                dexgr_th: 0.1,
                c_th: 50,
                ..SegmentParams::default()
            },
        );
        assert!(seg.selected.len() >= 700, "{}", seg.selected.len());
        // The 3 cm box is below FOOTPRINT_MIN_DZ_M: the ring is the 12 cm box alone.
        let (_, area) = footprint(&c, &seg);
        let d = 0.003f64;
        assert!((area - 29.0 * 19.0 * d * d).abs() < 1e-12, "{area}");
    }

    #[test]
    fn a_moving_georeferenced_pair_is_measured_as_haulm_volume_measures_it() {
        // The robot moved 0.3 m along the row for the "after" frame, and its GNSS says so:
        // the calibration's change cloud is `haulm volume`'s, bit for bit, and its volume
        // the removed dome's.
        use crate::geo::LocalFrame;
        use crate::pipeline::synthetic::{Camera, Noise, georeferenced, plant_pair};
        let noise = Noise {
            depth_sigma_m: 0.003,
            missing: 0.03,
            seed: 3,
        };
        let moved = Camera {
            y: 0.3,
            ..Camera::s21()
        };
        let (b, a, truth_l) = plant_pair(&noise, &moved);
        let field = LocalFrame::new(55.3264, 11.3916, 40.0);
        let b = georeferenced(b, &Camera::s21(), &field, 1);
        let a = georeferenced(a, &moved, &field, 2);
        let p = PipelineParams::default();
        let sample = change_cloud(&b, &a, &p).unwrap();
        let volume = pipeline::run_pair(&b, &a, &p).unwrap();
        // (Compared whole, but not printed: a change cloud is 10⁵ points.)
        assert!(
            sample.change == volume.change,
            "the calibration's change cloud ({} points) is not haulm volume's ({})",
            sample.change.len(),
            volume.change.len()
        );
        let err = sample.unsegmented_l / truth_l - 1.0;
        assert!(
            err.abs() < 0.1,
            "{} L for {truth_l} L",
            sample.unsegmented_l
        );
    }
}
