//! Chamfer-L1 on the GPU (`shaders/geometry/chamfer.wgsl`): the averaged two-way distance
//! Ch(A, B) = 0.5 (mean_a min_b |a - b| + mean_b min_a |a - b|), the part-aware
//! D_part(A, B) = Ch(A, B) + sum_i Ch(A_i, B_i) over parts non-empty on both sides, and the
//! symmetry term D_sym(X) = Ch(X, mirror(X)) (`shaders/geometry/mirror.wgsl`). Forward:
//! nearest index and distance per point in both directions, then the loss; backward to both
//! clouds, scattered in 64-bit fixed point (exact, so bit-reproducible). The CPU reference is
//! `crate::reference::chamfer`.
//!
//! Brute force, O(NA NB): the other cloud read through 64-point workgroup-memory tiles, or
//! shared by subgroup broadcast (`ChamferVariant`).
//! Measured on lavapipe (2 shared cores, `geometry::bench::bench_geometry`), D_part of two
//! clouds of P points: forward 7.5 ms (subgroup) / 46-67 ms (tiled) at P = 2,048, 105 / 760-1075
//! ms at P = 8,192; backward 1.0 / 3.5 ms. The forward grows as NA NB, so one fit step stays
//! interactive up to about 8,192 points a side; beyond that use a spatial structure.

use crate::geometry::fixed_point::check_binding;
use crate::gpu::{Gpu, GpuError, Kernel};

pub static CHAMFER_KERNEL: Kernel = crate::prefixed_kernel!("geometry/chamfer", 64, ["geometry/fixed_point"]);
pub static MIRROR_KERNEL: Kernel = crate::prefixed_kernel!("geometry/mirror", 64, ["geometry/fixed_point"]);
/// The nearest-neighbour pass sharing points by subgroup broadcast (see its WGSL for why).
/// Browsers require `enable subgroups;` before subgroup builtins, while naga 30 (native wgpu)
/// rejects that directive as not yet implemented and accepts the builtins whenever the
/// device has the feature; so the directive is prepended on wasm32 only.
#[cfg(target_arch = "wasm32")]
pub static CHAMFER_SUBGROUP_KERNEL: Kernel = crate::prefixed_kernel!(
    "geometry/chamfer_subgroup",
    64,
    ["geometry/enable_subgroups", "geometry/fixed_point"]
);
#[cfg(not(target_arch = "wasm32"))]
pub static CHAMFER_SUBGROUP_KERNEL: Kernel =
    crate::prefixed_kernel!("geometry/chamfer_subgroup", 64, ["geometry/fixed_point"]);

/// `R` in chamfer_subgroup.wgsl: self points per invocation of the subgroup pass.
pub const SUBGROUP_POINTS_PER_INVOCATION: u32 = 16;

/// Variants of the nearest-neighbour pass; every one gives identical outputs (tests force
/// each against the same reference).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChamferVariant {
    /// 64-point workgroup-memory tiles: portable, and the right shape for GPUs.
    Tiled,
    /// 8-lane subgroup broadcast, 16 self points per invocation: 6x (2,048 points a side) to
    /// 8x (8,192) faster than `Tiled` on lavapipe.
    Subgroup,
}

impl ChamferVariant {
    /// Whether `gpu` can run this variant: the subgroup one needs the feature and subgroups
    /// of at least 8 lanes.
    pub fn available(self, gpu: &Gpu) -> bool {
        match self {
            ChamferVariant::Tiled => true,
            ChamferVariant::Subgroup => gpu.caps.subgroups && gpu.info.subgroup_min_size >= 8,
        }
    }

