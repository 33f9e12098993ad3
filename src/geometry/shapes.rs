//! Procedural part-labelled point clouds: the geometry network's training data.
//!
//! Each shape is a creature, vehicle or object assembled from primitives (ellipsoids, boxes,
//! cylinders) with random proportions, sampled on the primitives' surfaces; each point carries
//! the label of its primitive's part, one of the network's `PARTS` = 8 output slots. Within a
//! category a slot always means the same part (a quadruped's slot 2 is always the front-left
//! leg), which is what lets the network learn "ellipsoid i covers part i" from D_part.
//! Everything is deterministic from a seed (`ShapeRng`, splitmix64), and clouds are normalized
//! like the stylizer normalizes meshes (bounding-box centre, unit diagonal), +Y up, facing +Z,
//! symmetric about x = 0. Owns no GPU state.

use glam::{Quat, Vec3};

/// Output slots of the network (parts per shape).
pub const PARTS: u32 = 8;

/// splitmix64: a tiny PRNG whose whole state is one u64 (so a trainer's checkpoint can hold it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShapeRng(pub u64);

impl ShapeRng {
    pub fn new(seed: u64) -> ShapeRng {
        ShapeRng(seed ^ 0x5DEE_CE66_D1CE_4E5B)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }
    pub fn below(&mut self, n: u32) -> u32 {
        (((self.next_u64() >> 32) * n as u64) >> 32) as u32
    }
}

/// Shape families; slots are consistent within one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Category {
    /// 0 body, 1 head, 2-5 legs (front left, front right, back left, back right), 6 tail, 7 neck
    Quadruped,
    /// 0 torso, 1 head, 2-3 legs (left, right), 4-5 arms (left, right), 6 pelvis, 7 neck
    Biped,
    /// 0 body, 1 head, 2-3 wings or pectoral fins (left, right), 4-5 legs or pelvic fins, 6 tail,
    /// 7 beak or dorsal fin
    FishBird,
    /// 0 body, 1 cabin, 2-5 wheels (front left, front right, back left, back right), 6 hood,
    /// 7 rear (spoiler or bed)
    Vehicle,
    /// chairs, vases and lamps: 0 main body (seat / belly / stem), 1 upper part (back / neck /
    /// shade), 2-5 supports (legs / feet), 6-7 side parts (armrests / handles)
    Object,
}

pub const CATEGORIES: [Category; 5] = [
    Category::Quadruped,
    Category::Biped,
    Category::FishBird,
    Category::Vehicle,
    Category::Object,
];

#[derive(Clone, Copy, Debug)]
enum Kind {
    Ellipsoid,
    Box,
    /// axis along the primitive's local y
    Cylinder,
}

#[derive(Clone, Copy, Debug)]
struct Primitive {
    kind: Kind,
    centre: Vec3,
    /// semi-axes (box: half extents; cylinder: radius x, half height y, radius z)
    half: Vec3,
    rotation: Quat,
    label: u32,
}

impl Primitive {
    fn new(kind: Kind, centre: Vec3, half: Vec3, label: u32) -> Primitive {
        Primitive {
            kind,
            centre,
            half,
            rotation: Quat::IDENTITY,
            label,
        }
    }
    fn turned(mut self, rotation: Quat) -> Primitive {
        self.rotation = rotation;
        self
    }
    /// Approximate surface area (the sampling weight).
    fn area(&self) -> f32 {
        let [a, b, c] = self.half.to_array();
        match self.kind {
            // Knud Thomsen's approximation, p = 1.6075
            Kind::Ellipsoid => {
                let p = 1.6075f32;
                let m = ((a * b).powf(p) + (a * c).powf(p) + (b * c).powf(p)) / 3.0;
                4.0 * std::f32::consts::PI * m.powf(1.0 / p)
            }
            Kind::Box => 8.0 * (a * b + b * c + a * c),
            Kind::Cylinder => {
                let r = 0.5 * (a + c);
                2.0 * std::f32::consts::PI * r * (2.0 * b) + 2.0 * std::f32::consts::PI * a * c
            }
        }
    }
    fn sample(&self, rng: &mut ShapeRng) -> Vec3 {
        let local = match self.kind {
            Kind::Ellipsoid => {
                let z = rng.range(-1.0, 1.0);
                let t = rng.range(0.0, std::f32::consts::TAU);
                let r = (1.0 - z * z).max(0.0).sqrt();
                Vec3::new(r * t.cos(), r * t.sin(), z) * self.half
            }
            Kind::Box => {
                let h = self.half;
                let areas = [h.y * h.z, h.x * h.z, h.x * h.y];
                let pick = rng.f32() * (areas[0] + areas[1] + areas[2]);
                let axis = if pick < areas[0] {
                    0
                } else if pick < areas[0] + areas[1] {
                    1
                } else {
                    2
                };
                let mut p = Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
                p[axis] = if rng.f32() < 0.5 { -1.0 } else { 1.0 };
                p * h
            }
            Kind::Cylinder => {
                let h = self.half;
                let side = 2.0 * std::f32::consts::PI * 0.5 * (h.x + h.z) * 2.0 * h.y;
                let cap = std::f32::consts::PI * h.x * h.z;
                let t = rng.range(0.0, std::f32::consts::TAU);
                if rng.f32() * (side + 2.0 * cap) < side {
                    Vec3::new(h.x * t.cos(), rng.range(-h.y, h.y), h.z * t.sin())
                } else {
                    let r = rng.f32().sqrt();
                    let y = if rng.f32() < 0.5 { -h.y } else { h.y };
                    Vec3::new(h.x * r * t.cos(), y, h.z * r * t.sin())
                }
            }
        };
        self.centre + self.rotation * local
    }
}

