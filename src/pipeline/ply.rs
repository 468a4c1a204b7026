//! Binary PLY (little endian) for `--dump`: the intermediate clouds with colour and scalar
//! fields, readable by CloudCompare, Open3D, `plyfile`, MeshLab.
//!
//! Built column by column ([`Ply::f64`], [`Ply::u8`], …) and interleaved on [`Ply::encode`];
//! the header names each property, so readers see e.g. `dz`, `dexgr`, `cluster` as scalar
//! fields.

use super::cloud::Cloud;
use super::segment::Segmentation;
use super::subtract::ChangeCloud;
use crate::{Error, Result};

#[derive(Debug, Clone)]
enum Column {
    F64(Vec<f64>),
    F32(Vec<f32>),
    U8(Vec<u8>),
    I32(Vec<i32>),
}

impl Column {
    fn len(&self) -> usize {
        match self {
            Column::F64(v) => v.len(),
            Column::F32(v) => v.len(),
            Column::U8(v) => v.len(),
            Column::I32(v) => v.len(),
        }
    }
    fn ty(&self) -> &'static str {
        match self {
            Column::F64(_) => "double",
            Column::F32(_) => "float",
            Column::U8(_) => "uchar",
            Column::I32(_) => "int",
        }
    }
    fn put(&self, i: usize, out: &mut Vec<u8>) {
        match self {
            Column::F64(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Column::F32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Column::U8(v) => out.push(v[i]),
            Column::I32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
        }
    }
}

/// A point set with named per-vertex properties.
#[derive(Debug, Clone, Default)]
pub struct Ply {
    columns: Vec<(String, Column)>,
    comments: Vec<String>,
}

impl Ply {
    /// An empty PLY.
    pub fn new() -> Self {
        Ply::default()
    }
    /// Add a comment line to the header.
    pub fn comment(mut self, c: impl Into<String>) -> Self {
        self.comments.push(c.into().replace('\n', " "));
        self
    }
    /// A `double` property.
    pub fn f64(mut self, name: &str, v: impl IntoIterator<Item = f64>) -> Self {
        self.columns
            .push((name.into(), Column::F64(v.into_iter().collect())));
        self
    }
    /// A `float` property.
    pub fn f32(mut self, name: &str, v: impl IntoIterator<Item = f32>) -> Self {
        self.columns
            .push((name.into(), Column::F32(v.into_iter().collect())));
        self
    }
    /// A `uchar` property.
    pub fn u8(mut self, name: &str, v: impl IntoIterator<Item = u8>) -> Self {
        self.columns
            .push((name.into(), Column::U8(v.into_iter().collect())));
        self
    }
    /// An `int` property.
    pub fn i32(mut self, name: &str, v: impl IntoIterator<Item = i32>) -> Self {
        self.columns
            .push((name.into(), Column::I32(v.into_iter().collect())));
        self
    }

    /// The file's bytes; every property must have the same length.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let n = self.columns.first().map_or(0, |c| c.1.len());
        if let Some((name, _)) = self.columns.iter().find(|c| c.1.len() != n) {
            return Err(Error::Other(format!(
                "ply: property {name} has a different length"
            )));
        }
        let mut h = String::from("ply\nformat binary_little_endian 1.0\n");
        for c in &self.comments {
            h.push_str(&format!("comment {c}\n"));
        }
        h.push_str(&format!("element vertex {n}\n"));
        for (name, c) in &self.columns {
            h.push_str(&format!("property {} {name}\n", c.ty()));
        }
        h.push_str("end_header\n");
        let stride: usize = self
            .columns
            .iter()
            .map(|c| match c.1 {
                Column::F64(_) => 8,
                Column::F32(_) | Column::I32(_) => 4,
                Column::U8(_) => 1,
            })
            .sum();
        let mut out = Vec::with_capacity(h.len() + n * stride);
        out.extend_from_slice(h.as_bytes());
        for i in 0..n {
            for (_, c) in &self.columns {
                c.put(i, &mut out);
            }
        }
        Ok(out)
    }
}

/// A coloured cloud: x, y, z, red, green, blue, exgr.
pub fn cloud_ply(c: &Cloud) -> Ply {
    Ply::new()
        .f64("x", c.xyz.iter().map(|p| p[0]))
        .f64("y", c.xyz.iter().map(|p| p[1]))
        .f64("z", c.xyz.iter().map(|p| p[2]))
        .u8("red", c.rgb.iter().map(|p| p[0]))
        .u8("green", c.rgb.iter().map(|p| p[1]))
        .u8("blue", c.rgb.iter().map(|p| p[2]))
        .f32("exgr", c.exgr.iter().copied())
}

/// The change cloud at `indices`: x, y, z = Δz, dz, dexgr (and cluster id, −1 = none, when
/// a segmentation is given).
pub fn change_ply(c: &ChangeCloud, indices: &[usize], seg: Option<&Segmentation>) -> Ply {
    let p = Ply::new()
        .f64("x", indices.iter().map(|&i| c.xy[i][0]))
        .f64("y", indices.iter().map(|&i| c.xy[i][1]))
        .f64("z", indices.iter().map(|&i| c.dz[i]))
        .f64("dz", indices.iter().map(|&i| c.dz[i]))
        .f64("dexgr", indices.iter().map(|&i| c.dexgr[i]));
    match seg {
        Some(s) => p.i32(
            "cluster",
            indices.iter().map(|&i| {
                let l = s.cluster_of[i];
                if l == u32::MAX { -1 } else { l as i32 }
            }),
        ),
        None => p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_layout() {
        let bytes = Ply::new()
            .comment("haulm test")
            .f64("x", [1.0, 2.0])
            .u8("red", [7, 8])
            .f32("s", [0.5, -0.5])
            .encode()
            .unwrap();
        let text = String::from_utf8_lossy(&bytes);
        let end = text.find("end_header\n").unwrap() + "end_header\n".len();
        assert!(text.starts_with("ply\nformat binary_little_endian 1.0\ncomment haulm test\n"));
        assert!(text[..end].contains(
            "element vertex 2\nproperty double x\nproperty uchar red\nproperty float s\n"
        ));
        let body = &bytes[end..];
        assert_eq!(body.len(), 2 * 13);
        assert_eq!(f64::from_le_bytes(body[13..21].try_into().unwrap()), 2.0);
        assert_eq!(body[21], 8);
        assert_eq!(f32::from_le_bytes(body[22..26].try_into().unwrap()), -0.5);
        assert!(Ply::new().f64("x", [1.0]).u8("r", []).encode().is_err());
    }
}
