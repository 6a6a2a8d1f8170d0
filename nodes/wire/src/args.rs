//! Command-line arguments every Coax binary shares, and the zenoh session config they produce.
//!
//! Defaults (DESIGN.md §4): peer mode, multicast scouting off, listen on `tcp/127.0.0.1:0`, no
//! connect endpoints — a node is reachable on loopback only and nothing leaks onto the LAN. For
//! multi-host use, point nodes at each other (`--connect`, `--listen`) or pass a full zenoh
//! config (`--zenoh-config`, json5); the file is taken as is and only the flags given on the
//! command line override it.
//!
//! There is no shared `--config`: no flag may be accepted and ignored (issue 14), and most
//! commands have no node configuration to read. A command that reads one declares its own
//! `--config` next to this struct, with the keys it has.

use std::path::PathBuf;

use crate::error::WireError;

/// Default listen endpoint: loopback, OS-chosen port.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:0";

/// Arguments shared by every node; `#[command(flatten)]` it into the binary's `clap::Parser`.
#[derive(Debug, Clone, PartialEq, Eq, clap::Args)]
pub struct CommonArgs {
    /// zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// zenoh endpoint to listen on (repeatable) [default: tcp/127.0.0.1:0].
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Full zenoh session config (json5); --connect/--listen still override its endpoints.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// ROS domain id [default: $ROS_DOMAIN_ID, else 0].
    #[arg(long, value_name = "ID")]
    pub domain_id: Option<u32>,
    /// ROS namespace of the node.
    #[arg(long, value_name = "NS", default_value = "/")]
    pub namespace: String,
    /// Enable zenoh multicast scouting (off by default: discovery is by explicit endpoints).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Shared memory for large messages to peers on this host: the pool size in MiB (a raw
    /// frame is 4.5 MB; 0 = off, every message goes through the TCP link) [default: off].
    #[arg(long, value_name = "MIB")]
    pub shm_pool_mib: Option<u32>,
}

impl Default for CommonArgs {
    /// What an empty command line gives (namespace `/`, everything else unset).
    fn default() -> Self {
        Self {
            connect: Vec::new(),
            listen: Vec::new(),
            zenoh_config: None,
            domain_id: None,
            namespace: "/".to_owned(),
            multicast_scouting: false,
            shm_pool_mib: None,
        }
    }
}

impl CommonArgs {
    /// The domain id: `--domain-id`, else `ROS_DOMAIN_ID`, else 0.
    pub fn domain_id(&self) -> Result<u32, WireError> {
        resolve_domain_id(self.domain_id, std::env::var("ROS_DOMAIN_ID").ok().as_deref())
    }

    /// The zenoh session config these arguments describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, WireError> {
        let mut cfg = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|source| WireError::ConfigFile { path: path.clone(), source })?,
            None => {
                let mut cfg = zenoh::Config::default();
                insert(&mut cfg, "mode", "\"peer\"".into())?;
                insert(&mut cfg, "scouting/multicast/enabled", "false".into())?;
                if self.listen.is_empty() {
                    insert(&mut cfg, "listen/endpoints", json_list(&[DEFAULT_LISTEN.to_owned()]))?;
                }
                admin_space_read_only(&mut cfg)?;
                cfg
            }
        };
        if self.multicast_scouting {
            insert(&mut cfg, "scouting/multicast/enabled", "true".into())?;
        }
        if !self.listen.is_empty() {
            insert(&mut cfg, "listen/endpoints", json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            insert(&mut cfg, "connect/endpoints", json_list(&self.connect))?;
        }
        // explicit either way: zenoh's own default (on, a 16 MiB pool) holds three raw frames
        match (self.shm_pool_mib, &self.zenoh_config) {
            (None, Some(_)) => {} // the config file decides
            (None | Some(0), _) => insert(&mut cfg, "transport/shared_memory/enabled", "false".into())?,
            (Some(mib), _) => {
                insert(&mut cfg, "transport/shared_memory/enabled", "true".into())?;
                insert(&mut cfg, "transport/shared_memory/transport_optimization/enabled", "true".into())?;
                let bytes = u64::from(mib) << 20;
                insert(
                    &mut cfg,
                    "transport/shared_memory/transport_optimization/pool_size",
                    bytes.to_string(),
                )?;
            }
        }
        Ok(cfg)
    }
}

/// Pure part of [`CommonArgs::domain_id`], separate so it is testable without touching the
/// process environment.
pub fn resolve_domain_id(flag: Option<u32>, env: Option<&str>) -> Result<u32, WireError> {
    if let Some(id) = flag {
        return Ok(id);
    }
    match env.map(str::trim) {
        None | Some("") => Ok(0),
        Some(v) => v.parse::<u32>().map_err(|_| WireError::BadDomainId { value: v.to_owned() }),
    }
}

/// The session config of a launch's hub: a zenoh **router** listening on `endpoint` (multicast
/// scouting off). Peers connecting to it are routed through it until gossip has linked them
/// directly, so no sample depends on when two nodes happened to find each other.
pub fn hub_config(endpoint: &str) -> Result<zenoh::Config, WireError> {
    let mut cfg = zenoh::Config::default();
    insert(&mut cfg, "mode", "\"router\"".into())?;
    insert(&mut cfg, "scouting/multicast/enabled", "false".into())?;
    insert(&mut cfg, "listen/endpoints", json_list(&[endpoint.to_owned()]))?;
    admin_space_read_only(&mut cfg)?;
    Ok(cfg)
}

