//! Per-pixel shading near the robot: exact-area coverage of the tag's cell edges, the
//! supersampled silhouette (plate outline, sides, contact shadow) and the ground.

use super::geometry::{
    hom3, mul2, plane_jacobian, row, segment_hits_square, segment_hits_square_lane, PoseGeom,
};
use super::{Renderer, FINE_SUPERSAMPLE};
use crate::camera::coverage;
use crate::camera::params::Antialias;
use crate::camera::texture::{floor_i32, floor_i32_finite, CHUNK};

/// Cell-edge pixels evaluated together by [`Renderer::tag_edges`] (one AVX2 vector).
const EDGE_LANES: usize = 8;

/// Samples evaluated together by [`Renderer::supersample`] (two AVX2 vectors).
const SAMPLE_LANES: usize = 16;

/// Samples per axis at most: [`crate::camera::params::RenderSettings`] validates
/// `supersample` to at most 16, and [`FINE_SUPERSAMPLE`] is below it.
const MAX_SAMPLES: usize = 16;
const _: () = assert!(FINE_SUPERSAMPLE as usize <= MAX_SAMPLES);

/// The point samples of an `n x n` supersampled pixel: offsets from the pixel centre in
/// pixel units, in summation order (row by row), in blocks of [`SAMPLE_LANES`]; the last
/// block is padded with the centre (computed, never summed).
pub(super) struct SampleGrid {
    n: u32,
    /// `[x offsets, y offsets]` per block.
    blocks: Vec<[[f32; SAMPLE_LANES]; 2]>,
}

impl SampleGrid {
    pub(super) fn new(n: u32) -> Self {
        let count = (n * n) as usize;
        let mut blocks = vec![[[0.0f32; SAMPLE_LANES]; 2]; count.div_ceil(SAMPLE_LANES)];
        let step = 1.0 / n as f32;
        for k in 0..count {
            let (iy, ix) = (k as u32 / n, k as u32 % n);
            // The same expressions as the scalar loops (`supersample_exact`).
            let oy = (iy as f32 + 0.5) * step - 0.5;
            let ox = (ix as f32 + 0.5) * step - 0.5;
            blocks[k / SAMPLE_LANES][0][k % SAMPLE_LANES] = ox;
            blocks[k / SAMPLE_LANES][1][k % SAMPLE_LANES] = oy;
        }
        Self { n, blocks }
    }
}

/// The mean of `n x n` samples of albedo `c` as the sampling loops compute it: `c` added
/// `n^2` times in order, times `step^2`.
pub(super) fn uniform_mean(c: f32, n: u32) -> f32 {
    let step = 1.0 / n as f32;
    let mut acc = 0.0f32;
    for _ in 0..n * n {
        acc += c;
    }
    acc * step * step
}

/// A pixel's plate-top `(s0, t0)` and ground `(sg0, tg0)` coordinates at its centre, their
/// Jacobians over its footprint (row-major 2 x 2), and the ground texture at the centre
/// ([`Renderer::centre_planes`]).
pub(super) struct CentrePlanes {
    s0: f32,
    t0: f32,
    jt: [f32; 4],
    sg0: f32,
    tg0: f32,
    jg: [f32; 4],
    tex: f32,
}

/// The albedo of the tag grid's cells in a square table with a white margin around the
/// grid: cell `(i, j)` is entry `j * stride + i + base`. The margin reaches two cells beyond
/// the plate top on every side, so every cell a lookup from the plate top reads (a point's
/// cell, a vertex's four neighbours, the cells under a footprint's samples) is in the table
/// and needs no test against the grid's bounds. The length is a power of two: any index,
/// masked, stays in bounds.
pub(super) struct CellTable {
    albedo: Vec<f32>,
    /// Black cells of the table below and left of each corner: entry `y * (stride + 1) + x`
    /// counts the cells `first..first + x` x `first..first + y`.
    black_below: Vec<u32>,
    white: f32,
    black: f32,
    /// `origin * stride + origin`, where `origin` is the margin's width left of and above
    /// cell `(0, 0)`.
    base: i32,
    stride: i32,
    /// The cells of the table, `first..=last` in both `i` and `j`.
    first: i32,
    last: i32,
}

impl CellTable {
    /// The table of a `total x total` grid (`white`, row-major) on the plate top
    /// `[lo, hi]^2` (cell coordinates).
    pub(super) fn new(
        white: &[bool],
        total: i32,
        (lo, hi): (f32, f32),
        (white_albedo, black_albedo): (f32, f32),
    ) -> Self {
        // At least one white cell on each side of the grid, whatever the plate's size.
        let first = (floor_i32(lo) - 2).min(-1);
        let last = (floor_i32(hi) + 2).max(total);
        let (origin, stride) = (-first, last - first + 1);
        let (n, w1) = (stride as usize, stride as usize + 1);
        let mut albedo = vec![white_albedo; (n * n).next_power_of_two()];
        let mut black_below = vec![0u32; w1 * w1];
        for y in 0..n {
            for x in 0..n {
                let (i, j) = (x as i32 - origin, y as i32 - origin);
                let in_grid = (0..total).contains(&i) && (0..total).contains(&j);
                let is_black = in_grid && !white[(j * total + i) as usize];
                if is_black {
                    albedo[y * n + x] = black_albedo;
                }
                black_below[(y + 1) * w1 + x + 1] = black_below[y * w1 + x + 1]
                    + black_below[(y + 1) * w1 + x]
                    - black_below[y * w1 + x]
                    + is_black as u32;
            }
        }
        Self {
            albedo,
            black_below,
            white: white_albedo,
            black: black_albedo,
            base: origin * stride + origin,
            stride,
            first,
            last,
        }
    }

