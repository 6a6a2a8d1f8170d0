//! What a session's zenoh runtime dropped before any subscriber saw it: messages refused by
//! access control (a consumer's `LensCommand` under the secure profile) and messages a
//! publisher's transport dropped under congestion. zenoh counts both in its metrics (cargo
//! feature `stats`), served in OpenMetrics text on the session's own admin space
//! (`@/<zid>/<whatami>/metrics`); a node reads them once a second and reports them on
//! `/diagnostics` ([`crate::diag::Status::transport`]). Without this a refused publication is
//! silent: the ACL drops it in the receiving runtime and nobody is told.
//!
//! The same metrics say how each large message left: through shared memory or copied onto the
//! link. zenoh falls back to copying when its shared-memory pool is full (a slow subscriber
//! holds its buffers) without a word; [`TransportDrops::large_puts`] makes that visible.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use zenoh::Session;

/// Which way a dropped message was going, seen from this session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Direction {
    /// arriving from the remote (ingress)
    Received,
    /// leaving toward the remote (egress)
    Sent,
}

/// Why zenoh dropped it (the metrics' `reason` label).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum DropReason {
    /// the access-control rules refused it
    AccessControl,
    /// a best-effort message found the link's queue full
    Congestion,
    /// no link to send it on
    NoLink,
    /// a configured downsampling or low-pass filter, or a reason this code does not know
    Other(String),
}

impl DropReason {
    fn from_label(label: &str) -> Self {
        match label {
            "access-control" => Self::AccessControl,
            "congestion" => Self::Congestion,
            "no-link" => Self::NoLink,
            other => Self::Other(other.to_owned()),
        }
    }
}

/// One counter of dropped messages: how many of one kind, for one reason, to or from one remote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DropCount {
    /// ingress or egress
    pub direction: Direction,
    /// why
    pub reason: DropReason,
    /// the message kind (`put`, `delete`, `query`, `declare`, …)
    pub message: String,
    /// the remote: its certificate's common name where it has one (the secure profile), else
    /// its zenoh id; empty for remotes that left over a minute ago (zenoh then sums them)
    pub remote: String,
    /// messages dropped since the session opened
    pub count: u64,
    /// a per-transport line (`…_per_transport_…`: one remote); false for the session's total of
    /// that kind and reason, which also holds remotes gone for over a minute
    pub per_transport: bool,
}

/// Parse zenoh's OpenMetrics text into the dropped-message counters it holds (the `_count` lines
/// of the `{rx,tx}_network_message_dropped_payload` histograms); other metrics are ignored, and
/// so is a line that does not parse (a newer zenoh's extra metric must not hide the others).
pub fn parse_dropped(metrics: &str) -> Vec<DropCount> {
    let mut out = Vec::new();
    for line in metrics.lines() {
        let Some((name, labels, value)) = split_sample(line) else { continue };
        let direction = if name.starts_with("zenoh_rx_network_message_dropped_payload") {
            Direction::Received
        } else if name.starts_with("zenoh_tx_network_message_dropped_payload") {
            Direction::Sent
        } else {
            continue;
        };
        if !name.ends_with("_count") {
            continue;
        }
        let Ok(count) = value.parse::<f64>() else { continue };
        if !(count.is_finite() && count >= 0.0) {
            continue;
        }
        let label = |key: &str| labels.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str());
        let remote =
            label("remote_cn").filter(|v| !v.is_empty()).or_else(|| label("remote_zid")).unwrap_or("");
        let per_transport = name.contains("_per_transport");
        if name.contains("_per_link") {
            // the same drops again, split by link
            continue;
        }
        out.push(DropCount {
            direction,
            reason: DropReason::from_label(label("reason").unwrap_or("")),
            message: label("message").unwrap_or("").to_owned(),
            remote: if per_transport { remote.to_owned() } else { String::new() },
            count: count as u64,
            per_transport,
        });
    }
    out
}

