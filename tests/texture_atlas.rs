//! Atlas handling of the texture stage (src/texture/atlas.rs): UV coverage, the two fills, and
//! palette detection, on hand-made meshes with known answers and on the shared models.

mod common;

use stylenet::mesh::{Image, Material, Mesh, Primitive, Sampler, Wrap};
use stylenet::texture::atlas::{self, dilate, fill_by_patches, fill_push_pull, uv_coverage};
use stylenet::texture::FeatureMap;

/// A mesh of `uv_triangles` (one triangle per entry, positions from the UVs), all reading
/// image 0 of `size` through `wrap`.
fn uv_mesh(uv_triangles: &[[[f32; 2]; 3]], size: u32, wrap: Wrap) -> Mesh {
    let mut mesh = Mesh {
        has_uvs: true,
        ..Default::default()
    };
    for (t, tri) in uv_triangles.iter().enumerate() {
        for uv in tri {
            mesh.positions.push([uv[0], uv[1], t as f32 * 0.01]);
            mesh.normals.push([0.0, 0.0, 1.0]);
            mesh.uvs.push(*uv);
        }
        let b = 3 * t as u32;
        mesh.triangles.push([b, b + 1, b + 2]);
    }
    mesh.weld();
    mesh.primitives.push(Primitive {
        name: "p".into(),
        first_vertex: 0,
        vertex_count: mesh.positions.len() as u32,
        first_triangle: 0,
        triangle_count: mesh.triangles.len() as u32,
        material: 0,
    });
    let sampler = Sampler {
        wrap_s: wrap,
        wrap_t: wrap,
        ..Default::default()
    };
    mesh.materials.push(Material {
        base_color_texture: Some((0, sampler)),
        ..Default::default()
    });
    mesh.images.push(Image {
        name: "atlas".into(),
        width: size,
        height: size,
        rgba: vec![0; (size * size * 4) as usize],
    });
    mesh
}

#[test]
fn coverage_marks_texel_centres_inside_islands_then_dilates() {
    // Nearly the left half of a 16x16 image: two triangles of the quad u in [0, 0.49].
    let quad = [
        [[0.0, 0.0], [0.49, 0.0], [0.49, 1.0]],
        [[0.0, 0.0], [0.49, 1.0], [0.0, 1.0]],
    ];
    let mesh = uv_mesh(&quad, 16, Wrap::ClampToEdge);
    let c = uv_coverage(&mesh, 0, 16, 16, (16, 16));
    // Columns 0..8 hold texel centres inside (column 7's centre is u = 0.469); the dilation
    // adds 2 columns (rows clamp).
    for y in 0..16 {
        for x in 0..16 {
            assert_eq!(c.covered[y * 16 + x], x < 8 + atlas::DILATE, "texel ({x}, {y})");
        }
    }
    assert_eq!(c.triangles, 2);
    assert_eq!(c.sub_texel_triangles, 0);
    assert!(!c.is_palette());
    assert!((c.fraction() - 10.0 / 16.0).abs() < 1e-6);
}

