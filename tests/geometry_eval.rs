//! `geometry::eval` and `geometry::align` (CPU): Chamfer, the similarity and affine fits,
//! the detail change, yaw alignment, symmetry planes; and issue 4's bar on the demo pair
//! (fit mode on lavapipe).

mod common;

use glam::{Mat3, Vec3};
use stylenet::geometry::align::{self, Frame};
use stylenet::geometry::eval::{self, EvalParams};
use stylenet::geometry::fit::{self, FitParams};

fn demo_samples(n: u32) -> (stylenet::Mesh, Vec<[f32; 3]>) {
    let (source, _) = stylenet::demo::demo_pair();
    let f = Frame::of_points(&source.positions, 0.0).unwrap();
    let p = stylenet::reference::sample::sample_surface(&source, n, 3)
        .unwrap()
        .points
        .iter()
        .map(|x| f.apply(*x))
        .collect();
    (source, p)
}

#[test]
fn chamfer_l1_is_the_mean_euclidean_distance() {
    assert_eq!(eval::chamfer_l1(&[[0.0, 0.0, 0.0]], &[[3.0, 4.0, 0.0]]), 5.0);
    // a -> b: 0 and 1 (mean 0.5); b -> a: 0 (mean 0); halved sum: 0.25.
    let a = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
    let b = [[0.0, 0.0, 0.0]];
    assert!((eval::chamfer_l1(&a, &b) - 0.25).abs() < 1e-7);
    assert_eq!(eval::chamfer_l1(&a, &[]), f32::INFINITY);
}

#[test]
fn fits_recover_known_maps() {
    let (_, p) = demo_samples(1024);
    let sim = [1.3, 0.0, 0.0, 0.05, 0.0, 1.3, 0.0, -0.02, 0.0, 0.0, 1.3, 0.03];
    let q: Vec<[f32; 3]> = p.iter().map(|x| eval::apply_affine(&sim, *x)).collect();
    let (a, c) = eval::fit_similarity(&p, &q, 50);
    assert!(c < 2e-3, "similarity Chamfer {c}, {a:?}");
    assert!((a[0] - 1.3).abs() < 0.02, "{a:?}");
    let aff = [1.4, 0.1, 0.0, 0.02, 0.0, 0.8, 0.05, 0.0, -0.1, 0.0, 1.1, -0.03];
    let q: Vec<[f32; 3]> = p.iter().map(|x| eval::apply_affine(&aff, *x)).collect();
    let (a, c) = eval::fit_affine(&p, &q, 50);
    let (_, c_sim) = eval::fit_similarity(&p, &q, 50);
    assert!(c < 0.25 * c_sim, "affine {c} against similarity {c_sim}, {a:?}");
    for (got, want) in a.iter().zip(aff) {
        assert!((got - want).abs() < 0.05, "{a:?} vs {aff:?}");
    }
}

#[test]
fn detail_change_ignores_similarities_and_sees_folds() {
    let (source, _) = stylenet::demo::demo_pair();
    let moved: Vec<[f32; 3]> = source
        .positions
        .iter()
        .map(|p| (Mat3::from_rotation_y(0.7) * Vec3::from(*p) * 2.5 + Vec3::X).into())
        .collect();
    let d = eval::detail_change(&source, &moved).unwrap();
    assert!(d < 1e-3, "a similarity changed dihedrals by {d}");
    // Pushing every vertex above y = 0.5 sideways by a step: creases appear at the step.
    let bent: Vec<[f32; 3]> = source
        .positions
        .iter()
        .map(|p| {
            [
                p[0] + if p[1] > 0.5 {
                    0.2 * (p[2] * 20.0).sin()
                } else {
                    0.0
                },
                p[1],
                p[2],
            ]
        })
        .collect();
    assert!(eval::detail_change(&source, &bent).unwrap() > 0.05);
    assert!(eval::detail_change(&source, &moved[1..]).is_err());
    // Welded adjacency: a mesh whose seams were cut (no welding) has fewer measurable edges,
    // but the same shape change must still read the same order of magnitude.
    assert!(
        source.welded_count() < source.vertex_count(),
        "the demo mesh has UV seams"
    );
}

