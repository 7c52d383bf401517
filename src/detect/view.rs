//! The images a detector reads: a borrowed grey image with a stride ([`GrayView`]) and a
//! region of a frame held without the rest of the frame ([`WindowView`]).

use super::{DetectError, Roi};

/// A borrowed 8-bit grey image: row `y` starts at `data[y * stride]`.
#[derive(Debug, Clone, Copy)]
pub struct GrayView<'a> {
    data: &'a [u8],
    pub(super) width: u32,
    pub(super) height: u32,
    stride: u32,
}

impl<'a> GrayView<'a> {
    /// Checks that `data` holds `height` rows of `stride >= width` bytes (the last row needs
    /// only `width`).
    pub fn new(data: &'a [u8], width: u32, height: u32, stride: u32) -> Result<Self, DetectError> {
        if width == 0 || height == 0 {
            return Err(DetectError::BadImage(format!(
                "empty image {width}x{height}"
            )));
        }
        if stride < width {
            return Err(DetectError::BadImage(format!(
                "stride {stride} < width {width}"
            )));
        }
        if width > i32::MAX as u32 / 2 || height > i32::MAX as u32 / 2 || stride > i32::MAX as u32 {
            return Err(DetectError::BadImage(format!(
                "image {width}x{height} too large"
            )));
        }
        let need = (height as usize - 1) * stride as usize + width as usize;
        if data.len() < need {
            return Err(DetectError::BadImage(format!(
                "{} bytes for {width}x{height} stride {stride} (need {need})",
                data.len()
            )));
        }
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// A view of a packed `image` grey buffer.
    pub fn from_gray(img: &'a image::GrayImage) -> Self {
        let (w, h) = img.dimensions();
        Self {
            data: img.as_raw(),
            width: w,
            height: h,
            stride: w,
        }
    }

    /// Width, px.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height, px.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Bytes from the start of one row to the start of the next.
    pub fn stride(&self) -> u32 {
        self.stride
    }
    /// The bytes from the first pixel on (rows `stride` apart).
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Pixel value, `None` outside the image.
    pub fn get(&self, x: i64, y: i64) -> Option<u8> {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return None;
        }
        self.data
            .get(y as usize * self.stride as usize + x as usize)
            .copied()
    }

    /// The sub-image `roi` (clamped to the image) without copying; `None` when empty.
    pub fn crop(&self, roi: Roi) -> Option<GrayView<'a>> {
        let roi = roi.clamp(self.width, self.height)?;
        let start = roi.y as usize * self.stride as usize + roi.x as usize;
        Some(GrayView {
            data: &self.data[start..],
            width: roi.width,
            height: roi.height,
            stride: self.stride,
        })
    }
}

/// The pixels of one region of a frame held alone (e.g. rendered alone): `view` is exactly
/// the region `roi` of a `full_size` frame, so detections come back in full-frame pixels
/// without the rest of the frame existing.
#[derive(Debug, Clone, Copy)]
pub struct WindowView<'a> {
    pub(super) view: GrayView<'a>,
    pub(super) roi: Roi,
    pub(super) full_size: (u32, u32),
}

impl<'a> WindowView<'a> {
    /// `view` holds the pixels of `roi`, which must lie inside a `full_size` frame and have
    /// the view's size.
    pub fn new(view: GrayView<'a>, roi: Roi, full_size: (u32, u32)) -> Result<Self, DetectError> {
        if (view.width, view.height) != (roi.width, roi.height)
            || roi.clamp(full_size.0, full_size.1) != Some(roi)
        {
            return Err(DetectError::BadImage(format!(
                "window {}x{} at ({}, {}) with {}x{} pixels does not fit a {}x{} frame",
                roi.width,
                roi.height,
                roi.x,
                roi.y,
                view.width,
                view.height,
                full_size.0,
                full_size.1
            )));
        }
        Ok(Self {
            view,
            roi,
            full_size,
        })
    }

    /// The region of the full frame this view holds.
    pub fn roi(&self) -> Roi {
        self.roi
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roi_clamps() {
        let r = Roi::around([5.0, 470.0], 20.0, 640, 480).unwrap();
        assert_eq!((r.x, r.y), (0, 450));
        assert_eq!(r.y + r.height, 480);
        assert!(Roi::around([f64::NAN, 1.0], 5.0, 640, 480).is_none());
        assert!(Roi::around([-100.0, 1.0], 5.0, 640, 480).is_none());
    }
}
