//! The bag-reading flags every command that opens S21 bags shares.

use clap::{Args, ValueEnum};

use crate::bag::{IntrinsicsSource, ReadOptions, Topics};

/// Where to take the intrinsics from, as a flag value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum IntrinsicsFlag {
    /// The bag's camera_info (a bag without one is an error).
    CameraInfo,
    /// The report's manufacturer values: f = 556 px, ρ = [252, 498] (row, col).
    Report,
}

/// Topic overrides and the intrinsics source; unset flags keep the parameters file's
/// `[topics]` (or the driver defaults).
#[derive(Debug, Clone, Default, Args)]
pub struct BagOptions {
    /// Colour image topic [default: /multisense/left/image_rect_color].
    #[arg(long, value_name = "TOPIC")]
    pub color_topic: Option<String>,
    /// camera_info topic of the colour image [default: /multisense/left/image_rect_color/camera_info].
    #[arg(long, value_name = "TOPIC")]
    pub camera_info_topic: Option<String>,
    /// 32FC1 depth topic [default: /multisense/left/depth].
    #[arg(long, value_name = "TOPIC")]
    pub depth_topic: Option<String>,
    /// 16-bit depth topic [default: /multisense/left/openni_depth].
    #[arg(long, value_name = "TOPIC")]
    pub depth16_topic: Option<String>,
    /// GNSS NavSatFix topic [default: /fix].
    #[arg(long, value_name = "TOPIC")]
    pub gnss_topic: Option<String>,
    /// Where the intrinsics come from [default: camera-info].
    #[arg(long, value_enum, value_name = "SOURCE")]
    pub intrinsics: Option<IntrinsicsFlag>,
}

impl BagOptions {
    /// Read options: `base` (defaults or the parameters file) with these flags on top.
    pub fn read_options(&self, base: Topics) -> ReadOptions {
        let mut topics = base;
        let set = |slot: &mut String, flag: &Option<String>| {
            if let Some(v) = flag {
                *slot = v.clone();
            }
        };
        set(&mut topics.color, &self.color_topic);
        set(&mut topics.camera_info, &self.camera_info_topic);
        set(&mut topics.depth, &self.depth_topic);
        set(&mut topics.depth16, &self.depth16_topic);
        set(&mut topics.gnss, &self.gnss_topic);
        ReadOptions {
            topics,
            intrinsics: match self.intrinsics {
                Some(IntrinsicsFlag::Report) => IntrinsicsSource::Report,
                Some(IntrinsicsFlag::CameraInfo) | None => IntrinsicsSource::CameraInfo,
            },
            ..ReadOptions::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct T {
        #[command(flatten)]
        bag: BagOptions,
    }

    #[test]
    fn flags_override_the_base_topics() {
        let t =
            T::try_parse_from(["t", "--gnss-topic", "/gps/fix", "--intrinsics", "report"]).unwrap();
        let base = Topics {
            color: "/cam/color".into(),
            ..Topics::default()
        };
        let o = t.bag.read_options(base);
        assert_eq!(o.topics.gnss, "/gps/fix");
        assert_eq!(o.topics.color, "/cam/color");
        assert_eq!(o.topics.depth, Topics::default().depth);
        assert_eq!(o.intrinsics, IntrinsicsSource::Report);
        assert!(T::try_parse_from(["t", "--intrinsics", "guess"]).is_err());
    }
}
