//! The command line as users and scripts call it: outputs, `--json`, exit statuses.

mod common;

use std::process::Command;

fn stylenet(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .args(args)
        .output()
        .expect("runs")
}

#[test]
fn demo_convert_and_inspect_write_valid_files_and_json() {
    let dir = common::out_dir("cli");
    let (src, tgt) = (dir.join("demo.glb"), dir.join("demo-target.glb"));
    let out = stylenet(&[
        "--json",
        "demo",
        "-o",
        src.to_str().unwrap(),
        "--target-output",
        tgt.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    assert_eq!(report["exit_code"], 0);
    assert_eq!(report["triangles"], 3024);
    // The demo runs the geometric stage (its loss falls), then the texture stage.
    let losses = report["stylized"]["geometry"]["losses"]
        .as_array()
        .expect("losses");
    assert!(losses.len() > 10);
    assert!(losses.last().unwrap().as_f64() < losses[0].as_f64());
    assert_eq!(
        report["stylized"]["texture"]["images"].as_array().map(Vec::len),
        Some(1)
    );
    // Then joint fine-tuning (the demo's light preset: 10 steps over 4 views of 128^2): the
    // perceptual loss of the returned texture is below the feed-forward one's.
    let f = &report["stylized"]["finetune"];
    let losses: Vec<f64> = f["losses"]
        .as_array()
        .expect("fine-tuning losses")
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(
        (f["views"].as_u64(), f["view_size"].as_u64()),
        (Some(4), Some(128))
    );
    // At most 10 steps; the early stop waits at least 2 x patience (6) of them.
    assert!((7..=11).contains(&losses.len()), "fine-tuning: {losses:?}");
    let best = losses[f["best_step"].as_u64().unwrap() as usize];
    assert!(best < 0.95 * losses[0], "fine-tuning: {losses:?}");
    // Its geometry path ran too (fit mode): the fit loss is part of every step's total.
    let fit: Vec<f64> = f["geometry_losses"]
        .as_array()
        .expect("the geometry path's fit losses")
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        fit.len() == losses.len() && fit.iter().all(|v| *v > 0.0 && v.is_finite()),
        "{fit:?}"
    );
    assert_eq!(
        f["geometry_render_grads"].as_array().map(Vec::len),
        Some(losses.len() - 1)
    );

    let converted = dir.join("converted.glb");
    let out = stylenet(&["convert", tgt.to_str().unwrap(), converted.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let out = stylenet(&["--json", "inspect", converted.to_str().unwrap()]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["models"][0]["triangles"], 3456);
    assert_eq!(report["models"][0]["textures"][0]["width"], 256);
    common::validate_with_khronos(&[src, tgt, converted]).unwrap();
}

#[test]
fn stylize_geometry_only_in_fit_mode() {
    let dir = common::out_dir("cli-stylize");
    let (src, tgt, out_path) = (dir.join("s.glb"), dir.join("t.glb"), dir.join("out.glb"));
    assert!(stylenet(&[
        "demo",
        "--unstyled",
        "-o",
        src.to_str().unwrap(),
        "--target-output",
        tgt.to_str().unwrap()
    ])
    .status
    .success());
    let out = stylenet(&[
        "--json",
        "stylize",
        src.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
        "--no-texture",
        "--steps",
        "30",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let losses = report["geometry"]["losses"].as_array().unwrap();
    assert_eq!(losses.len(), 31);
    assert_eq!(report["texture"], "skipped (--no-texture)");
    let (first, last) = (losses[0].as_f64().unwrap(), losses[30].as_f64().unwrap());
    assert!(last < first, "loss {first} -> {last}");
    common::validate_with_khronos(&[out_path.clone()]).unwrap();
    // The texture is the source's, bit for bit.
    let (before, after) = (load(&src), load(&out_path));
    assert_eq!(before.images, after.images);
    // --no-geometry with --no-texture: nothing to do, a usage error.
    let out = stylenet(&[
        "stylize",
        "a.glb",
        "b.glb",
        "-o",
        "c.glb",
        "--no-geometry",
        "--no-texture",
    ]);
    assert_eq!(out.status.code(), Some(2));
    // A geometry strength outside 0..=1.5: a usage error.
    let out = stylenet(&[
        "stylize",
        src.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "-o",
        dir.join("strong.glb").to_str().unwrap(),
        "--no-texture",
        "--geometry-strength",
        "2",
    ]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("--geometry-strength 2"));
}

fn load(path: &std::path::Path) -> stylenet::Mesh {
    stylenet::io::load_path(path).unwrap().mesh
}

fn weights_present() -> bool {
    let weights =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/style_transform.safetensors");
    if !weights.exists() {
        assert!(
            !common::in_ci(),
            "weights missing: run tools/weights.sh (required in CI)"
        );
        eprintln!("SKIPPED: weights missing (run tools/weights.sh)");
        return false;
    }
    true
}

/// A successful run prints no `error:` line: those are ours, for failures only (a platform
/// library printing one, as libwayland does without XDG_RUNTIME_DIR, reads as a failure).
fn assert_no_error_lines(stderr: &[u8]) {
    let stderr = String::from_utf8_lossy(stderr);
    assert!(
        !stderr.lines().any(|l| l.trim_start().starts_with("error:")),
        "{stderr}"
    );
}

/// Mean of channel `k` over an RGBA8 image.
fn mean(rgba: &[u8], k: usize) -> f64 {
    rgba.chunks_exact(4).map(|p| p[k] as f64).sum::<f64>() / (rgba.len() / 4) as f64
}

#[test]
fn stylize_restyles_the_texture_after_the_target_and_says_what_it_skips() {
    if !weights_present() {
        return;
    }
    let dir = common::out_dir("cli-stylize-texture-stage");
    let (src, tgt, out_path) = (dir.join("s.glb"), dir.join("t.glb"), dir.join("out.glb"));
    assert!(stylenet(&[
        "demo",
        "--unstyled",
        "-o",
        src.to_str().unwrap(),
        "--target-output",
        tgt.to_str().unwrap()
    ])
    .status
    .success());
    // Texture only: the shape is kept exactly, the ochre coat turns toward the blue stripes.
    let out = stylenet(&[
        "--json",
        "stylize",
        src.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
        "--no-geometry",
        "--no-finetune",
        "--size",
        "128",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["geometry"], "skipped (--no-geometry)");
    assert_eq!(report["finetune"], "skipped (--no-finetune)");
    assert_eq!(report["texture"]["images"][0]["palette"], false);
    let covered = report["texture"]["style"]["covered"].as_f64().unwrap();
    assert!(covered > 0.5 && covered <= 1.0, "covered {covered}");
    common::validate_with_khronos(&[out_path.clone()]).unwrap();
    let (before, after) = (load(&src), load(&out_path));
    assert_eq!(before.positions, after.positions);
    assert_eq!(before.uvs, after.uvs);
    let (b, a) = (&before.images[0], &after.images[0]);
    assert_eq!((a.width, a.height), (b.width, b.height));
    assert!(
        mean(&a.rgba, 2) - mean(&a.rgba, 0) > mean(&b.rgba, 2) - mean(&b.rgba, 0) + 20.0,
        "blue-red balance did not move toward the target"
    );

    // A palette source (Kenney) is restyled with a warning that says why no pattern can show;
    // a target without a texture keeps the source's, with a warning, and still succeeds.
    let Some(assets) = common::assets() else { return };
    let kenney = assets.join("KenneyCharacter/character.glb");
    let out = stylenet(&[
        "--json",
        "stylize",
        kenney.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
        "--no-geometry",
        "--no-finetune",
        "--size",
        "64",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("is a colour palette"), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["texture"]["images"][0]["palette"], true);

    let alien = assets.join("KenneyAlien.glb");
    let out = stylenet(&[
        "--json",
        "stylize",
        src.to_str().unwrap(),
        alien.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
        "--no-geometry",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("has no base-colour texture to take a style from"),
        "{stderr}"
    );
    assert_eq!(load(&out_path).images, before.images);

    // Missing weights: exit 1, naming the file and the command that makes it, nothing written.
    let missing = dir.join("missing.glb");
    let out = Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .env("STYLENET_WEIGHTS", dir.join("no-weights-here"))
        .args([
            "stylize",
            src.to_str().unwrap(),
            tgt.to_str().unwrap(),
            "-o",
            missing.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("style_predict.safetensors") && stderr.contains("tools/weights.sh"),
        "{stderr}"
    );
    assert!(!missing.exists());
}

#[test]
fn stylize_geometry_in_network_mode() {
    let dir = common::out_dir("cli-stylize-network");
    let (src, tgt, out_path) = (dir.join("s.glb"), dir.join("t.glb"), dir.join("out.glb"));
    assert!(stylenet(&[
        "demo",
        "--unstyled",
        "-o",
        src.to_str().unwrap(),
        "--target-output",
        tgt.to_str().unwrap()
    ])
    .status
    .success());
    let out = stylenet(&[
        "--json",
        "stylize",
        src.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
        "--no-texture",
        "--geometry-init",
        "network",
        "--steps",
        "10",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["geometry"]["mode"], "network");
    assert_eq!(report["geometry"]["losses"].as_array().unwrap().len(), 11);
    common::validate_with_khronos(&[out_path]).unwrap();
}

#[test]
fn train_geometry_writes_weights_and_resumes_from_its_checkpoint() {
    let dir = common::out_dir("cli-train");
    let (ck, w) = (dir.join("ck.safetensors"), dir.join("w.safetensors"));
    let run = |iterations: &str| {
        stylenet(&[
            "--json",
            "train-geometry",
            "--iterations",
            iterations,
            "--batch",
            "1",
            "--points",
            "128",
            "--encoder-points",
            "64",
            "--checkpoint",
            ck.to_str().unwrap(),
            "--output",
            w.to_str().unwrap(),
            "--resume",
        ])
    };
    let out = run("2");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["iteration"], 2);
    assert!(ck.exists() && w.exists());
    let out = run("3");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("resumed from"));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["iteration"], 3);
    assert_eq!(report["iterations_run"], 1);
    // --resume without --checkpoint is refused.
    let out = stylenet(&["train-geometry", "--iterations", "1", "--resume"]);
    assert_eq!(out.status.code(), Some(1));
}

#[test]
fn train_geometry_trains_a_pvcnn_encoder_and_records_its_kind() {
    let dir = common::out_dir("cli-train-pvcnn");
    let (ck, w) = (dir.join("ck.safetensors"), dir.join("w.safetensors"));
    let _ = std::fs::remove_file(&ck);
    let run = |encoder: &[&str]| {
        let mut args = vec![
            "--json",
            "train-geometry",
            "--iterations",
            "1",
            "--batch",
            "1",
            "--points",
            "128",
            "--encoder-points",
            "64",
            "--checkpoint",
            ck.to_str().unwrap(),
            "--output",
            w.to_str().unwrap(),
            "--resume",
        ];
        args.extend_from_slice(encoder);
        stylenet(&args)
    };
    let out = run(&["--encoder", "pvcnn", "--voxel-resolution", "4"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&w).unwrap();
    let (net, meta, _) = stylenet::geometry::network::GeometryNetwork::from_safetensors(&bytes).unwrap();
    assert_eq!(net.config.voxel, 4);
    assert!(meta.contains(&("encoder".to_string(), "pvcnn".to_string())));
    // Resuming that checkpoint as PointNet is refused, not mixed.
    let out = run(&[]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("checkpoint network"));
}

#[test]
fn render_writes_a_contact_sheet_of_the_views() {
    let dir = common::out_dir("cli-render");
    let (glb, png) = (dir.join("demo.glb"), dir.join("sheet.png"));
    assert!(stylenet(&["demo", "--unstyled", "-o", glb.to_str().unwrap()])
        .status
        .success());
    let out = stylenet(&[
        "--json",
        "render",
        glb.to_str().unwrap(),
        png.to_str().unwrap(),
        "--views",
        "4",
        "--size",
        "64",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let coverage = report["coverage"].as_f64().unwrap();
    assert!(coverage > 0.05 && coverage < 0.9, "coverage {coverage}");
    let (img, _) = stylenet::io::decode_image(&std::fs::read(&png).unwrap(), "sheet.png").unwrap();
    // Four views in a 2 x 2 grid; the corner is background, the sheet shows the coat's colours.
    assert_eq!((img.width, img.height), (128, 128));
    assert_eq!(&img.rgba[..3], &[245, 245, 245]);
    assert!(
        img.rgba.chunks_exact(4).any(|p| p[0] > 150 && p[2] < 100),
        "no ochre coat pixels"
    );
    let bad = stylenet(&[
        "render",
        glb.to_str().unwrap(),
        png.to_str().unwrap(),
        "--size",
        "4096",
    ]);
    assert_eq!(bad.status.code(), Some(2));
}

#[test]
fn stylize_texture_restyles_an_image_with_the_style_network() {
    if !weights_present() {
        return;
    }
    let dir = common::out_dir("cli-stylize-texture");
    let (content, style, out) = (
        dir.join("content.png"),
        dir.join("style.png"),
        dir.join("out.png"),
    );
    let (src, tgt) = stylenet::demo::demo_pair();
    std::fs::write(&content, stylenet::io::encode_png(&src.images[0]).unwrap()).unwrap();
    std::fs::write(&style, stylenet::io::encode_png(&tgt.images[0]).unwrap()).unwrap();
    // From a folder that is not the repo root, with no STYLENET_WEIGHTS: the binary finds the
    // tree's weights/ from its own path (target/release/stylenet).
    let run = Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .current_dir(&dir)
        .env_remove("STYLENET_WEIGHTS")
        .env_remove("XDG_RUNTIME_DIR")
        .args([
            "--json",
            "stylize-texture",
            "content.png",
            "style.png",
            "-o",
            "out.png",
        ])
        .args(["--size", "128"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_no_error_lines(&run.stderr);
    let (img, _) = stylenet::io::decode_image(&std::fs::read(&out).unwrap(), "out.png").unwrap();
    // The content's size comes back, and the ochre coat has moved toward the blue stripes.
    assert_eq!((img.width, img.height), (256, 256));
    let (r0, b0) = (mean(&src.images[0].rgba, 0), mean(&src.images[0].rgba, 2));
    let (r1, b1) = (mean(&img.rgba, 0), mean(&img.rgba, 2));
    assert!(
        b1 - r1 > b0 - r0 + 20.0,
        "blue-red balance {:.0} -> {:.0}",
        b0 - r0,
        b1 - r1
    );
    let bad = stylenet(&["stylize-texture", "a.png", "b.png", "-o", "c.png", "--size", "30"]);
    assert_eq!(bad.status.code(), Some(2));
    // Over 2048 the largest activation no longer fits WebGPU's storage binding: said up front.
    let bad = stylenet(&[
        "stylize-texture",
        "a.png",
        "b.png",
        "-o",
        "c.png",
        "--size",
        "2052",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("128 MiB"));
}

#[test]
fn batch_writes_one_result_per_pair_by_shard_resumes_and_reports_bad_pairs() {
    if !weights_present() {
        return;
    }
    let dir = common::out_dir("cli-batch");
    let models = dir.join("models");
    std::fs::create_dir_all(&models).unwrap();
    let (src, tgt) = (models.join("spotted.glb"), models.join("striped.glb"));
    assert!(stylenet(&[
        "demo",
        "--unstyled",
        "-o",
        src.to_str().unwrap(),
        "--target-output",
        tgt.to_str().unwrap()
    ])
    .status
    .success());
    // A header, a comment, a quoted name with a comma, a pair whose target is missing.
    let pairs = dir.join("pairs.csv");
    std::fs::write(
        &pairs,
        "source,target,output\n# demo pair both ways\nmodels/spotted.glb,models/striped.glb\n\
         models/striped.glb,models/spotted.glb,\"back, again.glb\"\nmodels/spotted.glb,models/none.glb\n",
    )
    .unwrap();
    let out = dir.join("out");
    let quick = ["--steps", "3", "--points", "256", "--size", "64", "--no-finetune"];
    let run = |shard: &str| {
        let mut args = vec![
            "--json",
            "batch",
            "--pairs",
            pairs.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(["--shard", shard]);
        args.extend(quick);
        let o = stylenet(&args);
        let report: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON report");
        (
            o.status.code(),
            report,
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    // Shard 0 of 2 has pairs 1 and 3 (the bad one): one written, one failed, exit 1.
    let (code, report, stderr) = run("0/2");
    assert_eq!(code, Some(1), "{stderr}");
    assert_eq!(
        (report["in_shard"].as_u64(), report["done"].as_u64()),
        (Some(2), Some(1))
    );
    assert_eq!(report["failed"][0]["pair"], 3);
    assert!(stderr.contains("none.glb: cannot read"), "{stderr}");
    let first = out.join("spotted__striped.glb");
    assert!(first.exists() && !out.join("back, again.glb").exists());
    // Shard 1 of 2: the other pair, with its own output name.
    let (code, report, stderr) = run("1/2");
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(report["done"], 1);
    common::validate_with_khronos(&[first.clone(), out.join("back, again.glb")]).unwrap();
    // The manifest has a line per finished pair, with the stages' reports.
    let manifest = std::fs::read_to_string(out.join("manifest-1-of-2.jsonl")).unwrap();
    let line: serde_json::Value = serde_json::from_str(manifest.lines().next().unwrap()).unwrap();
    assert_eq!(line["texture"]["images"].as_array().map(Vec::len), Some(1));
    assert_eq!(line["geometry"]["losses"].as_array().map(Vec::len), Some(4));
    // Rerun: nothing to do, the written results are kept as they are.
    let before = std::fs::metadata(&first).unwrap().modified().unwrap();
    let (code, report, _) = run("1/2");
    assert_eq!(
        (code, report["skipped"].as_u64(), report["done"].as_u64()),
        (Some(0), Some(1), Some(0))
    );
    assert_eq!(std::fs::metadata(&first).unwrap().modified().unwrap(), before);

    // --models: every ordered pair of a folder; geometry only here, and already-written
    // outputs are skipped.
    let o = stylenet(&[
        "--json",
        "batch",
        "--models",
        models.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-texture",
        "--steps",
        "3",
        "--points",
        "256",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (
            report["pairs"].as_u64(),
            report["skipped"].as_u64(),
            report["done"].as_u64()
        ),
        (Some(2), Some(1), Some(1))
    );
    assert!(out.join("striped__spotted.glb").exists());

    // Usage errors: a bad shard, both or neither list.
    for args in [
        vec!["batch", "--models", "m", "--out", "o", "--shard", "2/2"],
        vec!["batch", "--out", "o"],
    ] {
        assert_eq!(stylenet(&args).status.code(), Some(2), "{args:?}");
    }
    // The Kubernetes manifest's arguments are this command line (with the index filled in).
    let manifest = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/batch-indexed-job.yaml"
    ))
    .unwrap();
    assert!(manifest.contains("- batch") && manifest.contains("$(JOB_COMPLETION_INDEX)/8"));
}

#[test]
fn gpu_commands_are_quiet_without_xdg_runtime_dir_and_work_from_any_folder() {
    // render creates the GPU (so Vulkan's layers load) and needs no weights; run from the
    // output folder with relative paths and no XDG_RUNTIME_DIR (ssh, containers, CI).
    let dir = common::out_dir("cli-quiet");
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_stylenet"))
            .current_dir(&dir)
            .env_remove("XDG_RUNTIME_DIR")
            .env_remove("STYLENET_WEIGHTS")
            .args(args)
            .output()
            .unwrap()
    };
    let out = run(&["demo", "--unstyled", "-o", "demo.glb"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run(&["render", "demo.glb", "sheet.png", "--views", "1", "--size", "32"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_error_lines(&out.stderr);
    assert!(dir.join("sheet.png").is_file());

    // weights/ in the working folder comes first: unreadable files there are named by their
    // full path (exit 1, our one error line), even where the tree has good ones.
    let (src, tgt) = stylenet::demo::demo_pair();
    std::fs::write(
        dir.join("a.png"),
        stylenet::io::encode_png(&src.images[0]).unwrap(),
    )
    .unwrap();
    std::fs::write(
        dir.join("b.png"),
        stylenet::io::encode_png(&tgt.images[0]).unwrap(),
    )
    .unwrap();
    std::fs::create_dir_all(dir.join("weights")).unwrap();
    for f in [
        stylenet::texture::weights::PREDICT_FILE,
        stylenet::texture::weights::TRANSFORM_FILE,
    ] {
        std::fs::write(dir.join("weights").join(f), b"not safetensors").unwrap();
    }
    let out = run(&["stylize-texture", "a.png", "b.png", "-o", "c.png"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let named = dir.join("weights").join(stylenet::texture::weights::PREDICT_FILE);
    assert!(
        stderr.starts_with(&format!("error: {}: ", named.display())) && stderr.lines().count() == 1,
        "{stderr}"
    );
}

#[test]
fn the_weights_search_goes_working_folder_source_tree_data_folder_and_says_where_it_looked() {
    use stylenet::texture::weights::{PREDICT_FILE, TRANSFORM_FILE};
    use stylenet::texture::weights_folder::SearchInputs;
    let root = common::out_dir("cli-weights-search");
    let (cwd, tree, data) = (root.join("cwd"), root.join("tree"), root.join("data"));
    let release = tree.join("target").join("release");
    for d in [&cwd, &release, &data] {
        std::fs::create_dir_all(d).unwrap();
    }
    std::fs::write(tree.join("Cargo.toml"), "").unwrap();
    let place = |d: &std::path::Path| {
        std::fs::create_dir_all(d).unwrap();
        for f in [PREDICT_FILE, TRANSFORM_FILE] {
            std::fs::write(d.join(f), b"").unwrap();
        }
    };
    let search = SearchInputs {
        explicit: None,
        working: Some(cwd.clone()),
        executable: Some(release.join("stylenet")),
        data_home: Some(data.clone()),
    };

    // Nothing anywhere: every place is named, with the command that makes the files.
    let e = search.find().expect_err("no weights yet");
    let looked = [
        cwd.join("weights"),
        release.join("weights"),
        tree.join("target").join("weights"),
        tree.join("weights"),
        data.join("stylenet").join("weights"),
    ];
    let mut at = 0;
    for p in &looked {
        let shown = p.display().to_string();
        let i = e.problem[at..]
            .find(&shown)
            .unwrap_or_else(|| panic!("{shown} not in order in {e}"));
        at += i + shown.len();
    }
    assert!(
        e.file == PREDICT_FILE && e.problem.contains("tools/weights.sh") && e.problem.contains("--user"),
        "{e}"
    );
    // Only the tree's own folders: the search stops at the first Cargo.toml going up.
    assert_eq!(search.places().len(), looked.len());

    // A folder with one of the two files does not count.
    std::fs::create_dir_all(data.join("stylenet").join("weights")).unwrap();
    std::fs::write(data.join("stylenet").join("weights").join(PREDICT_FILE), b"").unwrap();
    assert!(search.find().is_err());
    // Each place found when it is the only one; earlier places win.
    place(&data.join("stylenet").join("weights"));
    assert_eq!(search.find().unwrap(), data.join("stylenet").join("weights"));
    place(&tree.join("weights"));
    assert_eq!(search.find().unwrap(), tree.join("weights"));
    place(&cwd.join("weights"));
    assert_eq!(search.find().unwrap(), cwd.join("weights"));

    // STYLENET_WEIGHTS is the only place when set, even where it is empty (load_dir then names
    // the missing file there).
    let explicit = SearchInputs {
        explicit: Some(root.join("elsewhere")),
        ..search.clone()
    };
    assert_eq!(explicit.find().unwrap(), root.join("elsewhere"));
    assert_eq!(explicit.places().len(), 1);

    // The working folder being the source tree is listed once.
    let at_root = SearchInputs {
        working: Some(tree.clone()),
        ..search.clone()
    };
    let places = at_root.places();
    assert_eq!(
        places
            .iter()
            .filter(|p| p.folder.ends_with("tree/weights"))
            .count(),
        1,
        "{places:?}"
    );
}

/// Mean absolute RGB difference (0-255) of two same-sized RGBA8 images.
fn mean_abs_rgb(a: &stylenet::mesh::Image, b: &stylenet::mesh::Image) -> f64 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let sum: u64 = a
        .rgba
        .chunks_exact(4)
        .zip(b.rgba.chunks_exact(4))
        .map(|(p, q)| (0..3).map(|k| p[k].abs_diff(q[k]) as u64).sum::<u64>())
        .sum();
    sum as f64 / (3 * a.width as usize * a.height as usize) as f64
}

/// `--texture-strength T` (`Options::texture_strength`): the style code blended from the
/// source's own image's (T = 0) to the target's (T = 1). The restyled texture's distance to
/// the source's grows strictly with T, T = 1 is the default run bit for bit, and the strength
/// is in the report; out of [0, 1] or not a number is a usage error.
#[test]
fn texture_strength_dials_from_the_source_texture_to_the_full_restyle() {
    for bad in ["1.5", "nan", "-0.1"] {
        let flag = format!("--texture-strength={bad}");
        let out = stylenet(&["stylize", "a.glb", "b.glb", "-o", "c.glb", &flag]);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("--texture-strength"),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    if !weights_present() {
        return;
    }
    use stylenet::pipeline::{self, Options};
    let weights = stylenet::texture::weights::StyleWeights::load_default().unwrap();
    let gpu = common::gpu();
    let net = stylenet::texture::network::GpuStyleNet::upload(&gpu, &weights).unwrap();
    let finetuner = stylenet::finetune::Finetuner::new(&gpu, weights).unwrap();
    let (source, target) = stylenet::demo::demo_pair();
    let run = |options: &Options| {
        let style = pipeline::plan_style(&source, "source", &target, "target");
        pollster::block_on(pipeline::run(
            &gpu,
            Some(&net),
            Some(&finetuner),
            &source,
            &target,
            ["source", "target"],
            style,
            options,
            &mut |_| true,
        ))
        .unwrap()
    };
    // Texture only, small: 64 px working size, 2 fine-tuning steps over 2 views of 64^2.
    let small = Options {
        geometry: false,
        size: 64,
        finetune_steps: 2,
        views: 2,
        view_size: 64,
        ..Options::default()
    };
    let default = run(&small);
    let mut distances = Vec::new();
    for t in [0.0, 0.5, 1.0] {
        let outcome = run(&Options {
            texture_strength: t,
            ..small
        });
        let report = serde_json::to_value(outcome.texture.as_ref().unwrap()).unwrap();
        assert_eq!(report["strength"].as_f64(), Some(t as f64));
        if t == 1.0 {
            assert_eq!(
                outcome.mesh.images, default.mesh.images,
                "T = 1 is not the default run"
            );
        }
        distances.push(mean_abs_rgb(&outcome.mesh.images[0], &source.images[0]));
    }
    eprintln!("mean abs RGB distance to the source's texture at T = 0, 0.5, 1: {distances:?}");
    let [d0, d5, d1] = distances[..] else {
        unreachable!()
    };
    assert!(d0 < d5 && d5 < d1, "{distances:?}");
    assert!(
        d0 < 0.6 * d1,
        "T = 0 is not much closer to the source than T = 1: {distances:?}"
    );
}
