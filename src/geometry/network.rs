//! The geometry network (DESIGN.md 2.1): a shared point encoder for P and Q, the concatenated
//! embeddings into an MLP with a skip connection, out to N part ellipsoids [N, 10] and N
//! affines [N, 12] of the source, in the layouts of `skinning` and `warp`. Forward and backward
//! on the GPU (`shaders/geometry/linear.wgsl`, `shaders/geometry/max_pool.wgsl`); CPU
//! references in `crate::reference::network`. Weights load from safetensors bytes (so wasm can
//! too); training is `crate::geometry::train`.
//!
//! Layers (widths from `NetworkConfig`; defaults in brackets):
//!   enc1  3 -> E1 [64] ReLU, enc2 E1 -> E2 [128] ReLU, per point; max over each cloud's points
//!   head1 2 E2 -> H [256] ReLU on [e(P), e(Q)]
//!   head2 H -> H ReLU, plus head1's output (the skip connection)
//!   head3 H -> N 22, no activation: N ellipsoids then N affines. Its affine rows start at zero
//!         weight with the identity as bias, so every affine starts at the identity.
//! The encoder is PointNet's (shared per-point MLP, max pool) by default. With
//! `NetworkConfig::voxel` = R > 0 it is PVCNN's point-voxel one (a PVConv block on enc1's
//! output: the point branch enc2 plus a voxel branch, summed before the max pool):
//!   voxel1  voxelize enc1's output [C N, E1] into an R^3 grid per cloud (`voxel`), 3x3x3
//!           conv3d E1 -> E2 + ReLU (`conv3d`), devoxelize trilinearly back to the points
//!           [C N, E2]; the pooled feature is max_n (enc2 + voxel1). Parameters "voxel1.weight"
//!           [E2, 27 E1] (W [O, 27, I] of `conv3d`) and "voxel1.bias" [E2], after head3's.
//! Which encoder a weights file holds is its metadata "encoder" ("pointnet" or "pvcnn"; files
//! without it are PointNet) and its config's `voxel`. docs/geometry-network.md has the costs
//! measured for both and why PointNet ships.
//!
//! Clouds are laid out pair by pair, [2B, N, 3] = P_0, Q_0, P_1, Q_1, ..., so the pooled
//! embeddings [2B, E2] read as the head's input [B, 2 E2] with no copy.

use crate::geometry::conv3d;
use crate::geometry::fixed_point::check_binding;
use crate::geometry::shapes::ShapeRng;
use crate::geometry::skinning::ELLIPSOID_STRIDE;
use crate::geometry::voxel::{self, GpuVoxelIndex, VoxelIndex};
use crate::geometry::warp::AFFINE_STRIDE;
use crate::gpu::{Gpu, GpuError, Kernel};

pub static LINEAR_KERNEL: Kernel = crate::kernel!("geometry/linear", 64);
pub static MAX_POOL_KERNEL: Kernel = crate::kernel!("geometry/max_pool", 64);
pub static RESIDUAL_KERNEL: Kernel = crate::kernel!("geometry/residual", 64);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 3] {
    [&LINEAR_KERNEL, &MAX_POOL_KERNEL, &RESIDUAL_KERNEL]
}

/// Outputs per part: an ellipsoid and an affine.
pub const OUTPUTS_PER_PART: usize = ELLIPSOID_STRIDE + AFFINE_STRIDE;
/// The weights file's format tag (metadata "format").
pub const FORMAT: &str = "stylenet-geometry-network-v1";
/// Starting semi-axis of every predicted ellipsoid (a part of a unit-diagonal shape).
pub const INITIAL_SCALE: f32 = 0.12;

crate::gpu_struct! {
    /// Mirrors `LinearParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct LinearParams {
        /// input: R
        pub rows: u32,
        /// input: I
        pub inputs: u32,
        /// input: O
        pub outputs: u32,
        /// input: 1 = ReLU
        pub relu: u32,
    }
}

crate::gpu_struct! {
    /// Mirrors `ResidualParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ResidualParams {
        /// input: L
        pub len: u32,
        pub _pad: [u32; 3],
    }
}

fn residual_params(gpu: &Gpu, len: usize) -> Result<wgpu::Buffer, GpuError> {
    Ok(gpu.uniform(
        "residual params",
        &ResidualParams {
            len: count("residual values", len)?,
            _pad: [0; 3],
        },
    ))
}

crate::gpu_struct! {
    /// Mirrors `PoolParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct PoolParams {
        /// input: C
        pub clouds: u32,
        /// input: N
        pub points: u32,
        /// input: F
        pub features: u32,
        pub _pad0: u32,
    }
}

fn count(what: &str, n: usize) -> Result<u32, GpuError> {
    u32::try_from(n).map_err(|_| GpuError::Limit(format!("{what}: {n} is over 2^32")))
}

// ----------------------------------------------------------------------------------------
// linear

