//! The built-in demo pair: two procedural textured creatures, so the page and `stylenet demo`
//! do something before the user brings models. The source is a stocky four-legged animal with a
//! warm spotted coat; the target a long-legged, long-necked one with a blue striped coat, so the
//! pair differs in both part proportions and texture.

use crate::mesh::{Image, Material, Mesh, Primitive, Sampler};
use glam::Vec3;

/// One rounded box part: centre, half extents, and the atlas cell its faces map into.
struct Part {
    centre: Vec3,
    half: Vec3,
}

const SUBDIV: usize = 6;
const ATLAS: u32 = 256;

/// (source, target).
pub fn demo_pair() -> (Mesh, Mesh) {
    demo_pair_at(SUBDIV)
}

/// The demo pair with each box face a `subdiv` x `subdiv` grid (`demo_pair` uses 6: 3,024
/// source triangles; the source has 84 subdiv^2 triangles, e.g. 21,504 at 16, the bench's
/// 20K-face source).
pub fn demo_pair_at(subdiv: usize) -> (Mesh, Mesh) {
    let subdiv = subdiv.max(1);
    let source = [
        Part {
            centre: Vec3::new(0.0, 0.55, 0.0),
            half: Vec3::new(0.30, 0.22, 0.55),
        }, // body
        Part {
            centre: Vec3::new(0.0, 0.85, 0.70),
            half: Vec3::new(0.20, 0.18, 0.22),
        }, // head
        Part {
            centre: Vec3::new(-0.2, 0.18, 0.40),
            half: Vec3::new(0.08, 0.18, 0.08),
        }, // legs
        Part {
            centre: Vec3::new(0.2, 0.18, 0.40),
            half: Vec3::new(0.08, 0.18, 0.08),
        },
        Part {
            centre: Vec3::new(-0.2, 0.18, -0.40),
            half: Vec3::new(0.08, 0.18, 0.08),
        },
        Part {
            centre: Vec3::new(0.2, 0.18, -0.40),
            half: Vec3::new(0.08, 0.18, 0.08),
        },
        Part {
            centre: Vec3::new(0.0, 0.70, -0.70),
            half: Vec3::new(0.05, 0.05, 0.18),
        }, // tail
    ];
    let target = [
        Part {
            centre: Vec3::new(0.0, 1.10, 0.0),
            half: Vec3::new(0.22, 0.20, 0.45),
        }, // body
        Part {
            centre: Vec3::new(0.0, 1.75, 0.55),
            half: Vec3::new(0.10, 0.45, 0.10),
        }, // neck
        Part {
            centre: Vec3::new(0.0, 2.25, 0.70),
            half: Vec3::new(0.12, 0.10, 0.20),
        }, // head
        Part {
            centre: Vec3::new(-0.15, 0.45, 0.32),
            half: Vec3::new(0.06, 0.45, 0.06),
        }, // legs
        Part {
            centre: Vec3::new(0.15, 0.45, 0.32),
            half: Vec3::new(0.06, 0.45, 0.06),
        },
        Part {
            centre: Vec3::new(-0.15, 0.45, -0.32),
            half: Vec3::new(0.06, 0.45, 0.06),
        },
        Part {
            centre: Vec3::new(0.15, 0.45, -0.32),
            half: Vec3::new(0.06, 0.45, 0.06),
        },
        Part {
            centre: Vec3::new(0.0, 1.05, -0.55),
            half: Vec3::new(0.03, 0.25, 0.03),
        }, // tail
    ];
    (
        creature("demo-source", &source, spotted_coat(), subdiv),
        creature("demo-target", &target, striped_coat(), subdiv),
    )
}

fn creature(name: &str, parts: &[Part], coat: Image, subdiv: usize) -> Mesh {
    let mut mesh = Mesh {
        has_uvs: true,
        ..Default::default()
    };
    let cells = (parts.len() * 6) as u32;
    let cols = (cells as f32).sqrt().ceil() as u32;
    let cell_size = 1.0 / cols as f32;
    for (pi, part) in parts.iter().enumerate() {
        for face in 0..6 {
            let cell = (pi * 6 + face) as u32;
            let origin = [(cell % cols) as f32 * cell_size, (cell / cols) as f32 * cell_size];
            add_face(&mut mesh, part, face, origin, cell_size, subdiv);
        }
    }
    let n = mesh.positions.len();
    mesh.normals = vec![[0.0; 3]; n];
    let t = mesh.triangles.len();
    mesh.compute_normals(0..n, 0..t);
    mesh.weld();
    mesh.images.push(coat);
    mesh.materials.push(Material {
        name: format!("{name}-coat"),
        base_color_texture: Some((0, Sampler::default())),
        ..Default::default()
    });
    mesh.primitives.push(Primitive {
        name: name.to_string(),
        first_vertex: 0,
        vertex_count: n as u32,
        first_triangle: 0,
        triangle_count: t as u32,
        material: 0,
    });
    mesh
}

