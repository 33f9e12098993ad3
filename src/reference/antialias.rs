//! CPU reference of `render::antialias`, the same pair tests in the same order. Accumulates
//! position gradients in f64.

use super::rasterize::{edge, snap};
use crate::render::antialias::NO_NEIGHBOR;
use crate::render::rasterize::RasterShape;

/// Screen orientation of triangle `f` in `view` from its snapped corners (exact, so both sides
/// classify silhouettes alike): +1 or -1, 0 when culled, degenerate or out of range.
fn orientation(clip: &[[f32; 4]], triangles: &[[u32; 3]], f: usize, view: usize, shape: &RasterShape) -> i32 {
    let n = shape.vertices as usize;
    let Some(t) = triangles.get(f) else { return 0 };
    if t.iter().any(|&i| i as usize >= n) {
        return 0;
    }
    let mut p = [[0i32; 2]; 3];
    for k in 0..3 {
        match snap(clip[view * n + t[k] as usize], shape.width, shape.height) {
            Some(s) => p[k] = s,
            None => return 0,
        }
    }
    edge(p[0], p[1], p[2]).0
}

/// Continuous pixel coordinates of a clip position (x right, y down, centres at i + 1/2).
fn pixel_xy(c: [f32; 4], shape: &RasterShape) -> [f32; 2] {
    [
        (c[0] / c[3] + 1.0) * (shape.width as f32 * 0.5),
        (1.0 - c[1] / c[3]) * (shape.height as f32 * 0.5),
    ]
}

/// A silhouette edge crossing the segment between the centres of pixels A and B.
pub(crate) struct Hit {
    /// Pixel indices of the occluder's side and the other side.
    pub occluder: usize,
    pub other: usize,
    /// Where the edge crosses, 0 at the occluder's centre, 1 at the other's.
    pub t: f32,
    /// The edge's vertex indices and pixel positions.
    pub va: usize,
    pub vb: usize,
    pub a: [f32; 2],
    pub b: [f32; 2],
    pub s: f32,
    /// Axis of the pair (0 horizontal, 1 vertical) and +1 when the other pixel lies in + axis.
    pub axis: usize,
    pub dir: f32,
}

impl Hit {
    /// The pixel whose value is blended, and by how much of the other side.
    pub fn blend(&self) -> (usize, usize, f32) {
        if self.t > 0.5 {
            (self.other, self.occluder, self.t - 0.5)
        } else {
            (self.occluder, self.other, 0.5 - self.t)
        }
    }
}

/// The pair (x, y) and its neighbour along `axis`. Pixels covered by different triangles (or
/// one by none) are tested against the edges of the nearer one (the occluder) that are
/// silhouettes in this view: boundary edges, edges whose neighbour is not drawn, and edges
/// whose neighbour faces the other way.
#[allow(clippy::too_many_arguments)]
pub(crate) fn pair(
    rast: &[[f32; 4]],
    clip: &[[f32; 4]],
    triangles: &[[u32; 3]],
    neighbors: &[[u32; 3]],
    shape: &RasterShape,
    view: usize,
    x: usize,
    y: usize,
    axis: usize,
) -> Option<Hit> {
    let (w, h) = (shape.width as usize, shape.height as usize);
    let (xb, yb) = if axis == 0 { (x + 1, y) } else { (x, y + 1) };
    if xb >= w || yb >= h {
        return None;
    }
    let ia = (view * h + y) * w + x;
    let ib = (view * h + yb) * w + xb;
    let (ra, rb) = (rast[ia], rast[ib]);
    if ra[3] == rb[3] {
        return None;
    }
    let a_occludes = rb[3] == 0.0 || (ra[3] != 0.0 && (ra[2], ra[3]) < (rb[2], rb[3]));
    let (occluder, other) = if a_occludes { (ia, ib) } else { (ib, ia) };
    let f = rast[occluder][3] as usize - 1;
    let sign = orientation(clip, triangles, f, view, shape);
    if sign == 0 || f >= neighbors.len() {
        return None;
    }
    let dir = if a_occludes { 1.0 } else { -1.0 };
    let centre = if a_occludes {
        [x as f32 + 0.5, y as f32 + 0.5]
    } else {
        [xb as f32 + 0.5, yb as f32 + 0.5]
    };
    let (k, j) = (axis, 1 - axis);
    let n = shape.vertices as usize;
    for i in 0..3 {
        let nb = neighbors[f][i];
        let silhouette = nb == NO_NEIGHBOR || orientation(clip, triangles, nb as usize, view, shape) != sign;
        if !silhouette {
            continue;
        }
        let (va, vb) = (triangles[f][i] as usize, triangles[f][(i + 1) % 3] as usize);
        let a = pixel_xy(clip[view * n + va], shape);
        let b = pixel_xy(clip[view * n + vb], shape);
        let d = b[j] - a[j];
        if d == 0.0 {
            continue;
        }
        let s = (centre[j] - a[j]) / d;
        if !(0.0..=1.0).contains(&s) {
            continue;
        }
        let cross = a[k] + s * (b[k] - a[k]);
        let t = (cross - centre[k]) * dir;
        if t > 0.0 && t < 1.0 {
            return Some(Hit {
                occluder,
                other,
                t,
                va,
                vb,
                a,
                b,
                s,
                axis,
                dir,
            });
        }
    }
    None
}

/// The four pairs a pixel belongs to, as (x, y, axis) of their first pixel.
pub(crate) fn pairs_of(x: usize, y: usize) -> [Option<(usize, usize, usize)>; 4] {
    [
        Some((x, y, 0)),
        x.checked_sub(1).map(|x| (x, y, 0)),
        Some((x, y, 1)),
        y.checked_sub(1).map(|y| (x, y, 1)),
    ]
}

