//! Fit mode (`geometry::fit`): its CPU pieces (eigen-decomposition, assignment, Gaussian
//! mixture) and the whole fit on the demo pair on lavapipe.

mod common;

use glam::{DMat3, DVec3};
use stylenet::geometry::fit::{self, FitParams, Normalization};
use stylenet::geometry::sample::sample_mesh_blocking;
use stylenet::reference;

#[test]
fn symmetric_eigen_recovers_a_rotated_diagonal() {
    let r = DMat3::from_euler(glam::EulerRot::XYZ, 0.3, -1.1, 0.7);
    let m = r * DMat3::from_diagonal(DVec3::new(2.0, 5.0, 0.5)) * r.transpose();
    let (values, vectors) = fit::symmetric_eigen(m);
    assert!(
        (values[0] - 5.0).abs() < 1e-9 && (values[1] - 2.0).abs() < 1e-9 && (values[2] - 0.5).abs() < 1e-9
    );
    assert!((vectors.determinant() - 1.0).abs() < 1e-9);
    for (i, v) in values.iter().enumerate() {
        let col = vectors.col(i);
        assert!((m * col - *v * col).length() < 1e-9);
    }
}

#[test]
fn optimal_assignment_beats_every_permutation() {
    let cost = vec![
        vec![4.0, 1.0, 3.0, 9.0],
        vec![2.0, 0.0, 5.0, 1.0],
        vec![3.0, 2.0, 2.0, 7.0],
        vec![6.0, 4.0, 1.0, 0.5],
    ];
    let got = fit::optimal_assignment(&cost);
    let total = |p: &[usize]| p.iter().enumerate().map(|(i, &j)| cost[i][j]).sum::<f64>();
    let mut best = f64::INFINITY;
    let mut perm = vec![0, 1, 2, 3];
    // Heap's algorithm over all 24 permutations.
    fn heap(k: usize, perm: &mut Vec<usize>, f: &mut dyn FnMut(&[usize])) {
        if k == 1 {
            f(perm);
            return;
        }
        for i in 0..k {
            heap(k - 1, perm, f);
            let j = if k.is_multiple_of(2) { i } else { 0 };
            perm.swap(j, k - 1);
        }
    }
    heap(4, &mut perm, &mut |p| best = best.min(total(p)));
    assert_eq!(total(&got), best, "{got:?}");
}

#[test]
fn gaussian_mixture_finds_separated_blobs() {
    // Three tight blobs: the fitted centres land on them.
    let centres = [[0.3f32, 0.0, 0.0], [-0.3, 0.1, 0.0], [0.0, -0.2, 0.3]];
    let mut points = Vec::new();
    for (i, c) in centres.iter().enumerate() {
        for j in 0..200 {
            let t = (i * 200 + j) as f32 * 0.618;
            points.push([
                c[0] + 0.02 * t.sin(),
                c[1] + 0.02 * (1.3 * t).cos(),
                c[2] + 0.02 * (0.7 * t).sin(),
            ]);
        }
    }
    let e = fit::fit_gaussian_mixture(&points, 3, 30).unwrap();
    for c in centres {
        let nearest = e
            .chunks(10)
            .map(|p| glam::Vec3::from_slice(&p[0..3]).distance(glam::Vec3::from(c)))
            .fold(f32::INFINITY, f32::min);
        assert!(nearest < 0.01, "{c:?}: {nearest}");
    }
}

fn normalized_chamfer(gpu: &stylenet::gpu::Gpu, a: &stylenet::Mesh, b: &stylenet::Mesh) -> f32 {
    let pa: Vec<[f32; 3]> = {
        let n = Normalization::of(a).unwrap();
        sample_mesh_blocking(gpu, a, 4096, 11)
            .unwrap()
            .points
            .iter()
            .map(|p| n.apply(*p))
            .collect()
    };
    let pb: Vec<[f32; 3]> = {
        let n = Normalization::of(b).unwrap();
        sample_mesh_blocking(gpu, b, 4096, 12)
            .unwrap()
            .points
            .iter()
            .map(|p| n.apply(*p))
            .collect()
    };
    reference::chamfer::chamfer_forward(&pa, None, &pb, None, 0, 0.0)
        .unwrap()
        .loss[1]
}

