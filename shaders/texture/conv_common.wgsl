// Shared by every conv kernel (prefixed at build time, see texture::conv2d): the params struct
// and the index arithmetic that folds nearest x2 upsampling and reflect / zero / TF-"SAME"
// padding into the conv's reads, so neither is ever materialized.

struct ConvParams {
    in_height: u32,       // physical input rows (before the x2 upsample)
    in_width: u32,
    in_channels: u32,
    out_height: u32,
    out_width: u32,
    out_channels: u32,
    kernel: u32,          // k (k x k taps)
    stride: u32,          // 1 or 2
    pad_top: u32,         // bottom/right padding is implied by out_height/out_width
    pad_left: u32,
    reflect: u32,         // 1: mirror without repeating the edge; 0: zeros
    upsample: u32,        // 1: nearest x2 before the pad (each pixel read 2x2 times)
    activation: u32,      // 0 none, 1 relu, 2 relu6, 3 sigmoid (fused after the bias)
    weight_channels: u32, // output channels in the weight layout (padded to 4 or 8)
    tiles_x: u32,         // co-lanes: pixel tiles across (tiled: unused)
    co_blocks: u32,       // co-lanes: 8-channel blocks; tiled: 4-channel groups
    stats: u32,           // 1: entries with stats_out write each tile's norm statistics
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Rows of the map the conv sees (after the upsample, before the padding).
fn logical_height() -> i32 {
    return i32(params.in_height << params.upsample);
}

fn logical_width() -> i32 {
    return i32(params.in_width << params.upsample);
}

// A coordinate of the padded, upsampled map -> the physical row/column it reads, or -1 for
// zero padding. Reflect needs pad < n, checked on the Rust side.
fn source_index(u: i32, n: i32) -> i32 {
    var v = u;
    if (params.reflect != 0u) {
        if (v < 0) {
            v = -v;
        }
        if (v >= n) {
            v = 2 * (n - 1) - v;
        }
    } else if (v < 0 || v >= n) {
        return -1;
    }
    return v >> params.upsample;
}

fn activate(v: f32, activation: u32) -> f32 {
    switch activation {
        case 1u: {
            return max(v, 0.0);
        }
        case 2u: {
            return clamp(v, 0.0, 6.0);
        }
        case 3u: {
            return 1.0 / (1.0 + exp(-v));
        }
        default: {
            return v;
        }
    }
}
