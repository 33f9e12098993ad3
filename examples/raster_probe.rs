//! Where the binned rasterizer's time goes, pass by pass, next to wgpu's raster pipeline on the
//! same sphere and cameras as `stylenet bench` (medians of RUNS after a warm-up, in process CPU
//! time, which other jobs on the machine stretch far less than wall time; STYLENET_PROBE_WALL=1
//! for wall time):
//!     cargo run --release --example raster_probe -- [FACES,SIDE ...]
//! Default cases: 5K / 20K / 80K faces at 256^2 and 512^2, 8 views. Prints, per case, the time
//! of each binned pass (from cumulative prefixes: clears, + bin, + scan, + fill, + tile pass)
//! for the column form, the tile-list entries used, each variant's whole forward and the raster
//! pipeline's time, then the two tile-pass forms alone on the same bins (checked bit for bit
//! equal; STYLENET_PROBE_FORMS=0 skips them).

use stylenet::gpu::Gpu;
use stylenet::render::bench::{sphere, RasterPipeline};
use stylenet::render::camera::{matrices_f32, transform_forward, CameraRig};
use stylenet::render::rasterize::{self, RasterShape, RasterVariant, RASTERIZE_BINNED};

const RUNS: usize = 7;

fn wait(gpu: &Gpu) {
    gpu.device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        })
        .unwrap();
}

/// CPU time of all this process's threads (lavapipe's included), in ms: on a shared machine a
/// steadier measure of work than wall time. STYLENET_PROBE_WALL=1 reports wall time instead.
fn cpu_ms() -> f64 {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        if let Ok(s) = std::fs::read_to_string(task.path().join("schedstat")) {
            ns += s
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        }
    }
    ns as f64 * 1e-6
}

