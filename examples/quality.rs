//! The quality table of docs/geometry-quality.md: fit mode against the global-affine baseline
//! on the demo pair and ordered pairs of the shared models.
//!     cargo run --release --example quality -- OUT_DIR [PAIR_NAME...]
//! Writes OUT_DIR/<pair>.result.glb and .affine.glb, prints one line per pair and a Markdown
//! table. Fit settings come from FitParams::default(), overridable for experiments through
//! STYLENET_FIT_{PARTS,STEPS,POINTS,LR,ELR,REG,INIT(global|best),ALPHA}.
//! STYLENET_GEOMETRY_INIT=network runs network mode instead (the committed geometry network,
//! then STEPS head-optimization steps at STYLENET_NETWORK_LR, default `HEAD_LR`, stiffness
//! REG towards the parts' mean, or towards the global affine with STYLENET_NETWORK_ANCHOR=global);
//! its columns are then the network's. STYLENET_NETWORK_WEIGHTS=PATH takes the network from
//! that weights file instead of the committed one (e.g. target/geometry-pvcnn-v1.safetensors,
//! which the train-geometry command in docs/geometry-network.md writes).

use std::path::{Path, PathBuf};
use stylenet::geometry::eval::{self, EvalParams};
use stylenet::geometry::fit::{self, FitInit, FitParams};
use stylenet::io;

fn load(path: &Path) -> Result<stylenet::Mesh, String> {
    io::load_path(path).map(|m| m.mesh).map_err(|e| e.to_string())
}

fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
    std::env::var(format!("STYLENET_FIT_{name}")).ok()?.parse().ok()
}

