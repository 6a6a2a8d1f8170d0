//! ROS 2 QoS profiles and their compact form inside rmw_zenoh liveliness tokens (interop.md §1.6).
//!
//! `qos_to_keyexpr` (rmw_zenoh `liveliness_utils.cpp`) writes
//! `<rel>:<dur>:<hist>,<depth>:<dl_s>,<dl_ns>:<ls_s>,<ls_ns>:<liv>,<lease_s>,<lease_ns>`, each field
//! the decimal rmw enum/number **only if it differs from rmw_zenoh's default** (RELIABLE, VOLATILE,
//! KEEP_LAST, depth 42, infinite durations, AUTOMATIC), else empty. Profiles are normalized first
//! as `best_available_qos` does (depth 0 → 42, zero duration → infinite) so two spellings of the
//! same profile give the same token.

use std::time::Duration;

use crate::error::WireError;

/// rmw_zenoh's default history depth (qos.cpp: "a popular magic number").
pub const RMW_ZENOH_DEFAULT_DEPTH: u32 = 42;
/// `RMW_DURATION_INFINITE` seconds part.
const INFINITE_SEC: u64 = 9_223_372_036;
/// `RMW_DURATION_INFINITE` nanoseconds part.
const INFINITE_NSEC: u64 = 854_775_807;

/// Delivery guarantee.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Reliability {
    /// retransmit until delivered (`RMW_QOS_POLICY_RELIABILITY_RELIABLE` = 1)
    #[default]
    Reliable,
    /// drop rather than retry (`..._BEST_EFFORT` = 2)
    BestEffort,
}

/// Whether late joiners get old samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Durability {
    /// only samples published after the subscription (`..._VOLATILE` = 2)
    #[default]
    Volatile,
    /// latched (`..._TRANSIENT_LOCAL` = 1); needs zenoh-ext's AdvancedPublisher, not supported here
    TransientLocal,
}

/// How many samples are queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum History {
    /// keep the newest `depth` samples (`..._KEEP_LAST` = 1); depth 0 means rmw_zenoh's 42
    KeepLast(u32),
    /// keep everything (`..._KEEP_ALL` = 2)
    KeepAll,
}

impl Default for History {
    fn default() -> Self {
        Self::KeepLast(RMW_ZENOH_DEFAULT_DEPTH)
    }
}

/// Liveliness kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Liveliness {
    /// (`..._AUTOMATIC` = 1)
    #[default]
    Automatic,
    /// (`..._MANUAL_BY_TOPIC` = 3)
    ManualByTopic,
}

/// A ROS 2 QoS profile. `None` durations are infinite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Qos {
    /// reliability
    pub reliability: Reliability,
    /// durability
    pub durability: Durability,
    /// history and depth
    pub history: History,
    /// deadline, `None` = infinite
    pub deadline: Option<Duration>,
    /// lifespan, `None` = infinite
    pub lifespan: Option<Duration>,
    /// liveliness kind
    pub liveliness: Liveliness,
    /// liveliness lease, `None` = infinite
    pub liveliness_lease: Option<Duration>,
}

impl Qos {
    /// rclcpp's default: RELIABLE, VOLATILE, KEEP_LAST `depth`.
    pub fn reliable(depth: u32) -> Self {
        Self { history: History::KeepLast(depth), ..Self::default() }
    }

    /// rclcpp's `SensorDataQoS`: BEST_EFFORT, VOLATILE, KEEP_LAST 5.
    pub fn sensor_data() -> Self {
        Self { reliability: Reliability::BestEffort, history: History::KeepLast(5), ..Self::default() }
    }

    /// The same profile after rmw_zenoh's `best_available_qos` normalization.
    pub fn normalized(mut self) -> Self {
        if self.history == History::KeepLast(0) {
            self.history = History::KeepLast(RMW_ZENOH_DEFAULT_DEPTH);
        }
        for d in [&mut self.deadline, &mut self.lifespan, &mut self.liveliness_lease] {
            if *d == Some(Duration::ZERO) || d.is_some_and(is_infinite) {
                *d = None;
            }
        }
        self
    }

