//! CPU reference of `crate::geometry::conv3d` (same names and argument order; layouts in that
//! module's doc). Gradients accumulate (`+=`) like the kernels'.

/// The source voxel of `v` shifted by tap `k`'s offset, or None outside the grid.
fn shifted(v: usize, k: usize, res: usize, sign: i64) -> Option<usize> {
    let r = res as i64;
    let (x, y, z, c) = (
        (v % res) as i64,
        ((v / res) % res) as i64,
        ((v / (res * res)) % res) as i64,
        v / (res * res * res),
    );
    let d = [(k % 3) as i64 - 1, ((k / 3) % 3) as i64 - 1, (k / 9) as i64 - 1];
    let (x, y, z) = (x + sign * d[0], y + sign * d[1], z + sign * d[2]);
    if [x, y, z].iter().any(|&a| a < 0 || a >= r) {
        return None;
    }
    Some(((c * res + z as usize) * res + y as usize) * res + x as usize)
}

/// Y [C R^3, O] = act(b[o] + sum_k sum_i W[o, k, i] X[v + d_k, i]), zero padding.
#[allow(clippy::too_many_arguments)]
pub fn conv3d_forward(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    clouds: usize,
    res: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
) -> Vec<f32> {
    let voxels = clouds * res * res * res;
    let mut y = vec![0.0; voxels * outputs];
    for v in 0..voxels {
        for o in 0..outputs {
            let mut acc = 0.0f32;
            for k in 0..27 {
                let Some(s) = shifted(v, k, res, 1) else { continue };
                let wk = &w[(o * 27 + k) * inputs..(o * 27 + k + 1) * inputs];
                let xs = &x[s * inputs..(s + 1) * inputs];
                for i in 0..inputs {
                    acc += wk[i] * xs[i];
                }
            }
            let z = acc + b[o];
            y[v * outputs + o] = if relu { z.max(0.0) } else { z };
        }
    }
    y
}

/// Backward of `conv3d_forward` given its output `y` and `dy`: dx += (when not empty),
/// dw +=, db +=, with dZ = dy masked by y > 0 under ReLU.
#[allow(clippy::too_many_arguments)]
pub fn conv3d_backward(
    x: &[f32],
    w: &[f32],
    y: &[f32],
    dy: &[f32],
    clouds: usize,
    res: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
    dx: &mut [f32],
    dw: &mut [f32],
    db: &mut [f32],
) {
    let voxels = clouds * res * res * res;
    for v in 0..voxels {
        for o in 0..outputs {
            let at = v * outputs + o;
            let dz = if relu && y[at] <= 0.0 { 0.0 } else { dy[at] };
            if dz == 0.0 {
                continue;
            }
            db[o] += dz;
            for k in 0..27 {
                let Some(s) = shifted(v, k, res, 1) else { continue };
                for i in 0..inputs {
                    dw[(o * 27 + k) * inputs + i] += dz * x[s * inputs + i];
                    if !dx.is_empty() {
                        dx[s * inputs + i] += dz * w[(o * 27 + k) * inputs + i];
                    }
                }
            }
        }
    }
}
