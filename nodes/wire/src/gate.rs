//! Receive-side bookkeeping shared by typed and raw subscribers: the sample inbox, drop counters
//! and the rate-limited warning.
//!
//! A subscriber must survive anything the network hands it (foreign publishers, old rmw_zenoh
//! attachment formats, garbage), so bad samples are counted and dropped, never returned as errors
//! that a node's `?` would turn into an exit. A flood of bad samples must not flood the log
//! either: at most one warning per [`WARN_INTERVAL`] per subscriber, carrying the number of
//! warnings suppressed since the previous one.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

/// Minimum time between two drop warnings of one subscriber.
pub const WARN_INTERVAL: Duration = Duration::from_secs(1);

/// Snapshot of a subscriber's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SubscriberCounters {
    /// samples handed to the caller
    pub received: u64,
    /// samples without an attachment (rmw_zenoh drops these too: "Unable to obtain attachment")
    pub dropped_no_attachment: u64,
    /// samples whose attachment is not the 33-byte format
    pub dropped_bad_attachment: u64,
    /// samples whose payload did not decode as the subscribed type
    pub dropped_decode: u64,
    /// samples whose key is not an rmw_zenoh topic key (raw subscribers only)
    pub dropped_bad_key: u64,
    /// oldest samples discarded because a KEEP_LAST queue was full (the caller was too slow)
    pub dropped_queue_full: u64,
    /// samples that never arrived: gaps in each publisher's attachment sequence numbers, counted
    /// as samples arrive (before the queue), so the transport's loss and this subscriber's own
    /// drops are told apart
    pub lost_in_transport: u64,
    /// samples that arrived out of order or repeated (a publisher that restarted counts once)
    pub out_of_order: u64,
    /// publishers (GIDs) seen
    pub publishers: u64,
}

impl SubscriberCounters {
    /// All samples that were dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.dropped_no_attachment
            + self.dropped_bad_attachment
            + self.dropped_decode
            + self.dropped_bad_key
            + self.dropped_queue_full
    }
}

/// Why a sample was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum DropReason {
    NoAttachment,
    BadAttachment,
    Decode,
    BadKey,
}

/// Live counters, shareable with a diagnostics task via [`CountersHandle`].
#[derive(Debug, Default)]
pub(crate) struct Counters {
    received: AtomicU64,
    no_attachment: AtomicU64,
    bad_attachment: AtomicU64,
    decode: AtomicU64,
    bad_key: AtomicU64,
    queue_full: AtomicU64,
    lost_in_transport: AtomicU64,
    out_of_order: AtomicU64,
    publishers: AtomicU64,
    gaps: Mutex<crate::diag::GapCounter>,
}

impl Counters {
    /// Account for an arriving sample's attachment (called on zenoh's receive thread).
    pub(crate) fn arrived(&self, gid: [u8; 16], sequence_number: i64) {
        let mut g = self.gaps.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        g.observe(gid, sequence_number);
        self.lost_in_transport.store(g.lost(), Ordering::Relaxed);
        self.out_of_order.store(g.reordered(), Ordering::Relaxed);
        self.publishers.store(g.publishers() as u64, Ordering::Relaxed);
    }
}

/// A cloneable read handle on a subscriber's counters.
#[derive(Debug, Clone)]
pub struct CountersHandle(pub(crate) Arc<Counters>);

impl CountersHandle {
    /// Current values.
    pub fn get(&self) -> SubscriberCounters {
        let c = &self.0;
        SubscriberCounters {
            received: c.received.load(Ordering::Relaxed),
            dropped_no_attachment: c.no_attachment.load(Ordering::Relaxed),
            dropped_bad_attachment: c.bad_attachment.load(Ordering::Relaxed),
            dropped_decode: c.decode.load(Ordering::Relaxed),
            dropped_bad_key: c.bad_key.load(Ordering::Relaxed),
            dropped_queue_full: c.queue_full.load(Ordering::Relaxed),
            lost_in_transport: c.lost_in_transport.load(Ordering::Relaxed),
            out_of_order: c.out_of_order.load(Ordering::Relaxed),
            publishers: c.publishers.load(Ordering::Relaxed),
        }
    }
}

/// Admits one event per interval and counts the rest; pure, the caller passes the time.
#[derive(Debug)]
pub struct WarnLimiter {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl WarnLimiter {
    /// A limiter admitting one event per `interval`.
    pub fn new(interval: Duration) -> Self {
        Self { interval, last: None, suppressed: 0 }
    }

