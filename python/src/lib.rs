//! `l2d_sim._native`: l2d's simulator for Python. [`Sim`] is one `SimVehicle` (the same
//! `ActionLimiter` and 100 Hz speed PID in front of the same world as `l2d run`), [`SimBatch`]
//! steps N of them on rayon's threads with the interpreter released. The gymnasium
//! environments in `l2d_sim/` are thin wrappers around these two.
//!
//! Roads follow l2d's seeds: a run seed picks the test route and the training roads exactly
//! as `l2d run --seed N` does ([`Routes`]), so the same seed gives the same frames as `l2d
//! sim render --seed N`.

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use l2d_vehicle::{Action, EpisodeEnd, EpisodeKind, GroundTruth, Observation, Step, Vehicle};
use numpy::ndarray::{Array1, Array2, Array3, Array4};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArray4, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The config sections an environment takes: l2d's `sim`, `camera` and `control`, with
/// l2d's defaults and its key checking (`deny_unknown_fields` on every struct).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct EnvConfig {
    sim: SimConfig,
    camera: CameraConfig,
    control: ControlConfig,
}

/// Which roads `reset` drives: a new training road per episode, or the test route.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Route {
    Train,
    Test,
}

impl Route {
    fn parse(s: &str) -> PyResult<Route> {
        match s {
            "train" => Ok(Route::Train),
            "test" => Ok(Route::Test),
            _ => Err(PyValueError::new_err(format!(
                "route '{s}': expected 'train' (a new training road each episode) or 'test' (the test route)"
            ))),
        }
    }
}

/// The defaults, with `base` (an l2d config, any subset of keys; its other sections are
/// ignored) over them and then every `(dotted key, JSON value)` of `sets`. Errors name the
/// key.
fn compose(base: Option<&str>, sets: &[(String, String)]) -> Result<EnvConfig, String> {
    let mut start = EnvConfig::default();
    if let Some(text) = base {
        let mut overlay: Value =
            serde_json::from_str(text).map_err(|e| format!("config: not JSON: {e}"))?;
        if let Value::Object(map) = &mut overlay {
            map.retain(|k, _| matches!(k.as_str(), "sim" | "camera" | "control"));
        }
        // Every struct is `serde(default)`: the keys it lacks keep their defaults.
        start = from_value(overlay).map_err(|e| format!("config: {e}"))?;
    }
    let mut value = serde_json::to_value(start).map_err(|e| e.to_string())?;
    for (key, raw) in sets {
        let mut node = &mut value;
        for part in key.split('.') {
            node = match node {
                Value::Object(map) => map.get_mut(part),
                _ => None,
            }
            .ok_or_else(|| format!("unknown key `{key}`"))?;
        }
        *node = serde_json::from_str(raw).map_err(|e| format!("key `{key}`: not JSON: {e}"))?;
    }
    let cfg = from_value(value)?;
    check_ranges(&cfg)?;
    Ok(cfg)
}

fn from_value(value: Value) -> Result<EnvConfig, String> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        format!("key `{path}`: {}", e.into_inner())
    })
}

/// The few ranges the environment itself depends on (the observation and action spaces,
/// the clock). l2d's full per-key range tables (issue 25) replace this once they land.
fn check_ranges(cfg: &EnvConfig) -> Result<(), String> {
    let c = &cfg.camera;
    for (key, v) in [("camera.width", c.width), ("camera.height", c.height)] {
        if !(1..=4096).contains(&v) {
            return Err(format!(
                "key `{key}`: {v} is out of range (1 to 4096 pixels)"
            ));
        }
    }
    let k = &cfg.control;
    for (key, v) in [
        ("control.rate_hz", k.rate_hz),
        ("control.policy_step_s", k.policy_step_s),
        ("control.max_setpoint_kmh", k.max_setpoint_kmh),
        ("sim.time_limit_s", cfg.sim.time_limit_s),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(format!(
                "key `{key}`: {v} is out of range (a positive number)"
            ));
        }
    }
    Ok(())
}

