//! The one configuration of a run: every setting of every crate, composed from the sections
//! each crate owns. `l2d config` prints the defaults; `--config FILE` loads a file (any subset
//! of keys); `--set section.key=value` overrides one value. Unknown keys and wrong types are
//! one-line errors naming the key.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use l2d_agent::LearnerConfig;
use l2d_agent::vae::VaeConfig;
use l2d_agent::workflow::AgentConfig;
use l2d_vehicle::{camera::CameraConfig, can::CanConfig, control::ControlConfig, sim::SimConfig};
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// A bad config file or `--set`: a one-line message naming the file or key.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

/// Which vehicle drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum VehicleKind {
    /// The built-in procedural simulator.
    Sim,
    /// A drive-by-wire car over CAN (or `can.interface = "sim"`: a simulated ECU on an
    /// in-process bus).
    Can,
}

/// The vehicle section: which vehicle to drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleConfig {
    /// `sim` or `can`.
    pub kind: VehicleKind,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            kind: VehicleKind::Sim,
        }
    }
}

/// The run folder and pacing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Folder holding one folder per run, when `--run-dir` is not given.
    pub recordings: String,
    /// Simulated time per wall-clock second: 1 is real time, 0 as fast as possible.
    /// `None` picks the default of the mode: real time in the console, as fast as possible
    /// headless.
    pub realtime: Option<f32>,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            recordings: "recordings".into(),
            realtime: None,
        }
    }
}

/// Every setting of a run.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// The run's seed: network initialisation, exploration noise, and (unless set in `sim`)
    /// the training roads and the test route.
    pub seed: u64,
    /// Run folder and pacing.
    pub run: RunConfig,
    /// Which vehicle.
    pub vehicle: VehicleConfig,
    /// The camera: the model's input size and the simulated camera's mount.
    pub camera: CameraConfig,
    /// The simulator.
    pub sim: SimConfig,
    /// The controller and safety limits.
    pub control: ControlConfig,
    /// The CAN car.
    pub can: CanConfig,
    /// The task workflow and the policy.
    pub agent: AgentConfig,
    /// The learner: DDPG, replay, exploration noise, the networks.
    pub learner: LearnerConfig,
    /// The VAE state (`agent.state = "vae"`) and its latent DDPG's overrides of `learner`.
    pub vae: VaeConfig,
    /// `l2d eval`: the learners' episode cap and test interval.
    pub eval: crate::eval::EvalConfig,
}

impl Config {
    /// The defaults, with `file` loaded over them and then every `key=value` of `sets`
    /// applied. Every failure is a [`ConfigError`] naming the file or key.
    pub fn load(file: Option<&Path>, sets: &[String]) -> Result<Config, ConfigError> {
        Self::load_inner(file, sets).map_err(|e| ConfigError(format!("{e:#}")))
    }

    fn load_inner(file: Option<&Path>, sets: &[String]) -> Result<Config> {
        let mut value = serde_json::to_value(Config::default())?;
        if let Some(path) = file {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config file {}", path.display()))?;
            let overlay: Value = serde_json::from_str(&text)
                .map_err(|e| anyhow!("config file {}: {e}", path.display()))?;
            // Check the file alone against the schema so an error names the file's key.
            Self::from_value(overlay.clone())
                .map_err(|e| anyhow!("config file {}: {e}", path.display()))?;
            merge(&mut value, overlay);
        }
        for set in sets {
            apply_set(&mut value, set)?;
        }
        Self::from_value(value)
    }

    fn from_value(value: Value) -> Result<Config> {
        serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner().to_string();
            anyhow!("key `{path}`: {inner}")
        })
    }

    /// The config as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("the config serialises")
    }
}

/// Merge `overlay` into `base`: objects key by key, anything else replaced.
fn merge(base: &mut Value, overlay: Value) {
    match (base, overlay) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                merge(b.entry(k).or_insert(Value::Null), v);
            }
        }
        (b, o) => *b = o,
    }
}

/// Apply one `section.key=value` override. The key must exist in the config; the value is
/// read as JSON (number, bool, null, quoted string, array) or else taken as a plain string.
fn apply_set(root: &mut Value, set: &str) -> Result<()> {
    let Some((key, raw)) = set.split_once('=') else {
        bail!("--set {set}: expected section.key=value");
    };
    let key = key.trim();
    let mut node = &mut *root;
    for part in key.split('.') {
        node = match node {
            Value::Object(map) => map.get_mut(part),
            _ => None,
        }
        .ok_or_else(|| anyhow!("--set {set}: unknown key `{key}` (see `l2d config`)"))?;
    }
    let value = serde_json::from_str(raw).unwrap_or_else(|_| Value::String(raw.to_string()));
    *node = value;
    let check = serde_json::to_value(&*root)?;
    Config::from_value(check).map_err(|e| anyhow!("--set {set}: {e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_overrides_one_value_and_keeps_the_rest() {
        let c = Config::load(None, &["sim.time_limit_s=12.5".into(), "seed=7".into()]).unwrap();
        assert_eq!(c.sim.time_limit_s, 12.5);
        assert_eq!(c.seed, 7);
        assert_eq!(c.camera, CameraConfig::default());
    }

    #[test]
    fn set_fills_optional_values_and_strings() {
        let c = Config::load(
            None,
            &[
                "sim.test_route_seed=42".into(),
                "can.interface=vcan3".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.sim.test_route_seed, Some(42));
        assert_eq!(c.can.interface, "vcan3");
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_key() {
        let e = Config::load(None, &["sim.nope=1".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown key `sim.nope`"), "{e}");
        let e = Config::load(None, &["sim.time_limit_s=fast".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("sim.time_limit_s"), "{e}");
        assert!(e.contains("invalid type"), "{e}");
        let e = Config::load(None, &["seed".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected section.key=value"), "{e}");
    }

    #[test]
    fn a_config_file_loads_over_the_defaults() {
        let dir = std::env::temp_dir().join(format!("l2d-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.json");
        std::fs::write(&good, r#"{"seed": 3, "sim": {"time_limit_s": 9}}"#).unwrap();
        let c = Config::load(Some(&good), &["seed=4".into()]).unwrap();
        assert_eq!((c.seed, c.sim.time_limit_s), (4, 9.0));
        assert_eq!(
            c.sim.test_route_length_m,
            SimConfig::default().test_route_length_m
        );

        let bad = dir.join("bad.json");
        std::fs::write(&bad, r#"{"sim": {"time_limit": 9}}"#).unwrap();
        let e = Config::load(Some(&bad), &[]).unwrap_err().to_string();
        assert!(e.contains("bad.json") && e.contains("time_limit"), "{e}");
        std::fs::write(&bad, r#"{"camera": {"width": "wide"}}"#).unwrap();
        let e = Config::load(Some(&bad), &[]).unwrap_err().to_string();
        assert!(e.contains("camera.width"), "{e}");
        std::fs::write(&bad, "{ truncated").unwrap();
        let e = Config::load(Some(&bad), &[]).unwrap_err().to_string();
        assert!(e.contains("bad.json"), "{e}");
        let e = Config::load(Some(&dir.join("missing.json")), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.json"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_printed_defaults_load_back_identically() {
        let c = Config::default();
        let back: Config = serde_json::from_str(&c.to_json()).unwrap();
        assert_eq!(back, c);
    }
}
