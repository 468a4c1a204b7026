//! The font the charts are drawn with, embedded in the binary.
//!
//! plotters' `ab_glyph` backend draws text only with fonts registered at run time, so the
//! charts render the same on a fresh machine with no system fonts (no fontconfig, no
//! freetype). DejaVu Sans comes from the `dejavu` crate; its licence (Bitstream Vera
//! derivative, free to embed and redistribute) is in [`LICENSE`] and is written next to the
//! rendered pages.

use std::sync::OnceLock;

use plotters::style::{FontStyle, register_font};

/// The family name charts ask for; plotters' default family, so captions and labels that
/// do not name one use it too.
pub const FAMILY: &str = "sans-serif";

/// The DejaVu fonts' licence, shipped with every report.
pub const LICENSE: &str = include_str!("fonts/DejaVu-LICENSE.txt");

/// Register DejaVu Sans (regular and bold) once per process.
pub fn ensure_registered() -> crate::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        register_font(FAMILY, FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| "embedded DejaVu Sans regular is not a valid font".to_string())?;
        register_font(FAMILY, FontStyle::Bold, dejavu::sans::bold())
            .map_err(|_| "embedded DejaVu Sans bold is not a valid font".to_string())?;
        Ok(())
    })
    .clone()
    .map_err(crate::Error::Other)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registers_and_licence_is_the_dejavu_one() {
        ensure_registered().expect("font");
        ensure_registered().expect("second call is harmless");
        assert!(LICENSE.contains("Bitstream"));
    }
}