/// The admin space on, read-only: a node reads its own runtime's dropped-message counters there
/// ([`crate::drops`]). What it shows (sessions, declared keys, the counters) any peer that can
/// connect could learn from the graph anyway; the secure profile's access control keeps
/// consumers from querying it.
pub fn admin_space_read_only(cfg: &mut zenoh::Config) -> Result<(), WireError> {
    insert(cfg, "adminspace/enabled", "true".into())?;
    insert(cfg, "adminspace/permissions/read", "true".into())?;
    insert(cfg, "adminspace/permissions/write", "false".into())
}

fn json_list(items: &[String]) -> String {
    // serde_json quotes and escapes; json is valid json5
    serde_json::Value::from(items.to_vec()).to_string()
}

fn insert(cfg: &mut zenoh::Config, key: &'static str, value: String) -> Result<(), WireError> {
    cfg.insert_json5(key, &value).map_err(|source| WireError::Config { key, value, source })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        common: CommonArgs,
    }

    fn parse(args: &[&str]) -> CommonArgs {
        Cli::try_parse_from(std::iter::once("node").chain(args.iter().copied())).unwrap().common
    }

    fn get(cfg: &zenoh::Config, key: &str) -> serde_json::Value {
        serde_json::from_str(&cfg.get_json(key).unwrap()).unwrap()
    }

    #[test]
    fn defaults_are_loopback_peer_without_multicast() {
        let args = parse(&[]);
        assert_eq!(args, CommonArgs::default());
        let cfg = args.zenoh_config().unwrap();
        assert_eq!(get(&cfg, "mode"), "peer");
        assert_eq!(get(&cfg, "scouting/multicast/enabled"), false);
        assert_eq!(get(&cfg, "listen/endpoints"), serde_json::json!(["tcp/127.0.0.1:0"]));
        assert_eq!(get(&cfg, "connect/endpoints"), serde_json::json!([]));
    }

    #[test]
    fn endpoints_and_flags() {
        let args = parse(&[
            "--connect",
            "tcp/127.0.0.1:7447",
            "--connect",
            "tcp/10.0.0.2:7447",
            "--listen",
            "tcp/0.0.0.0:7448",
            "--domain-id",
            "7",
            "--namespace",
            "/robot1",
            "--multicast-scouting",
        ]);
        assert_eq!(args.domain_id().unwrap(), 7);
        assert_eq!(args.namespace, "/robot1");
        let cfg = args.zenoh_config().unwrap();
        assert_eq!(
            get(&cfg, "connect/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"])
        );
        assert_eq!(get(&cfg, "listen/endpoints"), serde_json::json!(["tcp/0.0.0.0:7448"]));
        assert_eq!(get(&cfg, "scouting/multicast/enabled"), true);
    }

    // Issue 14, finding 5: `--config FILE` was accepted by every command and read by none.
    #[test]
    fn issue14_no_config_flag_that_nothing_reads() {
        let err = Cli::try_parse_from(["node", "--config", "missing.toml"]).unwrap_err();
        assert_eq!(err.kind(), clap::error::ErrorKind::UnknownArgument, "{err}");
    }

    #[test]
    fn bad_endpoint_is_a_config_error() {
        let args = parse(&["--connect", "not an endpoint"]);
        assert!(matches!(args.zenoh_config(), Err(WireError::Config { key: "connect/endpoints", .. })));
    }

    #[test]
    fn zenoh_config_file_is_used_and_flags_override_it() {
        let dir = std::env::temp_dir().join(format!("coax-wire-args-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("zenoh.json5");
        std::fs::write(
            &path,
            "{ mode: \"client\", connect: { endpoints: [\"tcp/192.168.1.10:7447\"] }, // comment\n }",
        )
        .unwrap();
        let args = CommonArgs { zenoh_config: Some(path.clone()), ..CommonArgs::default() };
        let cfg = args.zenoh_config().unwrap();
        assert_eq!(get(&cfg, "mode"), "client");
        assert_eq!(get(&cfg, "connect/endpoints"), serde_json::json!(["tcp/192.168.1.10:7447"]));
        let args = CommonArgs { connect: vec!["tcp/127.0.0.1:9000".into()], ..args };
        assert_eq!(
            get(&args.zenoh_config().unwrap(), "connect/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:9000"])
        );
        std::fs::remove_dir_all(&dir).unwrap();

        let missing = CommonArgs { zenoh_config: Some(dir.join("missing.json5")), ..CommonArgs::default() };
        assert!(matches!(missing.zenoh_config(), Err(WireError::ConfigFile { .. })));
    }

    #[test]
    fn domain_id_resolution() {
        assert_eq!(resolve_domain_id(None, None).unwrap(), 0);
        assert_eq!(resolve_domain_id(None, Some("")).unwrap(), 0);
        assert_eq!(resolve_domain_id(None, Some("42")).unwrap(), 42);
        assert_eq!(resolve_domain_id(Some(3), Some("42")).unwrap(), 3);
        assert!(matches!(resolve_domain_id(None, Some("x1")), Err(WireError::BadDomainId { .. })));
        assert!(matches!(resolve_domain_id(None, Some("-1")), Err(WireError::BadDomainId { .. })));
    }
}