/// Records Y [R, O] = act(X [R, I] W [O, I]^T + b [O]), act = ReLU when `relu`.
#[allow(clippy::too_many_arguments)]
pub fn linear_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    w: &wgpu::Buffer,
    b: &wgpu::Buffer,
    rows: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
) -> Result<wgpu::Buffer, GpuError> {
    check_binding("linear x [R, I] f32", x, (rows * inputs * 4) as u64)?;
    check_binding("linear w [O, I] f32", w, (outputs * inputs * 4) as u64)?;
    check_binding("linear b [O] f32", b, (outputs * 4) as u64)?;
    let y = gpu.storage_zeroed("linear y [R, O]", (rows * outputs * 4) as u64)?;
    let params = linear_params(gpu, rows, inputs, outputs, relu)?;
    if LinearVariant::for_shape(inputs, outputs) == LinearVariant::Vec4 {
        gpu.dispatch(
            encoder,
            &LINEAR_KERNEL,
            "linear_forward_vec4",
            &[&params, x, w, b, &y],
            count("linear rows x outputs / 4", rows * outputs / 4)?,
        );
    } else {
        gpu.dispatch(
            encoder,
            &LINEAR_KERNEL,
            "linear_forward",
            &[&params, x, w, b, &y],
            count("linear rows x outputs", rows * outputs)?,
        );
    }
    Ok(y)
}

/// Which linear kernels run: chosen by the layer's shape (never by adapter).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinearVariant {
    /// one output (or weight) per invocation, scalar loads: any shape
    Scalar,
    /// vec4 loads and 4 x 4 register tiles: inputs and outputs multiples of 4
    Vec4,
}

impl LinearVariant {
    pub fn for_shape(inputs: usize, outputs: usize) -> LinearVariant {
        if inputs.is_multiple_of(4) && outputs.is_multiple_of(4) && inputs > 0 {
            LinearVariant::Vec4
        } else {
            LinearVariant::Scalar
        }
    }
}

fn linear_params(
    gpu: &Gpu,
    rows: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
) -> Result<wgpu::Buffer, GpuError> {
    Ok(gpu.uniform(
        "linear params",
        &LinearParams {
            rows: count("linear rows", rows)?,
            inputs: count("linear inputs", inputs)?,
            outputs: count("linear outputs", outputs)?,
            relu: relu as u32,
        },
    ))
}

/// Records the backward of `linear_forward` (whose output was `y`) given `dy` [R, O]:
/// dx [R, I] += dZ W (skipped when `dx` is None), dw [O, I] += dZ^T X, db [O] += sum_r dZ.
/// Gathers in a fixed order: deterministic.
#[allow(clippy::too_many_arguments)]
pub fn linear_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    w: &wgpu::Buffer,
    y: &wgpu::Buffer,
    dy: &wgpu::Buffer,
    rows: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
    dx: Option<&wgpu::Buffer>,
    dw: &wgpu::Buffer,
    db: &wgpu::Buffer,
) -> Result<(), GpuError> {
    check_binding("linear x [R, I] f32", x, (rows * inputs * 4) as u64)?;
    check_binding("linear w [O, I] f32", w, (outputs * inputs * 4) as u64)?;
    check_binding("linear y [R, O] f32", y, (rows * outputs * 4) as u64)?;
    check_binding("linear dy [R, O] f32", dy, (rows * outputs * 4) as u64)?;
    check_binding("linear dw [O, I] f32", dw, (outputs * inputs * 4) as u64)?;
    check_binding("linear db [O] f32", db, (outputs * 4) as u64)?;
    let params = linear_params(gpu, rows, inputs, outputs, relu)?;
    if LinearVariant::for_shape(inputs, outputs) == LinearVariant::Vec4 {
        let masked;
        let dz = if relu {
            masked = gpu.storage_zeroed("linear dz [R, O]", (rows * outputs * 4) as u64)?;
            gpu.dispatch(
                encoder,
                &LINEAR_KERNEL,
                "linear_backward_mask",
                &[&params, y, dy, &masked],
                count("linear rows x outputs", rows * outputs)?,
            );
            &masked
        } else {
            dy
        };
        if let Some(dx) = dx {
            check_binding("linear dx [R, I] f32", dx, (rows * inputs * 4) as u64)?;
            gpu.dispatch(
                encoder,
                &LINEAR_KERNEL,
                "linear_backward_input_vec4",
                &[&params, w, dz, dx],
                count("linear rows x inputs / 4", rows * inputs / 4)?,
            );
        }
        gpu.dispatch(
            encoder,
            &LINEAR_KERNEL,
            "linear_backward_weights_vec4",
            &[&params, x, dz, dw, db],
            count("linear weight tiles", outputs / 4 * (inputs / 4 + 1))?,
        );
        return Ok(());
    }
    if let Some(dx) = dx {
        check_binding("linear dx [R, I] f32", dx, (rows * inputs * 4) as u64)?;
        gpu.dispatch(
            encoder,
            &LINEAR_KERNEL,
            "linear_backward_input",
            &[&params, w, y, dy, dx],
            count("linear rows x inputs", rows * inputs)?,
        );
    }
    gpu.dispatch(
        encoder,
        &LINEAR_KERNEL,
        "linear_backward_weights",
        &[&params, x, y, dy, dw, db],
        count("linear weights", outputs * (inputs + 1))?,
    );
    Ok(())
}

