//! The committed geometry network (models/geometry-v1.safetensors): it loads, it has learned
//! (its loss on procedural pairs it never saw is well below the untrained network's), and
//! network mode (`--geometry-init network`) meets the quality bar on the demo pair. No adapter
//! is a failure.

mod common;

use stylenet::geometry::eval::{self, EvalParams};
use stylenet::geometry::fit::FitParams;
use stylenet::geometry::network::{self, GeometryNetwork};
use stylenet::geometry::network_init::{network_warp_async, HEAD_LR};
use stylenet::geometry::train;

#[test]
fn trained_network_beats_its_initialization_on_unseen_pairs() {
    let gpu = common::gpu();
    let trained = network::trained().expect("the committed weights load");
    let untrained = GeometryNetwork::new(trained.config, 1).unwrap();
    // Seed 991 draws pairs the training run (data seed 1) never drew.
    let after = train::validation_loss(&gpu, &trained, 16, 512, 256, 991).unwrap();
    let before = train::validation_loss(&gpu, &untrained, 16, 512, 256, 991).unwrap();
    println!("validation loss: untrained {before:?}\ntrained {after:?}");
    assert!(
        after.loss < 0.6 * before.loss,
        "{} vs {}",
        after.loss,
        before.loss
    );
    // Both D_part terms improve: the ellipsoids cover their parts and the warp fits Q.
    assert!(after.terms[0] < before.terms[0] && after.terms[1] < before.terms[1]);
    gpu.take_errors().unwrap();
}

#[test]
fn network_mode_meets_the_bar_on_the_demo_pair() {
    let gpu = common::gpu();
    let net = network::trained().unwrap();
    let (source, target) = stylenet::demo::demo_pair();
    let (result, trace) = pollster::block_on(network_warp_async(
        &gpu,
        &source,
        &target,
        &net,
        FitParams::default(),
        HEAD_LR,
        stylenet::geometry::network_init::Anchor::Mean,
        &mut |_, _| true,
    ))
    .unwrap();
    assert_eq!(trace.losses.len(), FitParams::default().steps as usize + 1);
    assert!(trace.losses.last() < trace.losses.first(), "{:?}", trace.losses);
    assert_eq!(result.positions.len(), source.positions.len());
    assert_ne!(result.positions, source.positions);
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
    println!("demo pair, network mode: {q:?}");
    assert!(q.ratio_result < q.ratio_affine, "{q:?}");
    assert!(
        q.detail_change_result <= eval::detail_allowance(q.detail_change_affine),
        "{q:?}"
    );
    assert!(q.passes_bar);
    gpu.take_errors().unwrap();
}
