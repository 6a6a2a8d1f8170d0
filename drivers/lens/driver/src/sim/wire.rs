//! The simulated LD4's byte interface: request bytes in (through the protocol crate's
//! [`RequestParser`]), reply bytes out (through [`Reply::encode`]), with faults injected on the
//! way for the driver's fault tests.

use std::time::Duration;

use coax_lens_protocol::{ParseError, Reply, Request, RequestParser};

use super::model::{SimLens, SimLensConfig};
use crate::error::Result;

/// A fault to inject. Counts are "the next n"; several faults can be armed at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The next `n` requests are lost on the way in: no effect, no reply (a device that hangs).
    Deaf(u32),
    /// The next `n` silent set commands (`Aw`, `PwDA`) are lost; queries are still answered.
    DropSets(u32),
    /// The next `n` replies are preceded by `len` random bytes.
    Garbage {
        /// replies affected
        replies: u32,
        /// random bytes before each
        len: usize,
    },
    /// The next `n` replies carrying a CRC have one CRC bit flipped.
    CorruptCrc(u32),
    /// The next `n` replies are cut after their first half.
    Truncate(u32),
    /// The next `n` chunks of bytes from the host arrive with one bit flipped in their last
    /// byte (a request with a bad CRC, which the firmware answers with an error reply).
    CorruptRequest(u32),
}

/// Counts of what the simulated device saw and did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WireStats {
    /// well-formed requests handled
    pub requests: u64,
    /// requests lost to `Deaf` / `DropSets`
    pub requests_lost: u64,
    /// requests with a bad CRC (answered with an error reply)
    pub bad_crc_requests: u64,
    /// bytes that started no request
    pub garbage_bytes: u64,
    /// replies sent
    pub replies: u64,
    /// replies mangled by a fault
    pub replies_mangled: u64,
}

/// The simulated device's wire side.
#[derive(Debug, Clone)]
pub struct SimWire {
    lens: SimLens,
    parser: RequestParser,
    deaf: u32,
    drop_sets: u32,
    garbage: (u32, usize),
    corrupt_crc: u32,
    truncate: u32,
    corrupt_request: u32,
    rng: u64,
    history: Vec<Request>,
    stats: WireStats,
}

impl SimWire {
    /// A device powered on at `now`.
    pub fn new(cfg: SimLensConfig, now: Duration) -> Result<Self> {
        Ok(Self {
            lens: SimLens::new(cfg, now)?,
            parser: RequestParser::new(),
            deaf: 0,
            drop_sets: 0,
            garbage: (0, 0),
            corrupt_crc: 0,
            truncate: 0,
            corrupt_request: 0,
            rng: 0x9E37_79B9_7F4A_7C15,
            history: Vec::new(),
            stats: WireStats::default(),
        })
    }

    /// The lens model (truth, configuration, test shortcuts).
    pub fn lens(&mut self) -> &mut SimLens {
        &mut self.lens
    }

    /// Arms a fault.
    pub fn inject(&mut self, fault: Fault) {
        match fault {
            Fault::Deaf(n) => self.deaf += n,
            Fault::DropSets(n) => self.drop_sets += n,
            Fault::Garbage { replies, len } => self.garbage = (self.garbage.0 + replies, len),
            Fault::CorruptCrc(n) => self.corrupt_crc += n,
            Fault::Truncate(n) => self.truncate += n,
            Fault::CorruptRequest(n) => self.corrupt_request += n,
        }
    }

    /// Disarms every fault.
    pub fn clear_faults(&mut self) {
        self.deaf = 0;
        self.drop_sets = 0;
        self.garbage = (0, 0);
        self.corrupt_crc = 0;
        self.truncate = 0;
        self.corrupt_request = 0;
    }

    /// Every well-formed request handled so far, in order.
    pub fn history(&self) -> &[Request] {
        &self.history
    }

    /// Counters.
    pub fn stats(&self) -> WireStats {
        self.stats
    }

    /// Power cycle (USB unplug + replug): firmware state and half-received requests are lost.
    pub fn power_cycle(&mut self, now: Duration) {
        self.lens.power_cycle(now);
        self.parser.clear();
    }

    /// The line has been quiet: a half-received request is given up (as a real device's
    /// inter-byte timeout would), so it cannot swallow the next one.
    pub fn line_idle(&mut self) {
        if !self.parser.pending().is_empty() {
            self.stats.garbage_bytes += self.parser.pending().len() as u64;
            self.parser.clear();
        }
    }

    /// Whether part of a request is waiting for the rest.
    pub fn has_partial_request(&self) -> bool {
        !self.parser.pending().is_empty()
    }