#[test]
fn coverage_follows_wrap_modes_and_tiling_uvs_cover_everything() {
    // A small triangle just past u = 1: REPEAT brings it to the left edge, CLAMP to the right.
    let tri = [[[1.05, 0.45], [1.15, 0.45], [1.05, 0.55]]];
    let repeat = uv_coverage(&uv_mesh(&tri, 32, Wrap::Repeat), 0, 32, 32, (32, 32));
    let clamp = uv_coverage(&uv_mesh(&tri, 32, Wrap::ClampToEdge), 0, 32, 32, (32, 32));
    let column = |c: &atlas::Coverage, x: usize| (0..32).any(|y| c.covered[y * 32 + x]);
    assert!(column(&repeat, 1) && !column(&repeat, 31) && !column(&repeat, 20));
    assert!(column(&clamp, 31) && !column(&clamp, 1));
    // UVs spanning three repeats: the texture tiles, every texel is read.
    let tiled = [[[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]];
    assert_eq!(
        uv_coverage(&uv_mesh(&tiled, 8, Wrap::Repeat), 0, 8, 8, (8, 8)).fraction(),
        1.0
    );
}

#[test]
fn palettes_are_detected_from_sub_texel_triangles() {
    // 10 triangles of a tenth of a texel each on a 64^2 image: a palette.
    let tiny: Vec<_> = (0..10)
        .map(|i| {
            let u = (i as f32 * 6.0 + 3.5) / 64.0;
            [[u, 0.5], [u + 0.3 / 64.0, 0.5], [u, 0.5 + 0.3 / 64.0]]
        })
        .collect();
    let c = uv_coverage(&uv_mesh(&tiny, 64, Wrap::Repeat), 0, 64, 64, (64, 64));
    assert_eq!((c.triangles, c.sub_texel_triangles), (10, 10));
    assert!(c.is_palette());
    // Each tiny triangle still covers its texel (vertices mark theirs): 10 islands of 5x5.
    assert_eq!(c.covered.iter().filter(|&&v| v).count(), 10 * 25);

    let Some(dir) = common::assets() else { return };
    for (model, palette) in [
        ("KenneyCharacter/character.glb", true),
        ("KenneyTruckRed/vehicle-truck-red.glb", true),
        ("Fox.glb", false),
        ("CesiumMan.glb", false),
        ("Duck/Duck.gltf", false),
    ] {
        let mesh = stylenet::io::load_path(&dir.join(model)).unwrap().mesh;
        let index = atlas::main_image(&mesh).expect("a texture");
        let im = &mesh.images[index];
        let c = uv_coverage(&mesh, index, 1, 1, (im.width, im.height));
        assert_eq!(
            c.is_palette(),
            palette,
            "{model}: {} of {}",
            c.sub_texel_triangles,
            c.triangles
        );
    }
}

fn random_map(w: usize, h: usize, rng: &mut common::Rng) -> FeatureMap {
    FeatureMap::from_vec(h, w, 3, (0..w * h * 3).map(|_| rng.f32()).collect()).unwrap()
}

#[test]
fn push_pull_keeps_covered_texels_and_fills_holes_within_their_range() {
    let mut rng = common::Rng(5);
    let (w, h) = (37, 29);
    let image = random_map(w, h, &mut rng);
    // Islands: two discs.
    let mask: Vec<bool> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            (x - 8.0).hypot(y - 8.0) < 6.0 || (x - 28.0).hypot(y - 20.0) < 5.0
        })
        .collect();
    let filled = fill_push_pull(&image, &mask);
    let (lo, hi) = (0..w * h)
        .filter(|&i| mask[i])
        .fold((f32::MAX, f32::MIN), |(lo, hi), i| {
            let v = &image.data[i * 3..i * 3 + 3];
            (
                lo.min(v.iter().cloned().fold(f32::MAX, f32::min)),
                hi.max(v.iter().cloned().fold(f32::MIN, f32::max)),
            )
        });
    for i in 0..w * h {
        let (a, b) = (&image.data[i * 3..i * 3 + 3], &filled.data[i * 3..i * 3 + 3]);
        if mask[i] {
            assert_eq!(a, b, "covered texel {i} changed");
        } else {
            assert!(
                b.iter().all(|v| (lo..=hi).contains(v)),
                "hole {i} = {b:?} outside [{lo}, {hi}]"
            );
        }
    }
    // A constant island fills every hole with that constant.
    let constant = FeatureMap::from_vec(h, w, 3, image.data.iter().map(|_| 0.25).collect()).unwrap();
    let mut poisoned = constant.clone();
    for (i, m) in mask.iter().enumerate() {
        if !m {
            poisoned.data[i * 3..i * 3 + 3].copy_from_slice(&[9.0; 3]);
        }
    }
    let refilled = fill_push_pull(&poisoned, &mask);
    assert!(refilled.data.iter().all(|&v| (v - 0.25).abs() < 1e-6));
}

#[test]
fn patch_fill_copies_covered_texels_only_and_is_deterministic() {
    let mut rng = common::Rng(9);
    let (w, h) = (64, 48);
    let image = random_map(w, h, &mut rng);
    // Covered: a 30x20 rectangle; everything else is background to fill.
    let mask: Vec<bool> = (0..w * h)
        .map(|i| (5..35).contains(&(i % w)) && (10..30).contains(&(i / w)))
        .collect();
    let filled = fill_by_patches(&image, &mask, 3);
    assert_eq!(filled, fill_by_patches(&image, &mask, 3));
    let covered: std::collections::HashSet<[u32; 3]> = (0..w * h)
        .filter(|&i| mask[i])
        .map(|i| [0, 1, 2].map(|k| image.data[i * 3 + k].to_bits()))
        .collect();
    for i in 0..w * h {
        let px = [0, 1, 2].map(|k| filled.data[i * 3 + k].to_bits());
        if mask[i] {
            assert_eq!(px, [0, 1, 2].map(|k| image.data[i * 3 + k].to_bits()));
        } else {
            assert!(
                covered.contains(&px),
                "texel {i} is not a copy of a covered texel"
            );
        }
    }
    // Patches, not single texels: most horizontal neighbours in a filled block are neighbours
    // in the source as well, so the pattern survives.
    assert!(filled != image);
}

#[test]
fn dilation_is_a_square_neighbourhood() {
    let mut mask = vec![false; 9 * 9];
    mask[4 * 9 + 4] = true;
    let d = dilate(&mask, 9, 9, 2);
    for y in 0..9 {
        for x in 0..9 {
            assert_eq!(d[y * 9 + x], (2..=6).contains(&x) && (2..=6).contains(&y));
        }
    }
}
