//! Pixels: `Image` and `CompressedImage` messages to RGB and metres, and intrinsics from
//! a `camera_info`.
//!
//! # Raw images
//!
//! `bgr8` is swapped to RGB, `rgb8` taken as is; `32FC1` is metres, `16UC1`/`mono16`
//! millimetres (0 → NaN); `is_bigendian` is honoured; NaN/±Inf → NaN; rows whose `step`
//! exceeds width × bytes-per-pixel are cropped to the width.
//!
//! # Compressed images (image_transport)
//!
//! Colour: the `compressed` plugin's PNG or JPEG (format `bgr8; jpeg compressed bgr8`,
//! `rgb8; png compressed rgb8`, or a bare `jpeg`/`png` from older ROS). The plugin encodes
//! through OpenCV from BGR, so the file's pixels are true RGB whatever the source
//! encoding; they are decoded as such. JPEG is lossy: [`DecodedColor::lossy`] says so.
//!
//! Depth: the `compressedDepth` plugin's 12-byte header (format, two `f32` quantisation
//! parameters a, b) then a 16-bit greyscale PNG. For `16UC1` the PNG holds millimetres
//! (0 = no data); for `32FC1` it holds quantised inverse depth q, and depth is
//! a / (q − b) metres (q = 0 = no data), as `compressed_depth_image_transport` decodes it.

use super::super::mm_to_metres;
use super::super::ros::{CameraInfo, CompressedImageView, ImageView};
use crate::frame::{ColorImage, DepthEncoding, DepthImage, Intrinsics};

/// Intrinsics of a `camera_info`: P's left 3 × 3 for rectified images, else K.
pub fn intrinsics_from(ci: &CameraInfo) -> std::result::Result<Intrinsics, String> {
    if ci.k.iter().all(|&v| v == 0.0) {
        return Err("camera_info K is all zero (uncalibrated camera)".into());
    }
    let p = &ci.p;
    let (fx, fy, cx, cy) = if p[0] > 0.0 && p[5] > 0.0 {
        (p[0], p[5], p[2], p[6])
    } else {
        (ci.k[0], ci.k[4], ci.k[2], ci.k[5])
    };
    let k = Intrinsics {
        fx,
        fy,
        cx,
        cy,
        width: ci.width,
        height: ci.height,
        baseline_m: None,
    };
    if !k.is_usable() {
        return Err(format!(
            "camera_info intrinsics unusable: fx {fx}, fy {fy}, cx {cx}, cy {cy}, {}×{}",
            ci.width, ci.height
        ));
    }
    Ok(k)
}

/// The rows of an image, each cropped to `width × bpp`, after checking the sizes.
fn rows<'v>(
    v: &'v ImageView,
    bpp: usize,
) -> std::result::Result<impl Iterator<Item = &'v [u8]>, String> {
    let (w, h, step) = (v.width as usize, v.height as usize, v.step as usize);
    let row = w
        .checked_mul(bpp)
        .ok_or_else(|| format!("width {w} is absurd"))?;
    if w == 0 || h == 0 {
        return Err(format!("empty image ({w}×{h})"));
    }
    if step < row {
        return Err(format!(
            "step {step} is less than width × {bpp} bytes = {row} ({})",
            v.encoding
        ));
    }
    let need = h
        .checked_mul(step)
        .ok_or_else(|| format!("height {h} × step {step} overflows"))?;
    if v.data.len() < need {
        return Err(format!(
            "data is {} bytes, shorter than height × step = {h} × {step} = {need}",
            v.data.len()
        ));
    }
    Ok(v.data[..need].chunks_exact(step).map(move |r| &r[..row]))
}

/// A colour `Image` (`bgr8` or `rgb8`) as packed RGB.
pub fn color_from_image(v: &ImageView) -> std::result::Result<ColorImage, String> {
    let swap = match v.encoding.as_str() {
        "bgr8" => true,
        "rgb8" => false,
        other => {
            return Err(format!(
                "unknown colour encoding \"{other}\" (accepted: bgr8, rgb8)"
            ));
        }
    };
    let rows = rows(v, 3)?;
    let row_len = v.width as usize * 3;
    // sizes are checked against the data by now, so this allocation is bounded by the
    // message; fill-in-place loops vectorise where pushing pixel by pixel does not
    let mut rgb = vec![0u8; row_len * v.height as usize];
    for (dst, src) in rgb.chunks_exact_mut(row_len).zip(rows) {
        if swap {
            for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(3)) {
                d[0] = s[2];
                d[1] = s[1];
                d[2] = s[0];
            }
        } else {
            dst.copy_from_slice(src);
        }
    }
    Ok(ColorImage {
        width: v.width,
        height: v.height,
        rgb,
    })
}

