//! Ray casting against the body's capsules and spheres, in the camera frame (ray origin at
//! the camera centre).

use glam::Vec3;

/// Distance along the unit ray `dir` from the origin to the nearest hit with the sphere,
/// if any in front of the origin.
#[inline]
pub fn ray_sphere(dir: Vec3, centre: Vec3, radius: f32) -> Option<f32> {
    let b = -dir.dot(centre);
    let c = centre.length_squared() - radius * radius;
    let h = b * b - c;
    if h < 0.0 {
        return None;
    }
    let t = -b - h.sqrt();
    (t > 0.0).then_some(t)
}

/// Distance along the unit ray `dir` from the origin to the nearest hit with the capsule
/// a-b of `radius`, if any in front of the origin.
#[inline]
pub fn ray_capsule(dir: Vec3, a: Vec3, b: Vec3, radius: f32) -> Option<f32> {
    let ba = b - a;
    let oa = -a;
    let baba = ba.dot(ba);
    let bard = ba.dot(dir);
    let baoa = ba.dot(oa);
    let rdoa = dir.dot(oa);
    let oaoa = oa.dot(oa);
    let mut best: Option<f32> = None;
    let qa = baba - bard * bard;
    if qa > 1e-6 * baba.max(1.0) {
        let qb = baba * rdoa - baoa * bard;
        let qc = baba * oaoa - baoa * baoa - radius * radius * baba;
        let h = qb * qb - qa * qc;
        if h >= 0.0 {
            let t = (-qb - h.sqrt()) / qa;
            let y = baoa + t * bard;
            if t > 0.0 && y > 0.0 && y < baba {
                best = Some(t);
            }
        }
    }
    for c in [a, b] {
        if let Some(t) = ray_sphere(dir, c, radius)
            && best.is_none_or(|b| t < b)
        {
            best = Some(t);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hits_body_and_caps() {
        // A horizontal capsule 1 m ahead, radius 100.
        let a = Vec3::new(-500.0, 0.0, 1000.0);
        let b = Vec3::new(500.0, 0.0, 1000.0);
        let t = ray_capsule(Vec3::Z, a, b, 100.0).unwrap();
        assert!((t - 900.0).abs() < 1e-2);
        // Along the axis direction: hits the end cap.
        let a2 = Vec3::new(0.0, 0.0, 1000.0);
        let b2 = Vec3::new(0.0, 0.0, 2000.0);
        let t = ray_capsule(Vec3::Z, a2, b2, 50.0).unwrap();
        assert!((t - 950.0).abs() < 1e-2);
        // Miss.
        assert!(ray_capsule(Vec3::X, a2, b2, 50.0).is_none());
        // Behind the origin.
        assert!(ray_capsule(-Vec3::Z, a, b, 100.0).is_none());
    }
}
