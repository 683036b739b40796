//! Views over camera frames, intrinsics, camera poses and the capture volume.

use core::fmt;

use glam::{Affine3A, Vec2, Vec3};

/// Largest frame the core accepts (the D415's 1280x720 mode).
pub const MAX_WIDTH: u16 = 1280;
/// Largest frame height the core accepts.
pub const MAX_HEIGHT: u16 = 720;

/// Width and height of a frame in pixels, validated to be non-zero and at most 1280x720.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameSize {
    width: u16,
    height: u16,
}

impl FrameSize {
    /// The default D415 mode for markers: 848x480.
    pub const D415_DEFAULT: FrameSize = FrameSize {
        width: 848,
        height: 480,
    };

    /// A validated size.
    pub fn new(width: u16, height: u16) -> Result<Self, FrameError> {
        if width == 0 || height == 0 {
            return Err(FrameError::ZeroSize);
        }
        if width > MAX_WIDTH || height > MAX_HEIGHT {
            return Err(FrameError::TooLarge { width, height });
        }
        Ok(Self { width, height })
    }

    pub fn width(&self) -> u16 {
        self.width
    }

    pub fn height(&self) -> u16 {
        self.height
    }

    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// What is wrong with a frame, its geometry or its calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrameError {
    /// A frame of width or height 0.
    ZeroSize,
    /// Larger than 1280x720.
    TooLarge { width: u16, height: u16 },
    /// The pixel buffer does not hold width x height pixels.
    BufferLength { expected: usize, actual: usize },
    /// The IR and depth frames, or a frame and the intrinsics, differ in size.
    SizeMismatch {
        expected: FrameSize,
        actual: FrameSize,
    },
    /// The depth scale is not a positive finite number of millimetres per unit.
    BadDepthUnits,
    /// Focal lengths must be positive and finite, the principal point finite.
    BadIntrinsics,
    /// The camera pose has a non-finite entry or is not a rotation plus translation.
    BadPose,
    /// The capture volume has a non-finite bound or min > max.
    BadVolume,
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ZeroSize => write!(f, "frame has zero width or height"),
            Self::TooLarge { width, height } => write!(
                f,
                "frame {width}x{height} is larger than the supported {MAX_WIDTH}x{MAX_HEIGHT}"
            ),
            Self::BufferLength { expected, actual } => write!(
                f,
                "frame buffer holds {actual} pixels, the frame size needs {expected}"
            ),
            Self::SizeMismatch { expected, actual } => write!(
                f,
                "frame is {}x{}, expected {}x{}",
                actual.width, actual.height, expected.width, expected.height
            ),
            Self::BadDepthUnits => write!(f, "depth units must be a positive finite mm/unit"),
            Self::BadIntrinsics => write!(
                f,
                "intrinsics need positive finite fx, fy and a finite principal point"
            ),
            Self::BadPose => write!(
                f,
                "world_from_camera must be finite and a rigid transform (orthonormal rotation)"
            ),
            Self::BadVolume => write!(f, "capture volume bounds must be finite with min <= max"),
        }
    }
}

/// An infrared frame (V4L2 `GREY`, Y8), row-major, no padding.
#[derive(Clone, Copy, Debug)]
pub struct IrFrame<'a> {
    size: FrameSize,
    pixels: &'a [u8],
}

impl<'a> IrFrame<'a> {
    pub fn new(size: FrameSize, pixels: &'a [u8]) -> Result<Self, FrameError> {
        check_len(size, pixels.len())?;
        Ok(Self { size, pixels })
    }

    pub fn size(&self) -> FrameSize {
        self.size
    }

    pub fn pixels(&self) -> &'a [u8] {
        self.pixels
    }

    /// One row of pixels.
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        let w = self.size.width as usize;
        &self.pixels[y * w..(y + 1) * w]
    }
}

/// A depth frame (V4L2 `Z16 `), row-major, no padding; 0 means no depth.
#[derive(Clone, Copy, Debug)]
pub struct DepthFrame<'a> {
    size: FrameSize,
    depth_units_mm: f32,
    pixels: &'a [u16],
}

impl<'a> DepthFrame<'a> {
    /// `depth_units_mm` is the depth scale: millimetres per unit (1.0 for the D415 default).
    pub fn new(
        size: FrameSize,
        depth_units_mm: f32,
        pixels: &'a [u16],
    ) -> Result<Self, FrameError> {
        check_len(size, pixels.len())?;
        if !(depth_units_mm.is_finite() && depth_units_mm > 0.0) {
            return Err(FrameError::BadDepthUnits);
        }
        Ok(Self {
            size,
            depth_units_mm,
            pixels,
        })
    }

