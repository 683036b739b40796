//! The calibration objects (a config file, TOML): a wand of three markers in a line at two
//! unequal spacings, and an L-frame of three markers laid on the floor that fixes the origin,
//! the axes and the floor plane. Finding the wand among one camera's detections.

use glam::{DVec2, DVec3};
use serde::Deserialize;

use crate::CalibError;

/// The shipped objects.
pub const DEFAULT_OBJECTS_TOML: &str = include_str!("../objects.toml");

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WandConfig {
    /// Distance from end marker A to the middle marker, mm.
    pub a_to_middle_mm: f64,
    /// Distance from the middle marker to end marker B, mm.
    pub middle_to_b_mm: f64,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LFrameConfig {
    /// Corner marker to the marker on the +X arm, mm.
    pub x_arm_mm: f64,
    /// Corner marker to the marker on the +Z arm, mm.
    pub z_arm_mm: f64,
    /// Marker radius: the floor is this far below the marker centres.
    pub marker_radius_mm: f64,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Objects {
    pub wand: WandConfig,
    pub lframe: LFrameConfig,
}

/// Spacings closer than this share of the wand's length cannot tell its ends apart.
pub const MIN_SPACING_DIFFERENCE: f64 = 0.2;

impl Objects {
    pub fn from_toml(text: &str) -> Result<Self, CalibError> {
        let o: Objects = toml::from_str(text).map_err(|e| CalibError::Config(e.to_string()))?;
        o.validate()?;
        Ok(o)
    }

    pub fn validate(&self) -> Result<(), CalibError> {
        let w = self.wand;
        if !(w.a_to_middle_mm > 20.0 && w.middle_to_b_mm > 20.0) {
            return Err(CalibError::Config(
                "wand spacings must be above 20 mm".into(),
            ));
        }
        let length = w.a_to_middle_mm + w.middle_to_b_mm;
        if (w.a_to_middle_mm - w.middle_to_b_mm).abs() < MIN_SPACING_DIFFERENCE * length {
            return Err(CalibError::Config(format!(
                "wand spacings {} and {} mm are too close to tell the wand's ends apart: make \
                 them differ by at least {:.0}% of its length (e.g. 150 and 350 mm)",
                w.a_to_middle_mm,
                w.middle_to_b_mm,
                MIN_SPACING_DIFFERENCE * 100.0
            )));
        }
        let l = self.lframe;
        if !(l.x_arm_mm > 100.0 && l.z_arm_mm > 100.0) || (l.x_arm_mm - l.z_arm_mm).abs() < 100.0 {
            return Err(CalibError::Config(
                "lframe arms must be over 100 mm and differ by at least 100 mm (to tell X from Z)"
                    .into(),
            ));
        }
        if !(0.0..50.0).contains(&l.marker_radius_mm) {
            return Err(CalibError::Config(
                "lframe.marker_radius_mm must be in [0, 50)".into(),
            ));
        }
        Ok(())
    }

    pub fn wand_length_mm(&self) -> f64 {
        self.wand.a_to_middle_mm + self.wand.middle_to_b_mm
    }
}

/// One detection of one camera, in its own frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub pixel: DVec2,
    pub point_camera_mm: DVec3,
}

/// The wand as one camera saw it: markers A, middle, B.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WandView {
    pub markers: [Detection; 3],
}

/// A camera's detections (core observations: centroid and depth) in its own frame.
pub fn detections(
    observations: &[democap_core::detect::Observation],
    camera_id: u8,
    intrinsics: &democap_core::frame::Intrinsics,
) -> Vec<Detection> {
    observations
        .iter()
        .filter(|o| o.camera_id == camera_id)
        .map(|o| Detection {
            pixel: o.centroid_px.as_dvec2(),
            point_camera_mm: intrinsics.deproject(o.centroid_px, o.depth_mm).as_dvec3(),
        })
        .collect()
}

/// What wand search found in one camera's detections.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WandSearch {
    None,
    Found(WandView),
    /// Two disjoint wand-like triples: refuse the frame.
    Several,
}

