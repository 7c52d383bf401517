//! The frame buffers the render source fills and the detector reads, reused frame after frame.

use crossbeam_channel::{unbounded, Receiver, Sender};
use image::GrayImage;

/// A pool of frame buffers: images come back when the frame that holds them is dropped.
#[derive(Debug, Clone)]
pub struct ImagePool {
    width: u32,
    height: u32,
    back_tx: Sender<GrayImage>,
    back_rx: Receiver<GrayImage>,
}

impl ImagePool {
    /// An empty pool of `width x height` buffers (allocated on first [`ImagePool::take`]).
    pub fn new(width: u32, height: u32) -> Self {
        let (back_tx, back_rx) = unbounded();
        Self {
            width,
            height,
            back_tx,
            back_rx,
        }
    }

    /// A free buffer (contents unspecified), allocating only when none is free.
    pub fn take(&self) -> PooledImage {
        let img = self
            .back_rx
            .try_recv()
            .unwrap_or_else(|_| GrayImage::new(self.width, self.height));
        PooledImage {
            img: Some(img),
            back: self.back_tx.clone(),
        }
    }

    /// Buffers waiting for reuse.
    pub fn free(&self) -> usize {
        self.back_rx.len()
    }
}

/// An image from an [`ImagePool`]; returns to the pool on drop.
#[derive(Debug)]
pub struct PooledImage {
    img: Option<GrayImage>,
    back: Sender<GrayImage>,
}

impl std::ops::Deref for PooledImage {
    type Target = GrayImage;
    fn deref(&self) -> &GrayImage {
        // Invariant: `img` is `Some` until drop.
        self.img.as_ref().expect("pooled image present until drop")
    }
}

impl std::ops::DerefMut for PooledImage {
    fn deref_mut(&mut self) -> &mut GrayImage {
        self.img.as_mut().expect("pooled image present until drop")
    }
}

impl Drop for PooledImage {
    fn drop(&mut self) {
        if let Some(img) = self.img.take() {
            // The pool may be gone at shutdown; then the buffer is simply freed.
            let _ = self.back.send(img);
        }
    }
}
