//! CPU reference of `render::rasterize`: the same fixed-point coverage, the same depth
//! arithmetic (the same f32 operations in the same order, unfused) and the same tie rule,
//! so triangle ids match the GPU exactly; barycentrics match to float rounding.

use crate::gpu::GpuError;
use crate::render::rasterize::{RasterShape, SUBPIXEL_BITS};

const HALF_PIXEL: i32 = 1 << (SUBPIXEL_BITS - 1);
/// Edge functions are split at 2^10 so every partial product fits in i32 (see `edge`).
const SPLIT_BITS: i32 = 10;
const SPLIT_MASK: i32 = (1 << SPLIT_BITS) - 1;

/// A vertex snapped to the subpixel grid, or None when the triangle must be culled: w <= 0,
/// z outside [0, w], or x or y outside the guard band [-2w, 2w].
pub(crate) fn snap(c: [f32; 4], width: u32, height: u32) -> Option<[i32; 2]> {
    let [x, y, z, w] = c;
    let inside = w > 0.0 && z >= 0.0 && z <= w && x.abs() <= 2.0 * w && y.abs() <= 2.0 * w;
    if !inside {
        return None;
    }
    // (q + 1) * W/2 pixels, times 2^SUBPIXEL_BITS; y flipped so row 0 is the top.
    let sx = (width as f32) * (HALF_PIXEL as f32);
    let sy = (height as f32) * (HALF_PIXEL as f32);
    let px = ((x / w + 1.0) * sx).round_ties_even() as i32;
    let py = ((1.0 - y / w) * sy).round_ties_even() as i32;
    Some([px, py])
}

/// The edge function (b - a) x (p - a) = ex * dy - ey * dx, exactly, without 64-bit integers
/// (WGSL has none): dy and dx are split into high and low parts at 2^10, so with every operand
/// under 2^19 in magnitude (the guard band at 1024 pixels) each partial sum stays under 2^30.
/// Returns (sign, value as f32).
pub(crate) fn edge(a: [i32; 2], b: [i32; 2], p: [i32; 2]) -> (i32, f32) {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let (dx, dy) = (p[0] - a[0], p[1] - a[1]);
    let t1 = ex * (dy >> SPLIT_BITS) - ey * (dx >> SPLIT_BITS);
    let t2 = ex * (dy & SPLIT_MASK) - ey * (dx & SPLIT_MASK);
    // value = hi * 2^10 + lo with 0 <= lo < 2^10, so hi alone decides the sign unless it is 0.
    let hi = t1 + (t2 >> SPLIT_BITS);
    let lo = t2 & SPLIT_MASK;
    let sign = if hi != 0 { hi.signum() } else { (lo != 0) as i32 };
    (sign, hi as f32 * (1 << SPLIT_BITS) as f32 + lo as f32)
}

/// Top-left rule in y-down screen space for the edge a -> b of a triangle whose orientation
/// sign is `flip`: a pixel centre exactly on an edge belongs to the triangle when the edge is a
/// top edge (horizontal, interior below) or a left edge, so shared edges are covered once.
pub(crate) fn top_left(a: [i32; 2], b: [i32; 2], flip: i32) -> bool {
    let (ex, ey) = (flip * (b[0] - a[0]), flip * (b[1] - a[1]));
    ey < 0 || (ey == 0 && ex > 0)
}

/// Per-triangle setup shared by the passes.
pub(crate) struct Setup {
    pub p: [[i32; 2]; 3],
    pub flip: i32,
    pub depth: [f32; 3],
    /// Inclusive pixel bounds, clamped to the image.
    pub lo: [i32; 2],
    pub hi: [i32; 2],
}

pub(crate) fn setup(c: [[f32; 4]; 3], width: u32, height: u32) -> Option<Setup> {
    let p = [
        snap(c[0], width, height)?,
        snap(c[1], width, height)?,
        snap(c[2], width, height)?,
    ];
    let (flip, _) = edge(p[0], p[1], p[2]);
    if flip == 0 {
        return None;
    }
    let min = |k: usize| p[0][k].min(p[1][k]).min(p[2][k]);
    let max = |k: usize| p[0][k].max(p[1][k]).max(p[2][k]);
    let size = [width as i32, height as i32];
    let mut lo = [0; 2];
    let mut hi = [0; 2];
    for k in 0..2 {
        // Pixel centres sit at (i + 1/2) pixels; keep those inside [min, max].
        lo[k] = ((min(k) - HALF_PIXEL + (1 << SUBPIXEL_BITS) - 1) >> SUBPIXEL_BITS).max(0);
        hi[k] = ((max(k) - HALF_PIXEL) >> SUBPIXEL_BITS).min(size[k] - 1);
        if lo[k] > hi[k] {
            return None;
        }
    }
    let depth = [c[0][2] / c[0][3], c[1][2] / c[1][3], c[2][2] / c[2][3]];
    Some(Setup {
        p,
        flip,
        depth,
        lo,
        hi,
    })
}

