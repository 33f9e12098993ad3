//! The kernel registry: every WGSL compute kernel the crate can dispatch, with its variants, in
//! one list. The `Kernel`s stay beside the code that dispatches them (each stage module's
//! `kernels()`); this is where they are all named, so that one native test
//! (tests/kernel_registry.rs) compiles every one with naga and checks that no kernel declared in
//! src/ is missing here. A new kernel goes into its module's `kernels()`; a new module's list
//! goes into `all()`.

use crate::gpu::Kernel;

/// When a registered kernel can be dispatched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Needs {
    /// Any WebGPU device.
    Nothing,
    /// Only where the adapter has subgroups (`gpu::Caps::subgroups`); chosen by capability.
    Subgroups,
}

/// One dispatchable kernel and what it needs of the device.
#[derive(Clone, Copy)]
pub struct Registered {
    pub kernel: &'static Kernel,
    pub needs: Needs,
    /// Generated on first use by `texture::conv2d_colanes_unrolled` (native builds only).
    pub generated: bool,
}

/// Every kernel of this build (native builds add the generated co-lanes entries), each once.
pub fn all() -> Vec<Registered> {
    use crate::{geometry, loss, render, texture};
    let mut kernels: Vec<&'static Kernel> = Vec::new();
    kernels.extend(geometry::sample::kernels());
    kernels.extend(geometry::skinning::kernels());
    kernels.extend(geometry::warp::kernels());
    kernels.extend(geometry::ellipsoid_surface::kernels());
    kernels.extend(geometry::chamfer::kernels());
    kernels.extend(geometry::network::kernels());
    kernels.extend(geometry::voxel::kernels());
    kernels.extend(geometry::conv3d::kernels());
    kernels.extend(render::kernels());
    kernels.extend(loss::content::kernels());
    kernels.extend(loss::mask::kernels());
    kernels.extend(loss::style::kernels());
    kernels.extend(texture::conv2d::kernels());
    kernels.extend(texture::conv2d_backward::kernels());
    kernels.extend(texture::instance_norm::kernels());
    kernels.extend(texture::instance_norm_backward::kernels());
    kernels.extend(texture::activation_backward::kernels());
    kernels.extend(texture::pool::kernels());
    let mut seen = std::collections::HashSet::new();
    kernels
        .into_iter()
        // A module may list a kernel another also dispatches; the registry names it once.
        .filter(|k| seen.insert(k.name))
        .map(|kernel| Registered {
            kernel,
            needs: if uses_subgroups(kernel.source) {
                Needs::Subgroups
            } else {
                Needs::Nothing
            },
            // `conv2d_colanes_unrolled::Entry::kernel` names each generated module
            // `<generic kernel>:<entry>`.
            generated: kernel.name.contains(':'),
        })
        .collect()
}

/// Whether WGSL text calls a subgroup builtin (`subgroupAdd`, `subgroupBroadcast`, ...) or
/// reads a subgroup built-in value. The registry test checks the answer both ways: a kernel
/// marked `Nothing` validates without subgroups, one marked `Subgroups` does not.
fn uses_subgroups(source: &str) -> bool {
    source.match_indices("subgroup").any(|(i, _)| {
        let after = source[i + "subgroup".len()..].chars().next();
        after.is_some_and(|c| c.is_ascii_uppercase()) || source[..i].ends_with("@builtin(")
    })
}

/// Every struct the host shares with WGSL (declared by `gpu_struct!`), for the registry test
/// to check field by field against the kernels' WGSL structs of the same name.
pub fn layouts() -> Vec<crate::gpu::layout::Layout> {
    use crate::gpu::layout::HostStruct;
    use crate::{geometry as g, loss as l, render as r, texture as t};
    vec![
        g::conv3d::Conv3dParams::LAYOUT,
        g::voxel::GatherParams::LAYOUT,
        g::ellipsoid_surface::EllipsoidSurfaceParams::LAYOUT,
        g::network::LinearParams::LAYOUT,
        g::network::ResidualParams::LAYOUT,
        g::network::PoolParams::LAYOUT,
        g::skinning::SkinningParams::LAYOUT,
        g::warp::WarpParams::LAYOUT,
        g::sample::SampleParams::LAYOUT,
        g::chamfer::ChamferParams::LAYOUT,
        g::chamfer::MirrorParams::LAYOUT,
        r::texture::TextureParams::LAYOUT,
        r::preview::Vertex::LAYOUT,
        r::preview::FrameUniforms::LAYOUT,
        r::preview::MaterialUniforms::LAYOUT,
        r::camera::CameraParams::LAYOUT,
        r::antialias::AntialiasParams::LAYOUT,
        r::fixed_point::FixedParams::LAYOUT,
        r::rasterize::RasterParams::LAYOUT,
        r::interpolate::InterpolateParams::LAYOUT,
        r::bench::RasterPipelineParams::LAYOUT,
        l::content::ContentParams::LAYOUT,
        l::mask::CompositeParams::LAYOUT,
        l::mask::MaskWeightsParams::LAYOUT,
        l::style::StyleParams::LAYOUT,
        t::activation_backward::ActivationParams::LAYOUT,
        t::instance_norm::NormParams::LAYOUT,
        t::pool::PoolParams::LAYOUT,
        t::conv2d::ConvParams::LAYOUT,
        t::conv2d_backward::DepthwiseBackwardParams::LAYOUT,
        t::conv2d_backward::ConvBackwardParams::LAYOUT,
    ]
}