    /// The variant to use on `gpu`, from capabilities (never the adapter's name). Subgroup
    /// broadcast wins on CPU rasterizers, where tile loads are the cost; on GPUs, whose
    /// workgroup memory is cheap, the tiled pass is the textbook choice, so the subgroup one
    /// is picked only for CPU devices until it is timed on GPUs.
    pub fn best(gpu: &Gpu) -> ChamferVariant {
        if gpu.info.device_type == wgpu::DeviceType::Cpu && ChamferVariant::Subgroup.available(gpu) {
            ChamferVariant::Subgroup
        } else {
            ChamferVariant::Tiled
        }
    }
}

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 3] {
    [&CHAMFER_KERNEL, &MIRROR_KERNEL, &CHAMFER_SUBGROUP_KERNEL]
}

/// No neighbour (a part empty in the other cloud, or an unlabelled point).
pub const NONE: u32 = u32::MAX;
/// Default eps in r = sqrt(d^2 + eps): 1e-10 is a 1e-5 floor on r, far below the spacing of
/// a few thousand samples of a unit-diagonal shape, and keeps the gradient finite at d = 0.
pub const DEFAULT_EPS: f32 = 1e-10;

crate::gpu_struct! {
    /// Mirrors `ChamferParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ChamferParams {
        /// input: points in the self cloud (A for the counts and loss passes)
        pub self_count: u32,
        /// input: points in the other cloud (B for the counts and loss passes)
        pub other_count: u32,
        /// input: K; 0 = plain Chamfer
        pub part_count: u32,
        /// input: 0 when self is A, 1 when self is B
        pub self_side: u32,
        /// input: r = sqrt(d^2 + eps)
        pub eps: f32,
        /// input: gradient of the caller's loss with respect to D_part (backward only)
        pub d_loss: f32,
        /// input: bits of the f32 `chamfer_max_contribution(NA, NB)` (backward only)
        pub max_contribution_bits: u32,
        pub _pad1: u32,
    }
}

crate::gpu_struct! {
    /// Mirrors `MirrorParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct MirrorParams {
        /// input: unit plane normal
        pub normal: [f32; 3],
        /// input: n . x on the plane
        pub offset: f32,
        /// input: N
        pub point_count: u32,
        pub _pad: [u32; 3],
    }
}

/// A mirror plane {x : normal . x = offset}; `normal` is normalized on use.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: [f32; 3],
    pub offset: f32,
}

impl Plane {
    /// The plane with a unit normal, or an error for a zero or non-finite one.
    pub fn normalized(&self) -> Result<Plane, GpuError> {
        let n = glam::Vec3::from(self.normal);
        let len = n.length();
        if !(len > 0.0 && len.is_finite() && self.offset.is_finite()) {
            return Err(GpuError::Limit(format!("mirror plane {self:?} has no direction")));
        }
        Ok(Plane {
            normal: (n / len).into(),
            offset: self.offset / len,
        })
    }
}

/// The forward's outputs on the GPU.
pub struct ChamferMatches {
    pub count_a: u32,
    pub count_b: u32,
    pub part_count: u32,
    pub eps: f32,
    /// [NA, 4] u32: nearest in B, nearest in B of the same part (NONE if none), coef_g and
    /// coef_p as f32 bits (the point's weight in D_part)
    pub matches_a: wgpu::Buffer,
    /// [NA, 2] f32: r to the nearest, r to the part nearest (0 if none)
    pub distances_a: wgpu::Buffer,
    /// [NB, 4] u32, as matches_a with A and B swapped
    pub matches_b: wgpu::Buffer,
    /// [NB, 2] f32
    pub distances_b: wgpu::Buffer,
    /// [2, K] u32 (at least 1 element): points per part in A, then in B
    pub counts: wgpu::Buffer,
    /// [2] f32: D_part, and its global term Ch(A, B)
    pub loss: wgpu::Buffer,
}

fn params(
    self_count: u32,
    other_count: u32,
    part_count: u32,
    self_side: u32,
    eps: f32,
    d_loss: f32,
) -> ChamferParams {
    ChamferParams {
        self_count,
        other_count,
        part_count,
        self_side,
        eps,
        d_loss,
        max_contribution_bits: chamfer_max_contribution(self_count, other_count).to_bits(),
        _pad1: 0,
    }
}