/// The depth test value z/w at pixel (x, y) when the triangle covers its centre.
pub(crate) fn cover(t: &Setup, x: i32, y: i32) -> Option<f32> {
    let s = [
        (x << SUBPIXEL_BITS) + HALF_PIXEL,
        (y << SUBPIXEL_BITS) + HALF_PIXEL,
    ];
    let [p0, p1, p2] = t.p;
    let edges = [(p1, p2), (p2, p0), (p0, p1)];
    let mut e = [0.0f32; 3];
    for (i, &(a, b)) in edges.iter().enumerate() {
        let (sign, value) = edge(a, b, s);
        let inside = sign * t.flip > 0 || (sign == 0 && top_left(a, b, t.flip));
        if !inside {
            return None;
        }
        e[i] = value;
    }
    let sum = e[0] + e[1] + e[2];
    let s = [e[0] / sum, e[1] / sum, e[2] / sum];
    let d = s[2] * t.depth[2] + (s[1] * t.depth[1] + s[0] * t.depth[0]);
    // Positive floats order like their bits; -0 and NaN must not win the u32 comparison.
    Some(if d > 0.0 { d } else { 0.0 })
}

/// The continuous (unsnapped) pixel quantities the outputs and gradients are made of.
pub(crate) struct Bary {
    pub q: [[f32; 2]; 3],
    pub a: [[f32; 2]; 3],
    pub area: [f32; 3],
    pub t: [f32; 3],
    pub t_sum: f32,
    pub d: [f32; 3],
    pub u: f32,
    pub v: f32,
    pub depth: f32,
}

/// Pixel centre in NDC (y up).
pub(crate) fn pixel_ndc(x: u32, y: u32, width: u32, height: u32) -> [f32; 2] {
    [
        (x as f32 + 0.5) * (2.0 / width as f32) - 1.0,
        1.0 - (y as f32 + 0.5) * (2.0 / height as f32),
    ]
}

fn cross(a: [f32; 2], b: [f32; 2]) -> f32 {
    a[0] * b[1] - a[1] * b[0]
}

/// Perspective-correct barycentrics from the clip positions, taken relative to the pixel
/// centre r so that small triangles do not lose their area to cancellation: area_i is the
/// screen-space edge function of vertex i, t_i = area_i / w_i, u = t0 / sum t, v = t1 / sum t.
pub(crate) fn bary(c: [[f32; 4]; 3], r: [f32; 2]) -> Bary {
    let q = c.map(|c| [c[0] / c[3], c[1] / c[3]]);
    let a = q.map(|q| [q[0] - r[0], q[1] - r[1]]);
    let area = [cross(a[1], a[2]), cross(a[2], a[0]), cross(a[0], a[1])];
    let t = [area[0] / c[0][3], area[1] / c[1][3], area[2] / c[2][3]];
    let t_sum = t[0] + t[1] + t[2];
    let d = c.map(|c| c[2] / c[3]);
    let a_sum = area[0] + area[1] + area[2];
    let depth = (area[0] * d[0] + area[1] * d[1] + area[2] * d[2]) / a_sum;
    Bary {
        q,
        a,
        area,
        t,
        t_sum,
        d,
        u: t[0] / t_sum,
        v: t[1] / t_sum,
        depth,
    }
}

fn corners(clip: &[[f32; 4]], tri: [u32; 3], view: usize, vertices: usize) -> Option<[[f32; 4]; 3]> {
    if tri.iter().any(|&i| i as usize >= vertices) {
        return None;
    }
    Some(tri.map(|i| clip[view * vertices + i as usize]))
}

