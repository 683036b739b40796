//! Recorded pose frames to the formats users load elsewhere: CSV, TRC (OpenSim markers),
//! BVH (the 19-joint hierarchy) and C3D (53 markers and 19 joints as points). Positions in
//! millimetres, world frame (Y up).

use std::fmt::Write as _;
use std::path::Path;

use democap_core::body::{JOINT_COUNT, JOINT_NAMES, JOINT_PARENTS, MARKER_COUNT, MARKER_LABELS};
use democap_core::wire::PoseFrame;
use glam::{EulerRot, Quat, Vec3};

/// One recorded frame, unpacked.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub sequence: u32,
    pub time_secs: f64,
    /// NaN where the frame had no such marker.
    pub markers: [Vec3; MARKER_COUNT],
    pub joints: [Vec3; JOINT_COUNT],
    pub orientations: [Quat; JOINT_COUNT],
}

impl Sample {
    pub fn from_frame(frame: &PoseFrame, first_trigger_nanos: u64) -> Self {
        let mut markers = [Vec3::NAN; MARKER_COUNT];
        for m in &frame.markers {
            if let Some(slot) = markers.get_mut(m.label as usize) {
                *slot = Vec3::from(m.position_mm);
            }
        }
        let mut joints = [Vec3::NAN; JOINT_COUNT];
        let mut orientations = [Quat::IDENTITY; JOINT_COUNT];
        for j in &frame.joints {
            let i = j.joint as usize;
            if i < JOINT_COUNT {
                joints[i] = Vec3::from(j.position_mm);
                let [x, y, z, w] = j.orientation_xyzw_i16.map(|v| v as f32 / 32767.0);
                orientations[i] = Quat::from_xyzw(x, y, z, w).normalize();
            }
        }
        Self {
            sequence: frame.sequence,
            time_secs: frame
                .stamps
                .trigger_nanos
                .saturating_sub(first_trigger_nanos) as f64
                * 1e-9,
            markers,
            joints,
            orientations,
        }
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), String> {
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

fn num(v: f32) -> String {
    if v.is_finite() {
        format!("{v:.4}")
    } else {
        String::new()
    }
}

/// CSV: one row per frame; marker and joint positions, joint orientations (x, y, z, w).
pub fn write_csv(path: &Path, samples: &[Sample]) -> Result<(), String> {
    let mut s = String::from("frame,sequence,time_s");
    for l in MARKER_LABELS {
        let _ = write!(s, ",{l}_x,{l}_y,{l}_z");
    }
    for j in JOINT_NAMES {
        let _ = write!(s, ",{j}_x,{j}_y,{j}_z,{j}_qx,{j}_qy,{j}_qz,{j}_qw");
    }
    s.push('\n');
    for (i, f) in samples.iter().enumerate() {
        let _ = write!(s, "{},{},{:.6}", i + 1, f.sequence, f.time_secs);
        for m in &f.markers {
            let _ = write!(s, ",{},{},{}", num(m.x), num(m.y), num(m.z));
        }
        for (p, q) in f.joints.iter().zip(&f.orientations) {
            let _ = write!(
                s,
                ",{},{},{},{:.6},{:.6},{:.6},{:.6}",
                num(p.x),
                num(p.y),
                num(p.z),
                q.x,
                q.y,
                q.z,
                q.w
            );
        }
        s.push('\n');
    }
    write(path, s.as_bytes())
}

/// TRC (OpenSim marker file, tab separated), the 53 markers in mm.
pub fn write_trc(path: &Path, samples: &[Sample], rate_hz: f64) -> Result<(), String> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let n = samples.len();
    let mut s = format!("PathFileType\t4\t(X/Y/Z)\t{name}\n");
    s += "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n";
    let _ = writeln!(
        s,
        "{rate_hz}\t{rate_hz}\t{n}\t{MARKER_COUNT}\tmm\t{rate_hz}\t1\t{n}"
    );
    s += "Frame#\tTime";
    for l in MARKER_LABELS {
        let _ = write!(s, "\t{l}\t\t");
    }
    s += "\n\t";
    for k in 1..=MARKER_COUNT {
        let _ = write!(s, "\tX{k}\tY{k}\tZ{k}");
    }
    s += "\n\n";
    for (i, f) in samples.iter().enumerate() {
        let _ = write!(s, "{}\t{:.6}", i + 1, f.time_secs);
        for m in &f.markers {
            let _ = write!(s, "\t{}\t{}\t{}", num(m.x), num(m.y), num(m.z));
        }
        s.push('\n');
    }
    write(path, s.as_bytes())
}

fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_unstable_by(f32::total_cmp);
    v[v.len() / 2]
}

