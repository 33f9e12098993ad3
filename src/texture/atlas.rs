//! Texture atlases (issue 5, item 5 and 7): which texels a mesh's UV islands cover, filling the
//! texels between islands before the style network sees the image, and detecting palette
//! textures.
//!
//! The style network is not 3D-aware: an atlas is islands of surface colour on a background
//! (often black or transparent) that no triangle samples. Left as it is, that background
//! darkens the style code of a target atlas and skews the instance-norm statistics of a source
//! atlas. So both are filled before they reach the network:
//! - the **style** image (the target's atlas) by `fill_by_patches`, which copies randomly chosen
//!   fully covered patches into the uncovered area, so its statistics (colours and pattern) are
//!   those of the islands;
//! - the **content** image (the source's atlas) by `fill_push_pull`, a smooth extension of the
//!   islands, so the stylized islands carry on across their borders (no dark seams where
//!   bilinear filtering or mipmaps read past an island's edge).
//!
//! All of this is CPU work on images of at most the working size (512^2 by default).

use crate::mesh::{Mesh, Wrap};
use crate::texture::FeatureMap;

/// Texels of one image that a mesh's triangles sample, on a `width` x `height` grid.
#[derive(Clone, Debug)]
pub struct Coverage {
    pub width: usize,
    pub height: usize,
    /// [height, width], true where a triangle's UV footprint (dilated by `DILATE` texels)
    /// touches the texel.
    pub covered: Vec<bool>,
    /// Triangles that read this image.
    pub triangles: usize,
    /// Of those, the ones whose UV area is under one texel of the image's own resolution.
    pub sub_texel_triangles: usize,
}

/// Texels added around every island: bilinear filtering reads one texel past a footprint, and
/// one more keeps the first mip level clean.
pub const DILATE: usize = 2;

/// A texture is a palette when more than this fraction of its triangles cover under one texel.
pub const PALETTE_FRACTION: f32 = 0.5;

impl Coverage {
    /// Fraction of texels covered.
    pub fn fraction(&self) -> f32 {
        self.covered.iter().filter(|&&c| c).count() as f32 / self.covered.len().max(1) as f32
    }

    /// Most triangles map to under one texel: a colour palette (Kenney's models), on which a
    /// stylized texture cannot show a pattern.
    pub fn is_palette(&self) -> bool {
        self.triangles > 0 && self.sub_texel_triangles as f32 > PALETTE_FRACTION * self.triangles as f32
    }
}

/// Which image each triangle reads as its base colour, if any.
fn triangle_images(mesh: &Mesh) -> Vec<Option<(usize, Wrap, Wrap)>> {
    let mut out = vec![None; mesh.triangles.len()];
    for p in &mesh.primitives {
        let Some(material) = mesh.materials.get(p.material) else {
            continue;
        };
        if let Some((image, sampler)) = material.base_color_texture {
            let range = p.first_triangle as usize..(p.first_triangle + p.triangle_count) as usize;
            for t in &mut out[range] {
                *t = Some((image, sampler.wrap_s, sampler.wrap_t));
            }
        }
    }
    out
}

/// Texel index along one axis under a glTF wrap mode.
fn wrap_index(i: i64, n: usize, wrap: Wrap) -> usize {
    let n = n as i64;
    match wrap {
        Wrap::Repeat => i.rem_euclid(n) as usize,
        Wrap::ClampToEdge => i.clamp(0, n - 1) as usize,
        Wrap::MirroredRepeat => {
            let period = i.rem_euclid(2 * n);
            (if period < n { period } else { 2 * n - 1 - period }) as usize
        }
    }
}

