//! The subject calibration as a file: what the refinement's fits taught about where this
//! performer's markers sit on each body segment (`democap_core::refine`, step 11), saved
//! from a running box (`GET /subject`) and given back to it later (`--subject FILE`,
//! `[model] subject`, or `PUT /subject`), as a capture studio keeps one calibration per
//! performer.
//!
//! ```json
//! {
//!   "format": "democap-subject",
//!   "version": 1,
//!   "markers": [
//!     { "label": "LFHD", "segment": "Head", "template_mm": [28.9, 104.9, -22.9], "fits": 50 },
//!     ...
//!   ]
//! }
//! ```
//!
//! One entry per marker of a segment with a template (three markers or more: 46 of the 53),
//! each exactly once, in any order. `template_mm` is the marker's place in its segment's
//! template frame (the training split's `MARKER_TEMPLATE_MM` frame, mm); `fits` how many fits
//! taught it (0: the training split's place). Anything else is refused with the entry named,
//! and a refused file changes nothing.

use std::path::Path;

use democap_core::body::{JOINT_NAMES, MARKER_COUNT, MARKER_LABELS};
use democap_core::refine::{MARKER_SEGMENT, SubjectCalibration};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::AppError;

/// The file's `format`.
pub const FORMAT: &str = "democap-subject";
/// The file's `version`.
pub const VERSION: u32 = 1;
/// The largest file `PUT /subject` takes, bytes (a full file is about 5 KB).
pub const MAX_FILE_BYTES: usize = 64 * 1024;

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SubjectFile {
    format: String,
    version: u32,
    markers: Vec<SubjectMarker>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SubjectMarker {
    label: String,
    segment: String,
    template_mm: [f32; 3],
    fits: u16,
}

fn segment_name(marker: usize) -> &'static str {
    MARKER_SEGMENT
        .get(marker)
        .and_then(|&s| JOINT_NAMES.get(s as usize))
        .copied()
        .unwrap_or("?")
}

/// The calibration as the file's JSON text.
pub fn to_json(subject: &SubjectCalibration) -> String {
    let file = SubjectFile {
        format: FORMAT.into(),
        version: VERSION,
        markers: (0..MARKER_COUNT)
            .filter(|&i| SubjectCalibration::has_template(i))
            .map(|i| SubjectMarker {
                label: MARKER_LABELS[i].into(),
                segment: segment_name(i).into(),
                template_mm: subject.template_mm[i].to_array(),
                fits: subject.fits[i],
            })
            .collect(),
    };
    // A struct of strings, numbers and arrays always serializes.
    serde_json::to_string_pretty(&file).unwrap_or_default()
}

/// A calibration from the file's JSON text, checked entry by entry and as a whole
/// ([`SubjectCalibration::validate`]); the error names what is wrong.
pub fn parse(text: &str) -> Result<SubjectCalibration, String> {
    let file: SubjectFile =
        serde_json::from_str(text).map_err(|e| format!("not a subject calibration: {e}"))?;
    if file.format != FORMAT {
        return Err(format!("format {:?}: expected {FORMAT:?}", file.format));
    }
    if file.version != VERSION {
        return Err(format!(
            "version {}: this box reads version {VERSION}",
            file.version
        ));
    }
    let mut subject = SubjectCalibration::training();
    let mut seen = [false; MARKER_COUNT];
    for m in &file.markers {
        let i = democap_core::body::marker_index(&m.label)
            .ok_or_else(|| format!("marker {:?}: not one of the 53 markers", m.label))?;
        if seen[i] {
            return Err(format!("marker {}: listed twice", m.label));
        }
        seen[i] = true;
        if !SubjectCalibration::has_template(i) {
            return Err(format!(
                "marker {}: its segment {} has fewer than three markers and no template; \
                 leave it out",
                m.label,
                segment_name(i)
            ));
        }
        if m.segment != segment_name(i) {
            return Err(format!(
                "marker {}: segment {:?}, but it is on {}",
                m.label,
                m.segment,
                segment_name(i)
            ));
        }
        subject.template_mm[i] = Vec3::from_array(m.template_mm);
        subject.fits[i] = m.fits;
    }
    let missing: Vec<&str> = (0..MARKER_COUNT)
        .filter(|&i| SubjectCalibration::has_template(i) && !seen[i])
        .map(|i| MARKER_LABELS[i])
        .collect();
    if !missing.is_empty() {
        return Err(format!("markers missing: {}", missing.join(", ")));
    }
    subject.validate().map_err(|e| e.to_string())?;
    Ok(subject)
}

/// The calibration in `path`; `None` when there is no file there yet (a performer not
/// calibrated yet: the box learns from the training template, and `POST /subject/save`
/// writes the file). 66 when it exists but cannot be read, 65 when it is not a
/// calibration this box can use.
pub fn load(path: &Path) -> Result<Option<SubjectCalibration>, AppError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(AppError::Input(format!(
                "subject calibration {}: {e}",
                path.display()
            )));
        }
    };
    parse(&text)
        .map(Some)
        .map_err(|e| AppError::Data(format!("subject calibration {}: {e}", path.display())))
}

