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
    // The demo runs the geometric stage: its loss falls.
    let losses = report["losses"].as_array().expect("losses");
    assert!(losses.len() > 10);
    assert!(losses.last().unwrap().as_f64() < losses[0].as_f64());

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
    // Without --no-texture: a usage error (exit 2) that says why, not a silent partial result.
    let out = stylenet(&[
        "stylize",
        src.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--no-texture"));
    assert!(!out_path.exists());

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
    let losses = report["losses"].as_array().unwrap();
    assert_eq!(losses.len(), 31);
    let (first, last) = (losses[0].as_f64().unwrap(), losses[30].as_f64().unwrap());
    assert!(last < first, "loss {first} -> {last}");
    common::validate_with_khronos(&[out_path]).unwrap();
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
    assert_eq!(report["mode"], "geometry, network");
    assert_eq!(report["losses"].as_array().unwrap().len(), 11);
    common::validate_with_khronos(&[out_path.clone()]).unwrap();
    // Weights that are not a geometry network: bad input (exit 1), nothing written.
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not weights").unwrap();
    let other = dir.join("other.glb");
    let out = stylenet(&[
        "stylize",
        src.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "-o",
        other.to_str().unwrap(),
        "--no-texture",
        "--geometry-init",
        "network",
        "--weights",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(!other.exists());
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
    let weights =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/style_transform.safetensors");
    if !weights.exists() {
        assert!(
            !common::in_ci(),
            "weights missing: run tools/weights.sh (required in CI)"
        );
        eprintln!("SKIPPED: weights missing (run tools/weights.sh)");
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
    let run = Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["--json", "stylize-texture"])
        .args([&content, &style])
        .arg("-o")
        .arg(&out)
        .args(["--size", "128"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let (img, _) = stylenet::io::decode_image(&std::fs::read(&out).unwrap(), "out.png").unwrap();
    // The content's size comes back, and the ochre coat has moved toward the blue stripes.
    assert_eq!((img.width, img.height), (256, 256));
    let mean = |rgba: &[u8], k: usize| {
        rgba.chunks_exact(4).map(|p| p[k] as f64).sum::<f64>() / (rgba.len() / 4) as f64
    };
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
}
