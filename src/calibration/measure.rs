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
use crate::pipeline::{
    self, AlignMask, ChangeCloud, Clusters, PipelineParams, SegmentParams, Segmentation,
};

/// A sample's change cloud and what the report's fig. 11 needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleCloud {
    /// The change cloud (after frame's ground frame).
    pub change: ChangeCloud,
    /// Sum of columns of the whole change cloud, L (fig. 11).
    pub unsegmented_l: f64,
    /// ICP inlier RMSE, metres (QA; shown with `-v`).
    pub icp_rmse_m: f64,
}

/// Run the report's pipeline up to the change cloud on a before/after sample pair
/// (§3.2.1: from the identity, the centre ignored).
///
/// # Errors
/// The pipeline's error when a frame has no usable ground or the alignment fails.
pub fn change_cloud(before: &Frame, after: &Frame, p: &PipelineParams) -> Result<SampleCloud> {
    p.validate()?;
    let (b, a) = rayon::join(
        || pipeline::prepare(before, p),
        || pipeline::prepare(after, p),
    );
    let (b, a) = (b?, a?);
    let mask = AlignMask::ExcludeCentre {
        radius_m: p.align.sample_centre_radius_m,
    };
    let (change, icp, _) =
        pipeline::change_between(&b, &a, &nalgebra::Isometry3::identity(), mask, p)?;
    let unsegmented_l = pipeline::sum_of_columns_l(&change, 0..change.len());
    Ok(SampleCloud {
        change,
        unsegmented_l,
        icp_rmse_m: icp.inlier_rmse_m,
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

/// The volumes of every selection for one sample and ΔExGR_th: cluster once, select many.
pub fn volumes_for(
    cloud: &ChangeCloud,
    base: &SegmentParams,
    exgr_th: f64,
    selections: &[Selection],
    methods: &[VolumeMethod],
) -> Vec<SampleVolumes> {
    let clusters: Clusters = pipeline::cluster(cloud, exgr_th, base.cluster_radius_cells);
    let hull = methods.contains(&VolumeMethod::ConvexHull);
    let mut seen: Vec<(Vec<usize>, SampleVolumes)> = Vec::new();
    selections
        .iter()
        .map(|sel| {
            let seg: Segmentation =
                pipeline::segment_clusters(cloud, &clusters, &segment_params(base, exgr_th, sel));
            if let Some((_, v)) = seen.iter().find(|(s, _)| *s == seg.selected) {
                return *v;
            }
            let v = SampleVolumes {
                sum_of_columns_l: pipeline::sum_of_columns_l(cloud, seg.selected.iter().copied()),
                convex_hull_l: if hull {
                    pipeline::convex_hull_volume_l(cloud, &seg.selected)
                } else {
                    0.0
                },
            };
            seen.push((seg.selected, v));
            v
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

/// The removed footprint: the convex ring (closed) of the segmented points and its area.
pub fn footprint(cloud: &ChangeCloud, seg: &Segmentation) -> (Vec<[f64; 2]>, f64) {
    let keys: Vec<[i64; 2]> = seg
        .selected
        .iter()
        .map(|&i| [cloud.cell[i][0], cloud.cell[i][1]])
        .collect();
    let d = cloud.delta_m;
    let mut ring: Vec<[f64; 2]> = pipeline::hull::hull_2d(&keys)
        .into_iter()
        .map(|k| [k[0] as f64 * d, k[1] as f64 * d])
        .collect();
    let area = shoelace(&ring);
    if let Some(&first) = ring.first() {
        ring.push(first);
    }
    (ring, area)
}

/// Area of a simple polygon (open or closed ring), m².
pub fn shoelace(ring: &[[f64; 2]]) -> f64 {
    let n = ring.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (ring[i], ring[(i + 1) % n]);
        s += a[0] * b[1] - b[0] * a[1];
    }
    (0.5 * s).abs()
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
                assert!((v.sum_of_columns_l - want.sum_of_columns_l).abs() < 1e-15);
                assert!((v.convex_hull_l - want.convex_hull_l).abs() < 1e-15);
            }
        }
        // At ΔExGR 0.2 the 100-point box is gone; C_th 150 keeps the big box only.
        let v = volumes_for(&c, &base, 0.2, &sels[4..5], &methods)[0];
        let d = 0.003f64;
        let big = 600.0 * d * d * 40.0 * d * 1e3;
        assert!(v.sum_of_columns_l >= big - 1e-12, "{v:?}");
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
        assert!((shoelace(&[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]) - 2.0).abs() < 1e-15);
    }
}
