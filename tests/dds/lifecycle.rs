//! The ROS 2 managed-node lifecycle over the service wire from a separate process: a controller started with
//! `--autostart false` publishes no commands until configured and activated, publishes the safe
//! command once on deactivate, and ends on shutdown. Runs inside the private network namespace.

use crate::common::*;
use knr::ros::lifecycle::{self as lc};
use knr::ros::msgs::{self, Float64MultiArray};
use ros2_client::qos::History;
use ros2_client::{Name, QosProfile};
use std::process::Command;
use std::time::{Duration, Instant};

/// The commands `sub` delivers within `wait`.
async fn drain(
    sub: &ros2_client::Subscription<Float64MultiArray>,
    wait: Duration,
) -> Vec<Vec<f64>> {
    let msgs = take_for(sub, wait).await;
    msgs.into_iter().map(|m| m.data).collect()
}

#[test]
fn lifecycle_transitions_change_what_is_published() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 98;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let plant = Node::plant(domain, &cfg, 40.0, &dir.path().join("plant.log"));
    let summary = dir.path().join("s.json");
    let mut ctl = Node::spawn(
        "knr controller",
        domain,
        Command::new(KNR)
            .args(["controller", "--autostart", "false", "--config"])
            .arg(&cfg)
            .args(["--duration", "30", "--summary"])
            .arg(&summary),
        &dir.path().join("ctl.log"),
    );
    let (_ctx, mut node) = peer_node(domain, "lc_client");
    let base = "/knr/controller";
    let name = |n: &str| Name::new(base, n).unwrap();
    let change = client::<lc::ChangeStateRequest, lc::ChangeStateResponse>(
        &mut node,
        &format!("{base}/change_state"),
        lc::types::srv("ChangeState"),
    );
    let get = client::<lc::EmptyRequest, lc::GetStateResponse>(
        &mut node,
        &format!("{base}/get_state"),
        lc::types::srv("GetState"),
    );
    let avail = client::<lc::EmptyRequest, lc::GetAvailableTransitionsResponse>(
        &mut node,
        &format!("{base}/get_available_transitions"),
        lc::types::srv("GetAvailableTransitions"),
    );
    let cq = QosProfile::subscription_default().history(History::KeepLast { depth: 100 });
    let t = node
        .create_topic(
            &Name::new("/knr", "command").unwrap(),
            msgs::types::float64_multi_array(),
            &cq,
        )
        .unwrap();
    let commands = node
        .create_subscription::<Float64MultiArray>(&t, Some(cq.clone()))
        .unwrap();
    let t = node
        .create_topic(
            &name("transition_event"),
            lc::types::transition_event(),
            &cq,
        )
        .unwrap();
    let events = node
        .create_subscription::<lc::TransitionEvent>(&t, Some(cq))
        .unwrap();
    let by = |label: &str| lc::ChangeStateRequest {
        transition: lc::Transition {
            id: 0,
            label: label.into(),
        },
    };
    let rt = tokio_rt();
    rt.block_on(async {
        let s = call(&get, lc::EmptyRequest::default()).await.current_state;
        assert_eq!((s.id, s.label.as_str()), (1, "unconfigured"));
        let quiet = drain(&commands, Duration::from_secs(2)).await;
        assert!(
            quiet.is_empty(),
            "commands while unconfigured: {}",
            quiet.len()
        );
        assert!(
            !call(&change, by("activate")).await.success,
            "activate from unconfigured"
        );
        assert!(call(&change, by("configure")).await.success);
        let quiet = drain(&commands, Duration::from_secs(1)).await;
        assert!(quiet.is_empty(), "commands while inactive: {}", quiet.len());
        let labels: Vec<String> = call(&avail, lc::EmptyRequest::default())
            .await
            .available_transitions
            .into_iter()
            .map(|t| t.transition.label)
            .collect();
        assert!(labels.contains(&"activate".to_string()), "{labels:?}");
        // activate by id (3), as ros2 lifecycle sends it
        let r = call(
            &change,
            lc::ChangeStateRequest {
                transition: lc::Transition {
                    id: 3,
                    label: String::new(),
                },
            },
        )
        .await;
        assert!(r.success);
        let active = drain(&commands, Duration::from_secs(1)).await;
        eprintln!("active: {} commands in 1 s", active.len());
        assert!(active.len() > 50, "{} commands", active.len());
        assert!(call(&change, by("deactivate")).await.success);
        let after = drain(&commands, Duration::from_millis(500)).await;
        eprintln!("after deactivate: {:?}", after);
        assert_eq!(after.last(), Some(&vec![0.0]), "the safe command once");
        let later = drain(&commands, Duration::from_secs(1)).await;
        assert!(later.is_empty(), "{} commands while inactive", later.len());
        let mut seen = Vec::new();
        while let Ok(Some((e, _))) = events.take() {
            seen.push(e.transition.label);
        }
        eprintln!("transition events: {seen:?}");
        assert!(
            seen.ends_with(&[
                "configure".to_string(),
                "activate".into(),
                "deactivate".into()
            ]),
            "{seen:?}"
        );
        assert!(call(&change, by("shutdown")).await.success);
    });
    // finalized: the node stops by itself
    let status = poll(Duration::from_secs(5), Duration::from_millis(20), || {
        ctl.child.try_wait().unwrap()
    })
    .expect("still running after shutdown");
    assert!(status.success());
    assert!(summary.exists());
    plant.terminate();
}

