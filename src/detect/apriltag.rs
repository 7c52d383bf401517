//! Safe wrapper over the AprilTag 3.4.5 C library (`apriltag-sys` 0.4, built from its bundled
//! source and linked statically: see `.cargo/config.toml`).
//!
//! The wrapper owns one `apriltag_detector_t`, created once, and holds one family with its
//! decoding table, which the detectors made from one [`FamilyTables`] share. Per frame it
//! points an `image_u8_t` header at the caller's pixels (no copy; a ROI is the same buffer
//! with an offset and the full stride), runs the detector, copies the detections out and
//! frees the library's list. The one exception: with `quad_decimate <= 1` and a non-zero
//! `quad_sigma` the library blurs its input in place, so then the frame is first copied into a
//! buffer owned by the wrapper (allocated once, reused).

use super::{AprilTagSettings, Backend, DetectError, GrayView, RawDetection};
use apriltag_sys as sys;
use std::ptr::NonNull;

/// A tag family object of the C library with its matching destructor.
struct Family {
    ptr: NonNull<sys::apriltag_family_t>,
    destroy: unsafe extern "C" fn(*mut sys::apriltag_family_t),
}

impl Family {
    fn new(name: &str) -> Result<Self, DetectError> {
        type Create = unsafe extern "C" fn() -> *mut sys::apriltag_family_t;
        type Destroy = unsafe extern "C" fn(*mut sys::apriltag_family_t);
        let (create, destroy): (Create, Destroy) = match name {
            "tag36h11" => (sys::tag36h11_create, sys::tag36h11_destroy),
            "tag25h9" => (sys::tag25h9_create, sys::tag25h9_destroy),
            "tag16h5" => (sys::tag16h5_create, sys::tag16h5_destroy),
            other => {
                return Err(DetectError::UnknownFamily {
                    family: other.to_string(),
                    backend: "apriltag",
                    known: super::FAMILIES.join(", "),
                })
            }
        };
        // SAFETY: the family constructors take no input and return a heap object or NULL.
        let ptr = NonNull::new(unsafe { create() }).ok_or_else(|| DetectError::Backend {
            backend: "apriltag",
            message: format!("{name}_create returned NULL"),
        })?;
        Ok(Self { ptr, destroy })
    }
}

impl Drop for Family {
    fn drop(&mut self) {
        // SAFETY: created by the matching constructor, destroyed once.
        unsafe { (self.destroy)(self.ptr.as_ptr()) }
    }
}

/// A family with the library's decoding table for `bits_corrected` built (about 19 MB and
/// 7 ms for tag36h11 with 2 bits), which detectors share: the library only reads it while
/// decoding. Detectors created through one [`FamilyTables`] (the runs of a batch) build it
/// once.
pub struct FamilyTable {
    family: Family,
    name: String,
    bits_corrected: u32,
}

// SAFETY: after `new` the family and its table are only read (by `apriltag_detector_detect`
// of the detectors using it, from any thread) until `drop`, which runs once no detector
// holds it (every holder keeps an `Arc`).
unsafe impl Send for FamilyTable {}
unsafe impl Sync for FamilyTable {}

impl FamilyTable {
    /// The family `name` with its table for `bits_corrected` bits.
    pub fn new(name: &str, bits_corrected: u32) -> Result<Self, DetectError> {
        let family = Family::new(name)?;
        // The table is built by adding the family to a detector; the detector is then let go
        // of without it (a detector frees the tables of its families when destroyed).
        let td = new_detector()?;
        // SAFETY: valid detector and family; `detach_families` empties the detector's list
        // before it is destroyed, so the table stays with the family.
        unsafe {
            sys::apriltag_detector_add_family_bits(
                td.as_ptr(),
                family.ptr.as_ptr(),
                bits_corrected as i32,
            );
            detach_families(td);
            sys::apriltag_detector_destroy(td.as_ptr());
        }
        Ok(Self {
            family,
            name: name.to_string(),
            bits_corrected,
        })
    }
}

