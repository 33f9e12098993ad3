//! StyleNet for the web: 3DStyleNet (ICCV 2021) as one crate that runs natively and in the
//! browser on WebGPU. Data flows one way: bytes -> `io` (glTF to `Mesh`) -> `gpu` buffers ->
//! `geometry` and `texture` -> `render` -> `loss` -> `optim` -> back to `io` (GLB bytes).

pub mod demo;
pub mod error;
pub mod finetune;
pub mod geometry;
pub mod gpu;
pub mod io;
pub mod kernels;
pub mod loss;
pub mod mesh;
pub mod optim;
pub mod pipeline;
pub mod reference;
pub mod render;
pub mod texture;

#[cfg(target_arch = "wasm32")]
mod web;

pub use error::Error;
pub use mesh::Mesh;