/// README "Stop": SIGINT and SIGTERM publish the safe command, then dispose the DDS entities
/// and write `--summary`. A peer listening to `command` sees exploration commands (random,
/// non-zero) and then, last, the safe command (`zero`) of each signal; the node exits 0.
#[test]
fn sigint_and_sigterm_publish_the_safe_command_last() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 131;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let plant = Node::plant(domain, &cfg, 60.0, &dir.path().join("plant.log"));
    let (_ctx, mut node) = peer_node(domain, "stop_listener");
    let cq = QosProfile::subscription_default().history(History::KeepLast { depth: 1000 });
    let t = node
        .create_topic(
            &Name::new("/knr", "command").unwrap(),
            msgs::types::float64_multi_array(),
            &cq,
        )
        .unwrap();
    let commands = node
        .create_subscription::<Float64MultiArray>(&t, Some(cq))
        .unwrap();
    let rt = tokio_rt();
    for signal in ["INT", "TERM"] {
        let summary = dir.path().join(format!("{signal}.json"));
        let log = dir.path().join(format!("{signal}.log"));
        let mut ctl = Node::controller(domain, &cfg, 60.0, &summary, &log);
        // exploring: at least 100 commands (1 s) seen here
        let seen = rt.block_on(async {
            let t0 = Instant::now();
            let mut v = Vec::new();
            while v.len() < 100 {
                assert!(t0.elapsed() < Duration::from_secs(30), "no commands");
                v.extend(drain(&commands, Duration::from_millis(50)).await);
            }
            v
        });
        // (the first ones, before a state arrives, are already the safe command)
        assert_ne!(
            seen.last(),
            Some(&vec![0.0]),
            "exploring when the signal comes"
        );
        let st = Command::new("kill")
            .args([&format!("-{signal}"), &ctl.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
        let status = poll(Duration::from_secs(10), Duration::from_millis(20), || {
            ctl.child.try_wait().unwrap()
        })
        .unwrap_or_else(|| panic!("SIG{signal}: still running"));
        let after = rt.block_on(drain(&commands, Duration::from_millis(500)));
        eprintln!(
            "SIG{signal}: exit {status}, {} commands after the signal, the last {:?}",
            after.len(),
            after.last()
        );
        assert!(status.success(), "SIG{signal}: {status}\n{}", tail(&log));
        assert_eq!(
            after.last(),
            Some(&vec![0.0]),
            "SIG{signal}: the safe command last"
        );
        assert!(summary.exists(), "SIG{signal}: no summary");
    }
    plant.terminate();
}
