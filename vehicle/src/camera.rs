//! The camera: its configuration (the model's input size, the simulated camera's mount) and,
//! with the `camera` feature, V4L2 capture through nokhwa.

use serde::{Deserialize, Serialize};

/// The forward camera: the frame size the model sees and where the camera sits on the car.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Frame width in pixels (the model's input width).
    pub width: usize,
    /// Frame height in pixels (the model's input height).
    pub height: usize,
    /// Height of the camera above the ground, metres (simulator).
    pub mount_height_m: f32,
    /// Downward pitch of the optical axis, degrees (simulator).
    pub pitch_deg: f32,
    /// Horizontal field of view, degrees (simulator).
    pub hfov_deg: f32,
    /// The V4L2 camera index for a real car (`--camera N`); `None` for the simulator.
    pub device: Option<u32>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 64,
            height: 64,
            mount_height_m: 1.6,
            pitch_deg: 12.0,
            hfov_deg: 90.0,
            device: None,
        }
    }
}
