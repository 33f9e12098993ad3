//! Rasterize: the visibility op of the differentiable renderer (Laine et al. 2020's split:
//! rasterize, interpolate, texture, antialias), as compute shaders with 32-bit atomics only.
//!
//! # Output contract
//!
//! `rasterize_forward` takes clip positions [V, N, 4] (one set per view) and triangles [F, 3]
//! and returns [V, H, W, 4] f32, row 0 at the top of the image, per pixel:
//! `(u, v, z/w, triangle_id + 1)`, or all zeros where no triangle covers the pixel centre.
//! (u, v) are perspective-correct barycentrics: an attribute interpolates as
//! `u * a0 + v * a1 + (1 - u - v) * a2` for the triangle's corners 0, 1, 2. z/w is the NDC depth
//! in [0, 1]. Triangle ids below 2^24 are exact in the f32 channel.
//!
//! - Coverage: vertices are snapped to a grid of 1/2^SUBPIXEL_BITS pixel; a pixel centre is
//!   inside when the three integer edge functions are positive, or zero on a top or left edge
//!   (top-left rule), so a mesh without gaps covers each pixel once. Both windings are drawn.
//! - Depth: nearest z/w (evaluated from the snapped positions) wins; at equal depth (equal f32
//!   bits) the smaller triangle id wins.
//! - Culling, not clipping: a triangle is not drawn when any corner has w <= 0, z outside
//!   [0, w] (in front of the near plane or beyond the far plane), or x or y outside the guard
//!   band [-2w, 2w]. `CameraRig` framing keeps normalized objects far inside it.
//! - Triangles with an index >= N and degenerate (zero snapped area) triangles are skipped.
//! - Images are at most MAX_SIDE pixels a side: with the guard band this bounds every
//!   edge-function operand by 2^19, which is what keeps the exact arithmetic within i32.
//!
//! The CPU reference (`reference::rasterize`) repeats the integer arithmetic exactly and the
//! depth arithmetic as the same unfused f32 operations in the same order, so ids match
//! exactly on backends that do not contract a * b + c into a fused multiply-add (lavapipe
//! does not; where one does, ties within one ulp of depth may resolve differently).
//!
//! Every `RasterVariant` (binned: tile lists and a per-tile pass with no per-pixel atomics, in
//! a pixel form for GPUs and a column form for CPU rasterizers; or the original per-pixel
//! atomics) gives this output bit for bit; `RasterVariant::best` picks one from the device
//! type and the shape, and tests force each.
//!
//! `rasterize_backward` maps d(loss)/d(u, v, z/w) per pixel to d(loss)/d(clip) [V, N, 4]
//! through the winners' barycentrics (coverage is piecewise constant; its gradient belongs to
//! antialias). Sums are fixed point (`grad_scale`, default CLIP_GRAD_SCALE), exact and
//! order-independent.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::render::fixed_point;

/// Subpixel precision of the snapped vertex positions, as in D3D-class hardware.
pub const SUBPIXEL_BITS: i32 = 8;
/// Largest image side: 2 x 1024 x 2^8 = 2^19, the operand bound of the exact edge functions.
pub const MAX_SIDE: u32 = 1024;
/// Default fixed-point scale of clip-position gradients: resolution 2^-12, range +-2^19 per
/// element, right for per-pixel gradients of order 1 (sum-reduced losses). With mean-reduced
/// losses raise it (or scale the loss), or small gradients round to zero.
pub const CLIP_GRAD_SCALE: f32 = 4096.0;

pub const RASTERIZE: Kernel = crate::kernel!("render/rasterize", 64);
/// The binned variant's passes; compiled after rasterize.wgsl, whose arithmetic it shares.
pub const RASTERIZE_BINNED: Kernel =
    crate::prefixed_kernel!("render/rasterize_binned", 64, ["render/rasterize"]);

/// `TILE` in rasterize_binned.wgsl: screen tiles are TILE x TILE pixels.
pub const TILE: u32 = 8;
/// Tile-list slots allocated per view-triangle, plus ENTRIES_PER_TILE per tile (big triangles
/// take a slot in every tile of their box they may cover); where a list runs past the
/// capacity, triangles spill to a per-view list every tile walks, which is slower but exact.
/// The benchmark spheres (8 views) need 1.24 (20K faces, 256^2) to 2.06 (20K, 512^2) and 3.93
/// (5K, 512^2) per triangle; binning by bounding box alone took 1.45, 2.53 and 5.43.
pub const ENTRIES_PER_TRIANGLE: u64 = 3;
/// See `ENTRIES_PER_TRIANGLE`.
pub const ENTRIES_PER_TILE: u64 = 8;

/// See `RasterVariant::best`: the image pixels per triangle from which CPU devices bin.
pub const CPU_BINNED_MIN_PIXELS: u64 = 8;