/// (name, source, target), paths under the shared assets folder.
const PAIRS: &[(&str, &str, &str)] = &[
    ("fox-to-cesiumman", "Fox.glb", "CesiumMan.glb"),
    (
        "kenneycharacter-to-kenneyalien",
        "KenneyCharacter/character.glb",
        "KenneyAlien.glb",
    ),
    ("kenneyalien-to-cesiumman", "KenneyAlien.glb", "CesiumMan.glb"),
    ("duck-to-fox", "Duck/Duck.gltf", "Fox.glb"),
    (
        "milktruck-to-kenneytruck",
        "CesiumMilkTruck.gltf",
        "KenneyTruckRed/vehicle-truck-red.glb",
    ),
    (
        "kenneytruck-to-milktruck",
        "KenneyTruckRed/vehicle-truck-red.glb",
        "CesiumMilkTruck.gltf",
    ),
    (
        "vase-to-candleholder",
        "GlassVaseFlowers.glb",
        "GlassHurricaneCandleHolder.glb",
    ),
    (
        "candleholder-to-wicker",
        "GlassHurricaneCandleHolder.glb",
        "ClearcoatWicker.glb",
    ),
];

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(args.first().ok_or("usage: quality OUT_DIR [PAIR...]")?);
    std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
    let wanted = &args[1..];
    let assets = std::env::var_os("STYLENET_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/assets/gltf"));
    let d = FitParams::default();
    let params = FitParams {
        parts: env("PARTS").unwrap_or(d.parts),
        steps: env("STEPS").unwrap_or(d.steps),
        points: env("POINTS").unwrap_or(d.points),
        lr: env("LR").unwrap_or(d.lr),
        ellipsoid_lr: env("ELR").unwrap_or(d.ellipsoid_lr),
        affine_regularization: env("REG").unwrap_or(d.affine_regularization),
        symmetry_weight: env("ALPHA").unwrap_or(d.symmetry_weight),
        init: match std::env::var("STYLENET_FIT_INIT").as_deref() {
            Ok("global") => FitInit::Global,
            Ok("best") => FitInit::Best,
            _ => d.init,
        },
        carried_em: env::<u32>("CARRIED").map(|v| v != 0).unwrap_or(d.carried_em),
        keep_best: env::<u32>("KEEP").map(|v| v != 0).unwrap_or(d.keep_best),
        adam_steps: env("ADAM").unwrap_or(d.adam_steps),
        weight_width: env("WIDTH").unwrap_or(d.weight_width),
        part_weight: env("PARTW").unwrap_or(d.part_weight),
        stiffness: env("STIFF").unwrap_or(d.stiffness),
        fold_retries: env("RETRIES").unwrap_or(d.fold_retries),
        smoothness: env("SMOOTH").unwrap_or(d.smoothness),
        ..d
    };
    eprintln!("{params:?}");
    let gpu = stylenet::gpu::Gpu::new_blocking().map_err(|e| e.to_string())?;
    let mut jobs: Vec<(String, stylenet::Mesh, stylenet::Mesh)> = Vec::new();
    if wanted.is_empty() || wanted.iter().any(|w| w == "demo") {
        let (s, t) = stylenet::demo::demo_pair();
        jobs.push(("demo".into(), s, t));
    }
    for (name, s, t) in PAIRS {
        if wanted.is_empty() || wanted.iter().any(|w| w == name) {
            jobs.push((name.to_string(), load(&assets.join(s))?, load(&assets.join(t))?));
        }
    }
    let mut rows = Vec::new();
    let mut gains = Vec::new();
    for (name, source, target) in &jobs {
        let t0 = std::time::Instant::now();
        let (result, trace) = if std::env::var("STYLENET_GEOMETRY_INIT").as_deref() == Ok("network") {
            let net = match std::env::var_os("STYLENET_NETWORK_WEIGHTS") {
                Some(path) => {
                    let bytes =
                        std::fs::read(&path).map_err(|e| format!("{}: {e}", path.to_string_lossy()))?;
                    stylenet::geometry::network::GeometryNetwork::from_safetensors(&bytes)?.0
                }
                None => stylenet::geometry::network::trained()?,
            };
            let lr = std::env::var("STYLENET_NETWORK_LR")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(stylenet::geometry::network_init::HEAD_LR);
            pollster::block_on(stylenet::geometry::network_init::network_warp_async(
                &gpu,
                source,
                target,
                &net,
                params,
                lr,
                if std::env::var("STYLENET_NETWORK_ANCHOR").as_deref() == Ok("global") {
                    stylenet::geometry::network_init::Anchor::GlobalAffine
                } else {
                    stylenet::geometry::network_init::Anchor::Mean
                },
                &mut |_, _| true,
            ))
            .map_err(|e| e.to_string())?
        } else {
            fit::fit_warp_traced(&gpu, source, target, params).map_err(|e| e.to_string())?
        };
        let fit_s = t0.elapsed().as_secs_f32();
        let q = eval::evaluate(
            source,
            target,
            &result,
            EvalParams {
                target_yaw: Some(trace.target_yaw),
                ..Default::default()
            },
        )
        .map_err(|e| e.to_string())?;
        let affine = eval::affine_baseline_mesh(source, &q.affine).map_err(|e| e.to_string())?;
        let norm = fit::Normalization::of(source).map_err(|e| e.to_string())?;
        let parts = fit::part_colored(&result, &norm, &trace.ellipsoids).map_err(|e| e.to_string())?;
        let flips = stylenet::geometry::known::flipped_triangles(source, &result.positions);
        for (suffix, mesh) in [
            ("source", source),
            ("target", target),
            ("result", &result),
            ("affine", &affine),
            ("parts", &parts),
        ] {
            let glb = io::export_glb(mesh)?;
            std::fs::write(out.join(format!("{name}.{suffix}.glb")), glb).map_err(|e| e.to_string())?;
        }
        let gain = 1.0 - q.ratio_result / q.ratio_affine;
        gains.push(gain);
        let line = format!(
            "| {name} | {:.0} | {:.3} | {:.3} | {:.1}% | {:.3} | {:.3} | {:.3} | {flips} | {} |",
            q.target_yaw_degrees,
            q.ratio_result,
            q.ratio_affine,
            100.0 * gain,
            q.detail_change_result,
            q.detail_change_affine,
            eval::detail_allowance(q.detail_change_affine),
            if q.passes_bar { "yes" } else { "no" }
        );
        eprintln!(
            "{line}  chamfer src {:.4} res {:.4} aff {:.4}; loss {:.4} -> {:.4}; matched_init {}; {fit_s:.1}s",
            q.chamfer_source,
            q.chamfer_result,
            q.chamfer_affine,
            trace.losses.first().copied().unwrap_or(f32::NAN),
            trace.losses.last().copied().unwrap_or(f32::NAN),
            trace.matched_init
        );
        rows.push(line);
    }
    println!("| pair | target yaw (deg) | fit ratio | affine ratio | gain over affine | fit detail (rad) | affine detail (rad) | allowance (rad) | flipped | bar |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    let n = gains.len().max(1) as f32;
    println!();
    println!(
        "mean gain over the ICP affine {:.1}% (min {:.1}%) over {} pairs",
        100.0 * gains.iter().sum::<f32>() / n,
        100.0 * gains.iter().copied().fold(f32::INFINITY, f32::min),
        gains.len()
    );
    Ok(())
}