    /// The entry of cell `(i, j)`, unmasked (wrapping: any `i`, `j` give some index).
    #[inline(always)]
    pub(super) fn index(&self, i: i32, j: i32) -> u32 {
        j.wrapping_mul(self.stride)
            .wrapping_add(i)
            .wrapping_add(self.base) as u32
    }

    /// The albedo at entry `idx`, masked into the table.
    #[inline(always)]
    pub(super) fn at(&self, idx: u32) -> f32 {
        self.albedo[idx as usize & (self.albedo.len() - 1)]
    }

    /// Albedo of cell `(i, j)` of the table (the plate top and its margin); for other cells
    /// some entry of the table, which the caller discards (a lane off the plate).
    #[inline(always)]
    pub(super) fn on_plate(&self, i: i32, j: i32) -> f32 {
        self.at(self.index(i, j))
    }

    /// Albedo of any cell `(i, j)`: white outside the grid. A masked read and a select
    /// rather than a branch, so that a lane loop calling it vectorises.
    #[inline(always)]
    pub(super) fn get(&self, i: i32, j: i32) -> f32 {
        let (a, b) = (self.first, self.last);
        let inside = (i >= a) & (j >= a) & (i <= b) & (j <= b);
        // Entry 0 is the margin's corner cell: white.
        self.at(if inside { self.index(i, j) } else { 0 })
    }

    /// The albedo of the cells `i0..=i1` x `j0..=j1` when they all have one (all white or
    /// all black); `None` when they differ, the box is empty or it leaves the table.
    pub(super) fn uniform(&self, (i0, i1): (i32, i32), (j0, j1): (i32, i32)) -> Option<f32> {
        let (a, b) = (self.first, self.last);
        if i0 < a || j0 < a || i1 > b || j1 > b || i0 > i1 || j0 > j1 {
            return None;
        }
        let w1 = self.stride as usize + 1;
        let corner = |i: i32, j: i32| self.black_below[(j - a) as usize * w1 + (i - a) as usize];
        // Inclusion-exclusion; the two sums first, so no step goes below zero.
        let black =
            (corner(i1 + 1, j1 + 1) + corner(i0, j0)) - (corner(i0, j1 + 1) + corner(i1 + 1, j0));
        let area = ((i1 - i0 + 1) * (j1 - j0 + 1)) as u32;
        if black == 0 {
            Some(self.white)
        } else if black == area {
            Some(self.black)
        } else {
            None
        }
    }

    /// The cells of the table in each axis, `first..=last`.
    #[cfg(test)]
    pub(super) fn range(&self) -> std::ops::RangeInclusive<i32> {
        self.first..=self.last
    }
}

impl Renderer {
    /// Albedo of tag cell `(i, j)`, white outside the tag's grid ([`CellTable::get`]).
    #[inline(always)]
    pub(super) fn cell_albedo(&self, i: i32, j: i32) -> f32 {
        self.cells.get(i, j)
    }

    /// Albedo of tag cell `(i, j)` of the plate top or its two-cell margin, without bound
    /// tests ([`CellTable::on_plate`]): for the lane loops, whose lanes on the plate read
    /// only such cells.
    #[inline(always)]
    pub(super) fn plate_cell(&self, i: i32, j: i32) -> f32 {
        self.cells.on_plate(i, j)
    }

    /// Ground without the robot's shadow (pixels far from the robot).
    #[inline(always)]
    pub(super) fn ground_plain(&self, g: &PoseGeom, a: f32, b: f32) -> f32 {
        let gr = &g.ground;
        let den = row(gr, 4, a, b);
        if den <= 0.0 {
            return self.sky;
        }
        let inv = 1.0 / den;
        self.texture
            .sample(row(gr, 0, a, b) * inv, row(gr, 1, a, b) * inv)
    }

    /// Ground with the contact shadow (pixels near the robot, off the box).
    #[inline]
    pub(super) fn ground_shadowed(&self, g: &PoseGeom, a: f32, b: f32) -> f32 {
        let gr = &g.ground;
        let den = row(gr, 4, a, b);
        if den <= 0.0 {
            return self.sky;
        }
        let inv = 1.0 / den;
        let tex = self
            .texture
            .sample(row(gr, 0, a, b) * inv, row(gr, 1, a, b) * inv);
        let (s, t) = (row(gr, 2, a, b) * inv, row(gr, 3, a, b) * inv);
        tex * (1.0 - self.shadow(s, t))
    }

    /// Contact-shadow darkening at ground cell coordinates `(s, t)`: `strength (1 - d/R)^2`
    /// at distance `d` from the footprint, zero beyond `R` (smooth at `R`). Both cases are
    /// computed and one selected, so that it vectorises in the row and sample loops.
    #[inline(always)]
    pub(super) fn shadow(&self, s: f32, t: f32) -> f32 {
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        let dx = (lo - s).max(s - hi).max(0.0);
        let dy = (lo - t).max(t - hi).max(0.0);
        let d = (dx * dx + dy * dy).sqrt();
        let r = self.shadow_radius_cells;
        let f = 1.0 - d / r;
        let dark = self.shadow_strength * f * f;
        if d >= r {
            0.0
        } else {
            dark
        }
    }

