//! Bench tools for the devices, like the vendors' own utilities: `coax projector`, `coax lens`
//! and `coax devices` (GigE Vision cameras through `coax-gige`). Each prints what it read back from the device; the work is the driver
//! crates' (`coax-projector`, `coax-lens`), `--sim` swaps in their simulated devices.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use coax_lens::sim::{SimDevice, SimLensConfig};
use coax_lens::{Connector as LensConnector, LensDriver, PortTarget, SerialConnector};
use coax_projector::patterns::{DmdMapping, PatternBank, render_images};
use coax_projector::protocol::{ExposurePeriod, LedSelect, USB_PID, USB_VID};
use coax_projector::sim::{SimConfig, SimDlpc350};
use coax_projector::{Connector as ProjectorConnector, Dlpc350, DriverConfig, SequenceProgram, UsbConnector};
use coax_sim::SensorConfig;
use std::path::PathBuf;

/// `coax projector`.
#[derive(Debug, Args)]
pub struct ProjectorArgs {
    /// Talk to a simulated DLPC350 instead of the USB device 0451:6401.
    #[arg(long)]
    sim: bool,
    /// Sensor config the patterns come from.
    #[arg(long, default_value = "config/sensor.toml")]
    sensor: PathBuf,
    #[command(subcommand)]
    command: ProjectorCommand,
}

/// What to do with the projector.
#[derive(Debug, Subcommand)]
pub enum ProjectorCommand {
    /// Firmware versions and flash-image count.
    Info,
    /// Status registers, display mode, sequence state, exposure.
    Status,
    /// Program and start one pattern's phase shifts as a repeating sequence (its images are
    /// expected in flash from --first-image on, as the node expects them).
    Pattern {
        /// pattern name from the sensor config (e.g. sine_near)
        name: String,
        /// exposure = frame period per shift, µs
        #[arg(long, default_value_t = 10_000)]
        exposure_us: u32,
        /// LED channel lighting the NIR emitter: red, green or blue
        #[arg(long, default_value = "blue")]
        led: String,
        /// LED level 0–255
        #[arg(long, default_value_t = 128)]
        led_level: u8,
        /// flash image where the sensor's pattern images start
        #[arg(long, default_value_t = 0)]
        first_image: u8,
        /// also write the pattern's rendered 24-bit flash images as PNG files into this folder
        #[arg(long)]
        write_images: Option<PathBuf>,
    },
}

/// `coax lens`.
#[derive(Debug, Args)]
pub struct LensArgs {
    /// Serial port of the Lens Driver 4 (or `find`: the one USB serial port that looks like it).
    #[arg(long, default_value = "find")]
    port: String,
    /// Talk to a simulated LD4 instead.
    #[arg(long)]
    sim: bool,
    #[command(subcommand)]
    command: LensCommand,
}

/// What to do with the lens.
#[derive(Debug, Subcommand)]
pub enum LensCommand {
    /// Firmware, serial number, maximum current, focal-power range.
    Info,
    /// Focal power read back, dpt.
    GetPower,
    /// Set the focal power (range-checked, confirmed by read-back), dpt.
    SetPower {
        /// focal power, dpt
        #[arg(allow_hyphen_values = true)]
        dpt: f64,
    },
    /// Current read back, mA.
    GetCurrent,
    /// Switch to current mode and set the current, mA (confirmed by read-back).
    SetCurrent {
        /// current, mA
        #[arg(allow_hyphen_values = true)]
        ma: f64,
    },
    /// Lens temperature, °C.
    Temperature,
}

/// `coax projector …`.
pub fn projector(a: ProjectorArgs) -> Result<()> {
    if a.sim {
        let device = SimDlpc350::new(SimConfig::default(), coax_projector::MonotonicClock::shared());
        run_projector(Dlpc350::new(device.connector(), DriverConfig::default())?, &a)
    } else {
        run_projector(Dlpc350::new(UsbConnector::new(), DriverConfig::default())?, &a)
    }
}