#[test]
fn fit_warp_brings_the_demo_source_closer_to_its_target() {
    let gpu = common::gpu();
    let (source, target) = stylenet::demo::demo_pair();
    let params = FitParams::default();
    let start = std::time::Instant::now();
    let (result, trace) = fit::fit_warp_traced(&gpu, &source, &target, params).expect("fit");
    let elapsed = start.elapsed().as_secs_f64();
    let before = normalized_chamfer(&gpu, &source, &target);
    let after = normalized_chamfer(&gpu, &result, &target);
    println!(
        "fit demo pair ({} steps, {:.1} s): Chamfer-L1 source-target {before:.4}, result-target {after:.4}, \
         ratio {:.3}; loss {:?} -> {:?}; matched init {}; plane {:?}",
        params.steps,
        elapsed,
        after / before,
        trace.losses.first(),
        trace.losses.last(),
        trace.matched_init,
        trace.plane
    );
    assert_eq!(result.triangles, source.triangles);
    assert_eq!(result.uvs, source.uvs);
    assert!(result.positions.iter().flatten().all(|v| v.is_finite()));
    assert!(after < 0.7 * before, "Chamfer {before} -> {after}");
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn fit_warp_runs_are_bit_identical() {
    let gpu = common::gpu();
    let (source, target) = stylenet::demo::demo_pair();
    let params = FitParams {
        steps: 5,
        points: 1024,
        ..FitParams::default()
    };
    let a = fit::fit_warp(&gpu, &source, &target, params).expect("fit");
    let b = fit::fit_warp(&gpu, &source, &target, params).expect("fit");
    let bits = |m: &stylenet::Mesh| {
        m.positions
            .iter()
            .flatten()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_ne!(bits(&a), bits(&source), "five steps must move the mesh");
    gpu.take_errors().expect("wgpu errors");
}

/// `fit::unfold` on a field that folds: two parts over the demo source, one the identity and
/// one a mirror in x over the +x end, blended between (the Jacobian passes through 0 there). The
/// field it returns turns no triangle over and keeps detail within the bar; a field that does
/// not fold comes back as it was.
#[test]
fn unfold_leaves_no_triangle_turned_over() {
    use stylenet::geometry::eval::{self, DetailProbe};
    use stylenet::geometry::known::flipped_between;
    use stylenet::geometry::skinning::{ellipsoid, LAMBDA};
    let (source, _) = stylenet::demo::demo_pair();
    let norm = Normalization::of(&source).unwrap();
    let vertices: Vec<[f32; 3]> = source.positions.iter().map(|p| norm.apply(*p)).collect();
    let part = |x: f32| ellipsoid([x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [-1.5; 3]);
    let ellipsoids: Vec<f32> = [part(-0.1), part(0.35)].concat();
    let identity = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let mirror = [-1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let folding: Vec<f32> = [identity, mirror].concat();
    let global: Vec<f32> = [identity, identity].concat();
    let (weights, _) = reference::skinning::skinning_forward(&vertices, &ellipsoids, LAMBDA).unwrap();
    let warp = |field: &[f32]| {
        reference::warp::warp_forward(&vertices, &source.normals, &weights, field)
            .unwrap()
            .0
    };
    let before = flipped_between(&source.triangles, &vertices, &warp(&folding));
    assert!(
        before > 50,
        "the test field should fold the source ({before} flipped)"
    );
    let probe = DetailProbe::new(&source);
    let allowance = eval::detail_allowance(0.0);
    let (field, share) = fit::unfold(
        &source,
        &vertices,
        &ellipsoids,
        &folding,
        &global,
        &probe,
        allowance,
    )
    .unwrap();
    let warped = warp(&field);
    assert_eq!(flipped_between(&source.triangles, &vertices, &warped), 0);
    assert!(probe.change(&source, &warped) <= allowance);
    assert!(share < 1.0, "share {share}");
    // A field that folds nothing is returned as it was.
    let stretch = [1.3f32, 0.0, 0.0, 0.0, 0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let gentle: Vec<f32> = [identity, stretch].concat();
    let (same, share) = fit::unfold(&source, &vertices, &ellipsoids, &gentle, &global, &probe, 1.0).unwrap();
    assert_eq!((same, share), (gentle, 1.0));
}

/// `fit::unfold` gives back what it took from a part that did not need it: a field whose
/// one part (a 3x stretch in z over the +x end) changes the demo source's dihedral angles
/// far past the bar, with a third part beside it (a 5% stretch in y). While detail is over
/// the bar every part is halved, the gentle one too; then it takes its whole departure back,
/// and the strong one does not.
#[test]
fn unfold_gives_back_what_a_part_did_not_need_to_lose() {
    use stylenet::geometry::eval::DetailProbe;
    use stylenet::geometry::skinning::{ellipsoid, LAMBDA};
    let (source, _) = stylenet::demo::demo_pair();
    let norm = Normalization::of(&source).unwrap();
    let vertices: Vec<[f32; 3]> = source.positions.iter().map(|p| norm.apply(*p)).collect();
    let part = |x: f32, y: f32| ellipsoid([x, y, 0.0], [0.0, 0.0, 0.0, 1.0], [-1.5; 3]);
    let ellipsoids: Vec<f32> = [part(-0.1, 0.0), part(0.35, 0.0), part(-0.1, 0.4)].concat();
    let identity = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let strong = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0];
    let gentle = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.05, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let field: Vec<f32> = [identity, strong, gentle].concat();
    let global: Vec<f32> = [identity, identity, identity].concat();
    let (weights, _) = reference::skinning::skinning_forward(&vertices, &ellipsoids, LAMBDA).unwrap();
    let warp = |field: &[f32]| {
        reference::warp::warp_forward(&vertices, &source.normals, &weights, field)
            .unwrap()
            .0
    };
    let probe = DetailProbe::new(&source);
    // A bar of its own, tighter than `eval::detail_allowance`'s, that the field is over.
    let allowance = 0.02;
    let before = probe.change(&source, &warp(&field));
    assert!(before > allowance, "the test field should lose detail ({before})");
    let (unfolded, share) = fit::unfold(
        &source,
        &vertices,
        &ellipsoids,
        &field,
        &global,
        &probe,
        allowance,
    )
    .unwrap();
    assert!(probe.change(&source, &warp(&unfolded)) <= allowance);
    assert!(share < 1.0, "the strong part keeps {share} of its departure");
    assert_eq!(
        &unfolded[24..36],
        &gentle,
        "the gentle part keeps its whole departure"
    );
}
