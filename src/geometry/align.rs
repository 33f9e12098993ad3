//! Normalization and alignment of a pair (DESIGN.md 2): both shapes centred on their bounding
//! box and scaled to unit diagonal; the target also turned about +Y to the yaw that best
//! matches the source (8 candidates 45 degrees apart, the best refined by golden-section
//! search, scored by Chamfer-L1 after normalization), unless the user gives the yaw; and the
//! symmetry plane found the same way (the best vertical plane through the centroid by mirror
//! Chamfer, 8 candidate normals 22.5 degrees apart, refined), not assumed.
//!
//! All on the CPU: a few thousand points, a few dozen Chamfer evaluations (brute force,
//! about 4M distance pairs each at 2,048 points), well under a second in release builds.

use crate::error::Error;
use crate::geometry::chamfer::Plane;
use crate::geometry::eval::chamfer_l1;
use crate::geometry::fit::Normalization;
use glam::{Mat3, Vec3};

/// Candidates of the coarse yaw search (DESIGN.md 2: "of 8 candidates, refined").
pub const YAW_CANDIDATES: u32 = 8;
/// Golden-section steps of the refinement; the bracket shrinks to 45 * 0.618^10 ~ 0.4 degrees.
const REFINE_STEPS: u32 = 10;
/// How much better (as a ratio of Chamfers) a turned target must score than the unturned one,
/// and a refined yaw than its coarse candidate, to be chosen.
const YAW_MARGIN: f32 = 1.10;

/// The map from a shape's own frame to the common one: turn by `yaw` radians about +Y, then
/// normalize (bounding-box centre of the turned shape, unit diagonal).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub yaw: f32,
    pub norm: Normalization,
}

impl Frame {
    /// Normalization only (the source's frame).
    pub fn of_points(points: &[[f32; 3]], yaw: f32) -> Result<Frame, Error> {
        let r = yaw_matrix(yaw);
        let turned: Vec<[f32; 3]> = points.iter().map(|p| (r * Vec3::from(*p)).into()).collect();
        Ok(Frame {
            yaw,
            norm: Normalization::of_points(&turned)?,
        })
    }
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        self.norm.apply((yaw_matrix(self.yaw) * Vec3::from(p)).into())
    }
    pub fn invert(&self, p: [f32; 3]) -> [f32; 3] {
        (yaw_matrix(self.yaw).transpose() * Vec3::from(self.norm.invert(p))).into()
    }
}

/// The rotation by `yaw` radians about +Y (right-handed: +Z turns towards +X).
pub fn yaw_matrix(yaw: f32) -> Mat3 {
    Mat3::from_rotation_y(yaw)
}

