//! The launch file format (TOML), checked at load: unknown keys, unknown node names, missing
//! params files and bad values are errors that name the file and the key.
//!
//! ```toml
//! [launch]
//! name = "sim"
//! endpoint = "tcp/127.0.0.1:7447"   # the launch's zenoh endpoint: nodes and consumers connect here
//! respawn = true
//!
//! [prepare]
//! sim_calibration = { sensor = "config/sensor.toml", out = "out" }
//!
//! [[node]]
//! name = "lens_controller"
//! params_file = "config/lens_controller.toml"
//! params = ["sim.time_constant_ms=5"]
//! remap = []
//! ```

use super::shm::PoolSize;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// Nodes a launch file may name (what `coax node` runs).
pub const NODES: &[&str] = &[
    "lens_controller",
    "pattern_projector",
    "camera_grabber",
    "depth_estimator",
    "subrange_merger",
    "bag_recorder",
    "bag_player",
    "foxglove_bridge",
];

/// Params file of a foxglove_bridge that `coax launch --foxglove` adds.
pub const BRIDGE_PARAMS: &str = "config/foxglove_bridge.toml";

/// `[launch]`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LaunchSection {
    /// the launch's name (log prefix of the launcher)
    pub name: String,
    /// the launcher's zenoh listen endpoint; every node connects to it
    pub endpoint: String,
    /// ROS domain id of every node
    pub domain_id: u32,
    /// restart a node that exits while the launch runs
    pub respawn: bool,
    /// wait before a restart, ms
    pub respawn_delay_ms: u64,
    /// give up on a node after this many restarts
    pub max_respawns: u32,
    /// time a node gets to exit after SIGTERM before it is killed, ms
    pub stop_timeout_ms: u64,
    /// shared-memory pool of each node for large messages, MiB (0 = off: TCP loopback only), or
    /// `"auto"`: sized from the sensor's streams (the launcher turns it off, saying so, when
    /// `/dev/shm` cannot hold every node's pool)
    pub shm_pool_mib: PoolSize,
    /// the secure profile's certificate directory (`coax launch --secure DIR`, not a launch file
    /// key): each node gets `--zenoh-config DIR/zenoh/<node>.json5`
    #[serde(skip)]
    pub secure_dir: Option<PathBuf>,
}

impl LaunchSection {
    /// The pool in MiB once sized (`"auto"` not yet sized counts as off).
    pub fn pool_mib(&self) -> u32 {
        match self.shm_pool_mib {
            PoolSize::Mib(mib) => mib,
            PoolSize::Auto => 0,
        }
    }
}

impl Default for LaunchSection {
    fn default() -> Self {
        Self {
            name: "coax".into(),
            endpoint: "tcp/127.0.0.1:7447".into(),
            domain_id: 0,
            respawn: true,
            respawn_delay_ms: 500,
            max_respawns: 10,
            stop_timeout_ms: 5000,
            shm_pool_mib: PoolSize::Mib(0),
            secure_dir: None,
        }
    }
}

/// `[prepare.sim_calibration]`: build (or reuse) the simulated sensor's calibration first.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimCalibration {
    /// sensor config
    pub sensor: PathBuf,
    /// directory of the cached `calibration.json`
    pub out: PathBuf,
    /// noise seed
    #[serde(default = "default_seed")]
    pub seed: u64,
}

fn default_seed() -> u64 {
    42
}

/// `[prepare]`.
#[derive(Debug, Clone, PartialEq, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prepare {
    /// the simulated sensor's calibration
    pub sim_calibration: Option<SimCalibration>,
}

/// `[status]`: what the launcher's status line compares with.
#[derive(Debug, Clone, PartialEq, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusSection {
    /// sensor config of the simulated truth
    pub truth_sensor: Option<PathBuf>,
    /// scene of the simulated truth (static scenes)
    pub truth_scene: Option<PathBuf>,
}

/// One `[[node]]`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    /// one of [`NODES`]
    pub name: String,
    /// its params file
    pub params_file: Option<PathBuf>,
    /// `key=value` overrides
    #[serde(default)]
    pub params: Vec<String>,
    /// `from:=to` topic remaps
    #[serde(default)]
    pub remap: Vec<String>,
    /// extra arguments (bag_recorder and bag_player take their command-line arguments here)
    #[serde(default)]
    pub args: Vec<String>,
    /// overrides `[launch] respawn` for this node
    pub respawn: Option<bool>,
}

