//! One declaration per struct the host shares with WGSL. `gpu_struct!` declares the Rust side
//! (`#[repr(C)]`, as written inside it) and records each field's name, byte offset and Rust
//! type, so that tests/kernel_registry.rs checks it field by field against the WGSL struct of
//! the same name in every registered kernel that declares one (`kernels::layouts` lists them
//! all). The WGSL side stays in the shader, where it is read beside the code that uses it.

/// One field of a host struct.
#[derive(Clone, Copy, Debug)]
pub struct Field {
    pub name: &'static str,
    pub offset: usize,
    /// The Rust type as written (`u32`, `f32`, `[u32; 2]`, ...).
    pub ty: &'static str,
}

/// A host struct's layout.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    pub name: &'static str,
    pub size: usize,
    pub fields: &'static [Field],
}

/// A struct declared by `gpu_struct!`.
pub trait HostStruct {
    const LAYOUT: Layout;
}

/// Declares a `#[repr(C)]` struct shared with WGSL and its `HostStruct::LAYOUT`.
#[macro_export]
macro_rules! gpu_struct {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $( $(#[$fmeta:meta])* $fvis:vis $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        $vis struct $name {
            $( $(#[$fmeta])* $fvis $field: $ty ),*
        }

        impl $crate::gpu::layout::HostStruct for $name {
            const LAYOUT: $crate::gpu::layout::Layout = $crate::gpu::layout::Layout {
                name: stringify!($name),
                size: ::core::mem::size_of::<$name>(),
                fields: &[$(
                    $crate::gpu::layout::Field {
                        name: stringify!($field),
                        offset: ::core::mem::offset_of!($name, $field),
                        ty: stringify!($ty),
                    }
                ),*],
            };
        }
    };
}