/// The texels of `image` that `mesh` samples, on a `width` x `height` grid (the image's own
/// size, or a working size). A texel is covered when its centre lies in a triangle's UV
/// footprint (closed edges, so slivers count), or it holds one of the triangle's vertices, then
/// the set is dilated by `DILATE` texels. A footprint wider than the image (a tiling texture)
/// covers every texel. `image_size` is the image's own size, for the palette count.
pub fn uv_coverage(
    mesh: &Mesh,
    image: usize,
    width: usize,
    height: usize,
    image_size: (u32, u32),
) -> Coverage {
    let mut covered = vec![false; width * height];
    let (mut triangles, mut sub_texel) = (0, 0);
    let texel_area = image_size.0 as f64 * image_size.1 as f64;
    for (t, source) in triangle_images(mesh).into_iter().enumerate() {
        let Some((img, wrap_s, wrap_t)) = source else {
            continue;
        };
        if img != image || !mesh.has_uvs {
            continue;
        }
        triangles += 1;
        // glTF UV (0, 0) is the top-left of the image: v grows downwards, like rows.
        let uv = mesh.triangles[t].map(|i| mesh.uvs[i as usize]);
        let area = 0.5
            * ((uv[1][0] - uv[0][0]) as f64 * (uv[2][1] - uv[0][1]) as f64
                - (uv[2][0] - uv[0][0]) as f64 * (uv[1][1] - uv[0][1]) as f64)
                .abs();
        if area * texel_area < 1.0 {
            sub_texel += 1;
        }
        let p = uv.map(|[u, v]| [u as f64 * width as f64, v as f64 * height as f64]);
        let lo = [0, 1].map(|k| p.iter().map(|q| q[k]).fold(f64::INFINITY, f64::min));
        let hi = [0, 1].map(|k| p.iter().map(|q| q[k]).fold(f64::NEG_INFINITY, f64::max));
        if !(lo[0].is_finite() && lo[1].is_finite() && hi[0].is_finite() && hi[1].is_finite()) {
            continue;
        }
        if hi[0] - lo[0] > width as f64 || hi[1] - lo[1] > height as f64 {
            covered.iter_mut().for_each(|c| *c = true);
            continue;
        }
        let mut mark = |x: i64, y: i64| {
            covered[wrap_index(y, height, wrap_t) * width + wrap_index(x, width, wrap_s)] = true;
        };
        for q in &p {
            mark(q[0].floor() as i64, q[1].floor() as i64);
        }
        let edge = |a: [f64; 2], b: [f64; 2], x: f64, y: f64| {
            (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])
        };
        let orient = edge(p[0], p[1], p[2][0], p[2][1]);
        if orient == 0.0 {
            continue;
        }
        for y in lo[1].floor() as i64..=hi[1].floor() as i64 {
            for x in lo[0].floor() as i64..=hi[0].floor() as i64 {
                let (cx, cy) = (x as f64 + 0.5, y as f64 + 0.5);
                let inside = (0..3).all(|k| edge(p[k], p[(k + 1) % 3], cx, cy) * orient >= 0.0);
                if inside {
                    mark(x, y);
                }
            }
        }
    }
    Coverage {
        width,
        height,
        covered: dilate(&covered, width, height, DILATE),
        triangles,
        sub_texel_triangles: sub_texel,
    }
}

/// `mask` grown by `r` texels (a square neighbourhood), clamped at the borders.
pub fn dilate(mask: &[bool], width: usize, height: usize, r: usize) -> Vec<bool> {
    // Separable: rows, then columns.
    let mut rows = vec![false; mask.len()];
    for y in 0..height {
        for x in 0..width {
            let (a, b) = (x.saturating_sub(r), (x + r).min(width - 1));
            rows[y * width + x] = mask[y * width + a..=y * width + b].iter().any(|&m| m);
        }
    }
    let mut out = vec![false; mask.len()];
    for y in 0..height {
        let (a, b) = (y.saturating_sub(r), (y + r).min(height - 1));
        for x in 0..width {
            out[y * width + x] = (a..=b).any(|yy| rows[yy * width + x]);
        }
    }
    out
}

/// Fills the uncovered texels of `image` with a smooth extension of the covered ones
/// (push-pull: a mask-weighted image pyramid, then holes filled from coarser levels). Covered
/// texels are unchanged. With nothing covered the image is returned as it is.
pub fn fill_push_pull(image: &FeatureMap, mask: &[bool]) -> FeatureMap {
    let (w, h, c) = (image.width, image.height, image.channels);
    assert_eq!(mask.len(), w * h, "mask size");
    if !mask.iter().any(|&m| m) || mask.iter().all(|&m| m) {
        return image.clone();
    }
    // Level 0: premultiplied colour and weight.
    let mut levels = vec![(
        w,
        h,
        image
            .data
            .chunks_exact(c)
            .zip(mask)
            .flat_map(|(px, &m)| px.iter().map(move |&v| if m { v } else { 0.0 }))
            .collect::<Vec<f32>>(),
        mask.iter().map(|&m| m as u8 as f32).collect::<Vec<f32>>(),
    )];
    while levels.last().is_some_and(|l| l.0 > 1 || l.1 > 1) {
        let (pw, ph, pc, pwt) = levels.last().unwrap();
        let (nw, nh) = (pw.div_ceil(2), ph.div_ceil(2));
        let mut col = vec![0.0; nw * nh * c];
        let mut wt = vec![0.0; nw * nh];
        for y in 0..*ph {
            for x in 0..*pw {
                let (i, o) = (y * pw + x, (y / 2) * nw + x / 2);
                wt[o] += pwt[i];
                for k in 0..c {
                    col[o * c + k] += pc[i * c + k];
                }
            }
        }
        levels.push((nw, nh, col, wt));
    }
    // Pull: from the coarsest level down, a texel without weight takes its parent's colour.
    let mut parent: Vec<f32> = Vec::new();
    let mut parent_w = 0;
    for (lw, lh, col, wt) in levels.iter().rev() {
        let mut here = vec![0.0; lw * lh * c];
        for y in 0..*lh {
            for x in 0..*lw {
                let i = y * lw + x;
                for k in 0..c {
                    here[i * c + k] = if wt[i] > 0.0 {
                        col[i * c + k] / wt[i]
                    } else if parent.is_empty() {
                        0.0
                    } else {
                        parent[((y / 2) * parent_w + x / 2) * c + k]
                    };
                }
            }
        }
        parent = here;
        parent_w = *lw;
    }
    let mut out = image.clone();
    for (i, &m) in mask.iter().enumerate() {
        if !m {
            out.data[i * c..(i + 1) * c].copy_from_slice(&parent[i * c..(i + 1) * c]);
        }
    }
    out
}

