//! A field's planting pattern: the plant spacing stored with the field (report section 2).

use serde::{Deserialize, Serialize};

/// The plant spacing of a field (report §2: 0.33 m in the row, 0.75 m between rows).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantSpacing {
    /// Distance between plants along a row, metres. Default 0.33 (report §2).
    pub in_row_m: f64,
    /// Distance between rows (ridges), metres. Default 0.75 (report §2).
    pub between_rows_m: f64,
}

impl Default for PlantSpacing {
    fn default() -> Self {
        PlantSpacing {
            in_row_m: 0.33,
            between_rows_m: 0.75,
        }
    }
}

impl PlantSpacing {
    /// Plants per m².
    pub fn plants_per_m2(&self) -> f64 {
        1.0 / (self.in_row_m * self.between_rows_m)
    }
    /// Rejects a spacing that is not a positive length.
    ///
    /// # Errors
    /// [`crate::Error::Calibration`] naming the bad field.
    pub fn validate(&self) -> crate::Result<()> {
        for (name, v) in [
            ("in_row_m", self.in_row_m),
            ("between_rows_m", self.between_rows_m),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 10.0) {
                return Err(crate::Error::Calibration(format!(
                    "plant spacing {name} = {v} m: it must be a length between 0 and 10 m"
                )));
            }
        }
        Ok(())
    }
}
