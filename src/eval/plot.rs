//! `l2d eval`'s learning-curve plot, drawn into an RGB image with a built-in 5×7 pixel font
//! (no plotting or font dependency): test distance before the first disengagement against
//! the training episodes done, one line per learner and seed.

use l2d_vehicle::Image;

/// One line of the plot.
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Colour.
    pub rgb: [u8; 3],
    /// Points `(training episodes, metres)`.
    pub points: Vec<(f64, f64)>,
}

/// The plot's size, pixels.
pub const WIDTH: usize = 960;
/// The plot's size, pixels.
pub const HEIGHT: usize = 560;

const LEFT: usize = 80;
const RIGHT: usize = 24;
const TOP: usize = 56;
const BOTTOM: usize = 64;

struct Canvas {
    img: Image,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Canvas {
        let mut img = Image::new(w, h);
        img.data.fill(255);
        Canvas { img }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.img.width && (y as usize) < self.img.height {
            let i = (y as usize * self.img.width + x as usize) * 3;
            self.img.data[i..i + 3].copy_from_slice(&c);
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// A line `t` pixels thick.
    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), t: i64, c: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
        for k in 0..=n {
            let f = k as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * f, y0 + (y1 - y0) * f);
            self.rect(x.round() as i64 - t / 2, y.round() as i64 - t / 2, t, t, c);
        }
    }

    /// Text with its top-left corner at `(x, y)`, each font pixel `s`×`s`.
    fn text(&mut self, x: i64, y: i64, s: i64, text: &str, c: [u8; 3]) {
        for (i, ch) in text.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        self.rect(x + (i as i64 * 6 + col) * s, y + row as i64 * s, s, s, c);
                    }
                }
            }
        }
    }
}

/// Pixel width of `text` at scale `s`.
fn text_width(text: &str, s: i64) -> i64 {
    (text.chars().count() as i64 * 6 - 1).max(0) * s
}

