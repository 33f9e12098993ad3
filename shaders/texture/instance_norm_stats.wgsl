// Shared by instance_norm.wgsl and instance_norm_backward.wgsl (prefixed at build time, see
// texture::instance_norm): the statistics blocks and their combine, one copy so the forward's
// `_finish` and the backward's `_reduce` get the same bits. Each includer declares `params`
// (pixels, channels, block_pixels, blocks) and `partials_in` ([blocks, C] (mean_b, M2_b)).

// The pixel range [start, end) of statistics block `b`.
fn block_range(b: u32) -> vec2<u32> {
    let start = b * params.block_pixels;
    return vec2<u32>(start, min(start + params.block_pixels, params.pixels));
}

// (mean, variance) of channel `c` from its blocks, combined in block order as Chan et al. do:
// the mean from the blocks' means, M2 = sum M2_b + n_b (mean_b - mean)^2.
fn combined_stats(c: u32) -> vec2<f32> {
    let c_n = params.channels;
    let n = f32(params.pixels);
    var s = 0.0;
    for (var b = 0u; b < params.blocks; b++) {
        let r = block_range(b);
        s += f32(r.y - r.x) * partials_in[b * c_n + c].x;
    }
    let mean = s / n;
    var m2 = 0.0;
    for (var b = 0u; b < params.blocks; b++) {
        let r = block_range(b);
        let pb = partials_in[b * c_n + c];
        let d = pb.x - mean;
        m2 += pb.y + f32(r.y - r.x) * d * d;
    }
    return vec2<f32>(mean, m2 / n);
}
