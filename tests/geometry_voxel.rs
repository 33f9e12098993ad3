//! PVCNN's voxel branch ops (`stylenet::geometry::{voxel, conv3d}`) on lavapipe against their
//! CPU references (`stylenet::reference::{voxel, conv3d}`), the references against their
//! definitions and against central finite differences, run-to-run bit identity, and the
//! WGSL params structs. No adapter is a failure.

mod common;

use common::Rng;
use stylenet::geometry::conv3d;
use stylenet::geometry::voxel::{self, grid_coordinate, GpuVoxelIndex, VoxelIndex};
use stylenet::gpu::Gpu;
use stylenet::reference::{conv3d as cpu_conv, voxel as cpu_voxel};

fn vec(rng: &mut Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.range(lo, hi)).collect()
}

fn max_rel(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs() / scale)
        .fold(0.0, f32::max)
}

/// Random points in the unit-diagonal box, a few outside it (they clamp) and a few exactly on
/// the border.
fn cloud(rng: &mut Rng, n: usize) -> Vec<[f32; 3]> {
    (0..n)
        .map(|i| match i % 17 {
            0 => [0.5, -0.5, 0.5],
            1 => [0.7, -0.62, 0.1],
            _ => [rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(-0.5, 0.5)],
        })
        .collect()
}

/// Relative L2 error of an analytic gradient against central differences of `loss`.
fn fd_error(x: &[f32], grad: &[f32], loss: &dyn Fn(&[f32]) -> f64, h: f32, every: usize) -> f32 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for i in (0..x.len()).step_by(every) {
        let (mut p, mut m) = (x.to_vec(), x.to_vec());
        p[i] += h;
        m[i] -= h;
        let fd = (loss(&p) - loss(&m)) / (2.0 * h as f64);
        num += (grad[i] as f64 - fd).powi(2);
        den += fd * fd;
    }
    (num.sqrt() / den.sqrt().max(1e-12)) as f32
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
}

#[test]
fn voxel_index_follows_the_mapping() {
    let mut rng = Rng(1);
    let (clouds, n, r) = (2, 300, 8);
    let pts = cloud(&mut rng, clouds * n);
    let index = VoxelIndex::build(&pts, clouds, n, r).unwrap();
    assert_eq!(grid_coordinate(-0.5, r), 0.0);
    assert_eq!(grid_coordinate(0.5, r), 7.0);
    assert_eq!(grid_coordinate(0.0, r), 3.5);
    assert_eq!(grid_coordinate(9.0, r), 7.0);
    // Every point is in exactly one voxel, of its own cloud, the nearest centre.
    assert_eq!(index.voxelize.cols.len(), clouds * n);
    for (p, xyz) in pts.iter().enumerate() {
        let row = &index.voxelize_t;
        let (a, b) = (row.offsets[p] as usize, row.offsets[p + 1] as usize);
        assert_eq!(b - a, 1);
        let v = row.cols[a] as usize;
        let c = p / n;
        let u = xyz.map(|x| grid_coordinate(x, r).round() as usize);
        assert_eq!(v, ((c * r + u[2]) * r + u[1]) * r + u[0]);
        // Trilinear weights: 8 corners, non-negative, sum 1, and they reproduce u.
        let d = &index.devoxelize;
        let (a, b) = (d.offsets[p] as usize, d.offsets[p + 1] as usize);
        assert_eq!(b - a, 8);
        let w: f32 = d.weights[a..b].iter().sum();
        assert!((w - 1.0).abs() < 1e-6 && d.weights[a..b].iter().all(|&w| w >= 0.0));
        for axis in 0..3 {
            let got: f32 = (a..b)
                .map(|e| {
                    let v = d.cols[e] as usize % (r * r * r);
                    let coord = [v % r, (v / r) % r, v / (r * r)][axis];
                    d.weights[e] * coord as f32
                })
                .sum();
            assert!(
                (got - grid_coordinate(xyz[axis], r)).abs() < 1e-5,
                "{got} {xyz:?}"
            );
        }
    }
    assert!(VoxelIndex::build(&pts, clouds, n, 1).is_err());
    let mut bad = pts.clone();
    bad[3][1] = f32::NAN;
    assert!(VoxelIndex::build(&bad, clouds, n, r).is_err());
}

