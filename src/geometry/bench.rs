//! Timings of the geometry kernels (skinning, warp, ellipsoid samples, Chamfer) and of the fit
//! mode's optimization step, for `stylenet bench`. Figures only; correctness is the tests'.
#![cfg(not(target_arch = "wasm32"))]

use crate::error::Error;
use crate::geometry::chamfer::{self, ChamferVariant, DEFAULT_EPS};
use crate::geometry::ellipsoid_surface::{self, unit_sphere_samples};
use crate::geometry::fit::{fit_warp_traced, FitParams};
use crate::geometry::skinning::{self, ellipsoid, LAMBDA};
use crate::geometry::warp;
use crate::gpu::{Gpu, GpuError};

/// Milliseconds, median of 5 runs after a warm-up (compile and first run, reported as its own
/// figure), each from recording to the queue going idle (so output and accumulator
/// allocation is included, as every caller pays it), for P = 2,048 and 8,192 points and K = 8
/// parts; Chamfer between two clouds of P points each. Then one fit step (every forward and
/// backward of the fit loss plus the Adam update and its readback) on the demo pair at 2,048
/// points, from the difference of a 0-step and a 5-step fit.
pub fn bench_geometry(gpu: &Gpu) -> Result<Vec<(String, f64)>, Error> {
    use std::time::Instant;

    fn wait(gpu: &Gpu) -> Result<(), GpuError> {
        gpu.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: None,
            })
            .map_err(|e| GpuError::Failed(e.to_string()))?;
        Ok(())
    }

    fn time(
        gpu: &Gpu,
        runs: usize,
        f: &mut dyn FnMut(&mut wgpu::CommandEncoder) -> Result<(), GpuError>,
    ) -> Result<f64, GpuError> {
        let mut v = Vec::new();
        for _ in 0..runs {
            let start = Instant::now();
            let mut encoder = gpu.encoder();
            f(&mut encoder)?;
            gpu.submit(encoder);
            wait(gpu)?;
            v.push(start.elapsed().as_secs_f64() * 1e3);
        }
        v.sort_by(|a, b| a.total_cmp(b));
        Ok(v[v.len() / 2])
    }

    const K: u32 = 8;
    let mut figures = Vec::new();
    // A deterministic cloud and ellipsoids spread over it.
    let cloud = |n: u32, phase: f32| -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                let t = i as f32 * 0.618_034 + phase;
                [
                    0.5 * (t * 1.3).sin(),
                    0.5 * (t * 0.7).cos(),
                    0.5 * (t * 2.1).sin(),
                ]
            })
            .collect()
    };
    let ellipsoids: Vec<f32> = (0..K)
        .flat_map(|k| {
            let t = k as f32;
            ellipsoid(
                [0.3 * t.sin(), 0.3 * t.cos(), 0.1 * t - 0.35],
                [1.0, 0.1 * t, 0.0, 0.2],
                [-1.5, -1.2, -1.0],
            )
        })
        .collect();
    let affines = warp::identity_affines(K as usize);
    let e = gpu.storage("bench ellipsoids", &ellipsoids)?;
    let a = gpu.storage("bench affines", &affines)?;
    let d_e = gpu.storage_zeroed("bench d_ellipsoids", K as u64 * 40)?;
    let d_a = gpu.storage_zeroed("bench d_affines", K as u64 * 48)?;

    let mut first = true;
    for n in [2048u32, 8192] {
        let p = gpu.storage("bench points", &cloud(n, 0.0))?;
        let q = gpu.storage("bench target", &cloud(n, 0.37))?;
        let normals = gpu.storage("bench normals", &vec![[0.0f32, 1.0, 0.0]; n as usize])?;
        let d_p = gpu.storage_zeroed("bench d_points", n as u64 * 12)?;
        let d_q = gpu.storage_zeroed("bench d_target", n as u64 * 12)?;
        let d_w = gpu.storage_zeroed("bench d_weights", (n * K) as u64 * 4)?;
        let mut encoder = gpu.encoder();
        let skin = skinning::skinning_forward(gpu, &mut encoder, &p, n, &e, K, LAMBDA)?;
        let q_skin = skinning::skinning_forward(gpu, &mut encoder, &q, n, &e, K, LAMBDA)?;
        let warped = warp::warp_forward(gpu, &mut encoder, &p, &normals, &skin.weights, &a, n, K)?;
        gpu.submit(encoder);
        wait(gpu)?;
        let chamfer_part = |encoder: &mut wgpu::CommandEncoder| {
            chamfer::chamfer_forward(
                gpu,
                encoder,
                &warped.points,
                Some(&skin.labels),
                n,
                &q,
                Some(&q_skin.labels),
                n,
                K,
                DEFAULT_EPS,
            )
        };
        let matches = {
            let mut encoder = gpu.encoder();
            let m = chamfer_part(&mut encoder)?;
            gpu.submit(encoder);
            m
        };
        let per_part = n / K;
        let sphere = gpu.storage("bench sphere", &unit_sphere_samples(per_part))?;
        if first {
            // The runs above compiled most pipelines; the backward ones compile here.
            let start = Instant::now();
            let mut encoder = gpu.encoder();
            skinning::skinning_backward(gpu, &mut encoder, &p, &e, &skin, &d_w, &d_e)?;
            warp::warp_backward(gpu, &mut encoder, &p, &skin.weights, &a, &d_p, n, K, &d_w, &d_a)?;
            chamfer::chamfer_backward(gpu, &mut encoder, &warped.points, &q, &matches, 1.0, &d_p, &d_q)?;
            let xi =
                ellipsoid_surface::ellipsoid_surface_forward(gpu, &mut encoder, &e, K, &sphere, per_part)?;
            ellipsoid_surface::ellipsoid_surface_backward(
                gpu,
                &mut encoder,
                &e,
                K,
                &sphere,
                per_part,
                &xi.points,
                &d_e,
            )?;
            gpu.submit(encoder);
            wait(gpu)?;
            figures.push((
                "geometry backward warm-up (compile + first run) ms".to_string(),
                start.elapsed().as_secs_f64() * 1e3,
            ));
            first = false;
        }
        let label = format!("P={n} K={K}");
        let mut add = |name: &str, ms: f64| figures.push((format!("{name} {label} ms"), ms));
        add(
            "skinning_forward",
            time(gpu, 5, &mut |enc| {
                skinning::skinning_forward(gpu, enc, &p, n, &e, K, LAMBDA).map(|_| ())
            })?,
        );
        add(
            "skinning_backward",
            time(gpu, 5, &mut |enc| {
                skinning::skinning_backward(gpu, enc, &p, &e, &skin, &d_w, &d_e)
            })?,
        );
        add(
            "warp_forward",
            time(gpu, 5, &mut |enc| {
                warp::warp_forward(gpu, enc, &p, &normals, &skin.weights, &a, n, K).map(|_| ())
            })?,
        );
        add(
            "warp_backward",
            time(gpu, 5, &mut |enc| {
                warp::warp_backward(gpu, enc, &p, &skin.weights, &a, &d_p, n, K, &d_w, &d_a)
            })?,
        );
        for variant in [ChamferVariant::Tiled, ChamferVariant::Subgroup] {
            if !variant.available(gpu) {
                continue;
            }
            add(
                &format!("chamfer_forward {variant:?} (per part, NA=NB={n})"),
                time(gpu, 5, &mut |enc| {
                    chamfer::chamfer_forward_with(
                        gpu,
                        enc,
                        &warped.points,
                        Some(&skin.labels),
                        n,
                        &q,
                        Some(&q_skin.labels),
                        n,
                        K,
                        DEFAULT_EPS,
                        variant,
                    )
                    .map(|_| ())
                })?,
            );
        }
        add(
            &format!("chamfer_backward (per part, NA=NB={n})"),
            time(gpu, 5, &mut |enc| {
                chamfer::chamfer_backward(gpu, enc, &warped.points, &q, &matches, 1.0, &d_p, &d_q)
            })?,
        );
        add(
            "ellipsoid_surface forward+backward",
            time(gpu, 5, &mut |enc| {
                let xi = ellipsoid_surface::ellipsoid_surface_forward(gpu, enc, &e, K, &sphere, per_part)?;
                ellipsoid_surface::ellipsoid_surface_backward(
                    gpu, enc, &e, K, &sphere, per_part, &xi.points, &d_e,
                )
            })?,
        );
    }

    let (source, target) = crate::demo::demo_pair();
    let fit_ms = |steps: u32, adam_steps: u32| -> Result<f64, Error> {
        let start = Instant::now();
        fit_warp_traced(
            gpu,
            &source,
            &target,
            FitParams {
                steps,
                adam_steps,
                ..FitParams::default()
            },
        )?;
        Ok(start.elapsed().as_secs_f64() * 1e3)
    };
    let setup = fit_ms(0, 0)?;
    let solved = fit_ms(FitParams::default().steps, 0)?;
    let five = fit_ms(0, 5)?;
    figures.push((
        "fit_warp setup (sampling, EM, matching, final warp) demo pair P=2048 K=8 ms".to_string(),
        setup,
    ));
    figures.push((
        "fit_warp direct solve (default iterations, CPU) demo pair P=2048 K=8 ms".to_string(),
        solved - setup,
    ));
    figures.push((
        "fit_warp one Adam step (GPU loss) demo pair P=2048 K=8 ms".to_string(),
        (five - setup) / 5.0,
    ));
    gpu.take_errors()?;
    Ok(figures)
}