/// The largest |contribution| the backward's fixed point takes: a point's gradient slot gets
/// at most 2 max(NA, NB) + 2 of them (its own two matches and being matched by every point of
/// the other cloud, globally and within its part).
pub fn chamfer_max_contribution(count_a: u32, count_b: u32) -> f32 {
    crate::geometry::fixed_point::max_contribution(2 * count_a.max(count_b) + 2)
}

/// Records the forward of D_part(A, B) (plain Chamfer when `part_count` is 0, labels then
/// unused and may be None). `a` [NA, 3] f32, `labels_a` [NA] u32 (a label >= K is "no part"),
/// likewise for B. Both clouds must be non-empty. Uses `ChamferVariant::best(gpu)`.
#[allow(clippy::too_many_arguments)]
pub fn chamfer_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    a: &wgpu::Buffer,
    labels_a: Option<&wgpu::Buffer>,
    count_a: u32,
    b: &wgpu::Buffer,
    labels_b: Option<&wgpu::Buffer>,
    count_b: u32,
    part_count: u32,
    eps: f32,
) -> Result<ChamferMatches, GpuError> {
    let variant = ChamferVariant::best(gpu);
    chamfer_forward_with(
        gpu, encoder, a, labels_a, count_a, b, labels_b, count_b, part_count, eps, variant,
    )
}

/// `chamfer_forward` with the nearest-neighbour variant named (tests force each).
#[allow(clippy::too_many_arguments)]
pub fn chamfer_forward_with(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    a: &wgpu::Buffer,
    labels_a: Option<&wgpu::Buffer>,
    count_a: u32,
    b: &wgpu::Buffer,
    labels_b: Option<&wgpu::Buffer>,
    count_b: u32,
    part_count: u32,
    eps: f32,
    variant: ChamferVariant,
) -> Result<ChamferMatches, GpuError> {
    if !variant.available(gpu) {
        return Err(GpuError::Limit(format!(
            "this device cannot run the {variant:?} Chamfer variant"
        )));
    }
    if count_a == 0 || count_b == 0 {
        return Err(GpuError::Limit(format!(
            "Chamfer needs two non-empty clouds, got {count_a} and {count_b} points"
        )));
    }
    if !(eps >= 0.0 && eps.is_finite()) {
        return Err(GpuError::Limit(format!(
            "Chamfer eps = {eps} must be finite and >= 0"
        )));
    }
    let (na, nb) = (count_a as u64, count_b as u64);
    check_binding("Chamfer A [NA, 3] f32", a, na * 12)?;
    check_binding("Chamfer B [NB, 3] f32", b, nb * 12)?;
    let dummy;
    let (la, lb) = match (labels_a, labels_b) {
        (Some(la), Some(lb)) => {
            check_binding("labels A [NA] u32", la, na * 4)?;
            check_binding("labels B [NB] u32", lb, nb * 4)?;
            (la, lb)
        }
        _ if part_count == 0 => {
            dummy = gpu.storage_zeroed("Chamfer unused labels", na.max(nb) * 4)?;
            (&dummy, &dummy)
        }
        _ => {
            return Err(GpuError::Limit(
                "part-aware Chamfer needs labels for both clouds".into(),
            ))
        }
    };
    let out = ChamferMatches {
        count_a,
        count_b,
        part_count,
        eps,
        matches_a: gpu.storage_zeroed("Chamfer matches A [NA, 4]", na * 16)?,
        distances_a: gpu.storage_zeroed("Chamfer distances A [NA, 2]", na * 8)?,
        matches_b: gpu.storage_zeroed("Chamfer matches B [NB, 4]", nb * 16)?,
        distances_b: gpu.storage_zeroed("Chamfer distances B [NB, 2]", nb * 8)?,
        counts: gpu.storage_zeroed("Chamfer part counts [2, K]", 2 * part_count as u64 * 4)?,
        loss: gpu.storage_zeroed("Chamfer loss [2]", 8)?,
    };
    let pa = gpu.uniform(
        "Chamfer params A",
        &params(count_a, count_b, part_count, 0, eps, 0.0),
    );
    let pb = gpu.uniform(
        "Chamfer params B",
        &params(count_b, count_a, part_count, 1, eps, 0.0),
    );
    let k = &CHAMFER_KERNEL;
    // The subgroup pass handles SUBGROUP_POINTS_PER_INVOCATION self points per invocation.
    let (nearest, entry, per) = match variant {
        ChamferVariant::Tiled => (&CHAMFER_KERNEL, "chamfer_forward", 1),
        ChamferVariant::Subgroup => (
            &CHAMFER_SUBGROUP_KERNEL,
            "chamfer_subgroup_forward",
            SUBGROUP_POINTS_PER_INVOCATION,
        ),
    };
    gpu.dispatch(
        encoder,
        nearest,
        entry,
        &[&pa, a, la, b, lb, &out.matches_a, &out.distances_a],
        count_a.div_ceil(per),
    );
    gpu.dispatch(
        encoder,
        nearest,
        entry,
        &[&pb, b, lb, a, la, &out.matches_b, &out.distances_b],
        count_b.div_ceil(per),
    );
    if part_count > 0 {
        gpu.dispatch(
            encoder,
            k,
            "chamfer_forward_counts",
            &[&pa, la, lb, &out.counts],
            part_count,
        );
    }
    gpu.dispatch(
        encoder,
        k,
        "chamfer_forward_coefficients",
        &[&pa, la, &out.counts, &out.matches_a],
        count_a,
    );
    gpu.dispatch(
        encoder,
        k,
        "chamfer_forward_coefficients",
        &[&pb, lb, &out.counts, &out.matches_b],
        count_b,
    );
    gpu.dispatch(
        encoder,
        k,
        "chamfer_forward_loss",
        &[
            &pa,
            &out.matches_a,
            &out.distances_a,
            &out.matches_b,
            &out.distances_b,
            &out.loss,
        ],
        1,
    );
    Ok(out)
}

