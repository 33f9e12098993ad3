//! A WGSL kernel family compiled into the binary: one file per op, entry points
//! `<op>_forward` and `<op>_backward[_what]`.

/// One WGSL source file. `workgroup_size` must equal the file's `@workgroup_size` (x only; a
/// test checks every kernel), since `Gpu::dispatch` derives workgroup counts from it.
pub struct Kernel {
    pub name: &'static str,
    pub source: &'static str,
    pub workgroup_size: u32,
}

/// Declares a `Kernel` for `shaders/<path>.wgsl`.
#[macro_export]
macro_rules! kernel {
    ($path:literal, $wg:expr) => {
        $crate::gpu::Kernel {
            name: $path,
            source: include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $path, ".wgsl")),
            workgroup_size: $wg,
        }
    };
}