    pub fn size(&self) -> FrameSize {
        self.size
    }

    pub fn depth_units_mm(&self) -> f32 {
        self.depth_units_mm
    }

    pub fn pixels(&self) -> &'a [u16] {
        self.pixels
    }

    /// Depth in millimetres at (x, y), `None` where the camera reported no depth.
    #[inline]
    pub fn depth_mm(&self, x: usize, y: usize) -> Option<f32> {
        let raw = self.pixels[y * self.size.width as usize + x];
        (raw != 0).then_some(raw as f32 * self.depth_units_mm)
    }
}

fn check_len(size: FrameSize, actual: usize) -> Result<(), FrameError> {
    let expected = size.pixel_count();
    if expected != actual {
        return Err(FrameError::BufferLength { expected, actual });
    }
    Ok(())
}

/// Rectified pinhole intrinsics (the D415's depth and IR streams have zero distortion).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub size: FrameSize,
    pub fx: f32,
    pub fy: f32,
    pub ppx: f32,
    pub ppy: f32,
}

impl Intrinsics {
    pub fn validate(&self) -> Result<(), FrameError> {
        let ok = self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.ppx.is_finite()
            && self.ppy.is_finite();
        if ok {
            Ok(())
        } else {
            Err(FrameError::BadIntrinsics)
        }
    }

    /// Paper Eq. 1 without the pose: the camera-frame point (mm) at pixel `pixel` and depth
    /// `depth_mm` along the optical axis.
    #[inline]
    pub fn deproject(&self, pixel: Vec2, depth_mm: f32) -> Vec3 {
        Vec3::new(
            (pixel.x - self.ppx) / self.fx * depth_mm,
            (pixel.y - self.ppy) / self.fy * depth_mm,
            depth_mm,
        )
    }

    /// Pixel of a camera-frame point, `None` behind the camera.
    #[inline]
    pub fn project(&self, point_camera_mm: Vec3) -> Option<Vec2> {
        if point_camera_mm.z <= 0.0 {
            return None;
        }
        Some(Vec2::new(
            point_camera_mm.x / point_camera_mm.z * self.fx + self.ppx,
            point_camera_mm.y / point_camera_mm.z * self.fy + self.ppy,
        ))
    }
}

/// One camera: its id, intrinsics and pose in the world frame.
#[derive(Clone, Copy, Debug)]
pub struct CameraModel {
    id: u8,
    intrinsics: Intrinsics,
    world_from_camera: Affine3A,
}

impl CameraModel {
    /// Validates the intrinsics and that `world_from_camera` is finite and rigid
    /// (rotation columns orthonormal within 1e-3, determinant +1).
    pub fn new(
        id: u8,
        intrinsics: Intrinsics,
        world_from_camera: Affine3A,
    ) -> Result<Self, FrameError> {
        intrinsics.validate()?;
        if !world_from_camera.is_finite() {
            return Err(FrameError::BadPose);
        }
        let m = world_from_camera.matrix3;
        let (x, y, z) = (
            Vec3::from(m.x_axis),
            Vec3::from(m.y_axis),
            Vec3::from(m.z_axis),
        );
        let orthonormal = (x.length_squared() - 1.0).abs() < 1e-3
            && (y.length_squared() - 1.0).abs() < 1e-3
            && (z.length_squared() - 1.0).abs() < 1e-3
            && x.dot(y).abs() < 1e-3
            && y.dot(z).abs() < 1e-3
            && x.dot(z).abs() < 1e-3
            && x.cross(y).dot(z) > 0.0;
        if !orthonormal {
            return Err(FrameError::BadPose);
        }
        Ok(Self {
            id,
            intrinsics,
            world_from_camera,
        })
    }

    pub fn id(&self) -> u8 {
        self.id
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    pub fn world_from_camera(&self) -> &Affine3A {
        &self.world_from_camera
    }

    /// Camera centre in the world frame (mm).
    pub fn position_world_mm(&self) -> Vec3 {
        Vec3::from(self.world_from_camera.translation)
    }
}

/// Axis-aligned box of the capture space in the world frame (mm). Points outside are
/// outliers (paper Sect. 3.3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaptureVolume {
    min_mm: Vec3,
    max_mm: Vec3,
}