/// Records the backward of `d_loss * D_part(A, B)`: adds to `d_a` [NA, 3] and `d_b` [NB, 3].
/// Exact and order-independent (64-bit fixed point); a contribution of
/// `chamfer_max_contribution` or more, NaN or Inf makes that cloud's whole gradient NaN.
#[allow(clippy::too_many_arguments)]
pub fn chamfer_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    a: &wgpu::Buffer,
    b: &wgpu::Buffer,
    matches: &ChamferMatches,
    d_loss: f32,
    d_a: &wgpu::Buffer,
    d_b: &wgpu::Buffer,
) -> Result<(), GpuError> {
    let (na, nb) = (matches.count_a as u64, matches.count_b as u64);
    check_binding("Chamfer A [NA, 3] f32", a, na * 12)?;
    check_binding("Chamfer B [NB, 3] f32", b, nb * 12)?;
    check_binding("d_a [NA, 3] f32", d_a, na * 12)?;
    check_binding("d_b [NB, 3] f32", d_b, nb * 12)?;
    let m = matches;
    let acc_a = gpu.storage_zeroed("Chamfer accumulator A [NA, 3, 2] u32", na * 24 + 4)?;
    let acc_b = gpu.storage_zeroed("Chamfer accumulator B [NB, 3, 2] u32", nb * 24 + 4)?;
    let pa = gpu.uniform(
        "Chamfer params A",
        &params(m.count_a, m.count_b, m.part_count, 0, m.eps, d_loss),
    );
    let pb = gpu.uniform(
        "Chamfer params B",
        &params(m.count_b, m.count_a, m.part_count, 1, m.eps, d_loss),
    );
    let k = &CHAMFER_KERNEL;
    gpu.dispatch(
        encoder,
        k,
        "chamfer_backward",
        &[&pa, a, b, &m.matches_a, &acc_a, &acc_b],
        m.count_a,
    );
    gpu.dispatch(
        encoder,
        k,
        "chamfer_backward",
        &[&pb, b, a, &m.matches_b, &acc_b, &acc_a],
        m.count_b,
    );
    gpu.dispatch(
        encoder,
        k,
        "chamfer_backward_finalize",
        &[&pa, &acc_a, d_a],
        3 * m.count_a,
    );
    gpu.dispatch(
        encoder,
        k,
        "chamfer_backward_finalize",
        &[&pb, &acc_b, d_b],
        3 * m.count_b,
    );
    Ok(())
}

