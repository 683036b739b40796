//! Writing and reading NumPy `.npy` files (format 1.0, little-endian float32, C order), so
//! Python reads our fixtures with `numpy.load` and nothing else.

/// An element type the writer and reader know.
pub trait Element: Copy {
    /// NumPy's dtype string.
    const DESCR: &'static str;
    /// Bytes per element.
    const SIZE: usize;
    fn write_le(self, out: &mut Vec<u8>);
    /// From exactly `SIZE` little-endian bytes.
    fn read_le(bytes: &[u8]) -> Self;
}

impl Element for f32 {
    const DESCR: &'static str = "<f4";
    const SIZE: usize = 4;
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(bytes: &[u8]) -> Self {
        f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]])
    }
}

impl Element for i32 {
    const DESCR: &'static str = "<i4";
    const SIZE: usize = 4;
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(bytes: &[u8]) -> Self {
        i32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]])
    }
}

impl Element for i64 {
    const DESCR: &'static str = "<i8";
    const SIZE: usize = 8;
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(bytes: &[u8]) -> Self {
        i64::from_le_bytes([
            bytes[0], bytes[1], bytes[2], bytes[3], bytes[4], bytes[5], bytes[6], bytes[7],
        ])
    }
}

impl Element for u16 {
    const DESCR: &'static str = "<u2";
    const SIZE: usize = 2;
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(bytes: &[u8]) -> Self {
        u16::from_le_bytes([bytes[0], bytes[1]])
    }
}

impl Element for u8 {
    const DESCR: &'static str = "|u1";
    const SIZE: usize = 1;
    fn write_le(self, out: &mut Vec<u8>) {
        out.push(self);
    }
    fn read_le(bytes: &[u8]) -> Self {
        bytes[0]
    }
}

/// The bytes of a `.npy` file holding `data` with `shape`.
pub fn encode<T: Element>(shape: &[usize], data: &[T]) -> Result<Vec<u8>, String> {
    let count: usize = shape.iter().product();
    if count != data.len() {
        return Err(format!(
            "shape {shape:?} holds {count} values, got {}",
            data.len()
        ));
    }
    // Python tuple syntax: (3,) for one dimension, (2, 3) for more.
    let mut dims = shape
        .iter()
        .map(|d| d.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    if shape.len() == 1 {
        dims.push(',');
    }
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': ({dims}), }}",
        T::DESCR
    );
    // Magic (6) + version (2) + header length (2) + header, padded to 64 bytes with '\n' last.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + std::mem::size_of_val(data));
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        v.write_le(&mut out);
    }
    Ok(out)
}

/// [`encode`] for float32.
pub fn encode_f32(shape: &[usize], data: &[f32]) -> Result<Vec<u8>, String> {
    encode(shape, data)
}

/// Shape and data of a `.npy` file of element type `T`, C order (as [`encode`] and NumPy
/// write them).
pub fn decode<T: Element>(bytes: &[u8]) -> Result<(Vec<usize>, Vec<T>), String> {
    if bytes.len() < 10 || &bytes[..8] != b"\x93NUMPY\x01\x00" {
        return Err("not a version 1.0 .npy file".into());
    }
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = bytes
        .get(10..10 + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or("truncated .npy header")?;
    if !header.contains(&format!("'descr': '{}'", T::DESCR))
        || !header.contains("'fortran_order': False")
    {
        return Err(format!(
            "unsupported .npy header {header} (expected dtype {}, C order)",
            T::DESCR
        ));
    }
    let shape_text = header
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or("no shape in .npy header")?;
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|e| format!("bad shape {shape_text}: {e}"))
        })
        .collect::<Result<_, _>>()?;
    let body = &bytes[10 + header_len..];
    let count: usize = shape.iter().product();
    if body.len() != T::SIZE * count {
        return Err(format!(
            ".npy body has {} bytes, shape {shape:?} needs {}",
            body.len(),
            T::SIZE * count
        ));
    }
    Ok((shape, body.chunks_exact(T::SIZE).map(T::read_le).collect()))
}

/// [`decode`] for float32.
pub fn decode_f32(bytes: &[u8]) -> Result<(Vec<usize>, Vec<f32>), String> {
    decode(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_alignment() {
        for shape in [vec![3usize], vec![2, 3], vec![2, 4, 5]] {
            let n: usize = shape.iter().product();
            let data: Vec<f32> = (0..n).map(|i| i as f32 * 0.5 - 1.0).collect();
            let bytes = encode_f32(&shape, &data).unwrap();
            let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            assert_eq!((10 + header_len) % 64, 0);
            assert_eq!(bytes[10 + header_len - 1], b'\n');
            let (s, d) = decode_f32(&bytes).unwrap();
            assert_eq!(s, shape);
            assert_eq!(d, data);
        }
        let ints = encode(&[2, 2], &[1i64, -2, 3, i64::MAX]).unwrap();
        assert_eq!(
            decode::<i64>(&ints).unwrap(),
            (vec![2, 2], vec![1, -2, 3, i64::MAX])
        );
        assert!(decode::<i32>(&ints).is_err(), "dtype must match");
        let one = encode_f32(&[3], &[1.0, 2.0, 3.0]).unwrap();
        let text = String::from_utf8_lossy(&one[10..]);
        assert!(text.contains("'shape': (3,)"), "{text}");
        assert!(encode_f32(&[2, 2], &[1.0]).is_err());
        assert!(decode_f32(b"nope").is_err());
    }
}