/// Ways to the same output (bit for bit: tests force each against the reference).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RasterVariant {
    /// Screen tiles: per-tile triangle lists (one atomic per triangle-tile), then one
    /// workgroup per tile, one invocation per pixel, keeping the nearest cover in registers:
    /// no atomics per pixel. Every invocation of a tile reads the same entries at once, which
    /// GPUs broadcast. The default on GPUs.
    BinnedPixels,
    /// The same bins; the tile pass gives each invocation a column of 8 pixels of a tile, so
    /// each triangle is loaded once per 8 pixels (see rasterize_forward_tile_by_column). For
    /// CPU rasterizers (lavapipe), where every load is a loop over the lanes.
    BinnedColumns,
    /// Per-pixel 32-bit atomics over each triangle's bounding box in [V, H, W] storage planes:
    /// a depth pass, an id pass and a resolve. Needs no bins, so it is kept for shapes whose
    /// bin scratch (48 bytes of clip corners per view-triangle) exceeds a storage binding.
    Atomic,
}

impl RasterVariant {
    pub const ALL: [RasterVariant; 3] = [
        RasterVariant::BinnedPixels,
        RasterVariant::BinnedColumns,
        RasterVariant::Atomic,
    ];

    /// The variant to use for `shape` on `gpu`, from the device type (never the adapter's
    /// name) and the shape: binned unless its buffers would not fit; on CPU devices the
    /// column form where triangles are big (at least `CPU_BINNED_MIN_PIXELS` image pixels per
    /// triangle) and the atomic one where they are small.
    ///
    /// Measured on lavapipe (2 cores, busy machine, UV spheres, 8 views; process CPU time,
    /// examples/raster_probe), column form / atomic: 5K faces at 512^2 (52 pixels per
    /// triangle) 0.56; 5K at 256^2 (13) 0.80; 20K at 512^2 (13) 0.80; 20K at 256^2 (3.3) 1.15;
    /// 80K at 512^2 (3.3) 1.21; 80K at 256^2 (0.8) 1.64 (earlier, by wall time: 500 faces at
    /// 256^2 and 512^2, 131 and 524 pixels per triangle, 0.6). The pixel form is 2-2.5x
    /// slower than the column form there.
    pub fn best(gpu: &Gpu, shape: RasterShape) -> RasterVariant {
        let fits = binned_sizes(gpu, shape)
            .iter()
            .all(|&b| gpu.check_storage_size("bins", b).is_ok());
        let pixels_per_triangle =
            (shape.width as u64 * shape.height as u64) / (shape.triangles.max(1) as u64);
        if !fits {
            RasterVariant::Atomic
        } else if gpu.info.device_type != wgpu::DeviceType::Cpu {
            RasterVariant::BinnedPixels
        } else if pixels_per_triangle >= CPU_BINNED_MIN_PIXELS {
            RasterVariant::BinnedColumns
        } else {
            RasterVariant::Atomic
        }
    }
}

/// Bytes of the binned variants' scratch: clip corners, tiles, entries, spill lists.
fn binned_sizes(gpu: &Gpu, shape: RasterShape) -> [u64; 4] {
    let vf = shape.views as u64 * shape.triangles as u64;
    let tiles = shape.views as u64 * shape.width.div_ceil(TILE) as u64 * shape.height.div_ceil(TILE) as u64;
    let limits = gpu.device.limits();
    let max = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
    [
        vf * 48,
        (2 * tiles + 1) * 4,
        ((vf * ENTRIES_PER_TRIANGLE + tiles * ENTRIES_PER_TILE) * 32).min(max / 32 * 32),
        (shape.views as u64 + vf) * 4,
    ]
}

crate::gpu_struct! {
    /// Mirrors `struct RasterParams` in shaders/render/rasterize.wgsl; shared by every entry.
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct RasterParams {
        /// input: V
        pub views: u32,
        /// input: N (vertices per view)
        pub vertices: u32,
        /// input: F
        pub triangles: u32,
        /// input: W
        pub width: u32,
        /// input: H
        pub height: u32,
        /// input: fixed-point scale of the backward accumulators
        pub grad_scale: f32,
        pub _pad: [u32; 2],
    }
}

/// The sizes one rasterization works with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RasterShape {
    pub views: u32,
    pub vertices: u32,
    pub triangles: u32,
    pub width: u32,
    pub height: u32,
}

impl RasterShape {
    pub fn pixels(&self) -> u64 {
        self.views as u64 * self.width as u64 * self.height as u64
    }