fn mirror_params(plane: Plane, point_count: u32) -> Result<MirrorParams, GpuError> {
    let p = plane.normalized()?;
    Ok(MirrorParams {
        normal: p.normal,
        offset: p.offset,
        point_count,
        _pad: [0; 3],
    })
}

/// Records the reflection of `points` ([N, 3] f32) over `plane`; returns the [N, 3] result.
pub fn mirror_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    point_count: u32,
    plane: Plane,
) -> Result<wgpu::Buffer, GpuError> {
    check_binding("points [N, 3] f32", points, point_count as u64 * 12)?;
    let params = gpu.uniform("mirror params", &mirror_params(plane, point_count)?);
    let out = gpu.storage_zeroed("mirrored points [N, 3]", point_count as u64 * 12)?;
    gpu.dispatch(
        encoder,
        &MIRROR_KERNEL,
        "mirror_forward",
        &[&params, points, &out],
        point_count,
    );
    Ok(out)
}

/// Records the reflection's backward: adds H d_mirrored to `d_points` (both [N, 3] f32).
pub fn mirror_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    d_mirrored: &wgpu::Buffer,
    point_count: u32,
    plane: Plane,
    d_points: &wgpu::Buffer,
) -> Result<(), GpuError> {
    check_binding("d_mirrored [N, 3] f32", d_mirrored, point_count as u64 * 12)?;
    check_binding("d_points [N, 3] f32", d_points, point_count as u64 * 12)?;
    let params = gpu.uniform("mirror params", &mirror_params(plane, point_count)?);
    gpu.dispatch(
        encoder,
        &MIRROR_KERNEL,
        "mirror_backward",
        &[&params, d_mirrored, d_points],
        point_count,
    );
    Ok(())
}

/// D_sym(X) = Ch(X, mirror(X)) as recorded by `symmetry_forward`.
pub struct Symmetry {
    pub plane: Plane,
    /// [N, 3] f32
    pub mirrored: wgpu::Buffer,
    /// loss[0] (= loss[1]) is D_sym
    pub matches: ChamferMatches,
}

/// Records D_sym of `points` ([N, 3] f32) over `plane`.
pub fn symmetry_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    point_count: u32,
    plane: Plane,
    eps: f32,
) -> Result<Symmetry, GpuError> {
    let mirrored = mirror_forward(gpu, encoder, points, point_count, plane)?;
    let matches = chamfer_forward(
        gpu,
        encoder,
        points,
        None,
        point_count,
        &mirrored,
        None,
        point_count,
        0,
        eps,
    )?;
    Ok(Symmetry {
        plane,
        mirrored,
        matches,
    })
}

/// Records the backward of `d_loss * D_sym`: adds to `d_points` [N, 3] through both the cloud
/// and its mirror image.
pub fn symmetry_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    symmetry: &Symmetry,
    d_loss: f32,
    d_points: &wgpu::Buffer,
) -> Result<(), GpuError> {
    let n = symmetry.matches.count_a;
    let d_mirrored = gpu.storage_zeroed("d_mirrored [N, 3]", n as u64 * 12)?;
    chamfer_backward(
        gpu,
        encoder,
        points,
        &symmetry.mirrored,
        &symmetry.matches,
        d_loss,
        d_points,
        &d_mirrored,
    )?;
    mirror_backward(gpu, encoder, &d_mirrored, n, symmetry.plane, d_points)
}
