//! QoS profiles and their rosbag2 `offered_qos_profiles` channel-metadata rendering.
//!
//! The ros2 MCAP profile requires the `offered_qos_profiles` key: a YAML sequence with one
//! mapping per publisher seen on the topic. rosbag2 (Iron and later) writes the policies as
//! lower-case strings (`keep_last`, `reliable`, `volatile`, `automatic`) and durations as
//! `{sec, nsec}`; an infinite duration is RMW_DURATION_INFINITE = (9223372036, 854775807).
//! `ros2 bag play` re-offers these policies, so they must describe what the publisher offered.

/// History policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum History {
    SystemDefault,
    KeepLast,
    KeepAll,
}

/// Reliability policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    SystemDefault,
    Reliable,
    BestEffort,
}

/// Durability policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    SystemDefault,
    TransientLocal,
    Volatile,
}

/// Liveliness policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveliness {
    SystemDefault,
    Automatic,
    ManualByTopic,
}

/// A ROS 2 QoS profile as offered by a publisher. Durations are `None` for infinite.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QosProfile {
    pub history: History,
    pub depth: u32,
    pub reliability: Reliability,
    pub durability: Durability,
    pub deadline_ns: Option<u64>,
    pub lifespan_ns: Option<u64>,
    pub liveliness: Liveliness,
    pub liveliness_lease_duration_ns: Option<u64>,
    pub avoid_ros_namespace_conventions: bool,
}

impl Default for QosProfile {
    /// rclcpp's default publisher profile: keep-last 10, reliable, volatile.
    fn default() -> Self {
        Self {
            history: History::KeepLast,
            depth: 10,
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            deadline_ns: None,
            lifespan_ns: None,
            liveliness: Liveliness::Automatic,
            liveliness_lease_duration_ns: None,
            avoid_ros_namespace_conventions: false,
        }
    }
}

impl QosProfile {
    /// `rmw_qos_profile_sensor_data`: keep-last 5, best effort, volatile.
    pub fn sensor_data() -> Self {
        Self { depth: 5, reliability: Reliability::BestEffort, ..Self::default() }
    }

    /// One YAML sequence entry (starts with `- `), lines joined by `\n`, no trailing newline.
    pub fn to_rosbag2_yaml_entry(&self) -> String {
        let history = match self.history {
            History::SystemDefault => "system_default",
            History::KeepLast => "keep_last",
            History::KeepAll => "keep_all",
        };
        let reliability = match self.reliability {
            Reliability::SystemDefault => "system_default",
            Reliability::Reliable => "reliable",
            Reliability::BestEffort => "best_effort",
        };
        let durability = match self.durability {
            Durability::SystemDefault => "system_default",
            Durability::TransientLocal => "transient_local",
            Durability::Volatile => "volatile",
        };
        let liveliness = match self.liveliness {
            Liveliness::SystemDefault => "system_default",
            Liveliness::Automatic => "automatic",
            Liveliness::ManualByTopic => "manual_by_topic",
        };
        let (dl_s, dl_ns) = duration_sec_nsec(self.deadline_ns);
        let (ls_s, ls_ns) = duration_sec_nsec(self.lifespan_ns);
        let (ll_s, ll_ns) = duration_sec_nsec(self.liveliness_lease_duration_ns);
        format!(
            "- history: {history}\n  depth: {depth}\n  reliability: {reliability}\n  \
             durability: {durability}\n  deadline:\n    sec: {dl_s}\n    nsec: {dl_ns}\n  \
             lifespan:\n    sec: {ls_s}\n    nsec: {ls_ns}\n  liveliness: {liveliness}\n  \
             liveliness_lease_duration:\n    sec: {ll_s}\n    nsec: {ll_ns}\n  \
             avoid_ros_namespace_conventions: {avoid}",
            depth = self.depth,
            avoid = self.avoid_ros_namespace_conventions,
        )
    }
}

/// RMW_DURATION_INFINITE as rosbag2 writes it.
const INFINITE_SEC: u64 = 9_223_372_036;
const INFINITE_NSEC: u64 = 854_775_807;

fn duration_sec_nsec(d_ns: Option<u64>) -> (u64, u64) {
    match d_ns {
        None => (INFINITE_SEC, INFINITE_NSEC),
        Some(ns) => (ns / 1_000_000_000, ns % 1_000_000_000),
    }
}

/// The `offered_qos_profiles` metadata value for a list of profiles (`[]` when empty, which is
/// what rosbags writes and rosbag2 accepts).
pub fn offered_qos_profiles_yaml(profiles: &[QosProfile]) -> String {
    if profiles.is_empty() {
        return "[]".to_string();
    }
    profiles.iter().map(QosProfile::to_rosbag2_yaml_entry).collect::<Vec<_>>().join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_profile_yaml_is_rosbag2_layout() {
        let y = offered_qos_profiles_yaml(&[QosProfile::default()]);
        let expected = "- history: keep_last\n  depth: 10\n  reliability: reliable\n  \
                        durability: volatile\n  deadline:\n    sec: 9223372036\n    \
                        nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    \
                        nsec: 854775807\n  liveliness: automatic\n  \
                        liveliness_lease_duration:\n    sec: 9223372036\n    \
                        nsec: 854775807\n  avoid_ros_namespace_conventions: false";
        assert_eq!(y, expected);
    }

    #[test]
    fn finite_durations_split_into_sec_nsec() {
        let q = QosProfile { deadline_ns: Some(1_500_000_000), ..QosProfile::sensor_data() };
        let y = q.to_rosbag2_yaml_entry();
        assert!(y.contains("deadline:\n    sec: 1\n    nsec: 500000000"), "{y}");
        assert!(y.contains("reliability: best_effort"), "{y}");
        assert!(y.contains("depth: 5"), "{y}");
        assert_eq!(offered_qos_profiles_yaml(&[]), "[]");
    }
}
