//! The DeMoCap body model: 53 marker labels and 19 joints, in the paper's order.
//! Indices into these tables are what the wire format and the model outputs carry.

/// Number of markers on the suit.
pub const MARKER_COUNT: usize = 53;
/// Number of skeleton joints.
pub const JOINT_COUNT: usize = 19;
/// Keypoints the network predicts: markers then joints.
pub const KEYPOINT_COUNT: usize = MARKER_COUNT + JOINT_COUNT;

/// The 17 joints DeMoCap's joint metrics score (MPJPE, PCK3D): all but the two toes.
pub const SCORED_JOINTS: [usize; 17] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 15, 16, 17];

/// Marker labels in the paper's order.
pub const MARKER_LABELS: [&str; MARKER_COUNT] = [
    "ARIEL", "C7", "CLAV", "LANK", "LBHD", "LBSH", "LBWT", "LELB", "LFHD", "LFRM", "LFSH", "LFWT",
    "LHEL", "LIEL", "LIHAND", "LIWR", "LKNE", "LKNI", "LMT1", "LMT5", "LOHAND", "LOWR", "LSHN",
    "LTHI", "LTOE", "LUPA", "RANK", "RBHD", "RBSH", "RBWT", "RELB", "RFHD", "RFRM", "RFSH", "RFWT",
    "RHEL", "RIEL", "RIHAND", "RIWR", "RKNE", "RKNI", "RMT1", "RMT5", "ROHAND", "ROWR", "RSHN",
    "RTHI", "RTOE", "RUPA", "STRN", "T10", "LMWT", "RMWT",
];

/// Joint names in the paper's order.
pub const JOINT_NAMES: [&str; JOINT_COUNT] = [
    "Hips",
    "Spine1",
    "Spine2",
    "Neck",
    "Head",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
];

/// Parent of each joint (`None` for the root), as in the paper.
pub const JOINT_PARENTS: [Option<u8>; JOINT_COUNT] = [
    None,
    Some(0),
    Some(1),
    Some(2),
    Some(3),
    Some(2),
    Some(5),
    Some(6),
    Some(2),
    Some(8),
    Some(9),
    Some(0),
    Some(11),
    Some(12),
    Some(13),
    Some(0),
    Some(15),
    Some(16),
    Some(17),
];

/// Joint indices by name, for code that builds bodies.
pub mod joint {
    pub const HIPS: usize = 0;
    pub const SPINE1: usize = 1;
    pub const SPINE2: usize = 2;
    pub const NECK: usize = 3;
    pub const HEAD: usize = 4;
    pub const RIGHT_ARM: usize = 5;
    pub const RIGHT_FORE_ARM: usize = 6;
    pub const RIGHT_HAND: usize = 7;
    pub const LEFT_ARM: usize = 8;
    pub const LEFT_FORE_ARM: usize = 9;
    pub const LEFT_HAND: usize = 10;
    pub const RIGHT_UP_LEG: usize = 11;
    pub const RIGHT_LEG: usize = 12;
    pub const RIGHT_FOOT: usize = 13;
    pub const RIGHT_TOE_BASE: usize = 14;
    pub const LEFT_UP_LEG: usize = 15;
    pub const LEFT_LEG: usize = 16;
    pub const LEFT_FOOT: usize = 17;
    pub const LEFT_TOE_BASE: usize = 18;
}

/// Index of a marker label, if it is one of the 53.
pub fn marker_index(label: &str) -> Option<usize> {
    MARKER_LABELS.iter().position(|l| *l == label)
}

/// Index of a joint name, if it is one of the 19.
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|n| *n == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_unique_and_parents_precede_children() {
        for (i, a) in MARKER_LABELS.iter().enumerate() {
            assert_eq!(marker_index(a), Some(i), "duplicate label {a}");
        }
        for (i, p) in JOINT_PARENTS.iter().enumerate() {
            if let Some(p) = p {
                assert!((*p as usize) < i, "joint {i} has parent {p} after it");
            } else {
                assert_eq!(i, 0);
            }
        }
        assert_eq!(joint_index("LeftToeBase"), Some(joint::LEFT_TOE_BASE));
        assert_eq!(marker_index("NOPE"), None);
    }

    #[test]
    fn the_scored_joints_are_every_joint_but_the_toes_once_each() {
        let expected = (0..JOINT_COUNT).filter(|j| !JOINT_NAMES[*j].ends_with("ToeBase"));
        assert!(SCORED_JOINTS.iter().copied().eq(expected));
    }
}