/// The target's frame: turned by `yaw` (radians) when given, else by the best yaw found against
/// `source` (points already in the source's normalized frame). `vertices` fix the bounding box
/// (so the normalization is the mesh's, not the samples'); `samples` are scored.
pub fn align_target(
    source: &[[f32; 3]],
    vertices: &[[f32; 3]],
    samples: &[[f32; 3]],
    yaw: Option<f32>,
) -> Result<Frame, Error> {
    if let Some(y) = yaw {
        if !y.is_finite() {
            return Err(Error::usage(format!(
                "--target-yaw {}: expected a number of degrees",
                y.to_degrees()
            )));
        }
        return Frame::of_points(vertices, y);
    }
    if source.is_empty() || samples.is_empty() {
        return Err(Error::input("yaw alignment needs points on both shapes"));
    }
    let score = |yaw: f32| -> Result<(f32, Frame), Error> {
        let frame = Frame::of_points(vertices, yaw)?;
        let turned: Vec<[f32; 3]> = samples.iter().map(|p| frame.apply(*p)).collect();
        Ok((chamfer_l1(source, &turned), frame))
    };
    let step = std::f32::consts::TAU / YAW_CANDIDATES as f32;
    let mut scored = Vec::with_capacity(YAW_CANDIDATES as usize);
    for i in 0..YAW_CANDIDATES {
        scored.push(score(i as f32 * step)?);
    }
    // The model as given (yaw 0) wins unless another candidate is clearly better: assets
    // mostly share glTF's axes, and a shape stretched part by part (what the geometric style
    // is) can score a few percent lower under a turn it does not have. Among the others the
    // first of equal scores wins, so ties (a shape symmetric under a half turn) keep the
    // smaller yaw and the result does not depend on float noise.
    let lowest = scored.iter().map(|s| s.0).fold(f32::INFINITY, f32::min);
    let best = if scored[0].0 <= YAW_MARGIN * lowest {
        Some(scored[0])
    } else {
        scored.iter().copied().find(|s| s.0 == lowest)
    };
    let (mut best_score, mut best_frame) = best.ok_or_else(|| Error::input("no yaw candidate scored"))?;
    // Golden-section search within half a candidate step either side; keeps the coarse winner
    // when the refinement finds nothing better (the score need not be unimodal there).
    let g = 0.5 * (5f32.sqrt() - 1.0);
    let centre = best_frame.yaw;
    let (mut lo, mut hi) = (centre - 0.5 * step, centre + 0.5 * step);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (score(x1)?, score(x2)?);
    for _ in 0..REFINE_STEPS {
        if f1.0 <= f2.0 {
            hi = x2;
            (x2, f2) = (x1, f1);
            x1 = hi - g * (hi - lo);
            f1 = score(x1)?;
        } else {
            lo = x1;
            (x1, f1) = (x2, f2);
            x2 = lo + g * (hi - lo);
            f2 = score(x2)?;
        }
    }
    // A refined yaw must beat the candidate by the same margin: below that the difference is
    // sampling noise or the shapes' own difference, and a round yaw (a model already facing
    // the source's way) is the better guess.
    let coarse = best_score;
    for f in [f1, f2] {
        if f.0 < best_score && f.0 * YAW_MARGIN < coarse {
            (best_score, best_frame) = f;
        }
    }
    Ok(best_frame)
}

/// The symmetry plane of `points` (in the normalized frame): a vertical plane through the
/// centroid, the normal the best of 8 directions 22.5 degrees apart by mirror Chamfer, refined
/// by golden-section search. Returns the plane and its mirror Chamfer (0 for a perfectly
/// symmetric cloud; compare to the cloud's spacing to judge it).
pub fn detect_symmetry_plane(points: &[[f32; 3]]) -> Result<(Plane, f32), Error> {
    if points.is_empty() {
        return Err(Error::input("symmetry detection needs points"));
    }
    let c = points.iter().map(|p| Vec3::from(*p)).sum::<Vec3>() / points.len() as f32;
    let plane_at = |angle: f32| {
        let n = Vec3::new(angle.cos(), 0.0, angle.sin());
        Plane {
            normal: n.into(),
            offset: n.dot(c),
        }
    };
    let score = |angle: f32| -> (f32, Plane) {
        let plane = plane_at(angle);
        let n = Vec3::from(plane.normal);
        let mirrored: Vec<[f32; 3]> = points
            .iter()
            .map(|p| {
                let p = Vec3::from(*p);
                (p - 2.0 * (n.dot(p) - plane.offset) * n).into()
            })
            .collect();
        (chamfer_l1(points, &mirrored), plane)
    };
    // Normals over half a turn (a plane's normal and its negation are the same plane).
    let step = std::f32::consts::PI / 8.0;
    let mut best = (f32::INFINITY, 0.0f32);
    for i in 0..8 {
        let (s, _) = score(i as f32 * step);
        if s < best.0 {
            best = (s, i as f32 * step);
        }
    }
    let g = 0.5 * (5f32.sqrt() - 1.0);
    let (mut lo, mut hi) = (best.1 - 0.5 * step, best.1 + 0.5 * step);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (score(x1).0, score(x2).0);
    for _ in 0..REFINE_STEPS {
        if f1 <= f2 {
            hi = x2;
            (x2, f2) = (x1, f1);
            x1 = hi - g * (hi - lo);
            f1 = score(x1).0;
        } else {
            lo = x1;
            (x1, f1) = (x2, f2);
            x2 = lo + g * (hi - lo);
            f2 = score(x2).0;
        }
    }
    for (f, x) in [(f1, x1), (f2, x2)] {
        if f < best.0 {
            best = (f, x);
        }
    }
    Ok((plane_at(best.1), best.0))
}
