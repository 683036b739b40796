//! The SFU marker text format: a blank line, a header of `Subject:<LABEL> X|Y|Z` columns,
//! then per frame its number and X Y Z (mm) per marker; a missing marker is 0.0 0.0 0.0.

use std::path::Path;

use glam::Vec3;

use crate::bvh::{BvhError, read_text};

/// Marker trajectories: labels (without the subject prefix) and, per frame, a position per
/// label or `None` when missing.
#[derive(Clone, Debug)]
pub struct MarkerTrajectories {
    pub labels: Vec<String>,
    pub frames: Vec<Vec<Option<Vec3>>>,
}

impl MarkerTrajectories {
    pub fn read(path: &Path) -> Result<Self, BvhError> {
        Self::parse(&read_text(path)?, &path.display().to_string())
    }

    pub fn parse(text: &str, file: &str) -> Result<Self, BvhError> {
        let err = |line: usize, message: String| BvhError {
            file: file.to_string(),
            line,
            message,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l))
            .filter(|(_, l)| !l.trim().is_empty());
        let (hn, header) = lines
            .next()
            .ok_or_else(|| err(0, "empty marker file".into()))?;
        let cols: Vec<&str> = header
            .split('\t')
            .map(str::trim)
            .filter(|c| !c.is_empty())
            .collect();
        if cols.first() != Some(&"Frames") {
            return Err(err(hn, "header must start with 'Frames'".into()));
        }
        let mut labels = Vec::new();
        for (k, triple) in cols[1..].chunks(3).enumerate() {
            let label = |c: &str, axis: &str| {
                c.strip_suffix(axis)
                    .map(|l| l.trim().rsplit(':').next().unwrap_or(l).to_string())
            };
            match triple {
                [x, y, z] => {
                    let (lx, ly, lz) = (label(x, " X"), label(y, " Y"), label(z, " Z"));
                    match (lx, ly, lz) {
                        (Some(a), Some(b), Some(c)) if a == b && b == c => labels.push(a),
                        _ => {
                            return Err(err(
                                hn,
                                format!("column group {k} is not '<label> X/Y/Z': {triple:?}"),
                            ));
                        }
                    }
                }
                _ => return Err(err(hn, "header columns are not X/Y/Z triples".into())),
            }
        }
        let mut frames = Vec::new();
        for (n, line) in lines {
            let values: Vec<f32> = line
                .split_whitespace()
                .map(|w| w.parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|e| err(n, format!("bad number: {e}")))?;
            if values.len() != 1 + 3 * labels.len() {
                return Err(err(
                    n,
                    format!(
                        "{} values, the header needs 1 + 3 x {} markers",
                        values.len(),
                        labels.len()
                    ),
                ));
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(err(n, "non-finite value".into()));
            }
            frames.push(
                values[1..]
                    .chunks_exact(3)
                    .map(|c| {
                        let p = Vec3::new(c[0], c[1], c[2]);
                        (p != Vec3::ZERO).then_some(p)
                    })
                    .collect(),
            );
        }
        if frames.is_empty() {
            return Err(err(0, "no frames".into()));
        }
        Ok(Self { labels, frames })
    }

    pub fn label_index(&self, label: &str) -> Option<usize> {
        self.labels.iter().position(|l| l == label)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_marks_missing() {
        let text = "\nFrames\tS:A X\tS:A Y\tS:A Z\t\tS:B X\tS:B Y\tS:B Z\n   1\t1\t2\t3\t\t0.0\t0.0\t0.0\n   2\t4\t5\t6\t\t7\t8\t9\n";
        let m = MarkerTrajectories::parse(text, "m.txt").unwrap();
        assert_eq!(m.labels, ["A", "B"]);
        assert_eq!(m.frames[0][1], None);
        assert_eq!(m.frames[1][1], Some(Vec3::new(7.0, 8.0, 9.0)));
        let bad = text.replace("\t7\t8\t9", "\t7\t8");
        let e = MarkerTrajectories::parse(&bad, "m.txt").unwrap_err();
        assert_eq!(e.line, 4);
        let nan = text.replace("\t7\t8\t9", "\t7\tnan\t9");
        assert!(MarkerTrajectories::parse(&nan, "m.txt").is_err());
    }
}
