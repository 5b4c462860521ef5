//! QoS of every topic, built in one place (the README's topic table), with the config's
//! `qos.<topic>` overrides applied on top.
//!
//! - `state` subscription: best effort, so it matches reliable *and* best-effort publishers
//!   (a reliable reader would not match a best-effort writer). Depth 1: only the newest state
//!   matters to the controller.
//! - `reference` subscription: reliable, volatile, depth 10: matches `ros2 topic pub` (Jazzy:
//!   reliable, volatile, depth 10; Humble: reliable, transient local, depth 1 — a volatile
//!   reader matches both) and gets its single `--once` message reliably.
//! - `command` publisher: reliable, volatile, depth 1: matches rclpy's default reliable
//!   subscriptions and best-effort ones.
//! - `status`: reliable, depth 1 (`ros2 topic echo` adapts to the publisher's QoS).
//! - `model`: reliable, transient local, depth 1: latched, a late subscriber gets the model.
//! - `/diagnostics`: reliable, volatile, depth 10 (as `diagnostic_updater`).
//! - `/parameter_events`: reliable, volatile, depth 1000 (rclcpp's parameter events profile).
//! - The plant's `state` publisher: reliable, depth 1 (matches both kinds of readers); its
//!   `command` subscription: best effort, depth 1.

use crate::config::{Durability as CDur, QosOverride, Reliability as CRel};
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::QosProfile;
use std::time::Duration;

fn base(reliable: bool, transient: bool, depth: usize) -> QosProfile {
    let q = QosProfile::subscription_default();
    let q = if reliable {
        // a full send window must never stall the control loop: wait at most 1 ms
        q.reliability_reliable(WhenFull::Wait(Duration::from_millis(1)))
    } else {
        q.reliability_best_effort()
    };
    let q = q.durability(if transient {
        Durability::TransientLocal
    } else {
        Durability::Volatile
    });
    q.history(History::KeepLast { depth })
}

fn apply(mut q: QosProfile, o: &QosOverride) -> QosProfile {
    if let Some(r) = o.reliability {
        q = match r {
            CRel::Reliable => q.reliability_reliable(WhenFull::Wait(Duration::from_millis(1))),
            CRel::BestEffort => q.reliability_best_effort(),
        };
    }
    if let Some(d) = o.durability {
        q = q.durability(match d {
            CDur::Volatile => Durability::Volatile,
            CDur::TransientLocal => Durability::TransientLocal,
        });
    }
    if let Some(d) = o.depth {
        q = q.history(History::KeepLast { depth: d });
    }
    q
}

/// Whether a profile is reliable.
pub fn is_reliable(q: &QosProfile) -> bool {
    matches!(q.reliability, Reliability::Reliable { .. })
}

/// A profile as a recording describes it (`offered_qos_profiles`).
pub fn describe(q: &QosProfile) -> crate::record::QosDesc {
    crate::record::QosDesc {
        reliable: is_reliable(q),
        transient_local: q.durability == Durability::TransientLocal,
        depth: match q.history {
            History::KeepLast { depth } => depth.max(1),
            History::KeepAll => 1000,
        },
    }
}

/// Controller: `state` subscription.
pub fn state_subscription(o: &QosOverride) -> QosProfile {
    apply(base(false, false, 1), o)
}
/// Controller: `reference` subscription.
pub fn reference_subscription(o: &QosOverride) -> QosProfile {
    apply(base(true, false, 10), o)
}
/// Controller: `command` publisher.
pub fn command_publisher(o: &QosOverride) -> QosProfile {
    apply(base(true, false, 1), o)
}
/// Controller: `status` publisher.
pub fn status_publisher(o: &QosOverride) -> QosProfile {
    apply(base(true, false, 1), o)
}
/// Controller: `model` publisher (latched).
pub fn model_publisher(o: &QosOverride) -> QosProfile {
    apply(base(true, true, 1), o)
}
/// Controller: `/diagnostics` publisher.
pub fn diagnostics_publisher(o: &QosOverride) -> QosProfile {
    apply(base(true, false, 10), o)
}
/// Plant: `state` publisher.
pub fn state_publisher(o: &QosOverride) -> QosProfile {
    apply(base(true, false, 1), o)
}
/// Plant: `command` subscription.
pub fn command_subscription(o: &QosOverride) -> QosProfile {
    apply(base(false, false, 1), o)
}
/// `/parameter_events` publisher: reliable, volatile, depth 1000, as rclcpp's
/// `rmw_qos_profile_parameter_events` (a `ros2 topic echo` or rqt reader of either
/// reliability matches).
pub fn parameter_events() -> QosProfile {
    base(true, false, 1000)
}
/// Services (both ends): reliable, volatile, depth 10, as ROS 2's services default.
pub fn service() -> QosProfile {
    base(true, false, 10)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_follow_the_design_and_overrides_apply() {
        let none = QosOverride::default();
        assert!(!is_reliable(&state_subscription(&none)));
        assert!(is_reliable(&reference_subscription(&none)));
        assert!(is_reliable(&command_publisher(&none)));
        assert_eq!(
            model_publisher(&none).durability,
            Durability::TransientLocal
        );
        let o = QosOverride {
            reliability: Some(CRel::Reliable),
            durability: None,
            depth: Some(5),
        };
        let q = state_subscription(&o);
        assert!(is_reliable(&q));
        assert_eq!(q.history, History::KeepLast { depth: 5 });
    }
}