/// A labelled cloud: points [n, 3] normalized (bounding-box centre, unit diagonal), labels [n]
/// in 0..PARTS.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelledShape {
    pub category: Category,
    pub points: Vec<[f32; 3]>,
    pub labels: Vec<u32>,
}

impl LabelledShape {
    /// Parts that have at least one point.
    pub fn parts_present(&self) -> Vec<u32> {
        let mut seen = [false; PARTS as usize];
        for &l in &self.labels {
            seen[l as usize] = true;
        }
        (0..PARTS).filter(|&i| seen[i as usize]).collect()
    }
}

/// A left/right pair about x = 0.
fn mirrored(p: Primitive, left: u32, right: u32) -> [Primitive; 2] {
    let mut l = p;
    l.label = left;
    l.centre.x = -p.centre.x.abs();
    let mut r = p;
    r.label = right;
    r.centre.x = p.centre.x.abs();
    // Mirroring a rotation about x = 0: (w, x, y, z) -> (w, x, -y, -z).
    let q = p.rotation;
    r.rotation = Quat::from_xyzw(q.x, -q.y, -q.z, q.w);
    [l, r]
}

fn quadruped(rng: &mut ShapeRng) -> Vec<Primitive> {
    use Kind::*;
    let leg_h = rng.range(0.15, 0.6);
    let body = Vec3::new(rng.range(0.15, 0.35), rng.range(0.12, 0.3), rng.range(0.35, 0.7));
    let body_y = 2.0 * leg_h + 0.6 * body.y;
    let leg_r = rng.range(0.04, 0.1);
    let neck_len = rng.range(0.05, 0.5);
    let neck_tilt = rng.range(0.2, 1.2);
    let neck_base = Vec3::new(0.0, body_y + 0.4 * body.y, body.z * 0.8);
    let neck_dir = Vec3::new(0.0, neck_tilt.sin(), neck_tilt.cos());
    let neck_centre = neck_base + neck_dir * neck_len;
    let head = Vec3::new(rng.range(0.08, 0.2), rng.range(0.07, 0.16), rng.range(0.1, 0.25));
    let head_centre = neck_base + neck_dir * (2.0 * neck_len) + Vec3::new(0.0, 0.0, head.z * 0.5);
    let tail_len = rng.range(0.05, 0.4);
    let tail_tilt = rng.range(-0.8, 0.6);
    let mut parts = vec![
        Primitive::new(Ellipsoid, Vec3::new(0.0, body_y, 0.0), body, 0),
        Primitive::new(Ellipsoid, head_centre, head, 1),
        Primitive::new(
            Cylinder,
            neck_centre,
            Vec3::new(leg_r * 1.3, neck_len, leg_r * 1.3),
            7,
        )
        .turned(Quat::from_rotation_x(std::f32::consts::FRAC_PI_2 - neck_tilt)),
        Primitive::new(
            Cylinder,
            Vec3::new(
                0.0,
                body_y + tail_tilt.sin() * tail_len,
                -body.z - tail_tilt.cos() * tail_len * 0.8,
            ),
            Vec3::new(leg_r * 0.5, tail_len, leg_r * 0.5),
            6,
        )
        .turned(Quat::from_rotation_x(-(std::f32::consts::FRAC_PI_2 - tail_tilt))),
    ];
    let spread = body.x * rng.range(0.5, 0.9);
    for (z, labels) in [(body.z * 0.7, (2, 3)), (-body.z * 0.7, (4, 5))] {
        let leg = Primitive::new(
            Cylinder,
            Vec3::new(spread, leg_h, z),
            Vec3::new(leg_r, leg_h, leg_r),
            0,
        );
        parts.extend(mirrored(leg, labels.0, labels.1));
    }
    parts
}

