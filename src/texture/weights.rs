//! The converted style-network weights: two safetensors files that `tools/weights.sh` makes
//! from the pinned wheel (see ../shared/MODELS.md), loaded from bytes so the page can fetch
//! them and the same code runs in wasm.
//!
//! Layout (format "stylenet-style-v1", written by `tools/convert_weights.py`):
//! - `<layer>.weight`: dense conv `[kh, kw, in, out]` (output channels contiguous, so a kernel
//!   computing 4 adjacent outputs reads a vec4); depthwise conv `[kh, kw, channels]`.
//! - `<layer>.bias`: `[out]` (BatchNorm already folded in).
//! - `<layer>.gamma.weight`, `<layer>.beta.weight`: `[style_dim, out]`, with `.bias` `[out]`:
//!   the conditional instance norm's scale and shift as 1x1 convs of the style code.
//! - Metadata `stylenet.manifest`: JSON with the layer sequence (op, kernel, stride, padding,
//!   upsampling, norm, activation, residual source) and the norm epsilon.
//!
//! Every tensor's shape is checked against the manifest here, and every tensor in the file must
//! be used, so a renamed or reshaped tensor fails at load with the file and tensor named.

use serde::Deserialize;

/// File names inside the weights folder (`weights/`, `$STYLENET_WEIGHTS`, ...: `weights_folder`).
pub const PREDICT_FILE: &str = "style_predict.safetensors";
pub const TRANSFORM_FILE: &str = "style_transform.safetensors";
/// The command that makes them, named in every "missing" error.
pub const MAKE_COMMAND: &str = "tools/weights.sh";
/// The metadata key holding the manifest, and the manifest format this loader reads.
pub const MANIFEST_KEY: &str = "stylenet.manifest";
pub const FORMAT: &str = "stylenet-style-v1";

/// A weight file that cannot be used: which file, and what is wrong, in words a user can act on.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsError {
    pub file: String,
    pub problem: String,
}

impl WeightsError {
    fn new(file: &str, problem: impl Into<String>) -> Self {
        WeightsError {
            file: file.to_string(),
            problem: problem.into(),
        }
    }
}

impl std::fmt::Display for WeightsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.file, self.problem)
    }
}

impl std::error::Error for WeightsError {}

/// How the border is filled before a conv.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PadMode {
    /// Zeros (MobileNetV2). With `pad` [0, 0, 1, 1] at stride 2 this is TensorFlow's "SAME".
    Zero,
    /// Mirror without repeating the edge (ONNX/TF "reflect"): index -1 reads 1.
    Reflect,
}

/// Border widths in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pad {
    pub top: usize,
    pub left: usize,
    pub bottom: usize,
    pub right: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    None,
    Relu,
    /// min(max(x, 0), 6)
    Relu6,
    Sigmoid,
}

/// A 1x1 conv of the style code to one value per channel: `bias + code . weight`.
#[derive(Debug, Clone, PartialEq)]
pub struct StyleProjection {
    /// [style_dim, channels]
    pub weight: Vec<f32>,
    /// [channels]
    pub bias: Vec<f32>,
}

/// Conditional instance norm: statistics per channel over H, W of this image;
/// `y = (x - mean) * gamma / sqrt(var + epsilon) + beta`, gamma and beta from the style code.
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionalInstanceNorm {
    pub gamma: StyleProjection,
    pub beta: StyleProjection,
    pub epsilon: f32,
}

/// One conv layer and what follows it. Order: [nearest x2 upsample] -> pad -> conv + bias ->
/// [norm] -> activation -> [+ residual]. Both networks fit this one shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Conv2d {
    pub name: String,
    /// Depthwise (one 3x3 filter per channel, in == out) instead of dense.
    pub depthwise: bool,
    pub kernel: usize,
    pub stride: usize,
    pub in_channels: usize,
    pub out_channels: usize,
    pub pad_mode: PadMode,
    pub pad: Pad,
    /// Nearest-neighbour x2 (each pixel repeated 2x2) before the pad.
    pub upsample_before: bool,
    /// Dense: [kh, kw, in, out]. Depthwise: [kh, kw, channels].
    pub weight: Vec<f32>,
    /// [out]
    pub bias: Vec<f32>,
    pub norm: Option<ConditionalInstanceNorm>,
    pub activation: Activation,
    /// Index of the layer whose *input* is added to this layer's output (after activation).
    pub residual_from: Option<usize>,
}