impl Drop for FamilyTable {
    fn drop(&mut self) {
        // The library frees a family's table through a detector that holds the family.
        if let Ok(td) = new_detector() {
            // SAFETY: the family already has its table, so adding it builds nothing; the
            // detector's destruction frees the table and leaves the family to `Family`'s drop.
            unsafe {
                sys::apriltag_detector_add_family_bits(
                    td.as_ptr(),
                    self.family.ptr.as_ptr(),
                    self.bits_corrected as i32,
                );
                sys::apriltag_detector_destroy(td.as_ptr());
            }
        }
    }
}

/// Family tables shared by the detectors made through clones of one value (the runs of a
/// batch); each `(family, bits_corrected)` is built once, on first use.
#[derive(Clone, Default)]
pub struct FamilyTables {
    tables: std::sync::Arc<std::sync::Mutex<Vec<std::sync::Arc<FamilyTable>>>>,
}

impl std::fmt::Debug for FamilyTables {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.tables.lock().map_or(0, |t| t.len());
        f.debug_struct("FamilyTables").field("built", &n).finish()
    }
}

impl FamilyTables {
    /// No tables yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The table of `name` for `bits_corrected`, built now if no detector of these tables
    /// used it yet.
    pub fn get(
        &self,
        name: &str,
        bits_corrected: u32,
    ) -> Result<std::sync::Arc<FamilyTable>, DetectError> {
        // A panic while building leaves the list as it was: the lock's poison is ignored.
        let mut tables = self.tables.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(t) = tables
            .iter()
            .find(|t| t.name == name && t.bits_corrected == bits_corrected)
        {
            return Ok(t.clone());
        }
        let t = std::sync::Arc::new(FamilyTable::new(name, bits_corrected)?);
        tables.push(t.clone());
        Ok(t)
    }
}

/// A new C detector object.
fn new_detector() -> Result<NonNull<sys::apriltag_detector_t>, DetectError> {
    // SAFETY: no input; returns a heap object or NULL.
    NonNull::new(unsafe { sys::apriltag_detector_create() }).ok_or_else(|| DetectError::Backend {
        backend: "apriltag",
        message: "apriltag_detector_create returned NULL".into(),
    })
}

/// Empties the detector's family list without freeing the families' tables (what
/// `zarray_clear` does), so that destroying the detector leaves them to their owner.
///
/// # Safety
/// `td` is a valid detector.
unsafe fn detach_families(td: NonNull<sys::apriltag_detector_t>) {
    let list = (*td.as_ptr()).tag_families;
    if let Some(list) = list.as_mut() {
        list.size = 0;
    }
}

/// A tag id and its four corners `[[x, y]; 4]`.
pub type IdCorners = (u32, [[f64; 2]; 4]);

/// The AprilTag detector (one C detector object, one family).
pub struct AprilTag {
    td: NonNull<sys::apriltag_detector_t>,
    /// The family and its decoding table, perhaps shared with other detectors: held while
    /// `td` points into it (Drop below detaches it before destroying the detector).
    _family: std::sync::Arc<FamilyTable>,
    max_hamming: u32,
    offset_px: f64,
    /// Copy of the frame when the library would otherwise modify the caller's pixels.
    scratch: Vec<u8>,
    copy_input: bool,
    /// `quad_decimate` as the library applies it (for the input size check).
    decimate: f32,
}

/// Smallest side, px, of the image the library's quad detection runs on (after
/// decimation). Measured with the guard lowered to 1 (`detect --decimate 1|2` on black PNGs
/// of 1-100 x 1-8 px after decimation): the library segfaults in `gradient_clusters` on every
/// image 1 or 2 px tall after decimation, whatever its width (so 1-4 px tall at the default
/// `quad_decimate` 2), and runs on 3 px; width 1 runs. 8 per side leaves a margin for other
/// settings (blur, thread split) and is far below any image that can hold a tag.
pub const MIN_DECIMATED_SIDE_PX: u32 = 8;

