//! What the scatter-gradient kernels share: the WGSL prefixes (`shaders/geometry/fixed_point.wgsl`,
//! `ellipsoid.wgsl`) that are concatenated before a kernel's own source, the fixed-point
//! overflow guard, and binding-size checks. The scheme is `sample_surface`'s: 64-bit
//! two's-complement sums of 2^-40 units, exact and order-independent.

use crate::gpu::GpuError;

/// A `Kernel` for `shaders/<path>.wgsl` with the named prefix files (same folder layout)
/// prepended, so shared WGSL helpers are written once.
#[macro_export]
macro_rules! prefixed_kernel {
    ($path:literal, $wg:expr, [$($prefix:literal),*]) => {
        $crate::gpu::Kernel {
            name: $path,
            source: concat!(
                $(include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $prefix, ".wgsl")),)*
                include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $path, ".wgsl"))
            ),
            workgroup_size: $wg,
        }
    };
}

pub use crate::geometry::sample::{FIXED_POINT_BITS, FIXED_POINT_RANGE_LOG2};

/// The largest |contribution| a slot that receives `count` of them can take without
/// overflowing its 64-bit sum: 2^23 / count.
pub fn max_contribution(count: u32) -> f32 {
    crate::geometry::sample::max_contribution(count)
}

/// `x` in 2^-40 units, truncated toward zero, as `to_fixed` in the WGSL.
pub fn to_fixed(x: f32) -> i64 {
    crate::reference::sample::to_fixed(x)
}

/// A fixed-point sum as the nearest f32, as `fixed_to_f32` in the WGSL.
pub fn fixed_to_f32(sum: i64) -> f32 {
    sum as f32 * (1.0 / (1u64 << FIXED_POINT_BITS) as f32)
}

/// Errors unless `buffer` holds at least `bytes` (the shape `what` describes).
pub fn check_binding(what: &str, buffer: &wgpu::Buffer, bytes: u64) -> Result<(), GpuError> {
    if buffer.size() < bytes {
        return Err(GpuError::Limit(format!(
            "{what} holds {} bytes, needs {bytes}",
            buffer.size()
        )));
    }
    Ok(())
}

/// Errors unless a CPU array has the length its shape asks for.
pub fn check_len(what: &str, len: usize, want: usize) -> Result<(), GpuError> {
    if len != want {
        return Err(GpuError::Limit(format!(
            "{what} has {len} elements, expected {want}"
        )));
    }
    Ok(())
}

/// `n` as a u32 element count, or an error naming `what`.
pub fn count_u32(what: &str, n: usize) -> Result<u32, GpuError> {
    u32::try_from(n).map_err(|_| GpuError::Limit(format!("{what}: {n} does not fit a u32 count")))
}
