//! The joint stage's geometry path (DESIGN 2.3), for fit mode: after the fit, the field's part
//! affines go on being optimized, by the fit loss plus the perceptual loss of renders of the
//! result. The renders' gradient reaches the vertex positions through the differentiable
//! renderer (`render::differentiable`), and the affines through `warp_backward`; the
//! ellipsoids, hence the skinning weights, stay as the fit left them (fit mode keeps them
//! fixed throughout).
//!
//! Frames: the field acts on the source normalized by `FitState::norm` (x = (p - c) s); the
//! renderer sees positions in the source's own frame (p = x / s + c), so dL/dx = dL/dp / s.

use crate::geometry::fit::FitState;
use crate::geometry::fixed_point::count_u32;
use crate::geometry::skinning::{self, SkinningWeights, ELLIPSOID_STRIDE, LAMBDA};
use crate::geometry::warp;
use crate::gpu::GpuError;
use crate::mesh::Mesh;
use crate::optim::Adam;

/// Adam's learning rate on the affines in the joint stage, a quarter of the fit's 2e-3: the
/// field is already fitted, and 20 steps of the fit's rate could move a part by 0.04 of the
/// shape's diagonal on the renders' say alone.
pub const JOINT_GEOMETRY_LR: f32 = 5e-4;

/// The fitted field of one source mesh, with what every joint step needs on the GPU.
pub struct JointGeometry<'a> {
    state: FitState<'a>,
    /// the source's vertices, normalized, [N, 3]; their normals [N, 3]
    points: wgpu::Buffer,
    normals: wgpu::Buffer,
    /// skinning weights of the vertices to the (fixed) ellipsoids
    skin: SkinningWeights,
    count: u32,
    parts: u32,
    adam: Adam,
    /// the fit loss's gradient at the affines of the last `evaluate`
    grad: Vec<f32>,
    /// the fit loss's weight in the joint objective (DESIGN 2.3: 1)
    fit_weight: f32,
}

impl<'a> JointGeometry<'a> {
    /// Takes over `state` (the fit of `source`), with Adam at `lr` on the affines.
    pub fn new(state: FitState<'a>, source: &Mesh, lr: f32) -> Result<JointGeometry<'a>, GpuError> {
        let gpu = state.problem.gpu;
        let count = count_u32("source vertices", source.vertex_count())?;
        if count == 0 {
            return Err(GpuError::Limit(
                "the joint stage needs a mesh with vertices".into(),
            ));
        }
        let parts = (state.ellipsoids.len() / ELLIPSOID_STRIDE) as u32;
        let positions: Vec<[f32; 3]> = source.positions.iter().map(|p| state.norm.apply(*p)).collect();
        let points = gpu.storage("joint vertices", &positions)?;
        let normals = gpu.storage("joint vertex normals", &source.normals)?;
        let ellipsoids = gpu.storage("joint ellipsoids", &state.ellipsoids)?;
        let mut enc = gpu.encoder();
        let skin = skinning::skinning_forward(gpu, &mut enc, &points, count, &ellipsoids, parts, LAMBDA)?;
        gpu.submit(enc);
        let adam = Adam::new(state.affines.len(), lr);
        Ok(JointGeometry {
            grad: vec![0.0; state.affines.len()],
            state,
            points,
            normals,
            skin,
            count,
            parts,
            adam,
            fit_weight: 1.0,
        })
    }

    /// The same with the fit loss weighted by `w` (0: the renders alone steer the affines).
    pub fn with_fit_weight(mut self, w: f32) -> JointGeometry<'a> {
        self.fit_weight = w;
        self
    }

    /// The current affines, [K, 12].
    pub fn affines(&self) -> &[f32] {
        &self.state.affines
    }

