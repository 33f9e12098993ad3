//! CPU reference of `render::interpolate`. Accumulates gradients in f64.

use crate::render::rasterize::RasterShape;

fn corners(r: [f32; 4], triangles: &[[u32; 3]], vertices: usize) -> Option<[usize; 3]> {
    let id = r[3] as usize;
    if id == 0 || id > triangles.len() {
        return None;
    }
    let t = triangles[id - 1];
    if t.iter().any(|&i| i as usize >= vertices) {
        return None;
    }
    Some(t.map(|i| i as usize))
}

/// attributes [N, A], rast [V, H, W, 4] -> [V, H, W, A].
pub fn interpolate_forward(
    attributes: &[f32],
    triangles: &[[u32; 3]],
    rast: &[[f32; 4]],
    shape: RasterShape,
    attribute_count: u32,
) -> Vec<f32> {
    let a = attribute_count as usize;
    let mut out = vec![0.0f32; rast.len() * a];
    for (p, r) in rast.iter().enumerate() {
        let Some([i0, i1, i2]) = corners(*r, triangles, shape.vertices as usize) else {
            continue;
        };
        let w = 1.0 - r[0] - r[1];
        for k in 0..a {
            out[p * a + k] =
                r[0] * attributes[i0 * a + k] + r[1] * attributes[i1 * a + k] + w * attributes[i2 * a + k];
        }
    }
    out
}

/// Returns (dattributes [N, A], drast [V, H, W, 4] as (d u, d v, 0, 0)).
pub fn interpolate_backward(
    attributes: &[f32],
    triangles: &[[u32; 3]],
    rast: &[[f32; 4]],
    dout: &[f32],
    shape: RasterShape,
    attribute_count: u32,
) -> (Vec<f32>, Vec<[f32; 4]>) {
    let a = attribute_count as usize;
    let mut dattr = vec![0.0f64; shape.vertices as usize * a];
    let mut drast = vec![[0.0f32; 4]; rast.len()];
    for (p, r) in rast.iter().enumerate() {
        let Some([i0, i1, i2]) = corners(*r, triangles, shape.vertices as usize) else {
            continue;
        };
        let w = 1.0 - r[0] - r[1];
        let (mut du, mut dv) = (0.0f32, 0.0f32);
        for k in 0..a {
            let g = dout[p * a + k];
            let a2 = attributes[i2 * a + k];
            du += g * (attributes[i0 * a + k] - a2);
            dv += g * (attributes[i1 * a + k] - a2);
            dattr[i0 * a + k] += (r[0] * g) as f64;
            dattr[i1 * a + k] += (r[1] * g) as f64;
            dattr[i2 * a + k] += (w * g) as f64;
        }
        drast[p] = [du, dv, 0.0, 0.0];
    }
    (dattr.into_iter().map(|x| x as f32).collect(), drast)
}