fn biped(rng: &mut ShapeRng) -> Vec<Primitive> {
    use Kind::*;
    let leg_h = rng.range(0.25, 0.55);
    let leg_r = rng.range(0.05, 0.11);
    let pelvis = Vec3::new(
        rng.range(0.14, 0.24),
        rng.range(0.06, 0.12),
        rng.range(0.08, 0.14),
    );
    let pelvis_y = 2.0 * leg_h + pelvis.y * 0.5;
    let torso = Vec3::new(
        pelvis.x * rng.range(0.9, 1.4),
        rng.range(0.18, 0.4),
        pelvis.z * rng.range(0.9, 1.4),
    );
    let torso_y = pelvis_y + pelvis.y + torso.y;
    let neck_h = rng.range(0.02, 0.08);
    let head = Vec3::splat(rng.range(0.08, 0.2)) * Vec3::new(1.0, rng.range(0.9, 1.3), 1.0);
    let arm_len = rng.range(0.2, 0.45);
    let arm_r = leg_r * rng.range(0.6, 0.9);
    let arm_angle = rng.range(0.05, 1.2);
    let shoulder = Vec3::new(torso.x + arm_r, torso_y + torso.y * 0.8, 0.0);
    let arm_centre = shoulder + Vec3::new(arm_angle.sin() * arm_len, -arm_angle.cos() * arm_len, 0.0);
    let mut parts = vec![
        Primitive::new(Box, Vec3::new(0.0, torso_y, 0.0), torso, 0),
        Primitive::new(
            Ellipsoid,
            Vec3::new(0.0, torso_y + torso.y + 2.0 * neck_h + head.y, 0.0),
            head,
            1,
        ),
        Primitive::new(Box, Vec3::new(0.0, pelvis_y, 0.0), pelvis, 6),
        Primitive::new(
            Cylinder,
            Vec3::new(0.0, torso_y + torso.y + neck_h, 0.0),
            Vec3::new(leg_r * 0.8, neck_h, leg_r * 0.8),
            7,
        ),
    ];
    let leg = Primitive::new(
        Cylinder,
        Vec3::new(pelvis.x * 0.55, leg_h, 0.0),
        Vec3::new(leg_r, leg_h, leg_r),
        0,
    );
    parts.extend(mirrored(leg, 2, 3));
    let arm = Primitive::new(Cylinder, arm_centre, Vec3::new(arm_r, arm_len, arm_r), 0)
        .turned(Quat::from_rotation_z(arm_angle));
    parts.extend(mirrored(arm, 4, 5));
    parts
}

