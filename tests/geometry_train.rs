//! The geometry network's trainer on lavapipe: a short run lowers the loss on its own batches,
//! and a run stopped at a checkpoint and resumed ends bit for bit where an uninterrupted run
//! does (parameters, Adam state, data RNG). No adapter is a failure.

mod common;

use stylenet::geometry::network::NetworkConfig;
use stylenet::geometry::train::{self, TrainParams, TrainState};

fn params(dir: &std::path::Path, iterations: u32) -> TrainParams {
    TrainParams {
        iterations,
        batch: 2,
        points: 128,
        encoder_points: 64,
        seed: 5,
        lr: 3e-3,
        config: NetworkConfig {
            parts: 8,
            encoder: [16, 32],
            hidden: 32,
            voxel: 0,
        },
        checkpoint: Some(dir.join("ck.safetensors")),
        resume: true,
        output: Some(dir.join("weights.safetensors")),
        checkpoint_seconds: 1e9,
        max_seconds: 0.0,
        log_every: 1000,
    }
}

#[test]
fn resumed_training_matches_an_uninterrupted_run() {
    let gpu = common::gpu();
    let a = common::out_dir("train_straight");
    let b = common::out_dir("train_resumed");
    let (straight, reports) = train::train(&gpu, &params(&a, 6)).unwrap();
    assert_eq!(straight.iteration, 6);
    assert_eq!(reports.len(), 6);
    assert!(reports.iter().all(|r| r.loss.is_finite() && r.loss > 0.0));
    // Stop after one iteration (the time limit writes a checkpoint), then resume to 6.
    let mut first = params(&b, 6);
    first.iterations = 6;
    first.max_seconds = 1e-9;
    let (part, _) = train::train(&gpu, &first).unwrap();
    assert_eq!(part.iteration, 1);
    let (resumed, rest) = train::train(&gpu, &params(&b, 6)).unwrap();
    assert_eq!(rest.len(), 5);
    assert_eq!(resumed.iteration, 6);
    assert_eq!(resumed.net, straight.net, "parameters differ after resuming");
    assert_eq!(resumed.rng, straight.rng);
    assert_eq!(resumed.adam.state(), straight.adam.state());
    for (x, y) in rest.iter().zip(&reports[1..]) {
        assert_eq!(x.terms, y.terms);
    }
    // The files: the checkpoint restores the state, the weights load as a network.
    let p = params(&b, 6);
    let ck = std::fs::read(b.join("ck.safetensors")).unwrap();
    let state = TrainState::from_checkpoint(&ck, &p).unwrap();
    assert_eq!(state.net, straight.net);
    let w = std::fs::read(b.join("weights.safetensors")).unwrap();
    let (net, _, extra) = stylenet::geometry::network::GeometryNetwork::from_safetensors(&w).unwrap();
    assert_eq!(net, straight.net);
    assert!(extra.is_empty());
    // A checkpoint of another run's settings is refused, not silently mixed in.
    let mut other = p.clone();
    other.batch = 3;
    assert!(TrainState::from_checkpoint(&ck, &other).is_err());
    gpu.take_errors().unwrap();
}

#[test]
fn training_lowers_the_loss_on_a_fixed_batch() {
    // The same batch every iteration (the data RNG reset): the loss must fall clearly.
    let gpu = common::gpu();
    let dir = common::out_dir("train_fixed");
    let mut p = params(&dir, 40);
    p.checkpoint = None;
    p.output = None;
    p.resume = false;
    let mut state = TrainState::new(&p).unwrap();
    let rng = state.rng;
    let mut losses = Vec::new();
    for _ in 0..40 {
        state.rng = rng;
        losses.push(train::train_step(&gpu, &mut state, &p).unwrap().loss);
    }
    let (first, last) = (losses[0], *losses.last().unwrap());
    println!("fixed batch: loss {first:.4} -> {last:.4}");
    assert!(last < 0.7 * first, "loss {first} -> {last}");
}
