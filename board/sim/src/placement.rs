//! Where each of the 53 markers sits on the skeleton: a parent joint and an offset in that
//! joint's bone frame, scaled by the parent bone's length. Fitted by least squares on the
//! real SFU take (Vicon markers plus the skeleton of the same take) by
//! `cargo run -p democap-tools --bin democap-fit-placement`, which writes
//! `placement_table.rs`; applied to any skeleton of the 19 DeMoCap joints.
//!
//! Bone frames are built from joint positions only, so they transfer between skeletons
//! whose joints have different local axes (Bandai's bones run along local X, SFU's along Y):
//! x along the bone (joint -> its child), z the body's lateral axis (or its forward axis
//! where the bone is nearly lateral) made orthogonal to x, y = z x x. Limb twist is not
//! observable from positions and so not modelled; that is part of the fit residual.

use democap_core::body::{JOINT_COUNT, MARKER_COUNT, joint};
use glam::{Mat3, Vec3};

/// One marker's placement: parent joint, offset in the parent's bone frame divided by the
/// parent bone's length, and its outward direction in that frame (from the nearest point of
/// the bone to the marker: the marker's normal, for visibility).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub parent: usize,
    pub offset_per_bone_length: [f32; 3],
    pub normal_local: [f32; 3],
}

/// A point of the skeleton a frame is built on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Point {
    Joint(usize),
    /// Midpoint of the two hip joints (UpLeg): the pelvis centre.
    HipCentre,
    /// Midpoint of the two shoulder joints (Arm): the upper-torso centre.
    ShoulderCentre,
}

/// Per joint: the frame's origin, and the bone (from, to) that gives its axis. The torso
/// uses the hip and shoulder centres rather than the skeleton's Hips/Spine/Neck joints:
/// skeletons place those differently (Bandai's Neck is 4 cm above its shoulders, SFU's 4 cm
/// below; SFU's Spine sits on its Hips), while the hip and shoulder joint centres are the
/// same anatomical points in every skeleton.
const FRAME: [(Point, Point, Point); JOINT_COUNT] = {
    use Point::{HipCentre as HC, Joint as J, ShoulderCentre as SC};
    [
        (HC, HC, SC),                         // Hips: pelvis
        (HC, HC, SC),                         // Spine1 (not a parent)
        (SC, HC, SC),                         // Spine2 (not a parent)
        (SC, HC, SC),                         // Neck: upper torso
        (J(joint::HEAD), SC, J(joint::HEAD)), // Head
        (J(5), J(5), J(6)),                   // RightArm
        (J(6), J(6), J(7)),                   // RightForeArm
        (J(7), J(6), J(7)),                   // RightHand
        (J(8), J(8), J(9)),                   // LeftArm
        (J(9), J(9), J(10)),                  // LeftForeArm
        (J(10), J(9), J(10)),                 // LeftHand
        (J(11), J(11), J(12)),                // RightUpLeg
        (J(12), J(12), J(13)),                // RightLeg
        (J(13), J(13), J(14)),                // RightFoot
        (J(14), J(13), J(14)),                // RightToeBase
        (J(15), J(15), J(16)),                // LeftUpLeg
        (J(16), J(16), J(17)),                // LeftLeg
        (J(17), J(17), J(18)),                // LeftFoot
        (J(18), J(17), J(18)),                // LeftToeBase
    ]
};

/// Joints a marker may be fixed to (Spine1/Spine2 are skeleton-specific; see [`FRAME`]).
pub const PARENT_CANDIDATES: [usize; 17] = [
    joint::HIPS,
    joint::NECK,
    joint::HEAD,
    joint::RIGHT_ARM,
    joint::RIGHT_FORE_ARM,
    joint::RIGHT_HAND,
    joint::LEFT_ARM,
    joint::LEFT_FORE_ARM,
    joint::LEFT_HAND,
    joint::RIGHT_UP_LEG,
    joint::RIGHT_LEG,
    joint::RIGHT_FOOT,
    joint::RIGHT_TOE_BASE,
    joint::LEFT_UP_LEG,
    joint::LEFT_LEG,
    joint::LEFT_FOOT,
    joint::LEFT_TOE_BASE,
];

/// A pose's placement frames: origin, rotation (columns x along the bone, y, z) and the
/// length offsets are scaled by (the bone's; the torso's for Hips, Neck and Head).
#[derive(Clone, Copy, Debug)]
pub struct Frames {
    pub origin: [Vec3; JOINT_COUNT],
    pub rotation: [Mat3; JOINT_COUNT],
    pub scale_mm: [f32; JOINT_COUNT],
}

