//! The camera view: an RGB [`Image`] drawn with half-block cells (`▀`, foreground = the upper
//! pixel, background = the lower one) in true colour, scaled to fit its area with the
//! image's aspect ratio kept (a box filter when shrinking, nearest pixel when enlarging).

use l2d_vehicle::Image;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Color;
use ratatui::widgets::Widget;

/// Draws an [`Image`] into an area, centred. Draws nothing for an empty or malformed image.
#[derive(Clone, Copy, Debug)]
pub struct CameraView<'a> {
    image: &'a Image,
    dim: bool,
}

impl<'a> CameraView<'a> {
    /// A view of `image`.
    pub fn new(image: &'a Image) -> Self {
        Self { image, dim: false }
    }

    /// Draw at half brightness (an old frame, not live).
    pub fn dim(mut self, dim: bool) -> Self {
        self.dim = dim;
        self
    }

    /// The cells `(columns, rows)` the image takes in an area of `width`×`height` cells.
    pub fn fitted_size(image: &Image, width: u16, height: u16) -> (u16, u16) {
        let (w, h) = fitted_pixels(image, width, height);
        (w, h.div_ceil(2))
    }
}

/// The scaled image's size in pixels (one cell = 1×2 pixels).
fn fitted_pixels(image: &Image, width: u16, height: u16) -> (u16, u16) {
    if image.width == 0 || image.height == 0 || width == 0 || height == 0 {
        return (0, 0);
    }
    let rows = f64::from(height) * 2.0;
    let scale = (f64::from(width) / image.width as f64).min(rows / image.height as f64);
    let w = ((image.width as f64 * scale).floor() as u16).clamp(1, width);
    let h = ((image.height as f64 * scale).floor() as u16).clamp(1, height * 2);
    (w, h)
}

impl Widget for CameraView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let img = self.image;
        if img.data.len() < img.width * img.height * 3 {
            return;
        }
        let (out_w, out_h) = fitted_pixels(img, area.width, area.height);
        if out_w == 0 || out_h == 0 {
            return;
        }
        let rows = out_h.div_ceil(2);
        let x0 = area.x + (area.width - out_w) / 2;
        let y0 = area.y + (area.height - rows) / 2;
        let colour = |rgb: [u8; 3]| {
            let [r, g, b] = if self.dim { rgb.map(|c| c / 2) } else { rgb };
            Color::Rgb(r, g, b)
        };
        for cy in 0..rows {
            for cx in 0..out_w {
                let upper = sample(img, cx, 2 * cy, out_w, out_h);
                let lower = (2 * cy + 1 < out_h).then(|| sample(img, cx, 2 * cy + 1, out_w, out_h));
                if let Some(cell) = buf.cell_mut((x0 + cx, y0 + cy)) {
                    cell.set_char('▀').set_fg(colour(upper));
                    cell.set_bg(lower.map_or(Color::Reset, colour));
                }
            }
        }
    }
}

/// The mean colour of the source pixels under output pixel `(px, py)` of an
/// `out_w`×`out_h` rendering.
fn sample(img: &Image, px: u16, py: u16, out_w: u16, out_h: u16) -> [u8; 3] {
    let span = |p: u16, out: u16, len: usize| {
        let lo = usize::from(p) * len / usize::from(out);
        let hi = (usize::from(p + 1) * len / usize::from(out)).clamp(lo + 1, len);
        lo..hi
    };
    let (xs, ys) = (span(px, out_w, img.width), span(py, out_h, img.height));
    let mut sum = [0u32; 3];
    let mut n = 0u32;
    for y in ys {
        for x in xs.clone() {
            let p = img.pixel(x, y);
            for c in 0..3 {
                sum[c] += u32::from(p[c]);
            }
            n += 1;
        }
    }
    sum.map(|s| (s / n.max(1)) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4×4 image: top half red, bottom half blue.
    fn two_tone() -> Image {
        let mut img = Image::new(4, 4);
        for y in 0..4 {
            for x in 0..4 {
                let i = (y * 4 + x) * 3;
                let rgb = if y < 2 { [255, 0, 0] } else { [0, 0, 255] };
                img.data[i..i + 3].copy_from_slice(&rgb);
            }
        }
        img
    }

    #[test]
    fn half_blocks_carry_the_upper_pixel_in_fg_and_the_lower_in_bg() {
        let img = two_tone();
        // 4 columns × 2 rows hold 4×4 pixels exactly.
        let mut buf = Buffer::empty(Rect::new(0, 0, 4, 2));
        CameraView::new(&img).render(buf.area, &mut buf);
        let top = &buf[(1, 0)];
        assert_eq!(top.symbol(), "▀");
        assert_eq!(top.fg, Color::Rgb(255, 0, 0));
        assert_eq!(top.bg, Color::Rgb(255, 0, 0));
        let bottom = &buf[(1, 1)];
        assert_eq!(
            (bottom.fg, bottom.bg),
            (Color::Rgb(0, 0, 255), Color::Rgb(0, 0, 255))
        );
    }

    #[test]
    fn the_image_is_scaled_to_fit_and_keeps_its_aspect_ratio() {
        let img = Image::new(64, 64);
        // A wide area: the height limits (10 rows = 20 pixels), so 20 columns, centred.
        assert_eq!(CameraView::fitted_size(&img, 50, 10), (20, 10));
        // A tall area: the width limits.
        assert_eq!(CameraView::fitted_size(&img, 16, 30), (16, 8));
        let mut buf = Buffer::empty(Rect::new(0, 0, 50, 10));
        CameraView::new(&two_tone()).render(buf.area, &mut buf);
        assert_eq!(
            buf[(14, 0)].symbol(),
            " ",
            "left of the centred image stays empty"
        );
        assert_eq!(buf[(15, 0)].symbol(), "▀");
        assert_eq!(buf[(34, 9)].symbol(), "▀");
        assert_eq!(buf[(35, 9)].symbol(), " ");
    }

    #[test]
    fn shrinking_averages_the_pixels() {
        // 2×2 image: black and white columns; shrunk to one pixel column it is grey.
        let img = Image {
            width: 2,
            height: 2,
            data: vec![0, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255],
        };
        assert_eq!(sample(&img, 0, 0, 1, 1), [127, 127, 127]);
    }

    #[test]
    fn a_malformed_image_draws_nothing() {
        let img = Image {
            width: 8,
            height: 8,
            data: vec![0; 10],
        };
        let mut buf = Buffer::empty(Rect::new(0, 0, 8, 4));
        CameraView::new(&img).render(buf.area, &mut buf);
        assert!(buf.content().iter().all(|c| c.symbol() == " "));
    }
}