    /// `Some(n)` if an event at `now` may be reported (`n` events were suppressed since the last
    /// report), `None` if it must be suppressed.
    pub fn admit(&mut self, now: Instant) -> Option<u64> {
        match self.last {
            Some(last) if now.saturating_duration_since(last) < self.interval => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

/// Counters + limiter of one subscriber.
#[derive(Debug)]
pub(crate) struct Gate {
    pub(crate) key: String,
    pub(crate) counters: Arc<Counters>,
    limiter: WarnLimiter,
}

impl Gate {
    pub(crate) fn new(key: String, counters: Arc<Counters>) -> Self {
        Self { key, counters, limiter: WarnLimiter::new(WARN_INTERVAL) }
    }

    pub(crate) fn accept(&self) {
        self.counters.received.fetch_add(1, Ordering::Relaxed);
    }

    pub(crate) fn drop_sample(&mut self, why: DropReason, sample_key: &str, detail: &dyn std::fmt::Display) {
        let counter = match why {
            DropReason::NoAttachment => &self.counters.no_attachment,
            DropReason::BadAttachment => &self.counters.bad_attachment,
            DropReason::Decode => &self.counters.decode,
            DropReason::BadKey => &self.counters.bad_key,
        };
        counter.fetch_add(1, Ordering::Relaxed);
        if let Some(suppressed) = self.limiter.admit(Instant::now()) {
            tracing::warn!(
                subscriber = %self.key,
                sample_key,
                reason = ?why,
                suppressed_since_last_warning = suppressed,
                "dropping sample: {detail}"
            );
        }
    }
}

/// Sample queue between zenoh's callback (network thread) and the subscriber's `recv`.
///
/// Decoding happens in `recv`, on the caller's task, so a 4.5 MB frame never stalls zenoh's
/// receive thread. KEEP_LAST drops the oldest sample when full (what rmw_zenoh does); KEEP_ALL is
/// unbounded.
#[derive(Debug)]
pub(crate) struct Inbox<T> {
    queue: Mutex<VecDeque<T>>,
    capacity: Option<usize>,
    notify: Notify,
    closed: AtomicBool,
    counters: Arc<Counters>,
}

impl<T> Inbox<T> {
    pub(crate) fn new(capacity: Option<usize>, counters: Arc<Counters>) -> Arc<Self> {
        Arc::new(Self {
            queue: Mutex::new(VecDeque::new()),
            capacity: capacity.map(|c| c.max(1)),
            notify: Notify::new(),
            closed: AtomicBool::new(false),
            counters,
        })
    }

    fn lock(&self) -> MutexGuard<'_, VecDeque<T>> {
        // a panic while holding this lock cannot leave the deque inconsistent; keep going
        self.queue.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    pub(crate) fn push(&self, item: T) {
        {
            let mut q = self.lock();
            if let Some(cap) = self.capacity {
                while q.len() >= cap {
                    q.pop_front();
                    self.counters.queue_full.fetch_add(1, Ordering::Relaxed);
                }
            }
            q.push_back(item);
        }
        self.notify.notify_one();
    }

    pub(crate) fn close(&self) {
        self.closed.store(true, Ordering::Release);
        self.notify.notify_one();
    }

    /// Next item, or `None` once closed and drained.
    pub(crate) async fn pop(&self) -> Option<T> {
        loop {
            if let Some(item) = self.lock().pop_front() {
                return Some(item);
            }
            if self.closed.load(Ordering::Acquire) {
                return None;
            }
            // notify_one stores a permit when nobody waits, so a push between the check above
            // and this await is not lost
            self.notify.notified().await;
        }
    }

    pub(crate) fn try_pop(&self) -> Option<T> {
        self.lock().pop_front()
    }
}

/// Closes the inbox when zenoh drops the subscriber callback (undeclare or session close).
pub(crate) struct CloseOnDrop<T>(pub(crate) Arc<Inbox<T>>);

impl<T> std::ops::Drop for CloseOnDrop<T> {
    fn drop(&mut self) {
        self.0.close();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn limiter_admits_one_per_interval_and_counts_the_rest() {
        let t0 = Instant::now();
        let mut l = WarnLimiter::new(Duration::from_secs(1));
        assert_eq!(l.admit(t0), Some(0));
        assert_eq!(l.admit(t0 + Duration::from_millis(10)), None);
        assert_eq!(l.admit(t0 + Duration::from_millis(999)), None);
        assert_eq!(l.admit(t0 + Duration::from_millis(1000)), Some(2));
        assert_eq!(l.admit(t0 + Duration::from_millis(1500)), None);
        assert_eq!(l.admit(t0 + Duration::from_secs(5)), Some(1));
    }

    #[test]
    fn keep_last_inbox_drops_oldest_and_counts() {
        let counters = Arc::new(Counters::default());
        let inbox = Inbox::new(Some(2), counters.clone());
        for i in 0..5 {
            inbox.push(i);
        }
        assert_eq!(inbox.try_pop(), Some(3));
        assert_eq!(inbox.try_pop(), Some(4));
        assert_eq!(inbox.try_pop(), None);
        assert_eq!(CountersHandle(counters).get().dropped_queue_full, 3);
    }

    #[tokio::test]
    async fn inbox_drains_then_reports_closed() {
        let inbox = Inbox::new(None, Arc::new(Counters::default()));
        let guard = CloseOnDrop(inbox.clone());
        inbox.push(1);
        inbox.push(2);
        drop(guard);
        let t = Duration::from_secs(5);
        assert_eq!(tokio::time::timeout(t, inbox.pop()).await.unwrap(), Some(1));
        assert_eq!(tokio::time::timeout(t, inbox.pop()).await.unwrap(), Some(2));
        assert_eq!(tokio::time::timeout(t, inbox.pop()).await.unwrap(), None);
    }

    #[tokio::test]
    async fn pop_wakes_on_push_from_another_thread() {
        let inbox: Arc<Inbox<u32>> = Inbox::new(Some(4), Arc::new(Counters::default()));
        let pusher = inbox.clone();
        let thread = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            pusher.push(7);
        });
        assert_eq!(tokio::time::timeout(Duration::from_secs(5), inbox.pop()).await.unwrap(), Some(7));
        thread.join().unwrap();
    }
}