/// Records Y = A + B over `len` values.
pub fn residual_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    a: &wgpu::Buffer,
    b: &wgpu::Buffer,
    len: usize,
) -> Result<wgpu::Buffer, GpuError> {
    check_binding("residual a f32", a, (len * 4) as u64)?;
    check_binding("residual b f32", b, (len * 4) as u64)?;
    let y = gpu.storage_zeroed("residual y", (len * 4) as u64)?;
    let params = residual_params(gpu, len)?;
    gpu.dispatch(
        encoder,
        &RESIDUAL_KERNEL,
        "residual_forward",
        &[&params, a, b, &y],
        count("residual values", len)?,
    );
    Ok(y)
}

/// Records da += dy over `len` values (once per input of the add).
pub fn residual_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    dy: &wgpu::Buffer,
    len: usize,
    da: &wgpu::Buffer,
) -> Result<(), GpuError> {
    check_binding("residual dy f32", dy, (len * 4) as u64)?;
    check_binding("residual da f32", da, (len * 4) as u64)?;
    let params = residual_params(gpu, len)?;
    gpu.dispatch(
        encoder,
        &RESIDUAL_KERNEL,
        "residual_backward",
        &[&params, dy, da],
        count("residual values", len)?,
    );
    Ok(())
}

// ----------------------------------------------------------------------------------------
// max pool

fn pool_params(gpu: &Gpu, clouds: usize, points: usize, features: usize) -> Result<wgpu::Buffer, GpuError> {
    Ok(gpu.uniform(
        "max pool params",
        &PoolParams {
            clouds: count("pool clouds", clouds)?,
            points: count("pool points", points)?,
            features: count("pool features", features)?,
            _pad0: 0,
        },
    ))
}

/// Records Y [C, F] = max over each cloud's points of X [C, N, F], and arg [C, F] u32, the
/// first point attaining it.
pub fn max_pool_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    clouds: usize,
    points: usize,
    features: usize,
) -> Result<(wgpu::Buffer, wgpu::Buffer), GpuError> {
    if points == 0 {
        return Err(GpuError::Limit("max pool over clouds of 0 points".into()));
    }
    check_binding(
        "max pool x [C, N, F] f32",
        x,
        (clouds * points * features * 4) as u64,
    )?;
    let y = gpu.storage_zeroed("max pool y [C, F]", (clouds * features * 4) as u64)?;
    let arg = gpu.storage_zeroed("max pool arg [C, F]", (clouds * features * 4) as u64)?;
    let params = pool_params(gpu, clouds, points, features)?;
    gpu.dispatch(
        encoder,
        &MAX_POOL_KERNEL,
        "max_pool_forward",
        &[&params, x, &y, &arg],
        count("pool outputs", clouds * features)?,
    );
    Ok((y, arg))
}

/// Records dx [C, N, F] += dy [C, F] at the forward's arg.
#[allow(clippy::too_many_arguments)]
pub fn max_pool_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    arg: &wgpu::Buffer,
    dy: &wgpu::Buffer,
    clouds: usize,
    points: usize,
    features: usize,
    dx: &wgpu::Buffer,
) -> Result<(), GpuError> {
    check_binding("max pool arg [C, F] u32", arg, (clouds * features * 4) as u64)?;
    check_binding("max pool dy [C, F] f32", dy, (clouds * features * 4) as u64)?;
    check_binding(
        "max pool dx [C, N, F] f32",
        dx,
        (clouds * points * features * 4) as u64,
    )?;
    let params = pool_params(gpu, clouds, points, features)?;
    gpu.dispatch(
        encoder,
        &MAX_POOL_KERNEL,
        "max_pool_backward",
        &[&params, arg, dy, dx],
        count("pool inputs", clouds * points * features)?,
    );
    Ok(())
}

// ----------------------------------------------------------------------------------------
// the network

/// Widths of the network. N (`parts`) is fixed by trained weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NetworkConfig {
    pub parts: u32,
    /// E1, E2: the per-point encoder's widths
    pub encoder: [u32; 2],
    /// H: the head's width
    pub hidden: u32,
    /// R: the PVConv voxel branch's grid resolution; 0 = none (PointNet). Absent in files
    /// written before it existed, hence the default.
    #[serde(default)]
    pub voxel: u32,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        NetworkConfig {
            parts: crate::geometry::shapes::PARTS,
            encoder: [64, 128],
            hidden: 256,
            voxel: 0,
        }
    }
}

/// The voxel branch's resolution of `NetworkConfig::pvcnn` (measured against 16 in
/// docs/geometry-network.md).
pub const PVCNN_RESOLUTION: u32 = 8;