#[test]
fn voxelize_averages_and_devoxelize_interpolates() {
    let mut rng = Rng(2);
    let (clouds, n, r, f) = (2, 200, 4, 8);
    let pts = cloud(&mut rng, clouds * n);
    let index = VoxelIndex::build(&pts, clouds, n, r).unwrap();
    let x = vec(&mut rng, clouds * n * f, -1.0, 1.0);
    let grid = cpu_voxel::voxelize_forward(&x, &index, f);
    // Brute force: the mean over the points whose rounded grid coordinates are the voxel's.
    for c in 0..clouds {
        for v in 0..r * r * r {
            let cell = [v % r, (v / r) % r, v / (r * r)];
            let members: Vec<usize> = (c * n..(c + 1) * n)
                .filter(|&p| (0..3).all(|a| grid_coordinate(pts[p][a], r).round() as usize == cell[a]))
                .collect();
            for ch in 0..f {
                let want = if members.is_empty() {
                    0.0
                } else {
                    members.iter().map(|&p| x[p * f + ch]).sum::<f32>() / members.len() as f32
                };
                let got = grid[(c * r * r * r + v) * f + ch];
                assert!((got - want).abs() < 1e-5, "cloud {c} voxel {v}: {got} {want}");
            }
        }
    }
    // A grid holding an affine function of the voxel centre devoxelizes to that function at
    // the point (trilinear interpolation is exact for it).
    let lin = |u: [f32; 3], ch: usize| 0.3 * u[0] - 0.7 * u[1] + 0.2 * u[2] + ch as f32;
    let mut g = vec![0.0; clouds * r * r * r * f];
    for vv in 0..clouds * r * r * r {
        let v = vv % (r * r * r);
        let u = [v % r, (v / r) % r, v / (r * r)].map(|a| a as f32);
        for ch in 0..f {
            g[vv * f + ch] = lin(u, ch);
        }
    }
    let y = cpu_voxel::devoxelize_forward(&g, &index, f);
    for (p, xyz) in pts.iter().enumerate() {
        let u = xyz.map(|x| grid_coordinate(x, r));
        for ch in 0..f {
            assert!((y[p * f + ch] - lin(u, ch)).abs() < 1e-4);
        }
    }
}

#[test]
fn voxel_ops_match_reference_on_gpu_and_finite_differences() {
    let gpu = common::gpu();
    let mut rng = Rng(3);
    for (clouds, n, r, f) in [(2, 150, 4, 8), (3, 700, 8, 12)] {
        let pts = cloud(&mut rng, clouds * n);
        let index = VoxelIndex::build(&pts, clouds, n, r).unwrap();
        let gi = GpuVoxelIndex::upload(&gpu, &index).unwrap();
        let voxels = index.voxels();
        let x = vec(&mut rng, clouds * n * f, -1.0, 1.0);
        let g = vec(&mut rng, voxels * f, -1.0, 1.0);
        let dgrid = vec(&mut rng, voxels * f, -1.0, 1.0);
        let dpts = vec(&mut rng, clouds * n * f, -1.0, 1.0);
        let run = || {
            let xb = gpu.storage("x", &x).unwrap();
            let gb = gpu.storage("g", &g).unwrap();
            let dgb = gpu.storage("dgrid", &dgrid).unwrap();
            let dpb = gpu.storage("dpts", &dpts).unwrap();
            // Gradients start non-zero: the kernels add (+=).
            let dx = gpu.storage("dx", &vec![0.5f32; clouds * n * f]).unwrap();
            let dg = gpu.storage("dg", &vec![-0.25f32; voxels * f]).unwrap();
            let mut enc = gpu.encoder();
            let vy = voxel::voxelize_forward(&gpu, &mut enc, &xb, &gi, f).unwrap();
            voxel::voxelize_backward(&gpu, &mut enc, &dgb, &gi, f, &dx).unwrap();
            let dy = voxel::devoxelize_forward(&gpu, &mut enc, &gb, &gi, f).unwrap();
            voxel::devoxelize_backward(&gpu, &mut enc, &dpb, &gi, f, &dg).unwrap();
            gpu.submit(enc);
            let out: Vec<Vec<f32>> = [&vy, &dx, &dy, &dg]
                .iter()
                .map(|b| gpu.read_blocking(b).unwrap())
                .collect();
            gpu.take_errors().expect("wgpu errors");
            out
        };
        let got = run();
        let want_vy = cpu_voxel::voxelize_forward(&x, &index, f);
        let mut want_dx = vec![0.5f32; clouds * n * f];
        cpu_voxel::voxelize_backward(&dgrid, &index, f, &mut want_dx);
        let want_dy = cpu_voxel::devoxelize_forward(&g, &index, f);
        let mut want_dg = vec![-0.25f32; voxels * f];
        cpu_voxel::devoxelize_backward(&dpts, &index, f, &mut want_dg);
        for (name, got, want) in [
            ("voxelize forward", &got[0], &want_vy),
            ("voxelize backward", &got[1], &want_dx),
            ("devoxelize forward", &got[2], &want_dy),
            ("devoxelize backward", &got[3], &want_dg),
        ] {
            let e = max_rel(&got[..want.len()], want);
            println!("{name} (C {clouds}, N {n}, R {r}, F {f}): max rel diff {e:.2e}");
            assert!(e < 1e-5, "{name}: {e}");
        }
        assert_eq!(run(), got, "voxel ops differ between identical runs");

        // The references' backward against central differences of their forward (loss = <y, d>).
        let mut gx = vec![0.0; x.len()];
        cpu_voxel::voxelize_backward(&dgrid, &index, f, &mut gx);
        let e = fd_error(
            &x,
            &gx,
            &|x| dot(&cpu_voxel::voxelize_forward(x, &index, f), &dgrid),
            1e-2,
            7,
        );
        println!("voxelize backward vs finite differences: {e:.2e}");
        assert!(e < 1e-3, "{e}");
        let mut gg = vec![0.0; g.len()];
        cpu_voxel::devoxelize_backward(&dpts, &index, f, &mut gg);
        let e = fd_error(
            &g,
            &gg,
            &|g| dot(&cpu_voxel::devoxelize_forward(g, &index, f), &dpts),
            1e-2,
            7,
        );
        println!("devoxelize backward vs finite differences: {e:.2e}");
        assert!(e < 1e-3, "{e}");
    }
}

