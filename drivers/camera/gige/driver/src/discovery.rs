//! Finding GigE Vision cameras: GVCP DISCOVERY broadcast on the host's adapters, on one adapter,
//! or sent to one address (unicast — how a camera on loopback, or behind a router that drops
//! broadcasts, is found).

use crate::error::{GigeError, Result};
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::time::Duration;
use telegenic::gige::discovery::{self, DiscoveryConfig, NetworkAdapter};

/// Where discovery looks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DiscoverOn {
    /// Broadcast on every Up IPv4 adapter except loopback.
    AllAdapters,
    /// Broadcast on the adapter with this local address (loopback included).
    Interface(Ipv4Addr),
    /// Send the DISCOVERY command to this device address only.
    Unicast(Ipv4Addr),
}

/// A camera that answered discovery (its bootstrap identity block).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundCamera {
    /// its current IPv4 address
    pub ip: Ipv4Addr,
    /// its MAC address
    pub mac: [u8; 6],
    /// manufacturer name
    pub manufacturer: String,
    /// model name
    pub model: String,
    /// serial number
    pub serial: String,
    /// user-defined name (may be empty)
    pub user_name: String,
    /// GigE Vision version the device implements (major, minor)
    pub spec_version: (u16, u16),
    /// the local adapter that heard it (name, address)
    pub adapter: (String, Ipv4Addr),
    /// whether the camera's address is on the adapter's subnet (otherwise it needs Force IP
    /// before it can be opened)
    pub reachable: bool,
}

impl FoundCamera {
    /// The MAC as `00:11:22:33:44:55`.
    pub fn mac_string(&self) -> String {
        self.mac.iter().map(|b| format!("{b:02x}")).collect::<Vec<_>>().join(":")
    }
}

/// Discover cameras, collecting answers for `window` (devices may delay their answer; the spec
/// allows up to a second, so keep it at 1 s or more on a real network).
pub fn discover(on: &DiscoverOn, window: Duration) -> Result<Vec<FoundCamera>> {
    let adapters = match on {
        DiscoverOn::AllAdapters => None,
        DiscoverOn::Interface(ip) => Some(vec![adapter_for(*ip)?]),
        DiscoverOn::Unicast(device) => {
            let local = local_ip_towards(*device)?;
            // telegenic sends the beacon to the adapter's broadcast address; making that the
            // device's own address turns the broadcast into a unicast DISCOVERY.
            Some(vec![NetworkAdapter {
                name: format!("unicast {device}"),
                ip: local,
                netmask: Ipv4Addr::BROADCAST,
                broadcast: *device,
            }])
        }
    };
    let cfg = DiscoveryConfig {
        adapters,
        recv_window: window,
        limited_broadcast: matches!(on, DiscoverOn::AllAdapters),
        ..DiscoveryConfig::default()
    };
    let found = discovery::discover(&cfg).map_err(GigeError::Discovery)?;
    Ok(found
        .into_iter()
        .map(|d| {
            // a unicast answer comes from the device itself, however its subnet looks
            let reachable = matches!(on, DiscoverOn::Unicast(_)) || discovery::is_reachable(&d);
            FoundCamera {
                ip: d.info.ip,
                mac: d.info.mac,
                manufacturer: d.info.manufacturer,
                model: d.info.model,
                serial: d.info.serial,
                user_name: d.info.user_defined_name,
                spec_version: d.info.spec_version,
                adapter: (d.adapter.name, d.adapter.ip),
                reachable,
            }
        })
        .collect())
}

/// The adapter with local address `ip`. telegenic's enumeration leaves loopback out (no camera
/// lives there on a real rig), so loopback is built here: that is where the emulator runs.
fn adapter_for(ip: Ipv4Addr) -> Result<NetworkAdapter> {
    if ip.is_loopback() {
        return Ok(NetworkAdapter {
            name: "lo".into(),
            ip,
            netmask: Ipv4Addr::new(255, 0, 0, 0),
            broadcast: Ipv4Addr::new(127, 255, 255, 255),
        });
    }
    let adapters =
        discovery::enumerate_adapters().map_err(|e| GigeError::Discovery(telegenic::CameraError::Io(e)))?;
    adapters.into_iter().find(|a| a.ip == ip).ok_or_else(|| GigeError::NoDevice {
        what: format!("adapter: no Up IPv4 interface has the address {ip}"),
    })
}

/// The local address the kernel routes `device` from (a connected UDP socket sends nothing).
fn local_ip_towards(device: Ipv4Addr) -> Result<Ipv4Addr> {
    let io = |e| GigeError::Discovery(telegenic::CameraError::Io(e));
    let probe = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).map_err(io)?;
    probe.connect(SocketAddr::from((device, telegenic::gige::proto::gvcp::GVCP_PORT))).map_err(io)?;
    match probe.local_addr().map_err(io)? {
        SocketAddr::V4(a) => Ok(*a.ip()),
        SocketAddr::V6(_) => Err(GigeError::NoDevice { what: format!("at {device}: no IPv4 route") }),
    }
}