/// A launch file.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    /// `[launch]`
    #[serde(default)]
    pub launch: LaunchSection,
    /// `[prepare]`
    #[serde(default)]
    pub prepare: Prepare,
    /// `[status]`
    #[serde(default)]
    pub status: StatusSection,
    /// the nodes, in start order (stopped in reverse)
    #[serde(rename = "node")]
    pub nodes: Vec<NodeSpec>,
}

impl LaunchFile {
    /// Load and check `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read launch file {}", path.display()))?;
        let f: Self = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let at = |key: &str| {
            format!("{}:{}", path.display(), coax_wire::params::line_of_key(&text, key).unwrap_or(0))
        };
        if f.nodes.is_empty() {
            bail!("{}: no [[node]] entries", path.display());
        }
        for (i, n) in f.nodes.iter().enumerate() {
            if !NODES.contains(&n.name.as_str()) {
                bail!("{}: node[{i}].name = {:?} is not one of {}", at("name"), n.name, NODES.join(", "));
            }
            if f.nodes.iter().filter(|m| m.name == n.name).count() > 1 {
                bail!("{}: node {:?} is listed twice", path.display(), n.name);
            }
            if let Some(p) = &n.params_file
                && !p.exists()
            {
                bail!("{}: node {:?}: params_file {} does not exist", at("params_file"), n.name, p.display());
            }
        }
        if f.launch.endpoint.is_empty() {
            bail!(
                "{}: launch.endpoint must be a zenoh endpoint such as tcp/127.0.0.1:7447",
                at("launch.endpoint")
            );
        }
        if f.launch.pool_mib() > 16 * 1024 {
            bail!(
                "{}: launch.shm_pool_mib = {} must be 0 (off) to 16384 MiB, or \"auto\"",
                at("launch.shm_pool_mib"),
                f.launch.pool_mib()
            );
        }
        Ok(f)
    }

    /// Whether `node` respawns.
    pub fn respawns(&self, node: &NodeSpec) -> bool {
        node.respawn.unwrap_or(self.launch.respawn)
    }
}

/// Apply `coax launch --foxglove / --no-foxglove / --viewer-port` to a loaded launch file.
pub fn choose_bridge(f: &mut LaunchFile, add: bool, remove: bool, port: Option<u16>) -> Result<()> {
    let listed = f.nodes.iter().any(|n| n.name == "foxglove_bridge");
    if remove {
        f.nodes.retain(|n| n.name != "foxglove_bridge");
        if port.is_some() {
            bail!("--viewer-port with --no-foxglove: the viewer is served by the foxglove_bridge");
        }
        return Ok(());
    }
    if add && !listed {
        let params_file = Path::new(BRIDGE_PARAMS);
        f.nodes.push(NodeSpec {
            name: "foxglove_bridge".into(),
            params_file: params_file.exists().then(|| params_file.to_path_buf()),
            params: Vec::new(),
            remap: Vec::new(),
            args: Vec::new(),
            respawn: None,
        });
    }
    if let Some(port) = port {
        let Some(n) = f.nodes.iter_mut().find(|n| n.name == "foxglove_bridge") else {
            bail!("--viewer-port: this launch has no foxglove_bridge (add it with --foxglove)");
        };
        n.params.push(format!("port={port}"));
    }
    Ok(())
}

