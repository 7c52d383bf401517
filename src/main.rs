//! The `tagloop` command line: a thin shell over the library. Each subcommand lives in
//! `src/cli/<name>.rs`, parses its arguments, calls the library and prints.

use clap::Parser;

mod cli;

/// Exit status of a command whose standard output was closed under it (`tagloop ... | head`):
/// 128 + SIGPIPE, what a shell reports for a tool the signal ended.
const BROKEN_PIPE_EXIT: u8 = 141;

/// Whether a panic's payload is `println!` finding its reader gone (any other failure to
/// print, e.g. a full disk under a redirect, stays a panic).
fn is_broken_pipe(payload: &(dyn std::any::Any + Send)) -> bool {
    let msg = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied());
    msg.is_some_and(|m| m.starts_with("failed printing to stdout") && m.contains("Broken pipe"))
}

/// Keeps the C library's and the renderer's per-frame buffers in the heap (Linux, glibc).
/// By default glibc serves each block over 128 KiB (every detector image buffer, a frame's
/// pixels) with its own `mmap` and returns it on `free`, and it trims freed heap above
/// 128 KiB, so every frame faults its buffers in again: about 4 % of a Monte Carlo batch's
/// CPU time, in the kernel. With these thresholds a freed buffer is reused by the next frame;
/// the process keeps at most its peak working set, which the next frame needs anyway.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_frame_buffers_in_heap() {
    // glibc refuses an mmap threshold above 32 MiB on 64-bit targets (HEAP_MAX_SIZE / 2).
    const MMAP_THRESHOLD_BYTES: libc::c_int = 32 << 20;
    const TRIM_THRESHOLD_BYTES: libc::c_int = 256 << 20;
    // Heap growth in steps of 64 MiB instead of the block's size: fewer `brk` calls while a
    // run's logs grow.
    const TOP_PAD_BYTES: libc::c_int = 64 << 20;
    // SAFETY: mallopt only changes allocator thresholds; it is called before any thread
    // starts. A refused value (return 0) leaves glibc's default, which is only slower.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES);
        libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES);
        libc::mallopt(libc::M_TOP_PAD, TOP_PAD_BYTES);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_frame_buffers_in_heap() {}

fn main() -> std::process::ExitCode {
    keep_frame_buffers_in_heap();
    // Rust ignores SIGPIPE, so a closed pipe makes `println!` panic; a reader that stops
    // early is not an error of the command: it ends quietly, as other tools do. (SIGPIPE stays
    // ignored: a MAVLink TCP peer that goes away is an error to report, not a signal.)
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !is_broken_pipe(info.payload()) {
            default_hook(info);
        }
    }));
    let args = cli::Cli::parse();
    match std::panic::catch_unwind(|| cli::run(args)) {
        Ok(Ok(code)) => code,
        Ok(Err(e)) => {
            eprintln!("error: {}", cli::error_message(&e));
            std::process::ExitCode::from(1)
        }
        Err(panic) if is_broken_pipe(panic.as_ref()) => {
            std::process::ExitCode::from(BROKEN_PIPE_EXIT)
        }
        Err(panic) => std::panic::resume_unwind(panic),
    }
}
