//! The camera renderer: a forward pinhole camera whose per-pixel rays are precomputed
//! ([`Camera`]); each ground ray is cast onto the ground plane and shaded from the road's
//! geometry and style ([`Scene`]), the rest is sky with clouds and a distant tree line.
//!
//! Antialiasing is analytic: each ground pixel knows its footprint on the ground, lines and
//! edges are box-filtered over it and texture octaves finer than it fade to their mean, so
//! small frames do not shimmer as the car moves. Every texture is hash-based noise of the
//! world position and the road's seed: the same seed and pose give the same bytes.
//!
//! Where the CPU has AVX2 the pixels are drawn eight at a time (`avx2`), with the same
//! bytes as the scalar loop here.

use std::f32::consts::TAU;
use std::sync::Arc;

use super::noise::{self, hash_unit, value1, value2};
use super::road::{Marking, Paint, Road, SPACING_M, Verge};
use super::weather::{Atmosphere, Rgb};
use crate::Image;
use crate::camera::CameraConfig;

#[cfg(target_arch = "x86_64")]
mod avx2;

/// Ground hits farther than this are drawn as pure haze, metres.
const MAX_GROUND_M: f32 = 3000.0;
/// The highest the distant tree line reaches above the horizon, radians.
const MAX_HILL_RAD: f32 = 0.06;

#[derive(Clone, Copy, Debug, Default)]
struct Ray {
    /// Ground hit ahead of the camera (car frame), metres; 0 for sky rays.
    fwd: f32,
    /// Ground hit to the left of the camera, metres.
    left: f32,
    /// Distance along the ray to the ground, metres (`f32::INFINITY` for sky).
    dist: f32,
    /// Ground footprint of the pixel across the image (car's lateral direction), metres.
    foot_u: f32,
    /// Ground footprint of the pixel down the image (car's forward direction), metres.
    foot_v: f32,
    /// `1 / max(foot_u, foot_v)`.
    inv_foot: f32,
    /// Elevation of the ray above the horizontal, radians (sky rays).
    elev: f32,
    /// Sky gradient position, 0 at the horizon .. 1 high up (sky rays).
    sky_t: f32,
    /// How much clouds show at this elevation (sky rays).
    cloud_k: f32,
    /// Horizontal distance to the cloud plane, in cloud-noise units (sky rays).
    cloud_r: f32,
    /// Cosine and sine of the ray's azimuth relative to the car's heading (counter-clockwise).
    az_cos: f32,
    az_sin: f32,
}

/// A pinhole camera's precomputed rays for one [`CameraConfig`].
#[derive(Clone, Debug)]
pub struct Camera {
    width: usize,
    height: usize,
    rays: Vec<Ray>,
    /// Angle subtended by one pixel, radians.
    pixel_rad: f32,
    /// Whether pixels are small enough for the clouds' fine octave.
    fine_clouds: bool,
    /// The rays' fields one array each, for the SIMD path.
    lanes: RayLanes,
}

/// [`Ray`]'s fields as one array per field (structure of arrays), pixel order.
#[derive(Clone, Debug, Default)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
struct RayLanes {
    fwd: Vec<f32>,
    left: Vec<f32>,
    dist: Vec<f32>,
    foot_u: Vec<f32>,
    foot_v: Vec<f32>,
    inv_foot: Vec<f32>,
    elev: Vec<f32>,
    sky_t: Vec<f32>,
    cloud_k: Vec<f32>,
    cloud_r: Vec<f32>,
    az_cos: Vec<f32>,
    az_sin: Vec<f32>,
}

impl RayLanes {
    fn new(rays: &[Ray]) -> RayLanes {
        let field = |f: fn(&Ray) -> f32| rays.iter().map(f).collect();
        RayLanes {
            fwd: field(|r| r.fwd),
            left: field(|r| r.left),
            dist: field(|r| r.dist),
            foot_u: field(|r| r.foot_u),
            foot_v: field(|r| r.foot_v),
            inv_foot: field(|r| r.inv_foot),
            elev: field(|r| r.elev),
            sky_t: field(|r| r.sky_t),
            cloud_k: field(|r| r.cloud_k),
            cloud_r: field(|r| r.cloud_r),
            az_cos: field(|r| r.az_cos),
            az_sin: field(|r| r.az_sin),
        }
    }
}

