//! What every node reports on `/diagnostics`: a rate meter for its topics, latency statistics,
//! and the builder of one `DiagnosticStatus` per node (level, message, key/values), in the
//! layout `ros2 topic echo /diagnostics` and rqt_robot_monitor show.

use std::collections::VecDeque;

use coax_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use coax_msgs::std_msgs::Header;

/// Events per second over a sliding window.
#[derive(Debug, Clone)]
pub struct RateMeter {
    window_ns: i64,
    stamps: VecDeque<i64>,
    total: u64,
}

impl RateMeter {
    /// A meter averaging over `window_s` seconds.
    pub fn new(window_s: f64) -> Self {
        Self { window_ns: (window_s.max(1e-3) * 1e9) as i64, stamps: VecDeque::new(), total: 0 }
    }

    /// Count one event at `now_ns`.
    pub fn tick(&mut self, now_ns: i64) {
        self.total += 1;
        self.stamps.push_back(now_ns);
        self.expire(now_ns);
    }

    fn expire(&mut self, now_ns: i64) {
        while self.stamps.front().is_some_and(|&t| now_ns - t > self.window_ns) {
            self.stamps.pop_front();
        }
    }

    /// Events per second at `now_ns`: the events in the window over the window (bursts, such as
    /// several estimates published at once, do not read as a huge rate).
    pub fn hz(&mut self, now_ns: i64) -> f64 {
        self.expire(now_ns);
        self.stamps.len() as f64 * 1e9 / self.window_ns as f64
    }

    /// Events since the start.
    pub fn total(&self) -> u64 {
        self.total
    }
}

/// Latency samples (ns) with median and p99.
#[derive(Debug, Clone, Default)]
pub struct Latency {
    samples_ns: Vec<i64>,
}

impl Latency {
    /// Add one sample.
    pub fn add(&mut self, ns: i64) {
        self.samples_ns.push(ns);
    }
    /// Samples held.
    pub fn len(&self) -> usize {
        self.samples_ns.len()
    }
    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.samples_ns.is_empty()
    }
    /// The `q` quantile (0..=1) in milliseconds, NaN without samples.
    pub fn quantile_ms(&self, q: f64) -> f64 {
        if self.samples_ns.is_empty() {
            return f64::NAN;
        }
        let mut v = self.samples_ns.clone();
        v.sort_unstable();
        let i = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
        v[i] as f64 * 1e-6
    }
    /// Forget the samples (start a new reporting period).
    pub fn clear(&mut self) {
        self.samples_ns.clear();
    }
}

/// One node's status under construction.
#[derive(Debug, Clone)]
pub struct Status {
    status: DiagnosticStatus,
}

impl Status {
    /// `coax: NODE` with `hardware_id`, level OK and message "ok".
    pub fn new(node: &str, hardware_id: &str) -> Self {
        Self {
            status: DiagnosticStatus {
                level: DiagnosticStatus::OK,
                name: format!("coax: {node}"),
                message: "ok".into(),
                hardware_id: hardware_id.to_owned(),
                values: Vec::new(),
            },
        }
    }

    /// Add a key/value.
    pub fn kv(mut self, key: &str, value: impl std::fmt::Display) -> Self {
        self.status.values.push(KeyValue { key: key.to_owned(), value: value.to_string() });
        self
    }

    /// Report one subscription: `{input}_received`, `{input}_lost_in_transport` (gaps in the
    /// publishers' sequence numbers), `{input}_dropped` (dropped here: undecodable, or a full
    /// KEEP_LAST queue) and `{input}_out_of_order`; any loss raises the level to WARN, naming the
    /// input, so a monitor sees that a stream has holes, not only that it is slow.
    pub fn input(self, input: &str, c: &crate::gate::SubscriberCounters) -> Self {
        let s = self
            .kv(&format!("{input}_received"), c.received)
            .kv(&format!("{input}_lost_in_transport"), c.lost_in_transport)
            .kv(&format!("{input}_dropped"), c.dropped())
            .kv(&format!("{input}_out_of_order"), c.out_of_order);
        match (c.lost_in_transport, c.dropped()) {
            (0, 0) => s,
            (lost, 0) => s.warn(format!("{input}: {lost} samples lost in transport")),
            (0, dropped) => s.warn(format!("{input}: {dropped} samples dropped on input")),
            (lost, dropped) => {
                s.warn(format!("{input}: {lost} samples lost in transport, {dropped} dropped on input"))
            }
        }
    }