    pub fn validate(&self) -> Result<(), GpuError> {
        if self.width == 0 || self.height == 0 || self.width > MAX_SIDE || self.height > MAX_SIDE {
            return Err(GpuError::Limit(format!(
                "image {}x{}: sides must be 1..={MAX_SIDE} pixels (exact edge functions in i32)",
                self.width, self.height
            )));
        }
        if self.pixels() * 16 > u32::MAX as u64 || self.views as u64 * self.triangles as u64 > u32::MAX as u64
        {
            return Err(GpuError::Limit(format!(
                "{} views x {}x{} pixels x {} triangles overflows 32-bit indexing",
                self.views, self.width, self.height, self.triangles
            )));
        }
        if self.triangles >= 1 << 24 {
            return Err(GpuError::Limit(format!(
                "{} triangles: ids are stored in an f32 channel, exact below 2^24",
                self.triangles
            )));
        }
        Ok(())
    }

    fn params(&self, grad_scale: f32) -> RasterParams {
        RasterParams {
            views: self.views,
            vertices: self.vertices,
            triangles: self.triangles,
            width: self.width,
            height: self.height,
            grad_scale,
            _pad: [0; 2],
        }
    }
}

/// What the forward keeps: the output and the variant's scratch (reused by later calls of the
/// same shape through `rasterize_forward_into`).
pub struct Raster {
    /// [V, H, W, 4] (u, v, z/w, tri+1)
    pub rast: wgpu::Buffer,
    pub shape: RasterShape,
    pub variant: RasterVariant,
    /// Atomic: [V, H, W] ~bits(z/w) and [V, H, W] ~id of the nearest cover. Binned: clip
    /// corners [V, F, 3] vec4, tiles [2 V T + 1], entries [capacity, 2] vec4, spill [V + V F] (see
    /// rasterize_binned.wgsl).
    scratch: Vec<wgpu::Buffer>,
}

impl Raster {
    /// Buffers for `shape` with the variant `RasterVariant::best` picks.
    pub fn new(gpu: &Gpu, shape: RasterShape) -> Result<Raster, GpuError> {
        shape.validate()?;
        Raster::with_variant(gpu, shape, RasterVariant::best(gpu, shape))
    }

    /// Buffers for `shape` drawn with `variant`.
    pub fn with_variant(gpu: &Gpu, shape: RasterShape, variant: RasterVariant) -> Result<Raster, GpuError> {
        Raster::with_entry_capacity(gpu, shape, variant, None)
    }

    /// As `with_variant`, with the binned variants' tile-list capacity set to `entries` slots
    /// instead of the default (tests use a small one to exercise the spill path).
    pub fn with_entry_capacity(
        gpu: &Gpu,
        shape: RasterShape,
        variant: RasterVariant,
        entries: Option<u64>,
    ) -> Result<Raster, GpuError> {
        shape.validate()?;
        let scratch = match variant {
            RasterVariant::Atomic => vec![
                gpu.storage_zeroed("raster depth", shape.pixels() * 4)?,
                gpu.storage_zeroed("raster ids", shape.pixels() * 4)?,
            ],
            RasterVariant::BinnedPixels | RasterVariant::BinnedColumns => {
                let names = ["raster corners", "raster tiles", "raster entries", "raster spill"];
                let mut sizes = binned_sizes(gpu, shape);
                if let Some(n) = entries {
                    sizes[2] = n.max(1) * 32;
                }
                names
                    .iter()
                    .zip(sizes)
                    .map(|(name, bytes)| gpu.storage_zeroed(name, bytes))
                    .collect::<Result<_, _>>()?
            }
        };
        Ok(Raster {
            rast: gpu.storage_zeroed("rast", shape.pixels() * 16)?,
            shape,
            variant,
            scratch,
        })
    }
}

/// Records the rasterization of `triangles` seen through `clip`; see the module contract.
pub fn rasterize_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    clip: &wgpu::Buffer,      // [V, N, 4]
    triangles: &wgpu::Buffer, // [F, 3] u32
    shape: RasterShape,
) -> Result<Raster, GpuError> {
    let raster = Raster::new(gpu, shape)?;
    rasterize_forward_into(gpu, encoder, clip, triangles, &raster)?;
    Ok(raster)
}

/// As `rasterize_forward` with the variant chosen by the caller (tests force each).
pub fn rasterize_forward_variant(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    clip: &wgpu::Buffer,      // [V, N, 4]
    triangles: &wgpu::Buffer, // [F, 3] u32
    shape: RasterShape,
    variant: RasterVariant,
) -> Result<Raster, GpuError> {
    let raster = Raster::with_variant(gpu, shape, variant)?;
    rasterize_forward_into(gpu, encoder, clip, triangles, &raster)?;
    Ok(raster)
}