/// Fills the uncovered texels of `image` by copying patches of covered texels: for each
/// `patch` x `patch` block that is not fully covered, its uncovered texels come from a block
/// chosen at random (seeded, so the result is deterministic) among the fully covered ones. The
/// patch side halves down to 1 texel until some block is fully covered. Keeps the colour and
/// pattern statistics of the islands, which is what a style code should see.
pub fn fill_by_patches(image: &FeatureMap, mask: &[bool], seed: u64) -> FeatureMap {
    let (w, h, c) = (image.width, image.height, image.channels);
    assert_eq!(mask.len(), w * h, "mask size");
    if !mask.iter().any(|&m| m) || mask.iter().all(|&m| m) {
        return image.clone();
    }
    let mut patch = (w.min(h) / 16).clamp(1, 32);
    let donors = loop {
        let donors: Vec<(usize, usize)> = (0..h / patch)
            .flat_map(|by| (0..w / patch).map(move |bx| (bx * patch, by * patch)))
            .filter(|&(x0, y0)| {
                (y0..y0 + patch).all(|y| mask[y * w + x0..y * w + x0 + patch].iter().all(|&m| m))
            })
            .collect();
        if !donors.is_empty() || patch == 1 {
            break donors;
        }
        patch /= 2;
    };
    let mut out = image.clone();
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = || {
        // xorshift64*: a few random choices, no need for a crate.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 33) as usize
    };
    for y0 in (0..h).step_by(patch) {
        for x0 in (0..w).step_by(patch) {
            let (x1, y1) = ((x0 + patch).min(w), (y0 + patch).min(h));
            if (y0..y1).all(|y| mask[y * w + x0..y * w + x1].iter().all(|&m| m)) {
                continue;
            }
            let (dx, dy) = donors[next() % donors.len()];
            for y in y0..y1 {
                for x in x0..x1 {
                    if !mask[y * w + x] {
                        let src = ((dy + y - y0) * w + dx + x - x0) * c;
                        out.data.copy_within(src..src + c, (y * w + x) * c);
                    }
                }
            }
        }
    }
    out
}

/// The image a target's style is taken from: the base-colour image read by the largest share of
/// the target's surface area. None without UVs or textures.
pub fn main_image(mesh: &Mesh) -> Option<usize> {
    if !mesh.has_uvs {
        return None;
    }
    let mut area = vec![0.0f64; mesh.images.len()];
    for (t, source) in triangle_images(mesh).into_iter().enumerate() {
        if let Some((img, _, _)) = source {
            if let Some(a) = area.get_mut(img) {
                *a += mesh.triangle_area(t) as f64;
            }
        }
    }
    (0..area.len())
        .filter(|&i| area[i] > 0.0)
        .max_by(|&a, &b| area[a].total_cmp(&area[b]))
}

/// Images that some triangle reads as base colour (the ones a texture stage restyles).
pub fn used_images(mesh: &Mesh) -> Vec<usize> {
    let mut used = vec![false; mesh.images.len()];
    for (img, _, _) in triangle_images(mesh).into_iter().flatten() {
        if let Some(u) = used.get_mut(img) {
            *u = true;
        }
    }
    (0..used.len()).filter(|&i| used[i]).collect()
}
