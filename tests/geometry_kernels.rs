//! The geometry kernels (skinning, warp, ellipsoid surface samples, Chamfer, symmetry) on
//! lavapipe against their CPU references (`stylenet::reference`), the references against
//! central finite differences, and run-to-run bit identity. No adapter is a failure.

mod common;

use common::Rng;

use stylenet::geometry::chamfer::{self, ChamferVariant, Plane, DEFAULT_EPS, NONE};
use stylenet::geometry::ellipsoid_surface::{self, unit_sphere_samples};
use stylenet::geometry::skinning::{self, ellipsoid, LAMBDA};
use stylenet::geometry::warp::{self, identity_affines};
use stylenet::gpu::Gpu;
use stylenet::reference;

/// Test inputs for this file's kernels, on the shared PRNG.
impl Rng {
    fn points(&mut self, n: usize, half: f32) -> Vec<[f32; 3]> {
        (0..n)
            .map(|_| {
                [
                    self.range(-half, half),
                    self.range(-half, half),
                    self.range(-half, half),
                ]
            })
            .collect()
    }
    fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.range(lo, hi)).collect()
    }
    /// K ellipsoids: centres in [-0.5, 0.5]^3, random unnormalized quaternions, scales
    /// e^-1.6 .. e^-0.4 (0.2 to 0.67), the size of parts of a unit-diagonal shape.
    fn ellipsoids(&mut self, k: usize) -> Vec<f32> {
        (0..k)
            .flat_map(|_| {
                ellipsoid(
                    [
                        self.range(-0.5, 0.5),
                        self.range(-0.5, 0.5),
                        self.range(-0.5, 0.5),
                    ],
                    [
                        self.range(0.3, 1.0),
                        self.range(-1.0, 1.0),
                        self.range(-1.0, 1.0),
                        self.range(-1.0, 1.0),
                    ],
                    [
                        self.range(-1.6, -0.4),
                        self.range(-1.6, -0.4),
                        self.range(-1.6, -0.4),
                    ],
                )
            })
            .collect()
    }
    fn affines(&mut self, k: usize, spread: f32) -> Vec<f32> {
        identity_affines(k)
            .iter()
            .map(|v| v + self.range(-spread, spread))
            .collect()
    }
}