impl NetworkConfig {
    /// The default widths with the PVConv voxel branch at `PVCNN_RESOLUTION`.
    pub fn pvcnn() -> NetworkConfig {
        NetworkConfig {
            voxel: PVCNN_RESOLUTION,
            ..NetworkConfig::default()
        }
    }
    /// The weights file's metadata "encoder".
    pub fn encoder_kind(&self) -> &'static str {
        if self.voxel > 0 {
            "pvcnn"
        } else {
            "pointnet"
        }
    }
}

/// One fully connected layer's shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    pub name: &'static str,
    pub inputs: usize,
    pub outputs: usize,
    pub relu: bool,
}

pub const ENC1: usize = 0;
pub const ENC2: usize = 1;
pub const HEAD1: usize = 2;
pub const HEAD2: usize = 3;
pub const HEAD3: usize = 4;
/// The voxel branch's conv3d (PVCNN only), after the head in the parameter layout so a
/// PointNet's layout is a prefix.
pub const VOXEL1: usize = 5;

impl NetworkConfig {
    pub fn outputs(&self) -> usize {
        self.parts as usize * OUTPUTS_PER_PART
    }
    /// The layers in parameter order: the five of PointNet, then `VOXEL1` when `voxel` > 0 (its
    /// `inputs` is 27 E1, the conv's W [O, 27, I] read as a matrix).
    pub fn layers(&self) -> Vec<Layer> {
        let [e1, e2] = self.encoder.map(|v| v as usize);
        let h = self.hidden as usize;
        let layer = |name, inputs, outputs, relu| Layer {
            name,
            inputs,
            outputs,
            relu,
        };
        let mut out = vec![
            layer("enc1", 3, e1, true),
            layer("enc2", e1, e2, true),
            layer("head1", 2 * e2, h, true),
            layer("head2", h, h, true),
            layer("head3", h, self.outputs(), false),
        ];
        if self.voxel > 0 {
            out.push(layer("voxel1", 27 * e1, e2, true));
        }
        out
    }
    /// Offsets of each layer's weight and bias in the flat parameter vector, and its length.
    pub fn offsets(&self) -> (Vec<(usize, usize)>, usize) {
        let mut out = vec![(0, 0); self.layers().len()];
        let mut at = 0;
        for (o, l) in out.iter_mut().zip(self.layers()) {
            *o = (at, at + l.inputs * l.outputs);
            at += l.inputs * l.outputs + l.outputs;
        }
        (out, at)
    }
    fn validate(&self) -> Result<(), GpuError> {
        crate::geometry::skinning::validate_parts(self.parts, crate::geometry::skinning::LAMBDA)?;
        if self.encoder.contains(&0)
            || self.hidden == 0
            || self.hidden > 4096
            || self.encoder.iter().any(|&e| e > 4096)
        {
            return Err(GpuError::Limit(format!("network widths {self:?} out of range")));
        }
        if self.voxel > 0 {
            conv3d::check_shape(
                self.voxel as usize,
                self.encoder[0] as usize,
                self.encoder[1] as usize,
            )?;
            if self.voxel > 32 {
                return Err(GpuError::Limit(format!(
                    "voxel resolution {} over 32",
                    self.voxel
                )));
            }
        }
        Ok(())
    }
}

/// The network's parameters, flat: per layer W [O, I] row-major then b [O].
#[derive(Clone, Debug, PartialEq)]
pub struct GeometryNetwork {
    pub config: NetworkConfig,
    pub params: Vec<f32>,
}

/// The identity affine's 12 floats.
const IDENTITY: [f32; AFFINE_STRIDE] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];

impl GeometryNetwork {
    /// He-uniform weights from `seed`, zero biases; head3 as the module doc says: ellipsoid
    /// rows small (so parts start apart only by what the input says), bias = centre 0, unit
    /// quaternion, semi-axes `INITIAL_SCALE`; affine rows zero, bias the identity.
    pub fn new(config: NetworkConfig, seed: u64) -> Result<GeometryNetwork, GpuError> {
        config.validate()?;
        let (offsets, len) = config.offsets();
        let mut params = vec![0.0f32; len];
        let mut rng = ShapeRng::new(seed);
        let k = config.parts as usize;
        for (i, (l, (w, b))) in config.layers().iter().zip(offsets).enumerate() {
            let bound = (6.0 / l.inputs as f32).sqrt();
            for o in 0..l.outputs {
                let row = &mut params[w + o * l.inputs..w + (o + 1) * l.inputs];
                let scale = if i != HEAD3 {
                    bound
                } else if o < k * ELLIPSOID_STRIDE {
                    0.01 * bound
                } else {
                    0.0
                };
                for v in row.iter_mut() {
                    *v = rng.range(-scale, scale);
                }
            }
            if i == HEAD3 {
                let bias = &mut params[b..b + l.outputs];
                for part in 0..k {
                    let e = &mut bias[part * ELLIPSOID_STRIDE..(part + 1) * ELLIPSOID_STRIDE];
                    e[3] = 1.0;
                    e[7..10].fill(INITIAL_SCALE.ln());
                }
                for (part, a) in bias[k * ELLIPSOID_STRIDE..]
                    .chunks_exact_mut(AFFINE_STRIDE)
                    .enumerate()
                {
                    let _ = part;
                    a.copy_from_slice(&IDENTITY);
                }
            }
        }
        Ok(GeometryNetwork { config, params })
    }