/// One simulator and the episode bookkeeping of `reset`.
struct Core {
    cfg: EnvConfig,
    route: Route,
    vehicle: Option<SimVehicle>,
    run_seed: u64,
    /// The training episode the next `reset` drives.
    next_episode: u64,
    /// The episode being driven.
    kind: Option<EpisodeKind>,
    ended: Option<EpisodeEnd>,
}

/// What a step gives back, before it becomes Python objects.
struct StepOut {
    obs: Observation,
    reward: f32,
    end: Option<EpisodeEnd>,
    applied: Action,
    truth: GroundTruth,
}

impl Core {
    fn new(cfg: EnvConfig, route: Route) -> Core {
        Core {
            cfg,
            route,
            vehicle: None,
            run_seed: 0,
            next_episode: 0,
            kind: None,
            ended: None,
        }
    }

    /// Start an episode: a new run seed (the roads of `l2d run --seed N`) when given, the
    /// training road `episode` (default: the next one) or the test route from `start_m`.
    fn reset(
        &mut self,
        run_seed: Option<u64>,
        episode: Option<u64>,
        start_m: Option<f32>,
    ) -> Result<(Observation, GroundTruth), String> {
        if let Some(seed) = run_seed {
            let c = &self.cfg;
            self.vehicle = Some(SimVehicle::new(&c.sim, &c.camera, &c.control, seed));
            self.run_seed = seed;
            self.next_episode = 0;
        }
        let Some(vehicle) = self.vehicle.as_mut() else {
            return Err("reset: the first reset needs a seed".into());
        };
        let kind = match self.route {
            Route::Train => {
                let e = episode.unwrap_or(self.next_episode);
                self.next_episode = e + 1;
                EpisodeKind::Train { episode: e }
            }
            Route::Test => {
                let s = start_m.unwrap_or(0.0);
                if !(s.is_finite() && s >= 0.0) {
                    return Err(format!("reset: start_m {s} is not a distance from 0"));
                }
                EpisodeKind::Test { start_m: s }
            }
        };
        let obs = vehicle.wait_for_reset(kind).map_err(|e| format!("{e:#}"))?;
        let truth = vehicle.world().expect("a world after reset").truth();
        self.kind = Some(kind);
        self.ended = None;
        Ok((obs, truth))
    }

    fn step(&mut self, action: Action) -> Result<StepOut, String> {
        let Some(vehicle) = self.vehicle.as_mut() else {
            return Err("step before the first reset".into());
        };
        if let Some(end) = self.ended {
            return Err(format!(
                "step after the episode ended ({}): call reset() first",
                end.label()
            ));
        }
        let Step {
            obs,
            reward_m,
            end,
            applied,
            truth,
            ..
        } = vehicle.step(action).map_err(|e| format!("{e:#}"))?;
        self.ended = end;
        Ok(StepOut {
            obs,
            reward: reward_m,
            end,
            applied,
            truth: truth.unwrap_or_default(),
        })
    }

    /// The current road's seed and weather name.
    fn road(&self) -> (u64, String) {
        match self.vehicle.as_ref().and_then(|v| v.world()) {
            Some(w) => (w.road().seed(), w.weather().name().to_string()),
            None => (0, String::new()),
        }
    }

    fn frame_shape(&self) -> (usize, usize) {
        (self.cfg.camera.height, self.cfg.camera.width)
    }
}

/// `terminated` (a disengagement: the safety driver, the speed limit or an invalid action)
/// and `truncated` (the time limit or the route's end) of an episode's end.
fn flags(end: Option<EpisodeEnd>) -> (bool, bool) {
    match end {
        None => (false, false),
        Some(e) if e.is_disengagement() => (true, false),
        Some(_) => (false, true),
    }
}

fn image<'py>(
    py: Python<'py>,
    obs: Observation,
    (h, w): (usize, usize),
) -> Bound<'py, PyArray3<u8>> {
    Array3::from_shape_vec((h, w, 3), obs.image.data)
        .expect("the frame has the camera's size")
        .into_pyarray(py)
}

fn truth_dict<'py>(py: Python<'py>, t: &GroundTruth) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("lateral_offset_m", t.lateral_offset_m)?;
    d.set_item("heading_error_rad", t.heading_error_rad)?;
    d.set_item("progress_m", t.progress_m)?;
    Ok(d)
}