/// The command-line arguments `coax node NAME` gets for `spec` in this launch.
pub fn node_args(f: &LaunchFile, spec: &NodeSpec, endpoint: &str) -> Vec<String> {
    let mut a = vec![
        "node".to_owned(),
        spec.name.clone(),
        "--connect".to_owned(),
        endpoint.to_owned(),
        "--domain-id".to_owned(),
        f.launch.domain_id.to_string(),
    ];
    if let Some(dir) = &f.launch.secure_dir {
        a.push("--zenoh-config".into());
        a.push(crate::secure::config_path(dir, &spec.name).display().to_string());
    }
    if f.launch.pool_mib() > 0 {
        a.push("--shm-pool-mib".into());
        a.push(f.launch.pool_mib().to_string());
    }
    let params_node = !matches!(spec.name.as_str(), "bag_recorder" | "bag_player");
    if params_node {
        if let Some(p) = &spec.params_file {
            a.push("--params-file".into());
            a.push(p.display().to_string());
        }
        for p in &spec.params {
            a.push("-p".into());
            a.push(p.clone());
        }
        for r in &spec.remap {
            a.push("--remap".into());
            a.push(r.clone());
        }
    }
    a.extend(spec.args.iter().cloned());
    a
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn sim() -> LaunchFile {
        LaunchFile::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("launch/sim.toml")).unwrap()
    }

    #[test]
    fn every_launch_file_loads_and_the_bridge_switches() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        for name in ["sim", "headset", "replay", "hardware"] {
            LaunchFile::load(&dir.join(format!("launch/{name}.toml"))).unwrap();
        }
        let bridged = |f: &LaunchFile| f.nodes.iter().filter(|n| n.name == "foxglove_bridge").count();
        let mut f = sim();
        assert_eq!(bridged(&f), 1, "the sim launch serves the viewer");
        choose_bridge(&mut f, false, false, Some(0)).unwrap();
        assert!(f.nodes.iter().any(|n| n.params.contains(&"port=0".to_owned())));
        choose_bridge(&mut f, false, true, None).unwrap();
        assert_eq!(bridged(&f), 0);
        assert!(choose_bridge(&mut f, false, false, Some(1)).unwrap_err().to_string().contains("--foxglove"));
        choose_bridge(&mut f, true, false, None).unwrap();
        choose_bridge(&mut f, true, false, None).unwrap();
        assert_eq!(bridged(&f), 1, "--foxglove adds it once");
    }

    #[test]
    fn the_shared_memory_pool_is_a_size_or_auto_and_reaches_the_nodes_once_sized() {
        let mut f = sim();
        assert_eq!(f.launch.shm_pool_mib, PoolSize::Auto, "the shipped sim launch sizes its pools");
        let spec = f.nodes[0].clone();
        assert!(
            !node_args(&f, &spec, "tcp/127.0.0.1:7447").iter().any(|a| a == "--shm-pool-mib"),
            "not yet sized"
        );
        f.launch.shm_pool_mib = PoolSize::Mib(32);
        let args = node_args(&f, &spec, "tcp/127.0.0.1:7447");
        let i = args.iter().position(|a| a == "--shm-pool-mib").unwrap();
        assert_eq!(args[i + 1], "32");
        let dir = tempfile::tempdir().unwrap();
        let load = |value: &str| {
            let p = dir.path().join("l.toml");
            std::fs::write(
                &p,
                format!("[launch]\nshm_pool_mib = {value}\n[[node]]\nname = \"depth_estimator\"\n"),
            )
            .unwrap();
            LaunchFile::load(&p).map(|f| f.launch.shm_pool_mib).map_err(|e| e.to_string())
        };
        assert_eq!(load("64"), Ok(PoolSize::Mib(64)));
        assert_eq!(load("\"auto\""), Ok(PoolSize::Auto));
        assert!(
            load("\"big\"").is_err_and(|e| e.contains("\"auto\"") && e.contains("shm_pool_mib")),
            "{:?}",
            load("\"big\"")
        );
        assert!(load("-1").is_err_and(|e| e.contains("16384")), "{:?}", load("-1"));
        assert!(
            load("20000").is_err_and(|e| e.contains("l.toml:2") && e.contains("16384")),
            "{:?}",
            load("20000")
        );
    }

    #[test]
    fn secure_nodes_get_their_own_zenoh_config() {
        let mut f = sim();
        let spec = f.nodes[0].clone();
        let plain = node_args(&f, &spec, "tcp/127.0.0.1:7447");
        assert!(!plain.iter().any(|a| a == "--zenoh-config"), "{plain:?}");
        f.launch.secure_dir = Some(PathBuf::from("/certs"));
        let secure = node_args(&f, &spec, "tls/127.0.0.1:7447");
        let i = secure.iter().position(|a| a == "--zenoh-config").unwrap();
        assert_eq!(secure[i + 1], format!("/certs/zenoh/{}.json5", spec.name));
        let c = secure.iter().position(|a| a == "--connect").unwrap();
        assert_eq!(secure[c + 1], "tls/127.0.0.1:7447");
    }
}
