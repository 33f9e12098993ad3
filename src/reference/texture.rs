//! CPU reference of `render::texture`. Accumulates texel gradients in f64.

use crate::render::texture::{wrap_code, TextureShape};

fn wrap(i: i32, n: i32, mode: u32) -> i32 {
    match mode {
        2 => i.clamp(0, n - 1),
        1 => {
            let m = i.rem_euclid(2 * n);
            if m >= n {
                2 * n - 1 - m
            } else {
                m
            }
        }
        _ => i.rem_euclid(n),
    }
}

/// Texel offsets of the four taps (00, 10, 01, 11) and the fractions.
fn taps(uv: [f32; 2], shape: &TextureShape) -> Option<([usize; 4], [f32; 2])> {
    let x = [
        uv[0] * shape.width as f32 - 0.5,
        uv[1] * shape.height as f32 - 0.5,
    ];
    if !(x[0].abs() < 1e7 && x[1].abs() < 1e7) {
        return None;
    }
    let x0 = [x[0].floor(), x[1].floor()];
    let f = [x[0] - x0[0], x[1] - x0[1]];
    let (w, h) = (shape.width as i32, shape.height as i32);
    let (ms, mt) = (wrap_code(shape.wrap_s), wrap_code(shape.wrap_t));
    let i = [wrap(x0[0] as i32, w, ms), wrap(x0[0] as i32 + 1, w, ms)];
    let j = [wrap(x0[1] as i32, h, mt), wrap(x0[1] as i32 + 1, h, mt)];
    let c = shape.channels as usize;
    let at = |i: i32, j: i32| (j as usize * shape.width as usize + i as usize) * c;
    Some((
        [at(i[0], j[0]), at(i[1], j[0]), at(i[0], j[1]), at(i[1], j[1])],
        f,
    ))
}

/// texture [Ht, Wt, C], uv [P, 2] -> [P, C].
pub fn texture_forward(texture: &[f32], uv: &[[f32; 2]], shape: TextureShape) -> Vec<f32> {
    let c = shape.channels as usize;
    let mut out = vec![0.0f32; uv.len() * c];
    for (p, &q) in uv.iter().enumerate() {
        let Some((t, [fx, fy])) = taps(q, &shape) else {
            continue;
        };
        for k in 0..c {
            let top = texture[t[0] + k] * (1.0 - fx) + texture[t[1] + k] * fx;
            let bottom = texture[t[2] + k] * (1.0 - fx) + texture[t[3] + k] * fx;
            out[p * c + k] = top * (1.0 - fy) + bottom * fy;
        }
    }
    out
}

/// Returns (dtexture [Ht, Wt, C], duv [P, 2]).
pub fn texture_backward(
    texture: &[f32],
    uv: &[[f32; 2]],
    dout: &[f32],
    shape: TextureShape,
) -> (Vec<f32>, Vec<[f32; 2]>) {
    let c = shape.channels as usize;
    let mut dtex = vec![0.0f64; texture.len()];
    let mut duv = vec![[0.0f32; 2]; uv.len()];
    for (p, &q) in uv.iter().enumerate() {
        let Some((t, [fx, fy])) = taps(q, &shape) else {
            continue;
        };
        let mut d = [0.0f32; 2];
        for k in 0..c {
            let g = dout[p * c + k];
            let [a, b, e, h] = t.map(|o| texture[o + k]);
            d[0] += g * ((1.0 - fy) * (b - a) + fy * (h - e));
            d[1] += g * ((e * (1.0 - fx) + h * fx) - (a * (1.0 - fx) + b * fx));
            let weights = [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy];
            for (o, w) in t.iter().zip(weights) {
                dtex[o + k] += (g * w) as f64;
            }
        }
        duv[p] = [d[0] * shape.width as f32, d[1] * shape.height as f32];
    }
    (dtex.into_iter().map(|x| x as f32).collect(), duv)
}
