//! The row loops: chunks of `CHUNK` pixels resolved in plain-array loops the compiler
//! vectorises (ground, plate interior), the remaining pixels near the robot by
//! [`Renderer::shade`]; AVX2 and portable builds of the same code.

use super::geometry::{hom3, mul2, plane_jacobian, row, FrameSetup, PoseGeom};
use super::Renderer;
use crate::camera::texture::{floor_i32, floor_i32_finite, CHUNK};

/// `0.0, 1.0, ..., CHUNK - 1` (pixel offsets within a chunk, without integer-to-float
/// conversions in the vector loops).
const IOTA: [f32; CHUNK] = {
    let mut a = [0.0f32; CHUNK];
    let mut i = 0;
    while i < CHUNK {
        a[i] = i as f32;
        i += 1;
    }
    a
};

/// The lanes of `v` set, one bit each (lane `i` is bit `i`): eight lanes a step, each
/// step's bytes (0 or 1) gathered into one byte by a multiplication (the bits of the eight
/// bytes land, in order, in the product's top byte without carries).
#[inline(always)]
fn lane_mask(v: &[bool; CHUNK]) -> u64 {
    let mut m = 0u64;
    for (k, w) in v.chunks_exact(8).enumerate() {
        let bytes = u64::from_le_bytes(std::array::from_fn(|j| w[j] as u8));
        m |= (bytes.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * k);
    }
    m
}

// The lane masks hold one chunk in a `u64`.
const _: () = assert!(CHUNK == 64);

/// Bits `lo..hi` set (`lo <= hi <= CHUNK`).
#[inline(always)]
fn lane_span(lo: usize, hi: usize) -> u64 {
    let upto = |n: usize| if n >= 64 { u64::MAX } else { (1u64 << n) - 1 };
    upto(hi) & !upto(lo)
}

/// Off-plate lanes from which a chunk resolves them in [`Renderer::off_plate`]'s vector
/// pass rather than one by one in [`Renderer::shade`] (the same values either way).
const OFF_PLATE_MIN_LANES: u32 = 8;

