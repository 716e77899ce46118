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
    /// Height of the camera above the ground, metres (simulator; on the Twizy's 1.45 m roof).
    pub mount_height_m: f32,
    /// Downward pitch of the optical axis, degrees (simulator). With the default field of view
    /// the horizon sits about a quarter down a square frame and the lane fills the rest.
    pub pitch_deg: f32,
    /// Horizontal field of view, degrees (simulator); the vertical one follows from the frame's
    /// aspect ratio (square pixels).
    pub hfov_deg: f32,
    /// The V4L2 camera index for a real car (`--camera N`); `None` for the simulator.
    pub device: Option<u32>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 64,
            height: 64,
            mount_height_m: 1.5,
            pitch_deg: 18.0,
            hfov_deg: 80.0,
            device: None,
        }
    }
}