/// conv3d forward and backward on the GPU: (y, dx, dw, db), gradients starting non-zero.
#[allow(clippy::too_many_arguments)]
fn gpu_conv(
    gpu: &Gpu,
    x: &[f32],
    w: &[f32],
    b: &[f32],
    dy: &[f32],
    (clouds, r, i, o): (usize, usize, usize, usize),
    relu: bool,
) -> Vec<Vec<f32>> {
    let voxels = clouds * r * r * r;
    let (xb, wb, bb, dyb) = (
        gpu.storage("x", x).unwrap(),
        gpu.storage("w", w).unwrap(),
        gpu.storage("b", b).unwrap(),
        gpu.storage("dy", dy).unwrap(),
    );
    let dx = gpu.storage("dx", &vec![0.5f32; voxels * i]).unwrap();
    let dw = gpu.storage("dw", &vec![0.25f32; w.len()]).unwrap();
    let db = gpu.storage("db", &vec![-1.0f32; o]).unwrap();
    let mut enc = gpu.encoder();
    let y = conv3d::conv3d_forward(gpu, &mut enc, &xb, &wb, &bb, clouds, r, i, o, relu).unwrap();
    conv3d::conv3d_backward(
        gpu,
        &mut enc,
        &xb,
        &wb,
        &y,
        &dyb,
        clouds,
        r,
        i,
        o,
        relu,
        Some(&dx),
        &dw,
        &db,
    )
    .unwrap();
    gpu.submit(enc);
    let out = [&y, &dx, &dw, &db]
        .iter()
        .map(|b| gpu.read_blocking(b).unwrap())
        .collect();
    gpu.take_errors().expect("wgpu errors");
    out
}

