//! The topic names haulm reads and writes, defaulting to the Carnegie Robotics ROS 2
//! driver's names under the `/multisense` namespace (what the robot's S21 publishes).

use serde::{Deserialize, Serialize};

/// Topic names of an S21 bag; each is overridable by flag or the `[topics]` table of a
/// parameters file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Topics {
    /// Left rectified colour, `sensor_msgs/msg/Image`, `bgr8` or `rgb8`.
    pub color: String,
    /// Intrinsics of the colour image, `sensor_msgs/msg/CameraInfo`.
    pub camera_info: String,
    /// Depth registered to the left image, `32FC1` metres.
    pub depth: String,
    /// The 16-bit alternative depth, `mono16`/`16UC1` millimetres.
    pub depth16: String,
    /// The right camera's `CameraInfo`, whose P gives the stereo baseline.
    pub right_camera_info: String,
    /// GNSS fixes, `sensor_msgs/msg/NavSatFix`.
    pub gnss: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            color: "/multisense/left/image_rect_color".into(),
            camera_info: "/multisense/left/image_rect_color/camera_info".into(),
            depth: "/multisense/left/depth".into(),
            depth16: "/multisense/left/openni_depth".into(),
            right_camera_info: "/multisense/right/image_rect/camera_info".into(),
            gnss: "/fix".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_toml_keeps_the_driver_defaults() {
        let t: Topics = toml::from_str("gnss = \"/gps/fix\"").unwrap();
        assert_eq!(t.gnss, "/gps/fix");
        assert_eq!(t.color, Topics::default().color);
        assert!(toml::from_str::<Topics>("colour = \"/x\"").is_err());
    }
}
