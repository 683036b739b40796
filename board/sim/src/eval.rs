//! Scoring a raw cloud against the simulator's truth: which markers were recovered, how
//! far off, and how many points are duplicates or ghosts. Fixed-size, no allocation, so the
//! live status line can use it on the simulated rig.

use democap_core::body::MARKER_COUNT;
use democap_core::fuse::CloudPoint;
use glam::Vec3;

/// The result of matching one cloud to the true markers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudMatch {
    /// Markers drawn by at least one camera.
    pub observable: u32,
    /// Observable markers with a cloud point within the gate.
    pub recovered: u32,
    /// Error of the point matched to each marker, mm.
    pub error_mm: [Option<f32>; MARKER_COUNT],
    /// Points within the gate of a marker that already has a nearer point.
    pub duplicates: u32,
    /// Points farther than the gate from every marker.
    pub ghosts: u32,
    pub cloud_points: u32,
}

impl CloudMatch {
    /// recovered / observable (1 when nothing was observable).
    pub fn recall(&self) -> f32 {
        if self.observable == 0 {
            1.0
        } else {
            self.recovered as f32 / self.observable as f32
        }
    }
}

/// Each cloud point goes to its nearest true marker within `gate_mm`; a marker keeps the
/// nearest of the points that chose it, the others are duplicates.
pub fn match_cloud(
    truth_mm: &[Vec3; MARKER_COUNT],
    observable: &[bool; MARKER_COUNT],
    cloud: &[CloudPoint],
    gate_mm: f32,
) -> CloudMatch {
    let mut best = [f32::INFINITY; MARKER_COUNT];
    let mut claims = [0u32; MARKER_COUNT];
    let mut ghosts = 0u32;
    for p in cloud {
        let mut nearest: Option<(usize, f32)> = None;
        for (i, t) in truth_mm.iter().enumerate() {
            let d = t.distance(p.position_world_mm);
            if d <= gate_mm && nearest.is_none_or(|(_, b)| d < b) {
                nearest = Some((i, d));
            }
        }
        match nearest {
            Some((i, d)) => {
                claims[i] += 1;
                best[i] = best[i].min(d);
            }
            None => ghosts += 1,
        }
    }
    let mut error_mm = [None; MARKER_COUNT];
    let mut recovered = 0;
    let mut duplicates = 0;
    for i in 0..MARKER_COUNT {
        if claims[i] > 0 {
            error_mm[i] = Some(best[i]);
            duplicates += claims[i] - 1;
            if observable[i] {
                recovered += 1;
            }
        }
    }
    CloudMatch {
        observable: observable.iter().filter(|o| **o).count() as u32,
        recovered,
        error_mm,
        duplicates,
        ghosts,
        cloud_points: cloud.len() as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_recovered_duplicates_and_ghosts() {
        let mut truth = [Vec3::ZERO; MARKER_COUNT];
        for (i, t) in truth.iter_mut().enumerate() {
            *t = Vec3::new(i as f32 * 200.0, 0.0, 0.0);
        }
        let mut observable = [false; MARKER_COUNT];
        observable[0] = true;
        observable[1] = true;
        observable[2] = true;
        let pt = |x: f32| CloudPoint {
            position_world_mm: Vec3::new(x, 0.0, 0.0),
            camera_mask: 1,
            observation_count: 1,
        };
        let cloud = [pt(3.0), pt(-20.0), pt(205.0), pt(100.0)];
        let m = match_cloud(&truth, &observable, &cloud, 50.0);
        assert_eq!(m.observable, 3);
        assert_eq!(m.recovered, 2);
        assert_eq!(m.duplicates, 1);
        assert_eq!(m.ghosts, 1);
        assert_eq!(m.error_mm[0], Some(3.0));
        assert_eq!(m.error_mm[1], Some(5.0));
        assert!((m.recall() - 2.0 / 3.0).abs() < 1e-6);
    }
}
