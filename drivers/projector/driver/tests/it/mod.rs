mod common;
mod faults;
#[cfg(feature = "hardware-tests")]
mod hardware;
mod patterns;
mod sim;