    /// Queue depth a subscriber uses: `Some(depth)` for KEEP_LAST, `None` (unbounded) for KEEP_ALL.
    pub fn queue_depth(&self) -> Option<usize> {
        match self.normalized().history {
            History::KeepLast(d) => Some(d as usize),
            History::KeepAll => None,
        }
    }

    /// The compact QoS string of a liveliness token.
    pub fn to_keyexpr(&self) -> String {
        let q = self.normalized();
        let reliability = match q.reliability {
            Reliability::Reliable => String::new(),
            Reliability::BestEffort => "2".into(),
        };
        let durability = match q.durability {
            Durability::Volatile => String::new(),
            Durability::TransientLocal => "1".into(),
        };
        // KEEP_ALL comes from rclcpp with depth 0, which best_available_qos turns into 42 (elided)
        let (history, depth) = match q.history {
            History::KeepLast(d) => (String::new(), d),
            History::KeepAll => ("2".into(), RMW_ZENOH_DEFAULT_DEPTH),
        };
        let depth = if depth == RMW_ZENOH_DEFAULT_DEPTH { String::new() } else { depth.to_string() };
        let liveliness = match q.liveliness {
            Liveliness::Automatic => String::new(),
            Liveliness::ManualByTopic => "3".into(),
        };
        let (dl_s, dl_ns) = duration_fields(q.deadline);
        let (ls_s, ls_ns) = duration_fields(q.lifespan);
        let (lease_s, lease_ns) = duration_fields(q.liveliness_lease);
        format!(
            "{reliability}:{durability}:{history},{depth}:{dl_s},{dl_ns}:{ls_s},{ls_ns}:{liveliness},{lease_s},{lease_ns}"
        )
    }

    /// Parse the compact QoS string (the inverse of [`Qos::to_keyexpr`], as `keyexpr_to_qos`).
    pub fn from_keyexpr(text: &str) -> Result<Self, WireError> {
        let bad = |reason| WireError::BadQosString { text: text.to_owned(), reason };
        let parts: Vec<&str> = text.split(':').collect();
        if parts.len() < 6 {
            return Err(bad("fewer than 6 ':'-separated parts"));
        }
        let history: Vec<&str> = parts[2].split(',').collect();
        let deadline: Vec<&str> = parts[3].split(',').collect();
        let lifespan: Vec<&str> = parts[4].split(',').collect();
        let liveliness: Vec<&str> = parts[5].split(',').collect();
        if history.len() < 2 || deadline.len() < 2 || lifespan.len() < 2 || liveliness.len() < 3 {
            return Err(bad("a component has too few ','-separated fields"));
        }
        let reliability = match parts[0] {
            "" | "0" | "1" | "3" => Reliability::Reliable,
            "2" => Reliability::BestEffort,
            _ => return Err(bad("unknown reliability")),
        };
        let durability = match parts[1] {
            "" | "0" | "2" | "3" => Durability::Volatile,
            "1" => Durability::TransientLocal,
            _ => return Err(bad("unknown durability")),
        };
        let depth = match history[1] {
            "" => RMW_ZENOH_DEFAULT_DEPTH,
            s => s.parse::<u32>().map_err(|_| bad("depth is not a number"))?,
        };
        let history = match history[0] {
            "" | "0" | "1" | "3" => History::KeepLast(depth),
            "2" => History::KeepAll,
            _ => return Err(bad("unknown history")),
        };
        let liveliness_kind = match liveliness[0] {
            "" | "0" | "1" | "4" | "5" => Liveliness::Automatic,
            "3" => Liveliness::ManualByTopic,
            _ => return Err(bad("unknown liveliness")),
        };
        let dur = |s: &str, ns: &str| -> Result<Option<Duration>, WireError> {
            let sec = if s.is_empty() {
                INFINITE_SEC
            } else {
                s.parse().map_err(|_| bad("duration is not a number"))?
            };
            let nsec = if ns.is_empty() {
                INFINITE_NSEC
            } else {
                ns.parse().map_err(|_| bad("duration is not a number"))?
            };
            if sec == INFINITE_SEC && nsec == INFINITE_NSEC {
                return Ok(None);
            }
            let extra_sec = nsec / 1_000_000_000;
            Ok(Some(Duration::new(sec.saturating_add(extra_sec), (nsec % 1_000_000_000) as u32)))
        };
        Ok(Self {
            reliability,
            durability,
            history,
            deadline: dur(deadline[0], deadline[1])?,
            lifespan: dur(lifespan[0], lifespan[1])?,
            liveliness: liveliness_kind,
            liveliness_lease: dur(liveliness[1], liveliness[2])?,
        }
        .normalized())
    }
}