impl Camera {
    /// Precompute the rays of `cfg` (width, height, mount height, pitch, horizontal FOV).
    pub fn new(cfg: &CameraConfig) -> Camera {
        let (w, h) = (cfg.width.max(1), cfg.height.max(1));
        let hfov = cfg.hfov_deg.clamp(1.0, 170.0).to_radians();
        let f = 0.5 * w as f32 / (0.5 * hfov).tan();
        let pitch = cfg.pitch_deg.to_radians();
        let (sp, cp) = pitch.sin_cos();
        let height = cfg.mount_height_m.max(0.05);
        // Ground hit of image coordinates (x_right, y_down) in units of the focal length.
        let hit = |xr: f32, yd: f32| -> Option<(f32, f32, f32)> {
            let up = -sp - yd * cp;
            if up >= -1e-6 {
                return None;
            }
            let t = height / -up;
            let fwd = t * (cp - yd * sp);
            let left = -t * xr;
            let dist = t * (1.0 + xr * xr + yd * yd).sqrt();
            Some((fwd, left, dist))
        };
        let mut rays = Vec::with_capacity(w * h);
        for v in 0..h {
            let yd = (v as f32 + 0.5 - 0.5 * h as f32) / f;
            for u in 0..w {
                let xr = (u as f32 + 0.5 - 0.5 * w as f32) / f;
                let dir_f = cp - yd * sp;
                let dir_u = -sp - yd * cp;
                let dir_l = -xr;
                let norm = (dir_f * dir_f + dir_u * dir_u + dir_l * dir_l).sqrt();
                let elev = (dir_u / norm).asin();
                let (az_sin, az_cos) = dir_l.atan2(dir_f).sin_cos();
                let ray = match hit(xr, yd) {
                    Some((fwd, left, dist)) if dist < MAX_GROUND_M => {
                        // Across the image: the ray length over the focal length.
                        let foot_u = (dist / (f * (1.0 + xr * xr + yd * yd).sqrt())).max(1e-3);
                        let foot_v = match (hit(xr, yd - 0.5 / f), hit(xr, yd + 0.5 / f)) {
                            (Some(a), Some(b)) => (a.0 - b.0).abs(),
                            _ => 0.5 * MAX_GROUND_M,
                        }
                        .max(1e-3);
                        Ray {
                            fwd,
                            left,
                            dist,
                            foot_u,
                            foot_v,
                            inv_foot: 1.0 / foot_u.max(foot_v),
                            ..Default::default()
                        }
                    }
                    _ => {
                        let elev = elev.max(0.0);
                        Ray {
                            dist: f32::INFINITY,
                            elev,
                            sky_t: (elev * (1.0 / 0.6)).clamp(0.0, 1.0).sqrt(),
                            cloud_k: 1.0 - (-elev * 12.0).exp() * 0.5,
                            cloud_r: 2.0 / (elev + 0.08),
                            az_cos,
                            az_sin,
                            ..Default::default()
                        }
                    }
                };
                rays.push(ray);
            }
        }
        Camera {
            width: w,
            height: h,
            lanes: RayLanes::new(&rays),
            rays,
            pixel_rad: 1.0 / f,
            fine_clouds: 1.0 / f < 0.006,
        }
    }

    /// Frame width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Frame height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }
}

/// The per-frame constants of one pose.
#[derive(Clone, Copy, Debug)]
struct Frame {
    x: f32,
    y: f32,
    /// Sine and cosine of the car's heading.
    sy: f32,
    cy: f32,
    /// The rain streaks' per-pose hash key.
    frame_key: u32,
    streak_len: f32,
    streak_w: f32,
}