/// The size of the image the library's quad detection sees after `quad_decimate`
/// (`image_u8_decimate`: 1.5 keeps 2 of every 3 pixels, other factors are truncated to an
/// integer `f` and keep `1 + (n - 1) / f`).
pub(crate) fn decimated_size(width: u32, height: u32, decimate: f32) -> (u32, u32) {
    if decimate <= 1.0 {
        (width, height)
    } else if decimate == 1.5 {
        (width / 3 * 2, height / 3 * 2)
    } else {
        let f = (decimate as u32).max(1);
        (
            1 + width.saturating_sub(1) / f,
            1 + height.saturating_sub(1) / f,
        )
    }
}

/// Whether the C library can take a `width x height` image at decimation `decimate`:
/// at least [`MIN_DECIMATED_SIDE_PX`] per side after decimation and at most
/// [`crate::limits::MAX_IMAGE_SIDE_PX`] (the library asserts `< 32768`).
pub(crate) fn check_size(width: u32, height: u32, decimate: f32) -> Result<(), DetectError> {
    super::check_max_side("apriltag", width, height)?;
    let (dw, dh) = decimated_size(width, height, decimate);
    if dw < MIN_DECIMATED_SIDE_PX || dh < MIN_DECIMATED_SIDE_PX {
        // The smallest original side that decimates to the minimum.
        let min_side = (1..=64 * MIN_DECIMATED_SIDE_PX)
            .find(|&n| {
                let (a, _) = decimated_size(n, n, decimate);
                a >= MIN_DECIMATED_SIDE_PX
            })
            .unwrap_or(MIN_DECIMATED_SIDE_PX);
        return Err(DetectError::ImageTooSmall {
            backend: "apriltag",
            width,
            height,
            min_width: min_side,
            min_height: min_side,
            why: format!(
                "{dw}x{dh} after quad_decimate {decimate}; the library needs >= {MIN_DECIMATED_SIDE_PX} px per side"
            ),
        });
    }
    Ok(())
}

// SAFETY: the detector and family are owned exclusively by this value and only used through
// `&mut self`; the C objects hold no thread-local state (the worker pool's threads are
// internal to each call).
unsafe impl Send for AprilTag {}

impl AprilTag {
    /// Creates the detector for `family` with the given settings.
    pub fn new(family: &str, s: &AprilTagSettings) -> Result<Self, DetectError> {
        Self::with_tables(family, s, &FamilyTables::new())
    }

    /// [`AprilTag::new`] with the family's decoding table from `tables` (built there on
    /// first use and shared with the other detectors made from them).
    pub fn with_tables(
        family: &str,
        s: &AprilTagSettings,
        tables: &FamilyTables,
    ) -> Result<Self, DetectError> {
        let family = tables.get(family, s.bits_corrected)?;
        let td = new_detector()?;
        // SAFETY: `td` and the family are valid; the family already has its table for
        // `bits_corrected`, so the library only adds it to the detector's list. `me` holds the
        // family until after the detector is destroyed (see Drop).
        unsafe {
            sys::apriltag_detector_add_family_bits(
                td.as_ptr(),
                family.family.ptr.as_ptr(),
                s.bits_corrected as i32,
            );
        }
        let mut me = Self {
            td,
            _family: family,
            max_hamming: s.max_hamming,
            offset_px: s.offset_px,
            scratch: Vec::new(),
            copy_input: false,
            decimate: 1.0,
        };
        me.configure(s);
        Ok(me)
    }

