//! `--max-write-mib-s`: the recording's file writes paced to a bandwidth, so a slow disk can be
//! had on any machine. The writer thread blocks in `write` exactly as it would on a disk that
//! accepts only so many bytes per second (the kernel's page cache otherwise hides a slow disk
//! for gigabytes); what the recorder does then (its queues fill, samples are dropped and
//! counted) is what it does on a real slow disk. This is how `coax bench record` measures loss
//! accounting without a cgroup or a device-mapper throttle, neither of which CI offers.

use std::io::{Seek, SeekFrom, Write};
use std::time::{Duration, Instant};

/// When the next write may start: a disk of `bytes_per_s` with no burst allowance beyond one
/// write. Pure arithmetic on the caller's clock, so it is tested without sleeping.
#[derive(Debug, Clone)]
pub struct Pacer {
    bytes_per_s: f64,
    /// ns (caller's clock) until which the disk is busy with what it was already given
    busy_until_ns: u64,
}

impl Pacer {
    /// A pacer for `bytes_per_s` (> 0, finite; checked by the caller).
    pub fn new(bytes_per_s: f64) -> Self {
        Self { bytes_per_s, busy_until_ns: 0 }
    }

    /// `bytes` handed to the disk at `now_ns`: how long the caller must wait before the disk has
    /// taken them (zero while it is idle enough).
    pub fn admit(&mut self, now_ns: u64, bytes: usize) -> Duration {
        let start = self.busy_until_ns.max(now_ns);
        let cost_ns = (bytes as f64 / self.bytes_per_s * 1e9).round() as u64;
        self.busy_until_ns = start.saturating_add(cost_ns);
        Duration::from_nanos(self.busy_until_ns - now_ns)
    }
}

/// A sink whose writes are paced by a [`Pacer`] (or not paced at all, `None`).
#[derive(Debug)]
pub struct LimitedWrite<W> {
    inner: W,
    pacer: Option<Pacer>,
    epoch: Instant,
    /// time spent blocked by the limit
    waited: Duration,
}

impl<W> LimitedWrite<W> {
    /// Wrap `inner`, limited to `mib_per_s` MiB/s when given.
    pub fn new(inner: W, mib_per_s: Option<f64>) -> Self {
        Self {
            inner,
            pacer: mib_per_s.map(|m| Pacer::new(m * 1024.0 * 1024.0)),
            epoch: Instant::now(),
            waited: Duration::ZERO,
        }
    }

    /// Time the writes spent waiting on the limit so far.
    pub fn waited(&self) -> Duration {
        self.waited
    }
}

impl<W: Write> Write for LimitedWrite<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        // the real write's own time counts toward the paced disk's: the clock is read before it
        let before = self.epoch.elapsed();
        let n = self.inner.write(buf)?;
        if let Some(p) = &mut self.pacer {
            let before_ns = u64::try_from(before.as_nanos()).unwrap_or(u64::MAX);
            let busy = p.admit(before_ns, n);
            let taken = self.epoch.elapsed().saturating_sub(before);
            if let Some(wait) = busy.checked_sub(taken).filter(|w| !w.is_zero()) {
                std::thread::sleep(wait);
                self.waited += wait;
            }
        }
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for LimitedWrite<W> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

/// Check a `--max-write-mib-s` value.
pub fn check_limit(mib_per_s: f64) -> Result<f64, String> {
    if mib_per_s.is_finite() && mib_per_s > 0.0 && mib_per_s <= 1.0e6 {
        Ok(mib_per_s)
    } else {
        Err(format!("--max-write-mib-s {mib_per_s}: expected a bandwidth in MiB/s, 0 < MiB/s <= 1e6"))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn pacer_spaces_writes_by_their_size_over_the_bandwidth() {
        // 1000 bytes/ms: a 5000-byte write keeps the disk busy 5 ms
        let mut p = Pacer::new(1.0e6);
        assert_eq!(p.admit(0, 5000), Duration::from_millis(5));
        // the next write at 5 ms (after the caller waited) costs its own 2 ms
        assert_eq!(p.admit(5 * MS, 2000), Duration::from_millis(2));
        // a write arriving while the disk is still busy waits for the backlog too
        assert_eq!(p.admit(6 * MS, 1000), Duration::from_millis(2));
        // an idle disk does not bank bandwidth: after a pause a write costs only itself
        assert_eq!(p.admit(100 * MS, 3000), Duration::from_millis(3));
    }

    #[test]
    fn pacer_over_many_writes_holds_the_bandwidth() {
        // 4.5 MB frames at 40 MiB/s, written back to back: the disk's clock after n frames is
        // n * size / bandwidth, whatever the write sizes
        let bw = 40.0 * 1024.0 * 1024.0;
        let mut p = Pacer::new(bw);
        let mut now = 0u64;
        let frame = 4_456_512usize;
        for _ in 0..100 {
            // BufWriter passes a large frame through in one write; a header goes as a small one
            now += p.admit(now, 64).as_nanos() as u64;
            now += p.admit(now, frame).as_nanos() as u64;
        }
        let expected_s = 100.0 * (frame + 64) as f64 / bw;
        assert!((now as f64 / 1e9 - expected_s).abs() < 1e-6, "{now} ns vs {expected_s} s");
    }

    #[test]
    fn unlimited_and_limited_sinks_write_the_same_bytes() {
        let mut plain = LimitedWrite::new(std::io::Cursor::new(Vec::new()), None);
        let mut slow = LimitedWrite::new(std::io::Cursor::new(Vec::new()), Some(1000.0));
        for w in [&mut plain, &mut slow] {
            w.write_all(b"abc").unwrap();
            w.seek(SeekFrom::Start(1)).unwrap();
            w.write_all(b"Z").unwrap();
            w.flush().unwrap();
        }
        assert_eq!(plain.inner.get_ref(), b"aZc");
        assert_eq!(slow.inner.get_ref(), b"aZc");
        assert_eq!(plain.waited(), Duration::ZERO);
    }

    #[test]
    fn limits_are_checked() {
        assert!(check_limit(40.0).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 2.0e6] {
            assert!(check_limit(bad).unwrap_err().contains("--max-write-mib-s"), "{bad}");
        }
    }
}