/// The placement frames of a pose.
pub fn bone_frames(j: &[Vec3; JOINT_COUNT]) -> Frames {
    let hip_centre = (j[joint::LEFT_UP_LEG] + j[joint::RIGHT_UP_LEG]) * 0.5;
    let shoulder_centre = (j[joint::LEFT_ARM] + j[joint::RIGHT_ARM]) * 0.5;
    let at = |p: Point| match p {
        Point::Joint(i) => j[i],
        Point::HipCentre => hip_centre,
        Point::ShoulderCentre => shoulder_centre,
    };
    let torso_mm = (shoulder_centre - hip_centre).length();
    let up = (shoulder_centre - hip_centre).normalize_or(Vec3::Y);
    let lat_hips = (j[joint::LEFT_UP_LEG] - j[joint::RIGHT_UP_LEG]).normalize_or(Vec3::X);
    let lat_chest = (j[joint::LEFT_ARM] - j[joint::RIGHT_ARM]).normalize_or(lat_hips);
    let fwd_hips = lat_hips.cross(up).normalize_or(Vec3::Z);
    let fwd_chest = lat_chest.cross(up).normalize_or(fwd_hips);
    let mut f = Frames {
        origin: [Vec3::ZERO; JOINT_COUNT],
        rotation: [Mat3::IDENTITY; JOINT_COUNT],
        scale_mm: [0.0; JOINT_COUNT],
    };
    for (i, &(origin, a, b)) in FRAME.iter().enumerate() {
        let d = at(b) - at(a);
        f.origin[i] = at(origin);
        f.scale_mm[i] = match i {
            joint::HIPS | joint::SPINE1 | joint::SPINE2 | joint::NECK | joint::HEAD => torso_mm,
            _ => d.length(),
        };
        let x = d.normalize_or(up);
        let (first, second) = match i {
            joint::HIPS | joint::SPINE1 => (lat_hips, fwd_hips),
            joint::SPINE2 | joint::NECK | joint::HEAD => (lat_chest, fwd_chest),
            joint::RIGHT_ARM..=joint::LEFT_HAND => (lat_chest, fwd_chest),
            joint::RIGHT_FOOT | joint::RIGHT_TOE_BASE | joint::LEFT_FOOT | joint::LEFT_TOE_BASE => {
                (lat_hips, up)
            }
            _ => (lat_hips, fwd_hips),
        };
        let reference = if x.dot(first).abs() < 0.9 {
            first
        } else {
            second
        };
        let z = (reference - x * x.dot(reference)).normalize_or(Vec3::Z);
        let y = z.cross(x);
        f.rotation[i] = Mat3::from_cols(x, y, z);
    }
    f
}

/// Marker centres (mm) for the joints of a pose; `jitter_local_mm` moves each marker by a
/// fixed amount in its parent's bone frame (a subject's suit never sits exactly the same).
pub fn apply(
    table: &[Placement; MARKER_COUNT],
    joints: &[Vec3; JOINT_COUNT],
    jitter_local_mm: &[Vec3; MARKER_COUNT],
    markers_mm: &mut [Vec3; MARKER_COUNT],
    normals: &mut [Vec3; MARKER_COUNT],
) {
    let f = bone_frames(joints);
    for (i, p) in table.iter().enumerate() {
        let r = f.rotation[p.parent];
        let local =
            Vec3::from(p.offset_per_bone_length) * f.scale_mm[p.parent] + jitter_local_mm[i];
        markers_mm[i] = f.origin[p.parent] + r * local;
        normals[i] = (r * Vec3::from(p.normal_local)).normalize_or(Vec3::Y);
    }
}

/// The fitted placement (generated; see the module docs).
pub use crate::placement_table::PLACEMENT;

/// Fit of one marker on one candidate parent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fit {
    pub placement: Placement,
    pub median_residual_mm: f32,
    pub p95_residual_mm: f32,
    pub frames: usize,
}

