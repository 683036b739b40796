//! BVH motion files (as stored: gzipped or plain) with forward kinematics, and the mapping
//! of the Bandai-Namco (22 joints, cm) and SFU (25 joints, inches) skeletons onto the 19
//! DeMoCap joints in millimetres, world frame (Y up; both datasets are Y up already).
//!
//! Mapping (see docs/accuracy.md for the reasoning):
//!
//! | DeMoCap | Bandai | SFU |
//! |---|---|---|
//! | Hips | Hips | Hips |
//! | Spine1 | Spine | Spine |
//! | Spine2 | Chest | Spine1 |
//! | Neck | Neck | Neck |
//! | Head | Head (the joint at the base of the skull) | Head (same) |
//! | Right/LeftArm | UpperArm_R/L (the shoulder joint; Shoulder_R/L is the clavicle) | Right/LeftArm |
//! | Right/LeftForeArm | LowerArm_R/L | Right/LeftForeArm |
//! | Right/LeftHand | Hand_R/L | Right/LeftHand |
//! | Right/LeftUpLeg | UpperLeg_R/L | Right/LeftUpLeg |
//! | Right/LeftLeg | LowerLeg_R/L | Right/LeftLeg |
//! | Right/LeftFoot | Foot_R/L | Right/LeftFoot |
//! | Right/LeftToeBase | Toes_R/L | Right/LeftToeBase |

use std::fmt;
use std::io::Read;
use std::path::Path;

use democap_core::body::{JOINT_COUNT, JOINT_NAMES};
use glam::{Quat, Vec3};

/// A BVH problem, with the file and line it was found at.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhError {
    pub file: String,
    /// 1-based line, 0 when not tied to one line.
    pub line: usize,
    pub message: String,
}

impl fmt::Display for BvhError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(f, "{}:{}: {}", self.file, self.line, self.message)
        } else {
            write!(f, "{}: {}", self.file, self.message)
        }
    }
}

impl std::error::Error for BvhError {}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Channel {
    XPosition,
    YPosition,
    ZPosition,
    XRotation,
    YRotation,
    ZRotation,
}

/// One joint of the hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    pub name: String,
    pub parent: Option<usize>,
    pub offset: Vec3,
    channels: Vec<Channel>,
    channel_start: usize,
    /// Offset of the End Site below this joint, if any.
    pub end_site: Option<Vec3>,
}

/// A parsed BVH file: hierarchy plus motion, in the file's own units.
#[derive(Clone, Debug)]
pub struct Bvh {
    pub joints: Vec<BvhJoint>,
    pub frame_time_secs: f64,
    channel_count: usize,
    motion: Vec<f32>,
    frames: usize,
}

