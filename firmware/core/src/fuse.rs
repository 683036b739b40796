//! Fusion of the cameras' observations into the raw cloud M_r (paper Sect. 3.3): points from
//! different cameras closer than the merge radius are one point; the cameras that saw each
//! point are kept as a bit mask.

use glam::Vec3;
use heapless::Vec as HVec;

use crate::detect::Observation;

/// Points the raw cloud holds; more are counted as overflow.
pub const MAX_CLOUD_POINTS: usize = 256;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusionConfig {
    /// Observations of different cameras closer than this are merged (paper: 10 mm).
    pub merge_radius_mm: f32,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            merge_radius_mm: 10.0,
        }
    }
}

/// One point of the raw cloud.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudPoint {
    /// Mean of the merged observations.
    pub position_world_mm: Vec3,
    /// Bit `c` set when camera `c` (0..8) saw this point.
    pub camera_mask: u8,
    /// How many observations were merged into it.
    pub observation_count: u8,
}

/// The raw cloud of one frame set, with a count of points that did not fit.
#[derive(Debug, Default)]
pub struct RawCloud {
    points: HVec<CloudPoint, MAX_CLOUD_POINTS>,
    overflowed: u32,
}

impl RawCloud {
    pub const fn new() -> Self {
        Self {
            points: HVec::new(),
            overflowed: 0,
        }
    }

    pub fn clear(&mut self) {
        self.points.clear();
        self.overflowed = 0;
    }

    pub fn points(&self) -> &[CloudPoint] {
        &self.points
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Points dropped because the cloud was full.
    pub fn overflowed(&self) -> u32 {
        self.overflowed
    }

    /// Adds a point directly (tests, replay of recorded clouds); counts overflow.
    pub fn push(&mut self, p: CloudPoint) -> bool {
        if self.points.push(p).is_ok() {
            true
        } else {
            self.overflowed = self.overflowed.saturating_add(1);
            false
        }
    }
}

/// What fusion did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FuseStats {
    pub merged: u32,
    pub points: u32,
    /// Observations with a non-finite position or a camera id >= 8, skipped.
    pub rejected: u32,
    pub overflowed: u32,
}

/// Replaces `out` with the fusion of `observations`.
///
/// Each observation joins the nearest existing point within the merge radius that no
/// observation of its own camera has joined yet (one camera never sees one marker twice);
/// otherwise it starts a new point. The merged position is the running mean.
pub fn fuse_observations(
    observations: &[Observation],
    config: &FusionConfig,
    out: &mut RawCloud,
) -> FuseStats {
    out.clear();
    let mut stats = FuseStats::default();
    let r2 = config.merge_radius_mm * config.merge_radius_mm;
    for o in observations {
        if o.camera_id >= 8 || !o.position_world_mm.is_finite() {
            stats.rejected += 1;
            continue;
        }
        let bit = 1u8 << o.camera_id;
        let mut best: Option<(usize, f32)> = None;
        for (i, p) in out.points.iter().enumerate() {
            if p.camera_mask & bit != 0 {
                continue;
            }
            let d2 = p.position_world_mm.distance_squared(o.position_world_mm);
            if d2 < r2 && best.is_none_or(|(_, b)| d2 < b) {
                best = Some((i, d2));
            }
        }
        match best {
            Some((i, _)) => {
                let p = &mut out.points[i];
                let n = p.observation_count as f32;
                p.position_world_mm = (p.position_world_mm * n + o.position_world_mm) / (n + 1.0);
                p.camera_mask |= bit;
                p.observation_count = p.observation_count.saturating_add(1);
                stats.merged += 1;
            }
            None => {
                let added = out.push(CloudPoint {
                    position_world_mm: o.position_world_mm,
                    camera_mask: bit,
                    observation_count: 1,
                });
                if !added {
                    stats.overflowed += 1;
                }
            }
        }
    }
    stats.points = out.len() as u32;
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec2;

    fn obs(camera_id: u8, p: Vec3) -> Observation {
        Observation {
            camera_id,
            position_world_mm: p,
            centroid_px: Vec2::ZERO,
            depth_mm: 1000.0,
            area_px: 10,
            peak_intensity: 255,
        }
    }

    #[test]
    fn merges_across_cameras_only() {
        let o = [
            obs(0, Vec3::new(0.0, 0.0, 0.0)),
            obs(1, Vec3::new(6.0, 0.0, 0.0)),
            obs(0, Vec3::new(3.0, 0.0, 0.0)), // same camera as the first: a second marker
            obs(2, Vec3::new(100.0, 0.0, 0.0)),
            obs(3, Vec3::new(f32::NAN, 0.0, 0.0)),
        ];
        let mut cloud = RawCloud::new();
        let s = fuse_observations(&o, &FusionConfig::default(), &mut cloud);
        assert_eq!(s.rejected, 1);
        assert_eq!(cloud.len(), 3);
        let p = cloud.points()[0];
        assert_eq!(p.camera_mask, 0b11);
        assert_eq!(p.observation_count, 2);
        assert!((p.position_world_mm.x - 3.0).abs() < 1e-6);
        // The third observation (camera 0, x=3) could not join point 0 (camera 0 is in it).
        assert_eq!(cloud.points()[1].camera_mask, 0b1);
        assert_eq!(cloud.points()[2].camera_mask, 0b100);
    }

    #[test]
    fn joins_the_nearest_candidate() {
        let o = [
            obs(0, Vec3::new(0.0, 0.0, 0.0)),
            obs(1, Vec3::new(12.0, 0.0, 0.0)),
            obs(2, Vec3::new(8.0, 0.0, 0.0)),
        ];
        let mut cloud = RawCloud::new();
        fuse_observations(&o, &FusionConfig::default(), &mut cloud);
        assert_eq!(cloud.len(), 2);
        assert_eq!(cloud.points()[1].camera_mask, 0b110);
    }

    #[test]
    fn overflow_is_counted() {
        let mut o = std::vec::Vec::new();
        for i in 0..(MAX_CLOUD_POINTS + 5) {
            o.push(obs(0, Vec3::new(i as f32 * 100.0, 0.0, 0.0)));
        }
        let mut cloud = RawCloud::new();
        let s = fuse_observations(&o, &FusionConfig::default(), &mut cloud);
        assert_eq!(cloud.len(), MAX_CLOUD_POINTS);
        assert_eq!(s.overflowed, 5);
        assert_eq!(cloud.overflowed(), 5);
    }
}