/// Least-squares rigid offset of a marker in a joint's bone frame over frames where the
/// marker was seen: the mean of the per-frame local offsets (normalized by bone length),
/// with the residual distribution in mm.
pub fn fit_offset(
    joints: &[[Vec3; JOINT_COUNT]],
    marker: &[Option<Vec3>],
    parent: usize,
) -> Option<Fit> {
    let mut locals = Vec::new();
    let mut lens = Vec::new();
    for (j, m) in joints.iter().zip(marker) {
        let Some(m) = m else { continue };
        let f = bone_frames(j);
        let scale = f.scale_mm[parent];
        if scale < 1.0 {
            continue;
        }
        locals.push(f.rotation[parent].transpose() * (*m - f.origin[parent]) / scale);
        lens.push(scale);
    }
    if locals.is_empty() {
        return None;
    }
    let mean = locals.iter().copied().sum::<Vec3>() / locals.len() as f32;
    let mut residuals: Vec<f32> = locals
        .iter()
        .zip(&lens)
        .map(|(o, l)| (*o - mean).length() * l)
        .collect();
    residuals.sort_unstable_by(f32::total_cmp);
    let q = |p: f32| residuals[((residuals.len() - 1) as f32 * p).round() as usize];
    // Outward: from the nearest point of the bone segment to the marker.
    let nearest_on_bone = Vec3::new(mean.x.clamp(0.0, 1.0), 0.0, 0.0);
    let normal = (mean - nearest_on_bone).normalize_or(Vec3::Y);
    Some(Fit {
        placement: Placement {
            parent,
            offset_per_bone_length: mean.to_array(),
            normal_local: normal.to_array(),
        },
        median_residual_mm: q(0.5),
        p95_residual_mm: q(0.95),
        frames: residuals.len(),
    })
}

/// A later candidate must beat an earlier one by this much to be chosen: it keeps markers
/// on the torso and proximal joints, which transfer best between skeletons, when a distal
/// frame fits the one take only marginally better.
pub const PREFER_EARLIER_MM: f32 = 1.0;

/// The best parent for a marker: the candidate with the smallest median residual, earlier
/// candidates of [`PARENT_CANDIDATES`] winning within [`PREFER_EARLIER_MM`].
pub fn fit_best(joints: &[[Vec3; JOINT_COUNT]], marker: &[Option<Vec3>]) -> Option<Fit> {
    let mut best: Option<Fit> = None;
    for p in PARENT_CANDIDATES {
        if let Some(f) = fit_offset(joints, marker, p)
            && best.is_none_or(|b| f.median_residual_mm < b.median_residual_mm - PREFER_EARLIER_MM)
        {
            best = Some(f);
        }
    }
    best
}

/// Joint orientations "from bone directions and the segment's markers" (DeMoCap's MPJAE
/// definition), the same for truth and predictions: x along the joint's bone (as
/// [`bone_frames`]), z towards the segment's markers (those whose parent in [`PLACEMENT`] is
/// the joint) made orthogonal to x, y = z x x. Joints without markers of their own, or whose
/// markers sit on the axis, use [`bone_frames`]' body-lateral reference.
pub fn joint_orientations(
    joints: &[Vec3; JOINT_COUNT],
    markers_mm: &[Vec3; MARKER_COUNT],
) -> [glam::Quat; JOINT_COUNT] {
    let f = bone_frames(joints);
    let mut out = [glam::Quat::IDENTITY; JOINT_COUNT];
    for (j, q) in out.iter_mut().enumerate() {
        let x = f.rotation[j].x_axis;
        let mut sum = Vec3::ZERO;
        let mut n = 0u32;
        for (m, p) in markers_mm.iter().zip(PLACEMENT.iter()) {
            if p.parent == j && m.is_finite() {
                sum += *m - f.origin[j];
                n += 1;
            }
        }
        let radial = if n > 0 {
            let c = sum / n as f32;
            c - x * x.dot(c)
        } else {
            Vec3::ZERO
        };
        *q = orientation(f.rotation[j], radial);
    }
    out
}

/// Markers whose mean lies nearer the bone's axis than this (mm) leave a joint's orientation
/// to [`bone_frames`]' body-lateral reference ([`joint_orientations`]).
pub const ON_AXIS_MM: f32 = 10.0;

/// x along the bone (`bone`'s x), z towards `radial` (orthogonal to x) where it is off the
/// axis by more than [`ON_AXIS_MM`], else `bone` itself.
fn orientation(bone: Mat3, radial: Vec3) -> glam::Quat {
    let rotation = if radial.length() > ON_AXIS_MM {
        let x = bone.x_axis;
        let z = radial.normalize();
        Mat3::from_cols(x, z.cross(x), z)
    } else {
        bone
    };
    glam::Quat::from_mat3(&rotation).normalize()
}