// Unboxed: a network is a few dozen layers built once, so the pool variant's wasted bytes
// cost nothing and direct `Layer::Conv(c)` matches read better.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Layer {
    Conv(Conv2d),
    /// Mean over H, W: [H, W, C] -> [1, 1, C].
    GlobalAveragePool,
}

/// One network: its layers in execution order.
#[derive(Debug, Clone, PartialEq)]
pub struct StyleNetwork {
    /// "style_predict" or "style_transform".
    pub name: String,
    pub style_dim: usize,
    pub input_channels: usize,
    pub layers: Vec<Layer>,
}

impl StyleNetwork {
    pub fn convs(&self) -> impl Iterator<Item = &Conv2d> {
        self.layers.iter().filter_map(|l| match l {
            Layer::Conv(c) => Some(c),
            Layer::GlobalAveragePool => None,
        })
    }

    /// Weights and biases, all of them (2,334,916 for the predictor, 178,065 for the
    /// transformer, MODELS.md's 2.33M and 178K).
    pub fn parameter_count(&self) -> usize {
        self.convs()
            .map(|c| {
                let norm = c.norm.as_ref().map_or(0, |n| {
                    n.gamma.weight.len() + n.gamma.bias.len() + n.beta.weight.len() + n.beta.bias.len()
                });
                c.weight.len() + c.bias.len() + norm
            })
            .sum()
    }