/// A message is "large" above this payload size: the stats histograms' bucket bound between
/// 32 KiB and 32 MiB, well below a raw frame (4.5 MB) or a cloud (8.9 MB).
pub const LARGE_PAYLOAD_BYTES: u64 = 1 << 20;

/// How the large (> [`LARGE_PAYLOAD_BYTES`]) user `put`s toward one remote left this session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LargePuts {
    /// sent as a shared-memory reference (no copy of the payload)
    pub shared: u64,
    /// copied onto the link
    pub copied: u64,
}

/// Per remote (certificate name, else zenoh id), the large user `put`s this session sent, from
/// the per-transport lines of `zenoh_tx_network_message_payload` (a histogram: a line's
/// `_count` minus its `_bucket{le="1048576.0"}` is its messages above 1 MiB).
pub fn parse_large_puts(metrics: &str) -> BTreeMap<String, LargePuts> {
    // (remote, shm) → (count, at most 1 MiB)
    let mut lines: BTreeMap<(String, bool), (Option<u64>, Option<u64>)> = BTreeMap::new();
    for line in metrics.lines() {
        let Some((name, labels, value)) = split_sample(line) else { continue };
        let Some(kind) = name.strip_prefix("zenoh_tx_network_message_payload_per_transport_bytes_") else {
            continue;
        };
        let label = |key: &str| labels.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str());
        if label("message") != Some("put") || label("space") != Some("user") {
            continue;
        }
        let Ok(n) = value.parse::<f64>() else { continue };
        if !(n.is_finite() && n >= 0.0) {
            continue;
        }
        let remote = label("remote_cn")
            .filter(|v| !v.is_empty())
            .or_else(|| label("remote_zid"))
            .unwrap_or("")
            .to_owned();
        let entry = lines.entry((remote, label("shm") == Some("true"))).or_default();
        match kind {
            "count" => entry.0 = Some(entry.0.unwrap_or(0) + n as u64),
            "bucket"
                if label("le").and_then(|b| b.parse::<f64>().ok()) == Some(LARGE_PAYLOAD_BYTES as f64) =>
            {
                entry.1 = Some(entry.1.unwrap_or(0) + n as u64);
            }
            _ => {}
        }
    }
    let mut out: BTreeMap<String, LargePuts> = BTreeMap::new();
    for ((remote, shm), (count, small)) in lines {
        let (Some(count), Some(small)) = (count, small) else { continue };
        let large = count.saturating_sub(small);
        let e = out.entry(remote).or_default();
        if shm {
            e.shared += large;
        } else {
            e.copied += large;
        }
    }
    out.retain(|_, p| p.shared + p.copied > 0);
    out
}

/// A metric's labels, `(key, value)` in their order.
type Labels = Vec<(String, String)>;

/// `name{k="v",…} value [timestamp]` → (name, labels, value).
fn split_sample(line: &str) -> Option<(&str, Labels, &str)> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return None;
    }
    let (name, rest) = match line.find(['{', ' ']) {
        Some(i) => line.split_at(i),
        None => return None,
    };
    let (labels, rest) = match rest.strip_prefix('{') {
        Some(r) => parse_labels(r)?,
        None => (Vec::new(), rest),
    };
    let value = rest.split_whitespace().next()?;
    Some((name, labels, value))
}

/// The label set after its `{`, up to and past the closing `}`.
fn parse_labels(mut s: &str) -> Option<(Labels, &str)> {
    let mut labels = Vec::new();
    loop {
        s = s.trim_start_matches(',');
        if let Some(rest) = s.strip_prefix('}') {
            return Some((labels, rest));
        }
        let eq = s.find('=')?;
        let key = s[..eq].trim().to_owned();
        let mut chars = s[eq + 1..].char_indices();
        if chars.next()?.1 != '"' {
            return None;
        }
        let mut value = String::new();
        let end = loop {
            let (i, c) = chars.next()?;
            match c {
                '"' => break i,
                '\\' => match chars.next()?.1 {
                    'n' => value.push('\n'),
                    other => value.push(other),
                },
                c => value.push(c),
            }
        };
        labels.push((key, value));
        s = &s[eq + 1 + end + 1..];
    }
}

