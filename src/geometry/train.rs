//! `stylenet train-geometry`: the paper's self-supervised pairwise training of the geometry
//! network (section 3.1) on the procedural labelled shapes of `shapes`.
//!
//! Per iteration: B pairs (P, Q) are drawn (`shapes::draw_pair`); the network runs on the GPU on
//! all 2B clouds; per pair the fit loss of DESIGN.md 2.1,
//! `D_part(phi(P), Q) + D_part(xi(P), P) + 0.1 (D_sym(phi(P)) + D_sym(xi(P)))`, and its
//! gradient to the predicted ellipsoids and affines come from the same GPU kernels as fit mode
//! (`fit::Problem`), with D_part's parts the shapes' labels (P's and Q's); the mean over the
//! batch goes back through the network on the GPU, and Adam (lr halved every 20% of the
//! iterations) updates the parameters on the CPU. The symmetry plane of every procedural shape
//! is x = 0 by construction.
//!
//! Resumable: a checkpoint (parameters, Adam moments and step, iteration, the data RNG) is
//! written atomically every `checkpoint_seconds` and at the end, so a resumed run continues
//! bit for bit where the checkpoint left it.
#![cfg(not(target_arch = "wasm32"))]

use crate::geometry::chamfer::Plane;
use crate::geometry::fit::Problem;
use crate::geometry::network::{self, GeometryNetwork, GpuWeights, NetworkConfig};
use crate::geometry::shapes::{self, ShapeRng};
use crate::gpu::{Gpu, GpuError};
use crate::optim::Adam;
use std::path::{Path, PathBuf};

/// Settings of `train`.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainParams {
    pub iterations: u32,
    /// pairs per iteration
    pub batch: u32,
    /// samples per cloud for the loss
    pub points: u32,
    /// of which the encoder sees this many (`network::subsample`)
    pub encoder_points: u32,
    pub seed: u64,
    /// initial learning rate (halved every 20% of `iterations`)
    pub lr: f32,
    pub config: NetworkConfig,
    /// checkpoint file (and `resume` reads it)
    pub checkpoint: Option<PathBuf>,
    pub resume: bool,
    /// weights-only file written with every checkpoint
    pub output: Option<PathBuf>,
    pub checkpoint_seconds: f64,
    /// stop (after writing a checkpoint) once this many seconds have passed; 0: no limit
    pub max_seconds: f64,
    /// progress line every this many iterations
    pub log_every: u32,
}

impl Default for TrainParams {
    fn default() -> Self {
        TrainParams {
            iterations: 2000,
            batch: 8,
            points: 512,
            encoder_points: network::ENCODER_POINTS as u32,
            seed: 1,
            lr: 1e-3,
            config: NetworkConfig::default(),
            checkpoint: None,
            resume: false,
            output: None,
            checkpoint_seconds: 180.0,
            max_seconds: 0.0,
            log_every: 10,
        }
    }
}

/// Everything a checkpoint holds.
#[derive(Clone, Debug)]
pub struct TrainState {
    pub net: GeometryNetwork,
    pub adam: Adam,
    /// iterations done
    pub iteration: u32,
    pub rng: ShapeRng,
}

/// One iteration's mean loss terms over the batch: [D_part(phi(P), Q), D_part(xi(P), P),
/// D_sym(phi(P)), D_sym(xi(P)), Ch(phi(P), Q)], and the total.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepReport {
    pub terms: [f32; 5],
    pub loss: f32,
    /// wall time of the network's forward and backward (with their readbacks and the Adam
    /// update), and of the per-pair loss evaluations, seconds
    pub network_seconds: f64,
    pub loss_seconds: f64,
}

/// The learning rate at `iteration`: `lr` halved after every 20% of `iterations`.
pub fn learning_rate(lr: f32, iteration: u32, iterations: u32) -> f32 {
    let period = (iterations as f64 * 0.2).max(1.0);
    lr * 0.5f32.powi((iteration as f64 / period).floor() as i32)
}

impl TrainState {
    pub fn new(params: &TrainParams) -> Result<TrainState, GpuError> {
        let net = GeometryNetwork::new(params.config, params.seed)?;
        let adam = Adam::new(net.params.len(), params.lr);
        Ok(TrainState {
            net,
            adam,
            iteration: 0,
            rng: ShapeRng::new(params.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0xDA7A),
        })
    }

