//! CPU references of the geometry network's layers (`shaders/geometry/linear.wgsl`,
//! `shaders/geometry/max_pool.wgsl`), same names and argument order as
//! `crate::geometry::network`'s GPU ops. Gradients accumulate (`+=`) like the kernels'.

/// Y [R, O] = act(X [R, I] W^T + b), W [O, I] row-major, act = ReLU when `relu`.
pub fn linear_forward(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    rows: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
) -> Vec<f32> {
    let mut y = vec![0.0; rows * outputs];
    for r in 0..rows {
        let xr = &x[r * inputs..(r + 1) * inputs];
        for o in 0..outputs {
            let wo = &w[o * inputs..(o + 1) * inputs];
            let mut z = b[o];
            for i in 0..inputs {
                z += xr[i] * wo[i];
            }
            y[r * outputs + o] = if relu { z.max(0.0) } else { z };
        }
    }
    y
}

/// Backward of `linear_forward` given its output `y` and `dy`: dx += dZ W, dw += dZ^T X,
/// db += sum_r dZ, dZ = dy masked by y > 0 under ReLU. `dx` may be empty (not wanted).
#[allow(clippy::too_many_arguments)]
pub fn linear_backward(
    x: &[f32],
    w: &[f32],
    y: &[f32],
    dy: &[f32],
    rows: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
    dx: &mut [f32],
    dw: &mut [f32],
    db: &mut [f32],
) {
    for r in 0..rows {
        for o in 0..outputs {
            let k = r * outputs + o;
            let dz = if relu && y[k] <= 0.0 { 0.0 } else { dy[k] };
            if dz == 0.0 {
                continue;
            }
            db[o] += dz;
            for i in 0..inputs {
                dw[o * inputs + i] += dz * x[r * inputs + i];
                if !dx.is_empty() {
                    dx[r * inputs + i] += dz * w[o * inputs + i];
                }
            }
        }
    }
}

/// Y = A + B.
pub fn residual_forward(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}

/// da += dy (call once per input of the add).
pub fn residual_backward(dy: &[f32], da: &mut [f32]) {
    for (d, g) in da.iter_mut().zip(dy) {
        *d += g;
    }
}

/// Y [C, F] = max over each cloud's N points of X [C, N, F], and the first index attaining it.
pub fn max_pool_forward(x: &[f32], clouds: usize, points: usize, features: usize) -> (Vec<f32>, Vec<u32>) {
    let mut y = vec![0.0; clouds * features];
    let mut arg = vec![0u32; clouds * features];
    for c in 0..clouds {
        for f in 0..features {
            let base = c * points * features + f;
            let (mut best, mut at) = (x[base], 0u32);
            for n in 1..points {
                let v = x[base + n * features];
                if v > best {
                    best = v;
                    at = n as u32;
                }
            }
            y[c * features + f] = best;
            arg[c * features + f] = at;
        }
    }
    (y, arg)
}

/// dx[c, arg[c, f], f] += dy[c, f].
pub fn max_pool_backward(
    arg: &[u32],
    dy: &[f32],
    clouds: usize,
    points: usize,
    features: usize,
    dx: &mut [f32],
) {
    for c in 0..clouds {
        for f in 0..features {
            let n = arg[c * features + f] as usize;
            dx[(c * points + n) * features + f] += dy[c * features + f];
        }
    }
}

/// The whole network's forward on the CPU (`crate::geometry::network::network_forward`):
/// activations of every layer for `clouds` [2B, N, 3], pair by pair.
#[derive(Clone, Debug, PartialEq)]
pub struct NetworkActivations {
    pub pairs: usize,
    pub points: usize,
    pub enc1: Vec<f32>,
    pub enc2: Vec<f32>,
    /// PVCNN's voxel branch (empty for PointNet): the index, enc1 voxelized [C R^3, E1], the
    /// conv3d's output [C R^3, E2], enc2 + its devoxelization [C N, E2]
    pub voxel: Option<VoxelIndex>,
    pub grid: Vec<f32>,
    pub conv: Vec<f32>,
    pub fused: Vec<f32>,
    pub pooled: Vec<f32>,
    pub arg: Vec<u32>,
    pub head1: Vec<f32>,
    pub head2: Vec<f32>,
    pub skip: Vec<f32>,
    /// [B, N 22]
    pub out: Vec<f32>,
}

use crate::geometry::network::{GeometryNetwork, ENC1, ENC2, HEAD1, HEAD2, HEAD3, VOXEL1};
use crate::geometry::voxel::VoxelIndex;
use crate::reference::{conv3d, voxel};