/// The drops of one session, summed for `/diagnostics`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TransportDrops {
    /// the metrics were read (false: the admin space is off in this session's zenoh config, or
    /// the last read failed)
    pub available: bool,
    /// messages from a remote that the access control refused, per (remote, message kind)
    pub refused: BTreeMap<(String, String), u64>,
    /// messages toward a remote that the access control withheld, per (remote, message kind)
    pub withheld: BTreeMap<(String, String), u64>,
    /// messages dropped on the way out because a link was congested (best-effort topics)
    pub congestion: u64,
    /// messages dropped for other reasons (no link, downsampling, …)
    pub other: u64,
    /// large user messages sent, per remote: through shared memory or copied
    pub large_puts: BTreeMap<String, LargePuts>,
    /// this session's shared-memory pool, MiB (`None`: off, or not known to this node)
    pub shm_pool_mib: Option<u32>,
}

impl TransportDrops {
    /// Sum parsed counters: the totals from the session-wide lines, the split by remote from the
    /// per-transport lines; what the totals hold beyond the remotes listed (transports closed
    /// over a minute ago) is put under the remote "" ("earlier remotes").
    pub fn from_counts(counts: &[DropCount]) -> Self {
        type Key = (Direction, DropReason, String);
        let mut totals: BTreeMap<Key, u64> = BTreeMap::new();
        let mut by_remote: BTreeMap<Key, BTreeMap<String, u64>> = BTreeMap::new();
        for c in counts {
            let key = (c.direction, c.reason.clone(), c.message.clone());
            if c.per_transport {
                *by_remote.entry(key).or_default().entry(c.remote.clone()).or_default() += c.count;
            } else {
                *totals.entry(key).or_default() += c.count;
            }
        }
        // a zenoh that printed only per-transport lines: their sum is the total
        for (key, remotes) in &by_remote {
            totals.entry(key.clone()).or_insert_with(|| remotes.values().sum());
        }
        let mut d = Self { available: true, ..Self::default() };
        for ((direction, reason, message), total) in totals {
            let key = (direction, reason.clone(), message.clone());
            let table = match (&reason, direction) {
                (DropReason::AccessControl, Direction::Received) => &mut d.refused,
                (DropReason::AccessControl, Direction::Sent) => &mut d.withheld,
                (DropReason::Congestion, _) => {
                    d.congestion += total;
                    continue;
                }
                _ => {
                    d.other += total;
                    continue;
                }
            };
            let mut listed = 0;
            for (remote, n) in by_remote.get(&key).into_iter().flatten() {
                if *n > 0 {
                    *table.entry((remote.clone(), message.clone())).or_default() += n;
                    listed += n;
                }
            }
            if total > listed {
                *table.entry((String::new(), message.clone())).or_default() += total - listed;
            }
        }
        d
    }

    /// Messages refused from remotes, all kinds.
    pub fn refused_total(&self) -> u64 {
        self.refused.values().sum()
    }

    /// Messages withheld from remotes, all kinds.
    pub fn withheld_total(&self) -> u64 {
        self.withheld.values().sum()
    }

