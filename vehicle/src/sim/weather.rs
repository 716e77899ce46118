//! Light and weather: the [`Weather`] a road is driven in and the [`Atmosphere`] the renderer
//! derives from it (sky colours, light, distance haze, wetness, rain streaks).

use std::fmt;
use std::str::FromStr;

use rand::RngExt;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::noise::mix64;

/// The light and weather of a drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weather {
    /// Sunshine, blue sky, strong contrast.
    Clear,
    /// Grey sky, flat light.
    Overcast,
    /// Low warm light, dark ground, orange-to-blue sky.
    Dusk,
    /// Distance haze: the road fades into grey after a few tens of metres.
    Fog,
    /// Dark sky, wet asphalt, rain streaks and some haze.
    Rain,
}

impl Weather {
    /// Every weather, in the order of its documentation.
    pub const ALL: [Weather; 5] = [
        Weather::Clear,
        Weather::Overcast,
        Weather::Dusk,
        Weather::Fog,
        Weather::Rain,
    ];

    /// The snake_case name (`clear`, `overcast`, `dusk`, `fog`, `rain`).
    pub fn name(&self) -> &'static str {
        match self {
            Weather::Clear => "clear",
            Weather::Overcast => "overcast",
            Weather::Dusk => "dusk",
            Weather::Fog => "fog",
            Weather::Rain => "rain",
        }
    }

    /// The weather a seed chooses (clear is the most common, fog and rain the rarest).
    pub fn from_seed(seed: u64) -> Weather {
        let mut rng = Pcg64Mcg::seed_from_u64(mix64(seed, 0x5745_4154));
        let u: f32 = rng.random();
        match u {
            u if u < 0.35 => Weather::Clear,
            u if u < 0.60 => Weather::Overcast,
            u if u < 0.75 => Weather::Dusk,
            u if u < 0.87 => Weather::Fog,
            _ => Weather::Rain,
        }
    }
}