fn err(e: String) -> PyErr {
    PyRuntimeError::new_err(e)
}

/// The config's defaults as JSON: `{"sim": {...}, "camera": {...}, "control": {...}}`.
#[pyfunction]
fn default_config() -> String {
    serde_json::to_string(&EnvConfig::default()).expect("the config serialises")
}

/// Check and compose a config: `base` an l2d config as JSON (or None), `sets` a list of
/// `(dotted key, JSON value)`. Returns the effective config as JSON; a bad key or value
/// raises `ValueError` naming it.
#[pyfunction]
#[pyo3(signature = (base, sets))]
fn compose_config(base: Option<&str>, sets: Vec<(String, String)>) -> PyResult<String> {
    let cfg = compose(base, &sets).map_err(PyValueError::new_err)?;
    Ok(serde_json::to_string(&cfg).expect("the config serialises"))
}

/// `reset`'s result: image, speed km/h, steering, info.
type ResetTuple<'py> = (Bound<'py, PyArray3<u8>>, f32, f32, Bound<'py, PyDict>);
/// `step`'s result: image, speed km/h, steering, reward, terminated, truncated, info.
type StepTuple<'py> = (
    Bound<'py, PyArray3<u8>>,
    f32,
    f32,
    f32,
    bool,
    bool,
    Bound<'py, PyDict>,
);

/// One simulated car (`SimVehicle`) from a config (JSON as `compose_config` returns it) and
/// a route (`"train"` or `"test"`).
#[pyclass(module = "l2d_sim._native")]
struct Sim {
    core: Core,
}

#[pymethods]
impl Sim {
    #[new]
    fn new(config: &str, route: &str) -> PyResult<Sim> {
        let cfg = compose(Some(config), &[]).map_err(PyValueError::new_err)?;
        Ok(Sim {
            core: Core::new(cfg, Route::parse(route)?),
        })
    }

    /// Start an episode; returns `(image, speed_kmh, steering, info)`.
    #[pyo3(signature = (run_seed=None, episode=None, start_m=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        run_seed: Option<u64>,
        episode: Option<u64>,
        start_m: Option<f32>,
    ) -> PyResult<ResetTuple<'py>> {
        let core = &mut self.core;
        let (obs, truth) = py
            .detach(|| core.reset(run_seed, episode, start_m))
            .map_err(PyValueError::new_err)?;
        let info = self.info(py, &truth)?;
        let (speed, steering) = (obs.speed_kmh, obs.steering);
        Ok((
            image(py, obs, self.core.frame_shape()),
            speed,
            steering,
            info,
        ))
    }

    /// One 100 ms policy step; returns `(image, speed_kmh, steering, reward_m, terminated,
    /// truncated, info)`. A NaN or infinite action ends the episode (`invalid_action`), as
    /// in l2d's runs; out-of-range numbers are clamped (`info["applied"]`).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        steering: f32,
        speed_setpoint_kmh: f32,
    ) -> PyResult<StepTuple<'py>> {
        let core = &mut self.core;
        let action = Action {
            steering,
            speed_setpoint_kmh,
        };
        let out = py.detach(|| core.step(action)).map_err(err)?;
        let info = self.info(py, &out.truth)?;
        info.set_item("end", out.end.map(|e| e.label()))?;
        info.set_item(
            "disengagement",
            out.end.is_some_and(|e| e.is_disengagement()),
        )?;
        info.set_item(
            "applied",
            (out.applied.steering, out.applied.speed_setpoint_kmh),
        )?;
        let (term, trunc) = flags(out.end);
        let (speed, st) = (out.obs.speed_kmh, out.obs.steering);
        let img = image(py, out.obs, self.core.frame_shape());
        Ok((img, speed, st, out.reward, term, trunc, info))
    }

    /// The effective config as JSON.
    fn config(&self) -> String {
        serde_json::to_string(&self.core.cfg).expect("the config serialises")
    }
}

