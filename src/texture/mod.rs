//! The texture style network (DESIGN 2.2): Magenta's arbitrary image stylization, a MobileNetV2
//! style predictor (style image -> 100-d style code) and a transformer with conditional
//! instance norm (content image + style code -> stylized image).
//!
//! Owns the network's weights and layer descriptions. The CPU forward is in
//! `reference::style`; the WGSL kernels build on the same layer structs. May not read files in
//! the wasm build: weights arrive as bytes (the page fetches them).

pub mod activation_backward;
pub mod atlas;
pub mod bench;
pub mod conv2d;
pub mod conv2d_backward;
pub mod conv2d_colanes_unrolled;
pub mod gpu_map;
pub mod instance_norm;
pub mod instance_norm_backward;
pub mod network;
pub mod pool;
pub mod stylize;
pub mod train;
pub mod weights;
#[cfg(not(target_arch = "wasm32"))]
pub mod weights_folder;

pub use weights::{StyleNetwork, StyleWeights, WeightsError};

/// An image or activation on the CPU: `[H, W, C]` f32, row-major, channels last (the layout
/// DESIGN 3 fixes for images on the GPU, so buffers copy across unchanged).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    /// [height, width, channels]
    pub data: Vec<f32>,
}

impl FeatureMap {
    pub fn zeros(height: usize, width: usize, channels: usize) -> Self {
        FeatureMap {
            height,
            width,
            channels,
            data: vec![0.0; height * width * channels],
        }
    }

    /// Wraps `data`; None when its length is not `height * width * channels`.
    pub fn from_vec(height: usize, width: usize, channels: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == height * width * channels).then_some(FeatureMap {
            height,
            width,
            channels,
            data,
        })
    }

    /// The `channels` values of pixel (y, x).
    pub fn pixel(&self, y: usize, x: usize) -> &[f32] {
        let i = (y * self.width + x) * self.channels;
        &self.data[i..i + self.channels]
    }
}