fn flat(v: &[[f32; 3]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

/// max |got - want| / max(max |want|, floor): errors relative to the output's scale.
fn rel_diff(got: &[f32], want: &[f32], floor: f32) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(floor, |m, x| m.max(x.abs()));
    got.iter()
        .zip(want)
        .fold(0.0f32, |m, (g, w)| m.max((g - w).abs()))
        / scale
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn read<T: bytemuck::Pod>(gpu: &Gpu, b: &wgpu::Buffer, n: usize) -> Vec<T> {
    let mut v: Vec<T> = gpu.read_blocking(b).expect("readback");
    v.truncate(n);
    v
}

/// Central differences of `loss` (f64) at `x[i]`, step `h`.
fn central(x: &[f32], i: usize, h: f32, loss: &dyn Fn(&[f32]) -> f64) -> f64 {
    let mut plus = x.to_vec();
    plus[i] += h;
    let mut minus = x.to_vec();
    minus[i] -= h;
    (loss(&plus) - loss(&minus)) / (plus[i] as f64 - minus[i] as f64)
}

/// Worst relative error of `analytic` against central differences over `probes`, relative to
/// max(|fd|, |analytic|, floor).
fn fd_check(
    name: &str,
    x: &[f32],
    analytic: &[f32],
    probes: &[usize],
    h: f32,
    floor: f64,
    loss: &dyn Fn(&[f32]) -> f64,
) {
    let mut worst = 0.0f64;
    for &i in probes {
        let fd = central(x, i, h, loss);
        let an = analytic[i] as f64;
        let err = (fd - an).abs() / fd.abs().max(an.abs()).max(floor);
        if err > 1e-2 {
            println!("  {name} probe {i}: fd {fd:e} analytic {an:e}");
        }
        worst = worst.max(err);
    }
    println!(
        "{name}: finite differences over {} probes, worst relative error {worst:e}",
        probes.len()
    );
    assert!(worst < 1e-2, "{name}: {worst}");
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
}

// ---- skinning -----------------------------------------------------------------------------

struct SkinRun {
    weights: Vec<f32>,
    labels: Vec<u32>,
    d_ellipsoids: Vec<f32>,
}

fn gpu_skinning(gpu: &Gpu, points: &[[f32; 3]], ellipsoids: &[f32], d_weights: &[f32]) -> SkinRun {
    let k = (ellipsoids.len() / 10) as u32;
    let p = points.len() as u32;
    let pb = gpu.storage("points", points).unwrap();
    let eb = gpu.storage("ellipsoids", ellipsoids).unwrap();
    let dwb = gpu.storage("d_weights", d_weights).unwrap();
    let deb = gpu.storage_zeroed("d_ellipsoids", k as u64 * 40).unwrap();
    let mut enc = gpu.encoder();
    let skin = skinning::skinning_forward(gpu, &mut enc, &pb, p, &eb, k, LAMBDA).expect("forward");
    skinning::skinning_backward(gpu, &mut enc, &pb, &eb, &skin, &dwb, &deb).expect("backward");
    gpu.submit(enc);
    SkinRun {
        weights: read(gpu, &skin.weights, (p * k) as usize),
        labels: read(gpu, &skin.labels, p as usize),
        d_ellipsoids: read(gpu, &deb, (k * 10) as usize),
    }
}

#[test]
fn skinning_forward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(1);
    for (p, k) in [(1usize, 1usize), (100, 3), (5000, 8), (777, 16)] {
        let points = rng.points(p, 1.0);
        let e = rng.ellipsoids(k);
        let d_weights = vec![0.0; p * k];
        let got = gpu_skinning(&gpu, &points, &e, &d_weights);
        let (want_w, want_l) = reference::skinning::skinning_forward(&points, &e, LAMBDA).unwrap();
        let d = rel_diff(&got.weights, &want_w, 1.0);
        // A label may differ only where two parts' weights tie to within rounding.
        let bad_labels = (0..p)
            .filter(|&i| {
                let (g, w) = (got.labels[i] as usize, want_l[i] as usize);
                g != w && (want_w[i * k + g] - want_w[i * k + w]).abs() > 1e-5
            })
            .count();
        println!("skinning forward P={p} K={k}: max weight diff {d:e}, label mismatches {bad_labels}");
        assert!(d < 1e-5);
        assert_eq!(bad_labels, 0);
        for row in got.weights.chunks(k) {
            let s: f32 = row.iter().sum();
            assert!((s - 1.0).abs() < 1e-5 && row.iter().all(|w| w.is_finite() && *w >= 0.0));
        }
    }
    // Far from every ellipsoid the weights stay finite (log-sum-exp).
    let e = rng.ellipsoids(4);
    let got = gpu_skinning(&gpu, &[[1e3, -1e3, 5e2]], &e, &[0.0; 4]);
    assert!(got.weights.iter().all(|w| w.is_finite()), "{:?}", got.weights);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn skinning_backward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(2);
    for (p, k) in [(1usize, 2usize), (300, 4), (8192, 8)] {
        let points = rng.points(p, 1.0);
        let e = rng.ellipsoids(k);
        let d_weights = rng.vec(p * k, -1.0, 1.0);
        let got = gpu_skinning(&gpu, &points, &e, &d_weights);
        // The reference gets the GPU's weights, so only the backward's arithmetic differs.
        let mut want = vec![0.0; k * 10];
        reference::skinning::skinning_backward(&points, &e, LAMBDA, &got.weights, &d_weights, &mut want)
            .unwrap();
        let d = rel_diff(&got.d_ellipsoids, &want, 1e-3);
        println!("skinning backward P={p} K={k}: max rel diff {d:e}");
        assert!(d < 1e-4, "{:?}\n{:?}", got.d_ellipsoids, want);
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn skinning_reference_backward_matches_finite_differences() {
    let mut rng = Rng(3);
    let (p, k) = (200, 5);
    let points = rng.points(p, 0.8);
    let e = rng.ellipsoids(k);
    let c = rng.vec(p * k, -1.0, 1.0);
    let loss = |e: &[f32]| {
        dot(
            &reference::skinning::skinning_forward(&points, e, LAMBDA)
                .unwrap()
                .0,
            &c,
        )
    };
    let (w, _) = reference::skinning::skinning_forward(&points, &e, LAMBDA).unwrap();
    let mut analytic = vec![0.0; k * 10];
    reference::skinning::skinning_backward(&points, &e, LAMBDA, &w, &c, &mut analytic).unwrap();
    let probes: Vec<usize> = (0..k * 10).collect();
    fd_check("skinning", &e, &analytic, &probes, 1e-3, 1e-3, &loss);
}

// ---- warp ---------------------------------------------------------------------------------

#[test]
fn warp_forward_and_backward_match_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(4);
    for (p, k) in [(1usize, 1usize), (500, 4), (8192, 8)] {
        let points = rng.points(p, 1.0);
        let normals: Vec<[f32; 3]> = rng
            .points(p, 1.0)
            .iter()
            .map(|n| glam::Vec3::from(*n).normalize_or(glam::Vec3::Y).into())
            .collect();
        let e = rng.ellipsoids(k);
        let (weights, _) = reference::skinning::skinning_forward(&points, &e, LAMBDA).unwrap();
        let affines = rng.affines(k, 0.3);
        let d_warped = rng.points(p, 1.0);
        let d_weights_init = rng.vec(p * k, -1.0, 1.0);
        let (pc, kc) = (p as u32, k as u32);
        let pb = gpu.storage("points", &points).unwrap();
        let nb = gpu.storage("normals", &normals).unwrap();
        let wb = gpu.storage("weights", &weights).unwrap();
        let ab = gpu.storage("affines", &affines).unwrap();
        let dpb = gpu.storage("d_warped", &d_warped).unwrap();
        let dwb = gpu.storage("d_weights", &d_weights_init).unwrap();
        let dab = gpu.storage_zeroed("d_affines", k as u64 * 48).unwrap();
        let mut enc = gpu.encoder();
        let out = warp::warp_forward(&gpu, &mut enc, &pb, &nb, &wb, &ab, pc, kc).expect("forward");
        warp::warp_backward(&gpu, &mut enc, &pb, &wb, &ab, &dpb, pc, kc, &dwb, &dab).expect("backward");
        gpu.submit(enc);
        let got_p: Vec<f32> = read(&gpu, &out.points, p * 3);
        let got_n: Vec<f32> = read(&gpu, &out.normals, p * 3);
        let got_dw: Vec<f32> = read(&gpu, &dwb, p * k);
        let got_da: Vec<f32> = read(&gpu, &dab, k * 12);
        let (want_p, want_n) = reference::warp::warp_forward(&points, &normals, &weights, &affines).unwrap();
        let mut want_dw = d_weights_init.clone();
        let mut want_da = vec![0.0; k * 12];
        reference::warp::warp_backward(&points, &weights, &affines, &d_warped, &mut want_dw, &mut want_da)
            .unwrap();
        let diffs = [
            rel_diff(&got_p, &flat(&want_p), 1.0),
            rel_diff(&got_n, &flat(&want_n), 1.0),
            rel_diff(&got_dw, &want_dw, 1.0),
            rel_diff(&got_da, &want_da, 1e-3),
        ];
        println!("warp P={p} K={k}: max rel diff points, normals, d_weights, d_affines {diffs:?}");
        assert!(diffs[0] < 1e-5 && diffs[1] < 1e-4 && diffs[2] < 1e-5 && diffs[3] < 1e-4);
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn warp_is_identity_at_init_and_normals_follow_inverse_transpose() {
    let mut rng = Rng(5);
    let points = rng.points(50, 1.0);
    let normals = vec![[0.0f32, 0.6, 0.8]; 50];
    let e = rng.ellipsoids(3);
    let (w, _) = reference::skinning::skinning_forward(&points, &e, LAMBDA).unwrap();
    let (p, n) = reference::warp::warp_forward(&points, &normals, &w, &identity_affines(3)).unwrap();
    assert!(rel_diff(&flat(&p), &flat(&points), 1.0) < 1e-6);
    assert!(rel_diff(&flat(&n), &flat(&normals), 1.0) < 1e-6);
    // A stretch by 2 along y tilts a normal towards z: L^-T (0, 0.6, 0.8) ~ (0, 0.3, 0.8).
    let stretch: Vec<f32> = (0..3)
        .flat_map(|_| [1.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
        .collect();
    let (_, n) = reference::warp::warp_forward(&points, &normals, &w, &stretch).unwrap();
    let want = glam::Vec3::new(0.0, 0.3, 0.8).normalize();
    assert!((glam::Vec3::from(n[0]) - want).length() < 1e-5, "{:?}", n[0]);
}

#[test]
fn warp_reference_backward_matches_finite_differences() {
    let mut rng = Rng(6);
    let (p, k) = (100, 4);
    let points = rng.points(p, 1.0);
    let e = rng.ellipsoids(k);
    let (weights, _) = reference::skinning::skinning_forward(&points, &e, LAMBDA).unwrap();
    let affines = rng.affines(k, 0.3);
    let c = rng.points(p, 1.0);
    let normals = vec![[0.0, 0.0, 1.0]; p];
    let loss_of = |w: &[f32], a: &[f32]| {
        dot(
            &flat(&reference::warp::warp_forward(&points, &normals, w, a).unwrap().0),
            &flat(&c),
        )
    };
    let mut dw = vec![0.0; p * k];
    let mut da = vec![0.0; k * 12];
    reference::warp::warp_backward(&points, &weights, &affines, &c, &mut dw, &mut da).unwrap();
    let probes: Vec<usize> = (0..k * 12).collect();
    fd_check("warp d_affines", &affines, &da, &probes, 1e-2, 1e-3, &|a| {
        loss_of(&weights, a)
    });
    let probes: Vec<usize> = (0..p * k).step_by(7).collect();
    fd_check("warp d_weights", &weights, &dw, &probes, 1e-2, 1e-3, &|w| {
        loss_of(w, &affines)
    });
}

// ---- ellipsoid surface samples ------------------------------------------------------------

#[test]
fn ellipsoid_surface_forward_and_backward_match_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(7);
    let (k, m) = (8usize, 256u32);
    let e = rng.ellipsoids(k);
    let sphere = unit_sphere_samples(m);
    let d_points = rng.points(k * m as usize, 1.0);
    let eb = gpu.storage("ellipsoids", &e).unwrap();
    let sb = gpu.storage("sphere", &sphere).unwrap();
    let db = gpu.storage("d_points", &d_points).unwrap();
    let deb = gpu.storage_zeroed("d_ellipsoids", k as u64 * 40).unwrap();
    let mut enc = gpu.encoder();
    let out =
        ellipsoid_surface::ellipsoid_surface_forward(&gpu, &mut enc, &eb, k as u32, &sb, m).expect("forward");
    ellipsoid_surface::ellipsoid_surface_backward(&gpu, &mut enc, &eb, k as u32, &sb, m, &db, &deb)
        .expect("backward");
    gpu.submit(enc);
    let got_p: Vec<f32> = read(&gpu, &out.points, k * m as usize * 3);
    let got_l: Vec<u32> = read(&gpu, &out.labels, k * m as usize);
    let got_d: Vec<f32> = read(&gpu, &deb, k * 10);
    let (want_p, want_l) = reference::ellipsoid_surface::ellipsoid_surface_forward(&e, &sphere);
    let mut want_d = vec![0.0; k * 10];
    reference::ellipsoid_surface::ellipsoid_surface_backward(&e, &sphere, &d_points, &mut want_d).unwrap();
    let (dp, dd) = (
        rel_diff(&got_p, &flat(&want_p), 1.0),
        rel_diff(&got_d, &want_d, 1e-3),
    );
    println!("ellipsoid surface K={k} M={m}: max rel diff points {dp:e}, d_ellipsoids {dd:e}");
    assert_eq!(got_l, want_l);
    assert!(dp < 1e-5 && dd < 1e-4);
    // The samples lie on the ellipsoids: |S^-1 R^T (x - T)| = 1.
    for (j, x) in want_p.iter().enumerate() {
        let f = reference::skinning::frame(&e[(j / m as usize) * 10..]);
        let u = (-f.log_scale).exp() * (f.rotation.transpose() * (glam::Vec3::from(*x) - f.centre));
        assert!((u.length() - 1.0).abs() < 1e-4);
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn ellipsoid_surface_reference_backward_matches_finite_differences() {
    let mut rng = Rng(8);
    let k = 3;
    let e = rng.ellipsoids(k);
    let sphere = unit_sphere_samples(64);
    let c = rng.points(k * 64, 1.0);
    let loss = |e: &[f32]| {
        dot(
            &flat(&reference::ellipsoid_surface::ellipsoid_surface_forward(e, &sphere).0),
            &flat(&c),
        )
    };
    let mut analytic = vec![0.0; k * 10];
    reference::ellipsoid_surface::ellipsoid_surface_backward(&e, &sphere, &c, &mut analytic).unwrap();
    let probes: Vec<usize> = (0..k * 10).collect();
    fd_check("ellipsoid surface", &e, &analytic, &probes, 1e-3, 1e-3, &loss);
}

// ---- Chamfer ------------------------------------------------------------------------------

/// D_part of the matches in `data`, re-evaluated in f64 from the points: the same piecewise
/// function as the reference's f32 loss, without its rounding noise (which at h = 1e-3 is as
/// large as the small gradients being checked).
fn chamfer_loss_f64(a: &[[f32; 3]], b: &[[f32; 3]], data: &reference::chamfer::ChamferData) -> f64 {
    let r = |x: [f32; 3], y: [f32; 3]| {
        let d2: f64 = (0..3).map(|c| (x[c] as f64 - y[c] as f64).powi(2)).sum();
        (d2 + data.eps as f64).sqrt()
    };
    let mut total = 0.0;
    for (me, other, matches) in [(a, b, &data.matches_a), (b, a, &data.matches_b)] {
        for (x, m) in me.iter().zip(matches) {
            for s in 0..2 {
                if m[s] != NONE {
                    total += f32::from_bits(m[2 + s]) as f64 * r(*x, other[m[s] as usize]);
                }
            }
        }
    }
    total
}

struct ChamferRun {
    matches_a: Vec<[u32; 4]>,
    distances_a: Vec<[f32; 2]>,
    matches_b: Vec<[u32; 4]>,
    loss: Vec<f32>,
    d_a: Vec<f32>,
    d_b: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
fn gpu_chamfer(
    gpu: &Gpu,
    a: &[[f32; 3]],
    la: Option<&[u32]>,
    b: &[[f32; 3]],
    lb: Option<&[u32]>,
    k: u32,
    d_loss: f32,
    variant: ChamferVariant,
) -> ChamferRun {
    let ab = gpu.storage("a", a).unwrap();
    let bb = gpu.storage("b", b).unwrap();
    let lab = la.map(|l| gpu.storage("labels a", l).unwrap());
    let lbb = lb.map(|l| gpu.storage("labels b", l).unwrap());
    let da = gpu.storage_zeroed("d_a", a.len() as u64 * 12).unwrap();
    let db = gpu.storage_zeroed("d_b", b.len() as u64 * 12).unwrap();
    let mut enc = gpu.encoder();
    let m = chamfer::chamfer_forward_with(
        gpu,
        &mut enc,
        &ab,
        lab.as_ref(),
        a.len() as u32,
        &bb,
        lbb.as_ref(),
        b.len() as u32,
        k,
        DEFAULT_EPS,
        variant,
    )
    .expect("forward");
    chamfer::chamfer_backward(gpu, &mut enc, &ab, &bb, &m, d_loss, &da, &db).expect("backward");
    gpu.submit(enc);
    ChamferRun {
        matches_a: read(gpu, &m.matches_a, a.len()),
        distances_a: read(gpu, &m.distances_a, a.len()),
        matches_b: read(gpu, &m.matches_b, b.len()),
        loss: read(gpu, &m.loss, 2),
        d_a: read(gpu, &da, a.len() * 3),
        d_b: read(gpu, &db, b.len() * 3),
    }
}

/// Labels in 0..k, with part k - 1 left out of B (skipped) and one A point unlabelled.
fn labels(rng: &mut Rng, n: usize, k: u32, skip_last: bool, unlabelled: bool) -> Vec<u32> {
    let mut l: Vec<u32> = (0..n)
        .map(|_| rng.below(if skip_last { k - 1 } else { k }))
        .collect();
    if unlabelled {
        l[0] = NONE;
    }
    l
}

fn check_chamfer(gpu: &Gpu, rng: &mut Rng, na: usize, nb: usize, k: u32) {
    let a = rng.points(na, 0.5);
    let b = rng.points(nb, 0.5);
    let (la, lb) = if k > 0 {
        (
            Some(labels(rng, na, k, false, true)),
            Some(labels(rng, nb, k, true, false)),
        )
    } else {
        (None, None)
    };
    let got = gpu_chamfer(
        gpu,
        &a,
        la.as_deref(),
        &b,
        lb.as_deref(),
        k,
        0.7,
        ChamferVariant::Tiled,
    );
    // Every variant gives the same outputs bit for bit (same formula, same tie rule).
    assert!(
        ChamferVariant::Subgroup.available(gpu),
        "lavapipe has 8-lane subgroups; the subgroup variant must be tested"
    );
    let sub = gpu_chamfer(
        gpu,
        &a,
        la.as_deref(),
        &b,
        lb.as_deref(),
        k,
        0.7,
        ChamferVariant::Subgroup,
    );
    assert_eq!(sub.matches_a, got.matches_a, "subgroup variant: matches A");
    assert_eq!(sub.matches_b, got.matches_b, "subgroup variant: matches B");
    assert_eq!(bits(&sub.loss), bits(&got.loss));
    assert_eq!(bits(&sub.d_a), bits(&got.d_a));
    assert_eq!(bits(&sub.d_b), bits(&got.d_b));
    let want =
        reference::chamfer::chamfer_forward(&a, la.as_deref(), &b, lb.as_deref(), k, DEFAULT_EPS).unwrap();
    // Nearest indices may differ only between candidates at equal distance up to rounding.
    let mut index_mismatches = 0;
    for (i, (g, w)) in got.matches_a.iter().zip(&want.matches_a).enumerate() {
        for s in 0..2 {
            if g[s] != w[s] {
                let (gd, wd) = (got.distances_a[i][s], want.distances_a[i][s]);
                assert!((gd - wd).abs() <= 1e-6 * wd.max(1e-3), "A {i}: {g:?} vs {w:?}");
                index_mismatches += 1;
            }
        }
        assert_eq!(g[2..], w[2..], "coefficients of A {i}");
    }
    assert_eq!(got.matches_b.len(), want.matches_b.len());
    let dl = (got.loss[0] - want.loss[0]).abs() / want.loss[0];
    let dg = (got.loss[1] - want.loss[1]).abs() / want.loss[1];
    // The reference backward gets the GPU's matches, so only arithmetic differs.
    let mut data = want.clone();
    data.matches_a = got.matches_a.clone();
    data.matches_b = got.matches_b.clone();
    let mut want_da = vec![[0.0f32; 3]; na];
    let mut want_db = vec![[0.0f32; 3]; nb];
    reference::chamfer::chamfer_backward(&a, &b, &data, 0.7, &mut want_da, &mut want_db).unwrap();
    let (ea, eb) = (
        rel_diff(&got.d_a, &flat(&want_da), 1e-6),
        rel_diff(&got.d_b, &flat(&want_db), 1e-6),
    );
    println!(
        "chamfer NA={na} NB={nb} K={k}: loss {} (ref {}), rel diff {dl:e} / global {dg:e}, \
         tie index mismatches {index_mismatches}, d_a {ea:e}, d_b {eb:e}",
        got.loss[0], want.loss[0]
    );
    assert!(dl < 1e-4 && dg < 1e-4 && ea < 1e-4 && eb < 1e-4);
}

#[test]
fn chamfer_forward_and_backward_match_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(9);
    check_chamfer(&gpu, &mut rng, 1, 1, 0);
    check_chamfer(&gpu, &mut rng, 65, 130, 0);
    check_chamfer(&gpu, &mut rng, 2048, 1500, 0);
    check_chamfer(&gpu, &mut rng, 1000, 777, 4);
    check_chamfer(&gpu, &mut rng, 4096, 4096, 8);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn chamfer_of_a_cloud_with_itself_is_zero_and_skips_empty_parts() {
    let mut rng = Rng(10);
    let a = rng.points(100, 0.5);
    let la: Vec<u32> = (0..100).map(|i| i % 3).collect();
    let d = reference::chamfer::chamfer_forward(&a, Some(&la), &a, Some(&la), 3, 0.0).unwrap();
    assert_eq!(d.loss, [0.0, 0.0]);
    // Part 2 only in A: skipped, so D_part = Ch + parts 0 and 1, and its points get coef_p 0.
    let lb: Vec<u32> = (0..100).map(|i| i % 2).collect();
    let d = reference::chamfer::chamfer_forward(&a, Some(&la), &a, Some(&lb), 3, 0.0).unwrap();
    assert!(d
        .matches_a
        .iter()
        .zip(&la)
        .all(|(m, &l)| (l == 2) == (m[1] == NONE) && (m[1] == NONE) == (m[3] == 0)));
    assert_eq!(&d.counts, &[34, 33, 33, 50, 50, 0]);
}

/// Central differences of the Chamfer reference, on probes whose perturbation changes no
/// nearest index (the loss is piecewise smooth; the gradient is that of the current piece).
fn chamfer_fd(name: &str, rng: &mut Rng, k: u32) {
    let (na, nb) = (120, 90);
    let a = rng.points(na, 0.5);
    let b = rng.points(nb, 0.5);
    let (la, lb) = if k > 0 {
        (
            Some(labels(rng, na, k, false, true)),
            Some(labels(rng, nb, k, true, false)),
        )
    } else {
        (None, None)
    };
    let eps = 1e-8;
    let base = reference::chamfer::chamfer_forward(&a, la.as_deref(), &b, lb.as_deref(), k, eps).unwrap();
    let mut da = vec![[0.0f32; 3]; na];
    let mut db = vec![[0.0f32; 3]; nb];
    reference::chamfer::chamfer_backward(&a, &b, &base, 1.0, &mut da, &mut db).unwrap();
    let x: Vec<f32> = flat(&a).into_iter().chain(flat(&b)).collect();
    let analytic: Vec<f32> = flat(&da).into_iter().chain(flat(&db)).collect();
    let split = |x: &[f32]| -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let pts: Vec<[f32; 3]> = x.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        (pts[..na].to_vec(), pts[na..].to_vec())
    };
    let run = |x: &[f32]| {
        let (a, b) = split(x);
        reference::chamfer::chamfer_forward(&a, la.as_deref(), &b, lb.as_deref(), k, eps).unwrap()
    };
    let h = 1e-3;
    let probes: Vec<usize> = (0..x.len())
        .step_by(5)
        .filter(|&i| {
            let mut p = x.clone();
            p[i] += h;
            let mut m = x.clone();
            m[i] -= h;
            let (dp, dm) = (run(&p), run(&m));
            let same = |d: &reference::chamfer::ChamferData| {
                d.matches_a == base.matches_a && d.matches_b == base.matches_b
            };
            same(&dp) && same(&dm)
        })
        .collect();
    assert!(probes.len() > x.len() / 10, "{name}: too few smooth probes");
    fd_check(name, &x, &analytic, &probes, h, 1e-4, &|x| {
        let (a, b) = split(x);
        chamfer_loss_f64(&a, &b, &run(x))
    });
}

#[test]
fn chamfer_reference_backward_matches_finite_differences() {
    let mut rng = Rng(11);
    chamfer_fd("chamfer", &mut rng, 0);
    chamfer_fd("chamfer per part", &mut rng, 3);
}

#[test]
fn symmetry_matches_reference_and_finite_differences() {
    let gpu = common::gpu();
    let mut rng = Rng(12);
    let plane = Plane {
        normal: [1.0, 0.2, 0.0],
        offset: 0.1,
    };
    let n = 1500;
    let x = rng.points(n, 0.5);
    let xb = gpu.storage("x", &x).unwrap();
    let d = gpu.storage_zeroed("d_x", n as u64 * 12).unwrap();
    let mut enc = gpu.encoder();
    let sym = chamfer::symmetry_forward(&gpu, &mut enc, &xb, n as u32, plane, DEFAULT_EPS).expect("forward");
    chamfer::symmetry_backward(&gpu, &mut enc, &xb, &sym, 0.1, &d).expect("backward");
    gpu.submit(enc);
    let loss: Vec<f32> = read(&gpu, &sym.matches.loss, 2);
    let got_d: Vec<f32> = read(&gpu, &d, n * 3);
    let (mirrored, data) = reference::chamfer::symmetry_forward(&x, plane, DEFAULT_EPS).unwrap();
    let mut want_d = vec![[0.0f32; 3]; n];
    reference::chamfer::symmetry_backward(&x, &mirrored, &data, plane, 0.1, &mut want_d).unwrap();
    let (dl, dd) = (
        (loss[0] - data.loss[0]).abs() / data.loss[0],
        rel_diff(&got_d, &flat(&want_d), 1e-6),
    );
    println!(
        "symmetry N={n}: D_sym {} (ref {}), rel diff {dl:e}, d_points {dd:e}",
        loss[0], data.loss[0]
    );
    assert!(dl < 1e-4 && dd < 1e-3);
    // A cloud symmetric about the plane has D_sym = 0 (up to eps).
    let half = rng.points(50, 0.5);
    let both: Vec<[f32; 3]> = half
        .iter()
        .copied()
        .chain(reference::chamfer::mirror_forward(&half, plane).unwrap())
        .collect();
    let (_, data) = reference::chamfer::symmetry_forward(&both, plane, 0.0).unwrap();
    assert!(data.loss[0] < 1e-6, "{}", data.loss[0]);
    // Finite differences of D_sym on a small cloud.
    let x = rng.points(60, 0.5);
    let xf = flat(&x);
    let run = |v: &[f32]| {
        let pts: Vec<[f32; 3]> = v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        reference::chamfer::symmetry_forward(&pts, plane, 1e-8).unwrap()
    };
    let (mirrored, base) = run(&xf);
    let mut analytic = vec![[0.0f32; 3]; 60];
    reference::chamfer::symmetry_backward(&x, &mirrored, &base, plane, 1.0, &mut analytic).unwrap();
    let h = 1e-3;
    // Points within 1e-2 of the plane are left out: their distance to their own mirror image,
    // 2 |n . x - offset|, has a kink there.
    let unit = plane.normalized().unwrap();
    let probes: Vec<usize> = (0..xf.len())
        .filter(|&i| {
            (glam::Vec3::from(unit.normal).dot(glam::Vec3::from(x[i / 3])) - unit.offset).abs() > 1e-2
        })
        .filter(|&i| {
            [h, -h].iter().all(|&s| {
                let mut p = xf.clone();
                p[i] += s;
                let (_, d) = run(&p);
                d.matches_a == base.matches_a && d.matches_b == base.matches_b
            })
        })
        .collect();
    assert!(probes.len() > 30);
    fd_check("symmetry", &xf, &flat(&analytic), &probes, h, 1e-4, &|v| {
        let (mirrored, data) = run(v);
        let pts: Vec<[f32; 3]> = v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        chamfer_loss_f64(&pts, &mirrored, &data)
    });
    gpu.take_errors().expect("wgpu errors");
}

// ---- the chain, twice ---------------------------------------------------------------------

/// skinning -> warp -> D_part against a target, forward and backward, on the GPU; returns
/// every output's bits.
fn chain(
    gpu: &Gpu,
    points: &[[f32; 3]],
    target: &[[f32; 3]],
    target_labels: &[u32],
    e: &[f32],
    affines: &[f32],
) -> Vec<u32> {
    let (p, k) = (points.len() as u32, (e.len() / 10) as u32);
    let pb = gpu.storage("points", points).unwrap();
    let nb = gpu
        .storage("normals", &vec![[0.0f32, 1.0, 0.0]; points.len()])
        .unwrap();
    let tb = gpu.storage("target", target).unwrap();
    let tlb = gpu.storage("target labels", target_labels).unwrap();
    let eb = gpu.storage("ellipsoids", e).unwrap();
    let ab = gpu.storage("affines", affines).unwrap();
    let d_warped = gpu.storage_zeroed("d_warped", p as u64 * 12).unwrap();
    let d_target = gpu.storage_zeroed("d_target", target.len() as u64 * 12).unwrap();
    let d_weights = gpu.storage_zeroed("d_weights", (p * k) as u64 * 4).unwrap();
    let d_affines = gpu.storage_zeroed("d_affines", k as u64 * 48).unwrap();
    let d_e = gpu.storage_zeroed("d_ellipsoids", k as u64 * 40).unwrap();
    let mut enc = gpu.encoder();
    let skin = skinning::skinning_forward(gpu, &mut enc, &pb, p, &eb, k, LAMBDA).unwrap();
    let warped = warp::warp_forward(gpu, &mut enc, &pb, &nb, &skin.weights, &ab, p, k).unwrap();
    let m = chamfer::chamfer_forward(
        gpu,
        &mut enc,
        &warped.points,
        Some(&skin.labels),
        p,
        &tb,
        Some(&tlb),
        target.len() as u32,
        k,
        DEFAULT_EPS,
    )
    .unwrap();
    chamfer::chamfer_backward(gpu, &mut enc, &warped.points, &tb, &m, 1.0, &d_warped, &d_target).unwrap();
    warp::warp_backward(
        gpu,
        &mut enc,
        &pb,
        &skin.weights,
        &ab,
        &d_warped,
        p,
        k,
        &d_weights,
        &d_affines,
    )
    .unwrap();
    skinning::skinning_backward(gpu, &mut enc, &pb, &eb, &skin, &d_weights, &d_e).unwrap();
    gpu.submit(enc);
    let mut out = Vec::new();
    for b in [
        &skin.weights,
        &warped.points,
        &m.loss,
        &d_warped,
        &d_target,
        &d_weights,
        &d_affines,
        &d_e,
    ] {
        out.extend(bits(&gpu.read_blocking::<f32>(b).unwrap()));
    }
    out.extend(gpu.read_blocking::<u32>(&m.matches_a).unwrap());
    out
}

#[test]
fn geometry_chain_runs_are_bit_identical() {
    let gpu = common::gpu();
    let mut rng = Rng(13);
    let k = 6;
    let points = rng.points(4096, 0.5);
    let target = rng.points(3000, 0.5);
    let tl = labels(&mut rng, 3000, k as u32, false, false);
    let e = rng.ellipsoids(k);
    let a = rng.affines(k, 0.2);
    let first = chain(&gpu, &points, &target, &tl, &e, &a);
    let second = chain(&gpu, &points, &target, &tl, &e, &a);
    assert_eq!(first.len(), second.len());
    let differing = first.iter().zip(&second).filter(|(x, y)| x != y).count();
    assert_eq!(differing, 0, "{differing} values differ between runs");
    gpu.take_errors().expect("wgpu errors");
}

// ---- contracts ----------------------------------------------------------------------------

#[test]
fn geometry_kernels_reject_bad_input() {
    let gpu = common::gpu();
    let pb = gpu.storage("points", &[[0.0f32; 3]; 4]).unwrap();
    let eb = gpu.storage("ellipsoids", &[0.0f32; 40]).unwrap();
    let mut enc = gpu.encoder();
    let err = skinning::skinning_forward(&gpu, &mut enc, &pb, 4, &eb, 0, LAMBDA)
        .err()
        .expect("K = 0");
    assert!(err.to_string().contains("1 to 16"), "{err}");
    let err = skinning::skinning_forward(&gpu, &mut enc, &pb, 4, &eb, 17, LAMBDA)
        .err()
        .expect("K = 17");
    assert!(err.to_string().contains("1 to 16"), "{err}");
    let err = skinning::skinning_forward(&gpu, &mut enc, &pb, 5, &eb, 4, LAMBDA)
        .err()
        .expect("short points");
    assert!(err.to_string().contains("points [P, 3]"), "{err}");
    let err = chamfer::chamfer_forward(&gpu, &mut enc, &pb, None, 0, &pb, None, 4, 0, DEFAULT_EPS)
        .err()
        .expect("empty");
    assert!(err.to_string().contains("non-empty"), "{err}");
    let err = chamfer::chamfer_forward(&gpu, &mut enc, &pb, None, 4, &pb, None, 4, 3, DEFAULT_EPS)
        .err()
        .expect("labels");
    assert!(err.to_string().contains("labels"), "{err}");
    let bad_plane = Plane {
        normal: [0.0; 3],
        offset: 0.0,
    };
    assert!(chamfer::mirror_forward(&gpu, &mut enc, &pb, 4, bad_plane).is_err());
    assert!(reference::skinning::skinning_forward(&[[0.0; 3]], &[0.0; 9], LAMBDA).is_err());
    drop(enc);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn geometry_kernels_name_their_entries_by_op() {
    let mut kernels: Vec<&stylenet::gpu::Kernel> = Vec::new();
    kernels.extend(skinning::kernels());
    kernels.extend(warp::kernels());
    kernels.extend(ellipsoid_surface::kernels());
    kernels.extend(chamfer::kernels());
    for kernel in kernels {
        // Only the subgroup variants may use subgroups; the rest must validate without.
        let module = common::checked_module(kernel, kernel.name.ends_with("_subgroup"));
        for entry in &module.entry_points {
            let op = kernel.name.trim_start_matches("geometry/");
            assert!(
                entry.name.starts_with(&format!("{op}_forward"))
                    || entry.name.starts_with(&format!("{op}_backward")),
                "{}",
                entry.name
            );
        }
    }
}

#[test]
fn chamfer_backward_overflow_gives_nan_like_the_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(14);
    let a = rng.points(40, 0.5);
    let b = rng.points(30, 0.5);
    let got = gpu_chamfer(&gpu, &a, None, &b, None, 0, 1e30, ChamferVariant::Tiled);
    let data = reference::chamfer::chamfer_forward(&a, None, &b, None, 0, DEFAULT_EPS).unwrap();
    let mut want_a = vec![[0.0f32; 3]; 40];
    let mut want_b = vec![[0.0f32; 3]; 30];
    reference::chamfer::chamfer_backward(&a, &b, &data, 1e30, &mut want_a, &mut want_b).unwrap();
    assert!(
        got.d_a.iter().chain(&got.d_b).all(|x| x.is_nan()),
        "GPU must flag the overflow with NaN"
    );
    assert!(want_a.iter().chain(&want_b).flatten().all(|x| x.is_nan()));
    gpu.take_errors().expect("wgpu errors");
}
