//! What every node binary does around its logic: logging to stderr with one filter syntax, a
//! tokio runtime, and the exit status (0 after a clean stop, 1 with the error printed).

use std::process::ExitCode;

/// Default log filter of Coax binaries (zenoh's own chatter at warn).
pub const DEFAULT_LOG: &str = "info,zenoh=warn,zenoh_transport=warn";

/// Log to stderr: `RUST_LOG` if set, else `filter` (tracing `EnvFilter` syntax).
pub fn init_logging(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .or_else(|_| tracing_subscriber::EnvFilter::try_new(filter))
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // a second init (in-process launches, tests) keeps the first subscriber
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}

/// Keep freed large buffers in the process's heap instead of handing them back to the kernel.
///
/// A node allocates a few buffers of megabytes per message (a 4.5 MB raw frame decoded, a cloud
/// encoded). glibc serves those from fresh `mmap`s and unmaps them on free, so every message
/// paid a page fault per 4 KiB on first touch and a `munmap`: about a sixth of the whole live
/// pipeline's CPU at 100 raw frames/s (`perf` of `coax bench live`). With the thresholds fixed
/// above the largest message, the same memory is reused from message to message. Call it first
/// in `main`, before any thread starts. A no-op outside glibc.
pub fn keep_large_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[allow(unsafe_code)]
    // SAFETY: mallopt only sets allocator parameters; called before any other thread exists.
    unsafe {
        // 32 MiB is glibc's upper limit for the mmap threshold (above the 8.9 MB cloud of a 1024×544 NIR image); freed
        // memory is returned to the kernel only once 256 MiB of it sit at the heap's top.
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

/// A multi-threaded tokio runtime with `workers` threads (signals, timers and I/O enabled).
pub fn runtime(workers: usize) -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().worker_threads(workers.max(1)).enable_all().build()
}

/// The exit status of a node's run: the error chain printed as `NAME: error: …` and 1, else 0.
pub fn exit_code<E: std::fmt::Debug + std::fmt::Display>(name: &str, result: Result<(), E>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // `{:#}` prints anyhow's whole chain on one line; plain errors print as Display
            eprintln!("{name}: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The body of a node binary's `main`: logging with `log`, a runtime of `workers` threads, the
/// node's future, the exit status.
pub fn node_main<E, F>(name: &str, log: &str, workers: usize, node: impl FnOnce() -> F) -> ExitCode
where
    E: std::fmt::Debug + std::fmt::Display,
    F: std::future::Future<Output = Result<(), E>>,
{
    keep_large_buffers();
    init_logging(log);
    match runtime(workers) {
        Ok(rt) => exit_code(name, rt.block_on(node())),
        Err(e) => exit_code(name, Err(e)),
    }
}