impl fmt::Display for Weather {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A weather name that is not one of [`Weather::ALL`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown weather '{0}' (valid: clear, overcast, dusk, fog, rain)")]
pub struct ParseWeatherError(pub String);

impl FromStr for Weather {
    type Err = ParseWeatherError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Weather::ALL
            .into_iter()
            .find(|w| w.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| ParseWeatherError(s.to_string()))
    }
}

/// An RGB colour, components in [0, 1] (display-referred, like the 8-bit output).
pub type Rgb = [f32; 3];

/// What the renderer needs to know about light and weather.
#[derive(Clone, Debug, PartialEq)]
pub struct Atmosphere {
    /// The weather this was made from.
    pub weather: Weather,
    /// Sky colour straight up.
    pub sky_zenith: Rgb,
    /// Sky colour at the horizon.
    pub sky_horizon: Rgb,
    /// Colour of clouds.
    pub cloud: Rgb,
    /// Fraction of the sky covered by clouds, 0..1.
    pub cloud_cover: f32,
    /// Light on the ground, multiplying surface colours.
    pub light: Rgb,
    /// Colour distant things fade into.
    pub haze: Rgb,
    /// Distance at which the haze has covered 63 % of a surface, metres.
    pub visibility_m: f32,
    /// Wetness of the ground, 0 (dry) .. 1 (soaked).
    pub wet: f32,
    /// Strength of rain streaks on the image, 0..1.
    pub rain: f32,
    /// Colour of the distant tree line and hills on the horizon.
    pub hills: Rgb,
    /// How much lane markings glow beyond the ground light (retro-reflection at dusk).
    pub marking_boost: f32,
}

impl Atmosphere {
    /// The atmosphere of `weather`, with small seeded variations of light and colour.
    pub fn new(weather: Weather, seed: u64) -> Atmosphere {
        let mut rng = Pcg64Mcg::seed_from_u64(mix64(seed, 0x4154_4d4f));
        let mut jitter =
            |base: f32, spread: f32| base * (1.0 + spread * (rng.random::<f32>() * 2.0 - 1.0));
        let bright = jitter(1.0, 0.08);
        let cover = jitter(1.0, 0.5);
        let vis = jitter(1.0, 0.25);
        let scale = |c: Rgb, k: f32| [c[0] * k, c[1] * k, c[2] * k];
        match weather {
            Weather::Clear => Atmosphere {
                weather,
                sky_zenith: [0.25, 0.45, 0.80],
                sky_horizon: [0.68, 0.80, 0.93],
                cloud: [0.96, 0.96, 0.97],
                cloud_cover: (0.25 * cover).min(0.6),
                light: scale([1.05, 1.02, 0.95], bright),
                haze: [0.72, 0.80, 0.90],
                visibility_m: 900.0 * vis,
                wet: 0.0,
                rain: 0.0,
                hills: [0.20, 0.30, 0.22],
                marking_boost: 1.0,
            },
            Weather::Overcast => Atmosphere {
                weather,
                sky_zenith: [0.58, 0.60, 0.63],
                sky_horizon: [0.76, 0.77, 0.78],
                cloud: [0.66, 0.67, 0.69],
                cloud_cover: 0.85,
                light: scale([0.80, 0.81, 0.83], bright),
                haze: [0.74, 0.75, 0.77],
                visibility_m: 450.0 * vis,
                wet: 0.1,
                rain: 0.0,
                hills: [0.30, 0.35, 0.32],
                marking_boost: 1.0,
            },
            Weather::Dusk => Atmosphere {
                weather,
                sky_zenith: [0.16, 0.18, 0.38],
                sky_horizon: [0.95, 0.55, 0.30],
                cloud: [0.55, 0.32, 0.35],
                cloud_cover: (0.35 * cover).min(0.7),
                light: scale([0.62, 0.47, 0.40], bright),
                haze: [0.62, 0.45, 0.40],
                visibility_m: 500.0 * vis,
                wet: 0.0,
                rain: 0.0,
                hills: [0.12, 0.10, 0.14],
                marking_boost: 1.35,
            },
            Weather::Fog => Atmosphere {
                weather,
                sky_zenith: [0.80, 0.81, 0.82],
                sky_horizon: [0.82, 0.83, 0.84],
                cloud: [0.80, 0.81, 0.82],
                cloud_cover: 0.0,
                light: scale([0.84, 0.85, 0.86], bright),
                haze: [0.80, 0.81, 0.82],
                visibility_m: 28.0 * vis,
                wet: 0.2,
                rain: 0.0,
                hills: [0.80, 0.81, 0.82],
                marking_boost: 1.1,
            },
            Weather::Rain => Atmosphere {
                weather,
                sky_zenith: [0.36, 0.38, 0.42],
                sky_horizon: [0.55, 0.57, 0.60],
                cloud: [0.42, 0.43, 0.46],
                cloud_cover: 0.95,
                light: scale([0.62, 0.64, 0.68], bright),
                haze: [0.52, 0.54, 0.57],
                visibility_m: 110.0 * vis,
                wet: 1.0,
                rain: 1.0,
                hills: [0.40, 0.42, 0.45],
                marking_boost: 1.15,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weather_parses_names_and_reports_valid_values() {
        for w in Weather::ALL {
            assert_eq!(w.name().parse::<Weather>().unwrap(), w);
            assert_eq!(
                serde_json::to_string(&w).unwrap(),
                format!("\"{}\"", w.name())
            );
        }
        assert_eq!("Fog".parse::<Weather>().unwrap(), Weather::Fog);
        let e = "snow".parse::<Weather>().unwrap_err().to_string();
        assert_eq!(
            e,
            "unknown weather 'snow' (valid: clear, overcast, dusk, fog, rain)"
        );
        assert!(!e.contains('\n'));
    }

    #[test]
    fn seeds_choose_every_weather() {
        let mut seen = std::collections::HashSet::new();
        for s in 0..200 {
            seen.insert(Weather::from_seed(s));
        }
        assert_eq!(seen.len(), 5);
    }
}
