// Co-lanes weights in a uniform binding (layers up to 64 KiB: every transformer layer): faster
// than storage on lavapipe (145 vs 175 ms in the probe of shared/LAVAPIPE.md).
@group(0) @binding(2) var<uniform> weights: array<vec4<f32>, 4096>; // [blocks, k*k, chunks, 8, 8] padded to 64 KiB
