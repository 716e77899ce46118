//! The camera: its configuration (the model's input size, the simulated camera's mount),
//! timestamped frames ([`Frame`]) from a [`FrameSource`] for the controller's staleness
//! check, the latest-frame slot a producer publishes into ([`FrameSlot`]), the conversion to
//! the model's input size ([`resize_rgb`]) and, with the `camera` feature, V4L2 capture
//! through nokhwa ([`open`]).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::Image;
use crate::clock::SharedClock;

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
    /// the horizon sits about a third of the way down a square frame and the lane fills the rest.
    pub pitch_deg: f32,
    /// Horizontal field of view, degrees (simulator); the vertical one follows from the frame's
    /// aspect ratio (square pixels).
    pub hfov_deg: f32,
    /// The V4L2 camera index for a real car (`--camera N`, `/dev/videoN`); `None` for the
    /// simulator.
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

/// One camera frame at the model's input size.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The image, RGB8.
    pub image: Image,
    /// When it was captured, on the vehicle's clock.
    pub time: Duration,
    /// Its number since the camera started (1 for the first).
    pub seq: u64,
}

/// Where the newest camera frame can be read.
pub trait FrameSource: Send + Sync {
    /// The newest frame, if any arrived yet.
    fn latest(&self) -> Option<Arc<Frame>>;
    /// A short description: `camera 0 (/dev/video0)`, `simulated camera`.
    fn describe(&self) -> String;
}

/// The newest frame, published by a producer (a capture thread, the simulated ECU) and read
/// by the controller.
#[derive(Debug)]
pub struct FrameSlot {
    name: String,
    inner: Mutex<(Option<Arc<Frame>>, u64)>,
}

impl FrameSlot {
    /// An empty slot described as `name`.
    pub fn new(name: impl Into<String>) -> FrameSlot {
        FrameSlot {
            name: name.into(),
            inner: Mutex::new((None, 0)),
        }
    }

    /// Publish a new frame captured at `time`.
    pub fn publish(&self, image: Image, time: Duration) {
        let mut g = self.inner.lock().expect("frame slot lock");
        g.1 += 1;
        g.0 = Some(Arc::new(Frame {
            image,
            time,
            seq: g.1,
        }));
    }

    /// Forget the frame (a new episode starts without one).
    pub fn clear(&self) {
        self.inner.lock().expect("frame slot lock").0 = None;
    }
}

impl FrameSource for FrameSlot {
    fn latest(&self) -> Option<Arc<Frame>> {
        self.inner.lock().expect("frame slot lock").0.clone()
    }
    fn describe(&self) -> String {
        self.name.clone()
    }
}

/// Resize an RGB8 image of `w`×`h` (`src.len() == w * h * 3`) to `out_w`×`out_h`: the centre
/// is cropped to the output's aspect ratio, then each output pixel is the mean of the source
/// pixels it covers (a box filter, no aliasing when shrinking).
pub fn resize_rgb(src: &[u8], w: usize, h: usize, out_w: usize, out_h: usize) -> Image {
    let mut out = Image::new(out_w, out_h);
    if w == 0 || h == 0 || out_w == 0 || out_h == 0 || src.len() < w * h * 3 {
        return out;
    }
    // Crop to the output aspect ratio, centred.
    let (cw, ch) = if w * out_h > h * out_w {
        ((h * out_w / out_h).max(1), h)
    } else {
        (w, (w * out_h / out_w).max(1))
    };
    let (x0, y0) = ((w - cw) / 2, (h - ch) / 2);
    for oy in 0..out_h {
        let sy0 = y0 + oy * ch / out_h;
        let sy1 = (y0 + (oy + 1) * ch / out_h).max(sy0 + 1);
        for ox in 0..out_w {
            let sx0 = x0 + ox * cw / out_w;
            let sx1 = (x0 + (ox + 1) * cw / out_w).max(sx0 + 1);
            let mut acc = [0u32; 3];
            for sy in sy0..sy1 {
                let row = &src[(sy * w + sx0) * 3..(sy * w + sx1) * 3];
                for px in row.chunks_exact(3) {
                    acc[0] += u32::from(px[0]);
                    acc[1] += u32::from(px[1]);
                    acc[2] += u32::from(px[2]);
                }
            }
            let n = ((sy1 - sy0) * (sx1 - sx0)) as u32;
            let o = (oy * out_w + ox) * 3;
            for (dst, sum) in out.data[o..o + 3].iter_mut().zip(acc) {
                *dst = ((sum + n / 2) / n) as u8;
            }
        }
    }
    out
}