    /// The checkpoint file's bytes (safetensors: the network's tensors, "adam.m", "adam.v",
    /// metadata "iteration", "rng", "adam_step", "batch", "points", "seed").
    pub fn to_checkpoint(&self, params: &TrainParams) -> Result<Vec<u8>, String> {
        let (step, m, v) = self.adam.state();
        let meta = [
            ("iteration", self.iteration.to_string()),
            ("rng", self.rng.0.to_string()),
            ("adam_step", step.to_string()),
            ("batch", params.batch.to_string()),
            ("points", params.points.to_string()),
            ("encoder_points", params.encoder_points.to_string()),
            ("seed", params.seed.to_string()),
            ("iterations", params.iterations.to_string()),
        ]
        .map(|(k, v)| (k.to_string(), v));
        self.net.to_safetensors(
            &meta,
            &[("adam.m".into(), m.to_vec()), ("adam.v".into(), v.to_vec())],
        )
    }

    pub fn from_checkpoint(bytes: &[u8], params: &TrainParams) -> Result<TrainState, String> {
        let (net, meta, tensors) = GeometryNetwork::from_safetensors(bytes)?;
        let get = |k: &str| -> Result<u64, String> {
            meta.iter()
                .find(|(n, _)| n == k)
                .and_then(|(_, v)| v.parse().ok())
                .ok_or(format!("checkpoint lacks '{k}'"))
        };
        for (k, want) in [
            ("batch", params.batch as u64),
            ("points", params.points as u64),
            ("encoder_points", params.encoder_points as u64),
            ("seed", params.seed),
        ] {
            let have = get(k)?;
            if have != want {
                return Err(format!("checkpoint has {k} = {have}, this run {want}"));
            }
        }
        if net.config != params.config {
            return Err(format!(
                "checkpoint network {:?}, this run {:?}",
                net.config, params.config
            ));
        }
        let tensor = |name: &str| {
            tensors
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v.clone())
                .ok_or(format!("checkpoint lacks '{name}'"))
        };
        let (m, v) = (tensor("adam.m")?, tensor("adam.v")?);
        if m.len() != net.params.len() {
            return Err("checkpoint's Adam state does not fit its network".into());
        }
        let adam = Adam::from_state(params.lr, get("adam_step")? as u32, m, v).map_err(|e| e.to_string())?;
        Ok(TrainState {
            net,
            adam,
            iteration: get("iteration")? as u32,
            rng: ShapeRng(get("rng")?),
        })
    }
}

/// Writes through a temporary file and a rename, so a killed run never leaves half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let tmp = path.with_extension("partial");
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::write(&tmp, bytes)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| format!("{}: cannot write ({e})", path.display()))
}

/// The symmetry plane of every procedural shape.
const MIDPLANE: Plane = Plane {
    normal: [1.0, 0.0, 0.0],
    offset: 0.0,
};

