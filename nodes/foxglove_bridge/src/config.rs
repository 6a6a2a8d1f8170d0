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
        let only = BridgeConfig { topics: vec!["/a".into()], exclude_topics: vec!["/b".into()], ..c };
        assert!(only.bridges("/a") && !only.bridges("/b") && !only.bridges("/c"));
    }
}