    /// Applies detector settings (decimation, sigma, threads, edge refinement...); the family
    /// and its decoding tables stay.
    pub(crate) fn configure(&mut self, s: &AprilTagSettings) {
        // SAFETY: `td` is valid and exclusively ours.
        let td = unsafe { self.td.as_mut() };
        td.nthreads = s.nthreads.max(1) as i32;
        td.quad_decimate = s.quad_decimate.max(1.0);
        self.decimate = td.quad_decimate;
        td.quad_sigma = s.quad_sigma;
        td.refine_edges = s.refine_edges;
        td.decode_sharpening = s.decode_sharpening;
        td.debug = false;
        self.max_hamming = s.max_hamming;
        self.offset_px = s.offset_px;
        // The library blurs `im_orig` in place when it does not decimate (kernel > 1 px).
        let ksz = (4.0 * s.quad_sigma.abs()) as i32 | 1;
        self.copy_input = s.quad_decimate <= 1.0 && s.quad_sigma != 0.0 && ksz > 1;
    }

    /// Runs the library and calls `f` with each raw detection (library convention: top-left
    /// pixel centre at (0.5, 0.5)), in the library's order.
    fn run<F: FnMut(&sys::apriltag_detection_t)>(
        &mut self,
        img: &GrayView,
        mut f: F,
    ) -> Result<(), DetectError> {
        let (w, h, stride) = (img.width(), img.height(), img.stride());
        // Every image reaches the library through here: refuse what would crash it.
        check_size(w, h, self.decimate)?;
        let buf: *mut u8 = if self.copy_input {
            let row = w as usize;
            self.scratch.resize(row * h as usize, 0);
            for y in 0..h as usize {
                let src = &img.data()[y * stride as usize..y * stride as usize + row];
                self.scratch[y * row..(y + 1) * row].copy_from_slice(src);
            }
            self.scratch.as_mut_ptr()
        } else {
            // The library only reads its input unless it blurs in place (handled above).
            img.data().as_ptr() as *mut u8
        };
        let stride = if self.copy_input { w } else { stride };
        let mut im = sys::image_u8_t {
            width: w as i32,
            height: h as i32,
            stride: stride as i32,
            buf,
        };
        // SAFETY: `im` describes `h` rows of `stride` bytes inside a live buffer (checked by
        // GrayView::new / crop); the detector is valid. The returned zarray holds
        // `apriltag_detection_t*` and is freed with apriltag_detections_destroy.
        unsafe {
            let dets = sys::apriltag_detector_detect(self.td.as_ptr(), &mut im);
            if dets.is_null() {
                return Err(DetectError::Backend {
                    backend: "apriltag",
                    message: "apriltag_detector_detect returned NULL".into(),
                });
            }
            let n = (*dets).size.max(0) as usize;
            let data = (*dets).data as *const *const sys::apriltag_detection_t;
            for i in 0..n {
                let det = *data.add(i);
                if let Some(det) = det.as_ref() {
                    f(det);
                }
            }
            sys::apriltag_detections_destroy(dets);
        }
        Ok(())
    }

    /// The library's raw corners exactly as it returns them (its own pixel convention), for
    /// regression tests against its reference output.
    pub fn detect_library_raw(&mut self, img: &GrayView) -> Result<Vec<IdCorners>, DetectError> {
        let mut out = Vec::new();
        self.run(img, |d| out.push((d.id as u32, d.p)))?;
        Ok(out)
    }
}

impl Backend for AprilTag {
    fn name(&self) -> &'static str {
        "apriltag"
    }

    fn check_input(&self, width: u32, height: u32) -> Result<(), DetectError> {
        check_size(width, height, self.decimate)
    }

    fn detect_raw(
        &mut self,
        img: &GrayView,
        _full_size: (u32, u32),
        out: &mut Vec<RawDetection>,
    ) -> Result<(), DetectError> {
        let (off, max_hamming) = (self.offset_px, self.max_hamming);
        // `run` checks the size again (also for `detect_library_raw`).
        self.run(img, |d| {
            if d.id < 0 || d.hamming < 0 || d.hamming as u32 > max_hamming {
                return;
            }
            let corners = d.p.map(|p| [p[0] + off, p[1] + off]);
            out.push(RawDetection {
                id: d.id as u32,
                corners,
                center: Some([d.c[0] + off, d.c[1] + off]),
                margin: d.decision_margin as f64,
            });
        })
    }
}