impl CaptureVolume {
    pub fn new(min_mm: Vec3, max_mm: Vec3) -> Result<Self, FrameError> {
        if !(min_mm.is_finite() && max_mm.is_finite()) || min_mm.cmpgt(max_mm).any() {
            return Err(FrameError::BadVolume);
        }
        Ok(Self { min_mm, max_mm })
    }

    /// A 4 m x 2.5 m x 4 m volume centred on the origin, from 5 cm under the floor.
    pub fn default_4m() -> Self {
        Self {
            min_mm: Vec3::new(-2000.0, -50.0, -2000.0),
            max_mm: Vec3::new(2000.0, 2500.0, 2000.0),
        }
    }

    pub fn min_mm(&self) -> Vec3 {
        self.min_mm
    }

    pub fn max_mm(&self) -> Vec3 {
        self.max_mm
    }

    #[inline]
    pub fn contains(&self, p_world_mm: Vec3) -> bool {
        p_world_mm.cmpge(self.min_mm).all() && p_world_mm.cmple(self.max_mm).all()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Mat3, Quat};

    fn intr() -> Intrinsics {
        Intrinsics {
            size: FrameSize::D415_DEFAULT,
            fx: 640.0,
            fy: 640.0,
            ppx: 423.5,
            ppy: 239.5,
        }
    }

    #[test]
    fn size_validation() {
        assert_eq!(FrameSize::new(0, 10), Err(FrameError::ZeroSize));
        assert!(matches!(
            FrameSize::new(1281, 720),
            Err(FrameError::TooLarge { .. })
        ));
        assert!(FrameSize::new(1280, 720).is_ok());
    }

    #[test]
    fn wrong_buffer_lengths_are_errors() {
        let size = FrameSize::new(4, 2).unwrap_or(FrameSize::D415_DEFAULT);
        assert_eq!(
            IrFrame::new(size, &[0u8; 7]).err(),
            Some(FrameError::BufferLength {
                expected: 8,
                actual: 7
            })
        );
        assert!(DepthFrame::new(size, 1.0, &[0u16; 8]).is_ok());
        assert_eq!(
            DepthFrame::new(size, f32::NAN, &[0u16; 8]).err(),
            Some(FrameError::BadDepthUnits)
        );
    }

    #[test]
    fn project_deproject_round_trip() {
        let k = intr();
        let p = Vec3::new(120.0, -340.0, 1500.0);
        let px = k.project(p).unwrap_or(Vec2::ZERO);
        let q = k.deproject(px, p.z);
        assert!((p - q).length() < 1e-3);
        assert!(k.project(Vec3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn poses_must_be_rigid_and_finite() {
        let ok = Affine3A::from_rotation_translation(
            Quat::from_rotation_y(0.3),
            Vec3::new(1.0, 2.0, 3.0),
        );
        assert!(CameraModel::new(0, intr(), ok).is_ok());
        let mut nan = ok;
        nan.translation.x = f32::NAN;
        assert_eq!(
            CameraModel::new(0, intr(), nan).err(),
            Some(FrameError::BadPose)
        );
        let scaled = Affine3A::from_mat3(Mat3::from_diagonal(Vec3::splat(2.0)));
        assert_eq!(
            CameraModel::new(0, intr(), scaled).err(),
            Some(FrameError::BadPose)
        );
        let mirrored = Affine3A::from_mat3(Mat3::from_diagonal(Vec3::new(1.0, 1.0, -1.0)));
        assert_eq!(
            CameraModel::new(0, intr(), mirrored).err(),
            Some(FrameError::BadPose)
        );
        let bad_k = Intrinsics { fx: 0.0, ..intr() };
        assert_eq!(
            CameraModel::new(0, bad_k, ok).err(),
            Some(FrameError::BadIntrinsics)
        );
    }

    #[test]
    fn volume_bounds() {
        let v = CaptureVolume::default_4m();
        assert!(v.contains(Vec3::new(0.0, 1000.0, 0.0)));
        assert!(!v.contains(Vec3::new(0.0, -100.0, 0.0)));
        assert!(CaptureVolume::new(Vec3::ONE, Vec3::ZERO).is_err());
        assert!(CaptureVolume::new(Vec3::ZERO, Vec3::splat(f32::INFINITY)).is_err());
    }
}
