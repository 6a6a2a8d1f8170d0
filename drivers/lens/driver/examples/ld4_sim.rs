//! Serves a simulated LD4 on a pseudo-terminal until killed, printing the port path, so that
//! anything that opens a serial port (the hardware tests, a terminal program, another driver)
//! can talk to it:
//!
//! ```text
//! cargo run --release -p coax-lens --example ld4_sim
//! COAX_LENS_PORT=<printed path> cargo test --release -p coax-lens --features hardware-tests hardware
//! ```

#[cfg(unix)]
fn main() -> Result<(), coax_lens::Error> {
    use coax_lens::MonotonicClock;
    use coax_lens::sim::{PtySimDevice, SimDevice, SimLensConfig};

    let device = SimDevice::new(SimLensConfig::default(), MonotonicClock::shared())?;
    let sim = PtySimDevice::spawn(device)?;
    println!("{}", sim.path().display());
    loop {
        std::thread::sleep(std::time::Duration::from_secs(3600));
    }
}

#[cfg(not(unix))]
fn main() {
    eprintln!("the pseudo-terminal simulator needs a Unix system");
}
