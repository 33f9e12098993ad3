//! Known answers for the geometry stage (issue 14): deformations with a known truth, the
//! scores that judge a fit against it, the direct solver recovering a field of its own family,
//! and fit mode on one small real case with a loose bar.

mod common;

use glam::Vec3;
use stylenet::geometry::fit::{self, FitParams};
use stylenet::geometry::known::{self, Style};
use stylenet::geometry::solve::{PartSolver, SolveParams};

/// A mesh whose known-answer deformation by one affine is fitted exactly by the oracle, and
/// whose scores are 0 for the truth itself and invariant to scale + translation.
#[test]
fn scores_are_zero_for_the_truth_and_the_oracle_is_exact_on_an_affine() {
    let (source, _) = stylenet::demo::demo_pair();
    let case = known::deform(&source, Style::Stretch, 3).unwrap();
    let s = known::score(&source, &case, &case.positions);
    assert!(s.result < 1e-6 && s.source > 0.01, "{s:?}");
    assert!((s.recovered() - 1.0).abs() < 1e-4, "{s:?}");
    // The truth scaled by 2 and moved scores as the truth.
    let moved: Vec<[f32; 3]> = case
        .positions
        .iter()
        .map(|p| (Vec3::from(*p) * 2.0 + Vec3::new(1.0, -3.0, 0.5)).into())
        .collect();
    assert!(known::score(&source, &case, &moved).result < 1e-5);
    // One affine: the oracle finds it.
    let a = [1.3f32, 0.2, 0.0, 0.1, 0.0, 0.7, 0.1, -0.2, 0.05, 0.0, 1.1, 0.3];
    let affine = known::Case {
        style: Style::Stretch,
        seed: 0,
        positions: source
            .positions
            .iter()
            .map(|p| stylenet::geometry::eval::apply_affine(&a, *p))
            .collect(),
    };
    let s = known::score(&source, &affine, &source.positions);
    assert!(s.oracle < 1e-5 && s.source > 0.01, "{s:?}");
    assert_eq!(known::flipped_triangles(&source, &affine.positions), 0);
    // A mirror image flips every triangle against the best (proper) affine? No: the best
    // affine of a mirror is the mirror itself, so nothing flips; a fold does.
    let mut folded = source.positions.clone();
    let (lo, hi) = source.bounds();
    let mid = 0.5 * (lo[0] + hi[0]);
    for p in folded.iter_mut() {
        if p[0] > mid {
            p[0] = 2.0 * mid - p[0];
        }
    }
    assert!(known::flipped_triangles(&source, &folded) > 0);
}

/// Every style deforms (the truth differs from the source by more than the oracle's residual
/// for the part-aware ones), deterministically from the seed.
#[test]
fn deformations_are_seeded_and_part_aware() {
    let (source, _) = stylenet::demo::demo_pair();
    for style in [Style::Stretch, Style::StretchShiftTurn, Style::Bend, Style::Twist] {
        let a = known::deform(&source, style, 5).unwrap();
        let b = known::deform(&source, style, 5).unwrap();
        assert_eq!(a.positions, b.positions, "{style:?}");
        let s = known::score(&source, &a, &source.positions);
        println!("{style:?}: source error {:.4}, oracle {:.4}", s.source, s.oracle);
        assert!(s.source > 0.01, "{style:?} {s:?}");
        // No single affine explains a part-aware (or bent) deformation.
        assert!(s.oracle > 0.1 * s.source, "{style:?} {s:?}");
        assert_eq!(known::flipped_triangles(&source, &a.positions), 0, "{style:?}");
    }
}

