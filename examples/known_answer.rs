//! The known-answer benchmark of the geometry stage (issue 14; table in
//! docs/geometry-quality.md): each shared model deformed by seeded part-aware styles
//! (`geometry::known`), fit mode run from the model onto its deformed self, and the result
//! scored per vertex against the truth and the oracle affine, and by Chamfer against the ICP
//! global affine (`eval`).
//!     cargo run --release --example known_answer -- [tune|eval|all|MODEL...]
//! `tune` (the default) runs the tuning models (Fox, Duck, CesiumMan, KenneyCharacter), `eval`
//! the six evaluation models, never used for tuning. Fit settings come from
//! FitParams::default(), overridable through STYLENET_FIT_{PARTS,STEPS,ADAM,WIDTH,PARTW,STIFF,
//! SMOOTH,REG,LR,RETRIES}; STYLENET_KNOWN_SEEDS (default 2) seeds per in-family style; STYLENET_KNOWN_OUT=DIR
//! also writes DIR/<case>.{target,result}.glb for contact sheets. STYLENET_KNOWN_FULL=1 runs
//! the whole default `stylize` (texture stage and joint fine-tuning, which moves the part
//! affines too) instead of the geometric stage alone, and scores its geometry.

use std::path::PathBuf;
use stylenet::geometry::eval::{self, EvalParams};
use stylenet::geometry::fit::{self, FitParams};
use stylenet::geometry::known::{self, Style};

const TUNE: &[&str] = &[
    "Fox.glb",
    "Duck/Duck.gltf",
    "CesiumMan.glb",
    "KenneyCharacter/character.glb",
];
const EVAL: &[&str] = &[
    "CesiumMilkTruck.gltf",
    "ClearcoatWicker.glb",
    "GlassHurricaneCandleHolder.glb",
    "GlassVaseFlowers.glb",
    "KenneyAlien.glb",
    "KenneyTruckRed/vehicle-truck-red.glb",
];

fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
    std::env::var(format!("STYLENET_FIT_{name}")).ok()?.parse().ok()
}

fn short(path: &str) -> String {
    let file = path.rsplit('/').next().unwrap_or(path);
    file.split('.').next().unwrap_or(file).to_lowercase()
}