fn run_projector<C: ProjectorConnector>(mut p: Dlpc350<C>, a: &ProjectorArgs) -> Result<()> {
    let info = p.connect().context("projector")?.clone();
    match &a.command {
        ProjectorCommand::Info => {
            println!("device: {}", info.device);
            println!("firmware: {}", info.version);
            println!("flash images: {}", info.flash_images);
        }
        ProjectorCommand::Status => print_status(&mut p)?,
        ProjectorCommand::Pattern { name, exposure_us, led, led_level, first_image, write_images } => {
            let sensor = SensorConfig::from_toml_file(&a.sensor)
                .with_context(|| format!("sensor config {}", a.sensor.display()))?;
            let bank = PatternBank::from_sensor(&sensor, *first_image)?;
            let Some(pattern) = bank.by_name(name) else {
                let names: Vec<&str> = bank.patterns.iter().map(|p| p.name.as_str()).collect();
                bail!("no pattern {name:?} in {}; it has {}", a.sensor.display(), names.join(", "));
            };
            let (leds, level) = match led.as_str() {
                "red" => (LedSelect::RED, [*led_level, 0, 0]),
                "green" => (LedSelect::GREEN, [0, *led_level, 0]),
                "blue" => (LedSelect::BLUE, [0, 0, *led_level]),
                other => bail!("--led {other:?} is not one of red, green, blue"),
            };
            if let Some(dir) = write_images {
                write_flash_images(&sensor, pattern, dir)?;
            }
            let frames: Vec<_> = pattern.slots.iter().copied().map(Some).collect();
            let (lut, images) = bank.sequence(&frames, leds);
            let program = SequenceProgram {
                lut,
                images,
                exposure: ExposurePeriod { exposure_us: *exposure_us, period_us: *exposure_us },
                repeat: true,
                trig_out2_every: frames.len(),
                led_level: level,
            };
            let v = p.program(&program)?;
            println!(
                "pattern {name}: {} shifts from flash images {:?}, {exposure_us} µs each, LED {led} level {led_level}",
                frames.len(),
                program.images
            );
            let warnings = v.describe();
            println!(
                "validation: passed{}",
                if warnings.is_empty() { String::new() } else { format!(" ({})", warnings.join("; ")) }
            );
            print_status(&mut p)?;
        }
    }
    Ok(())
}

fn print_status<C: ProjectorConnector>(p: &mut Dlpc350<C>) -> Result<()> {
    let s = p.status()?;
    println!("power: {:?}", s.power);
    println!("display mode: {:?}", s.display);
    println!("sequence: {:?}", s.sequence);
    println!("sequencer running: {}", s.main.sequencer_running());
    println!("exposure: {} µs, frame period: {} µs", s.exposure.exposure_us, s.exposure.period_us);
    let errors = s.hw.errors();
    println!(
        "hardware status: {:#04x} ({})",
        s.hw.0,
        if errors.is_empty() { "ok".into() } else { errors.join(", ") }
    );
    println!("memory test: {}", if s.sys.memory_ok() { "ok" } else { "FAILED" });
    Ok(())
}