/// What a pixel shows (see [`Scene::surfaces`]); `dist_m` is the distance along the ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Surface {
    /// Sky or the horizon.
    Sky,
    /// Asphalt of the car's lane, between its lines.
    Lane {
        /// Distance from the camera, metres.
        dist_m: f32,
    },
    /// A painted line.
    Marking {
        /// Distance from the camera, metres.
        dist_m: f32,
    },
    /// Other asphalt (the oncoming lane, the edge beyond the lines).
    Asphalt {
        /// Distance from the camera, metres.
        dist_m: f32,
    },
    /// Shoulder, verge or fields.
    Roadside {
        /// Distance from the camera, metres.
        dist_m: f32,
    },
}

#[derive(Clone, Copy, Debug)]
struct LineLook {
    lo: f32,
    hi: f32,
    dashed: bool,
    /// Lit paint colour.
    rgb: Rgb,
}

/// Everything needed to draw one road in one atmosphere, precomputed from its style.
#[derive(Clone, Debug)]
pub struct Scene {
    road: Arc<Road>,
    atm: Atmosphere,
    seed: u32,
    asphalt: (f32, f32),
    shoulder_m: f32,
    verge_m: f32,
    lines: [LineLook; 3],
    n_lines: usize,
    dash_m: f32,
    dash_period_m: f32,
    /// Fraction of a dashed line that is paint.
    dash_duty: f32,
    wear: f32,
    /// Asphalt colour, lit (and darkened when wet).
    asphalt_rgb: Rgb,
    asphalt_texture: f32,
    /// Reflected sky added to wet asphalt.
    wet_sheen: Rgb,
    shoulder_kind: Verge,
    verge_kind: Verge,
    /// Orientation of the field patchwork, `(cos, sin)`.
    field_axes: (f32, f32),
    /// The hedgerow colour, lit.
    hedge_rgb: Rgb,
    /// Tree line colour.
    tree_rgb: Rgb,
    /// Edge wobble at each polyline sample, metres.
    wobble: Vec<f32>,
    /// How worn the paint is at each polyline sample, 0..1 (scaled by the style's wear).
    worn: Vec<f32>,
    /// `s` of the road's first sample.
    s0: f32,
}

#[inline(always)]
fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline(always)]
fn scale(a: Rgb, k: f32) -> Rgb {
    [a[0] * k, a[1] * k, a[2] * k]
}

#[inline(always)]
fn mul(a: Rgb, b: Rgb) -> Rgb {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}