impl Drop for AprilTag {
    fn drop(&mut self) {
        // SAFETY: the detector is ours; its family list is emptied first so that destroying
        // it leaves the (perhaps shared) table to `FamilyTable`, dropped after this.
        unsafe {
            detach_families(self.td);
            sys::apriltag_detector_destroy(self.td.as_ptr());
        }
    }
}

/// The canonical image of tag `id` of `family` as the C library draws it
/// (`apriltag_to_image`): `total_width` cells square, one pixel per cell, row 0 at the top,
/// including the white quiet ring for families with a normal border. `None` for an unknown
/// family or id.
pub fn tag_image(family: &str, id: u32) -> Option<image::GrayImage> {
    let fam = Family::new(family).ok()?;
    // SAFETY: valid family; `ncodes` bounds the id; the returned image is freed below.
    unsafe {
        if id >= fam.ptr.as_ref().ncodes {
            return None;
        }
        let im = sys::apriltag_to_image(fam.ptr.as_ptr(), id);
        let im = NonNull::new(im)?;
        let r = im.as_ref();
        let (w, h, s) = (
            r.width.max(0) as u32,
            r.height.max(0) as u32,
            r.stride as usize,
        );
        let mut out = image::GrayImage::new(w, h);
        for y in 0..h as usize {
            for x in 0..w as usize {
                out.put_pixel(x as u32, y as u32, image::Luma([*r.buf.add(y * s + x)]));
            }
        }
        sys::image_u8_destroy(im.as_ptr());
        Some(out)
    }
}

/// Side of the tag's black border square in cells of [`tag_image`] (`width_at_border`), and
/// the full width including the quiet ring (`total_width`).
pub(crate) fn family_widths(family: &str) -> Option<(u32, u32)> {
    let fam = Family::new(family).ok()?;
    // SAFETY: valid family.
    let f = unsafe { fam.ptr.as_ref() };
    Some((f.width_at_border as u32, f.total_width as u32))
}

// ----- the library's own baseline JPEG decoder (common/pjpeg.c), to its luma channel -----

#[repr(C)]
struct PjpegComponent {
    width: u32,
    height: u32,
    stride: u32,
    data: *mut u8,
    id: u8,
    hv: u8,
    scalex: u8,
    scaley: u8,
    tq: u8,
    tda: u8,
}

#[repr(C)]
struct Pjpeg {
    error: i32,
    width: u32,
    height: u32,
    ncomponents: i32,
    components: *mut PjpegComponent,
}

extern "C" {
    // common/pjpeg.h, compiled into the same static library by apriltag-sys.
    fn pjpeg_create_from_buffer(
        buf: *mut u8,
        buflen: i32,
        flags: u32,
        error: *mut i32,
    ) -> *mut Pjpeg;
    fn pjpeg_destroy(pj: *mut Pjpeg);
}

