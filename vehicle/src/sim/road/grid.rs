//! The lookup grid of a road's polyline: per 1 m cell the segment nearest its centre, so
//! that a world point near the road finds its segment in one load.

use super::{GridParts, Seg};
use crate::sim::noise::fast_floor;

/// Grid cell size of the nearest-segment lookup, metres.
const CELL_M: f32 = 1.0;

#[derive(Clone, Debug)]
pub(super) struct Grid {
    x0: f32,
    y0: f32,
    nx: usize,
    ny: usize,
    /// Per cell, the segment nearest to its centre if within reach, else `u32::MAX`.
    cells: Vec<u32>,
    /// Distance from the lane centre covered by the grid, metres.
    pub(super) band_m: f32,
}

impl Grid {
    pub(super) fn build(px: &[f32], py: &[f32], segs: &[Seg], band_m: f32) -> Grid {
        let reach = band_m + CELL_M * std::f32::consts::FRAC_1_SQRT_2;
        let margin = reach + 2.0 * CELL_M;
        let min_x = px.iter().cloned().fold(f32::INFINITY, f32::min) - margin;
        let min_y = py.iter().cloned().fold(f32::INFINITY, f32::min) - margin;
        let max_x = px.iter().cloned().fold(f32::NEG_INFINITY, f32::max) + margin;
        let max_y = py.iter().cloned().fold(f32::NEG_INFINITY, f32::max) + margin;
        let nx = ((max_x - min_x) / CELL_M).ceil() as usize + 1;
        let ny = ((max_y - min_y) / CELL_M).ceil() as usize + 1;
        let mut best = vec![f32::INFINITY; nx * ny];
        let mut cells = vec![u32::MAX; nx * ny];
        let r2 = reach * reach;
        for (i, g) in segs.iter().enumerate() {
            let (ax, ay) = (px[i], py[i]);
            let (bx, by) = (px[i + 1], py[i + 1]);
            let cx0 = (((ax.min(bx) - reach - min_x) / CELL_M).floor().max(0.0)) as usize;
            let cx1 = ((((ax.max(bx) + reach - min_x) / CELL_M).ceil()) as usize).min(nx - 1);
            let cy0 = (((ay.min(by) - reach - min_y) / CELL_M).floor().max(0.0)) as usize;
            let cy1 = ((((ay.max(by) + reach - min_y) / CELL_M).ceil()) as usize).min(ny - 1);
            for cy in cy0..=cy1 {
                let y = min_y + (cy as f32 + 0.5) * CELL_M;
                for cx in cx0..=cx1 {
                    let x = min_x + (cx as f32 + 0.5) * CELL_M;
                    let (dx, dy) = (x - ax, y - ay);
                    let t = (dx * g.ux + dy * g.uy).clamp(0.0, g.len);
                    let (ex, ey) = (dx - t * g.ux, dy - t * g.uy);
                    let d2 = ex * ex + ey * ey;
                    let k = cy * nx + cx;
                    if d2 <= r2 && d2 < best[k] {
                        best[k] = d2;
                        cells[k] = i as u32;
                    }
                }
            }
        }
        Grid {
            x0: min_x,
            y0: min_y,
            nx,
            ny,
            cells,
            band_m,
        }
    }

    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(super) fn parts(&self) -> GridParts<'_> {
        debug_assert_eq!(CELL_M, 1.0);
        GridParts {
            x0: self.x0,
            y0: self.y0,
            nx: self.nx,
            ny: self.ny,
            cells: &self.cells,
        }
    }

    #[inline(always)]
    pub(super) fn lookup(&self, x: f32, y: f32) -> Option<u32> {
        let cx = fast_floor((x - self.x0) * (1.0 / CELL_M));
        let cy = fast_floor((y - self.y0) * (1.0 / CELL_M));
        // Negative cells wrap to huge unsigned values and fail the bounds test.
        if (cx as u32 as usize) >= self.nx || (cy as u32 as usize) >= self.ny {
            return None;
        }
        let v = self.cells[cy as usize * self.nx + cx as usize];
        (v != u32::MAX).then_some(v)
    }
}
