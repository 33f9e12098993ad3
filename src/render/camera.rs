//! Cameras: a rig of V views looking at a normalized object, and the transform of object-space
//! positions to clip space, forward and backward. Owns the view/projection conventions (glam,
//! right-handed, +Y up, WebGPU clip z in [0, 1]); knows nothing of rasterization.

use glam::{Mat4, Vec3};

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::mesh::Mesh;

/// V views on a sphere around the origin, all looking at it. The object is expected to be
/// normalized first (`normalize_transform`: centred, bounding-box diagonal 1, so it fits a sphere
/// of radius 0.5).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraRig {
    /// Degrees around +Y, 0 looks along -Z (the front of a glTF model faces +Z).
    pub azimuths_deg: Vec<f32>,
    /// Degrees above the horizon, one per view.
    pub elevations_deg: Vec<f32>,
    /// Eye distance from the origin, in normalized object units.
    pub distance: f32,
    /// Vertical field of view in degrees.
    pub fov_y_deg: f32,
    /// Width / height of the images.
    pub aspect: f32,
    pub near: f32,
    pub far: f32,
}

impl Default for CameraRig {
    /// Eight views 45 degrees apart, alternating 30 and 0 degrees of elevation so the top and the
    /// sides are both seen: what the method's multi-view losses need. At distance 1.6 and 45
    /// degrees a radius-0.5 sphere fills about 80% of the frame height.
    fn default() -> Self {
        CameraRig::orbit(8, 1.6, 45.0)
    }
}

impl CameraRig {
    /// `views` azimuths evenly spaced, elevations alternating 30 / 0 degrees.
    pub fn orbit(views: usize, distance: f32, fov_y_deg: f32) -> CameraRig {
        let azimuths_deg = (0..views)
            .map(|i| 360.0 * i as f32 / views.max(1) as f32)
            .collect();
        let elevations_deg = (0..views).map(|i| if i % 2 == 0 { 30.0 } else { 0.0 }).collect();
        CameraRig {
            azimuths_deg,
            elevations_deg,
            distance,
            fov_y_deg,
            aspect: 1.0,
            near: 0.1,
            far: 10.0,
        }
    }

    pub fn views(&self) -> usize {
        self.azimuths_deg.len().min(self.elevations_deg.len())
    }

    pub fn eye(&self, view: usize) -> Vec3 {
        let az = self.azimuths_deg.get(view).copied().unwrap_or(0.0).to_radians();
        let el = self.elevations_deg.get(view).copied().unwrap_or(0.0).to_radians();
        self.distance * Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos())
    }

    /// World to camera (right-handed, camera looks along -Z, +Y up).
    pub fn view_matrix(&self, view: usize) -> Mat4 {
        let eye = self.eye(view);
        // Straight above or below, +Y is parallel to the view direction: use +Z as up instead.
        let up = if eye.normalize_or_zero().y.abs() > 0.999 {
            Vec3::Z
        } else {
            Vec3::Y
        };
        Mat4::look_at_rh(eye, Vec3::ZERO, up)
    }

    /// Camera to clip, z in [0, 1] (WebGPU).
    pub fn projection(&self) -> Mat4 {
        Mat4::perspective_rh(self.fov_y_deg.to_radians(), self.aspect, self.near, self.far)
    }

    /// [V] projection * view * `model`.
    pub fn view_projections(&self, model: Mat4) -> Vec<Mat4> {
        let p = self.projection();
        (0..self.views())
            .map(|v| p * self.view_matrix(v) * model)
            .collect()
    }
}

/// The model matrix that centres `mesh`'s bounding box at the origin and scales its diagonal to 1.
pub fn normalize_transform(mesh: &Mesh) -> Mat4 {
    let (lo, hi) = mesh.bounds();
    let (lo, hi) = (Vec3::from(lo), Vec3::from(hi));
    let diagonal = (hi - lo).length();
    let scale = if diagonal > 0.0 { 1.0 / diagonal } else { 1.0 };
    Mat4::from_scale(Vec3::splat(scale)) * Mat4::from_translation(-(lo + hi) * 0.5)
}

crate::gpu_struct! {
    /// Mirrors `struct CameraParams` in shaders/render/camera.wgsl.
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct CameraParams {
        /// input: V
        pub views: u32,
        /// input: N
        pub vertices: u32,
        pub _pad: [u32; 2],
    }
}

pub const CAMERA: Kernel = crate::kernel!("render/camera", 64);

/// Column-major matrices as the kernel reads them: [V, 16].
pub fn matrices_f32(matrices: &[Mat4]) -> Vec<f32> {
    matrices.iter().flat_map(|m| m.to_cols_array()).collect()
}

/// Positions [N, 3] to clip space [V, N, 4] for each of the V matrices [V, 16] (column-major).
/// On the GPU because the geometry stage moves vertices on the GPU every step.
pub fn transform_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    matrices: &wgpu::Buffer,  // [V, 16] column-major
    positions: &wgpu::Buffer, // [N, 3]
    clip: &wgpu::Buffer,      // [V, N, 4] output
    views: u32,
    vertices: u32,
) -> Result<(), GpuError> {
    let params = gpu.uniform(
        "camera params",
        &CameraParams {
            views,
            vertices,
            _pad: [0; 2],
        },
    );
    let total = checked_count(views, vertices)?;
    gpu.dispatch(
        encoder,
        &CAMERA,
        "transform_forward",
        &[&params, matrices, positions, clip],
        total,
    );
    Ok(())
}

/// Gradient of clip positions [V, N, 4] to object positions [N, 3]: a gather over views per
/// vertex (fixed order, so reproducible).
pub fn transform_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    matrices: &wgpu::Buffer,   // [V, 16] column-major
    dclip: &wgpu::Buffer,      // [V, N, 4]
    dpositions: &wgpu::Buffer, // [N, 3] output (overwritten)
    views: u32,
    vertices: u32,
) -> Result<(), GpuError> {
    let params = gpu.uniform(
        "camera params",
        &CameraParams {
            views,
            vertices,
            _pad: [0; 2],
        },
    );
    gpu.dispatch(
        encoder,
        &CAMERA,
        "transform_backward",
        &[&params, matrices, dclip, dpositions],
        vertices,
    );
    Ok(())
}

fn checked_count(views: u32, vertices: u32) -> Result<u32, GpuError> {
    views
        .checked_mul(vertices)
        .ok_or_else(|| GpuError::Limit(format!("{views} views x {vertices} vertices overflows u32")))
}