    /// The source's vertex positions under the current affines (the source's frame) and the
    /// fit loss there, whose gradient `step` then uses.
    pub async fn evaluate(&mut self) -> Result<(Vec<[f32; 3]>, f32), GpuError> {
        let gpu = self.state.problem.gpu;
        let affines = gpu.storage("joint affines", &self.state.affines)?;
        let mut enc = gpu.encoder();
        let warped = warp::warp_forward(
            gpu,
            &mut enc,
            &self.points,
            &self.normals,
            &self.skin.weights,
            &affines,
            self.count,
            self.parts,
        )?;
        gpu.submit(enc);
        let x: Vec<[f32; 3]> = gpu.read(&warped.points).await?;
        let positions = x
            .iter()
            .take(self.count as usize)
            .map(|p| self.state.norm.invert(*p))
            .collect();
        let (loss, grad) = self.state.loss_and_grad(&self.state.affines).await?;
        self.grad = grad.iter().map(|g| g * self.fit_weight).collect();
        Ok((positions, loss * self.fit_weight))
    }

    /// d(loss)/d(affines) [K, 12] of a loss whose gradient with respect to the vertex positions
    /// (the source's frame, at the current affines) is `dpositions` [N, 3]: through the warp,
    /// on the GPU.
    pub async fn render_gradient(&self, dpositions: &[[f32; 3]]) -> Result<Vec<f32>, GpuError> {
        let gpu = self.state.problem.gpu;
        if dpositions.len() != self.count as usize {
            return Err(GpuError::Limit(format!(
                "joint step: {} position gradients for {} vertices",
                dpositions.len(),
                self.count
            )));
        }
        let s = self.state.norm.scale;
        let dx: Vec<[f32; 3]> = dpositions.iter().map(|d| d.map(|v| v / s)).collect();
        // warp_backward sums in fixed point with a bound on each contribution: hand it the
        // gradient scaled to at most 1 and scale the result back.
        let peak = dx.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
        if !peak.is_finite() {
            return Err(GpuError::Failed(format!(
                "joint step: the renders' position gradient is {peak}"
            )));
        }
        if peak == 0.0 {
            return Ok(vec![0.0; self.state.affines.len()]);
        }
        let scaled: Vec<[f32; 3]> = dx.iter().map(|d| d.map(|v| v / peak)).collect();
        let affines = gpu.storage("joint affines", &self.state.affines)?;
        let d_warped = gpu.storage("joint d positions", &scaled)?;
        let k = self.parts as u64;
        let d_weights = gpu.storage_zeroed("joint d weights", self.count as u64 * k * 4)?;
        let d_affines = gpu.storage_zeroed("joint d affines", k * warp::AFFINE_STRIDE as u64 * 4)?;
        let mut enc = gpu.encoder();
        warp::warp_backward(
            gpu,
            &mut enc,
            &self.points,
            &self.skin.weights,
            &affines,
            &d_warped,
            self.count,
            self.parts,
            &d_weights,
            &d_affines,
        )?;
        gpu.submit(enc);
        let mut da: Vec<f32> = gpu.read(&d_affines).await?;
        da.truncate(self.state.affines.len());
        da.iter_mut().for_each(|v| *v *= peak);
        if da.iter().any(|v| !v.is_finite()) {
            return Err(GpuError::Failed(
                "joint step: the warp's gradient overflowed its fixed-point sums".into(),
            ));
        }
        Ok(da)
    }

    /// One Adam step on the affines: the fit loss's gradient from the last `evaluate` plus
    /// `dpositions` (as `render_gradient`). Returns the norm of the render part.
    pub async fn step(&mut self, dpositions: &[[f32; 3]]) -> Result<f32, GpuError> {
        let render = self.render_gradient(dpositions).await?;
        let norm = render.iter().map(|v| v * v).sum::<f32>().sqrt();
        let total: Vec<f32> = self.grad.iter().zip(&render).map(|(g, r)| g + r).collect();
        self.adam
            .step(&mut self.state.affines, &total)
            .map_err(|e| GpuError::Failed(e.to_string()))?;
        Ok(norm)
    }

    /// `source` warped by `affines` (say, the best step's), in its own frame.
    pub async fn mesh(&self, source: &Mesh, affines: &[f32]) -> Result<Mesh, GpuError> {
        crate::geometry::fit::warp_mesh(
            self.state.problem.gpu,
            source,
            &self.state.norm,
            &self.state.ellipsoids,
            affines,
        )
        .await
    }
}
