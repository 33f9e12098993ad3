// Co-lanes weights in a storage binding: layers over 64 KiB (the predictor's wide 1x1s).
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>; // [blocks, k*k, chunks, 8, 8]