/// A depth `Image` (`32FC1` metres, `16UC1`/`mono16` millimetres) in metres, NaN = no data.
pub fn depth_from_image(v: &ImageView) -> std::result::Result<(DepthImage, DepthEncoding), String> {
    let be = v.is_bigendian != 0;
    let bpp = match v.encoding.as_str() {
        "32FC1" => 4,
        "16UC1" | "mono16" => 2,
        other => {
            return Err(format!(
                "unknown depth encoding \"{other}\" (accepted: 32FC1, 16UC1, mono16)"
            ));
        }
    };
    let rows = rows(v, bpp)?;
    let w = v.width as usize;
    let mut metres = vec![0f32; w * v.height as usize];
    let enc = if bpp == 4 {
        for (dst, src) in metres.chunks_exact_mut(w).zip(rows) {
            for (d, b) in dst.iter_mut().zip(src.chunks_exact(4)) {
                let b = [b[0], b[1], b[2], b[3]];
                let x = if be {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                };
                *d = if x.is_finite() { x } else { f32::NAN };
            }
        }
        DepthEncoding::Float32Metres
    } else {
        for (dst, src) in metres.chunks_exact_mut(w).zip(rows) {
            for (d, b) in dst.iter_mut().zip(src.chunks_exact(2)) {
                let mm = if be {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                };
                *d = mm_to_metres(mm);
            }
        }
        DepthEncoding::U16Millimetres
    };
    Ok((
        DepthImage {
            width: v.width,
            height: v.height,
            metres,
        },
        enc,
    ))
}

/// A decoded colour image and whether its compression lost information.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedColor {
    /// Packed RGB.
    pub image: ColorImage,
    /// JPEG: the colours carry compression artefacts.
    pub lossy: bool,
}

fn format_codec(format: &str) -> Option<image::ImageFormat> {
    let f = format.to_ascii_lowercase();
    // "bgr8; jpeg compressed bgr8": the codec is named after the "; "
    let codec = f.split(';').nth(1).unwrap_or(&f);
    if codec.contains("jpeg") || codec.contains("jpg") {
        Some(image::ImageFormat::Jpeg)
    } else if codec.contains("png") {
        Some(image::ImageFormat::Png)
    } else {
        None
    }
}

/// A colour `CompressedImage` (PNG or JPEG) as packed RGB.
pub fn color_from_compressed(v: &CompressedImageView) -> std::result::Result<DecodedColor, String> {
    if v.format.to_ascii_lowercase().contains("compresseddepth") {
        return Err(format!(
            "format \"{}\" is compressed depth, not colour",
            v.format
        ));
    }
    let codec = format_codec(&v.format).ok_or_else(|| {
        format!(
            "unknown compressed colour format \"{}\" (accepted: png, jpeg)",
            v.format
        )
    })?;
    let img = image::load_from_memory_with_format(v.data, codec)
        .map_err(|e| format!("{codec:?} data undecodable ({}): {e}", v.format))?;
    let rgb = img.to_rgb8();
    let (width, height) = rgb.dimensions();
    Ok(DecodedColor {
        image: ColorImage {
            width,
            height,
            rgb: rgb.into_raw(),
        },
        lossy: codec == image::ImageFormat::Jpeg,
    })
}

const PNG_MAGIC: &[u8; 8] = b"\x89PNG\r\n\x1a\n";
/// `compressed_depth_image_transport`'s `ConfigHeader`: i32 format, f32 a, f32 b.
const DEPTH_HEADER: usize = 12;