/// A round tick step giving about `n` ticks over `0..max`.
fn tick_step(max: f64, n: f64) -> f64 {
    let raw = (max / n).max(1e-9);
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

/// Draw the learning curves: x from 0 to the largest episode count, y from 0 to `y_max`
/// metres (the route's length).
pub fn draw(series: &[Series], y_max: f64, title: &str, x_label: &str) -> Image {
    let mut c = Canvas::new(WIDTH, HEIGHT);
    let (pw, ph) = (
        (WIDTH - LEFT - RIGHT) as f64,
        (HEIGHT - TOP - BOTTOM) as f64,
    );
    let x_max = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .fold(1.0f64, f64::max)
        .ceil();
    let y_max = y_max.max(1.0);
    let px = |x: f64| LEFT as f64 + x / x_max * pw;
    let py = |y: f64| TOP as f64 + ph - y.clamp(0.0, y_max) / y_max * ph;
    let (grid, axis, ink) = ([225, 225, 225], [60, 60, 60], [30, 30, 30]);
    // grid and ticks
    let ys = tick_step(y_max, 5.0);
    let mut v = 0.0;
    while v <= y_max + 1e-9 {
        c.line((px(0.0), py(v)), (px(x_max), py(v)), 1, grid);
        let l = format!("{v:.0}");
        c.text(
            LEFT as i64 - 10 - text_width(&l, 2),
            py(v) as i64 - 7,
            2,
            &l,
            ink,
        );
        v += ys;
    }
    let xs = tick_step(x_max, 10.0).max(1.0);
    let mut v = 0.0;
    while v <= x_max + 1e-9 {
        c.line((px(v), py(0.0)), (px(v), py(y_max)), 1, grid);
        let l = format!("{v:.0}");
        c.text(
            px(v) as i64 - text_width(&l, 2) / 2,
            (TOP as f64 + ph) as i64 + 10,
            2,
            &l,
            ink,
        );
        v += xs;
    }
    c.line((px(0.0), py(0.0)), (px(x_max), py(0.0)), 2, axis);
    c.line((px(0.0), py(0.0)), (px(0.0), py(y_max)), 2, axis);
    c.text(LEFT as i64, 14, 2, title, ink);
    c.text(
        LEFT as i64 + (pw as i64 - text_width(x_label, 2)) / 2,
        HEIGHT as i64 - 26,
        2,
        x_label,
        ink,
    );
    // the curves
    for s in series {
        for w in s.points.windows(2) {
            c.line((px(w[0].0), py(w[0].1)), (px(w[1].0), py(w[1].1)), 2, s.rgb);
        }
        for p in &s.points {
            c.rect(px(p.0) as i64 - 3, py(p.1) as i64 - 3, 7, 7, s.rgb);
        }
    }
    // legend: inside the plot, in the corner that hides the fewest points
    let (lw, lh) = (
        series
            .iter()
            .map(|s| text_width(&s.label, 2) + 30)
            .max()
            .unwrap_or(0)
            + 12,
        22 * series.len() as i64 + 10,
    );
    let (left, right) = (LEFT as i64 + 12, (LEFT as f64 + pw) as i64 - 12 - lw);
    let (top, bottom) = (TOP as i64 + 12, (TOP as f64 + ph) as i64 - 12 - lh);
    // points along every curve segment (its ends and 9 between)
    let along: Vec<(i64, i64)> = series
        .iter()
        .flat_map(|s| s.points.windows(2))
        .flat_map(|w| {
            (0..=10).map(move |k| {
                let t = f64::from(k) / 10.0;
                let (x, y) = (
                    w[0].0 + t * (w[1].0 - w[0].0),
                    w[0].1 + t * (w[1].1 - w[0].1),
                );
                (px(x) as i64, py(y) as i64)
            })
        })
        .collect();
    let hidden = |(x0, y0): (i64, i64)| {
        along
            .iter()
            .filter(|&&(x, y)| (x0 - 8..=x0 + lw).contains(&x) && (y0 - 8..=y0 + lh).contains(&y))
            .count()
    };
    let (lx, mut ly) = [(right, bottom), (right, top), (left, top), (left, bottom)]
        .into_iter()
        .min_by_key(|&corner| hidden(corner))
        .expect("four corners");
    c.rect(lx - 8, ly - 8, lw, lh, [255, 255, 255]);
    for s in series {
        c.rect(lx, ly + 4, 20, 6, s.rgb);
        c.text(lx + 28, ly, 2, &s.label, ink);
        ly += 22;
    }
    c.img
}

/// The 5×7 glyph of `ch` (upper case for letters), one byte per row, bit 4 leftmost.
fn glyph(ch: char) -> [u8; 7] {
    let rows: [&str; 7] = match ch.to_ascii_uppercase() {
        'A' => [
            "01110", "10001", "10001", "11111", "10001", "10001", "10001",
        ],
        'B' => [
            "11110", "10001", "10001", "11110", "10001", "10001", "11110",
        ],
        'C' => [
            "01110", "10001", "10000", "10000", "10000", "10001", "01110",
        ],
        'D' => [
            "11100", "10010", "10001", "10001", "10001", "10010", "11100",
        ],
        'E' => [
            "11111", "10000", "10000", "11110", "10000", "10000", "11111",
        ],
        'F' => [
            "11111", "10000", "10000", "11110", "10000", "10000", "10000",
        ],
        'G' => [
            "01110", "10001", "10000", "10111", "10001", "10001", "01111",
        ],
        'H' => [
            "10001", "10001", "10001", "11111", "10001", "10001", "10001",
        ],
        'I' => [
            "01110", "00100", "00100", "00100", "00100", "00100", "01110",
        ],
        'J' => [
            "00111", "00010", "00010", "00010", "00010", "10010", "01100",
        ],
        'K' => [
            "10001", "10010", "10100", "11000", "10100", "10010", "10001",
        ],
        'L' => [
            "10000", "10000", "10000", "10000", "10000", "10000", "11111",
        ],
        'M' => [
            "10001", "11011", "10101", "10101", "10001", "10001", "10001",
        ],
        'N' => [
            "10001", "10001", "11001", "10101", "10011", "10001", "10001",
        ],
        'O' => [
            "01110", "10001", "10001", "10001", "10001", "10001", "01110",
        ],
        'P' => [
            "11110", "10001", "10001", "11110", "10000", "10000", "10000",
        ],
        'Q' => [
            "01110", "10001", "10001", "10001", "10101", "10010", "01101",
        ],
        'R' => [
            "11110", "10001", "10001", "11110", "10100", "10010", "10001",
        ],
        'S' => [
            "01111", "10000", "10000", "01110", "00001", "00001", "11110",
        ],
        'T' => [
            "11111", "00100", "00100", "00100", "00100", "00100", "00100",
        ],
        'U' => [
            "10001", "10001", "10001", "10001", "10001", "10001", "01110",
        ],
        'V' => [
            "10001", "10001", "10001", "10001", "10001", "01010", "00100",
        ],
        'W' => [
            "10001", "10001", "10001", "10101", "10101", "10101", "01010",
        ],
        'X' => [
            "10001", "10001", "01010", "00100", "01010", "10001", "10001",
        ],
        'Y' => [
            "10001", "10001", "10001", "01010", "00100", "00100", "00100",
        ],
        'Z' => [
            "11111", "00001", "00010", "00100", "01000", "10000", "11111",
        ],
        '0' => [
            "01110", "10001", "10011", "10101", "11001", "10001", "01110",
        ],
        '1' => [
            "00100", "01100", "00100", "00100", "00100", "00100", "01110",
        ],
        '2' => [
            "01110", "10001", "00001", "00010", "00100", "01000", "11111",
        ],
        '3' => [
            "11111", "00010", "00100", "00010", "00001", "10001", "01110",
        ],
        '4' => [
            "00010", "00110", "01010", "10010", "11111", "00010", "00010",
        ],
        '5' => [
            "11111", "10000", "11110", "00001", "00001", "10001", "01110",
        ],
        '6' => [
            "00110", "01000", "10000", "11110", "10001", "10001", "01110",
        ],
        '7' => [
            "11111", "00001", "00010", "00100", "01000", "01000", "01000",
        ],
        '8' => [
            "01110", "10001", "10001", "01110", "10001", "10001", "01110",
        ],
        '9' => [
            "01110", "10001", "10001", "01111", "00001", "00010", "01100",
        ],
        '(' => [
            "00010", "00100", "01000", "01000", "01000", "00100", "00010",
        ],
        ')' => [
            "01000", "00100", "00010", "00010", "00010", "00100", "01000",
        ],
        '.' => [
            "00000", "00000", "00000", "00000", "00000", "01100", "01100",
        ],
        ',' => [
            "00000", "00000", "00000", "00000", "01100", "00100", "01000",
        ],
        '-' => [
            "00000", "00000", "00000", "11111", "00000", "00000", "00000",
        ],
        ':' => [
            "00000", "01100", "01100", "00000", "01100", "01100", "00000",
        ],
        '/' => [
            "00000", "00001", "00010", "00100", "01000", "10000", "00000",
        ],
        '=' => [
            "00000", "00000", "11111", "00000", "11111", "00000", "00000",
        ],
        _ => ["00000"; 7],
    };
    let mut g = [0u8; 7];
    for (i, r) in rows.iter().enumerate() {
        g[i] = u8::from_str_radix(r, 2).unwrap_or(0);
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_land_where_their_values_say() {
        let red = [200, 0, 0];
        let img = draw(
            &[Series {
                label: "pixels seed 1".into(),
                rgb: red,
                points: vec![(1.0, 0.0), (10.0, 250.0)],
            }],
            250.0,
            "test",
            "episodes",
        );
        assert_eq!((img.width, img.height), (WIDTH, HEIGHT));
        let at = |x: f64, y: f64| {
            let (pw, ph) = (
                (WIDTH - LEFT - RIGHT) as f64,
                (HEIGHT - TOP - BOTTOM) as f64,
            );
            let px = (LEFT as f64 + x / 10.0 * pw).round() as usize;
            let py = (TOP as f64 + ph - y / 250.0 * ph).round() as usize;
            img.pixel(px, py)
        };
        assert_eq!(at(10.0, 250.0), red);
        assert_eq!(at(5.5, 125.0), red, "the line passes through the midpoint");
        assert_ne!(at(5.5, 200.0), red);
        assert_eq!(tick_step(250.0, 5.0), 50.0);
        assert_eq!(tick_step(37.0, 10.0), 5.0);
    }
}