/// Finds the wand: three detections collinear in the image (the middle within 2.5 px of the
/// line, which projection preserves), whose image spacing ratio matches the wand's (the
/// ends' spacings differ, which tells A from B), and whose 3D length (noisy depth) is within
/// 35% + 60 mm of the wand's. Ghosts and missing markers just leave no candidate.
pub fn find_wand(detections: &[Detection], wand: &WandConfig) -> WandSearch {
    let length = wand.a_to_middle_mm + wand.middle_to_b_mm;
    let ratio_a = wand.a_to_middle_mm / length;
    let ratio_tolerance = 0.3 * (ratio_a - 0.5).abs();
    let mut best: Option<(f64, [usize; 3])> = None;
    let mut candidates: Vec<[usize; 3]> = Vec::new();
    let n = detections.len().min(24);
    for i in 0..n {
        for j in i + 1..n {
            let (ui, uj) = (detections[i].pixel, detections[j].pixel);
            let span = uj - ui;
            let span_len = span.length();
            if span_len < 8.0 {
                continue;
            }
            for m in 0..n {
                if m == i || m == j {
                    continue;
                }
                let um = detections[m].pixel;
                let t = (um - ui).dot(span) / (span_len * span_len);
                if !(0.05..0.95).contains(&t) {
                    continue;
                }
                let off_line = (um - (ui + span * t)).length();
                if off_line > 2.5 {
                    continue;
                }
                // Which end is A: the one the middle marker is nearer to by the wand's ratio.
                let (a, b, ratio_err) = if (t - ratio_a).abs() < (t - (1.0 - ratio_a)).abs() {
                    (i, j, (t - ratio_a).abs())
                } else {
                    (j, i, (t - (1.0 - ratio_a)).abs())
                };
                if ratio_err > ratio_tolerance {
                    continue;
                }
                let l3 = detections[a]
                    .point_camera_mm
                    .distance(detections[b].point_camera_mm);
                if (l3 - length).abs() > 0.35 * length + 60.0 {
                    continue;
                }
                let score =
                    ratio_err / ratio_tolerance + off_line / 2.5 + (l3 - length).abs() / length;
                candidates.push([a, m, b]);
                if best.is_none_or(|(s, _)| score < s) {
                    best = Some((score, [a, m, b]));
                }
            }
        }
    }
    let Some((_, idx)) = best else {
        return WandSearch::None;
    };
    let disjoint = candidates
        .iter()
        .any(|c| c.iter().all(|k| !idx.contains(k)));
    if disjoint {
        return WandSearch::Several;
    }
    WandSearch::Found(WandView {
        markers: idx.map(|k| detections[k]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam_det(p: DVec3) -> Detection {
        Detection {
            pixel: DVec2::new(p.x / p.z * 640.0 + 424.0, p.y / p.z * 640.0 + 240.0),
            point_camera_mm: p,
        }
    }

    fn wand_at(c: DVec3, dir: DVec3, w: &WandConfig) -> [Detection; 3] {
        let d = dir.normalize();
        [
            cam_det(c),
            cam_det(c + d * w.a_to_middle_mm),
            cam_det(c + d * (w.a_to_middle_mm + w.middle_to_b_mm)),
        ]
    }

    #[test]
    fn finds_the_wand_among_ghosts_and_orders_it() {
        let o = Objects::from_toml(DEFAULT_OBJECTS_TOML).unwrap();
        let w = wand_at(
            DVec3::new(-100.0, 50.0, 2000.0),
            DVec3::new(1.0, 0.3, 0.2),
            &o.wand,
        );
        let ghosts = [
            cam_det(DVec3::new(300.0, -200.0, 2500.0)),
            cam_det(DVec3::new(-400.0, 100.0, 1800.0)),
        ];
        // Shuffled, B first.
        let dets = [ghosts[0], w[2], w[1], ghosts[1], w[0]];
        let WandSearch::Found(v) = find_wand(&dets, &o.wand) else {
            panic!("wand not found")
        };
        assert_eq!(v.markers, w);
        // Missing the middle marker: nothing.
        assert_eq!(
            find_wand(&[w[0], w[2], ghosts[0]], &o.wand),
            WandSearch::None
        );
        // Two wands: refused.
        let w2 = wand_at(
            DVec3::new(-300.0, -300.0, 2600.0),
            DVec3::new(0.2, 1.0, 0.0),
            &o.wand,
        );
        let both = [w[0], w[1], w[2], w2[0], w2[1], w2[2]];
        assert_eq!(find_wand(&both, &o.wand), WandSearch::Several);
    }

    #[test]
    fn ambiguous_or_bad_objects_are_refused_with_the_reason() {
        let equal =
            DEFAULT_OBJECTS_TOML.replace("a_to_middle_mm = 150.0", "a_to_middle_mm = 340.0");
        let e = Objects::from_toml(&equal).unwrap_err().to_string();
        assert!(e.contains("tell the wand's ends apart"), "{e}");
        let typo = DEFAULT_OBJECTS_TOML.replace("x_arm_mm", "x_arm");
        assert!(
            Objects::from_toml(&typo)
                .unwrap_err()
                .to_string()
                .contains("x_arm")
        );
    }
}