/// Writes the calibration to `path` whole or not at all (a file beside it, then renamed
/// over it), so a box that loses power mid-write keeps the last good file.
pub fn save(path: &Path, subject: &SubjectCalibration) -> Result<(), String> {
    let name = path
        .file_name()
        .ok_or_else(|| format!("{}: not a file name", path.display()))?;
    let mut partial = name.to_os_string();
    partial.push(".partial");
    let partial = path.with_file_name(partial);
    let write = || -> std::io::Result<()> {
        use std::io::Write;
        let mut f = std::fs::File::create(&partial)?;
        f.write_all(to_json(subject).as_bytes())?;
        f.write_all(b"\n")?;
        f.sync_all()?;
        std::fs::rename(&partial, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        format!("cannot write {}: {e}", path.display())
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

    use super::*;

    fn taught() -> SubjectCalibration {
        let mut s = SubjectCalibration::training();
        for i in (0..MARKER_COUNT).filter(|&i| SubjectCalibration::has_template(i)) {
            s.template_mm[i] += Vec3::new(i as f32 * 0.1, -1.5, 2.25);
            s.fits[i] = (i % 7) as u16 * 9;
        }
        s
    }

    #[test]
    fn a_saved_calibration_reads_back_the_same() {
        let s = taught();
        let text = to_json(&s);
        assert!(text.contains("\"format\": \"democap-subject\""), "{text}");
        let entries = (0..MARKER_COUNT)
            .filter(|&i| SubjectCalibration::has_template(i))
            .count();
        assert_eq!(text.matches("\"label\"").count(), entries);
        assert!(entries > 40 && entries < MARKER_COUNT, "{entries}");
        assert_eq!(parse(&text).unwrap(), s);
    }

    #[test]
    fn a_file_that_is_not_this_layout_is_refused_naming_the_entry() {
        let good = to_json(&taught());
        let value: serde_json::Value = serde_json::from_str(&good).unwrap();
        let refused = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut v = value.clone();
            edit(&mut v);
            parse(&v.to_string()).unwrap_err()
        };
        let first = value["markers"][0]["label"].as_str().unwrap().to_string();
        let e = refused(&|v| v["format"] = "democap-calibration".into());
        assert!(e.contains("format"), "{e}");
        let e = refused(&|v| v["version"] = 2.into());
        assert!(e.contains("version 2"), "{e}");
        let e = refused(&|v| v["markers"][0]["label"] = "NOPE".into());
        assert!(e.contains("NOPE"), "{e}");
        let e = refused(&|v| v["markers"][1]["label"] = first.clone().into());
        assert!(e.contains(&first) && e.contains("twice"), "{e}");
        let e = refused(&|v| v["markers"][0]["segment"] = "LeftFoot".into());
        assert!(e.contains(&first) && e.contains("LeftFoot"), "{e}");
        let e = refused(&|v| {
            v["markers"].as_array_mut().unwrap().remove(0);
        });
        assert!(e.contains("missing") && e.contains(&first), "{e}");
        let e = refused(&|v| v["markers"][0]["template_mm"][0] = 900.0.into());
        assert!(e.contains(&first) && e.contains("mm"), "{e}");
        let e = refused(&|v| v["markers"][0]["fits"] = (-1).into());
        assert!(e.contains("not a subject calibration"), "{e}");
        let e = refused(&|v| v["extra"] = 1.into());
        assert!(e.contains("extra"), "{e}");
        // A marker of a two-marker segment has no template to calibrate.
        let arm = (0..MARKER_COUNT)
            .find(|&i| !SubjectCalibration::has_template(i))
            .unwrap();
        let e = refused(&|v| {
            v["markers"]
                .as_array_mut()
                .unwrap()
                .push(serde_json::json!({
                    "label": MARKER_LABELS[arm], "segment": segment_name(arm),
                    "template_mm": [0.0, 0.0, 0.0], "fits": 0
                }))
        });
        assert!(
            e.contains(MARKER_LABELS[arm]) && e.contains("no template"),
            "{e}"
        );
        assert!(
            parse("{")
                .unwrap_err()
                .contains("not a subject calibration")
        );
    }

    #[test]
    fn a_missing_file_is_none_yet_an_unreadable_one_an_input_error_and_a_bad_one_a_data_error() {
        let dir = std::env::temp_dir().join(format!("democap-subject-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(load(&dir.join("nobody.json")).unwrap(), None);
        // A folder where the file should be cannot be read.
        let unreadable = load(&dir).unwrap_err();
        assert_eq!(unreadable.exit_code(), 66);
        assert!(
            unreadable.to_string().contains("democap-subject"),
            "{unreadable}"
        );
        let bad = dir.join("bad.json");
        std::fs::write(&bad, "{\"format\": \"x\"}").unwrap();
        let e = load(&bad).unwrap_err();
        assert_eq!(e.exit_code(), 65);
        assert!(e.to_string().contains("bad.json"), "{e}");
        // Saved whole, over an older file, and read back.
        let good = dir.join("good.json");
        std::fs::write(&good, "older").unwrap();
        save(&good, &taught()).unwrap();
        assert_eq!(load(&good).unwrap(), Some(taught()));
        assert!(!dir.join("good.json.partial").exists());
        let e = save(&dir.join("no-such-folder").join("x.json"), &taught()).unwrap_err();
        assert!(e.contains("no-such-folder"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