/// Timings of the geometry network (`network`, `network_init`), milliseconds: the forward of
/// the built-in network on one pair with the encoder on all P points and on the
/// `ENCODER_POINTS` subset network mode uses, the full backward, and network mode on the demo
/// pair (sampling, alignment, the (Q, Q) prediction and the first loss: "setup"; then one
/// and 20 head-optimization steps, each a head forward, every loss term and gradient of the
/// fit loss at P points, the head backward, readbacks and Adam), for P = 2,048 and 8,192.
/// Forward and backward figures are medians of 5 after a warm-up run.
pub fn bench_network(gpu: &Gpu) -> Result<Vec<(String, f64)>, Error> {
    use crate::geometry::network::{self, GpuWeights, NetworkConfig, ENCODER_POINTS};
    use crate::geometry::network_init::{network_warp_async, HEAD_LR};
    use crate::geometry::train::{train_step, TrainParams, TrainState};
    use std::time::Instant;

    let net = network::trained().map_err(GpuError::Failed)?;
    let mut figures = Vec::new();
    let median = |f: &mut dyn FnMut() -> Result<(), Error>| -> Result<f64, Error> {
        f()?;
        let mut v = Vec::new();
        for _ in 0..5 {
            let start = Instant::now();
            f()?;
            v.push(start.elapsed().as_secs_f64() * 1e3);
        }
        v.sort_by(|a, b| a.total_cmp(b));
        Ok(v[2])
    };
    let cloud = |n: usize, phase: f32| -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                let t = i as f32 * 0.618_034 + phase;
                [
                    0.5 * (t * 1.3).sin(),
                    0.5 * (t * 0.7).cos(),
                    0.5 * (t * 2.1).sin(),
                ]
            })
            .collect()
    };
    // PointNet (the committed weights) and PVCNN (untrained: the cost does not depend on the
    // values) at R = 4, 8 and 16. R = 16 not at 8,192 points (its conv3d costs 8x R = 8's).
    let pvcnn = |r: u32| {
        network::GeometryNetwork::new(
            NetworkConfig {
                voxel: r,
                ..NetworkConfig::pvcnn()
            },
            1,
        )
    };
    let encoders = [
        ("", net.clone(), vec![ENCODER_POINTS, 2048, 8192]),
        ("PVCNN R=4 ", pvcnn(4)?, vec![ENCODER_POINTS, 2048, 8192]),
        ("PVCNN R=8 ", pvcnn(8)?, vec![ENCODER_POINTS, 2048, 8192]),
        ("PVCNN R=16 ", pvcnn(16)?, vec![ENCODER_POINTS, 2048]),
    ];
    for (kind, net, sizes) in &encoders {
        let weights = GpuWeights::upload(gpu, net)?;
        for &n in sizes {
            let (p, q) = (cloud(n, 0.0), cloud(n, 0.37));
            let d_out = gpu.storage("bench d_out", &vec![1e-3f32; net.config.outputs()])?;
            // The voxel index (built on the CPU) is part of what a forward costs.
            let forward = median(&mut || {
                let clouds = network::upload_clouds(
                    gpu,
                    &net.config,
                    "bench clouds",
                    &network::pack_pairs(&[(&p, &q)])?,
                    n,
                )?;
                let mut enc = gpu.encoder();
                let (_, head) = network::network_forward(gpu, &mut enc, &weights, &clouds, 1, n)?;
                gpu.submit(enc);
                pollster::block_on(gpu.read::<f32>(&head.out))?;
                Ok(())
            })?;
            figures.push((
                format!("{kind}network forward (encoder on {n} points per cloud) + readback ms"),
                forward,
            ));
            let backward = median(&mut || {
                let clouds = network::upload_clouds(
                    gpu,
                    &net.config,
                    "bench clouds",
                    &network::pack_pairs(&[(&p, &q)])?,
                    n,
                )?;
                let grads = GpuWeights::zeroed_like(gpu, net.config)?;
                let mut enc = gpu.encoder();
                let (e, h) = network::network_forward(gpu, &mut enc, &weights, &clouds, 1, n)?;
                network::network_backward(gpu, &mut enc, &weights, &clouds, &e, &h, &d_out, &grads, false)?;
                gpu.submit(enc);
                pollster::block_on(grads.read_flat(gpu))?;
                Ok(())
            })?;
            figures.push((
                format!(
                    "{kind}network forward + full backward (encoder on {n} points) + gradient readback ms"
                ),
                backward,
            ));
        }
    }
    // One training iteration as `stylenet train-geometry` runs it (batch 8, 512 loss samples,
    // 256 encoder samples): median of 3 after one warm-up, with its network and loss shares.
    let with_voxel = |voxel| NetworkConfig {
        voxel,
        ..NetworkConfig::default()
    };
    for config in [with_voxel(0), with_voxel(4), with_voxel(8)] {
        let params = TrainParams {
            config,
            ..TrainParams::default()
        };
        let mut state = TrainState::new(&params)?;
        train_step(gpu, &mut state, &params)?;
        let mut runs = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            let r = train_step(gpu, &mut state, &params)?;
            runs.push((
                t.elapsed().as_secs_f64() * 1e3,
                r.network_seconds * 1e3,
                r.loss_seconds * 1e3,
            ));
        }
        runs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (total, net_ms, loss_ms) = runs[1];
        let kind = match config.voxel {
            0 => "PointNet".to_string(),
            r => format!("PVCNN R={r}"),
        };
        let label = format!(
            "{kind} training iteration (batch {}, {} points, encoder on {})",
            params.batch, params.points, params.encoder_points
        );
        figures.push((format!("{label} ms"), total));
        figures.push((format!("{label}: network forward + backward + Adam ms"), net_ms));
        figures.push((format!("{label}: loss terms ms"), loss_ms));
    }
    let (source, target) = crate::demo::demo_pair();
    // The 20K-face source: the demo creature with 16 x 16 grids per box face (21,504
    // triangles), against the regular demo target.
    let (big, _) = crate::demo::demo_pair_at(16);
    let runs = [(&source, 2048u32), (&source, 8192), (&big, 2048)];
    for (source, points) in runs {
        let source: &crate::mesh::Mesh = source;
        // Steps are timed between calls of the progress callback (each interval: the head
        // backward, readbacks, Adam, then the next head forward and every loss term with its
        // gradient), so the CPU setup (sampling, yaw search, symmetry planes) stays out.
        let mut stamps = Vec::new();
        let start = Instant::now();
        pollster::block_on(network_warp_async(
            gpu,
            source,
            &target,
            &net,
            FitParams {
                steps: 21,
                points,
                ..FitParams::default()
            },
            HEAD_LR,
            crate::geometry::network_init::Anchor::Mean,
            &mut |_, _| {
                stamps.push(start.elapsed().as_secs_f64() * 1e3);
                true
            },
        ))?;
        let mut steps: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
        let twenty = stamps[20] - stamps[0];
        steps.sort_by(|a, b| a.total_cmp(b));
        let label = format!(
            "demo pair ({} source triangles) P={points}",
            source.triangle_count()
        );
        let end_ms = start.elapsed().as_secs_f64() * 1e3;
        figures.push((
            format!(
                "network mode after the last step: final forward + loss + warp of the full mesh {label} ms"
            ),
            end_ms - stamps[stamps.len() - 1],
        ));
        figures.push((format!("network mode setup + first loss {label} ms"), stamps[0]));
        figures.push((
            format!("network mode one optimization step (median of 20) {label} ms"),
            steps[steps.len() / 2],
        ));
        figures.push((format!("network mode 20 optimization steps {label} ms"), twenty));
    }
    // Fit mode (the default of `stylize`) on the 20K-face source, P = 2,048: setup (EM fits,
    // yaw search, symmetry planes, the global affine) with the first solver iteration, the
    // rest of the solve, and what follows it (the warp of the full-resolution mesh and its
    // readback).
    let label = format!("demo pair ({} source triangles) P=2048", big.triangle_count());
    let mut stamps = Vec::new();
    let start = Instant::now();
    pollster::block_on(crate::geometry::fit::fit_warp_async(
        gpu,
        &big,
        &target,
        FitParams::default(),
        &mut |_, _| {
            stamps.push(start.elapsed().as_secs_f64() * 1e3);
            true
        },
    ))?;
    let end_ms = start.elapsed().as_secs_f64() * 1e3;
    let first = stamps.first().copied().unwrap_or(end_ms);
    let last = stamps.last().copied().unwrap_or(end_ms);
    figures.push((
        format!("fit mode setup + first solver iteration {label} ms"),
        first,
    ));
    figures.push((
        format!(
            "fit mode rest of the solve ({} progress steps) {label} ms",
            stamps.len()
        ),
        last - first,
    ));
    figures.push((
        format!("fit mode after the solve (warp of the full mesh) {label} ms"),
        end_ms - last,
    ));
    // The warp alone (skinning + LBS of every vertex, normals, readback), median of 5.
    let norm = crate::geometry::fit::Normalization::of(&big)?;
    let ellipsoids: Vec<f32> = (0..8)
        .flat_map(|i| {
            let x = i as f32 / 7.0 - 0.5;
            [x, 0.1 * x, -0.2 * x, 1.0, 0.0, 0.0, 0.0, -2.1, -2.0, -1.9]
        })
        .collect();
    let affines: Vec<f32> = (0..8)
        .flat_map(|i| {
            [
                1.0,
                0.0,
                0.0,
                0.01 * i as f32,
                0.0,
                1.1,
                0.0,
                0.0,
                0.0,
                0.0,
                0.9,
                0.0,
            ]
        })
        .collect();
    let warp_ms = median(&mut || {
        pollster::block_on(crate::geometry::fit::warp_mesh(
            gpu,
            &big,
            &norm,
            &ellipsoids,
            &affines,
        ))?;
        Ok(())
    })?;
    figures.push((
        format!(
            "warp of the full mesh alone ({} vertices, {} triangles), median of 5 ms",
            big.vertex_count(),
            big.triangle_count()
        ),
        warp_ms,
    ));
    gpu.take_errors()?;
    Ok(figures)
}
