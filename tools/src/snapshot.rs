//! Pictures of what the simulated rig sees: each camera's IR and depth, and the two
//! rendered views, as PNG files a person can look at.

use std::io::BufWriter;
use std::path::Path;

/// Writes an 8-bit greyscale PNG.
pub fn write_grey_png(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<(), String> {
    let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc
        .write_header()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    w.write_image_data(pixels)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Depth (mm, 0 = none) as grey: near bright, far dark, none black.
pub fn depth_to_grey(depth: &[u16], max_mm: f32) -> Vec<u8> {
    depth
        .iter()
        .map(|d| {
            if *d == 0 {
                0
            } else {
                (255.0 * (1.0 - (*d as f32 / max_mm).min(1.0))).max(1.0) as u8
            }
        })
        .collect()
}

/// A [0, 1] float map as grey.
pub fn unit_to_grey(values: &[f32]) -> Vec<u8> {
    values
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect()
}
