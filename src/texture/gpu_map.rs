//! A feature map on the GPU: `[H, W, C]` f32 channels last in one storage buffer, the same
//! layout as `texture::FeatureMap`, so uploads and readbacks copy bytes unchanged.

use crate::gpu::{Gpu, GpuError};
use crate::texture::FeatureMap;

/// Cloning shares the buffer (wgpu buffers are reference-counted handles).
#[derive(Clone)]
pub struct GpuMap {
    /// [height, width, channels] f32
    pub buffer: wgpu::Buffer,
    pub height: u32,
    pub width: u32,
    pub channels: u32,
}

impl GpuMap {
    pub fn len(&self) -> u64 {
        self.height as u64 * self.width as u64 * self.channels as u64
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// An uninitialized (zeroed) map, size-checked against the binding limit first.
    pub fn zeroed(
        gpu: &Gpu,
        label: &str,
        height: u32,
        width: u32,
        channels: u32,
    ) -> Result<GpuMap, GpuError> {
        let bytes = height as u64 * width as u64 * channels as u64 * 4;
        Ok(GpuMap {
            buffer: gpu.storage_zeroed(label, bytes)?,
            height,
            width,
            channels,
        })
    }

    pub fn upload(gpu: &Gpu, label: &str, map: &FeatureMap) -> Result<GpuMap, GpuError> {
        let dim = |n: usize| u32::try_from(n).map_err(|_| GpuError::Limit(format!("{label}: side {n}")));
        if map.data.len() != map.height * map.width * map.channels {
            return Err(GpuError::Limit(format!(
                "{label}: {} values for a {}x{}x{} map",
                map.data.len(),
                map.height,
                map.width,
                map.channels
            )));
        }
        Ok(GpuMap {
            buffer: gpu.storage(label, &map.data)?,
            height: dim(map.height)?,
            width: dim(map.width)?,
            channels: dim(map.channels)?,
        })
    }

    /// Reads the map back (native: blocks until the GPU is done).
    pub async fn download(&self, gpu: &Gpu) -> Result<FeatureMap, GpuError> {
        let mut data: Vec<f32> = gpu.read(&self.buffer).await?;
        data.truncate(self.len() as usize);
        FeatureMap::from_vec(
            self.height as usize,
            self.width as usize,
            self.channels as usize,
            data,
        )
        .ok_or_else(|| GpuError::Failed("readback shorter than the map".into()))
    }

    #[cfg(not(target_arch = "wasm32"))]
    pub fn download_blocking(&self, gpu: &Gpu) -> Result<FeatureMap, GpuError> {
        pollster::block_on(self.download(gpu))
    }
}
