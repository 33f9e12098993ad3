//! CPU reference of `render::camera`'s transform kernels.

use glam::{Mat4, Vec3, Vec4};

/// CPU reference of `transform_forward`: [N, 3] -> [V, N, 4].
pub fn transform_forward(matrices: &[Mat4], positions: &[[f32; 3]]) -> Vec<[f32; 4]> {
    matrices
        .iter()
        .flat_map(|m| {
            positions
                .iter()
                .map(move |p| (*m * Vec4::new(p[0], p[1], p[2], 1.0)).to_array())
        })
        .collect()
}

/// CPU reference of `transform_backward`: [V, N, 4] -> [N, 3].
pub fn transform_backward(matrices: &[Mat4], dclip: &[[f32; 4]]) -> Vec<[f32; 3]> {
    let n = dclip.len() / matrices.len().max(1);
    (0..n)
        .map(|i| {
            let mut d = Vec3::ZERO;
            for (v, m) in matrices.iter().enumerate() {
                let g = Vec4::from(dclip[v * n + i]);
                d += (m.transpose() * g).truncate();
            }
            d.to_array()
        })
        .collect()
}
