//! The drive-by-wire car over CAN: the DBC-defined protocol, its strict codec, the socketcan
//! transport, the in-process bus with a simulated ECU, and the candump log.

use serde::{Deserialize, Serialize};

/// Settings of the CAN car.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanConfig {
    /// The CAN interface (`can0`), or `sim` for the in-process bus with a simulated ECU.
    pub interface: String,
    /// Write every frame sent and received to this candump log file.
    pub log: Option<String>,
}

impl Default for CanConfig {
    fn default() -> Self {
        Self {
            interface: "can0".into(),
            log: None,
        }
    }
}