    /// The scene's reflectance along one ray (a point sample).
    pub(super) fn eval_point(&self, g: &PoseGeom, a: f32, b: f32) -> f32 {
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        let mut start = g.cam_cell;
        if g.top_visible {
            let (ns, nt, d) = hom3(&g.top, a, b);
            if d <= 0.0 {
                return self.sky;
            }
            let (s, t) = (ns / d, nt / d);
            if s >= lo && s <= hi && t >= lo && t <= hi {
                return self.cell_albedo(floor_i32(s), floor_i32(t));
            }
            start = [s, t];
        }
        let gr = &g.ground;
        let den = row(gr, 4, a, b);
        if den <= 0.0 {
            return self.sky;
        }
        let inv = 1.0 / den;
        let (s, t) = (row(gr, 2, a, b) * inv, row(gr, 3, a, b) * inv);
        if segment_hits_square(start, [s, t], lo, hi) {
            return self.side;
        }
        let tex = self
            .texture
            .sample(row(gr, 0, a, b) * inv, row(gr, 1, a, b) * inv);
        tex * (1.0 - self.shadow(s, t))
    }
    /// The plate-top coordinates and the ground coordinates at the pixel centre `(a, b)`
    /// (the top's [`hom3`] `(ns, nt, d)` and the ground's denominator `dg`, already
    /// computed by the caller), their Jacobians over the pixel's footprint `jr`, and the
    /// ground texture read at the centre.
    #[inline(always)]
    pub(super) fn centre_planes(
        &self,
        g: &PoseGeom,
        a: f32,
        b: f32,
        jr: [f32; 4],
        (ns, nt, d): (f32, f32, f32),
        dg: f32,
    ) -> CentrePlanes {
        let (h, gr) = (&g.top, &g.ground);
        let (id, idg) = (1.0 / d, 1.0 / dg);
        let (s0, t0) = (ns * id, nt * id);
        let jt = mul2(plane_jacobian(h, 0, s0, t0, id), jr);
        let (sg0, tg0) = (row(gr, 2, a, b) * idg, row(gr, 3, a, b) * idg);
        let jg = mul2(plane_jacobian(gr, 2, sg0, tg0, idg), jr);
        CentrePlanes {
            s0,
            t0,
            jt,
            sg0,
            tg0,
            jg,
            tex: self
                .texture
                .sample(row(gr, 0, a, b) * idg, row(gr, 1, a, b) * idg),
        }
    }

    /// Mean of the `n x n` point samples of [`Renderer::outline`] over the pixel footprint
    /// `(a, b) + jr [-1/2, 1/2]^2`.
    ///
    /// Across one pixel both planes' homographies are affine to ~1e-6 px, so the samples'
    /// plate and ground coordinates come from the pixel centre's values and Jacobians, and the
    /// ground's texture (smooth at the pixel scale, and point-sampled elsewhere too) is read
    /// once at the centre; the shadow and the plate/side/ground classification are per
    /// sample. Near the horizon, or from below the plate, every sample is traced in full.
    ///
    /// The samples are evaluated [`SAMPLE_LANES`] at a time without branches (the compiler
    /// vectorises the block; IEEE arithmetic is the same in every lane) and summed one by one
    /// in row order, so the mean is bit-identical to a scalar loop over the samples.
    #[inline(always)]
    pub(super) fn supersample(&self, g: &PoseGeom, a: f32, b: f32, jr: [f32; 4]) -> f32 {
        let n = self.outline.n;
        if !g.top_visible {
            return self.supersample_exact(g, a, b, jr, n);
        }
        let h = &g.top;
        let gr = &g.ground;
        let (ns, nt, d) = hom3(h, a, b);
        let dg = row(gr, 4, a, b);
        let spread =
            |p: f32, q: f32| 0.5 * ((p * jr[0] + q * jr[2]).abs() + (p * jr[1] + q * jr[3]).abs());
        if d <= 100.0 * spread(h[6], h[7]) || dg <= 100.0 * spread(gr[12], gr[13]) {
            return self.supersample_exact(g, a, b, jr, n);
        }
        let CentrePlanes {
            s0,
            t0,
            jt,
            sg0,
            tg0,
            jg,
            tex,
        } = self.centre_planes(g, a, b, jr, (ns, nt, d), dg);
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        // A value, not a field, in the select below (a select between two loads compiles to
        // a load through a selected address, lane by lane).
        let side_albedo = self.side;
        let count = (n * n) as usize;
        let mut acc = 0.0;
        for (k, [ox, oy]) in self.outline.blocks.iter().enumerate() {
            // Plain-array loops without short-circuit logic, as in the row loops.
            let mut s = [0.0f32; SAMPLE_LANES];
            let mut t = [0.0f32; SAMPLE_LANES];
            let mut sg = [0.0f32; SAMPLE_LANES];
            let mut tg = [0.0f32; SAMPLE_LANES];
            for l in 0..SAMPLE_LANES {
                s[l] = s0 + jt[0] * ox[l] + jt[1] * oy[l];
                t[l] = t0 + jt[2] * ox[l] + jt[3] * oy[l];
                sg[l] = sg0 + jg[0] * ox[l] + jg[1] * oy[l];
                tg[l] = tg0 + jg[2] * ox[l] + jg[3] * oy[l];
            }
            // Each sample is the plate top's cell, the sides' albedo or the shadowed ground;
            // a block computes only the kinds some of its samples take (a pixel on the top's
            // edge sees no ground, one on the box's foot no cell).
            let mut on_top = [false; SAMPLE_LANES];
            let mut side = [false; SAMPLE_LANES];
            let (mut any_top, mut any_off) = (false, false);
            for l in 0..SAMPLE_LANES {
                on_top[l] = (s[l] >= lo) & (s[l] <= hi) & (t[l] >= lo) & (t[l] <= hi);
                any_top |= on_top[l];
                any_off |= !on_top[l];
            }
            let mut any_ground = false;
            if any_off {
                for l in 0..SAMPLE_LANES {
                    side[l] = segment_hits_square_lane([s[l], t[l]], [sg[l], tg[l]], lo, hi);
                    any_ground |= !on_top[l] & !side[l];
                }
            }
            // `cell_albedo(floor_i32(s), floor_i32(t))` on the top (s, t are finite there,
            // so the vectorisable floor agrees, and the cell is in the table).
            let mut cell = [0.0f32; SAMPLE_LANES];
            if any_top {
                for l in 0..SAMPLE_LANES {
                    cell[l] = self.plate_cell(floor_i32_finite(s[l]), floor_i32_finite(t[l]));
                }
            }
            let mut ground = [0.0f32; SAMPLE_LANES];
            if any_ground {
                for l in 0..SAMPLE_LANES {
                    ground[l] = tex * (1.0 - self.shadow(sg[l], tg[l]));
                }
            }
            let mut v = [0.0f32; SAMPLE_LANES];
            for l in 0..SAMPLE_LANES {
                let off = if side[l] { side_albedo } else { ground[l] };
                v[l] = if on_top[l] { cell[l] } else { off };
            }
            // In sample order; a whole block as a fixed-length loop (unrolled, no per-sample
            // bound test), the padded last block up to its count.
            let m = SAMPLE_LANES.min(count - k * SAMPLE_LANES);
            if m == SAMPLE_LANES {
                for &x in &v {
                    acc += x;
                }
            } else {
                for &x in &v[..m] {
                    acc += x;
                }
            }
        }
        let step = 1.0 / n as f32;
        acc * step * step
    }