/// The joint orientations of a solved skeleton, as the box streams them: those that
/// [`joint_orientations`] gives for the markers [`PLACEMENT`] puts on these joints (with no
/// suit jitter), so they depend on the joints alone. A solved marker's error of 20-40 mm
/// turns the direction to a segment's markers' mean, which lies only 5-65 mm off the bone
/// (5-11 mm for the hips, the forearms, the right thigh and the feet), by tens of degrees;
/// the placement's own direction does not move. Free of allocation (the hot loop's).
pub fn skeleton_joint_orientations(joints: &[Vec3; JOINT_COUNT]) -> [glam::Quat; JOINT_COUNT] {
    let f = bone_frames(joints);
    let mut out = [glam::Quat::IDENTITY; JOINT_COUNT];
    for (j, q) in out.iter_mut().enumerate() {
        // The mean offset's part off the bone (local x), in the world, at this bone's length.
        let radial = MEAN_OFFSET_PER_BONE_LENGTH[j].map_or(Vec3::ZERO, |mean| {
            let local = Vec3::from(mean) * f.scale_mm[j];
            f.rotation[j] * Vec3::new(0.0, local.y, local.z)
        });
        *q = orientation(f.rotation[j], radial);
    }
    out
}

/// Per joint: the mean of [`PLACEMENT`]'s offsets of the markers fixed on it (per bone
/// length, in its bone frame); `None` for a joint with none.
const MEAN_OFFSET_PER_BONE_LENGTH: [Option<[f32; 3]>; JOINT_COUNT] = {
    let mut out = [None; JOINT_COUNT];
    let mut j = 0;
    while j < JOINT_COUNT {
        let (mut sum, mut n) = ([0.0f32; 3], 0u32);
        let mut i = 0;
        while i < MARKER_COUNT {
            if PLACEMENT[i].parent == j {
                let o = PLACEMENT[i].offset_per_bone_length;
                sum = [sum[0] + o[0], sum[1] + o[1], sum[2] + o[2]];
                n += 1;
            }
            i += 1;
        }
        if n > 0 {
            let n = n as f32;
            out[j] = Some([sum[0] / n, sum[1] / n, sum[2] / n]);
        }
        j += 1;
    }
    out
};

#[cfg(test)]
mod tests {
    use super::*;

    fn t_pose() -> [Vec3; JOINT_COUNT] {
        let mut j = [Vec3::ZERO; JOINT_COUNT];
        j[joint::HIPS] = Vec3::new(0.0, 950.0, 0.0);
        j[joint::SPINE1] = Vec3::new(0.0, 1060.0, 0.0);
        j[joint::SPINE2] = Vec3::new(0.0, 1210.0, 0.0);
        j[joint::NECK] = Vec3::new(0.0, 1430.0, 0.0);
        j[joint::HEAD] = Vec3::new(0.0, 1530.0, 20.0);
        for (s, arm, fore, hand, up, leg, foot, toe) in [
            (-1.0, 5, 6, 7, 11, 12, 13, 14),
            (1.0, 8, 9, 10, 15, 16, 17, 18),
        ] {
            j[arm] = Vec3::new(s * 175.0, 1400.0, 0.0);
            j[fore] = Vec3::new(s * 175.0, 1120.0, 0.0);
            j[hand] = Vec3::new(s * 175.0, 870.0, 0.0);
            j[up] = Vec3::new(s * 95.0, 890.0, 0.0);
            j[leg] = Vec3::new(s * 95.0, 470.0, 0.0);
            j[foot] = Vec3::new(s * 95.0, 80.0, 0.0);
            j[toe] = Vec3::new(s * 95.0, 35.0, 140.0);
        }
        j
    }

    #[test]
    fn frames_are_rotations_and_follow_the_body() {
        let j = t_pose();
        let fr = bone_frames(&j);
        let (f, l) = (fr.rotation, fr.scale_mm);
        for (i, m) in f.iter().enumerate() {
            assert!((m.determinant() - 1.0).abs() < 1e-4, "joint {i}");
            assert!((m.transpose() * *m - Mat3::IDENTITY).abs_diff_eq(Mat3::ZERO, 1e-4));
        }
        assert!((l[joint::LEFT_LEG] - 390.0).abs() < 1e-3);
        // Turning the body turns the frames with it.
        let r = glam::Quat::from_rotation_y(1.0);
        let turned: [Vec3; JOINT_COUNT] = j.map(|p| r * p);
        let g = bone_frames(&turned).rotation;
        let expect = Mat3::from_quat(r) * f[joint::LEFT_FORE_ARM];
        assert!(g[joint::LEFT_FORE_ARM].abs_diff_eq(expect, 1e-4));
    }