/// BVH: the 19 DeMoCap joints, each with position and rotation channels (so positions round
/// trip exactly, as in the Bandai-Namco files); OFFSETs are the median local offsets of the
/// recording (the rest pose). Rotations are the frames' joint orientations, local to the
/// parent, as Z X Y Euler angles.
pub fn write_bvh(path: &Path, samples: &[Sample], rate_hz: f64) -> Result<(), String> {
    let valid: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.joints.iter().all(|j| j.is_finite()))
        .collect();
    if valid.is_empty() {
        return Err(format!("{}: no frame has all 19 joints", path.display()));
    }
    let local = |f: &Sample, j: usize| -> (Vec3, Quat) {
        match JOINT_PARENTS[j] {
            None => (f.joints[j], f.orientations[j]),
            Some(p) => {
                let p = p as usize;
                let inv = f.orientations[p].inverse();
                (
                    inv * (f.joints[j] - f.joints[p]),
                    (inv * f.orientations[j]).normalize(),
                )
            }
        }
    };
    let offsets: Vec<Vec3> = (0..JOINT_COUNT)
        .map(|j| {
            if JOINT_PARENTS[j].is_none() {
                return Vec3::ZERO;
            }
            let l: Vec<Vec3> = valid.iter().map(|f| local(f, j).0).collect();
            Vec3::new(
                median(l.iter().map(|v| v.x).collect()),
                median(l.iter().map(|v| v.y).collect()),
                median(l.iter().map(|v| v.z).collect()),
            )
        })
        .collect();
    let mut s = String::from("HIERARCHY\n");
    fn node(s: &mut String, j: usize, depth: usize, offsets: &[Vec3]) {
        let pad = "  ".repeat(depth);
        let kind = if depth == 0 { "ROOT" } else { "JOINT" };
        let o = offsets[j];
        let _ = writeln!(s, "{pad}{kind} {}\n{pad}{{", JOINT_NAMES[j]);
        let _ = writeln!(s, "{pad}  OFFSET {:.4} {:.4} {:.4}", o.x, o.y, o.z);
        let _ = writeln!(
            s,
            "{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
        );
        let children: Vec<usize> = (0..JOINT_COUNT)
            .filter(|c| JOINT_PARENTS[*c] == Some(j as u8))
            .collect();
        if children.is_empty() {
            let _ = writeln!(
                s,
                "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET 0 0 0\n{pad}  }}"
            );
        }
        for c in children {
            node(s, c, depth + 1, offsets);
        }
        let _ = writeln!(s, "{pad}}}");
    }
    node(&mut s, 0, 0, &offsets);
    let _ = writeln!(
        s,
        "MOTION\nFrames: {}\nFrame Time: {:.8}",
        valid.len(),
        1.0 / rate_hz
    );
    // Channels follow the hierarchy's depth-first order.
    let mut order = Vec::new();
    fn dfs(j: usize, order: &mut Vec<usize>) {
        order.push(j);
        for (c, parent) in JOINT_PARENTS.iter().enumerate() {
            if *parent == Some(j as u8) {
                dfs(c, order);
            }
        }
    }
    dfs(0, &mut order);
    for f in &valid {
        let mut line = String::new();
        for &j in &order {
            let (t, r) = local(f, j);
            let (z, x, y) = r.to_euler(EulerRot::ZXY);
            let _ = write!(
                line,
                "{:.5} {:.5} {:.5} {:.6} {:.6} {:.6} ",
                t.x,
                t.y,
                t.z,
                z.to_degrees(),
                x.to_degrees(),
                y.to_degrees()
            );
        }
        s += line.trim_end();
        s.push('\n');
    }
    write(path, s.as_bytes())
}

fn put_i16(b: &mut Vec<u8>, v: i16) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn put_f32(b: &mut Vec<u8>, v: f32) {
    b.extend_from_slice(&v.to_le_bytes());
}

/// One C3D parameter: name, group id, type (-1 char, 2 int16, 4 float), dims, data bytes.
fn parameter(out: &mut Vec<u8>, name: &str, group: i8, kind: i8, dims: &[u8], data: &[u8]) {
    out.push(name.len() as u8);
    out.push(group as u8);
    out.extend_from_slice(name.as_bytes());
    // Offset to the next record, counted from this field: itself (2), type (1), ndims (1),
    // dims, data, description length (1).
    let offset = 2 + 1 + 1 + dims.len() + data.len() + 1;
    put_i16(out, offset as i16);
    out.push(kind as u8);
    out.push(dims.len() as u8);
    out.extend_from_slice(dims);
    out.extend_from_slice(data);
    out.push(0);
}