    /// (W, b) of layer `i`.
    pub fn layer(&self, i: usize) -> (&[f32], &[f32]) {
        let (offsets, _) = self.config.offsets();
        let l = self.config.layers()[i];
        let (w, b) = offsets[i];
        (&self.params[w..b], &self.params[b..b + l.outputs])
    }

    /// The weights as a safetensors file: tensors "<layer>.weight" [O, I] and "<layer>.bias"
    /// [O], metadata "format" and "config" (JSON), plus `extra` metadata and tensors (a
    /// checkpoint's optimizer state).
    pub fn to_safetensors(
        &self,
        extra_metadata: &[(String, String)],
        extra_tensors: &[(String, Vec<f32>)],
    ) -> Result<Vec<u8>, String> {
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, l) in self.config.layers().iter().enumerate() {
            let (w, b) = self.layer(i);
            owned.push((
                format!("{}.weight", l.name),
                vec![l.outputs, l.inputs],
                bytemuck::cast_slice(w).to_vec(),
            ));
            owned.push((
                format!("{}.bias", l.name),
                vec![l.outputs],
                bytemuck::cast_slice(b).to_vec(),
            ));
        }
        for (name, v) in extra_tensors {
            owned.push((name.clone(), vec![v.len()], bytemuck::cast_slice(v).to_vec()));
        }
        let views = owned
            .iter()
            .map(|(n, shape, data)| {
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), data)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| e.to_string())
            })
            .collect::<Result<Vec<_>, String>>()?;
        let config = serde_json::to_string(&self.config).map_err(|e| e.to_string())?;
        let metadata = [
            ("format".to_string(), FORMAT.to_string()),
            ("config".to_string(), config),
            ("encoder".to_string(), self.config.encoder_kind().to_string()),
        ]
        .into_iter()
        .chain(extra_metadata.iter().cloned())
        .collect();
        safetensors::serialize(views, Some(metadata)).map_err(|e| e.to_string())
    }

    /// Parses `to_safetensors` output; returns the network, the metadata and every tensor not
    /// a layer's (by name).
    #[allow(clippy::type_complexity)]
    pub fn from_safetensors(
        bytes: &[u8],
    ) -> Result<(GeometryNetwork, Vec<(String, String)>, Vec<(String, Vec<f32>)>), String> {
        let tensors = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| format!("not a safetensors file: {e}"))?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| format!("not a safetensors file: {e}"))?;
        let meta: Vec<(String, String)> = meta
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        let get = |k: &str| meta.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone());
        if get("format").as_deref() != Some(FORMAT) {
            return Err(format!(
                "not a geometry network file (format {:?}, want {FORMAT})",
                get("format")
            ));
        }
        let config: NetworkConfig = serde_json::from_str(&get("config").ok_or("no 'config' metadata")?)
            .map_err(|e| format!("bad config metadata: {e}"))?;
        config.validate().map_err(|e| e.to_string())?;
        let kind = get("encoder").unwrap_or_else(|| "pointnet".to_string());
        if kind != config.encoder_kind() {
            return Err(format!(
                "metadata encoder {kind:?} disagrees with the config ({:?}, voxel {})",
                config.encoder_kind(),
                config.voxel
            ));
        }
        let read = |name: &str, len: usize| -> Result<Vec<f32>, String> {
            let view = tensors
                .tensor(name)
                .map_err(|_| format!("tensor '{name}' missing"))?;
            if view.dtype() != safetensors::Dtype::F32 || view.data().len() != len * 4 {
                return Err(format!("tensor '{name}' is not {len} f32"));
            }
            let v: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if v.iter().any(|x| !x.is_finite()) {
                return Err(format!("tensor '{name}' holds NaN or Inf"));
            }
            Ok(v)
        };
        let (offsets, len) = config.offsets();
        let mut params = vec![0.0; len];
        let mut names = Vec::new();
        for (l, (w, b)) in config.layers().iter().zip(offsets) {
            params[w..b].copy_from_slice(&read(&format!("{}.weight", l.name), l.inputs * l.outputs)?);
            params[b..b + l.outputs].copy_from_slice(&read(&format!("{}.bias", l.name), l.outputs)?);
            names.push(format!("{}.weight", l.name));
            names.push(format!("{}.bias", l.name));
        }
        let mut extra = Vec::new();
        for name in tensors.names() {
            if !names.iter().any(|n| n == name) {
                let view = tensors.tensor(name).map_err(|e| e.to_string())?;
                extra.push((name.to_string(), read(name, view.data().len() / 4)?));
            }
        }
        extra.sort_by(|a, b| a.0.cmp(&b.0));
        Ok((GeometryNetwork { config, params }, meta, extra))
    }
}