    /// "consumer: 3 put, 1 query" for a per-remote table.
    pub fn describe(table: &BTreeMap<(String, String), u64>) -> String {
        let mut by_remote: BTreeMap<&str, Vec<String>> = BTreeMap::new();
        for ((remote, message), n) in table {
            // zenoh sums a transport closed over a minute ago without its remote's labels
            let who = if remote.is_empty() { "earlier remotes" } else { remote.as_str() };
            by_remote.entry(who).or_default().push(format!("{n} {message}"));
        }
        by_remote
            .into_iter()
            .map(|(who, kinds)| format!("{who}: {}", kinds.join(", ")))
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Read this session's dropped-message counters from its admin space (a local query; zenoh's
/// `adminspace` must be enabled with read permission, as [`crate::args`] configures it).
pub async fn read(session: &Session, timeout: Duration) -> TransportDrops {
    // disconnected=true: a consumer that sent a refused command and left is still counted (zenoh
    // keeps a closed transport's labels for a minute, then sums it without them)
    let key = format!(
        "@/{}/*/metrics?compression=false;descriptors=false;per_link=false;per_key=false;disconnected=true",
        session.zid()
    );
    let Ok(replies) = session.get(key).timeout(timeout).await else { return TransportDrops::default() };
    let mut counts = Vec::new();
    let mut large_puts = BTreeMap::new();
    let mut any = false;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let bytes = sample.payload().to_bytes();
        let text = String::from_utf8_lossy(&bytes);
        counts.extend(parse_dropped(&text));
        large_puts.extend(parse_large_puts(&text));
        any = true;
    }
    if any {
        TransportDrops { large_puts, ..TransportDrops::from_counts(&counts) }
    } else {
        TransportDrops::default()
    }
}

/// The nodes on each session of the ROS graph, by zenoh id (from their `NN` liveliness tokens;
/// a session shared by several nodes lists them joined by `+`).
pub async fn node_names(session: &Session, timeout: Duration) -> BTreeMap<String, String> {
    let mut names: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let key = format!("{}/*/*/*/*/NN/**", crate::liveliness::ADMIN_SPACE);
    let Ok(replies) = session.liveliness().get(key).timeout(timeout).await else { return BTreeMap::new() };
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        if let Some((zid, name)) = node_of_token(sample.key_expr().as_str()) {
            let list = names.entry(zid).or_default();
            if !list.contains(&name) {
                list.push(name);
            }
        }
    }
    names
        .into_iter()
        .map(|(zid, mut list)| {
            (zid, {
                list.sort();
                list.join("+")
            })
        })
        .collect()
}

/// (zenoh id, node name) of a node token `@ros2_lv/domain/zid/nid/eid/NN/enclave/ns/name`.
fn node_of_token(key: &str) -> Option<(String, String)> {
    let parts: Vec<&str> = key.split('/').collect();
    (parts.len() == 9 && parts[0] == crate::liveliness::ADMIN_SPACE && parts[5] == "NN")
        .then(|| (parts[2].to_owned(), crate::liveliness::demangle(parts[8])))
}

/// The latest [`TransportDrops`] of a session, refreshed by a background task every `period`
/// (so a node's diagnostics tick never waits on a query).
#[derive(Debug, Clone)]
pub struct DropWatch {
    latest: Arc<Mutex<TransportDrops>>,
    task: Arc<tokio::task::JoinHandle<()>>,
}

impl DropWatch {
    /// Start watching `session` (on the current tokio runtime), whose shared-memory pool is
    /// `shm_pool_mib` (`None`: off or unknown).
    pub fn start(session: Session, period: Duration, shm_pool_mib: Option<u32>) -> Self {
        let latest: Arc<Mutex<TransportDrops>> = Arc::default();
        let l = latest.clone();
        let task = tokio::spawn(async move {
            let mut every = tokio::time::interval(period);
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                every.tick().await;
                if session.is_closed() {
                    break;
                }
                let timeout = period.max(Duration::from_millis(200));
                let mut d = read(&session, timeout).await;
                d.shm_pool_mib = shm_pool_mib;
                if !d.large_puts.is_empty() {
                    // a zenoh id says little in a warning: name the node behind it
                    let names = node_names(&session, timeout).await;
                    d.large_puts = std::mem::take(&mut d.large_puts)
                        .into_iter()
                        .map(|(remote, p)| match names.get(&remote) {
                            Some(name) => (format!("{name} ({})", &remote[..remote.len().min(8)]), p),
                            None => (remote, p),
                        })
                        .collect();
                }
                if let Ok(mut g) = l.lock() {
                    *g = d;
                }
            }
        });
        Self { latest, task: Arc::new(task) }
    }

    /// The last counters read.
    pub fn latest(&self) -> TransportDrops {
        self.latest.lock().map(|g| g.clone()).unwrap_or_default()
    }
}

