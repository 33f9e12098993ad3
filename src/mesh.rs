//! The crate's own mesh type: the seam between `io` and every later stage.
//!
//! Nothing past `io` sees glTF indices, accessors or byte offsets. A `Mesh` is a flattened scene:
//! node transforms baked, instances repeated, every primitive turned into triangles, all
//! vertices in one array and all triangles in one array, with the primitives as ranges of both.

/// How a texture coordinate outside [0, 1] is mapped (glTF sampler wrap modes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Wrap {
    #[default]
    Repeat,
    MirroredRepeat,
    ClampToEdge,
}

/// Texture filtering, kept as glTF states it so that export writes the same sampler back.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Sampler {
    pub wrap_s: Wrap,
    pub wrap_t: Wrap,
    /// glTF numeric filter codes (9728 NEAREST, 9729 LINEAR, 9984..9987 mipmap modes).
    pub mag_filter: Option<u32>,
    pub min_filter: Option<u32>,
}

/// A decoded image, RGBA8, row-major, top row first (as glTF and PNG store it).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// [height, width, 4] RGBA8
    pub rgba: Vec<u8>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum AlphaMode {
    #[default]
    Opaque,
    Mask,
    Blend,
}

/// The part of a glTF material this project reads and writes: base colour only.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    /// Linear RGBA multiplier of the texture (or the colour itself without one).
    pub base_color_factor: [f32; 4],
    /// Index into `Mesh::images`, with the sampler it is read through.
    pub base_color_texture: Option<(usize, Sampler)>,
    /// Kept only so export writes them back (viewers render metallic 1.0 as dark).
    pub metallic_factor: f32,
    pub roughness_factor: f32,
    pub alpha_mode: AlphaMode,
    pub alpha_cutoff: f32,
    pub double_sided: bool,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: String::new(),
            base_color_factor: [1.0; 4],
            base_color_texture: None,
            metallic_factor: 0.0,
            roughness_factor: 1.0,
            alpha_mode: AlphaMode::Opaque,
            alpha_cutoff: 0.5,
            double_sided: false,
        }
    }
}

/// A range of vertices and triangles sharing one material.
#[derive(Clone, Debug, PartialEq)]
pub struct Primitive {
    pub name: String,
    pub first_vertex: u32,
    pub vertex_count: u32,
    pub first_triangle: u32,
    pub triangle_count: u32,
    /// Index into `Mesh::materials`.
    pub material: usize,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// [N, 3] object-space positions, node transforms baked.
    pub positions: Vec<[f32; 3]>,
    /// [N, 3] unit normals (computed from the triangles when the file has none).
    pub normals: Vec<[f32; 3]>,
    /// [N, 2] TEXCOORD_0, KHR_texture_transform applied; zeros where `has_uvs` is false.
    pub uvs: Vec<[f32; 2]>,
    pub has_uvs: bool,
    /// [N] position-welded vertex id: vertices split only by UV or normal seams share one id,
    /// so edge adjacency across seams is recoverable. Ids are dense, 0..welded_count.
    pub welded: Vec<u32>,
    /// [F, 3] triangles, indices into the vertex arrays (global, not per primitive).
    pub triangles: Vec<[u32; 3]>,
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
    pub images: Vec<Image>,
}

impl Mesh {
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    pub fn welded_count(&self) -> usize {
        self.welded.iter().map(|&w| w as usize + 1).max().unwrap_or(0)
    }

    /// Axis-aligned bounds (min, max); zeros for an empty mesh.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        if self.positions.is_empty() {
            return ([0.0; 3], [0.0; 3]);
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &self.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }

    /// Length of the bounding-box diagonal (the method's unit of scale).
    pub fn diagonal(&self) -> f32 {
        let (lo, hi) = self.bounds();
        ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt()
    }

    /// Area of triangle `t` (zero for degenerate ones).
    pub fn triangle_area(&self, t: usize) -> f32 {
        let [a, b, c] = self.triangles[t].map(|i| glam::Vec3::from(self.positions[i as usize]));
        0.5 * (b - a).cross(c - a).length()
    }

    /// Total surface area.
    pub fn surface_area(&self) -> f32 {
        (0..self.triangles.len()).map(|t| self.triangle_area(t)).sum()
    }

    /// Area-weighted vertex normals from the triangles, for vertices in `range`.
    pub fn compute_normals(&mut self, vertices: std::ops::Range<usize>, triangles: std::ops::Range<usize>) {
        let mut acc = vec![glam::Vec3::ZERO; vertices.len()];
        for tri in &self.triangles[triangles] {
            let [a, b, c] = tri.map(|i| glam::Vec3::from(self.positions[i as usize]));
            // The unnormalized cross product weights each face by its area.
            let n = (b - a).cross(c - a);
            for &i in tri {
                acc[i as usize - vertices.start] += n;
            }
        }
        for (k, n) in acc.into_iter().enumerate() {
            self.normals[vertices.start + k] = n.try_normalize().unwrap_or(glam::Vec3::Y).into();
        }
    }

    /// Assigns `welded`: vertices whose positions agree to within 1e-6 of the bounding-box
    /// diagonal share an id. Quantizing to that grid is what makes seams exported by different
    /// tools (whose duplicated positions can differ in the last bits) weld.
    pub fn weld(&mut self) {
        let (lo, _) = self.bounds();
        let cell = (self.diagonal() * 1e-6).max(f32::MIN_POSITIVE);
        let mut ids = std::collections::HashMap::with_capacity(self.positions.len());
        self.welded = self
            .positions
            .iter()
            .map(|p| {
                let key = [0, 1, 2].map(|k| ((p[k] - lo[k]) / cell).round() as i64);
                let next = ids.len() as u32;
                *ids.entry(key).or_insert(next)
            })
            .collect();
    }
}

/// `v` scaled to unit length, +Y when it has none. Vectors already unit to 1e-6 are returned
/// bit for bit, so import and export can normalize without drifting on every round trip.
pub fn unit_normal(v: glam::Vec3) -> glam::Vec3 {
    if (v.length_squared() - 1.0).abs() < 2e-6 {
        v
    } else {
        v.try_normalize().unwrap_or(glam::Vec3::Y)
    }
}