/// Points per cloud the encoder sees by default (training and test time alike): a strided
/// subset of the loss's samples (`subsample`). The encoder's cost is linear in it and was
/// 90% of a training iteration at 512 (measured, docs/geometry-network.md); a global
/// max-pooled embedding of 256 samples already fixes the proportions it has to encode.
pub const ENCODER_POINTS: usize = 256;

/// Every (n / count)-th point of `cloud` (all of it when shorter): an unbiased subset of
/// i.i.d. samples that keeps their order.
pub fn subsample(cloud: &[[f32; 3]], count: usize) -> Vec<[f32; 3]> {
    if cloud.len() <= count || count == 0 {
        return cloud.to_vec();
    }
    (0..count).map(|i| cloud[i * cloud.len() / count]).collect()
}

/// Splits the network's output row for one pair into (ellipsoids [N, 10], affines [N, 12]).
pub fn split_output(config: &NetworkConfig, row: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let k = config.parts as usize * ELLIPSOID_STRIDE;
    (row[..k].to_vec(), row[k..config.outputs()].to_vec())
}

/// The network's parameters on the GPU, one (W, b) buffer pair per layer.
pub struct GpuWeights {
    pub config: NetworkConfig,
    pub layers: Vec<(wgpu::Buffer, wgpu::Buffer)>,
}

impl GpuWeights {
    pub fn upload(gpu: &Gpu, net: &GeometryNetwork) -> Result<GpuWeights, GpuError> {
        let layers = (0..net.config.layers().len())
            .map(|i| {
                let (w, b) = net.layer(i);
                Ok((gpu.storage("network weight", w)?, gpu.storage("network bias", b)?))
            })
            .collect::<Result<Vec<_>, GpuError>>()?;
        Ok(GpuWeights {
            config: net.config,
            layers,
        })
    }
    /// Zeroed gradient buffers of the same shapes.
    pub fn zeroed_like(gpu: &Gpu, config: NetworkConfig) -> Result<GpuWeights, GpuError> {
        let layers = config
            .layers()
            .iter()
            .map(|l| {
                Ok((
                    gpu.storage_zeroed("network d_weight", (l.inputs * l.outputs * 4) as u64)?,
                    gpu.storage_zeroed("network d_bias", (l.outputs * 4) as u64)?,
                ))
            })
            .collect::<Result<Vec<_>, GpuError>>()?;
        Ok(GpuWeights { config, layers })
    }
    /// Reads every buffer back into one flat vector in `GeometryNetwork::params`' layout.
    pub async fn read_flat(&self, gpu: &Gpu) -> Result<Vec<f32>, GpuError> {
        let mut out = Vec::new();
        for (l, (w, b)) in self.config.layers().iter().zip(&self.layers) {
            out.extend(gpu.read::<f32>(w).await?.into_iter().take(l.inputs * l.outputs));
            out.extend(gpu.read::<f32>(b).await?.into_iter().take(l.outputs));
        }
        Ok(out)
    }
}

/// The encoder's input on the GPU: the clouds [C, N, 3] and, for a PVCNN encoder, their
/// voxel index (built on the CPU from the same coordinates).
pub struct Clouds {
    pub buffer: wgpu::Buffer,
    pub voxel: Option<GpuVoxelIndex>,
}

/// Uploads `packed` ([C, N, 3], `pack_pairs`' layout) for a network of `config`.
pub fn upload_clouds(
    gpu: &Gpu,
    config: &NetworkConfig,
    label: &str,
    packed: &[[f32; 3]],
    points: usize,
) -> Result<Clouds, GpuError> {
    let buffer = gpu.storage(label, packed)?;
    let voxel = if config.voxel > 0 {
        if points == 0 || !packed.len().is_multiple_of(points) {
            return Err(GpuError::Limit(format!(
                "{} points are not clouds of {points}",
                packed.len()
            )));
        }
        let index = VoxelIndex::build(packed, packed.len() / points, points, config.voxel as usize)?;
        Some(GpuVoxelIndex::upload(gpu, &index)?)
    } else {
        None
    };
    Ok(Clouds { buffer, voxel })
}

/// The voxel branch's saved activations (PVCNN).
pub struct VoxelActivations {
    /// [C R^3, E1]: enc1's output voxelized
    pub grid: wgpu::Buffer,
    /// [C R^3, E2]: the conv3d's output
    pub conv: wgpu::Buffer,
    /// [C N, E2]: enc2's output + the devoxelized conv (the max pool's input)
    pub fused: wgpu::Buffer,
}

/// The encoder's saved activations, for its backward.
pub struct EncoderActivations {
    pub clouds: usize,
    pub points: usize,
    /// [C N, E1], [C N, E2]
    pub enc1: wgpu::Buffer,
    pub enc2: wgpu::Buffer,
    /// PVCNN's voxel branch (None for PointNet)
    pub voxel: Option<VoxelActivations>,
    /// [C, E2] (= the head's input [C / 2, 2 E2]) and its arg [C, E2] u32
    pub pooled: wgpu::Buffer,
    pub arg: wgpu::Buffer,
}