/// A `compressedDepth` `CompressedImage` in metres, NaN = no data (see the module docs).
pub fn depth_from_compressed(
    v: &CompressedImageView,
) -> std::result::Result<(DepthImage, DepthEncoding), String> {
    let source = v.format.split(';').next().unwrap_or("").trim();
    let lower = v.format.to_ascii_lowercase();
    if !lower.contains("compresseddepth") {
        return Err(format!(
            "format \"{}\" is not compressedDepth (depth must be 32FC1, 16UC1 or compressedDepth)",
            v.format
        ));
    }
    if lower.contains("rvl") {
        return Err(format!(
            "format \"{}\": RVL compressedDepth is not supported (republish as png)",
            v.format
        ));
    }
    if v.data.len() < DEPTH_HEADER + PNG_MAGIC.len()
        || &v.data[DEPTH_HEADER..DEPTH_HEADER + 8] != PNG_MAGIC
    {
        return Err(format!(
            "compressedDepth data ({} bytes) is not a 12-byte header followed by a PNG",
            v.data.len()
        ));
    }
    let f32_at =
        |i: usize| f32::from_le_bytes([v.data[i], v.data[i + 1], v.data[i + 2], v.data[i + 3]]);
    let (qa, qb) = (f32_at(4), f32_at(8));
    let img = image::load_from_memory_with_format(&v.data[DEPTH_HEADER..], image::ImageFormat::Png)
        .map_err(|e| format!("compressedDepth PNG undecodable: {e}"))?;
    let (width, height) = (img.width(), img.height());
    let image::DynamicImage::ImageLuma16(q) = img else {
        return Err(format!(
            "compressedDepth PNG is {:?}, expected 16-bit greyscale",
            img.color()
        ));
    };
    let q = q.into_raw();
    let (metres, enc) = match source {
        "16UC1" | "mono16" => (
            q.iter().map(|&mm| mm_to_metres(mm)).collect(),
            DepthEncoding::U16Millimetres,
        ),
        "32FC1" => {
            if !(qa.is_finite() && qb.is_finite() && qa != 0.0) {
                return Err(format!(
                    "compressedDepth quantisation parameters unusable: a = {qa}, b = {qb}"
                ));
            }
            let m = q
                .iter()
                .map(|&x| {
                    let d = qa / (x as f32 - qb);
                    if x == 0 || !d.is_finite() {
                        f32::NAN
                    } else {
                        d
                    }
                })
                .collect();
            (m, DepthEncoding::Float32Metres)
        }
        other => {
            return Err(format!(
                "compressedDepth of unknown source encoding \"{other}\" (accepted: 32FC1, 16UC1, mono16)"
            ));
        }
    };
    Ok((
        DepthImage {
            width,
            height,
            metres,
        },
        enc,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::ros::Header;

    fn view<'a>(enc: &str, w: u32, h: u32, step: u32, be: u8, data: &'a [u8]) -> ImageView<'a> {
        ImageView {
            header: Header::new(0, "x"),
            height: h,
            width: w,
            encoding: enc.into(),
            is_bigendian: be,
            step,
            data,
        }
    }

    #[test]
    fn padded_rows_are_cropped_and_bgr_swapped() {
        // 2×2 bgr8 with step 8 (2 bytes of row padding)
        let data = [1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99];
        let c = color_from_image(&view("bgr8", 2, 2, 8, 0, &data)).unwrap();
        assert_eq!(c.rgb, vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
        let c = color_from_image(&view("rgb8", 2, 2, 8, 0, &data)).unwrap();
        assert_eq!(c.rgb, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
    }

    #[test]
    fn depth_honours_endianness_and_marks_no_data() {
        let mut le = Vec::new();
        let mut be = Vec::new();
        for v in [1.25f32, f32::INFINITY, f32::NAN, -0.5] {
            le.extend_from_slice(&v.to_le_bytes());
            be.extend_from_slice(&v.to_be_bytes());
        }
        for (bytes, flag) in [(&le, 0), (&be, 1)] {
            let (d, enc) = depth_from_image(&view("32FC1", 4, 1, 16, flag, bytes)).unwrap();
            assert_eq!(enc, DepthEncoding::Float32Metres);
            assert_eq!(d.metres[0], 1.25);
            assert!(d.metres[1].is_nan() && d.metres[2].is_nan());
            assert_eq!(d.metres[3], -0.5);
        }
        let mm_be = [0x06, 0xa4, 0x00, 0x00]; // 1700 mm, then no data
        let (d, enc) = depth_from_image(&view("mono16", 2, 1, 4, 1, &mm_be)).unwrap();
        assert_eq!(enc, DepthEncoding::U16Millimetres);
        assert_eq!(d.metres[0], 1.7);
        assert!(d.metres[1].is_nan());
        let mm_le = [0xa4, 0x06];
        let (d, _) = depth_from_image(&view("16UC1", 1, 1, 2, 0, &mm_le)).unwrap();
        assert_eq!(d.metres[0], 1.7);
    }

    #[test]
    fn short_data_bad_step_and_unknown_encodings_are_refused() {
        let data = [0u8; 11];
        let e = color_from_image(&view("rgb8", 2, 2, 6, 0, &data)).unwrap_err();
        assert!(e.contains("shorter than height × step = 2 × 6 = 12"), "{e}");
        let e = color_from_image(&view("rgb8", 2, 1, 5, 0, &data)).unwrap_err();
        assert!(e.contains("step 5 is less than"), "{e}");
        let e = color_from_image(&view("yuv422", 2, 1, 6, 0, &data)).unwrap_err();
        assert!(e.contains("unknown colour encoding \"yuv422\""), "{e}");
        let e = depth_from_image(&view("8UC1", 2, 1, 2, 0, &data)).unwrap_err();
        assert!(e.contains("unknown depth encoding"), "{e}");
        let e =
            color_from_image(&view("rgb8", u32::MAX, u32::MAX, u32::MAX, 0, &data)).unwrap_err();
        assert!(!e.is_empty());
    }

    #[test]
    fn intrinsics_prefer_p_and_refuse_zero_k() {
        let mut ci = CameraInfo {
            width: 1024,
            height: 544,
            k: [556.0, 0.0, 498.0, 0.0, 556.0, 252.0, 0.0, 0.0, 1.0],
            ..CameraInfo::default()
        };
        let k = intrinsics_from(&ci).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (556.0, 556.0, 498.0, 252.0));
        ci.p = [
            550.0, 0.0, 500.0, 0.0, 0.0, 551.0, 250.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let k = intrinsics_from(&ci).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (550.0, 551.0, 500.0, 250.0));
        ci.k = [0.0; 9];
        assert!(intrinsics_from(&ci).unwrap_err().contains("all zero"));
    }

    fn png16(w: u32, h: u32, px: &[u16]) -> Vec<u8> {
        use image::ImageEncoder;
        let mut bytes = Vec::new();
        for v in px {
            bytes.extend_from_slice(&v.to_ne_bytes());
        }
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&bytes, w, h, image::ExtendedColorType::L16)
            .unwrap();
        out
    }

    fn compressed<'a>(format: &str, data: &'a [u8]) -> CompressedImageView<'a> {
        CompressedImageView {
            header: Header::new(0, "x"),
            format: format.into(),
            data,
        }
    }

    #[test]
    fn compressed_depth_16_bit_and_inverse_depth() {
        let png = png16(3, 1, &[1700, 0, 65535]);
        let mut data = vec![0u8; 12];
        data.extend_from_slice(&png);
        let (d, enc) =
            depth_from_compressed(&compressed("16UC1; compressedDepth png", &data)).unwrap();
        assert_eq!(enc, DepthEncoding::U16Millimetres);
        assert_eq!((d.width, d.height), (3, 1));
        assert_eq!(d.metres[0], 1.7);
        assert!(d.metres[1].is_nan());
        assert_eq!(d.metres[2], 65.535);
        // 32FC1: q = a / d + b, so with a = 1000, b = 10, q = 510 is 2 m
        let png = png16(2, 1, &[510, 0]);
        let mut data = vec![0u8; 4];
        data.extend_from_slice(&1000f32.to_le_bytes());
        data.extend_from_slice(&10f32.to_le_bytes());
        data.extend_from_slice(&png);
        let (d, enc) = depth_from_compressed(&compressed("32FC1; compressedDepth", &data)).unwrap();
        assert_eq!(enc, DepthEncoding::Float32Metres);
        assert_eq!(d.metres[0], 2.0);
        assert!(d.metres[1].is_nan());
        let e =
            depth_from_compressed(&compressed("32FC1; compressedDepth rvl", &data)).unwrap_err();
        assert!(e.contains("RVL"), "{e}");
        let e = depth_from_compressed(&compressed("16UC1; compressedDepth", &png)).unwrap_err();
        assert!(e.contains("12-byte header"), "{e}");
    }

    #[test]
    fn compressed_colour_png_is_rgb_and_lossless_unknown_formats_refused() {
        use image::ImageEncoder;
        let rgb = [10u8, 20, 30, 200, 100, 0];
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&rgb, 2, 1, image::ExtendedColorType::Rgb8)
            .unwrap();
        let c = color_from_compressed(&compressed("bgr8; png compressed bgr8", &png)).unwrap();
        assert!(!c.lossy);
        assert_eq!(c.image.rgb, rgb.to_vec());
        let c = color_from_compressed(&compressed("png", &png)).unwrap();
        assert_eq!((c.image.width, c.image.height), (2, 1));
        let e = color_from_compressed(&compressed("bgr8; webp compressed bgr8", &png)).unwrap_err();
        assert!(e.contains("unknown compressed colour format"), "{e}");
        let e = color_from_compressed(&compressed("bgr8; jpeg compressed bgr8", &png)).unwrap_err();
        assert!(e.contains("undecodable"), "{e}");
    }
}