/// Rewrites a JPEG for the library's decoder, or `None` when that decoder should not see it:
/// keeps SOI, DQT, DHT, DRI, baseline SOF0 and everything from the first SOS on; drops APPn
/// and COM segments (the decoder prints a line to stdout for each APPn it does not know);
/// declines non-baseline SOFs, other markers, CMYK and Adobe-RGB (APP14 transform 0) files,
/// whose first component is not luma.
fn baseline_for_pjpeg(bytes: &[u8]) -> Option<Vec<u8>> {
    if bytes.len() < 4 || bytes.len() > i32::MAX as usize || bytes[0..2] != [0xFF, 0xD8] {
        return None;
    }
    let mut out = Vec::with_capacity(bytes.len());
    out.extend_from_slice(&bytes[0..2]);
    let mut i = 2;
    let mut adobe_rgb = false;
    let mut ncomp = 0u8;
    loop {
        if i + 4 > bytes.len() || bytes[i] != 0xFF {
            return None;
        }
        let marker = bytes[i + 1];
        if marker == 0xFF {
            i += 1; // fill byte
            continue;
        }
        let len = u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]) as usize;
        if len < 2 || i + 2 + len > bytes.len() {
            return None;
        }
        let seg = &bytes[i..i + 2 + len];
        match marker {
            0xDB | 0xC4 | 0xDD => out.extend_from_slice(seg),
            0xC0 => {
                ncomp = *seg.get(9)?;
                out.extend_from_slice(seg);
            }
            0xEE => {
                // Adobe APP14: "Adobe", version(2), flags0(2), flags1(2), transform(1).
                let p = &seg[4..];
                if p.len() >= 12 && &p[0..5] == b"Adobe" && p[11] == 0 {
                    adobe_rgb = true;
                }
            }
            0xE0..=0xEF | 0xFE => {}
            0xDA => {
                if ncomp == 0 || ncomp == 4 || (adobe_rgb && ncomp == 3) {
                    return None;
                }
                out.extend_from_slice(&bytes[i..]);
                return Some(out);
            }
            _ => return None,
        }
        i += 2 + len;
    }
}

/// Decodes a baseline JPEG with the AprilTag library's decoder and returns its Y (luma)
/// channel, exactly the pixels the library's own regression test feeds the detector. `None`
/// when the file is not a plain baseline YCbCr/grey JPEG or the decoder rejects it (the
/// caller then uses another decoder).
///
/// Not for users' files: on damaged entropy data the C decoder prints to stdout (a truncated
/// file is declined here, see [`super::jpeg_is_complete`], but not every damage can be seen
/// before decoding). [`super::load_gray`] decodes with the `image` crate instead.
pub fn decode_jpeg_luma(bytes: &[u8]) -> Option<image::GrayImage> {
    super::jpeg_is_complete(bytes).ok()?;
    let mut buf = baseline_for_pjpeg(bytes)?;
    let mut err = 0i32;
    // SAFETY: `buf` is live for the call; the result is checked and freed below.
    unsafe {
        let pj = pjpeg_create_from_buffer(buf.as_mut_ptr(), buf.len() as i32, 0, &mut err);
        let pj = NonNull::new(pj)?;
        let out = (|| {
            let p = pj.as_ref();
            if err != 0 || p.ncomponents < 1 || p.components.is_null() {
                return None;
            }
            let c = &*p.components;
            if c.data.is_null()
                || c.width < p.width
                || c.height < p.height
                || c.stride < p.width
                || p.width == 0
                || p.height == 0
            {
                return None;
            }
            let mut img = image::GrayImage::new(p.width, p.height);
            for y in 0..p.height as usize {
                let row =
                    std::slice::from_raw_parts(c.data.add(y * c.stride as usize), p.width as usize);
                let w = p.width as usize;
                img.as_mut()[y * w..(y + 1) * w].copy_from_slice(row);
            }
            Some(img)
        })();
        pjpeg_destroy(pj.as_ptr());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tag_image_has_black_border_and_white_ring() {
        let img = tag_image("tag36h11", 0).unwrap();
        let (wb, tw) = family_widths("tag36h11").unwrap();
        assert_eq!((wb, tw), (8, 10));
        assert_eq!(img.dimensions(), (10, 10));
        // Outer ring white, next ring black.
        assert_eq!(img.get_pixel(0, 0)[0], 255);
        assert_eq!(img.get_pixel(1, 1)[0], 0);
        assert_eq!(img.get_pixel(8, 4)[0], 0);
        assert!(tag_image("tag36h11", 100_000).is_none());
        assert!(tag_image("nope", 0).is_none());
    }

    #[test]
    fn rejects_garbage_jpeg() {
        assert!(decode_jpeg_luma(b"not a jpeg").is_none());
        assert!(decode_jpeg_luma(&[0xFF, 0xD8, 0xFF, 0xD9, 0, 0]).is_none());
    }
}
