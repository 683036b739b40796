//! Reference baselines scored through the same evaluation:
//! - **mean pose**: the training split's mean pose in the body frame, placed at the raw
//!   cloud's centroid facing +Z; it knows nothing of the frame, so it proves the metrics
//!   respond;
//! - **nearest raw point** (a cheating oracle that reads the true markers): each true marker
//!   predicted by its nearest raw point; it shows how much error the simulated capture itself
//!   leaves. Markers only.

use democap_core::body::{JOINT_COUNT, MARKER_COUNT, joint};
use glam::Vec3;

use crate::eval::{DatasetTruth, Predictions};

/// The mean pose of a split, hips-relative with the hips on the floor origin, in a frame
/// facing +Z (each sample turned about Y by its own facing first).
#[derive(Clone, Debug)]
pub struct MeanPose {
    pub joints: [Vec3; JOINT_COUNT],
    pub markers: [Vec3; MARKER_COUNT],
}

fn facing_yaw(j: &[Vec3; JOINT_COUNT]) -> f32 {
    let lateral = j[joint::LEFT_UP_LEG] - j[joint::RIGHT_UP_LEG];
    let forward = Vec3::new(lateral.x, 0.0, lateral.z).cross(Vec3::Y);
    // Yaw that turns +Z onto `forward`.
    forward.x.atan2(forward.z)
}

impl MeanPose {
    pub fn fit(train: &DatasetTruth) -> Result<Self, String> {
        if train.is_empty() {
            return Err("the training split is empty".into());
        }
        let mut joints = [Vec3::ZERO; JOINT_COUNT];
        let mut markers = [Vec3::ZERO; MARKER_COUNT];
        let mut marker_n = [0u32; MARKER_COUNT];
        for (j, m) in train.joints.iter().zip(&train.markers) {
            let hips = Vec3::new(j[joint::HIPS].x, 0.0, j[joint::HIPS].z);
            let undo = glam::Quat::from_rotation_y(-facing_yaw(j));
            for (acc, p) in joints.iter_mut().zip(j) {
                *acc += undo * (*p - hips);
            }
            for ((acc, n), p) in markers.iter_mut().zip(marker_n.iter_mut()).zip(m) {
                if p.is_finite() {
                    *acc += undo * (*p - hips);
                    *n += 1;
                }
            }
        }
        let n = train.len() as f32;
        Ok(Self {
            joints: joints.map(|p| p / n),
            markers: std::array::from_fn(|k| markers[k] / marker_n[k].max(1) as f32),
        })
    }

    /// Predictions: the mean pose moved so its markers' centroid sits over the cloud's.
    pub fn predict(&self, split: &DatasetTruth) -> Predictions {
        let mean_centroid = self.markers.iter().copied().sum::<Vec3>() / MARKER_COUNT as f32;
        let mut pj = Vec::with_capacity(split.len());
        let mut pm = Vec::with_capacity(split.len());
        for cloud in &split.clouds {
            if cloud.is_empty() {
                pj.push([Vec3::NAN; JOINT_COUNT]);
                pm.push([Vec3::NAN; MARKER_COUNT]);
                continue;
            }
            let c = cloud.iter().copied().sum::<Vec3>() / cloud.len() as f32;
            let shift = Vec3::new(c.x - mean_centroid.x, 0.0, c.z - mean_centroid.z);
            pj.push(self.joints.map(|p| p + shift));
            pm.push(self.markers.map(|p| p + shift));
        }
        Predictions {
            markers: Some(pm),
            joints: Some(pj),
            ..Predictions::default()
        }
    }
}

/// The oracle: each true marker's nearest raw point (NaN where the cloud is empty).
pub fn nearest_raw_point(split: &DatasetTruth) -> Predictions {
    let markers = split
        .markers
        .iter()
        .zip(&split.clouds)
        .map(|(truth, cloud)| {
            truth.map(|t| {
                cloud
                    .iter()
                    .copied()
                    .min_by(|a, b| a.distance_squared(t).total_cmp(&b.distance_squared(t)))
                    .unwrap_or(Vec3::NAN)
            })
        })
        .collect();
    Predictions {
        markers: Some(markers),
        joints: None,
        ..Predictions::default()
    }
}