#[test]
fn conv3d_matches_reference_on_gpu_and_finite_differences() {
    let gpu = common::gpu();
    let mut rng = Rng(4);
    for (shape, relu) in [
        ((2, 4, 8, 12), true),
        ((1, 8, 12, 8), false),
        ((3, 4, 4, 16), true),
        ((2, 4, 8, 4), false),
    ] {
        let (clouds, r, i, o) = shape;
        let voxels = clouds * r * r * r;
        let x = vec(&mut rng, voxels * i, -1.0, 1.0);
        let w = vec(&mut rng, o * 27 * i, -0.3, 0.3);
        let b = vec(&mut rng, o, -0.2, 0.2);
        let dy = vec(&mut rng, voxels * o, -1.0, 1.0);
        let got = gpu_conv(&gpu, &x, &w, &b, &dy, shape, relu);
        let y = cpu_conv::conv3d_forward(&x, &w, &b, clouds, r, i, o, relu);
        let (mut dx, mut dw, mut db) = (vec![0.5f32; voxels * i], vec![0.25f32; w.len()], vec![-1.0f32; o]);
        cpu_conv::conv3d_backward(&x, &w, &y, &dy, clouds, r, i, o, relu, &mut dx, &mut dw, &mut db);
        if relu {
            let zeros = y.iter().filter(|&&v| v == 0.0).count();
            assert!(zeros > 0 && zeros < y.len(), "ReLU should clip some outputs");
        }
        for (name, g, want) in [
            ("y", &got[0], &y),
            ("dx", &got[1], &dx),
            ("dw", &got[2], &dw),
            ("db", &got[3], &db),
        ] {
            let e = max_rel(&g[..want.len()], want);
            println!("conv3d {shape:?} relu {relu} {name}: max rel diff {e:.2e}");
            assert!(e < 2e-5, "{name}: {e}");
        }
        assert_eq!(
            gpu_conv(&gpu, &x, &w, &b, &dy, shape, relu),
            got,
            "conv3d differs between runs"
        );

        // Zero padding: a single input voxel at a corner spreads only to its in-grid neighbours.
        let mut delta = vec![0.0f32; voxels * i];
        delta[0] = 1.0;
        let yd = cpu_conv::conv3d_forward(&delta, &w, &vec![0.0; o], clouds, r, i, o, false);
        for v in 0..voxels {
            let (vx, vy, vz, c) = (v % r, (v / r) % r, (v / (r * r)) % r, v / (r * r * r));
            for oo in 0..o {
                // y[v] picks x[v + d_k] = delta at voxel 0 when v + d_k = 0, i.e. d_k = -v.
                let want = if c == 0 && vx <= 1 && vy <= 1 && vz <= 1 {
                    let k = ((1 - vz) * 3 + (1 - vy)) * 3 + (1 - vx);
                    w[(oo * 27 + k) * i]
                } else {
                    0.0
                };
                assert_eq!(yd[v * o + oo], want);
            }
        }

        // Under ReLU the backward is the linear backward of dy masked by y > 0.
        if relu {
            let masked: Vec<f32> = dy
                .iter()
                .zip(&y)
                .map(|(d, v)| if *v > 0.0 { *d } else { 0.0 })
                .collect();
            let (mut lx, mut lw, mut lb) =
                (vec![0.5f32; voxels * i], vec![0.25f32; w.len()], vec![-1.0f32; o]);
            cpu_conv::conv3d_backward(
                &x, &w, &y, &masked, clouds, r, i, o, false, &mut lx, &mut lw, &mut lb,
            );
            assert_eq!((lx, lw, lb), (dx.clone(), dw.clone(), db.clone()));
        }
        // The reference's backward against central differences (loss = <y, dy>, in f64). The
        // loss is piecewise linear: without ReLU central differences are exact up to f32
        // rounding; with it, a step that crosses a kink (likely for a weight, which every
        // voxel sees) adds error, hence the looser bound there.
        if voxels * i <= 2048 {
            let loss_x = |x: &[f32]| dot(&cpu_conv::conv3d_forward(x, &w, &b, clouds, r, i, o, relu), &dy);
            let loss_w = |w: &[f32]| dot(&cpu_conv::conv3d_forward(&x, w, &b, clouds, r, i, o, relu), &dy);
            let loss_b = |b: &[f32]| dot(&cpu_conv::conv3d_forward(&x, &w, b, clouds, r, i, o, relu), &dy);
            let (mut gx, mut gw, mut gb) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; o]);
            cpu_conv::conv3d_backward(&x, &w, &y, &dy, clouds, r, i, o, relu, &mut gx, &mut gw, &mut gb);
            for (name, e) in [
                ("dx", fd_error(&x, &gx, &loss_x, 1e-3, 5)),
                ("dw", fd_error(&w, &gw, &loss_w, 1e-3, 5)),
                ("db", fd_error(&b, &gb, &loss_b, 1e-3, 1)),
            ] {
                println!("conv3d {shape:?} relu {relu} {name} vs finite differences: {e:.2e}");
                assert!(e < if relu { 2e-2 } else { 1e-3 }, "{name}: {e}");
            }
        }
    }
    assert!(conv3d::check_shape(6, 8, 8).is_err());
    assert!(conv3d::check_shape(8, 6, 8).is_err());
}
