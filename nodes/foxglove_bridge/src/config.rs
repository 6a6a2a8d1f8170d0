//! The bridge's parameters (`config/foxglove_bridge.toml`), checked at load.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Parameters of the foxglove_bridge node.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// address to listen on; loopback unless told otherwise (the bridge gives every client
    /// read access to every bridged topic)
    pub bind_address: String,
    /// TCP port of the page and the WebSocket (Foxglove's default 8765; 0 = any free port,
    /// the log names it)
    pub port: u16,
    /// topics to bridge; empty = every topic of a type this build knows
    pub topics: Vec<String>,
    /// topics never bridged
    pub exclude_topics: Vec<String>,
    /// connections beyond this are refused with a 503
    pub max_clients: u32,
    /// PEM certificate chain: with `tls_private_key`, the page is served over HTTPS and the
    /// stream over WSS (browsers allow WebXR off localhost only in a secure context)
    pub tls_certificate: Option<PathBuf>,
    /// PEM private key of `tls_certificate`
    pub tls_private_key: Option<PathBuf>,
    /// HTTPS + WSS with a certificate the bridge makes at start for localhost, the bind
    /// address and `tls_hostnames` (the log gives its SHA-256 fingerprint to check in the
    /// browser before trusting it); instead of `tls_certificate`
    pub tls_self_signed: bool,
    /// more names (DNS or IP) the self-signed certificate is valid for, e.g. the host's LAN name
    pub tls_hostnames: Vec<String>,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            bind_address: "127.0.0.1".into(),
            port: 8765,
            topics: Vec::new(),
            exclude_topics: Vec::new(),
            max_clients: 16,
            tls_certificate: None,
            tls_private_key: None,
            tls_self_signed: false,
            tls_hostnames: Vec::new(),
        }
    }
}

impl BridgeConfig {
    /// Range and consistency checks; the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        let err = |k: &str, r: String| Err((k.to_owned(), r));
        if self.bind_address.parse::<std::net::IpAddr>().is_err() {
            return err("bind_address", format!("{:?} is not an IP address", self.bind_address));
        }
        if !(1..=1024).contains(&self.max_clients) {
            return err("max_clients", format!("{} is outside 1..=1024", self.max_clients));
        }
        for (key, list) in [("topics", &self.topics), ("exclude_topics", &self.exclude_topics)] {
            if let Some(t) = list.iter().find(|t| !t.starts_with('/')) {
                return err(key, format!("{t:?} is not a fully qualified topic (starts with '/')"));
            }
        }
        if self.tls_self_signed && self.tls_certificate.is_some() {
            return err("tls_self_signed", "true together with tls_certificate: choose one".into());
        }
        if !self.tls_self_signed && !self.tls_hostnames.is_empty() {
            return err(
                "tls_hostnames",
                "names a self-signed certificate's hosts: set tls_self_signed = true".into(),
            );
        }
        if let Some(h) = self.tls_hostnames.iter().find(|h| h.is_empty() || h.contains(char::is_whitespace)) {
            return err("tls_hostnames", format!("{h:?} is not a host name or address"));
        }
        match (&self.tls_certificate, &self.tls_private_key) {
            (Some(_), None) => err("tls_private_key", "tls_certificate is set: its key is needed too".into()),
            (None, Some(_)) => {
                err("tls_certificate", "tls_private_key is set: its certificate is needed too".into())
            }
            _ => Ok(()),
        }
    }

    /// Whether `topic` is bridged.
    pub fn bridges(&self, topic: &str) -> bool {
        (self.topics.is_empty() || self.topics.iter().any(|t| t == topic))
            && !self.exclude_topics.iter().any(|t| t == topic)
    }

    /// The names a self-signed certificate covers: loopback, the bind address, `tls_hostnames`.
    pub fn self_signed_names(&self) -> Vec<String> {
        let mut names = vec!["localhost".to_owned(), "127.0.0.1".to_owned(), "::1".to_owned()];
        let unspecified = self.bind_address.parse::<std::net::IpAddr>().is_ok_and(|a| a.is_unspecified());
        for n in std::iter::once(&self.bind_address).filter(|_| !unspecified).chain(&self.tls_hostnames) {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
        names
    }

    /// Whether clients will reach it only from this host.
    pub fn is_loopback(&self) -> bool {
        self.bind_address.parse::<std::net::IpAddr>().is_ok_and(|a| a.is_loopback())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_loopback_and_checked() {
        let c = BridgeConfig::default();
        assert!(c.check().is_ok() && c.is_loopback() && c.bridges("/coax/points"));
        let bad = BridgeConfig { bind_address: "localhost:1".into(), ..c.clone() };
        assert_eq!(bad.check().unwrap_err().0, "bind_address");
        let half = BridgeConfig { tls_certificate: Some("c.pem".into()), ..c.clone() };
        assert_eq!(half.check().unwrap_err().0, "tls_private_key");
        let both = BridgeConfig {
            tls_self_signed: true,
            tls_certificate: Some("c.pem".into()),
            tls_private_key: Some("k.pem".into()),
            ..c.clone()
        };
        assert_eq!(both.check().unwrap_err().0, "tls_self_signed");
        let lan = BridgeConfig {
            bind_address: "0.0.0.0".into(),
            tls_self_signed: true,
            tls_hostnames: vec!["sensor.local".into()],
            ..c.clone()
        };
        assert!(lan.check().is_ok());
        assert_eq!(lan.self_signed_names(), ["localhost", "127.0.0.1", "::1", "sensor.local"]);
        let stray = BridgeConfig { tls_hostnames: vec!["x".into()], ..c.clone() };
        assert_eq!(stray.check().unwrap_err().0, "tls_hostnames");
        let only = BridgeConfig { topics: vec!["/a".into()], exclude_topics: vec!["/b".into()], ..c };
        assert!(only.bridges("/a") && !only.bridges("/b") && !only.bridges("/c"));
    }
}