#[test]
fn yaw_alignment_finds_a_turned_copy() {
    let (source, p) = demo_samples(1024);
    // The target is the source turned by 100 degrees: the best yaw undoes it, to the
    // refinement's resolution.
    let turn = Mat3::from_rotation_y(100f32.to_radians());
    let mut target = source.clone();
    target.positions = source
        .positions
        .iter()
        .map(|x| (turn * Vec3::from(*x)).into())
        .collect();
    let q = stylenet::reference::sample::sample_surface(&target, 1024, 4)
        .unwrap()
        .points;
    let f = align::align_target(&p, &target.positions, &q, None).unwrap();
    let err = (f.yaw.to_degrees() + 100.0).rem_euclid(360.0);
    let err = err.min(360.0 - err);
    assert!(err < 2.0, "yaw {} degrees", f.yaw.to_degrees());
    // An override is taken as given.
    let f = align::align_target(&p, &target.positions, &q, Some(0.5)).unwrap();
    assert_eq!(f.yaw, 0.5);
    assert!(align::align_target(&p, &target.positions, &q, Some(f32::NAN)).is_err());
}

#[test]
fn symmetry_plane_of_the_demo_creature_is_its_midplane() {
    let (_, p) = demo_samples(2048);
    let (plane, score) = align::detect_symmetry_plane(&p).unwrap();
    assert!(plane.normal[0].abs() > 0.999, "{plane:?}");
    // The score of the true plane is the clouds' sampling noise (about half the sample
    // spacing); the front-back plane's is several times it.
    let mirrored: Vec<[f32; 3]> = p.iter().map(|x| [x[0], x[1], -x[2]]).collect();
    let wrong = eval::chamfer_l1(&p, &mirrored);
    assert!(
        score < 0.02 && 2.0 * score < wrong,
        "mirror Chamfer {score}, front-back {wrong}"
    );
    // Turned by 30 degrees, the plane turns with it (refinement between the candidates).
    let r = Mat3::from_rotation_y(0.5);
    let turned: Vec<[f32; 3]> = p.iter().map(|x| (r * Vec3::from(*x)).into()).collect();
    let (plane, _) = align::detect_symmetry_plane(&turned).unwrap();
    let want = r * Vec3::X;
    assert!(
        Vec3::from(plane.normal).dot(want).abs() > 0.999,
        "{plane:?} vs {want}"
    );
}

#[test]
fn evaluate_scores_the_source_itself_near_ratio_one() {
    let (source, target) = stylenet::demo::demo_pair();
    let q = eval::evaluate(
        &source,
        &target,
        &source,
        EvalParams {
            points: 1024,
            ..Default::default()
        },
    )
    .unwrap();
    assert!((q.ratio_result - 1.0).abs() < 0.1, "{q:?}");
    assert!(q.detail_change_result == 0.0, "{q:?}");
    assert!(
        q.ratio_affine < 0.8,
        "the global affine helps on the demo pair: {q:?}"
    );
}

/// Issue 4's bar on the demo pair with the default fit: a lower Chamfer ratio than the best
/// global affine, with a detail change within max(2 x, + 0.1 rad) of the affine's.
#[test]
fn fit_mode_meets_the_bar_on_the_demo_pair() {
    let gpu = common::gpu();
    let (source, target) = stylenet::demo::demo_pair();
    let (result, trace) = fit::fit_warp_traced(&gpu, &source, &target, FitParams::default()).expect("fit");
    let q = eval::evaluate(
        &source,
        &target,
        &result,
        EvalParams {
            target_yaw: Some(trace.target_yaw),
            ..Default::default()
        },
    )
    .unwrap();
    println!("demo pair: {q:?}");
    assert!(q.ratio_result < q.ratio_affine, "{q:?}");
    assert!(
        q.detail_change_result <= eval::detail_allowance(q.detail_change_affine),
        "{q:?}"
    );
    assert!(q.passes_bar);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn nearest_neighbours_match_brute_force() {
    let mut rng = common::Rng(21);
    let cloud = |rng: &mut common::Rng, n: usize| -> Vec<[f32; 3]> {
        (0..n).map(|_| [rng.f32(), rng.f32(), rng.f32()]).collect()
    };
    // Random clouds, a cloud against itself (distance 0), duplicated points, an empty cloud.
    let a = cloud(&mut rng, 700);
    let b = cloud(&mut rng, 900);
    let mut dup = b.clone();
    dup.extend_from_slice(&b[..100]);
    for (x, y) in [(&a, &b), (&b, &a), (&b, &b), (&a, &dup)] {
        let got = eval::nearest(x, y);
        for (p, &(j, d)) in x.iter().zip(&got) {
            let brute = y
                .iter()
                .map(|q| Vec3::from(*p).distance(Vec3::from(*q)))
                .fold(f32::INFINITY, f32::min);
            assert_eq!(d, brute, "nearest distance of {p:?}");
            assert_eq!(Vec3::from(*p).distance(Vec3::from(y[j as usize])), d);
        }
    }
    assert!(eval::nearest(&a, &[])
        .iter()
        .all(|&(j, d)| j == 0 && d == f32::INFINITY));
    assert_eq!(eval::chamfer_l1(&a, &[]), f32::INFINITY);
}