    /// [`Renderer::supersample`] tracing every sample exactly.
    pub(super) fn supersample_exact(
        &self,
        g: &PoseGeom,
        a: f32,
        b: f32,
        jr: [f32; 4],
        n: u32,
    ) -> f32 {
        let mut acc = 0.0;
        let step = 1.0 / n as f32;
        for iy in 0..n {
            let oy = (iy as f32 + 0.5) * step - 0.5;
            for ix in 0..n {
                let ox = (ix as f32 + 0.5) * step - 0.5;
                acc += self.eval_point(g, a + jr[0] * ox + jr[1] * oy, b + jr[2] * ox + jr[3] * oy);
            }
        }
        acc * step * step
    }

    /// Tag cells under a pixel whose footprint lies on the plate: `(s, t)` the centre in cell
    /// coordinates, `j` the footprint's Jacobian (cells per pixel), `hs, ht` its half extents.
    #[inline]
    pub(super) fn tag_pixel(&self, s: f32, t: f32, j: [f32; 4], hs: f32, ht: f32) -> f32 {
        let vi = floor_i32(s + 0.5);
        let vj = floor_i32(t + 0.5);
        let ds = s - vi as f32;
        let dt = t - vj as f32;
        let cross_s = ds.abs() < hs;
        let cross_t = dt.abs() < ht;
        if !cross_s && !cross_t {
            return self.cell_albedo(floor_i32(s), floor_i32(t));
        }
        let mode = self.params.render.antialias;
        if mode == Antialias::None {
            return self.cell_albedo(floor_i32(s), floor_i32(t));
        }
        if mode == Antialias::Supersample || hs > 0.5 || ht > 0.5 {
            let n = if hs > 0.5 || ht > 0.5 {
                self.params.render.supersample.max(FINE_SUPERSAMPLE)
            } else {
                self.params.render.supersample
            };
            if self.fast {
                if let Some(v) = self.uniform_footprint(s, t, hs, ht, n) {
                    return v;
                }
            }
            let mut acc = 0.0;
            let step = 1.0 / n as f32;
            for iy in 0..n {
                let oy = (iy as f32 + 0.5) * step - 0.5;
                for ix in 0..n {
                    let ox = (ix as f32 + 0.5) * step - 0.5;
                    let (ss, tt) = (s + j[0] * ox + j[1] * oy, t + j[2] * ox + j[3] * oy);
                    acc += self.cell_albedo(floor_i32(ss), floor_i32(tt));
                }
            }
            return acc * step * step;
        }
        // Exact areas around the vertex (vi, vj): m = below the line, p = above.
        let c_mm = self.cell_albedo(vi - 1, vj - 1);
        let c_pm = self.cell_albedo(vi, vj - 1);
        let c_mp = self.cell_albedo(vi - 1, vj);
        let c_pp = self.cell_albedo(vi, vj);
        let ls = [j[0], j[1], ds];
        let lt = [j[2], j[3], dt];
        let fs = if cross_s {
            coverage::half_plane(ls[0], ls[1], ls[2])
        } else if ds < 0.0 {
            1.0
        } else {
            0.0
        };
        let ft = if cross_t {
            coverage::half_plane(lt[0], lt[1], lt[2])
        } else if dt < 0.0 {
            1.0
        } else {
            0.0
        };
        if c_mm == c_mp && c_pm == c_pp {
            return fs * c_mm + (1.0 - fs) * c_pp;
        }
        if c_mm == c_pm && c_mp == c_pp {
            return ft * c_mm + (1.0 - ft) * c_pp;
        }
        let q = if cross_s && cross_t {
            coverage::quadrant(ls, lt)
        } else {
            fs * ft
        };
        q * c_mm + (fs - q) * c_mp + (ft - q) * c_pm + (1.0 - fs - ft + q) * c_pp
    }