    /// Parses one weight file. `file` names it in errors; `network` is the manifest's expected
    /// "network" (so the two files cannot be swapped).
    pub fn from_bytes(file: &str, bytes: &[u8], network: &str) -> Result<Self, WeightsError> {
        let err = |p: String| WeightsError::new(file, p);
        let regen = format!("(remake it with {MAKE_COMMAND})");
        let tensors = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| err(format!("not a safetensors file: {e} {regen}")))?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| err(format!("not a safetensors file: {e} {regen}")))?;
        let manifest_json = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(MANIFEST_KEY))
            .ok_or_else(|| err(format!("no '{MANIFEST_KEY}' metadata {regen}")))?;
        let manifest: ManifestJson =
            serde_json::from_str(manifest_json).map_err(|e| err(format!("bad manifest: {e} {regen}")))?;
        if manifest.format != FORMAT {
            return Err(err(format!(
                "format '{}', this build reads '{FORMAT}' {regen}",
                manifest.format
            )));
        }
        if manifest.network != network {
            return Err(err(format!(
                "holds network '{}', expected '{network}'",
                manifest.network
            )));
        }

        let mut used = std::collections::HashSet::new();
        let mut tensor = |name: String, shape: &[usize]| -> Result<Vec<f32>, WeightsError> {
            let view = tensors
                .tensor(&name)
                .map_err(|_| err(format!("tensor '{name}' missing {regen}")))?;
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(err(format!(
                    "tensor '{name}' is {:?}, expected F32",
                    view.dtype()
                )));
            }
            if view.shape() != shape {
                return Err(err(format!(
                    "tensor '{name}' has shape {:?}, the manifest says {shape:?}",
                    view.shape()
                )));
            }
            // chunks_exact instead of a cast: the data need not be 4-byte aligned in `bytes`.
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(err(format!("tensor '{name}' has a non-finite value at {i}")));
            }
            used.insert(name);
            Ok(values)
        };

        let style_dim = manifest.style_dim;
        let mut layers = Vec::with_capacity(manifest.layers.len());
        let mut names: Vec<Option<String>> = Vec::new();
        let mut channels = manifest.input.channels;
        for (index, l) in manifest.layers.iter().enumerate() {
            let c = match l {
                LayerJson::GlobalAveragePool => {
                    layers.push(Layer::GlobalAveragePool);
                    names.push(None);
                    continue;
                }
                LayerJson::Conv(c) | LayerJson::DepthwiseConv(c) => c,
            };
            let depthwise = matches!(l, LayerJson::DepthwiseConv(_));
            let at = |p: String| err(format!("layer {index} '{}': {p}", c.name));
            if c.in_channels != channels {
                return Err(at(format!(
                    "takes {} channels, the previous layer gives {channels}",
                    c.in_channels
                )));
            }
            if depthwise && c.in_channels != c.out_channels {
                return Err(at("depthwise with in != out channels".into()));
            }
            if c.kernel == 0 || c.kernel % 2 == 0 || !(1..=2).contains(&c.stride) {
                return Err(at(format!(
                    "kernel {} stride {} (odd kernels, stride 1 or 2)",
                    c.kernel, c.stride
                )));
            }
            let [top, left, bottom, right] = c.pad;
            let pad = Pad {
                top,
                left,
                bottom,
                right,
            };
            let pad_mode = match c.padding.as_str() {
                "zero" if top == left && left == bottom && bottom == right => PadMode::Zero,
                "tf_same" if c.stride == 2 && c.pad == [0, 0, 1, 1] => PadMode::Zero,
                "reflect" if top == left && left == bottom && bottom == right && top < c.kernel => {
                    PadMode::Reflect
                }
                other => {
                    return Err(at(format!(
                        "padding '{other}' with pad {:?} stride {}",
                        c.pad, c.stride
                    )))
                }
            };
            let activation = match c.activation.as_str() {
                "none" => Activation::None,
                "relu" => Activation::Relu,
                "relu6" => Activation::Relu6,
                "sigmoid" => Activation::Sigmoid,
                other => return Err(at(format!("activation '{other}'"))),
            };
            let (k, cin, cout) = (c.kernel, c.in_channels, c.out_channels);
            let weight_shape: Vec<usize> = if depthwise {
                vec![k, k, cout]
            } else {
                vec![k, k, cin, cout]
            };
            let weight = tensor(format!("{}.weight", c.name), &weight_shape)?;
            let bias = tensor(format!("{}.bias", c.name), &[cout])?;
            let norm = match c.norm.as_str() {
                "none" => None,
                "cin" => {
                    let epsilon = manifest
                        .norm_epsilon
                        .filter(|e| e.is_finite() && *e > 0.0)
                        .ok_or_else(|| {
                            at("conditional instance norm without a positive norm_epsilon".into())
                        })?;
                    let mut projection = |role: &str| -> Result<StyleProjection, WeightsError> {
                        Ok(StyleProjection {
                            weight: tensor(format!("{}.{role}.weight", c.name), &[style_dim, cout])?,
                            bias: tensor(format!("{}.{role}.bias", c.name), &[cout])?,
                        })
                    };
                    let gamma = projection("gamma")?;
                    let beta = projection("beta")?;
                    Some(ConditionalInstanceNorm { gamma, beta, epsilon })
                }
                other => return Err(at(format!("norm '{other}'"))),
            };
            let residual_from = match &c.residual_from {
                None => None,
                Some(from) => {
                    let j = names
                        .iter()
                        .position(|n| n.as_deref() == Some(from.as_str()))
                        .ok_or_else(|| at(format!("residual from '{from}', not an earlier layer")))?;
                    // The skip adds the input of layer j, which is layer j-1's output.
                    let skip_channels = match &layers[..j] {
                        [] => manifest.input.channels,
                        [.., Layer::Conv(p)] => p.out_channels,
                        [.., Layer::GlobalAveragePool] => return Err(at("residual across a pool".into())),
                    };
                    let skip_stride: usize =
                        layers[j..].iter().filter_map(conv_stride).product::<usize>() * c.stride;
                    if skip_channels != cout
                        || skip_stride != 1
                        || layers[j..].iter().any(upsamples)
                        || c.upsample_before
                    {
                        return Err(at(format!(
                            "residual from '{from}' does not match this layer's output shape"
                        )));
                    }
                    Some(j)
                }
            };
            channels = cout;
            names.push(Some(c.name.clone()));
            layers.push(Layer::Conv(Conv2d {
                name: c.name.clone(),
                depthwise,
                kernel: k,
                stride: c.stride,
                in_channels: cin,
                out_channels: cout,
                pad_mode,
                pad,
                upsample_before: c.upsample_before,
                weight,
                bias,
                norm,
                activation,
                residual_from,
            }));
        }
        if channels != manifest.output.channels {
            return Err(err(format!(
                "last layer gives {channels} channels, the output needs {}",
                manifest.output.channels
            )));
        }
        let unused: Vec<&str> = tensors
            .names()
            .into_iter()
            .filter(|n| !used.contains(*n))
            .collect();
        if !unused.is_empty() {
            return Err(err(format!(
                "tensors the manifest does not use: {unused:?} {regen}"
            )));
        }
        Ok(StyleNetwork {
            name: manifest.network,
            style_dim,
            input_channels: manifest.input.channels,
            layers,
        })
    }
}