/// The direct solver, on a target made by a field of its own family (the same skinning weights,
/// known part affines), recovers the warped cloud: its Chamfer falls to near the sampling
/// noise, far below the start's and the best global affine's.
#[test]
fn direct_solver_recovers_a_field_of_its_family() {
    let (source, _) = stylenet::demo::demo_pair();
    let p = stylenet::reference::sample::sample_surface(&source, 3000, 1)
        .unwrap()
        .points;
    let norm = fit::Normalization::of(&source).unwrap();
    let p: Vec<[f32; 3]> = p.iter().map(|x| norm.apply(*x)).collect();
    let k = 6;
    let em = fit::fit_gaussian_mixture(&p, k, 30).unwrap();
    let e = fit::skinning_ellipsoids(&em, 1.0);
    let (weights, labels) =
        stylenet::reference::skinning::skinning_forward(&p, &e, stylenet::geometry::skinning::LAMBDA)
            .unwrap();
    let identity: Vec<f32> = (0..k)
        .flat_map(|_| stylenet::geometry::eval::IDENTITY_AFFINE)
        .collect();
    let mut rng = common::Rng(9);
    let mut truth = identity.clone();
    for a in truth.chunks_exact_mut(12) {
        for v in a.iter_mut() {
            *v += rng.range(-0.25, 0.25);
        }
    }
    let params = SolveParams {
        iterations: 60,
        part_weight: 1.0,
        stiffness: 0.0,
        smoothness: 0.0,
    };
    let make = PartSolver::new(&p, &weights, &labels, &[[0.0; 3]], &[0], &identity, params);
    let q = make.warp(&truth);
    let solver = PartSolver::new(&p, &weights, &labels, &q, &labels, &identity, params);
    let start = solver.judge(identity.clone()).objective;
    let (best, history) = solver.solve(identity.clone(), &mut |_, _| true);
    let (_, global) = stylenet::geometry::eval::fit_affine(&p, &q, 50);
    println!(
        "start {:.5}, global affine {global:.5}, solved {:.5} in {} steps",
        start.chamfer,
        best.objective.chamfer,
        history.len() - 1
    );
    assert!(history.windows(2).all(|w| w[1].total < w[0].total), "monotone");
    assert!(
        best.objective.chamfer < 0.5 * global as f64,
        "{:?} vs {global}",
        best.objective
    );
    assert!(
        best.objective.chamfer < 0.25 * start.chamfer,
        "{:?} vs {start:?}",
        best.objective
    );
}

/// Fit mode on one known-answer case of a shared model (loose bar; docs/geometry-quality.md
/// has the full table): it recovers more than the oracle affine, without folding.
#[test]
fn fit_mode_recovers_a_known_part_aware_stretch() {
    let Some(dir) = common::assets() else { return };
    let gpu = common::gpu();
    let source = stylenet::io::load_path(&dir.join("Duck/Duck.gltf")).unwrap().mesh;
    let case = known::deform(&source, Style::Stretch, 1).unwrap();
    let target = case.mesh(&source);
    let (result, trace) = fit::fit_warp_traced(&gpu, &source, &target, FitParams::default()).expect("fit");
    let s = known::score(&source, &case, &result.positions);
    let flips = known::flipped_triangles(&source, &result.positions);
    println!(
        "duck stretch 1: yaw {:.1} deg, recovered {:.3}, oracle {:.3}, flipped {flips}",
        trace.target_yaw.to_degrees(),
        s.recovered(),
        s.oracle_recovered()
    );
    assert!(s.recovered() > s.oracle_recovered() + 0.05, "{s:?}");
    assert!(s.recovered() > 0.2, "{s:?}");
    assert_eq!(flips, 0);
    gpu.take_errors().expect("wgpu errors");
}

/// `--geometry-strength`: 0 gives the source back, 1 the fit, 1.5 moves further from the
/// source than the fit along the same field.
#[test]
fn geometry_strength_dials_from_the_source_to_an_exaggerated_fit() {
    let gpu = common::gpu();
    let (source, target) = stylenet::demo::demo_pair();
    let at = |strength: f32| {
        let params = FitParams {
            points: 1024,
            strength,
            ..FitParams::default()
        };
        fit::fit_warp(&gpu, &source, &target, params)
            .expect("fit")
            .positions
    };
    let diag = source.diagonal();
    let change = |x: &[[f32; 3]]| {
        x.iter()
            .zip(&source.positions)
            .map(|(a, b)| (Vec3::from(*a) - Vec3::from(*b)).length())
            .sum::<f32>()
            / x.len() as f32
            / diag
    };
    let (zero, one, more) = (at(0.0), at(1.0), at(1.5));
    println!(
        "mean change: 0 {:.5}, 1 {:.5}, 1.5 {:.5}",
        change(&zero),
        change(&one),
        change(&more)
    );
    assert!(change(&zero) < 1e-4, "{}", change(&zero));
    assert!(change(&one) > 0.02);
    assert!(change(&more) > 1.3 * change(&one));
    gpu.take_errors().expect("wgpu errors");
}