/// `clouds` [2B, N, 3]; a PVCNN network also builds the clouds' `VoxelIndex` (so the
/// coordinates must be finite).
pub fn network_forward(
    net: &GeometryNetwork,
    clouds: &[[f32; 3]],
    pairs: usize,
    points: usize,
) -> NetworkActivations {
    let layers = net.config.layers();
    let x: Vec<f32> = clouds.iter().flatten().copied().collect();
    let lin = |i: usize, x: &[f32], rows: usize| {
        let (w, b) = net.layer(i);
        let l = layers[i];
        linear_forward(x, w, b, rows, l.inputs, l.outputs, l.relu)
    };
    let rows = 2 * pairs * points;
    let enc1 = lin(ENC1, &x, rows);
    let enc2 = lin(ENC2, &enc1, rows);
    let (e1, e2) = (layers[ENC1].outputs, layers[ENC2].outputs);
    let (mut index, mut grid, mut conv, mut fused) = (None, Vec::new(), Vec::new(), Vec::new());
    if net.config.voxel > 0 {
        let r = net.config.voxel as usize;
        let vi = VoxelIndex::build(clouds, 2 * pairs, points, r).expect("finite clouds");
        grid = voxel::voxelize_forward(&enc1, &vi, e1);
        let (w, b) = net.layer(VOXEL1);
        conv = conv3d::conv3d_forward(&grid, w, b, 2 * pairs, r, e1, e2, true);
        let devox = voxel::devoxelize_forward(&conv, &vi, e2);
        fused = residual_forward(&enc2, &devox);
        index = Some(vi);
    }
    let pool_input = if index.is_some() { &fused } else { &enc2 };
    let (pooled, arg) = max_pool_forward(pool_input, 2 * pairs, points, e2);
    let head1 = lin(HEAD1, &pooled, pairs);
    let head2 = lin(HEAD2, &head1, pairs);
    let skip = residual_forward(&head2, &head1);
    let out = lin(HEAD3, &skip, pairs);
    NetworkActivations {
        pairs,
        points,
        enc1,
        enc2,
        voxel: index,
        grid,
        conv,
        fused,
        pooled,
        arg,
        head1,
        head2,
        skip,
        out,
    }
}

/// The whole network's backward on the CPU (`crate::geometry::network::network_backward`):
/// gradients of every parameter, flat in `GeometryNetwork::params`' layout, given `d_out`.
pub fn network_backward(
    net: &GeometryNetwork,
    clouds: &[[f32; 3]],
    acts: &NetworkActivations,
    d_out: &[f32],
    head_only: bool,
) -> Vec<f32> {
    let layers = net.config.layers();
    let (offsets, len) = net.config.offsets();
    let mut grads = vec![0.0f32; len];
    let x: Vec<f32> = clouds.iter().flatten().copied().collect();
    let b = acts.pairs;
    let mut back = |i: usize, x: &[f32], y: &[f32], dy: &[f32], rows: usize, dx: &mut [f32]| {
        let l = layers[i];
        let (w, _) = net.layer(i);
        let (wo, bo) = offsets[i];
        let (dw, db) = grads[wo..bo + l.outputs].split_at_mut(bo - wo);
        linear_backward(x, w, y, dy, rows, l.inputs, l.outputs, l.relu, dx, dw, db);
    };
    let h = layers[HEAD2].outputs;
    let mut d_skip = vec![0.0; b * h];
    back(HEAD3, &acts.skip, &acts.out, d_out, b, &mut d_skip);
    let mut d_head1 = vec![0.0; b * h];
    residual_backward(&d_skip, &mut d_head1);
    back(HEAD2, &acts.head1, &acts.head2, &d_skip, b, &mut d_head1);
    if head_only {
        back(HEAD1, &acts.pooled, &acts.head1, &d_head1, b, &mut []);
        return grads;
    }
    let e2 = layers[ENC2].outputs;
    let mut d_pooled = vec![0.0; b * 2 * e2];
    back(HEAD1, &acts.pooled, &acts.head1, &d_head1, b, &mut d_pooled);
    let rows = 2 * b * acts.points;
    let mut d_enc2 = vec![0.0; rows * e2];
    max_pool_backward(&acts.arg, &d_pooled, 2 * b, acts.points, e2, &mut d_enc2);
    let e1 = layers[ENC1].outputs;
    let mut d_enc1 = vec![0.0; rows * e1];
    let mut d_voxel1 = Vec::new();
    if let Some(vi) = &acts.voxel {
        let r = vi.resolution;
        let mut d_conv = vec![0.0; vi.voxels() * e2];
        voxel::devoxelize_backward(&d_enc2, vi, e2, &mut d_conv);
        let mut d_grid = vec![0.0; vi.voxels() * e1];
        let (w, _) = net.layer(VOXEL1);
        let (mut dw, mut db) = (vec![0.0; w.len()], vec![0.0; e2]);
        conv3d::conv3d_backward(
            &acts.grid,
            w,
            &acts.conv,
            &d_conv,
            2 * b,
            r,
            e1,
            e2,
            true,
            &mut d_grid,
            &mut dw,
            &mut db,
        );
        voxel::voxelize_backward(&d_grid, vi, e1, &mut d_enc1);
        d_voxel1 = [dw, db].concat();
    }
    back(ENC2, &acts.enc1, &acts.enc2, &d_enc2, rows, &mut d_enc1);
    back(ENC1, &x, &acts.enc1, &d_enc1, rows, &mut []);
    if !d_voxel1.is_empty() {
        let (wo, _) = offsets[VOXEL1];
        for (g, d) in grads[wo..wo + d_voxel1.len()].iter_mut().zip(&d_voxel1) {
            *g += d;
        }
    }
    grads
}