/// Reference of `rasterize_forward`: clip [V, N, 4], triangles [F, 3] -> [V, H, W, 4]
/// (u, v, z/w, triangle id + 1; zeros where no triangle covers the pixel centre).
pub fn rasterize_forward(
    clip: &[[f32; 4]],
    triangles: &[[u32; 3]],
    shape: RasterShape,
) -> Result<Vec<[f32; 4]>, GpuError> {
    shape.validate()?;
    let (w, h) = (shape.width as usize, shape.height as usize);
    let n = shape.vertices as usize;
    if clip.len() < shape.views as usize * n {
        return Err(GpuError::Limit(format!(
            "clip holds {} positions, {} views x {} vertices wanted",
            clip.len(),
            shape.views,
            n
        )));
    }
    let mut out = vec![[0.0f32; 4]; shape.views as usize * h * w];
    let mut best = vec![(u32::MAX, u32::MAX); w * h];
    for view in 0..shape.views as usize {
        best.fill((u32::MAX, u32::MAX));
        for (f, &tri) in triangles.iter().enumerate() {
            let Some(c) = corners(clip, tri, view, n) else {
                continue;
            };
            let Some(t) = setup(c, shape.width, shape.height) else {
                continue;
            };
            for y in t.lo[1]..=t.hi[1] {
                for x in t.lo[0]..=t.hi[0] {
                    if let Some(d) = cover(&t, x, y) {
                        // Nearest wins; at equal depth the smaller triangle id.
                        let key = (d.to_bits(), f as u32);
                        let slot = &mut best[y as usize * w + x as usize];
                        if key < *slot {
                            *slot = key;
                        }
                    }
                }
            }
        }
        for y in 0..h {
            for x in 0..w {
                let (_, f) = best[y * w + x];
                if f == u32::MAX {
                    continue;
                }
                let Some(c) = corners(clip, triangles[f as usize], view, n) else {
                    continue;
                };
                let b = bary(c, pixel_ndc(x as u32, y as u32, shape.width, shape.height));
                out[(view * h + y) * w + x] = [b.u, b.v, b.depth, (f + 1) as f32];
            }
        }
    }
    Ok(out)
}

/// Reference of `rasterize_backward`: gradients of (u, v, z/w) per pixel, drast [V, H, W, 4]
/// (the fourth channel is ignored), to clip positions [V, N, 4]. Accumulates in f64.
pub fn rasterize_backward(
    clip: &[[f32; 4]],
    triangles: &[[u32; 3]],
    rast: &[[f32; 4]],
    drast: &[[f32; 4]],
    shape: RasterShape,
) -> Vec<[f32; 4]> {
    let (w, h) = (shape.width as usize, shape.height as usize);
    let n = shape.vertices as usize;
    let mut dclip = vec![[0.0f64; 4]; shape.views as usize * n];
    for view in 0..shape.views as usize {
        for y in 0..h {
            for x in 0..w {
                let pix = (view * h + y) * w + x;
                let id = rast[pix][3] as usize;
                if id == 0 || id > triangles.len() {
                    continue;
                }
                let tri = triangles[id - 1];
                let Some(c) = corners(clip, tri, view, n) else {
                    continue;
                };
                let r = pixel_ndc(x as u32, y as u32, shape.width, shape.height);
                let g = pixel_clip_gradient(c, r, drast[pix]);
                for k in 0..3 {
                    let d = &mut dclip[view * n + tri[k] as usize];
                    for j in 0..4 {
                        d[j] += g[k][j] as f64;
                    }
                }
            }
        }
    }
    dclip.into_iter().map(|d| d.map(|x| x as f32)).collect()
}

/// d(loss)/d(clip position of each corner) for one pixel, given d(loss)/d(u, v, z/w).
/// The chain: clip -> q = xy/w -> a = q - r -> area_i (cross products) -> t_i = area_i/w_i ->
/// (u, v) = (t0, t1)/sum t, and z/w = sum area_i d_i / sum area_i with d_i = z_i/w_i.
#[allow(clippy::needless_range_loop)] // three corners, indexed in parallel arrays
pub(crate) fn pixel_clip_gradient(c: [[f32; 4]; 3], r: [f32; 2], g: [f32; 4]) -> [[f32; 4]; 3] {
    let b = bary(c, r);
    let gb = [g[0], g[1], 0.0];
    let dot = g[0] * b.u + g[1] * b.v;
    let mut d_area = [0.0f32; 3];
    let mut dx = [[0.0f32; 4]; 3];
    let a_sum = b.area[0] + b.area[1] + b.area[2];
    for i in 0..3 {
        let w = c[i][3];
        let gt = (gb[i] - dot) / b.t_sum;
        d_area[i] = gt / w + g[2] * (b.d[i] - b.depth) / a_sum;
        let dd = g[2] * b.area[i] / a_sum;
        dx[i][2] = dd / w;
        dx[i][3] = -gt * b.t[i] / w - dd * b.d[i] / w;
    }
    let mut da = [[0.0f32; 2]; 3];
    // area_i = cross(a_j, a_k) for (i, j, k) cyclic.
    for i in 0..3 {
        let (j, k) = ((i + 1) % 3, (i + 2) % 3);
        da[j][0] += d_area[i] * b.a[k][1];
        da[j][1] -= d_area[i] * b.a[k][0];
        da[k][0] -= d_area[i] * b.a[j][1];
        da[k][1] += d_area[i] * b.a[j][0];
    }
    for i in 0..3 {
        let w = c[i][3];
        dx[i][0] = da[i][0] / w;
        dx[i][1] = da[i][1] / w;
        dx[i][3] -= (da[i][0] * b.q[i][0] + da[i][1] * b.q[i][1]) / w;
    }
    dx
}
