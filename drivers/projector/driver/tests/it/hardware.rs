//! Against a real DLPC350 (feature `hardware-tests`): start-up and status only, nothing that
//! changes what the projector shows.

use coax_projector::{DriverConfig, UsbDlpc350};

#[test]
fn hardware_reads_version_and_status() {
    let mut p = UsbDlpc350::open(DriverConfig::default()).unwrap();
    let info = p.connect().unwrap().clone();
    println!("{info}");
    let st = p.status().unwrap();
    assert!(st.hw.init_done(), "{:?}", st.hw.errors());
}
