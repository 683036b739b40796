//! Small f64 geometry: rigid registration (Horn's quaternion method), ray triangulation,
//! rotation vectors.

use glam::{DMat3, DQuat, DVec3};

/// The rigid transform (rotation, translation) minimizing sum |R a + t - b|^2.
pub fn kabsch(a: &[DVec3], b: &[DVec3]) -> Option<(DQuat, DVec3)> {
    if a.len() != b.len() || a.len() < 3 {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().copied().sum::<DVec3>() / n;
    let cb = b.iter().copied().sum::<DVec3>() / n;
    let mut s = [[0.0f64; 3]; 3];
    for (p, q) in a.iter().zip(b) {
        let (p, q) = (*p - ca, *q - cb);
        let (pa, qa) = (p.to_array(), q.to_array());
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += pa[i] * qa[j];
            }
        }
    }
    let [w, x, y, z] = democap_core::math::horn_rotation(s);
    let q = DQuat::from_xyzw(x, y, z, w).normalize();
    if !q.is_finite() {
        return None;
    }
    Some((q, cb - q * ca))
}

/// The point nearest (least squares) to rays (origin, unit direction).
pub fn triangulate(rays: &[(DVec3, DVec3)]) -> Option<DVec3> {
    if rays.len() < 2 {
        return None;
    }
    let mut a = DMat3::ZERO;
    let mut b = DVec3::ZERO;
    for (o, d) in rays {
        let p = DMat3::IDENTITY - DMat3::from_cols(*d * d.x, *d * d.y, *d * d.z);
        a += p;
        b += p * *o;
    }
    if a.determinant().abs() < 1e-9 {
        return None;
    }
    Some(a.inverse() * b)
}

/// Angle of a rotation, degrees.
pub fn rotation_angle_deg(q: DQuat) -> f64 {
    let w = q.normalize().w.abs().min(1.0);
    (2.0 * w.acos()).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kabsch_recovers_a_known_transform() {
        let r = DQuat::from_euler(glam::EulerRot::YXZ, 0.7, -0.3, 0.2);
        let t = DVec3::new(100.0, -2000.0, 35.0);
        let a: Vec<DVec3> = (0..10)
            .map(|i| {
                DVec3::new(
                    i as f64 * 37.0,
                    (i * i) as f64 * 3.0,
                    (i % 3) as f64 * 100.0,
                )
            })
            .collect();
        let b: Vec<DVec3> = a.iter().map(|p| r * *p + t).collect();
        let (q, tt) = kabsch(&a, &b).unwrap();
        assert!(rotation_angle_deg(q * r.inverse()) < 1e-6);
        assert!((tt - t).length() < 1e-6);
        assert!(kabsch(&a[..2], &b[..2]).is_none());
    }

    #[test]
    fn rays_meet_at_the_point() {
        let x = DVec3::new(10.0, 20.0, 30.0);
        let o1 = DVec3::new(1000.0, 0.0, 0.0);
        let o2 = DVec3::new(0.0, 1000.0, -500.0);
        let p = triangulate(&[(o1, (x - o1).normalize()), (o2, (x - o2).normalize())]).unwrap();
        assert!((p - x).length() < 1e-6);
        assert!(triangulate(&[(o1, DVec3::X)]).is_none());
    }
}