fn is_infinite(d: Duration) -> bool {
    d.as_secs() == INFINITE_SEC && u64::from(d.subsec_nanos()) == INFINITE_NSEC
}

/// (sec, nsec) fields of a duration, each empty when equal to the infinite default's field.
fn duration_fields(d: Option<Duration>) -> (String, String) {
    let (sec, nsec) = match d {
        None => (INFINITE_SEC, INFINITE_NSEC),
        Some(d) => (d.as_secs(), u64::from(d.subsec_nanos())),
    };
    let field = |v: u64, default: u64| {
        if v == default { String::new() } else { v.to_string() }
    };
    (field(sec, INFINITE_SEC), field(nsec, INFINITE_NSEC))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn design_md_examples() {
        // rclcpp default, depth 10 (design.md MS example) and depth 7 (MP example)
        assert_eq!(Qos::reliable(10).to_keyexpr(), "::,10:,:,:,,");
        assert_eq!(Qos::reliable(7).to_keyexpr(), "::,7:,:,:,,");
    }

    #[test]
    fn defaults_are_elided() {
        assert_eq!(Qos::default().to_keyexpr(), "::,:,:,:,,");
        // depth 0 is replaced by 42 and zero durations by infinite, as best_available_qos does
        let q = Qos { history: History::KeepLast(0), deadline: Some(Duration::ZERO), ..Qos::default() };
        assert_eq!(q.to_keyexpr(), "::,:,:,:,,");
    }

    #[test]
    fn non_default_fields() {
        assert_eq!(Qos::sensor_data().to_keyexpr(), "2::,5:,:,:,,");
        let latched =
            Qos { durability: Durability::TransientLocal, history: History::KeepLast(1), ..Qos::default() };
        assert_eq!(latched.to_keyexpr(), ":1:,1:,:,:,,");
        let keep_all = Qos { history: History::KeepAll, ..Qos::default() };
        assert_eq!(keep_all.to_keyexpr(), "::2,:,:,:,,");
        let timed = Qos {
            deadline: Some(Duration::new(1, 500)),
            lifespan: Some(Duration::from_secs(3)),
            liveliness: Liveliness::ManualByTopic,
            liveliness_lease: Some(Duration::from_millis(250)),
            ..Qos::reliable(10)
        };
        assert_eq!(timed.to_keyexpr(), "::,10:1,500:3,0:3,0,250000000");
    }

    #[test]
    fn parse_round_trips() {
        let cases = [
            Qos::default(),
            Qos::reliable(10),
            Qos::sensor_data(),
            Qos { history: History::KeepAll, ..Qos::default() },
            Qos {
                durability: Durability::TransientLocal,
                deadline: Some(Duration::new(1, 500)),
                liveliness: Liveliness::ManualByTopic,
                liveliness_lease: Some(Duration::from_millis(250)),
                ..Qos::reliable(3)
            },
        ];
        for q in cases {
            let text = q.to_keyexpr();
            assert_eq!(Qos::from_keyexpr(&text).unwrap(), q, "{text}");
        }
        // explicit (non-elided) spellings from other implementations parse to the same profile
        assert_eq!(Qos::from_keyexpr("1:2:1,10:,:,:,,").unwrap(), Qos::reliable(10));
    }

    #[test]
    fn parse_rejects_malformed() {
        for bad in ["", "::,10", "::,10:,:,:,", "x::,:,:,:,,", "::,ten:,:,:,,", "::,:a,:,:,,", "::,:,:,:9,,"]
        {
            assert!(matches!(Qos::from_keyexpr(bad), Err(WireError::BadQosString { .. })), "{bad:?}");
        }
    }
}