fn voxel_index<'a>(
    config: &NetworkConfig,
    clouds: &'a Clouds,
) -> Result<Option<&'a GpuVoxelIndex>, GpuError> {
    match (&clouds.voxel, config.voxel) {
        (None, 0) => Ok(None),
        (Some(v), r) if v.resolution == r as usize => Ok(Some(v)),
        _ => Err(GpuError::Limit(format!(
            "the clouds' voxel index does not fit the network (voxel resolution {})",
            config.voxel
        ))),
    }
}

/// The head's saved activations; `out` [B, N 22] is the network's output.
pub struct HeadActivations {
    pub pairs: usize,
    /// [B, H] each: head1's output, head2's ReLU output, their sum (head3's input)
    pub head1: wgpu::Buffer,
    pub head2: wgpu::Buffer,
    pub skip: wgpu::Buffer,
    pub out: wgpu::Buffer,
}

/// Records the encoder on `clouds` [C, N, 3] (C = 2B, pair by pair).
pub fn encoder_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    weights: &GpuWeights,
    clouds: &Clouds,
    cloud_count: usize,
    points: usize,
) -> Result<EncoderActivations, GpuError> {
    let index = voxel_index(&weights.config, clouds)?;
    let layers = weights.config.layers();
    let rows = cloud_count * points;
    let lin = |enc: &mut wgpu::CommandEncoder, i: usize, x: &wgpu::Buffer, rows: usize| {
        let l = layers[i];
        let (w, b) = &weights.layers[i];
        linear_forward(gpu, enc, x, w, b, rows, l.inputs, l.outputs, l.relu)
    };
    let enc1 = lin(encoder, ENC1, &clouds.buffer, rows)?;
    let enc2 = lin(encoder, ENC2, &enc1, rows)?;
    let (e1, e2) = (layers[ENC1].outputs, layers[ENC2].outputs);
    let voxel = match index {
        None => None,
        Some(index) => {
            if index.clouds != cloud_count || index.points != points {
                return Err(GpuError::Limit("voxel index built for other clouds".into()));
            }
            let grid = voxel::voxelize_forward(gpu, encoder, &enc1, index, e1)?;
            let (w, b) = &weights.layers[VOXEL1];
            let r = index.resolution;
            let conv = conv3d::conv3d_forward(gpu, encoder, &grid, w, b, cloud_count, r, e1, e2, true)?;
            let devox = voxel::devoxelize_forward(gpu, encoder, &conv, index, e2)?;
            let fused = residual_forward(gpu, encoder, &enc2, &devox, rows * e2)?;
            Some(VoxelActivations { grid, conv, fused })
        }
    };
    let pool_input = voxel.as_ref().map_or(&enc2, |v| &v.fused);
    let (pooled, arg) = max_pool_forward(gpu, encoder, pool_input, cloud_count, points, e2)?;
    Ok(EncoderActivations {
        clouds: cloud_count,
        points,
        enc1,
        enc2,
        voxel,
        pooled,
        arg,
    })
}

/// Records the head on `pooled` [B, 2 E2].
pub fn head_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    weights: &GpuWeights,
    pooled: &wgpu::Buffer,
    pairs: usize,
) -> Result<HeadActivations, GpuError> {
    let layers = weights.config.layers();
    let lin = |enc: &mut wgpu::CommandEncoder, i: usize, x: &wgpu::Buffer| {
        let l = layers[i];
        let (w, b) = &weights.layers[i];
        linear_forward(gpu, enc, x, w, b, pairs, l.inputs, l.outputs, l.relu)
    };
    let head1 = lin(encoder, HEAD1, pooled)?;
    let head2 = lin(encoder, HEAD2, &head1)?;
    let skip = residual_forward(gpu, encoder, &head2, &head1, pairs * layers[HEAD2].outputs)?;
    let out = lin(encoder, HEAD3, &skip)?;
    Ok(HeadActivations {
        pairs,
        head1,
        head2,
        skip,
        out,
    })
}

/// Records the whole forward: (encoder activations, head activations).
pub fn network_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    weights: &GpuWeights,
    clouds: &Clouds,
    pairs: usize,
    points: usize,
) -> Result<(EncoderActivations, HeadActivations), GpuError> {
    let e = encoder_forward(gpu, encoder, weights, clouds, 2 * pairs, points)?;
    let h = head_forward(gpu, encoder, weights, &e.pooled, pairs)?;
    Ok((e, h))
}