/// Reads a whole file, un-gzipping it when its name ends in `.gz`.
pub fn read_text(path: &Path) -> Result<String, BvhError> {
    let file = path.display().to_string();
    let err = |message: String| BvhError {
        file: file.clone(),
        line: 0,
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read: {e}")))?;
    if path.extension().is_some_and(|e| e == "gz") {
        let mut text = String::new();
        flate2::read::GzDecoder::new(&bytes[..])
            .read_to_string(&mut text)
            .map_err(|e| err(format!("not a readable gzip text file: {e}")))?;
        Ok(text)
    } else {
        String::from_utf8(bytes).map_err(|e| err(format!("not UTF-8 text: {e}")))
    }
}

impl Bvh {
    /// Reads and parses a BVH file (gzipped when it ends in `.gz`).
    pub fn read(path: &Path) -> Result<Self, BvhError> {
        let text = read_text(path)?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses BVH text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, BvhError> {
        let err = |line: usize, message: String| BvhError {
            file: file.to_string(),
            line,
            message,
        };
        let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
        let mut joints: Vec<BvhJoint> = Vec::new();
        let mut stack: Vec<Option<usize>> = Vec::new(); // None marks an End Site block
        let mut pending: Option<(String, Option<usize>, bool)> = None; // name, parent, end site
        let mut channel_count = 0usize;
        let mut seen_hierarchy = false;
        let mut last_line = 0usize;
        for (n, line) in lines.by_ref() {
            last_line = n;
            if line.is_empty() {
                continue;
            }
            let mut words = line.split_whitespace();
            let key = words.next().unwrap_or_default();
            match key {
                "HIERARCHY" => seen_hierarchy = true,
                "ROOT" | "JOINT" => {
                    if !seen_hierarchy {
                        return Err(err(n, "joint before HIERARCHY".into()));
                    }
                    let name = words
                        .next()
                        .ok_or_else(|| err(n, "joint without a name".into()))?;
                    let parent = match stack.last() {
                        Some(Some(p)) => Some(*p),
                        Some(None) => return Err(err(n, "joint inside an End Site".into())),
                        None if key == "ROOT" && joints.is_empty() => None,
                        None => return Err(err(n, format!("{key} {name} outside the hierarchy"))),
                    };
                    pending = Some((name.to_string(), parent, false));
                }
                "End" => {
                    let Some(Some(p)) = stack.last() else {
                        return Err(err(n, "End Site outside a joint".into()));
                    };
                    pending = Some((String::new(), Some(*p), true));
                }
                "{" => match pending.take() {
                    Some((_, _, true)) => stack.push(None),
                    Some((name, parent, false)) => {
                        joints.push(BvhJoint {
                            name,
                            parent,
                            offset: Vec3::ZERO,
                            channels: Vec::new(),
                            channel_start: 0,
                            end_site: None,
                        });
                        stack.push(Some(joints.len() - 1));
                    }
                    None => return Err(err(n, "'{' without a joint".into())),
                },
                "}" => {
                    if stack.pop().is_none() {
                        return Err(err(n, "unbalanced '}'".into()));
                    }
                }
                "OFFSET" => {
                    let v: Vec<f32> = words
                        .map(|w| w.parse::<f32>())
                        .collect::<Result<_, _>>()
                        .map_err(|e| err(n, format!("bad OFFSET: {e}")))?;
                    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
                        return Err(err(n, "OFFSET needs three finite numbers".into()));
                    }
                    let offset = Vec3::new(v[0], v[1], v[2]);
                    match stack.last() {
                        Some(Some(j)) => joints[*j].offset = offset,
                        Some(None) => {
                            let parent = stack
                                .iter()
                                .rev()
                                .flatten()
                                .next()
                                .copied()
                                .ok_or_else(|| err(n, "End Site without a joint".into()))?;
                            joints[parent].end_site = Some(offset);
                        }
                        None => return Err(err(n, "OFFSET outside a joint".into())),
                    }
                }
                "CHANNELS" => {
                    let Some(Some(j)) = stack.last() else {
                        return Err(err(n, "CHANNELS outside a joint".into()));
                    };
                    let count: usize = words
                        .next()
                        .and_then(|w| w.parse().ok())
                        .ok_or_else(|| err(n, "CHANNELS needs a count".into()))?;
                    let channels: Vec<Channel> = words
                        .map(|w| match w {
                            "Xposition" => Ok(Channel::XPosition),
                            "Yposition" => Ok(Channel::YPosition),
                            "Zposition" => Ok(Channel::ZPosition),
                            "Xrotation" => Ok(Channel::XRotation),
                            "Yrotation" => Ok(Channel::YRotation),
                            "Zrotation" => Ok(Channel::ZRotation),
                            other => Err(err(n, format!("unknown channel {other}"))),
                        })
                        .collect::<Result<_, _>>()?;
                    if channels.len() != count {
                        return Err(err(
                            n,
                            format!("CHANNELS says {count} but lists {}", channels.len()),
                        ));
                    }
                    let j = *j;
                    joints[j].channel_start = channel_count;
                    channel_count += count;
                    joints[j].channels = channels;
                }
                "MOTION" => break,
                other => return Err(err(n, format!("unexpected '{other}' in the hierarchy"))),
            }
        }
        if joints.is_empty() {
            return Err(err(last_line, "no joints (is this a BVH file?)".into()));
        }
        if !stack.is_empty() {
            return Err(err(last_line, "hierarchy not closed before MOTION".into()));
        }
        let mut frames_declared = None;
        let mut frame_time = None;
        for (n, line) in lines.by_ref() {
            if let Some(v) = line.strip_prefix("Frames:") {
                frames_declared = Some(
                    v.trim()
                        .parse::<usize>()
                        .map_err(|e| err(n, format!("bad frame count: {e}")))?,
                );
            } else if let Some(v) = line.strip_prefix("Frame Time:") {
                let t = v
                    .trim()
                    .parse::<f64>()
                    .map_err(|e| err(n, format!("bad frame time: {e}")))?;
                if !(t.is_finite() && t > 0.0) {
                    return Err(err(n, format!("frame time {t} must be positive")));
                }
                frame_time = Some(t);
                break;
            } else if !line.is_empty() {
                return Err(err(n, "expected 'Frames:' and 'Frame Time:'".into()));
            }
        }
        let frames = frames_declared.ok_or_else(|| err(last_line, "no 'Frames:' line".into()))?;
        let frame_time_secs =
            frame_time.ok_or_else(|| err(last_line, "no 'Frame Time:' line".into()))?;
        let mut motion = Vec::with_capacity(frames * channel_count);
        let mut read = 0usize;
        for (n, line) in lines {
            if line.is_empty() {
                continue;
            }
            if read == frames {
                return Err(err(
                    n,
                    format!("more motion lines than the {frames} declared"),
                ));
            }
            let before = motion.len();
            for w in line.split_whitespace() {
                let v: f32 = w
                    .parse()
                    .map_err(|e| err(n, format!("bad number '{w}': {e}")))?;
                if !v.is_finite() {
                    return Err(err(n, format!("non-finite value '{w}'")));
                }
                motion.push(v);
            }
            let got = motion.len() - before;
            if got != channel_count {
                return Err(err(
                    n,
                    format!("frame has {got} values, the hierarchy has {channel_count} channels"),
                ));
            }
            read += 1;
        }
        if read != frames {
            return Err(err(
                0,
                format!("truncated: {read} motion lines, {frames} declared"),
            ));
        }
        Ok(Self {
            joints,
            frame_time_secs,
            channel_count,
            motion,
            frames,
        })
    }

    pub fn frame_count(&self) -> usize {
        self.frames
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Global position and rotation of every joint at `frame` (file units). Rotation
    /// channels apply in the order listed (intrinsic), position channels replace the offset.
    pub fn pose(&self, frame: usize, positions: &mut [Vec3], rotations: &mut [Quat]) {
        let f = frame.min(self.frames.saturating_sub(1));
        let values = &self.motion[f * self.channel_count..(f + 1) * self.channel_count];
        for (i, j) in self.joints.iter().enumerate() {
            let mut local_t = j.offset;
            let mut local_r = Quat::IDENTITY;
            for (k, c) in j.channels.iter().enumerate() {
                let v = values[j.channel_start + k];
                match c {
                    Channel::XPosition => local_t.x = v,
                    Channel::YPosition => local_t.y = v,
                    Channel::ZPosition => local_t.z = v,
                    Channel::XRotation => local_r *= Quat::from_rotation_x(v.to_radians()),
                    Channel::YRotation => local_r *= Quat::from_rotation_y(v.to_radians()),
                    Channel::ZRotation => local_r *= Quat::from_rotation_z(v.to_radians()),
                }
            }
            match j.parent {
                None => {
                    positions[i] = local_t;
                    rotations[i] = local_r;
                }
                Some(p) => {
                    positions[i] = positions[p] + rotations[p] * local_t;
                    rotations[i] = (rotations[p] * local_r).normalize();
                }
            }
        }
    }
}

/// Which BVH joint stands for each DeMoCap joint, and the unit scale to millimetres.
#[derive(Clone, Debug, PartialEq)]
pub struct SkeletonMap {
    pub source_joint: [usize; JOINT_COUNT],
    pub millimetres_per_unit: f32,
    pub name: &'static str,
}

const BANDAI_NAMES: [&str; JOINT_COUNT] = [
    "Hips",
    "Spine",
    "Chest",
    "Neck",
    "Head",
    "UpperArm_R",
    "LowerArm_R",
    "Hand_R",
    "UpperArm_L",
    "LowerArm_L",
    "Hand_L",
    "UpperLeg_R",
    "LowerLeg_R",
    "Foot_R",
    "Toes_R",
    "UpperLeg_L",
    "LowerLeg_L",
    "Foot_L",
    "Toes_L",
];

const SFU_NAMES: [&str; JOINT_COUNT] = [
    "Hips",
    "Spine",
    "Spine1",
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

impl SkeletonMap {
    fn by_names(
        bvh: &Bvh,
        names: &[&str; JOINT_COUNT],
        millimetres_per_unit: f32,
        name: &'static str,
        file: &str,
    ) -> Result<Self, BvhError> {
        let mut source_joint = [0usize; JOINT_COUNT];
        for (i, n) in names.iter().enumerate() {
            source_joint[i] = bvh.joint_index(n).ok_or_else(|| BvhError {
                file: file.to_string(),
                line: 0,
                message: format!(
                    "not a {name} skeleton: joint '{n}' (for DeMoCap {}) is missing",
                    JOINT_NAMES[i]
                ),
            })?;
        }
        Ok(Self {
            source_joint,
            millimetres_per_unit,
            name,
        })
    }

    /// The Bandai-Namco skeleton (centimetres).
    pub fn bandai(bvh: &Bvh, file: &str) -> Result<Self, BvhError> {
        Self::by_names(bvh, &BANDAI_NAMES, 10.0, "Bandai-Namco", file)
    }

    /// The SFU skeleton (inches).
    pub fn sfu(bvh: &Bvh, file: &str) -> Result<Self, BvhError> {
        Self::by_names(bvh, &SFU_NAMES, 25.4, "SFU", file)
    }

    /// Whichever of the two the file's joint names match.
    pub fn detect(bvh: &Bvh, file: &str) -> Result<Self, BvhError> {
        Self::bandai(bvh, file)
            .or_else(|_| Self::sfu(bvh, file))
            .map_err(|_| BvhError {
                file: file.to_string(),
                line: 0,
                message: "unknown skeleton: neither the Bandai-Namco nor the SFU joint names"
                    .into(),
            })
    }
}

/// The 19 DeMoCap joints of every frame of a clip, in mm.
#[derive(Clone, Debug)]
pub struct JointTrack {
    pub frame_time_secs: f64,
    /// frames x 19.
    pub joints_mm: Vec<[Vec3; JOINT_COUNT]>,
}

impl JointTrack {
    pub fn from_bvh(bvh: &Bvh, map: &SkeletonMap) -> Self {
        let n = bvh.joints.len();
        let mut pos = vec![Vec3::ZERO; n];
        let mut rot = vec![Quat::IDENTITY; n];
        let mut joints_mm = Vec::with_capacity(bvh.frame_count());
        for f in 0..bvh.frame_count() {
            bvh.pose(f, &mut pos, &mut rot);
            let mut j = [Vec3::ZERO; JOINT_COUNT];
            for (d, s) in j.iter_mut().zip(map.source_joint.iter()) {
                *d = pos[*s] * map.millimetres_per_unit;
            }
            joints_mm.push(j);
        }
        Self {
            frame_time_secs: bvh.frame_time_secs,
            joints_mm,
        }
    }

    pub fn len(&self) -> usize {
        self.joints_mm.len()
    }

    pub fn is_empty(&self) -> bool {
        self.joints_mm.is_empty()
    }

    /// The 19 joints of a BVH file (gzipped or not) on either known skeleton, Bandai-Namco
    /// or SFU ([`SkeletonMap::detect`]); a file with no frame is an error naming it.
    pub fn read(path: &Path) -> Result<Self, BvhError> {
        let bvh = Bvh::read(path)?;
        let file = path.display().to_string();
        let map = SkeletonMap::detect(&bvh, &file)?;
        let track = Self::from_bvh(&bvh, &map);
        if track.is_empty() {
            return Err(BvhError {
                file,
                line: 0,
                message: "no frames: nothing to play".into(),
            });
        }
        Ok(track)
    }

    /// Mean hips position over the clip (zero for an empty clip).
    pub fn mean_hips_mm(&self) -> Vec3 {
        self.joints_mm
            .iter()
            .map(|j| j[democap_core::body::joint::HIPS])
            .sum::<Vec3>()
            / self.len().max(1) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_BONES: &str = "HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT child
  {
    OFFSET 10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 0 0 90
";

    #[test]
    fn forward_kinematics_of_a_small_chain() {
        let b = Bvh::parse(TWO_BONES, "t.bvh").unwrap();
        assert_eq!(b.frame_count(), 2);
        assert_eq!(b.joints[1].end_site, Some(Vec3::new(0.0, 5.0, 0.0)));
        let mut p = [Vec3::ZERO; 2];
        let mut r = [Quat::IDENTITY; 2];
        b.pose(0, &mut p, &mut r);
        assert!((p[1] - Vec3::new(11.0, 2.0, 3.0)).length() < 1e-5);
        b.pose(1, &mut p, &mut r);
        // Root rotated 90 degrees about Z: the child's +X offset points to +Y.
        assert!(
            (p[1] - Vec3::new(0.0, 10.0, 0.0)).length() < 1e-4,
            "{}",
            p[1]
        );
        // The end site (local +Y) is unchanged by the child's Y rotation, then turned by Z.
        let end = p[1] + r[1] * Vec3::new(0.0, 5.0, 0.0);
        assert!((end - Vec3::new(-5.0, 10.0, 0.0)).length() < 1e-4, "{end}");
    }

    #[test]
    fn bad_files_name_file_and_line() {
        let truncated = TWO_BONES.replace("0 0 0 90 0 0 0 0 90\n", "");
        let e = Bvh::parse(&truncated, "t.bvh").unwrap_err();
        assert!(e.message.contains("truncated"), "{e}");
        let short = TWO_BONES.replace("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 0");
        let e = Bvh::parse(&short, "t.bvh").unwrap_err();
        assert_eq!(e.line, 19);
        assert!(e.to_string().starts_with("t.bvh:19:"), "{e}");
        let nan = TWO_BONES.replace("1 2 3", "1 NaN 3");
        assert!(
            Bvh::parse(&nan, "t.bvh")
                .unwrap_err()
                .message
                .contains("non-finite")
        );
        let chan = TWO_BONES.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation");
        assert_eq!(Bvh::parse(&chan, "t.bvh").unwrap_err().line, 9);
        let unknown = TWO_BONES.replace(
            "Xrotation Yrotation\n    End",
            "Xrotation Wrotation\n    End",
        );
        assert!(
            Bvh::parse(&unknown, "t.bvh")
                .unwrap_err()
                .message
                .contains("Wrotation")
        );
        assert!(Bvh::parse("hello", "x").is_err());
        let b = Bvh::parse(TWO_BONES, "t.bvh").unwrap();
        let e = SkeletonMap::detect(&b, "t.bvh").unwrap_err();
        assert!(e.message.contains("unknown skeleton"), "{e}");
    }
}