impl Drop for DropWatch {
    fn drop(&mut self) {
        if Arc::strong_count(&self.task) == 1 {
            self.task.abort();
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    // the shape zenoh 1.10's stats registry encodes (prometheus-client OpenMetrics text); the
    // live secure test checks the same parse against a running zenoh
    const SAMPLE: &str = r#"# HELP zenoh_rx_network_message_dropped_payload_bytes Histogram of network messages payload dropped while received.
zenoh_rx_network_message_dropped_payload_bytes_sum{local_id="a1",local_whatami="router",message="put",priority="data",reason="access-control"} 300.0
zenoh_rx_network_message_dropped_payload_bytes_count{local_id="a1",local_whatami="router",message="put",priority="data",reason="access-control"} 5
zenoh_rx_network_message_dropped_payload_bytes_bucket{local_id="a1",message="put",reason="access-control",le="64.0"} 5
zenoh_rx_network_message_dropped_payload_bytes_count{local_id="a1",local_whatami="router",message="query",priority="data",reason="access-control"} 1
zenoh_rx_network_message_dropped_payload_per_transport_bytes_count{local_id="a1",local_whatami="router",message="put",priority="data",reason="access-control",remote_zid="b2",remote_whatami="client",remote_group="",remote_cn="consumer",disconnected="false"} 3
zenoh_rx_network_message_dropped_payload_per_transport_bytes_count{local_id="a1",message="query",priority="data",reason="access-control",remote_zid="b2",remote_cn="consumer",disconnected="false"} 1
zenoh_rx_network_message_dropped_payload_per_link_bytes_count{local_id="a1",message="put",reason="access-control",remote_zid="b2",remote_cn="consumer",src="x"} 3
zenoh_tx_network_message_dropped_payload_bytes_count{local_id="a1",message="put",priority="data",reason="congestion"} 7
zenoh_tx_network_message_dropped_payload_per_transport_bytes_count{local_id="a1",message="put",priority="data",reason="congestion",remote_zid="c3",remote_cn=""} 7
zenoh_tx_network_message_dropped_payload_per_transport_bytes_count{local_id="a1",remote_zid="c3",remote_cn="say \"hi\"",message="put",reason="access-control"} 2
zenoh_tx_network_message_payload_bytes_count{local_id="a1",remote_zid="c3",message="put"} 900
zenoh_rx_network_message_dropped_payload_bytes_count{broken 5
# EOF
"#;

    #[test]
    fn dropped_counters_are_read_from_openmetrics_text() {
        let counts = parse_dropped(SAMPLE);
        assert_eq!(counts.len(), 7, "{counts:?}");
        assert_eq!(
            counts[0],
            DropCount {
                direction: Direction::Received,
                reason: DropReason::AccessControl,
                message: "put".into(),
                remote: String::new(),
                count: 5,
                per_transport: false,
            }
        );
        assert_eq!(
            (counts[2].remote.as_str(), counts[2].count, counts[2].per_transport),
            ("consumer", 3, true)
        );
        assert_eq!(counts[5].remote, "c3", "no certificate name: the zenoh id");
        assert_eq!(counts[6].remote, "say \"hi\"", "escaped quotes in a label value");
        let d = TransportDrops::from_counts(&counts);
        assert!(d.available);
        // the totals come from the session-wide lines, not the per-transport ones again
        assert_eq!(d.refused_total(), 6);
        // 5 puts refused, 3 of them from a remote still listed: 2 from remotes gone since
        assert_eq!(TransportDrops::describe(&d.refused), "consumer: 3 put, 1 query; earlier remotes: 2 put");
        assert_eq!(d.withheld_total(), 2, "per-transport lines alone are summed");
        assert_eq!(d.congestion, 7);
    }

    // the lines zenoh 1.10 wrote in `tests/shm.rs`'s setting (8 MiB pool, a subscriber keeping
    // every sample): one 4.5 MB put through shared memory, then five copied
    const LARGE: &str = r#"zenoh_tx_network_message_payload_bytes_count{local_id="a1",local_whatami="peer",space="user",priority="data",message="put",shm="false"} 9
zenoh_tx_network_message_payload_per_transport_bytes_count{local_id="a1",space="user",priority="data",message="put",shm="false",remote_zid="dd4b",remote_cn="",disconnected="false"} 7
zenoh_tx_network_message_payload_per_transport_bytes_bucket{local_id="a1",le="32768.0",space="user",priority="data",message="put",shm="false",remote_zid="dd4b",remote_cn="",disconnected="false"} 2
zenoh_tx_network_message_payload_per_transport_bytes_bucket{local_id="a1",le="1048576.0",space="user",priority="data",message="put",shm="false",remote_zid="dd4b",remote_cn="",disconnected="false"} 2
zenoh_tx_network_message_payload_per_transport_bytes_bucket{local_id="a1",le="+Inf",space="user",priority="data",message="put",shm="false",remote_zid="dd4b",remote_cn="",disconnected="false"} 7
zenoh_tx_network_message_payload_per_transport_bytes_count{local_id="a1",space="user",priority="data",message="put",shm="true",remote_zid="dd4b",remote_cn="",disconnected="false"} 1
zenoh_tx_network_message_payload_per_transport_bytes_bucket{local_id="a1",le="1048576.0",space="user",priority="data",message="put",shm="true",remote_zid="dd4b",remote_cn="",disconnected="false"} 0
zenoh_tx_network_message_payload_per_transport_bytes_count{local_id="a1",space="admin",priority="data",message="put",shm="false",remote_zid="dd4b",remote_cn="",disconnected="false"} 40
zenoh_tx_network_message_payload_per_transport_bytes_bucket{local_id="a1",le="1048576.0",space="admin",priority="data",message="put",shm="false",remote_zid="dd4b",remote_cn="",disconnected="false"} 0
zenoh_tx_network_message_payload_per_transport_bytes_count{local_id="a1",space="user",priority="data",message="put",shm="false",remote_zid="e5",remote_cn="consumer",disconnected="false"} 3
zenoh_tx_network_message_payload_per_transport_bytes_bucket{local_id="a1",le="1048576.0",space="user",priority="data",message="put",shm="false",remote_zid="e5",remote_cn="consumer",disconnected="false"} 3
"#;

    #[test]
    fn node_tokens_name_their_session() {
        let key = "@ros2_lv/0/1c5240211bdd8311913e3c61586d11c3/0/0/NN/%/%/depth_estimator";
        assert_eq!(
            node_of_token(key),
            Some(("1c5240211bdd8311913e3c61586d11c3".into(), "depth_estimator".into()))
        );
        assert_eq!(
            node_of_token("@ros2_lv/0/1c52/0/4/MP/%/%/n/%coax%points/t/h/q"),
            None,
            "not a node token"
        );
        assert_eq!(node_of_token("other/0/1c52/0/0/NN/%/%/n"), None);
    }

    #[test]
    fn large_puts_are_split_by_how_they_left() {
        let large = parse_large_puts(LARGE);
        assert_eq!(large.len(), 1, "small messages and the admin space do not count: {large:?}");
        assert_eq!(large["dd4b"], LargePuts { shared: 1, copied: 5 });
        assert!(parse_large_puts(SAMPLE).is_empty());
    }

    #[test]
    fn text_without_drops_is_empty_not_an_error() {
        assert!(parse_dropped("# EOF\n").is_empty());
        assert!(parse_dropped("").is_empty());
        assert!(parse_dropped("zenoh_build_info{version=\"1\"} 1\n").is_empty());
        let d = TransportDrops::from_counts(&[]);
        assert!(d.available && d.refused.is_empty() && d.congestion == 0);
    }
}