/// Records the backward given `d_out` [B, N 22]: adds every layer's gradient to `grads`
/// (head3 .. head1, then, unless `head_only`, enc2 and enc1; the clouds get none).
#[allow(clippy::too_many_arguments)]
pub fn network_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    weights: &GpuWeights,
    clouds: &Clouds,
    enc: &EncoderActivations,
    head: &HeadActivations,
    d_out: &wgpu::Buffer,
    grads: &GpuWeights,
    head_only: bool,
) -> Result<(), GpuError> {
    let layers = weights.config.layers();
    let b = head.pairs;
    let h = layers[HEAD2].outputs;
    let back = |e: &mut wgpu::CommandEncoder,
                i: usize,
                x: &wgpu::Buffer,
                y: &wgpu::Buffer,
                dy: &wgpu::Buffer,
                rows: usize,
                dx: Option<&wgpu::Buffer>| {
        let l = layers[i];
        linear_backward(
            gpu,
            e,
            x,
            &weights.layers[i].0,
            y,
            dy,
            rows,
            l.inputs,
            l.outputs,
            l.relu,
            dx,
            &grads.layers[i].0,
            &grads.layers[i].1,
        )
    };
    let d_skip = gpu.storage_zeroed("network d_skip", (b * h * 4) as u64)?;
    back(encoder, HEAD3, &head.skip, &head.out, d_out, b, Some(&d_skip))?;
    let d_head1 = gpu.storage_zeroed("network d_head1", (b * h * 4) as u64)?;
    residual_backward(gpu, encoder, &d_skip, b * h, &d_head1)?;
    back(
        encoder,
        HEAD2,
        &head.head1,
        &head.head2,
        &d_skip,
        b,
        Some(&d_head1),
    )?;
    if head_only {
        return back(encoder, HEAD1, &enc.pooled, &head.head1, &d_head1, b, None);
    }
    let e2 = layers[ENC2].outputs;
    let d_pooled = gpu.storage_zeroed("network d_pooled", (b * 2 * e2 * 4) as u64)?;
    back(
        encoder,
        HEAD1,
        &enc.pooled,
        &head.head1,
        &d_head1,
        b,
        Some(&d_pooled),
    )?;
    let rows = enc.clouds * enc.points;
    let d_enc2 = gpu.storage_zeroed("network d_enc2", (rows * e2 * 4) as u64)?;
    max_pool_backward(
        gpu, encoder, &enc.arg, &d_pooled, enc.clouds, enc.points, e2, &d_enc2,
    )?;
    let e1 = layers[ENC1].outputs;
    let d_enc1 = gpu.storage_zeroed("network d_enc1", (rows * e1 * 4) as u64)?;
    if let (Some(v), Some(index)) = (&enc.voxel, voxel_index(&weights.config, clouds)?) {
        // d fused = d_enc2 = d devox (the sum's two inputs get the same gradient).
        let r = index.resolution;
        let d_conv = gpu.storage_zeroed("network d_conv [C R^3, E2]", (index.voxels() * e2 * 4) as u64)?;
        voxel::devoxelize_backward(gpu, encoder, &d_enc2, index, e2, &d_conv)?;
        let d_grid = gpu.storage_zeroed("network d_grid [C R^3, E1]", (index.voxels() * e1 * 4) as u64)?;
        conv3d::conv3d_backward(
            gpu,
            encoder,
            &v.grid,
            &weights.layers[VOXEL1].0,
            &v.conv,
            &d_conv,
            enc.clouds,
            r,
            e1,
            e2,
            true,
            Some(&d_grid),
            &grads.layers[VOXEL1].0,
            &grads.layers[VOXEL1].1,
        )?;
        voxel::voxelize_backward(gpu, encoder, &d_grid, index, e1, &d_enc1)?;
    }
    back(encoder, ENC2, &enc.enc1, &enc.enc2, &d_enc2, rows, Some(&d_enc1))?;
    back(encoder, ENC1, &clouds.buffer, &enc.enc1, &d_enc1, rows, None)
}

/// One pair of clouds (P, Q).
pub type CloudPair<'a> = (&'a [[f32; 3]], &'a [[f32; 3]]);

/// Interleaves pairs into the encoder's input [2B, N, 3]: P_0, Q_0, P_1, Q_1, ...
pub fn pack_pairs(pairs: &[CloudPair]) -> Result<Vec<[f32; 3]>, GpuError> {
    let n = pairs.first().map(|p| p.0.len()).unwrap_or(0);
    let mut out = Vec::with_capacity(2 * n * pairs.len());
    for (p, q) in pairs {
        if p.len() != n || q.len() != n {
            return Err(GpuError::Limit(format!(
                "every cloud of a batch needs the same point count ({} and {} against {n})",
                p.len(),
                q.len()
            )));
        }
        out.extend_from_slice(p);
        out.extend_from_slice(q);
    }
    Ok(out)
}

/// The committed trained weights (how they were made: docs/geometry-network.md). Compiled in,
/// so the page needs no fetch.
pub const TRAINED_WEIGHTS: &[u8] = include_bytes!("../../models/geometry-v1.safetensors");
/// Where `TRAINED_WEIGHTS` come from, as errors about them name it.
pub const TRAINED_WEIGHTS_FILE: &str = "models/geometry-v1.safetensors";

/// The committed trained network.
pub fn trained() -> Result<GeometryNetwork, String> {
    GeometryNetwork::from_safetensors(TRAINED_WEIGHTS).map(|(n, _, _)| n)
}