fn main() -> Result<(), String> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let models: Vec<&str> = match args.first().map(String::as_str) {
        None | Some("tune") => TUNE.to_vec(),
        Some("eval") => EVAL.to_vec(),
        Some("all") => TUNE.iter().chain(EVAL).copied().collect(),
        Some(_) => TUNE
            .iter()
            .chain(EVAL)
            .copied()
            .filter(|m| args.iter().any(|a| short(m) == a.to_lowercase()))
            .collect(),
    };
    let assets = std::env::var_os("STYLENET_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/assets/gltf"));
    let d = FitParams::default();
    let params = FitParams {
        parts: env("PARTS").unwrap_or(d.parts),
        steps: env("STEPS").unwrap_or(d.steps),
        adam_steps: env("ADAM").unwrap_or(d.adam_steps),
        weight_width: env("WIDTH").unwrap_or(d.weight_width),
        part_weight: env("PARTW").unwrap_or(d.part_weight),
        stiffness: env("STIFF").unwrap_or(d.stiffness),
        smoothness: env("SMOOTH").unwrap_or(d.smoothness),
        affine_regularization: env("REG").unwrap_or(d.affine_regularization),
        lr: env("LR").unwrap_or(d.lr),
        fold_retries: env("RETRIES").unwrap_or(d.fold_retries),
        ..d
    };
    let seeds: u64 = std::env::var("STYLENET_KNOWN_SEEDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let out_dir = std::env::var_os("STYLENET_KNOWN_OUT").map(PathBuf::from);
    if let Some(dir) = &out_dir {
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    }
    eprintln!("{params:?}");
    let gpu = stylenet::gpu::Gpu::new_blocking().map_err(|e| e.to_string())?;
    let full = std::env::var("STYLENET_KNOWN_FULL").as_deref() == Ok("1");
    let engine = if full {
        let w = stylenet::texture::StyleWeights::load_default().map_err(|e| e.to_string())?;
        let net = stylenet::texture::network::GpuStyleNet::upload(&gpu, &w).map_err(|e| e.to_string())?;
        let finetuner = stylenet::finetune::Finetuner::new(&gpu, w).map_err(|e| e.to_string())?;
        Some((net, finetuner))
    } else {
        None
    };
    println!("| case | yaw | recovered | oracle recovered | Chamfer ratio | ICP affine ratio | detail | affine detail | flipped | s |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut gated = Vec::new();
    for model in &models {
        let source = stylenet::io::load_path(&assets.join(model))
            .map_err(|e| e.to_string())?
            .mesh;
        let mut cases = Vec::new();
        for seed in 1..=seeds {
            cases.push((Style::Stretch, seed));
            cases.push((Style::StretchShiftTurn, seed));
        }
        cases.push((Style::Bend, 1));
        cases.push((Style::Twist, 1));
        for (style, seed) in cases {
            let case = known::deform(&source, style, seed).map_err(|e| e.to_string())?;
            let target = case.mesh(&source);
            let t0 = std::time::Instant::now();
            let (result, trace) = match &engine {
                None => fit::fit_warp_traced(&gpu, &source, &target, params).map_err(|e| e.to_string())?,
                Some((net, finetuner)) => {
                    let options = stylenet::pipeline::Options {
                        fit: params,
                        ..Default::default()
                    };
                    let style = stylenet::pipeline::plan_style(&source, "source", &target, "target");
                    let outcome = pollster::block_on(stylenet::pipeline::run(
                        &gpu,
                        Some(net),
                        Some(finetuner),
                        &source,
                        &target,
                        ["source", "target"],
                        style,
                        &options,
                        &mut |_| true,
                    ))
                    .map_err(|e| e.to_string())?;
                    let yaw = outcome
                        .geometry
                        .as_ref()
                        .map(|g| g.target_yaw_degrees.to_radians())
                        .unwrap_or(0.0);
                    (
                        outcome.mesh,
                        fit::FitTrace {
                            target_yaw: yaw,
                            ..Default::default()
                        },
                    )
                }
            };
            let secs = t0.elapsed().as_secs_f32();
            let s = known::score(&source, &case, &result.positions);
            let q = eval::evaluate(
                &source,
                &target,
                &result,
                EvalParams {
                    target_yaw: Some(trace.target_yaw),
                    ..Default::default()
                },
            )
            .map_err(|e| e.to_string())?;
            let flips = known::flipped_triangles(&source, &result.positions);
            let name = format!("{}-{}-{}", short(model), style.name(), seed);
            println!(
                "| {name} | {:.0} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {flips} | {secs:.1} |",
                trace.target_yaw.to_degrees().rem_euclid(360.0),
                s.recovered(),
                s.oracle_recovered(),
                q.ratio_result,
                q.ratio_affine,
                q.detail_change_result,
                q.detail_change_affine,
            );
            if matches!(style, Style::Stretch | Style::StretchShiftTurn) {
                gated.push((s, q, flips));
            }
            if let Some(dir) = &out_dir {
                for (what, mesh) in [("target", &target), ("result", &result)] {
                    let glb = stylenet::io::export_glb(mesh).map_err(|e| e.to_string())?;
                    std::fs::write(dir.join(format!("{name}.{what}.glb")), glb).map_err(|e| e.to_string())?;
                }
            }
        }
    }
    let n = gated.len().max(1) as f64;
    let mean =
        |f: &dyn Fn(&(known::Score, eval::QualityReport, usize)) -> f64| gated.iter().map(f).sum::<f64>() / n;
    println!();
    println!(
        "in-family cases: {}; mean recovered {:.3} (oracle affine {:.3}); beats the oracle on {}; Chamfer below the ICP affine's on {}; flipped triangles {}; mean detail {:.3} vs affine {:.3}",
        gated.len(),
        mean(&|g| g.0.recovered()),
        mean(&|g| g.0.oracle_recovered()),
        gated.iter().filter(|g| g.0.result < g.0.oracle).count(),
        gated.iter().filter(|g| g.1.ratio_result < g.1.ratio_affine).count(),
        gated.iter().map(|g| g.2).sum::<usize>(),
        mean(&|g| g.1.detail_change_result as f64),
        mean(&|g| g.1.detail_change_affine as f64),
    );
    Ok(())
}
