//! Two controllers in one process on one DDS participant (one `Context`), each with its own
//! plant process in its own namespace: a controller is a value, not a process. Runs inside the
//! private network namespace.

use crate::common::*;
use knr::ros::controller::{ControllerNode, ControllerOptions};
use std::process::Command;
use std::time::Duration;

#[test]
fn two_controllers_share_one_participant() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 80;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "10.0");
    let cfg_path = write(dir.path(), "vdp.yaml", &text);
    let cfg = knr::config::Config::load(&cfg_path).unwrap();
    let plants: Vec<Node> = ["/r1", "/r2"]
        .iter()
        .map(|ns| {
            Node::spawn(
                "knr plant",
                domain,
                Command::new(KNR)
                    .args(["plant", "--config"])
                    .arg(&cfg_path)
                    .args(["--duration", "40", "--ros-args", "-r"])
                    .arg(format!("__ns:={ns}")),
                &dir.path().join(format!("plant{}.log", &ns[1..])),
            )
        })
        .collect();
    let ctx =
        ros2_client::Context::with_options(ros2_client::ContextOptions::new().domain_id(domain))
            .unwrap();
    let make = |ns: &str| {
        ControllerNode::new(
            &ctx,
            &cfg,
            ControllerOptions {
                namespace: ns.into(),
                duration: Some(Duration::from_secs(30)),
                ..Default::default()
            },
        )
        .unwrap()
    };
    let (a, b) = (make("/r1"), make("/r2"));
    assert_eq!(a.name(), "/r1/controller");
    assert_eq!(b.name(), "/r2/controller");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (ra, rb) = rt.block_on(async {
        tokio::join!(
            a.run(std::future::pending::<()>()),
            b.run(std::future::pending::<()>())
        )
    });
    for p in plants {
        p.terminate();
    }
    for (ns, r) in [("/r1", &ra), ("/r2", &rb)] {
        let s = &r.summary;
        eprintln!(
            "{ns}: ticks {}, settled MSE {:?}, identifications {:?}",
            s.ticks, s.tracking_mse_settled, s.identifications
        );
        let settled = s.tracking_mse_settled.expect("tracked");
        // measured 1.2e-7 and 1.6e-7; 20x, not 10x: the loops run in real time on a loaded
        // 2-core VM (BENCHMARKS.md saw 1.3e-6 once for one pair). A tick 9 ms late without
        // delay compensation (7.2e-6 in process) fails; compensation off at this test's few
        // ms of state age does not (6.4e-7 and 3.2e-7): online::tests guards that
        assert!(settled <= 3e-6, "{ns}: {settled:e}");
        assert_eq!(s.rejected_messages, 0);
        assert_eq!(s.state_timeouts, 0);
    }
}
