//! Rendering allocates nothing per frame in the steady state (all per-frame state is on the
//! stack; the image buffer is the caller's).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use tagloop::camera::{CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::params;

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_rendering_does_not_allocate() {
    let cam: CameraParams = params::load_embedded("camera.toml").unwrap();
    let target: TargetParams = params::load_embedded("target.toml").unwrap();
    let r = Renderer::new(&cam, &target, 1).unwrap();
    let mut img = r.new_image();
    let tp = TargetPose::at(0.0, 0.0, 0.3);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let frame = |i: u64, img: &mut image::GrayImage| {
        let q = QuadPose::at(
            nalgebra::Vector3::new(0.01 * i as f64, 0.2, -3.0),
            [0.02, -0.01, 0.1 * i as f64],
        )
        .moving(nalgebra::Vector3::new(1.0, 0.0, 0.0), [0.3, 0.0, 0.2]);
        r.render_into(&q, &tp, i, img).unwrap();
    };
    // From inside the pool (how a pipeline stage runs): no allocation at all.
    let inside = pool.install(|| {
        for i in 0..5 {
            frame(i, &mut img);
        }
        let before = ALLOCS.load(Ordering::Relaxed);
        for i in 5..65 {
            frame(i, &mut img);
        }
        ALLOCS.load(Ordering::Relaxed) - before
    });
    eprintln!("allocations over 60 frames inside the pool: {inside}");
    // From outside the pool each call injects one job into rayon's queue.
    let outside = pool.install(|| 0) + {
        let before = ALLOCS.load(Ordering::Relaxed);
        for i in 65..125 {
            pool.install(|| frame(i, &mut img));
        }
        ALLOCS.load(Ordering::Relaxed) - before
    };
    eprintln!("allocations over 60 frames from outside the pool: {outside}");
    assert_eq!(inside, 0);
    // Rayon's injector queue allocates one block per ~63 jobs injected from outside its
    // threads (measured: 1 over 100 calls); the renderer itself adds nothing.
    assert!(outside <= 2, "{outside}");
}