/// The V4L2 device nodes present (`/dev/video0`, ...), as indexes.
pub fn v4l2_devices() -> Vec<u32> {
    let mut out: Vec<u32> = std::fs::read_dir("/dev")
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.file_name().to_str()?.strip_prefix("video")?.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    out.sort_unstable();
    out
}

fn found_list() -> String {
    let found = v4l2_devices();
    if found.is_empty() {
        "none".into()
    } else {
        found
            .iter()
            .map(|i| format!("{i} (/dev/video{i})"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Open V4L2 camera `cfg.device` and start capturing frames at `cfg.width`×`cfg.height`,
/// timestamped by `clock`. Fails at once with a message naming the camera when it does not
/// exist, cannot be opened, or this build has no camera support.
pub fn open(cfg: &CameraConfig, clock: SharedClock) -> anyhow::Result<Arc<dyn FrameSource>> {
    let Some(index) = cfg.device else {
        anyhow::bail!(
            "no camera given: a real car needs `--camera N` (the V4L2 device /dev/videoN)"
        );
    };
    let dev = format!("/dev/video{index}");
    if !std::path::Path::new(&dev).exists() {
        let mut msg = format!(
            "camera {index}: no such V4L2 device ({dev}); cameras found: {}",
            found_list()
        );
        if !cfg!(feature = "camera") {
            msg += &format!("; also, {}", capture::NO_FEATURE);
        }
        anyhow::bail!(msg);
    }
    capture::open(index, cfg, clock)
}

#[cfg(not(feature = "camera"))]
mod capture {
    use super::*;

    /// What a build without the `camera` feature says about cameras.
    pub const NO_FEATURE: &str = "this l2d was built without camera support; rebuild with \
        `cargo build --release --features camera` (needs Debian's libclang-dev and nasm: \
        `apt-get install -y libclang-dev nasm`)";

    pub fn open(
        index: u32,
        _cfg: &CameraConfig,
        _clock: SharedClock,
    ) -> anyhow::Result<Arc<dyn FrameSource>> {
        anyhow::bail!("camera {index}: {NO_FEATURE}")
    }
}

#[cfg(feature = "camera")]
mod capture {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::mpsc;

    use anyhow::Context;
    use nokhwa::pixel_format::RgbFormat;
    use nokhwa::utils::{CameraIndex, RequestedFormat, RequestedFormatType};

    use super::*;

    /// Unused with the feature.
    pub const NO_FEATURE: &str = "";

    /// How long opening a camera may take before it counts as failed.
    const OPEN_TIMEOUT: Duration = Duration::from_secs(5);

    /// A V4L2 camera captured on its own thread into a [`FrameSlot`].
    struct V4l2Camera {
        slot: Arc<FrameSlot>,
        stop: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<()>>,
    }

    impl FrameSource for V4l2Camera {
        fn latest(&self) -> Option<Arc<Frame>> {
            self.slot.latest()
        }
        fn describe(&self) -> String {
            self.slot.describe()
        }
    }

    impl Drop for V4l2Camera {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::SeqCst);
            if let Some(t) = self.thread.take() {
                t.join().ok();
            }
        }
    }

    pub fn open(
        index: u32,
        cfg: &CameraConfig,
        clock: SharedClock,
    ) -> anyhow::Result<Arc<dyn FrameSource>> {
        let name = format!("camera {index} (/dev/video{index})");
        let slot = Arc::new(FrameSlot::new(name.clone()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel::<Result<String, String>>();
        let (w, h) = (cfg.width, cfg.height);
        let thread = {
            let (slot, stop) = (slot.clone(), stop.clone());
            std::thread::Builder::new()
                .name(format!("camera{index}"))
                .spawn(move || capture_loop(index, w, h, slot, stop, clock, ready_tx))
                .context("cannot start the camera thread")?
        };
        let cam = V4l2Camera {
            slot,
            stop,
            thread: Some(thread),
        };
        match ready_rx.recv_timeout(OPEN_TIMEOUT) {
            Ok(Ok(format)) => {
                tracing::info!("{name}: capturing {format}, resized to {w}x{h}");
                Ok(Arc::new(cam))
            }
            Ok(Err(e)) => anyhow::bail!("camera {index}: {e}; cameras found: {}", found_list()),
            Err(_) => anyhow::bail!(
                "camera {index}: no frame within {} s of opening /dev/video{index}",
                OPEN_TIMEOUT.as_secs()
            ),
        }
    }

    fn capture_loop(
        index: u32,
        w: usize,
        h: usize,
        slot: Arc<FrameSlot>,
        stop: Arc<AtomicBool>,
        clock: SharedClock,
        ready: mpsc::Sender<Result<String, String>>,
    ) {
        let format =
            RequestedFormat::new::<RgbFormat>(RequestedFormatType::AbsoluteHighestFrameRate);
        let mut camera = match nokhwa::Camera::new(CameraIndex::Index(index), format) {
            Ok(c) => c,
            Err(e) => {
                ready
                    .send(Err(format!("cannot open /dev/video{index}: {e}")))
                    .ok();
                return;
            }
        };
        if let Err(e) = camera.open_stream() {
            ready
                .send(Err(format!(
                    "cannot start streaming from /dev/video{index}: {e}"
                )))
                .ok();
            return;
        }
        let mut ready = Some((ready, camera.camera_format().to_string()));
        let mut failures = 0u32;
        while !stop.load(Ordering::SeqCst) {
            let grabbed = camera
                .frame()
                .and_then(|buf| buf.decode_image::<RgbFormat>());
            match grabbed {
                Ok(img) => {
                    let t = clock.now();
                    let (iw, ih) = (img.width() as usize, img.height() as usize);
                    let small = resize_rgb(&img.into_raw(), iw, ih, w, h);
                    slot.publish(small, t);
                    failures = 0;
                    if let Some((tx, fmt)) = ready.take() {
                        tx.send(Ok(fmt)).ok();
                    }
                }
                Err(e) => {
                    failures += 1;
                    if let Some((tx, _)) = ready.take() {
                        tx.send(Err(format!("cannot capture from /dev/video{index}: {e}")))
                            .ok();
                        return;
                    }
                    if failures == 1 || failures.is_power_of_two() {
                        tracing::warn!("camera {index}: capture failed ({failures} in a row): {e}");
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        camera.stop_stream().ok();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;

    #[test]
    fn resizing_crops_the_centre_and_averages() {
        // 4x2 source: left half black, right half white; cropping to a square keeps the
        // middle 2x2 columns (one black, one white column).
        let mut src = vec![0u8; 4 * 2 * 3];
        for y in 0..2 {
            for x in 2..4 {
                let i = (y * 4 + x) * 3;
                src[i..i + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
        let out = resize_rgb(&src, 4, 2, 2, 2);
        assert_eq!(out.pixel(0, 0), [0, 0, 0]);
        assert_eq!(out.pixel(1, 1), [255, 255, 255]);
        let one = resize_rgb(&src, 4, 2, 1, 1);
        assert_eq!(one.pixel(0, 0), [128, 128, 128]);
        // Upscaling repeats pixels.
        let big = resize_rgb(&[10, 20, 30], 1, 1, 3, 2);
        assert_eq!(big.data, [10, 20, 30].repeat(6));
    }

    #[test]
    fn the_slot_keeps_the_newest_frame_with_its_time() {
        let slot = FrameSlot::new("test");
        assert!(slot.latest().is_none());
        slot.publish(Image::new(2, 2), Duration::from_millis(5));
        slot.publish(Image::new(2, 2), Duration::from_millis(15));
        let f = slot.latest().unwrap();
        assert_eq!((f.seq, f.time), (2, Duration::from_millis(15)));
    }

    #[test]
    fn a_missing_camera_fails_fast_naming_it() {
        let cfg = CameraConfig {
            device: Some(7),
            ..Default::default()
        };
        if std::path::Path::new("/dev/video7").exists() {
            return; // a machine with seven cameras: nothing to check here
        }
        let e = match open(&cfg, Arc::new(SimClock::new(0.0))) {
            Ok(_) => panic!("camera 7 opened"),
            Err(e) => e.to_string(),
        };
        assert!(
            e.starts_with("camera 7: no such V4L2 device (/dev/video7); cameras found: "),
            "{e}"
        );
        let none = CameraConfig::default();
        let e = open(&none, Arc::new(SimClock::new(0.0)))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("--camera N"), "{e}");
    }

    #[cfg(not(feature = "camera"))]
    #[test]
    fn without_the_feature_an_existing_camera_says_how_to_rebuild() {
        let e = capture::open(0, &CameraConfig::default(), Arc::new(SimClock::new(0.0)))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("camera 0"), "{e}");
        assert!(e.contains("cargo build --release --features camera"), "{e}");
        assert!(e.contains("libclang-dev") && e.contains("nasm"), "{e}");
    }
}