    /// Report what this node's zenoh runtime dropped before any subscriber saw it
    /// ([`crate::drops`]): `transport_refused_by_acl` (messages from remotes the access control
    /// refused, with `_from` naming each remote's certificate and the kinds),
    /// `transport_withheld_by_acl`, `transport_dropped_congestion` and `transport_dropped_other`;
    /// a refusal or a congestion drop raises the level to WARN. Counters that could not be read
    /// (the admin space off) show as `transport_drops: unavailable`.
    pub fn transport(self, d: &crate::drops::TransportDrops) -> Self {
        use crate::drops::TransportDrops;
        if !d.available {
            return self.kv("transport_drops", "unavailable");
        }
        let mut s = self
            .kv("transport_refused_by_acl", d.refused_total())
            .kv("transport_withheld_by_acl", d.withheld_total())
            .kv("transport_dropped_congestion", d.congestion)
            .kv("transport_dropped_other", d.other);
        if !d.refused.is_empty() {
            let from = TransportDrops::describe(&d.refused);
            s = s.kv("transport_refused_by_acl_from", &from);
            s = s.warn(format!("access control refused {} messages ({from})", d.refused_total()));
        }
        if !d.withheld.is_empty() {
            s = s.kv("transport_withheld_by_acl_from", TransportDrops::describe(&d.withheld));
        }
        if d.congestion > 0 {
            s = s.warn(format!("{} messages dropped by a congested link", d.congestion));
        }
        s.shared_memory(d)
    }

    /// How the large messages left (see [`crate::drops::LargePuts`]): `transport_large_puts_shared`
    /// and `_copied`, per remote in `transport_large_puts_copied_to`, and a WARN when shared
    /// memory was configured but a message went by copy to a remote that takes shared memory
    /// (it took some: the pool was full) or when no large message went through it at all.
    fn shared_memory(self, d: &crate::drops::TransportDrops) -> Self {
        if d.large_puts.is_empty() {
            return self;
        }
        let shared: u64 = d.large_puts.values().map(|p| p.shared).sum();
        let copied: u64 = d.large_puts.values().map(|p| p.copied).sum();
        let mut s = self.kv("transport_large_puts_shared", shared).kv("transport_large_puts_copied", copied);
        let copied_to: Vec<String> = d
            .large_puts
            .iter()
            .filter(|(_, p)| p.copied > 0)
            .map(|(remote, p)| format!("{remote}: {} of {}", p.copied, p.copied + p.shared))
            .collect();
        if !copied_to.is_empty() {
            s = s.kv("transport_large_puts_copied_to", copied_to.join("; "));
        }
        let Some(pool_mib) = d.shm_pool_mib else { return s };
        let fell_back: Vec<String> = d
            .large_puts
            .iter()
            .filter(|(_, p)| p.shared > 0 && p.copied > 0)
            .map(|(remote, p)| format!("{} of {} to {remote}", p.copied, p.copied + p.shared))
            .collect();
        if !fell_back.is_empty() {
            s = s.warn(format!(
                "shared memory fell back to copying ({}): the {pool_mib} MiB pool was full (subscribers still \
                 held its buffers); raise --shm-pool-mib",
                fell_back.join(", ")
            ));
        } else if shared == 0 {
            s = s.warn(format!(
                "shared memory is on ({pool_mib} MiB) but all {copied} large messages were copied: no subscriber \
                 on this host takes shared memory, or the pool is smaller than one message"
            ));
        }
        s
    }

    /// Raise the level to WARN (or keep ERROR) with `message` (messages accumulate with "; ").
    pub fn warn(self, message: impl Into<String>) -> Self {
        self.raise(DiagnosticStatus::WARN, message.into())
    }

    /// Raise the level to ERROR with `message`.
    pub fn error(self, message: impl Into<String>) -> Self {
        self.raise(DiagnosticStatus::ERROR, message.into())
    }

    fn raise(mut self, level: coax_msgs::Octet, message: String) -> Self {
        if self.status.level == DiagnosticStatus::OK {
            self.status.message = message;
        } else {
            self.status.message = format!("{}; {message}", self.status.message);
        }
        self.status.level = coax_msgs::Octet(self.status.level.0.max(level.0));
        self
    }

    /// The status.
    pub fn build(self) -> DiagnosticStatus {
        self.status
    }

    /// A `/diagnostics` message of this status alone.
    pub fn array(self, stamp_ns: u64) -> DiagnosticArray {
        DiagnosticArray { header: Header::new(stamp_ns, ""), status: vec![self.status] }
    }
}

/// How many messages of one large stream a node's shared-memory pool holds, worked out from
/// the first message's size: below two, a subscriber one message behind already gets copies
/// (zenoh falls back to copying when the pool is full). Logged once, and in every report.
#[derive(Debug, Clone)]
pub struct PoolFit {
    stream: &'static str,
    pool_mib: Option<u32>,
    messages: Option<u64>,
}

impl PoolFit {
    /// For `stream` (a diagnostics key part: `raw_frames`, `clouds`) in a pool of `pool_mib`
    /// (`None`: shared memory off, nothing to check).
    pub fn new(stream: &'static str, pool_mib: Option<u32>) -> Self {
        Self { stream, pool_mib, messages: None }
    }

    /// A message of `bytes` is about to be published: the first one sizes the check.
    pub fn observe(&mut self, node: &str, bytes: usize) {
        let (Some(mib), None) = (self.pool_mib, self.messages) else { return };
        let bytes = bytes.max(1) as u64;
        let messages = (u64::from(mib) << 20) / bytes;
        self.messages = Some(messages);
        if messages < 2 {
            let what =
                if messages == 0 { "every one is copied" } else { "a subscriber one behind gets copies" };
            tracing::warn!(
                "{node}: the {mib} MiB shared-memory pool holds {messages} {} of {:.2} MB: {what}; give at least \
                 {} MiB",
                self.stream.replace('_', " "),
                bytes as f64 / 1e6,
                Self::least_mib(bytes)
            );
        }
    }