fn time_ms(gpu: &Gpu, mut record: impl FnMut(&mut wgpu::CommandEncoder)) -> f64 {
    let wall = std::env::var("STYLENET_PROBE_WALL").is_ok();
    let mut times = Vec::new();
    for _ in 0..=RUNS {
        let start = std::time::Instant::now();
        let cpu = cpu_ms();
        let mut encoder = gpu.encoder();
        record(&mut encoder);
        gpu.submit(encoder);
        wait(gpu);
        times.push(if wall {
            start.elapsed().as_secs_f64() * 1e3
        } else {
            cpu_ms() - cpu
        });
    }
    times.remove(0);
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let cases: Vec<(usize, u32)> = if args.is_empty() {
        [5_000, 20_000, 80_000]
            .iter()
            .flat_map(|&f| [(f, 256), (f, 512)])
            .collect()
    } else {
        args.iter()
            .map(|a| {
                let (f, s) = a.split_once(',').expect("FACES,SIDE");
                (f.parse().unwrap(), s.parse().unwrap())
            })
            .collect()
    };
    let gpu = Gpu::new_blocking().unwrap();
    eprintln!("adapter: {}", gpu.describe());
    let pipeline = RasterPipeline::new(&gpu);
    for (faces, side) in cases {
        let (positions, triangles) = sphere(faces);
        let mats = CameraRig::default().view_projections(glam::Mat4::IDENTITY);
        let shape = RasterShape {
            views: mats.len() as u32,
            vertices: positions.len() as u32,
            triangles: triangles.len() as u32,
            width: side,
            height: side,
        };
        let tris = gpu.storage("triangles", &triangles).unwrap();
        let pos = gpu.storage("positions", &positions).unwrap();
        let m = gpu.storage("matrices", &matrices_f32(&mats)).unwrap();
        let clip = gpu
            .storage_zeroed("clip", shape.views as u64 * shape.vertices as u64 * 16)
            .unwrap();
        let mut e = gpu.encoder();
        transform_forward(&gpu, &mut e, &m, &pos, &clip, shape.views, shape.vertices).unwrap();
        gpu.submit(e);

        // Pass prefixes of the column form, with buffers of the sizes Raster allocates.
        let vf = shape.views as u64 * shape.triangles as u64;
        let tile = rasterize::TILE;
        let tile_count = shape.views * side.div_ceil(tile) * side.div_ceil(tile);
        let corners = gpu.storage_zeroed("corners", vf * 48).unwrap();
        let tiles = gpu
            .storage_zeroed("tiles", (2 * tile_count as u64 + 1) * 4)
            .unwrap();
        let entries = gpu
            .storage_zeroed(
                "entries",
                (vf * rasterize::ENTRIES_PER_TRIANGLE + tile_count as u64 * rasterize::ENTRIES_PER_TILE) * 32,
            )
            .unwrap();
        let spill = gpu
            .storage_zeroed("spill", (shape.views as u64 + vf) * 4)
            .unwrap();
        let rast = gpu.storage_zeroed("rast", shape.pixels() * 16).unwrap();
        let params = gpu.uniform(
            "params",
            &rasterize::RasterParams {
                views: shape.views,
                vertices: shape.vertices,
                triangles: shape.triangles,
                width: side,
                height: side,
                grad_scale: 1.0,
                _pad: [0; 2],
            },
        );
        let work = shape.views * shape.triangles;
        let k = &RASTERIZE_BINNED;
        let record = |e: &mut wgpu::CommandEncoder, stages: usize| {
            e.clear_buffer(&tiles, 0, None);
            e.clear_buffer(&spill, 0, Some(shape.views as u64 * 4));
            if stages >= 1 {
                let bind = [(0, &params), (1, &clip), (2, &tris), (3, &corners), (4, &tiles)];
                gpu.dispatch_numbered(e, k, "rasterize_forward_bin", &bind, work);
            }
            if stages >= 2 {
                let bind = [(0, &params), (4, &tiles)];
                gpu.dispatch_numbered(e, k, "rasterize_forward_bin_scan", &bind, 64);
            }
            if stages >= 3 {
                let bind = [
                    (0, &params),
                    (3, &corners),
                    (4, &tiles),
                    (5, &entries),
                    (6, &spill),
                ];
                gpu.dispatch_numbered(e, k, "rasterize_forward_bin_fill", &bind, work);
            }
            if stages >= 4 {
                let bind = [
                    (0, &params),
                    (3, &corners),
                    (4, &tiles),
                    (5, &entries),
                    (6, &spill),
                    (7, &rast),
                ];
                let groups = tile_count.div_ceil(8);
                gpu.dispatch_numbered(e, k, "rasterize_forward_tile_by_column", &bind, groups * 64);
            }
        };
        let prefix: Vec<f64> = (0..=4).map(|s| time_ms(&gpu, |e| record(e, s))).collect();
        // The tile pass alone on these bins, in each experimental form, alternated.
        // (entry, tiles per workgroup)
        let tile_forms: [(&'static str, u32); 2] = [
            ("rasterize_forward_tile_by_column", 8),
            ("rasterize_forward_tile", 1),
        ];
        let tile_pass = |e: &mut wgpu::CommandEncoder, entry: &'static str, per_group: u32| {
            let bind = [
                (0, &params),
                (3, &corners),
                (4, &tiles),
                (5, &entries),
                (6, &spill),
                (7, &rast),
            ];
            gpu.dispatch_numbered(e, k, entry, &bind, tile_count.div_ceil(per_group) * 64);
        };
        let forms_wanted = std::env::var("STYLENET_PROBE_FORMS").map_or(true, |v| v != "0");
        let tile_forms = if forms_wanted { &tile_forms[..] } else { &[] };
        let mut reference_out: Option<Vec<u32>> = None;
        for &(entry, per_group) in tile_forms {
            let mut e = gpu.encoder();
            tile_pass(&mut e, entry, per_group);
            gpu.submit(e);
            let out: Vec<u32> = gpu.read_blocking(&rast).unwrap();
            match &reference_out {
                None => reference_out = Some(out),
                Some(r) => assert!(r == &out, "{entry} differs"),
            }
        }
        let mut form_ms = vec![Vec::new(); tile_forms.len()];
        for _ in 0..3 {
            for (i, &(entry, per_group)) in tile_forms.iter().enumerate() {
                form_ms[i].push(time_ms(&gpu, |e| tile_pass(e, entry, per_group)));
            }
        }
        let forms: Vec<String> = tile_forms
            .iter()
            .zip(&form_ms)
            .map(|((name, _), ms)| {
                let mut ms = ms.clone();
                ms.sort_by(f64::total_cmp);
                format!(
                    "{} {:.1}",
                    name.trim_start_matches("rasterize_forward_tile_by_"),
                    ms[1]
                )
            })
            .collect();
        println!("  tile pass alone: {}", forms.join(", "));
        // Entries actually used (the scan's total) and spills.
        let t: Vec<u32> = gpu.read_blocking(&tiles).unwrap();
        let used = t[2 * tile_count as usize];
        let sp: Vec<u32> = gpu.read_blocking(&spill).unwrap();
        let spilled: u32 = sp[..shape.views as usize].iter().sum();

        let targets = pipeline.targets(&gpu, shape).unwrap();
        let hw = time_ms(&gpu, |e| pipeline.draw(&gpu, e, &clip, &tris, &targets));
        let mut variants = Vec::new();
        for v in RasterVariant::ALL {
            let r = rasterize::Raster::with_variant(&gpu, shape, v).unwrap();
            let ms = time_ms(&gpu, |e| {
                rasterize::rasterize_forward_into(&gpu, e, &clip, &tris, &r).unwrap()
            });
            variants.push((v, ms));
        }
        let best = RasterVariant::best(&gpu, shape);
        let best_ms = variants.iter().find(|(v, _)| *v == best).unwrap().1;
        println!(
            "{}K faces {side}^2: raster pipeline {hw:.1} ms; best {best:?} {best_ms:.1} ms = {:.2}x",
            shape.triangles / 1000,
            best_ms / hw
        );
        println!(
            "  columns passes: clears {:.1}, bin {:.1}, scan {:.1}, fill {:.1}, tile {:.1} (total {:.1}); \
             entries {used} ({:.2}/tri), spilled {spilled}",
            prefix[0],
            prefix[1] - prefix[0],
            prefix[2] - prefix[1],
            prefix[3] - prefix[2],
            prefix[4] - prefix[3],
            prefix[4],
            used as f64 / vf as f64
        );
        let list: Vec<String> = variants.iter().map(|(v, ms)| format!("{v:?} {ms:.1}")).collect();
        println!("  variants: {}", list.join(", "));
    }
    gpu.take_errors().unwrap();
}
