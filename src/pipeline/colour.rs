//! Excess-green / excess-red colour indices per point (report section 3.1.1, Eq. 4–6).
//!
//! The indices are chromatic: each channel is divided by `R + G + B`, so they do not change
//! with exposure (the S21 sets exposure automatically). A point is soil when ExGR < 0
//! (Meyer & Neto, 2008), i.e. when its excess red exceeds its excess green.
//!
//! Black pixels (`R + G + B = 0`) have no chromaticity; they get ExG = ExR = ExGR = 0, which is
//! neither soil (ExGR < 0) nor a contribution to ΔExGR.

/// Eq. (4): excess green, `(2G − R − B) / (R + G + B)`.
#[inline]
pub fn exg(rgb: [u8; 3]) -> f32 {
    let [r, g, b] = rgb.map(f32::from);
    let s = r + g + b;
    if s == 0.0 { 0.0 } else { (2.0 * g - r - b) / s }
}

/// Eq. (5): excess red, `(1.4 R − G) / (R + G + B)`.
#[inline]
pub fn exr(rgb: [u8; 3]) -> f32 {
    let [r, g, b] = rgb.map(f32::from);
    let s = r + g + b;
    if s == 0.0 { 0.0 } else { (1.4 * r - g) / s }
}

/// Eq. (6): ExGR = ExG − ExR, computed with one division.
#[inline]
pub fn exgr(rgb: [u8; 3]) -> f32 {
    let [r, g, b] = rgb.map(f32::from);
    let s = r + g + b;
    if s == 0.0 {
        0.0
    } else {
        // (2G − R − B) − (1.4R − G) = 3G − 2.4R − B
        (3.0 * g - 2.4 * r - b) / s
    }
}

/// Soil test of section 3.1.1: ExGR below `threshold` (the report: 0).
#[inline]
pub fn is_soil(exgr: f32, threshold: f32) -> bool {
    exgr < threshold
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_match_equations() {
        let c = [100u8, 150, 50];
        let s = 300.0f32;
        assert!((exg(c) - (300.0 - 150.0) / s).abs() < 1e-6);
        assert!((exr(c) - (140.0 - 150.0) / s).abs() < 1e-6);
        assert!((exgr(c) - (exg(c) - exr(c))).abs() < 1e-6);
    }

    #[test]
    fn soil_is_red_brown_and_leaf_is_not() {
        assert!(is_soil(exgr([120, 90, 60]), 0.0), "brown soil");
        assert!(!is_soil(exgr([60, 140, 50]), 0.0), "green leaf");
        assert_eq!(exgr([0, 0, 0]), 0.0);
        assert!(!is_soil(exgr([0, 0, 0]), 0.0));
    }

    #[test]
    fn grey_is_slightly_soil() {
        // Grey: ExG = 0, ExR = 0.4/3 > 0, so ExGR < 0: shadows and stones count as soil.
        assert!((exgr([90, 90, 90]) + 0.4 / 3.0).abs() < 1e-6);
    }
}
