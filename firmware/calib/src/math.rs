//! Small f64 geometry: rigid registration (Horn's quaternion method), ray triangulation,
//! rotation vectors.

use glam::{DMat3, DQuat, DVec3};

/// Eigen-decomposition of a symmetric 4x4 matrix by Jacobi rotations: (values, vectors as
/// columns).
fn jacobi4(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _ in 0..64 {
        let mut off = 0.0;
        for (i, row) in a.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                if i != j {
                    off += x * x;
                }
            }
        }
        if off < 1e-22 {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (row_p, row_q) = (a[p], a[q]);
                for k in 0..4 {
                    a[p][k] = c * row_p[k] - s * row_q[k];
                    a[q][k] = s * row_p[k] + c * row_q[k];
                }
                for row in v.iter_mut() {
                    let vp = row[p];
                    let vq = row[q];
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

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
    let (sxx, sxy, sxz) = (s[0][0], s[0][1], s[0][2]);
    let (syx, syy, syz) = (s[1][0], s[1][1], s[1][2]);
    let (szx, szy, szz) = (s[2][0], s[2][1], s[2][2]);
    let m = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (values, vectors) = jacobi4(m);
    let k = (0..4).max_by(|x, y| values[*x].total_cmp(&values[*y]))?;
    let q =
        DQuat::from_xyzw(vectors[1][k], vectors[2][k], vectors[3][k], vectors[0][k]).normalize();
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
