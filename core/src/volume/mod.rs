//! Volumes: stacks of block-face sections as gray-level voxels, and what is computed
//! from them — preprocessing, segmentation, surface points, interior voids.
//!
//! Scan frame (DESIGN.md): voxel (i, j, k) — column, row, section — has its centre at
//! ((i + ½)·sx, (j + ½)·sy, (k + ½)·sz) µm; z is the cutting axis.
//!
//! Memory matters: a full-frame DVI stack is 2029 × 2044 × 500 8-bit pixels (≈ 2 GB).
//! Volumes therefore keep the source's sample type ([`Voxel`]: `u8` or `u16`), sections
//! are streamed through [`assemble`] (shift correction and section averaging happen
//! before a section is stored), and masks are bit sets.
use crate::error::CoreError;
use crate::Point3;

pub mod assemble;
pub mod bad_pixels;
pub mod edge;
pub mod segment;
pub mod subvoxel;
pub mod voids;

/// A voxel sample type: `u8` for 8-bit sections, `u16` for 16-bit.
pub trait Voxel: Copy + Send + Sync + PartialOrd + Default + std::fmt::Debug + 'static {
    /// Largest representable gray level.
    const FULL_SCALE: u16;
    /// The sample as `u16`.
    fn to_u16(self) -> u16;
    /// The sample as `f32`.
    fn to_f32(self) -> f32;
    /// The nearest sample to `v`, clamped to the type's range.
    fn from_f32(v: f32) -> Self;
    /// `v` clamped to the type's range.
    fn from_u16_saturating(v: u16) -> Self;
}

impl Voxel for u8 {
    const FULL_SCALE: u16 = 255;
    #[inline]
    fn to_u16(self) -> u16 {
        self as u16
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline]
    fn from_f32(v: f32) -> Self {
        v.round().clamp(0.0, 255.0) as u8
    }
    #[inline]
    fn from_u16_saturating(v: u16) -> Self {
        v.min(255) as u8
    }
}

impl Voxel for u16 {
    const FULL_SCALE: u16 = u16::MAX;
    #[inline]
    fn to_u16(self) -> u16 {
        self
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline]
    fn from_f32(v: f32) -> Self {
        v.round().clamp(0.0, 65535.0) as u16
    }
    #[inline]
    fn from_u16_saturating(v: u16) -> Self {
        v
    }
}

/// A gray-level volume of samples `T`.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume<T: Voxel = u8> {
    /// (nx, ny, nz): columns i, rows j, sections k.
    pub dims: [usize; 3],
    /// Voxel size (sx, sy, sz) in µm: in-plane pixel size and (averaged) section thickness.
    pub voxel_size: [f64; 3],
    /// Gray levels, index `i + nx·(j + ny·k)`.
    pub data: Vec<T>,
}

impl<T: Voxel> Volume<T> {
    /// A volume, checked: `data.len() == nx·ny·nz`, positive finite voxel size.
    pub fn try_new(dims: [usize; 3], voxel_size: [f64; 3], data: Vec<T>) -> Result<Self, CoreError> {
        let n = voxel_count(dims)?;
        if n != data.len() {
            return Err(CoreError::InvalidGeometry(format!(
                "volume of {}×{}×{} voxels needs {n} samples, got {}",
                dims[0],
                dims[1],
                dims[2],
                data.len()
            )));
        }
        check_voxel_size(voxel_size)?;
        Ok(Volume { dims, voxel_size, data })
    }

    /// An all-zero volume.
    pub fn zeros(dims: [usize; 3], voxel_size: [f64; 3]) -> Result<Self, CoreError> {
        let n = voxel_count(dims)?;
        Self::try_new(dims, voxel_size, vec![T::default(); n])
    }

    /// Linear index of voxel (i, j, k).
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Gray level of voxel (i, j, k).
    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> T {
        self.data[self.index(i, j, k)]
    }

    /// Number of voxels in one section.
    #[inline]
    pub fn section_len(&self) -> usize {
        self.dims[0] * self.dims[1]
    }

    /// Section k as a row-major image (`i + nx·j`).
    pub fn section(&self, k: usize) -> &[T] {
        let n = self.section_len();
        &self.data[k * n..(k + 1) * n]
    }