    #[test]
    fn skeleton_orientations_are_those_of_the_placed_markers() {
        use crate::motion::{MotionSource, ProceduralWalk};
        let walk = ProceduralWalk::new(5);
        let mut pose = crate::body::BodyPose::default();
        let mut lateral = 0;
        for k in 0..40u64 {
            let mut j = t_pose();
            if k > 0 {
                walk.sample(k * 37_000_000, &mut pose);
                j.copy_from_slice(pose.joints());
            }
            let mut m = [Vec3::ZERO; MARKER_COUNT];
            let mut n = [Vec3::ZERO; MARKER_COUNT];
            apply(&PLACEMENT, &j, &[Vec3::ZERO; MARKER_COUNT], &mut m, &mut n);
            let want = joint_orientations(&j, &m);
            let got = skeleton_joint_orientations(&j);
            for (i, (a, b)) in want.iter().zip(&got).enumerate() {
                assert!(a.dot(*b).abs() > 1.0 - 1e-6, "pose {k} joint {i}: {a} {b}");
            }
            // Both branches: the hips' markers surround the pelvis (their mean is on the
            // axis: the body-lateral frame); the left thigh's lie to its side.
            let frames = bone_frames(&j);
            let hips = glam::Quat::from_mat3(&frames.rotation[joint::HIPS]);
            assert!(got[joint::HIPS].dot(hips).abs() > 1.0 - 1e-6, "pose {k}");
            let thigh = glam::Quat::from_mat3(&frames.rotation[joint::LEFT_UP_LEG]);
            if got[joint::LEFT_UP_LEG].dot(thigh).abs() < 0.99 {
                lateral += 1;
            }
            // A solved marker's error does not turn them: they do not read the markers.
            let off = m.map(|p| p + Vec3::new(15.0, -20.0, 10.0));
            let turned = joint_orientations(&j, &off);
            assert!(turned[joint::HIPS].dot(hips).abs() < 0.99, "pose {k}");
        }
        assert_eq!(lateral, 40, "the left thigh's markers give its z");
    }

    #[test]
    fn fit_recovers_a_known_offset_and_apply_scales_it() {
        // A marker rigidly 60 mm in front of the left shin's middle, over turning frames.
        let base = t_pose();
        let mut joints = Vec::new();
        let mut marker = Vec::new();
        for k in 0..20 {
            let r = glam::Quat::from_rotation_y(k as f32 * 0.3);
            let j = base.map(|p| r * p);
            let mid = (j[joint::LEFT_LEG] + j[joint::LEFT_FOOT]) * 0.5;
            let fwd = r * Vec3::Z;
            marker.push(if k == 3 { None } else { Some(mid + fwd * 60.0) });
            joints.push(j);
        }
        let fit = fit_offset(&joints, &marker, joint::LEFT_LEG).unwrap();
        assert_eq!(fit.frames, 19);
        assert!(fit.p95_residual_mm < 1e-2, "{fit:?}");
        let best = fit_best(&joints, &marker).unwrap();
        assert!(best.median_residual_mm < 1e-2);
        let mut table = [fit.placement; MARKER_COUNT];
        table[0] = fit.placement;
        let mut m = [Vec3::ZERO; MARKER_COUNT];
        let mut n = [Vec3::ZERO; MARKER_COUNT];
        apply(&table, &base, &[Vec3::ZERO; MARKER_COUNT], &mut m, &mut n);
        let mid = (base[joint::LEFT_LEG] + base[joint::LEFT_FOOT]) * 0.5;
        assert!((m[0] - (mid + Vec3::Z * 60.0)).length() < 0.05, "{}", m[0]);
        assert!((n[0] - Vec3::Z).length() < 1e-3, "{}", n[0]);
        // A shin twice as long puts the marker twice as far along and out.
        let mut long = base;
        long[joint::LEFT_FOOT] =
            long[joint::LEFT_LEG] + (base[joint::LEFT_FOOT] - base[joint::LEFT_LEG]) * 2.0;
        apply(&table, &long, &[Vec3::ZERO; MARKER_COUNT], &mut m, &mut n);
        let mid2 = base[joint::LEFT_LEG] + (base[joint::LEFT_FOOT] - base[joint::LEFT_LEG]);
        assert!((m[0] - (mid2 + Vec3::Z * 120.0)).length() < 0.1, "{}", m[0]);
    }
}
