//! The camera renderer: a forward pinhole camera whose per-pixel rays are precomputed
//! ([`Camera`]); each ground ray is cast onto the ground plane and shaded from the road's
//! geometry and style ([`Scene`]), the rest is sky with clouds and a distant tree line.
//!
//! Antialiasing is analytic: each ground pixel knows its footprint on the ground, lines and
//! edges are box-filtered over it and texture octaves finer than it fade to their mean, so
//! small frames do not shimmer as the car moves. Every texture is hash-based noise of the
//! world position and the road's seed: the same seed and pose give the same bytes.

use std::sync::Arc;

use super::noise::{self, fbm2, hash_unit, value2};
use super::road::{Marking, Paint, Road, Verge};
use super::weather::{Atmosphere, Rgb};
use crate::Image;
use crate::camera::CameraConfig;

/// Ground hits farther than this are drawn as pure haze, metres.
const MAX_GROUND_M: f32 = 3000.0;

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
    /// Elevation of the ray above the horizontal, radians (sky rays).
    elev: f32,
    /// Azimuth of the ray relative to the car's heading, radians, counter-clockwise.
    az: f32,
}

/// A pinhole camera's precomputed rays for one [`CameraConfig`].
#[derive(Clone, Debug)]
pub struct Camera {
    width: usize,
    height: usize,
    rays: Vec<Ray>,
    /// Angle subtended by one pixel, radians.
    pixel_rad: f32,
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
                let az = dir_l.atan2(dir_f);
                let ray = match hit(xr, yd) {
                    Some((fwd, left, dist)) if dist < MAX_GROUND_M => {
                        let foot_u = dist / (f * (1.0 + xr * xr + yd * yd).sqrt()) * 1.0;
                        let foot_u = foot_u.max(fwd.abs() / f).max(1e-3);
                        let foot_v = match (hit(xr, yd - 0.5 / f), hit(xr, yd + 0.5 / f)) {
                            (Some(a), Some(b)) => (a.0 - b.0).abs(),
                            _ => 0.5 * MAX_GROUND_M,
                        };
                        Ray {
                            fwd,
                            left,
                            dist,
                            foot_u,
                            foot_v: foot_v.max(1e-3),
                            elev,
                            az,
                        }
                    }
                    _ => Ray {
                        dist: f32::INFINITY,
                        elev: elev.max(0.0),
                        az,
                        ..Default::default()
                    },
                };
                rays.push(ray);
            }
        }
        Camera {
            width: w,
            height: h,
            rays,
            pixel_rad: 1.0 / f,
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
    wear: f32,
    asphalt_rgb: Rgb,
    asphalt_texture: f32,
    shoulder_rgb: Rgb,
    shoulder_kind: Verge,
    verge_kind: Verge,
    lane_centres: [f32; 2],
    /// Orientation of the field patchwork, `(cos, sin)`.
    field_axes: (f32, f32),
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

/// Fraction of the footprint `[x - f/2, x + f/2]` inside `[a, b]`.
#[inline(always)]
fn coverage(x: f32, f: f32, a: f32, b: f32) -> f32 {
    let lo = (x - 0.5 * f).max(a);
    let hi = (x + 0.5 * f).min(b);
    ((hi - lo) / f).clamp(0.0, 1.0)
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

impl Scene {
    /// The scene of `road` in `atm`.
    pub fn new(road: Arc<Road>, atm: Atmosphere) -> Scene {
        let st = road.style().clone();
        let seed = (noise::mix64(road.seed(), 0x5343_454e) & 0xffff_ffff) as u32;
        let mut lines = [LineLook {
            lo: 0.0,
            hi: 0.0,
            dashed: false,
            rgb: [0.0; 3],
        }; 3];
        let ls = st.lines();
        for (k, l) in ls.iter().take(3).enumerate() {
            lines[k] = LineLook {
                lo: l.lateral_m - 0.5 * l.width_m,
                hi: l.lateral_m + 0.5 * l.width_m,
                dashed: l.marking == Marking::Dashed,
                rgb: paint_rgb(l.paint),
            };
        }
        let w = st.lane_width_m;
        let other = match (st.layout, st.traffic) {
            (super::road::Layout::SingleLane, _) => 0.0,
            (_, super::road::Traffic::Left) => w,
            (_, super::road::Traffic::Right) => -w,
        };
        Scene {
            atm,
            seed,
            asphalt: st.asphalt_bounds(),
            shoulder_m: st.shoulder_m,
            verge_m: st.verge_m,
            n_lines: ls.len().min(3),
            lines,
            dash_m: st.dash_m,
            dash_period_m: st.dash_period_m,
            wear: st.wear,
            asphalt_rgb: st.asphalt_rgb,
            asphalt_texture: st.asphalt_texture,
            shoulder_rgb: ground_rgb(st.shoulder),
            shoulder_kind: st.shoulder,
            verge_kind: st.verge,
            lane_centres: [0.0, other],
            field_axes: (hash_unit(5, 5, seed) * 6.28).sin_cos(),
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

    /// Draw the camera's view from world pose `(x, y, yaw)` into `img` (resized to the
    /// camera's size if needed).
    pub fn render(&self, cam: &Camera, x: f32, y: f32, yaw: f32, img: &mut Image) {
        if img.width != cam.width || img.height != cam.height {
            *img = Image::new(cam.width, cam.height);
        }
        let (sy, cy) = yaw.sin_cos();
        let atm = &self.atm;
        let inv_vis = 1.0 / atm.visibility_m.max(1.0);
        // A per-pose key for the rain streaks: they change as the car moves.
        let frame_key = noise::hash2(
            x.to_bits() as i32,
            y.to_bits() as i32,
            yaw.to_bits() ^ self.seed,
        );
        let streak_len = (cam.height as f32 / 10.0).max(2.0);
        let streak_w = (cam.width as f32 / 160.0).max(1.0);
        for (k, ray) in cam.rays.iter().enumerate() {
            let mut c = if ray.dist.is_finite() {
                let wx = x + ray.fwd * cy - ray.left * sy;
                let wy = y + ray.fwd * sy + ray.left * cy;
                let surf = self.ground(wx, wy, ray, yaw);
                let h = (-ray.dist * inv_vis).exp();
                mix(atm.haze, surf, h)
            } else {
                self.sky(ray, yaw, cam.pixel_rad)
            };
            if atm.rain > 0.0 {
                let (u, v) = ((k % cam.width) as f32, (k / cam.width) as f32);
                let col = noise::fast_floor((u + 0.3 * v) / streak_w);
                let seg = noise::fast_floor(v / streak_len + hash_unit(col, 3, frame_key) * 4.0);
                let r = hash_unit(col, seg, frame_key);
                if r > 0.95 {
                    c = mix(c, [0.85, 0.87, 0.9], 0.15 * atm.rain);
                }
            }
            let i = 3 * k;
            img.data[i] = (c[0].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            img.data[i + 1] = (c[1].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            img.data[i + 2] = (c[2].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        }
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
                let Some(pr) = self.road.project_fast([wx, wy]) else {
                    return Surface::Roadside { dist_m: ray.dist };
                };
                let lat = pr.lateral_m;
                let dist_m = ray.dist;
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
    fn ground(&self, wx: f32, wy: f32, ray: &Ray, yaw: f32) -> Rgb {
        let foot = ray.foot_u.max(ray.foot_v);
        let atm = &self.atm;
        let Some(pr) = self.road.project_fast([wx, wy]) else {
            return mul(self.fields(wx, wy, foot), atm.light);
        };
        let (lat, s) = (pr.lateral_m, pr.s);
        let (sn, cs) = (pr.heading_rad - yaw).sin_cos();
        let (sn, cs) = (sn.abs(), cs.abs());
        let f_lat = cs * ray.foot_u + sn * ray.foot_v;
        let f_s = cs * ray.foot_v + sn * ray.foot_u;
        // Slightly ragged asphalt edges.
        let wob_l = 0.06 * noise::value1(s * 0.45, self.seed);
        let wob_r = 0.06 * noise::value1(s * 0.45, self.seed ^ 0x55);
        let (al, ar) = (self.asphalt.0 + wob_l, self.asphalt.1 + wob_r);
        let a = coverage(lat, f_lat, al, ar);
        let mut c = if a < 1.0 {
            let outside = self.roadside(wx, wy, lat, al, ar, foot, f_lat);
            if a > 0.0 {
                mix(outside, self.asphalt(wx, wy, lat, foot), a)
            } else {
                outside
            }
        } else {
            self.asphalt(wx, wy, lat, foot)
        };
        c = mul(c, atm.light);
        for line in &self.lines[..self.n_lines] {
            if lat + 0.5 * f_lat < line.lo || lat - 0.5 * f_lat > line.hi {
                continue;
            }
            let mut cov = coverage(lat, f_lat, line.lo, line.hi);
            if line.dashed {
                cov *= dash_coverage(s, f_s, self.dash_m, self.dash_period_m);
            }
            if self.wear > 0.0 {
                let w = value2(s * 0.8, lat * 4.0, self.seed ^ 0x77) * 0.5 + 0.5;
                cov *= 1.0 - self.wear * (w * w) * noise::octave_weight(1.2, f_s);
            }
            if cov > 0.0 {
                let paint = scale(
                    mul(line.rgb, atm.light),
                    atm.marking_boost * (1.0 - 0.25 * atm.wet),
                );
                c = mix(c, paint, cov);
            }
        }
        c
    }

    /// Asphalt colour (unlit).
    #[inline(always)]
    fn asphalt(&self, wx: f32, wy: f32, lat: f32, foot: f32) -> Rgb {
        const OCT: [(f32, f32); 4] = [(0.15, 0.5), (0.6, 0.3), (2.5, 0.3), (9.0, 0.35)];
        let n = fbm2(wx, wy, foot, self.seed ^ 0xa5, &OCT) * 0.35 * self.asphalt_texture;
        // Darker wheel tracks in each lane, worn by traffic.
        let mut tracks = 0.0;
        for &lc in &self.lane_centres {
            for off in [-0.8_f32, 0.8] {
                let d = (lat - lc - off) * (1.0 / 0.4);
                let b = (1.0 - d * d).max(0.0);
                tracks += b * b;
            }
        }
        let k = 1.0 + n - 0.07 * tracks;
        let mut c = scale(self.asphalt_rgb, k);
        let wet = self.atm.wet;
        if wet > 0.0 {
            c = mix(scale(c, 1.0 - 0.4 * wet), self.atm.sky_horizon, 0.10 * wet);
        }
        c
    }

    /// What lies outside the asphalt at lateral offset `lat` (unlit): shoulder, verge strip,
    /// fields.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn roadside(&self, wx: f32, wy: f32, lat: f32, al: f32, ar: f32, foot: f32, f_lat: f32) -> Rgb {
        let sh = self.shoulder_m;
        let edge_gap = if lat < al { al - lat } else { lat - ar };
        let soft = f_lat + 0.4;
        let strip = coverage(edge_gap, soft, -1.0, sh + self.verge_m);
        let mut c = if strip < 1.0 {
            self.fields(wx, wy, foot)
        } else {
            [0.0; 3]
        };
        if strip > 0.0 {
            let v = self.material(self.verge_kind, wx, wy, foot, 0.85);
            c = if strip < 1.0 { mix(c, v, strip) } else { v };
        }
        if sh > 0.0 {
            let cov = coverage(edge_gap, f_lat, -1.0, sh);
            if cov > 0.0 {
                let s = self.material(self.shoulder_kind, wx, wy, foot, 1.0);
                c = mix(c, scale(s, 0.95), cov);
            }
        }
        c
    }

    /// A ground material's colour (unlit); `tone` darkens or lightens it.
    #[inline(always)]
    fn material(&self, kind: Verge, wx: f32, wy: f32, foot: f32, tone: f32) -> Rgb {
        match kind {
            Verge::Grass => {
                const OCT: [(f32, f32); 3] = [(0.3, 0.5), (1.2, 0.35), (5.0, 0.3)];
                let n = fbm2(wx, wy, foot, self.seed ^ 0x31, &OCT);
                let hue = value2(wx * 0.3, wy * 0.3, self.seed ^ 0x34);
                let c = mix([0.30, 0.46, 0.17], [0.40, 0.46, 0.20], 0.5 + 0.5 * hue);
                scale(c, tone * (1.0 + 0.4 * n))
            }
            Verge::Gravel => {
                const OCT: [(f32, f32); 3] = [(0.1, 0.6), (0.5, 0.3), (3.0, 0.25)];
                let n = fbm2(wx, wy, foot, self.seed ^ 0x32, &OCT);
                scale(self.shoulder_rgb_of(kind), tone * (1.0 + 0.28 * n))
            }
            Verge::Dirt => {
                const OCT: [(f32, f32); 3] = [(0.3, 0.4), (1.5, 0.4), (6.0, 0.3)];
                let n = fbm2(wx, wy, foot, self.seed ^ 0x33, &OCT);
                scale(self.shoulder_rgb_of(kind), tone * (1.0 + 0.3 * n))
            }
        }
    }

    fn shoulder_rgb_of(&self, kind: Verge) -> Rgb {
        if kind == self.shoulder_kind {
            self.shoulder_rgb
        } else {
            ground_rgb(kind)
        }
    }

    /// The countryside beyond the verge: a patchwork of fields (grass, crops, stubble)
    /// bounded by dark hedgerows (unlit).
    #[inline(always)]
    fn fields(&self, wx: f32, wy: f32, foot: f32) -> Rgb {
        const OCT: [(f32, f32); 3] = [(0.4, 0.45), (2.0, 0.4), (7.0, 0.3)];
        const PALETTE: [Rgb; 5] = [
            [0.27, 0.42, 0.15],
            [0.36, 0.47, 0.18],
            [0.20, 0.33, 0.12],
            [0.52, 0.46, 0.24],
            [0.42, 0.36, 0.22],
        ];
        let (ca, sa) = self.field_axes;
        let u = wx * ca + wy * sa + 1000.0;
        let v = -wx * sa + wy * ca + 1000.0;
        let (cu, cv) = (
            noise::fast_floor(u * (1.0 / 70.0)),
            noise::fast_floor(v * (1.0 / 45.0)),
        );
        let h = noise::hash2(cu, cv, self.seed ^ 0x43);
        let mut base = PALETTE[(h % 5) as usize];
        let k = 0.9 + 0.2 * ((h >> 8) & 0xff) as f32 / 255.0;
        base = scale(base, k);
        let n = fbm2(wx, wy, foot, self.seed ^ 0x41, &OCT);
        let mut c = scale(base, 1.0 + 0.3 * n);
        // Hedgerows along the field boundaries, box-filtered over the footprint.
        let du = (u - 70.0 * cu as f32).min(70.0 * (cu + 1) as f32 - u);
        let dv = (v - 45.0 * cv as f32).min(45.0 * (cv + 1) as f32 - v);
        let hedge = coverage(du.min(dv), foot, -1.0, 1.0);
        if hedge > 0.0 {
            c = mix(c, [0.10, 0.19, 0.07], hedge * 0.9);
        }
        c
    }

    /// The sky (and distant tree line) in the direction of `ray`.
    #[inline(always)]
    fn sky(&self, ray: &Ray, yaw: f32, pixel_rad: f32) -> Rgb {
        let atm = &self.atm;
        let elev = ray.elev;
        let t = (elev * (1.0 / 0.6)).clamp(0.0, 1.0).sqrt();
        let mut c = mix(atm.sky_horizon, atm.sky_zenith, t);
        let az = yaw + ray.az;
        let (sa, ca) = az.sin_cos();
        if atm.cloud_cover > 0.0 {
            // Clouds on a plane overhead: perspective compresses them towards the horizon.
            let r = 1.0 / (elev + 0.08);
            let (px, py) = (ca * r * 2.0, sa * r * 2.0);
            let n = value2(px, py, self.seed ^ 0x61) * 0.6
                + value2(px * 2.7, py * 2.7, self.seed ^ 0x62) * 0.4;
            let d = 0.5 + 0.5 * n - (1.0 - atm.cloud_cover);
            let cl = (d * 3.0 + 0.5).clamp(0.0, 1.0);
            c = mix(c, atm.cloud, cl * (1.0 - (-elev * 12.0).exp() * 0.5));
        }
        // Trees and hills on the horizon, at infinity (periodic in azimuth).
        let hill = 0.012
            + 0.030 * (0.5 + 0.5 * value2(ca * 2.5, sa * 2.5, self.seed ^ 0x71))
            + 0.012 * value2(ca * 14.0, sa * 14.0, self.seed ^ 0x72);
        let cov = ((hill - elev) / pixel_rad + 0.5).clamp(0.0, 1.0);
        if cov > 0.0 {
            let tree = mix(atm.hills, atm.haze, 0.35);
            c = mix(c, tree, cov);
        }
        c
    }
}
