//! Scenes shared by the rasterizer tests: random meshes and the shared models, normalized and
//! seen through the default camera rig, with their clip positions on the CPU and the GPU.
#![allow(dead_code)]

use glam::Mat4;
use stylenet::gpu::Gpu;
use stylenet::reference;
use stylenet::render::camera::{normalize_transform, CameraRig};
use stylenet::render::rasterize::RasterShape;
use stylenet::Mesh;

/// xorshift64*: deterministic test input without a dependency.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545F4914F6CDD1D) >> 40) as f32) / (1u64 << 24) as f32
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }
}

/// A soup of `count` random triangles of assorted sizes in [-0.5, 0.5]^3 (they interpenetrate,
/// so depth ties and intersections are exercised), sharing vertices in strips so shared edges
/// are too.
pub fn random_mesh(rng: &mut Rng, count: usize) -> Mesh {
    let mut mesh = Mesh::default();
    for _ in 0..count {
        let size = [0.02, 0.1, 0.4][(rng.next_f32() * 3.0) as usize % 3];
        let c = [rng.range(-0.4, 0.4), rng.range(-0.4, 0.4), rng.range(-0.4, 0.4)];
        let base = mesh.positions.len() as u32;
        for _ in 0..4 {
            mesh.positions.push([
                c[0] + rng.range(-size, size),
                c[1] + rng.range(-size, size),
                c[2] + rng.range(-size, size),
            ]);
        }
        mesh.triangles.push([base, base + 1, base + 2]);
        mesh.triangles.push([base + 2, base + 1, base + 3]);
    }
    mesh.triangles.truncate(count);
    mesh
}

pub fn load(name: &str) -> Option<Mesh> {
    let dir = super::common::assets()?;
    Some(
        stylenet::io::load_path(&dir.join(name))
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .mesh,
    )
}

pub struct Scene {
    pub clip: Vec<[f32; 4]>,
    pub triangles: Vec<[u32; 3]>,
    pub shape: RasterShape,
    pub clip_gpu: wgpu::Buffer,
    pub triangles_gpu: wgpu::Buffer,
}

pub fn scene(gpu: &Gpu, mesh: &Mesh, rig: &CameraRig, width: u32, height: u32) -> Scene {
    scene_with_model(gpu, mesh, rig, width, height, normalize_transform(mesh))
}

pub fn scene_with_model(
    gpu: &Gpu,
    mesh: &Mesh,
    rig: &CameraRig,
    width: u32,
    height: u32,
    model: Mat4,
) -> Scene {
    let mut rig = rig.clone();
    rig.aspect = width as f32 / height as f32;
    let mats = rig.view_projections(model);
    let clip = reference::camera::transform_forward(&mats, &mesh.positions);
    let shape = RasterShape {
        views: mats.len() as u32,
        vertices: mesh.positions.len() as u32,
        triangles: mesh.triangles.len() as u32,
        width,
        height,
    };
    Scene {
        clip_gpu: gpu.storage("clip", &clip).unwrap(),
        triangles_gpu: gpu.storage("triangles", &mesh.triangles).unwrap(),
        clip,
        triangles: mesh.triangles.clone(),
        shape,
    }
}
