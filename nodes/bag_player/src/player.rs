//! Play planning: turns a bag plus `--rate/--loop/--topics/--start/--duration` into a stream
//! of (delay since play start, channel, payload) events.
//!
//! It is a pure iterator with no clock, so pacing is testable without sleeping; the CLI sleeps
//! until `delay_ns` on its own monotonic clock and publishes. Delays are measured from the
//! first message inside the window, so `--start 5` starts publishing at once rather than
//! after five silent seconds.

use std::sync::Arc;

use coax_bag::BagError;
use coax_bag::{BagReader, ChannelInfo, MessageFilter, Messages, Payload};

/// Play options, in the CLI's units.
#[derive(Debug, Clone)]
pub struct PlayOptions {
    /// Speed factor: 2.0 plays twice as fast. Must be finite and > 0.
    pub rate: f64,
    /// Repeat forever.
    pub loop_playback: bool,
    /// Empty = all topics.
    pub topics: Vec<String>,
    /// Skip this many seconds from the bag's first message.
    pub start_s: f64,
    /// Play at most this many seconds of bag time.
    pub duration_s: Option<f64>,
}

impl Default for PlayOptions {
    fn default() -> Self {
        Self { rate: 1.0, loop_playback: false, topics: Vec::new(), start_s: 0.0, duration_s: None }
    }
}

/// One message to publish.
#[derive(Debug, Clone)]
pub struct PlayEvent {
    /// When to publish, ns after play start (already divided by the rate).
    pub delay_ns: u64,
    /// 0 for the first pass, +1 per loop.
    pub iteration: u64,
    pub channel: Arc<ChannelInfo>,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub sequence: u32,
    pub payload: Payload,
}

impl PlayEvent {
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }
    pub fn type_name(&self) -> &str {
        &self.channel.type_name
    }
    pub fn type_hash(&self) -> Option<&str> {
        self.channel.type_hash.as_deref()
    }
}

fn seconds_to_ns(name: &'static str, s: f64) -> Result<u64, BagError> {
    if !s.is_finite() || s < 0.0 {
        return Err(BagError::InvalidOption {
            name,
            reason: format!("{s} is not a finite number of seconds >= 0"),
        });
    }
    Ok((s * 1e9).round() as u64)
}

/// Validates `opts` and returns the event iterator.
pub fn plan<'r>(reader: &'r BagReader, opts: &PlayOptions) -> Result<PlayPlan<'r>, BagError> {
    if !opts.rate.is_finite() || opts.rate <= 0.0 {
        return Err(BagError::InvalidOption {
            name: "rate",
            reason: format!("{} must be finite and > 0", opts.rate),
        });
    }
    let start_offset_ns = seconds_to_ns("start", opts.start_s)?;
    let duration_ns = match opts.duration_s {
        Some(d) if d <= 0.0 => {
            return Err(BagError::InvalidOption { name: "duration", reason: format!("{d} must be > 0") });
        }
        Some(d) => Some(seconds_to_ns("duration", d)?),
        None => None,
    };
    let filter = MessageFilter { topics: opts.topics.clone(), start_offset_ns, duration_ns };
    Ok(PlayPlan {
        reader,
        messages: reader.messages(&filter),
        filter,
        rate: opts.rate,
        looping: opts.loop_playback,
        iteration: 0,
        first_ns: None,
        last_ns: 0,
        pass_count: 0,
        offset_ns: 0,
        done: false,
    })
}

/// Iterator of [`PlayEvent`]s; endless with `loop_playback` unless the window is empty.
pub struct PlayPlan<'r> {
    reader: &'r BagReader,
    messages: Messages<'r>,
    filter: MessageFilter,
    rate: f64,
    looping: bool,
    iteration: u64,
    first_ns: Option<u64>,
    last_ns: u64,
    /// Messages in the first pass (the window is the same every pass).
    pass_count: u64,
    /// Unscaled bag time added for completed passes.
    offset_ns: u64,
    done: bool,
}

impl PlayPlan<'_> {
    /// Bag time between the start of one pass and the next: the window's span plus one mean
    /// inter-message gap, so the message rate stays steady across the wrap instead of the
    /// last and first message going out together.
    fn loop_period_ns(&self) -> u64 {
        let first = self.first_ns.unwrap_or(0);
        let span = self.last_ns.saturating_sub(first);
        let gap = if self.pass_count >= 2 && span > 0 { span / (self.pass_count - 1) } else { 1_000_000_000 };
        span + gap
    }
}

impl Iterator for PlayPlan<'_> {
    type Item = Result<PlayEvent, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        loop {
            match self.messages.next() {
                Some(Ok(m)) => {
                    let first = *self.first_ns.get_or_insert(m.log_time_ns);
                    if self.iteration == 0 {
                        self.pass_count += 1;
                        self.last_ns = self.last_ns.max(m.log_time_ns);
                    }
                    let bag_ns = self.offset_ns + m.log_time_ns.saturating_sub(first);
                    return Some(Ok(PlayEvent {
                        delay_ns: (bag_ns as f64 / self.rate).round() as u64,
                        iteration: self.iteration,
                        channel: m.channel,
                        log_time_ns: m.log_time_ns,
                        publish_time_ns: m.publish_time_ns,
                        sequence: m.sequence,
                        payload: m.data,
                    }));
                }
                Some(Err(e)) => {
                    self.done = true;
                    return Some(Err(e));
                }
                None => {
                    if !self.looping || self.pass_count == 0 {
                        self.done = true;
                        return None;
                    }
                    self.offset_ns += self.loop_period_ns();
                    self.iteration += 1;
                    self.messages = self.reader.messages(&self.filter);
                }
            }
        }
    }
}
