// Shared prefix: the ellipsoid parameterization, [K, 10] f32 per part:
//   0..3 centre T, 3..7 rotation quaternion (w, x, y, z), used normalized (any nonzero q),
//   7..10 log axis scales s (scale = exp(s)).
// M = R S maps the unit sphere onto the ellipsoid. R is returned as a mat3x3 whose column a
// is the ellipsoid's axis a.

const ELLIPSOID_STRIDE: u32 = 10u;

fn quat_rotation(q_raw: vec4<f32>) -> mat3x3<f32> {
    let q = q_raw / length(q_raw);
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

// dL/dq_raw from g = dL/dR (g[a][i] = dL/dR_ia, the layout of quat_rotation's result).
fn quat_rotation_backward(q_raw: vec4<f32>, g: mat3x3<f32>) -> vec4<f32> {
    let n = length(q_raw);
    let q = q_raw / n;
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    // G_ij (row i, column j) = g[j][i].
    let g00 = g[0][0]; let g01 = g[1][0]; let g02 = g[2][0];
    let g10 = g[0][1]; let g11 = g[1][1]; let g12 = g[2][1];
    let g20 = g[0][2]; let g21 = g[1][2]; let g22 = g[2][2];
    let dw = 2.0 * z * (g10 - g01) + 2.0 * y * (g02 - g20) + 2.0 * x * (g21 - g12);
    let dx = 2.0 * y * (g01 + g10) + 2.0 * z * (g02 + g20) - 4.0 * x * (g11 + g22) + 2.0 * w * (g21 - g12);
    let dy = -4.0 * y * (g00 + g22) + 2.0 * x * (g01 + g10) + 2.0 * w * (g02 - g20) + 2.0 * z * (g12 + g21);
    let dz = -4.0 * z * (g00 + g11) + 2.0 * w * (g10 - g01) + 2.0 * x * (g02 + g20) + 2.0 * y * (g12 + g21);
    let dq = vec4<f32>(dw, dx, dy, dz);
    return (dq - q * dot(q, dq)) / n;
}