/// Reference of `antialias_forward`: color [V, H, W, C] -> [V, H, W, C].
#[allow(clippy::too_many_arguments)]
pub fn antialias_forward(
    color: &[f32],
    rast: &[[f32; 4]],
    clip: &[[f32; 4]],
    triangles: &[[u32; 3]],
    neighbors: &[[u32; 3]],
    shape: RasterShape,
    channels: u32,
) -> Vec<f32> {
    let c = channels as usize;
    let (w, h) = (shape.width as usize, shape.height as usize);
    let mut out = color.to_vec();
    for view in 0..shape.views as usize {
        for y in 0..h {
            for x in 0..w {
                let p = (view * h + y) * w + x;
                for (px, py, axis) in pairs_of(x, y).into_iter().flatten() {
                    let Some(hit) = pair(rast, clip, triangles, neighbors, &shape, view, px, py, axis) else {
                        continue;
                    };
                    let (blended, from, f) = hit.blend();
                    if blended == p {
                        for k in 0..c {
                            out[p * c + k] += f * (color[from * c + k] - color[p * c + k]);
                        }
                    }
                }
            }
        }
    }
    out
}

/// Reference of `antialias_backward`: returns (dcolor [V, H, W, C], dclip [V, N, 4]).
#[allow(clippy::too_many_arguments)]
pub fn antialias_backward(
    color: &[f32],
    rast: &[[f32; 4]],
    clip: &[[f32; 4]],
    triangles: &[[u32; 3]],
    neighbors: &[[u32; 3]],
    dout: &[f32],
    shape: RasterShape,
    channels: u32,
) -> (Vec<f32>, Vec<[f32; 4]>) {
    let c = channels as usize;
    let (w, h) = (shape.width as usize, shape.height as usize);
    let n = shape.vertices as usize;
    let mut dcolor = dout.to_vec();
    let mut dclip = vec![[0.0f64; 4]; shape.views as usize * n];
    for view in 0..shape.views as usize {
        for y in 0..h {
            for x in 0..w {
                for axis in 0..2 {
                    let Some(hit) = pair(rast, clip, triangles, neighbors, &shape, view, x, y, axis) else {
                        continue;
                    };
                    let (blended, from, f) = hit.blend();
                    let mut gt = 0.0f32;
                    for k in 0..c {
                        let g = dout[blended * c + k];
                        dcolor[blended * c + k] -= f * g;
                        dcolor[from * c + k] += f * g;
                        gt += g * (color[hit.occluder * c + k] - color[hit.other * c + k]);
                    }
                    for (v, d) in [(hit.va, 0), (hit.vb, 1)] {
                        let g = edge_vertex_gradient(&hit, d, gt, clip[view * n + v], &shape);
                        for j in 0..4 {
                            dclip[view * n + v][j] += g[j] as f64;
                        }
                    }
                }
            }
        }
    }
    (dcolor, dclip.into_iter().map(|d| d.map(|x| x as f32)).collect())
}

/// d(loss)/d(clip) of the edge's endpoint `which` (0 = a, 1 = b) given d(loss)/dt = gt.
pub(crate) fn edge_vertex_gradient(
    hit: &Hit,
    which: usize,
    gt: f32,
    c: [f32; 4],
    shape: &RasterShape,
) -> [f32; 4] {
    let (k, j) = (hit.axis, 1 - hit.axis);
    let d = hit.b[j] - hit.a[j];
    let span = hit.b[k] - hit.a[k];
    let g_cross = gt * hit.dir;
    // cross = a_k + s (b_k - a_k), s = (centre_j - a_j) / (b_j - a_j).
    let mut dp = [0.0f32; 2];
    if which == 0 {
        dp[k] = g_cross * (1.0 - hit.s);
        dp[j] = g_cross * span * (hit.s - 1.0) / d;
    } else {
        dp[k] = g_cross * hit.s;
        dp[j] = -g_cross * span * hit.s / d;
    }
    // px = (x/w + 1) W/2, py = (1 - y/w) H/2.
    let (sx, sy) = (shape.width as f32 * 0.5, shape.height as f32 * 0.5);
    let w = c[3];
    [
        dp[0] * sx / w,
        -dp[1] * sy / w,
        0.0,
        (-dp[0] * sx * c[0] + dp[1] * sy * c[1]) / (w * w),
    ]
}

/// Every silhouette crossing found, as (occluder pixel, other pixel, edge vertex a, edge
/// vertex b, blended pixel): what decides which blends happen. The output is smooth in the
/// positions while this list and the triangle ids stay the same (it has a kink where a crossing
/// passes the midpoint and the blended pixel changes); finite-difference tests probe there only.
pub fn antialias_crossings(
    rast: &[[f32; 4]],
    clip: &[[f32; 4]],
    triangles: &[[u32; 3]],
    neighbors: &[[u32; 3]],
    shape: RasterShape,
) -> Vec<[usize; 5]> {
    let (w, h) = (shape.width as usize, shape.height as usize);
    let mut out = Vec::new();
    for view in 0..shape.views as usize {
        for y in 0..h {
            for x in 0..w {
                for axis in 0..2 {
                    if let Some(hit) = pair(rast, clip, triangles, neighbors, &shape, view, x, y, axis) {
                        out.push([hit.occluder, hit.other, hit.va, hit.vb, hit.blend().0]);
                    }
                }
            }
        }
    }
    out
}