fn fish_bird(rng: &mut ShapeRng) -> Vec<Primitive> {
    use Kind::*;
    let bird = rng.f32() < 0.5;
    let body = Vec3::new(rng.range(0.08, 0.2), rng.range(0.1, 0.25), rng.range(0.3, 0.6));
    let lift = if bird { rng.range(0.1, 0.3) } else { 0.0 };
    let y = lift + body.y;
    let head = Vec3::splat(rng.range(0.6, 0.9)) * body.y * Vec3::new(0.8, 1.0, 1.0);
    let head_c = Vec3::new(
        0.0,
        y + if bird { body.y * 0.6 } else { 0.0 },
        body.z + head.z * 0.5,
    );
    let wing_span = rng.range(0.15, 0.6) * if bird { 1.0 } else { 0.4 };
    let wing_angle = rng.range(-0.3, 0.5);
    let wing = Primitive::new(
        Ellipsoid,
        Vec3::new(
            body.x + wing_span * wing_angle.cos(),
            y + wing_span * wing_angle.sin(),
            0.0,
        ),
        Vec3::new(wing_span, 0.02, body.z * rng.range(0.3, 0.6)),
        0,
    )
    .turned(Quat::from_rotation_z(wing_angle));
    let tail_len = rng.range(0.1, 0.3);
    let mut parts = vec![
        Primitive::new(Ellipsoid, Vec3::new(0.0, y, 0.0), body, 0),
        Primitive::new(Ellipsoid, head_c, head, 1),
        Primitive::new(
            if bird { Box } else { Ellipsoid },
            Vec3::new(0.0, y, -body.z - tail_len * 0.8),
            Vec3::new(
                if bird { body.x * 0.8 } else { 0.02 },
                if bird { 0.02 } else { body.y * 0.9 },
                tail_len,
            ),
            6,
        ),
        Primitive::new(
            if bird { Cylinder } else { Ellipsoid },
            if bird {
                head_c + Vec3::new(0.0, 0.0, head.z + 0.04)
            } else {
                Vec3::new(0.0, y + body.y, 0.0)
            },
            if bird {
                Vec3::new(0.02, 0.05, 0.02)
            } else {
                Vec3::new(0.02, body.y * 0.5, body.z * 0.4)
            },
            7,
        )
        .turned(if bird {
            Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)
        } else {
            Quat::IDENTITY
        }),
    ];
    parts.extend(mirrored(wing, 2, 3));
    let low = if bird {
        Primitive::new(
            Cylinder,
            Vec3::new(body.x * 0.4, lift * 0.5, 0.0),
            Vec3::new(0.015, lift * 0.5 + 0.01, 0.015),
            0,
        )
    } else {
        Primitive::new(
            Ellipsoid,
            Vec3::new(body.x * 0.6, y - body.y * 0.8, -body.z * 0.2),
            Vec3::new(0.1, 0.02, 0.06),
            0,
        )
        .turned(Quat::from_rotation_z(-0.5))
    };
    parts.extend(mirrored(low, 4, 5));
    parts
}

fn vehicle(rng: &mut ShapeRng) -> Vec<Primitive> {
    use Kind::*;
    let body = Vec3::new(rng.range(0.2, 0.35), rng.range(0.08, 0.2), rng.range(0.4, 0.8));
    let wheel_r = rng.range(0.08, 0.18);
    let y = wheel_r + body.y * 0.6;
    let cabin = Vec3::new(
        body.x * rng.range(0.7, 0.95),
        rng.range(0.08, 0.22),
        body.z * rng.range(0.25, 0.6),
    );
    let cabin_z = rng.range(-0.4, 0.3) * body.z;
    let hood_len = body.z * rng.range(0.1, 0.3);
    let truck = rng.f32() < 0.5;
    let mut parts = vec![
        Primitive::new(Box, Vec3::new(0.0, y, 0.0), body, 0),
        Primitive::new(Box, Vec3::new(0.0, y + body.y + cabin.y, cabin_z), cabin, 1),
        Primitive::new(
            Box,
            Vec3::new(0.0, y + body.y * 0.3, body.z + hood_len),
            Vec3::new(body.x * 0.9, body.y * 0.6, hood_len),
            6,
        ),
        if truck {
            Primitive::new(
                Box,
                Vec3::new(0.0, y + body.y + 0.05, -body.z * 0.65),
                Vec3::new(body.x, 0.05, body.z * 0.35),
                7,
            )
        } else {
            Primitive::new(
                Box,
                Vec3::new(0.0, y + body.y + 0.08, -body.z * 0.95),
                Vec3::new(body.x * 0.9, 0.015, 0.05),
                7,
            )
        },
    ];
    let wheel_w = rng.range(0.03, 0.08);
    for (z, labels) in [(body.z * 0.65, (2, 3)), (-body.z * 0.65, (4, 5))] {
        let wheel = Primitive::new(
            Cylinder,
            Vec3::new(body.x + wheel_w, wheel_r, z),
            Vec3::new(wheel_r, wheel_w, wheel_r),
            0,
        )
        .turned(Quat::from_rotation_z(std::f32::consts::FRAC_PI_2));
        parts.extend(mirrored(wheel, labels.0, labels.1));
    }
    parts
}