#[inline(always)]
fn add(a: Rgb, b: Rgb) -> Rgb {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// A colour component in [0, 1] to a byte, rounded (NaN gives 0): cheaper than `as u8`'s
/// saturating sequence.
#[inline(always)]
fn to_u8(c: f32) -> u8 {
    let v = c * 255.0 + 0.5;
    let v = if v > 0.0 { v } else { 0.0 };
    let v = if v < 255.0 { v } else { 255.0 };
    // SAFETY: v is finite and within 0..=255.
    unsafe { v.to_int_unchecked::<i32>() as u8 }
}

/// Fraction of the footprint `[x - f/2, x + f/2]` inside `[a, b]`.
#[inline(always)]
fn coverage(x: f32, f: f32, a: f32, b: f32) -> f32 {
    coverage_inv(x, f, 1.0 / f, a, b)
}

/// [`coverage`] with the footprint's inverse `inv_f = 1 / f` given.
#[inline(always)]
fn coverage_inv(x: f32, f: f32, inv_f: f32, a: f32, b: f32) -> f32 {
    let lo = (x - 0.5 * f).max(a);
    let hi = (x + 0.5 * f).min(b);
    ((hi - lo) * inv_f).clamp(0.0, 1.0)
}

/// Fraction of `[s - f/2, s + f/2]` covered by dashes `dash` long every `period`.
#[inline(always)]
fn dash_coverage(s: f32, f: f32, dash: f32, period: f32) -> f32 {
    let cum = |x: f32| {
        let k = noise::fast_floor(x / period) as f32;
        k * dash + (x - k * period).clamp(0.0, dash)
    };
    ((cum(s + 0.5 * f) - cum(s - 0.5 * f)) / f).clamp(0.0, 1.0)
}

/// One octave of value noise of wavelength `lambda`, faded by the footprint.
#[inline(always)]
fn octave(x: f32, y: f32, lambda: f32, inv_foot: f32, seed: u32) -> f32 {
    let w = (lambda * inv_foot - 1.0).clamp(0.0, 1.0);
    if w > 0.0 {
        let k = 1.0 / lambda;
        w * value2(x * k, y * k, seed)
    } else {
        0.0
    }
}

fn paint_rgb(p: Paint) -> Rgb {
    match p {
        Paint::White => [0.93, 0.93, 0.90],
        Paint::Yellow => [0.95, 0.78, 0.20],
    }
}

fn ground_rgb(v: Verge) -> Rgb {
    match v {
        Verge::Grass => [0.27, 0.42, 0.15],
        Verge::Gravel => [0.55, 0.52, 0.46],
        Verge::Dirt => [0.45, 0.34, 0.22],
    }
}

/// The fields' palette: grass, young crops, dark pasture, stubble, ploughed earth.
const FIELDS: [Rgb; 5] = [
    [0.27, 0.42, 0.15],
    [0.36, 0.47, 0.18],
    [0.20, 0.33, 0.12],
    [0.52, 0.46, 0.24],
    [0.42, 0.36, 0.22],
];

impl Scene {
    /// The scene of `road` in `atm`.
    pub fn new(road: Arc<Road>, atm: Atmosphere) -> Scene {
        let st = road.style().clone();
        let seed = (noise::mix64(road.seed(), 0x5343_454e) & 0xffff_ffff) as u32;
        let light = atm.light;
        let mut lines = [LineLook {
            lo: 0.0,
            hi: 0.0,
            dashed: false,
            rgb: [0.0; 3],
        }; 3];
        let ls = st.lines();
        let paint_k = atm.marking_boost * (1.0 - 0.25 * atm.wet);
        for (k, l) in ls.iter().take(3).enumerate() {
            lines[k] = LineLook {
                lo: l.lateral_m - 0.5 * l.width_m,
                hi: l.lateral_m + 0.5 * l.width_m,
                dashed: l.marking == Marking::Dashed,
                rgb: scale(mul(paint_rgb(l.paint), light), paint_k),
            };
        }
        let wet = atm.wet;
        let (s0, s1) = road.s_range();
        let wobble = (0..=road.segments())
            .map(|i| 0.06 * value1((s0 + i as f32 * SPACING_M) * 0.45, seed))
            .collect();
        let worn = (0..=road.segments())
            .map(|i| {
                let w = 0.5 + 0.5 * value1((s0 + i as f32 * SPACING_M) * 0.8, seed ^ 0x77);
                w * w
            })
            .collect();
        debug_assert!(s1 >= s0);
        Scene {
            wobble,
            worn,
            s0,
            seed,
            asphalt: st.asphalt_bounds(),
            shoulder_m: st.shoulder_m,
            verge_m: st.verge_m,
            n_lines: ls.len().min(3),
            lines,
            dash_m: st.dash_m,
            dash_period_m: st.dash_period_m,
            dash_duty: st.dash_m / st.dash_period_m,
            wear: st.wear,
            asphalt_rgb: scale(mul(st.asphalt_rgb, light), 1.0 - 0.4 * wet),
            asphalt_texture: st.asphalt_texture,
            wet_sheen: scale(atm.sky_horizon, 0.10 * wet),
            shoulder_kind: st.shoulder,
            verge_kind: st.verge,
            field_axes: (hash_unit(5, 5, seed) * TAU).sin_cos(),
            hedge_rgb: mul([0.10, 0.19, 0.07], light),
            tree_rgb: mix(atm.hills, atm.haze, 0.35),
            atm,
            road,
        }
    }

    /// The road drawn.
    pub fn road(&self) -> &Arc<Road> {
        &self.road
    }

    /// The atmosphere drawn.
    pub fn atmosphere(&self) -> &Atmosphere {
        &self.atm
    }

    /// Per-pixel haze factors of a camera in this atmosphere (1: clear view, 0: all haze),
    /// for [`Scene::render`].
    pub fn haze(&self, cam: &Camera) -> Vec<f32> {
        let inv_vis = 1.0 / self.atm.visibility_m.max(1.0);
        cam.rays
            .iter()
            .map(|r| {
                if r.dist.is_finite() {
                    (-r.dist * inv_vis).exp()
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Draw the camera's view from world pose `(x, y, yaw)` into `img` (resized to the
    /// camera's size if needed); `haze` comes from [`Scene::haze`] for the same camera.
    pub fn render(&self, cam: &Camera, haze: &[f32], x: f32, y: f32, yaw: f32, img: &mut Image) {
        if img.width != cam.width || img.height != cam.height {
            *img = Image::new(cam.width, cam.height);
        }
        let fr = self.frame(cam, x, y, yaw);
        #[cfg(target_arch = "x86_64")]
        if x.is_finite() && y.is_finite() && yaw.is_finite() && avx2::available() {
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { avx2::render(self, cam, haze, &fr, img) };
            return;
        }
        self.render_scalar(cam, haze, &fr, img);
    }

    /// The per-frame constants of the pose `(x, y, yaw)`.
    fn frame(&self, cam: &Camera, x: f32, y: f32, yaw: f32) -> Frame {
        let (sy, cy) = yaw.sin_cos();
        Frame {
            x,
            y,
            sy,
            cy,
            // A per-pose key for the rain streaks: they change as the car moves.
            frame_key: noise::hash2(
                x.to_bits() as i32,
                y.to_bits() as i32,
                yaw.to_bits() ^ self.seed,
            ),
            streak_len: (cam.height as f32 / 10.0).max(2.0),
            streak_w: (cam.width as f32 / 160.0).max(1.0),
        }
    }

    /// Every pixel of the frame, one at a time (`img` has the camera's size): the reference
    /// the SIMD path ([`avx2`]) reproduces to the bit.
    fn render_scalar(&self, cam: &Camera, haze: &[f32], fr: &Frame, img: &mut Image) {
        let pixels = img.data.chunks_exact_mut(3).zip(cam.rays.iter().zip(haze));
        for (k, (px, (ray, &h))) in pixels.enumerate() {
            let c = self.rain(self.pixel(cam, ray, h, fr), cam, k, fr);
            px[0] = to_u8(c[0]);
            px[1] = to_u8(c[1]);
            px[2] = to_u8(c[2]);
        }
    }

    /// The colour of one pixel before rain: the hazed ground or the sky.
    #[inline(always)]
    fn pixel(&self, cam: &Camera, ray: &Ray, h: f32, fr: &Frame) -> Rgb {
        if ray.dist.is_finite() {
            let wx = fr.x + ray.fwd * fr.cy - ray.left * fr.sy;
            let wy = fr.y + ray.fwd * fr.sy + ray.left * fr.cy;
            let surf = self.ground(wx, wy, ray, fr.sy, fr.cy);
            mix(self.atm.haze, surf, h)
        } else {
            self.sky(ray, fr.sy, fr.cy, cam.pixel_rad, cam.fine_clouds)
        }
    }

    /// Pixel `k`'s colour `c` with the rain streaks over it (when it rains).
    #[inline(always)]
    fn rain(&self, mut c: Rgb, cam: &Camera, k: usize, fr: &Frame) -> Rgb {
        if self.atm.rain > 0.0 {
            let (u, v) = ((k % cam.width) as f32, (k / cam.width) as f32);
            let col = noise::fast_floor((u + 0.3 * v) / fr.streak_w);
            let seg = noise::fast_floor(v / fr.streak_len + hash_unit(col, 3, fr.frame_key) * 4.0);
            if hash_unit(col, seg, fr.frame_key) > 0.95 {
                c = mix(c, [0.85, 0.87, 0.9], 0.15 * self.atm.rain);
            }
        }
        c
    }

    /// What each pixel of the camera's view from `(x, y, yaw)` shows (row-major), for tests
    /// and tools that need to know where the lane is in a frame.
    pub fn surfaces(&self, cam: &Camera, x: f32, y: f32, yaw: f32) -> Vec<Surface> {
        let (sy, cy) = yaw.sin_cos();
        let (ll, lr) = self.road.style().lane_bounds();
        cam.rays
            .iter()
            .map(|ray| {
                if !ray.dist.is_finite() {
                    return Surface::Sky;
                }
                let wx = x + ray.fwd * cy - ray.left * sy;
                let wy = y + ray.fwd * sy + ray.left * cy;
                let dist_m = ray.dist;
                let Some(pr) = self.road.project_fast([wx, wy]) else {
                    return Surface::Roadside { dist_m };
                };
                let lat = pr.lateral_m;
                let on_line = self.lines[..self.n_lines].iter().any(|l| {
                    lat >= l.lo
                        && lat <= l.hi
                        && (!l.dashed
                            || dash_coverage(pr.s, 1e-3, self.dash_m, self.dash_period_m) > 0.5)
                });
                if on_line {
                    Surface::Marking { dist_m }
                } else if lat >= ll && lat <= lr {
                    Surface::Lane { dist_m }
                } else if lat >= self.asphalt.0 && lat <= self.asphalt.1 {
                    Surface::Asphalt { dist_m }
                } else {
                    Surface::Roadside { dist_m }
                }
            })
            .collect()
    }

    /// The lit colour of the ground at world point `(wx, wy)`.
    #[inline(always)]
    fn ground(&self, wx: f32, wy: f32, ray: &Ray, sy: f32, cy: f32) -> Rgb {
        let inv_foot = ray.inv_foot;
        let Some(pr) = self.road.project_fast([wx, wy]) else {
            return self.fields(wx, wy, inv_foot);
        };
        let (lat, s) = (pr.lateral_m, pr.s);
        // The road's direction relative to the car's, from the segment's unit vector.
        let d = self.road.segment_dir(pr.segment);
        let cs = (d[0] * cy + d[1] * sy).abs();
        let sn = (d[1] * cy - d[0] * sy).abs();
        let f_lat = cs * ray.foot_u + sn * ray.foot_v;
        let inv_f_lat = 1.0 / f_lat;
        let f_s = cs * ray.foot_v + sn * ray.foot_u;
        // Slightly ragged asphalt edges (the road's width breathes a little).
        let i = pr.segment;
        let f = ((s - self.s0) * (1.0 / SPACING_M) - i as f32).clamp(0.0, 1.0);
        let wob = self.wobble[i] + (self.wobble[i + 1] - self.wobble[i]) * f;
        let (al, ar) = (self.asphalt.0 + wob, self.asphalt.1 - wob);
        let a = coverage_inv(lat, f_lat, inv_f_lat, al, ar);
        let mut c = if a >= 1.0 {
            self.asphalt(wx, wy, lat, inv_foot)
        } else {
            let outside = self.roadside(wx, wy, lat, al, ar, inv_foot, f_lat, inv_f_lat);
            if a > 0.0 {
                mix(outside, self.asphalt(wx, wy, lat, inv_foot), a)
            } else {
                outside
            }
        };
        for line in &self.lines[..self.n_lines] {
            if lat + 0.5 * f_lat < line.lo || lat - 0.5 * f_lat > line.hi {
                continue;
            }
            let mut cov = coverage_inv(lat, f_lat, inv_f_lat, line.lo, line.hi);
            if line.dashed {
                cov *= if f_s >= self.dash_period_m {
                    self.dash_duty
                } else {
                    dash_coverage(s, f_s, self.dash_m, self.dash_period_m)
                };
            }
            if self.wear > 0.0 && cov > 0.0 && f_s < 1.2 {
                let w = self.worn[i] + (self.worn[i + 1] - self.worn[i]) * f;
                cov *= 1.0 - self.wear * w * (1.2 / f_s - 1.0).min(1.0);
            }
            if cov > 0.0 {
                c = mix(c, line.rgb, cov);
            }
        }
        c
    }

    /// Asphalt colour (lit).
    #[inline(always)]
    fn asphalt(&self, wx: f32, wy: f32, lat: f32, inv_foot: f32) -> Rgb {
        let sd = self.seed ^ 0xa5;
        let n = 0.6 * octave(wx, wy, 0.3, inv_foot, sd)
            + 0.5 * octave(wx, wy, 4.0, inv_foot, sd.wrapping_add(2));
        // Darker wheel tracks in the car's lane, worn by traffic.
        let d = (lat.abs() - 0.8) * (1.0 / 0.4);
        let b = (1.0 - d * d).max(0.0);
        let k = 1.0 + n * 0.35 * self.asphalt_texture - 0.07 * b * b;
        add(scale(self.asphalt_rgb, k), self.wet_sheen)
    }

    /// What lies outside the asphalt at lateral offset `lat` (lit): shoulder, verge strip,
    /// fields.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn roadside(
        &self,
        wx: f32,
        wy: f32,
        lat: f32,
        al: f32,
        ar: f32,
        inv_foot: f32,
        f_lat: f32,
        inv_f_lat: f32,
    ) -> Rgb {
        let sh = self.shoulder_m;
        let edge_gap = if lat < al { al - lat } else { lat - ar };
        let strip = coverage(edge_gap, f_lat + 0.4, -1.0, sh + self.verge_m);
        let mut c = if strip < 1.0 {
            self.fields(wx, wy, inv_foot)
        } else {
            [0.0; 3]
        };
        if strip > 0.0 {
            let v = self.material(self.verge_kind, wx, wy, inv_foot, 0.85);
            c = if strip < 1.0 { mix(c, v, strip) } else { v };
        }
        if sh > 0.0 {
            let cov = coverage_inv(edge_gap, f_lat, inv_f_lat, -1.0, sh);
            if cov > 0.0 {
                let s = self.material(self.shoulder_kind, wx, wy, inv_foot, 0.95);
                c = mix(c, s, cov);
            }
        }
        c
    }

    /// A ground material's colour (lit); `tone` darkens or lightens it.
    #[inline(always)]
    fn material(&self, kind: Verge, wx: f32, wy: f32, inv_foot: f32, tone: f32) -> Rgb {
        let light = self.atm.light;
        let (base, n, amp) = match kind {
            Verge::Grass => {
                let sd = self.seed ^ 0x31;
                let n = octave(wx, wy, 0.5, inv_foot, sd);
                (
                    mix(
                        [0.30, 0.46, 0.17],
                        [0.40, 0.46, 0.20],
                        (0.5 + n).clamp(0.0, 1.0),
                    ),
                    n,
                    0.45,
                )
            }
            Verge::Gravel => {
                let sd = self.seed ^ 0x32;
                let n = octave(wx, wy, 0.15, inv_foot, sd);
                (ground_rgb(kind), n, 0.3)
            }
            Verge::Dirt => {
                let sd = self.seed ^ 0x33;
                let n = octave(wx, wy, 0.8, inv_foot, sd);
                (ground_rgb(kind), n, 0.3)
            }
        };
        scale(mul(base, light), tone * (1.0 + amp * n))
    }

    /// The countryside beyond the verge (lit): a patchwork of fields (grass, crops,
    /// stubble) bounded by dark hedgerows.
    #[inline(always)]
    fn fields(&self, wx: f32, wy: f32, inv_foot: f32) -> Rgb {
        let (ca, sa) = self.field_axes;
        let u = wx * ca + wy * sa + 1000.0;
        let v = -wx * sa + wy * ca + 1000.0;
        let (cu, cv) = (
            noise::fast_floor(u * (1.0 / 70.0)),
            noise::fast_floor(v * (1.0 / 45.0)),
        );
        let h = noise::hash2(cu, cv, self.seed ^ 0x43);
        let tone = 0.9 + 0.2 * ((h >> 8) & 0xff) as f32 / 255.0;
        let sd = self.seed ^ 0x41;
        let n = octave(wx, wy, 2.5, inv_foot, sd);
        let mut c = scale(
            mul(FIELDS[(h % 5) as usize], self.atm.light),
            tone * (1.0 + 0.3 * n),
        );
        // Hedgerows along the field boundaries, box-filtered over the footprint.
        let du = (u - 70.0 * cu as f32).min(70.0 * (cu + 1) as f32 - u);
        let dv = (v - 45.0 * cv as f32).min(45.0 * (cv + 1) as f32 - v);
        let hedge = coverage_inv(du.min(dv), 1.0 / inv_foot, inv_foot, -1.0, 1.0);
        if hedge > 0.0 {
            c = mix(c, self.hedge_rgb, hedge * 0.9);
        }
        c
    }

    /// The sky (and distant tree line) in the direction of `ray`, the car heading `yaw`
    /// given as its sine and cosine.
    #[inline(always)]
    fn sky(&self, ray: &Ray, sy: f32, cy: f32, pixel_rad: f32, fine: bool) -> Rgb {
        let atm = &self.atm;
        let elev = ray.elev;
        let mut c = mix(atm.sky_horizon, atm.sky_zenith, ray.sky_t);
        // The ray's world azimuth.
        let ca = cy * ray.az_cos - sy * ray.az_sin;
        let sa = sy * ray.az_cos + cy * ray.az_sin;
        if atm.cloud_cover > 0.0 {
            // Clouds on a plane overhead: perspective compresses them towards the horizon.
            let (px, py) = (ca * ray.cloud_r, sa * ray.cloud_r);
            let mut n = value2(px, py, self.seed ^ 0x61);
            if fine {
                n = 0.6 * n + 0.4 * value2(px * 2.7, py * 2.7, self.seed ^ 0x62);
            }
            let d = 0.5 + 0.5 * n - (1.0 - atm.cloud_cover);
            let cl = (d * 3.0 + 0.5).clamp(0.0, 1.0);
            c = mix(c, atm.cloud, cl * ray.cloud_k);
        }
        // Trees and hills on the horizon, at infinity (periodic in azimuth).
        if elev < MAX_HILL_RAD + pixel_rad {
            let hill = 0.012
                + 0.030 * (0.5 + 0.5 * value2(ca * 2.5, sa * 2.5, self.seed ^ 0x71))
                + 0.012 * value2(ca * 14.0, sa * 14.0, self.seed ^ 0x72);
            let cov = ((hill - elev) / pixel_rad + 0.5).clamp(0.0, 1.0);
            if cov > 0.0 {
                c = mix(c, self.tree_rgb, cov);
            }
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_and_dashes_are_box_filters() {
        assert_eq!(coverage(0.0, 1.0, -1.0, 1.0), 1.0);
        assert!((coverage(1.0, 1.0, -1.0, 1.0) - 0.5).abs() < 1e-6);
        assert_eq!(coverage(3.0, 1.0, -1.0, 1.0), 0.0);
        // Far away a dashed line averages to its duty cycle.
        assert!((dash_coverage(13.7, 90.0, 3.0, 9.0) - 1.0 / 3.0).abs() < 0.02);
        assert!(dash_coverage(1.0, 0.01, 3.0, 9.0) > 0.999);
        assert_eq!(dash_coverage(5.0, 0.01, 3.0, 9.0), 0.0);
        assert_eq!(
            (to_u8(-0.2), to_u8(0.5), to_u8(1.7), to_u8(f32::NAN)),
            (0, 128, 255, 0)
        );
    }
}