impl Renderer {
    /// Rows from `y0` of the columns `xa..xb` into `rows` (`xb - xa` bytes per row).
    pub(super) fn render_rows(
        &self,
        f: &FrameSetup,
        y0: usize,
        xa: usize,
        xb: usize,
        rows: &mut [u8],
    ) {
        #[cfg(target_arch = "x86_64")]
        if self.simd && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.render_rows_avx2(f, y0, xa, xb, rows) };
            return;
        }
        self.render_rows_portable(f, y0, xa, xb, rows);
    }

    /// The row loop compiled for AVX2 (8 lanes). IEEE arithmetic without contraction is the
    /// same at any vector width, so the image is bit-identical to the portable path.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(super) fn render_rows_avx2(
        &self,
        f: &FrameSetup,
        y0: usize,
        xa: usize,
        xb: usize,
        rows: &mut [u8],
    ) {
        self.render_rows_impl(f, y0, xa, xb, rows);
    }

    pub(super) fn render_rows_portable(
        &self,
        f: &FrameSetup,
        y0: usize,
        xa: usize,
        xb: usize,
        rows: &mut [u8],
    ) {
        self.render_rows_impl(f, y0, xa, xb, rows);
    }

    #[inline(always)]
    pub(super) fn render_rows_impl(
        &self,
        f: &FrameSetup,
        y0: usize,
        xa: usize,
        xb: usize,
        rows: &mut [u8],
    ) {
        let w = self.width() as usize;
        for (r, out) in rows.chunks_mut(xb - xa).enumerate() {
            let y = y0 + r;
            let yi = y as i32;
            // Pixels x_lo..x_hi of this row may see the robot or its shadow.
            let (x_lo, x_hi) = if yi >= f.bbox[2] && yi <= f.bbox[3] {
                (
                    (f.bbox[0].max(0) as usize).min(w),
                    ((f.bbox[1] + 1).max(0) as usize).min(w),
                )
            } else {
                (0, 0)
            };
            // Of those, pixels s_lo..s_hi are near the box's outline (or on it) and take the
            // per-pixel path; the others are ground, with the shadow.
            let (s_lo, s_hi) = if x_lo >= x_hi {
                (0, 0)
            } else if self.rays.is_some() {
                (x_lo, x_hi)
            } else {
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for g in &f.geoms[..f.n] {
                    if g.in_bbox(g.bbox[0], yi) {
                        let (a, b) = self.hull_span(g, y as f32);
                        lo = lo.min(a);
                        hi = hi.max(b);
                    }
                }
                if lo > hi {
                    (0, 0)
                } else {
                    // One pixel of slack around the exact span, for rounding.
                    let lo = (floor_i32(lo.max(-1.0)) - 1).max(x_lo as i32) as usize;
                    let hi = (floor_i32(hi.min(w as f32)) + 2).min(x_hi as i32).max(0) as usize;
                    (lo.min(hi), hi)
                }
            };
            let mut x0 = xa;
            while x0 < xb {
                let n = CHUNK.min(xb - x0);
                let mut albedo = [0.0f32; CHUNK];
                let (lo, hi) = (s_lo.max(x0), s_hi.min(x0 + n));
                if lo > x0 || hi < x0 + n {
                    // Some lanes are not resolved by `robot_chunk`.
                    self.ground_chunk(f, x0, n, y, (x_lo, x_hi), &mut albedo);
                }
                if lo < hi {
                    self.robot_chunk(f, x0, y, lo - x0, hi - x0, &mut albedo);
                }
                self.sensor_chunk(&f.sensor, x0, y, &albedo, &mut out[x0 - xa..x0 - xa + n]);
                x0 += n;
            }
        }
    }

    /// Pixels `lo..hi` of the chunk at `(x0, y)`, which may see the robot: lanes whose
    /// footprint lies inside one cell of the plate top are resolved in vector loops (plain
    /// arrays, no short-circuit logic, so the compiler vectorises them), the others (cell
    /// edges, the outline, the sides) by [`Renderer::shade`].
    #[inline(always)]
    pub(super) fn robot_chunk(
        &self,
        f: &FrameSetup,
        x0: usize,
        y: usize,
        lo: usize,
        hi: usize,
        albedo: &mut [f32; CHUNK],
    ) {
        let mut a = [0.0f32; CHUNK];
        let mut b = [0.0f32; CHUNK];
        // The ray Jacobian d(a, b)/d(u, v), row-major, per lane.
        let mut r = [[0.0f32; CHUNK]; 4];
        match &self.rays {
            None => {
                let (xf, yf) = (x0 as f32, y as f32);
                for i in 0..CHUNK {
                    a[i] = xf + IOTA[i];
                    b[i] = yf;
                    r[0][i] = 1.0;
                    r[3][i] = 1.0;
                }
            }
            Some(m) => {
                let base = y * self.width() as usize + x0;
                for i in lo..hi {
                    a[i] = m.xy[base + i][0];
                    b[i] = m.xy[base + i][1];
                    for (k, rk) in r.iter_mut().enumerate() {
                        rk[i] = m.jac[base + i][k];
                    }
                }
            }
        }
        let (plo, phi) = (self.plate_lo, self.plate_hi);
        let cells = &self.cells;
        // Lanes `lo..hi` (one bit each).
        let span = lane_span(lo, hi);
        let mut acc = [0.0f32; CHUNK];
        for g in &f.geoms[..f.n] {
            let mut val = [0.0f32; CHUNK];
            let mut flat = [false; CHUNK];
            // Footprint inside the plate top: `shade` would go straight to `tag_pixel` with
            // these `s, t, j, hs, ht`, so the lane calls it directly.
            let mut interior = [false; CHUNK];
            let mut s = [0.0f32; CHUNK];
            let mut t = [0.0f32; CHUNK];
            let mut hs = [0.0f32; CHUNK];
            let mut ht = [0.0f32; CHUNK];
            let mut jm = [[0.0f32; CHUNK]; 4];
            // The ray meets the plate's plane in front of the camera.
            let mut front = [false; CHUNK];
            if g.top_visible && !g.underground {
                let h = &g.top;
                // The same arithmetic as `shade` and `tag_pixel`.
                let mut inv = [0.0f32; CHUNK];
                for i in 0..CHUNK {
                    let (ns, nt, d) = hom3(h, a[i], b[i]);
                    front[i] = d > 0.0;
                    inv[i] = 1.0 / d;
                    s[i] = ns * inv[i];
                    t[i] = nt * inv[i];
                }
                for i in 0..CHUNK {
                    let j0 = (h[0] - s[i] * h[6]) * inv[i];
                    let j1 = (h[1] - s[i] * h[7]) * inv[i];
                    let j2 = (h[3] - t[i] * h[6]) * inv[i];
                    let j3 = (h[4] - t[i] * h[7]) * inv[i];
                    // mul2(jh, jr)
                    let m0 = j0 * r[0][i] + j1 * r[2][i];
                    let m1 = j0 * r[1][i] + j1 * r[3][i];
                    let m2 = j2 * r[0][i] + j3 * r[2][i];
                    let m3 = j2 * r[1][i] + j3 * r[3][i];
                    hs[i] = 0.5 * (m0.abs() + m1.abs());
                    ht[i] = 0.5 * (m2.abs() + m3.abs());
                    jm[0][i] = m0;
                    jm[1][i] = m1;
                    jm[2][i] = m2;
                    jm[3][i] = m3;
                }
                // The cell lookup is `plate_cell`'s, written out as an index loop and a
                // gather loop: calling it from one loop here made the circle ~6 % slower.
                // A flat lane's cell is on the plate top, so in the table; the other lanes'
                // entries are read and discarded.
                let mut idx = [0u32; CHUNK];
                for i in 0..CHUNK {
                    interior[i] = front[i]
                        & (s[i] - hs[i] > plo)
                        & (s[i] + hs[i] < phi)
                        & (t[i] - ht[i] > plo)
                        & (t[i] + ht[i] < phi);
                    let ds = s[i] - floor_i32_finite(s[i] + 0.5) as f32;
                    let dt = t[i] - floor_i32_finite(t[i] + 0.5) as f32;
                    flat[i] = interior[i] & (ds.abs() >= hs[i]) & (dt.abs() >= ht[i]);
                    idx[i] = cells.index(floor_i32_finite(s[i]), floor_i32_finite(t[i]));
                }
                // Only the flat lanes keep this value (every other lane of `lo..hi` is
                // resolved below): a chunk with none (the box's sides, the outline) skips
                // the gather.
                if lane_mask(&flat) & span != 0 {
                    for i in 0..CHUNK {
                        val[i] = cells.at(idx[i]);
                    }
                }
            }
            // The lanes of `lo..hi` that the vector loops above did not resolve (one bit
            // each); a chunk inside one cell per lane (most of the plate top when the tag
            // fills the frame) has none and skips straight to the sum.
            let mut rest = 0u64;
            if self.fast {
                rest = !lane_mask(&flat) & span;
            } else {
                // The reference path: every lane near the robot by the per-pixel shading.
                for (i, inner) in interior.iter_mut().enumerate().take(hi).skip(lo) {
                    rest |= 1u64 << i;
                    *inner = false;
                }
            }
            if rest != 0 {
                let (bx, by) = ((x0 as i32, (x0 + CHUNK) as i32 - 1), y as i32);
                // The chunk's columns all inside the instant's pixel box (the usual case
                // near the robot): no per-lane box test.
                let all_in = g.in_bbox(bx.0, by) & g.in_bbox(bx.1, by);
                // Cell-edge lanes, compacted and resolved a vector at a time.
                let mut edges = [0u8; CHUNK];
                let mut n_edges = 0;
                // Lanes in the pixel box whose footprint leaves the plate interior (sides,
                // ground, outline): `shade` past its `tag_pixel` return.
                let mut outer = 0u64;
                if all_in {
                    // Every lane is in the box: the two sets are bit masks of `interior`,
                    // and only the cell-edge lanes are visited to compact them.
                    let inner = lane_mask(&interior);
                    outer = rest & !inner;
                    let mut m = rest & inner;
                    while m != 0 {
                        edges[n_edges] = m.trailing_zeros() as u8;
                        n_edges += 1;
                        m &= m - 1;
                    }
                } else {
                    let mut m = rest;
                    while m != 0 {
                        let i = m.trailing_zeros() as usize;
                        m &= m - 1;
                        edges[n_edges] = i as u8;
                        let in_box = g.in_bbox((x0 + i) as i32, by);
                        n_edges += (interior[i] & in_box) as usize;
                        outer |= ((!interior[i] & in_box) as u64) << i;
                    }
                }
                let mut done = [false; CHUNK];
                // The vector pass costs a whole chunk of ground lookups: worth it from about
                // a vector of such lanes (fewer, at the outline's ends, take `shade`).
                if self.fast && outer.count_ones() >= OFF_PLATE_MIN_LANES && !g.underground {
                    self.off_plate(
                        g, &a, &b, &r, &s, &t, &hs, &ht, &front, outer, &mut val, &mut done,
                    );
                }
                self.tag_edges(
                    &edges[..n_edges],
                    &s,
                    &t,
                    &jm,
                    &hs,
                    &ht,
                    &mut val,
                    &mut done,
                );
                if self.fast {
                    self.tag_sampled(
                        &edges[..n_edges],
                        &s,
                        &t,
                        &jm,
                        &hs,
                        &ht,
                        &mut val,
                        &mut done,
                    );
                }
                // The lanes no vector pass resolved.
                let mut m = rest & !lane_mask(&done);
                while m != 0 {
                    let i = m.trailing_zeros() as usize;
                    m &= m - 1;
                    let x = x0 + i;
                    val[i] = if all_in || g.in_bbox(x as i32, by) {
                        if interior[i] {
                            let j = [jm[0][i], jm[1][i], jm[2][i], jm[3][i]];
                            self.tag_pixel(s[i], t[i], j, hs[i], ht[i])
                        } else {
                            let jr = [r[0][i], r[1][i], r[2][i], r[3][i]];
                            self.shade(g, a[i], b[i], jr)
                        }
                    } else if g.underground {
                        0.0
                    } else {
                        self.ground_plain(g, a[i], b[i])
                    };
                }
            }
            // Lanes outside `lo..hi` are summed too (never read), so the loop vectorises.
            for i in 0..CHUNK {
                acc[i] += val[i];
            }
        }
        for i in lo..hi {
            albedo[i] = acc[i] * f.inv_n;
        }
    }

    /// [`Renderer::shade`] past its plate-interior case for the lanes of a chunk, in vector
    /// loops: lanes whose centre lies beyond the classification margin of the box's outline
    /// get the shadowed ground, lanes whose footprint misses the plate top and lands inside
    /// the box's footprint on the ground get the sides' albedo; `val` and `done` are set for
    /// those. The rest (the outline, supersampled) is left to `shade`. Each lane's
    /// arithmetic is `shade`'s (`s, t, hs, ht, front` are the plate top's from the caller),
    /// so the values are bit-identical; only the lanes of `outer` (one bit each) are set,
    /// and the caller skips instants underground.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn off_plate(
        &self,
        g: &PoseGeom,
        a: &[f32; CHUNK],
        b: &[f32; CHUNK],
        r: &[[f32; CHUNK]; 4],
        s: &[f32; CHUNK],
        t: &[f32; CHUNK],
        hs: &[f32; CHUNK],
        ht: &[f32; CHUNK],
        front: &[bool; CHUNK],
        outer: u64,
        val: &mut [f32; CHUNK],
        done: &mut [bool; CHUNK],
    ) {
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        let mut off_top = [false; CHUNK];
        if g.top_visible {
            for i in 0..CHUNK {
                off_top[i] = front[i]
                    & ((s[i] + hs[i] < lo)
                        | (s[i] - hs[i] > hi)
                        | (t[i] + ht[i] < lo)
                        | (t[i] - ht[i] > hi));
            }
        }
        let mut far = [false; CHUNK];
        if !g.whole {
            let mut dist = [f32::MIN; CHUNK];
            for l in &g.hull[..g.n_hull] {
                for i in 0..CHUNK {
                    dist[i] = dist[i].max(l[0] * a[i] + l[1] * b[i] + l[2]);
                }
            }
            for i in 0..CHUNK {
                far[i] = dist[i] > self.margin;
            }
        }
        let gr = &g.ground;
        let mut seen = [false; CHUNK];
        let mut gx = [0.0f32; CHUNK];
        let mut gy = [0.0f32; CHUNK];
        let mut sg = [0.0f32; CHUNK];
        let mut tg = [0.0f32; CHUNK];
        let mut inside = [false; CHUNK];
        for i in 0..CHUNK {
            let den = row(gr, 4, a[i], b[i]);
            seen[i] = den > 0.0;
            let inv = 1.0 / den;
            gx[i] = row(gr, 0, a[i], b[i]) * inv;
            gy[i] = row(gr, 1, a[i], b[i]) * inv;
            let (s, t) = (row(gr, 2, a[i], b[i]) * inv, row(gr, 3, a[i], b[i]) * inv);
            sg[i] = s;
            tg[i] = t;
            let j = mul2(
                plane_jacobian(gr, 2, s, t, inv),
                [r[0][i], r[1][i], r[2][i], r[3][i]],
            );
            let hs = 0.5 * (j[0].abs() + j[1].abs());
            let ht = 0.5 * (j[2].abs() + j[3].abs());
            inside[i] = seen[i] & (s - hs > lo) & (s + hs < hi) & (t - ht > lo) & (t + ht < hi);
        }
        // The shadowed ground is only taken by the lanes of `outer` beyond the margin: a
        // chunk whose such lanes all see the box's sides (low beside the box) skips it.
        let mut dark = [0.0f32; CHUNK];
        if lane_mask(&far) & outer != 0 {
            let mut tex = [0.0f32; CHUNK];
            self.texture.sample_chunk(&gx, &gy, &mut tex);
            dark = tex;
            if self.any_in_shadow(&sg, &tg) {
                for i in 0..CHUNK {
                    dark[i] = tex[i] * (1.0 - self.shadow(sg[i], tg[i]));
                }
            }
        }
        // Values, not fields, in the selects (a select between two loads compiles to a load
        // through a selected address, lane by lane).
        let (sky, side_albedo) = (self.sky, self.side);
        for i in 0..CHUNK {
            let ground = if seen[i] { dark[i] } else { sky };
            let side = off_top[i] & inside[i];
            let v = if far[i] { ground } else { side_albedo };
            let take = (far[i] | side) & ((outer >> i) & 1 != 0);
            val[i] = if take { v } else { val[i] };
            done[i] = take;
        }
    }

    /// Whether any of the ground points `(s, t)` (cell coordinates) may lie within the
    /// contact shadow's reach. When none does, [`Renderer::shadow`] is zero at every one
    /// (`tex * (1 - 0)` is `tex`) and the caller skips it. A point at least the radius
    /// times `1 + 1e-3` beyond the footprint along one axis is out of reach: the rounding of
    /// `shadow`'s distance is below `1e-6` relative. NaN counts as within reach.
    #[inline(always)]
    pub(super) fn any_in_shadow(&self, s: &[f32; CHUNK], t: &[f32; CHUNK]) -> bool {
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        let reach = self.shadow_radius_cells * (1.0 + 1e-3);
        let mut near = 0u32;
        for i in 0..CHUNK {
            let dx = (lo - s[i]).max(s[i] - hi);
            let dy = (lo - t[i]).max(t[i] - hi);
            near |= (!((dx >= reach) | (dy >= reach))) as u32;
        }
        near != 0
    }

    /// The pixels `x` on row `y` (pinhole ray coordinates) within the classification margin
    /// of the box's outline: the interval `[lo, hi]` (empty if `lo > hi`).
    pub(super) fn hull_span(&self, g: &PoseGeom, y: f32) -> (f32, f32) {
        if g.whole {
            return (f32::NEG_INFINITY, f32::INFINITY);
        }
        let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
        for l in &g.hull[..g.n_hull] {
            // l0 x + l1 y + l2 <= margin
            let r = self.margin - l[1] * y - l[2];
            if l[0] > 1e-6 {
                hi = hi.min(r / l[0]);
            } else if l[0] < -1e-6 {
                lo = lo.max(r / l[0]);
            } else if r < 0.0 {
                return (f32::INFINITY, f32::NEG_INFINITY);
            }
        }
        (lo, hi)
    }

    /// Ground (or sky) for the `CHUNK` pixels from `(x0, y)` (past the first `n` the values
    /// are computed for made-up rays and ignored), averaged over the instants; with the
    /// robot's contact shadow on the pixels whose full-frame chunk (the `CHUNK` pixels from a
    /// multiple of `CHUNK`) overlaps the row's robot span `x_lo..x_hi`. That is the full
    /// render's decision, taken per pixel so that a window starting anywhere repeats it.
    #[inline(always)]
    pub(super) fn ground_chunk(
        &self,
        f: &FrameSetup,
        x0: usize,
        n: usize,
        y: usize,
        (x_lo, x_hi): (usize, usize),
        albedo: &mut [f32; CHUNK],
    ) {
        let w = self.width() as usize;
        // In `i32` (columns are far below 2^31), which the vector units compare natively.
        let (x0i, wi, lo_i, hi_i) = (x0 as i32, w as i32, x_lo as i32, x_hi as i32);
        let overlaps = |start: i32| (lo_i < (start + CHUNK as i32).min(wi)) & (hi_i > start);
        let (shade, shadow) = if x0.is_multiple_of(CHUNK) {
            // A full-frame chunk (every full render's, most of a window's): one decision.
            let sh = overlaps(x0i);
            ([sh; CHUNK], sh)
        } else {
            let mut shade = [false; CHUNK];
            for (i, sh) in shade.iter_mut().enumerate() {
                *sh = overlaps((x0i + i as i32) & !(CHUNK as i32 - 1));
            }
            (shade, lane_mask(&shade) & lane_span(0, n) != 0)
        };
        let mut a = [0.0f32; CHUNK];
        let mut b = [0.0f32; CHUNK];
        match &self.rays {
            None => {
                let (xf, yf) = (x0 as f32, y as f32);
                for i in 0..CHUNK {
                    a[i] = xf + IOTA[i];
                    b[i] = yf;
                }
            }
            Some(m) => {
                let row = &m.xy[y * w..(y + 1) * w];
                for i in 0..n {
                    a[i] = row[x0 + i][0];
                    b[i] = row[x0 + i][1];
                }
            }
        }
        // A value, not a field, in the select of the sum (a select between two loads
        // compiles to a load through a selected address, lane by lane).
        let sky = self.sky;
        let mut acc = [0.0f32; CHUNK];
        for g in &f.geoms[..f.n] {
            if g.underground {
                continue;
            }
            let h = &g.ground;
            let mut tx = [0.0f32; CHUNK];
            let mut ty = [0.0f32; CHUNK];
            let mut inv = [0.0f32; CHUNK];
            for i in 0..CHUNK {
                let den = h[12] * a[i] + h[13] * b[i] + h[14];
                // Rays that miss the ground get inv = 0 (and the sky below).
                inv[i] = if den > 0.0 { 1.0 / den } else { 0.0 };
                tx[i] = (h[0] * a[i] + h[1] * b[i] + h[2]) * inv[i];
                ty[i] = (h[3] * a[i] + h[4] * b[i] + h[5]) * inv[i];
            }
            let mut tex = [0.0f32; CHUNK];
            self.texture.sample_chunk(&tx, &ty, &mut tex);
            if shadow {
                let mut s = [0.0f32; CHUNK];
                let mut t = [0.0f32; CHUNK];
                for i in 0..CHUNK {
                    s[i] = (h[6] * a[i] + h[7] * b[i] + h[8]) * inv[i];
                    t[i] = (h[9] * a[i] + h[10] * b[i] + h[11]) * inv[i];
                }
                if self.any_in_shadow(&s, &t) {
                    for i in 0..CHUNK {
                        let dark = tex[i] * (1.0 - self.shadow(s[i], t[i]));
                        tex[i] = if shade[i] { dark } else { tex[i] };
                    }
                }
            }
            for i in 0..CHUNK {
                acc[i] += if inv[i] > 0.0 { tex[i] } else { sky };
            }
        }
        for i in 0..CHUNK {
            albedo[i] = acc[i] * f.inv_n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{CameraParams, TargetParams};

    /// The packed masks against a bit-by-bit loop, over patterns that set each lane alone,
    /// all lanes, none, and pseudo-random mixes.
    #[test]
    fn lane_masks_pack_every_lane() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut patterns = vec![0u64, u64::MAX];
        patterns.extend((0..64).map(|i| 1u64 << i));
        for _ in 0..200 {
            x = crate::camera::noise::mix64(x);
            patterns.push(x);
        }
        for p in patterns {
            let v: [bool; CHUNK] = std::array::from_fn(|i| (p >> i) & 1 != 0);
            assert_eq!(lane_mask(&v), p, "{p:#x}");
        }
        for lo in 0..=CHUNK {
            for hi in lo..=CHUNK {
                let want = (lo..hi).fold(0u64, |m, i| m | 1 << i);
                assert_eq!(lane_span(lo, hi), want, "{lo}..{hi}");
            }
        }
    }

    /// Chunks of ground points swept across the shadow's reach, along each axis and the
    /// diagonals: wherever `any_in_shadow` lets the caller skip the shadow, it is zero at
    /// every point (and it is not skipped everywhere).
    #[test]
    fn skipped_shadow_is_zero() {
        let r = Renderer::new(&CameraParams::default(), &TargetParams::default(), 1).unwrap();
        let (lo, hi, reach) = (r.plate_lo, r.plate_hi, r.shadow_radius_cells);
        let mut skipped = 0;
        for step in 0..400 {
            // Across the reach in steps of 1e-4 of it (the skip starts at 1 + 1e-3), then out
            // to twice the reach.
            let d =
                reach * (0.995 + (step % 100) as f32 * 1e-4) + (step / 100) as f32 * 0.3 * reach;
            for (ds, dt) in [
                (1.0f32, 0.0f32),
                (0.0, 1.0),
                (-1.0, 0.0),
                (0.0, -1.0),
                (0.7, 0.7),
            ] {
                let mut s = [0.0f32; CHUNK];
                let mut t = [0.0f32; CHUNK];
                for i in 0..CHUNK {
                    let along = (i as f32 / CHUNK as f32 - 0.5) * (hi - lo);
                    let c = 0.5 * (lo + hi);
                    let out = 0.5 * (hi - lo) + d;
                    s[i] = c + ds * out + dt * along;
                    t[i] = c + dt * out + ds * along;
                }
                if !r.any_in_shadow(&s, &t) {
                    skipped += 1;
                    for i in 0..CHUNK {
                        assert_eq!(r.shadow(s[i], t[i]), 0.0, "({}, {})", s[i], t[i]);
                    }
                }
            }
        }
        assert!(skipped > 0 && skipped < 2000, "{skipped} chunks skipped");
    }
}