    /// Section k, mutable.
    pub fn section_mut(&mut self, k: usize) -> &mut [T] {
        let n = self.section_len();
        &mut self.data[k * n..(k + 1) * n]
    }

    /// Centre of voxel (i, j, k) in the scan frame (µm).
    #[inline]
    pub fn voxel_center(&self, i: usize, j: usize, k: usize) -> Point3 {
        voxel_center(self.voxel_size, i, j, k)
    }
}

/// A binary volume (part = 1) on the grid of the volume it came from, one bit per voxel.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    /// (nx, ny, nz).
    pub dims: [usize; 3],
    /// Voxel size (µm).
    pub voxel_size: [f64; 3],
    /// Bits, voxel `n = i + nx·(j + ny·k)` at bit `n % 64` of word `n / 64`.
    pub bits: Vec<u64>,
}

impl Mask {
    /// An all-background mask.
    pub fn empty(dims: [usize; 3], voxel_size: [f64; 3]) -> Self {
        let n = dims[0] * dims[1] * dims[2];
        Mask { dims, voxel_size, bits: vec![0; n.div_ceil(64)] }
    }

    /// Number of voxels.
    #[inline]
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// True for a mask of zero voxels.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Linear index of voxel (i, j, k).
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Whether voxel with linear index `n` is part.
    #[inline]
    pub fn get_index(&self, n: usize) -> bool {
        (self.bits[n >> 6] >> (n & 63)) & 1 == 1
    }

    /// Sets voxel `n` to `value`.
    #[inline]
    pub fn set_index(&mut self, n: usize, value: bool) {
        let (w, b) = (n >> 6, n & 63);
        if value {
            self.bits[w] |= 1 << b;
        } else {
            self.bits[w] &= !(1 << b);
        }
    }

    /// Whether voxel (i, j, k) is part.
    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> bool {
        self.get_index(self.index(i, j, k))
    }

    /// Sets voxel (i, j, k).
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, k: usize, value: bool) {
        let n = self.index(i, j, k);
        self.set_index(n, value)
    }

    /// Number of part voxels.
    pub fn count(&self) -> usize {
        self.bits.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// Centre of voxel (i, j, k) in the scan frame (µm).
    #[inline]
    pub fn voxel_center(&self, i: usize, j: usize, k: usize) -> Point3 {
        voxel_center(self.voxel_size, i, j, k)
    }
}

/// Centre of voxel (i, j, k) for voxel size `s`: ((i+½)·sx, (j+½)·sy, (k+½)·sz).
#[inline]
pub fn voxel_center(s: [f64; 3], i: usize, j: usize, k: usize) -> Point3 {
    Point3::new((i as f64 + 0.5) * s[0], (j as f64 + 0.5) * s[1], (k as f64 + 0.5) * s[2])
}

fn voxel_count(dims: [usize; 3]) -> Result<usize, CoreError> {
    dims.iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| CoreError::InvalidGeometry(format!("volume dimensions {dims:?} overflow")))
}

fn check_voxel_size(s: [f64; 3]) -> Result<(), CoreError> {
    if s.iter().all(|v| v.is_finite() && *v > 0.0) {
        Ok(())
    } else {
        Err(CoreError::InvalidGeometry(format!("voxel size {s:?} µm is not positive")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_bits_round_trip() {
        let mut m = Mask::empty([5, 7, 3], [1.0; 3]);
        m.set(4, 6, 2, true);
        m.set(0, 0, 0, true);
        assert!(m.get(4, 6, 2) && m.get(0, 0, 0) && !m.get(1, 0, 0));
        assert_eq!(m.count(), 2);
        m.set(0, 0, 0, false);
        assert_eq!(m.count(), 1);
    }

    #[test]
    fn voxel_centres_follow_the_scan_frame() {
        let v = Volume::<u8>::zeros([2, 2, 2], [1.77, 1.77, 0.55]).unwrap();
        let c = v.voxel_center(1, 0, 1);
        assert!((c.x - 1.5 * 1.77).abs() < 1e-12 && (c.y - 0.885).abs() < 1e-12 && (c.z - 0.825).abs() < 1e-12);
        assert!(Volume::<u8>::try_new([2, 2, 2], [1.0; 3], vec![0; 7]).is_err());
        assert!(Volume::<u8>::zeros([2, 2, 2], [0.0, 1.0, 1.0]).is_err());
    }
}