fn conv_stride(l: &Layer) -> Option<usize> {
    match l {
        Layer::Conv(c) => Some(c.stride),
        Layer::GlobalAveragePool => None,
    }
}

fn upsamples(l: &Layer) -> bool {
    matches!(l, Layer::Conv(c) if c.upsample_before) || matches!(l, Layer::GlobalAveragePool)
}

/// Both networks, checked against each other (the predictor's code feeds the transformer).
#[derive(Debug, Clone, PartialEq)]
pub struct StyleWeights {
    pub predictor: StyleNetwork,
    pub transformer: StyleNetwork,
}

impl StyleWeights {
    /// From the two files' bytes (what the page fetches from the served weights folder).
    pub fn from_bytes(predict: &[u8], transform: &[u8]) -> Result<Self, WeightsError> {
        let predictor = StyleNetwork::from_bytes(PREDICT_FILE, predict, "style_predict")?;
        let transformer = StyleNetwork::from_bytes(TRANSFORM_FILE, transform, "style_transform")?;
        let code = predictor.convs().last().map_or(0, |c| c.out_channels);
        if code != transformer.style_dim || predictor.style_dim != transformer.style_dim {
            return Err(WeightsError::new(
                TRANSFORM_FILE,
                format!(
                    "takes a {}-d style code, the predictor makes {code}: the files come from different conversions (remake both with {MAKE_COMMAND})",
                    transformer.style_dim
                ),
            ));
        }
        Ok(StyleWeights {
            predictor,
            transformer,
        })
    }

    /// The weights folder the native build uses: the first of `$STYLENET_WEIGHTS`, `weights/` in
    /// the working folder, beside the executable or in its source tree, and the user data
    /// folder that has both files (`super::weights_folder`); else an error listing them all.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn default_dir() -> Result<std::path::PathBuf, WeightsError> {
        super::weights_folder::SearchInputs::from_env().find()
    }

    /// `load_dir(default_dir())`: what the CLI and the benches load.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load_default() -> Result<Self, WeightsError> {
        Self::load_dir(&Self::default_dir()?)
    }

    /// Reads both files from `dir`. A missing file says which command makes it.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load_dir(dir: &std::path::Path) -> Result<Self, WeightsError> {
        let read = |name: &str| {
            let path = dir.join(name);
            let shown = path.display().to_string();
            std::fs::read(&path).map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => WeightsError::new(
                    &shown,
                    format!(
                        "missing: run {MAKE_COMMAND} (or set STYLENET_WEIGHTS to the folder that has it)"
                    ),
                ),
                _ => WeightsError::new(&shown, format!("cannot read: {e}")),
            })
        };
        let predict = read(PREDICT_FILE)?;
        let transform = read(TRANSFORM_FILE)?;
        // Errors from parsing name the file by its path, not only its base name.
        Self::from_bytes(&predict, &transform).map_err(|e| {
            let file = if e.file == PREDICT_FILE || e.file == TRANSFORM_FILE {
                dir.join(&e.file).display().to_string()
            } else {
                e.file
            };
            WeightsError {
                file,
                problem: e.problem,
            }
        })
    }
}

// The manifest as tools/convert_weights.py writes it.
#[derive(Deserialize)]
struct ManifestJson {
    format: String,
    network: String,
    style_dim: usize,
    #[serde(default)]
    norm_epsilon: Option<f32>,
    input: TensorDesc,
    output: TensorDesc,
    layers: Vec<LayerJson>,
}

#[derive(Deserialize)]
struct TensorDesc {
    channels: usize,
}

#[derive(Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
enum LayerJson {
    Conv(ConvJson),
    DepthwiseConv(ConvJson),
    GlobalAveragePool,
}

#[derive(Deserialize)]
struct ConvJson {
    name: String,
    kernel: usize,
    stride: usize,
    in_channels: usize,
    out_channels: usize,
    padding: String,
    pad: [usize; 4],
    upsample_before: bool,
    norm: String,
    activation: String,
    residual_from: Option<String>,
}