/// One training iteration: draws the batch, evaluates the loss and its gradient on the GPU,
/// updates `state`. Returns the batch means.
pub fn train_step(gpu: &Gpu, state: &mut TrainState, params: &TrainParams) -> Result<StepReport, GpuError> {
    let b = params.batch.max(1) as usize;
    let n = params.points as usize;
    let config = state.net.config;
    let batch: Vec<_> = (0..b).map(|_| shapes::draw_pair(n, &mut state.rng)).collect();
    let m = (params.encoder_points as usize).min(n);
    let subsets: Vec<_> = batch
        .iter()
        .map(|(p, q)| (network::subsample(&p.points, m), network::subsample(&q.points, m)))
        .collect();
    let pairs: Vec<network::CloudPair> = subsets.iter().map(|(p, q)| (&p[..], &q[..])).collect();
    let t_net = std::time::Instant::now();
    let clouds = network::upload_clouds(
        gpu,
        &config,
        "train clouds [2B, N, 3]",
        &network::pack_pairs(&pairs)?,
        m,
    )?;
    let weights = GpuWeights::upload(gpu, &state.net)?;
    let mut enc = gpu.encoder();
    let (e_acts, h_acts) = network::network_forward(gpu, &mut enc, &weights, &clouds, b, m)?;
    gpu.submit(enc);
    let out: Vec<f32> = pollster::block_on(gpu.read(&h_acts.out))?;
    let mut d_out = vec![0.0f32; b * config.outputs()];
    let mut report = StepReport::default();
    let mut network_seconds = t_net.elapsed().as_secs_f64();
    let t_loss = std::time::Instant::now();
    for (i, (p, q)) in batch.iter().enumerate() {
        let row = &out[i * config.outputs()..(i + 1) * config.outputs()];
        let (e, a) = network::split_output(&config, row);
        let problem = Problem::new(
            gpu,
            config.parts,
            &p.points,
            Some(&p.labels),
            &q.points,
            &q.labels,
            (MIDPLANE, MIDPLANE),
            0.1,
        )?;
        let (terms, de, da) = pollster::block_on(problem.evaluate(&e, &a, true))?;
        let d_row = &mut d_out[i * config.outputs()..(i + 1) * config.outputs()];
        for (d, g) in d_row.iter_mut().zip(de.iter().chain(&da)) {
            *d = g / b as f32;
        }
        for (t, v) in report.terms.iter_mut().zip(terms) {
            *t += v / b as f32;
        }
        report.loss += problem.total(terms) / b as f32;
    }
    report.loss_seconds = t_loss.elapsed().as_secs_f64();
    let t_back = std::time::Instant::now();
    let d_out_buffer = gpu.storage("train d_out", &d_out)?;
    let grads = GpuWeights::zeroed_like(gpu, config)?;
    let mut enc = gpu.encoder();
    network::network_backward(
        gpu,
        &mut enc,
        &weights,
        &clouds,
        &e_acts,
        &h_acts,
        &d_out_buffer,
        &grads,
        false,
    )?;
    gpu.submit(enc);
    let g = pollster::block_on(grads.read_flat(gpu))?;
    state.adam.lr = learning_rate(params.lr, state.iteration, params.iterations);
    state
        .adam
        .step(&mut state.net.params, &g)
        .map_err(|e| GpuError::Failed(format!("iteration {}: {e}", state.iteration)))?;
    state.iteration += 1;
    gpu.take_errors()?;
    network_seconds += t_back.elapsed().as_secs_f64();
    report.network_seconds = network_seconds;
    Ok(report)
}

/// The mean loss of `net` (no update) on `pairs` pairs drawn from `seed` with `points`
/// samples each (the encoder on `encoder_points` of them): a validation figure, on shapes the
/// training run never drew when `seed` differs from its data seed.
pub fn validation_loss(
    gpu: &Gpu,
    net: &GeometryNetwork,
    pairs: u32,
    points: u32,
    encoder_points: u32,
    seed: u64,
) -> Result<StepReport, GpuError> {
    let mut rng = ShapeRng::new(seed);
    let (n, m) = (points as usize, (encoder_points as usize).min(points as usize));
    let config = net.config;
    let mut report = StepReport::default();
    for _ in 0..pairs {
        let (p, q) = shapes::draw_pair(n, &mut rng);
        let (ps, qs) = (network::subsample(&p.points, m), network::subsample(&q.points, m));
        let weights = GpuWeights::upload(gpu, net)?;
        let clouds = network::upload_clouds(
            gpu,
            &config,
            "validation clouds",
            &network::pack_pairs(&[(&ps, &qs)])?,
            m,
        )?;
        let mut enc = gpu.encoder();
        let (_, head) = network::network_forward(gpu, &mut enc, &weights, &clouds, 1, m)?;
        gpu.submit(enc);
        let out: Vec<f32> = pollster::block_on(gpu.read(&head.out))?;
        let (e, a) = network::split_output(&config, &out);
        let problem = Problem::new(
            gpu,
            config.parts,
            &p.points,
            Some(&p.labels),
            &q.points,
            &q.labels,
            (MIDPLANE, MIDPLANE),
            0.1,
        )?;
        let (terms, _, _) = pollster::block_on(problem.evaluate(&e, &a, false))?;
        for (t, v) in report.terms.iter_mut().zip(terms) {
            *t += v / pairs as f32;
        }
        report.loss += problem.total(terms) / pairs as f32;
    }
    Ok(report)
}

