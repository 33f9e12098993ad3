// Shared prefix (prepended by the Rust side to the geometry kernels that scatter gradients):
// exact 64-bit fixed-point conversion, the same scheme as sample_surface.wgsl. WebGPU has no
// f32 atomics, so scatter gradients are added as two's-complement integers of 2^-40 units in
// (lo, hi) pairs of atomic<u32> with a carry: integer addition is associative, so sums are
// exact and independent of the order of the adds, and two runs give identical bits.
// Resolution 2^-40 (9.1e-13); |sum| < 2^23 per slot, guaranteed by callers rejecting any
// contribution of |x| >= 2^23 / (number of contributions per slot).

// x as a 64-bit two's-complement integer of 2^-40 units, truncated toward zero: (lo, hi).
fn to_fixed(x: f32) -> vec2<u32> {
    let bits = bitcast<u32>(x);
    let exponent = (bits >> 23u) & 0xffu;
    if (exponent == 0u) {
        return vec2<u32>(0u, 0u);
    }
    let mantissa = (bits & 0x7fffffu) | 0x800000u;
    let shift = i32(exponent) - 110;
    var lo = 0u;
    var hi = 0u;
    if (shift >= 32) {
        hi = mantissa << u32(shift - 32);
    } else if (shift > 0) {
        lo = mantissa << u32(shift);
        hi = mantissa >> u32(32 - shift);
    } else if (shift == 0) {
        lo = mantissa;
    } else if (shift > -24) {
        lo = mantissa >> u32(-shift);
    }
    if ((bits >> 31u) != 0u) {
        lo = ~lo + 1u;
        hi = ~hi + select(0u, 1u, lo == 0u);
    }
    return vec2<u32>(lo, hi);
}

// The fixed-point (lo, hi) as the nearest f32 (ties to even), from integer operations only
// (Mesa reassociates float formulas, which measured 1 to 10 ulps off the reference).
fn fixed_to_f32(lo_in: u32, hi_in: u32) -> f32 {
    var lo = lo_in;
    var hi = hi_in;
    let negative = (hi >> 31u) != 0u;
    if (negative) {
        lo = ~lo + 1u;
        hi = ~hi + select(0u, 1u, lo == 0u);
    }
    if (hi == 0u && lo == 0u) {
        return 0.0;
    }
    var top: u32;
    if (hi != 0u) {
        top = 63u - countLeadingZeros(hi);
    } else {
        top = 31u - countLeadingZeros(lo);
    }
    var mantissa: u32;
    if (top <= 23u) {
        mantissa = lo << (23u - top);
    } else {
        let k = top - 23u;
        var kept: u32;
        var rem_hi = 0u;
        var rem_lo: u32;
        var half_hi = 0u;
        var half_lo = 0u;
        if (k < 32u) {
            kept = (lo >> k) | (hi << (32u - k));
            rem_lo = lo & ((1u << k) - 1u);
            half_lo = 1u << (k - 1u);
        } else if (k == 32u) {
            kept = hi;
            rem_lo = lo;
            half_lo = 0x80000000u;
        } else {
            kept = hi >> (k - 32u);
            rem_hi = hi & ((1u << (k - 32u)) - 1u);
            rem_lo = lo;
            half_hi = 1u << (k - 33u);
        }
        let above = rem_hi > half_hi || (rem_hi == half_hi && rem_lo > half_lo);
        let tie = rem_hi == half_hi && rem_lo == half_lo;
        mantissa = kept + select(0u, 1u, above || (tie && (kept & 1u) == 1u));
        if (mantissa == 0x1000000u) {
            mantissa = 0x800000u;
            top += 1u;
        }
    }
    let sign = select(0u, 0x80000000u, negative);
    return bitcast<f32>(sign | ((top + 87u) << 23u) | (mantissa & 0x7fffffu));
}

// A NaN built at run time (WGSL's constant evaluation rejects NaN constants): what a finalize
// pass writes everywhere when any contribution overflowed, so the failure shows.
fn overflow_nan(flag: u32) -> f32 {
    return bitcast<f32>(0x7fbfffffu + flag);
}

// Row-major linear index over the 2D grid Gpu::dispatch splits large dispatches into.
fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}