    /// Takes bytes from the host at `now`; returns the bytes the device sends back.
    pub fn receive(&mut self, now: Duration, bytes: &[u8]) -> Vec<u8> {
        if self.corrupt_request > 0 && !bytes.is_empty() {
            self.corrupt_request -= 1;
            let mut corrupted = bytes.to_vec();
            if let Some(last) = corrupted.last_mut() {
                *last ^= 0x10;
            }
            self.parser.feed(&corrupted);
        } else {
            self.parser.feed(bytes);
        }
        let mut out = Vec::new();
        while let Some(event) = self.parser.poll() {
            match event {
                Ok(request) => {
                    if self.deaf > 0 {
                        self.deaf -= 1;
                        self.stats.requests_lost += 1;
                        continue;
                    }
                    if request.expected_reply().is_none() && self.drop_sets > 0 {
                        self.drop_sets -= 1;
                        self.stats.requests_lost += 1;
                        continue;
                    }
                    self.stats.requests += 1;
                    self.history.push(request);
                    if let Some(reply) = self.lens.handle(now, request) {
                        self.send(reply, &mut out);
                    }
                }
                Err(ParseError::Crc { .. }) => {
                    self.stats.bad_crc_requests += 1;
                    let reply = self.lens.crc_error_reply();
                    self.send(reply, &mut out);
                }
                Err(_) => self.stats.garbage_bytes += 1,
            }
        }
        out
    }

    fn send(&mut self, reply: Reply, out: &mut Vec<u8>) {
        self.stats.replies += 1;
        let mut frame = reply.encode().to_vec();
        let mut mangled = false;
        if self.garbage.0 > 0 {
            self.garbage.0 -= 1;
            for _ in 0..self.garbage.1 {
                out.push(self.next_random());
            }
            mangled = true;
        }
        let has_crc = !matches!(reply, Reply::Ready | Reply::LegacyCrcError);
        if self.corrupt_crc > 0 && has_crc {
            self.corrupt_crc -= 1;
            let at = frame.len() - 4; // CRC low byte, before CRC high and CR LF
            frame[at] ^= 0x01;
            mangled = true;
        }
        if self.truncate > 0 {
            self.truncate -= 1;
            frame.truncate(frame.len() / 2);
            mangled = true;
        }
        if mangled {
            self.stats.replies_mangled += 1;
        }
        out.extend_from_slice(&frame);
    }

    /// xorshift64*: reproducible garbage without a dependency.
    fn next_random(&mut self) -> u8 {
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        (self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 56) as u8
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use coax_lens_protocol::{ReplyKind, parse_replies};

    fn wire() -> SimWire {
        SimWire::new(SimLensConfig::default(), Duration::ZERO).unwrap()
    }

    #[test]
    fn answers_requests_split_anywhere() {
        let mut w = wire();
        let bytes: Vec<u8> = [Request::Handshake, Request::FirmwareType, Request::GetFocalPower]
            .iter()
            .flat_map(|r| r.encode().to_vec())
            .collect();
        let mut out = Vec::new();
        for b in bytes {
            out.extend(w.receive(Duration::ZERO, &[b]));
        }
        let replies: Vec<ReplyKind> = parse_replies(&out).into_iter().map(|r| r.unwrap().kind()).collect();
        assert_eq!(replies, [ReplyKind::Ready, ReplyKind::FirmwareType, ReplyKind::FocalPower]);
    }

    #[test]
    fn a_bad_crc_gets_an_error_reply() {
        let mut w = wire();
        let mut frame = Request::GetMode.encode().to_vec();
        frame[4] ^= 0x80;
        let out = w.receive(Duration::ZERO, &frame);
        let replies = parse_replies(&out);
        assert!(matches!(replies[..], [Ok(Reply::DeviceError(_))]), "{replies:?}");
        assert_eq!(w.stats().bad_crc_requests, 1);
    }

    #[test]
    fn faults_apply_to_the_next_n_only() {
        let mut w = wire();
        w.inject(Fault::CorruptCrc(1));
        let q = Request::GetMode.encode();
        let first = parse_replies(&w.receive(Duration::ZERO, &q));
        assert!(first.iter().all(Result::is_err), "{first:?}");
        let second = parse_replies(&w.receive(Duration::ZERO, &q));
        assert_eq!(second, vec![Ok(Reply::ActiveMode(1))]);

        w.inject(Fault::Deaf(1));
        assert!(w.receive(Duration::ZERO, &q).is_empty());
        assert_eq!(parse_replies(&w.receive(Duration::ZERO, &q)), vec![Ok(Reply::ActiveMode(1))]);
        assert_eq!(w.stats().requests_lost, 1);
    }
}