impl Sim {
    fn info<'py>(&self, py: Python<'py>, truth: &GroundTruth) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.core;
        let d = PyDict::new(py);
        let (road_seed, weather) = c.road();
        d.set_item("run_seed", c.run_seed)?;
        match c.kind {
            Some(EpisodeKind::Train { episode }) => {
                d.set_item("route", "train")?;
                d.set_item("train_episode", episode)?;
            }
            Some(EpisodeKind::Test { start_m }) => {
                d.set_item("route", "test")?;
                d.set_item("start_m", start_m)?;
            }
            None => {}
        }
        d.set_item("road_seed", road_seed)?;
        d.set_item("weather", weather)?;
        d.set_item("truth", truth_dict(py, truth)?)?;
        Ok(d)
    }
}

/// N simulated cars stepped together (the vector environment's engine). Each sub-car keeps
/// its own run seed and episode counter; `step` resets the cars whose episode ended at the
/// previous step (gymnasium's next-step autoreset) and steps the others, all on rayon's
/// threads with the interpreter released.
#[pyclass(module = "l2d_sim._native")]
struct SimBatch {
    cores: Vec<Core>,
    /// Whether each car's episode ended at the previous step (reset at the next).
    pending: Vec<bool>,
}

/// What one car of the batch did in a step.
enum Outcome {
    /// Its episode had ended: it was reset (the first frame of the next episode).
    Reset(Observation, GroundTruth),
    /// It drove one step.
    Stepped(StepOut),
}

/// The batch's per-step arrays, filled without the interpreter.
struct BatchOut {
    images: Vec<u8>,
    speed: Vec<f32>,
    steering: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    ends: Vec<Option<String>>,
    truth: Vec<[f32; 3]>,
    applied: Vec<[f32; 2]>,
    reset: Vec<bool>,
}

type BatchArrays<'py> = (
    Bound<'py, PyArray4<u8>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyDict>,
);

#[pymethods]
impl SimBatch {
    #[new]
    fn new(config: &str, route: &str, num: usize) -> PyResult<SimBatch> {
        if num == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let cfg = compose(Some(config), &[]).map_err(PyValueError::new_err)?;
        let route = Route::parse(route)?;
        Ok(SimBatch {
            cores: (0..num).map(|_| Core::new(cfg.clone(), route)).collect(),
            pending: vec![false; num],
        })
    }

    /// Reset every car, car `i` to run seed `seeds[i]` (None: keep its seed, next road).
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Vec<Option<u64>>,
    ) -> PyResult<BatchArrays<'py>> {
        if seeds.len() != self.cores.len() {
            return Err(PyValueError::new_err(format!(
                "reset: {} seeds for {} environments",
                seeds.len(),
                self.cores.len()
            )));
        }
        let cores = &mut self.cores;
        let n = cores.len();
        let out: Result<Vec<(Observation, GroundTruth)>, String> = py.detach(|| {
            cores
                .par_iter_mut()
                .zip(seeds)
                .map(|(c, s)| c.reset(s, None, None))
                .collect()
        });
        let out = out.map_err(PyValueError::new_err)?;
        self.pending = vec![false; n];
        let mut b = BatchOut::with_capacity(n, self.frame_len());
        for (obs, truth) in out {
            b.push(obs, 0.0, None, Action::default(), truth, true);
        }
        self.arrays(py, b)
    }

    /// Step every car with `actions` (N × 2: steering, set-point km/h).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<BatchArrays<'py>> {
        let a = actions.as_array();
        let n = self.cores.len();
        if a.shape() != [n, 2] {
            return Err(PyValueError::new_err(format!(
                "actions must have shape ({n}, 2) (steering, set-point km/h), got {:?}",
                a.shape()
            )));
        }
        let acts: Vec<Action> = a
            .rows()
            .into_iter()
            .map(|r| Action {
                steering: r[0],
                speed_setpoint_kmh: r[1],
            })
            .collect();
        let (cores, pending) = (&mut self.cores, &self.pending);
        let out: Result<Vec<Outcome>, String> = py.detach(|| {
            cores
                .par_iter_mut()
                .zip(acts)
                .zip(pending.par_iter())
                .map(|((c, act), &reset)| {
                    if reset {
                        let (obs, truth) = c.reset(None, None, None)?;
                        Ok(Outcome::Reset(obs, truth))
                    } else {
                        c.step(act).map(Outcome::Stepped)
                    }
                })
                .collect()
        });
        let out = out.map_err(err)?;
        let mut b = BatchOut::with_capacity(n, self.frame_len());
        for (i, o) in out.into_iter().enumerate() {
            match o {
                Outcome::Reset(obs, truth) => {
                    b.push(obs, 0.0, None, Action::default(), truth, true)
                }
                Outcome::Stepped(s) => b.push(s.obs, s.reward, s.end, s.applied, s.truth, false),
            }
            self.pending[i] = b.ends[i].is_some();
        }
        self.arrays(py, b)
    }

    /// The effective config as JSON.
    fn config(&self) -> String {
        serde_json::to_string(&self.cores[0].cfg).expect("the config serialises")
    }
}