fn write_flash_images(
    sensor: &SensorConfig,
    pattern: &coax_projector::patterns::BankPattern,
    dir: &std::path::Path,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let map = DmdMapping::from_sensor(sensor)?;
    for (index, img) in render_images(sensor, &map, pattern)? {
        let path = dir.join(format!("{}_image{index:02}.png", pattern.name));
        let (w, h) = (map.layout.columns as u32, map.layout.rows as u32);
        image::save_buffer(&path, &img.to_rgb(), w, h, image::ColorType::Rgb8)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// `coax lens …`.
pub fn lens(a: LensArgs) -> Result<()> {
    let clock = coax_lens::MonotonicClock::shared();
    if a.sim {
        let device = SimDevice::new(SimLensConfig::default(), clock.clone())?;
        run_lens(LensDriver::new(device.connector(), coax_lens::DriverConfig::default(), clock)?, &a.command)
    } else {
        let target = if a.port == "find" {
            PortTarget::Find(coax_lens::PortMatch::default())
        } else {
            PortTarget::Path(a.port.clone())
        };
        run_lens(
            LensDriver::new(SerialConnector::new(target), coax_lens::DriverConfig::default(), clock)?,
            &a.command,
        )
    }
}

fn run_lens<C: LensConnector>(mut lens: LensDriver<C>, c: &LensCommand) -> Result<()> {
    lens.connect().context("lens")?;
    match c {
        LensCommand::Info => {
            let id = lens.hardware_id()?.clone();
            println!("{id}");
            println!("max current: {:.2} mA", id.max_current_ma);
            println!("focal-power range: {}", lens.range_dpt()?);
        }
        LensCommand::GetPower => println!("focal power: {:+.3} dpt", lens.power_dpt()?),
        LensCommand::SetPower { dpt } => {
            let set = lens.set_power_dpt(*dpt)?;
            println!("focal power: {:+.3} dpt (read back, {} attempt(s))", set.read_back_dpt, set.attempts);
        }
        LensCommand::GetCurrent => println!("current: {:.2} mA", lens.current_ma()?),
        LensCommand::SetCurrent { ma } => {
            println!("current: {:.2} mA (read back)", lens.set_current_ma(*ma)?)
        }
        LensCommand::Temperature => println!("temperature: {:.2} °C", lens.temperature_c()?),
    }
    Ok(())
}

/// `coax devices`: serial ports with their USB description, USB devices by VID:PID, and what
/// Coax would use for the lens and the projector.
/// `coax devices`.
#[derive(Debug, Args)]
pub struct DevicesArgs {
    /// Also ask this address for a GigE Vision camera (unicast discovery: a camera behind a
    /// router, or the emulator on 127.0.0.1); repeatable.
    #[arg(long = "gige", value_name = "IPV4")]
    pub gige: Vec<std::net::Ipv4Addr>,
}

/// The GigE Vision cameras that answer discovery (broadcast on every adapter, then unicast to
/// each `--gige` address), and the one the camera_grabber's `source = "genicam"` would open.
fn gige_cameras(unicast: &[std::net::Ipv4Addr]) {
    use coax_gige::{DiscoverOn, discover};
    let window = std::time::Duration::from_secs(1);
    println!("GigE Vision cameras:");
    let mut found = Vec::new();
    for on in std::iter::once(DiscoverOn::AllAdapters).chain(unicast.iter().map(|a| DiscoverOn::Unicast(*a)))
    {
        match discover(&on, window) {
            Ok(list) => {
                for c in list {
                    // A camera heard by broadcast and by unicast is one camera; keep the answer
                    // that says it is reachable (the emulator on 127.0.0.1 also answers the
                    // limited broadcast sent out of eth0, whose subnet it is not on).
                    match found
                        .iter_mut()
                        .find(|f: &&mut coax_gige::FoundCamera| f.mac == c.mac && f.ip == c.ip)
                    {
                        Some(f) if c.reachable && !f.reachable => *f = c,
                        Some(_) => {}
                        None => found.push(c),
                    }
                }
            }
            Err(e) => println!("  (cannot discover {on:?}: {e})"),
        }
    }
    if found.is_empty() {
        println!("  (none)");
    }
    for c in &found {
        println!(
            "  {} {} {} serial {} MAC {} via {} ({}){}",
            c.ip,
            c.manufacturer,
            c.model,
            c.serial,
            c.mac_string(),
            c.adapter.0,
            c.adapter.1,
            if c.reachable { "" } else { " — not on the adapter's subnet (needs Force IP)" }
        );
    }
    match found.iter().find(|c| c.reachable) {
        Some(c) => println!(
            "camera: would use {} {} serial {} at {} (source = \"genicam\")",
            c.manufacturer, c.model, c.serial, c.ip
        ),
        None => println!("camera: none (no reachable GigE Vision camera; USB3 Vision is not supported yet)"),
    }
}

/// `coax devices`.
pub fn devices(args: &DevicesArgs) -> Result<()> {
    println!("serial ports:");
    let ports = coax_lens::serial::list_ports().unwrap_or_default();
    if ports.is_empty() {
        println!("  (none)");
    }
    for p in &ports {
        println!("  {p}");
    }
    let lens_match = coax_lens::PortMatch::default();
    match lens_match.choose(&ports) {
        Ok(c) => println!("lens: would use {} (Optotune Lens Driver 4)", c.path),
        Err(e) => println!("lens: none ({e})"),
    }
    println!("USB devices:");
    let usb = coax_projector::list_usb_devices();
    match &usb {
        Ok(list) if list.is_empty() => println!("  (none)"),
        Ok(list) => {
            for d in list {
                let text: Vec<&str> =
                    [d.manufacturer.as_deref(), d.product.as_deref()].into_iter().flatten().collect();
                println!(
                    "  {:04x}:{:04x} bus {:03} device {:03} {}",
                    d.vid,
                    d.pid,
                    d.bus,
                    d.address,
                    text.join(" ")
                );
            }
        }
        Err(e) => println!("  (cannot list: {e})"),
    }
    let dlpc = usb.ok().and_then(|l| l.into_iter().find(|d| d.vid == USB_VID && d.pid == USB_PID));
    match dlpc {
        Some(d) => println!("projector: would use DLPC350 on bus {:03} device {:03}", d.bus, d.address),
        None => println!("projector: none (no USB device {USB_VID:04x}:{USB_PID:04x})"),
    }
    gige_cameras(&args.gige);
    Ok(())
}
