//! Image files as 8-bit grey: decoding with the `image` crate under the input limits, the
//! JPEG completeness check and the Rec. 601 luma conversion.

use super::DetectError;
use crate::limits;
use std::path::Path;

/// Reads an image file as 8-bit grey with the `image` crate (PNG, JPEG, GIF; colour converted
/// to luma with the JPEG (Rec. 601) weights `Y = 0.299 R + 0.587 G + 0.114 B`, rounded).
///
/// Only regular files of at most [`limits::MAX_IMAGE_FILE_BYTES`] are read, images of at
/// most [`limits::MAX_IMAGE_PIXELS`] decoded, and a JPEG must be complete (end with its EOI
/// marker): a truncated one is an error rather than an image padded with guessed pixels. No C
/// decoder sees a user's file (the AprilTag library's JPEG decoder prints to stdout on damaged
/// input; [`apriltag::decode_jpeg_luma`](super::apriltag::decode_jpeg_luma) stays for
/// reproducing the library's own tests).
pub fn load_gray(path: &Path) -> Result<image::GrayImage, DetectError> {
    let bytes = limits::read_capped(path, limits::MAX_IMAGE_FILE_BYTES, "image")?;
    decode_gray(&bytes).map_err(|message| DetectError::Image {
        path: path.display().to_string(),
        message,
    })
}

/// Decodes image bytes to 8-bit grey (see [`load_gray`]); the error says why.
pub fn decode_gray(bytes: &[u8]) -> Result<image::GrayImage, String> {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        jpeg_is_complete(bytes)?;
    }
    let reader = || {
        let mut r = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| format!("not an image: {e}"))?;
        // The pixel count is checked below; sides are the detector's business (it names its
        // own limit). Decoding may hold an RGBA copy besides the grey result.
        let mut lim = image::Limits::default();
        lim.max_alloc = Some(5 * limits::MAX_IMAGE_PIXELS);
        r.limits(lim);
        Ok::<_, String>(r)
    };
    let (w, h) = reader()?
        .into_dimensions()
        .map_err(|e| format!("not an image: {e}"))?;
    if w as u64 * h as u64 > limits::MAX_IMAGE_PIXELS {
        return Err(format!(
            "image {w}x{h} has {} pixels, over the limit of {} ({})",
            w as u64 * h as u64,
            limits::MAX_IMAGE_PIXELS,
            "8192 x 8192"
        ));
    }
    let img = reader()?
        .decode()
        .map_err(|e| format!("not an image: {e}"))?;
    Ok(match img {
        image::DynamicImage::ImageLuma8(g) => g,
        other => luma601(&other.to_rgb8()),
    })
}

/// Checks that a JPEG's segments and scans are all present and it ends with the EOI marker
/// (`FF D9`); a file cut short fails with the reason.
pub fn jpeg_is_complete(bytes: &[u8]) -> Result<(), String> {
    let short = |what: &str| {
        Err(format!(
            "truncated JPEG ({} bytes): {what} (file cut short?)",
            bytes.len()
        ))
    };
    let mut i = 2;
    loop {
        // Markers: 0xFF, optional fill bytes 0xFF, the code.
        while i < bytes.len() && bytes[i] == 0xFF && bytes.get(i + 1) == Some(&0xFF) {
            i += 1;
        }
        if i + 1 >= bytes.len() {
            return short("no end-of-image marker");
        }
        if bytes[i] != 0xFF {
            return Err(format!("damaged JPEG: no marker at byte {i}"));
        }
        let code = bytes[i + 1];
        i += 2;
        match code {
            0xD9 => return Ok(()),
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        if i + 2 > bytes.len() {
            return short("segment header cut");
        }
        let len = u16::from_be_bytes([bytes[i], bytes[i + 1]]) as usize;
        if len < 2 || i + len > bytes.len() {
            return short("segment cut");
        }
        i += len;
        if code == 0xDA {
            // Entropy-coded data up to the next marker that is neither stuffing nor RSTn.
            loop {
                if i + 1 >= bytes.len() {
                    return short("scan data cut before the end-of-image marker");
                }
                if bytes[i] == 0xFF && !matches!(bytes[i + 1], 0x00 | 0xD0..=0xD7 | 0xFF) {
                    break;
                }
                i += 1;
            }
        }
    }
}

/// Rec. 601 luma of an RGB image, `Y = round(0.299 R + 0.587 G + 0.114 B)`.
pub fn luma601(rgb: &image::RgbImage) -> image::GrayImage {
    let (w, h) = rgb.dimensions();
    let mut out = image::GrayImage::new(w, h);
    for (o, p) in out.pixels_mut().zip(rgb.pixels()) {
        let [r, g, b] = p.0.map(u32::from);
        o[0] = ((299 * r + 587 * g + 114 * b + 500) / 1000) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jpeg_completeness() {
        // SOI, a DQT-like segment, SOS header, entropy data with stuffing, EOI.
        let mut j = vec![0xFF, 0xD8, 0xFF, 0xDB, 0x00, 0x04, 1, 2];
        j.extend_from_slice(&[
            0xFF, 0xDA, 0x00, 0x03, 0, 0x12, 0xFF, 0x00, 0x34, 0xFF, 0xD0, 7,
        ]);
        let complete = [j.clone(), vec![0xFF, 0xD9]].concat();
        assert_eq!(jpeg_is_complete(&complete), Ok(()));
        for cut in 3..complete.len() - 1 {
            let e = jpeg_is_complete(&complete[..cut]).unwrap_err();
            assert!(e.contains("truncated JPEG"), "cut at {cut}: {e}");
        }
    }
}