    /// The supersampled value of [`Renderer::tag_pixel`] when every one of its `n x n`
    /// samples falls in a cell of one albedo: then the sum is that albedo added `n^2` times,
    /// precomputed ([`uniform_mean`]), and equal bit for bit to the sampling loop. The
    /// samples lie within `(s, t) +- (hs, ht)` (offsets below half a pixel); the cells of that
    /// box, widened by a margin far above the samples' rounding, are tested instead of the
    /// samples themselves, by their count of black cells ([`CellTable::uniform`]), whatever
    /// the box's size.
    #[inline]
    fn uniform_footprint(&self, s: f32, t: f32, hs: f32, ht: f32, n: u32) -> Option<f32> {
        const PAD: f32 = 1e-3;
        let (i0, i1) = (floor_i32(s - hs - PAD), floor_i32(s + hs + PAD));
        let (j0, j1) = (floor_i32(t - ht - PAD), floor_i32(t + ht + PAD));
        let c = self.cells.uniform((i0, i1), (j0, j1))?;
        self.uniform
            .iter()
            .find(|u| u.0 == c && u.1 == n)
            .map(|u| u.2)
    }

    /// [`Renderer::tag_pixel`] for the chunk lanes `lanes` (cell-edge pixels: footprint on
    /// the plate, not inside one cell), [`EDGE_LANES`] at a time without branches: the
    /// exact-area case of one edge, or of two edges where one grid line separates equal
    /// cells. Sets `val` and `done` for those lanes; the others (two edges crossing at a
    /// vertex with four distinct cell pairs, footprints wider than a cell, other
    /// antialiasing modes) are left to the scalar path. The arithmetic of each lane is the
    /// scalar path's, so the values are bit-identical.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn tag_edges(
        &self,
        lanes: &[u8],
        s: &[f32; CHUNK],
        t: &[f32; CHUNK],
        jm: &[[f32; CHUNK]; 4],
        hs: &[f32; CHUNK],
        ht: &[f32; CHUNK],
        val: &mut [f32; CHUNK],
        done: &mut [bool; CHUNK],
    ) {
        if self.params.render.antialias != Antialias::Area {
            return;
        }
        for blk in lanes.chunks(EDGE_LANES) {
            let mut bs = [0.0f32; EDGE_LANES];
            let mut bt = [0.0f32; EDGE_LANES];
            let mut bhs = [0.0f32; EDGE_LANES];
            let mut bht = [0.0f32; EDGE_LANES];
            let mut bj = [[0.0f32; EDGE_LANES]; 4];
            for (k, &i) in blk.iter().enumerate() {
                let i = i as usize;
                bs[k] = s[i];
                bt[k] = t[i];
                bhs[k] = hs[i];
                bht[k] = ht[i];
                for (c, bc) in bj.iter_mut().enumerate() {
                    bc[k] = jm[c][i];
                }
            }
            // Plain-array loops without short-circuit logic, as in the row loops.
            let mut ds = [0.0f32; EDGE_LANES];
            let mut dt = [0.0f32; EDGE_LANES];
            // Cells (vi - 1, vj - 1), (vi, vj - 1), (vi - 1, vj), (vi, vj) around the vertex.
            let mut c = [[0.0f32; EDGE_LANES]; 4];
            for k in 0..EDGE_LANES {
                // The plate interior is finite and small, so the vectorisable floor agrees
                // with `floor_i32`.
                let vi = floor_i32_finite(bs[k] + 0.5);
                let vj = floor_i32_finite(bt[k] + 0.5);
                ds[k] = bs[k] - vi as f32;
                dt[k] = bt[k] - vj as f32;
                c[0][k] = self.plate_cell(vi - 1, vj - 1);
                c[1][k] = self.plate_cell(vi, vj - 1);
                c[2][k] = self.plate_cell(vi - 1, vj);
                c[3][k] = self.plate_cell(vi, vj);
            }
            let mut fs = [0.0f32; EDGE_LANES];
            let mut ft = [0.0f32; EDGE_LANES];
            for k in 0..EDGE_LANES {
                fs[k] = coverage::half_plane(bj[0][k], bj[1][k], ds[k]);
                ft[k] = coverage::half_plane(bj[2][k], bj[3][k], dt[k]);
            }
            let mut out = [0.0f32; EDGE_LANES];
            let mut scalar = [false; EDGE_LANES];
            for k in 0..EDGE_LANES {
                let cross_s = ds[k].abs() < bhs[k];
                let cross_t = dt[k].abs() < bht[k];
                let fs_side = if ds[k] < 0.0 { 1.0 } else { 0.0 };
                let fs = if cross_s { fs[k] } else { fs_side };
                let ft_side = if dt[k] < 0.0 { 1.0 } else { 0.0 };
                let ft = if cross_t { ft[k] } else { ft_side };
                let [c_mm, c_pm, c_mp, c_pp] = [c[0][k], c[1][k], c[2][k], c[3][k]];
                let along_s = (c_mm == c_mp) & (c_pm == c_pp);
                let along_t = (c_mm == c_pm) & (c_mp == c_pp);
                let v_s = fs * c_mm + (1.0 - fs) * c_pp;
                let v_t = ft * c_mm + (1.0 - ft) * c_pp;
                let q = fs * ft;
                let v_q = q * c_mm + (fs - q) * c_mp + (ft - q) * c_pm + (1.0 - fs - ft + q) * c_pp;
                let v = if along_t { v_t } else { v_q };
                out[k] = if along_s { v_s } else { v };
                scalar[k] =
                    (bhs[k] > 0.5) | (bht[k] > 0.5) | (cross_s & cross_t & !along_s & !along_t);
            }
            for (k, &i) in blk.iter().enumerate() {
                if !scalar[k] {
                    val[i as usize] = out[k];
                    done[i as usize] = true;
                }
            }
        }
    }

    /// [`Renderer::tag_pixel`]'s supersampled case for the chunk lanes `lanes` (footprint on
    /// the plate, crossing a cell line, left over by [`Renderer::tag_edges`]): footprints of
    /// one albedo by [`Renderer::uniform_footprint`], the others' `n x n` point samples
    /// [`EDGE_LANES`] pixels at a time, one pixel per vector lane, each lane adding its
    /// samples in the scalar loop's order, so the means are bit-identical. Sets `val` and
    /// `done` for the lanes it resolves (all of them, except with antialiasing off).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn tag_sampled(
        &self,
        lanes: &[u8],
        s: &[f32; CHUNK],
        t: &[f32; CHUNK],
        jm: &[[f32; CHUNK]; 4],
        hs: &[f32; CHUNK],
        ht: &[f32; CHUNK],
        val: &mut [f32; CHUNK],
        done: &mut [bool; CHUNK],
    ) {
        let mode = self.params.render.antialias;
        if mode == Antialias::None {
            return;
        }
        let ss = self.params.render.supersample;
        let fine = ss.max(FINE_SUPERSAMPLE);
        // Lanes to sample, by sample count: `ss` (supersample mode, narrow footprints) and
        // `fine` (footprints wider than a cell).
        let mut coarse_l = [0u8; CHUNK];
        let mut fine_l = [0u8; CHUNK];
        let (mut n_coarse, mut n_fine) = (0, 0);
        for &i in lanes {
            let k = i as usize;
            if done[k] {
                continue;
            }
            let wide = hs[k] > 0.5 || ht[k] > 0.5;
            if mode != Antialias::Supersample && !wide {
                continue;
            }
            let n = if wide { fine } else { ss };
            if let Some(v) = self.uniform_footprint(s[k], t[k], hs[k], ht[k], n) {
                val[k] = v;
                done[k] = true;
            } else if wide {
                fine_l[n_fine] = i;
                n_fine += 1;
            } else {
                coarse_l[n_coarse] = i;
                n_coarse += 1;
            }
        }
        for (list, n) in [(&fine_l[..n_fine], fine), (&coarse_l[..n_coarse], ss)] {
            for blk in list.chunks(EDGE_LANES) {
                // Unused lanes repeat the first pixel (computed, never stored).
                let first = blk[0] as usize;
                let mut bs = [s[first]; EDGE_LANES];
                let mut bt = [t[first]; EDGE_LANES];
                let mut bj = [[0.0f32; EDGE_LANES]; 4];
                for (c, bc) in bj.iter_mut().enumerate() {
                    *bc = [jm[c][first]; EDGE_LANES];
                }
                for (k, &i) in blk.iter().enumerate() {
                    let i = i as usize;
                    bs[k] = s[i];
                    bt[k] = t[i];
                    for (c, bc) in bj.iter_mut().enumerate() {
                        bc[k] = jm[c][i];
                    }
                }
                let step = 1.0 / n as f32;
                // A sample's `s + j0 ox + j1 oy` adds left to right: its first sum depends on
                // the column alone, so it is computed once per column (`cs`, `ct`) and each
                // sample adds its row's term, the same operations in the same order.
                let (mut cs, mut ct) = (
                    [[0.0f32; EDGE_LANES]; MAX_SAMPLES],
                    [[0.0f32; EDGE_LANES]; MAX_SAMPLES],
                );
                for ix in 0..n as usize {
                    let ox = (ix as f32 + 0.5) * step - 0.5;
                    for k in 0..EDGE_LANES {
                        cs[ix][k] = bs[k] + bj[0][k] * ox;
                        ct[ix][k] = bt[k] + bj[2][k] * ox;
                    }
                }
                let mut acc = [0.0f32; EDGE_LANES];
                for iy in 0..n {
                    let oy = (iy as f32 + 0.5) * step - 0.5;
                    let mut rs = [0.0f32; EDGE_LANES];
                    let mut rt = [0.0f32; EDGE_LANES];
                    for k in 0..EDGE_LANES {
                        rs[k] = bj[1][k] * oy;
                        rt[k] = bj[3][k] * oy;
                    }
                    for (cs, ct) in cs[..n as usize].iter().zip(&ct[..n as usize]) {
                        for k in 0..EDGE_LANES {
                            let ss = cs[k] + rs[k];
                            let tt = ct[k] + rt[k];
                            // The samples lie on the plate (finite, small): the vectorisable
                            // floor agrees with `floor_i32`.
                            acc[k] += self.plate_cell(floor_i32_finite(ss), floor_i32_finite(tt));
                        }
                    }
                }
                for (k, &i) in blk.iter().enumerate() {
                    val[i as usize] = acc[k] * step * step;
                    done[i as usize] = true;
                }
            }
        }
    }

    /// Reflectance of a pixel near the robot at one instant.
    #[inline(always)]
    pub(super) fn shade(&self, g: &PoseGeom, a: f32, b: f32, jr: [f32; 4]) -> f32 {
        if g.underground {
            return 0.0;
        }
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        // Whether the pixel's footprint on the plate's plane misses the plate entirely.
        let mut off_top = false;
        if g.top_visible {
            let (ns, nt, d) = hom3(&g.top, a, b);
            if d > 0.0 {
                let inv = 1.0 / d;
                let (s, t) = (ns * inv, nt * inv);
                let j = mul2(plane_jacobian(&g.top, 0, s, t, inv), jr);
                let hs = 0.5 * (j[0].abs() + j[1].abs());
                let ht = 0.5 * (j[2].abs() + j[3].abs());
                if s - hs > lo && s + hs < hi && t - ht > lo && t + ht < hi {
                    return self.tag_pixel(s, t, j, hs, ht);
                }
                off_top = s + hs < lo || s - hs > hi || t + ht < lo || t - ht > hi;
            }
        }
        if !g.whole {
            let mut dist = f32::MIN;
            for l in &g.hull[..g.n_hull] {
                dist = dist.max(l[0] * a + l[1] * b + l[2]);
            }
            if dist > self.margin {
                return self.ground_shadowed(g, a, b);
            }
        }
        if off_top {
            // Every ray of the pixel passes beside the plate and lands inside the footprint:
            // it crossed a side face (all sides share one albedo).
            let gr = &g.ground;
            let den = row(gr, 4, a, b);
            if den > 0.0 {
                let inv = 1.0 / den;
                let (s, t) = (row(gr, 2, a, b) * inv, row(gr, 3, a, b) * inv);
                let j = mul2(plane_jacobian(gr, 2, s, t, inv), jr);
                let hs = 0.5 * (j[0].abs() + j[1].abs());
                let ht = 0.5 * (j[2].abs() + j[3].abs());
                if s - hs > lo && s + hs < hi && t - ht > lo && t + ht < hi {
                    return self.side;
                }
            }
        }
        self.supersample(g, a, b, jr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{CameraParams, QuadPose, TargetParams, TargetPose};

    /// [`Renderer::supersample`]'s block loop as it reads without skipping: every sample
    /// computes its cell, the sides' test and the shadowed ground, and one is selected.
    /// Also returns the kinds the samples took (bit 0 the top, 1 the sides, 2 the ground).
    fn supersample_every_kind(
        r: &Renderer,
        g: &PoseGeom,
        a: f32,
        b: f32,
        jr: [f32; 4],
    ) -> (f32, u32) {
        let n = r.outline.n;
        let h = &g.top;
        let gr = &g.ground;
        let (ns, nt, d) = hom3(h, a, b);
        let dg = row(gr, 4, a, b);
        let CentrePlanes {
            s0,
            t0,
            jt,
            sg0,
            tg0,
            jg,
            tex,
        } = r.centre_planes(g, a, b, jr, (ns, nt, d), dg);
        let (lo, hi) = (r.plate_lo, r.plate_hi);
        let step = 1.0 / n as f32;
        let mut acc = 0.0;
        let mut kinds = 0;
        for iy in 0..n {
            let oy = (iy as f32 + 0.5) * step - 0.5;
            for ix in 0..n {
                let ox = (ix as f32 + 0.5) * step - 0.5;
                let s = s0 + jt[0] * ox + jt[1] * oy;
                let t = t0 + jt[2] * ox + jt[3] * oy;
                let sg = sg0 + jg[0] * ox + jg[1] * oy;
                let tg = tg0 + jg[2] * ox + jg[3] * oy;
                let cell = r.cell_albedo(floor_i32_finite(s), floor_i32_finite(t));
                let ground = tex * (1.0 - r.shadow(sg, tg));
                let on_top = (s >= lo) & (s <= hi) & (t >= lo) & (t <= hi);
                let side = segment_hits_square_lane([s, t], [sg, tg], lo, hi);
                let off = if side { r.side } else { ground };
                acc += if on_top { cell } else { off };
                kinds |= if on_top {
                    1
                } else if side {
                    2
                } else {
                    4
                };
            }
        }
        (acc * step * step, kinds)
    }

    /// The cell table against its definition, for the single tag and the landing pad's
    /// refined grid: every cell the table holds (the grid, and white around it) is read the
    /// same unchecked as checked, the table reaches two cells past the plate top, and any
    /// cell beyond the table is white.
    #[test]
    fn cell_table_holds_the_grid_and_white_around_the_plate() {
        use crate::camera::scene::TagBitmap;
        let cam = CameraParams::default();
        let sc = &cam.scene;
        for name in ["target.toml", "target-landing.toml"] {
            let target: TargetParams = crate::params::load_embedded(name).unwrap();
            let r = Renderer::new(&cam, &target, 1).unwrap();
            let (white, total) = if target.extra_tags.is_empty() {
                let b = TagBitmap::for_target(&target).unwrap();
                (b.white.clone(), b.total_width as i32)
            } else {
                let grid = target.grid().unwrap();
                (
                    TagBitmap::composite(&target, &grid).unwrap(),
                    grid.total as i32,
                )
            };
            assert_eq!(total, r.total, "{name}");
            let want = |i: i32, j: i32| {
                let inside = (0..total).contains(&i) && (0..total).contains(&j);
                if inside && !white[(j * total + i) as usize] {
                    sc.black_albedo as f32
                } else {
                    sc.white_albedo as f32
                }
            };
            let range = r.cells.range();
            let (first, last) = (*range.start(), *range.end());
            assert!(first <= floor_i32(r.plate_lo) - 2, "{name}: {first}");
            assert!(last >= floor_i32(r.plate_hi) + 2, "{name}: {last}");
            let mut black = 0;
            for j in first - 3..=last + 3 {
                for i in first - 3..=last + 3 {
                    let v = r.cell_albedo(i, j);
                    assert_eq!(v.to_bits(), want(i, j).to_bits(), "{name}: cell ({i}, {j})");
                    if range.contains(&i) && range.contains(&j) {
                        assert_eq!(
                            r.plate_cell(i, j).to_bits(),
                            v.to_bits(),
                            "{name}: ({i}, {j})"
                        );
                    }
                    black += (v == sc.black_albedo as f32) as usize;
                }
            }
            assert_eq!(black, white.iter().filter(|&&w| !w).count(), "{name}");
            // Far outside (rays grazing the horizon give huge cell indices): white.
            for (i, j) in [(i32::MIN, 0), (0, i32::MAX), (1 << 24, -(1 << 24))] {
                assert_eq!(
                    r.cell_albedo(i, j),
                    sc.white_albedo as f32,
                    "{name}: ({i}, {j})"
                );
            }
        }
    }

    /// [`CellTable::uniform`]'s count of black cells against a scan of the box's cells, for
    /// every box of up to 7 x 7 cells in the table of either target and for boxes as large
    /// as the table; boxes that leave the table give `None`.
    #[test]
    fn uniform_boxes_match_a_scan_of_their_cells() {
        let cam = CameraParams::default();
        for name in ["target.toml", "target-landing.toml"] {
            let target: TargetParams = crate::params::load_embedded(name).unwrap();
            let r = Renderer::new(&cam, &target, 1).unwrap();
            let range = r.cells.range();
            let (a, b) = (*range.start(), *range.end());
            let scan = |(i0, i1): (i32, i32), (j0, j1): (i32, i32)| {
                let c = r.cell_albedo(i0, j0);
                let same = (j0..=j1).all(|j| (i0..=i1).all(|i| r.cell_albedo(i, j) == c));
                same.then_some(c)
            };
            let (mut uniform, mut mixed) = (0, 0);
            for j0 in a..=b {
                for i0 in a..=b {
                    for (w, h) in (1..=7).flat_map(|w| (1..=7).map(move |h| (w, h))) {
                        let (i1, j1) = (i0 + w - 1, j0 + h - 1);
                        let got = r.cells.uniform((i0, i1), (j0, j1));
                        if i1 > b || j1 > b {
                            assert_eq!(got, None, "{name}: ({i0}..={i1}, {j0}..={j1})");
                            continue;
                        }
                        let want = scan((i0, i1), (j0, j1));
                        assert_eq!(got, want, "{name}: ({i0}..={i1}, {j0}..={j1})");
                        if want.is_some() {
                            uniform += 1;
                        } else {
                            mixed += 1;
                        }
                    }
                }
            }
            assert!(
                uniform > 0 && mixed > 0,
                "{name}: {uniform} uniform, {mixed} mixed"
            );
            // The whole table (mixed), its white margin alone, and boxes past its edges.
            assert_eq!(r.cells.uniform((a, b), (a, b)), None);
            assert_eq!(
                r.cells.uniform((a, b), (a, a)),
                Some(cam.scene.white_albedo as f32)
            );
            for (i, j) in [
                ((a - 1, a), (a, a)),
                ((b, b + 1), (a, a)),
                ((a, a), (b, b + 1)),
            ] {
                assert_eq!(r.cells.uniform(i, j), None, "{name}: {i:?} {j:?}");
            }
            assert_eq!(
                r.cells.uniform((a + 1, a), (a, a)),
                None,
                "{name}: empty box"
            );
        }
    }

    /// Every pixel of low views beside and over the landing pad (the top's edge, the box's
    /// foot, the outline against the ground, both nested tags) for which `supersample`
    /// takes its affine path: the blocks that skip the kinds no sample takes give the bits
    /// of the loop that computes them all, and each kind of pixel occurs.
    #[test]
    fn skipped_sample_kinds_leave_the_mean() {
        let cam = CameraParams::default();
        let target: TargetParams = crate::params::load_embedded("target-landing.toml").unwrap();
        let r = Renderer::new(&cam, &target, 3).unwrap();
        // Pixels by the kinds their samples take.
        let mut seen = [0u32; 8];
        for (k, (n, e, alt, yaw)) in [
            (0.5, 0.0, 0.4, 0.0),
            (0.27, 0.42, 0.4, 0.4),
            (-0.21, 0.45, 0.36, 0.8),
            (0.1, -0.05, 0.45, 1.9),
            // Higher: the top's outline meets the ground directly on its far side.
            (0.05, 0.02, 1.4, 0.3),
        ]
        .into_iter()
        .enumerate()
        {
            let q = QuadPose::at(nalgebra::Vector3::new(n, e, -alt), [0.02, -0.03, yaw]);
            let p = TargetPose::at(0.0, 0.0, 0.2 * k as f64);
            let f = r.setup(&q, &p, k as u64);
            let g = &f.geoms[0];
            assert!(g.top_visible && r.rays.is_none());
            let jr = [1.0, 0.0, 0.0, 1.0];
            for y in (0..r.height()).step_by(2) {
                for x in 0..r.width() {
                    let (a, b) = (x as f32, y as f32);
                    let (_, _, d) = hom3(&g.top, a, b);
                    let dg = row(&g.ground, 4, a, b);
                    // `supersample`'s own guard for its affine path.
                    let spread = |p: f32, q: f32| 0.5 * (p.abs() + q.abs());
                    if d <= 100.0 * spread(g.top[6], g.top[7])
                        || dg <= 100.0 * spread(g.ground[12], g.ground[13])
                    {
                        continue;
                    }
                    let (want, kinds) = supersample_every_kind(&r, g, a, b, jr);
                    let got = r.supersample(g, a, b, jr);
                    assert_eq!(got.to_bits(), want.to_bits(), "pose {k} pixel ({x}, {y})");
                    seen[kinds as usize] += 1;
                }
            }
        }
        // Top alone, sides alone, ground alone; top and sides (no ground), sides and
        // ground (no cell), top and ground (the outline against the ground).
        for kinds in [1, 2, 4, 3, 6, 5] {
            assert!(seen[kinds] > 0, "no pixel of kinds {kinds:#b}: {seen:?}");
        }
    }
}