impl SimBatch {
    fn frame_len(&self) -> usize {
        let (h, w) = self.cores[0].frame_shape();
        h * w * 3
    }

    fn arrays<'py>(&self, py: Python<'py>, b: BatchOut) -> PyResult<BatchArrays<'py>> {
        let n = self.cores.len();
        let (h, w) = self.cores[0].frame_shape();
        let images = Array4::from_shape_vec((n, h, w, 3), b.images)
            .expect("N frames of the camera's size")
            .into_pyarray(py);
        let info = PyDict::new(py);
        let truth = Array2::from_shape_vec((n, 3), b.truth.concat()).expect("N × 3");
        let col = |k: usize| truth.column(k).to_owned().into_pyarray(py);
        info.set_item("lateral_offset_m", col(0))?;
        info.set_item("heading_error_rad", col(1))?;
        info.set_item("progress_m", col(2))?;
        let applied: Bound<'py, PyArray2<f32>> = Array2::from_shape_vec((n, 2), b.applied.concat())
            .expect("N × 2")
            .into_pyarray(py);
        info.set_item("applied", applied)?;
        info.set_item("end", b.ends)?;
        info.set_item("reset", Array1::from(b.reset).into_pyarray(py))?;
        info.set_item(
            "road_seed",
            Array1::from_iter(self.cores.iter().map(|c| c.road().0)).into_pyarray(py),
        )?;
        Ok((
            images,
            Array1::from(b.speed).into_pyarray(py),
            Array1::from(b.steering).into_pyarray(py),
            Array1::from(b.reward).into_pyarray(py),
            Array1::from(b.terminated).into_pyarray(py),
            Array1::from(b.truncated).into_pyarray(py),
            info,
        ))
    }
}

impl BatchOut {
    fn with_capacity(n: usize, frame: usize) -> BatchOut {
        BatchOut {
            images: Vec::with_capacity(n * frame),
            speed: Vec::with_capacity(n),
            steering: Vec::with_capacity(n),
            reward: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            ends: Vec::with_capacity(n),
            truth: Vec::with_capacity(n),
            applied: Vec::with_capacity(n),
            reset: Vec::with_capacity(n),
        }
    }

    fn push(
        &mut self,
        obs: Observation,
        reward: f32,
        end: Option<EpisodeEnd>,
        applied: Action,
        truth: GroundTruth,
        reset: bool,
    ) {
        let (term, trunc) = flags(end);
        self.images.extend_from_slice(&obs.image.data);
        self.speed.push(obs.speed_kmh);
        self.steering.push(obs.steering);
        self.reward.push(reward);
        self.terminated.push(term);
        self.truncated.push(trunc);
        self.ends.push(end.map(|e| e.label()));
        self.truth.push([
            truth.lateral_offset_m,
            truth.heading_error_rad,
            truth.progress_m,
        ]);
        self.applied
            .push([applied.steering, applied.speed_setpoint_kmh]);
        self.reset.push(reset);
    }
}

/// The native module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add_function(wrap_pyfunction!(compose_config, m)?)?;
    m.add_class::<Sim>()?;
    m.add_class::<SimBatch>()?;
    Ok(())
}
