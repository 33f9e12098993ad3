//! Whose fault a failure is, as the CLI's exit status says it (DESIGN.md section 6): 1 bad
//! input (`error: <file>: <problem>`), 2 usage, 3 no usable GPU or a GPU failure. Each case
//! fails before any GPU work but the last, so the file runs in seconds.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn stylenet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .args(args)
        .output()
        .expect("runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn write_glb(path: &Path, mesh: &stylenet::Mesh) -> String {
    std::fs::write(path, stylenet::io::export_glb(mesh).unwrap()).unwrap();
    path.to_str().unwrap().to_string()
}

/// The demo pair on disk, plus the demo source without its texture and one whose triangles are
/// all degenerate (every vertex on one line).
fn models(dir: &Path) -> [String; 4] {
    let (source, target) = stylenet::demo::demo_pair();
    let mut untextured = source.clone();
    untextured.images.clear();
    for m in &mut untextured.materials {
        m.base_color_texture = None;
    }
    let mut flat = source.clone();
    for p in &mut flat.positions {
        *p = [p[0], 0.0, 0.0];
    }
    [
        write_glb(&dir.join("source.glb"), &source),
        write_glb(&dir.join("target.glb"), &target),
        write_glb(&dir.join("untextured.glb"), &untextured),
        write_glb(&dir.join("flat.glb"), &flat),
    ]
}

fn out(dir: &Path) -> String {
    let p: PathBuf = dir.join("out.glb");
    p.to_str().unwrap().to_string()
}

/// A source without a texture when the texture stage is all that was asked for is bad input
/// (1), naming the source; before, the run "succeeded" with the source copied unchanged.
#[test]
fn a_source_without_texture_for_the_texture_stage_alone_exits_1() {
    let dir = common::out_dir("exit-codes-untextured");
    let [_, target, untextured, _] = models(&dir);
    let o = stylenet(&["stylize", &untextured, &target, "-o", &out(&dir), "--no-geometry"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    // After load's warning, one error line naming the file.
    let want = format!("error: {untextured}: no base-colour texture");
    assert!(stderr(&o).lines().any(|l| l.starts_with(&want)), "{}", stderr(&o));
    assert!(!dir.join("out.glb").exists());
}

/// A model no stage can use (zero surface area) is bad input naming it, before any GPU work,
/// in `stylize` and in `eval` alike.
#[test]
fn an_unusable_mesh_exits_1_naming_it() {
    let dir = common::out_dir("exit-codes-flat");
    let [source, _, _, flat] = models(&dir);
    for args in [
        vec!["stylize", &source, &flat, "-o", "unused.glb", "--no-texture"],
        vec!["eval", &source, &flat, &source],
    ] {
        let o = stylenet(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        let want = format!("error: {flat}: ");
        assert!(
            stderr(&o).lines().any(|l| l.starts_with(&want)),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    // With --json the report says the kind too.
    let o = stylenet(&["--json", "eval", &source, &flat, &source]);
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (report["exit_code"].as_u64(), report["error_kind"].as_str()),
        (Some(1), Some("input"))
    );
}

/// A non-numeric target yaw is a usage error (2) whether clap rejects it ("abc") or it parses
/// as a float that is not a number ("nan", "inf": these used to exit 3, "GPU failure"); so are
/// part counts and presets out of range.
#[test]
fn non_numeric_yaw_and_options_out_of_range_exit_2() {
    let dir = common::out_dir("exit-codes-usage");
    let [source, target, _, _] = models(&dir);
    let o = out(&dir);
    for args in [
        vec![
            "stylize",
            &source,
            &target,
            "-o",
            &o,
            "--no-texture",
            "--target-yaw",
            "abc",
        ],
        vec![
            "stylize",
            &source,
            &target,
            "-o",
            &o,
            "--no-texture",
            "--target-yaw",
            "nan",
        ],
        vec![
            "stylize",
            &source,
            &target,
            "-o",
            &o,
            "--no-texture",
            "--target-yaw",
            "inf",
        ],
        vec!["eval", &source, &target, &source, "--target-yaw", "NaN"],
        vec![
            "stylize",
            &source,
            &target,
            "-o",
            &o,
            "--no-texture",
            "--parts",
            "0",
        ],
        vec![
            "stylize",
            &source,
            &target,
            "-o",
            &o,
            "--no-texture",
            "--points",
            "8",
        ],
        vec!["bench", "--preset", "huge"],
    ] {
        let out = stylenet(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(!stderr(&out).contains("GPU"), "{args:?}: {}", stderr(&out));
    }
    let out = stylenet(&["stylize", &source, &target, "-o", &o, "--target-yaw", "nan"]);
    assert!(stderr(&out).contains("--target-yaw NaN"), "{}", stderr(&out));
}

/// No usable GPU adapter is exit 3: here wgpu is told to use a backend this build lacks.
#[test]
fn no_usable_gpu_exits_3() {
    let dir = common::out_dir("exit-codes-gpu");
    let [source, _, _, _] = models(&dir);
    let sheet = dir.join("sheet.png");
    let o = Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .env("WGPU_BACKEND", "metal")
        .args([
            "--json",
            "render",
            &source,
            sheet.to_str().unwrap(),
            "--views",
            "1",
            "--size",
            "16",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(
        stderr(&o).starts_with("error: no usable GPU adapter"),
        "{}",
        stderr(&o)
    );
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["error_kind"], "gpu");
}