/// Runs (or resumes) training to `params.iterations`, printing progress to stderr, writing
/// the checkpoint and weights as the module doc says. Returns the final state and the reports
/// of the iterations run.
pub fn train(gpu: &Gpu, params: &TrainParams) -> Result<(TrainState, Vec<StepReport>), String> {
    let mut state = match (&params.checkpoint, params.resume) {
        (Some(path), true) if path.exists() => {
            let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let s = TrainState::from_checkpoint(&bytes, params)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            eprintln!("resumed from {} at iteration {}", path.display(), s.iteration);
            s
        }
        (None, true) => return Err("--resume needs --checkpoint PATH".into()),
        _ => TrainState::new(params).map_err(|e| e.to_string())?,
    };
    let save = |state: &TrainState| -> Result<(), String> {
        if let Some(path) = &params.checkpoint {
            write_atomic(path, &state.to_checkpoint(params)?)?;
        }
        if let Some(path) = &params.output {
            let meta = [
                ("iteration".to_string(), state.iteration.to_string()),
                ("seed".to_string(), params.seed.to_string()),
                ("batch".to_string(), params.batch.to_string()),
                ("points".to_string(), params.points.to_string()),
                ("encoder_points".to_string(), params.encoder_points.to_string()),
            ];
            write_atomic(path, &state.net.to_safetensors(&meta, &[])?)?;
        }
        Ok(())
    };
    let start = std::time::Instant::now();
    let mut last_save = std::time::Instant::now();
    let mut window = (std::time::Instant::now(), state.iteration);
    let mut reports = Vec::new();
    let mut mean = StepReport::default();
    let mut in_mean = 0u32;
    while state.iteration < params.iterations {
        let r = train_step(gpu, &mut state, params).map_err(|e| e.to_string())?;
        reports.push(r);
        for (m, t) in mean.terms.iter_mut().zip(r.terms) {
            *m += t;
        }
        mean.loss += r.loss;
        mean.network_seconds += r.network_seconds;
        mean.loss_seconds += r.loss_seconds;
        in_mean += 1;
        let done = state.iteration >= params.iterations;
        if state.iteration % params.log_every.max(1) == 0 || done {
            let rate = (state.iteration - window.1) as f64 / window.0.elapsed().as_secs_f64().max(1e-9);
            let k = in_mean.max(1) as f32;
            eprintln!(
                "iter {:>6}/{}  loss {:.5}  D_part(phi(P),Q) {:.5}  D_part(xi(P),P) {:.5}  D_sym {:.5} {:.5}  Ch {:.5}  lr {:.2e}  {:.3} it/s (network {:.0} ms, loss {:.0} ms per it)",
                state.iteration,
                params.iterations,
                mean.loss / k,
                mean.terms[0] / k,
                mean.terms[1] / k,
                mean.terms[2] / k,
                mean.terms[3] / k,
                mean.terms[4] / k,
                state.adam.lr,
                rate,
                1e3 * mean.network_seconds / k as f64,
                1e3 * mean.loss_seconds / k as f64,
            );
            window = (std::time::Instant::now(), state.iteration);
            mean = StepReport::default();
            in_mean = 0;
        }
        let out_of_time = params.max_seconds > 0.0 && start.elapsed().as_secs_f64() >= params.max_seconds;
        if done || out_of_time || last_save.elapsed().as_secs_f64() >= params.checkpoint_seconds {
            save(&state)?;
            last_save = std::time::Instant::now();
        }
        if out_of_time && !done {
            eprintln!(
                "stopping at the time limit, iteration {} (resume with --resume)",
                state.iteration
            );
            break;
        }
    }
    if reports.is_empty() {
        save(&state)?;
    }
    Ok((state, reports))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_halves_every_fifth() {
        assert_eq!(learning_rate(1e-3, 0, 100), 1e-3);
        assert_eq!(learning_rate(1e-3, 19, 100), 1e-3);
        assert_eq!(learning_rate(1e-3, 20, 100), 5e-4);
        assert_eq!(learning_rate(1e-3, 99, 100), 1e-3 / 16.0);
    }
}