/// As `rasterize_forward`, writing into buffers allocated before (for loops of the same shape).
pub fn rasterize_forward_into(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    clip: &wgpu::Buffer,      // [V, N, 4]
    triangles: &wgpu::Buffer, // [F, 3] u32
    raster: &Raster,
) -> Result<(), GpuError> {
    let shape = raster.shape;
    shape.validate()?;
    let params = gpu.uniform("raster params", &shape.params(CLIP_GRAD_SCALE));
    let work = shape.views * shape.triangles;
    let drawn = shape.vertices > 0 && shape.triangles > 0;
    match raster.variant {
        RasterVariant::Atomic => {
            let [depth, ids] = &raster.scratch[..] else {
                unreachable!("atomic scratch is two planes")
            };
            encoder.clear_buffer(depth, 0, None);
            encoder.clear_buffer(ids, 0, None);
            if drawn {
                let bind = [&params, clip, triangles, depth, ids];
                gpu.dispatch(encoder, &RASTERIZE, "rasterize_forward_depth", &bind[..4], work);
                gpu.dispatch(encoder, &RASTERIZE, "rasterize_forward_id", &bind, work);
            }
            let bind = [&params, clip, triangles, depth, ids, &raster.rast];
            gpu.dispatch(
                encoder,
                &RASTERIZE,
                "rasterize_forward_resolve",
                &bind,
                shape.pixels() as u32,
            );
        }
        RasterVariant::BinnedPixels | RasterVariant::BinnedColumns => {
            let [corners, tiles, entries, spill] = &raster.scratch[..] else {
                unreachable!("binned scratch is four buffers")
            };
            encoder.clear_buffer(tiles, 0, None);
            encoder.clear_buffer(spill, 0, Some(shape.views as u64 * 4));
            let k = &RASTERIZE_BINNED;
            let tile_count = shape.views * shape.width.div_ceil(TILE) * shape.height.div_ceil(TILE);
            if drawn {
                let bind = [(0, &params), (1, clip), (2, triangles), (3, corners), (4, tiles)];
                gpu.dispatch_numbered(encoder, k, "rasterize_forward_bin", &bind, work);
                let bind = [(0, &params), (4, tiles)];
                gpu.dispatch_numbered(encoder, k, "rasterize_forward_bin_scan", &bind, 64);
                let bind = [(0, &params), (3, corners), (4, tiles), (5, entries), (6, spill)];
                gpu.dispatch_numbered(encoder, k, "rasterize_forward_bin_fill", &bind, work);
            }
            let bind = [
                (0, &params),
                (3, corners),
                (4, tiles),
                (5, entries),
                (6, spill),
                (7, &raster.rast),
            ];
            // One workgroup per tile, or per 8 tiles in the column form (the grid is split in 2D
            // past 65,535 workgroups).
            let (entry, groups) = match raster.variant {
                RasterVariant::BinnedColumns => ("rasterize_forward_tile_by_column", tile_count.div_ceil(8)),
                _ => ("rasterize_forward_tile", tile_count),
            };
            gpu.dispatch_numbered(encoder, k, entry, &bind, groups * k.workgroup_size);
        }
    }
    Ok(())
}

/// Records d(loss)/d(u, v, z/w) [V, H, W, 4] -> d(loss)/d(clip) [V, N, 4] (new f32 buffer).
#[allow(clippy::too_many_arguments)]
pub fn rasterize_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    clip: &wgpu::Buffer,      // [V, N, 4]
    triangles: &wgpu::Buffer, // [F, 3] u32
    rast: &wgpu::Buffer,      // [V, H, W, 4] from rasterize_forward
    drast: &wgpu::Buffer,     // [V, H, W, 4] (d u, d v, d z/w, ignored)
    shape: RasterShape,
    grad_scale: f32,
) -> Result<wgpu::Buffer, GpuError> {
    shape.validate()?;
    check_scale(grad_scale)?;
    let count = shape.views as u64 * shape.vertices as u64 * 4;
    let fixed = fixed_point::accumulator(gpu, "dclip fixed", count)?; // [V, N, 4] i32
    if shape.vertices > 0 && shape.triangles > 0 {
        let params = gpu.uniform("raster params", &shape.params(grad_scale));
        gpu.dispatch(
            encoder,
            &RASTERIZE,
            "rasterize_backward",
            &[&params, clip, triangles, rast, drast, &fixed],
            shape.pixels() as u32,
        );
    }
    fixed_point::fixed_to_float(gpu, encoder, &fixed, count as u32, grad_scale, "dclip")
}

/// A fixed-point scale must be a positive finite number.
pub fn check_scale(grad_scale: f32) -> Result<(), GpuError> {
    if grad_scale.is_finite() && grad_scale > 0.0 {
        Ok(())
    } else {
        Err(GpuError::Limit(format!(
            "gradient scale {grad_scale} must be positive and finite"
        )))
    }
}