/// One face of a rounded box as a `subdiv` x `subdiv` grid, mapped into one atlas cell (with a
/// small inset so bilinear sampling does not bleed across cells).
fn add_face(mesh: &mut Mesh, part: &Part, face: usize, origin: [f32; 2], cell: f32, subdiv: usize) {
    let axis = face / 2;
    let sign = if face.is_multiple_of(2) { 1.0 } else { -1.0 };
    let (u_axis, v_axis) = ((axis + 1) % 3, (axis + 2) % 3);
    let base = mesh.positions.len() as u32;
    let inset = cell * 0.06;
    for j in 0..=subdiv {
        for i in 0..=subdiv {
            let s = i as f32 / subdiv as f32 * 2.0 - 1.0;
            let t = j as f32 / subdiv as f32 * 2.0 - 1.0;
            let mut cube = Vec3::ZERO;
            cube[axis] = sign;
            cube[u_axis] = s * sign;
            cube[v_axis] = t;
            // Map the cube onto the unit L4 sphere: a box with rounded edges.
            let l4 = (cube.x.powi(4) + cube.y.powi(4) + cube.z.powi(4)).powf(0.25);
            let p = part.centre + part.half * (cube / l4);
            mesh.positions.push(p.into());
            let u = origin[0] + inset + (cell - 2.0 * inset) * (i as f32 / subdiv as f32);
            let v = origin[1] + inset + (cell - 2.0 * inset) * (j as f32 / subdiv as f32);
            mesh.uvs.push([u, v]);
        }
    }
    let row = subdiv as u32 + 1;
    for j in 0..subdiv as u32 {
        for i in 0..subdiv as u32 {
            let a = base + j * row + i;
            let (b, c, d) = (a + 1, a + row, a + row + 1);
            // Counter-clockwise seen from outside: u x v points along +axis * sign.
            mesh.triangles.push([a, b, d]);
            mesh.triangles.push([a, d, c]);
        }
    }
}

fn coat(pixel: impl Fn(f32, f32) -> [f32; 3], name: &str) -> Image {
    let mut rgba = Vec::with_capacity((ATLAS * ATLAS * 4) as usize);
    for y in 0..ATLAS {
        for x in 0..ATLAS {
            let c = pixel(x as f32 / ATLAS as f32, y as f32 / ATLAS as f32);
            rgba.extend(c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8));
            rgba.push(255);
        }
    }
    Image {
        name: name.into(),
        width: ATLAS,
        height: ATLAS,
        rgba,
    }
}

/// Warm ochre with dark brown spots.
fn spotted_coat() -> Image {
    coat(
        |u, v| {
            let (fu, fv) = (
                (u * 24.0).fract() - 0.5,
                (v * 24.0 + (u * 12.0).floor() * 0.5).fract() - 0.5,
            );
            let spot = ((fu * fu + fv * fv).sqrt() < 0.28) as u32 as f32;
            let base = [0.86, 0.62, 0.30];
            let dark = [0.35, 0.20, 0.10];
            [0, 1, 2].map(|k| base[k] * (1.0 - spot) + dark[k] * spot)
        },
        "spotted",
    )
}

/// Cream and deep blue diagonal stripes.
fn striped_coat() -> Image {
    coat(
        |u, v| {
            let s = ((u + v) * 40.0).sin() * 0.5 + 0.5;
            let a = [0.95, 0.92, 0.80];
            let b = [0.10, 0.25, 0.60];
            [0, 1, 2].map(|k| a[k] * s + b[k] * (1.0 - s))
        },
        "striped",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demo_pair_is_closed_textured_and_outward_facing() {
        let (src, tgt) = demo_pair();
        for m in [&src, &tgt] {
            assert!(m.triangle_count() > 2000);
            assert!(m.welded_count() < m.vertex_count());
            // Closed rounded boxes: the signed volume is positive when faces point outwards.
            let vol: f32 = m
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| Vec3::from(m.positions[i as usize]));
                    a.dot(b.cross(c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "volume {vol}");
            assert_eq!(m.images[0].rgba.len(), (ATLAS * ATLAS * 4) as usize);
        }
        // The target is taller: different proportions are the point of the pair.
        assert!(tgt.bounds().1[1] > 1.5 * src.bounds().1[1]);
    }
}