fn group(out: &mut Vec<u8>, name: &str, id: i8) {
    out.push(name.len() as u8);
    out.push((-id) as u8);
    out.extend_from_slice(name.as_bytes());
    put_i16(out, 3);
    out.push(0);
}

/// C3D (Intel, float data): 53 markers then 19 joints as points, mm, with labels. A missing
/// point has residual -1.
pub fn write_c3d(path: &Path, samples: &[Sample], rate_hz: f32) -> Result<(), String> {
    let points = MARKER_COUNT + JOINT_COUNT;
    let frames = samples.len();
    if frames == 0 || frames > u16::MAX as usize {
        return Err(format!(
            "{}: C3D holds 1 to 65535 frames, got {frames}",
            path.display()
        ));
    }
    const LABEL_LEN: usize = 16;
    let mut labels = Vec::with_capacity(points * LABEL_LEN);
    for l in MARKER_LABELS.iter().chain(JOINT_NAMES.iter()) {
        let mut b = l.as_bytes().to_vec();
        b.resize(LABEL_LEN, b' ');
        labels.extend(b);
    }
    // Parameter section; DATA_START is patched once the section's size is known.
    let mut params = vec![0x01, 0x50, 0, 84];
    group(&mut params, "POINT", 1);
    parameter(
        &mut params,
        "USED",
        1,
        2,
        &[],
        &(points as i16).to_le_bytes(),
    );
    parameter(
        &mut params,
        "FRAMES",
        1,
        2,
        &[],
        &(frames as u16).to_le_bytes(),
    );
    parameter(&mut params, "SCALE", 1, 4, &[], &(-1.0f32).to_le_bytes());
    parameter(&mut params, "RATE", 1, 4, &[], &rate_hz.to_le_bytes());
    let data_start_at = params.len() + 2 + "DATA_START".len() + 2 + 2;
    parameter(&mut params, "DATA_START", 1, 2, &[], &0i16.to_le_bytes());
    parameter(
        &mut params,
        "LABELS",
        1,
        -1,
        &[LABEL_LEN as u8, points as u8],
        &labels,
    );
    parameter(&mut params, "UNITS", 1, -1, &[2], b"mm");
    group(&mut params, "ANALOG", 2);
    parameter(&mut params, "USED", 2, 2, &[], &0i16.to_le_bytes());
    parameter(&mut params, "RATE", 2, 4, &[], &rate_hz.to_le_bytes());
    // A zero offset ends the parameter list: patch the last record's offset.
    let last_offset_pos = params.len() - (2 + 1 + 1 + 4 + 1);
    params[last_offset_pos..last_offset_pos + 2].copy_from_slice(&0i16.to_le_bytes());
    let blocks = params.len().div_ceil(512);
    params[2] = blocks as u8;
    let data_start = 2 + blocks;
    params[data_start_at..data_start_at + 2].copy_from_slice(&(data_start as i16).to_le_bytes());
    params.resize(blocks * 512, 0);
    let mut header = Vec::with_capacity(512);
    header.push(2); // parameter section starts at block 2
    header.push(0x50);
    put_i16(&mut header, points as i16);
    put_i16(&mut header, 0); // analog measurements per frame
    put_i16(&mut header, 1); // first frame
    put_i16(&mut header, frames.min(i16::MAX as usize) as i16); // last frame (FRAMES holds the full count)
    put_i16(&mut header, 10); // max interpolation gap
    put_f32(&mut header, -1.0); // scale: negative = float data
    put_i16(&mut header, data_start as i16);
    put_i16(&mut header, 0); // analog samples per frame
    put_f32(&mut header, rate_hz);
    header.resize(512, 0);
    let mut data = Vec::with_capacity(frames * points * 16);
    for f in samples {
        for p in f.markers.iter().chain(f.joints.iter()) {
            if p.is_finite() {
                for v in [p.x, p.y, p.z, 0.0] {
                    put_f32(&mut data, v);
                }
            } else {
                for v in [0.0, 0.0, 0.0, -1.0] {
                    put_f32(&mut data, v);
                }
            }
        }
    }
    let mut out = header;
    out.extend(params);
    out.extend(data);
    let padded = out.len().div_ceil(512) * 512;
    out.resize(padded, 0);
    write(path, &out)
}