fn object(rng: &mut ShapeRng) -> Vec<Primitive> {
    use Kind::*;
    match rng.below(3) {
        0 => {
            // chair
            let leg_h = rng.range(0.15, 0.35);
            let seat = Vec3::new(rng.range(0.18, 0.3), rng.range(0.02, 0.05), rng.range(0.18, 0.3));
            let sy = 2.0 * leg_h + seat.y;
            let back_h = rng.range(0.15, 0.45);
            let leg_r = rng.range(0.015, 0.04);
            let mut parts = vec![
                Primitive::new(Box, Vec3::new(0.0, sy, 0.0), seat, 0),
                Primitive::new(
                    Box,
                    Vec3::new(0.0, sy + seat.y + back_h, -seat.z + 0.02),
                    Vec3::new(seat.x, back_h, 0.02),
                    1,
                ),
            ];
            for (z, labels) in [(seat.z * 0.85, (2, 3)), (-seat.z * 0.85, (4, 5))] {
                let leg = Primitive::new(
                    Box,
                    Vec3::new(seat.x * 0.85, leg_h, z),
                    Vec3::new(leg_r, leg_h, leg_r),
                    0,
                );
                parts.extend(mirrored(leg, labels.0, labels.1));
            }
            if rng.f32() < 0.6 {
                let arm = Primitive::new(
                    Box,
                    Vec3::new(seat.x, sy + 0.12, 0.0),
                    Vec3::new(0.02, 0.02, seat.z * 0.8),
                    0,
                );
                parts.extend(mirrored(arm, 6, 7));
            }
            parts
        }
        1 => {
            // vase
            let belly = Vec3::new(rng.range(0.12, 0.3), rng.range(0.15, 0.4), 0.0);
            let belly = Vec3::new(belly.x, belly.y, belly.x);
            let neck_h = rng.range(0.05, 0.25);
            let neck_r = belly.x * rng.range(0.3, 0.7);
            let foot_h = rng.range(0.01, 0.05);
            let by = 2.0 * foot_h + belly.y;
            let mut parts = vec![
                Primitive::new(Ellipsoid, Vec3::new(0.0, by, 0.0), belly, 0),
                Primitive::new(
                    Cylinder,
                    Vec3::new(0.0, by + belly.y * 0.9 + neck_h, 0.0),
                    Vec3::new(neck_r, neck_h, neck_r),
                    1,
                ),
            ];
            // The foot as four quarter slots, so supports fill 2-5 as in chairs.
            let foot_r = belly.x * rng.range(0.4, 0.8);
            for (i, (x, z)) in [(-1.0f32, 1.0f32), (1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
                .iter()
                .enumerate()
            {
                parts.push(Primitive::new(
                    Cylinder,
                    Vec3::new(x * foot_r * 0.5, foot_h, z * foot_r * 0.5),
                    Vec3::new(foot_r * 0.5, foot_h, foot_r * 0.5),
                    2 + i as u32,
                ));
            }
            if rng.f32() < 0.6 {
                let handle = Primitive::new(
                    Ellipsoid,
                    Vec3::new(neck_r + 0.05, by + belly.y * 0.6, 0.0),
                    Vec3::new(0.05, belly.y * 0.35, 0.015),
                    0,
                );
                parts.extend(mirrored(handle, 6, 7));
            }
            parts
        }
        _ => {
            // lamp
            let stem_h = rng.range(0.2, 0.6);
            let stem_r = rng.range(0.01, 0.04);
            let base_h = rng.range(0.01, 0.04);
            let base_r = rng.range(0.08, 0.2);
            let shade = Vec3::new(rng.range(0.12, 0.3), rng.range(0.08, 0.2), 0.0);
            let shade = Vec3::new(shade.x, shade.y, shade.x);
            let top = 2.0 * base_h + 2.0 * stem_h;
            let mut parts = vec![
                Primitive::new(
                    Cylinder,
                    Vec3::new(0.0, 2.0 * base_h + stem_h, 0.0),
                    Vec3::new(stem_r, stem_h, stem_r),
                    0,
                ),
                Primitive::new(Cylinder, Vec3::new(0.0, top + shade.y * 0.6, 0.0), shade, 1),
            ];
            for (i, (x, z)) in [(-1.0f32, 1.0f32), (1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
                .iter()
                .enumerate()
            {
                parts.push(Primitive::new(
                    Cylinder,
                    Vec3::new(x * base_r * 0.5, base_h, z * base_r * 0.5),
                    Vec3::new(base_r * 0.5, base_h, base_r * 0.5),
                    2 + i as u32,
                ));
            }
            parts
        }
    }
}

/// One shape of `category` with `count` surface samples, from `rng` (advanced).
pub fn generate(category: Category, count: usize, rng: &mut ShapeRng) -> LabelledShape {
    let prims = match category {
        Category::Quadruped => quadruped(rng),
        Category::Biped => biped(rng),
        Category::FishBird => fish_bird(rng),
        Category::Vehicle => vehicle(rng),
        Category::Object => object(rng),
    };
    // Every primitive gets at least a few samples (a thin tail is still a part), the rest by
    // area; few, so the cloud stays close to the area-uniform samples of a real mesh.
    let areas: Vec<f32> = prims.iter().map(|p| p.area().max(1e-6)).collect();
    let total: f32 = areas.iter().sum();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut acc = 0.0;
    for a in &areas {
        acc += a / total;
        cumulative.push(acc);
    }
    let floor = (count / (16 * prims.len())).min(8);
    let mut points = Vec::with_capacity(count);
    let mut labels = Vec::with_capacity(count);
    for i in 0..count {
        let j = if i < floor * prims.len() {
            i % prims.len()
        } else {
            let u = rng.f32();
            cumulative.iter().position(|&c| u < c).unwrap_or(prims.len() - 1)
        };
        points.push(prims[j].sample(rng));
        labels.push(prims[j].label);
    }
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for p in &points {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    let centre = 0.5 * (lo + hi);
    let scale = 1.0 / (hi - lo).length().max(1e-6);
    LabelledShape {
        category,
        points: points.iter().map(|p| ((*p - centre) * scale).into()).collect(),
        labels,
    }
}

/// A training pair (P, Q): the same category nine times in ten, any two otherwise.
pub fn draw_pair(count: usize, rng: &mut ShapeRng) -> (LabelledShape, LabelledShape) {
    let a = CATEGORIES[rng.below(CATEGORIES.len() as u32) as usize];
    let b = if rng.f32() < 0.9 {
        a
    } else {
        CATEGORIES[rng.below(CATEGORIES.len() as u32) as usize]
    };
    let p = generate(a, count, rng);
    let q = generate(b, count, rng);
    (p, q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_are_valid_bounded_and_deterministic() {
        for (ci, &c) in CATEGORIES.iter().enumerate() {
            for s in 0..20u64 {
                let mut rng = ShapeRng::new(s * 31 + ci as u64);
                let shape = generate(c, 1024, &mut rng);
                assert_eq!(shape.points.len(), 1024);
                assert!(shape.labels.iter().all(|&l| l < PARTS));
                let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
                for p in &shape.points {
                    assert!(p.iter().all(|v| v.is_finite()));
                    lo = lo.min(Vec3::from(*p));
                    hi = hi.max(Vec3::from(*p));
                }
                assert!(
                    ((hi - lo).length() - 1.0).abs() < 1e-4,
                    "{c:?} diagonal {}",
                    (hi - lo).length()
                );
                assert!((0.5 * (lo + hi)).length() < 1e-4);
                // body, head-or-upper part and the four supports are always there
                let present = shape.parts_present();
                for slot in [0, 1, 2, 3, 4, 5] {
                    assert!(
                        present.contains(&slot),
                        "{c:?} seed {s} lacks slot {slot}: {present:?}"
                    );
                }
                // left/right slot pairs sit on opposite sides of x = 0
                for (l, r) in [(2, 3), (4, 5)] {
                    let mean_x = |slot: u32| {
                        let xs: Vec<f32> = shape
                            .points
                            .iter()
                            .zip(&shape.labels)
                            .filter(|(_, &k)| k == slot)
                            .map(|(p, _)| p[0])
                            .collect();
                        xs.iter().sum::<f32>() / xs.len() as f32
                    };
                    assert!(mean_x(l) < 0.0 && mean_x(r) > 0.0, "{c:?} seed {s} slots {l}/{r}");
                }
                let mut again = ShapeRng::new(s * 31 + ci as u64);
                assert_eq!(generate(c, 1024, &mut again), shape);
            }
        }
        let mut r1 = ShapeRng::new(7);
        let mut r2 = ShapeRng::new(8);
        assert_ne!(draw_pair(256, &mut r1).0.points, draw_pair(256, &mut r2).0.points);
    }
}