    /// The pool that holds two messages of `bytes`, with a MiB to spare.
    pub fn least_mib(bytes: u64) -> u64 {
        (2 * bytes).div_ceil(1 << 20) + 1
    }

    /// `shm_pool_<stream>` and a WARN below two.
    pub fn report(&self, s: Status) -> Status {
        let Some(messages) = self.messages else { return s };
        let s = s.kv(&format!("shm_pool_{}", self.stream), messages);
        if messages < 2 {
            s.warn(format!(
                "the shared-memory pool holds {messages} {} (fewer than two)",
                self.stream.replace('_', " ")
            ))
        } else {
            s
        }
    }
}

/// Gaps in the attachment sequence numbers of each publisher (by GID): the samples the
/// transport lost between a publisher and this subscriber.
#[derive(Debug, Clone, Default)]
pub struct GapCounter {
    last: std::collections::HashMap<[u8; 16], i64>,
    lost: u64,
    reordered: u64,
}

impl GapCounter {
    /// Account for one sample of publisher `gid` with sequence number `seq`.
    pub fn observe(&mut self, gid: [u8; 16], seq: i64) {
        match self.last.insert(gid, seq) {
            Some(prev) if seq > prev + 1 => self.lost += (seq - prev - 1) as u64,
            Some(prev) if seq <= prev => self.reordered += 1,
            _ => {}
        }
    }
    /// Samples missing so far (all publishers).
    pub fn lost(&self) -> u64 {
        self.lost
    }
    /// Samples that came out of order or repeated (a publisher that restarted counts here once).
    pub fn reordered(&self) -> u64 {
        self.reordered
    }
    /// Publishers seen.
    pub fn publishers(&self) -> usize {
        self.last.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pool_is_checked_against_the_first_message() {
        const RAW_FRAME: usize = 2048 * 1088 * 2;
        let value =
            |s: &DiagnosticStatus, k: &str| s.values.iter().find(|v| v.key == k).map(|v| v.value.clone());
        let mut small = PoolFit::new("raw_frames", Some(8));
        small.observe("grabber", RAW_FRAME);
        small.observe("grabber", 1); // only the first message sizes it
        let s = small.report(Status::new("grabber", "")).build();
        assert_eq!(value(&s, "shm_pool_raw_frames").as_deref(), Some("1"));
        assert_eq!(s.level, DiagnosticStatus::WARN);
        assert!(s.message.contains("1 raw frames (fewer than two)"), "{}", s.message);
        assert_eq!(PoolFit::least_mib(RAW_FRAME as u64), 10, "two 4.46 MB frames need 8.5 MiB");
        let mut big = PoolFit::new("clouds", Some(64));
        big.observe("merger", 1024 * 544 * 16);
        let s = big.report(Status::new("merger", "")).build();
        assert_eq!(value(&s, "shm_pool_clouds").as_deref(), Some("7"));
        assert_eq!(s.level, DiagnosticStatus::OK);
        let mut off = PoolFit::new("clouds", None);
        off.observe("merger", 1);
        assert!(off.report(Status::new("merger", "")).build().values.is_empty());
    }

    #[test]
    fn rate_latency_and_levels() {
        let mut r = RateMeter::new(1.0);
        for i in 0..11 {
            r.tick(i * 100_000_000);
        }
        // 11 events in the 1 s window ending at 1 s (the first at 0 is 1 s old: still in)
        assert!((r.hz(1_000_000_000) - 11.0).abs() < 1e-9);
        let mut burst = RateMeter::new(2.0);
        (0..3).for_each(|_| burst.tick(0));
        assert_eq!(burst.hz(1), 1.5, "a burst of 3 in a 2 s window");
        assert_eq!(r.hz(5_000_000_000), 0.0, "old events expire");
        assert_eq!(r.total(), 11);
        let mut l = Latency::default();
        (1..=100).for_each(|ms| l.add(ms * 1_000_000));
        assert_eq!((l.quantile_ms(0.5), l.quantile_ms(0.99)), (51.0, 99.0));
        let s =
            Status::new("lens_controller", "sim").kv("rate_hz", 10).warn("not settled").error("gone").build();
        assert_eq!(s.level, DiagnosticStatus::ERROR);
        assert_eq!(s.message, "not settled; gone");
        assert_eq!(s.values[0].value, "10");
        let mut g = GapCounter::default();
        for (gid, seq) in [(1u8, 1), (1, 2), (2, 7), (1, 5), (2, 8), (1, 5)] {
            g.observe([gid; 16], seq);
        }
        assert_eq!((g.lost(), g.reordered(), g.publishers()), (2, 1, 2), "3 and 4 of publisher 1 are lost");
    }
}
